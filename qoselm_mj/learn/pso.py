"""Global-best particle swarm optimisation (paper sec. 2.2, eq. 2-3, Steps 1-6).

One iteration u of :class:`ParticleSwarm`:

* Step 2  evaluate the fitness F(X_j) of every particle (one vectorised call);
* Step 3  :func:`update_personal_best` -- keep p_best as COPIES of positions;
* Step 4  :func:`update_global_best`   -- g_best is a copy as well;
* Step 6  stop when the best cost reaches ``target_cost`` or u reaches U_max;
* Step 5  :func:`pso_velocity` (eq. 2, with the inertia of :func:`pso_inertia`
  and the clamp of :func:`clamp_velocity`), :func:`pso_position` (eq. 3), and
  :func:`apply_bounds` (reflection or clipping at the box walls).

The objective follows the pyswarms convention: it takes an (n_particles, dims)
array and returns (n_particles,) costs (lower is better).  :func:`per_particle`
wraps a function of one position.  Runs are deterministic for a given seed, and
:meth:`ParticleSwarm.ask`/:meth:`ParticleSwarm.tell`/:meth:`ParticleSwarm.step`
with :meth:`ParticleSwarm.get_state`/:meth:`ParticleSwarm.set_state` let a
caller run a few iterations at a time and checkpoint the swarm exactly.
"""

from __future__ import annotations

import copy
import numbers
from dataclasses import dataclass

import numpy as np

__all__ = [
    "PSOResult",
    "ParticleSwarm",
    "apply_bounds",
    "best_index",
    "better",
    "clamp_velocity",
    "per_particle",
    "pso_inertia",
    "pso_position",
    "pso_velocity",
    "update_global_best",
    "update_personal_best",
]


# ---------------------------------------------------------------------------
# The equations
# ---------------------------------------------------------------------------


def pso_inertia(u, u_max, w_start=0.9, w_end=0.4):
    """Inertia factor w of eq. 2 at iteration u (0-based) of U_max.

    Decreases linearly from ``w_start`` (u = 0) to ``w_end`` (u = U_max - 1);
    ``w_start == w_end`` gives a constant inertia.
    """
    if u_max <= 1:
        return float(w_start)
    frac = min(max(u / (u_max - 1), 0.0), 1.0)
    return float(w_start + (w_end - w_start) * frac)


def pso_velocity(V, X, pbest, gbest, w, c1, c2, R1, R2):
    """Eq. 2: ``V <- w V + c1 R1 (P_i - X) + c2 R2 (P_g - X)`` (new array).

    ``V, X, pbest, R1, R2`` are (n_particles, D); ``gbest`` is (D,) and
    broadcasts.  R1 and R2 are U(0, 1) per particle and per dimension.
    """
    return w * V + c1 * R1 * (pbest - X) + c2 * R2 * (gbest - X)


def clamp_velocity(V, v_max):
    """Velocity limit ``|V_id| <= v_max_d`` (in place); ``v_max`` is (D,)."""
    np.clip(V, -v_max, v_max, out=V)
    return V


def pso_position(X, V):
    """Eq. 3: ``X <- X + V`` (new array)."""
    return X + V


def apply_bounds(X, V, lo, hi, mode="reflect"):
    """Keep positions in [lo, hi] (in place on X and V).

    ``"reflect"``: a coordinate past a wall is mirrored back inside
    (x -> 2 lo - x or 2 hi - x) and its velocity component reversed.
    ``"clip"``: the coordinate is set to the wall and its velocity component
    zeroed.  A final clip guards against overshoots larger than the box.
    """
    below = X < lo
    above = X > hi
    if mode == "reflect":
        np.copyto(X, 2.0 * lo - X, where=below)
        np.copyto(X, 2.0 * hi - X, where=above)
        np.negative(V, out=V, where=below | above)
    elif mode == "clip":
        V[below | above] = 0.0
    else:
        raise ValueError(f"boundary must be 'reflect' or 'clip', got {mode!r}")
    np.clip(X, lo, hi, out=X)
    return X, V


def better(cost, than, rtol=0.0):
    """``cost`` beats ``than`` by more than the relative tolerance: ``cost < than - rtol
    |than|`` (elementwise).  With rtol above the costs' rounding, a decision does not depend
    on their last bits (BLAS kernel, SIMD path): differences within it count as ties, and a
    tie keeps what is there."""
    than = np.asarray(than, dtype=np.float64)
    if rtol == 0.0:
        return cost < than
    with np.errstate(invalid="ignore"):  # inf - inf: nothing beats an inf by a margin
        return cost < np.where(np.isfinite(than), than - rtol * np.abs(than), than)


def best_index(costs, rtol=0.0):
    """Index of the lowest cost; among costs within ``rtol`` of it the lowest index wins."""
    costs = np.asarray(costs, dtype=np.float64)
    j = int(np.argmin(costs))
    if rtol == 0.0 or not np.isfinite(costs[j]):
        return j
    return int(np.flatnonzero(~better(costs[j], costs, rtol))[0])


def update_personal_best(X, costs, pbest, pbest_costs, rtol=0.0):
    """Step 3: where ``costs`` beat ``pbest_costs`` (:func:`better`) copy X into ``pbest``
    (in place).

    Fancy-index assignment copies values, so ``pbest`` never aliases ``X``.
    Returns the boolean mask of improved particles.
    """
    improved = better(costs, pbest_costs, rtol)
    pbest[improved] = X[improved]
    pbest_costs[improved] = costs[improved]
    return improved


def update_global_best(pbest, pbest_costs, gbest, gbest_cost, rtol=0.0):
    """Step 4: the best personal best (:func:`best_index`) replaces g_best if it is better
    (:func:`better`).

    Returns ``(gbest, gbest_cost)``; a new g_best is a copy, never a view.
    """
    j = best_index(pbest_costs, rtol)
    if better(pbest_costs[j], gbest_cost, rtol):
        return pbest[j].copy(), float(pbest_costs[j])
    return gbest, gbest_cost


def per_particle(f):
    """Wrap ``f(position) -> float`` into the swarm convention (one loop per call)."""

    def objective(X):
        return np.fromiter((f(x) for x in X), dtype=np.float64, count=len(X))

    objective.__wrapped__ = f
    return objective


# ---------------------------------------------------------------------------
# The optimiser
# ---------------------------------------------------------------------------


@dataclass
class PSOResult:
    """Outcome of :meth:`ParticleSwarm.minimize`."""

    best_position: np.ndarray
    best_cost: float
    n_iter: int
    history: np.ndarray  # best cost after each iteration, length n_iter
    n_evaluations: int
    reached_target: bool
    message: str = ""


class ParticleSwarm:
    """Global-best PSO (paper sec. 2.2).

    Parameters
    ----------
    n_particles : int
        Swarm size m.
    c1, c2 : float
        Acceleration constants of eq. 2 (the paper takes 2 and 2).
    inertia : float or (w_start, w_end)
        Constant inertia w, or a linear decrease from w_start to w_end over
        U_max iterations (default 0.9 -> 0.4).
    v_max_fraction : float in (0, 1]
        Velocity clamp ``v_max = v_max_fraction * (hi - lo)`` per dimension.
    bounds : (lo, hi)
        Scalars or arrays of length dims; the search box.
    boundary : {"reflect", "clip"}
        Wall handling (see :func:`apply_bounds`).
    max_iter : int
        U_max, the maximum number of iterations (fitness evaluations of the swarm).
    target_cost : float or None
        Step 6 "specified accuracy": stop once the best cost is <= target_cost.
    random_state : None, int or numpy Generator
        Seed; the same seed gives identical runs.
    rtol : float
        Relative tolerance of every comparison of costs (personal and global bests): a
        cost must beat another by more than ``rtol`` of it, and among costs within
        ``rtol`` of the best the lowest particle index wins.  0 (default): plain ``<`` and
        argmin.  Above the costs' rounding error (PSO-ELM: 1e-9 on float64 fitness) the
        swarm's path does not depend on the last bits of the objective.

    Incremental use: ``reset(dims)`` (Step 1), then repeatedly ``X = ask()``,
    ``tell(objective(X))`` (or ``step(objective)``) until ``done``;
    ``get_state()``/``set_state()`` checkpoint everything including the RNG.
    """

    def __init__(self, n_particles=30, c1=2.0, c2=2.0, inertia=(0.9, 0.4), v_max_fraction=0.2,
                 bounds=(-1.0, 1.0), boundary="reflect", max_iter=100, target_cost=None,
                 random_state=None, rtol=0.0):
        self.n_particles = n_particles
        self.c1 = c1
        self.c2 = c2
        self.inertia = inertia
        self.v_max_fraction = v_max_fraction
        self.bounds = bounds
        self.boundary = boundary
        self.max_iter = max_iter
        self.target_cost = target_cost
        self.random_state = random_state
        self.rtol = rtol
        self._state = None
        self._rng = None

    # -- checks ------------------------------------------------------------------------

    def _check_params(self, dims):
        if not (isinstance(self.n_particles, numbers.Integral) and self.n_particles >= 1):
            raise ValueError(f"n_particles must be a positive integer, got {self.n_particles!r}")
        if not (isinstance(dims, numbers.Integral) and dims >= 1):
            raise ValueError(f"dims must be a positive integer, got {dims!r}")
        if not (isinstance(self.max_iter, numbers.Integral) and self.max_iter >= 1):
            raise ValueError(f"max_iter must be a positive integer, got {self.max_iter!r}")
        if self.c1 < 0 or self.c2 < 0:
            raise ValueError("c1 and c2 must be non-negative")
        if not (isinstance(self.rtol, numbers.Real) and 0.0 <= self.rtol < 1.0):
            raise ValueError(f"rtol must be in [0, 1), got {self.rtol!r}")
        if not 0.0 < self.v_max_fraction <= 1.0:
            raise ValueError(f"v_max_fraction must be in (0, 1], got {self.v_max_fraction!r}")
        if self.boundary not in ("reflect", "clip"):
            raise ValueError(f"boundary must be 'reflect' or 'clip', got {self.boundary!r}")
        w = self.inertia
        if isinstance(w, numbers.Real):
            w = (float(w), float(w))
        elif len(w) != 2:
            raise ValueError(f"inertia must be a float or (w_start, w_end), got {w!r}")
        lo, hi = self.bounds
        lo = np.broadcast_to(np.asarray(lo, dtype=np.float64), (dims,)).copy()
        hi = np.broadcast_to(np.asarray(hi, dtype=np.float64), (dims,)).copy()
        if not (np.isfinite(lo).all() and np.isfinite(hi).all() and (hi > lo).all()):
            raise ValueError("bounds must be finite with hi > lo in every dimension")
        return (float(w[0]), float(w[1])), lo, hi

    def _evaluate(self, objective, X):
        costs = objective(X)
        costs = np.asarray(costs, dtype=np.float64)
        if costs.shape != (len(X),):
            raise ValueError(
                f"objective must map an (n_particles, dims) = {X.shape} array to an "
                f"(n_particles,) = ({len(X)},) array of costs, got shape {costs.shape}. "
                "Did you pass a per-particle function f(x) -> float? Wrap it with "
                "qoselm_mj.learn.pso.per_particle(f)."
            )
        return np.where(np.isnan(costs), np.inf, costs)  # NaN never becomes a best

    # -- Step 1 --------------------------------------------------------------------------

    def reset(self, dims, init_positions=None):
        """Step 1: random positions in the box (or ``init_positions``), random velocities.

        ``init_positions`` (k, dims) with k <= n_particles warm-starts the first k
        particles (clipped into the box); the others are drawn uniformly.
        Velocities are U(-v_max, v_max).  Re-seeds from ``random_state``.
        """
        (w0, w1), lo, hi = self._check_params(dims)
        rs = self.random_state
        self._rng = rs if isinstance(rs, np.random.Generator) else np.random.default_rng(rs)
        rng = self._rng
        n = int(self.n_particles)
        X = lo + (hi - lo) * rng.random((n, dims))
        if init_positions is not None:
            init = np.atleast_2d(np.asarray(init_positions, dtype=np.float64))
            if init.shape[1] != dims or init.shape[0] > n:
                raise ValueError(
                    f"init_positions must have shape (k <= {n}, {dims}), got {init.shape}"
                )
            X[: len(init)] = np.clip(init, lo, hi)
        v_max = self.v_max_fraction * (hi - lo)
        V = v_max * (2.0 * rng.random((n, dims)) - 1.0)
        self._state = {
            "dims": int(dims),
            "lo": lo,
            "hi": hi,
            "v_max": v_max,
            "w": (w0, w1),
            "X": X,
            "V": V,
            "pbest": X.copy(),
            "pbest_costs": np.full(n, np.inf),
            "gbest": X[0].copy(),
            "gbest_cost": np.inf,
            "iteration": 0,
            "n_evaluations": 0,
            "history": [],
        }
        return self

    # -- Steps 2-6, incrementally ----------------------------------------------------------

    def _require_state(self):
        if self._state is None:
            raise RuntimeError("call reset(dims) (or minimize) first")
        return self._state

    @property
    def done(self):
        """True once U_max iterations ran or the target cost was reached (Step 6)."""
        st = self._require_state()
        return st["iteration"] >= self.max_iter or self._reached_target(st)

    def _reached_target(self, st):
        return self.target_cost is not None and st["gbest_cost"] <= self.target_cost

    def ask(self):
        """Positions to evaluate next, a copy of shape (n_particles, dims)."""
        return self._require_state()["X"].copy()

    def tell(self, costs):
        """Costs of the positions from :meth:`ask`: Steps 3, 4, 6 then 5.

        Updates personal and global bests, records the history, and (unless the
        run is done) moves the swarm with eq. 2-3.  Returns the best cost.
        """
        st = self._require_state()
        X = st["X"]
        costs = np.asarray(costs, dtype=np.float64)
        if costs.shape != (len(X),):
            raise ValueError(f"tell expects {len(X)} costs, got shape {costs.shape}")
        costs = np.where(np.isnan(costs), np.inf, costs)
        rtol = float(getattr(self, "rtol", 0.0))  # states saved before rtol existed
        update_personal_best(X, costs, st["pbest"], st["pbest_costs"], rtol)  # Step 3
        st["gbest"], st["gbest_cost"] = update_global_best(  # Step 4
            st["pbest"], st["pbest_costs"], st["gbest"], st["gbest_cost"], rtol
        )
        st["history"].append(st["gbest_cost"])
        st["n_evaluations"] += len(X)
        u = st["iteration"]
        st["iteration"] = u + 1
        if not self.done:  # Step 6, else Step 5
            self._move(u)
        return st["gbest_cost"]

    def _move(self, u):
        """Step 5: eq. 2 (velocity, clamped) and eq. 3 (position), then the walls."""
        st = self._state
        rng = self._rng
        n, d = st["X"].shape
        R1 = rng.random((n, d))
        R2 = rng.random((n, d))
        # moves follow iterations u = 0 .. U_max-2: w goes w_start -> w_end over them
        w = pso_inertia(u, self.max_iter - 1, *st["w"])
        V = pso_velocity(st["V"], st["X"], st["pbest"], st["gbest"], w, self.c1, self.c2, R1, R2)
        clamp_velocity(V, st["v_max"])
        X = pso_position(st["X"], V)
        apply_bounds(X, V, st["lo"], st["hi"], self.boundary)
        st["X"], st["V"] = X, V

    def step(self, objective):
        """One iteration: ``tell(objective(ask()))`` with the shape check; returns best cost."""
        st = self._require_state()
        if self.done:
            return st["gbest_cost"]
        return self.tell(self._evaluate(objective, st["X"]))

    # -- whole runs ------------------------------------------------------------------------

    def minimize(self, objective, dims, init_positions=None, callback=None):
        """Run Steps 1-6 from scratch; returns a :class:`PSOResult`.

        ``objective(X)`` maps (n_particles, dims) to (n_particles,) costs.
        ``callback(swarm)`` is called after each iteration; returning True stops.
        The loop runs at most ``max_iter`` times even if a broken ``tell`` never counted an
        iteration (the mutation test's looping mutants then fail in seconds).
        """
        self.reset(dims, init_positions)
        for _ in range(self.max_iter):  # U_max iterations at most, whatever `done` says
            if self.done:
                break
            self.step(objective)
            if callback is not None and callback(self):
                break
        return self.result()

    def result(self):
        """The current best as a :class:`PSOResult` (arrays are copies)."""
        st = self._require_state()
        reached = self._reached_target(st)
        if reached:
            msg = f"target cost {self.target_cost} reached"
        elif st["iteration"] >= self.max_iter:
            msg = f"maximum number of iterations U_max={self.max_iter} reached"
        else:
            msg = "stopped early"
        return PSOResult(
            best_position=st["gbest"].copy(),
            best_cost=float(st["gbest_cost"]),
            n_iter=int(st["iteration"]),
            history=np.array(st["history"], dtype=np.float64),
            n_evaluations=int(st["n_evaluations"]),
            reached_target=bool(reached),
            message=msg,
        )

    # -- state ------------------------------------------------------------------------------

    @property
    def positions(self):
        return self._require_state()["X"].copy()

    @property
    def velocities(self):
        return self._require_state()["V"].copy()

    @property
    def pbest_positions(self):
        return self._require_state()["pbest"].copy()

    @property
    def pbest_costs(self):
        return self._require_state()["pbest_costs"].copy()

    @property
    def gbest_position(self):
        return self._require_state()["gbest"].copy()

    @property
    def gbest_cost(self):
        return float(self._require_state()["gbest_cost"])

    @property
    def iteration(self):
        return int(self._require_state()["iteration"])

    def get_state(self):
        """Deep copy of the swarm (positions, velocities, bests, history, RNG state)."""
        st = copy.deepcopy(self._require_state())
        st["rng_state"] = copy.deepcopy(self._rng.bit_generator.state)
        st["params"] = {
            k: copy.deepcopy(getattr(self, k))
            for k in ("n_particles", "c1", "c2", "inertia", "v_max_fraction", "bounds",
                      "boundary", "max_iter", "target_cost", "rtol")
        }
        return st

    def set_state(self, state):
        """Restore :meth:`get_state` output; the run continues bit-identically."""
        state = copy.deepcopy(state)
        for k, v in state.pop("params").items():
            setattr(self, k, v)
        rng_state = state.pop("rng_state")
        from ..statefile import check_generator_state

        check_generator_state(rng_state, "swarm.rng_state")  # before numpy reads it
        bg = getattr(np.random, rng_state["bit_generator"])()
        bg.state = rng_state
        self._rng = np.random.Generator(bg)
        self._state = state
        return self
