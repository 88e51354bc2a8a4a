"""The paper's reward (§3.3, "Reward Design", eq. 10).

    R_t = Vx cos(theta) - alpha Vx |sin(theta)| - gamma |trackPos| - beta Vx |trackPos|

theta is SCR's ``angle`` (track tangent minus car heading, rad), trackPos is 0 on the track's
axis and +-1 at its edges, Vx is ``speedX``, the speed along the car's own heading.

Where the paper is vague or wrong, and what this file does:

* It prints ``- alpha Vx sin(theta)`` without the absolute value. Taken literally, that rewards
  driving at a negative angle and punishes a positive one, a left/right asymmetry no driver
  wants; the reference implementation uses ``|sin|``. ``literal_sin=True`` gives the printed form.
* ``gamma`` here is a reward weight, not the discount factor of eq. 5 (the paper reuses the
  letter), and the paper gives no values for alpha, beta, gamma. The defaults are the
  reference's: alpha = 1, beta = 1, gamma = 0.
* Beyond the paper: ``kappa Vx |steer|``, a cost of steering at speed (``kappa`` 0 gives eq. 10
  alone; ``train.py`` uses ``--steer-cost``). Eq. 10 charges nothing for a correction, and
  quick steering reversals at speed slide real TORCS's car where ours holds its line (README,
  "Against real TORCS", the fast weaves), so weaving would cost an actor nothing here.
  It is a function of the state and the action, so the critic can learn it like eq. 10.
* Beyond the paper: ``eta damage``, a cost of contact (``eta`` 0 by default; ``train.py
  --traffic`` uses ``--contact-cost``), ``damage`` the damage our car took in the step (TORCS's
  unit here: 0.1 per N s of impulse, ``torcs_env.DAMAGE_PER_NS``), so a hard hit costs more
  than a touch. The reference charged -1 for a step whose damage rose, in place of eq. 10
  (``TorcsEnv(damage_penalty=True)``); the paper, whose agent never met other cars in
  training, charged nothing.
* Beyond the paper: ``zeta max(0, Vx - gap / HEADWAY_S)``, a cost of closing in (``zeta`` 0 by
  default; ``train.py --traffic`` uses ``--headway-cost``), ``gap`` the bumper-to-bumper
  distance (m) to the nearest car in our path (``torcs_env.gap_ahead``, from SCR's opponents
  sensor). It charges the speed above the one that would cover the gap in HEADWAY_S, so it
  is 0 alone, at rest and at a safe distance. Contact alone is a rare, late signal: an actor
  learns it only after the crash, while this term grows, step by step, on the way to one.
* Vx's unit is not stated; the reference passes km/h. The environment passes m/s
  (``torcs_env.TorcsEnv``), which keeps the critic's Q values near 10^3 instead of 10^4, a
  scale at which §4.1's critic learning rate of 1e-3 is comfortable.
"""
import numpy as np

HEADWAY_S = 0.5     # s: 2.5 control steps of 0.2 s, time to see a car braking and brake too

__all__ = ["reward", "reward_terms", "total"]


def reward_terms(vx, angle, track_pos, steer=0.0, damage=0.0, gap=np.inf, alpha=1.0, beta=1.0,
                 gamma=0.0, kappa=0.0, eta=0.0, zeta=0.0, literal_sin=False):
    """Each of eq. 10's four terms, signed as it enters the sum: a dict of ``progress``
    (Vx cos theta), ``transverse`` (-alpha Vx |sin theta|), ``offset`` (-gamma |trackPos|) and
    ``speed_offset`` (-beta Vx |trackPos|); and, not the paper's, ``steering`` (-kappa Vx
    |steer|, steer the action's in [-1, 1]), ``contact`` (-eta damage, the step's damage) and
    ``headway`` (-zeta max(0, Vx - gap / HEADWAY_S), gap in m). Floats or numpy arrays
    (elementwise)."""
    sin_theta = np.sin(angle) if literal_sin else np.abs(np.sin(angle))
    return {
        "progress": vx * np.cos(angle),
        "transverse": -alpha * vx * sin_theta,
        "offset": -gamma * np.abs(track_pos),
        "speed_offset": -beta * vx * np.abs(track_pos),
        "steering": -kappa * vx * np.abs(steer),
        "contact": -eta * damage,
        "headway": -zeta * np.maximum(0.0, vx - gap / HEADWAY_S),
    }


def total(terms):
    """R_t, the sum of the terms of ``reward_terms``: eq. 10, plus the costs of steering,
    contact and closing in."""
    eq10 = terms["progress"] + terms["transverse"] + terms["offset"] + terms["speed_offset"]  # eq. 10
    return eq10 + terms["steering"] + terms["contact"] + terms["headway"]


def reward(vx, angle, track_pos, steer=0.0, damage=0.0, gap=np.inf, alpha=1.0, beta=1.0,
           gamma=0.0, kappa=0.0, eta=0.0, zeta=0.0, literal_sin=False):
    """Eq. 10 for one step (or elementwise over arrays), with the costs of steering, contact
    and closing in; see ``reward_terms``."""
    return total(reward_terms(vx, angle, track_pos, steer, damage, gap, alpha, beta, gamma,
                              kappa, eta, zeta, literal_sin))
