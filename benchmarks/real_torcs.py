"""Our simulator against real TORCS, through SCR (§3.3): the same open-loop programs driven by
the same `scr.ScrClient` in TORCS and in `scr.ScrServer`, side by side.

    python benchmarks/real_torcs.py --torcs PREFIX [--run-sh PATH/run.sh]

PREFIX is a TORCS with the scr_server robot built headless (for the reference's build,
vtorcs-RL-color from github.com/ugo-nama-kun/gym_torcs; its scr_server listens on UDP 3101 and
calls the robot every 0.2 s). Each program starts one race with `run.sh PREFIX` (it prints the
torcs-bin PID; a race ends when the program stops, and TORCS is stopped), races Aalborg from
the grid, and steers to the track's axis all the while (snakeoil's example gains). Programs:

| program | what |
|---|---|
| launch | full throttle from rest for 6 s, then full brake until stopped |
| coast | full throttle to 100 km/h, then neither pedal for 3 s |

Printed per program: speedX (km/h) at each second, and for launch the braking distance and
time from the first braking step to a stop. Without TORCS it says so and exits.
"""
import argparse
import math
import subprocess
import sys
import threading
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import scr  # noqa: E402

RUN_SH = Path(__file__).resolve().parents[2] / "shared" / "tools" / "real-torcs" / "run.sh"
DT = 0.2                                      # s per message: the reference's build, and ours


def axis_steer(groups):
    """Steer along the track's axis: snakeoil3_gym's example gains (angle * 10 / pi, - 0.1
    trackPos), in SCR's signs (+ left)."""
    return max(-1.0, min(1.0, groups["angle"][0] * 10 / math.pi - 0.1 * groups["trackPos"][0]))


def program(name, trace):
    """The driver for a program; each step's (t, speedX, distRaced) goes into trace."""
    phase = {"braking_from": None, "coasting_from": None}

    def drive(groups):
        t, v, d = len(trace) * DT, groups["speedX"][0], groups["distRaced"][0]
        trace.append((t, v, d))
        steer = axis_steer(groups)
        if name == "launch":
            if t < 6.0:
                return steer, 1.0, 0.0
            phase["braking_from"] = phase["braking_from"] or (t, d)
            return None if v < 1.0 or t > 16.0 else (steer, 0.0, 1.0)
        if phase["coasting_from"] is None and v < 100.0:
            return steer, 1.0, 0.0
        phase["coasting_from"] = phase["coasting_from"] or t
        return None if t - phase["coasting_from"] > 3.0 else (steer, 0.0, 0.0)
    return drive, phase


def on_torcs(name, prefix, run_sh):
    started = subprocess.run(["bash", str(run_sh), str(prefix), f"/tmp/real_torcs_{name}.log"],
                             capture_output=True, text=True)
    if started.returncode != 0:
        raise SystemExit(f"TORCS did not start: {started.stderr.strip() or started.stdout}")
    pid = int(started.stdout.split()[-1])
    try:
        return run(name, "localhost", 3101)
    finally:
        subprocess.run(["kill", str(pid)])


def on_ours(name):
    server = scr.ScrServer(port=0, host="127.0.0.1", laps=1, timeout_s=30.0, log=lambda _: None)
    serving = threading.Thread(target=lambda: server.serve(1), daemon=True)
    serving.start()
    try:
        return run(name, "127.0.0.1", server.port)
    finally:
        server.close()


def run(name, host, port):
    trace = []
    driver, phase = program(name, trace)
    client = scr.ScrClient(driver, host, port, connect_s=10.0, log=lambda _: None)
    try:
        client.drive()
    finally:
        client.close()
    return trace, phase


def at_seconds(trace, seconds):
    return [next((v for t, v, _ in trace if t >= s - 1e-9), float("nan")) for s in seconds]


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--torcs", type=Path, required=True, help="PREFIX of a built TORCS")
    parser.add_argument("--run-sh", type=Path, default=RUN_SH, help="the script that starts it")
    args = parser.parse_args()
    if not (args.torcs / "bin" / "torcs").exists() or not args.run_sh.is_file():
        raise SystemExit(f"no TORCS at {args.torcs} (bin/torcs) or no {args.run_sh}: build one "
                         f"first (see the docstring)")
    for name in ("launch", "coast"):
        results = {"TORCS": on_torcs(name, args.torcs, args.run_sh), "ours": on_ours(name)}
        seconds = range(1, 11 if name == "launch" else 8)
        print(f"\n{name}: speedX (km/h) at t = {list(seconds)} s")
        for who, (trace, phase) in results.items():
            line = " ".join(f"{v:6.1f}" for v in at_seconds(trace, seconds))
            if name == "launch" and phase["braking_from"]:
                t0, d0 = phase["braking_from"]
                t1, v1, d1 = trace[-1]
                line += (f" | braking from {at_seconds(trace, [t0])[0]:.0f} km/h: "
                         f"{d1 - d0:.1f} m, {t1 - t0:.1f} s (to {v1:.1f} km/h)")
            print(f"  {who:6s} {line}")


if __name__ == "__main__":
    main()
