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

Here: the paper's experiments, the settings and the `reproduce` command.  The runs
themselves: qoselm_mj.experiments.runs; the statistics: .stats; the experiments beyond
the paper (heldout, hand, ablate): .beyond_paper; REPORT.md: .report_md.
"""

from __future__ import annotations

import json
import os
import statistics
import time
from pathlib import Path

from ..errors import QoselmError
from ..training.rundir import RunDir
from .beyond_paper import (ABLATION_SEEDS, HAND_ARENAS, exp_ablate, exp_hand, exp_heldout,
                           exp_learners)
from .runs import json_default, make_spec, pso_sets, run_many
from .stats import accuracy_curve, classify, group_stats, precision_curve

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
# `learners`: the learners beyond the paper beside Q-OSELM (opt-in: it adds ~500 runs).
EXTRA_EXPERIMENTS = ("ablate", "learners")


class ExperimentError(QoselmError, ValueError):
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


# ------------------------------------------------------------------------------ experiments

def exp_table1(out, st, jobs, progress):
    """Table 1: TD and Q-OSELM on paper_fig7 (gamma 0.95, kappa 0.7)."""
    n = st["table1_runs"]
    specs = []
    for seed in range(n):
        specs.append(make_spec(out, f"table1_td_s{seed}", "td", "paper_fig7",
                               st["td_episodes"], seed, ["train.stop_on_convergence=true"]))
        specs.append(make_spec(out, f"table1_qoselm_s{seed}", "q-oselm", "paper_fig7",
                               st["qoselm_episodes"], seed, ["train.stop_on_convergence=true"]))
    res = run_many(specs, jobs, progress, "table1")
    td = [res[f"table1_td_s{s}"] for s in range(n)]
    qo = [res[f"table1_qoselm_s{s}"] for s in range(n)]
    return {"td": group_stats(td), "q-oselm": group_stats(qo),
            "budgets": {"td": st["td_episodes"], "q-oselm": st["qoselm_episodes"]},
            "paper": PAPER["table1"]}


def _exp_pso(out, st, jobs, progress, which):
    scen, particles = {"pso10": ("paper_pso10", 70), "pso14": ("paper_pso14", 80)}[which]
    n = st[f"{which}_runs"]
    sets = pso_sets(particles, st["pso_small"]) + ["train.stop_on_convergence=true"]
    specs = [make_spec(out, f"{which}_s{seed}", "pso-elm", scen, st["pso_episodes"], seed, sets)
             for seed in range(n)]
    res = run_many(specs, jobs, progress, which)
    stats = group_stats([res[s["name"]] for s in specs])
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
    from ..training.evaluate import evaluate

    n = st["adapt_runs"]
    base_sets = pso_sets(70, st["pso_small"]) + ["train.stop_on_convergence=true"]
    first = [make_spec(out, f"pso10_s{seed}", "pso-elm", "paper_pso10", st["pso_episodes"],
                       seed, base_sets) for seed in range(n)]
    base = run_many(first, jobs, progress, "adapt: pso10")
    specs = []
    before = []
    for seed in range(n):
        src = base[f"pso10_s{seed}"]["path"]
        ev = evaluate(src, "paper_pso14")
        before.append({"seed": seed, "success": ev["success_rate"] == 1.0,
                       "collision": ev["collision_rate"] == 1.0,
                       "path_error": ev["mean_path_error"]})
        sets = pso_sets(80, st["pso_small"]) + [f'train.init_from="{src}"']
        specs.append(make_spec(out, f"adapt_s{seed}", "pso-elm", "paper_pso14",
                               st["adapt_episodes"], seed, sets))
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
            "curve": curve, "converged": group_stats(runs), "paper": PAPER["adapt"]}


def exp_fig13(out, st, jobs, progress):
    """Fig. 13: accuracy after k training episodes, Q-OSELM and PSO-ELM on paper_fig7."""
    n, E = st["fig13_runs"], st["fig13_episodes"]
    specs = []
    for seed in range(n):
        specs.append(make_spec(out, f"fig13_qoselm_s{seed}", "q-oselm", "paper_fig7", E, seed, []))
        specs.append(make_spec(out, f"fig13_psoelm_s{seed}", "pso-elm", "paper_fig7", E, seed,
                               pso_sets(70, st["pso_small"])))
    res = run_many(specs, jobs, progress, "fig13")
    qo = [res[f"fig13_qoselm_s{s}"] for s in range(n)]
    pe = [res[f"fig13_psoelm_s{s}"] for s in range(n)]
    return {"runs": n, "episodes": E,
            "q-oselm": accuracy_curve(qo, E), "pso-elm": accuracy_curve(pe, E),
            "training_precision": {"q-oselm": precision_curve(qo, E),
                                   "pso-elm": precision_curve(pe, E)},
            "paper": PAPER["fig13"]}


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

            write_text(p, json.dumps(r, default=json_default))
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


RUNNERS = {"table1": exp_table1, "pso10": exp_pso10, "pso14": exp_pso14, "adapt": exp_adapt,
           "fig13": exp_fig13, "heldout": exp_heldout, "hand": exp_hand, "dqn": exp_dqn,
           "ablate": exp_ablate, "learners": exp_learners}


def _check_out(out: Path, st: dict, force: bool) -> None:
    """Refuse to overwrite what OUT holds unless it is reproduce's own output of the same
    settings (or force: reproduce's own output of other settings, e.g. --quick's)."""
    rp, md = out / "results.json", out / "REPORT.md"
    if not (rp.exists() or rp.is_symlink()):
        if (md.exists() or md.is_symlink()) and not force:
            raise ExperimentError(f"{md}: already exists without a results.json beside it "
                                  f"(not reproduce's output?); use another --out, or --force "
                                  f"to replace it")
        return
    old = None
    if rp.is_file() and not rp.is_symlink() and rp.stat().st_size < 256 * 2**20:
        try:
            old = json.loads(rp.read_text())
        except (OSError, ValueError, UnicodeDecodeError):
            old = None
    if not (isinstance(old, dict) and "definitions" in old and isinstance(
            old.get("settings"), dict) and isinstance(old.get("experiments", {}), dict)):
        raise ExperimentError(f"{rp}: not a results.json of qoselm-mj reproduce; refusing to "
                              f"overwrite it (use another --out)")
    if old["settings"] != st and not force:
        raise ExperimentError(f"{rp}: holds results of other settings (another budget: "
                              f"--quick, --runs or a version's defaults); use another --out, "
                              f"or --force to replace them")


def reproduce(which: str, out, runs=None, jobs=None, quick=False, progress=True,
              engine="local", address=None, force: bool = False) -> dict:
    """Run one experiment (or all) into `out`; engine/address: see run_many.  An `out`
    holding reproduce's results of other settings is replaced only with force; anything
    else named results.json or REPORT.md is never overwritten."""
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
    st = settings(quick, runs)
    _check_out(out, st, force)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ExperimentError(f"{out}: cannot create: {e.strerror or e}") from None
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
    elapsed = {}
    with session(engine, jobs, address):  # one Ray start for all the experiments
        for name in names:
            t1 = time.perf_counter()
            results[name] = RUNNERS[name](out, st, jobs, progress)
            elapsed[name] = time.perf_counter() - t1
            _write(out, st, results, time.perf_counter() - t0, jobs, elapsed)
    # Once the workers are gone their CPU time is known (local engine: this machine's).
    _write(out, st, results, time.perf_counter() - t0, jobs, elapsed, cpu_s=_cpu_seconds())
    return results


def _cpu_seconds() -> float | None:
    """CPU seconds (user + system) of this process and its finished children."""
    try:
        import resource
    except ImportError:  # pragma: no cover - not on POSIX
        return None
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(
        resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def experiment_costs(out: Path, names, elapsed: dict | None = None) -> dict:
    """What each experiment cost, from its runs' own records (metrics.csv): runs, decisions
    (training and greedy-evaluation control steps), the sum of the runs' episode wall_s
    (one core each: CPU seconds on a quiet machine, more under load) and ms per decision;
    with `elapsed`, this call's wall time for the experiment (0 where its runs were
    reused).  Runs are an experiment's by their name's prefix (adapt's pso10 starts are
    pso10's)."""
    runs_dir = out / "runs"
    dirs = sorted(p for p in runs_dir.iterdir() if p.is_dir()) if runs_dir.is_dir() else []
    prefix = {"table1": ("table1_",), "pso10": ("pso10_",), "pso14": ("pso14_",),
              "adapt": ("adapt_",), "fig13": ("fig13_",), "heldout": ("heldout_",),
              "hand": ("hand_",), "dqn": ("dqn_",), "ablate": ("ablate_",)}
    costs = {}
    for name in names:
        n = decisions = 0
        run_s = 0.0
        for p in dirs:
            if not p.name.startswith(prefix.get(name, (name + "_",))):
                continue
            try:
                rows = RunDir(p).read_metrics() if RunDir(p).is_run() else []
            except (OSError, ValueError):
                rows = []
            if not rows:
                continue
            n += 1
            for r in rows:
                decisions += int(r.get("steps") or 0) + int(r.get("greedy_steps") or 0)
                run_s += float(r.get("wall_s") or 0.0)
        c = {"runs": n, "decisions": decisions, "run_s": run_s,
             "ms_per_decision": 1e3 * run_s / decisions if decisions else None}
        if elapsed is not None and name in elapsed:
            c["elapsed_s_this_call"] = elapsed[name]
        costs[name] = c
    return costs


def _write(out: Path, st: dict, results: dict, elapsed: float, jobs: int,
           per_experiment: dict | None = None, cpu_s: float | None = None) -> None:
    from ..fileio import write_text
    from .report_html import write_report_html
    from .report_md import write_report_md

    doc = {"definitions": DEFINITIONS, "paper": PAPER, "settings": st, "jobs": jobs,
           "elapsed_s_this_call": elapsed, "cpu_s_this_call": cpu_s,
           "cost": experiment_costs(out, list(results), per_experiment),
           "experiments": results, **_stacks(out)}
    write_text(out / "results.json", json.dumps(doc, indent=2, default=json_default) + "\n")
    write_report_md(out, doc)
    write_report_html(out, (out / "REPORT.md").read_text(encoding="utf-8"), results)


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
                        engine=args.engine, address=args.address, force=args.force)
    except SweepError as e:
        print(f"qoselm-mj: error: {e}; the finished runs are kept under "
              f"{Path(args.out) / 'runs'}: run the same command again to retry the others",
              file=sys.stderr)
        return 1
    print(f"wrote {Path(args.out) / 'results.json'}, {Path(args.out) / 'REPORT.md'} and "
          f"{Path(args.out) / 'REPORT.html'} "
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
    p.add_argument("--force", action="store_true",
                   help="replace reproduce's results of other settings in --out")
    p.set_defaults(func=_cmd_reproduce)
