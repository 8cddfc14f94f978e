"""The reproduction's statistics over runs: path-error classes, quartiles, convergence
counts, the greedy-accuracy and training-precision curves (README, "Reproduction",
and DEFINITIONS in qoselm_mj.experiments.reproduce say what each number means)."""

from __future__ import annotations

import statistics

import numpy as np


def quartiles(xs):
    xs = sorted(x for x in xs if x is not None)
    if not xs:
        return None
    q = np.percentile(xs, [0, 25, 50, 75, 100])
    return {"n": len(xs), "min": float(q[0]), "q1": float(q[1]), "median": float(q[2]),
            "q3": float(q[3]), "max": float(q[4]), "mean": float(np.mean(xs))}


def classify(path_error):
    if path_error is None:
        return "failure"
    if path_error <= 0.05:
        return "optimal"
    if path_error <= 0.20:
        return "near_optimal"
    return "sub_optimal"


def _to_convergence(result):
    """Env steps and wall time through the convergence episode (None if never)."""
    s = result["summary"]
    k = s["converged_at"]
    if k is None:
        return None, None
    rows = [r for r in result["rows"] if r["episode"] <= k]
    return int(sum(r["steps"] for r in rows)), float(sum(r["wall_s"] for r in rows))


def group_stats(results: list[dict]) -> dict:
    conv = [r["summary"]["converged_at"] for r in results]
    errs = [r["summary"]["path_error_at_convergence"] for r in results]
    first = [r["summary"]["first_greedy_success"] for r in results]
    steps, walls = zip(*[_to_convergence(r) for r in results]) if results else ((), ())
    classes = [classify(e) if c is not None else "failure" for c, e in zip(conv, errs)]
    return {
        "runs": len(results),
        "converged": sum(c is not None for c in conv),
        "failures": sum(c is None for c in conv),
        "converged_at": quartiles(conv),
        "path_error": quartiles([e for c, e in zip(conv, errs) if c is not None]),
        "optimal": classes.count("optimal"),
        "near_optimal": classes.count("near_optimal"),
        "sub_optimal": classes.count("sub_optimal"),
        "env_steps_to_convergence": quartiles(list(steps)),
        "wall_s_to_convergence": quartiles(list(walls)),
        "first_greedy_success": quartiles(first),
        "never_succeeded": sum(f is None for f in first),
        "per_run": [{"seed": r["seed"], "converged_at": c, "path_error": e, "class": k,
                     "first_greedy_success": f, "run": r["path"]}
                    for r, c, e, k, f in zip(results, conv, errs, classes, first)],
    }


def accuracy_curve(results: list[dict], episodes: int) -> list[float]:
    curve = []
    for k in range(1, episodes + 1):
        ok = [bool(next((r["greedy_success"] for r in res["rows"] if r["episode"] == k), False))
              for res in results]
        curve.append(sum(ok) / len(ok) if ok else float("nan"))
    return curve


def precision_curve(results: list[dict], episodes: int) -> list:
    """Median over runs of the network's R^2 on its own training samples after episode k."""
    curve = []
    for k in range(1, episodes + 1):
        v = [r["fit_r2"] for res in results for r in res["rows"]
             if r["episode"] == k and r.get("fit_r2") is not None]
        curve.append(statistics.median(v) if v else None)
    return curve
