"""A stand-in for TORCS, the simulator of the paper's experiments (§3.3, "TORCS environment").

The paper drives a car in TORCS through the SCR server, which needs a patched build, a display
and a UDP link, runs in real time, and (§4.2) sometimes let a car sit stuck for 60000 steps.
This file replaces it with a pure numpy simulator on TORCS's own track geometry, fast enough to
train on a laptop CPU.

This part: the track. ``Track.aalborg()`` is TORCS 1.3.7's Aalborg main track (the paper's
training track), built from its segment table; ``Track.from_torcs_xml(path)`` reads any TORCS
track file. A track is a closed centreline polyline with its two edges, plus the queries the
car and the sensors need: ``project`` (pose -> arc length, lateral offset, tangent heading),
``point_at`` (the inverse) and ``rangefinders`` (exact ray / edge-polyline distances, the SCR
``track`` sensor).
"""
from __future__ import annotations

import bisect
import math
import re
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import NamedTuple

import numpy as np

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
        name = next((a.get("val") for a in root.iter("attstr")
                     if a.get("name") == "name"), None) or path.stem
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
        self.min_radius = min(min(seg.radius, seg.end_radius) for seg in segments
                              if seg.kind != "str") if any(seg.kind != "str" for seg in segments) \
            else math.inf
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

    def _global_locate(self, xs, ys):
        """Vectorised (piece, t, d) for arrays of points: over all pieces, smallest |d|."""
        xs, ys = np.atleast_1d(xs).astype(float), np.atleast_1d(ys).astype(float)
        c, n, dc, dn = self.centerline, self._normal, self._dc, self._dn
        idx, ts, ds = (np.empty(xs.shape, np.intp), np.empty(xs.shape), np.empty(xs.shape))
        chunk = max(1, 200_000 // len(c))
        for lo in range(0, len(xs), chunk):
            qx = xs[lo:lo + chunk, None] - c[:, 0]
            qy = ys[lo:lo + chunk, None] - c[:, 1]
            b = qx * dn[:, 1] - qy * dn[:, 0] + self._qk
            cc = qx * n[:, 1] - qy * n[:, 0]
            disc = b * b - 4.0 * self._qa * cc
            root = np.sqrt(np.maximum(disc, 0.0))
            den = np.where(b < 0.0, -b + root, -b - root)
            den[(den == 0.0) | (disc < 0.0)] = np.nan
            t = 2.0 * cc / den
            mx, my = n[:, 0] + t * dn[:, 0], n[:, 1] + t * dn[:, 1]
            d = ((qx - t * dc[:, 0]) * mx + (qy - t * dc[:, 1]) * my) / (mx * mx + my * my)
            ok = (t >= -1e-9) & (t <= 1.0 + 1e-9)
            score = np.where(ok, np.abs(d), np.inf)
            best = np.argmin(score, axis=1)
            rows = np.arange(len(best))
            found = np.isfinite(score[rows, best])
            # no piece contains the point (far off the track): fall back to the nearest vertex
            nearest = np.argmin(qx * qx + qy * qy, axis=1)
            best = np.where(found, best, nearest)
            t_best = np.where(found, t[rows, best], 0.0)
            d_best = np.where(found, d[rows, best],
                              qx[rows, best] * n[best, 0] + qy[rows, best] * n[best, 1])
            idx[lo:lo + chunk], ts[lo:lo + chunk], ds[lo:lo + chunk] = best, t_best, d_best
        return idx, np.clip(ts, 0.0, 1.0), ds

    def locate(self, x, y, hint=None):
        """(piece index, s, offset, heading) of point (x, y); see ``project``.

        With ``hint`` (the piece index this returned for the same car at its previous step) the
        search walks from that piece, so a call costs a few microseconds; it falls back to a
        search over every piece when the walk does not settle or the point is more than a
        track width off the axis.
        """
        x, y = float(x), float(y)
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"project: position must be finite, got ({x}, {y})")
        found = None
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
            idx, ts, ds = self._global_locate(x, y)
            found = (int(idx[0]), float(ts[0]), float(ds[0]))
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
        """Vectorised ``project`` (no hint) for arrays of points: (s, offset, heading) arrays."""
        idx, t, d = self._global_locate(xs, ys)
        s = (self._s_ext[idx] + t * self._ds[idx]) % self.length
        heading = _wrap(self._h_ext[idx] + t * (self._h_ext[idx + 1] - self._h_ext[idx]))
        return s, d, heading

    def _piece_at(self, s):
        s = np.mod(np.asarray(s, dtype=float), self.length)
        i = np.clip(np.searchsorted(self._s_ext, s, side="right") - 1, 0, len(self.s) - 1)
        return i, (s - self._s_ext[i]) / self._ds[i]

    def point_at(self, s, offset=0.0):
        """(x, y, heading) at arc length s (wrapped modulo length) and lateral offset (+ left).

        Scalars give floats, arrays give arrays (broadcast together).
        """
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

    def _build_ray_grid(self, cell):
        """A uniform grid whose cells list the edge segments near them.

        A ray is sampled every ``cell`` metres, at cell/2, 3 cell/2, ...; every point of the
        ray lies within cell/2 of a sample, so a segment the ray crosses passes within cell/2
        of the grid cell holding some sample. Each segment is therefore listed in every cell
        that it meets once the cell is grown by cell/2 on every side; a ray then only needs the
        segments of the cells its samples fall in, and the answer is exact.
        """
        a = np.concatenate((self.left, self.right))
        b = np.concatenate((np.roll(self.left, -1, axis=0), np.roll(self.right, -1, axis=0)))
        self._edge_a, self._edge_e = a, b - a
        margin = 0.5 * cell
        lo = np.minimum(a, b).min(axis=0) - margin - cell
        hi = np.maximum(a, b).max(axis=0) + margin + cell
        nx, ny = (np.ceil((hi - lo) / cell).astype(int) + 1)
        cell_ids, seg_ids = [], []
        for k in range(len(a)):
            (ax, ay), (bx, by) = a[k], b[k]
            i0, j0 = np.floor((np.minimum(a[k], b[k]) - margin - lo) / cell).astype(int)
            i1, j1 = np.floor((np.maximum(a[k], b[k]) + margin - lo) / cell).astype(int)
            ii, jj = np.meshgrid(np.arange(i0, i1 + 1), np.arange(j0, j1 + 1), indexing="ij")
            ii, jj = ii.ravel(), jj.ravel()
            hit = _segment_meets_boxes(ax, ay, bx, by,
                                       lo[0] + ii * cell - margin, lo[0] + (ii + 1) * cell + margin,
                                       lo[1] + jj * cell - margin, lo[1] + (jj + 1) * cell + margin)
            cell_ids.append(ii[hit] * ny + jj[hit])
            seg_ids.append(np.full(hit.sum(), k))
        cell_ids, seg_ids = np.concatenate(cell_ids), np.concatenate(seg_ids)
        order = np.lexsort((seg_ids, cell_ids))
        cell_ids, self._grid_segs = cell_ids[order], seg_ids[order]
        self._grid_count = np.bincount(cell_ids, minlength=nx * ny)
        self._grid_start = np.concatenate(([0], np.cumsum(self._grid_count)[:-1]))
        self._grid_lo, self._grid_cell, self._grid_shape = lo, cell, (nx, ny)
        self._ray_samples = {}

    def rangefinders(self, x, y, yaw, angles_deg, max_range=200.0):
        """Distance (m) along each ray to its first crossing of either edge, or max_range.

        Rays start at (x, y) at angles ``angles_deg`` relative to ``yaw`` (degrees, + = left,
        counter-clockwise). Distances are exact ray-segment intersections with the ``left`` and
        ``right`` polylines; other cars are not seen (as in SCR). Off the track the distances
        are still geometric (SCR's -1 off the track is the environment's business).
        """
        x, y, yaw = float(x), float(y), float(yaw)
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw)):
            raise ValueError(f"rangefinders: pose must be finite, got ({x}, {y}, {yaw})")
        angles = yaw + np.radians(np.asarray(angles_deg, dtype=float))
        if angles.ndim != 1:
            raise ValueError(f"rangefinders: angles_deg must be 1-D, got shape {angles.shape}")
        dx, dy = np.cos(angles), np.sin(angles)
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
        out = np.full(len(angles), float(max_range))
        if total == 0:
            return out
        ends = np.cumsum(count)
        pos = np.arange(total) + np.repeat(self._grid_start[cells] - (ends - count), count)
        seg = self._grid_segs[pos]
        ray = np.repeat(ray, count)
        dist = _ray_hits(x, y, dx[ray], dy[ray], self._edge_a[seg], self._edge_e[seg], max_range)
        np.minimum.at(out, ray, dist)
        return out


def _segment_meets_boxes(ax, ay, bx, by, x0, x1, y0, y1):
    """Whether segment a-b meets each axis-aligned box [x0, x1] x [y0, y1] (slab clipping)."""
    t_lo, t_hi = np.zeros_like(x0), np.ones_like(x0)
    for p, e, lo, hi in ((ax, bx - ax, x0, x1), (ay, by - ay, y0, y1)):
        if e == 0.0:
            inside = (p >= lo) & (p <= hi)
            t_hi = np.where(inside, t_hi, -1.0)
            continue
        ta, tb = (lo - p) / e, (hi - p) / e
        t_lo = np.maximum(t_lo, np.minimum(ta, tb))
        t_hi = np.minimum(t_hi, np.maximum(ta, tb))
    return t_lo <= t_hi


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
