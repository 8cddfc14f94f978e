"""How well converged runs keep what they learned (issue 17), from run directories' metrics.csv.

    python tools/keep_score.py DIR... [--json] [--runs]
    python tools/keep_score.py run --algo A [--scenario S] [--episodes E] [--seeds 100-119]
                                   [--set KEY=VALUE]... [--init-from DIR] [--name NAME]
                                   [--out OUT] [--jobs J]

`run` trains the runs the score reads, like `qoselm-mj sweep` but with NO stop at convergence
(sweep always stops there; Fig. 13 and the arena change do not): run directories
OUT/runs/NAME__sSEED (NAME defaults to the algorithm and the settings), reusing finished ones,
then prints the score of OUT.

DIR: a run directory (one with metrics.csv) or a folder holding run directories at any depth
(a sweep's --out folder, a reproduce folder).  Runs are grouped into settings by their
directory name without its seed suffix (`q-oselm__defaults__s103` -> `q-oselm__defaults`,
`fig13_qoselm_s3` -> `fig13_qoselm`).

Per run: the convergence episode (the first episode that ends 5 greedy successes in a row,
as train.py's stop rule), the later greedy evaluations (the episodes after it), how many of
them succeed and whether any fails ("failed again").
Per setting: runs, converged runs, the pooled share of later greedy evaluations that succeed
(the issue's ">= 97 %"), converged runs that failed again, the Fig. 13-style curve (the share
of runs whose greedy evaluation after k episodes succeeds) and its largest drop after it first
reaches 90 % (the largest fall from its running maximum from then on; the issue's "<= 5
points"), in percentage points.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import sys
from pathlib import Path

STREAK = 5  # greedy successes in a row that make a run converged (train.py's rule)


def greedy_column(path: Path) -> list[bool]:
    """The greedy_success column of a run's metrics.csv, one bool per episode in order."""
    with open(path / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    rows.sort(key=lambda r: int(r["episode"]))
    return [r["greedy_success"] not in ("", "0", "False", "false") for r in rows]


def convergence_episode(succ: list[bool], streak: int = STREAK) -> int | None:
    """The 1-based episode that completes the first `streak` greedy successes in a row."""
    run = 0
    for i, s in enumerate(succ):
        run = run + 1 if s else 0
        if run >= streak:
            return i + 1
    return None


def run_score(succ: list[bool]) -> dict:
    conv = convergence_episode(succ)
    later = succ[conv:] if conv is not None else []
    return {"episodes": len(succ), "converged_at": conv, "later": len(later),
            "later_success": sum(later), "failed_again": conv is not None and not all(later)}


def curve(runs: list[list[bool]]) -> list[float]:
    """Share of runs whose greedy evaluation after k episodes succeeded, k = 1..shortest run."""
    k_max = min(len(r) for r in runs)
    return [sum(r[k] for r in runs) / len(runs) for k in range(k_max)]


def largest_drop_after(c: list[float], level: float = 0.9) -> float | None:
    """Largest fall of the curve below its running maximum after it first reaches `level`
    (None if it never does)."""
    first = next((i for i, v in enumerate(c) if v >= level - 1e-12), None)
    if first is None:
        return None
    top, drop = c[first], 0.0
    for v in c[first:]:
        top = max(top, v)
        drop = max(drop, top - v)
    return drop


def setting_of(run_dir: Path) -> str:
    return re.sub(r"_+s\d+$", "", run_dir.name)


def find_runs(paths) -> dict[str, list[Path]]:
    found: dict[str, list[Path]] = {}
    for p in map(Path, paths):
        dirs = [p] if (p / "metrics.csv").is_file() else sorted(
            m.parent for m in p.rglob("metrics.csv"))
        for d in dirs:
            found.setdefault(setting_of(d), []).append(d)
    return found


def score(paths) -> dict:
    out = {}
    for name, dirs in sorted(find_runs(paths).items()):
        cols = {d.name: greedy_column(d) for d in dirs}
        per = {k: run_score(v) for k, v in cols.items()}
        conv = [s for s in per.values() if s["converged_at"] is not None]
        later = sum(s["later"] for s in conv)
        c = curve(list(cols.values()))
        out[name] = {
            "runs": len(per), "converged": len(conv),
            "later_evals": later,
            "later_success_share": sum(s["later_success"] for s in conv) / later if later else None,
            "failed_again": sum(s["failed_again"] for s in conv),
            "ever_greedy_success": sum(any(v) for v in cols.values()),
            "curve": c, "largest_drop_after_90": largest_drop_after(c),
            "per_run": per,
        }
    return out


def _pct(x):
    return "-" if x is None else f"{100 * x:.1f}"


def run(argv) -> int:
    """Train algo x seeds on a scenario with the --set settings and no early stop."""
    from qoselm_mj.experiments.runs import make_spec, run_many, slug
    from qoselm_mj.experiments.sweep import parse_seeds

    ap = argparse.ArgumentParser(prog="keep_score.py run")
    ap.add_argument("--algo", required=True)
    ap.add_argument("--scenario", default="paper_fig7")
    ap.add_argument("--episodes", type=int, default=15)
    ap.add_argument("--seeds", default="100-119")
    ap.add_argument("--set", action="append", default=[], dest="sets")
    ap.add_argument("--init-from", default="",
                    help="a run directory to start each seed from; {seed} is the seed "
                         "(the arena change: --init-from OUT/runs/pso10_s{seed})")
    ap.add_argument("--name", default="")
    ap.add_argument("--out", default="runs/keep")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args(argv)
    name = a.name or f"{a.algo}__{slug(' '.join(a.sets))}"
    out = Path(a.out)
    def sets(seed):
        if not a.init_from:
            return a.sets
        return a.sets + [f'train.init_from="{a.init_from.format(seed=seed)}"']

    specs = [make_spec(out, f"{name}__s{s}", a.algo, a.scenario, a.episodes, s, sets(s))
             for s in parse_seeds(a.seeds)]
    run_many(specs, a.jobs, progress=False, desc=name)
    return main([str(out / "runs" / f"{name}__s{s}") for s in parse_seeds(a.seeds)])


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["run"]:
        return run(argv[1:])
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+")
    ap.add_argument("--json", action="store_true", help="print the full result as JSON")
    ap.add_argument("--runs", action="store_true", help="also print one line per run")
    a = ap.parse_args(argv)
    missing = [d for d in a.dirs if not Path(d).exists()]
    if missing:
        print(f"keep_score: {missing[0]}: no such file or folder", file=sys.stderr)
        return 2
    res = score(a.dirs)
    if not res:
        print(f"keep_score: no metrics.csv under {' '.join(a.dirs)}", file=sys.stderr)
        return 2
    if a.json:
        print(json.dumps(res, indent=1))
        return 0
    print("| setting | runs | converged | ever greedy success | later evals succeed % "
          "| failed again | curve % (after k episodes) | largest drop after 90 % (points) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for name, r in res.items():
        cv = " ".join(f"{100 * v:.0f}" for v in r["curve"])
        print(f"| {name} | {r['runs']} | {r['converged']} | {r['ever_greedy_success']} | "
              f"{_pct(r['later_success_share'])} ({r['later_evals']}) | {r['failed_again']} | "
              f"{cv} | {_pct(r['largest_drop_after_90'])} |")
        if a.runs:
            for k, s in r["per_run"].items():
                print(f"    {k}: converged at {s['converged_at']}, later {s['later_success']}"
                      f"/{s['later']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
