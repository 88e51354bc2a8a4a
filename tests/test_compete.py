"""torcs_env.py's compete mode (paper §4.2: 9 computer-driven cars, ours starts 5th; issue 2 §5, §7)."""
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import torcs_env as E


def compete(**kwargs):
    kwargs.setdefault("no_progress_kmh", 0.0)      # our car may wait on the grid in these tests
    return E.TorcsEnv(mode="compete", **kwargs)


def corners(x, y, yaw):
    """The 4 corners of a car rectangle centred at (x, y), in order around it."""
    c, s = math.cos(yaw), math.sin(yaw)
    hl, hw = E.CAR_LENGTH / 2, E.CAR_WIDTH / 2
    return [(x + c * dx - s * dy, y + s * dx + c * dy)
            for dx, dy in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))]


def _cross(o, a, b):
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def polygons_overlap(p, q):
    """Whether two convex polygons share interior: a proper edge crossing or containment.

    Independent of the environment's separating-axis test: edges are intersected pairwise and
    a vertex of one is tested inside the other.
    """
    def inside(pt, poly):
        signs = [_cross(poly[k], poly[(k + 1) % len(poly)], pt) for k in range(len(poly))]
        return all(s > 1e-9 for s in signs) or all(s < -1e-9 for s in signs)
    for k in range(len(p)):
        a, b = p[k], p[(k + 1) % len(p)]
        for m in range(len(q)):
            c, d = q[m], q[(m + 1) % len(q)]
            d1, d2 = _cross(a, b, c), _cross(a, b, d)
            d3, d4 = _cross(c, d, a), _cross(c, d, b)
            if d1 * d2 < -1e-12 and d3 * d4 < -1e-12:
                return True
    return inside(p[0], q) or inside(q[0], p)


def all_poses(info):
    return [tuple(info["pose"])] + [tuple(p) for p in info["opponent_poses"]]


def assert_no_overlap(info):
    poses = all_poses(info)
    rects = [corners(*p) for p in poses]
    reach = math.hypot(E.CAR_LENGTH, E.CAR_WIDTH)          # farther apart cannot overlap
    for a in range(len(rects)):
        for b in range(a + 1, len(rects)):
            if math.dist(poses[a][:2], poses[b][:2]) < reach:
                assert not polygons_overlap(rects[a], rects[b]), (a, b, poses)


def hold_opponents_still(env):
    """Replace the opponents' drivers by a foot on the brake (a stopped car)."""
    n = env.n_opponents
    env._field["drivers"].act = lambda *args: (np.zeros(n), np.zeros(n), np.ones(n))


def place(env, k, s, offset):
    """Put car k (0 = ours) at rest at arc length s and offset, heading along the track."""
    x, y, heading = env.track.point_at(s, offset)
    env._field["cars"][k].__init__(x, y, heading)


# ---------------------------------------------------------------------------
# Grid, race distance, position
# ---------------------------------------------------------------------------

def test_starts_fifth_with_four_ahead_on_a_torcs_grid():
    env = compete()
    _, info = env.reset(seed=0)
    race = info["race_distances"]
    assert race.shape == (10,) and info["opponent_poses"].shape == (9, 3)
    assert info["racePos"] == 5 and (race[1:] > race[0]).sum() == 4
    assert np.all(race < 0)                                  # all behind the start line
    assert race[0] == pytest.approx(-30.0)                   # TORCS: 10 + 10 * (4 // 2) m
    # two staggered columns, 1/3 and 2/3 across; grid places 5 m apart along the track
    s, offset, _ = env.track.project_many(*np.array(all_poses(info))[:, :2].T)
    assert sorted(np.round(np.sort(-race), 0).tolist()) == [10, 15, 20, 25, 30, 35, 40, 45, 50,
                                                            55]
    # columns 1/3 and 2/3 across the 10 m (+-5/3 m, jittered by up to 0.2 m), the pole on the
    # right, the inside of Aalborg's first turn; ours, in the pole's column, is not jittered
    assert np.all(np.abs(np.abs(offset) - 5 / 3) <= 0.2 + 1e-9)
    assert offset[0] == pytest.approx(-5 / 3) and (offset > 0).sum() == 5
    assert info["collisions"] == 0 and info["damage"] == 0.0
    # in another grid place
    _, info = compete(start_position=1).reset(seed=0)
    assert info["racePos"] == 1 and info["race_distances"][0] == pytest.approx(-10.0)


def test_race_position_follows_race_distance_and_laps_count_for_every_car():
    env = compete(max_laps=1)
    _, info = env.reset(seed=3)
    length = env.track.length
    step = 0
    while True:
        # our car, steered to the axis, braking for the curvature ahead (12 and 8 m/s^2) and
        # for a car seen ahead by the opponents sensor (sectors 16-19: +-20 degrees)
        v = info["speedX"] / 3.6
        ahead = np.arange(0.0, 80.0, 5.0)
        kappa = np.abs(env.track.curvature_at(info["distFromStart"] + ahead))
        target = np.sqrt(12.0 / np.maximum(kappa, 1e-4) + 2 * 8.0 * ahead).min()
        if info["opponents"][16:20].min() < 10.0 + v:
            target = 0.0
        steer = 0.5 * (info["angle"] - 0.5 * info["trackPos"]) / E.STEER_LOCK
        _, _, terminated, truncated, info = env.step(
            [np.clip(steer, -1, 1), np.clip(0.5 * (target - v), 0, 1),
             np.clip(0.3 * (v - target), 0, 1)])
        step += 1
        race = info["race_distances"]
        assert info["racePos"] == 1 + int((race[1:] > race[0]).sum())
        if race[0] >= 0:          # past the line: race distance = laps * L + distFromStart
            assert race[0] == pytest.approx(info["lap"] * length + info["distFromStart"],
                                            abs=1e-6)
        else:
            assert info["distFromStart"] == pytest.approx(race[0] + length, abs=1e-6)
        if terminated or truncated:
            break
    assert info["end_reason"] == "max_laps" and info["lap"] == 1
    assert info["racePos"] > 1                  # the faster opponents went past
    laps = env._field["laps"][1:]
    assert laps.max() >= 1                      # opponents' laps are counted too
    for k, times in enumerate(env.opponent_lap_times):
        assert len(times) == laps[k]
        assert all(80.0 < t < 140.0 for t in times)


# ---------------------------------------------------------------------------
# Opponents sensor
# ---------------------------------------------------------------------------

def scr_opponents(x, y, yaw, others):
    """The SCR server's rule, written out: clockwise angle from the heading, 10-degree bins."""
    out = [200.0] * 36
    for ox, oy in others:
        dist = math.hypot(ox - x, oy - y)
        if not 0.0 < dist < 200.0:
            continue
        car_angle = math.degrees(yaw) - math.degrees(math.atan2(oy - y, ox - x))
        while car_angle >= 180.0:
            car_angle -= 360.0
        while car_angle < -180.0:
            car_angle += 360.0
        k = int((car_angle + 180.0) // 10.0)
        out[k] = min(out[k], dist)
    return np.array(out)


def test_opponents_sensor_sectors_by_hand():
    yaw = math.radians(30.0)
    def at(angle_cw_deg, dist):     # a car at this clockwise angle from our heading
        a = yaw - math.radians(angle_cw_deg)
        return (dist * math.cos(a), dist * math.sin(a))
    cars = [at(5.0, 20.0), at(5.0, 12.0), at(95.0, 30.0), at(-95.0, 40.0), at(179.0, 8.0),
            at(-175.0, 9.0), at(45.0, 250.0)]
    out = E.opponents_sensor(0.0, 0.0, yaw, *np.array(cars).T)
    expected = np.full(36, 200.0)
    expected[18] = 12.0      # [0, 10) degrees to the right: the nearer of the two
    expected[27] = 30.0      # 95 degrees right
    expected[8] = 40.0       # 95 degrees left: [-100, -90)
    expected[35] = 8.0       # 179 degrees: [170, 180)
    expected[0] = 9.0        # -175 degrees: [-180, -170); the car 250 m away is not seen
    np.testing.assert_allclose(out, expected)


def test_opponents_sensor_in_info_matches_the_scr_rule_for_placed_cars():
    env = compete()
    env.reset(seed=1)
    hold_opponents_still(env)
    rng = np.random.default_rng(0)
    place(env, 0, 300.0, 0.0)
    for k in range(1, 10):    # around our car, on and off the track
        place(env, k, 300.0 + rng.uniform(-120, 120), rng.uniform(-4, 4))
    env._pair_gaps()
    _, _, _, _, info = env.step([0.0, 0.0, 1.0])
    others = [p[:2] for p in info["opponent_poses"]]
    expected = scr_opponents(*info["pose"], others)
    np.testing.assert_allclose(info["opponents"], expected, rtol=1e-12)
    assert (expected < 200).sum() >= 5
    assert E.TorcsEnv().reset(seed=0)[1]["opponents"].tolist() == [200.0] * 36   # training


def test_rangefinders_see_cars_only_when_asked():
    for see in (False, True):
        env = compete(opponents_see=see)
        env.reset(seed=0)
        hold_opponents_still(env)
        place(env, 0, 300.0, 0.0)
        place(env, 1, 320.0, 0.0)                          # 20 m ahead on our line
        for k in range(2, 10):
            place(env, k, 600.0 + 20 * k, 0.0)
        env._pair_gaps()
        _, _, _, _, info = env.step([0.0, 0.0, 1.0])
        x, y, yaw = info["pose"]
        edges = env.track.rangefinders(x, y, yaw, env.angles_deg)
        gap = 20.0 - E.CAR_LENGTH / 2                      # to the car's rear bumper
        assert edges[9] > gap + 10                         # the 0-degree ray: the car is nearer
        if see:
            assert info["track"][9] == pytest.approx(gap, abs=0.2)
            assert np.all(info["track"] <= edges)
        else:
            np.testing.assert_array_equal(info["track"], edges)


# ---------------------------------------------------------------------------
# Contact
# ---------------------------------------------------------------------------

def test_contact_costs_speed_and_counts_as_damage_and_one_collision():
    env = compete(damage_penalty=True)
    env.reset(seed=0)
    hold_opponents_still(env)
    place(env, 0, 250.0, 0.0)
    place(env, 1, 320.0, 0.0)                              # a stopped car 70 m ahead, our line
    for k in range(2, 10):
        place(env, k, 800.0 + 20 * k, 0.0)
    env._pair_gaps()
    speeds, info = [], None
    for _ in range(40):
        steer = 0.0 if info is None else 0.5 * (info["angle"] - 0.5 * info["trackPos"])
        _, r, terminated, _, info = env.step([steer, 1.0, 0.0])
        speeds.append(info["speedX"])
        if info["damage"] > 0:
            break
    assert info["damage"] > 0 and info["collisions"] == 1
    assert r == -1.0                                       # the reference's damage penalty
    assert speeds[-1] < speeds[-2] - 15.0                  # the impact took > 15 km/h
    assert env._field["damage"][1] == pytest.approx(info["damage"])   # both cars hit alike
    assert env._field["cars"][1].vx ** 2 + env._field["cars"][1].vy ** 2 > 1.0  # pushed on
    assert_no_overlap(info)


def test_no_two_cars_ever_overlap_when_ours_rams_the_field():
    env = compete()
    _, info = env.reset(seed=5)
    hits = collisions = 0
    for _ in range(300):
        # aim at the nearest car ahead, full throttle: a driver that tries to hit them
        x, y, yaw = info["pose"]
        rel = [(math.hypot(px - x, py - y), math.atan2(py - y, px - x) - yaw)
               for px, py, _ in info["opponent_poses"]]
        ahead = [(d, math.remainder(a, 2 * math.pi)) for d, a in rel
                 if abs(math.remainder(a, 2 * math.pi)) < 1.2]
        if ahead and info["trackPos"] ** 2 < 0.5:
            aim = min(ahead)[1]
        else:
            aim = info["angle"] - 0.5 * info["trackPos"]   # back to the track
        _, _, terminated, truncated, info = env.step([np.clip(2 * aim / E.STEER_LOCK, -1, 1),
                                                      1.0, 0.0])
        hits += info["collisions"] > collisions
        collisions = info["collisions"]
        assert_no_overlap(info)
        if terminated or truncated:                 # off the track: again from the grid
            _, info = env.reset()
    assert hits > 0 and env._field["damage"].sum() > 0     # the check was exercised


def test_opponents_go_round_a_stopped_car_and_complete_laps():
    # ours stands still in the middle of the first straight; the field comes from the grid,
    # goes round it, laps, and goes round it again at full speed
    env = compete(n_opponents=4, opponent_skills=["pro", "novice", "amateur", "semi-pro"])
    env.reset(seed=2)
    place(env, 0, 60.0, 0.0)
    env._pair_gaps()
    passes = np.zeros(4, int)
    behind = np.ones(4, bool)
    for _ in range(1200):
        _, _, terminated, truncated, info = env.step([0.0, 0.0, 1.0])
        assert not terminated
        assert info["distFromStart"] == pytest.approx(60.0, abs=0.5)    # it did stand still
        ahead = (info["race_distances"][1:] - info["race_distances"][0]) % env.track.length \
            < env.track.length / 2
        passes += behind & ahead
        behind = ~ahead
        if passes.min() >= 2:
            break
    assert passes.min() >= 2                              # each went by twice
    assert info["collisions"] == 0 and info["damage"] == 0.0
    assert env._field["damage"].sum() == 0.0              # nobody hit anybody
    laps = env.opponent_lap_times
    assert min(map(len, laps)) >= 1                       # scripted opponents complete laps
    assert all(80.0 < t < 140.0 for times in laps for t in times)


# ---------------------------------------------------------------------------
# Gymnasium: determinism, checker, rendering, options
# ---------------------------------------------------------------------------

def test_seeded_compete_runs_are_bit_identical():
    def trajectory(seed):
        env = compete()
        obs, info = env.reset(seed=seed)
        rng = np.random.default_rng(7)
        out = [obs.tobytes(), env.opponent_skills]
        for _ in range(60):
            obs, r, _, _, info = env.step([rng.uniform(-0.1, 0.1), rng.uniform(0.5, 1), 0.0])
            out.append((obs.tobytes(), r, info["opponent_poses"].tobytes(),
                        info["race_distances"].tobytes(), info["damage"]))
        return out
    assert trajectory(11) == trajectory(11)
    assert trajectory(11) != trajectory(12)


def test_gymnasium_env_checker_in_compete_mode():
    env = gym.make("TorcsAalborg-v0", mode="compete", render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    serious = [str(w.message) for w in caught if "infinity" not in str(w.message)]
    assert serious == []


def test_rgb_array_shows_the_opponents():
    env = compete(render_mode="rgb_array", render_view="car", render_size=300)
    env.reset(seed=0)
    env.step([0.0, 0.5, 0.0])
    frame = env.render()
    ours = np.all(frame == E.TopDownRenderer.CAR, axis=-1).sum()
    others = np.all(frame == E.TopDownRenderer.OTHER_CAR, axis=-1).sum()
    assert ours > 0 and others > 3 * ours        # several opponents near us on the grid


def test_compete_options_are_checked():
    for kwargs, message in (({"n_opponents": 0}, "n_opponents"),
                            ({"start_position": 11}, "start_position"),
                            ({"opponent_skills": ["pro"]}, "opponent_skills"),
                            ({"opponent_skills": ["ace"] * 9}, "opponent_skills"),
                            ({"grid_jitter_m": -1.0}, "grid_jitter_m")):
        with pytest.raises(ValueError, match=message):
            compete(**kwargs)
    with pytest.raises(ValueError, match="compete-mode options"):
        E.TorcsEnv(n_opponents=3)


def test_speed_profiles_respect_the_grip_limit():
    lanes, table = E._skill_profiles(E._aalborg())
    track = E._aalborg()
    s = np.arange(table.shape[-1]) * E.PROFILE_DS
    kappa = np.abs(track.curvature_at(s))
    for k, skill in enumerate(E.SKILLS):
        v = table[k, E.N_LANES // 2]                      # the axis
        lateral = v ** 2 * kappa
        limit = skill.grip * E.TYRE_MU * (E.G + E.DOWNFORCE_PER_MASS * v ** 2)
        assert np.all(lateral <= limit * (1 + 1e-9))
        assert v.max() <= skill.top_kmh / 3.6 + 1e-9
        # braking never asks more than the skill's share of the grip
        dv2 = v[:-1] ** 2 - v[1:] ** 2
        assert np.all(dv2 <= 2 * E.PROFILE_DS * skill.brake * E.TYRE_MU
                      * (E.G + E.DOWNFORCE_PER_MASS * v[1:] ** 2) + 1e-9)
    assert np.all(np.diff(table[:, E.N_LANES // 2].mean(axis=1)) < 0)    # slower levels, slower
