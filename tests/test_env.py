"""torcs_env.py's car, sensors and environment (paper §3.3, §4.2): measured from the car's motion
and the readings, against values worked out here by hand."""
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import torcs_env as E
import viewer

SCALE = np.array([math.pi] + [200.0] * 19 + [1.0, 300.0, 300.0, 300.0] + [100.0] * 4 + [1e4])


def rounded_square(width=12.0, side=200.0, radius=20.0):
    """A loop whose first straight runs from (0, 0) to (side, 0) heading +x, then turns right."""
    arc = E.Segment("c", "rgt", radius=radius, end_radius=radius, arc=math.pi / 2)
    return E.Track([E.Segment("s", "str", lg=side), arc] * 4, width, name="square")


def stadium(width=40.0):
    """Two straights and two hairpins, anticlockwise, wide enough to U-turn on the tarmac."""
    turn = E.Segment("t", "lft", radius=60.0, end_radius=60.0, arc=math.pi)
    return E.Track([E.Segment("s", "str", lg=200.0), turn] * 2, width, name="stadium")


def place(env, x, y, yaw, speed=0.0):
    """Put our car's CG at (x, y), heading yaw, moving along it at speed (m/s)."""
    env._cars[0] = E.CarState(x, y, yaw, speed)
    env._piece = None


def substeps(car, steer, accel, brake, n, dt=0.02):
    """Rear-axle positions before and after each of n substeps."""
    xy = [(car.x, car.y)]
    for _ in range(n):
        E.car_advance(car, steer, accel, brake, dt)
        xy.append((car.x, car.y))
    return np.array(xy)


# --- the car -------------------------------------------------------------------------------------

def eased(r, limit=1.3):
    """The calibrated front tyres' limit: a yaw rate r eased toward limit (rad/s)."""
    return r / math.sqrt(1 + (r / limit) ** 2)


@pytest.mark.parametrize("steer", [0.5, -1.0])
def test_slow_car_drives_the_kinematic_circle(steer):
    car = E.CarState(0.0, 0.0, 0.0, speed=2.0)            # far below the grip limit
    xy = []
    for _ in range(1500):
        car.vx, car.vy = 2.0 * math.cos(car.yaw), 2.0 * math.sin(car.yaw)     # hold u, no pedals
        E.car_advance(car, steer, 0.0, 0.0, 0.02)
        xy.append((car.x, car.y))
    xy = np.array(xy)
    a = np.column_stack([2 * xy, np.ones(len(xy))])
    cx, cy, c = np.linalg.lstsq(a, (xy ** 2).sum(axis=1), rcond=None)[0]
    radius = math.sqrt(c + cx ** 2 + cy ** 2)
    # the understeering bicycle: its heading turns at u tan(delta) / (L (1 + (u / 90 m/s)^2)),
    # eased by the front tyres' limit; at u = 2 m/s nearly the kinematic circle
    r = eased(2.0 * math.tan(abs(steer) * math.radians(21)) / (2.64 * (1 + (2.0 / 90.0) ** 2)))
    assert radius == pytest.approx(2.0 / r, rel=0.005)
    assert math.copysign(1, car.yaw_rate) == math.copysign(1, steer)     # + steer turns left


def turn_radius(speed, steer, accel=0.0, brake=0.0):
    """m: the circle a car held at speed (m/s) drives with these controls, once settled."""
    car = E.CarState(0.0, 0.0, 0.0, speed=speed)
    for _ in range(200):
        E.car_advance(car, steer, accel, brake, 0.02)
        car.vx, car.vy = speed * math.cos(car.yaw), speed * math.sin(car.yaw)      # hold u
    return speed / car.yaw_rate


def test_understeer_widens_the_circle_with_speed_and_throttle():
    # a small steer at 10 and 40 m/s, below the grip: the kinematic circle widened by
    # 1 + (u / 90)^2 (the calibrated understeer), 1.19 x at 40 m/s against 10
    def r(u, accel=0.0):
        limit = 1.3 / (1 + 0.03 * accel * u)               # the front tyres' limit, under power
        return eased(u * math.tan(0.02 * math.radians(21))
                     / (2.64 * (1 + (1 + 1.7 * accel) * (u / 90.0) ** 2)), limit)
    # (the heading turns with the substep's speed after drive and drag: within 0.5%)
    assert turn_radius(40.0, 0.02) / turn_radius(10.0, 0.02) == pytest.approx(
        (40 / r(40)) / (10 / r(10)), rel=5e-3)
    # full throttle widens it 1 + 1.7 (u / 90)^2 times more (the limited-slip differential)
    assert turn_radius(40.0, 0.02, accel=1.0) / turn_radius(40.0, 0.02) == pytest.approx(
        r(40) / r(40, accel=1.0), rel=5e-3)


def test_front_tyres_limit_the_turn_and_lose_it_to_power_and_brake():
    def r_full(u, accel=0.0):        # full lock, before the limit
        return u * math.tan(math.radians(21)) / (2.64 * (1 + (1 + 1.7 * accel) * (u / 90) ** 2))

    def settled(limit, accel=0.0, slowed=0.0):
        # the heading turns with u' after the substep: less what slows the car and the steered
        # front tyres' pull, 1.42/2.64 u r tan(21 deg), r being the settled turn itself
        r = limit
        for _ in range(50):
            u_next = 15.0 - slowed - 1.42 / 2.64 * 15.0 * r * math.tan(math.radians(21)) * 0.02
            r = eased(r_full(15.0, accel) * u_next / 15.0, limit)
        return r
    # full lock at 15 m/s would turn the heading at 2.0 rad/s: eased to 1.1 toward 1.3 rad/s
    assert 15.0 / turn_radius(15.0, 1.0) == pytest.approx(settled(1.3), rel=1e-3)
    # full throttle lowers the limit to 1.3 / (1 + 0.03 u): 0.89 rad/s at 15 m/s
    assert 15.0 / turn_radius(15.0, 1.0, 1.0) == pytest.approx(
        settled(1.3 / 1.45, 1.0), rel=3e-3)    # u' after the drive: within 0.3%
    # braked, it falls as 1 - (brake / lock)^2, the lock at 1.0 pedal up (0.6 at full
    # throttle, below); the speed falls by the substep's 0.5 x 35 m/s^2
    assert 15.0 / turn_radius(15.0, 1.0, 0.0, 0.5) == pytest.approx(
        settled(1.3 * 0.75, slowed=0.5 * 35.0 * 0.02), rel=3e-3)
    for accel, brake in ((0.0, 1.0), (1.0, 0.6)):        # locked: the steering does nothing
        car = E.CarState(0.0, 0.0, 0.0, speed=15.0)
        for _ in range(20):
            E.car_advance(car, 1.0, accel, brake, 0.02)
        assert car.yaw == 0.0 and car.vy == 0.0


def test_rear_slips_out_of_the_turn_at_speed():
    # turning steadily, the CG moves sideways at r (1.42 - 0.002 u^2): into the turn slowly,
    # out of it above sqrt(1.42 / 0.002) = 26.6 m/s, as TORCS's speedY says
    for u in (10.0, 40.0):
        car = E.CarState(0.0, 0.0, 0.0, speed=u)
        for _ in range(100):
            E.car_advance(car, 0.02, 0.1, 0.0, 0.02)
            drive = u / (car.vx * math.cos(car.yaw) + car.vy * math.sin(car.yaw))
            car.vx, car.vy = car.vx * drive, car.vy * drive                  # hold u
        speed_y = E.car_readings(car)[1]
        assert speed_y == pytest.approx(car.yaw_rate * (1.42 - 0.002 * u ** 2), rel=0.02)


def test_the_wheels_turn_at_most_360_degrees_a_second():
    # car1-trb1's max steer speed, 360 deg/s: a substep of 0.02 s turns them 7.2 of the 21 deg
    car = E.CarState(0.0, 0.0, 0.0, speed=20.0)
    turned = []
    for steer in (1.0, 1.0, 1.0, 1.0, -1.0, 0.1):
        E.car_advance(car, steer, 0.0, 0.0, 0.02)
        turned.append(car.steer)
    step = 7.2 / 21.0
    assert turned == pytest.approx([step, 2 * step, 1.0, 1.0, 1.0 - step, 1.0 - 2 * step])


def test_grip_limit_is_an_ellipse_measured_from_the_motion():
    # braking and turning hard at 35 m/s: the tyres are asked for both at once
    car, dt, xy, yaw = E.CarState(0.0, 0.0, 0.0, speed=35.0), 0.02, [], []
    for _ in range(40):
        xy.append((car.x, car.y))
        yaw.append(car.yaw)                               # the heading the tyres work along
        E.car_advance(car, 1.0, 0.0, 0.5, dt)
    v = np.diff(np.array(xy), axis=0) / dt                # the rear axle's velocity
    drag = E.DRAG_PER_MASS * np.hypot(*v[:-1].T)[:, None] * v[:-1]
    a = (v[1:] - v[:-1]) / dt + drag                      # what the tyres gave
    heading = np.array(yaw[1:-1])
    along = a[:, 0] * np.cos(heading) + a[:, 1] * np.sin(heading)
    across = -a[:, 0] * np.sin(heading) + a[:, 1] * np.cos(heading)
    u = v[:-1, 0] * np.cos(heading) + v[:-1, 1] * np.sin(heading)
    weight = 9.81 + E.DOWNFORCE_PER_MASS * u ** 2         # (g + D u^2), downforce D
    use = np.hypot(along / (2.9 * weight), across / (1.6 * weight))    # the calibrated peaks
    sliding = np.abs(use - 0.8) < 2e-3            # past the peak: 80%, the dynamic friction
    assert use.max() <= 1.0 + 1e-3 and sliding.sum() > 10
    both = (np.abs(along) > 0.2 * 2.9 * weight) & (np.abs(across) > 0.6 * 1.6 * weight)
    assert (both & sliding).any()                 # on the ellipse with both large: not a box


def test_steered_front_tyres_pull_against_the_motion():
    # two cars alike, turning at r: the one with full lock loses 1.42/2.64 u r tan(21 deg) more
    # speed along its heading in a substep than the one steering straight (no slide at 15 m/s)
    u, r, dt = 15.0, 0.8, 0.02
    along = []
    for steer in (1.0, 0.0):
        car = E.CarState(0.0, 0.0, 0.0, speed=u)
        car.yaw_rate, car.steer = r, steer              # the wheels already turned
        E.car_advance(car, steer, 0.0, 0.0, dt)
        along.append(car.vx * math.cos(car.yaw) + car.vy * math.sin(car.yaw))
    u_air = u * (1 - E.DRAG_PER_MASS * u * dt)        # u once the air has slowed the body
    assert along[1] - along[0] == pytest.approx(
        1.42 / 2.64 * u_air * r * math.tan(math.radians(21)) * dt, rel=1e-9)


def test_a_gear_change_takes_the_drive_away_for_the_shift_time():
    # full throttle on from 49 km/h in 1st: at the change to 2nd (50 km/h) the car coasts for
    # car1-trb1's 0.15 s shift time (8 substeps of 0.02 s), then drives again
    car, gears, speeds = E.CarState(0.0, 0.0, 0.0, speed=49 / 3.6), [], []
    for _ in range(40):
        E.car_advance(car, 0.0, 1.0, 0.0, 0.02)
        gears.append(car.gear)
        speeds.append(car.vx)
    change = gears.index(2)
    gains = np.diff(speeds)
    assert gears[:change] == [1] * change and np.all(gains[:change - 1] > 0.05)
    assert np.all(gains[change:change + 7] < 0) and np.all(gains[change + 8:] > 0.05)


def test_launch_and_braking_stop():
    car = E.CarState(0.0, 0.0, 0.0)
    t, hundred = 0.0, None
    while t < 20.0:
        E.car_advance(car, 0.0, 1.0, 0.0, 0.02)
        t += 0.02
        if hundred is None and car.vx >= 100 / 3.6:
            hundred = t
    assert 3.5 < hundred < 6.0                            # 0-100 km/h
    assert car.gear == 6 and 180 < car.vx * 3.6 < 320
    # from 100 km/h on full brake: the brakes' 35 m/s^2 where the tyres' peak (2.9 (g + D v^2))
    # allows it, else sliding at 0.8 of the peak: from v^2 / (2 (35 + drag)) = 10.5 m to
    # v^2 / (2 x 0.8 x 2.9 g) = 17.0 m
    v = 100 / 3.6
    car = E.CarState(0.0, 0.0, 0.0, speed=v)
    xy = substeps(car, 0.0, 0.0, 1.0, 300)
    assert car.vx == 0.0 and car.vy == 0.0
    most = 35.0 + E.DRAG_PER_MASS * v ** 2
    assert v ** 2 / (2 * most) < xy[-1, 0] - xy[0, 0] < v ** 2 / (2 * 0.8 * 2.9 * 9.81)


def test_fast_car_braking_at_full_lock_slides_and_slow_car_does_not():
    fast, slow = E.CarState(0.0, 0.0, 0.0, 30.0), E.CarState(0.0, 0.0, 0.0, 8.0)
    slip = {id(fast): 0.0, id(slow): 0.0}
    for _ in range(50):
        for car, steer, brake in ((fast, 1.0, 0.3), (slow, 0.25, 0.0)):
            E.car_advance(car, steer, 0.2, brake, 0.02)
            w = -car.vx * math.sin(car.yaw) + car.vy * math.cos(car.yaw)   # rear-axle slip,
            slip[id(car)] = max(slip[id(car)], abs(w - car.rear_slip))    # beyond the model's
    assert slip[id(fast)] > 0.5 and slip[id(slow)] < 1e-9
    # the CG's speedY: the rear axle's modelled slip plus the turn about it
    assert E.car_readings(slow)[1] == pytest.approx(
        slow.rear_slip + slow.yaw_rate * E.CG_TO_REAR)


def test_off_the_tarmac_grip_is_lower_and_drag_higher():
    on, off = E.CarState(0.0, 0.0, 0.0, 20.0), E.CarState(0.0, 0.0, 0.0, 20.0)
    for _ in range(100):
        E.car_advance(on, 0.0, 0.0, 0.0, 0.02)
        E.car_advance(off, 0.0, 0.0, 0.0, 0.02, E.OFF_TRACK_GRIP, E.OFF_TRACK_ROLLING)
    assert off.vx < on.vx - 1.5                           # 0.105 g more rolling drag for 2 s
    assert off.a_limit == pytest.approx(0.6 * on.a_limit, rel=0.02)


def test_gearbox_engine_and_wheels():
    env = E.TorcsEnv(track=stadium())
    env.reset(seed=0)
    infos = [env.step([0.0, 1.0, 0.0])[4] for _ in range(60)]
    gears = [i["gear"] for i in infos]
    assert gears == sorted(gears) and gears[-1] >= 5              # up-shifts only
    for k, up in enumerate((50, 80, 110, 140, 170), start=2):      # the reference's speeds
        assert all(i["speedX"] >= up - 12 for i in infos if i["gear"] == k)
    for info in infos[10:]:
        v = info["speedX"] / 3.6
        assert E.IDLE_RPM <= info["rpm"] * 60 / (2 * math.pi * 10) <= E.REV_MAX   # SCR's rpm
        assert info["wheelSpinVel"][:2] * E.WHEEL_RADIUS_FRONT == pytest.approx([v, v])
        assert np.all(info["wheelSpinVel"][2:] * E.WHEEL_RADIUS_REAR >= v - 1e-9)
        assert info["speedZ"] == 0.0


# --- observation and sensors ---------------------------------------------------------------------

def test_observation_is_the_scaled_readings_in_order():
    env = E.TorcsEnv()
    obs, info = env.reset(seed=0)
    for k in range(30):
        raw = np.concatenate([[info["angle"]], info["track"], [info["trackPos"], info["speedX"],
                              info["speedY"], info["speedZ"]], info["wheelSpinVel"],
                              [info["rpm"]]])
        assert obs.dtype == np.float32 and obs.shape == (29,)
        np.testing.assert_allclose(obs, (raw / SCALE).astype(np.float32), rtol=1e-6, atol=1e-7)
        obs, _, _, _, info = env.step([0.03 * math.sin(k), 0.5, 0.0])
    assert info["speedX"] > 20 and info["rpm"] > E.IDLE_RPM


def test_rangefinder_order_is_scrs_clockwise_from_off_the_axis():
    # 3 m left of the axis of a 12 m wide straight (trackPos 0.5): the reference fan's first
    # ray looks 45 degrees LEFT, to the edge 3 m away; its last 45 degrees right, 9 m away
    env = E.TorcsEnv(track=rounded_square())
    env.reset(seed=0)
    place(env, 50.0, 3.0, 0.0)
    obs, _, _, _, info = env.step([0.0, 0.0, 0.0])
    s45, s4 = math.sin(math.radians(45)), math.sin(math.radians(4))
    assert info["trackPos"] == pytest.approx(0.5)
    assert info["track"][0] == pytest.approx(3 / s45) and info["track"][18] == pytest.approx(9 / s45)
    assert info["track"][4] == pytest.approx(3 / s4) and info["track"][14] == pytest.approx(9 / s4)
    assert obs[1] == pytest.approx(3 / s45 / 200) and obs[19] == pytest.approx(9 / s45 / 200)
    scr = E.TorcsEnv(track=rounded_square(), rangefinder_angles="scr")
    scr.reset(seed=0)
    place(scr, 50.0, 3.0, 0.0)
    info = scr.step([0.0, 0.0, 0.0])[4]
    assert (info["track"][0], info["track"][18]) == pytest.approx((3.0, 9.0))  # -90: left
    custom = E.TorcsEnv(track=rounded_square(), rangefinder_angles=[-30.0] * 19)
    custom.reset(seed=0)
    place(custom, 50.0, 3.0, 0.0)
    assert custom.step([0.0, 0.0, 0.0])[4]["track"] == pytest.approx([6.0] * 19)
    for bad in ("wide", [0.0] * 18, [float("nan")] + [0.0] * 18, [200.0] * 19):
        with pytest.raises(ValueError, match="rangefinder_angles"):
            E.TorcsEnv(rangefinder_angles=bad)


def test_wheels_read_0_while_the_brake_locks_them():
    # TORCS's wheelSpinVel reads 0 for a locked wheel: here past the grip along, 2.9 g (plus
    # downforce), for the pedal's torque of 43 m/s^2 at full brake, so from brake 0.66 at rest
    for kmh, brake, locked in ((60.0, 0.9, True), (60.0, 0.5, False), (200.0, 1.0, False)):
        car = E.CarState(0.0, 0.0, 0.0, kmh / 3.6)
        E.car_advance(car, 0.0, 0.0, brake, 0.02)
        weight = E.G + E.DOWNFORCE_PER_MASS * (kmh / 3.6) ** 2
        assert (brake * 43.0 > 2.9 * weight) == locked
        spins = E.car_readings(car, brake)[2]
        assert (max(spins) == 0.0) == locked and (min(spins) > 0.0) != locked
    env = E.TorcsEnv()
    env.reset(seed=0, options={"start_speed_kmh": 60.0})
    assert env.step([0.0, 0.0, 1.0])[4]["wheelSpinVel"].tolist() == [0.0] * 4
    assert min(env.step([0.0, 0.0, 0.0])[4]["wheelSpinVel"]) > 0.0


def test_braked_wheels_turn_slower_than_they_roll():
    # short of the lock a braked wheel slips: 0.08 x / (1 - x + 0.08 x) of its rolling speed,
    # x the pedal's 43 m/s^2 a unit over the grip along; the rear wheels a third as much
    u, dt = 150.0 / 3.6, 0.02
    for brake in (0.0, 0.3, 0.6):
        car = E.CarState(0.0, 0.0, 0.0, u)
        E.car_advance(car, 0.0, 0.0, brake, dt)
        u_air = u * (1 - E.DRAG_PER_MASS * u * dt)
        x = brake * 43.0 / (2.9 * (E.G + E.DOWNFORCE_PER_MASS * u_air ** 2))
        slip = 0.08 * x / (1 - x + 0.08 * x)
        speed_x, _, spins = E.car_readings(car, brake)
        assert spins[0] * E.WHEEL_RADIUS_FRONT == pytest.approx(speed_x * (1 - slip), rel=1e-9)
        assert spins[3] * E.WHEEL_RADIUS_REAR == pytest.approx(speed_x * (1 - 0.33 * slip),
                                                               rel=1e-9)
    assert 0.10 < slip < 0.15                      # at 0.6 from 150 km/h; TORCS's fronts 0.09-0.22


def test_locked_wheels_slide_at_the_sliding_grip():
    # past the lock (brake 0.71 at 60 km/h) the tyres slide: 0.8 of the grip along, whatever the
    # pedal (TORCS's car slows alike at brake 0.7 and 0.8); below it the pedal's 35 m/s^2 a unit
    u, dt = 60.0 / 3.6, 0.02
    u_air = u * (1 - E.DRAG_PER_MASS * u * dt)            # the air slows the body first
    slowed = {}
    for brake in (0.5, 0.75, 0.9):
        car = E.CarState(0.0, 0.0, 0.0, u)
        E.car_advance(car, 0.0, 0.0, brake, dt)
        slowed[brake] = (u_air - car.vx) / dt
    sliding = 0.8 * 2.9 * (E.G + E.DOWNFORCE_PER_MASS * u_air ** 2)      # at the slowed speed
    assert slowed[0.75] == pytest.approx(sliding, rel=1e-9)
    assert slowed[0.9] == pytest.approx(sliding, rel=1e-9)
    assert 0.5 * 35.0 < slowed[0.5] < 0.5 * 35.0 + 1.0      # + rolling drag and engine braking


def test_rangefinders_read_minus_one_off_the_track():
    env = E.TorcsEnv(track=rounded_square())
    env.reset(seed=0)
    place(env, 50.0, 6.5, 0.0)                                     # trackPos 1.083
    obs, _, terminated, _, info = env.step([0.0, 0.0, 0.0])
    assert terminated and info["end_reason"] == "off_track"
    np.testing.assert_array_equal(info["track"], -1.0)
    np.testing.assert_allclose(obs[1:20], -1.0 / 200)


def test_start_state_and_sign_conventions():
    env = E.TorcsEnv()
    obs, info = env.reset(seed=0)
    assert info["trackPos"] == pytest.approx(0, abs=1e-9) and info["angle"] == pytest.approx(0)
    assert info["speedX"] == 0.0 and info["distRaced"] == 0.0 and info["lap"] == 0
    # SCR's rpm: 10 x the engine's rad/s, at tickover 900 rpm = 94.25 rad/s
    assert info["gear"] == 1 and info["rpm"] == pytest.approx(942.478) and info["damage"] == 0.0
    assert info["racePos"] == 1 and info["opponents"].tolist() == [200.0] * 36
    # on the axis of the start straight (10 m wide) the 45-degree rays see 5 / sin 45
    assert info["track"][[0, 18]] == pytest.approx([5 / math.sin(math.radians(45))] * 2, abs=1e-3)
    for _ in range(15):                      # steering left: trackPos grows, angle < 0
        _, _, _, _, info = env.step([0.3, 0.5, 0.0])
    assert info["trackPos"] > 0.05 and info["angle"] < 0


def test_reset_options_place_and_launch_the_car_and_laps_count_from_there():
    env = E.TorcsEnv(max_laps=1)
    s0 = 1500.0
    _, info = env.reset(seed=0, options={"start_s": s0, "start_speed_kmh": 100.0})
    assert info["distFromStart"] == pytest.approx(s0) and info["gear"] == 3
    assert info["pose"][:2] == pytest.approx(env.track.point_at(s0)[:2])
    assert info["speedX"] == pytest.approx(100.0) and info["speedY"] == pytest.approx(0.0)
    _, info = env.reset(options={"start_s": s0})
    terminated = truncated = False
    while not (terminated or truncated):
        _, _, terminated, truncated, info = env.step(centreline_driver(info, env.track))
        assert info["lap"] == 0 or info["distRaced"] >= env.track.length
    assert info["end_reason"] == "max_laps" and info["distFromStart"] == pytest.approx(s0, abs=15)
    for options, message in (({"start_speed_kmh": -5.0}, "start_speed_kmh"),
                             ({"start_s": float("nan")}, "start_s"), ({"speed": 1}, "unknown")):
        with pytest.raises(ValueError, match=message):
            env.reset(options=options)
    with pytest.raises(ValueError, match="start_position: compete-mode"):
        env.reset(options={"start_position": 2})


# --- actions and options ---------------------------------------------------------------------------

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
    ([0.0, float("nan"), 0.0], "accel is nan"), ([float("inf"), 0.5, 0.0], "steer is inf"),
    ([0.0, 0.5, -float("inf")], "brake is -inf"), ([0.0, 0.5], r"\(2,\)"),
    ([[0.0, 0.5, 0.0]], r"\(1, 3\)")])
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
                            ({"no_progress_window_s": -1}, "no_progress_window_s"),
                            ({"opponent_skills": ("pro",)}, "compete-mode options"),
                            ({"start_position": 2}, "compete-mode options")):
        with pytest.raises(ValueError, match=message):
            E.TorcsEnv(**kwargs)


# --- episode ends, reward, laps --------------------------------------------------------------------

@pytest.mark.parametrize("offset, ends", [(5.994, False), (6.006, True), (-5.994, False),
                                          (-6.006, True)])
def test_off_track_ends_exactly_past_the_edge(offset, ends):
    env = E.TorcsEnv(track=rounded_square())                       # edges at +-6 m
    env.reset(seed=0)
    place(env, 50.0, offset, 0.0)
    _, _, terminated, truncated, info = env.step([0.0, 0.0, 0.0])
    assert abs(info["trackPos"]) == pytest.approx(abs(offset) / 6)
    assert terminated == ends and not truncated
    assert info.get("end_reason") == ("off_track" if ends else None)


@pytest.mark.parametrize("yaw_deg, ends", [(89.5, False), (90.5, True), (-89.5, False),
                                           (-90.5, True), (180.0, True)])
def test_backwards_ends_exactly_past_a_right_angle(yaw_deg, ends):
    env = E.TorcsEnv(track=stadium())
    env.reset(seed=0)
    place(env, 50.0, 0.0, math.radians(yaw_deg))
    _, _, terminated, _, info = env.step([0.0, 0.0, 0.0])
    assert math.cos(info["angle"]) == pytest.approx(math.cos(math.radians(yaw_deg)), abs=1e-9)
    assert terminated == ends and info.get("end_reason") == ("backwards" if ends else None)


def test_driving_off_and_turning_round_end_the_episode():
    env = E.TorcsEnv()
    env.reset(seed=0)
    for _ in range(100):                       # flat out into Aalborg's first corner
        _, _, terminated, _, info = env.step([0.0, 1.0, 0.0])
        if terminated:
            break
    assert info["end_reason"] == "off_track" and abs(info["trackPos"]) > 1
    env = E.TorcsEnv(track=stadium())          # a U-turn on the 40 m wide tarmac
    env.reset(seed=0)
    for _ in range(100):
        _, _, terminated, _, info = env.step([1.0, 0.15, 0.0])
        if terminated:
            break
    assert info["end_reason"] == "backwards" and abs(info["trackPos"]) <= 1


def test_no_progress_and_max_steps():
    env = E.TorcsEnv(no_progress_window_s=10.0)        # 50 steps of 0.2 s
    env.reset(seed=0)
    ends = [env.step([0.0, 0.0, 0.0])[2] for _ in range(50)]
    assert ends == [False] * 49 + [True]
    for kmh, ends_it in ((3.0, True), (10.0, False)):  # creeping ends it, driving does not
        _, info = env.reset(seed=0)
        for _ in range(80):
            accel = 0.3 if info["speedX"] < kmh else 0.0
            _, _, terminated, _, info = env.step([0.0, accel, 0.1 - accel])
            if terminated:
                break
        assert terminated == ends_it
    env = E.TorcsEnv(max_steps=7)
    env.reset(seed=0)
    steps = [env.step([0.0, 0.5, 0.0]) for _ in range(7)]
    assert [s[3] for s in steps] == [False] * 6 + [True] and not any(s[2] for s in steps)
    assert steps[-1][4]["end_reason"] == "max_steps"


def test_reward_is_the_papers_of_the_readings():
    env = E.TorcsEnv(reward_kwargs={"alpha": 0.5, "beta": 2.0, "gamma": 3.0})
    env.reset(seed=0)
    for action in ([0.1, 0.6, 0.0], [0.2, 0.6, 0.0], [-0.3, 0.6, 0.0]):
        _, r, _, _, info = env.step(action)
    vx, th, tp = info["speedX"] / 3.6, info["angle"], info["trackPos"]       # Vx in m/s
    assert r == pytest.approx(vx * math.cos(th) - 0.5 * vx * abs(math.sin(th))
                              - 3.0 * abs(tp) - 2.0 * vx * abs(tp), rel=1e-9)
    assert sum(info["reward_terms"].values()) == pytest.approx(r, rel=1e-12)


def test_steering_cost_takes_the_applied_steer():
    # kappa Vx |steer| with the action's steer as applied: clipped to full lock
    env = E.TorcsEnv(reward_kwargs={"kappa": 0.2})
    env.reset(seed=0)
    for action in ([0.0, 0.6, 0.0], [0.3, 0.6, 0.0], [-1.7, 0.6, 0.0]):
        _, r, _, _, info = env.step(action)
    vx, th, tp = info["speedX"] / 3.6, info["angle"], info["trackPos"]
    assert info["reward_terms"]["steering"] == pytest.approx(-0.2 * vx * 1.0, rel=1e-12)
    assert r == pytest.approx(vx * math.cos(th) - vx * abs(math.sin(th)) - vx * abs(tp)
                              - 0.2 * vx, rel=1e-9)


def centreline_driver(info, track):
    """Steer to the axis; slow for the curvature ahead (12 m/s^2 across, 8 braking)."""
    ahead = np.arange(0.0, 80.0, 5.0)
    k = np.abs(track.curvature_at(info["distFromStart"] + ahead))
    v_ok = np.sqrt(12.0 / np.maximum(k, 1e-4) + 2 * 8.0 * ahead).min()
    v = info["speedX"] / 3.6
    steer = (info["angle"] - 0.5 * info["trackPos"]) / E.STEER_LOCK     # SCR's SimpleDriver
    return [float(np.clip(steer, -1, 1)), float(np.clip(0.5 * (v_ok - v), 0, 1)),
            float(np.clip(0.3 * (v - v_ok), 0, 1))]


def test_a_lap_of_aalborg_is_timed():
    env = E.TorcsEnv(max_laps=1)
    _, info = env.reset(seed=0)
    steps, truncated = 0, False
    while not truncated:
        _, _, terminated, truncated, info = env.step(centreline_driver(info, env.track))
        steps += 1
        assert not terminated
    assert info["end_reason"] == "max_laps" and info["lap_times"] == [info["lastLapTime"]]
    lap = info["lastLapTime"]
    assert (steps - 1) * 0.2 < lap <= steps * 0.2 + 1e-9          # crossing within the step
    assert info["curLapTime"] == pytest.approx(steps * 0.2 - lap)
    # the line crossing is interpolated: lap time = (steps - distance past the line / speed)
    assert lap == pytest.approx(steps * 0.2 - info["distFromStart"] / (info["speedX"] / 3.6),
                                abs=0.02)


def test_control_dt_does_not_change_the_physics():
    slow, fast = E.TorcsEnv(control_dt=0.2), E.TorcsEnv(control_dt=0.02)
    slow.reset(seed=0)
    fast.reset(seed=0)
    for k in range(15):
        action = [0.05 * math.sin(k), 0.7, 0.0]
        a = slow.step(action)[4]
        for _ in range(10):
            b = fast.step(action)[4]
        assert a["pose"] == b["pose"]


# --- gymnasium -------------------------------------------------------------------------------------

def test_seeded_runs_are_identical():
    def trajectory():
        env = E.TorcsEnv()
        obs, _ = env.reset(seed=123)
        rng, out = np.random.default_rng(7), [obs.tobytes()]
        for _ in range(100):
            obs, r, terminated, truncated, info = env.step(
                [rng.uniform(-0.2, 0.2), rng.uniform(0, 1), rng.uniform(0, 0.1)])
            out.append((obs.tobytes(), r, info["pose"]))
            if terminated or truncated:
                obs, _ = env.reset(seed=123)
        return out
    assert trajectory() == trajectory()


def test_gymnasium_checker_and_registration():
    env = gym.make("TorcsAalborg-v0")
    assert type(env.unwrapped).__module__ == "torcs_env"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    # the Box is unbounded where SCR's readings are (speeds, wheel spin): the checker says so
    assert [str(w.message) for w in caught if "infinity" not in str(w.message)] == []
    assert env.observation_space.contains(env.reset(seed=0)[0])
    # the core draws nothing: a view is a wrapper (viewer.py)
    assert env.unwrapped.metadata["render_modes"] == [] and env.unwrapped.render_mode is None
    with pytest.raises(TypeError, match="render_mode"):
        E.TorcsEnv(render_mode="rgb_array")


# --- the top-down view (viewer.py), a wrapper drawing what the env exposes ---------------------

def pixels(frame, colour):
    """(row, column) of every pixel of exactly this colour."""
    return np.argwhere(np.all(frame == colour, axis=-1))


def test_the_view_leaves_the_environment_as_it_is():
    def run(wrap):
        env = E.TorcsEnv(track=rounded_square())
        env = viewer.TopDownView(env, render_mode="rgb_array", size=80) if wrap else env
        out = [env.reset(seed=3, options={"start_s": 30.0, "start_speed_kmh": 40.0})[0].tobytes()]
        for k in range(30):
            obs, r, terminated, truncated, info = env.step([0.1 * math.sin(k), 0.6, 0.0])
            out.append((obs.tobytes(), r, terminated, truncated, info["pose"]))
            if wrap:
                env.render()
        return out
    assert run(True) == run(False)


def test_the_view_draws_our_car_where_its_pose_is_and_its_rays_on_the_left():
    track = rounded_square()
    env = viewer.TopDownView(E.TorcsEnv(track=track, rangefinder_angles=[-60.0] * 19),
                             render_mode="rgb_array", size=300)      # all rays 60 deg left
    assert env.metadata["render_modes"] == ["rgb_array", "human"] and env.render_mode == "rgb_array"
    with pytest.raises(RuntimeError, match="reset"):
        env.render()
    env.reset(seed=0)
    yaw = math.radians(25.0)
    place(env.unwrapped, 120.0, -1.0, yaw)
    _, _, _, _, info = env.step([0.0, 0.0, 0.0])
    frame = env.render()
    assert frame.shape == (300, 300, 3) and frame.dtype == np.uint8
    # the framing: the whole track's edges, north up, a margin of 4% of the larger extent round
    edges = np.concatenate((track.left, track.right))
    span = (edges.max(axis=0) - edges.min(axis=0)).max()
    low, metres_per_px = edges.min(axis=0) - 0.04 * span, 1.08 * span / 300
    car, rays = pixels(frame, viewer.TopDownView.CAR), pixels(frame, viewer.TopDownView.RAY)
    assert len(car) > 0 and len(rays) > 0
    rows, cols = car[:, 0] + 0.5, car[:, 1] + 0.5                      # pixel centres
    x, y = low[0] + cols.mean() * metres_per_px, low[1] + (300 - rows.mean()) * metres_per_px
    x_cg, y_cg, yaw_cg = info["pose"]
    assert math.hypot(x - x_cg, y - y_cg) < 1.5 * metres_per_px
    # drawn along its heading: the pixels' long axis, y up, at the pose's yaw
    cov = np.cov(np.vstack((cols, -rows)))
    axis = np.linalg.eigh(cov)[1][:, -1]
    assert abs(math.sin(math.atan2(axis[1], axis[0]) - yaw_cg)) < math.sin(math.radians(8.0))
    # the rays leave from the car toward its left: a heading of 25 deg, 60 deg to the left of it
    # is 85 deg, nearly straight up the image (rows decrease), barely to the right
    assert rays[:, 0].min() < car[:, 0].min() and rays[:, 0].mean() < rows.mean()
    assert abs(rays[:, 1].mean() - cols.mean()) < abs(rays[:, 0].mean() - rows.mean())


def test_the_view_in_human_mode_shows_every_step_in_a_window():
    matplotlib = pytest.importorskip("matplotlib")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    before = set(plt.get_fignums())
    env = viewer.TopDownView(E.TorcsEnv(), render_mode="human", size=120)
    env.reset(seed=0)
    figures = set(plt.get_fignums()) - before
    assert len(figures) == 1 and env.render_mode == "human"
    for _ in range(3):
        _, _, _, _, info = env.step([0.0, 1.0, 0.0])
    shown = plt.figure(figures.pop()).axes[0].images[0].get_array()
    assert np.array_equal(np.asarray(shown), env.draw(info))   # the last step's frame
    assert env.render() is None
    env.close()
    assert set(plt.get_fignums()) == before
    with pytest.raises(ValueError, match="render_mode"):
        viewer.TopDownView(E.TorcsEnv(), render_mode="ascii")


# --- which wheel, which side: the readings in a turn and a slide -------------------------------

def turning(steer, kmh, accel=0.0, brake=0.0, steps=60, control_dt=0.02):
    """Our car on the stadium's first straight from 54 km/h, steering steadily; its infos."""
    env = E.TorcsEnv(track=stadium(), control_dt=control_dt)
    env.reset(seed=0, options={"start_s": 20.0, "start_speed_kmh": kmh})
    out = [env.step([steer, accel, brake]) for _ in range(steps)]
    return env, [o[0] for o in out], [o[4] for o in out]


@pytest.mark.parametrize("steer", [0.3, -0.3])
def test_the_outer_wheels_spin_faster_in_a_turn(steer):
    # wheelSpinVel is [front right, front left, rear right, rear left]; in a left turn the right
    # wheels run on the outside, and each wheel rolls at its own point's speed along itself:
    # the point (a ahead of the rear axle, b to the left) moves at (u - r b, w + r a) in the
    # car's frame (u, w the rear axle's velocity, r the yaw rate); a front wheel is steered by
    # delta = steer x 21 degrees. Pedals up: no wheelspin, no brake slip.
    env, obs, infos = turning(steer, 54.0)
    car, spin = env._cars[0], infos[-1]["wheelSpinVel"]
    c, s = math.cos(car.yaw), math.sin(car.yaw)
    u, w, r = car.vx * c + car.vy * s, -car.vx * s + car.vy * c, car.yaw_rate
    delta = car.steer * math.radians(21.0)
    assert car.steer == pytest.approx(steer) and r * steer > 0      # settled, turning its way

    def rolling(a, b, angle, radius):
        vx, vy = u - r * b, w + r * a
        return (vx * math.cos(angle) + vy * math.sin(angle)) / radius
    front, rear = 0.5 * 18 * 0.0254 + 0.255 * 0.40, 0.5 * 18 * 0.0254 + 0.330 * 0.30
    expected = [rolling(2.64, -0.84, delta, front), rolling(2.64, 0.84, delta, front),
                rolling(0.0, -0.80, 0.0, rear), rolling(0.0, 0.80, 0.0, rear)]
    np.testing.assert_allclose(spin, expected, rtol=1e-9)
    outer, inner = (0, 2), (1, 3)                   # the right wheels, outside a left turn
    if steer < 0:
        outer, inner = inner, outer
    assert all(spin[o] > spin[i] + 1.0 for o, i in zip(outer, inner))
    np.testing.assert_allclose(obs[-1][24:28], spin / 100.0, rtol=1e-6)     # in that order


@pytest.mark.parametrize("steer, kmh, brake, sign", [
    (0.3, 54.0, 0.0, 1), (-0.3, 54.0, 0.0, -1),    # slow: the CG moves into the turn
    (1.0, 108.0, 0.3, -1)])                          # full lock, braking: the tail slides out
def test_speed_y_is_positive_to_the_left_in_turns_and_slides(steer, kmh, brake, sign):
    # speedY is the CG's velocity across the heading, + to the LEFT (SCR's convention): measured
    # here from the CG's positions (info["pose"]) a short step apart, 0.005 s
    env, obs, infos = turning(steer, kmh, accel=0.2 * (brake > 0), brake=brake, steps=120,
                              control_dt=0.005)
    pose = np.array([i["pose"] for i in infos])
    v = np.diff(pose[:, :2], axis=0) / 0.005
    mid = 0.5 * (pose[1:, 2] + pose[:-1, 2])
    across = (-v[:, 0] * np.sin(mid) + v[:, 1] * np.cos(mid)) * 3.6          # km/h, + left
    speed_y = np.array([i["speedY"] for i in infos[1:]])
    assert sign * across[-1] > 1.5 and sign * speed_y[-1] > 1.5
    # within what the step's turn makes of a finite difference, u r dt / 2 (r the yaw rate;
    # under 0.3 km/h here), and a margin
    u_r = np.array([i["speedX"] for i in infos[1:]]) * np.abs(np.diff(pose[:, 2])) / 0.005
    assert np.all(np.abs(speed_y - across) < 0.05 + 0.6 * u_r * 0.005)
    np.testing.assert_allclose([o[22] for o in obs[1:]], speed_y / 300.0, rtol=1e-5, atol=1e-7)
    if brake:                                       # sliding indeed: past the grip ellipse
        assert max(i["grip_use"] for i in infos) == 1.0 and speed_y[-1] < -10.0


# --- the gearbox: the reference's speeds, from both sides -------------------------------------

def test_the_gearbox_shifts_at_the_reference_speeds_from_both_sides():
    # up from gear g at 50, 80, 110, 140, 170 km/h (g = 1..5), down from g at 10 km/h below
    # the speed that put it there (g = 2..6: 40, 70, 100, 130, 160 km/h)
    eps = 0.01 / 3.6                                   # 0.01 km/h, in m/s
    for gear, up_kmh in zip(range(1, 6), (50, 80, 110, 140, 170)):
        up = up_kmh / 3.6
        assert E.automatic_gear(gear, up - eps) == gear, (gear, up_kmh)
        assert E.automatic_gear(gear, up + eps) == gear + 1, (gear, up_kmh)
    for gear, down_kmh in zip(range(2, 7), (40, 70, 100, 130, 160)):
        down = down_kmh / 3.6
        assert E.automatic_gear(gear, down + eps) == gear, (gear, down_kmh)
        assert E.automatic_gear(gear, down - eps) == gear - 1, (gear, down_kmh)
    # the ends: first gear at rest or reversing, sixth at any speed
    assert E.automatic_gear(1, 0.0) == 1 and E.automatic_gear(1, -5.0) == 1
    assert E.automatic_gear(6, 400 / 3.6) == 6
    # between its two speeds a gear stays: no hunting
    for gear in range(2, 6):
        lo, hi = (40 + 30 * (gear - 2)) / 3.6, (80 + 30 * (gear - 2)) / 3.6
        assert all(E.automatic_gear(gear, v) == gear for v in np.linspace(lo + eps, hi - eps, 9))
    # a car started at a speed is in the gear the upshifts give it
    for kmh, gear in ((0, 1), (49.9, 1), (50.1, 2), (100, 3), (139.9, 4), (150, 5), (250, 6)):
        assert E.CarState(0.0, 0.0, 0.0, kmh / 3.6).gear == gear, kmh
