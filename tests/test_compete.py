"""torcs_env.py's compete mode (paper §4.2: 9 computer-driven cars, ours 5th): the grid, race
positions, the opponents sensor, contact, the scripted drivers."""
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import torcs_env as E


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
    assert sorted(env.opponent_skills) == sorted(E.default_field(9))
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


def test_opponents_sensor_in_info_and_rangefinders_see_cars_only_when_asked():
    for see in (False, True):
        env = compete(opponents_see=see)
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
        assert info["opponents"][int(clockwise // 10)] == pytest.approx(math.hypot(ox - x,
                                                                                   oy - y))
        assert info["opponents"][18] == pytest.approx(math.hypot(20.0, 0.5), abs=1e-3)  # [0, 10)
        edges = env.track.rangefinders(x, y, yaw, env.angles_deg)
        if see:                              # the 0-degree ray stops at the car's rear bumper
            assert info["track"][9] == pytest.approx(20.0 - E.CAR_LENGTH / 2, abs=0.05)
            assert np.all(info["track"] <= edges) and edges[9] > 30.0
        else:
            np.testing.assert_array_equal(info["track"], edges)
    assert E.TorcsEnv().reset(seed=0)[1]["opponents"].tolist() == [200.0] * 36


def test_observe_opponents_appends_the_36_sectors_over_200_to_the_29_values():
    plain, seeing = E.TorcsEnv(), E.TorcsEnv(observe_opponents=True)
    assert seeing.observation_space.shape == (65,)
    for options in (None, {"start_s": 900.0, "start_speed_kmh": 90.0}):   # alone: no car, 1.0
        a, b = plain.reset(seed=3, options=options)[0], seeing.reset(seed=3, options=options)[0]
        for _ in range(5):
            np.testing.assert_array_equal(b[:29], a)
            assert b.dtype == np.float32 and np.all(b[29:] == 1.0)
            assert seeing.observation_space.contains(b)
            a, b = plain.step([0.1, 0.5, 0.0])[0], seeing.step([0.1, 0.5, 0.0])[0]
    env = compete(observe_opponents=True)
    env.reset(seed=1)
    hold_still(env)
    place(env, 0, 40.0, 0.0)
    place(env, 1, 60.0, -0.5)                  # 20 m ahead, 1.4 deg right: sector [0, 10)
    place(env, 2, 30.0, 3.0)                   # behind-left: sector [-180 + 10 k, -170 + 10 k)
    for k in range(3, 10):
        place(env, k, 600.0 + 20 * k, 0.0)
    obs, _, _, _, info = env.step([0.0, 0.0, 1.0])
    assert np.array_equal(obs[29:], (info["opponents"] / 200.0).astype(np.float32))
    x, y, yaw = info["pose"]
    ox, oy = info["opponent_poses"][1, :2]
    k = int(((math.degrees(yaw - math.atan2(oy - y, ox - x)) + 180.0) % 360.0) // 10)
    assert 0 <= k < 9                                          # behind, on our left
    assert obs[29 + k] == pytest.approx(math.hypot(ox - x, oy - y) / 200.0, rel=1e-6)
    assert obs[29 + 18] == pytest.approx(math.hypot(20.0, 0.5) / 200.0, abs=1e-5)
    assert np.sum(obs[29:] < 1.0) == 2 and env.observation_space.contains(obs)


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
    assert sorted(rolling.opponent_skills) == sorted(E.default_field(9))


def test_the_contact_cost_charges_the_steps_damage_in_the_reward():
    env = compete(reward_kwargs={"eta": 0.05})
    env.reset(seed=0)
    hold_still(env)
    place(env, 0, 40.0, 0.0, speed=15.0)
    place(env, 1, 52.0, 0.0)                    # a stopped car 12 m ahead: we hit it
    for _ in range(20):
        before = env._damage[0]
        _, r, _, _, info = env.step([0.0, 1.0, 0.0])
        rise = info["damage"] - before
        terms = info["reward_terms"]
        assert terms["contact"] == pytest.approx(-0.05 * rise)
        assert r == pytest.approx(sum(terms.values()))
        if rise > 0:
            break
    assert rise > 0 and terms["contact"] < 0


def test_gap_ahead_is_the_bumper_gap_to_the_nearest_car_in_our_path():
    yaw = 0.7                                  # heading; cars placed in our frame, then rotated
    def gap(*cars):
        along, left = np.array(cars, float).reshape(-1, 2).T
        xs = along * math.cos(yaw) - left * math.sin(yaw)
        ys = along * math.sin(yaw) + left * math.cos(yaw)
        return E.gap_ahead(E.opponents_sensor(0.0, 0.0, yaw, xs, ys))
    assert gap() == math.inf
    assert gap((20.0, 0.0)) == pytest.approx(20.0 - E.CAR_LENGTH)       # dead ahead
    assert gap((20.0, -1.0)) == pytest.approx(math.hypot(20, 1) - E.CAR_LENGTH)   # right
    assert gap((20.0, 2.0)) == pytest.approx(math.hypot(20, 2) - E.CAR_LENGTH)    # left
    assert gap((30.0, 6.0)) == math.inf        # a lane over: passing it touches nothing
    # in the 10-20 degree sector: in our path if, at 10 degrees, within 1.94 + 0.5 m of our axis
    sin10 = math.sin(math.radians(10))
    assert math.hypot(13, 3) * sin10 < 2.44 < math.hypot(14.5, 3.9) * sin10
    assert gap((13.0, 3.0)) < math.inf and gap((14.5, 3.9)) == math.inf
    assert gap((-10.0, 0.0)) == math.inf       # behind
    assert gap((0.5, 2.2)) == math.inf         # alongside, not ahead
    assert gap((40.0, 0.0), (12.0, 1.0)) == pytest.approx(math.hypot(12, 1) - E.CAR_LENGTH)
    assert gap((3.0, 0.0)) == 0.0              # overlapping: no negative gap


def test_the_headway_cost_charges_closing_in_on_the_car_ahead():
    env = compete(reward_kwargs={"zeta": 1.0})
    env.reset(seed=0)
    hold_still(env)
    place(env, 0, 40.0, 0.0, speed=20.0)
    place(env, 1, 70.0, 0.0)                    # a stopped car 30 m ahead
    costs = []
    for _ in range(5):
        _, r, _, _, info = env.step([0.0, 1.0, 0.0])
        ahead = math.hypot(*np.subtract(info["opponent_poses"][0, :2], info["pose"][:2]))
        vx = info["speedX"] / 3.6
        costs.append(-info["reward_terms"]["headway"])
        assert costs[-1] == pytest.approx(max(0.0, vx - (ahead - E.CAR_LENGTH) / 0.5), abs=1e-6)
        assert r == pytest.approx(sum(info["reward_terms"].values()))
    assert costs[0] < costs[-1] and costs[-1] > 0


def test_end_on_contact_terminates_at_our_first_collision_only():
    ends = []
    for end_on_contact in (False, True):
        env = compete(end_on_contact=end_on_contact)
        env.reset(seed=0)
        hold_still(env)
        place(env, 0, 40.0, 0.0, speed=15.0)
        place(env, 1, 52.0, 0.0)                # a stopped car 12 m ahead: we hit it
        for _ in range(20):
            _, _, terminated, truncated, info = env.step([0.0, 1.0, 0.0])
            if info["collisions"] or terminated or truncated:
                break
        ends.append((info["collisions"] > 0, terminated, info.get("end_reason")))
    assert ends == [(True, False, None), (True, True, "collision")]


# --- contact ---------------------------------------------------------------------------------------

def test_contact_pushes_apart_damages_both_and_counts_one_collision():
    env = compete(damage_penalty=True)
    env.reset(seed=0)
    hold_still(env)
    place(env, 0, 250.0, 0.0, speed=20.0)
    place(env, 1, 262.0, 0.0)                              # a stopped car 12 m ahead
    for k in range(2, 10):
        place(env, k, 800.0 + 20 * k, 0.0)
    speeds = [72.0]
    for _ in range(15):                                    # full throttle into it
        _, r, _, _, info = env.step([0.0, 1.0, 0.0])
        speeds.append(info["speedX"])
        if info["damage"] > 0:
            break
    assert info["collisions"] == 1 and r == -1.0           # the reference's damage penalty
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
        assert info["collisions"] == 0 and env._damage.sum() == 0.0


@pytest.mark.parametrize("s0, offset", [(60.0, 0.0), (1160.0, 2.5)])
def test_opponents_go_round_a_stopped_car_and_lap(s0, offset):
    # ours stands on a straight (on the axis, or left of it); the field comes from the grid,
    # goes round it, laps and goes round it again at speed
    env = compete(n_opponents=4, opponent_skills=["pro", "novice", "amateur", "semi-pro"])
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


def test_checker_rendering_and_options_in_compete_mode():
    env = gym.make("TorcsAalborg-v0", mode="compete", render_mode="rgb_array",
                   render_view="car", render_size=300)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught if "infinity" not in str(w.message)] == []
    env.reset(seed=0)
    frame = env.render()
    ours = np.all(frame == E.TopDownRenderer.CAR, axis=-1).sum()
    others = np.all(frame == E.TopDownRenderer.OTHER_CAR, axis=-1).sum()
    assert ours > 0 and others > 3 * ours                  # grid neighbours in view
    for kwargs, message in (({"n_opponents": 0}, "n_opponents"),
                            ({"start_position": 11}, "start_position"),
                            ({"opponent_skills": ["pro"]}, "opponent_skills"),
                            ({"opponent_skills": ["ace"] * 9}, "opponent_skills"),
                            ({"grid_jitter_m": -1.0}, "grid_jitter_m")):
        with pytest.raises(ValueError, match=message):
            compete(**kwargs)
