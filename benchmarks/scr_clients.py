"""SCR clients nobody on this project wrote, driving `scr.py serve` unmodified (§4.1).

    python benchmarks/scr_clients.py --snakeoil PATH/snakeoil3_gym.py [--steps 2000]

snakeoil3_gym.py is the reference implementation's SCR client (github.com/ugo-nama-kun/gym_torcs,
not shipped here). Run as a script it connects to port 3101, identifies with the reference's 19
angles and drives with its own `drive_example` (steer to the track's axis, 100 km/h target,
its own gearbox) for --steps messages. This serves it one race of Aalborg in a thread on port
3101 and prints what the server saw: the identification, the answers, the laps and the end.
(snakeoil starts TORCS itself if no server answers within about 6 s: `serve` answers at once.)
"""
import argparse
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import scr  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--snakeoil", required=True, type=Path, help="path to snakeoil3_gym.py")
    parser.add_argument("--steps", type=int, default=2000, help="its -m: messages to answer")
    parser.add_argument("--laps", type=int, default=2)
    args = parser.parse_args()
    if not args.snakeoil.is_file():
        parser.error(f"--snakeoil: no such file {args.snakeoil}")
    lines, summaries = [], []
    log = lambda line: lines.append(f"  server: {line}")     # noqa: E731
    server = scr.ScrServer(port=3101, host="127.0.0.1", laps=args.laps, timeout_s=1.0, log=log)
    served = threading.Thread(target=lambda: summaries.extend(server.serve(1)), daemon=True)
    served.start()
    start = time.perf_counter()
    client = subprocess.run([sys.executable, str(args.snakeoil), "-m", str(args.steps)],
                            cwd=args.snakeoil.parent, capture_output=True, text=True, timeout=600)
    served.join(timeout=5.0)
    server.close()
    print(f"snakeoil3_gym.py -m {args.steps}: exit {client.returncode} "
          f"after {time.perf_counter() - start:.1f} s")
    print("\n".join(lines))
    print("  client's last lines:", *client.stdout.strip().splitlines()[-3:], sep="\n    ")
    print(f"  race: {summaries[0] if summaries else 'not finished within its messages'}")


if __name__ == "__main__":
    main()
