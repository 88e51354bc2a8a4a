"""torcs_env.py's compete mode (paper §4.2: 9 computer-driven cars, ours 5th): the grid, race
positions, the opponents sensor, contact, the scripted drivers."""
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import torcs_env as E
import viewer


def compete(**kwargs):
    kwargs.setdefault("no_progress_kmh", 0.0)      # our car may stand still in these tests
    return E.TorcsEnv(mode="compete", **kwargs)


def place(env, k, s, offset, speed=0.0):
    """Put car k (0 = ours) at arc length s and offset, heading along the track."""
    env._cars[k] = E.CarState(*env.track.point_at(s, offset), speed)
    env._piece = None
    env._observe(0.0, 0.0, 0.0)                    # the drivers see where the cars now are


def hold_still(env):
    """The opponents' drivers replaced by a foot on the brake (stopped cars)."""
    n = env.n_opponents
    env._drivers.act = lambda *args: (np.zeros(n), np.zeros(n), np.ones(n))


def corners(x, y, yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    return [(x + c * dx - s * dy, y + s * dx + c * dy)
            for dx, dy in ((2.26, 0.97), (-2.26, 0.97), (-2.26, -0.97), (2.26, -0.97))]


def overlap(p, q):
    """Whether two convex polygons share interior: an edge crossing or a vertex inside."""
    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    def inside(pt, poly):
        signs = [cross(poly[k], poly[(k + 1) % 4], pt) for k in range(4)]
        return all(s > 1e-9 for s in signs) or all(s < -1e-9 for s in signs)
    for k in range(4):
        a, b = p[k], p[(k + 1) % 4]
        for m in range(4):
            c, d = q[m], q[(m + 1) % 4]
            if (cross(a, b, c) * cross(a, b, d) < -1e-12
                    and cross(c, d, a) * cross(c, d, b) < -1e-12):
                return True
    return inside(p[0], q) or inside(q[0], p)


def assert_no_overlap(info):
    poses = [info["pose"]] + [tuple(p) for p in info["opponent_poses"]]
    for a in range(len(poses)):
        for b in range(a + 1, len(poses)):
            if math.dist(poses[a][:2], poses[b][:2]) < 5.0:
                assert not overlap(corners(*poses[a]), corners(*poses[b])), (a, b)


# --- grid, race distance, position ---------------------------------------------------------------

def test_ours_starts_fifth_on_torcs_grid():
    env = compete()
    _, info = env.reset(seed=0)
    race = info["race_distances"]
    assert race.shape == (10,) and info["opponent_poses"].shape == (9, 3)
    assert info["racePos"] == 5 and (race[1:] > race[0]).sum() == 4 and np.all(race < 0)
    # TORCS: place i is 10 + 10 (i // 2) + 5 (i % 2) m behind the line; ours, place 4, 30 m
    assert race[0] == pytest.approx(-30.0)
    assert sorted(np.round(-race).tolist()) == [10, 15, 20, 25, 30, 35, 40, 45, 50, 55]
    # columns 1/3 and 2/3 across the 10 m (-5/3 and +5/3 m, the pole's on the right, inside
    # Aalborg's first turn), jittered by at most 0.2 m; ours is not
    xy = np.array([info["pose"][:2]] + [p[:2] for p in info["opponent_poses"]])
    offset = env.track.project(xy[:, 0], xy[:, 1])[1]
    assert offset[0] == pytest.approx(-5 / 3) and (offset > 0).sum() == 5
    assert np.all(np.abs(np.abs(offset) - 5 / 3) <= 0.2 + 1e-9)
    assert info["collisions"] == 0 and info["damage"] == 0.0
    # §4.2's field, slower than our car: 3 amateurs, 3 rookies, 3 novices, shuffled over the grid
    assert sorted(env.opponent_skills) == ["amateur"] * 3 + ["novice"] * 3 + ["rookie"] * 3
    assert E.PAPER_FIELD == ("amateur",) * 3 + ("rookie",) * 3 + ("novice",) * 3
    _, info = compete(start_position=1).reset(seed=0)
    assert info["racePos"] == 1 and info["race_distances"][0] == pytest.approx(-10.0)


def test_race_position_and_every_cars_laps():
    env = compete(max_laps=1, opponent_skills=["novice"] * 9)
    _, info = env.reset(seed=3)
    length, steps = env.track.length, 0
    while True:
        # steer to the axis; slow for the curvature ahead and for a car close ahead (sectors
        # 16-19 of the opponents sensor, +-20 degrees), the brake short of the front wheels' lock
        # (E.FRONT_LOCK_BRAKE), so that the car still steers
        v = info["speedX"] / 3.6
        ahead = np.arange(0.0, 80.0, 5.0)
        kappa = np.abs(env.track.curvature_at(info["distFromStart"] + ahead))
        target = np.sqrt(12.0 / np.maximum(kappa, 1e-4) + 2 * 8.0 * ahead).min()
        target = 0.0 if info["opponents"][16:20].min() < 20.0 + 3 * v else target
        steer = (info["angle"] - 0.5 * info["trackPos"]) / E.STEER_LOCK   # SimpleDriver's
        _, _, terminated, truncated, info = env.step(
            [np.clip(steer, -1, 1), np.clip(0.5 * (target - v), 0, 1),
             np.clip(0.3 * (v - target), 0, 0.9 * E.FRONT_LOCK_BRAKE)])
        steps += 1
        race = info["race_distances"]
        assert info["racePos"] == 1 + int((race[1:] > race[0]).sum())
        if race[0] >= 0:                     # race distance = laps x length + distFromStart
            assert race[0] == pytest.approx(info["lap"] * length + info["distFromStart"])
        else:
            assert info["distFromStart"] == pytest.approx(race[0] + length)
        if terminated or truncated:
            break
    assert info["end_reason"] == "max_laps" and info["lap"] == 1
    laps = env.opponent_lap_times
    assert max(map(len, laps)) >= 1                        # the opponents' laps count too
    for times, distance in zip(laps, race[1:]):
        assert len(times) == max(int(distance // length), 0)
        assert all(100.0 < t < 140.0 for t in times)       # a novice laps in ~116 s alone


# --- the opponents sensor ------------------------------------------------------------------------

def test_opponents_sensor_sectors_run_clockwise():
    yaw = math.radians(30.0)

    def at(clockwise_deg, dist):                           # a car this far, clockwise from yaw
        a = yaw - math.radians(clockwise_deg)
        return dist * math.cos(a), dist * math.sin(a)
    cars = [at(5.0, 20.0), at(5.0, 12.0), at(95.0, 30.0), at(-95.0, 40.0), at(179.0, 8.0),
            at(-175.0, 9.0), at(45.0, 250.0)]
    out = E.opponents_sensor(0.0, 0.0, yaw, *np.array(cars).T)
    expected = np.full(36, 200.0)
    expected[18] = 12.0          # [0, 10) degrees to the right: the nearer of two
    expected[27] = 30.0          # 95 degrees to the right: [90, 100)
    expected[8] = 40.0           # 95 degrees to the left: [-100, -90)
    expected[35], expected[0] = 8.0, 9.0   # right behind; the one 250 m away is not seen
    np.testing.assert_allclose(out, expected)


def test_opponents_sensor_in_info_and_rangefinders_see_only_the_edges():
    env = compete()
    env.reset(seed=1)
    hold_still(env)
    place(env, 0, 40.0, 0.0)                           # on the start straight
    place(env, 1, 60.0, -0.5)                          # 20 m ahead, 1.4 deg to the right
    place(env, 2, 30.0, 3.0)                           # behind, to the left
    for k in range(3, 10):
        place(env, k, 600.0 + 20 * k, 0.0)
    info = env.step([0.0, 0.0, 1.0])[4]
    x, y, yaw = info["pose"]
    ox, oy = info["opponent_poses"][1, :2]             # car 2, behind-left: its sector by
    clockwise = (math.degrees(yaw - math.atan2(oy - y, ox - x)) + 180.0) % 360.0
    assert 0 <= clockwise // 10 < 9                    # behind, on our left
    assert info["opponents"][int(clockwise // 10)] == pytest.approx(math.hypot(ox - x, oy - y))
    assert info["opponents"][18] == pytest.approx(math.hypot(20.0, 0.5), abs=1e-3)  # [0, 10)
    assert np.sum(info["opponents"] < 200.0) == 2
    # SCR's track sensor sees the edges alone: the 0-degree ray passes the car 20 m ahead
    edges = env.track.rangefinders(x, y, yaw, env.angles_deg)
    np.testing.assert_array_equal(info["track"], edges)
    assert edges[9] > 30.0
    assert E.TorcsEnv().reset(seed=0)[1]["opponents"].tolist() == [200.0] * 36




def test_a_rolling_start_is_the_grid_moved_along_the_track_and_moving():
    grid, rolling = compete(grid_jitter_m=0.0), compete(grid_jitter_m=0.0)
    grid.reset(seed=4)
    field = ("novice",) * 4 + ("pro",) * 5
    _, info = rolling.reset(seed=4, options={"start_s": 1000.0, "start_speed_kmh": 72.0,
                                             "start_position": 2, "opponent_skills": field})
    assert sorted(rolling.opponent_skills) == sorted(field) and info["racePos"] == 2
    assert info["speedX"] == pytest.approx(72.0, rel=1e-6) and info["gear"] == 2
    assert all(math.hypot(c.vx, c.vy) == pytest.approx(20.0) for c in rolling._cars)
    def places(env, shift):                    # the grid's slots (m along, m across), as a set
        s, d, _ = env.track.project(*np.array([c.pose[:2] for c in env._cars]).T)
        return sorted(zip(np.round((s - shift) % env.track.length, 1), np.round(d, 2)))
    assert places(rolling, 1000.0) == places(grid, 0.0)
    for options, message in (({"start_position": 11}, "start_position"),
                             ({"opponent_skills": ["pro"] * 8}, "opponent_skills"),
                             ({"opponent_skills": "pro"}, "opponent_skills")):
        with pytest.raises(ValueError, match=message):
            rolling.reset(options=options)
    rolling.reset(seed=4)                      # the constructor's field again
    assert sorted(rolling.opponent_skills) == sorted(E.PAPER_FIELD)










# --- contact ---------------------------------------------------------------------------------------

def test_contact_pushes_apart_damages_both_and_counts_one_collision():
    env = compete()
    env.reset(seed=0)
    hold_still(env)
    place(env, 0, 250.0, 0.0, speed=20.0)
    place(env, 1, 262.0, 0.0)                              # a stopped car 12 m ahead
    for k in range(2, 10):
        place(env, k, 800.0 + 20 * k, 0.0)
    speeds = [72.0]
    for _ in range(15):                                    # full throttle into it
        info = env.step([0.0, 1.0, 0.0])[4]
        speeds.append(info["speedX"])
        if info["damage"] > 0:
            break
    assert info["collisions"] == 1
    assert env._damage[1] == pytest.approx(info["damage"])     # both cars alike
    assert speeds[-1] < speeds[-2] - 15.0                  # the impact took > 15 km/h
    other = env._cars[1]
    assert math.hypot(other.vx, other.vy) > 3.0            # the stopped car was pushed on
    assert_no_overlap(info)
    for _ in range(10):                                    # still touching, braking: no more
        info = env.step([0.0, 0.0, 1.0])[4]
    assert info["collisions"] == 1


def test_no_two_cars_overlap_when_ours_rams_the_field():
    env = compete()
    _, info = env.reset(seed=5)
    collisions = damage = 0
    for _ in range(250):
        x, y, yaw = info["pose"]                           # aim at the nearest car ahead
        rel = [(math.hypot(px - x, py - y), math.remainder(math.atan2(py - y, px - x) - yaw,
                                                           2 * math.pi))
               for px, py, _ in info["opponent_poses"]]
        ahead = [(d, a) for d, a in rel if abs(a) < 1.2]
        aim = min(ahead)[1] if ahead and info["trackPos"] ** 2 < 0.5 else (
            info["angle"] - 0.5 * info["trackPos"])
        _, _, terminated, truncated, info = env.step([np.clip(2 * aim / E.STEER_LOCK, -1, 1),
                                                      1.0, 0.0])
        assert_no_overlap(info)
        collisions, damage = max(collisions, info["collisions"]), max(damage, info["damage"])
        if terminated or truncated:
            _, info = env.reset()
    assert collisions > 0 and damage > 0                   # the check was exercised


# Two car1-trb1s meeting: the impulse along the contact normal between equal masses m is
# J = (m / 2)(1 + e) v_closing (e the restitution, 0.1): each car's velocity changes by J / m,
# and each takes 0.1 damage points per N s of J (TORCS-like, torcs_env.DAMAGE_PER_NS).
RESTITUTION_BY_HAND, POINTS_PER_NS = 0.1, 0.1


@pytest.mark.parametrize("a_behind", [True, False])
def test_a_contact_separates_the_cars_and_damages_both_by_the_impulse(a_behind, monkeypatch):
    for mass in (1150.0, 2300.0):          # car1-trb1's mass, and twice it: the damage doubles
        monkeypatch.setattr(E, "MASS", mass)
        # the car behind (CG at x = 0) at 10 m/s runs 0.12 m into a stopped one (CG 4.40 m on)
        behind, ahead = E.CarState(0.0, 0.0, 0.0, 10.0), E.CarState(4.40, 0.0, 0.0, 0.0)
        cars = [behind, ahead] if a_behind else [ahead, behind]
        damage = np.zeros(2)
        touching, hit = E.collide(cars, [(0, 1)], set(), damage)
        assert hit and touching == {(0, 1)}
        j = 0.5 * mass * (1 + RESTITUTION_BY_HAND) * 10.0
        np.testing.assert_allclose(damage, [POINTS_PER_NS * j] * 2, rtol=1e-12)
        # momentum kept; after it the cars separate at e x the closing speed (they do not pull
        # together, nor pass through each other)
        assert behind.vx == pytest.approx(10.0 - j / mass) and ahead.vx == pytest.approx(j / mass)
        assert ahead.vx - behind.vx == pytest.approx(RESTITUTION_BY_HAND * 10.0)
        assert behind.vy == ahead.vy == 0.0
        # and were pushed apart, to just clear of each other
        gap = ahead.pose[0] - behind.pose[0] - E.CAR_LENGTH
        assert 0.0 < gap < 0.01
        assert E.rectangle_overlap(*behind.pose, *ahead.pose)[0] < 0.0
        # moving apart already while overlapping: pushed apart, no impulse, no damage
        behind, ahead = E.CarState(0.0, 0.0, 0.0, 2.0), E.CarState(4.40, 0.0, 0.0, 5.0)
        damage = np.zeros(2)
        touching, hit = E.collide([behind, ahead], [(0, 1)], set(), damage)
        assert not hit and touching == {(0, 1)} and damage.tolist() == [0.0, 0.0]
        assert (behind.vx, ahead.vx) == (2.0, 5.0)


def test_only_contacts_of_ours_count_as_our_collisions():
    env = compete()
    env.reset(seed=0)
    n, pushing = env.n_opponents, []

    def drivers(*args):        # every opponent brakes, but those in `pushing` (0 = car 1)
        accel, brake = np.zeros(n), np.ones(n)
        accel[pushing], brake[pushing] = 1.0, 0.0
        return np.zeros(n), accel, brake
    env._drivers.act = drivers
    place(env, 0, 40.0, 0.0)               # ours, standing on the start straight
    place(env, 1, 250.0, 0.0, speed=15.0)  # opponent 1 runs into opponent 2, stopped 12 m on
    place(env, 2, 262.0, 0.0)
    for k in range(3, 10):
        place(env, k, 600.0 + 20 * k, 0.0)
    pushing.append(0)
    for _ in range(10):
        info = env.step([0.0, 0.0, 1.0])[4]
    # their contact is theirs: damage to both of them, none to ours, no collision of ours
    assert env._damage[1] > 0 and env._damage[1] == pytest.approx(env._damage[2])
    assert info["collisions"] == 0 and info["damage"] == 0.0
    assert env._damage[3:].tolist() == [0.0] * 7
    # now ours drives into opponent 3, stopped 15 m ahead of it: one collision of ours, charged
    # to ours and to that car alone
    pushing.clear()
    before = env._damage.copy()
    place(env, 0, 585.0, 0.0, speed=12.0)
    place(env, 3, 600.0, 0.0)
    for _ in range(15):
        info = env.step([0.0, 1.0, 0.0])[4]
        if info["collisions"]:
            break
    assert info["collisions"] == 1 and info["damage"] > 0
    assert env._damage[3] - before[3] == pytest.approx(info["damage"])
    np.testing.assert_array_equal(np.delete(env._damage - before, [0, 3]), 0.0)


# --- the scripted drivers ----------------------------------------------------------------------------

@pytest.mark.parametrize("seed, s0, offset", [(0, None, None), (1, None, None),
                                              (1, 190.0, 0.0), (0, 520.0, 0.0), (0, 860.0, 2.5)])
def test_every_opponent_gets_past_ours_stopped(seed, s0, offset):
    # on the grid (5th), at the apex of the 12 m hairpin the field reaches in a pack, on a
    # straight, on a bend: within 75 s every opponent is ahead of ours by race distance
    env = compete()
    _, info = env.reset(seed=seed)
    if s0 is not None:
        place(env, 0, s0, offset)
    for step in range(375):                                # 75 s
        info = env.step([0.0, 0.0, 1.0])[4]
        race = info["race_distances"]
        if np.all(race[1:] > race[0]):
            break
    assert np.all(race[1:] > race[0]), race
    if s0 is None:                      # from the grid they pull out without touching ours
        assert info["distRaced"] == pytest.approx(0.0, abs=0.5)
        assert info["collisions"] == 0 and info["damage"] == 0.0


@pytest.mark.parametrize("s0, offset", [(60.0, 0.0), (1160.0, 2.5)])
def test_opponents_go_round_a_stopped_car_and_lap(s0, offset):
    # ours stands on a straight (on the axis, or left of it); the field comes from the grid,
    # goes round it, laps and goes round it again at speed
    env = compete(opponent_skills=["pro", "novice", "amateur", "semi-pro"])
    env.reset(seed=2)
    place(env, 0, s0, offset)
    passes, behind = np.zeros(4, int), np.ones(4, bool)
    for _ in range(1300):
        info = env.step([0.0, 0.0, 1.0])[4]
        assert info["distFromStart"] == pytest.approx(s0, abs=0.5)
        gap = (info["race_distances"][1:] - info["race_distances"][0]) % env.track.length
        ahead = gap < env.track.length / 2
        passes += behind & ahead
        behind = ~ahead
        if passes.min() >= 2:
            break
    assert passes.min() >= 2 and env._damage.sum() == 0.0
    assert all(80.0 < t < 140.0 for times in env.opponent_lap_times for t in times)


def test_racing_line_takes_the_apexes_and_is_straighter_than_any_nudge():
    track = E.Track.aalborg()
    s, d = E.racing_line(track)
    half = 0.5 * track.width - E.LANE_EDGE_M
    assert np.all(np.abs(d) <= half + 1e-12)
    x, y, h = track.point_at(s)

    def bending(offsets):                    # sum of |P_i-1 - 2 P_i + P_i+1|^2 round the loop
        px, py = x - offsets * np.sin(h), y + offsets * np.cos(h)
        return sum(np.sum((np.roll(p, 1) - 2 * p + np.roll(p, -1)) ** 2) for p in (px, py))
    assert bending(d) < 0.6 * bending(np.zeros_like(d))     # the axis bends twice as much
    rng = np.random.default_rng(0)
    for i in rng.choice(len(d), 40, replace=False):        # no nudge of a point lowers it
        for nudge in (-0.05, 0.05):
            moved = d.copy()
            moved[i] = np.clip(d[i] + nudge, -half, half)
            assert bending(moved) >= bending(d) - 1e-9
    # at the middle of each tight bend (radius under 20 m) it keeps to the inside, the apex
    starts = np.cumsum([0.0] + [sum(lg for lg, _ in seg.pieces()) for seg in track.segments])
    for seg, s0, s1 in zip(track.segments, starts, starts[1:]):
        if seg.kind != "str" and seg.radius < 20.0:
            apex = np.interp(0.5 * (s0 + s1), s, d, period=track.length)
            assert (apex if seg.kind == "lft" else -apex) > 0.5


def test_lanes_run_from_edge_to_edge_through_the_racing_line_and_keep_the_grip_limit():
    track = E.Track.aalborg()
    lanes, _, table = E.speed_profiles(track)
    half = 0.5 * track.width - E.LANE_EDGE_M
    bins = np.arange(lanes.shape[1]) * E.PROFILE_DS
    s, d = E.racing_line(track)
    assert lanes[E.N_LANES // 2] == pytest.approx(np.interp(bins, s, d, period=track.length))
    assert np.all(lanes[0] == -half) and np.all(lanes[-1] == half)
    assert np.all(np.diff(lanes, axis=0) >= 0.0)           # right to left, never crossing
    # the edge lanes keep a constant offset d: where the axis's curvature k is one from 2 m
    # behind a bin to 2 m past its look ahead, the lane's is k / (1 - k d)
    k = track.curvature_at(bins[:, None] + np.arange(-2.0, E.PROFILE_AHEAD_M + 2.0, 0.25))
    steady = np.all(k == k[:, :1], axis=1)
    for lane, d in ((0, -half), (E.N_LANES - 1, half)):
        kappa = np.abs(k[steady, 0] / (1 - k[steady, 0] * d))
        for level, skill in enumerate(E.SKILLS):
            v = table[level, lane, steady]
            grip = skill.grip * 1.6 * (9.81 + E.DOWNFORCE_PER_MASS * v ** 2)
            assert np.all(v ** 2 * kappa <= 1.01 * grip) and v.max() <= skill.top_kmh / 3.6
            # full lock turns the heading at r = v tan(21 deg) / (2.64 (1 + (v / 90)^2)),
            # eased to r / sqrt(1 + (r / 1.3)^2): enough for the curve at the profile's speed
            r = v * math.tan(math.radians(21)) / (2.64 * (1 + (v / 90.0) ** 2))
            assert np.all(v * kappa <= 1.01 * r / np.sqrt(1 + (r / 1.3) ** 2))
    for lane in range(E.N_LANES):      # nor brakes harder than the grip along (within 3%: the
        x, y, _ = track.point_at(bins, lanes[lane])        # profiles take lengths every 2 m)
        step = np.hypot(np.diff(x), np.diff(y))
        for level, skill in enumerate(E.SKILLS):
            v = table[level, lane]
            brake = skill.brake * 2.9 * (9.81 + E.DOWNFORCE_PER_MASS * v[1:] ** 2)
            assert np.all(v[:-1] ** 2 - v[1:] ** 2 <= 2 * step * brake * 1.03)
    assert np.all(np.diff(table.mean(axis=2), axis=0) < 0)  # slower levels slower on each lane


def test_turn_keeping_brake_by_hand():
    # the pedal that locks the front wheels, 1 with the throttle shut and 0.6 at full throttle
    # (linear between), times what the turn leaves of 0.9 (TURN_MARGIN) x 1.3 rad/s (the front
    # tyres' yaw limit): lock (1 - |v kappa| / 1.17), never below 0
    v = np.array([0.0, 20.0, 30.0, 40.0, 60.0, 20.0])
    kappa = np.array([0.05, 0.0, 1 / 60, -1 / 50, 1 / 50, 1 / 30])
    for accel in (0.0, 0.5, 1.0):
        lock = 1.0 - 0.4 * accel
        expected = lock * np.maximum(1 - np.abs(v * kappa) / (0.9 * 1.3), 0.0)
        np.testing.assert_allclose(E.turn_keeping_brake(v, kappa, accel), expected, rtol=1e-12)
    assert E.turn_keeping_brake(60.0, 1 / 50, 0.0) == 0.0     # 1.2 rad/s: no brake at all
    # pedals up, that brake leaves the front tyres 1.3 (1 - brake^2) rad/s: a turn within the
    # margin needs at most 0.9 of it
    cap = E.turn_keeping_brake(v, kappa, 0.0)
    within = np.abs(v * kappa) <= 0.9 * 1.3
    assert within.sum() == 5
    assert np.all(np.abs(v * kappa)[within] <= 0.9 * 1.3 * (1 - cap[within] ** 2) + 1e-12)


@pytest.fixture(scope="module")
def ring():
    """One left-hand circle of 50 m, 10 m wide: every lane bends all the way round."""
    return E.Track([E.Segment("o", "lft", radius=50.0, end_radius=50.0, arc=2 * math.pi)],
                   10.0, "ring")


@pytest.fixture(scope="module")
def long_square():
    """Straights of 600 m joined by right turns of 30 m."""
    arc = E.Segment("c", "rgt", radius=30.0, end_radius=30.0, arc=math.pi / 2)
    return E.Track([E.Segment("s", "str", lg=600.0), arc] * 4, 10.0, name="square")


def one_driver(track, skill, s_driver, v, s_ours):
    """A driver's (steer, accel, brake) on the axis at s_driver, at v along the track, with ours
    stopped on the axis at s_ours; and the lane's offset and curvature where it is."""
    s, d = np.array([s_ours, s_driver]), np.zeros(2)
    drivers = E.ScriptedDrivers(track, [E.SKILLS[E.SKILL_NAMES.index(skill)]], 0.2, s[1:], d[1:])
    x, y, h = track.point_at(s, d)
    rear = np.column_stack([x - 1.42 * np.cos(h), y - 1.42 * np.sin(h), h])
    controls = [c[0] for c in drivers.act(s, d, h, np.array([0.0, v]), np.full(2, 0.97), rear)]
    lane, here = drivers.lane[0], int(s_driver / E.PROFILE_DS)       # its profile bin
    return controls, drivers.lanes[lane, here], drivers.curvature[lane, here]


@pytest.mark.parametrize("skill", ["pro", "amateur", "novice"])
def test_opponents_brake_no_harder_in_a_turn_than_leaves_them_the_turn(skill, ring,
                                                                       long_square):
    # far too fast for a 50 m circle (their profiles: 18-30 m/s), each driver wants its whole
    # brake, and gets the cap for its lane's turn: 1 - |v kappa| / (0.9 x 1.3), throttle shut
    for v in (35.0, 40.0, 45.0, 60.0):
        (_, accel, brake), offset, kappa = one_driver(ring, skill, 100.0, v, 0.0)
        assert kappa == pytest.approx(1 / (50.0 - offset), rel=0.05)   # its lane's bend
        cap = max(1 - abs(v * kappa) / (0.9 * 1.3), 0.0)
        assert accel == 0.0 and brake == pytest.approx(cap, rel=1e-9, abs=1e-12)
        assert brake < (0.5 if v < 60 else 1e-12)      # at 60 m/s: the turn alone is too much
    # on a straight, stopped behind ours, the same driver brakes with all it has
    (_, accel, brake), _, kappa = one_driver(long_square, skill, 300.0, 30.0, 325.0)
    assert kappa == 0.0 and accel == 0.0 and brake == 1.0


# --- gymnasium, options ----------------------------------------------------------------------------

def test_seeded_compete_runs_are_identical():
    def trajectory(seed):
        env = compete()
        obs, _ = env.reset(seed=seed)
        rng, out = np.random.default_rng(7), [obs.tobytes(), env.opponent_skills]
        for _ in range(40):
            obs, r, _, _, info = env.step([rng.uniform(-0.1, 0.1), rng.uniform(0.5, 1), 0.0])
            out.append((obs.tobytes(), r, info["opponent_poses"].tobytes(), info["damage"]))
        return out
    assert trajectory(11) == trajectory(11) and trajectory(11) != trajectory(12)


def test_checker_view_and_options_in_compete_mode():
    env = gym.make("TorcsAalborg-v0", mode="compete")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught if "infinity" not in str(w.message)] == []
    view = viewer.TopDownView(env, render_mode="rgb_array", size=300)
    view.reset(seed=0)
    frame = view.render()
    ours = np.all(frame == viewer.TopDownView.CAR, axis=-1).sum()
    others = np.all(frame == viewer.TopDownView.OTHER_CAR, axis=-1).sum()
    # the whole track in 300 px: the cars, drawn at least 10 px long, overlap on the grid;
    # the 9 opponents, behind ours, still cover more than ours does
    assert ours > 0 and others > ours
    for kwargs, message in (({"opponent_skills": []}, "opponent_skills"),
                            ({"opponent_skills": ["pro"] * 40}, "opponent_skills"),
                            ({"start_position": 11}, "start_position"),
                            ({"opponent_skills": ["pro"], "start_position": 3},
                             "start_position"),
                            ({"opponent_skills": ["ace"] * 9}, "opponent_skills"),
                            ({"grid_jitter_m": -1.0}, "grid_jitter_m")):
        with pytest.raises(ValueError, match=message):
            compete(**kwargs)
