"""PSO-ELM (paper sec. 2.6, Fig. 5, and sec. 3): an ELM whose input weights and hidden biases
are chosen by particle swarm optimisation, as the Q-learning network.

Two readings of the paper, both here:

* ``pso-elm`` (default): sec. 3 says the PSO-ELM controller "replaced the learning framework
  of Q-OSELM with PSO-ELM".  The learner is Q-OSELM's (online OS-ELM updates of the taken
  action every control step, the stored transitions, the end-of-episode refit, the target
  network), and the swarm chooses its hidden layer: after a training episode a particle
  codes (W, b) (Step 3), its fitness is the RMSE of "the output matrix of the training
  samples" -- the ridge ELM (eq. 6) fitted to the stored transitions' eq. 1 targets, one
  output per action on that action's samples -- and the best particle's network (Step 7:
  W, b and, by the refit, beta) becomes the agent's.  A new hidden layer makes P and beta
  meaningless, so both are re-initialised from the stored transitions (eq. 7), which the
  refit does anyway.  The swarm is warm-started from the current network (particle 0) and
  the previous search's personal bests.  The swarm's best replaces the current layer only
  when it fits the samples at least `swarm_tol` (relative RMSE) better; `swarm_every` and
  `swarm_patience` (stop after that many searches in a row that changed nothing) say when
  it searches, and `swarm_samples` (beyond the paper) on how many of the stored
  transitions its fitness is measured.
* ``pso-elm-batch``: a batch ELM refitted after each episode, no online updates; the fitness
  is the RMSE on a held-out 30 % of the transitions; `pso_rounds` searches per episode, then
  `fit_rounds` rounds of fitted Q iteration with the chosen hidden layer.  This was the
  project's first reading; it learns more slowly (see README, Interpretation).
"""

from __future__ import annotations

import numpy as np

from ..elm import (
    activation_function,
    hidden_layer,
    make_pso_elm_objective,
    output_weights_per_output,
    pack_weights,
    unpack_weights,
)
from ..pso import ParticleSwarm, better

# Relative tolerance of every comparison of fitness values (the swarm's personal and global
# bests, adopting its best): far above the float64 fitness's rounding (about 1e-14), so
# which particle wins does not depend on the BLAS kernel or SIMD path of the machine.
FITNESS_RTOL = 1e-9
from .base import Agent, check_rows, next_q, r_squared, td_error
from .features import feature_map
from .memory import TransitionStore
from .q_oselm import QOSELMAgent


def swarm_search(cfg: dict, rng, objective, W, b, previous=None):
    """Steps 1-6 of sec. 2.6 for the hidden layer (W, b): eq. 2-3 over `pso_iterations`.

    Particle 0 is the current (W, b); the next ones are `previous` positions (the personal
    bests of the last search), the rest are drawn in [-weight_bound, weight_bound].
    Returns (W, b, best cost, personal best positions).
    """
    d, L = W.shape
    n = int(cfg["n_particles"])
    bound = float(cfg["weight_bound"])
    swarm = ParticleSwarm(n_particles=n, c1=cfg["c1"], c2=cfg["c2"],
                          inertia=(cfg["inertia_start"], cfg["inertia_end"]),
                          bounds=(-bound, bound), max_iter=int(cfg["pso_iterations"]),
                          random_state=rng, rtol=FITNESS_RTOL)
    init = [pack_weights(W, b)]
    if previous is not None:
        init += list(previous[: n - 1])
    res = swarm.minimize(objective, d * L + L, init_positions=np.array(init))
    W2, b2 = unpack_weights(res.best_position, d, L)
    return W2.copy(), b2.copy(), float(res.best_cost), swarm.pbest_positions


def fitness_rows(n: int, limit: int):
    """The rows of an n-transition store that the swarm's fitness reads: all of them
    (None) when `limit` is 0 or at least n -- Step 3 of sec. 2.6, "the output matrix of
    the training samples" --, else `limit` rows evenly spaced over the store, floor(i n /
    limit) for i < limit (beyond the paper, `agent.swarm_samples`: a search costs about
    limit / n of one on every row).  No random draw: the agent's random stream is that of
    the run without the option, and the same store gives the same rows."""
    if limit <= 0 or n <= limit:
        return None
    return (np.arange(limit, dtype=np.int64) * n) // limit


class PSOELMAgent(QOSELMAgent):
    """Q-OSELM's learner with a swarm-chosen hidden layer (sec. 3 with sec. 2.6)."""

    algo = "pso-elm"

    def __init__(self, cfg: dict, beam_angles, cutoff: float, seed: int, features=None,
                 actions=None):
        super().__init__(cfg, beam_angles, cutoff, seed, features, actions)
        self.d = self.features.n_features
        self.swarm_positions = None  # personal bests carried to the next search
        self.searches = 0
        self.stalls = 0  # consecutive searches that improved the fitness by < swarm_tol
        self.last_search = {}

    def fitness(self, targets, rows=None):
        """Step 3 as the swarm's objective, positions -> costs: the training-sample RMSE of
        each particle's ridge ELM on the stored transitions and their `targets` (`rows`: on
        those rows of the store only, `fitness_rows`; taken once, for every iteration)."""
        mem = self.memory
        n = mem.n
        X, A = mem.X[:n], mem.A[:n]
        if rows is not None:
            X, A, targets = X[rows], A[rows], targets[rows]
        return make_pso_elm_objective(X, targets, None, None, self.n_hidden, self.activation,
                                      self.outputs[0].alpha, outputs_train=A,
                                      n_outputs=self.n_actions)

    def _search_due(self) -> bool:
        c = self.cfg
        if not len(self.memory) or self._init_buffer is not None:
            return False
        if self.episode % int(c["swarm_every"]):
            return False
        return not (int(c["swarm_patience"]) and self.stalls >= int(c["swarm_patience"]))

    def search(self) -> dict:
        """One swarm search for the hidden layer on the stored transitions (Steps 1-7)."""
        mem = self.memory
        n = mem.n
        y = self.stored_targets(self.hidden(mem.X[:n]), self.hidden(mem.X2[:n]))
        objective = self.fitness(y, fitness_rows(n, int(self.cfg["swarm_samples"])))
        before = float(objective(pack_weights(self.W, self.b)[None])[0])
        W, b, best, self.swarm_positions = swarm_search(self.cfg, self.rng, objective, self.W,
                                                        self.b, self.swarm_positions)
        gain = (before - best) / before if before > 0 else 0.0
        adopt = bool(better(best, before, FITNESS_RTOL)) \
            and gain >= float(self.cfg["swarm_tol"]) - FITNESS_RTOL
        if adopt:
            # Step 7: the best particle's network -- W, b and its output weights, eq. 7 on
            # the same samples and targets (P and beta of the old layer mean nothing now).
            self.W[...] = W
            self.b[...] = b
            H = self.hidden(mem.X[:n])
            self._fit_outputs(self._output_blocks(H), y, H)
            self.sync_target()
            self.B_greedy = None  # greedy_average: weights of the old layer mean nothing now
        self.stalls = 0 if adopt else self.stalls + 1
        self.searches += 1
        self.last_search = {"fitness_before": before,
                            "fitness_after": best if adopt else before, "adopted": adopt}
        return self.last_search

    def end_episode(self) -> dict:
        self.memory.end_episode(success=self._take_outcome() == "success")
        stats = self.search() if self._search_due() else {}
        return {**self._refit_and_close(), **stats}  # the refit, with the chosen hidden layer

    VARIABLE = QOSELMAgent.VARIABLE + ("swarm_positions",)

    def _learned_state(self) -> dict:
        return {**super()._learned_state(),
                "swarm_positions": None if self.swarm_positions is None
                else self.swarm_positions.copy(),
                "searches": int(self.searches), "stalls": int(self.stalls)}

    def _set_learned_state(self, state: dict) -> None:
        super()._set_learned_state(state)
        sp = state["swarm_positions"]
        check_rows(sp, (self.d * self.n_hidden + self.n_hidden,), "agent.swarm_positions")
        self.swarm_positions = None if sp is None else sp.astype(np.float64, copy=True)
        self.searches = int(state["searches"])
        self.stalls = int(state["stalls"])


class PSOELMBatchAgent(Agent):
    """The batch reading: a PSO-optimised batch ELM refitted after each episode."""

    algo = "pso-elm-batch"

    def __init__(self, cfg: dict, beam_angles, cutoff: float, seed: int, features=None,
                 actions=None):
        super().__init__(cfg, seed, actions)
        self.features = features if features is not None else feature_map(cfg, beam_angles,
                                                                           cutoff)
        self.d = self.features.n_features
        self.L = int(cfg["n_hidden"])
        self.S = activation_function(cfg["activation"])
        bound = float(cfg["weight_bound"])
        self.W = self.rng.uniform(-bound, bound, (self.d, self.L))
        self.b = self.rng.uniform(-bound, bound, self.L)
        self.beta = np.zeros((self.L, self.n_actions))
        self.memory = TransitionStore(cfg["max_samples"], self.d)
        self.is_val = np.zeros(self.memory.capacity, bool)  # held out for the fitness
        self.swarm_positions = None  # personal bests carried to the next refit
        self.last_fit = {}
        self._steps_at_refit = 0

    def _take_scalars(self, cfg: dict) -> None:
        super()._take_scalars(cfg)
        self.alpha = float(cfg["alpha"])
        self.q_offset = float(cfg["q_offset"])

    # -- acting --------------------------------------------------------------------------------

    def _h(self, X):
        return hidden_layer(np.atleast_2d(X), self.W, self.b, self.S)

    def q_values(self, obs) -> np.ndarray:
        return self._h(self.features(obs))[0] @ self.beta + self.q_offset

    # -- experience ----------------------------------------------------------------------------

    def learn(self, obs, action, reward, next_obs, terminal, next_action=None) -> None:
        i = self.memory.add(self.features(obs), action, reward, self.features(next_obs),
                            terminal, next_action)
        self.is_val[i] = self.rng.random() < self.cfg["validation_fraction"]
        self.steps += 1

    def end_episode(self) -> dict:
        if len(self.memory):
            self.record_td_error(self._episode_td_errors())
        stats = self.refit() if len(self.memory) else {}
        return {**stats, **super().end_episode()}

    def _episode_td_errors(self) -> np.ndarray:
        """TD errors of this episode's transitions under the network that chose them."""
        mem = self.memory
        k = min(self.steps - self._steps_at_refit, mem.n)
        self._steps_at_refit = self.steps
        idx = (mem.head - 1 - np.arange(k)) % mem.capacity
        Q = self._h(mem.X[idx]) @ self.beta + self.q_offset
        Q2 = self._h(mem.X2[idx]) @ self.beta + self.q_offset
        return td_error(Q[np.arange(k), mem.A[idx]], mem.R[idx],
                        next_q(Q2, mem.A2[idx], self.sarsa), self.gamma, mem.T[idx])

    # -- refit (sec. 2.6) -------------------------------------------------------------------------

    def targets(self, H, H2) -> np.ndarray:
        """Eq. 1 targets (offset removed) for all stored transitions, hidden rows H, H2."""
        off = self.q_offset
        return self.memory.targets(H @ self.beta + off, H2 @ self.beta + off, self.kappa,
                                   self.gamma, self.sarsa) - off

    def refit(self) -> dict:
        """Steps 1-7 of sec. 2.6 on the stored experience, then fitted-Q rounds."""
        cfg = self.cfg
        mem = self.memory
        n = mem.n
        X, X2 = mem.X[:n], mem.X2[:n]
        val = self.is_val[:n]
        if val.all() or not val.any():  # too few samples for a split: use them all for both
            tr = va = np.ones(n, bool)
        else:
            tr, va = ~val, val
        A = mem.A[:n]
        history = []
        H = self._h(X)
        for r in range(int(cfg["pso_rounds"])):
            y = self.targets(H, self._h(X2))
            objective = make_pso_elm_objective(
                X[tr], y[tr], X[va], y[va], self.L, self.S, self.alpha, outputs_train=A[tr],
                outputs_val=A[va], n_outputs=self.n_actions)
            self.W, self.b, best, self.swarm_positions = swarm_search(
                cfg, self.rng, objective, self.W, self.b, self.swarm_positions)
            # Step 7: the optimal network, output weights from all the experience.
            H = self._h(X)
            self.beta = output_weights_per_output(H, A, y, self.n_actions, self.alpha)
            history.append(best)
        # Fitted Q iteration with the chosen hidden layer: targets from the network just
        # fitted, output weights again (cheap: no swarm).
        H2 = self._h(X2)
        for _ in range(int(cfg["fit_rounds"])):
            y = self.targets(H, H2)
            self.beta = output_weights_per_output(H, A, y, self.n_actions, self.alpha)
        r2 = None
        if history or int(cfg["fit_rounds"]):
            r2 = r_squared(y, np.einsum("ij,ji->i", H, self.beta[:, A]))
        self.last_fit = {"fitness": history, "samples": n, "fit_r2": r2}
        return self.last_fit

    VARIABLE = ("swarm_positions",)

    def _learned_state(self) -> dict:
        fit = self.last_fit
        return {"W": self.W.copy(), "b": self.b.copy(), "beta": self.beta.copy(),
                "memory": self.memory.get_state(), "is_val": self.is_val.copy(),
                "swarm_positions": None if self.swarm_positions is None
                else self.swarm_positions.copy(),
                "last_fitness": [float(f) for f in fit.get("fitness", [])],
                "last_samples": int(fit.get("samples", 0)),
                "last_fit_r2": np.nan if fit.get("fit_r2") is None else float(fit["fit_r2"]),
                "steps_at_refit": int(self._steps_at_refit)}

    def _set_learned_state(self, state: dict) -> None:
        self.W[...] = state["W"]
        self.b[...] = state["b"]
        self.beta[...] = state["beta"]
        self.memory.set_state(state["memory"])
        self.is_val[...] = state["is_val"]
        sp = state["swarm_positions"]
        check_rows(sp, (self.d * self.L + self.L,), "agent.swarm_positions")
        self.swarm_positions = None if sp is None else sp.astype(np.float64, copy=True)
        self._steps_at_refit = int(state["steps_at_refit"])
        self.last_fit = ({"fitness": [float(f) for f in state["last_fitness"]],
                          "samples": int(state["last_samples"])} if state["last_fitness"] else {})
        r2 = float(state["last_fit_r2"])
        if self.last_fit:
            self.last_fit["fit_r2"] = None if np.isnan(r2) else r2


__all__ = ["PSOELMAgent", "PSOELMBatchAgent", "fitness_rows", "swarm_search"]
