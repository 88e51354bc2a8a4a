"""plot.py (§4.2, Figures 3-5): what each figure draws, the measured claims, where files go.

The run folders here are made by hand, with the files and keys train.py writes (episodes.csv,
evals.csv, config.json with an old run's extra keys, eval_alone.npz, eval_race.npz), so that
every expected value is known before plot.py reads them."""
import csv
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.collections import PathCollection
from matplotlib.colors import to_rgba
from PIL import Image

import plot
import viewer
from torcs_env import Track

ROOT = Path(__file__).resolve().parents[1]
TRACK = Track.aalborg()
DT = 0.2
EPISODES = 8
# Figure 5, as the paper has it: (top), (mid), (bottom) rows; its own curve first in each row
ROWS = [("mean_speed_kmh", "mean_step_reward"), ("distance_m", "total_reward"),
        ("var_dist_from_center_m2", "steps")]
ALONE_LAPS = (30, 20, 25)          # steps of the finished laps; the second is the fastest
RACE_STEPS, PASSED = 60, 6         # our last overtake, at step 40, is of opponent 6
SKILLS = ("amateur",) * 6 + ("rookie",) + ("novice",) * 2      # opponent 6 alone is a rookie


def episode_value(col, k, seed):
    """Each column of episode k its own value, so that a panel drawing another one shows."""
    scale = {"steps": 10, "total_reward": 100, "mean_step_reward": 1, "mean_speed_kmh": 3,
             "distance_m": 50, "var_dist_from_center_m2": -0.2}[col]
    return 20.0 + scale * k + seed


def write_run(folder, seed=3):
    """A finished run's folder: 8 episodes, 2 selection drives, both final drives."""
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps(
        {"track": "aalborg", "mode": "train", "seed": seed, "control_dt": DT,
         "overtake_hold_s": 3.0, "traffic": False, "contact_cost": 0.1, "init_actor": ""}))
    rows = [{**{col: episode_value(col, k, seed) for row in ROWS for col in row}, "episode": k,
             "laps": 0, "best_lap_s": "", "end_reason": "off_track", "env_steps": 10 * k,
             "wall_s": k, "epsilon": 1 - k / 10, "critic_loss": "nan", "actor_loss": "",
             "q_mean": 0.5, "mode": "train", "collisions": 0} for k in range(1, EPISODES + 1)]
    for name, table in (("episodes", rows),
                        ("evals", [{"episode": 2, "distance_m": 80.0, "end_reason": "off_track"},
                                   {"episode": 4, "distance_m": 90.0, "end_reason": "max_laps"}])):
        with open(folder / f"{name}.csv", "w", newline="") as f:
            writer = csv.DictWriter(f, list(table[0]))
            writer.writeheader()
            writer.writerows(table)
    np.savez_compressed(folder / "eval_alone.npz", **alone_drive())
    np.savez_compressed(folder / "eval_race.npz", **race_drive())
    return folder


def alone_drive():
    """ALONE_LAPS round the centreline, then the first step of a lap under way."""
    s = np.concatenate([np.linspace(0, TRACK.length, n, endpoint=False) for n in ALONE_LAPS] +
                       [[0.0]])
    lap = np.repeat(np.arange(len(ALONE_LAPS) + 1), list(ALONE_LAPS) + [1])
    x, y, yaw = TRACK.point_at(s)
    n = len(s)
    return {"action": np.column_stack([np.zeros(n), np.linspace(0, 1, n), np.linspace(1, 0, n)]),
            "pose": np.column_stack([x, y, yaw]), "speedX": 50 + 10 * lap + np.arange(n) / n,
            "trackPos": np.zeros(n), "distFromStart": s, "lap": lap, "racePos": np.ones(n, int)}


def race_drive():
    """Ours at 5 m a step from 100 m; opponent k starts 7 k m further on at 4 m a step, on
    the right of the centreline, so each car is somewhere of its own; ours is past lap 1 from
    step 30 (the recording's lap count, not the track's)."""
    t = np.arange(RACE_STEPS)
    ours_s = 100 + 5.0 * t
    opp_s = 100 + 7.0 * np.arange(1, 10)[None] + 4.0 * t[:, None]
    x, y, yaw = TRACK.point_at(ours_s)
    ox, oy, oyaw = TRACK.point_at(opp_s, -2.0)
    return {"action": np.zeros((RACE_STEPS, 3)), "pose": np.column_stack([x, y, yaw]),
            "speedX": np.full(RACE_STEPS, 90.0), "trackPos": np.zeros(RACE_STEPS),
            "distFromStart": ours_s, "lap": (t >= 30).astype(int),
            "racePos": np.full(RACE_STEPS, 5), "opponent_poses": np.stack([ox, oy, oyaw], -1),
            "race_distances": np.column_stack([ours_s, opp_s]),
            "collisions": np.zeros(RACE_STEPS, int), "overtakes": np.array([[8, 2], [40, PASSED]]),
            "opponent_skills": np.array(SKILLS)}


def corner_spans(track):
    """[start, end] of each corner (radius under 100 m), from the track's vertices and pieces."""
    ends = np.r_[track.s[1:], track.length]
    spans = []
    for i in np.flatnonzero(np.abs(track.curvature) > 1 / 100):
        if spans and np.isclose(spans[-1][1], track.s[i]):
            spans[-1][1] = ends[i]                # the next piece of the same corner
        else:
            spans.append([track.s[i], ends[i]])
    return spans


def test_figure5_panels_hold_the_papers_columns_one_line_per_seed(tmp_path):
    runs = [plot.read_run(write_run(tmp_path / f"s{seed}", seed)) for seed in (3, 4)]
    fig = plot.fig5_training(runs, TRACK)
    axes = np.array(fig.axes[:6]).reshape(3, 2)
    episodes = np.arange(1, EPISODES + 1)
    for row, cols in enumerate(ROWS):
        for j, col in enumerate(cols):
            for seed in (3, 4):
                lines = [ln for ln in axes[row, j].get_lines() if ln.get_label() == f"seed {seed}"]
                assert len(lines) == 1, (col, seed)
                np.testing.assert_array_equal(lines[0].get_xdata(), episodes)
                np.testing.assert_allclose(lines[0].get_ydata(),
                                           [episode_value(col, k, seed) for k in episodes])
    for ax, word in zip(axes[:, 0], ("speed", "distance", "centre")):
        assert word in ax.get_ylabel()
    assert "Model performance in episodes" in fig.get_suptitle()


def test_figure3_is_ours_and_draws_the_fastest_finished_lap(tmp_path):
    alone = alone_drive()
    fig = plot.fig3_track(TRACK, alone)
    fastest = alone["lap"] == 1                    # 20 steps; the last lap's 1 is unfinished
    title = fig.axes[0].get_title()
    assert title.startswith("Figure 3 (ours)") and "lap 2" in title
    dots = [c for c in fig.axes[0].collections if isinstance(c, PathCollection)]
    np.testing.assert_allclose(dots[0].get_offsets(), alone["pose"][fastest, :2])
    lines = {ln.get_label(): ln for ax in fig.axes for ln in ax.get_lines()}
    np.testing.assert_allclose(lines["throttle"].get_xdata(), alone["distFromStart"][fastest])
    np.testing.assert_allclose(lines["throttle"].get_ydata(), alone["action"][fastest, 1])
    assert plot.fastest_lap(np.array([0, 0, 0])) is None            # no lap finished
    assert plot.fastest_lap(np.array([0, 0, 0, 1, 1, 1, 1, 2])) == 0


def test_figure4_marks_the_overtaken_opponent_orange(tmp_path):
    race = race_drive()
    fig = plot.fig4_overtake(TRACK, race, DT, 3.0)
    frames = [ax for ax in fig.axes if ax.get_title().startswith("t = ")]
    assert len(frames) == 12
    for ax in frames:
        t = round(float(re.search(r"t = ([\d.]+) s", ax.get_title()).group(1)) / DT)
        for color, where in ((plot.PASSED, race["opponent_poses"][t, PASSED, :2]),
                             (plot.OURS, race["pose"][t, :2])):
            cars = [p for p in ax.patches if p.get_facecolor() == to_rgba(color)]
            assert len(cars) == 1, ax.get_title()
            np.testing.assert_allclose(cars[0].get_xy()[:4].mean(axis=0), where, atol=1e-9)
    assert "orange" in plot.PASSED and "rookie" in fig.get_suptitle()


def test_claims_measure_a_drive_that_lifts_off_before_corners():
    spans = corner_spans(TRACK)
    s = np.arange(0.5, TRACK.length, 2.0)
    ahead = np.array([min((a - x) % TRACK.length for a, _ in spans) for x in s])
    keep = np.abs(ahead - 60) > 1.5         # not on the edge of a stretch before a corner
    s, ahead = s[keep], ahead[keep]
    cornering = np.array([any(a <= x < b for a, b in spans) for x in s])
    before = ~cornering & (ahead < 60)
    piece = np.searchsorted(TRACK.s, s, side="right") - 1
    straight = (TRACK.curvature[piece] == 0) & ~before
    assert before.sum() > 50 and straight.sum() > 200
    throttle = np.where(before, 0.0, np.where(straight, 1.0, 0.5))
    brake = np.where(before, 0.4, 0.0)
    alone = {"distFromStart": s, "action": np.column_stack([0 * s, throttle, brake])}
    c = plot.claims(TRACK, alone, None)
    assert (c["throttle_before_corners"], c["throttle_on_straights"]) == (0.0, 1.0)
    assert c["brake_before_corners"] == pytest.approx(0.4) and c["brake_on_straights"] == 0.0


def test_overtakes_are_placed_and_counted_in_all_and_after_lap_1():
    spans = corner_spans(TRACK)
    (a, b), ends = spans[0], [end for _, end in spans]
    in_a_corner, after_one = (a + b) / 2, b + 50
    elsewhere = next(x for x in np.arange(0, TRACK.length, 5.0)
                     if not any(a <= x < b for a, b in spans)
                     and min((x - end) % TRACK.length for end in ends) > 110)
    assert not any(a <= after_one < b for a, b in spans)
    race = {"distFromStart": np.zeros(30), "lap": np.repeat([0, 1, 2], 10),
            "overtakes": np.array([[3, 0], [12, 1], [15, 2], [25, 3]])}
    race["distFromStart"][[3, 12, 15, 25]] = in_a_corner, after_one, elsewhere, in_a_corner
    c = plot.claims(TRACK, None, race)       # lap 0: step 3; laps 1-2: the other three
    assert c["overtakes"] == {"in_corner": 2, "after_corner": 1, "elsewhere": 1}
    assert c["overtakes_after_lap_1"] == {"in_corner": 1, "after_corner": 1, "elsewhere": 1}


def test_a_committed_folder_is_drawn_into_runs_plots(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    committed = write_run(tmp_path / "results" / "seed7", seed=7)
    before = {p.name: p.stat().st_mtime_ns for p in committed.iterdir()}
    plot.main([str(committed)])
    assert {p.name: p.stat().st_mtime_ns for p in committed.iterdir()} == before
    drawn = tmp_path / "runs" / "plots" / "seed7"
    assert {p.name for p in drawn.iterdir()} == {"fig3_track.png", "fig4_overtake.png",
                                                 "fig5_training.png"}
    out = capsys.readouterr().out
    assert "in all: 2;" in out and "after our first lap: 1;" in out
    viewer.main([str(committed)])                       # the race as a GIF, beside them
    assert Image.open(drawn / "race.gif").n_frames == len(range(0, RACE_STEPS, 5))
    assert {p.name: p.stat().st_mtime_ns for p in committed.iterdir()} == before


def test_a_run_under_runs_is_drawn_into_itself_and_out_wins(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert plot.output_dir(Path("runs/aalborg-s0")) == Path("runs/aalborg-s0")
    assert plot.output_dir(tmp_path / "runs" / "x" / "eval0") == tmp_path / "runs" / "x" / "eval0"
    assert plot.output_dir(ROOT / "results" / "seed1") == Path("runs/plots/seed1")
    assert plot.output_dir(Path("runs/x"), Path("there")) == Path("there")
    assert plot.output_dir(ROOT / "results" / "seed1", Path("there")) == Path("there")


def test_the_default_folder_is_the_newest_run_else_the_committed_one(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(plot, "RESULTS", tmp_path / "results")
    (tmp_path / "results" / "seed1").mkdir(parents=True)
    (tmp_path / "results" / "seed1" / "config.json").write_text("{}")
    assert plot.default_run_dirs() == [tmp_path / "results" / "seed1"]
    for name, mtime in (("old", 1_000_000), ("new", 2_000_000)):
        (tmp_path / "runs" / name).mkdir(parents=True)
        (tmp_path / "runs" / name / "config.json").write_text("{}")
        os.utime(tmp_path / "runs" / name / "config.json", (mtime, mtime))
    assert plot.default_run_dirs() == [Path("runs") / "new"]


def test_plot_imports_neither_train_nor_torch():
    code = "import sys, plot; print(sorted({'train', 'torch'} & set(sys.modules)))"
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout.strip() == "[]", done.stderr


def test_plot_names_a_folder_that_is_no_run(tmp_path):
    with pytest.raises(SystemExit, match="config.json: no train.py run folder's config"):
        plot.main([str(tmp_path)])
    (tmp_path / "config.json").write_text('{"track": "aalborg", "learning_rate": 3}')
    with pytest.raises(SystemExit, match="config.json: .*KeyError: 'control_dt'"):
        plot.main([str(tmp_path)])
    (tmp_path / "config.json").write_text(
        '{"track": "aalborg", "seed": 0, "control_dt": 0.2, "overtake_hold_s": 3}')
    (tmp_path / "episodes.csv").write_text("episode,steps\n1,20\n")
    with pytest.raises(SystemExit, match="episodes.csv: not train.py's episodes .*distance_m"):
        plot.main([str(tmp_path)])
