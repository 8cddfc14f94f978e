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
Y_k and beta), so each output is an exact recursive ridge regression on its own samples.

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

from ..elm import (NumericalBreakdown, hidden_layer, hidden_vector, init_hidden_weights,
                   one_sample_activation, oselm_initial_state, oselm_prior_state,
                   oselm_update_one)
from .base import Agent, eq1_target
from .features import FeatureMap
from .memory import TransitionStore


class ActionOutput:
    """The OS-ELM output layer of one action: P (the paper's Y_k, upper triangle) and beta."""

    def __init__(self, n_hidden: int, alpha: float, forgetting: float = 1.0, beta=None):
        """beta: optional (L,) contiguous array to hold the output weights (a column of a
        shared Fortran-ordered matrix, so all actions' Q values are one product)."""
        self.alpha = float(alpha)
        self.lam = float(forgetting)
        self.P, beta0 = oselm_prior_state(n_hidden, 1, self.alpha)
        if beta is None:
            beta = np.empty(n_hidden)
        beta[:] = beta0[:, 0]
        self.beta = beta
        self.g = np.empty(n_hidden)
        self.scale = 1.0  # true P = scale * P (forgetting in O(1))
        self.trace_cap = n_hidden / self.alpha

    def predict(self, h) -> float:
        return float(h @ self.beta)

    def update(self, h, target: float) -> None:
        """Step 3 for one sample: eq. 16 (P) and eq. 20 (beta), in place."""
        if self.lam < 1.0:
            tr = self.scale * float(np.trace(self.P))
            self.scale *= min(1.0 / self.lam, max(1.0, self.trace_cap / max(tr, 1e-300)))
        try:
            oselm_update_one(self.P, self.beta, h, target, self.g, self.scale)
        except NumericalBreakdown:  # P lost definiteness: restart it from the ridge prior
            self.P[...] = np.eye(len(self.g)) / self.alpha
            self.scale = 1.0
            oselm_update_one(self.P, self.beta, h, target, self.g, self.scale)

    def initialize(self, H, T) -> None:
        """Step 1, eq. 7 (with the ridge term): P0 = (H0'H0 + alpha I)^-1, beta0 = P0 H0'T0."""
        P0, beta0 = oselm_initial_state(H, T.reshape(-1, 1), self.alpha)
        self.P[...] = P0
        self.beta[:] = beta0[:, 0]
        self.scale = 1.0


class QOSELMAgent(Agent):
    algo = "q-oselm"

    def __init__(self, cfg: dict, beam_angles, cutoff: float, seed: int):
        super().__init__(cfg, seed)
        self.features = FeatureMap(cfg["features"], beam_angles, cutoff, cfg["n_sectors"],
                                   cfg["sector_span"], cfg["near"])
        d = self.features.n_features
        L = int(cfg["n_hidden"])
        self.n_hidden = L
        self.activation = cfg["activation"]
        self._S_one = None if self.activation == "rbf" else one_sample_activation(self.activation)
        self.W, self.b = init_hidden_weights(d, L, self.rng, cfg["weight_scale"])
        if self.activation == "rbf":
            # RBF nodes (eq. 4 as S(a_i, b_i, x)): centres in the input box, widths ~ rbf_width.
            self.b = cfg["rbf_width"] * self.rng.uniform(0.5, 1.5, L)
        # Output weights of all actions side by side (Fortran order: each column, one
        # action's beta, is contiguous and updated in place by its ActionOutput).
        self.B = np.zeros((L, self.n_actions), order="F")
        self.outputs = [ActionOutput(L, cfg["alpha"], cfg["forgetting"], self.B[:, k])
                        for k in range(self.n_actions)]
        self.beta_target = np.zeros((L, self.n_actions))
        # Q = h beta + q_offset: a constant prior value (0 in the paper); a positive one is
        # optimistic and makes untried actions look worth trying.
        self.q_offset = float(cfg["q_offset"])
        self.sarsa = cfg["target"] == "sarsa"
        self.target_sync = int(cfg["target_sync"])
        self.refit = bool(cfg["episode_refit"])
        self.refit_rounds = int(cfg["refit_rounds"])
        self._init_buffer = [] if cfg["init"] == "paper" else None
        self.memory = TransitionStore(cfg["max_samples"], d)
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

    def act(self, obs, greedy: bool = False) -> int:
        if self._init_buffer is not None and not greedy:
            return int(self.rng.integers(self.n_actions))  # Step 1: random initial stage
        return super().act(obs, greedy)

    # -- learning -----------------------------------------------------------------------------

    def _target(self, h, action, reward, h_next, terminal, next_action) -> float:
        """Eq. 1 for the taken action, as a regression target for h beta (offset removed)."""
        off = self.q_offset
        q_sa = self.outputs[action].predict(h) + off
        if terminal:
            q_next = 0.0
        else:
            qn = h_next @ self.beta_target + off
            q_next = float(qn[next_action] if self.sarsa and next_action is not None else qn.max())
        self.record_td_error(reward + (0.0 if terminal else self.gamma * q_next) - q_sa)
        return eq1_target(q_sa, reward, q_next, self.kappa, self.gamma, terminal) - off

    def learn(self, obs, action, reward, next_obs, terminal, next_action=None) -> None:
        x, h = self._hidden(obs)
        x2, h2 = self._hidden(next_obs)
        self.memory.add(x, action, reward, x2, terminal, next_action)
        if self._init_buffer is not None:
            self._collect_initial(h, action, reward, terminal)
        else:
            y = self._target(h, action, reward, h2, terminal, next_action)
            self.outputs[action].update(h, y)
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
        if self.refit and len(self.memory) and self._init_buffer is None:
            self.refit_from_storage()
        self._cache = {}
        return super().end_episode()

    def refit_from_storage(self) -> None:
        """Re-initialise every action's OS-ELM (Step 1, eq. 7) on the stored transitions."""
        mem = self.memory
        H = self.hidden(mem.X[:mem.n])
        a = mem.A[:mem.n]
        for _ in range(self.refit_rounds):
            y = mem.targets(self._q_batch, self.kappa, self.gamma, self.sarsa) - self.q_offset
            for k, o in enumerate(self.outputs):
                m = a == k
                if m.any():
                    o.initialize(H[m], y[m])
        self.sync_target()

    VARIABLE = ("init_h", "init_a", "init_y")

    def _learned_state(self) -> dict:
        buf = self._init_buffer
        L = self.n_hidden
        return {
            "W": self.W.copy(), "b": self.b.copy(), "B": np.array(self.B),
            "P": np.stack([o.P for o in self.outputs]),
            "P_scale": np.array([o.scale for o in self.outputs]),
            "beta_target": self.beta_target.copy(),
            "memory": self.memory.get_state(),
            "init_h": None if buf is None else np.array([s[0] for s in buf]).reshape(-1, L),
            "init_a": None if buf is None else np.array([s[1] for s in buf], np.int64),
            "init_y": None if buf is None else np.array([s[2] for s in buf], np.float64),
        }

    def _set_learned_state(self, state: dict) -> None:
        from .base import check_rows

        self.W[...] = state["W"]
        self.b[...] = state["b"]
        self.B[...] = state["B"]
        for k, o in enumerate(self.outputs):
            o.P[...] = state["P"][k]
            o.scale = float(state["P_scale"][k])
        self.beta_target[...] = state["beta_target"]
        self.memory.set_state(state["memory"])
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

    def apply_config(self, cfg: dict) -> None:
        super().apply_config(cfg)
        self.q_offset = float(cfg["q_offset"])
        self.target_sync = int(cfg["target_sync"])
        self.refit = bool(cfg["episode_refit"])
        self.refit_rounds = int(cfg["refit_rounds"])
        for o in self.outputs:
            o.alpha = float(cfg["alpha"])
            o.lam = float(cfg["forgetting"])


__all__ = ["ActionOutput", "QOSELMAgent"]
