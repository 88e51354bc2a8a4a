"""The experiment of §4.1-4.2: DDPG learns to drive Aalborg alone, then races 9 cars from 5th.

    python train.py                      # §4.2: 200 episodes (on until 20000 steps), the race
    python train.py --episodes 20        # exactly 20 episodes;  --resume RUN_DIR continues one
    python train.py --eval results/actor_aalborg.pt --mode compete   # evaluate only

§4.1's hyperparameters are ddpg.DDPGConfig's defaults. The best actor is chosen on greedy laps
from three points round the track; the final evaluation drives it from the line: two laps
alone, then the race. A run folder holds config.json, episodes.csv, evals.csv (the
selection drives), checkpoint.pt and trainer_state.json (for --resume), actor_best.pt,
actor_last.pt and at the end summary.json, summary.txt, eval_alone.npz and eval_race.npz.
"""
import argparse
import csv
import dataclasses
import io
import json
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ddpg import DDPG, DDPGConfig
from torcs_env import PAPER_FIELD, SKILL_NAMES, TorcsEnv, load_track

RUNS = Path("runs")

# -------- §4.1-4.2 The run's settings (§4.1's own: ddpg.DDPGConfig) -----------------------------
@dataclass
class TrainConfig:
    """Every setting of a run, written to config.json so that the run can be repeated. Each is
    a flag, --its-name; the numbered deviations are the README's."""
    track: str = "aalborg"          # §4.2's map; or a TORCS track XML file
    mode: str = "train"             # "train": alone, as §4.2 trains; "compete": in the field
    seed: int = 0                   # seeds everything
    episodes: int = 200             # §4.2's "about 200" training episodes
    # 200 short early episodes hold too little experience to learn a lap (deviation 2):
    min_steps: int = 20_000         # ... so on until this many steps
    total_steps: int = 60_000       # the run's bound (§4.2's 60000 bounds an episode instead)
    max_episode_steps: int = 2_500  # an episode's bound: §4.2's 60000 steps are 3.3 h of driving
    max_episode_laps: int = 1       # ... and one lap (deviation 2)
    fixed_start: bool = False       # True: on the line at rest, the reference's (deviation 3)
    start_kmh: float = 100.0        # False: at a random point, at up to this speed
    steer_cost: float = 0.2         # kappa of reward.py's -kappa Vx |steer| (deviation 6)
    updates_per_step: int = 3       # tau acts 3 times: more learnt from few steps (deviation 4)
    control_dt: float = 0.2         # s per action, the reference's TORCS build
    eval_every: int = 2             # episodes between the drives that choose actor_best.pt
    select_starts: tuple = (1 / 6, 1 / 2, 5 / 6)  # their starts, in laps (deviation 11)
    eval_laps: int = 2              # the final evaluation: laps alone from the line at rest
    race_laps: int = 3              # ... then the race's (the paper reports its first 1-2)
    eval_max_steps: int = 2_500     # bound on a greedy drive (a race: race_laps times it)
    overtake_hold_s: float = 3.0    # an overtake counts once ours has stayed ahead this long
    checkpoint_every: int = 10      # episodes between checkpoints (also when stopped, at the end)
    # torch's default, a thread per core, spins while it waits: two runs would slow each other
    threads: int = 1                # torch threads; 0: torch's default
    device: str = "cpu"             # torch device
    opponents: tuple = PAPER_FIELD  # the race field: 1 to 39 of SKILL_NAMES (deviation 13)
    # Deviation 5: epsilon decays within runs of a few 10^4 steps; its author's brake noise on
    ddpg: dict = field(default_factory=lambda: {"epsilon_decay_steps": 10_000,
                                                "stochastic_brake": True})

    def __post_init__(self):  # the values users get wrong, named as their flags
        for name in ("episodes", "total_steps", "max_episode_steps", "updates_per_step",
                     "eval_max_steps", "min_steps", "threads", "steer_cost", "start_kmh"):
            low = 0 if name in ("min_steps", "threads", "steer_cost", "start_kmh") else 1
            if not getattr(self, name) >= low:
                raise ValueError(f"--{name.replace('_', '-')} must be at least {low}, got "
                                 f"{getattr(self, name)}")
        if self.mode not in ("train", "compete"):
            raise ValueError(f"--mode: train or compete, not {self.mode!r}")
        if not (0 < self.control_dt and self.start_kmh <= 300):
            raise ValueError("--control-dt must be positive and --start-kmh at most 300")
        if not 1 <= len(self.opponents) <= 39 or set(self.opponents) - set(SKILL_NAMES):
            raise ValueError(f"--opponents: 1 to 39 names from {', '.join(SKILL_NAMES)}, not "
                             f"{','.join(self.opponents)!r}")

EPISODE_COLUMNS = ["episode", "steps", "total_reward", "mean_step_reward", "mean_speed_kmh",
                   "distance_m", "var_dist_from_center_m2", "laps", "best_lap_s", "end_reason",
                   "env_steps", "wall_s", "epsilon", "critic_loss", "actor_loss", "q_mean",
                   "mode", "collisions"]
EVAL_COLUMNS = ["episode", "env_steps", "start_m", "laps", "distance_m", "time_s", "best_lap_s",
                "mean_speed_kmh", "end_reason", "new_best"]
BUDGETS = ("episodes", "min_steps", "total_steps", "max_episode_steps", "eval_max_steps")
# Reset seeds: training episode k's is episode_seed(seed, k), k = 1, 2, ...; the drives no
# training episode shares have negative numbers.
ALONE_EPISODE, RACE_EPISODE, SELECT_EPISODE = -1, -2, -3

# -------- Files ----------------------------------------------------------------------------------
def save(path, obj, columns=None):
    """Writes obj (.csv: rows of these columns; .json; .npz: arrays; .txt) through a temporary
    file and os.replace, so that a crash or Ctrl-C never leaves half a file."""
    buf = io.BytesIO() if path.suffix == ".npz" else io.StringIO()
    if path.suffix == ".csv":
        writer = csv.DictWriter(buf, columns, extrasaction="ignore", lineterminator="\n")
        writer.writeheader()
        writer.writerows(obj)
    elif path.suffix == ".npz":
        np.savez_compressed(buf, **obj)
    elif path.suffix == ".json":
        json.dump(obj, buf, indent=2, default=lambda x: x.tolist())     # numpy numbers, arrays
    else:
        buf.write(obj)
    data, tmp = buf.getvalue(), path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data.encode() if isinstance(data, str) else data)
    os.replace(tmp, path)

def checked(load, path, flag_name):
    """load(path); a missing or corrupt file ends the run with an error naming flag and file."""
    try:
        return load(path)
    except (OSError, ValueError) as e:
        raise SystemExit(f"{flag_name}: {e}" if str(path) in str(e) else f"{flag_name} {path}: {e}")

# -------- §4.2 Aalborg, training and compete mode ------------------------------------------------
def make_envs(cfg, track):
    """The environments a run drives: "train", "select" (a lap each, in the training's mode),
    "alone" and "race" (the final evaluation)."""
    def env(mode, max_steps, max_laps):
        race_field = {"opponent_skills": tuple(cfg.opponents)} if mode == "compete" else {}
        return TorcsEnv(track=track, mode=mode, control_dt=cfg.control_dt, max_steps=max_steps,
                        max_laps=max_laps, reward_kwargs={"kappa": cfg.steer_cost}, **race_field)
    return {"train": env(cfg.mode, cfg.max_episode_steps, cfg.max_episode_laps),
            "select": env(cfg.mode, cfg.eval_max_steps, 1),
            "alone": env("train", cfg.eval_max_steps, cfg.eval_laps),
            "race": env("compete", cfg.race_laps * cfg.eval_max_steps, cfg.race_laps)}

def episode_seed(seed, episode):
    """An episode's reset seed, fixed by the run's seed so that a resumed run repeats exactly;
    the prime 1_000_003 keeps the seeds of neighbouring runs' episodes apart."""
    return (seed * 1_000_003 + episode) % 2**31

def training_start(cfg, track, episode):
    """Training episode k's reset seed and options: a random point and speed (deviation 3), or
    None, the line at rest (--fixed-start, and compete mode's grid)."""
    seed = episode_seed(cfg.seed, episode)
    if cfg.fixed_start or cfg.mode != "train":
        return seed, None
    u = np.random.default_rng(seed).uniform(size=2)
    return seed, {"start_s": u[0] * track.length, "start_speed_kmh": u[1] * cfg.start_kmh}

# -------- §4.2 An episode: exploring or greedy ---------------------------------------------------
RECORDED = ("pose", "speedX", "trackPos", "distFromStart", "lap", "racePos",
            "opponent_poses", "race_distances", "collisions")     # the last 3 in compete mode

def run_episode(env, agent, seed, options=None, updates_per_step=0, max_steps=None):
    """One episode; with updates_per_step > 0 §4.2's training, exploring (the behaviour policy
    beta) and updating after every step, else the greedy mu(s). Its metrics and recording."""
    obs, info = env.reset(seed=seed, options=options)
    rec = {k: [] for k in ("action",) + RECORDED}
    ret, losses = 0.0, []
    while max_steps is None or len(rec["action"]) < max_steps:
        action = agent.act(obs, explore=updates_per_step > 0)      # training explores
        next_obs, r, terminated, truncated, info = env.step(action)
        if updates_per_step:
            # PITFALL: store `terminated`, never `terminated or truncated`. A step or lap limit
            # is no terminal state: the TD target must still bootstrap from next_obs there.
            agent.buffer.add(obs, action, r, next_obs, terminated)
            if len(agent.buffer) >= agent.config.batch_size:
                for _ in range(updates_per_step):                   # deviation 4: 3, not 1
                    losses.append(agent.update(agent.buffer.sample(agent.config.batch_size)))
        obs, ret = next_obs, ret + r
        rec["action"].append(action)
        for k in RECORDED:
            if k in info:
                rec[k].append(info[k])
        if terminated or truncated:
            break
    rec = {k: np.asarray(v) for k, v in rec.items() if v}
    steps = len(rec["action"])
    # "step_budget": the run's total_steps, not the environment, ended the episode
    metrics = {"steps": steps, "total_reward": ret, "mean_step_reward": ret / steps,
               "mean_speed_kmh": rec["speedX"].mean(), "distance_m": info["distRaced"],
               "var_dist_from_center_m2": np.var(rec["trackPos"] * env.unwrapped.track.width / 2),
               "laps": info["lap"], "best_lap_s": min(info["lap_times"], default=None),
               "lap_times_s": info["lap_times"], "end_reason": info.get("end_reason", "step_budget"),
               "collisions": info.get("collisions", 0), "mode": env.unwrapped.mode}
    if updates_per_step:
        for k in ("critic_loss", "actor_loss", "q_mean"):
            metrics[k] = np.mean([m[k] for m in losses]) if losses else np.nan
    return metrics, rec

# -------- Choosing the best actor, on drives of its own (deviation 11) ---------------------------
def select_best(agent, env, cfg, run_dir, state):
    """A greedy lap in env from each of cfg.select_starts at rest; the best actor so far, by
    laps, then fewer collisions, then less time if all lapped, else more distance, is
    actor_best.pt: chosen on drives the final evaluation never uses. Their evals.csv rows."""
    track = env.unwrapped.track
    starts = [f * track.length for f in cfg.select_starts]
    drives = [run_episode(env, agent, episode_seed(cfg.seed, SELECT_EPISODE), {"start_s": s})[0]
              for s in starts]
    laps, collisions = sum(d["laps"] for d in drives), sum(d["collisions"] for d in drives)
    faster = -cfg.control_dt * sum(d["steps"] for d in drives)     # compared as lists: in order
    score = [laps, -collisions, faster if laps == len(drives) else sum(d["distance_m"]
                                                                       for d in drives)]
    best = state["best_score"] is None or score > state["best_score"]
    if best:
        state["best_score"] = score
        agent.save_actor(run_dir / "actor_best.pt")
    metres = [round(d["distance_m"]) for d in drives]
    print(f"  selection drives: {laps}/{len(drives)} laps, m: {metres}"
          + f", {collisions} collisions" * (collisions > 0) + "  (new best)" * best)
    return [{**d, "episode": state["episode"], "env_steps": state["env_steps"], "start_m": s,
             "time_s": d["steps"] * cfg.control_dt, "new_best": int(best)}
            for s, d in zip(starts, drives)]

# -------- §4.2 The evaluation: alone, then the race from 5th -------------------------------------
def held_passes(ahead, hold_steps):
    """(step, car) where ahead[:, car] turns True and stays so for hold_steps more steps (or to
    the end of the race): a swap back and forth is no overtake."""
    passes = []
    for t in range(1, len(ahead)):
        for car in np.flatnonzero(ahead[t] & ~ahead[t - 1]):
            if ahead[t:t + hold_steps + 1, car].all():
                passes.append((t, int(car)))
    return passes

def race_report(m, rec, cfg, skills):
    """Adds to a race's metrics m: positions, the overtakes that held, places gained (and the
    overtakes' (step, opponent) to its recording)."""
    d, pos, lap = rec["race_distances"], rec["racePos"], rec["lap"]   # d: ours first
    passes = held_passes(d[:, :1] > d[:, 1:], round(cfg.overtake_hold_s / cfg.control_dt))
    rec["overtakes"] = np.array(passes, int).reshape(-1, 2)           # (step, opponent)
    rec["opponent_skills"] = np.array(skills)                          # in that order
    # our place at the first step with k laps done
    after_lap = [int(pos[np.argmax(lap >= k)]) for k in range(1, lap.max() + 1)]
    m.update(start_position=int(pos[0]), final_position=int(pos[-1]),
             position_after_lap=after_lap, overtakes=len(passes), overtake_steps=passes,
             places_gained=int(pos[0] - pos[-1]),
             ahead_at_start=[k for k, dk in zip(skills, d[0, 1:]) if dk > d[0, 0]])

def evaluate(cfg, agent, envs, run_dir, label, race=True):
    """Greedy from the line at rest: alone for eval_laps (envs["alone"]), then the race from
    5th (envs["race"]). Writes summary.json, summary.txt and eval_alone.npz, eval_race.npz."""
    summary, rec = {"policy": label, "track": envs["alone"].unwrapped.track.name}, {}
    summary["alone"], rec["alone"] = run_episode(envs["alone"], agent,
                                                 episode_seed(cfg.seed, ALONE_EPISODE))
    if race:
        summary["race"], rec["race"] = run_episode(envs["race"], agent,
                                                   episode_seed(cfg.seed, RACE_EPISODE))
        race_report(summary["race"], rec["race"], cfg, envs["race"].unwrapped.opponent_skills)
    text = f"Evaluation of the {label} on {summary['track']}\n"
    for k, drive in rec.items():
        save(run_dir / f"eval_{k}.npz", drive)
        m = summary[k]
        text += (f"  {k}: {m['laps']} laps {[round(float(t), 1) for t in m['lap_times_s']]} s, "
                 f"{m['distance_m']:.0f} m, {m['mean_speed_kmh']:.1f} km/h, var dist from "
                 f"centre {m['var_dist_from_center_m2']:.2f} m^2, ended {m['end_reason']}\n")
    if race:
        r = summary["race"]
        text += (f"  race from P{r['start_position']} (behind {', '.join(r['ahead_at_start'])}): "
                 f"positions {r['position_after_lap']} after each lap, final P"
                 f"{r['final_position']} ({r['places_gained']:+d}), {r['overtakes']} overtakes "
                 f"held {cfg.overtake_hold_s:g} s, {r['collisions']} collisions\n")
    save(run_dir / "summary.json", summary)
    save(run_dir / "summary.txt", text)
    print(text, end="")
    return summary

# -------- §4.2 The training loop (its progress, Ctrl-C and resume are ours) ----------------------
def run_done(cfg, episode, env_steps):
    return (episode >= cfg.episodes and env_steps >= cfg.min_steps) or env_steps >= cfg.total_steps

def time_left(cfg, rows, recent=10):
    """(s left, steps/s): the episodes left at the recent ones' mean length (10-50 times the
    first ones' once they lap), at least the step floor, at most the budget left."""
    first = rows[-recent - 1] if len(rows) > recent else {"episode": 0, "env_steps": 0, "wall_s": 0}
    (e0, s0, w0), (e1, s1, w1) = [[float(r[k]) for k in ("episode", "env_steps", "wall_s")]
                                  for r in (first, rows[-1])]
    steps_left = max((cfg.episodes - e1) * (s1 - s0) / (e1 - e0), cfg.min_steps - s1, 0)
    sps = (s1 - s0) / max(w1 - w0, 1e-9)
    return min(steps_left, cfg.total_steps - s1) / sps, sps

def progress_line(cfg, rows):
    r, (left, sps) = rows[-1], time_left(cfg, rows)
    hms = [time.strftime("%H:%M:%S", time.gmtime(t)) for t in (r["wall_s"], left)]
    return (f"ep {r['episode']:4d}/{cfg.episodes}{'+' if r['episode'] > cfg.episodes else ' '}| "
            f"steps {r['steps']:4d} ({r['env_steps']} in all) | return {r['total_reward']:6.0f} | "
            f"{r['distance_m']:5.0f} m | {r['mean_speed_kmh']:5.1f} km/h | laps {r['laps']} | "
            f"eps {r['epsilon']:.2f} | {r['end_reason']:<11} | {sps:4.0f} steps/s | "
            f"{hms[0]} elapsed, ~{hms[1]} left")

def train(cfg, run_dir, agent, envs, start=training_start, resume=False, command="train.py"):
    """§4.2's training of agent in envs["train"], episode k started by start(cfg, track, k),
    with the selection drives and checkpoints, then evaluate(). resume: run_dir's state."""
    track = envs["train"].unwrapped.track
    if resume:
        state = json.loads((run_dir / "trainer_state.json").read_text())
        # Rows written after the last checkpoint go: those episodes are driven again, exactly.
        rows, evals = [list(csv.DictReader((run_dir / f).read_text().splitlines()))[:state[n]]
                       for f, n in (("episodes.csv", "episode"), ("evals.csv", "eval_rows"))]
    else:
        state = {"episode": 0, "env_steps": 0, "wall_s": 0.0, "best_score": None, "eval_rows": 0}
        rows, evals = [], []
    print(f"run folder: {run_dir}" + f", resuming after episode {state['episode']}" * resume)
    stop, t0 = [], time.perf_counter() - state["wall_s"]

    def on_stop(signum, frame):          # Ctrl-C or kill (SIGTERM); the next one stops at once
        stop.append(signum)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        name = "Ctrl-C" if signum == signal.SIGINT else signal.Signals(signum).name
        print(f"\n{name}: finishing the episode, then a checkpoint (again: stop now)", flush=True)
    old_handlers = {sig: signal.signal(sig, on_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        while not run_done(cfg, state["episode"], state["env_steps"]) and not stop:
            ep = state["episode"] + 1
            seed, options = start(cfg, track, ep)
            row, _ = run_episode(envs["train"], agent, seed, options, cfg.updates_per_step,
                                 min(cfg.max_episode_steps, cfg.total_steps - state["env_steps"]))
            state.update(episode=ep, env_steps=state["env_steps"] + row["steps"],
                         wall_s=time.perf_counter() - t0)
            rows.append({**row, "episode": ep, "env_steps": state["env_steps"],
                         "wall_s": round(state["wall_s"], 2), "epsilon": agent.epsilon})
            save(run_dir / "episodes.csv", rows, EPISODE_COLUMNS)
            print(progress_line(cfg, rows), flush=True)
            done = run_done(cfg, ep, state["env_steps"])
            if ep % cfg.eval_every == 0 or done:
                evals += select_best(agent, envs["select"], cfg, run_dir, state)
                state["eval_rows"] = len(evals)
                save(run_dir / "evals.csv", evals, EVAL_COLUMNS)
            if ep % cfg.checkpoint_every == 0 or done or stop:
                agent.save_actor(run_dir / "actor_last.pt")
                agent.save(run_dir / "checkpoint.pt")
                save(run_dir / "trainer_state.json", state)
    except KeyboardInterrupt:
        raise SystemExit(f"stopped; continue from the last checkpoint (if any) with: python "
                         f"{command} --resume {run_dir}")
    finally:
        for sig, handler in old_handlers.items():
            signal.signal(sig, handler)
    if stop:
        print(f"stopped after episode {state['episode']}; continue with: python {command} "
              f"--resume {run_dir}")
        return None
    agent.restore(run_dir / "actor_best.pt", agent.ACTOR_FILE)
    try:
        return evaluate(cfg, agent, envs, run_dir, "best actor")
    except KeyboardInterrupt:       # the training is saved: only the evaluation is lost
        raise SystemExit(f"stopped; python {command} --resume {run_dir} evaluates again")

# -------- Command line ---------------------------------------------------------------------------
def parse_args(argv, config=TrainConfig, description=__doc__):
    """The flags given, as a dict: a flag not given is absent (--resume and --episodes tell).
    Each field of config is a flag, --its-name; --ddpg FIELD=VALUE sets a DDPGConfig field."""
    p = argparse.ArgumentParser(description=description.split("\n\n")[0],
                                argument_default=argparse.SUPPRESS,
                                epilog=f"Each setting's reason: {config.__name__} in its file.")
    defaults = dataclasses.asdict(config())
    for f in dataclasses.fields(config):
        if f.type is dict:
            continue
        d = defaults[f.name]
        kind = {"action": "store_true"} if f.type is bool else {"type": f.type}
        if f.type is tuple:         # a,b,c: each of the type of the default's
            kind = {"type": lambda s, t=type(d[0]): tuple(map(t, s.split(",")))}
        shown = ",".join(map(str, d)) if f.type is tuple else d
        p.add_argument("--" + f.name.replace("_", "-"), **kind, help=f"default: {shown}")
    p.add_argument("--ddpg", action="append", metavar="FIELD=VALUE", help="set a ddpg."
                   f"DDPGConfig field, e.g. tau=0.005 (here: {defaults['ddpg']})")
    p.add_argument("--run-dir", type=Path, help="run folder (default runs/<track>-s<seed>-<time>)")
    p.add_argument("--resume", type=Path, metavar="RUN_DIR", help="continue this run exactly")
    p.add_argument("--eval", type=Path, metavar="ACTOR.pt", help="only evaluate this actor")
    p.add_argument("--eval-episodes", type=int, help="with --eval: race N grids, seeds K..K+N-1")
    a = vars(p.parse_args(argv))
    if "resume" in a and set(a) - set(BUDGETS) - {"resume", "threads"}:
        p.error("--resume continues a run as configured: only --threads and the budgets may "
                "change")
    if a.get("eval_episodes", 1) < 1 or ("eval_episodes" in a and "eval" not in a):
        p.error("--eval-episodes needs --eval ACTOR.pt and a number of at least 1")
    if "episodes" in a:
        a.setdefault("min_steps", 0)              # an explicit --episodes N means N episodes
    if "ddpg" in a:
        try:
            pairs = dict(kv.split("=", 1) for kv in a["ddpg"])
            if {"seed", "device"} & set(pairs):
                raise ValueError("seed and device are train.py's own --seed and --device")
            # VALUE is JSON, except for the fields that hold words (noise=gaussian)
            a["ddpg"] = {**defaults["ddpg"], **{
                k: v if isinstance(getattr(DDPGConfig(), k, 0), str) else json.loads(v)
                for k, v in pairs.items()}}
            DDPGConfig(**a["ddpg"])
        except (TypeError, ValueError) as e:
            p.error(f"--ddpg: {e} (expected FIELD=VALUE, FIELD one of "
                    f"{', '.join(f.name for f in dataclasses.fields(DDPGConfig))})")
    try:
        config(**{k: v for k, v in a.items() if k in defaults})
    except ValueError as e:
        p.error(str(e))
    return a

def load_config(resume, given, config=TrainConfig):
    """The run's config: resume's config.json with the budgets given, or the flags given."""
    needs = ("config.json", "trainer_state.json", "checkpoint.pt", "episodes.csv", "evals.csv")
    if resume and (missing := [f for f in needs if not (resume / f).is_file()]):
        raise SystemExit(f"--resume {resume}: no {', '.join(missing)}; not a run folder")
    try:
        run = json.loads((resume / "config.json").read_text()) if resume else {}
        return dataclasses.replace(config(**run), **given)
    except (TypeError, ValueError) as e:
        raise SystemExit(f"--resume {resume}: config.json is not a {config.__name__} ({e})")

def new_run_dir(cfg, run_dir):
    run_dir = run_dir or RUNS / f"{Path(cfg.track).stem}-s{cfg.seed}-{time.strftime('%m%d-%H%M%S')}"
    if (run_dir / "episodes.csv").exists():
        raise SystemExit(f"--run-dir {run_dir} already holds a run: continue it with --resume "
                         f"{run_dir}, or choose another folder")
    run_dir.mkdir(parents=True, exist_ok=True)
    save(run_dir / "config.json", dataclasses.asdict(cfg))
    return run_dir

def evaluate_actor(cfg, agent, envs, actor, run_dir, n_eval):
    """--eval: the actor's drives on grids cfg.seed, ..., + n_eval - 1 (several: a folder each)."""
    for i in range(n_eval):
        c = dataclasses.replace(cfg, seed=cfg.seed + i)
        out = run_dir / f"eval{i}" if n_eval > 1 else run_dir
        out.mkdir(parents=True, exist_ok=True)
        save(out / "config.json", dataclasses.asdict(c))
        evaluate(c, agent, envs, out, str(actor), cfg.mode == "compete")

def main(argv=None):
    a = parse_args(sys.argv[1:] if argv is None else argv)
    resume, run_dir = a.pop("resume", None), a.pop("run_dir", None)
    actor, n_eval = a.pop("eval", None), a.pop("eval_episodes", 1)
    cfg = load_config(resume, a)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    track = checked(load_track, cfg.track, "--track")    # before any folder is made
    envs = make_envs(cfg, track)
    obs_dim = envs["train"].observation_space.shape[0]
    if actor:
        agent = checked(DDPG.load_actor, actor, "--eval")
        if agent.obs_dim != obs_dim:
            raise SystemExit(f"--eval {actor}: an actor of {agent.obs_dim} observations; "
                             f"train.py's environment gives {obs_dim}")
        run_dir = run_dir or RUNS / f"eval-{actor.stem}-{cfg.mode}-s{cfg.seed}"
        return evaluate_actor(cfg, agent, envs, actor, run_dir, n_eval)
    if resume:
        agent = checked(DDPG.load, resume / "checkpoint.pt", "--resume")
        save(resume / "config.json", dataclasses.asdict(cfg))
        return train(cfg, resume, agent, envs, resume=True)
    agent = DDPG(obs_dim, envs["train"].action_space, seed=cfg.seed, device=cfg.device,
                 **cfg.ddpg)
    return train(cfg, new_run_dir(cfg, run_dir), agent, envs)

if __name__ == "__main__":
    main()
