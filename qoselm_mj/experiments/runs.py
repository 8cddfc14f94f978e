"""The experiments' runs: one spec per training run, trained into its run directory,
and its result (`run_many`, used by reproduce, sweep and bench sweep).

A spec is a plain dict: name, algo, scenario, episodes, seed, sets (--set overrides) and
path (the run directory; for DQN the JSON record).  run_many reuses a finished run with
the same settings, resumes an unfinished one and trains the others, over local
processes or Ray (qoselm_mj.experiments.executor); a result holds the run's metric rows
and train.summarize's summary.
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import numpy as np

from ..config import parse_sets, resolve
from ..training.ensure import ensure_run, run_state
from ..training.rundir import RunDir


def make_spec(out: Path, name, algo, scenario, episodes, seed, sets) -> dict:
    """The spec of run `name` (its run directory OUT/runs/NAME)."""
    return {"name": name, "algo": algo, "scenario": scenario, "episodes": episodes,
            "seed": seed, "sets": list(sets), "path": str(out / "runs" / name)}


def slug(text: str) -> str:
    """Settings as a part of a run's name (letters, digits and ._=- kept)."""
    return re.sub(r"[^A-Za-z0-9._=-]+", "_", text).strip("_") or "defaults"


def pso_sets(particles: int, small: bool) -> list[str]:
    """PSO-ELM's swarm size; small (--quick): a tiny swarm and two PSO iterations."""
    sets = [f"agent.n_particles={particles}"]
    if small:
        sets += ["agent.n_particles=10", "agent.pso_iterations=2"]
    return sets


def _spec_config(spec: dict) -> dict:
    return resolve(spec["algo"], None, spec["sets"], scenario=spec["scenario"],
                   episodes=spec["episodes"], seed=spec["seed"])


def _run_one(spec: dict, local: dict | None = None) -> dict:
    """Worker: train (or reuse / resume) one run directory and return its metrics.

    local (from the executor): where this worker holds copies of the run directory and
    of the files the run reads; the run directory still records the original paths.
    """
    if spec["algo"] == "dqn":
        return run_dqn_spec(spec)

    cfg = _spec_config(spec)
    path = Path(local["path"] if local else spec["path"])
    run = RunDir(path)
    t0 = time.perf_counter()
    ensure_run(cfg, path, replace=True, quiet=True, reads=(local or {}).get("inputs"))
    return _result(spec, cfg, run, time.perf_counter() - t0)


def _result(spec: dict, cfg: dict, run: RunDir, elapsed: float) -> dict:
    from ..training.train import summarize

    rows = run.read_metrics()
    keep = ("episode", "steps", "success", "greedy_success", "greedy_collision",
            "greedy_path_length", "greedy_path_error", "shortest_length", "fit_r2", "wall_s")
    return {"name": spec["name"], "path": str(spec["path"]), "algo": spec["algo"],
            "scenario": spec["scenario"], "seed": spec["seed"], "config": cfg,
            "rows": [{k: r.get(k) for k in keep} for r in rows],
            "summary": summarize(rows), "elapsed_s": elapsed}


# Settings naming files a run reads: a worker without this file system gets copies.
_INPUTS = {"scenario": ("scenario",), "init_from": ("train", "init_from")}


def _inputs(cfg: dict) -> dict:
    """{key: path} of the files the run reads (a scenario file, the run it starts from)."""
    out = {}
    for key, where in _INPUTS.items():
        v = cfg
        for k in where:
            v = v[k]
        if v and (key != "scenario" or Path(str(v)).is_file()):
            out[key] = str(v)
    return out


def _finished(spec: dict, cfg: dict) -> dict | None:
    """The result of a finished run directory with these settings, else None."""
    run = RunDir(spec["path"])
    try:
        if run_state(run, cfg) == "finished":
            return _result(spec, cfg, run, 0.0)
    except (OSError, ValueError):  # RunError, a damaged status.json: train it again
        pass
    return None


def run_many(specs: list[dict], jobs: int, progress: bool = True, desc: str = "runs",
             engine: str | None = None, address: str | None = None) -> dict:
    """Train the specs' run directories, reusing finished ones; {name: result}.

    engine "local": `jobs` processes (1 = in this process); "ray": a local Ray with
    `jobs` CPUs, or the cluster at `address` (see qoselm_mj.experiments.executor); None
    (the default): the open executor session's (inside a `reproduce`), else "local".
    Every setting is checked before anything runs; runs that fail twice raise
    executor.SweepError once all others are done.
    """
    from .executor import SweepError, session

    results, todo = {}, []
    for spec in specs:
        if spec["algo"] == "dqn":  # DQN records (run_dqn_spec reuses them)
            todo.append(dict(spec, inputs={}))
            continue
        cfg = _spec_config(spec)
        done = _finished(spec, cfg)
        if done is not None:
            results[spec["name"]] = done
        else:
            todo.append(dict(spec, inputs=_inputs(cfg)))
    with session(engine, jobs, address) as ex:
        try:
            results.update(ex.map(_run_one, todo, progress=progress, desc=desc,
                                  already=len(results)))
        except SweepError as e:
            e.results.update(results)
            raise
    return results


# [agent] settings DQN takes: its discount, and (a control) the ELM learners' inputs.
_DQN_FEATURE_KEYS = ("features", "n_sectors", "sector_span", "near")


def dqn_spec(scenario, seed, sets, budget, path: Path) -> dict:
    """DQN takes the [env] settings, agent.gamma and, given agent.features, the ELM
    learners' feature vector as its input; other agent settings are the ELMs' own."""
    cfg = resolve("q-oselm", None, [s for s in sets if s.startswith(("env.", "train.", "agent."))
                                    and dqn_reads(s)], scenario=scenario, seed=seed)
    agent = parse_sets([s for s in sets if s.startswith("agent.")]).get("agent", {})
    unused = [s for s in sets if s.startswith("agent.") and not dqn_reads(s)]
    features = ({k: cfg["agent"][k] for k in _DQN_FEATURE_KEYS}
                if "features" in agent else None)
    return {"path": str(path) + ".json", "env_options": cfg["env"], "dqn_budget": int(budget),
            "dqn_kwargs": {"gamma": float(agent["gamma"])} if "gamma" in agent else {},
            "features": features, "ignored_for_dqn": unused}


def dqn_reads(setting: str) -> bool:
    """Whether DQN (dqn_spec) reads this KEY=VALUE setting: every [env] and [train] key,
    agent.gamma and the feature keys; the other agent keys are the ELM learners' own."""
    if not setting.startswith("agent."):
        return True
    key = setting.split("=", 1)[0][len("agent."):]
    return key == "gamma" or key in _DQN_FEATURE_KEYS


def run_dqn_spec(spec: dict) -> dict:
    """Worker for a DQN spec: run (or reuse) it, with the rows of the project's protocol."""
    from ..fileio import write_text
    from ..training.train import summarize
    from .dqn import run_dqn

    p = Path(spec["path"])
    key = {"env_options": spec["env_options"], "step_budget": spec["dqn_budget"],
           "dqn_kwargs": spec["dqn_kwargs"], "seed": spec["seed"]}
    if spec.get("features") is not None:
        key["features"] = spec["features"]
    r = None
    if p.is_file():
        try:
            old = json.loads(p.read_text())
            if old.get("spec_key") == key:
                r = old
        except (OSError, ValueError):
            r = None
    t0 = time.perf_counter()
    if r is None:
        r = run_dqn(spec["scenario"], seed=spec["seed"], step_budget=spec["dqn_budget"],
                    env_options=spec["env_options"], dqn_kwargs=spec["dqn_kwargs"],
                    features=spec.get("features"))
        r["spec_key"] = key
        p.parent.mkdir(parents=True, exist_ok=True)
        write_text(p, json.dumps(r, default=json_default) + "\n")
    rows = r["rows"]
    keep = ("episode", "steps", "success", "greedy_success", "greedy_collision",
            "greedy_path_length", "greedy_path_error", "shortest_length", "wall_s")
    return {"name": spec["name"], "path": str(p), "algo": "dqn", "scenario": spec["scenario"],
            "seed": spec["seed"], "config": {"env": spec["env_options"], **key},
            "rows": [{k: row.get(k) for k in keep} for row in rows],
            "summary": summarize(rows), "elapsed_s": time.perf_counter() - t0}


def json_default(o):
    """json.dumps's default= for the numpy scalars and arrays and the paths in results."""
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (np.bool_,)):
        return bool(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(type(o).__name__)
