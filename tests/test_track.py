"""torcs_env.py's track: TORCS's segment tables and files, the geometry, project / point_at and
the rangefinders (paper §3.3, §4.2). Expected values are worked out here by hand."""
import math
import re
import sys
from pathlib import Path

import numpy as np
import pytest

import torcs_env as E
from torcs_env import AALBORG_SEGMENTS, Segment, Track

TRACKS = Path(__file__).resolve().parents[2] / "shared" / "torcs-tracks"
TRACK_FILES = sorted(p for p in TRACKS.glob("*.xml") if not p.name.startswith("car1"))
REFERENCE_FAN = [-45, -19, -12, -7, -4, -2.5, -1.7, -1, -0.5, 0, 0.5, 1, 1.7, 2.5, 4, 7, 12, 19, 45]
SCR_FAN = list(range(-90, 91, 10))


def needs_tracks():
    if not TRACK_FILES:
        pytest.skip("../shared/torcs-tracks is not here (a user's clone has none)")


@pytest.fixture(scope="module")
def aalborg():
    return Track.aalborg()


def signed_area(poly):
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def write_track(tmp_path, segments_xml, main='<attnum name="width" unit="m" val="12"/>',
                doctype="", name="test.xml", header=""):
    path = tmp_path / name
    path.write_text(f"""<?xml version="1.0" encoding="UTF-8"?>
{doctype}
<params name="test" type="param" mode="mw">
  <section name="Header"><attstr name="name" val="Test loop"/>{header}</section>
  <section name="Main Track">
    {main}
    <section name="Track Segments">
{segments_xml}
    </section>
  </section>
</params>
""")
    return path


def square_xml(side="100", side_unit="m", radius="20", radius_unit="m", arc="90",
               arc_unit="deg", first_side=None, kind="rgt"):
    """Four straights joined by four 90-degree arcs: a rounded square."""
    rows = []
    for k in range(4):
        lg = first_side if (k == 0 and first_side is not None) else side
        rows.append(f'<section name="s{k}"><attstr name="type" val="str"/>'
                    f'<attnum name="lg" unit="{side_unit}" val="{lg}"/></section>')
        rows.append(f'<section name="c{k}"><attstr name="type" val="{kind}"/>'
                    f'<attnum name="radius" unit="{radius_unit}" val="{radius}"/>'
                    f'<attnum name="arc" unit="{arc_unit}" val="{arc}"/></section>')
    return "\n".join(rows)


@pytest.fixture(scope="module")
def square(tmp_path_factory):
    """The rounded square: straight s0 from (0, 0) to (100, 0) heading +x, 12 m wide, then a
    right turn of radius 20 about (100, -20) (edges: left, outer, radius 26; right, 14)."""
    return Track.from_torcs_xml(write_track(tmp_path_factory.mktemp("sq"), square_xml()))


# --- Aalborg and the shipped tracks -----------------------------------------------------------

def test_aalborg_from_its_segment_table(aalborg):
    segs = aalborg.segments
    kinds = [s.kind for s in segs]
    assert len(segs) == 48 and kinds.count("str") == 23
    assert kinds.count("rgt") == 16 and kinds.count("lft") == 9
    by_hand = sum(s.lg if s.kind == "str" else s.radius * s.arc for s in segs)
    assert by_hand == pytest.approx(2587.55, abs=0.005)
    assert aalborg.length == pytest.approx(by_hand, rel=1e-12)
    assert aalborg.width == 10.0 and min(s.radius for s in segs if s.kind != "str") == 12.192
    turn = sum(s.arc * (1 if s.kind == "lft" else -1) for s in segs if s.kind != "str")
    assert turn == pytest.approx(-2 * math.pi)                 # one clockwise turn
    assert aalborg.closure_gap_m < 0.002                       # the table closes by itself
    assert signed_area(aalborg.centerline) < 0                 # clockwise
    # the polyline is as long as the track (chords of at most 2 degrees lose < 0.01%)
    chords = np.hypot(*(np.roll(aalborg.centerline, -1, axis=0) - aalborg.centerline).T)
    assert chords.sum() == pytest.approx(aalborg.length, rel=1e-4)
    for edge in (aalborg.left, aalborg.right):
        assert np.allclose(np.hypot(*(edge - aalborg.centerline).T), 5.0)


def test_embedded_table_equals_aalborg_xml():
    needs_tracks()
    parsed = Track.from_torcs_xml(TRACKS / "aalborg.xml")
    assert parsed.segments == AALBORG_SEGMENTS and parsed.width == 10.0
    assert parsed.name == "Aalborg"
    assert np.array_equal(parsed.centerline, Track.aalborg().centerline)


@pytest.mark.parametrize("name", [p.name for p in TRACK_FILES] or ["none"])
def test_every_shipped_track_loads_and_closes(name):
    needs_tracks()
    path = TRACKS / name
    text = path.read_text(errors="replace")
    track = Track.from_torcs_xml(path)
    # TORCS builds spirals in constant-radius steps: with that model every shipped loop closes
    # by itself to a few decimetres (a radius varying smoothly misses by up to 23 m)
    assert track.closure_gap_m < 0.3
    main = text[text.index('name="Main Track"'):]
    width = re.search(r'name="width"[^>]*val="([\d.]+)"', main[:main.index("<section")])
    assert track.width == float(width.group(1))
    chords = np.hypot(*(np.roll(track.centerline, -1, axis=0) - track.centerline).T)
    assert chords.sum() == pytest.approx(track.length, rel=2e-3)
    assert np.allclose(np.hypot(*(track.left - track.centerline).T), track.width / 2)
    version = re.search(r'name="version"\s+val="(\d)"', text).group(1)
    lists = {"3": '"segments"', "4": '"Track Segments"'}
    assert lists[version] in text                              # wheel-1 is version 3


def test_spring_loads_and_steps_fast():
    needs_tracks()
    import time
    t0 = time.perf_counter()
    env = E.TorcsEnv(track=TRACKS / "spring.xml")
    _, info = env.reset(seed=0)
    for _ in range(20):
        _, _, terminated, _, info = env.step([0.5 * (info["angle"] - 0.5 * info["trackPos"]),
                                              0.5, 0.0])
    assert env.track.length > 22000 and not terminated
    assert time.perf_counter() - t0 < 5.0


# --- the XML reader, on files written here ----------------------------------------------------

def test_rounded_square_geometry(square):
    assert square.name == "Test loop" and square.width == 12.0
    assert square.length == pytest.approx(400 + 40 * math.pi)
    assert square.closure_gap_m < 1e-9
    lo, hi = square.centerline.min(axis=0), square.centerline.max(axis=0)
    assert np.allclose(lo, [-20, -140], atol=1e-9) and np.allclose(hi, [120, 0], atol=1e-9)
    assert square.point_at(50.0, 5.0) == pytest.approx((50.0, 5.0, 0.0))
    x, y, h = square.point_at(100 + 5 * math.pi)               # half-way round the first arc
    # between vertices the point is on the chord, inside the arc by at most the sagitta
    true = (100 + 20 * math.sin(math.pi / 4), -20 + 20 * math.cos(math.pi / 4))
    assert math.dist((x, y), true) < 20 * (1 - math.cos(math.radians(1))) + 1e-9
    assert h == pytest.approx(-math.pi / 4)
    assert square.curvature_at(50.0) == 0.0
    assert square.curvature_at(100 + 5 * math.pi) == pytest.approx(-1 / 20)


def test_units_are_converted(tmp_path):
    metres = Track.from_torcs_xml(write_track(tmp_path, square_xml(), name="m.xml"))
    other = Track.from_torcs_xml(write_track(
        tmp_path, square_xml(side=str(100 / 0.304801), side_unit="ft", radius="0.02",
                             radius_unit="km", arc=str(math.pi / 2), arc_unit="rad"),
        main='<attnum name="width" unit="ft" val="39.370"/>', name="ft.xml"))
    assert np.allclose(other.centerline, metres.centerline, atol=1e-6)
    assert other.width == pytest.approx(39.370 * 0.304801)
    bare = square_xml(arc=str(math.pi / 2), arc_unit="rad").replace(' unit="rad"', "")
    assert Track.from_torcs_xml(write_track(tmp_path, bare, name="bare.xml")).length == \
        pytest.approx(metres.length)                           # no unit: SI, radians
    no_width = write_track(tmp_path, square_xml(), main="", name="nowidth.xml")
    assert Track.from_torcs_xml(no_width).width == 15.0        # TORCS's default


SPIRAL = Path(__file__).resolve().parent / "tracks" / "spiral.xml"     # shipped with the tests


def arcs_by_hand(radius, end_radius, arc_deg, steps):
    """TORCS's steps of a left spiral, as (length, radius): radii evenly from radius to
    end_radius, all as long, turning arc together; one step: an arc at the start radius as
    long as the mean radius times the arc."""
    arc = math.radians(arc_deg)
    if steps == 1:
        return [(0.5 * (radius + end_radius) * arc, radius)]
    radii = [radius + k * (end_radius - radius) / (steps - 1) for k in range(steps)]
    length = arc / sum(1.0 / r for r in radii)
    return [(length, r) for r in radii]


def test_spirals_are_torcs_constant_radius_steps():
    track = Track.from_torcs_xml(SPIRAL)
    # a1: "profil steps" 4; a2: 10 m steps, int(30 x pi / 3 / 10) + 1 = 4; a3: one step
    assert [s.steps for s in track.segments] == [1, 4, 4, 1] * 2
    half = ([(100.0, math.inf)] + arcs_by_hand(20.0, 40.0, 90.0, 4)
            + arcs_by_hand(40.0, 20.0, 60.0, 4) + arcs_by_hand(30.0, 60.0, 20.0, 1))
    pieces = half * 2
    assert track.length == pytest.approx(sum(lg for lg, _ in pieces), rel=1e-12)
    assert track.length == pytest.approx(2 * (100 + 4 * arcs_by_hand(20, 40, 90, 4)[0][0]
                                              + 4 * arcs_by_hand(40, 20, 60, 4)[0][0]
                                              + 45 * math.radians(20)), rel=1e-12)
    # each step an arc: the centreline, integrated arc by arc from (0, 0) heading +x, passes
    # through the ends of the steps with the heading they leave; a3 turns 30 degrees, not 20
    x = y = heading = s = 0.0
    ends = {}
    for k, (lg, r) in enumerate(pieces):
        turn = lg / r
        if r == math.inf:
            x, y = x + lg * math.cos(heading), y + lg * math.sin(heading)
        else:                                  # about the centre r to the left
            x += r * (math.sin(heading + turn) - math.sin(heading))
            y -= r * (math.cos(heading + turn) - math.cos(heading))
        heading, s = heading + turn, s + lg
        ends[k] = heading
        if s < track.length - 1e-9:
            px, py, ph = track.point_at(s)
            assert (px, py) == pytest.approx((x, y), abs=1e-6), k
            assert math.cos(ph - heading) == pytest.approx(1.0, abs=1e-12), k
        mid = s - 0.5 * lg
        assert track.curvature_at(mid) == pytest.approx(0.0 if r == math.inf else 1.0 / r), k
    # a1 turns exactly its 90 degrees, a1 + a2 exactly 150, the half 180, the loop 360
    assert math.degrees(ends[4]) == pytest.approx(90.0)
    assert math.degrees(ends[8]) == pytest.approx(150.0)
    assert math.degrees(ends[9]) == pytest.approx(180.0)
    assert math.degrees(heading) == pytest.approx(360.0)
    assert (x, y) == pytest.approx((0.0, 0.0), abs=1e-9)
    assert track.closure_gap_m < 1e-6
    # the same rule from the segment itself, and a car drives the loop
    one = Segment("x", "lft", radius=20.0, end_radius=40.0, arc=math.pi / 2, steps=1)
    assert one.pieces() == [(pytest.approx(30 * math.pi / 2), 1 / 20)]
    four = Segment("x", "rgt", radius=20.0, end_radius=40.0, arc=math.pi / 2, steps=4)
    assert four.pieces() == [(pytest.approx(lg), pytest.approx(-1 / r))
                             for lg, r in arcs_by_hand(20.0, 40.0, 90.0, 4)]
    env = E.TorcsEnv(track=SPIRAL)
    _, info = env.reset(seed=0)
    for _ in range(10):
        _, _, terminated, _, info = env.step([0.5 * (info["angle"] - 0.5 * info["trackPos"]),
                                              0.4, 0.0])
    assert not terminated and info["distRaced"] > 3.0


@pytest.mark.parametrize("body, message", [
    (square_xml(kind="zig"), r"segment 'c0'.*unknown segment type 'zig'"),
    (square_xml(side="ten"), r"segment 's0'.*'lg' has non-numeric value 'ten'"),
    (square_xml(radius="nan"), r"segment 'c0'.*'radius' is not finite"),
    (square_xml(side_unit="furlong"), r"segment 's0'.*unknown unit.*'furlong'"),
    (square_xml(side="-5"), r"segment 's0'.*must be > 0"),
    (square_xml(radius="-20"), r"segment 'c0'.*must be > 0"),
    (square_xml(first_side="150"), r"does not close.*50\.00 m"),
    (square_xml(radius="4"), r"edges fold"),
    (square_xml().replace('<attnum name="lg" unit="m" val="100"/>', "", 1), r"'s0'.*missing.*'lg'"),
])
def test_malformed_files_give_clear_errors(tmp_path, body, message):
    path = write_track(tmp_path, body)
    with pytest.raises(ValueError, match=message) as err:
        Track.from_torcs_xml(path)
    assert str(path) in str(err.value)


def test_missing_sections_and_bad_xml_give_clear_errors(tmp_path):
    cases = {"nomain.xml": ('<params name="x"><section name="Header"/></params>',
                            r"no 'Main Track' section"),
             "noseg.xml": ('<params name="x"><section name="Main Track"><attnum name="width" '
                           'val="10"/></section></params>', r"no 'Track Segments' section"),
             "broken.xml": ('<params name="x"><section name="Main Track">', r"not a well-formed"),
             "v2.xml": ('<params><section name="Header"><attnum name="version" val="2"/>'
                        '</section></params>', r"version 2 is not supported")}
    for name, (text, message) in cases.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(ValueError, match=f"{name}.*{message}"):
            Track.from_torcs_xml(tmp_path / name)
    # version 3 reads "Main Track/segments"
    v3 = write_track(tmp_path, square_xml(), name="v3.xml",
                     header='<attnum name="version" val="3"/>')
    v3.write_text(v3.read_text().replace('"Track Segments"', '"segments"'))
    assert Track.from_torcs_xml(v3).length == pytest.approx(400 + 40 * math.pi)


def test_reading_a_track_opens_no_other_file(tmp_path):
    secret = tmp_path / "secret.xml"
    secret.write_text('<section name="evil"><attstr name="type" val="str"/>'
                      '<attnum name="lg" val="1000"/></section>')
    doctype = (f'<!DOCTYPE params SYSTEM "{tmp_path / "params.dtd"}" [\n'
               f'<!ENTITY evil SYSTEM "{secret}">\n'
               '<!ENTITY default-surfaces SYSTEM "../../../data/tracks/surfaces.xml">\n]>')
    path = write_track(tmp_path, "&evil;\n" + square_xml() + "\n&default-surfaces;",
                       doctype=doctype)
    opened, recording = [], [True]
    sys.addaudithook(lambda event, args: opened.append(str(args[0]))
                     if recording[0] and event == "open" else None)
    try:
        track = Track.from_torcs_xml(path)
    finally:
        recording[0] = False
    assert [f for f in opened if "secret" in f or "dtd" in f or "surfaces" in f] == []
    assert [s.name for s in track.segments][:2] == ["s0", "c0"]    # &evil; was not read
    assert track.length == pytest.approx(400 + 40 * math.pi)


# --- where a point is ----------------------------------------------------------------------------

def test_project_inverts_point_at(aalborg):
    rng = np.random.default_rng(1)
    s, d = rng.uniform(0, aalborg.length, 300), rng.uniform(-5, 5, 300)
    x, y, h = aalborg.point_at(s, d)
    s2, d2, h2 = aalborg.project(x, y)
    assert np.allclose((s2 - s + aalborg.length / 2) % aalborg.length - aalborg.length / 2, 0,
                       atol=1e-6)
    assert np.allclose(d2, d, atol=1e-6) and np.allclose(np.cos(h2 - h), 1.0)
    assert aalborg.point_at(float(s[3]), float(d[3])) == pytest.approx((x[3], y[3], h[3]))
    assert isinstance(aalborg.project(float(x[0]), float(y[0]))[0], float)
    # walking from the previous step's piece along a driven path (two laps, up to 1 m off the
    # track either side) finds the same places
    path_s = np.linspace(0, 2 * aalborg.length, 2000)
    px, py, _ = aalborg.point_at(path_s, 6.0 * np.sin(path_s / 40))
    piece = None
    for k in range(len(path_s)):
        piece, s_k, d_k, _ = aalborg.locate(px[k:k + 1], py[k:k + 1], piece)
        assert s_k[0] == pytest.approx(path_s[k] % aalborg.length, abs=1e-6)
        assert d_k[0] == pytest.approx(6.0 * math.sin(path_s[k] / 40), abs=1e-6)


def test_offsets_are_positive_to_the_left_and_exact_on_the_edges(aalborg, square):
    s = np.linspace(0, aalborg.length, 50, endpoint=False)
    x, y, h = aalborg.point_at(s, 2.0)
    cx, cy, _ = aalborg.point_at(s)
    assert np.all(np.cos(h) * (y - cy) - np.sin(h) * (x - cx) > 0)   # left of the heading
    for edge, side in ((aalborg.left, 5.0), (aalborg.right, -5.0)):
        assert np.allclose(aalborg.project(edge[::37, 0], edge[::37, 1])[1], side)
    # 40 m off the straight still answers; NaN does not
    assert square.project(60.0, 40.0) == pytest.approx((60.0, 40.0, 0.0), abs=1e-9)
    with pytest.raises(ValueError, match="finite"):
        aalborg.project(float("nan"), 0.0)


# --- rangefinders ----------------------------------------------------------------------------------

def brute_force_rays(track, x, y, yaw, angles_deg, max_range=200.0):
    """Every ray against every edge segment; SCR's angles run clockwise from the heading."""
    a = np.concatenate((track.left, track.right))
    e = np.concatenate((np.roll(track.left, -1, axis=0), np.roll(track.right, -1, axis=0))) - a
    th = yaw - np.radians(angles_deg)[:, None]
    dx, dy = np.cos(th), np.sin(th)
    wx, wy = a[:, 0] - x, a[:, 1] - y
    det = e[:, 0] * dy - dx * e[:, 1]                    # [d, -e] [r, u]^T = a - p
    with np.errstate(divide="ignore", invalid="ignore"):
        r = (e[:, 0] * wy - wx * e[:, 1]) / det
        u = (dx * wy - dy * wx) / det
    hit = (det != 0) & (r >= 0) & (u >= 0) & (u <= 1) & (r <= max_range)
    return np.where(hit, r, max_range).min(axis=1)


@pytest.mark.parametrize("fan", [REFERENCE_FAN, SCR_FAN, list(np.linspace(-180, 180, 19))])
def test_rangefinders_equal_brute_force_from_any_pose(aalborg, fan):
    rng = np.random.default_rng(7)
    for _ in range(120):
        x, y, h = aalborg.point_at(rng.uniform(0, aalborg.length), rng.uniform(-9, 9))
        yaw = h + rng.normal(0, 0.4) if rng.random() < 0.7 else rng.uniform(-math.pi, math.pi)
        for max_range in (200.0, 30.0):
            assert np.allclose(aalborg.rangefinders(x, y, yaw, fan, max_range),
                               brute_force_rays(aalborg, x, y, yaw, fan, max_range), atol=1e-7)


def test_rangefinders_by_hand_off_the_axis(square):
    # on the straight, 3 m left of the axis (trackPos 0.5), heading along it: 3 m to the left
    # edge, 9 m to the right one
    r = square.rangefinders(50.0, 3.0, 0.0, REFERENCE_FAN)
    s45, s19 = math.sin(math.radians(45)), math.sin(math.radians(19))
    assert r[0] == pytest.approx(3 / s45) and r[18] == pytest.approx(9 / s45)   # 45 left, right
    assert r[1] == pytest.approx(3 / s19) and r[17] == pytest.approx(9 / s19)
    # straight ahead the ray leaves the straight at x = 100 and meets the outer edge of the
    # right turn, radius 26 about (100, -20), at x = 100 + sqrt(26^2 - 23^2) (the chords lie
    # inside the circle by at most its sagitta, ~1 cm along this ray)
    assert r[9] == pytest.approx(50 + math.sqrt(26 ** 2 - 23 ** 2), abs=0.02)
    assert square.rangefinders(50.0, 3.0, 0.0, [0.0], max_range=20.0)[0] == 20.0
    # yawed 5 degrees to the left: the ray 45 degrees left runs at 50 degrees to the edge
    r = square.rangefinders(50.0, 3.0, math.radians(5), [-45.0, 45.0])
    assert r == pytest.approx([3 / math.sin(math.radians(50)), 9 / math.sin(math.radians(40))])
    # SCR's fan: -90 straight to the left edge, +90 to the right one
    r = square.rangefinders(50.0, 3.0, 0.0, SCR_FAN)
    assert (r[0], r[18]) == pytest.approx((3.0, 9.0))


def test_rangefinders_by_hand_on_an_arc(square):
    # in the middle of the first right turn, on the axis (radius 20 about C = (100, -20)),
    # heading along it (-45 deg): each ray meets the outer circle (radius 26) unless it first
    # meets the inner one (radius 14); these rays all meet it within the turn
    x, y, yaw = square.point_at(100 + 5 * math.pi)
    centre = np.array([100.0, -20.0])
    for angle in (-90, -45, -19, -12, -7, -4, 0):
        d = np.array([math.cos(yaw - math.radians(angle)), math.sin(yaw - math.radians(angle))])
        q = np.array([x, y]) - centre
        hits = []
        for radius in (14.0, 26.0):
            b, c = q @ d, q @ q - radius ** 2
            if b * b - c >= 0:
                hits += [r for r in (-b - math.sqrt(b * b - c), -b + math.sqrt(b * b - c))
                         if r > 0]
        got = square.rangefinders(x, y, yaw, [angle])[0]
        assert got == pytest.approx(min(hits), abs=0.05), angle
