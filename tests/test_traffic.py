"""traffic.py, the layer: what each wrapper adds to the environment and the actor, the recipe's
learning of the sectors alone, and the committed traffic actor loading into it."""
import dataclasses
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import traffic
import train
from ddpg import DDPG
from torcs_env import CAR_LENGTH, OPPONENT_NONE, TorcsEnv, Track

ROOT = Path(__file__).resolve().parents[1]


class Scripted(gym.Env):
    """An environment that replays given infos: the wrappers' inputs, set by hand."""

    def __init__(self, infos, obs_dim=29):
        self.infos, self.t = infos, 0
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (obs_dim,), np.float32)
        self.action_space = gym.spaces.Box(np.array([-1, 0, 0], np.float32), np.ones(3, np.float32))

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return np.zeros(29, np.float32), dict(self.infos[0])

    def step(self, action):
        self.t += 1
        info = dict(self.infos[self.t])
        return np.zeros(29, np.float32), 1.0, False, False, info


def info(damage=0.0, speed_kmh=0.0, opponents=None, collisions=0):
    return {"damage": damage, "speedX": speed_kmh, "collisions": collisions,
            "opponents": np.full(36, OPPONENT_NONE) if opponents is None else opponents,
            "reward_terms": {"progress": 1.0}}


def test_opponents_input_appends_each_sector_as_closeness_to_50_m():
    sensor = np.full(36, OPPONENT_NONE)
    sensor[[18, 0, 5]] = [10.0, 50.0, 0.0]
    env = traffic.OpponentsInput(Scripted([info(opponents=sensor)]))
    obs, _ = env.reset()
    assert obs.shape == (65,) and env.observation_space.shape == (65,)
    expected = np.zeros(36)
    expected[18], expected[5] = 1 - 10 / 50, 1.0        # 50 m and 200 m (none) read 0
    np.testing.assert_allclose(obs[29:], expected, atol=1e-6)
    assert env.observation_space.contains(obs)


def test_gap_ahead_is_bumper_to_bumper_for_a_car_in_our_path_only():
    sensor = np.full(36, OPPONENT_NONE)
    sensor[18] = 20.0                   # [0, 10) degrees: straight ahead
    assert traffic.gap_ahead(sensor) == pytest.approx(20.0 - CAR_LENGTH)
    behind = np.full(36, OPPONENT_NONE)
    behind[0] = 5.0                     # [-180, -170): straight behind
    assert traffic.gap_ahead(behind) == math.inf
    abeam = np.full(36, OPPONENT_NONE)
    abeam[27] = 20.0                    # [90, 100) degrees: to the side, 20 m off our axis
    assert traffic.gap_ahead(abeam) == math.inf


def test_contact_cost_charges_the_steps_damage_not_the_running_total():
    infos = [info(), info(damage=100.0), info(damage=100.0), info(damage=130.0)]
    env = traffic.TrafficCosts(Scripted(infos), eta=0.1, zeta=0.0, end_on_contact=False)
    env.reset()
    costs = [env.step(np.zeros(3))[4]["reward_terms"]["contact"] for _ in range(3)]
    assert costs == pytest.approx([-10.0, 0.0, -3.0])


def test_headway_cost_charges_the_speed_above_covering_the_gap_in_half_a_second():
    sensor = np.full(36, OPPONENT_NONE)
    sensor[18] = 10.0 + CAR_LENGTH                      # a 10 m gap ahead
    infos = [info(), info(speed_kmh=36.0, opponents=sensor), info(speed_kmh=72.0, opponents=sensor)]
    env = traffic.TrafficCosts(Scripted(infos), eta=0.0, zeta=2.0, end_on_contact=False)
    env.reset()
    _, r1, *_, i1 = env.step(np.zeros(3))
    _, r2, *_, i2 = env.step(np.zeros(3))
    assert i1["reward_terms"]["headway"] == 0.0                 # 10 m/s covers 10 m in 1 s
    assert i2["reward_terms"]["headway"] == pytest.approx(-2.0 * (20.0 - 10.0 / 0.5))
    assert r2 == pytest.approx(1.0 + i2["reward_terms"]["headway"])


def test_our_first_contact_ends_a_training_episode():
    env = traffic.TrafficCosts(Scripted([info(), info(), info(collisions=1)]), 0.1, 1.0)
    env.reset()
    assert env.step(np.zeros(3))[2] is False
    _, _, terminated, truncated, end = env.step(np.zeros(3))
    assert terminated and not truncated and end["end_reason"] == "collision"


def test_blind_steering_reads_no_car_while_the_pedals_do():
    agent = DDPG(65, TorcsEnv().action_space, hidden1=16, hidden2=16, final_init_std=1.0)
    mu = agent.actor
    blind = traffic.BlindSteering(mu)
    road = torch.randn(1, 29)
    alone = torch.cat((road, torch.zeros(1, 36)), 1)
    near = torch.cat((road, torch.rand(1, 36)), 1)
    assert torch.equal(blind(near)[:, 0], mu(alone)[:, 0])
    assert torch.equal(blind(near)[:, 1:], mu(near)[:, 1:])
    assert not torch.equal(mu(near)[:, 0], mu(alone)[:, 0])    # the wrapper, not mu, is blind


def small_traffic_agent(warmup, tmp_path):
    cfg = traffic.TrafficConfig(ddpg={"hidden1": 8, "hidden2": 8, "actor_lr": 1e-2,
                                      "final_init_std": 0.1}, critic_warmup=warmup)
    envs = {"train": traffic.OpponentsInput(TorcsEnv())}
    paper = DDPG(29, TorcsEnv().action_space, hidden1=8, hidden2=8, final_init_std=0.1, seed=3)
    paper.save_actor(tmp_path / "paper.pt")
    agent = traffic.make_agent(cfg, envs, tmp_path / "paper.pt")
    rng = np.random.default_rng(0)
    for _ in range(64):
        obs = rng.uniform(0, 1, 65).astype(np.float32)
        agent.buffer.add(obs, rng.uniform(0, 1, 3), rng.normal(), obs, False)
    return agent, paper


def test_warm_start_drives_as_the_paper_actor_while_no_car_is_near(tmp_path):
    agent, paper = small_traffic_agent(0, tmp_path)
    obs = np.random.default_rng(1).uniform(0, 1, 29).astype(np.float32)
    alone = np.r_[obs, np.zeros(36, np.float32)]
    np.testing.assert_array_equal(agent.act(alone), paper.act(obs))


@pytest.mark.parametrize("warmup", [0, 5])
def test_only_the_sectors_weights_learn_and_only_after_the_warmup(tmp_path, warmup):
    agent, _ = small_traffic_agent(warmup, tmp_path)
    before = {k: v.clone() for k, v in agent.actor.state_dict().items()}
    critic_before = agent.critic.state_dict()["q_out.weight"].clone()
    for _ in range(warmup):
        agent.update(agent.buffer.sample(32))
    assert all(torch.equal(before[k], v) for k, v in agent.actor.state_dict().items())
    assert warmup == 0 or not torch.equal(critic_before, agent.critic.state_dict()["q_out.weight"])
    for _ in range(3):
        agent.update(agent.buffer.sample(32))
    after = agent.actor.state_dict()
    first = "mu.net.0.weight"
    assert torch.equal(after[first][:, :29], before[first][:, :29])
    assert not torch.equal(after[first][:, 29:], before[first][:, 29:])
    assert all(torch.equal(before[k], after[k]) for k in after if k != first)


def test_traffic_selects_its_actor_among_cars_and_trains_with_the_costs():
    cfg = traffic.TrafficConfig()
    envs = traffic.make_envs(cfg, Track.aalborg())
    assert envs["select"].unwrapped.mode == "compete"
    assert envs["race"].unwrapped.mode == "compete" and envs["alone"].unwrapped.mode == "train"
    assert isinstance(envs["train"], traffic.TrafficCosts)
    assert all(e.observation_space.shape == (65,) for e in envs.values())
    assert not any(isinstance(e, traffic.TrafficCosts) for k, e in envs.items() if k != "train")


def test_training_grids_are_random_places_and_skills_half_at_rest():
    cfg, track = traffic.TrafficConfig(), Track.aalborg()
    starts = [traffic.traffic_start(cfg, track, k)[1] for k in range(1, 201)]
    places = {s["start_position"] for s in starts}
    assert places == set(range(1, 11))
    at_rest = sum(s["start_speed_kmh"] == 0.0 for s in starts)
    assert 70 <= at_rest <= 130
    assert len({s["opponent_skills"] for s in starts}) > 150
    assert starts == [traffic.traffic_start(cfg, track, k)[1] for k in range(1, 201)]


def test_the_config_rejects_what_the_layer_cannot_do():
    with pytest.raises(ValueError, match="--mode"):
        traffic.TrafficConfig(mode="train")
    with pytest.raises(ValueError, match="--standing-share"):
        traffic.TrafficConfig(standing_share=1.5)
    assert train.parse_args(["--contact-cost", "0.3"], traffic.TrafficConfig)["contact_cost"] == 0.3


@pytest.mark.skipif(not (ROOT / "results" / "actor_traffic.pt").is_file(), reason="no actor")
def test_the_committed_traffic_actor_loads_into_the_layer_and_drives():
    cfg = dataclasses.replace(traffic.TrafficConfig(), eval_max_steps=30, race_laps=1)
    envs = traffic.make_envs(cfg, Track.aalborg())
    agent = traffic.make_agent(cfg, envs)
    agent.restore(ROOT / "results" / "actor_traffic.pt", DDPG.ACTOR_FILE)
    m, rec = train.run_episode(envs["race"], agent, seed=0, max_steps=30)
    assert m["steps"] == 30 and rec["speedX"][-1] > 20.0


def test_python_traffic_py_trains_from_the_paper_actor_and_evaluates(tmp_path):
    paper = DDPG(29, TorcsEnv().action_space, seed=1)
    paper.save_actor(tmp_path / "paper.pt")
    run = tmp_path / "run"
    traffic.main(["--episodes", "2", "--total-steps", "40", "--eval-every", "1",
                  "--eval-max-steps", "15", "--race-laps", "1", "--critic-warmup", "10",
                  "--init-actor", str(tmp_path / "paper.pt"), "--run-dir", str(run)])
    summary = (run / "summary.json").read_text()
    assert '"race"' in summary and (run / "actor_best.pt").is_file()
    cfg = train.load_config(run, {}, traffic.TrafficConfig)
    assert cfg.mode == "compete" and cfg.critic_warmup == 10 and cfg.ddpg["noise"] == "gaussian"
    with pytest.raises(SystemExit, match="29 observations"):
        traffic.main(["--eval", str(tmp_path / "paper.pt"), "--run-dir", str(tmp_path / "e")])
