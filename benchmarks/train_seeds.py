"""The README's results (§4.2): the default `python train.py` over several seeds, tabulated.

    python benchmarks/train_seeds.py --seeds 0 1 2          # trains what is missing, tabulates
    python benchmarks/train_seeds.py --report --races 10    # tabulates only, and 10 races a seed
    python benchmarks/train_seeds.py --report --tracks      # each seed's actor on unseen tracks

Each seed's run is the default `python train.py --seed K` in RUNS/seed<K>/ (log: seed<K>.log);
with --traffic, `python train.py --traffic --seed K` in RUNS/traffic-seed<K>/.
A seed whose folder holds summary.json has finished and is skipped; one with a checkpoint is
resumed; so an interrupted benchmark continues where it stopped. --report never trains.

Per seed: the first training episode that completed a lap and the wall-clock minute it ended,
the run's minutes (its training loop), the best greedy lap and mean speed of the final
evaluation, and its race from 5th: position after each lap, final position, overtakes (held
3 s), places gained, collisions. --races N races each seed's best actor from 5th on N more
grids (train.py --eval seeds 1000.., whose race seeds no training run uses; --opponents
another field); --tracks drives each seed's best actor (and --actor's) greedily on every road
track in ../shared/torcs-tracks but Aalborg. The long tables, with the paper's claims
measured per seed (plot.claims), go to results/seeds.md; the short one is printed.
"""
import argparse
import contextlib
import csv
import io
import json
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import plot  # noqa: E402
import train  # noqa: E402

TRACKS = ROOT.parent / "shared" / "torcs-tracks"
RACE_SEEDS = 1000     # --races' grids: train.py --eval --seed 1000, 1001, ...


def start_training(seed, run_dir, threads, extra=()):
    """Popen of the seed's train.py (new or resumed); None when it has finished."""
    if (run_dir / "summary.json").is_file():
        return None
    if (run_dir / "checkpoint.pt").is_file():
        args = ["--resume", str(run_dir)]
    elif (run_dir / "episodes.csv").is_file():
        raise SystemExit(f"{run_dir}: a run that saved no checkpoint yet; delete it to restart")
    else:
        args = [*extra, "--seed", str(seed), "--run-dir", str(run_dir)]
    args += ["--threads", str(threads)] if threads else []
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    log = open(run_dir.parent / f"{run_dir.name}.log", "a")
    return subprocess.Popen([sys.executable, "train.py", *args], cwd=ROOT, stdout=log,
                            stderr=subprocess.STDOUT)


def quietly(argv):
    """train.main in this process (torch loads once), its printing kept out of the tables."""
    with contextlib.redirect_stdout(io.StringIO()):
        train.main(argv)


def markdown(rows):
    cols = list(rows[0])
    return "\n".join(["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
                     + ["| " + " | ".join(str(r[c]) for c in cols) + " |" for r in rows]) + "\n"


def seconds(x):
    return f"{x:.1f}" if x else "-"


def seed_row(seed, run_dir):
    with open(run_dir / "episodes.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    summary = json.loads((run_dir / "summary.json").read_text())
    first = next((r for r in rows if int(r["laps"]) >= 1), None)
    alone, race = summary["alone"], summary["race"]
    return {"seed": seed, "episodes": len(rows), "steps": rows[-1]["env_steps"],
            "first lap ep": first["episode"] if first else "never",
            "first lap min": f"{float(first['wall_s']) / 60:.1f}" if first else "-",
            "total min": f"{float(rows[-1]['wall_s']) / 60:.1f}",
            "greedy laps": alone["laps"], "best lap s": seconds(alone["best_lap_s"]),
            "mean km/h": f"{alone['mean_speed_kmh']:.1f}",
            "P after each lap": race["position_after_lap"], "final P": race["final_position"],
            "overtakes": race["overtakes"], "places gained": race["places_gained"],
            "collisions": race["collisions"]}


def claims_row(seed, run_dir):
    """plot.claims on the seed's final evaluation: lift-off, braking, where it overtakes."""
    run = plot.read_run(run_dir)
    c = plot.claims(train.load_track(run["cfg"].track), run["alone"], run["race"])
    return {"seed": seed, "throttle before corners": f"{c['throttle_before_corners']:.2f}",
            "throttle on straights": f"{c['throttle_on_straights']:.2f}",
            "brake before corners": f"{c['brake_before_corners']:.2f}",
            "brake on straights": f"{c['brake_on_straights']:.2f}",
            "braking steps with throttle > 0.1": f"{c['braking_with_throttle']:.0%}",
            "overtakes in / after a corner / elsewhere": f"{c['overtakes_in_corner']} / "
            f"{c['overtakes_after_corner']} / {c['overtakes_elsewhere']}"}


def race_grids(actor, n, out, opponents=None):
    """(summaries, folders) of n evaluations of ``actor`` in out (train.py --eval: alone, then a
    race from 5th), on grids seeded RACE_SEEDS.. (never trained), against train.py's field or
    ``opponents`` (as train.py --opponents)."""
    field = ["--opponents", opponents] if opponents else []
    quietly(["--eval", str(actor), "--mode", "compete", "--seed", str(RACE_SEEDS),
             "--eval-episodes", str(n), "--run-dir", str(out), *field])
    folders = [out / f"eval{i}" for i in range(n)] if n > 1 else [out]
    return [json.loads((d / "summary.json").read_text()) for d in folders], folders


def races_row(seed, run_dir, n, opponents=None):
    """n races of the seed's best actor from 5th (race_grids)."""
    out = run_dir.parent / (f"races-{run_dir.name}" + (f"-{opponents}" if opponents else ""))
    r = [x["race"] for x in race_grids(run_dir / "actor_best.pt", n, out, opponents)[0]]
    finals = [x["final_position"] for x in r]
    return {"seed": seed, "final P": finals, "median": statistics.median(finals),
            "led after lap 1 or 2": f"{sum(1 in x['position_after_lap'][:2] for x in r)}/{n}",
            "raced every lap": f"{sum(x['end_reason'] == 'max_laps' for x in r)}/{n}",
            "overtakes": [x["overtakes"] for x in r],
            "places gained": [x["places_gained"] for x in r],
            "collisions": [x["collisions"] for x in r]}


def track_rows(actors, runs_dir):
    """Each actor, greedy and alone, on every road track here but Aalborg: 2 laps at most; per
    actor, laps completed and the distance driven before the drive ended (and why)."""
    rows = []
    for xml in sorted(p for p in TRACKS.glob("*.xml") if p.stem != "aalborg" and
                      not p.stem.startswith("car")):
        row = {"track": xml.stem, "length m": f"{train.load_track(str(xml)).length:.0f}"}
        for name, actor in actors.items():
            out = runs_dir / f"track-{xml.stem}-{name}"
            quietly(["--eval", str(actor), "--track", str(xml), "--eval-max-steps", "5000",
                     "--run-dir", str(out)])
            a = json.loads((out / "summary.json").read_text())["alone"]
            row[name] = f"{a['laps']} laps, {a['distance_m']:.0f} m, {a['end_reason']}"
        rows.append(row)
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--runs-dir", type=Path, default=ROOT / "runs",
                   help="holds seed<K>/ (default runs/)")
    p.add_argument("--report", action="store_true", help="only tabulate finished runs; never train")
    p.add_argument("--traffic", action="store_true", help="train.py --traffic's runs instead")
    p.add_argument("--parallel", type=int, default=1, help="trainings at once (1: honest minutes)")
    p.add_argument("--threads", type=int, default=0, help="train.py --threads of each training")
    p.add_argument("--races", type=int, default=0, metavar="N", help="N more races per seed")
    p.add_argument("--opponents", help="--races' field, as train.py --opponents (default: its)")
    p.add_argument("--tracks", action="store_true", help="the actors on the other tracks")
    p.add_argument("--actor", type=Path, help="--tracks drives this actor too")
    p.add_argument("--out", type=Path, help="long tables (default results/seeds.md; --traffic: "
                   "results/traffic-seeds.md)")
    a = p.parse_args(argv)
    if a.parallel < 1 or a.races < 0 or a.threads < 0:
        p.error("--parallel must be >= 1, --races and --threads >= 0")
    prefix = "traffic-seed" if a.traffic else "seed"
    a.out = a.out or ROOT / "results" / ("traffic-seeds.md" if a.traffic else "seeds.md")
    runs = {s: a.runs_dir.resolve() / f"{prefix}{s}" for s in a.seeds}
    if a.report:
        if missing := [str(d) for d in runs.values() if not (d / "summary.json").is_file()]:
            raise SystemExit(f"--report: no finished run in {', '.join(missing)} (run without "
                             f"--report to train)")
    pending = list(runs.items())
    while pending and not a.report:
        batch, pending = pending[:a.parallel], pending[a.parallel:]
        procs = {seed: start_training(seed, run_dir, a.threads, ["--traffic"] * a.traffic)
                 for seed, run_dir in batch}
        procs = {seed: proc for seed, proc in procs.items() if proc is not None}
        try:
            failed = [seed for seed, proc in procs.items() if proc.wait() != 0]
        except KeyboardInterrupt:   # it reached the trainings too: each finishes its episode,
            for proc in procs.values():                              # saves a checkpoint, stops
                proc.wait()
            raise SystemExit("interrupted; the same command resumes the unfinished seeds")
        if failed:
            raise SystemExit(f"the training of seed(s) {failed} failed; see their .log files")
    short = markdown([seed_row(s, d) for s, d in runs.items()])
    text = ["# Default runs of train.py, per seed\n", short,
            "\n## §4.2's claims, measured on each final evaluation (plot.claims)\n",
            markdown([claims_row(s, d) for s, d in runs.items()])]
    if a.races:
        field = a.opponents or "train.PAPER_FIELD"
        text += [f"\n## {a.races} races from 5th per seed's best actor (grids seeded "
                 f"{RACE_SEEDS}-{RACE_SEEDS + a.races - 1}, 3 laps, {field})\n",
                 markdown([races_row(s, d, a.races, a.opponents) for s, d in runs.items()])]
    if a.tracks:
        actors = {f"seed {s} best": d / "actor_best.pt" for s, d in runs.items()}
        actors.update({a.actor.name: a.actor} if a.actor else {})
        text += ["\n## The actors, greedy and alone from the line, on tracks they never saw "
                 "(2 laps at most)\n", markdown(track_rows(actors, a.runs_dir.resolve()))]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    train.save(a.out, "".join(text))
    print(short + f"\n(long tables: {a.out})")


if __name__ == "__main__":
    main()
