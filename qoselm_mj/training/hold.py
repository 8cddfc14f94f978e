"""[train] hold_greedy (beyond the paper): a run's model is the last agent whose greedy
evaluation reached the goal, while learning goes on.

Stable-Baselines3's answer to a policy that gets worse with more training is an evaluation
during training that keeps the best model (``EvalCallback(best_model_save_path=...)``).  A
run already evaluates: after each training episode, one greedy episode of the learning agent
(the *candidate*).  With this option, a candidate that reaches the goal becomes the *held*
model (a copy of the agent as it is then); a candidate that does not, while a model is
held, is replaced in that episode's greedy evaluation by the held model, whose episode is
the one recorded (metrics.csv's greedy columns, the greedy trajectory; ``greedy_held`` = 1).
`evaluate`, `render` and `report` drive the held model; ``init_from`` and ``--resume``
continue from the learning agent, which the option never touches.  The task's random state
is put back after the held model's episode, so the training episodes are those of the same
run without the option.  Only where every episode has the same arena (not with
``random_obstacles``): a success in one arena says nothing about the next.
"""

from __future__ import annotations

import copy

from ..learn.envs import RobotDmEnv
from ..learn.learners import play_episode
from .rollout import Rollout


class GreedyHold:
    """The held model of a run: None until a candidate's greedy evaluation succeeds."""

    def __init__(self, agent=None):
        self.agent = agent
        self._state = None  # the held model's get_state(), taken once per held model

    def evaluation(self, learner, candidate):
        """The episode's greedy evaluation: (its rollout, whether the held model drove it).

        candidate: the learning agent's greedy Episode (learner.run_episode's info.greedy),
        played right after the end-of-episode refit on learner.env, the run's dm_env."""
        if candidate.outcome == "success":
            self.agent = copy.deepcopy(learner.agent)
            self._state = None
            return candidate.record, False
        if self.agent is None:
            return candidate.record, False
        env = learner.env
        random = env.task.random
        before = random.get_state()
        held = play_episode(RobotDmEnv(env), self.agent, learn=False, greedy=True,
                            recorder=Rollout())
        random.set_state(before)  # the next training episode starts as it would have
        return held.record, True

    def state(self) -> dict:
        """The checkpoint's entries for the held model (none while nothing is held).  A held
        model only drives greedy episodes, which change no state, so its state is taken
        once, not at every episode's checkpoint."""
        if self.agent is None:
            return {}
        if self._state is None:
            self._state = {"held_agent": self.agent.get_state()}
        return self._state
