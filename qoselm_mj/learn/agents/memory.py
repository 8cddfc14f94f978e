"""The stored experience of the ELM learners and its eq. 1 regression targets.

Both Q-OSELM (its end-of-episode refit) and PSO-ELM (its swarm fitness) keep the
transitions they saw, as feature vectors, and recompute eq. 1 targets for all of them
with the current network.
"""

from __future__ import annotations

import numpy as np

from .base import eq1_target, next_q


class TransitionStore:
    """A ring buffer of (x, a, r, x', terminal, a') with feature vectors x; the oldest go first."""

    def __init__(self, capacity: int, n_features: int, track_success: bool = False):
        self.capacity = int(capacity)
        self.X = np.zeros((self.capacity, n_features))
        self.X2 = np.zeros((self.capacity, n_features))
        self.A = np.zeros(self.capacity, np.int64)
        self.A2 = np.full(self.capacity, -1, np.int64)  # -1: no next action (terminal)
        self.R = np.zeros(self.capacity)
        self.T = np.zeros(self.capacity, bool)
        self.E = np.zeros(self.capacity, bool)  # the last transition of its episode
        self.n = 0  # transitions held (<= capacity)
        self.head = 0  # the slot the next one goes to
        self._earned = None  # earned(): (its key, the returns) until the store changes
        # return_floor "success" only: S marks the transitions of episodes that reached the
        # goal (end_episode(success=True)); None otherwise, so the state tree stays as it was.
        self.S = None
        self._open = 0  # transitions added since the last end_episode (the running episode)
        self.track_success(track_success)

    def track_success(self, on: bool) -> None:
        """Keep (on) or drop the per-transition success marks S; marks start False."""
        if on and self.S is None:
            self.S = np.zeros(self.capacity, bool)
        elif not on:
            self.S = None
        self._earned = None

    def __len__(self):
        return self.n

    def add(self, x, a, r, x2, terminal, a2) -> int:
        """Store one transition; returns the slot it went to."""
        i = self.head
        self._earned = None
        self.X[i], self.X2[i], self.A[i], self.R[i], self.T[i] = x, x2, a, r, terminal
        self.A2[i] = -1 if a2 is None else a2
        self.E[i] = False
        if self.S is not None:
            self.S[i] = False
        self._open += 1
        self.head = (i + 1) % self.capacity
        self.n = min(self.n + 1, self.capacity)
        return i

    def end_episode(self, success: bool = False) -> None:
        """Mark the newest transition as its episode's last (for lambda-returns) and, when
        success marks are kept, the episode's stored transitions as reaching the goal."""
        if self.n:
            self.E[(self.head - 1) % self.capacity] = True
        if self.S is not None and success:
            k = min(self._open, self.n)
            self.S[(self.head - 1 - np.arange(k)) % self.capacity] = True
        self._open = 0
        self._earned = None

    def chronological(self) -> np.ndarray:
        """Slots of the stored transitions, oldest first."""
        if self.n < self.capacity:
            return np.arange(self.n)
        return np.roll(np.arange(self.capacity), -self.head)

    _ARRAYS = ("X", "X2", "A", "A2", "R", "T", "E")

    def get_state(self) -> dict:
        return {**{k: getattr(self, k).copy() for k in self._ARRAYS},
                **({} if self.S is None else {"S": self.S.copy()}),
                "n": int(self.n), "head": int(self.head)}

    def set_state(self, state: dict) -> None:
        """Restore get_state() output (shapes were checked against this store's)."""
        n, head = int(state["n"]), int(state["head"])
        if not (0 <= n <= self.capacity and 0 <= head < self.capacity):
            raise ValueError(f"agent.memory: {n} transitions at slot {head} do not fit "
                             f"a store of {self.capacity}")
        for k in self._ARRAYS:
            getattr(self, k)[...] = state[k]
        if self.S is not None:
            self.S[...] = state["S"] if "S" in state else False
        self.n, self.head = n, head
        self._open = 0
        self._earned = None

    def targets(self, Q, Q2, kappa: float, gamma: float, sarsa: bool,
                trace_lambda: float = 0.0, return_floor: str = "none") -> np.ndarray:
        """Eq. 1 for every stored transition: Q(s,a) + kappa [R + gamma Q(s', a') - Q(s,a)].

        Q, Q2: (n, n_actions) Q values of the current network at s and s' of the n stored
        transitions (in slot order).  a' is the greedy next action, or with sarsa the next
        action taken (greedy where none was taken).  trace_lambda > 0 (an option beyond the
        paper) replaces R + gamma Q(s', a') by the lambda-return over the stored episode
        (lambda_returns).  return_floor "terminal" or "any" (beyond the paper) raises each
        target to the discounted return its episode earned from there on where that is
        higher (return_floor); "auto" is "any" while no stored reward is negative (a cut
        episode's return so far is then a lower bound), else "terminal"; "success" only
        episodes that reached the goal (marked by end_episode(success=True)).
        """
        n = self.n
        q_sa = Q[np.arange(n), self.A[:n]]
        q_next = next_q(Q2, self.A2[:n], sarsa)
        if trace_lambda > 0.0:
            G = np.empty(n)
            o = self.chronological()
            G[o] = lambda_returns(self.R[o], self.T[o], self.E[o], q_next[o], gamma, trace_lambda)
            y = q_sa + kappa * (G - q_sa)
        else:
            y = eq1_target(q_sa, self.R[:n], q_next, kappa, gamma, self.T[:n])
        if return_floor != "none":
            y = np.fmax(y, self.earned(gamma, return_floor))  # NaN (unknown) keeps eq. 1's
        return y

    def earned(self, gamma: float, return_floor: str) -> np.ndarray:
        """earned_returns of the stored transitions (slot order) under return_floor; kept
        until the store changes, as a refit's rounds all use the same (they depend on the
        rewards and episode ends only, not on Q)."""
        key = (float(gamma), return_floor)
        if self._earned is None or self._earned[0] != key:
            n = self.n
            cut_ok = return_floor == "any" or (return_floor == "auto"
                                               and not (self.R[:n] < 0).any())
            floor = np.empty(n)
            o = self.chronological()
            floor[o] = earned_returns(self.R[o], self.T[o], self.E[o], gamma, cut_ok=cut_ok)
            if return_floor == "success":
                if self.S is None:
                    raise ValueError("return_floor 'success' needs a store that keeps "
                                     "success marks (track_success)")
                floor[~self.S[:n]] = np.nan
            self._earned = (key, floor)
        return self._earned[1]


def earned_returns(R, T, E, gamma: float, cut_ok: bool = False) -> np.ndarray:
    """The discounted return each stored transition's episode earned from it on,
    G_t = R_t + gamma G_{t+1} (transitions in chronological order; beyond the paper).

    It is the self-imitation lower bound of Q (Oh et al. 2018, "Self-Imitation Learning"):
    in a deterministic task, taking a_t at s_t and then what the episode did earns G_t, so
    Q*(s_t, a_t) >= G_t.  Known only for an episode that ended in a terminal transition (T);
    NaN for one that was cut (a time limit, learn()'s step budget: the return after the cut
    is unknown) unless cut_ok (right when no reward is negative, e.g. CartPole's +1 a step),
    and for transitions after the last episode end (a running episode).  An episode whose
    first transitions left the ring buffer still has its later returns.
    """
    from scipy.signal import lfilter

    R = np.asarray(R, float)
    T = np.asarray(T, bool)
    ends = np.flatnonzero(np.asarray(E, bool) | T)
    G = np.full(len(R), np.nan)
    start = 0
    for e in ends:
        if T[e] or cut_ok:
            G[start:e + 1] = lfilter([1.0], [1.0, -gamma], R[start:e + 1][::-1])[::-1]
        start = e + 1
    return G


def lambda_returns(R, T, E, v_next, gamma: float, lam: float) -> np.ndarray:
    """Peng's Q(lambda) returns over transitions in chronological order (beyond the paper).

    G_t = R_t + gamma [(1 - lam) V(s_{t+1}) + lam G_{t+1}], with no future after a terminal
    transition (T) and G = R + gamma V(s') at the last transition of an episode (E) or of
    the store.  lam = 0 is eq. 1's one-step target R + gamma V(s'); lam = 1 the discounted
    return of the episode, bootstrapped only where it was cut.  V(s') = max_a' Q(s', a')
    (or the SARSA choice).  One linear recursion per episode (scipy's lfilter).
    """
    from scipy.signal import lfilter

    R = np.asarray(R, float)
    live = ~np.asarray(T, bool)
    a = R + gamma * np.where(live, (1.0 - lam) * v_next, 0.0)
    ends = np.asarray(E, bool) | ~live
    if len(ends):
        ends[-1] = True
    last = np.flatnonzero(ends)
    a[last] = R[last] + gamma * np.where(live[last], v_next[last], 0.0)
    G = np.empty_like(a)
    start = 0
    c = gamma * lam
    for e in last:
        seg = a[start:e + 1]
        G[start:e + 1] = lfilter([1.0], [1.0, -c], seg[::-1])[::-1]
        start = e + 1
    return G
