"""Benchmarks, printed as ratios of things measured side by side in one run.

Absolute times drift between (shared, noisy) machines; the ratios are the targets:
env.step / raw physics <= 1.25 (`bench env`).
"""

from __future__ import annotations

import contextlib
import statistics
import time

import numpy as np

from ..learn.learners import one_blas_thread


def bench_env(scenario: str = "paper_pso14", steps: int = 2000, repeats: int = 5,
              seed: int = 0, control_timestep: float | None = None,
              progress: bool = False) -> dict:
    """Raw mj_step throughput vs dm_control env.step for the same physics substeps.

    The environment runs a random wheel-command policy (new command every 5 control
    steps); the raw loop replays exactly the same commands and resets at exactly the
    same steps, on the same model, so both integrate the same trajectories.  Repeats are
    interleaved (raw, env, raw, env, ...) and medians are reported.

    Where env.step's time goes is measured in a third, instrumented run of each repeat:
    the time inside physics.step, inside the task's hooks, and the rest of env.step
    (dm_control's own code and the timers), each a part of that run's measured total, so
    none can be negative.  (The difference of the two separate medians env - raw is not
    reported: on a noisy machine it can come out below zero.)  progress: a bar on stderr.
    """
    from tqdm import tqdm

    from ..world.task import load

    with one_blas_thread():
        env = load(scenario) if control_timestep is None else load(
            scenario, control_timestep=control_timestep)
        physics = env.physics
        nsub = int(round(env.control_timestep() / physics.model.ptr.opt.timestep))
        actions = _random_commands(env.task.action_spec(physics).maximum, steps, seed)
        resets = _episode_ends(env, actions)
        start = env.task.scenario.start

        def run_raw():
            return _raw_replay(physics, start, actions, nsub, resets=set(resets))

        def run_raw_sensors_last():
            """The sensors computed only in the last of the nsub steps (mjDSBL_SENSOR on
            the others): what the physics of a decision needs."""
            return _raw_replay(physics, start, actions, nsub, sensors_last=True,
                               resets=set(resets))

        def run_env():
            return _env_run(env, actions)

        bar = tqdm(total=3 + 5 * repeats, desc=f"bench env, {nsub} substeps", unit="run",
                   leave=False, dynamic_ncols=True, disable=not progress)
        t = {k: [] for k in ("raw", "raw1", "env", "inst", "task", "phys", "td", "td_raw")}
        td_train, td_replay = _train_vs_raw("td", scenario, steps, seed, control_timestep,
                                            sensors_last=True)
        try:
            for fn in (run_raw, run_raw_sensors_last, run_env):  # warm-up
                fn()
                bar.update(1)
            for _ in range(repeats):
                t["raw"].append(run_raw())
                bar.update(1)
                t["raw1"].append(run_raw_sensors_last())
                bar.update(1)
                t["td"].append(td_train())  # a TD agent's decisions, then the same commands raw
                t["td_raw"].append(td_replay())
                bar.update(1)
                t["env"].append(run_env())
                bar.update(1)
                spent = {"task": 0.0, "physics": 0.0}
                t["inst"].append(_env_run(env, actions, timers=spent))
                t["task"].append(spent["task"])
                t["phys"].append(spent["physics"])
                bar.update(1)
        finally:
            bar.close()
        return _env_result(scenario, physics, nsub, steps, len(resets), t)


def _random_commands(lim, steps: int, seed: int) -> np.ndarray:
    """`steps` wheel commands: a random one every 5 control steps, biased toward driving
    forward so the robot meets walls and obstacles."""
    rng = np.random.default_rng(seed)
    actions = np.repeat(rng.uniform(-1, 1, (steps // 5 + 1, 2)) * lim, 5, axis=0)[:steps]
    return 0.5 * actions + 0.5 * lim


def _episode_ends(env, actions) -> list[int]:
    """The steps at which the environment ends an episode on these commands."""
    env.reset()
    return [i for i, a in enumerate(actions) if env.step(a).last()]


def _env_run(env, actions, timers: dict | None = None) -> float:
    """Seconds for env.step over the commands (reset where an episode ends).  timers: a
    {"task": s, "physics": s} to add the time inside the task's hooks and physics.step to,
    counted only while the clock runs (not in the reset before it)."""
    env.reset()
    with _timers_on(env, timers) if timers is not None else contextlib.nullcontext():
        t0 = time.perf_counter()
        step = env.step
        for a in actions:
            ts = step(a)
            if ts.last():
                env.reset()
        return time.perf_counter() - t0


def _raw_reset(physics, start) -> None:
    """The state an episode starts from, set with raw MuJoCo calls."""
    import mujoco

    m, d = physics.model.ptr, physics.data.ptr
    mujoco.mj_resetData(m, d)
    physics.set_robot_pose(*start)
    mujoco.mj_forward(m, d)


def _raw_replay(physics, start, commands, nsub: int, sensors_last: bool = False,
                resets=frozenset()) -> float:
    """Seconds for raw mj_step over the wheel commands, nsub substeps each, from the
    start pose (set before the clock starts); after each step in `resets` the start
    again (timed).  sensors_last: the first nsub - 1 substeps without sensors."""
    import mujoco

    m, d = physics.model.ptr, physics.data.ptr
    _raw_reset(physics, start)
    flags = m.opt.disableflags
    quiet = flags | int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
    ctrl = d.ctrl
    t0 = time.perf_counter()
    for i, c in enumerate(commands):
        ctrl[:] = c
        if sensors_last:
            m.opt.disableflags = quiet
            mujoco.mj_step(m, d, nsub - 1)
            m.opt.disableflags = flags
            mujoco.mj_step(m, d, 1)
        else:
            mujoco.mj_step(m, d, nsub)
        if i in resets:
            _raw_reset(physics, start)
    return time.perf_counter() - t0


@contextlib.contextmanager
def _timers_on(env, spent: dict):
    """For the block, timers around the task's hooks and physics.step of this env (on
    the instances only; the methods are restored at the end), adding their seconds to
    spent["task"] and spent["physics"]."""
    task, physics = env.task, env.physics
    names = ("before_step", "after_step", "get_reward", "get_observation", "get_termination")

    def timed(fn, part):
        def wrapper(*args):
            t0 = time.perf_counter()
            out = fn(*args)
            spent[part] += time.perf_counter() - t0
            return out
        return wrapper

    originals = {n: getattr(task, n) for n in names}
    try:
        for n in names:
            setattr(task, n, timed(originals[n], "task"))
        physics.step = timed(physics.step, "physics")  # an instance attribute
        yield
    finally:
        for n in names:
            setattr(task, n, originals[n])
        physics.__dict__.pop("step", None)  # the class's method again


def _env_result(scenario: str, physics, nsub: int, steps: int, ended: int, t: dict) -> dict:
    """bench_env's result from the per-repeat timings `t` (medians)."""
    med = {k: statistics.median(v) for k, v in t.items()}
    raw, raw1, envs = med["raw"] / steps, med["raw1"] / steps, med["env"] / steps
    td_s, td_raw_s = med["td"], med["td_raw"]
    inst, tsk, phys = med["inst"] / steps, med["task"] / steps, med["phys"] / steps
    rest = statistics.median(a - b - c for a, b, c in zip(t["inst"], t["task"], t["phys"])) \
        / steps
    return {
        "benchmark": "env",
        "scenario": scenario,
        "n_beams": int(physics._ix().n_beams),
        "substeps_per_control_step": nsub,
        "control_steps": steps,
        "episodes_ended": ended,
        "raw_physics_us_per_control_step": raw * 1e6,
        "env_step_us_per_control_step": envs * 1e6,
        "raw_steps_per_s": 1.0 / raw,
        "env_steps_per_s": 1.0 / envs,
        "ratio_env_over_raw": envs / raw,
        "target_ratio_env_over_raw": 1.25,
        "raw_sensors_last_us_per_control_step": raw1 * 1e6,
        "ratio_raw_sensors_last_over_raw": raw1 / raw,
        "ratio_env_over_raw_sensors_last": envs / raw1,
        "td_decision": {  # a TD agent training: env step, acting, learning, logging
            "decision_us": td_s * 1e6,
            "raw_sensors_last_us": td_raw_s * 1e6,
            "ratio_over_raw_sensors_last": td_s / td_raw_s,
            "target_ratio": 1.1,
            "note": "a fresh TD agent's training episodes (run_episode with its "
                    "recorder, learning, end_episode; no greedy evaluations, no run "
                    "directory) against raw mj_step replaying the same wheel commands "
                    "on the same model with the sensors computed only at the last "
                    "substep of each decision",
        },
        "task_code_us_per_step": tsk * 1e6,
        "task_code_share_of_env_step": tsk / inst,
        "task_code_over_raw_physics": tsk / raw,
        "instrumented": {  # one run with timers around physics.step and the task hooks
            "env_step_us_per_step": inst * 1e6,
            "physics_step_us": phys * 1e6,
            "task_code_us": tsk * 1e6,
            "dm_control_and_timers_us": rest * 1e6,
            "physics_share": phys / inst,
            "task_code_share": tsk / inst,
            "dm_control_and_timers_share": rest / inst,
        },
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


def bench_render(scenario: str = "paper_fig7", frames: int = 200,
                 sizes=((320, 240), (640, 480)), repeats: int = 3) -> dict:
    """Episode replay speed: frames per second for render only and for render + H.264
    encode (the `qoselm-mj render` path: stored states set, mj_forward, overlays drawn,
    text line, frames streamed to ffmpeg), at each size, in one run.

    The episode is simulated once here (a steer-to-goal controller, `frames` - 1 control
    steps), then replayed; repeats are interleaved (render, render + encode, ...) and
    medians reported.  Multisampling is the video default (media.frame.VIDEO_SAMPLES).
    """
    import os
    import tempfile

    from ..media.frame import VIDEO_SAMPLES
    from ..media.replay import RunRenderer
    from ..media.video import write_video
    from ..world.scenario import load_scenario

    sc = load_scenario(scenario)
    cfg = {"scenario": scenario, "env": {"n_beams": 16, "fov": 360.0, "cutoff": 4.0,
                                         "control_timestep": 0.1}}
    ep = _steer_episode(sc, frames - 1)
    out = {"benchmark": "render", "scenario": scenario, "frames": frames,
           "msaa_samples": VIDEO_SAMPLES, "overlays": "shortest path, trail, start, goal, text",
           "load_average_1min": os.getloadavg()[0], "cpus": os.cpu_count()}
    with tempfile.TemporaryDirectory() as tmp:
        for w, h in sizes:
            with RunRenderer(None, (w, h), cfg=cfg, scenario=sc) as rr:
                cpu = []

                def render_only():
                    c0, t0 = time.process_time(), time.perf_counter()
                    n = sum(1 for _ in rr.frames(ep))
                    cpu.append((time.process_time() - c0) / n)
                    return n / (time.perf_counter() - t0)

                def render_encode():
                    t0 = time.perf_counter()
                    n = write_video(os.path.join(tmp, "b.mp4"), rr.frames(ep), 10.0)
                    return n / (time.perf_counter() - t0)

                render_only()  # warm-up (GL context, shader compilation)
                cpu.clear()
                ro, re = [], []
                for _ in range(repeats):
                    ro.append(render_only())
                    re.append(render_encode())
                pre = list(rr.frames(ep))
                t0 = time.perf_counter()
                write_video(os.path.join(tmp, "e.mp4"), pre, 10.0)
                enc = len(pre) / (time.perf_counter() - t0)
            key = f"{w}x{h}"
            out[key] = {
                "render_fps": statistics.median(ro),
                # CPU time of this process (all llvmpipe threads) per frame: less
                # sensitive than fps to other jobs sharing the machine
                "render_cpu_ms_per_frame": 1e3 * statistics.median(cpu),
                "render_encode_fps": statistics.median(re),
                "encode_only_fps": enc,
                "end_to_end_over_render_only": statistics.median(re) / statistics.median(ro),
            }
    out["target_end_to_end_fps_640x480"] = 50.0
    big = out.get("640x480")
    if big:
        out["meets_target"] = big["render_encode_fps"] >= 50.0
    return out


def _steer_episode(sc, steps: int):
    """An episode simulated with raw MuJoCo: drive toward the goal, turning away from
    nothing (it may brush obstacles); returns the Rollout of its states."""
    import math

    import mujoco
    from dm_control.mujoco.wrapper import core as mjcore

    from ..training.rollout import Rollout
    from ..world.task import Physics, build_model

    physics = Physics.from_model(mjcore.MjModel(build_model(sc)))  # for its robot_pose
    m, d = physics.model.ptr, physics.data.ptr
    mujoco.mj_forward(m, d)
    nsub = int(round(0.1 / m.opt.timestep))
    gx, gy = sc.goal

    def pose():
        return tuple(physics.robot_pose())

    poses, qpos, qvel = [pose()], [d.qpos.copy()], [d.qvel.copy()]
    for k in range(steps):
        x, y, yaw = poses[-1]
        err = math.atan2(gy - y, gx - x) - yaw + 0.6 * math.sin(k / 15)
        err = math.atan2(math.sin(err), math.cos(err))
        turn = max(-1.0, min(1.0, 2.0 * err))
        d.ctrl[:2] = [10.0 * (1 - turn), 10.0 * (1 + turn)]
        mujoco.mj_step(m, d, nsub)
        poses.append(pose())
        qpos.append(d.qpos.copy())
        qvel.append(d.qvel.copy())
    return Rollout(number=1, kind="train", pose=np.array(poses), qpos=np.array(qpos),
                   qvel=np.array(qvel), reward=np.zeros(steps), outcome="timeout")


def bench_env_substeps(scenario: str = "paper_pso14", steps: int = 2000, repeats: int = 5,
                       progress: bool = False) -> dict:
    """bench_env at the default control step and at 10 physics substeps (0.05 s)."""
    from ..world.task import DEFAULT_CONTROL_TIMESTEP

    out = {"default": bench_env(scenario, steps, repeats, progress=progress)}
    if abs(DEFAULT_CONTROL_TIMESTEP - 0.05) > 1e-12:
        out["10_substeps"] = bench_env(scenario, steps, repeats, control_timestep=0.05,
                                       progress=progress)
    return out


def _train_vs_raw(algo: str, scenario: str, steps: int, seed: int,
                  control_timestep: float | None = None, sensors_last: bool = False):
    """Two timers on the same model: `train()` runs a fresh `algo` agent (the same seed:
    every repeat is the same work) for `steps` training decisions, episode by episode with
    run_episode's recorder and the end-of-episode work, and returns seconds per decision;
    `replay()` replays the wheel commands of the last train() with raw mj_step (the first
    nsub - 1 substeps of each decision without sensors if sensors_last) and returns seconds
    per decision."""
    from ..config import resolve
    from ..training.build import build_agent, make_env
    from ..training.rollout import run_episode

    sets = None if control_timestep is None else [f"env.control_timestep={control_timestep}"]
    cfg = resolve(algo, None, sets, scenario=scenario, seed=seed)
    env = make_env(cfg)
    physics = env.physics
    nsub = int(round(env.control_timestep() / physics.model.ptr.opt.timestep))
    episodes = []  # wheel commands of each training episode, for the raw replay

    def train():
        agent = build_agent(cfg)
        n, t = 0, 0.0
        episodes.clear()
        while n < steps:
            t0 = time.perf_counter()
            ro = run_episode(env, agent, learn=True, greedy=False)
            agent.end_episode()
            t += time.perf_counter() - t0
            n += ro.steps
            episodes.append([agent.actions.command(a) for a in ro.action])
        return t / n

    def replay():
        start = env.task.scenario.start
        t = sum(_raw_replay(physics, start, cmds, nsub, sensors_last) for cmds in episodes)
        return t / sum(len(cmds) for cmds in episodes)

    train.nsub = nsub
    return train, replay


def bench_learn(steps: int = 3000, repeats: int = 3, seed: int = 0, kernel_repeats: int = 2000,
                pso_episodes: int = 10, pso_particles: int = 80) -> dict:
    """(a) OS-ELM one-sample update + predict vs an in-place rank-1 BLAS update;
    (b) full Q-OSELM training throughput vs raw physics for the same substeps;
    (c) a PSO-ELM training episode against a Q-OSELM one on the same steps, and the swarm
    search time (bench_psoelm_episode)."""
    from .bench_kernels import oselm_kernel_benchmark

    with one_blas_thread():
        kernels = oselm_kernel_benchmark(hidden_sizes=(64, 128, 256), repeats=kernel_repeats)

        # (b) training steps (env + agent, learning) against raw mj_step on the same model:
        # the same wheel commands replayed (the timers of bench env's TD decision).
        run_train, run_raw = _train_vs_raw("q-oselm", "paper_fig7", steps, seed)
        nsub = run_train.nsub

        tr, rw = [], []
        for _ in range(repeats):
            tr.append(run_train())
            rw.append(run_raw())  # replays the episodes just trained
        train_s, raw_s = statistics.median(tr), statistics.median(rw)

        # (c) PSO-ELM against Q-OSELM on the same training steps, and the swarm search.
        pso = bench_psoelm_episode(episodes=pso_episodes, particles=pso_particles,
                                   repeats=repeats, seed=seed)
        # (d) the new learner beyond the paper against Q-OSELM on the same steps.
        loo = bench_loo_episode(episodes=pso_episodes, repeats=repeats, seed=seed)
        ens = bench_ensemble_episode(episodes=pso_episodes, repeats=repeats, seed=seed)
    return {
        "benchmark": "learn",
        "oselm_kernels": kernels,
        "training": {
            "substeps_per_control_step": nsub,
            "train_us_per_control_step": train_s * 1e6,
            "raw_physics_us_per_control_step": raw_s * 1e6,
            "train_steps_per_s": 1 / train_s,
            "raw_steps_per_s": 1 / raw_s,
            "ratio_train_over_raw_throughput": raw_s / train_s,
            "target_ratio": 0.85,
            "note": "a fresh agent's first training episodes (environment, agent choice and "
                    "per-step update, the end-of-episode refit) against raw mj_step "
                    "replaying the same wheel "
                    "commands episode by episode on the same model",
        },
        **pso,
        **loo,
        **ens,
    }


def _logged_qoselm_episodes(scenario: str, seed: int, episodes: int):
    """(env, Q-OSELM config, actions): the training episodes of a seeded Q-OSELM run on
    `scenario`, logged as their actions, for other learners to replay on the same steps."""
    from ..config import resolve
    from ..training.build import build_agent, make_env
    from ..training.rollout import run_episode

    qcfg = resolve("q-oselm", None, None, scenario=scenario, seed=seed)
    env = make_env(qcfg)
    rec = build_agent(qcfg)
    logged = []
    for _ in range(episodes):
        ro = run_episode(env, rec, learn=True, greedy=False)
        rec.end_episode()
        logged.append(list(ro.action))
    return env, qcfg, logged


def _replayed_beside_qoselm(algo: str, scenario: str, episodes: int, repeats: int,
                            seed: int):
    """A Q-OSELM run's logged training episodes replayed for a fresh Q-OSELM and a fresh
    `algo` agent, repeats interleaved: (the episodes, algo's config, the two median
    seconds of the whole replay)."""
    from ..config import resolve
    from ..training.build import build_agent

    env, qcfg, logged = _logged_qoselm_episodes(scenario, seed, episodes)
    cfg = resolve(algo, None, None, scenario=scenario, seed=seed)
    tq, ta = [], []
    for _ in range(repeats):
        tq.append(_replay(env, build_agent(qcfg), logged))
        ta.append(_replay(env, build_agent(cfg), logged))
    return logged, cfg, statistics.median(tq), statistics.median(ta)


def bench_loo_episode(scenario: str = "paper_pso14", episodes: int = 10, repeats: int = 3,
                      seed: int = 0) -> dict:
    """Q-OSELM-LOO training episodes (256 nodes, the PRESS choice of alpha before each
    refit) against Q-OSELM's on the same steps: the training episodes of a Q-OSELM run
    replayed for a fresh agent of each (as bench_psoelm_episode); repeats interleaved,
    medians."""
    logged, lcfg, q_s, l_s = _replayed_beside_qoselm("q-oselm-loo", scenario, episodes,
                                                     repeats, seed)
    return {
        "qoselm_loo_vs_qoselm": {
            "scenario": scenario, "episodes": episodes,
            "env_steps": sum(len(e) for e in logged),
            "n_hidden": lcfg["agent"]["n_hidden"], "alphas": lcfg["agent"]["loo_alphas"],
            "qoselm_episode_s": q_s / episodes, "qoselm_loo_episode_s": l_s / episodes,
            "note": "the same training episodes replayed for both agents (environment "
                    "steps, acting, learning, end-of-episode refit; for Q-OSELM-LOO also "
                    "the PRESS choice of the ridge term)",
        },
        "ratio_qoselm_loo_over_qoselm_episode": l_s / q_s,
        "target_ratio_qoselm_loo_over_qoselm_episode": 3.0,
    }


def bench_ensemble_episode(scenario: str = "paper_pso14", episodes: int = 10,
                           repeats: int = 3, seed: int = 0) -> dict:
    """Q-OSELM-Ensemble training episodes (its default members, each a Q-OSELM) against
    Q-OSELM's on the same steps (the replay of bench_loo_episode); medians."""
    logged, ecfg, q_s, e_s = _replayed_beside_qoselm("q-oselm-ensemble", scenario, episodes,
                                                     repeats, seed)
    return {
        "qoselm_ensemble_vs_qoselm": {
            "scenario": scenario, "episodes": episodes,
            "env_steps": sum(len(e) for e in logged),
            "n_members": ecfg["agent"]["n_members"], "n_hidden": ecfg["agent"]["n_hidden"],
            "qoselm_episode_s": q_s / episodes, "qoselm_ensemble_episode_s": e_s / episodes,
            "note": "the same training episodes replayed for both agents (environment "
                    "steps, acting, every member's learning and end-of-episode refit)",
        },
        "ratio_qoselm_ensemble_over_qoselm_episode": e_s / q_s,
        "target_ratio_qoselm_ensemble_over_qoselm_episode": 3.0,
    }


class _FromLog:
    """`agent` acting from a log of action indices: it still chooses (that work is timed)
    and learns as in training, but the logged action is taken while the log lasts."""

    def __init__(self, agent, actions):
        self.agent, self.actions, self._log = agent, agent.actions, iter(actions)

    def act(self, obs, greedy=False):
        chosen = self.agent.act(obs, greedy=greedy)
        return int(next(self._log, chosen))

    def learn(self, *transition):
        self.agent.learn(*transition)


def _replay(env, agent, episodes) -> float:
    """Train `agent` on exactly these episodes (lists of action indices) through the
    training loop (learners.play_episode): it acts, learns every step and ends every
    episode.  Returns the wall time."""
    from ..learn.envs import RobotDmEnv
    from ..learn.learners import play_episode

    adapter = RobotDmEnv(env)
    t0 = time.perf_counter()
    for acts in episodes:
        play_episode(adapter, _FromLog(agent, acts), learn=True, greedy=False)
        agent.end_episode()
    return time.perf_counter() - t0


def bench_psoelm_episode(scenario: str = "paper_pso14", episodes: int = 10, particles: int = 80,
                         repeats: int = 3, seed: int = 0) -> dict:
    """PSO-ELM training episodes (swarm search included) against Q-OSELM's on the same steps.

    The training episodes of a Q-OSELM run (`episodes` of them on `scenario`) are replayed
    for a fresh Q-OSELM agent and a fresh PSO-ELM agent (`particles` particles): both see
    exactly the same transitions, act, learn every step and end every episode (refit; for
    PSO-ELM also the swarm search).  Repeats are interleaved; medians.  Also the time of one
    swarm search on the replayed transitions (PSO-ELM default and the batch variant's refit).
    """
    from ..config import resolve
    from ..training.build import build_agent

    env, qcfg, logged = _logged_qoselm_episodes(scenario, seed, episodes)
    steps = sum(len(e) for e in logged)
    pcfg = resolve("pso-elm", None, [f"agent.n_particles={particles}"], scenario=scenario,
                   seed=seed)
    bcfg = resolve("pso-elm-batch", None, [f"agent.n_particles={particles}"], scenario=scenario,
                   seed=seed)
    tq, tp = [], []
    pa = None
    for _ in range(repeats):
        tq.append(_replay(env, build_agent(qcfg), logged))
        pa = build_agent(pcfg)
        tp.append(_replay(env, pa, logged))
    q_s, p_s = statistics.median(tq), statistics.median(tp)
    # One swarm search on the replayed transitions (the agent as it ended), and the batch
    # variant's refit (two searches on a held-out split) on the same transitions.
    searches = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        pa.search()
        searches.append(time.perf_counter() - t0)
    ba = build_agent(bcfg)
    ba.memory.set_state(pa.memory.get_state())
    ba.is_val[:ba.memory.n] = np.random.default_rng(seed).random(ba.memory.n) < 0.3
    t0 = time.perf_counter()
    ba.refit()
    batch_s = time.perf_counter() - t0
    return {
        "psoelm_vs_qoselm": {
            "scenario": scenario, "episodes": episodes, "env_steps": steps,
            "particles": particles, "pso_iterations": pcfg["agent"]["pso_iterations"],
            "qoselm_episode_s": q_s / episodes, "psoelm_episode_s": p_s / episodes,
            "note": "the same training episodes replayed for both agents (environment "
                    "steps, acting, learning, end-of-episode refit and, for PSO-ELM, the "
                    "swarm search)",
        },
        "ratio_psoelm_over_qoselm_episode": p_s / q_s,
        "target_ratio_psoelm_over_qoselm_episode": 3.0,
        "swarm_search": {
            "particles": particles, "transitions": int(pa.memory.n),
            "n_hidden": pcfg["agent"]["n_hidden"], "iterations": pcfg["agent"]["pso_iterations"],
            "seconds": statistics.median(searches), "target_seconds": 0.15,
            "batch_variant_refit_seconds": batch_s,
            "batch_variant": {k: bcfg["agent"][k] for k in ("n_hidden", "pso_rounds",
                                                              "pso_iterations")},
        },
    }


def _sweep_spec(i, out, episodes):
    return {"name": f"s{i}", "algo": "q-oselm", "scenario": "paper_fig7", "episodes": episodes,
            "seed": i, "sets": [], "path": str(out / f"s{i}")}


def bench_sweep(runs: int = 20, episodes: int = 8, engine: str = "local",
                address: str | None = None, repeats: int = 2) -> dict:
    """The same `runs` short training runs on 1 process and on 2: speed-up (target >= 1.8).

    engine="ray" adds the same runs on Ray (a local Ray with 2 CPUs, or the cluster at
    `address`): its start-up and shut-down, the first sweep (the workers import the
    package), then `repeats` sweeps alternating with the 2-process ones (medians), as
    ratios of Ray's wall time over the 2 processes'.
    """
    import shutil
    import tempfile
    from pathlib import Path

    from .executor import session
    from .runs import run_many

    def sweep(jobs, eng="local"):
        d = Path(tempfile.mkdtemp(prefix="qoselm_sweep_"))
        try:
            t0 = time.perf_counter()
            run_many([_sweep_spec(i, d, episodes) for i in range(runs)], jobs, progress=False,
                     engine=eng, address=address if eng == "ray" else None)
            return time.perf_counter() - t0
        finally:
            shutil.rmtree(d, ignore_errors=True)

    one = sweep(1)
    if engine != "ray":
        two = sweep(2)
        return {"benchmark": "sweep", "runs": runs, "episodes_per_run": episodes,
                "wall_s_1_process": one, "wall_s_2_processes": two, "speedup": one / two,
                "target_speedup": 1.8}
    local2, warm = [], []
    t0 = time.perf_counter()
    with session("ray", 2, address) as ex:
        ex.start()
        up = time.perf_counter() - t0
        cold = sweep(2, "ray")
        for _ in range(max(1, repeats)):  # alternate: the shared machine's load drifts
            local2.append(sweep(2))
            warm.append(sweep(2, "ray"))
        t1 = time.perf_counter()
    down = time.perf_counter() - t1
    two, ray_warm = statistics.median(local2), statistics.median(warm)
    return {
        "benchmark": "sweep", "runs": runs, "episodes_per_run": episodes,
        "wall_s_1_process": one, "wall_s_2_processes": two, "speedup": one / two,
        "target_speedup": 1.8,
        "ray_cluster": address or "a local Ray started here", "ray_cpus": ex.cpus,
        "ray_startup_s": up, "ray_shutdown_s": down,
        "wall_s_ray_first_sweep": cold, "wall_s_ray_warm": ray_warm,
        "wall_s_ray_with_startup": up + cold + down,
        "ratio_ray_warm_over_2_processes": ray_warm / two,
        "ratio_ray_first_sweep_over_2_processes": cold / two,
        "ratio_ray_with_startup_over_2_processes": (up + cold + down) / two,
        "wall_s_2_processes_each": local2, "wall_s_ray_warm_each": warm,
    }


def bench_trust(episodes: int = 3, time_limit: float = 8.0, algo: str = "q-oselm") -> dict:
    """What issue 21's checks cost a normal run, beside the run's own time: a real training
    run of `episodes` episodes, then a --resume of one more, with each new check wrapped
    to count its calls and their time (lstat of a run's folders, the zip-directory scan of
    every .npz read, the generator-state checks, the agent state's counter/finite checks,
    the run's records: sha256 of every file written and read, manifest.json's reads and
    writes).
    (The .npy headers were read before issue 21 too; the zip directory scan is new.)
    """
    import shutil
    import tempfile
    from pathlib import Path

    from .. import statefile
    from ..config import resolve
    from ..learn.agents import base
    from ..training import run_layout, run_records
    from ..training.train import train

    spent: dict = {}

    def wrap(owner, name, label):
        fn = getattr(owner, name)

        def timed(*a, **k):
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                c = spent.setdefault(label, [0, 0.0])
                c[0] += 1
                c[1] += time.perf_counter() - t0
        setattr(owner, name, timed)
        return owner, name, fn

    saved = [wrap(run_layout.RunLayout, "check_folders", "lstat of episodes/, arenas/"),
             wrap(statefile, "check_generator_state", "generator-state checks"),
             wrap(base, "_not_finite", "agent arrays finite"),
             # the run's records (manifest.json): digests of what is written and read,
             # the records' own reads and writes
             wrap(run_records, "_sha", "sha256 of bytes written or read"),
             wrap(run_records.Records, "digest_on_disk", "sha256 of files on disk"),
             wrap(run_records.Records, "read", "manifest.json reads"),
             wrap(run_records.Records, "write", "manifest.json writes")]
    d = Path(tempfile.mkdtemp(prefix="qoselm_trust_"))
    try:
        # the zip-directory scan is the head of statefile._members: time _members whole
        saved.append(wrap(statefile, "_members", "zip directory and .npy headers"))
        cfg = resolve(algo, None, [f"env.time_limit={time_limit}"], scenario="paper_fig7",
                      episodes=episodes, seed=0)
        t0 = time.perf_counter()
        train(cfg, d / "run", quiet=True)
        cfg2 = dict(cfg, episodes=episodes + 1)
        train(cfg2, d / "run", resume=True, quiet=True)
        wall = time.perf_counter() - t0
    finally:
        for owner, name, fn in saved:
            setattr(owner, name, fn)
        shutil.rmtree(d, ignore_errors=True)
    checks = {k: {"calls": n, "total_ms": 1e3 * t, "per_call_us": 1e6 * t / max(n, 1)}
              for k, (n, t) in spent.items()}
    total = sum(t for _, t in spent.values())
    records = sum(t for k, (_, t) in spent.items() if k in RECORDS_CHECKS)
    return {"benchmark": "trust", "algo": algo, "episodes": episodes + 1,
            "run_wall_s": wall, "checks": checks, "checks_total_ms": 1e3 * total,
            "checks_fraction_of_run": total / wall,
            "records_total_ms": 1e3 * records, "records_fraction_of_run": records / wall}


# bench_trust's timers of the run's records (manifest.json), summed as records_total_ms
RECORDS_CHECKS = ("sha256 of bytes written or read", "sha256 of files on disk",
                  "manifest.json reads", "manifest.json writes")


def bench_all() -> dict:
    """env, learn, render and sweep scaling, in one JSON."""
    return {"env": bench_env_substeps(), "learn": bench_learn(), "render": bench_render(),
            "sweep": bench_sweep()}
