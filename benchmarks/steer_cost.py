"""The default reward: eq. 10 alone (kappa 0) against eq. 10 with the steering cost -kappa Vx
|steer| (kappa 0.2), over the same seeds, in our simulator and in real TORCS.

    python benchmarks/steer_cost.py --runs results/seed0 results/seed1 ... [--torcs PREFIX]

Each run folder is a default `python train.py --seed K --steer-cost KAPPA` (its config.json
says which). Per run: its length, its first training episode that lapped, its best actor's
final evaluation (2 greedy laps alone from the line, then the race from 5th), and, with
--torcs, that actor's greedy races alone in real TORCS (benchmarks/real_torcs.py --actors
--repeats 5: 2 laps from the grid, stopped where a TorcsEnv episode would end, race k with
every steer nudged by k millionths, since TORCS's course is chaotic; cached in
runs/real_torcs/actors.json and, without the samples, in results/steer_cost.json, which a
run without --torcs reads). Writes results/steer_cost.md.
"""
import argparse
import csv
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
import real_torcs  # noqa: E402
from ddpg import DDPG  # noqa: E402
from train_seeds import markdown  # noqa: E402

REPORT, SUMMARY = ROOT / "results" / "steer_cost.md", ROOT / "results" / "steer_cost.json"


def ended(m):
    """How a drive ended: "2 laps" or "off_track at 223 m"."""
    if m["end_reason"] == "max_laps":
        return f"{m['laps']} laps"
    return f"{m['end_reason']} at {m['distance_m']:.0f} m"


def sim_row(run):
    cfg = json.loads((run / "config.json").read_text())
    s = json.loads((run / "summary.json").read_text())
    rows = list(csv.DictReader((run / "episodes.csv").open()))
    first = next((r["episode"] for r in rows if int(r["laps"]) > 0), "-")
    alone, race = s["alone"], s["race"]
    return {"kappa": cfg["steer_cost"], "seed": cfg["seed"], "steps": rows[-1]["env_steps"],
            "episodes": len(rows), "first lapping episode": first,
            "episodes ended backwards": sum(r["end_reason"] == "backwards" for r in rows),
            "greedy laps alone (s)": ", ".join(f"{t:.1f}" for t in alone["lap_times_s"]) or "-",
            "alone ended": ended(alone),
            "race: final P, ended": f"P{race['final_position']}, {ended(race)}"}


def torcs_results(out, repeats):
    """{actor's weights digest: its real-TORCS races}: real_torcs.py's cache (runs/), else the
    committed summary (results/steer_cost.json, the races without their samples)."""
    path = out / "actors.json"
    saved = json.loads(path.read_text()) if path.exists() else {}
    found = {row["weights"]: [{k: v for k, v in r.items() if k != "samples"} for r in row["TORCS"]]
             for row in saved.values() if row["laps"] == 2 and len(row["TORCS"]) == repeats}
    committed = json.loads(SUMMARY.read_text()) if SUMMARY.exists() else {}
    return {**{k: v for k, v in committed.items() if len(v) == repeats}, **found}


def digest(actor):
    return real_torcs.weights_digest(DDPG.load_actor(actor))


def in_torcs(races):
    """"2 of 5 drove 2 laps (97.7, 92.2 s; ...); the others: off_track at 855 m, ..."."""
    done = [r for r in races if r["reason"] == "max_laps"]
    laps = "; ".join(", ".join(f"{t:.1f}" for t in r["lap_times"]) for r in done)
    others = ", ".join(f"{r['reason']} at {r['at_m']:.0f} m" for r in races if r not in done)
    return (f"{len(done)} of {len(races)} drove 2 laps" + f" ({laps} s)" * bool(done)
            + f"; the others: {others}" * bool(others))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=Path, nargs="+", required=True, help="train.py run folders")
    p.add_argument("--torcs", type=Path, help="PREFIX of a TORCS built by tools/build_torcs.sh")
    p.add_argument("--out", type=Path, default=ROOT / "runs" / "real_torcs")
    p.add_argument("--repeats", type=int, default=5, help="TORCS races per actor, race k with "
                   "its steer nudged by k millionths (TORCS's course is chaotic)")
    a = p.parse_args(argv)
    if missing := [str(r) for r in a.runs if not (r / "summary.json").is_file()]:
        p.error(f"--runs: not finished train.py runs (no summary.json): {', '.join(missing)}")
    digests = {run: digest(run / "actor_best.pt") for run in a.runs}
    if a.torcs:
        a.out.mkdir(parents=True, exist_ok=True)
        torcs = real_torcs.Torcs(a.torcs, a.out)
        done = torcs_results(a.out, a.repeats)
        if todo := [run / "actor_best.pt" for run in a.runs if digests[run] not in done]:
            real_torcs.evaluate_actors(todo, 2, torcs, a.out, a.repeats)
    measured = torcs_results(a.out, a.repeats)
    SUMMARY.write_text(json.dumps({d: measured[d] for d in digests.values() if d in measured},
                                  indent=1))
    rows = []
    for run in a.runs:
        races = measured.get(digests[run])
        rows.append({**sim_row(run), f"real TORCS alone, {a.repeats} races":
                     in_torcs(races) if races else "not measured"})
    rows.sort(key=lambda row: row["kappa"])             # stable: seeds keep their order
    text = ("# The default reward: kappa 0 against 0.2\n\n`python benchmarks/steer_cost.py "
            f"--runs {' '.join(str(r) for r in a.runs)}"
            + f" --torcs PREFIX --repeats {a.repeats}" * bool(a.torcs) + "`\n\n" + markdown(rows))
    REPORT.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
