"""The README's results table (§4.2): the default `python train.py` over several seeds.

    python benchmarks/train_seeds.py --seeds 0 1 2            # runs, then tabulates
    python benchmarks/train_seeds.py --seeds 0 1 2 --report   # only tabulates existing runs
    python benchmarks/train_seeds.py --report --races 10 --gtrack   # and more evaluations

Each seed runs the committed train.py with no other flag into runs/seed<k>/; then the table
gives, per seed: the first training episode that completed a lap and the wall-clock minute it
ended, the best greedy lap time, the greedy mean speed, the race result from 5th and the
collisions, plus the run's total minutes. With --races N each seed's best actor also races N
times from 5th (the grid shuffled by N different seeds); with --gtrack it also drives G-Track 1
(../shared/torcs-tracks/g-track-1.xml), a track it never saw. --opponents races another field
(train.py's flag; its default is train.PAPER_FIELD), for example TorcsEnv's own field, which
holds the two fastest levels too:

    python benchmarks/train_seeds.py --report --races 10 \
        --opponents pro,pro,semi-pro,semi-pro,amateur,amateur,rookie,rookie,novice
"""
import argparse
import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from torcs_env import SKILL_NAMES  # noqa: E402
from train import PAPER_FIELD  # noqa: E402

GTRACK = ROOT.parent / "shared" / "torcs-tracks" / "g-track-1.xml"
RUNS = ROOT / "runs"


def run_seed(seed):
    run_dir = RUNS / f"seed{seed}"
    if (run_dir / "summary.json").is_file():
        return None
    cmd = [sys.executable, "train.py", "--seed", str(seed), "--run-dir", str(run_dir)]
    if (run_dir / "checkpoint.pt").is_file():
        cmd = [sys.executable, "train.py", "--resume", str(run_dir)]
    log = open(RUNS / f"seed{seed}.log", "a")
    return subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)


def evaluate(seed, name, *flags):
    """train.py --eval of a seed's best actor; the summaries it writes."""
    out = RUNS / f"{name}-seed{seed}"
    shutil.rmtree(out, ignore_errors=True)      # no summaries left from an earlier evaluation
    subprocess.run([sys.executable, "train.py", "--eval", str(RUNS / f"seed{seed}" / "actor_best.pt"),
                    "--run-dir", str(out), *flags], cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
    return [json.loads(p.read_text()) for p in sorted(out.glob("**/summary.json"))]


def races(seed, n, opponents=None):
    field = ["--opponents", opponents] if opponents else []
    results = [s["race"] for s in evaluate(seed, "races" if not opponents else "races-field",
                                            "--mode", "compete", "--eval-episodes", str(n), *field)]
    finals = [r["final_position"] for r in results]
    led = [1 in r["position_after_lap"][:2] for r in results]
    # Leading is passing the fastest of the 4 cars that start ahead, so the count goes by it.
    fastest = [min(r["ahead_at_start"], key=SKILL_NAMES.index) for r in results]
    by_fastest = ", ".join(f"{k} {sum(l for l, f in zip(led, fastest) if f == k)}/{fastest.count(k)}"
                           for k in SKILL_NAMES if k in fastest)
    return (f"  seed {seed}: final positions {finals} (median P{sorted(finals)[n // 2]}); "
            f"raced all laps in {sum(r['end_reason'] == 'max_laps' for r in results)}/{n}; "
            f"led after lap 1 or 2 in {sum(led)}/{n} (by the fastest car starting ahead: "
            f"{by_fastest}); collisions {[r['collisions'] for r in results]}")


def seed_row(seed):
    run_dir = RUNS / f"seed{seed}"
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
    p.add_argument("--races", type=int, default=0, help="races per seed's best actor")
    p.add_argument("--runs-dir", type=Path, help="where the seed<k> runs live (default runs/)")
    p.add_argument("--opponents", help="the races' field, as train.py --opponents")
    a = p.parse_args()
    global RUNS
    RUNS = (a.runs_dir or ROOT / "runs").resolve()
    RUNS.mkdir(exist_ok=True)
    if not a.report:
        pending = list(a.seeds)
        while pending:
            batch, pending = pending[: a.parallel], pending[a.parallel:]
            for proc in [run_seed(s) for s in batch]:
                if proc is not None and proc.wait() != 0:
                    raise SystemExit("a training run failed; see runs/seed*.log")
    rows = [seed_row(s) for s in a.seeds]
    print(markdown(rows))
    if a.races:
        field = a.opponents or f"train.py's default field, {','.join(PAPER_FIELD)}"
        print(f"\n{a.races} races from 5th per seed's best actor (3 laps, {field}):")
        for s in a.seeds:
            print(races(s, a.races, a.opponents))
    if a.gtrack and GTRACK.is_file():
        print("\nG-Track 1 (unseen), greedy, best actor of each seed:")
        for s in a.seeds:
            g = evaluate(s, "gtrack", "--track", str(GTRACK), "--eval-max-steps", "5000")[0]["alone"]
            laps = ", ".join(f"{t:.1f}" for t in g["lap_times_s"]) or "none"
            print(f"  seed {s}: {g['distance_m']:.0f} m in {g['steps']} steps, {g['laps']} laps "
                  f"(lap times s: {laps}), ended: {g['end_reason']}")


if __name__ == "__main__":
    main()
