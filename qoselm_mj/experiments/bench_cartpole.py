"""CartPole-v1: the QOSELM learner beside Stable-Baselines3 DQN, measured side by side.

    qoselm-mj bench cartpole                 # seeds 0 1 2, a table and the ratios
    qoselm-mj bench cartpole --seeds 5 6 --json

The same protocol for both learners, one seed after the other (QOSELM, then DQN), in one
process, one BLAS thread and one torch thread:

* a fresh ``gymnasium.make("CartPole-v1")`` whose first reset is seeded with the seed
  (libraries imported and the model built before the clock starts); the learner's defaults (QOSELM: `qoselm_mj.learn.learners.BOX_DEFAULTS`; DQN: rl-baselines3-
  zoo's ``hyperparams/dqn.yml`` for CartPole-v1, `ZOO_DQN`);
* at the end of the first training episode after every `eval_every` training steps, an
  evaluation: 20 greedy episodes (``predict(deterministic=True)``, batched) on 20 fresh
  environments reset with seeds 10,000..10,019, the same for every learner and seed.  The
  clock stops while evaluating: wall times are training time only (model construction
  excluded for both);
* solved: the first evaluation whose mean return is >= 475 (CartPole-v1's threshold).
  Reported: training steps and wall seconds until then, and the ratio DQN / QOSELM.

Budgets: QOSELM 50,000 steps (the target).  DQN rl-zoo's 50,000 (n_timesteps), extended
to `dqn_steps` (default 100,000) with the exploration schedule kept in absolute steps
(rl-zoo's exploration_fraction 0.16 of 50,000 = 8,000 steps), so a seed that needs more
than 50,000 still gets a time; a learner that never reaches the mean is reported as not
solved with the time it spent.
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np

SOLVED = 475.0
EVAL_EPISODES = 20
EVAL_SEED = 10_000

# rl-baselines3-zoo, hyperparams/dqn.yml, CartPole-v1 (commit 22e3ff2, April 2026)
ZOO_DQN = {
    "n_timesteps": 50_000,
    "learning_rate": 2.3e-3,
    "batch_size": 64,
    "buffer_size": 100_000,
    "learning_starts": 1000,
    "gamma": 0.99,
    "target_update_interval": 10,
    "train_freq": 256,
    "gradient_steps": 128,
    "exploration_fraction": 0.16,
    "exploration_final_eps": 0.04,
    "policy_kwargs": {"net_arch": [256, 256]},
}


def evaluate(model, episodes: int = EVAL_EPISODES, seed: int = EVAL_SEED) -> float:
    """Mean return of greedy episodes on fresh CartPole-v1 envs (bench_gym.evaluate)."""
    from .bench_gym import evaluate as evaluate_on

    return evaluate_on(model, "CartPole-v1", episodes, seed)


class _Clock:
    """Training wall time with the evaluations taken out; evaluates on its schedule."""

    def __init__(self, eval_every: int):
        self.eval_every = int(eval_every)
        self.t0 = time.perf_counter()
        self.evaluating = 0.0
        self.next_eval = self.eval_every
        self.evaluations = []  # (steps, training seconds, mean return)
        self.solved = None

    def check(self, model, steps: int) -> bool:
        """At an episode's end: evaluate if due; False once solved (stop)."""
        if steps < self.next_eval:
            return True
        while self.next_eval <= steps:
            self.next_eval += self.eval_every
        t = time.perf_counter()
        train_s = t - self.t0 - self.evaluating
        mean = evaluate(model)
        self.evaluating += time.perf_counter() - t
        self.evaluations.append((int(steps), train_s, mean))
        if mean >= SOLVED:
            self.solved = (int(steps), train_s, mean)
            return False
        return True

    def result(self, steps: int) -> dict:
        spent = time.perf_counter() - self.t0 - self.evaluating
        s = self.solved
        return {"solved": s is not None, "steps": s[0] if s else None,
                "wall_s": s[1] if s else None, "mean_return": s[2] if s else
                (max(e[2] for e in self.evaluations) if self.evaluations else None),
                "steps_trained": int(steps), "wall_s_trained": spent,
                "evaluations": len(self.evaluations)}


def run_qoselm(seed: int, budget: int = 50_000, eval_every: int = 500, **hyper) -> dict:
    import gymnasium
    import scipy.signal  # noqa: F401 - imported before the clock (the lambda-returns' lfilter),

    # as DQN's torch and SB3 are
    from ..learn.learners import QOSELM

    model = QOSELM(gymnasium.make("CartPole-v1"), seed=seed, **hyper)
    clock = _Clock(eval_every)
    model.learn(total_timesteps=budget,
                callback=lambda m, info: clock.check(m, info.num_timesteps))
    return {"learner": "QOSELM", "seed": seed, **clock.result(model.num_timesteps)}


def run_dqn(seed: int, budget: int = 100_000, eval_every: int = 500) -> dict:
    import gymnasium

    from .dqn import _import_sb3

    torch, _ = _import_sb3()
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import BaseCallback

    kw = {k: v for k, v in ZOO_DQN.items() if k != "n_timesteps"}
    # rl-zoo's exploration schedule in absolute steps, whatever the budget
    kw["exploration_fraction"] = ZOO_DQN["exploration_fraction"] * ZOO_DQN["n_timesteps"] / budget
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model = DQN("MlpPolicy", gymnasium.make("CartPole-v1"), seed=seed, device="cpu",
                    verbose=0, **kw)

        class Check(BaseCallback):
            def _on_step(self) -> bool:
                if not self.locals["dones"][0]:
                    return True
                return clock.check(self.model, self.num_timesteps)

        clock = _Clock(eval_every)
        model.learn(total_timesteps=budget, callback=Check())
        steps = int(model.num_timesteps)
    finally:
        torch.set_num_threads(prev)
    return {"learner": "DQN", "seed": seed, **clock.result(steps)}


def bench_cartpole(seeds=(0, 1, 2), budget: int = 50_000, dqn_steps: int = 100_000,
                   eval_every: int = 500, dqn: bool = True, progress: bool = False) -> dict:
    """QOSELM and (if installed) SB3 DQN per seed, and the wall-time ratios."""
    from ..learn.learners import BOX_DEFAULTS, one_blas_thread
    from .dqn import DQNUnavailable

    rows, note = [], None
    with one_blas_thread():
        for seed in seeds:
            q = run_qoselm(seed, budget, eval_every)
            row = {"seed": seed, "qoselm": q}
            if progress:
                print(_line("QOSELM", q), file=sys.stderr, flush=True)
            if dqn and note is None:
                try:
                    d = run_dqn(seed, dqn_steps, eval_every)
                except DQNUnavailable as e:
                    note = f"DQN skipped: {e}"
                else:
                    row["dqn"] = d
                    if progress:
                        print(_line("DQN", d), file=sys.stderr, flush=True)
            if "dqn" in row and q["solved"] and row["dqn"]["solved"]:
                row["ratio_wall_dqn_over_qoselm"] = row["dqn"]["wall_s"] / q["wall_s"]
            rows.append(row)
    out = {"env": "CartPole-v1", "target_mean_return": SOLVED,
           "eval_episodes": EVAL_EPISODES, "eval_every_steps": eval_every,
           "qoselm_budget_steps": budget, "dqn_budget_steps": dqn_steps,
           "qoselm_hyper": dict(BOX_DEFAULTS["q-oselm"]), "dqn_hyper": dict(ZOO_DQN),
           "qoselm_solved": f"{sum(r['qoselm']['solved'] for r in rows)}/{len(rows)}",
           "seeds": rows}
    if note:
        out["note"] = note
    both = [r for r in rows if "ratio_wall_dqn_over_qoselm" in r]
    if both:
        ratios = [r["ratio_wall_dqn_over_qoselm"] for r in both]
        out["dqn_solved"] = f"{sum(r['dqn']['solved'] for r in rows if 'dqn' in r)}/{len(rows)}"
        out["ratio_wall_min"] = min(ratios)
        out["ratio_wall_median"] = statistics.median(ratios)
        out["ratio_wall_total"] = (sum(r["dqn"]["wall_s"] for r in both)
                                   / sum(r["qoselm"]["wall_s"] for r in both))
        out["ratio_steps_median"] = statistics.median(
            r["dqn"]["steps"] / r["qoselm"]["steps"] for r in both)
    return out


def _line(name, r) -> str:
    if r["solved"]:
        return (f"{name:7s} seed {r['seed']}: mean {r['mean_return']:.1f} after "
                f"{r['steps']} steps, {r['wall_s']:.2f} s")
    best = r["mean_return"]
    return (f"{name:7s} seed {r['seed']}: not solved in {r['steps_trained']} steps "
            f"({r['wall_s_trained']:.1f} s; best mean "
            + (f"{best:.1f})" if best is not None else "-)"))


def format_cartpole(res: dict) -> str:
    """The table of `bench_cartpole`'s result."""
    head = f"{'return':>8} {'steps':>7} {'wall s':>7}"
    lines = [f"CartPole-v1, mean greedy return >= {res['target_mean_return']:g} over "
             f"{res['eval_episodes']} episodes (evaluated every {res['eval_every_steps']} "
             f"steps; training wall time, evaluations excluded)",
             f"{'':4}  {'QOSELM':^24}   {'SB3 DQN (rl-zoo)':^24}",
             f"{'seed':>4}  {head}   {head}   {'DQN/QOSELM wall':>15}"]

    def cells(r):
        if r is None:
            return f"{'-':>8} {'-':>7} {'-':>7}"
        if not r["solved"]:
            return f"{'unsolved':>8} {r['steps_trained']:>7} {r['wall_s_trained']:>7.2f}"
        return f"{r['mean_return']:>8.1f} {r['steps']:>7} {r['wall_s']:>7.2f}"

    for row in res["seeds"]:
        ratio = row.get("ratio_wall_dqn_over_qoselm")
        lines.append(f"{row['seed']:>4}  {cells(row['qoselm'])}   {cells(row.get('dqn'))}   "
                     + (f"{ratio:>14.1f}x" if ratio else f"{'-':>15}"))
    if "ratio_wall_median" in res:
        lines.append(f"wall-time ratio DQN / QOSELM: min {res['ratio_wall_min']:.1f}x, median "
                     f"{res['ratio_wall_median']:.1f}x, of the totals "
                     f"{res['ratio_wall_total']:.1f}x; steps ratio (median) "
                     f"{res['ratio_steps_median']:.1f}x")
    lines.append(f"QOSELM solved {res['qoselm_solved']}"
                 + (f", DQN solved {res['dqn_solved']}" if "dqn_solved" in res else ""))
    if "note" in res:
        lines.append(res["note"])
    return "\n".join(lines)
