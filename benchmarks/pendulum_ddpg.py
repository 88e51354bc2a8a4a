"""DDPG (ddpg.py, paper §3.2) on gymnasium's Pendulum-v1: a standard task to check the agent
learns at all, away from the driving simulator.

    python benchmarks/pendulum_ddpg.py                  # 20000 steps, seed 0, 10 greedy episodes
    python benchmarks/pendulum_ddpg.py --seeds 0 1 2    # one line per seed, then the median
    python benchmarks/pendulum_ddpg.py --steps 300 --learning-starts 100 --eval-episodes 1  # smoke

For comparison, published DDPG (RL Baselines3 Zoo) reports a mean return of about -152 after
20000 steps. Hyperparameters are §4.1's except those in PENDULUM below, which Pendulum needs
(each with its reason); a ``--set name=value`` overrides any DDPGConfig field. ddpg.DDPG takes
Figure 2's action space, whose first action is in [-1, 1]: the torque, in [-2, 2] N m, is
rescaled to it (make_env).
"""
import argparse
import statistics
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from ddpg import DDPG, DDPGConfig  # noqa: E402

PENDULUM = {
    # 20000 steps is a fifth of §4.1's 100000-step epsilon schedule; decay over the first half so
    # the second half refines the policy with little noise.
    "epsilon_decay_steps": 10_000,
    # 200-step episodes with dense rewards: 0.99's horizon of ~100 steps only adds variance.
    "gamma": 0.98,
    # tau = 0.001 moves the targets too slowly to follow a policy that must form in 20000 steps.
    "tau": 0.005,
    # One-dimensional torque, symmetric bounds: plain Gaussian noise, 0.1 x half-range (0.2 N m).
    "noise": "gaussian",
    # DDPGConfig wants the "reference" noise's mu, theta, sigma, one per action, even when the
    # noise is Gaussian and never reads them; its defaults are TORCS's three actions'. For the one
    # torque in [-1, 1] (used with --set noise=reference): a pull toward 0 at theta 0.6 with
    # sigma 0.3 x half range, ddpg.py's former choice for a symmetric action it had no table for.
    "noise_mu": (0.0,), "noise_theta": (0.6,), "noise_sigma": (0.3,),
}


def make_env():
    """Pendulum-v1 with its torque rescaled to [-1, 1], the range of the actor's tanh head
    (float32 bounds, as the space's own: float64 ones make gymnasium warn of lost precision)."""
    return gym.wrappers.RescaleAction(gym.make("Pendulum-v1"), np.float32(-1), np.float32(1))


def evaluate(agent, env, episodes, seed):
    returns = []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        done, total = False, 0.0
        while not done:
            obs, r, terminated, truncated, _ = env.step(agent.act(obs))
            total += r
            done = terminated or truncated
        returns.append(total)
    return returns


def run(seed, steps, learning_starts, eval_episodes, overrides):
    env = make_env()
    agent = DDPG(env.observation_space.shape[0], env.action_space,
                 **{**PENDULUM, **overrides, "seed": seed})
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    t0 = time.perf_counter()
    for t in range(steps):
        # A few uniformly random actions first so the first updates see varied transitions.
        action = env.action_space.sample() if t < learning_starts else agent.act(obs, explore=True)
        next_obs, r, terminated, truncated, _ = env.step(action)
        agent.buffer.add(obs, action, r, next_obs, terminated)
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
        if t >= learning_starts:
            agent.update(agent.buffer.sample(agent.config.batch_size))
    train_s = time.perf_counter() - t0
    returns = evaluate(agent, make_env(), eval_episodes, seed=10_000 + seed)
    return float(np.mean(returns)), float(np.std(returns)), train_s, agent.config


def parse_set(items):
    names = {f for f in DDPGConfig.__dataclass_fields__}
    out = {}
    for item in items:
        name, _, value = item.partition("=")
        if name not in names or not value:
            raise SystemExit(f"--set {item!r}: expected name=value with a DDPGConfig field name")
        kind = type(getattr(DDPGConfig(), name))
        if kind is tuple:       # noise_mu=0.1 (one action): a tuple of comma-separated numbers
            out[name] = tuple(float(v) for v in value.split(","))
        else:
            out[name] = value if kind is str else (value == "True" if kind is bool else kind(value))
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--learning-starts", type=int, default=1_000)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--set", nargs="*", default=[], metavar="NAME=VALUE")
    # one thread, as train.py: torch's default, one per core, spins while it waits and slows
    # (and is slowed by) anything else running on the other cores
    p.add_argument("--threads", type=int, default=1, help="torch threads (0: torch's default)")
    args = p.parse_args()
    if min(args.steps, args.eval_episodes) < 1 or args.learning_starts < 0 or args.threads < 0:
        p.error("--steps and --eval-episodes must be at least 1, --learning-starts and "
                "--threads at least 0")
    overrides = {"num_threads": args.threads, **parse_set(args.set)}
    means = []
    for seed in args.seeds:
        mean, std, train_s, cfg = run(seed, args.steps, args.learning_starts,
                                      args.eval_episodes, overrides)
        means.append(mean)
        print(f"seed {seed}: mean greedy return {mean:.1f} +- {std:.1f} over {args.eval_episodes} "
              f"episodes after {args.steps} steps; training {train_s / 60:.1f} min "
              f"({args.steps / train_s:.0f} steps/s)", flush=True)
    changed = {k: v for k, v in vars(cfg).items() if v != getattr(DDPGConfig(), k)}
    print(f"hyperparameters differing from §4.1 defaults: {changed}; "
          f"learning_starts={args.learning_starts} (uniform random actions)")
    if len(means) > 1:
        print(f"median over seeds {args.seeds}: {statistics.median(means):.1f}")


if __name__ == "__main__":
    main()
