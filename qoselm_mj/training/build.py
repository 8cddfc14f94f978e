"""A run configuration's environment and agent, and a checkpoint's agent restored into
it after checking that the checkpoint is the run's own and fits it."""

from __future__ import annotations

from ..learn.agents import make_agent
from ..learn.learners import STRUCTURAL_AGENT
from ..world.robot import beam_angles
from ..world.scenario import load_scenario
from .rundir import RunDir, RunError


def make_env(cfg: dict, scenario=None):
    from ..world.options import EnvOptions
    from ..world.task import load

    sc = scenario if scenario is not None else load_scenario(cfg["scenario"])
    return load(sc, seed=cfg["seed"], options=EnvOptions.of(cfg["env"]))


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


def restore_agent(cfg: dict, state: dict, where, key: str = "agent"):
    """A fresh agent for `cfg` holding a checkpoint's agent state, state[key] ("agent", or
    "held_agent": [train] hold_greedy's held model); RunError if it does not fit: another
    algorithm, other structural settings or array shapes."""
    agent = build_agent(cfg)
    try:
        agent.set_state(state[key])
    except (ValueError, TypeError, KeyError, IndexError, AttributeError, OverflowError) as e:
        raise RunError(f"{where}: its {key} does not fit this run's configuration: "
                       f"{' '.join(str(e).split())[:240]}") from None
    return agent


def _same(a, b) -> bool:
    """Equal settings (a crafted checkpoint's value may be an array or another type:
    different, never an error)."""
    import numpy as np

    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return False
    if isinstance(a, (list, tuple)) or isinstance(b, (list, tuple)):
        return (isinstance(a, (list, tuple)) and isinstance(b, (list, tuple))
                and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b)))
    if isinstance(a, dict) or isinstance(b, dict):
        return isinstance(a, dict) and isinstance(b, dict) and a.keys() == b.keys() \
            and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, bool) != isinstance(b, bool) or isinstance(a, str) != isinstance(b, str):
        return False
    try:
        return bool(a == b)
    except (TypeError, ValueError):
        return False


def check_checkpoint(run: RunDir, cfg: dict, state: dict) -> None:
    """Refuse a checkpoint that was not written by this run (its configuration and
    scenario must be the run's; the agent's shapes are checked by restore_agent)."""
    where = run.checkpoint_file
    saved = state["config"]
    if not _same(saved.get("algo"), cfg["algo"]):
        raise RunError(f"{where}: holds a {repr(saved.get('algo'))[:40]} run's state, this "
                       f"run trains {cfg['algo']}")
    for key, value in cfg.items():
        if key == "episodes" or key not in saved:
            continue
        if isinstance(value, dict):
            other = saved[key] if isinstance(saved[key], dict) else {}
            for k, v in value.items():
                if k in other and not _same(other[k], v):
                    raise RunError(f"{where}: written by a run with {key}.{k} = "
                                   f"{repr(other[k])[:40]}, this run has {v!r}; it is not "
                                   f"this run's checkpoint")
        elif not _same(saved[key], value):
            raise RunError(f"{where}: written by a run with {key} = {repr(saved[key])[:40]}, "
                           f"this run has {value!r}; it is not this run's checkpoint")
    info = run.scenario_info()
    digest = state.get("scenario_sha256")
    if digest is not None and not isinstance(digest, str):
        raise RunError(f"{where}: damaged checkpoint: scenario_sha256 is not a string")
    if info is not None and digest is not None and digest != info["sha256"]:
        raise RunError(f"{where}: written for another scenario file than the run's "
                       f"{run.scenario_path.name}")


def check_progress(run: RunDir, state: dict) -> None:
    """Refuse a checkpoint holding fewer episodes than the run's status.json says were
    done (status.json is written after the checkpoint, never ahead of it)."""
    where = run.checkpoint_file
    done = 0
    if run.status_path.is_file() and not run.status_path.is_symlink():
        try:
            done = run.status()["episodes_done"]
        except RunError:  # a damaged status.json is said where it is read
            pass
    if done > len(state["rows"]):  # status.json is written after the checkpoint, never ahead
        raise RunError(f"{where}: damaged checkpoint: it holds {len(state['rows'])} "
                       f"episodes, {run.status_path.name} says {done} were done")
