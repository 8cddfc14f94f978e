"""bench acrobot / mountaincar (qoselm_mj.experiments.bench_gym): the bookkeeping on tiny
budgets; the figures themselves are a benchmark, not a test."""

import json

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from qoselm_mj.experiments import bench_gym  # noqa: E402


class _Constant:
    """A policy that always pushes one way (predict as SB3's)."""

    def __init__(self, action):
        self.action = action

    def predict(self, obs, deterministic=True):
        return np.full(len(obs), self.action), None


def test_evaluate_is_the_mean_return_of_the_seeded_episodes():
    # MountainCar: a constant push never reaches the flag in 200 steps: -200 every episode
    assert bench_gym.evaluate(_Constant(2), "MountainCar-v0", episodes=3) == -200.0
    # Acrobot: the same seeds give the same mean; the mean is what the episodes returned
    env = gymnasium.make("Acrobot-v1")
    rets = []
    for i in range(2):
        env.reset(seed=bench_gym.EVAL_SEED + i)
        r, done = 0.0, False
        while not done:
            _, rew, te, tr, _ = env.step(0)
            r += rew
            done = te or tr
        rets.append(r)
    assert bench_gym.evaluate(_Constant(0), "Acrobot-v1", episodes=2) == np.mean(rets)


def test_dqn_keeps_rl_zoos_exploration_in_absolute_steps():
    zoo = bench_gym.GYM_TASKS["mountaincar"]["dqn"]
    kw = bench_gym.dqn_kwargs("mountaincar", 240_000)
    assert kw["exploration_fraction"] * 240_000 == pytest.approx(
        zoo["exploration_fraction"] * zoo["n_timesteps"])
    assert "n_timesteps" not in kw and kw["learning_rate"] == zoo["learning_rate"]
    assert bench_gym.dqn_kwargs("acrobot", 1000)["exploration_fraction"] == 1.0  # capped


def test_bench_gym_runs_both_learners_on_the_same_budget():
    res = bench_gym.bench_gym("acrobot", seeds=(3,), budget=300)
    row = res["seeds"][0]
    q = row["qoselm"]
    assert q["steps"] == 300 and q["wall_s"] > 0 and -500 <= q["mean_return"] <= 0
    assert res["budget_steps"] == 300 and res["zoo_budget_steps"] == 100_000
    if "dqn" in row:
        assert row["dqn"]["steps"] >= 300 and -500 <= row["dqn"]["mean_return"] <= 0
        assert row["ratio_wall_dqn_over_qoselm"] == row["dqn"]["wall_s"] / q["wall_s"]
    else:
        assert "DQN skipped" in res["note"]
    table = bench_gym.format_gym(res)
    assert "Acrobot-v1" in table and "-76.6" in table and "QOSELM" in table
    with pytest.raises(ValueError, match="unknown task"):
        bench_gym.bench_gym("pong")


def test_cli_bench_gym_flags(capsys, monkeypatch):
    from qoselm_mj.cli import main

    seen = {}

    def fake(task, seeds, budget, progress):
        seen.update(task=task, seeds=seeds, budget=budget)
        return {"env": "MountainCar-v0", "budget_steps": budget, "eval_episodes": 20,
                "zoo_dqn_return": -100.8, "zoo_budget_steps": 120_000, "seeds": [],
                "qoselm_mean_return": -200.0}

    monkeypatch.setattr(bench_gym, "bench_gym", fake)
    assert main(["bench", "mountaincar", "--seeds", "4", "--budget", "500", "--json"]) == 0
    assert seen == {"task": "mountaincar", "seeds": [4], "budget": 500}
    assert json.loads(capsys.readouterr().out)["budget_steps"] == 500
    # --budget belongs to the gym tasks only: one line, exit 2
    assert main(["bench", "cartpole", "--budget", "500"]) == 2
    assert "--budget applies to bench acrobot" in capsys.readouterr().err
