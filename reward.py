"""The paper's reward (§3.3, "Reward Design", eq. 10).

    R_t = Vx cos(theta) - alpha Vx |sin(theta)| - gamma |trackPos| - beta Vx |trackPos|

theta is the SCR ``angle`` reading (track tangent minus car heading, rad), trackPos is 0 on the
axis and +-1 at the edges, Vx is ``speedX``, the speed along the car's own heading.

Three things the paper leaves open or gets wrong, and what this file does about them:

* The paper prints ``- alpha Vx sin(theta)``, without the absolute value. Taken literally that
  rewards driving at a negative angle and punishes a positive one, a left/right asymmetry no
  driver wants; the reference implementation uses ``|sin|``. ``literal_sin=True`` gives the
  printed form.
* ``gamma`` here is a reward weight, not the discount factor of eq. 5 (the paper reuses the
  letter). The weights are not given in the paper at all.
* Vx's unit is not stated. The reference passes km/h and uses alpha = beta = 1, gamma = 0.

Defaults: the reference's weights (alpha = 1, beta = 1, gamma = 0). The unit is the caller's
choice; the environment passes Vx in m/s (see ``torcs_env.TorcsEnv``), which keeps per-step
rewards near 1-50 and the critic's Q values near 10^3 instead of 10^4, the scale at which
Adam's 1e-3 step size for the critic (§4.1) is comfortable.
"""
import math

import numpy as np

__all__ = ["reward", "reward_terms", "total"]


def reward_terms(vx, angle, track_pos, alpha=1.0, beta=1.0, gamma=0.0, literal_sin=False):
    """Each of eq. 10's four terms, signed as they enter the sum.

    Works on plain floats (giving floats) or on numpy arrays (broadcast elementwise). Returns a
    dict with keys ``progress`` (Vx cos theta), ``transverse`` (-alpha Vx |sin theta|),
    ``offset`` (-gamma |trackPos|) and ``speed_offset`` (-beta Vx |trackPos|).
    """
    # The environment calls this every step with floats, where numpy's ~1 us per call would be
    # most of the cost; math and abs give the same numbers.
    number = (int, float)
    if isinstance(vx, number) and isinstance(angle, number) and isinstance(track_pos, number):
        sin, cos, absolute = math.sin, math.cos, abs
    else:
        sin, cos, absolute = np.sin, np.cos, np.abs
    sin_theta = sin(angle) if literal_sin else absolute(sin(angle))
    return {
        "progress": vx * cos(angle),
        "transverse": -alpha * vx * sin_theta,
        "offset": -gamma * absolute(track_pos),
        "speed_offset": -beta * vx * absolute(track_pos),
    }


def total(terms):
    """R_t from ``reward_terms``' dict: the sum of eq. 10's four terms."""
    return terms["progress"] + terms["transverse"] + terms["offset"] + terms["speed_offset"]  # eq. 10


def reward(vx, angle, track_pos, alpha=1.0, beta=1.0, gamma=0.0, literal_sin=False):
    """Eq. 10, R_t, for one step (or elementwise over arrays); see ``reward_terms``."""
    return total(reward_terms(vx, angle, track_pos, alpha, beta, gamma, literal_sin))
