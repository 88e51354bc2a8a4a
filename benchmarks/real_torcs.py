"""Our simulator against real TORCS (§3.3, §4.2): the same controllers, driven by the same
`scr.ScrClient`, in TORCS and in `scr.ScrServer`, side by side; TORCS's robots' lap times; and
any actor's greedy laps in both.

    python benchmarks/real_torcs.py --torcs PREFIX            # TORCS's runs are cached
    python benchmarks/real_torcs.py --torcs PREFIX --fresh    # measure TORCS again
    python benchmarks/real_torcs.py [--report]                # ours against the cached TORCS
    python benchmarks/real_torcs.py --torcs PREFIX --actors A.pt B.pt [--laps 2] [--repeats 10]

PREFIX is a TORCS built by tools/build_torcs.sh (docs/real_torcs.md): the reference's build,
vtorcs-RL-color from github.com/ugo-nama-kun/gym_torcs, whose scr_server listens on UDP 3101 and
calls its client every 0.2 s, as ours. Each TORCS run writes PREFIX's quick race (Aalborg, one
car), starts `PREFIX/bin/torcs -T` in a process group of its own, drives one program from the
grid and kills that group. Outputs go to --out (runs/real_torcs/): TORCS's runs (the cache,
torcs_runs.json, started from results/real_torcs.json when absent, so that a stopped run
resumes and ours can be compared without TORCS), the figure (real_torcs.png), TORCS's logs and
the actors' results (actors.json); --report also writes results/real_torcs.md.

| program | what the controller does |
|---|---|
| launch | full throttle from rest for 6 s, then full brake until stopped |
| brake100 | full throttle to 100 km/h, then full brake until stopped (the start straight) |
| flying | a lap at LAP_SAFE_KMH, full throttle down the longest straight (from 390's exit over the line), full brake BRAKE_AT_M past the line until stopped |
| coast | full throttle to 100 km/h, then neither pedal for 3 s |
| corner | LAP_SAFE_KMH, but v from CORNER_LEAD_M before one of the tightest corners (radius 12.2 m) to its end; v bisected to the highest at which the car stays on the track |
| step v, steer, pedals | full throttle to v on the start straight, then a fixed steer and fixed pedals for STEP_S (until \\|trackPos\\| > STEP_EDGE): how fast the heading turns |
| flying step | the flying lap's program, then FLYING_STEP_M before the line a fixed small steer at full throttle for STEP_S |
| pulse | the same, but the steer held for one message, then 0 until PULSE_S |
| fast step | the flying lap's program, then FAST_STEP_AT_M past the line (~150 km/h) a fixed steer and pedals for STEP_S |
| weave | full throttle to v on the start straight (or the fast step's approach), then a steer whose sign flips every message or two for WEAVE_S (the throttle may differ left and right) |
| lock v, brake | full throttle to v on the start straight (or the fast step's approach), then the brake alone for LOCK_S: how much slower than they roll do the wheels turn, and do they lock (wheelSpinVel 0)? |
| exit | LAP_SAFE_KMH into one of the tightest corners, then from its middle the throttle at EXIT_ACCEL and SimpleDriver's steer until EXIT_M past its end: does the rear step out? |
| lap v | one lap at a constant target speed v |
| actor | the committed actor (results/actor_aalborg.pt), 2 laps; and ACTOR_REPEATS greedy races of it as --actors drives them, race k nudged by k NUDGE |

Every program steers with SCR's SimpleDriver rule, (angle - trackPos / 2) / steer lock, and
holds its target speed with pedals in proportion to the error. Robots (ROBOTS) race 3 laps
alone, ROBOT_RACES times each; their lap times come from TORCS's log. The figure: speed
against time (launch, flying) and against distance (actor), and each step steer's turn rate
in ours against TORCS's.

--actors: each actor's greedy race alone on Aalborg from the grid (TORCS's, 10 m behind the
line; ours, from the line), stopped where a TorcsEnv episode would end (END_REASONS: off the
track, backwards, no progress, its --laps, or STEPS_PER_LAP a lap), in TORCS and in ours:
its lap times (SCR's lastLapTime), how and where it ended; --repeats k: k races, race j with
every steer nudged by j NUDGE (TORCS's race is deterministic, an actor's course in it chaotic).
"""
import argparse
import contextlib
import hashlib
import inspect
import json
import math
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
from torcs_env import (  # noqa: E402
    BRAKE_DECEL, BRAKE_SLIP, BRAKE_TORQUE_DECEL, CG_TO_REAR, ENGINE_BRAKE_NM, FRONT_LOCK_BRAKE,
    FRONT_LOCK_BRAKE_AT_FULL_THROTTLE, FRONT_TURN_SHARE, G, GRIP_ACROSS, GRIP_ALONG,
    GRIP_SPINNING, POWER_UNDERSTEER, REAR_BRAKE_SLIP, REAR_SLIP_LAG_S, REAR_SLIP_S2, REV_MAX,
    SHIFT_S, SLIDING_GRIP, STEER_LOCK, STEER_SPEED, UNDERSTEER_MS, WHEEL_RADIUS_FRONT, WHEELBASE,
    YAW_LIMIT_POWER_S_PER_M, YAW_LIMIT_RAD_S, TorcsEnv, Track)

COMMITTED_ACTOR = ROOT / "results" / "actor_aalborg.pt"
COMMITTED_CACHE = ROOT / "results" / "real_torcs.json"   # TORCS's runs, read, never written
REPORT = ROOT / "results" / "real_torcs.md"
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
BUILT_RACE = ("scr_server", 0, 2)     # the race tools/build_torcs.sh leaves in PREFIX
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
class Torcs:
    """A TORCS built by tools/build_torcs.sh (PREFIX), checked at once; each race it runs is
    PREFIX's quick race, rewritten, in text mode, its log in log_dir."""

    NEEDED = (("bin/torcs", "the start-up script"),
              ("lib/torcs/drivers/scr_server/scr_server.so", "the SCR server robot"),
              ("share/games/torcs/tracks/road/aalborg/aalborg.xml", "Aalborg"))

    def __init__(self, prefix, log_dir):
        self.prefix, self.log_dir = Path(prefix).resolve(), Path(log_dir)
        missing = [f"{self.prefix / path} ({what})" for path, what in self.NEEDED
                   if not (self.prefix / path).exists()]
        if missing:
            raise SystemExit(
                f"real_torcs.py: no usable TORCS at {self.prefix}: missing "
                f"{', '.join(missing)}. Build one with tools/build_torcs.sh GYM_TORCS_GIT_DIR "
                f"{self.prefix} (docs/real_torcs.md).")
        commit = self.prefix / "gym_torcs_commit"
        self.build = commit.read_text().strip() if commit.exists() else "unknown commit"
        (self.prefix / "home").mkdir(exist_ok=True)
        self.log_dir.mkdir(parents=True, exist_ok=True)

    @staticmethod
    def _wait_for_client(proc, log_path, timeout_s=20.0):
        """Until scr_server says it waits for its client (TORCS loads the track first)."""
        deadline = time.monotonic() + timeout_s
        while "Waiting for request" not in log_path.read_text(errors="replace"):
            if proc.poll() is not None:
                raise SystemExit(f"TORCS stopped before its scr_server car was ready: see "
                                 f"{log_path}")
            if time.monotonic() > deadline:
                raise SystemExit(f"TORCS's scr_server did not wait for a client within "
                                 f"{timeout_s:.0f} s: see {log_path}")
            time.sleep(0.1)

    def write_race(self, module, idx, laps):
        """The quick race text mode runs: Aalborg, one car (a robot's module and driver index)."""
        (self.prefix / TORCS_RACE).write_text(RACE_XML.format(module=module, idx=idx, laps=laps))

    @contextlib.contextmanager
    def race(self, module="scr_server", idx=0, laps=3, log_name="torcs.log"):
        """TORCS running one race, in a process group of its own that is killed on the way out
        (also when this program is interrupted or terminated); for scr_server, once it waits
        for its client. Yields (process, log path)."""
        self.write_race(module, idx, laps)
        log_path, home = self.log_dir / log_name, self.prefix / "home"
        with open(log_path, "w") as log:              # stdbuf: the log line by line
            proc = subprocess.Popen(["stdbuf", "-oL", str(self.prefix / "bin" / "torcs"), "-T",
                                     "-nofuel", "-nolaptime"], cwd=home, stdout=log,
                                    stderr=subprocess.STDOUT, start_new_session=True,
                                    env={**os.environ, "HOME": str(home)})
        try:
            if module == "scr_server":
                self._wait_for_client(proc, log_path)
            yield proc, log_path
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            self.write_race(*BUILT_RACE)             # PREFIX left as it was built


def serve_until_closed(server, summaries):
    try:
        summaries.extend(server.serve(1))
    except OSError:             # its socket closed under it: the program ended
        pass


def drive(driver, where, torcs=None, laps=3, max_steps=MAX_STEPS):
    """One race of driver (scr.ScrClient's: groups -> action or None) from the grid: in TORCS
    (its race of laps, port TORCS_PORT) or in ours (scr.ScrServer, training mode: alone, from
    the line). Returns (the client's summary, ours' server summary or None)."""
    def connect(host, port):
        client = scr.ScrClient(driver, host, port, connect_s=10.0, max_steps=max_steps,
                               log=lambda _: None)
        try:
            return client.drive()
        finally:
            client.close()

    if where == "TORCS":
        with torcs.race("scr_server", 0, laps):
            return connect("localhost", TORCS_PORT), None
    server = scr.ScrServer(port=0, host="127.0.0.1", laps=laps, timeout_s=1.0,
                           log=lambda _: None)
    summaries = []
    serving = threading.Thread(target=serve_until_closed, args=(server, summaries), daemon=True)
    serving.start()
    try:
        summary = connect("127.0.0.1", server.port)
    finally:
        server.close()
        serving.join(5.0)
    return summary, (summaries[0] if summaries else None)


def run(where, decide, torcs=None):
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

    drive(driver, where, torcs)
    return record


def robot_laps(torcs, module, idx):
    """Each race's lap times (s) of one robot alone on Aalborg over 3 laps, from TORCS's log
    (text mode prints the leader's laps)."""
    races = []
    for _ in range(ROBOT_RACES):
        with torcs.race(module, idx, 3, "robot.log") as (proc, log), \
                contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=120)
        races.append([float(x) for x in re.findall(r"^lap \d+: ([\d.]+)", log.read_text(), re.M)])
    return races


# ---- Actors alone on Aalborg: greedy laps from the start ----------------------------------------
# TorcsEnv's episode ends (END_REASONS), judged on SCR's readings so that TORCS's race, which
# neither leaving the track (Aalborg has walls) nor a stop ends, ends where an episode would.
_ENV_DEFAULTS = inspect.signature(TorcsEnv).parameters
NO_PROGRESS_S = _ENV_DEFAULTS["no_progress_window_s"].default
NO_PROGRESS_KMH = _ENV_DEFAULTS["no_progress_kmh"].default
STEPS_PER_LAP = 1500           # 300 s a lap: an actor still on the track but this slow has stalled
# TORCS's race is deterministic, but a marginal actor's is chaotic: a steer a millionth (the
# last of the 6 digits SCR writes) different at the start can decide whether TORCS's car spins
# 800 m on. --repeats k races the actor k times, race j with every steer nudged by j NUDGE.
NUDGE = 1e-6


def weights_digest(agent):
    """A short hash of the actor's weights: its TORCS run is cached by it (a file saved again
    in another format is the same actor)."""
    h = hashlib.sha256()
    for name, tensor in agent.actor.state_dict().items():
        h.update(name.encode())
        h.update(tensor.detach().cpu().numpy().tobytes())
    return h.hexdigest()[:12]


def greedy_laps(agent, where, laps, torcs=None, nudge=0.0):
    """The actor's greedy race from the grid alone on Aalborg for `laps` laps, in TORCS or
    ours, stopped as TorcsEnv would stop an episode; its lap times (SCR's lastLapTime), how it
    ended and where, and its samples (t, speedX, m from the line, trackPos, steer). nudge is
    added to every steer answered (see NUDGE)."""
    greedy = scr.actor_driver(agent)

    def act(g):
        steer, accel, brake = greedy(g)
        return [max(-1.0, min(1.0, steer + nudge)), accel, brake]
    window = round(NO_PROGRESS_S / DT)
    samples, raced, laps_done, end = [], [], [], {}

    def driver(g):
        t, v = len(samples) * DT, g["speedX"][0]
        d = distance_from_line(g["distFromStart"][0], g["distRaced"][0])
        raced.append(g["distRaced"][0])
        lap_time = g["lastLapTime"][0]
        if lap_time > 0 and (not laps_done or lap_time != laps_done[-1]):
            laps_done.append(lap_time)
        ends = {"off_track": abs(g["trackPos"][0]) > 1.0,
                "backwards": math.cos(g["angle"][0]) < 0.0,
                "no_progress": len(raced) > window and
                raced[-1] - raced[-1 - window] < NO_PROGRESS_KMH / 3.6 * NO_PROGRESS_S,
                "max_laps": len(laps_done) >= laps,
                "max_steps": len(samples) >= laps * STEPS_PER_LAP}
        reason = next((name for name, ended in ends.items() if ended), None)
        action = None if reason else act(g)
        samples.append([round(t, 1), round(v, 2), round(d, 2), round(g["trackPos"][0], 4),
                        round(action[0], 4) if action else 0.0])
        if reason:
            end.update(reason=reason, at_m=round(d, 1), t_s=round(t, 1), kmh=round(v, 1))
        return action

    # TORCS's race one lap longer, so that it is not shut down before the last lap's time is read
    client, server = drive(driver, where, torcs, laps + 1 if where == "TORCS" else laps,
                           max_steps=None)
    if not end:                                         # the server ended it first
        last = samples[-1] if samples else [0.0, 0.0, 0.0]
        reason = server["end"] if server else client["end"]
        end.update(reason=reason, at_m=last[2], t_s=last[0], kmh=last[1])
    fast = [abs(b[4] - a[4]) for a, b in zip(samples, samples[1:]) if a[1] > 130.0]
    return {"lap_times": laps_done[:laps], **end, "samples": samples,
            "steer_change_above_130": statistics.mean(fast) if fast else None}


ACTOR_LAPS, ACTOR_REPEATS = 2, 10     # the committed actor's nudged greedy races (--report)


def nudged_races(agent, where, torcs=None, laps=ACTOR_LAPS, repeats=ACTOR_REPEATS):
    """greedy_laps `repeats` times, race k nudged by k NUDGE, without their samples."""
    races = [greedy_laps(agent, where, laps, torcs, k * NUDGE) for k in range(repeats)]
    return [{key: v for key, v in race.items() if key != "samples"} for race in races]


def evaluate_actors(paths, laps, torcs, out, repeats=1):
    """Each actor's greedy laps in TORCS and in ours, `repeats` races each (race k with its
    steer nudged by k NUDGE), printed and written to out/actors.json."""
    import torch
    from ddpg import DDPG
    torch.set_num_threads(1)
    results_path = out / "actors.json"
    saved = json.loads(results_path.read_text()) if results_path.exists() else {}
    print(f"Greedy laps alone on Aalborg from the grid ({laps} laps; the race stops where a "
          f"TorcsEnv episode would end), TORCS {torcs.build} at {torcs.prefix} and ours:")
    for path in paths:
        try:
            agent = DDPG.load_actor(path)
        except (OSError, ValueError) as e:
            raise SystemExit(f"real_torcs.py: {e}")
        row = {"actor": str(path), "weights": weights_digest(agent), "laps": laps,
               "nudge": NUDGE, "torcs_build": torcs.build}
        for where in ("TORCS", "ours"):
            row[where] = [greedy_laps(agent, where, laps, torcs, k * NUDGE)
                          for k in range(repeats)]
            for k, r in enumerate(row[where]):
                times = ", ".join(f"{t:.2f}" for t in r["lap_times"]) or "none"
                label = f"{path}" + (f" (nudge {k})" if repeats > 1 else "")
                print(f"  {label:44s} {where:5s}  laps (s): {times:16s} ended: {r['reason']} at "
                      f"{r['at_m']:.0f} m from the line, {r['t_s']:.1f} s, {r['kmh']:.0f} km/h")
            if repeats > 1:
                done = [r["lap_times"] for r in row[where] if r["reason"] == "max_laps"]
                medians = [statistics.median(lap) for lap in zip(*done)]
                print(f"  {'':44s} {where:5s}  {len(done)} of {repeats} races drove all {laps} "
                      f"laps" + (f"; median laps (s): {', '.join(f'{t:.2f}' for t in medians)}"
                                 if done else ""))
        saved[f"{path} {row['weights']} {laps} laps x{repeats}"] = row
        results_path.write_text(json.dumps(saved))
    print(f"wrote {results_path} (with each race's samples: t, speedX, m from the line, "
          f"trackPos, steer)")


# ---- Measurements -------------------------------------------------------------------------------
def measure(where, runs, actor, torcs=None, save=lambda: None):
    """Every program's record, from runs {key: record} or driven (and added to runs) in ours
    or, given torcs, in TORCS; the corners' highest speeds, bisected. Returns (records by
    program, {corner: km/h, or None if LAP_SAFE_KMH already fails}); the actor's record is
    None when TORCS's is neither cached nor measurable."""
    def get(key, name, arg=None, optional=False):
        if key not in runs:
            if where == "TORCS" and torcs is None:
                if optional:
                    return None
                raise SystemExit(f"TORCS's '{key}' run is not in the cache: pass --torcs "
                                 f"PREFIX (a TORCS built by tools/build_torcs.sh) to measure it")
            runs[key] = run(where, program(name, arg), torcs)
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
    records["actor"] = get(f"actor {actor.digest}", "actor", actor, optional=True)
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
    if torcs["actor"] is not None:
        key = "actor"
        print(f"the committed actor, {COMMITTED_ACTOR.relative_to(ROOT)}")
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
        if r["actor"] is not None:
            actor.plot([distance_from_line(x[3], x[2]) for x in r["actor"]],
                       [x[1] for x in r["actor"]], color=colour, label=who)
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


# ---- The report: results/real_torcs.md ----------------------------------------------------------
TYRE_MU, ASPHALT_FRICTION = 1.6, 1.2   # car1-trb1.xml's Wheels mu; aalborg.xml's asphalt-aa-bw1


def mean_decel(records, v, brake):
    """m/s^2 the brake alone slowed the car by over its LOCK_S, from v (0: the flying lap)."""
    r = step_start(records[lock_key(v, brake)], v or None, FAST_STEP_AT_M)
    return (r[0][1] - r[-1][1]) / 3.6 / (r[-1][0] - r[0][0])


def spread(values, fmt="{:.2f}"):
    """'a-b' (or 'a') over the values that are not None."""
    values = [x for x in values if x is not None]
    if not values:
        return "-"
    low, high = fmt.format(min(values)), fmt.format(max(values))
    return low if low == high else f"{low}-{high}"


def steps_where(records, cases):
    return [yaw_rate(step_start(records[step_key(*case)], case[0])) for case in cases]


def race_summary(race):
    """'laps 97.69, 92.21' or 'off_track at 855 m (lap 1 97.52)'."""
    laps = ", ".join(f"{t:.2f}" for t in race["lap_times"])
    if race["reason"] == "max_laps":
        return f"laps {laps}"
    return f"{race['reason']} at {race['at_m']:.0f} m" + (f" (laps {laps})" if laps else "")


def markdown(results, robots, torcs_build, greedy):
    """The report of both cars' measurements, the model's fitted parts and where they differ."""
    (torcs, torcs_top), (ours, ours_top) = results["TORCS"], results["ours"]
    both = (torcs, ours)
    lines = []
    add = lines.append

    def row(label, cells, diff=""):
        add(f"| {label} | {cells[0]} | {cells[1]} | {diff} |")

    def pct(pairs):
        return " / ".join(f"{o / t - 1:+.1%}" for t, o in pairs)

    def joined(values, fmt="{:.2f}"):
        return " / ".join("-" if x is None else fmt.format(x) for x in values)

    add("# Our simulator against real TORCS")
    add("")
    add("Written by `python benchmarks/real_torcs.py --report` (docs/real_torcs.md: how to build "
        "and run TORCS). TORCS here is the reference implementation's own build, vtorcs-RL-color "
        f"of gym_torcs ({torcs_build}): TORCS 1.3.x with the `scr_server` robot on UDP 3101, "
        "which calls its client every 0.2 s, built headless by tools/build_torcs.sh and run in "
        "text mode, with its own car (car1-trb1: Cx 0.345) on Aalborg (asphalt friction 1.2). "
        "Ours is `scr.py`'s server in front of `TorcsEnv`.")
    add("")
    add("The same programs drive both cars through the same `scr.ScrClient`, one SCR message "
        "every 0.2 s: SCR's SimpleDriver steering, (angle - trackPos / 2) / steer lock, with "
        "pedals holding a target speed, then fixed steers and pedals (the benchmark's docstring "
        "lists the programs). Leaving the tarmac does not end a race in TORCS (Aalborg has "
        "walls), so a program that turns stops where the car leaves it: only driving on the "
        "track is compared. The figure, speed against time and distance and each step steer's "
        "turn rate in both, is drawn by the same command (runs/real_torcs/real_torcs.png).")
    add("")
    add("## Measurements")
    add("")
    add("| measured (SCR readings, 0.2 s steps) | TORCS | ours | ours against TORCS |")
    add("|---|---|---|---|")
    launch = [[speed_at(r["launch"], t) for t in (1, 2, 4, 6)] for r in both]
    row("launch, full throttle from rest: speedX at 1 / 2 / 4 / 6 s (km/h)",
        [joined(x, "{:.1f}") for x in launch], pct(zip(*launch)))
    for name, label in (("launch", "full brake after 6 s of the launch"),
                        ("brake100", "full brake from 100 km/h (the start straight)"),
                        ("flying", "full brake at the end of the longest straight (flying lap)")):
        stops = [braking(r[name]) for r in both]
        row(label, [f"{v:.0f} km/h: {d:.1f} m, {t:.1f} s" for v, d, t in stops],
            f"distance {pct([(stops[0][1], stops[1][1])])}")
    for v in (90.0, 0.0):
        where = f"{v:.0f} km/h" if v else f"{FAST_STEP_AT_M:.0f} m past the line (flying lap)"
        decel = [[mean_decel(r, v, b) for b in (0.3, 0.4, 0.5)] for r in both]
        row(f"the brake alone at 0.3 / 0.4 / 0.5 for {LOCK_S:.0f} s from {where}: mean "
            f"deceleration (m/s^2)", [joined(x, "{:.1f}") for x in decel], pct(zip(*decel)))
    row("the brake alone for 1 s from 60 / 90 km/h (start straight) / the flying lap's "
        "~150 km/h: the lightest of 0.3, 0.4, ..., 1 at which a wheel's wheelSpinVel reads 0 "
        "(locked); at which all four do",
        ["; ".join(" / ".join("none" if b is None else f"{b}" for b in
                              [lightest_lock(r, v)[k] for v in LOCK_KMH]) for k in (0, 1))
         for r in both])
    row("... the front wheels' spin over their rolling speed while braked, brake 0.5 / 0.6 / "
        "0.7, from 60 / 90 / ~150 km/h",
        ["; ".join(joined([front_slip(r, v, b) for b in (0.5, 0.6, 0.7)]) for v in LOCK_KMH)
         for r in both])
    coast = [coast_loss(r["coast"]) for r in both]
    row("coast from 100 km/h, neither pedal (km/h lost per s)", [f"{x:.2f}" for x in coast],
        pct([coast]))
    names = list(corners(TRACK))
    tops = [[top[c] for c in names] for top in (torcs_top, ours_top)]
    where = " / ".join(f"{c} ({s:.0f} m)" for c, (s, _) in corners(TRACK).items())
    row(f"highest constant target speed (km/h, bisected to "
        f"{(BISECT[1] - BISECT[0]) / 2 ** BISECT[2]:.2f}) through the tightest corners "
        f"(radius 12.2 m): {where}", [joined(x, "{:.1f}") for x in tops],
        pct([(t, o) for t, o in zip(*tops) if t and o]))
    for accel, brake in ((0.2, 0.0), (1.0, 0.25), (0.0, 0.25), (0.0, 0.5)):
        cases = [(90.0, steer, accel, brake) for steer in STEP_STEERS]
        row(f"step steer {' / '.join(map(str, STEP_STEERS))} held {STEP_S:.0f} s at 90 km/h, "
            f"accel {accel}, brake {brake}: heading's turn (rad/s)",
            [joined(steps_where(r, cases)) for r in both])
    pairs = [(t, o) for t, o in zip(*(steps_where(r, step_cases()) for r in both))
             if t is not None and o is not None]
    errors = [abs(o - t) for t, o in pairs]
    row(f"all {len(step_cases())} step steers ({STEP_KMH[0]:.0f}-{STEP_KMH[-1]:.0f} km/h, "
        f"steer {STEP_STEERS[0]}-{STEP_STEERS[-1]}, {len(STEP_PEDALS)} pedal settings; the "
        f"figure's right panel), the {len(pairs)} that stay on the track in both",
        ["", ""], f"\\|ours - TORCS\\|: median {statistics.median(errors):.3f} rad/s, mean "
                  f"{statistics.mean(errors):.3f}")
    flying = [[step_start(r[f"flying step {x}"]) for x in FLYING_STEERS] for r in both]
    row(f"steer {' / '.join(map(str, FLYING_STEERS))} at full throttle from "
        f"{FLYING_STEP_M:.0f} m before the line on the flying lap "
        f"({spread([s[0][1] for f in flying for s in f], '{:.0f}')} km/h): turn (rad/s); mean "
        f"speedY (km/h)", [joined([yaw_rate(s) for s in f]) + "; " + joined(
            [statistics.mean(x[9] for x in s[1:]) for s in f], "{:+.1f}") for f in flying])
    pulses = [[step_start(r[f"pulse {x}"]) for x in PULSE_STEERS] for r in both]
    row(f"steer {' / '.join(map(str, PULSE_STEERS))} for one message there, then 0: heading "
        f"turned (rad) at the pulse's end -> {PULSE_S} s on",
        [" / ".join(f"{p[0][8] - p[1][8]:.3f} -> {p[0][8] - p[-1][8]:.3f}" for p in ps)
         for ps in pulses])
    fast = [[step_start(r[fast_key(case)], None, FAST_STEP_AT_M) for case in FAST_STEPS]
            for r in both]
    row(f"steer {' / '.join(str(c[0]) for c in FAST_STEPS)} for {STEP_S:.0f} s, accel "
        f"{' / '.join(str(c[1]) for c in FAST_STEPS)}, brake "
        f"{' / '.join(str(c[2]) for c in FAST_STEPS)}, {FAST_STEP_AT_M:.0f} m past the line on "
        f"the flying lap ({spread([s[0][1] for f in fast for s in f], '{:.0f}')} km/h): turn "
        f"(rad/s)", [joined([yaw_rate(s) for s in f]) for f in fast])

    def weave(r, case):
        w = step_start(r[weave_key(*case)], case[0] or None, FAST_STEP_AT_M)
        return max(x[8] for x in w) - min(x[8] for x in w), max(abs(x[9]) for x in w)
    for label, cases in (
            (f"weaves at 110 km/h, steer +-0.6 / +-0.9 flipped every 2 messages for {WEAVE_S} s, "
             "throttle 1 steering left and 0.2 right", [(110.0, s, 1.0, 0.2, 2) for s in
                                                        (0.6, 0.9)]),
            (f"fast weaves: steer +-0.3 / +-0.6 flipped every 2 messages at full throttle, "
             f"{FAST_STEP_AT_M:.0f} m past the line on the flying lap",
             [(0.0, s, 1.0, 1.0, 2) for s in (0.3, 0.6)])):
        cells = [[weave(r, c) for c in cases] for r in both]
        row(label + ": heading swing (rad); widest speedY (km/h)",
            [joined([x[0] for x in c]) + "; " + joined([x[1] for x in c], "{:.0f}")
             for c in cells])
    swings = [[weave(r, (v, s, 1.0, 1.0, 1))[0] for v in (90.0, 120.0) for s in (0.3, 0.6, 0.9)]
              for r in both]
    row("weaves flipped every message at full throttle, 90 and 120 km/h, steer +-0.3 to "
        "+-0.9: heading swing (rad)", [spread(x) for x in swings])
    exits = []
    for r in both:
        cells = []
        for c, window in corners(TRACK).items():
            e = [x for x in r[exit_key(c)] if distance_from_line(x[3], x[2]) >= exit_from(window)]
            cells.append((e[-1][1], max(abs(x[9]) for x in e), max(abs(x[4]) for x in e)))
        exits.append(cells)
    row(f"corner exits: {LAP_SAFE_KMH:.0f} km/h to the middle of corner "
        f"{' / '.join(names)}, then throttle {EXIT_ACCEL} with SimpleDriver's steer to "
        f"{EXIT_M:.0f} m past its end: km/h there; widest speedY (km/h); widest \\|trackPos\\|",
        ["; ".join(joined([x[k] for x in cells], fmt) for k, fmt in
                   ((0, "{:.0f}"), (1, "{:.0f}"), (2, "{:.2f}"))) for cells in exits])
    row(f"at {LAP_SAFE_KMH:.0f} km/h, the widest \\|trackPos\\| through corner 20",
        [f"{widest_in(r['lap 40'], corners(TRACK)['20']):.2f}" for r in both])

    def lap(rec):
        off = off_track_at(rec)
        return f"off at {off:.0f} m" if off is not None else \
            f"{time_between(rec, LAP_FROM_M, TRACK.length + LAP_FROM_M):.1f}"
    row(f"a lap at a constant {' / '.join(f'{v:.0f}' for v in LAP_TARGETS_KMH)} km/h, "
        f"{LAP_FROM_M:.0f} m past the line to {LAP_FROM_M:.0f} m past it a lap on (s)",
        [" / ".join(lap(r[f"lap {v:.0f}"]) for v in LAP_TARGETS_KMH) for r in both])
    add("")

    # the fitted parts, with the numbers they were fitted to
    stop_v, stop_m, _ = braking(torcs["brake100"])
    stop_g = (stop_v / 3.6) ** 2 / (2 * stop_m) / G
    pull = FRONT_TURN_SHARE * (45 / 3.6) * 1.0 * math.tan(STEER_LOCK)
    add("## The car and what it is fitted to")
    add("")
    add("The car is a kinematic bicycle with a grip limit; its constants come from TORCS's files "
        "where they exist. The parts marked CALIBRATED in `torcs_env.py` are fitted to the "
        "measurements above; two more follow from the car's data and geometry.")
    add("")
    add(f"1. *Grip.* TORCS's car stops from {stop_v:.0f} km/h in {stop_m:.1f} m, {stop_g:.1f} g "
        f"on average: more than its tyres' mu ({TYRE_MU}) times the asphalt's friction "
        f"({ASPHALT_FRICTION}), {TYRE_MU * ASPHALT_FRICTION:.2f} g, would give. Ours: an "
        f"ellipse with peaks of {GRIP_ALONG} g along the heading and {GRIP_ACROSS} g across "
        f"it, each growing with downforce; past the ellipse a sliding tyre keeps "
        f"{SLIDING_GRIP:.0%} (the car file's dynamic friction). Fitted to the three full stops "
        "and the four corners together.")
    decel = [[mean_decel(r, v, b) for v in (90.0, 0.0) for b in (0.3, 0.4, 0.5)] for r in both]
    add(f"2. *Brakes.* Below the lock the pedal slows our car as {BRAKE_DECEL:.0f} m/s^2 at "
        f"full pedal would, against the {BRAKE_TORQUE_DECEL:.0f} m/s^2 that TORCS's brake "
        "pressure, pads and discs compute; fitted to partial brakes from 60 and 100 km/h. "
        "Measured above, brake 0.3-0.5 for 1 s from 90 and ~150 km/h: ours' deceleration "
        f"differs from TORCS's by {min(o / t - 1 for t, o in zip(*decel)):+.0%} to "
        f"{max(o / t - 1 for t, o in zip(*decel)):+.0%}.")
    add(f"3. *Steering*, fitted to the step steers: the heading turns at u tan(delta) / (L (1 + "
        f"(1 + {POWER_UNDERSTEER} accel) (u / {UNDERSTEER_MS:.0f} m/s)^2)), a little "
        "understeer, more under power (the car's limited-slip differential); eased toward the "
        f"front tyres' limit, {YAW_LIMIT_RAD_S} rad/s over 1 + {YAW_LIMIT_POWER_S_PER_M} accel "
        "u under power; braked, that limit falls as 1 - (brake / lock)^2 to nothing at the "
        f"brake that locks the front wheels, {FRONT_LOCK_BRAKE} with the throttle shut and "
        f"{FRONT_LOCK_BRAKE_AT_FULL_THROTTLE} at full throttle (TORCS's car steered at full "
        f"brake goes straight). The rear tyres slip outward at {REAR_SLIP_S2} r u^2 m/s (r the "
        f"yaw rate), reached in about {REAR_SLIP_LAG_S} s (the speedY of the weaves and "
        f"pulses): above {math.sqrt(CG_TO_REAR / REAR_SLIP_S2):.0f} m/s, where that slip "
        "outgrows the CG's inward motion about the rear axle (r times the CG's "
        f"{CG_TO_REAR} m ahead of it), the car's speedY points out of the turn, as TORCS's does.")
    add(f"4. *Launch and coasting.* Each gear change cuts the drive for the car file's shift "
        f"time, {SHIFT_S} s. A spinning rear tyre drives with {GRIP_SPINNING} g (a little above "
        f"the file's dynamic friction, 80% of {TYRE_MU * ASPHALT_FRICTION:.2f}), fitted to the "
        f"launch with those pauses; engine braking is {ENGINE_BRAKE_NM:.0f} N m at "
        f"{REV_MAX:,.0f} rpm, fitted to the coast-down. The drag uses this build's Cx, 0.345.")
    lock_t, lock_o = ([lightest_lock(r, v)[1] for v in LOCK_KMH] for r in both)
    add(f"5. *Braked wheels slip, lock, read 0 and slide.* Where the pedal's torque, "
        f"{BRAKE_TORQUE_DECEL:.0f} m/s^2 at full pedal (TORCS's number), is past the tyres' "
        "grip along, the wheels lock: TORCS's wheelSpinVel reads 0 on all four from brake "
        f"{joined(lock_t, '{}')} (60 / 90 / ~150 km/h), ours from {joined(lock_o, '{}')}, and "
        "the car slows alike whatever the pedal past that; ours slides at "
        f"{SLIDING_GRIP:.0%} of its grip along. Short of the lock TORCS's braked wheels turn "
        "slower than they roll, the more the nearer the lock; ours by the slip ratio "
        f"{BRAKE_SLIP} x / (1 - x + {BRAKE_SLIP} x), x the pedal's torque over the grip along, "
        f"the rear ones {REAR_BRAKE_SLIP:.2f} as much (fitted to the front wheels' spin above).")
    add(f"6. *The steered wheels' pull* (not fitted). In a steady turn the front tyres carry "
        f"{CG_TO_REAR}/{WHEELBASE:.2f} of the cornering force, square to the steered wheels, "
        f"so tan(delta) of it pulls against the motion: {pull:.1f} m/s^2 at full lock, 45 km/h "
        "and 1 rad/s, a slow corner's exit.")
    add(f"7. *The steering's speed* (the car file's, not fitted). The front wheels turn at most "
        f"{math.degrees(STEER_SPEED):.0f} degrees a second (car1-trb1's max steer speed, as "
        f"TORCS's steer.cpp applies it): a reversal from full lock to full lock takes "
        f"{2 * STEER_LOCK / STEER_SPEED:.2f} s of the 0.2 s step.")
    add("")

    # where the two cars still part
    def turns(r, speeds, steers, pedals):
        return steps_where(r, [(v, s, a, b) for v in speeds for s in steers for a, b in pedals])
    brake_over = [turns(r, (90.0, 120.0), (0.3, 0.6, 1.0), ((0.0, 0.25), (0.0, 0.5)))
                  for r in both]
    power_slow = [turns(r, (45.0, 60.0), (0.6, 1.0), ((1.0, 0.0),)) for r in both]
    shut_fast = [turns(r, (120.0,), (0.6, 1.0), ((0.2, 0.0),)) for r in both]
    fast_03 = [step_start(r[fast_key((0.3, 0.1, 0.0))], None, FAST_STEP_AT_M) for r in both]
    every1 = [[weave(r, (110.0, s, a, 0.2, 1))[0] for s in (0.6, 0.9) for a in (1.0,)]
              for r in both]
    fast_weave = [weave(r, (0.0, 0.6, 1.0, 1.0, 2)) for r in both]
    add("## Where the two cars part")
    add("")
    add("Our kinematic car has no yaw inertia, its tyres no time to build their force, and its "
        "rear tyres no grip limit of their own to lose to braking or to the drive. Measured:")
    add("")

    def tvo(torcs_text, ours_text):
        return f"TORCS's car {torcs_text}, ours {ours_text}"
    add(f"* Braking 0.25 or 0.5 with the throttle shut and a steer of 0.3 or more at 90 and "
        f"120 km/h (brake oversteer): "
        + tvo(f"turns at {spread(brake_over[0])} rad/s", f"at {spread(brake_over[1])}") + ".")
    add(f"* Full throttle and a steer of 0.6 or full lock at 45-60 km/h: "
        + tvo(f"turns at {spread(power_slow[0])} rad/s", f"at {spread(power_slow[1])}")
        + f"; at 120 km/h with throttle 0.2 and the same steers: "
        + tvo(f"{spread(shut_fast[0])}", f"{spread(shut_fast[1])}") + ".")
    add(f"* Steer 0.3 at throttle 0.1, {FAST_STEP_AT_M:.0f} m past the line on the flying lap "
        f"({fast_03[0][0][1]:.0f} km/h): " + tvo(*(
            f"turns at {yaw_rate(x):.2f} rad/s with speedY up to "
            f"{max(abs(y[9]) for y in x if abs(y[4]) <= 1.0):.0f} km/h" for x in fast_03)) + ".")
    add(f"* A weave at 110 km/h flipped every message, throttle 1 steering left and 0.2 right, "
        f"steer +-0.6 / +-0.9: " + tvo(f"swings its heading by {joined(every1[0])} rad",
                                        f"by {joined(every1[1])}")
        + " (ours answers the throttle's change at once).")
    add("* A weave of +-0.6 flipped every two messages at ~150 km/h: "
        + tvo(f"slides (speedY up to {fast_weave[0][1]:.0f} km/h, heading swing "
              f"{fast_weave[0][0]:.2f} rad)", f"holds its line ({fast_weave[1][1]:.0f} km/h, "
              f"{fast_weave[1][0]:.2f} rad)") + ".")
    add("* Out of the tight corners at full throttle (power oversteer): "
        + tvo(f"steps its rear out (speedY up to {spread([x[1] for x in exits[0]], '{:.0f}')} "
              f"km/h) and turns into the corner (widest \\|trackPos\\| "
              f"{spread([x[2] for x in exits[0]])})",
              f"{spread([x[1] for x in exits[1]], '{:.0f}')} km/h and "
              f"{spread([x[2] for x in exits[1]])}") + ".")
    add(f"* At 1 s of the launch: " + tvo(f"{launch[0][0]:.0f} km/h", f"{launch[1][0]:.0f}")
        + ": TORCS applies the client's clutch, which our car does not model.")
    add("")

    add(f"## TORCS's robots alone on Aalborg, {ROBOT_RACES} races of 3 laps each")
    add("")
    add("Laps from TORCS's log, with car1-trb1 where the robot has an entry for it (damned "
        "drives its own car). `python benchmarks/opponents.py` prints our scripted levels' laps "
        "beside them.")
    add("")
    add("| robot | third lap: median (range), s | best lap, s |")
    add("|---|---|---|")
    for name, races in robots.items():
        third = [race[2] for race in races if len(race) == 3]
        best = min((t for race in races for t in race), default=None)
        add(f"| {name} | " + (f"{statistics.median(third):.1f} ({min(third):.1f}-"
                              f"{max(third):.1f})" if third else "no race of 3 laps")
            + f" | {'-' if best is None else f'{best:.1f}'} |")
    add("")

    add("## The committed actor in both")
    add("")
    actor = [r["actor"] for r in both]
    name = COMMITTED_ACTOR.relative_to(ROOT)
    if actor[0] is None:
        add(f"`{name}` has no TORCS run in the cache: run the benchmark with `--torcs PREFIX` "
            "to measure it.")
        add("")
        return "\n".join(lines)
    laps = [lap_times(r) for r in actor]
    offs = [off_track_at(r) for r in actor]
    add(f"`{name}`, trained only in our simulator, driven greedily from the grid for "
        f"{ACTOR_LAPS} laps through the same client, stopped where it leaves the track (the "
        "figure's third panel):")
    add("")
    add("| | TORCS | ours | ours against TORCS |")
    add("|---|---|---|---|")
    for k in range(ACTOR_LAPS):
        cells = [lt[k] if len(lt) > k else None for lt in laps]
        add(f"| lap {k + 1} (s, SCR's lastLapTime) | {joined(cells[:1])} | {joined(cells[1:])} | "
            + (pct([cells]) if None not in cells else "") + " |")
    add("| off the track at (m from the line) | " + " | ".join(
        "stays on" if x is None else f"{x:.0f}" for x in offs) + " | |")
    add("| mean steer change a message above 130 km/h | " + " | ".join(
        joined([steer_change(r)]) for r in actor) + " | |")
    add("")
    if greedy["TORCS"] is not None:
        add(f"TORCS's race is deterministic (the same answers give the same race), but the "
            f"actor's course in it is chaotic: {ACTOR_REPEATS} greedy races, race k with every "
            f"steer it answers nudged by k x {NUDGE:g} (about the last of the 6 significant "
            f"digits SCR writes), "
            "each stopped where a `TorcsEnv` episode would end (off the track, backwards, no "
            f"progress, {ACTOR_LAPS} laps):")
        add("")
        add("| | races that drive both laps | lap times of those (s) | how the others ended |")
        add("|---|---|---|---|")
        for who, races in greedy.items():
            done = [r for r in races if r["reason"] == "max_laps"]
            rest = [race_summary(r) for r in races if r["reason"] != "max_laps"]
            if len(done) > 2:                    # many: each lap's median and range
                times = "median " + ", ".join(
                    f"{statistics.median(lap):.2f} ({min(lap):.2f}-{max(lap):.2f})"
                    for lap in zip(*(r["lap_times"] for r in done)))
            else:
                times = "; ".join(", ".join(f"{t:.2f}" for t in r["lap_times"]) for r in done)
            add(f"| {who} | {len(done)} of {len(races)} | {times or '-'} | "
                f"{'; '.join(rest) or '-'} |")
        add("")
    add("Any actor, in TORCS and ours, greedy from the grid until its laps or the end of an "
        "episode: `python benchmarks/real_torcs.py --torcs PREFIX --actors A.pt B.pt --laps 2 "
        "[--repeats 10]`.")
    add("")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--torcs", type=Path, default=os.environ.get("TORCS_PREFIX"),
                        help="PREFIX of a TORCS built by tools/build_torcs.sh (default: "
                             "$TORCS_PREFIX); without it, TORCS's runs come from the cache")
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "real_torcs",
                        help="where the cache, the figure, TORCS's logs and the actors' "
                             "results go (default runs/real_torcs)")
    parser.add_argument("--cache", type=Path, help="TORCS's runs (default OUT/torcs_runs.json, "
                        f"started from {COMMITTED_CACHE.relative_to(ROOT)} when absent)")
    parser.add_argument("--fresh", action="store_true", help="measure TORCS again")
    parser.add_argument("--report", action="store_true",
                        help=f"also write {REPORT.relative_to(ROOT)}")
    parser.add_argument("--actors", type=Path, nargs="+", metavar="ACTOR",
                        help="instead: each actor file's greedy laps in TORCS and in ours")
    parser.add_argument("--laps", type=int, default=2, help="--actors: laps (default 2)")
    parser.add_argument("--repeats", type=int, default=1,
                        help=f"--actors: races of each actor, race k with its steer nudged by "
                             f"k x {NUDGE:g} (default 1: the plain greedy race)")
    args = parser.parse_args(argv)
    # a `kill` (SIGTERM) ends this program through its finally blocks, and with it TORCS
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(128 + signal.SIGTERM))
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    if args.laps < 1 or args.repeats < 1:
        parser.error(f"--laps and --repeats must be at least 1, got {args.laps}, {args.repeats}")
    torcs = Torcs(args.torcs, out) if args.torcs is not None else None
    if args.actors:
        if torcs is None:
            raise SystemExit("real_torcs.py --actors drives real TORCS: pass --torcs PREFIX (or "
                             "set TORCS_PREFIX), a TORCS built by tools/build_torcs.sh "
                             "GYM_TORCS_GIT_DIR PREFIX (docs/real_torcs.md)")
        evaluate_actors(args.actors, args.laps, torcs, out, args.repeats)
        return

    cache_path = args.cache or out / "torcs_runs.json"
    source = cache_path if cache_path.exists() else COMMITTED_CACHE
    cache = {} if args.fresh or not source.exists() else json.loads(source.read_text())
    if cache:
        print(f"TORCS's runs from {source}")
    if cache.get("settings", SETTINGS) != SETTINGS:
        if torcs is None:
            raise SystemExit(f"{source} was measured with other programs ({cache['settings']}"
                             f", now {SETTINGS}): pass --torcs PREFIX to measure them again")
        cache.pop("TORCS")                                 # the robots' races still hold
    runs, robots = cache.get("TORCS", {}), cache.get("robots", {})
    build = torcs.build if torcs else cache.get("torcs_build", "its commit not recorded")

    def save():
        tmp = cache_path.with_suffix(".tmp")
        tmp.write_text(json.dumps({"settings": SETTINGS, "torcs_build": build, "TORCS": runs,
                                   "robots": robots}))
        tmp.replace(cache_path)

    import torch
    from ddpg import DDPG
    torch.set_num_threads(1)
    try:
        actor = DDPG.load_actor(COMMITTED_ACTOR)
    except (OSError, ValueError) as e:
        raise SystemExit(f"real_torcs.py: {e}")
    actor.digest = weights_digest(actor)
    results = {"TORCS": measure("TORCS", runs, actor, torcs, save)}
    greedy_key = f"greedy {actor.digest} {ACTOR_LAPS} laps x{ACTOR_REPEATS} nudge {NUDGE:g}"
    if greedy_key not in runs and torcs is not None:
        runs[greedy_key] = nudged_races(actor, "TORCS", torcs)
        save()
    greedy = {"TORCS": runs.get(greedy_key), "ours": nudged_races(actor, "ours")}
    if torcs is not None:
        for module, idx in ROBOTS:
            if module not in robots:
                robots[module] = robot_laps(torcs, module, idx)
                save()
    results["ours"] = measure("ours", {}, actor)
    report(results, robots)
    print(f"\nthe committed actor's greedy races of {ACTOR_LAPS} laps, race k with its steer "
          f"nudged by k x {NUDGE:g}:")
    for who, races in greedy.items():
        print(f"  {who:5s} " + ("not measured (pass --torcs PREFIX)" if races is None else
                                "; ".join(race_summary(r) for r in races)))
    figure({who: records for who, (records, _) in results.items()}, out / "real_torcs.png")
    if args.report:
        REPORT.write_text(markdown(results, robots, build, greedy))
        print(f"wrote {REPORT}")


if __name__ == "__main__":
    main()
