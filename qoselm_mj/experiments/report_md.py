"""REPORT.md for `qoselm-mj reproduce`: the paper's numbers beside ours, and plots."""

from __future__ import annotations

from pathlib import Path


def _pct(x, digits=1):
    return "-" if x is None else f"{100 * x:.{digits}f}%"


def _num(x, digits=1):
    return "-" if x is None else f"{x:.{digits}f}"


def _q(stats, key="median", pct=False):
    if not stats:
        return "-"
    f = _pct if pct else _num
    return f"{f(stats[key])} [{f(stats['q1'])}, {f(stats['q3'])}]"


def _save(fig, path: Path) -> None:
    from ..fileio import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")


def _plots(out: Path, doc: dict) -> dict:
    """Draw the plots of the experiments present in results.json under OUT/plots; returns
    {experiment: path relative to OUT}."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ex = doc["experiments"]
    pdir = out / "plots"
    pdir.mkdir(exist_ok=True)
    made = {}
    for name, draw, file in (("fig13", _plot_fig13, "fig13_accuracy.png"),
                             ("adapt", _plot_adapt, "adapt_curve.png"),
                             ("table1", _plot_table1, "table1.png")):
        if name in ex:
            fig = draw(plt, ex[name])
            fig.tight_layout()
            _save(fig, pdir / file)
            plt.close(fig)
            made[name] = f"plots/{file}"
    return made


def _plot_fig13(plt, f: dict):
    """Fig. 13: greedy success after k episodes beside the paper's points, and the
    networks' training precision."""
    k = list(range(1, f["episodes"] + 1))
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 3.6))
    ax.plot(k, [100 * v for v in f["q-oselm"]], "o-", label="Q-OSELM (ours)")
    ax.plot(k, [100 * v for v in f["pso-elm"]], "s-", label="PSO-ELM (ours)")
    p = f["paper"]
    ax.plot([p["after"]], [100 * p["q-oselm"]], "kx", ms=10, label="paper, Q-OSELM")
    ax.plot([p["after"]], [100 * p["pso-elm"]], "k+", ms=12, label="paper, PSO-ELM")
    ax.set_xlabel("training episodes")
    ax.set_ylabel("greedy success (% of runs)")
    ax.set_ylim(-5, 105)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    prec = f.get("training_precision", {})
    for algo, mark in (("q-oselm", "o-"), ("pso-elm", "s-")):
        v = prec.get(algo) or []
        bx.plot([kk for kk, x in zip(k, v) if x is not None],
                [x for x in v if x is not None], mark, label=algo)
    bx.set_xlabel("training episodes")
    bx.set_ylabel("training precision\n(R$^2$ on own samples, median)")
    bx.grid(alpha=0.3)
    bx.legend(fontsize=8)
    return fig


def _plot_adapt(plt, a: dict):
    """The arena change: greedy success and median path error after k episodes."""
    from matplotlib.ticker import MaxNLocator

    k = [c["after_episodes"] for c in a["curve"]]
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.plot([0] + k, [100 * a["before_success_rate"]] + [100 * c["greedy_success_rate"]
                                                           for c in a["curve"]], "o-",
            label="greedy success (% of runs)")
    errs = [c["median_path_error"] for c in a["curve"]]
    ax2 = ax.twinx()
    ax2.plot([kk for kk, e in zip(k, errs) if e is not None],
             [100 * e for e in errs if e is not None], "s--", color="C1",
             label="median path error (%)")
    ax.set_xlabel("training episodes in the changed arena (paper_pso14)")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel("greedy success (%)")
    ax2.set_ylabel("path error (%)")
    ax.set_ylim(-5, 105)
    ax.grid(alpha=0.3)
    h1, l1 = ax.get_legend_handles_labels()  # one legend inside the axes, clear of
    h2, l2 = ax2.get_legend_handles_labels()  # the axis labels
    ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="lower center", ncol=2,
              bbox_to_anchor=(0.5, 1.0))  # above the plot: over no data, no label
    return fig


def _plot_table1(plt, t: dict):
    """Table 1: convergence episodes and path errors of TD and Q-OSELM as box plots."""
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.4))
    for ax, key, label in ((axes[0], "converged_at", "convergence episode"),
                           (axes[1], "path_error", "path error (%)")):
        data, names, empty = [], [], []
        for algo in ("td", "q-oselm"):
            vals = [r[key] for r in t[algo]["per_run"] if r[key] is not None]
            if key == "path_error":
                vals = [100 * v for v in vals]
            data.append(vals or [float("nan")])
            names.append(algo)
            if not vals:
                empty.append(len(names))
        ax.boxplot(data, tick_labels=names) if _has_tick_labels() else ax.boxplot(data, labels=names)
        for pos in empty:  # an empty box says why
            n = t[names[pos - 1]]["runs"]
            ax.text(pos, 0.5, f"no run converged\n(0 of {n})", ha="center", va="center",
                    fontsize=9, color="#a33", transform=ax.get_xaxis_transform())
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    return fig


def _has_tick_labels():
    import inspect

    import matplotlib.axes

    return "tick_labels" in inspect.signature(matplotlib.axes.Axes.boxplot).parameters


def write_report_md(out: Path, doc: dict) -> None:
    """REPORT.md in `out`: one section per experiment in `doc["experiments"]` (a reproduce
    results.json document), in this order, then the settings, costs and stack."""
    from ..fileio import write_text

    ex = doc["experiments"]
    plots = _plots(out, doc)
    L = _head_section(doc)
    if "table1" in ex:
        L += _table1_section(ex["table1"], plots)
    for key, title in (("pso10", "Sec. 4.2, phase 1: PSO-ELM, 10 obstacles, 70 particles"),
                       ("pso14", "Sec. 4.2, phase 2: PSO-ELM, 14 obstacles, 80 particles")):
        if key in ex:
            L += _pso_section(ex[key], title, ex.get("adapt") if key == "pso14" else None)
    if "adapt" in ex:
        L += _adapt_section(ex["adapt"], plots)
    if "fig13" in ex:
        L += _fig13_section(ex["fig13"], plots)
    if "heldout" in ex:
        L += _heldout_section(ex["heldout"])
    if "hand" in ex:
        L += _hand_section(ex["hand"])
    if "dqn" in ex:
        L += _dqn_section(ex["dqn"])
    if "ablate" in ex:
        L += _ablate_section(ex["ablate"])
    if "learners" in ex:
        L += _learners_section(ex["learners"])
    L += _settings_section(doc["settings"])
    L += _cost_section(doc)
    L += _stack_section(doc)
    write_text(out / "REPORT.md", "\n".join(L))


def _head_section(doc: dict) -> list[str]:
    """The title, what the report is, and the definitions of its terms."""
    L = ["# Reproduction of the paper's experiments", ""]
    L += ["Generated by `qoselm-mj reproduce`; every number is in `results.json`, every run "
          "is a run directory under `runs/` (render or report any of them).", ""]
    L += ["## Definitions", ""] + [f"* **{k}**: {v}" for k, v in doc["definitions"].items()]
    return L + [""]


def _table1_section(t: dict, plots: dict) -> list[str]:
    """`reproduce table1`: TD vs Q-OSELM beside the paper's Table 1."""
    p = t["paper"]
    L = ["## Table 1: TD vs Q-OSELM on paper_fig7", "",
         f"{t['td']['runs']} runs each (seeds 0..{t['td']['runs'] - 1}); budgets "
         f"{t['budgets']['td']} (TD) and {t['budgets']['q-oselm']} (Q-OSELM) episodes. "
         "Median [quartiles] over converged runs.", "",
         "| algorithm | paper iterations | ours: converged at | paper error | ours: path "
         "error | converged / runs |",
         "| --- | --- | --- | --- | --- | --- |"]
    for algo, name in (("td", "TD"), ("q-oselm", "Q-OSELM")):
        g = t[algo]
        L.append(f"| {name} | {p[algo]['iterations']} | {_q(g['converged_at'])} | "
                 f"{_pct(p[algo]['path_error'])} | {_q(g['path_error'], pct=True)} | "
                 f"{g['converged']} / {g['runs']} |")
    if "table1" in plots:
        L += ["", f"![Table 1]({plots['table1']})"]
    return L + [""]


def _pso_section(g: dict, title: str, adapt: dict | None) -> list[str]:
    """`reproduce pso10` / `pso14`: PSO-ELM's outcome counts beside the paper's; adapt:
    the `adapt` experiment, whose continued agents get a row under pso14."""
    p = g["paper"]
    mean = g["converged_at"]["mean"] if g["converged_at"] else None
    fg = g.get("first_greedy_success")
    L = [f"## {title}", "",
         f"{g['runs']} runs on {g['scenario']}, budget {g['budget']} episodes.", "",
         "| | optimal (<= 5%) | near-optimal (<= 20%) | sub-optimal | failure | mean "
         "convergence episode | first greedy success (median) |",
         "| --- | --- | --- | --- | --- | --- | --- |",
         f"| paper ({p['runs']} runs) | {p['optimal']} | {p['near_optimal']} | - | "
         f"{p['failure']} | {p.get('mean_iterations', '-')} | - |",
         f"| ours ({g['runs']} runs) | {g['optimal']} | {g['near_optimal']} | "
         f"{g['sub_optimal']} | {g['failures']} | {_num(mean)} | "
         f"{_num(fg['median'] if fg else None)} |"]
    if adapt is not None:
        c = adapt["converged"]
        cm = c["converged_at"]["mean"] if c["converged_at"] else None
        cf = c.get("first_greedy_success")
        L.append(f"| ours, continued from the pso10 agents ({c['runs']} runs, "
                 f"{adapt['episodes']} episodes) | {c['optimal']} | "
                 f"{c['near_optimal']} | {c['sub_optimal']} | {c['failures']} | "
                 f"{_num(cm)} | {_num(cf['median'] if cf else None)} |")
    return L + [""]


def _adapt_section(a: dict, plots: dict) -> list[str]:
    """`reproduce adapt` (Figs. 10-12): the pso10 agents continued on paper_pso14."""
    L = ["## Figs. 10-12: changing the arena (paper_pso10 -> paper_pso14)", "",
         f"{a['runs']} PSO-ELM agents trained on paper_pso10 continue training on "
         "paper_pso14.  Paper: fails at first, near-optimal after 3 episodes, optimal "
         "after 6.", "",
         f"Before any episode in the new arena, greedy success: "
         f"{_pct(a['before_success_rate'], 0)} of runs.", "",
         "| episodes in new arena | greedy success | median path error | optimal | "
         "near-optimal |", "| --- | --- | --- | --- | --- |"]
    for c in a["curve"]:
        L.append(f"| {c['after_episodes']} | {_pct(c['greedy_success_rate'], 0)} | "
                 f"{_pct(c['median_path_error'])} | {c['optimal']} | {c['near_optimal']} |")
    if "adapt" in plots:
        L += ["", f"![adaptation]({plots['adapt']})"]
    return L + [""]


def _fig13_section(f: dict, plots: dict) -> list[str]:
    """`reproduce fig13`: greedy accuracy (and training R^2) after k episodes."""
    p = f["paper"]
    L = ["## Fig. 13: accuracy against training episodes (paper_fig7)", "",
         f"{f['runs']} runs per algorithm, {f['episodes']} episodes each, no early stop. "
         f"Paper: after {p['after']} episodes PSO-ELM {_pct(p['pso-elm'], 0)}, Q-OSELM "
         f"{_pct(p['q-oselm'], 0)}.", "",
         "| after k episodes | " + " | ".join(str(k) for k in range(1, f["episodes"] + 1))
         + " |", "| --- " * (f["episodes"] + 1) + "|",
         "| Q-OSELM | " + " | ".join(_pct(v, 0) for v in f["q-oselm"]) + " |",
         "| PSO-ELM | " + " | ".join(_pct(v, 0) for v in f["pso-elm"]) + " |"]
    prec = f.get("training_precision")
    if prec:
        L += ["| Q-OSELM training precision (R^2) | "
              + " | ".join(_num(v, 3) for v in prec["q-oselm"]) + " |",
              "| PSO-ELM training precision (R^2) | "
              + " | ".join(_num(v, 3) for v in prec["pso-elm"]) + " |"]
    if "fig13" in plots:
        L += ["", f"![Fig. 13]({plots['fig13']})"]
    return L + [""]


def _heldout_section(h: dict) -> list[str]:
    """`reproduce heldout`: greedy success on arenas never used in training."""
    L = ["## Beyond the paper: generalisation to unseen arenas", "",
         f"Trained on a new random arena ({h['obstacles']} boxes) every episode, then "
         f"evaluated greedily on {h['eval_arenas']} arenas from seeds {h['eval_seeds']}, "
         "never used in training.", "",
         "| algorithm | seed | training episodes | success | collisions | median path "
         f"error | success on the {len(h.get('hand_arenas', []))} hand-made arenas |",
         "| --- | --- | --- | --- | --- | --- | --- |"]
    for algo, rows in h["algos"].items():
        for r in rows:
            pe = r["path_error"]["median"] if r["path_error"] else None
            L.append(f"| {algo} | {r['seed']} | {r['train_episodes']} | "
                     f"{_pct(r['success_rate'], 0)} | {_pct(r['collision_rate'], 0)} | "
                     f"{_pct(pe)} | {_pct(r.get('hand_success_rate'), 0)} |")
    return L + [""]


def _hand_section(h: dict) -> list[str]:
    """`reproduce hand`: the hand-made arenas learned from scratch, per reward option."""
    L = ["## Beyond the paper: hand-made arenas learned from scratch", "",
         f"Each of {', '.join(h['arenas'])} learned from scratch, {h['seeds']} seeds, at "
         f"most {h['episodes']} episodes, time limit {h['time_limit']:g} s; converged = 5 "
         "greedy successes in a row.  Reward options: " + "; ".join(
             f"{k}: {' '.join(v) or 'the paper reward'}" for k, v in h["rewards"].items())
         + ".", "",
         "| reward | algorithm | " + " | ".join(a.replace("hand_", "") for a in h["arenas"])
         + " | converged | ever reached the goal |",
         "| --- " * (len(h["arenas"]) + 4) + "|"]
    return L + _hand_rows(h) + [""]


def _hand_rows(h: dict) -> list[str]:
    """One table row per (reward, learner) of a hand-arena table: converged / runs per
    arena, the converged share and the share that ever reached the goal."""
    L = []
    for rname, algos in h["table"].items():
        for algo, t in algos.items():
            cells = [f"{t['per_arena'][a]['converged']}/{t['per_arena'][a]['runs']}"
                     for a in h["arenas"]]
            L.append(f"| {rname} | {algo} | " + " | ".join(cells) + f" | "
                     f"{_pct(t['converged_share'], 0)} | {_pct(t['succeeded_share'], 0)} |")
    return L


def _dqn_section(d: dict) -> list[str]:
    """`reproduce dqn`: each SB3 DQN seed beside the medians of Q-OSELM and TD."""
    L = ["## A standard deep-RL baseline: DQN (Stable-Baselines3) on paper_fig7", ""]
    if "skipped" in d:
        return L + [f"Skipped: {d['skipped']}", ""]
    L += ["Same actions, observations, reward and episode protocol.  Env steps and "
          "wall time up to the convergence episode (medians for our agents).", "",
          "| agent | runs converged | convergence episode | env steps | wall s | path "
          "error |", "| --- | --- | --- | --- | --- | --- |"]
    for r in d["dqn"]:
        L.append(f"| DQN seed {r['seed']} | {'yes' if r['converged'] else 'no'} | "
                 f"{r['converged_at_episode'] or '-'} | "
                 f"{r['env_steps_at_convergence_episode'] or '-'} | "
                 f"{_num(r['wall_s_at_convergence_episode'])} | "
                 f"{_pct(r['path_error_at_convergence'])} |")
    for algo in ("q-oselm", "td"):
        g = d[algo]
        L.append(f"| {algo} (median) | {g['converged']} / {g['runs']} | "
                 f"{_q(g['converged_at'])} | {_q(g['env_steps_to_convergence'], 'median')} | "
                 f"{_q(g['wall_s_to_convergence'])} | {_q(g['path_error'], pct=True)} |")
    return L + [""]


def _ablate_section(a: dict) -> list[str]:
    """`reproduce ablate`: what keeps greedy paths long, each cell beside pure pursuit."""
    L = ["## Beyond the paper: what keeps greedy paths long (ablation on paper_pso14)", "",
         f"Tuning seeds {a['seeds'][0]}-{a['seeds'][-1]}, at most {a['episodes']} episodes "
         f"(DQN: {a['dqn_budget']} env steps), stop at convergence.  Pursuit: pure pursuit "
         "of the shortest path with the same three actions under that cell's reward (its "
         "path error and discounted return from the start).  'Reward prefers' is the "
         "share of converged ELM runs whose (longer) greedy path earns at least pursuit's "
         "discounted return: there the reward, not the learner, keeps the path long.", "",
         "| setting | opt / near / sub / fail | mean conv. | median path error [IQR] | "
         "pursuit error | pursuit return | reward prefers |",
         "| --- | --- | --- | --- | --- | --- | --- |"]
    for c in a["cells"]:
        ca = c["converged_at"]
        pp = c["pursuit"]
        L.append(f"| {c['label']} | {c['optimal']} / {c['near_optimal']} / "
                 f"{c['sub_optimal']} / {c['failures']} | "
                 f"{_num(ca['mean'] if ca else None)} | {_q(c['path_error'], pct=True)} | "
                 f"{_pct(pp['path_error'])} | {_num(pp['discounted_return'], 2)} | "
                 f"{_pct(c['reward_prefers_learned'], 0)} |")
    return L + [""]


def _settings_section(s: dict) -> list[str]:
    """The reproduce settings the report was made with."""
    return ["## Settings", "", "```", *(f"{k} = {v}" for k, v in s.items()), "```", ""]


def _learners_section(x: dict) -> list[str]:
    """`reproduce learners`: the learners beyond the paper beside Q-OSELM."""
    L = ["## Beyond the paper: the new learners beside Q-OSELM", "",
         f"Learners {', '.join(x['algos'])}"
         + "".join(f"; {a} with {', '.join(v)}" for a, v in x.get("settings", {}).items())
         + "; stop at convergence; opt / near / sub / fail: "
         "path error <= 5 %, <= 20 %, more, not converged.", "",
         "| experiment | reward | learner | opt / near / sub / fail | mean conv. | "
         "median path error [IQR] |", "| --- | --- | --- | --- | --- | --- |"]
    for part, title in (("table1", f"paper_fig7 ({x['table1']['runs']} seeds, "
                                   f"{x['table1']['episodes']} episodes)"),
                        ("pso14", f"paper_pso14 ({x['pso14']['runs']} seeds, "
                                  f"{x['pso14']['episodes']} episodes)")):
        for rname, algos in x[part]["table"].items():
            for algo, g in algos.items():
                ca = g["converged_at"]
                L.append(f"| {title} | {rname} | {algo} | {g['optimal']} / {g['near_optimal']}"
                         f" / {g['sub_optimal']} / {g['failures']} | "
                         f"{_num(ca['mean'] if ca else None)} | {_q(g['path_error'], pct=True)} |")
    h = x["hand"]
    L += ["", f"Hand-made arenas from scratch, {h['seeds']} seeds each, at most {h['episodes']} "
          f"episodes, time limit {h['time_limit']:g} s: converged runs per arena.", "",
          "| reward | learner | " + " | ".join(a.replace("hand_", "") for a in h["arenas"])
          + " | converged | ever reached the goal |", "| --- " * (len(h["arenas"]) + 4) + "|"]
    return L + _hand_rows(h) + [""]


def _cost_section(doc: dict) -> list[str]:
    """What each experiment cost: its runs' own records, and this call's wall time."""
    cost = doc.get("cost") or {}
    if not cost:
        return []
    L = ["## What each experiment costs", "",
         "From the runs' records (metrics.csv): decisions are training and greedy-evaluation "
         "control steps, run seconds the sum of the runs' episode wall times (one core per "
         "run: CPU seconds on a quiet machine, more when the cores are shared); the last "
         "column is this call's wall time for the experiment (0 for reused runs).", "",
         "| experiment | runs | decisions | run seconds | share | ms per decision | "
         "wall s this call |", "| --- | --- | --- | --- | --- | --- | --- |"]
    total = sum(c["run_s"] for c in cost.values()) or 1.0
    for name, c in cost.items():
        ms = c.get("ms_per_decision")
        wall = c.get("elapsed_s_this_call")
        L.append(f"| {name} | {c['runs']} | {c['decisions']} | {c['run_s']:.0f} | "
                 f"{100 * c['run_s'] / total:.0f} % | {'-' if ms is None else f'{ms:.2f}'} | "
                 f"{'-' if wall is None else f'{wall:.0f}'} |")
    el, cpu = doc.get("elapsed_s_this_call"), doc.get("cpu_s_this_call")
    line = f"In all: {sum(c['run_s'] for c in cost.values()):.0f} run seconds"
    if el is not None:
        line += f"; this call {el:.0f} s of wall time with {doc.get('jobs')} jobs"
    if cpu is not None:
        line += f", {cpu:.0f} CPU seconds (this process and its workers)"
    return L + ["", line + ".", ""]


def _stack_section(doc: dict) -> list[str]:
    """The machine and software stack: the same stack reruns every number bit for bit."""
    from ..training.provenance import format_lines

    prov = doc.get("provenance")
    if not prov:
        return []
    L = ["## Machine and software stack", "",
         "Written on (results.json `provenance`; every run's config.toml has its own in "
         "`[provenance]`):", "", "```", *format_lines(prov), "```", ""]
    stacks = doc.get("run_stacks") or []
    n = sum(g["runs"] for g in stacks)
    if len(stacks) == 1:
        L += [f"All {n} runs under `runs/` were made on one stack"
              + (" (this one)." if _same_stack(stacks[0]["provenance"], prov) else
                 " (another one: " + _stack_words(stacks[0]["provenance"]) + ")."), ""]
    elif stacks:
        L += [f"The {n} runs under `runs/` were made on {len(stacks)} stacks (numbers from "
              "different stacks agree in distribution, not bit for bit):", ""]
        L += [f"* {g['runs']} run{'s' if g['runs'] != 1 else ''}: "
              f"{_stack_words(g['provenance'])}" for g in stacks] + [""]
    return L


def _same_stack(a: dict, b: dict) -> bool:
    from ..training.provenance import differences

    return not differences(a, b)


def _stack_words(p: dict) -> str:
    keys = ("mujoco", "dm_control", "numpy", "scipy", "blas", "numpy_simd", "libc")
    return ", ".join(f"{k} {p.get(k) or 'unrecorded'}" for k in keys)
