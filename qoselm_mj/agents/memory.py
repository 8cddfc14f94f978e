"""The stored experience of the ELM learners and its eq. 1 regression targets.

Both Q-OSELM (its end-of-episode refit) and PSO-ELM (its swarm fitness) keep the
transitions they saw, as feature vectors, and recompute eq. 1 targets for all of them
with the current network.
"""

from __future__ import annotations

import numpy as np

from .base import eq1_target


class TransitionStore:
    """A ring buffer of (x, a, r, x', terminal, a') with feature vectors x; the oldest go first."""

    def __init__(self, capacity: int, n_features: int):
        self.capacity = int(capacity)
        self.X = np.zeros((self.capacity, n_features))
        self.X2 = np.zeros((self.capacity, n_features))
        self.A = np.zeros(self.capacity, np.int64)
        self.A2 = np.full(self.capacity, -1, np.int64)  # -1: no next action (terminal)
        self.R = np.zeros(self.capacity)
        self.T = np.zeros(self.capacity, bool)
        self.n = 0  # transitions held (<= capacity)
        self.head = 0  # the slot the next one goes to

    def __len__(self):
        return self.n

    def add(self, x, a, r, x2, terminal, a2) -> int:
        """Store one transition; returns the slot it went to."""
        i = self.head
        self.X[i], self.X2[i], self.A[i], self.R[i], self.T[i] = x, x2, a, r, terminal
        self.A2[i] = -1 if a2 is None else a2
        self.head = (i + 1) % self.capacity
        self.n = min(self.n + 1, self.capacity)
        return i

    _ARRAYS = ("X", "X2", "A", "A2", "R", "T")

    def get_state(self) -> dict:
        return {**{k: getattr(self, k).copy() for k in self._ARRAYS},
                "n": int(self.n), "head": int(self.head)}

    def set_state(self, state: dict) -> None:
        """Restore get_state() output (shapes were checked against this store's)."""
        n, head = int(state["n"]), int(state["head"])
        if not (0 <= n <= self.capacity and 0 <= head < self.capacity):
            raise ValueError(f"agent.memory: {n} transitions at slot {head} do not fit "
                             f"a store of {self.capacity}")
        for k in self._ARRAYS:
            getattr(self, k)[...] = state[k]
        self.n, self.head = n, head

    def targets(self, Q, Q2, kappa: float, gamma: float, sarsa: bool) -> np.ndarray:
        """Eq. 1 for every stored transition: Q(s,a) + kappa [R + gamma Q(s', a') - Q(s,a)].

        Q, Q2: (n, n_actions) Q values of the current network at s and s' of the n stored
        transitions (in slot order).  a' is the greedy next action, or with sarsa the next
        action taken (greedy where none was taken).
        """
        n = self.n
        rows = np.arange(n)
        q_sa = Q[rows, self.A[:n]]
        if sarsa:
            a2 = np.where(self.A2[:n] >= 0, self.A2[:n], Q2.argmax(1))
            q_next = Q2[rows, a2]
        else:
            q_next = Q2.max(1)
        return eq1_target(q_sa, self.R[:n], q_next, kappa, gamma, self.T[:n])
