"""Tests of qoselm_mj.learn.elm and .estimators: batch ELM (eq. 4-6) and OS-ELM (eq. 7-20)."""

import pickle
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

from qoselm_mj.learn import elm
from qoselm_mj.learn.elm import (
    hidden_layer,
    make_pso_elm_objective,
    output_weights_ridge,
    pack_weights,
    pso_elm_fitness,
    unpack_weights,
)
from qoselm_mj.learn.estimators import ELMRegressor, NotFittedError, OSELMRegressor
from qoselm_mj.learn.oselm import oselm_update_chunk

REPO = Path(__file__).resolve().parents[1]


def rel(a, b):
    return np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(np.asarray(b))


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    N, n, m = 400, 5, 3
    X = rng.standard_normal((N, n))
    Y = np.sin(X @ rng.standard_normal((n, m))) + 0.1 * rng.standard_normal((N, m))
    return X, Y


def ridge_closed_form(H, T, alpha):
    L = H.shape[1]
    return np.linalg.solve(H.T @ H + alpha * np.eye(L), H.T @ T)


# ---------------------------------------------------------------------------
# batch ELM
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("activation", ["sigmoid", "tanh", "relu", "sin"])
def test_hidden_layer_is_eq4(activation):
    rng = np.random.default_rng(1)
    X, W, b = rng.standard_normal((7, 3)), rng.standard_normal((3, 5)), rng.standard_normal(5)
    Z = X @ W + b
    expected = {
        "sigmoid": 1.0 / (1.0 + np.exp(-Z)),
        "tanh": np.tanh(Z),
        "relu": np.maximum(Z, 0),
        "sin": np.sin(Z),
    }[activation]
    np.testing.assert_allclose(hidden_layer(X, W, b, activation), expected, rtol=1e-14, atol=1e-15)


def test_ridge_elm_matches_closed_form(data):
    X, Y = data
    est = ELMRegressor(n_hidden=30, alpha=1e-2, random_state=3).fit(X, Y)
    H = hidden_layer(X, est.W_, est.b_, "sigmoid")
    np.testing.assert_array_equal(est.hidden_matrix(X), H)
    assert rel(est.beta_, ridge_closed_form(H, Y, 1e-2)) < 1e-10
    np.testing.assert_allclose(est.predict(X), H @ est.beta_, rtol=1e-12)
    assert est.predict(X).shape == Y.shape
    y1 = ELMRegressor(n_hidden=30, alpha=1e-2, random_state=3).fit(X, Y[:, 0]).predict(X)
    assert y1.shape == (len(X),)
    np.testing.assert_allclose(y1, est.predict(X)[:, 0], rtol=1e-10)


def test_alpha_zero_is_pseudo_inverse(data):
    X, Y = data
    for N, L in [(200, 20), (15, 40)]:  # over- and under-determined (min-norm) cases
        est = ELMRegressor(n_hidden=L, alpha=0.0, activation="tanh", random_state=4).fit(X[:N], Y[:N])
        H = hidden_layer(X[:N], est.W_, est.b_, "tanh")
        assert rel(est.beta_, np.linalg.pinv(H) @ Y[:N]) < 1e-8


def test_fit_with_weights_and_functional_helpers(data):
    X, Y = data
    rng = np.random.default_rng(5)
    W, b = rng.uniform(-1, 1, (5, 16)), rng.uniform(-1, 1, 16)
    est = ELMRegressor(n_hidden=16, alpha=1e-3).fit_with_weights(X[:300], Y[:300], W, b)
    beta = output_weights_ridge(hidden_layer(X[:300], W, b), Y[:300], 1e-3)  # eq. 4-6
    pred = hidden_layer(X[300:], W, b) @ beta
    np.testing.assert_allclose(beta, est.beta_, rtol=1e-12)
    np.testing.assert_allclose(pred, est.predict(X[300:]), rtol=1e-12)
    theta = pack_weights(W, b)
    W2, b2 = unpack_weights(theta, 5, 16)
    np.testing.assert_array_equal(W2, W)
    np.testing.assert_array_equal(b2, b)
    with pytest.raises(ValueError):
        unpack_weights(theta[:-1], 5, 16)
    with pytest.raises(ValueError):
        ELMRegressor(n_hidden=16).fit_with_weights(X, Y, W[:, :3], b)
    obj = make_pso_elm_objective(X[:300], Y[:300], X[300:], Y[300:], 16, alpha=1e-3,
                                 dtype=np.float64)
    costs = obj(np.stack([theta, theta]))
    rmse = np.sqrt(np.mean((pred - Y[300:]) ** 2))
    np.testing.assert_allclose(costs, [rmse, rmse], rtol=1e-12)
    fast = make_pso_elm_objective(X[:300], Y[:300], X[300:], Y[300:], 16, alpha=1e-3)
    np.testing.assert_allclose(fast(np.stack([theta, theta])), [rmse, rmse], rtol=1e-4)
    # Training-sample fitness (Step 3): the RMSE of the fitted outputs, from the normal
    # equations, per output column on its own rows, for a whole swarm at once.
    rng2 = np.random.default_rng(6)
    swarm = rng2.uniform(-1, 1, (5, theta.size))
    y1, cols = Y[:300, 0], rng2.integers(0, 3, 300)
    got = pso_elm_fitness(swarm, X[:300], y1, 16, 1e-3, outputs=cols, n_outputs=3,
                          dtype=np.float64, block=2)
    for p, c in zip(swarm, got):
        Wp, bp = unpack_weights(p, 5, 16)
        H = hidden_layer(X[:300], Wp, bp, "sigmoid")
        res = [y1[cols == k] - H[cols == k] @ output_weights_ridge(H[cols == k], y1[cols == k],
                                                                     1e-3) for k in range(3)]
        assert c == pytest.approx(np.sqrt(np.mean(np.concatenate(res) ** 2)), rel=1e-9)



def test_fitness_particle_by_particle_is_the_stacked_computation_bit_for_bit():
    # pso_elm_fitness walks the particles one by one (hidden matrix, sigmoid with the sign
    # folded into W and b, Gram blocks): the costs must equal, bit for bit, those of the
    # stacked (p, N, L) computation it replaced, here written out as the reference.
    from qoselm_mj.learn.elm import _sigmoid_exp

    rng = np.random.default_rng(11)
    d, L, nA = 8, 12, 3
    for N in (1, 40, 333):
        X = rng.uniform(-1, 1, (N, d))
        T = rng.normal(size=N)
        A = rng.integers(0, nA, N)
        swarm = rng.uniform(-1, 1, (9, d * L + L))
        order = np.argsort(A, kind="stable")
        Xs, Ts = X[order], T[order].reshape(-1, 1)
        edges = np.concatenate([[0], np.cumsum(np.bincount(A, minlength=nA))])
        W = swarm[:, :d * L].reshape(-1, d, L)
        H = np.matmul(Xs, W)
        H += swarm[:, None, d * L:]
        _sigmoid_exp(H, H)
        sse = np.zeros(len(swarm))
        for a, z in zip(edges[:-1], edges[1:]):
            if z <= a:
                continue
            Hg = H[:, a:z, :]
            G = np.matmul(Hg.transpose(0, 2, 1), Hg)
            G[:, np.arange(L), np.arange(L)] += 0.01
            C = np.matmul(Hg.transpose(0, 2, 1), Ts[a:z])
            beta = np.linalg.solve(G, C)
            sse += (float(np.sum(Ts[a:z] ** 2)) - np.einsum("plm,plm->p", beta, C)
                    - 0.01 * np.einsum("plm,plm->p", beta, beta))
        ref = np.sqrt(np.maximum(sse, 0.0) / N)
        got = pso_elm_fitness(swarm, X, T, L, 0.01, outputs=A, n_outputs=nA, block=4)
        assert np.array_equal(got, ref), (N, got - ref)

def test_ridge_fallback_when_cholesky_fails():
    # exactly singular H'H with a tiny alpha that Cholesky may reject -> stacked lstsq
    H = np.ones((10, 4))
    T = np.arange(10.0)[:, None]
    beta = output_weights_ridge(H, T, 1e-300)
    assert np.isfinite(beta).all()
    assert rel(H @ beta, H @ (np.linalg.pinv(H) @ T)) < 1e-8


@pytest.mark.parametrize("shape", [(), (2,)])
def test_ridge_fallback_is_the_same_ridge_solution(monkeypatch, shape):
    """The stacked least squares [H; sqrt(alpha) I] beta = [T; 0] that replaces a failed
    Cholesky solve gives eq. 6's (H'H + alpha I)^-1 H'T, for a 1-D and a 2-D T."""
    import scipy.linalg

    def refuse(*a, **k):
        raise np.linalg.LinAlgError("not positive definite")

    rng = np.random.default_rng(3)
    H = rng.normal(size=(12, 4))
    T = rng.normal(size=(12,) + shape)
    alpha = 0.7  # far from 1: alpha I in place of sqrt(alpha) I would show
    exact = np.linalg.solve(H.T @ H + alpha * np.eye(4), H.T @ T)
    monkeypatch.setattr(scipy.linalg, "cho_factor", refuse)
    beta = output_weights_ridge(H, T, alpha)
    assert beta.shape == exact.shape
    np.testing.assert_allclose(beta, exact, rtol=1e-10, atol=1e-12)


def test_seed_determinism_and_param_validation(data):
    X, Y = data
    a = ELMRegressor(n_hidden=8, random_state=7).fit(X, Y)
    b = ELMRegressor(n_hidden=8, random_state=7).fit(X, Y)
    c = ELMRegressor(n_hidden=8, random_state=8).fit(X, Y)
    np.testing.assert_array_equal(a.W_, b.W_)
    assert not np.array_equal(a.W_, c.W_)
    for bad in [dict(n_hidden=0), dict(activation="nope"), dict(alpha=-1.0)]:
        with pytest.raises(ValueError):
            ELMRegressor(**bad).fit(X, Y)
    with pytest.raises(NotFittedError):
        ELMRegressor().predict(X)


# ---------------------------------------------------------------------------
# OS-ELM equals the batch ridge ELM after any split
# ---------------------------------------------------------------------------


def _run_split(X, Y, W, b, alpha, init, n0, sizes, activation):
    est = OSELMRegressor(n_hidden=W.shape[1], alpha=alpha, init=init, activation=activation)
    if n0:
        est.fit_with_weights(X[:n0], Y[:n0], W, b)
    else:
        est.initialize(X.shape[1], Y.shape[1] if Y.ndim == 2 else 1, W, b)
    i = n0
    for k in sizes:
        est.partial_fit(X[i:i + k], Y[i:i + k])
        i += k
    assert i == len(X)
    return est


@pytest.mark.parametrize("init", ["ridge", "paper"])
@pytest.mark.parametrize("activation", ["sigmoid", "tanh", "relu"])
def test_oselm_equals_batch_after_any_split(data, init, activation):
    X, Y = data
    N, L, alpha = len(X), 24, 1e-3
    batch = ELMRegressor(n_hidden=L, alpha=alpha, activation=activation, random_state=11).fit(X, Y)
    rng = np.random.default_rng(12)
    splits = []
    for _ in range(4):  # random initial batch + mixed chunk sizes (1 included)
        n0 = int(rng.integers(L, 80)) if init == "paper" else int(rng.integers(0, 80))
        sizes, left = [], N - n0
        while left:
            k = min(left, int(rng.choice([1, 1, 2, 3, 7, 30, 101])))
            sizes.append(k)
            left -= k
        splits.append((n0, sizes))
    n0 = L if init == "paper" else 0
    splits.append((n0, [1] * (N - n0)))  # one sample at a time
    splits.append((n0 + 1, [N - n0 - 1]))  # one large chunk (processed in blocks of L rows)
    for n0, sizes in splits:
        est = _run_split(X, Y, batch.W_, batch.b_, alpha, init, n0, sizes, activation)
        assert rel(est.beta_, batch.beta_) < 1e-8, (n0, sizes[:5])
        H = hidden_layer(X, batch.W_, batch.b_, activation)
        P_batch = np.linalg.inv(H.T @ H + alpha * np.eye(L))
        assert rel(est.P_, P_batch) < 1e-8


def test_oselm_single_output_and_unfitted_partial_fit(data):
    X, Y = data
    y = Y[:, 1]
    est = OSELMRegressor(n_hidden=16, alpha=1e-2, random_state=2)
    for i in range(0, len(X), 5):  # starts from P0 = I/alpha on the first call
        est.partial_fit(X[i:i + 5], y[i:i + 5])
    batch = ELMRegressor(n_hidden=16, alpha=1e-2).fit_with_weights(X, y, est.W_, est.b_)
    assert rel(est.beta_, batch.beta_) < 1e-8
    assert est.predict(X).shape == y.shape
    np.testing.assert_allclose(est.predict(X), batch.predict(X), rtol=1e-7, atol=1e-9)


def test_paper_init_exact_eq7_and_requirements(data):
    X, Y = data
    L = 20
    est = OSELMRegressor(n_hidden=L, alpha=0.0, init="paper", random_state=0).fit(X[:50], Y[:50])
    for i in range(50, len(X), 10):
        est.partial_fit(X[i:i + 10], Y[i:i + 10])
    H = hidden_layer(X, est.W_, est.b_, "sigmoid")
    assert rel(est.beta_, np.linalg.pinv(H) @ Y) < 1e-8
    with pytest.raises(ValueError, match="N0 >= n_hidden"):
        OSELMRegressor(n_hidden=L, init="paper").fit(X[: L - 1], Y[: L - 1])
    with pytest.raises(ValueError, match="alpha > 0"):
        OSELMRegressor(init="ridge", alpha=0.0).fit(X, Y)
    with pytest.raises(ValueError):
        OSELMRegressor(init="paper").initialize(5, 3)


def test_chunk_and_one_sample_kernels_agree_with_forgetting(data):
    X, Y = data
    L, alpha, lam = 16, 1e-2, 0.97
    ref = OSELMRegressor(n_hidden=L, alpha=alpha, forgetting=lam, max_trace=1e300, random_state=1)
    ref.initialize(5, 3)
    chunked = OSELMRegressor(n_hidden=L, alpha=alpha, forgetting=lam, max_trace=1e300)
    chunked.initialize(5, 3, ref.W_, ref.b_)
    N = 150
    for i in range(N):
        ref.partial_fit_one(X[i], Y[i])
    for i in range(0, N, 10):
        chunked.partial_fit(X[i:i + 10], Y[i:i + 10])
    assert rel(chunked.beta_, ref.beta_) < 1e-8
    assert rel(chunked.P_, ref.P_) < 1e-8
    # both equal exponentially weighted ridge least squares with a fading prior
    H = hidden_layer(X[:N], ref.W_, ref.b_, "sigmoid")
    w = lam ** np.arange(N - 1, -1, -1)
    A = lam**N * alpha * np.eye(L) + (H * w[:, None]).T @ H
    beta = np.linalg.solve(A, (H * w[:, None]).T @ Y[:N])
    assert rel(ref.beta_, beta) < 1e-8
    assert rel(ref.P_, np.linalg.inv(A)) < 1e-8


def test_oselm_update_chunk_is_eq16_eq20():
    rng = np.random.default_rng(3)
    L, k, m = 6, 3, 2
    A = rng.standard_normal((L, L))
    P = A @ A.T + np.eye(L)
    beta = rng.standard_normal((L, m))
    H, T = rng.standard_normal((k, L)), rng.standard_normal((k, m))
    P1, beta1 = oselm_update_chunk(P, beta, H, T)
    P_eq16 = P - P @ H.T @ np.linalg.inv(np.eye(k) + H @ P @ H.T) @ H @ P
    beta_eq20 = beta + P_eq16 @ H.T @ (T - H @ beta)
    np.testing.assert_allclose(P1, P_eq16, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(beta1, beta_eq20, rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------------------
# the fast one-sample path
# ---------------------------------------------------------------------------


def test_fast_path_matches_estimator_and_updates_in_place(data):
    X, Y = data
    est = OSELMRegressor(n_hidden=12, alpha=1e-2, random_state=0).fit(X[:50], Y[:50])
    P_obj, beta_obj = est._core.P, est.beta_
    P_before = est.P_
    np.testing.assert_allclose(
        est.hidden(X[60]), hidden_layer(X[60:61], est.W_, est.b_, "sigmoid")[0], rtol=1e-14
    )
    np.testing.assert_allclose(est.predict_one(X[60]), est.predict(X[60:61])[0], rtol=1e-12)
    h = est.hidden(X[60])
    np.testing.assert_allclose(est.predict_hidden(h), est.predict_one(X[60]), rtol=1e-14)
    est.partial_fit_one(X[60], Y[60])
    assert est._core.P is P_obj and est.beta_ is beta_obj  # in place, no new arrays
    assert not np.allclose(est.P_, P_before)
    seen = np.r_[0:50, 60]
    batch = ELMRegressor(n_hidden=12, alpha=1e-2).fit_with_weights(X[seen], Y[seen], est.W_, est.b_)
    assert rel(est.beta_, batch.beta_) < 1e-8
    # hidden-vector input gives the same update
    other = pickle.loads(pickle.dumps(est))
    est.partial_fit_one(X[61], Y[61])
    other.partial_fit_one(other.hidden(X[61]), Y[61], is_hidden=True)
    np.testing.assert_array_equal(est.beta_, other.beta_)
    np.testing.assert_array_equal(est.P_, other.P_)


def test_single_output_column_update_for_q_learning(data):
    X, Y = data
    est = OSELMRegressor(n_hidden=10, alpha=1e-2, random_state=0).fit(X[:40], Y[:40])
    full = pickle.loads(pickle.dumps(est))
    before = est.beta_.copy()
    pred = est.predict_one(X[50])
    target = pred.copy()
    target[2] = 1.7
    e = est.partial_fit_one(X[50], 1.7, output_index=2)
    full.partial_fit_one(X[50], target)  # all outputs, others at their own prediction
    np.testing.assert_allclose(e, 1.7 - pred[2], rtol=1e-12)
    np.testing.assert_array_equal(est.beta_[:, :2], before[:, :2])  # other actions untouched
    assert not np.allclose(est.beta_[:, 2], before[:, 2])
    np.testing.assert_allclose(est.beta_, full.beta_, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(est.P_, full.P_, rtol=1e-12, atol=1e-15)  # P shared by outputs


def test_checkpoint_pickle_and_state_continue_identically(data):
    X, Y = data
    for lam in (1.0, 0.9):
        est = OSELMRegressor(n_hidden=10, alpha=1e-2, forgetting=lam, check_every=7,
                             random_state=0).fit(X[:30], Y[:30])
        for i in range(30, 60):
            est.partial_fit_one(X[i], float(Y[i, 0]), 0)
        clone_pickle = pickle.loads(pickle.dumps(est))
        clone_state = OSELMRegressor().set_state(est.get_state())
        for other in (clone_pickle, clone_state):
            assert other.get_params() == est.get_params()
        for i in range(60, 120):
            for e in (est, clone_pickle, clone_state):
                e.partial_fit_one(X[i], Y[i])
        for other in (clone_pickle, clone_state):
            np.testing.assert_array_equal(other.beta_, est.beta_)
            np.testing.assert_array_equal(other.P_, est.P_)
            np.testing.assert_array_equal(other.predict(X), est.predict(X))
            assert other.n_updates_ == est.n_updates_


# ---------------------------------------------------------------------------
# numerical robustness: one million updates on badly conditioned inputs
# ---------------------------------------------------------------------------


def _standing_still_inputs(n_total, n_features, rng):
    """Random moves, then a robot standing still (noise 1e-9), then collinear
    inputs (one degree of freedom), then exactly constant inputs."""
    base = rng.standard_normal(n_features)
    X = np.empty((n_total, n_features))
    X[:] = base + 1e-9 * rng.standard_normal((n_total, n_features))
    X[:2000] = rng.standard_normal((2000, n_features))
    a, b = n_total // 3, n_total // 2
    X[a:b] = rng.standard_normal((b - a, 1)) * base + 1e-7 * rng.standard_normal((b - a, n_features))
    X[-n_total // 4:] = base
    return X


@pytest.mark.parametrize("forgetting", [1.0, 0.95])
def test_one_million_updates_keep_P_finite_symmetric_pd(forgetting):
    n_updates, L, n = 1_000_000, 16, 8
    rng = np.random.default_rng(0)
    X = _standing_still_inputs(n_updates, n, rng)
    T = np.sin(X.sum(axis=1)) + 0.1 * rng.standard_normal(n_updates)
    est = OSELMRegressor(n_hidden=L, alpha=1e-3, forgetting=forgetting, random_state=0)
    est.initialize(n, 1)
    pf1 = est.partial_fit_one
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a repair would warn: none expected
        for i in range(n_updates):
            pf1(X[i], T[i])
    assert est.n_updates_ == n_updates
    P = est.P_
    assert np.isfinite(P).all() and np.isfinite(est.beta_).all()
    np.testing.assert_array_equal(P, P.T)
    np.linalg.cholesky(P)  # raises if not positive definite
    eig = np.linalg.eigvalsh(P)
    assert eig[0] > 0
    assert np.trace(P) <= L / 1e-3 * (1 + 1e-9)  # the trace guard (default cap L/alpha)
    assert est.n_repairs_ == 0
    if forgetting == 1.0:  # still the batch ridge solution after 1e6 updates
        A, B = 1e-3 * np.eye(L), np.zeros(L)
        for i in range(0, n_updates, 200_000):
            H = hidden_layer(X[i:i + 200_000], est.W_, est.b_, "sigmoid")
            A += H.T @ H
            B += H.T @ T[i:i + 200_000]
        assert rel(est.beta_.ravel(), np.linalg.solve(A, B)) < 1e-8
        assert rel(P, np.linalg.inv(A)) < 1e-8


def test_forgetting_without_guard_would_blow_up_and_guard_holds():
    rng = np.random.default_rng(1)
    x = rng.standard_normal(4)
    est = OSELMRegressor(n_hidden=8, alpha=1e-2, forgetting=0.9, random_state=0).initialize(4, 1)
    for _ in range(20_000):  # constant input: 7 of 8 directions never excited
        est.partial_fit_one(x, 0.5)
    P = est.P_
    assert np.isfinite(P).all() and np.linalg.eigvalsh(P)[0] > 0
    assert np.trace(P) <= 8 / 1e-2 * (1 + 1e-9)
    # (unguarded, the unexcited directions would have grown like 0.9**-20000 = inf)
    np.testing.assert_allclose(est.predict_one(x), [0.5], rtol=1e-6)


def test_repair_and_reset_guards():
    rng = np.random.default_rng(2)
    est = OSELMRegressor(n_hidden=6, alpha=1e-2, check_every=5, random_state=0).initialize(3, 1)
    state = est.get_state()
    state["_P"] = -np.asfortranarray(np.eye(6))  # indefinite: 1 + h'Ph < 0
    est.set_state(state)
    with pytest.warns(RuntimeWarning, match="positive definiteness"):
        est.partial_fit_one(rng.standard_normal(3), 1.0)
    assert est.n_repairs_ == 1
    assert np.linalg.eigvalsh(est.P_)[0] > 0
    est._core.P[0, 1] = np.nan  # non-finite P is reset to the prior at the periodic check
    with pytest.warns(RuntimeWarning, match="reset to the prior"):
        for _ in range(4):
            est.partial_fit_one(rng.standard_normal(3), 1.0)
    assert np.isfinite(est.P_).all() and np.linalg.eigvalsh(est.P_)[0] > 0
    assert est.n_repairs_ >= 2
    with pytest.raises(ValueError, match="non-finite"):
        est.partial_fit_one(np.array([np.nan, 0.0, 0.0]), 1.0)
    est.beta_[0, 0] = np.nan  # a NaN target poisons beta; the periodic check zeroes it
    with pytest.warns(RuntimeWarning, match="beta was reset"):
        for _ in range(5):
            est.partial_fit_one(rng.standard_normal(3), 1.0)
    assert np.isfinite(est.beta_).all()


# ---------------------------------------------------------------------------
# scikit-learn compatibility (optional dependency)
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "estimator",
    [ELMRegressor(), OSELMRegressor(), OSELMRegressor(forgetting=0.95, activation="tanh")],
    ids=["ELM", "OSELM", "OSELM-forgetting"],
)
def test_check_estimator(estimator):
    pytest.importorskip("sklearn", reason="needs scikit-learn (the 'dev' extra)")
    from sklearn.utils.estimator_checks import check_estimator

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # SkipTestWarning for pandas/array-api checks
        results = check_estimator(estimator, on_fail=None)
    failed = [(r["check_name"], repr(r["exception"])) for r in results if r["status"] == "failed"]
    assert not failed, failed
    assert sum(r["status"] == "passed" for r in results) >= 40


def test_works_without_sklearn():
    code = textwrap.dedent(
        """
        import sys, pickle
        sys.modules["sklearn"] = None  # make `import sklearn` fail
        import numpy as np
        from qoselm_mj.learn import estimators
        assert not estimators.HAVE_SKLEARN
        rng = np.random.default_rng(0)
        X, y = rng.standard_normal((60, 3)), rng.standard_normal(60)
        for cls in (estimators.ELMRegressor, estimators.OSELMRegressor):
            est = cls(n_hidden=8, random_state=0)
            assert est.get_params()["n_hidden"] == 8
            est.set_params(alpha=1e-2)
            assert "alpha=0.01" in repr(est)
            try:
                est.predict(X)
                raise AssertionError("expected NotFittedError")
            except estimators.NotFittedError:
                pass
            est.fit(X, y)
            assert est.predict(X).shape == (60,)
            assert -1.0 < est.score(X, y) <= 1.0
            again = pickle.loads(pickle.dumps(est))
            assert np.array_equal(again.predict(X), est.predict(X))
        o = estimators.OSELMRegressor(n_hidden=8, alpha=1e-2).fit(X[:10], y[:10])
        o.partial_fit(X[10:], y[10:])
        b = estimators.ELMRegressor(n_hidden=8, alpha=1e-2).fit_with_weights(X, y, o.W_, o.b_)
        assert np.linalg.norm(o.beta_ - b.beta_) < 1e-8 * np.linalg.norm(b.beta_)
        print("ok")
        """
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_input_validation_messages(data):
    X, Y = data
    est = OSELMRegressor(n_hidden=8).fit(X, Y)
    with pytest.raises(ValueError, match="X has 4 features, but OSELMRegressor is expecting 5"):
        est.partial_fit(X[:, :4], Y)
    with pytest.raises(ValueError, match="outputs"):
        est.partial_fit(X, Y[:, :2])
    with pytest.raises(ValueError, match="NaN"):
        est.partial_fit(np.full((2, 5), np.nan), Y[:2])
    with pytest.raises(ValueError, match="Reshape"):
        est.predict(X[0])
    with pytest.raises(ValueError, match="y to be passed"):
        ELMRegressor().fit(X, None)
    assert elm.activation_function("tanh") is elm.ACTIVATIONS["tanh"]


def _swarm_problem(n_particles=5, d=3, L=4, n=60, seed=11):
    rng = np.random.default_rng(seed)
    P = rng.uniform(-1, 1, (n_particles, d * L + L))
    X = rng.normal(size=(n, d))
    T = rng.normal(size=n)
    A = rng.integers(0, 3, n)
    return P, X, T, A, L


def _fitness_by_hand(P, X, T, A, L, alpha, Xv=None, Tv=None, Av=None):
    """Step 3 written out: per particle and output, eq. 6's ridge beta on that output's
    rows, the RMSE over all (validation) values."""
    d = X.shape[1]
    out = []
    for p in P:
        W, b = unpack_weights(p, d, L)
        H = hidden_layer(X, W, b)
        Hv = H if Xv is None else hidden_layer(Xv, W, b)
        tv, av = (T, A) if Xv is None else (Tv, Av)
        sse = 0.0
        for k in range(3):
            m = A == k
            beta = np.linalg.lstsq(H[m].T @ H[m] + alpha * np.eye(L), H[m].T @ T[m],
                                   rcond=None)[0]
            sse += float(np.sum((tv[av == k] - Hv[av == k] @ beta) ** 2))
        out.append(np.sqrt(sse / len(tv)))
    return np.array(out)


def test_pso_elm_fitness_per_output_on_training_and_validation_rows():
    P, X, T, A, L = _swarm_problem()
    got = pso_elm_fitness(P, X, T, L, 1e-3, outputs=A, n_outputs=3)
    np.testing.assert_allclose(got, _fitness_by_hand(P, X, T, A, L, 1e-3), rtol=1e-8)
    _, Xv, Tv, Av, _ = _swarm_problem(seed=12)
    got = pso_elm_fitness(P, X, T, L, 1e-3, outputs=A, n_outputs=3, X_val=Xv, T_val=Tv,
                          outputs_val=Av)
    np.testing.assert_allclose(got, _fitness_by_hand(P, X, T, A, L, 1e-3, Xv, Tv, Av),
                               rtol=1e-8)
    # alpha's default is 1e-6
    np.testing.assert_array_equal(pso_elm_fitness(P, X, T, L, outputs=A, n_outputs=3),
                                  pso_elm_fitness(P, X, T, L, 1e-6, outputs=A, n_outputs=3))
    with pytest.raises(ValueError, match=r"^particles must have 16 values, got 15$"):
        pso_elm_fitness(P[:, :-1], X, T, L)


def test_pso_elm_fitness_falls_back_to_the_pseudo_inverse(monkeypatch):
    """alpha = 0 and a singular Gram matrix: each particle's Moore-Penrose solution."""
    P, X, T, A, L = _swarm_problem()
    exact = _fitness_by_hand(P, X, T, A, L, 0.0)

    def singular(*a, **k):
        raise np.linalg.LinAlgError("Singular matrix")

    monkeypatch.setattr(np.linalg, "solve", singular)
    got = pso_elm_fitness(P, X, T, L, 0.0, outputs=A, n_outputs=3)
    np.testing.assert_allclose(got, exact, rtol=1e-7)


def test_unpack_weights_names_the_particle_length():
    with pytest.raises(ValueError, match=r"^particle must have 8 values \("):
        unpack_weights(np.zeros(7), 3, 2)


# ------------------------------------------------------------------------- OS-ELM's guards

def _core(L=4, **kw):
    from qoselm_mj.learn.oselm import OSELMCore

    return OSELMCore(L, 1, **kw)


def test_paper_start_defaults_to_alpha_0_and_its_prior_is_the_start_p():
    from qoselm_mj.learn.oselm import gram_factor, oselm_initial_state

    rng = np.random.default_rng(5)
    H0, T0 = rng.normal(size=(9, 4)), rng.normal(size=(9, 1))
    P0, beta0 = oselm_initial_state(H0, T0)  # alpha's default: 0, the paper's eq. 7
    np.testing.assert_allclose(P0, np.linalg.inv(H0.T @ H0), rtol=1e-9)
    np.testing.assert_array_equal(gram_factor(H0)[0], gram_factor(H0, 0.0)[0])
    with pytest.raises(np.linalg.LinAlgError, match=r"\); the paper's start needs N0 >= L "
                                                    r"linearly independent hidden rows, or use"):
        gram_factor(H0[:2])
    core = _core(alpha=0.0).initialize(H0, T0)
    # no ridge prior: the prior (and trace cap) comes from the start's P0
    assert core.p_prior == pytest.approx(np.trace(P0) / 4, rel=1e-12)
    assert core.trace_cap == pytest.approx(np.trace(P0), rel=1e-12)


def test_chunk_update_with_forgetting_keeps_the_trace_at_the_cap():
    from qoselm_mj.learn.oselm import oselm_update_chunk

    rng = np.random.default_rng(6)
    core = _core(alpha=1.0, forgetting=0.5, max_trace=5.0).reset()  # P0 = I: trace 4
    H, T = rng.normal(size=(3, 4)) * 0.1, rng.normal(size=(3, 1))
    free, _ = oselm_update_chunk(np.eye(4), np.zeros((4, 1)), H, T, 0.5)  # unguarded
    assert np.trace(free) > 5.0  # lambda^-3 = 8: far above the cap
    core.update_chunk(H, T)
    P = core.full_P()
    factor = max(0.5 ** 3, 5.0 / np.trace(free))
    np.testing.assert_allclose(P, factor * free, rtol=1e-10)
    assert np.trace(P) == pytest.approx(5.0, rel=1e-10)


def test_repair_floors_eigenvalues_relative_to_the_largest():
    rng = np.random.default_rng(7)
    V, _ = np.linalg.qr(rng.normal(size=(4, 4)))
    w = np.array([-1.0, 1e-3, 1.0, 1e3])
    core = _core(alpha=1.0).reset()
    core.P[...] = (V * w) @ V.T
    with pytest.warns(RuntimeWarning, match="eigenvalues were floored") as rec:
        core.check()  # Cholesky fails: repair
    assert not rec[0].filename.endswith("oselm.py")  # reported at a caller
    got = np.linalg.eigvalsh(core.full_P())
    assert got[0] == pytest.approx(1e3 * 4 * 1e-14, rel=0.05)
    np.testing.assert_allclose(got[1:], w[1:], rtol=1e-9)
    core.P[0, 1] = np.nan
    with pytest.warns(RuntimeWarning, match="reset to the prior") as rec:
        core.check()
    assert not rec[0].filename.endswith("oselm.py")
    np.testing.assert_array_equal(core.full_P(), np.eye(4))


def test_rbf_and_identity_hidden_layers_are_eq4_written_out():
    rng = np.random.default_rng(13)
    X, C, widths = rng.normal(size=(6, 3)), rng.normal(size=(3, 4)), rng.uniform(0.2, 2.0, 4)
    want = np.exp(-widths * ((X[:, :, None] - C[None]) ** 2).sum(axis=1))
    np.testing.assert_allclose(hidden_layer(X, C, widths, "rbf"), want, rtol=1e-12)
    W, b = rng.normal(size=(3, 4)), rng.normal(size=4)
    np.testing.assert_allclose(hidden_layer(X, W, b, "identity"), X @ W + b, rtol=1e-12)


def test_oselm_core_defaults_storage_checks_and_scale_folding():
    from qoselm_mj.learn.oselm import oselm_prior_state, oselm_update_one

    with pytest.raises(ValueError, match=r"^the ridge start P0 = I/alpha needs alpha > 0, "
                                         r"got 0\.0$"):
        oselm_prior_state(3, 1, 0.0)
    core = _core(alpha=0.5)
    assert core.beta.shape == (4, 1)  # one output by default
    assert core.p_prior == 2.0 and core.trace_cap == 8.0  # the prior I/alpha
    with pytest.raises(ValueError, match="Fortran-contiguous float64 array of shape"):
        _core(beta=np.zeros((4, 2), order="F"))  # contiguous, but the wrong shape
    rng = np.random.default_rng(14)
    core.reset()
    for h, t in zip(rng.normal(size=(5, 4)), rng.normal(size=5)):
        core.update_one(h, np.array([t]))
    P = core.full_P()
    core.P /= 4.0
    core.scale = 4.0  # the same matrix, stored as scale * P
    core.check()  # folds the scale into the matrix
    assert core.scale == 1.0
    np.testing.assert_allclose(core.full_P(), P, rtol=1e-14)
    core.beta[0, 0] = np.nan

    def an_update():  # check() runs inside an update: the warning names its caller
        core.check()

    with pytest.warns(RuntimeWarning, match="non-finite beta was reset to 0") as rec:
        an_update()
    assert not rec[0].filename.endswith("oselm.py") and not core.beta.any()
    # oselm_update_one's scale defaults to 1 (P is the true matrix)
    P1, b1 = np.asfortranarray(np.eye(4)), np.zeros((4, 1), order="F")
    P2, b2 = P1.copy(order="F"), b1.copy(order="F")
    h = rng.normal(size=4)
    oselm_update_one(P1, b1, h, np.array([1.0]), np.empty(4))
    oselm_update_one(P2, b2, h, np.array([1.0]), np.empty(4), 1.0)
    np.testing.assert_array_equal(np.triu(P1), np.triu(P2))
    np.testing.assert_array_equal(b1, b2)


def test_forgetting_folds_a_large_scale_into_the_matrix():
    # lambda = 0.5 doubles the scale every sample: past 1e8 it is folded into P
    core = _core(alpha=1.0, forgetting=0.5, max_trace=1e30).reset()
    h = np.zeros(4)  # no information: P only grows by 1/lambda per sample
    for _ in range(30):
        core.update_one(h, np.array([0.0]))
    assert core.scale < 1e8
    np.testing.assert_allclose(core.full_P(), np.eye(4) * 2.0 ** 30, rtol=1e-12)


def test_hidden_layer_writes_into_the_buffer_it_is_given():
    rng = np.random.default_rng(15)
    X, W, b = rng.normal(size=(6, 3)), rng.normal(size=(3, 4)), rng.normal(size=4)
    buf = np.empty((6, 4))
    H = hidden_layer(X, W, b, out=buf)
    assert H is buf and np.array_equal(buf, hidden_layer(X, W, b))


def test_activation_lookups_and_the_weight_draw_of_step_1_1():
    from qoselm_mj.learn.elm import (ACTIVATIONS, activation_function, init_hidden_weights,
                                     one_sample_activation)

    Z, out = np.array([[-1.0, 2.0]]), np.zeros((1, 2))
    assert ACTIVATIONS["identity"](Z, out) is out and np.array_equal(out, Z)
    for lookup in (activation_function, one_sample_activation):
        with pytest.raises(ValueError, match=r"^activation must be one of \[.*'sigmoid'.*\], "
                                             r"got 'nope'$"):
            lookup("nope")
    W, b = init_hidden_weights(3, 500, np.random.default_rng(16))  # U(-1, 1) by default
    assert W.shape == (3, 500) and b.shape == (500,)
    for a in (W, b):
        assert -1.0 <= a.min() < -0.9 and 0.9 < a.max() <= 1.0
    W2, b2 = init_hidden_weights(3, 500, np.random.default_rng(16), weight_scale=0.5)
    np.testing.assert_allclose(W2, 0.5 * W)
    np.testing.assert_allclose(b2, 0.5 * b)


def test_oselm_core_has_one_output_by_default():
    from qoselm_mj.learn.oselm import OSELMCore

    assert OSELMCore(4).beta.shape == (4, 1)


def test_chunk_update_on_an_indefinite_P_repairs_it_then_applies_eq16_eq20():
    # P with a negative eigenvalue along h: K = I + H P H' is not positive definite, the
    # Cholesky of the chunk update fails, P is repaired (eigenvalues floored) and the chunk
    # is then absorbed from the repaired P (eq. 16 and 20 written out below).
    rng = np.random.default_rng(9)
    V, _ = np.linalg.qr(rng.normal(size=(4, 4)))
    w = np.array([-1.0, 0.5, 1.0, 2.0])
    core = _core(alpha=1.0).reset()
    core.P[...] = (V * w) @ V.T
    beta0 = rng.normal(size=(4, 1))
    core.beta[...] = beta0
    H = np.stack([2.0 * V[:, 0], rng.normal(size=4)])  # h'Ph = -4 for the first row
    T = rng.normal(size=(2, 1))
    with pytest.warns(RuntimeWarning, match="eigenvalues were floored"):
        core.update_chunk(H, T)
    assert core.n_repairs == 1
    Pr = (V * np.clip(w, 2.0 * 4 * 1e-14, None)) @ V.T  # repair's floor: top * L * 1e-14
    P1 = Pr - Pr @ H.T @ np.linalg.solve(np.eye(2) + H @ Pr @ H.T, H @ Pr)  # eq. 16
    beta1 = beta0 + P1 @ H.T @ (T - H @ beta0)  # eq. 20
    np.testing.assert_allclose(core.full_P(), P1, atol=1e-10)
    np.testing.assert_allclose(core.beta, beta1, atol=1e-10)
    # with forgetting the repaired chunk is weighted like any other (oselm_update_chunk)
    core = _core(alpha=1.0, forgetting=0.9, max_trace=1e300).reset()
    core.P[...] = (V * w) @ V.T
    core.beta[...] = beta0
    with pytest.warns(RuntimeWarning, match="eigenvalues were floored"):
        core.update_chunk(H, T)
    P9, beta9 = oselm_update_chunk(Pr, beta0, H, T, 0.9)
    np.testing.assert_allclose(core.full_P(), P9, atol=1e-10)
    np.testing.assert_allclose(core.beta, beta9, atol=1e-10)


def test_set_alpha_moves_only_a_ridge_prior_and_never_to_alpha_0():
    rng = np.random.default_rng(12)
    core = _core(alpha=1e-2).reset()
    core.set_alpha(0.1)  # the ridge start I/alpha follows
    assert core.p_prior == pytest.approx(10.0) and core.trace_cap == pytest.approx(40.0)
    core.set_alpha(0.0)  # no I/0: the prior stays
    assert core.alpha == 0.0 and core.p_prior == pytest.approx(10.0)
    H0, T0 = rng.normal(size=(9, 4)), rng.normal(size=(9, 1))
    paper = _core(alpha=0.0).initialize(H0, T0)  # the prior is the start's P0
    p0 = paper.p_prior
    paper.set_alpha(1e-2)
    assert paper.p_prior == p0 and paper.alpha == 1e-2


def test_chunk_updates_reset_a_poisoned_beta_and_leave_the_periodic_check_alone():
    rng = np.random.default_rng(13)
    core = _core(alpha=1.0, check_every=50).reset()
    H = rng.normal(size=(3, 4))
    core.update_chunk(H, rng.normal(size=(3, 1)))
    assert core.next_check == 50 and core.n_repairs == 0  # a finite chunk: no check run
    with pytest.warns(RuntimeWarning, match=r"^OS-ELM: non-finite beta was reset to 0$"):
        core.update_chunk(H, np.array([[1.0], [np.nan], [0.0]]))  # P stays finite
    np.testing.assert_array_equal(core.beta, 0.0)
    assert core.n_repairs == 1 and np.isfinite(core.full_P()).all()


def test_each_guard_counts_one_repair_and_says_what_it_did():
    core = _core(alpha=0.5).reset()  # prior 2 I
    core.P[...] = -np.eye(4)  # negative definite: every eigenvalue floored
    with pytest.warns(RuntimeWarning,
                      match=r"^OS-ELM: P lost positive definiteness; eigenvalues were floored$"):
        core.repair()
    floor = 2.0 * 1e-12 * 4 * 1e-14  # top = p_prior * 1e-12 when no eigenvalue is positive
    np.testing.assert_allclose(np.linalg.eigvalsh(core.full_P()), floor, rtol=1e-6)
    core.P[...] = -np.eye(4)
    with pytest.warns(RuntimeWarning, match="eigenvalues were floored"):
        core.repair()  # a second repair counts again
    core.P[0, 1] = np.nan
    with pytest.warns(RuntimeWarning,
                      match=r"^OS-ELM: non-finite P was reset to the prior I/alpha$"):
        core.check()
    assert core.n_repairs == 3
    np.testing.assert_array_equal(core.full_P(), 2.0 * np.eye(4))
    core.P[...] = -np.eye(4)
    with pytest.raises(ValueError,
                       match=r"^non-finite hidden vector \(input contains NaN or infinity\)$"):
        core.update_one(np.array([np.nan, 0.0, 0.0, 0.0]), np.array([1.0]))


def test_set_state_takes_a_one_output_beta_flattened():
    core = _core(alpha=1.0).reset()
    state = core.get_state()
    state["beta"] = np.arange(4.0)  # (L,) for (L, 1)
    core.set_state(state)
    np.testing.assert_array_equal(core.beta, np.arange(4.0)[:, None])


def test_core_defaults_the_periodic_check_and_its_triangle():
    from qoselm_mj.learn.elm import NumericalBreakdown
    from qoselm_mj.learn.oselm import OSELMCore, oselm_update_one

    plain = OSELMCore(4)
    assert plain.alpha == 1e-3 and plain.check_every == 2000  # the documented defaults
    with pytest.raises(ValueError, match="Fortran-contiguous float64 array of shape"):
        OSELMCore(4, beta=np.zeros((4, 1), np.float32, order="F"))  # the right shape, float32
    rng = np.random.default_rng(15)
    core = _core(alpha=1.0, check_every=3).reset()
    for n in range(1, 5):
        core.update_one(rng.normal(size=4), np.array([0.5]))
        assert core.next_check == (3 if n < 3 else 6)  # run at the 3rd update, not between
    # the check reads the upper triangle, the one stored: an indefinite upper triangle
    # with a positive diagonal and a zero lower one must be repaired
    core.P[...] = np.diag([1.0, 1.0, 1.0, 1.0])
    core.P[0, 1] = 5.0  # upper [[1, 5], [5, 1]] block: eigenvalue -4
    with pytest.warns(RuntimeWarning, match="eigenvalues were floored") as rec:
        core.check()
    assert not rec[0].filename.endswith("oselm.py")  # reported at a caller of the core
    assert np.linalg.eigvalsh(core.full_P())[0] > 0
    with pytest.warns(RuntimeWarning, match="beta was reset"):
        for _ in range(2):  # two resets count two
            core.beta[0, 0] = np.nan
            core.check()
    assert core.n_repairs == 3
    P = -np.asfortranarray(np.eye(4))
    with pytest.raises(NumericalBreakdown, match=r"^1 \+ h'Ph = -3\.0$"):
        oselm_update_one(P, np.zeros(4), np.array([1.0, 1.0, 1.0, 1.0]) / np.sqrt(4 / 4),
                         0.0, np.empty(4))
    ridge = _core(alpha=0.5).initialize(rng.normal(size=(9, 4)), rng.normal(size=(9, 1)))
    assert ridge.p_prior == 2.0  # a ridge start keeps the prior I/alpha


def test_check_every_0_turns_the_periodic_check_off():
    core = _core(alpha=1.0, check_every=0).reset()
    core.beta[0, 0] = np.nan  # a periodic check would reset it (and warn)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for _ in range(3):
            core.update_one(np.ones(4), np.array([0.5]))
    assert core.n_repairs == 0 and np.isnan(core.beta[0, 0])


@pytest.mark.parametrize("alpha", [1e-3, 1.0])
def test_output_weights_ridge_is_eq6_with_the_ridge_term(alpha):
    rng = np.random.default_rng(16)
    H, T = rng.normal(size=(30, 6)), rng.normal(size=(30, 2))
    np.testing.assert_allclose(output_weights_ridge(H, T, alpha), ridge_closed_form(H, T, alpha),
                               rtol=1e-10)
    Q = 3.0 * np.linalg.qr(H)[0]  # orthogonal columns: H'H = 9 I, the Cholesky path is taken
    np.testing.assert_allclose(output_weights_ridge(Q, T, alpha), Q.T @ T / (9.0 + alpha),
                               rtol=1e-10)


# --- issue 20, third round: the survivors of learn/elm.py's first full mutation run ---------


def _direct_fitness(positions, X, T, L, alpha, activation, outputs=None, n_outputs=None,
                    X_val=None, T_val=None, outputs_val=None):
    # Sec. 2.6 Step 3 written out particle by particle: H of eq. 4-5, beta of eq. 6 (ridge,
    # per output column with `outputs`; the pseudo-inverse at alpha 0), then the RMSE.
    d = X.shape[1]
    costs = []
    for theta in np.atleast_2d(positions):
        W, b = unpack_weights(theta, d, L)
        H = hidden_layer(X, W, b, activation)
        if outputs is None:
            beta = (elm.output_weights_pinv(H, T) if alpha == 0
                    else output_weights_ridge(H, T, alpha))
        else:
            beta = elm.output_weights_per_output(H, outputs, T, n_outputs, alpha)
        if X_val is None:
            Xe, Te, oe = X, T, outputs
        else:
            Xe, Te, oe = X_val, T_val, outputs_val
        Y = hidden_layer(Xe, W, b, activation) @ beta
        if oe is not None:
            Y = Y[np.arange(len(Xe)), oe]
        costs.append(np.sqrt(np.mean((np.asarray(Te) - Y) ** 2)))
    return np.array(costs)


@pytest.mark.parametrize("activation", ["tanh", "sin", "sigmoid", "relu"])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_fitness_is_step3_written_out_for_each_activation_and_dtype(activation, dtype):
    # Every S of eq. 4 and both dtypes of the hidden matrices (float32: the Gram products
    # formed as new arrays) against the RMSE computed directly, on training and validation
    # samples, one target column and per-output columns.
    rng = np.random.default_rng(5)
    d, L, nA = 3, 5, 3
    X, Xv = rng.uniform(-1, 1, (30, d)), rng.uniform(-1, 1, (20, d))
    T, Tv = rng.normal(size=30), rng.normal(size=20)
    A, Av = rng.integers(0, nA, 30), rng.integers(0, nA, 20)
    swarm = rng.uniform(-1, 1, (4, d * L + L))
    tol = 1e-9 if dtype == np.float64 else 1e-4
    for kw in ({}, {"outputs": A, "n_outputs": nA}):
        got = pso_elm_fitness(swarm, X, T, L, 1e-3, activation, dtype=dtype, **kw)
        np.testing.assert_allclose(got, _direct_fitness(swarm, X, T, L, 1e-3, activation, **kw),
                                   rtol=tol)
        val = {"X_val": Xv, "T_val": Tv}
        if kw:
            val["outputs_val"] = Av
        got = pso_elm_fitness(swarm, X, T, L, 1e-3, activation, dtype=dtype, **kw, **val)
        np.testing.assert_allclose(
            got, _direct_fitness(swarm, X, T, L, 1e-3, activation, **kw, **val), rtol=tol)


@pytest.mark.parametrize("activation", ["tanh", "sigmoid"])
def test_fitness_at_alpha_0_on_a_singular_gram_is_the_pseudo_inverse_fit(activation):
    # alpha = 0 with two identical hidden nodes: H'H is exactly singular, the batched solve
    # fails and each particle's hidden rows are formed again for beta = H^+ T (eq. 6).
    rng = np.random.default_rng(8)
    d, L = 2, 3
    X, T = rng.uniform(-1, 1, (12, d)), rng.normal(size=12)
    W, b = rng.uniform(-1, 1, (d, L)), rng.uniform(-1, 1, L)
    W[:, 1], b[1] = W[:, 0], b[0]
    swarm = np.stack([pack_weights(W, b), pack_weights(2 * W, -b)])
    got = pso_elm_fitness(swarm, X, T, L, 0.0, activation)
    np.testing.assert_allclose(got, _direct_fitness(swarm, X, T, L, 0.0, activation), rtol=1e-9)
    assert np.all(got > 0)


def test_fitness_saturating_sigmoid_nodes_warn_nothing_and_a_nan_target_costs_inf():
    # exp overflows for huge weights: sigma = 0 exactly, under errstate (no warning), on the
    # batched path and the alpha-0 fallback; a non-finite cost is inf (the docstring).
    rng = np.random.default_rng(9)
    d, L = 2, 3
    X, T = rng.uniform(0.5, 1, (10, d)), rng.normal(size=10)
    W, b = np.full((d, L), -1e4), np.zeros(L)
    W[:, 2] = 1e4
    swarm = pack_weights(W, b)[None]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for alpha in (1e-3, 0.0):
            got = pso_elm_fitness(swarm, X, T, L, alpha)
            np.testing.assert_allclose(got, _direct_fitness(swarm, X, T, L, alpha, "sigmoid"),
                                       rtol=1e-9)
        H = np.full((2, 2), 1000.0)
        assert np.array_equal(elm._sigmoid_exp(-H, np.empty((2, 2))), np.zeros((2, 2)))
    Tn = T.copy()
    Tn[3] = np.nan
    assert np.array_equal(pso_elm_fitness(np.tile(swarm, (2, 1)), X, Tn, L, 1e-3),
                          [np.inf, np.inf])


def test_fitness_of_no_targets_is_zero_per_particle_and_float32_targets_are_exact():
    rng = np.random.default_rng(10)
    d, L = 2, 3
    X, T = rng.uniform(-1, 1, (40, d)), rng.normal(size=40).astype(np.float32)
    swarm = rng.uniform(-1, 1, (3, d * L + L))
    out = pso_elm_fitness(swarm, X[:0], T[:0], L, outputs=np.zeros(0, int), n_outputs=2)
    assert out.shape == (3,) and np.array_equal(out, np.zeros(3))
    # T'T enters the training error ||T - H beta||^2 = T'T - beta'H'T - alpha||beta||^2:
    # a float32 T must be summed in float64 (its values are exact there), or the
    # cancellation shows float32's rounding of T'T.
    T = (X @ [1.0, -2.0] + 1e3).astype(np.float32)
    assert np.array_equal(pso_elm_fitness(swarm, X, T, L),
                          pso_elm_fitness(swarm, X, T.astype(np.float64), L))


def test_each_activation_writes_into_out_and_returns_it():
    # ACTIVATIONS: "name -> S(Z, out) writing into out" (the swarm's fitness reads out).
    Z = np.linspace(-2, 2, 12).reshape(3, 4)
    for name, S in elm.ACTIVATIONS.items():
        out = np.full_like(Z, np.nan)
        r = S(Z, out)
        assert r is out, name
        assert np.array_equal(out, hidden_layer(Z, np.eye(4), np.zeros(4), name)), name


def test_an_rbf_node_responds_at_most_1_even_where_the_distance_rounds_below_0():
    # ||x - a||^2 by the expansion |x|^2 - 2 x.a + |a|^2 can round below 0 for x = a; the
    # clamp keeps every response S(a, b, x) = exp(-b ||x - a||^2) in [0, 1].
    rng = np.random.default_rng(3)
    C = rng.uniform(1e3, 2e3, (4, 50))
    X = C.T.copy()
    D = (X * X).sum(1)[:, None] - 2 * X @ C + (C * C).sum(0)[None, :]
    assert (np.diag(D) < 0).any()  # the case the clamp is for
    H = elm.rbf_hidden_layer(X, C, np.full(50, 1e3))
    assert np.all(H <= 1.0) and np.all(H >= 0) and np.all(np.diag(H) > 1 - 1e-5)


def test_particle_coding_is_float64_whatever_the_input_dtype():
    W = np.arange(6, dtype=np.longdouble).reshape(2, 3)
    b = np.arange(3)
    for Wi, bi in ((W, b.astype(np.float64)), (W.astype(np.float64), b.astype(np.longdouble))):
        theta = pack_weights(Wi, bi)
        assert theta.dtype == np.float64
        assert np.array_equal(theta, np.r_[np.arange(6), np.arange(3)])
    W2, b2 = unpack_weights(list(range(9)), 2, 3)
    assert W2.dtype == np.float64 and b2.dtype == np.float64
    assert np.array_equal(W2, np.arange(6).reshape(2, 3)) and np.array_equal(b2, [6, 7, 8])


def test_the_objective_is_pso_elm_fitness_with_its_defaults_and_dtype():
    rng = np.random.default_rng(12)
    d, L = 2, 4
    X, T = rng.uniform(-1, 1, (25, d)), rng.normal(size=25)
    Xv, Tv = rng.uniform(-1, 1, (9, d)), rng.normal(size=9)
    swarm = rng.uniform(-1, 1, (3, d * L + L))
    obj = make_pso_elm_objective(X, T, None, None, L)
    assert np.array_equal(obj(swarm), pso_elm_fitness(swarm, X, T, L, 1e-6))
    obj = make_pso_elm_objective(X, T, Xv, Tv, L, dtype=np.float32)
    assert np.array_equal(obj(swarm), pso_elm_fitness(swarm, X, T, L, 1e-6, X_val=Xv, T_val=Tv,
                                                      dtype=np.float32))


def test_fitness_counts_validation_rows_of_an_output_with_no_training_rows():
    """An output column with validation rows but no training rows has beta = 0 (eq. 6 on no
    samples), so each of its validation rows' errors is its target (found by the mutation
    test: their error was left out while they were counted in the mean)."""
    rng = np.random.default_rng(5)
    d, L = 3, 5
    X, Xv = rng.uniform(-1, 1, (30, d)), rng.uniform(-1, 1, (20, d))
    T, Tv = rng.normal(size=30), rng.normal(size=20)
    A, Av = rng.integers(0, 2, 30), rng.integers(0, 3, 20)  # output 2: validation rows only
    swarm = rng.uniform(-1, 1, (3, d * L + L))
    kw = {"outputs": A, "n_outputs": 3, "X_val": Xv, "T_val": Tv, "outputs_val": Av}
    np.testing.assert_allclose(pso_elm_fitness(swarm, X, T, L, 1e-3, **kw),
                               _direct_fitness(swarm, X, T, L, 1e-3, "sigmoid", **kw), rtol=1e-9)
