"""The figures of §4.2, rebuilt from a run folder written by train.py.

    python plot.py RUN_DIR      # default: the newest folder under runs/, else results/

writes into RUN_DIR, with no display needed:

* fig4_training.png  Figure 4: per training episode, (top) mean speed (km/h) and mean per-step
                     reward, (middle) total distance and total reward, (bottom) variance of the
                     distance from the centre and episode length in steps.
* fig3_track.png     Figure 3(a): the track with start line and direction and the greedy lap's
                     path coloured by speed; below it, speed, throttle and brake along the lap
                     against the track's curvature (where the car lifts off before corners).
* fig5_overtake.png  Figure 5: 12 consecutive top-down frames around a real overtake in the
                     compete-mode race (ours blue, the car passed orange).
* race.gif           one lap of the race, top down.
"""
import argparse
import csv
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: works on a machine with no display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.animation import FuncAnimation, PillowWriter  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from torcs_env import CAR_LENGTH, CAR_WIDTH  # noqa: E402
from train import load_track  # noqa: E402

OURS, PASSED, OTHERS = "tab:blue", "tab:orange", "0.55"
COMMITTED_RUN = Path(__file__).resolve().parent / "results" / "seed2"


# ---------------------------------------------------------------------------
# Reading a run folder
# ---------------------------------------------------------------------------

def read_episodes(run_dir):
    path = run_dir / "episodes.csv"
    if not path.is_file():
        raise SystemExit(f"{run_dir}: no episodes.csv; is this a train.py run folder?")
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise SystemExit(f"{path}: no episodes recorded yet")
    cols = ("episode", "mean_speed_kmh", "mean_step_reward", "distance_m", "total_reward",
            "var_dist_from_center_m2", "steps")
    try:
        return {c: np.array([float(r[c]) for r in rows]) for c in cols}
    except (KeyError, ValueError) as e:
        raise SystemExit(f"{path}: malformed episodes.csv ({e})")


def config_of(run_dir):
    path = run_dir / "config.json"
    if not path.is_file():
        raise SystemExit(f"{run_dir}: no config.json; is this a train.py run folder?")
    return json.loads(path.read_text())


def load_npz(path):
    return dict(np.load(path)) if path.is_file() else None


# ---------------------------------------------------------------------------
# Figure 4: training curves
# ---------------------------------------------------------------------------

def paired_axes(ax, x, left, right, left_label, right_label):
    ax.plot(x, left, color="tab:blue", lw=1)
    ax.set_ylabel(left_label, color="tab:blue")
    twin = ax.twinx()
    twin.plot(x, right, color="tab:red", lw=1)
    twin.set_ylabel(right_label, color="tab:red")


def fig4_training(ep, out):
    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    x = ep["episode"]
    paired_axes(axes[0], x, ep["mean_speed_kmh"], ep["mean_step_reward"],
                "mean speed (km/h)", "mean reward per step")
    paired_axes(axes[1], x, ep["distance_m"], ep["total_reward"],
                "total distance (m)", "total reward")
    paired_axes(axes[2], x, ep["var_dist_from_center_m2"], ep["steps"],
                "var. dist. from centre (m$^2$)", "episode length (steps)")
    axes[2].set_xlabel("episode")
    axes[0].set_title("Model performance in episodes (paper Figure 4)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------
# Figure 3: the track and the greedy lap
# ---------------------------------------------------------------------------

def draw_track(ax, track):
    for edge in (track.left, track.right):
        closed = np.vstack([edge, edge[:1]])
        ax.plot(closed[:, 0], closed[:, 1], color="0.25", lw=0.8)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def fig3_track(track, alone, out):
    fig = plt.figure(figsize=(9, 10))
    ax = fig.add_axes([0.05, 0.38, 0.9, 0.58])
    draw_track(ax, track)
    x0, y0, h0 = track.point_at(0.0)
    normal = np.array([-np.sin(h0), np.cos(h0)]) * track.width / 2
    ax.plot([x0 - normal[0], x0 + normal[0]], [y0 - normal[1], y0 + normal[1]], "k", lw=3)
    ax.annotate("", xy=(x0 + 60 * np.cos(h0), y0 + 60 * np.sin(h0)), xytext=(x0, y0),
                arrowprops=dict(arrowstyle="->", lw=2))
    ax.text(x0, y0 - 25, "start", ha="center")
    ax.set_title(f"{track.name}: {track.length:.0f} m; greedy drive coloured by speed")
    if alone is None:
        fig.savefig(out, dpi=110)
        plt.close(fig)
        return
    lap = alone["lap"] == 0                      # the first lap
    pose, v = alone["pose"][lap], alone["speed_kmh"][lap]
    sc = ax.scatter(pose[:, 0], pose[:, 1], c=v, s=6, cmap="viridis", zorder=3)
    fig.colorbar(sc, ax=ax, shrink=0.6, label="speed (km/h)")

    s = alone["s"][lap]
    a = alone["action"][lap]
    ax2 = fig.add_axes([0.08, 0.06, 0.8, 0.26])
    v_top = max(float(v.max()), 1.0)
    ax2.plot(s, v / v_top, label=f"speed / {v_top:.0f} km/h", color="tab:blue")
    ax2.plot(s, a[:, 1], label="throttle", color="tab:green", lw=0.9)
    ax2.plot(s, a[:, 2], label="brake", color="tab:red", lw=0.9)
    kappa = np.abs(track.curvature_at(s))
    ax2.fill_between(s, 0, kappa / np.abs(track.curvature).max(), color="0.8",
                     label="|curvature| (scaled)")
    ax2.set_xlabel("distance from start (m)")
    ax2.set_xlim(0, track.length)
    ax2.legend(loc="upper right", fontsize=8, ncol=4)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def corner_entries(track, min_curvature=1 / 60):
    """Arc lengths where a corner tighter than 60 m radius begins."""
    tight = np.abs(track.curvature) >= min_curvature
    return track.s[tight & ~np.roll(tight, 1)]


def liftoff_stats(track, alone, before_m=60.0):
    """§4.2's claim that the car lifts off before corners, as numbers from the greedy lap:
    mean throttle and brake in the ``before_m`` metres before each tight corner, against the
    rest of the straights."""
    s, a = alone["s"], alone["action"]
    to_corner = np.min((corner_entries(track)[None, :] - s[:, None]) % track.length, axis=1)
    before = to_corner < before_m
    straight = (np.abs(track.curvature_at(s)) == 0) & ~before
    def mean(x):
        return float(x.mean()) if x.size else float("nan")
    return {"throttle_before_corners": mean(a[before, 1]),
            "throttle_on_straights": mean(a[straight, 1]),
            "brake_before_corners": mean(a[before, 2]),
            "brake_on_straights": mean(a[straight, 2])}


def overtake_places(track, race, after_m=100.0):
    """Where the overtakes happened: in a corner, within ``after_m`` after one, or elsewhere."""
    places = {"in a corner": 0, "after a corner": 0, "elsewhere": 0}
    exits = track.s[(np.abs(track.curvature) > 0) & (np.roll(np.abs(track.curvature), -1) == 0)]
    for step, _ in race["overtakes"]:
        s = race["s"][step]
        since_exit = np.min((s - exits) % track.length)
        if abs(track.curvature_at(s)) > 0:
            places["in a corner"] += 1
        elif since_exit < after_m:
            places["after a corner"] += 1
        else:
            places["elsewhere"] += 1
    return places


# ---------------------------------------------------------------------------
# Figure 5 and the race animation: top-down frames of the compete-mode race
# ---------------------------------------------------------------------------

def car_corners(x, y, yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    hl, hw = CAR_LENGTH / 2, CAR_WIDTH / 2
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    return np.array([x, y]) + local @ np.array([[c, s], [-s, c]])


def race_poses(race):
    """(steps, 10, 3) poses: ours first, then the nine opponents."""
    return np.concatenate([race["pose"][:, None, :], race["opponent_poses"]], axis=1)


def draw_cars(ax, poses, colors):
    patches = []
    for (x, y, yaw), col in zip(poses, colors):
        p = Polygon(car_corners(x, y, yaw), closed=True, fc=col, ec="k", lw=0.5, zorder=4)
        ax.add_patch(p)
        patches.append(p)
    return patches


def fig5_overtake(track, race, dt, out):
    """12 consecutive frames (one action apart) centred on the first overtake after the start's
    first 10 s (passes off the grid are jostling, not overtakes), else on the first one."""
    if race is None or len(race["overtakes"]) == 0:
        return False
    later = [o for o in race["overtakes"] if o[0] * dt >= 10.0]
    step, passed = (later or race["overtakes"])[0]
    poses = race_poses(race)
    frames = np.clip(np.arange(step - 6, step + 6), 0, len(poses) - 1)
    colors = [OURS] + [PASSED if j == passed else OTHERS for j in range(poses.shape[1] - 1)]
    fig, axes = plt.subplots(3, 4, figsize=(12, 9))
    for ax, t in zip(axes.flat, frames):
        draw_track(ax, track)
        draw_cars(ax, poses[t], colors)
        cx, cy = (poses[t, 0, :2] + poses[t, passed + 1, :2]) / 2
        ax.set_xlim(cx - 35, cx + 35)
        ax.set_ylim(cy - 35, cy + 35)
        ax.set_title(f"t = {t * dt:.1f} s, P{int(race['race_pos'][t])}", fontsize=9)
    fig.suptitle("Compete mode: our car (blue) overtakes a competitor (orange)")
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return True


def race_gif(track, race, dt, out, every=2):
    """One lap of the race, every ``every``-th action, the whole track in view."""
    if race is None:
        return False
    poses = race_poses(race)
    first_lap = np.flatnonzero(race["lap"] == 0)
    fig, ax = plt.subplots(figsize=(6, 6))
    draw_track(ax, track)
    colors = [OURS] + [OTHERS] * (poses.shape[1] - 1)
    patches = draw_cars(ax, poses[0], colors)
    title = ax.set_title("")

    def update(t):
        for p, (x, y, yaw) in zip(patches, poses[t]):
            p.set_xy(car_corners(x, y, yaw))
        title.set_text(f"t = {t * dt:5.1f} s   ours P{int(race['race_pos'][t])}")
        return patches

    anim = FuncAnimation(fig, update, frames=first_lap[::every], blit=False)
    anim.save(out, writer=PillowWriter(fps=10))
    plt.close(fig)
    return True


# ---------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------

def default_run_dir():
    """The newest train.py folder under runs/ (a training or an --eval run), else the
    committed run in results/."""
    runs = sorted((p for p in Path("runs").glob("*") if (p / "config.json").is_file()),
                  key=lambda p: (p / "config.json").stat().st_mtime)
    return runs[-1] if runs else COMMITTED_RUN


def main(argv=None):
    p = argparse.ArgumentParser(description="Rebuild the paper's Figures 3-5 from a run folder.")
    p.add_argument("run_dir", nargs="?", type=Path, help="a train.py run folder")
    a = p.parse_args(sys.argv[1:] if argv is None else argv)
    run_dir = a.run_dir or default_run_dir()
    if not run_dir.is_dir():
        raise SystemExit(f"no such run folder: {run_dir}")
    written = []
    if (run_dir / "episodes.csv").is_file():
        fig4_training(read_episodes(run_dir), run_dir / "fig4_training.png")
        written.append("fig4_training.png")
    cfg = config_of(run_dir)
    track, dt = load_track(cfg["track"], source=run_dir / "config.json"), cfg["control_dt"]
    alone = load_npz(run_dir / "eval_alone.npz")
    fig3_track(track, alone, run_dir / "fig3_track.png")
    written.append("fig3_track.png")
    race = load_npz(run_dir / "eval_race.npz")
    if alone is not None:
        stats = liftoff_stats(track, alone)
        print("greedy drive, throttle/brake before corners vs on straights: "
              + ", ".join(f"{k} {v:.2f}" for k, v in stats.items()))
    if race is not None:
        print("overtakes: " + ", ".join(f"{k} {v}" for k, v in overtake_places(track, race).items()))
    if fig5_overtake(track, race, dt, run_dir / "fig5_overtake.png"):
        written.append("fig5_overtake.png")
    if race_gif(track, race, dt, run_dir / "race.gif"):
        written.append("race.gif")
    print(f"wrote to {run_dir}: " + ", ".join(written))


if __name__ == "__main__":
    main()
