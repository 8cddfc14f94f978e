"""agent.return_floor (beyond the paper): refit targets no lower than the return the stored
episode earned (self-imitation lower bound)."""

import numpy as np
import pytest
from conftest import bare_q_oselm

from qoselm_mj.learn.agents.memory import TransitionStore, earned_returns


def _loop_returns(R, T, E, gamma, cut_ok):
    """The same by a plain backward loop, episode by episode."""
    G = np.full(len(R), np.nan)
    start = 0
    for e in range(len(R)):
        if T[e] or E[e]:
            if T[e] or cut_ok:
                g = 0.0
                for t in range(e, start - 1, -1):
                    g = R[t] + gamma * g
                    G[t] = g
            start = e + 1
    return G


@pytest.mark.parametrize("cut_ok", [False, True])
def test_earned_returns_is_the_discounted_return_of_complete_episodes(cut_ok):
    rng = np.random.default_rng(3)
    R = rng.normal(size=40)
    T = np.zeros(40, bool)
    E = np.zeros(40, bool)
    T[[6, 20]] = True  # episodes ending at a goal or a collision
    E[[6, 20, 29]] = True  # 29: cut by a time limit; 30..39: still running
    G = earned_returns(R, T, E, 0.9, cut_ok=cut_ok)
    np.testing.assert_allclose(G, _loop_returns(R, T, E, 0.9, cut_ok), rtol=1e-12)
    assert np.isnan(G[30:]).all()  # the running episode: its return is not known yet
    assert np.isnan(G[21:30]).all() != cut_ok
    assert G[6] == R[6] and G[5] == pytest.approx(R[5] + 0.9 * R[6])


def test_targets_take_the_higher_of_eq1_and_the_earned_return():
    store = TransitionStore(8, 1)
    rewards = [0.0, 0.0, 10.0, -1.0, 0.0]
    for i, r in enumerate(rewards):  # one goal episode (0-2), one cut episode (3-4)
        store.add([i], 0, r, [i + 1], i == 2, None if i == 2 else 0)
        if i in (2, 4):
            store.end_episode()
    Q = np.zeros((5, 2))
    Q2 = np.zeros((5, 2))
    plain = store.targets(Q, Q2, 0.7, 0.5, False)
    np.testing.assert_allclose(plain, 0.7 * np.array(rewards))
    floored = store.targets(Q, Q2, 0.7, 0.5, False, return_floor="terminal")
    np.testing.assert_allclose(floored, [2.5, 5.0, 10.0, -0.7, 0.0])
    anyf = store.targets(Q, Q2, 0.7, 0.5, False, return_floor="any")
    np.testing.assert_allclose(anyf, [2.5, 5.0, 10.0, -0.7, 0.0])  # -1 < -0.7: eq. 1 stays
    high = store.targets(Q + 20.0, Q2 + 20.0, 0.7, 0.5, False, return_floor="terminal")
    np.testing.assert_array_equal(high, store.targets(Q + 20.0, Q2 + 20.0, 0.7, 0.5, False))


def test_the_floor_follows_the_ring_buffer_order():
    store = TransitionStore(4, 1)
    for i, r in enumerate([1.0, 1.0, 1.0, 1.0, 1.0, 1.0]):  # one episode of 6, 2 overwritten
        store.add([i], 0, r, [i + 1], i == 5, None)
    store.end_episode()
    y = store.targets(np.zeros((4, 1)), np.zeros((4, 1)), 0.5, 0.5, False,
                      return_floor="terminal")
    slots = store.chronological()  # oldest first: transitions 2, 3, 4, 5
    np.testing.assert_allclose(y[slots], [1.875, 1.75, 1.5, 1.0])


def test_a_q_oselm_with_the_floor_fits_higher_targets_on_a_goal_episode():
    from qoselm_mj.config import AGENT_DEFAULTS

    agents = {}
    for floor in ("none", "terminal"):
        cfg = dict(AGENT_DEFAULTS["q-oselm"], return_floor=floor, refit_rounds=1)
        a = bare_q_oselm(cfg, 2)
        for t in range(5):  # a 5-step episode ending at the goal (+10)
            a.learn([t / 5, 0.0], 0, 10.0 if t == 4 else 0.0, [(t + 1) / 5, 0.0], t == 4, None)
        a.end_episode()
        agents[floor] = a
    q0 = agents["none"].q_values([0.0, 0.0])[0]
    qf = agents["terminal"].q_values([0.0, 0.0])[0]
    assert qf > q0 + 1.0  # the start is worth ~gamma^4 * 10, eq. 1's one round gives ~0


def test_config_refuses_an_unknown_return_floor():
    from qoselm_mj.config import ConfigError, resolve

    assert resolve("q-oselm")["agent"]["return_floor"] == "none"  # the paper's eq. 1
    with pytest.raises(ConfigError, match="agent.return_floor"):
        resolve("q-oselm", sets=['agent.return_floor="sometimes"'])


def test_auto_floors_cut_episodes_only_while_no_reward_is_negative():
    """"auto" (the generic default): a cut episode's return so far is a lower bound of Q
    only when no reward can be negative (CartPole's +1 a step), so it is "any" there and
    "terminal" once a negative reward was stored (Acrobot's, MountainCar's -1 a step)."""
    def store_of(rewards, goal_at):
        store = TransitionStore(8, 1)
        for i, r in enumerate(rewards):  # a goal episode (0..goal_at), then a cut one
            store.add([i], 0, r, [i + 1], i == goal_at, None if i == goal_at else 0)
            if i in (goal_at, len(rewards) - 1):
                store.end_episode()
        return store

    zeros = np.zeros((5, 2))
    for rewards in ([1.0, 1.0, 1.0, 1.0, 1.0], [0.0, 0.0, 10.0, 2.0, -1.0]):
        store = store_of(rewards, 2)
        auto = store.targets(zeros, zeros, 0.7, 0.5, False, return_floor="auto")
        same = "any" if min(rewards) >= 0 else "terminal"
        np.testing.assert_array_equal(
            auto, store.targets(zeros, zeros, 0.7, 0.5, False, return_floor=same))
    positive = store_of([1.0] * 5, 2)
    assert positive.targets(zeros, zeros, 0.7, 0.5, False, return_floor="auto")[3] == 1.5
    negative = store_of([0.0, 0.0, 10.0, 2.0, -1.0], 2)  # the cut episode earned 2 - 0.5
    assert negative.targets(zeros, zeros, 0.7, 0.5, False, return_floor="any")[3] == 1.5
    assert negative.targets(zeros, zeros, 0.7, 0.5, False, return_floor="auto")[3] == 0.7 * 2


def _two_terminal_episodes(store):
    """A collision episode (slots 0-1, reward -1 at the end) then a goal episode (2-4)."""
    for i, r in enumerate([2.0, -1.0]):
        store.add([i], 0, r, [i + 1], i == 1, None if i == 1 else 0)
    store.end_episode(success=False)
    for i, r in enumerate([0.5, 0.5, 0.5]):
        store.add([i], 1, r, [i + 1], i == 2, None if i == 2 else 1)
    store.end_episode(success=True)


def test_success_floor_uses_only_episodes_that_reached_the_goal():
    store = TransitionStore(8, 1, track_success=True)
    _two_terminal_episodes(store)
    np.testing.assert_array_equal(store.S[:5], [False, False, True, True, True])
    zeros = np.zeros((5, 2))
    y = store.targets(zeros, zeros, 0.7, 0.5, False, return_floor="success")
    terminal = store.targets(zeros, zeros, 0.7, 0.5, False, return_floor="terminal")
    plain = store.targets(zeros, zeros, 0.7, 0.5, False)
    np.testing.assert_array_equal(y[:2], plain[:2])  # the collision episode: eq. 1 only
    assert terminal[0] == pytest.approx(2.0 - 0.5) and y[0] == pytest.approx(0.7 * 2.0)
    np.testing.assert_allclose(y[2:], [0.875, 0.75, 0.5])  # its earned returns
    np.testing.assert_array_equal(y[2:], terminal[2:])


def test_success_marks_follow_the_ring_buffer_and_only_the_last_episode():
    store = TransitionStore(4, 1, track_success=True)
    _two_terminal_episodes(store)  # 5 transitions into 4 slots: the first one is gone
    assert store.S.sum() == 3 and not store.S[(store.head - 4) % 4]
    store.add([0], 0, 0.0, [1], False, 0)  # takes the oldest slot: the collision's end
    assert store.S.sum() == 3
    store.add([1], 0, 0.0, [2], False, 0)  # then the goal episode's first transition's
    assert store.S.sum() == 2  # not marked itself
    store.end_episode(success=False)
    assert store.S.sum() == 2


def test_success_marks_are_in_the_state_only_when_kept():
    plain = TransitionStore(8, 1)
    _two_terminal_episodes(plain)
    assert "S" not in plain.get_state()  # the other floors' state trees are unchanged
    kept = TransitionStore(8, 1, track_success=True)
    _two_terminal_episodes(kept)
    back = TransitionStore(8, 1, track_success=True)
    back.set_state(kept.get_state())
    np.testing.assert_array_equal(back.S, kept.S)
    back.set_state(plain.get_state())  # saved without marks: no episode counts as a goal
    assert not back.S.any()
    with pytest.raises(ValueError, match="success"):
        plain.targets(np.zeros((5, 2)), np.zeros((5, 2)), 0.7, 0.5, False,
                      return_floor="success")


def test_a_q_oselm_with_the_success_floor_learns_from_the_outcome_it_is_told():
    from qoselm_mj.config import AGENT_DEFAULTS

    cfg = dict(AGENT_DEFAULTS["q-oselm"], return_floor="success", refit_rounds=1)
    q = {}
    for outcome in ("success", "collision", None):
        a = bare_q_oselm(cfg, 2)
        for t in range(5):
            a.learn([t / 5, 0.0], 0, 10.0 if t == 4 else 0.0, [(t + 1) / 5, 0.0], t == 4, None)
        a.set_outcome(outcome)
        a.end_episode()
        q[outcome] = a.q_values([0.0, 0.0])[0]
        assert a._take_outcome() is None  # used once
    assert q["success"] > q["collision"] + 1.0
    assert q["collision"] == q[None]


def test_success_floor_state_crosses_agents_with_and_without_it():
    from qoselm_mj.config import AGENT_DEFAULTS

    def trained(floor):
        a = bare_q_oselm(dict(AGENT_DEFAULTS["q-oselm"], return_floor=floor), 2)
        for t in range(3):
            a.learn([t / 3, 0.0], 1, 1.0, [(t + 1) / 3, 0.0], t == 2, None)
        a.set_outcome("success")
        a.end_episode()
        return a

    with_marks, without = trained("success"), trained("none")
    assert "S" in with_marks.get_state()["memory"]
    assert "S" not in without.get_state()["memory"]
    other = trained("none")
    other.set_state(with_marks.get_state())  # marks dropped
    assert "S" not in other.get_state()["memory"]
    again = trained("success")
    again.set_state(without.get_state())  # marks start unset
    assert not again.memory.S.any()


def test_the_ensemble_tells_every_member_the_outcome():
    from conftest import NActions, TwoNumbers

    from qoselm_mj.config import AGENT_DEFAULTS
    from qoselm_mj.learn.agents.q_ensemble import QOSELMEnsembleAgent

    cfg = dict(AGENT_DEFAULTS["q-oselm-ensemble"], return_floor="success", n_members=3)
    ens = QOSELMEnsembleAgent(cfg, None, 1.0, seed=0, features=TwoNumbers(), actions=NActions(2))
    for outcome in ("collision", "success"):
        ens.learn([0.0, 0.0], 0, 1.0, [0.1, 0.0], True, None)
        ens.set_outcome(outcome)
        ens.end_episode()
    for m in ens.members:
        np.testing.assert_array_equal(m.memory.S[:2], [False, True])
    ens.set_state(ens.get_state())  # the members' marks round-trip
    for m in ens.members:
        np.testing.assert_array_equal(m.memory.S[:2], [False, True])


@pytest.mark.parametrize("outcome", ["success", "collision"])
def test_the_learner_tells_the_agent_how_each_training_episode_ended(monkeypatch, outcome):
    """learners.run_episode passes the episode's outcome to the agent (set_outcome), which
    is what marks a real run's transitions for return_floor "success"."""
    from qoselm_mj.learn.envs import RobotDmEnv
    from qoselm_mj.learn.learners import QOSELM
    from qoselm_mj.world.task import load

    monkeypatch.setattr(RobotDmEnv, "outcome", lambda self, terminal, last: outcome)
    learner = QOSELM(load("paper_fig7", time_limit=2.0), seed=0, return_floor="success")
    learner.run_episode()
    mem = learner.agent.memory
    assert mem.n > 0 and mem.S[:mem.n].all() == (outcome == "success")
    assert mem.S[:mem.n].any() == (outcome == "success")


def test_an_ensemble_loads_a_state_saved_with_other_floor_and_average_settings():
    from conftest import NActions, TwoNumbers

    from qoselm_mj.config import AGENT_DEFAULTS
    from qoselm_mj.learn.agents.q_ensemble import QOSELMEnsembleAgent

    def trained(**settings):
        cfg = dict(AGENT_DEFAULTS["q-oselm-ensemble"], n_members=2, **settings)
        ens = QOSELMEnsembleAgent(cfg, None, 1.0, seed=0, features=TwoNumbers(),
                                  actions=NActions(2))
        ens.learn([0.0, 0.0], 0, 1.0, [0.1, 0.0], True, None)
        ens.set_outcome("success")
        ens.end_episode()
        return ens

    plain = trained()
    marked = trained(return_floor="success", greedy_average=0.5)
    marked.set_state(plain.get_state())  # no marks, no average saved: both start afresh
    assert all(not m.memory.S.any() and m.B_greedy is None for m in marked.members)
    plain.set_state(trained(return_floor="success", greedy_average=0.5).get_state())
    assert all(m.memory.S is None for m in plain.members)
    assert "S" not in plain.get_state()["members"]["0"]["memory"]
