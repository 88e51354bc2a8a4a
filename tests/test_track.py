"""Tests of the track geometry in torcs_env.py (paper §3.3: the TORCS track and its sensors)."""
import builtins
import math
from pathlib import Path

import numpy as np
import pytest

from torcs_env import AALBORG_SEGMENTS, Track

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
TRACKS = SHARED / "torcs-tracks"
REFERENCE_FAN = [-45, -19, -12, -7, -4, -2.5, -1.7, -1, -0.5, 0,
                 0.5, 1, 1.7, 2.5, 4, 7, 12, 19, 45]
SCR_FAN = list(range(-90, 91, 10))


@pytest.fixture(scope="module")
def aalborg():
    return Track.aalborg()


def signed_area(poly):
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def polyline_length(poly):
    return float(np.sum(np.hypot(*(np.roll(poly, -1, axis=0) - poly).T)))


def write_track(tmp_path, segments_xml, width='<attnum name="width" unit="m" val="12"/>',
                doctype="", name="test.xml"):
    path = tmp_path / name
    path.write_text(f"""<?xml version="1.0" encoding="UTF-8"?>
{doctype}
<params name="test" type="param" mode="mw">
  <section name="Header"><attstr name="name" val="Test loop"/></section>
  <section name="Main Track">
    {width}
    <section name="Track Segments">
{segments_xml}
    </section>
  </section>
</params>
""")
    return path


def square_xml(side="100", side_unit="m", radius="20", radius_unit="m",
               arc="90", arc_unit="deg", first_side=None, kind="rgt"):
    """Four straights joined by four 90-degree arcs: a rounded square."""
    rows = []
    for k in range(4):
        lg = first_side if (k == 0 and first_side is not None) else side
        rows.append(f"""<section name="s{k}"><attstr name="type" val="str"/>
            <attnum name="lg" unit="{side_unit}" val="{lg}"/></section>""")
        rows.append(f"""<section name="c{k}"><attstr name="type" val="{kind}"/>
            <attnum name="radius" unit="{radius_unit}" val="{radius}"/>
            <attnum name="arc" unit="{arc_unit}" val="{arc}"/></section>""")
    return "\n".join(rows)


# --- Aalborg ---------------------------------------------------------------

def test_aalborg_length_width_and_closure(aalborg):
    assert abs(aalborg.length - 2587.55) < 0.5
    assert aalborg.width == 10.0
    # the segment table closes by itself to millimetres: nothing was smeared over the loop
    assert aalborg.closure_gap_m < 0.01
    # the polyline closes too: its last piece back to vertex 0 is straight "403", 120 m
    step = np.hypot(*(aalborg.centerline[0] - aalborg.centerline[-1]))
    assert step == pytest.approx(120.0, abs=0.01)
    assert abs(polyline_length(aalborg.centerline) - aalborg.length) < 0.5
    # left and right edges are the centreline shifted by half the width, everywhere
    assert np.allclose(np.hypot(*(aalborg.left - aalborg.centerline).T), 5.0)
    assert np.allclose(np.hypot(*(aalborg.right - aalborg.centerline).T), 5.0)


def test_aalborg_segment_table(aalborg):
    segs = aalborg.segments
    assert len(segs) == 48
    kinds = [s.kind for s in segs]
    assert kinds.count("str") == 23
    assert kinds.count("rgt") == 16 and kinds.count("lft") == 9
    radii = [s.radius for s in segs if s.kind != "str"]
    assert min(radii) == pytest.approx(12.192)
    assert all(s.radius == s.end_radius for s in segs if s.kind != "str")
    turn = sum(s.arc * (1 if s.kind == "lft" else -1) for s in segs if s.kind != "str")
    assert turn == pytest.approx(-2 * math.pi)  # one full clockwise turn


def test_aalborg_is_clockwise_and_left_is_outside(aalborg):
    assert signed_area(aalborg.centerline) < 0  # clockwise
    # on a clockwise loop the driver's left is the outside, so the left edge encloses more
    assert abs(signed_area(aalborg.left)) > abs(signed_area(aalborg.centerline)) \
        > abs(signed_area(aalborg.right))
    assert aalborg.centerline[0].tolist() == [0.0, 0.0] and aalborg.heading[0] == 0.0


def test_discretisation_is_fine(aalborg):
    chords = np.hypot(*(np.roll(aalborg.centerline, -1, axis=0) - aalborg.centerline).T)
    dturn = np.abs(np.angle(np.exp(1j * (np.roll(aalborg.heading, -1) - aalborg.heading))))
    in_arcs = aalborg.curvature != 0
    assert chords[in_arcs].max() <= 2.0 + 1e-9
    assert np.degrees(dturn.max()) <= 2.0 + 1e-9
    # every vertex of an arc lies on its circle: the 12.192 m hairpin "20" is smooth
    seg20 = (aalborg.s >= 179.94125 - 1e-9) & (aalborg.s < 179.94125 + 12.192 * math.pi / 4)
    kappa = aalborg.curvature[seg20]
    assert np.allclose(kappa, -1 / 12.192)


def test_embedded_table_equals_aalborg_xml():
    path = TRACKS / "aalborg.xml"
    if not path.exists():
        pytest.skip("../shared/torcs-tracks not present")
    parsed = Track.from_torcs_xml(path)
    assert parsed.segments == AALBORG_SEGMENTS
    assert parsed.width == 10.0
    assert parsed.name == "Aalborg"
    assert np.array_equal(parsed.centerline, Track.aalborg().centerline)


def test_g_track_1_parses_and_closes():
    path = TRACKS / "g-track-1.xml"
    if not path.exists():
        pytest.skip("../shared/torcs-tracks not present")
    track = Track.from_torcs_xml(path)
    assert len(track.segments) == 24
    assert track.width == 15.0
    expected = sum(s.lg if s.kind == "str" else s.radius * s.arc for s in track.segments)
    assert track.length == pytest.approx(expected)
    assert 0 <= track.closure_gap_m < 0.01 * track.length
    print(f"g-track-1: length {track.length:.3f} m, closure gap {track.closure_gap_m:.4f} m")
    assert signed_area(track.centerline) > 0  # G-Track 1 runs counter-clockwise


# --- the XML reader on files written here ------------------------------------

def test_rounded_square_geometry(tmp_path):
    track = Track.from_torcs_xml(write_track(tmp_path, square_xml()))
    assert track.name == "Test loop" and track.width == 12.0
    assert track.length == pytest.approx(400 + 40 * math.pi)
    assert track.closure_gap_m < 1e-9
    lo, hi = track.centerline.min(axis=0), track.centerline.max(axis=0)
    # start at the origin heading +x, turning right: x in [-20, 120], y in [-140, 0]
    assert np.allclose(lo, [-20, -140], atol=1e-9) and np.allclose(hi, [120, 0], atol=1e-9)
    assert track.point_at(100.0)[:2] == pytest.approx((100.0, 0.0))
    x, y, h = track.point_at(100 + 5 * math.pi)  # half-way round the first arc
    # a point mid-chord sits inside the true arc by at most the sagitta, 20 (1 - cos 1 deg)
    assert (x, y) == pytest.approx((100 + 20 * math.sin(math.pi / 4),
                                    -20 + 20 * math.cos(math.pi / 4)), abs=0.0031)
    assert h == pytest.approx(-math.pi / 4)
    assert track.curvature_at(50.0) == 0.0
    assert track.curvature_at(100 + 5 * math.pi) == pytest.approx(-1 / 20)


def test_units_are_converted(tmp_path):
    metres = Track.from_torcs_xml(write_track(tmp_path, square_xml(), name="m.xml"))
    other = Track.from_torcs_xml(write_track(
        tmp_path, square_xml(side=str(100 / 0.304801), side_unit="ft", radius="0.02",
                             radius_unit="km", arc=str(math.pi / 2), arc_unit="rad"),
        width='<attnum name="width" unit="ft" val="39.370"/>', name="ft.xml"))
    assert other.length == pytest.approx(metres.length)
    assert np.allclose(other.centerline, metres.centerline, atol=1e-6)
    assert other.width == pytest.approx(39.370 * 0.304801)
    # TORCS reads a number without a unit as SI, so a bare arc is in radians
    bare = Track.from_torcs_xml(write_track(
        tmp_path, square_xml(arc=str(math.pi / 2), arc_unit="rad").replace(' unit="rad"', ""),
        name="bare.xml"))
    assert bare.length == pytest.approx(metres.length)
    # no width in "Main Track": TORCS's default, 15 m
    assert Track.from_torcs_xml(write_track(tmp_path, square_xml(), width="",
                                            name="nowidth.xml")).width == 15.0


def test_small_gap_is_closed_and_recorded(tmp_path):
    track = Track.from_torcs_xml(write_track(tmp_path, square_xml(first_side="100.5")))
    assert track.closure_gap_m == pytest.approx(0.5, abs=1e-6)
    assert track.length == pytest.approx(400.5 + 40 * math.pi)
    # closed smoothly: the last chord back to the start is no longer than any other
    step = np.hypot(*(track.centerline[0] - track.centerline[-1]))
    assert step < 2.0
    assert np.allclose(np.hypot(*(track.left - track.centerline).T), 6.0)


def test_spiral_radius_varies_linearly(tmp_path):
    # an "end radius" arc: radius 20 -> 40 over 90 degrees, then back 40 -> 20, twice
    rows = []
    for k in range(2):
        rows.append(f"""<section name="a{k}"><attstr name="type" val="lft"/>
            <attnum name="radius" unit="m" val="20"/><attnum name="end radius" unit="m" val="40"/>
            <attnum name="arc" unit="deg" val="90"/></section>""")
        rows.append(f"""<section name="b{k}"><attstr name="type" val="lft"/>
            <attnum name="radius" unit="m" val="40"/><attnum name="end radius" unit="m" val="20"/>
            <attnum name="arc" unit="deg" val="90"/></section>""")
    track = Track.from_torcs_xml(write_track(tmp_path, "\n".join(rows)))
    quarter = (math.pi / 2) * 20 / math.log(2)  # arc * (R1 - R0) / ln(R1 / R0)
    assert track.segments[0].length == pytest.approx(quarter)
    assert track.length == pytest.approx(4 * quarter)
    for u in (0.0, 0.25, 0.5, 0.9):
        assert 1 / track.curvature_at(u * quarter) == pytest.approx(20 + 20 * u, rel=1e-3)
    assert track.closure_gap_m < 0.01  # the two-fold symmetric loop closes


@pytest.mark.parametrize("body, message", [
    (square_xml(kind="zig"), r"segment 'c0'.*unknown segment type 'zig'"),
    (square_xml(side="ten"), r"segment 's0'.*'lg' has non-numeric value 'ten'"),
    (square_xml(radius="nan"), r"segment 'c0'.*'radius' is not finite"),
    (square_xml(first_side="150"), r"does not close.*50\.00 m"),
    (square_xml(side_unit="furlong"), r"segment 's0'.*unit 'furlong'"),
    (square_xml(side="-5"), r"segment 's0'.*must be > 0"),
])
def test_malformed_segments_give_clear_errors(tmp_path, body, message):
    path = write_track(tmp_path, body)
    with pytest.raises(ValueError, match=message) as err:
        Track.from_torcs_xml(path)
    assert str(path) in str(err.value)


def test_missing_sections_give_clear_errors(tmp_path):
    no_main = tmp_path / "nomain.xml"
    no_main.write_text('<params name="x"><section name="Header"/></params>')
    with pytest.raises(ValueError, match=r"nomain\.xml.*no 'Main Track' section"):
        Track.from_torcs_xml(no_main)
    no_segments = tmp_path / "noseg.xml"
    no_segments.write_text('<params name="x"><section name="Main Track">'
                           '<attnum name="width" val="10"/></section></params>')
    with pytest.raises(ValueError, match=r"noseg\.xml.*no 'Track Segments' section"):
        Track.from_torcs_xml(no_segments)
    broken = tmp_path / "broken.xml"
    broken.write_text('<params name="x"><section name="Main Track">')
    with pytest.raises(ValueError, match=r"broken\.xml.*not a well-formed"):
        Track.from_torcs_xml(broken)


def test_external_entities_are_never_resolved(tmp_path, monkeypatch):
    secret = tmp_path / "secret.xml"
    secret.write_text('<section name="evil"><attstr name="type" val="str"/>'
                      '<attnum name="lg" val="1000"/></section>')
    doctype = (f'<!DOCTYPE params SYSTEM "{tmp_path / "params.dtd"}" [\n'
               f'<!ENTITY evil SYSTEM "{secret}">\n'
               '<!ENTITY default-surfaces SYSTEM "../../../data/tracks/surfaces.xml">\n]>')
    body = "&evil;\n" + square_xml() + "\n&default-surfaces;"
    path = write_track(tmp_path, body, doctype=doctype)
    opened = []
    real_open = builtins.open

    def spy(file, *args, **kwargs):
        opened.append(Path(file).resolve())
        return real_open(file, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", spy)
    track = Track.from_torcs_xml(path)
    monkeypatch.undo()
    assert opened == [path.resolve()]
    # had &evil; been expanded, a 1000 m straight would have broken the loop
    assert [s.name for s in track.segments][:2] == ["s0", "c0"]
    assert track.length == pytest.approx(400 + 40 * math.pi)


# --- queries ---------------------------------------------------------------

def test_project_inverts_point_at(aalborg):
    rng = np.random.default_rng(1)
    s = rng.uniform(0, aalborg.length, 500)
    d = rng.uniform(-5, 5, 500)
    x, y, h = aalborg.point_at(s, d)
    hint = None
    for k in range(500):
        s_k, d_k, h_k = aalborg.project(x[k], y[k])
        ds = (s_k - s[k] + aalborg.length / 2) % aalborg.length - aalborg.length / 2
        assert abs(ds) < 1e-6 and abs(d_k - d[k]) < 1e-6
        assert abs(math.remainder(h_k - h[k], 2 * math.pi)) < 1e-9
    # the walk from the previous step's piece, along a driven path (two laps, up to 1 m off
    # the track), finds the same place
    path_s = np.linspace(0, 2 * aalborg.length, 3000)
    path_d = 6.0 * np.sin(path_s / 40)
    px, py, _ = aalborg.point_at(path_s, path_d)
    for k in range(len(path_s)):
        hint, s_k, d_k, _ = aalborg.locate(px[k], py[k], hint=hint)
        assert s_k == pytest.approx(path_s[k] % aalborg.length, abs=1e-6)
        assert d_k == pytest.approx(path_d[k], abs=1e-6)
    s_many, d_many, _ = aalborg.project_many(x.reshape(20, 25), y.reshape(20, 25))
    assert s_many.shape == (20, 25)
    assert np.allclose(np.cos(2 * np.pi * (s_many.ravel() - s) / aalborg.length), 1) \
        and np.allclose(d_many.ravel(), d)
    # the scalar and the array forms of point_at agree
    assert aalborg.point_at(float(s[3]), float(d[3])) == pytest.approx((x[3], y[3], h[3]))


def test_left_is_positive_offset(aalborg):
    s = np.linspace(0, aalborg.length, 50, endpoint=False)
    x, y, h = aalborg.point_at(s, 2.0)
    cx, cy, _ = aalborg.point_at(s)
    cross = np.cos(h) * (y - cy) - np.sin(h) * (x - cx)
    assert np.all(cross > 0)  # +offset lies to the left of the driving direction
    for p in aalborg.left[::37]:
        assert aalborg.project(*p)[1] == pytest.approx(5.0)
    for p in aalborg.right[::37]:
        assert aalborg.project(*p)[1] == pytest.approx(-5.0)
    # on the first straight, heading +x, left is +y
    assert aalborg.point_at(50.0, 5.0)[:2] == pytest.approx((50.0, 5.0), abs=1e-4)


def test_off_track_project_still_works(aalborg):
    x, y, _ = aalborg.point_at(60.0, 40.0)  # 40 m left of the first straight
    s, d, h = aalborg.project(x, y)
    assert s == pytest.approx(60.0) and d == pytest.approx(40.0) and h == pytest.approx(0.0)
    with pytest.raises(ValueError, match="finite"):
        aalborg.project(float("nan"), 0.0)


def brute_force_rays(track, x, y, yaw, angles_deg, max_range):
    """Every ray against every edge segment: [d, -e] [r, u]^T = a - p by Cramer's rule."""
    a = np.concatenate((track.left, track.right))
    e = np.concatenate((np.roll(track.left, -1, axis=0), np.roll(track.right, -1, axis=0))) - a
    th = yaw + np.radians(angles_deg)[:, None]
    dx, dy = np.cos(th), np.sin(th)
    wx, wy = a[:, 0] - x, a[:, 1] - y
    det = -dx * e[:, 1] + e[:, 0] * dy
    with np.errstate(divide="ignore", invalid="ignore"):
        r = (-wx * e[:, 1] + e[:, 0] * wy) / det
        u = (dx * wy - dy * wx) / det
    hit = (det != 0) & (r >= 0) & (u >= 0) & (u <= 1) & (r <= max_range)
    return np.where(hit, r, max_range).min(axis=1)


def random_poses(track, count, seed):
    """On-track poses; mostly near the track's heading, a fifth facing anywhere."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        x, y, h = track.point_at(rng.uniform(0, track.length), rng.uniform(-4.99, 4.99))
        yaw = h + rng.normal(0, 0.5) if rng.random() < 0.8 else rng.uniform(-math.pi, math.pi)
        yield x, y, yaw


@pytest.mark.parametrize("fan", [REFERENCE_FAN, SCR_FAN])
def test_rangefinders_equal_brute_force(aalborg, fan, monkeypatch):
    # from on the track the walk through the strip's pieces answers every ray by itself
    def no_grid(*args):
        raise AssertionError("fell back to the grid from a pose on the track")

    monkeypatch.setattr(aalborg, "_rays_through_grid", no_grid)
    for x, y, yaw in random_poses(aalborg, 200, seed=7):
        got = aalborg.rangefinders(x, y, yaw, fan)
        assert np.allclose(got, brute_force_rays(aalborg, x, y, yaw, fan, 200.0),
                           rtol=0, atol=1e-7)


def test_rangefinder_grid_equals_brute_force(aalborg, monkeypatch):
    # the grid walk, which rays from off the track (or any odd case) fall back to
    monkeypatch.setattr(aalborg, "_rays_through_pieces", lambda *args: None)
    for x, y, yaw in random_poses(aalborg, 60, seed=8):
        for max_range in (200.0, 35.0):
            got = aalborg.rangefinders(x, y, yaw, SCR_FAN, max_range=max_range)
            assert np.allclose(got, brute_force_rays(aalborg, x, y, yaw, SCR_FAN, max_range),
                               rtol=0, atol=1e-7)


def test_rangefinders_by_hand_and_off_track(aalborg):
    # on the first straight, on the axis, heading +x: 5 m to either side
    r = aalborg.rangefinders(50.0, 0.0, 0.0, [90, -90, 0, 30])
    assert r[:2] == pytest.approx([5.0, 5.0], abs=1e-4)  # 1.5 mm closure spread over the loop
    assert r[2] > 129.9  # straight ahead the straight runs 129.94 m more before the hairpin
    assert r[3] == pytest.approx(5.0 / math.sin(math.radians(30)), abs=1e-3)
    assert aalborg.rangefinders(50.0, 0.0, 0.0, [0], max_range=20.0)[0] == 20.0
    # off the track the distances are still geometric
    x, y, h = aalborg.point_at(60.0, 8.0)
    for fan in ([-90, -60, 0, 45, 90], SCR_FAN):
        assert np.allclose(aalborg.rangefinders(x, y, h, fan),
                           brute_force_rays(aalborg, x, y, h, fan, 200.0), atol=1e-7)
    assert aalborg.rangefinders(x, y, h, [-90])[0] == pytest.approx(3.0)
