"""Run directories and inputs you can trust (issue 9): one test per defect.

1 no code from a checkpoint, 2 a checkpoint must fit its run, 3 one writer per run,
4 --force deletes only the project's files, 5 a run keeps its scenario, 6 damaged files
give one line, 7 hostile scenario files, 8 scenario edit, 9 the Python API's checks,
10 the smaller ones.  tests/test_hostile.py runs many more inputs of each kind.
"""

import errno
import json
import hashlib
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import counted_image_env, make_run

import qoselm_mj  # noqa: F401  (first: sets MUJOCO_GL=egl)
from qoselm_mj.cli import main
from qoselm_mj.config import resolve, to_toml
from qoselm_mj.training.rundir import RunDir
from qoselm_mj.training.train import train

PAPER = Path(qoselm_mj.__file__).parent.parent / "models" / "scenarios" / "paper_fig7.xml"
FAST = ["--set", "env.time_limit=5.0"]


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A finished 2-episode TD run, copied by each test that changes it."""
    return make_run(tmp_path_factory.mktemp("trust") / "base", episodes=2, time_limit=5.0)


def _copy(base, tmp_path, name="run") -> Path:
    dst = tmp_path / name
    shutil.copytree(base.path, dst)
    return dst


def _one_line_error(capsys, rc, expected_rc=2):
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == expected_rc, err
    assert len(lines) == 1 and lines[0].startswith("qoselm-mj"), err
    assert "Traceback" not in err
    return lines[0]


def _tree_digest(root: Path) -> dict:
    return {str(p.relative_to(root)): (hashlib.sha256(p.read_bytes()).hexdigest()
                                       if p.is_file() and not p.is_symlink() else "dir")
            for p in sorted(root.rglob("*")) if p.name != ".lock"}


class _Evil:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


# ------------------------------------------------------------------------------ defect 1

def _demo_run(path: Path, episodes=2):
    """A run directory with the demo's configuration (so `demo --out` resumes it)."""
    cfg = resolve("q-oselm", None, None, scenario="paper_fig7", episodes=episodes, seed=0)
    path.mkdir()
    (path / "config.toml").write_text(to_toml(cfg))
    (path / "status.json").write_text('{"episodes_done": 1, "episodes_planned": 2, '
                                      '"complete": false}\n')
    return path


@pytest.mark.parametrize("allow_pickle", ["", "1"])
def test_defect1_a_crafted_checkpoint_runs_no_code(base, tmp_path, capsys, monkeypatch,
                                                   allow_pickle):
    marker = tmp_path / "pwned"
    evil = pickle.dumps({"version": 1, "agent": _Evil(marker), "rows": [],
                         "task_random": None, "config": {}})
    monkeypatch.setenv("QOSELM_MJ_ALLOW_PICKLE", allow_pickle)
    run = _copy(base, tmp_path)
    (run / "checkpoint.npz").unlink(missing_ok=True)
    (run / "checkpoint.pkl").write_bytes(evil)
    noeps = _copy(base, tmp_path, "noeps")
    (noeps / "checkpoint.npz").unlink(missing_ok=True)
    (noeps / "checkpoint.pkl").write_bytes(evil)
    shutil.rmtree(noeps / "episodes")
    demo = _demo_run(tmp_path / "demo")
    (demo / "checkpoint.pkl").write_bytes(evil)
    commands = [
        ["evaluate", str(run)],
        ["render", str(run), "--episode", "greedy", "-o", str(tmp_path / "g.mp4")],
        ["train", "--out", str(run), "--resume", "--quiet"],
        ["report", str(noeps), "-o", str(tmp_path / "r.html")],
        ["train", "--algo", "td", "--episodes", "1", "--out", str(tmp_path / "new"), "--quiet",
         "--set", f'train.init_from="{run}"'],
        ["demo", "--out", str(demo), "--episodes", "2", "--quiet"],
    ]
    for argv in commands:
        rc = main(argv)
        line = _one_line_error(capsys, rc)
        assert not marker.exists(), f"code ran under {argv}"
        assert "checkpoint.pkl" in line
        # Never unpickled (also with the retired opt-in set): its os.system is named.
        assert "system object" in line and "QOSELM_MJ_ALLOW_PICKLE" not in line, line


def test_defect1_checkpoints_are_arrays_and_json_and_round_trip_bit_exactly(base, tmp_path):
    from qoselm_mj import statefile

    run = RunDir(base.path)
    assert not run.legacy_checkpoint_path.exists() and run.checkpoint_path.is_file()
    state = run.load_checkpoint()
    from qoselm_mj.training.build import build_agent

    agent = build_agent(run.load_config())
    agent.set_state(state["agent"])
    assert statefile.equal(agent.get_state(), state["agent"])
    p = tmp_path / "again.npz"
    statefile.save(p, state)
    assert statefile.equal(statefile.load(p), state)
    # An .npz whose array holds pickled objects is refused, not unpickled.
    np.savez(tmp_path / "obj.npz", tree=np.frombuffer(b'{}', np.uint8),
             a0=np.array([_Evil(tmp_path / "m")], dtype=object))
    with pytest.raises(statefile.StateFileError, match="dtype object"):
        statefile.load(tmp_path / "obj.npz")
    assert not (tmp_path / "m").exists()


# ------------------------------------------------------------------------------ defect 2

def test_defect2_a_checkpoint_must_fit_its_run(base, tmp_path, capsys):
    from qoselm_mj import statefile

    q8 = train(resolve("q-oselm", None, ["env.time_limit=5.0", "agent.n_hidden=8"],
                       episodes=1), tmp_path / "q8", quiet=True)
    q32 = train(resolve("q-oselm", None, ["env.time_limit=5.0"], episodes=2), tmp_path / "q32",
                quiet=True)
    before = _tree_digest(q32.path)
    # A TD checkpoint in a Q-OSELM run; an n_hidden = 8 agent under a config saying 32.
    for src, words in ((base.path, "'td' run"), (q8.path, "n_hidden = 8")):
        for name in ("checkpoint.npz", "checkpoint.pkl"):  # (main 464e6c4 wrote .pkl)
            if (src / name).is_file():
                shutil.copy(src / name, q32.path / name)
        for argv in (["train", "--out", str(q32.path), "--resume", "--episodes", "3", "--quiet"],
                     ["evaluate", str(q32.path)]):
            assert words in _one_line_error(capsys, main(argv))
        shutil.copy(tmp_path / "q32" / "metrics.csv", tmp_path / "m.csv")
        assert (q32.path / "metrics.csv").read_bytes() == (tmp_path / "m.csv").read_bytes()
    # A checkpoint whose config says 32 but whose arrays are of an 8-node agent.
    state = q8.load_checkpoint()
    state["config"] = q32.load_config()
    statefile.save(q32.path / "checkpoint.npz", state)
    assert "does not fit" in _one_line_error(capsys, main(["evaluate", str(q32.path)]))
    # Structures that are not checkpoints at all.
    for tree, words in (([1, 2], "not a checkpoint"), ({"version": 1}, "missing agent"),
                        ({"version": 7}, "version 7")):
        statefile.save(q32.path / "checkpoint.npz", tree)
        assert words in _one_line_error(capsys, main(["evaluate", str(q32.path)]))
    after = _tree_digest(q32.path)
    assert {k: v for k, v in after.items() if k != "checkpoint.npz"} == \
        {k: v for k, v in before.items() if k != "checkpoint.npz"}


# ------------------------------------------------------------------------------ defect 3

def test_defect3_a_second_process_is_refused_while_the_first_trains(tmp_path, capsys):
    out = tmp_path / "busy"
    args = [sys.executable, "-m", "qoselm_mj.cli", "train", "--algo", "q-oselm",
            "--episodes", "400", "--seed", "1", "--quiet", "--out", str(out),
            "--set", "env.time_limit=15.0"]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.time() + 120
        status = out / "status.json"
        while time.time() < deadline and not (status.is_file() and RunDir(out).status()[
                "episodes_done"] >= 1):
            assert proc.poll() is None, proc.stderr.read().decode()
            time.sleep(0.05)
        assert RunDir(out).status()["episodes_done"] >= 1
        config = (out / "config.toml").read_bytes()
        for argv in (["train", "--out", str(out), "--resume", "--quiet"],
                     ["train", "--algo", "td", "--out", str(out), "--force", "--quiet"],
                     ["report", str(out), "--no-video"],
                     ["demo", "--out", str(out), "--quiet"]):
            line = _one_line_error(capsys, main(argv))
            assert f"pid {proc.pid}" in line and "one process at a time" in line, line
        assert proc.poll() is None, "the first process must go on"
        assert (out / "config.toml").read_bytes() == config
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    # The lock dies with its process (kill -9 included): the run can be resumed.
    done = RunDir(out).status()["episodes_done"]
    assert main(["train", "--out", str(out), "--resume", "--episodes", str(done + 1),
                 "--quiet"]) == 0
    assert len(RunDir(out).read_metrics()) == done + 1


# ------------------------------------------------------------------------------ defect 4

@pytest.mark.parametrize("user_file", ["episodes/my_notes.txt", "arenas/handmade.xml",
                                       ".thesis.part1.tex", "video_holiday.mp4", "notes/a.txt",
                                       "paths_holiday.png"])
def test_defect4_force_leaves_user_files_in_place(base, tmp_path, capsys, user_file):
    run = _copy(base, tmp_path)
    f = run / user_file
    f.parent.mkdir(exist_ok=True)
    f.write_text("mine")
    before = _tree_digest(run)
    line = _one_line_error(capsys, main(["train", "--algo", "td", "--episodes", "1",
                                         "--out", str(run), "--force", "--quiet"] + FAST))
    shown = user_file if user_file.startswith(("episodes/", "arenas/")) else \
        user_file.split("/")[0]
    assert shown in line and "refusing to delete" in line
    assert _tree_digest(run) == before


def test_defect4_force_deletes_exactly_what_the_project_wrote(base, tmp_path):
    run = _copy(base, tmp_path)
    # What the project writes into a run besides training (issue 21 item 7: written by
    # the project itself, so its records name them), and a killed writer's leftovers.
    for argv in (["render", str(run), "--still", "--size", "160x128"],
                 ["render", str(run), "--episode", "2", "--kind", "train", "--gif",
                  "--size", "160x128"],
                 ["report", str(run), "--size", "160x128"]):
        assert main(argv) == 0
    assert {"paths.png", "video_2_train.gif", "video_best.mp4", "report.html"} <= \
        {p.name for p in run.iterdir()}
    doc = json.loads((run / "manifest.json").read_text())
    doc["files"]["episodes/000009.npz"] = ["b" * 64]
    doc["writing"] = ["metrics.csv", "episodes/000009.npz"]
    (run / "manifest.json").write_text(json.dumps(doc))
    for name in (".metrics.csv.ab12cd34.part.csv", "episodes/.000009.npz.x1y2z3w4.part.npz"):
        (run / name).write_bytes(b"x")
    assert main(["train", "--algo", "td", "--episodes", "1", "--out", str(run), "--force",
                 "--quiet"] + FAST) == 0
    assert sorted(p.name for p in run.iterdir()) == sorted(
        [".lock", "checkpoint.npz", "config.toml", "episodes", "metrics.csv", "scenario.json",
         "scenario.xml", "status.json", "manifest.json"])
    assert [p.name for p in (run / "episodes").iterdir()] == ["000001.npz"]


# ------------------------------------------------------------------------------ defect 5

def test_defect5_a_run_keeps_its_scenario(tmp_path, capsys):
    from qoselm_mj.media.replay import RunRenderer
    from qoselm_mj.world.scenario import load_scenario

    scen = tmp_path / "mine.xml"
    shutil.copy(PAPER, scen)
    original = load_scenario(scen)
    cfg = resolve("td", None, ["env.time_limit=5.0"], scenario=str(scen), episodes=3)
    run = train(cfg, tmp_path / "run", quiet=True, stop_after=1)
    digest = hashlib.sha256(scen.read_bytes()).hexdigest()
    # Edit the user's file after training started: the run goes on in its own copy.
    scen.write_text(scen.read_text().replace('pos="5 5 0.25" size="0.3 0.3 0.25"',
                                             'pos="5 5 0.25" size="0.6 0.6 0.25"'))
    assert load_scenario(scen).shortest.length != original.shortest.length
    train(cfg, run.path, resume=True, quiet=True)
    lengths = {r["shortest_length"] for r in run.read_metrics()}
    assert lengths == {original.shortest.length}
    info = RunDir(run.path).scenario_info()
    assert info["sha256"] == digest and info["name"] == "mine"
    with RunRenderer(run.path) as rr:
        assert rr.scenario.boxes == original.boxes and rr.scenario.name == "mine"
    res = main(["evaluate", str(run.path), "--json"])
    assert res == 0 and f'"shortest_length": {original.shortest.length}' in \
        capsys.readouterr().out
    # The copy is checked against its sha256.
    copy = run.path / "scenario.xml"
    copy.write_text(copy.read_text().replace("0.8 0.8 0.25", "0.7 0.8 0.25", 1))
    assert "changed since the run wrote it" in _one_line_error(
        capsys, main(["evaluate", str(run.path)]))


def test_defect5_random_arena_runs_keep_and_replay_their_arenas(tmp_path, capsys):
    from qoselm_mj.media.replay import RunRenderer

    cfg = resolve("td", None, ["env.time_limit=5.0", "train.random_obstacles=6"], episodes=2)
    run = train(cfg, tmp_path / "arenas", quiet=True)
    info = run.scenario_info()
    assert sorted(info["arenas"]) == ["000001.xml", "000002.xml"]
    with RunRenderer(run.path, (160, 128)) as rr:
        rr.episode(2)
        assert rr.scenario.name == "000002" and len(rr.scenario.obstacles) == 6
        rr.still()
    arena = run.path / "arenas" / "000001.xml"
    arena.write_text(arena.read_text().replace('size="', 'size="1', 1))
    line = _one_line_error(capsys, main(["render", str(run.path), "--episode", "1", "-o",
                                         str(tmp_path / "v.mp4")]))
    assert "000001.xml: changed since the run wrote it" in line


# ------------------------------------------------------------------------------ defect 6

RENDER, REPORT, EVALUATE = "render", "report", "evaluate"


@pytest.mark.parametrize("name,damage,words,readers", [
    ("metrics.csv", lambda t: t[: len(t) // 2], "metrics.csv", (RENDER, REPORT)),
    ("metrics.csv", lambda t: bytes(range(256)) * 4, "not UTF-8", (RENDER, REPORT)),
    ("episodes/000001.npz", lambda t: t[: len(t) // 2], "000001.npz", (RENDER, REPORT)),
    ("episodes/000001.npz", lambda t: b"", "000001.npz", (RENDER, REPORT)),
    ("status.json", lambda t: b"[1, 2]", "status.json", (REPORT,)),
    ("status.json", lambda t: b"{\"episodes_done\": ", "status.json", (REPORT,)),
    ("status.json", lambda t: b"\xff\xfe", "status.json", (REPORT,)),
    ("config.toml", lambda t: t + b"\n[agent\n", "not valid TOML", (RENDER, REPORT, EVALUATE)),
])
def test_defect6_damaged_run_files_give_one_line(base, tmp_path, capsys, name, damage, words,
                                                 readers):
    run = _copy(base, tmp_path)
    p = run / name
    p.write_bytes(damage(p.read_bytes()))
    commands = {RENDER: ["render", str(run), "--episode", "1", "-o", str(tmp_path / "v.mp4")],
                REPORT: ["report", str(run), "--no-video", "-o", str(tmp_path / "r.html")],
                EVALUATE: ["evaluate", str(run)]}
    for argv in (commands[r] for r in readers):
        line = _one_line_error(capsys, main(argv))
        assert words in line, (argv, line)
    assert not (tmp_path / "v.mp4").exists() and not (tmp_path / "r.html").exists()


def test_defect6_resume_rewrites_damaged_episode_files(base, tmp_path, capsys):
    run = _copy(base, tmp_path)
    good = RunDir(run).load_episode(1)
    (run / "episodes" / "000001.npz").write_bytes(b"PK\x03\x04 not a zip")
    assert main(["train", "--out", str(run), "--resume", "--episodes", "3", "--quiet"]) == 0
    assert "rewrote damaged episode file(s) 1" in capsys.readouterr().err
    again = RunDir(run).load_episode(1)
    assert good.keys() == again.keys()
    assert all(np.array_equal(good[k], again[k]) for k in good)


# ------------------------------------------------------------------------------ defect 7

def _scenario(tmp_path, name, edit) -> Path:
    p = tmp_path / name
    p.write_text(edit(PAPER.read_text()))
    return p


NESTED = ("<body>" * 1000 + '<geom type="box" pos="2 8 0.25" size="0.1 0.1 0.25"/>'
          + "</body>" * 1000)
SCENARIOS = {
    "nested": (lambda t: t.replace('<site name="start"', NESTED + '<site name="start"'),
               "nested more than"),
    "floor1e308": (lambda t: t.replace('size="5 5 0.05"', 'size="1e308 1e308 0.05"'),
                   "arenas are limited"),
    "far_box": (lambda t: t.replace('pos="5 5 0.25"', 'pos="1000005 5 0.25"'),
                "outside the floor"),
    "box1e308": (lambda t: t.replace('size="0.3 0.3 0.25"', 'size="1e308 0.3 0.25"'),
                 "limited to 1000 m"),
    "start_in_goal": (lambda t: t.replace('name="goal" pos="9 9 0"', 'name="goal" pos="1.1 1.1 0"'),
                      "inside the goal disc"),
    "include_60mb": (lambda t: t.replace('<site name="start"', '<include file="big.xml"/>'
                                         '<site name="start"'), "limited to 20 MB"),
    "include_dir": (lambda t: t.replace('<site name="start"', '<include file="sub"/>'
                                        '<site name="start"'), "not a regular file"),
}


@pytest.mark.parametrize("kind", list(SCENARIOS))
def test_defect7_hostile_scenario_files_are_refused_with_one_line(base, tmp_path, capsys,
                                                                  monkeypatch, kind):
    from qoselm_mj.world.scenario import ScenarioError

    monkeypatch.chdir(tmp_path)
    with open(tmp_path / "big.xml", "wb") as f:
        f.truncate(60_000_000)  # sparse: 60 MB without writing them
    (tmp_path / "sub").mkdir()
    edit, words = SCENARIOS[kind]
    p = _scenario(tmp_path, f"{kind}.xml", edit)
    data = p.read_bytes()
    for argv in (["scenario", "check", str(p)],
                 ["scenario", "edit", str(p), "rotate", "start", "--yaw", "10"],
                 ["train", "--scenario", str(p), "--episodes", "1", "--quiet", "--out", "r"],
                 ["evaluate", str(base.path), "--scenario", str(p)]):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            line = _one_line_error(capsys, main(argv))
        assert words in line, (argv, line)
        assert not [w for w in caught if issubclass(w.category, RuntimeWarning)], argv
    with pytest.raises(ScenarioError, match=words):
        qoselm_mj.load(str(p))
    assert p.read_bytes() == data and not (tmp_path / "r").exists()


# ------------------------------------------------------------------------------ defect 8

def test_defect8_scenario_edit_names_links_and_overwrites(tmp_path, capsys):
    from qoselm_mj.world.scenario import load_scenario

    p = tmp_path / "a.xml"
    shutil.copy(PAPER, p)
    data = p.read_bytes()
    for name in ('ghost" contype="0" conaffinity="0', "a<b&c"):
        line = _one_line_error(capsys, main(["scenario", "edit", str(p), "add", name, "--pos",
                                             "2", "8", "--size", "0.2", "0.2"]))
        assert "invalid name" in line
    assert p.read_bytes() == data
    # Through a symlink: the link stays a link, its target is edited.
    link = tmp_path / "link.xml"
    link.symlink_to(p)
    assert main(["scenario", "edit", str(link), "add", "crate", "--pos", "2", "8", "--size",
                 "0.2", "0.2"]) == 0
    assert link.is_symlink() and "crate" in p.read_text()
    assert len(load_scenario(p).obstacles) == 5
    # -o onto an existing file needs --force (as scenario new does).
    other = tmp_path / "other.xml"
    other.write_text("mine")
    capsys.readouterr()
    line = _one_line_error(capsys, main(["scenario", "edit", str(p), "remove", "crate", "-o",
                                         str(other)]))
    assert "already exists" in line and other.read_text() == "mine"
    assert main(["scenario", "edit", str(p), "remove", "crate", "-o", str(other),
                 "--force"]) == 0
    assert len(load_scenario(other).obstacles) == 4


# ------------------------------------------------------------------------------ defect 9

def test_defect9_the_api_checks_actions_and_options():
    env = qoselm_mj.load("paper_fig7", time_limit=5.0)
    env.reset()
    for action, words in (([np.nan, 1.0], "action_spec"), ([1.0, 2.0, 3.0], "shape"),
                          ([[1.0, 2.0]], "shape"), ([1.0, [2.0]], "wheel speeds"),
                          ("ab", "wheel speeds"), ([16.0, 0.0], "action_spec")):
        with pytest.raises(ValueError, match=words):
            env.step(action)
    assert env.step([10.0, 10.0]).reward is not None  # still usable
    for kw, words in ((dict(time_limit=float("nan")), "time_limit"),
                      (dict(time_limit=-1), "time_limit"), (dict(time_limit=0), "time_limit"),
                      (dict(n_beams=0), "n_beams"), (dict(cutoff=float("inf")), "cutoff"),
                      (dict(control_timestep=0.123), "control_timestep"),
                      (dict(start_noise=-1.0), "start_noise")):
        with pytest.raises(ValueError, match=words):
            qoselm_mj.load("paper_fig7", **kw)


# ------------------------------------------------------------------------------ defect 10

def test_defect10_start_noise_never_spawns_inside_a_box(base):
    from qoselm_mj.training.evaluate import evaluate

    res = evaluate(str(base.path), episodes=12, start_noise=3.0)
    assert all(not (r["collision"] and r["steps"] <= 2) for r in res["results"])


def test_defect10_report_refuses_a_linked_or_fake_video(base, tmp_path, capsys):
    run = _copy(base, tmp_path)
    secret = tmp_path / "secret.txt"
    secret.write_text("the password is swordfish")
    (run / "video_best.mp4").symlink_to(secret)
    assert "symbolic link" in _one_line_error(capsys, main(["report", str(run), "-o",
                                                            str(tmp_path / "r.html")]))
    (run / "video_best.mp4").unlink()
    (run / "video_best.mp4").write_text("not a video")
    assert "not an MP4" in _one_line_error(capsys, main(["report", str(run), "-o",
                                                         str(tmp_path / "r.html")]))
    assert not (tmp_path / "r.html").exists()


def test_defect10_force_through_a_link_to_a_run(base, tmp_path):
    run = _copy(base, tmp_path)
    link = tmp_path / "link"
    link.symlink_to(run)
    assert main(["train", "--algo", "td", "--episodes", "1", "--out", str(link), "--force",
                 "--quiet"] + FAST) == 0
    assert link.is_symlink() and len(RunDir(run).read_metrics()) == 1


def test_defect10_disk_full_is_one_line_and_files_stay_whole(base, tmp_path, capsys,
                                                             monkeypatch):
    run = _copy(base, tmp_path)
    before = _tree_digest(run)
    real = os.fsync

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    line = _one_line_error(capsys, main(["train", "--out", str(run), "--resume", "--episodes",
                                         "3", "--quiet"]), expected_rc=1)
    monkeypatch.setattr(os, "fsync", real)
    assert "No space left on device" in line
    after = _tree_digest(run)
    assert not [k for k in after if ".part" in k]
    assert len(RunDir(run).read_metrics()) == 2 and RunDir(run).load_checkpoint()
    assert {k: v for k, v in after.items() if k in before} == before
    # A real full device: stdout on /dev/full.
    if os.path.exists("/dev/full"):
        with open("/dev/full", "w") as full_out:
            r = subprocess.run([sys.executable, "-m", "qoselm_mj.cli", "evaluate",
                                str(base.path), "--json"], stdout=full_out,
                               stderr=subprocess.PIPE, text=True)
        assert r.returncode == 1 and "No space left" in r.stderr
        assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr


def test_defect10_a_closed_pipe_is_no_traceback(base):
    r = subprocess.run(f"{sys.executable} -m qoselm_mj.cli evaluate {base.path} --json | true",
                       shell=True, capture_output=True, text=True)
    assert "Traceback" not in r.stderr and "BrokenPipe" not in r.stderr, r.stderr


@pytest.mark.parametrize("argv,words", [
    (["bench", "env", "--steps", "0"], "must be >= 1"),
    (["train", "--set", "train.random_obstacles=400", "--out", "r", "--quiet"],
     "train.random_obstacles must be in"),
    (["scenario", "preview", str(PAPER), "-o", "x.jpg"], "PNG"),
])
def test_defect10_flags_refused_before_anything_is_written(tmp_path, monkeypatch, capsys,
                                                           argv, words):
    monkeypatch.chdir(tmp_path)
    assert words in _one_line_error(capsys, main(argv))
    assert list(tmp_path.iterdir()) == []


def test_defect10_stale_part_files_are_cleaned_and_resume_starts_a_new_run(base, tmp_path,
                                                                           capsys):
    run = _copy(base, tmp_path)
    # A writer killed in a group: its records name the files it was writing.
    doc = json.loads((run / "manifest.json").read_text())
    doc["files"]["episodes/000003.npz"] = ["b" * 64]
    doc["writing"] = ["metrics.csv", "episodes/000003.npz"]
    (run / "manifest.json").write_text(json.dumps(doc))
    stale = [run / ".metrics.csv.k3j4h5g6.part.csv",
             run / "episodes" / ".000003.npz.abcdefgh.part.npz"]
    for p in stale:
        p.write_bytes(b"half")
    users = run / ".status.json.mybackup.part"  # named like ours, not being written
    users.write_text("mine")
    assert main(["train", "--out", str(run), "--resume", "--quiet"]) == 0
    assert not any(p.exists() for p in stale)
    assert users.read_text() == "mine"
    new = tmp_path / "not_yet"
    assert main(["train", "--out", str(new), "--resume", "--algo", "td", "--episodes", "1",
                 "--quiet"] + FAST) == 0
    assert "starting it" in capsys.readouterr().err
    assert len(RunDir(new).read_metrics()) == 1


def test_a_killed_writers_part_file_is_not_a_stored_episode(tmp_path):
    """Render, report and trace list the stored episodes from RunDir.stored_episodes: only
    the names the project writes (NNNNNN.npz), not an atomic write's leftover."""
    from conftest import make_run

    run = make_run(tmp_path / "r", episodes=2)
    (run.episodes_dir / ".000003.npz.abcdefgh.part.npz").write_bytes(b"half")
    (run.episodes_dir / "notes.npz").write_bytes(b"mine")
    assert run.stored_episodes() == [1, 2]


# ------------------------------------------------------------------------------ issue 21, round 3
# The run's records (RUN/manifest.json: every file the project wrote, with its sha256):
# item 11 (files from another run or edited, checked against the records and each other),
# item 7 (--force and the lock delete only what the records name), item 6 (report A B
# over ./report.html), item 4 (an image-sized PSO-ELM refused before any step).

@pytest.fixture(scope="module")
def other(tmp_path_factory):
    """Another finished run of the same settings but another seed and length."""
    return make_run(tmp_path_factory.mktemp("trust_other") / "other", episodes=3,
                    time_limit=5.0, seed=1)


def _edit_metrics(p: Path):
    lines = p.read_text().splitlines()
    head, row = lines[0].split(","), lines[1].split(",")
    i = head.index("greedy_return")
    row[i] = repr(float(row[i]) + 1.0)  # still a number: passes the per-file checks
    p.write_text("\n".join([lines[0], ",".join(row)] + lines[2:]) + "\n")


def _edit_status(p: Path):
    st = json.loads(p.read_text())
    p.write_text(json.dumps(dict(st, episodes_planned=60, complete=False)) + "\n")


def _edit_config(p: Path):
    p.write_text(p.read_text() + "\n# a comment: still the same settings\n")


def _edit_episode(p: Path):
    with np.load(p) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["greedy_reward"] = arrays["greedy_reward"] + 0.5
    np.savez_compressed(p, **arrays)


EDITS = {"config.toml": _edit_config, "metrics.csv": _edit_metrics,
         "status.json": _edit_status, "episodes/000001.npz": _edit_episode}


@pytest.mark.parametrize("how", ["another-run", "edited"])
@pytest.mark.parametrize("name", list(EDITS))
def test_r3_item11_report_refuses_another_runs_or_an_edited_file(base, other, tmp_path,
                                                                 capsys, name, how):
    """Each of these passes the per-file checks; the records refuse it, in one line."""
    run = _copy(base, tmp_path)
    if how == "another-run":
        shutil.copy(other.path / name, run / name)
    else:
        EDITS[name](run / name)
    before = _tree_digest(run)
    line = _one_line_error(capsys, main(["report", str(run), "--no-video", "-o",
                                         str(tmp_path / "r.html")]))
    assert name.split("/")[-1] in line and "this run wrote" in line, line
    assert not (tmp_path / "r.html").exists() and _tree_digest(run) == before
    if name == "episodes/000001.npz":  # every reader of the file, not report alone
        for argv in (["render", str(run), "--episode", "1", "-o", str(tmp_path / "v.mp4")],
                     ["trace", str(run), "-o", str(tmp_path / "t.json")]):
            assert "this run wrote" in _one_line_error(capsys, main(argv))


def _legacy(base, tmp_path) -> Path:
    """A run as made before runs kept records (no manifest.json)."""
    run = _copy(base, tmp_path)
    (run / "manifest.json").unlink()
    return run


def test_r3_item11_records_are_cross_checked_without_a_manifest(base, other, tmp_path,
                                                                capsys):
    """Runs from before the records: metrics.csv, status.json and the checkpoint must still
    be one run's (an extra metrics row, another run's metrics.csv or status.json)."""
    report = ["report", "--no-video", "-o", str(tmp_path / "r.html")]
    run = _legacy(base, tmp_path)
    lines = (run / "metrics.csv").read_text().splitlines()
    (run / "metrics.csv").write_text("\n".join(lines + [lines[-1].replace("2,", "3,", 1)])
                                     + "\n")
    assert "not one run's records" in _one_line_error(capsys, main(report + [str(run)]))
    lines = (other.path / "metrics.csv").read_text().splitlines()[:3]  # 2 of its rows
    (run / "metrics.csv").write_text("\n".join(lines) + "\n")
    assert "not this run's metrics" in _one_line_error(capsys, main(report + [str(run)]))
    shutil.copy(base.path / "metrics.csv", run / "metrics.csv")
    (run / "status.json").write_text('{"episodes_done": 1, "episodes_planned": 1, '
                                     '"complete": true}\n')
    assert "not one run's records" in _one_line_error(capsys, main(report + [str(run)]))
    shutil.copy(base.path / "status.json", run / "status.json")
    assert main(report + [str(run)]) == 0  # the run's own files again: shown
    capsys.readouterr()


@pytest.mark.parametrize("cell", ["nan", "inf", "-inf"])
def test_r3_item11_non_finite_metrics_are_refused(base, tmp_path, capsys, cell):
    run = _legacy(base, tmp_path)  # (no records: the per-file check is what refuses it)
    lines = (run / "metrics.csv").read_text().splitlines()
    head, row = lines[0].split(","), lines[1].split(",")
    row[head.index("path_length")] = cell
    (run / "metrics.csv").write_text("\n".join([lines[0], ",".join(row)] + lines[2:]) + "\n")
    line = _one_line_error(capsys, main(["report", str(run), "--no-video", "-o",
                                         str(tmp_path / "r.html")]))
    assert "path_length" in line and "not a finite number" in line


@pytest.mark.parametrize("array", ["greedy_reward", "train_q"])
def test_r3_item11_non_finite_episode_values_are_refused(base, tmp_path, capsys, array):
    run = _legacy(base, tmp_path)
    p = run / "episodes" / "000001.npz"
    with np.load(p) as z:
        arrays = {k: z[k] for k in z.files}
    arrays[array] = arrays[array].copy()
    arrays[array].flat[0] = np.inf
    np.savez_compressed(p, **arrays)
    line = _one_line_error(capsys, main(["render", str(run), "--episode", "1", "-o",
                                         str(tmp_path / "v.mp4")]))
    assert array in line and "not finite" in line


LOOK_ALIKES = ["report.html", "video_best.mp4", "video_3_train.gif", "paths_train.png",
               "report_run.mp4", "checkpoint.pkl", ".config.toml.mybackup.part",
               ".status.json.ab12cd34.part.json", "episodes/.000001.npz.ab12cd34.part.npz"]


@pytest.mark.parametrize("name", LOOK_ALIKES)
def test_r3_item7_force_keeps_a_users_file_with_the_projects_name(base, tmp_path, capsys,
                                                                   name):
    run = _copy(base, tmp_path)  # (named "run": report_run.mp4 is report's beside-video)
    (run / name).write_bytes(b"a user's file")
    before = _tree_digest(run)
    line = _one_line_error(capsys, main(["train", "--algo", "td", "--episodes", "1",
                                         "--out", str(run), "--force", "--quiet"] + FAST))
    assert "refusing to delete" in line and name.split("/")[-1] in line
    assert _tree_digest(run) == before


def test_r3_item7_force_replaces_what_the_project_wrote_into_the_run(base, tmp_path):
    """The project's own outputs in a run (render, report) are in its records: --force
    deletes them (and a user's file of the same name, as above, it does not)."""
    run = _copy(base, tmp_path)
    for argv in (["render", str(run), "--still", "--kind", "train", "--size", "160x128"],
                 ["report", str(run), "--size", "160x128", "--embed-limit", "0"]):
        assert main(argv) == 0
    names = {p.name for p in run.iterdir()}
    assert {"paths_train.png", "video_best.mp4", "report.html", "report_run.mp4"} <= names
    records = json.loads((run / "manifest.json").read_text())["files"]
    assert {"paths_train.png", "video_best.mp4", "report.html", "report_run.mp4"} <= set(records)
    assert main(["train", "--algo", "td", "--episodes", "1", "--out", str(run), "--force",
                 "--quiet"] + FAST) == 0
    assert sorted(p.name for p in run.iterdir()) == sorted(
        [".lock", "checkpoint.npz", "config.toml", "episodes", "manifest.json", "metrics.csv",
         "scenario.json", "scenario.xml", "status.json"])


def test_r3_item7_force_keeps_a_metrics_csv_beside_a_copied_config(base, tmp_path, capsys):
    d = tmp_path / "mine"
    d.mkdir()
    shutil.copy(base.path / "config.toml", d / "config.toml")
    (d / "metrics.csv").write_text("episode,steps\n1,5\n")  # a user's table
    before = _tree_digest(d)
    line = _one_line_error(capsys, main(["train", "--algo", "td", "--episodes", "1", "--out",
                                         str(d), "--force", "--quiet"] + FAST))
    assert "refusing to delete" in line and _tree_digest(d) == before


@pytest.mark.parametrize("argv", [["render", "{run}", "--episode", "1", "--size", "160x128"],
                                  ["render", "{run}", "--still", "--size", "160x128"],
                                  ["train", "--out", "{run}", "--resume", "--episodes", "3",
                                   "--quiet"]])
def test_r3_item7_the_lock_keeps_a_users_part_file(base, tmp_path, argv):
    run = _copy(base, tmp_path)
    mine = run / ".config.toml.mybackup.part"
    mine.write_text("my backup")
    assert main([a.format(run=run) for a in argv]) == 0
    assert mine.read_text() == "my backup"


def test_r3_item7_render_over_a_users_look_alike_needs_force(base, tmp_path, capsys):
    run = _copy(base, tmp_path)
    (run / "paths.png").write_bytes(b"my picture")
    line = _one_line_error(capsys, main(["render", str(run), "--still", "--size", "160x128"]))
    assert "already exists" in line and (run / "paths.png").read_bytes() == b"my picture"
    assert main(["render", str(run), "--still", "--size", "160x128", "--force"]) == 0
    assert (run / "paths.png").read_bytes() != b"my picture"


def test_r3_item6_report_of_two_runs_over_report_html_needs_force(base, other, tmp_path,
                                                                  capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "report.html").write_text("my page")
    argv = ["report", str(base.path), str(other.path), "--no-video"]
    line = _one_line_error(capsys, main(argv))
    assert "report.html" in line and "already exists" in line and "--force" in line
    assert (tmp_path / "report.html").read_text() == "my page"
    assert main(argv + ["--force"]) == 0
    assert "Training report" in (tmp_path / "report.html").read_text()


def test_r3_item4_an_image_sized_pso_elm_is_refused_before_any_step():
    """84x84x3 = 21,168 inputs: PSOELM refuses at construction, before the env is reset or
    stepped once, and the refusal names the size, the limit and what it would cost."""
    from qoselm_mj.learn.learners import PSOELM

    env, calls = counted_image_env()
    with pytest.raises(ValueError) as e:
        PSOELM(env, seed=0)
    msg = str(e.value)
    assert calls == [] and "\n" not in msg
    assert "21168 inputs" in msg and "at most 128" in msg and " s " in msg, msg


class _Killed(BaseException):
    """A writer stopped between or inside two writes (as by kill -9: nothing after it
    runs; the run directory is made beforehand so train's own clean-up does not apply)."""


def _killing(monkeypatch, at: int):
    """Make the at-th write into a run (manifest.json included) stop the writer halfway:
    its temporary file is left with half the bytes, the destination untouched."""
    from qoselm_mj.training import run_records

    real = run_records.write_bytes
    n = [0]

    def write_bytes(path, data, suffix=None, sync=True):
        n[0] += 1
        if n[0] == at:
            p = Path(path)
            sfx = suffix if suffix is not None else "".join(p.suffixes[-1:])
            (p.parent / f".{p.name}.killed01.part{sfx}").write_bytes(data[:len(data) // 2])
            raise _Killed(str(p))
        return real(path, data, suffix=suffix, sync=sync)

    monkeypatch.setattr(run_records, "write_bytes", write_bytes)
    monkeypatch.setattr(run_records, "write_text",
                        lambda p, t, sync=True: write_bytes(p, t.encode("utf-8"), sync=sync))
    return n


@pytest.mark.parametrize("at", range(1, 20))
def test_r3_a_kill_at_any_write_leaves_records_the_readers_and_resume_accept(
        base, tmp_path, monkeypatch, capsys, at):
    """The records never make a killed run unreadable: after a stop at each write of a
    2-episode run (all 19 writes), readers refuse nothing as "not this run's", --resume
    finishes it with the uninterrupted run's metrics, the killed writer's temporary files
    are gone and the records name every file (so --force may delete it)."""
    from qoselm_mj.training import run_records

    run = tmp_path / "run"
    run.mkdir()
    cfg = resolve("td", None, ["env.time_limit=5.0"], scenario="paper_fig7", episodes=2,
                  seed=0)
    n = _killing(monkeypatch, at)
    with pytest.raises(_Killed):
        train(cfg, run, quiet=True)
    monkeypatch.undo()
    assert n[0] == at
    for argv in (["report", str(run), "--no-video", "-o", str(tmp_path / "r.html")],
                 ["evaluate", str(run), "--episodes", "1"]):
        main(argv)
        err = capsys.readouterr().err
        assert "this run wrote" not in err and "not one run's" not in err, err
    # (the settings again: a run killed before its config.toml landed is started afresh)
    assert main(["train", "--out", str(run), "--resume", "--algo", "td", "--episodes", "2",
                 "--quiet"] + FAST) == 0, capsys.readouterr().err
    capsys.readouterr()
    r = RunDir(run)
    strip = [{k: v for k, v in row.items() if k != "wall_s"} for row in r.read_metrics()]
    assert strip == [{k: v for k, v in row.items() if k != "wall_s"}
                     for row in base.read_metrics()]
    assert not [p for p in run.rglob("*") if ".part" in p.name]
    assert r.records()["writing"] == [] and r.foreign_files() == []
    assert run_records.write_bytes.__module__ == "qoselm_mj.fileio"
