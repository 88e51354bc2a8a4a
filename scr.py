"""SCR on both sides (§3.3, §4.1): the paper's agent saw TORCS through the Simulated Car Racing
championship's UDP protocol (TORCS's ``scr_server`` robot). Here our simulator speaks it as a
server, so any SCR client can drive it, and our actor speaks it as a client, so it can drive
any SCR server, a real TORCS included.

    python scr.py serve [--port 3001] [--track aalborg|FILE.xml] [--mode train|compete]
    python scr.py drive --actor results/actor_aalborg.pt [--host localhost] [--port 3001]

The protocol, one datagram per message, as scr_server.cpp speaks it:

| from | message | when |
|---|---|---|
| client | ``SCR(init a1 ... a19)`` | to identify; the 19 rangefinder angles (deg, clockwise) |
| server | ``***identified***`` | the client is now the car's driver |
| server | ``(angle v)(curLapTime v)...(focus v v v v v)`` and a NUL | each control step |
| client | ``(accel a)(brake b)(gear g)(steer s)(clutch c)(focus f)(meta m)`` | the answer |
| server | ``***restart***`` / ``***shutdown***`` | after ``meta 1`` / at the race's end |

Ports: stock TORCS's scr_server listens on 3001 + i for its i-th car, the reference's TORCS
build (vtorcs-RL-color) on 3101 + i.
"""
import argparse
import math
import re
import socket
import sys

import numpy as np

import torcs_env
from torcs_env import (GEAR_RATIO, FINAL_DRIVE, LAUNCH_RPM, MS_TO_KMH, RAD_S_TO_RPM,
                       REFERENCE_ANGLES, SCR_ANGLES, WHEEL_RADIUS_REAR, TorcsEnv)

# ---- The messages: SCR's text format ------------------------------------------------------------
# The sensor groups in the order scr_server.cpp writes them, with their counts.
SENSOR_GROUPS = (("angle", 1), ("curLapTime", 1), ("damage", 1), ("distFromStart", 1),
                 ("totalDistFromStart", 1), ("distRaced", 1), ("fuel", 1), ("gear", 1),
                 ("lastLapTime", 1), ("opponents", 36), ("racePos", 1), ("rpm", 1),
                 ("speedX", 1), ("speedY", 1), ("speedZ", 1), ("track", 19), ("trackPos", 1),
                 ("wheelSpinVel", 4), ("z", 1), ("focus", 5))
SENSOR_COUNTS = dict(SENSOR_GROUPS)
# CarControl.cpp's values for groups a client leaves out; a focus outside [-90, 90] (we write
# 360) asks for no focus reading.
ACTION_DEFAULTS = {"accel": 0.0, "brake": 0.0, "gear": 1, "steer": 0.0, "clutch": 0.0,
                   "focus": 0, "meta": 0}
NO_FOCUS = 360
Z_M = 0.34                              # SCR's z of car1-trb1 at rest in TORCS (flat track)
FUEL_L = 94.0                           # car1-trb1.xml: initial fuel; our car burns none
FOCUS_COOLDOWN_S = 1.0                  # scr_server.cpp: one focus reading per second
_GROUP = re.compile(r"\(([^()]*)\)")


class ScrMessageError(ValueError):
    """A datagram that is not a well-formed SCR message."""


def parse_groups(text):
    """'(name v ...)(name v ...)' (a trailing NUL allowed) -> {name: [floats]}."""
    text = text.rstrip("\0 \r\n")
    groups, end = {}, 0
    for match in _GROUP.finditer(text):
        if text[end:match.start()].strip():
            raise ScrMessageError(f"text outside the (name value ...) groups: {text[end:]!r:.60}")
        parts = match.group(1).split()
        if not parts:
            raise ScrMessageError(f"an empty group () in {text!r:.60}")
        name, *values = parts
        try:
            groups[name] = [float(v) for v in values]
        except ValueError:
            raise ScrMessageError(f"group {name!r}: not numbers: {values!r:.60}") from None
        end = match.end()
    if not groups or text[end:].strip():
        raise ScrMessageError(f"not an SCR message of (name value ...) groups: {text!r:.60}")
    return groups


def _number(v, integer=False):
    """As C++'s ostream writes a float (6 significant digits) or an int."""
    return str(int(v)) if integer else format(float(np.float32(v)), ".6g")


def format_groups(groups, integers=()):
    """{name: value or values} -> '(name v ...)...', in the dict's order."""
    return "".join(f"({name} {' '.join(_number(v, name in integers) for v in np.atleast_1d(x))})"
                   for name, x in groups.items())


def parse_identification(text):
    """The 19 angles of 'SCR(init a1 ... a19)' (TORCS checks only the first 3 characters, so
    'SCR-VIS(init ...)' identifies too); SCR's default fan if they cannot be read; None if the
    text is not an identification at all."""
    if not text.startswith("SCR"):
        return None
    try:
        angles = parse_groups(text[text.index("("):])["init"][:19]
        return tuple(torcs_env.rangefinder_fan(angles).tolist())
    except (ValueError, KeyError):          # ScrMessageError is a ValueError
        return SCR_ANGLES


def parse_action(text):
    """A client's answer -> {accel, brake, gear, steer, clutch, focus, meta}, as CarControl.cpp
    reads it: a group left out takes its default, a group may carry several focus values (the
    first is the request), integers may be written as '1.000'. Non-finite values are refused."""
    groups = parse_groups(text)
    action = dict(ACTION_DEFAULTS)
    for name in action:
        if name in groups:
            if not groups[name] or not all(math.isfinite(v) for v in groups[name]):
                raise ScrMessageError(f"action group {name!r} needs finite numbers, "
                                      f"got {groups[name]!r}")
            v = groups[name][0]
            action[name] = int(v) if isinstance(ACTION_DEFAULTS[name], int) else v
    if not -90 <= action["focus"] <= 90:
        action["focus"] = NO_FOCUS
    return action


def format_action(steer, accel, brake, gear, clutch=0.0, focus=NO_FOCUS, meta=0):
    return format_groups({"accel": accel, "brake": brake, "gear": gear, "steer": steer,
                          "clutch": clutch, "focus": focus, "meta": meta},
                         integers=("gear", "focus", "meta"))


# ---- The server: our simulator behind SCR -------------------------------------------------------
def sensor_message(env, info, focus_reading):
    """Every SCR sensor of ``info`` (TorcsEnv's SCR readings), in scr_server.cpp's order,
    units and signs, NUL-terminated."""
    race = info.get("race_distances")
    total = race[0] if race is not None else env.track.length * info["lap"] + info["distFromStart"]
    readings = dict(info, totalDistFromStart=total, fuel=FUEL_L, z=Z_M,
                    focus=focus_reading)
    return format_groups({name: readings[name] for name in SENSOR_COUNTS},
                         integers=("gear", "racePos")) + "\0"


class ScrServer:
    """TorcsEnv as TORCS's scr_server robot serves it: one car, driven by the identified client.

    Differences from TORCS: our car's box shifts automatically and its clutch is modelled, so
    the client's gear and clutch are read but not applied; each answer lasts the environment's
    control period (0.2 s, as the reference's build calls its robots; stock TORCS: 0.02 s);
    the race ends where the episode does (``TorcsEnv``: off the track, backwards, ``laps``).
    """

    def __init__(self, port=3001, track=None, mode="train", laps=3, timeout_s=0.1, seed=0,
                 host="", log=print):
        # "aalborg" or a TORCS track file's path (torcs_env.load_track), a Track, or None
        self.track = torcs_env.load_track(track) if isinstance(track, str) else track
        self.mode, self.laps, self.timeout_s, self.seed, self.log = mode, laps, timeout_s, seed, log
        TorcsEnv(self.track, mode)                       # a bad track or mode fails here, at once
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.port = self.sock.getsockname()[1]

    def close(self):
        self.sock.close()

    def serve(self, races=1):
        """Serve ``races`` races, one client each; returns each race's summary."""
        summaries = []
        while len(summaries) < races:
            self.log(f"waiting for an SCR client on UDP port {self.port}")
            angles, client = self._wait_for_identification()
            summary = self.race(angles, client)
            if summary["end"] != "restart":
                summaries.append(summary)
        return summaries

    def _wait_for_identification(self):
        self.sock.settimeout(None)
        while True:
            try:
                data, client = self.sock.recvfrom(65536)
            except ConnectionError:         # Windows: a past client's port closed
                continue
            angles = parse_identification(data.decode("ascii", "replace"))
            if angles is not None:
                self.log(f"identified {client[0]}:{client[1]}, rangefinders at {list(angles)}")
                self.sock.sendto(b"***identified***\0", client)
                return angles, client
            self.log(f"ignored before identification: {data[:60]!r}")

    def _answer(self):
        """The client's next valid answer within the timeout, else None."""
        self.sock.settimeout(self.timeout_s)
        while True:
            try:
                data, _ = self.sock.recvfrom(65536)
            except socket.timeout:
                return None
            except ConnectionError:         # Windows: a closed client's port, on the next read
                continue
            try:
                return parse_action(data.decode("ascii", "replace"))
            except ScrMessageError as e:
                self.log(f"ignored a malformed answer: {e}")

    def race(self, angles, client):
        env = TorcsEnv(self.track, self.mode, rangefinder_angles=angles, max_laps=self.laps)
        _, info = env.reset(seed=self.seed)
        action, warned, laps, step, focus_due = dict(ACTION_DEFAULTS), False, 0, 0, 0
        cooldown = round(FOCUS_COOLDOWN_S / env.control_dt)
        while True:
            focus_reading = [-1.0] * 5          # SCR's reading when none is due or asked for
            if action["focus"] != NO_FOCUS and abs(info["trackPos"]) <= 1 and step >= focus_due:
                angles_deg = [action["focus"] + i - 2 for i in range(5)]
                focus_reading = env.track.rangefinders(*info["pose"], angles_deg, 200.0)
                focus_due = step + cooldown
            self.sock.sendto(sensor_message(env, info, focus_reading).encode("ascii"), client)
            answer = self._answer()
            if answer is None and not warned:
                self.log(f"no answer within {self.timeout_s * 1000:.0f} ms: the last action is "
                         f"reused (said once per race)")
                warned = True
            action = answer or action
            if action["meta"] == 1:
                self.log("restart asked for by the client")
                self.sock.sendto(b"***restart***\0", client)
                return {"end": "restart", "lap_times": info["lap_times"]}
            _, _, terminated, truncated, info = env.step(
                [action["steer"], action["accel"], action["brake"]])
            step += 1
            if info["lap"] > laps:
                laps = info["lap"]
                self.log(f"lap {laps}: {info['lap_times'][-1]:.2f} s")
            if terminated or truncated:         # the last state (its lap times), then the end
                self.log(f"race over: {info['end_reason']} after {step} steps, "
                         f"{info['distRaced']:.0f} m, at {info['speedX']:.0f} km/h; "
                         f"laps {[round(t, 2) for t in info['lap_times']]}")
                self.sock.sendto(sensor_message(env, info, [-1.0] * 5).encode("ascii"), client)
                self.sock.sendto(b"***shutdown***\0", client)
                return {"end": info["end_reason"], "lap_times": info["lap_times"]}


# ---- The client: our actor driving any SCR server -----------------------------------------------
# First gear turns the engine at LAUNCH_RPM at this speed: our car slips its clutch below it.
LAUNCH_MS = LAUNCH_RPM / (GEAR_RATIO[1] * FINAL_DRIVE * RAD_S_TO_RPM / WHEEL_RADIUS_REAR)
CLUTCH_AT_REST = 0.5


def readings(groups, *names):
    """The named sensors of a message, checked: SCR's count of finite values each."""
    for name in names:
        values = groups.get(name, ())
        if len(values) != SENSOR_COUNTS[name] or not all(map(math.isfinite, values)):
            raise ScrMessageError(f"sensor {name!r}: expected {SENSOR_COUNTS[name]} finite "
                                  f"values, got {groups.get(name)!r:.60}")
    return [groups[name] if SENSOR_COUNTS[name] > 1 else groups[name][0] for name in names]


def observation(groups):
    """An SCR sensor message's groups -> the 29 values TorcsEnv observes (the same function)."""
    angle, track, track_pos, vx, vy, vz, spin, rpm = readings(
        groups, "angle", "track", "trackPos", "speedX", "speedY", "speedZ", "wheelSpinVel", "rpm")
    return torcs_env.scaled_observation(angle, track, track_pos, vx, vy, vz, spin, rpm)


def actor_driver(agent):
    """A DDPG actor as a driver: a message's groups -> its greedy [steer, accel, brake]."""
    return lambda groups: agent.act(observation(groups), explore=False).tolist()


def gear_and_clutch(groups):
    """Gear as our car's automatic box would choose it; the clutch slipped from CLUTCH_AT_REST
    at rest to engaged at LAUNCH_MS in first gear, as our car's launch slips it."""
    speed_kmh, gear = readings(groups, "speedX", "gear")
    u = speed_kmh / MS_TO_KMH
    gear = torcs_env.automatic_gear(max(1, min(int(gear), 6)), u)
    clutch = CLUTCH_AT_REST * max(0.0, 1.0 - u / LAUNCH_MS) if gear == 1 else 0.0
    return gear, clutch


class ScrClient:
    """A driver (groups -> [steer, accel, brake], or None to stop; ``actor_driver`` makes one
    of an actor) on any SCR server. ``hold``: messages each action is held for (1 for a server
    that calls its robot every 0.2 s, as the reference's build; 10 for stock TORCS's 0.02 s)."""

    def __init__(self, driver, host="localhost", port=3001, hold=1, connect_s=30.0,
                 silence_s=10.0, max_steps=None, log=print):
        self.driver, self.server, self.hold, self.log = driver, (host, port), hold, log
        self.connect_s, self.silence_s, self.max_steps = connect_s, silence_s, max_steps
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def close(self):
        self.sock.close()

    def identify(self):
        """Send SCR(init ...) once a second until the server answers ***identified***."""
        init = f"SCR(init {' '.join(_number(a) for a in REFERENCE_ANGLES)})".encode("ascii")
        self.sock.settimeout(1.0)
        for attempt in range(max(1, math.ceil(self.connect_s))):
            self.sock.sendto(init, self.server)
            try:
                if b"***identified***" in self.sock.recvfrom(65536)[0]:
                    self.log(f"identified by {self.server[0]}:{self.server[1]}")
                    return
            except (socket.timeout, ConnectionError):     # nobody there, or a closed port
                self.log(f"no answer from {self.server[0]}:{self.server[1]} "
                         f"({attempt + 1} s), retrying")
        raise ConnectionError(f"no SCR server answered on {self.server[0]}:{self.server[1]} "
                              f"within {self.connect_s:.0f} s")

    def drive(self):
        """Drive until the server shuts the race down or falls silent, or for max_steps
        messages; the session's summary."""
        self.identify()
        self.sock.settimeout(self.silence_s)
        lap_times, last_lap_time, steps, reply, unreadable, off_at = [], None, 0, None, 0, None
        while True:
            if steps == self.max_steps:
                end = f"{steps} messages answered (--max-steps)"
                break
            try:
                text = self.sock.recvfrom(65536)[0].decode("ascii", "replace")
            except socket.timeout:
                end = f"the server was silent for {self.silence_s:.0f} s"
                break
            if "***shutdown***" in text:
                end = "shutdown by the server"
                break
            if "***restart***" in text:
                self.log("the server restarted the race")
                self.identify()
                self.sock.settimeout(self.silence_s)
                continue
            if "***identified***" in text:
                continue
            try:
                groups = parse_groups(text)
                if steps % self.hold == 0:
                    action = self.driver(groups)
                    if action is None:
                        end = "the driver stopped"
                        break
                    reply = format_action(*action, *gear_and_clutch(groups))
                lap_time, track_pos, dist = readings(groups, "lastLapTime", "trackPos", "distRaced")
            except ScrMessageError as e:
                unreadable += 1
                if unreadable == 1:
                    self.log(f"ignored an unreadable sensor message: {e} (the next are counted)")
                continue
            self.sock.sendto(reply.encode("ascii"), self.server)
            steps += 1
            if abs(track_pos) > 1 and off_at is None:
                off_at = dist
                self.log(f"off the track after {dist:.0f} m (trackPos {track_pos:.2f})")
            if lap_time > 0 and lap_time != last_lap_time:
                last_lap_time = lap_time
                lap_times.append(lap_time)
                self.log(f"lap {len(lap_times)}: {lap_time:.2f} s")
        self.log(f"session over: {end}; laps {lap_times}; {unreadable} unreadable messages")
        return {"end": end, "lap_times": lap_times, "steps": steps, "off_track_at_m": off_at,
                "unreadable": unreadable}


# ---- Command line -------------------------------------------------------------------------------
def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)
    serve = commands.add_parser("serve", help="our simulator as an SCR server")
    serve.add_argument("--port", type=int, default=3001, help="UDP port (default 3001)")
    serve.add_argument("--track", default="aalborg", help="aalborg or a TORCS track XML file")
    serve.add_argument("--mode", choices=("train", "compete"), default="train")
    serve.add_argument("--laps", type=int, default=3, help="the race's laps (default 3)")
    serve.add_argument("--timeout-ms", type=float, default=100.0,
                       help="wait this long for each answer (default 100: the reference's build)")
    serve.add_argument("--races", type=int, default=1, help="races to serve, then exit")
    serve.add_argument("--seed", type=int, default=0, help="compete mode's grid")
    drive = commands.add_parser("drive", help="our actor as an SCR client")
    drive.add_argument("--actor", required=True, help="an actor file (ddpg.py save_actor)")
    drive.add_argument("--host", default="localhost")
    drive.add_argument("--port", type=int, default=3001, help="UDP port (default 3001)")
    drive.add_argument("--server-period", type=float, default=0.2,
                       help="s between the server's messages: 0.2 (the reference's TORCS build"
                            ", ours), 0.02 (stock TORCS); each action lasts 0.2 s")
    drive.add_argument("--connect-s", type=float, default=30.0,
                       help="give up if no server identifies us within this (default 30 s)")
    drive.add_argument("--max-steps", type=int, help="stop after this many messages")
    args = parser.parse_args(argv)
    if args.command == "serve":
        if min(args.laps, args.races) < 1 or not args.timeout_ms > 0:
            parser.error("--laps and --races must be >= 1 and --timeout-ms > 0")
        try:                            # a bad track file, a port in use
            server = ScrServer(args.port, args.track, args.mode, args.laps,
                               args.timeout_ms / 1000, args.seed)
        except (OSError, ValueError) as e:
            sys.exit(f"scr.py serve: {e}")
        try:
            server.serve(args.races)
        except KeyboardInterrupt:
            print("stopped")
        finally:
            server.close()
        return
    import torch
    from ddpg import DDPG
    torch.set_num_threads(1)    # a tiny network: more threads only spin against the server's
    hold = round(0.2 / args.server_period) if args.server_period > 0 else 0
    if hold < 1 or abs(hold * args.server_period - 0.2) > 1e-6:
        parser.error(f"--server-period must divide 0.2 s (0.2, 0.1, 0.04, 0.02, ...), "
                     f"got {args.server_period}")
    if args.max_steps is not None and args.max_steps < 1:
        parser.error(f"--max-steps must be at least 1, got {args.max_steps}")
    try:
        agent = DDPG.load_actor(args.actor)
    except (OSError, ValueError) as e:
        sys.exit(f"scr.py drive: {e}")
    client = ScrClient(actor_driver(agent), args.host, args.port, hold, args.connect_s,
                       max_steps=args.max_steps)
    try:
        client.drive()
    except ConnectionError as e:
        sys.exit(str(e))
    except KeyboardInterrupt:
        print("stopped")
    finally:
        client.close()


if __name__ == "__main__":
    main()
