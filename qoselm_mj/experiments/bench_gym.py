"""Classic-control tasks beyond CartPole: the QOSELM learner's final model beside SB3 DQN's.

    qoselm-mj bench acrobot                  # Acrobot-v1, seeds 0 1 2, rl-zoo's 100,000 steps
    qoselm-mj bench mountaincar --seeds 0 --budget 20000 --json

For each seed, one learner after the other (QOSELM, then DQN) in one process, one BLAS
thread and one torch thread:

* a fresh ``gymnasium.make(env_id)`` whose first reset is seeded with the seed (libraries
  imported and the model built before the clock starts); the learner's defaults (QOSELM:
  `qoselm_mj.learn.learners.BOX_DEFAULTS` with `GYM_TASKS`' own changes, if any; DQN:
  rl-baselines3-zoo's ``hyperparams/dqn.yml`` for the task);
* ``learn(total_timesteps=budget)`` with the same budget for both (rl-zoo's n_timesteps
  for the task unless `budget` is given; DQN's exploration schedule then stays rl-zoo's
  in absolute steps), timed (training wall seconds);
* the final model (not the best one seen): 20 greedy episodes (``predict(deterministic=
  True)``, batched) on 20 fresh environments reset with seeds 10,000..10,019, the same for
  every learner and seed.  Reported: their mean return beside rl-zoo's own figure.
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np

EVAL_EPISODES = 20
EVAL_SEED = 10_000

# rl-baselines3-zoo, hyperparams/dqn.yml ("# Tuned" entries), and the zoo's benchmark
# figure for DQN on the task (mean return of the trained agent, rl-zoo benchmark.md).
GYM_TASKS = {
    "acrobot": {
        "env_id": "Acrobot-v1",
        "zoo_return": -76.6,
        "dqn": {"n_timesteps": 100_000, "learning_rate": 6.3e-4, "batch_size": 128,
                "buffer_size": 50_000, "learning_starts": 0, "gamma": 0.99,
                "target_update_interval": 250, "train_freq": 4, "gradient_steps": -1,
                "exploration_fraction": 0.12, "exploration_final_eps": 0.1,
                "policy_kwargs": {"net_arch": [256, 256]}},
        "qoselm": {},  # the generic defaults
    },
    "mountaincar": {
        "env_id": "MountainCar-v0",
        "zoo_return": -100.8,
        "dqn": {"n_timesteps": 120_000, "learning_rate": 4e-3, "batch_size": 128,
                "buffer_size": 10_000, "learning_starts": 1000, "gamma": 0.98,
                "target_update_interval": 600, "train_freq": 16, "gradient_steps": 8,
                "exploration_fraction": 0.2, "exploration_final_eps": 0.07,
                "policy_kwargs": {"net_arch": [256, 256]}},
        "qoselm": {},
    },
}


def evaluate(model, env_id: str, episodes: int = EVAL_EPISODES, seed: int = EVAL_SEED) -> float:
    """Mean return of greedy episodes on fresh environments of env_id (batched predict)."""
    import gymnasium

    envs = [gymnasium.make(env_id) for _ in range(episodes)]
    obs = np.array([e.reset(seed=seed + i)[0] for i, e in enumerate(envs)])
    live = np.ones(episodes, bool)
    ret = np.zeros(episodes)
    while live.any():
        idx = np.flatnonzero(live)
        actions, _ = model.predict(obs[idx], deterministic=True)
        for i, a in zip(idx, np.asarray(actions).reshape(-1)):
            o, r, terminated, truncated, _ = envs[i].step(int(a))
            obs[i] = o
            ret[i] += r
            live[i] = not (terminated or truncated)
    for e in envs:
        e.close()
    return float(ret.mean())


def run_qoselm(task: str, seed: int, budget: int, **hyper) -> dict:
    import gymnasium
    import scipy.signal  # noqa: F401 - imported before the clock, as DQN's torch is

    from ..learn.learners import QOSELM

    t = GYM_TASKS[task]
    model = QOSELM(gymnasium.make(t["env_id"]), seed=seed, **{**t["qoselm"], **hyper})
    t0 = time.perf_counter()
    model.learn(total_timesteps=budget)
    wall = time.perf_counter() - t0
    return {"learner": "QOSELM", "seed": seed, "steps": int(model.num_timesteps),
            "wall_s": wall, "mean_return": evaluate(model, t["env_id"])}


def dqn_kwargs(task: str, budget: int) -> dict:
    """rl-zoo's DQN settings for the task, its exploration kept in absolute steps."""
    zoo = GYM_TASKS[task]["dqn"]
    kw = {k: v for k, v in zoo.items() if k != "n_timesteps"}
    kw["exploration_fraction"] = min(1.0, zoo["exploration_fraction"] * zoo["n_timesteps"]
                                     / budget)
    return kw


def run_dqn(task: str, seed: int, budget: int) -> dict:
    import gymnasium

    from .dqn import _import_sb3

    torch, _ = _import_sb3()
    from stable_baselines3 import DQN

    t = GYM_TASKS[task]
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model = DQN("MlpPolicy", gymnasium.make(t["env_id"]), seed=seed, device="cpu",
                    verbose=0, **dqn_kwargs(task, budget))
        t0 = time.perf_counter()
        model.learn(total_timesteps=budget)
        wall = time.perf_counter() - t0
    finally:
        torch.set_num_threads(prev)
    return {"learner": "DQN", "seed": seed, "steps": int(model.num_timesteps),
            "wall_s": wall, "mean_return": evaluate(model, t["env_id"])}


def bench_gym(task: str, seeds=(0, 1, 2), budget: int | None = None, dqn: bool = True,
              progress: bool = False) -> dict:
    """QOSELM and (if installed) SB3 DQN per seed on GYM_TASKS[task]: final greedy means."""
    from ..learn.learners import BOX_DEFAULTS, one_blas_thread
    from .dqn import DQNUnavailable

    if task not in GYM_TASKS:
        raise ValueError(f"bench: unknown task {task!r} (one of {', '.join(GYM_TASKS)})")
    t = GYM_TASKS[task]
    budget = int(budget or t["dqn"]["n_timesteps"])
    rows, note = [], None
    with one_blas_thread():
        for seed in seeds:
            row = {"seed": seed, "qoselm": run_qoselm(task, seed, budget)}
            if progress:
                print(_line(row["qoselm"]), file=sys.stderr, flush=True)
            if dqn and note is None:
                try:
                    row["dqn"] = run_dqn(task, seed, budget)
                except DQNUnavailable as e:
                    note = f"DQN skipped: {e}"
                else:
                    if progress:
                        print(_line(row["dqn"]), file=sys.stderr, flush=True)
                    row["ratio_wall_dqn_over_qoselm"] = (row["dqn"]["wall_s"]
                                                         / row["qoselm"]["wall_s"])
            rows.append(row)
    out = {"env": t["env_id"], "budget_steps": budget, "eval_episodes": EVAL_EPISODES,
           "zoo_dqn_return": t["zoo_return"], "zoo_budget_steps": t["dqn"]["n_timesteps"],
           "qoselm_hyper": {**BOX_DEFAULTS["q-oselm"], **t["qoselm"]},
           "dqn_hyper": dict(t["dqn"]), "seeds": rows,
           "qoselm_mean_return": statistics.mean(r["qoselm"]["mean_return"] for r in rows)}
    if note:
        out["note"] = note
    with_dqn = [r for r in rows if "dqn" in r]
    if with_dqn:
        out["dqn_mean_return"] = statistics.mean(r["dqn"]["mean_return"] for r in with_dqn)
        out["ratio_wall_median"] = statistics.median(r["ratio_wall_dqn_over_qoselm"]
                                                     for r in with_dqn)
    return out


def _line(r) -> str:
    return (f"{r['learner']:7s} seed {r['seed']}: final mean {r['mean_return']:.1f} after "
            f"{r['steps']} steps, {r['wall_s']:.1f} s")


def format_gym(res: dict) -> str:
    """The table of `bench_gym`'s result."""
    head = f"{'return':>8} {'wall s':>8}"
    lines = [f"{res['env']}, final model after {res['budget_steps']:,} steps: mean greedy "
             f"return over {res['eval_episodes']} episodes (rl-zoo's DQN: "
             f"{res['zoo_dqn_return']:g} at {res['zoo_budget_steps']:,} steps)",
             f"{'':4}  {'QOSELM':^17}   {'SB3 DQN (rl-zoo)':^17}",
             f"{'seed':>4}  {head}   {head}   {'DQN/QOSELM wall':>15}"]

    def cells(r):
        if r is None:
            return f"{'-':>8} {'-':>8}"
        return f"{r['mean_return']:>8.1f} {r['wall_s']:>8.1f}"

    for row in res["seeds"]:
        ratio = row.get("ratio_wall_dqn_over_qoselm")
        lines.append(f"{row['seed']:>4}  {cells(row['qoselm'])}   {cells(row.get('dqn'))}   "
                     + (f"{ratio:>14.1f}x" if ratio else f"{'-':>15}"))
    lines.append(f"mean over seeds: QOSELM {res['qoselm_mean_return']:.1f}"
                 + (f", DQN {res['dqn_mean_return']:.1f}" if "dqn_mean_return" in res else ""))
    if "note" in res:
        lines.append(res["note"])
    return "\n".join(lines)
