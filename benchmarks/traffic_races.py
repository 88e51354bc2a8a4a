"""Beyond the paper: the traffic actor (python traffic.py) against the paper's actor, side by
side on the same race grids.

    python benchmarks/traffic_races.py [--actors results/actor_aalborg.pt results/actor_traffic.pt ...]
                                 [--races 10] [--gif]

Each actor races from 5th, 3 laps, on the grids seeded 1000.. (``--eval --seed 1000
--eval-episodes N`` of train.py, or of traffic.py for an actor that sees the cars: seeds no
training used), against both fields: torcs_env.PAPER_FIELD (the slower levels) and
default_field(9) (every level). Each evaluation also drives the actor alone from the line
first (2 laps). Per actor and field: our collisions per race (median), races finished (3
laps), how the races ended, places, leading after at most 2 laps; alone, the best lap; when
our collisions came (in the first 20 s, the start and first corners) and where the car
nearest ours was then (ahead of it, beside it, behind it); in the races that ended without
progress, where the cars near ours were when it stopped. The first two actors are drawn per
race in results/traffic.png; --gif writes the second actor's first race as
results/traffic_race.gif. Tables in results/traffic.md; the races' folders in
runs/traffic-races/.
"""
import argparse
import contextlib
import hashlib
import io
import json
import statistics
import sys
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import traffic  # noqa: E402
import train  # noqa: E402
import viewer  # noqa: E402
from ddpg import DDPG  # noqa: E402
from torcs_env import CAR_LENGTH, PAPER_FIELD, default_field, load_track  # noqa: E402
from train_seeds import RACE_SEEDS, markdown  # noqa: E402

FIELDS = {"paper field": ",".join(PAPER_FIELD), "default field": ",".join(default_field(9))}
EARLY_S = 20.0      # s: the start and the first corners, where the field is still bunched
STALL_NEAR_M = 15.0  # m: a car this near ours when it stopped was one it waited for


def label(actor):
    """The actor file's path, from the project's folder if it lies in it."""
    return str(actor.resolve().relative_to(ROOT)) if actor.resolve().is_relative_to(ROOT) \
        else str(actor)


def races(actor, field, n, runs_dir):
    """The n evaluations of ``actor`` against ``field`` (and their folders), in a folder named
    by the file's content hash, so that files of the same name never share one."""
    digest = hashlib.sha256(actor.read_bytes()).hexdigest()[:12]
    out = runs_dir / f"{actor.stem}-{digest}-{field.replace(' ', '-')}"
    sees_cars = DDPG.read_file(actor, DDPG.ACTOR_FILE)["obs_dim"] > traffic.ROAD_INPUTS
    with contextlib.redirect_stdout(io.StringIO()):        # the tables only
        (traffic if sees_cars else train).main(
            ["--eval", str(actor), "--mode", "compete", "--seed", str(RACE_SEEDS),
             "--eval-episodes", str(n), "--run-dir", str(out), "--opponents", FIELDS[field]])
    folders = [out / f"eval{i}" for i in range(n)] if n > 1 else [out]
    return [json.loads((d / "summary.json").read_text()) for d in folders], folders


def where_is(pose, xy):
    """Where a car whose centre is at xy is from ours at pose (x, y, yaw): "ahead" if more than
    half a car length ahead of ours along our heading, "behind" if as far behind, else
    "beside". (Race distances would not do: a car lapping ours is a lap ahead.)"""
    x, y, yaw = pose
    along = (np.asarray(xy) - (x, y)) @ (np.cos(yaw), np.sin(yaw))
    return "ahead" if along > CAR_LENGTH / 2 else "behind" if along < -CAR_LENGTH / 2 \
        else "beside"


def collision_moments(folder):
    """Each of our collisions in a race: its time (s), and where the car nearest ours was then
    (where_is), from the race's recording and config."""
    race = np.load(folder / "eval_race.npz")
    dt = json.loads((folder / "config.json").read_text())["control_dt"]
    new, moments = np.diff(race["collisions"], prepend=0), []
    for t in np.flatnonzero(new):
        others = race["opponent_poses"][t, :, :2]
        nearest = others[np.argmin(np.hypot(*(others - race["pose"][t, :2]).T))]
        moments += [((t + 1) * dt, where_is(race["pose"][t], nearest))] * int(new[t])
    return moments


def stall_neighbours(folder, summary):
    """Where the cars within STALL_NEAR_M of ours were (where_is) at the last step of a race
    that ended without progress (its summary says): what our car waited for; [] for any other
    race."""
    if summary["end_reason"] != "no_progress":
        return []
    race = np.load(folder / "eval_race.npz")
    pose, others = race["pose"][-1], race["opponent_poses"][-1, :, :2]
    return [where_is(pose, xy) for xy in others if np.hypot(*(xy - pose[:2])) < STALL_NEAR_M]


def endings(races):
    """How the races ended, most often first: "max_laps 3, no_progress 7"."""
    return ", ".join(f"{k} {n}" for k, n in Counter(r["end_reason"] for r in races).most_common())


def row(actor, field, summaries, folders):
    r = [s["race"] for s in summaries]
    moments = [m for d in folders for m in collision_moments(d)]
    where = [w for _, w in moments]
    stalled = [w for x, d in zip(r, folders) for w in stall_neighbours(d, x)]
    finished = [x["end_reason"] == "max_laps" for x in r]
    collisions = [x["collisions"] for x in r]
    return {"actor": label(actor), "field": field,
            "collisions": collisions, "median": statistics.median(collisions),
            "finished": f"{sum(finished)}/{len(r)}", "ended": endings(r),
            "final P": [x["final_position"] for x in r],
            "led after lap 1 or 2": f"{sum(1 in x['position_after_lap'][:2] for x in r)}/{len(r)}",
            "best lap alone s": round(summaries[0]["alone"]["best_lap_s"] or 0.0, 1) or "-",
            f"collisions in the first {EARLY_S:g} s": f"{sum(t <= EARLY_S for t, _ in moments)}"
                                                      f"/{len(moments)}",
            "car nearest: ahead / beside / behind": " / ".join(
                str(where.count(k)) for k in ("ahead", "beside", "behind")),
            f"no-progress ends, cars within {STALL_NEAR_M:g} m: ahead / beside / behind":
                " / ".join(str(stalled.count(k)) for k in ("ahead", "beside", "behind"))}


def figure(rows, path):
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(2, 2, figsize=(11, 6), sharex=True)
    for (field_rows, ax_row) in zip([[r for r in rows if r["field"] == f] for f in FIELDS], axes):
        x = np.arange(len(field_rows[0]["collisions"]))
        for k, (r, colour) in enumerate(zip(field_rows, ("tab:gray", "tab:blue"))):
            ax_row[0].bar(x + (k - 0.5) * 0.4, r["collisions"], 0.4, color=colour, label=r["actor"])
            ax_row[1].bar(x + (k - 0.5) * 0.4, r["final P"], 0.4, color=colour, label=r["actor"])
        ax_row[0].set(ylabel=f"{field_rows[0]['field']}\ncollisions in the race")
        ax_row[1].set(ylabel="final place (1 = won)", ylim=(len(PAPER_FIELD) + 1.5, 0.5))
    for ax in axes[1]:
        ax.set(xlabel=f"race grid (seed {RACE_SEEDS} + k)", xticks=x)
    axes[0][0].legend()
    fig.suptitle("Racing in traffic: the paper's actor and the traffic actor on the same grids, "
                 "3 laps from 5th")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--actors", nargs="+", type=Path, default=[
        ROOT / "results" / "actor_aalborg.pt", ROOT / "results" / "actor_traffic.pt"])
    p.add_argument("--races", type=int, default=10)
    p.add_argument("--gif", action="store_true", help="the second actor's first race, as a GIF")
    p.add_argument("--runs-dir", type=Path, default=ROOT / "runs" / "traffic-races")
    a = p.parse_args(argv)
    if missing := [str(x) for x in a.actors if not x.is_file()]:
        p.error(f"--actors: no such file: {', '.join(missing)}")
    if len(a.actors) < 2 or a.races < 1:
        p.error("--actors needs two files at least (the first two are drawn), --races 1 or more")
    rows, first_race = [], None
    for actor in a.actors:
        for field in FIELDS:
            summaries, folders = races(actor, field, a.races, a.runs_dir)
            rows.append(row(actor, field, summaries, folders))
            if actor == a.actors[1] and first_race is None:
                first_race = folders[0]
    text = markdown(rows)
    train.save(ROOT / "results" / "traffic.md",
               "# The paper's actor and the traffic actor on the same grids\n\n"
               f"`python benchmarks/traffic_races.py --races {a.races}`\n\n" + text)
    figure([r for r in rows if r["actor"] in (label(a.actors[0]), label(a.actors[1]))],
           ROOT / "results" / "traffic.png")
    if a.gif:
        cfg = json.loads((first_race / "config.json").read_text())
        viewer.race_gif(load_track(cfg["track"]), dict(np.load(first_race / "eval_race.npz")),
                        ROOT / "results" / "traffic_race.gif")
    print(text + "\n(results/traffic.md, results/traffic.png)")


if __name__ == "__main__":
    main()
