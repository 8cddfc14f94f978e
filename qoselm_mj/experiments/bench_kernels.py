"""Micro-benchmarks of the learner kernels (pure functions returning dicts).

* :func:`oselm_kernel_benchmark` -- the OS-ELM one-sample hot path against the
  in-place rank-1 BLAS update it is built around, side by side in one run.
* :func:`pso_elm_refit_benchmark` -- one PSO iteration of PSO-ELM fitness
  evaluation (ridge ELM fit on a training split, RMSE on a validation split).

Both limit BLAS to one thread (threadpoolctl) while timing.  Run
``python -m qoselm_mj.experiments.bench_kernels`` to print the results as JSON.
"""

from __future__ import annotations

import json
import platform
import time

import numpy as np
from scipy.linalg import blas
from threadpoolctl import threadpool_limits

from ..learn.elm import make_pso_elm_objective
from ..learn.estimators import OSELMRegressor
from ..learn.pso import ParticleSwarm

__all__ = ["oselm_kernel_benchmark", "pso_elm_refit_benchmark"]


def _median_us(samples):
    return float(np.median(samples)) * 1e6


def _env():
    import scipy

    return {
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "processor": platform.processor() or platform.machine(),
        "blas_threads": 1,
    }


def oselm_kernel_benchmark(hidden_sizes=(64, 128, 256), repeats=2000, seed=0, n_features=19,
                           n_outputs=3, batch=50):
    """Time the OS-ELM one-sample path against one in-place ``dger`` per call.

    For each L, interleaving the variants batch by batch (``repeats`` calls of
    each, in batches of ``batch``; medians of the per-call batch means, in
    microseconds):

    * ``dger_us``: ``scipy.linalg.blas.dger(a, u, u, a=P, overwrite_a=1)`` on a
      Fortran-ordered (L, L) copy of the estimator's P (the reference);
    * ``update_predict_us``: ``partial_fit_one(x, target, output_index)`` followed
      by ``predict_one(x')`` of :class:`OSELMRegressor` (the Q-learning step);
    * ``ratio``: ``update_predict_us / dger_us``;
    * ``rls_reference_us``: a minimal whole RLS step written with the same
      in-place BLAS rank-1 update on a full (L, L) P, from a precomputed hidden
      vector (``g = P h``; ``d = 1 + h'g``; ``dger(-1/d, g, g, P)``;
      ``beta_j += g e/d``), the fastest whole update this machine allows -- and
      ``ratio_vs_rls_reference``;
    * extras: ``update_us`` (partial_fit_one alone), ``predict_us``
      (predict_one alone), ``update_predict_hidden_reuse_us``
      (``partial_fit_one(h, ..., is_hidden=True)`` + ``predict_hidden(h')``
      with precomputed hidden vectors).

    The estimator is warmed up with 500 random updates first, so P is a generic
    dense SPD matrix.  Returns a dict keyed by str(L) plus ``"env"``.
    """
    rng = np.random.default_rng(seed)
    repeats = max(int(repeats), batch)
    n_batches = max(repeats // batch, 1)
    out = {"env": _env(), "repeats": n_batches * batch, "batch": batch}
    with threadpool_limits(1):
        for L in hidden_sizes:
            est = OSELMRegressor(n_hidden=L, random_state=seed).initialize(n_features, n_outputs)
            pool = 256
            xs = rng.uniform(-1.0, 1.0, size=(pool, n_features))
            ts = rng.standard_normal(pool)
            js = rng.integers(0, n_outputs, size=pool)
            for k in range(500):
                est.partial_fit_one(xs[k % pool], float(ts[k % pool]), int(js[k % pool]))
            hs = np.array([est.hidden(x) for x in xs])
            P_ref = np.asfortranarray(est.P_)
            u = rng.standard_normal(L) * 1e-4
            res = blas.dger(1e-3, u, u, a=P_ref, overwrite_a=1)
            in_place = bool(np.shares_memory(res, P_ref))
            tsl = [float(t) for t in ts]
            jsl = [int(j) for j in js]
            dger = blas.dger
            pf1 = est.partial_fit_one
            p1 = est.predict_one
            ph = est.predict_hidden
            P_rls = np.asfortranarray(est.P_)
            beta_rls = np.zeros(L)
            g_rls = np.empty(L)
            ddot, daxpy, npdot = blas.ddot, blas.daxpy, np.dot

            def rls_reference(h, t):
                npdot(P_rls, h, g_rls)
                d = 1.0 + ddot(h, g_rls)
                e = t - ddot(h, beta_rls)
                dger(-1.0 / d, g_rls, g_rls, 1, 1, P_rls, 0, 0, 1)
                daxpy(g_rls, beta_rls, L, e / d)

            samples = {k: [] for k in ("dger", "update_predict", "update", "predict", "reuse", "rls")}

            for r in range(n_batches):
                base = (r * batch) % pool
                idx = [(base + i) % pool for i in range(batch)]
                # (i) reference: one in-place rank-1 BLAS update per call (alternating sign)
                t0 = time.perf_counter()
                for i in range(batch):
                    dger(1e-3 if i & 1 else -1e-3, u, u, 1, 1, P_ref, 0, 0, 1)
                samples["dger"].append((time.perf_counter() - t0) / batch)
                # (ii) one-sample update of the taken output + prediction for the next state
                t0 = time.perf_counter()
                for i in idx:
                    pf1(xs[i], tsl[i], jsl[i])
                    p1(xs[i - 1])
                samples["update_predict"].append((time.perf_counter() - t0) / batch)
                t0 = time.perf_counter()
                for i in idx:
                    pf1(xs[i], tsl[i], jsl[i])
                samples["update"].append((time.perf_counter() - t0) / batch)
                t0 = time.perf_counter()
                for i in idx:
                    p1(xs[i])
                samples["predict"].append((time.perf_counter() - t0) / batch)
                t0 = time.perf_counter()
                for i in idx:
                    pf1(hs[i], tsl[i], jsl[i], True)
                    ph(hs[i - 1])
                samples["reuse"].append((time.perf_counter() - t0) / batch)
                t0 = time.perf_counter()
                for i in idx:
                    rls_reference(hs[i], tsl[i])
                samples["rls"].append((time.perf_counter() - t0) / batch)

            ref = _median_us(samples["dger"])
            upd_pred = _median_us(samples["update_predict"])
            P_final = est.P_
            out[str(L)] = {
                "dger_us": ref,
                "update_predict_us": upd_pred,
                "ratio": upd_pred / ref,
                "update_us": _median_us(samples["update"]),
                "predict_us": _median_us(samples["predict"]),
                "update_predict_hidden_reuse_us": _median_us(samples["reuse"]),
                "rls_reference_us": _median_us(samples["rls"]),
                "ratio_vs_rls_reference": upd_pred / _median_us(samples["rls"]),
                # like for like: both from a precomputed hidden vector
                "ratio_hidden_reuse_vs_rls_reference": (_median_us(samples["reuse"])
                                                        / _median_us(samples["rls"])),
                "dger_in_place": in_place,
                "P_positive_definite": bool(np.linalg.eigvalsh(P_final)[0] > 0),
                "n_repairs": int(est.n_repairs_),
            }
    return out


def pso_elm_refit_benchmark(n_particles=(70, 80), n_hidden=64, n_samples=2000, n_features=19,
                            n_outputs=3, iters=1, seed=0, alpha=1e-6):
    """Time PSO-ELM fitness evaluation: ``iters`` swarm iterations per swarm size.

    Data: ``n_samples`` training rows and ``n_samples // 4`` validation rows of
    a smooth synthetic target (n_features inputs, n_outputs outputs).  A
    particle packs (W, b) (n_features*n_hidden + n_hidden values in [-1, 1]);
    its cost is the validation RMSE of the ridge ELM fitted on the training
    split (:func:`qoselm_mj.learn.elm.make_pso_elm_objective`).  Returns, per swarm
    size, the wall time per iteration (``seconds_per_iteration``, the median
    over iterations), per particle fit (``ms_per_fit``) and the best cost.
    """
    rng = np.random.default_rng(seed)
    n_val = max(n_samples // 4, 1)
    X = rng.uniform(-1.0, 1.0, size=(n_samples + n_val, n_features))
    M = rng.standard_normal((n_features, n_outputs)) / np.sqrt(n_features)
    Y = np.tanh(2.0 * X @ M) + 0.05 * rng.standard_normal((len(X), n_outputs))
    objective = make_pso_elm_objective(
        X[:n_samples], Y[:n_samples], X[n_samples:], Y[n_samples:], n_hidden, alpha=alpha
    )
    dims = n_features * n_hidden + n_hidden
    out = {
        "env": _env(),
        "n_hidden": n_hidden,
        "n_train": n_samples,
        "n_val": n_val,
        "n_features": n_features,
        "n_outputs": n_outputs,
        "dims": dims,
        "iters": iters,
    }
    with threadpool_limits(1):
        objective(rng.uniform(-1, 1, size=(2, dims)))  # warm-up
        for m in n_particles:
            swarm = ParticleSwarm(n_particles=m, bounds=(-1.0, 1.0), max_iter=max(int(iters), 1),
                                  random_state=seed).reset(dims)
            times = []
            while not swarm.done:
                t0 = time.perf_counter()
                swarm.step(objective)
                times.append(time.perf_counter() - t0)
            sec = float(np.median(times))
            out[str(m)] = {
                "seconds_per_iteration": sec,
                "ms_per_fit": sec / m * 1e3,
                "best_cost": swarm.gbest_cost,
            }
    return out


if __name__ == "__main__":  # pragma: no cover - manual runs
    print(json.dumps({"oselm_kernel": oselm_kernel_benchmark(),
                      "pso_elm_refit": pso_elm_refit_benchmark()}, indent=2))
