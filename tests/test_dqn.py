"""The SB3 DQN baseline: result bookkeeping, determinism, the missing-dependency error.

The runs need torch and stable-baselines3 (the 'bench' extra, which CI installs); without
them they are skipped, saying so.
"""

import sys

import pytest

from qoselm_mj.experiments import dqn
from qoselm_mj.experiments.dqn import DQNUnavailable, run_dqn

KEYS = {"converged", "converged_at_episode", "env_steps_to_convergence",
        "env_steps_at_convergence_episode", "wall_s_to_convergence",
        "wall_s_at_convergence_episode", "path_error_at_convergence", "total_env_steps",
        "eval_env_steps", "total_wall_s", "episodes", "greedy_successes", "shortest_length",
        "rows", "seed", "scenario", "step_budget"}

BENCH = "the DQN baseline needs the 'bench' extra (torch, stable-baselines3, gymnasium)"


def _needs_sb3():
    pytest.importorskip("torch", reason=BENCH)
    pytest.importorskip("stable_baselines3", reason=BENCH)
    pytest.importorskip("gymnasium", reason=BENCH)


def _strip(rows):
    return [{k: v for k, v in r.items() if k not in ("wall_s", "elapsed_s")} for r in rows]


def test_missing_torch_gives_one_line_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "torch", None)  # import torch -> ImportError
    with pytest.raises(DQNUnavailable) as e:
        run_dqn(step_budget=10)
    msg = str(e.value)
    assert "\n" not in msg and "pip install -e '.[bench]'" in msg and "torch==2.13.0" in msg


def test_bad_arguments():
    with pytest.raises(ValueError):
        run_dqn(step_budget=0)
    with pytest.raises(ValueError):
        run_dqn(eval_every_episodes=0)


def test_smoke_run_keys_and_consistent_numbers():
    _needs_sb3()
    from qoselm_mj.training.train import summarize

    res = run_dqn("paper_fig7", seed=0, step_budget=2000, env_options={"time_limit": 30.0})
    assert KEYS <= set(res)
    rows = res["rows"]
    assert res["episodes"] == len(rows) >= 1
    assert [r["episode"] for r in rows] == list(range(1, len(rows) + 1))
    # Training steps: per-episode counts add up to the cumulative counter; the budget bounds it.
    cum = 0
    for r in rows:
        cum += r["steps"]
        assert r["env_steps"] == cum and 1 <= r["steps"] <= 300
        assert "greedy_success" in r and 1 <= r["greedy_steps"] <= 300
        assert r["success"] + r["collision"] + r["timeout"] == 1
    assert cum <= res["total_env_steps"] <= 2000
    assert res["eval_env_steps"] == sum(r["greedy_steps"] for r in rows)
    assert res["greedy_successes"] == sum(r["greedy_success"] for r in rows)
    assert res["total_wall_s"] >= rows[-1]["elapsed_s"] > 0
    s = summarize(rows)
    assert s["converged_at"] == res["converged_at_episode"]
    if res["converged"]:
        k = res["converged_at_episode"]
        assert all(r["greedy_success"] for r in rows[k - 1:k + 4])
        assert res["env_steps_to_convergence"] == rows[k + 3]["env_steps"] == res["total_env_steps"]
        assert res["path_error_at_convergence"] == rows[k - 1]["greedy_path_error"]
    else:
        assert res["total_env_steps"] == 2000
        assert res["env_steps_to_convergence"] is None and res["path_error_at_convergence"] is None
    assert res["dqn"]["exploration_fraction"] == pytest.approx(10_000 / 2000)


def test_same_seed_same_run():
    _needs_sb3()
    kw = dict(seed=3, step_budget=1500, env_options={"time_limit": 20.0},
              dqn_kwargs={"learning_starts": 300})
    a = run_dqn(**kw)
    b = run_dqn(**kw)
    assert _strip(a["rows"]) == _strip(b["rows"])
    assert a["total_env_steps"] == b["total_env_steps"]


def test_eval_every_and_convergence_bookkeeping():
    """Greedy episodes only after every 2nd training episode; when the 5 consecutive
    evaluations succeed early, training stops there."""
    _needs_sb3()
    res = run_dqn("paper_fig7", seed=1, step_budget=4000, eval_every_episodes=2,
                  env_options={"time_limit": 40.0})
    rows = res["rows"]
    assert all(("greedy_success" in r) == (r["episode"] % 2 == 0) for r in rows)
    assert res["eval_env_steps"] == sum(r.get("greedy_steps", 0) for r in rows)
    if res["converged"]:
        k = res["converged_at_episode"]
        assert k % 2 == 0
        evals = [r for r in rows if r["episode"] >= k and "greedy_success" in r]
        assert len(evals) == 5 and all(r["greedy_success"] for r in evals)
        assert res["env_steps_to_convergence"] == evals[-1]["env_steps"]
        assert res["env_steps_at_convergence_episode"] == evals[0]["env_steps"]
        assert rows[-1]["episode"] == evals[-1]["episode"]


def test_stops_at_convergence(monkeypatch):
    """With every greedy episode a success (a stub), convergence is episode 1, known at
    episode 5, and training stops there."""
    _needs_sb3()
    seen = []

    def stub(model, env):
        seen.append(model.num_timesteps)
        return {"steps": 7, "return": 1.0, "outcome": "success", "success": True,
                "collision": False, "path_length": 1.5 * 11.087724669421997}

    monkeypatch.setattr(dqn, "_greedy_episode", stub)
    res = run_dqn("paper_fig7", seed=0, step_budget=5000)
    rows = res["rows"]
    assert res["converged"] and res["converged_at_episode"] == 1 and len(rows) == 5
    assert res["env_steps_at_convergence_episode"] == rows[0]["env_steps"] == seen[0]
    assert res["env_steps_to_convergence"] == rows[4]["env_steps"] == res["total_env_steps"]
    assert res["total_env_steps"] < 5000
    assert res["path_error_at_convergence"] == pytest.approx(0.5, rel=1e-3)
    assert res["wall_s_at_convergence_episode"] <= res["wall_s_to_convergence"]
    assert res["eval_env_steps"] == 35


def test_import_is_lazy():
    assert not hasattr(dqn, "torch") and not hasattr(dqn, "DQN")


def test_run_directory_is_one_render_and_report_accept(tmp_path, capsys):
    _needs_sb3()
    from qoselm_mj.cli import main
    from qoselm_mj.training.rundir import RunDir

    out = tmp_path / "dqn_s0"
    res = run_dqn("paper_fig7", seed=0, step_budget=600, env_options={"time_limit": 10.0},
                  run_dir=out, bar=True)
    assert "dqn paper_fig7 seed 0" in capsys.readouterr().err  # the progress bar
    run = RunDir(out)
    assert run.is_run() and run.load_config()["algo"] == "dqn"
    rows = run.read_metrics()
    assert len(rows) == res["episodes"] and [r["steps"] for r in rows] == [
        r["steps"] for r in res["rows"]]
    assert run.status() == {"episodes_done": len(rows), "episodes_planned": len(rows),
                            "complete": True}
    ep = run.load_episode(1)
    assert len(ep["train_action"]) == rows[0]["steps"] == len(ep["train_qpos"]) - 1
    assert len(ep["greedy_action"]) == rows[0]["greedy_steps"]
    assert main(["render", str(out), "--still", "-o", str(tmp_path / "s.png")]) == 0
    assert main(["render", str(out), "--size", "320x240", "-o", str(tmp_path / "v.mp4")]) == 0
    assert main(["report", str(out), "--no-video", "-o", str(tmp_path / "r.html")]) == 0
    capsys.readouterr()
    assert main(["render", str(out), "--episode", "greedy", "-o", str(tmp_path / "g.mp4")]) == 2
    assert "a DQN run keeps no checkpoint" in capsys.readouterr().err
    assert (tmp_path / "r.html").stat().st_size > 10_000
