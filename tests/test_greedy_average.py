"""agent.greedy_average (beyond the paper): the greedy policy follows a Polyak average of the
output weights after each refit, B_greedy <- tau B_greedy + (1 - tau) B."""

import numpy as np
import pytest

from conftest import NActions, TwoNumbers, bare_q_oselm

from qoselm_mj.config import AGENT_DEFAULTS
from qoselm_mj.learn.agents.q_oselm import polyak


def _agent(tau, algo="q-oselm", **more):
    cfg = dict(AGENT_DEFAULTS[algo], greedy_average=tau, **more)
    return bare_q_oselm(cfg, 3)


def _episode(agent, rng, n=12):
    for t in range(n):
        x, x2 = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
        agent.learn(x, int(rng.integers(3)), float(rng.normal()), x2, t == n - 1,
                    None if t == n - 1 else int(rng.integers(3)))
    return agent.end_episode()


def test_polyak_is_the_weighted_mean():
    a, b = np.array([1.0, -2.0]), np.array([3.0, 4.0])
    np.testing.assert_allclose(polyak(a, b, 0.75), [1.5, -0.5])
    np.testing.assert_array_equal(polyak(a, b, 0.0), b)


def test_greedy_weights_are_the_polyak_average_of_the_refits_by_a_hand_loop():
    tau = 0.6
    agent = _agent(tau)
    rng = np.random.default_rng(5)
    hand = None
    for _ in range(4):
        _episode(agent, rng)
        B = np.array(agent.B)  # the refit's weights (what the training policy follows)
        hand = B.copy() if hand is None else tau * hand + (1 - tau) * B
        np.testing.assert_allclose(agent.B_greedy, hand, rtol=1e-13, atol=1e-15)
    assert not np.allclose(agent.B_greedy, agent.B)  # the average lags the last refit
    x = np.array([0.3, -0.2])
    h = agent.hidden_one(x)
    np.testing.assert_allclose(agent.greedy_q_values(x), h @ hand + agent.q_offset)
    assert agent.act(x, greedy=True) == int(np.argmax(h @ hand))
    np.testing.assert_allclose(agent.q_values(x), h @ agent.B)  # learning still uses B


def test_default_greedy_follows_b_and_keeps_the_state_tree():
    agent = _agent(0.0)
    rng = np.random.default_rng(5)
    _episode(agent, rng)
    assert agent.B_greedy is None
    assert "B_greedy" not in agent.get_state()  # the paper's checkpoints stay as they were
    assert AGENT_DEFAULTS["q-oselm"]["greedy_average"] == 0.0


def test_state_round_trip_continues_bit_for_bit():
    rng = np.random.default_rng(7)
    a = _agent(0.8)
    _episode(a, rng)
    _episode(a, rng)
    b = _agent(0.8)
    b.set_state(a.get_state())
    for agent in (a, b):
        _episode(agent, np.random.default_rng(9))
    np.testing.assert_array_equal(a.B_greedy, b.B_greedy)
    np.testing.assert_array_equal(a.B, b.B)


def test_a_wrong_shape_is_refused():
    a = _agent(0.8)
    _episode(a, np.random.default_rng(1))
    s = a.get_state()
    s["B_greedy"] = np.zeros((5, 3))
    with pytest.raises(ValueError, match="agent.B_greedy"):
        a.set_state(s)


def test_config_refuses_a_tau_of_one_or_more():
    from qoselm_mj.config import ConfigError, resolve

    assert resolve("q-oselm", sets=["agent.greedy_average=0.8"])["agent"]["greedy_average"] == 0.8
    for bad in ("1.0", "-0.1"):
        with pytest.raises(ConfigError, match="agent.greedy_average"):
            resolve("q-oselm", sets=[f"agent.greedy_average={bad}"])
    with pytest.raises(ValueError, match="agent.greedy_average"):
        _agent(1.0)


def test_pso_elm_restarts_the_average_when_the_swarm_changes_the_layer():
    from qoselm_mj.learn.agents.pso_elm import PSOELMAgent

    cfg = dict(AGENT_DEFAULTS["pso-elm"], greedy_average=0.9, n_particles=6, pso_iterations=3)
    agent = PSOELMAgent(cfg, None, 1.0, seed=0, features=TwoNumbers(), actions=NActions(3))
    rng = np.random.default_rng(2)
    for _ in range(3):
        W = agent.W.copy()
        _episode(agent, rng)
        if agent.last_search["adopted"]:
            assert not np.array_equal(W, agent.W)
            np.testing.assert_array_equal(agent.B_greedy, agent.B)  # restarted at the refit
            break
    else:
        pytest.fail("the swarm never adopted a layer in 3 searches")


def test_the_ensemble_greedy_follows_the_members_averages():
    from qoselm_mj.learn.agents.q_ensemble import QOSELMEnsembleAgent

    cfg = dict(AGENT_DEFAULTS["q-oselm-ensemble"], greedy_average=0.7, n_members=3)
    ens = QOSELMEnsembleAgent(cfg, None, 1.0, seed=0, features=TwoNumbers(), actions=NActions(3))
    rng = np.random.default_rng(4)
    for _ in range(3):
        _episode(ens, rng)
    x = np.array([0.1, 0.5])
    want = np.mean([m.hidden_one(x) @ m.B_greedy for m in ens.members], axis=0)
    np.testing.assert_allclose(ens.greedy_q_values(x), want)
    assert ens.act(x, greedy=True) == int(np.argmax(want))


# ---------------------------------------------------------------- on the robot, through train

def _robot_metrics(path):
    import csv

    with open(path / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        r.pop("wall_s")
    return rows


def _robot_cfg(algo="q-oselm", episodes=3, sets=()):
    from qoselm_mj.config import resolve

    return resolve(algo, None, ["env.time_limit=15.0", *sets], scenario="paper_fig7",
                   episodes=episodes, seed=0)


def test_same_seed_same_metrics_and_resume_on_the_robot(tmp_path):
    from qoselm_mj.training.train import train

    on = ["agent.greedy_average=0.8"]
    a = train(_robot_cfg(episodes=4, sets=on), tmp_path / "a", quiet=True)
    b = train(_robot_cfg(episodes=4, sets=on), tmp_path / "b", quiet=True, stop_after=2)
    train(_robot_cfg(episodes=4, sets=on), tmp_path / "b", resume=True, quiet=True)
    assert _robot_metrics(a.path) == _robot_metrics(b.path)  # B_greedy is in the checkpoint
    assert len(_robot_metrics(a.path)) == 4


def test_init_from_a_run_without_the_average_starts_it_afresh(tmp_path):
    from qoselm_mj.training.train import train

    src = train(_robot_cfg(episodes=2), tmp_path / "src", quiet=True)  # the paper's learner
    run = train(_robot_cfg(episodes=1, sets=["agent.greedy_average=0.8",
                                            f'train.init_from="{src.path}"']),
                tmp_path / "dst", quiet=True)
    agent = run.load_checkpoint()["agent"]
    assert agent["B_greedy"].shape == agent["B"].shape  # started at the first refit here
    back = train(_robot_cfg(episodes=1, sets=[f'train.init_from="{run.path}"']),
                 tmp_path / "back", quiet=True)  # and a default run drops it
    assert "B_greedy" not in back.load_checkpoint()["agent"]
