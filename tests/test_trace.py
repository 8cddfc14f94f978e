"""Trace digests: stable across a rerun and a kill -9 + resume; `trace diff` names the
first differing episode, step and quantity with both values."""

import json
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from qoselm_mj.cli import main
from qoselm_mj.config import resolve
from qoselm_mj.training import trace
from qoselm_mj.training.rundir import RunDir
from qoselm_mj.training.train import train

FAST = ["env.time_limit=15.0"]
SMALL = {"q-oselm": [], "td": [],
         "pso-elm": ["agent.n_particles=6", "agent.pso_iterations=2", "agent.n_hidden=16"]}


def _cfg(algo="q-oselm", episodes=4, seed=0, sets=()):
    return resolve(algo, None, FAST + SMALL[algo] + list(sets), scenario="paper_fig7",
                   episodes=episodes, seed=seed)


@pytest.mark.parametrize("algo", ["q-oselm", "td", "pso-elm"])
def test_digest_is_stable_across_a_rerun_and_a_resume(tmp_path, algo):
    a = trace.trace_run(train(_cfg(algo), tmp_path / "a", quiet=True).path)
    b = trace.trace_run(train(_cfg(algo), tmp_path / "b", quiet=True).path)
    assert a.digest == b.digest and len(a.episodes) == 4
    train(_cfg(algo), tmp_path / "c", quiet=True, stop_after=2)
    train(_cfg(algo), tmp_path / "c", resume=True, quiet=True)
    assert trace.trace_run(tmp_path / "c").digest == a.digest
    other = trace.trace_run(train(_cfg(algo, seed=1), tmp_path / "d", quiet=True).path)
    assert other.digest != a.digest
    # The Q values that chose each action are stored: one row of all actions per action.
    ep = RunDir(tmp_path / "a").load_episode(1)
    assert ep["train_q"].shape == (len(ep["train_action"]), 3)
    greedy = ep["greedy_q"].argmax(1)
    assert np.array_equal(greedy, ep["greedy_action"])  # greedy: the argmax of Q


def test_digest_is_stable_across_kill_9_and_resume(tmp_path):
    out = tmp_path / "killed"
    args = [sys.executable, "-m", "qoselm_mj.cli", "train", "--algo", "q-oselm",
            "--scenario", "paper_fig7", "--episodes", "8", "--seed", "3", "--quiet",
            "--out", str(out)] + sum((["--set", s] for s in FAST), [])
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        st = out / "status.json"
        if st.is_file() and '"episodes_done": 2' in st.read_text():
            break
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert 2 <= RunDir(out).status()["episodes_done"] < 8, "the run was not killed mid-way"
    r = subprocess.run([sys.executable, "-m", "qoselm_mj.cli", "train", "--out", str(out),
                        "--resume", "--quiet"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    ref = train(resolve("q-oselm", None, FAST, scenario="paper_fig7", episodes=8, seed=3),
                tmp_path / "ref", quiet=True)
    assert trace.trace_run(out).digest == trace.trace_run(ref.path).digest


def _perturb(run_path, episode, key, index, new):
    p = RunDir(run_path).episode_path(episode)
    with np.load(p) as z:
        arrays = {k: z[k] for k in z.files}
    arrays[key][index] = new(arrays[key][index])
    np.savez_compressed(p, **arrays)


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """A TD run and a copy with one qpos 1 ulp off and, later, one other action."""
    root = tmp_path_factory.mktemp("trace")
    a = train(_cfg("td", 3), root / "a", quiet=True).path
    b = root / "b"
    shutil.copytree(a, b)
    _perturb(b, 2, "greedy_qpos", (4, 1), lambda v: np.nextafter(v, np.inf))
    _perturb(b, 3, "train_action", 2, lambda v: (v + 1) % 3)
    (b / "manifest.json").unlink()  # (its records would refuse the edited files)
    return a, b


def test_diff_names_the_first_step_quantity_and_values(pair):
    a, b = pair
    d = trace.diff(trace.trace_run(a), trace.trace_run(b))
    assert not d["identical"] and d["common_episodes"] == 3
    f = d["first"]
    assert (f["episode"], f["kind"], f["step"], f["quantity"], f["index"]) == \
        (2, "greedy", 4, "qpos", 1)
    assert f["ulps"] == 1 and f["b"] == np.nextafter(f["a"], np.inf)
    act = d["first_per_quantity"]["action"]
    assert (act["episode"], act["kind"], act["step"]) == (3, "train", 2)
    assert act["b"] == (act["a"] + 1) % 3
    assert set(d["first_per_quantity"]) == {"qpos", "action"}
    assert d["stack_differences"] == {}
    assert trace.diff(trace.trace_run(a), trace.trace_run(a))["identical"]


def test_cli_trace_file_and_diff(pair, tmp_path, capsys):
    a, b = pair
    f = tmp_path / "a.json"
    assert main(["trace", str(a), "-o", str(f)]) == 0
    out = capsys.readouterr().out
    digest = trace.trace_run(a).digest
    assert f"run digest: {digest} (3 episodes)" in out and "episode    1:" in out
    assert json.loads(f.read_text())["digest"] == digest
    assert main(["trace", "diff", str(a), str(f)]) == 0  # a run against its trace file
    assert "identical: all 3 episodes bit for bit" in capsys.readouterr().out
    assert main(["trace", "diff", str(a), str(b)]) == 1
    out = capsys.readouterr().out
    assert "first difference: episode 2 greedy step 4: qpos[1]" in out and "1 ulp" in out
    assert "action  episode 3 train step 2: action[0]" in out
    assert main(["trace", "diff", str(f), str(b), "--json"]) == 1  # a file: no values
    d = json.loads(capsys.readouterr().out)
    assert d["first"] == {"episode": 2, "kind": "greedy", "step": 4, "quantity": "qpos"}


def test_cli_errors_are_one_line(pair, tmp_path, capsys):
    a, _ = pair
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "something else"}')
    nodata = train(_cfg("td", 1, sets=["train.save_trajectories=false"]), tmp_path / "nodata",
                   quiet=True).path
    for argv, needle in ((["trace", str(tmp_path / "nope")], "no such run directory"),
                         (["trace", "diff", str(a)], "give two runs"),
                         (["trace", "diff", str(a), str(bad)], "not a trace file"),
                         (["trace", str(nodata)], "no stored trajectories"),
                         (["trace", str(a), str(a)], "give one run directory")):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert needle in err and err.count("\n") == 1 and "Traceback" not in err


def test_trace_diff_on_a_full_disk_says_so(tmp_path):
    """`trace diff` exits 1 when runs differ; its report not fitting on the disk is still
    said (it was taken for an error already printed)."""
    import subprocess
    import sys

    from conftest import make_run

    a, b = make_run(tmp_path / "a", seed=0), make_run(tmp_path / "b", seed=1)
    with open("/dev/full", "w") as full:
        r = subprocess.run([sys.executable, "-m", "qoselm_mj", "trace", "diff", str(a.path),
                            str(b.path)], stdout=full, stderr=subprocess.PIPE, text=True)
    assert r.returncode == 1
    assert r.stderr.strip().startswith("qoselm-mj: error:") and "No space" in r.stderr
