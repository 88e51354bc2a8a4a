"""A stand-in for TORCS, the simulator of the paper's experiments (§3.3 "TORCS environment", §4.2).

The paper drives a car in TORCS through the SCR server, which needs a patched build, a display
and a UDP link, runs in real time, and (§4.2) sometimes let a car sit stuck for 60000 steps.
This file replaces it with a pure numpy simulator on TORCS's own track geometry, fast enough to
train on a laptop CPU.  Its parts, in order:

- Track geometry: ``Track.aalborg()`` is TORCS 1.3.7's Aalborg main track (the paper's training
  track), built from its segment table; ``Track.from_torcs_xml(path)`` reads any TORCS track
  file.  A track is a closed centreline polyline with its two edges, plus the queries the car
  and the sensors need: ``project`` / ``locate`` (pose -> arc length, lateral offset, tangent
  heading), ``point_at`` (the inverse), ``curvature_at`` and ``rangefinders`` (exact ray /
  edge-polyline distances, the SCR ``track`` sensor).
- Car: TORCS's car1-trb1 as a kinematic bicycle with a friction-circle grip limit (downforce,
  engine, gears, brakes, drag), ``car_advance``, one car at a time on plain floats.
- Sensors: the reference implementation's 29-value observation (§3.3, Table 1) and SCR's
  conventions.
- Compete mode (§4.2: "9 other competitors", ours "ranking at 5 at beginning"): TORCS's
  starting grid, scripted opponents (``ScriptedDrivers``: pure pursuit on lanes, speed profiles
  from the grip limit, Gipps's safe following speed, lane changes to pass) in five skill
  levels (``SKILLS``), contact between car rectangles (separating axes, an inelastic impulse,
  TORCS-like damage) and SCR's 36-sector opponents sensor.
- The environment: ``TorcsEnv``, a gymnasium environment in "train" mode (alone, as the paper
  trains) or "compete" mode (among the computer-driven cars, as it evaluates), with eq. 10's
  reward from reward.py, and a top-down renderer.
"""
from __future__ import annotations

import bisect
import functools
import math
import re
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

import reward as eq10

# ---------------------------------------------------------------------------
# Track geometry
# ---------------------------------------------------------------------------


class Segment(NamedTuple):
    """One entry of a TORCS "Track Segments" list, in SI units (m, rad).

    kind is "str", "lft" or "rgt". Straights use ``lg``; arcs use ``radius``, ``end_radius``
    (equal to ``radius`` unless the arc is a spiral) and ``arc`` (the angle turned, > 0).
    """

    name: str
    kind: str
    lg: float = 0.0
    radius: float = 0.0
    end_radius: float = 0.0
    arc: float = 0.0

    @property
    def length(self) -> float:
        """Arc length of the segment's centreline.

        A spiral's radius grows linearly with arc length from ``radius`` to ``end_radius`` while
        turning exactly ``arc``; that fixes its length at arc * (R1 - R0) / ln(R1 / R0), the
        log-mean radius times the angle.
        """
        if self.kind == "str":
            return self.lg
        r0, r1 = self.radius, self.end_radius
        if r0 == r1:
            return self.arc * r0
        return self.arc * (r1 - r0) / math.log(r1 / r0)

    def turn(self, u: np.ndarray) -> np.ndarray:
        """Signed heading change (rad, + = left) after arc length ``u`` into the segment."""
        if self.kind == "str":
            return np.zeros_like(u)
        side = 1.0 if self.kind == "lft" else -1.0
        r0, r1, length = self.radius, self.end_radius, self.length
        if r0 == r1:
            return side * u / r0
        k = (r1 - r0) / length  # dR/ds
        return side * np.log1p(k * u / r0) / k

    def curvature(self, u: np.ndarray) -> np.ndarray:
        """Signed curvature 1/R (1/m, + = left) at arc length ``u`` into the segment."""
        if self.kind == "str":
            return np.zeros_like(u)
        side = 1.0 if self.kind == "lft" else -1.0
        return side / (self.radius + (self.end_radius - self.radius) * u / self.length)


def _arc(name, kind, radius_m, arc_deg):
    return Segment(name, kind, radius=radius_m, end_radius=radius_m, arc=math.radians(arc_deg))


def _str(name, lg_m):
    return Segment(name, "str", lg=lg_m)


# TORCS 1.3.7 Aalborg, "Main Track" / "Track Segments" of tracks/road/aalborg/aalborg.xml in
# Debian's torcs-data 1.3.7 (Free Art licence), in file order. Straights: name, lg (m).
# Arcs: name, direction, radius (m), arc (deg); every arc has constant radius. Start/finish is
# at the start of segment "10". Width 10.0 m; the loop turns -360 deg (clockwise).
AALBORG_WIDTH_M = 10.0
AALBORG_SEGMENTS = (
    _str("10", 120.0), _str("11", 59.94125),
    _arc("20", "rgt", 12.192, 45), _arc("22", "rgt", 12.192, 30),
    _str("30", 20.00), _str("32", 71.44),
    _arc("40", "rgt", 192.024, 15),
    _str("50", 27.432),
    _arc("60", "lft", 15.24, 90),
    _str("70", 68.58),
    _arc("80", "rgt", 15.24, 135),
    _str("90", 45.72),
    _arc("100", "rgt", 12.192, 90), _arc("110", "lft", 36.576, 45),
    _str("120", 6.096),
    _arc("130", "lft", 12.192, 90),
    _str("140", 18.3873),
    _arc("150", "lft", 36.576, 40), _arc("160", "rgt", 274.32, 20),
    _str("170", 15.576), _str("171", 6.0), _str("172", 15.0),
    _arc("180", "rgt", 18.288, 90), _arc("190", "rgt", 626.364, 27),
    _arc("200", "rgt", 374.904, 15),
    _str("210", 131.304), _str("215", 15.0),
    _arc("220", "rgt", 12.192, 90),
    _str("230", 27.432),
    _arc("240", "rgt", 164.592, 30),
    _str("250", 36.576),
    _arc("260", "lft", 64.008, 52), _arc("270", "lft", 15.24, 90),
    _str("280", 192.024),
    _arc("290", "rgt", 39.624, 80), _arc("300", "rgt", 15.24, 100),
    _arc("310", "lft", 15.24, 95),
    _str("320", 54.864),
    _arc("330", "rgt", 131.064, 45),
    _str("340", 30.48),
    _arc("350", "lft", 123.444, 17),
    _str("360", 60.96),
    _arc("370", "rgt", 15.24, 45), _arc("372", "rgt", 15.24, 126),
    _str("380", 48.768),
    _arc("390", "lft", 66.92901, 104),
    _str("400", 58.434202), _str("403", 120.0),
)

# TORCS's params.cpp converts every attnum to SI on reading; a value without a unit is taken
# as already SI, so an ``arc`` without ``unit="deg"`` is in radians (all stock tracks say deg).
_TORCS_UNITS = {
    "length": {"m": 1.0, "ft": 0.304801, "feet": 0.304801, "km": 1000.0, "cm": 0.01,
               "mm": 0.001, "in": 0.0254, "inch": 0.0254, "inches": 0.0254},
    "angle": {"rad": 1.0, "deg": math.pi / 180.0},
}
_TORCS_DEFAULT_WIDTH_M = 15.0  # track4.cpp's default when "Main Track" has no width
_MAX_CLOSURE_FRACTION = 0.01   # a gap larger than 1% of the length is not a loop
_MAX_CLOSURE_TURN_RAD = math.radians(2.0)
_DOCTYPE = re.compile(rb"<!DOCTYPE(?:[^\[>]|\[.*?\])*>", re.S)
_ENTITY_REF = re.compile(rb"&(?!(?:amp|lt|gt|quot|apos|#[0-9]+|#x[0-9a-fA-F]+);)[A-Za-z_:][\w.:-]*;")


def _read_params_xml(path: Path) -> ET.Element:
    """Parse a TORCS params file without resolving anything it refers to.

    The DOCTYPE (whose internal subset declares external entities such as &default-surfaces;
    pointing at other files) is cut out before parsing, and the references to those entities
    are dropped, so expat sees a self-contained document and no other file is ever opened.
    """
    with open(path, "rb") as f:
        text = f.read()
    text = _ENTITY_REF.sub(b"", _DOCTYPE.sub(b"", text, count=1))
    try:
        return ET.fromstring(text)
    except ET.ParseError as e:
        raise ValueError(f"{path}: not a well-formed TORCS XML file ({e})") from None


def _attnum(section: ET.Element, name: str, quantity: str, where: str, default=None) -> float:
    """Value of <attnum name=...> directly in ``section``, converted to SI."""
    for el in section.findall("attnum"):
        if el.get("name") == name:
            break
    else:
        if default is None:
            raise ValueError(f"{where}: missing numeric attribute '{name}'")
        return default
    raw, unit = el.get("val"), el.get("unit")
    try:
        value = float(raw)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: attribute '{name}' has non-numeric value {raw!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"{where}: attribute '{name}' is not finite ({raw!r})")
    if unit is None:
        return value
    factor = _TORCS_UNITS[quantity].get(unit)
    if factor is None:
        raise ValueError(f"{where}: attribute '{name}' has unit {unit!r}, expected one of "
                         f"{sorted(_TORCS_UNITS[quantity])}")
    return value * factor


def _child_section(parent: ET.Element, name: str, where: str) -> ET.Element:
    for el in parent.findall("section"):
        if el.get("name") == name:
            return el
    raise ValueError(f"{where}: no '{name}' section")


def _segment_from_xml(el: ET.Element, where: str) -> Segment | None:
    kind = next((a.get("val") for a in el.findall("attstr") if a.get("name") == "type"), None)
    if kind is None:
        return None  # TORCS's track loader skips a segment section without a type, so do we
    if kind == "str":
        lg = _attnum(el, "lg", "length", where)
        if lg <= 0:
            raise ValueError(f"{where}: straight length lg must be > 0, got {lg}")
        return Segment(el.get("name"), kind, lg=lg)
    if kind in ("lft", "rgt"):
        radius = _attnum(el, "radius", "length", where)
        end_radius = _attnum(el, "end radius", "length", where, default=radius)
        arc = _attnum(el, "arc", "angle", where)
        if radius <= 0 or end_radius <= 0 or arc <= 0:
            raise ValueError(f"{where}: radius, end radius and arc must be > 0, "
                             f"got {radius}, {end_radius}, {arc}")
        return Segment(el.get("name"), kind, radius=radius, end_radius=end_radius, arc=arc)
    raise ValueError(f"{where}: unknown segment type {kind!r} (expected str, lft or rgt)")


def _wrap(angle):
    """Angle(s) wrapped to [-pi, pi)."""
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


class Track:
    """A closed, flat TORCS track of constant width: centreline, edges and the queries on them.

    Coordinates: metres in a plane; the start/finish line is at arc length s = 0 (the start of
    the first segment), at (0, 0) with heading 0 (+x); driving direction is increasing s.
    Offsets and angles follow SCR: + is to the left of the driving direction (trackPos +1 at
    the left edge), headings and ray angles are counter-clockwise.

    Geometry. Straights are single polyline pieces; arcs are cut into chords of at most
    ``max_chord_deg`` degrees and ``max_chord_m`` metres, with every vertex exactly on the arc.
    ``s`` holds the true arc length at each vertex. Between two vertices a point is
    P(s, d) = c(t) + d * n(t), with the centre c and the left normal n interpolated linearly
    in t = (s - s_i) / (s_{i+1} - s_i), the normals being the exact ones at the vertices. The
    edges ``left`` and ``right`` are then exactly the lines d = +width/2 and d = -width/2 of
    that map, so trackPos from ``project`` is +-1 exactly where the rangefinders' edges are,
    and ``project`` inverts ``point_at`` exactly.

    Attributes: name, length (m), width (m), segments (the table it was built from),
    closure_gap_m (how far the flat loop missed its start before it was closed), centerline,
    left, right ((N, 2) arrays, first vertex not repeated), s, heading, curvature ((N,)).
    """

    def __init__(self, segments, width, name="track", source=None,
                 max_chord_deg=2.0, max_chord_m=2.0, ray_cell_m=8.0):
        where = source or name
        segments = tuple(segments)
        if not segments:
            raise ValueError(f"{where}: no track segments")
        if not width > 0:
            raise ValueError(f"{where}: track width must be > 0, got {width}")
        self.name, self.width, self.segments = name, float(width), segments
        self._build_centerline(segments, math.radians(max_chord_deg), max_chord_m, where)
        self._build_cells()
        self._build_hint_grid()
        self._build_edges()
        self._build_ray_grid(ray_cell_m)

    # -- construction ------------------------------------------------------

    @classmethod
    def aalborg(cls, **kwargs) -> "Track":
        """TORCS 1.3.7's Aalborg main track, from the embedded segment table."""
        return cls(AALBORG_SEGMENTS, AALBORG_WIDTH_M, name="aalborg",
                   source="aalborg.xml (torcs-data 1.3.7)", **kwargs)

    @classmethod
    def from_torcs_xml(cls, path, **kwargs) -> "Track":
        """Read the "Main Track" section of a TORCS track file (str / lft / rgt segments).

        Units are converted as TORCS does (a number without a unit is SI: m, rad). A spiral
        (``end radius``) is read as a radius varying linearly with arc length; see Segment.
        Elevation, banking and per-segment side widths are ignored: the track is flat, with the
        main track's width throughout (TORCS's default of 15 m if none is given).
        """
        path = Path(path)
        root = _read_params_xml(path)
        main = _child_section(root, "Main Track", str(path))
        seg_list = _child_section(main, "Track Segments", f"{path}: 'Main Track'")
        width = _attnum(main, "width", "length", f"{path}: 'Main Track'",
                        default=_TORCS_DEFAULT_WIDTH_M)
        segments = []
        for el in seg_list.findall("section"):
            seg = _segment_from_xml(el, f"{path}: segment {el.get('name')!r}")
            if seg is not None:
                segments.append(seg)
        header = next((el for el in root.findall("section") if el.get("name") == "Header"), [])
        name = next((a.get("val") for a in header if a.get("name") == "name"), None) or path.stem
        return cls(segments, width, name=name, source=str(path), **kwargs)

    def _build_centerline(self, segments, max_dtheta, max_ds, where):
        """Vertices, arc lengths, headings and curvatures of the closed centreline."""
        xs, ys, ss, hs, k_start, k_end = [], [], [], [], [], []
        x = y = s = heading = 0.0
        for seg in segments:
            length = seg.length
            n = 1
            if seg.kind != "str":
                n = max(1, math.ceil(seg.arc / max_dtheta - 1e-9),
                        math.ceil(length / max_ds - 1e-9))
            u = np.linspace(0.0, length, n + 1)
            turn = seg.turn(u)
            kappa = seg.curvature(u)
            dturn = np.diff(turn)
            mid = heading + turn[:-1] + 0.5 * dturn
            # chord of a circular arc of length du turning dturn: du * sin(dturn/2) / (dturn/2)
            chord = np.diff(u) * np.sinc(dturn / (2.0 * np.pi))
            px = x + np.concatenate(([0.0], np.cumsum(chord * np.cos(mid))))
            py = y + np.concatenate(([0.0], np.cumsum(chord * np.sin(mid))))
            xs.extend(px[:-1]); ys.extend(py[:-1]); ss.extend(s + u[:-1])
            hs.extend(heading + turn[:-1]); k_start.extend(kappa[:-1]); k_end.extend(kappa[1:])
            x, y, s, heading = px[-1], py[-1], s + length, heading + turn[-1]

        self.length = s
        gap = math.hypot(x, y)
        turn_error = heading - 2.0 * math.pi * round(heading / (2.0 * math.pi))
        if gap > _MAX_CLOSURE_FRACTION * s or abs(turn_error) > _MAX_CLOSURE_TURN_RAD:
            raise ValueError(
                f"{where}: the flat loop does not close: it ends {gap:.2f} m from its start "
                f"(limit {_MAX_CLOSURE_FRACTION:.0%} of {s:.1f} m) with its heading off by "
                f"{math.degrees(turn_error):.2f} deg (limit "
                f"{math.degrees(_MAX_CLOSURE_TURN_RAD):.0f} deg)")
        self.closure_gap_m = gap
        self.closure_turn_deg = math.degrees(turn_error)

        # Close the loop: spread the end point's and end heading's miss linearly over s.
        ss = np.asarray(ss)
        frac = ss / s
        self.centerline = np.column_stack((np.asarray(xs) - x * frac, np.asarray(ys) - y * frac))
        headings = np.asarray(hs) - turn_error * frac
        self.s = ss
        self.heading = _wrap(headings)
        self.curvature = np.asarray(k_start)
        self._s_ext = np.append(ss, s)
        self._h_ext = np.append(headings, heading - turn_error)  # unwrapped, for interpolation
        self._k_end = np.asarray(k_end)
        self._normal = np.column_stack((-np.sin(headings), np.cos(headings)))
        half = 0.5 * self.width
        self.left = self.centerline + half * self._normal
        self.right = self.centerline - half * self._normal
        self.min_radius = min((min(seg.radius, seg.end_radius) for seg in segments
                               if seg.kind != "str"), default=math.inf)
        if half >= self.min_radius:
            raise ValueError(f"{where}: half-width {half} m is not less than the tightest "
                             f"radius {self.min_radius} m; the edges would fold")

    def _build_cells(self):
        """Per-piece coefficients for solving P = c(t) + d n(t) in each centreline piece.

        cross(P - c_i - t dc, n_i + t dn) = 0 is a quadratic a t^2 + b t + c = 0 with
        a = -cross(dc, dn), b = cross(q, dn) - cross(dc, n_i), c = cross(q, n_i), q = P - c_i.
        """
        c, n = self.centerline, self._normal
        nxt = np.roll(np.arange(len(c)), -1)
        dc, dn = c[nxt] - c, n[nxt] - n
        self._dc, self._dn = dc, dn
        self._qa = -(dc[:, 0] * dn[:, 1] - dc[:, 1] * dn[:, 0])
        self._qk = -(dc[:, 0] * n[:, 1] - dc[:, 1] * n[:, 0])
        self._ds = np.diff(self._s_ext)
        # plain Python tuples: the scalar project() path is faster on floats than on numpy
        self._cell_rows = list(zip(c[:, 0].tolist(), c[:, 1].tolist(), dc[:, 0].tolist(),
                                   dc[:, 1].tolist(), n[:, 0].tolist(), n[:, 1].tolist(),
                                   dn[:, 0].tolist(), dn[:, 1].tolist(), self._qa.tolist(),
                                   self._qk.tolist()))
        self._s_list = self._s_ext.tolist()
        self._h_list = self._h_ext.tolist()

    def _build_hint_grid(self, cell=4.0):
        """A coarse grid giving, for points within a track width of the axis, a nearby piece."""
        s = np.union1d(self.s, np.arange(0.0, self.length, 0.25 * cell))
        d = np.linspace(-self.width, self.width, int(math.ceil(8 * self.width / cell)) + 1)
        i, _ = self._piece_at(s)
        x, y, _ = self.point_at(s[:, None], d[None, :])
        lo = np.array([x.min(), y.min()]) - cell
        shape = (int((x.max() - lo[0]) / cell) + 2, int((y.max() - lo[1]) / cell) + 2)
        grid = np.full(shape, -1, dtype=np.intp)
        grid[((x - lo[0]) / cell).astype(int), ((y - lo[1]) / cell).astype(int)] = i[:, None]
        self._hint_grid, self._hint_lo, self._hint_cell = grid.tolist(), lo.tolist(), cell

    def _hint_at(self, x, y):
        gx = int((x - self._hint_lo[0]) // self._hint_cell)
        gy = int((y - self._hint_lo[1]) // self._hint_cell)
        if 0 <= gx < len(self._hint_grid) and 0 <= gy < len(self._hint_grid[0]):
            i = self._hint_grid[gx][gy]
            return i if i >= 0 else None
        return None

    # -- projection --------------------------------------------------------

    def _solve_piece(self, i, x, y):
        """(t, d) of point (x, y) in the coordinates of centreline piece i, or None."""
        cx, cy, dcx, dcy, nx, ny, dnx, dny, a, k = self._cell_rows[i]
        qx, qy = x - cx, y - cy
        b = qx * dny - qy * dnx + k
        c = qx * ny - qy * nx
        disc = b * b - 4.0 * a * c
        if disc < 0.0:
            return None
        # the root that tends to -c/b as a -> 0 (straights), written without cancellation
        den = -b + math.sqrt(disc) if b < 0.0 else -b - math.sqrt(disc)
        if den == 0.0:
            return None
        t = 2.0 * c / den
        mx, my = nx + t * dnx, ny + t * dny
        d = ((qx - t * dcx) * mx + (qy - t * dcy) * my) / (mx * mx + my * my)
        return t, d

    def _search_all_pieces(self, x, y):
        """(piece, t, d) of point (x, y) over every piece: the one with the smallest |d|."""
        c, n, dc, dn = self.centerline, self._normal, self._dc, self._dn
        qx, qy = x - c[:, 0], y - c[:, 1]
        b = qx * dn[:, 1] - qy * dn[:, 0] + self._qk
        cc = qx * n[:, 1] - qy * n[:, 0]
        disc = b * b - 4.0 * self._qa * cc
        root = np.sqrt(np.maximum(disc, 0.0))
        den = np.where(b < 0.0, -b + root, -b - root)
        den[(den == 0.0) | (disc < 0.0)] = np.nan
        t = 2.0 * cc / den
        mx, my = n[:, 0] + t * dn[:, 0], n[:, 1] + t * dn[:, 1]
        d = ((qx - t * dc[:, 0]) * mx + (qy - t * dc[:, 1]) * my) / (mx * mx + my * my)
        score = np.where((t >= -1e-9) & (t <= 1.0 + 1e-9), np.abs(d), np.inf)
        i = int(np.argmin(score))
        if score[i] < np.inf:
            return i, min(max(float(t[i]), 0.0), 1.0), float(d[i])
        # no piece holds the point (far off the track): the nearest vertex, offset along its normal
        i = int(np.argmin(qx * qx + qy * qy))
        return i, 0.0, float(qx[i] * n[i, 0] + qy[i] * n[i, 1])

    def locate(self, x, y, hint=None):
        """(piece index, s, offset, heading) of point (x, y); see ``project``.

        The search walks from piece ``hint`` (the index this returned for the same car at its
        previous step) or, without one, from the piece a coarse grid lists for the point; it
        falls back to a search over every piece when the walk does not settle or ends more
        than a track width off the axis. On the track the answer is unique, so every route
        gives the same one.
        """
        x, y = float(x), float(y)
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"project: position must be finite, got ({x}, {y})")
        found = None
        if hint is None:
            hint = self._hint_at(x, y)
        if hint is not None:
            n_pieces = len(self._cell_rows)
            i = int(hint) % n_pieces
            for _ in range(8):
                r = self._solve_piece(i, x, y)
                if r is None:
                    break
                t, d = r
                if -1e-9 <= t <= 1.0 + 1e-9:
                    if abs(d) <= self.width:
                        found = (i, min(max(t, 0.0), 1.0), d)
                    break
                # jump to the piece that holds the estimated arc length, at least one piece
                s_est = self._s_list[i] + t * (self._s_list[i + 1] - self._s_list[i])
                j = (bisect.bisect_right(self._s_list, s_est % self.length) - 1) % n_pieces
                if j == i:
                    j = (i + (1 if t > 1.0 else -1)) % n_pieces
                i = j
        if found is None:
            found = self._search_all_pieces(x, y)
        i, t, d = found
        s0, s1 = self._s_list[i], self._s_list[i + 1]
        h0, h1 = self._h_list[i], self._h_list[i + 1]
        s = s0 + t * (s1 - s0)
        if s >= self.length:
            s -= self.length
        heading = (h0 + t * (h1 - h0) + math.pi) % (2.0 * math.pi) - math.pi
        return i, s, d, heading

    def project(self, x, y, hint=None):
        """(s, offset_m, heading_rad) of point (x, y).

        s in [0, length) is the arc length along the centreline, offset the signed lateral
        offset (+ left; +-width/2 exactly on the edges), heading the centreline's tangent
        heading there. Off the track it still answers, from the nearest piece of centreline.
        ``hint``: see ``locate``.
        """
        return self.locate(x, y, hint)[1:]

    def project_many(self, xs, ys):
        """``project`` for arrays of points: (s, offset, heading) arrays of their shape."""
        xs, ys = np.broadcast_arrays(np.asarray(xs, dtype=float), np.asarray(ys, dtype=float))
        out = np.array([self.locate(x, y)[1:] for x, y in zip(xs.ravel().tolist(),
                                                              ys.ravel().tolist())])
        out = out.reshape(xs.shape + (3,))
        return out[..., 0], out[..., 1], out[..., 2]

    def _piece_at(self, s):
        s = np.mod(np.asarray(s, dtype=float), self.length)
        i = np.minimum(np.maximum(np.searchsorted(self._s_ext, s, side="right") - 1, 0),
                       len(self.s) - 1)                   # np.clip costs 3x more
        return i, (s - self._s_ext[i]) / self._ds[i]

    def point_at(self, s, offset=0.0):
        """(x, y, heading) at arc length s (wrapped modulo length) and lateral offset (+ left).

        Scalars give floats, arrays give arrays (broadcast together).
        """
        if isinstance(s, (int, float)) and isinstance(offset, (int, float)):
            s = s % self.length
            i = min(bisect.bisect_right(self._s_list, s) - 1, len(self._cell_rows) - 1)
            s0, s1 = self._s_list[i], self._s_list[i + 1]
            t = (s - s0) / (s1 - s0)
            cx, cy, dcx, dcy, nx, ny, dnx, dny, _, _ = self._cell_rows[i]
            h0, h1 = self._h_list[i], self._h_list[i + 1]
            heading = (h0 + t * (h1 - h0) + math.pi) % (2.0 * math.pi) - math.pi
            return (cx + t * dcx + offset * (nx + t * dnx),
                    cy + t * dcy + offset * (ny + t * dny), heading)
        i, t = self._piece_at(s)
        offset = np.asarray(offset, dtype=float)
        c, n = self.centerline[i], self._normal[i]
        tt = t[..., None]
        p = c + tt * self._dc[i] + offset[..., None] * (n + tt * self._dn[i])
        heading = _wrap(self._h_ext[i] + t * (self._h_ext[i + 1] - self._h_ext[i]))
        if p.ndim == 1:
            return float(p[0]), float(p[1]), float(heading)
        return p[..., 0], p[..., 1], heading

    def curvature_at(self, s):
        """Signed curvature 1/R (1/m, + left) at arc length s; 0 on straights."""
        i, t = self._piece_at(s)
        k = self.curvature[i] + t * (self._k_end[i] - self.curvature[i])
        return float(k) if np.ndim(k) == 0 else k

    # -- rangefinders ------------------------------------------------------

    def _build_edges(self):
        """The edges as segments: real (M, 2) arrays for the grid, complex ones for the strip.

        Leaf j is the segment right_j -> left_j. The complex arrays hold every edge vertex
        twice (and the edge arrays the left edge, then the right edge), so that a window of
        leaves or pieces is a plain slice or index that never wraps.
        """
        a = np.concatenate((self.left, self.right))
        b = np.concatenate((np.roll(self.left, -1, axis=0), np.roll(self.right, -1, axis=0)))
        self._edge_a, self._edge_e = a, b - a
        left_c = np.tile(self.left[:, 0] + 1j * self.left[:, 1], 2)
        right_c = np.tile(self.right[:, 0] + 1j * self.right[:, 1], 2)
        self._leaves_forward = np.stack((right_c, left_c))
        self._leaves_backward = np.ascontiguousarray(np.stack((left_c, right_c))[:, ::-1])
        self._edge_start_conj = np.concatenate((left_c, right_c)).conj()
        self._edge_vec = np.concatenate((np.roll(left_c, -1) - left_c,
                                         np.roll(right_c, -1) - right_c))
        self._fans = {}

    def _build_ray_grid(self, cell):
        """A uniform grid whose cells list the edge segments near them.

        A ray is sampled every ``cell`` metres, at cell/2, 3 cell/2, ...; every point of the
        ray lies within cell/2 of a sample, so a segment the ray crosses passes within cell/2
        of the grid cell holding some sample. Each segment is therefore listed in every cell
        that it meets once the cell is grown by cell/2 on every side; a ray then only needs the
        segments of the cells its samples fall in, and the answer is exact.
        """
        a, b = self._edge_a, self._edge_a + self._edge_e
        margin = 0.5 * cell
        lo = np.minimum(a, b).min(axis=0) - margin - cell
        hi = np.maximum(a, b).max(axis=0) + margin + cell
        nx, ny = (np.ceil((hi - lo) / cell).astype(int) + 1)
        # every (segment, cell) pair within each segment's grown bounding box ...
        first = np.floor((np.minimum(a, b) - margin - lo) / cell).astype(int)
        last = np.floor((np.maximum(a, b) + margin - lo) / cell).astype(int)
        span = last - first + 1
        count = span[:, 0] * span[:, 1]
        seg = np.repeat(np.arange(len(a)), count)
        k = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
        gi = first[seg, 0] + k // span[seg, 1]
        gj = first[seg, 1] + k % span[seg, 1]
        # ... kept where the segment really meets the grown cell
        box_lo = lo + np.column_stack((gi, gj)) * cell - margin
        keep = _segments_meet_boxes(a[seg], b[seg], box_lo, box_lo + cell + 2 * margin)
        cells, seg = gi[keep] * ny + gj[keep], seg[keep]
        order = np.lexsort((seg, cells))
        self._grid_segs = seg[order]
        self._grid_count = np.bincount(cells, minlength=nx * ny)
        self._grid_start = np.concatenate(([0], np.cumsum(self._grid_count)[:-1]))
        self._grid_lo, self._grid_cell, self._grid_shape = lo, cell, (nx, ny)
        self._ray_samples = {}

    def rangefinders(self, x, y, yaw, angles_deg, max_range=200.0, hint=None, located=None):
        """Distance (m) along each ray to its first crossing of either edge, or max_range.

        Rays start at (x, y) at angles ``angles_deg`` relative to ``yaw`` (degrees, + = left,
        counter-clockwise). Distances are exact ray-segment intersections with the ``left`` and
        ``right`` polylines; other cars are not seen (as in SCR). Off the track the distances
        are still geometric (SCR's -1 off the track is the environment's business).
        ``hint``: as for ``locate``; it makes the call cheaper.  ``located``: what
        ``locate(x, y)`` returned, if the caller has it (it is not checked).
        """
        x, y, yaw = float(x), float(y), float(yaw)
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw)):
            raise ValueError(f"rangefinders: pose must be finite, got ({x}, {y}, {yaw})")
        rel, unit, rel_lo, rel_hi = fan = self._fan(angles_deg)
        i, _, offset, heading = located or self.locate(x, y, hint)
        if abs(offset) < 0.5 * self.width and len(rel):
            out = self._rays_through_pieces(i, complex(x, y), yaw, heading, *fan)
            if out is not None:
                return np.minimum(out, max_range)
        return self._rays_through_grid(x, y, yaw + rel, max_range)

    def _fan(self, angles_deg):
        """(angles in rad, their unit vectors as complex numbers, min, max) of a fan, cached."""
        key = angles_deg.tobytes() if isinstance(angles_deg, np.ndarray) else tuple(angles_deg)
        fan = self._fans.get(key)
        if fan is None:
            rel = np.radians(np.asarray(angles_deg, dtype=float))
            if rel.ndim != 1 or not np.all(np.isfinite(rel)):
                raise ValueError(f"rangefinders: angles_deg must be a 1-D array of finite "
                                 f"numbers, got {angles_deg!r}")
            if len(self._fans) > 32:
                self._fans.clear()
            fan = self._fans[key] = (rel, np.exp(1j * rel), rel.min(initial=0.0),
                                     rel.max(initial=0.0))
        return fan

    def _rays_through_pieces(self, i, p, yaw, heading, rel, unit, rel_lo, rel_hi):
        """Exit distances of rays from a point p inside piece i of the strip, or None.

        The strip between the edges is a chain of convex pieces, separated by the "leaves"
        (the segments right_j -> left_j). A straight ray crosses each leaf at most once, so it
        runs forward (or backward) through consecutive pieces and leaves the strip through an
        edge of the last one it enters. See ``_exit_along``. Anything odd (a ray that does not
        cross the edge it should) returns None, and the caller falls back to the grid, which is
        exact everywhere.
        """
        d = unit * complex(math.cos(yaw), math.sin(yaw))
        phi = math.remainder(yaw - heading, 2.0 * math.pi)
        theta = rel + phi
        if rel_lo + phi < -math.pi or rel_hi + phi >= math.pi:
            theta = _wrap(theta)
        dist, ok, crossed = self._exit_along(i, p, d, theta, heading, forward=True)
        if ok is True:
            return dist
        # a ray that meets neither leaf i+1 nor the edge it was given leaves piece i backward
        back = np.flatnonzero(~ok)
        if crossed[back].any():
            return None
        dist_b, ok_b, _ = self._exit_along(i, p, d[back], _wrap(theta[back] + np.pi),
                                           heading + np.pi, forward=False)
        if ok_b is not True:
            return None
        dist[back] = dist_b
        return dist

    def _exit_along(self, i, p, d, theta, ref, forward):
        """Where rays from p in piece i, running forward (or backward), leave the strip.

        Seen from p, with angles measured from ``ref`` (the tangent, reversed for backward),
        a ray at angle theta crosses leaves i+1 .. i+m exactly when theta lies in every one of
        their angular intervals [angle to the right end, angle to the left end]. The running
        intersection of those intervals is a corridor [lo_m, hi_m] that only shrinks, so one
        binary search per bound gives m for every ray, and the bound that fails says which
        edge of piece i+m the ray leaves through. Returns (distance, valid, m) per ray, valid
        being True (and m, which only the caller's fallback needs, None) when every ray is.
        """
        n = len(self.s)
        rot = complex(math.cos(ref), -math.sin(ref))
        width = 48  # enough for a single pass almost everywhere on Aalborg (at most 39 there)
        while True:
            width = min(width, n)
            if forward:  # rows: right ends, left ends of leaves i+1, i+2, ...
                z = self._leaves_forward[:, i + 1:i + 1 + width]
            else:        # looking backward the left edge is on the right: leaves i, i-1, ...
                z = self._leaves_backward[:, n - 1 - i:n - 1 - i + width]
            z = (z - p) * rot
            angles = np.arctan2(z.imag, z.real)      # np.angle costs 4x more (Python-level)
            lo = np.maximum.accumulate(angles[0])
            hi = np.minimum.accumulate(angles[1])
            if lo[-1] > hi[-1] or width == n:  # the corridor closes inside the window
                break
            width *= 4
        fails_right = lo.searchsorted(theta, side="right")
        fails_left = width - hi[::-1].searchsorted(theta, side="left")
        right_first = fails_right < fails_left   # the right bound fails first, after fewer leaves
        # The edge segment it leaves by, in _edge_vec's order (left edge, then right edge, each
        # twice): forward, the right edge when the right bound failed first; backward (leaves
        # i, i-1, ... seen reversed), the left edge then.
        if forward:
            idx = np.where(right_first, fails_right + (i + 2 * n), fails_left + i)
        else:
            idx = np.where(right_first, (i + n) - fails_right, (i + 3 * n) - fails_left)
        e = self._edge_vec[idx]
        den = (d.conjugate() * e).imag
        if not _all(den):  # parallel to the edge it should cross: leave it to the grid
            return den, np.zeros(len(den), bool), np.minimum(fails_right, fails_left)
        w = (self._edge_start_conj[idx] - p.conjugate()) / den
        r = (w * e).imag
        u = (w * d).imag - 0.5
        if _min(r) >= -1e-9 and _max(np.abs(u)) <= 0.5 + 1e-9:
            return r, True, None
        return (r, (r >= -1e-9) & (np.abs(u) <= 0.5 + 1e-9),
                np.minimum(fails_right, fails_left))

    def _rays_through_grid(self, x, y, rays, max_range):
        """Exact ray distances from anywhere, testing only the segments near each ray."""
        dx, dy = np.cos(rays), np.sin(rays)
        samples = self._ray_samples.get(max_range)
        if samples is None:
            h = self._grid_cell
            samples = self._ray_samples[max_range] = h * (np.arange(
                math.ceil(max_range / h)) + 0.5)
        nx, ny = self._grid_shape
        inv = 1.0 / self._grid_cell
        gi = ((x - self._grid_lo[0] + dx[:, None] * samples) * inv).astype(np.intp)
        gj = ((y - self._grid_lo[1] + dy[:, None] * samples) * inv).astype(np.intp)
        # samples off the grid land in its border cells, which hold no segment
        np.clip(gi, 0, nx - 1, out=gi)
        np.clip(gj, 0, ny - 1, out=gj)
        cells = gi * ny + gj
        keep = self._grid_count[cells] > 0
        keep[:, 1:] &= cells[:, 1:] != cells[:, :-1]
        ray, col = np.nonzero(keep)
        cells = cells[ray, col]
        count = self._grid_count[cells]
        total = int(count.sum())
        out = np.full(len(rays), float(max_range))
        if total == 0:
            return out
        ends = np.cumsum(count)
        pos = np.arange(total) + np.repeat(self._grid_start[cells] - (ends - count), count)
        seg = self._grid_segs[pos]
        ray = np.repeat(ray, count)
        dist = _ray_hits(x, y, dx[ray], dy[ray], self._edge_a[seg], self._edge_e[seg], max_range)
        np.minimum.at(out, ray, dist)
        return out


# The reductions themselves, without the Python layer of ndarray.min/max/all (a third of their
# cost on the rangefinders' 19 rays).
_min, _max, _all = np.minimum.reduce, np.maximum.reduce, np.logical_and.reduce


def _segments_meet_boxes(a, b, box_lo, box_hi):
    """Whether each segment a_k -> b_k meets the box [box_lo_k, box_hi_k] ((K, 2) arrays).

    Slab clipping: the parameter range of the segment inside each pair of parallel box sides,
    intersected over x and y and with [0, 1].
    """
    e = b - a
    inside = (a >= box_lo) & (a <= box_hi)
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (box_lo - a) / e, (box_hi - a) / e
    flat = e == 0.0  # parallel to a pair of sides: in the slab for every t, or for none
    enter = np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(t0, t1))
    leave = np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(t0, t1))
    return np.maximum(enter.max(axis=1), 0.0) <= np.minimum(leave.min(axis=1), 1.0)


def _ray_hits(x, y, dx, dy, a, e, max_range):
    """Distance along unit rays (x, y) + r (dx, dy) to segments a + u e, u in [0, 1].

    max_range where a ray misses its segment, runs parallel to it, or meets it beyond range.
    """
    wx, wy = a[:, 0] - x, a[:, 1] - y
    den = dx * e[:, 1] - dy * e[:, 0]
    den[den == 0.0] = np.nan  # parallel: no single crossing; nan fails every test below
    r = (wx * e[:, 1] - wy * e[:, 0]) / den
    u = (wx * dy - wy * dx) / den
    return np.where((r >= 0.0) & (r <= max_range) & (u >= 0.0) & (u <= 1.0), r, max_range)


# ---------------------------------------------------------------------------
# Car: kinematic bicycle with a grip limit
# ---------------------------------------------------------------------------
# Parameters of TORCS 1.3.7's car1-trb1 (../shared/torcs-tracks/car1-trb1.xml, the car the SCR
# server drives), with the file's section named beside each.
CAR_LENGTH, CAR_WIDTH = 4.52, 1.94          # Car: body length, width (m)
MASS = 1150.0                               # Car: mass (kg), fuel included
CG_TO_FRONT, CG_TO_REAR = 1.22, 1.42        # Front/Rear Axle: xpos (m from the CG)
WHEELBASE = CG_TO_FRONT + CG_TO_REAR        # 2.64 m
STEER_LOCK = math.radians(21.0)             # Steer: steer lock
TYRE_MU = 1.6                               # Wheels: mu
# Rolling radius = rim radius + tyre height: 18" rims, 255/40 front, 330/30 rear.
WHEEL_RADIUS_FRONT = 0.5 * 18 * 0.0254 + 0.255 * 0.40     # 0.331 m
WHEEL_RADIUS_REAR = 0.5 * 18 * 0.0254 + 0.330 * 0.30      # 0.328 m
WHEEL_Y_FRONT, WHEEL_Y_REAR = 0.84, 0.80    # Wheels: ypos (half tracks, m)
# Drivetrain: RWD, so the driven axle carries the static rear share of the weight, 1.22/2.64.
REAR_LOAD_SHARE = CG_TO_FRONT / WHEELBASE
TORQUE_RPM = (0.0, 1000.0, 2000.0, 3000.0, 4000.0, 5000.0, 6000.0, 7000.0, 8000.0, 9000.0,
              10000.0)                      # Engine: data points
TORQUE_NM = (100.0, 160.0, 190.0, 280.0, 350.0, 405.0, 443.0, 465.0, 483.0, 415.0, 360.0)
REV_LIMIT, REV_MAX, IDLE_RPM = 9152.0, 10000.0, 900.0     # Engine: revs limiter, maxi, tickover
GEAR_RATIO = (0.0, 3.0, 1.9, 1.4, 1.1, 0.9, 0.77)         # Gearbox: 1st-6th (index = gear)
FINAL_DRIVE = 4.5                           # Rear Differential: ratio
EFFICIENCY = 0.95 * 0.9625                  # Gearbox (about 0.95) times differential efficiency
# Automatic gearbox by speed, the reference client's rule: up at 50, 80, 110, 140, 170 km/h.
# Down 10 km/h lower, so that the box does not hunt at a threshold.  Index = current gear.
UPSHIFT_MS = tuple(v / 3.6 for v in (0, 50, 80, 110, 140, 170, math.inf))
DOWNSHIFT_MS = tuple(v / 3.6 for v in (0, -math.inf, 40, 70, 100, 130, 160))
# Below this engine speed the clutch slips in first gear, so a standing start has torque
# (the engine is held at IDLE + accel * (LAUNCH_RPM - IDLE)), as a driver slips the clutch.
LAUNCH_RPM = 4000.0
# Brakes: TORCS's brake torque is pressure x piston area x pad mu x disc radius, with 54% of
# the 29 MPa to the front; summed over the 380 mm front and 330 mm rear discs it asks for
# about 43 m/s^2, far beyond the tyres, so full brake is grip-limited (no ABS).
BRAKE_DECEL = 43.0
ENGINE_BRAKE_NM = 50.0                      # engine drag torque at REV_MAX with the pedal up
# Aerodynamics as TORCS's simuv2 computes it, per (m/s)^2: drag 0.645 Cx A from the body
# (Cx 0.35, A 1.92 m^2) plus the wings' 1.23 area sin(angle) (0.25 m^2 at 6 deg, 0.7 m^2 at
# 14 deg); downforce from the body's lift coefficients 0.69 + 0.70 times TORCS's ground-effect
# factor at the static ride heights (about 1.41) plus 4 x 1.23 area sin(angle) from the wings.
DRAG_PER_MASS = (0.645 * 0.35 * 1.92 + 1.23 * (0.25 * math.sin(math.radians(6))
                                               + 0.7 * math.sin(math.radians(14)))) / MASS
DOWNFORCE_PER_MASS = ((0.69 + 0.70) * 1.41 + 4 * 1.23 * (0.25 * math.sin(math.radians(6))
                                                         + 0.7 * math.sin(math.radians(14)))) / MASS
G = 9.81
ROLLING_RESISTANCE = 0.015                  # tarmac: rolling drag as a fraction of weight
OFF_TRACK_GRIP, OFF_TRACK_ROLLING = 0.6, 0.12    # grass/sand past the edges (|trackPos| > 1)
# How much faster than its velocity a sliding car may yaw (rad/s): enough to spin a car that is
# driven past the limit at full lock, small against the yaw rates of ordinary cornering.
SLIDE_YAW_RATE = 1.0
# Surface speed of the driven wheels over the ground per m/s^2 of drive the tyres cannot pass
# on (wheelspin at launch); it raises rpm and the rear wheelSpinVel readings.
WHEELSPIN_S = 0.5
RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)


class CarState:
    """Dynamic state of one car.

    The reference point is the REAR AXLE's centre: (x, y) is its position, (vx, vy) its world
    velocity.  yaw is the heading (rad, counter-clockwise from +x), yaw_rate its rate.  The CG is
    CG_TO_REAR ahead of it.  a_tyre and a_limit are the last substep's tyre acceleration and grip
    limit (m/s^2); wheelspin is the drive the rear tyres could not pass on (m/s^2).
    """
    __slots__ = ("x", "y", "yaw", "vx", "vy", "yaw_rate", "gear", "rpm", "wheelspin",
                 "a_tyre", "a_limit")

    def __init__(self, x_cg, y_cg, yaw):
        """A car at rest with its CG at (x_cg, y_cg), heading yaw."""
        zero = yaw * 0.0                   # keeps the sign of a zero yaw, as the physics sees it
        self.x, self.y = x_cg - CG_TO_REAR * math.cos(yaw), y_cg - CG_TO_REAR * math.sin(yaw)
        self.yaw = yaw
        self.vx = self.vy = self.yaw_rate = self.wheelspin = self.a_tyre = zero
        self.a_limit = zero + TYRE_MU * G
        self.rpm = zero + IDLE_RPM
        self.gear = 1


# Constants folded for the substep below.
_RATIO_TOTAL = tuple(r * FINAL_DRIVE for r in GEAR_RATIO)           # engine turns per wheel turn
_RPM_PER_MS = RAD_S_TO_RPM / WHEEL_RADIUS_REAR                     # rpm per m/s per unit ratio
_ACCEL_PER_NM = EFFICIENCY / (WHEEL_RADIUS_REAR * MASS)            # m/s^2 per N m at the wheels
_ENGINE_BRAKE_PER_RPM = ENGINE_BRAKE_NM / REV_MAX * _ACCEL_PER_NM


def car_advance(car, tan_steer, accel, brake, grip, rolling, dt, n_substeps=1,
                tyre_log=None, pose_log=None):
    """Advance `car` (a CarState) by n_substeps steps of dt s: kinematic bicycle + friction circle.

    Controls are held over the substeps: tan_steer = tan(steer * STEER_LOCK) (steer in [-1, 1],
    +1 = full left lock); accel and brake in [0, 1]; grip multiplies the tyre mu (1 on tarmac),
    rolling is the surface's rolling drag as a fraction of the weight.  Returns the largest
    a_tyre / a_limit of the substeps (1 = at the limit, sliding); if tyre_log is a list, each
    substep appends its (a_tyre, a_limit) to it, and if pose_log is, its (x, y, yaw, vx, vy).
    Each substep:

    1. Drag slows the body along its velocity (aero, not through the tyres).
    2. The engine (torque curve x throttle, gear, final drive) drives the rear wheels, at most
       what the rear axle's share of the grip can carry (the rest spins the wheels); brake,
       rolling drag and engine braking resist without ever reversing the car.  Brake and
       throttle combine, as in TORCS: both torques act, and a firm brake (up to 43 m/s^2) wins.
    3. The kinematic bicycle (reference point: the rear axle, which moves along the heading
       while the heading turns at u tan(delta) / L) says where the velocity should be after dt.
       The tyres must supply the acceleration that takes it there.  If that exceeds the
       friction circle |a| <= mu (g + downforce / m), they give the limit in the same direction
       (a sliding contact): the velocity then lags the heading and the car drifts (speedY != 0).
    4. While sliding, the heading turns with the velocity plus at most SLIDE_YAW_RATE more
       toward where the steering points: an over-driven car spins, a mildly sliding one recovers
       when the driver unwinds the steering.

    This is the simulator's hot path (10 cars x 10 substeps per compete-mode action), so it is
    plain Python floats, with locals instead of attributes and `a if a < b else b` instead of
    min/max (3x dearer); numpy would pay ~1 us per operation on one car's numbers.
    """
    sqrt, cos, sin, bisect_right = math.sqrt, math.cos, math.sin, bisect.bisect_right
    upshift, downshift, ratios = UPSHIFT_MS, DOWNSHIFT_MS, _RATIO_TOTAL
    torque_rpm, torque_nm, n_torque = TORQUE_RPM, TORQUE_NM, len(TORQUE_RPM)
    x, y, yaw, vx, vy, gear, wheelspin = car.x, car.y, car.yaw, car.vx, car.vy, car.gear, car.wheelspin
    inv_dt = 1.0 / dt
    drive_cmd = accel * _ACCEL_PER_NM
    rpm_launch = IDLE_RPM + accel * (LAUNCH_RPM - IDLE_RPM)
    launch_extra = rpm_launch - IDLE_RPM          # loop invariants, hoisted bit for bit
    drag_dt = DRAG_PER_MASS * dt
    resist_fixed = (brake * BRAKE_DECEL + rolling * G) * dt
    engine_brake = (1.0 - accel) * _ENGINE_BRAKE_PER_RPM * dt
    mu_g, mu_down = grip * (TYRE_MU * G), grip * (TYRE_MU * DOWNFORCE_PER_MASS)
    yaw_rate_per_u = tan_steer * (1.0 / WHEELBASE)
    grip_use = 0.0 * accel
    cos_yaw, sin_yaw = cos(yaw), sin(yaw)
    for _ in range(n_substeps):
        # 1. drag
        k = 1.0 - drag_dt * sqrt(vx * vx + vy * vy)
        vx, vy = vx * k, vy * k
        u = vx * cos_yaw + vy * sin_yaw                   # speed along the heading
        # 2. gearbox, engine (the clutch slips in first gear), driven-axle traction, resistances
        gear = gear + (u > upshift[gear]) - (u < downshift[gear])
        ratio = ratios[gear]
        rpm = (u + WHEELSPIN_S * wheelspin) * ratio * _RPM_PER_MS
        rpm_floor = IDLE_RPM + (gear == 1) * launch_extra
        rpm = rpm if rpm > rpm_floor else rpm_floor
        rpm = rpm if rpm < REV_MAX else REV_MAX
        i = bisect_right(torque_rpm, rpm)                 # the torque curve, interpolated
        if 0 < i < n_torque:
            x0, y0 = torque_rpm[i - 1], torque_nm[i - 1]
            torque = y0 + (rpm - x0) * (torque_nm[i] - y0) / (torque_rpm[i] - x0)
        else:
            torque = torque_nm[0] if i <= 0 else torque_nm[-1]
        a_drive = drive_cmd * torque * (rpm < REV_LIMIT) * ratio
        a_limit = mu_g + mu_down * u * u
        wheelspin = a_drive - a_limit * REAR_LOAD_SHARE
        wheelspin = wheelspin if wheelspin > 0.0 else 0.0
        u_free = u + (a_drive - wheelspin) * dt
        resist = resist_fixed + engine_brake * rpm * ratio
        u_target = u_free - (-resist if u_free < -resist else (resist if u_free > resist else u_free))
        # 3. kinematic bicycle, then the friction circle on what the tyres must give
        yaw_rate_kin = u_target * yaw_rate_per_u
        yaw_kin = yaw + yaw_rate_kin * dt
        cos_kin, sin_kin = cos(yaw_kin), sin(yaw_kin)
        ax = (u_target * cos_kin - vx) * inv_dt
        ay = (u_target * sin_kin - vy) * inv_dt
        a_request = sqrt(ax * ax + ay * ay)
        scale = a_limit / (a_request + 1e-12)
        scale = 1.0 if 1.0 < scale else scale
        vx_new, vy_new = vx + ax * scale * dt, vy + ay * scale * dt
        # 4. yaw: kinematic while the tyres hold; a bounded extra over the velocity's turn if not
        if scale < 1.0:
            turn = math.atan2(vx * vy_new - vy * vx_new, vx * vx_new + vy * vy_new) * inv_dt
            extra = yaw_rate_kin - turn
            extra = -SLIDE_YAW_RATE if extra < -SLIDE_YAW_RATE else (
                SLIDE_YAW_RATE if extra > SLIDE_YAW_RATE else extra)
            # not simply turn + extra: this order of operations is the one the committed
            # results were made with, and it rounds differently
            yaw_rate = yaw_rate_kin + ((turn + extra) - yaw_rate_kin)
            yaw = yaw + yaw_rate * dt
            cos_yaw, sin_yaw = cos(yaw), sin(yaw)
        else:                # the new heading is yaw_kin itself, whose cos and sin are known
            yaw_rate, yaw = yaw_rate_kin, yaw_kin
            cos_yaw, sin_yaw = cos_kin, sin_kin
        vx, vy = vx_new, vy_new
        x, y = x + vx * dt, y + vy * dt
        a_tyre = a_request * scale
        use = a_tyre / a_limit
        grip_use = grip_use if grip_use > use else use
        if tyre_log is not None:
            tyre_log.append((a_tyre, a_limit))
        if pose_log is not None:
            pose_log.append((x, y, yaw, vx, vy))
    car.x, car.y, car.yaw, car.vx, car.vy, car.yaw_rate = x, y, yaw, vx, vy, yaw_rate
    car.gear, car.rpm, car.wheelspin, car.a_tyre, car.a_limit = gear, rpm, wheelspin, a_tyre, a_limit
    return grip_use


def car_readings(car, steer):
    """SCR-style readings of the car itself, in SI units, at the CG and in the car's frame.

    Returns (x_cg, y_cg, speed_x, speed_y, wheel_spin, rpm): speed_x along the heading and
    speed_y to the left (m/s); wheel_spin the 4 wheels' spin (rad/s) in TORCS's order front
    right, front left, rear right, rear left, each from that wheel's own rolling speed (a turn
    spins the outer wheels faster), the rear ones plus wheelspin.
    """
    cos_yaw, sin_yaw = math.cos(car.yaw), math.sin(car.yaw)
    u = car.vx * cos_yaw + car.vy * sin_yaw
    w = -car.vx * sin_yaw + car.vy * cos_yaw              # rear axle's lateral (slip) velocity
    r = car.yaw_rate
    delta = steer * STEER_LOCK
    cos_d, sin_d = math.cos(delta), math.sin(delta)
    w_front = (w + r * WHEELBASE) * sin_d
    rear_slip = WHEELSPIN_S * car.wheelspin
    wheel_spin = ((((u + r * WHEEL_Y_FRONT) * cos_d + w_front) / WHEEL_RADIUS_FRONT),
                  (((u - r * WHEEL_Y_FRONT) * cos_d + w_front) / WHEEL_RADIUS_FRONT),
                  ((u + r * WHEEL_Y_REAR + rear_slip) / WHEEL_RADIUS_REAR),
                  ((u - r * WHEEL_Y_REAR + rear_slip) / WHEEL_RADIUS_REAR))
    return (car.x + CG_TO_REAR * cos_yaw, car.y + CG_TO_REAR * sin_yaw,
            u, w + r * CG_TO_REAR, wheel_spin, car.rpm)


# ---------------------------------------------------------------------------
# Sensors
# ---------------------------------------------------------------------------
# Rangefinder fans, degrees from the car's heading, positive to the left (counter-clockwise,
# the sense of steering +1 and of trackPos +1).
REFERENCE_ANGLES = (-45.0, -19.0, -12.0, -7.0, -4.0, -2.5, -1.7, -1.0, -0.5, 0.0,
                    0.5, 1.0, 1.7, 2.5, 4.0, 7.0, 12.0, 19.0, 45.0)    # the reference client's
SCR_ANGLES = tuple(float(a) for a in range(-90, 91, 10))               # the SCR server default
N_RANGEFINDERS = 19
RANGE_MAX = 200.0                          # m, SCR's rangefinder range
OPPONENT_SECTORS = 36                      # SCR opponents sensor: 10-degree sectors
OPPONENT_NONE = 200.0                      # m, its reading for an empty sector
MS_TO_KMH = 3.6


def rangefinder_fan(spec):
    """'reference', 'scr' or a sequence of 19 angles (degrees) -> float64 array of 19 angles."""
    if isinstance(spec, str):
        fans = {"reference": REFERENCE_ANGLES, "scr": SCR_ANGLES}
        if spec not in fans:
            raise ValueError(f"rangefinder_angles: expected 'reference', 'scr' or 19 angles in "
                             f"degrees, got {spec!r}")
        return np.array(fans[spec])
    try:
        angles = np.asarray(spec, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"rangefinder_angles: not a sequence of numbers: {spec!r}") from None
    if angles.shape != (N_RANGEFINDERS,):
        raise ValueError(f"rangefinder_angles: need {N_RANGEFINDERS} angles (the 29-value "
                         f"observation has 19 rangefinders), got shape {angles.shape}")
    if not np.all(np.isfinite(angles)) or np.any(np.abs(angles) > 180.0):
        raise ValueError(f"rangefinder_angles: angles must be finite degrees in [-180, 180], "
                         f"got {angles.tolist()}")
    return angles


def wrap_pi(a):
    """An angle in radians, wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


# The reference's scaling of each of the 29 values (angle / pi, track / 200, trackPos as is,
# speeds / 300, wheelSpinVel / 100, rpm / 10000).
OBS_SCALE = np.array([1 / math.pi] + [1 / RANGE_MAX] * N_RANGEFINDERS + [1.0]
                     + [1 / 300.0] * 3 + [1 / 100.0] * 4 + [1 / 10000.0])


def scaled_observation(angle, track, track_pos, speed_x, speed_y, speed_z, wheel_spin, rpm):
    """The reference's 29-vector (float32) from raw SCR readings (rad, m, km/h, rad/s, rpm)."""
    raw = np.empty(29)
    raw[0] = angle
    raw[1:20] = track
    raw[20:29] = (track_pos, speed_x, speed_y, speed_z, *wheel_spin, rpm)
    return (raw * OBS_SCALE).astype(np.float32)


# ---------------------------------------------------------------------------
# Compete mode: starting grid, scripted opponents, contact between cars (§4.2)
# ---------------------------------------------------------------------------
# TORCS 1.3.7's starting grid (raceinit.cpp, initStartingGrid), with its defaults, which apply
# on Aalborg (its file has no "Starting Grid" section): 2 columns; grid place i (0 = pole) is
# 10 + 10 (i // 2) + 5 (i % 2) m behind the start line; the columns stand at 1/3 and 2/3 of the
# width, the pole on the side of the inside of the first turn.
GRID_COLUMNS, GRID_TO_START_M, GRID_ROW_M, GRID_STAGGER_M = 2, 10.0, 10.0, 5.0


def starting_grid(track, n_cars):
    """(metres behind the start line, offset + left) of each grid place, pole first."""
    first_turn = next((seg.kind for seg in track.segments if seg.kind != "str"), "rgt")
    i = np.arange(n_cars)
    column = i % GRID_COLUMNS
    behind = GRID_TO_START_M + (i // GRID_COLUMNS) * GRID_ROW_M + column * GRID_STAGGER_M
    from_pole_side = track.width * (column + 1) / (GRID_COLUMNS + 1)
    to_right = from_pole_side if first_turn == "rgt" else track.width - from_pole_side
    return behind, to_right - 0.5 * track.width


class DriverSkill(NamedTuple):
    """One skill level of the scripted opponents (see ``ScriptedDrivers``).

    grip: the fraction of the tyres' grip (friction circle with downforce) the driver dares to
    use in corners; it sets the speed profile v(s) = sqrt(grip mu g / (|kappa| - grip mu D)).
    brake: the fraction of the grip it brakes with before corners (the profile's backward pass).
    top_kmh: the highest speed it dares anywhere (on the straights).
    reaction_s: its reaction time in Gipps's safe following speed behind a slower car.
    lane: its preferred line, as an index into the lanes across the track (0 = rightmost).
    """

    name: str
    grip: float
    brake: float
    top_kmh: float
    reaction_s: float
    lane: int


N_LANES = 5                  # lines across the track a driver chooses between
LANE_EDGE_M = 1.6            # the outer lanes' distance from the edges (a car is 1.94 m wide)
SKILLS = (   # name, grip, brake, top km/h, reaction s, lane; lap times: benchmarks/opponents.py
    DriverSkill("pro", 1.00, 0.80, 330.0, 0.30, 2),
    DriverSkill("semi-pro", 0.88, 0.70, 250.0, 0.40, 2),
    DriverSkill("amateur", 0.76, 0.60, 210.0, 0.50, 3),
    DriverSkill("rookie", 0.62, 0.50, 180.0, 0.60, 1),
    DriverSkill("novice", 0.50, 0.40, 150.0, 0.80, 2),
)
SKILL_NAMES = tuple(skill.name for skill in SKILLS)
PROFILE_DS = 1.0             # m, resolution of the speed profiles
# The look-ahead: a pure-pursuit point PURSUIT_M + PURSUIT_S * speed ahead along the lane.
PURSUIT_M, PURSUIT_S = 5.0, 0.45
# Traffic: cars within SIDE_M along the track count as alongside (a lane change is blocked);
# cars within LOOK_M + LOOK_S * speed ahead count for lane choice; a driver keeps FOLLOW_M of
# bumper-to-bumper gap behind the car it follows.  Lanes cost LANE_COST per metre away from
# the preferred lane, and the current lane is worth STAY_M of free road (no dithering).
SIDE_M, LOOK_M, LOOK_S, FOLLOW_M = CAR_LENGTH + 2.0, 30.0, 2.0, 3.0
LANE_COST, STAY_M, CLEAR_M = 4.0, 3.0, 0.8
MIRROR_S = 2.0               # a faster car behind counts as alongside this many s before it is
THROTTLE_GAIN = 0.5          # throttle per m/s below the target speed
CREEP_MS = 2.0               # speed at which a driver held up behind a stopped car edges out
CREEP_ROOM_M = 0.5           # the bumper gap it keeps while edging out
_TURN_RADIUS = WHEELBASE / math.tan(STEER_LOCK)               # 6.9 m at full lock


def _clip(a, lo, hi):
    """np.clip for small arrays, at a third of its cost."""
    return np.minimum(np.maximum(a, lo), hi)


def default_field(n):
    """Skill names of n opponents spread over the levels, fastest first."""
    return tuple(SKILL_NAMES[k * len(SKILLS) // n] for k in range(n))


def speed_profiles(track, grips, brakes, tops, offsets):
    """Target speeds (m/s) on lines at fixed offsets: array (len(grips), len(offsets), bins).

    Line curvature kappa / (1 - kappa d) at offset d from the axis; the corner speed is where
    grip * mu * (g + D v^2) = v^2 |kappa| (the grip limit with downforce D), capped at
    ``tops`` (m/s); a backward pass, twice around the loop, lowers each bin to what braking at
    brake * mu * (g + D v^2) can reach before the next bin.
    """
    n = int(math.ceil(track.length / PROFILE_DS))
    s = np.arange(n) * PROFILE_DS
    kappa = track.curvature_at(np.stack((s, s + PROFILE_DS)))                  # bin ends
    grips, brakes = np.asarray(grips, float)[:, None, None], np.asarray(brakes, float)
    line = np.abs(kappa[:, None, :] / (1.0 - kappa[:, None, :] * np.asarray(offsets)[:, None]))
    line = line.max(axis=0)[None]                                              # (1, lanes, n)
    down = grips * TYRE_MU * DOWNFORCE_PER_MASS
    with np.errstate(divide="ignore"):
        v2 = np.where(line > down, grips * TYRE_MU * G / (line - down), np.inf)
    v2 = np.minimum(v2, np.asarray(tops, float)[:, None, None] ** 2).reshape(-1, n)
    decel = np.repeat(brakes, len(offsets)) * TYRE_MU
    for i in list(range(n - 1, -1, -1)) * 2:
        nxt = v2[:, (i + 1) % n]
        v2[:, i] = np.minimum(v2[:, i], nxt + 2.0 * PROFILE_DS * decel * (G + DOWNFORCE_PER_MASS
                                                                          * nxt))
    return np.sqrt(v2).reshape(len(grips), len(offsets), n)


@functools.lru_cache(maxsize=4)
def _skill_profiles(track):
    """(lane offsets, speed profiles of every skill level on every lane), once per track."""
    half = max(0.5 * track.width - LANE_EDGE_M, 0.0)
    lanes = np.linspace(-half, half, N_LANES)
    table = speed_profiles(track, [k.grip for k in SKILLS], [k.brake for k in SKILLS],
                           [k.top_kmh / MS_TO_KMH for k in SKILLS], lanes)
    table.flags.writeable = False
    return lanes, table


class ScriptedDrivers:
    """The computer-driven cars of compete mode: one vectorised driver per opponent.

    Each control step, for every driver at once:

    1. Line: N_LANES lanes across the track.  For each lane, the free road ahead is the
       distance to the nearest car in the corridor between the driver's offset and that lane
       which is not pulling away (slower than the driver + 1 m/s); a lane with a car alongside
       in the band it would sweep (within SIDE_M along the track, or a faster car behind
       that would be there within MIRROR_S) cannot be taken.  The driver takes the
       lane with the most free road, less LANE_COST per metre from its preferred lane, plus
       STAY_M for the lane it is in: it pulls out to pass a slower or stopped car and goes
       back to its line afterwards.
    2. Speed: the skill's speed profile on that lane, read where the car will be at the end of
       the action, and, behind the nearest car in its path, Gipps's safe speed: the speed v
       from which reacting for T and braking at b stops within the gap plus the leader's own
       stopping distance at its hardest braking b_lead (the grip limit),
       v = -b T + sqrt((b T)^2 + 2 b gap + (b / b_lead) v_lead^2), b and T the skill's
       braking and reaction time: it can stop behind a car that stops however hard, so it
       never drives into one on purpose.
    3. Controls: pure pursuit of the lane's point PURSUIT_M + PURSUIT_S * speed ahead (from the
       rear axle: steer = atan(2 L y / l^2) / lock); throttle in proportion to the speed
       deficit; brake for the deceleration that reaches the target speed within the action.
    """

    def __init__(self, track, skills, control_dt):
        self.track, self.control_dt = track, control_dt
        self.skills = tuple(skills)
        self.lanes, table = _skill_profiles(track)
        self.profile = table[[SKILLS.index(k) for k in self.skills]]      # (drivers, lanes, n)
        self.n_bins = self.profile.shape[-1]
        self.pref = np.array([min(k.lane, N_LANES - 1) for k in self.skills])
        self.reaction = np.array([k.reaction_s for k in self.skills])
        self.decel = np.array([k.brake * TYRE_MU * G for k in self.skills])
        self.lane = self.pref.copy()

    def reset(self, offsets):
        """Start each driver in the lane nearest its grid place."""
        self.lane = np.abs(offsets[:, None] - self.lanes[None, :]).argmin(axis=1)

    def act(self, me, s, offset, v_along, half_across, x, y, yaw):
        """(steer, accel, brake) arrays for the drivers of cars ``me`` (indices into the rest).

        Arrays over all cars: s and offset (of the CG), v_along (speed along the track, m/s),
        half_across (half the car's extent across the track); x, y, yaw of the drivers' rear
        axles.
        """
        n_drv = len(me)
        length = self.track.length
        s_me, d_me, v_me = s[me], offset[me], v_along[me]
        ahead = (s[None, :] - s_me[:, None] + 0.5 * length) % length - 0.5 * length   # (D, N)
        ahead[np.arange(n_drv), me] = np.nan                                # not oneself
        look = PURSUIT_M + PURSUIT_S * np.abs(v_me)
        horizon = LOOK_M + LOOK_S * v_me
        closing_in = np.maximum(v_along - v_me[:, None], 0.0)                  # from behind
        near = (ahead < horizon[:, None]) & (ahead > -SIDE_M - MIRROR_S * closing_in)
        if near.any():
            lane, hold, lead, gap, reach = self._traffic(
                me, offset, v_along, half_across, d_me, v_me, ahead, look, horizon, closing_in)
        else:          # nobody near any driver: each takes its line, the road is clear
            self.lane = lane = self.pref
            hold = np.zeros(n_drv, bool)
            lead, gap, reach = np.zeros(n_drv, np.intp), np.full(n_drv, np.inf), half_across
        return self._drive(s_me, d_me, v_me, offset, v_along, look, lane, hold, lead, gap,
                           reach, x, y, yaw)

    def _traffic(self, me, offset, v_along, half_across, d_me, v_me, ahead, look, horizon,
                 closing_in):
        """Lane choice and the car to follow: (lane, hold, lead, gap, reach); see the class."""
        n_drv = len(me)
        # Where the driver will be across the track when it reaches each car, heading for each
        # lane: it moves over in about a pursuit distance (plus 4 m) of bumper-to-bumper road.
        along = ahead[:, None, :]                                                  # (D, 1, N)
        frac = _clip((along - CAR_LENGTH) / (look + 4.0)[:, None, None], 0.0, 1.0)
        lanes = self.lanes[None, :, None]
        d_then = d_me[:, None, None] + (lanes - d_me[:, None, None]) * frac        # (D, L, N)
        reach = half_across + (0.5 * CAR_WIDTH + CLEAR_M)           # both half widths + margin
        in_path = np.abs(offset - d_then) < reach                                  # (D, L, N)
        # alongside: in the band swept on the way to the lane, but not in our own band
        own = (np.abs(offset - d_me[:, None]) < reach)[:, None, :]
        swept = ((offset > np.minimum(d_me[:, None, None], lanes) - reach)
                 & (offset < np.maximum(d_me[:, None, None], lanes) + reach))
        closing_in = closing_in[:, None, :]
        # a car overlapping ours along the track and in our band blocks the lanes on its side
        toward = (np.abs(along) < CAR_LENGTH + 1.0) & (
            np.sign(offset - d_me[:, None])[:, None, :] == np.sign(lanes - d_me[:, None, None]))
        beside = (swept & (~own | toward) & (along < SIDE_M)
                  & (along > -SIDE_M - MIRROR_S * closing_in)).any(axis=2)
        horizon = horizon[:, None]
        in_lane = np.abs(offset - lanes) < reach                                   # (D, L, N)
        # a slower car in the lane, or on the way to it (unless at a standstill: then the way
        # out is the creep below)
        moving = (v_me >= CREEP_MS)[:, None, None]
        blocking = ((in_lane | (in_path & moving)) & (along > 0.0)
                    & (v_along < v_me[:, None] + 1.0)[:, None, :])
        free = np.minimum(np.where(blocking, along, np.inf).min(axis=2), horizon)
        lane_ids = np.arange(N_LANES)
        score = (free - LANE_COST * np.abs(self.lanes[None, :] - self.lanes[self.pref][:, None])
                 + STAY_M * (lane_ids[None, :] == self.lane[:, None]))
        rows = np.arange(n_drv)
        score[beside] = -np.inf
        best = score.argmax(axis=1)
        # boxed in: hold the present line (the profile of the nearest lane) until a lane frees
        hold = ~np.isfinite(score[rows, best])
        nearest = np.abs(d_me[:, None] - self.lanes[None, :]).argmin(axis=1)
        self.lane = np.where(hold, nearest, best)
        # the car to follow: nearest ahead in the chosen corridor, whatever its speed
        lead_along = np.where(in_path[rows, self.lane] & (ahead > 0.0), ahead, np.inf)
        lead = lead_along.argmin(axis=1)
        gap = lead_along[rows, lead] - CAR_LENGTH - FOLLOW_M
        return self.lane, hold, lead, gap, reach

    def _drive(self, s_me, d_me, v_me, offset, v_along, look, lane, hold, lead, gap, reach,
               x, y, yaw):
        """Target speed (profile, Gipps, creep) and the controls that pursue it; see the class."""
        rows = np.arange(len(s_me))
        b, react = self.decel, self.reaction
        v_lead = np.maximum(v_along[lead], 0.0)
        b_lead = TYRE_MU * (G + DOWNFORCE_PER_MASS * v_lead ** 2)  # the hardest it can stop
        v_safe = -b * react + np.sqrt((b * react) ** 2 + 2.0 * b * np.maximum(gap, 0.0)
                                      + b / b_lead * v_lead ** 2)
        bins = ((s_me + np.maximum(v_me, 0.0) * self.control_dt) / PROFILE_DS).astype(np.intp)
        v_target = self.profile[rows, lane, bins % self.n_bins]
        v_target = np.where(np.isfinite(gap), np.minimum(v_target, v_safe), v_target)
        # Held up at a standstill behind a car, with a lane clear of it: creep out at full lock
        # if there is the room to get by (at full lock the nose moves across by about
        # room^2 / (2 R), R the turning radius), else wait.
        target_d = np.where(hold, d_me, self.lanes[lane])
        creep = v_me < CREEP_MS
        if creep.any():
            lane_clear = np.abs(offset[lead] - target_d) >= reach[lead]
            room = np.maximum(gap + FOLLOW_M - CREEP_ROOM_M, 0.0)
            across = np.maximum(reach[lead] - CLEAR_M - np.abs(offset[lead] - d_me), 0.0)
            creep &= (lane_clear & np.isfinite(gap)
                      & (room * room >= 2.0 * _TURN_RADIUS * across))
            v_target = np.where(creep, np.maximum(v_target, CREEP_MS), v_target)
        # pure pursuit from the rear axle
        px, py, _ = self.track.point_at(s_me + look, target_d)
        dx, dy = px - x, py - y
        cos_yaw, sin_yaw = np.cos(yaw), np.sin(yaw)
        fwd, left = cos_yaw * dx + sin_yaw * dy, cos_yaw * dy - sin_yaw * dx
        steer = np.arctan(2.0 * WHEELBASE * left / (fwd * fwd + left * left)) / STEER_LOCK
        if creep.any():
            steer = np.where(creep, np.sign(target_d - d_me), steer)
        accel = (v_target - v_me) * THROTTLE_GAIN
        brake = (v_me - v_target) / (self.control_dt * BRAKE_DECEL)
        return _clip(steer, -1.0, 1.0), _clip(accel, 0.0, 1.0), _clip(brake, 0.0, 1.0)


# Contact.  A car is a CAR_LENGTH x CAR_WIDTH rectangle centred on its CG.  The broad phase
# uses circles about the rear axle (the reference point, whose velocity the state holds) that
# hold the whole rectangle; the narrow phase is the separating-axis test.
_HALF_L, _HALF_W = 0.5 * CAR_LENGTH, 0.5 * CAR_WIDTH
AXLE_RADIUS = math.hypot(CG_TO_REAR + _HALF_L, _HALF_W)      # 3.80 m: rear axle to a front corner
CG_RADIUS = math.hypot(_HALF_L, _HALF_W)                      # 2.46 m: CG to a corner
# Rear axles this far apart put the CGs more than 2 CG_RADIUS apart (each CG is CG_TO_REAR from
# its axle; the micrometre covers rounding): such a pair cannot touch, and needs no CG pose.
_APART_M = 2.0 * (CG_RADIUS + CG_TO_REAR) + 1e-6
RESTITUTION = 0.1            # of the closing speed along the contact normal (nearly inelastic)
# Damage points per N s of impulse, TORCS-like (its car-car rule is of this form): a 10 m/s
# rear-end costs each car about 630 points.
DAMAGE_PER_NS = 0.1
CONTACT_SLOP_M = 1e-3        # cars pushed apart are left this far apart
CONTACT_HOLD_M = 0.05        # a contact lasts while the cars stay closer than this


def rectangle_overlap(xa, ya, yawa, xb, yb, yawb):
    """Separating-axis test for two car rectangles centred at (xa, ya) and (xb, yb).

    Returns (depth, nx, ny): the smallest overlap of the two projections over the 4 axes (the
    cars' length and width directions), in m, and that axis as a unit normal pointing from a to
    b.  depth > 0 exactly when the rectangles overlap; pushing them depth apart along the
    normal separates them.
    """
    ca, sa, cb, sb = math.cos(yawa), math.sin(yawa), math.cos(yawb), math.sin(yawb)
    tx, ty = xb - xa, yb - ya
    best = (math.inf, 0.0, 0.0)
    for ux, uy in ((ca, sa), (-sa, ca), (cb, sb), (-sb, cb)):
        reach = (_HALF_L * (abs(ux * ca + uy * sa) + abs(ux * cb + uy * sb))
                 + _HALF_W * (abs(uy * ca - ux * sa) + abs(uy * cb - ux * sb)))
        along = ux * tx + uy * ty
        overlap = reach - abs(along)
        if overlap < best[0]:
            best = (overlap, ux, uy) if along >= 0.0 else (overlap, -ux, -uy)
    return best


def _cg_pose(x, y, yaw):
    """(x, y, yaw) of the CG, the centre of its rectangle, of a car whose rear axle is at x, y."""
    return x + CG_TO_REAR * math.cos(yaw), y + CG_TO_REAR * math.sin(yaw), yaw


def _near_cg_poses(xa, ya, yawa, xb, yb, yawb):
    """The broad phase for two cars given by their rear-axle poses: their CG poses if the CGs'
    circles meet (the rectangles may overlap), else None."""
    if math.hypot(xa - xb, ya - yb) >= _APART_M:
        return None
    cg_a, cg_b = _cg_pose(xa, ya, yawa), _cg_pose(xb, yb, yawb)
    if math.hypot(cg_a[0] - cg_b[0], cg_a[1] - cg_b[1]) >= 2.0 * CG_RADIUS:
        return None
    return cg_a, cg_b


def opponents_sensor(x, y, yaw, xs, ys):
    """SCR's 36-sector opponents sensor: nearest other car's centre distance per sector (m).

    As the SCR server computes it: the angle of each car seen from ours is measured from our
    heading CLOCKWISE (positive to the right, unlike the rangefinder angles here), wrapped to
    [-180, 180); sector k holds [-180 + 10 k, -170 + 10 k); cars at OPPONENT_NONE or farther are
    not seen, and an empty sector reads OPPONENT_NONE.  A plain loop: cheaper than numpy for
    nine cars.
    """
    out = [OPPONENT_NONE] * OPPONENT_SECTORS
    width = 2.0 * math.pi / OPPONENT_SECTORS
    for ox, oy in zip(np.asarray(xs, float).tolist(), np.asarray(ys, float).tolist()):
        dx, dy = ox - x, oy - y
        dist = math.hypot(dx, dy)
        if 0.0 < dist < OPPONENT_NONE:
            clockwise = (yaw - math.atan2(dy, dx) + math.pi) % (2.0 * math.pi)    # + 180 deg
            k = min(int(clockwise // width), OPPONENT_SECTORS - 1)
            if dist < out[k]:
                out[k] = dist
    return np.array(out)


def _rays_to_cars(x, y, yaw, angles_deg, ranges, xs, ys, yaws):
    """Rangefinder distances shortened to the nearest side of any car rectangle they meet."""
    a = yaw + np.radians(angles_deg)
    dx, dy = np.cos(a), np.sin(a)
    c, s = np.cos(yaws), np.sin(yaws)
    corner_x = xs + np.outer((1, 1, -1, -1), c * _HALF_L) - np.outer((1, -1, -1, 1), s * _HALF_W)
    corner_y = ys + np.outer((1, 1, -1, -1), s * _HALF_L) + np.outer((1, -1, -1, 1), c * _HALF_W)
    start = np.column_stack((corner_x.ravel(), corner_y.ravel()))        # 4 sides per car
    end_x, end_y = np.roll(corner_x, -1, axis=0).ravel(), np.roll(corner_y, -1, axis=0).ravel()
    side = np.column_stack((end_x, end_y)) - start
    n_rays, n_sides = len(a), len(start)
    hits = _ray_hits(x, y, np.repeat(dx, n_sides), np.repeat(dy, n_sides),
                     np.tile(start, (n_rays, 1)), np.tile(side, (n_rays, 1)), RANGE_MAX)
    return np.minimum(ranges, hits.reshape(n_rays, n_sides).min(axis=1))


# ---------------------------------------------------------------------------
# The environment
# ---------------------------------------------------------------------------
END_REASONS = ("off_track", "backwards", "no_progress", "max_steps", "max_laps")


def substeps(control_dt, physics_dt):
    """(n, dt): n equal physics substeps of dt <= physics_dt that fill one action.

    dt is physics_dt itself when it divides control_dt, so the physics is the same whatever the
    action rate (0.2 s = 10 x 0.02 s, bit for bit).
    """
    ratio = control_dt / physics_dt
    if abs(ratio - round(ratio)) < 1e-9:
        return max(1, round(ratio)), physics_dt
    n = math.ceil(ratio)
    return n, control_dt / n


@functools.lru_cache(maxsize=1)
def _aalborg():
    """Aalborg, built once per process and shared by every environment (it is read-only)."""
    return Track.aalborg()


class TorcsEnv(gym.Env):
    """TORCS-like racing on a real TORCS track (paper §3.3, §4.2), as a gymnasium environment.

    One car1-trb1 (kinematic bicycle with a friction-circle grip limit, see ``car_advance``)
    drives alone ("train" mode) or among ``n_opponents`` computer-driven ones ("compete" mode,
    below).  Each action is held for ``control_dt`` seconds (0.2 s, the rate of the TORCS build
    the reference implementation used), simulated in substeps of at most ``physics_dt``
    (0.02 s).

    ## Action space
    ``Box(low=[-1, 0, 0], high=[1, 1, 1], float32)``, the reference's order:

    | index | action | range | meaning |
    |---|---|---|---|
    | 0 | steer | [-1, 1] | -1 full right, +1 full left lock (21 degrees) |
    | 1 | accel | [0, 1] | throttle |
    | 2 | brake | [0, 1] | brake pedal; brake and throttle combine (both torques act), so a firm brake wins |

    Out-of-range values are clipped, as the reference did; a NaN or infinite component, or an
    action that is not 3 numbers, raises ValueError.  Gears shift automatically by speed.

    ## Observation space
    ``Box(29,) float32``, the reference's 29 values, each scaled as it did:

    | index | reading | raw unit | scaled |
    |---|---|---|---|
    | 0 | angle: track tangent minus car heading | rad, [-pi, pi] | / pi |
    | 1-19 | track: 19 rangefinders to the track edges | m, max 200; -1 all off the track | / 200 |
    | 20 | trackPos: 0 on the axis, +1 left edge, -1 right edge | - | as is |
    | 21-23 | speedX, speedY, speedZ at the CG, car frame (Z = 0, flat track) | km/h | / 300 |
    | 24-27 | wheelSpinVel, front right, front left, rear right, rear left | rad/s | / 100 |
    | 28 | rpm | rpm | / 10000 |

    Rangefinder angles (degrees from the heading, positive left): "reference" (default, the
    reference client's -45 ... 45), "scr" (-90 to 90 by 10) or any 19 angles.

    ## Reward
    Eq. 10 from ``reward.py`` with Vx = speedX in m/s (``reward_kwargs`` sets alpha, beta,
    gamma, literal_sin).  ``info["reward_terms"]`` holds each of its terms.  In compete mode,
    ``damage_penalty=True`` gives the reference implementation's -1 instead on a step where our
    damage rose; off by default, since the paper's reward is eq. 10 alone and its agent never
    trained among other cars.

    ## Episode end
    terminated (a true end, no bootstrapping): ``off_track`` (|trackPos| > 1), ``backwards``
    (cos(angle) < 0), ``no_progress`` (mean speed along the track under ``no_progress_kmh`` over
    the last ``no_progress_window_s`` seconds).  truncated (a time limit): ``max_steps`` (60000,
    the paper's), ``max_laps``.  ``info["end_reason"]`` names it.

    ## Starting state
    Training mode: on the start line (s = 0), on the axis, at rest, heading along the track,
    first gear; deterministic.  Compete mode: on the starting grid, behind the line (below).

    ## Info
    Raw SCR readings in physical units (angle, track, trackPos, speedX/Y/Z in km/h,
    wheelSpinVel, rpm, gear, distRaced, distFromStart, lap (completed laps), curLapTime,
    lastLapTime, racePos, opponents (36 sectors, m), damage), ``pose`` (x, y, yaw of the CG),
    ``reward_terms``, ``lap_times``, ``grip_use`` (the largest tyre acceleration / grip limit of
    the step's substeps, 1 = sliding) and, at the end, ``end_reason``.  In training mode
    racePos is 1, every opponents sector 200 and damage 0.

    ## Compete mode
    ``TorcsEnv(mode="compete", n_opponents=9, start_position=5, opponent_skills=None,
    opponents_see=False, damage_penalty=False, grid_jitter_m=0.2)`` (keywords only; passing
    any of them in training mode is an error):

    | option | meaning |
    |---|---|
    | n_opponents | computer-driven cars (§4.2: 9) |
    | start_position | our grid place, 1 = pole (§4.2: 5th, so 4 cars start ahead) |
    | opponent_skills | their skill names (``SKILL_NAMES``); default 2 pro, 2 semi-pro, 2 amateur, 2 rookie, 1 novice |
    | opponents_see | rangefinders also stop at other cars (SCR's see track edges only: False) |
    | damage_penalty | the reference's reward -1 when our damage rose |
    | grid_jitter_m | opponents' grid places jittered by up to this, along and across |

    The grid is TORCS's (``starting_grid``); ``reset(seed)`` shuffles which skill stands on
    which of the opponents' places (``self.opponent_skills``, in the order of
    ``opponent_poses``) and jitters them.  Race distance = laps * length + distFromStart,
    negative on the grid until the car first crosses the line, which starts lap 1 (lap counts
    completed laps); racePos is 1 + the number of opponents with a larger race distance.
    Contact: ``rectangle_overlap``, ``_safe_time``, ``_contact``.  Extra info keys:
    ``opponent_poses`` ((n, 3): x, y, yaw of each opponent's CG), ``race_distances`` ((n + 1,):
    ours first, then the opponents in that order), ``collisions`` (contact events of ours so
    far, one per contact that begins).  Opponents never end the episode; ours ends as in
    training mode (lap and max_laps count our laps).  ``opponent_lap_times`` lists their laps.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 5}

    def __init__(self, track=None, mode="train", *, control_dt=0.2, physics_dt=0.02,
                 max_steps=60000, max_laps=None, rangefinder_angles="reference",
                 reward_kwargs=None, no_progress_window_s=10.0, no_progress_kmh=5.0,
                 render_mode=None, render_view="track", render_size=600,
                 n_opponents=None, start_position=None, opponent_skills=None,
                 opponents_see=None, damage_penalty=None, grid_jitter_m=None):
        if mode not in ("train", "compete"):
            raise ValueError(f"mode must be 'train' or 'compete', got {mode!r}")
        self.track = self._load_track(track)
        self.mode = mode
        self._init_compete(n_opponents, start_position, opponent_skills, opponents_see,
                           damage_penalty, grid_jitter_m)
        for name, v in (("control_dt", control_dt), ("physics_dt", physics_dt),
                        ("no_progress_window_s", no_progress_window_s)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {v!r}")
        if physics_dt > 0.02 + 1e-12:
            raise ValueError(f"physics_dt must be at most 0.02 s, got {physics_dt!r}")
        if not (isinstance(no_progress_kmh, (int, float)) and no_progress_kmh >= 0):
            raise ValueError(f"no_progress_kmh must be a non-negative number, got "
                             f"{no_progress_kmh!r}")
        if not (isinstance(max_steps, (int, np.integer)) and max_steps > 0):
            raise ValueError(f"max_steps must be a positive integer, got {max_steps!r}")
        if max_laps is not None and not (isinstance(max_laps, (int, np.integer)) and max_laps > 0):
            raise ValueError(f"max_laps must be None or a positive integer, got {max_laps!r}")
        self.control_dt = float(control_dt)
        self._n_sub, self.physics_dt = substeps(self.control_dt, float(physics_dt))
        self.max_steps, self.max_laps = int(max_steps), max_laps
        self.angles_deg = rangefinder_fan(rangefinder_angles)
        self.reward_kwargs = dict(reward_kwargs or {})
        try:
            eq10.reward_terms(1.0, 0.1, 0.1, **self.reward_kwargs)
        except TypeError as e:
            raise ValueError(f"reward_kwargs: {e}") from None
        self._window = max(1, round(no_progress_window_s / self.control_dt))
        self._min_progress_m = no_progress_kmh / MS_TO_KMH * self._window * self.control_dt
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None, 'human' or 'rgb_array', got "
                             f"{render_mode!r}")
        if render_view not in ("track", "car"):
            raise ValueError(f"render_view must be 'track' or 'car', got {render_view!r}")
        self.render_mode, self.render_view = render_mode, render_view
        self.render_size = int(render_size)
        self.metadata = {**self.metadata, "render_fps": 1.0 / self.control_dt}

        self.action_space = spaces.Box(np.array([-1, 0, 0], np.float32),
                                       np.array([1, 1, 1], np.float32), dtype=np.float32)
        inf = np.inf
        low = np.array([-1] + [-1 / RANGE_MAX] * 19 + [-inf] * 8 + [0], np.float32)
        high = np.array([1] + [1] * 19 + [inf] * 8 + [1], np.float32)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self._half_width = self.track.width / 2.0
        self._no_opponents = np.full(OPPONENT_SECTORS, OPPONENT_NONE)   # copied into each info
        self._car = None
        self._renderer = None

    def _init_compete(self, n_opponents, start_position, opponent_skills, opponents_see,
                      damage_penalty, grid_jitter_m):
        """Check and store compete mode's options (all None, and unused, in training mode)."""
        options = dict(n_opponents=n_opponents, start_position=start_position,
                       opponent_skills=opponent_skills, opponents_see=opponents_see,
                       damage_penalty=damage_penalty, grid_jitter_m=grid_jitter_m)
        self._field = None
        if self.mode == "train":
            given = [k for k, v in options.items() if v is not None]
            if given:
                raise ValueError(f"{', '.join(given)}: compete-mode options, but mode='train'")
            return
        n = 9 if n_opponents is None else n_opponents
        if not (isinstance(n, (int, np.integer)) and 1 <= n <= 39):
            raise ValueError(f"n_opponents must be an integer in [1, 39], got {n_opponents!r}")
        start = 5 if start_position is None else start_position
        if not (isinstance(start, (int, np.integer)) and 1 <= start <= n + 1):
            raise ValueError(f"start_position must be an integer in [1, {n + 1}] (grid places "
                             f"of {n} opponents and ours), got {start_position!r}")
        names = default_field(n) if opponent_skills is None else tuple(opponent_skills)
        unknown = [k for k in names if k not in SKILL_NAMES]
        if len(names) != n or unknown:
            raise ValueError(f"opponent_skills must be {n} names from {list(SKILL_NAMES)}, got "
                             f"{opponent_skills!r}")
        jitter = 0.2 if grid_jitter_m is None else grid_jitter_m
        if not (isinstance(jitter, (int, float)) and 0 <= jitter <= 1.0):
            raise ValueError(f"grid_jitter_m must be a number in [0, 1] m, got {grid_jitter_m!r}")
        self.n_opponents, self.start_position = int(n), int(start)
        self.opponent_skill_names = names        # this order is shuffled by reset(seed)
        self.opponents_see, self.damage_penalty = bool(opponents_see), bool(damage_penalty)
        self.grid_jitter_m = float(jitter)
        self._skill_of = {k.name: k for k in SKILLS}
        self._grid_behind, self._grid_offset = starting_grid(self.track, n + 1)
        self._pairs = np.triu_indices(n + 1, k=1)

    @staticmethod
    def _load_track(track):
        if track is None:
            return _aalborg()
        if isinstance(track, Track):
            return track
        if isinstance(track, (str, bytes)) or hasattr(track, "__fspath__"):
            return Track.from_torcs_xml(track)
        raise ValueError(f"track must be None (Aalborg), a Track or a TORCS XML path, got "
                         f"{type(track).__name__}")

    # -- gymnasium API ---------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        """options (training mode only): ``start_s`` (m) starts the car that far along the
        track, on the axis, instead of on the start line (a lap is then one full track length
        of progress from there); ``start_speed_kmh`` starts it moving along the track at that
        speed, in the gear the automatic box would have chosen, instead of at rest."""
        super().reset(seed=seed)
        options = dict(options or {})
        start_s = options.pop("start_s", 0.0)
        start_speed = options.pop("start_speed_kmh", 0.0)
        if options:
            raise ValueError(f"reset: unknown options {sorted(options)}; "
                             "only 'start_s' and 'start_speed_kmh' exist")
        for name, v in (("start_s", start_s), ("start_speed_kmh", start_speed)):
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f"reset: {name} must be a finite number, got {v!r}")
        if start_speed < 0:
            raise ValueError(f"reset: start_speed_kmh must be >= 0, got {start_speed!r}")
        if (start_s or start_speed) and self.mode == "compete":
            raise ValueError("reset: start_s and start_speed_kmh are for training mode; "
                             "compete mode starts on the grid")
        self._time = 0.0
        self._steps = 0
        self._dist_raced = 0.0
        self._s = None
        self._piece = None          # the track piece the car was on, to start the next search
        self._laps = 0
        self._lap_start = 0.0
        self._lap_times = []
        self._progress = [0.0] * (self._window + 1)     # distRaced ring over the window
        self._on_track = True
        self._end_reason = None
        if self.mode == "compete":
            self._reset_field()
        else:
            x0, y0, heading0 = self.track.point_at(float(start_s), 0.0)
            self._car = CarState(float(x0), float(y0), float(heading0))
            if start_speed:
                v = start_speed / MS_TO_KMH
                self._car.vx, self._car.vy = v * math.cos(heading0), v * math.sin(heading0)
                self._car.gear = bisect.bisect_right(UPSHIFT_MS, v, 1, len(UPSHIFT_MS) - 1)
            self._start_s = 0.0     # laps count progress from the start point, not the line
            self._crossed = True
        obs, info = self._observe(0.0, 0.0)
        if self.render_mode == "human":
            self.render()
        return obs, info

    def step(self, action):
        if self._car is None:
            raise RuntimeError("call reset() before step()")
        steer, accel, brake = self._checked_action(action)
        # the surface under the car is read once per action, from the last observation
        if self._field is None:
            grip, rolling = ((1.0, ROLLING_RESISTANCE) if self._on_track
                             else (OFF_TRACK_GRIP, OFF_TRACK_ROLLING))
            grip_use = car_advance(self._car, math.tan(steer * STEER_LOCK), accel,
                                   brake, grip, rolling, self.physics_dt, self._n_sub)
        else:
            grip_use = self._advance_field(steer, accel, brake)
        self._time += self.control_dt
        self._steps += 1
        obs, info = self._observe(steer, grip_use)
        r = float(eq10.total(info["reward_terms"]))
        if self._field is not None and self.damage_penalty and info["damage"] > self._damage_seen:
            r = -1.0                                  # the reference's rule when damage rose
        if self._field is not None:
            self._damage_seen = info["damage"]
        terminated, truncated = self._episode_end(info)
        if self.render_mode == "human":
            self.render()
        return obs, r, terminated, truncated, info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode="
                            "'rgb_array' or 'human' to TorcsEnv")
            return None
        if self._renderer is None:
            self._renderer = TopDownRenderer(self.track, self.render_size, self.render_view)
        poses = [self._last_pose]
        if self._field is not None:
            poses += [tuple(p) for p in self._field["poses"][1:].tolist()]
        frame = self._renderer.draw(poses, self._last_rays)
        if self.render_mode == "rgb_array":
            return frame
        self._renderer.show(frame)
        return None

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -- the parts of a step ---------------------------------------------------------------
    @staticmethod
    def _checked_action(action):
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (3,):
            raise ValueError(f"action must be 3 numbers [steer, accel, brake], got shape "
                             f"{a.shape}")
        steer, accel, brake = a.tolist()
        if not (math.isfinite(steer) and math.isfinite(accel) and math.isfinite(brake)):
            name, v = next((n, v) for n, v in zip(("steer", "accel", "brake"), a.tolist())
                           if not math.isfinite(v))
            raise ValueError(f"action component {name} is {v}; it must be finite")
        return (-1.0 if steer < -1.0 else (1.0 if steer > 1.0 else steer),
                0.0 if accel < 0.0 else (1.0 if accel > 1.0 else accel),
                0.0 if brake < 0.0 else (1.0 if brake > 1.0 else brake))

    def _observe(self, steer, grip_use):
        car = self._car
        x, y, speed_x, speed_y, wheel_spin, rpm = car_readings(car, steer)
        yaw = wrap_pi(car.yaw)
        self._piece, s, offset, heading = self.track.locate(x, y, hint=self._piece)
        track_pos = offset / self._half_width
        angle = wrap_pi(heading - yaw)
        self._on_track = abs(track_pos) <= 1.0
        if self._on_track:
            ranges = self.track.rangefinders(x, y, yaw, self.angles_deg, RANGE_MAX,
                                             located=(self._piece, s, offset, heading))
        else:
            ranges = np.full(N_RANGEFINDERS, -1.0)           # SCR's reading off the track
        self._advance_progress(s)
        if self._field is not None:
            ranges = self._observe_field(x, y, yaw, s, offset, heading, speed_x, ranges)
        self._last_pose, self._last_rays = (x, y, yaw), (ranges, self.angles_deg)
        kmh_x, kmh_y = speed_x * MS_TO_KMH, speed_y * MS_TO_KMH
        terms = eq10.reward_terms(speed_x, angle, track_pos, **self.reward_kwargs)
        obs = scaled_observation(angle, ranges, track_pos, kmh_x, kmh_y, 0.0, wheel_spin, rpm)
        wheel_spin = np.array(wheel_spin)
        info = {
            "angle": angle, "track": ranges, "trackPos": track_pos,
            "speedX": kmh_x, "speedY": kmh_y, "speedZ": 0.0,
            "wheelSpinVel": wheel_spin, "rpm": rpm, "gear": car.gear,
            "distRaced": self._dist_raced, "distFromStart": s, "lap": self._laps,
            "curLapTime": self._time - self._lap_start,
            "lastLapTime": self._lap_times[-1] if self._lap_times else 0.0,
            "lap_times": list(self._lap_times),
            "racePos": 1, "opponents": self._no_opponents.copy(), "damage": 0.0,
            "pose": self._last_pose,
            "reward_terms": terms,
            "grip_use": grip_use,
        }
        if self._field is not None:
            info.update(self._field_info())
        return obs, info

    def _advance_progress(self, s):
        """distRaced (signed progress along the axis), laps and lap times from the new s."""
        length = self.track.length
        if self._s is not None:
            ds = (s - self._s + 0.5 * length) % length - 0.5 * length
            self._dist_raced += ds
            # the start line lies at race distance 0, L, 2 L ...; on a grid behind the line
            # (compete mode) the first crossing starts lap 1 and completes none
            race = self._dist_raced + self._start_s
            if race >= (self._laps + 1) * length or (self._start_s < 0.0 and race >= 0.0
                                                      and not self._crossed):
                line = (self._laps + 1) * length if self._crossed else 0.0
                t_cross = self._time - self.control_dt * (race - line) / ds
                if self._crossed:
                    self._lap_times.append(t_cross - self._lap_start)
                    self._laps += 1
                self._lap_start = t_cross
                self._crossed = True
        self._s = s
        self._progress[self._steps % len(self._progress)] = self._dist_raced

    def _episode_end(self, info):
        terminated = truncated = False
        reason = None
        if abs(info["trackPos"]) > 1.0:
            reason = "off_track"
        elif math.cos(info["angle"]) < 0.0:
            reason = "backwards"
        elif (self._steps >= self._window and self._dist_raced
              - self._progress[(self._steps - self._window) % len(self._progress)]
              < self._min_progress_m):
            reason = "no_progress"
        terminated = reason is not None
        if not terminated:
            if self.max_laps is not None and self._laps >= self.max_laps:
                reason = "max_laps"
            elif self._steps >= self.max_steps:
                reason = "max_steps"
            truncated = reason is not None
        if reason is not None:
            info["end_reason"] = reason
        return terminated, truncated

    # -- compete mode: the field of cars ---------------------------------------------------
    # Every car is a CarState advanced by car_advance, the very code of training mode, one car
    # at a time: numpy over all 10 cars would not be cheaper (it pays ~1 us per operation
    # whatever the array size, and a substep has ~70).
    def _reset_field(self):
        """Ours and the opponents on the starting grid, at rest; opponents' skills shuffled."""
        n, rng, length = self.n_opponents + 1, self.np_random, self.track.length
        names = [self.opponent_skill_names[k] for k in rng.permutation(self.n_opponents)]
        self.opponent_skills = tuple(names)             # in the order of opponent_poses
        ours = self.start_position - 1
        place = np.array([ours] + [p for p in range(n) if p != ours])    # grid place of each car
        jitter = rng.uniform(-self.grid_jitter_m, self.grid_jitter_m, (2, n))
        jitter[:, 0] = 0.0                                               # ours stands exactly
        s0 = -(self._grid_behind[place] + jitter[0])
        d0 = self._grid_offset[place] + jitter[1]
        cars = [CarState(*self.track.point_at(float(s), float(d)))
                for s, d in zip(s0.tolist(), d0.tolist())]
        drivers = ScriptedDrivers(self.track, [self._skill_of[k] for k in names], self.control_dt)
        drivers.reset(d0[1:])
        self._car = cars[0]
        self._start_s = float(s0[0])        # our race distance at the start (behind the line)
        self._crossed = False
        self._field = f = {
            "cars": cars, "drivers": drivers, "me": np.arange(1, n),
            "hints": [None] * n, "s": np.mod(s0, length), "race": s0.copy(),
            "next_line": np.zeros(n, np.int64), "laps": np.zeros(n, np.int64),
            "lap_start": np.zeros(n), "lap_times": [[] for _ in range(n)],
            "damage": np.zeros(n), "collisions": 0, "touching": set(),
        }
        self._damage_seen = 0.0
        self._pair_gaps()

    def _advance_field(self, steer, accel, brake):
        """One action for every car: opponents' drivers, then the physics, contact-safe.

        Cars in a pair that could touch within the action (see ``_safe_time``) advance in
        chunks of substeps, with a contact check after each; all others take the whole action
        in one call, since nothing can reach them.  Close cars that stay clear of each other
        take it in one call too, checked afterwards (``_advance_apart``).
        """
        f = self._field
        cars, state = f["cars"], f["state"]
        o_steer, o_accel, o_brake = f["drivers"].act(
            f["me"], f["s"], f["offset"], f["v_along"], f["half_across"],
            state[0, 1:], state[1, 1:], state[2, 1:])
        tan_steer = [math.tan(steer * STEER_LOCK)] + np.tan(o_steer * STEER_LOCK).tolist()
        accels, brakes = [accel] + o_accel.tolist(), [brake] + o_brake.tolist()
        on = f["on_track"].tolist()
        on[0] = self._on_track
        surface = [(1.0, ROLLING_RESISTANCE) if o else (OFF_TRACK_GRIP, OFF_TRACK_ROLLING)
                   for o in on]
        n_sub, dt = self._n_sub, self.physics_dt
        vx, vy = state[3], state[4]
        v_hi = float(np.hypot(vx, vy).max()) + 15.0     # no car gains 15 m/s within an action
        accel_bound = TYRE_MU * (G + DOWNFORCE_PER_MASS * v_hi ** 2) + DRAG_PER_MASS * v_hi ** 2
        i, j = self._pairs
        t_safe = self._safe_time(f["gap"], np.hypot(vx[i] - vx[j], vy[i] - vy[j]), accel_bound)
        unsafe = np.flatnonzero(t_safe < n_sub * dt)
        pairs = list(zip(i[unsafe].tolist(), j[unsafe].tolist()))
        close = {c for pair in pairs for c in pair}
        grip_use = 0.0
        for c, car in enumerate(cars):
            if c not in close:
                use = car_advance(car, tan_steer[c], accels[c], brakes[c],
                                  *surface[c], dt, n_sub)
                if c == 0:
                    grip_use = use
        controls = {c: (tan_steer[c], accels[c], brakes[c], *surface[c]) for c in close}
        apart = self._advance_apart(close, pairs, controls, accel_bound) if close else None
        if apart is not False and 0 in close:
            grip_use = apart
        remaining = n_sub if apart is False else 0
        while remaining:
            now = {c: (cars[c].x, cars[c].y, cars[c].yaw, cars[c].vx, cars[c].vy) for c in close}
            k = self._chunk(pairs, now, accel_bound, remaining)
            for c in close:
                use = car_advance(cars[c], *controls[c], dt, k)
                if c == 0 and use > grip_use:
                    grip_use = use
            remaining -= k
            self._resolve_contacts(pairs)
        # a last check over all pairs: an impulse may have sent a car toward one not checked
        gap = self._pair_gaps()
        near = np.flatnonzero(gap < 0.0)
        if len(near):
            self._resolve_contacts(list(zip(i[near].tolist(), j[near].tolist())))
            self._pair_gaps()
        return grip_use

    def _pair_gaps(self):
        """State arrays (x, y, yaw, vx, vy of every car) and the gaps between every pair's
        rear-axle circles, which hold the cars; kept in the field for the next action."""
        f = self._field
        state = np.array([(c.x, c.y, c.yaw, c.vx, c.vy) for c in f["cars"]]).T
        i, j = self._pairs
        f["state"] = state
        f["gap"] = np.hypot(state[0, i] - state[0, j], state[1, i] - state[1, j]) - 2.0 * AXLE_RADIUS
        return f["gap"]

    @staticmethod
    def _safe_time(gap, v_rel, accel_bound):
        """Time (s) before which a pair of cars cannot touch (arrays or floats).

        Within a substep a rear axle accelerates at most by the tyres' grip (with downforce)
        plus drag, accel_bound; over t (whole substeps) it strays at most accel_bound t^2 from
        the straight line at its present velocity.  So the pair cannot meet while
        v_rel t + 2 accel_bound t^2 < gap, gap being that between their rear-axle circles.
        """
        gap = np.maximum(gap, 0.0)
        return 2.0 * gap / (v_rel + np.sqrt(v_rel * v_rel + 8.0 * accel_bound * gap) + 1e-12)

    def _chunk(self, pairs, states, accel_bound, remaining):
        """Substeps (1 .. remaining) the cars of ``pairs`` can take before the next contact
        check: _safe_time over the pairs, from states[c] = (x, y, yaw, vx, vy) (plain floats)."""
        t = math.inf
        for a, b in pairs:
            xa, ya, _, vxa, vya = states[a]
            xb, yb, _, vxb, vyb = states[b]
            gap = math.hypot(xa - xb, ya - yb) - 2.0 * AXLE_RADIUS
            if gap <= 0.0:
                return 1
            v = math.hypot(vxa - vxb, vya - vyb)
            t = min(t, 2.0 * gap / (v + math.sqrt(v * v + 8.0 * accel_bound * gap)))
        return min(max(int(t / self.physics_dt), 1), remaining)

    def _advance_apart(self, close, pairs, controls, accel_bound):
        """The close cars' whole action in one pass, if no contact check would have acted.

        Each car takes all its substeps unchecked, logging them; then the checks of the
        chunked loop (same chunks, same pairs) are replayed on the log.  With no contact held
        from before and no pair overlapping at any check (the test of ``_resolve_contacts``),
        none of them would have pushed a car or begun a contact, so the result is bit for bit
        the chunked loop's: the grip use of ours (None if it is not close) is returned.  Otherwise the cars are put
        back as they were and False is returned, for the chunked loop to run.
        """
        cars, n_sub, dt = self._field["cars"], self._n_sub, self.physics_dt
        if self._field["touching"]:
            return False
        saved = {c: [getattr(cars[c], k) for k in CarState.__slots__] for c in close}
        start = {c: (cars[c].x, cars[c].y, cars[c].yaw, cars[c].vx, cars[c].vy) for c in close}
        logs = {c: [] for c in close}
        grip_use = None
        for c in close:
            use = car_advance(cars[c], *controls[c], dt, n_sub, pose_log=logs[c])
            if c == 0:
                grip_use = use
        done, now = 0, start
        while done < n_sub:
            done += self._chunk(pairs, now, accel_bound, n_sub - done)
            now = {c: logs[c][done - 1] for c in close}
            for a, b in pairs:
                near = _near_cg_poses(*now[a][:3], *now[b][:3])
                if near is not None and rectangle_overlap(*near[0], *near[1])[0] > 0.0:
                    for c, values in saved.items():
                        for k, v in zip(CarState.__slots__, values):
                            setattr(cars[c], k, v)
                    return False
        return grip_use

    def _resolve_contacts(self, pairs):
        """Push overlapping cars of ``pairs`` apart, with an inelastic impulse and damage.

        A pair is in contact from the check where the cars overlap until one where they are
        CONTACT_HOLD_M apart; a contact event of ours is one that begins.
        """
        f = self._field
        cars, before, touching = f["cars"], f["touching"], set()
        for sweep in range(8):
            pushed = False
            for a, b in pairs:
                ca, cb = cars[a], cars[b]
                near = _near_cg_poses(ca.x, ca.y, ca.yaw, cb.x, cb.y, cb.yaw)
                if near is None:
                    continue
                depth, nx, ny = rectangle_overlap(*near[0], *near[1])
                if sweep == 0 and (depth > 0.0 or ((a, b) in before and depth > -CONTACT_HOLD_M)):
                    touching.add((a, b))
                    if a == 0 and (a, b) not in before:
                        f["collisions"] += 1           # a new contact of ours
                if depth > 0.0:
                    self._contact(a, b, depth, nx, ny)
                    pushed = True
            if not pushed:
                break
        f["touching"] = touching

    def _contact(self, a, b, depth, nx, ny):
        """Separate cars a and b along the normal (a -> b); an impulse if they close in."""
        car_a, car_b = self._field["cars"][a], self._field["cars"][b]
        push = 0.5 * (depth + CONTACT_SLOP_M)
        car_a.x -= push * nx
        car_a.y -= push * ny
        car_b.x += push * nx
        car_b.y += push * ny
        closing = (car_a.vx - car_b.vx) * nx + (car_a.vy - car_b.vy) * ny
        if closing > 0.0:
            dv = 0.5 * (1.0 + RESTITUTION) * closing       # equal masses: each gets half
            car_a.vx -= dv * nx
            car_a.vy -= dv * ny
            car_b.vx += dv * nx
            car_b.vy += dv * ny
            hit = DAMAGE_PER_NS * MASS * dv
            self._field["damage"][[a, b]] += hit

    def _observe_field(self, x, y, yaw, s, offset, heading, speed_x, ranges):
        """Opponents' track positions, race distances and laps; our opponents sensor."""
        f, track, length = self._field, self.track, self.track.length
        rx, ry, ryaw, vx, vy = f["state"]
        cx, cy = rx + CG_TO_REAR * np.cos(ryaw), ry + CG_TO_REAR * np.sin(ryaw)
        hints = f["hints"]
        hints[0] = self._piece
        where = [(s, offset, heading)]
        for k, (xk, yk) in enumerate(zip(cx[1:].tolist(), cy[1:].tolist()), start=1):
            hints[k], sk, dk, hk = track.locate(xk, yk, hint=hints[k])
            where.append((sk, dk, hk))
        s_all, d_all, h_all = np.array(where).T
        ds = (s_all - f["s"] + 0.5 * length) % length - 0.5 * length
        race = f["race"] + ds
        race[0] = self._dist_raced + self._start_s          # ours, as _advance_progress has it
        f["s"], f["offset"], f["race"] = s_all, d_all, race
        self._count_laps(race, ds)
        rel = ryaw - h_all
        f["v_along"] = vx * np.cos(h_all) + vy * np.sin(h_all)
        f["half_across"] = _HALF_L * np.abs(np.sin(rel)) + _HALF_W * np.abs(np.cos(rel))
        f["on_track"] = np.abs(d_all) <= self._half_width
        poses = np.column_stack((cx, cy, _wrap(ryaw)))
        poses[0] = (x, y, yaw)
        f["poses"] = poses
        f["sensor"] = opponents_sensor(x, y, yaw, cx[1:], cy[1:])
        if self.opponents_see and ranges[0] >= 0.0:
            ranges = _rays_to_cars(x, y, yaw, self.angles_deg, ranges, cx[1:], cy[1:], ryaw[1:])
        return ranges

    def _count_laps(self, race, ds):
        """Opponents' lap counts and lap times (ours: _advance_progress), from race distance."""
        f, length = self._field, self.track.length
        line = f["next_line"] * length
        for k in (np.flatnonzero(race[1:] >= line[1:]) + 1).tolist():
            t_cross = self._time - self.control_dt * (race[k] - line[k]) / ds[k]
            if f["next_line"][k] >= 1:
                f["lap_times"][k].append(t_cross - f["lap_start"][k])
                f["laps"][k] += 1
            f["lap_start"][k] = t_cross
            f["next_line"][k] += 1

    def _field_info(self):
        f = self._field
        race = f["race"].copy()
        return {"racePos": 1 + int((race[1:] > race[0]).sum()), "opponents": f["sensor"],
                "damage": float(f["damage"][0]), "collisions": f["collisions"],
                "opponent_poses": f["poses"][1:].copy(), "race_distances": race}

    @property
    def opponent_lap_times(self):
        """Each opponent's completed lap times (s), in the order of opponent_poses."""
        return [list(t) for t in self._field["lap_times"][1:]]


class TopDownRenderer:
    """Top-down RGB frames with PIL (no display): track, cars, our car's rangefinder rays.

    view "track" shows the whole track north-up; view "car" a 120 m square centred on our car.
    Cars are CAR_LENGTH x CAR_WIDTH rectangles (drawn at least 10 px long): ours blue, any
    others orange, as in the paper's Figure 5.
    """

    GRASS, TARMAC, EDGE = (58, 110, 52), (96, 96, 100), (235, 235, 235)
    CAR, OTHER_CAR, RAY = (30, 90, 220), (245, 130, 30), (250, 200, 40)

    def __init__(self, track, size, view):
        from PIL import Image, ImageDraw     # only needed when rendering
        self._Image, self._ImageDraw = Image, ImageDraw
        self.track, self.size, self.view = track, size, view
        pts = np.concatenate([track.left, track.right])
        lo, hi = pts.min(0), pts.max(0)
        margin = 0.04 * float((hi - lo).max())
        self._origin = lo - margin
        self._scale = size / float((hi - lo).max() + 2 * margin)      # px per m, whole track
        self._background = None
        self._fig = None

    def _draw_track(self, draw, to_px, scale, near=None, radius=None):
        """The tarmac and its edges; with `near`, only the vertices within radius of it."""
        n = len(self.track.centerline)
        if near is None:
            runs = [np.r_[np.arange(n), 0]]
        else:
            d = np.hypot(*(self.track.centerline - near).T)
            keep = np.flatnonzero(d < radius)
            if len(keep) == 0:
                return
            runs = np.split(keep, np.flatnonzero(np.diff(keep) > 1) + 1)
            runs = [np.r_[run[0] - 1 if run[0] > 0 else n - 1, run, (run[-1] + 1) % n]
                    for run in runs]                      # one vertex more at each end
        half = self.track.width * scale / 2
        for run in runs:
            pts = to_px(self.track.centerline[run])
            draw.line([tuple(q) for q in pts], fill=self.TARMAC, width=max(1, round(2 * half)))
            for px, py in pts:                            # round joints, without PIL's gaps
                draw.ellipse((px - half, py - half, px + half, py + half), fill=self.TARMAC)
        for run in runs:
            for edge in (self.track.left, self.track.right):
                draw.line([tuple(q) for q in to_px(edge[run])], fill=self.EDGE,
                          width=max(1, round(0.3 * scale)))

    def draw(self, poses, rays):
        """An (size, size, 3) uint8 frame; poses: (x, y, yaw) of each car's CG, ours first."""
        x, y, yaw = poses[0]
        if self.view == "track":
            scale, origin = self._scale, self._origin

            def to_px(p):
                q = (np.asarray(p) - origin) * scale
                return np.column_stack([q[:, 0], self.size - q[:, 1]])
            if self._background is None:
                self._background = self._Image.new("RGB", (self.size, self.size), self.GRASS)
                self._draw_track(self._ImageDraw.Draw(self._background), to_px, scale)
            img = self._background.copy()
            draw = self._ImageDraw.Draw(img)
        else:
            scale = self.size / 120.0
            centre = np.array([x, y])

            def to_px(p):
                q = (np.asarray(p) - centre) * scale
                return np.column_stack([self.size / 2 + q[:, 0], self.size / 2 - q[:, 1]])
            img = self._Image.new("RGB", (self.size, self.size), self.GRASS)
            draw = self._ImageDraw.Draw(img)
            self._draw_track(draw, to_px, scale, near=centre, radius=120.0)
        ranges, angles_deg = rays
        if ranges[0] >= 0:                                   # off the track they read -1
            a = yaw + np.radians(angles_deg)
            ends = np.column_stack([x + ranges * np.cos(a), y + ranges * np.sin(a)])
            start = tuple(to_px([[x, y]])[0])
            for end in to_px(ends):
                draw.line([start, tuple(end)], fill=self.RAY, width=1)
        grow = max(1.0, 10.0 / (CAR_LENGTH * scale))        # at least 10 px long, to be seen
        hl, hw = grow * CAR_LENGTH / 2, grow * CAR_WIDTH / 2
        for k, (cx, cy, cyaw) in reversed(list(enumerate(poses))):     # ours on top
            c, s = math.cos(cyaw), math.sin(cyaw)
            corners = [(cx + c * dx - s * dy, cy + s * dx + c * dy)
                       for dx, dy in ((hl, hw), (hl, -hw), (-hl, -hw), (-hl, hw))]
            draw.polygon([tuple(p) for p in to_px(corners)],
                         fill=self.CAR if k == 0 else self.OTHER_CAR)
        return np.asarray(img, dtype=np.uint8)

    def show(self, frame):
        import matplotlib.pyplot as plt
        if self._fig is None:
            plt.ion()
            self._fig, ax = plt.subplots()
            ax.set_axis_off()
            self._im = ax.imshow(frame)
        else:
            self._im.set_data(frame)
        self._fig.canvas.draw_idle()
        plt.pause(0.001)

    def close(self):
        if self._fig is not None:
            import matplotlib.pyplot as plt
            plt.close(self._fig)
            self._fig = None


gym.register(id="TorcsAalborg-v0", entry_point="torcs_env:TorcsEnv")
