"""Deep Deterministic Policy Gradient, to read beside the paper's §3.1-3.2, Figure 2 and §4.1.

    eq. 1      behaviour policy beta = mu(s) + noise       DDPG.act(explore=True)
    eq. 2      stochastic policy gradient (log pi)         DDPG.update: why it has no term
    eqs. 3-4   (off-policy) deterministic gradient         DDPG.update: the actor loss
    eqs. 5-7   TD error delta; critic and actor steps      DDPG.update
    eqs. 8-9   soft updates of the targets theta', w'      DDPG.update
    Figure 2   actor (a) and critic (b)                    Actor, Critic
    §4.1       hyperparameters                             DDPGConfig's defaults
"""
import copy
import os
import pickle
from dataclasses import asdict, dataclass, replace
from typing import NamedTuple, Optional, Tuple

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn

# ------------------------------------------------------------------ configuration (§4.1) ----
@dataclass
class DDPGConfig:
    """Every setting. Defaults: §4.1's, else the reference implementation's (DDPG-Keras-Torcs)."""
    buffer_size: int = 100_000      # replay capacity, in transitions (§4.1)
    gamma: float = 0.99             # discount in eq. 5 (not eq. 10's reward weight gamma)
    actor_lr: float = 1e-4          # Adam's step size for theta, alpha_theta in eq. 7 (§4.1)
    critic_lr: float = 1e-3         # Adam's step size for w, alpha_w in eq. 6 (§4.1)
    batch_size: int = 32            # transitions per update (§4.1)
    tau: float = 0.001              # soft target rate of eqs. 8-9, after every update (§4.1)
    hidden1: int = 300              # first hidden layer of actor and critic (Figure 2)
    hidden2: int = 600              # the actor's second layer; the critic's merge and third
    final_init_std: float = 1e-4    # actor's last layer ~ N(0, std^2): heads start unsaturated
    noise: str = "reference"        # "reference" (not OU! see ExplorationNoise) or "gaussian"
    noise_mu: Optional[Tuple[float, ...]] = None     # "reference" noise, one value per action
    noise_theta: Optional[Tuple[float, ...]] = None  # dim; None: the reference's table for
    noise_sigma: Optional[Tuple[float, ...]] = None  # TORCS, generic values otherwise
    gaussian_sigma: float = 0.1     # "gaussian": std as a fraction of each dim's half-range
    epsilon_decay_steps: int = 100_000  # noise scale epsilon: 1 -> 0 linearly over these steps
    critic_warmup_updates: int = 0  # updates of Q alone before mu's first (a warm-started mu)
    blind_steer: bool = False       # mu's steering (action 0) reads each closeness as 0, no car
    stochastic_brake: bool = False  # the reference author's TORCS variant: on brake_prob of
    brake_prob: float = 0.1         # exploration steps the brake (action index 2) takes
    brake_noise: Tuple[float, float, float] = (0.2, 1.0, 0.10)  # this (mu, theta, sigma)
    seed: int = 0                   # seeds network init, noise and replay sampling
    device: str = "cpu"             # torch device
    num_threads: int = 0            # > 0: torch.set_num_threads (process-wide); 0: default

    def __post_init__(self):  # the values users get wrong (unknown names: a TypeError)
        for name in ("buffer_size", "batch_size", "hidden1", "hidden2", "epsilon_decay_steps",
                     "actor_lr", "critic_lr", "tau", "final_init_std", "gaussian_sigma"):
            if not getattr(self, name) > 0:
                raise ValueError(f"DDPGConfig.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("gamma", "tau", "brake_prob"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"DDPGConfig.{name} must be in [0, 1], got {getattr(self, name)}")
        if self.noise not in ("reference", "gaussian"):
            raise ValueError(f"DDPGConfig.noise: 'reference' or 'gaussian', not {self.noise!r}")

# ------------------------------------------------------------------ networks (Figure 2) -----
def near_scale_tensor(obs_dim, near_scale):
    """k >= 0 per observation (default 0 for all): the networks take an observation x as it is
    where k is 0, else as a closeness, max(0, 1 - k x). train.py --traffic gives the 36
    opponents sectors (x: distance / 200, 1.0 for no car) k = 200 m / 50 m: 1 for a car touching
    ours, 0 for one 50 m away or more, or none. Two reasons. A sector read raw sits at 1.0
    whenever ours drives alone, and an input stuck at c acts as a second bias of its layer, c
    times a weight: Adam moves each such weight about lr per step, so 36 of them move the bias
    ~37x as fast; as a closeness it reads 0 there. And read raw, a car 40 m behind moves a
    sector as much as a car 10 m ahead does; as a closeness it adds nothing, and the actor can
    drive as it learnt to alone until a car comes near (README, "Beyond the paper: racing in
    traffic")."""
    scale = torch.zeros(obs_dim) if near_scale is None else torch.as_tensor(near_scale).float()
    if scale.shape != (obs_dim,):
        raise ValueError(f"near_scale: needs {obs_dim} values, one per observation, got "
                         f"{tuple(scale.shape)}")
    if (scale < 0).any():
        raise ValueError(f"near_scale: needs values >= 0, got {scale.min().item()}")
    return scale

def network_input(obs, near_scale):
    """What both networks read: each observation as it is, or as a closeness."""
    return torch.where(near_scale > 0, torch.relu(1.0 - near_scale * obs), obs)

class Actor(nn.Module):
    """mu_theta(s), Figure 2a: obs -> 300 ReLU -> 600 ReLU -> z per action dimension, then a tanh
    head for steering ([-h, h]) and sigmoid heads for throttle, brake ([low, high] = [0, 1])."""
    def __init__(self, obs_dim, low, high, hidden1=300, hidden2=600, final_init_std=1e-4,
                 near_scale=None, blind_steer=False):
        super().__init__()
        self.blind_steer = blind_steer
        self.register_buffer("near_scale", near_scale_tensor(obs_dim, near_scale),
                             persistent=False)
        self.net = nn.Sequential(nn.Linear(obs_dim, hidden1), nn.ReLU(),
                                 nn.Linear(hidden1, hidden2), nn.ReLU(),
                                 nn.Linear(hidden2, len(low)))
        nn.init.normal_(self.net[-1].weight, 0.0, final_init_std)
        nn.init.zeros_(self.net[-1].bias)
        bounds = torch.tensor(np.stack([low, high]), dtype=torch.float32)
        self.register_buffer("bounds", bounds, persistent=False)  # not trained, so not saved

    def forward(self, obs):
        low, high = self.bounds
        x = network_input(obs, self.near_scale)
        z = self.net(x)
        if self.blind_steer:    # the cars move the pedals, not the wheel (train.py --traffic)
            z_road = self.net(torch.where(self.near_scale > 0, 0.0, x))
            z = torch.cat((z_road[..., :1], z[..., 1:]), dim=-1)
        tanh_head = high * torch.tanh(z)                           # steering
        sigmoid_head = low + (high - low) * torch.sigmoid(z)       # throttle, brake
        return torch.where(low == -high, tanh_head, sigmoid_head)

class Critic(nn.Module):
    """Q_w(s, a), Figure 2b: obs -> 300 ReLU -> 600 linear; action -> 600 linear; their sum
    (the merge layer: the action enters at the second hidden layer) -> 600 ReLU -> one Q.
    One scalar, as in eqs. 3-7 (the reference's critic printed one per action dimension)."""
    def __init__(self, obs_dim, act_dim, hidden1=300, hidden2=600, near_scale=None):
        super().__init__()
        self.register_buffer("near_scale", near_scale_tensor(obs_dim, near_scale),
                             persistent=False)
        self.state_in = nn.Linear(obs_dim, hidden1)
        self.state_to_merge = nn.Linear(hidden1, hidden2)
        self.action_to_merge = nn.Linear(act_dim, hidden2, bias=False)  # 2 summed biases are 1
        self.merged = nn.Linear(hidden2, hidden2)
        self.q_out = nn.Linear(hidden2, 1)

    def forward(self, obs, action):
        state = torch.relu(self.state_in(network_input(obs, self.near_scale)))
        merge = self.state_to_merge(state) + self.action_to_merge(action)
        # Pitfall: without the squeeze, (batch, 1) - (batch,) broadcasts delta to (batch, batch).
        return self.q_out(torch.relu(self.merged(merge))).squeeze(-1)

# ------------------------------------------------------------------ replay buffer (§3.2) ----
Batch = NamedTuple("Batch", [("obs", np.ndarray), ("action", np.ndarray), ("reward", np.ndarray),
                             ("next_obs", np.ndarray), ("terminated", np.ndarray)])

class ReplayBuffer:
    """A preallocated float32 ring of the last `capacity` transitions (s, a, r, s', terminated).
    It stores `terminated`, never `truncated`: after a time limit eq. 5 must bootstrap from s'."""
    def __init__(self, obs_dim, act_dim, capacity, seed=0):
        self.obs, self.next_obs = np.zeros((2, capacity, obs_dim), np.float32)
        self.action = np.zeros((capacity, act_dim), np.float32)
        self.reward, self.terminated = np.zeros((2, capacity), np.float32)
        self.capacity, self.ptr, self.size = capacity, 0, 0  # ptr: the next row to write
        self.rng = np.random.default_rng(seed)

    def __len__(self):
        return self.size

    def add(self, obs, action, reward, next_obs, terminated):
        i = self.ptr
        self.obs[i], self.action[i], self.reward[i] = obs, np.ravel(action), reward
        self.next_obs[i], self.terminated[i] = next_obs, terminated
        self.ptr = (i + 1) % self.capacity  # when full, overwrite the oldest row
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size):
        if self.size == 0:
            raise ValueError("ReplayBuffer.sample: the buffer is empty; add transitions first")
        # Uniform with replacement over the rows written so far: rows past `size` are zeros.
        idx = self.rng.integers(0, self.size, size=batch_size)
        return Batch(*(getattr(self, name)[idx] for name in Batch._fields))

# ------------------------------------------------------------------ exploration noise -------
class ExplorationNoise:
    """The behaviour policy's noise (eq. 1), before epsilon. "reference", the reference's: theta *
    (mu - a) + sigma * N(0, 1) per action dimension, pulling the actor's a towards mu. Often called
    Ornstein-Uhlenbeck noise, it is not OU: OU carries a state x from step to step (x += theta
    (mu - x) + sigma N(0, 1)); this is drawn afresh each step from the current a, remembering
    nothing. mu, theta, sigma: table TORCS, else the bounds' centre, 0.6, 0.3 x half-range.
    "gaussian": gaussian_sigma x half-range x N(0, 1). Normals come before the brake's coin."""
    TORCS = {"mu": (0.0, 0.5, -0.1), "theta": (0.60, 1.00, 1.00), "sigma": (0.30, 0.10, 0.05)}
    def __init__(self, cfg, low, high, seed):
        self.cfg, self.rng, half = cfg, np.random.default_rng(seed), (high - low) / 2
        generic = {"mu": low + half, "theta": np.full_like(low, 0.6), "sigma": 0.3 * half}
        table = self.TORCS if np.array_equal([low, high], [[-1, 0, 0], [1, 1, 1]]) else generic
        for name in ("mu", "theta", "sigma"):
            given = getattr(cfg, "noise_" + name)
            setattr(self, name, np.array(table[name] if given is None else given, np.float64))
            if getattr(self, name).shape != low.shape:
                raise ValueError(f"DDPGConfig.noise_{name} needs {len(low)} values, got {given}")
        self.gaussian_std = cfg.gaussian_sigma * half

    def __call__(self, a):
        z = self.rng.standard_normal(len(a))
        if self.cfg.noise == "gaussian":
            return self.gaussian_std * z
        mu, theta, sigma = self.mu.copy(), self.theta.copy(), self.sigma.copy()
        if self.cfg.stochastic_brake and self.rng.random() < self.cfg.brake_prob:
            mu[2], theta[2], sigma[2] = self.cfg.brake_noise
        return theta * (mu - a) + sigma * z

# ------------------------------------------------------------------ the agent, acting -------
class DDPG:
    """The actor mu, critic Q, their targets mu' and Q' (exact copies at first; the reference's
    started from their own random weights), the replay buffer and the exploration noise."""
    def __init__(self, obs_dim, action_space, config=None, near_scale=None, **overrides):
        cfg = self.config = replace(config or DDPGConfig(), **overrides)  # checks them again
        self.obs_dim, self.action_space = int(obs_dim), action_space
        self.near_scale = near_scale_tensor(self.obs_dim, near_scale)
        self.low = action_space.low.astype(np.float64).ravel()
        self.high = action_space.high.astype(np.float64).ravel()
        self.device = torch.device(cfg.device)
        if cfg.num_threads:
            torch.set_num_threads(cfg.num_threads)
        noise_seed, buffer_seed = np.random.SeedSequence(cfg.seed).spawn(2)
        self.noise = ExplorationNoise(cfg, self.low, self.high, noise_seed)
        self.buffer = ReplayBuffer(obs_dim, len(self.low), cfg.buffer_size, buffer_seed)
        with torch.random.fork_rng(devices=[]):  # a seeded init that leaves torch's RNG alone
            torch.manual_seed(cfg.seed)
            self.actor = Actor(obs_dim, self.low, self.high, cfg.hidden1, cfg.hidden2,
                               cfg.final_init_std, self.near_scale, cfg.blind_steer
                               ).to(self.device)
            self.critic = Critic(obs_dim, len(self.low), cfg.hidden1, cfg.hidden2,
                                 self.near_scale).to(self.device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        fused = self.device.type in ("cpu", "cuda", "mps", "xpu")  # one kernel per Adam step
        self.actor_optim = torch.optim.Adam(self.actor.parameters(), cfg.actor_lr, fused=fused)
        self.critic_optim = torch.optim.Adam(self.critic.parameters(), cfg.critic_lr, fused=fused)
        self.total_steps, self.updates = 0, 0  # total_steps: exploration steps, epsilon's clock

    @property
    def epsilon(self):
        return max(0.0, 1.0 - self.total_steps / self.config.epsilon_decay_steps)

    def act(self, obs, explore=False):
        """The greedy mu(s), touching no RNG; explore=True: a draw of beta, one epsilon step."""
        obs = np.array(obs, np.float32).ravel()
        if obs.size != self.obs_dim or not np.isfinite(obs).all():
            raise ValueError(f"act: expected {self.obs_dim} finite values, got {obs.size}: {obs}")
        with torch.inference_mode():
            a = self.actor(torch.from_numpy(obs).to(self.device)[None])[0].double().cpu().numpy()
        if explore:
            a = a + self.epsilon * self.noise(a)  # eq. 1: a ~ beta(a|s), mu(s) plus noise
            self.total_steps += 1
        a = np.clip(a, self.low, self.high)  # the noise may push a past the bounds
        return a.astype(self.action_space.dtype).reshape(self.action_space.shape)

    # -------------------------------------------------------------- the update, eqs. 5-9 ----
    def update(self, batch):
        """One DDPG update on `batch` (what buffer.sample returns), in the order of §3.1-3.2."""
        s, a, r, s_next, terminated = (torch.as_tensor(x, dtype=torch.float32, device=self.device)
                                       for x in batch)
        gamma, tau = self.config.gamma, self.config.tau
        # y bootstraps from the TARGET networks mu', Q', as DDPG does (§3.2); eq. 5 as printed
        # uses the online Q^w(s', mu_theta(s')): DPG's form, a target moving with every step.
        with torch.no_grad():
            Q_next = self.critic_target(s_next, self.actor_target(s_next))
            y = r + gamma * (1 - terminated) * Q_next  # a terminated s' has no future reward
        Q = self.critic(s, a)
        delta = y - Q  # eq. 5
        # Its gradient is -2 mean(delta grad_w Q): eq. 6's direction; Adam for SGD, as in §4.1.
        critic_loss = delta.pow(2).mean()
        self.critic_optim.zero_grad()
        critic_loss.backward()
        self.critic_optim.step()  # eq. 6
        # eq. 2, E[grad_theta log pi(a|s) Q], has no counterpart: mu is deterministic, with no
        # likelihood to differentiate; the gradient reaches theta through Q and a = mu(s).
        mu = self.actor(s)  # eq. 4: s from the buffer (s ~ p^beta), with no importance weights
        # Autograd gives -mean grad_theta mu(s) grad_a Q(s, a)|a=mu(s), Q just updated by eq. 6:
        actor_loss = -self.critic(s, mu).mean()  # eq. 3
        if self.updates >= self.config.critic_warmup_updates:  # an untrained Q would steer mu
            self.actor_optim.zero_grad()                        # anywhere: let it learn first
            # Pitfall: a plain backward() would also add this loss's gradient into the critic's
            # .grad; inputs= computes the actor's alone and leaves the critic's as eq. 6 left it.
            actor_loss.backward(inputs=[p for p in self.actor.parameters() if p.requires_grad])
            self.actor_optim.step()  # eq. 7: descending -Q climbs Q
        with torch.no_grad():  # p_targ.lerp_(p, tau) = tau p + (1 - tau) p_targ, in place
            for theta_targ, theta in zip(self.actor_target.parameters(), self.actor.parameters()):
                theta_targ.lerp_(theta, tau)  # eq. 8: theta' = tau theta + (1 - tau) theta'
            for w_targ, w in zip(self.critic_target.parameters(), self.critic.parameters()):
                w_targ.lerp_(w, tau)  # eq. 9: w' = tau w + (1 - tau) w'
        self.updates += 1
        return {"critic_loss": critic_loss.item(), "actor_loss": actor_loss.item(),
                "q_mean": Q.mean().item(), "td_error_abs_mean": delta.abs().mean().item()}

    # -------------------------------------------------------------- checkpoints -------------
    CHECKPOINT, ACTOR_FILE = "ddpg-checkpoint-v2", "ddpg-actor-v2"  # the two formats, with
    PARTS = {CHECKPOINT: ("actor", "critic", "actor_target", "critic_target", "actor_optim",
                          "critic_optim"), ACTOR_FILE: ("actor",)}  # the state_dicts they hold

    def save(self, path, include_buffer=True):
        """Everything an exact resume needs; the buffer's rows too unless include_buffer=False."""
        state = {"steps": (self.total_steps, self.updates),
                 "rng": self.noise.rng.bit_generator.state}
        if include_buffer:
            b = self.buffer
            state["buffer"] = {k: torch.from_numpy(getattr(b, k)[:b.size]) for k in Batch._fields}
            state["buffer"].update(ptr=b.ptr, rng=b.rng.bit_generator.state)
        self._write(path, self.CHECKPOINT, state)

    def save_actor(self, path):
        """A small file to ship a policy: config, obs_dim, bounds and the actor's weights."""
        self._write(path, self.ACTOR_FILE, {})

    @classmethod
    def load(cls, path):
        """The agent `save` wrote, exactly: the same next actions and the same next update."""
        return cls._read(path, cls.CHECKPOINT)

    @classmethod
    def load_actor(cls, path):
        """An agent that acts as the saved actor; its critic is untrained: not for training."""
        return cls._read(path, cls.ACTOR_FILE)

    def _write(self, path, fmt, state):
        space = self.action_space
        state.update({name: getattr(self, name).state_dict() for name in self.PARTS[fmt]},
                     format=fmt, config=asdict(self.config), obs_dim=self.obs_dim,
                     near_scale=self.near_scale,
                     bounds=torch.tensor(np.stack([space.low, space.high])))
        torch.save(state, f"{path}.tmp")
        os.replace(f"{path}.tmp", path)  # one atomic step: a crash mid-write leaves the old file

    @classmethod
    def _read(cls, path, fmt):
        if not os.path.isfile(path):
            raise FileNotFoundError(f"{path}: no such file")
        try:  # weights_only: tensors and plain containers only, never arbitrary pickled code
            state = torch.load(path, map_location="cpu", weights_only=True)
            found = state.get("format") if isinstance(state, dict) else type(state).__name__
            if found != fmt:
                raise ValueError(f"expected a {fmt!r} file, found {found!r}")
            low, high = state["bounds"].numpy()
            agent = cls(state["obs_dim"], gym.spaces.Box(low, high, dtype=low.dtype),
                        DDPGConfig(**state["config"]), state.get("near_scale"))  # none: 0
            for name in cls.PARTS[fmt]:
                getattr(agent, name).load_state_dict(state[name])
            if fmt == cls.CHECKPOINT:
                agent.total_steps, agent.updates = state["steps"]
                agent.noise.rng.bit_generator.state = state["rng"]
            if "buffer" in state:
                b, saved = agent.buffer, state["buffer"]
                b.size, b.ptr = len(saved["reward"]), saved["ptr"]
                b.rng.bit_generator.state = saved["rng"]
                for k in Batch._fields:
                    getattr(b, k)[:b.size] = saved[k].numpy()
        except Exception as e:  # truncated, corrupt, of another kind or for another agent
            why = "not tensors torch.save wrote" if isinstance(e, pickle.UnpicklingError) else e
            raise ValueError(f"{path}: cannot load it as a {fmt!r} file: {why}") from e
        return agent
