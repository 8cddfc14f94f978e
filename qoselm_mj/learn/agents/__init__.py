"""Agents: one small protocol (see base.Agent) and the paper's three learners.

    td        tabular Q/TD learning, the paper's baseline (eq. 1)
    q-oselm   Q-learning with an online-sequential ELM (sec. 2.5)
    pso-elm   Q-OSELM's learner with a swarm-chosen hidden layer (sec. 3, sec. 2.6)
    pso-elm-batch  a PSO-optimised batch ELM refitted after each episode (sec. 2.6)
    q-oselm-loo    beyond the paper: Q-OSELM on 256 nodes, ridge term chosen by PRESS
    q-oselm-ensemble  beyond the paper: Q-OSELMs on different random layers, deep exploration
"""

from ...world.actions import ACTION_SETS, ActionSet
from .base import Agent


def make_agent(algo: str, agent_cfg: dict, beam_angles, cutoff: float, seed: int, inputs=None,
               actions=None):
    """Build the agent named `algo` from the [agent] section of a resolved config.

    inputs: what the agent reads of an observation instead of the robot's sensed state (for
    another environment): a feature map (callable, with n_features) for the ELM learners, a
    discretiser (callable, with n_states) for td; None for the robot task.  actions:
    another action set (len() and command(i)); None for the robot's [agent] actions."""
    if algo == "td":
        from .td import TDAgent

        return TDAgent(agent_cfg, beam_angles, cutoff, seed, inputs, actions)
    if algo == "q-oselm":
        from .q_oselm import QOSELMAgent

        return QOSELMAgent(agent_cfg, beam_angles, cutoff, seed, inputs, actions)
    if algo == "q-oselm-loo":
        from .q_loo import QOSELMLOOAgent

        return QOSELMLOOAgent(agent_cfg, beam_angles, cutoff, seed, inputs, actions)
    if algo == "q-oselm-ensemble":
        from .q_ensemble import QOSELMEnsembleAgent

        return QOSELMEnsembleAgent(agent_cfg, beam_angles, cutoff, seed, inputs, actions)
    if algo == "pso-elm":
        from .pso_elm import PSOELMAgent

        return PSOELMAgent(agent_cfg, beam_angles, cutoff, seed, inputs, actions)
    if algo == "pso-elm-batch":
        from .pso_elm import PSOELMBatchAgent

        return PSOELMBatchAgent(agent_cfg, beam_angles, cutoff, seed, inputs, actions)
    raise ValueError(f"unknown algorithm {algo!r}")


__all__ = ["ACTION_SETS", "ActionSet", "Agent", "make_agent"]
