"""§4.2's figures, drawn from train.py's run folders, and the measured checks of its claims.

    python plot.py [RUN_DIR ...]    # default: the newest folder in runs/, else the one in results/

writes into the (first) run folder, with no display needed:
    fig5_training.png  Figure 5, "Model performance in episodes": the paper's three rows of
                       training curves, one line per RUN_DIR (seed)
    fig3_track.png     Figure 3: Aalborg, the greedy lap coloured by speed; speed, throttle and
                       brake along it against the track's curvature
    fig4_overtake.png  Figure 4: 12 frames of our car (blue) passing a competitor (orange)
    race.gif           the race from 5th, following our car
and prints the measured checks of §4.2's claims: does the car lift off before corners, does it
brake with the throttle still open, where do its overtakes happen.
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
from PIL import Image  # noqa: E402

from torcs_env import CAR_LENGTH, CAR_WIDTH  # noqa: E402
from train import TrainConfig, load_track  # noqa: E402

OURS, PASSED, OTHERS = "tab:blue", "tab:orange", "0.6"
CORNER_RADIUS_M = 100.0  # corners: arcs tighter than this (Aalborg's are 12-67 m, its bends 123+)
BEFORE_M, AFTER_M = 60.0, 100.0  # "before a corner": its last 60 m; "after": 100 m past its exit
PANELS = [("mean_speed_kmh", "(top) mean speed (km/h)"),      # Figure 5's rows, the paper's
          ("mean_step_reward", "mean reward per step (eq. 10, m/s)"),
          ("distance_m", "(mid) total distance (m)"), ("total_reward", "total reward (m/s·steps)"),
          ("var_dist_from_center_m2", "(bottom) var. dist. from centre (m$^2$)"),
          ("steps", "episode length (steps)")]

# -------- Reading a run folder -------------------------------------------------------------------
def read_table(path):
    """A CSV file as columns: float arrays where every value parses, else strings."""
    def column(values):
        try:
            return np.array([float(v) if v else np.nan for v in values])
        except ValueError:
            return np.array(values)
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {k: column([r[k] for r in rows]) for k in (rows[0] if rows else {})}

def read_run(run_dir):
    """What a run folder holds: its config, episodes and evals (None in an --eval folder) and
    the final evaluation's drives (None until the run has ended)."""
    if not (run_dir / "config.json").is_file():
        raise SystemExit(f"{run_dir}: no config.json; not a train.py run folder")
    try:
        cfg = TrainConfig(**json.loads((run_dir / "config.json").read_text()))
    except (TypeError, ValueError) as e:
        raise SystemExit(f"{run_dir / 'config.json'}: not a train.py config ({e})")
    run = {"dir": run_dir, "cfg": cfg}
    for name in ("episodes", "evals"):
        path = run_dir / f"{name}.csv"
        run[name] = read_table(path) if path.is_file() else None
    needed = {"episode", "end_reason", "epsilon"} | {col for col, _ in PANELS}
    if run["episodes"] is not None and (missing := needed - set(run["episodes"])):
        raise SystemExit(f"{run_dir / 'episodes.csv'}: no episodes, or not train.py's (no "
                         f"{', '.join(sorted(missing))})")
    for name in ("alone", "race"):
        path = run_dir / f"eval_{name}.npz"
        run[name] = dict(np.load(path)) if path.is_file() else None
    return run

# -------- Figure 5: training curves --------------------------------------------------------------

def fig5_training(runs, track, out):
    """One line per run; dashed: the first episode the one-lap bound ended (from there it caps
    distance, reward and steps), dotted: where epsilon reaches 0; on the distance panel the
    greedy selection drives of evals.csv."""
    fig, axes = plt.subplots(3, 2, figsize=(12, 10), sharex=True)
    for i, run in enumerate(runs):
        ep, ev, color, seed = run["episodes"], run["evals"], f"C{i}", f"seed {run['cfg'].seed}"
        marks = [(ep["episode"][ep["end_reason"] == "max_laps"][:1], "--", "first episode the "
                  "lap bound ended"), (ep["episode"][ep["epsilon"] <= 0][:1], ":", "epsilon is 0")]
        for ax, (col, ylabel) in zip(axes.flat, PANELS):
            ax.plot(ep["episode"], ep[col], color=color, lw=0.8, label=seed)
            for x, style, what in marks:
                for x in x:
                    ax.axvline(x, color=color, ls=style, lw=1.2, label=f"{seed}: {what} ({x:.0f})")
            ax.set_ylabel(ylabel)
        if ev:
            axes[1, 0].scatter(ev["episode"], ev["distance_m"], s=8, marker="x", color=color,
                               alpha=0.5, label=f"{seed}: greedy selection drives (evals.csv)")
    axes[1, 0].axhline(track.length, color="0.4", lw=0.6, label=f"one lap ({track.length:.0f} m)")
    for ax in axes[2]:
        ax.set_xlabel("training episode")
    handles, labels = axes[1, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False)
    cfg = runs[0]["cfg"]
    among = ("training mode" if not cfg.traffic else "among cars" if cfg.traffic_share == 1
             else "among cars and alone")
    fig.suptitle(f"Figure 5: Model performance in episodes ({among}, {track.name})")
    fig.tight_layout(rect=(0, 0.01 + 0.018 * -(-len(labels) // 3), 1, 0.97))
    fig.savefig(out, dpi=100)
    plt.close(fig)

# -------- Figure 3: the track and the greedy lap -------------------------------------------------
def corners(track):
    """Arc lengths (m) on a 1 m grid, whether each is in a corner, and the corners' entries and
    exits."""
    s = np.arange(0.0, track.length, 1.0)
    tight = np.abs(track.curvature_at(s)) > 1 / CORNER_RADIUS_M
    return s, tight, s[tight & ~np.roll(tight, 1)], s[~tight & np.roll(tight, 1)]

def draw_track(ax, track):
    for edge in (track.left, track.right):
        ax.plot(*np.vstack([edge, edge[:1]]).T, color="0.3", lw=0.8)
    ax.set_aspect("equal")

def fig3_track(track, alone, out):
    """The map, with start line and direction, and the final evaluation's fastest greedy lap
    coloured by speed; below it speed, throttle and brake along that lap, against curvature."""
    fig = plt.figure(figsize=(10, 12))
    ax = fig.add_axes([0.08, 0.43, 0.8, 0.52])
    draw_track(ax, track)
    x0, y0, h0 = track.point_at(0.0)
    n = np.array([-np.sin(h0), np.cos(h0)]) * track.width / 2
    ax.plot([x0 - n[0], x0 + n[0]], [y0 - n[1], y0 + n[1]], "k", lw=3)
    ax.annotate("start", xy=(x0 + 80 * np.cos(h0), y0 + 80 * np.sin(h0)), xytext=(x0, y0 - 40),
                arrowprops=dict(arrowstyle="->", lw=2), ha="center")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    laps = int(alone["lap"].max())
    if laps:                            # the fastest lap: the fewest steps
        k = 1 + int(np.argmin([np.sum(alone["lap"] == j) for j in range(laps)]))
        lap, which = alone["lap"] == k - 1, (f"greedy lap {k} of {laps} (the fastest) of the "
                                             f"final evaluation, from the start line at rest")
    else:
        lap, which = alone["lap"] == 0, "the final evaluation's greedy drive (it laps no lap)"
    ax.set_title(f"Figure 3: {track.name}, {track.length:.0f} m\n{which}")
    pose, v, a, s = (alone[key][lap] for key in ("pose", "speedX", "action", "distFromStart"))
    sc = ax.scatter(pose[:, 0], pose[:, 1], c=v, s=6, cmap="viridis", zorder=3)
    fig.colorbar(sc, ax=ax, shrink=0.7, label="speed (km/h)")
    grid, tight, entries, _ = corners(track)
    speed_ax = fig.add_axes([0.08, 0.23, 0.78, 0.14])
    pedal_ax = fig.add_axes([0.08, 0.05, 0.78, 0.14], sharex=speed_ax)
    speed_ax.plot(s, v, color="tab:blue", label="speed")
    speed_ax.set_ylabel("speed (km/h)")
    kappa = speed_ax.twinx()
    kappa.fill_between(grid, 0, np.abs(track.curvature_at(grid)), color="0.85", label="|curvature|")
    kappa.set_ylabel("|curvature| (1/m)")
    speed_ax.set_zorder(kappa.get_zorder() + 1)
    speed_ax.patch.set_visible(False)
    pedal_ax.plot(s, a[:, 1], color="tab:green", lw=0.9, label="throttle")
    pedal_ax.plot(s, a[:, 2], color="tab:red", lw=0.9, label="brake")
    pedal_ax.fill_between(grid, 0, 1.05 * tight, color="0.88", step="mid",
                          label=f"corner (R < {CORNER_RADIUS_M:.0f} m)")
    for i, e in enumerate(entries):
        pedal_ax.axvspan(e - BEFORE_M, e, color="gold", alpha=0.35, lw=0,
                         label=None if i else f"{BEFORE_M:.0f} m before a corner")
    pedal_ax.set_ylabel("pedal (0-1)")
    pedal_ax.set_xlabel("distance from the start line (m)")
    pedal_ax.set_xlim(0, track.length)
    for panel, twin in ((speed_ax, kappa), (pedal_ax, None)):
        handles = [h for axis in (panel, twin) if axis for h in axis.get_legend_handles_labels()[0]]
        panel.legend(handles=handles, loc="lower left", bbox_to_anchor=(0, 1), ncol=4,
                     fontsize=8, frameon=False)
    fig.savefig(out, dpi=100)
    plt.close(fig)

# -------- §4.2's claims, measured on the recorded drives -----------------------------------------
def claims(track, alone, race):
    """Throttle and brake in the 60 m before each corner against the straights; the share of
    braking steps (brake > 0.1) with the throttle still open (> 0.1); where the overtakes that
    held happened: in a corner, within 100 m after one, or elsewhere."""
    grid, tight, entries, exits = corners(track)
    out = {}
    if alone is not None:
        s, a = alone["distFromStart"], alone["action"]
        at = np.searchsorted(grid, s % track.length, side="right") - 1
        to_corner = np.min((entries[None] - s[:, None]) % track.length, axis=1, initial=np.inf)
        before = to_corner < BEFORE_M
        straight = (np.abs(track.curvature_at(s)) == 0) & ~before & ~tight[at]
        braking = a[:, 2] > 0.1
        mean = lambda x: float(x.mean()) if x.size else np.nan   # noqa: E731 (no steps: nan)
        for name, i in (("throttle", 1), ("brake", 2)):
            out[f"{name}_before_corners"] = mean(a[before & ~tight[at], i])
            out[f"{name}_on_straights"] = mean(a[straight, i])
        out["braking_with_throttle"] = mean(a[braking, 1] > 0.1)
    if race is not None:
        s = race["distFromStart"][race["overtakes"][:, 0]] % track.length
        in_corner = tight[np.searchsorted(grid, s, side="right") - 1]
        after = np.min((s[:, None] - exits[None]) % track.length, axis=1, initial=np.inf) < AFTER_M
        out.update(overtakes_in_corner=int(in_corner.sum()),
                   overtakes_after_corner=int((after & ~in_corner).sum()),
                   overtakes_elsewhere=int((~after & ~in_corner).sum()))
    return out

def print_quarters(episodes):
    """§4.2's curves rise and level off: Figure 5's speed, reward per step and variance of the
    distance from the centre, each averaged over the run's four quarters of episodes."""
    quarters = np.array_split(np.arange(len(episodes["episode"])), 4)
    for col, label in (("mean_speed_kmh", "mean speed (km/h)"),
                       ("mean_step_reward", "mean reward per step"),
                       ("var_dist_from_center_m2", "variance of the distance from the centre")):
        means = ", ".join(f"{episodes[col][q].mean():.2f}" for q in quarters)
        print(f"  {label}, by quarters of the episodes: {means}")

def print_claims(c, where, hold_s):
    print(f"§4.2's claims, measured on {where}:")
    if "throttle_before_corners" in c:
        print(f"  lifts off before corners? mean throttle {c['throttle_before_corners']:.2f} in "
              f"the {BEFORE_M:.0f} m before corners (R < {CORNER_RADIUS_M:.0f} m) against "
              f"{c['throttle_on_straights']:.2f} on straights; brake "
              f"{c['brake_before_corners']:.2f} against {c['brake_on_straights']:.2f}")
        print(f"  brakes with the throttle open? {c['braking_with_throttle']:.0%} of braking steps"
              f" (brake > 0.1) have throttle > 0.1")
    if "overtakes_in_corner" in c:
        print(f"  overtakes held {hold_s:g} s: {c['overtakes_in_corner']} in a corner, "
              f"{c['overtakes_after_corner']} within {AFTER_M:.0f} m after one, "
              f"{c['overtakes_elsewhere']} elsewhere")

# -------- Figure 4 and the race: top-down frames -------------------------------------------------
def draw_cars(ax, poses, colors):
    """Each car a CAR_LENGTH x CAR_WIDTH rectangle at its pose (x, y, yaw of its CG)."""
    body = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * [CAR_LENGTH / 2, CAR_WIDTH / 2]
    for (x, y, yaw), color in zip(poses, colors):
        c, s = np.cos(yaw), np.sin(yaw)
        ax.add_patch(Polygon(body @ [[c, s], [-s, c]] + [x, y], fc=color, ec="k", lw=0.4, zorder=4))

def race_poses(race):
    """(steps, 10, 3): ours first, then the opponents."""
    return np.concatenate([race["pose"][:, None], race["opponent_poses"]], axis=1)

def fig4_overtake(track, race, dt, hold_s, out, stride=2):
    """12 frames, stride steps apart, around the first overtake that held after the first 10 s
    (passes off the grid are jostling), else the first; without one, the start."""
    held = [o for o in race["overtakes"] if o[0] * dt >= 10] or list(race["overtakes"])
    step, passed = held[0] if held else (0, -1)
    poses = race_poses(race)
    frames = np.clip(step + stride * np.arange(-6, 6), 0, len(poses) - 1)
    colors = [OURS] + [PASSED if j == passed else OTHERS for j in range(poses.shape[1] - 1)]
    fig, axes = plt.subplots(3, 4, figsize=(12, 9.5))
    for ax, t in zip(axes.flat, frames):
        draw_track(ax, track)
        draw_cars(ax, poses[t], colors)
        cx, cy = poses[t, [0, passed + 1 if held else 0], :2].mean(axis=0)
        ax.set_xlim(cx - 30, cx + 30)
        ax.set_ylim(cy - 30, cy + 30)
        ax.set_xticks([]), ax.set_yticks([])
        heading = track.point_at(float(race["distFromStart"][t]))[2]
        ax.annotate("", xy=(cx - 22 + 8 * np.cos(heading), cy + 22 + 8 * np.sin(heading)),
                    xytext=(cx - 22, cy + 22), arrowprops=dict(arrowstyle="->", lw=1.5))
        ax.plot([cx + 15, cx + 25], [cy - 26, cy - 26], "k", lw=2)
        ax.text(cx + 20, cy - 25, "10 m", ha="center", va="bottom", fontsize=7)
        ax.set_title(f"t = {t * dt:.1f} s, ours P{int(race['racePos'][t])}", fontsize=9)
    fig.suptitle(f"Figure 4: compete mode, our car (blue) overtakes a "
                 f"{race['opponent_skills'][passed]} (orange) and stays ahead {hold_s:g} s; frames "
                 f"{stride * dt:.1f} s apart, arrow: direction of travel" if held else
                 f"Figure 4: no overtake held {hold_s:g} s in this race: its start")
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)

def race_gif(track, race, dt, out, every=5, view_m=70.0):
    """The race, every `every`-th step: the whole track (left) and a view following our car."""
    poses = race_poses(race)
    colors = [OURS] + [OTHERS] * (poses.shape[1] - 1)
    fig = plt.figure(figsize=(8, 4.2), dpi=75)
    whole, near = fig.add_axes([0.01, 0.02, 0.48, 0.86]), fig.add_axes([0.51, 0.02, 0.48, 0.86])
    for ax in (whole, near):
        draw_track(ax, track)
        ax.set_xticks([]), ax.set_yticks([])
    dots = whole.scatter(*poses[0, :, :2].T, s=[40] + [14] * (len(colors) - 1), c=colors, zorder=4)
    text, frames = fig.text(0.5, 0.93, "", ha="center", family="monospace"), []
    for t in range(0, len(poses), every):
        dots.set_offsets(poses[t, :, :2])
        for patch in near.patches[:]:
            patch.remove()
        draw_cars(near, poses[t], colors)
        near.set_xlim(poses[t, 0, 0] - view_m / 2, poses[t, 0, 0] + view_m / 2)
        near.set_ylim(poses[t, 0, 1] - view_m / 2, poses[t, 0, 1] + view_m / 2)
        text.set_text(f"ours (blue): lap {int(race['lap'][t]) + 1}, P{int(race['racePos'][t])}, "
                      f"{race['speedX'][t]:5.1f} km/h   t = {t * dt:5.1f} s")
        fig.canvas.draw()
        rgb = Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[..., :3])
        # one palette for every frame, no dithering: quantizing each frame anew is slow and big
        frames.append(rgb.quantize(palette=frames[0], dither=Image.Dither.NONE) if frames
                      else rgb.quantize(64))
    frames[0].save(out, save_all=True, append_images=frames[1:], duration=100, loop=0)
    plt.close(fig)

# -------- Command line ---------------------------------------------------------------------------
def default_run_dirs():
    """The newest train.py folder in runs/, else the committed one in results/."""
    newest = sorted(Path("runs").glob("*/config.json"), key=lambda p: p.stat().st_mtime)[-1:]
    results = Path(__file__).resolve().parent / "results"
    shipped = sorted(results.glob("*/config.json"))[:1]
    if not newest + shipped:
        raise SystemExit("no run folder in runs/ or results/: give RUN_DIR")
    return [(newest + shipped)[0].parent]

def main(argv=None):
    p = argparse.ArgumentParser(description="Figures 3-5 of §4.2 from train.py run folders.")
    p.add_argument("run_dirs", nargs="*", type=Path, metavar="RUN_DIR",
                   help="run folders; Figure 5 draws each (seed), the rest the first")
    runs = [read_run(d) for d in p.parse_args(argv).run_dirs or default_run_dirs()]
    first, written = runs[0], []
    cfg = first["cfg"]
    track = load_track(cfg.track, f"{first['dir'] / 'config.json'}: track")
    dt, hold_s = cfg.control_dt, cfg.overtake_hold_s
    with_curves = [r for r in runs if r["episodes"] is not None]
    if with_curves:
        fig5_training(with_curves, track, first["dir"] / "fig5_training.png")
        written.append("fig5_training.png")
    if first["alone"] is not None:
        fig3_track(track, first["alone"], first["dir"] / "fig3_track.png")
        written.append("fig3_track.png")
    if first["race"] is not None:
        fig4_overtake(track, first["race"], dt, hold_s, first["dir"] / "fig4_overtake.png")
        race_gif(track, first["race"], dt, first["dir"] / "race.gif")
        written += ["fig4_overtake.png", "race.gif"]
    print(f"wrote to {first['dir']}: {', '.join(written)}")
    print_claims(claims(track, first["alone"], first["race"]), first["dir"], hold_s)
    if first["episodes"] is not None and len(first["episodes"]["episode"]) >= 4:
        print_quarters(first["episodes"])

if __name__ == "__main__":
    main(sys.argv[1:])
