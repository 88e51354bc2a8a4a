"""Tests of reward.py: the paper's eq. 10 (§3.3), on hand-worked values, both forms, arrays."""
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from reward import reward_terms, total  # noqa: E402

# Vx = 10, theta = 30 degrees, trackPos = 0.5: cos = sqrt(3)/2, sin = 1/2.
COS30 = math.sqrt(3) / 2


def reward(*args, **kwargs):
    """R_t as the environment computes it: the sum of the terms."""
    return total(reward_terms(*args, **kwargs))


def test_hand_worked_value_with_all_four_terms():
    # 10 * 0.8660254 - 1 * 10 * 0.5 - 2 * 0.5 - 3 * 10 * 0.5 = 8.660254 - 5 - 1 - 15
    r = reward(10.0, math.pi / 6, 0.5, alpha=1.0, beta=3.0, gamma=2.0)
    assert r == pytest.approx(10 * COS30 - 21.0, abs=1e-12)
    assert r == pytest.approx(-12.339746, abs=1e-6)


def test_reference_defaults_are_alpha_1_beta_1_gamma_0():
    # Reference: Vx cos(theta) - |Vx sin(theta)| - Vx |trackPos|, no constant offset term.
    assert reward(10.0, math.pi / 6, -0.5) == pytest.approx(10 * COS30 - 5 - 5, abs=1e-12)
    assert reward(0.0, 0.3, 0.9) == 0.0  # gamma = 0: standing still costs nothing
    t = reward_terms(10.0, -math.pi / 6, 0.5)
    assert t["transverse"] == pytest.approx(-5.0)
    assert t["offset"] == 0.0
    assert t["speed_offset"] == pytest.approx(-5.0)


def test_absolute_form_is_left_right_symmetric_and_literal_form_is_not():
    left = reward(10.0, math.pi / 6, 0.0)
    right = reward(10.0, -math.pi / 6, 0.0)
    assert left == pytest.approx(right, abs=1e-12) == pytest.approx(10 * COS30 - 5)
    # The paper's printed form: - alpha Vx sin(theta), sign kept.
    assert reward(10.0, math.pi / 6, 0.0, literal_sin=True) == pytest.approx(10 * COS30 - 5)
    assert reward(10.0, -math.pi / 6, 0.0, literal_sin=True) == pytest.approx(10 * COS30 + 5)


def test_terms_are_signed_and_sum_to_the_reward():
    t = reward_terms(20.0, -math.pi / 3, -0.25, steer=0.4, alpha=0.5, beta=2.0, gamma=4.0,
                     kappa=0.3)
    assert set(t) == {"progress", "transverse", "offset", "speed_offset", "steering"}
    assert t["progress"] == pytest.approx(20 * 0.5)
    assert t["transverse"] == pytest.approx(-0.5 * 20 * math.sqrt(3) / 2)
    assert t["offset"] == pytest.approx(-4.0 * 0.25)
    assert t["speed_offset"] == pytest.approx(-2.0 * 20 * 0.25)
    assert t["steering"] == pytest.approx(-0.3 * 20 * 0.4)
    by_hand = 10 - 0.5 * 20 * math.sqrt(3) / 2 - 1.0 - 10.0 - 2.4
    assert total(t) == pytest.approx(by_hand, abs=1e-12)


@pytest.mark.parametrize("literal_sin", [False, True])
def test_arrays_broadcast_elementwise(literal_sin):
    rng = np.random.default_rng(0)
    vx = rng.uniform(-5, 60, size=(4, 5))
    angle = rng.uniform(-np.pi, np.pi, size=(4, 5))
    pos = rng.uniform(-1.5, 1.5, size=5)  # broadcasts along the first axis
    steer = rng.uniform(-1, 1, size=(4, 1))
    kw = dict(alpha=0.7, beta=1.3, gamma=0.4, kappa=0.2, literal_sin=literal_sin)
    out = reward(vx, angle, pos, steer, **kw)
    assert out.shape == (4, 5)
    for i in range(4):
        for j in range(5):
            expected = reward(float(vx[i, j]), float(angle[i, j]), float(pos[j]),
                              float(steer[i, 0]), **kw)
            assert out[i, j] == pytest.approx(float(expected), abs=1e-12)
    sin = np.sin(angle) if literal_sin else np.abs(np.sin(angle))
    direct = (vx * np.cos(angle) - 0.7 * vx * sin - 0.4 * np.abs(pos) - 1.3 * vx * np.abs(pos)
              - 0.2 * vx * np.abs(steer))
    np.testing.assert_allclose(out, direct, rtol=0, atol=1e-12)


def test_weights_enter_their_own_terms_only():
    # One weight at a time, against the formula written out by hand at theta = -45 degrees.
    vx, theta, pos = 12.0, -math.pi / 4, -0.4
    s = math.sqrt(0.5)
    assert reward(vx, theta, pos, alpha=2.0, beta=0.0) == pytest.approx(vx * s - 2 * vx * s)
    assert reward(vx, theta, pos, alpha=0.0, beta=0.0, gamma=3.0) == pytest.approx(vx * s - 1.2)
    assert reward(vx, theta, pos, alpha=0.0, beta=0.5) == pytest.approx(vx * s - 0.5 * vx * 0.4)
    assert reward(vx, theta, pos, 0.5, alpha=0.0, beta=0.0, kappa=1.0) == pytest.approx(
        vx * s - vx * 0.5)


def test_steering_cost_is_off_by_default_and_grows_with_speed_and_steer():
    # Not the paper's: -kappa Vx |steer|, 0 unless kappa is given, either sign of steer alike
    assert reward_terms(30.0, 0.0, 0.0, steer=0.7)["steering"] == 0.0
    assert reward(30.0, 0.0, 0.0, steer=0.7) == 30.0                      # kappa 0 by default
    assert reward_terms(30.0, 0.0, 0.0, kappa=0.2)["steering"] == 0.0     # steer 0 by default
    assert reward(30.0, 0.0, 0.0, kappa=0.2) == 30.0
    t = reward_terms(30.0, 0.0, 0.0, steer=-0.5, kappa=0.2)
    assert t["steering"] == pytest.approx(-0.2 * 30 * 0.5)
    assert total(t) == pytest.approx(30.0 - 3.0)
    assert reward(30.0, 0.0, 0.0, 0.5, kappa=0.2) == reward(30.0, 0.0, 0.0, -0.5, kappa=0.2)
    assert reward(60.0, 0.0, 0.0, 0.5, kappa=0.2) == pytest.approx(60.0 - 6.0)   # twice as fast
