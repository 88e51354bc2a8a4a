"""train.py and plot.py end to end (§4.1-4.2): tiny runs in a temporary folder."""
import csv
import json

import pytest

import plot
import torcs_env
import train

# Small networks keep these end-to-end runs to seconds; the paper's sizes are tested in test_ddpg.
TINY = ["--episodes", "2", "--min-steps", "0", "--max-episode-steps", "40",
        "--eval-max-steps", "30", "--seed", "3",
        "--ddpg", "hidden1=32", "--ddpg", "hidden2=64", "--ddpg", "num_threads=1"]


def rows_of(run_dir, drop=("wall_s",)):
    with open(run_dir / "episodes.csv", newline="") as f:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(f)]


def run(tmp_path, name, *extra):
    run_dir = tmp_path / name
    train.main(TINY + ["--run-dir", str(run_dir), *extra])
    return run_dir


def test_smoke_train_then_plot(tmp_path):
    run_dir = run(tmp_path, "smoke")
    for f in ("config.json", "episodes.csv", "evals.csv", "checkpoint.pt", "actor_best.pt",
              "actor_last.pt", "summary.json", "summary.txt", "eval_alone.npz",
              "eval_race.npz"):
        assert (run_dir / f).is_file(), f
    rows = rows_of(run_dir, drop=())
    assert [r["episode"] for r in rows] == ["1", "2"]
    assert list(rows[0]) == train.CSV_COLUMNS
    assert int(rows[-1]["env_steps"]) == sum(int(r["steps"]) for r in rows)
    assert all(0 < int(r["steps"]) <= 40 for r in rows)
    race = json.loads((run_dir / "summary.json").read_text())["race"]
    # from 5th on the grid: the 4 cars that start ahead, by skill
    assert race["start_position"] == 5 and len(race["ahead_at_start"]) == 4
    assert set(race["ahead_at_start"]) <= set(train.PAPER_FIELD)     # the default field
    plot.main([str(run_dir)])
    for f in ("fig4_training.png", "fig3_track.png"):
        assert (run_dir / f).stat().st_size > 10_000, f


def test_seeded_runs_repeat_exactly(tmp_path):
    assert rows_of(run(tmp_path, "a")) == rows_of(run(tmp_path, "b"))


def test_resume_continues_steps_and_csv(tmp_path):
    straight = rows_of(run(tmp_path, "straight", "--episodes", "4"))
    part = run(tmp_path, "part")                                   # 2 episodes
    train.main(["--resume", str(part), "--episodes", "4"])
    resumed = rows_of(part)
    assert [r["episode"] for r in resumed] == ["1", "2", "3", "4"]
    # The checkpoint holds everything (networks, optimisers, buffer, noise and RNG state), so
    # the resumed episodes are the ones an uninterrupted run drives, step for step.
    assert resumed == straight


def test_min_steps_extends_a_run_of_short_episodes(tmp_path):
    rows = rows_of(run(tmp_path, "floor", "--min-steps", "100", "--max-episode-steps", "20"))
    steps = [int(r["env_steps"]) for r in rows]
    # past the 2 episodes asked for, and no further than the first episode that reaches 100
    assert len(rows) > 2 and steps[-1] >= 100 and steps[-2] < 100
    cfg = train.TrainConfig(episodes=200, min_steps=20_000, total_steps=60_000)
    assert not train.run_done(cfg, 200, 19_999) and train.run_done(cfg, 200, 20_000)
    assert not train.run_done(cfg, 199, 59_999) and train.run_done(cfg, 3, 60_000)


def test_bad_flags_give_clear_errors(tmp_path, capsys):
    with pytest.raises(SystemExit):
        train.main(["--episodes", "0"])
    assert "--episodes must be positive" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train.main(["--min-steps", "-1"])
    assert "--min-steps must be >= 0" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="neither 'aalborg' nor"):
        train.main(TINY + ["--track", str(tmp_path / "nope.xml"), "--run-dir", str(tmp_path / "x")])
    with pytest.raises(SystemExit, match="missing config.json"):
        train.main(["--resume", str(tmp_path)])
    with pytest.raises(SystemExit):
        train.main(["--ddpg", "no_such_field=1"])
    assert "FIELD one of" in capsys.readouterr().err


def test_eval_rejects_a_corrupt_checkpoint(tmp_path):
    bad = tmp_path / "actor.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(SystemExit, match="--eval"):
        train.main(["--eval", str(bad), "--run-dir", str(tmp_path / "e")])


def test_opponents_flag_sets_the_race_field(tmp_path, capsys):
    args = train.parse_args(["--opponents", "novice,rookie,novice,rookie,novice"])
    cfg = train.TrainConfig(opponents=args.opponents)
    # through config.json and back, as --resume reads it
    cfg = train.TrainConfig(**json.loads(json.dumps(train.dataclasses.asdict(cfg))))
    env = train.make_env(cfg, torcs_env.Track.aalborg(), "compete", 10, 1)
    assert env.n_opponents == 5
    assert sorted(env.opponent_skill_names) == ["novice"] * 3 + ["rookie"] * 2
    # the default: §4.2's field of the three slowest levels; None: the environment's own field
    paper = train.make_env(train.TrainConfig(), env.track, "compete", 10, 1)
    assert sorted(paper.opponent_skill_names) == sorted(["amateur", "rookie", "novice"] * 3)
    own = train.make_env(train.TrainConfig(opponents=None), env.track, "compete", 10, 1)
    assert own.opponent_skill_names == torcs_env.default_field(9) and "pro" in own.opponent_skill_names
    for bad in ("pro,pro,pro", "pro,pro,pro,champion"):
        with pytest.raises(SystemExit):
            train.parse_args(["--opponents", bad])
        assert "--opponents: expected 4 to 39" in capsys.readouterr().err
