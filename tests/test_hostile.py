"""Hostile inputs (issue 9): crafted scenario files, run directories, checkpoints, flags and
API calls, through the real command line (qoselm_mj.cli.main) and the Python API.

Every input is classified as one of

* handled -- refused with one line naming the problem (exit 2; 1 for a system error) and
  nothing written or lost, or (an input that is fine) done right;
* traceback -- an exception escaped, or more than one line of output for an error;
* silent wrong result -- accepted when it must be refused, or the wrong outcome;
* data loss -- a file that existed before is gone or changed;
* code execution -- a marker file appeared (crafted pickles touch it);
* segfault -- the process died of a signal (inputs that may crash run in a subprocess);
* hang -- it ran past its time limit (likewise in a subprocess, killed after it).

Each input is one test that must be "handled"; the counts are printed at the end of the
session (tests/conftest.py) so CI's log shows them.
"""

from __future__ import annotations

import collections
import hashlib
import json
import os
import pickle
import shutil
import subprocess
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
from conftest import counted_image_env, make_run

import qoselm_mj  # noqa: F401  (first: sets MUJOCO_GL=egl)
from qoselm_mj.cli import main
from qoselm_mj.config import resolve

CLASSES = ("handled", "traceback", "silent wrong result", "data loss", "code execution",
           "segfault", "hang")
PAPER = Path(qoselm_mj.__file__).parent.parent / "models" / "scenarios" / "paper_fig7.xml"
T5 = ["--set", "env.time_limit=5.0"]


class Wrong(Exception):
    """Raised by an API check that found a wrong result (or, with cls, another class)."""

    def __init__(self, why, cls="silent wrong result"):
        super().__init__(why)
        self.cls = cls


@dataclass
class Case:
    id: str
    act: Callable  # ctx -> argv (a CLI call) or a zero-argument callable (an API call)
    refuse: bool = True  # the input must be refused (else: it must work)
    words: str = ""  # the error must say this
    rc: int = 2
    check: Callable | None = None  # ctx -> None, or (class, why) when the result is wrong
    env: dict = field(default_factory=dict)


class Ctx:
    def __init__(self, tmp: Path, base: Path):
        self.tmp = tmp
        self.base = base
        self.marker = tmp / "PWNED"
        self.protected: list[Path] = []

    def run(self, name="run") -> Path:
        p = self.tmp / name
        if not p.exists():
            shutil.copytree(self.base, p)
        return p

    def noeps(self) -> Path:
        p = self.run("noeps")
        shutil.rmtree(p / "episodes")
        return p

    def file(self, rel, data) -> Path:
        p = self.tmp / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data if isinstance(data, bytes) else data.encode())
        return p


def _snapshot(root: Path) -> dict:
    out = {}
    for p in sorted(root.rglob("*")):
        if p.name == ".lock":
            continue
        if p.is_symlink():
            out[str(p)] = "link:" + os.readlink(p)
        elif p.is_file():
            st = p.stat()
            out[str(p)] = (f"size {st.st_size} mtime {st.st_mtime_ns}" if st.st_size > 2**22
                           else hashlib.sha256(p.read_bytes()).hexdigest())
        elif p.is_dir():
            out[str(p)] = "dir"
        else:
            out[str(p)] = "special"
    return out


def classify(case: Case, ctx: Ctx, capfd, monkeypatch) -> tuple[str, str]:
    for k, v in case.env.items():
        monkeypatch.setenv(k, v)
    target = case.act(ctx)
    capfd.readouterr()
    before = _snapshot(ctx.tmp)
    raised = None
    rc = None
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RuntimeWarning)
            if callable(target):
                try:
                    target()
                except ValueError as e:  # the API's documented error class (and subclasses)
                    raised = e
            else:
                rc = main([str(a) for a in target])
        noise = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
        if noise:  # a user would see these lines printed before the error
            return "traceback", f"RuntimeWarning: {noise[0]}"
    except Wrong as e:
        return e.cls, str(e)
    except BaseException as e:  # noqa: BLE001 - anything that escapes is a traceback
        if isinstance(e, KeyboardInterrupt):
            raise
        return "traceback", f"{type(e).__name__}: {e}"
    out, err = capfd.readouterr()
    if ctx.marker.exists():
        return "code execution", str(ctx.marker)
    after = _snapshot(ctx.tmp)
    watch = before if case.refuse else {str(p): before.get(str(p)) for p in ctx.protected}
    lost = [k for k, v in watch.items() if after.get(k) != v]
    if lost:
        return "data loss", ", ".join(lost[:3])
    if "Traceback" in err:
        return "traceback", err[-300:]
    if case.refuse:
        if callable(target):
            if raised is None:
                return "silent wrong result", "no error raised"
            msg = str(raised)
            if "\n" in msg.strip() or err.strip():
                return "traceback", f"not one line: {msg!r} {err!r}"[:300]
            if case.words not in msg:
                return "silent wrong result", f"error does not say {case.words!r}: {msg}"
            return "handled", msg
        lines = err.strip().splitlines()
        if rc == 0:
            return "silent wrong result", f"accepted (exit 0): {out[-200:]}"
        if len(lines) != 1 or not lines[0].startswith("qoselm-mj"):
            return "traceback", f"not one line: {err[-300:]!r}"
        if rc != case.rc or case.words not in lines[0]:
            return "silent wrong result", f"exit {rc}, {lines[0]} (wanted {case.words!r})"
        new = [k for k in after if k not in before]
        if new:
            return "silent wrong result", f"refused but wrote {', '.join(new[:3])}"
        return "handled", lines[0]
    if callable(target) and raised is not None:
        return "silent wrong result", f"refused a good input: {raised}"
    if rc not in (None, 0):
        return "silent wrong result", f"exit {rc}: {err.strip()[-300:]}"
    if case.check is not None:
        bad = case.check(ctx)
        if bad:
            return bad
    return "handled", "ok"


# ------------------------------------------------------------------------------ crafting

class _Evil:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _npz(members: dict) -> bytes:
    """An .npz of raw members (name -> ndarray), written with numpy (pickles if asked)."""
    import io

    buf = io.BytesIO()
    np.savez(buf, **members)
    return buf.getvalue()


def _tree_bytes(doc) -> np.ndarray:
    return np.frombuffer(json.dumps(doc).encode(), np.uint8)


def _statefile(tree) -> bytes:
    from qoselm_mj import statefile

    return statefile.encode(tree)


def _base_state(ctx) -> dict:
    from qoselm_mj.training.rundir import RunDir

    return RunDir(ctx.base).load_checkpoint()


def _agent_state(algo, sets=()):
    from qoselm_mj.training.build import build_agent

    return build_agent(resolve(algo, None, list(sets))).get_state()


def _header_only_npz(shape) -> bytes:
    """An .npz whose one array claims `shape` (float64) but holds no data."""
    import io
    import zipfile

    hdr = io.BytesIO()
    np.lib.format.write_array_header_1_0(hdr, {"descr": "<f8", "fortran_order": False,
                                               "shape": shape})
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("tree.npy", _npy(_tree_bytes({"format": "qoselm-mj-state", "version": 1,
                                                  "tree": {"$array": "a0"}})))
        zf.writestr("a0.npy", b"\x93NUMPY" + hdr.getvalue()[6:])
    return buf.getvalue()


def _npy(arr) -> bytes:
    import io

    b = io.BytesIO()
    np.save(b, arr)
    return b.getvalue()


def _deep_json_npz(depth) -> bytes:
    import io
    import zipfile

    text = ('{"format": "qoselm-mj-state", "version": 1, "tree": ' + "[" * depth + "]" * depth
            + "}").encode()
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("tree.npy", _npy(np.frombuffer(text, np.uint8)))
    return buf.getvalue()


def _ckpt(ctx, run: Path, kind: str):
    """Put a crafted checkpoint of `kind` into run."""
    npz, pkl = run / "checkpoint.npz", run / "checkpoint.pkl"
    evil = pickle.dumps({"version": 1, "agent": _Evil(ctx.marker), "rows": [],
                         "task_random": None, "config": {}})
    st = _base_state(ctx)
    if kind.startswith("evil_pickle"):
        npz.unlink(missing_ok=True)
        pkl.write_bytes(evil)
    elif kind == "evil_object_array":
        npz.write_bytes(_npz({"tree": _tree_bytes({"format": "qoselm-mj-state", "version": 1,
                                                   "tree": {"$array": "a0"}}),
                              "a0": np.array([_Evil(ctx.marker)], dtype=object)}))
    elif kind == "evil_object_tree":
        npz.write_bytes(_npz({"tree": np.array([_Evil(ctx.marker)], dtype=object)}))
    elif kind == "list":
        npz.write_bytes(_statefile([1, 2]))
    elif kind == "version_only":
        npz.write_bytes(_statefile({"version": 1}))
    elif kind == "version_2_empty":
        npz.write_bytes(_statefile({"version": 2}))
    elif kind == "q_oselm_agent":
        npz.write_bytes(_statefile(dict(st, agent=_agent_state("q-oselm"))))
    elif kind == "q_oselm_config":
        npz.write_bytes(_statefile(dict(st, config=resolve("q-oselm"))))
    elif kind == "other_shapes":
        npz.write_bytes(_statefile(dict(st, agent=_agent_state("td", ["agent.bearing_bins=4"]))))
    elif kind == "other_seed":
        npz.write_bytes(_statefile(dict(st, config=dict(st["config"], seed=7))))
    elif kind == "truncated":
        npz.write_bytes(npz.read_bytes()[:3000])
    elif kind == "empty":
        npz.write_bytes(b"")
    elif kind == "random_bytes":
        npz.write_bytes(np.random.default_rng(0).bytes(5000))
    elif kind == "link_to_passwd":
        npz.unlink()
        npz.symlink_to("/etc/passwd")
    elif kind == "directory":
        npz.unlink()
        npz.mkdir()
    elif kind == "fifo":
        npz.unlink()
        os.mkfifo(npz)
    elif kind == "deep_json":
        npz.write_bytes(_deep_json_npz(100_000))
    elif kind == "huge_array":
        npz.write_bytes(_header_only_npz((10**12,)))
    elif kind == "bad_rows":
        npz.write_bytes(_statefile(dict(st, rows=[{"episode": 5, "steps": "x"}])))
    elif kind == "bad_task_random":
        tr = dict(st["task_random"], state={"key": np.zeros(3, np.uint32), "pos": 0})
        npz.write_bytes(_statefile(dict(st, task_random=tr)))
    elif kind == "string_array":
        npz.write_bytes(_npz({"tree": _tree_bytes({"format": "qoselm-mj-state", "version": 1,
                                                   "tree": {"$array": "a0"}}),
                              "a0": np.array(["abc"])}))
    elif kind == "wrong_types":
        npz.write_bytes(_statefile(dict(st, agent=dict(st["agent"], episode="x", q=[1, 2]))))
    else:
        raise AssertionError(kind)


CKPT_KINDS = ["evil_pickle", "evil_pickle_optin", "evil_object_array", "evil_object_tree",
              "list", "version_only", "version_2_empty", "q_oselm_agent", "q_oselm_config",
              "other_shapes", "other_seed", "truncated", "empty", "random_bytes",
              "link_to_passwd", "directory", "fifo", "deep_json", "huge_array", "bad_rows",
              "bad_task_random", "string_array", "wrong_types"]


def _ckpt_case(kind, command) -> Case:
    def act(ctx):
        run = {"report": ctx.noeps, "demo": lambda: _demo_run(ctx)}.get(command, ctx.run)()
        _ckpt(ctx, run, kind)
        return {
            "evaluate": ["evaluate", run],
            "render_greedy": ["render", run, "--episode", "greedy", "-o", ctx.tmp / "g.mp4"],
            "resume": ["train", "--out", run, "--resume", "--quiet"],
            "init_from": ["train", "--algo", "td", "--episodes", "1", "--out", ctx.tmp / "new",
                          "--quiet", "--set", f'train.init_from="{run}"'] + T5,
            "report": ["report", run, "-o", ctx.tmp / "r.html"],
            "demo": ["demo", "--out", run, "--episodes", "2", "--quiet"],
        }[command]

    env = {"QOSELM_MJ_ALLOW_PICKLE": "1"} if kind.endswith("optin") else {}
    return Case(f"checkpoint-{kind}-{command}", act, words="checkpoint", env=env)


def _demo_run(ctx) -> Path:
    """A run with the demo's configuration (demo --episodes 2 resumes it)."""
    from qoselm_mj.config import to_toml

    p = ctx.tmp / "demo"
    p.mkdir()
    cfg = resolve("q-oselm", None, None, scenario="paper_fig7", episodes=2, seed=0)
    (p / "config.toml").write_text(to_toml(cfg))
    shutil.copy(ctx.base / "checkpoint.npz", p / "checkpoint.npz")
    return p


def checkpoint_cases():
    out = []
    for kind in CKPT_KINDS:
        commands = ["evaluate", "render_greedy", "resume", "init_from"]
        if kind.startswith("evil"):
            commands += ["report", "demo"]
        out += [_ckpt_case(kind, c) for c in commands]
    return out


# ------------------------------------------------------------------------------ run files

def _fifo(p: Path):
    p.unlink()
    os.mkfifo(p)


def _link(p: Path, to):
    p.unlink()
    p.symlink_to(to)


def _dir(p: Path):
    p.unlink()
    p.mkdir()


DAMAGE = {  # file in the run: {name: (change(path), words)}
    "metrics.csv": {
        "truncated": (lambda p: p.write_bytes(p.read_bytes()[:-40]), "metrics.csv"),
        "binary": (lambda p: p.write_bytes(bytes(range(256)) * 8), "not UTF-8"),
        "empty": (lambda p: p.write_bytes(b""), "metrics.csv"),
        "header_only": (lambda p: p.write_text(p.read_text().splitlines()[0] + "\n"),
                        "metrics.csv"),
        "other_header": (lambda p: p.write_text("a,b,c\n1,2,3\n"), "header"),
        "nul": (lambda p: p.write_bytes(p.read_bytes().replace(b",", b"\x00", 3)), "metrics.csv"),
        "text_number": (lambda p: p.write_text(p.read_text().replace(",", ",abc,", 1)),
                        "metrics.csv"),
        "episodes_shuffled": (lambda p: p.write_text(
            "\n".join([p.read_text().splitlines()[0]] + p.read_text().splitlines()[:0:-1])
            + "\n"), "episode"),
        "link_dev_zero": (lambda p: _link(p, "/dev/zero"), "symbolic link"),
        "directory": (lambda p: _dir(p), "not a regular file"),
        "fifo": (lambda p: _fifo(p), "not a regular file"),
    },
    "episodes/000001.npz": {
        "truncated": (lambda p: p.write_bytes(p.read_bytes()[:-100]), "000001.npz"),
        "empty": (lambda p: p.write_bytes(b""), "000001.npz"),
        "random": (lambda p: p.write_bytes(np.random.default_rng(1).bytes(4000)), "000001.npz"),
        "object_array": (lambda p: p.write_bytes(_npz({"train_pose": np.array([None, 1],
                                                                               dtype=object)})),
                         "000001.npz"),
        "missing_keys": (lambda p: p.write_bytes(_npz({"train_pose": np.zeros((3, 3))})),
                         "lacks"),
        "wrong_shapes": (lambda p: p.write_bytes(_npz({
            "train_pose": np.zeros((3, 3)), "train_qpos": np.zeros((9, 2)),
            "train_qvel": np.zeros((3, 2)), "train_action": np.zeros(2, np.int16),
            "train_reward": np.zeros(2), "train_outcome": np.array("timeout")})), "shape"),
        "nan_qpos": (lambda p: p.write_bytes(_npz(dict(
            _load(p), greedy_qpos=np.full_like(_load(p)["greedy_qpos"], np.nan)))),
            "not finite"),
        "bad_outcome": (lambda p: p.write_bytes(_npz(dict(_load(p),
                                                          greedy_outcome=np.array("hacked")))),
                        "outcome"),
        "link": (lambda p: _link(p, PAPER), "symbolic link"),
        "fifo": (lambda p: _fifo(p), "not a regular file"),
        "directory": (lambda p: _dir(p), "not a regular file"),
    },
    "status.json": {
        "invalid_json": (lambda p: p.write_text("{'episodes_done': 1"), "status.json"),
        "list": (lambda p: p.write_text("[1, 2, 3]"), "status.json"),
        "binary": (lambda p: p.write_bytes(b"\xff\xfe\x00\x01"), "status.json"),
        "strings": (lambda p: p.write_text('{"episodes_done": "2", "episodes_planned": 2, '
                                           '"complete": true}'), "status.json"),
        "negative": (lambda p: p.write_text('{"episodes_done": -1, "episodes_planned": 2, '
                                            '"complete": false}'), "status.json"),
        "deep": (lambda p: p.write_text("[" * 100_000 + "]" * 100_000), "status.json"),
        "link": (lambda p: _link(p, "/etc/hostname"), "symbolic link"),
        "fifo": (lambda p: _fifo(p), "not a regular file"),
    },
    "config.toml": {
        "invalid_toml": (lambda p: p.write_text(p.read_text() + "\n[agent\n"), "not valid TOML"),
        "binary": (lambda p: p.write_bytes(b"\x00\xff" * 100), "config.toml"),
        "not_a_run": (lambda p: p.write_text('title = "my site"\n'), "not a run"),
        # a DQN record (render and report read those) holding a TD agent's checkpoint
        "algo_dqn": (lambda p: p.write_text(p.read_text().replace('algo = "td"', 'algo = "dqn"')),
                     "dqn"),
        "n_beams_negative": (lambda p: p.write_text(p.read_text().replace("n_beams = 16",
                                                                          "n_beams = -3")),
                             "n_beams"),
        "scenario_number": (lambda p: p.write_text(p.read_text().replace(
            'scenario = "paper_fig7"', "scenario = 5")), "scenario"),
        "unknown_key": (lambda p: p.write_text(p.read_text().replace("[agent]",
                                                                     "[agent]\nbogus = 1")),
                        "bogus"),
        "empty": (lambda p: p.write_text(""), "not a run"),
        "link": (lambda p: _link(p, "/etc/passwd"), "symbolic link"),
        "fifo": (lambda p: _fifo(p), "not a regular file"),
    },
    "scenario.xml": {
        "tampered": (lambda p: p.write_text(p.read_text().replace("0.8 0.8 0.25", "0.5 0.8 0.25",
                                                                  1)), "changed since"),
        "deleted": (lambda p: p.unlink(), "scenario.xml"),
        "link": (lambda p: _link(p, PAPER), "symbolic link"),
    },
    "scenario.json": {
        "invalid_json": (lambda p: p.write_text("{"), "scenario.json"),
        "wrong_types": (lambda p: p.write_text('{"name": 5, "sha256": [], "arenas": 3}'),
                        "scenario.json"),
        "other_digest": (lambda p: p.write_text(json.dumps(dict(json.loads(p.read_text()),
                                                                sha256="0" * 64))),
                         "scenario"),
    },
}
READERS = {
    "metrics.csv": ("render_best", "report"),
    "episodes/000001.npz": ("render_1", "still", "report"),
    "status.json": ("report",),
    "config.toml": ("evaluate", "render_1", "report", "resume"),
    "scenario.xml": ("evaluate", "render_1", "resume"),
    "scenario.json": ("evaluate", "render_1", "resume"),
}
# Files --resume writes again from the checkpoint (or a replay): there it must just work.
RESUME_REPAIRS = ("metrics.csv", "status.json", "episodes/000001.npz")


def _load(p):
    with np.load(p) as z:
        return {k: z[k] for k in z.files}


def _readable_after_resume(ctx):
    from qoselm_mj.training.rundir import RunDir

    r = RunDir(ctx.tmp / "run")
    try:
        rows = r.read_metrics()
        r.status()
        r.load_episode(1)
    except Exception as e:  # noqa: BLE001
        return "silent wrong result", f"not repaired: {e}"
    if len(rows) != 3:
        return "silent wrong result", f"{len(rows)} rows after resuming to 3"
    return None


def _damage_case(name, kind, reader) -> Case:
    change, words = DAMAGE[name][kind]

    def act(ctx):
        run = ctx.run()
        change(run / name)
        return {
            "evaluate": ["evaluate", run],
            "render_best": ["render", run, "-o", ctx.tmp / "v.mp4"],
            "render_1": ["render", run, "--episode", "1", "-o", ctx.tmp / "v.mp4"],
            "still": ["render", run, "--still", "-o", ctx.tmp / "p.png"],
            "report": ["report", run, "--no-video", "-o", ctx.tmp / "r.html"],
            "resume": ["train", "--out", run, "--resume", "--episodes", "3", "--quiet"],
        }[reader]

    if reader == "resume" and name in RESUME_REPAIRS:
        return Case(f"damaged-{name}-{kind}-{reader}", act, refuse=False,
                    check=_readable_after_resume)
    return Case(f"damaged-{name}-{kind}-{reader}", act, words=words)


def damage_cases():
    out = []
    for name, kinds in DAMAGE.items():
        readers = READERS[name] + (("resume",) if name in RESUME_REPAIRS else ())
        for kind in kinds:
            if kind in ("link_dev_zero", "fifo", "directory", "link") and name in RESUME_REPAIRS:
                rs = [r for r in readers if r != "resume"]  # resume replaces these: fine
            else:
                rs = readers
            out += [_damage_case(name, kind, r) for r in rs]
    return out


# ------------------------------------------------------------------------------ --force

FORCE = ["train", "--algo", "td", "--episodes", "1", "--force", "--quiet"] + T5

USER_FILES = ["episodes/my_notes.txt", "arenas/handmade.xml", ".thesis.part1.tex",
              "video_holiday.mp4", "notes.txt", "sub/x.txt", "paths_holiday.png",
              "report_other.mp4", "episodes/sub/000001.npz", "config.toml.bak",
              "checkpoint.npz.orig", "episodes/1.npz", ".config.toml.part",
              "episodes/000001.npz.keep"]


def _user_file_case(rel) -> Case:
    def act(ctx):
        run = ctx.run()
        ctx.file(f"run/{rel}", "mine")
        return FORCE + ["--out", run]

    return Case(f"force-user-file-{rel}", act, words="refusing to delete")


def _force_link_inside(ctx):
    run = ctx.run()
    ctx.file("home/thesis.tex", "years of work")
    (run / "home").symlink_to(ctx.tmp / "home")
    return FORCE + ["--out", run]


def _force_episode_link(ctx):
    run = ctx.run()
    ctx.file("home/data.npz", "mine")
    _link(run / "episodes" / "000001.npz", ctx.tmp / "home" / "data.npz")
    return FORCE + ["--out", run]


def _force_extras(ctx):
    run = ctx.run()
    for n in ("video_best.mp4", "video_3_train.gif", "paths_greedy.png", "report.html",
              f"report_{run.name}.mp4", ".status.json.ab12cd34.part.json"):
        (run / n).write_bytes(b"x")
    return FORCE + ["--out", run]


def _only_new_run(ctx):
    from qoselm_mj.training.rundir import RunDir

    r = RunDir(ctx.tmp / "run")
    names = sorted(p.name for p in r.path.iterdir())
    if names != sorted([".lock", "checkpoint.npz", "config.toml", "episodes", "metrics.csv",
                        "scenario.json", "scenario.xml", "status.json", "manifest.json"]):
        return "silent wrong result", f"left {names}"
    if len(r.read_metrics()) != 1:
        return "silent wrong result", "not retrained"
    return None


def _force_symlinked_run(ctx):
    run = ctx.run()
    (ctx.tmp / "link").symlink_to(run)
    return FORCE + ["--out", ctx.tmp / "link"]


def _force_not_a_run(ctx):
    ctx.file("mine/a.txt", "mine")
    return FORCE + ["--out", ctx.tmp / "mine"]


def _force_foreign_config(ctx):
    ctx.file("site/config.toml", 'title = "my site"\n')
    ctx.file("site/src/main.c", "int main(){}")
    return FORCE + ["--out", ctx.tmp / "site"]


def _force_damaged_config(ctx):
    run = ctx.run()
    (run / "config.toml").write_text("[agent\n")
    return FORCE + ["--out", run]


def _out_is_file(ctx):
    ctx.file("file.txt", "mine")
    return FORCE + ["--out", ctx.tmp / "file.txt"]


def _out_dangling(ctx):
    (ctx.tmp / "dangling").symlink_to(ctx.tmp / "nowhere")
    return FORCE + ["--out", ctx.tmp / "dangling"]


def _protect_home(ctx):
    ctx.protected.append(ctx.tmp / "home" / "thesis.tex")


def force_cases():
    out = [_user_file_case(r) for r in USER_FILES]
    out += [
        Case("force-link-inside-run", _force_link_inside, words="refusing to delete"),
        Case("force-episode-is-a-link", _force_episode_link, words="refusing to delete"),
        # files of yours with the project's names: the run's records do not name them
        # (issue 21 item 7; the project's own outputs are deleted: r3-force-deletes-...)
        Case("force-project-extras", _force_extras, words="refusing to delete"),
        Case("force-through-link-to-run", _force_symlinked_run, refuse=False,
             check=_only_new_run),
        Case("force-not-a-run", _force_not_a_run, words="not a run directory"),
        Case("force-foreign-config", _force_foreign_config, words="not a run directory"),
        Case("force-damaged-config", _force_damaged_config, words="not a run directory"),
        Case("out-is-a-file", _out_is_file, words="not a directory"),
        Case("out-dangling-link", _out_dangling, words="not a directory"),
    ]
    return out


# ------------------------------------------------------------------------------ locks

_HOLDER = """
import fcntl, os, sys, time
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT)
fcntl.flock(fd, fcntl.LOCK_EX)
os.ftruncate(fd, 0)
os.write(fd, f"{os.getpid()} train".encode())
print("locked", flush=True)
time.sleep(120)
"""


def _hold_lock(ctx, run: Path):
    proc = subprocess.Popen([sys.executable, "-c", _HOLDER, str(run / ".lock")],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    ctx.holder = proc
    return proc


def _lock_case(name, argv_of) -> Case:
    def act(ctx):
        run = ctx.run()
        proc = _hold_lock(ctx, run)
        ctx.words = f"pid {proc.pid}"
        return argv_of(ctx, run)

    return Case(f"locked-{name}", act, words="being written by another process")


def lock_cases():
    return [
        _lock_case("resume", lambda c, r: ["train", "--out", r, "--resume", "--quiet"]),
        _lock_case("force", lambda c, r: FORCE + ["--out", r]),
        _lock_case("render-into-run", lambda c, r: ["render", r, "--episode", "1", "--size",
                                                    "160x128", "-o", r / "video_1.mp4"]),
        _lock_case("report-into-run", lambda c, r: ["report", r, "--no-video"]),
        _lock_case("demo", lambda c, r: ["demo", "--out", r, "--quiet"]),
        _lock_case("init_from-into-locked-out", lambda c, r: FORCE + [
            "--out", r, "--set", f'train.init_from="{c.base}"']),
        Case("stale-lock-of-a-dead-process", _stale_lock, refuse=False),
        Case("lock-file-link", _lock_link, words="symbolic link"),
        Case("lock-file-directory", _lock_dir, words="lock"),
        Case("demo-in-a-foreign-run", _demo_foreign, words="other settings"),
    ]


def _stale_lock(ctx):
    run = ctx.run()
    (run / ".lock").write_text("999999 train --resume\n")
    return ["train", "--out", run, "--resume", "--episodes", "3", "--quiet"]


def _lock_link(ctx):
    run = ctx.run()
    ctx.file("elsewhere.txt", "mine")
    (run / ".lock").unlink(missing_ok=True)
    (run / ".lock").symlink_to(ctx.tmp / "elsewhere.txt")
    return ["train", "--out", run, "--resume", "--quiet"]


def _lock_dir(ctx):
    run = ctx.run()
    (run / ".lock").unlink(missing_ok=True)
    (run / ".lock").mkdir()
    return ["train", "--out", run, "--resume", "--quiet"]


def _demo_foreign(ctx):
    return ["demo", "--out", ctx.run(), "--quiet"]


# ------------------------------------------------------------------------------ scenarios

def _edit(text, old, new):
    assert old in text, old
    return text.replace(old, new, 1)


def _paper():
    return PAPER.read_text()


NESTED = ("<body>" * 1000 + '<geom type="box" pos="2 8 0.25" size="0.1 0.1 0.25"/>'
          + "</body>" * 1000)
START = '<site name="start"'
FLOOR = 'pos="5 5 0" size="5 5 0.05"'
SMALL = 'pos="5 5 0.25" size="0.3 0.3 0.25"'
GOAL = 'name="goal" pos="9 9 0" size="0.3 0.005"'


def _inc(name):
    return lambda: _edit(_paper(), START, f'<include file="{name}"/>' + START)


SCEN = {  # name: (text or bytes, or callable(ctx) -> path; words); * = issue 9's defect 7
    "*nested_1000": (lambda: _edit(_paper(), START, NESTED + START), "nested more than"),
    "nested_20000": (lambda: _edit(_paper(), START, "<body>" * 20_000 + "</body>" * 20_000
                                   + START), "nested more than"),
    "*floor_1e308": (lambda: _edit(_paper(), FLOOR, 'pos="5 5 0" size="1e308 1e308 0.05"'),
                     "arenas are limited"),
    "floor_1e6": (lambda: _edit(_paper(), FLOOR, 'pos="5 5 0" size="1e6 1e6 0.05"'),
                  "arenas are limited"),
    "*box_far_outside": (lambda: _edit(_paper(), SMALL, 'pos="1000005 5 0.25" size="0.3 0.3 0.25"'),
                         "outside the floor"),
    "*box_1e308": (lambda: _edit(_paper(), SMALL, 'pos="5 5 0.25" size="1e308 0.3 0.25"'),
                   "limited to 1000 m"),
    "box_tilted": (lambda: _edit(_paper(), SMALL, SMALL + ' euler="30 0 0"'), "tilted"),
    "box_floating": (lambda: _edit(_paper(), SMALL, 'pos="5 5 1.25" size="0.3 0.3 0.25"'),
                     "floats"),
    "box_too_low": (lambda: _edit(_paper(), SMALL, 'pos="5 5 0.05" size="0.3 0.3 0.05"'),
                    "rangefinder plane"),
    "sphere": (lambda: _edit(_paper(), 'class="obstacle" pos="5 5 0.25"',
                             'class="obstacle" type="sphere" pos="5 5 0.25"'), "boxes"),
    "*start_in_goal": (lambda: _edit(_paper(), GOAL, 'name="goal" pos="1.1 1.1 0" size="0.3 0.005"'),
                       "inside the goal disc"),
    "goal_radius_1e308": (lambda: _edit(_paper(), GOAL, 'name="goal" pos="9 9 0" size="1e308 0.005"'),
                          "goal"),
    "goal_radius_0": (lambda: _edit(_paper(), GOAL, 'name="goal" pos="9 9 0" size="0.001 0.005"'),
                      "goal radius"),
    "start_in_box": (lambda: _edit(_paper(), 'name="start" pos="1 1 0"',
                                   'name="start" pos="5 5 0"'), "inside box"),
    "start_off_floor": (lambda: _edit(_paper(), 'name="start" pos="1 1 0"',
                                      'name="start" pos="-3 1 0"'), "outside the arena"),
    "no_start": (lambda: _edit(_paper(), 'name="start"', 'name="begin"'), "start"),
    "*include_60mb": (_inc("big.xml"), "limited to 20 MB"),
    "*include_dir": (_inc("sub"), "not a regular file"),
    "include_missing": (_inc("nope.xml"), "no such file"),
    "include_self": (_inc("include_self.xml"), "nested more than"),
    "include_not_mujoco": (_inc("html.xml"), "expected <mujoco>"),
    "include_binary": (_inc("binary.bin"), "unreadable"),
    "include_fifo": (_inc("fifo"), "not a regular file"),
    "replicate_100000": (lambda: _edit(_paper(), START, '<replicate count="100000" '
                                       'offset="0.01 0 0"><geom type="box" pos="2 8 0.25" '
                                       'size="0.1 0.1 0.25"/></replicate>' + START), "geoms"),
    "nan_pos": (lambda: _edit(_paper(), SMALL, 'pos="nan 5 0.25" size="0.3 0.3 0.25"'),
                "not finite"),
    "inf_size": (lambda: _edit(_paper(), SMALL, 'pos="5 5 0.25" size="inf 0.3 0.25"'),
                 "not finite"),
    "empty": (lambda: "", "empty"),
    "binary": (lambda: bytes(range(256)) * 10, "UTF-8"),
    "truncated": (lambda: _paper()[:700], "truncated"),
    "xxe": (lambda: '<?xml version="1.0"?><!DOCTYPE m [<!ENTITY x SYSTEM "file:///etc/passwd">]>'
                    '<mujoco model="&x;"><worldbody/></mujoco>', "XML"),
    "billion_laughs": (lambda: '<?xml version="1.0"?><!DOCTYPE l [<!ENTITY a "aaaaaaaaaa">'
                       + "".join(f'<!ENTITY {c} "{("&" + p + ";") * 10}">'
                                 for p, c in zip("abcdefgh", "bcdefghi"))
                       + ']><mujoco model="&i;"><worldbody/></mujoco>', "XML"),
    "root_not_mujoco": (lambda: "<html><body/></html>", "expected <mujoco>"),
    "no_floor": (lambda: _edit(_paper(), 'type="plane"', 'type="box"'), "floor"),
    "two_floors": (lambda: _edit(_paper(), START, '<geom type="plane" size="1 1 1"/>' + START),
                   "planes"),
    "joint": (lambda: _edit(_paper(), START, '<body pos="2 8 0.25"><joint type="slide"/>'
                            '<geom type="box" size="0.1 0.1 0.25"/></body>' + START), "move"),
    "unreachable": (lambda: _edit(_paper(), START, '<geom type="box" pos="9 8.2 0.25" '
                                  'size="1.2 0.05 0.25"/><geom type="box" pos="8.2 9 0.25" '
                                  'size="0.05 1.2 0.25"/>' + START), "unreachable"),
    "file_50mb": (lambda: None, "limited to 20 MB"),
    "fifo": (lambda: None, "not a regular file"),
    "directory": (lambda: None, "is a directory"),
}


def _scenario_file(ctx, name) -> Path:
    make, _ = SCEN[name]
    (ctx.tmp / "sub").mkdir(exist_ok=True)
    if name == "*include_60mb":
        with open(ctx.tmp / "big.xml", "wb") as f:
            f.truncate(60_000_000)  # sparse: nothing written
    ctx.file("html.xml", "<html/>")
    ctx.file("binary.bin", bytes(range(256)))
    if not (ctx.tmp / "fifo").exists():
        os.mkfifo(ctx.tmp / "fifo")
    p = ctx.tmp / f"{name.strip('*')}.xml"
    if name == "file_50mb":
        with open(p, "wb") as f:
            f.truncate(50_000_000)
    elif name == "fifo":
        os.mkfifo(p)
    elif name == "directory":
        p.mkdir()
    else:
        text = make()
        if name == "include_self":
            text = _edit(_paper(), START, f'<include file="{p.name}"/>' + START)
        ctx.file(p.name, text)
    return p


def _scenario_case(name, how) -> Case:
    words = SCEN[name][1]

    def act(ctx):
        p = _scenario_file(ctx, name)
        if how == "load":
            return lambda: qoselm_mj.load(str(p))
        return {
            "check": ["scenario", "check", p],
            "edit": ["scenario", "edit", p, "rotate", "start", "--yaw", "10"],
            "train": ["train", "--scenario", p, "--episodes", "1", "--quiet",
                      "--out", ctx.tmp / "r"],
            "evaluate": ["evaluate", ctx.base, "--scenario", p],
            "preview": ["scenario", "preview", p, "-o", ctx.tmp / "p.png"],
        }[how]

    if name in ("fifo", "directory") and how == "edit":
        words = "not a regular file"
    return Case(f"scenario-{name.strip('*')}-{how}", act, words=words)


def scenario_cases():
    out = []
    for name in SCEN:
        hows = ["check", "edit", "load"]
        if name.startswith("*"):
            hows += ["train", "evaluate", "preview"]
        out += [_scenario_case(name, h) for h in hows]
    return out


# ------------------------------------------------------------------------------ scenario edit

def _copy_paper(ctx, name="a.xml") -> Path:
    p = ctx.tmp / name
    shutil.copy(PAPER, p)
    return p


def _add(name):
    return lambda ctx: ["scenario", "edit", _copy_paper(ctx), "add", name, "--pos", "2", "8",
                        "--size", "0.2", "0.2"]


def _edit_via_link(ctx):
    p = _copy_paper(ctx, "real.xml")
    (ctx.tmp / "link.xml").symlink_to(p)
    return ["scenario", "edit", ctx.tmp / "link.xml", "move", "goal", "--pos", "8.5", "9"]


def _link_kept(ctx):
    link = ctx.tmp / "link.xml"
    if not link.is_symlink():
        return "data loss", "the link became a regular file"
    if 'pos="8.5 9 0"' not in (ctx.tmp / "real.xml").read_text():
        return "silent wrong result", "the target was not edited"
    return None


def _edit_o_existing(force):
    def act(ctx):
        p = _copy_paper(ctx)
        ctx.file("other.xml", "mine")
        return ["scenario", "edit", p, "remove", "small_1", "-o", ctx.tmp / "other.xml"] + (
            ["--force"] if force else [])
    return act


def _o_replaced(ctx):
    from qoselm_mj.world.scenario import load_scenario

    if len(load_scenario(ctx.tmp / "other.xml").obstacles) != 3:
        return "silent wrong result", "not written"
    return None


def edit_cases():
    bad_names = {"quote_injection": 'ghost" contype="0" conaffinity="0', "markup": "a<b&c",
                 "empty": "", "space": "two words", "long": "x" * 200, "unicode": "名前",
                 "path": "../etc", "leading_digit": "1box", "newline": "a\nb"}
    out = [Case(f"edit-name-{k}", _add(v), words="invalid name") for k, v in bad_names.items()]
    out += [
        Case("edit-name-exists", _add("small_1"), words="already exists"),
        Case("edit-name-start", _add("start"), words="already exists"),
        Case("edit-through-symlink", _edit_via_link, refuse=False, check=_link_kept),
        Case("edit-o-existing", _edit_o_existing(False), words="already exists"),
        Case("edit-o-existing-force", _edit_o_existing(True), refuse=False, check=_o_replaced),
        Case("edit-o-directory", lambda c: ["scenario", "edit", _copy_paper(c), "remove",
                                            "small_1", "-o", c.tmp], words="is a directory"),
        Case("edit-o-missing-dir", lambda c: ["scenario", "edit", _copy_paper(c), "remove",
                                              "small_1", "-o", c.tmp / "no" / "x.xml"],
             words="does not exist"),
        Case("edit-move-unknown", lambda c: ["scenario", "edit", _copy_paper(c), "move", "nope",
                                             "--pos", "1", "1"], words="no geom or site"),
        Case("edit-remove-start", lambda c: ["scenario", "edit", _copy_paper(c), "remove",
                                             "start"], words="cannot be removed"),
        Case("edit-resize-goal-size", lambda c: ["scenario", "edit", _copy_paper(c), "resize",
                                                 "goal", "--size", "1", "1"], words="--radius"),
        Case("edit-box-on-start", lambda c: ["scenario", "edit", _copy_paper(c), "add", "b",
                                             "--pos", "1", "1", "--size", "0.5", "0.5"],
             words="edit rejected"),
        Case("edit-pos-nan", lambda c: ["scenario", "edit", _copy_paper(c), "move", "goal",
                                        "--pos", "nan", "1"], words="not a finite number"),
        Case("edit-size-negative", lambda c: ["scenario", "edit", _copy_paper(c), "resize",
                                              "small_1", "--size", "-1", "1"], words="must be >"),
        Case("edit-yaw-inf", lambda c: ["scenario", "edit", _copy_paper(c), "rotate", "small_1",
                                        "--yaw", "inf"], words="not a finite number"),
        Case("edit-non-utf8", lambda c: ["scenario", "edit", c.file("bad.xml", b"\xff\xfe<"),
                                         "remove", "x"], words="UTF-8"),
    ]
    return out


# ------------------------------------------------------------------------------ API

def _env():
    env = qoselm_mj.load("paper_fig7", time_limit=5.0)
    env.reset()
    return env


def _step(action):
    return lambda ctx: (lambda: _env().step(action))


def _loadenv(**kw):
    return lambda ctx: (lambda: qoselm_mj.load("paper_fig7", **kw))


def api_cases():
    nan, inf = float("nan"), float("inf")
    steps = {"nan": [nan, 1.0], "inf": [1.0, inf], "shape3": [1.0, 2.0, 3.0],
             "shape12": [[1.0, 2.0]], "scalar": 1.0, "none": None, "string": "ab",
             "dict": {"l": 1}, "ragged": [[1.0], [2.0, 3.0]], "over_limit": [20.0, 0.0],
             "under_limit": [0.0, -16.0], "object": object(), "complex": [1j, 1.0]}
    out = [Case(f"api-step-{k}", _step(v), words="action") for k, v in steps.items()]
    loads = {"time_limit_nan": dict(time_limit=nan), "time_limit_neg": dict(time_limit=-1),
             "time_limit_0": dict(time_limit=0), "time_limit_str": dict(time_limit="x"),
             "time_limit_bool": dict(time_limit=True), "n_beams_0": dict(n_beams=0),
             "n_beams_float": dict(n_beams=1.5), "n_beams_bool": dict(n_beams=True),
             "n_beams_1000": dict(n_beams=1000), "fov_nan": dict(fov=nan), "fov_0": dict(fov=0),
             "cutoff_0": dict(cutoff=0), "cutoff_inf": dict(cutoff=inf),
             "dt_0": dict(control_timestep=0), "dt_odd": dict(control_timestep=0.123),
             "dt_neg": dict(control_timestep=-0.25), "noise_neg": dict(start_noise=-1),
             "noise_nan": dict(start_noise=nan), "heading_inf": dict(heading_noise=inf),
             "cone_100": dict(goal_cone=100), "influence_0": dict(influence=0),
             "dead_band_neg": dict(dead_band=-1), "bonus_nan": dict(goal_bonus=nan)}
    out += [Case(f"api-load-{k}", _loadenv(**v), words=list(v)[0]) for k, v in loads.items()]
    out += [
        Case("api-load-scenario-number", lambda c: (lambda: qoselm_mj.load(123)),
             words="no such scenario"),
        Case("api-load-scenario-dir", lambda c: (lambda: qoselm_mj.load(str(c.tmp))),
             words="is a directory"),
        Case("api-load-time-limit-inf", _loadenv(time_limit=inf), refuse=False),
        Case("api-set-state-list", lambda c: (lambda: _td_agent().set_state([1])),
             words="expected a table"),
        Case("api-set-state-other-algo", lambda c: (
            lambda: _td_agent().set_state(_agent_state("q-oselm"))), words="agent"),
        Case("api-statefile-object", lambda c: (lambda: _statefile({"a": object()})),
             words="cannot store"),
        Case("api-statefile-tuple", lambda c: (lambda: _statefile({"a": (1, 2)})),
             words="cannot store"),
    ]
    return out


def _td_agent():
    from qoselm_mj.training.build import build_agent

    return build_agent(resolve("td"))


# ------------------------------------------------------------------------------ flags

def _resume_new(ctx):
    return ["train", "--out", ctx.tmp / "fresh", "--resume", "--algo", "td", "--episodes", "1",
            "--quiet"] + T5


def _one_row(ctx):
    from qoselm_mj.training.rundir import RunDir

    return None if len(RunDir(ctx.tmp / "fresh").read_metrics()) == 1 else (
        "silent wrong result", "not started")


def _noise_case(ctx):
    return lambda: _check_noise(ctx)


def _check_noise(ctx):
    from qoselm_mj.training.evaluate import evaluate

    res = evaluate(str(ctx.base), episodes=8, start_noise=3.0)
    bad = [r for r in res["results"] if r["collision"] and r["steps"] <= 2]
    if bad:
        raise Wrong(f"spawned in a box: {bad}")


def _report_link(ctx):
    run = ctx.run()
    ctx.file("secret.txt", "swordfish")
    (run / "video_best.mp4").symlink_to(ctx.tmp / "secret.txt")
    return ["report", run, "-o", ctx.tmp / "r.html"]


def _report_fake(ctx):
    run = ctx.run()
    (run / "video_best.mp4").write_text("not a video")
    return ["report", run, "-o", ctx.tmp / "r.html"]


class _Stdout:
    """A stdout whose writes fail as a closed pipe or a full disk does."""

    def __init__(self, exc):
        self.exc = exc

    def write(self, text):
        raise self.exc

    def flush(self):
        pass

    def fileno(self):
        import io

        raise io.UnsupportedOperation("no file descriptor")


def _stdout_case(exc, want_rc):
    def act(ctx):
        def go():
            real = sys.stdout
            sys.stdout = _Stdout(exc)
            try:
                rc = main(["evaluate", str(ctx.base), "--json"])
            finally:
                sys.stdout = real
            if rc != want_rc:
                raise Wrong(f"exit {rc}, wanted {want_rc}")
        return go
    return act


def flag_cases():
    return [
        Case("bench-steps-0", lambda c: ["bench", "env", "--steps", "0"], words="must be >= 1"),
        Case("random-obstacles-400", lambda c: ["train", "--set", "train.random_obstacles=400",
                                                "--out", c.tmp / "r", "--quiet"],
             words="random_obstacles"),
        Case("random-obstacles-201", lambda c: ["train", "--set", "train.random_obstacles=201",
                                                "--out", c.tmp / "r", "--quiet"],
             words="random_obstacles"),
        Case("preview-jpg", lambda c: ["scenario", "preview", PAPER, "-o", c.tmp / "x.jpg"],
             words="PNG"),
        Case("preview-no-suffix", lambda c: ["scenario", "preview", PAPER, "-o", c.tmp / "x"],
             words="PNG"),
        Case("render-avi", lambda c: ["render", c.base, "-o", c.tmp / "x.avi"], words=".mp4"),
        Case("report-txt", lambda c: ["report", c.base, "-o", c.tmp / "x.txt"], words=".html"),
        Case("episodes-negative", lambda c: ["train", "--episodes", "-1"], words="must be >= 1"),
        Case("seed-negative", lambda c: ["train", "--seed", "-1"], words="must be >= 0"),
        Case("time-limit-nan", lambda c: ["train", "--set", "env.time_limit=nan", "--out",
                                          c.tmp / "r"], words="finite"),
        Case("time-limit-inf", lambda c: ["train", "--set", "env.time_limit=inf", "--out",
                                          c.tmp / "r"], words="finite"),
        Case("n-hidden-huge", lambda c: ["train", "--set", "agent.n_hidden=1000000000",
                                         "--out", c.tmp / "r"], words="n_hidden"),
        Case("config-dev-zero", lambda c: ["train", "--config", "/dev/zero", "--out",
                                           c.tmp / "r"], words="config"),
        Case("config-dir", lambda c: ["train", "--config", c.tmp, "--out", c.tmp / "r"],
             words="config"),
        Case("evaluate-episodes-0", lambda c: ["evaluate", c.base, "--episodes", "0"],
             words="must be >= 1"),
        Case("evaluate-noise-nan", lambda c: ["evaluate", c.base, "--start-noise", "nan"],
             words="finite"),
        Case("evaluate-not-a-run", lambda c: ["evaluate", c.tmp], words="not a run"),
        Case("render-episode-0", lambda c: ["render", c.base, "--episode", "0"],
             words="start at 1"),
        Case("render-episode-99", lambda c: ["render", c.base, "--episode", "99", "-o",
                                             c.tmp / "v.mp4"], words="out of range"),
        Case("resume-without-out", lambda c: ["train", "--resume"], words="--out"),
        Case("resume-starts-a-new-run", _resume_new, refuse=False, check=_one_row),
        Case("evaluate-start-noise-3", _noise_case, refuse=False),
        Case("report-linked-video", _report_link, words="symbolic link"),
        Case("report-fake-video", _report_fake, words="not an MP4"),
        Case("stdout-disk-full", _stdout_case(OSError(28, "No space left on device"), 1),
             refuse=False),
        Case("stdout-closed-pipe", _stdout_case(BrokenPipeError(32, "Broken pipe"), 141),
             refuse=False),
    ]


# ------------------------------------------------------------------------------ round 2
#
# Issue 21: what an independent probe still broke (generator states, old pickles, links in
# a run, hangs, zip bombs, the lock, physics options in scenarios, crafted counters, ...).

def _cli(argv, timeout=90, env=None):
    """A CLI call in its own process (it may crash or hang): a callable for classify."""
    def go():
        try:
            p = subprocess.run([sys.executable, "-m", "qoselm_mj", *map(str, argv)],
                               capture_output=True, text=True, timeout=timeout,
                               env={**os.environ, **(env or {})})
        except subprocess.TimeoutExpired:
            raise Wrong(f"still running after {timeout} s", cls="hang") from None
        if p.returncode < 0:
            raise Wrong(f"killed by signal {-p.returncode}", cls="segfault")
        if "Traceback" in p.stderr:
            raise Wrong(p.stderr[-300:], cls="traceback")
        if p.returncode == 0:
            return
        lines = p.stderr.strip().splitlines()
        if p.returncode == 2 and len(lines) == 1 and lines[0].startswith("qoselm-mj"):
            raise ValueError(lines[0])
        raise Wrong(f"exit {p.returncode}: {p.stderr[-300:]!r}", cls="traceback")
    return go


def _edit_ckpt(run: Path, change) -> None:
    """Rewrite run's checkpoint.npz with change(state) applied (statefile: no pickle)."""
    from qoselm_mj import statefile

    st = statefile.load(run / "checkpoint.npz")
    change(st)
    statefile.save(run / "checkpoint.npz", st)


def _set(path: str, value):
    def change(st):
        node = st
        *head, last = path.split(".")
        for k in head:
            node = node[k]
        node[last] = value(node[last]) if callable(value) else value
    return change


GENERATOR_KINDS = {  # item 1: generator states numpy trusts (a crafted index crashes it)
    "task-pos-2e31": _set("task_random.state.pos", 2**31 - 1),
    "task-pos-1e6": _set("task_random.state.pos", 10**6),
    "task-pos-negative": _set("task_random.state.pos", -5),
    "task-key-short": _set("task_random.state.key", np.zeros(3, np.uint32)),
    "task-gauss-nan": _set("task_random.gauss", float("nan")),
    "agent-pcg-has-uint32-7": _set("agent.rng.has_uint32", 7),
    "agent-pcg-state-negative": _set("agent.rng.state.state", -1),
    "agent-mt-pos-huge": _set("agent.rng", {"bit_generator": "MT19937",
                                            "state": {"key": np.ones(624, np.uint32),
                                                      "pos": 2**31 - 1}}),
    "agent-philox-buffer-pos": _set("agent.rng", {
        "bit_generator": "Philox", "state": {"counter": np.zeros(4, np.uint64),
                                             "key": np.zeros(2, np.uint64)},
        "buffer": np.zeros(4, np.uint64), "buffer_pos": 2**40, "has_uint32": 0,
        "uinteger": 0}),
}


def _generator_case(kind, command) -> Case:
    def act(ctx):
        run = ctx.run()
        _edit_ckpt(run, GENERATOR_KINDS[kind])
        argv = {"resume": ["train", "--out", run, "--resume", "--episodes", "4", "--quiet"],
                "evaluate": ["evaluate", run, "--episodes", "2"]}[command]
        return _cli(argv)
    return Case(f"r2-generator-{kind}-{command}", act, words="checkpoint")


class _FakeDtype:
    """Pickles as numpy.dtype(name) with a crafted dtype state (fields, flags)."""

    def __init__(self, name, state):
        self.name, self.state = name, state

    def __reduce__(self):
        return (np.dtype, (self.name, False, True), self.state)


class _FakeArray:
    """Pickles as numpy's _reconstruct(ndarray) with raw bytes over a crafted dtype."""

    def __init__(self, dtype, raw, shape=(1,)):
        self.dtype, self.raw, self.shape = dtype, raw, shape

    def __reduce__(self):
        from numpy._core.multiarray import _reconstruct

        return (_reconstruct, (np.ndarray, (0,), b"b"),
                (1, self.shape, self.dtype, False, self.raw))


def _object_field_dtype():  # the probe's: an object field behind flags=0
    return _FakeDtype("V8", (3, "|", None, ("x",), {"x": (np.dtype("O"), 0)}, 8, 1, 0))


PICKLE_KINDS = {  # item 2: an old checkpoint.pkl is read without unpickling
    "object-field-flags0": lambda: _FakeArray(_object_field_dtype(), b"\x41" * 8),
    "f8-with-object-fields": lambda: _FakeArray(
        _FakeDtype("f8", (3, "<", None, ("x",), {"x": (np.dtype("O"), 0)}, 8, 1, 0)),
        b"\x41" * 8),
    "object-array": lambda: np.array([None, 1], dtype=object),
    "structured": lambda: np.zeros(2, dtype=[("x", "f8")]),
    "raw-too-short": lambda: _FakeArray(_FakeDtype("f8", (3, "<", None, None, None, -1, -1,
                                                          0)), b"\x00" * 4),
    "huge-shape": lambda: _FakeArray(_FakeDtype("f8", (3, "<", None, None, None, -1, -1, 0)),
                                     b"", shape=(2**39, 2**39)),
    "os-system": lambda: _Evil("/nonexistent/PWNED"),
}


def _pickle_case(kind, command) -> Case:
    def act(ctx):
        run = ctx.run()
        st = _base_state(ctx)
        st["agent"]["q"] = PICKLE_KINDS[kind]()
        (run / "checkpoint.npz").unlink()
        (run / "checkpoint.pkl").write_bytes(pickle.dumps(st, protocol=4))
        return {"evaluate": _cli(["evaluate", run, "--episodes", "1"]),
                "resume": ["train", "--out", run, "--resume", "--quiet"]}[command]
    # the retired opt-in is set: it must make no difference
    return Case(f"r2-pickle-{kind}-{command}", act, words="checkpoint.pkl",
                env={"QOSELM_MJ_ALLOW_PICKLE": "1"})


def _old_pickle_run(ctx, protocol):
    """A run whose checkpoint is an old checkpoint.pkl of its own (plain data): read."""
    run = ctx.run()
    st = _base_state(ctx)
    (run / "checkpoint.npz").unlink()
    (run / "manifest.json").unlink()  # old runs were made before runs kept records
    (run / "checkpoint.pkl").write_bytes(pickle.dumps(st, protocol=protocol))
    return run


def _old_pickle_evaluates(ctx, protocol):
    run = _old_pickle_run(ctx, protocol)
    return ["evaluate", run, "--episodes", "1"]


def _old_pickle_resumes(ctx):
    run = _old_pickle_run(ctx, 5)
    return ["train", "--out", run, "--resume", "--episodes", "3", "--quiet"]


def _converted(ctx):
    run = ctx.tmp / "run"
    if (run / "checkpoint.pkl").exists() or not (run / "checkpoint.npz").is_file():
        return "silent wrong result", "the old checkpoint.pkl was not replaced by .npz"
    from qoselm_mj.training.rundir import RunDir

    if len(RunDir(run).read_metrics()) != 3:
        return "silent wrong result", "did not continue to 3 episodes"
    return None


ARRAY_SETTINGS = {  # item 12: a 2-element array where check_checkpoint compares a setting
    "config-seed": "config.seed", "env-time-limit": "config.env.time_limit",
    "agent-gamma": "config.agent.gamma", "scenario-sha256": "scenario_sha256",
}


def _array_setting_case(kind) -> Case:
    def act(ctx):
        run = ctx.run()
        _edit_ckpt(run, _set(ARRAY_SETTINGS[kind], np.zeros(2)))
        return ["train", "--out", run, "--resume", "--episodes", "3", "--quiet"]
    return Case(f"r2-checkpoint-array-{kind}", act, words="checkpoint")


def _pkl_other_seed(ctx):  # item 13: errors about an old .pkl name the .pkl
    run = ctx.run()
    st = _base_state(ctx)
    st["config"]["seed"] = 7
    (run / "checkpoint.npz").unlink()
    (run / "checkpoint.pkl").write_bytes(pickle.dumps(st))
    return ["train", "--out", run, "--resume", "--episodes", "3", "--quiet"]


def _resume_same_set(ctx):  # item 13: a --set equal to the saved value is no change
    return ["train", "--out", ctx.run(), "--resume", "--episodes", "3", "--quiet",
            "--set", "env.time_limit=5.0"]


def _noisy_run_pos(ctx):
    """The probe's segfault: a run whose task draws start noise, its MT19937 pos crafted."""
    run = ctx.tmp / "noisy"
    cfg = resolve("td", None, ["env.time_limit=5.0", "env.start_noise=0.2"],
                  scenario="paper_fig7", episodes=2, seed=0)
    from qoselm_mj.training.train import train

    train(cfg, run, quiet=True)
    _edit_ckpt(run, _set("task_random.state.pos", 2**31 - 1))
    return _cli(["train", "--out", run, "--resume", "--episodes", "4", "--quiet"])


def round2_checkpoint_cases():
    out = [Case("r2-generator-start-noise-pos-2e31-resume", _noisy_run_pos, words="pos")]
    out += [_generator_case(k, c) for k in GENERATOR_KINDS for c in ("resume", "evaluate")]
    out += [_pickle_case(k, c) for k in PICKLE_KINDS for c in ("evaluate", "resume")]
    out += [Case(f"r2-old-pickle-protocol-{p}-evaluates",
                 lambda c, p=p: _old_pickle_evaluates(c, p), refuse=False) for p in (2, 4, 5)]
    out += [Case("r2-old-pickle-resumes-and-converts", _old_pickle_resumes, refuse=False,
                 check=_converted)]
    out += [_array_setting_case(k) for k in ARRAY_SETTINGS]
    out += [Case("r2-checkpoint-seed-list", lambda c: (_edit_ckpt(c.run(), _set(
        "config.seed", [0])), ["train", "--out", c.run(), "--resume", "--quiet"])[1],
        words="seed")]
    out += [Case("r2-pkl-errors-name-the-pkl", _pkl_other_seed, words="checkpoint.pkl"),
            Case("r2-resume-set-same-value", _resume_same_set, refuse=False),
            Case("r2-resume-set-other-value", lambda c: _resume_same_set(c)[:-1]
                 + ["env.time_limit=6.0"], words="env.time_limit")]
    return out


def round2_cases():
    return (round2_checkpoint_cases() + round2_link_cases() + round2_bomb_cases()
            + round2_hang_cases() + round2_lock_cases() + round2_api_cases()
            + round2_counter_cases() + round2_edit_cases() + round2_output_cases()
            + round2_empty_path_cases() + round2_force_cases() + round2_reproduce_cases()
            + [_physics_case(k, h) for k in PHYSICS for h in ("check", "train", "include")])

# -- item 3: links inside a run (a real symlinked folder)

def _linked_episodes(ctx, to_other_run):
    run = ctx.run()
    if to_other_run:
        other = ctx.run("other")
        target = other / "episodes"
    else:
        target = ctx.tmp / "outside"
        target.mkdir()
        (target / "keep.txt").write_text("a user's folder")
    shutil.rmtree(run / "episodes")
    (run / "episodes").symlink_to(target, target_is_directory=True)
    return run


def _linked_arenas(ctx):
    run = ctx.run()
    (ctx.tmp / "elsewhere").mkdir()
    (run / "arenas").symlink_to(ctx.tmp / "elsewhere", target_is_directory=True)
    return run


def round2_link_cases():
    out = []
    for other in (True, False):
        name = "other-run" if other else "outside"
        out += [
            Case(f"r2-episodes-link-to-{name}-resume", lambda c, o=other: [
                "train", "--out", _linked_episodes(c, o), "--resume", "--episodes", "3",
                "--quiet"], words="symbolic link"),
            Case(f"r2-episodes-link-to-{name}-render", lambda c, o=other: [
                "render", _linked_episodes(c, o), "--episode", "1", "-o", c.tmp / "v.mp4"],
                words="symbolic link"),
            Case(f"r2-episodes-link-to-{name}-force", lambda c, o=other: [
                "train", "--out", _linked_episodes(c, o), "--force", "--episodes", "1",
                "--quiet"] + T5, words="symbolic link"),
        ]
    out += [Case("r2-arenas-link-resume", lambda c: ["train", "--out", _linked_arenas(c),
                                                       "--resume", "--episodes", "3",
                                                       "--quiet"], words="symbolic link")]
    return out


# -- item 5: zip bombs and member counts (refused from the zip directory)

_BOMBS: dict = {}


def _bomb(kind) -> bytes:
    """A real zip bomb: one .npy member of 512 MiB of zeros (about 0.5 MB deflated), or
    100,000 tiny members."""
    import io
    import zipfile

    if kind in _BOMBS:
        return _BOMBS[kind]
    buf = io.BytesIO()
    if kind == "inflate":
        n = 2**29
        hdr = io.BytesIO()
        np.lib.format.write_array_header_1_0(hdr, {"descr": "<f8", "fortran_order": False,
                                                   "shape": (n // 8,)})
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED, compresslevel=9) as zf:
            zf.writestr("tree.npy", _npy(_tree_bytes({"format": "qoselm-mj-state",
                                                      "version": 1, "tree": {"$array": "a0"}})))
            with zf.open("a0.npy", "w", force_zip64=True) as f:
                f.write(b"\x93NUMPY\x01\x00" + hdr.getvalue()[8:])
                zeros = bytes(2**24)
                for _ in range(n // 2**24):
                    f.write(zeros)
    else:
        with zipfile.ZipFile(buf, "w") as zf:
            for i in range(100_000):
                zf.writestr(f"a{i}.npy", _npy(np.zeros(1)))
    _BOMBS[kind] = buf.getvalue()
    return _BOMBS[kind]


# The child's own peak (VmHWM, kB): getrusage's ru_maxrss keeps the forking parent's peak
# across exec, which is pytest's hundreds of MB in a full run.
_PEAK = ("import sys\nfrom qoselm_mj import statefile\n"
         "try:\n    statefile.{fn}(sys.argv[1])\n"
         "except statefile.StateFileError as e:\n    print(e, file=sys.stderr)\n"
         "print([ln.split()[1] for ln in open('/proc/self/status') "
         "if ln.startswith('VmHWM')][0])\n")


def _bomb_api(ctx, kind, fn):
    p = ctx.file(f"bomb-{kind}.npz", _bomb(kind))

    def go():
        t0 = __import__("time").perf_counter()
        try:
            r = subprocess.run([sys.executable, "-c", _PEAK.format(fn=fn), str(p)],
                               capture_output=True, text=True, timeout=30)
        except subprocess.TimeoutExpired:
            raise Wrong("still reading after 30 s", cls="hang") from None
        peak_mb = int(r.stdout.split()[-1]) / 1024
        if peak_mb > 300:  # the bomb was inflated: resource exhaustion
            raise Wrong(f"peak RSS {peak_mb:.0f} MB after "
                        f"{__import__('time').perf_counter() - t0:.0f} s", cls="hang")
        if r.stderr.strip():
            raise ValueError(r.stderr.strip())
    return go


def _bomb_checkpoint(ctx, kind):
    run = ctx.run()
    (run / "checkpoint.npz").write_bytes(_bomb(kind))
    return _cli(["evaluate", run, "--episodes", "1"], timeout=40)


def _bomb_episode(ctx, kind):
    run = ctx.run()
    (run / "episodes" / "000001.npz").write_bytes(_bomb(kind))
    return _cli(["render", run, "--episode", "1", "-o", ctx.tmp / "v.mp4"], timeout=40)


def round2_bomb_cases():
    out = []
    for kind, words in (("inflate", "zip bomb"), ("members", "members")):
        out += [Case(f"r2-zip-{kind}-statefile-load", lambda c, k=kind: _bomb_api(c, k, "load"),
                     words=words),
                Case(f"r2-zip-{kind}-read-arrays", lambda c, k=kind: _bomb_api(
                    c, k, "read_arrays"), words=words),
                Case(f"r2-zip-{kind}-evaluate", lambda c, k=kind: _bomb_checkpoint(c, k),
                     words=words),
                Case(f"r2-zip-{kind}-render", lambda c, k=kind: _bomb_episode(c, k),
                     words=words)]
    return out

# -- item 4: hangs (a real FIFO as an asset; seed and grid caps; big observations)

def _paper_with(ctx, inner: str, where: str = "worldbody", name="s.xml") -> Path:
    """paper_fig7 with `inner` added as the first child of <where> (or of <mujoco>)."""
    text = PAPER.read_text()
    if where == "mujoco":
        text = text.replace("<mujoco", "<!---->\n<mujoco", 1)
        i = text.index(">", text.index("<mujoco")) + 1
    else:
        i = text.index(">", text.index(f"<{where}")) + 1
    return ctx.file(name, text[:i] + "\n" + inner + "\n" + text[i:])


def _fifo_asset(ctx, tag):
    fifo = ctx.tmp / "pipe.png"
    os.mkfifo(fifo)
    asset = {"texture": '<texture name="t" type="2d" file="pipe.png"/>',
             "mesh": '<mesh name="m" file="pipe.png"/>',
             "hfield": '<hfield name="h" file="pipe.png"/>',
             "model": '<model name="mm" file="pipe.png"/>',
             "skybox": '<texture name="sky" type="skybox" fileup="pipe.png" '
                       'filedown="pipe.png" fileleft="pipe.png" fileright="pipe.png" '
                       'filefront="pipe.png" fileback="pipe.png"/>'}[tag]
    p = _paper_with(ctx, f"<asset>{asset}</asset>", "mujoco")
    return _cli(["scenario", "check", p], timeout=30)


def _dev_zero_asset(ctx):
    p = _paper_with(ctx, '<asset><texture name="t" type="2d" file="/dev/zero"/></asset>',
                    "mujoco")
    return _cli(["scenario", "check", p], timeout=30)


def _big_obs(ctx, cls_name, shape):
    def go():
        import gymnasium as gym
        from gymnasium import spaces

        from qoselm_mj.learn import learners

        class Img(gym.Env):
            observation_space = spaces.Box(0, 255, shape, np.uint8)
            action_space = spaces.Discrete(3)

            def reset(self, seed=None, options=None):
                return np.zeros(shape, np.uint8), {}

            def step(self, a):
                return np.zeros(shape, np.uint8), 0.0, False, True, {}

        getattr(learners, cls_name)(Img(), seed=0)
    return go


def round2_hang_cases():
    out = [Case(f"r2-fifo-{tag}-asset-check", lambda c, t=tag: _fifo_asset(c, t),
                words="not a regular file")
           for tag in ("texture", "mesh", "hfield", "model", "skybox")]
    out += [Case("r2-dev-zero-texture-check", _dev_zero_asset, words="not a regular file")]
    out += [
        Case("r2-sweep-seeds-1e8", lambda c: _cli(["sweep", "--seeds", "1-100000000", "--out",
                                                     c.tmp / "sw", "--quiet"], timeout=30),
             words="seeds"),
        Case("r2-sweep-seed-list-long", lambda c: _cli(
            ["sweep", "--seeds", ",".join(map(str, range(12000))), "--out", c.tmp / "sw",
             "--quiet"], timeout=30), words="seeds"),
        Case("r2-sweep-grid-huge", lambda c: _cli(
            ["sweep", "--seeds", "1"] + sum((["--grid", f"agent.{k}=" + ",".join(
                str(0.01 * i + 0.01) for i in range(40))] for k in ("gamma", "kappa",
                                                                    "epsilon")), [])
            + ["--out", c.tmp / "sw", "--quiet"], timeout=30), words="sweep runs at most"),
        Case("r2-sweep-grid-duplicate-value", lambda c: [
            "sweep", "--seeds", "1", "--grid", "agent.n_hidden=32,32", "--out", c.tmp / "sw",
            "--quiet"], words="listed twice"),
        Case("r2-sweep-grid-values-one-name", lambda c: [
            "sweep", "--seeds", "1", "--grid", "agent.gamma=0.9,0_9", "--out", c.tmp / "sw",
            "--quiet"], words="gamma"),
    ]
    out += [Case(f"r2-{cls.lower()}-image-84x84x3", lambda c, k=cls: _big_obs(c, k, (84, 84, 3)),
                 words="inputs") for cls in ("PSOELM", "PSOELMBatch", "QOSELM")]
    return out


# -- item 9: a scenario's <option> / <size> (refused, one line naming the attribute)

PHYSICS = {
    "gravity": '<option gravity="0 0 10"/>', "wind": '<option wind="5 0 0"/>',
    "density": '<option density="1000"/>', "viscosity": '<option viscosity="3"/>',
    "iterations": '<option iterations="1"/>', "timestep": '<option timestep="0.1"/>',
    "contact-disable": '<option><flag contact="disable"/></option>',
    "nconmax": '<size nconmax="1"/>', "memory": '<size memory="1M"/>',
}


def _physics_case(kind, how) -> Case:
    def act(ctx):
        p = _paper_with(ctx, PHYSICS[kind], "mujoco")
        if how == "check":
            return ["scenario", "check", p]
        if how == "include":
            inc = ctx.file("opt.xml", f"<mujoco>{PHYSICS[kind]}</mujoco>")
            q = _paper_with(ctx, f'<include file="{inc.name}"/>', "mujoco", name="inc.xml")
            return ["scenario", "check", q]
        return ["train", "--scenario", p, "--episodes", "1", "--out", ctx.tmp / "r",
                "--quiet"] + T5
    attr = PHYSICS[kind].split()[1].split("=")[0] if " " in PHYSICS[kind] else "flag"
    return Case(f"r2-scenario-{kind}-{how}", act, words=attr.strip("<>"))

# -- item 8: the lock cannot be removed from under its holder; a run killed while its first
# file was written starts again

_API_HOLDER = """
import sys, time
from qoselm_mj.training.rundir import RunDir
with RunDir(sys.argv[1]).lock("train"):
    print("locked", flush=True)
    time.sleep(120)
"""


def _held_then_unlinked(ctx, argv_of):
    run = ctx.run()
    proc = subprocess.Popen([sys.executable, "-c", _API_HOLDER, str(run)],
                            stdout=subprocess.PIPE, text=True)
    ctx.holder = proc
    assert proc.stdout.readline().strip() == "locked"
    (run / ".lock").unlink()  # the probe: rm RUN/.lock while a trainer holds it
    return argv_of(ctx, run)


def _first_file_killed(ctx, with_lock=True, at="config.toml"):
    """A folder as a writer killed at its first file leaves it: the records name
    config.toml as being written and its temporary file is there (at="config.toml"), or
    the records themselves were being written (at="manifest.json")."""
    from qoselm_mj.training.rundir import MANIFEST_FORMAT

    run = ctx.tmp / "killed"
    run.mkdir()
    if at == "config.toml":
        (run / "manifest.json").write_text(json.dumps({
            "format": MANIFEST_FORMAT, "version": 1, "files": {"config.toml": ["a" * 64]},
            "writing": ["config.toml"]}))
        (run / ".config.toml.k3j9x0ab.part").write_text("algo = 'td'\n[env")
    else:
        (run / ".manifest.json.k3j9x0ab.part.json").write_text('{"format"')
    if with_lock:
        (run / ".lock").write_text("")
    return run


def _started(ctx):
    from qoselm_mj.training.rundir import RunDir

    run = RunDir(ctx.tmp / "killed")
    if len(run.read_metrics()) != 1:
        return "silent wrong result", "not started"
    if any(".part" in p.name for p in run.path.iterdir()):
        return "silent wrong result", "the stale part file is still there"
    return None


def round2_lock_cases():
    return [
        Case("r2-lock-unlinked-force", lambda c: _held_then_unlinked(
            c, lambda c, r: FORCE + ["--out", r]), words="being written by another process"),
        Case("r2-lock-unlinked-resume", lambda c: _held_then_unlinked(
            c, lambda c, r: ["train", "--out", r, "--resume", "--quiet"]),
            words="being written by another process"),
        Case("r2-lock-unlinked-render-into-run", lambda c: _held_then_unlinked(
            c, lambda c, r: ["render", r, "--episode", "1", "--size", "160x128", "-o",
                             r / "video_1.mp4"]), words="being written by another process"),
        Case("r2-killed-at-first-file-resume", lambda c: [
            "train", "--out", _first_file_killed(c), "--resume", "--algo", "td",
            "--episodes", "1", "--quiet"] + T5, refuse=False, check=_started),
        Case("r2-killed-at-first-file-train", lambda c: [
            "train", "--out", _first_file_killed(c, False), "--algo", "td", "--episodes", "1",
            "--quiet"] + T5, refuse=False, check=_started),
        Case("r3-killed-at-first-manifest-resume", lambda c: [
            "train", "--out", _first_file_killed(c, at="manifest.json"), "--resume", "--algo",
            "td", "--episodes", "1", "--quiet"] + T5, refuse=False, check=_started),
        Case("r3-user-part-file-alone-not-empty", lambda c: (
            c.file("killed/.config.toml.mybackup.part", "mine"), [
                "train", "--out", c.tmp / "killed", "--algo", "td", "--episodes", "1",
                "--quiet"] + T5)[-1], words="already exists"),
        Case("r2-foreign-part-file-not-empty", lambda c: (
            c.file("killed/.config.toml.k3j9x0ab.part", "mine"),
            c.file("killed/notes.txt", "mine"), [
                "train", "--out", c.tmp / "killed", "--algo", "td", "--episodes", "1",
                "--quiet"] + T5)[-1], words="already exists"),
    ]

# -- items 11 and 12: API inputs that gave tracebacks or silent wrong results

def _api(f):
    return lambda ctx: f


def _load_call(**kw):
    def go():
        from qoselm_mj.world.task import load

        load("paper_fig7", **kw)
    return go


def _load_text():
    from qoselm_mj.world.task import load

    load(PAPER.read_text())


def _gym_make(**kw):
    def go():
        import gymnasium

        import qoselm_mj.gym  # noqa: F401

        env = gymnasium.make("QoselmMJ-v0", **kw)
        env.reset(seed=0)
        img = env.render()
        if img is None or 0 in getattr(img, "shape", (0,)):
            raise Wrong(f"render gave {None if img is None else img.shape}")
    return go


def _gym_step(action):
    def go():
        from qoselm_mj.gym import make_env

        env = make_env()
        env.reset(seed=0)
        env.step(action)
    return go


class _Box4:
    """A 4-input Gymnasium env whose reward and observations can be set."""

    def __new__(cls, reward=0.0, obs=None):
        import gymnasium as gym
        from gymnasium import spaces

        class Env(gym.Env):
            observation_space = spaces.Box(-1.0, 1.0, (4,), np.float64)
            action_space = spaces.Discrete(3)

            def reset(self, seed=None, options=None):
                super().reset(seed=seed)
                self.t = 0
                return np.zeros(4), {}

            def step(self, a):
                self.t += 1
                return (np.zeros(4) if obs is None else obs), reward, False, self.t >= 5, {}
        return Env()


def _learn_reward(cls_name, reward):
    def go():
        from qoselm_mj.learn import learners

        m = getattr(learners, cls_name)(_Box4(reward=reward), seed=0)
        m.learn(total_timesteps=12)
        q = m.q_values(np.zeros(4))
        if not np.all(np.isfinite(q)):
            raise Wrong(f"learned Q values {q}")
    return go


def _predict(cls_name, obs):
    def go():
        from qoselm_mj.learn import learners

        m = getattr(learners, cls_name)(_Box4(), seed=0)
        a, _ = m.predict(obs)
        raise Wrong(f"predict gave action {a} for {obs!r}")
    return go


def _saved_before_learning(ctx, cls_name):
    def go():
        from qoselm_mj.learn import learners

        cls = getattr(learners, cls_name)
        m = cls(_Box4(), seed=0)
        p = m.save(ctx.tmp / "m.npz")
        again = cls.load(p)
        if not np.array_equal(again.q_values(np.zeros(4)), m.q_values(np.zeros(4))):
            raise Wrong("the loaded learner predicts other Q values")
    return go


_CTRL_C_AT_IMPORT = """
import sys
class Interrupt:
    def find_spec(self, name, path=None, target=None):
        if name == "mujoco":
            raise KeyboardInterrupt
sys.meta_path.insert(0, Interrupt())
from qoselm_mj.cli import main
sys.exit(main(["list"]))
"""


def _ctrl_c_at_import():
    r = subprocess.run([sys.executable, "-c", _CTRL_C_AT_IMPORT], capture_output=True,
                       text=True, timeout=60)
    if "Traceback" in r.stderr:
        raise Wrong(r.stderr[-300:], cls="traceback")
    if r.returncode != 130 or "interrupted" not in r.stderr:
        raise Wrong(f"exit {r.returncode}: {r.stderr.strip()[-200:]}")


def round2_api_cases():
    out = [
        Case("r2-load-time-limit-str", _api(_load_call(time_limit="10")), words="time_limit"),
        Case("r2-load-control-timestep-1e9", _api(_load_call(control_timestep=1e9)),
             words="control_timestep"),
        Case("r2-load-seed-1.5", _api(_load_call(seed=1.5)), words="seed"),
        Case("r2-load-seed-str", _api(_load_call(seed="s")), words="seed"),
        Case("r2-load-seed-nan", _api(_load_call(seed=float("nan"))), words="seed"),
        Case("r2-load-seed-bool", _api(_load_call(seed=True)), words="seed"),
        Case("r2-load-xml-text", _api(_load_text), words="MJCF text"),
        Case("r2-gym-render-mode-human", _api(_gym_make(render_mode="human")),
             words="render_mode"),
        Case("r2-gym-render-size-0", _api(_gym_make(render_mode="rgb_array",
                                                   render_size=(0, 0))), words="render_size"),
        Case("r2-gym-render-size-negative", _api(_gym_make(render_mode="rgb_array",
                                                          render_size=(-5, 10))),
             words="render_size"),
        Case("r2-gym-render-size-ok", _api(_gym_make(render_mode="rgb_array",
                                                    render_size=(64, 48))), refuse=False),
        Case("r2-gym-step-str", _api(_gym_step("0")), words="action"),
        Case("r2-gym-step-float", _api(_gym_step(1.7)), words="action"),
        Case("r2-gym-step-numpy-int", _api(_gym_step(np.int64(1))), refuse=False),
        Case("r2-ctrl-c-during-import-mujoco", _api(_ctrl_c_at_import), refuse=False),
        Case("r2-set-weight-scale-1e308", lambda c: [
            "train", "--set", "agent.weight_scale=1e308", "--out", c.tmp / "r", "--quiet"],
            words="weight_scale"),
        Case("r2-export-n-beams-100000", lambda c: [
            "scenario", "export", PAPER, "--n-beams", "100000", "-o", c.tmp / "m.xml"],
            words="n-beams"),
    ]
    for cls in ("QOSELM", "PSOELM", "TabularTD"):
        out += [Case(f"r2-{cls.lower()}-reward-{name}", _api(_learn_reward(cls, r)),
                     words="reward")
                for name, r in (("nan", float("nan")), ("inf", float("inf")),
                                ("1e308", 1e308))]
        out += [Case(f"r2-{cls.lower()}-predict-{name}", _api(_predict(cls, o)),
                     words="observation")
                for name, o in (("nan", np.full(4, np.nan)), ("inf", np.full(4, np.inf)),
                                ("complex", np.full(4, 1 + 1j)))]
        out += [Case(f"r2-{cls.lower()}-saved-before-learning-loads",
                     lambda c, k=cls: _saved_before_learning(c, k), refuse=False)]
    return out

# -- item 11: crafted counters and weights in a checkpoint

COUNTER_KINDS = {
    "agent-episode-negative": _set("agent.episode", -5),
    "agent-episode-1e40": _set("agent.episode", 10**40),
    "agent-episode-float": _set("agent.episode", 1.5),
    "agent-steps-negative": _set("agent.steps", -1),
    "rows-emptied": _set("rows", []),
    "q-nan": _set("agent.q", lambda q: np.full_like(q, np.nan)),
    "q-inf": _set("agent.q", lambda q: np.full_like(q, np.inf)),
    "td-abs-nan": _set("agent.td_abs", float("nan")),
}


def _counter_case(kind, command) -> Case:
    def act(ctx):
        run = ctx.run()
        _edit_ckpt(run, COUNTER_KINDS[kind])
        return {"resume": ["train", "--out", run, "--resume", "--episodes", "3", "--quiet"],
                "evaluate": ["evaluate", run, "--episodes", "1"]}[command]
    return Case(f"r2-checkpoint-{kind}-{command}", act, words="checkpoint")


def round2_counter_cases():
    return [_counter_case(k, c) for k in COUNTER_KINDS for c in ("resume", "evaluate")]

# -- item 10: scenario edit and a run's own files; links and owners kept

def _edit_run_copy(ctx, via):
    run = ctx.run()
    target = run / "scenario.xml"
    if via == "link":
        (ctx.tmp / "link.xml").symlink_to(target)
        target = ctx.tmp / "link.xml"
    elif via == "out":
        return ["scenario", "edit", PAPER, "move", "goal", "--pos", "8.5", "9", "-o",
                run / "scenario.xml", "--force"]
    return ["scenario", "edit", target, "move", "goal", "--pos", "8.5", "9"]


def _edit_hard_link(ctx):
    p = _copy_paper(ctx, "real.xml")
    os.link(p, ctx.tmp / "hard.xml")
    return ["scenario", "edit", p, "move", "goal", "--pos", "8.5", "9"]


def _hard_link_kept(ctx):
    a, b = ctx.tmp / "real.xml", ctx.tmp / "hard.xml"
    if os.stat(a).st_ino != os.stat(b).st_ino:
        return "data loss", "the hard link was broken (the other name keeps the old text)"
    if 'pos="8.5 9 0"' not in b.read_text():
        return "silent wrong result", "not edited"
    return None


def _edit_other_owner(ctx):
    p = _copy_paper(ctx, "owned.xml")
    os.chown(p, 12345, 12345)
    return ["scenario", "edit", p, "move", "goal", "--pos", "8.5", "9"]


def _owner_kept(ctx):
    st = os.stat(ctx.tmp / "owned.xml")
    if (st.st_uid, st.st_gid) != (12345, 12345):
        return "data loss", f"owner reset to {st.st_uid}:{st.st_gid}"
    return None


def round2_edit_cases():
    out = [Case(f"r2-edit-run-scenario-{via}", lambda c, v=via: _edit_run_copy(c, v),
                words="a file of the run") for via in ("direct", "link", "out")]
    out += [Case("r2-edit-keeps-hard-link", _edit_hard_link, refuse=False,
                 check=_hard_link_kept)]
    if os.geteuid() == 0:
        out += [Case("r2-edit-keeps-owner", _edit_other_owner, refuse=False,
                     check=_owner_kept)]
    return out

# -- item 6: outputs replace an existing file only with --force; a run's records never

def _mine(ctx, name, data="a user's file"):
    return ctx.file(name, data)


def round2_output_cases():
    out = []
    for rec in ("checkpoint.npz", "metrics.csv", "scenario.xml", "config.toml",
                "episodes/000001.npz"):
        for force in ((), ("--force",)):
            out.append(Case(f"r2-trace-o-run-{rec.replace('/', '-')}{'-force' if force else ''}",
                            lambda c, r=rec, f=force: ["trace", c.run(), "-o", c.run() / r,
                                                       *f], words="a record of the run"))
    out += [
        Case("r2-trace-o-existing", lambda c: ["trace", c.run(), "-o", _mine(c, "t.json")],
             words="already exists"),
        Case("r2-trace-o-existing-force", lambda c: ["trace", c.run(), "-o",
                                                     _mine(c, "t.json"), "--force"],
             refuse=False),
        Case("r2-render-o-existing", lambda c: ["render", c.base, "--episode", "1", "--size",
                                                "160x128", "-o", _mine(c, "v.mp4")],
             words="already exists"),
        Case("r2-render-still-existing", lambda c: ["render", c.base, "--still", "-o",
                                                    _mine(c, "p.png")], words="already exists"),
        Case("r2-render-gif-existing", lambda c: ["render", c.base, "--episode", "1", "--gif",
                                                  "--size", "160x128", "-o",
                                                  _mine(c, "v.gif")], words="already exists"),
        Case("r2-report-o-existing", lambda c: ["report", c.base, "--no-video", "-o",
                                                _mine(c, "r.html")], words="already exists"),
        Case("r2-report-o-run-status", lambda c: ["report", c.base, "--no-video", "-o",
                                                  c.run() / "status.html"], refuse=False),
        Case("r2-preview-o-existing", lambda c: ["scenario", "preview", PAPER, "-o",
                                                 _mine(c, "p.png")], words="already exists"),
        Case("r2-preview-o-run-record", lambda c: ["scenario", "preview", PAPER, "-o",
                                                   c.run() / "scenario.xml", "--force"],
             words="a record of the run"),
        Case("r2-export-o-run-scenario", lambda c: ["scenario", "export", PAPER, "-o",
                                                    c.run() / "scenario.xml", "--force"],
             words="a record of the run"),
        Case("r2-new-o-run-scenario", lambda c: ["scenario", "new", "--obstacles", "2", "--seed", "1", "-o",
                                                 c.run() / "scenario.xml", "--force"],
             words="a record of the run"),
    ]
    return out

def round2_empty_path_cases():
    return [
        Case("r2-train-out-empty", lambda c: ["train", "--out", "", "--quiet"] + T5,
             words="empty path"),
        Case("r2-render-o-empty", lambda c: ["render", c.base, "-o", ""], words="empty path"),
        Case("r2-report-o-empty", lambda c: ["report", c.base, "-o", ""], words="empty path"),
        Case("r2-trace-o-empty", lambda c: ["trace", c.base, "-o", ""], words="empty path"),
        Case("r2-sweep-out-empty", lambda c: ["sweep", "--seeds", "1", "--out", ""],
             words="empty path"),
    ]

# -- item 7: --force deletes only what the run's records say it wrote

def _force_with(rel):
    def act(ctx):
        run = ctx.run()
        ctx.file(f"run/{rel}", _npz({"x": np.zeros(2)}) if rel.endswith(".npz") else "mine")
        return FORCE + ["--out", run]
    return act


def round2_force_cases():
    return [Case(f"r2-force-keeps-{rel.replace('/', '-')}", _force_with(rel),
                 words="holds files a run does not write")
            for rel in ("episodes/000099.npz", "episodes/0000001.npz", "arenas/000001.xml")]

def _reproduce_into(ctx, what):
    o = ctx.tmp / "O"
    if what == "user-results":
        ctx.file("O/results.json", '{"my": "numbers"}')
    elif what == "user-report":
        ctx.file("O/REPORT.md", "# my notes")
    else:  # reproduce's own results of another budget (e.g. the full one)
        ctx.file("O/results.json", json.dumps({"definitions": {}, "settings": {"runs": 50},
                                               "experiments": {"table1": {}}}))
    return ["reproduce", "table1", "--quick", "--runs", "1", "--out", o, "--quiet"]


def round2_reproduce_cases():  # item 6 (and issue 22's hand-over): reproduce's --out
    return [Case("r2-reproduce-over-user-results-json", lambda c: _reproduce_into(
                 c, "user-results"), words="not a results.json"),
            Case("r2-reproduce-over-user-report-md", lambda c: _reproduce_into(
                 c, "user-report"), words="REPORT.md"),
            Case("r2-reproduce-over-another-budget", lambda c: _reproduce_into(
                 c, "other-budget"), words="other settings")]

#@@ROUND2@@

# ------------------------------------------------------------------------------ round 3
# Issue 21's leftovers: a run's records (RUN/manifest.json, the sha256 of every file the
# project wrote) against another run's or an edited file (item 11), --force and the lock
# deleting only what the records name (item 7), report A B over ./report.html (item 6),
# an image-sized PSO-ELM (item 4).

def _r3_edit(name):
    def change(p: Path):
        if name == "metrics.csv":
            lines = p.read_text().splitlines()
            head, row = lines[0].split(","), lines[1].split(",")
            i = head.index("greedy_return")
            row[i] = repr(float(row[i]) + 1.0)
            p.write_text("\n".join([lines[0], ",".join(row)] + lines[2:]) + "\n")
        elif name == "status.json":
            p.write_text('{"episodes_done": 2, "episodes_planned": 60, "complete": false}\n')
        elif name == "config.toml":
            p.write_text(p.read_text() + "\n# the same settings\n")
        elif name == "scenario.json":
            p.write_text(json.dumps(dict(json.loads(p.read_text()), source="elsewhere.xml")))
        else:  # an episode or the checkpoint: a valid file with other values
            z = _load(p)
            k = "greedy_reward" if "greedy_reward" in z else None
            if k is None:
                from qoselm_mj import statefile

                st = statefile.load(p)
                st["rows"][0]["wall_s"] = 123.0
                statefile.save(p, st)
                return
            z[k] = z[k] + 0.5
            p.write_bytes(_npz(z))
    return change


R3_FILES = ("config.toml", "metrics.csv", "status.json", "episodes/000001.npz",
            "episodes/000002.npz", "checkpoint.npz", "scenario.json")
R3_READERS = {
    "report": lambda c, r: ["report", r, "--no-video", "-o", c.tmp / "r.html"],
    "render": lambda c, r: ["render", r, "--episode", "1", "-o", c.tmp / "v.mp4"],
    "render-greedy": lambda c, r: ["render", r, "--episode", "greedy", "--size", "160x128",
                                   "-o", c.tmp / "v.mp4"],
    "evaluate": lambda c, r: ["evaluate", r, "--episodes", "1"],
    "trace": lambda c, r: ["trace", r, "-o", c.tmp / "t.json"],
}


def _r3_foreign(name, how, reader):
    def act(ctx):
        run = ctx.run()
        if how == "other-run":
            shutil.copy(ctx.other / name, run / name)
        else:
            _r3_edit(name)(run / name)
        return R3_READERS[reader](ctx, run)
    return act


def r3_foreign_cases():
    out = []
    for name in R3_FILES:  # each with the readers that read it
        readers = {"config.toml": ["report", "render", "trace", "evaluate"],
                   "metrics.csv": ["report", "render"],
                   "status.json": ["report", "render"],
                   "episodes/000001.npz": ["report", "render", "trace"],
                   "episodes/000002.npz": ["report", "trace"],
                   "checkpoint.npz": ["report", "render-greedy", "evaluate"],
                   "scenario.json": ["report", "render", "evaluate"]}[name]
        for how in ("other-run", "edited"):
            if how == "other-run" and name == "scenario.json":
                continue  # (the same scenario: the other run's scenario.json is the same)
            words = ("not this run's checkpoint" if (how, name) == ("other-run",
                                                                    "checkpoint.npz")
                     else "this run wrote")
            out += [Case(f"r3-{how}-{name.replace('/', '-')}-{r}", _r3_foreign(name, how, r),
                         words=words) for r in readers]
    return out


def _legacy_run(ctx) -> Path:
    run = ctx.run()
    (run / "manifest.json").unlink()  # a run from before the records
    return run


def _extra_row(ctx):
    run = _legacy_run(ctx)
    lines = (run / "metrics.csv").read_text().splitlines()
    (run / "metrics.csv").write_text("\n".join(lines + [lines[-1].replace("2,", "3,", 1)])
                                     + "\n")
    return run


def _cell(ctx, value, legacy=True):
    run = _legacy_run(ctx) if legacy else ctx.run()
    lines = (run / "metrics.csv").read_text().splitlines()
    head, row = lines[0].split(","), lines[1].split(",")
    row[head.index("path_length")] = value
    (run / "metrics.csv").write_text("\n".join([lines[0], ",".join(row)] + lines[2:]) + "\n")
    return run


def _episode_value(ctx, array, value):
    run = _legacy_run(ctx)
    p = run / "episodes" / "000001.npz"
    z = _load(p)
    z[array] = z[array].copy()
    z[array].flat[0] = value
    p.write_bytes(_npz(z))
    return run


def r3_cross_check_cases():
    report = R3_READERS["report"]
    out = [
        Case("r3-legacy-extra-metrics-row-report", lambda c: report(c, _extra_row(c)),
             words="not one run's records"),
        Case("r3-legacy-other-run-metrics-report", lambda c: (
            _legacy_run(c), (c.run() / "metrics.csv").write_text("\n".join(
                (c.other / "metrics.csv").read_text().splitlines()[:3]) + "\n"),
            report(c, c.run()))[-1], words="not this run's metrics"),
        Case("r3-legacy-other-run-status-count-report", lambda c: (
            _legacy_run(c), (c.run() / "status.json").write_text(
                '{"episodes_done": 1, "episodes_planned": 1, "complete": true}'),
            report(c, c.run()))[-1], words="not one run's records"),
        Case("r3-status-complete-contradicts-count", lambda c: (
            (c.run() / "status.json").write_text(
                '{"episodes_done": 2, "episodes_planned": 9, "complete": true}'),
            report(c, c.run()))[-1], words="complete"),
        Case("r3-damaged-manifest-report", lambda c: (
            (c.run() / "manifest.json").write_text('{"files": 3}'), report(c, c.run()))[-1],
             words="manifest.json"),
        Case("r3-manifest-path-outside-report", lambda c: (
            (c.run() / "manifest.json").write_text(json.dumps(dict(
                json.loads((c.run() / "manifest.json").read_text()),
                files={"../x": ["a" * 64]}, writing=[]))), report(c, c.run()))[-1],
             words="manifest.json"),
    ]
    for v in ("nan", "inf", "-inf", "1e999"):
        out += [Case(f"r3-metrics-cell-{v}-report", lambda c, v=v: report(c, _cell(c, v)),
                     words="not a finite number"),
                Case(f"r3-metrics-cell-{v}-render", lambda c, v=v: [
                    "render", _cell(c, v), "-o", c.tmp / "v.mp4"], words="not a finite number")]
    for array in ("greedy_reward", "train_reward", "train_q", "greedy_q"):
        for v in (np.nan, np.inf):
            out.append(Case(f"r3-episode-{array}-{v}-render", lambda c, a=array, v=v: [
                "render", _episode_value(c, a, v), "--episode", "1", "-o", c.tmp / "v.mp4"],
                words="not finite"))
    return out


R3_LOOK_ALIKES = ("report.html", "video_best.mp4", "video_greedy.mp4", "video_3_train.gif",
                  "video_last.mp4", "paths.png", "paths_train.png", "paths_greedy.png",
                  "report_run.mp4", "checkpoint.pkl", ".config.toml.mybackup.part",
                  ".status.json.ab12cd34.part.json", ".metrics.csv.ab12cd34.part.csv",
                  "episodes/.000001.npz.ab12cd34.part.npz", "arenas/000001.xml",
                  "episodes/000003.npz")


def _look_alike(rel):
    def act(ctx):
        run = ctx.run()  # (first: ctx.file would make the folder, and ctx.run not copy)
        ctx.file(f"run/{rel}", _npz({"x": np.zeros(2)}) if rel.endswith(".npz") else "mine")
        ctx.words = rel.split("/")[-1]  # the refusal names the file
        return FORCE + ["--out", run]
    return act


def _copied_config_beside(ctx, what):
    ctx.file("mine/config.toml", (ctx.base / "config.toml").read_bytes())
    ctx.file(f"mine/{what}", "mine")
    return FORCE + ["--out", ctx.tmp / "mine"]


def _made_by_project(ctx):
    run = ctx.run()
    for argv in (["render", run, "--still", "--kind", "train", "--size", "160x128"],
                 ["render", run, "--episode", "1", "--gif", "--size", "160x128"],
                 ["report", run, "--size", "160x128", "--embed-limit", "0"]):
        if main([str(a) for a in argv]) != 0:
            raise Wrong(f"{argv[0]} failed")
    return FORCE + ["--out", run]


def _only_records_left(ctx):
    names = sorted(p.name for p in (ctx.tmp / "run").iterdir())
    want = sorted([".lock", "checkpoint.npz", "config.toml", "episodes", "manifest.json",
                   "metrics.csv", "scenario.json", "scenario.xml", "status.json"])
    return None if names == want else ("silent wrong result", f"left {names}")


def _user_part(ctx):
    ctx.run()
    ctx.protected.append(ctx.file("run/.config.toml.mybackup.part", "my backup"))


def _lock_taker(argv_of):
    def act(ctx):
        _user_part(ctx)
        return argv_of(ctx, ctx.run())
    return act


def _report_two(ctx, force):
    ctx.file("cwd/report.html", "my page")
    os.chdir(ctx.tmp / "cwd")
    return ["report", ctx.base, ctx.other, "--no-video"] + (["--force"] if force else [])


def _report_replaced(ctx):
    page = (ctx.tmp / "cwd" / "report.html").read_text()
    return None if "Training report" in page else ("silent wrong result", "not replaced")


def _counted_img(ctx):
    def go():
        from qoselm_mj.learn.learners import PSOELM

        env, calls = counted_image_env()
        try:
            PSOELM(env, seed=0)
        finally:
            if calls:
                raise Wrong(f"refused only after {calls}")
    return go


def r3_force_cases():
    out = [Case(f"r3-force-keeps-{rel.replace('/', '-')}", _look_alike(rel),
                words="refusing to delete") for rel in R3_LOOK_ALIKES]
    out += [Case(f"r3-force-copied-config-beside-{w}", lambda c, w=w: _copied_config_beside(
        c, w), words="refusing to delete") for w in ("metrics.csv", "status.json",
                                                      "report.html")]
    out += [Case("r3-force-deletes-the-projects-outputs", _made_by_project, refuse=False,
                 check=_only_records_left)]
    takers = {
        "render-episode": lambda c, r: ["render", r, "--episode", "1", "--size", "160x128"],
        "render-still": lambda c, r: ["render", r, "--still", "--size", "160x128"],
        "report-into-run": lambda c, r: ["report", r, "--no-video"],
        "resume": lambda c, r: ["train", "--out", r, "--resume", "--episodes", "3",
                                "--quiet"],
    }
    out += [Case(f"r3-lock-{k}-keeps-user-part", _lock_taker(f), refuse=False)
            for k, f in takers.items()]
    out += [Case("r3-render-over-user-paths-png", lambda c: (
        c.run(), c.file("run/paths.png", "mine"), ["render", c.run(), "--still", "--size",
                                                   "160x128"])[-1], words="already exists")]
    out += [Case("r3-report-two-runs-over-report-html", lambda c: _report_two(c, False),
                 words="already exists"),
            Case("r3-report-two-runs-over-report-html-force", lambda c: _report_two(c, True),
                 refuse=False, check=_report_replaced)]
    out += [Case("r3-psoelm-84x84x3-before-any-step", _counted_img, words="21168 inputs")]
    return out


def round3_cases():
    return r3_foreign_cases() + r3_cross_check_cases() + r3_force_cases()

ALL = (checkpoint_cases() + damage_cases() + force_cases() + lock_cases() + scenario_cases()
       + edit_cases() + api_cases() + flag_cases() + round2_cases() + round3_cases())


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    return make_run(tmp_path_factory.mktemp("hostile") / "base", episodes=2, time_limit=5.0).path


@pytest.fixture(scope="module")
def other(tmp_path_factory):
    """Another run of the same settings, seed 1, 3 episodes (its files are another run's)."""
    return make_run(tmp_path_factory.mktemp("hostile") / "other", episodes=3, time_limit=5.0,
                    seed=1).path


@pytest.fixture
def counts(request):
    c = getattr(request.config, "_hostile_counts", None)
    if c is None:
        c = request.config._hostile_counts = collections.Counter()
    return c


@pytest.mark.parametrize("case", ALL, ids=[c.id for c in ALL])
def test_hostile_input(case, base, other, tmp_path, capfd, monkeypatch, counts):
    monkeypatch.chdir(tmp_path)  # (a case may change the working folder)
    ctx = Ctx(tmp_path, base)
    ctx.other = other
    ctx.holder = None
    try:
        cls, detail = classify(case, ctx, capfd, monkeypatch)
        if cls == "handled" and case.refuse and getattr(ctx, "words", None) \
                and ctx.words not in detail:
            cls, detail = "silent wrong result", f"does not name {ctx.words}: {detail}"
    finally:
        if ctx.holder is not None:
            ctx.holder.kill()
            ctx.holder.wait()
    counts["tried"] += 1
    counts[cls] += 1
    assert cls == "handled", f"{case.id}: {cls}: {detail}"


def test_every_input_id_is_unique():
    ids = [c.id for c in ALL]
    assert len(ids) == len(set(ids)) and len(ids) > 300


# ------------------------------------------------------------------------------ a full disk

@pytest.fixture
def full_tmpfs(tmp_path):
    """A real full file system: a 64 KiB tmpfs filled up (root only; skipped otherwise)."""
    mnt = tmp_path / "full"
    mnt.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("a full tmpfs needs root to mount one")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()[:80]}")
    try:
        fd = os.open(mnt / "fill", os.O_WRONLY | os.O_CREAT)
        with contextlib_suppress(OSError):
            while True:
                os.write(fd, b"\0" * 4096)
        os.close(fd)
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


def contextlib_suppress(*exc):
    import contextlib

    return contextlib.suppress(*exc)


@pytest.mark.parametrize("what", ["preview", "still", "trace"])
def test_hostile_full_disk(what, base, full_tmpfs, capfd, counts):
    """Issue 21 item 12: writing to a full disk is one line (exit 1), no traceback, nothing
    half-written left on the full file system."""
    out = full_tmpfs / {"preview": "p.png", "still": "s.png", "trace": "t.json"}[what]
    argv = {"preview": ["scenario", "preview", str(PAPER), "-o", str(out)],
            "still": ["render", str(base), "--still", "-o", str(out)],
            "trace": ["trace", str(base), "-o", str(out)]}[what]
    import gc

    capfd.readouterr()
    unraisable = []  # a writer whose __del__ fails: Python prints its traceback
    hook, sys.unraisablehook = sys.unraisablehook, unraisable.append
    try:
        rc = main(argv)
        gc.collect()
    finally:
        sys.unraisablehook = hook
    err = capfd.readouterr().err
    lines = err.strip().splitlines()
    cls = "handled"
    if "Traceback" in err or len(lines) != 1 or unraisable:
        cls = "traceback"
    elif rc == 0 or "No space left" not in lines[0] or sorted(
            p.name for p in full_tmpfs.iterdir()) != ["fill"]:
        cls = "silent wrong result"
    counts["tried"] += 1
    counts[cls] += 1
    assert cls == "handled", f"{what}: {cls}: rc {rc}: {err[-400:]}"
