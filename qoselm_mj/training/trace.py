"""Trace digests of a run: what it did at every control step, to compare two machines' runs.

    qoselm-mj trace RUN [-o trace.json] [--json]   # a digest per episode and for the run
    qoselm-mj trace diff A B [--json]              # first differing episode, step, quantity

A run's episodes/NNNNNN.npz hold, for the training and the greedy episode, per control
step: the MuJoCo state (qpos, qvel), the reward, the agent's Q values of all actions at
each decision (the TD table row for TD) and the action.  Step t of an episode is, in the
order things happen: the state after t control steps (t = 0: the start), the reward of
the step that led there, then the Q values the agent chose action t with, and action t.
A trace is a sha256 digest of each of these per step, per episode and for the whole run,
so two runs are bit-identical exactly when their run digests are, and `trace diff` names
where they part: the first episode, kind (train / greedy), step and quantity that differ,
both values and their distance in units of the last place, and the first step at which
each quantity differs (physics first differing by an ulp, say, and an action 40 episodes
later).  A or B may be a run directory or a trace file written by `trace RUN -o`, so a
machine can send a small file instead of its run; values are shown where both are runs.
"""

from __future__ import annotations

import hashlib
import json
import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .rundir import RunDir, RunError

QUANTITIES = ("qpos", "qvel", "reward", "q", "action")  # their order within a step
KINDS = ("train", "greedy")
_OFFSET = {"reward": 1}  # reward row i belongs to step i + 1 (the step it led to)
FORMAT = "qoselm-mj trace 1"
_SHORT = 16  # hex digits kept per step


class TraceError(RunError):
    """A trace that cannot be made or read (one-line message)."""


# ------------------------------------------------------------------------------ digests

def _canonical(a: np.ndarray) -> np.ndarray:
    """The array in a byte order and width that do not depend on the machine."""
    if a.dtype.kind == "f":
        return np.ascontiguousarray(a, "<f8")
    if a.dtype.kind in "iub":
        return np.ascontiguousarray(a, "<i8")
    raise TraceError(f"cannot digest an array of dtype {a.dtype}")


def _digest_array(a: np.ndarray) -> str:
    c = _canonical(a)
    h = hashlib.sha256(f"{c.dtype.str}{c.shape}".encode())
    h.update(c.tobytes())
    return h.hexdigest()


def _step_digests(a: np.ndarray) -> list[str]:
    c = _canonical(a).reshape(len(a), -1)
    return [hashlib.sha256(row.tobytes()).hexdigest()[:_SHORT] for row in c]


@dataclass
class Trace:
    """A run's digests: episodes[n][kind] = {"steps", "outcome", "quantities": {q: {...}}}."""

    source: str
    episodes: dict = field(default_factory=dict)
    digests: dict = field(default_factory=dict)  # episode -> its digest
    provenance: dict = field(default_factory=dict)
    run: RunDir | None = None  # set when made from a run directory (values available)

    @property
    def digest(self) -> str:
        h = hashlib.sha256()
        for n in sorted(self.episodes):
            h.update(f"{n}:{self.digests[n]};".encode())
        return h.hexdigest()

    def to_json(self) -> dict:
        return {"format": FORMAT, "source": self.source, "digest": self.digest,
                "provenance": self.provenance,
                "episodes": [{"episode": n, "digest": self.digests[n], **self.episodes[n]}
                             for n in sorted(self.episodes)]}


def episode_trace(arrays: dict) -> tuple[dict, str]:
    """(per-kind trace, episode digest) of one episode's stored arrays."""
    out = {}
    h = hashlib.sha256()
    for kind in KINDS:
        if f"{kind}_action" not in arrays:
            continue
        qs = {}
        for q in QUANTITIES:
            a = arrays.get(f"{kind}_{q}")
            if a is None:
                continue  # a run made before Q values were stored
            qs[q] = {"digest": _digest_array(a), "steps": _step_digests(a)}
            h.update(f"{kind}.{q}:{qs[q]['digest']};".encode())
        outcome = str(arrays.get(f"{kind}_outcome", ""))
        h.update(f"{kind}.outcome:{outcome};".encode())
        out[kind] = {"steps": int(len(arrays[f"{kind}_action"])), "outcome": outcome,
                     "quantities": qs}
    return out, h.hexdigest()


def trace_run(path) -> Trace:
    """The trace of a run directory (from its stored trajectories)."""
    run = RunDir(path)
    run.load_config()  # a clear error for something that is not a run
    numbers = run.stored_episodes()
    if not numbers:
        raise TraceError(f"{run.path}: no stored trajectories (episodes/*.npz; the run has "
                         f"not finished an episode, or train.save_trajectories = false)")
    t = Trace(source=str(run.path), provenance=run.load_provenance(), run=run)
    for n in numbers:
        try:
            arrays = run.load_episode(n)
        except (OSError, ValueError) as e:
            raise TraceError(f"{run.episode_path(n)}: unreadable: {e}") from None
        t.episodes[n], t.digests[n] = episode_trace(arrays)
    return t


def read_trace_file(path) -> Trace:
    p = Path(path)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise TraceError(f"{p}: not a readable trace file: {e}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise TraceError(f"{p}: not a trace file (written by `qoselm-mj trace RUN -o FILE`)")
    t = Trace(source=str(p), provenance=doc.get("provenance") or {})
    try:
        for ep in doc["episodes"]:
            n = int(ep["episode"])
            kinds = {k: ep[k] for k in KINDS if k in ep}
            for k in kinds.values():
                for q in k["quantities"].values():
                    if not (isinstance(q["digest"], str) and isinstance(q["steps"], list)):
                        raise TypeError
            t.episodes[n], t.digests[n] = kinds, str(ep["digest"])
    except (KeyError, TypeError, ValueError, AttributeError):
        raise TraceError(f"{p}: damaged trace file (episode entries malformed)") from None
    return t


def load(source) -> Trace:
    """A run directory or a trace file."""
    p = Path(source)
    if p.is_dir():
        return trace_run(p)
    if p.is_file():
        return read_trace_file(p)
    raise TraceError(f"{p}: no such run directory or trace file")


# ------------------------------------------------------------------------------ diff

def _ulps(a: float, b: float) -> int | None:
    """Distance of two doubles in units of the last place (None if either is not finite)."""
    if not (math.isfinite(a) and math.isfinite(b)):
        return None

    def ordered(x):
        i = struct.unpack("<q", struct.pack("<d", x))[0]
        return i if i >= 0 else -(i & 0x7FFFFFFFFFFFFFFF)

    return abs(ordered(a) - ordered(b))


def _row(run: RunDir | None, episode: int, kind: str, q: str, step: int):
    if run is None:
        return None
    arrays = run.load_episode(episode)
    a = arrays.get(f"{kind}_{q}")
    i = step - _OFFSET.get(q, 0)
    if a is None or not 0 <= i < len(a):
        return None
    return np.atleast_1d(a[i])


def _values(a_row, b_row) -> dict:
    """Where two differing rows differ: the first element, both values, ulps, max |diff|."""
    out = {}
    if a_row is None or b_row is None:
        out["a"] = None if a_row is None else a_row.tolist()
        out["b"] = None if b_row is None else b_row.tolist()
        return out
    if a_row.shape != b_row.shape:
        return {"a": a_row.tolist(), "b": b_row.tolist()}
    diff = np.flatnonzero(_canonical(a_row).view(np.int64) != _canonical(b_row).view(np.int64)) \
        if a_row.dtype.kind == "f" else np.flatnonzero(a_row != b_row)
    j = int(diff[0]) if len(diff) else 0
    va, vb = a_row.flat[j].item(), b_row.flat[j].item()
    out = {"index": j, "a": va, "b": vb, "elements_differing": int(len(diff))}
    if a_row.dtype.kind == "f":
        out["ulps"] = _ulps(float(va), float(vb))
        with np.errstate(invalid="ignore"):
            out["max_abs_diff"] = float(np.max(np.abs(a_row - b_row)))
    return out


def _first_step(ka: dict | None, kb: dict | None, q: str) -> int | None:
    """First step at which quantity q of one kind of episode differs (None: identical)."""
    qa = (ka or {}).get("quantities", {}).get(q)
    qb = (kb or {}).get("quantities", {}).get(q)
    if qa is None or qb is None:
        return None  # not stored in one of them: not comparable
    if qa["digest"] == qb["digest"]:
        return None
    sa, sb = qa["steps"], qb["steps"]
    for i in range(max(len(sa), len(sb))):
        if i >= len(sa) or i >= len(sb) or sa[i] != sb[i]:
            return i + _OFFSET.get(q, 0)
    return len(sa) + _OFFSET.get(q, 0)  # same steps, other shape (cannot happen for a run)


def diff(a: Trace, b: Trace) -> dict:
    """Where two traces first differ: overall and for each quantity (chronologically)."""
    common = [n for n in sorted(a.episodes) if n in b.episodes]
    first = None
    per_q: dict = {}
    missing = {q: [s for s, t in (("A", a), ("B", b))
                   if not any(q in k.get("quantities", {}) for e in t.episodes.values()
                              for k in e.values())] for q in QUANTITIES}
    for n in common:
        if a.digests[n] == b.digests[n]:
            continue
        for kind in KINDS:
            ka, kb = a.episodes[n].get(kind), b.episodes[n].get(kind)
            steps = {q: _first_step(ka, kb, q) for q in QUANTITIES}
            outcome_differs = (ka or {}).get("outcome") != (kb or {}).get("outcome")
            for q, s in steps.items():
                if s is not None and q not in per_q:
                    per_q[q] = {"episode": n, "kind": kind, "step": s, "quantity": q}
            found = [(s, QUANTITIES.index(q), q) for q, s in steps.items() if s is not None]
            if first is None and found:
                s, _, q = min(found)
                first = {"episode": n, "kind": kind, "step": s, "quantity": q}
            elif first is None and outcome_differs:
                first = {"episode": n, "kind": kind, "step": None, "quantity": "outcome"}
        if len(per_q) == len(QUANTITIES):
            break
    if a.run is not None and b.run is not None:  # both are runs: show the values
        for w in ([first] if first else []) + list(per_q.values()):
            if w["quantity"] in QUANTITIES and w["step"] is not None:
                w.update(_values(*(_row(t.run, w["episode"], w["kind"], w["quantity"],
                                        w["step"]) for t in (a, b))))
    only_a = sorted(set(a.episodes) - set(b.episodes))
    only_b = sorted(set(b.episodes) - set(a.episodes))
    from .provenance import differences

    return {
        "identical": first is None and not only_a and not only_b,
        "a": {"source": a.source, "episodes": len(a.episodes), "digest": a.digest},
        "b": {"source": b.source, "episodes": len(b.episodes), "digest": b.digest},
        "common_episodes": len(common),
        "first": first,
        "first_per_quantity": {q: per_q[q] for q in QUANTITIES if q in per_q},
        "not_stored": {q: m for q, m in missing.items() if m},
        "stack_differences": {k: list(v) for k, v in
                              differences(a.provenance, b.provenance).items()}
        if a.provenance and b.provenance else None,
    }


# ------------------------------------------------------------------------------ text

def _fmt_value(v):
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _fmt_where(w: dict, q: str | None = None) -> str:
    q = q or w.get("quantity")
    if w.get("step") is None:
        return f"episode {w['episode']} {w['kind']}: outcome"
    s = f"episode {w['episode']} {w['kind']} step {w['step']}"
    if "a" in w:
        idx = f"[{w['index']}]" if "index" in w else ""
        s += f": {q}{idx} {_fmt_value(w['a'])} vs {_fmt_value(w['b'])}"
        extra = []
        if w.get("ulps") is not None:
            extra.append(f"{w['ulps']} ulp")
        if w.get("max_abs_diff") is not None:
            extra.append(f"max |diff| {w['max_abs_diff']:.3g}")
        if w.get("elements_differing", 1) > 1:
            extra.append(f"{w['elements_differing']} elements differ")
        if extra:
            s += f" ({', '.join(extra)})"
    return s


def format_diff(d: dict) -> str:
    L = [f"A: {d['a']['source']} ({d['a']['episodes']} episodes, run digest "
         f"{d['a']['digest'][:16]})",
         f"B: {d['b']['source']} ({d['b']['episodes']} episodes, run digest "
         f"{d['b']['digest'][:16]})"]
    sd = d["stack_differences"]
    if sd is None:
        L.append("stacks: not recorded in both")
    elif sd:
        L.append("stacks differ: " + "; ".join(f"{k} {a!r} vs {b!r}" for k, (a, b) in sd.items()))
    else:
        L.append("stacks: the same (package versions, BLAS kernels, SIMD, CPU flags, libc)")
    if d["identical"]:
        if d["not_stored"]:
            L.append(f"identical: all {d['common_episodes']} episodes bit for bit in what both "
                     f"store; " + "; ".join(f"{q} not stored in {' and '.join(w)}"
                                           for q, w in d["not_stored"].items()))
        else:
            L.append(f"identical: all {d['common_episodes']} episodes bit for bit")
        return "\n".join(L)
    if d["first"] is None:
        L.append(f"the {d['common_episodes']} common episodes are identical; the runs differ "
                 f"in length")
    else:
        L.append(f"first difference: {_fmt_where(d['first'])}")
        L.append("first difference of each quantity:")
        for q, w in d["first_per_quantity"].items():
            L.append(f"  {q:<7} {_fmt_where(w, q)}")
        same = [q for q in QUANTITIES if q not in d["first_per_quantity"]
                and q not in d["not_stored"]]
        if same:
            L.append(f"  identical in all common episodes: {', '.join(same)}")
    for q, who in d["not_stored"].items():
        L.append(f"  {q}: not stored in {' and '.join(who)} (not compared)")
    return "\n".join(L)


def _outcome_line(t: Trace) -> str | None:
    if t.run is None:
        return None
    from .train import summarize

    try:
        s = summarize(t.run.read_metrics())
    except RunError:
        return None
    conv, err = s["converged_at"], s["path_error_at_convergence"]
    return (f"{s['episodes']} episodes, " + (f"converged at episode {conv}, path error "
                                             f"{100 * err:.1f}%" if conv else "not converged"))


# ------------------------------------------------------------------------------ CLI

def _cmd_trace(args):
    from ..fileio import write_text

    items = args.items
    if items[0] == "diff":
        if len(items) != 3:
            raise TraceError("trace diff: give two runs or trace files: trace diff A B")
        ta, tb = load(items[1]), load(items[2])
        d = diff(ta, tb)
        for key, t in (("a", ta), ("b", tb)):
            d[key]["outcome"] = _outcome_line(t)
        if args.json:
            print(json.dumps(d, indent=2))
        else:
            print(format_diff(d))
            for key in ("a", "b"):
                if d[key]["outcome"]:
                    print(f"{key.upper()}: {d[key]['outcome']}")
        return 0 if d["identical"] else 1
    if len(items) != 1:
        raise TraceError("trace: give one run directory (or: trace diff A B)")
    if args.output:  # checked before the work: a run's records never, others with --force
        from ..fileio import check_output

        check_output(args.output, force=args.force)
    t = trace_run(items[0])
    if args.output:
        write_text(args.output, json.dumps(t.to_json()) + "\n")
    if args.json:
        print(json.dumps({"run": t.source, "digest": t.digest,
                          "episodes": [{"episode": n, "digest": t.digests[n],
                                        **{k: {"steps": v["steps"], "outcome": v["outcome"]}
                                           for k, v in t.episodes[n].items()}}
                                       for n in sorted(t.episodes)]}, indent=2))
    else:
        for n in sorted(t.episodes):
            kinds = ", ".join(f"{k} {v['steps']} steps {v['outcome']}"
                              for k, v in t.episodes[n].items())
            print(f"episode {n:>4}: {t.digests[n][:16]}  ({kinds})")
        print(f"run digest: {t.digest} ({len(t.episodes)} episodes)")
        if args.output:
            print(f"wrote {args.output}")
    return 0


def register_cli(sub, parser_class):
    p = sub.add_parser(
        "trace", help="per-step digests of a run; `trace diff A B`: where two runs part",
        usage="qoselm-mj trace RUN [-o FILE] [--json]\n       qoselm-mj trace diff A B [--json]",
        description="A digest of every control step of a run (MuJoCo state, reward, Q values, "
                    "action), per episode and for the run.  `trace diff A B` (runs or trace "
                    "files) names the first episode, step and quantity that differ, with both "
                    "values; exit status 1 when they differ.")
    p.add_argument("items", nargs="+", metavar="RUN", help="a run directory, or: diff A B")
    p.add_argument("-o", "--output", help="write the full per-step trace (JSON) here (default: none)")
    p.add_argument("--force", action="store_true", help="replace an existing -o file")
    p.add_argument("--json", action="store_true", help="print the digests as JSON")
    p.set_defaults(func=_cmd_trace)
