"""§4.2's figures, drawn from train.py's run folders, and the measured checks of its claims.

python plot.py [RUN_DIR ...] [--out DIR]; RUN_DIR: the newest runs/*/, else results/seed*; Figure
5 overlays every run, Figures 3 and 4 draw the first. Into RUN_DIR if under runs/, else into
runs/plots/<its name>/ (committed files stay as committed), or into --out DIR, it writes:
    fig3_track.png     Figure 3 (ours; the paper's is four screenshots): the fastest greedy lap
                       coloured by speed on the map; its speed and pedals against the corners
    fig4_overtake.png  Figure 4: 12 frames of our car (blue) passing a competitor (orange)
    fig5_training.png  Figure 5, "Model performance in episodes": the paper's rows (mean speed,
                       total distance, var. of the distance from the centre) beside reward per
                       step, total reward and steps; one line per RUN_DIR (seed)
and prints §4.2's claims, measured: lift-off before corners, where the overtakes that held
were (in all, and after our first lap: the first lap's are mostly passes off the grid).
"""
import argparse
import csv
import json
import sys
from pathlib import Path

import matplotlib
matplotlib.use("Agg")  # files only: no display needed
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from torcs_env import CAR_LENGTH, CAR_WIDTH, load_track  # noqa: E402

RUNS = Path("runs")            # train.py's run folders, relative to where it runs, as train.py's
RESULTS = Path(__file__).resolve().parent / "results"
CONFIG_KEYS = ("track", "control_dt", "overtake_hold_s", "seed")   # all the figures need
OURS, PASSED, OTHERS = "tab:blue", "tab:orange", "0.6"
CORNER_RADIUS_M = 100.0  # corners: arcs tighter than this (Aalborg's are 12-67 m, its bends 123+)
BEFORE_M, AFTER_M = 60.0, 100.0  # ours (§4.2 gives none): "before": to a corner's entry; "after"
PANELS = (("mean_speed_kmh", "(top) mean speed (km/h)"),
          ("mean_step_reward", "reward per step (eq. 10 - kappa Vx|steer|)"),
          ("distance_m", "(mid) total distance (m)"), ("total_reward", "total reward"),
          ("var_dist_from_center_m2", "(bottom) var. dist. from centre (m$^2$; the paper: m)"),
          ("steps", "episode length (steps)"))        # Figure 5, row by row

# -------- Reading a run folder -------------------------------------------------------------------
def read_table(path):
    """A CSV file as columns: floats (empty: nan) where every value is a number, else strings."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    columns = {k: np.array([r[k] for r in rows]) for k in (rows[0] if rows else {})}
    for k, values in columns.items():
        try:
            columns[k] = np.array([float(v) if v else np.nan for v in values])
        except ValueError:
            pass                                   # a column of words: end_reason, mode
    return columns

def read_run(run_dir):
    """A run folder's config (CONFIG_KEYS; old folders' other keys are ignored), its episodes
    (None in an --eval folder) and final drives (None until the run has ended)."""
    path = run_dir / "config.json"
    try:
        cfg = json.loads(path.read_text())
        run = {"dir": run_dir, "cfg": {k: cfg[k] for k in CONFIG_KEYS}}
    except (OSError, ValueError, KeyError, TypeError) as e:  # no file, no JSON, no such key
        raise SystemExit(f"{path}: no train.py run folder's config ({type(e).__name__}: {e})")
    path = run_dir / "episodes.csv"
    episodes = run["episodes"] = read_table(path) if path.is_file() else None
    if episodes is not None and (missing := {c for c, _ in PANELS} - set(episodes)):
        raise SystemExit(f"{path}: not train.py's episodes (no {', '.join(sorted(missing))})")
    for name in ("alone", "race"):
        path = run_dir / f"eval_{name}.npz"
        run[name] = dict(np.load(path)) if path.is_file() else None
    return run
# -------- Corners, and Figure 3 (ours): the greedy lap -------------------------------------------
def in_corner(track, s):
    return np.abs(track.curvature_at(s)) > 1 / CORNER_RADIUS_M

def corners(track):
    """(entries, exits): the arc lengths (m, on a 1 m grid) where the corners begin and end."""
    s = np.arange(0.0, track.length, 1.0)
    tight = in_corner(track, s)
    return s[tight & ~np.roll(tight, 1)], s[~tight & np.roll(tight, 1)]

def distance_to_next(s, marks, length):
    """For each arc length s (array), how far on along the track the next of marks is."""
    return np.min([(m - s) % length for m in marks] + [np.full_like(s, np.inf)], axis=0)

def distance_since_last(s, marks, length):
    """For each arc length s (array), how far back along the track the last of marks is."""
    return np.min([(s - m) % length for m in marks] + [np.full_like(s, np.inf)], axis=0)

def fastest_lap(lap):
    """The finished lap (0: the first) of the fewest steps, None if none. lap[t] counts the laps
    done at step t: lap j is the steps where lap == j, the last value's a lap under way."""
    if lap.max() < 1:
        return None
    return min(range(int(lap.max())), key=lambda j: np.count_nonzero(lap == j))

def draw_track(ax, track):
    for edge in (track.left, track.right):
        ax.plot(*np.vstack([edge, edge[:1]]).T, color="0.3", lw=0.8)
    ax.set_aspect("equal")

def fig3_track(track, alone):
    """Figure 3 (ours, not the paper's four screenshots): the map, where the line is and the
    final evaluation's fastest greedy lap coloured by speed; below, that lap's pedals and speed
    along the track, the corners grey and the BEFORE_M before them gold."""
    fig = plt.figure(figsize=(10, 12))
    ax = fig.add_axes([0.08, 0.43, 0.8, 0.52])
    draw_track(ax, track)
    x0, y0, h0 = track.point_at(0.0)
    ax.annotate("start", xy=(x0 + 80 * np.cos(h0), y0 + 80 * np.sin(h0)), xytext=(x0, y0 - 40),
                arrowprops=dict(arrowstyle="->", lw=2), ha="center")   # from the line onwards
    best = fastest_lap(alone["lap"])
    drive = alone["lap"] == (0 if best is None else best)    # no lap finished: all of lap 0
    which = "no lap finished" if best is None else f"lap {best + 1}, the fastest"
    ax.set_title(f"Figure 3 (ours): {track.name}, {track.length:.0f} m\nthe final evaluation's "
                 f"greedy drive from the line at rest: {which}")
    pose, v, a, s = (alone[key][drive] for key in ("pose", "speedX", "action", "distFromStart"))
    fig.colorbar(ax.scatter(pose[:, 0], pose[:, 1], c=v, s=6, cmap="viridis", zorder=3), ax=ax,
                 shrink=0.7, label="speed (km/h)")
    pedals = fig.add_axes([0.08, 0.05, 0.78, 0.3])
    grid = np.arange(0.0, track.length, 1.0)
    pedals.fill_between(grid, 0, 1.05 * in_corner(track, grid), color="0.88", step="mid", lw=0,
                        label=f"corner (R < {CORNER_RADIUS_M:.0f} m)")
    for i, entry in enumerate(corners(track)[0]):
        pedals.axvspan(entry - BEFORE_M, entry, color="gold", alpha=0.35, lw=0,
                       label=None if i else f"{BEFORE_M:.0f} m before a corner")
    pedals.plot(s, a[:, 1], color="tab:green", lw=0.9, label="throttle")
    pedals.plot(s, a[:, 2], color="tab:red", lw=0.9, label="brake")
    pedals.set(ylabel="pedal (0-1)", xlabel="distance from the start line (m)",
               xlim=(0, track.length))
    pedals.legend(loc="lower left", bbox_to_anchor=(0, 1), ncol=4, fontsize=8, frameon=False)
    speed = pedals.twinx()                   # on the right: the speed, in our car's blue
    speed.plot(s, v, color=OURS)
    speed.set_ylabel("speed (km/h), blue")
    return fig
# -------- §4.2's claims, measured on the recorded drives -----------------------------------------
def overtake_places(track, s):
    """How many of the arc lengths s lie in a corner, within AFTER_M after one, elsewhere."""
    corner = in_corner(track, s)
    after = ~corner & (distance_since_last(s, corners(track)[1], track.length) < AFTER_M)
    return {"in_corner": int(corner.sum()), "after_corner": int(after.sum()),
            "elsewhere": int((~corner & ~after).sum())}

def claims(track, alone, race):
    """Mean throttle and brake in the BEFORE_M before corners and on straights (no curvature, not
    before a corner); where the overtakes that held happened, in all and after our first lap."""
    out = {}
    if alone is not None:
        s, a = alone["distFromStart"] % track.length, alone["action"]
        to_corner = distance_to_next(s, corners(track)[0], track.length)   # to the next entry
        before = ~in_corner(track, s) & (to_corner < BEFORE_M)
        straight = (track.curvature_at(s) == 0) & ~before
        for name, i in (("throttle", 1), ("brake", 2)):
            out[f"{name}_before_corners"] = a[before, i].mean() if before.any() else np.nan
            out[f"{name}_on_straights"] = a[straight, i].mean() if straight.any() else np.nan
    if race is not None:
        steps = race["overtakes"][:, 0]
        s = race["distFromStart"][steps] % track.length
        out["overtakes"] = overtake_places(track, s)
        out["overtakes_after_lap_1"] = overtake_places(track, s[race["lap"][steps] >= 1])
    return out

def print_claims(c, where, hold_s):
    print(f"§4.2's claims, measured on {where}:")
    if "throttle_before_corners" in c:
        print(f"  lifts off before corners? mean throttle {c['throttle_before_corners']:.2f} in "
              f"the {BEFORE_M:.0f} m before them, {c['throttle_on_straights']:.2f} on straights; "
              f"brake {c['brake_before_corners']:.2f} and {c['brake_on_straights']:.2f}")
    for key, which in (("overtakes", "in all"), ("overtakes_after_lap_1", "after our first lap")):
        if (n := c.get(key)) is not None:
            print(f"  overtakes held {hold_s:g} s, {which}: {sum(n.values())}; {n['in_corner']} "
                  f"in a corner, {n['after_corner']} within {AFTER_M:.0f} m after one, "
                  f"{n['elsewhere']} elsewhere")
# -------- Figure 4: the overtake, top-down -------------------------------------------------------
def car_corners(yaw):
    """The corners, in turn, of a CAR_LENGTH x CAR_WIDTH car heading yaw, about its CG (m)."""
    c, s = np.cos(yaw), np.sin(yaw)
    body = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * [CAR_LENGTH / 2, CAR_WIDTH / 2]
    return body @ [[c, s], [-s, c]]

def top_down(ax, track, poses, colors, centre, size_m):
    """A size_m square view round centre: the track's edges and each car a CAR_LENGTH x
    CAR_WIDTH rectangle at its pose (x, y, yaw of its CG)."""
    draw_track(ax, track)
    for (x, y, yaw), color in zip(poses, colors):
        ax.add_patch(Polygon(car_corners(yaw) + [x, y], fc=color, ec="k", lw=0.4, zorder=4))
    (cx, cy), half = centre, size_m / 2
    ax.set(xlim=(cx - half, cx + half), ylim=(cy - half, cy + half), xticks=[], yticks=[])

def fig4_overtake(track, race, dt, hold_s, stride=2):
    """12 frames, stride steps apart, around the last overtake that held, wherever it came (the
    paper's follows an S-curve; the first are passes off the grid); without one, the start."""
    step, passed = race["overtakes"][-1] if len(race["overtakes"]) else (0, None)
    poses = np.concatenate([race["pose"][:, None], race["opponent_poses"]], axis=1)  # ours 1st
    colors = [OURS] + [PASSED if j == passed else OTHERS for j in range(poses.shape[1] - 1)]
    fig, axes = plt.subplots(3, 4, figsize=(12, 9.5))
    for ax, t in zip(axes.flat, np.clip(step + stride * np.arange(-6, 6), 0, len(poses) - 1)):
        cars = [0] if passed is None else [0, passed + 1]        # ours and the passed car
        cx, cy = poses[t, cars, :2].mean(axis=0)
        top_down(ax, track, poses[t], colors, (cx, cy), 60.0)
        h = track.point_at(float(race["distFromStart"][t]))[2]      # the direction of travel
        ax.arrow(cx - 22, cy + 22, 8 * np.cos(h), 8 * np.sin(h), head_width=2, color="k")
        ax.set_title(f"t = {t * dt:.1f} s, ours P{int(race['racePos'][t])}", fontsize=9)
    fig.suptitle(f"Figure 4: compete mode, our car (blue) overtakes the "
                 f"{race['opponent_skills'][passed]} in orange and stays ahead {hold_s:g} s\n"
                 f"frames {stride * dt:.1f} s apart, 60 m across, arrow: direction of travel"
                 if passed is not None else f"Figure 4: no overtake held {hold_s:g} s: the start")
    fig.tight_layout()
    return fig

# -------- Figure 5: training curves --------------------------------------------------------------
def fig5_training(runs, track):
    """One line per run, labelled "seed N"; on the distance panel one lap (the training's bound)."""
    fig, axes = plt.subplots(3, 2, figsize=(12, 10), sharex=True)
    for i, run in enumerate(runs):
        for ax, (col, ylabel) in zip(axes.flat, PANELS):
            ax.plot(run["episodes"]["episode"], run["episodes"][col], color=f"C{i}", lw=0.8,
                    label=f"seed {run['cfg']['seed']}")
            ax.set_ylabel(ylabel)
    axes[1, 0].axhline(track.length, color="0.4", lw=0.6, label=f"one lap ({track.length:.0f} m)")
    axes[1, 0].legend(fontsize=8)
    plt.setp(axes[2], xlabel="training episode")
    fig.suptitle(f"Figure 5: Model performance in episodes (training mode, {track.name})")
    fig.tight_layout()
    return fig
# -------- Command line ---------------------------------------------------------------------------
def default_run_dirs():
    """The newest train.py folder in runs/, else the committed results/seed* one."""
    made = sorted(RUNS.glob("*/config.json"), key=lambda p: p.stat().st_mtime)
    found = made[-1:] or sorted(RESULTS.glob("seed*/config.json"))[:1]
    if not found:
        raise SystemExit("no run folder in runs/ or results/: give RUN_DIR")
    return [found[0].parent]

def output_dir(run_dir, out=None):
    """--out, else run_dir if under runs/, else runs/plots/<its name>/ (results/seed1 stays)."""
    if out is None and run_dir.resolve().is_relative_to(RUNS.resolve()):
        return run_dir
    return out or RUNS / "plots" / run_dir.resolve().name

def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("run_dirs", nargs="*", type=Path, metavar="RUN_DIR")
    p.add_argument("--out", type=Path, metavar="DIR")
    args = p.parse_args(argv)
    runs = [read_run(d) for d in args.run_dirs or default_run_dirs()]
    first, cfg = runs[0], runs[0]["cfg"]
    track = load_track(cfg["track"])       # its errors name the file
    out, written = output_dir(first["dir"], args.out), []
    out.mkdir(parents=True, exist_ok=True)
    dt, hold_s = cfg["control_dt"], cfg["overtake_hold_s"]
    def write(fig, name):
        fig.savefig(out / name, dpi=100)
        plt.close(fig)
        written.append(name)
    if curves := [r for r in runs if r["episodes"] is not None]:
        write(fig5_training(curves, track), "fig5_training.png")
    if first["alone"] is not None:
        write(fig3_track(track, first["alone"]), "fig3_track.png")
    if first["race"] is not None:
        write(fig4_overtake(track, first["race"], dt, hold_s), "fig4_overtake.png")
    print(f"wrote to {out}: {', '.join(written) or 'nothing (no episodes, no drives)'}")
    print_claims(claims(track, first["alone"], first["race"]), first["dir"], hold_s)

if __name__ == "__main__":
    main(sys.argv[1:])
