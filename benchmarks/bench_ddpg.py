"""Speed of ddpg.py: environment steps per second with one update per step,
against Stable-Baselines3's DDPG on the same task, sizes and batch, in one run; then where an
update's time goes.

    python -m venv --system-site-packages /tmp/sb3venv
    /tmp/sb3venv/bin/pip install stable-baselines3     # not a project dependency
    /tmp/sb3venv/bin/python benchmarks/bench_ddpg.py

Without SB3 installed it measures this agent only. Task: gymnasium Pendulum-v1 (a ~10 us step,
so the agent's cost is what is measured; ours sees its torque rescaled to [-1, 1], as
pendulum_ddpg.make_env, which costs nothing measurable); batch 32; actor 300/600; Gaussian
exploration noise of 0.2 N m for both. Two SB3 critics are timed: qf=[300, 600, 600] does the
same arithmetic as ours (our critic's merge layer plus its third 600 layer), and qf=[300, 600]
is SB3's own "300/600" critic, which skips the 600x600 layer and so does about a third of the
critic's arithmetic.
Each round times every contestant for --steps steps in turn; medians over --rounds rounds.

    python benchmarks/bench_ddpg.py --steps 20 --rounds 1 --threads 1 --profile-updates 5  # smoke
"""
import argparse
import statistics
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from ddpg import DDPG  # noqa: E402
from pendulum_ddpg import PENDULUM, make_env  # noqa: E402  (this folder: the script's)

WARMUP = 200


class Ours:
    name = "ddpg.py"

    def __init__(self, seed=0):
        self.env = make_env()
        # Gaussian noise of 0.1 x the half range, 0.2 N m as SB3's below; noise_mu, theta and
        # sigma (unused by it) one per action, as DDPGConfig wants
        noise = {k: PENDULUM[k] for k in ("noise", "noise_mu", "noise_theta", "noise_sigma")}
        self.agent = DDPG(3, self.env.action_space, seed=seed, num_threads=0, **noise)
        self.obs, _ = self.env.reset(seed=seed)
        self.run(WARMUP)

    def run(self, steps):
        agent, env, obs = self.agent, self.env, self.obs
        for _ in range(steps):
            action = agent.act(obs, explore=True)
            next_obs, r, terminated, truncated, _ = env.step(action)
            agent.buffer.add(obs, action, r, next_obs, terminated)
            obs = next_obs if not (terminated or truncated) else env.reset()[0]
            agent.update(agent.buffer.sample(32))
        self.obs = obs


class SB3:
    def __init__(self, qf, seed=0):
        from stable_baselines3 import DDPG as SB3DDPG
        from stable_baselines3.common.noise import NormalActionNoise
        self.name = f"SB3 DDPG qf={qf}"
        self.model = SB3DDPG(
            "MlpPolicy", gym.make("Pendulum-v1"), buffer_size=100_000, learning_starts=100,
            batch_size=32, tau=0.001, gamma=0.99, train_freq=1, gradient_steps=1,
            action_noise=NormalActionNoise(np.zeros(1), 0.2 * np.ones(1)),
            policy_kwargs=dict(net_arch=dict(pi=[300, 600], qf=qf)), seed=seed, device="cpu")
        self.model.learn(WARMUP)

    def run(self, steps):
        self.model.learn(steps, reset_num_timesteps=False)


def steps_per_second(contestant, steps):
    t0 = time.perf_counter()
    contestant.run(steps)
    return steps / (time.perf_counter() - t0)


def compare(threads, steps, rounds, with_sb3):
    torch.set_num_threads(threads)
    contestants = [Ours()]
    if with_sb3:
        contestants += [SB3([300, 600, 600]), SB3([300, 600])]
    rates = {c.name: [] for c in contestants}
    for _ in range(rounds):
        for c in contestants:
            rates[c.name].append(steps_per_second(c, steps))
    medians = {name: statistics.median(r) for name, r in rates.items()}
    print(f"\ntorch threads = {threads}: environment steps/s (1 update per step), median of "
          f"{rounds} rounds of {steps} steps")
    for name, r in rates.items():
        spread = f"[{min(r):.0f} .. {max(r):.0f}]"
        ratio = medians["ddpg.py"] / medians[name]
        print(f"  {name:28s} {medians[name]:7.1f} steps/s  {spread:16s} ddpg.py / this = "
              f"{ratio:.2f}x")
    return medians


# ---------------------------------------------------------------------------
# Where an update's time goes
# ---------------------------------------------------------------------------

CATEGORIES = [
    ("matrix products (mm, addmm)", ("aten::mm", "aten::addmm")),
    ("Adam (fused kernel)", ("aten::_fused_adam_",)),
    ("Adam's Python (step, zero_grad)", ("Optimizer.step#Adam.step",
                                         "Optimizer.zero_grad#Adam.zero_grad")),
    ("soft target updates (lerp_)", ("aten::lerp_",)),
    ("zeroing / accumulating grads", ("aten::fill_", "aten::zero_", "aten::add_")),
]


def profile_update(threads, updates=100):
    from torch.profiler import ProfilerActivity, profile
    torch.set_num_threads(threads)
    ours = Ours()
    agent = ours.agent
    batches = [agent.buffer.sample(32) for _ in range(updates)]
    t0 = time.perf_counter()
    for b in batches:
        agent.update(b)
    update_ms = (time.perf_counter() - t0) / updates * 1e3
    obs = ours.obs
    t0 = time.perf_counter()
    for _ in range(1000):
        agent.act(obs, explore=True)
    act_ms = (time.perf_counter() - t0)
    profiled = batches[:50]
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for b in profiled:
            agent.update(b)
    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events)
    print(f"\nthreads = {threads}: update {update_ms:.2f} ms, act {act_ms:.3f} ms "
          "(profiled share of an update's self CPU time:)")
    seen = 0.0
    for label, names in CATEGORIES:
        t = sum(e.self_cpu_time_total for e in events if e.key in names)
        seen += t
        print(f"  {label:32s} {100 * t / total:5.1f}%  {t / len(profiled) / 1e3:6.2f} ms")
    print(f"  {'everything else (small ops,':32s} {100 * (total - seen) / total:5.1f}%  "
          f"{(total - seen) / len(profiled) / 1e3:6.2f} ms\n  {' autograd and Python)':32s}")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    p.add_argument("--profile-updates", type=int, default=100, help="updates timed per thread "
                   "count (the first 50 of them profiled)")
    args = p.parse_args()
    if min(args.steps, args.rounds, args.profile_updates, *args.threads) < 1:
        p.error("--steps, --rounds, --threads and --profile-updates must be at least 1")
    try:
        import stable_baselines3
        with_sb3 = True
        print(f"stable-baselines3 {stable_baselines3.__version__}, torch {torch.__version__}")
    except ImportError:
        with_sb3 = False
        print("stable-baselines3 not importable: measuring ddpg.py only (see the docstring)")
    for threads in args.threads:
        compare(threads, args.steps, args.rounds, with_sb3)
    for threads in args.threads:
        profile_update(threads, args.profile_updates)


if __name__ == "__main__":
    main()
