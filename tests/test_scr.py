"""scr.py (§3.3, §4.1): SCR's messages, our server and our client, over real UDP on localhost.

Every wait is a generous blocking timeout, so a loaded machine slows these tests, never fails
them; the one short timeout is the server's, where no answer is ever sent."""
import math
import socket
import threading
import time

import numpy as np
import pytest

import scr
import torcs_env as E
from ddpg import DDPG

LONG = 60.0   # s: a wait that only a dead peer reaches
# scr_server.cpp's order of the groups, written out here, not taken from scr.py
ORDER = ["angle", "curLapTime", "damage", "distFromStart", "totalDistFromStart", "distRaced",
         "fuel", "gear", "lastLapTime", "opponents", "racePos", "rpm", "speedX", "speedY",
         "speedZ", "track", "trackPos", "wheelSpinVel", "z", "focus"]
AALBORG_WIDTH_M = 10.0     # aalborg.xml: the main track's width
INIT = b"SCR(init -45 -19 -12 -7 -4 -2.5 -1.7 -1 -.5 0 .5 1 1.7 2.5 4 7 12 19 45)"

# A message as TORCS writes it (C++ ostream, 6 significant digits), trailing NUL included.
SAMPLE = ("(angle 1.14492e-06)(curLapTime -0.982)(damage 0)(distFromStart 2580.62)"
          "(totalDistFromStart -7.37695)(distRaced 0)(fuel 94)(gear 0)(lastLapTime 0)"
          "(opponents" + " 200" * 35 + " 8.8184)(racePos 5)(rpm 942.478)(speedX -0)"
          "(speedY 0.00231934)(speedZ -0.0123)(track 7.07107 15.3 24.3 40.5 70.1 111 155 200 "
          "200 200 200 200 150 100 60.2 35.4 21.9 14.3 6.5)(trackPos -0.333338)"
          "(wheelSpinVel 0 0 0 0)(z 0.345182)(focus -1 -1 -1 -1 -1)\0")

# Two datagrams of real TORCS (the reference's build, vtorcs-RL-color, on Aalborg): on the grid
# at rest (neutral, the focus reading ahead), and off the track at 84 km/h (rangefinders -1).
TORCS_GRID = ("(angle 0.00166637)(curLapTime 0.198)(damage 0)(distFromStart 2577.54)"
              "(totalDistFromStart -10.0066)(distRaced 0)(fuel 94)(gear 0)(lastLapTime 0)"
              "(opponents" + " 200" * 36 + ")(racePos 1)(rpm 942.478)(speedX -0.0923881)"
              "(speedY -0.0583491)(speedZ -0.052291)(track 9.44331 20.5755 32.3165 55.4531 "
              "97.8982 158.892 196.261 200 200 200 200 174.372 106.4 73.6172 46.6783 26.9886 "
              "15.9096 10.1904 4.70674)(trackPos -0.333259)(wheelSpinVel 0 0 0.249771 0)"
              "(z 0.339744)(focus 192.99 200 200 174.372 91.1731)\0")
TORCS_OFF = ("(angle -0.0346825)(curLapTime 7.858)(damage 4)(distFromStart 129.56)"
             "(totalDistFromStart 129.56)(distRaced 139.567)(fuel 94)(gear 1)(lastLapTime 0)"
             "(opponents" + " 200" * 36 + ")(racePos 1)(rpm 9590.29)(speedX 83.9594)"
             "(speedY -2.77708)(speedZ -3.29746)(track" + " -1" * 19 + ")(trackPos 1.19043)"
             "(wheelSpinVel 70.5579 70.5153 71.1972 71.1808)(z 0.337839)(focus -1 -1 -1 -1 -1)\0")


# ---- The messages -------------------------------------------------------------------------------
def test_parser_reads_torcs_sample():
    g = scr.parse_groups(SAMPLE)
    assert list(g) == ORDER
    assert g["angle"] == [1.14492e-06]
    assert g["speedX"] == [0.0] and math.copysign(1.0, g["speedX"][0]) < 0     # '-0'
    assert len(g["opponents"]) == 36 and g["opponents"][-1] == 8.8184
    assert len(g["track"]) == 19 and g["track"][0] == 7.07107 and g["track"][-1] == 6.5
    assert g["gear"] == [0.0] and g["racePos"] == [5.0]


@pytest.mark.parametrize("message", [TORCS_GRID, TORCS_OFF])
def test_parser_and_writer_round_trip_real_torcs_messages(message):
    groups = scr.parse_groups(message)
    assert list(groups) == ORDER
    assert [len(groups[name]) for name in ("opponents", "track", "wheelSpinVel", "focus")] == [
        36, 19, 4, 5]
    assert scr.format_groups(groups, integers=("gear", "racePos")) + "\0" == message
    obs = scr.observation(groups)
    assert obs[20] == pytest.approx(groups["trackPos"][0])
    assert obs[21] == pytest.approx(groups["speedX"][0] / 300)


def test_observation_scales_as_the_reference():
    obs = scr.observation(scr.parse_groups(SAMPLE))
    assert obs.shape == (29,) and obs.dtype == np.float32
    assert obs[0] == pytest.approx(1.14492e-06 / math.pi)
    assert obs[1] == pytest.approx(7.07107 / 200) and obs[19] == pytest.approx(6.5 / 200)
    assert obs[20] == pytest.approx(-0.333338)
    assert obs[22] == pytest.approx(0.00231934 / 300) and obs[23] == pytest.approx(-0.0123 / 300)
    # the reference divides SCR's rpm (10 x the engine's rad/s, 900 rpm here) by 10000
    assert obs[28] == pytest.approx(942.478 / 10000, rel=1e-6)


def test_writer_writes_as_cpp_ostream():
    text = scr.format_groups({"a": 1.14492e-06, "b": -0.0, "c": 200.0, "d": 0.1, "e": [1, 2.5],
                              "f": 123456789.0, "gear": 3}, integers=("gear",))
    assert text == "(a 1.14492e-06)(b -0)(c 200)(d 0.1)(e 1 2.5)(f 1.23457e+08)(gear 3)"
    assert scr.parse_groups(text + "\0")["f"] == [1.23457e+08]


@pytest.mark.parametrize("bad", ["", "\0", "hello", "(accel 1)(brake", "(accel x)",
                                 "(accel 1) junk (brake 0)", "accel 1)", "(accel (1))",
                                 "()", "(accel 1)()"])
def test_malformed_messages_are_refused(bad):
    with pytest.raises(scr.ScrMessageError):
        scr.parse_groups(bad)


def test_action_as_carcontrol_reads_it():
    a = scr.parse_action("(accel 0.200)(brake 0.000)(gear 2.000)(steer -0.5)(clutch 0.1)"
                         "(focus -90 -45 0 45 90)(meta 0.000)")
    assert a == {"accel": 0.2, "brake": 0.0, "gear": 2, "steer": -0.5, "clutch": 0.1,
                 "focus": -90, "meta": 0}
    assert scr.parse_action("(steer 0.3)") == {"accel": 0.0, "brake": 0.0, "gear": 1,
                                               "steer": 0.3, "clutch": 0.0, "focus": 0, "meta": 0}
    assert scr.parse_action("(focus 100)(meta 1)")["focus"] == scr.NO_FOCUS
    assert scr.parse_action("(focus 100)(meta 1)")["meta"] == 1
    for bad in ("(accel nan)", "(steer inf)", "(brake)"):
        with pytest.raises(scr.ScrMessageError, match="finite"):
            scr.parse_action(bad)
    written = scr.format_action(-0.25, 1.0, 0.0, 3, 0.5)
    assert written == "(accel 1)(brake 0)(gear 3)(steer -0.25)(clutch 0.5)(focus 360)(meta 0)"


def test_no_datagram_crashes_the_server_parsers():
    rng = np.random.default_rng(0)
    alphabet = list("() ()-.e0123456789") + ["accel", "steer", "focus", "meta", "gear", "nan",
                                              "inf", "SCR", "(init", "\0", "\xff"]
    for _ in range(3000):
        text = "".join(rng.choice(alphabet, size=rng.integers(0, 40)))
        try:
            action = scr.parse_action(text)
            assert all(math.isfinite(v) for v in action.values())
        except scr.ScrMessageError:
            pass
        angles = scr.parse_identification(text)
        assert angles is None or (len(angles) == 19 and all(abs(a) <= 180 for a in angles))


def test_identification():
    assert scr.parse_identification(INIT.decode()) == E.REFERENCE_ANGLES
    fan = scr.parse_identification("SCR-VIS(init " + " ".join(["5"] * 19) + ")")
    assert fan == (5.0,) * 19
    assert scr.parse_identification("SCR(init 1 2 3)") == E.SCR_ANGLES     # unreadable: default
    assert scr.parse_identification("SCRxyz") == E.SCR_ANGLES
    assert scr.parse_identification("(accel 1)") is None


def test_client_gear_and_clutch():
    groups = lambda kmh, gear: {"speedX": [kmh], "gear": [gear]}   # noqa: E731
    assert scr.gear_and_clutch(groups(0.0, 0)) == (1, 0.5)         # TORCS starts in neutral
    assert scr.gear_and_clutch(groups(55.0, 1))[0] == 2            # the box's 50 km/h upshift
    assert scr.gear_and_clutch(groups(45.0, 2)) == (2, 0.0)        # no downshift above 40
    assert scr.gear_and_clutch(groups(35.0, 2))[0] == 1
    gear, clutch = scr.gear_and_clutch(groups(0.5 * scr.LAUNCH_MS * 3.6, 1))
    assert gear == 1 and clutch == pytest.approx(0.25)
    # first gear turns the engine at LAUNCH_RPM at LAUNCH_MS (SI: rad/s = v ratio / radius)
    assert scr.LAUNCH_MS * 3.0 * 4.5 / 0.328 * 60 / (2 * math.pi) == pytest.approx(4000, rel=2e-3)


# ---- The server ---------------------------------------------------------------------------------
class Peer:
    """A hand-driven SCR client: sends what the test says, returns what the server says."""

    def __init__(self, port):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(LONG)
        self.addr = ("127.0.0.1", port)

    def send(self, data):
        self.sock.sendto(data if isinstance(data, bytes) else data.encode(), self.addr)

    def receive(self):
        return self.sock.recvfrom(65536)[0].decode()

    def sensors(self):
        text = self.receive()
        assert text.endswith("\0"), text[-20:]
        return scr.parse_groups(text)


@pytest.fixture
def server():
    """A server on a free port in a thread; its log lines in server.lines."""
    servers = []

    def start(**kwargs):
        lines = []
        s = scr.ScrServer(port=0, host="127.0.0.1", log=lines.append,
                          **{"timeout_s": LONG, **kwargs})
        s.lines, s.result = lines, []

        def run():
            try:
                s.result.extend(s.serve(1))
            except OSError:               # the test ended mid-race and closed the socket
                pass
        s.thread = threading.Thread(target=run, daemon=True)
        s.thread.start()
        servers.append(s)
        return s
    yield start
    for s in servers:
        s.close()


def test_server_observes_as_the_environment(server):
    s = server(mode="compete", seed=4)
    peer = Peer(s.port)
    peer.send(INIT)
    assert peer.receive() == "***identified***\0"
    env = E.TorcsEnv(mode="compete")
    obs, info = env.reset(seed=4)
    actions = [(0.0, 1.0, 0.0)] * 15 + [(0.05, 0.5, 0.0)] * 5 + [(-0.03, 0.0, 0.25)] * 5
    for steer, accel, brake in actions:
        g = peer.sensors()
        assert list(g) == ORDER
        np.testing.assert_allclose(scr.observation(g), obs, rtol=2e-5, atol=1e-6)
        assert g["gear"][0] == info["gear"] and g["racePos"][0] == info["racePos"]
        np.testing.assert_allclose(g["opponents"], info["opponents"], rtol=1e-5)
        assert g["rpm"][0] == pytest.approx(info["rpm"], rel=1e-5)      # SCR's, both
        assert g["distRaced"][0] == pytest.approx(info["distRaced"], abs=1e-3)
        assert g["totalDistFromStart"][0] == pytest.approx(info["race_distances"][0], abs=1e-2)
        peer.send(scr.format_action(steer, accel, brake, 1))
        obs, _, _, _, info = env.step([steer, accel, brake])
    assert abs(info["trackPos"]) > 0.05 and abs(info["angle"]) > 0.01   # a pose off the axis


def test_server_focus_restart_and_shutdown(server):
    s = server()
    peer = Peer(s.port)
    peer.send(b"SCR-VIS(init)")                         # no angles: SCR's default fan
    assert peer.receive() == "***identified***\0"
    g = peer.sensors()
    # SCR's default fan on the start straight's axis, 5 m from each edge: track[0] looks 90
    # degrees left, track[18] 90 right; the first focus (request 0 until told) looks ahead
    assert g["track"][0] == pytest.approx(5.0, abs=1e-3)
    assert g["track"][18] == pytest.approx(5.0, abs=1e-3)
    assert min(g["focus"]) > 50.0
    for _ in range(4):                                  # one focus reading a second
        peer.send("(accel 0)(focus -90)")
        assert peer.sensors()["focus"] == [-1.0] * 5
    peer.send("(accel 0)(focus -90)")
    assert peer.sensors()["focus"][2] == pytest.approx(5.0, abs=1e-3)   # 90 degrees left
    peer.send("(meta 1)")
    assert peer.receive() == "***restart***\0"
    peer.send(INIT)
    assert peer.receive() == "***identified***\0"
    assert peer.sensors()["curLapTime"] == [0.0]                  # a new race
    for _ in range(60):                                           # full left: off the track
        peer.send("(accel 1)(steer 1)")
        text = peer.receive()
        if text == "***shutdown***\0":
            break
    assert text == "***shutdown***\0"
    assert any("race over: off_track" in line for line in s.lines)


def test_server_focus_fan_is_scr_s(server):
    """scr_server.cpp aims its 5 focus rays at focus - 2, ..., focus + 2 degrees (clockwise).
    At rest on the start straight, a ray phi degrees left of the axis meets the left edge,
    straight and (1 - trackPos) half widths away, after that distance / sin(phi)."""
    s = server()
    peer = Peer(s.port)
    peer.send(INIT)
    assert peer.receive() == "***identified***\0"
    g = peer.sensors()
    for _ in range(5):                      # one reading a second: the 5th answer's is due
        peer.send("(accel 0)(focus -60)")
        g = peer.sensors()
    to_left_edge = (1.0 - g["trackPos"][0]) * 0.5 * AALBORG_WIDTH_M
    heading_left_deg = -math.degrees(g["angle"][0])       # angle: the track's heading - the car's
    expected = [to_left_edge / math.sin(math.radians(60.0 - k + heading_left_deg))
                for k in (-2, -1, 0, 1, 2)]
    np.testing.assert_allclose(g["focus"], expected, rtol=2e-5)


def test_server_reuses_the_last_action_without_an_answer(server):
    s = server(timeout_s=0.05)
    peer = Peer(s.port)
    peer.send(INIT)
    assert peer.receive() == "***identified***\0"
    peer.sensors()
    peer.send("(accel 1)(brake 0)")          # the only answer: late or not, it is then held
    speeds = []
    while len(speeds) < 5 or speeds[-1] < 5.0:
        speeds.append(peer.sensors()["speedX"][0])
        assert len(speeds) < 100
    assert speeds == sorted(speeds)           # the throttle held open, step after step
    assert sum("no answer within 50 ms" in line for line in s.lines) == 1


def test_cli_serve_timeout_ms_is_milliseconds(monkeypatch):
    """scr.py serve --timeout-ms 250: each answer is waited for 0.25 s, then the last reused."""
    started = []

    class Recorded(scr.ScrServer):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **{**kwargs, "log": lambda line: None})
            started.append(self)
    monkeypatch.setattr(scr, "ScrServer", Recorded)
    serving = threading.Thread(target=scr.main, args=(["serve", "--port", "0", "--timeout-ms",
                                                       "250"],), daemon=True)
    serving.start()
    while not started:
        serving.join(0.01)
        assert serving.is_alive()
    assert started[0].timeout_s == 0.25
    peer = Peer(started[0].port)
    peer.sock.settimeout(10.0)              # a wait of 250 s would end the test here
    peer.send(INIT)
    assert peer.receive() == "***identified***\0"
    peer.sensors()
    t0 = time.monotonic()
    peer.sensors()                          # unanswered: sent once the 0.25 s are over
    assert 0.25 <= time.monotonic() - t0 < 10.0
    for _ in range(100):                    # full left lock: off the track, the race's end
        peer.send("(accel 1)(steer 1)")
        if peer.receive() == "***shutdown***\0":
            break
    serving.join(LONG)
    assert not serving.is_alive()


def test_server_outlives_a_client_that_leaves(server):
    s = server(timeout_s=0.01)
    peer = Peer(s.port)
    peer.send(INIT)
    assert peer.receive() == "***identified***\0"
    peer.sock.close()                      # gone: the server reuses the last action (none)
    s.thread.join(LONG)                    # until the no-progress end, 10 s of race later
    assert s.result[0]["end"] == "no_progress"


def test_server_ignores_a_malformed_answer(server):
    s = server()
    peer = Peer(s.port)
    peer.send(INIT)
    assert peer.receive() == "***identified***\0"
    peer.sensors()
    peer.send("(accel junk)")
    peer.send("(accel 1)")
    assert peer.sensors()["curLapTime"] == [pytest.approx(0.2)]
    assert any("ignored a malformed answer" in line and "accel" in line for line in s.lines)


def test_server_refuses_a_bad_track(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("<params></params>")
    with pytest.raises(ValueError):
        scr.ScrServer(port=0, track=str(bad))


# ---- The client ---------------------------------------------------------------------------------
def simple_driver(groups):
    """SCR's SimpleDriver at 50 km/h: a driver whose lap small roundings do not change (an
    actor's may part from its course after a few hundred metres of 6-digit messages)."""
    steer = (groups["angle"][0] - 0.5 * groups["trackPos"][0]) / E.STEER_LOCK
    error = 50.0 - groups["speedX"][0]
    return [float(np.clip(steer, -1, 1)), float(np.clip(error / 5, 0, 1)),
            float(np.clip(-error / 10, 0, 1))]


def test_client_laps_our_server_as_the_environment(server):
    s = server(laps=1)
    seen = []

    def driver(groups):
        seen.append([groups[k][0] for k in ("totalDistFromStart", "distRaced", "distFromStart")])
        return simple_driver(groups)
    client = scr.ScrClient(driver, "127.0.0.1", s.port, silence_s=LONG, log=lambda line: None)
    summary = client.drive()
    client.close()
    # totalDistFromStart: the distance from the line, laps included; from the line (where
    # training starts) it grows as distRaced does, past the line too (6 digits: 0.01 m)
    total, raced, from_start = np.array(seen).T
    assert total[0] == 0.0 and from_start[-1] < 100.0 < raced[-1]
    np.testing.assert_allclose(total, raced, atol=0.02)
    env = E.TorcsEnv(max_laps=1)
    _, info = env.reset(seed=0)
    done = False
    while not done:
        action = simple_driver({k: [info[k]] for k in ("angle", "trackPos", "speedX")})
        _, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    assert info["end_reason"] == "max_laps"
    assert summary["end"] == "shutdown by the server" and len(summary["lap_times"]) == 1
    assert summary["lap_times"][0] == pytest.approx(info["lap_times"][0], rel=1e-3)
    assert s.result[0]["lap_times"][0] == pytest.approx(summary["lap_times"][0], abs=1e-3)


def test_client_holds_actions_skips_bad_messages_restarts_and_stops():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(LONG)
    agent = DDPG(29, E.TorcsEnv().action_space, hidden1=8, hidden2=8, final_init_std=1.0)
    client = scr.ScrClient(scr.actor_driver(agent), "127.0.0.1", sock.getsockname()[1], hold=10,
                           silence_s=LONG, log=lambda line: None)
    summary = []
    driving = threading.Thread(target=lambda: summary.append(client.drive()), daemon=True)
    driving.start()

    def identify():
        text, addr = sock.recvfrom(65536)
        assert scr.parse_identification(text.decode()) == E.REFERENCE_ANGLES
        sock.sendto(b"***identified***\0", addr)
        return addr
    addr = identify()
    sock.sendto(SAMPLE.replace("(speedX -0)", "(speedX nan)").encode(), addr)   # ignored
    answers = []
    for i in range(11):                  # every message differs: the actor's answer would too
        sock.sendto(SAMPLE.replace("(angle 1.14492e-06)", f"(angle {0.1 * i})").encode(), addr)
        answers.append(sock.recvfrom(65536)[0].decode())
    assert len(set(answers[:10])) == 1 and answers[10] != answers[0]
    first = scr.parse_action(answers[0])
    assert first["gear"] == 1 and first["clutch"] == 0.5        # from rest in TORCS's neutral
    sock.sendto(b"***restart***\0", addr)
    addr = identify()                    # the client identifies again
    sock.sendto(b"***shutdown***\0", addr)
    driving.join(LONG)
    assert summary and summary[0]["end"] == "shutdown by the server" and summary[0]["steps"] == 11
    client.close()
    sock.close()


def test_client_stops_after_max_steps_and_says_where_it_left_the_track():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(LONG)
    lines = []
    client = scr.ScrClient(lambda groups: (0.0, 1.0, 0.0), "127.0.0.1", sock.getsockname()[1],
                           silence_s=LONG, max_steps=3, log=lines.append)
    summary = []
    driving = threading.Thread(target=lambda: summary.append(client.drive()), daemon=True)
    driving.start()
    addr = sock.recvfrom(65536)[1]
    sock.sendto(b"***identified***\0", addr)
    for pos, dist in ((0.5, 10.0), (1.25, 12.5), (1.5, 15.0)):
        sock.sendto(SAMPLE.replace("(trackPos -0.333338)", f"(trackPos {pos})")
                    .replace("(distRaced 0)", f"(distRaced {dist})").encode(), addr)
        sock.recvfrom(65536)
    driving.join(LONG)
    assert summary[0]["steps"] == 3 and "--max-steps" in summary[0]["end"]
    assert summary[0]["off_track_at_m"] == 12.5
    assert sum("off the track after 12 m" in line for line in lines) == 1
    client.close()
    sock.close()


def test_client_stops_when_its_driver_says_so(server):
    s = server()
    seen = []

    def driver(groups):
        seen.append(groups["curLapTime"][0])
        return None if len(seen) == 3 else (0.0, 1.0, 0.0)
    client = scr.ScrClient(driver, "127.0.0.1", s.port, silence_s=LONG, log=lambda line: None)
    summary = client.drive()
    client.close()
    assert summary["end"] == "the driver stopped" and summary["steps"] == 2
    assert seen == [0.0, pytest.approx(0.2), pytest.approx(0.4)]


def test_client_reports_a_silent_server():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))                    # a port that never answers
    agent = DDPG(29, E.TorcsEnv().action_space, hidden1=8, hidden2=8)
    client = scr.ScrClient(scr.actor_driver(agent), "127.0.0.1", sock.getsockname()[1],
                           connect_s=1, log=print)
    with pytest.raises(ConnectionError, match="no SCR server answered"):
        client.drive()
    client.close()
    sock.close()


def test_cli_refuses_bad_flags(capsys):
    for argv in (["drive", "--actor", "x.pt", "--server-period", "0.03"],
                 ["drive", "--actor", "x.pt", "--max-steps", "0"],
                 ["serve", "--laps", "0"], ["serve", "--mode", "race"]):
        with pytest.raises(SystemExit):
            scr.main(argv)
    err = capsys.readouterr().err
    assert "--server-period must divide 0.2 s" in err and "--max-steps must be at least 1" in err
