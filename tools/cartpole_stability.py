"""Issue 17's CartPole stability measurements (the README's "Keeping what it learned").

    python tools/cartpole_stability.py run SEED [JSON-HYPER] [--save MODEL] [--learner NAME]
                                          [--x-bounds X]
        QOSELM(gymnasium.make("CartPole-v1"), seed=SEED, **hyper).learn(50_000) (NAME: another
        learner class of qoselm_mj.learn.learners, e.g. QOSELMLOO, QOSELMEnsemble; X: the
        training env's observation space declares the cart position's bounds as +-X instead
        of Gymnasium's +-4.8, the observations unchanged: the control of the cart-off-track
        mode, the input scaler maps a bounded input from its declared bounds); every
        10,000 steps and at the end: the mean of 20 greedy episodes on environments seeded
        10,000-10,019 (bench cartpole's evaluation) and how each ended (T: the 500-step
        limit, a: the pole's angle, x: the cart's position).  One JSON line.
    python tools/cartpole_stability.py refit MODEL
        On a saved learner's stored transitions: its fit (terminals, R^2, median action gap,
        how often the greedy action is the stored one), then refits of other networks on
        exactly those transitions (the 64-node net continued; fresh 64 / 256 nodes; one-step
        targets), evaluated after every 5 rounds.
"""

import json
import sys

import gymnasium
import numpy as np

from qoselm_mj.experiments.bench_gym import EVAL_SEED
from qoselm_mj.learn import learners
from qoselm_mj.learn.learners import QOSELM

LEARNERS = ("QOSELM", "QOSELMLOO", "QOSELMEnsemble", "PSOELM")


def evaluate(model, episodes=20, seed=EVAL_SEED):
    envs = [gymnasium.make("CartPole-v1") for _ in range(episodes)]
    obs = np.array([e.reset(seed=seed + i)[0] for i, e in enumerate(envs)])
    live, ret, why = np.ones(episodes, bool), np.zeros(episodes), [""] * episodes
    while live.any():
        idx = np.flatnonzero(live)
        actions, _ = model.predict(obs[idx], deterministic=True)
        for i, a in zip(idx, np.asarray(actions).reshape(-1)):
            o, r, te, tr, _ = envs[i].step(int(a))
            obs[i] = o
            ret[i] += r
            if te or tr:
                live[i] = False
                why[i] = "T" if tr else ("x" if abs(o[0]) > 2.4 else "a")
    return float(ret.mean()), "".join(why)


class DeclaredXBounds(gymnasium.ObservationWrapper):
    """CartPole with the cart position's declared bounds +-x_bound (the observations are
    unchanged; only what the learner's input scaler reads changes)."""

    def __init__(self, env, x_bound):
        super().__init__(env)
        low, high = env.observation_space.low.copy(), env.observation_space.high.copy()
        low[0], high[0] = -x_bound, x_bound
        self.observation_space = gymnasium.spaces.Box(low, high,
                                                      dtype=env.observation_space.dtype)

    def observation(self, obs):
        return obs


def run(seed, hyper, save=None, every=10_000, learner="QOSELM", x_bound=None):
    env = gymnasium.make("CartPole-v1")
    if x_bound is not None:
        env = DeclaredXBounds(env, x_bound)
    m = getattr(learners, learner)(env, seed=seed, **hyper)
    nxt, curve, lens = [every], [], []

    def cb(model, info):
        lens.append(info.train.steps)
        if info.num_timesteps >= nxt[0]:
            nxt[0] += every
            mean, why = evaluate(model)
            curve.append((info.num_timesteps, round(mean, 1), why, info.stats.get("fit_r2")))
        return True

    m.learn(total_timesteps=50_000, callback=cb)
    final, why = evaluate(m)
    if save:
        m.save(save)
    return {"seed": seed, "learner": learner, "x_bound": x_bound, "hyper": hyper,
            "final": final, "why": why, "curve": curve,
            "episodes": len(lens), "last_lens": lens[-10:]}


def refit(path):
    m = QOSELM.load(path)
    ag, mem = m.agent, m.agent.memory
    n = mem.n
    Q = ag.hidden(mem.X[:n]) @ ag.B
    A = mem.A[:n]
    print(json.dumps({"n": int(n), "terminals": int(mem.T[:n].sum()), "fit_r2": ag.fit_r2,
                      "median_gap": float(np.median(np.abs(Q[:, 0] - Q[:, 1]))),
                      "greedy_is_stored_last10k": float(np.mean(Q[-10000:].argmax(1)
                                                                == A[-10000:])),
                      "eval": evaluate(m)[0]}), flush=True)
    L = ag.n_hidden
    for c in ({"L": L, "keep": True, "hyper": {}}, {"L": 64, "keep": False, "hyper": {}},
              {"L": 256, "keep": False, "hyper": {}},
              {"L": L, "keep": True, "hyper": {"trace_lambda": 0.0}}):
        f = QOSELM(gymnasium.make("CartPole-v1"), seed=1, n_hidden=c["L"], **c["hyper"])
        f.scaler.set_state(m.scaler.get_state())
        f.agent.memory.set_state(mem.get_state())
        if c["keep"]:
            f.agent.W[...], f.agent.b[...], f.agent.B[...] = ag.W, ag.b, ag.B
        curve = []
        for _ in range(6):
            f.agent.refit_from_storage()  # 5 rounds each (refit_rounds)
            curve.append(round(evaluate(f)[0], 1))
        print(json.dumps({**c, "fit_r2": f.agent.fit_r2, "evals_per_5_rounds": curve}),
              flush=True)


if __name__ == "__main__":
    a = sys.argv[1:]
    if a[:1] == ["run"]:
        save = a[a.index("--save") + 1] if "--save" in a else None
        learner = a[a.index("--learner") + 1] if "--learner" in a else "QOSELM"
        if learner not in LEARNERS:
            sys.exit(f"--learner must be one of {', '.join(LEARNERS)}, got {learner!r}")
        xb = a[a.index("--x-bounds") + 1] if "--x-bounds" in a else None
        rest = [x for x in a[1:] if x not in ("--save", save, "--learner", learner,
                                               "--x-bounds", xb)]
        print(json.dumps(run(int(rest[0]), json.loads(rest[1]) if len(rest) > 1 else {}, save,
                             learner=learner, x_bound=None if xb is None else float(xb))))
    elif a[:1] == ["refit"] and len(a) == 2:
        refit(a[1])
    else:
        sys.exit(__doc__)
