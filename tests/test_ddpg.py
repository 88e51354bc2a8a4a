"""Tests of ddpg.py (paper §3.1-3.2, eqs. 1-9, Figure 2; §4.1).

Each test computes what it expects independently of the code under test: numpy forward passes
from the networks' weights, per-sample gradients and Jacobians of copies of the networks taken
before the update, finite differences, Adam's first step and the noise formulas written out.
"""
import copy
import re
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from ddpg import DDPG, STOCHASTIC_BRAKE, Batch, DDPGConfig, ReplayBuffer  # noqa: E402

TORCS_BOX = gym.spaces.Box(np.array([-1, 0, 0], np.float32), np.array([1, 1, 1], np.float32))
# Figure 2's heads with two actions: one tanh head in [-1, 1], one sigmoid head in [0, 1]; its
# noise needs two values per setting (the reference's table has three).
TWO_BOX = gym.spaces.Box(np.array([-1, 0], np.float32), np.array([1, 1], np.float32))
# The reference implementation's exploration table, written out here rather than read back.
REF_MU, REF_THETA, REF_SIGMA = [0.0, 0.5, -0.1], [0.6, 1.0, 1.0], [0.3, 0.1, 0.05]
BRAKE_ROW = (0.2, 1.0, 0.10)


def tiny_agent(space=TWO_BOX, obs_dim=3, **kw):
    # final_init_std large, so the heads leave their centres and every term shows.
    settings = dict(hidden1=4, hidden2=5, buffer_size=64, batch_size=4, seed=0,
                    final_init_std=0.5)
    n = space.low.size
    if n != 3:       # the reference's noise table has three rows: its first n here
        settings.update(noise_mu=tuple(REF_MU[:n]), noise_theta=tuple(REF_THETA[:n]),
                        noise_sigma=tuple(REF_SIGMA[:n]))
    return DDPG(obs_dim, space, **{**settings, **kw})


def random_batch(agent, n=4, seed=1, terminated=(0, 1, 0, 1)):
    rng = np.random.default_rng(seed)
    low, high = agent.action_space.low, agent.action_space.high
    return Batch(obs=rng.normal(size=(n, agent.obs_dim)).astype(np.float32),
                 action=rng.uniform(low, high, (n, low.size)).astype(np.float32),
                 reward=rng.normal(size=n).astype(np.float32),
                 next_obs=rng.normal(size=(n, agent.obs_dim)).astype(np.float32),
                 terminated=np.asarray(terminated[:n], np.float32))


def weights(module):
    return {k: v.detach().double().numpy() for k, v in module.state_dict().items()}


def relu(x):
    return np.maximum(x, 0.0)


def np_actor(actor, s):
    """Figure 2a in numpy: tanh(z) for the first action, sigmoid(z) for the others."""
    w = weights(actor)
    h = relu(relu(s @ w["net.0.weight"].T + w["net.0.bias"]) @ w["net.2.weight"].T
             + w["net.2.bias"])
    z = h @ w["net.4.weight"].T + w["net.4.bias"]
    return np.concatenate((np.tanh(z[:, :1]), 1 / (1 + np.exp(-z[:, 1:]))), axis=1)


def np_critic(critic, s, a):
    """Figure 2b in numpy: the action joins at the second (merge) layer."""
    w = weights(critic)
    h1 = relu(s @ w["state_in.weight"].T + w["state_in.bias"])
    merge = h1 @ w["state_to_merge.weight"].T + w["state_to_merge.bias"] \
        + a @ w["action_to_merge.weight"].T
    h3 = relu(merge @ w["merged.weight"].T + w["merged.bias"])
    return (h3 @ w["q_out.weight"].T + w["q_out.bias"])[:, 0]


def flat(module):
    return torch.cat([p.detach().reshape(-1) for p in module.parameters()])


def flat_grad(module):
    return torch.cat([p.grad.reshape(-1) for p in module.parameters()])


def record_critic_steps(agent):
    """The critic's gradient each time its optimiser steps (the actor's backward fills the
    critic's .grad afterwards, unused: eq. 6 zeroes it before the next step)."""
    seen, step = [], agent.critic_optim.step

    def recording_step(*args, **kwargs):
        seen.append(flat_grad(agent.critic).clone())
        return step(*args, **kwargs)
    agent.critic_optim.step = recording_step
    return seen


def perturb_targets(agent, scale=0.3):
    # Make the targets differ from the online networks, so using one for the other shows.
    g = torch.Generator().manual_seed(7)
    with torch.no_grad():
        for net in (agent.actor_target, agent.critic_target):
            for p in net.parameters():
                p.add_(scale * torch.randn(p.shape, generator=g))


def td_by_hand(agent, batch, gamma):
    """Eq. 5 with DDPG's target networks: delta = r + gamma (1 - d) Q'(s', mu'(s')) - Q(s, a)."""
    s, a, r, s2, d = (np.asarray(x, np.float64) for x in batch)
    q_next = np_critic(agent.critic_target, s2, np_actor(agent.actor_target, s2))
    return r + gamma * (1 - d) * q_next - np_critic(agent.critic, s, a)


# ---------------------------------------------------------------------------
# Figure 2: the networks
# ---------------------------------------------------------------------------

def test_networks_match_numpy_forward_passes():
    agent = tiny_agent()
    s = np.random.default_rng(0).normal(size=(6, 3))
    a = np.random.default_rng(1).uniform([-1, 0], [1, 1], (6, 2))
    with torch.no_grad():
        mu = agent.actor(torch.tensor(s, dtype=torch.float32)).double().numpy()
        q = agent.critic(torch.tensor(s, dtype=torch.float32),
                         torch.tensor(a, dtype=torch.float32)).double().numpy()
    np.testing.assert_allclose(mu, np_actor(agent.actor, s), atol=1e-5)
    np.testing.assert_allclose(q, np_critic(agent.critic, s, a), atol=1e-5)
    assert q.shape == (6,)  # one scalar Q per row, not one per action dimension


def test_actor_heads_tanh_for_steering_sigmoid_for_throttle_and_brake():
    agent = DDPG(4, TORCS_BOX, buffer_size=10)
    last = agent.actor.net[-1]
    s = torch.randn(5, 4)
    for z in (-3.0, -0.7, 0.0, 0.4, 2.5, 60.0, -60.0):
        with torch.no_grad():  # the last layer outputs z in every dimension
            last.weight.zero_()
            last.bias.fill_(z)
            out = agent.actor(s).numpy()
        sig = 1 / (1 + np.exp(-z))
        np.testing.assert_allclose(out, np.tile([np.tanh(z), sig, sig], (5, 1)), atol=1e-6)
        assert -1 <= out[0, 0] <= 1 and 0 <= out[0, 1] <= 1 and 0 <= out[0, 2] <= 1


def test_figure2_sizes_and_the_action_entering_at_the_second_layer():
    agent = DDPG(29, TORCS_BOX, buffer_size=10)
    shapes = [tuple(p.shape) for p in agent.actor.parameters()]
    assert shapes == [(300, 29), (300,), (600, 300), (600,), (3, 600), (3,)]
    c = agent.critic
    assert (c.state_in.in_features, c.state_in.out_features) == (29, 300)
    assert (c.state_to_merge.in_features, c.state_to_merge.out_features) == (300, 600)
    assert (c.action_to_merge.in_features, c.action_to_merge.out_features) == (3, 600)
    assert c.action_to_merge.bias is None  # summed with state_to_merge's bias
    assert (c.merged.in_features, c.merged.out_features, c.q_out.out_features) == (600, 600, 1)
    # The action changes nothing before the merge layer: the first layer sees the state only.
    s = torch.randn(2, 29)
    h1 = torch.relu(c.state_in(s))
    a1, a2 = torch.rand(2, 3), torch.rand(2, 3)
    with torch.no_grad():
        m1 = c.state_to_merge(h1) + c.action_to_merge(a1)
        q1 = c.q_out(torch.relu(c.merged(m1))).squeeze(-1)
        torch.testing.assert_close(c(s, a1), q1)
        assert not torch.allclose(c(s, a1), c(s, a2))


def test_final_layer_initialised_small_as_the_reference():
    agent = DDPG(29, TORCS_BOX, buffer_size=10)
    w, b = agent.actor.net[-1].weight.detach(), agent.actor.net[-1].bias.detach()
    assert 0.8e-4 < w.std().item() < 1.2e-4 and abs(w.mean().item()) < 1e-5
    assert torch.equal(b, torch.zeros(3))
    with torch.no_grad():
        a = agent.actor(torch.randn(16, 29))
    # At the heads' centres: steer ~ 0, accel and brake ~ 0.5.
    np.testing.assert_allclose(a.numpy(), np.tile([0.0, 0.5, 0.5], (16, 1)), atol=5e-3)


def test_targets_start_as_exact_copies_in_their_own_memory():
    agent = tiny_agent()
    for online, target in ((agent.actor, agent.actor_target), (agent.critic, agent.critic_target)):
        for p, pt in zip(online.parameters(), target.parameters()):
            assert torch.equal(p, pt) and p.data_ptr() != pt.data_ptr()
            assert not pt.requires_grad


# ---------------------------------------------------------------------------
# Eq. 5: the TD error, from the target networks
# ---------------------------------------------------------------------------

def test_eq5_td_error_row_by_row_terminated_and_not_from_the_target_networks():
    batch = random_batch(tiny_agent())
    deltas = []
    for i in range(4):  # one row per update: its loss is delta_i^2, its |delta| is |delta_i|
        agent = tiny_agent(gamma=0.9)
        perturb_targets(agent)
        row = Batch(*(x[i:i + 1] for x in batch))
        delta = td_by_hand(agent, row, 0.9)[0]
        out = agent.update(row)
        assert out["td_error_abs_mean"] == pytest.approx(abs(delta), rel=1e-5)
        assert out["critic_loss"] == pytest.approx(delta ** 2, rel=1e-5)
        deltas.append(delta)
    # Rows 1 and 3 are terminated: no bootstrap, delta = r - Q(s, a).
    fresh = tiny_agent()
    q = np_critic(fresh.critic, batch.obs.astype(np.float64), batch.action.astype(np.float64))
    np.testing.assert_allclose(np.array(deltas)[[1, 3]], (batch.reward - q)[[1, 3]], atol=1e-5)
    # Rows 0 and 2 bootstrap, and from the targets: the online networks give other numbers.
    online = tiny_agent(gamma=0.9)
    online.actor_target, online.critic_target = online.actor, online.critic
    assert np.all(np.abs(td_by_hand(online, batch, 0.9) - deltas)[[0, 2]] > 1e-2)


def test_eq5_gamma_scales_the_bootstrap_only():
    agent0, agent1 = tiny_agent(gamma=0.0), tiny_agent(gamma=1.0)
    for agent in (agent0, agent1):
        perturb_targets(agent)
    batch = random_batch(agent0, terminated=(0, 0, 0, 0))
    loss0 = agent0.update(batch)["critic_loss"]
    loss1 = agent1.update(batch)["critic_loss"]
    assert loss0 == pytest.approx(np.mean(td_by_hand(tiny_agent(), batch, 0.0) ** 2), rel=1e-5)
    assert loss1 != pytest.approx(loss0, rel=1e-3)


# ---------------------------------------------------------------------------
# Eq. 6: the critic step
# ---------------------------------------------------------------------------

def test_eq6_critic_gradient_and_adam_step_by_hand():
    agent = tiny_agent(critic_lr=1e-3, actor_lr=1e-4)
    perturb_targets(agent)
    batch = random_batch(agent)
    s, a = (torch.tensor(x) for x in (batch.obs, batch.action))
    delta = td_by_hand(agent, batch, agent.config.gamma)
    critic_before = copy.deepcopy(agent.critic)
    w_before = flat(agent.critic).clone()
    stepped = record_critic_steps(agent)

    out = agent.update(batch)

    assert out["critic_loss"] == pytest.approx(np.mean(delta ** 2), rel=1e-5)
    assert out["td_error_abs_mean"] == pytest.approx(np.mean(np.abs(delta)), rel=1e-5)
    assert out["q_mean"] == pytest.approx(
        np.mean(np_critic(critic_before, batch.obs.astype(np.float64),
                          batch.action.astype(np.float64))), rel=1e-5)
    # d mean(delta^2) / dw = -(2/B) sum_i delta_i grad_w Q(s_i, a_i): eq. 6's direction.
    expected = torch.zeros_like(w_before)
    for i in range(4):
        grads = torch.autograd.grad(critic_before(s[i:i + 1], a[i:i + 1]).sum(),
                                    list(critic_before.parameters()))
        expected += -2.0 / 4 * float(delta[i]) * torch.cat([g.reshape(-1) for g in grads])
    # The gradient the critic stepped with is eq. 6's alone.
    (g,) = stepped
    torch.testing.assert_close(g, expected, atol=1e-6, rtol=1e-4)
    # Adam's first step moves each weight by lr * g / (|g| + eps), against the gradient, and
    # the actor step after it leaves the critic's weights where eq. 6 put them.
    torch.testing.assert_close(flat(agent.critic), w_before - 1e-3 * g / (g.abs() + 1e-8),
                               atol=1e-7, rtol=0)


# ---------------------------------------------------------------------------
# Eqs. 3, 4, 7: the actor step
# ---------------------------------------------------------------------------

def test_eq7_actor_gradient_is_the_chain_rule_through_the_updated_critic():
    agent = tiny_agent(critic_lr=1e-3, actor_lr=1e-4)
    batch = random_batch(agent)
    actor_before = copy.deepcopy(agent.actor)
    theta_before = flat(agent.actor).clone()
    out = agent.update(batch)
    critic_now = agent.critic  # eq. 7 uses the critic just updated by eq. 6
    s = torch.from_numpy(batch.obs)
    params = list(actor_before.parameters())
    expected = torch.zeros_like(theta_before)
    for i in range(4):
        mu_i = actor_before(s[i:i + 1])[0]
        # The Jacobian d mu(s_i) / d theta, one row per action dimension.
        jac = torch.stack([torch.cat([g.reshape(-1) for g in torch.autograd.grad(
            mu_i[j], params, retain_graph=True)]) for j in range(2)])
        a = mu_i.detach().clone().requires_grad_(True)
        (grad_a,) = torch.autograd.grad(critic_now(s[i:i + 1], a[None]).sum(), a)
        expected += -(jac.T @ grad_a) / 4  # minus: the loss is -Q, so descending it climbs Q
    g = flat_grad(agent.actor)
    torch.testing.assert_close(g, expected, atol=1e-6, rtol=1e-4)
    mu_np = np_actor(actor_before, batch.obs.astype(np.float64))
    assert out["actor_loss"] == pytest.approx(
        -np.mean(np_critic(critic_now, batch.obs.astype(np.float64), mu_np)), rel=1e-5)

    # Finite differences of J(theta) = -mean Q(s, mu_theta(s)) in float64, along a direction.
    actor64, critic64 = copy.deepcopy(actor_before).double(), copy.deepcopy(critic_now).double()
    v = torch.randn(theta_before.shape, generator=torch.Generator().manual_seed(3),
                    dtype=torch.float64)

    def loss_at(t):
        torch.nn.utils.vector_to_parameters(t, actor64.parameters())
        with torch.no_grad():
            return -critic64(s.double(), actor64(s.double())).mean().item()

    theta64, h = theta_before.double(), 1e-5
    fd = (loss_at(theta64 + h * v) - loss_at(theta64 - h * v)) / (2 * h)
    assert fd == pytest.approx(float(g.double() @ v), rel=1e-3, abs=1e-8)
    # The actor moved, by Adam's first step at the ACTOR's learning rate (1e-4, not 1e-3).
    torch.testing.assert_close(flat(agent.actor), theta_before - 1e-4 * g / (g.abs() + 1e-8),
                               atol=1e-8, rtol=0)
    assert (flat(agent.actor) - theta_before).abs().max() > 5e-5


def critic_gradient_by_hand(agent, batch):
    """d mean(delta^2) / dw from per-sample gradients of a copy of the critic (eq. 6)."""
    delta, critic = td_by_hand(agent, batch, agent.config.gamma), copy.deepcopy(agent.critic)
    s, a = torch.tensor(batch.obs), torch.tensor(batch.action)
    grads = [torch.autograd.grad(critic(s[i:i + 1], a[i:i + 1]).sum(), list(critic.parameters()))
             for i in range(len(delta))]
    return sum(-2.0 / len(delta) * float(d) * torch.cat([x.reshape(-1) for x in g])
               for d, g in zip(delta, grads))


def test_every_update_starts_from_fresh_gradients_and_adam_keeps_its_moments():
    agent = tiny_agent(critic_lr=1e-3)
    perturb_targets(agent)
    b1, b2 = random_batch(agent, seed=1), random_batch(agent, seed=2, terminated=(0, 0, 1, 0))
    stepped = record_critic_steps(agent)
    agent.update(b1)
    w1 = flat(agent.critic).clone()
    g2_by_hand, actor_before = critic_gradient_by_hand(agent, b2), copy.deepcopy(agent.actor)
    agent.update(b2)
    g1, g2 = stepped
    torch.testing.assert_close(g2, g2_by_hand, atol=1e-6, rtol=1e-4)  # not g1 + g2
    s = torch.tensor(b2.obs)  # the actor's too: eq. 7's gradient for this batch alone
    expected = torch.autograd.grad(-agent.critic(s, actor_before(s)).mean(),
                                   list(actor_before.parameters()))
    torch.testing.assert_close(flat_grad(agent.actor), torch.cat([e.reshape(-1) for e in expected]),
                               atol=1e-7, rtol=1e-4)
    # Adam's second step: m = b1 m + (1 - b1) g, v = b2 v + (1 - b2) g^2, bias-corrected.
    m = 0.9 * (0.1 * g1) + 0.1 * g2
    v = 0.999 * (0.001 * g1 ** 2) + 0.001 * g2 ** 2
    step = 1e-3 * (m / (1 - 0.9 ** 2)) / ((v / (1 - 0.999 ** 2)).sqrt() + 1e-8)
    torch.testing.assert_close(flat(agent.critic), w1 - step, atol=1e-7, rtol=0)


def test_update_takes_a_batch_of_float64_arrays_too():
    a, b = tiny_agent(), tiny_agent()
    batch = random_batch(a)
    assert a.update(batch) == b.update(Batch(*(x.astype(np.float64) for x in batch)))


def test_optimisers_are_adam_over_each_networks_own_parameters():
    agent = tiny_agent(actor_lr=2e-4, critic_lr=3e-3)
    for optim, net, lr in ((agent.actor_optim, agent.actor, 2e-4),
                           (agent.critic_optim, agent.critic, 3e-3)):
        assert isinstance(optim, torch.optim.Adam)
        (group,) = optim.param_groups
        assert group["lr"] == lr and group["fused"]
        assert [id(p) for p in group["params"]] == [id(p) for p in net.parameters()]


# ---------------------------------------------------------------------------
# Eqs. 8-9: soft target updates
# ---------------------------------------------------------------------------

def test_eq8_eq9_soft_updates_by_hand():
    agent = tiny_agent(tau=0.3)
    perturb_targets(agent)
    old = {"actor": flat(agent.actor_target).clone(), "critic": flat(agent.critic_target).clone()}
    agent.update(random_batch(agent))
    for name in ("actor", "critic"):  # eq. 8: theta' (the actor's), eq. 9: w' (the critic's)
        online, target = flat(getattr(agent, name)), flat(getattr(agent, name + "_target"))
        torch.testing.assert_close(target, 0.3 * online + 0.7 * old[name], atol=1e-6, rtol=0)
    assert agent.updates == 1


# ---------------------------------------------------------------------------
# Acting and exploration (eq. 1)
# ---------------------------------------------------------------------------

def test_greedy_act_is_mu_of_s_and_never_explores():
    agent = tiny_agent(TORCS_BOX, obs_dim=4, stochastic_brake=True)
    obs = np.array([0.3, -0.2, 0.1, 0.5])
    state = copy.deepcopy(agent.noise.rng.bit_generator.state)
    expected = np_actor(agent.actor, obs[None])[0]
    for _ in range(5):
        np.testing.assert_allclose(agent.act(obs), expected, atol=1e-6)
    assert agent.total_steps == 0 and agent.epsilon == 1.0
    assert agent.noise.rng.bit_generator.state == state  # no draw at all
    assert not np.allclose(agent.act(obs, explore=True), expected, atol=1e-3)
    assert agent.total_steps == 1


def test_eq1_reference_noise_per_dimension_with_linear_epsilon():
    agent = tiny_agent(TORCS_BOX, obs_dim=4, epsilon_decay_steps=8)
    np.testing.assert_array_equal(agent.noise.mu, REF_MU)
    np.testing.assert_array_equal(agent.noise.theta, REF_THETA)
    np.testing.assert_array_equal(agent.noise.sigma, REF_SIGMA)
    obs = np.array([0.3, -0.2, 0.1, 0.5])
    greedy = np_actor(agent.actor, obs[None])[0]
    for k in range(11):
        eps = max(0.0, 1 - k / 8)
        assert agent.epsilon == pytest.approx(eps)
        z = copy.deepcopy(agent.noise.rng).standard_normal(3)
        # theta (mu - a) + sigma z: memoryless, drawn from the current action, not OU's state.
        noise = np.multiply(REF_THETA, np.subtract(REF_MU, greedy)) + np.multiply(REF_SIGMA, z)
        expected = np.clip(greedy + eps * noise, [-1, 0, 0], [1, 1, 1])
        np.testing.assert_allclose(agent.act(obs, explore=True), expected, atol=1e-6)
    assert agent.total_steps == 11 and agent.epsilon == 0.0


def test_noise_takes_one_value_per_action():
    # the defaults are the reference's three rows, for [steer, accel, brake]
    agent = tiny_agent(TORCS_BOX)
    a = np.array([0.5, 0.2, 0.9])
    z = copy.deepcopy(agent.noise.rng).standard_normal(3)
    np.testing.assert_allclose(agent.noise(a), np.multiply(REF_THETA, np.subtract(REF_MU, a))
                               + np.multiply(REF_SIGMA, z), atol=1e-12)
    # two actions, two values each, as given
    given = tiny_agent(TWO_BOX, noise_mu=[0.1, 0.2], noise_theta=(1.0, 2.0),
                       noise_sigma=(0.0, 0.5))
    a = np.array([0.5, 1.0])
    z = copy.deepcopy(given.noise.rng).standard_normal(2)
    np.testing.assert_allclose(given.noise(a), np.array([1.0, 2.0]) * (np.array([0.1, 0.2]) - a)
                               + np.array([0.0, 0.5]) * z, atol=1e-12)
    # the reference's three rows do not fit two actions: an error naming the setting
    for name in ("noise_mu", "noise_theta", "noise_sigma"):
        with pytest.raises(ValueError, match=f"DDPGConfig.{name} needs 2 values"):
            tiny_agent(TWO_BOX, **{name: (0.0, 0.5, -0.1)})
    with pytest.raises(ValueError, match="noise_mu needs 2 values"):
        DDPG(3, TWO_BOX)


def test_stochastic_brake_draws_its_coin_after_the_normals():
    agent = tiny_agent(TORCS_BOX, obs_dim=4, stochastic_brake=True, brake_prob=0.5)
    a = np.array([0.1, 0.6, 0.2])
    branches = set()
    for _ in range(40):
        rng = copy.deepcopy(agent.noise.rng)
        z, braking = rng.standard_normal(3), rng.random() < 0.5
        mu, theta, sigma = list(REF_MU), list(REF_THETA), list(REF_SIGMA)
        if braking:
            mu[2], theta[2], sigma[2] = BRAKE_ROW
        expected = np.multiply(theta, np.subtract(mu, a)) + np.multiply(sigma, z)
        np.testing.assert_allclose(agent.noise(a), expected, atol=1e-12)
        branches.add(braking)
    assert branches == {True, False}
    always = tiny_agent(TORCS_BOX, obs_dim=4, stochastic_brake=True, brake_prob=1.0)
    z = copy.deepcopy(always.noise.rng).standard_normal(3)
    assert always.noise(a)[2] == pytest.approx(1.0 * (0.2 - 0.2) + 0.10 * z[2])
    never = tiny_agent(TORCS_BOX, obs_dim=4, stochastic_brake=True, brake_prob=0.0)
    z = copy.deepcopy(never.noise.rng).standard_normal(3)
    assert never.noise(a)[2] == pytest.approx(1.0 * (-0.1 - 0.2) + 0.05 * z[2])


def test_gaussian_noise_scales_with_the_half_range():
    # half ranges: 1 for the steer in [-1, 1], 0.5 for a pedal in [0, 1]
    agent = tiny_agent(TORCS_BOX, noise="gaussian", gaussian_sigma=0.2)
    z = copy.deepcopy(agent.noise.rng).standard_normal(3)
    np.testing.assert_allclose(agent.noise(np.array([0.3, 0.2, 0.9])),
                               0.2 * np.array([1.0, 0.5, 0.5]) * z)


@pytest.mark.parametrize("space", [TORCS_BOX, TWO_BOX, gym.spaces.Box(-1.0, 1.0, (1,), np.float32)])
def test_actions_stay_inside_bounds_in_the_spaces_dtype_and_shape(space):
    agent = tiny_agent(space, obs_dim=5, final_init_std=50.0, epsilon_decay_steps=10**6,
                       noise_sigma=(5.0,) * space.low.size)
    rng = np.random.default_rng(0)
    for scale in (0.0, 1.0, 1e6, 1e30):
        for _ in range(10):
            obs = scale * rng.choice([-1.0, 1.0], size=5)
            for explore in (False, True):
                a = agent.act(obs, explore=explore)
                assert a.shape == space.shape and a.dtype == space.dtype
                assert np.all(a >= space.low) and np.all(a <= space.high), (obs, a)


def test_act_rejects_nan_inf_and_wrong_size():
    agent = tiny_agent()
    for bad in ([np.nan, 0, 0], [0, np.inf, 0], [0, 0, -np.inf]):
        with pytest.raises(ValueError, match="finite"):
            agent.act(np.array(bad))
    for bad in (np.zeros(4), np.zeros(2)):
        with pytest.raises(ValueError, match="expected 3"):
            agent.act(bad)


# ---------------------------------------------------------------------------
# Replay buffer
# ---------------------------------------------------------------------------

def fill(buffer, n):
    for i in range(n):  # reward i + 1: a never-written row (all zeros) is recognisable
        buffer.add([i, -i], [i], float(i + 1), [i + 1, -i - 1], i % 2 == 1)


def test_buffer_wraps_around_and_keeps_rows_whole():
    buf = ReplayBuffer(2, 1, capacity=5, seed=0)
    fill(buf, 8)
    assert len(buf) == 5 and buf.ptr == 3
    np.testing.assert_array_equal(buf.reward, [6, 7, 8, 4, 5])  # rows 0-2 overwritten by 5-7
    b = buf.sample(2000)
    assert set(b.reward.tolist()) == {4.0, 5.0, 6.0, 7.0, 8.0}
    i = b.reward - 1
    np.testing.assert_array_equal(b.obs, np.stack([i, -i], 1))
    np.testing.assert_array_equal(b.action[:, 0], i)
    np.testing.assert_array_equal(b.next_obs, np.stack([i + 1, -i - 1], 1))
    np.testing.assert_array_equal(b.terminated, i % 2)
    assert all(x.dtype == np.float32 for x in b)


def test_buffer_samples_only_rows_written_uniformly_with_replacement():
    buf = ReplayBuffer(2, 1, capacity=10, seed=0)
    with pytest.raises(ValueError, match="ReplayBuffer.sample: the buffer is empty"):
        buf.sample(4)
    fill(buf, 3)
    b = buf.sample(3000)  # more than it holds: with replacement
    assert len(b.reward) == 3000 and set(b.reward.tolist()) == {1.0, 2.0, 3.0}
    counts = np.bincount(b.reward.astype(int))[1:]
    assert np.all(np.abs(counts - 1000) < 120), counts  # ~5 sigma
    fill(buf, 1)
    assert len(buf) == 4 and buf.sample(1).reward.shape == (1,)


# ---------------------------------------------------------------------------
# Determinism, checkpoints, configuration
# ---------------------------------------------------------------------------

def run_steps(agent, n, seed=0):
    rng = np.random.default_rng(seed)
    actions, stats = [], []
    obs = rng.normal(size=agent.obs_dim)
    for t in range(n):
        a = agent.act(obs, explore=True)
        nxt = rng.normal(size=agent.obs_dim)
        agent.buffer.add(obs, a, float(rng.normal()), nxt, t % 7 == 6)
        obs = nxt
        actions.append(a)
        if t >= 3:
            stats.append(agent.update(agent.buffer.sample(agent.config.batch_size)))
    return np.array(actions), stats


def test_seeded_runs_repeat_exactly_and_leave_torchs_rng_alone():
    torch_state = torch.random.get_rng_state()
    a1, s1 = run_steps(tiny_agent(seed=5), 15)
    a2, s2 = run_steps(tiny_agent(seed=5), 15)
    assert torch.equal(torch.random.get_rng_state(), torch_state)
    a3, s3 = run_steps(tiny_agent(seed=6), 15)
    np.testing.assert_array_equal(a1, a2)
    assert s1 == s2
    assert not np.array_equal(a1, a3) and s1 != s3
    first = flat(tiny_agent(seed=5).critic)
    torch.rand(100)  # wherever the global RNG stands, the agent's initialisation is the same
    assert torch.equal(flat(tiny_agent(seed=5).critic), first)


def test_save_load_gives_the_same_next_actions_and_update(tmp_path):
    agent = tiny_agent(epsilon_decay_steps=50)
    run_steps(agent, 12)
    path = tmp_path / "ck.pt"
    agent.save(path)
    assert [p.name for p in tmp_path.iterdir()] == ["ck.pt"]  # no temporary file left
    back = DDPG.load(path)
    assert (back.total_steps, back.updates) == (12, 9) == (agent.total_steps, agent.updates)
    assert back.config == agent.config and back.action_space == agent.action_space
    for name in Batch._fields:
        np.testing.assert_array_equal(getattr(back.buffer, name), getattr(agent.buffer, name))
    assert (back.buffer.ptr, len(back.buffer)) == (agent.buffer.ptr, len(agent.buffer))
    obs = np.array([0.2, -1.0, 0.4])
    np.testing.assert_array_equal(back.act(obs), agent.act(obs))
    np.testing.assert_array_equal(back.act(obs, explore=True), agent.act(obs, explore=True))
    a_next, s_next = run_steps(agent, 6, seed=9)
    b_next, t_next = run_steps(back, 6, seed=9)  # samples, Adam moments, noise: all the same
    np.testing.assert_array_equal(a_next, b_next)
    assert s_next == t_next
    for name in ("actor", "critic", "actor_target", "critic_target"):
        assert torch.equal(flat(getattr(back, name)), flat(getattr(agent, name)))



def test_save_actor_is_small_and_acts_the_same(tmp_path):
    agent = DDPG(29, TORCS_BOX, final_init_std=0.3, buffer_size=10, seed=3)
    path = tmp_path / "actor.pt"
    agent.save_actor(path)
    assert path.stat().st_size < 2**20  # the actor's ~190k weights, not the critic's ~550k
    back = DDPG.load_actor(path)
    assert back.config == agent.config
    for o in np.random.default_rng(0).normal(size=(5, 29)):
        np.testing.assert_array_equal(back.act(o), agent.act(o))






def test_a_float64_action_space_survives_the_round_trip(tmp_path):
    space = gym.spaces.Box(np.array([-1.0, 0.0]), np.array([1.0, 1.0]), dtype=np.float64)
    agent = tiny_agent(space)
    agent.save(tmp_path / "ck.pt")
    agent.save_actor(tmp_path / "actor.pt")
    obs = np.array([0.1, 0.2, 0.3])
    for back in (DDPG.load(tmp_path / "ck.pt"), DDPG.load_actor(tmp_path / "actor.pt")):
        assert back.action_space == space and back.act(obs).dtype == np.float64
        np.testing.assert_array_equal(back.act(obs), agent.act(obs))


def test_corrupt_missing_or_mismatched_files_give_clear_errors(tmp_path):
    agent = tiny_agent()
    good, actor_only = tmp_path / "good.pt", tmp_path / "actor.pt"
    agent.save(good)
    agent.save_actor(actor_only)
    data = good.read_bytes()
    truncated, garbage = tmp_path / "truncated.pt", tmp_path / "garbage.pt"
    truncated.write_bytes(data[: len(data) // 2])
    garbage.write_bytes(b"not a checkpoint at all")
    for bad in (truncated, garbage):
        for load in (DDPG.load, DDPG.load_actor):
            with pytest.raises(ValueError, match=re.escape(str(bad))):
                load(bad)
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        DDPG.load(tmp_path / "missing.pt")
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        DDPG.load_actor(tmp_path / "missing.pt")
    with pytest.raises(ValueError, match="expected a 'ddpg-checkpoint-v2' file, found 'ddpg-a"):
        DDPG.load(actor_only)
    with pytest.raises(ValueError, match="expected a 'ddpg-actor-v2' file, found 'ddpg-c"):
        DDPG.load_actor(good)
    state = torch.load(good, weights_only=True)
    for key, value in (("obs_dim", 7), ("format", "ddpg-checkpoint-v1"),
                       ("config", {**state["config"], "no_such_field": 1})):
        wrong = tmp_path / f"wrong_{key}.pt"
        torch.save({**state, key: value}, wrong)
        with pytest.raises(ValueError, match=re.escape(str(wrong))):
            DDPG.load(wrong)
    pickled = tmp_path / "pickled.pt"  # weights_only: a pickled object is refused, not run
    torch.save({**state, "extra": __import__("fractions").Fraction(1, 3)}, pickled)
    with pytest.raises(ValueError, match="pickled.pt"):
        DDPG.load(pickled)
    torch.save([1, 2, 3], tmp_path / "list.pt")
    with pytest.raises(ValueError, match="found 'list'"):
        DDPG.load(tmp_path / "list.pt")


def test_config_defaults_overrides_and_bad_values():
    d = DDPGConfig()
    assert (d.buffer_size, d.gamma, d.actor_lr, d.critic_lr, d.batch_size, d.tau, d.hidden1,
            d.hidden2, d.final_init_std, d.epsilon_decay_steps) == \
        (100_000, 0.99, 1e-4, 1e-3, 32, 0.001, 300, 600, 1e-4, 100_000)
    assert (d.noise, d.stochastic_brake, d.brake_prob) == ("reference", False, 0.1)
    assert (d.noise_mu, d.noise_theta, d.noise_sigma) == (tuple(REF_MU), tuple(REF_THETA),
                                                          tuple(REF_SIGMA))
    assert STOCHASTIC_BRAKE == BRAKE_ROW
    agent = DDPG(3, TORCS_BOX, config=DDPGConfig(gamma=0.5, buffer_size=10), tau=0.25)
    assert (agent.config.gamma, agent.config.tau, agent.buffer.capacity) == (0.5, 0.25, 10)
    with pytest.raises(TypeError, match="learning_rate"):
        DDPG(3, TORCS_BOX, learning_rate=1e-3)
    for bad in (dict(buffer_size=0), dict(batch_size=-1), dict(hidden1=0), dict(actor_lr=0.0),
                dict(critic_lr=-1e-3), dict(tau=0.0), dict(tau=1.5), dict(gamma=1.01),
                dict(gamma=-0.1), dict(brake_prob=1.2), dict(epsilon_decay_steps=0),
                dict(final_init_std=0.0), dict(gaussian_sigma=-0.1), dict(hidden2=0)):
        (name,) = bad
        with pytest.raises(ValueError, match=f"DDPGConfig.{name}"):
            DDPG(3, TORCS_BOX, **bad)
    for edge in (dict(gamma=0.0), dict(gamma=1.0), dict(tau=1.0), dict(brake_prob=0.0),
                 dict(brake_prob=1.0)):
        DDPGConfig(**edge)  # the ends of the ranges are allowed
    with pytest.raises(ValueError, match="'reference' or 'gaussian'"):
        DDPGConfig(noise="ou")


def test_num_threads_sets_torchs_thread_count():
    before = torch.get_num_threads()
    try:
        tiny_agent(num_threads=1)
        assert torch.get_num_threads() == 1
        tiny_agent(num_threads=0)
        assert torch.get_num_threads() == 1  # 0 leaves it alone
    finally:
        torch.set_num_threads(before)


def test_eq8_tags_the_actors_target_and_eq9_the_critics():
    # (one home per equation: tests/test_read_along.py) The paper's eq. 8 is theta', the
    # actor's target; eq. 9 is w', the critic's: each tag on the line that updates its own
    lines = (ROOT / "ddpg.py").read_text().splitlines()
    (eq8,) = [line for line in lines if "# eq. 8" in line]
    (eq9,) = [line for line in lines if "# eq. 9" in line]
    assert "theta'" in eq8 and "theta_targ" in eq8.split("#")[0]
    assert "w'" in eq9 and "w_targ" in eq9.split("#")[0]


def test_sizes_init_and_replay_seed_follow_the_config():
    agent = DDPG(7, TORCS_BOX, hidden1=16, hidden2=24, final_init_std=0.5, seed=3)
    shapes = [tuple(p.shape) for p in agent.critic.parameters()]
    assert shapes == [(16, 7), (16,), (24, 16), (24,), (24, 3), (24, 24), (24,), (1, 24), (1,)]
    assert [tuple(p.shape) for p in agent.actor.parameters()][::2] == [(16, 7), (24, 16), (3, 24)]
    last = list(agent.actor.parameters())[-2].detach().numpy()
    assert 0.35 < last.std() < 0.65                 # N(0, 0.5^2), not the default 1e-4
    # the actor's bounds are not trained, so not in its weights
    assert all("bounds" not in name for name in agent.actor.state_dict())
    # replay sampling is seeded by the agent's seed
    def sampled(seed):
        a = DDPG(7, TORCS_BOX, hidden1=4, hidden2=4, seed=seed)
        for i in range(50):
            a.buffer.add(np.full(7, i, np.float32), np.zeros(3, np.float32), float(i),
                         np.zeros(7, np.float32), False)
        return a.buffer.sample(16).reward.tolist()
    assert sampled(3) == sampled(3) and sampled(3) != sampled(4)


def test_a_file_that_is_not_a_torch_save_says_so(tmp_path):
    text = tmp_path / "notes.pt"
    text.write_text("# not a checkpoint\n")
    with pytest.raises(ValueError, match=r"notes.pt: cannot load it as a 'ddpg-actor-v2' file: "
                                         r"not tensors torch.save wrote$"):
        DDPG.load_actor(text)



def test_the_action_space_must_be_figure2s_heads():
    # tanh for the first action, sigmoid for the rest: other bounds are refused, not rescaled
    for low, high in (([-2, 0.5], [2, 3]), ([-1, -1], [1, 1]), ([0, 0], [1, 1]),
                      ([-1, 0, 0], [1, 1, 2])):
        space = gym.spaces.Box(np.array(low, np.float32), np.array(high, np.float32))
        with pytest.raises(ValueError, match=r"\[-1, 1\], then \[0, 1\].*RescaleAction"):
            DDPG(3, space, noise_mu=(0.0,) * len(low), noise_theta=(0.6,) * len(low),
                 noise_sigma=(0.3,) * len(low))
    # Pendulum's torque in [-2, 2], rescaled to [-1, 1]: one tanh head, one noise value each
    one = np.ones(1, np.float32)
    env = gym.wrappers.RescaleAction(gym.make("Pendulum-v1"), -one, one)
    agent = DDPG(3, env.action_space, hidden1=8, hidden2=8, noise_mu=(0.0,),
                 noise_theta=(0.15,), noise_sigma=(0.2,))
    obs, _ = env.reset(seed=0)
    a = agent.act(obs, explore=True)
    assert a.shape == (1,) and -1.0 <= a[0] <= 1.0
    env.close()


def test_a_checkpoint_after_the_buffer_wrapped_restores_its_ring(tmp_path):
    # a ring of 5 rows after 13 transitions: transition k (reward k + 1) sits in row k % 5,
    # so rows 0-4 hold transitions 10, 11, 12, 8, 9, and the next write goes to row 3
    agent = tiny_agent(buffer_size=5, batch_size=2)
    for k in range(13):
        agent.buffer.add([k, -k, 0.5 * k], [0.1 * (k % 10) - 0.5, 0.05 * (k % 10)], float(k + 1),
                         [k + 1, 0, 0], k % 3 == 0)
    expected = [10, 11, 12, 8, 9]
    np.testing.assert_array_equal(agent.buffer.reward, np.add(expected, 1))
    assert (agent.buffer.ptr, len(agent.buffer)) == (3, 5)
    agent.buffer.sample(4)          # the sampler moved on from its seed, as in training
    agent.save(tmp_path / "ck.pt")
    back = DDPG.load(tmp_path / "ck.pt")
    # the same rows in the same places, by the values written, not only equal to the original's
    np.testing.assert_array_equal(back.buffer.reward, np.add(expected, 1))
    np.testing.assert_array_equal(back.buffer.obs[:, 0], expected)
    np.testing.assert_array_equal(back.buffer.next_obs[:, 0], np.add(expected, 1))
    np.testing.assert_array_equal(back.buffer.terminated, [k % 3 == 0 for k in expected])
    for name in Batch._fields:
        np.testing.assert_array_equal(getattr(back.buffer, name), getattr(agent.buffer, name))
    assert (back.buffer.ptr, len(back.buffer), back.buffer.capacity) == (3, 5, 5)
    # the same sampling: the sampler's state came back too
    for _ in range(3):
        for x, y in zip(back.buffer.sample(7), agent.buffer.sample(7)):
            np.testing.assert_array_equal(x, y)
    # the next transition overwrites row 3 (transition 8, the oldest), in both
    for buf in (agent.buffer, back.buffer):
        buf.add([13, -13, 6.5], [0.0, 0.0], 14.0, [14, 0, 0], False)
        np.testing.assert_array_equal(buf.reward, [11, 12, 13, 14, 10])
        assert buf.ptr == 4
    for x, y in zip(back.buffer.sample(9), agent.buffer.sample(9)):
        np.testing.assert_array_equal(x, y)
