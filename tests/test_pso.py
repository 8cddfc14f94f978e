"""Tests of qoselm_mj.learn.pso: global-best PSO (eq. 2-3, Steps 1-6)."""

import pickle
import warnings

import numpy as np
import pytest

from qoselm_mj.learn.pso import (
    ParticleSwarm,
    apply_bounds,
    per_particle,
    pso_inertia,
    pso_position,
    pso_velocity,
    update_personal_best,
)


def sphere(X):
    return np.sum(X**2, axis=1)


def rosenbrock(X):
    return np.sum(100.0 * (X[:, 1:] - X[:, :-1] ** 2) ** 2 + (1.0 - X[:, :-1]) ** 2, axis=1)


def rastrigin(X):
    return 10.0 * X.shape[1] + np.sum(X**2 - 10.0 * np.cos(2.0 * np.pi * X), axis=1)


# ---------------------------------------------------------------------------
# known optima (paper constants c1 = c2 = 2, inertia 0.9 -> 0.4)
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sphere_10d(seed):
    r = ParticleSwarm(n_particles=30, bounds=(-5.12, 5.12), max_iter=300,
                      random_state=seed).minimize(sphere, 10)
    assert r.best_cost < 1e-6
    assert np.abs(r.best_position).max() < 1e-2


@pytest.mark.parametrize(
    "dims, n_particles, max_iter, cost_tol, x_tol",
    [(2, 30, 500, 1e-6, 1e-2), (3, 30, 1500, 1e-2, 0.1), (5, 40, 4000, 0.1, 0.5)],
)
@pytest.mark.parametrize("seed", [0, 1])
def test_rosenbrock(dims, n_particles, max_iter, cost_tol, x_tol, seed):
    # 5-D: cost < 0.1 rules out the local minimum near (-1, 1, 1, 1, 1) (cost ~3.93); along
    # the flat valley floor a cost of 0.04 still allows the last coordinate to be 0.3 off
    r = ParticleSwarm(n_particles=n_particles, bounds=(-5.0, 5.0), max_iter=max_iter,
                      random_state=seed).minimize(rosenbrock, dims)
    assert r.best_cost < cost_tol
    assert np.abs(r.best_position - 1.0).max() < x_tol


@pytest.mark.parametrize(
    "dims, n_particles, max_iter", [(2, 30, 300), (3, 40, 400), (5, 80, 500)]
)
@pytest.mark.parametrize("seed", [0, 1])
def test_rastrigin(dims, n_particles, max_iter, seed):
    r = ParticleSwarm(n_particles=n_particles, bounds=(-5.12, 5.12), max_iter=max_iter,
                      random_state=seed).minimize(rastrigin, dims)
    assert r.best_cost < 1e-6  # the global minimum, not one of the integer-valued local ones
    assert np.abs(r.best_position).max() < 1e-3


# ---------------------------------------------------------------------------
# behaviour
# ---------------------------------------------------------------------------


def test_seed_determinism():
    kw = dict(n_particles=20, bounds=(-3.0, 3.0), max_iter=50)
    a = ParticleSwarm(random_state=5, **kw).minimize(rastrigin, 4)
    b = ParticleSwarm(random_state=5, **kw).minimize(rastrigin, 4)
    c = ParticleSwarm(random_state=6, **kw).minimize(rastrigin, 4)
    np.testing.assert_array_equal(a.best_position, b.best_position)
    np.testing.assert_array_equal(a.history, b.history)
    assert a.best_cost == b.best_cost
    assert not np.array_equal(a.history, c.history)


def test_result_history_and_target_stop():
    r = ParticleSwarm(n_particles=20, bounds=(-5.0, 5.0), max_iter=500, target_cost=1e-3,
                      random_state=0).minimize(sphere, 5)
    assert r.reached_target and r.best_cost <= 1e-3
    assert r.n_iter < 500
    assert len(r.history) == r.n_iter
    assert r.n_evaluations == 20 * r.n_iter
    assert np.all(np.diff(r.history) <= 0)  # best cost never gets worse
    assert r.history[-1] == r.best_cost
    full = ParticleSwarm(n_particles=20, bounds=(-5.0, 5.0), max_iter=30,
                         random_state=0).minimize(sphere, 5)
    assert full.n_iter == 30 and not full.reached_target


def test_best_fitness_never_increases_over_iterations():
    # Rastrigin: the swarm's particles often get worse from one iteration to the next; its
    # best fitness (g_best, Step 4) must not, and must be the best cost evaluated so far.
    evaluated = []

    def f(X):
        costs = rastrigin(X)
        evaluated.append(costs.min())
        return costs

    best = []
    swarm = ParticleSwarm(n_particles=10, bounds=(-5.12, 5.12), max_iter=80, random_state=4)
    r = swarm.minimize(f, 4, callback=lambda s: best.append(s.gbest_cost))
    assert len(best) == len(evaluated) == 80
    assert np.any(np.diff(evaluated) > 0)  # the swarm itself does get worse at times
    assert np.all(np.diff(best) <= 0)
    np.testing.assert_array_equal(best, np.minimum.accumulate(evaluated))
    np.testing.assert_array_equal(r.history, best)


def test_objective_shape_is_validated():
    swarm = ParticleSwarm(n_particles=10, max_iter=5, random_state=0)
    with pytest.raises(ValueError, match="per-particle"):
        swarm.minimize(lambda x: float(np.sum(x**2)), 3)  # per-particle function: scalar
    with pytest.raises(ValueError, match=r"\(n_particles,\)"):
        swarm.minimize(lambda X: np.sum(X**2, axis=1, keepdims=True), 3)  # (n, 1)
    r = swarm.minimize(per_particle(lambda x: float(np.sum(x**2))), 3)  # wrapped: fine
    assert r.n_iter == 5


@pytest.mark.parametrize("boundary", ["reflect", "clip"])
def test_bounds_and_velocity_clamp_respected(boundary):
    lo = np.array([-1.0, 0.0, 2.0])
    hi = np.array([1.0, 0.5, 10.0])

    def linear(X):  # optimum on the lower wall
        return X.sum(axis=1)

    swarm = ParticleSwarm(n_particles=15, bounds=(lo, hi), boundary=boundary, max_iter=200,
                          v_max_fraction=0.5, random_state=3)
    v_max = 0.5 * (hi - lo)

    def check(s):
        X, V = s.positions, s.velocities
        assert np.all(X >= lo) and np.all(X <= hi)
        assert np.all(np.abs(V) <= v_max + 1e-12)
        assert np.all(s.pbest_positions >= lo) and np.all(s.pbest_positions <= hi)

    r = swarm.minimize(linear, 3, callback=check)
    np.testing.assert_allclose(r.best_position, lo, atol=1e-3)


def test_apply_bounds_semantics():
    X = np.array([[-1.5, 0.5, 2.25]])
    V = np.array([[-0.5, 0.1, 0.5]])
    Xr, Vr = apply_bounds(X.copy(), V.copy(), -1.0, 2.0, "reflect")
    np.testing.assert_allclose(Xr, [[-0.5, 0.5, 1.75]])
    np.testing.assert_allclose(Vr, [[0.5, 0.1, -0.5]])
    Xc, Vc = apply_bounds(X.copy(), V.copy(), -1.0, 2.0, "clip")
    np.testing.assert_allclose(Xc, [[-1.0, 0.5, 2.0]])
    np.testing.assert_allclose(Vc, [[0.0, 0.1, 0.0]])


def test_personal_and_global_bests_are_copies():
    X = np.zeros((2, 2))
    pbest = np.ones((2, 2))
    pc = np.array([1.0, 1.0])
    update_personal_best(X, np.array([0.0, 2.0]), pbest, pc)
    X += 5.0  # mutating positions afterwards must not move the personal best
    np.testing.assert_array_equal(pbest, [[0.0, 0.0], [1.0, 1.0]])

    evaluations = []

    def f(Z):
        evaluations.append(1)
        return rastrigin(Z)

    def check(s):
        # every stored best is still the point that earned its cost
        np.testing.assert_array_equal(s.pbest_costs, rastrigin(s.pbest_positions))
        assert s.gbest_cost == rastrigin(s.gbest_position[None])[0]
        assert s.gbest_cost == s.pbest_costs.min()
        assert not np.shares_memory(s._state["pbest"], s._state["X"])
        assert not np.shares_memory(s._state["gbest"], s._state["pbest"])

    swarm = ParticleSwarm(n_particles=12, bounds=(-5.12, 5.12), max_iter=60, random_state=1)
    r = swarm.minimize(f, 3, callback=check)
    r.best_position[:] = 99.0  # the result is a copy too
    assert swarm.gbest_position.max() < 99.0


def test_ask_tell_checkpoint_continues_identically():
    kw = dict(n_particles=16, bounds=(-5.0, 5.0), max_iter=40, random_state=9)
    straight = ParticleSwarm(**kw).minimize(rosenbrock, 3)

    swarm = ParticleSwarm(**kw).reset(3)
    for _ in range(15):
        X = swarm.ask()
        swarm.tell(rosenbrock(X))
    state = swarm.get_state()
    resumed = ParticleSwarm().set_state(state)
    pickled = pickle.loads(pickle.dumps(swarm))
    for s in (swarm, resumed, pickled):
        for _ in range(40 - 15):  # bounded: a tell that never counts must fail, not loop
            s.step(rosenbrock)
        assert s.done
        r = s.result()
        np.testing.assert_array_equal(r.history, straight.history)
        np.testing.assert_array_equal(r.best_position, straight.best_position)
        assert r.n_iter == straight.n_iter == 40
    # the checkpoint itself was not changed by continuing
    assert state["iteration"] == 15 and len(state["history"]) == 15


def test_warm_start_and_inertia_schedule():
    init = np.ones((1, 4))
    r = ParticleSwarm(n_particles=10, bounds=(-5.0, 5.0), max_iter=3,
                      random_state=0).minimize(rosenbrock, 4, init_positions=init)
    assert r.history[0] == 0.0
    np.testing.assert_array_equal(r.best_position, np.ones(4))
    assert pso_inertia(0, 100) == pytest.approx(0.9)
    assert pso_inertia(99, 100) == pytest.approx(0.4)
    assert pso_inertia(49.5, 100) == pytest.approx(0.65)
    assert pso_inertia(10, 100, 0.7, 0.7) == 0.7
    with pytest.raises(ValueError):
        ParticleSwarm(n_particles=2).minimize(sphere, 4, init_positions=np.ones((3, 4)))
    with pytest.raises(ValueError):
        ParticleSwarm(bounds=(1.0, -1.0)).minimize(sphere, 2)


def test_eq2_eq3():
    rng = np.random.default_rng(0)
    V, X, Pb, R1, R2 = (rng.standard_normal((3, 2)) for _ in range(5))
    G = rng.standard_normal(2)
    V1 = pso_velocity(V, X, Pb, G, 0.7, 2.0, 2.0, R1, R2)
    np.testing.assert_allclose(V1, 0.7 * V + 2 * R1 * (Pb - X) + 2 * R2 * (G - X))
    np.testing.assert_allclose(pso_position(X, V1), X + V1)


def test_tolerant_comparisons_tie_to_the_lowest_index_and_keep_what_is_there():
    from qoselm_mj.learn.pso import best_index, better, update_global_best

    c = np.array([1.0 + 3e-10, 1.0, 1.0 + 2e-10, 0.5 + 1e-10, 0.5])
    assert best_index(c) == 4 and best_index(c, rtol=1e-9) == 3  # within 1e-9: index 3
    assert best_index(np.array([np.inf, np.inf])) == 0
    assert best_index(np.array([np.inf, 2.0]), rtol=1e-9) == 1
    # a cost within rtol of the personal best is no improvement; a clear one is
    assert not better(1.0 - 1e-10, 1.0, 1e-9) and better(1.0 - 1e-6, 1.0, 1e-9)
    assert better(5.0, np.inf, 1e-9) and not better(np.inf, np.inf, 1e-9)
    X = np.eye(3)
    pb, pc = np.zeros((3, 3)), np.array([1.0, 1.0, np.inf])
    improved = update_personal_best(X, np.array([1.0 - 1e-12, 0.9, 7.0]), pb, pc, rtol=1e-9)
    assert improved.tolist() == [False, True, True]
    g, gc = update_global_best(np.array([[1.0], [2.0]]), np.array([0.9 + 1e-11, 0.9]),
                               np.array([9.0]), 2.0, rtol=1e-9)
    assert g.tolist() == [1.0] and gc == 0.9 + 1e-11


def test_swarm_path_ignores_last_bit_noise_in_costs():
    """With rtol above the objective's rounding, perturbing every cost by a few ulp (what
    another BLAS kernel does to float64 fitness) leaves the swarm's path unchanged."""
    rng = np.random.default_rng(3)
    centres = rng.uniform(-1, 1, (4, 6))

    def f(X):  # several minima of equal depth: many exact and near ties
        return np.min(np.round(((X[:, None, :] - centres) ** 2).sum(-1), 2), axis=1)

    def noisy(X):
        c = f(X)
        return c * (1 + rng.integers(-4, 5, len(c)) * np.finfo(float).eps)

    def paths(rtol):
        out = []
        for obj in (f, noisy):
            sw = ParticleSwarm(n_particles=20, max_iter=15, random_state=0, rtol=rtol)
            res = sw.minimize(obj, 6)
            out.append(np.vstack([res.best_position, sw.pbest_positions]))
        return out

    a, b = paths(1e-9)
    assert np.array_equal(a, b)
    a, b = paths(0.0)  # the control: exact comparisons follow the noise
    assert not np.array_equal(a, b)
    with pytest.raises(ValueError, match="rtol"):
        ParticleSwarm(rtol=-1.0).reset(2)


def test_parameters_are_checked_one_by_one_with_a_message():
    def refused(match, **kw):
        with pytest.raises(ValueError, match=match):
            ParticleSwarm(max_iter=2, random_state=0, **kw).minimize(sphere, 3)

    refused(r"^c1 and c2 must be non-negative$", c1=-1.0)
    refused(r"^c1 and c2 must be non-negative$", c2=-1.0)  # either one alone
    refused(r"^v_max_fraction must be in \(0, 1\], got 0\.0$", v_max_fraction=0.0)
    refused(r"^bounds must be finite with hi > lo in every dimension$", bounds=(1.0, 1.0))
    a = ParticleSwarm(inertia=0.7, max_iter=3, random_state=1).minimize(sphere, 3)
    b = ParticleSwarm(inertia=(0.7, 0.7), max_iter=3, random_state=1).minimize(sphere, 3)
    assert a.best_cost == b.best_cost  # a number is a constant inertia
    assert ParticleSwarm().n_particles == 30


def test_a_nan_cost_never_becomes_the_best_and_a_scalar_cost_is_explained():
    def nan_first(X):
        c = sphere(X)
        c[0] = np.nan
        return c

    res = ParticleSwarm(n_particles=6, max_iter=3, random_state=2).minimize(nan_first, 2)
    assert np.isfinite(res.best_cost)
    with pytest.raises(ValueError, match=r"Did you pass a per-particle function f\(x\) -> "
                                         r"float\? Wrap it with qoselm_mj\.learn\.pso"):
        ParticleSwarm(max_iter=2, random_state=0).minimize(lambda X: 1.0, 2)


def test_a_bad_random_state_is_named():
    swarm = ParticleSwarm(n_particles=4, max_iter=2, random_state=3)
    swarm.minimize(sphere, 2)
    state = swarm.get_state()
    state["rng_state"] = dict(state["rng_state"], bit_generator="Nope")
    with pytest.raises(ValueError, match=r"^swarm\.rng_state: unknown random generator"):
        ParticleSwarm().set_state(state)


def test_bounds_reflect_by_default_and_a_coordinate_on_the_wall_keeps_its_velocity():
    X, V = np.array([[1.5, 1.0, -1.2]]), np.array([[1.0, 1.0, -1.0]])
    apply_bounds(X, V, -1.0, 1.0)  # "reflect"
    np.testing.assert_allclose(X, [[0.5, 1.0, -0.8]])
    np.testing.assert_array_equal(V, [[-1.0, 1.0, 1.0]])  # on the wall: not reversed


def test_defaults_compare_costs_exactly():
    from qoselm_mj.learn.pso import better, update_global_best

    assert better(1.0 - 1e-12, 1.0)  # rtol 0: any improvement counts
    g, c = update_global_best(np.array([[3.0]]), np.array([1.0 - 1e-12]), np.array([0.0]), 1.0)
    assert c == 1.0 - 1e-12 and g[0] == 3.0


def test_warm_start_is_clipped_into_the_box_and_ask_tell_reports_an_early_stop():
    swarm = ParticleSwarm(n_particles=4, bounds=(-1.0, 1.0), max_iter=5, random_state=4)
    swarm.reset(2, init_positions=np.array([[-5.0, 0.25]]))
    np.testing.assert_array_equal(swarm.ask()[0], [-1.0, 0.25])
    with pytest.raises(ValueError, match=r"^tell expects 4 costs, got shape \(3,\)$"):
        swarm.tell(np.zeros(3))
    swarm.tell(sphere(swarm.ask()))
    assert swarm.result().message == "stopped early"


def test_apply_bounds_names_an_unknown_wall_mode():
    X, V = np.zeros((1, 2)), np.zeros((1, 2))
    with pytest.raises(ValueError, match=r"^boundary must be 'reflect' or 'clip', got 'wrap'$"):
        apply_bounds(X, V, -1.0, 1.0, "wrap")


def test_the_moves_run_the_inertia_from_w_start_to_w_end():
    # With c1 = c2 = 0 eq. 2 is V <- w V: after the U_max - 1 moves (iterations
    # u = 0 .. U_max - 2) each |velocity| is |V0| times the product of the linear schedule
    # w_u = w_start + (w_end - w_start) u / (U_max - 2), which ends exactly at w_end.
    U, ws, we = 5, 0.9, 0.4
    swarm = ParticleSwarm(n_particles=4, c1=0.0, c2=0.0, inertia=(ws, we), max_iter=U,
                          bounds=(-10.0, 10.0), random_state=4).reset(3)
    V0 = swarm.get_state()["V"]
    for _ in range(U):  # bounded (step is a no-op once done)
        swarm.step(sphere)
    assert swarm.done and swarm.iteration == U
    factor = np.prod([ws + (we - ws) * u / (U - 2) for u in range(U - 1)])
    np.testing.assert_allclose(np.abs(swarm.get_state()["V"]), np.abs(V0) * factor, rtol=1e-12)


def test_the_inertia_schedule_at_its_ends():
    assert pso_inertia(1, 2) == 0.4  # two iterations: w_start then w_end
    assert pso_inertia(0, 1) == 0.9  # one iteration: w_start
    assert pso_inertia(150, 100) == pytest.approx(0.4)  # past U_max - 1: stays at w_end
    assert pso_inertia(-3, 100) == pytest.approx(0.9)


def test_a_swarm_says_why_it_stopped_and_is_a_no_op_once_done():
    kw = dict(n_particles=5, bounds=(-2.0, 2.0), random_state=3)
    full = ParticleSwarm(max_iter=4, **kw).minimize(sphere, 2)
    assert full.message == "maximum number of iterations U_max=4 reached" and full.n_iter == 4
    hit = ParticleSwarm(max_iter=50, target_cost=10.0, **kw).minimize(sphere, 2)
    assert hit.message == "target cost 10.0 reached" and hit.reached_target
    early = ParticleSwarm(max_iter=50, **kw).minimize(sphere, 2, callback=lambda s: True)
    assert early.message == "stopped early" and early.n_iter == 1

    swarm = ParticleSwarm(max_iter=2, **kw)
    best = swarm.minimize(sphere, 2).best_cost
    calls = []
    assert swarm.step(lambda X: calls.append(X) or sphere(X)) == best
    assert calls == [] and swarm.iteration == 2  # done: no evaluation, no move


def test_a_swarm_before_reset_and_the_particle_count_are_checked():
    with pytest.raises(RuntimeError, match=r"^call reset\(dims\) \(or minimize\) first$"):
        ParticleSwarm().ask()
    for bad in (0, 2.0):
        with pytest.raises(ValueError, match=rf"^n_particles must be a positive integer, "
                                             rf"got {bad!r}$"):
            ParticleSwarm(n_particles=bad, max_iter=2).minimize(sphere, 2)
    one = ParticleSwarm(n_particles=1, max_iter=3, random_state=0).minimize(sphere, 2)
    assert one.n_evaluations == 3  # a swarm of one particle is allowed
    assert ParticleSwarm().max_iter == 100  # U_max's default, beside n_particles' 30


def test_per_particle_unwraps_and_get_state_copies_the_parameters_deeply():
    import inspect

    def f(x):
        return float(np.sum(x**2))

    assert inspect.unwrap(per_particle(f)) is f
    lo, hi = np.zeros(2), np.ones(2)
    swarm = ParticleSwarm(n_particles=3, max_iter=2, bounds=(lo, hi), random_state=0)
    swarm.minimize(sphere, 2)
    state = swarm.get_state()
    hi[:] = 5.0  # the caller's array changes later
    np.testing.assert_array_equal(state["params"]["bounds"][1], [1.0, 1.0])


def test_each_parameter_check_has_its_boundary_and_its_message():
    def refused(match, dims=2, **kw):
        with pytest.raises(ValueError, match=match):
            ParticleSwarm(**{"max_iter": 2, **kw}).minimize(sphere, dims)

    refused(r"^dims must be a positive integer, got 0$", dims=0)
    refused(r"^dims must be a positive integer, got 2\.0$", dims=2.0)
    refused(r"^max_iter must be a positive integer, got 0$", max_iter=0)
    refused(r"^max_iter must be a positive integer, got 2\.0$", max_iter=2.0)
    refused(r"^rtol must be in \[0, 1\), got 1\.0$", rtol=1.0)
    refused(r"^v_max_fraction must be in \(0, 1\], got 1\.5$", v_max_fraction=1.5)
    refused(r"^boundary must be 'reflect' or 'clip', got 'wrap'$", boundary="wrap")
    refused(r"^inertia must be a float or \(w_start, w_end\), got \(0\.9, 0\.6, 0\.4\)$",
            inertia=(0.9, 0.6, 0.4))
    ok = ParticleSwarm(n_particles=3, max_iter=1, v_max_fraction=1.0, random_state=0)
    assert ok.minimize(sphere, 1).n_iter == 1  # one dimension, one iteration, the full box


# ---------------------------------------------------------------------------
# issue 20, mutation test of pso.py (m20c): the survivors of its first full run
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["reflect", "clip"])
def test_a_coordinate_on_the_lower_wall_is_inside_and_keeps_its_velocity(mode):
    X, V = np.array([[-1.0, 0.0]]), np.array([[-0.5, 0.25]])
    apply_bounds(X, V, -1.0, 1.0, mode)
    np.testing.assert_array_equal(X, [[-1.0, 0.0]])
    np.testing.assert_array_equal(V, [[-0.5, 0.25]])  # [lo, hi] is closed: not past the wall


def test_reflection_at_a_lower_wall_other_than_minus_one_is_2lo_minus_x():
    # x -> 2 lo - x; with lo = -1 the mirror cannot tell 2 lo from 2 / lo, so lo = -2 and 0.5
    X, V = np.array([[-2.5, 0.25]]), np.array([[-1.0, -1.0]])
    apply_bounds(X, V, np.array([-2.0, 0.5]), np.array([2.0, 3.0]), "reflect")
    np.testing.assert_array_equal(X, [[-1.5, 0.75]])
    np.testing.assert_array_equal(V, [[1.0, 1.0]])


def test_the_box_of_a_checkpoint_is_float64_whatever_the_type_of_the_bounds():
    state = ParticleSwarm(n_particles=2, max_iter=2, bounds=(0, 3), random_state=0).reset(2)
    st = state.get_state()
    assert st["lo"].dtype == np.float64 and st["hi"].dtype == np.float64
    np.testing.assert_array_equal(st["hi"], [3.0, 3.0])


def test_a_warm_start_of_the_wrong_shape_is_refused_with_its_shape():
    swarm = ParticleSwarm(n_particles=3, max_iter=2, random_state=0)
    for bad in (np.zeros((1, 1)), np.zeros((1, 3)), np.zeros((4, 2))):
        with pytest.raises(ValueError, match=rf"^init_positions must have shape \(k <= 3, 2\), "
                                             rf"got \({bad.shape[0]}, {bad.shape[1]}\)$"):
            swarm.reset(2, init_positions=bad)


def test_a_warm_start_above_the_box_is_clipped_to_its_upper_wall():
    swarm = ParticleSwarm(n_particles=3, bounds=(-1.0, 2.0), max_iter=2, random_state=0)
    swarm.reset(2, init_positions=[[5.0, -5.0], [1.5, 9.0]])
    np.testing.assert_array_equal(swarm.ask()[:2], [[2.0, -1.0], [1.5, 2.0]])


def test_a_cost_equal_to_the_target_stops_the_swarm():
    # Step 6: stop once the best cost is <= target_cost
    res = ParticleSwarm(n_particles=3, max_iter=10, target_cost=0.5,
                        random_state=0).minimize(lambda X: np.full(len(X), 0.5), 2)
    assert res.reached_target and res.n_iter == 1
    assert res.message == "target cost 0.5 reached"


def test_tell_decides_on_float64_costs():
    # a longdouble cost below the personal best by less than float64 resolves is a tie
    # in float64, and a tie keeps the personal best (the decisions do not depend on
    # precision beyond float64)
    if np.finfo(np.longdouble).eps >= np.finfo(np.float64).eps:
        pytest.skip("longdouble is float64 here")
    swarm = ParticleSwarm(n_particles=1, max_iter=3, random_state=0).reset(2)
    swarm.tell([1.0])
    p0 = swarm.pbest_positions
    assert not np.array_equal(swarm.ask(), p0)  # the particle has moved
    swarm.tell(np.array([np.longdouble(1) - np.longdouble(2) ** -60]))
    np.testing.assert_array_equal(swarm.pbest_positions, p0)
    assert swarm.pbest_costs[0] == 1.0


def test_a_nan_told_directly_is_never_a_best():
    swarm = ParticleSwarm(n_particles=3, max_iter=3, random_state=0).reset(2)
    assert swarm.tell([np.nan, 2.0, np.nan]) == 2.0
    np.testing.assert_array_equal(swarm.pbest_costs, [np.inf, 2.0, np.inf])
    assert swarm.tell([np.nan, np.nan, np.nan]) == 2.0


def test_a_state_saved_before_rtol_existed_resumes_with_exact_comparisons():
    costs = [[4.0, 3.0, 5.0], [2.0, 2.5, 1.0], [1.5, 0.5, 0.9]]
    ref = ParticleSwarm(n_particles=3, max_iter=4, random_state=1).reset(2)
    ref.tell(costs[0])
    state = ref.get_state()
    del state["params"]["rtol"]
    old = ParticleSwarm.__new__(ParticleSwarm).set_state(state)
    assert not hasattr(old, "rtol")
    for c in costs[1:]:
        assert old.tell(c) == ref.tell(c)
    np.testing.assert_array_equal(old.pbest_costs, [1.5, 0.5, 0.9])  # rtol 0: every drop
    np.testing.assert_array_equal(old.positions, ref.positions)


@pytest.mark.parametrize("boundary", ["reflect", "clip"])
def test_each_move_is_eq2_and_eq3_written_out(boundary):
    # Step 5 against its closed form: R1, R2 ~ U(0, 1) per particle and dimension (drawn in
    # that order), w_u = w_start + (w_end - w_start) u / (U_max - 2), eq. 2, the clamp
    # |V| <= v_max_fraction (hi - lo), eq. 3, then the walls of `boundary`
    n, d, U, (ws, we), c1, c2 = 4, 3, 4, (0.7, 0.2), 1.5, 2.5
    lo, hi = np.array([0.0, -1.0, 0.0]), np.array([1.0, 1.0, 0.5])
    swarm = ParticleSwarm(n_particles=n, c1=c1, c2=c2, inertia=(ws, we), v_max_fraction=1.0,
                          bounds=(lo, hi), boundary=boundary, max_iter=U,
                          random_state=5).reset(d)
    walls = 0
    for u in range(U - 1):
        st = swarm.get_state()
        X, V = st["X"], st["V"]
        swarm.tell(sphere(X - 0.3))
        rs = st["rng_state"]
        rng = np.random.Generator(getattr(np.random, rs["bit_generator"])())
        rng.bit_generator.state = rs
        R1, R2 = rng.random((n, d)), rng.random((n, d))
        w = ws + (we - ws) * u / (U - 2)
        Vn = w * V + c1 * R1 * (swarm.pbest_positions - X) + c2 * R2 * (swarm.gbest_position - X)
        Vn = np.minimum(np.maximum(Vn, -(hi - lo)), hi - lo)
        Xn = X + Vn
        out = (Xn < lo) | (Xn > hi)
        walls += out.sum()
        if boundary == "reflect":
            Xn = np.where(Xn < lo, 2 * lo - Xn, np.where(Xn > hi, 2 * hi - Xn, Xn))
            Vn = np.where(out, -Vn, Vn)
        else:
            Vn = np.where(out, 0.0, Vn)
        Xn = np.minimum(np.maximum(Xn, lo), hi)
        np.testing.assert_allclose(swarm.positions, Xn, rtol=0, atol=1e-15)
        np.testing.assert_allclose(swarm.velocities, Vn, rtol=0, atol=1e-15)
    assert walls > 0  # the walls were exercised


def test_tell_counts_each_iteration_and_the_swarm_stops_after_u_max():
    # Step 6 by hand, a bounded number of ask/tell rounds: a tell that does not count its
    # iteration (or counts down) fails here instead of looping until mutmut's CPU limit
    swarm = ParticleSwarm(n_particles=3, max_iter=4, random_state=0).reset(2)
    for u in range(4):
        assert not swarm.done and swarm.iteration == u
        swarm.tell(sphere(swarm.ask()))
    assert swarm.done and swarm.iteration == 4
    res = ParticleSwarm(n_particles=3, max_iter=4, random_state=0).minimize(sphere, 2)
    assert res.n_iter == 4 and len(res.history) == 4 and res.n_evaluations == 12


def test_a_tolerant_comparison_scales_with_the_cost_and_is_made_in_float64():
    from qoselm_mj.learn.pso import best_index, better

    # cost < than - rtol |than|: the margin is rtol times |than| (1e-9 * 2 here), not rtol / |than|
    assert not better(2.0 - 1e-9, 2.0, 1e-9) and better(2.0 - 3e-9, 2.0, 1e-9)
    # both sides float64 whatever they came as: 1 + 2**-60 in long double rounds to 1.0
    tiny = np.longdouble(2) ** -60
    assert not better(1.0, np.longdouble(1) + tiny)
    assert best_index(np.array([np.longdouble(1) + tiny, np.longdouble(1)])) == 0
    # an infinite best is compared as it is, without a warning (inf - rtol inf is NaN)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert better(5.0, np.inf, 1e-9) and not better(np.inf, np.inf, 1e-9)


def test_the_global_best_is_replaced_only_by_a_personal_best_clearly_better():
    from qoselm_mj.learn.pso import update_global_best

    # Step 4 with rtol: a personal best within rtol below g_best is a tie: g_best stays
    g, gc = update_global_best(np.array([[1.0]]), np.array([1.0 - 1e-12]), np.array([9.0]), 1.0,
                               rtol=1e-9)
    assert g.tolist() == [9.0] and gc == 1.0
