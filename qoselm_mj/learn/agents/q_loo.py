"""Q-OSELM-LOO (beyond the paper): Q-OSELM on a large random hidden layer whose ridge term is
chosen by closed-form leave-one-out error at every refit (OP-ELM's PRESS statistic).

The paper's Q-OSELM fits Q on 32 random sigmoid nodes with a fixed ridge term.  Few nodes
rank close action values coarsely; many nodes with a fixed small ridge term over-fit the
few samples of a rarely taken action.  This learner keeps everything of Q-OSELM (the
online-sequential step of eq. 16 and 20 after every control step, eq. 1 targets, the
end-of-episode refit on the stored transitions, the frozen target network) and changes
two things:

* the hidden layer is large (``n_hidden`` = 256 by default);
* before each refit, the ridge term alpha of eq. 7 (``(H'H + alpha I)^-1 H'T``) is chosen
  on a log grid (``loo_alpha_min`` .. ``loo_alpha_max``, ``loo_alphas`` values) by the
  leave-one-out error of the refit's eq. 1 targets, summed over the actions' outputs.
  For ridge regression it is exact in closed form (Allen's PRESS, used by OP-ELM, Miche et
  al. 2010): with the hat matrix ``S = H (H'H + alpha I)^-1 H'`` the leave-one-out
  residual of sample i is ``(y_i - (S y)_i) / (1 - S_ii)``.  One eigendecomposition
  ``H'H = V diag(s) V'`` per action gives every alpha of the grid from one product
  ``U = H V`` (`press_errors`).

The chosen alpha also becomes the ridge term of the online steps until the next refit (the
refit leaves P = (H'H + alpha I)^-1, from which eq. 16 continues).  It is part of the saved
state, and reported in the episode's statistics (``alpha``).
"""

from __future__ import annotations

import numpy as np

from .q_oselm import QOSELMAgent


def press_errors(H, y, alphas) -> np.ndarray:
    """Leave-one-out (PRESS) sum of squared errors of ridge regression of y on H, for each
    ridge term in `alphas` (closed form, no refits).

    Ridge: beta = (H'H + alpha I)^-1 H'y, hat matrix S = H (H'H + alpha I)^-1 H'.  With the
    eigendecomposition H'H = V diag(s) V' and U = H V, S = U diag(1 / (s + alpha)) U', so
    (S y)_i = sum_j U_ij (U'y)_j / (s_j + alpha) and S_ii = sum_j U_ij^2 / (s_j + alpha);
    the leave-one-out residual is (y_i - (S y)_i) / (1 - S_ii) (Allen 1974).
    Returns an array of len(alphas).
    """
    H = np.asarray(H, np.float64)
    y = np.asarray(y, np.float64).reshape(-1)
    if len(H) < H.shape[1]:  # fewer samples than nodes: the thin SVD H = W diag(d) V'
        W, d, _ = np.linalg.svd(H, full_matrices=False)  # gives U = H V = W diag(d)
        s, U = d * d, W * d  # (the directions with s = 0 add nothing to S)
    else:
        s, V = np.linalg.eigh(H.T @ H)
        s = np.maximum(s, 0.0)
        U = H @ V
    inv = 1.0 / (s[:, None] + np.asarray(alphas, np.float64)[None, :])  # (L, A)
    fitted = U @ ((U.T @ y)[:, None] * inv)  # (n, A)
    lev = (U * U) @ inv  # (n, A): S_ii
    r = (y[:, None] - fitted) / np.maximum(1.0 - lev, 1e-12)
    return np.einsum("ia,ia->a", r, r)


class QOSELMLOOAgent(QOSELMAgent):
    algo = "q-oselm-loo"

    def __init__(self, cfg, beam_angles, cutoff, seed, features=None, actions=None):
        super().__init__(cfg, beam_angles, cutoff, seed, features, actions)
        self.loo_alpha = float(cfg["alpha"])  # the ridge term in use (the last refit's)

    def _take_scalars(self, cfg: dict) -> None:
        super()._take_scalars(cfg)
        # 0 < min <= max and at least one value (learn.options)
        lo, hi, n = float(cfg["loo_alpha_min"]), float(cfg["loo_alpha_max"]), int(cfg["loo_alphas"])
        self.alpha_grid = np.geomspace(lo, hi, n) if n > 1 else np.array([lo])

    def choose_alpha(self, H, H2) -> float:
        """The grid's ridge term with the least leave-one-out error of the current eq. 1
        targets (summed over the actions' outputs); ties go to the larger alpha."""
        y = self.stored_targets(H, H2)
        a = self.memory.A[:len(H)]
        total = np.zeros(len(self.alpha_grid))
        for k in range(self.n_actions):
            m = np.flatnonzero(a == k)
            if len(m) > 1:
                total += press_errors(H[m], y[m], self.alpha_grid)
        best = np.flatnonzero(total <= total.min() * (1 + 1e-12))
        return float(self.alpha_grid[best[-1]])

    def refit_from_storage(self) -> None:
        """Choose alpha by PRESS (choose_alpha), then Q-OSELM's refit with it."""
        mem = self.memory
        n = mem.n
        H, H2 = self.hidden(mem.X[:n]), self.hidden(mem.X2[:n])
        self.loo_alpha = self.choose_alpha(H, H2)
        for o in self.outputs:
            o.set_alpha(self.loo_alpha)
        super().refit_from_storage()

    def end_episode(self) -> dict:
        stats = super().end_episode()
        return {**stats, "alpha": self.loo_alpha}

    def _learned_state(self) -> dict:
        return {**super()._learned_state(), "loo_alpha": float(self.loo_alpha)}

    def _set_learned_state(self, state: dict) -> None:
        super()._set_learned_state(state)
        a = float(state["loo_alpha"])
        if not (np.isfinite(a) and a > 0):
            raise ValueError(f"agent.loo_alpha: expected a positive ridge term, got {a!r}")
        self.loo_alpha = a
        for o in self.outputs:
            o.set_alpha(a)

    def apply_config(self, cfg: dict) -> None:
        super().apply_config(cfg)  # sets the configured alpha; the chosen one stays in use
        for o in self.outputs:
            o.set_alpha(self.loo_alpha)


__all__ = ["QOSELMLOOAgent", "press_errors"]
