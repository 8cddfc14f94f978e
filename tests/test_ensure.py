"""training.ensure: a finished run is reused, an unfinished one resumed (to the metrics of a
run made in one go), a run of other settings refused or, asked to, replaced."""

import pytest

from qoselm_mj.config import resolve
from qoselm_mj.training.ensure import ensure_run, run_state
from qoselm_mj.training.rundir import RunDir, RunError
from qoselm_mj.training.train import train


def _cfg(seed=3, episodes=3):
    return resolve("td", None, ["env.time_limit=5.0"], scenario="paper_fig7",
                   episodes=episodes, seed=seed)


def _rows(path):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in RunDir(path).read_metrics()]


def test_created_reused_resumed_and_other_settings(tmp_path):
    said = []
    out = tmp_path / "r"
    assert run_state(RunDir(out), _cfg()) == "none"
    assert ensure_run(_cfg(), out, quiet=True, announce=said.append) == "created"
    assert run_state(RunDir(out), _cfg()) == "finished"
    files = {p: p.read_bytes() for p in out.rglob("*") if p.is_file() and p.name != ".lock"}
    assert ensure_run(_cfg(), out, quiet=True, announce=said.append) == "reused"
    assert {p: p.read_bytes() for p in files} == files  # nothing trained, nothing rewritten
    assert said == ["created", "reused"]

    part = tmp_path / "part"
    train(_cfg(), part, quiet=True, stop_after=1)
    assert run_state(RunDir(part), _cfg()) == "unfinished"
    assert ensure_run(_cfg(), part, quiet=True) == "resumed"
    assert RunDir(part).status()["complete"] and _rows(part) == _rows(out)

    assert run_state(RunDir(out), _cfg(seed=4)) == "other"
    with pytest.raises(RunError, match="holds a run with other settings"):
        ensure_run(_cfg(seed=4), out, quiet=True)
    assert _rows(out) == _rows(part)  # left alone
    assert ensure_run(_cfg(seed=4), out, quiet=True, replace=True) == "created"
    assert RunDir(out).load_config()["seed"] == 4
