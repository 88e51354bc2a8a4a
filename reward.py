"""The paper's reward (§3.3, "Reward Design", eq. 10).

    R_t = Vx cos(theta) - alpha Vx |sin(theta)| - gamma |trackPos| - beta Vx |trackPos|

theta is SCR's ``angle`` (track tangent minus car heading, rad), trackPos is 0 on the track's
axis and +-1 at its edges, Vx is ``speedX``, the speed along the car's own heading.

Where this differs from the paper (README, deviation 6):

* The paper prints ``- alpha Vx sin(theta)`` without the absolute value. Taken literally, it
  rewards driving at a negative angle and punishes a positive one, a left/right asymmetry no
  driver wants; the reference (§4.1's DDPG-Keras-Torcs) uses ``|sin|``. ``literal_sin=True``
  gives the printed form.
* ``gamma`` is a reward weight, not eq. 5's discount (the paper reuses the letter), and the
  paper gives no values for alpha, beta, gamma: the reference's are 1, 1 and 0 (that term off).
* Vx in m/s, where Table 1 gives speedX in km/h (the reference passes km/h): Q values then sit
  near 10^3 instead of 10^4, a scale at which §4.1's critic step of 1e-3 is comfortable.
* ``- kappa Vx |steer|``, a cost of steering at speed, not in the paper (``kappa`` 0 gives eq.
  10 alone; ``train.py --steer-cost`` sets it): eq. 10 charges nothing for a correction. It is
  a function of the state and the action, so the critic learns it as it learns eq. 10.
"""
import numpy as np

def reward_terms(vx, angle, track_pos, steer=0.0, alpha=1.0, beta=1.0, gamma=0.0, kappa=0.0,
                 literal_sin=False):
    """Each term, signed as it enters R_t: eq. 10's ``progress`` (Vx cos theta), ``transverse``
    (-alpha Vx |sin theta|), ``offset`` (-gamma |trackPos|) and ``speed_offset`` (-beta Vx
    |trackPos|); and ``steering`` (-kappa Vx |steer|, steer the steering action in [-1, 1]). vx
    in m/s (speedX / 3.6); floats or numpy arrays (elementwise)."""
    sin_theta = np.sin(angle) if literal_sin else np.abs(np.sin(angle))
    return {
        "progress": vx * np.cos(angle),
        "transverse": -alpha * vx * sin_theta,
        "offset": -gamma * np.abs(track_pos),
        "speed_offset": -beta * vx * np.abs(track_pos),
        "steering": -kappa * vx * np.abs(steer),
    }

def total(terms):
    """R_t: eq. 10's four terms, then the cost of steering."""
    eq10 = terms["progress"] + terms["transverse"] + terms["offset"] + terms["speed_offset"]  # eq. 10
    return eq10 + terms["steering"]
