"""Issue 17, "learners that keep what they learn": the generic-env Q-OSELM keeps exploring
after its decay (epsilon_end) on a wider hidden layer; the robot's paper learners keep the
paper's reading.  (CartPole's 50,000-step outcome is measured by the README's commands,
not here: minutes per seed.)"""

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

import qoselm_mj  # noqa: E402
from qoselm_mj import PSOELM, QOSELM, QOSELMLOO  # noqa: E402
from qoselm_mj.config import defaults  # noqa: E402
from qoselm_mj.learn.learners import BOX_DEFAULTS  # noqa: E402


def test_generic_qoselm_defaults_and_the_robots_unchanged():
    m = QOSELM(gymnasium.make("CartPole-v1"), seed=0)
    assert m.hyper["n_hidden"] == 128 and m.hyper["epsilon_end"] == 0.05
    assert m.agent.B.shape == (128, 2)
    # the other learners' generic defaults and the robot's (the paper's) are as they were
    paper = defaults("q-oselm")["agent"]
    assert paper["n_hidden"] == 32 and paper["epsilon_end"] == 0.0
    robot = QOSELM(qoselm_mj.load("paper_fig7", seed=0), seed=0)
    assert robot.hyper["n_hidden"] == 32 and robot.hyper["epsilon_end"] == 0.0
    assert "epsilon_end" not in BOX_DEFAULTS["pso-elm"]
    pso = PSOELM(gymnasium.make("CartPole-v1"), seed=0, n_particles=4, pso_iterations=2)
    assert pso.hyper["epsilon_end"] == 0.0 and pso.hyper["n_hidden"] == 64
    assert QOSELMLOO(gymnasium.make("CartPole-v1"), seed=0).hyper["epsilon_end"] == 0.0


def _off_greedy_fraction(model, steps=3000):
    """Fraction of training choices after the decay that are not the greedy action."""
    agent = model.agent
    agent.episode = agent.cfg["epsilon_decay_episodes"] + 5  # past the decay
    env = gymnasium.make("CartPole-v1")
    obs, _ = env.reset(seed=5)
    x = model.scaler
    off = 0
    for _ in range(steps):
        q = agent.q_values(obs)
        a = agent.act(obs)
        off += a != int(np.argmax(q))
        obs, _, te, tr, _ = env.step(a)
        if te or tr:
            obs, _ = env.reset()
    assert x is model.scaler
    return off / steps


def test_exploration_does_not_end_with_the_decay():
    """The cause measured on CartPole: with epsilon 0 after 10 episodes a deterministic
    policy stores only its own action in each state, and the other action's Q there is the
    fit's extrapolation.  The floor keeps both actions in the store: about epsilon / 2 of
    the choices after the decay are not the greedy action (half the random ones are)."""
    model = QOSELM(gymnasium.make("CartPole-v1"), seed=2).learn(total_timesteps=400)
    frac = _off_greedy_fraction(model)
    assert 0.012 < frac < 0.04  # 0.025 expected; 3000 draws: sd 0.003
    paper = QOSELM(gymnasium.make("CartPole-v1"), seed=2, epsilon_end=0.0)
    paper.learn(total_timesteps=400)
    assert _off_greedy_fraction(paper) == 0.0
