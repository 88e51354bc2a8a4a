"""Our simulator against real TORCS (§3.3, §4.2): the same controllers, driven by the same
`scr.ScrClient`, in TORCS and in `scr.ScrServer`, side by side; and TORCS's robots' lap times.

    python benchmarks/real_torcs.py --torcs PREFIX            # TORCS runs are cached
    python benchmarks/real_torcs.py --torcs PREFIX --fresh    # measure TORCS again
    python benchmarks/real_torcs.py                           # ours against the cached TORCS

PREFIX is a TORCS with the scr_server robot built headless: the reference's build, vtorcs-RL-color
from github.com/ugo-nama-kun/gym_torcs (../shared/tools/real-torcs/build.sh builds it; its
scr_server listens on UDP 3101 and calls the robot every 0.2 s, as ours). Each TORCS run writes
the race file (Aalborg, one car, 3 laps) into PREFIX, starts `PREFIX/bin/torcs -T`, drives one
program from the grid and stops TORCS. TORCS's results are kept in --cache, so a stopped run
resumes and the figures are printed and drawn without TORCS.

| program | what the controller does |
|---|---|
| launch | full throttle from rest for 6 s, then full brake until stopped |
| brake100 | full throttle to 100 km/h, then full brake until stopped (the start straight) |
| flying | a lap at LAP_SAFE_KMH, full throttle down the longest straight (from 390's exit over the line), full brake BRAKE_AT_M past the line until stopped |
| coast | full throttle to 100 km/h, then neither pedal for 3 s |
| corner | LAP_SAFE_KMH, but v from CORNER_LEAD_M before one of the tightest corners (radius 12.2 m) to its end; v bisected to the highest at which the car stays on the track |
| step v, steer, pedals | full throttle to v on the start straight, then a fixed steer and fixed pedals for STEP_S (until \|trackPos\| > STEP_EDGE): how fast the heading turns |
| flying step | the flying lap's program, then FLYING_STEP_M before the line a fixed small steer at full throttle for STEP_S |
| pulse | the same, but the steer held for one message, then 0 until PULSE_S |
| fast step | the flying lap's program, then FAST_STEP_AT_M past the line (~150 km/h) a fixed steer and pedals for STEP_S |
| weave | full throttle to v on the start straight (or the fast step's approach), then a steer whose sign flips every message or two for WEAVE_S (the throttle may differ left and right) |
| lock v, brake | full throttle to v on the start straight (or the fast step's approach), then the brake alone for LOCK_S: how much slower than they roll do the wheels turn, and do they lock (wheelSpinVel 0)? |
| exit | LAP_SAFE_KMH into one of the tightest corners, then from its middle the throttle at EXIT_ACCEL and SimpleDriver's steer until EXIT_M past its end: does the rear step out? |
| lap v | one lap at a constant target speed v |
| actor | each --actor (default: the committed actor), 2 laps |

Every program steers with SCR's SimpleDriver rule, (angle - trackPos / 2) / steer lock, and
holds its target speed with pedals in proportion to the error. Robots (ROBOTS) race 3 laps
alone, ROBOT_RACES times each; their lap times come from TORCS's log. The figure
(results/real_torcs.png): speed against time (launch, flying) and against distance (actor), and
each step steer's turn rate in ours against TORCS's.
"""
import argparse
import contextlib
import hashlib
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import scr  # noqa: E402
from torcs_env import STEER_LOCK, WHEEL_RADIUS_FRONT, Track  # noqa: E402

TORCS_RACE = Path("share/games/torcs/config/raceman/quickrace.xml")    # the copy -T reads
RACE_XML = """<?xml version="1.0" encoding="UTF-8"?>
<!DOCTYPE params SYSTEM "params.dtd">
<params name="Quick Race">
  <section name="Header"><attstr name="name" val="Quick Race"/>
    <attnum name="priority" val="10"/></section>
  <section name="Tracks"><attnum name="maximum number" val="1"/>
    <section name="1"><attstr name="name" val="aalborg"/><attstr name="category" val="road"/>
    </section></section>
  <section name="Races"><section name="1"><attstr name="name" val="Quick Race"/></section>
  </section>
  <section name="Quick Race"><attnum name="distance" unit="km" val="0"/>
    <attstr name="type" val="race"/><attstr name="starting order" val="drivers list"/>
    <attstr name="display mode" val="results only"/><attstr name="display results" val="no"/>
    <attstr name="restart" val="yes"/><attnum name="laps" val="{laps}"/></section>
  <section name="Drivers"><attnum name="maximum number" val="40"/>
    <attnum name="focused idx" val="{idx}"/><attstr name="focused module" val="{module}"/>
    <section name="1"><attnum name="idx" val="{idx}"/><attstr name="module" val="{module}"/>
    </section></section>
</params>
"""
TORCS_PORT = 3101
DT = 0.2                       # s per message: the reference's build, and ours
TRACK = Track.aalborg()
STRAIGHT_M = 178.4             # from 390's exit to the line ("400", "403"); the hairpin at 180
LAP_SAFE_KMH = 40.0            # both cars lap Aalborg at this target speed
BRAKE_AT_M = 90.0              # the flying program's braking point, past the line
CORNER_LEAD_M, CORNER_EXIT_M = 50.0, 40.0   # the corner program: its speed from, and to
BISECT = (LAP_SAFE_KMH, 120.0, 6)      # corner speeds: low, high, halvings (to 1.25 km/h)
LAP_FROM_M = 50.0              # a constant-speed lap is timed from here to here a lap on
# Step steers on the start straight: at each speed each steer held STEP_S with each (accel, brake)
STEP_KMH, STEP_STEERS = (45.0, 60.0, 90.0, 120.0), (0.1, 0.3, 0.6, 1.0)
STEP_PEDALS = ((0.2, 0.0), (1.0, 0.0), (1.0, 0.25), (1.0, 0.5), (0.0, 0.25), (0.0, 0.5),
               (0.0, 1.0))
STEP_S, STEP_EDGE = 1.0, 0.95
# and small steers at full throttle from FLYING_STEP_M before the line on the flying lap (~125 km/h)
FLYING_STEERS, FLYING_STEP_M = (0.02, 0.05, 0.1), 70.0
# and a steer pulse there, one message long, then straight for PULSE_S: does the heading go on?
PULSE_STEERS, PULSE_S = (0.1, 0.3, 0.6), 1.6
# and steps at the flying lap's top speed, FAST_STEP_AT_M past the line (~150 km/h): (steer, accel,
# brake), the actor's corrections there (cached by key: not in SETTINGS)
FAST_STEPS, FAST_STEP_AT_M = ((0.1, 1.0, 0.0), (0.3, 1.0, 0.0), (0.1, 1.0, 0.25), (0.3, 1.0, 0.25),
                              (0.1, 0.1, 0.0), (0.3, 0.1, 0.0)), 30.0
# and weaves on the start straight: at v the steer's sign flipped every `every` messages for
# WEAVE_S, the throttle accel steering left and accel_right steering right: the jittery
# corrections an actor makes (v, steer, accel, accel_right, every; cached by key); v 0: on the
# flying lap, FAST_STEP_AT_M past the line
WEAVES = tuple((v, steer, 1.0, 1.0, 1) for v in (90.0, 120.0) for steer in (0.3, 0.6, 0.9)) + \
    tuple((110.0, steer, accel, 0.2, every) for every in (1, 2) for steer in (0.6, 0.9)
          for accel in (1.0, 0.2)) + tuple((0.0, steer, 1.0, 1.0, 2) for steer in (0.3, 0.6))
WEAVE_S = 1.6
EXIT_ACCEL, EXIT_M = 1.0, 60.0
# and stops: from each v on the start straight (v 0: FAST_STEP_AT_M past the line on the flying
# lap) the brake alone, held LOCK_S
LOCK_KMH, LOCK_BRAKES, LOCK_S = (60.0, 90.0, 0.0), (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0), 1.0
LAP_TARGETS_KMH = (40.0, 50.0, 60.0, 70.0)
# (robot, driver index): car1-trb1's entry in each robot's own file; damned drives its own car
ROBOTS = (("bt", 2), ("berniw", 3), ("olethros", 2), ("inferno", 3), ("damned", 0))
MAX_STEPS = 3000               # a car that stopped on the track ends its program here
ROBOT_RACES = 7                # TORCS's robots do not lap identically race to race
# What the cached TORCS runs were driven with; a cache with other settings is measured again.
SETTINGS = (f"safe {LAP_SAFE_KMH} brake at {BRAKE_AT_M} corner {CORNER_LEAD_M}/{CORNER_EXIT_M}"
            f" lap from {LAP_FROM_M} max steps {MAX_STEPS} pedals /5 /10 steer SimpleDriver"
            f" steps {STEP_KMH} {STEP_STEERS} {STEP_PEDALS} {STEP_S} {STEP_EDGE} flying steps"
            f" {FLYING_STEERS} {FLYING_STEP_M} pulses {PULSE_STEERS} {PULSE_S}"
            f" angle speedY wheelSpinVel steer recorded")


# ---- The controllers (the same for TORCS and ours) ----------------------------------------------
def simple_steer(g):
    """SCR's SimpleDriver: toward the axis, (angle - trackPos / 2) / steer lock, + left."""
    return max(-1.0, min(1.0, (g["angle"][0] - 0.5 * g["trackPos"][0]) / STEER_LOCK))


def hold_speed(g, target_kmh):
    """[steer, accel, brake] toward target_kmh: pedals in proportion to the error."""
    error = target_kmh - g["speedX"][0]
    return [simple_steer(g), min(max(error / 5.0, 0.0), 1.0), min(max(-error / 10.0, 0.0), 1.0)]


def corners(track, max_radius=12.2):
    """{first segment's name: (start s, end s)} of each run of arcs of radius <= max_radius."""
    found, s, first = {}, 0.0, None
    for seg in track.segments:
        length = sum(lg for lg, _ in seg.pieces())
        first = (first or (seg.name, s)) if seg.kind != "str" and seg.radius <= max_radius \
            else None
        if first:
            found[first[0]] = (first[1], s + length)
        s += length
    return found


def distance_from_line(dist_from_start, dist_raced):
    """s from the line (m), laps counted, from SCR's readings: distRaced counts from the grid,
    just behind the line (TORCS's, 10 m) or on it (ours)."""
    return dist_from_start + TRACK.length * round((dist_raced - dist_from_start) / TRACK.length)


def held_controls(name, arg):
    """(v to reach first, steer, accel, brake) a step-like program holds."""
    if name == "step":
        return arg
    if name == "fast step":
        return (0.0, *arg)
    if name == "weave":                          # (v, steer, accel, accel_right, every)
        return (*arg[:3], 0.0)
    return (0.0, arg, 1.0, 0.0)                  # flying step, pulse: a steer at full throttle


def program(name, arg):
    """decide(groups, t) -> [steer, accel, brake], or None to stop, for one program."""
    length = TRACK.length
    phase = {}                     # "t": when braking (or coasting) began
    driver = scr.actor_driver(arg) if name == "actor" else None      # arg: the agent

    def brake_to_rest(g, t):
        phase.setdefault("t", t)
        stopped = g["speedX"][0] < 1.0 or t - phase["t"] > 15.0
        return None if stopped else [simple_steer(g), 0.0, 1.0]

    def flying_lap(g, d):
        """LAP_SAFE_KMH round the lap, full throttle down the longest straight."""
        on_straight = d > length - STRAIGHT_M
        return [simple_steer(g), 1.0, 0.0] if on_straight else hold_speed(g, LAP_SAFE_KMH)

    def decide(g, t):
        d, v = distance_from_line(g["distFromStart"][0], g["distRaced"][0]), g["speedX"][0]
        if name == "launch":
            return [simple_steer(g), 1.0, 0.0] if t < 6.0 else brake_to_rest(g, t)
        if name in ("brake100", "coast"):
            if "t" not in phase and v < 100.0:
                return [simple_steer(g), 1.0, 0.0]
            if name == "brake100":
                return brake_to_rest(g, t)
            phase.setdefault("t", t)
            return None if t - phase["t"] > 3.0 else [simple_steer(g), 0.0, 0.0]
        if name == "flying":
            if d > length + BRAKE_AT_M or "t" in phase:
                return brake_to_rest(g, t)
            return flying_lap(g, d)
        if name in ("flying step", "pulse") and d < length - FLYING_STEP_M or \
                (name == "fast step" or name in ("weave", "lock") and not arg[0]) and \
                d < length + FAST_STEP_AT_M:
            return flying_lap(g, d)
        if name in ("step", "flying step", "pulse", "fast step", "weave"):  # fixed steer, pedals
            v_test, steer, accel, brake = held_controls(name, arg)
            if "t" not in phase and v < v_test:      # the step: up to speed on the axis first
                return [simple_steer(g), 1.0, 0.0]
            phase.setdefault("t", t)
            held = t - phase["t"]
            done = held >= {"pulse": PULSE_S, "weave": WEAVE_S}.get(name, STEP_S) - 1e-9
            if name == "pulse" and held >= DT - 1e-9:       # a pulse: one message of steer
                steer = 0.0
            if name == "weave" and round(held / DT) // arg[4] % 2:     # a weave: its sign
                steer, accel = -steer, arg[3]
            return None if done or abs(g["trackPos"][0]) > STEP_EDGE else [steer, accel, brake]
        if name == "lock":
            v_test, brake = arg
            if "t" not in phase and v < v_test:
                return [simple_steer(g), 1.0, 0.0]
            phase.setdefault("t", t)
            return None if t - phase["t"] >= LOCK_S - 1e-9 else [simple_steer(g), 0.0, brake]
        if name == "corner":
            (start, end), v_test = arg
            if abs(g["trackPos"][0]) > 1.0 or d > end + CORNER_EXIT_M:
                return None
            return hold_speed(g, v_test if d > start - CORNER_LEAD_M else LAP_SAFE_KMH)
        if name == "exit":
            if abs(g["trackPos"][0]) > 1.0 or d > arg[1] + EXIT_M:
                return None
            if d < exit_from(arg):
                return hold_speed(g, LAP_SAFE_KMH)
            return [simple_steer(g), EXIT_ACCEL, 0.0]
        if name == "lap":
            off, done = abs(g["trackPos"][0]) > 1.0, d > length + LAP_FROM_M + 10.0
            return None if off or done else hold_speed(g, arg)
        off = abs(g["trackPos"][0]) > 1.0      # TORCS's walls would hold a car that left it
        return None if off or d > 2 * length + 20.0 else driver(g)   # "actor"
    return decide


# ---- Running a program in TORCS and in ours -----------------------------------------------------
def write_race(prefix, module, idx, laps=3):
    """TORCS's quick race: Aalborg, one car (a robot's module and driver index), laps."""
    (prefix / TORCS_RACE).write_text(RACE_XML.format(module=module, idx=idx, laps=laps))


@contextlib.contextmanager
def torcs_running(prefix, log_path, wait_for=None):
    """TORCS in text mode, in its own process group, killed with it on the way out; waits
    until its log shows wait_for."""
    home = prefix / "home"
    with open(log_path, "w") as log:                  # stdbuf: the log line by line
        proc = subprocess.Popen(["stdbuf", "-oL", str(prefix / "bin" / "torcs"), "-T",
                                 "-nofuel", "-nolaptime"], cwd=home, stdout=log,
                                env={**os.environ, "HOME": str(home)},
                                stderr=subprocess.STDOUT, start_new_session=True)
    try:
        for _ in range(100):
            if wait_for is None or wait_for in Path(log_path).read_text():
                break
            if proc.poll() is not None:
                raise SystemExit(f"TORCS stopped before its scr_server car was ready: see "
                                 f"{log_path}")
            time.sleep(0.1)
        else:
            raise SystemExit(f"TORCS's scr_server did not start within 10 s: see {log_path}")
        yield proc
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def serve_until_closed(server):
    try:
        server.serve(1)
    except OSError:             # its socket closed under it: the program ended
        pass


def run(where, decide, prefix=None):
    """Drive decide in TORCS or ours; one sample per message: t, speedX, distRaced,
    distFromStart, trackPos, lastLapTime, the accel and brake answered, angle, speedY, the
    four wheelSpinVel, and the steer answered."""
    record = []

    def driver(g):
        t = len(record) * DT
        action = decide(g, t)
        record.append([round(t, 1)] + [round(g[k][0], 4) for k in (
            "speedX", "distRaced", "distFromStart", "trackPos", "lastLapTime")]
            + ([round(x, 4) for x in action[1:]] if action else [0.0, 0.0])
            + [round(g["angle"][0], 4), round(g["speedY"][0], 4)]
            + [round(x, 4) for x in g["wheelSpinVel"]]
            + [round(action[0], 4) if action else 0.0])
        return action

    def drive(host, port):
        client = scr.ScrClient(driver, host, port, connect_s=10.0, max_steps=MAX_STEPS,
                               log=lambda _: None)
        try:
            client.drive()
        finally:
            client.close()

    if where == "TORCS":
        write_race(prefix, "scr_server", 0)
        with torcs_running(prefix, "/tmp/real_torcs.log", "Waiting for request"):
            drive("localhost", TORCS_PORT)
        return record
    server = scr.ScrServer(port=0, host="127.0.0.1", laps=3, timeout_s=1.0, log=lambda _: None)
    threading.Thread(target=serve_until_closed, args=(server,), daemon=True).start()
    try:
        drive("127.0.0.1", server.port)
    finally:
        server.close()
    return record


def robot_laps(prefix, module, idx):
    """Each race's lap times (s) of one robot alone on Aalborg over 3 laps, from TORCS's log."""
    log = Path("/tmp/real_torcs_robot.log")
    races = []
    for _ in range(ROBOT_RACES):
        write_race(prefix, module, idx)
        with torcs_running(prefix, log) as proc, contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=120)
        races.append([float(x) for x in re.findall(r"^lap \d+: ([\d.]+)", log.read_text(), re.M)])
    return races


# ---- Measurements -------------------------------------------------------------------------------
def measure(where, runs, actors, prefix=None, save=lambda: None):
    """Every program's record, from runs {key: record} or driven (and added to runs when
    prefix or where is ours); the corners' highest speeds, bisected. Returns
    (records by program, {corner: km/h, or None if LAP_SAFE_KMH already fails})."""
    def get(key, name, arg=None):
        if key not in runs:
            if where == "TORCS" and prefix is None:
                raise SystemExit(f"TORCS's '{key}' run is not in the cache: pass --torcs "
                                 f"PREFIX to measure it")
            runs[key] = run(where, program(name, arg), prefix)
            save()
        return runs[key]

    records = {name: get(name, name) for name in ("launch", "brake100", "flying", "coast")}
    records.update({f"lap {v:.0f}": get(f"lap {v:.0f}", "lap", v) for v in LAP_TARGETS_KMH})
    records.update({step_key(*case): get(step_key(*case), "step", case) for case in step_cases()})
    records.update({f"flying step {x}": get(f"flying step {x}", "flying step", x)
                    for x in FLYING_STEERS})
    records.update({f"pulse {x}": get(f"pulse {x}", "pulse", x) for x in PULSE_STEERS})
    records.update({fast_key(case): get(fast_key(case), "fast step", case) for case in FAST_STEPS})
    records.update({weave_key(*case): get(weave_key(*case), "weave", case) for case in WEAVES})
    records.update({lock_key(v, b): get(lock_key(v, b), "lock", (v, b))
                    for v in LOCK_KMH for b in LOCK_BRAKES})
    records.update({exit_key(c): get(exit_key(c), "exit", window)
                    for c, window in corners(TRACK).items()})
    records.update({f"actor {a.name}": get(f"actor {a.digest}", "actor", a) for a in actors})
    top = {}
    for corner, window in corners(TRACK).items():
        def passes(v):
            end = get(f"corner {corner} {v:.2f}", "corner", (window, v))[-1]
            return abs(end[4]) <= 1.0 and distance_from_line(end[3], end[2]) > window[1] + \
                CORNER_EXIT_M - 1.0
        low, high, halvings = BISECT
        if not passes(low):
            top[corner] = None
            continue
        for _ in range(halvings):
            v = 0.5 * (low + high)
            low, high = (v, high) if passes(v) else (low, v)
        top[corner] = low
    return records, top


def speed_at(record, t):
    return next((r[1] for r in record if r[0] >= t - 1e-9), float("nan"))


def last_run_start(record, holds):
    """The first sample of the run at the record's end in which holds(sample) is true (the
    last sample, where the program stopped, has no pedals and is not tested)."""
    k = len(record) - 1
    while k > 0 and holds(record[k - 1]):
        k -= 1
    return record[k]


def braking(record):
    """(speed km/h, metres, seconds) from the first full-brake sample of the final stop."""
    first = last_run_start(record, lambda r: r[7] == 1.0 and r[6] == 0.0)
    return first[1], record[-1][2] - first[2], record[-1][0] - first[0]


def coast_loss(record):
    """km/h lost per second with neither pedal, at the record's end."""
    first = last_run_start(record, lambda r: r[6] == 0.0 and r[7] == 0.0)
    return (first[1] - record[-1][1]) / (record[-1][0] - first[0])


def step_cases():
    return [(v, steer, accel, brake) for accel, brake in STEP_PEDALS for v in STEP_KMH
            for steer in STEP_STEERS]


def step_key(v, steer, accel, brake):
    return f"step {v:.0f} {steer} {accel} {brake}"


def weave_key(v, steer, accel, accel_right, every):
    return f"weave {v:.0f} {steer} {accel} {accel_right} every {every} for {WEAVE_S}"


def lock_key(v, brake):
    return f"lock {v:.0f} {brake} for {LOCK_S}"


def braked(records, v, brake):
    """The samples of a lock program after its first braked message, while faster than 10 km/h
    (a car at rest reads 0 too)."""
    start = step_start(records[lock_key(v, brake)], v or None, FAST_STEP_AT_M)
    return [r for r in start[1:] if r[1] > 10.0]


def lightest_lock(records, v):
    """The lightest of LOCK_BRAKES from v km/h at which some wheel reads 0 while braked, and
    the lightest at which all four do (None: none did)."""
    def locked(brake, wheels):
        return any(wheels(abs(w) < 1e-3 for w in r[10:14]) for r in braked(records, v, brake))
    return tuple(next((b for b in LOCK_BRAKES if locked(b, wheels)), None) for wheels in (any, all))


def front_slip(records, v, brake):
    """The front wheels' mean spin over their rolling speed (speedX over the radius) while
    braked: 1 rolling, 0 locked."""
    return statistics.mean(0.5 * (r[10] + r[11]) * WHEEL_RADIUS_FRONT / (r[1] / 3.6)
                           for r in braked(records, v, brake))


def exit_key(corner):
    return f"exit {corner} {EXIT_ACCEL} to {EXIT_M:.0f}"


def exit_from(window):
    """s (m from the line) where a corner's exit program opens the throttle: its middle."""
    return 0.5 * (window[0] + window[1])


def fast_key(case):
    return f"fast step {' '.join(map(str, case))} at {FAST_STEP_AT_M:.0f} s {STEP_S}"


def step_start(record, v_kmh=None, from_line_m=-FLYING_STEP_M):
    """The samples of a step program from its step on: from reaching v_kmh, or (flying)
    from_line_m from the line."""
    def started(r):
        if v_kmh is not None:
            return r[1] >= v_kmh
        return distance_from_line(r[3], r[2]) >= TRACK.length + from_line_m
    return record[next(k for k, r in enumerate(record) if started(r)):]


def yaw_rate(step):
    """rad/s the heading turned (toward the left) from 0.2 s after the step (the first message
    answered) to its end; None if it left the track before 0.6 s."""
    if len(step) < 4:
        return None
    return (step[1][8] - step[-1][8]) / (step[-1][0] - step[1][0])   # track minus car heading


def time_between(record, s_from, s_to):
    """Seconds from passing s_from to passing s_to (m from the line), interpolated."""
    s = [distance_from_line(r[3], r[2]) for r in record]

    def passing(target):
        k = next((k for k in range(1, len(s)) if s[k] >= target > s[k - 1]), None)
        if k is None:
            return None
        return record[k - 1][0] + DT * (target - s[k - 1]) / (s[k] - s[k - 1])
    start, end = passing(s_from), passing(s_to)
    return None if start is None or end is None else end - start


def lap_times(record):
    times = []
    for r in record:
        if r[5] > 0 and (not times or r[5] != times[-1]):
            times.append(r[5])
    return times


def off_track_at(record):
    return next((distance_from_line(r[3], r[2]) for r in record if abs(r[4]) > 1.0), None)


def steer_change(record, above_kmh=130.0):
    """The mean |change of steer| from one message to the next while faster than above_kmh
    (None if never): how much the driver weaves at speed."""
    changes = [abs(b[14] - a[14]) for a, b in zip(record, record[1:]) if a[1] > above_kmh]
    return statistics.mean(changes) if changes else None


def widest_in(record, window):
    """The largest |trackPos| between the window's ends (m from the line)."""
    return max(abs(r[4]) for r in record
               if window[0] <= distance_from_line(r[3], r[2]) <= window[1])


def report(results, robots):
    """Prints both sims' figures side by side, and ours against TORCS where they compare."""
    (torcs, torcs_top), (ours, ours_top) = results["TORCS"], results["ours"]
    print(f"\n{'':44s}{'TORCS':>26s}{'ours':>26s}   ours vs TORCS")

    def row(label, measured, text=lambda x: f"{x:.1f}"):
        t, o = measured
        compare = f"   {o / t - 1:+.1%}" if isinstance(t, float) and isinstance(o, float) else ""
        print(f"{label:44s}{text(t):>26s}{text(o):>26s}{compare}")

    for t in (1, 2, 4, 6):
        row(f"launch: speedX at {t} s (km/h)", [speed_at(r["launch"], t) for r in (torcs, ours)])
    for name, label in (("launch", "full brake from 6 s of launch (m)"),
                        ("brake100", "full brake from 100 km/h (m)"),
                        ("flying", "full brake, the flying lap's straight (m)")):
        stops = [braking(r[name]) for r in (torcs, ours)]
        row(label, [stop[1] for stop in stops])
        row("   from km/h, in s", [f"{stop[0]:.0f} km/h, {stop[2]:.1f} s" for stop in stops],
            str)
    row("coast from 100 km/h (km/h lost per s)", [coast_loss(r["coast"]) for r in (torcs, ours)],
        lambda x: f"{x:.2f}")
    for corner, (start, _) in corners(TRACK).items():
        row(f"corner {corner} at {start:.0f} m: top constant km/h",
            [top[corner] for top in (torcs_top, ours_top)],
            lambda x: "fails at 40" if x is None else f"{x:.1f}")
    print(f"\nstep steers held {STEP_S:.0f} s: how fast the heading turns (rad/s), TORCS / ours")
    errors = []
    for accel, brake in STEP_PEDALS:
        print(f"  accel {accel}, brake {brake}" + "".join(f"{f'steer {x}':>14s}"
                                                        for x in STEP_STEERS))
        for v in STEP_KMH:
            cells = []
            for steer in STEP_STEERS:
                key = step_key(v, steer, accel, brake)
                t, o = (yaw_rate(step_start(r[key], v)) for r in (torcs, ours))
                cells.append("-" if t is None or o is None else f"{t:.2f} / {o:.2f}")
                errors += [] if t is None or o is None else [abs(o - t)]
            print(f"    {v:.0f} km/h{'':12s}" + "".join(f"{c:>14s}" for c in cells))
    print(f"  |ours - TORCS|: median {statistics.median(errors):.3f} rad/s, mean "
          f"{statistics.mean(errors):.3f}, over the {len(errors)} steps on the track in both")
    for x in FLYING_STEERS:
        steps = [step_start(r[f"flying step {x}"]) for r in (torcs, ours)]
        print(f"  steer {x} at full throttle from {FLYING_STEP_M:.0f} m before the line, at "
              f"{steps[0][0][1]:.0f} / {steps[1][0][1]:.0f} km/h: turns at "
              f"{yaw_rate(steps[0]):.2f} / {yaw_rate(steps[1]):.2f} rad/s, mean speedY "
              + " / ".join(f"{statistics.mean(r[9] for r in step[1:]):+.1f}" for step in steps)
              + " km/h")
    for x in PULSE_STEERS:
        turned = []
        for r in (torcs, ours):
            pulse = step_start(r[f"pulse {x}"])
            turned.append(f"{pulse[0][8] - pulse[1][8]:.3f} -> {pulse[0][8] - pulse[-1][8]:.3f}")
        print(f"  steer {x} for one message there, then 0: heading turned (rad) at the pulse's "
              f"end -> {PULSE_S:.1f} s on: {turned[0]} / {turned[1]}")
    for steer, accel, brake in FAST_STEPS:
        steps = [step_start(r[fast_key((steer, accel, brake))], None, FAST_STEP_AT_M)
                 for r in (torcs, ours)]
        turns = [yaw_rate(step) for step in steps]
        print(f"  steer {steer}, accel {accel}, brake {brake} {FAST_STEP_AT_M:.0f} m past the "
              f"line, at {steps[0][0][1]:.0f} / {steps[1][0][1]:.0f} km/h: turns at "
              + " / ".join("-" if x is None else f"{x:.2f}" for x in turns) + " rad/s, widest "
              "speedY on the track " + " / ".join(
                  f"{max((abs(r[9]) for r in step if abs(r[4]) <= 1.0), default=0):.0f}"
                  for step in steps) + " km/h")
    for case in WEAVES:
        weaves = [step_start(r[weave_key(*case)], case[0] or None, FAST_STEP_AT_M)
                  for r in (torcs, ours)]
        swing = [max(r[8] for r in w) - min(r[8] for r in w) for w in weaves]
        where = f"{case[0]:.0f} km/h" if case[0] else (f"{FAST_STEP_AT_M:.0f} m past the line, "
                                                       f"{weaves[0][0][1]:.0f} / "
                                                       f"{weaves[1][0][1]:.0f} km/h")
        print(f"  weave +-{case[1]} every {case[4]} at {where}, throttle {case[2]} / "
              f"{case[3]} (left / right), {WEAVE_S} s: heading swings {swing[0]:.2f} / "
              f"{swing[1]:.2f} rad, widest speedY "
              + " / ".join(f"{max(abs(r[9]) for r in w):.0f}" for w in weaves) + " km/h")
    for v in LOCK_KMH:
        where = f"{v:.0f} km/h" if v else f"{FAST_STEP_AT_M:.0f} m past the line"
        print(f"  the brake alone from {where}: the front wheels' spin over their rolling speed "
              + ", ".join(f"{b}: " + " / ".join(f"{front_slip(r, v, b):.2f}" for r in (torcs, ours))
                          for b in LOCK_BRAKES)
              + "; the lightest that locks a wheel, all four (wheelSpinVel 0) " + " / ".join(
                  ", ".join("none" if b is None else f"{b}" for b in lightest_lock(r, v))
                  for r in (torcs, ours)))
    for corner, window in corners(TRACK).items():
        exits = [[x for x in r[exit_key(corner)] if distance_from_line(x[3], x[2]) >=
                  exit_from(window)] for r in (torcs, ours)]
        print(f"  exit of corner {corner} at throttle {EXIT_ACCEL}: "
              + " / ".join(f"{e[0][1]:.0f} -> {e[-1][1]:.0f} km/h in {e[-1][0] - e[0][0]:.1f} s"
                           for e in exits) + ", widest speedY "
              + " / ".join(f"{max(abs(x[9]) for x in e):.0f}" for e in exits) + " km/h, widest "
              "|trackPos| " + " / ".join(f"{max(abs(x[4]) for x in e):.2f}" for e in exits))
    print()
    row("lap at 40 km/h: widest |trackPos|, corner 20",
        [widest_in(r["lap 40"], corners(TRACK)["20"]) for r in (torcs, ours)],
        lambda x: f"{x:.2f}")
    for v in LAP_TARGETS_KMH:
        def lap(rec):
            off = off_track_at(rec)
            return f"off at {off:.0f} m" if off is not None else time_between(
                rec, LAP_FROM_M, TRACK.length + LAP_FROM_M)
        row(f"lap at {v:.0f} km/h, {LAP_FROM_M:.0f} m to {LAP_FROM_M:.0f} m (s)",
            [lap(r[f"lap {v:.0f}"]) for r in (torcs, ours)],
            lambda x: x if isinstance(x, str) else f"{x:.1f}")
    for key in (k for k in torcs if k.startswith("actor ")):
        print(key)
        for k in (0, 1):
            laps = [lap_times(r[key]) for r in (torcs, ours)]
            row(f"   lap {k + 1} (s, SCR's lastLapTime)",
                [lt[k] if len(lt) > k else None for lt in laps],
                lambda x: "-" if x is None else f"{x:.2f}")
        row("   off the track at (m from the line)", [off_track_at(r[key]) for r in (torcs, ours)],
            lambda x: "stays on" if x is None else f"{x:.0f}")
        row("   steer change a message above 130 km/h",
            [steer_change(r[key]) for r in (torcs, ours)],
            lambda x: "-" if x is None else f"{x:.2f}")
    if robots:
        print(f"\nTORCS's robots alone on Aalborg, {ROBOT_RACES} races of 3 laps each (s):")
        for name, races in robots.items():
            third = [race[2] for race in races if len(race) == 3]
            if not third:
                print(f"  {name:10s} did not finish 3 laps")
                continue
            print(f"  {name:10s} lap 3: median {statistics.median(third):.1f} ({min(third):.1f}"
                  f"-{max(third):.1f}); best lap {min(t for race in races for t in race):.1f}")


def figure(records, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (launch, flying, actor, steps) = plt.subplots(1, 4, figsize=(20, 4.2))
    for (who, r), colour in zip(records.items(), ("black", "tab:red")):
        launch.plot([x[0] for x in r["launch"]], [x[1] for x in r["launch"]], color=colour,
                    label=who)
        straight = [(distance_from_line(x[3], x[2]) - TRACK.length, x[1]) for x in r["flying"]]
        straight = [(d, v) for d, v in straight if d > -STRAIGHT_M - 30]
        flying.plot(*zip(*straight), color=colour, label=who)
        first = next(k for k in r if k.startswith("actor "))
        actor.plot([distance_from_line(x[3], x[2]) for x in r[first]],
                   [x[1] for x in r[first]], color=colour, label=who)
    for (accel, brake), colour in zip(STEP_PEDALS, plt.cm.tab10.colors):
        pairs = [[yaw_rate(step_start(records[who][step_key(v, steer, accel, brake)], v))
                  for who in ("TORCS", "ours")] for v in STEP_KMH for steer in STEP_STEERS]
        pairs = [p for p in pairs if None not in p]
        if pairs:
            steps.scatter(*zip(*pairs), s=14, color=colour, label=f"accel {accel}, brake {brake}")
    steps.axline((0, 0), slope=1, color="grey", lw=0.8)
    steps.set(xlabel="TORCS (rad/s)", ylabel="ours (rad/s)",
              title=f"Step steers held {STEP_S:.0f} s: how fast the heading turns")
    launch.set(xlabel="time (s)", ylabel="speedX (km/h)",
               title="Full throttle from rest for 6 s, then full brake")
    flying.set(xlabel="metres past the line", ylabel="speedX (km/h)",
               title=f"Flying lap: the longest straight, full brake {BRAKE_AT_M:.0f} m on")
    actor.set(xlabel="metres from the line, 2 laps", ylabel="speedX (km/h)",
              title="The actor (until it leaves the track)")
    for ax in (launch, flying, actor, steps):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    print(f"\nwrote {path}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--torcs", type=Path, help="PREFIX of a TORCS built with scr_server")
    parser.add_argument("--fresh", action="store_true", help="measure TORCS again")
    parser.add_argument("--cache", type=Path, default=ROOT / "results" / "real_torcs.json")
    parser.add_argument("--actor", type=Path, nargs="+", help="actors to drive 2 laps (the "
                        "figure shows the first)", default=[ROOT / "results" / "actor_aalborg.pt"])
    parser.add_argument("--figure", type=Path, default=ROOT / "results" / "real_torcs.png")
    args = parser.parse_args()
    if args.torcs is not None and not (args.torcs / "bin" / "torcs").exists():
        raise SystemExit(f"no TORCS at {args.torcs} (no bin/torcs): build one first (see this "
                         f"file's docstring)")
    cache = json.loads(args.cache.read_text()) if args.cache.exists() and not args.fresh else {}
    if cache.get("settings", SETTINGS) != SETTINGS:
        if args.torcs is None:
            raise SystemExit(f"{args.cache} was measured with other programs ({cache['settings']}"
                             f", now {SETTINGS}): pass --torcs PREFIX to measure them again")
        cache.pop("TORCS")                                 # the robots' races still hold
    torcs, robots = cache.get("TORCS", {}), cache.get("robots", {})

    def save():
        tmp = args.cache.with_suffix(".tmp")
        tmp.write_text(json.dumps({"settings": SETTINGS, "TORCS": torcs, "robots": robots}))
        tmp.replace(args.cache)

    import torch
    from ddpg import DDPG
    torch.set_num_threads(1)
    actors = []
    for path in args.actor:
        try:
            actors.append(DDPG.load_actor(path))
        except (OSError, ValueError) as e:
            raise SystemExit(f"real_torcs.py: {e}")
        actors[-1].name = str(path)
        actors[-1].digest = hashlib.sha256(path.read_bytes()).hexdigest()[:12]  # its TORCS run
    results = {"TORCS": measure("TORCS", torcs, actors, args.torcs, save)}
    if args.torcs is not None:
        for module, idx in ROBOTS:
            if module not in robots:
                robots[module] = robot_laps(args.torcs, module, idx)
                save()
        write_race(args.torcs, "scr_server", 0, 2)     # TORCS's race as run.sh starts it
    results["ours"] = measure("ours", {}, actors)
    report(results, robots)
    figure({who: records for who, (records, _) in results.items()}, args.figure)


if __name__ == "__main__":
    main()
