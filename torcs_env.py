"""TORCS as the paper uses it (§3.3, §4.2): a numpy stand-in built on TORCS's own data.

- Track: the geometry TORCS builds from a track file's segments; §4.2's Aalborg is embedded.
- Car: TORCS's car1-trb1, an understeering kinematic bicycle whose tyres cannot pass a friction
  ellipse (a car driven too fast drifts, §4.2); calibrated on real TORCS (benchmarks/real_torcs.py).
- Sensors (§3.3, Table 1): SCR's readings and the reference implementation's 29 values, in
  SCR's conventions (rangefinder angles clockwise; trackPos and steering +1 to the left).
- Opponents (§4.2's "9 other competitors"): TORCS's grid, computer-driven cars, contact.
- TorcsEnv (gymnasium): train mode alone, compete mode among the opponents (start_position 5:
  §4.2 sets ours 5th), eq. 10 plus a steering cost (reward.py); registered as TorcsAalborg-v0.
"""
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

import reward

# ---- Track: TORCS's segment table, the centreline and edges it builds, queries on them -------
class Segment(NamedTuple):
    """A TORCS segment, SI units: "str" (length ``lg``) or "lft" / "rgt" (``radius``,
    ``end_radius`` = radius unless a spiral, ``arc`` > 0 rad, a spiral's ``steps``)."""
    name: str
    kind: str
    lg: float = 0.0
    radius: float = 0.0
    end_radius: float = 0.0
    arc: float = 0.0
    steps: int = 1

    def pieces(self):
        """(length m, signed curvature 1/m, + left) of the constant-radius arcs TORCS builds
        (track4.cpp): a spiral is ``steps`` equal arcs, radii evenly from radius to end_radius,
        scaled to turn ``arc``; one step is one arc at radius, mean radius x arc long."""
        if self.kind == "str":
            return [(self.lg, 0.0)]
        side = 1.0 if self.kind == "lft" else -1.0
        radii = np.linspace(self.radius, self.end_radius, self.steps)
        step = 0.5 * (self.radius + self.end_radius) * self.arc / self.steps
        if self.steps > 1:
            step *= self.arc / float(np.sum(step / radii))
        return [(step, side / r) for r in radii.tolist()]

# TORCS 1.3.7 Aalborg: "Main Track" / "Track Segments" of tracks/road/aalborg/aalborg.xml in
# Debian's torcs-data 1.3.7 (Free Art licence), in file order: straights (name, lg m), arcs
# (name, direction, radius m, arc deg). The line is at the start of "10"; the loop is clockwise.
AALBORG_WIDTH_M = 10.0
AALBORG_SEGMENTS = tuple(
    Segment(e[0], "str", lg=e[1]) if len(e) == 2 else
    Segment(e[0], e[1], radius=e[2], end_radius=e[2], arc=math.radians(e[3])) for e in (
        ("10", 120.0), ("11", 59.94125), ("20", "rgt", 12.192, 45), ("22", "rgt", 12.192, 30),
        ("30", 20.00), ("32", 71.44), ("40", "rgt", 192.024, 15), ("50", 27.432),
        ("60", "lft", 15.24, 90), ("70", 68.58), ("80", "rgt", 15.24, 135), ("90", 45.72),
        ("100", "rgt", 12.192, 90), ("110", "lft", 36.576, 45), ("120", 6.096),
        ("130", "lft", 12.192, 90), ("140", 18.3873), ("150", "lft", 36.576, 40),
        ("160", "rgt", 274.32, 20), ("170", 15.576), ("171", 6.0), ("172", 15.0),
        ("180", "rgt", 18.288, 90), ("190", "rgt", 626.364, 27), ("200", "rgt", 374.904, 15),
        ("210", 131.304), ("215", 15.0), ("220", "rgt", 12.192, 90), ("230", 27.432),
        ("240", "rgt", 164.592, 30), ("250", 36.576), ("260", "lft", 64.008, 52),
        ("270", "lft", 15.24, 90), ("280", 192.024), ("290", "rgt", 39.624, 80),
        ("300", "rgt", 15.24, 100), ("310", "lft", 15.24, 95), ("320", 54.864),
        ("330", "rgt", 131.064, 45), ("340", 30.48), ("350", "lft", 123.444, 17),
        ("360", 60.96), ("370", "rgt", 15.24, 45), ("372", "rgt", 15.24, 126), ("380", 48.768),
        ("390", "lft", 66.92901, 104), ("400", 58.434202), ("403", 120.0)))
# TORCS (params.cpp) reads each attnum in SI; a number without a unit is SI (an arc in rad).
TORCS_UNITS = {"m": 1.0, "ft": 0.304801, "feet": 0.304801, "km": 1000.0, "cm": 0.01, "mm": 0.001,
               "in": 0.0254, "inch": 0.0254, "inches": 0.0254, "rad": 1.0, "deg": math.pi / 180}
TORCS_DEFAULT_WIDTH_M = 15.0          # track4.cpp's width when "Main Track" gives none
SEGMENT_LISTS = {3: "segments", 4: "Track Segments"}   # Header "version" -> "Main Track"'s list
MAX_CHORD_DEG, MAX_CHORD_M = 2.0, 2.0  # arcs are drawn as chords this fine, vertices on the arc
MAX_CLOSURE_FRACTION, MAX_CLOSURE_DEG = 0.01, 2.0  # a loop missing its start by more is none
# The DOCTYPE (its entities name absent files) and entity references are cut: no other file opens
_DOCTYPE = re.compile(rb"<!DOCTYPE(?:[^\[>]|\[.*?\])*>", re.S)
_ENTITY_REF = re.compile(rb"&(?!(?:amp|lt|gt|quot|apos|#\d+|#x[0-9a-fA-F]+);)[A-Za-z_:][\w.:-]*;")

def _check(ok, message):
    if not ok:
        raise ValueError(message)

def _child(section, tag, name):
    return next((el for el in section.findall(tag) if el.get("name") == name), None)

def _attstr(section, name, default=None):
    el = _child(section, "attstr", name)
    return default if el is None else el.get("val")

def _attnum(section, name, where, default=None):
    """<attnum name=...> of ``section`` in SI units (required if no default)."""
    el = _child(section, "attnum", name)
    if el is None:
        _check(default is not None, f"{where}: missing numeric attribute '{name}'")
        return default
    raw, unit = el.get("val"), el.get("unit")
    try:
        value = float(raw)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: attribute '{name}' has non-numeric value {raw!r}") from None
    _check(math.isfinite(value) and unit in (None, *TORCS_UNITS), f"{where}: attribute "
           f"'{name}' is not finite or has an unknown unit ({raw!r}, unit {unit!r})")
    return value * TORCS_UNITS.get(unit, 1.0)

def _segment(el, step_length, where):
    """A Segment from its <section>, or None without a type (TORCS skips those)."""
    kind = _attstr(el, "type")
    if kind is None:
        return None
    if kind == "str":
        lg = _attnum(el, "lg", where)
        _check(lg > 0, f"{where}: straight length lg must be > 0, got {lg}")
        return Segment(el.get("name"), kind, lg=lg)
    _check(kind in ("lft", "rgt"), f"{where}: unknown segment type {kind!r} (expected str, lft "
           "or rgt)")
    radius = _attnum(el, "radius", where)
    end_radius, arc = _attnum(el, "end radius", where, default=radius), _attnum(el, "arc", where)
    _check(min(radius, end_radius, arc) > 0, f"{where}: radius, end radius and arc must be > 0, "
           f"got {radius}, {end_radius}, {arc}")
    steps = 1
    if radius != end_radius and _attstr(el, "profil", "spline") == "spline":
        # track4.cpp: "profil steps", else one per "profil steps length" (segment's, else main's)
        steps = int(_attnum(el, "profil steps", where, default=1.0))
        step_length = _attnum(el, "profil steps length", where, default=step_length)
        if steps == 1 and step_length > 0:
            steps = int(0.5 * (radius + end_radius) * arc / step_length) + 1
    return Segment(el.get("name"), kind, radius=radius, end_radius=end_radius, arc=arc,
                   steps=max(steps, 1))

def read_torcs_track(path):
    """(segments, width, name) of a TORCS track file's main track (format 3 or 4)."""
    path = Path(path)
    try:
        root = ET.fromstring(_ENTITY_REF.sub(b"", _DOCTYPE.sub(b"", path.read_bytes(), count=1)))
    except ET.ParseError as e:
        raise ValueError(f"{path}: not a well-formed TORCS XML file ({e})") from None
    header = _child(root, "section", "Header")
    version = 4 if header is None else int(_attnum(header, "version", f"{path}: Header", 4.0))
    _check(version in SEGMENT_LISTS, f"{path}: track format version {version} is not supported "
           "(3 or 4)")
    main = _child(root, "section", "Main Track")
    _check(main is not None, f"{path}: no 'Main Track' section")
    seg_list = _child(main, "section", SEGMENT_LISTS[version])
    _check(seg_list is not None, f"{path}: 'Main Track' has no '{SEGMENT_LISTS[version]}' section")
    where = f"{path}: 'Main Track'"
    step_length = _attnum(main, "profil steps length", where, default=0.0)
    segments = [_segment(el, step_length, f"{path}: segment {el.get('name')!r}")
                for el in seg_list.findall("section")]
    name = path.stem if header is None else _attstr(header, "name", path.stem)
    width = _attnum(main, "width", where, default=TORCS_DEFAULT_WIDTH_M)
    return [seg for seg in segments if seg is not None], width, name

def _wrap(angle):
    return (angle + np.pi) % (2.0 * np.pi) - np.pi          # radians, to [-pi, pi)

class Track:
    """A closed, flat TORCS track of constant width. Metres; the line is at arc length s = 0,
    at (0, 0), heading +x; cars drive toward increasing s; offsets + left (trackPos +1 on the
    left edge), headings anticlockwise. Between vertices i and i+1 (on TORCS's arcs), P(s, d) =
    c(t) + d n(t), centre c and left normal n linear in t = (s - s_i) / (s_i+1 - s_i): the edges
    are exactly d = +-width / 2 and ``project`` inverts ``point_at``. A loop that misses its
    start (TORCS's, by up to 0.26 m) is closed by spreading the miss over s. Attributes: name,
    length, width, segments, closure_gap_m, min_radius; per vertex (the first not repeated)
    centerline, left, right (N, 2), s, heading, curvature (N,)."""
    WALK_STEPS = 8            # pieces a search from a car's last piece tries at most

    def __init__(self, segments, width, name="track", source=None):
        where = source or name
        self.name, self.width, self.segments = name, float(width), tuple(segments)
        _check(self.segments and self.width > 0,
               f"{where}: no segments, or width {width} is not > 0")
        lengths, curvs = [], []              # chords of the constant-radius pieces
        for length, curv in (p for seg in self.segments for p in seg.pieces()):
            n = 1 if curv == 0 else max(1, math.ceil(abs(curv) * length / math.radians(
                MAX_CHORD_DEG) - 1e-9), math.ceil(length / MAX_CHORD_M - 1e-9))
            lengths += [length / n] * n
            curvs += [curv] * n
        ds, curv = np.array(lengths), np.array(curvs)
        heading = np.concatenate(([0.0], np.cumsum(curv * ds)))     # unwrapped, at vertices
        mid = 0.5 * (heading[:-1] + heading[1:])
        chord = ds * np.sinc(curv * ds / (2.0 * np.pi))    # of an arc: 2 R sin(turn / 2)
        xy = np.concatenate(([[0.0, 0.0]], np.cumsum(
            chord[:, None] * np.column_stack((np.cos(mid), np.sin(mid))), axis=0)))
        s = np.concatenate(([0.0], np.cumsum(ds)))
        self.length, self.closure_gap_m = float(s[-1]), float(np.hypot(*xy[-1]))
        turn_error = heading[-1] - 2.0 * math.pi * round(heading[-1] / (2.0 * math.pi))
        _check(not (self.closure_gap_m > MAX_CLOSURE_FRACTION * self.length or abs(turn_error)
               > math.radians(MAX_CLOSURE_DEG)), f"{where}: the loop does not close: it misses its "
               f"start by {self.closure_gap_m:.2f} m and {math.degrees(turn_error):.2f} deg "
               f"(limits: {MAX_CLOSURE_FRACTION:.0%} of length, {MAX_CLOSURE_DEG})")
        xy -= (s / self.length)[:, None] * xy[-1]
        heading -= s / self.length * turn_error
        normal = np.column_stack((-np.sin(heading), np.cos(heading)))
        self.min_radius = 1.0 / max(np.abs(curv).max(), 1e-12)
        if 0.5 * self.width >= self.min_radius:
            raise ValueError(f"{where}: half the width ({0.5 * self.width} m) is not less than "
                             f"the tightest radius ({self.min_radius:.2f} m): the edges fold")
        self.s, self.curvature = s[:-1], curv
        self.centerline, self.heading = xy[:-1], _wrap(heading[:-1])
        self.left = self.centerline + 0.5 * self.width * normal[:-1]
        self.right = self.centerline - 0.5 * self.width * normal[:-1]
        # piece i, vertex i to i+1 (the last back to 0): centre c and left normal n at its start
        # and their changes dc, dn to its end, as rows cx, cy, dcx, dcy, nx, ny, dnx, dny
        c, n = xy, normal
        self._pieces = np.vstack((c[:-1].T, np.diff(c, axis=0).T, n[:-1].T, np.diff(n, axis=0).T))
        self._piece_rows = list(zip(*self._pieces.tolist()))     # as plain floats
        self._s_list, self._ds = self.s.tolist(), ds
        self._h0, self._dh = heading[:-1], np.diff(heading)
        # the edges (left, then right) as segments a -> a + e (rows ax, ay, ex, ey), their circles
        a = np.concatenate((self.left, self.right))
        e = np.concatenate((np.roll(self.left, -1, axis=0), np.roll(self.right, -1, axis=0))) - a
        self._edges = np.vstack((a.T, e.T))
        self._edge_mid, self._edge_half = a + 0.5 * e, 0.5 * np.hypot(e[:, 0], e[:, 1])

    @classmethod
    @functools.lru_cache(maxsize=1)
    def aalborg(cls):
        """TORCS 1.3.7's Aalborg, from the embedded table; built once and shared (read-only)."""
        return cls(AALBORG_SEGMENTS, AALBORG_WIDTH_M, "aalborg", "aalborg.xml (torcs-data 1.3.7)")

    @classmethod
    def from_torcs_xml(cls, path):
        """A TORCS track file's main track as TORCS builds it, but flat and of one width."""
        return cls(*read_torcs_track(path), str(path))

    def _solve(self, i, px, py):
        """(t, d) of point P = (px, py) in piece i, P = c + t dc + d (n + t dn), inside for 0 <=
        t <= 1 (NaN: no t). With q = P - c, cross(q - t dc, n + t dn) = 0 is a quadratic a t^2
        + b t + c = 0 (a = 0 on straights) whose root near -c / b is the piece's."""
        cx, cy, dcx, dcy, nx, ny, dnx, dny = self._piece_rows[i]
        qx, qy = px - cx, py - cy
        a = -(dcx * dny - dcy * dnx)
        b = (qx * dny - qy * dnx) - (dcx * ny - dcy * nx)
        c = qx * ny - qy * nx
        disc = b * b - 4.0 * a * c
        den = -b - math.copysign(math.sqrt(max(disc, 0.0)), b)    # the stable root's form
        if disc < 0.0 or den == 0.0:
            return math.nan, math.nan
        t = 2.0 * c / den
        mx, my = nx + t * dnx, ny + t * dny                       # d: q - t dc along n + t dn
        return t, ((qx - t * dcx) * mx + (qy - t * dcy) * my) / abs(complex(mx, my)) ** 2

    def _find(self, px, py, hint):
        """(piece, t, d) of point (px, py): walking from piece ``hint``, else searching."""
        i = hint
        for _ in range(self.WALK_STEPS if hint is not None else 0):
            t, d = self._solve(i, px, py)
            if -1e-9 <= t <= 1.0 + 1e-9:
                if abs(d) <= self.width:
                    return i, min(max(t, 0.0), 1.0), d
                break
            if math.isnan(t):
                break
            # on to the piece holding the arc length these coordinates point to (or the next)
            j = bisect.bisect_right(self._s_list, (self._s_list[i] + t * self._ds[i])
                                    % self.length) - 1
            i = j if j != i else (i + (1 if t > 1.0 else -1)) % len(self.s)
        # Near the axis, piece i holds P when P is ahead of the normal through vertex i and
        # behind that through i+1: cross(P - c_i, n_i) = (P - c_i) . tangent_i turns + to -.
        cx, cy, _, _, nx, ny, _, _ = self._pieces
        ahead = (px - cx) * ny - (py - cy) * nx >= 0.0
        found = [(i, *self._solve(i, px, py)) for i in np.flatnonzero(ahead & ~np.roll(ahead, -1))]
        found = [(i, t, d) for i, t, d in found if -1e-9 <= t <= 1.0 + 1e-9]
        if found:
            i, t, d = min(found, key=lambda f: abs(f[2]))
            return int(i), min(max(t, 0.0), 1.0), d
        i = int(np.argmin(np.hypot(px - cx, py - cy)))           # in no piece: the nearest vertex
        return i, 0.0, (px - cx[i]) * nx[i] + (py - cy[i]) * ny[i]

    def locate(self, x, y, hint=None):
        """(piece, s, offset, heading) arrays of points (x, y); hint: each one's last piece (if
        none, or nothing found within a track width from it, the loop is searched)."""
        xs, ys = np.asarray(x, float).ravel().tolist(), np.asarray(y, float).ravel().tolist()
        hints = [None] * len(xs) if hint is None else np.asarray(hint).tolist()
        piece, t, d = (np.array(v) for v in zip(*map(self._find, xs, ys, hints)))
        return (piece, (self.s[piece] + t * self._ds[piece]) % self.length, d,
                _wrap(self._h0[piece] + t * self._dh[piece]))

    def project(self, x, y):
        """(s in [0, length), offset (m, + left), the axis's heading) of point(s) (x, y)."""
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        if not np.all(np.isfinite(x) & np.isfinite(y)):
            raise ValueError(f"project: position must be finite, got ({x}, {y})")
        out = self.locate(x.ravel(), y.ravel())[1:]
        return tuple(float(v[0]) if x.ndim == 0 else v.reshape(x.shape) for v in out)

    def _piece_at(self, s):
        s = np.mod(np.asarray(s, dtype=float), self.length)
        i = np.searchsorted(self.s, s, side="right") - 1     # s >= 0 = s[0], so i >= 0
        return i, (s - self.s[i]) / self._ds[i]

    def point_at(self, s, offset=0.0):
        """(x, y, heading) at arc length s (modulo length), offset (m, + left); broadcast."""
        i, t = self._piece_at(s)
        cx, cy, dcx, dcy, nx, ny, dnx, dny = self._pieces[:, i]
        x, y = cx + t * dcx + offset * (nx + t * dnx), cy + t * dcy + offset * (ny + t * dny)
        heading = _wrap(self._h0[i] + t * self._dh[i]) + 0.0 * x       # shaped as x
        return (float(x), float(y), float(heading)) if np.ndim(x) == 0 else (x, y, heading)

    def curvature_at(self, s):
        """Signed curvature 1/R (1/m, + left) at arc length s; 0 on straights."""
        k = self.curvature[self._piece_at(s)[0]]
        return float(k) if np.ndim(k) == 0 else k

    def rangefinders(self, x, y, yaw, angles_deg, max_range=200.0):
        """Distance (m) along each ray from (x, y) to the first edge, at most max_range; SCR's
        angles_deg, CLOCKWISE from the heading yaw (-45 looks 45 degrees left); cars unseen."""
        rays = yaw - np.radians(angles_deg)                    # anticlockwise, as yaw
        near = np.hypot(*(self._edge_mid - (x, y)).T) <= max_range + self._edge_half
        ax, ay, ex, ey = self._edges[:, near]                  # the edges within range
        dx, dy = np.cos(rays)[:, None], np.sin(rays)[:, None]
        wx, wy = ax - x, ay - y            # ray (x, y) + r d meets edge a + u e (0 <= u <= 1)
        with np.errstate(divide="ignore", invalid="ignore"):  # where a - (x, y) = r d - u e
            den = dx * ey - dy * ex
            r, u = (wx * ey - wy * ex) / den, (wx * dy - wy * dx) / den
        r[~((r >= 0.0) & (np.abs(u - 0.5) <= 0.5))] = np.inf     # misses; NaN (parallel) too
        return r.min(axis=1, initial=float(max_range))

def load_track(spec):
    """'aalborg' (the embedded table) or the path of a TORCS track XML file."""
    return Track.aalborg() if spec == "aalborg" else Track.from_torcs_xml(spec)

# ---- Car: TORCS's car1-trb1 as a kinematic bicycle with a friction-ellipse grip limit ---------
# car1-trb1 (SCR's car) as the reference's TORCS build has it (its car1-trb1.xml; comments name
# its sections). CALIBRATED: fitted to that TORCS by benchmarks/real_torcs.py (its report says how).
CAR_LENGTH, CAR_WIDTH = 4.52, 1.94          # Car: body length, width (m)
MASS = 1150.0                               # Car: mass (kg), fuel included
CG_TO_FRONT, CG_TO_REAR = 1.22, 1.42        # Front/Rear Axle: xpos (m from the CG)
WHEELBASE = CG_TO_FRONT + CG_TO_REAR        # 2.64 m
STEER_LOCK = math.radians(21.0)             # Steer: steer lock
STEER_SPEED = math.radians(360.0)           # Steer: max steer speed (rad/s; steer.cpp's limit)
# The grip: an ellipse in g x (1 + downforce / weight), along the heading and across it
GRIP_ALONG, GRIP_ACROSS = 2.9, 1.6  # CALIBRATED on stops, corners and step steers (TORCS mu: 1.92)
SLIDING_GRIP = 0.8       # CALIBRATED on the same: the share kept past the ellipse
GRIP_SPINNING = 1.7      # CALIBRATED on launches: a spinning tyre's drive
# The turn (car_advance's step 3): u tan(delta) / effective_wheelbase, capped by yaw_limit
UNDERSTEER_MS, POWER_UNDERSTEER = 90.0, 1.7             # CALIBRATED on step steers
YAW_LIMIT_RAD_S, YAW_LIMIT_POWER_S_PER_M = 1.3, 0.03    # CALIBRATED on step steers
FRONT_LOCK_BRAKE, FRONT_LOCK_BRAKE_AT_FULL_THROTTLE = 1.0, 0.6   # CALIBRATED on braked steers
REAR_SLIP_S2, REAR_SLIP_LAG_S = 0.002, 0.05   # CALIBRATED on fast steers: rear slip r u^2 s^2
WHEEL_RADIUS_FRONT = 0.5 * 18 * 0.0254 + 0.255 * 0.40     # 18" rim + 255/40 tyre: 0.331 m
WHEEL_RADIUS_REAR = 0.5 * 18 * 0.0254 + 0.330 * 0.30      # 18" rim + 330/30 tyre: 0.328 m
WHEEL_Y_FRONT, WHEEL_Y_REAR = 0.84, 0.80    # Wheels: ypos (half tracks, m)
REAR_LOAD_SHARE = CG_TO_FRONT / WHEELBASE   # RWD: the driven axle's static share of the weight
FRONT_TURN_SHARE = CG_TO_REAR / WHEELBASE   # the front tyres' share of a turn's force
# Engine: torque at 0, 1000, ..., 10000 rpm
TORQUE_NM = (100.0, 160.0, 190.0, 280.0, 350.0, 405.0, 443.0, 465.0, 483.0, 415.0, 360.0)
REV_LIMIT, REV_MAX, IDLE_RPM = 9152.0, 10000.0, 900.0     # Engine: revs limiter, maxi, tickover
GEAR_RATIO = (0.0, 3.0, 1.9, 1.4, 1.1, 0.9, 0.77)         # Gearbox: 1st-6th (index = gear)
FINAL_DRIVE = 4.5                           # Rear Differential: ratio
EFFICIENCY = 0.95 * 0.9625     # Gearbox: gears' efficiency (0.94-0.983), Rear Differential's
# The reference client's gearbox (index = gear): up as listed, down 10 km/h lower (not to hunt)
UPSHIFT_MS = tuple(v / 3.6 for v in (0, 50, 80, 110, 140, 170, math.inf))
DOWNSHIFT_MS = tuple(v / 3.6 for v in (0, -math.inf, 40, 70, 100, 130, 160))
LAUNCH_RPM = 4000.0      # in first gear the clutch slips, engine at IDLE + accel (LAUNCH - IDLE)
SHIFT_S = 0.15                              # Gearbox: shift time, without drive
# Brakes: the pedal's torque (pressure x piston area x pad mu x disc radius) asks 43 m/s^2, past
# the tyres: full brake is grip-limited (no ABS); past the grip along, the wheels lock.
BRAKE_DECEL = 35.0       # CALIBRATED on brakes of 0.1-0.5 from 60 and 100 km/h
BRAKE_TORQUE_DECEL = 43.0     # the pedal's full torque, as a deceleration (m/s^2; no ABS)
# a braked wheel turns slower than it rolls by BRAKE_SLIP x / (1 - x + BRAKE_SLIP x), x the
# pedal's torque over the grip along (the rear: REAR_BRAKE_SLIP of that)
BRAKE_SLIP, REAR_BRAKE_SLIP = 0.08, 0.33       # CALIBRATED on the brake alone from 60-150 km/h
ENGINE_BRAKE_NM = 34.0     # CALIBRATED on coast-downs: engine drag torque at REV_MAX
# Aerodynamics as simuv2 computes it, per (m/s)^2: drag 0.645 Cx A of the body (Cx 0.345, A
# 1.92 m^2) plus the wings' 1.23 area sin(angle) (0.25 m^2 at 6 deg, 0.7 m^2 at 14 deg); lift
# 0.69 + 0.70 times the ground effect at the static ride heights (about 1.41) + 4 x the wings'.
_WINGS = 0.25 * math.sin(math.radians(6)) + 0.7 * math.sin(math.radians(14))
DRAG_PER_MASS = (0.645 * 0.345 * 1.92 + 1.23 * _WINGS) / MASS
DOWNFORCE_PER_MASS = ((0.69 + 0.70) * 1.41 + 4 * 1.23 * _WINGS) / MASS
G = 9.81
ROLLING_RESISTANCE = 0.015                  # tarmac: rolling drag as a fraction of weight
OFF_TRACK_GRIP, OFF_TRACK_ROLLING = 0.6, 0.12    # grass/sand past the edges (|trackPos| > 1)
SLIDE_YAW_RATE = 1.0     # rad/s past the velocity's turn: spins a car over-driven at full lock
WHEELSPIN_S = 0.5        # driven wheels' slip speed (m/s) per m/s^2 of drive not passed on
RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)
SCR_RPM_PER_RPM = 10.0 / RAD_S_TO_RPM      # SCR's "rpm" is 10 x the engine's rad/s (1.047 x rpm)

class CarState:
    """One car, placed by its REAR AXLE's centre (the bicycle's pivot; the CG is CG_TO_REAR
    ahead): (x, y), world velocity (vx, vy), yaw (rad, anticlockwise from +x), yaw_rate; steer
    the front wheels' angle / lock; rear_slip (m/s, + left); wheelspin, the drive the rear
    tyres did not pass on; shifting, s left of a gear change; a_limit, the last cornering limit."""
    __slots__ = ("x", "y", "yaw", "vx", "vy", "yaw_rate", "rear_slip", "gear", "rpm",
                 "wheelspin", "a_limit", "shifting", "steer")

    def __init__(self, x_cg, y_cg, yaw, speed=0.0):
        """CG at (x_cg, y_cg), heading yaw, moving along it at speed (m/s) in the box's gear."""
        self.x, self.y = x_cg - CG_TO_REAR * math.cos(yaw), y_cg - CG_TO_REAR * math.sin(yaw)
        self.yaw, self.yaw_rate, self.rear_slip, self.shifting, self.steer = yaw, 0.0, 0.0, 0.0, 0.0
        self.vx, self.vy = speed * math.cos(yaw), speed * math.sin(yaw)
        self.gear = bisect.bisect_right(UPSHIFT_MS, speed, 1, len(UPSHIFT_MS) - 1)
        self.rpm, self.wheelspin, self.a_limit = IDLE_RPM, 0.0, GRIP_ACROSS * G

    @property
    def pose(self):
        """(x, y, yaw) of the CG, the centre of the car's rectangle."""
        return (self.x + CG_TO_REAR * math.cos(self.yaw),
                self.y + CG_TO_REAR * math.sin(self.yaw), self.yaw)

def automatic_gear(gear, u):
    """The gear the box picks at speed u (m/s) along the heading, from ``gear`` (1-6)."""
    return gear + 1 if u > UPSHIFT_MS[gear] else gear - 1 if u < DOWNSHIFT_MS[gear] else gear

def effective_wheelbase(u, accel=0.0):
    """The understeering car turns at u tan(delta) / effective_wheelbase (u in m/s)."""
    return WHEELBASE * (1.0 + (1.0 + POWER_UNDERSTEER * accel) * (u / UNDERSTEER_MS) ** 2)

def front_lock_brake(accel):
    """The brake that locks the front wheels at throttle accel."""
    return FRONT_LOCK_BRAKE + (FRONT_LOCK_BRAKE_AT_FULL_THROTTLE - FRONT_LOCK_BRAKE) * accel

def yaw_limit(accel, brake, u):
    """The front tyres' limit on the turn (rad/s): lower under power and braking."""
    unlocked = 1.0 - (brake / front_lock_brake(accel)) ** 2
    unlocked = unlocked * (unlocked > 0.0)          # 0 past the lock (floats or arrays alike)
    return YAW_LIMIT_RAD_S * unlocked / (1.0 + YAW_LIMIT_POWER_S_PER_M * accel * u)

def car_advance(car, steer, accel, brake, dt, grip=1.0, rolling=ROLLING_RESISTANCE):
    """Advance ``car`` one substep of dt s: steer in [-1, 1] (+1 full left), accel and brake in
    [0, 1]; grip scales the tyres' mu (1 on tarmac), rolling is the surface's drag per weight.
    Returns the grip used (1: on the ellipse, sliding). Steps 0-4 are marked below."""
    turn_most = STEER_SPEED * dt / STEER_LOCK      # 0. the front wheels turn at most this far
    car.steer = steer = car.steer + min(max(steer - car.steer, -turn_most), turn_most)
    drag = 1.0 - DRAG_PER_MASS * math.hypot(car.vx, car.vy) * dt    # 1. air drag on the body
    vx, vy = car.vx * drag, car.vy * drag
    u = vx * math.cos(car.yaw) + vy * math.sin(car.yaw)          # speed along the heading
    car.shifting = max(car.shifting - dt, 0.0)     # 2. drive: torque curve x throttle, gear,
    gear = automatic_gear(car.gear, u)             # final drive, none for SHIFT_S after a shift
    if gear != car.gear:
        car.gear, car.shifting = gear, SHIFT_S
    ratio = GEAR_RATIO[car.gear] * FINAL_DRIVE
    rpm_floor = IDLE_RPM + (accel * (LAUNCH_RPM - IDLE_RPM) if car.gear == 1 else 0.0)
    rpm = (u + WHEELSPIN_S * car.wheelspin) * ratio * RAD_S_TO_RPM / WHEEL_RADIUS_REAR
    car.rpm = rpm = min(max(rpm, rpm_floor), REV_MAX)
    # m/s^2 per N m at the engine: through the drivetrain to the rear wheels, over the mass
    per_nm = ratio * EFFICIENCY / (WHEEL_RADIUS_REAR * MASS)
    i = min(int(rpm / 1000.0), len(TORQUE_NM) - 2)      # the torque curve, interpolated
    torque = TORQUE_NM[i] + (rpm / 1000.0 - i) * (TORQUE_NM[i + 1] - TORQUE_NM[i])
    a_drive = accel * torque * per_nm if rpm < REV_LIMIT and not car.shifting else 0.0
    weight = grip * (G + DOWNFORCE_PER_MASS * u * u)          # per mass, times the surface's
    a_along, a_across = GRIP_ALONG * weight, GRIP_ACROSS * weight
    # the rear axle's share of the grip passes the drive on; the rest spins the wheels
    car.wheelspin = max(a_drive - REAR_LOAD_SHARE * GRIP_SPINNING * weight, 0.0)
    u_free = u + (a_drive - car.wheelspin) * dt
    # brake, rolling drag, engine braking and the steered front tyres' pull (last substep's
    # turn) slow the car, never reversing it; with the throttle both act: a firm brake wins
    engine_brake = (1.0 - accel) * ENGINE_BRAKE_NM * rpm / REV_MAX * per_nm
    steer_drag = abs(u * car.yaw_rate * math.tan(steer * STEER_LOCK)) * FRONT_TURN_SHARE
    resist = (brake * BRAKE_DECEL + rolling * G + engine_brake + steer_drag) * dt
    u_target = u_free - min(max(u_free, -resist), resist)
    # 3. the bicycle: the velocity after dt. The heading turns at the understeering rate, eased
    # toward the front tyres' limit, r / sqrt(1 + (r / r_max)^2); the rear axle follows, slips out
    yaw_rate = u_target * math.tan(steer * STEER_LOCK) / effective_wheelbase(u, accel)
    r_max = yaw_limit(accel, brake, u)
    yaw_rate = yaw_rate / math.sqrt(1.0 + (yaw_rate / r_max) ** 2) if r_max > 0.0 else 0.0
    yaw_kin = car.yaw + yaw_rate * dt
    slip = -REAR_SLIP_S2 * yaw_rate * u_target * u_target        # the rear axle's, to the left
    car.rear_slip += (slip - car.rear_slip) * min(dt / REAR_SLIP_LAG_S, 1.0)
    ax = (u_target * math.cos(yaw_kin) - car.rear_slip * math.sin(yaw_kin) - vx) / dt
    ay = (u_target * math.sin(yaw_kin) + car.rear_slip * math.cos(yaw_kin) - vy) / dt
    # the tyres must supply that acceleration: within the friction ellipse, else (or locked
    # by the pedal's torque) SLIDING_GRIP of the limit in its direction
    cos_yaw, sin_yaw = math.cos(car.yaw), math.sin(car.yaw)
    use = math.hypot((ax * cos_yaw + ay * sin_yaw) / a_along,
                     (ay * cos_yaw - ax * sin_yaw) / a_across)       # 1 on the ellipse
    locked = brake * BRAKE_TORQUE_DECEL > a_along       # the pedal's torque beats the tyres
    scale = SLIDING_GRIP / max(use, SLIDING_GRIP) if locked or use > 1.0 else 1.0
    vx_new, vy_new = vx + ax * scale * dt, vy + ay * scale * dt
    if scale < 1.0:   # 4. sliding, §4.2's "drifting" (its wrong-way exits): the heading turns
        # with the velocity, plus at most SLIDE_YAW_RATE toward the steering (a spin if over-
        # driven; a mild slide recovers as it unwinds)
        turn = math.atan2(vx * vy_new - vy * vx_new, vx * vx_new + vy * vy_new) / dt
        yaw_rate = turn + min(max(yaw_rate - turn, -SLIDE_YAW_RATE), SLIDE_YAW_RATE)
    car.yaw, car.yaw_rate, car.vx, car.vy = car.yaw + yaw_rate * dt, yaw_rate, vx_new, vy_new
    car.x, car.y, car.a_limit = car.x + vx_new * dt, car.y + vy_new * dt, a_across
    return min(use, 1.0)

def car_readings(car, brake=0.0):
    """SCR's readings at the CG: speed_x along the heading, speed_y to the left (m/s), the
    wheels' spin (rad/s; FR, FL, RR, RL, slowed by the brake's slip, 0 once it locks them)."""
    cos_yaw, sin_yaw = math.cos(car.yaw), math.sin(car.yaw)
    u = car.vx * cos_yaw + car.vy * sin_yaw
    w = -car.vx * sin_yaw + car.vy * cos_yaw              # the rear axle's sideways slip
    r, delta = car.yaw_rate, car.steer * STEER_LOCK
    front_side, rear_slip = (w + r * WHEELBASE) * math.sin(delta), WHEELSPIN_S * car.wheelspin
    share = brake * BRAKE_TORQUE_DECEL / (car.a_limit * GRIP_ALONG / GRIP_ACROSS)
    if share >= 1.0:
        return u, w + r * CG_TO_REAR, (0.0, 0.0, 0.0, 0.0)
    slip = BRAKE_SLIP * share / (1.0 - share + BRAKE_SLIP * share)
    front = (1.0 - slip) / WHEEL_RADIUS_FRONT
    rear = (1.0 - REAR_BRAKE_SLIP * slip) / WHEEL_RADIUS_REAR
    wheel_spin = (((u + r * WHEEL_Y_FRONT) * math.cos(delta) + front_side) * front,
                  ((u - r * WHEEL_Y_FRONT) * math.cos(delta) + front_side) * front,
                  (u + r * WHEEL_Y_REAR + rear_slip) * rear,
                  (u - r * WHEEL_Y_REAR + rear_slip) * rear)
    return u, w + r * CG_TO_REAR, wheel_spin

# ---- Sensors (§3.3, Table 1): SCR's readings and the reference implementation's 29 values -----
# Fans in SCR's way: degrees CLOCKWISE from the heading (negative: left; reference track[0]: -45)
REFERENCE_ANGLES = (-45.0, -19.0, -12.0, -7.0, -4.0, -2.5, -1.7, -1.0, -0.5, 0.0,
                    0.5, 1.0, 1.7, 2.5, 4.0, 7.0, 12.0, 19.0, 45.0)    # the reference client's
SCR_ANGLES = tuple(float(a) for a in range(-90, 91, 10))               # the SCR server's default
N_RANGEFINDERS, RANGE_MAX = 19, 200.0              # SCR's track sensor: 19 rays of 200 m
OPPONENT_SECTORS, OPPONENT_NONE = 36, 200.0        # SCR's opponents sensor: 10-deg sectors
MS_TO_KMH = 3.6
# The 29 values (Table 1's first 24, then the reference's): the scale of SCR's raw reading, bounds
OBSERVATION = (  # reading, count, scale, low, high
    ("angle", 1, 1 / math.pi, -1.0, 1.0),                             # rad in [-pi, pi]
    ("track", N_RANGEFINDERS, 1 / RANGE_MAX, -1 / RANGE_MAX, 1.0),    # m to 200; -1 off it
    ("trackPos", 1, 1.0, -np.inf, np.inf),
    ("speedX, speedY, speedZ", 3, 1 / 300.0, -np.inf, np.inf),        # km/h
    ("wheelSpinVel", 4, 1 / 100.0, -np.inf, np.inf),                  # rad/s
    ("rpm", 1, 1 / 10000.0, 0.0, 1.0))
OBS_SCALE = np.repeat([row[2] for row in OBSERVATION], [row[1] for row in OBSERVATION])

def rangefinder_fan(spec):
    """'reference', 'scr' or 19 angles (SCR's clockwise degrees) -> an array of 19 angles."""
    try:
        angles = np.array({"reference": REFERENCE_ANGLES, "scr": SCR_ANGLES}[spec]
                          if isinstance(spec, str) else spec, float)
    except (KeyError, TypeError, ValueError):
        angles = np.zeros(0)
    _check(angles.shape == (N_RANGEFINDERS,) and np.all(np.abs(angles) <= 180.0), "rangefinder_"
           f"angles: expected 'reference', 'scr' or {N_RANGEFINDERS} finite angles in [-180, 180] "
           f"degrees, got {spec!r}")
    return angles

def scaled_observation(angle, track, track_pos, speed_x, speed_y, speed_z, wheel_spin, rpm):
    """The reference's 29-vector (float32) from SCR's raw readings (rad, m, km/h, rad/s, rpm)."""
    raw = np.hstack(([angle], track, [track_pos, speed_x, speed_y, speed_z], wheel_spin, [rpm]))
    return (raw * OBS_SCALE).astype(np.float32)

def opponents_sensor(x, y, yaw, xs, ys):
    """SCR's opponents sensor as the SCR server computes it: sector k (of each car's angle from
    our heading, CLOCKWISE, [-180 + 10 k, -170 + 10 k) degrees) reads the distance (m) between
    the centres of its nearest car, if under OPPONENT_NONE, else OPPONENT_NONE."""
    out = np.full(OPPONENT_SECTORS, OPPONENT_NONE)
    dx, dy = np.asarray(xs) - x, np.asarray(ys) - y
    dist = np.hypot(dx, dy)
    clockwise = (yaw - np.arctan2(dy, dx) + np.pi) % (2.0 * np.pi)     # from -180 degrees
    sector = np.minimum((clockwise / (2.0 * np.pi) * OPPONENT_SECTORS).astype(int),
                        OPPONENT_SECTORS - 1)
    seen = (dist > 0.0) & (dist < OPPONENT_NONE)
    np.minimum.at(out, sector[seen], dist[seen])
    return out

# ---- Opponents (§4.2): TORCS's starting grid, computer-driven cars, contact between cars ------
# TORCS 1.3.7's grid (raceinit.cpp, initStartingGrid) with Aalborg's defaults: 2 columns; place i
# (0 = pole) 10 + 10 (i // 2) + 5 (i % 2) m behind the line; the columns at 1/3 and 2/3 of the
# width, the pole's on the inside of the first turn.
GRID_COLUMNS, GRID_TO_START_M, GRID_ROW_M, GRID_STAGGER_M = 2, 10.0, 10.0, 5.0

def starting_grid(track, n_cars):
    """(metres behind the start line, offset + left) of each grid place, pole first."""
    row, column = np.divmod(np.arange(n_cars), GRID_COLUMNS)
    behind = GRID_TO_START_M + row * GRID_ROW_M + column * GRID_STAGGER_M
    from_pole_side = track.width * (column + 1) / (GRID_COLUMNS + 1)
    if next((seg.kind for seg in track.segments if seg.kind != "str"), "rgt") == "lft":
        from_pole_side = track.width - from_pole_side         # the pole on the inside
    return behind, from_pole_side - 0.5 * track.width

class DriverSkill(NamedTuple):
    """A computer driver's share of the grip in corners and braking, top speed, reaction time
    (for Gipps's safe speed) and preferred lane (0 = rightmost)."""
    name: str
    grip: float
    brake: float
    top_kmh: float
    reaction_s: float
    lane: int

# Their laps alone on Aalborg: 83-112 s (benchmarks/opponents.py); TORCS's robots': 83-92 s.
SKILLS = (   # name, grip, brake, top km/h, reaction s, lane
    DriverSkill("pro", 1.00, 0.90, 330.0, 0.30, 2),
    DriverSkill("semi-pro", 0.80, 0.70, 250.0, 0.40, 2),
    DriverSkill("amateur", 0.58, 0.55, 210.0, 0.50, 3),
    DriverSkill("rookie", 0.50, 0.45, 180.0, 0.60, 1),
    DriverSkill("novice", 0.42, 0.40, 150.0, 0.80, 3))
SKILL_NAMES = tuple(skill.name for skill in SKILLS)
# §4.2's field: its car "easily" overtook its 9 TORCS robots and led after one or two laps, so
# they were slower than it: the three slowest levels stand in for them.
PAPER_FIELD = ("amateur",) * 3 + ("rookie",) * 3 + ("novice",) * 3
# A driver's lanes: that share of the way from the racing line (0) to the right (-) or left (+) edge
LANE_SHARES = (-1.0, -0.5, 0.0, 0.5, 1.0)
N_LANES = len(LANE_SHARES)
LANE_EDGE_M = 1.4            # the outer lanes' distance from the edges: a half width + 0.43 m
# The racing line: points LINE_DS m apart, LINE_ITERATIONS steps from the axis (on gentle bends,
# where many lines bend alike, short of the exact minimum)
LINE_DS, LINE_ITERATIONS = 2.0, 3000
PROFILE_DS = 1.0             # m, resolution of the speed profiles
PROFILE_AHEAD_M = 5.0        # m: a bin's corner speed is for the tightest curve this far on
PURSUIT_M, PURSUIT_S = 5.0, 0.45    # pure pursuit of the lane's point this far (+ s x v) ahead
# Other cars within SIDE_M along the track are alongside (no lane change across them), as is a
# faster car behind that would be there within MIRROR_S; those within LOOK_M + LOOK_S x speed
# ahead count in the choice of lane. A driver keeps FOLLOW_M bumper to bumper behind a car,
# STOP_M behind a stopped one (room to pull out), passes CLEAR_M from cars' sides. A lane costs
# LANE_COST m of free road per lane from the preferred one; its own lane is worth STAY_M.
SIDE_M, MIRROR_S, LOOK_M, LOOK_S = CAR_LENGTH + 2.0, 2.0, 30.0, 2.0
FOLLOW_M, STOP_M, CLEAR_M, LANE_COST, STAY_M = 3.0, 6.0, 0.8, 6.0, 3.0
THROTTLE_GAIN = 0.7          # throttle per m/s below the target speed
# Braking, the front tyres keep the lane's turn within TURN_MARGIN of YAW_LIMIT_RAD_S; steering
# asks at most MAX_TURN_SHARE of the yaw limit the pedals leave (beyond it no steer is enough).
TURN_MARGIN, MAX_TURN_SHARE = 0.9, 0.95
# Pulling out at CREEP_MS, full lock until turned ESCAPE_TURN; forced after STUCK_S s held up.
# CORNER_AT_FULL_LOCK: the path (forward, sideways, m) of the near front corner as the car turns
# by q: with the rear axle on a circle of radius R, a point a ahead of it and b to the side
# moves (R + b) sin q + a (cos q - 1) forward and (R + b)(1 - cos q) + a sin q sideways.
CREEP_MS, ESCAPE_MARGIN_M, ESCAPE_TURN, STUCK_S = 2.0, 0.3, math.radians(40.0), 5.0
_R, _A, _B = WHEELBASE / math.tan(STEER_LOCK), CG_TO_REAR + 0.5 * CAR_LENGTH, 0.5 * CAR_WIDTH
_Q = np.radians(np.arange(0.0, 61.0))
CORNER_AT_FULL_LOCK = ((_R + _B) * np.sin(_Q) + _A * (np.cos(_Q) - 1.0),
                       (_R + _B) * (1.0 - np.cos(_Q)) + _A * np.sin(_Q))

def turn_keeping_brake(v, curvature, accel):
    """The hardest brake leaving the front tyres the turn v curvature with TURN_MARGIN."""
    turn_share = np.abs(v * curvature) / (TURN_MARGIN * YAW_LIMIT_RAD_S)
    return front_lock_brake(accel) * np.maximum(1.0 - turn_share, 0.0)

def full_lock_speed(curvature):
    """The top speed (m/s) at which full lock, pedals up, turns on this curvature (an array):
    v curvature = r / sqrt(1 + (r / YAW_LIMIT_RAD_S)^2), r = v tan(lock) / effective_wheelbase,
    is a quadratic in v^2 (0: even a crawl is too fast)."""
    k_sq = (WHEELBASE / math.tan(STEER_LOCK)) ** 2
    a, b = k_sq / UNDERSTEER_MS ** 4, 2.0 * k_sq / UNDERSTEER_MS ** 2 + 1.0 / YAW_LIMIT_RAD_S ** 2
    with np.errstate(divide="ignore"):
        c = k_sq - 1.0 / np.square(curvature)
    return np.sqrt(np.maximum(-b + np.sqrt(b * b - 4.0 * a * c), 0.0) / (2.0 * a))

def default_field(n):
    """Skill names of n opponents spread over all five levels, fastest first."""
    return tuple(SKILL_NAMES[k * len(SKILLS) // n] for k in range(n))

def room_behind(along, v_lead):
    """Bumper-to-bumper road (m) to one's place behind a car ``along`` m (CGs) ahead at v_lead."""
    return along - CAR_LENGTH - np.where(v_lead < CREEP_MS, STOP_M, FOLLOW_M)

def lane_half_span(track):
    """How far the outer lanes (and the racing line at most) keep from the axis (m)."""
    return max(0.5 * track.width - LANE_EDGE_M, 0.0)

@functools.lru_cache(maxsize=4)
def racing_line(track):
    """(s, offsets d): the points P_i = c_i + d_i n_i (every LINE_DS m, within LANE_EDGE_M of
    the edges) minimising sum |P_i-1 - 2 P_i + P_i+1|^2 (about the curvature squared): projected
    gradient with Nesterov's momentum (FISTA) from the axis, step 1 / 32 (the gradient changes
    at most 2 x 4^2 per metre, 4 the second difference's largest eigenvalue)."""
    n = int(math.ceil(track.length / LINE_DS))
    s = np.arange(n) * (track.length / n)
    x, y, heading = track.point_at(s)
    nx, ny = -np.sin(heading), np.cos(heading)
    half = lane_half_span(track)

    def bend(v):                                   # the second difference round the loop
        return np.roll(v, 1) - 2.0 * v + np.roll(v, -1)
    d = ahead = np.zeros(n)
    momentum = 1.0
    for _ in range(LINE_ITERATIONS):
        gradient = 2.0 * (bend(bend(x + ahead * nx)) * nx + bend(bend(y + ahead * ny)) * ny)
        d_next = np.clip(ahead - gradient / 32.0, -half, half)
        momentum_next = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * momentum * momentum))
        ahead = d_next + (momentum - 1.0) / momentum_next * (d_next - d)
        d, momentum = d_next, momentum_next
    s.flags.writeable = d.flags.writeable = False              # cached: shared, read-only
    return s, d

@functools.lru_cache(maxsize=4)
def speed_profiles(track):
    """(lane offsets, lane curvatures (lanes, bins), speeds (m/s; levels, lanes, bins)) every
    PROFILE_DS m. A bin's speed is for the tightest curve within PROFILE_AHEAD_M (grip mu (g + D
    v^2) = v^2 |curv|, D the downforce; at most full_lock_speed and the top speed), lowered to
    what braking reaches by the next bin (a backward pass, twice round)."""
    half = lane_half_span(track)
    s_line, line = racing_line(track)
    share = np.array(LANE_SHARES)[:, None]
    x, y, _ = track.point_at(s_line, (1.0 - np.abs(share)) * line + share * half)
    step_x, step_y = np.roll(x, -1, axis=1) - x, np.roll(y, -1, axis=1) - y
    step = np.hypot(step_x, step_y)                            # lane length to the next point
    turn = _wrap(np.arctan2(step_y, step_x) - np.arctan2(np.roll(step_y, 1, axis=1),
                                                         np.roll(step_x, 1, axis=1)))
    curv_nodes = turn / (0.5 * (step + np.roll(step, 1, axis=1)))   # the lane's turn per metre
    n = int(math.ceil(track.length / PROFILE_DS))
    s = np.arange(n) * PROFILE_DS

    def at_bins(values, where):                                # per lane, interpolated to s
        return np.array([np.interp(where, s_line, v, period=track.length) for v in values])
    lanes = (1.0 - np.abs(share)) * at_bins([line], s) + share * half
    curvature = at_bins(curv_nodes, s)
    window = np.arange(0.0, PROFILE_AHEAD_M + PROFILE_DS, PROFILE_DS)
    tightest = np.abs(np.stack([at_bins(curv_nodes, s + w) for w in window])).max(axis=0)
    length = at_bins(step / (track.length / len(s_line)), s) * PROFILE_DS   # lane m per bin
    grip = np.array([k.grip for k in SKILLS])[:, None, None] * GRIP_ACROSS
    with np.errstate(divide="ignore"):
        v2 = np.where(tightest > grip * DOWNFORCE_PER_MASS,
                      grip * G / (tightest - grip * DOWNFORCE_PER_MASS), np.inf)
    v2 = np.minimum(v2, full_lock_speed(tightest) ** 2)
    top = np.array([k.top_kmh / MS_TO_KMH for k in SKILLS])[:, None, None]
    v2 = np.minimum(v2, top ** 2).reshape(-1, n)
    decel = np.repeat([k.brake * GRIP_ALONG for k in SKILLS], N_LANES)
    tightest, length = np.tile(tightest, (len(SKILLS), 1)), np.tile(length, (len(SKILLS), 1))
    for i in list(range(n - 1, -1, -1)) * 2:
        ahead = v2[:, (i + 1) % n]
        # braking in a turn, pedals up: what the ellipse leaves beside the cornering, and no
        # harder than keeps the front tyres' turn (turn_keeping_brake, as the drivers cap it)
        weight = G + DOWNFORCE_PER_MASS * ahead
        across = ahead * tightest[:, i] / (GRIP_ACROSS * weight)
        a = np.minimum(decel * weight * np.sqrt(np.maximum(1.0 - across ** 2, 0.0)),
                       BRAKE_DECEL * turn_keeping_brake(np.sqrt(ahead), tightest[:, i], 0.0))
        v2[:, i] = np.minimum(v2[:, i], ahead + 2.0 * length[:, i] * a)
    table = np.sqrt(v2).reshape(len(SKILLS), N_LANES, n)
    lanes.flags.writeable = curvature.flags.writeable = table.flags.writeable = False
    return lanes, curvature, table

class ScriptedDrivers:
    """Compete mode's computer-driven cars (grid places ``s``, ``offsets``), all at once each step:

    1. Lane: the one with the most free road ahead (to where it would keep behind the nearest
       car not pulling away, in the lane or, moving, on the way), less LANE_COST a lane from
       its preferred one, plus STAY_M for its own; never across a car alongside.
    2. Speed: its skill's profile on that lane an action ahead, capped by Gipps's safe speed behind
       each car in its path (reacting in T, braking at b, it stops within the gap plus the leader's
       stop at the grip limit): v = -b T + sqrt((b T)^2 + 2 b gap + (b / b_lead) v_lead^2).
    3. Controls: throttle for the speed deficit, brake for the target within the action (at most
       turn_keeping_brake); pure pursuit of the lane's point PURSUIT_M + PURSUIT_S v ahead (from
       the rear axle, in the ellipse beside the braking), steering by car_advance's step 3 inverted.
    4. Stopped behind a stopped car with a lane clear of it, it pulls out at full lock at
       CREEP_MS once its near front corner's path (CORNER_AT_FULL_LOCK) clears that car, or
       after STUCK_S anyway (Gipps's speed alone would keep it there)."""

    def __init__(self, track, skills, control_dt, s, offsets):
        self.track, self.control_dt, self.skills = track, control_dt, tuple(skills)
        self.lanes, self.curvature, table = speed_profiles(track)
        self.profile = table[[SKILLS.index(k) for k in self.skills]]      # (drivers, lanes, n)
        self.pref = np.array([k.lane for k in self.skills])
        self.reaction = np.array([k.reaction_s for k in self.skills])
        self.grip = np.array([k.grip for k in self.skills])
        self.decel = np.array([k.brake * GRIP_ALONG * G for k in self.skills])
        self.lane = np.abs(offsets - self._lanes_at(s)).argmin(axis=0)
        self.held_s = np.zeros(len(self.skills))     # time held up behind a stopped car

    def _bins(self, s):
        return np.floor(np.mod(s, self.track.length) / PROFILE_DS).astype(int)

    def _lanes_at(self, s):
        return self.lanes[:, self._bins(s)]             # the lanes' offsets (lanes, len(s)) at s

    def act(self, s, offset, heading, v_along, half_across, rear):
        """(steer, accel, brake) of cars 1, 2, ... (car 0 is ours) from arrays over all cars:
        s, offset, track heading, speed along and half extent across the track, rear poses."""
        # D drivers (cars 1..), N cars: *_me are the drivers' own (D,), ahead (D, N) how far each
        # car is ahead of each driver. The steps: 1. lane, in_path (_choose_lane); 2. v_safe,
        # lead, v_target; 4. held, escape (v_target, steer); 3. accel, brake, curv, steer.
        rows, length = np.arange(len(s) - 1), self.track.length
        s_me, d_me, v_me = s[1:], offset[1:], v_along[1:]
        ahead = (s - s_me[:, None] + 0.5 * length) % length - 0.5 * length        # (D, N)
        ahead[rows, rows + 1] = np.nan                                           # not oneself
        look = PURSUIT_M + PURSUIT_S * np.abs(v_me)
        reach = half_across + 0.5 * CAR_WIDTH + CLEAR_M       # side to side, with the margin
        here = self._lanes_at(s_me).T                                 # (D, lanes) where we are
        lane, in_path = self._choose_lane(s, here, v_me, offset, v_along, ahead, look, reach)
        lane_d = here[rows, lane]
        # 2. Gipps's speed behind each car ahead in the path, or in its own band if much slower
        # (a lane change planned must not run it into a stopped car); the lowest binds: the lead
        slow = v_along < np.maximum(0.5 * v_me, CREEP_MS)[:, None]
        own = (np.abs(offset - d_me[:, None]) < reach) & slow
        along = np.where((in_path[rows, lane] | own) & (ahead > 0.0), ahead, np.inf)  # (D, N)
        v_lead = np.maximum(v_along, 0.0)
        gap = room_behind(along, v_lead)
        b, react = self.decel[:, None], self.reaction[:, None]
        b_lead = GRIP_ALONG * (G + DOWNFORCE_PER_MASS * v_lead ** 2)
        v_safe = -b * react + np.sqrt((b * react) ** 2 + 2.0 * b * np.maximum(gap, 0.0)
                                      + b / b_lead * v_lead ** 2)
        lead = v_safe.argmin(axis=1)
        v_safe, lead_along, gap = v_safe[rows, lead], along[rows, lead], gap[rows, lead]
        v_lead = v_lead[lead]
        bins = self._bins(s_me + np.maximum(v_me, 0.0) * self.control_dt)
        v_target = np.minimum(self.profile[rows, lane, bins], v_safe)
        # 4. pulling out: where our near front corner is and where it goes at full lock
        side = np.sign(lane_d - d_me)
        turned = side * _wrap(rear[1:, 2] - heading[1:])        # our yaw toward the lane
        cos_q, sin_q = np.cos(turned), np.sin(turned)
        corner_along = 0.5 * (CAR_LENGTH * cos_q + CAR_WIDTH * sin_q)
        corner_side = side * d_me + 0.5 * (CAR_LENGTH * sin_q - CAR_WIDTH * cos_q)
        forward, sideways = CORNER_AT_FULL_LOCK
        q = np.maximum(turned, 0.0)
        room = lead_along - 0.5 * CAR_LENGTH - corner_along - ESCAPE_MARGIN_M
        gain = np.interp(np.maximum(room, 0.0) + np.interp(q, _Q, forward), forward,
                         sideways) - np.interp(q, _Q, sideways)
        overlap = side * offset[lead] + half_across[lead] - corner_side   # < 0: corner clear
        held = ((v_me < 2.0 * CREEP_MS) & (v_lead < CREEP_MS) & np.isfinite(gap)
                & (np.abs(offset[lead] - lane_d) >= reach[lead]))
        escape = held & ((gain >= overlap + ESCAPE_MARGIN_M) | ((room <= 0.0) & (overlap < 0.0))
                         | (self.held_s > STUCK_S))
        self.held_s = np.where(held, self.held_s + self.control_dt, 0.0)
        v_target = np.where(escape, CREEP_MS, v_target)
        # 3. the pedals, then pure pursuit from the rear axle
        px, py, _ = self.track.point_at(s_me + look, self._lanes_at(s_me + look)[lane, rows])
        dx, dy = px - rear[1:, 0], py - rear[1:, 1]
        cos_yaw, sin_yaw = np.cos(rear[1:, 2]), np.sin(rear[1:, 2])
        fwd, left = cos_yaw * dx + sin_yaw * dy, cos_yaw * dy - sin_yaw * dx
        accel = np.clip((v_target - v_me) * THROTTLE_GAIN, 0.0, 1.0)
        brake = np.clip((v_me - v_target) / (self.control_dt * BRAKE_DECEL), 0.0, 1.0)
        # braking no harder than leaves the front tyres the lane's turn (as its profile plans)
        curv_lane = self.curvature[lane, self._bins(s_me)]
        brake = np.minimum(brake, turn_keeping_brake(v_me, curv_lane, accel))
        # and turning no tighter than its share of the grip ellipse leaves beside that braking
        weight = G + DOWNFORCE_PER_MASS * v_me ** 2
        brake_share = np.minimum(brake * BRAKE_DECEL / (GRIP_ALONG * weight), 1.0)
        curv_grip = (self.grip * GRIP_ACROSS * weight * np.sqrt(1.0 - brake_share ** 2)
                      / np.maximum(v_me, CREEP_MS) ** 2)
        curv = np.clip(2.0 * left / (fwd * fwd + left * left), -curv_grip, curv_grip)
        # steering through the front tyres' limit (inverted) and the understeer
        r_max = np.maximum(yaw_limit(accel, brake, v_me), 1e-6)
        share = np.minimum(np.abs(v_me * curv) / r_max, MAX_TURN_SHARE)
        steer = np.arctan(curv * effective_wheelbase(v_me, accel) / np.sqrt(1.0 - share ** 2))
        steer = np.where(escape, side * (turned < ESCAPE_TURN), steer / STEER_LOCK)
        return np.clip(steer, -1.0, 1.0), accel, brake

    def _choose_lane(self, s, here, v_me, offset, v_along, ahead, look, reach):
        """Each driver's lane (step 1), and in_path (drivers, lanes, cars): whether a car lies in
        the path from the driver's offset to each lane (each lane where that car is)."""
        d_me = offset[1:]
        along, lanes, d_now = ahead[:, None, :], self._lanes_at(s), d_me[:, None, None]
        # its offset on reaching each car, heading for each lane: it moves over within about a
        # pursuit distance (+ 4 m) of bumper-to-bumper road
        frac = np.clip((along - CAR_LENGTH) / (look[:, None, None] + 4.0), 0.0, 1.0)
        in_path = np.abs(offset - (d_now + (lanes - d_now) * frac)) < reach
        slower = (ahead > 0.0) & (v_along < v_me[:, None] + 1.0)                  # (D, N)
        moving = (v_me >= CREEP_MS)[:, None, None]
        blocking = ((np.abs(offset - lanes) < reach) | (in_path & moving)) & slower[:, None, :]
        free = np.minimum(np.where(blocking, room_behind(along, v_along), np.inf).min(axis=2),
                          (LOOK_M + LOOK_S * v_me)[:, None])
        # alongside: in the band the move to the lane sweeps, and not in our own band, unless
        # overlapping ours along the track on the lane's side
        closing_in = np.maximum(v_along - v_me[:, None], 0.0)
        near = (ahead < SIDE_M) & (ahead > -SIDE_M - MIRROR_S * closing_in)        # (D, N)
        own = (np.abs(offset - d_me[:, None]) < reach)[:, None, :]
        toward = (np.abs(along) < CAR_LENGTH + 1.0) & (
            np.sign(offset - d_now) == np.sign(lanes - d_now))
        swept = ((offset > np.minimum(d_now, lanes) - reach)
                 & (offset < np.maximum(d_now, lanes) + reach))
        beside = (swept & (~own | toward) & near[:, None, :]).any(axis=2)
        score = (free - LANE_COST * np.abs(np.arange(N_LANES) - self.pref[:, None])
                 + STAY_M * (np.arange(N_LANES) == self.lane[:, None]))
        score[beside] = -np.inf
        best = score.argmax(axis=1)
        boxed_in = score[np.arange(len(best)), best] == -np.inf      # hold the nearest lane
        self.lane = np.where(boxed_in, np.abs(d_me[:, None] - here).argmin(axis=1), best)
        return self.lane, in_path

# Contact: a car is a CAR_LENGTH x CAR_WIDTH rectangle on its CG; the broad phase uses circles
# about the CGs, the narrow phase the separating-axis test.
CG_RADIUS = math.hypot(0.5 * CAR_LENGTH, 0.5 * CAR_WIDTH)    # 2.46 m
# A car's acceleration without contact is below the grip with downforce plus drag at 360 km/h
A_MAX = GRIP_ALONG * (G + DOWNFORCE_PER_MASS * 100.0 ** 2) + DRAG_PER_MASS * 100.0 ** 2
RESTITUTION = 0.1            # of the closing speed along the contact normal (nearly inelastic)
DAMAGE_PER_NS = 0.1          # of impulse, as TORCS's car-car rule: a 10 m/s rear-end ~630 each
CONTACT_SLOP_M = 1e-3        # cars pushed apart are left this far apart
CONTACT_HOLD_M = 0.05        # a contact lasts while the cars stay closer than this

def rectangle_overlap(xa, ya, yawa, xb, yb, yawb):
    """Separating-axis test of two cars' rectangles: (depth, nx, ny), their projections' least
    overlap (m) on the cars' axes, that axis from a to b; depth > 0 exactly when they overlap."""
    ca, sa, cb, sb = math.cos(yawa), math.sin(yawa), math.cos(yawb), math.sin(yawb)
    tx, ty = xb - xa, yb - ya
    best = (math.inf, 0.0, 0.0)
    for ux, uy in ((ca, sa), (-sa, ca), (cb, sb), (-sb, cb)):
        reach = (0.5 * CAR_LENGTH * (abs(ux * ca + uy * sa) + abs(ux * cb + uy * sb))
                 + 0.5 * CAR_WIDTH * (abs(uy * ca - ux * sa) + abs(uy * cb - ux * sb)))
        along = ux * tx + uy * ty
        if reach - abs(along) < best[0]:
            best = (reach - abs(along), *((ux, uy) if along >= 0.0 else (-ux, -uy)))
    return best

def pairs_in_reach(x, y, speed, duration, i, j):
    """The pairs (i, j) of cars (CGs at x, y) that may touch within ``duration`` s: without
    contact each moves at most speed T + A_MAX T^2 / 2."""
    reach = 2.0 * CG_RADIUS + (speed[i] + speed[j]) * duration + A_MAX * duration ** 2
    close = (x[i] - x[j]) ** 2 + (y[i] - y[j]) ** 2 < reach ** 2
    return list(zip(i[close].tolist(), j[close].tolist()))

def collide(cars, pairs, touching, damage):
    """Contact among ``pairs`` after a substep: (pairs in contact, any impulse?). Overlapping
    cars are pushed apart and, closing in, get an inelastic impulse (half each) and N s x
    DAMAGE_PER_NS damage each; ``touching`` pairs stay in contact until CONTACT_HOLD_M apart."""
    now, hit = set(), False
    for sweep in range(4):           # a push may press a car into a third one
        pushed = False
        for a, b in pairs:
            car_a, car_b = cars[a], cars[b]
            pose_a, pose_b = car_a.pose, car_b.pose
            if math.dist(pose_a[:2], pose_b[:2]) >= 2.0 * CG_RADIUS:
                continue
            depth, nx, ny = rectangle_overlap(*pose_a, *pose_b)
            if sweep == 0 and (depth > 0.0 or ((a, b) in touching and depth > -CONTACT_HOLD_M)):
                now.add((a, b))
            if depth <= 0.0:
                continue
            pushed, push = True, 0.5 * (depth + CONTACT_SLOP_M)
            car_a.x, car_a.y = car_a.x - push * nx, car_a.y - push * ny
            car_b.x, car_b.y = car_b.x + push * nx, car_b.y + push * ny
            closing = (car_a.vx - car_b.vx) * nx + (car_a.vy - car_b.vy) * ny
            if closing > 0.0:
                dv = 0.5 * (1.0 + RESTITUTION) * closing
                car_a.vx, car_a.vy = car_a.vx - dv * nx, car_a.vy - dv * ny
                car_b.vx, car_b.vy = car_b.vx + dv * nx, car_b.vy + dv * ny
                damage[[a, b]] += DAMAGE_PER_NS * MASS * dv
                hit = True
        if not pushed:
            break
    return now, hit

# ---- The environment: §4.2's train and compete modes, §3.3's sensors and eq. 10 -------------
END_REASONS = ("off_track", "backwards", "no_progress", "max_laps", "max_steps")  # 3 terminate
REWARD_WEIGHTS = ("alpha", "beta", "gamma", "kappa", "literal_sin")   # reward.reward_terms'

def _require(ok, name, wanted, value):
    _check(ok, f"{name} must be {wanted}, got {value!r}")

class TorcsEnv(gym.Env):
    """TORCS-like racing (paper §3.3, §4.2): a car1-trb1 (``car_advance``) alone ("train", as
    the paper trains) or among computer-driven cars ("compete", as it evaluates) on ``track``
    (None: Aalborg, a ``Track`` or a TORCS file's path). An action lasts ``control_dt`` (0.2 s,
    the reference's TORCS build), simulated in equal substeps of at most ``physics_dt``.

    ## Action space
    ``Box([-1, 0, 0], [1, 1, 1], float32)``, the reference's order (the paper lists
    acceleration, brake, steering); clipped, as the reference did; NaN, inf: an error.

    | index | action | range | meaning |
    |---|---|---|---|
    | 0 | steer | [-1, 1] | -1 full right, +1 full left lock (21 degrees) |
    | 1 | accel | [0, 1] | throttle; the gears shift automatically by speed |
    | 2 | brake | [0, 1] | brake pedal; with the throttle both act, and a firm brake wins |

    ## Observation space
    ``Box(29,) float32``, the 29 values of §3.2's text and the reference (Table 1 lists the
    first 24), scaled as the reference did (OBSERVATION); ``rangefinder_angles``: "reference",
    "scr" (-90 to 90 by 10) or 19 angles, SCR's way:

    | index | reading | raw unit | scaled |
    |---|---|---|---|
    | 0 | angle: the track's heading minus the car's | rad, [-pi, pi] | / pi |
    | 1-19 | track: rangefinders to the track's edges, at SCR's clockwise angles (reference fan -45, -19, ..., 19, 45 degrees: index 1 looks 45 degrees LEFT, index 19 45 degrees right) | m, at most 200; all -1 off the track | / 200 |
    | 20 | trackPos: 0 on the axis, +1 left edge, -1 right edge | - | as is |
    | 21-23 | speedX, speedY (+ left), speedZ (0: the track is flat), at the CG | km/h | / 300 |
    | 24-27 | wheelSpinVel: front right, front left, rear right, rear left; slower than they roll while braked, 0 once the brake locks them | rad/s | / 100 |
    | 28 | rpm | 10 x engine rad/s (SCR's) | / 10000 |

    ## Reward
    Eq. 10 plus -kappa Vx |steer| (reward.py; ``reward_kwargs`` alpha, beta, gamma, literal_sin,
    kappa: 0 here, 0.2 in train.py), Vx = speedX in m/s; terms in ``info["reward_terms"]``.

    ## Episode end
    terminated: ``off_track`` (|trackPos| > 1), ``backwards`` (cos(angle) < 0), ``no_progress``
    (under ``no_progress_kmh`` along the track over ``no_progress_window_s``; not the paper's).
    truncated: ``max_laps``, ``max_steps`` (60000, the paper's). ``info["end_reason"]`` says.

    ## Start and info
    At rest on the line's axis in first gear, or ``reset(options={"start_s": m,
    "start_speed_kmh": v})`` m along at v (compete: the grid behind that point, all at v);
    compete options ``start_position``, ``opponent_skills`` replace the constructor's. info:
    SCR's raw readings (angle, track, trackPos, speedX/Y/Z km/h, wheelSpinVel, rpm, gear,
    distRaced, distFromStart, lap, curLapTime, lastLapTime, racePos, damage; opponents, 36
    sectors, m, as SCR sends it), lap_times, pose (CG x, y, yaw), reward_terms, grip_use.

    ## Compete mode (keywords are an error in train mode)

    | keyword | default | meaning |
    |---|---|---|
    | opponent_skills | PAPER_FIELD: 3 amateur, 3 rookie, 3 novice | the computer-driven cars' levels (SKILL_NAMES), 1 to 39 (§4.2: 9, slower than its car) |
    | start_position | 5 | our grid place, 1 = pole (§4.2: 5th) |
    | grid_jitter_m | 0.2 | opponents' grid places jittered by up to this along and across |

    ``reset(seed)`` shuffles the skills over the grid (``env.opponent_skills``, in the order
    of info's ``opponent_poses``). Race distance (info's ``race_distances``, ours first) is
    negative until the line is first crossed (lap 1 starts); racePos counts who is further.
    info's ``collisions`` counts ours; ``env.opponent_lap_times`` has the opponents' laps."""

    metadata = {"render_modes": [], "render_fps": 5}      # it draws nothing: views wrap it

    def __init__(self, track=None, mode="train", *, control_dt=0.2, physics_dt=0.02,
                 max_steps=60000, max_laps=None, rangefinder_angles="reference",
                 reward_kwargs=None, no_progress_window_s=10.0, no_progress_kmh=5.0,
                 opponent_skills=None, start_position=None, grid_jitter_m=None):
        _require(mode in ("train", "compete"), "mode", "'train' or 'compete'", mode)
        given = [k for k, v in (("opponent_skills", opponent_skills), ("start_position",
                 start_position), ("grid_jitter_m", grid_jitter_m)) if v is not None]
        _check(mode == "compete" or not given, f"{', '.join(given)}: compete-mode options, but "
               "mode='train'")
        track = Track.from_torcs_xml(track) if isinstance(track, (str, Path)) else track
        _require(isinstance(track, (Track, type(None))), "track",
                 "None (Aalborg), a Track or a TORCS XML path", track)
        for name, v in (("control_dt", control_dt), ("physics_dt", physics_dt),
                        ("no_progress_window_s", no_progress_window_s)):
            _require(isinstance(v, (int, float)) and 0 < v < math.inf, name,
                     "a positive number of seconds", v)
        _require(physics_dt <= 0.02 + 1e-12, "physics_dt", "at most 0.02 s", physics_dt)
        for name, v in (("max_steps", max_steps), ("max_laps", max_laps or 1)):
            _require(isinstance(v, (int, np.integer)) and v > 0, name, "a positive integer", v)
        self.reward_kwargs = dict(reward_kwargs or {})
        unknown = set(self.reward_kwargs) - set(REWARD_WEIGHTS)
        _require(not unknown, "reward_kwargs", f"keywords of {REWARD_WEIGHTS}", sorted(unknown))
        self.track, self.mode = track or Track.aalborg(), mode
        self.angles_deg = rangefinder_fan(rangefinder_angles)
        self.control_dt = float(control_dt)
        # whole substeps of physics_dt when they fill the action, else equal shorter ones
        self._n_sub = max(1, math.ceil(self.control_dt / physics_dt - 1e-9))
        self.physics_dt = self.control_dt / self._n_sub
        self.max_steps, self.max_laps = int(max_steps), max_laps
        self._window = max(1, round(no_progress_window_s / self.control_dt))
        self._min_progress_m = no_progress_kmh / MS_TO_KMH * self._window * self.control_dt
        self.metadata = {**self.metadata, "render_fps": 1.0 / self.control_dt}
        self.action_space = spaces.Box(np.array([-1, 0, 0], np.float32),
                                       np.array([1, 1, 1], np.float32), dtype=np.float32)
        low, high = (np.repeat([row[k] for row in OBSERVATION], [row[1] for row in OBSERVATION])
                     .astype(np.float32) for k in (3, 4))
        self.observation_space = spaces.Box(low, high)
        self._cars, self.n_opponents, self.opponent_skills = None, 0, ()
        if mode == "train":
            return
        start, names = self._field(5 if start_position is None else start_position,
                                   PAPER_FIELD if opponent_skills is None else opponent_skills)
        jitter = 0.2 if grid_jitter_m is None else grid_jitter_m
        _require(isinstance(jitter, (int, float)) and 0 <= jitter <= 1.0, "grid_jitter_m",
                 "a number in [0, 1] m", jitter)
        self.n_opponents, self.start_position, self.grid_jitter_m = len(names), start, jitter
        self.opponent_skill_names = names       # reset(seed) shuffles them over the grid

    def _field(self, start, names, n=None):
        """(our grid place, the opponents' skills), checked; n: their number, if fixed."""
        _require(not isinstance(names, str) and 1 <= len(names) <= 39 and len(names) == (n or
                 len(names)) and all(k in SKILL_NAMES for k in names), "opponent_skills",
                 f"{n or '1 to 39'} names from {list(SKILL_NAMES)}", names)
        _require(isinstance(start, (int, np.integer)) and 1 <= start <= len(names) + 1,
                 "start_position", f"an integer in [1, {len(names) + 1}] (the grid places of "
                 f"{len(names)} opponents and ours)", start)
        return int(start), tuple(names)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        options = dict(options or {})
        start_s, start_kmh = options.pop("start_s", 0.0), options.pop("start_speed_kmh", 0.0)
        field = {k: options.pop(k) for k in ("start_position", "opponent_skills") if k in options}
        _check(not options, f"reset: unknown options {sorted(options)}")
        _check(isinstance(start_s, (int, float)) and isinstance(start_kmh, (int, float))
               and math.isfinite(start_s) and 0 <= start_kmh < math.inf, "reset: start_s must be "
               f"a finite number and start_speed_kmh >= 0, got {start_s!r}, {start_kmh!r}")
        _check(not field or self.mode == "compete",
               f"reset: {', '.join(field)}: compete-mode options")
        if self.mode == "train":
            self._cars = [CarState(*self.track.point_at(float(start_s)), start_kmh / MS_TO_KMH)]
            self._race, self._drivers = np.zeros(1), None
        else:
            self._race = self._grid(float(start_s), start_kmh / MS_TO_KMH, *self._field(
                field.get("start_position", self.start_position),
                field.get("opponent_skills", self.opponent_skill_names), self.n_opponents))
        # the line each car crosses next: 0 from behind it (the grid), else 1 (a lap ends)
        self._next_line = np.where(self._race < 0.0, 0, 1)
        n = len(self._cars)
        self._pairs = np.triu_indices(n, k=1)
        self._race_start, self._lap_start = self._race[0], np.zeros(n)
        self._lap_times = [[] for _ in range(n)]
        self._damage, self._touching, self._collisions = np.zeros(n), set(), 0
        self._piece, self._s, self._time, self._steps = None, None, 0, 0
        self._progress = [0.0] * (self._window + 1)     # distRaced over the no-progress window
        self._follow_cars()
        return self._observe(0.0, 0.0, 0.0)

    def step(self, action):
        if self._cars is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (3,):
            raise ValueError(f"action must be 3 numbers [steer, accel, brake], not {a.shape}")
        for name, v in zip(("steer", "accel", "brake"), a.tolist()):
            if not math.isfinite(v):
                raise ValueError(f"action component {name} is {v}; it must be finite")
        controls = [tuple(np.clip(a, self.action_space.low, self.action_space.high).tolist())]
        if self._drivers is not None:
            controls += zip(*(c.tolist() for c in self._drivers.act(*self._for_drivers)))
        grip_use = self._advance(controls)
        self._time, self._steps = self._time + self.control_dt, self._steps + 1
        self._follow_cars()
        obs, info = self._observe(controls[0][0], controls[0][2], grip_use)   # observe,
        r = float(reward.total(info["reward_terms"]))                        # reward,
        terminated, truncated = self._episode_end(info)                      # the end
        return obs, r, terminated, truncated, info

    @property
    def opponent_lap_times(self):
        """Each opponent's completed lap times (s), in the order of opponent_poses."""
        return [list(times) for times in self._lap_times[1:]]

    def _grid(self, start_s, speed, start_position, skills):
        """Compete mode's cars on TORCS's grid, its line at start_s, all moving at speed (m/s),
        ours in start_position, the opponents' skills shuffled; their race distances."""
        n, rng = self.n_opponents + 1, self.np_random
        self.opponent_skills = tuple(skills[k] for k in rng.permutation(self.n_opponents))
        behind, offset = starting_grid(self.track, n)
        ours = start_position - 1
        place = [ours] + [p for p in range(n) if p != ours]         # grid place of each car
        jitter = rng.uniform(-self.grid_jitter_m, self.grid_jitter_m, (2, n))
        jitter[:, 0] = 0.0                                           # ours stands exactly
        s0, d0 = -(behind[place] + jitter[0]), offset[place] + jitter[1]
        self._cars = [CarState(*self.track.point_at(start_s + s, d), speed) for s, d in zip(s0, d0)]
        skills = [SKILLS[SKILL_NAMES.index(k)] for k in self.opponent_skills]
        self._drivers = ScriptedDrivers(self.track, skills, self.control_dt, start_s + s0[1:],
                                        d0[1:])
        return s0

    def _advance(self, controls):
        """All cars through the action's substeps, with contact after each; ours' grip use."""
        surfaces = [(1.0, ROLLING_RESISTANCE) if on else (OFF_TRACK_GRIP, OFF_TRACK_ROLLING)
                    for on in self._on_track]       # read once per action, from the last step
        pairs, grip_use = pairs_in_reach(*self._motion, self.control_dt, *self._pairs), 0.0
        for _ in range(self._n_sub):
            uses = [car_advance(car, *control, self.physics_dt, *surface)
                    for car, control, surface in zip(self._cars, controls, surfaces)]
            grip_use = max(grip_use, uses[0])
            if pairs:
                touching, hit = collide(self._cars, pairs, self._touching, self._damage)
                self._collisions += sum(a == 0 for a, _ in touching - self._touching)
                self._touching = touching
                if hit:                         # an impulse: any car may now reach any other
                    pairs = list(zip(*(v.tolist() for v in self._pairs)))
        return grip_use

    def _follow_cars(self):
        """Where every car is now: on the track (piece, s, offset, heading), its race distance
        and laps, on or off the tarmac; what the drivers and the contact check read next."""
        poses = np.array([car.pose for car in self._cars])
        rear = np.array([(c.x, c.y, c.yaw, c.vx, c.vy) for c in self._cars])
        self._piece, s, offset, heading = self.track.locate(poses[:, 0], poses[:, 1], self._piece)
        length = self.track.length
        if self._s is not None:                   # progress along the track, of every car
            ds = (s - self._s + 0.5 * length) % length - 0.5 * length
            self._race = self._race + ds
            self._count_laps(ds)
        self._s, self._offset, self._heading, self._poses = s, offset, heading, poses
        self._on_track = (np.abs(offset) <= 0.5 * self.track.width).tolist()
        self._progress[self._steps % len(self._progress)] = float(self._race[0] - self._race_start)
        # for the drivers: each car's speed along the track and extent across it
        v_along = rear[:, 3] * np.cos(heading) + rear[:, 4] * np.sin(heading)
        rel = rear[:, 2] - heading
        half_across = 0.5 * (CAR_LENGTH * np.abs(np.sin(rel)) + CAR_WIDTH * np.abs(np.cos(rel)))
        self._for_drivers = (s, offset, heading, v_along, half_across, rear[:, :3])
        self._motion = (poses[:, 0], poses[:, 1], np.hypot(rear[:, 3], rear[:, 4]))

    def _count_laps(self, ds):
        """Every car's laps: line k is at race distance k x length; line 0 (from the grid)
        starts lap 1, line k >= 1 completes lap k, timed where the step crossed it."""
        line = self._next_line * self.track.length
        for k in np.flatnonzero(self._race >= line).tolist():
            t_cross = self._time - self.control_dt * (self._race[k] - line[k]) / ds[k]
            if self._next_line[k] >= 1:
                self._lap_times[k].append(float(t_cross - self._lap_start[k]))
            self._lap_start[k] = t_cross
            self._next_line[k] += 1

    def _observe(self, steer, brake, grip_use):
        """(the 29 values, info): SCR's readings of our car where _follow_cars left it."""
        car, (x, y, yaw), poses = self._cars[0], self._poses[0], self._poses
        track_pos = self._offset[0] / (0.5 * self.track.width)
        angle = float(_wrap(self._heading[0] - yaw))
        ranges = (self.track.rangefinders(x, y, yaw, self.angles_deg, RANGE_MAX)
                  if self._on_track[0] else np.full(N_RANGEFINDERS, -1.0))    # SCR's -1 off it
        sensor = opponents_sensor(x, y, yaw, poses[1:, 0], poses[1:, 1])    # all 200 alone
        speed_x, speed_y, wheel_spin = car_readings(car, brake)
        laps, scr_rpm = self._lap_times[0], car.rpm * SCR_RPM_PER_RPM
        info = {"angle": angle, "track": ranges, "trackPos": float(track_pos),
                "speedX": speed_x * MS_TO_KMH, "speedY": speed_y * MS_TO_KMH, "speedZ": 0.0,
                "wheelSpinVel": np.array(wheel_spin), "rpm": scr_rpm, "gear": car.gear,
                "distRaced": float(self._race[0] - self._race_start),
                "distFromStart": float(self._s[0]), "lap": len(laps),
                "curLapTime": self._time - self._lap_start[0],
                "lastLapTime": laps[-1] if laps else 0.0, "lap_times": list(laps),
                "racePos": 1 + int(np.sum(self._race[1:] > self._race[0])),
                "opponents": sensor, "damage": float(self._damage[0]),
                "pose": (float(x), float(y), float(_wrap(yaw))),
                "reward_terms": reward.reward_terms(speed_x, angle, track_pos, steer,
                                                  **self.reward_kwargs), "grip_use": grip_use}
        if self.n_opponents:
            info.update(opponent_poses=np.column_stack((poses[1:, :2], _wrap(poses[1:, 2]))),
                        race_distances=self._race.copy(), collisions=self._collisions)
        obs = scaled_observation(angle, ranges, track_pos, info["speedX"], info["speedY"],
                                 0.0, wheel_spin, scr_rpm)
        return obs, info

    def _episode_end(self, info):
        window_ago = self._progress[(self._steps - self._window) % len(self._progress)]
        ends = {"off_track": abs(info["trackPos"]) > 1.0,
                "backwards": math.cos(info["angle"]) < 0.0,
                "no_progress": (self._steps >= self._window
                                and info["distRaced"] - window_ago < self._min_progress_m),
                "max_laps": self.max_laps is not None and info["lap"] >= self.max_laps,
                "max_steps": self._steps >= self.max_steps}
        reason = next((name for name, ended in ends.items() if ended), None)
        if reason is not None:
            info["end_reason"] = reason
        terminated = reason in END_REASONS[:3]
        return terminated, reason is not None and not terminated

gym.register(id="TorcsAalborg-v0", entry_point="torcs_env:TorcsEnv")
