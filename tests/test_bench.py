"""Benchmarks run and report consistent ratios (the figures themselves are not asserted:
the machines are shared and noisy)."""

import pytest

from qoselm_mj.experiments.bench import bench_env, bench_learn, bench_sweep


def test_bench_env_smoke():
    r = bench_env(steps=100, repeats=1)
    assert r["substeps_per_control_step"] == 50
    assert r["ratio_env_over_raw"] > 0.5 and r["task_code_us_per_step"] > 0
    assert abs(r["ratio_env_over_raw"] - r["env_step_us_per_control_step"]
               / r["raw_physics_us_per_control_step"]) < 1e-9


def test_bench_learn_smoke():
    r = bench_learn(steps=100, repeats=1, kernel_repeats=50, pso_episodes=2, pso_particles=6)
    t = r["training"]
    assert t["ratio_train_over_raw_throughput"] == pytest.approx(
        t["raw_physics_us_per_control_step"] / t["train_us_per_control_step"], rel=1e-12)
    p = r["psoelm_vs_qoselm"]
    assert r["ratio_psoelm_over_qoselm_episode"] == p["psoelm_episode_s"] / p["qoselm_episode_s"]
    # Both agents trained on the same replayed steps; the search ran on all of them.
    assert p["episodes"] == 2 and r["swarm_search"]["transitions"] == p["env_steps"]
    assert r["swarm_search"]["particles"] == 6


def test_bench_sweep_smoke():
    r = bench_sweep(runs=2, episodes=1)
    assert r["runs"] == 2 and r["speedup"] > 0


def test_bench_env_reports_measured_parts_never_a_negative_overhead(capsys):
    r = bench_env(steps=60, repeats=2, progress=True)
    inst = r["instrumented"]
    parts = ("physics_step_us", "task_code_us", "dm_control_and_timers_us")
    assert all(inst[k] >= 0 for k in parts) and inst["physics_step_us"] > 0
    assert sum(inst[k] for k in parts) <= inst["env_step_us_per_step"] * (1 + 1e-9)
    assert not any(isinstance(v, float) and v < 0 for v in r.values())
    assert "overhead" not in " ".join(r)
    assert "bench env" in capsys.readouterr().err  # the progress bar
