"""The experiment of §4.1-4.2: DDPG learns to drive Aalborg alone, then races 9 cars from 5th.

    python train.py                      # §4.2: 200 episodes (on until 20000 steps), the race
    python train.py --episodes 20        # exactly 20 episodes;  --resume RUN_DIR continues one
    python train.py --eval results/actor_aalborg.pt --mode compete   # evaluate only
    python train.py --traffic            # beyond the paper: the actor among cars, seeing them

§4.1's hyperparameters are ddpg.DDPGConfig's defaults. §4.2: about 200 episodes alone, each
ending off the track or facing backwards (ours also after a lap or 2500 steps), then a race
from 5th against 9 computer-driven cars. The best actor is chosen on drives the final
evaluation does not use: greedy laps from three points round the track, at rest; the final
evaluation starts on the line, two laps alone, then the race. A run folder holds config.json,
episodes.csv, evals.csv (the selection drives), checkpoint.pt and trainer_state.json (for
--resume), actor_best.pt, actor_last.pt and, at the end, summary.json, summary.txt and the
drives plot.py draws, eval_alone.npz and eval_race.npz.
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
from torcs_env import OPPONENT_NONE, OPPONENT_SECTORS, SKILL_NAMES, Track, TorcsEnv

RUNS = Path("runs")
# §4.2's field. The paper's car "easily" overtook its 9 TORCS robots and led after one or two
# laps, so they were slower than it: the three slowest skill levels stand in for them.
PAPER_FIELD = ("amateur",) * 3 + ("rookie",) * 3 + ("novice",) * 3
TRAFFIC_MIN_STEPS = 60_000      # --traffic --learn all's step floor (README, "racing in traffic")
NEAR_M = 50.0                   # m: --traffic's networks read a car this far off as none
# --traffic's recipe, --learn sectors (README, "Beyond the paper: racing in traffic"): from the
# paper-faithful actor, its steering blind to the cars; the critic learns alone first, since
# an untrained Q would steer mu anywhere; exploration narrow, about the actions of an actor
# that already drives; and a step 10x smaller, as each sector's weight moves by about it at
# every update (Adam), and on the grid many sectors read a car within NEAR_M at once.
PAPER_ACTOR = "results/actor_aalborg.pt"
SECTORS_STEPS = 40_000
SECTORS_DDPG = {"blind_steer": True, "critic_warmup_updates": 15_000, "noise": "gaussian",
                "gaussian_sigma": 0.1, "stochastic_brake": False,
                "epsilon_decay_steps": 30_000, "actor_lr": 1e-5}

# -------- §4.1 Configuration ---------------------------------------------------------------------
def flag(default, help, low=None):
    """A field that is also a flag, --its-name; help shows defaults as {name}; low: least value."""
    return field(default=default, metadata={"help": help, "low": low})

@dataclass
class TrainConfig:
    """Every setting of a run, written to config.json so that the run can be repeated."""
    track: str = flag("aalborg", "'aalborg' (default) or a TORCS track XML file")
    mode: str = flag("train", "train (default): alone, as §4.2; compete: in the race field "
                     "(with --eval: the race)")
    seed: int = flag(0, "seeds everything (default {seed})")
    episodes: int = flag(200, "training episodes, §4.2's 'about 200' (default: {episodes}, "
                         "and on until {min_steps} steps; an explicit N runs N episodes)", 1)
    # 200 short early episodes hold too little experience to learn a lap: hence a step floor.
    min_steps: int = flag(20_000, "on past --episodes until this many steps (default: "
                          f"{{min_steps}}, --traffic {SECTORS_STEPS}, with --learn all "
                          f"{TRAFFIC_MIN_STEPS}; 0 with --episodes)", 0)
    total_steps: int = flag(60_000, "the run's step budget (default {total_steps}, --traffic "
                            f"{SECTORS_STEPS})", 1)
    # Bounds on an episode, where §4.2 allows 60000 iterations (hours at 0.2 s a step).
    max_episode_steps: int = flag(2_500, "default {max_episode_steps}, and one lap", 1)
    max_episode_laps: int = 1
    # A random start shows every corner at every speed from the first episodes, not only the
    # hairpin 190 m after the line, where nearly every early episode ends.
    fixed_start: bool = flag(False, "start each episode on the line at rest, as TORCS does")
    start_kmh: float = flag(100.0, "random starts' top speed (default {start_kmh}; 0: rest)")
    # Beyond the paper (reward.py): eq. 10 charges nothing for a correction, and quick reversals
    # at speed slide real TORCS's car where ours holds its line (README, "Against real TORCS").
    steer_cost: float = flag(0.2, "kappa of reward.py's -kappa Vx |steer| (default {steer_cost}; "
                             "0: eq. 10 alone, the paper's)", 0)
    # Beyond the paper (README, deviation 15): episodes among 9 scripted cars of random
    # skills, from a random grid place at a random point (a rolling start), seeing them (the
    # observation's 36 opponents sectors), with a cost of contact; chosen on races. Its
    # recipe (--learn sectors) is SECTORS_DDPG's and these flags' --traffic defaults.
    traffic: bool = flag(False, "train among cars, seeing them, with --contact-cost")
    # From random weights (--learn all), alone episodes keep plain driving in the replay
    # buffer while traffic is still too hard to lap in (README, deviation 15).
    traffic_share: float = flag(0.5, "with --traffic: the share of training episodes among "
                                "the cars, the rest alone (default 1; --learn all: "
                                "{traffic_share})")
    # Races start at rest on the grid, where a rolling start at a random speed rarely is.
    standing_share: float = 0.5     # with --traffic: the share of traffic episodes from rest
    # Leaving the track ends an episode, and DDPG learns to stay on it: so does contact.
    contact_ends: bool = True       # with --traffic: our first contact ends a training episode
    contact_cost: float = flag(0.1, "with --traffic: eta of reward.py's -eta damage (default "
                               "{contact_cost})", 0)
    headway_cost: float = flag(1.0, "with --traffic: zeta of reward.py's cost of closing in on "
                               "the car ahead (default {headway_cost})", 0)
    init_actor: str = flag("", "start the actor from this actor file, the values it never saw "
                           f"weighted 0 (--traffic: {PAPER_ACTOR}; --learn all: none)")
    # Alone the sectors read closeness 0, so an actor of which only their weights learn drives
    # alone exactly as the one it started from, lap time included (README, deviation 15).
    learn: str = flag("all", "what of the actor learns: all (default), or sectors (--traffic's "
                      "default): only the first layer's weights of the 36 opponents sectors")
    updates_per_step: int = flag(3, "DDPG updates per step (default 3; the reference: 1)", 1)
    control_dt: float = flag(0.2, "s per action (default {control_dt}; TORCS robots: 0.02)")
    eval_every: int = 2             # episodes between the drives that choose actor_best.pt
                                    # (--traffic: 10, its drives simulate 10 cars),
    select_starts: tuple = (1 / 6, 1 / 2, 5 / 6)  # from these points (fractions of a lap)
    eval_laps: int = 2              # the final evaluation: alone from the line at rest,
    race_laps: int = 3              # then the race (the paper reports its first 1-2 laps)
    eval_max_steps: int = flag(2_500, "bound on a greedy drive (default 2500; a race: x3)", 1)
    overtake_hold_s: float = 3.0    # an overtake counts once ours has stayed ahead this long
    checkpoint_every: int = 10      # episodes between checkpoints (also when stopped, at the end)
    # One thread: torch's default, one per core, spins while it waits, so two runs on two
    # cores slow each other about tenfold; with one thread each, they barely notice (README).
    threads: int = flag(1, "torch intra-op threads (default 1; 0: torch's, one per core)", 0)
    device: str = flag("cpu", "torch device (default {device})")
    opponents: tuple = flag(PAPER_FIELD, "the race field: 4 to 39 of " + ", ".join(SKILL_NAMES)
                            + " (default: 3 amateur, 3 rookie, 3 novice)")
    # Overrides of ddpg.DDPGConfig (§4.1's values); why these two: README, deviation 5.
    ddpg: dict = field(default_factory=lambda: {"epsilon_decay_steps": 10_000,
                                                "stochastic_brake": True})

EPISODE_COLUMNS = ["episode", "steps", "total_reward", "mean_step_reward", "mean_speed_kmh",
                   "distance_m", "var_dist_from_center_m2", "laps", "best_lap_s", "end_reason",
                   "env_steps", "wall_s", "epsilon", "critic_loss", "actor_loss", "q_mean",
                   "mode", "collisions"]
EVAL_COLUMNS = ["episode", "env_steps", "start_m", "laps", "distance_m", "time_s", "best_lap_s",
                "mean_speed_kmh", "end_reason", "new_best"]
BUDGETS = ("episodes", "min_steps", "total_steps", "max_episode_steps", "eval_max_steps")

# -------- Files ----------------------------------------------------------------------------------
def save(path, obj, columns=None):
    """Writes obj (.csv: rows of these columns; .json; .npz: arrays; .txt) through a temporary
    file and os.replace, so that a crash or Ctrl-C never leaves half a file."""
    buf = io.BytesIO() if path.suffix == ".npz" else io.StringIO()
    if path.suffix == ".csv":
        writer = csv.DictWriter(buf, columns, extrasaction="ignore", lineterminator="\n")
        writer.writeheader(), writer.writerows(obj)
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
    """load(path) (a checkpoint, an actor, a track); a missing or corrupt file ends the run with
    an error that names the flag and the file."""
    try:
        return load(path)
    except (OSError, ValueError) as e:
        raise SystemExit(f"{flag_name}: {e}" if str(path) in str(e) else f"{flag_name} {path}: {e}")

# -------- §4.2 Aalborg, training and compete mode ------------------------------------------------
def load_track(spec, source="--track"):
    return Track.aalborg() if spec == "aalborg" else checked(Track.from_torcs_xml, spec, source)

def make_env(cfg, track, mode, max_steps, max_laps, training=False):
    race = {"n_opponents": len(cfg.opponents), "opponent_skills": tuple(cfg.opponents),
            "end_on_contact": cfg.traffic and cfg.contact_ends and training}
    costs = {"kappa": cfg.steer_cost, "eta": cfg.contact_cost * cfg.traffic,
             "zeta": cfg.headway_cost * cfg.traffic}
    return TorcsEnv(track=track, mode=mode, control_dt=cfg.control_dt, max_steps=max_steps,
                    max_laps=max_laps, reward_kwargs=costs, observe_opponents=cfg.traffic,
                    **(race if mode == "compete" else {}))

def episode_seed(seed, episode):
    """An episode's reset seed, fixed by the run's seed so that a resumed run repeats exactly."""
    return (seed * 1_000_003 + episode) % 2**31

def training_start(cfg, track, episode):
    """Training episode k's reset seed and options: the random start (see TrainConfig); in
    traffic also our grid place and the field's skills, which an episode driven alone lacks."""
    seed = episode_seed(cfg.seed, episode)
    rng = np.random.default_rng(seed)
    u = rng.uniform(size=2)
    if cfg.fixed_start or (cfg.mode != "train" and not cfg.traffic):
        return seed, None
    start = {"start_s": u[0] * track.length, "start_speed_kmh": u[1] * cfg.start_kmh}
    if cfg.traffic and rng.uniform() < cfg.traffic_share:
        n = len(cfg.opponents)
        start.update(start_position=int(rng.integers(1, n + 2)),
                     opponent_skills=tuple(rng.choice(SKILL_NAMES, n).tolist()))
        if rng.uniform() < cfg.standing_share:
            start["start_speed_kmh"] = 0.0
    return seed, start

# -------- §4.2 An episode: exploring or greedy ---------------------------------------------------
def run_episode(env, agent, seed, options=None, updates_per_step=0, max_steps=None):
    """One episode; with updates_per_step > 0 §4.2's training, exploring (the behaviour policy
    beta) and updating after every step, else the greedy mu(s). Its metrics and recording."""
    obs, info = env.reset(seed=seed, options=options)
    rec = {k: [] for k in ("action", "pose", "speedX", "trackPos", "distFromStart", "lap",
                           "racePos", "opponent_poses", "race_distances",    # the last 3: races
                           "collisions")}
    ret, losses = 0.0, []
    while len(rec["action"]) != max_steps:
        action = agent.act(obs, explore=updates_per_step > 0)
        next_obs, r, terminated, truncated, info = env.step(action)
        if updates_per_step:
            # PITFALL: store `terminated`, never `terminated or truncated`. A step or lap limit
            # is no terminal state: the TD target must still bootstrap from next_obs there.
            agent.buffer.add(obs, action, r, next_obs, terminated)
            if len(agent.buffer) >= agent.config.batch_size:
                losses += [agent.update(agent.buffer.sample(agent.config.batch_size))
                           for _ in range(updates_per_step)]
        obs, ret = next_obs, ret + r
        info["action"] = action
        for k in rec.keys() & info.keys():
            rec[k].append(info[k])
        if terminated or truncated:
            break
    rec = {k: np.asarray(v) for k, v in rec.items() if v}
    steps = len(rec["action"])
    return {"steps": steps, "total_reward": ret, "mean_step_reward": ret / steps,
            "mean_speed_kmh": rec["speedX"].mean(), "distance_m": info["distRaced"],
            "var_dist_from_center_m2": np.var(rec["trackPos"] * env.track.width / 2),
            "laps": info["lap"], "best_lap_s": min(info["lap_times"], default=None),
            "lap_times_s": info["lap_times"], "end_reason": info.get("end_reason", "step_budget"),
            "collisions": info.get("collisions", 0), "mode": env.mode,
            **{k: np.mean([m[k] for m in losses]) if losses else np.nan
               for k in ("critic_loss", "actor_loss", "q_mean") if updates_per_step}}, rec

# -------- Choosing the best actor, on drives of its own ------------------------------------------
def select_best(agent, track, cfg, run_dir, state):
    """A greedy lap from each of cfg.select_starts at rest (with --traffic: 5th of the field,
    its grid there), scored by laps, then fewer collisions, then (all lapped) less time, else
    more distance; the best actor so far is actor_best.pt. Their evals.csv rows."""
    env = make_env(cfg, track, "compete" if cfg.traffic else "train", cfg.eval_max_steps, 1)
    starts = [f * track.length for f in cfg.select_starts]
    drives = [run_episode(env, agent, episode_seed(cfg.seed, -3), {"start_s": s})[0]
              for s in starts]
    laps = sum(d["laps"] for d in drives)
    score = [laps, -sum(d["collisions"] for d in drives),
             -cfg.control_dt * sum(d["steps"] for d in drives) if laps == len(drives)
             else sum(d["distance_m"] for d in drives)]
    best = state["best_score"] is None or score > state["best_score"]
    if best:
        state["best_score"] = score
        agent.save_actor(run_dir / "actor_best.pt")
    print(f"  selection drives: {laps}/{len(drives)} laps, m: "
          f"{[round(d['distance_m']) for d in drives]}" + f", {-score[1]} collisions" * cfg.traffic
          + "  (new best)" * best)
    return [{**d, "episode": state["episode"], "env_steps": state["env_steps"], "start_m": s,
             "time_s": d["steps"] * cfg.control_dt, "new_best": int(best)}
            for s, d in zip(starts, drives)]

# -------- §4.2 The evaluation: alone, then the race from 5th -------------------------------------
def held_passes(ahead, hold_steps):
    """(step, car) where ahead[:, car] turns True and stays so for hold_steps more steps (or to
    the end): a swap back and forth is no overtake."""
    turns = np.argwhere(~ahead[:-1] & ahead[1:]) + [1, 0]
    return [(int(t), int(j)) for t, j in turns if ahead[t:t + hold_steps + 1, j].all()]

def race_report(m, rec, cfg, skills):
    """Adds to a race's metrics m: positions, the overtakes that held, places gained (and the
    overtakes' (step, opponent) to its recording)."""
    d, pos, lap = rec["race_distances"], rec["racePos"], rec["lap"]   # d: ours first
    passes = held_passes(d[:, :1] > d[:, 1:], round(cfg.overtake_hold_s / cfg.control_dt))
    rec["overtakes"] = np.array(passes, int).reshape(-1, 2)           # (step, opponent)
    rec["opponent_skills"] = np.array(skills)                          # in that order
    m.update(start_position=int(pos[0]), final_position=int(pos[-1]),
             position_after_lap=[int(pos[np.argmax(lap >= k)]) for k in range(1, lap.max() + 1)],
             overtakes=len(passes), overtake_steps=passes, places_gained=int(pos[0] - pos[-1]),
             ahead_at_start=[k for k, dk in zip(skills, d[0, 1:]) if dk > d[0, 0]])

def evaluate(cfg, track, agent, run_dir, label, race=True):
    """Greedy from the line at rest: alone for eval_laps, then the race from 5th. Writes
    summary.json, summary.txt and the recorded drives, eval_alone.npz and eval_race.npz."""
    env = make_env(cfg, track, "train", cfg.eval_max_steps, cfg.eval_laps)
    summary, rec = {"policy": label, "track": track.name}, {}
    summary["alone"], rec["alone"] = run_episode(env, agent, episode_seed(cfg.seed, -1))
    if race:
        env = make_env(cfg, track, "compete", cfg.race_laps * cfg.eval_max_steps, cfg.race_laps)
        summary["race"], rec["race"] = run_episode(env, agent, episode_seed(cfg.seed, -2))
        race_report(summary["race"], rec["race"], cfg, env.opponent_skills)
    text = f"Evaluation of the {label} on {track.name}\n"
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

# -------- §4.2 The training loop: progress, Ctrl-C, resume ---------------------------------------
def start_actor_from(agent, path):
    """Agent's actor mu and its target mu' set to a saved actor's weights; the inputs that actor
    did not have (the 36 opponents sectors after its 29) weighted 0, so it drives as it did."""
    saved = checked(DDPG.load_actor, path, "--init-actor")
    weights, wanted = saved.actor.state_dict(), agent.actor.state_dict()
    first = weights["net.0.weight"]
    weights["net.0.weight"] = torch.cat(
        (first, first.new_zeros(first.shape[0], max(agent.obs_dim - saved.obs_dim, 0))), dim=1)
    def shapes(state):
        return [tuple(w.shape) for w in state.values()]
    if shapes(weights) != shapes(wanted):
        raise SystemExit(f"--init-actor {path}: its actor ({saved.obs_dim} observations, layers "
                         f"{shapes(saved.actor.state_dict())}) cannot start one of "
                         f"{agent.obs_dim} observations, layers {shapes(wanted)}")
    for mu in (agent.actor, agent.actor_target):
        mu.load_state_dict(weights)

def learn_sectors_only(agent):
    """Freezes mu but for the first layer's weights of the inputs read as closeness (the 36
    sectors): Adam gets no gradient for the rest, so they stay as the actor it started from."""
    for theta in agent.actor.parameters():
        theta.requires_grad_(False)
    first = agent.actor.net[0].weight.requires_grad_(True)
    first.register_hook(lambda grad: grad * (agent.actor.near_scale > 0))

def run_done(cfg, episode, env_steps):
    return (episode >= cfg.episodes and env_steps >= cfg.min_steps) or env_steps >= cfg.total_steps

def eta(cfg, rows, recent=10):
    """(s left, steps/s): the episodes left at the recent ones' mean length, at least what the
    step floor needs, at most the budget left, at the recent steps/s. (Scaling the time so far
    by the episodes left fails once episodes last a lap: 10-50 times the early ones.)"""
    first = rows[-recent - 1] if len(rows) > recent else {"episode": 0, "env_steps": 0, "wall_s": 0}
    (e0, s0, w0), (e1, s1, w1) = [[float(r[k]) for k in ("episode", "env_steps", "wall_s")]
                                  for r in (first, rows[-1])]
    left = max((cfg.episodes - e1) * (s1 - s0) / (e1 - e0), cfg.min_steps - s1, 0)
    sps = (s1 - s0) / max(w1 - w0, 1e-9)
    return min(left, cfg.total_steps - s1) / sps, sps

def progress_line(cfg, rows):
    r, (left, sps) = rows[-1], eta(cfg, rows)
    hms = [time.strftime("%H:%M:%S", time.gmtime(t)) for t in (r["wall_s"], left)]
    return (f"ep {r['episode']:4d}/{cfg.episodes}{'+' if r['episode'] > cfg.episodes else ' '}| "
            f"steps {r['steps']:4d} ({r['env_steps']} in all) | return {r['total_reward']:6.0f} | "
            f"{r['distance_m']:5.0f} m | {r['mean_speed_kmh']:5.1f} km/h | laps {r['laps']} | "
            f"eps {r['epsilon']:.2f} | {r['end_reason']:<11} | {sps:4.0f} steps/s | "
            f"{hms[0]} elapsed, ~{hms[1]} left")

def train(cfg, run_dir, track, resume=False):
    env = make_env(cfg, track, cfg.mode, cfg.max_episode_steps, cfg.max_episode_laps, True)
    alone = make_env(cfg, track, "train", cfg.max_episode_steps, cfg.max_episode_laps) \
        if cfg.traffic else env
    if resume:
        agent = checked(DDPG.load, run_dir / "checkpoint.pt", "--resume")
        state = json.loads((run_dir / "trainer_state.json").read_text())
        # Rows written after the last checkpoint go: those episodes are driven again, exactly.
        rows, evals = [list(csv.DictReader((run_dir / f).read_text().splitlines()))[:state[n]]
                       for f, n in (("episodes.csv", "episode"), ("evals.csv", "eval_rows"))]
    else:
        obs_dim = env.observation_space.shape[0]
        # In traffic the networks read each sector as a closeness, 0 for a car NEAR_M away or
        # more, or none (ddpg.near_scale_tensor says why).
        near = np.r_[np.zeros(29), np.full(OPPONENT_SECTORS, OPPONENT_NONE / NEAR_M)] \
            if cfg.traffic else None
        agent = DDPG(obs_dim, env.action_space, near_scale=near,
                     seed=cfg.seed, device=cfg.device, **cfg.ddpg)
        if cfg.init_actor:
            start_actor_from(agent, Path(cfg.init_actor))
        state = {"episode": 0, "env_steps": 0, "wall_s": 0.0, "best_score": None, "eval_rows": 0}
        rows, evals = [], []
    if cfg.learn == "sectors":
        learn_sectors_only(agent)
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
            seed, start = training_start(cfg, track, ep)
            driven = alone if cfg.traffic and "opponent_skills" not in start else env
            row, _ = run_episode(driven, agent, seed, start, cfg.updates_per_step,
                                 min(cfg.max_episode_steps, cfg.total_steps - state["env_steps"]))
            state.update(episode=ep, env_steps=state["env_steps"] + row["steps"],
                         wall_s=time.perf_counter() - t0)
            rows.append({**row, "episode": ep, "env_steps": state["env_steps"],
                         "wall_s": round(state["wall_s"], 2), "epsilon": agent.epsilon})
            save(run_dir / "episodes.csv", rows, EPISODE_COLUMNS)
            print(progress_line(cfg, rows), flush=True)
            done = run_done(cfg, ep, state["env_steps"])
            if ep % cfg.eval_every == 0 or done:
                evals += select_best(agent, track, cfg, run_dir, state)
                state["eval_rows"] = len(evals)
                save(run_dir / "evals.csv", evals, EVAL_COLUMNS)
            if ep % cfg.checkpoint_every == 0 or done or stop:
                agent.save_actor(run_dir / "actor_last.pt")
                agent.save(run_dir / "checkpoint.pt")
                save(run_dir / "trainer_state.json", state)
    except KeyboardInterrupt:
        raise SystemExit(f"stopped; continue from the last checkpoint (if any) with: python "
                         f"train.py --resume {run_dir}")
    finally:
        for sig, handler in old_handlers.items():
            signal.signal(sig, handler)
    if not stop:
        best = checked(DDPG.load_actor, run_dir / "actor_best.pt", "--resume")
        try:
            return evaluate(cfg, track, best, run_dir, "best actor")
        except KeyboardInterrupt:       # the training is saved: only the evaluation is lost
            raise SystemExit(f"stopped; python train.py --resume {run_dir} evaluates again")
    print(f"stopped after episode {state['episode']}; continue with: python train.py --resume {run_dir}")

# -------- Command line ---------------------------------------------------------------------------
def parse_args(argv):
    """The flags given, as a dict: a flag not given is absent (--resume and --episodes tell)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                argument_default=argparse.SUPPRESS)
    defaults = dataclasses.asdict(TrainConfig())
    for f in dataclasses.fields(TrainConfig):
        if "help" in f.metadata:
            kind = {bool: {"action": "store_true"}, tuple: {"type": lambda s: tuple(s.split(","))}
                    }.get(f.type, {"type": f.type})
            p.add_argument("--" + f.name.replace("_", "-"), **kind,
                           help=f.metadata["help"].format(**defaults))
    p.add_argument("--ddpg", action="append", metavar="FIELD=VALUE", help="set a ddpg."
                   f"DDPGConfig field, e.g. tau=0.005 (train.py's: {defaults['ddpg']})")
    p.add_argument("--run-dir", type=Path, help="run folder (default runs/<track>-s<seed>-<time>)")
    p.add_argument("--resume", type=Path, metavar="RUN_DIR", help="continue this run exactly")
    p.add_argument("--eval", type=Path, metavar="ACTOR.pt", help="only evaluate this actor")
    p.add_argument("--eval-episodes", type=int, help="with --eval: race N grids, seeds K..K+N-1")
    a = vars(p.parse_args(argv))
    low = {f.name: f.metadata["low"] for f in dataclasses.fields(TrainConfig)
           if f.metadata.get("low") is not None} | {"eval_episodes": 1}
    skills = a.get("opponents", PAPER_FIELD)
    for bad, message in [
            *[(a.get(k, n) < n, f"--{k.replace('_', '-')} must be at least {n}, got {a.get(k)}")
              for k, n in low.items()],
            ("resume" in a and set(a) - set(BUDGETS) - {"resume", "threads"}, "--resume "
             "continues a run as configured: only --threads and the budgets may change"),
            ("eval_episodes" in a and "eval" not in a, "--eval-episodes needs --eval ACTOR.pt"),
            (a.get("mode", "train") not in ("train", "compete"), "--mode: train or compete"),
            (a.get("traffic") and a.get("mode", "compete") != "compete",
             "--traffic trains and races in compete mode"),
            (a.get("traffic") and a.get("fixed_start"), "--traffic starts its episodes at "
             "random points, places and fields: no --fixed-start"),
            ("contact_cost" in a and not a.get("traffic"), "--contact-cost needs --traffic"),
            ("headway_cost" in a and not a.get("traffic"), "--headway-cost needs --traffic"),
            ("traffic_share" in a and not a.get("traffic"), "--traffic-share needs --traffic"),
            (a.get("learn", "all") not in ("all", "sectors"), "--learn: all or sectors"),
            (a.get("learn") == "sectors" and not a.get("traffic"),
             "--learn sectors needs --traffic"),
            ("init_actor" in a and not a["init_actor"] and a.get("learn", "sectors") == "sectors"
             and a.get("traffic"), "--learn sectors needs an --init-actor (default "
             f"{PAPER_ACTOR}); --learn all starts from random weights"),
            (not 0 < a.get("traffic_share", 1) <= 1,
             f"--traffic-share must be in (0, 1], got {a.get('traffic_share')}"),
            (not 4 <= len(skills) <= 39 or set(skills) - set(SKILL_NAMES), f"--opponents: 4 to "
             f"39 names from {', '.join(SKILL_NAMES)} (ours starts 5th), not {','.join(skills)!r}"),
            (not 0 <= a.get("start_kmh", 0) <= 300 or not a.get("control_dt", 1) > 0,
             "--start-kmh must be in [0, 300] and --control-dt positive")]:
        if bad:
            p.error(message)
    if a.get("traffic"):        # its selection drives simulate 10 cars: less often
        a.update(mode="compete", eval_every=10)
        a.setdefault("learn", "sectors")
    if "episodes" in a:
        a.setdefault("min_steps", 0)              # an explicit --episodes N means N episodes
    sectors = a.get("learn") == "sectors"
    if sectors:                 # --traffic's recipe: every episode among cars, shorter
        a.setdefault("init_actor", PAPER_ACTOR)
        a.setdefault("traffic_share", 1.0)
        a.setdefault("min_steps", SECTORS_STEPS)
        a.setdefault("total_steps", SECTORS_STEPS)
    if a.get("traffic"):        # driving among cars takes longer to learn than driving alone
        a.setdefault("min_steps", TRAFFIC_MIN_STEPS)
    base = {**defaults["ddpg"], **(SECTORS_DDPG if sectors else {})}
    if sectors and "ddpg" not in a:
        a["ddpg"] = base
    elif "ddpg" in a:
        try:
            pairs = dict(kv.split("=", 1) for kv in a["ddpg"])
            # VALUE is JSON, except for the fields that hold words (noise=gaussian)
            a["ddpg"] = {**base, **{k: v if isinstance(getattr(DDPGConfig(), k, 0), str)
                                    else json.loads(v) for k, v in pairs.items()}}
            if {"seed", "device"} & set(pairs):
                raise ValueError("seed and device are train.py's own --seed and --device")
            DDPGConfig(**a["ddpg"])
        except (TypeError, ValueError) as e:
            p.error(f"--ddpg: {e} (expected FIELD=VALUE, FIELD one of "
                    f"{', '.join(f.name for f in dataclasses.fields(DDPGConfig))})")
    return a

def main(argv=None):
    a = parse_args(sys.argv[1:] if argv is None else argv)
    resume, run_dir = a.pop("resume", None), a.pop("run_dir", None)
    actor, n_eval = a.pop("eval", None), a.pop("eval_episodes", 1)
    needs = ("config.json", "trainer_state.json", "checkpoint.pt", "episodes.csv", "evals.csv")
    if resume and (missing := [f for f in needs if not (resume / f).is_file()]):
        raise SystemExit(f"--resume {resume}: no {', '.join(missing)}; not a run folder")
    try:
        run = json.loads((resume / "config.json").read_text()) if resume else {}
        cfg = dataclasses.replace(TrainConfig(**run), **a)
    except (TypeError, ValueError) as e:
        raise SystemExit(f"--resume {resume}: config.json is not a train.py config ({e})")
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    track = load_track(cfg.track)               # a bad --track stops before any folder is made
    if actor:
        agent = checked(DDPG.load_actor, actor, "--eval")
        # the observation it was trained on, from its width: the paper's 29, or 65 in traffic
        sees = {29: False, 29 + OPPONENT_SECTORS: True}.get(agent.obs_dim)
        if sees is None or (cfg.traffic and not sees):
            raise SystemExit(f"--eval {actor}: an actor of {agent.obs_dim} observations; "
                             + ("--traffic needs one that sees the 36 opponents sectors (65)"
                                if sees is False else "train.py's see 29 or 65 (--traffic)"))
        cfg = dataclasses.replace(cfg, traffic=sees)
        run_dir = run_dir or RUNS / f"eval-{actor.stem}-{cfg.mode}-s{cfg.seed}"
        for i in range(n_eval):         # grids K..K+n-1, each in a sub-folder if there are several
            c = dataclasses.replace(cfg, seed=cfg.seed + i)
            out = run_dir / f"eval{i}" if n_eval > 1 else run_dir
            out.mkdir(parents=True, exist_ok=True)
            save(out / "config.json", dataclasses.asdict(c))
            evaluate(c, track, agent, out, str(actor), cfg.mode == "compete")
        return None
    if resume:
        save(resume / "config.json", dataclasses.asdict(cfg))
        return train(cfg, resume, track, resume=True)
    run_dir = run_dir or RUNS / f"{Path(cfg.track).stem}-s{cfg.seed}-{time.strftime('%m%d-%H%M%S')}"
    if (run_dir / "episodes.csv").exists():
        raise SystemExit(f"--run-dir {run_dir} already holds a run: continue it with --resume "
                         f"{run_dir}, or choose another folder")
    run_dir.mkdir(parents=True, exist_ok=True)
    save(run_dir / "config.json", dataclasses.asdict(cfg))
    return train(cfg, run_dir, track)

if __name__ == "__main__":
    main()
