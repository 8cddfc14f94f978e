"""The learners: eq. 1 arithmetic, the action mapping, and each agent's update rule."""

import math

import numpy as np
import pytest
from conftest import body_velocity

from qoselm_mj.config import defaults
from qoselm_mj.learn.agents import ActionSet, make_agent
from qoselm_mj.learn.agents.base import check_rows, eq1_target, linear_epsilon, next_q
from qoselm_mj.learn.agents.features import Discretizer, FeatureMap
from qoselm_mj.world.robot import beam_angles, robot_info

ANGLES = beam_angles(16, 360.0)


def _obs(ranges=None, dist=5.0, bearing=0.0):
    r = np.ones(16) if ranges is None else np.asarray(ranges, float)
    return {"ranges": r, "goal": np.array([dist, math.sin(bearing), math.cos(bearing)])}


# ------------------------------------------------------------------------- eq. 1

def test_eq1_arithmetic():
    # Q + kappa (R + gamma Q' - Q) with the paper's kappa 0.7 and gamma 0.95.
    assert eq1_target(2.0, 0.5, 4.0, 0.7, 0.95, False) == pytest.approx(2.0 + 0.7 * (0.5 + 3.8 - 2.0))
    # Terminal: no future.
    assert eq1_target(2.0, -1.0, 4.0, 0.7, 0.95, True) == pytest.approx(2.0 + 0.7 * (-1.0 - 2.0))
    # kappa = 1 is the plain TD target.
    assert eq1_target(9.0, 0.5, 1.0, 1.0, 0.95, False) == pytest.approx(0.5 + 0.95)
    # Vectorised over transitions.
    y = eq1_target(np.array([2.0, 2.0]), np.array([0.5, -1.0]), np.array([4.0, 4.0]), 0.7, 0.95,
                   np.array([False, True]))
    assert y == pytest.approx([2.0 + 0.7 * 2.3, 2.0 + 0.7 * -3.0])


def test_epsilon_schedule():
    assert linear_epsilon(0, 0.3, 0.0, 10) == 0.3
    assert linear_epsilon(5, 0.3, 0.0, 10) == pytest.approx(0.15)
    assert linear_epsilon(50, 0.3, 0.0, 10) == 0.0


# ------------------------------------------------------------------------- actions, features

def test_action_set_maps_to_wheel_speeds():
    acts = ActionSet("arc3")
    robot = robot_info()
    assert acts.names == ("forward", "left", "right")
    for i in range(len(acts)):
        v, w = body_velocity(robot, *acts.command(i))
        assert (v, w) == pytest.approx(tuple(acts.body[i]))
        assert np.all(np.abs(acts.command(i)) <= robot.max_wheel_speed)
    assert acts.body[1][1] > 0 > acts.body[2][1]  # left turns counter-clockwise
    assert len(ActionSet("arc5")) == 5
    with pytest.raises(ValueError):
        ActionSet("nope")


def test_discretizer_bins():
    d = Discretizer(ANGLES, 4.0)
    assert d.n_states == 8 * 27
    free = d(_obs())
    assert free == 0 * 27 + 26  # goal ahead, far on all three sides
    blocked = _obs(np.where(np.abs(np.degrees(ANGLES)) < 1, 0.05, 1.0))
    assert d(blocked) == 0 * 27 + 0 * 9 + 2 * 3 + 2  # near ahead
    behind = d(_obs(bearing=math.pi))
    assert behind // 27 == 4


def test_discretizer_is_the_per_group_minimum():
    # the one-gather reduceat gives each group's minimum: the state of the table's reading
    rng = np.random.default_rng(0)
    for n in (16, 7, 36):
        angles = np.linspace(-np.pi, np.pi, n, endpoint=False)
        d = Discretizer(angles, 4.0)
        for _ in range(200):
            ranges = rng.choice([0.05, 0.2, 0.3, 1.0], n) * rng.uniform(0.5, 1.0, n)
            a = rng.uniform(-4, 4)
            obs = {"ranges": ranges, "goal": np.array([3.0, math.sin(a), math.cos(a)])}
            code = 0
            for g in d.groups:
                m = float(ranges[g].min())
                code = code * 3 + (0 if m < d.thresholds[0] else 1 if m < d.thresholds[1] else 2)
            b = math.atan2(obs["goal"][1], obs["goal"][2])
            w = 2 * math.pi / d.bearing_bins
            sector = int(((b + w / 2) % (2 * math.pi)) // w) % d.bearing_bins
            assert d(obs) == sector * 27 + code


def test_feature_map():
    f = FeatureMap("sectors", ANGLES, 4.0, n_sectors=5, span=180.0, near=1.5)
    x = f(_obs())
    assert x.shape == (8,) and np.all(x[:5] == -1.0)  # nothing near: proximity 0
    close = np.where(np.abs(np.degrees(ANGLES)) < 1, 0.0, 1.0)
    x = f(_obs(close))
    assert x[2] == 1.0 and np.all(np.delete(x[:5], 2) == -1.0)  # touching, straight ahead
    raw = FeatureMap("raw", ANGLES, 4.0)
    assert raw(_obs()).shape == (19,)


# ------------------------------------------------------------------------- agents

def _agent(algo, **overrides):
    cfg = defaults(algo)["agent"]
    cfg.update(overrides)
    return make_agent(algo, cfg, ANGLES, 4.0, seed=0)


@pytest.mark.parametrize("algo", ["td", "q-oselm", "q-oselm-ensemble"])
def test_an_agent_checks_the_plain_dict_it_is_built_from(algo):
    """The [agent] checks (learn.options.check_settings) on the Python API too, on
    construction and in apply_config, before anything is taken."""
    with pytest.raises(ValueError, match=r"^agent\.gamma must be in \(0, 1\), got 1\.0$"):
        _agent(algo, gamma=1.0)
    ag = _agent(algo)
    with pytest.raises(ValueError, match=r"^agent\.kappa must be in \(0, 1\], got 0\.0$"):
        ag.apply_config(dict(ag.cfg, kappa=0.0))
    assert ag.kappa == ag.cfg["kappa"] == 0.7
    ag.apply_config(dict(ag.cfg, kappa=0.5))
    assert ag.kappa == 0.5


def test_td_update_is_eq1():
    ag = _agent("td", epsilon_start=0.0)
    o1, o2 = _obs(bearing=0.0), _obs(bearing=math.pi)
    s1, s2 = ag.disc(o1), ag.disc(o2)
    ag.q[s2] = [1.0, 3.0, 2.0]
    before = ag.q[s1, 1]
    ag.learn(o1, 1, 0.5, o2, False)
    assert ag.q[s1, 1] == pytest.approx(before + 0.7 * (0.5 + 0.95 * 3.0 - before))
    ag.learn(o1, 2, -1.0, o2, True)
    assert ag.q[s1, 2] < 0
    sarsa = _agent("td", target="sarsa")
    sarsa.q[s2] = [1.0, 3.0, 2.0]
    b = sarsa.q[s1, 0]
    sarsa.learn(o1, 0, 0.5, o2, False, next_action=0)
    assert sarsa.q[s1, 0] == pytest.approx(b + 0.7 * (0.5 + 0.95 * 1.0 - b))


def test_q_oselm_moves_only_the_taken_action():
    ag = _agent("q-oselm", target_sync=1)
    o1, o2 = _obs(dist=5.0), _obs(dist=4.9)
    q0 = ag.q_values(o1).copy()
    ag.learn(o1, 2, 0.5, o2, False)
    q1 = ag.q_values(o1)
    assert q1[0] == q0[0] and q1[1] == q0[1] and q1[2] != q0[2]
    # Repeating the same transition converges on eq. 1's fixed point for a terminal step.
    for _ in range(300):
        ag.learn(o1, 1, -1.0, o2, True)
    assert ag.q_values(o1)[1] == pytest.approx(-1.0, abs=0.05)


def test_q_oselm_target_network_is_frozen_between_syncs():
    ag = _agent("q-oselm", target_sync=5)
    o1, o2 = _obs(dist=5.0), _obs(dist=4.9)
    frozen = ag.beta_target.copy()
    for _ in range(4):
        ag.learn(o1, 0, 0.5, o2, False)
    assert np.array_equal(ag.beta_target, frozen)
    ag.learn(o1, 0, 0.5, o2, False)
    assert not np.array_equal(ag.beta_target, frozen)
    assert np.array_equal(ag.beta_target[:, 0], ag.outputs[0].beta[:, 0])


def test_q_oselm_paper_init_collects_a_batch_first():
    L = 8
    ag = _agent("q-oselm", init="paper", n_hidden=L, alpha=1e-6)
    rng = np.random.default_rng(1)
    inputs = {a: [] for a in range(3)}
    for k in range(3 * L):
        # Step 1's random initial stage: nothing is learned before the batch is complete.
        assert not ag.B.any() and not ag.beta_target.any()
        o = _obs(rng.uniform(0, 1, 16), bearing=rng.uniform(-3, 3))
        inputs[k % 3].append(ag.features(o))
        ag.learn(o, k % 3, 0.5, o, False)
    # N0 = L samples for each of the three actions: fitted once, by eq. 7 per action.
    assert ag._init_buffer is None and ag.B.all()
    assert np.array_equal(ag.beta_target, ag.B)
    off = ag.q_offset
    y = eq1_target(off, 0.5, off, ag.kappa, ag.gamma, False) - off  # Q = 0 before the fit
    for a in range(3):
        H = ag.hidden(np.array(inputs[a]))
        ref = np.linalg.solve(H.T @ H + 1e-6 * np.eye(L), H.T @ np.full(L, y))
        np.testing.assert_allclose(ag.B[:, a], ref, rtol=1e-6)


def test_pso_elm_batch_refit_fits_the_experience_and_is_deterministic():
    def run():
        ag = _agent("pso-elm-batch", n_particles=8, pso_iterations=3, n_hidden=16, fit_rounds=1)
        rng = np.random.default_rng(2)
        for _ in range(120):
            o = _obs(rng.uniform(0, 1, 16), bearing=rng.uniform(-3, 3))
            o2 = _obs(rng.uniform(0, 1, 16), bearing=rng.uniform(-3, 3))
            a = int(rng.integers(3))
            ag.learn(o, a, 0.5 if a == 0 else -0.5, o2, True)  # terminal: target = 0.7 R
        stats = ag.end_episode()
        return ag, stats

    a1, s1 = run()
    a2, s2 = run()
    assert s1 == s2 and np.array_equal(a1.W, a2.W) and np.array_equal(a1.beta, a2.beta)
    # The fit is good (validation RMSE of the terminal targets 0.7 R = +-0.35).
    assert s1["fitness"][-1] < 0.35
    o = _obs(np.full(16, 0.5))
    q = a1.q_values(o)
    assert q[0] > q[1] and q[0] > q[2]


def test_agent_state_round_trip_continues_identically():
    for algo in ("td", "q-oselm", "pso-elm", "pso-elm-batch", "q-oselm-loo",
                 "q-oselm-ensemble"):
        extra = {"n_particles": 4, "pso_iterations": 2, "n_hidden": 8} if "pso" in algo else {}
        a = _agent(algo, **extra)
        rng = np.random.default_rng(0)
        obs = [_obs(rng.uniform(0, 1, 16), bearing=rng.uniform(-3, 3)) for _ in range(40)]
        for o, o2 in zip(obs[:20], obs[1:21]):
            a.learn(o, a.act(o), 0.5, o2, False)
        a.end_episode()
        state = a.get_state()
        b = _agent(algo, **extra)
        b.set_state(state)
        for o, o2 in zip(obs[20:39], obs[21:40]):
            x, y = a.act(o), b.act(o)
            assert x == y
            a.learn(o, x, 0.1, o2, False)
            b.learn(o, y, 0.1, o2, False)
        a.end_episode()
        b.end_episode()
        assert np.array_equal(a.q_values(obs[0]), b.q_values(obs[0]))


def _plain(tree):
    """True if tree holds only dicts, lists, numpy arrays (not object arrays) and scalars."""
    if isinstance(tree, dict):
        return all(isinstance(k, str) and _plain(v) for k, v in tree.items())
    if isinstance(tree, list):
        return all(_plain(v) for v in tree)
    if isinstance(tree, np.ndarray):
        return tree.dtype.kind in "biuf"
    return tree is None or isinstance(tree, (bool, int, float, str))


def test_agent_state_is_a_plain_tree_and_a_foreign_one_is_refused():
    states = {}
    for algo in ("td", "q-oselm", "pso-elm", "pso-elm-batch", "q-oselm-loo",
                 "q-oselm-ensemble"):
        extra = {"n_particles": 4, "pso_iterations": 2, "n_hidden": 8} if "pso" in algo else {}
        a = _agent(algo, **extra)
        rng = np.random.default_rng(0)
        obs = [_obs(rng.uniform(0, 1, 16)) for _ in range(6)]
        for o, o2 in zip(obs, obs[1:]):
            a.learn(o, a.act(o), 0.5, o2, False)
        a.end_episode()
        states[algo] = a.get_state()
        assert _plain(states[algo]), algo
    with pytest.raises(ValueError, match="td"):
        _agent("q-oselm").set_state(states["td"])
    with pytest.raises(ValueError, match="shape"):
        _agent("q-oselm", n_hidden=8).set_state(states["q-oselm"])
    bad = dict(states["q-oselm"], memory=dict(states["q-oselm"]["memory"], n=10**9))
    with pytest.raises(ValueError, match="memory"):
        _agent("q-oselm").set_state(bad)


def _terminal_experience(ag, n=120, seed=2):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        o = _obs(rng.uniform(0, 1, 16), bearing=rng.uniform(-3, 3))
        o2 = _obs(rng.uniform(0, 1, 16), bearing=rng.uniform(-3, 3))
        a = int(rng.integers(3))
        ag.learn(o, a, 0.5 if a == 0 else -0.5, o2, True)  # terminal: target = 0.7 R


def test_pso_elm_swarm_chooses_the_hidden_layer_of_q_oselms_learner():
    from qoselm_mj.learn.elm import hidden_layer, pack_weights, pso_elm_fitness

    def run():
        ag = _agent("pso-elm", n_particles=12, pso_iterations=4, n_hidden=8, refit_rounds=0)
        _terminal_experience(ag)
        W0, b0 = ag.W.copy(), ag.b.copy()
        mem = ag.memory
        q_sa = ag._q_batch(mem.X[:mem.n])[np.arange(mem.n), mem.A[:mem.n]]
        y = q_sa + 0.7 * (mem.R[:mem.n] - q_sa)  # eq. 1 on terminal transitions
        stats = ag.end_episode()
        return ag, stats, (W0, b0), y

    a1, s1, (W0, b0), y = run()
    a2, s2, _, _ = run()
    assert s1 == s2 and np.array_equal(a1.W, a2.W) and np.array_equal(a1.B, a2.B)
    mem = a1.memory
    # fitness_before is Step 3's RMSE of the layer the episode ended with, on the same
    # eq. 1 targets (computed here from W0, b0, not read back from the agent) ...
    before = pso_elm_fitness(pack_weights(W0, b0)[None], mem.X[:mem.n], y, 8, 0.01,
                             outputs=mem.A[:mem.n], n_outputs=3)[0]
    assert s1["fitness_before"] == pytest.approx(before, rel=1e-9)
    # ... and the swarm found a layer that fits them better, and adopted it.
    assert s1["adopted"] and s1["fitness_after"] < before and not np.array_equal(a1.W, W0)
    cost = pso_elm_fitness(pack_weights(a1.W, a1.b)[None], mem.X[:mem.n], y, 8, 0.01,
                           outputs=mem.A[:mem.n], n_outputs=3)[0]
    assert cost == pytest.approx(s1["fitness_after"], rel=1e-9)
    # Step 7: P and beta re-initialised for the new layer: the ridge fit of each action.
    H = hidden_layer(mem.X[:mem.n], a1.W, a1.b, "sigmoid")
    for k in range(3):
        m = mem.A[:mem.n] == k
        ref = np.linalg.solve(H[m].T @ H[m] + 0.01 * np.eye(8), H[m].T @ y[m])
        np.testing.assert_allclose(a1.B[:, k], ref, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(a1.outputs[k].full_P(),
                                   np.linalg.inv(H[m].T @ H[m] + 0.01 * np.eye(8)), rtol=1e-8)


def test_pso_elm_keeps_its_layer_when_the_swarm_gains_less_than_swarm_tol():
    ag = _agent("pso-elm", n_particles=12, pso_iterations=4, n_hidden=8, refit_rounds=0,
                swarm_tol=10.0)  # the same search as above must gain 1000 %: it cannot
    _terminal_experience(ag)
    W0, b0 = ag.W.copy(), ag.b.copy()
    stats = ag.end_episode()
    assert stats["adopted"] is False and stats["fitness_after"] == stats["fitness_before"]
    assert np.array_equal(ag.W, W0) and np.array_equal(ag.b, b0) and ag.stalls == 1


def test_fitness_rows_are_all_or_evenly_spaced():
    from qoselm_mj.learn.agents.pso_elm import fitness_rows

    assert fitness_rows(120, 0) is None and fitness_rows(120, 120) is None
    assert fitness_rows(120, 500) is None
    assert fitness_rows(10, 4).tolist() == [0, 2, 5, 7]  # floor(i * 10 / 4)
    rows = fitness_rows(6000, 1000)
    assert len(rows) == 1000 and rows[0] == 0 and rows[-1] == 5994
    assert np.all(np.diff(rows) == 6)


def test_pso_elm_swarm_samples_measures_the_fitness_on_those_rows():
    """swarm_samples = k < n: Step 3's RMSE on the k evenly spaced rows of the store (the
    search's fitness_before, computed here from the layer the episode ended with); k >= n:
    the search of the default (every row), bit for bit."""
    from qoselm_mj.learn.agents.pso_elm import fitness_rows
    from qoselm_mj.learn.elm import pack_weights, pso_elm_fitness

    def run(**kw):
        ag = _agent("pso-elm", n_particles=12, pso_iterations=4, n_hidden=8, refit_rounds=0,
                    **kw)
        _terminal_experience(ag)
        W0, b0 = ag.W.copy(), ag.b.copy()
        mem = ag.memory
        q_sa = ag._q_batch(mem.X[:mem.n])[np.arange(mem.n), mem.A[:mem.n]]
        y = q_sa + 0.7 * (mem.R[:mem.n] - q_sa)  # eq. 1 on terminal transitions
        return ag, ag.end_episode(), (W0, b0), y

    full, s_full, _, _ = run()
    same, s_same, _, _ = run(swarm_samples=120)
    assert s_same == s_full and np.array_equal(same.W, full.W) and np.array_equal(same.B, full.B)
    sub, s_sub, (W0, b0), y = run(swarm_samples=30)
    mem = sub.memory
    rows = fitness_rows(mem.n, 30)
    before = pso_elm_fitness(pack_weights(W0, b0)[None], mem.X[:mem.n][rows], y[rows], 8, 0.01,
                             outputs=mem.A[:mem.n][rows], n_outputs=3)[0]
    everything = pso_elm_fitness(pack_weights(W0, b0)[None], mem.X[:mem.n], y, 8, 0.01,
                                 outputs=mem.A[:mem.n], n_outputs=3)[0]
    assert s_sub["fitness_before"] == pytest.approx(before, rel=1e-9)
    assert s_sub["fitness_before"] != pytest.approx(everything, rel=1e-6)
    if s_sub["adopted"]:  # the adopted layer's cost is measured on the same rows
        cost = pso_elm_fitness(pack_weights(sub.W, sub.b)[None], mem.X[:mem.n][rows], y[rows],
                               8, 0.01, outputs=mem.A[:mem.n][rows], n_outputs=3)[0]
        assert cost == pytest.approx(s_sub["fitness_after"], rel=1e-9)


def test_pso_elm_swarm_patience_stops_the_search():
    ag = _agent("pso-elm", n_particles=4, pso_iterations=2, n_hidden=8, swarm_patience=2,
                swarm_tol=10.0)  # no search can gain 1000 %: every one is a stall
    for ep in range(4):
        _terminal_experience(ag, n=20, seed=ep)
        stats = ag.end_episode()
        assert ("fitness_after" in stats) == (ep < 2)
    assert ag.searches == 2 and ag.stalls == 2


def test_lambda_returns_are_pengs_recursion_per_episode():
    from qoselm_mj.learn.agents.memory import lambda_returns

    rng = np.random.default_rng(3)
    n = 40
    R, V = rng.normal(size=n), rng.normal(size=n)
    T = np.zeros(n, bool)
    E = np.zeros(n, bool)
    T[9] = True  # a collision ends the first episode
    E[24] = True  # a time-limit cut ends the second
    g, lam = 0.95, 0.7
    ref = np.empty(n)
    for t in reversed(range(n)):
        if T[t]:
            ref[t] = R[t]
        elif E[t] or t == n - 1:
            ref[t] = R[t] + g * V[t]
        else:
            ref[t] = R[t] + g * ((1 - lam) * V[t] + lam * ref[t + 1])
    np.testing.assert_allclose(lambda_returns(R, T, E, V, g, lam), ref, rtol=1e-12)
    # lambda = 0 is eq. 1's one-step target; lambda = 1 the discounted episode return.
    np.testing.assert_allclose(lambda_returns(R, T, E, V, g, 0.0), R + g * np.where(T, 0, V))
    mc = lambda_returns(R, T, E, V, g, 1.0)
    assert mc[0] == pytest.approx(sum(g ** k * R[k] for k in range(10)))


def test_q_oselm_forgetting_and_repair_run_on_the_estimators_core():
    """The agent's outputs are oselm.OSELMCore objects: the same forgetting guard and
    repair the estimator tests check are what training uses."""
    import warnings

    from qoselm_mj.learn.oselm import OSELMCore

    ag = _agent("q-oselm", forgetting=0.9, episode_refit=False, n_hidden=8)
    assert all(isinstance(o, OSELMCore) for o in ag.outputs)
    o1, o2 = _obs(dist=5.0), _obs(dist=4.9)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no repair needed: the trace cap holds P
        for _ in range(5000):  # one input over and over: 7 of 8 directions unexcited
            ag.learn(o1, 0, 0.5, o2, False)
    P = ag.outputs[0].full_P()
    assert np.isfinite(P).all() and np.linalg.eigvalsh(P)[0] > 0
    assert np.trace(P) <= 8 / 0.01 * (1 + 1e-9)  # the default cap, L / alpha
    # A P that lost definiteness is repaired on the next update, as in the estimator.
    ag.outputs[1].P[...] = -np.eye(8)
    with pytest.warns(RuntimeWarning, match="positive definiteness"):
        ag.learn(o1, 1, 0.5, o2, False)
    assert ag.outputs[1].n_repairs == 1 and np.linalg.eigvalsh(ag.outputs[1].full_P())[0] > 0


def test_a_new_alpha_moves_the_ridge_prior_and_its_trace_cap():
    """apply_config (e.g. after [train] init_from) with another agent.alpha: the outputs'
    reset prior I/alpha and default trace cap L/alpha follow the new alpha."""
    ag = _agent("q-oselm", n_hidden=8)
    cfg = dict(ag.cfg, alpha=0.5)
    ag.apply_config(cfg)
    for o in ag.outputs:
        assert o.alpha == 0.5 and o.p_prior == 2.0 and o.trace_cap == 8 * 2.0


# ------------------------------------------------------------------- q-oselm-loo (PRESS)

def test_press_is_the_leave_one_out_error_of_ridge():
    from qoselm_mj.learn.agents.q_loo import press_errors

    rng = np.random.default_rng(0)
    H = rng.normal(size=(40, 12))
    y = H @ rng.normal(size=12) + rng.normal(0, 0.5, 40)
    alphas = [1e-3, 0.1, 10.0]
    brute = []
    for a in alphas:  # refit without sample i, predict it
        e = 0.0
        for i in range(len(y)):
            keep = np.arange(len(y)) != i
            Hi = H[keep]
            beta = np.linalg.solve(Hi.T @ Hi + a * np.eye(12), Hi.T @ y[keep])
            e += (y[i] - H[i] @ beta) ** 2
        brute.append(e)
    assert np.allclose(press_errors(H, y, alphas), brute)
    # fewer samples than nodes (the thin-SVD branch) against the eigendecomposition's
    few, yf = H[:9], y[:9]
    G = few.T @ few
    s, V = np.linalg.eigh(G)
    U = few @ V
    inv = 1.0 / (np.maximum(s, 0)[:, None] + np.array(alphas)[None, :])
    r = (yf[:, None] - U @ ((U.T @ yf)[:, None] * inv)) / (1 - (U * U) @ inv)
    assert np.allclose(press_errors(few, yf, alphas), (r * r).sum(0))


def test_q_oselm_loo_chooses_its_ridge_term_by_press_each_refit():
    from qoselm_mj.learn.agents.q_loo import press_errors

    ag = _agent("q-oselm-loo", n_hidden=64)
    assert ag.n_hidden == 64 and len(ag.alpha_grid) == 13
    rng = np.random.default_rng(3)
    for _ in range(300):  # terminal transitions, reward a smooth function plus noise
        b = rng.uniform(-3, 3)
        o = _obs(rng.uniform(0, 1, 16), bearing=b)
        ag.learn(o, int(rng.integers(3)), math.sin(b) + rng.normal(0, 0.3), o, True)
    mem = ag.memory
    H = ag.hidden(mem.X[:mem.n])
    y = ag.stored_targets(H, ag.hidden(mem.X2[:mem.n]))  # the refit's first eq. 1 targets
    stats = ag.end_episode()
    # the chosen alpha minimises the summed PRESS of those targets over the actions
    total = sum(press_errors(H[mem.A[:mem.n] == k], y[mem.A[:mem.n] == k], ag.alpha_grid)
                for k in range(3))
    assert stats["alpha"] == ag.loo_alpha == ag.alpha_grid[np.argmin(total)]
    assert all(o.alpha == ag.loo_alpha for o in ag.outputs)  # the online steps use it too
    assert 1e-4 < ag.loo_alpha < 100  # an inner choice: the test can tell
    # and the refit is the ridge solution with that alpha (terminal targets do not move
    # between refit rounds here: eq. 1 with no future, 0.7 R + 0.3 Q of the last round)
    y = ag.stored_targets(H, ag.hidden(mem.X2[:mem.n]))
    ag.refit_rounds = 1
    ag.refit_from_storage()
    a0 = mem.A[:mem.n] == 0
    beta = np.linalg.solve(H[a0].T @ H[a0] + ag.loo_alpha * np.eye(64), H[a0].T @ y[a0])
    assert np.allclose(ag.B[:, 0], beta, atol=1e-6)
    b = _agent("q-oselm-loo", n_hidden=64)
    b.set_state(ag.get_state())
    assert b.loo_alpha == ag.loo_alpha and b.outputs[1].alpha == ag.loo_alpha
    with pytest.raises(Exception, match="loo_alpha_max"):
        from qoselm_mj.config import resolve

        resolve("q-oselm-loo", None, ["agent.loo_alpha_min=1", "agent.loo_alpha_max=0.1"])


def test_next_q_is_the_greedy_value_or_with_sarsa_the_next_action_taken():
    Q2 = np.array([[1.0, 5.0, 2.0], [1.0, 5.0, 2.0], [3.0, 0.0, 4.0]])
    taken = np.array([0, -1, 1])  # action 0 is an action; -1: none taken (greedy)
    np.testing.assert_array_equal(next_q(Q2, taken, sarsa=True), [1.0, 5.0, 0.0])
    np.testing.assert_array_equal(next_q(Q2, taken, sarsa=False), [5.0, 5.0, 4.0])
    assert next_q(Q2[0], 0, True) == 1.0 and next_q(Q2[0], None, True) == 5.0
    assert next_q(Q2[0], 0, False) == 5.0


# ------------------------------------------------------------------------- the base's bookkeeping

def test_epsilon_without_a_decay_is_the_end_value():
    assert linear_epsilon(0, 0.3, 0.05, 0) == 0.05
    assert linear_epsilon(7, 0.3, 0.05, -1) == 0.05


def test_td_error_statistic_is_the_mean_absolute_bracket_of_one_episode():
    ag = _agent("td")
    ag.record_td_error(-0.5)  # the per-step form (a float)
    ag.record_td_error(1.5)
    ag.record_td_error(np.array([1.0, -2.0]))  # the batch form
    assert ag.end_episode()["td_error"] == pytest.approx((0.5 + 1.5 + 1.0 + 2.0) / 4)
    assert ag.episode == 1
    assert ag.end_episode()["td_error"] is None and ag.episode == 2  # nothing recorded


def test_act_explores_unless_greedy():
    ag = _agent("td", epsilon_start=1.0, epsilon_end=1.0)
    o = _obs()
    assert len({ag.act(o) for _ in range(60)}) > 1  # epsilon 1: random actions
    assert len({ag.act(o, greedy=True) for _ in range(20)}) == 1
    ag.apply_config(dict(ag.cfg, epsilon_start=0.0, epsilon_end=0.0))
    assert ag.epsilon == 0.0 and len({ag.act(o) for _ in range(20)}) == 1


def test_set_state_refuses_what_is_not_a_count_or_not_finite():
    ag = _agent("td")
    good = ag.get_state()
    for k in ("episode", "steps", "td_n"):
        for v in (1.5, -1, 2**62):
            with pytest.raises(ValueError, match=rf"^agent\.{k}: .* is not a count$"):
                ag.set_state(dict(good, **{k: v}))
        with pytest.raises(ValueError, match=rf"^agent\.{k}: "):
            ag.set_state(dict(good, **{k: True}))
        ag.set_state(dict(good, **{k: 2**62 - 1}))  # the largest count
    with pytest.raises(ValueError, match=r"^agent\.td_abs: holds NaN or infinite values$"):
        ag.set_state(dict(good, td_abs=float("nan")))
    q = good["q"].copy()
    q.flat[3] = np.inf
    with pytest.raises(ValueError, match=r"^agent\.q: holds NaN or infinite values$"):
        ag.set_state(dict(good, q=q))


def test_check_state_messages_name_the_entry():
    ag = _agent("td")
    good = ag.get_state()
    missing = {k: v for k, v in good.items() if k != "q"}
    with pytest.raises(ValueError, match=r"^agent: missing q$"):
        ag.set_state(missing)
    with pytest.raises(ValueError, match=r"^agent: unexpected extra$"):
        ag.set_state(dict(good, extra=1))
    rng = {k: v for k, v in good["rng"].items() if k != "state"}
    with pytest.raises(ValueError, match=r"^agent\.rng: missing state$"):
        ag.set_state(dict(good, rng=rng))
    rng = dict(good["rng"], bit_generator="Mersenne")
    with pytest.raises(ValueError, match=r"^agent\.rng: unknown random generator"):
        ag.set_state(dict(good, rng=rng))
    batch = _agent("pso-elm-batch", n_particles=4, pso_iterations=2, n_hidden=8)
    state = batch.get_state()
    with pytest.raises(ValueError, match=r"^agent\.last_fitness: expected a list, got str$"):
        batch.set_state(dict(state, last_fitness="x"))


def test_check_rows_names_the_shape_it_expects():
    check_rows(None, (4,), "agent.x")
    check_rows(np.zeros((2, 4)), (4,), "agent.x")
    with pytest.raises(ValueError, match=r"^agent\.x: expected an array of shape \(k, 4\), "
                                         r"got float64 \(2, 3\)$"):
        check_rows(np.zeros((2, 3)), (4,), "agent.x")
    with pytest.raises(ValueError, match=r"^agent\.x: expected an array of shape \(k, 4\), "
                                         r"got int64 \(2, 4\)$"):
        check_rows(np.zeros((2, 4), np.int64), (4,), "agent.x")  # the right shape, not floats
    with pytest.raises(ValueError, match=r"^agent\.y: expected an array of shape \(k, 2, 3\), "):
        check_rows(np.zeros((2, 3, 2)), (2, 3), "agent.y")


def test_epsilon_over_one_episode_and_a_state_that_is_not_a_table():
    assert linear_epsilon(0, 0.3, 0.05, 1) == 0.3
    assert linear_epsilon(1, 0.3, 0.05, 1) == pytest.approx(0.05)
    with pytest.raises(ValueError, match=r"^agent: expected a table, got list$"):
        _agent("td").set_state([])


# --------------------------------------------------------- q-oselm-ensemble (random layers)

def test_ensemble_q_is_the_mean_of_members_each_a_q_oselm_of_its_own_layer():
    from qoselm_mj.learn.agents.q_ensemble import member_seeds

    ag = _agent("q-oselm-ensemble", n_members=3)
    assert len(ag.members) == 3 and len({m.W.tobytes() for m in ag.members}) == 3
    assert member_seeds(0, 3) == member_seeds(0, 3) != member_seeds(1, 3)
    rng = np.random.default_rng(5)
    obs = [_obs(rng.uniform(0, 1, 16), bearing=rng.uniform(-3, 3)) for _ in range(31)]
    # a member learns exactly as a lone Q-OSELM built from the member's seed
    lone = make_agent("q-oselm", dict(defaults("q-oselm")["agent"]), ANGLES, 4.0,
                      seed=member_seeds(0, 3)[1])
    for o, o2 in zip(obs, obs[1:]):
        a = ag.act(o)
        ag.learn(o, a, 0.5 - a, o2, False)
        lone.learn(o, a, 0.5 - a, o2, False)
    ag.end_episode()
    lone.end_episode()
    assert np.array_equal(ag.members[1].B, lone.B)
    qs = np.array([m.q_values(obs[3]) for m in ag.members])
    assert np.allclose(ag.q_values(obs[3]), qs.mean(0))
    assert not np.allclose(qs[0], qs[1])  # different layers: different Q
    assert ag.leader == -1  # a new member is drawn next episode


def test_ensemble_training_episode_follows_one_member_greedily():
    ag = _agent("q-oselm-ensemble", n_members=4, epsilon_start=0.0)
    rng = np.random.default_rng(6)
    obs = [_obs(rng.uniform(0, 1, 16), bearing=rng.uniform(-3, 3)) for _ in range(60)]
    for o, o2 in zip(obs, obs[1:]):
        ag.learn(o, int(rng.integers(3)), rng.normal(), o2, False)
    ag.end_episode()
    acts = [ag.act(o) for o in obs]
    k = ag.leader
    assert 0 <= k < 4
    assert acts == [int(np.argmax(ag.members[k].q_values(o))) for o in obs]
    greedy = [ag.act(o, greedy=True) for o in obs]
    assert greedy == [int(np.argmax(ag.q_values(o))) for o in obs]
    assert greedy != acts  # the mean and one member disagree somewhere (the test can tell)
    eps = _agent("q-oselm-ensemble", n_members=4, epsilon_start=0.0, ensemble_explore="epsilon")
    eps.set_state({**ag.get_state(), "algo": "q-oselm-ensemble"})
    assert [eps.act(o) for o in obs] == greedy
    bad = ag.get_state()
    bad["leader"] = 7
    with pytest.raises(ValueError, match="leader"):
        _agent("q-oselm-ensemble", n_members=4).set_state(bad)
    with pytest.raises(ValueError, match="members"):
        _agent("q-oselm-ensemble", n_members=3).set_state(ag.get_state())


def test_td_error_is_eq1s_bracket_with_no_future_after_a_terminal_transition():
    """base.td_error (logged by TD, Q-OSELM and PSO-ELM-batch) is the bracket eq1_target
    applies: R + gamma Q(s', a') - Q(s, a), Q(s', a') = 0 when terminal; a float stays one."""
    from qoselm_mj.learn.agents.base import eq1_target, td_error

    d = td_error(2.0, 1.0, 3.0, 0.9, False)
    assert type(d) is float and d == 1.0 + 0.9 * 3.0 - 2.0
    assert td_error(2.0, 1.0, 3.0, 0.9, True) == 1.0 - 2.0
    got = td_error(np.array([2.0, 2.0]), np.array([1.0, 1.0]), np.array([3.0, np.inf]), 0.9,
                   np.array([False, True]))
    assert got.tolist() == [1.0 + 0.9 * 3.0 - 2.0, 1.0 - 2.0]
    assert eq1_target(2.0, 1.0, 3.0, 0.5, 0.9, False) == 2.0 + 0.5 * (1.0 + 0.9 * 3.0 - 2.0)


def test_r_squared_of_a_refit_against_its_definition():
    """base.r_squared (Q-OSELM's and PSO-ELM-batch's fit_r2): 1 - SS_res / SS_tot, None for
    constant targets (also with a spread below 1)."""
    from qoselm_mj.learn.agents.base import r_squared

    y, f = np.array([1.0, 2.0, 4.0]), np.array([1.5, 2.0, 3.5])
    sst = float(np.sum((y - y.mean()) ** 2))
    assert r_squared(y, f) == pytest.approx(1.0 - 0.5 / sst, rel=1e-15)
    assert r_squared(y, y) == 1.0
    small = np.array([0.0, 0.1])
    assert r_squared(small, np.array([0.01, 0.1])) == pytest.approx(1.0 - 1e-4 / 0.005)
    assert r_squared(np.ones(3), np.zeros(3)) is None


def test_check_state_names_each_bad_entry_and_what_it_expected():
    from qoselm_mj.learn.agents.base import _not_finite, check_state

    t = {"algo": "td", "w": np.zeros((2, 3)), "flag": True, "n": 3, "s": "x", "buf": None}
    check_state(t, dict(t))
    drop_w = {k: v for k, v in t.items() if k != "w"}
    for state, match in [
            ([], r"^agent: expected a table, got list$"),
            ({"algo": "td"}, r"^agent: missing w, flag, n, s, buf$"),
            (dict(t, z=1, y=2), r"^agent: unexpected z, y$"),
            (dict(drop_w, z=1), r"^agent: missing w; unexpected z$"),
            (dict(t, w=[1.0]), r"^agent\.w: expected an array, got list$"),
            (dict(t, w=np.zeros((2, 3), np.int64)),  # the right shape of the wrong kind
             r"^agent\.w: expected a float64 array of shape \(2, 3\), got int64 \(2, 3\)$"),
            (dict(t, buf=[1.0]), r"^agent\.buf: expected nothing or an array, got list$"),
            (dict(t, flag=1), r"^agent\.flag: expected true or false, got 1$"),
            (dict(t, n=True), r"^agent\.n: expected a number, got True$"),
            (dict(t, s=3), r"^agent\.s: expected a string, got 3$"),
            (dict(t, algo="sarsa"), r"^agent\.algo: the state is of a 'sarsa' agent, this is 'td'$")]:
        with pytest.raises(ValueError, match=match):
            check_state(t, state)
    tree = {"a": [np.zeros(2), np.array([1.0, np.nan])], "b": np.zeros(1)}
    assert _not_finite(tree, "agent") == "agent.a[1]"
    assert _not_finite({"a": [np.zeros(2)], "b": np.array([np.inf])}, "agent") == "agent.b"


def test_batch_sarsa_targets_take_the_greedy_action_where_none_was_taken():
    Q2 = np.array([[1.0, 5.0, 2.0], [7.0, 0.0, 3.0], [0.0, 1.0, 9.0]])
    got = next_q(Q2, np.array([-1, 2, -1]), sarsa=True)
    np.testing.assert_array_equal(got, [next_q(Q2[0], None, True), next_q(Q2[1], 2, True),
                                        next_q(Q2[2], None, True)])
    np.testing.assert_array_equal(got, [5.0, 3.0, 9.0])


def test_each_episode_reports_the_mean_td_error_of_its_own_steps():
    ag = _agent("td")
    ag.record_td_error(np.array([1.0, -3.0]))
    assert ag.end_episode()["td_error"] == 2.0
    ag.record_td_error(-0.5)
    ag.record_td_error(np.array([1.5]))
    assert ag.end_episode()["td_error"] == 1.0
    assert ag.end_episode()["td_error"] is None  # no step


def test_an_agent_takes_the_action_set_it_is_given():
    arc5 = ActionSet("arc5")
    ag = make_agent("td", dict(defaults("td")["agent"], actions="arc3"), ANGLES, 4.0, seed=0,
                    actions=arc5)
    assert ag.actions is arc5 and ag.n_actions == 5


def test_an_agent_takes_the_outcome_it_was_told_once():
    """set_outcome / _take_outcome (what return_floor "success" reads at end_episode): the
    outcome given, then None until told again (also in the mutation test's selection)."""
    from conftest import bare_q_oselm

    from qoselm_mj.config import AGENT_DEFAULTS

    a = bare_q_oselm(dict(AGENT_DEFAULTS["q-oselm"]), 2)
    assert a._take_outcome() is None  # never told
    a.set_outcome("success")
    assert a._take_outcome() == "success"
    assert a._take_outcome() is None
    a.set_outcome("collision")
    a.set_outcome("timeout")
    assert a._take_outcome() == "timeout"
