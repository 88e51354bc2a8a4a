"""The README's results table (§4.2): the default `python train.py` over several seeds.

    python benchmarks/train_seeds.py --seeds 0 1 2            # runs, then tabulates
    python benchmarks/train_seeds.py --seeds 0 1 2 --report   # only tabulates existing runs

Each seed runs the committed train.py with no other flag into runs/seed<k>/; then the table
gives, per seed: the first training episode that completed a lap and the wall-clock minute it
ended, the best greedy lap time, the greedy mean speed, the race result from 5th and the
collisions, plus the run's total minutes. With --gtrack it also evaluates each seed's best
actor on G-Track 1 (../shared/torcs-tracks/g-track-1.xml), a track it never saw.
"""
import argparse
import csv
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GTRACK = ROOT.parent / "shared" / "torcs-tracks" / "g-track-1.xml"


def run_seed(seed):
    run_dir = ROOT / "runs" / f"seed{seed}"
    if (run_dir / "summary.json").is_file():
        return None
    cmd = [sys.executable, "train.py", "--seed", str(seed), "--run-dir", str(run_dir)]
    if (run_dir / "checkpoint.pt").is_file():
        cmd = [sys.executable, "train.py", "--resume", str(run_dir)]
    log = open(ROOT / "runs" / f"seed{seed}.log", "a")
    return subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)


def gtrack_eval(seed):
    run_dir = ROOT / "runs" / f"seed{seed}"
    out = ROOT / "runs" / f"gtrack-seed{seed}"
    subprocess.run([sys.executable, "train.py", "--eval", str(run_dir / "actor_best.pt"),
                    "--track", str(GTRACK), "--run-dir", str(out), "--eval-max-steps", "5000"],
                   cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
    return json.loads((out / "summary.json").read_text())["alone"]


def seed_row(seed):
    run_dir = ROOT / "runs" / f"seed{seed}"
    with open(run_dir / "episodes.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    s = json.loads((run_dir / "summary.json").read_text())
    first = next((r for r in rows if int(r["laps"]) >= 1), None)
    alone, race = s["alone"], s.get("race", {})
    return {
        "seed": seed,
        "episodes": len(rows),
        "first lap ep": first["episode"] if first else "never",
        "first lap min": f"{float(first['wall_s']) / 60:.1f}" if first else "-",
        "greedy laps": alone["laps"],
        "best lap s": f"{alone['best_lap_s']:.1f}" if alone["best_lap_s"] else "-",
        "mean km/h": f"{alone['mean_speed_kmh']:.1f}",
        "race P after laps": race.get("position_after_lap", "-"),
        "race final": race.get("final_position", "-"),
        "overtakes": race.get("overtakes", "-"),
        "collisions": race.get("collisions", "-"),
        "total min": f"{float(rows[-1]['wall_s']) / 60:.1f}",
    }


def markdown(rows):
    cols = list(rows[0])
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(str(r[c]) for c in cols) + " |" for r in rows]
    return "\n".join(lines)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--parallel", type=int, default=1, help="runs at once (1 = honest timings)")
    p.add_argument("--report", action="store_true", help="only tabulate existing runs")
    p.add_argument("--gtrack", action="store_true", help="also evaluate on G-Track 1")
    a = p.parse_args()
    (ROOT / "runs").mkdir(exist_ok=True)
    if not a.report:
        pending = list(a.seeds)
        while pending:
            batch, pending = pending[: a.parallel], pending[a.parallel:]
            for proc in [run_seed(s) for s in batch]:
                if proc is not None and proc.wait() != 0:
                    raise SystemExit("a training run failed; see runs/seed*.log")
    rows = [seed_row(s) for s in a.seeds]
    print(markdown(rows))
    if a.gtrack and GTRACK.is_file():
        print("\nG-Track 1 (unseen), greedy, best actor of each seed:")
        for s in a.seeds:
            g = gtrack_eval(s)
            print(f"  seed {s}: {g['distance_m']:.0f} m in {g['steps']} steps "
                  f"({g['steps'] * 0.2:.0f} s), {g['laps']} laps, ended: {g['end_reason']}")


if __name__ == "__main__":
    main()
