"""Bit-for-bit trajectory check for speed work on torcs_env.py (issue 2 §6).

The committed results (the trained actor, every table in the README) depend on the simulator's
exact numbers, so a speed-up must not change a single bit. Record before the change, compare
after: training mode with noisy steering and random restarts, hard cornering that slides at
full lock, and compete mode with its contacts, 12000 steps in all.

    python benchmarks/trajectories.py record  /tmp/before.pkl    # on the old code
    python benchmarks/trajectories.py compare /tmp/before.pkl    # on the new code
"""
import argparse
import pickle
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import torcs_env  # noqa: E402


def step_record(obs, r, terminated, truncated, info):
    """Everything a step returns, as bytes (infos hold numpy arrays, tuples and dicts)."""
    return obs.tobytes(), r, terminated, truncated, pickle.dumps(info)


def drive(mode, n, seed, hard):
    """n steps of one scripted, noisy driver; hard = fast starts and full-lock steering."""
    env = torcs_env.TorcsEnv(mode=mode)
    rng = np.random.default_rng(seed)
    start = {"start_s": 100.0, "start_speed_kmh": 180.0} if hard else None
    _, info = env.reset(seed=seed, options=start)
    out = []
    for _ in range(n):
        if hard:
            a = [rng.choice([-1.0, 1.0, 0.3, -0.6]), rng.uniform(0.5, 1.0), 0.0]
        else:
            a = [rng.uniform(-0.3, 0.3) + 0.6 * (info["angle"] - 0.4 * info["trackPos"]),
                 rng.uniform(0.2, 1.0), rng.uniform(0.0, 0.3) * (rng.random() < 0.2)]
            if rng.random() < 0.02:
                a[0] = rng.choice([-1.0, 1.0])
        *step, info = env.step(np.array(a))
        out.append(step_record(*step, info))
        if step[2] or step[3]:
            if mode == "train":
                low = 100.0 if hard else 0.0
                start = {"start_s": float(rng.uniform(0, 2500)),
                         "start_speed_kmh": float(rng.uniform(low, low + 150.0))}
            _, info = env.reset(options=start if mode == "train" else None)
    return out


def trajectories():
    return {"train": drive("train", 6000, 1, hard=False),
            "slide": drive("train", 3000, 3, hard=True),
            "compete": drive("compete", 3000, 2, hard=False)}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("action", choices=["record", "compare"])
    p.add_argument("path", type=Path)
    a = p.parse_args(argv)
    now = trajectories()
    if a.action == "record":
        a.path.write_bytes(pickle.dumps(now))
        print(f"recorded {sum(map(len, now.values()))} steps to {a.path}")
        return
    before = pickle.loads(a.path.read_bytes())
    same = True
    for name, steps in now.items():
        diff = [i for i, (x, y) in enumerate(zip(steps, before[name])) if x != y]
        if diff or len(steps) != len(before[name]):
            same = False
            print(f"{name}: DIFFERENT, first at step {diff[0] if diff else len(steps)}")
        else:
            print(f"{name}: identical ({len(steps)} steps)")
    raise SystemExit(0 if same else 1)


if __name__ == "__main__":
    main()
