"""Environment speed against the learner it feeds: a TorcsEnv step against one DDPG update.

Training is bound by the updates (train.py makes 3 per environment step), so what matters is
the share of one DDPG update (batch 32, 300/600 networks) that a step costs: a training-mode
step, alone, and a compete-mode step (torcs_env.PAPER_FIELD, 9 opponents). The three are timed
in one run, in interleaved repeats; the figures are medians over repeats.

    python benchmarks/bench_env.py [--steps 400] [--updates 50] [--repeats 7]
    python benchmarks/bench_env.py --steps 40 --updates 5 --repeats 1    # a few seconds' check
"""
import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from ddpg import DDPG  # noqa: E402
from torcs_env import TorcsEnv  # noqa: E402


def step_seconds(env, steps, seed):
    """Seconds per step of a plausible drive: steering back to the axis, throttle noise, a new
    episode whenever one ends."""
    rng = np.random.default_rng(seed)
    _, info = env.reset(seed=seed)
    t0 = time.perf_counter()
    for _ in range(steps):
        steer = 0.5 * (info["angle"] - 0.5 * info["trackPos"]) + rng.uniform(-0.05, 0.05)
        _, _, terminated, truncated, info = env.step([steer, rng.uniform(0.3, 0.8), 0.0])
        if terminated or truncated:
            _, info = env.reset()
    return (time.perf_counter() - t0) / steps


def update_seconds(agent, updates):
    t0 = time.perf_counter()
    for _ in range(updates):
        agent.update(agent.buffer.sample(32))
    return (time.perf_counter() - t0) / updates


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=400, help="environment steps per repeat")
    p.add_argument("--updates", type=int, default=50, help="DDPG updates per repeat")
    p.add_argument("--repeats", type=int, default=7)
    args = p.parse_args(argv)
    if min(args.steps, args.updates, args.repeats) < 1:
        p.error("--steps, --updates and --repeats must be positive")

    train, compete = TorcsEnv(), TorcsEnv(mode="compete")     # compete: PAPER_FIELD
    agent = DDPG(29, train.action_space, seed=0, num_threads=1)  # train.py's threads
    obs, _ = train.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(1000):                      # a buffer of real transitions to sample from
        action = rng.uniform(train.action_space.low, train.action_space.high).astype(np.float32)
        next_obs, reward, terminated, truncated, _ = train.step(action)
        agent.buffer.add(obs, action, reward, next_obs, terminated)
        obs = train.reset()[0] if terminated or truncated else next_obs
    step_seconds(train, 50, 0), step_seconds(compete, 20, 0), update_seconds(agent, 5)  # warm

    times = {"training-mode step": [], "compete-mode step": [], "DDPG update": []}
    for k in range(args.repeats):
        times["training-mode step"].append(step_seconds(train, args.steps, k))
        times["compete-mode step"].append(step_seconds(compete, max(args.steps // 4, 1), k))
        times["DDPG update"].append(update_seconds(agent, args.updates))
    median = {name: statistics.median(t) for name, t in times.items()}
    print(f"{args.repeats} interleaved repeats, medians:")
    for name, t in median.items():
        print(f"  {name:<20} {t * 1e6:9.1f} us")
    for name in ("training-mode step", "compete-mode step"):
        each = sorted(s / u for s, u in zip(times[name], times["DDPG update"]))
        print(f"  {name} / DDPG update = {median[name] / median['DDPG update']:.3f} (per "
              f"repeat {each[0]:.3f} .. {each[-1]:.3f})")


if __name__ == "__main__":
    main()
