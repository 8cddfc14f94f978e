"""Issue 17, "learners that keep what they learn": the measured remedy for CartPole's
plateaus, exploration that does not end with the decay (epsilon_end) on a wider layer, as
settings of QOSELM beside its defaults.  (CartPole's 50,000-step outcomes are measured by
tools/cartpole_stability.py, not here: minutes per seed.)"""

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from qoselm_mj import QOSELM  # noqa: E402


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
    fit's extrapolation.  A floor keeps both actions in the store: about epsilon / 2 of
    the choices after the decay are not the greedy action (half the random ones are)."""
    model = QOSELM(gymnasium.make("CartPole-v1"), seed=2, n_hidden=128, epsilon_end=0.05)
    model.learn(total_timesteps=400)
    assert model.agent.B.shape == (128, 2)
    frac = _off_greedy_fraction(model)
    assert 0.012 < frac < 0.04  # 0.025 expected; 3000 draws: sd 0.003
    default = QOSELM(gymnasium.make("CartPole-v1"), seed=2)  # epsilon_end 0: it ends
    default.learn(total_timesteps=400)
    assert _off_greedy_fraction(default) == 0.0
