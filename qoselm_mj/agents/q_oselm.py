"""Q-OSELM (paper sec. 2.5, Figs. 3-4): Q-learning whose Q(s, .) is an online-sequential ELM.

The OS-ELM input is the sensed state (features.feature_vector: rangefinders and goal
bearing / distance); its outputs are the Q values of the discrete actions (Fig. 3).
Each control step (Steps 3-6):

* act epsilon-greedily on Q(s, .);
* after the step, the regression target for the TAKEN action follows eq. 1,
  y = Q(s,a) + kappa [R + gamma Q'(s', a') - Q(s,a)], with Q' a frozen copy of the output
  weights synced every `target_sync` steps and a' the greedy next action (target = "max",
  the default) or the next action actually taken (target = "sarsa", the paper's form);
* one sequential OS-ELM step (eq. 16 and 20) moves only that action's output.

Each action has its own OS-ELM (shared random hidden layer, separate P and beta), so each
output is an exact recursive ridge regression on the samples of its own action.
init = "ridge" starts from P0 = I/alpha, beta0 = 0 (no initial batch); init = "paper"
first collects n_hidden random-action samples per action and fits them in one batch
(Step 1, eq. 7) before the sequential phase.  After a collision the episode ends and the
next one starts at the start (Step 5).
"""

from __future__ import annotations

import numpy as np

from ..elm import OSELMRegressor, init_hidden_weights
from .base import Agent, eq1_target
from .features import FeatureMap


class QOSELMAgent(Agent):
    algo = "q-oselm"

    def __init__(self, cfg: dict, beam_angles, cutoff: float, seed: int):
        super().__init__(cfg, seed)
        self.features = FeatureMap(cfg["features"], beam_angles, cutoff, cfg["n_sectors"],
                                   cfg["sector_span"], cfg["near"])
        d = self.features.n_features
        L = int(cfg["n_hidden"])
        self.n_hidden = L
        W, b = init_hidden_weights(d, L, self.rng, cfg["weight_scale"])
        self.models = []
        for _ in range(self.n_actions):
            m = OSELMRegressor(n_hidden=L, activation=cfg["activation"], alpha=cfg["alpha"],
                               init="ridge", forgetting=cfg["forgetting"])
            m.initialize(d, n_outputs=1, W=W, b=b)
            self.models.append(m)
        self.W, self.b = W, b
        self.beta_target = np.zeros((L, self.n_actions))
        self.sarsa = cfg["target"] == "sarsa"
        self.target_sync = int(cfg["target_sync"])
        self.replay = int(cfg["replay"])
        self.paper_init = cfg["init"] == "paper"
        self._init_buffer = [] if self.paper_init else None
        self._memory = [] if self.replay else None
        self._memory_cap = 20000
        self._cache = {}
        # Q = h beta + q_offset: a constant prior value (0 in the paper); a positive one is
        # optimistic and makes untried actions look worth trying.
        self.q_offset = float(cfg["q_offset"])

    # -- Q values ------------------------------------------------------------------------------

    def _hidden(self, obs) -> np.ndarray:
        key = id(obs)
        hit = self._cache.get(key)
        if hit is not None and hit[0] is obs:
            return hit[1]
        h = self.models[0].hidden(self.features(obs))
        if len(self._cache) > 4:
            self._cache.clear()
        self._cache[key] = (obs, h)
        return h

    def _q(self, h) -> np.ndarray:
        return np.array([h @ m.beta_[:, 0] for m in self.models]) + self.q_offset

    def q_values(self, obs) -> np.ndarray:
        return self._q(self._hidden(obs))

    def act(self, obs, greedy: bool = False) -> int:
        if self._init_buffer is not None and not greedy:
            return int(self.rng.integers(self.n_actions))  # Step 1: random initial stage
        return super().act(obs, greedy)

    # -- learning -----------------------------------------------------------------------------

    def _target(self, h, action, reward, h_next, terminal, next_action) -> float:
        """Eq. 1 for the taken action, as a regression target for h beta (offset removed)."""
        off = self.q_offset
        q_sa = float(h @ self.models[action].beta_[:, 0]) + off
        if terminal:
            q_next = 0.0
        else:
            qn = h_next @ self.beta_target + off
            q_next = float(qn[next_action] if self.sarsa and next_action is not None else qn.max())
        return eq1_target(q_sa, reward, q_next, self.kappa, self.gamma, terminal) - off

    def learn(self, obs, action, reward, next_obs, terminal, next_action=None) -> None:
        h = self._hidden(obs)
        h_next = self._hidden(next_obs)
        if self._init_buffer is not None:
            self._collect_initial(obs, action, reward, terminal)
        else:
            y = self._target(h, action, reward, h_next, terminal, next_action)
            self.models[action].partial_fit_one(h, y, is_hidden=True)
            if self._memory is not None:
                self._remember(h, action, reward, h_next, terminal, next_action)
                self._replay()
        self.steps += 1
        if self.steps % self.target_sync == 0:
            self.sync_target()

    def sync_target(self):
        for a, m in enumerate(self.models):
            self.beta_target[:, a] = m.beta_[:, 0]

    def _collect_initial(self, obs, action, reward, terminal):
        """Paper's initialisation phase (Step 1): random actions until every action has
        N0 = n_hidden samples, then one batch fit per action (eq. 7).  Q is zero before
        the fit, so eq. 1 gives the targets y = kappa R."""
        y = eq1_target(0.0, reward, 0.0, self.kappa, self.gamma, terminal)
        self._init_buffer.append((self.features(obs), action, y))
        counts = np.bincount([s[1] for s in self._init_buffer], minlength=self.n_actions)
        if counts.min() < self.n_hidden:
            return
        for a in range(self.n_actions):
            X = np.array([s[0] for s in self._init_buffer if s[1] == a])
            Y = np.array([[s[2]] for s in self._init_buffer if s[1] == a])
            m = OSELMRegressor(n_hidden=self.n_hidden, activation=self.cfg["activation"],
                               alpha=self.cfg["alpha"], init="paper",
                               forgetting=self.cfg["forgetting"])
            m.fit_with_weights(X, Y, self.W, self.b)
            self.models[a] = m
        self._init_buffer = None
        self.sync_target()

    def _remember(self, h, action, reward, h_next, terminal, next_action):
        item = (h.copy(), action, reward, h_next.copy(), terminal, next_action)
        if len(self._memory) < self._memory_cap:
            self._memory.append(item)
        else:
            self._memory[int(self.rng.integers(self._memory_cap))] = item

    def _replay(self):
        """Optional (beyond the paper): re-learn `replay` past transitions per step."""
        n = len(self._memory)
        for i in self.rng.integers(n, size=min(self.replay, n)):
            h, a, r, h2, term, na = self._memory[int(i)]
            y = self._target(h, a, r, h2, term, na)
            self.models[a].partial_fit_one(h, y, is_hidden=True)

    def get_state(self) -> dict:
        state = super().get_state()
        state["_cache"] = {}
        return state
