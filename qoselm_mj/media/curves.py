"""Learning curves of one or several runs (return, greedy success, greedy path error,
epsilon) against training episodes and against training environment steps; several runs
of one configuration as a median with an inter-quartile band.  For the HTML report: a
run here is the report's loaded run (``cfg``, ``rows``, ``name``, ``series(key)``,
``episodes``, ``env_steps``).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

SUCCESS_WINDOW = 5  # episodes in the rolling greedy-success rate


def flatten_config(cfg: dict, prefix: str = "") -> list[tuple[str, object]]:
    """A configuration as ("section.key", value) pairs."""
    out = []
    for k, v in cfg.items():
        if isinstance(v, dict):
            out += flatten_config(v, f"{prefix}{k}.")
        else:
            out.append((f"{prefix}{k}", v))
    return out


def _png(fig) -> bytes:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return buf.getvalue()


def _rolling(x: np.ndarray, w: int) -> np.ndarray:
    out = np.empty(len(x))
    for i in range(len(x)):
        out[i] = np.mean(x[max(0, i - w + 1):i + 1])
    return out


# Settings that do not make two runs a different configuration (the seeds and budgets
# of one experiment).
GROUP_IGNORE = ("seed", "episodes", "train.tensorboard", "train.init_from",
                "train.arena_seed")
PANELS = (("return", "return"), ("greedy_success", "greedy success"),
          ("greedy_path_error", "greedy path error (%)"), ("epsilon", "epsilon"))
GRID_POINTS = 200


def config_groups(runs: list) -> list[tuple[str, list]]:
    """Runs grouped by configuration (all settings but GROUP_IGNORE), in first-seen order,
    each with a short label naming what tells the groups apart."""
    keyed: dict = {}
    for r in runs:
        key = tuple((k, repr(v)) for k, v in flatten_config(r.cfg) if k not in GROUP_IGNORE)
        keyed.setdefault(key, []).append(r)
    def base(key):
        c = keyed[key][0].cfg
        return f"{c.get('algo')} {Path(str(c.get('scenario'))).stem}"

    out = []
    for key in keyed:
        # Settings named only where algorithm and scenario do not tell groups apart.
        alike = [dict(k) for k in keyed if base(k) == base(key)]
        d = dict(key)
        differ = sorted(n for n in d if len({a.get(n) for a in alike}) > 1)
        extra = [f"{k.split('.')[-1]}={d[k]}" for k in differ[:3]]
        out.append((base(key) + (" " + ", ".join(extra) if extra else ""), keyed[key]))
    return out


def _panel_values(r, key: str) -> np.ndarray:
    v = r.series(key)
    if key == "greedy_success":
        return _rolling(np.where(np.isnan(v), 0.0, v), SUCCESS_WINDOW)
    if key == "greedy_path_error":
        return 100 * v
    return v


def _on_grid(x: np.ndarray, y: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """y of the last episode finished by each grid point (NaN before the first and after
    the run's end): learning curves against environment steps, step-wise."""
    idx = np.searchsorted(x, grid, side="right") - 1
    out = np.where(idx >= 0, y[np.clip(idx, 0, None)], np.nan)
    out[grid > x[-1]] = np.nan
    return out


def _band(ax, x, ys, color, label):
    """Median and inter-quartile band over runs (rows of ys; NaN = run not there)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns
        q1, med, q3 = np.nanpercentile(ys, [25, 50, 75], axis=0)
    few = np.isfinite(ys).sum(axis=0) < (len(ys) + 1) // 2  # where most runs have ended
    q1[few] = med[few] = q3[few] = np.nan
    ax.fill_between(x, q1, q3, color=color, alpha=0.2, lw=0)
    ax.plot(x, med, color=color, lw=1.8, label=label)


def curves_png(runs: list) -> bytes:
    """Learning curves against training episodes (left) and training environment steps
    (right): return, greedy success (mean of the last 5), greedy path error, epsilon.
    One run: its training and greedy returns.  Several runs: one line per run, and for
    several runs of one configuration their median with the inter-quartile band."""
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    fig = Figure(figsize=(12.0, 9.5))
    axes = fig.subplots(len(PANELS), 2, sharex="col")
    many = len(runs) > 1
    groups = config_groups(runs) if many else [("", runs)]
    for k, (label, members) in enumerate(groups):
        color = f"C{k % 10}"
        for col in (0, 1):
            for row, (key, _) in enumerate(PANELS):
                ax = axes[row, col]
                if not many:
                    r = members[0]
                    x = r.episodes if col == 0 else r.env_steps
                    if key == "return":
                        ax.plot(x, r.series("return"), color="0.6", label="training episode")
                        ax.plot(x, r.series("greedy_return"), color="C3",
                                label="greedy evaluation")
                    elif key == "greedy_success":
                        ax.plot(x, _panel_values(r, key), color="C2",
                                label=f"mean of last {SUCCESS_WINDOW}")
                        ax.plot(x, r.series(key), "o", ms=3, color="C2", alpha=0.5,
                                label="per episode")
                    else:
                        ax.plot(x, _panel_values(r, key), "o-" if key != "epsilon" else "-",
                                ms=3, color="C0" if key != "epsilon" else "C4")
                    continue
                pkey = "greedy_return" if key == "return" else key
                single = len(members) == 1
                for r in members:
                    x = r.episodes if col == 0 else r.env_steps
                    ax.plot(x, _panel_values(r, pkey), color=color, lw=1.0 if single else 0.6,
                            alpha=1.0 if single else 0.3, label=label if single else None,
                            marker="o" if key == "greedy_path_error" and single else None,
                            ms=3)
                if single:
                    continue
                if col == 0:
                    n = max(len(r.rows) for r in members)
                    grid = np.arange(1, n + 1)
                    ys = [_on_grid(r.episodes.astype(float), _panel_values(r, pkey),
                                   grid.astype(float)) for r in members]
                else:
                    top = max(int(r.env_steps[-1]) for r in members)
                    grid = np.linspace(0, top, GRID_POINTS)
                    ys = [_on_grid(r.env_steps.astype(float), _panel_values(r, pkey), grid)
                          for r in members]
                _band(ax, grid, np.array(ys), color,
                      f"{label}: median, quartiles of {len(members)} runs")
        if not many:
            conv = members[0].summary["converged_at"]
            if conv is not None:
                steps = members[0].summary["env_steps_to_convergence"]
                for row in range(len(PANELS)):
                    axes[row, 0].axvline(conv, color="k", ls=":", lw=1)
                    axes[row, 1].axvline(steps, color="k", ls=":", lw=1)
    if not any(np.isfinite(r.series("greedy_path_error")).any() for r in runs):
        for ax in axes[2]:
            ax.text(0.5, 0.5, "no greedy episode has reached the goal yet", ha="center",
                    va="center", transform=ax.transAxes, color="0.4")
    for row, (key, ylabel) in enumerate(PANELS):
        axes[row, 0].set_ylabel("greedy return" if key == "return" and many else ylabel)
        if key == "greedy_success":
            for ax in axes[row]:
                ax.set_ylim(-0.05, 1.05)
    axes[-1, 0].xaxis.set_major_locator(MaxNLocator(integer=True))
    axes[-1, 0].set_xlabel("training episode" + ("" if many else
                                                 "  (dotted: converged)"))
    axes[-1, 1].set_xlabel("training environment steps")
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
    for ax in axes[:, 0]:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    return _png(fig)


# ------------------------------------------------------------------------------ video
