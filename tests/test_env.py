"""torcs_env.py's car, sensors and environment (paper §3.3, §4.2; issue 2 §2-4, §7)."""
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import torcs_env as E


def stadium(width=40.0):
    """A wide two-straight, two-hairpin loop (anticlockwise) where a car can U-turn on tarmac."""
    half_turn = E.Segment("turn", "lft", radius=60.0, end_radius=60.0, arc=math.pi)
    return E.Track([E.Segment("s1", "str", lg=200.0), half_turn,
                    E.Segment("s2", "str", lg=200.0), half_turn], width, name="stadium")


def run(env, actions):
    """Step through `actions`; returns the list of (obs, reward, terminated, truncated, info)."""
    return [env.step(a) for a in actions]


def rear_slip(car):
    """Lateral velocity of the rear axle (m/s): zero while the kinematic bicycle holds."""
    return -car.vx * math.sin(car.yaw) + car.vy * math.cos(car.yaw)


def fit_circle(xs, ys):
    a = np.column_stack([2 * xs, 2 * ys, np.ones_like(xs)])
    cx, cy, c = np.linalg.lstsq(a, xs ** 2 + ys ** 2, rcond=None)[0]
    return math.sqrt(c + cx ** 2 + cy ** 2)


# ---------------------------------------------------------------------------
# The car
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("steer", [0.5, -1.0])
def test_low_speed_circle_has_the_kinematic_radius(steer):
    car = E.CarState(0.0, 0.0, 0.0)
    car.vx = 2.0                                  # rolling at 2 m/s, far below the grip limit
    tan_steer = math.tan(steer * E.STEER_LOCK)
    xs, ys = [], []
    for _ in range(1500):
        accel = 0.1 if math.hypot(car.vx, car.vy) < 2.0 else 0.0      # hold about 2 m/s
        E.car_advance(car, tan_steer, accel, 0.0, 1.0, E.ROLLING_RESISTANCE, 0.02)
        xs.append(car.x)
        ys.append(car.y)
    assert 1.5 < math.hypot(car.vx, car.vy) < 2.5
    expected = E.WHEELBASE / math.tan(abs(steer) * E.STEER_LOCK)     # rear-axle radius
    assert fit_circle(np.array(xs), np.array(ys)) == pytest.approx(expected, rel=0.01)
    assert math.copysign(1.0, car.yaw_rate) == math.copysign(1.0, steer)   # + steer turns left


def test_tyres_never_exceed_the_grip_limit():
    rng = np.random.default_rng(0)
    car = E.CarState(0.0, 0.0, 0.0)
    car.vx = 40.0
    log = []
    for _ in range(3000):                         # random 0.2 s actions, on and off the tarmac
        steer, accel, brake = rng.uniform(-1, 1), rng.uniform(0, 1), rng.uniform(0, 1) ** 3
        grip = 1.0 if rng.random() < 0.8 else E.OFF_TRACK_GRIP
        n_before = len(log)
        use = E.car_advance(car, math.tan(steer * E.STEER_LOCK), accel, brake, grip,
                            E.ROLLING_RESISTANCE, 0.02, 10, log)
        assert len(log) == n_before + 10
        assert use == max(a / lim for a, lim in log[-10:])
        assert all(lim >= E.TYRE_MU * grip * E.G for _, lim in log[-10:])
        if math.hypot(car.vx, car.vy) < 5:
            car.vx, car.vy = 40.0 * math.cos(car.yaw), 40.0 * math.sin(car.yaw)
    uses = np.array([a / lim for a, lim in log])
    assert uses.max() <= 1.0 + 1e-12
    assert (uses > 0.999).mean() > 0.1          # the limit was reached often, so it was tested


def test_grip_limit_is_the_friction_circle_with_downforce():
    for speed, grip in ((0.0, 1.0), (30.0, 1.0), (60.0, E.OFF_TRACK_GRIP)):
        car = E.CarState(0.0, 0.0, 0.3)
        car.vx, car.vy = speed * math.cos(0.3), speed * math.sin(0.3)
        E.car_advance(car, 0.0, 0.0, 0.0, grip, 0.0, 0.02)
        u = speed * (1.0 - E.DRAG_PER_MASS * 0.02 * speed)           # after the substep's drag
        assert car.a_limit == pytest.approx(
            E.TYRE_MU * grip * (E.G + E.DOWNFORCE_PER_MASS * u * u), rel=1e-12)
    # downforce at 200 km/h adds about half the car's weight in grip
    assert 0.3 < E.DOWNFORCE_PER_MASS * (200 / 3.6) ** 2 / E.G < 0.9


def test_fast_car_at_full_lock_slides_and_slow_car_does_not():
    fast = E.CarState(0.0, 0.0, 0.0)
    fast.vx = 30.0                                # 108 km/h at 21 degrees would need 130 m/s^2
    slow = E.CarState(0.0, 0.0, 0.0)
    slow.vx = 8.0                                 # 29 km/h at 5 degrees needs 2 m/s^2
    max_fast = max_slow = 0.0
    tan_full, tan_small = math.tan(E.STEER_LOCK), math.tan(0.25 * E.STEER_LOCK)
    for _ in range(50):
        E.car_advance(fast, tan_full, 0.3, 0.0, 1.0, E.ROLLING_RESISTANCE, 0.02)
        E.car_advance(slow, tan_small, 0.1, 0.0, 1.0, E.ROLLING_RESISTANCE, 0.02)
        max_fast = max(max_fast, abs(rear_slip(fast)))
        max_slow = max(max_slow, abs(rear_slip(slow)))
    assert max_fast > 5.0                         # m/s of sideways sliding
    assert max_slow < 1e-9
    # and speedY at the CG is then just the kinematic bicycle's yaw_rate * CG_TO_REAR
    speed_y = E.car_readings(slow, 0.25)[3]
    assert speed_y == pytest.approx(slow.yaw_rate * E.CG_TO_REAR, rel=1e-9)


def test_env_reports_sliding_through_speed_y_and_grip_use():
    env = E.TorcsEnv(track=stadium())
    env.reset(seed=0)
    for _ in range(20):                           # about 75 km/h down the straight
        _, _, _, _, info = env.step([0.0, 1.0, 0.0])
    assert info["grip_use"] < 1.0 and abs(info["speedY"]) < 0.5
    _, _, _, _, info = env.step([1.0, 1.0, 0.0])
    assert info["grip_use"] == pytest.approx(1.0)
    assert abs(info["speedY"]) > 10.0             # km/h sideways


def test_off_the_tarmac_grip_is_lower_and_drag_higher():
    def coast(grip, rolling):
        car = E.CarState(0.0, 0.0, 0.0)
        car.vx = 20.0
        E.car_advance(car, 0.0, 0.0, 0.0, grip, rolling, 0.02, 100)     # 2 s, pedals up
        return car.vx, car.a_limit
    v_on, limit_on = coast(1.0, E.ROLLING_RESISTANCE)
    v_off, limit_off = coast(E.OFF_TRACK_GRIP, E.OFF_TRACK_ROLLING)
    assert v_off < v_on - 1.5                     # ~2.4 m/s more speed lost in 2 s
    assert limit_off == pytest.approx(E.OFF_TRACK_GRIP * limit_on, rel=0.02)
    # the environment switches surface by trackPos (read once per action)
    env = E.TorcsEnv()
    env.reset(seed=0)
    env.step([0.0, 0.5, 0.0])
    assert env._on_track
    for _ in range(100):
        _, _, terminated, _, info = env.step([-0.5, 0.5, 0.0])
        if terminated:
            break
    assert abs(info["trackPos"]) > 1 and not env._on_track


def test_gearbox_engine_and_wheels():
    env = E.TorcsEnv(track=stadium(), max_steps=400)
    env.reset(seed=0)
    gears, infos = [], []
    for _ in range(60):
        _, _, _, _, info = env.step([0.0, 1.0, 0.0])
        gears.append(info["gear"])
        infos.append(info)
    assert gears == sorted(gears) and gears[-1] >= 4          # up-shifts only, by speed
    for info in infos[10:]:
        assert E.IDLE_RPM <= info["rpm"] <= E.REV_MAX
        # wheels roll with the car (the driven rear ones no slower)
        v = info["speedX"] / 3.6
        front = info["wheelSpinVel"][:2] * E.WHEEL_RADIUS_FRONT
        rear = info["wheelSpinVel"][2:] * E.WHEEL_RADIUS_REAR
        np.testing.assert_allclose(front, v, rtol=1e-6)
        assert np.all(rear >= v - 1e-9)
    # 5th gear is engaged between its up-shift speeds, 140 and 170 km/h
    assert all(140 <= i["speedX"] < 175 for i in infos if i["gear"] == 5)
    assert any(i["gear"] == 5 for i in infos)
    assert info["speedZ"] == 0.0


# ---------------------------------------------------------------------------
# Observation and info
# ---------------------------------------------------------------------------

def test_observation_is_the_scaled_info():
    env = E.TorcsEnv()
    obs, info = env.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(30):
        raw = np.concatenate([[info["angle"]], info["track"], [info["trackPos"], info["speedX"],
                              info["speedY"], info["speedZ"]], info["wheelSpinVel"], [info["rpm"]]])
        expected = raw / np.array([math.pi] + [200] * 19 + [1, 300, 300, 300] + [100] * 4 + [10000])
        assert obs.dtype == np.float32 and obs.shape == (29,)
        np.testing.assert_allclose(obs, expected.astype(np.float32), rtol=1e-6, atol=1e-7)
        obs, _, terminated, truncated, info = env.step([rng.uniform(-0.05, 0.05), 0.4, 0.0])
        if terminated or truncated:
            break
    assert info["speedX"] > 20                      # the readings were not trivially zero
    assert -math.pi <= info["angle"] <= math.pi


def test_start_state_and_sign_conventions():
    env = E.TorcsEnv()
    obs, info = env.reset(seed=0)
    assert info["trackPos"] == pytest.approx(0.0, abs=1e-9)
    assert info["angle"] == pytest.approx(0.0, abs=1e-9)
    assert info["speedX"] == 0.0 and info["distRaced"] == 0.0 and info["lap"] == 0
    assert info["gear"] == 1 and info["rpm"] == E.IDLE_RPM and info["damage"] == 0.0
    assert info["racePos"] == 1 and np.all(info["opponents"] == 200.0)
    assert len(info["opponents"]) == 36
    # the near rangefinders are symmetric about the heading on the axis of the start straight
    near = info["track"][[0, 1, 2, 3, 4, 5]]
    np.testing.assert_allclose(near, info["track"][[18, 17, 16, 15, 14, 13]], rtol=1e-4)
    assert info["track"][0] == pytest.approx(5.0 / math.sin(math.radians(45)), rel=1e-6)
    # steering left moves the car to the left: trackPos grows, angle (tangent - yaw) < 0
    for _ in range(15):
        _, _, _, _, info = env.step([0.3, 0.5, 0.0])
    assert info["trackPos"] > 0.05 and info["angle"] < 0


def test_random_start_options_place_the_car_and_count_a_lap_from_there():
    env = E.TorcsEnv()
    s0 = 1500.0
    obs, info = env.reset(seed=0, options={"start_s": s0, "start_speed_kmh": 100.0})
    assert info["distFromStart"] == pytest.approx(s0, abs=1e-6)
    x, y, heading = env.track.point_at(s0)
    assert info["pose"][:2] == pytest.approx((x, y), abs=1e-9)
    assert info["speedX"] == pytest.approx(100.0, rel=1e-9) and info["gear"] == 3
    assert info["speedY"] == pytest.approx(0.0, abs=1e-9) and info["distRaced"] == 0.0
    # a lap is one track length of progress from the start point, not a crossing of the line
    env = E.TorcsEnv(max_laps=1)
    _, info = env.reset(options={"start_s": s0})
    terminated = truncated = False
    while not (terminated or truncated):
        _, _, terminated, truncated, info = env.step(centreline_driver(info, env.track))
        assert info["lap"] == 0 or info["distRaced"] >= env.track.length
    assert info["end_reason"] == "max_laps" and info["lap"] == 1
    assert info["distFromStart"] == pytest.approx(s0, abs=15)
    with pytest.raises(ValueError, match="start_speed_kmh must be >= 0"):
        env.reset(options={"start_speed_kmh": -5.0})
    with pytest.raises(ValueError, match="unknown options"):
        env.reset(options={"speed": 1.0})
    with pytest.raises(ValueError, match="training mode"):
        E.TorcsEnv(mode="compete").reset(options={"start_s": 10.0})


def test_scr_fan_and_custom_angles():
    ref = E.TorcsEnv()
    scr = E.TorcsEnv(rangefinder_angles="scr")
    custom = E.TorcsEnv(rangefinder_angles=[0.0] * 19)
    assert ref.reset()[1]["track"][9] == scr.reset()[1]["track"][9]     # both look ahead at 0
    scr_track = scr.reset()[1]["track"]
    assert scr_track[0] == pytest.approx(5.0, rel=1e-6)                  # -90: the right edge
    assert scr_track[18] == pytest.approx(5.0, rel=1e-6)                 # +90: the left edge
    assert np.all(custom.reset()[1]["track"] == custom.reset()[1]["track"][9])
    for bad in ("wide", [0.0] * 18, [float("nan")] + [0.0] * 18):
        with pytest.raises(ValueError, match="rangefinder_angles"):
            E.TorcsEnv(rangefinder_angles=bad)


def test_rangefinders_read_minus_one_off_the_track():
    env = E.TorcsEnv()
    env.reset(seed=0)
    for _ in range(200):
        obs, _, terminated, _, info = env.step([-0.4, 0.6, 0.0])
        if terminated:
            break
    assert info["end_reason"] == "off_track" and abs(info["trackPos"]) > 1
    np.testing.assert_array_equal(info["track"], -1.0)
    np.testing.assert_allclose(obs[1:20], -1.0 / 200)


# ---------------------------------------------------------------------------
# Actions
# ---------------------------------------------------------------------------

def test_out_of_range_actions_are_clipped():
    a, b = E.TorcsEnv(), E.TorcsEnv()
    a.reset(seed=0)
    b.reset(seed=0)
    for wild, tame in (([5.0, 2.0, -1.0], [1.0, 1.0, 0.0]), ([-3, -0.5, 7], [-1.0, 0.0, 1.0])):
        for _ in range(5):
            oa, ra, *_ = a.step(np.array(wild, dtype=np.float32))
            ob, rb, *_ = b.step(tame)
            assert np.array_equal(oa, ob) and ra == rb


@pytest.mark.parametrize("action, message", [
    ([0.0, float("nan"), 0.0], "accel is nan"),
    ([float("inf"), 0.5, 0.0], "steer is inf"),
    ([0.0, 0.5, -float("inf")], "brake is -inf"),
    ([0.0, 0.5], r"shape \(2,\)"),
    ([[0.0, 0.5, 0.0]], r"shape \(1, 3\)"),
])
def test_bad_actions_raise_clear_errors(action, message):
    env = E.TorcsEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.step(action)


def test_bad_constructor_arguments():
    for kwargs, message in (({"mode": "race"}, "mode"), ({"physics_dt": 0.05}, "physics_dt"),
                            ({"control_dt": 0.0}, "control_dt"), ({"max_steps": 0}, "max_steps"),
                            ({"max_laps": -1}, "max_laps"), ({"track": 3}, "track"),
                            ({"reward_kwargs": {"delta": 1}}, "reward_kwargs"),
                            ({"render_mode": "ascii"}, "render_mode")):
        with pytest.raises(ValueError, match=message):
            E.TorcsEnv(**kwargs)


# ---------------------------------------------------------------------------
# Episode ends, reward, laps
# ---------------------------------------------------------------------------

def test_off_track_terminates():
    env = E.TorcsEnv()
    env.reset(seed=0)
    steps = run(env, [[0.0, 1.0, 0.0]] * 100)      # flat out into Aalborg's first corner
    ends = [i for i, (_, _, te, tr, _) in enumerate(steps) if te or tr]
    _, _, terminated, truncated, info = steps[ends[0]]
    assert terminated and not truncated and info["end_reason"] == "off_track"
    assert abs(info["trackPos"]) > 1
    assert all(abs(s[4]["trackPos"]) <= 1 and "end_reason" not in s[4] for s in steps[:ends[0]])


def test_facing_backwards_terminates():
    env = E.TorcsEnv(track=stadium())               # 40 m wide: room to U-turn on the tarmac
    env.reset(seed=0)
    for _ in range(100):
        _, _, terminated, truncated, info = env.step([1.0, 0.15, 0.0])
        if terminated or truncated:
            break
    assert terminated and info["end_reason"] == "backwards"
    assert math.cos(info["angle"]) < 0 and abs(info["trackPos"]) <= 1


def test_no_progress_terminates_after_the_window():
    env = E.TorcsEnv(no_progress_window_s=10.0)     # 50 steps of 0.2 s
    env.reset(seed=0)
    steps = run(env, [[0.0, 0.0, 0.0]] * 60)        # standing still
    ends = [i for i, s in enumerate(steps) if s[2] or s[3]]
    assert ends[0] == 49                            # the 50th step closes the window
    assert steps[49][2] and steps[49][4]["end_reason"] == "no_progress"
    # creeping at 3 km/h also ends it, driving at 10 km/h does not
    for kmh, ends_it in ((3.0, True), (10.0, False)):
        _, info = env.reset(seed=0)
        for _ in range(80):
            accel = 0.3 if info["speedX"] < kmh else 0.0
            _, _, terminated, _, info = env.step([0.0, accel, 0.1 - accel])
            if terminated:
                break
        assert terminated == ends_it, info


def test_max_steps_truncates():
    env = E.TorcsEnv(max_steps=7)
    env.reset(seed=0)
    steps = run(env, [[0.0, 0.5, 0.0]] * 7)
    assert [s[3] for s in steps] == [False] * 6 + [True]
    assert not any(s[2] for s in steps)
    assert steps[-1][4]["end_reason"] == "max_steps"


def test_reward_is_eq10_of_the_readings():
    env = E.TorcsEnv(reward_kwargs={"alpha": 0.5, "beta": 2.0, "gamma": 3.0})
    env.reset(seed=0)
    for action in ([0.1, 0.6, 0.0], [0.2, 0.6, 0.0], [-0.3, 0.6, 0.0]):
        _, r, _, _, info = env.step(action)
    vx, th, tp = info["speedX"] / 3.6, info["angle"], info["trackPos"]       # Vx in m/s
    assert r == pytest.approx(vx * math.cos(th) - 0.5 * vx * abs(math.sin(th))
                              - 3.0 * abs(tp) - 2.0 * vx * abs(tp), rel=1e-9)
    assert sum(info["reward_terms"].values()) == pytest.approx(r, rel=1e-12)
    assert set(info["reward_terms"]) == {"progress", "transverse", "offset", "speed_offset"}


def centreline_driver(info, track):
    """Steer to the axis; brake for the curvature ahead (lateral 12 m/s^2, braking 8 m/s^2)."""
    s = info["distFromStart"]
    ahead = np.arange(0.0, 80.0, 5.0)
    k = np.abs(track.curvature_at(s + ahead))
    v_allowed = np.sqrt(12.0 / np.maximum(k, 1e-4) + 2 * 8.0 * ahead).min()
    v = info["speedX"] / 3.6
    steer = 0.5 * (info["angle"] - 0.5 * info["trackPos"]) / E.STEER_LOCK
    return [float(np.clip(steer, -1, 1)), float(np.clip(0.5 * (v_allowed - v), 0, 1)),
            float(np.clip(0.3 * (v - v_allowed), 0, 1))]


def test_scripted_driver_laps_aalborg_and_laps_are_counted():
    env = E.TorcsEnv(max_laps=1)
    _, info = env.reset(seed=0)
    track, steps = env.track, 0
    while True:
        _, _, terminated, truncated, info = env.step(centreline_driver(info, track))
        steps += 1
        if terminated or truncated:
            break
    assert truncated and not terminated and info["end_reason"] == "max_laps"
    assert info["end_reason"] in E.END_REASONS
    assert info["lap"] == 1 and len(info["lap_times"]) == 1
    lap = info["lap_times"][0]
    assert (steps - 1) * 0.2 < lap <= steps * 0.2 + 1e-9       # crossing time within the step
    assert info["lastLapTime"] == lap
    assert info["curLapTime"] == pytest.approx(steps * 0.2 - lap)
    assert info["distRaced"] == pytest.approx(track.length, abs=0.2 * 60)   # just past the line
    assert info["distFromStart"] < 15


def test_control_dt_does_not_change_the_physics():
    """Ten 0.02 s actions are the same ten 0.02 s substeps as one 0.2 s action."""
    slow, fast = E.TorcsEnv(control_dt=0.2), E.TorcsEnv(control_dt=0.02)
    slow.reset(seed=0)
    fast.reset(seed=0)
    for k in range(15):
        action = [0.05 * math.sin(k), 0.7, 0.0]
        _, _, _, _, a = slow.step(action)
        for _ in range(10):
            _, _, _, _, b = fast.step(action)
        assert a["pose"] == b["pose"]
        assert a["distRaced"] == pytest.approx(b["distRaced"], rel=1e-12)


# ---------------------------------------------------------------------------
# Gymnasium: determinism, checker, registration, rendering
# ---------------------------------------------------------------------------

def test_seeded_runs_are_bit_identical():
    def trajectory():
        env = E.TorcsEnv()
        obs, _ = env.reset(seed=123)
        rng = np.random.default_rng(7)
        out = [obs.tobytes()]
        for _ in range(150):
            obs, r, terminated, truncated, info = env.step(
                [rng.uniform(-0.2, 0.2), rng.uniform(0, 1), rng.uniform(0, 0.1)])
            out.append((obs.tobytes(), r, info["pose"], info["distRaced"]))
            if terminated or truncated:
                obs, _ = env.reset(seed=123)
        return out
    assert trajectory() == trajectory()


def test_gymnasium_env_checker_and_registration():
    env = gym.make("TorcsAalborg-v0", render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    # The observation Box is unbounded where SCR's readings are (trackPos, speeds, wheel spin),
    # which the checker flags; anything else would be a real problem.
    serious = [str(w.message) for w in caught if "infinity" not in str(w.message)]
    assert serious == []
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert env.action_space == gym.spaces.Box(np.array([-1, 0, 0], np.float32),
                                              np.array([1, 1, 1], np.float32))


@pytest.mark.parametrize("view", ["track", "car"])
def test_rgb_array_render_shows_the_car(view):
    env = E.TorcsEnv(render_mode="rgb_array", render_view=view, render_size=300)
    env.reset(seed=0)
    env.step([0.0, 1.0, 0.0])
    frame = env.render()
    assert frame.shape == (300, 300, 3) and frame.dtype == np.uint8
    car_pixels = np.all(frame == E.TopDownRenderer.CAR, axis=-1).sum()
    ray_pixels = np.all(frame == E.TopDownRenderer.RAY, axis=-1).sum()
    assert car_pixels > 0 and ray_pixels > 0
    if view == "car":                  # 120 m across: the 4.52 m x 1.94 m car is about 35 px
        assert 25 < car_pixels < 80
