"""The experiment of §4.1-4.2: DDPG learns to drive Aalborg in training mode, then races.

    python train.py                      # the paper's experiment, about 200 episodes, < 30 min
    python train.py --episodes 20        # a shorter run
    python train.py --resume runs/NAME   # continue an interrupted run
    python train.py --eval results/actor_aalborg.pt --mode compete   # evaluate only

§4.1 gives the hyperparameters (the defaults of ``ddpg.DDPGConfig``); §4.2 the protocol: about
200 training episodes on Aalborg with no other cars, each ending when the car leaves the track
or faces backwards, then an evaluation in compete mode against 9 computer-driven cars, starting
5th (cars slower than ours, as the paper's were: ``PAPER_FIELD``). Where the paper leaves an
episode unbounded (60000 iterations), this script bounds it by a step and a lap budget so the
whole run fits a laptop's half hour (see the README's deviations).

Every run writes to ``runs/<name>/``: config.json, episodes.csv (one row per episode),
evals.csv (the periodic greedy evaluations that choose the best actor), checkpoint.pt (all that
``--resume`` needs), actor_best.pt, actor_last.pt and, at the end, summary.json/summary.txt
with the recorded evaluation drives (eval_alone.npz, eval_race.npz) that ``plot.py`` draws.
"""
import argparse
import csv
import dataclasses
import io
import json
import math
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ddpg import DDPG, DDPGConfig
from torcs_env import SKILL_NAMES, Track, TorcsEnv

RUNS = Path("runs")

# §4.2's race field. The paper's car "easily" overtook its 9 TORCS robots and led after one or
# two laps, so they were slower than it; the three slowest skill levels (amateur, rookie and
# novice: 98.6, 105.6 and 116.4 s a lap alone) stand in for them. The environment's own default
# field also holds pros and semi-pros (89.0 and 92.8 s), as fast as our actors or faster:
# `--opponents` races it or any other (the README's Results have both).
PAPER_FIELD = ("amateur",) * 3 + ("rookie",) * 3 + ("novice",) * 3


# ---------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------

@dataclass
class TrainConfig:
    """Every setting of a run; written to config.json so the run can be repeated exactly."""

    track: str = "aalborg"          # "aalborg" (built in) or a path to a TORCS track XML file
    mode: str = "train"             # "train": alone, as §4.2; "compete": among 9 computer cars
    seed: int = 0
    episodes: int = 200             # §4.2: "about 200 episodes"
    total_steps: int = 60_000       # budget over all episodes (0.2 s each): keeps a run < 30 min
    min_steps: int = 20_000         # ... and a floor: past `episodes` until this many steps
    max_episode_steps: int = 2_500  # per-episode bound (the paper's 60000 would take hours)
    max_episode_laps: int = 1       # a lap budget per episode: a car that laps well stops early
    random_start: bool = True       # each training episode starts at a random point ...
    random_start_kmh: float = 100.0  # ... at a random speed up to this (0: at rest)
    updates_per_step: int = 3       # DDPG updates after each environment step (reference: 1)
    control_dt: float = 0.2         # seconds of simulated time per action (the reference's rate)
    eval_every: int = 2             # episodes between greedy evaluations choosing the best actor
    eval_laps: int = 2              # laps of the greedy drives (alone); the race is race_laps
    race_laps: int = 3              # §4.2 evaluates in compete mode; the paper reports 1-2 laps
    eval_max_steps: int = 2_500     # bound on one greedy drive
    checkpoint_every: int = 10      # episodes between checkpoints (also on Ctrl-C and at the end)
    device: str = "cpu"
    opponents: tuple | None = PAPER_FIELD  # compete mode's field; None: TorcsEnv's default
    # Overrides of ddpg.DDPGConfig (whose defaults are §4.1's). Why these two: see README.
    ddpg: dict = field(default_factory=lambda: {"epsilon_decay_steps": 10_000,
                                                "stochastic_brake": True})


CSV_COLUMNS = [
    "episode", "steps", "total_reward", "mean_step_reward", "mean_speed_kmh", "distance_m",
    "var_dist_from_center_m2", "laps", "best_lap_s", "end_reason", "env_steps", "wall_s",
    "critic_loss", "actor_loss", "q_mean",
]
EVAL_COLUMNS = ["episode", "env_steps", "laps", "distance_m", "best_lap_s", "mean_speed_kmh",
                "end_reason", "best_so_far"]


# ---------------------------------------------------------------------------
# Files, written atomically: a crash or Ctrl-C never leaves half a file
# ---------------------------------------------------------------------------

def write_atomic(path, data):
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data if isinstance(data, bytes) else data.encode())
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_csv(path, columns, rows):
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    write_atomic(path, buf.getvalue())


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def write_json(path, obj):
    write_atomic(path, json.dumps(obj, indent=2, default=_json_default) + "\n")


def _json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def write_npz(path, **arrays):
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    write_atomic(path, buf.getvalue())


# ---------------------------------------------------------------------------
# Environment and agent
# ---------------------------------------------------------------------------

def load_track(spec, source="--track"):
    """The track a run names ("aalborg" or a TORCS XML path); ``source`` says where, in errors."""
    if spec == "aalborg":
        return Track.aalborg()
    path = Path(spec)
    if not path.is_file():
        raise SystemExit(f"{source}: {spec!r} is neither 'aalborg' nor an existing TORCS XML file")
    try:
        return Track.from_torcs_xml(path)
    except ValueError as e:
        raise SystemExit(f"{source}: {e}")


def make_env(cfg, track, mode, max_steps, max_laps):
    opponents = {} if mode == "train" or cfg.opponents is None else {
        "n_opponents": len(cfg.opponents), "opponent_skills": tuple(cfg.opponents)}
    return TorcsEnv(track=track, mode=mode, control_dt=cfg.control_dt,
                    max_steps=max_steps, max_laps=max_laps, **opponents)


def episode_seed(seed, episode):
    """Each episode's reset seed: fixed by the run's seed, so a resumed run repeats exactly."""
    return (seed * 1_000_003 + episode) % (2**31)


# ---------------------------------------------------------------------------
# One training episode (§4.2), and one greedy drive (evaluation)
# ---------------------------------------------------------------------------

def train_episode(env, agent, cfg, seed, step_budget):
    """Drive one exploring episode, updating the agent after every step; returns its CSV row."""
    # A random start shows the agent every corner, at every speed, from its first episodes,
    # not only the hairpin 190 m after the line, where nearly every early episode ends.
    start = {}
    if cfg.random_start:
        u = np.random.default_rng(seed).uniform(size=2)
        start = {"start_s": float(u[0] * env.track.length),
                 "start_speed_kmh": float(u[1] * cfg.random_start_kmh)}
    obs, info = env.reset(seed=seed, options=start)
    total_reward, speeds, offsets, losses = 0.0, [], [], []
    steps, end_reason = 0, "step_budget"
    half_width = env.track.width / 2
    while steps < step_budget:
        action = agent.act(obs, explore=True)
        next_obs, r, terminated, truncated, info = env.step(action)
        # Store terminated, not truncated: a time or lap limit is no terminal state, so the TD
        # target must still bootstrap from next_obs there (eq. 5).
        agent.buffer.add(obs, action, r, next_obs, terminated)
        if len(agent.buffer) >= agent.config.batch_size:
            for _ in range(cfg.updates_per_step):
                losses.append(agent.update(agent.buffer.sample(agent.config.batch_size)))
        obs = next_obs
        steps += 1
        total_reward += r
        speeds.append(info["speedX"])
        offsets.append(info["trackPos"] * half_width)
        if terminated or truncated:
            end_reason = info["end_reason"]
            break
    mean_loss = {k: float(np.mean([m[k] for m in losses])) if losses else float("nan")
                 for k in ("critic_loss", "actor_loss", "q_mean")}
    return {
        "steps": steps,
        "total_reward": total_reward,
        "mean_step_reward": total_reward / steps,
        "mean_speed_kmh": float(np.mean(speeds)),
        "distance_m": info["distRaced"],
        "var_dist_from_center_m2": float(np.var(offsets)),
        "laps": info["lap"],
        "best_lap_s": min(info["lap_times"]) if info["lap_times"] else "",
        "end_reason": end_reason,
        **mean_loss,
    }


def drive_greedy(env, policy, seed):
    """One greedy drive of ``policy`` (obs -> action); returns metrics and the recorded path."""
    obs, info = env.reset(seed=seed)
    rec = {k: [] for k in ("pose", "speed_kmh", "track_pos", "action", "s", "race_pos",
                           "lap", "opponent_poses", "race_dist")}
    ret, done = 0.0, False
    while not done:
        action = policy(obs)
        obs, r, terminated, truncated, info = env.step(action)
        ret += r
        done = terminated or truncated
        rec["pose"].append(info["pose"])
        rec["speed_kmh"].append(info["speedX"])
        rec["track_pos"].append(info["trackPos"])
        rec["action"].append(action)
        rec["s"].append(info["distFromStart"])
        rec["race_pos"].append(info["racePos"])
        rec["lap"].append(info["lap"])
        if "opponent_poses" in info:
            rec["opponent_poses"].append(info["opponent_poses"])
            rec["race_dist"].append(info["race_distances"])
    offsets = np.asarray(rec["track_pos"]) * env.track.width / 2
    metrics = {
        "steps": len(rec["pose"]),
        "return": ret,
        "laps": info["lap"],
        "lap_times_s": list(info["lap_times"]),
        "best_lap_s": min(info["lap_times"]) if info["lap_times"] else None,
        "distance_m": info["distRaced"],
        "mean_speed_kmh": float(np.mean(rec["speed_kmh"])),
        "var_dist_from_center_m2": float(np.var(offsets)),
        "end_reason": info["end_reason"],
        "collisions": info.get("collisions", 0),
        "damage": info["damage"],
    }
    arrays = {k: np.asarray(v) for k, v in rec.items() if len(v)}
    return metrics, arrays


def drive_score(m):
    """Orders greedy drives: more laps first, then the faster lap or the longer distance."""
    return (m["laps"], -m["best_lap_s"] if m["best_lap_s"] else m["distance_m"])


# ---------------------------------------------------------------------------
# The race (§4.2 compete mode): positions per lap, overtakes
# ---------------------------------------------------------------------------

def race_report(metrics, arrays):
    """Adds to a compete-mode drive's metrics: position after each lap, final, overtakes."""
    pos, lap = arrays["race_pos"], arrays["lap"]
    after_lap = [int(pos[np.argmax(lap >= k)]) for k in range(1, int(lap.max()) + 1)]
    d = arrays["race_dist"]                      # (steps, 10): ours first
    ahead = d[:, :1] > d[:, 1:]                  # ours ahead of each opponent
    overtakes = np.argwhere(~ahead[:-1] & ahead[1:])   # (step, opponent) where ours got past
    metrics.update(start_position=int(pos[0]), position_after_lap=after_lap,
                   final_position=int(pos[-1]), overtakes=len(overtakes),
                   times_overtaken=int((ahead[:-1] & ~ahead[1:]).sum()))
    return overtakes


def evaluate_final(cfg, track, policy, run_dir, label="best actor", race=True):
    """The end of §4.2: the policy alone for eval_laps, then a race from 5th; writes summary."""
    run_dir.mkdir(parents=True, exist_ok=True)
    summary = {"policy": label, "track": track.name}
    env = make_env(cfg, track, "train", cfg.eval_max_steps, cfg.eval_laps)
    alone, arrays = drive_greedy(env, policy, episode_seed(cfg.seed, -1))
    write_npz(run_dir / "eval_alone.npz", **arrays)
    summary["alone"] = alone
    if race:
        race_env = make_env(cfg, track, "compete", cfg.race_laps * cfg.eval_max_steps,
                            cfg.race_laps)
        race, arrays = drive_greedy(race_env, policy, episode_seed(cfg.seed, -2))
        overtakes = race_report(race, arrays)
        start = arrays["race_dist"][0]
        race["ahead_at_start"] = [skill for skill, d in zip(race_env.opponent_skills, start[1:])
                                  if d > start[0]]
        write_npz(run_dir / "eval_race.npz", overtakes=overtakes, **arrays)
        summary["race"] = race
    write_json(run_dir / "summary.json", summary)
    text = format_summary(summary)
    write_atomic(run_dir / "summary.txt", text)
    print(text)
    return summary


def format_summary(s):
    a = s["alone"]
    laps = ", ".join(f"{t:.1f}" for t in a["lap_times_s"]) or "none"
    lines = [f"Evaluation of the {s['policy']} on {s['track']}",
             f"  alone: {a['laps']} laps (lap times s: {laps}), {a['distance_m']:.0f} m, "
             f"mean speed {a['mean_speed_kmh']:.1f} km/h, var dist from centre "
             f"{a['var_dist_from_center_m2']:.2f} m^2, ended: {a['end_reason']}"]
    if "race" in s:
        r = s["race"]
        lines.append(f"  race from P{r['start_position']}: position after each lap "
                     f"{r['position_after_lap']}, final P{r['final_position']}, "
                     f"{r['overtakes']} overtakes, overtaken {r['times_overtaken']} times, "
                     f"{r['collisions']} collisions, ended: {r['end_reason']}; started behind "
                     f"{', '.join(r['ahead_at_start'])}")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------
# The training loop, with checkpoints, Ctrl-C and resume
# ---------------------------------------------------------------------------

def run_done(cfg, episodes, env_steps):
    """Whether a run has had its episodes (and at least min_steps), or its total_steps."""
    return ((episodes >= cfg.episodes and env_steps >= cfg.min_steps)
            or env_steps >= cfg.total_steps)


def progress_line(cfg, row, elapsed, sps):
    ep, steps = row["episode"], row["env_steps"]
    done = max(min(ep / cfg.episodes, steps / cfg.min_steps if cfg.min_steps else 1.0),
               steps / cfg.total_steps)
    left = elapsed * (1 - done) / done if done > 0 else float("nan")
    past = "+" if ep > cfg.episodes else " "         # past `episodes`, held by min_steps
    return (f"ep {ep:4d}/{cfg.episodes}{past}| steps {row['steps']:5d} | "
            f"return {row['total_reward']:9.1f} | dist {row['distance_m']:7.0f} m | "
            f"speed {row['mean_speed_kmh']:5.1f} km/h | laps {row['laps']} | "
            f"{row['end_reason']:<11} | {sps:5.0f} steps/s | "
            f"{hms(elapsed)} elapsed, ~{hms(left)} left")


def hms(sec):
    if not math.isfinite(sec):
        return "--:--:--"
    sec = int(sec)
    return f"{sec // 3600:02d}:{sec % 3600 // 60:02d}:{sec % 60:02d}"


def save_checkpoint(run_dir, agent, state):
    agent.save(run_dir / "checkpoint.pt")
    write_json(run_dir / "trainer_state.json", state)


def train(cfg, run_dir, resume=False):
    track = load_track(cfg.track)
    env = make_env(cfg, track, cfg.mode, cfg.max_episode_steps, cfg.max_episode_laps)
    eval_env = make_env(cfg, track, "train", cfg.eval_max_steps, cfg.eval_laps)
    if resume:
        agent = DDPG.load(run_dir / "checkpoint.pt")
        state = json.loads((run_dir / "trainer_state.json").read_text())
        rows = read_csv(run_dir / "episodes.csv")[: state["episode"]]
        evals = read_csv(run_dir / "evals.csv")[: state["n_evals"]]
        print(f"resuming {run_dir} at episode {state['episode']}, {state['env_steps']} steps")
    else:
        agent = DDPG(env.observation_space.shape[0], env.action_space,
                     seed=cfg.seed, device=cfg.device, **cfg.ddpg)
        state = {"episode": 0, "env_steps": 0, "wall_s": 0.0, "best_score": None, "n_evals": 0}
        rows, evals = [], []
        write_csv(run_dir / "episodes.csv", CSV_COLUMNS, rows)
        write_csv(run_dir / "evals.csv", EVAL_COLUMNS, evals)
    print(f"run folder: {run_dir}")

    interrupted = False

    def on_sigint(signum, frame):
        nonlocal interrupted
        if interrupted:                       # a second Ctrl-C stops at once
            raise KeyboardInterrupt
        interrupted = True
        print("\nCtrl-C: finishing this episode, then saving a checkpoint "
              "(press again to stop at once)", flush=True)

    old_handler = signal.signal(signal.SIGINT, on_sigint)
    t0 = time.perf_counter() - state["wall_s"]
    try:
        while not run_done(cfg, state["episode"], state["env_steps"]) and not interrupted:
            ep = state["episode"] + 1
            t_ep = time.perf_counter()
            budget = min(cfg.max_episode_steps, cfg.total_steps - state["env_steps"])
            row = train_episode(env, agent, cfg, episode_seed(cfg.seed, ep), budget)
            state["episode"] = ep
            state["env_steps"] += row["steps"]
            state["wall_s"] = time.perf_counter() - t0
            row = {"episode": ep, **row, "env_steps": state["env_steps"],
                   "wall_s": round(state["wall_s"], 2)}
            rows.append(row)
            write_csv(run_dir / "episodes.csv", CSV_COLUMNS, rows)
            sps = row["steps"] / (time.perf_counter() - t_ep)
            print(progress_line(cfg, row, state["wall_s"], sps), flush=True)

            last = run_done(cfg, ep, state["env_steps"])
            if ep % cfg.eval_every == 0 or last:
                evals.append(evaluate_periodic(agent, eval_env, cfg, run_dir, state))
                write_csv(run_dir / "evals.csv", EVAL_COLUMNS, evals)
            if ep % cfg.checkpoint_every == 0 or last or interrupted:
                agent.save_actor(run_dir / "actor_last.pt")
                save_checkpoint(run_dir, agent, state)
    except KeyboardInterrupt:
        # Stopped mid-episode: the episode's row is not written, the last checkpoint stands.
        print("stopped; resume from the last checkpoint with --resume", run_dir)
        raise
    finally:
        signal.signal(signal.SIGINT, old_handler)
    if interrupted:
        print(f"checkpoint saved; continue with: python train.py --resume {run_dir}")
        return None
    best = run_dir / "actor_best.pt"
    policy = actor_policy(DDPG.load_actor(best if best.exists() else run_dir / "actor_last.pt"))
    return evaluate_final(cfg, track, policy, run_dir)


def evaluate_periodic(agent, env, cfg, run_dir, state):
    """A greedy drive of the current actor; the best one so far is kept as actor_best.pt."""
    m, _ = drive_greedy(env, actor_policy(agent), episode_seed(cfg.seed, -1))
    score = drive_score(m)
    best = state["best_score"] is None or list(score) > state["best_score"]
    if best:
        state["best_score"] = list(score)
        agent.save_actor(run_dir / "actor_best.pt")
    state["n_evals"] += 1
    lap = f"{m['best_lap_s']:.2f}" if m["best_lap_s"] else "-"
    print(f"  greedy eval: {m['laps']} laps, {m['distance_m']:.0f} m, best lap {lap} s, "
          f"{m['mean_speed_kmh']:.1f} km/h, {m['end_reason']}{'  (new best)' if best else ''}",
          flush=True)
    return {"episode": state["episode"], "env_steps": state["env_steps"], "laps": m["laps"],
            "distance_m": round(m["distance_m"], 1), "best_lap_s": m["best_lap_s"] or "",
            "mean_speed_kmh": round(m["mean_speed_kmh"], 2), "end_reason": m["end_reason"],
            "best_so_far": int(best)}


def actor_policy(actor):
    """An agent's greedy actor, obs -> action, as a numpy policy."""
    return lambda obs: actor.act(obs, explore=False)


# ---------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------

def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    d = TrainConfig()
    # Budgets default to None so that, with --resume, only the ones given override the run's.
    p.add_argument("--episodes", type=int, help=f"training episodes (default {d.episodes})")
    p.add_argument("--total-steps", type=int,
                   help=f"environment steps over all episodes (default {d.total_steps})")
    p.add_argument("--min-steps", type=int,
                   help=f"go on past --episodes until this many steps (default {d.min_steps}; "
                        f"0: stop at --episodes)")
    p.add_argument("--max-episode-steps", type=int,
                   help=f"bound on one episode (default {d.max_episode_steps})")
    p.add_argument("--eval-max-steps", type=int,
                   help=f"bound on one greedy drive (default {d.eval_max_steps})")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--run-dir", type=Path, help="run folder (default runs/<track>-<mode>-s<seed>-<time>)")
    p.add_argument("--track", default=d.track, help="'aalborg' or a TORCS track XML file")
    p.add_argument("--mode", choices=["train", "compete"], default=d.mode,
                   help="train: alone (§4.2); compete: among 9 computer-driven cars")
    p.add_argument("--eval", type=Path, metavar="CHECKPOINT",
                   help="only evaluate this actor or checkpoint file (no training)")
    p.add_argument("--eval-episodes", type=int, default=1, help="greedy drives per evaluation")
    p.add_argument("--resume", type=Path, metavar="RUN_DIR", help="continue an interrupted run")
    p.add_argument("--device", default=d.device, help="torch device (default cpu)")
    p.add_argument("--control-dt", type=float, default=d.control_dt,
                   help="seconds per action (0.2 the reference's TORCS build, 0.02 standard TORCS)")
    p.add_argument("--updates-per-step", type=int, default=d.updates_per_step,
                   help="DDPG updates after each environment step (the reference did 1)")
    p.add_argument("--fixed-start", action="store_true",
                   help="start every training episode on the start line, as TORCS does")
    p.add_argument("--start-kmh", type=float, default=d.random_start_kmh,
                   help="random starts: highest starting speed (0: at rest)")
    p.add_argument("--opponents", type=lambda s: tuple(s.split(",")), metavar="SKILL,...",
                   default=d.opponents, help=f"compete mode's field, from 5th: 4 to 39 of {', '.join(SKILL_NAMES)} "
                        f"(default: {','.join(d.opponents)})")
    p.add_argument("--ddpg", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a ddpg.DDPGConfig field, e.g. --ddpg tau=0.005")
    a = p.parse_args(argv)
    for name in BUDGETS + ("eval_episodes", "updates_per_step"):
        value, floor = getattr(a, name), 0 if name == "min_steps" else 1
        if value is not None and value < floor:
            p.error(f"--{name.replace('_', '-')} must be {'>= 0' if floor == 0 else 'positive'}"
                    f", got {value}")
    if not 0 <= a.start_kmh <= 300:
        p.error(f"--start-kmh must be in [0, 300], got {a.start_kmh}")
    if not a.control_dt > 0:
        p.error(f"--control-dt must be positive, got {a.control_dt}")
    if a.device != "cpu" and not a.device.startswith("cuda"):
        p.error(f"--device must be 'cpu' or 'cuda[:N]', got {a.device!r}")
    if a.device.startswith("cuda") and not torch.cuda.is_available():
        p.error(f"--device {a.device}: this torch build has no CUDA device")
    if not 4 <= len(a.opponents) <= 39 or not set(a.opponents) <= set(SKILL_NAMES):
        p.error(f"--opponents: expected 4 to 39 comma-separated names from "
                f"{', '.join(SKILL_NAMES)} (ours starts 5th), got {','.join(a.opponents)!r}")
    a.ddpg = dict(parse_override(p, kv) for kv in a.ddpg)
    return a


def parse_override(parser, kv):
    name, sep, value = kv.partition("=")
    fields = {f.name: f for f in dataclasses.fields(DDPGConfig)}
    if not sep or name not in fields:
        parser.error(f"--ddpg {kv!r}: expected FIELD=VALUE with FIELD one of {sorted(fields)}")
    try:
        return name, json.loads(value)
    except json.JSONDecodeError:
        return name, value


BUDGETS = ("episodes", "total_steps", "min_steps", "max_episode_steps", "eval_max_steps")


def budgets_given(a):
    return {k: getattr(a, k) for k in BUDGETS if getattr(a, k) is not None}


def main(argv=None):
    a = parse_args(sys.argv[1:] if argv is None else argv)
    if a.resume:
        run_dir = a.resume
        for f in ("config.json", "checkpoint.pt", "trainer_state.json", "episodes.csv"):
            if not (run_dir / f).is_file():
                raise SystemExit(f"--resume {run_dir}: missing {f}; is this a run folder?")
        cfg = TrainConfig(**json.loads((run_dir / "config.json").read_text()))
        cfg = dataclasses.replace(cfg, **budgets_given(a))
        write_json(run_dir / "config.json", dataclasses.asdict(cfg))
        return train(cfg, run_dir, resume=True)
    cfg = TrainConfig(track=str(a.track), mode=a.mode, seed=a.seed, control_dt=a.control_dt,
                      device=a.device, updates_per_step=a.updates_per_step,
                      random_start=not a.fixed_start, random_start_kmh=a.start_kmh,
                      opponents=a.opponents,
                      ddpg={**TrainConfig().ddpg, **a.ddpg}, **budgets_given(a))
    if a.eval:
        return evaluate_only(cfg, a)
    run_dir = a.run_dir or RUNS / f"{Path(cfg.track).stem}-{cfg.mode}-s{cfg.seed}-{time.strftime('%Y%m%d-%H%M%S')}"
    run_dir.mkdir(parents=True, exist_ok=True)
    if (run_dir / "episodes.csv").exists():
        raise SystemExit(f"{run_dir} already holds a run; use --resume {run_dir} or another --run-dir")
    write_json(run_dir / "config.json", dataclasses.asdict(cfg))
    return train(cfg, run_dir)


def evaluate_only(cfg, a):
    if not a.eval.is_file():
        raise SystemExit(f"--eval: no such file {a.eval}")
    try:
        actor = DDPG.load_actor(a.eval)
    except ValueError as e:
        raise SystemExit(f"--eval: {e}")
    run_dir = a.run_dir or RUNS / f"eval-{a.eval.stem}-{cfg.mode}-s{cfg.seed}"
    run_dir.mkdir(parents=True, exist_ok=True)
    write_json(run_dir / "config.json", dataclasses.asdict(cfg))
    track = load_track(cfg.track)
    print(f"run folder: {run_dir}")
    # Several evaluations differ only through the seed (the opponents' start); each gets its
    # own sub-folder when there is more than one.
    return [evaluate_final(dataclasses.replace(cfg, seed=cfg.seed + i), track,
                           actor_policy(actor),
                           run_dir / f"eval{i}" if a.eval_episodes > 1 else run_dir,
                           label=str(a.eval), race=cfg.mode == "compete")
            for i in range(a.eval_episodes)]


if __name__ == "__main__":
    main()
