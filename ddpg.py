"""Deep Deterministic Policy Gradient (paper §3.1-3.2, Figure 2; hyperparameters §4.1).

Read along with the paper:

    eq. 1   the stochastic behaviour policy beta          DDPG.act(explore=True)
    eq. 2   the stochastic policy gradient (log pi)       not used; see DDPG.update
    eq. 3-4 the (off-policy) deterministic gradient       DDPG.update, actor loss
    eq. 5   TD error delta                                DDPG.update
    eq. 6   critic step                                   DDPG.update
    eq. 7   actor step                                    DDPG.update
    eq. 8-9 soft updates of the target networks           DDPG.update
    Fig. 2  actor and critic networks                     Actor, Critic

The maths is plain DDPG; the code around it is arranged for speed on a small CPU, because at
batch 32 with 300/600 layers an update is dominated by per-operation overhead, not arithmetic.
Each network's parameters live as views in one contiguous tensor (see ``FlatParameters``), so
Adam and the soft target update are one operation per network instead of one per layer.
"""
import copy
import os
import tempfile
from dataclasses import asdict, dataclass, fields
from typing import NamedTuple, Optional, Tuple

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn

__all__ = ["DDPG", "DDPGConfig", "Actor", "Critic", "ReplayBuffer", "Batch", "TORCS_OU_NOISE"]

# The reference implementation's exploration noise for the TORCS action [steer, accel, brake]:
# per dimension (mu, theta, sigma) of theta * (mu - a) + sigma * N(0, 1).
TORCS_OU_NOISE = {"mu": (0.0, 0.5, -0.1), "theta": (0.60, 1.00, 1.00), "sigma": (0.30, 0.10, 0.05)}
TORCS_ACTION_LOW = (-1.0, 0.0, 0.0)
TORCS_ACTION_HIGH = (1.0, 1.0, 1.0)
CHECKPOINT_FORMAT = "ddpg-checkpoint-v1"
ACTOR_FORMAT = "ddpg-actor-v1"


# ---------------------------------------------------------------------------
# Configuration (§4.1)
# ---------------------------------------------------------------------------

@dataclass
class DDPGConfig:
    """Every hyperparameter of the agent. Defaults are the paper's §4.1 values and, where the
    paper says nothing, the reference implementation's (Ben Lau's DDPG-Keras-Torcs)."""

    buffer_size: int = 100_000
    """Replay buffer capacity in transitions (§4.1)."""
    gamma: float = 0.99
    """Discount factor of eq. 5 (not the reward weight gamma of eq. 10)."""
    actor_lr: float = 1e-4
    """Adam learning rate alpha_theta of eq. 7 (§4.1)."""
    critic_lr: float = 1e-3
    """Adam learning rate alpha_w of eq. 6 (§4.1)."""
    batch_size: int = 32
    """Transitions per update (§4.1)."""
    tau: float = 0.001
    """Soft target update rate of eqs. 8-9, applied after every update (§4.1)."""
    hidden1: int = 300
    """Width of the first hidden layer of actor and critic (Figure 2, sizes from the reference)."""
    hidden2: int = 600
    """Width of the second (actor) / merge and third (critic) hidden layers."""
    final_init_std: float = 1e-4
    """Std of the actor's final-layer weights, drawn from N(0, std^2) as the reference did, so
    the first actions sit at the heads' centres instead of saturating tanh/sigmoid."""
    noise: str = "ou"
    """"ou": the reference's per-dimension theta * (mu - a) + sigma * N(0, 1);
    "gaussian": sigma * half-range * N(0, 1). Both are scaled by epsilon."""
    ou_mu: Optional[Tuple[float, ...]] = None
    """Per-dimension mu of the "ou" noise. None: the reference's table (TORCS_OU_NOISE) when the
    action space is TORCS's Box([-1, 0, 0], [1, 1, 1]); otherwise the centre of the bounds."""
    ou_theta: Optional[Tuple[float, ...]] = None
    """Per-dimension theta. None: the reference's table for TORCS, otherwise 0.6 (its steering
    row) in every dimension."""
    ou_sigma: Optional[Tuple[float, ...]] = None
    """Per-dimension sigma. None: the reference's table for TORCS, otherwise 0.3 times the
    half-range (its steering row, scaled to the dimension's bounds)."""
    gaussian_sigma: float = 0.1
    """Std of "gaussian" noise, as a fraction of each dimension's half-range."""
    epsilon_decay_steps: int = 100_000
    """Epsilon, the noise scale, falls linearly from 1 to 0 over this many exploration steps."""
    stochastic_brake: bool = False
    """The reference author's variant: on brake_prob of exploration steps, the brake (action
    index 2) gets noise with the brake_ou row instead, which taught his car to brake."""
    brake_prob: float = 0.1
    """Probability per exploration step of the stochastic-brake noise."""
    brake_ou: Tuple[float, float, float] = (0.2, 1.0, 0.10)
    """(mu, theta, sigma) of the stochastic-brake noise."""
    seed: int = 0
    """Seeds the network initialisation, the exploration noise and the replay sampling."""
    device: str = "cpu"
    """Torch device. The speed work here targets the CPU."""
    num_threads: int = 0
    """If > 0, torch.set_num_threads(num_threads) at construction (a process-wide setting);
    0 leaves torch's default (one thread per core). On the 2-core test machine an update takes
    9.8 ms with two threads and 13.5 ms with one, when nothing else runs
    (benchmarks/bench_ddpg.py); with other busy processes one thread is the steadier choice."""

    def __post_init__(self):
        positive = ("buffer_size", "batch_size", "hidden1", "hidden2", "epsilon_decay_steps")
        for name in positive:
            if int(getattr(self, name)) < 1:
                raise ValueError(f"DDPGConfig.{name} must be >= 1, got {getattr(self, name)!r}")
        for name in ("actor_lr", "critic_lr", "final_init_std", "gaussian_sigma"):
            if not getattr(self, name) > 0:
                raise ValueError(f"DDPGConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"DDPGConfig.gamma must be in [0, 1], got {self.gamma!r}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"DDPGConfig.tau must be in (0, 1], got {self.tau!r}")
        if not 0.0 <= self.brake_prob <= 1.0:
            raise ValueError(f"DDPGConfig.brake_prob must be in [0, 1], got {self.brake_prob!r}")
        if self.noise not in ("ou", "gaussian"):
            raise ValueError(f"DDPGConfig.noise must be 'ou' or 'gaussian', got {self.noise!r}")
        if self.num_threads < 0:
            raise ValueError(f"DDPGConfig.num_threads must be >= 0, got {self.num_threads!r}")
        # Tuples survive a round trip through a checkpoint as lists; normalise them back.
        for name in ("ou_mu", "ou_theta", "ou_sigma", "brake_ou"):
            value = getattr(self, name)
            if value is not None:
                setattr(self, name, tuple(float(v) for v in value))


# ---------------------------------------------------------------------------
# Networks (Figure 2)
# ---------------------------------------------------------------------------

class Actor(nn.Module):
    """mu_theta(s), Figure 2a: obs -> 300 ReLU -> 600 ReLU -> one head per action dimension.

    A dimension with symmetric bounds [-h, h] (steering) gets a tanh head, h * tanh(z); any
    other finite bounds [low, high] (accel and brake in [0, 1]) a sigmoid head,
    low + (high - low) * sigmoid(z). Since tanh(z) = 2 sigmoid(2z) - 1, both heads are
    low + (high - low) * sigmoid(gain * z) with gain 2 for tanh, 1 for sigmoid: one
    expression for all heads, exact, and three tensor operations instead of a mask and two.
    """

    def __init__(self, obs_dim, low, high, hidden1=300, hidden2=600, final_init_std=1e-4):
        super().__init__()
        low = torch.as_tensor(low, dtype=torch.float32).reshape(-1)
        high = torch.as_tensor(high, dtype=torch.float32).reshape(-1)
        symmetric = torch.isclose(low, -high)
        self.register_buffer("low", low)
        self.register_buffer("range", high - low)
        self.register_buffer("gain", torch.where(symmetric, 2.0, 1.0))
        self.net = nn.Sequential(
            nn.Linear(obs_dim, hidden1), nn.ReLU(),
            nn.Linear(hidden1, hidden2), nn.ReLU(),
            nn.Linear(hidden2, low.numel()),
        )
        nn.init.normal_(self.net[-1].weight, 0.0, final_init_std)
        nn.init.zeros_(self.net[-1].bias)

    def forward(self, obs):
        z = self.net(obs)
        return torch.addcmul(self.low, self.range, torch.sigmoid(z * self.gain))


class Critic(nn.Module):
    """Q_w(s, a), Figure 2b: obs -> 300 ReLU -> 600 linear; action -> 600 linear; their sum
    (the merge layer, so the action enters at the second hidden layer) -> 600 ReLU -> Q.

    One output, a scalar Q(s, a). The reference's critic printed one value per action
    dimension (3), trained each towards the same scalar TD target and summed their action
    gradients; eqs. 3-7 are written for a scalar Q, which is what this is.
    The action branch has no bias: it is summed with the state branch, which has one, and two
    biases added together are one bias.
    """

    def __init__(self, obs_dim, act_dim, hidden1=300, hidden2=600):
        super().__init__()
        self.state_in = nn.Linear(obs_dim, hidden1)
        self.state_to_merge = nn.Linear(hidden1, hidden2)
        self.action_to_merge = nn.Linear(act_dim, hidden2, bias=False)
        self.merged = nn.Linear(hidden2, hidden2)
        self.q_out = nn.Linear(hidden2, 1)

    def forward(self, obs, action):
        h1 = torch.relu(self.state_in(obs))
        merge = self.state_to_merge(h1) + self.action_to_merge(action)
        h3 = torch.relu(self.merged(merge))
        return self.q_out(h3).squeeze(-1)


class FlatParameters:
    """Moves every parameter of ``module`` into one contiguous tensor, ``data``, and every
    gradient into another, ``grad``; the module's parameters become views of them.

    Autograd then accumulates each layer's gradient straight into ``grad``; Adam and the soft
    target update each touch a whole network in one operation.
    Pitfall: anything that replaces a parameter tensor instead of writing into it (module.to(),
    assigning param.data, zero_grad(set_to_none=True), copy.deepcopy, which clones each
    Parameter) breaks the views, so this is done after the
    module is on its device, gradients are cleared with ``zero_grad`` below, never set to None,
    and checkpoints go through state_dict, which copies into the existing tensors.
    """

    def __init__(self, module, with_grad=True):
        params = list(module.parameters())
        self.data = torch.cat([p.detach().reshape(-1) for p in params])
        self.grad = torch.zeros_like(self.data) if with_grad else None
        offset = 0
        for p in params:
            n = p.numel()
            p.data = self.data[offset:offset + n].view_as(p)
            if with_grad:
                p.grad = self.grad[offset:offset + n].view_as(p)
            else:
                p.requires_grad_(False)
            offset += n
        self.params = params

    def zero_grad(self):
        self.grad.zero_()


class FlatAdam:
    """Adam (Kingma & Ba; the optimiser of §4.1) over one FlatParameters: the arithmetic of
    torch.optim.Adam(fused=True), called straight through its fused kernel.

    Why not torch.optim.Adam itself: its per-call Python bookkeeping (about 0.1 ms on the
    2-core test machine) is a quarter of the kernel's own time, twice per update.
    tests/test_ddpg.py checks that this matches torch.optim.Adam to float rounding.
    """

    def __init__(self, flat, lr, betas=(0.9, 0.999), eps=1e-8):
        self.flat, self.lr, self.betas, self.eps = flat, float(lr), betas, float(eps)
        self.exp_avg = torch.zeros_like(flat.data)
        self.exp_avg_sq = torch.zeros_like(flat.data)
        self.step_count = torch.zeros((), dtype=torch.float32)

    def step(self):
        self.step_count += 1
        torch._fused_adam_([self.flat.data], [self.flat.grad], [self.exp_avg], [self.exp_avg_sq],
                           [], [self.step_count], lr=self.lr, beta1=self.betas[0],
                           beta2=self.betas[1], weight_decay=0.0, eps=self.eps, amsgrad=False,
                           maximize=False)

    def state_dict(self):
        return {"lr": self.lr, "betas": list(self.betas), "eps": self.eps,
                "exp_avg": self.exp_avg, "exp_avg_sq": self.exp_avg_sq,
                "step": self.step_count}

    def load_state_dict(self, state):
        if state["exp_avg"].shape != self.exp_avg.shape:
            raise ValueError(f"optimiser state has {state['exp_avg'].numel()} values, "
                             f"this network {self.exp_avg.numel()}")
        self.lr, self.betas, self.eps = float(state["lr"]), tuple(state["betas"]), state["eps"]
        self.exp_avg.copy_(state["exp_avg"])
        self.exp_avg_sq.copy_(state["exp_avg_sq"])
        self.step_count.copy_(state["step"])


# ---------------------------------------------------------------------------
# Replay buffer
# ---------------------------------------------------------------------------

class Batch(NamedTuple):
    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray


class ReplayBuffer:
    """A preallocated ring buffer of transitions (s, a, r, s', terminated), float32.

    It stores ``terminated`` (the episode really ended: no future reward), never ``truncated``
    (a time limit cut it short): a truncated transition must still bootstrap from Q(s', .), so
    the caller passes terminated only. Sampling is uniform with replacement over the rows
    written so far, so it works from the first transition on.
    """

    def __init__(self, obs_dim, act_dim, capacity, seed=0):
        if capacity < 1:
            raise ValueError(f"ReplayBuffer capacity must be >= 1, got {capacity!r}")
        self.obs_dim, self.act_dim, self.capacity = int(obs_dim), int(act_dim), int(capacity)
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.action = np.zeros((capacity, act_dim), np.float32)
        self.reward = np.zeros(capacity, np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.terminated = np.zeros(capacity, np.float32)
        self.ptr = 0  # next row to write
        self.size = 0  # rows written, at most capacity
        self.rng = np.random.Generator(np.random.PCG64(seed))

    def __len__(self):
        return self.size

    def add(self, obs, action, reward, next_obs, terminated):
        i = self.ptr
        self.obs[i] = obs
        self.action[i] = action
        self.reward[i] = reward
        self.next_obs[i] = next_obs
        self.terminated[i] = float(terminated)
        self.ptr = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size):
        if self.size == 0:
            raise ValueError("ReplayBuffer.sample: the buffer is empty; add transitions first")
        idx = self.rng.integers(0, self.size, size=batch_size)
        return Batch(self.obs[idx], self.action[idx], self.reward[idx], self.next_obs[idx],
                     self.terminated[idx])

    def state_dict(self):
        n = self.size
        return {"obs": torch.from_numpy(self.obs[:n].copy()),
                "action": torch.from_numpy(self.action[:n].copy()),
                "reward": torch.from_numpy(self.reward[:n].copy()),
                "next_obs": torch.from_numpy(self.next_obs[:n].copy()),
                "terminated": torch.from_numpy(self.terminated[:n].copy()),
                "ptr": self.ptr, "size": self.size, "rng": _rng_state(self.rng)}

    def load_state_dict(self, state):
        n = int(state["size"])
        if n > self.capacity or tuple(state["obs"].shape) != (n, self.obs_dim) \
                or tuple(state["action"].shape) != (n, self.act_dim):
            raise ValueError("replay buffer in checkpoint does not match this buffer's shape")
        for name in ("obs", "action", "reward", "next_obs", "terminated"):
            getattr(self, name)[:n] = state[name].numpy()
        self.ptr, self.size = int(state["ptr"]), n
        _set_rng_state(self.rng, state["rng"])


def _rng_state(rng):
    # numpy's PCG64 state is a dict of str and (128-bit) int, which torch.load(weights_only=True)
    # accepts; pickled Generator objects it would not.
    return copy.deepcopy(rng.bit_generator.state)


def _set_rng_state(rng, state):
    rng.bit_generator.state = state


# ---------------------------------------------------------------------------
# The agent
# ---------------------------------------------------------------------------

def _box_bounds(action_space):
    if not isinstance(action_space, gym.spaces.Box):
        raise ValueError(f"DDPG needs a gymnasium Box action space, got {action_space!r}")
    low = np.asarray(action_space.low, np.float64).reshape(-1)
    high = np.asarray(action_space.high, np.float64).reshape(-1)
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise ValueError(f"DDPG needs finite action bounds, got low={low}, high={high}")
    if not np.all(high > low):
        raise ValueError(f"DDPG needs high > low in every action dimension, got {low}, {high}")
    return low, high


class DDPG:
    """The DDPG agent: actor mu, critic Q, their targets mu' and Q', a replay buffer and the
    exploration noise.

    ``DDPG(obs_dim, action_space, **overrides)`` or ``DDPG(obs_dim, action_space,
    config=DDPGConfig(...))``. Target networks start as exact copies of the online ones (the
    reference started them from their own random weights).
    """

    def __init__(self, obs_dim, action_space, config=None, **hyperparameters):
        unknown = set(hyperparameters) - {f.name for f in fields(DDPGConfig)}
        if unknown:
            raise ValueError(f"DDPG: unknown hyperparameter(s) {sorted(unknown)}; "
                             "see DDPGConfig for the names")
        config = DDPGConfig(**{**asdict(config or DDPGConfig()), **hyperparameters})
        if not isinstance(obs_dim, (int, np.integer)) or obs_dim < 1:
            raise ValueError(f"obs_dim must be a positive int, got {obs_dim!r}")
        self.config = config
        self.obs_dim = int(obs_dim)
        self.action_space = action_space
        low, high = _box_bounds(action_space)
        self.act_dim = low.size
        self.low, self.high = low, high
        self.gamma, self.tau = float(config.gamma), float(config.tau)
        self.device = torch.device(config.device)
        if config.num_threads:
            torch.set_num_threads(config.num_threads)
        self._set_noise(low, high)

        noise_seed, buffer_seed = np.random.SeedSequence(config.seed).spawn(2)
        self.rng = np.random.Generator(np.random.PCG64(noise_seed))
        self.buffer = ReplayBuffer(self.obs_dim, self.act_dim, config.buffer_size,
                                   seed=buffer_seed)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            self.actor = Actor(self.obs_dim, low, high, config.hidden1, config.hidden2,
                               config.final_init_std).to(self.device)
            self.critic = Critic(self.obs_dim, self.act_dim, config.hidden1,
                                 config.hidden2).to(self.device)
        self.actor_target = copy.deepcopy(self.actor)
        self.critic_target = copy.deepcopy(self.critic)
        self._actor_flat = FlatParameters(self.actor)
        self._critic_flat = FlatParameters(self.critic)
        self._actor_target_flat = FlatParameters(self.actor_target, with_grad=False)
        self._critic_target_flat = FlatParameters(self.critic_target, with_grad=False)
        self.actor_optim = FlatAdam(self._actor_flat, config.actor_lr)
        self.critic_optim = FlatAdam(self._critic_flat, config.critic_lr)
        self.total_steps = 0
        self.updates = 0
        # act() copies each observation into this tensor's memory instead of making a new one.
        self._obs_in = torch.zeros(1, self.obs_dim, device=self.device)
        self._obs_in_np = self._obs_in.numpy() if self.device.type == "cpu" else None

    # ----- exploration -------------------------------------------------------

    def _set_noise(self, low, high):
        cfg = self.config
        centre, half = (low + high) / 2, (high - low) / 2
        is_torcs = (self.act_dim == 3 and np.allclose(low, TORCS_ACTION_LOW)
                    and np.allclose(high, TORCS_ACTION_HIGH))

        def per_dim(value, name, generic):
            if value is None:
                value = TORCS_OU_NOISE[name] if is_torcs else generic
            value = np.asarray(value, np.float64)
            if value.shape != (self.act_dim,):
                raise ValueError(f"DDPGConfig.ou_{name} needs {self.act_dim} values, one per "
                                 f"action dimension, got {value.tolist()}")
            return value

        self.ou_mu = per_dim(cfg.ou_mu, "mu", centre)
        self.ou_theta = per_dim(cfg.ou_theta, "theta", np.full(self.act_dim, 0.6))
        self.ou_sigma = per_dim(cfg.ou_sigma, "sigma", 0.3 * half)
        self.gaussian_std = cfg.gaussian_sigma * half
        if cfg.stochastic_brake and self.act_dim < 3:
            raise ValueError("stochastic_brake needs the TORCS action [steer, accel, brake] "
                             f"(brake at index 2); this action space has {self.act_dim} dims")

    @property
    def epsilon(self):
        """The noise scale now: 1 at the first exploration step, 0 after epsilon_decay_steps."""
        return max(0.0, 1.0 - self.total_steps / self.config.epsilon_decay_steps)

    def noise(self, action):
        """One draw of the exploration noise around ``action`` (before epsilon scaling)."""
        cfg = self.config
        z = self.rng.standard_normal(self.act_dim)
        if cfg.noise == "gaussian":
            return self.gaussian_std * z
        mu, theta, sigma = self.ou_mu, self.ou_theta, self.ou_sigma
        if cfg.stochastic_brake and self.rng.random() < cfg.brake_prob:
            mu, theta, sigma = mu.copy(), theta.copy(), sigma.copy()
            mu[2], theta[2], sigma[2] = cfg.brake_ou
        return theta * (mu - action) + sigma * z

    # ----- acting ------------------------------------------------------------

    def act(self, obs, explore=False):
        """The actor's action for one observation, inside the action bounds.

        explore=False: the greedy mu(s). explore=True: a draw from the behaviour policy beta,
        mu(s) plus epsilon-scaled noise, and one step along the epsilon schedule.
        """
        obs = np.asarray(obs)
        if obs.size != self.obs_dim:
            raise ValueError(f"act: observation has {obs.size} values, expected {self.obs_dim}")
        if not np.all(np.isfinite(obs)):
            raise ValueError(f"act: observation contains NaN or inf: {obs.reshape(-1)}")
        if self._obs_in_np is not None:
            self._obs_in_np[0] = obs.reshape(-1)
        else:
            self._obs_in.copy_(torch.as_tensor(obs, dtype=torch.float32).reshape(1, -1))
        with torch.inference_mode():
            action = self.actor(self._obs_in)[0].cpu().numpy().astype(np.float64)
        if explore:
            action = action + self.epsilon * self.noise(action)  # eq. 1: beta(a|s)
            self.total_steps += 1
        action = np.clip(action, self.low, self.high)
        return action.astype(self.action_space.dtype).reshape(self.action_space.shape)

    # ----- learning ----------------------------------------------------------

    def update(self, batch):
        """One DDPG update on ``batch`` (what ReplayBuffer.sample returns), in the order of the
        algorithm: TD target, critic step, actor step with the new critic, target updates."""
        obs, action, reward, next_obs, terminated = self._tensors(batch)
        delta, q = self.td_error(obs, action, reward, next_obs, terminated)
        # Minimising mean(delta^2) moves w along mean(delta * grad_w Q): eq. 6's direction (the
        # factor 2 is absorbed by the learning rate; Adam replaces plain SGD, as in §4.1).
        critic_loss = delta.pow(2).mean()
        self._critic_flat.zero_grad()
        critic_loss.backward(inputs=self._critic_flat.params)
        self.critic_optim.step()  # eq. 6

        # eq. 2 (E[grad log pi(a|s) Q]) has no place here: mu is deterministic, so there is no
        # likelihood to differentiate; the gradient flows through a = mu(s) into Q instead.
        # The states come from the buffer, i.e. from the behaviour policy beta, not from mu:
        mu_s = self.actor(obs)  # eq. 4: s ~ p^beta, a = mu_theta(s), no importance weights
        # Autograd of -mean Q(s, mu(s)) w.r.t. theta is -mean grad_theta mu(s) grad_a Q(s, a):
        actor_loss = -self.critic(obs, mu_s).mean()  # eq. 3
        self._actor_flat.zero_grad()
        # inputs=: only the actor's gradient is wanted; the critic's weight gradients are
        # skipped, not computed and thrown away.
        actor_loss.backward(inputs=self._actor_flat.params)
        self.actor_optim.step()  # eq. 7

        with torch.no_grad():
            self._actor_target_flat.data.lerp_(self._actor_flat.data, self.tau)  # eq. 8
            self._critic_target_flat.data.lerp_(self._critic_flat.data, self.tau)  # eq. 9
            stats = torch.stack([critic_loss, actor_loss, q.mean(), delta.abs().mean()])
        self.updates += 1
        critic_loss, actor_loss, q_mean, td_abs = stats.tolist()
        return {"critic_loss": critic_loss, "actor_loss": actor_loss, "q_mean": q_mean,
                "td_error_abs_mean": td_abs}

    def td_error(self, obs, action, reward, next_obs, terminated):
        """delta = y - Q(s, a) with the TD target y = r + gamma (1 - terminated) Q'(s', mu'(s')),
        and Q(s, a); tensors in, tensors out (delta carries the critic's autograd graph).

        The target networks mu', Q' supply the bootstrap value (DQN's fix for a critic chasing
        its own moving estimate); a terminated row has no future, a truncated one does.
        """
        with torch.no_grad():
            q_next = self.critic_target(next_obs, self.actor_target(next_obs))
            y = reward + self.gamma * (1.0 - terminated) * q_next
        q = self.critic(obs, action)
        return y - q, q  # eq. 5

    def _tensors(self, batch):
        if isinstance(batch, dict):
            batch = Batch(**{f: batch[f] for f in Batch._fields})
        n = len(batch.obs)
        out = []
        for name, shape in zip(Batch._fields, [(n, self.obs_dim), (n, self.act_dim), (n,),
                                               (n, self.obs_dim), (n,)]):
            value = np.asarray(getattr(batch, name), np.float32)
            if value.shape != shape:
                raise ValueError(f"update: batch.{name} has shape {value.shape}, "
                                 f"expected {shape}")
            out.append(torch.from_numpy(value).to(self.device))
        return out

    # ----- checkpoints -------------------------------------------------------

    def state_dict(self, include_buffer=True):
        return {
            "format": CHECKPOINT_FORMAT,
            "config": asdict(self.config),
            "obs_dim": self.obs_dim,
            "action_low": torch.as_tensor(self.action_space.low),
            "action_high": torch.as_tensor(self.action_space.high),
            "actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_optim": self.actor_optim.state_dict(),
            "critic_optim": self.critic_optim.state_dict(),
            "total_steps": self.total_steps, "updates": self.updates,
            "noise_rng": _rng_state(self.rng),
            "buffer": self.buffer.state_dict() if include_buffer else None,
        }

    def save(self, path, include_buffer=True):
        """Write a checkpoint (networks, targets, optimisers, config, step counts, noise and
        replay state, and the buffer's contents unless include_buffer=False) atomically."""
        _atomic_torch_save(self.state_dict(include_buffer), path)

    @classmethod
    def load(cls, path):
        """Rebuild the agent saved by ``save``, exactly (same actions, same next update)."""
        state = _load_checked(path, CHECKPOINT_FORMAT)
        try:
            agent = cls._from_header(state)
            agent.actor.load_state_dict(state["actor"])
            agent.critic.load_state_dict(state["critic"])
            agent.actor_target.load_state_dict(state["actor_target"])
            agent.critic_target.load_state_dict(state["critic_target"])
            agent.actor_optim.load_state_dict(state["actor_optim"])
            agent.critic_optim.load_state_dict(state["critic_optim"])
            agent.total_steps, agent.updates = int(state["total_steps"]), int(state["updates"])
            _set_rng_state(agent.rng, state["noise_rng"])
            if state["buffer"] is not None:
                agent.buffer.load_state_dict(state["buffer"])
        except (KeyError, RuntimeError, ValueError, TypeError) as e:
            raise ValueError(f"{path}: checkpoint does not match a DDPG agent: {e}") from e
        return agent

    def save_actor(self, path):
        """Write only what acting needs (config, bounds, actor weights), atomically: a small
        file (about 0.8 MB at the paper's sizes) to ship a trained policy."""
        _atomic_torch_save({"format": ACTOR_FORMAT, "config": asdict(self.config),
                            "obs_dim": self.obs_dim,
                            "action_low": torch.as_tensor(self.action_space.low),
                            "action_high": torch.as_tensor(self.action_space.high),
                            "actor": self.actor.state_dict()}, path)

    @classmethod
    def load_actor(cls, path):
        """An agent whose actor (and actor target) come from ``save_actor``'s file; its critic
        is freshly initialised, so it is for acting, not for further training."""
        state = _load_checked(path, ACTOR_FORMAT)
        try:
            agent = cls._from_header(state)
            agent.actor.load_state_dict(state["actor"])
            agent.actor_target.load_state_dict(state["actor"])
        except (KeyError, RuntimeError, ValueError, TypeError) as e:
            raise ValueError(f"{path}: actor file does not match a DDPG actor: {e}") from e
        return agent

    @classmethod
    def _from_header(cls, state):
        low, high = state["action_low"].numpy(), state["action_high"].numpy()
        space = gym.spaces.Box(low=low, high=high, dtype=low.dtype)
        return cls(int(state["obs_dim"]), space, config=DDPGConfig(**state["config"]))


def _atomic_torch_save(obj, path):
    # A crash mid-write must never leave a half-written file under the real name.
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=os.path.basename(path) + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _load_checked(path, expected_format):
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: no such checkpoint file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise ValueError(f"{path}: not a readable checkpoint (truncated or corrupt?): {e}") from e
    if not isinstance(state, dict) or state.get("format") != expected_format:
        found = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise ValueError(f"{path}: expected a {expected_format!r} file, found {found!r}")
    config_names = {f.name for f in fields(DDPGConfig)}
    if not isinstance(state.get("config"), dict) or set(state["config"]) - config_names:
        raise ValueError(f"{path}: its config does not match DDPGConfig's fields")
    return state
