"""Q-OSELM (paper sec. 2.5, Figs. 3-4): Q-learning whose Q(s, .) is an online-sequential ELM.

The OS-ELM input is the sensed state (features.FeatureMap: rangefinder sectors and goal
bearing / distance); its outputs are the Q values of the discrete actions (Fig. 3).
Each control step (Steps 3-6):

* act epsilon-greedily on Q(s, .);
* after the step, the regression target for the TAKEN action follows eq. 1,
  y = Q(s,a) + kappa [R + gamma Q'(s', a') - Q(s,a)], with Q' a frozen copy of the output
  weights synced every `target_sync` steps and a' the greedy next action (target = "max",
  the default) or the next action actually taken (target = "sarsa", the paper's form);
* one sequential OS-ELM step (Step 3: eq. 16 and 20) moves only that action's output.

Each action has its own output layer (shared random hidden layer, its own P = the paper's
Y_k and beta: one oselm.OSELMCore per action), so each output is an exact recursive ridge
regression on its own samples.

The paper also says the robot "carried out the storage" of its returns and "after then,
approximated the function through ELM" (sec. 4.1).  With `episode_refit` (default) the
transitions are stored and, after each training episode, the OS-ELM is re-initialised
(Step 1, eq. 7, with the ridge term) on all of them with eq. 1 targets recomputed by the
current network (`refit_rounds` times); the next episode continues sequentially from
there.  Without it, learning is purely sequential, and stale targets (computed when Q was
still near zero) stay in the recursive least squares for ever; a forgetting factor is the
other remedy.  init = "paper" starts with a random-action batch of N0 = n_hidden samples
per action (Step 1) instead of the ridge start P0 = I/alpha, beta0 = 0.
"""

from __future__ import annotations

import numpy as np

from ..elm import (
    hidden_layer,
    hidden_vector,
    init_hidden_weights,
    one_sample_activation,
)
from ..oselm import OSELMCore, gram_factor, oselm_initial_weights
from .base import Agent, eq1_target, greedy_index, next_q, r_squared, td_error
from .features import feature_map
from .memory import TransitionStore


class QOSELMAgent(Agent):
    algo = "q-oselm"

    def __init__(self, cfg: dict, beam_angles, cutoff: float, seed: int, features=None,
                 actions=None):
        super().__init__(cfg, seed, actions)
        # features: another observation -> input map (with n_features), e.g. the learners'
        # BoxScaler for a generic environment; default the robot's FeatureMap.
        self.features = features if features is not None else feature_map(cfg, beam_angles,
                                                                           cutoff)
        d = self.features.n_features
        L = int(cfg["n_hidden"])
        self.n_hidden = L
        self.activation = cfg["activation"]
        self._S_one = None if self.activation == "rbf" else one_sample_activation(self.activation)
        self.W, self.b = init_hidden_weights(d, L, self.rng, cfg["weight_scale"])
        if self.activation == "rbf":
            # RBF nodes (eq. 4 as S(a_i, b_i, x)): centres in the input box, widths ~ rbf_width.
            self.b = cfg["rbf_width"] * self.rng.uniform(0.5, 1.5, L)
        # Output weights of all actions side by side (Fortran order: column k, action k's
        # beta, is contiguous and updated in place by its OS-ELM core).
        self.B = np.zeros((L, self.n_actions), order="F")
        self.outputs = [OSELMCore(L, 1, cfg["alpha"], cfg["forgetting"],
                                  beta=self.B[:, k:k + 1]).reset()
                        for k in range(self.n_actions)]
        self.beta_target = np.zeros((L, self.n_actions))
        self._init_buffer = [] if cfg["init"] == "paper" else None
        self.memory = TransitionStore(cfg["max_samples"], d,
                                      track_success=self.return_floor == "success")
        self.fit_r2 = None  # training precision of the last refit (R^2 on its samples)
        # greedy_average > 0 (beyond the paper): the greedy policy's output weights, a Polyak
        # average of B after each refit (None until the first refit: greedy follows B).
        self.B_greedy = None
        self._cache = {}

    # -- Q values ------------------------------------------------------------------------------

    def hidden(self, X) -> np.ndarray:
        return hidden_layer(np.atleast_2d(X), self.W, self.b, self.activation)

    def hidden_one(self, x) -> np.ndarray:
        """h for one sample (eq. 4); the additive nodes take the one-row kernel."""
        if self.activation == "rbf":
            return self.hidden(x)[0]
        return hidden_vector(x, self.W, self.b, self._S_one, np.empty(self.n_hidden))

    def _hidden(self, obs) -> np.ndarray:
        key = id(obs)
        hit = self._cache.get(key)
        if hit is not None and hit[0] is obs:
            return hit[1], hit[2]
        x = self.features(obs)
        h = self.hidden_one(x)
        if len(self._cache) > 4:
            self._cache.clear()
        self._cache[key] = (obs, x, h)
        return x, h

    def _q(self, h) -> np.ndarray:
        q = h @ self.B
        q += self.q_offset
        return q

    def q_values(self, obs) -> np.ndarray:
        return self._q(self._hidden(obs)[1])

    def _q_batch(self, X) -> np.ndarray:
        return self.hidden(X) @ self.B + self.q_offset

    def greedy_q_values(self, obs) -> np.ndarray:
        """Q(s, .) of the greedy policy: the averaged weights B_greedy where greedy_average
        keeps them, else q_values."""
        if self.B_greedy is None:
            return self.q_values(obs)
        return self._hidden(obs)[1] @ self.B_greedy + self.q_offset

    def act(self, obs, greedy: bool = False) -> int:
        if self._init_buffer is not None and not greedy:
            return int(self.rng.integers(self.n_actions))  # Step 1: random initial stage
        if greedy and self.B_greedy is not None:
            return greedy_index(self.greedy_q_values(obs))
        return super().act(obs, greedy)

    # -- learning -----------------------------------------------------------------------------

    def _target(self, h, action, reward, h_next, terminal, next_action) -> float:
        """Eq. 1 for the taken action, as a regression target for h beta (offset removed)."""
        off = self.q_offset
        q_sa = float(h @ self.B[:, action]) + off
        if terminal:
            q_next = 0.0
        else:
            q_next = next_q(h_next @ self.beta_target + off, next_action, self.sarsa)
        reward = float(reward)
        self.record_td_error(td_error(q_sa, reward, q_next, self.gamma, terminal))
        return eq1_target(q_sa, reward, q_next, self.kappa, self.gamma, terminal) - off

    def learn(self, obs, action, reward, next_obs, terminal, next_action=None) -> None:
        x, h = self._hidden(obs)
        x2, h2 = self._hidden(next_obs)
        self.memory.add(x, action, reward, x2, terminal, next_action)
        if self._init_buffer is not None:
            self._collect_initial(h, action, reward, terminal)
        else:
            y = self._target(h, action, reward, h2, terminal, next_action)
            self.outputs[action].update_one(h, y, 0)
        self.steps += 1
        if self.steps % self.target_sync == 0:
            self.sync_target()

    def sync_target(self):
        self.beta_target[...] = self.B

    def _collect_initial(self, h, action, reward, terminal):
        """Paper's initialisation phase (Step 1): random actions until every action has
        N0 = n_hidden samples, then one batch fit per action (eq. 7).  Q is zero before
        the fit, so eq. 1 gives the targets y = kappa R (less the offset)."""
        y = eq1_target(self.q_offset, reward, self.q_offset, self.kappa, self.gamma, terminal)
        self._init_buffer.append((h.copy(), action, y - self.q_offset))
        counts = np.bincount([s[1] for s in self._init_buffer], minlength=self.n_actions)
        if counts.min() < self.n_hidden:
            return
        for a, o in enumerate(self.outputs):
            rows = [s for s in self._init_buffer if s[1] == a]
            o.initialize(np.array([s[0] for s in rows]), np.array([s[2] for s in rows]))
        self._init_buffer = None
        self.sync_target()

    def end_episode(self) -> dict:
        self.memory.end_episode(success=self._take_outcome() == "success")
        return self._refit_and_close()

    def _refit_and_close(self) -> dict:
        """The end of an episode once its last transition is marked: the refit (sec. 2.6)
        and the episode's statistics (PSO-ELM searches between the two)."""
        if self.refit and len(self.memory) and self._init_buffer is None:
            self.refit_from_storage()
            if self.greedy_average > 0.0:
                self.average_greedy()
        self._cache = {}
        return {**super().end_episode(), "fit_r2": self.fit_r2}

    def refit_from_storage(self) -> None:
        """Re-initialise every action's OS-ELM (Step 1, eq. 7) on the stored transitions.

        `refit_rounds` times: eq. 1 targets from the current network, then eq. 7 per action.
        The hidden rows do not change between rounds, so each action's Gram matrix is
        factored once.  Sets fit_r2, the R^2 of the refitted network on the targets of the
        last round (the network's training precision).
        """
        mem = self.memory
        n = mem.n
        H, H2 = self.hidden(mem.X[:n]), self.hidden(mem.X2[:n])
        blocks = self._output_blocks(H)
        for r in range(self.refit_rounds):
            y = self.stored_targets(H, H2)
            if r + 1 < self.refit_rounds:  # only the last round needs P and fit_r2
                for o, m, Hk, cf in blocks:
                    o.beta[...] = oselm_initial_weights(Hk, y[m].reshape(-1, 1), cf)
            else:
                self._fit_outputs(blocks, y, H)
        self.sync_target()

    def average_greedy(self) -> None:
        """B_greedy <- tau B_greedy + (1 - tau) B, tau = greedy_average (beyond the paper:
        Polyak averaging, as of a DQN's target network, here of the weights the greedy policy
        follows); the first refit starts it at B."""
        if self.B_greedy is None:
            self.B_greedy = np.array(self.B)
        else:
            self.B_greedy = polyak(self.B_greedy, self.B, self.greedy_average)

    def stored_targets(self, H, H2) -> np.ndarray:
        """Eq. 1 targets (offset removed) of the stored transitions under the current network,
        from their hidden rows at s (H) and s' (H2)."""
        off = self.q_offset
        return self.memory.targets(H @ self.B + off, H2 @ self.B + off, self.kappa, self.gamma,
                                   self.sarsa, self.trace_lambda, self.return_floor) - off

    def _output_blocks(self, H):
        """Per action with samples: (its OS-ELM, its rows, their hidden rows, Gram factor)."""
        a = self.memory.A[:len(H)]
        blocks = []
        for k, o in enumerate(self.outputs):
            m = np.flatnonzero(a == k)
            if len(m):
                Hk = H[m]
                blocks.append((o, m, Hk, gram_factor(Hk, o.alpha)))
        return blocks

    def _fit_outputs(self, blocks, y, H) -> None:
        """Eq. 7 for every action on its stored rows and targets y; sets fit_r2."""
        for o, m, Hk, cf in blocks:
            o.initialize(Hk, y[m], factor=cf)
        fitted = np.einsum("ij,ji->i", H, self.B[:, self.memory.A[:len(H)]])
        self.fit_r2 = r_squared(y, fitted)

    # -- state --------------------------------------------------------------------------------

    VARIABLE = ("init_h", "init_a", "init_y")  # (+ "B_greedy" with greedy_average)

    def _learned_state(self) -> dict:
        buf = self._init_buffer
        L = self.n_hidden
        return {
            "W": self.W.copy(), "b": self.b.copy(), "B": np.array(self.B),
            "outputs": {str(k): o.get_state(beta=False) for k, o in enumerate(self.outputs)},
            "beta_target": self.beta_target.copy(),
            "memory": self.memory.get_state(),
            "fit_r2": np.nan if self.fit_r2 is None else float(self.fit_r2),
            "init_h": None if buf is None else np.array([s[0] for s in buf]).reshape(-1, L),
            "init_a": None if buf is None else np.array([s[1] for s in buf], np.int64),
            "init_y": None if buf is None else np.array([s[2] for s in buf], np.float64),
            # only with greedy_average: the paper's learners keep their state tree as it was
            **({} if self.greedy_average == 0.0 else
               {"B_greedy": None if self.B_greedy is None else self.B_greedy.copy()}),
        }

    def greedy_state(self, state: dict) -> dict:
        """`state` with a B_greedy entry exactly when this agent averages (greedy_average):
        a state saved without one (another run's agent, [train] init_from) starts the
        average afresh at the next refit; one saved with one loses it when this agent does
        not average."""
        if not isinstance(state, dict):
            return state
        state = self._success_marks_state(state)
        if ("B_greedy" in state) == (self.greedy_average > 0):
            return state
        if self.greedy_average > 0:
            return {**state, "B_greedy": None}
        return {k: v for k, v in state.items() if k != "B_greedy"}

    def _success_marks_state(self, state: dict) -> dict:
        """`state` whose stored transitions have success marks exactly when this agent keeps
        them (return_floor "success"): a state saved without them gets none set (no episode
        counts as reaching the goal), one saved with them loses them here."""
        mem = state.get("memory")
        if not isinstance(mem, dict) or ("S" in mem) == (self.memory.S is not None):
            return state
        if self.memory.S is not None:
            return {**state, "memory": {**mem, "S": np.zeros(self.memory.capacity, bool)}}
        return {**state, "memory": {k: v for k, v in mem.items() if k != "S"}}

    def set_state(self, state: dict) -> None:
        super().set_state(self.greedy_state(state))

    def _set_learned_state(self, state: dict) -> None:
        from .base import check_rows

        self.W[...] = state["W"]
        self.b[...] = state["b"]
        self.B[...] = state["B"]
        for k, o in enumerate(self.outputs):
            o.set_state(state["outputs"][str(k)])
        self.beta_target[...] = state["beta_target"]
        self.memory.set_state(state["memory"])
        bg = state.get("B_greedy")
        if bg is not None:
            check_rows(bg, (self.n_actions,), "agent.B_greedy")
            if bg.shape != self.B.shape:
                raise ValueError(f"agent.B_greedy: expected shape {self.B.shape}, got {bg.shape}")
        self.B_greedy = None if bg is None else np.array(bg, np.float64)
        r2 = float(state["fit_r2"])
        self.fit_r2 = None if np.isnan(r2) else r2
        h, a, y = state["init_h"], state["init_a"], state["init_y"]
        if h is None:
            self._init_buffer = None
        else:
            check_rows(h, (self.n_hidden,), "agent.init_h")
            a = np.asarray(a, np.int64).reshape(-1)
            y = np.asarray(y, np.float64).reshape(-1)
            if len(a) != len(h) or len(y) != len(h):
                raise ValueError("agent.init_h/init_a/init_y: lengths differ")
            self._init_buffer = [(hh.copy(), int(aa), float(yy)) for hh, aa, yy in zip(h, a, y)]
        self._cache = {}

    def _take_scalars(self, cfg: dict) -> None:
        super()._take_scalars(cfg)
        # Q = h beta + q_offset: a constant prior value (0 in the paper); a positive one is
        # optimistic and makes untried actions look worth trying.
        self.q_offset = float(cfg["q_offset"])
        self.target_sync = int(cfg["target_sync"])
        self.refit = bool(cfg["episode_refit"])
        self.refit_rounds = int(cfg["refit_rounds"])
        self.trace_lambda = float(cfg["trace_lambda"])
        self.return_floor = cfg["return_floor"]
        if hasattr(self, "memory"):  # apply_config; __init__ builds the store after this
            self.memory.track_success(self.return_floor == "success")
        tau = float(cfg["greedy_average"])  # in [0, 1) (learn.options)
        self.greedy_average = tau
        self.VARIABLE = type(self).VARIABLE + (("B_greedy",) if tau > 0.0 else ())

    def apply_config(self, cfg: dict) -> None:
        super().apply_config(cfg)
        for o in self.outputs:
            o.set_alpha(cfg["alpha"])
            o.forgetting = float(cfg["forgetting"])


def polyak(average: np.ndarray, new: np.ndarray, tau: float) -> np.ndarray:
    """Polyak averaging, tau * average + (1 - tau) * new (beyond the paper; tau in [0, 1))."""
    return tau * average + (1.0 - tau) * new


__all__ = ["QOSELMAgent", "polyak"]
