"""train.py (§4.1-4.2): the loop, the greedy drives, overtakes, the ETA, resume, the CLI.

End-to-end runs are tiny (40-step episodes, small networks) and take a second or two each."""
import copy
import csv
import json
import os
import re
import shutil
import signal
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import train
from ddpg import DDPG
from torcs_env import PAPER_FIELD, Track, TorcsEnv

# --total-steps: a safety net, should the step floor ever apply to an explicit --episodes
TINY = ["--episodes", "2", "--max-episode-steps", "40", "--eval-max-steps", "30", "--seed", "3",
        "--total-steps", "400", "--threads", "1", "--ddpg", "hidden1=32", "--ddpg", "hidden2=64"]


@pytest.fixture(scope="module")
def aalborg():
    return Track.aalborg()


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """One tiny run's folder, shared by the tests that only read it."""
    return tiny_run(tmp_path_factory.mktemp("tiny"), "run")


def tiny_run(tmp_path, name, *extra):
    train.main(TINY + ["--run-dir", str(tmp_path / name), *extra])
    return tmp_path / name


def rows_of(path, drop=("wall_s",)):
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(f)]


# ---- the training loop stores `terminated`, and the greedy drives do not explore ------------

class ScriptedAgent:
    """Stands in for DDPG in run_episode: one fixed action; its buffer records what is added."""

    def __init__(self, action):
        self.action, self.added = np.asarray(action, np.float32), []
        self.buffer, self.config = self, SimpleNamespace(batch_size=10**9)   # never updates

    def act(self, obs, explore=False):
        return self.action

    def add(self, obs, action, reward, next_obs, terminated):
        self.added.append(bool(terminated))

    def __len__(self):
        return len(self.added)


def test_training_stores_terminated_never_terminated_or_truncated(aalborg):
    # Straight and slow on the axis: the env's step limit truncates the episode, which must
    # still bootstrap, so every stored flag is 0 (`terminated or truncated` would end in 1).
    agent = ScriptedAgent([0.0, 0.3, 0.0])
    m, _ = train.run_episode(TorcsEnv(track=aalborg, max_steps=5), agent, 0, updates_per_step=1)
    assert m["end_reason"] == "max_steps" and agent.added == [False] * 5
    # The run's own step budget cuts an episode the same way.
    agent = ScriptedAgent([0.0, 0.3, 0.0])
    m, _ = train.run_episode(TorcsEnv(track=aalborg), agent, 0, updates_per_step=1, max_steps=4)
    assert m["end_reason"] == "step_budget" and agent.added == [False] * 4
    # Full lock and throttle: off the track, a true end, stored as terminal on the last step only.
    agent = ScriptedAgent([1.0, 1.0, 0.0])
    m, _ = train.run_episode(TorcsEnv(track=aalborg), agent, 0, updates_per_step=1)
    assert m["end_reason"] == "off_track"
    assert agent.added[-1] is True and not any(agent.added[:-1]) and len(agent.added) == m["steps"]


class ObsRecorder:
    """An env that keeps the observations it hands out."""

    def __init__(self, env):
        self.env, self.observations = env, []

    def __getattr__(self, name):
        return getattr(self.env, name)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.observations = [obs]
        return obs, info

    def step(self, action):
        out = self.env.step(action)
        self.observations.append(out[0])
        return out


def test_greedy_drives_do_not_explore(aalborg, tmp_path):
    env = ObsRecorder(TorcsEnv(track=aalborg, max_steps=25))
    agent = DDPG(env.observation_space.shape[0], env.action_space, seed=1, hidden1=16, hidden2=16)
    twin, untouched = copy.deepcopy(agent), copy.deepcopy(agent)
    _, rec = train.run_episode(env, agent, seed=0)
    assert agent.total_steps == 0 and agent.epsilon == 1.0
    # each action is the actor's own mu(s); with epsilon = 1 an exploring one would differ
    greedy = [twin.act(obs, explore=False) for obs in env.observations[:-1]]
    np.testing.assert_array_equal(rec["action"], greedy)
    assert not np.allclose(copy.deepcopy(twin).act(env.observations[0], True), greedy[0])
    # the selection drives too; afterwards the noise RNG draws what it would have drawn
    cfg = train.TrainConfig(eval_max_steps=15)
    rows = train.select_best(agent, train.make_envs(cfg, aalborg)["select"], cfg, tmp_path,
                             {"best_score": None, "episode": 2, "env_steps": 50})
    assert agent.total_steps == 0 and len(rows) == 3
    obs = env.observations[3]
    np.testing.assert_array_equal(agent.act(obs, explore=True), untouched.act(obs, explore=True))


# ---- the selection drives are not the final evaluation's ------------------------------------

def test_tiny_run_writes_the_run_folder(tiny, aalborg):
    run_dir = tiny
    for f in ("config.json", "episodes.csv", "evals.csv", "checkpoint.pt", "trainer_state.json",
              "actor_best.pt", "actor_last.pt", "summary.json", "summary.txt", "eval_alone.npz",
              "eval_race.npz"):
        assert (run_dir / f).is_file(), f
    rows = rows_of(run_dir / "episodes.csv", drop=())
    assert list(rows[0]) == train.EPISODE_COLUMNS
    # --episodes 2 is 2 episodes, although 80 steps are far below the default run's floor
    assert [r["episode"] for r in rows] == ["1", "2"]
    assert json.loads((run_dir / "config.json").read_text())["min_steps"] == 0
    assert int(rows[-1]["env_steps"]) == sum(int(r["steps"]) for r in rows)
    # epsilon at each episode's end: train.py's 10000-step decay, one step per exploring action
    assert [float(r["epsilon"]) for r in rows] == pytest.approx(
        [1 - int(r["env_steps"]) / 10_000 for r in rows])
    evals = rows_of(run_dir / "evals.csv", drop=())
    assert list(evals[0]) == train.EVAL_COLUMNS
    # one evaluation (episode 2): three drives from L/6, L/2, 5L/6, none from the start line
    starts = [float(e["start_m"]) for e in evals]
    np.testing.assert_allclose(starts, [aalborg.length * k / 6 for k in (1, 3, 5)])
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["alone"]["steps"] <= 30 and summary["race"]["start_position"] == 5
    assert set(summary["race"]["ahead_at_start"]) <= set(PAPER_FIELD)
    assert len(summary["race"]["ahead_at_start"]) == 4
    race = np.load(run_dir / "eval_race.npz")
    assert race["overtakes"].shape == (summary["race"]["overtakes"], 2)
    assert sorted(race["opponent_skills"]) == sorted(PAPER_FIELD)
    # our collisions so far, step by step: never fewer, the race's count at the end
    assert len(race["collisions"]) == summary["race"]["steps"]
    assert (np.diff(race["collisions"]) >= 0).all()
    assert race["collisions"][-1] == summary["race"]["collisions"]


def test_default_run_keeps_its_step_floor(tmp_path):
    assert "min_steps" not in train.parse_args([])
    assert train.TrainConfig().min_steps == 20_000 and train.TrainConfig().episodes == 200
    assert train.parse_args(["--episodes", "2"])["min_steps"] == 0
    assert train.parse_args(["--episodes", "2", "--min-steps", "9"])["min_steps"] == 9
    cfg = train.TrainConfig()
    assert not train.run_done(cfg, 200, 19_999) and train.run_done(cfg, 200, 20_000)
    assert not train.run_done(cfg, 199, 59_999) and train.run_done(cfg, 3, 60_000)
    # an explicit floor goes past --episodes, to the first episode that reaches it
    rows = rows_of(tiny_run(tmp_path, "floor", "--min-steps", "60", "--max-episode-steps", "20")
                   / "episodes.csv")
    steps = [int(r["env_steps"]) for r in rows]
    assert len(rows) > 2 and steps[-1] >= 60 > steps[-2]


def test_steer_cost_reaches_the_reward(aalborg):
    # the default run trains on eq. 10 with the steering cost; --steer-cost 0: the paper's alone
    for cost in (train.TrainConfig().steer_cost, 0.0):
        cfg = train.TrainConfig(steer_cost=cost)
        env = train.make_envs(cfg, aalborg)["train"]
        env.reset(seed=0)
        info = env.step([0.5, 1.0, 0.0])[4]
        assert info["reward_terms"]["steering"] == pytest.approx(-cost * info["speedX"] / 3.6 * 0.5)
    assert train.TrainConfig().steer_cost > 0


# ---- overtakes: ahead by race distance, and still ahead 3 s later ---------------------------

def test_an_overtake_counts_once_it_held_3_seconds():
    t = np.arange(100.0)                    # steps of 0.2 s
    ours = 10 * t

    def ahead_of_ours(*spans):              # 5 m ahead during the spans, 5 m behind otherwise
        return ours + np.where(np.any([(t >= a) & (t < b) for a, b in spans], axis=0), 5, -5)
    d = np.column_stack([
        ours,
        ahead_of_ours((0, 20), (25, 40)),   # passed at 20, back ahead at 25 (1 s), passed at 40
        ours - 5,                           # behind all race: never passed
        ahead_of_ours((0, 60), (76, 100)),  # passed at 60, held 60..75: exactly 3 s
        ahead_of_ours((0, 60), (74, 100)),  # passed at 60, back ahead at 74: 2.8 s
    ])
    pos = 1 + (d[:, 1:] > d[:, :1]).sum(axis=1)
    rec = {"race_distances": d, "racePos": pos, "lap": (t >= 50).astype(int)}
    m = {}
    train.race_report(m, rec, train.TrainConfig(), ["a", "b", "c", "d"])
    # a naive count of every change of order would give 4 overtakes here
    assert m["overtake_steps"] == [(40, 0), (60, 2)] and m["overtakes"] == 2
    assert rec["overtakes"].tolist() == [[40, 0], [60, 2]]
    assert (m["start_position"], m["final_position"]) == (4, 3) and m["places_gained"] == 1
    assert m["position_after_lap"] == [int(pos[50])] and m["ahead_at_start"] == ["a", "c", "d"]
    # one held to the end of the race counts, a swap back and forth within 3 s does not
    ahead = np.zeros((30, 1), bool)
    ahead[10:14] = ahead[27:] = True
    assert train.held_passes(ahead, hold_steps=15) == [(27, 0)]


def test_an_overtake_held_one_step_short_of_the_hold_does_not_count():
    # (overtake_hold_s, control_dt, the steps that make the hold), worked out by hand
    for hold_s, dt, n in ((3.0, 0.2, 15), (1.0, 0.1, 10), (0.6, 0.2, 3)):
        t = np.arange(60)
        ours = 10.0 * t
        # we pass both at step 20; car a is back ahead at step 20 + n, hold_s after the pass,
        # so we were last ahead of it (n - 1) dt after, one step short; car b one step later,
        # so we were still ahead of it hold_s after the pass
        short = np.where((t >= 20) & (t < 20 + n), ours - 5, ours + 5)
        held = np.where((t >= 20) & (t < 20 + n + 1), ours - 5, ours + 5)
        d = np.column_stack([ours, short, held])
        rec = {"race_distances": d, "racePos": 1 + (d[:, 1:] > d[:, :1]).sum(axis=1),
               "lap": np.zeros(60, int)}
        m = {}
        train.race_report(m, rec, train.TrainConfig(overtake_hold_s=hold_s, control_dt=dt),
                          ["a", "b"])
        assert m["overtake_steps"] == [(20, 1)] and m["overtakes"] == 1, (hold_s, dt)


# ---- the choice of actor_best.pt: laps, then fewer collisions, then faster or farther ---------

class LabelledAgent:
    """Stands in for DDPG in select_best: actor_best.pt holds the label of the agent saved."""

    def __init__(self):
        self.label = None

    def save_actor(self, path):
        Path(path).write_text(self.label)


def drive(laps=1, collisions=0, lap_s=None, m=None):
    """A selection drive's metrics: a lap of the 3000 m stand-in track in lap_s, or m metres."""
    steps = round(lap_s / 0.2) if lap_s else 400
    return {"laps": laps, "collisions": collisions, "steps": steps,
            "distance_m": 3000.0 if laps else m, "total_reward": 0.0}


def test_select_best_prefers_laps_then_fewer_collisions_then_faster_or_farther(tmp_path,
                                                                                monkeypatch):
    track = SimpleNamespace(length=3000.0)
    env = SimpleNamespace(unwrapped=SimpleNamespace(track=track))
    cfg = train.TrainConfig(control_dt=0.2)
    agent = LabelledAgent()
    # each evaluation: (label, its three drives, the label actor_best.pt holds afterwards)
    lapped = [
        ("first", [drive(lap_s=100)] * 3, "first"),
        ("slower", [drive(lap_s=110)] * 3, "first"),
        ("faster but hits a car", [drive(lap_s=90, collisions=1)] + [drive(lap_s=90)] * 2,
         "first"),
        ("faster", [drive(lap_s=95)] * 3, "faster"),
        ("faster still, a lap short", [drive(lap_s=80)] * 2 + [drive(0, m=200.0)], "faster"),
    ]
    short = [
        ("300 m each", [drive(0, m=300.0)] * 3, "300 m each"),
        ("200 m each", [drive(0, m=200.0)] * 3, "300 m each"),
        ("400 m, one hit", [drive(0, 1, m=400.0)] + [drive(0, m=400.0)] * 2, "300 m each"),
        ("400 m each", [drive(0, m=400.0)] * 3, "400 m each"),
        ("one lap", [drive(lap_s=200)] + [drive(0, m=50.0)] * 2, "one lap"),
    ]
    for evaluations in (lapped, short):
        state = {"best_score": None, "episode": 0, "env_steps": 0}
        for k, (label, drives, best) in enumerate(evaluations):
            queue = list(drives)
            monkeypatch.setattr(train, "run_episode", lambda *args, **kwargs: (queue.pop(0), {}))
            agent.label, state["episode"] = label, 2 * (k + 1)
            rows = train.select_best(agent, env, cfg, tmp_path, state)
            assert not queue and (tmp_path / "actor_best.pt").read_text() == best, label
            assert [r["new_best"] for r in rows] == [int(best == label)] * 3
            assert [r["start_m"] for r in rows] == pytest.approx([500.0, 1500.0, 2500.0])


# ---- the progress line's time left -----------------------------------------------------------

def test_time_left_follows_what_bounds_the_run():
    cfg = train.TrainConfig()      # 200 episodes, on until 20000 steps, at most 60000

    def rows(lengths, seconds):    # episodes.csv rows of episodes this long, lasting so long
        steps, wall = np.cumsum(lengths), np.cumsum(seconds)
        return [{"episode": i + 1, "env_steps": int(s), "wall_s": float(w)}
                for i, (s, w) in enumerate(zip(steps, wall))]
    # 100 short episodes at 50 steps/s: the floor still needs 15000 steps, 300 s
    left, sps = train.time_left(cfg, rows([50] * 100, [1.0] * 100))
    assert sps == pytest.approx(50) and left == pytest.approx(15_000 / 50)
    # then episodes last a lap: 50 left at the last 10's 500 steps at 100 steps/s; the old
    # estimate, elapsed * (1 - done) / done, said 127 s here
    run = rows([50] * 140 + [500] * 10, [1.0] * 140 + [5.0] * 10)
    assert train.time_left(cfg, run) == pytest.approx((50 * 500 / 100, 100))
    # near the step budget: the 60000 - 55500 steps left, not 70 more 2500-step episodes
    run = rows([50] * 110 + [2500] * 20, [1.0] * 110 + [25.0] * 20)
    assert train.time_left(cfg, run) == pytest.approx((4500 / 100, 100))
    # rows read back from episodes.csv (strings, on resume) give the same
    as_text = [{k: str(v) for k, v in r.items()} for r in run]
    assert train.time_left(cfg, as_text) == train.time_left(cfg, run)


# ---- resume: an interrupted run continues exactly --------------------------------------------

def ctrl_c_in_episode(monkeypatch, episode, times=1, sig=signal.SIGINT):
    """Presses Ctrl-C (or sends sig) `times` times at the start of a training episode."""
    real, count = train.run_episode, []

    def run_episode(env, agent, seed, options=None, updates_per_step=0, max_steps=None):
        if updates_per_step:
            count.append(1)
            for _ in range(times if len(count) == episode else 0):
                os.kill(os.getpid(), sig)
        return real(env, agent, seed, options, updates_per_step, max_steps)
    monkeypatch.setattr(train, "run_episode", run_episode)


def test_ctrl_c_then_resume_gives_the_uninterrupted_run(tmp_path, monkeypatch, capsys):
    straight = tiny_run(tmp_path, "straight", "--episodes", "4")
    ctrl_c_in_episode(monkeypatch, episode=3)
    part = tiny_run(tmp_path, "part", "--episodes", "4")     # finishes episode 3, then stops
    assert "continue with: python train.py --resume" in capsys.readouterr().out
    assert [r["episode"] for r in rows_of(part / "episodes.csv")] == ["1", "2", "3"]
    assert not (part / "summary.json").exists()
    # rows written after the last checkpoint, as if the run had died in episode 4's evaluation
    for f in ("episodes.csv", "evals.csv"):
        with open(part / f, "a") as out:
            out.write(open(part / f).read().splitlines()[-1] + "\n")
    monkeypatch.undo()
    train.main(["--resume", str(part)])
    # networks, optimisers, buffer, noise and the best score all come back: the same episodes,
    # the same selection drives, the same final evaluation
    for f in ("episodes.csv", "evals.csv"):
        assert rows_of(part / f) == rows_of(straight / f), f
    assert (json.loads((part / "summary.json").read_text())
            == json.loads((straight / "summary.json").read_text()))


def test_kill_stops_as_ctrl_c_does_after_a_checkpoint(tmp_path, monkeypatch, capsys):
    before = signal.getsignal(signal.SIGTERM)
    ctrl_c_in_episode(monkeypatch, episode=2, sig=signal.SIGTERM)
    part = tiny_run(tmp_path, "killed", "--episodes", "4")
    assert "SIGTERM: finishing the episode" in capsys.readouterr().out
    assert len(rows_of(part / "episodes.csv")) == 2 and (part / "checkpoint.pt").is_file()
    assert json.loads((part / "trainer_state.json").read_text())["episode"] == 2
    assert signal.getsignal(signal.SIGTERM) == before          # the handler is given back


def test_a_second_ctrl_c_stops_at_once(tmp_path, monkeypatch):
    ctrl_c_in_episode(monkeypatch, episode=2, times=2)
    with pytest.raises(SystemExit, match="--resume"):
        tiny_run(tmp_path, "stopped")
    assert len(rows_of(tmp_path / "stopped" / "episodes.csv")) == 1


def test_ctrl_c_in_the_final_evaluation_says_how_to_evaluate_again(tmp_path, monkeypatch):
    def pressed(*args, **kwargs):
        raise KeyboardInterrupt
    monkeypatch.setattr(train, "evaluate", pressed)
    with pytest.raises(SystemExit, match=r"--resume .*stopped evaluates again"):
        tiny_run(tmp_path, "stopped")
    assert (tmp_path / "stopped" / "checkpoint.pt").is_file()
    monkeypatch.undo()
    train.main(["--resume", str(tmp_path / "stopped")])     # trained: it only evaluates
    assert (tmp_path / "stopped" / "summary.json").is_file()


# ---- what users get wrong: clear errors ------------------------------------------------------

def test_bad_flags_and_folders_give_clear_errors(tmp_path, capsys):
    for argv, message in [(["--episodes", "0"], "--episodes must be at least 1"),
                          (["--min-steps", "-1"], "--min-steps must be at least 0"),
                          (["--episodes", "two"], "--episodes: invalid int value"),
                          (["--mode", "race"], "--mode: train or compete"),
                          (["--opponents", "pro,champion"], "--opponents: 1 to 39 names"),
                          (["--opponents", ",".join(["pro"] * 40)], "--opponents: 1 to 39"),
                          (["--start-kmh", "400"], "--start-kmh at most 300"),
                          (["--start-kmh", "-1"], "--start-kmh must be at least 0"),
                          (["--control-dt", "0"], "--control-dt must be positive"),
                          (["--steer-cost", "-0.1"], "--steer-cost must be at least 0"),
                          (["--ddpg", "no_such_field=1"], "--ddpg: "),
                          (["--ddpg", "tau"], "expected FIELD=VALUE"),
                          (["--ddpg", "seed=4"], "--seed"),
                          (["--ddpg", "tau=-1"], "tau"),
                          (["--eval-episodes", "3"], "needs --eval"),
                          (["--resume", "x", "--seed", "2"], "only --threads and the budgets")]:
        with pytest.raises(SystemExit):
            train.main(argv)
        assert message in capsys.readouterr().err, argv
    with pytest.raises(SystemExit, match="--track.*nope.xml"):
        train.main(TINY + ["--track", str(tmp_path / "nope.xml"), "--run-dir", str(tmp_path / "x")])
    assert not (tmp_path / "x").exists()
    with pytest.raises(SystemExit, match="not a run folder"):
        train.main(["--resume", str(tmp_path)])
    bad = tmp_path / "actor.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(SystemExit, match=f"--eval.*{re.escape(str(bad))}"):
        train.main(["--eval", str(bad), "--run-dir", str(tmp_path / "e")])


def test_resume_names_a_corrupt_checkpoint_and_new_runs_keep_old_ones(tiny, tmp_path):
    with pytest.raises(SystemExit, match="already holds a run"):
        tiny_run(tiny.parent, "run")
    run_dir = tmp_path / "copy"
    shutil.copytree(tiny, run_dir)
    (run_dir / "checkpoint.pt").write_bytes(b"\0" * 100)
    with pytest.raises(SystemExit, match="--resume.*checkpoint.pt"):
        train.main(["--resume", str(run_dir), "--episodes", "3"])


def test_eval_races_n_grids(tiny, tmp_path):
    out = tmp_path / "eval"
    train.main(["--eval", str(tiny / "actor_best.pt"), "--mode", "compete", "--seed", "7",
                "--eval-episodes", "2", "--eval-max-steps", "20", "--run-dir", str(out)])
    seeds = [json.loads((out / f"eval{i}" / "config.json").read_text())["seed"] for i in (0, 1)]
    assert seeds == [7, 8]
    grids = [np.load(out / f"eval{i}" / "eval_race.npz")["opponent_skills"] for i in (0, 1)]
    assert grids[0].tolist() != grids[1].tolist()        # two grids, shuffled by their seeds


def test_the_committed_paper_actor_loads_and_races(tmp_path):
    # results/actor_aalborg.pt, the README's actor: a file of this core's format, of the 29
    # observations, that train.py --eval races with
    path = Path(train.__file__).resolve().parent / "results" / "actor_aalborg.pt"
    actor = DDPG.load_actor(path)
    assert actor.obs_dim == 29 and actor.action_space.shape == (3,)
    out = tmp_path / "eval"
    train.main(["--eval", str(path), "--mode", "compete", "--eval-max-steps", "5",
                "--run-dir", str(out)])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["alone"]["steps"] == 5 and summary["race"]["start_position"] == 5
