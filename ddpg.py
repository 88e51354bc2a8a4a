"""Deep Deterministic Policy Gradient, to read beside the paper's §3.1-3.2, Figure 2 and §4.1.

    eq. 1      a stochastic policy; our reading: beta = mu(s) + noise  DDPG.act(explore=True)
    eq. 2      the stochastic gradient (log pi): no code, see           DDPG.update
    eqs. 3-4   the (off-policy) deterministic gradient, sampled        DDPG.update: actor_loss
    eqs. 5-7   the TD error delta; the critic's and the actor's steps  DDPG.update
    eqs. 8-9   soft updates of the targets theta', w'                  DDPG.update
    Figure 2   actor (a) and critic (b)                                Actor, Critic
    §3.2       experience replay                                       ReplayBuffer
    §4.1       hyperparameters                                         DDPGConfig's defaults
"""
import copy
import os
import pickle
from dataclasses import asdict, dataclass, replace
from typing import NamedTuple, Tuple

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn

# The reference's exploration (DDPG-Keras-Torcs), per action [steer, accel, brake]: the noise
# pulls each action toward mu. The brake's mu is negative so that, clipped at 0, the brake
# mostly rests: its author found the agent then rarely brakes, hence the stochastic brake.
REFERENCE_MU, REFERENCE_THETA, REFERENCE_SIGMA = (0.0, 0.5, -0.1), (0.6, 1.0, 1.0), (0.3, 0.1, 0.05)
STOCHASTIC_BRAKE = (0.2, 1.0, 0.10)     # the author's variant: the brake's (mu, theta, sigma)

# ------------------------------------------------------------- networks (Figure 2, §3.2) ----
class Actor(nn.Module):
    """mu_theta(s), Figure 2a (an empty image: the sizes are the reference's): obs -> 300 ReLU
    -> 600 ReLU -> one z per action; steering (index 0) through tanh into [-1, 1], acceleration
    and brake (1, 2) through sigmoid into [0, 1]. The order is the reference's; the paper lists
    acceleration, brake, steering."""
    def __init__(self, obs_dim, act_dim, hidden1=300, hidden2=600, final_init_std=1e-4):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(obs_dim, hidden1), nn.ReLU(),
                                 nn.Linear(hidden1, hidden2), nn.ReLU(),
                                 nn.Linear(hidden2, act_dim))
        nn.init.normal_(self.net[-1].weight, 0.0, final_init_std)  # heads start unsaturated
        nn.init.zeros_(self.net[-1].bias)

    def forward(self, obs):
        z = self.net(obs)
        return torch.cat((torch.tanh(z)[..., :1], torch.sigmoid(z)[..., 1:]), dim=-1)

class Critic(nn.Module):
    """Q_w(s, a), Figure 2b: obs -> 300 ReLU -> 600 linear; action -> 600 linear; their sum
    (the merge layer: the action enters at the second hidden layer) -> 600 ReLU -> one Q.
    One scalar, as in eqs. 3-7 (the reference's critic output one per action dimension)."""
    def __init__(self, obs_dim, act_dim, hidden1=300, hidden2=600):
        super().__init__()
        self.state_in = nn.Linear(obs_dim, hidden1)
        self.state_to_merge = nn.Linear(hidden1, hidden2)
        self.action_to_merge = nn.Linear(act_dim, hidden2, bias=False)  # one bias in the sum
        self.merged = nn.Linear(hidden2, hidden2)
        self.q_out = nn.Linear(hidden2, 1)

    def forward(self, obs, action):
        merge = self.state_to_merge(torch.relu(self.state_in(obs))) + self.action_to_merge(action)
        # Pitfall: without the squeeze, (batch, 1) - (batch,) broadcasts delta to (batch, batch).
        return self.q_out(torch.relu(self.merged(merge))).squeeze(-1)

# ------------------------------------------------------------------ replay buffer (§3.2) ----
class Batch(NamedTuple):
    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray

class ReplayBuffer:
    """A ring of the last `capacity` transitions (s, a, r, s', terminated), float32. It stores
    `terminated`, never `truncated`: after a time limit eq. 5 must still bootstrap from s'."""
    def __init__(self, obs_dim, act_dim, capacity, seed=0):
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.action = np.zeros((capacity, act_dim), np.float32)
        self.reward = np.zeros(capacity, np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.terminated = np.zeros(capacity, np.float32)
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
        """batch_size rows, uniformly with replacement from those written so far."""
        if self.size == 0:
            raise ValueError("ReplayBuffer.sample: the buffer is empty; add transitions first")
        i = self.rng.integers(0, self.size, size=batch_size)
        return Batch(self.obs[i], self.action[i], self.reward[i], self.next_obs[i],
                     self.terminated[i])

# -------------------------------------------------- exploration noise (the reference's) ----
class ExplorationNoise:
    """The behaviour policy's noise, before epsilon. "reference": theta (mu - a) + sigma N(0, 1)
    per action, pulling the actor's a toward mu. Often called Ornstein-Uhlenbeck noise, it is
    not: OU carries a state x from step to step (x += theta (mu - x) + sigma N(0, 1)); this is
    drawn afresh each step from the current a, remembering nothing. "gaussian": gaussian_sigma x
    half range x N(0, 1). The normals are drawn before the stochastic brake's coin."""
    def __init__(self, cfg, low, high, seed):
        self.cfg, self.rng, act_dim = cfg, np.random.default_rng(seed), len(low)
        self.mu, self.theta, self.sigma = (np.array(v, np.float64) for v in
                                           (cfg.noise_mu, cfg.noise_theta, cfg.noise_sigma))
        for name, v in (("noise_mu", self.mu), ("noise_theta", self.theta),
                        ("noise_sigma", self.sigma)):
            if v.shape != (act_dim,):
                raise ValueError(f"DDPGConfig.{name} needs {act_dim} values, one per action, "
                                 f"got {tuple(v.tolist())}")
        if cfg.stochastic_brake and act_dim < 3:
            raise ValueError("DDPGConfig.stochastic_brake: acts on the brake, action 2, and "
                             f"there are {act_dim} actions")
        self.gaussian_std = cfg.gaussian_sigma * (high - low) / 2

    def __call__(self, a):
        z = self.rng.standard_normal(len(a))
        if self.cfg.noise == "gaussian":
            return self.gaussian_std * z
        mu, theta, sigma = self.mu.copy(), self.theta.copy(), self.sigma.copy()
        if self.cfg.stochastic_brake and self.rng.random() < self.cfg.brake_prob:
            mu[2], theta[2], sigma[2] = STOCHASTIC_BRAKE
        return theta * (mu - a) + sigma * z

# ----------------------------------------------------------------- the agent, acting (§3.2) ----
class DDPG:
    """The actor mu, critic Q, their targets mu' and Q' (exact copies at first; the reference's
    started from their own random weights), the replay buffer and the exploration noise.
    The action space is Figure 2's: the first action in [-1, 1], the others in [0, 1]."""
    def __init__(self, obs_dim, action_space, config=None, **overrides):
        cfg = self.config = replace(config or DDPGConfig(), **overrides)  # __post_init__ checks
        self.obs_dim, self.action_space = int(obs_dim), action_space
        self.low = action_space.low.astype(np.float64).ravel()
        self.high = action_space.high.astype(np.float64).ravel()
        heads_low, heads_high = np.r_[-1.0, np.zeros(self.low.size - 1)], np.ones(self.low.size)
        if not (np.array_equal(self.low, heads_low) and np.array_equal(self.high, heads_high)):
            raise ValueError(f"DDPG: the actions must be in [-1, 1], then [0, 1] (Figure 2's "
                             f"heads), got low {self.low}, high {self.high}; rescale them first "
                             f"(gymnasium.wrappers.RescaleAction)")
        self.device = torch.device(cfg.device)
        if cfg.num_threads:
            torch.set_num_threads(cfg.num_threads)
        noise_seed, buffer_seed = np.random.SeedSequence(cfg.seed).spawn(2)
        self.noise = ExplorationNoise(cfg, self.low, self.high, noise_seed)
        self.buffer = ReplayBuffer(obs_dim, self.low.size, cfg.buffer_size, buffer_seed)
        with torch.random.fork_rng(devices=[]):  # a seeded init that leaves torch's RNG alone
            torch.manual_seed(cfg.seed)
            self.actor = Actor(obs_dim, self.low.size, cfg.hidden1, cfg.hidden2,
                               cfg.final_init_std).to(self.device)
            self.critic = Critic(obs_dim, self.low.size, cfg.hidden1, cfg.hidden2).to(self.device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        fused = self.device.type in ("cpu", "cuda", "mps", "xpu")  # Adam, one kernel a step
        self.actor_optim = torch.optim.Adam(self.actor.parameters(), cfg.actor_lr, fused=fused)
        self.critic_optim = torch.optim.Adam(self.critic.parameters(), cfg.critic_lr, fused=fused)
        self.total_steps, self.updates = 0, 0  # total_steps: exploring steps, epsilon's clock

    @property
    def epsilon(self):  # the noise's scale, 1 -> 0 (the reference's; not in the paper)
        return max(0.0, 1.0 - self.total_steps / self.config.epsilon_decay_steps)

    def act(self, obs, explore=False):
        """The greedy mu(s), touching no RNG; explore=True: a draw of beta, one epsilon step."""
        obs = np.array(obs, np.float32).ravel()
        if obs.size != self.obs_dim or not np.isfinite(obs).all():
            raise ValueError(f"act: expected {self.obs_dim} finite values, got {obs.size}: {obs}")
        with torch.inference_mode():
            a = self.actor(torch.from_numpy(obs).to(self.device)[None])[0].double().cpu().numpy()
        if explore:
            # eq. 1 is a generic stochastic policy; our reading: beta(a|s) is mu(s) plus noise
            a = a + self.epsilon * self.noise(a)  # eq. 1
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
        # The mean over buffer states (s ~ p^beta, no importance weights) of -Q(s, mu(s)):
        # autograd gives -mean grad_theta mu(s) grad_a Q(s, a)|a=mu(s), the sample form.
        # Q is held fixed: the actor's step needs no gradient for w (a fifth of an update)
        self.critic.requires_grad_(False)
        mu = self.actor(s)
        actor_loss = -self.critic(s, mu).mean()  # eqs. 3-4
        self.critic.requires_grad_(True)
        self.actor_optim.zero_grad()
        actor_loss.backward()
        self.actor_optim.step()  # eq. 7: descending -Q climbs Q
        with torch.no_grad():  # p_targ.lerp_(p, tau) = tau p + (1 - tau) p_targ, in place
            for theta_targ, theta in zip(self.actor_target.parameters(), self.actor.parameters()):
                theta_targ.lerp_(theta, tau)  # eq. 8: theta' = tau theta + (1 - tau) theta'
            for w_targ, w in zip(self.critic_target.parameters(), self.critic.parameters()):
                w_targ.lerp_(w, tau)  # eq. 9: w' = tau w + (1 - tau) w'
        self.updates += 1
        return {"critic_loss": critic_loss.item(), "actor_loss": actor_loss.item(),
                "q_mean": Q.mean().item(), "td_error_abs_mean": delta.abs().mean().item()}

    # ------------------------------------------ checkpoints (ours, not the paper's) -------------
    # The two file formats (v2: the layout of these state_dicts), and the state_dicts each holds
    CHECKPOINT, ACTOR_FILE = "ddpg-checkpoint-v2", "ddpg-actor-v2"
    PARTS = {CHECKPOINT: ("actor", "critic", "actor_target", "critic_target", "actor_optim",
                          "critic_optim"), ACTOR_FILE: ("actor",)}

    def save(self, path):
        """Everything an exact resume needs, the replay buffer's rows included."""
        b = self.buffer
        buffer = {k: torch.from_numpy(getattr(b, k)[:b.size]) for k in Batch._fields}
        self._write(path, self.CHECKPOINT, {
            "steps": (self.total_steps, self.updates), "rng": self.noise.rng.bit_generator.state,
            "buffer": {**buffer, "ptr": b.ptr, "rng": b.rng.bit_generator.state}})

    def save_actor(self, path):
        """A small file to ship a policy: config, obs_dim, bounds and the actor's weights."""
        self._write(path, self.ACTOR_FILE, {})

    @classmethod
    def load(cls, path, fmt=CHECKPOINT):
        """The agent a file holds: a checkpoint exactly as saved (the same next actions and the
        same next update), or an actor file (ACTOR_FILE) acting as its actor, critic untrained."""
        state = cls.read_file(path, fmt)
        try:
            low, high = state["bounds"].numpy()
            agent = cls(state["obs_dim"], gym.spaces.Box(low, high, dtype=low.dtype),
                        DDPGConfig(**state["config"]))
        except Exception as e:  # of another kind or for another agent
            raise ValueError(f"{path}: cannot load it as a {fmt!r} file: {e}") from e
        return agent.restore(path, fmt, state)

    @classmethod
    def load_actor(cls, path):
        return cls.load(path, cls.ACTOR_FILE)

    def _write(self, path, fmt, state):
        space = self.action_space
        state.update({name: getattr(self, name).state_dict() for name in self.PARTS[fmt]},
                     format=fmt, config=asdict(self.config), obs_dim=self.obs_dim,
                     bounds=torch.tensor(np.stack([space.low, space.high])))
        torch.save(state, f"{path}.tmp")
        os.replace(f"{path}.tmp", path)  # one atomic step: a crash mid-write leaves the old file

    @staticmethod
    def read_file(path, fmt):
        """The dict a file of format fmt holds; a clear error for a missing or corrupt one."""
        if not os.path.isfile(path):
            raise FileNotFoundError(f"{path}: no such file")
        try:  # weights_only: tensors and plain containers only, never arbitrary pickled code
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # truncated, corrupt, or not torch's at all
            why = "not tensors torch.save wrote" if isinstance(e, pickle.UnpicklingError) else e
            raise ValueError(f"{path}: cannot load it as a {fmt!r} file: {why}") from e
        found = state.get("format") if isinstance(state, dict) else type(state).__name__
        if found != fmt:
            raise ValueError(f"{path}: expected a {fmt!r} file, found {found!r}")
        return state

    def restore(self, path, fmt=CHECKPOINT, state=None):
        """Loads into this agent what a file of format fmt holds (an agent built alike)."""
        state = state or self.read_file(path, fmt)
        try:
            for name in self.PARTS[fmt]:
                getattr(self, name).load_state_dict(state[name])
            if fmt == self.CHECKPOINT:
                self.total_steps, self.updates = state["steps"]
                self.noise.rng.bit_generator.state = state["rng"]
                b, saved = self.buffer, state["buffer"]
                b.size, b.ptr = len(saved["reward"]), saved["ptr"]
                b.rng.bit_generator.state = saved["rng"]
                for k in Batch._fields:
                    getattr(b, k)[:b.size] = saved[k].numpy()
        except Exception as e:  # for another agent, or cut short
            raise ValueError(f"{path}: cannot load it as a {fmt!r} file: {e}") from e
        return self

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
    # The layers of both networks: the reference's sizes, since Figure 2 is an empty image
    hidden1: int = 300              # the first hidden layer
    hidden2: int = 600              # the second
    final_init_std: float = 1e-4    # actor's last layer ~ N(0, std^2), the reference's
    noise: str = "reference"        # "reference" (see ExplorationNoise) or "gaussian"
    noise_mu: Tuple[float, ...] = REFERENCE_MU          # "reference": one value per action
    noise_theta: Tuple[float, ...] = REFERENCE_THETA
    noise_sigma: Tuple[float, ...] = REFERENCE_SIGMA
    gaussian_sigma: float = 0.1     # "gaussian": std as a fraction of each action's half range
    epsilon_decay_steps: int = 100_000  # noise scale epsilon: 1 -> 0 linearly (the reference)
    # The reference author's variant: on brake_prob of the exploring steps, the brake's noise
    stochastic_brake: bool = False  # ... is STOCHASTIC_BRAKE's
    brake_prob: float = 0.1
    seed: int = 0                   # seeds network init, noise and replay sampling
    device: str = "cpu"             # torch device
    num_threads: int = 0            # > 0: torch.set_num_threads (process-wide); 0: torch's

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
