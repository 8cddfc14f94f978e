"""A run directory made to hold a finished run of one configuration: a finished run of it
is reused, an unfinished one resumed, anything else trained anew (`qoselm-mj demo`, and
every run of `reproduce`, `sweep` and `bench sweep` through experiments.runs).

    action = ensure_run(cfg, "runs/demo")   # "reused", "resumed" or "created"
"""

from __future__ import annotations

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from ..config import to_toml
from .rundir import RunDir, RunError

ACTIONS = {"finished": "reused", "unfinished": "resumed", "other": "created",
           "none": "created"}


def as_saved(cfg: dict) -> dict:
    """`cfg` as a run's config.toml gives it back (RunDir.load_config): TOML's types, so a
    resolved configuration compares equal to the saved one."""
    return tomllib.loads(to_toml(cfg))


def run_state(run: RunDir, cfg: dict) -> str:
    """What `run` holds for `cfg`: "finished" or "unfinished" (a run of these settings),
    "other" (a run of other settings) or "none" (no run).  A damaged run directory raises
    RunError (or OSError) as RunDir does."""
    if not run.is_run():
        return "none"
    if run.load_config() != as_saved(cfg):
        return "other"
    return "finished" if run.status().get("complete") else "unfinished"


def ensure_run(cfg: dict, out, *, replace: bool = False, quiet: bool = False,
               reads: dict | None = None, announce=None) -> str:
    """Reuse, resume or create the run directory `out` for `cfg`; returns the action
    taken: "reused", "resumed" or "created".

    A run of other settings in `out` is a RunError, unless replace=True: then it is
    trained anew in its place (train's force: only the project's files are deleted).
    reads: where to read the files `cfg` names (a worker's copies, experiments.executor;
    see train).  announce(action) is called before any training starts.
    """
    from .train import train

    state = run_state(RunDir(out), cfg)
    if state == "other" and not replace:
        raise RunError(f"{out}: holds a run with other settings; use --out elsewhere")
    action = ACTIONS[state]
    if announce is not None:
        announce(action)
    if action == "resumed":
        train(cfg, out, resume=True, quiet=quiet, reads=reads)
    elif action == "created":
        train(cfg, out, force=replace, quiet=quiet, reads=reads)
    return action
