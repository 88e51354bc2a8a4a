"""Environment speed (issue 2 §6): TorcsEnv steps per second against gymnasium's Pendulum-v1.

Both are made through gym.make (so both pay the same wrappers) and timed in the same run, in
alternating repeats; the figures are medians over the repeats. Targets: a training-mode step
costs at most 5x a Pendulum-v1 step; a compete-mode step at most 15x.

    python benchmarks/bench_env.py [--steps 4000] [--repeats 7]
"""
import argparse
import statistics
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import torcs_env  # noqa: E402,F401  (registers TorcsAalborg-v0)


def driver_actions(n, seed):
    """A fixed, plausible action stream: mild steering noise, mostly throttle."""
    rng = np.random.default_rng(seed)
    return [np.array([rng.uniform(-0.1, 0.1), rng.uniform(0.3, 0.8), 0.0], np.float32)
            for _ in range(n)]


def steps_per_second(env, actions, steer_to_axis, hold_kmh=None):
    """Steps/s over `actions` (resetting when an episode ends); steering on the axis if asked,
    and with throttle and brake holding hold_kmh if given (slow enough never to leave the
    track, so that a compete-mode episode is a long race rather than a start)."""
    env.reset(seed=0)
    info = None
    t0 = time.perf_counter()
    for a in actions:
        if steer_to_axis and info is not None:       # stay on the track: realistic episodes
            a = a.copy()
            a[0] += 0.5 * (info["angle"] - 0.5 * info["trackPos"])
            if hold_kmh is not None:
                a[1] = min(max(0.1 * (hold_kmh - info["speedX"]), 0.0), 1.0)
                a[2] = min(max(0.1 * (info["speedX"] - hold_kmh), 0.0), 1.0)
        _, _, terminated, truncated, info = env.step(a)
        if terminated or truncated:
            env.reset()
            info = None
    return len(actions) / (time.perf_counter() - t0)


def drivers_share(actions):
    """us per compete-mode step spent in the 9 scripted drivers, and the whole step's us."""
    spent, act = [], torcs_env.ScriptedDrivers.act

    def timed(self, *args):
        t0 = time.perf_counter()
        out = act(self, *args)
        spent.append(time.perf_counter() - t0)
        return out

    torcs_env.ScriptedDrivers.act = timed
    try:
        rate = steps_per_second(torcs_env.TorcsEnv(mode="compete"), actions, True)
    finally:
        torcs_env.ScriptedDrivers.act = act
    return statistics.mean(spent) * 1e6, 1e6 / rate


def time_parts(steps, repeats):
    """Median us per call of a training step's parts, on poses of a real drive."""
    env = torcs_env.TorcsEnv()
    _, info = env.reset(seed=0)
    poses = []
    for a in driver_actions(steps, 1):
        a[0] += 0.5 * (info["angle"] - 0.5 * info["trackPos"])
        _, _, terminated, truncated, info = env.step(a)
        poses.append((*info["pose"], env._piece))
        if terminated or truncated:
            _, info = env.reset()
    track, angles, car = env.track, env.angles_deg, env._car
    n_sub, dt = env._n_sub, env.physics_dt
    parts = {
        f"car_advance ({n_sub} substeps)": lambda x, y, yaw, p: torcs_env.car_advance(
            car, 0.01, 0.5, 0.0, 1.0, torcs_env.ROLLING_RESISTANCE, dt, n_sub),
        "Track.locate (hint)": lambda x, y, yaw, p: track.locate(x, y, hint=p),
        "Track.rangefinders (hint)": lambda x, y, yaw, p: track.rangefinders(
            x, y, yaw, angles, torcs_env.RANGE_MAX, hint=p),
        "Track.rangefinders (located)": lambda x, y, yaw, p: track.rangefinders(
            x, y, yaw, angles, torcs_env.RANGE_MAX, located=located[p]),
    }
    located = {p: track.locate(x, y, p) for x, y, _, p in poses}    # as the env passes it
    out = {}
    for name, f in parts.items():
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            for pose in poses:
                f(*pose)
            times.append((time.perf_counter() - t0) / len(poses) * 1e6)
        out[name] = statistics.median(times)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=4000)
    p.add_argument("--repeats", type=int, default=7)
    args = p.parse_args(argv)
    if args.steps < 1 or args.repeats < 1:
        p.error("--steps and --repeats must be positive")

    pendulum = gym.make("Pendulum-v1")
    pendulum_actions = [np.array([a], np.float32) for a in
                        np.random.default_rng(0).uniform(-2, 2, args.steps)]
    train = gym.make("TorcsAalborg-v0")
    train_actions = driver_actions(args.steps, 0)
    compete = gym.make("TorcsAalborg-v0", mode="compete")           # 9 computer-driven cars

    race = "TorcsAalborg-v0 compete, 43 km/h"
    rates = {"Pendulum-v1": [], "TorcsAalborg-v0 train": [], "TorcsAalborg-v0 compete": [],
             race: []}
    steps_per_second(train, train_actions[:200], True)            # warm caches
    steps_per_second(compete, train_actions[:200], True)
    steps_per_second(pendulum, pendulum_actions[:200], False)
    for _ in range(args.repeats):
        rates["Pendulum-v1"].append(steps_per_second(pendulum, pendulum_actions, False))
        rates["TorcsAalborg-v0 train"].append(steps_per_second(train, train_actions, True))
        rates["TorcsAalborg-v0 compete"].append(steps_per_second(compete, train_actions, True))
        rates[race].append(steps_per_second(compete, train_actions, True, hold_kmh=43.0))

    medians = {k: statistics.median(v) for k, v in rates.items()}
    print(f"{args.steps} steps x {args.repeats} repeats, medians (gym.make, same run)")
    for name, rate in medians.items():
        print(f"  {name:<34} {rate:9.0f} steps/s   {1e6 / rate:7.1f} us/step")
    for name, target in (("TorcsAalborg-v0 train", 5), ("TorcsAalborg-v0 compete", 15),
                         (race, 15)):
        ratio = medians["Pendulum-v1"] / medians[name]
        # the same ratio within each repeat (neighbouring timings), to show the spread
        each = sorted(p / t for p, t in zip(rates["Pendulum-v1"], rates[name]))
        print(f"  {name[16:]:<22} step / Pendulum-v1 step = {ratio:.2f}  (target <= {target}; "
              f"per repeat {each[0]:.2f} .. {each[-1]:.2f})")
    print("where a training step's time goes (median us per call):")
    for name, us in time_parts(min(args.steps, 2000), args.repeats).items():
        print(f"  {name:<30} {us:7.1f}")
    drivers, step = drivers_share(train_actions)
    print(f"compete mode: the 9 drivers' decisions {drivers:.0f} us of a {step:.0f} us step")


if __name__ == "__main__":
    main()
