"""Against what a user would pick instead: SB3's TD3 and SAC beside our DDPG on Aalborg, and
which of the paper's choices matter (our DDPG with one thing changed at a time).

    python benchmarks/baselines.py                # ddpg, td3, sac; seeds 0 1 2; 20,000 steps
    python benchmarks/baselines.py --ablations    # our DDPG, one change each; seeds 0 1
    python benchmarks/baselines.py --report       # the tables and the figure, training nothing
    python benchmarks/baselines.py --only ddpg --seeds 0 --steps 150 --runs-dir /tmp/bl  # check

Every learner trains on gym.make("TorcsAalborg-v0") with train.py's episodes: its bounds (2500
steps, one lap), its steering cost and its random starts (train.training_start, episode by
episode). Ours is train.py's DDPG with its defaults (3 updates a step); TD3 and SAC are SB3's
documented defaults, TD3 with N(0, 0.1) action noise. SB3 is a benchmark dependency only:

    pip install -r requirements.txt && pip install stable-baselines3==2.9.2

Greedy evaluation: at the first episode end after every 1,000 environment steps, and at the
last step, the policy drives 2 laps from the start line at rest (at most 2500 steps). Each run
is one folder, results/baselines/<learner>-s<seed>/: evals.csv (one row per evaluation, with the
training's wall-clock seconds, evaluations excluded) and state.json, written after each
evaluation with a checkpoint (ours: DDPG.save, buffer included; SB3: model.zip and replay.pkl).
A finished run is skipped, an unfinished one resumes from its last evaluation: ours exactly,
SB3's with its model and buffer but fresh random streams. git keeps the logs, not the
checkpoints (.gitignore): an unfinished run whose checkpoint is gone starts again. One training
runs at a time, on one thread.
An ablation stops once its greedy policy has lapped in 5 evaluations in a row, or at 20,000;
the ablations' table compares it with section 1's ddpg runs cut where that rule stops them.
"""
import argparse
import csv
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import train  # noqa: E402
from ddpg import DDPG  # noqa: E402

STEPS, EVAL_EVERY, LAPPED_IN_A_ROW = 20_000, 1_000, 5
LEARNERS = ("ddpg", "td3", "sac")
# --ablations: one change to our DDPG's defaults each (TrainConfig fields; DDPGConfig's in "ddpg")
ABLATIONS = {"tau 0.005": {"ddpg": {"tau": 0.005}},
             "batch 256": {"ddpg": {"batch_size": 256}},
             "Gaussian noise": {"ddpg": {"noise": "gaussian"}},
             "1 update a step": {"updates_per_step": 1},
             "line start": {"fixed_start": True}}
NEW_RUN = {"episode": 0, "env_steps": 0, "train_s": 0.0, "done": False}    # its state.json
COLUMNS = ["env_steps", "train_s", "laps", "best_lap_s", "distance_m", "end_reason"]
CHECKPOINT = {"td3": ("model.zip", "replay.pkl"), "sac": ("model.zip", "replay.pkl")}


# -------- Runs' files ---------------------------------------------------------------------------
def lapped_in_a_row(rows):
    """The ablations' stopping rule: the last LAPPED_IN_A_ROW evaluations all lapped."""
    return len(rows) >= LAPPED_IN_A_ROW and all(r["laps"] >= 1 for r in rows[-LAPPED_IN_A_ROW:])


def cut_as_ablation(rows):
    """A full-length run's rows up to where the ablations' rule would have stopped it."""
    end = next((i for i in range(len(rows)) if lapped_in_a_row(rows[:i + 1])), len(rows) - 1)
    return rows[:end + 1]


def folder_name(learner):
    return learner.replace(" ", "-").replace(".", "")


def read_run(run_dir):
    """(state, evaluation rows) of a run folder; ({}, []) before its first evaluation. Rows past
    the state's steps (written before a crash could write the state) are dropped."""
    if not (run_dir / "state.json").is_file():
        return {}, []
    state = json.loads((run_dir / "state.json").read_text())
    with open(run_dir / "evals.csv", newline="") as f:
        rows = [{k: v if k == "end_reason" else int(v) if k in ("env_steps", "laps")
                 else float(v) if v else None for k, v in row.items()} for row in csv.DictReader(f)]
    return state, [r for r in rows if r["env_steps"] <= state["env_steps"]]


def config(learner, seed):
    """train.py's configuration of a run: its defaults, with an ablation's change."""
    cfg = train.TrainConfig(seed=seed)
    change = dict(ABLATIONS.get(learner, {}))
    if "ddpg" in change:
        change["ddpg"] = {**cfg.ddpg, **change["ddpg"]}
    return dataclasses.replace(cfg, **change)


# -------- The environment, as train.py's episodes -----------------------------------------------
class TrainStarts(gym.Wrapper):
    """train.py's training episodes for a learner that resets by itself (SB3): episode k resets
    with train.training_start's seed and random start, whatever the caller asks for."""

    def __init__(self, env, cfg, episode=0):
        super().__init__(env)
        self.cfg, self.episode = cfg, episode

    def reset(self, **ignored):
        self.episode += 1
        seed, options = train.training_start(self.cfg, self.env.unwrapped.track, self.episode)
        return self.env.reset(seed=seed, options=options)


def make_env(cfg, max_steps, laps):
    return gym.make("TorcsAalborg-v0", control_dt=cfg.control_dt, max_laps=laps,
                    max_steps=max_steps, reward_kwargs={"kappa": cfg.steer_cost})


class Greedy:
    """An SB3 model as train.run_episode's agent: its deterministic action."""

    def __init__(self, model):
        self.model = model

    def act(self, obs, explore=False):
        return self.model.predict(obs, deterministic=True)[0]


class Evaluator:
    """The greedy drives, a run's rows and its checkpoint; evaluate() says when to stop."""

    def __init__(self, run_dir, cfg, ablation, state, rows, steps):
        self.run_dir, self.cfg, self.ablation, self.steps = run_dir, cfg, ablation, steps
        self.state, self.rows = state, rows
        self.env = make_env(cfg, cfg.eval_max_steps, cfg.eval_laps).unwrapped
        self.overhead_s = 0.0                # the drives' and checkpoints' time, not training

    def next_at(self):
        """The step count after which the next episode end evaluates."""
        last = self.rows[-1]["env_steps"] if self.rows else 0
        return (last // EVAL_EVERY + 1) * EVAL_EVERY

    def evaluate(self, agent, env_steps, episode, save_checkpoint, t0):
        t = time.perf_counter()
        train_s = round(t - t0 - self.overhead_s, 1)
        m, _ = train.run_episode(self.env, agent,
                                 train.episode_seed(self.cfg.seed, train.ALONE_EPISODE))
        self.rows.append({"env_steps": env_steps, "laps": m["laps"], "train_s": train_s,
                          "best_lap_s": m["best_lap_s"], "distance_m": round(m["distance_m"], 1),
                          "end_reason": m["end_reason"]})
        done = env_steps >= self.steps or (self.ablation and lapped_in_a_row(self.rows))
        save_checkpoint()
        self.overhead_s += time.perf_counter() - t
        self.state.update(episode=episode, env_steps=env_steps, done=done, train_s=train_s,
                          steps=self.steps)
        train.save(self.run_dir / "evals.csv", self.rows, COLUMNS)
        train.save(self.run_dir / "state.json", self.state)
        lap = f"{m['best_lap_s']:.1f}" if m["best_lap_s"] else "-"
        print(f"  {self.run_dir.name}: {env_steps} steps, {m['laps']} greedy laps ({lap} s), "
              f"{m['distance_m']:.0f} m", flush=True)
        return done


# -------- Our DDPG, as train.py trains it -------------------------------------------------------
def run_ours(run_dir, cfg, ablation, steps):
    state, rows = read_run(run_dir)
    env = make_env(cfg, cfg.max_episode_steps, cfg.max_episode_laps).unwrapped
    if state:
        agent = train.checked(DDPG.load, run_dir / "checkpoint.pt", "resume")
    else:
        agent = DDPG(env.observation_space.shape[0], env.action_space, seed=cfg.seed,
                     device="cpu", **cfg.ddpg)
        state = dict(NEW_RUN)
    ev = Evaluator(run_dir, cfg, ablation, state, rows, steps)
    t0 = time.perf_counter() - state["train_s"]
    episode, done_steps = state["episode"], state["env_steps"]
    while True:
        episode += 1
        seed, start = train.training_start(cfg, env.track, episode)
        row, _ = train.run_episode(env, agent, seed, start, cfg.updates_per_step,
                                   min(cfg.max_episode_steps, ev.steps - done_steps))
        done_steps += row["steps"]
        if (done_steps >= ev.next_at() or done_steps >= ev.steps) and ev.evaluate(
                agent, done_steps, episode, lambda: agent.save(run_dir / "checkpoint.pt"), t0):
            return


# -------- SB3's TD3 and SAC ---------------------------------------------------------------------
def run_sb3(run_dir, cfg, learner, steps):
    from stable_baselines3 import SAC, TD3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise
    algo = {"td3": TD3, "sac": SAC}[learner]
    state, rows = read_run(run_dir)
    env = TrainStarts(make_env(cfg, cfg.max_episode_steps, cfg.max_episode_laps), cfg,
                      state.get("episode", 0))
    if state:
        model = algo.load(run_dir / "model.zip", env=env, device="cpu")
        model.load_replay_buffer(run_dir / "replay.pkl")
    else:
        noise = NormalActionNoise(np.zeros(3), 0.1 * np.ones(3)) if learner == "td3" else None
        # buffer_size: SB3's default holds 1,000,000, the same as one of the run's length
        # (nothing is ever dropped), but its checkpoint would write all of it
        model = algo("MlpPolicy", env, action_noise=noise, buffer_size=steps, seed=cfg.seed,
                     device="cpu", verbose=0)
        state = dict(NEW_RUN)
    ev = Evaluator(run_dir, cfg, False, state, rows, steps)
    t0 = time.perf_counter() - state["train_s"]

    def save_checkpoint():              # through temporary names, as train.save does
        for name, write in (("model.zip", model.save), ("replay.pkl", model.save_replay_buffer)):
            tmp = run_dir / f"tmp-{name}"
            write(tmp)
            os.replace(tmp, run_dir / name)

    class EvaluateAtEpisodeEnds(BaseCallback):
        def _on_step(self):
            at = self.num_timesteps
            if (self.locals["dones"][0] and at >= ev.next_at()) or at >= steps:
                # the vector env has already reset for the next episode: a resumed run's first
                # reset must draw that episode's start again
                return not ev.evaluate(Greedy(model), at, env.episode - 1, save_checkpoint, t0)
            return True

    model.learn(steps - model.num_timesteps, callback=EvaluateAtEpisodeEnds(),
                reset_num_timesteps=False)


# -------- The figures of a finished set of runs -------------------------------------------------
def summary(rows, within_s):
    """Steps and training seconds to the first greedy lap, and to the first of at most
    within_s seconds; the best lap; how many evaluations lapped; whether the last did."""
    def first(ok):
        row = next((r for r in rows if ok(r)), None)
        return (int(row["env_steps"]), row["train_s"]) if row else None
    laps = [r["best_lap_s"] for r in rows if r["laps"] >= 1]
    return {"first lap": first(lambda r: r["laps"] >= 1),
            "first within 1.1x best": first(lambda r: r["laps"] >= 1
                                            and r["best_lap_s"] <= within_s),
            "best lap s": min(laps, default=None), "lapped": f"{len(laps)}/{len(rows)}",
            "laps at the end": rows[-1]["laps"] >= 1,
            "steps": int(rows[-1]["env_steps"])}


def table(runs):
    """Markdown rows of runs {(learner, seed): rows}; 1.1x the best lap of all of them."""
    best = min((r["best_lap_s"] for rows in runs.values() for r in rows if r["laps"] >= 1),
               default=float("inf"))
    out = [f"(best lap of any run: {best:.1f} s; 1.1x it: {1.1 * best:.1f} s)\n",
           "| learner | seed | first greedy lap: steps (min) | first within 1.1x best: steps "
           "(min) | best lap s | evaluations lapped | laps at the end | steps run |",
           "|---|---|---|---|---|---|---|---|"]
    for (learner, seed), rows in runs.items():
        s = summary(rows, 1.1 * best)
        when = [f"{x[0]} ({x[1] / 60:.1f})" if x else "never"
                for x in (s["first lap"], s["first within 1.1x best"])]
        best_lap = f"{s['best lap s']:.1f}" if s["best lap s"] else "-"
        out.append(f"| {learner} | {seed} | {when[0]} | {when[1]} | {best_lap} | {s['lapped']} | "
                   f"{'yes' if s['laps at the end'] else 'no'} | {s['steps']} |")
    return "\n".join(out) + "\n"


def figure(runs, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax_lap, ax_dist) = plt.subplots(1, 2, figsize=(11, 4))
    colours = dict(zip(dict.fromkeys(learner for learner, _ in runs), plt.cm.tab10.colors))
    for (learner, seed), rows in runs.items():
        steps = [r["env_steps"] for r in rows]
        laps = [r["best_lap_s"] if r["laps"] >= 1 else np.nan for r in rows]
        label = learner if seed == min(s for k, s in runs if k == learner) else None
        ax_lap.plot(steps, laps, "o-", ms=3, color=colours[learner], label=label)
        ax_dist.plot(steps, [r["distance_m"] for r in rows], "-", lw=1, alpha=0.8,
                     color=colours[learner])
    ax_lap.set(xlabel="environment steps", ylabel="greedy lap (s), where it lapped")
    ax_dist.set(xlabel="environment steps", ylabel="greedy distance (m) of 2 laps")
    ax_lap.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ablations", action="store_true", help="section 2: our DDPG, one change each")
    p.add_argument("--seeds", type=int, nargs="+", help="default: 0 1 2 (--ablations: 0 1)")
    p.add_argument("--only", nargs="+", help="these learners or ablations only")
    p.add_argument("--report", action="store_true", help="tabulate finished runs; train nothing")
    p.add_argument("--runs-dir", type=Path, default=ROOT / "results" / "baselines")
    p.add_argument("--steps", type=int, default=STEPS, help="per run (default %(default)s)")
    a = p.parse_args(argv)
    names = ["ddpg", *ABLATIONS] if a.ablations else list(LEARNERS)
    if bad := set(a.only or ()) - set(names):
        p.error(f"--only: not among {names}: {sorted(bad)}")
    names = [n for n in names if n in (a.only or names)]
    if a.steps < 1:
        p.error("--steps must be at least 1")
    seeds = a.seeds or ([0, 1] if a.ablations else [0, 1, 2])
    torch.set_num_threads(1)                  # as train.py: one thread, honest minutes
    try:
        for seed in seeds:                              # seed by seed: partial sets compare
            for name in names if not a.report else ():
                run_dir = a.runs_dir / f"{folder_name(name)}-s{seed}"
                state = read_run(run_dir)[0]
                if state.get("done"):
                    continue
                if state and not all((run_dir / f).is_file()
                                     for f in CHECKPOINT.get(name, ("checkpoint.pt",))):
                    print(f"{run_dir.name}: its checkpoint is gone; training it from the start")
                    (run_dir / "state.json").unlink()
                    state = {}
                if state and state.get("steps", a.steps) != a.steps:
                    raise SystemExit(f"{run_dir}: a run of --steps {state['steps']}; resume it "
                                     f"with that, or delete the folder")
                run_dir.mkdir(parents=True, exist_ok=True)
                print(f"{run_dir.name}: training", flush=True)
                cfg = config(name, seed)
                if name in ("td3", "sac"):
                    run_sb3(run_dir, cfg, name, a.steps)
                else:
                    run_ours(run_dir, cfg, name in ABLATIONS, a.steps)
    except KeyboardInterrupt:
        raise SystemExit("interrupted: the same command resumes from each run's last evaluation")
    runs = {(n, s): read_run(a.runs_dir / f"{folder_name(n)}-s{s}")[1]
            for s in seeds for n in names}
    runs = {k: rows for k, rows in runs.items() if rows}
    if a.ablations:         # section 1's ddpg runs all 20,000 steps: compare it as an ablation
        runs = {(n, s): cut_as_ablation(rows) if n == "ddpg" else rows
                for (n, s), rows in runs.items()}
    if not runs:
        raise SystemExit(f"no evaluated runs in {a.runs_dir}")
    out = a.runs_dir / ("ablations" if a.ablations else "baselines")
    runs = dict(sorted(runs.items(), key=lambda kv: (kv[0][0] != "ddpg", kv[0])))  # ours first
    text = table(runs)
    train.save(out.with_suffix(".md"), text)
    figure(runs, out.with_suffix(".png"))
    print(text + f"\n({out}.md, {out}.png)")


if __name__ == "__main__":
    main()
