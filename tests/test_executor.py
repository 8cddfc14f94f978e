"""The executor seam (qoselm_mj.experiments.executor): local worker processes and Ray run the same
tasks, report a failing run per run and retry it once, stop cleanly on Ctrl-C, and the
same reproduction gives the same numbers on both engines.

The Ray tests start a local Ray with 2 CPUs once for this module; they are skipped where
the `cluster` extra (ray) is missing."""

import json
import os
import shutil
import signal
import sys
import threading
import time
from pathlib import Path

import pytest

from qoselm_mj.cli import main
from qoselm_mj.experiments import executor, transfer
from qoselm_mj.experiments.executor import ExecutorError, SweepError, session

# ------------------------------------------------------------------------------ task helpers

def _attempt(spec) -> int:
    """Count this call in the spec's log folder (shared by the workers on one machine)."""
    log = Path(spec["log"]) / f"{spec['name']}.attempts"
    with open(log, "a") as f:
        f.write(f"{os.getpid()}\n")
    return len(log.read_text().split())


def probe(spec, local):
    """A task: fails as spec["fail"] says, else writes its run directory and reports the
    process it ran in (pid, BLAS threads)."""
    import numpy  # noqa: F401  (so threadpoolctl sees numpy's BLAS)
    from threadpoolctl import threadpool_info

    n = _attempt(spec)
    mode = spec.get("fail")
    if mode == "raise" or (mode == "raise_once" and n == 1):
        raise ValueError(f"boom {spec['name']}")
    if mode == "die_once" and n == 1:
        os.kill(os.getpid(), signal.SIGKILL)
    if mode == "hang":  # a heartbeat until it is stopped
        beat = Path(spec["log"]) / f"{spec['name']}.beat"
        for i in range(1200):
            beat.write_text(str(i))
            time.sleep(0.1)
    run = Path(local["path"] if local else spec["path"])
    run.mkdir(parents=True, exist_ok=True)
    (run / "out.txt").write_text(spec["name"])
    blas = [p["num_threads"] for p in threadpool_info() if p.get("user_api") == "blas"]
    return {"name": spec["name"], "attempt": n, "pid": os.getpid(), "blas_threads": blas,
            "omp": os.environ.get("OMP_NUM_THREADS"), "relocated": local is not None}


def _specs(tmp_path, modes):
    log = tmp_path / "log"
    log.mkdir(exist_ok=True)
    return [{"name": name, "path": str(tmp_path / "runs" / name), "log": str(log), "fail": mode}
            for name, mode in modes.items()]


# ------------------------------------------------------------------------------ fixtures

@pytest.fixture(scope="module")
def ray_local():
    ray = pytest.importorskip("ray", reason="the Ray tests need the 'cluster' extra (ray)")
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    # The workers cannot import this test module: send its functions by value.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    yield ray
    ray.shutdown()


@pytest.fixture(params=["local", "ray"])
def engine(request):
    if request.param == "ray":
        request.getfixturevalue("ray_local")
    return request.param


# ------------------------------------------------------------------------------ both engines

def test_failures_are_reported_per_run_and_retried_once(engine, tmp_path, capsys):
    modes = {"a": None, "b": "raise_once", "c": "raise", "d": "die_once", "e": None}
    specs = _specs(tmp_path, modes)
    with session(engine, jobs=2) as ex:
        with pytest.raises(SweepError) as err:
            ex.map(probe, specs, progress=False)
    e = err.value
    assert [f["name"] for f in e.failures] == ["c"]
    assert e.failures[0]["attempts"] == 2 and "ValueError: boom c" in e.failures[0]["error"]
    assert "1 of 5 runs failed twice: c (ValueError: boom c" in str(e)
    # The sweep went on: every other run finished, the failing ones on their second try.
    assert sorted(e.results) == ["a", "b", "d", "e"]
    assert e.results["b"]["attempt"] == 2 and e.results["d"]["attempt"] == 2
    assert e.results["a"]["attempt"] == 1 and e.results["e"]["attempt"] == 1
    for name in "abde":  # the run directories are back under --out (Ray: files returned)
        assert (tmp_path / "runs" / name / "out.txt").read_text() == name
    assert not (tmp_path / "runs" / "c").exists()
    assert not [p for p in (tmp_path / "runs").iterdir() if p.name.startswith(".")]
    err_text = capsys.readouterr().err
    assert "run b failed (ValueError: boom b" in err_text and "retrying it once" in err_text
    assert "run c failed again (ValueError: boom c" in err_text
    died = "worker process killed by SIGKILL" if engine == "local" else "WorkerCrashedError"
    assert f"run d failed ({died}" in err_text
    # One BLAS thread in every worker process.
    for r in e.results.values():
        assert r["blas_threads"] and set(r["blas_threads"]) == {1} and r["omp"] == "1"
        assert r["relocated"] == (engine == "ray")
        assert r["pid"] != os.getpid()


def test_ctrl_c_stops_the_workers_and_keeps_finished_runs(engine, tmp_path):
    specs = _specs(tmp_path, {"quick": None, "slow": "hang"})
    done = tmp_path / "runs" / "quick" / "out.txt"
    beat = tmp_path / "log" / "slow.beat"

    def press_ctrl_c():  # once the quick run is back and the slow one is running
        for _ in range(1200):
            if done.is_file() and beat.is_file():
                break
            time.sleep(0.1)
        os.kill(os.getpid(), signal.SIGINT)

    threading.Thread(target=press_ctrl_c, daemon=True).start()
    with pytest.raises(KeyboardInterrupt):
        with session(engine, jobs=2) as ex:
            ex.map(probe, specs, progress=False)
    assert done.read_text() == "quick"
    assert not (tmp_path / "runs" / "slow").exists()
    assert not [p for p in (tmp_path / "runs").iterdir() if p.name.startswith(".")]
    time.sleep(1.0)
    b0 = beat.read_text()
    time.sleep(1.0)
    assert beat.read_text() == b0  # the slow task was stopped, not left running


# ------------------------------------------------------------------------------ local only

def test_in_process_retry_once(tmp_path, capsys):
    specs = _specs(tmp_path, {"a": "raise_once", "b": "raise", "c": None})
    with pytest.raises(SweepError) as err:
        with session("local", jobs=1) as ex:
            ex.map(probe, specs, progress=False)
    assert [f["name"] for f in err.value.failures] == ["b"]
    assert err.value.results["a"]["attempt"] == 2 and err.value.results["c"]["pid"] == os.getpid()
    assert "run a failed (ValueError: boom a" in capsys.readouterr().err


def test_engine_errors(tmp_path, capsys, monkeypatch):
    with pytest.raises(ExecutorError, match="unknown engine 'nope'"):
        with session("nope"):
            pass
    with pytest.raises(ExecutorError, match="--address names a Ray cluster"):
        with session("local", address="10.0.0.1:6379"):
            pass
    out = tmp_path / "out"
    assert main(["reproduce", "table1", "--quick", "--out", str(out), "--address", "x:1"]) == 2
    assert "--address names a Ray cluster" in capsys.readouterr().err
    assert main(["bench", "env", "--engine", "ray"]) == 2
    assert "apply to bench sweep" in capsys.readouterr().err
    import socket

    with socket.socket() as sock:  # a port nobody listens on (ray.init would retry minutes)
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    with pytest.raises(ExecutorError, match=f"--address 127.0.0.1:{port}: no Ray cluster "
                                            f"answers there"):
        executor._check_reachable(f"127.0.0.1:{port}")
    with pytest.raises(ExecutorError, match="expected HOST:PORT"):
        executor._check_reachable("head:port")
    monkeypatch.setitem(sys.modules, "ray", None)  # as if the extra were not installed
    assert main(["reproduce", "table1", "--quick", "--out", str(out), "--engine", "ray"]) == 2
    assert "pip install -e '.[cluster]'" in capsys.readouterr().err
    assert not (out / "results.json").exists()


def test_help_shows_the_defaults(capsys):
    for argv in (["reproduce", "--help"], ["bench", "--help"], ["sweep", "--help"]):
        assert main(argv) == 0
        text = " ".join(capsys.readouterr().out.split())
        assert "--engine {local,ray}" in text and "(default: local)" in text
        assert "--address ADDR" in text and "a local Ray started for this command" in text


def test_worker_without_shared_files(tmp_path):
    """The Ray task as a worker on another machine runs it: the scenario file and the run
    it starts from exist only as the copies sent along, and the run directory comes back
    recording the original paths, with the metrics of a run made in place."""
    from qoselm_mj.config import resolve
    from qoselm_mj.experiments.runs import _inputs, _run_one, _spec_config
    from qoselm_mj.training.rundir import RunDir
    from qoselm_mj.training.train import train
    from qoselm_mj.world.scenario import shipped_scenarios

    here = tmp_path / "here"
    here.mkdir()
    scen = here / "arena.xml"
    shutil.copy(shipped_scenarios()["paper_fig7"], scen)
    src = here / "source"
    train(resolve("td", None, ["env.time_limit=6"], scenario=str(scen), episodes=2, seed=3),
          src, quiet=True)
    spec = {"name": "x", "algo": "td", "scenario": str(scen), "episodes": 2, "seed": 4,
            "sets": ["env.time_limit=6", f'train.init_from="{src}"']}
    inputs = _inputs(_spec_config(spec))
    assert inputs == {"scenario": str(scen), "init_from": str(src)}
    packed = {k: transfer.pack(p, skip_episodes=True) for k, p in inputs.items()}
    assert not any(f.startswith("episodes/") for f in packed["init_from"]["files"])

    _run_one(dict(spec, path=str(here / "in_place")))
    moved = tmp_path / "moved_away"
    here.rename(moved)  # the worker cannot see this machine's files
    try:
        out = executor._ray_task(_run_one, dict(spec, path=str(here / "remote")), None, packed)
    finally:
        moved.rename(here)
    transfer.install(here / "remote", out["tree"], None)
    run = RunDir(here / "remote")
    cfg = run.load_config()
    assert cfg["scenario"] == str(scen) and cfg["train"]["init_from"] == str(src)
    assert out["result"]["path"] == str(here / "remote")

    def strip(rows):
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]

    assert strip(run.read_metrics()) == strip(RunDir(here / "in_place").read_metrics())
    assert sorted(p.name for p in (here / "remote" / "episodes").iterdir()) == \
        sorted(p.name for p in (here / "in_place" / "episodes").iterdir())
    # The run records this machine's paths everywhere (its checkpoint too) and keeps its
    # [provenance] table, so it resumes here like a run trained here.
    assert run.load_provenance() and run.load_checkpoint()["config"] == run.load_config()
    assert json.loads(run.scenario_info_path.read_text())["source"] == str(scen)
    train(_spec_config(dict(spec, episodes=3)), here / "remote", resume=True, quiet=True)
    assert run.status()["episodes_done"] == 3


def test_folders_of_killed_workers_are_removed(tmp_path, monkeypatch):
    import subprocess
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()
    prefix = executor._folder_prefix()
    gone = tmp_path / f"{prefix}{dead}-abc"
    alive = tmp_path / f"{prefix}{os.getppid()}-def"
    other = tmp_path / f"qoselm-ray-0000ffff-{dead}-ghi"  # another node's (shared /tmp)
    for d in (gone, alive, other):
        (d / "run").mkdir(parents=True)
    executor._sweep_dead_workers_folders()
    assert not gone.exists() and alive.exists() and other.exists()


def test_install_keeps_what_the_worker_never_saw_and_deletes_no_foreign_folder(tmp_path):
    """A link in the run directory (not shipped: pack sends plain files and folders) is
    still there after the swap, the directory keeps its mode, and a folder that merely has
    install's staging name is neither used nor deleted."""
    run = tmp_path / "run"
    (run / "episodes").mkdir(parents=True)
    (run / "metrics.csv").write_text("old\n")
    (tmp_path / "notes.txt").write_text("mine")
    (run / "notes_link").symlink_to(tmp_path / "notes.txt")
    os.chmod(run, 0o750)
    decoy = tmp_path / f".run.incoming-{os.getpid()}"
    (decoy / "keep").mkdir(parents=True)
    packed = transfer.pack(run)
    assert "notes_link" not in packed["files"]
    work = tmp_path / "worker"
    transfer.unpack(packed, work)
    (work / "metrics.csv").write_text("new\n")
    transfer.install(run, transfer.tree(work, packed), packed["stat"])
    assert (run / "metrics.csv").read_text() == "new\n"
    assert (run / "notes_link").is_symlink() and (run / "notes_link").read_text() == "mine"
    assert oct(run.stat().st_mode & 0o777) == oct(0o750)
    assert (decoy / "keep").is_dir()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [".run.incoming-" + str(os.getpid()), "notes.txt", "run", "worker"])


def test_install_and_unpack_refuse_paths_outside_the_run(tmp_path):
    run = tmp_path / "a" / "run"
    bad = {"dirs": [], "keep": [], "exists": True, "files": {"../../escaped.txt": b"x"}}
    with pytest.raises(transfer.InstallError, match="outside the run directory"):
        transfer.install(run, bad, None)
    with pytest.raises(transfer.InstallError, match="outside the run directory"):
        transfer.unpack({"kind": "dir", "dirs": [], "files": {"/tmp/escaped.txt": b"x"}},
                        tmp_path / "w")
    assert not (tmp_path / "escaped.txt").exists() and not run.exists()


def test_dead_worker_sweep_leaves_links_files_and_other_users_folders(tmp_path, monkeypatch):
    import subprocess
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()
    prefix = executor._folder_prefix()
    precious = tmp_path / "precious"
    (precious / "data").mkdir(parents=True)
    (tmp_path / f"{prefix}{dead}-link").symlink_to(precious)
    (tmp_path / f"{prefix}{dead}-file").write_text("x")
    others = tmp_path / f"{prefix}{dead}-other"
    (others / "run").mkdir(parents=True)
    owned_by_other = os.getuid() == 0
    if owned_by_other:  # as root the test can give the folder to another user
        os.chown(others, 12345, 12345)
    executor._sweep_dead_workers_folders()
    assert (precious / "data").is_dir()
    assert (tmp_path / f"{prefix}{dead}-link").is_symlink()
    assert (tmp_path / f"{prefix}{dead}-file").is_file()
    assert others.exists() == owned_by_other


# ------------------------------------------------------------------------------ Ray only

def test_reproduce_table1_same_on_both_engines(ray_local, tmp_path):
    """reproduce table1 --runs 3 (quick budgets) on local processes and on Ray: the same
    convergence episodes and path errors, run by run; a run begun by the local engine
    and interrupted is finished by Ray with the same metrics."""
    from qoselm_mj.config import resolve
    from qoselm_mj.experiments.reproduce import reproduce, settings
    from qoselm_mj.training.rundir import RunDir
    from qoselm_mj.training.train import train

    loc = reproduce("table1", tmp_path / "local", runs=3, jobs=2, quick=True, progress=False)
    st = settings(True, 3)
    part = tmp_path / "ray" / "runs" / "table1_qoselm_s1"
    train(resolve("q-oselm", None, ["train.stop_on_convergence=true"], scenario="paper_fig7",
                  episodes=st["qoselm_episodes"], seed=1), part, quiet=True, stop_after=2)
    assert not RunDir(part).status()["complete"]
    ray_ = reproduce("table1", tmp_path / "ray", runs=3, jobs=2, quick=True, progress=False,
                     engine="ray")
    for algo in ("td", "q-oselm"):
        a, b = loc["table1"][algo]["per_run"], ray_["table1"][algo]["per_run"]
        assert len(a) == len(b) == 3
        assert [(r["seed"], r["converged_at"], r["path_error"]) for r in a] == \
            [(r["seed"], r["converged_at"], r["path_error"]) for r in b]
        assert all(r["run"].startswith(str(tmp_path / "ray" / "runs")) for r in b)
    for run in (tmp_path / "local" / "runs").iterdir():
        mine, theirs = RunDir(run), RunDir(tmp_path / "ray" / "runs" / run.name)
        assert theirs.status()["complete"] and theirs.load_config() == mine.load_config()
        assert [{k: v for k, v in r.items() if k != "wall_s"} for r in theirs.read_metrics()] \
            == [{k: v for k, v in r.items() if k != "wall_s"} for r in mine.read_metrics()]
    doc = json.loads((tmp_path / "ray" / "results.json").read_text())
    assert set(doc) == set(json.loads((tmp_path / "local" / "results.json").read_text()))


def test_bench_sweep_ray_smoke(ray_local, monkeypatch):
    import math
    import statistics

    from qoselm_mj.experiments.bench import bench_sweep

    ran = []  # the engine each sweep really ran on

    def recording(run, name):
        def _run(self, fn, specs, sweep):
            ran.append((name, len(specs)))
            return run(self, fn, specs, sweep)
        return _run

    for cls in (executor._LocalEngine, executor._RayEngine):
        monkeypatch.setattr(cls, "_run", recording(cls._run, cls.engine))
    r = bench_sweep(runs=2, episodes=1, engine="ray", repeats=1)
    # 1 process; Ray's first sweep; then 2 processes and warm Ray, alternating.
    assert ran == [("local", 2), ("ray", 2), ("local", 2), ("ray", 2)]
    walls = {k: v for k, v in r.items() if k.startswith(("wall_s", "ray_")) and
             isinstance(v, float)}
    assert all(math.isfinite(v) and v > 0 for v in walls.values()), walls
    assert r["ray_cpus"] == 2 and r["wall_s_ray_warm"] > 0
    assert r["wall_s_2_processes"] == statistics.median(r["wall_s_2_processes_each"])
    assert r["wall_s_ray_warm"] == statistics.median(r["wall_s_ray_warm_each"])
    assert r["ratio_ray_warm_over_2_processes"] == pytest.approx(
        r["wall_s_ray_warm"] / r["wall_s_2_processes"])
    assert r["ratio_ray_first_sweep_over_2_processes"] == pytest.approx(
        r["wall_s_ray_first_sweep"] / r["wall_s_2_processes"])
    assert r["wall_s_ray_with_startup"] == pytest.approx(
        r["ray_startup_s"] + r["wall_s_ray_first_sweep"] + r["ray_shutdown_s"])
    assert r["wall_s_ray_with_startup"] >= r["wall_s_ray_first_sweep"] > 0
