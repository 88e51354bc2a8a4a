"""benchmarks/traffic_races.py's reading of races (README, "Beyond the paper: racing in traffic"):
when our collisions came and where the car nearest ours was then, and how races ended.
Hand-made recordings; no race is driven."""
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import traffic_races as traffic  # noqa: E402


def recording(path, yaw, near, collisions, control_dt=0.2):
    """Ours at the origin heading yaw; car 0 at near[t] (x, y) at step t, car 1 50 m off."""
    (path / "config.json").write_text(json.dumps({"control_dt": control_dt}))
    steps = len(collisions)
    np.savez(path / "eval_race.npz", pose=np.tile([0.0, 0.0, yaw], (steps, 1)),
             opponent_poses=np.stack([[[*xy, 0.0], [0.0, 50.0, 0.0]] for xy in near]),
             race_distances=np.zeros((steps, 3)), collisions=np.array(collisions))


def test_collision_moments_time_each_collision_and_place_the_nearest_car(tmp_path):
    # car 0: 4.7 m ahead (nose to tail), then beside (0.5 m on, 2 m across), then 4.7 m behind
    near = [(4.7, 0.0), (4.7, 0.0), (4.7, 0.0), (0.5, 2.0), (0.5, 2.0), (-4.7, 0.0)]
    recording(tmp_path, 0.0, near, [0, 1, 1, 3, 3, 4])   # one at step 1, two at 3, one at 5
    moments = traffic.collision_moments(tmp_path)
    assert [w for _, w in moments] == ["ahead", "beside", "beside", "behind"]
    np.testing.assert_allclose([t for t, _ in moments], [0.4, 0.8, 0.8, 1.2])
    # heading the other way, the car at +4.7 m is behind ours; a first-step collision counts;
    # the time in the race's own steps
    recording(tmp_path, np.pi, near, [2, 2, 2, 2, 2, 2], control_dt=0.5)
    assert traffic.collision_moments(tmp_path) == [(0.5, "behind")] * 2


def test_endings_count_how_the_races_ended_most_often_first():
    races = [{"end_reason": e} for e in ("off_track", "no_progress", "max_laps", "no_progress")]
    assert traffic.endings(races) == "no_progress 2, off_track 1, max_laps 1"


def test_stall_neighbours_place_the_cars_near_ours_when_a_race_ended_without_progress(tmp_path):
    # ours heading +y (yaw pi/2): car 0 3 m behind it at the end, car 1 50 m off (too far)
    recording(tmp_path, np.pi / 2, [(0.0, 20.0), (0.0, -3.0)], [0, 0])
    for end, cars in (("no_progress", ["behind"]), ("off_track", [])):
        assert traffic.stall_neighbours(tmp_path, {"end_reason": end}) == cars
    assert traffic.where_is((0.0, 0.0, np.pi / 2), (1.0, 3.0)) == "ahead"
    assert traffic.where_is((0.0, 0.0, np.pi / 2), (-2.0, 2.0)) == "beside"
