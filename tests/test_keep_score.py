"""tools/keep_score.py: convergence, later greedy evaluations and the Fig. 13-style curve."""

import importlib.util
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location(
    "keep_score", Path(__file__).resolve().parents[1] / "tools" / "keep_score.py")
ks = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ks)


def _run_dir(tmp_path, name, greedy):
    d = tmp_path / name
    d.mkdir()
    rows = ["episode,greedy_success"] + [f"{i + 1},{int(g)}" for i, g in enumerate(greedy)]
    (d / "metrics.csv").write_text("\n".join(rows) + "\n")
    return d


def test_convergence_is_the_episode_completing_five_in_a_row():
    assert ks.convergence_episode([1, 1, 0, 1, 1, 1, 1, 1, 0]) == 8
    assert ks.convergence_episode([1, 1, 1, 1, 0]) is None
    s = ks.run_score([0, 1, 1, 1, 1, 1, 1, 0, 1])
    assert s == {"episodes": 9, "converged_at": 6, "later": 3, "later_success": 2,
                 "failed_again": True}


def test_largest_drop_is_measured_from_the_running_maximum_after_90():
    assert ks.largest_drop_after([0.5, 0.9, 0.95, 0.85, 0.9]) == pytest.approx(0.10)
    assert ks.largest_drop_after([0.5, 0.8, 0.6]) is None  # never reaches 90 %
    assert ks.largest_drop_after([0.9, 1.0, 1.0]) == 0.0


def test_score_pools_later_evaluations_per_setting(tmp_path, capsys):
    _run_dir(tmp_path, "x__s0", [1, 1, 1, 1, 1, 0, 1])  # 2 later, 1 fails
    _run_dir(tmp_path, "x__s1", [0, 1, 1, 1, 1, 1, 1])  # 1 later, succeeds
    _run_dir(tmp_path, "y__s0", [0, 0, 0])
    r = ks.score([tmp_path])
    assert r["x"]["converged"] == 2 and r["x"]["later_evals"] == 3
    assert r["x"]["later_success_share"] == pytest.approx(2 / 3)
    assert r["x"]["failed_again"] == 1
    assert r["x"]["curve"] == [0.5, 1.0, 1.0, 1.0, 1.0, 0.5, 1.0]
    assert r["x"]["largest_drop_after_90"] == pytest.approx(0.5)
    assert r["y"]["later_success_share"] is None and r["y"]["converged"] == 0
    assert ks.main([str(tmp_path)]) == 0
    assert "| x | 2 | 2 | 2 | 66.7 (3) | 1 |" in capsys.readouterr().out


def test_a_missing_folder_is_one_line_and_exit_2(tmp_path, capsys):
    assert ks.main([str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nope" in err
