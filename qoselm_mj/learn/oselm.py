"""OS-ELM (paper sec. 2.4): the initial phase, the sequential updates and `OSELMCore`.

Notation as in :mod:`qoselm_mj.learn.elm`: ``P`` is the inverse Gram matrix (the paper's
``Y_k``), ``T`` the targets (the paper's ``P``), ``beta`` the output weights (theta).
One small function per equation:

* :func:`oselm_initial_state`  -- Step 1, eq. 7 and 12
* :func:`oselm_prior_state`    -- the ridge start P0 = I/alpha
* :func:`oselm_update_chunk`   -- Step 3, eq. 16 and 20 (chunk)
* :func:`oselm_update_one`     -- Step 3, eq. 16 and 20 (one sample)

:class:`OSELMCore` holds one output's (P, beta) with its guards (forgetting, trace cap,
repair); the agents and the scikit-learn estimators run on it.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.linalg
from scipy.linalg import blas as _blas
from scipy.linalg import lapack as _lapack

from .elm import NumericalBreakdown

__all__ = [
    "oselm_prior_state",
    "oselm_initial_state",
    "oselm_update_chunk",
    "oselm_update_one",
    "gram_factor",
    "oselm_initial_weights",
    "OSELMCore",
]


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


class OSELMCore:
    """The sequential phase of OS-ELM (sec. 2.4) on hidden vectors, with its guards.

    The one implementation of every OS-ELM step; the estimator
    :class:`qoselm_mj.learn.estimators.OSELMRegressor` and the Q-learning agents
    (:mod:`qoselm_mj.learn.agents.q_oselm`) both run on it:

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

    def set_alpha(self, alpha):
        """A new ridge strength (another configuration's, e.g. after [train] init_from).
        Where the prior is the ridge start I/alpha, it follows (and with it the default
        trace cap); a prior taken from the initial batch (the paper's start) stays."""
        alpha = float(alpha)
        if self.alpha > 0 and alpha > 0 and self.p_prior == 1.0 / self.alpha:
            self._set_prior_scale(1.0 / alpha)
        self.alpha = alpha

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
