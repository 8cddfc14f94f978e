"""Training: the episode loop into a run directory, resume, repair, `qoselm-mj train`.

    qoselm-mj train --algo q-oselm --scenario paper_fig7 --episodes 60 --seed 0

Each training episode is followed by a greedy evaluation episode from the start (no
exploration, no learning): that is what convergence and accuracy are measured on.
"""

from __future__ import annotations

import contextlib
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from .. import argtypes
from ..config import ConfigError, resolve
from ..errors import QoselmError
from ..fileio import deferred_interrupt
from ..learn.learners import from_config, one_blas_thread
from ..world.scenario import load_scenario
from .build import (STRUCTURAL, build_agent, check_checkpoint, check_progress, make_env,
                    restore_agent)
from .rollout import Rollout, episode_metrics
from .rundir import RunDir, RunError
from .tblog import episode_logger


class TrainError(QoselmError, RuntimeError):
    """A training request that cannot be carried out (one-line message)."""


# ------------------------------------------------------------------------------ setup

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


def _init_source(cfg: dict, path) -> dict:
    """The agent state of [train] init_from (read from `path`), after checking it fits
    this configuration."""
    src = RunDir(path)
    src_cfg = src.load_config()
    state = src.load_checkpoint()
    if state is None:
        raise RunError(f"{src.path}: no checkpoint to start from")
    check_checkpoint(src, src_cfg, state)
    if src_cfg.get("algo") != cfg["algo"]:
        raise RunError(f"{src.path}: its agent is {src_cfg.get('algo')}, this run trains "
                       f"{cfg['algo']}")
    for sec, keys in STRUCTURAL.items():
        for k in keys:
            if k in cfg[sec] and src_cfg.get(sec, {}).get(k) != cfg[sec][k]:
                raise RunError(f"{src.path}: its agent has {sec}.{k} = "
                               f"{src_cfg.get(sec, {}).get(k)!r}, this run {cfg[sec][k]!r}")
    restore_agent(cfg, state, src.checkpoint_file)  # the shapes fit this run's agent
    return state["agent"]


class ArenaSequence:
    """Training on a new random arena every episode ([train] random_obstacles > 0).

    Episode k (1-based) uses generator.generate(random_obstacles, arena_seed + k); the
    files are kept in RUN/arenas/ (their sha256 in RUN/scenario.json) so every episode
    can be replayed and rendered.  A file that differs from the generated arena (damaged
    or edited) is written again.
    """

    def __init__(self, cfg: dict, run: RunDir):
        self.n = int(cfg["train"]["random_obstacles"])
        self.base = int(cfg["train"]["arena_seed"])
        self.run = run

    def text(self, episode: int) -> str:
        from ..world.generator import generate

        return generate(self.n, self.base + episode, name=f"arena_{episode:06d}")

    def scenario(self, episode: int):
        text = self.text(episode)
        p = self.run.arena_path(episode)
        current = None
        if p.is_file() and not p.is_symlink():
            with contextlib.suppress(OSError, UnicodeDecodeError):
                current = p.read_text(encoding="utf-8")
        if current != text or self.run.arena_digest(episode) is None:
            if p.is_symlink():
                p.unlink()
            self.run.record_arena(episode, text)
        return self.run.load_arena(episode)


def _episode(learner, scenario, episode: int, hold=None):
    """One training episode and its greedy evaluation (learner.run_episode, the loop of
    the Python API's learn()), recorded: (metrics row, rollouts).  hold: the run's
    GreedyHold ([train] hold_greedy), which may replace the greedy evaluation by the held
    model's."""
    t0 = time.perf_counter()
    shortest = scenario.shortest.length
    info = learner.run_episode(recorder=Rollout)
    train_ro = info.train.record
    greedy_ro = info.greedy.record if info.greedy is not None else None
    held = None
    if hold is not None and info.greedy is not None:
        greedy_ro, held = hold.evaluation(learner, info.greedy)
    stats = info.stats
    row = {"episode": episode, "shortest_length": shortest, "epsilon": info.epsilon,
           "td_error": stats.get("td_error"), "fit_r2": stats.get("fit_r2")}
    row.update(episode_metrics(train_ro, shortest))
    if greedy_ro is not None:
        row.update(episode_metrics(greedy_ro, shortest, "greedy_"))
    if held is not None:
        row["greedy_held"] = int(held)
    row["wall_s"] = time.perf_counter() - t0
    return row, {"train": train_ro, "greedy": greedy_ro}


def _same_row(a: dict, b: dict) -> bool:
    from .rundir import format_cell

    return all(format_cell(a.get(k)) == format_cell(b.get(k)) for k in a if k != "wall_s")


def _repair_episodes(run: RunDir, cfg: dict, rows: list, scenario, arenas, source) -> None:
    """Rewrite damaged episode files of a resumed run by replaying it from the start (the
    same seed and configuration give the same episodes; every replayed row must equal the
    saved one, or nothing is written)."""
    if not cfg["train"]["save_trajectories"]:
        return
    bad = run.damaged_episodes(len(rows))
    if not bad:
        return
    agent = build_agent(cfg)
    if source is not None:
        agent.set_state(source)
        agent.apply_config(cfg["agent"])
    learner = from_config(cfg, make_env(cfg, scenario) if arenas is None else None, agent)
    hold = _hold(cfg, _Opened(scenario))  # the replay holds its models as the run did
    for k in range(1, max(bad) + 1):
        sc = scenario
        if arenas is not None:
            sc = arenas.scenario(k)
            learner.set_env(make_env(cfg, sc))
        row, rollouts = _episode(learner, sc, k, hold)
        if not _same_row(row, rows[k - 1]):
            print(f"qoselm-mj: warning: {run.episode_path(bad[0])} is damaged and a replay "
                  f"does not reproduce episode {k} (another machine or version?); left as "
                  f"it is", file=sys.stderr)
            return
        if k in bad:
            run.save_episode(k, rollouts)
    print(f"qoselm-mj: rewrote damaged episode file(s) {', '.join(map(str, bad))} of "
          f"{run.path} from a replay", file=sys.stderr)


def prepare_dir(run: RunDir, resume: bool, force: bool) -> bool:
    """Make the run's directory if it is not there; True if this call made it."""
    p = run.path
    if p.is_dir():
        if not resume and not force and not run.is_empty():
            raise RunError(f"{p}: already exists (use --resume to continue it or --force "
                           f"to start over)")
        return False
    if p.exists() or p.is_symlink():
        raise RunError(f"{p}: exists and is not a directory")
    try:
        p.mkdir(parents=True)
    except FileExistsError:
        raise RunError(f"{p}: already exists (made by another process just now)") from None
    except OSError as e:
        raise RunError(f"{p}: cannot create: {e.strerror or e}") from None
    return True


def train(cfg: dict, out: str, *, resume: bool = False, force: bool = False,
          quiet: bool = False, stop_after: int | None = None,
          reads: dict | None = None) -> RunDir:
    """Train per `cfg` into run directory `out` (or continue it with resume=True; a
    directory that does not exist yet is started instead).

    [train] init_from = RUN starts from another run's trained agent (e.g. to adapt it to a
    changed arena); stop_on_convergence ends the run once it has converged; random_obstacles
    > 0 draws a new arena every episode.  stop_after: return after this many episodes of
    this call (used by tests).  The run directory is locked while training (RunDir.lock).
    reads: where to read the files the settings name, {"scenario": path, "init_from":
    path} (a worker's copies, experiments.executor); the run records `cfg` as it is.
    """
    run = RunDir(out)
    tcfg = cfg["train"]
    reads = reads or {}
    scenario_file = reads.get("scenario", cfg["scenario"])
    arenas = ArenaSequence(cfg, run) if tcfg["random_obstacles"] > 0 else None
    if resume and run.is_empty():
        resume = False
    checked = None if resume else load_scenario(scenario_file)
    source = (_init_source(cfg, reads.get("init_from", tcfg["init_from"]))
              if tcfg["init_from"] else None)

    with one_blas_thread():
        # Everything that can reject the settings happens before the run directory exists.
        try:
            make_env(cfg, checked if checked is not None else load_scenario("paper_fig7"))
            build_agent(cfg)
            if arenas is not None and not resume:
                arenas.text(1)
            if tcfg.get("tensorboard"):
                from .tblog import summary_writer_class

                summary_writer_class()  # a missing extra fails before anything is written
        except ValueError as e:
            raise ConfigError(f"settings rejected: {' '.join(str(e).split())}") from None
        made = prepare_dir(run, resume, force)
        plan = _Plan(cfg=cfg, resume=resume, force=force, quiet=quiet, stop_after=stop_after,
                     arenas=arenas, source=source, scenario_file=scenario_file)
        opened = None
        try:
            with run.lock("train --resume" if resume else "train"):
                opened = _open_run(run, plan)  # from here on the directory is a run
                return _train_locked(run, plan, opened)
        except BaseException:
            if made and opened is None:  # no half-written run directory
                for p in sorted(run.path.rglob("*"), reverse=True):
                    with contextlib.suppress(OSError):
                        p.rmdir() if p.is_dir() and not p.is_symlink() else p.unlink()
                with contextlib.suppress(OSError):
                    run.path.rmdir()
            raise


@dataclass(frozen=True)
class _Plan:
    """What train() settled before taking the run's lock."""
    cfg: dict
    resume: bool
    force: bool
    quiet: bool
    stop_after: int | None  # return after this many episodes of this call
    arenas: ArenaSequence | None  # random_obstacles > 0: a new arena every episode
    source: dict | None  # init_from: the state of another run's trained agent
    scenario_file: str  # where to read the scenario (a worker's copy, or cfg's)


@dataclass(frozen=True)
class _Opened:
    """A run directory ready to train into: its scenario and, resumed, its checkpoint."""
    scenario: object  # world.scenario.Scenario: the run's own copy
    state: dict | None = None  # the checkpoint resumed from (checked whole)
    agent: object | None = None  # its agent, restored
    held: object | None = None  # [train] hold_greedy: its held model, restored


def _open_run(run: RunDir, plan: _Plan) -> _Opened:
    """A new run: create the directory and its scenario copy.  A resumed one: its
    checkpoint checked whole before anything is written, and the resume noted."""
    cfg = plan.cfg
    if not plan.resume:
        run.create(cfg, force=plan.force)
        return _Opened(run.keep_scenario(cfg["scenario"], plan.scenario_file))
    state = run.load_checkpoint()
    restored = held = None
    if state is not None:  # checked whole before anything is written
        check_checkpoint(run, cfg, state)
        restored = restore_agent(cfg, state, run.checkpoint_file)
        if cfg["train"]["hold_greedy"] and state.get("held_agent") is not None:
            held = restore_agent(cfg, state, run.checkpoint_file, "held_agent")
        check_progress(run, state)
    if run.scenario_info() is None:  # a run from before runs kept their scenario
        run.keep_scenario(cfg["scenario"], plan.scenario_file)
    scenario = run.load_scenario()
    from .provenance import note_resume

    warning = note_resume(run, len(state["rows"]) if state else 0)
    if warning:  # resumed on another machine or stack: said, and recorded
        print(warning, file=sys.stderr)
    return _Opened(scenario, state, restored, held)


def _train_locked(run: RunDir, plan: _Plan, opened: _Opened) -> RunDir:
    """Train episode after episode into the opened run (the caller holds its lock)."""
    cfg, tcfg, arenas = plan.cfg, plan.cfg["train"], plan.arenas
    scenario = opened.scenario
    env = make_env(cfg, scenario) if arenas is None else None
    agent, rows = _agent_and_rows(run, plan, opened, env)
    start = len(rows)
    learner = from_config(cfg, env, agent)
    hold = _hold(cfg, opened)
    total = cfg["episodes"]
    with run.recording():  # (one write of the run's records for both)
        run.write_metrics(rows)
        run.write_status(len(rows), total)
    log = episode_logger(cfg, run.path, rows)  # TensorBoard; None unless configured
    name = f"random arenas ({arenas.n} boxes)" if arenas else scenario.name
    bar = _progress(total, start, plan.quiet, f"{cfg['algo']} {name}")
    digest = run.scenario_info()["sha256"]
    done_now = 0
    try:
        for episode in range(start + 1, total + 1):
            if tcfg["stop_on_convergence"] and converged_at(rows) is not None:
                break
            sc = scenario
            if arenas is not None:  # this episode's arena
                sc = arenas.scenario(episode)
                env = make_env(cfg, sc)
                learner.set_env(env)
            row, rollouts = _episode(learner, sc, episode, hold)
            rows.append(row)
            _store_episode(run, plan, agent, env, rows, rollouts, digest, hold)
            if log is not None:
                log(row)
            _show_progress(bar, rows, rollouts)
            done_now += 1
            if plan.stop_after is not None and done_now >= plan.stop_after:
                break
        if tcfg["stop_on_convergence"] and converged_at(rows) is not None:
            run.write_status(len(rows), len(rows))
    finally:
        if bar is not None:
            bar.close()
        if log is not None:
            log.close()
    return run


def _agent_and_rows(run: RunDir, plan: _Plan, opened: _Opened, env):
    """The agent to train (restored, from init_from, or new) and the metrics rows so far
    (a resumed run's, its damaged episode files repaired and its task's random state
    restored)."""
    cfg = plan.cfg
    if opened.state is None:
        agent = build_agent(cfg)
        if plan.source is not None:
            agent.set_state(plan.source)  # a trained agent from another run...
            agent.apply_config(cfg["agent"])  # ...with this run's hyper-parameters
        return agent, []
    rows = opened.state["rows"]
    _repair_episodes(run, cfg, rows, opened.scenario, plan.arenas, plan.source)
    if opened.state.get("task_random") is not None and env is not None:
        env.task.random.set_state(opened.state["task_random"])
    return opened.agent, rows


def _hold(cfg: dict, opened: _Opened):
    """The run's GreedyHold ([train] hold_greedy), holding a resumed run's held model; None
    without the option."""
    if not cfg["train"]["hold_greedy"]:
        return None
    from .hold import GreedyHold

    return GreedyHold(opened.held)


def _store_episode(run: RunDir, plan: _Plan, agent, env, rows, rollouts, digest,
                   hold=None) -> None:
    """The episode's files, landing together: trajectories, checkpoint, metrics, status."""
    with deferred_interrupt(), run.recording():
        if plan.cfg["train"]["save_trajectories"]:
            run.save_episode(len(rows), rollouts)
        run.save_checkpoint({"agent": agent.get_state(), "rows": rows,
                             "task_random": env.task.random.get_state(legacy=False),
                             "config": plan.cfg, "scenario_sha256": digest,
                             **(hold.state() if hold is not None else {})})
        # the checkpoint (synced) is the truth; --resume rebuilds these from it
        run.write_metrics(rows, sync=False)
        run.write_status(len(rows), plan.cfg["episodes"], sync=False)


def _show_progress(bar, rows, rollouts) -> None:
    """The progress bar's line: greedy successes of the last 10, return, outcome."""
    if bar is None:
        return
    recent = rows[-10:]
    ok = sum(bool(r.get("greedy_success")) for r in recent)
    bar.set_postfix(greedy_ok=f"{ok}/{len(recent)}", ret=f"{rows[-1]['return']:+.1f}",
                    out=rollouts["train"].outcome[:4])
    bar.update(1)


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


def _cmd_train(args):
    run = RunDir(args.out) if args.out else None
    if args.resume and run is None:
        raise TrainError("--resume needs --out RUN (the run directory to continue)")
    if args.resume and run.is_empty():  # "train --resume until complete" loops start here
        print(f"qoselm-mj: {run.path} holds no run yet: starting it", file=sys.stderr)
        args.resume = False
    if args.resume:
        saved = run.load_config()
        resolve(saved.get("algo"), None, args.set, episodes=args.episodes)  # a bad flag first
        cfg = _merge_saved(saved, args)
    else:
        scenario = args.scenario
        if scenario is not None and Path(scenario).is_file():
            scenario = str(Path(scenario).resolve())  # the run must not depend on the cwd
        cfg = resolve(args.algo, args.config, args.set, scenario=scenario,
                      episodes=args.episodes, seed=args.seed)
        load_scenario(cfg["scenario"])  # a bad scenario fails before anything is written
    if args.tensorboard is not None:
        cfg["train"]["tensorboard"] = args.tensorboard
    if cfg["train"]["tensorboard"]:  # the run must not depend on the cwd
        cfg["train"]["tensorboard"] = str(Path(cfg["train"]["tensorboard"]).resolve())
    out = args.out = args.out or default_out(cfg)  # (cli names it in the Ctrl-C hint)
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


def _merge_saved(saved: dict, args) -> dict:
    """On --resume the saved configuration rules; only the episode budget may change."""
    from ..config import merge, validate

    base = resolve(saved.get("algo"))
    out = merge(base, {k: v for k, v in saved.items() if k != "algo"}, "config.toml")
    for flag, key in (("algo", "algo"), ("scenario", "scenario"), ("seed", "seed")):
        v = getattr(args, flag)
        if v is not None and v != out[key]:
            raise TrainError(f"--{flag} {v} conflicts with the run's saved {key} {out[key]!r}")
    if args.config:
        raise TrainError("--config cannot change a run being resumed")
    if args.set:  # a --set that repeats the saved value changes nothing: allowed
        asked = resolve(saved.get("algo"), None, args.set)
        for item in args.set:
            path = item.split("=", 1)[0].strip().split(".")
            have, want = out, asked
            for part in path:
                have = have.get(part) if isinstance(have, dict) else None
                want = want.get(part) if isinstance(want, dict) else None
            if have != want or type(have) is not type(want):
                raise TrainError(f"--set {item} cannot change a run being resumed (it has "
                                 f"{'.'.join(path)} = {have!r})")
    if args.episodes is not None:
        out["episodes"] = args.episodes
    validate(out)
    return out


def register_cli(sub, parser_class):
    from ..config import ALGOS

    pos_int = argtypes.integer(1)
    nonneg_int = argtypes.integer(0)

    p = sub.add_parser("train", help="train an agent; writes a run directory")
    p.add_argument("--algo", choices=ALGOS,
                   help="td, q-oselm, pso-elm, pso-elm-batch, or beyond the paper "
                        "q-oselm-loo or q-oselm-ensemble (default: the config file's, else "
                        "q-oselm)")
    p.add_argument("--scenario", help="shipped scenario name or MJCF file (default: the "
                                      "config file's, else paper_fig7)")
    p.add_argument("--episodes", type=pos_int,
                   help="training episodes (default: the config file's, else 60)")
    p.add_argument("--seed", type=nonneg_int,
                   help="random seed (default: the config file's, else 0)")
    p.add_argument("--out", help="run directory (default runs/ALGO_SCENARIO_sSEED)")
    p.add_argument("--config", help="TOML file with settings ([env], [agent], [train]; "
                                    "default: none)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override one setting, e.g. --set agent.n_hidden=64 (repeatable; "
                        "default: none)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run")
    p.add_argument("--force", action="store_true", help="replace an existing run directory")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--tensorboard", metavar="DIR",
                   help="write TensorBoard event files to DIR/<run name> ([train] "
                        "tensorboard; default: none); needs the 'tensorboard' extra")
    p.set_defaults(func=_cmd_train)



__all__ = ["ConfigError", "RunError", "TrainError", "summarize", "train"]
