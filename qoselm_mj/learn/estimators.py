"""The scikit-learn face of the ELMs: ELMRegressor (paper sec. 2.3) and OSELMRegressor (sec. 2.4).

Both only orchestrate the equation kernels of :mod:`qoselm_mj.learn.elm` (each cites its
equation); OSELMRegressor runs its sequential phase on :class:`~qoselm_mj.learn.oselm.OSELMCore`,
the one implementation of every OS-ELM step (forgetting, trace cap, checks and repair) that
the agents use too.  What is here is the estimator API: parameter and input validation
(written once, shared by both estimators, with scikit-learn's messages), ``fit`` /
``partial_fit`` / ``predict``, pickling and exact ``get_state`` / ``set_state``.

scikit-learn is optional: when it is importable the estimators derive from its
``BaseEstimator``/``RegressorMixin`` (and pass ``check_estimator``); otherwise a
small stand-in base class provides ``get_params``/``set_params``/``score``.
All arithmetic is float64.
"""

from __future__ import annotations

import inspect
import math
import numbers

import numpy as np
import scipy.sparse

from .elm import (
    activation_function,
    hidden_layer,
    hidden_vector,
    init_hidden_weights,
    one_sample_activation,
    output_weights_ridge,
)
from .oselm import OSELMCore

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


__all__ = ["HAVE_SKLEARN", "ELMRegressor", "NotFittedError", "OSELMRegressor"]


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
        self.beta_ = self._core.beta  # the core's array, updated in place
        self.n_features_in_ = W.shape[0]
        self.n_outputs_ = int(n_outputs)
        self._y_ndim = y_ndim
        self._make_buffers()
        return self._core

    def _make_buffers(self):
        self._hbuf = np.empty(self.n_hidden)
        self._act_one = one_sample_activation(self.activation)

    _BUFFERS = ("_hbuf", "_act_one", "beta_")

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
        return np.dot(h, self.beta_)

    def predict_one(self, x):
        """Outputs for one 1-D sample ``x``: a new (m,) array; no validation."""
        h = hidden_vector(x, self.W_, self.b_, self._act_one, self._hbuf)
        return np.dot(h, self.beta_)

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
