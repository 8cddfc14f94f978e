"""Extreme learning machines: batch ELM (paper sec. 2.3) and OS-ELM (sec. 2.4).

Notation.  The paper writes the inverse Gram matrix of OS-ELM as ``Y_k`` and the
targets as ``P``; this module follows the OS-ELM literature (Liang et al. 2006) and
calls the inverse Gram matrix ``P`` and the targets ``T``.  The output weights
(the paper's theta) are ``beta``.  The hidden layer is ``H = S(X W + b)`` with ``W``
of shape (n_features, L) (column i is the paper's a_i) and ``b`` of shape (L,).

Every equation of the paper lives in one small module-level function whose
docstring cites it; the estimators only orchestrate those functions:

* :func:`hidden_layer` / :func:`hidden_vector`  -- eq. 4-5 (and Step 2.2, eq. 8)
* :func:`output_weights_pinv`                    -- eq. 6 (Moore-Penrose)
* :func:`output_weights_ridge`                   -- eq. 6 with a ridge term
* :func:`oselm_initial_state`                    -- Step 1, eq. 7 and 12
* :func:`oselm_prior_state`                      -- the ridge start P0 = I/alpha
* :func:`oselm_update_chunk`                     -- Step 3, eq. 16 and 20 (chunk)
* :func:`oselm_update_one`                       -- Step 3, eq. 16 and 20 (one sample)

scikit-learn is optional: when it is importable the estimators derive from its
``BaseEstimator``/``RegressorMixin`` (and pass ``check_estimator``); otherwise a
small stand-in base class provides ``get_params``/``set_params``/``score``.
All arithmetic is float64.
"""

from __future__ import annotations

import inspect
import math
import numbers
import warnings

import numpy as np
import scipy.linalg
import scipy.sparse
from scipy.linalg import blas as _blas
from scipy.linalg import lapack as _lapack
from scipy.special import expit as _expit

try:  # scikit-learn is a test/dev dependency only
    from sklearn.base import BaseEstimator as _BaseEstimator
    from sklearn.base import RegressorMixin as _RegressorMixin
    from sklearn.exceptions import NotFittedError

    HAVE_SKLEARN = True
except ImportError:  # pragma: no cover - exercised by a subprocess test
    HAVE_SKLEARN = False

    class NotFittedError(ValueError, AttributeError):
        """Raised when a method needs a fitted estimator (mirrors sklearn's)."""

    class _BaseEstimator:
        """Minimal stand-in for ``sklearn.base.BaseEstimator``."""

        @classmethod
        def _get_param_names(cls):
            sig = inspect.signature(cls.__init__)
            return sorted(
                p.name
                for p in sig.parameters.values()
                if p.name != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
            )

        def get_params(self, deep=True):
            return {k: getattr(self, k) for k in self._get_param_names()}

        def set_params(self, **params):
            valid = self._get_param_names()
            for k, v in params.items():
                if k not in valid:
                    raise ValueError(
                        f"Invalid parameter {k!r} for estimator {type(self).__name__}. "
                        f"Valid parameters are: {valid!r}."
                    )
                setattr(self, k, v)
            return self

        def __repr__(self):
            args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
            return f"{type(self).__name__}({args})"

    class _RegressorMixin:
        """Minimal stand-in for ``sklearn.base.RegressorMixin`` (R^2 score)."""

        _estimator_type = "regressor"

        def score(self, X, y, sample_weight=None):
            y = np.asarray(y, dtype=np.float64)
            pred = np.asarray(self.predict(X), dtype=np.float64).reshape(y.shape)
            y2 = y.reshape(len(y), -1)
            p2 = pred.reshape(len(y), -1)
            w = np.ones(len(y)) if sample_weight is None else np.asarray(sample_weight, float)
            ss_res = (w[:, None] * (y2 - p2) ** 2).sum(axis=0)
            mean = np.average(y2, axis=0, weights=w)
            ss_tot = (w[:, None] * (y2 - mean) ** 2).sum(axis=0)
            with np.errstate(divide="ignore", invalid="ignore"):
                r2 = np.where(ss_tot > 0, 1.0 - ss_res / ss_tot, np.where(ss_res > 0, 0.0, 1.0))
            return float(np.mean(r2))


__all__ = [
    "ACTIVATIONS",
    "HAVE_SKLEARN",
    "NotFittedError",
    "NumericalBreakdown",
    "activation_function",
    "init_hidden_weights",
    "hidden_layer",
    "hidden_vector",
    "output_weights_pinv",
    "output_weights_ridge",
    "oselm_prior_state",
    "oselm_initial_state",
    "oselm_update_chunk",
    "oselm_update_one",
    "ridge_fit_predict",
    "pack_weights",
    "unpack_weights",
    "make_pso_elm_objective",
    "pso_elm_fitness",
    "gram_factor",
    "oselm_initial_weights",
    "output_weights_per_output",
    "ELMRegressor",
    "OSELMCore",
    "OSELMRegressor",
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


def ridge_fit_predict(X_train, T_train, X_eval, W, b, alpha=1e-6, activation="sigmoid"):
    """Functional ELM: hidden layer (eq. 4-5), ridge output weights (eq. 6), predict.

    Returns ``(beta, H_eval @ beta)``.  No validation and no estimator overhead,
    for use inside a PSO fitness loop (one call per particle).
    """
    S = activation if callable(activation) else activation_function(activation)
    H = hidden_layer(X_train, W, b, S)
    beta = output_weights_ridge(H, T_train, alpha)
    return beta, hidden_layer(X_eval, W, b, S) @ beta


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


def pso_elm_fitness(positions, X, T, n_hidden, alpha=1e-6, activation="sigmoid", outputs=None,
                    n_outputs=None, X_val=None, T_val=None, outputs_val=None, block=16,
                    dtype=np.float32):
    """PSO-ELM fitness of a whole swarm (sec. 2.6 Step 3), all particles batched.

    A particle codes ``(W, b)`` (:func:`pack_weights`); its ELM takes the ridge output
    weights of eq. 6 on ``(X, T)`` -- with ``outputs`` each output column fitted on its
    own rows (:func:`output_weights_per_output`).  The fitness is the RMSE of "the output
    matrix of the training samples" (Step 3) against T, or with ``X_val`` the RMSE on the
    validation samples.  Hidden matrices of ``block`` particles at a time are stacked
    (block, N, L), their Gram matrices formed and solved in batched LAPACK calls; the
    training error comes from the normal equations, ``||T - H beta||^2 = T'T - beta'H'T
    - alpha ||beta||^2``, without forming the predictions.  The hidden matrices and their
    Gram products are computed in ``dtype`` (float32 by default: 4x faster, and the
    fitness only ranks particles -- its relative error is about 1e-5), the solves and sums in
    float64.  Returns (n_particles,) costs; a non-finite cost becomes inf.
    """
    positions = np.atleast_2d(np.asarray(positions, dtype=np.float64))
    X = np.asarray(X, dtype=np.float64)
    n_p = len(positions)
    d, L = X.shape[1], int(n_hidden)
    if positions.shape[1] != d * L + L:
        raise ValueError(f"particles must have {d * L + L} values, got {positions.shape[1]}")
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
    for lo in range(0, n_p, int(block)):
        P = positions[lo:lo + int(block)]
        W = P[:, :d * L].reshape(-1, d, L).astype(dtype)
        b = P[:, d * L:].astype(dtype)
        H = np.matmul(Xs, W)  # (p, N, L): eq. 4-5 for every particle
        H += b[:, None, :]
        S(H, H)
        if validate:
            Hv = np.matmul(Xv, W)
            Hv += b[:, None, :]
            S(Hv, Hv)
        sse = np.zeros(len(P))
        for g, (a, z) in enumerate(groups):
            if z <= a:
                continue
            Hg = H[:, a:z, :]
            Tg = Ts[a:z]
            HgT = Hg.transpose(0, 2, 1)
            G = np.matmul(HgT, Hg).astype(np.float64)  # (p, L, L)
            G[:, diag, diag] += alpha
            C = np.matmul(HgT, Tg.astype(dtype)).astype(np.float64)  # (p, L, m)
            try:
                beta = np.linalg.solve(G, C)  # eq. 6 with the ridge term, batched
            except np.linalg.LinAlgError:  # singular (alpha = 0): the pseudo-inverse
                beta = np.stack([output_weights_pinv(h.astype(np.float64), Tg) for h in Hg])
            if validate:
                va, vz = vgroups[g]
                if vz > va:
                    r = Tv[va:vz] - np.matmul(Hv[:, va:vz, :].astype(np.float64), beta)
                    sse += np.einsum("pij,pij->p", r, r)
            else:
                sse += (float(np.sum(Tg * Tg)) - np.einsum("plm,plm->p", beta, C)
                        - alpha * np.einsum("plm,plm->p", beta, beta))
        with np.errstate(invalid="ignore"):
            c = np.sqrt(np.maximum(sse, 0.0) / n_values)
        costs[lo:lo + len(P)] = np.where(np.isfinite(c), c, np.inf)
    return costs


def make_pso_elm_objective(X_train, T_train, X_val, T_val, n_hidden, activation="sigmoid",
                           alpha=1e-6, outputs_train=None, outputs_val=None, n_outputs=None,
                           dtype=np.float32):
    """PSO-ELM fitness (sec. 2.6 Step 3) as a swarm objective ``objective(positions) -> costs``.

    ``X_val = None``: the training-sample RMSE (the paper's Step 3); otherwise the
    validation RMSE.  See :func:`pso_elm_fitness`.
    """
    def objective(positions):
        return pso_elm_fitness(positions, X_train, T_train, n_hidden, alpha, activation,
                               outputs_train, n_outputs, X_val, T_val, outputs_val, dtype=dtype)

    return objective


# ---------------------------------------------------------------------------
# OS-ELM (sec. 2.4)
# ---------------------------------------------------------------------------


def oselm_prior_state(n_hidden, n_outputs, alpha):
    """Ridge start of the sequential phase: ``P0 = I/alpha``, ``beta0 = 0``.

    Absorbing any data from here with eq. 16 and 20 gives exactly the ridge
    solution of eq. 6, ``(H'H + alpha I)^-1 H'T``, with no minimum batch size.
    Arrays are Fortran-ordered so BLAS can update them in place.
    """
    alpha = float(alpha)
    if not alpha > 0.0:
        raise ValueError(f"the ridge start P0 = I/alpha needs alpha > 0, got {alpha!r}")
    P = np.asfortranarray(np.eye(n_hidden) / alpha)
    beta = np.zeros((n_hidden, n_outputs), order="F")
    return P, beta


def gram_factor(H0, alpha=0.0):
    """Cholesky factor of ``H0'H0 + alpha I``, the inverse of the paper's ``Y_0`` (eq. 12)."""
    N0, L = H0.shape
    A = H0.T @ H0
    A.flat[:: L + 1] += float(alpha)
    try:
        return scipy.linalg.cho_factor(A, lower=False, overwrite_a=True, check_finite=False)
    except np.linalg.LinAlgError:
        raise np.linalg.LinAlgError(
            f"H0'H0 + alpha I is not positive definite (N0={N0}, L={L}, alpha={alpha}); "
            "the paper's start needs N0 >= L linearly independent hidden rows, "
            "or use alpha > 0 / init='ridge'"
        ) from None


def oselm_initial_state(H0, T0, alpha=0.0, factor=None):
    """Initialisation phase, Step 1.2, eq. 7 and 12.

    ``P0 = (H0'H0 + alpha I)^-1`` (the paper's ``Y_0``; ``alpha=0`` is the paper
    exactly and needs rank(H0) = L, hence N0 >= L) and ``beta0 = P0 H0'T0``.
    Computed through one Cholesky factorisation (:func:`gram_factor`, or ``factor``
    when the same H0 is refitted to new targets).  ``T0`` is 2-D (N0, m).
    """
    L = H0.shape[1]
    cf = gram_factor(H0, alpha) if factor is None else factor
    P0 = np.asfortranarray(scipy.linalg.cho_solve(cf, np.eye(L), check_finite=False))
    P0 = np.asfortranarray(0.5 * (P0 + P0.T))
    return P0, oselm_initial_weights(H0, T0, cf)


def oselm_initial_weights(H0, T0, factor):
    """The output weights of Step 1.2, eq. 7: ``beta0 = (H0'H0 + alpha I)^-1 H0'T0``, from the
    Gram factor (:func:`gram_factor`) alone (a refit to new targets that needs no P0)."""
    return np.asfortranarray(scipy.linalg.cho_solve(factor, H0.T @ T0, check_finite=False))


def oselm_update_chunk(P, beta, H, T, forgetting=1.0):
    """Sequential phase, Step 3, eq. 16 and 20 for a chunk of k samples.

    With ``K = I + H P H'`` (eq. 16's denominator) and ``G = K^-1 H P``:

    * eq. 16: ``P_new = P - P H' K^-1 H P = P - (P H') G``
    * eq. 20: ``beta_new = beta + P_new H'(T - H beta) = beta + G'(T - H beta)``
      (``P_new H' = P H' K^-1`` by the push-through identity).

    ``K`` is solved by Cholesky, never inverted.  With a forgetting factor
    lambda < 1 each sample i (0-based in the chunk) is weighted lambda^(k-1-i) and
    the old information by lambda^k (recursive weighted least squares); this turns
    the identity in K into diag(lambda^(1+i)) and scales P_new by lambda^-k, which
    reproduces k one-sample updates exactly.  ``P`` must be the full symmetric
    matrix.  Returns new arrays ``(P_new, beta_new)`` (P_new symmetrised).
    """
    k = H.shape[0]
    PHt = P @ H.T  # (L, k)
    K = H @ PHt  # (k, k)
    lam = float(forgetting)
    if lam == 1.0:
        K.flat[:: k + 1] += 1.0
    else:
        K.flat[:: k + 1] += lam ** np.arange(1, k + 1)
    cf = scipy.linalg.cho_factor(K, lower=True, overwrite_a=True, check_finite=False)
    G = scipy.linalg.cho_solve(cf, PHt.T, check_finite=False)  # (k, L)
    beta_new = beta + G.T @ (T - H @ beta)
    P_new = P - PHt @ G
    P_new += P_new.T
    P_new *= 0.5 if lam == 1.0 else 0.5 * lam ** (-k)
    return np.asfortranarray(P_new), np.asfortranarray(beta_new)


_dsymv = _blas.dsymv
_dsyr = _blas.dsyr
_dger = _blas.dger
_ddot = _blas.ddot
_daxpy = _blas.daxpy
_dot = np.dot


def oselm_update_one(P, beta, h, t, g, scale=1.0, min_denominator=0.999):
    """Sequential phase, Step 3, eq. 16 and 20 for one sample, in place.

    For one row h the matrix ``(I + h P h')`` of eq. 16 is the scalar
    ``d = 1 + h'Ph``, so with ``g = P h``:

    * eq. 16: ``P <- P - g g' / d``           (BLAS ``dsyr``, in place)
    * eq. 20: ``beta <- beta + (g/d) (t - h'beta)``  (since ``P_new h = g/d``)

    Storage: ``P`` is Fortran-ordered and only its UPPER triangle is read and
    written (``dsymv``/``dsyr``), so the represented matrix is symmetric by
    construction; the true matrix is ``scale * P`` (a scalar factor that lets a
    forgetting factor act in O(1)).  ``g`` is a preallocated (L,) work vector.
    If ``beta`` is the (L, m) matrix all outputs move towards ``t`` of shape
    (m,); if it is one column ``beta[:, j]`` (a 1-D contiguous view) only that
    output moves towards the scalar ``t`` (Q-learning: only the taken action
    moves; the other columns then stop being a batch solution -- intended).
    Raises :class:`NumericalBreakdown` (without
    touching P or beta) if ``d < min_denominator`` or is not finite, which
    happens only when P has lost positive definiteness.  Returns the prior error
    ``t - h'beta`` (float for a column, (m,) array otherwise).
    """
    L = h.shape[0]
    _dsymv(1.0, P, h, 0.0, g, 0, 1, 0, 1, 0, 1)  # g = P h (upper triangle)
    d = 1.0 + scale * _ddot(h, g)
    if not d >= min_denominator:
        raise NumericalBreakdown(f"1 + h'Ph = {d!r}")
    c = scale / d
    _dsyr(-c, g, 0, 1, 0, L, P, 1)  # eq. 16
    if beta.ndim == 1:
        e = t - _ddot(h, beta)
        _daxpy(g, beta, L, c * e)  # eq. 20, one output column
    else:
        e = t - _dot(h, beta)
        _dger(c, g, e, 1, 1, beta, 0, 0, 1)  # eq. 20, all outputs
    return e


def _symmetric_from_upper(U):
    """Full symmetric matrix from the upper triangle of ``U`` (new F-ordered array)."""
    S = np.triu(U)
    S += np.triu(U, 1).T
    return np.asfortranarray(S)


# ---------------------------------------------------------------------------
# Input validation (sklearn-compatible messages, no sklearn needed)
# ---------------------------------------------------------------------------


def _as_float_2d(A, name, estimator_name):
    if scipy.sparse.issparse(A):
        raise TypeError(
            f"Sparse data was passed to {estimator_name} for {name}, but dense data is "
            "required. Use X.toarray() to convert to a dense numpy array."
        )
    if A is None:
        raise ValueError(f"{estimator_name} requires {name} to be an array, got None")
    arr = np.asarray(A)
    if np.iscomplexobj(arr):
        raise ValueError("Complex data not supported")
    if arr.dtype.kind in "OUSV" or arr.dtype != np.float64:
        arr = arr.astype(np.float64)
    return arr


def _check_X(est, X, reset):
    name = type(est).__name__
    X = _as_float_2d(X, "X", name)
    if X.ndim != 2:
        raise ValueError(
            f"Expected 2D array, got {X.ndim}D array instead:\narray={X!r}.\n"
            "Reshape your data either using array.reshape(-1, 1) if your data has a "
            "single feature or array.reshape(1, -1) if it contains a single sample."
        )
    if X.shape[0] < 1:
        raise ValueError(
            f"Found array with 0 sample(s) (shape={X.shape}) while a minimum of 1 is required."
        )
    if X.shape[1] < 1:
        raise ValueError(
            f"Found array with 0 feature(s) (shape={X.shape}) while a minimum of 1 is required."
        )
    if not np.isfinite(X).all():
        raise ValueError("Input X contains NaN or infinity.")
    if not reset:
        n = getattr(est, "n_features_in_", None)
        if n is not None and X.shape[1] != n:
            raise ValueError(
                f"X has {X.shape[1]} features, but {name} is expecting {n} features as input."
            )
    return X


def _check_y(est, y, n_samples):
    name = type(est).__name__
    if y is None:
        raise ValueError(f"{name} requires y to be passed, but the target y is None.")
    y = _as_float_2d(y, "y", name)
    if y.ndim not in (1, 2):
        raise ValueError(f"y must be 1-D or 2-D, got shape {y.shape}")
    if y.shape[0] != n_samples:
        raise ValueError(
            "Found input variables with inconsistent numbers of samples: "
            f"[{n_samples}, {y.shape[0]}]"
        )
    if not np.isfinite(y).all():
        raise ValueError("Input y contains NaN or infinity.")
    return y


def _make_rng(random_state):
    if isinstance(random_state, np.random.Generator):
        return random_state
    if isinstance(random_state, np.random.RandomState):
        return np.random.default_rng(random_state.randint(0, 2**31 - 1))
    if random_state is None or isinstance(random_state, numbers.Integral):
        return np.random.default_rng(random_state)
    raise ValueError(f"random_state must be None, an int or a numpy Generator, got {random_state!r}")


def _check_common_params(est):
    if not (isinstance(est.n_hidden, numbers.Integral) and est.n_hidden >= 1):
        raise ValueError(f"n_hidden must be a positive integer, got {est.n_hidden!r}")
    activation_function(est.activation)
    if not (isinstance(est.alpha, numbers.Real) and est.alpha >= 0 and math.isfinite(est.alpha)):
        raise ValueError(f"alpha must be a finite number >= 0, got {est.alpha!r}")
    if not (isinstance(est.weight_scale, numbers.Real) and est.weight_scale > 0):
        raise ValueError(f"weight_scale must be > 0, got {est.weight_scale!r}")


def _check_weights(W, b, n_features, n_hidden):
    W = np.ascontiguousarray(W, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    if W.shape != (n_features, n_hidden) or b.shape != (n_hidden,):
        raise ValueError(
            f"expected W of shape {(n_features, n_hidden)} and b of shape {(n_hidden,)}, "
            f"got {W.shape} and {b.shape}"
        )
    if not (np.isfinite(W).all() and np.isfinite(b).all()):
        raise ValueError("W and b must be finite")
    return W.copy(), b.copy()


class _TagsMixin:
    if HAVE_SKLEARN:

        def __sklearn_tags__(self):
            tags = super().__sklearn_tags__()
            tags.target_tags.multi_output = True
            tags.target_tags.single_output = True
            return tags


def _require_fitted(est):
    if not hasattr(est, "beta_"):
        raise NotFittedError(
            f"This {type(est).__name__} instance is not fitted yet. Call 'fit' with "
            "appropriate arguments before using this estimator."
        )


# ---------------------------------------------------------------------------
# Estimators
# ---------------------------------------------------------------------------


class _HiddenLayerMixin:
    """What ELM and OS-ELM share once fitted: the hidden matrix and the prediction."""

    def hidden_matrix(self, X):
        """Hidden-layer matrix H of eq. 5 for (validated) X, shape (n_samples, L)."""
        _require_fitted(self)
        X = _check_X(self, X, reset=False)
        return hidden_layer(X, self.W_, self.b_, self.activation)

    def predict(self, X):
        """``H beta`` (eq. 5) for validated X."""
        _require_fitted(self)
        X = _check_X(self, X, reset=False)
        out = hidden_layer(X, self.W_, self.b_, self.activation) @ self.beta_
        return out.ravel() if self._y_ndim == 1 else out


class ELMRegressor(_HiddenLayerMixin, _TagsMixin, _RegressorMixin, _BaseEstimator):
    """Batch extreme learning machine regressor (paper sec. 2.3, eq. 4-6).

    Parameters
    ----------
    n_hidden : int
        Number of hidden nodes L.
    activation : {"sigmoid", "tanh", "relu", "sin", "identity"}
        Hidden mapping S of eq. 4.
    alpha : float
        Ridge term of eq. 6; ``0`` gives the paper's Moore-Penrose pseudo-inverse.
    weight_scale : float
        Input weights and biases are drawn from U(-weight_scale, weight_scale).
    random_state : None, int or numpy Generator
        Seed of the input weights.

    Fitted attributes: ``W_`` (n_features, L), ``b_`` (L,), ``beta_`` (L, m),
    ``n_features_in_``, ``n_outputs_``.  Predictions are 1-D when ``y`` was 1-D.
    """

    def __init__(self, n_hidden=64, activation="sigmoid", alpha=1e-6, weight_scale=1.0,
                 random_state=None):
        self.n_hidden = n_hidden
        self.activation = activation
        self.alpha = alpha
        self.weight_scale = weight_scale
        self.random_state = random_state

    def fit(self, X, y):
        """Draw random (W, b) (eq. 4) and solve the output weights (eq. 6)."""
        _check_common_params(self)
        X = _check_X(self, X, reset=True)
        rng = _make_rng(self.random_state)
        W, b = init_hidden_weights(X.shape[1], self.n_hidden, rng, self.weight_scale)
        return self._fit(X, y, W, b)

    def fit_with_weights(self, X, y, W, b):
        """Solve eq. 6 for given input weights ``W`` (n_features, L) and biases ``b``.

        Used by PSO-ELM, where a particle encodes (W, b) (sec. 2.6).
        """
        _check_common_params(self)
        X = _check_X(self, X, reset=True)
        W, b = _check_weights(W, b, X.shape[1], self.n_hidden)
        return self._fit(X, y, W, b)

    def _fit(self, X, y, W, b):
        y = _check_y(self, y, X.shape[0])
        T = y.reshape(len(y), -1)
        H = hidden_layer(X, W, b, self.activation)
        beta = output_weights_ridge(H, T, self.alpha)
        self.W_ = W
        self.b_ = b
        self.beta_ = np.asarray(beta, dtype=np.float64).reshape(self.n_hidden, T.shape[1])
        self.n_features_in_ = X.shape[1]
        self.n_outputs_ = T.shape[1]
        self._y_ndim = y.ndim
        return self



class OSELMCore:
    """The sequential phase of OS-ELM (sec. 2.4) on hidden vectors, with its guards.

    The one implementation of every OS-ELM step; :class:`OSELMRegressor` and the
    Q-learning agents (:mod:`qoselm_mj.learn.agents.q_oselm`) both run on it:

    * :meth:`reset`        -- the ridge start ``P0 = I/alpha, beta0 = 0`` (:func:`oselm_prior_state`)
    * :meth:`initialize`   -- Step 1, eq. 7 and 12 on a batch (:func:`oselm_initial_state`)
    * :meth:`update_one`   -- Step 3, eq. 16 and 20 for one sample, in place (:func:`oselm_update_one`)
    * :meth:`update_chunk` -- Step 3 for a chunk (:func:`oselm_update_chunk`)
    * forgetting (``forgetting < 1``: P <- P/lambda before each sample) limited by a trace
      cap, a periodic check every ``check_every`` updates, and :meth:`repair`.

    Storage: ``P`` (the paper's Y_k) is Fortran-ordered and only its upper triangle is read
    and written; the true matrix is ``scale * P`` (forgetting acts on the scalar in O(1)).
    ``beta`` is (L, m), Fortran-ordered; pass ``beta=`` a Fortran-contiguous (L, m) view to
    keep the output weights inside a larger matrix (the agents keep all actions' columns in
    one matrix, so all Q values are one product).  P and beta are only ever updated in place.

    The trace cap is ``max_trace`` or, by default, the trace of the prior (L / alpha, or of
    P0 when alpha = 0).  Checks: a non-finite P is reset to the prior, a non-finite beta to
    0, a P whose Cholesky factorisation fails is repaired by flooring its eigenvalues; each
    event warns (RuntimeWarning) and counts in ``n_repairs``.
    """

    def __init__(self, n_hidden, n_outputs=1, alpha=1e-3, forgetting=1.0, max_trace=None,
                 check_every=2000, beta=None):
        L = self.n_hidden = int(n_hidden)
        self.n_outputs = int(n_outputs)
        self.alpha = float(alpha)
        self.forgetting = float(forgetting)
        self.max_trace = None if max_trace is None else float(max_trace)
        self.check_every = int(check_every)
        self.P = np.zeros((L, L), order="F")
        if beta is None:
            beta = np.zeros((L, self.n_outputs), order="F")
        elif beta.shape != (L, self.n_outputs) or not beta.flags.f_contiguous \
                or beta.dtype != np.float64:
            raise ValueError(f"beta storage must be a Fortran-contiguous float64 array of "
                             f"shape {(L, self.n_outputs)}")
        self.beta = beta
        self._make_buffers()
        self._set_prior_scale(1.0 / self.alpha if self.alpha > 0 else 1.0)
        self._restart_counters()

    # -- buffers ------------------------------------------------------------------------

    def _make_buffers(self):
        L = self.n_hidden
        self._g = np.empty(L)
        self._ones = np.ones(L)
        self._Pflat = self.P.reshape(-1, order="F")  # a view: diagonal = [:: L + 1]
        self._cols = tuple(self.beta[:, j] for j in range(self.n_outputs))  # views

    _BUFFERS = ("_g", "_ones", "_Pflat", "_cols")

    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if k not in self._BUFFERS}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._make_buffers()

    def _set_prior_scale(self, p_prior):
        self.p_prior = float(p_prior)
        self.trace_cap = self.max_trace if self.max_trace is not None else self.p_prior * self.n_hidden

    def _restart_counters(self):
        self.scale = 1.0
        self.n_updates = 0
        self.n_repairs = 0
        self.next_check = self.check_every if self.check_every else -1

    # -- Step 1 ---------------------------------------------------------------------------

    def reset(self):
        """The ridge start ``P0 = I/alpha``, ``beta0 = 0`` (needs alpha > 0)."""
        P0, beta0 = oselm_prior_state(self.n_hidden, self.n_outputs, self.alpha)
        self.P[...] = P0
        self.beta[...] = beta0
        self._set_prior_scale(1.0 / self.alpha)
        self._restart_counters()
        return self

    def initialize(self, H0, T0, factor=None):
        """Step 1 (eq. 7, with the ridge term): ``P0 = (H0'H0 + alpha I)^-1``, ``beta0 = P0 H0'T0``.

        ``factor``: :func:`gram_factor` of H0, when the same rows are refitted repeatedly."""
        T0 = np.asarray(T0, dtype=np.float64).reshape(len(H0), self.n_outputs)
        P0, beta0 = oselm_initial_state(H0, T0, self.alpha, factor)
        self.P[...] = P0
        self.beta[...] = beta0
        if self.alpha <= 0:
            self._set_prior_scale(float(np.trace(P0)) / self.n_hidden)
        self._restart_counters()
        return self

    # -- Step 3 ---------------------------------------------------------------------------

    def update_one(self, h, t, column=None):
        """Eq. 16 and 20 for one hidden vector ``h`` (L,): all outputs move towards ``t``
        (m,), or with ``column=j`` only output j towards the scalar ``t``.  Returns the
        prior error ``t - h'beta``."""
        if self.forgetting != 1.0:
            self._forget()
        beta = self.beta if column is None else self._cols[column]
        try:
            e = oselm_update_one(self.P, beta, h, t, self._g, self.scale)
        except NumericalBreakdown:
            e = self._update_after_repair(h, t, beta)
        n = self.n_updates = self.n_updates + 1
        if n == self.next_check:
            self.check()
        return e

    def update_chunk(self, H, T):
        """Eq. 16 and 20 for a chunk of k hidden rows ``H`` (k, L) and targets ``T`` (k, m)."""
        P = self.scale * _symmetric_from_upper(self.P)
        lam = self.forgetting
        try:
            P_new, beta_new = oselm_update_chunk(P, self.beta, H, T, lam)
        except np.linalg.LinAlgError:
            self.repair()
            P = self.scale * _symmetric_from_upper(self.P)
            P_new, beta_new = oselm_update_chunk(P, self.beta, H, T, lam)
        if lam < 1.0:  # trace guard
            tr = float(np.trace(P_new))
            if tr > self.trace_cap:
                P_new *= max(lam ** len(H), self.trace_cap / tr)
        self.P[...] = P_new
        self.beta[...] = beta_new
        self.scale = 1.0
        if not (np.isfinite(P_new).all() and np.isfinite(beta_new).all()):
            self.check()

    def _stored_trace(self):
        """trace of the stored matrix (P / scale): one strided BLAS dot, O(L)."""
        L = self.n_hidden
        return _ddot(self._Pflat, self._ones, L, 0, L + 1, 0, 1)

    def _forget(self):
        """Forgetting: P <- P/lambda, limited so that trace(P) <= trace cap (O(1))."""
        s = self.scale
        tr = s * self._stored_trace()  # current trace(P), exact
        f = 1.0 / self.forgetting
        if tr * f > self.trace_cap:
            f = max(1.0, self.trace_cap / tr)
        s *= f
        if s > 1e8:  # fold the scalar into the matrix now and then
            self.P *= s
            s = 1.0
        self.scale = s

    def _update_after_repair(self, h, t, beta):
        if not np.isfinite(h).all():
            raise ValueError("non-finite hidden vector (input contains NaN or infinity)")
        self.repair()
        return oselm_update_one(self.P, beta, h, t, self._g, self.scale, -np.inf)

    # -- guards ---------------------------------------------------------------------------

    def check(self):
        """The periodic check: fold the scale, reset non-finite P/beta, repair an indefinite P."""
        if self.check_every:
            self.next_check = self.n_updates + self.check_every
        if self.scale != 1.0:
            self.P *= self.scale
            self.scale = 1.0
        if not np.isfinite(self.beta).all():
            self.beta[...] = 0.0
            self.n_repairs += 1
            warnings.warn("OS-ELM: non-finite beta was reset to 0", RuntimeWarning, stacklevel=3)
        if not np.isfinite(np.triu(self.P)).all():
            self._reset_P()
            return
        _, info = _lapack.dpotrf(self.P, lower=0, clean=0, overwrite_a=0)
        if info != 0:
            self.repair()

    def _reset_P(self):
        self.P[...] = 0.0
        self.P.flat[:: self.n_hidden + 1] = self.p_prior
        self.scale = 1.0
        self.n_repairs += 1
        warnings.warn("OS-ELM: non-finite P was reset to the prior I/alpha", RuntimeWarning,
                      stacklevel=3)

    def repair(self):
        """Restore a positive definite P: eigenvalues floored (or reset if non-finite)."""
        P = self.scale * _symmetric_from_upper(self.P)
        if not np.isfinite(P).all():
            self._reset_P()
            return
        w, V = np.linalg.eigh(P)
        top = max(float(w[-1]), self.p_prior * 1e-12, np.finfo(float).tiny)
        w = np.clip(w, top * self.n_hidden * 1e-14, None)
        P = (V * w) @ V.T
        self.P[...] = 0.5 * (P + P.T)
        self.scale = 1.0
        self.n_repairs += 1
        warnings.warn("OS-ELM: P lost positive definiteness; eigenvalues were floored",
                      RuntimeWarning, stacklevel=3)

    # -- state ------------------------------------------------------------------------------

    def full_P(self):
        """The current P (the paper's Y_k) as a full symmetric copy."""
        return self.scale * _symmetric_from_upper(self.P)

    _STATE = ("scale", "n_updates", "n_repairs", "p_prior", "trace_cap", "next_check")

    def get_state(self, beta=True):
        """P, beta (unless beta=False) and the scalars, as a plain tree of copies."""
        state = {"P": np.array(self.P, order="F"), **{k: getattr(self, k) for k in self._STATE}}
        if beta:
            state["beta"] = np.array(self.beta, order="F")
        return state

    def set_state(self, state):
        """Restore :meth:`get_state` output in place (continues bit-identically)."""
        self.P[...] = state["P"]
        if "beta" in state:
            self.beta[...] = np.asarray(state["beta"]).reshape(self.beta.shape)
        self.scale = float(state["scale"])
        self.n_updates = int(state["n_updates"])
        self.n_repairs = int(state["n_repairs"])
        self.p_prior = float(state["p_prior"])
        self.trace_cap = float(state["trace_cap"])
        self.next_check = int(state["next_check"])
        return self


class OSELMRegressor(_HiddenLayerMixin, _TagsMixin, _RegressorMixin, _BaseEstimator):
    """Online sequential ELM regressor (paper sec. 2.4, Steps 1-4, eq. 7-20).

    Parameters
    ----------
    n_hidden : int
        Number of hidden nodes L.
    activation : str
        Hidden mapping S of eq. 4 (see :data:`ACTIVATIONS`).
    alpha : float
        Ridge term.  ``init="ridge"`` needs ``alpha > 0`` (P0 = I/alpha);
        ``init="paper"`` allows ``alpha = 0`` (the paper's exact eq. 7).
    init : {"ridge", "paper"}
        ``"paper"``: Step 1 on the first batch, ``P0 = (H0'H0 + alpha I)^-1``,
        which needs N0 >= L.  ``"ridge"``: start from ``P0 = I/alpha, beta0 = 0``
        and absorb data with eq. 16/20, so any batch size (also none, see
        :meth:`initialize`) works.  Both give the ridge batch solution of eq. 6
        (same W, b, alpha) after any split of the data into batch and chunks.
    forgetting : float in (0, 1]
        Forgetting factor lambda: before absorbing a sample the old information
        is scaled by lambda (P by 1/lambda).  1 is the paper.  It is applied to
        the sequential phase only (the batch of ``fit`` is unweighted), and, like
        every parameter, read when the model is (re)initialised (fit,
        fit_with_weights, initialize, first partial_fit).
    weight_scale : float
        Input weights and biases ~ U(-weight_scale, weight_scale).
    max_trace : float or None
        Guard for ``forgetting < 1``: the inflation P/lambda is limited so that
        trace(P) never exceeds ``max_trace`` (default: the trace of the prior,
        L/alpha, or of P0 when alpha = 0).  Without it, P grows as lambda^-n in
        every direction the inputs stop exciting (a robot standing still) and
        overflows; with it the forgetting pauses once the unexcited directions
        are back at the prior uncertainty.  (The information form
        A = lambda A + hh' + (1-lambda) alpha I would keep the ridge exactly but
        costs an O(L^3) inverse per sample.)
    check_every : int
        Every ``check_every`` one-sample updates P is checked: non-finite P is
        reset to the prior (I/alpha), non-finite beta to 0, and a P whose
        Cholesky factorisation fails is repaired by flooring its eigenvalues.
        Each event increments ``n_repairs_``.  The hot path additionally refuses
        (and repairs) any update whose denominator 1 + h'Ph < 0.999.  0 disables
        the periodic check.
    random_state : None, int or numpy Generator
        Seed of the input weights (only consumed when the weights are drawn).

    Fitted attributes: ``W_``, ``b_``, ``beta_`` (L, m; live, Fortran-ordered),
    ``P_`` (property: full symmetric copy of the current P), ``n_features_in_``,
    ``n_outputs_``, ``n_updates_`` (one-sample updates so far), ``n_repairs_``.

    Fast path for reinforcement learning (no validation, no allocation beyond
    the returned values): :meth:`hidden`, :meth:`predict_one`,
    :meth:`predict_hidden`, :meth:`partial_fit_one`.  P is shared by all
    outputs; with ``output_index=j`` only column j of beta moves, so the other
    columns are no longer the batch solution for the samples seen -- this is the
    intended Q-learning behaviour (update only the taken action).  ``beta_`` and
    P are updated in place: copy ``beta_`` for a frozen target network, and do
    not rebind it (use :meth:`set_state`).

    Storage and symmetry: P is kept Fortran-ordered and only its upper triangle
    is read and written (BLAS ``dsymv`` for ``P h``, ``dsyr`` for the rank-1
    update of eq. 16), so it is symmetric by construction and each one-sample
    update costs one read pass and one half-matrix write pass over P.

    The estimator pickles exactly (work buffers are rebuilt on load), and
    :meth:`get_state`/:meth:`set_state` copy its full numeric state; no random
    numbers are consumed after the weights are drawn.
    """

    def __init__(self, n_hidden=64, activation="sigmoid", alpha=1e-3, init="ridge",
                 forgetting=1.0, weight_scale=1.0, max_trace=None, check_every=2000,
                 random_state=None):
        self.n_hidden = n_hidden
        self.activation = activation
        self.alpha = alpha
        self.init = init
        self.forgetting = forgetting
        self.weight_scale = weight_scale
        self.max_trace = max_trace
        self.check_every = check_every
        self.random_state = random_state

    # -- parameter checks and set-up ------------------------------------------------

    def _check_params(self):
        _check_common_params(self)
        if self.init not in ("ridge", "paper"):
            raise ValueError(f"init must be 'ridge' or 'paper', got {self.init!r}")
        if self.init == "ridge" and not self.alpha > 0:
            raise ValueError("init='ridge' needs alpha > 0 (P0 = I/alpha)")
        lam = self.forgetting
        if not (isinstance(lam, numbers.Real) and 0.0 < lam <= 1.0):
            raise ValueError(f"forgetting must be in (0, 1], got {lam!r}")
        if self.max_trace is not None and not (
            isinstance(self.max_trace, numbers.Real) and self.max_trace > 0
        ):
            raise ValueError(f"max_trace must be None or > 0, got {self.max_trace!r}")
        if not (isinstance(self.check_every, numbers.Integral) and self.check_every >= 0):
            raise ValueError(f"check_every must be an integer >= 0, got {self.check_every!r}")

    def _draw_weights(self, n_features, W, b):
        if W is None and b is None:
            rng = _make_rng(self.random_state)
            return init_hidden_weights(n_features, self.n_hidden, rng, self.weight_scale)
        if W is None or b is None:
            raise ValueError("pass both W and b, or neither")
        return _check_weights(W, b, n_features, self.n_hidden)

    def _new_core(self, W, b, n_outputs, y_ndim):
        """A fresh OS-ELM core for weights (W, b): the parameters are read here."""
        self.W_ = W
        self.b_ = b
        self._core = OSELMCore(self.n_hidden, n_outputs, self.alpha, self.forgetting,
                               self.max_trace, self.check_every)
        self._P = self._core.P  # the same arrays, updated in place
        self.beta_ = self._core.beta
        self.n_features_in_ = W.shape[0]
        self.n_outputs_ = int(n_outputs)
        self._y_ndim = y_ndim
        self._make_buffers()
        return self._core

    def _make_buffers(self):
        self._hbuf = np.empty(self.n_hidden)
        self._act_one = _ACTIVATIONS_ONE[self.activation]

    _BUFFERS = ("_hbuf", "_act_one", "_P", "beta_")

    @property
    def n_updates_(self):
        """One-sample updates since the model was (re)initialised."""
        return self._core.n_updates

    @property
    def n_repairs_(self):
        """Guard events (resets and repairs) since the model was (re)initialised."""
        return self._core.n_repairs

    def __getstate__(self):
        state = super().__getstate__() if hasattr(super(), "__getstate__") else None
        state = dict(self.__dict__ if state is None else state)
        for k in self._BUFFERS:
            state.pop(k, None)
        return state

    def __setstate__(self, state):
        if hasattr(super(), "__setstate__"):
            super().__setstate__(state)
        else:  # pragma: no cover
            self.__dict__.update(state)
        if "_core" in self.__dict__:
            self._P = self._core.P
            self.beta_ = self._core.beta
            self._make_buffers()

    # -- initialisation phase (Step 1) -------------------------------------------------

    def initialize(self, n_features, n_outputs=1, W=None, b=None):
        """Start the sequential phase with no data: ``P0 = I/alpha``, ``beta0 = 0``.

        Only for ``init="ridge"``.  ``W``/``b`` default to random weights drawn
        from ``random_state``.  With ``n_outputs=1`` predictions are 1-D.
        """
        self._check_params()
        if self.init != "ridge":
            raise ValueError(
                "init='paper' needs an initial batch (Step 1, N0 >= n_hidden): call fit"
            )
        W, b = self._draw_weights(int(n_features), W, b)
        self._new_core(W, b, int(n_outputs), 1 if n_outputs == 1 else 2).reset()
        return self

    def fit(self, X, y):
        """Initialisation phase (Step 1, eq. 7) on the whole of ``(X, y)``; resets.

        Returns the ridge batch solution ``P = (H'H + alpha I)^-1``,
        ``beta = P H'T`` -- for ``init="ridge"`` this is the closed form of
        absorbing the batch from ``P0 = I/alpha`` (Woodbury), for ``init="paper"``
        it is eq. 7/12 (which needs N0 >= L).
        """
        return self.fit_with_weights(X, y, None, None)

    def fit_with_weights(self, X, y, W=None, b=None):
        """:meth:`fit` with given input weights ``W`` (n_features, L) and biases ``b``."""
        self._check_params()
        X = _check_X(self, X, reset=True)
        y = _check_y(self, y, X.shape[0])
        self._init_from_batch(X, y, W, b)
        return self

    def _init_from_batch(self, X, y, W, b):
        if self.init == "paper" and X.shape[0] < self.n_hidden:
            raise ValueError(
                f"init='paper' needs an initial batch of N0 >= n_hidden={self.n_hidden} "
                f"samples (Step 1), got {X.shape[0]}; use init='ridge' for smaller batches"
            )
        W, b = self._draw_weights(X.shape[1], W, b)
        T = y.reshape(len(y), -1)
        H0 = hidden_layer(X, W, b, self.activation)
        self._new_core(W, b, T.shape[1], y.ndim).initialize(H0, T)

    # -- sequential phase (Steps 2-3) ---------------------------------------------------

    def partial_fit(self, X, y):
        """Sequential phase (Steps 2-3, eq. 16 and 20) for one sample or a chunk.

        On an unfitted estimator: ``init="ridge"`` starts from ``P0 = I/alpha``
        (random W, b) and absorbs the chunk; ``init="paper"`` uses the chunk as
        the initial batch (Step 1).  One-row chunks use the in-place one-sample
        kernel, larger ones the Cholesky chunk update in blocks of at most L rows.
        """
        fitted = hasattr(self, "beta_")
        if not fitted:
            self._check_params()
        X = _check_X(self, X, reset=not fitted)
        y = _check_y(self, y, X.shape[0])
        if not fitted:
            if self.init == "paper":
                self._init_from_batch(X, y, None, None)
                return self
            W, b = self._draw_weights(X.shape[1], None, None)
            m = 1 if y.ndim == 1 else y.shape[1]
            self._new_core(W, b, m, y.ndim).reset()
        T = y.reshape(len(y), -1)
        if T.shape[1] != self.n_outputs_:
            raise ValueError(
                f"y has {T.shape[1]} outputs, but {type(self).__name__} is expecting "
                f"{self.n_outputs_} outputs."
            )
        if X.shape[0] == 1:
            t = T[0] if self.n_outputs_ > 1 else float(T[0, 0])
            self.partial_fit_one(X[0], t, None if self.n_outputs_ > 1 else 0)
            return self
        H = hidden_layer(X, self.W_, self.b_, self.activation)
        step = max(self.n_hidden, 1)
        for i in range(0, len(H), step):
            self._core.update_chunk(H[i:i + step], T[i:i + step])
        return self

    # -- fast one-sample path -----------------------------------------------------------

    def hidden(self, x, out=None):
        """Hidden vector ``h = S(x W + b)`` (eq. 4) of one 1-D sample; no validation.

        Returns a new array unless ``out`` (float64, shape (L,)) is given.
        """
        if out is None:
            out = np.empty(self.n_hidden)
        return hidden_vector(x, self.W_, self.b_, self._act_one, out)

    def predict_hidden(self, h):
        """Outputs ``h' beta`` (eq. 5 for one row) for a hidden vector; shape (m,)."""
        return _dot(h, self.beta_)

    def predict_one(self, x):
        """Outputs for one 1-D sample ``x``: a new (m,) array; no validation."""
        h = hidden_vector(x, self.W_, self.b_, self._act_one, self._hbuf)
        return _dot(h, self.beta_)

    def partial_fit_one(self, x, target, output_index=None, is_hidden=False):
        """One sequential step (Steps 2-3, eq. 16 and 20) with no validation.

        ``x`` is one 1-D float64 sample, or its hidden vector h when
        ``is_hidden=True`` (e.g. reused from :meth:`hidden`).  With
        ``output_index=j`` only output j moves towards the scalar ``target``
        (Q-learning: the taken action); otherwise ``target`` has shape (m,)
        (or is a scalar when m = 1).  P is updated in place (BLAS ``dsyr`` on its
        upper triangle).  Returns the prior error ``target - prediction``.
        """
        h = x if is_hidden else hidden_vector(x, self.W_, self.b_, self._act_one, self._hbuf)
        return self._core.update_one(h, target, output_index)

    # -- prediction and state ------------------------------------------------------------

    @property
    def P_(self):
        """Current inverse Gram matrix P (the paper's Y_k), as a full symmetric copy."""
        _require_fitted(self)
        return self._core.full_P()

    _STATE_KEYS = ("W_", "b_", "n_features_in_", "n_outputs_", "_y_ndim")

    def get_state(self):
        """Exact copy of the fitted numeric state (a dict of arrays and scalars)."""
        _require_fitted(self)
        state = {"params": self.get_params()}
        for k in self._STATE_KEYS:
            v = getattr(self, k)
            state[k] = v.copy(order="K") if isinstance(v, np.ndarray) else v
        core = self._core.get_state()
        state["_P"] = core.pop("P")
        state["beta_"] = core.pop("beta")
        state["core"] = core
        return state

    def set_state(self, state):
        """Restore a state from :meth:`get_state` (continues bit-identically)."""
        self.set_params(**state["params"])
        W = np.ascontiguousarray(state["W_"], dtype=np.float64)
        b = np.ascontiguousarray(state["b_"], dtype=np.float64)
        core = self._new_core(W, b, int(state["n_outputs_"]), state["_y_ndim"])
        core.set_state({"P": state["_P"], "beta": state["beta_"], **state["core"]})
        return self
