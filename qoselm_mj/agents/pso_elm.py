"""PSO-ELM (paper sec. 2.6, Fig. 5): Q-learning whose Q(s, .) is a batch ELM with input
weights and hidden biases chosen by particle swarm optimisation.

During an episode the agent acts epsilon-greedily on the current ELM and stores the
transitions.  After each training episode it refits (Steps 1-7 of sec. 2.6):

* regression targets for the stored transitions follow eq. 1 with the current network,
  y = Q(s,a) + kappa [R + gamma Q(s', a') - Q(s,a)]  (a' greedy, or the next action taken);
* a particle codes the input weights and hidden biases (Step 3: d x L + L values in
  [-weight_bound, weight_bound]); its fitness is the validation RMSE of the ELM whose output
  weights are solved by ridge least squares (eq. 6) on the training part of the
  experience, one output per action on that action's samples;
* the swarm (eq. 2-3, c1 = c2 = 2, inertia 0.9 -> 0.4) runs U_max iterations, warm-started
  from the current network and the previous swarm's personal bests;
* the best particle becomes the network, with output weights refit on all samples.

`pso_rounds` swarm searches run per refit; then `fit_rounds` cheap rounds of fitted Q
iteration (targets from the network just fitted, output weights again, hidden layer kept).
"""

from __future__ import annotations

import numpy as np

from ..elm import (activation_function, hidden_layer, make_pso_elm_objective,
                   output_weights_per_output, pack_weights, unpack_weights)
from ..pso import ParticleSwarm
from .base import Agent
from .features import FeatureMap
from .memory import TransitionStore


class PSOELMAgent(Agent):
    algo = "pso-elm"

    def __init__(self, cfg: dict, beam_angles, cutoff: float, seed: int):
        super().__init__(cfg, seed)
        self.features = FeatureMap(cfg["features"], beam_angles, cutoff, cfg["n_sectors"],
                                   cfg["sector_span"], cfg["near"])
        self.d = self.features.n_features
        self.L = int(cfg["n_hidden"])
        self.alpha = float(cfg["alpha"])
        self.S = activation_function(cfg["activation"])
        bound = float(cfg["weight_bound"])
        self.W = self.rng.uniform(-bound, bound, (self.d, self.L))
        self.b = self.rng.uniform(-bound, bound, self.L)
        self.beta = np.zeros((self.L, self.n_actions))
        self.q_offset = float(cfg["q_offset"])
        self.sarsa = cfg["target"] == "sarsa"
        self.memory = TransitionStore(cfg["max_samples"], self.d)
        self.is_val = np.zeros(self.memory.capacity, bool)  # held out for the fitness
        self.swarm_positions = None  # personal bests carried to the next refit
        self.last_fit = {}
        self._steps_at_refit = 0

    def apply_config(self, cfg: dict) -> None:
        super().apply_config(cfg)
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

    @property
    def n(self) -> int:
        return len(self.memory)

    def end_episode(self) -> dict:
        if self.n:
            self.record_td_error(self._episode_td_errors())
        stats = self.refit() if self.n else {}
        return {**stats, **super().end_episode()}

    def _episode_td_errors(self) -> np.ndarray:
        """TD errors of this episode's transitions under the network that chose them."""
        mem = self.memory
        k = min(self.steps - self._steps_at_refit, mem.n)
        self._steps_at_refit = self.steps
        idx = (mem.head - 1 - np.arange(k)) % mem.capacity
        Q = self._h(mem.X[idx]) @ self.beta + self.q_offset
        Q2 = self._h(mem.X2[idx]) @ self.beta + self.q_offset
        rows = np.arange(k)
        a2 = mem.A2[idx]
        q_next = Q2.max(1) if not self.sarsa else Q2[rows, np.where(a2 >= 0, a2, Q2.argmax(1))]
        q_next = np.where(mem.T[idx], 0.0, q_next)
        return mem.R[idx] + self.gamma * q_next - Q[rows, mem.A[idx]]

    # -- refit (sec. 2.6) -------------------------------------------------------------------------

    def targets(self, W, b, beta) -> np.ndarray:
        """Eq. 1 targets (offset removed) for all stored transitions under network (W, b, beta)."""
        off = self.q_offset

        def q_of(X):
            return hidden_layer(X, W, b, self.S) @ beta + off

        return self.memory.targets(q_of, self.kappa, self.gamma, self.sarsa) - off

    def refit(self) -> dict:
        """Steps 1-7 of sec. 2.6 on the stored experience, then fitted-Q rounds."""
        cfg = self.cfg
        mem = self.memory
        n = mem.n
        X = mem.X[:n]
        val = self.is_val[:n]
        if val.all() or not val.any():  # too few samples for a split: use them all for both
            tr = va = np.ones(n, bool)
        else:
            tr, va = ~val, val
        A = mem.A[:n]
        history = []
        for r in range(int(cfg["pso_rounds"])):
            y = self.targets(self.W, self.b, self.beta)
            objective = make_pso_elm_objective(
                X[tr], y[tr], X[va], y[va], self.L, cfg["activation"],
                self.alpha, outputs_train=A[tr], outputs_val=A[va], n_outputs=self.n_actions)
            bound = float(cfg["weight_bound"])
            swarm = ParticleSwarm(
                n_particles=int(cfg["n_particles"]), c1=cfg["c1"], c2=cfg["c2"],
                inertia=(cfg["inertia_start"], cfg["inertia_end"]), bounds=(-bound, bound),
                max_iter=int(cfg["pso_iterations"]), random_state=self.rng)
            init = [pack_weights(self.W, self.b)]
            if self.swarm_positions is not None:
                init += list(self.swarm_positions[: int(cfg["n_particles"]) - 1])
            res = swarm.minimize(objective, self.d * self.L + self.L, init_positions=np.array(init))
            self.swarm_positions = swarm.pbest_positions
            W, b = unpack_weights(res.best_position, self.d, self.L)
            self.W, self.b = W.copy(), b.copy()
            # Step 7: the optimal network, output weights from all the experience.
            self.beta = output_weights_per_output(
                hidden_layer(X, self.W, self.b, self.S), A, y, self.n_actions, self.alpha)
            history.append(float(res.best_cost))
        # Fitted Q iteration with the chosen hidden layer: targets from the network just
        # fitted, output weights again (cheap: no swarm).
        H = hidden_layer(X, self.W, self.b, self.S)
        for _ in range(int(cfg["fit_rounds"])):
            y = self.targets(self.W, self.b, self.beta)
            self.beta = output_weights_per_output(H, A, y, self.n_actions, self.alpha)
        self.last_fit = {"fitness": history, "samples": n}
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
                "steps_at_refit": int(self._steps_at_refit)}

    def _set_learned_state(self, state: dict) -> None:
        from .base import check_rows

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
