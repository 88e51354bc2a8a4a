"""The README's results (§4.2): the default `python train.py` over several seeds, tabulated.

    python benchmarks/train_seeds.py --seeds 0 1 2          # trains what is missing, tabulates
    python benchmarks/train_seeds.py --report               # results/seeds.md from results/seed<K>
    python benchmarks/train_seeds.py --report --races 10    # ... with 10 more races a seed
    python benchmarks/train_seeds.py --report --tracks      # ... with the actors on unseen tracks

Training: seed K's run is the default `python train.py --seed K` in runs/seed<K>/ (log:
runs/seed<K>.log). A seed whose folder holds summary.json has finished and is skipped; one with
a checkpoint is resumed; so an interrupted benchmark continues where it stopped. It never
trains into results/: a finished run's small files (COMMITTED) are copied there by hand, to
results/seed<K>/, and committed.

Report (--report never trains; it reads results/seed<K>/, or --runs-dir's seed<K>/): per
seed, the first training episode that completed a lap and the wall-clock minute it ended, the
run's minutes (its training loop), the best greedy lap and mean speed of the final evaluation,
and its race from 5th: position after each lap, final position, overtakes (held 3 s), places
gained, collisions and how it ended (the reason, and where if before the last lap's end).
The recordings it needs (the paper's claims, measured by plot.claims; where a race ended) it
drives again in memory, train.evaluate's drives with the seed's config.json and actor_best.pt,
and says so if they differ from summary.json. --races N races each seed's best actor from 5th
on N more grids (the grids train.py --eval --seed 1000, 1001, ... races, which no training run
uses; --opponents another field), one row per race; --tracks drives each seed's best actor
(and --actor's) greedily on every road track in ../shared/torcs-tracks but Aalborg. It writes
the tables to results/seeds.md (--out) and nothing else; the short one is printed.
"""
import argparse
import collections
import csv
import dataclasses
import json
import statistics
import subprocess
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import plot  # noqa: E402
import train  # noqa: E402
from ddpg import DDPG  # noqa: E402
from torcs_env import PAPER_FIELD, load_track  # noqa: E402

RESULTS = ROOT / "results"
TRACKS = ROOT.parent / "shared" / "torcs-tracks"
RACE_SEEDS = 1000     # --races' grids: those of train.py --eval --seed 1000, 1001, ...
# A finished run's files that results/seed<K>/ holds (git keeps these, not the checkpoint)
COMMITTED = ("config.json", "episodes.csv", "evals.csv", "summary.json", "actor_best.pt")


# -------- Training -------------------------------------------------------------------------------
def start_training(seed, run_dir, threads):
    """Popen of the seed's train.py (new or resumed); None when it has finished."""
    if (run_dir / "summary.json").is_file():
        return None
    if run_dir.resolve().is_relative_to(RESULTS):
        raise SystemExit(f"{run_dir}: unfinished, and in results/, which holds only finished "
                         f"runs' files: train into runs/ (the default --runs-dir)")
    if (run_dir / "checkpoint.pt").is_file():
        args = ["--resume", str(run_dir)]
    elif (run_dir / "episodes.csv").is_file():
        raise SystemExit(f"{run_dir}: a run that saved no checkpoint yet; delete it to restart")
    else:
        args = ["--seed", str(seed), "--run-dir", str(run_dir)]
    args += ["--threads", str(threads)] if threads else []
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    log = open(run_dir.parent / f"{run_dir.name}.log", "a")
    return subprocess.Popen([sys.executable, "train.py", *args], cwd=ROOT, stdout=log,
                            stderr=subprocess.STDOUT)


def train_seeds(runs, parallel, threads):
    """Trains the unfinished seeds of runs {seed: run folder}, parallel at a time."""
    pending = list(runs.items())
    while pending:
        batch, pending = pending[:parallel], pending[parallel:]
        procs = {seed: start_training(seed, run_dir, threads) for seed, run_dir in batch}
        procs = {seed: proc for seed, proc in procs.items() if proc is not None}
        try:
            failed = [seed for seed, proc in procs.items() if proc.wait() != 0]
        except KeyboardInterrupt:   # it reached the trainings too: each finishes its episode,
            for proc in procs.values():                              # saves a checkpoint, stops
                proc.wait()
            raise SystemExit("interrupted; the same command resumes the unfinished seeds")
        if failed:
            raise SystemExit(f"the training of seed(s) {failed} failed; see their .log files")


# -------- Reading a run folder, driving its actor again ------------------------------------------
def read_config(run_dir):
    """The run's train.TrainConfig, from its config.json."""
    path = run_dir / "config.json"
    try:
        return train.TrainConfig(**json.loads(path.read_text()))
    except (OSError, TypeError, ValueError) as e:
        raise SystemExit(f"{path}: not a config of this train.py ({e}); train the seed again")


def load_actor(path):
    return train.checked(DDPG.load_actor, path, "actor")


def where_it_ended(m, rec, length):
    """How a drive ended: its end reason, and where, unless it drove all its laps; e.g.
    "off_track at 223 m of lap 1". Distances along the race from the line (alone: the
    distance driven from the line)."""
    if m["end_reason"] == "max_laps":
        return f"max_laps ({m['laps']} laps)"
    d = float(rec["race_distances"][-1, 0]) if "race_distances" in rec else m["distance_m"]
    if d < 0:                                   # on the grid, before the line
        return f"{m['end_reason']} {-d:.0f} m before the line"
    lap = int(d // length)
    return f"{m['end_reason']} at {d - lap * length:.0f} m of lap {lap + 1}"


def race(envs, agent, cfg, seed):
    """A race of train.evaluate's: envs["race"] from 5th, reset seed ``seed``, with its report
    (train.race_report). (metrics, recording)."""
    m, rec = train.run_episode(envs["race"], agent, seed)
    train.race_report(m, rec, cfg, envs["race"].unwrapped.opponent_skills)
    return m, rec


def final_evaluation(cfg, agent):
    """train.evaluate's drives, in memory: alone from the line, then the race from 5th."""
    envs = train.make_envs(cfg, load_track(cfg.track))
    alone = train.run_episode(envs["alone"], agent,
                              train.episode_seed(cfg.seed, train.ALONE_EPISODE))
    return alone, race(envs, agent, cfg, train.episode_seed(cfg.seed, train.RACE_EPISODE))


def differences(summary, alone, race_m):
    """Where the drives done again part from the run's summary.json: [] if nowhere."""
    out = []
    for name, now in (("alone", alone), ("race", race_m)):
        was = summary[name]
        for k in ("laps", "end_reason") + (("final_position",) if name == "race" else ()):
            if was[k] != now[k]:
                out.append(f"{name} {k} {was[k]} -> {now[k]}")
        if abs(was["distance_m"] - now["distance_m"]) > 0.5:
            out.append(f"{name} distance {was['distance_m']:.0f} -> {now['distance_m']:.0f} m")
    return out


# -------- Tables ---------------------------------------------------------------------------------
def markdown(rows):
    cols = list(rows[0])
    return "\n".join(["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
                     + ["| " + " | ".join(str(r[c]) for c in cols) + " |" for r in rows]) + "\n"


def seconds(x):
    return f"{x:.1f}" if x else "-"


def field_text(skills):
    """'3 amateur, 3 rookie, 3 novice' of a field's skill names."""
    return ", ".join(f"{n} {name}" for name, n in collections.Counter(skills).items())


def seed_row(seed, run_dir, race_ended):
    with open(run_dir / "episodes.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    summary = json.loads((run_dir / "summary.json").read_text())
    first = next((r for r in rows if int(r["laps"]) >= 1), None)
    alone, race_m = summary["alone"], summary["race"]
    return {"seed": seed, "episodes": len(rows), "steps": rows[-1]["env_steps"],
            "first lap ep": first["episode"] if first else "never",
            "first lap min": f"{float(first['wall_s']) / 60:.1f}" if first else "-",
            "total min": f"{float(rows[-1]['wall_s']) / 60:.1f}",
            "greedy laps": alone["laps"], "best lap s": seconds(alone["best_lap_s"]),
            "mean km/h": f"{alone['mean_speed_kmh']:.1f}",
            "P after each lap": race_m["position_after_lap"], "final P": race_m["final_position"],
            "overtakes": race_m["overtakes"], "places gained": race_m["places_gained"],
            "collisions": race_m["collisions"], "race ended": race_ended}


def claims_row(seed, track, alone_rec, race_rec):
    """plot.claims on the seed's final evaluation: lift-off before corners, where it overtakes."""
    c = plot.claims(track, alone_rec, race_rec)
    where = lambda n: f"{n['in_corner']} / {n['after_corner']} / {n['elsewhere']}"  # noqa: E731
    return {"seed": seed, "throttle before corners": f"{c['throttle_before_corners']:.2f}",
            "throttle on straights": f"{c['throttle_on_straights']:.2f}",
            "brake before corners": f"{c['brake_before_corners']:.2f}",
            "brake on straights": f"{c['brake_on_straights']:.2f}",
            "overtakes in / after a corner / elsewhere": where(c["overtakes"]),
            "the same after our first lap": where(c["overtakes_after_lap_1"])}


def race_rows(seed, cfg, agent, n):
    """n races of the seed's best actor from 5th, on the grids of train.py --eval --seed
    RACE_SEEDS + i: (one row per race, the seed's summary row)."""
    envs = train.make_envs(cfg, load_track(cfg.track))
    length = envs["race"].unwrapped.track.length
    rows, races = [], []
    for i in range(n):
        grid = RACE_SEEDS + i
        m, rec = race(envs, agent, cfg, train.episode_seed(grid, train.RACE_EPISODE))
        races.append(m)
        rows.append({"seed": seed, "grid": grid, "P after each lap": m["position_after_lap"],
                     "final P": m["final_position"], "overtakes": m["overtakes"],
                     "places gained": m["places_gained"], "collisions": m["collisions"],
                     "ended": where_it_ended(m, rec, length)})
    finals = [m["final_position"] for m in races]
    led = sum(1 in m["position_after_lap"][:2] for m in races)
    lapped = sum(m["end_reason"] == "max_laps" for m in races)
    summary = {"seed": seed, "final P": finals, "median": statistics.median(finals),
               "led after lap 1 or 2": f"{led}/{n}", f"drove all {cfg.race_laps} laps":
               f"{lapped}/{n}", "ended otherwise": "; ".join(
                   f"grid {r['grid']}: {r['ended']}" for r in rows
                   if not r["ended"].startswith("max_laps")) or "-"}
    return rows, summary


def track_rows(actors):
    """Each actor {name: (config, agent)}, greedy and alone from the line on every road track
    here but Aalborg, train.evaluate's alone drive of at most its eval_laps (2) and 5000
    steps: how the drive ended, and the distance it drove."""
    rows = []
    for xml in sorted(p for p in TRACKS.glob("*.xml") if p.stem != "aalborg" and
                      not p.stem.startswith("car")):
        track = load_track(str(xml))
        row = {"track": xml.stem, "length m": f"{track.length:.0f}"}
        for name, (cfg, agent) in actors.items():
            c = dataclasses.replace(cfg, track=str(xml), eval_max_steps=5000)
            env = train.make_envs(c, track)["alone"]
            m, rec = train.run_episode(env, agent, train.episode_seed(c.seed, train.ALONE_EPISODE))
            row[name] = f"{where_it_ended(m, rec, track.length)}, {m['distance_m']:.0f} m"
        rows.append(row)
    return rows


def report(runs, races, opponents, tracks, actor):
    """The tables of runs {seed: run folder} as markdown, the notes on drives that part from
    their summary.json, and the short table."""
    configs = {s: read_config(d) for s, d in runs.items()}
    first = configs[next(iter(runs))]
    # One thread, as train.py's runs: the drives done again are then theirs exactly.
    torch.set_num_threads(max(1, first.threads))
    agents = {s: load_actor(d / "actor_best.pt") for s, d in runs.items()}
    ended, claims, notes = {}, [], []
    for s, d in runs.items():
        cfg = configs[s]
        (alone, alone_rec), (race_m, race_rec) = final_evaluation(cfg, agents[s])
        track = load_track(cfg.track)
        claims.append(claims_row(s, track, alone_rec, race_rec))
        summary = json.loads((d / "summary.json").read_text())
        ended[s] = where_it_ended(race_m, race_rec, track.length)
        if diff := differences(summary, alone, race_m):      # the core changed since the run
            ended[s] = f"{summary['race']['end_reason']} (where: not driven again, see below)"
            notes.append(f"seed {s}: driven again, the final evaluation differs from its "
                         f"summary.json ({'; '.join(diff)}); its claims are the drives done "
                         f"again")
    short = markdown([seed_row(s, d, ended[s]) for s, d in runs.items()])
    text = ["# Default runs of train.py, per seed\n", short,
            *[f"\n{note}\n" for note in notes],
            f"\n## §4.2's claims, measured on each final evaluation (plot.claims: the "
            f"{plot.BEFORE_M:.0f} m before each corner; overtakes held "
            f"{first.overtake_hold_s:g} s, 'after' a corner: within "
            f"{plot.AFTER_M:.0f} m of its exit)\n",
            markdown(claims)]
    if races:
        field = tuple(opponents.split(",")) if opponents else None
        per_race, per_seed = [], []
        for s in runs:
            cfg = configs[s] if field is None else dataclasses.replace(configs[s], opponents=field)
            rows, seed_summary = race_rows(s, cfg, agents[s], races)
            per_race += rows
            per_seed.append(seed_summary)
        fields = sorted({field_text(field or c.opponents) for c in configs.values()})
        laps = sorted({c.race_laps for c in configs.values()})
        grids = (f"grids {RACE_SEEDS}-{RACE_SEEDS + races - 1}" if races > 1
                 else f"grid {RACE_SEEDS}")
        text += [f"\n## {races} race{'s' * (races > 1)} from 5th per seed's best actor ({grids}, "
                 f"{' or '.join(map(str, laps))} laps, "
                 f"{' or '.join(fields)})\n", markdown(per_seed),
                 "\nEach race (ended: max_laps when it drove every lap, else why and where it "
                 "stopped):\n\n", markdown(per_race)]
    if tracks:
        actors = {f"seed {s} best": (configs[s], agents[s]) for s in runs}
        if actor:
            actors[actor.name] = (train.TrainConfig(), load_actor(actor))
        text += ["\n## The actors, greedy and alone from the line, on tracks they never saw "
                 f"({first.eval_laps} laps at most)\n", markdown(track_rows(actors))]
    return "".join(text), notes, short


# -------- Command line ---------------------------------------------------------------------------
def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--runs-dir", type=Path, help="holds seed<K>/ (default: results/ with "
                   "--report, else runs/)")
    p.add_argument("--report", action="store_true", help="only tabulate finished runs; never train")
    p.add_argument("--parallel", type=int, default=1, help="trainings at once (1: honest minutes)")
    p.add_argument("--threads", type=int, default=0, help="train.py --threads of each training")
    p.add_argument("--races", type=int, default=0, metavar="N", help="N more races per seed")
    p.add_argument("--opponents", help="--races' field, as train.py --opponents (default: "
                   "each run's, " + field_text(PAPER_FIELD) + ")")
    p.add_argument("--tracks", action="store_true", help="the actors on the other tracks")
    p.add_argument("--actor", type=Path, help="--tracks drives this actor too")
    p.add_argument("--out", type=Path, default=RESULTS / "seeds.md",
                   help="the tables (default results/seeds.md)")
    a = p.parse_args(argv)
    if a.parallel < 1 or a.races < 0 or a.threads < 0:
        p.error("--parallel must be >= 1, --races and --threads >= 0")
    if a.opponents is not None:
        try:
            dataclasses.replace(train.TrainConfig(), opponents=tuple(a.opponents.split(",")))
        except ValueError as e:
            p.error(str(e))
        if len(a.opponents.split(",")) < 4:
            p.error(f"--opponents: at least 4 cars, as ours starts 5th, not {a.opponents!r}")
    if a.actor and not a.tracks:
        p.error("--actor is driven with --tracks only")
    if a.tracks and not any(TRACKS.glob("*.xml")):
        p.error(f"--tracks: no TORCS track files in {TRACKS}")
    runs_dir = (a.runs_dir or (RESULTS if a.report else ROOT / "runs")).resolve()
    runs = {s: runs_dir / f"seed{s}" for s in a.seeds}
    if not a.report:
        train_seeds(runs, a.parallel, a.threads)
    missing = {d: [f for f in COMMITTED if not (d / f).is_file()] for d in runs.values()}
    if missing := {d: m for d, m in missing.items() if m}:
        raise SystemExit("no finished run: " + "; ".join(
            f"{d} has no {', '.join(m)}" for d, m in missing.items())
            + (" (run without --report to train)" if a.report else ""))

    text, notes, short = report(runs, a.races, a.opponents, a.tracks, a.actor)
    for note in notes:
        print(f"note: {note}")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    train.save(a.out, text)
    print(short + f"\n(tables: {a.out})")
    if not a.report and runs_dir != RESULTS:
        print(f"to commit a seed's run: copy {', '.join(COMMITTED)} of {runs_dir}/seed<K> to "
              f"results/seed<K>/")


if __name__ == "__main__":
    main()
