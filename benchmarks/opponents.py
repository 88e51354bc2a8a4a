"""Compete mode's scripted opponents (paper §4.2): each skill level's lap time.

Each skill level drives alone on the track (one opponent, from pole) for 3 laps; the second
lap is the flying lap reported. Our car, in the other column behind it, pulls off to the left
and waits 1.5 m beyond the edge, out of every driver's lane (a car stopped on the tarmac is in
some lane's band, and drivers lift for it); its episode ends there, the simulation goes on. It
also reports how far the opponent strayed from the axis (|trackPos| > 1 is off the tarmac),
to show the driver stays on the track, and any contact with ours.

    python benchmarks/opponents.py [--laps 3] [--track aalborg|PATH] [--skills novice rookie]

On Aalborg it also prints TORCS's robots' lap times, measured in real TORCS, which the levels
are set against (results/real_torcs.json, written by benchmarks/real_torcs.py).
"""
import argparse
import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import torcs_env as E  # noqa: E402

ROBOTS = Path(__file__).resolve().parents[1] / "results" / "real_torcs.json"


def drive_alone(skill, laps, track):
    """(lap times, largest |trackPos|, contacts with ours) of one opponent of this skill."""
    env = E.TorcsEnv(track=track, mode="compete", opponent_skills=(skill,), start_position=2,
                     grid_jitter_m=0.0, no_progress_kmh=0.0, max_steps=100000)
    _, info = env.reset(seed=0)
    worst_pos, steps = 0.0, 0
    while len(env.opponent_lap_times[0]) < laps and steps < 100000:
        park = info["trackPos"] < 1.3 and steps < 50           # off to the left, then wait
        _, _, _, _, info = env.step([0.5, 0.3, 0.0] if park else [0.0, 0.0, 1.0])
        steps += 1
        x, y, _ = info["opponent_poses"][0]
        worst_pos = max(worst_pos, abs(env.track.project(x, y)[1]) / (0.5 * env.track.width))
    return env.opponent_lap_times[0], worst_pos, info["collisions"]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--laps", type=int, default=3)
    p.add_argument("--track", default="aalborg", help="'aalborg' or a TORCS track XML file")
    p.add_argument("--skills", nargs="+", choices=E.SKILL_NAMES, default=E.SKILL_NAMES,
                   help="these levels only (default: all)")
    args = p.parse_args(argv)
    if args.laps < 2:
        p.error("--laps must be at least 2 (the second lap is the flying lap)")
    try:
        track = E.load_track(args.track)
    except (OSError, ValueError) as e:
        p.error(f"--track {args.track}: {e}")
    print(f"{'skill':<10} {'grip':>5} {'brake':>5} {'react s':>7}    top  lane  flying lap s  "
          f"all laps s                max |trackPos|")
    for skill in (k for k in E.SKILLS if k.name in args.skills):
        times, worst, contacts = drive_alone(skill.name, args.laps, track)
        lane = f"{skill.lane:>4}"
        flying = f"{times[1]:12.1f}" if len(times) > 1 else f"{'-':>12}"
        print(f"{skill.name:<10} {skill.grip:5.2f} {skill.brake:5.2f} {skill.reaction_s:7.2f}  {skill.top_kmh:5.0f}  "
              f"{lane}  {flying}  {', '.join(f'{t:.1f}' for t in times):<24}  {worst:.2f}"
              + (f"  contacts {contacts}" if contacts else ""))
    if ROBOTS.exists() and args.track == "aalborg":      # what the levels are set against
        print("\nTORCS's robots on real TORCS's Aalborg (benchmarks/real_torcs.py), lap 3, "
              "median of their races:")
        for robot, races in json.loads(ROBOTS.read_text())["robots"].items():
            print(f"{robot:<10} {statistics.median(race[2] for race in races):.1f} s")


if __name__ == "__main__":
    main()
