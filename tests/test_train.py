"""Training runs: determinism, resume after a stop or a kill -9, the CLI's error handling."""

import csv
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from qoselm_mj.cli import main
from qoselm_mj.config import ConfigError, resolve
from qoselm_mj.training.evaluate import evaluate
from qoselm_mj.training.rundir import METRIC_FIELDS, RunDir
from qoselm_mj.training.train import summarize, train

FAST = ["env.time_limit=15.0"]


def _metrics(path):
    with open(Path(path) / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        r.pop("wall_s")  # the only column that measures the machine, not the run
    return rows


def _cfg(algo="q-oselm", episodes=4, seed=0, sets=()):
    return resolve(algo, None, list(FAST) + list(sets), scenario="paper_fig7",
                   episodes=episodes, seed=seed)


@pytest.mark.parametrize("algo,sets", [
    ("q-oselm", []),
    ("td", []),
    ("pso-elm", ["agent.n_particles=6", "agent.pso_iterations=2", "agent.n_hidden=16"]),
    ("q-oselm-loo", ["agent.n_hidden=64"]),
    ("q-oselm-ensemble", ["agent.n_members=3"]),
])
def test_same_seed_same_metrics(tmp_path, algo, sets):
    a = train(_cfg(algo, 3, sets=sets), tmp_path / "a", quiet=True)
    b = train(_cfg(algo, 3, sets=sets), tmp_path / "b", quiet=True)
    ma, mb = _metrics(a.path), _metrics(b.path)
    assert len(ma) == 3 and ma == mb
    assert list(csv.DictReader(open(a.path / "metrics.csv")).fieldnames) == list(METRIC_FIELDS)
    c = train(_cfg(algo, 3, seed=1, sets=sets), tmp_path / "c", quiet=True)
    assert _metrics(c.path) != ma


def test_run_directory_contents(tmp_path):
    run = train(_cfg(episodes=2), tmp_path / "r", quiet=True)
    assert (run.path / "config.toml").is_file()
    saved = run.load_config()
    assert saved["algo"] == "q-oselm" and saved["agent"]["gamma"] == 0.95
    assert saved["agent"]["kappa"] == 0.7
    ep = run.load_episode(1)
    for kind in ("train", "greedy"):
        n = len(ep[f"{kind}_action"])
        assert ep[f"{kind}_qpos"].shape[0] == n + 1 == ep[f"{kind}_pose"].shape[0]
        assert ep[f"{kind}_reward"].shape == (n,)
    rows = run.read_metrics()
    assert [r["episode"] for r in rows] == [1, 2]
    assert rows[0]["shortest_length"] > 10
    assert run.status() == {"episodes_done": 2, "episodes_planned": 2, "complete": True}


def test_stop_and_resume_matches_an_uninterrupted_run(tmp_path):
    full = train(_cfg(episodes=5), tmp_path / "full", quiet=True)
    part = train(_cfg(episodes=5), tmp_path / "part", quiet=True, stop_after=2)
    assert len(_metrics(part.path)) == 2
    train(_cfg(episodes=5), tmp_path / "part", resume=True, quiet=True)
    assert _metrics(part.path) == _metrics(full.path)


def test_kill_9_and_resume(tmp_path):
    out = tmp_path / "killed"
    args = [sys.executable, "-m", "qoselm_mj.cli", "train", "--algo", "q-oselm",
            "--scenario", "paper_fig7", "--episodes", "10", "--seed", "3", "--quiet",
            "--out", str(out)] + sum((["--set", s] for s in FAST), [])
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline:
        st = out / "status.json"
        if st.is_file() and '"episodes_done": 3' in st.read_text():
            break
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = RunDir(out).status()["episodes_done"]
    assert 3 <= done < 10, "the run was not killed mid-way"
    # No temporary file is mistaken for output; every file present is whole.
    assert len(_metrics(out)) == done
    r = subprocess.run([sys.executable, "-m", "qoselm_mj.cli", "train", "--out", str(out),
                        "--resume", "--quiet"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    ref = train(resolve("q-oselm", None, FAST, scenario="paper_fig7", episodes=10, seed=3),
                tmp_path / "ref", quiet=True)
    assert _metrics(out) == _metrics(ref.path)


def test_existing_run_is_not_overwritten(tmp_path, capsys):
    out = tmp_path / "r"
    base = ["train", "--algo", "td", "--episodes", "1", "--out", str(out), "--quiet",
            "--set", "env.time_limit=5.0"]
    assert main(base) == 0
    before = (out / "metrics.csv").read_bytes()
    assert main(base) == 2
    assert "already exists" in capsys.readouterr().err
    assert (out / "metrics.csv").read_bytes() == before
    assert main(base + ["--force"]) == 0
    # --force refuses to delete a directory that is not a run.
    other = tmp_path / "precious"
    other.mkdir()
    (other / "thesis.txt").write_text("do not delete")
    assert main(["train", "--algo", "td", "--episodes", "1", "--out", str(other), "--force",
                 "--quiet"]) == 2
    assert (other / "thesis.txt").is_file()
    # Nor one whose config.toml is somebody else's, nor a run someone added files to.
    site = tmp_path / "site"
    (site / "src").mkdir(parents=True)
    (site / "config.toml").write_text('title = "my site"\n')
    (site / "src" / "main.c").write_text("int main(){}")
    assert main(["train", "--algo", "td", "--episodes", "1", "--out", str(site), "--force",
                 "--quiet"]) == 2
    assert (site / "src" / "main.c").is_file()
    (out / "my_notes.txt").write_text("keep")
    assert main(base + ["--force"]) == 2
    assert "refusing to delete" in capsys.readouterr().err
    assert (out / "my_notes.txt").is_file()


@pytest.mark.parametrize("argv,needle", [
    (["train", "--algo", "dqn"], "invalid choice"),
    (["train", "--episodes", "0"], "must be >= 1"),
    (["train", "--scenario", "nope_scenario"], "no such scenario"),
    (["train", "--set", "agent.gamma=1.5"], "gamma"),
    (["train", "--set", "agent.bogus=1"], "unknown key agent.bogus"),
    (["train", "--set", "agent.n_hidden=abc"], "expected an integer"),
    (["train", "--set", "noequals"], "expected KEY=VALUE"),
    (["train", "--set", "env.control_timestep=0.123"], "multiple of the 0.005 s"),
    (["train", "--set", "env.n_beams=0"], "env.n_beams must be in"),
    (["train", "--set", "env.cutoff=0.0"], "env.cutoff must be in"),
    (["train", "--set", 'agent.features="foo"'], "agent.features must be one of"),
    (["train", "--set", 'agent.activation="foo"'], "agent.activation must be one of"),
    (["train", "--set", "agent.n_sectors=0"], "agent.n_sectors must be in"),
    (["train", "--set", "agent.target_sync=0"], "agent.target_sync must be in"),
    (["train", "--set", "agent.max_samples=0"], "agent.max_samples must be in"),
    (["train", "--set", 'agent.init="foo"'], "agent.init must be one of"),
    (["train", "--algo", "pso-elm", "--set", 'agent.activation="rbf"'], "must be one of"),
    (["train", "--config", "missing.toml"], "no such config file"),
    (["evaluate", "no/such/run"], "no such run directory"),
    (["train", "--resume"], "--resume needs --out"),
])
def test_cli_errors_are_one_line_and_write_nothing(tmp_path, monkeypatch, capsys, argv, needle):
    monkeypatch.chdir(tmp_path)
    assert main(argv + ["--quiet"] if argv[0] == "train" else argv) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_bad_toml_file(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bad.toml").write_text("[agent\nn_hidden = 3")
    assert main(["train", "--config", "bad.toml", "--quiet"]) == 2
    assert "not valid TOML" in capsys.readouterr().err
    (tmp_path / "typo.toml").write_text("[agent]\nn_hiden = 3\n")
    assert main(["train", "--config", "typo.toml", "--quiet"]) == 2
    assert "unknown key agent.n_hiden" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml", "typo.toml"]


def test_toml_and_flags_are_resolved_and_saved(tmp_path):
    cfg_file = tmp_path / "c.toml"
    cfg_file.write_text('algo = "q-oselm"\nepisodes = 2\n[agent]\nn_hidden = 32\n[env]\n'
                        'time_limit = 10.0\n')
    cfg = resolve(None, cfg_file, ["agent.alpha=0.5"], seed=4)
    assert cfg["agent"]["n_hidden"] == 32 and cfg["agent"]["alpha"] == 0.5
    assert cfg["episodes"] == 2 and cfg["seed"] == 4 and cfg["env"]["time_limit"] == 10.0
    run = train(cfg, tmp_path / "r", quiet=True)
    saved = run.load_config()
    assert saved["agent"]["n_hidden"] == 32 and saved["agent"]["alpha"] == 0.5
    with pytest.raises(ConfigError):
        resolve("td", None, ["agent.n_hidden=5"])  # not a TD setting


def test_resume_refuses_conflicting_flags(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["train", "--algo", "td", "--episodes", "2", "--out", str(out), "--quiet",
                 "--set", "env.time_limit=5.0"]) == 0
    assert main(["train", "--algo", "q-oselm", "--out", str(out), "--resume", "--quiet"]) == 2
    assert "conflicts" in capsys.readouterr().err
    # Extending the budget of a finished run continues it.
    assert main(["train", "--out", str(out), "--resume", "--episodes", "3", "--quiet"]) == 0
    assert len(_metrics(out)) == 3


def test_init_from_checks_the_source_and_takes_the_new_settings(tmp_path):
    from qoselm_mj.training.rundir import RunError

    src = train(_cfg("q-oselm", 2), tmp_path / "src", quiet=True)
    cfg = _cfg("q-oselm", 2, sets=[f'train.init_from="{src.path}"', "agent.kappa=0.3"])
    run = train(cfg, tmp_path / "dst", quiet=True)
    from qoselm_mj.training.build import build_agent

    agent = build_agent(run.load_config())
    agent.set_state(run.load_checkpoint()["agent"])
    assert agent.episode == 4  # continued from the source's 2 episodes
    bad = _cfg("q-oselm", 1, sets=[f'train.init_from="{src.path}"', "agent.n_hidden=16"])
    with pytest.raises(RunError, match="n_hidden"):
        train(bad, tmp_path / "bad", quiet=True)
    assert not (tmp_path / "bad").exists()
    other = _cfg("td", 1, sets=[f'train.init_from="{src.path}"'])
    with pytest.raises(RunError, match="q-oselm"):
        train(other, tmp_path / "bad2", quiet=True)


def test_evaluate_in_another_scenario(tmp_path, capsys):
    run = train(_cfg("td", 2), tmp_path / "r", quiet=True)
    res = evaluate(str(run.path), "paper_pso10", episodes=2, start_noise=0.1)
    assert res["scenario"] == "paper_pso10" and res["episodes"] == 2
    assert 0.0 <= res["success_rate"] <= 1.0
    assert main(["evaluate", str(run.path), "--json"]) == 0
    assert '"success_rate"' in capsys.readouterr().out


def test_summary_convergence_definition():
    rows = [{"episode": i + 1, "greedy_success": s, "greedy_path_error": 0.01 * (i + 1),
             "success": s, "wall_s": 0.1} for i, s in enumerate([0, 1, 0, 1, 1, 1, 1, 1, 0])]
    s = summarize(rows)
    assert s["converged_at"] == 4 and s["path_error_at_convergence"] == pytest.approx(0.04)
    assert s["first_greedy_success"] == 2
    assert summarize(rows[:7])["converged_at"] is None


def test_progress_bar_and_quiet(tmp_path):
    args = [sys.executable, "-m", "qoselm_mj.cli", "train", "--algo", "td", "--episodes", "2",
            "--set", "env.time_limit=5.0"]
    r = subprocess.run(args + ["--out", str(tmp_path / "a")], capture_output=True, text=True)
    assert r.returncode == 0 and "2/2" in r.stderr
    r = subprocess.run(args + ["--out", str(tmp_path / "b"), "--quiet"], capture_output=True,
                       text=True)
    assert r.returncode == 0 and r.stderr == ""
    assert "converged at episode" in r.stdout


def test_fsyncs_per_episode_the_trajectory_and_the_checkpoint(tmp_path, monkeypatch):
    # Per episode only the files nothing else rebuilds are synced to the disk: the
    # trajectory and the checkpoint (metrics.csv and status.json come from the checkpoint
    # on --resume, and are synced only where a run starts or resumes); every file is still
    # renamed into place whole.
    import os

    synced = []
    real = os.fsync

    def counting(fd):
        # temporary names: ".<name>.<8 random characters>.part<suffix>"
        synced.append(Path(os.readlink(f"/proc/self/fd/{fd}")).name.split(".part")[0]
                      .rsplit(".", 1)[0])
        real(fd)

    monkeypatch.setattr(os, "fsync", counting)
    run = train(_cfg(episodes=3), tmp_path / "r", quiet=True)
    per_episode = [n for n in synced if n in (".metrics.csv", ".status.json", ".checkpoint.npz")
                   or n.endswith(".npz") and n[1:7].isdigit()]
    assert per_episode.count(".checkpoint.npz") == 3
    assert sorted(n for n in per_episode if n[1:7].isdigit()) == [
        ".000001.npz", ".000002.npz", ".000003.npz"]
    assert per_episode.count(".metrics.csv") <= 1 and per_episode.count(".status.json") <= 1
    assert run.read_metrics()[-1]["episode"] == 3 and run.status()["complete"]
