"""Benchmarks, printed as ratios of things measured side by side in one run.

Absolute times drift between (shared, noisy) machines; the ratios are the targets:
env.step / raw physics <= 1.25 (`bench env`).
"""

from __future__ import annotations

import statistics
import time

import numpy as np


def _one_blas_thread():
    from threadpoolctl import threadpool_limits

    return threadpool_limits(1)


def bench_env(scenario: str = "paper_pso14", steps: int = 3000, repeats: int = 5,
              seed: int = 0) -> dict:
    """Raw mj_step throughput vs dm_control env.step for the same physics substeps.

    The environment runs a random wheel-command policy (new command every 5 control
    steps); the raw loop replays exactly the same commands and resets at exactly the
    same steps, on the same model, so both integrate the same trajectories.  Repeats are
    interleaved (raw, env, raw, env, ...) and medians are reported.
    """
    import mujoco

    from .task import load

    with _one_blas_thread():
        env = load(scenario)
        physics = env.physics
        task = env.task
        m, d = physics.model.ptr, physics.data.ptr
        nsub = int(round(env.control_timestep() / m.opt.timestep))
        lim = task.action_spec(physics).maximum
        rng = np.random.default_rng(seed)
        actions = np.repeat(rng.uniform(-1, 1, (steps // 5 + 1, 2)) * lim, 5, axis=0)[:steps]
        # Bias toward driving forward so the robot meets walls and obstacles.
        actions = 0.5 * actions + 0.5 * lim

        # Record where the environment ends episodes.
        env.reset()
        resets = []
        for i, a in enumerate(actions):
            ts = env.step(a)
            if ts.last():
                resets.append(i)
        reset_set = set(resets)
        start = task.scenario.start

        def run_raw():
            mujoco.mj_resetData(m, d)
            physics.set_robot_pose(*start)
            mujoco.mj_forward(m, d)
            t0 = time.perf_counter()
            ctrl = d.ctrl
            for i in range(steps):
                ctrl[:] = actions[i]
                mujoco.mj_step(m, d, nsub)
                if i in reset_set:
                    mujoco.mj_resetData(m, d)
                    physics.set_robot_pose(*start)
                    mujoco.mj_forward(m, d)
            return time.perf_counter() - t0

        def run_env():
            env.reset()
            t0 = time.perf_counter()
            step = env.step
            for i in range(steps):
                ts = step(actions[i])
                if ts.last():
                    env.reset()
            return time.perf_counter() - t0

        task_time = [0.0]
        names = ("before_step", "after_step", "get_reward", "get_observation", "get_termination")
        originals = {n: getattr(task, n) for n in names}

        def timed(fn):
            def wrapper(*args):
                t0 = time.perf_counter()
                out = fn(*args)
                task_time[0] += time.perf_counter() - t0
                return out
            return wrapper

        raw_t, env_t, task_t = [], [], []
        run_raw()
        run_env()  # warm-up
        for _ in range(repeats):
            raw_t.append(run_raw())
            env_t.append(run_env())
            for n in names:
                setattr(task, n, timed(originals[n]))
            task_time[0] = 0.0
            run_env()
            task_t.append(task_time[0])
            for n in names:
                setattr(task, n, originals[n])
        raw = statistics.median(raw_t) / steps
        envs = statistics.median(env_t) / steps
        tsk = statistics.median(task_t) / steps
        return {
            "benchmark": "env",
            "scenario": scenario,
            "n_beams": int(physics._ix().n_beams),
            "substeps_per_control_step": nsub,
            "control_steps": steps,
            "episodes_ended": len(resets),
            "raw_physics_us_per_control_step": raw * 1e6,
            "env_step_us_per_control_step": envs * 1e6,
            "raw_steps_per_s": 1.0 / raw,
            "env_steps_per_s": 1.0 / envs,
            "ratio_env_over_raw": envs / raw,
            "target_ratio_env_over_raw": 1.25,
            "task_code_us_per_step": tsk * 1e6,
            "task_code_share_of_env_step": tsk / envs,
            "task_code_over_raw_physics": tsk / raw,
            "dm_control_overhead_us_per_step": (envs - raw - tsk) * 1e6,
        }


def format_result(res: dict) -> str:
    """Human-readable lines for a benchmark result dict."""
    lines = []
    for k, v in res.items():
        if isinstance(v, float):
            lines.append(f"{k:40s} {v:12.4g}")
        elif isinstance(v, dict):
            lines.append(f"{k}:")
            lines += ["  " + ln for ln in format_result(v).splitlines()]
        else:
            lines.append(f"{k:40s} {v!s:>12}")
    return "\n".join(lines)
