"""Offline precision study of Q approximators (issue 17, item 2): on the stored transitions
of trained Q-OSELM runs, the fitted-Q fixed point of each candidate approximator, how often
its greedy action agrees with a reference, and the greedy path it drives.

    python -m qoselm_mj.experiments.precision RUN [RUN ...] [--rounds 60] [--json OUT]

Each RUN is a run directory of a Q-OSELM-family learner (its checkpoint holds the store of
transitions, as feature vectors, and the feature map).  For every candidate the fitted-Q
iteration y = R + gamma (1 - terminal) max_a' Q(s', a') (eq. 1 with kappa = 1: the fixed
point of the refit's rounds) runs `rounds` times from Q = 0 on those transitions; then

* agree: the share of stored states s whose greedy action equals the reference's;
* the greedy episode of the fitted Q from the scenario's start (outcome, path error);
* fit_r2: the R^2 of the last round's regression on its targets.

The reference is the full kernel ELM (kernel ridge on all stored samples, Huang et al. 2012)
with the widest-agreeing width; candidates: the paper's 32-node ELM, larger random layers,
an ensemble of random layers, and the kernel ELM on an approximate-linear-dependence
dictionary (Engel et al. 2004).  A measurement tool, not part of any learner.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def ald_dictionary(X, width: float, nu: float, max_size: int = 2000) -> np.ndarray:
    """Indices of an approximate-linear-dependence dictionary of the rows of X (Engel's ALD
    test: x joins when delta = k(x,x) - k_D(x)' K_DD^-1 k_D(x) > nu), in order of arrival."""
    idx = [0]
    Kinv = np.array([[1.0]])
    for i in range(1, len(X)):
        k = gauss(X[idx], X[i:i + 1], width)[:, 0]
        a = Kinv @ k
        delta = 1.0 - k @ a
        if delta > nu and len(idx) < max_size:
            # grow the inverse (block inversion)
            n = len(idx)
            K2 = np.empty((n + 1, n + 1))
            K2[:n, :n] = Kinv + np.outer(a, a) / delta
            K2[:n, n] = -a / delta
            K2[n, :n] = -a / delta
            K2[n, n] = 1.0 / delta
            Kinv = K2
            idx.append(i)
    return np.asarray(idx)


def gauss(A, B, width: float) -> np.ndarray:
    """Gaussian kernel matrix exp(-||a - b||^2 / (2 width^2)), shape (len(A), len(B))."""
    d2 = (A * A).sum(1)[:, None] + (B * B).sum(1)[None, :] - 2.0 * A @ B.T
    return np.exp(-np.maximum(d2, 0.0) / (2.0 * width * width))


class FeatureRidge:
    """Per-action ridge regression on a fixed feature map phi (random ELM layer, kernel
    dictionary); regulariser alpha I, or alpha G (G = K_DD, the subset-of-regressors kernel
    form) when G is given."""

    def __init__(self, phi, alpha: float, G=None):
        self.phi, self.alpha, self.G = phi, float(alpha), G

    def prepare(self, X, A, X2, n_actions):
        self.H, self.H2 = self.phi(X), self.phi(X2)
        L = self.H.shape[1]
        self.factors, self.rows = [], []
        for k in range(n_actions):
            m = np.flatnonzero(A == k)
            Hk = self.H[m]
            M = Hk.T @ Hk + (self.alpha * self.G if self.G is not None else self.alpha * np.eye(L))
            M.flat[::L + 1] += 1e-10
            self.factors.append(np.linalg.cholesky(M))
            self.rows.append(m)
        self.B = np.zeros((L, n_actions))

    def fit(self, y):
        r2 = []
        for k, (Lc, m) in enumerate(zip(self.factors, self.rows)):
            if not len(m):
                continue
            rhs = self.H[m].T @ y[m]
            self.B[:, k] = np.linalg.solve(Lc.T, np.linalg.solve(Lc, rhs))
            r2.append((y[m], self.H[m] @ self.B[:, k]))
        yy = np.concatenate([a for a, _ in r2])
        ff = np.concatenate([b for _, b in r2])
        return 1.0 - ((yy - ff) ** 2).sum() / max(((yy - yy.mean()) ** 2).sum(), 1e-12)

    def q_stored(self):
        return self.H @ self.B, self.H2 @ self.B

    def q(self, X):
        return self.phi(X) @ self.B


class Ensemble:
    """The mean of several FeatureRidge members fitted to the same targets."""

    def __init__(self, members):
        self.members = members

    def prepare(self, X, A, X2, n_actions):
        for m in self.members:
            m.prepare(X, A, X2, n_actions)

    def fit(self, y):
        return float(np.mean([m.fit(y) for m in self.members]))

    def q_stored(self):
        qs = [m.q_stored() for m in self.members]
        return np.mean([a for a, _ in qs], 0), np.mean([b for _, b in qs], 0)

    def q(self, X):
        return np.mean([m.q(X) for m in self.members], 0)


class FullKernel:
    """Kernel ELM (Huang et al. 2012): per action, beta = (K + alpha I)^-1 y over all its
    stored samples; Q(x) = k(x, X_a) beta."""

    def __init__(self, width: float, alpha: float):
        self.width, self.alpha = float(width), float(alpha)

    def prepare(self, X, A, X2, n_actions):
        self.parts = []
        for k in range(n_actions):
            m = np.flatnonzero(A == k)
            Xk = X[m]
            K = gauss(Xk, Xk, self.width)
            K.flat[::len(m) + 1] += self.alpha
            self.parts.append((m, Xk, np.linalg.cholesky(K), gauss(X, Xk, self.width),
                               gauss(X2, Xk, self.width)))
        self.coef = [np.zeros(len(p[0])) for p in self.parts]
        self.n = len(X)

    def fit(self, y):
        num = den = 0.0
        for k, (m, Xk, Lc, KX, KX2) in enumerate(self.parts):
            if not len(m):
                continue
            c = np.linalg.solve(Lc.T, np.linalg.solve(Lc, y[m]))
            self.coef[k] = c
            f = KX[m] @ c
            num += ((y[m] - f) ** 2).sum()
        den = ((y - y.mean()) ** 2).sum()
        return 1.0 - num / max(den, 1e-12)

    def q_stored(self):
        Q = np.stack([p[3] @ c for p, c in zip(self.parts, self.coef)], 1)
        Q2 = np.stack([p[4] @ c for p, c in zip(self.parts, self.coef)], 1)
        return Q, Q2

    def q(self, X):
        return np.stack([gauss(X, p[1], self.width) @ c for p, c in zip(self.parts, self.coef)], 1)


def fitted_q(model, X, A, R, X2, T, n_actions, gamma, rounds):
    """Fitted-Q iteration from Q = 0: `rounds` regressions on the Bellman targets."""
    model.prepare(X, A, X2, n_actions)
    r2 = None
    for _ in range(rounds):
        _, Q2 = model.q_stored()
        y = R + gamma * np.where(T, 0.0, Q2.max(1))
        r2 = model.fit(y)
    return r2


class _Greedy:
    """An agent-like object (act, q_values, actions) driving greedily with a fitted model."""

    def __init__(self, model, features, actions):
        self.model, self.features, self.actions = model, features, actions

    def q_values(self, obs):
        return self.model.q(self.features(obs)[None, :])[0]

    def act(self, obs, greedy=True):
        return int(np.argmax(self.q_values(obs)))


def elm_phi(d, L, seed, scale=1.0):
    from ..learn.elm import hidden_layer, init_hidden_weights

    W, b = init_hidden_weights(d, L, np.random.default_rng(seed), scale)
    return lambda X: hidden_layer(np.atleast_2d(X), W, b, "sigmoid")


def candidates(X, d, seed):
    """name -> model, the study's approximators."""
    med = float(np.median(np.sqrt(((X[::7, None, :] - X[None, ::7, :]) ** 2).sum(-1))))
    c = {}
    c["elm32 a=0.01 (paper)"] = FeatureRidge(elm_phi(d, 32, seed), 0.01)
    for L in (256, 1024):
        for a in (0.01, 1.0):
            c[f"elm{L} a={a}"] = FeatureRidge(elm_phi(d, L, seed), a)
    c["ensemble 10x32 a=0.01"] = Ensemble([FeatureRidge(elm_phi(d, 32, seed + 1000 * i), 0.01)
                                          for i in range(10)])
    c["ensemble 10x256 a=1"] = Ensemble([FeatureRidge(elm_phi(d, 256, seed + 1000 * i), 1.0)
                                        for i in range(10)])
    for wf in (0.25, 0.5):
        w = wf * med
        for nu in (0.05, 0.2):
            D = X[ald_dictionary(X, w, nu)]
            G = gauss(D, D, w)
            for a in (0.01, 0.1):
                c[f"kelm-ald w={wf}med nu={nu} a={a} (m={len(D)})"] = FeatureRidge(
                    (lambda D, w: lambda Z: gauss(np.atleast_2d(Z), D, w))(D, w), a, G)
    for wf in (0.25, 0.5):
        c[f"kelm-full w={wf}med a=0.01"] = FullKernel(wf * med, 0.01)
    return c, med


def study(run_path: str, rounds: int = 60, names=None) -> dict:
    from ..training.evaluate import SavedAgent
    from ..training.rollout import episode_metrics, run_episode

    saved = SavedAgent(run_path)
    ag = saved.agent
    mem = ag.memory
    n = mem.n
    o = mem.chronological()
    X, A, R, X2, T = mem.X[o], mem.A[o], mem.R[o], mem.X2[o], mem.T[o]
    nA, gamma = ag.n_actions, ag.gamma
    cands, med = candidates(X, X.shape[1], int(saved.cfg["seed"]))
    sc = saved.scenario
    out = {"run": str(run_path), "samples": int(n), "median_distance": med,
           "trained_episodes": saved.trained_episodes, "models": {}}
    greedy_of = {}
    for name, model in cands.items():
        if names and not any(s in name for s in names):
            continue
        r2 = fitted_q(model, X, A, R, X2, T, nA, gamma, rounds)
        Q, _ = model.q_stored()
        greedy_of[name] = Q.argmax(1)
        m = episode_metrics(run_episode(saved.env(sc), _Greedy(model, ag.features, ag.actions),
                                        learn=False, greedy=True), sc.shortest.length)
        out["models"][name] = {"fit_r2": float(r2), "success": bool(m["success"]),
                               "collision": bool(m["collision"]),
                               "path_error": m["path_error"], "steps": int(m["steps"])}
    # the run's own learned network, as it was saved
    own = ag._q_batch(X).argmax(1) if hasattr(ag, "_q_batch") else None
    m = episode_metrics(saved.rollout(), sc.shortest.length)
    out["models"]["the run's own network"] = {"fit_r2": ag.fit_r2, "success": bool(m["success"]),
                                              "collision": bool(m["collision"]),
                                              "path_error": m["path_error"],
                                              "steps": int(m["steps"])}
    if own is not None:
        greedy_of["the run's own network"] = own
    refs = [k for k in greedy_of if k.startswith("kelm-full")]
    for ref in refs:
        for name, g in greedy_of.items():
            out["models"][name][f"agree[{ref}]"] = float(np.mean(g == greedy_of[ref]))
    return out


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m qoselm_mj.experiments.precision")
    p.add_argument("runs", nargs="+")
    p.add_argument("--rounds", type=int, default=60)
    p.add_argument("--only", action="append", help="substring of the candidates to run")
    p.add_argument("--json")
    a = p.parse_args(argv)
    from ..learn.learners import one_blas_thread

    res = []
    with one_blas_thread():
        for r in a.runs:
            s = study(r, a.rounds, a.only)
            res.append(s)
            print(f"== {r}: {s['samples']} samples, {s['trained_episodes']} episodes", flush=True)
            for name, m in s["models"].items():
                ag = " ".join(f"{v:.2f}" for k, v in m.items() if k.startswith("agree"))
                pe = "-" if m["path_error"] is None else f"{100 * m['path_error']:.1f}%"
                r2 = "-" if m["fit_r2"] is None else f"{m['fit_r2']:.3f}"
                print(f"  {name:48s} r2 {r2}  agree {ag}  "
                      f"{'success' if m['success'] else ('collision' if m['collision'] else 'timeout'):9s} "
                      f"{pe}", flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())


def route_margin(run_path: str) -> dict:
    """How much the reward separates the learned route from the shortest one, against how
    finely the run's network fits its targets: the discounted return (from the start, the
    agent's gamma) of the run's greedy episode at convergence and of pure pursuit of the
    shortest path with the same actions (learn.controllers), and the RMS residual of the
    saved (final) network on its eq. 1 targets."""
    from ..learn.controllers import discounted_return, pursuit_episode
    from ..training.evaluate import SavedAgent
    from ..training.train import converged_at

    saved = SavedAgent(run_path)
    ag = saved.agent
    rows = saved.run.read_metrics()
    i = converged_at(rows)
    if i is None:
        return {"run": str(run_path), "converged_at": None}
    k = rows[i]["episode"]
    ep = saved.run.load_episode(k)
    learned = discounted_return(ep["greedy_reward"], ag.gamma)
    pp = pursuit_episode(saved.env(), ag.actions, gamma=ag.gamma)
    mem = ag.memory
    H, H2 = ag.hidden(mem.X[:mem.n]), ag.hidden(mem.X2[:mem.n])
    y = ag.stored_targets(H, H2)
    fitted = np.einsum("ij,ji->i", H, ag.B[:, mem.A[:mem.n]])
    return {"run": str(run_path), "converged_at": k,
            "path_error": rows[i]["greedy_path_error"],
            "learned_return": learned, "pursuit_return": pp["discounted_return"],
            "pursuit_path_error": pp["path_error"],
            "margin": pp["discounted_return"] - learned,
            "fit_rms_residual": float(np.sqrt(np.mean((y - fitted) ** 2))),
            "target_sd": float(np.std(y))}
