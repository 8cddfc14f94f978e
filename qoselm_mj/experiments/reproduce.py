"""The paper's experiments, reproduced side by side with its numbers (`qoselm-mj reproduce`).

    qoselm-mj reproduce table1|pso10|pso14|adapt|fig13|heldout|dqn|all [--runs N] [--jobs J]
                        [--out DIR] [--quick] [--engine local|ray [--address ADDR]]

Every training run is an ordinary run directory under OUT/runs/ (so any of them can be
rendered, reported or resumed), runs go in parallel over local processes or a Ray
cluster (qoselm_mj.experiments.executor), and an interrupted
reproduction continues where it stopped: finished runs are reused, unfinished ones
resumed.  Runs are deterministic on one machine and stack, so the whole reproduction is
too (wall times aside); results.json and REPORT.md record the stack (README,
"Reproducibility", says what holds across machines).
Results go to OUT/results.json (every number, the definitions, every run's config) and
OUT/REPORT.md (tables beside the paper's numbers, and plots).
"""

from __future__ import annotations

import json
import os
import statistics
import time
from pathlib import Path

import numpy as np

from ..config import resolve
from ..training.rundir import RunDir

DEFINITIONS = {
    "iteration": "one training episode (the paper's 'iteration number', 'training times')",
    "converged_at": "the first training episode k after which the greedy evaluation episode "
                    "reaches the goal without collision, and so do the greedy evaluations "
                    "after each of the next 4 episodes; a run that never converges within "
                    "its budget is a failure",
    "path_error": "length of the greedy path at convergence / exact shortest length - 1 "
                  "(shortest for the robot's disc plus a 0.05 m margin, into the goal disc)",
    "optimal": "path error <= 5%",
    "near_optimal": "5% < path error <= 20%",
    "sub_optimal": "path error > 20%",
    "accuracy_after_k": "share of runs whose greedy evaluation after training episode k "
                        "succeeds (Fig. 13)",
    "env_steps_to_convergence": "training environment steps up to and including the "
                                "convergence episode",
    "wall_s_to_convergence": "wall time of training and greedy-evaluation episodes up to and "
                             "including the convergence episode",
}

PAPER = {
    "table1": {"td": {"iterations": 100, "path_error": 0.032},
               "q-oselm": {"iterations": 25, "path_error": 0.057}},
    "pso10": {"runs": 10, "particles": 70, "optimal": 10, "near_optimal": 0, "failure": 0},
    "pso14": {"runs": 20, "particles": 80, "optimal": 15, "near_optimal": 4, "failure": 1,
              "mean_iterations": 6},
    "adapt": {"first": "fails", "after_3": "near-optimal", "after_6": "optimal"},
    "fig13": {"after": 6, "pso-elm": 1.0, "q-oselm": 0.9},
}

EXPERIMENTS = ("table1", "pso10", "pso14", "adapt", "fig13", "heldout", "hand", "dqn")
# Run by name only (`reproduce ablate`), not by `all`: hundreds of runs, DQN's among them.
EXTRA_EXPERIMENTS = ("ablate",)

# The path-error ablation on paper_pso14 (`reproduce ablate`): learners x reward readings,
# with DQN as the control (does an option fix DQN? then the learner is the rest).
ABLATION = (
    ("Q-OSELM, paper reward (default: influence 1 m)", "q-oselm", []),
    ("Q-OSELM, influence 0.3 m", "q-oselm", ["env.influence=0.3"]),
    ("Q-OSELM, progress R_goal, influence 0.3 m", "q-oselm",
     ['env.goal_reward="progress"', "env.influence=0.3"]),
    ("Q-OSELM, geodesic R_goal, influence 0.3 m", "q-oselm",
     ['env.goal_reward="geodesic"', "env.influence=0.3"]),
    ("Q-OSELM, 128 hidden nodes, influence 0.3 m", "q-oselm",
     ["agent.n_hidden=128", "env.influence=0.3"]),
    ("Q-OSELM, lambda-returns 0.8, influence 0.3 m", "q-oselm",
     ["agent.trace_lambda=0.8", "env.influence=0.3"]),
    ("PSO-ELM, paper reward", "pso-elm", ["agent.n_particles=80"]),
    ("PSO-ELM, influence 0.3 m", "pso-elm", ["agent.n_particles=80", "env.influence=0.3"]),
    ("DQN, paper reward", "dqn", []),
    ("DQN, influence 0.3 m", "dqn", ["env.influence=0.3"]),
    ("DQN on Q-OSELM's inputs, paper reward", "dqn", ["agent.features=sectors"]),
    ("DQN on Q-OSELM's inputs, influence 0.3 m", "dqn",
     ["agent.features=sectors", "env.influence=0.3"]),
    ("DQN on Q-OSELM's inputs, progress R_goal, influence 0.3 m", "dqn",
     ["agent.features=sectors", 'env.goal_reward="progress"', "env.influence=0.3"]),
)
ABLATION_SEEDS = tuple(range(100, 112))  # tuning seeds: settings are chosen here

# The hand-made held-out arenas (models/scenarios/hand_*.xml): kinds nobody tuned to.
HAND_ARENAS = ("hand_u_trap", "hand_long_wall", "hand_zigzag", "hand_door", "hand_clutter",
               "hand_pocket", "hand_hall", "hand_facing_away")
HAND_TIME_LIMIT = 120.0  # seconds: the zig-zag and the hall are 20+ m of driving
# Reward options reported beside the paper's on the hand-made arenas (README: traps).
TRAP_REWARDS = {"paper": [], "geodesic": ['env.goal_reward="geodesic"']}


class ExperimentError(ValueError):
    """A reproduction request that cannot be carried out (one-line message)."""


# ------------------------------------------------------------------------------ settings

def settings(quick: bool, runs: int | None) -> dict:
    """Budgets and run counts; --quick shrinks everything to a few minutes."""
    if quick:
        s = {
            "table1_runs": 2, "td_episodes": 30, "qoselm_episodes": 12,
            "pso10_runs": 2, "pso14_runs": 2, "pso_episodes": 8, "pso_small": True,
            "adapt_runs": 2, "adapt_episodes": 4, "fig13_runs": 2, "fig13_episodes": 6,
            "heldout_seeds": 1, "heldout_episodes": {"q-oselm": 6, "pso-elm": 4, "td": 10},
            "heldout_eval": 4, "heldout_obstacles": 6, "dqn_seeds": 1, "dqn_budget": 3000,
            "hand_seeds": 1, "hand_episodes": 3, "hand_arenas": ["hand_u_trap", "hand_door"],
            "ablate_seeds": [100], "ablate_episodes": 3, "ablate_dqn_budget": 1500,
        }
    else:
        s = {
            "table1_runs": 20, "td_episodes": 200, "qoselm_episodes": 30,
            "pso10_runs": 10, "pso14_runs": 20, "pso_episodes": 30, "pso_small": False,
            "adapt_runs": 20, "adapt_episodes": 15, "fig13_runs": 20, "fig13_episodes": 15,
            "heldout_seeds": 2, "heldout_episodes": {"q-oselm": 100, "pso-elm": 60, "td": 300},
            "heldout_eval": 50, "heldout_obstacles": 10, "dqn_seeds": 3, "dqn_budget": 100_000,
            "hand_seeds": 3, "hand_episodes": 40, "hand_arenas": list(HAND_ARENAS),
            "ablate_seeds": list(ABLATION_SEEDS), "ablate_episodes": 30,
            "ablate_dqn_budget": 60_000,
        }
    if runs is not None:
        for k in ("table1_runs", "pso10_runs", "pso14_runs", "adapt_runs", "fig13_runs"):
            s[k] = runs
        s["dqn_seeds"] = min(s["dqn_seeds"], runs)
        s["heldout_seeds"] = min(s["heldout_seeds"], runs)
        s["hand_seeds"] = min(s["hand_seeds"], runs)
        s["ablate_seeds"] = s["ablate_seeds"][:runs]
    return s


def _pso_sets(particles: int, small: bool) -> list[str]:
    sets = [f"agent.n_particles={particles}"]
    if small:
        sets += ["agent.n_particles=10", "agent.pso_iterations=2"]
    return sets


# ------------------------------------------------------------------------------ running

def _spec_config(spec: dict) -> dict:
    return resolve(spec["algo"], None, spec["sets"], scenario=spec["scenario"],
                   episodes=spec["episodes"], seed=spec["seed"])


def _run_one(spec: dict, local: dict | None = None) -> dict:
    """Worker: train (or reuse / resume) one run directory and return its metrics.

    local (from the executor): where this worker holds copies of the run directory and
    of the files the run reads; the run directory still records the original paths.
    """
    from ..training.train import train

    if spec["algo"] == "dqn":
        from .sweep import run_dqn_spec

        return run_dqn_spec(spec)

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    cfg = _spec_config(spec)
    path = Path(local["path"] if local else spec["path"])
    run_cfg = _localized(cfg, (local or {}).get("inputs") or {})
    run = RunDir(path)
    t0 = time.perf_counter()
    if run.is_run() and run.load_config() == _toml_roundtrip(cfg):
        if not run.status().get("complete"):
            train(run_cfg, path, resume=True, quiet=True)
    else:
        train(run_cfg, path, force=True, quiet=True)
    if run_cfg != cfg:
        from ..config import to_toml
        from ..fileio import write_text

        write_text(run.config_path, to_toml(cfg))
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


def _localized(cfg: dict, inputs: dict) -> dict:
    if not inputs:
        return cfg
    import copy

    cfg = copy.deepcopy(cfg)
    for key, path in inputs.items():
        *up, last = _INPUTS[key]
        d = cfg
        for k in up:
            d = d[k]
        d[last] = path
    return cfg


def _finished(spec: dict, cfg: dict) -> dict | None:
    """The result of a finished run directory with these settings, else None."""
    run = RunDir(spec["path"])
    try:
        if (run.is_run() and run.status().get("complete")
                and run.load_config() == _toml_roundtrip(cfg)):
            return _result(spec, cfg, run, 0.0)
    except (OSError, ValueError):  # RunError, a damaged status.json: train it again
        pass
    return None


def _toml_roundtrip(cfg: dict) -> dict:
    from ..config import to_toml

    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    return tomllib.loads(to_toml(cfg))


def run_many(specs: list[dict], jobs: int, progress: bool = True, desc: str = "runs",
             engine: str = "local", address: str | None = None) -> dict:
    """Train the specs' run directories, reusing finished ones; {name: result}.

    engine "local": `jobs` processes (1 = in this process); "ray": a local Ray with
    `jobs` CPUs, or the cluster at `address` (see qoselm_mj.experiments.executor).  Inside a
    `reproduce` (an open executor session) the default engine is that session's.
    Every setting is checked before anything runs; runs that fail twice raise
    executor.SweepError once all others are done.
    """
    from .executor import SweepError, session

    results, todo = {}, []
    for spec in specs:
        if spec["algo"] == "dqn":  # sweep's DQN records (sweep.run_dqn_spec reuses them)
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


def _spec(out: Path, name, algo, scenario, episodes, seed, sets) -> dict:
    return {"name": name, "algo": algo, "scenario": scenario, "episodes": episodes,
            "seed": seed, "sets": list(sets), "path": str(out / "runs" / name)}


# ------------------------------------------------------------------------------ statistics

def _quartiles(xs):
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


def _group_stats(results: list[dict]) -> dict:
    conv = [r["summary"]["converged_at"] for r in results]
    errs = [r["summary"]["path_error_at_convergence"] for r in results]
    first = [r["summary"]["first_greedy_success"] for r in results]
    steps, walls = zip(*[_to_convergence(r) for r in results]) if results else ((), ())
    classes = [classify(e) if c is not None else "failure" for c, e in zip(conv, errs)]
    return {
        "runs": len(results),
        "converged": sum(c is not None for c in conv),
        "failures": sum(c is None for c in conv),
        "converged_at": _quartiles(conv),
        "path_error": _quartiles([e for c, e in zip(conv, errs) if c is not None]),
        "optimal": classes.count("optimal"),
        "near_optimal": classes.count("near_optimal"),
        "sub_optimal": classes.count("sub_optimal"),
        "env_steps_to_convergence": _quartiles(list(steps)),
        "wall_s_to_convergence": _quartiles(list(walls)),
        "first_greedy_success": _quartiles(first),
        "never_succeeded": sum(f is None for f in first),
        "per_run": [{"seed": r["seed"], "converged_at": c, "path_error": e, "class": k,
                     "first_greedy_success": f, "run": r["path"]}
                    for r, c, e, k, f in zip(results, conv, errs, classes, first)],
    }


def _accuracy_curve(results: list[dict], episodes: int) -> list[float]:
    curve = []
    for k in range(1, episodes + 1):
        ok = [bool(next((r["greedy_success"] for r in res["rows"] if r["episode"] == k), False))
              for res in results]
        curve.append(sum(ok) / len(ok) if ok else float("nan"))
    return curve


# ------------------------------------------------------------------------------ experiments

def exp_table1(out, st, jobs, progress):
    """Table 1: TD and Q-OSELM on paper_fig7 (gamma 0.95, kappa 0.7)."""
    n = st["table1_runs"]
    specs = []
    for seed in range(n):
        specs.append(_spec(out, f"table1_td_s{seed}", "td", "paper_fig7", st["td_episodes"], seed,
                           ["train.stop_on_convergence=true"]))
        specs.append(_spec(out, f"table1_qoselm_s{seed}", "q-oselm", "paper_fig7",
                           st["qoselm_episodes"], seed, ["train.stop_on_convergence=true"]))
    res = run_many(specs, jobs, progress, "table1")
    td = [res[f"table1_td_s{s}"] for s in range(n)]
    qo = [res[f"table1_qoselm_s{s}"] for s in range(n)]
    return {"td": _group_stats(td), "q-oselm": _group_stats(qo),
            "budgets": {"td": st["td_episodes"], "q-oselm": st["qoselm_episodes"]},
            "paper": PAPER["table1"]}


def _exp_pso(out, st, jobs, progress, which):
    scen, particles = {"pso10": ("paper_pso10", 70), "pso14": ("paper_pso14", 80)}[which]
    n = st[f"{which}_runs"]
    sets = _pso_sets(particles, st["pso_small"]) + ["train.stop_on_convergence=true"]
    specs = [_spec(out, f"{which}_s{seed}", "pso-elm", scen, st["pso_episodes"], seed, sets)
             for seed in range(n)]
    res = run_many(specs, jobs, progress, which)
    stats = _group_stats([res[s["name"]] for s in specs])
    stats.update({"scenario": scen, "particles": particles, "budget": st["pso_episodes"],
                  "paper": PAPER[which]})
    return stats


def exp_pso10(out, st, jobs, progress):
    """Sec. 4.2, first phase: PSO-ELM, 10 obstacles, 70 particles."""
    return _exp_pso(out, st, jobs, progress, "pso10")


def exp_pso14(out, st, jobs, progress):
    """Sec. 4.2, second phase: PSO-ELM, 14 obstacles (moved) and a new target, 80 particles."""
    return _exp_pso(out, st, jobs, progress, "pso14")


def exp_adapt(out, st, jobs, progress):
    """Figs. 10-12 (sec. 4.2, "we changed the coordinates of the obstacle and target
    position"): PSO-ELM agents trained on paper_pso10 continue training on paper_pso14.

    The pso10 agents are the pso10 experiment's runs (seeds beyond its run count are
    trained the same way); each continues for adapt_episodes episodes with no early stop,
    so the curve after k episodes and the 5-in-a-row convergence both come from them."""
    from ..training.train import evaluate

    n = st["adapt_runs"]
    base_sets = _pso_sets(70, st["pso_small"]) + ["train.stop_on_convergence=true"]
    first = [_spec(out, f"pso10_s{seed}", "pso-elm", "paper_pso10", st["pso_episodes"], seed,
                   base_sets) for seed in range(n)]
    base = run_many(first, jobs, progress, "adapt: pso10")
    specs = []
    before = []
    for seed in range(n):
        src = base[f"pso10_s{seed}"]["path"]
        ev = evaluate(src, "paper_pso14")
        before.append({"seed": seed, "success": ev["success_rate"] == 1.0,
                       "collision": ev["collision_rate"] == 1.0,
                       "path_error": ev["mean_path_error"]})
        sets = _pso_sets(80, st["pso_small"]) + [f'train.init_from="{src}"']
        specs.append(_spec(out, f"adapt_s{seed}", "pso-elm", "paper_pso14", st["adapt_episodes"],
                           seed, sets))
    res = run_many(specs, jobs, progress, "adapt: pso14")
    runs = [res[s["name"]] for s in specs]
    E = st["adapt_episodes"]
    curve = []
    for k in range(1, E + 1):
        rows = [next(r for r in x["rows"] if r["episode"] == k) for x in runs]
        errs = [r["greedy_path_error"] for r in rows if r["greedy_success"]]
        classes = [classify(r["greedy_path_error"]) if r["greedy_success"] else "failure"
                   for r in rows]
        curve.append({"after_episodes": k,
                      "greedy_success_rate": sum(bool(r["greedy_success"]) for r in rows) / n,
                      "median_path_error": statistics.median(errs) if errs else None,
                      "optimal": classes.count("optimal"),
                      "near_optimal": classes.count("near_optimal")})
    return {"runs": n, "episodes": E, "before_training_in_new_arena": before,
            "before_success_rate": sum(b["success"] for b in before) / n,
            "curve": curve, "converged": _group_stats(runs), "paper": PAPER["adapt"]}


def exp_fig13(out, st, jobs, progress):
    """Fig. 13: accuracy after k training episodes, Q-OSELM and PSO-ELM on paper_fig7."""
    n, E = st["fig13_runs"], st["fig13_episodes"]
    specs = []
    for seed in range(n):
        specs.append(_spec(out, f"fig13_qoselm_s{seed}", "q-oselm", "paper_fig7", E, seed, []))
        specs.append(_spec(out, f"fig13_psoelm_s{seed}", "pso-elm", "paper_fig7", E, seed,
                           _pso_sets(70, st["pso_small"])))
    res = run_many(specs, jobs, progress, "fig13")
    qo = [res[f"fig13_qoselm_s{s}"] for s in range(n)]
    pe = [res[f"fig13_psoelm_s{s}"] for s in range(n)]
    return {"runs": n, "episodes": E,
            "q-oselm": _accuracy_curve(qo, E), "pso-elm": _accuracy_curve(pe, E),
            "training_precision": {"q-oselm": _precision_curve(qo, E),
                                   "pso-elm": _precision_curve(pe, E)},
            "paper": PAPER["fig13"]}


def _precision_curve(results: list[dict], episodes: int) -> list:
    """Median over runs of the network's R^2 on its own training samples after episode k."""
    curve = []
    for k in range(1, episodes + 1):
        v = [r["fit_r2"] for res in results for r in res["rows"]
             if r["episode"] == k and r.get("fit_r2") is not None]
        curve.append(statistics.median(v) if v else None)
    return curve


def exp_heldout(out, st, jobs, progress):
    """Beyond the paper: train on a new random arena every episode, evaluate on unseen ones."""
    from ..fileio import write_text
    from ..training.train import (
        build_agent,
        episode_metrics,
        make_env,
        one_blas_thread,
        run_episode,
    )
    from ..world.generator import generate
    from ..world.scenario import load_scenario

    nobs = st["heldout_obstacles"]
    specs = []
    for algo, E in st["heldout_episodes"].items():
        extra = _pso_sets(70, st["pso_small"]) if algo == "pso-elm" else []
        for seed in range(st["heldout_seeds"]):
            specs.append(_spec(out, f"heldout_{algo}_s{seed}", algo, "paper_fig7", E, seed,
                               extra + [f"train.random_obstacles={nobs}",
                                        f"train.arena_seed={100_000 * (seed + 1)}"]))
    res = run_many(specs, jobs, progress, "heldout: training")
    arena_dir = out / "heldout_arenas"
    arena_dir.mkdir(parents=True, exist_ok=True)
    scenarios = []
    for i in range(st["heldout_eval"]):
        p = arena_dir / f"eval_{i:03d}.xml"
        if not p.is_file():
            write_text(p, generate(nobs, 900_000 + i, name=f"eval_{i:03d}"))
        scenarios.append(load_scenario(p))
    hand = [load_scenario(name) for name in st["hand_arenas"]]
    table = {}
    for spec in specs:
        r = res[spec["name"]]
        run = RunDir(r["path"])
        state = run.load_checkpoint()
        cfg = run.load_config()
        with one_blas_thread():
            agent = build_agent(cfg)
            agent.set_state(state["agent"])

            def greedy(arenas, time_limit=None):
                outcomes = []
                for sc in arenas:
                    c = cfg if time_limit is None else dict(
                        cfg, env=dict(cfg["env"], time_limit=time_limit))
                    ro = run_episode(make_env(c, sc), agent, learn=False, greedy=True)
                    m = episode_metrics(ro, sc.shortest.length)
                    outcomes.append({"scenario": sc.name, "success": m["success"],
                                     "collision": m["collision"], "path_error": m["path_error"]})
                return outcomes

            outcomes = greedy(scenarios)
            on_hand = greedy(hand, HAND_TIME_LIMIT)
        table.setdefault(spec["algo"], []).append({
            "seed": spec["seed"], "train_episodes": spec["episodes"],
            "success_rate": sum(o["success"] for o in outcomes) / len(outcomes),
            "collision_rate": sum(o["collision"] for o in outcomes) / len(outcomes),
            "path_error": _quartiles([o["path_error"] for o in outcomes if o["success"]]),
            "outcomes": outcomes,
            "hand_success_rate": sum(o["success"] for o in on_hand) / max(len(on_hand), 1),
            "hand_outcomes": on_hand})
    return {"obstacles": nobs, "eval_arenas": len(scenarios),
            "eval_seeds": f"900000..{900_000 + len(scenarios) - 1}",
            "train_seeds": "100000*(seed+1) + episode", "hand_arenas": list(st["hand_arenas"]),
            "hand_time_limit": HAND_TIME_LIMIT, "algos": table}


def exp_hand(out, st, jobs, progress):
    """Beyond the paper: Q-OSELM and PSO-ELM learn each hand-made arena from scratch, under
    the paper's reward and under the trap option (TRAP_REWARDS), hand_episodes at most."""
    cells = []
    for arena in st["hand_arenas"]:
        for rname, rsets in TRAP_REWARDS.items():
            for algo in ("q-oselm", "pso-elm"):
                extra = _pso_sets(70, st["pso_small"]) if algo == "pso-elm" else []
                for seed in range(st["hand_seeds"]):
                    spec = _spec(out, f"hand_{arena}_{rname}_{algo}_s{seed}", algo, arena,
                                 st["hand_episodes"], seed,
                                 extra + rsets + [f"env.time_limit={HAND_TIME_LIMIT}",
                                                  "train.stop_on_convergence=true"])
                    cells.append((spec, arena, rname, algo))
    res = run_many([c[0] for c in cells], jobs, progress, "hand-made arenas")
    table = {}
    for spec, arena, rname, algo in cells:
        table.setdefault(rname, {}).setdefault(algo, {}).setdefault(arena, []).append(
            res[spec["name"]])
    out_t = {}
    for rname, algos in table.items():
        for algo, arenas in algos.items():
            per = {a: _group_stats(rs) for a, rs in arenas.items()}
            runs = [r for rs in arenas.values() for r in rs]
            out_t.setdefault(rname, {})[algo] = {
                "per_arena": {a: {k: g[k] for k in ("runs", "converged", "optimal",
                                                     "near_optimal", "never_succeeded",
                                                     "converged_at", "path_error",
                                                     "first_greedy_success")}
                              for a, g in per.items()},
                "converged_share": sum(g["converged"] for g in per.values()) / len(runs),
                "succeeded_share": sum(g["runs"] - g["never_succeeded"]
                                       for g in per.values()) / len(runs)}
    return {"arenas": list(st["hand_arenas"]), "seeds": st["hand_seeds"],
            "episodes": st["hand_episodes"], "time_limit": HAND_TIME_LIMIT,
            "rewards": {k: v for k, v in TRAP_REWARDS.items()}, "table": out_t}


def exp_dqn(out, st, jobs, progress):
    """Stable-Baselines3 DQN on paper_fig7 beside Q-OSELM and TD (Table 1 runs)."""
    try:
        from .dqn import DQNUnavailable, run_dqn
    except ImportError as e:  # pragma: no cover - the module itself has no heavy imports
        return {"skipped": f"qoselm_mj.experiments.dqn unavailable: {e}"}
    results = []
    try:
        for seed in range(st["dqn_seeds"]):
            p = out / "dqn" / f"dqn_s{seed}.json"
            if p.is_file():
                r = json.loads(p.read_text())
                if r.get("step_budget") == st["dqn_budget"]:
                    results.append(r)
                    continue
            r = run_dqn("paper_fig7", seed=seed, step_budget=st["dqn_budget"], progress=False,
                        run_dir=out / "runs" / f"dqn_s{seed}", bar=progress)
            p.parent.mkdir(parents=True, exist_ok=True)
            from ..fileio import write_text

            write_text(p, json.dumps(r, default=_json_default))
            results.append(r)
    except DQNUnavailable as e:
        return {"skipped": str(e)}
    # Our agents on the same task and protocol: the Table 1 runs.
    t1 = exp_table1(out, st, jobs, progress)
    return {"dqn": [{k: r.get(k) for k in ("seed", "converged", "converged_at_episode",
                                           "env_steps_at_convergence_episode",
                                           "env_steps_to_convergence",
                                           "wall_s_at_convergence_episode",
                                           "wall_s_to_convergence",
                                           "path_error_at_convergence", "total_env_steps",
                                           "total_wall_s")} for r in results],
            "budget_env_steps": st["dqn_budget"],
            "q-oselm": {k: t1["q-oselm"][k] for k in ("converged_at", "env_steps_to_convergence",
                                                       "wall_s_to_convergence", "converged",
                                                       "runs", "path_error")},
            "td": {k: t1["td"][k] for k in ("converged_at", "env_steps_to_convergence",
                                            "wall_s_to_convergence", "converged", "runs",
                                            "path_error")}}


def _json_default(o):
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


def exp_ablate(out, st, jobs, progress):
    """The path-error floor on paper_pso14 (issue of the README's Interpretation section):
    each ABLATION cell on the tuning seeds, with two controls per reward reading: pure
    pursuit of the shortest path with the same actions (its path error and discounted
    return) and, for every converged ELM run, whether its longer greedy path earns more
    than pursuit's under that reward (then the reward, not the learner, keeps it long)."""
    from ..learn.controllers import discounted_return, pursuit_episode
    from ..training.train import make_env
    from ..world.actions import ActionSet
    from .sweep import _slug, dqn_spec

    seeds = st["ablate_seeds"]
    specs, cells = [], []
    for label, algo, sets in ABLATION:
        cell = []
        for seed in seeds:
            name = f"ablate_{algo}__{_slug('_'.join(sets)) if sets else 'default'}__s{seed}"
            full = list(sets) + ["train.stop_on_convergence=true"]
            spec = _spec(out, name, algo, "paper_pso14", st["ablate_episodes"], seed, full)
            if algo == "dqn":
                spec.update(dqn_spec("paper_pso14", seed, full, st["ablate_dqn_budget"],
                                     out / "dqn" / name))
            specs.append(spec)
            cell.append(spec)
        cells.append((label, algo, sets, cell))
    res = run_many(specs, jobs, progress, "ablate")
    rows = []
    for label, algo, sets, cell in cells:
        runs = [res[s["name"]] for s in cell]
        g = _group_stats(runs)
        env_sets = [x for x in sets if x.startswith("env.")]
        cfg = resolve("q-oselm", None, env_sets, scenario="paper_pso14")
        pp = pursuit_episode(make_env(cfg), ActionSet(cfg["agent"]["actions"]),
                             gamma=cfg["agent"]["gamma"])
        prefers = []
        if algo != "dqn":
            for r in runs:
                k = r["summary"]["converged_at"]
                if k is not None:
                    ep = RunDir(r["path"]).load_episode(k)
                    prefers.append(discounted_return(ep["greedy_reward"], cfg["agent"]["gamma"])
                                   >= pp["discounted_return"])
        rows.append({"label": label, "algo": algo, "sets": list(sets),
                     **{k: g[k] for k in ("runs", "converged", "failures", "optimal",
                                          "near_optimal", "sub_optimal", "converged_at",
                                          "path_error", "first_greedy_success", "per_run")},
                     "pursuit": {"path_error": pp["path_error"], "outcome": pp["outcome"],
                                 "discounted_return": pp["discounted_return"]},
                     "reward_prefers_learned": (sum(prefers) / len(prefers)) if prefers else None})
    return {"scenario": "paper_pso14", "seeds": list(seeds), "episodes": st["ablate_episodes"],
            "dqn_budget": st["ablate_dqn_budget"], "cells": rows}


RUNNERS = {"table1": exp_table1, "pso10": exp_pso10, "pso14": exp_pso14, "adapt": exp_adapt,
           "fig13": exp_fig13, "heldout": exp_heldout, "hand": exp_hand, "dqn": exp_dqn,
           "ablate": exp_ablate}


def reproduce(which: str, out, runs=None, jobs=None, quick=False, progress=True,
              engine="local", address=None) -> dict:
    """Run one experiment (or all) into `out`; engine/address: see run_many."""
    from .executor import session

    out = Path(out)
    if which != "all" and which not in RUNNERS:
        raise ExperimentError(f"unknown experiment {which!r}; choose from "
                              f"{', '.join(EXPERIMENTS + EXTRA_EXPERIMENTS)}, all")
    if runs is not None and runs < 1:
        raise ExperimentError(f"--runs must be at least 1, got {runs}")
    jobs = jobs or os.cpu_count() or 1
    if jobs < 1:
        raise ExperimentError(f"--jobs must be at least 1, got {jobs}")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ExperimentError(f"{out}: cannot create: {e.strerror or e}") from None
    st = settings(quick, runs)
    results_path = out / "results.json"
    results = {}
    if results_path.is_file():
        try:
            old = json.loads(results_path.read_text())
            if old.get("settings") == st:
                results = old.get("experiments", {})
        except (OSError, ValueError):
            results = {}
    names = EXPERIMENTS if which == "all" else (which,)
    t0 = time.perf_counter()
    with session(engine, jobs, address):  # one Ray start for all the experiments
        for name in names:
            results[name] = RUNNERS[name](out, st, jobs, progress)
            _write(out, st, results, time.perf_counter() - t0, jobs)
    return results


def _write(out: Path, st: dict, results: dict, elapsed: float, jobs: int) -> None:
    from ..fileio import write_text
    from .report_md import write_report_md

    doc = {"definitions": DEFINITIONS, "paper": PAPER, "settings": st, "jobs": jobs,
           "elapsed_s_this_call": elapsed, "experiments": results, **_stacks(out)}
    write_text(out / "results.json", json.dumps(doc, indent=2, default=_json_default) + "\n")
    write_report_md(out, doc)


def _stacks(out: Path) -> dict:
    """This process's machine and stack, and the distinct stacks the runs were made on
    (a reused run may come from another machine: same stack, same numbers)."""
    from ..training.provenance import collect, summarize_runs

    runs = [RunDir(p) for p in sorted((out / "runs").glob("*"))] if (out / "runs").is_dir() \
        else []
    return {"provenance": collect(),
            "run_stacks": summarize_runs([r.load_provenance() for r in runs if r.is_run()])}


# ------------------------------------------------------------------------------ CLI

def _cmd_reproduce(args):
    import sys

    from .executor import SweepError

    try:
        res = reproduce(args.which, args.out, args.runs, args.jobs, args.quick, not args.quiet,
                        engine=args.engine, address=args.address)
    except SweepError as e:
        print(f"qoselm-mj: error: {e}; the finished runs are kept under "
              f"{Path(args.out) / 'runs'}: run the same command again to retry the others",
              file=sys.stderr)
        return 1
    print(f"wrote {Path(args.out) / 'results.json'} and {Path(args.out) / 'REPORT.md'} "
          f"({', '.join(res)})")
    return 0


def register_cli(sub, parser_class):
    from .. import argtypes
    from .executor import add_engine_args

    pos_int = argtypes.integer(1)

    p = sub.add_parser("reproduce", help="the paper's experiments beside its numbers")
    p.add_argument("which", choices=list(EXPERIMENTS + EXTRA_EXPERIMENTS) + ["all"],
                   help=f"the experiment: {', '.join(EXPERIMENTS + EXTRA_EXPERIMENTS)}, or all "
                        f"(every one but {', '.join(EXTRA_EXPERIMENTS)})")
    p.add_argument("--runs", type=pos_int, help="runs per configuration (default: the paper's)")
    p.add_argument("--jobs", type=pos_int, help="parallel processes, or the CPUs of the local "
                   "Ray (default: all cores)")
    add_engine_args(p)
    p.add_argument("--out", default="runs/reproduce", help="output folder")
    p.add_argument("--quick", action="store_true", help="a few runs with small budgets")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_reproduce)

