"""Training and evaluation: the episode loop, run directories, resume, the CLI commands.

    qoselm-mj train --algo q-oselm --scenario paper_fig7 --episodes 60 --seed 0
    qoselm-mj evaluate runs/q-oselm_paper_fig7_s0 --scenario paper_pso10

Each training episode is followed by a greedy evaluation episode from the start (no
exploration, no learning): that is what convergence and accuracy are measured on.
"""

from __future__ import annotations

import contextlib
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import argtypes
from .agents import make_agent
from .config import ConfigError, resolve
from .robot import beam_angles
from .rundir import RunDir, RunError
from .scenario import load_scenario


class TrainError(RuntimeError):
    """A training request that cannot be carried out (one-line message)."""


# ------------------------------------------------------------------------------ rollouts

@dataclass
class Rollout:
    """One episode: per control step poses, MuJoCo states, actions, rewards, and the
    agent's Q values of all actions at each decision (what chose the action; for TD the
    table row), so two runs can be compared step by step (qoselm_mj.trace)."""

    pose: list = field(default_factory=list)
    qpos: list = field(default_factory=list)
    qvel: list = field(default_factory=list)
    action: list = field(default_factory=list)
    q: list = field(default_factory=list)
    reward: list = field(default_factory=list)
    outcome: str = "timeout"

    def record_state(self, physics):
        d = physics.data.ptr
        self.pose.append(physics._pose())
        self.qpos.append(d.qpos.copy())
        self.qvel.append(d.qvel.copy())

    @property
    def steps(self) -> int:
        return len(self.action)

    @property
    def total_reward(self) -> float:
        return float(sum(self.reward))

    def path_length(self) -> float:
        p = np.asarray(self.pose)[:, :2]
        return float(np.hypot(*np.diff(p, axis=0).T).sum()) if len(p) > 1 else 0.0

    def arrays(self) -> dict:
        return {
            "pose": np.asarray(self.pose, np.float64),
            "qpos": np.asarray(self.qpos, np.float64),
            "qvel": np.asarray(self.qvel, np.float64),
            "action": np.asarray(self.action, np.int16),
            "q": np.asarray(self.q, np.float64),
            "reward": np.asarray(self.reward, np.float64),
            "outcome": np.array(self.outcome),
        }


def run_episode(env, agent, learn: bool, greedy: bool) -> Rollout:
    """One episode from the start.  learn: update the agent from each transition."""
    ro = Rollout()
    ts = env.reset()
    physics = env.physics
    ro.record_state(physics)
    obs = ts.observation
    action = agent.act(obs, greedy=greedy)
    ro.q.append(np.array(agent.q_values(obs), np.float64))  # before learning from the step
    while True:
        ts = env.step(agent.actions.command(action))
        ro.action.append(action)
        ro.reward.append(float(ts.reward))
        ro.record_state(physics)
        terminal = ts.last() and ts.discount == 0.0
        next_action = None if terminal else agent.act(ts.observation, greedy=greedy)
        if not ts.last():
            ro.q.append(np.array(agent.q_values(ts.observation), np.float64))
        if learn:
            agent.learn(obs, action, ts.reward, ts.observation, terminal, next_action)
        if ts.last():
            break
        obs, action = ts.observation, next_action
    ro.outcome = env.task.outcome or "timeout"
    return ro


def episode_metrics(ro: Rollout, shortest: float, prefix: str = "") -> dict:
    length = ro.path_length()
    success = ro.outcome == "success"
    out = {
        f"{prefix}steps": ro.steps,
        f"{prefix}return": ro.total_reward,
        f"{prefix}success": success,
        f"{prefix}collision": ro.outcome == "collision",
        f"{prefix}path_length": length,
        f"{prefix}path_error": (length / shortest - 1.0) if success and shortest > 0 else None,
    }
    if not prefix:
        out["timeout"] = ro.outcome == "timeout"
    return out


# ------------------------------------------------------------------------------ setup

def make_env(cfg: dict, scenario=None):
    from .task import load

    e = cfg["env"]
    sc = scenario if scenario is not None else load_scenario(cfg["scenario"])
    return load(sc, seed=cfg["seed"], time_limit=e["time_limit"],
                control_timestep=e["control_timestep"], n_beams=e["n_beams"], fov=e["fov"],
                cutoff=e["cutoff"], influence=e["influence"], dead_band=e["dead_band"],
                goal_cone=e["goal_cone"], obstacle_cone=e["obstacle_cone"],
                start_noise=e["start_noise"], heading_noise=math.radians(e["heading_noise"]),
                goal_bonus=e["goal_bonus"])


def build_agent(cfg: dict):
    e = cfg["env"]
    return make_agent(cfg["algo"], cfg["agent"], e["n_beams"], beam_angles(e["n_beams"], e["fov"]),
                      e["cutoff"], cfg["seed"])


@contextlib.contextmanager
def one_blas_thread():
    """numpy's and scipy's OpenBLAS each default to all cores and fight; use one."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        yield


def default_out(cfg: dict) -> str:
    sc = Path(str(cfg["scenario"])).stem
    return f"runs/{cfg['algo']}_{sc}_s{cfg['seed']}"


def _progress(total, initial, quiet, desc):
    if quiet:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit="ep", file=sys.stderr,
                dynamic_ncols=True, leave=True)


# ------------------------------------------------------------------------------ training

CONVERGENCE_RUN = 5  # greedy successes in a row that make a run "converged"


def converged_at(rows: list[dict]) -> int | None:
    """Index of the first episode whose greedy evaluation succeeds, as do the next 4."""
    g = [bool(r.get("greedy_success")) for r in rows]
    for k in range(len(g) - CONVERGENCE_RUN + 1):
        if all(g[k:k + CONVERGENCE_RUN]):
            return k
    return None


# Settings that fix the shape of an agent's learned state: an agent can only start from
# another run's agent when these agree.
_STRUCTURAL = {
    "env": ("n_beams", "fov", "cutoff"),
    "agent": ("actions", "features", "n_sectors", "sector_span", "near", "n_hidden",
              "activation", "max_samples", "bearing_bins", "range_near", "range_mid"),
}


def _init_source(cfg: dict) -> dict:
    """The agent state of [train] init_from, after checking it fits this configuration."""
    src = RunDir(cfg["train"]["init_from"])
    src_cfg = src.load_config()
    state = src.load_checkpoint()
    if state is None:
        raise RunError(f"{src.path}: no checkpoint to start from")
    if src_cfg.get("algo") != cfg["algo"]:
        raise RunError(f"{src.path}: its agent is {src_cfg.get('algo')}, this run trains "
                       f"{cfg['algo']}")
    for sec, keys in _STRUCTURAL.items():
        for k in keys:
            if k in cfg[sec] and src_cfg.get(sec, {}).get(k) != cfg[sec][k]:
                raise RunError(f"{src.path}: its agent has {sec}.{k} = "
                               f"{src_cfg.get(sec, {}).get(k)!r}, this run {cfg[sec][k]!r}")
    return state["agent"]


class ArenaSequence:
    """Training on a new random arena every episode ([train] random_obstacles > 0).

    Episode k (1-based) uses generator.generate(random_obstacles, arena_seed + k); the
    files are kept in RUN/arenas/ so every episode can be replayed and rendered.
    """

    def __init__(self, cfg: dict, run: RunDir):
        self.n = int(cfg["train"]["random_obstacles"])
        self.base = int(cfg["train"]["arena_seed"])
        self.dir = run.path / "arenas"

    def scenario(self, episode: int):
        from .fileio import write_text
        from .generator import generate

        self.dir.mkdir(exist_ok=True)
        p = self.dir / f"{episode:06d}.xml"
        if not p.is_file():
            write_text(p, generate(self.n, self.base + episode, name=f"arena_{episode:06d}"))
        return load_scenario(p)


def train(cfg: dict, out: str, *, resume: bool = False, force: bool = False,
          quiet: bool = False, stop_after: int | None = None) -> RunDir:
    """Train per `cfg` into run directory `out` (or continue it with resume=True).

    [train] init_from = RUN starts from another run's trained agent (e.g. to adapt it to a
    changed arena); stop_on_convergence ends the run once it has converged; random_obstacles
    > 0 draws a new arena every episode.  stop_after: return after this many episodes of
    this call (used by tests).
    """
    run = RunDir(out)
    tcfg = cfg["train"]
    arenas = ArenaSequence(cfg, run) if tcfg["random_obstacles"] > 0 else None
    scenario = None if arenas else load_scenario(cfg["scenario"])
    source = _init_source(cfg) if tcfg["init_from"] else None
    state = run.load_checkpoint() if resume else None

    with one_blas_thread():
        # Everything that can reject the settings happens before the run directory exists.
        try:
            env = make_env(cfg, scenario if scenario is not None else load_scenario("paper_fig7"))
            agent = build_agent(cfg)
        except ValueError as e:
            raise ConfigError(f"settings rejected: {' '.join(str(e).split())}") from None
        if arenas is not None:
            env = None
        if not resume:
            run.create(cfg, force=force)
        elif run.is_run():
            from .provenance import note_resume

            warning = note_resume(run, len(state["rows"]) if state else 0)
            if warning:
                print(warning, file=sys.stderr)
        if state is None and source is not None:
            agent.set_state(source)  # a trained agent from another run...
            agent.apply_config(cfg["agent"])  # ...with this run's hyper-parameters
        rows: list[dict] = []
        start = 0
        if state is not None:
            agent.set_state(state["agent"])
            if state.get("task_random") is not None and env is not None:
                env.task.random.set_state(state["task_random"])
            rows = state["rows"]
            start = len(rows)
        run.write_metrics(rows)
        total = cfg["episodes"]
        name = f"random arenas ({arenas.n} boxes)" if arenas else scenario.name
        bar = _progress(total, start, quiet, f"{cfg['algo']} {name}")
        done_now = 0
        try:
            for episode in range(start, total):
                if tcfg["stop_on_convergence"] and converged_at(rows) is not None:
                    break
                t0 = time.perf_counter()
                if arenas is not None:
                    scenario = arenas.scenario(episode + 1)
                    env = make_env(cfg, scenario)
                shortest = scenario.shortest.length
                eps = agent.epsilon
                train_ro = run_episode(env, agent, learn=True, greedy=False)
                stats = agent.end_episode()
                greedy_ro = (run_episode(env, agent, learn=False, greedy=True)
                             if tcfg["greedy_eval"] else None)
                row = {"episode": episode + 1, "shortest_length": shortest, "epsilon": eps,
                       "td_error": stats.get("td_error")}
                row.update(episode_metrics(train_ro, shortest))
                if greedy_ro is not None:
                    row.update(episode_metrics(greedy_ro, shortest, "greedy_"))
                row["wall_s"] = time.perf_counter() - t0
                rows.append(row)
                if tcfg["save_trajectories"]:
                    run.save_episode(episode + 1, {"train": train_ro, "greedy": greedy_ro})
                run.save_checkpoint({"agent": agent.get_state(), "rows": rows,
                                     "task_random": env.task.random.get_state(),
                                     "config": cfg})
                run.write_metrics(rows)
                run.write_status(len(rows), total)
                if bar is not None:
                    recent = rows[-10:]
                    ok = sum(bool(r.get("greedy_success")) for r in recent)
                    bar.set_postfix(greedy_ok=f"{ok}/{len(recent)}", ret=f"{row['return']:+.1f}",
                                    out=train_ro.outcome[:4])
                    bar.update(1)
                done_now += 1
                if stop_after is not None and done_now >= stop_after:
                    break
            if tcfg["stop_on_convergence"] and converged_at(rows) is not None:
                run.write_status(len(rows), len(rows))
        finally:
            if bar is not None:
                bar.close()
    return run


def summarize(rows: list[dict]) -> dict:
    """Convergence (first of 5 consecutive greedy successes), success counts, path error."""
    g = [bool(r.get("greedy_success")) for r in rows]
    conv = converged_at(rows)
    out = {
        "episodes": len(rows),
        "greedy_successes": int(sum(g)),
        "train_successes": int(sum(bool(r.get("success")) for r in rows)),
        "converged_at": None if conv is None else rows[conv]["episode"],
        "path_error_at_convergence": None if conv is None else rows[conv]["greedy_path_error"],
        "first_greedy_success": next((r["episode"] for r in rows if r.get("greedy_success")), None),
        "final_greedy_path_error": rows[-1].get("greedy_path_error") if rows else None,
        "wall_s": float(sum(r.get("wall_s") or 0 for r in rows)),
    }
    return out


# ------------------------------------------------------------------------------ evaluation

def evaluate(run_path: str, scenario: str | None = None, episodes: int = 1,
             start_noise: float = 0.0, heading_noise: float = 0.0) -> dict:
    """Greedy episodes with a run's saved agent, possibly in another scenario."""
    run = RunDir(run_path)
    cfg = run.load_config()
    state = run.load_checkpoint()
    if state is None:
        raise RunError(f"{run.path}: no checkpoint (the run has not finished an episode)")
    sc = load_scenario(scenario or cfg["scenario"])
    cfg = dict(cfg, env=dict(cfg["env"], start_noise=start_noise, heading_noise=heading_noise))
    with one_blas_thread():
        env = make_env(cfg, sc)
        agent = build_agent(cfg)
        agent.set_state(state["agent"])
        results = []
        for _ in range(episodes):
            ro = run_episode(env, agent, learn=False, greedy=True)
            m = episode_metrics(ro, sc.shortest.length)
            results.append({k: m[k] for k in ("steps", "return", "success", "collision",
                                              "path_length", "path_error")})
    errs = [r["path_error"] for r in results if r["path_error"] is not None]
    return {
        "run": str(run.path),
        "scenario": sc.name,
        "episodes": episodes,
        "trained_episodes": len(state["rows"]),
        "success_rate": sum(r["success"] for r in results) / episodes,
        "collision_rate": sum(r["collision"] for r in results) / episodes,
        "mean_path_error": float(np.mean(errs)) if errs else None,
        "shortest_length": sc.shortest.length,
        "results": results,
    }


# ------------------------------------------------------------------------------ CLI

def _cmd_train(args):
    run = RunDir(args.out) if args.out else None
    if args.resume:
        if run is None:
            raise TrainError("--resume needs --out RUN (the run directory to continue)")
        saved = run.load_config()
        cfg = resolve(saved.get("algo"), None, args.set, episodes=args.episodes)
        cfg = _merge_saved(saved, cfg, args)
    else:
        scenario = args.scenario
        if scenario is not None and Path(scenario).is_file():
            scenario = str(Path(scenario).resolve())  # the run must not depend on the cwd
        cfg = resolve(args.algo, args.config, args.set, scenario=scenario,
                      episodes=args.episodes, seed=args.seed)
        load_scenario(cfg["scenario"])  # a bad scenario fails before anything is written
    out = args.out or default_out(cfg)
    run = train(cfg, out, resume=args.resume, force=args.force, quiet=args.quiet)
    rows = run.read_metrics()
    s = summarize(rows)
    if args.json:
        print(json.dumps({"run": str(run.path), **s}, indent=2))
    else:
        conv = s["converged_at"]
        err = s["path_error_at_convergence"]
        print(f"{run.path}: {s['episodes']} episodes, greedy successes {s['greedy_successes']}, "
              f"converged at episode {conv if conv is not None else '-'}"
              + (f", path error {100 * err:.1f}%" if err is not None else ""))
    return 0


def _merge_saved(saved: dict, cfg: dict, args) -> dict:
    """On --resume the saved configuration rules; only the episode budget may change."""
    from .config import merge, validate

    base = resolve(saved.get("algo"))
    out = merge(base, {k: v for k, v in saved.items() if k != "algo"}, "config.toml")
    for flag, key in (("algo", "algo"), ("scenario", "scenario"), ("seed", "seed")):
        v = getattr(args, flag)
        if v is not None and v != out[key]:
            raise TrainError(f"--{flag} {v} conflicts with the run's saved {key} {out[key]!r}")
    if args.config or args.set:
        raise TrainError("--config/--set cannot change a run being resumed")
    if args.episodes is not None:
        out["episodes"] = args.episodes
    validate(out)
    return out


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
    from .config import ALGOS

    pos_int = argtypes.integer(1)
    nonneg_int = argtypes.integer(0)
    nonneg_float = argtypes.number(0.0)

    p = sub.add_parser("train", help="train an agent; writes a run directory")
    p.add_argument("--algo", choices=ALGOS)
    p.add_argument("--scenario", help="shipped scenario name or MJCF file")
    p.add_argument("--episodes", type=pos_int)
    p.add_argument("--seed", type=nonneg_int)
    p.add_argument("--out", help="run directory (default runs/ALGO_SCENARIO_sSEED)")
    p.add_argument("--config", help="TOML file with settings ([env], [agent], [train])")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override one setting, e.g. --set agent.n_hidden=64 (repeatable)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run")
    p.add_argument("--force", action="store_true", help="replace an existing run directory")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser("evaluate", help="greedy episodes with a trained run's agent")
    p.add_argument("run")
    p.add_argument("--scenario", help="evaluate in another scenario")
    p.add_argument("--episodes", type=pos_int, default=1)
    p.add_argument("--start-noise", type=nonneg_float, default=0.0,
                   help="uniform start position jitter (m), for varied greedy episodes")
    p.add_argument("--heading-noise", type=nonneg_float, default=0.0,
                   help="uniform start heading jitter (degrees)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_evaluate)


__all__ = ["ConfigError", "RunError", "TrainError", "evaluate", "summarize", "train"]
