"""plot.py (§4.2, Figures 3-5): the four files of a run folder, and the measured claims."""
import numpy as np
import pytest
from PIL import Image

import plot
import train
from torcs_env import Track

TINY = ["--episodes", "2", "--max-episode-steps", "40", "--eval-max-steps", "30",
        "--total-steps", "400", "--threads", "1", "--ddpg", "hidden1=32", "--ddpg", "hidden2=64"]


def test_plot_draws_the_four_files_of_tiny_runs(tmp_path, capsys):
    for seed in (3, 4):
        train.main(TINY + ["--seed", str(seed), "--run-dir", str(tmp_path / f"seed{seed}")])
    first = tmp_path / "seed3"
    plot.main([str(first), str(tmp_path / "seed4")])          # Figure 5 draws both seeds
    for f in ("fig5_training.png", "fig3_track.png", "fig4_overtake.png", "race.gif"):
        assert (first / f).stat().st_size > 10_000, f
    assert not (tmp_path / "seed4" / "fig5_training.png").exists()
    race_steps = len(np.load(first / "eval_race.npz")["pose"])
    assert Image.open(first / "race.gif").n_frames == -(-race_steps // 5)
    out = capsys.readouterr().out
    assert "§4.2's claims, measured on" in out and "overtakes held 3 s" in out


def test_plot_names_a_folder_that_is_no_run(tmp_path):
    with pytest.raises(SystemExit, match="no config.json"):
        plot.main([str(tmp_path)])
    (tmp_path / "config.json").write_text('{"track": "aalborg", "learning_rate": 3}')
    with pytest.raises(SystemExit, match="config.json: not a train.py config"):
        plot.main([str(tmp_path)])
    (tmp_path / "config.json").write_text('{"track": "aalborg", "seed": 0}')
    (tmp_path / "episodes.csv").write_text("episode,steps\n1,20\n")
    with pytest.raises(SystemExit, match="episodes.csv: .*not train.py's"):
        plot.main([str(tmp_path)])


def test_claims_measure_lift_off_braking_and_where_overtakes_happen():
    track = Track.aalborg()
    # Aalborg from the line: straight to 179.9 m, a 12.2 m hairpin to 195.9 m, straight to
    # 287.3 m, a 192 m bend (no corner) to 337.6 m, straight, a 15.2 m corner from 365.0 m;
    # it ends with 178 m of straight after a 66.9 m corner.
    s = np.array([10, 50, 90, 130, 150, 170, 320, 340, 360.0])
    throttle = np.array([1, 1, 1, 0, 0, 0, 0.2, 0.2, 0.2])
    brake = np.array([0, 0, 0, 0, 0.5, 0.5, 0, 0.5, 0.5])
    alone = {"distFromStart": s, "action": np.column_stack([0 * s, throttle, brake])}
    race = {"distFromStart": np.array([185, 250, track.length - 60]),
            "overtakes": np.array([[0, 3], [1, 5], [2, 7]])}
    c = plot.claims(track, alone, race)
    assert c["throttle_before_corners"] == pytest.approx(0.1)       # the 6 steps < 60 m before
    assert c["throttle_on_straights"] == pytest.approx(1.0)         # 10, 50 and 90 m
    assert c["brake_before_corners"] == pytest.approx(2 / 6) and c["brake_on_straights"] == 0
    assert c["braking_with_throttle"] == pytest.approx(0.5)         # 340 and 360 of 4 braking
    assert (c["overtakes_in_corner"], c["overtakes_after_corner"], c["overtakes_elsewhere"]) \
        == (1, 1, 1)


def test_quarters_average_each_quarter_of_the_episodes(capsys):
    # 8 episodes: quarters of 2; speeds 10, 20, ..., 80 average 15, 35, 55, 75
    episodes = {"episode": np.arange(1, 9), "mean_speed_kmh": 10.0 * np.arange(1, 9),
                "mean_step_reward": np.ones(8),
                "var_dist_from_center_m2": np.r_[4.0, 2.0, [1.0] * 6]}
    plot.print_quarters(episodes)
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].endswith("15.00, 35.00, 55.00, 75.00")
    assert lines[2].endswith("3.00, 1.00, 1.00, 1.00")
