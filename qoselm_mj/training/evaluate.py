"""Greedy episodes with a run's saved agent (no exploration, no learning), possibly in
another scenario: `SavedAgent` (also behind render's and the viewer's replays) and
`qoselm-mj evaluate`.

    qoselm-mj evaluate runs/q-oselm_paper_fig7_s0 --scenario paper_pso10
"""

from __future__ import annotations

import json

import numpy as np

from .. import argtypes
from ..learn.learners import one_blas_thread
from ..world.scenario import load_scenario
from .build import check_checkpoint, check_progress, make_env, restore_agent
from .rollout import Rollout, episode_metrics, run_episode
from .rundir import RunDir, RunError
from .train import TrainError


class SavedAgent:
    """The agent saved in a run's checkpoint (checked: written by this run, fitting its
    configuration), for greedy episodes: no exploration, no learning.  A run trained with
    [train] hold_greedy is driven by its held model (training.hold; `held` says so).

        saved = SavedAgent("runs/q-oselm_paper_fig7_s0")
        ro = saved.rollout(saved.env(load_scenario("paper_pso10"), start_noise=0.1))
    """

    def __init__(self, run):
        self.run = run if isinstance(run, RunDir) else RunDir(run)
        self.cfg = self.run.load_config()
        if self.cfg.get("algo") == "dqn":  # dqn.run_dqn records episodes, not the network
            raise RunError(f"{self.run.path}: a DQN run keeps no checkpoint (its network is "
                           f"not saved), so its agent cannot drive again; its stored "
                           f"episodes can be replayed (render --episode N|best|last)")
        state = self.run.load_checkpoint()
        if state is None:
            raise RunError(f"{self.run.path}: no checkpoint (the run has not finished an "
                           f"episode)")
        check_checkpoint(self.run, self.cfg, state)
        self.agent = restore_agent(self.cfg, state, self.run.checkpoint_file)
        held = state.get("held_agent")  # [train] hold_greedy: the run's model is the held one
        train = self.cfg.get("train")
        self.held = (held is not None and isinstance(train, dict)
                     and train.get("hold_greedy") is True)
        if self.held:
            self.agent = restore_agent(self.cfg, state, self.run.checkpoint_file, "held_agent")
        check_progress(self.run, state)
        self.trained_episodes = len(state["rows"])

    @property
    def scenario(self):
        """The run's own copy of its scenario (checked against its sha256; for a run from
        before runs kept their scenario, the configuration's)."""
        return self.run.load_scenario(fallback=self.cfg["scenario"])

    def env(self, scenario=None, **settings):
        """A new environment of the run's configuration in `scenario` (default: the run's
        own), with [env] `settings` changed (start_noise=0.1, time_limit=60.0, ...)."""
        sc = scenario if scenario is not None else self.scenario
        return make_env(dict(self.cfg, env=dict(self.cfg["env"], **settings)), sc)

    def rollout(self, env=None) -> Rollout:
        """One greedy episode from the start of `env` (default: a new env())."""
        env = env if env is not None else self.env()
        with one_blas_thread():
            return run_episode(env, self.agent, learn=False, greedy=True)


def evaluate(run_path: str, scenario: str | None = None, episodes: int = 1,
             start_noise: float = 0.0, heading_noise: float = 0.0) -> dict:
    """Greedy episodes with a run's saved agent, possibly in another scenario."""
    saved = SavedAgent(run_path)
    sc = load_scenario(scenario) if scenario else saved.scenario
    try:
        env = saved.env(sc, start_noise=start_noise, heading_noise=heading_noise)
    except ValueError as e:
        raise TrainError(f"evaluate: {' '.join(str(e).split())}") from None
    results = []
    for _ in range(episodes):
        m = episode_metrics(saved.rollout(env), sc.shortest.length)
        results.append({k: m[k] for k in ("steps", "return", "success", "collision",
                                          "path_length", "path_error")})
    errs = [r["path_error"] for r in results if r["path_error"] is not None]
    return {
        "run": str(saved.run.path),
        "scenario": sc.name,
        "episodes": episodes,
        "trained_episodes": saved.trained_episodes,
        "success_rate": sum(r["success"] for r in results) / episodes,
        "collision_rate": sum(r["collision"] for r in results) / episodes,
        "mean_path_error": float(np.mean(errs)) if errs else None,
        "shortest_length": sc.shortest.length,
        "results": results,
    }


# ------------------------------------------------------------------------------ CLI


def _cmd_evaluate(args):
    res = evaluate(args.run, args.scenario, args.episodes, args.start_noise, args.heading_noise)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        err = res["mean_path_error"]
        print(f"{res['run']} on {res['scenario']}: success {res['success_rate']:.0%} of "
              f"{res['episodes']}, collisions {res['collision_rate']:.0%}, mean path error "
              + (f"{100 * err:.1f}%" if err is not None else "-"))
    return 0


def register_cli(sub, parser_class):
    pos_int = argtypes.integer(1)
    nonneg_float = argtypes.number(0.0)

    p = sub.add_parser("evaluate", help="greedy episodes with a trained run's agent")
    p.add_argument("run", help="run directory (from qoselm-mj train)")
    p.add_argument("--scenario", help="evaluate in another scenario (default: the run's)")
    p.add_argument("--episodes", type=pos_int, default=10,
                   help="greedy episodes, as SB3's evaluate_policy; without start or heading "
                        "noise they are identical (deterministic start and policy)")
    p.add_argument("--start-noise", type=nonneg_float, default=0.0,
                   help="uniform start position jitter (m), for varied greedy episodes")
    p.add_argument("--heading-noise", type=nonneg_float, default=0.0,
                   help="uniform start heading jitter (degrees)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=_cmd_evaluate)
