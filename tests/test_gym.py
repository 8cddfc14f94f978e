"""The Gymnasium face of the task: API conformance, episode ends, same task as dm_control."""

import math
import subprocess
import sys
import warnings

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium", reason="needs gymnasium (the 'dev' extra)")

import qoselm_mj  # noqa: E402
from qoselm_mj.world.actions import ActionSet  # noqa: E402
from qoselm_mj.world.gym import ENV_ID, QoselmEnv, flatten_observation, register  # noqa: E402
from qoselm_mj.world.scenario import load_scenario, scenario_xml  # noqa: E402


def _scenario(tmp_path, name, obstacles=(), start=(1.0, 5.0, 0.0), goal=(9.0, 5.0)):
    p = tmp_path / f"{name}.xml"
    p.write_text(scenario_xml(name, (0, 0, 10, 10), obstacles, start, goal, 0.3))
    return load_scenario(p)


def _run(env, policy, max_steps=2000):
    obs, info = env.reset()
    out = [(obs, None, False, False, info)]
    for _ in range(max_steps):
        step = env.step(policy(obs))
        out.append(step)
        obs = step[0]
        if step[2] or step[3]:
            break
    return out


def _toward_goal(obs):
    """Steer by the goal bearing: arc toward it, else straight (arc3 indices)."""
    s = obs[-2]
    return 1 if s > 0.1 else 2 if s < -0.1 else 0


def test_check_env_passes_without_warnings():
    from gymnasium.utils.env_checker import check_env

    env = QoselmEnv("paper_fig7", time_limit=5.0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    assert not [w for w in caught if "gymnasium" in str(w.filename) or "WARN" in str(w.message)]


def test_spaces_and_layout():
    env = QoselmEnv("paper_fig7", n_beams=12)
    assert isinstance(env.action_space, gymnasium.spaces.Discrete)
    assert env.action_space.n == len(ActionSet("arc3")) == 3
    assert QoselmEnv("paper_fig7", actions="arc5").action_space.n == 5
    box = env.observation_space
    assert box.shape == (15,) and box.dtype == np.float32
    assert np.all(box.low[:12] == 0) and np.all(box.high[:12] == 1)
    assert box.low[12:].tolist() == [0, -1, -1] and box.high[13:].tolist() == [1, 1]
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and box.contains(obs)
    assert info["outcome"] is None and info["path_length"] == 0.0 and not info["is_success"]
    # The start of paper_fig7: (1, 1) facing 45 degrees, goal at (9, 9): straight ahead.
    assert obs[12] == pytest.approx(8 * math.sqrt(2), rel=1e-6)
    assert obs[13] == pytest.approx(0.0, abs=1e-6) and obs[14] == pytest.approx(1.0)
    assert info["pose"] == pytest.approx([1.0, 1.0, math.pi / 4])


def test_same_task_as_dm_control():
    """Same observations (flattened), rewards and discounts as the dm_control env driven
    with ActionSet.command of the same actions."""
    opts = dict(time_limit=8.0, n_beams=16)
    genv = QoselmEnv("paper_fig7", **opts)
    denv = qoselm_mj.load("paper_fig7", time_limit=8.0, n_beams=16)
    acts = ActionSet("arc3")
    rng = np.random.default_rng(3)
    for _ in range(2):
        obs, _ = genv.reset()
        ts = denv.reset()
        assert np.array_equal(obs, flatten_observation(ts.observation))
        assert np.array_equal(obs, np.concatenate([ts.observation["ranges"],
                                                   ts.observation["goal"]]).astype(np.float32))
        while True:
            a = int(rng.integers(3))
            obs, r, term, trunc, info = genv.step(a)
            ts = denv.step(acts.command(a))
            assert np.array_equal(obs, flatten_observation(ts.observation))
            assert r == ts.reward and info["discount"] == ts.discount
            assert info["pose"] == pytest.approx(denv.physics.robot_pose(), abs=0)
            if ts.last():
                assert term == (ts.discount == 0.0) and trunc == (ts.discount == 1.0)
                assert info["outcome"] == (denv.task.outcome or "timeout")
                break
            assert not (term or trunc)


def test_collision_is_terminated(tmp_path):
    sc = _scenario(tmp_path, "wall_ahead", [("block", (3.0, 5.0), (0.5, 2.0), 0.0)])
    steps = _run(QoselmEnv(sc), lambda obs: 0)
    _, reward, term, trunc, info = steps[-1]
    assert term and not trunc
    assert info["outcome"] == "collision" and not info["is_success"] and info["discount"] == 0.0
    assert reward == pytest.approx(-1.0 + 0.5)


def test_success_is_terminated_and_path_length_is_driven_length(tmp_path):
    sc = _scenario(tmp_path, "open", start=(2.0, 2.0, 0.0), goal=(7.0, 6.0))
    steps = _run(QoselmEnv(sc), _toward_goal)
    _, _, term, trunc, info = steps[-1]
    assert term and not trunc
    assert info["outcome"] == "success" and info["is_success"]
    poses = np.array([s[4]["pose"] for s in steps])
    assert info["path_length"] == pytest.approx(np.hypot(*np.diff(poses[:, :2], axis=0).T).sum())
    assert info["steps"] == len(steps) - 1
    straight = math.hypot(5.0, 4.0) - 0.3
    assert straight < info["path_length"] < 1.2 * straight


def test_time_limit_is_truncated():
    env = QoselmEnv("paper_fig7", time_limit=1.0)
    steps = _run(env, lambda obs: 0)
    _, _, term, trunc, info = steps[-1]
    n = round(1.0 / env.dm_env.control_timestep())
    assert trunc and not term and len(steps) - 1 == n
    assert info["outcome"] == "timeout" and info["discount"] == 1.0
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.reset()
    env.step(0)  # fine again after a reset


def test_reset_seed_reseeds_start_noise():
    env = QoselmEnv("paper_fig7", start_noise=0.1, heading_noise=10.0)
    a, _ = env.reset(seed=5)
    b, _ = env.reset(seed=5)
    c, _ = env.reset(seed=6)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    pose = env.reset(seed=5)[1]["pose"]
    assert abs(pose[0] - 1.0) <= 0.1 and abs(pose[2] - math.pi / 4) <= math.radians(10) + 1e-9


def test_bad_options():
    with pytest.raises(TypeError, match="unknown env option"):
        QoselmEnv("paper_fig7", time_limt=3.0)
    with pytest.raises(ValueError, match="action set"):
        QoselmEnv("paper_fig7", actions="arc9")
    env = QoselmEnv("paper_fig7")
    env.reset()
    with pytest.raises(ValueError, match="Discrete"):
        env.step(3)


def test_registered_id_with_gymnasium_make():
    register()
    register()  # idempotent
    assert ENV_ID in gymnasium.registry
    env = gymnasium.make(ENV_ID, scenario="paper_pso10", time_limit=0.5, n_beams=8)
    assert env.spec.id == ENV_ID
    assert env.observation_space.shape == (11,)
    env.reset(seed=1)
    n = 0
    while True:
        n += 1
        _, _, term, trunc, info = env.step(env.action_space.sample())
        if term or trunc:
            break
    assert n <= 5 and (trunc or info["outcome"] == "collision")
    assert env.unwrapped.scenario.name == "paper_pso10"
    env.close()


def test_core_package_does_not_import_gymnasium_or_torch():
    code = ("import sys, qoselm_mj, qoselm_mj.world.task, qoselm_mj.training.train, qoselm_mj.experiments.dqn; "
            "env = qoselm_mj.load('paper_fig7'); env.reset(); "
            "bad = [m for m in ('gymnasium', 'torch', 'stable_baselines3') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_env_options_mean_what_train_make_env_makes():
    """The [env] options give the same environment as the training loop's make_env."""
    from qoselm_mj.config import resolve
    from qoselm_mj.training.build import make_env

    cfg = resolve("q-oselm", sets=["env.time_limit=6.0", "env.n_beams=10",
                                   "env.start_noise=0.2", "env.heading_noise=20.0"])
    denv = make_env(cfg)
    genv = QoselmEnv(cfg["scenario"], **cfg["env"])
    acts = ActionSet("arc3")
    for k in range(2):
        # make_env seeds the task with the run's seed: seed the first reset the same way.
        obs, _ = genv.reset(seed=cfg["seed"] if k == 0 else None)
        ts = denv.reset()
        assert np.array_equal(obs, flatten_observation(ts.observation))
        for i in range(60):
            obs, r, term, trunc, _ = genv.step(i % 3)
            ts = denv.step(acts.command(i % 3))
            assert np.array_equal(obs, flatten_observation(ts.observation)) and r == ts.reward
            if term or trunc:
                assert ts.last()
                break


def test_make_without_importing_the_package_first():
    """Gymnasium >= 1.0: the "module:id" form imports the module that registers the id;
    the spec carries max_episode_steps (the default time limit in control steps)."""
    code = ("import sys, gymnasium; assert 'qoselm_mj' not in sys.modules; "
            "env = gymnasium.make('qoselm_mj.gym:QoselmMJ-v0', scenario='paper_pso10', "
            "time_limit=5.0); env.reset(seed=0); s = gymnasium.spec('QoselmMJ-v0'); "
            "print(s.max_episode_steps, env.spec.max_episode_steps, "
            "env.unwrapped.scenario.name, s.entry_point)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["240", "240", "paper_pso10", "qoselm_mj.gym:QoselmEnv"]


def test_plugin_entry_point_registers_with_the_spec():
    """The gymnasium.envs entry point (Gymnasium 0.26-0.29 load it on import; 1.0 dropped
    plugins) names a light function: calling it as those versions do registers the id
    with max_episode_steps, without importing MuJoCo or the env module."""
    from importlib import metadata

    eps = [e for e in metadata.entry_points(group="gymnasium.envs")
           if e.value.startswith("qoselm_mj")]
    assert [(e.name, e.value) for e in eps] == [("__root__", "qoselm_mj.world.registration:register")]
    code = ("import sys, gymnasium; from importlib import metadata; "
            "ep = [e for e in metadata.entry_points(group='gymnasium.envs') "
            "if e.value.startswith('qoselm_mj')][0]; ep.load()(); "
            "heavy = [m for m in ('mujoco', 'dm_control', 'qoselm_mj.world.gym') if m in sys.modules]; "
            "s = gymnasium.spec('QoselmMJ-v0'); print(s.max_episode_steps, s.kwargs, heavy)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "240 {'scenario': 'paper_fig7'} []"

