"""The machine and stack of a run: recorded in config.toml's [provenance] table (never a
setting), in results.json and under REPORT.md's tables; a resume on another stack says so."""

import json

import mujoco
import numpy as np
import pytest

from qoselm_mj.cli import main
from qoselm_mj.config import ConfigError, resolve, to_toml
from qoselm_mj.training import provenance
from qoselm_mj.training.train import train

FAST = ["env.time_limit=5.0"]


def _cfg(episodes=1):
    return resolve("td", None, FAST, scenario="paper_fig7", episodes=episodes, seed=0)


def test_collect_names_the_stack():
    p = provenance.collect()
    assert p["mujoco"] == mujoco.__version__ and p["numpy"] == np.__version__
    for k in ("python", "dm_control", "scipy", "blas", "numpy_simd", "cpu", "cpu_flags",
              "libc", "environ", "qoselm_mj"):
        assert isinstance(p[k], str) and p[k], k
    assert "numpy:" in p["blas"] and "scipy:" in p["blas"]  # both BLAS libraries
    assert provenance.differences(p, dict(p)) == {}
    other = dict(p, mujoco="0.0.1", blas=p["blas"].replace("1 thread", "2 threads"))
    assert set(provenance.differences(p, other)) == {"mujoco"}  # thread counts do not count


def test_config_toml_records_it_and_readers_ignore_it(tmp_path, capsys):
    run = train(_cfg(), tmp_path / "r", quiet=True)
    text = run.config_path.read_text()
    assert "\n[provenance]\n" in text and f'mujoco = "{mujoco.__version__}"' in text
    cfg = run.load_config()
    assert "provenance" not in cfg and cfg == _cfg()
    assert run.load_provenance()["mujoco"] == mujoco.__version__
    # A run's config.toml is a valid --config file (the record is not a setting)...
    assert resolve(None, run.config_path) == _cfg()
    assert main(["train", "--config", str(run.config_path), "--out", str(tmp_path / "again"),
                 "--quiet"]) == 0
    # ...but naming it in --set is still an unknown key.
    with pytest.raises(ConfigError, match="provenance"):
        resolve("td", None, ["provenance.mujoco=1"])
    # A finished run is still recognised as the same configuration (resume, reuse).
    assert main(["train", "--out", str(run.path), "--resume", "--episodes", "2", "--quiet"]) == 0
    assert len(run.read_metrics()) == 2
    assert "warning" not in capsys.readouterr().err


def test_resume_on_another_stack_is_recorded(tmp_path, monkeypatch, capsys):
    run = train(_cfg(2), tmp_path / "r", quiet=True, stop_after=1)
    real = provenance.collect()
    monkeypatch.setattr(provenance, "collect", lambda: dict(real, mujoco="9.9.9"))
    train(_cfg(2), run.path, resume=True, quiet=True)
    err = capsys.readouterr().err
    assert "resumed on another stack" in err and "'9.9.9'" in err and err.count("\n") == 1
    prov = run.load_provenance()
    assert prov["mujoco"] == real["mujoco"]  # the stack it was made on...
    assert "9.9.9" in prov["resumed_after_episode_1"]  # ...and where it went on
    assert "provenance" not in run.load_config() and len(run.read_metrics()) == 2


def test_runs_made_before_provenance_are_read(tmp_path):
    run = train(_cfg(), tmp_path / "r", quiet=True)
    run.config_path.write_text(to_toml(run.load_config()))  # an older run: no table
    run.manifest_path.unlink()  # (and no records of its files: made before them too)
    assert run.load_provenance() == {} and run.load_config() == _cfg()


def test_results_json_and_report_md_carry_it(tmp_path):
    from qoselm_mj.experiments.reproduce import _write, settings

    out = tmp_path / "repro"
    train(_cfg(), out / "runs" / "a", quiet=True)
    b = train(_cfg(), out / "runs" / "b", quiet=True)
    _write(out, settings(True, 1), {}, 1.0, 1)
    doc = json.loads((out / "results.json").read_text())
    assert doc["provenance"]["mujoco"] == mujoco.__version__
    assert [g["runs"] for g in doc["run_stacks"]] == [2]
    md = (out / "REPORT.md").read_text()
    assert "## Machine and software stack" in md and f"mujoco: {mujoco.__version__}" in md
    assert "All 2 runs under `runs/` were made on one stack (this one)." in md
    b.note_provenance("mujoco", "0.0.1")  # one run from another machine
    _write(out, settings(True, 1), {}, 1.0, 1)
    md = (out / "REPORT.md").read_text()
    assert "made on 2 stacks" in md and "* 1 run: mujoco 0.0.1" in md
