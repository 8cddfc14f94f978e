"""The machine and software stack a run ran on: what decides whether a rerun is bit for bit.

    prov = collect()          # {"python": "3.11.7 (CPython)", "mujoco": "4.1.0", ...}

A run's config.toml records it as its ``[provenance]`` table (beside the settings, never
one of them: RunDir.load_config leaves it out, RunDir.load_provenance reads it), and
``reproduce`` puts it in results.json and under REPORT.md's tables.  Every value is a
string, so the table is plain TOML.

What is recorded, and why (see README, "Reproducibility"): the versions of the packages
whose arithmetic a run executes (MuJoCo and dm_control for the physics, numpy and scipy
with their OpenBLAS builds for the learners), the BLAS kernel OpenBLAS chose for this CPU
(threadpoolctl), the CPU model and its SIMD flags (which numpy's SIMD dispatch and glibc's
libm variants depend on), numpy's active dispatch targets, the C library, Python, the
environment variables that change any of these, and the package's own version and commit.
"""

from __future__ import annotations

import functools
import os
import platform
import subprocess
from pathlib import Path

# Environment variables that change the numerics of a run (kernel choice, SIMD dispatch,
# libm variants).  Thread counts are not among them: training runs one BLAS thread (the
# blas entry says how many a library had when the record was made).
NUMERIC_ENV = ("OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES", "NPY_ENABLE_CPU_FEATURES",
               "GLIBC_TUNABLES", "MKL_CBWR", "MKL_ENABLE_INSTRUCTIONS")

# CPU flags that select code paths in numerical libraries (the full list is ~100 flags).
_SIMD_PREFIXES = ("sse", "ssse", "pni", "avx", "fma", "f16c", "amx", "sha_ni")

# Keys whose difference between two runs is expected to change results bit-wise; the others
# (CPU model string, OS kernel, commit) are informative.
NUMERIC_KEYS = ("mujoco", "dm_control", "numpy", "scipy", "blas", "numpy_simd", "libc",
                "cpu_flags", "environ")


def _version(dist: str) -> str:
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def _cpu() -> tuple[str, str]:
    """(model, SIMD flags) from /proc/cpuinfo on Linux; platform's guess elsewhere."""
    model, flags = "", []
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            info = {}
            for line in f:
                if not line.strip():
                    break  # the first processor is enough
                k, _, v = line.partition(":")
                info[k.strip()] = v.strip()
        model = info.get("model name", "")
        if "cpu family" in info and "model" in info:
            model += f" (family {info['cpu family']}, model {info['model']}, stepping " \
                     f"{info.get('stepping', '?')})"
        flags = [f for f in info.get("flags", "").split() if f.startswith(_SIMD_PREFIXES)]
    except OSError:
        pass
    return model or platform.processor() or platform.machine(), " ".join(sorted(flags))


def _numpy_simd() -> str:
    try:
        from numpy._core._multiarray_umath import (
            __cpu_baseline__,
            __cpu_dispatch__,
            __cpu_features__,
        )
    except ImportError:  # numpy < 2
        try:
            from numpy.core._multiarray_umath import (
                __cpu_baseline__,
                __cpu_dispatch__,
                __cpu_features__,
            )
        except ImportError:
            return "unknown"
    active = [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]
    return f"baseline {' '.join(__cpu_baseline__) or '-'}; dispatch {' '.join(active) or '-'}"


def _blas() -> str:
    """Each loaded BLAS: library, vendor, version, the kernel it chose, threads."""
    import numpy  # noqa: F401  (load both BLAS libraries before asking)
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_info

    out = []
    for lib in threadpool_info():
        if lib.get("user_api") != "blas":
            continue
        owner = Path(lib.get("filepath", "")).parent.name.replace(".libs", "") or "?"
        out.append(f"{owner}: {lib.get('internal_api')} {lib.get('version')} "
                   f"{lib.get('architecture', '?')}, {lib.get('num_threads')} thread"
                   f"{'s' if lib.get('num_threads') != 1 else ''}")
    return "; ".join(sorted(out)) or "none found"


@functools.lru_cache(maxsize=1)
def _commit() -> str:
    """The package's git commit (with '+modified' for uncommitted changes), if a checkout."""
    root = Path(__file__).resolve().parents[2]
    if not (root / ".git").exists():
        return ""
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"],
                              capture_output=True, text=True, timeout=10)
        if head.returncode != 0:
            return ""
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                                "--untracked-files=no", "--", "qoselm_mj", "models"],
                               capture_output=True, text=True, timeout=10)
        return head.stdout.strip() + ("+modified" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return ""


@functools.lru_cache(maxsize=1)
def _static() -> dict:
    import mujoco

    model, flags = _cpu()
    libc = " ".join(platform.libc_ver()).strip() or "unknown"
    commit = _commit()
    return {
        "qoselm_mj": _version("qoselm-mj") + (f" (git {commit})" if commit else ""),
        "python": f"{platform.python_version()} ({platform.python_implementation()})",
        "mujoco": mujoco.__version__,
        "dm_control": _version("dm_control"),
        "numpy": _version("numpy"),
        "scipy": _version("scipy"),
        "numpy_simd": _numpy_simd(),
        "cpu": model,
        "cpu_flags": flags,
        "libc": libc,
        "os": platform.platform(terse=False),
    }


def collect() -> dict[str, str]:
    """This process's machine and stack (BLAS threads as they are at the call)."""
    env = " ".join(f"{k}={os.environ[k]}" for k in NUMERIC_ENV if k in os.environ)
    return {**_static(), "blas": _blas(), "environ": env or "-"}


def differences(a: dict, b: dict, keys=NUMERIC_KEYS) -> dict[str, tuple]:
    """{key: (a's value, b's value)} for the numerically relevant keys that differ."""
    out = {}
    for k in keys:
        va, vb = a.get(k), b.get(k)
        if k == "blas":  # thread counts do not change a one-thread training run
            va, vb = _without_threads(va), _without_threads(vb)
        if va != vb:
            out[k] = (a.get(k), b.get(k))
    return out


def _without_threads(blas):
    if not isinstance(blas, str):
        return blas
    return "; ".join(part.rsplit(",", 1)[0] for part in blas.split("; "))


def note_resume(run, episodes_done: int) -> str | None:
    """On a resume: if this process's stack differs from the run's recorded one in a way
    that changes numerics, add a line saying so to the run's [provenance] and return a
    one-line warning (what follows may differ from an uninterrupted run); else None."""
    recorded = run.load_provenance()
    if not recorded:
        return None
    diff = differences(recorded, collect())
    if not diff:
        return None
    what = "; ".join(f"{k} {a!r} -> {b!r}" for k, (a, b) in diff.items())
    run.note_provenance(f"resumed_after_episode_{episodes_done}", what)
    return (f"qoselm-mj: warning: {run.path}: resumed on another stack ({what}); episodes "
            f"after {episodes_done} may differ from an uninterrupted run")


def format_lines(prov: dict) -> list[str]:
    """`key: value` lines in a fixed order (for REPORT.md and the CLI)."""
    order = ("qoselm_mj", "python", "mujoco", "dm_control", "numpy", "scipy", "blas",
             "numpy_simd", "cpu", "cpu_flags", "libc", "os", "environ")
    keys = [k for k in order if k in prov] + sorted(k for k in prov if k not in order)
    return [f"{k}: {prov[k]}" for k in keys]


def summarize_runs(provs: list[dict]) -> list[dict]:
    """Distinct stacks among runs' provenance tables: [{"runs": n, "provenance": p}, ...]
    (numerically relevant keys only; most runs first)."""
    groups: dict = {}
    for p in provs:
        key = tuple((k, p.get(k) if k != "blas" else _without_threads(p.get(k)))
                    for k in NUMERIC_KEYS)
        g = groups.setdefault(key, {"runs": 0, "provenance": {k: v for k, v in key}})
        g["runs"] += 1
    return sorted(groups.values(), key=lambda g: -g["runs"])
