"""TensorBoard logs of training: read back with TensorBoard's own EventAccumulator."""

import numpy as np
import pytest

from qoselm_mj.cli import main
from qoselm_mj.config import resolve
from qoselm_mj.training.rundir import RunDir
from qoselm_mj.training.train import train

pytest.importorskip("tensorboardX", reason="needs tensorboardX (the 'dev' extra)")
event_accumulator = pytest.importorskip(
    "tensorboard.backend.event_processing.event_accumulator",
    reason="reads the logs back with TensorBoard (the 'dev' extra)")


def _scalars(logdir):
    ea = event_accumulator.EventAccumulator(str(logdir), size_guidance={"scalars": 0})
    ea.Reload()
    return {tag: [(e.step, e.value) for e in ea.Scalars(tag)] for tag in ea.Tags()["scalars"]}


def _cfg(tb, episodes=4):
    cfg = resolve("td", None, ["env.time_limit=8.0"], scenario="paper_fig7", episodes=episodes,
                  seed=3)
    cfg["train"]["tensorboard"] = str(tb)
    return cfg


def test_cli_flag_writes_every_episode_against_env_steps(tmp_path, capsys):
    tb = tmp_path / "tb"
    out = tmp_path / "run"
    assert main(["train", "--algo", "td", "--scenario", "paper_fig7", "--episodes", "3",
                 "--seed", "1", "--set", "env.time_limit=8.0", "--out", str(out), "--quiet",
                 "--tensorboard", str(tb)]) == 0
    rows = RunDir(out).read_metrics()
    assert RunDir(out).load_config()["train"]["tensorboard"] == str(tb.resolve())
    sc = _scalars(tb / "run")
    for tag in ("train/return", "greedy/return", "greedy/success", "train/epsilon",
                "train/episode_length", "train/td_error", "time/episode_wall_s",
                "time/total_wall_s"):
        assert tag in sc, tag
    steps = np.cumsum([r["steps"] for r in rows]).tolist()
    assert [s for s, _ in sc["train/return"]] == steps
    assert [v for _, v in sc["train/return"]] == pytest.approx([r["return"] for r in rows])
    assert [v for _, v in sc["greedy/return"]] == pytest.approx([r["greedy_return"] for r in rows])
    assert [v for _, v in sc["train/epsilon"]] == pytest.approx([r["epsilon"] for r in rows])
    assert [v for _, v in sc["train/td_error"]] == pytest.approx([r["td_error"] for r in rows])
    assert [v for _, v in sc["greedy/success"]] == [float(bool(r["greedy_success"])) for r in rows]
    assert [v for _, v in sc["train/episode_length"]] == [r["steps"] for r in rows]
    errs = [(s, r["greedy_path_error"]) for s, r in zip(steps, rows)
            if r["greedy_path_error"] is not None]
    assert [(s, pytest.approx(v)) for s, v in sc.get("greedy/path_error", [])] == errs
    wall = np.cumsum([r["wall_s"] for r in rows])
    assert [v for _, v in sc["time/total_wall_s"]] == pytest.approx(wall.tolist(), rel=1e-5)


def test_resume_and_restart_show_each_step_once(tmp_path):
    tb = tmp_path / "tb"
    full = tmp_path / "full"
    train(_cfg(tb), full, quiet=True)
    ref = _scalars(tb / "full")
    part = tmp_path / "part"
    train(_cfg(tb), part, quiet=True, stop_after=2)
    train(_cfg(tb), part, resume=True, quiet=True)
    got = _scalars(tb / "part")
    assert got["train/return"] == ref["train/return"]
    assert got["greedy/return"] == ref["greedy/return"]
    # Started again from scratch into the same folder: the old events are hidden.
    train(_cfg(tb, episodes=2), part, force=True, quiet=True)
    again = _scalars(tb / "part")
    assert again["train/return"] == ref["train/return"][:2]


def test_no_tensorboard_writes_nothing(tmp_path):
    cfg = _cfg("")
    train(cfg, tmp_path / "run", quiet=True, stop_after=1)
    assert not list(tmp_path.rglob("events.out.tfevents*"))


def test_missing_writer_is_one_line_before_anything_is_written(tmp_path, monkeypatch, capsys):
    import builtins

    real = builtins.__import__

    def fake(name, *a, **k):
        if name.startswith("tensorboardX"):
            raise ImportError(name)
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", fake)
    out = tmp_path / "run"
    assert main(["train", "--algo", "td", "--episodes", "1", "--out", str(out), "--quiet",
                 "--tensorboard", str(tmp_path / "tb")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "tensorboardX" in err and "qoselm-mj[tensorboard]" in err
    assert not out.exists() and not (tmp_path / "tb").exists()
