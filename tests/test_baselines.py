"""benchmarks/baselines.py's rules (README, "Against SB3's TD3 and SAC"): SB3's learners get
train.py's episode starts, and the ablations' stopping rule. No training: SB3 is not needed."""
import sys
from pathlib import Path

import numpy as np
import pytest

import train

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import baselines  # noqa: E402


def rows_lapping(laps):
    """Evaluation rows, 1,000 steps apart, lapping (1) or not (0); lap k takes 130 - 5k s."""
    return [{"env_steps": 1000 * (k + 1), "train_s": 30.0 * (k + 1), "laps": n,
             "best_lap_s": 130.0 - 5 * k if n else None, "distance_m": 5000.0 if n else 300.0}
            for k, n in enumerate(laps)]


def test_sb3_resets_start_where_train_py_starts_its_episodes():
    cfg = train.TrainConfig(seed=4)
    env = baselines.TrainStarts(baselines.make_env(cfg, 50, 1), cfg)
    for episode in (1, 2, 3):
        _, info = env.reset(seed=123, options={"start_s": 0.0})     # the caller's are ignored
        _, start = train.training_start(cfg, env.unwrapped.track, episode)
        assert info["distFromStart"] == pytest.approx(start["start_s"], abs=1e-6)
        assert info["speedX"] == pytest.approx(start["start_speed_kmh"], abs=1e-3)
    # resumed at episode 2, its next reset is episode 3's
    resumed = baselines.TrainStarts(baselines.make_env(cfg, 50, 1), cfg, episode=2)
    assert resumed.reset()[1]["distFromStart"] == pytest.approx(info["distFromStart"], abs=1e-6)


def test_an_ablation_stops_after_five_lapping_evaluations_in_a_row():
    laps = [0, 1, 1, 0, 1, 1, 1, 1, 1, 0, 1]
    assert not baselines.lapped_in_a_row(rows_lapping(laps[:8]))
    assert baselines.lapped_in_a_row(rows_lapping(laps[:9]))
    # a full-length run is cut at the 9th evaluation, the 5th in a row
    assert [r["env_steps"] for r in baselines.cut_as_ablation(rows_lapping(laps))][-1] == 9000
    never = rows_lapping([1, 1, 1, 1, 0] * 3)
    assert baselines.cut_as_ablation(never) == never


def test_the_summary_counts_from_the_evaluations():
    s = baselines.summary(rows_lapping([0, 0, 1, 0, 1, 1]), within_s=112.0)
    assert s["first lap"] == (3000, 90.0)                # the 3rd evaluation: 120 s
    assert s["first within 1.1x best"] == (5000, 150.0)  # 110 s, the first under 112
    assert s["best lap s"] == 105.0
    assert s["lapped"] == "3/6" and s["laps at the end"] and s["steps"] == 6000
    none = baselines.summary(rows_lapping([0, 0]), within_s=np.inf)
    assert none["first lap"] is None and none["best lap s"] is None and not none["laps at the end"]
