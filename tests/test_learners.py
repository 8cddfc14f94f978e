"""The learner API (qoselm_mj.learn.learners): SB3's shape on a Gymnasium env and on the robot
task, save/load, and the CLI's train running the same loop.  Short runs only: CartPole's
learning goal is a benchmark (qoselm-mj bench cartpole), not a test."""

import subprocess
import sys

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium", reason="needs gymnasium (the 'dev' extra)")

import qoselm_mj  # noqa: E402
from qoselm_mj import PSOELM, QOSELM, QOSELMLOO, QOSELMEnsemble, TabularTD  # noqa: E402
from qoselm_mj.config import ConfigError, defaults, resolve  # noqa: E402
from qoselm_mj.learn.agents.features import BoxDiscretizer, BoxScaler  # noqa: E402
from qoselm_mj.learn.learners import BOX_SETTINGS, LearnerError  # noqa: E402
from qoselm_mj.statefile import equal, load, save  # noqa: E402
from qoselm_mj.training.train import train  # noqa: E402
from qoselm_mj.world.actions import ActionSet  # noqa: E402


def _cartpole():
    return gymnasium.make("CartPole-v1")


def _observations(n=8, seed=0):
    env = _cartpole()
    obs, _ = env.reset(seed=seed)
    out = []
    for i in range(n):
        out.append(obs)
        obs, _, te, tr, _ = env.step(i % 2)
        if te or tr:
            obs, _ = env.reset()
    return np.array(out)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A QOSELM trained briefly on CartPole, and its saved file."""
    model = QOSELM(_cartpole(), seed=0)
    assert model.learn(total_timesteps=600) is model
    path = model.save(tmp_path_factory.mktemp("learner") / "cartpole_qoselm")
    return model, path


def test_learn_counts_steps_and_predict_has_sb3_shapes(trained):
    model, _ = trained
    assert model.num_timesteps == 600  # the budget's last episode is cut there
    assert len(model.ep_info_buffer) == min(model.agent.episode, 100)
    assert sum(e["l"] for e in model.ep_info_buffer) == 600
    obs = _observations()
    action, state = model.predict(obs[0])
    assert state is None and np.ndim(action) == 0 and int(action) in (0, 1)
    assert model.predict(obs[0], deterministic=True)[0] == action  # deterministic
    before = model.agent.get_state(), model.scaler.get_state()
    batch, _ = model.predict(obs)
    assert batch.shape == (len(obs),) and batch.dtype.kind == "i"
    assert list(batch) == [int(model.predict(o)[0]) for o in obs]
    assert model.q_values(obs).shape == (len(obs), 2)
    # predicting learns nothing: agent and input statistics as they were
    assert equal(before[0], model.agent.get_state()) and equal(before[1], model.scaler.get_state())
    with pytest.raises(LearnerError, match=r"shape \(4,\)"):
        model.predict(np.zeros(3))


def test_learn_episodes_callback_and_progress(capsys):
    seen = []
    model = QOSELM(_cartpole(), seed=3, n_hidden=16)
    model.learn(episodes=3, callback=lambda m, info: seen.append(info), progress_bar=True)
    assert [i.episode for i in seen] == [1, 2, 3]
    assert seen[-1].num_timesteps == model.num_timesteps == sum(i.train.steps for i in seen)
    assert all(i.train.terminated or i.train.truncated for i in seen)
    assert seen[0].greedy is None  # no greedy evaluation episodes on a generic env by default
    assert "QOSELM" in capsys.readouterr().err
    stopped = []
    QOSELM(_cartpole(), seed=3).learn(episodes=5, callback=lambda m, i: stopped.append(1) or False)
    assert len(stopped) == 1
    with pytest.raises(ValueError, match="total_timesteps or episodes"):
        model.learn()
    with pytest.raises(ValueError, match="positive integer"):
        model.learn(total_timesteps=0)


def test_same_seed_same_learner():
    a = QOSELM(_cartpole(), seed=5).learn(total_timesteps=300)
    b = QOSELM(_cartpole(), seed=5).learn(total_timesteps=300)
    c = QOSELM(_cartpole(), seed=6).learn(total_timesteps=300)
    assert equal(a.agent.get_state(), b.agent.get_state())
    assert not equal(a.agent.get_state(), c.agent.get_state())


def test_save_load_round_trip_predicts_identically(trained, tmp_path):
    model, path = trained
    assert path.suffix == ".npz" and path.is_file()
    obs = _observations(16)
    for loaded in (QOSELM.load(path), QOSELM.load(str(path)[:-4], env=_cartpole())):
        assert np.array_equal(loaded.predict(obs)[0], model.predict(obs)[0])
        assert np.array_equal(loaded.q_values(obs), model.q_values(obs))
        assert equal(loaded.agent.get_state(), model.agent.get_state())
        assert equal(loaded.scaler.get_state(), model.scaler.get_state())
        assert loaded.hyper == model.hyper and loaded.num_timesteps == 600
    # without an environment it predicts but cannot learn; with one it goes on learning
    with pytest.raises(LearnerError, match="no environment"):
        QOSELM.load(path).learn(episodes=1)
    again = QOSELM.load(path, env=_cartpole(), epsilon_end=0.05).learn(episodes=1)
    assert again.num_timesteps > 600 and again.hyper["epsilon_end"] == 0.05


def test_load_refuses_mismatched_files_with_one_line(trained, tmp_path):
    model, path = trained
    cases = []
    td = TabularTD(_cartpole(), seed=0).learn(total_timesteps=50).save(tmp_path / "td")
    cases.append((lambda: QOSELM.load(td), "holds a 'td' learner"))
    cases.append((lambda: QOSELM.load(path, env=gymnasium.make("MountainCar-v0")),
                  r"learned on Box observations of shape \(4,\) and 2 actions; this "
                  r"environment has Box observations of shape \(2,\) and 3 actions"))
    cases.append((lambda: QOSELM.load(path, n_hidden=32),
                  "saved with n_hidden = 64; n_hidden = 32 does not fit"))
    tree = load(path)
    tree["hyper"]["n_hidden"] = 32  # settings and learned arrays that disagree
    save(tmp_path / "tampered.npz", tree)
    cases.append((lambda: QOSELM.load(tmp_path / "tampered.npz"),
                  "its learned state does not fit its settings"))
    tree = load(path)
    tree["hyper"]["gamma"] = 7.0
    save(tmp_path / "badvalue.npz", tree)
    cases.append((lambda: QOSELM.load(tmp_path / "badvalue.npz"), "gamma must be in"))
    (tmp_path / "notes.npz").write_text("not a state file")
    cases.append((lambda: QOSELM.load(tmp_path / "notes.npz"), "not a state file"))
    save(tmp_path / "other.npz", {"something": np.zeros(3)})
    cases.append((lambda: QOSELM.load(tmp_path / "other.npz"), "not a saved learner"))
    cases.append((lambda: QOSELM.load(tmp_path / "missing.npz"), "not a regular file"))
    for call, message in cases:
        with pytest.raises(LearnerError, match=message) as e:
            call()
        assert "\n" not in str(e.value)


def test_hyper_parameters_are_the_config_keys():
    env = _cartpole()
    with pytest.raises(ConfigError, match="unknown key agent.n_hiden"):
        QOSELM(env, n_hiden=64)
    with pytest.raises(ConfigError, match=r"agent.gamma must be in \(0, 1\)"):
        QOSELM(env, gamma=1.5)
    with pytest.raises(ConfigError, match="expected an integer"):
        QOSELM(env, n_hidden="many")
    with pytest.raises(ConfigError, match="robot task only"):
        QOSELM(env, features="raw")
    m = QOSELM(env, n_hidden=16, kappa=0.5)
    assert m.hyper["n_hidden"] == 16 and m.hyper["kappa"] == 0.5
    assert m.hyper["weight_scale"] == 6.0 and m.hyper["gamma"] == 0.99  # generic-env defaults
    d = QOSELM(env).hyper
    assert (d["n_hidden"], d["epsilon_end"], d["return_floor"]) == (64, 0.0, "none")
    r3 = QOSELM(env, **BOX_SETTINGS["issue17-round3"]).hyper  # a named setting beside them
    assert (r3["n_hidden"], r3["epsilon_end"], r3["return_floor"]) == (128, 0.05, "auto")
    assert r3["weight_scale"] == 6.0 and r3["trace_lambda"] == 0.8  # the rest: the defaults
    r3g = QOSELM(env, **BOX_SETTINGS["issue17-round3-gamma"]).hyper
    assert r3g == {**r3, "gamma": 0.995}
    with pytest.raises(LearnerError, match="Discrete actions"):
        QOSELM(gymnasium.make("Pendulum-v1"))
    with pytest.raises(LearnerError, match="Box observation"):
        QOSELM(gymnasium.make("FrozenLake-v1"))


def test_inputs_scaled_from_bounds_or_running_statistics():
    s = BoxScaler([-2.0, -np.inf, -3.4e38], [2.0, np.inf, 3.4e38])
    assert list(s.bounded) == [True, False, False]
    assert s([2.0, 0.0, 0.0])[0] == 1.0 and s([-2.0, 0.0, 0.0])[0] == -1.0
    assert s([0.0, 0.0, 0.0])[0] == 0.0 and s([9.0, 0.0, 0.0])[0] == 1.0  # clipped
    rng = np.random.default_rng(0)
    X = rng.normal([0.0, 3.0, -1.0], [1.0, 2.0, 0.5], (4000, 3))
    for x in X:
        s.observe(x)
    assert s([0.0, 3.0, -1.0])[1] == pytest.approx(3 / 5)  # x / 5 until the first refresh
    s.refresh()
    assert np.allclose(s.mean, X[:, 1:].mean(0)) and np.allclose(np.sqrt(s.m2 / s.count),
                                                                 X[:, 1:].std(0))
    z = s([0.0, X[:, 1].mean() + X[:, 1].std(), -1.0])
    assert z[1] == pytest.approx(1 / 5) and abs(z[2]) < 0.02  # +-5 std span [-1, 1]
    d = BoxDiscretizer(BoxScaler([-1.0, 0.0], [1.0, 10.0]), bins=4)
    assert d.n_states == 16 and d([-1.0, 0.0]) == 0 and d([1.0, 10.0]) == 15
    assert d([0.1, 0.0]) == 8  # second bin column of the first dimension's third bin
    with pytest.raises(ValueError, match="fewer bins"):
        BoxDiscretizer(BoxScaler(np.zeros(20), np.ones(20)), bins=6)


def test_stored_inputs_follow_the_new_scaling():
    """A learner's stored transitions are re-scaled when the running statistics change, so
    a refit sees old and new samples scaled alike (not as they were scaled when stored)."""
    rng = np.random.default_rng(1)
    s = BoxScaler([-2.0, -np.inf], [2.0, np.inf])
    raw = rng.normal([0.0, 0.0], [1.0, 0.3], (500, 2))
    for x in raw:
        s.observe(x)
    s.refresh()
    X = np.array([s(x) for x in raw])
    kept = X.copy()
    for x in rng.normal([0.0, 1.0], [1.0, 0.05], (500, 2)):  # the statistics move
        s.observe(x)
    s.refresh(stored=(X,))
    inside = np.abs(kept[:, 1]) < 1.0  # not clipped when stored
    assert np.allclose(X[inside], np.array([s(x) for x in raw[inside]]))
    assert not np.allclose(kept[inside, 1], X[inside, 1])
    assert np.array_equal(X[:, 0], kept[:, 0])  # bounded inputs never move
    model = QOSELM(_cartpole(), seed=4).learn(episodes=3)
    mem = model.agent.memory
    assert np.abs(mem.X[:mem.n]).max() <= 1.0


def test_statistics_frozen_outside_training(trained):
    model, _ = trained
    m = QOSELM.load(trained[1], env=_cartpole())
    m.greedy_eval = True
    counted = []
    m.learn(episodes=1, callback=lambda mm, info: counted.append(
        (mm.scaler.count, info.train.steps, info.greedy.steps)))
    count, steps, greedy_steps = counted[0]
    # the training episode's observations (reset + steps) only, not the greedy episode's
    assert count == model.scaler.count + steps + 1 and greedy_steps > 0


def test_tabular_td_and_pso_elm_on_a_generic_env(tmp_path):
    td = TabularTD(_cartpole(), seed=1).learn(total_timesteps=400)
    assert td.agent.disc.n_states == 6 ** 4 and td.agent.q.shape == (6 ** 4, 2)
    pso = PSOELM(_cartpole(), seed=1, n_particles=4, pso_iterations=2, n_hidden=16)
    pso.learn(total_timesteps=300)
    assert pso.agent.searches >= 1
    obs = _observations()
    for m in (td, pso):
        back = type(m).load(m.save(tmp_path / m.algo))
        assert np.array_equal(back.predict(obs)[0], m.predict(obs)[0])


def test_evaluate_policy_on_a_loaded_model(trained):
    pytest.importorskip("stable_baselines3", reason="SB3's DQN needs the 'bench' extra")
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    model = QOSELM.load(trained[1])
    env = make_vec_env("CartPole-v1", n_envs=2, seed=0)
    mean, std = evaluate_policy(model, env, n_eval_episodes=4, deterministic=True)
    returns, lengths = evaluate_policy(model, env, n_eval_episodes=4, return_episode_rewards=True)
    assert len(returns) == 4 and returns == lengths  # CartPole pays 1 a step
    assert 1 <= mean <= 500 and std >= 0


def test_import_is_light():
    code = ("import sys; from qoselm_mj import QOSELM, PSOELM, TabularTD; "
            "bad = [m for m in ('torch', 'stable_baselines3') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


# ------------------------------------------------------------------------------ the robot task

FAST = {"time_limit": 15.0}


def test_robot_dm_env_and_gym_face(tmp_path):
    env = qoselm_mj.load("paper_fig7", **FAST)
    model = QOSELM(env, seed=0).learn(episodes=2)
    assert model.greedy_eval and model.agent.features.kind == "sectors"
    robot = defaults("q-oselm")["agent"]  # the generic defaults (BOX_DEFAULTS) do not apply
    assert model.hyper == {**robot, "actions": model.hyper["actions"]}
    ts = env.reset()
    wheels, _ = model.predict(ts.observation)
    arc3 = ActionSet("arc3").wheels
    assert wheels.shape == (2,) and any(np.array_equal(wheels, w) for w in arc3)
    env.step(wheels)  # what predict returns is the dm_env's action
    obs = [env.reset().observation, env.step(arc3[1]).observation]
    batch = {k: np.array([o[k] for o in obs]) for k in ("ranges", "goal")}
    assert model.predict(batch)[0].shape == (2, 2)
    path = model.save(tmp_path / "robot")
    back = QOSELM.load(path, env=env)
    assert np.array_equal(back.predict(batch)[0], model.predict(batch)[0])
    # the same learner on the task's Gymnasium face (flat observation, action indices)
    genv = gymnasium.make("qoselm_mj.gym:QoselmMJ-v0", **FAST)
    face = QOSELM.load(path, env=genv)
    flat = np.concatenate([obs[0]["ranges"], obs[0]["goal"]])
    index, _ = face.predict(flat)
    assert np.array_equal(arc3[int(index)], model.predict(obs[0])[0])
    assert np.allclose(face.q_values(flat), model.q_values(obs[0]))
    face.learn(episodes=1)
    with pytest.raises(LearnerError, match="120 beams"):
        QOSELM.load(path, env=qoselm_mj.load("paper_fig7", n_beams=120, **FAST))
    with pytest.raises(LearnerError, match="dm_env environment must be the qoselm-mj task"):
        from dm_control import suite

        QOSELM(suite.load("cartpole", "balance"))


@pytest.mark.parametrize("algo,cls,sets", [
    ("q-oselm", QOSELM, {}),
    ("td", TabularTD, {}),
    ("pso-elm", PSOELM, {"n_particles": 4, "pso_iterations": 2, "n_hidden": 16}),
    ("q-oselm-loo", QOSELMLOO, {"n_hidden": 64}),
    ("q-oselm-ensemble", QOSELMEnsemble, {"n_members": 3}),
])
def test_cli_train_equals_the_api_learning(tmp_path, algo, cls, sets):
    env_sets = {"time_limit": 15.0, "start_noise": 0.3}  # start noise: the env's RNG in play
    cfg = resolve(algo, None, [f"env.{k}={v}" for k, v in env_sets.items()]
                  + [f"agent.{k}={v}" for k, v in sets.items()], scenario="paper_fig7",
                  episodes=3, seed=4)
    run = train(cfg, tmp_path / "run", quiet=True)
    rows = run.read_metrics()
    infos = []
    model = cls(qoselm_mj.load("paper_fig7", seed=4, **env_sets), seed=4, **sets)
    model.learn(episodes=3, callback=lambda m, info: infos.append(info))
    assert equal(model.agent.get_state(), run.load_checkpoint()["agent"])
    assert [i.train.steps for i in infos] == [r["steps"] for r in rows]
    assert [i.train.reward for i in infos] == pytest.approx([r["return"] for r in rows], rel=1e-12)
    assert [i.greedy.outcome for i in infos] == [
        "success" if r["greedy_success"] else "collision" if r["greedy_collision"] else "timeout"
        for r in rows]
    # and a run's checkpoint loads as a learner of that algorithm
    back = cls.load(run.checkpoint_path)
    ts = qoselm_mj.load("paper_fig7", **env_sets).reset()
    assert np.array_equal(back.predict(ts.observation)[0], model.predict(ts.observation)[0])


def test_bench_cartpole_reports_side_by_side():
    """The benchmark's bookkeeping on tiny budgets (its figures are not asserted)."""
    from qoselm_mj.experiments.bench_cartpole import bench_cartpole, format_cartpole

    res = bench_cartpole(seeds=(7,), budget=300, dqn_steps=300, eval_every=150)
    q = res["seeds"][0]["qoselm"]
    assert q["steps_trained"] == 300 or q["solved"]
    assert q["evaluations"] >= 1 and q["wall_s_trained"] > 0
    if "dqn" in res["seeds"][0]:
        d = res["seeds"][0]["dqn"]
        assert d["steps_trained"] >= 300 or d["solved"]  # SB3 collects train_freq steps at a time
        if q["solved"] and d["solved"]:
            assert res["seeds"][0]["ratio_wall_dqn_over_qoselm"] == d["wall_s"] / q["wall_s"]
    else:
        assert "DQN skipped" in res["note"]
    table = format_cartpole(res)
    assert "QOSELM" in table and "seed" in table and "solved" in table


# -- evaluation during learn() (SB3's EvalCallback / StopTrainingOnRewardThreshold) --------

def test_built_in_evaluation_keeps_the_best_and_changes_no_training(tmp_path):
    plain = QOSELM(_cartpole(), seed=3).learn(total_timesteps=2500)
    model = QOSELM(_cartpole(), seed=3)
    model.learn(total_timesteps=2500, eval_env=_cartpole(), eval_freq=500, n_eval_episodes=3,
                best_model_save_path=tmp_path / "best")
    # evaluating uses no random numbers: the same agent as without evaluations
    assert equal(plain.agent.get_state(), model.agent.get_state())
    ev = model.evaluations
    assert len(ev) >= 4 and all(e["timesteps"] >= 500 * (i + 1) for i, e in enumerate(ev))
    assert [e["timesteps"] for e in ev] == sorted(e["timesteps"] for e in ev)
    best = max(ev, key=lambda e: e["mean_reward"])
    assert model.best_mean_reward == best["mean_reward"]
    # the saved best model is the state at the best evaluation: it scores the same again
    saved = QOSELM.load(tmp_path / "best" / "best_model.npz", env=_cartpole())
    assert saved.num_timesteps == best["timesteps"]
    again = QOSELM(_cartpole(), seed=3)
    again.learn(total_timesteps=2500, eval_env=_cartpole(), eval_freq=500, n_eval_episodes=3,
                restore_best=True)
    assert again.num_timesteps == best["timesteps"]
    assert equal(again.agent.get_state(), saved.agent.get_state())
    with pytest.raises(ValueError, match="need an eval_env"):
        QOSELM(_cartpole(), seed=3).learn(total_timesteps=10, stop_at_reward=1.0)
    with pytest.raises(ValueError, match="eval_freq must be a positive integer"):
        QOSELM(_cartpole(), seed=3).learn(total_timesteps=10, eval_env=_cartpole(), eval_freq=0)
    with pytest.raises(LearnerError, match="eval_env has"):
        QOSELM(_cartpole(), seed=3).learn(total_timesteps=10,
                                          eval_env=gymnasium.make("Acrobot-v1"))


def test_stop_at_reward_stops_at_the_first_evaluation_reaching_it():
    model = QOSELM(_cartpole(), seed=3)
    model.learn(total_timesteps=20_000, eval_env=_cartpole(), eval_freq=300, n_eval_episodes=2,
                stop_at_reward=100.0)
    ev = model.evaluations
    assert ev[-1]["mean_reward"] >= 100.0 and all(e["mean_reward"] < 100.0 for e in ev[:-1])
    assert model.num_timesteps == ev[-1]["timesteps"] < 20_000


def test_sb3_eval_callback_and_reward_threshold_drive_the_learner(tmp_path):
    pytest.importorskip("stable_baselines3", reason="SB3's DQN needs the 'bench' extra")
    from stable_baselines3.common.callbacks import (
        CheckpointCallback,
        EvalCallback,
        StopTrainingOnRewardThreshold,
    )

    stop = StopTrainingOnRewardThreshold(reward_threshold=450.0)
    with pytest.warns(UserWarning):  # SB3: the training env is not a VecEnv like eval's
        ev = EvalCallback(_cartpole(), eval_freq=250, n_eval_episodes=2, verbose=0,
                          callback_on_new_best=stop, best_model_save_path=str(tmp_path),
                          log_path=str(tmp_path))
        model = QOSELM(_cartpole(), seed=3)
        model.learn(total_timesteps=20_000, callback=[ev, CheckpointCallback(
            100, str(tmp_path / "ckpt"), name_prefix="q")])
    # stopped at the step of the evaluation that reached the threshold, mid-episode
    assert ev.best_mean_reward >= 450.0 and ev.evaluations_timesteps[-1] == model.num_timesteps
    assert model.num_timesteps == ev.n_calls and model.num_timesteps % 250 == 0
    assert 500 <= model.num_timesteps < 20_000
    best = QOSELM.load(tmp_path / "best_model.npz")
    assert best.num_timesteps == model.num_timesteps
    log = np.load(tmp_path / "evaluations.npz")
    assert list(log["timesteps"]) == list(range(250, model.num_timesteps + 1, 250))
    ckpts = sorted((tmp_path / "ckpt").glob("q_*_steps.npz"))
    assert len(ckpts) == model.num_timesteps // 100 >= 5


def test_a_nan_reward_of_the_robot_task_stops_learning_with_a_clear_error(monkeypatch):
    """A NaN reward would make every Q value NaN without a word (the robot's geodesic
    reward once did); the robot's episode loop checks rewards as a Gymnasium task's are."""
    from qoselm_mj.learn.envs import LearnerError
    from qoselm_mj.learn.learners import QOSELM
    from qoselm_mj.world.task import load

    env = load("paper_fig7")
    monkeypatch.setattr(type(env.task), "get_reward", lambda self, physics: float("nan"))
    with pytest.raises(LearnerError, match="reward of nan"):
        QOSELM(env, seed=0).learn(total_timesteps=5)
