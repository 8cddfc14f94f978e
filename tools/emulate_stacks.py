"""Emulate other machines on this one and see where their runs part (README, "Reproducibility").

    python tools/emulate_stacks.py run OUT --stacks ref,haswell,sandybridge --algos td,q-oselm \
        --seeds 0-11 [--python mujoco401=/path/to/other/venv/bin/python] [--jobs 2]
    (--algos: td, q-oselm, pso-elm (= pso10), pso14, fig13: the protocols in RUNS)
    python tools/emulate_stacks.py report OUT [--json]

Each stack is this machine with other numerical code paths forced by environment variables:
OpenBLAS's kernel (OPENBLAS_CORETYPE), numpy's SIMD dispatch (NPY_DISABLE_CPU_FEATURES)
and glibc's libm variants (GLIBC_TUNABLES), alone and in the combinations a real older CPU
has; a stack named after a --python entry runs another interpreter (e.g. a virtual
environment with another MuJoCo).  `run` trains the same seeded runs under each stack
(OUT/STACK/ALGO_sSEED, finished ones are kept); `report` trace-diffs every run against the
`ref` stack's run of the same seed (first differing episode, step and quantity; first
differing action) and compares the outcomes: convergence episode and path error, per seed,
and their medians per stack.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import statistics
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

AVX2 = "X86_V4 AVX512_ICL AVX512_SPR"  # numpy: no AVX-512 targets (an AVX2 machine)
SSE42 = "X86_V3 " + AVX2  # numpy: baseline only (x86-64-v2)
NO_FMA = "glibc.cpu.hwcaps=-AVX2,-FMA"  # glibc's libm without its FMA variants

STACKS = {
    "ref": {},
    "blas_haswell": {"OPENBLAS_CORETYPE": "Haswell"},
    "blas_sandybridge": {"OPENBLAS_CORETYPE": "Sandybridge"},
    "blas_nehalem": {"OPENBLAS_CORETYPE": "Nehalem"},
    "blas_prescott": {"OPENBLAS_CORETYPE": "Prescott"},
    "numpy_avx2": {"NPY_DISABLE_CPU_FEATURES": AVX2},
    "numpy_sse42": {"NPY_DISABLE_CPU_FEATURES": SSE42},
    "libm_nofma": {"GLIBC_TUNABLES": NO_FMA},
    # What a whole other CPU changes at once.
    "haswell": {"OPENBLAS_CORETYPE": "Haswell", "NPY_DISABLE_CPU_FEATURES": AVX2},
    "sandybridge": {"OPENBLAS_CORETYPE": "Sandybridge", "NPY_DISABLE_CPU_FEATURES": SSE42,
                    "GLIBC_TUNABLES": NO_FMA},
}

RUNS = {  # the Table 1 / sec. 4.2 protocol of `reproduce`
    "td": ["--algo", "td", "--scenario", "paper_fig7", "--episodes", "200"],
    "q-oselm": ["--algo", "q-oselm", "--scenario", "paper_fig7", "--episodes", "30"],
    "pso-elm": ["--algo", "pso-elm", "--scenario", "paper_pso10", "--episodes", "30",
                "--set", "agent.n_particles=70"],  # = pso10
    "pso14": ["--algo", "pso-elm", "--scenario", "paper_pso14", "--episodes", "30",
              "--set", "agent.n_particles=80"],
    # Fig. 13: all 15 episodes (its accuracy after k episodes), no stop at convergence.
    "fig13": ["--algo", "pso-elm", "--scenario", "paper_fig7", "--episodes", "15",
              "--set", "agent.n_particles=70"],
}
NO_STOP = {"fig13"}


def _seeds(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def _one(out: Path, stack: str, algo: str, seed: int, pythons: dict) -> None:
    run = out / stack / f"{algo}_s{seed}"
    status = run / "status.json"
    if status.is_file() and json.loads(status.read_text()).get("complete"):
        return
    env = dict(os.environ, **STACKS.get(stack, {}))
    py = pythons.get(stack, sys.executable)
    stop = [] if algo in NO_STOP else ["--set", "train.stop_on_convergence=true"]
    cmd = [py, "-m", "qoselm_mj.cli", "train", *RUNS[algo], *stop, "--seed", str(seed),
           "--out", str(run), "--quiet", "--force"]
    r = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True)
    if r.returncode:
        print(f"{stack} {algo} s{seed}: {r.stderr.strip()}", file=sys.stderr)


def cmd_run(a) -> int:
    pythons = dict(p.split("=", 1) for p in a.python)
    stacks = a.stacks.split(",")
    unknown = [s for s in stacks if s not in STACKS and s not in pythons]
    if unknown:
        sys.exit(f"unknown stacks {unknown}; known: {', '.join(STACKS)} and --python names")
    jobs = list(itertools.product(stacks, a.algos.split(","), _seeds(a.seeds)))
    with ThreadPoolExecutor(a.jobs) as ex:
        list(ex.map(lambda j: _one(Path(a.out), *j, pythons), jobs))
    return 0


def _where(w: dict | None) -> str:
    if not w:
        return "-"
    s = f"ep {w['episode']} {w['kind']} step {w['step']}"
    if w.get("ulps") is not None and w["ulps"] < 2 ** 20:
        s += f" ({w['ulps']} ulp)"
    return s


def _same(r: dict, ref: dict) -> bool:
    """Same convergence episode and path error (to 1e-9: poses an ulp apart measure paths
    an ulp apart)."""
    if r["converged_at"] != ref["converged_at"]:
        return False
    a, b = r["path_error"], ref["path_error"]
    return (a is None) == (b is None) and (a is None or abs(a - b) < 1e-9)


def cmd_report(a) -> int:
    from qoselm_mj.training import trace
    from qoselm_mj.training.rundir import RunDir
    from qoselm_mj.training.train import summarize

    out = Path(a.out)
    rows = []
    for ref in sorted((out / "ref").glob("*_s*")):
        algo, seed = ref.name.rsplit("_s", 1)
        tr = trace.trace_run(ref)
        for stack_dir in sorted(p for p in out.iterdir() if p.is_dir()):
            run = stack_dir / ref.name
            if not RunDir(run).status().get("complete"):
                continue  # not there, or still running
            s = summarize(RunDir(run).read_metrics())
            d = trace.diff(tr, trace.trace_run(run)) if stack_dir.name != "ref" else None
            rows.append({
                "algo": algo, "seed": int(seed), "stack": stack_dir.name,
                "converged_at": s["converged_at"], "path_error": s["path_error_at_convergence"],
                "identical": d is None or d["identical"],
                "first": None if d is None else d["first"],
                "first_action": None if d is None else d["first_per_quantity"].get("action"),
            })
    if a.json:
        print(json.dumps(rows, indent=2))
        return 0
    for r in rows:
        if r["stack"] == "ref":
            continue
        first = "identical" if r["identical"] else \
            f"first {r['first']['quantity']} at {_where(r['first'])}; first action at " \
            f"{_where(r['first_action'])}"
        ref = next(x for x in rows if x["stack"] == "ref" and x["algo"] == r["algo"]
                   and x["seed"] == r["seed"])
        same = _same(r, ref)
        print(f"{r['algo']:8} s{r['seed']:<3} {r['stack']:17} {first}; outcome "
              f"{'same' if same else 'differs'}")
    print()
    print("algo      stack             runs  same outcome  converged  median episode  "
          "median path error")
    for algo in sorted({r["algo"] for r in rows}):
        for stack in sorted({r["stack"] for r in rows if r["algo"] == algo},
                            key=lambda s: (s != "ref", s)):
            g = [r for r in rows if r["algo"] == algo and r["stack"] == stack]
            ref = {r["seed"]: r for r in rows if r["algo"] == algo and r["stack"] == "ref"}
            same = sum(_same(r, ref[r["seed"]]) for r in g)
            conv = [r["converged_at"] for r in g if r["converged_at"] is not None]
            errs = [100 * r["path_error"] for r in g if r["path_error"] is not None]
            med_c = f"{statistics.median(conv):.1f}" if conv else "-"
            med_e = f"{statistics.median(errs):.1f}%" if errs else "-"
            print(f"{algo:9} {stack:17} {len(g):4}  {same:12}  {len(conv):9}  {med_c:>14}  "
                  f"{med_e:>17}")
    return 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("out")
    r.add_argument("--stacks", default="ref,haswell,sandybridge")
    r.add_argument("--algos", default="td,q-oselm")
    r.add_argument("--seeds", default="0-11")
    r.add_argument("--python", action="append", default=[], metavar="NAME=PYTHON",
                   help="a stack that runs another interpreter (e.g. another MuJoCo)")
    r.add_argument("--jobs", type=int, default=2)
    r.set_defaults(func=cmd_run)
    q = sub.add_parser("report")
    q.add_argument("out")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_report)
    a = p.parse_args()
    return a.func(a)


if __name__ == "__main__":
    sys.exit(main())
