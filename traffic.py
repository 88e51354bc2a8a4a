"""Beyond the paper: racing in traffic, a layer over the paper's code.

The paper trains alone and then races 9 cars (§4.2); its agent never meets a car before the
race, and its networks cannot see one. This layer trains the paper's actor among cars that
it sees, using the core through its public names:

    python traffic.py                          # train: from results/actor_aalborg.pt, in the field
    python traffic.py --resume RUN_DIR         # continue a run exactly
    python traffic.py --eval results/actor_traffic.pt [--eval-episodes 10]   # alone, then race

| what it adds                                   | how                                       |
|---|---|
| the cars as inputs: SCR's 36 opponents sectors | ``OpponentsInput``, a gymnasium wrapper  |
| costs of contact and of closing in; the end of a training episode at our first contact | ``TrafficCosts``, a gymnasium wrapper |
| steering that reads no car                     | ``BlindSteering``, around ``ddpg.Actor``  |
| the warm start, learning only the sectors' weights, the critic's warm-up | ``warm_start``, ``learn_sectors_only``: an Adam over one tensor, a gradient hook |
| its recipe                                     | ``TrafficConfig``, train.py's with its own defaults |

Training episodes start at a random point of the lap, on a grid of 9 cars of random skills
at a random place in it, half of them at rest; the actor best on its selection laps (5th of
train.py's field) is actor_best.pt. Why each choice: docs/traffic.md.
"""
import dataclasses
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn

import train
from ddpg import DDPG
from torcs_env import (CAR_LENGTH, CAR_WIDTH, MS_TO_KMH, OPPONENT_NONE, OPPONENT_SECTORS,
                       SKILL_NAMES, load_track)

ROAD_INPUTS = 29            # the paper's observation; the sectors follow it
NEAR_M = 50.0               # a car this far off or more reads as none
HEADWAY_S = 0.5             # s: 2.5 steps of 0.2 s, the time to see a car brake and brake too
PATH_HALF_M = CAR_WIDTH + 0.5   # a car centred this near our axis would touch ours passing
# Each sector's angle nearest our axis and farthest from it (rad), wherever in it a car is
_NEAR = np.radians([max(lo, -lo - 10, 0) for lo in range(-180, 180, 10)])
_FAR = _NEAR + np.radians(10.0)


# ---- The environment's additions: gymnasium wrappers --------------------------------------------
class OpponentsInput(gym.Wrapper):
    """Appends SCR's opponents reading (info["opponents"]: 36 sectors of 10 degrees clockwise
    from straight behind, the distance to the nearest car in each, 200 m for none) to the 29
    values, each as a closeness max(0, 1 - d / NEAR_M): 1 for a car touching ours, 0 for one
    NEAR_M away or none. Read raw (d / 200), each sector sits at 1.0 while ours drives alone,
    a constant input that acts as a second bias its weight moves; and a car 40 m behind would
    move a sector as much as one 10 m ahead."""

    def __init__(self, env):
        super().__init__(env)
        space = env.observation_space
        self.observation_space = gym.spaces.Box(
            np.r_[space.low, np.zeros(OPPONENT_SECTORS)].astype(np.float32),
            np.r_[space.high, np.ones(OPPONENT_SECTORS)].astype(np.float32), dtype=np.float32)

    @staticmethod
    def closeness(sensor):
        x = (np.asarray(sensor) / OPPONENT_NONE).astype(np.float32)  # the reference's scaling
        return np.maximum(0.0, 1.0 - np.float32(OPPONENT_NONE / NEAR_M) * x)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return np.concatenate((obs, self.closeness(info["opponents"]))), info

    def step(self, action):
        obs, r, terminated, truncated, info = self.env.step(action)
        obs = np.concatenate((obs, self.closeness(info["opponents"])))
        return obs, r, terminated, truncated, info


def gap_ahead(sensor):
    """Bumper-to-bumper distance (m) to the nearest car in our path, from SCR's opponents
    reading: a car read within PATH_HALF_M of our axis and more than half a car ahead of our
    centre, wherever in its sector it is; inf if none."""
    sensor = np.asarray(sensor)
    in_path = ((sensor < OPPONENT_NONE) & (sensor * np.sin(_NEAR) < PATH_HALF_M)
               & (sensor * np.cos(_FAR) > 0.5 * CAR_LENGTH))
    return max(float(sensor[in_path].min()) - CAR_LENGTH, 0.0) if in_path.any() else math.inf


class TrafficCosts(gym.Wrapper):
    """Adds to eq. 10's reward (in m/s, as the environment's):
        contact: -eta x the damage our car took in the step (0.1 per N s of impulse), so that a
                 hard hit costs more than a touch;
        headway: -zeta max(0, Vx - gap / HEADWAY_S), the speed above the one that would cover
                 the gap to the car ahead in HEADWAY_S: 0 alone, at rest and at a safe
                 distance, it grows step by step on the way to a crash, which comes late;
    and, with end_on_contact, ends the episode (terminated, end_reason "collision") at our
    first contact, as leaving the track does. Both terms join info["reward_terms"]."""

    def __init__(self, env, eta, zeta, end_on_contact=True):
        super().__init__(env)
        self.eta, self.zeta, self.end_on_contact = eta, zeta, end_on_contact
        self._damage = 0.0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._damage = info["damage"]
        return obs, info

    def step(self, action):
        obs, r, terminated, truncated, info = self.env.step(action)
        damage, self._damage = info["damage"] - self._damage, info["damage"]
        vx = info["speedX"] / MS_TO_KMH
        costs = {"contact": -self.eta * damage,
                 "headway": -self.zeta * max(0.0, vx - gap_ahead(info["opponents"]) / HEADWAY_S)}
        info["reward_terms"] = {**info["reward_terms"], **costs}
        r = r + costs["contact"] + costs["headway"]
        if self.end_on_contact and info.get("collisions", 0) > 0 and not terminated:
            terminated, truncated, info["end_reason"] = True, False, "collision"
        return obs, r, terminated, truncated, info


# ---- The actor's additions --------------------------------------------------------------------
class BlindSteering(nn.Module):
    """mu whose steering (action 0) is what it would be with no car near (every sector 0),
    while the pedals read the cars: the cars change when ours brakes, not where it steers."""

    def __init__(self, mu, road_inputs=ROAD_INPUTS):
        super().__init__()
        self.mu, self.road_inputs = mu, road_inputs

    def forward(self, obs):
        a = self.mu(obs)
        no_car = torch.cat((obs[..., :self.road_inputs],
                            torch.zeros_like(obs[..., self.road_inputs:])), dim=-1)
        return torch.cat((self.mu(no_car)[..., :1], a[..., 1:]), dim=-1)


def warm_start(agent, path):
    """mu and mu' from a saved paper actor (29 inputs): the sectors' weights 0, so that it
    drives as that actor did until a car comes near."""
    saved = DDPG.read_file(path, DDPG.ACTOR_FILE)["actor"]
    first = saved["net.0.weight"]
    saved["net.0.weight"] = torch.cat((first, first.new_zeros(first.shape[0], OPPONENT_SECTORS)), 1)
    for mu in (agent.actor.mu, agent.actor_target.mu):
        mu.load_state_dict(saved)


def learn_sectors_only(agent, warmup_updates):
    """mu learns only the first layer's weights of the 36 sectors, after the critic has learnt
    alone for warmup_updates updates: an untrained Q would steer mu anywhere. Alone the sectors
    read 0, so such an actor drives alone exactly as the one it started from."""
    for theta in agent.actor.parameters():
        theta.requires_grad_(False)
    first = agent.actor.mu.net[0].weight.requires_grad_(True)
    mask = torch.zeros_like(first)
    mask[:, ROAD_INPUTS:] = 1.0
    first.register_hook(lambda grad: grad * mask)
    agent.actor_optim = torch.optim.Adam([first], agent.config.actor_lr,
                                         fused=agent.actor_optim.defaults["fused"])

    def no_step_in_warmup(optimizer, args, kwargs):     # Adam passes over a tensor without .grad
        if agent.updates < warmup_updates:
            first.grad = None
    agent.actor_optim.register_step_pre_hook(no_step_in_warmup)


# ---- The recipe --------------------------------------------------------------------------------
@dataclass
class TrafficConfig(train.TrainConfig):
    """train.py's settings with this layer's defaults, and its own."""
    mode: str = "compete"           # train and select among cars
    min_steps: int = 40_000         # the run: 40000 steps, however many episodes
    total_steps: int = 40_000
    eval_every: int = 10            # selection laps simulate 10 cars: less often
    init_actor: str = "results/actor_aalborg.pt"   # the paper actor it starts from
    contact_cost: float = 0.1       # eta
    headway_cost: float = 1.0       # zeta
    critic_warmup: int = 15_000     # updates of Q alone before mu's first
    standing_share: float = 0.5     # the share of training grids at rest (else rolling)
    # exploration narrow, about an actor that already drives; a step 10x smaller, since each
    # sector's weight moves by about it at every update and many read a car at once on a grid
    ddpg: dict = field(default_factory=lambda: {
        "noise": "gaussian", "gaussian_sigma": 0.1, "stochastic_brake": False,
        "epsilon_decay_steps": 30_000, "actor_lr": 1e-5})

    def __post_init__(self):
        super().__post_init__()
        if self.mode != "compete":
            raise ValueError("--mode: traffic.py trains among cars, in compete mode")
        for name in ("contact_cost", "headway_cost", "critic_warmup"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"--{name.replace('_', '-')} must be at least 0")
        if not 0 <= self.standing_share <= 1:
            raise ValueError(f"--standing-share must be in [0, 1], got {self.standing_share}")


def make_envs(cfg, track):
    """train.py's environments, each seeing the cars; training episodes also with the costs
    and the end on contact."""
    envs = {k: OpponentsInput(env) for k, env in train.make_envs(cfg, track).items()}
    envs["train"] = TrafficCosts(envs["train"], cfg.contact_cost, cfg.headway_cost)
    return envs


def traffic_start(cfg, track, episode):
    """Training episode k's reset seed and options: a random point of the lap and speed, our
    random place on a grid of random skills, at rest in standing_share of them."""
    seed = train.episode_seed(cfg.seed, episode)
    rng = np.random.default_rng(seed)
    u = rng.uniform(size=2)
    start = {"start_s": u[0] * track.length, "start_speed_kmh": u[1] * cfg.start_kmh}
    n = len(cfg.opponents)
    start.update(start_position=int(rng.integers(1, n + 2)),
                 opponent_skills=tuple(rng.choice(SKILL_NAMES, n).tolist()))
    if rng.uniform() < cfg.standing_share:
        start["start_speed_kmh"] = 0.0
    return seed, start


def make_agent(cfg, envs, init_actor=None):
    """The DDPG agent of the recipe: blind steering, started from init_actor (if given),
    learning only the sectors' weights."""
    env = envs["train"]
    agent = DDPG(env.observation_space.shape[0], env.action_space, seed=cfg.seed,
                 device=cfg.device, **cfg.ddpg)
    agent.actor, agent.actor_target = BlindSteering(agent.actor), BlindSteering(agent.actor_target)
    if init_actor:
        warm_start(agent, init_actor)
    learn_sectors_only(agent, cfg.critic_warmup)
    return agent


def main(argv=None):
    a = train.parse_args(sys.argv[1:] if argv is None else argv, TrafficConfig, __doc__)
    resume, run_dir = a.pop("resume", None), a.pop("run_dir", None)
    actor, n_eval = a.pop("eval", None), a.pop("eval_episodes", 1)
    cfg = train.load_config(resume, a, TrafficConfig)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    track = train.checked(load_track, cfg.track, "--track")
    envs = make_envs(cfg, track)
    if actor:
        agent = make_agent(cfg, envs)
        file = train.checked(lambda p: DDPG.read_file(p, DDPG.ACTOR_FILE), actor, "--eval")
        if file["obs_dim"] != agent.obs_dim:
            raise SystemExit(f"--eval {actor}: an actor of {file['obs_dim']} observations; "
                             f"traffic.py's read {agent.obs_dim} (race a paper actor with "
                             f"train.py --eval)")
        train.checked(lambda p: agent.restore(p, DDPG.ACTOR_FILE, file), actor, "--eval")
        run_dir = run_dir or train.RUNS / f"eval-{actor.stem}-s{cfg.seed}"
        return train.evaluate_actor(cfg, agent, envs, actor, run_dir, n_eval)
    if resume:
        agent = make_agent(cfg, envs)
        train.checked(lambda p: agent.restore(p), resume / "checkpoint.pt", "--resume")
        train.save(resume / "config.json", dataclasses.asdict(cfg))     # the budgets given
        return train.train(cfg, resume, agent, envs, traffic_start, True, "traffic.py")
    agent = train.checked(lambda p: make_agent(cfg, envs, p), Path(cfg.init_actor), "--init-actor")
    return train.train(cfg, train.new_run_dir(cfg, run_dir), agent, envs, traffic_start,
                       command="traffic.py")


if __name__ == "__main__":
    main()
