"""benchmarks/traffic.py's reading of a race (README, deviation 15): when our collisions came and
where the car nearest ours was then. A hand-made recording; no race is driven."""
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import traffic  # noqa: E402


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
