"""A run configuration's environment and agent, and a checkpoint's agent restored into
it after checking that the checkpoint is the run's own and fits it."""

from __future__ import annotations

from ..learn.agents import make_agent
from ..learn.learners import STRUCTURAL_AGENT
from ..world.robot import beam_angles
from ..world.scenario import load_scenario
from .rundir import RunDir, RunError


def make_env(cfg: dict, scenario=None):
    from ..world.task import env_kwargs, load

    sc = scenario if scenario is not None else load_scenario(cfg["scenario"])
    return load(sc, seed=cfg["seed"], **env_kwargs(cfg["env"]))


def build_agent(cfg: dict):
    e = cfg["env"]
    return make_agent(cfg["algo"], cfg["agent"], beam_angles(e["n_beams"], e["fov"]), e["cutoff"],
                      cfg["seed"])


# Settings that fix the shape of an agent's learned state: an agent can only start from
# another run's agent when these agree.
STRUCTURAL = {
    "env": ("n_beams", "fov", "cutoff"),
    "agent": STRUCTURAL_AGENT,
}


def restore_agent(cfg: dict, state: dict, where):
    """A fresh agent for `cfg` holding a checkpoint's agent state (RunError if it does not
    fit: another algorithm, other structural settings or array shapes)."""
    agent = build_agent(cfg)
    try:
        agent.set_state(state["agent"])
    except (ValueError, TypeError, KeyError, IndexError, AttributeError, OverflowError) as e:
        raise RunError(f"{where}: its agent does not fit this run's configuration: "
                       f"{' '.join(str(e).split())[:240]}") from None
    return agent


def check_checkpoint(run: RunDir, cfg: dict, state: dict) -> None:
    """Refuse a checkpoint that was not written by this run (its configuration and
    scenario must be the run's; the agent's shapes are checked by restore_agent)."""
    where = run.checkpoint_path if run.checkpoint_path.exists() else run.legacy_checkpoint_path
    saved = state["config"]
    if saved.get("algo") != cfg["algo"]:
        raise RunError(f"{where}: holds a {saved.get('algo')!r} run's state, this run trains "
                       f"{cfg['algo']}")
    for key, value in cfg.items():
        if key == "episodes" or key not in saved:
            continue
        if isinstance(value, dict):
            other = saved[key] if isinstance(saved[key], dict) else {}
            for k, v in value.items():
                if k in other and other[k] != v:
                    raise RunError(f"{where}: written by a run with {key}.{k} = {other[k]!r}, "
                                   f"this run has {v!r}; it is not this run's checkpoint")
        elif saved[key] != value:
            raise RunError(f"{where}: written by a run with {key} = {saved[key]!r}, this run "
                           f"has {value!r}; it is not this run's checkpoint")
    info = run.scenario_info()
    digest = state.get("scenario_sha256")
    if info is not None and digest is not None and digest != info["sha256"]:
        raise RunError(f"{where}: written for another scenario file than the run's "
                       f"{run.scenario_path.name}")
