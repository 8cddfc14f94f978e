"""Grids of settings over many seeds: `qoselm-mj sweep`.

    qoselm-mj sweep --algo q-oselm --algo dqn --scenario paper_pso14 --seeds 100-111 \
        --grid env.goal_reward=cone,progress --grid env.influence=1.0,0.3 --out runs/sweep

Every cell of the grid (the cartesian product of the --grid axes, on top of the --set
settings) runs once per algorithm and seed, with the reproduction's protocol: training
stops at convergence (5 greedy successes in a row) or after --episodes.  Each run is an
ordinary run directory under OUT/runs/ (DQN runs: a JSON record under OUT/dqn/), finished
runs are reused and unfinished ones resumed, so an interrupted sweep continues where it
stopped.  OUT/results.json holds every run and the table per cell; OUT/SWEEP.md the table:
optimal / near-optimal / sub-optimal / failure counts (path error <= 5 %, <= 20 %, more,
never converged), convergence episodes and path errors.

Settings are chosen on tuning seeds (100 and up) and reported on seeds 0-19; compare cells
on 12 seeds or more (4 seeds differ by noise alone).
"""

from __future__ import annotations

import itertools
import json
import math
import re
import time
from pathlib import Path

from ..config import ConfigError, resolve
from ..errors import QoselmError
from .runs import dqn_reads, dqn_spec, json_default, run_many, slug
from .stats import group_stats


class GridError(QoselmError, ValueError):
    """A sweep request that cannot be carried out (one-line message)."""


def _local_only(algos, engine):
    if engine != "local" and "dqn" in algos:
        raise GridError("--algo dqn runs on local processes only (--engine local)")


SWEEP_ALGOS = ("q-oselm", "pso-elm", "pso-elm-batch", "td", "q-oselm-loo", "q-oselm-ensemble",
               "dqn")


MAX_SEEDS = 10_000  # seeds of one sweep (a range is checked before it is expanded)
MAX_RUNS = 20_000  # runs of one sweep: algorithms x cells x seeds


def parse_seeds(text: str) -> list[int]:
    """'100-111' or '0,3,5' or '7' -> list of seeds (at most MAX_SEEDS)."""
    seeds: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d+)-(\d+)", part)
        if m:
            lo, hi = int(m.group(1)), int(m.group(2))
            if hi < lo:
                raise GridError(f"--seeds {text!r}: {part} is an empty range")
            if hi - lo + 1 + len(seeds) > MAX_SEEDS:
                raise GridError(f"--seeds {text!r}: {hi - lo + 1 + len(seeds)} seeds; a sweep "
                                f"takes at most {MAX_SEEDS}")
            seeds.extend(range(lo, hi + 1))
        elif part.isdigit():
            seeds.append(int(part))
            if len(seeds) > MAX_SEEDS:
                raise GridError(f"--seeds {text[:40]!r}...: more than {MAX_SEEDS} seeds; a "
                                f"sweep takes at most {MAX_SEEDS}")
        else:
            raise GridError(f"--seeds {text!r}: expected N, N-M or a comma list of them")
    if len(set(seeds)) != len(seeds):
        raise GridError(f"--seeds {text!r}: a seed is listed twice")
    return seeds


def parse_grid(items) -> list[tuple[str, list[str]]]:
    """['env.influence=1.0,0.3', ...] -> [('env.influence', ['1.0', '0.3']), ...]."""
    axes = []
    for item in items or ():
        if "=" not in item:
            raise GridError(f"--grid {item!r}: expected SECTION.KEY=V1,V2,...")
        key, values = item.split("=", 1)
        key = key.strip()
        vals = [v.strip() for v in values.split(",") if v.strip()]
        if not vals:
            raise GridError(f"--grid {item!r}: no values")
        if key in (k for k, _ in axes):
            raise GridError(f"--grid {key}: given twice")
        twice = sorted({v for v in vals if vals.count(v) > 1})
        if twice:  # two cells would be one run directory
            raise GridError(f"--grid {key}: value {twice[0]} listed twice")
        axes.append((key, vals))
    n = math.prod(len(v) for _, v in axes)
    if n > MAX_RUNS:
        raise GridError(f"--grid: {n} cells; a sweep runs at most {MAX_RUNS} runs")
    return axes


def grid_cells(axes) -> list[list[str]]:
    """Cartesian product of the axes as lists of KEY=VALUE settings (one cell: [])."""
    if not axes:
        return [[]]
    return [[f"{k}={v}" for (k, _), v in zip(axes, combo)]
            for combo in itertools.product(*[vals for _, vals in axes])]


def cell_label(cell: list[str]) -> str:
    return ", ".join(cell) if cell else "(defaults)"


def make_specs(algos, scenario, episodes, seeds, axes, sets, out: Path, dqn_budget: int):
    """One spec per (algo, cell, seed), each checked by resolving its configuration."""
    specs = []
    total = len(algos) * len(grid_cells(axes)) * len(seeds)
    if total > MAX_RUNS:
        raise GridError(f"{total} runs ({len(algos)} algorithms x {len(grid_cells(axes))} "
                        f"cells x {len(seeds)} seeds); a sweep runs at most {MAX_RUNS}")
    names: dict = {}
    for algo in algos:
        if algo not in SWEEP_ALGOS:
            raise GridError(f"--algo {algo!r}: choose from {', '.join(SWEEP_ALGOS)}")
        seen_cells = set()
        for cell in grid_cells(axes):
            if algo == "dqn":  # DQN reads only some keys: cells differing in the others are
                cell = [s for s in cell if dqn_reads(s)]  # one DQN cell, trained once
                if tuple(cell) in seen_cells:
                    continue
                seen_cells.add(tuple(cell))
            label = cell_label(cell)
            for seed in seeds:
                all_sets = list(sets) + cell + ["train.stop_on_convergence=true"]
                name = f"{algo}__{slug('_'.join(cell))}__s{seed}"
                spec = {"name": name, "algo": algo, "scenario": scenario, "episodes": episodes,
                        "seed": seed, "sets": all_sets, "cell": label,
                        "path": str(out / "runs" / name)}
                if algo == "dqn":
                    spec.update(dqn_spec(scenario, seed, all_sets, dqn_budget, out / "dqn" / name))
                else:
                    try:
                        resolve(algo, None, all_sets, scenario=scenario, episodes=episodes,
                                seed=seed)
                    except ConfigError as e:
                        raise GridError(f"{algo}, {label}: {e}") from None
                if name in names:
                    raise GridError(f"cells {names[name]} and {label} would share the run "
                                    f"directory {name}; give values that differ")
                names[name] = label
                specs.append(spec)
    return specs


def cell_table(results: list[dict], specs: list[dict]) -> list[dict]:
    """Per (algo, cell): the reproduction's statistics (stats.group_stats)."""
    by_name = {r["name"]: r for r in results}
    groups: dict = {}
    for s in specs:
        groups.setdefault((s["algo"], s["cell"]), []).append(by_name[s["name"]])
    rows = []
    for (algo, cell), res in groups.items():
        rows.append({"algo": algo, "cell": cell, **group_stats(res)})
    return rows


def format_table(rows: list[dict]) -> str:
    """The Markdown table of a sweep (one line per algorithm and cell)."""

    def q(st, scale=1.0, fmt="{:.1f}"):
        if not st:
            return "-"
        return (fmt.format(scale * st["median"]) + " [" + fmt.format(scale * st["q1"]) + ", "
                + fmt.format(scale * st["q3"]) + "]")

    lines = ["| algo | setting | runs | opt / near / sub / fail | mean conv. | median conv. "
             "[IQR] | median path error % [IQR] | first greedy success (median) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        ca = r["converged_at"]
        lines.append(
            f"| {r['algo']} | {r['cell']} | {r['runs']} | {r['optimal']} / {r['near_optimal']} / "
            f"{r['sub_optimal']} / {r['failures']} | "
            f"{'-' if not ca else format(ca['mean'], '.1f')} | {q(ca, fmt='{:g}')} | "
            f"{q(r['path_error'], 100.0)} | "
            f"{'-' if not r['first_greedy_success'] else format(r['first_greedy_success']['median'], 'g')} |")
    return "\n".join(lines)


def sweep(algos, scenario, episodes, seeds, grid=(), sets=(), out="runs/sweep", jobs=None,
          progress=True, dqn_budget=60_000, engine="local", address=None) -> dict:
    """Run the grid; write OUT/results.json and OUT/SWEEP.md; return the results document.

    engine / address: where the runs execute (qoselm_mj.experiments.executor: local processes or Ray)."""
    import os

    from ..fileio import write_text
    from ..world.scenario import load_scenario

    out = Path(out)
    _local_only(algos, engine)
    axes = parse_grid(grid)
    load_scenario(scenario)  # a bad scenario fails before anything runs
    if episodes < 1:
        raise GridError(f"--episodes must be at least 1, got {episodes}")
    specs = make_specs(list(algos), scenario, episodes, list(seeds), axes, list(sets), out,
                       dqn_budget)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise GridError(f"{out}: cannot create: {e.strerror or e}") from None
    t0 = time.perf_counter()
    res = run_many(specs, jobs or os.cpu_count() or 1, progress, "sweep", engine=engine,
                   address=address)
    results = [res[s["name"]] for s in specs]
    table = cell_table(results, specs)
    doc = {"scenario": scenario, "episodes": episodes, "seeds": list(seeds),
           "algos": list(algos), "grid": [{"key": k, "values": v} for k, v in axes],
           "sets": list(sets), "dqn_budget": dqn_budget, "elapsed_s": time.perf_counter() - t0,
           "table": table, "runs": [{k: r[k] for k in ("name", "algo", "seed", "path",
                                                        "summary")} for r in results]}
    write_text(out / "results.json", json.dumps(doc, indent=2, default=json_default) + "\n")
    md = (f"# Sweep on {scenario}\n\nSeeds {_seed_text(seeds)}, at most {episodes} episodes "
          f"(DQN: {dqn_budget} env steps), stop at convergence.  Fixed settings: "
          f"{', '.join(sets) or 'none'}.{dqn_note(algos, axes)}\n\n" + format_table(table) + "\n")
    write_text(out / "SWEEP.md", md)
    return doc


def dqn_note(algos, axes) -> str:
    """' DQN ignores KEY: ...' for the grid axes a DQN cell leaves out (else '')."""
    ignored = [k for k, v in axes if not dqn_reads(f"{k}={v[0]}")]
    if "dqn" not in algos or not ignored:
        return ""
    return (f"  DQN ignores {', '.join(ignored)} (the ELM learners' settings): its cells "
            f"leave {'it' if len(ignored) == 1 else 'them'} out and run once.")


def _seed_text(seeds) -> str:
    seeds = list(seeds)
    if seeds and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]}"
    return ", ".join(map(str, seeds))


# ------------------------------------------------------------------------------ CLI

def _cmd_sweep(args):
    doc = sweep(args.algo or ["q-oselm"], args.scenario, args.episodes, parse_seeds(args.seeds),
                args.grid, args.set, args.out, args.jobs, not args.quiet, args.dqn_budget,
                args.engine, args.address)
    print(format_table(doc["table"]))
    note = dqn_note(doc["algos"], [(a["key"], a["values"]) for a in doc["grid"]])
    if note:
        print(note.strip())
    print(f"wrote {Path(args.out) / 'results.json'} and {Path(args.out) / 'SWEEP.md'}")
    return 0


def register_cli(sub, parser_class):
    from .. import argtypes
    from .executor import add_engine_args

    pos_int = argtypes.integer(1)
    p = sub.add_parser("sweep", help="a grid of settings over many seeds, with the "
                                     "optimal / near / sub / failure table")
    p.add_argument("--algo", action="append", choices=SWEEP_ALGOS,
                   help="learner (repeatable; default q-oselm); dqn needs the 'bench' extra")
    p.add_argument("--scenario", default="paper_pso14", help="scenario (default: %(default)s)")
    p.add_argument("--episodes", type=pos_int, default=30,
                   help="training episodes at most (default: %(default)s)")
    p.add_argument("--seeds", default="100-111",
                   help="seeds: N-M or a comma list (default: %(default)s, tuning seeds)")
    p.add_argument("--grid", action="append", metavar="KEY=V1,V2",
                   help="one axis of the grid, e.g. env.influence=1.0,0.3 (repeatable)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a setting for every cell (repeatable; default: none)")
    p.add_argument("--out", default="runs/sweep", help="output folder (default: %(default)s)")
    p.add_argument("--jobs", type=pos_int, help="parallel processes (default: all cores)")
    p.add_argument("--dqn-budget", type=pos_int, default=60_000,
                   help="DQN training env steps at most (default: %(default)s)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_engine_args(p)
    p.set_defaults(func=_cmd_sweep)
