"""Extreme learning machines: the batch ELM of paper sec. 2.3 and the PSO-ELM fitness.

Notation.  The paper writes the inverse Gram matrix of OS-ELM as ``Y_k`` and the
targets as ``P``; this module follows the OS-ELM literature (Liang et al. 2006) and
calls the inverse Gram matrix ``P`` and the targets ``T``.  The output weights
(the paper's theta) are ``beta``.  The hidden layer is ``H = S(X W + b)`` with ``W``
of shape (n_features, L) (column i is the paper's a_i) and ``b`` of shape (L,).

Every equation of the paper lives in one small module-level function whose
docstring cites it; the OS-ELM phases are in :mod:`qoselm_mj.learn.oselm`, and
:class:`~qoselm_mj.learn.oselm.OSELMCore` (which the agents run on) and the scikit-learn
estimators of :mod:`qoselm_mj.learn.estimators` only orchestrate these functions:

* :func:`hidden_layer` / :func:`hidden_vector`  -- eq. 4-5 (and Step 2.2, eq. 8)
* :func:`output_weights_pinv`                    -- eq. 6 (Moore-Penrose)
* :func:`output_weights_ridge`                   -- eq. 6 with a ridge term
* :func:`pso_elm_fitness`                        -- PSO-ELM fitness, sec. 2.6 Step 3

All arithmetic is float64.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg
from scipy.special import expit as _expit

__all__ = [
    "ACTIVATIONS",
    "NumericalBreakdown",
    "activation_function",
    "init_hidden_weights",
    "hidden_layer",
    "hidden_vector",
    "output_weights_pinv",
    "output_weights_ridge",
    "pack_weights",
    "unpack_weights",
    "make_pso_elm_objective",
    "pso_elm_fitness",
    "output_weights_per_output",
]


class NumericalBreakdown(FloatingPointError):
    """The OS-ELM denominator 1 + h'Ph fell below its floor: P lost definiteness."""


# ---------------------------------------------------------------------------
# Activation functions S of eq. 4
# ---------------------------------------------------------------------------


def _sigmoid(Z, out):
    # 1/(1+exp(-z)) == 0.5*tanh(z/2) + 0.5; numpy's SIMD tanh is ~3x faster than
    # scipy's expit on large matrices and never overflows.
    np.multiply(Z, 0.5, out=out)
    np.tanh(out, out=out)
    np.multiply(out, 0.5, out=out)
    np.add(out, 0.5, out=out)
    return out


def _sigmoid_exp(Z, out):
    # 1/(1+exp(-z)): in float64 libm's exp is about 3x faster than its tanh (the swarm's
    # fitness evaluates millions of nodes); exp(-z) = inf gives exactly 0.
    np.negative(Z, out=out)
    with np.errstate(over="ignore"):
        np.exp(out, out=out)
    np.add(out, 1.0, out=out)
    return np.reciprocal(out, out=out)


def _tanh(Z, out):
    return np.tanh(Z, out=out)


def _relu(Z, out):
    return np.maximum(Z, 0.0, out=out)


def _sin(Z, out):
    return np.sin(Z, out=out)


def _identity(Z, out):
    if out is not Z:
        out[...] = Z
    return out


#: name -> S(Z, out) writing into ``out`` (which may be ``Z`` itself)
ACTIVATIONS = {
    "sigmoid": _sigmoid,
    "tanh": _tanh,
    "relu": _relu,
    "sin": _sin,
    "identity": _identity,
}

# One-sample kernels (called as f(z, z)); a single ufunc call each where possible.
_ACTIVATIONS_ONE = {
    "sigmoid": _expit,
    "tanh": np.tanh,
    "relu": _relu,
    "sin": np.sin,
    "identity": _identity,
}


def one_sample_activation(name):
    """The in-place one-row kernel ``S(z, z)`` of an activation (for :func:`hidden_vector`)."""
    try:
        return _ACTIVATIONS_ONE[name]
    except (KeyError, TypeError):
        raise ValueError(f"activation must be one of {sorted(_ACTIVATIONS_ONE)}, got {name!r}") from None


def activation_function(name):
    """Return the hidden-node mapping ``S`` of eq. 4 as ``S(Z, out) -> out``."""
    try:
        return ACTIVATIONS[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"activation must be one of {sorted(ACTIVATIONS)}, got {name!r}"
        ) from None


# ---------------------------------------------------------------------------
# ELM (sec. 2.3)
# ---------------------------------------------------------------------------


def init_hidden_weights(n_features, n_hidden, rng, weight_scale=1.0):
    """Random input weights a_i and biases b_i of eq. 4 (Step 1.1 of sec. 2.4).

    Draws ``W`` ~ U(-s, s) of shape (n_features, n_hidden), then ``b`` ~ U(-s, s)
    of shape (n_hidden,), from the numpy ``Generator`` ``rng``.
    """
    s = float(weight_scale)
    W = rng.uniform(-s, s, size=(n_features, n_hidden))
    b = rng.uniform(-s, s, size=n_hidden)
    return W, b


def rbf_hidden_layer(X, C, widths):
    """Hidden-layer matrix of eq. 4-5 with RBF nodes, ``S(a_i, b_i, x) = exp(-b_i ||x - a_i||^2)``.

    Eq. 4 writes a hidden node as S(a_i, b_i, x): additive nodes use S(a_i . x + b_i),
    RBF nodes (Huang's RBF-ELM) a centre a_i (column i of ``C``, shape (n_features, L))
    and an impact width b_i > 0.  RBF nodes respond locally, so one sample moves the
    output weights of the nodes near it.  Shape (n_samples, L).
    """
    X = np.atleast_2d(X)
    D = X @ C
    D *= -2.0
    D += np.einsum("ij,ij->i", X, X)[:, None]
    D += np.einsum("ij,ij->j", C, C)[None, :]
    np.maximum(D, 0.0, out=D)
    D *= -np.asarray(widths)
    return np.exp(D, out=D)


def hidden_layer(X, W, b, activation="sigmoid", out=None):
    """Hidden-layer output matrix ``H = S(X W + b)`` of eq. 4-5 (and eq. 8).

    Row j is the hidden response to sample x_j; shape (n_samples, L).
    ``activation`` is a name from :data:`ACTIVATIONS` or a callable ``S(Z, out)``;
    ``"rbf"`` selects RBF nodes (:func:`rbf_hidden_layer`: W holds centres, b widths).
    """
    if isinstance(activation, str) and activation == "rbf":
        return rbf_hidden_layer(X, W, b)
    S = activation if callable(activation) else activation_function(activation)
    Z = np.matmul(X, W, out=out)
    Z += b
    return S(Z, Z)


def hidden_vector(x, W, b, S_one, out):
    """One row of eq. 8: ``h = S(x W + b)`` for one sample (Step 2.2 of sec. 2.4).

    Hot-path kernel: no validation; writes into the preallocated ``out`` (L,);
    ``S_one(z, z)`` is an in-place one-sample activation.
    """
    np.dot(x, W, out)
    np.add(out, b, out)
    S_one(out, out)
    return out


def output_weights_pinv(H, T):
    """Output weights of eq. 6, ``beta = H^+ T`` (Moore-Penrose, minimum norm).

    Solved with LAPACK ``gelsd`` (SVD based), never by forming (H'H)^-1.
    """
    beta, *_ = scipy.linalg.lstsq(H, T, lapack_driver="gelsd", check_finite=False)
    return beta


def output_weights_ridge(H, T, alpha):
    """Output weights of eq. 6 with a ridge term: ``beta = (H'H + alpha I)^-1 H'T``.

    ``alpha == 0`` is the paper's Moore-Penrose solution (:func:`output_weights_pinv`).
    Otherwise a Cholesky solve of the normal equations; if that factorisation fails
    the same ridge solution is computed from the stacked least-squares problem
    ``[H; sqrt(alpha) I] beta = [T; 0]``.
    """
    alpha = float(alpha)
    if alpha == 0.0:
        return output_weights_pinv(H, T)
    L = H.shape[1]
    A = H.T @ H
    A.flat[:: L + 1] += alpha
    B = H.T @ T
    try:
        cf = scipy.linalg.cho_factor(A, lower=False, overwrite_a=True, check_finite=False)
        return scipy.linalg.cho_solve(cf, B, overwrite_b=True, check_finite=False)
    except np.linalg.LinAlgError:
        Ha = np.vstack([H, math.sqrt(alpha) * np.eye(L)])
        Ta = np.vstack([T.reshape(len(T), -1), np.zeros((L, T.size // len(T)))])
        beta, *_ = scipy.linalg.lstsq(Ha, Ta, check_finite=False)
        return beta.reshape((L,) + T.shape[1:])


def pack_weights(W, b):
    """Particle coding of sec. 2.6 Step 3: concatenate ``W`` (row-major) and ``b``."""
    return np.concatenate([np.asarray(W, dtype=np.float64).ravel(), np.asarray(b, np.float64)])


def unpack_weights(theta, n_features, n_hidden):
    """Inverse of :func:`pack_weights`: a particle (d*L + L,) -> views ``(W, b)``."""
    theta = np.asarray(theta, dtype=np.float64)
    k = n_features * n_hidden
    if theta.shape != (k + n_hidden,):
        raise ValueError(
            f"particle must have {k + n_hidden} values (n_features*n_hidden + n_hidden), "
            f"got shape {theta.shape}"
        )
    return theta[:k].reshape(n_features, n_hidden), theta[k:]


def output_weights_per_output(H, outputs, T, n_outputs, alpha):
    """Eq. 6 solved separately for each output column on the samples that carry it.

    ``outputs`` (n,) names the output column each target in ``T`` (n,) belongs to (for
    Q-learning: the action taken); column k is the ridge solution over the rows with
    ``outputs == k`` (zero if there are none).  Returns beta of shape (L, n_outputs).
    """
    beta = np.zeros((H.shape[1], int(n_outputs)))
    for k in range(int(n_outputs)):
        m = outputs == k
        if m.any():
            beta[:, k] = output_weights_ridge(H[m], T[m], alpha)
    return beta


def _output_groups(T, outputs, n_outputs):
    """Rows sorted by output column and the (start, stop) of each column's block.

    Multi-output targets (``outputs`` None) are one block of all rows, (N, m); per-output
    targets are 1-D with ``outputs[i]`` naming the column of row i (Q-learning: the action).
    """
    T = np.asarray(T, dtype=np.float64)
    if outputs is None:
        T2 = T.reshape(len(T), -1)
        return np.arange(len(T)), T2, [(0, len(T))]
    outputs = np.asarray(outputs)
    order = np.argsort(outputs, kind="stable")
    counts = np.bincount(outputs, minlength=int(n_outputs))
    edges = np.concatenate([[0], np.cumsum(counts)])
    return order, T[order].reshape(-1, 1), [(int(edges[k]), int(edges[k + 1]))
                                           for k in range(int(n_outputs))]


def _hidden_into(X, W, b, S, fused, out):
    """Eq. 4-5 for one particle into ``out``: ``S(X W + b)``, or with ``fused`` (W and b
    negated, S the float64 sigmoid) ``1 / (1 + exp(X W + b))`` -- the same values bit for
    bit, as IEEE rounding is symmetric in the sign, one pass fewer."""
    np.matmul(X, W, out=out)
    out += b
    if not fused:
        return S(out, out)
    np.exp(out, out=out)  # (the caller holds np.errstate(over="ignore"))
    np.add(out, 1.0, out=out)
    return np.reciprocal(out, out=out)


def _hidden_rows(X, W, b, S, fused):
    with np.errstate(over="ignore"):
        H = _hidden_into(X, W, b, S, fused, np.empty((len(X), W.shape[1]), W.dtype))
    return H.astype(np.float64)


def pso_elm_fitness(positions, X, T, n_hidden, alpha=1e-6, activation="sigmoid", outputs=None,
                    n_outputs=None, X_val=None, T_val=None, outputs_val=None, block=16,
                    dtype=np.float64):
    """PSO-ELM fitness of a whole swarm (sec. 2.6 Step 3), all particles batched.

    A particle codes ``(W, b)`` (:func:`pack_weights`); its ELM takes the ridge output
    weights of eq. 6 on ``(X, T)`` -- with ``outputs`` each output column fitted on its
    own rows (:func:`output_weights_per_output`).  The fitness is the RMSE of "the output
    matrix of the training samples" (Step 3) against T, or with ``X_val`` the RMSE on the
    validation samples.  Each particle's hidden matrix (N, L) is formed and reduced to its
    Gram blocks while it is in the cache; the Gram matrices of ``block`` particles at a
    time are solved in batched LAPACK calls; the
    training error comes from the normal equations, ``||T - H beta||^2 = T'T - beta'H'T
    - alpha ||beta||^2``, without forming the predictions.  The hidden matrices and their
    Gram products are computed in ``dtype``, the solves and sums in float64.  float64 (the
    default) because the swarm's decisions rank these costs: in float32 their rounding
    (relative 1e-4 here) differs between BLAS kernels and flips which particle is best on
    another machine; in float64 it is about 1e-14, far below the swarm's comparison
    tolerance (:class:`~qoselm_mj.learn.pso.ParticleSwarm` ``rtol``).  float32 is 1.1-1.6x
    faster.  Returns (n_particles,) costs; a non-finite cost becomes inf.
    """
    positions = np.atleast_2d(np.asarray(positions, dtype=np.float64))
    X = np.asarray(X, dtype=np.float64)
    n_p = len(positions)
    d, L = X.shape[1], int(n_hidden)
    if positions.shape[1] != d * L + L:
        raise ValueError(f"particles must have {d * L + L} values, got {positions.shape[1]}")
    if isinstance(activation, str) and activation == "sigmoid" and dtype == np.float64:
        S = _sigmoid_exp  # the same function, cheaper in float64 (rounding differs: ~1 ulp)
    else:
        S = activation if callable(activation) else activation_function(activation)
    alpha = float(alpha)
    order, Ts, groups = _output_groups(T, outputs, n_outputs)
    Xs = X[order].astype(dtype)
    validate = X_val is not None
    if validate:
        vorder, Tv, vgroups = _output_groups(T_val, outputs_val, n_outputs)
        Xv = np.asarray(X_val, dtype=np.float64)[vorder].astype(dtype)
        n_values = Tv.size
    else:
        n_values = Ts.size
    costs = np.full(n_p, np.inf)
    if n_values == 0:
        return np.zeros(n_p)
    diag = np.arange(L)
    fused = S is _sigmoid_exp  # 1 / (1 + exp(X(-W) - b)): the negation folded into W, b
    # One particle at a time through its hidden matrix, its sigmoid and its Gram blocks,
    # so that each (N, L) matrix stays in the cache between these passes; the solves and
    # sums of `block` particles are batched.  Every product is the same BLAS call on the
    # same operands as a stacked matmul, so the costs are the same bit for bit.
    Hp = np.empty((len(Xs), L), dtype)
    Hvp = np.empty((len(Xv), L), dtype) if validate else None
    for lo in range(0, n_p, int(block)):
        P = positions[lo:lo + int(block)]
        W = P[:, :d * L].reshape(-1, d, L).astype(dtype)
        b = P[:, d * L:].astype(dtype)
        if fused:
            np.negative(W, out=W)
            np.negative(b, out=b)
        k = len(P)
        G = np.zeros((len(groups), k, L, L))
        C = np.zeros((len(groups), k, L, Ts.shape[1]))
        Rv = [None] * len(groups)  # validation rows' hidden matrices, per group
        if validate:
            Rv = [np.empty((k, vz - va, L), dtype) for va, vz in vgroups]
        blocks = [(g, Hp[a:z], Ts[a:z].astype(dtype)) for g, (a, z) in enumerate(groups)
                  if z > a]
        with np.errstate(over="ignore"):  # exp(-z) = inf gives exactly 0
            for p in range(k):
                _hidden_into(Xs, W[p], b[p], S, fused, Hp)  # eq. 4-5 for particle p
                if validate:
                    _hidden_into(Xv, W[p], b[p], S, fused, Hvp)
                for g, Hg, Tg in blocks:
                    HgT = Hg.T
                    if dtype == np.float64:
                        np.matmul(HgT, Hg, out=G[g, p])
                        np.matmul(HgT, Tg, out=C[g, p])
                    else:
                        G[g, p] = np.matmul(HgT, Hg)
                        C[g, p] = np.matmul(HgT, Tg)
                    if validate:
                        va, vz = vgroups[g]
                        Rv[g][p] = Hvp[va:vz]
        sse = np.zeros(k)
        for g, (a, z) in enumerate(groups):
            if z <= a:  # no training rows: beta = 0, a validation row's error is its target
                if validate:
                    va, vz = vgroups[g]
                    sse += float(np.sum(Tv[va:vz] * Tv[va:vz]))
                continue
            Tg = Ts[a:z]
            Gg, Cg = G[g], C[g]
            Gg[:, diag, diag] += alpha
            try:
                beta = np.linalg.solve(Gg, Cg)  # eq. 6 with the ridge term, batched
            except np.linalg.LinAlgError:  # singular (alpha = 0): the pseudo-inverse
                beta = np.stack([output_weights_pinv(_hidden_rows(Xs[a:z], W[p], b[p], S,
                                                                  fused), Tg)
                                 for p in range(k)])
            if validate:
                va, vz = vgroups[g]
                if vz > va:
                    r = Tv[va:vz] - np.matmul(Rv[g].astype(np.float64), beta)
                    sse += np.einsum("pij,pij->p", r, r)
            else:
                sse += (float(np.sum(Tg * Tg)) - np.einsum("plm,plm->p", beta, Cg)
                        - alpha * np.einsum("plm,plm->p", beta, beta))
        with np.errstate(invalid="ignore"):
            c = np.sqrt(np.maximum(sse, 0.0) / n_values)
        costs[lo:lo + len(P)] = np.where(np.isfinite(c), c, np.inf)
    return costs


def make_pso_elm_objective(X_train, T_train, X_val, T_val, n_hidden, activation="sigmoid",
                           alpha=1e-6, outputs_train=None, outputs_val=None, n_outputs=None,
                           dtype=np.float64):
    """PSO-ELM fitness (sec. 2.6 Step 3) as a swarm objective ``objective(positions) -> costs``.

    ``X_val = None``: the training-sample RMSE (the paper's Step 3); otherwise the
    validation RMSE.  See :func:`pso_elm_fitness`.
    """
    def objective(positions):
        return pso_elm_fitness(positions, X_train, T_train, n_hidden, alpha, activation,
                               outputs_train, n_outputs, X_val, T_val, outputs_val, dtype=dtype)

    return objective
