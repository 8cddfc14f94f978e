"""Benchmarks run and report consistent ratios (the figures themselves are not asserted:
the machines are shared and noisy)."""

import math
import re

import pytest

from qoselm_mj.experiments import runs as runs_module
from qoselm_mj.experiments.bench import bench_env, bench_learn, bench_sweep


def _times(d: dict) -> dict:
    """The measured quantities of a result: {key: value} of the keys with a word us or s
    (microseconds, seconds, per second)."""
    return {k: v for k, v in d.items() if re.search(r"(^|_)(us|s)(_|$)", k)
            and isinstance(v, (int, float)) and not isinstance(v, bool)}


def _measured(d: dict) -> None:
    """Each measured time or rate is a finite positive number."""
    t = _times(d)
    assert t, d
    bad = {k: v for k, v in t.items() if not (math.isfinite(v) and v > 0)}
    assert not bad, bad


def test_bench_env_smoke():
    r = bench_env(steps=100, repeats=1)
    assert r["substeps_per_control_step"] == 50 and r["control_steps"] == 100
    assert 0 <= r["episodes_ended"] <= r["control_steps"]
    _measured(r)
    _measured(r["instrumented"])
    raw, env = r["raw_physics_us_per_control_step"], r["env_step_us_per_control_step"]
    # no timed bound: env.step (sensors at the last substep) can beat raw mj_step (sensors at
    # every one), and a shared machine moves either
    assert r["ratio_env_over_raw"] > 0 and r["task_code_us_per_step"] > 0
    assert abs(r["ratio_env_over_raw"] - env / raw) < 1e-9
    # the physics a decision needs (sensors at its last substep only) and a TD agent's
    # decisions against it, on the same commands
    raw1 = r["raw_sensors_last_us_per_control_step"]
    assert 0 < raw1 and abs(r["ratio_env_over_raw_sensors_last"] - env / raw1) < 1e-9
    td = r["td_decision"]
    assert td["decision_us"] > 0 and td["raw_sensors_last_us"] > 0 and td["target_ratio"] == 1.1
    assert abs(td["ratio_over_raw_sensors_last"] - td["decision_us"] / td["raw_sensors_last_us"]) \
        < 1e-9
    # Rates and shares are computed from the measured times, not measured apart.
    assert r["raw_steps_per_s"] == pytest.approx(1e6 / raw, rel=1e-12)
    assert r["env_steps_per_s"] == pytest.approx(1e6 / env, rel=1e-12)
    inst = r["instrumented"]
    task = r["task_code_us_per_step"]
    assert inst["task_code_us"] == task
    assert r["task_code_over_raw_physics"] == pytest.approx(task / raw, rel=1e-12)
    assert r["task_code_share_of_env_step"] == pytest.approx(
        task / inst["env_step_us_per_step"], rel=1e-12)
    for part, key in (("physics", "physics_step_us"), ("task_code", "task_code_us"),
                      ("dm_control_and_timers", "dm_control_and_timers_us")):
        assert inst[f"{part}_share"] == pytest.approx(inst[key] / inst["env_step_us_per_step"],
                                                      rel=1e-12)


def test_bench_learn_smoke():
    r = bench_learn(steps=100, repeats=1, kernel_repeats=50, pso_episodes=2, pso_particles=6)
    t = r["training"]
    _measured(t)
    assert t["substeps_per_control_step"] == 50
    assert t["ratio_train_over_raw_throughput"] == pytest.approx(
        t["raw_physics_us_per_control_step"] / t["train_us_per_control_step"], rel=1e-12)
    assert t["train_steps_per_s"] == pytest.approx(1e6 / t["train_us_per_control_step"],
                                                   rel=1e-12)
    assert t["raw_steps_per_s"] == pytest.approx(1e6 / t["raw_physics_us_per_control_step"],
                                                 rel=1e-12)
    # (a) every hidden size named, each ratio from its two measured times, the reference
    # BLAS update really in place and the estimator's P still positive definite.
    k = r["oselm_kernels"]
    assert k["repeats"] == 50
    for L in ("64", "128", "256"):
        c = k[L]
        _measured(c)
        assert c["ratio"] == c["update_predict_us"] / c["dger_us"]
        assert c["ratio_vs_rls_reference"] == c["update_predict_us"] / c["rls_reference_us"]
        assert c["ratio_hidden_reuse_vs_rls_reference"] == pytest.approx(
            c["update_predict_hidden_reuse_us"] / c["rls_reference_us"], rel=1e-12)
        assert c["dger_in_place"] is True and c["P_positive_definite"] is True
    # (c) both agents trained on the same replayed steps; the search ran on all of them.
    p = r["psoelm_vs_qoselm"]
    _measured(p)
    assert r["ratio_psoelm_over_qoselm_episode"] == p["psoelm_episode_s"] / p["qoselm_episode_s"]
    assert p["episodes"] == 2 and r["swarm_search"]["transitions"] == p["env_steps"]
    assert p["env_steps"] >= p["episodes"] and p["particles"] == 6
    s = r["swarm_search"]
    assert s["particles"] == 6 and s["iterations"] == p["pso_iterations"]
    assert math.isfinite(s["seconds"]) and s["seconds"] > 0
    assert math.isfinite(s["batch_variant_refit_seconds"]) and s["batch_variant_refit_seconds"] > 0
    # (d) the new learner on the same replayed steps as a Q-OSELM agent
    q = r["qoselm_loo_vs_qoselm"]
    _measured(q)
    assert r["ratio_qoselm_loo_over_qoselm_episode"] == (q["qoselm_loo_episode_s"]
                                                         / q["qoselm_episode_s"])
    assert q["episodes"] == 2 and q["env_steps"] >= 2 and q["n_hidden"] == 256
    e = r["qoselm_ensemble_vs_qoselm"]
    _measured(e)
    assert r["ratio_qoselm_ensemble_over_qoselm_episode"] == (e["qoselm_ensemble_episode_s"]
                                                              / e["qoselm_episode_s"])
    assert e["episodes"] == 2 and e["env_steps"] == q["env_steps"] and e["n_members"] == 5


def _spy_run_many(monkeypatch) -> list:
    """Record every run_many call of bench sweep: (jobs, engine, specs, results)."""
    calls, real = [], runs_module.run_many

    def spy(specs, jobs, *args, **kwargs):
        res = real(specs, jobs, *args, **kwargs)
        calls.append((jobs, kwargs.get("engine", "local"), specs, res))
        return res

    monkeypatch.setattr(runs_module, "run_many", spy)
    return calls


def _same_work(calls, runs: int, episodes: int) -> None:
    """Every sweep trained the same `runs` runs, `episodes` each, to the same metrics."""
    first = None
    for _, _, specs, res in calls:
        assert [s["seed"] for s in specs] == list(range(runs))
        assert sorted(res) == sorted(s["name"] for s in specs)
        rows = {n: [{k: v for k, v in row.items() if k != "wall_s"} for row in r["rows"]]
                for n, r in res.items()}
        assert all(r["summary"]["episodes"] == episodes for r in res.values())
        first = rows if first is None else first
        assert rows == first


def test_bench_sweep_smoke(monkeypatch):
    calls = _spy_run_many(monkeypatch)
    r = bench_sweep(runs=2, episodes=1)
    assert r["runs"] == 2 and r["episodes_per_run"] == 1
    _measured(r)
    assert r["speedup"] == r["wall_s_1_process"] / r["wall_s_2_processes"]
    # The same runs on 1 process, then on 2.
    assert [(jobs, engine) for jobs, engine, _, _ in calls] == [(1, "local"), (2, "local")]
    _same_work(calls, 2, 1)


def test_bench_env_reports_measured_parts_never_a_negative_overhead(capsys):
    r = bench_env(steps=60, repeats=2, progress=True)
    inst = r["instrumented"]
    parts = ("physics_step_us", "task_code_us", "dm_control_and_timers_us")
    assert all(inst[k] >= 0 for k in parts) and inst["physics_step_us"] > 0
    assert sum(inst[k] for k in parts) <= inst["env_step_us_per_step"] * (1 + 1e-9)
    assert not any(isinstance(v, float) and v < 0 for v in r.values())
    assert "overhead" not in " ".join(r)
    assert "bench env" in capsys.readouterr().err  # the progress bar


def test_bench_prints_the_machine_and_its_load_beside_the_ratios(capsys):
    """Ratios on a shared machine move with its load: the CLI names both, in the text and
    in the JSON."""
    import json

    from qoselm_mj.cli import main

    assert main(["bench", "env", "--steps", "20", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    m = res["machine"]
    assert m["cpus"] >= 1 and m["cpu"] and m["load_average_1min_before"] >= 0
    assert main(["bench", "env", "--steps", "20"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith("machine: ") and "load average (1 min)" in last


def test_bench_trust_counts_the_checks_of_a_real_run():
    """Issue 21: the run-directory checks' cost is shown beside the run's own time."""
    from qoselm_mj.experiments.bench import bench_trust

    r = bench_trust(episodes=2, time_limit=5.0, algo="td")
    c = r["checks"]
    assert c["lstat of episodes/, arenas/"]["calls"] >= 3  # one a stored episode at least
    assert c["zip directory and .npy headers"]["calls"] >= 2  # the resume reads .npz files
    assert c["generator-state checks"]["calls"] >= 2  # task and agent generators restored
    assert 0 < r["checks_total_ms"] and 0 < r["checks_fraction_of_run"] < 1
    assert math.isfinite(r["run_wall_s"]) and r["run_wall_s"] > 0
    # the run's records: one manifest.json write per episode at least, every write hashed
    assert c["manifest.json writes"]["calls"] >= 3 and c["sha256 of bytes written or read"][
        "calls"] >= 4 * 3 and 0 < r["records_fraction_of_run"] <= r["checks_fraction_of_run"]
