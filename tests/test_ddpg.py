"""Tests of ddpg.py (paper §3.1-3.2, eqs. 1-9, Figure 2). Each computes its quantity
independently of the code under test (numpy forward passes, per-sample gradients, explicit
Jacobians, finite differences) and compares."""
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
from ddpg import DDPG, Batch, DDPGConfig, FlatAdam, FlatParameters, ReplayBuffer  # noqa: E402

TORCS_BOX = gym.spaces.Box(np.array([-1, 0, 0], np.float32), np.array([1, 1, 1], np.float32))
# One symmetric dimension (tanh head) and one asymmetric (sigmoid head).
MIXED_BOX = gym.spaces.Box(np.array([-2, 0.5], np.float32), np.array([2, 3], np.float32))


def tiny_agent(space=MIXED_BOX, obs_dim=3, **kw):
    # final_init_std large so the heads leave their centres and every term shows in the output.
    settings = dict(hidden1=4, hidden2=5, buffer_size=64, batch_size=4, seed=0,
                    final_init_std=0.5)
    return DDPG(obs_dim, space, **{**settings, **kw})


def random_batch(agent, n=4, seed=1, terminated=(0, 1, 0, 1)):
    rng = np.random.default_rng(seed)
    return Batch(obs=rng.normal(size=(n, agent.obs_dim)).astype(np.float32),
                 action=rng.uniform(agent.low, agent.high, (n, agent.act_dim)).astype(np.float32),
                 reward=rng.normal(size=n).astype(np.float32),
                 next_obs=rng.normal(size=(n, agent.obs_dim)).astype(np.float32),
                 terminated=np.asarray(terminated, np.float32))


def as_tensors(batch):
    return [torch.from_numpy(np.asarray(x)) for x in batch]


def weights(module):
    return [p.detach().double().numpy() for p in module.parameters()]


def relu(x):
    return np.maximum(x, 0.0)


def np_actor(actor, s, low, high):
    """Figure 2a in numpy: tanh head on symmetric bounds, sigmoid head otherwise."""
    w1, b1, w2, b2, w3, b3 = weights(actor)
    z = relu(relu(s @ w1.T + b1) @ w2.T + b2) @ w3.T + b3
    symmetric = np.isclose(low, -high)
    return np.where(symmetric, high * np.tanh(z), low + (high - low) / (1 + np.exp(-z)))


def np_critic(critic, s, a):
    """Figure 2b in numpy: the action joins at the second (merge) layer."""
    ws, bs, wm, bm, wa, wh, bh, wq, bq = weights(critic)
    merge = relu(s @ ws.T + bs) @ wm.T + bm + a @ wa.T
    return (relu(merge @ wh.T + bh) @ wq.T + bq)[:, 0]


def flat(module):
    return torch.cat([p.detach().reshape(-1) for p in module.parameters()])


def perturb_targets(agent, scale=0.3):
    # Make the targets differ from the online networks, so using one for the other shows.
    g = torch.Generator().manual_seed(7)
    for net in (agent.actor_target, agent.critic_target):
        with torch.no_grad():
            for p in net.parameters():
                p.add_(scale * torch.randn(p.shape, generator=g))


# ---------------------------------------------------------------------------
# Networks and initialisation
# ---------------------------------------------------------------------------

def test_networks_match_numpy_forward_and_heads():
    agent = tiny_agent()
    s = np.random.default_rng(0).normal(size=(6, 3))
    st = torch.tensor(s, dtype=torch.float32)
    with torch.no_grad():
        mu = agent.actor(st).double().numpy()
        q = agent.critic(st, agent.actor(st)).double().numpy()
    np.testing.assert_allclose(mu, np_actor(agent.actor, s, agent.low, agent.high), atol=1e-5)
    np.testing.assert_allclose(q, np_critic(agent.critic, s, mu), atol=1e-5)
    assert agent.critic(st, agent.actor(st)).shape == (6,)  # one scalar Q per row


def test_targets_start_as_exact_copies_in_their_own_memory():
    agent = tiny_agent()
    for online, target in ((agent.actor, agent.actor_target), (agent.critic, agent.critic_target)):
        for p, pt in zip(online.parameters(), target.parameters()):
            assert torch.equal(p, pt)
            assert p.data_ptr() != pt.data_ptr()


def test_final_layer_initialised_small_as_reference():
    agent = DDPG(29, TORCS_BOX, buffer_size=10)
    w = agent.actor.net[-1].weight.detach()
    assert 0.5e-4 < w.std().item() < 2e-4 and w.abs().max().item() < 1e-3
    with torch.no_grad():
        a = agent.actor(torch.randn(16, 29))
    # Near the heads' centres: steer ~ 0, accel and brake ~ 0.5.
    np.testing.assert_allclose(a.numpy(), np.tile([0.0, 0.5, 0.5], (16, 1)), atol=5e-3)


# ---------------------------------------------------------------------------
# Eq. 5: the TD error
# ---------------------------------------------------------------------------

def test_eq5_td_target_by_hand_terminated_and_not():
    agent = tiny_agent(gamma=0.9)
    perturb_targets(agent)
    batch = random_batch(agent)
    s, a, r, s2, d = (np.asarray(x, np.float64) for x in batch)
    next_q = np_critic(agent.critic_target, s2,
                       np_actor(agent.actor_target, s2, agent.low, agent.high))
    y = r + 0.9 * (1 - d) * next_q
    expected = y - np_critic(agent.critic, s, a)
    delta, q = agent.td_error(*as_tensors(batch))
    np.testing.assert_allclose(delta.detach().numpy(), expected, atol=1e-5)
    # Terminated rows (1 and 3) do not bootstrap: delta = r - Q(s, a).
    np.testing.assert_allclose(delta.detach().numpy()[[1, 3]], (r - q.detach().numpy())[[1, 3]],
                               atol=1e-6)
    assert abs(next_q[0]) > 1e-3  # the non-terminated rows did bootstrap from something


# ---------------------------------------------------------------------------
# Eq. 6: the critic step
# ---------------------------------------------------------------------------

def test_eq6_critic_loss_gradient_and_adam_step():
    agent = tiny_agent(critic_lr=1e-3)
    perturb_targets(agent)
    batch = random_batch(agent)
    s, a, r, s2, d = (np.asarray(x, np.float64) for x in batch)
    critic_before = copy.deepcopy(agent.critic)
    w_before = flat(agent.critic).clone()
    y = r + agent.gamma * (1 - d) * np_critic(
        agent.critic_target, s2, np_actor(agent.actor_target, s2, agent.low, agent.high))
    delta = y - np_critic(agent.critic, s, a)

    out = agent.update(batch)

    assert out["critic_loss"] == pytest.approx(np.mean(delta ** 2), rel=1e-5)
    assert out["td_error_abs_mean"] == pytest.approx(np.mean(np.abs(delta)), rel=1e-5)
    # Gradient of mean(delta^2) = -(2/B) sum_i delta_i grad_w Q(s_i, a_i): eq. 6's direction.
    expected = torch.zeros_like(w_before)
    for i in range(len(r)):
        q_i = critic_before(torch.tensor(s[i:i + 1], dtype=torch.float32),
                            torch.tensor(a[i:i + 1], dtype=torch.float32)).sum()
        grads = torch.autograd.grad(q_i, list(critic_before.parameters()))
        expected += -2.0 / len(r) * delta[i] * torch.cat([g.reshape(-1) for g in grads])
    torch.testing.assert_close(agent._critic_flat.grad, expected, atol=1e-5, rtol=1e-4)
    # Adam's first step moves each weight by lr * g / (|g| + eps), against the gradient.
    g = agent._critic_flat.grad
    torch.testing.assert_close(flat(agent.critic), w_before - 1e-3 * g / (g.abs() + 1e-8),
                               atol=1e-6, rtol=0)


def test_flat_adam_matches_torch_adam():
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(5, 7), torch.nn.ReLU(), torch.nn.Linear(7, 2))
    ref = copy.deepcopy(net)
    fp = FlatParameters(net)
    ours = FlatAdam(fp, lr=1e-2)
    theirs = torch.optim.Adam(ref.parameters(), lr=1e-2, fused=True)
    for k in range(4):
        x = torch.randn(8, 5)
        fp.zero_grad()
        net(x).pow(2).sum().backward()
        ours.step()
        theirs.zero_grad()
        ref(x).pow(2).sum().backward()
        theirs.step()
        # Equal to rounding: the fused kernel's vector/tail split falls differently on one flat
        # tensor than on four.
        torch.testing.assert_close(flat(net), flat(ref), atol=1e-7, rtol=1e-6)


# ---------------------------------------------------------------------------
# Eqs. 3, 4, 7: the actor step
# ---------------------------------------------------------------------------

def test_eq7_actor_gradient_is_chain_rule_through_updated_critic():
    agent = tiny_agent()
    batch = random_batch(agent)
    actor_before = copy.deepcopy(agent.actor)
    agent.update(batch)
    critic_now = agent.critic  # eq. 7 uses the critic just updated by eq. 6
    s = torch.from_numpy(batch.obs)
    n, params = len(s), list(actor_before.parameters())
    expected = torch.zeros(sum(p.numel() for p in params))
    for i in range(n):
        mu_i = actor_before(s[i:i + 1])[0]
        # Jacobian d mu(s_i) / d theta, one row per action dimension.
        jac = torch.stack([torch.cat([g.reshape(-1) for g in torch.autograd.grad(
            mu_i[j], params, retain_graph=True)]) for j in range(agent.act_dim)])
        a = mu_i.detach().clone().requires_grad_(True)
        (grad_a,) = torch.autograd.grad(critic_now(s[i:i + 1], a[None]).sum(), a)
        expected += -(jac.T @ grad_a) / n  # minus: the loss is -Q, ascent on Q
    got = agent._actor_flat.grad
    torch.testing.assert_close(got, expected, atol=1e-6, rtol=1e-4)

    # Finite differences of J(theta) = -mean Q(s, mu_theta(s)) in float64, along a direction.
    actor64, critic64 = copy.deepcopy(actor_before).double(), copy.deepcopy(critic_now).double()
    theta = torch.nn.utils.parameters_to_vector(actor64.parameters()).detach()
    v = torch.randn(theta.shape, generator=torch.Generator().manual_seed(3), dtype=torch.float64)

    def loss_at(t):
        torch.nn.utils.vector_to_parameters(t, actor64.parameters())
        with torch.no_grad():
            return -critic64(s.double(), actor64(s.double())).mean().item()

    h = 1e-5
    fd = (loss_at(theta + h * v) - loss_at(theta - h * v)) / (2 * h)
    assert fd == pytest.approx(float(got.double() @ v), rel=1e-3, abs=1e-8)


def test_actor_step_leaves_critic_gradient_alone():
    # The actor's backward must not add into the critic's gradient (eq. 6's stays as it was).
    agent, twin = tiny_agent(), tiny_agent()  # same seed, same weights (deepcopy breaks views)
    batch = random_batch(agent)
    delta, _ = twin.td_error(*as_tensors(batch))
    twin._critic_flat.zero_grad()
    delta.pow(2).mean().backward(inputs=twin._critic_flat.params)
    agent.update(batch)
    torch.testing.assert_close(agent._critic_flat.grad, twin._critic_flat.grad, atol=0, rtol=0)


# ---------------------------------------------------------------------------
# Eqs. 8-9: soft target updates
# ---------------------------------------------------------------------------

def test_eq8_eq9_soft_updates_after_an_update():
    agent = tiny_agent(tau=0.3)
    perturb_targets(agent)
    old = {"actor": flat(agent.actor_target).clone(), "critic": flat(agent.critic_target).clone()}
    agent.update(random_batch(agent))
    for name in ("actor", "critic"):
        online = flat(getattr(agent, name))
        target = flat(getattr(agent, name + "_target"))
        torch.testing.assert_close(target, 0.3 * online + 0.7 * old[name], atol=1e-6, rtol=1e-6)
    assert agent.updates == 1


def test_update_accepts_dict_batches_and_rejects_bad_shapes():
    a, b = tiny_agent(), tiny_agent()
    batch = random_batch(a)
    assert a.update(batch) == b.update(batch._asdict())
    bad = batch._replace(obs=batch.obs[:, :2])
    with pytest.raises(ValueError, match="obs"):
        a.update(bad)


# ---------------------------------------------------------------------------
# Acting and exploration (eq. 1)
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("space", [TORCS_BOX, MIXED_BOX,
                                   gym.spaces.Box(-0.25, 4.0, (2, 2), np.float32)])
def test_actions_stay_inside_bounds_for_extreme_inputs(space):
    agent = tiny_agent(space, obs_dim=5, final_init_std=50.0, epsilon_decay_steps=10**6)
    rng = np.random.default_rng(0)
    for scale in (0.0, 1.0, 1e6, 1e30):
        for _ in range(25):
            obs = scale * rng.choice([-1.0, 1.0], size=5)
            for explore in (False, True):
                a = agent.act(obs, explore=explore)
                assert a.shape == space.shape and a.dtype == space.dtype
                assert np.all(a >= space.low) and np.all(a <= space.high), (obs, a)


def test_act_rejects_nan_inf_and_wrong_size():
    agent = tiny_agent()
    for bad in ([np.nan, 0, 0], [0, np.inf, 0]):
        with pytest.raises(ValueError, match="NaN or inf"):
            agent.act(np.array(bad))
    with pytest.raises(ValueError, match="expected 3"):
        agent.act(np.zeros(4))


def test_eq1_ou_noise_per_dimension_with_linear_epsilon():
    agent = tiny_agent(TORCS_BOX, obs_dim=4, epsilon_decay_steps=8)
    np.testing.assert_array_equal(agent.ou_mu, [0.0, 0.5, -0.1])
    np.testing.assert_array_equal(agent.ou_theta, [0.6, 1.0, 1.0])
    np.testing.assert_array_equal(agent.ou_sigma, [0.3, 0.1, 0.05])
    obs = np.array([0.3, -0.2, 0.1, 0.5])
    for k in range(10):
        greedy = agent.act(obs).astype(np.float64)
        assert agent.total_steps == k  # greedy actions do not advance the schedule
        eps = max(0.0, 1 - k / 8)
        assert agent.epsilon == pytest.approx(eps)
        z = copy.deepcopy(agent.rng).standard_normal(3)
        noise = agent.ou_theta * (agent.ou_mu - greedy) + agent.ou_sigma * z
        expected = np.clip(greedy + eps * noise, agent.low, agent.high)
        np.testing.assert_allclose(agent.act(obs, explore=True), expected, atol=1e-6)
    assert agent.total_steps == 10


def test_stochastic_brake_and_gaussian_noise():
    agent = tiny_agent(TORCS_BOX, obs_dim=4, stochastic_brake=True, brake_prob=1.0)
    a = np.array([0.1, 0.6, 0.2])
    rng = copy.deepcopy(agent.rng)
    z = rng.standard_normal(3)
    expected = np.array([0.6, 1.0, 1.0]) * (np.array([0.0, 0.5, 0.2]) - a) \
        + np.array([0.3, 0.1, 0.10]) * z
    np.testing.assert_allclose(agent.noise(a), expected, atol=1e-12)
    with pytest.raises(ValueError, match="brake"):
        tiny_agent(gym.spaces.Box(-1, 1, (1,), np.float32), stochastic_brake=True)

    g = tiny_agent(MIXED_BOX, noise="gaussian", gaussian_sigma=0.2)
    z = copy.deepcopy(g.rng).standard_normal(2)
    np.testing.assert_allclose(g.noise(np.zeros(2)), 0.2 * np.array([2.0, 1.25]) * z)


def test_generic_ou_defaults_for_other_action_spaces():
    agent = tiny_agent(MIXED_BOX)
    np.testing.assert_allclose(agent.ou_mu, [0.0, 1.75])  # centre of the bounds
    np.testing.assert_allclose(agent.ou_theta, [0.6, 0.6])
    np.testing.assert_allclose(agent.ou_sigma, [0.6, 0.375])  # 0.3 x half-range
    with pytest.raises(ValueError, match="2 values"):
        tiny_agent(MIXED_BOX, ou_mu=(0.0, 0.5, -0.1))


# ---------------------------------------------------------------------------
# Replay buffer
# ---------------------------------------------------------------------------

def fill(buffer, n):
    for i in range(n):
        buffer.add([i, -i], [i], float(i), [i + 1, -i - 1], i % 2 == 1)


def test_buffer_wraps_around_and_samples_only_written_rows():
    buf = ReplayBuffer(2, 1, capacity=5, seed=0)
    fill(buf, 8)
    assert len(buf) == 5 and buf.ptr == 3
    np.testing.assert_array_equal(buf.reward, [5, 6, 7, 3, 4])  # 0-2 overwritten by 5-7
    b = buf.sample(2000)
    assert set(b.reward.tolist()) == {3.0, 4.0, 5.0, 6.0, 7.0}
    np.testing.assert_array_equal(b.obs[:, 0], b.reward)  # rows stay whole
    np.testing.assert_array_equal(b.next_obs[:, 0], b.reward + 1)
    np.testing.assert_array_equal(b.terminated, b.reward % 2)

    part = ReplayBuffer(2, 1, capacity=10, seed=0)
    fill(part, 3)
    assert set(part.sample(500).reward.tolist()) == {0.0, 1.0, 2.0}
    with pytest.raises(ValueError, match="empty"):
        ReplayBuffer(2, 1, capacity=10).sample(4)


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


def test_seeded_runs_repeat_exactly():
    a1, s1 = run_steps(tiny_agent(seed=5), 15)
    a2, s2 = run_steps(tiny_agent(seed=5), 15)
    a3, _ = run_steps(tiny_agent(seed=6), 15)
    np.testing.assert_array_equal(a1, a2)
    assert s1 == s2
    assert not np.array_equal(a1, a3)


def test_save_load_same_actions_and_same_next_update(tmp_path):
    agent = tiny_agent(epsilon_decay_steps=50)
    run_steps(agent, 12)
    path = tmp_path / "ck.pt"
    agent.save(path)
    assert [p.name for p in tmp_path.iterdir()] == ["ck.pt"]  # no temporary file left
    back = DDPG.load(path)
    assert (back.total_steps, back.updates) == (agent.total_steps, agent.updates)
    assert back.config == agent.config
    obs = np.array([0.2, -1.0, 0.4])
    np.testing.assert_array_equal(back.act(obs), agent.act(obs))
    np.testing.assert_array_equal(back.act(obs, explore=True), agent.act(obs, explore=True))
    assert back.update(back.buffer.sample(4)) == agent.update(agent.buffer.sample(4))
    for name in ("actor", "critic", "actor_target", "critic_target"):
        assert torch.equal(flat(getattr(back, name)), flat(getattr(agent, name)))
    # Loaded parameters are still views of the flat storage the optimiser writes to.
    assert torch.equal(flat(back.critic), back._critic_flat.data)


def test_corrupt_missing_or_mismatched_checkpoint_gives_clear_error(tmp_path):
    agent = tiny_agent()
    good = tmp_path / "good.pt"
    agent.save(good)
    data = good.read_bytes()
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(data[: len(data) // 2])
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint at all")
    for bad in (truncated, garbage):
        with pytest.raises(ValueError, match=re.escape(str(bad))):
            DDPG.load(bad)
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        DDPG.load(tmp_path / "missing.pt")
    actor_only = tmp_path / "actor.pt"
    agent.save_actor(actor_only)
    with pytest.raises(ValueError, match="ddpg-checkpoint"):
        DDPG.load(actor_only)
    state = torch.load(good, weights_only=True)
    state["obs_dim"] = 7  # the stored weights are for 3 inputs
    mismatched = tmp_path / "mismatched.pt"
    torch.save(state, mismatched)
    with pytest.raises(ValueError, match="does not match"):
        DDPG.load(mismatched)


def test_save_actor_is_small_and_acts_the_same(tmp_path):
    agent = DDPG(29, TORCS_BOX, final_init_std=0.3, buffer_size=10)
    path = tmp_path / "actor.pt"
    agent.save_actor(path)
    assert path.stat().st_size < 3 * 2**20
    back = DDPG.load_actor(path)
    obs = np.random.default_rng(0).normal(size=(5, 29))
    for o in obs:
        np.testing.assert_array_equal(back.act(o), agent.act(o))


def test_config_overrides_and_bad_values():
    agent = DDPG(3, MIXED_BOX, config=DDPGConfig(gamma=0.5, buffer_size=10), tau=0.25)
    assert (agent.gamma, agent.tau, agent.buffer.capacity) == (0.5, 0.25, 10)
    defaults = DDPGConfig()
    assert (defaults.buffer_size, defaults.gamma, defaults.actor_lr, defaults.critic_lr,
            defaults.batch_size, defaults.tau, defaults.hidden1, defaults.hidden2) == \
        (100_000, 0.99, 1e-4, 1e-3, 32, 0.001, 300, 600)
    with pytest.raises(ValueError, match="unknown"):
        DDPG(3, MIXED_BOX, learning_rate=1e-3)
    with pytest.raises(ValueError, match="tau"):
        DDPGConfig(tau=0.0)
    with pytest.raises(ValueError, match="finite"):
        DDPG(3, gym.spaces.Box(-np.inf, np.inf, (2,), np.float32))


def test_each_equation_has_exactly_one_home_in_code():
    files = {p.name: p.read_text() for p in ROOT.glob("*.py")}
    for n in range(1, 11):
        hits = [name for name, code in files.items()
                for _ in re.findall(rf"#\s*eq\.\s*{n}(?!\d)", code)]
        assert len(hits) == 1, f"'# eq. {n}' appears in {hits or 'no file'}"
        assert hits == ["reward.py" if n == 10 else "ddpg.py"]
