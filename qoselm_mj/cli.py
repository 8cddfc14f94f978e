"""The `qoselm-mj` command line.

Every user error (bad flag, bad file, missing run, ...) ends with one line on stderr,
``qoselm-mj: error: ...``, and exit status 2, with no traceback and nothing written.
"""

from __future__ import annotations

import argparse
import json
import sys

from . import argtypes
from .errors import QoselmError


class UsageError(QoselmError, ValueError):
    """A bad command-line request (one-line message)."""


class _Formatter(argparse.HelpFormatter):
    """Help that shows every option's default (unless its text already says it)."""

    def _get_help_string(self, action):
        text = action.help or ""
        flag = action.option_strings and action.nargs != 0  # takes a value
        if (flag and not action.required and action.default is not argparse.SUPPRESS
                and "default" not in text.lower()):
            default = action.default
            if isinstance(default, (list, tuple)):
                default = " ".join(f"{v:g}" if isinstance(v, float) else str(v)
                                   for v in default)
            text += f" (default: {'none' if default is None else default})"
        return text


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _Formatter)
        super().__init__(*args, **kwargs)

    def error(self, message):  # one line, exit 2 (argparse's default prints the usage too)
        raise UsageError(f"{self.prog}: {message}")


def _show_help(parser, status: int):
    """A command that prints `parser`'s usage and commands (a bare group was given)."""

    def show(args):
        print(parser.format_help(), end="", file=sys.stdout if status == 0 else sys.stderr)
        return status

    return show


def _version() -> str:
    from importlib import metadata

    from . import __version__

    def v(dist):
        try:
            return metadata.version(dist)
        except metadata.PackageNotFoundError:
            return "?"

    return (f"qoselm-mj {__version__} (mujoco {v('mujoco')}, dm_control {v('dm-control')}, "
            f"python {sys.version.split()[0]})")


def _user_errors():
    """Exception classes whose message is shown as the one-line error: every user error
    derives from :class:`qoselm_mj.errors.QoselmError` (UsageError too), so a new error
    class needs no entry here."""
    return (QoselmError,)


_float = argtypes.number()
_positive = argtypes.number(0.0, lo_open=True)
_nonneg_int = argtypes.integer(0)
_positive_int = argtypes.integer(1)


# ------------------------------------------------------------------------------ commands

def cmd_list(args):
    from .world.scenario import load_scenario, shipped_scenarios

    for name, path in shipped_scenarios().items():
        try:
            print(load_scenario(path).summary())
        except ValueError as e:
            print(f"{name}: BROKEN: {e}")
    return 0


def cmd_scenario_check(args):
    from .world.scenario import load_scenario

    print(load_scenario(args.file).summary())
    return 0


def cmd_scenario_new(args):
    from pathlib import Path

    from .fileio import check_output, write_text
    from .world.generator import generate
    from .world.scenario import load_scenario

    out = Path(args.output)
    if out.exists() and not args.force:
        raise UsageError(f"{out}: already exists (use --force to overwrite)")
    check_output(out, force=True)  # (a run's records never)
    text = generate(args.obstacles, args.seed, arena=tuple(args.arena),
                    clearance=args.clearance, name=args.name or out.stem)
    write_text(out, text)
    print(load_scenario(out).summary())
    print(f"wrote {out}")
    return 0


def cmd_scenario_preview(args):
    from .fileio import check_output
    from .media.arena import preview_scenario
    from .media.frame import parse_size
    from .world.scenario import load_scenario

    try:
        size = parse_size(args.size)
    except ValueError as e:
        raise UsageError(f"--size: {e}") from None
    check_output(args.output, force=args.force)
    sc = load_scenario(args.file)
    preview_scenario(sc, args.output, size)
    print(f"wrote {args.output}")
    return 0


def cmd_scenario_export(args):
    from pathlib import Path

    from .fileio import check_output
    from .world.export import export_mjcf
    from .world.scenario import load_scenario

    out = Path(args.output)
    if out.exists() and not args.force:
        raise UsageError(f"{out}: already exists (use --force to overwrite)")
    if out.suffix.lower() != ".xml":
        raise UsageError(f"{out}: an MJCF file must end in .xml")
    check_output(out, force=True)  # (a run's records never)
    sc = load_scenario(args.file)
    res = export_mjcf(sc, out, args.n_beams, args.fov, args.cutoff)
    note = (f"; asset files by absolute path: {', '.join(res['asset_files'])}"
            if res["asset_files"] else "")
    print(f"wrote {out}: {sc.name} with the robot, {res['bodies']} bodies, {res['geoms']} "
          f"geoms, {res['sensors']} sensors, {res['actuators']} actuators{note}")
    return 0


def cmd_scenario_edit(args):
    from .world.editing import ScenarioEditor

    ed = ScenarioEditor(args.file)
    op = args.op
    if op == "add":
        ed.add_box(args.name, *args.pos, *args.size, yaw=args.yaw or 0.0, height=args.height)
    elif op == "move":
        ed.move(args.name, *args.pos, yaw=args.yaw)
    elif op == "rotate":
        ed.rotate(args.name, args.yaw)
    elif op == "resize":
        if args.size is None and args.radius is None and args.height is None:
            raise UsageError("scenario edit resize: give --size HX HY, --height H or --radius R")
        hx, hy = args.size if args.size else (None, None)
        ed.resize(args.name, hx, hy, height=args.height, radius=args.radius)
    elif op == "remove":
        ed.remove(args.name)
    sc = ed.save(args.output, force=args.force)
    print(sc.summary())
    print(f"wrote {args.output or args.file}")
    return 0


def cmd_demo(args):
    """The main job: train Q-OSELM on paper_fig7, render the greedy episode, write the report.

    Re-running it reuses a finished runs/demo (same configuration) and resumes an
    interrupted one; a runs/demo trained with other settings is left alone (an error).
    """
    from pathlib import Path

    from .config import resolve
    from .training.rundir import RunDir
    from .training.train import prepare_dir

    cfg = resolve("q-oselm", None, None, scenario="paper_fig7", episodes=args.episodes,
                  seed=args.seed)
    out = Path(args.out)
    run = RunDir(out)
    made = prepare_dir(run, resume=True, force=False)
    try:
        with run.lock("demo"):  # trains, renders and reports into the run: one writer
            return _demo_locked(args, cfg, out, run)
    finally:
        if made and run.is_empty():  # nothing of a run landed: leave no directory behind
            (out / ".lock").unlink(missing_ok=True)
            out.rmdir()


def _demo_locked(args, cfg, out, run):
    from .media.replay import RunRenderer
    from .media.report import write_report
    from .training.ensure import ensure_run
    from .training.train import summarize

    def announce(action):
        if action == "resumed":
            print(f"resuming the interrupted run in {out}")
        elif action == "reused":
            print(f"reusing the finished run in {out} (same settings; use --out elsewhere "
                  f"to train again)")

    ensure_run(cfg, out, quiet=args.quiet, announce=announce)
    s = summarize(run.read_metrics())
    video = out / "video_greedy.mp4"
    with RunRenderer(run) as rr:
        ep = rr.episode("greedy")
        with run.output(video) as made:  # recorded in the run's manifest.json
            rr.video(ep, made, fps=args.fps)
    rep = write_report([out], out / "report.html", video=True)
    conv = s["converged_at"]
    err = s["path_error_at_convergence"]
    print(f"trained Q-OSELM on paper_fig7 for {s['episodes']} episodes: "
          + (f"converged at episode {conv}, path error {100 * err:.1f}%" if conv else
             "did not converge") + f"; greedy episode now: {ep.outcome}")
    print(f"video:  {video}")
    print(f"report: {rep['path']}")
    return 0


def _bench_machine(load_before: float) -> dict:
    """The machine a benchmark ran on and its load: ratios on a shared machine move with
    it, so every result names both (`machine` in the JSON, a last line in the text)."""
    import os

    from .training.provenance import _cpu

    return {"cpu": _cpu()[0], "cpus": os.cpu_count(),
            "load_average_1min_before": round(load_before, 2),
            "load_average_1min_after": round(os.getloadavg()[0], 2)}


def _machine_line(m: dict) -> str:
    return (f"machine: {m['cpu']}, {m['cpus']} CPUs; load average (1 min) "
            f"{m['load_average_1min_before']:g} before, {m['load_average_1min_after']:g} after")


def cmd_bench(args):
    import os

    from .experiments import bench

    load_before = os.getloadavg()[0]
    which = args.which
    if (args.engine != "local" or args.address) and which != "sweep":
        raise UsageError("bench: --engine and --address apply to bench sweep")
    gym_tasks = ("acrobot", "mountaincar")  # qoselm_mj.experiments.bench_gym
    if args.seeds is not None and which not in ("cartpole",) + gym_tasks:
        raise UsageError("bench: --seeds applies to bench cartpole, acrobot, mountaincar")
    if args.budget is not None and which not in gym_tasks:
        raise UsageError("bench: --budget applies to bench acrobot, mountaincar")
    if which in gym_tasks:  # the final QOSELM model beside SB3 DQN's on the same budget
        from .experiments.bench_gym import bench_gym, format_gym

        res = bench_gym(which, seeds=args.seeds or (0, 1, 2), budget=args.budget,
                        progress=not args.json)
        res["machine"] = _bench_machine(load_before)
        print(json.dumps(res, indent=2) if args.json
              else format_gym(res) + "\n" + _machine_line(res["machine"]))
        return 0
    if which == "studio":  # the studio's page in headless Chromium (qoselm_mj.studio.bench)
        from .studio.bench import bench_studio, format_studio

        res = bench_studio(progress=not args.json)
        res["machine"] = _bench_machine(load_before)
        print(json.dumps(res, indent=2) if args.json
              else format_studio(res) + "\n" + _machine_line(res["machine"]))
        return 0
    if which == "cartpole":  # the learner API beside SB3 DQN (qoselm_mj.experiments.bench_cartpole)
        from .experiments.bench_cartpole import bench_cartpole, format_cartpole

        res = bench_cartpole(seeds=args.seeds or (0, 1, 2), progress=not args.json)
        res["machine"] = _bench_machine(load_before)
        print(json.dumps(res, indent=2) if args.json
              else format_cartpole(res) + "\n" + _machine_line(res["machine"]))
        return 0
    if which == "env":
        res = bench.bench_env_substeps(steps=args.steps, progress=True)
    elif which == "sweep":
        res = bench.bench_sweep(engine=args.engine, address=args.address)
    else:
        fn = getattr(bench, f"bench_{which}", None)
        if fn is None:
            raise UsageError(f"bench: unknown benchmark {which!r}")
        res = fn()
    machine = _bench_machine(load_before)
    if args.json:
        print(json.dumps({**res, "machine": machine}, indent=2))
    else:
        print(bench.format_result(res))
        print(_machine_line(machine))
    return 0


# ------------------------------------------------------------------------------ parser
#
# One way to register a command: a function register_cli(sub, parser_class) that adds the
# command's parser (and its subcommands) to the subparsers `sub` and sets func=.  The
# commands whose code lives in a module register there (training.train, ...); the few whose
# code is here (list, scenario, demo, bench) have their register_* functions below.
# build_parser calls them in COMMAND order, the order of `qoselm-mj --help`.

def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="qoselm-mj", description="Q-OSELM / PSO-ELM robot navigation in MuJoCo",
                epilog="qoselm-mj COMMAND --help describes a command.")
    p.add_argument("--version", action="version", version=_version())
    p.set_defaults(func=_show_help(p, 0))
    sub = p.add_subparsers(dest="command", title="commands", metavar="COMMAND",
                           parser_class=_Parser)
    for register in _command_registrars():
        register(sub, _Parser)
    return p


def _command_registrars():
    """Every command's register_cli, in the order `qoselm-mj --help` lists them."""
    from .experiments import reproduce, sweep
    from .media import render, report, viewer
    from .studio import command as studio
    from .training import evaluate, trace, train

    here = (register_list, register_scenario, register_demo, register_bench)
    beside_their_code = (train, evaluate, render, report, reproduce, sweep, viewer, trace,
                         studio)
    return here + tuple(module.register_cli for module in beside_their_code)


def register_list(sub, parser_class):
    s = sub.add_parser("list", help="the shipped scenarios")
    s.set_defaults(func=cmd_list)


def register_scenario(sub, parser_class):
    """`scenario` and its subcommands: check, new, preview, export, edit."""
    sc = sub.add_parser("scenario", help="check, generate, preview and edit scenario files")
    sc.set_defaults(func=_show_help(sc, 2))
    ssub = sc.add_subparsers(dest="scenario_command", title="commands", metavar="COMMAND",
                             parser_class=parser_class)
    for register in (_register_scenario_check, _register_scenario_new,
                     _register_scenario_preview, _register_scenario_export,
                     _register_scenario_edit):
        register(ssub, parser_class)


def _register_scenario_check(ssub, parser_class):
    s = ssub.add_parser("check", help="check a scenario file")
    s.add_argument("file", help="scenario: a shipped name or an MJCF file")
    s.set_defaults(func=cmd_scenario_check)


def _register_scenario_new(ssub, parser_class):
    s = ssub.add_parser("new", help="write a random, reachable scenario")
    s.add_argument("--obstacles", type=_nonneg_int, required=True,
                   help="number of box obstacles (required)")
    s.add_argument("--seed", type=_nonneg_int, required=True,
                   help="random seed of the layout (required)")
    s.add_argument("--arena", type=_positive, nargs=2, default=[10.0, 10.0], metavar=("W", "H"),
                   help="floor size in m")
    s.add_argument("--clearance", type=_float, default=0.3,
                   help="free width kept around a corridor from start to goal (m)")
    s.add_argument("--name", help="model name (default: the file name)")
    s.add_argument("-o", "--output", required=True, help="the MJCF file to write (required)")
    s.add_argument("--force", action="store_true", help="overwrite an existing file")
    s.set_defaults(func=cmd_scenario_new)


def _register_scenario_preview(ssub, parser_class):
    s = ssub.add_parser("preview", help="top-down PNG with start, goal and the shortest path")
    s.add_argument("file", help="scenario: a shipped name or an MJCF file")
    s.add_argument("-o", "--output", required=True, help="the PNG file to write (required)")
    s.add_argument("--size", default="640x480", help="WxH, multiples of 16")
    s.add_argument("--force", action="store_true", help="replace an existing output file")
    s.set_defaults(func=cmd_scenario_preview)


def _register_scenario_export(ssub, parser_class):
    from .world.options import ENV_OPTIONS

    s = ssub.add_parser("export", help="one self-contained MJCF file: the arena with the robot",
                        description="Write the model the task simulates (the arena, the robot "
                                    "at the start, its rangefinders, cameras) as one MJCF file "
                                    "that plain MuJoCo loads: mujoco.MjModel.from_xml_path, "
                                    "python -m mujoco.viewer --mjcf FILE.")
    s.add_argument("file", help="scenario: a shipped name or an MJCF file")
    s.add_argument("-o", "--output", required=True, help="the MJCF file to write (required)")
    fan = {k: ENV_OPTIONS[k] for k in ("n_beams", "fov", "cutoff")}  # the env's options
    s.add_argument("--n-beams", type=argtypes.integer(fan["n_beams"].low, fan["n_beams"].high),
                   default=fan["n_beams"].default, help="rangefinder beams (1-360)")
    s.add_argument("--fov", type=_positive, default=fan["fov"].default,
                   help="field of view of the fan (deg)")
    s.add_argument("--cutoff", type=_positive, default=fan["cutoff"].default,
                   help="rangefinder cutoff (m)")
    s.add_argument("--force", action="store_true", help="overwrite an existing file")
    s.set_defaults(func=cmd_scenario_export)


def _register_scenario_edit(ssub, parser_class):
    """`scenario edit FILE EDIT`: one subcommand per edit, each with -o and --force."""
    ed = ssub.add_parser("edit", help="add, move, rotate, resize or remove a box; move start/goal")
    ed.add_argument("file", help="the scenario's MJCF file")
    ed.set_defaults(func=_show_help(ed, 2))
    esub = ed.add_subparsers(dest="op", title="edits", metavar="EDIT", parser_class=parser_class)
    _add_edit_add(esub)
    _add_edit_move(esub)
    _add_edit_rotate(esub)
    _add_edit_resize(esub)
    _add_edit_remove(esub)
    for e in esub.choices.values():
        e.add_argument("-o", "--output",
                       help="write here instead of editing in place (default: in place)")
        e.add_argument("--force", action="store_true", help="overwrite an existing -o file")
        e.set_defaults(func=cmd_scenario_edit)


def _add_edit_add(esub):
    e = esub.add_parser("add", help="add a box obstacle")
    e.add_argument("name", help="the new geom's name")
    e.add_argument("--pos", type=_float, nargs=2, required=True, metavar=("X", "Y"),
                   help="centre in m (required)")
    e.add_argument("--size", type=_positive, nargs=2, required=True, metavar=("HX", "HY"),
                   help="half-extents in m (required)")
    e.add_argument("--yaw", type=_float, help="degrees (default 0)")
    e.add_argument("--height", type=_positive, default=0.5, help="m")


def _add_edit_move(esub):
    e = esub.add_parser("move", help="move a box, the start or the goal")
    e.add_argument("name", help="a box's geom name, start or goal")
    e.add_argument("--pos", type=_float, nargs=2, required=True, metavar=("X", "Y"),
                   help="new centre in m (required)")
    e.add_argument("--yaw", type=_float,
                   help="degrees (box yaw or start heading; default: unchanged)")


def _add_edit_rotate(esub):
    e = esub.add_parser("rotate", help="set a box's yaw or the start heading")
    e.add_argument("name", help="a box's geom name or start")
    e.add_argument("--yaw", type=_float, required=True, help="degrees (required)")


def _add_edit_resize(esub):
    e = esub.add_parser("resize", help="resize a box (half-extents, height) or the goal radius")
    e.add_argument("name", help="a box's geom name or goal")
    e.add_argument("--size", type=_positive, nargs=2, metavar=("HX", "HY"),
                   help="new half-extents in m (default: unchanged)")
    e.add_argument("--height", type=_positive, help="new height in m (default: unchanged)")
    e.add_argument("--radius", type=_positive, help="new goal radius in m (default: unchanged)")


def _add_edit_remove(esub):
    e = esub.add_parser("remove", help="remove a box")
    e.add_argument("name", help="a box's geom name")


def register_demo(sub, parser_class):
    s = sub.add_parser("demo", help="the main job: train Q-OSELM on paper_fig7, video + report")
    s.add_argument("--out", default="runs/demo", help="run directory")
    s.add_argument("--episodes", type=_positive_int, default=40, help="training episodes")
    s.add_argument("--seed", type=_nonneg_int, default=0, help="random seed")
    s.add_argument("--fps", type=_positive, default=12.0,
                   help="video frame rate (12 = 3x real time at 0.25 s per decision)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_demo)


def register_bench(sub, parser_class):
    s = sub.add_parser("bench", help="benchmarks (ratios measured side by side)")
    s.add_argument("which", choices=["env", "learn", "render", "sweep", "cartpole", "studio",
                                     "trust", "all", "acrobot", "mountaincar"],
                   help="which benchmark: env, learn, render, sweep, cartpole (QOSELM vs SB3 "
                        "DQN on CartPole-v1), studio (the studio page's redraw times in "
                        "headless Chromium), trust (what the run-directory checks cost a "
                        "training run), all, or acrobot / mountaincar (QOSELM's final model vs "
                        "SB3 DQN's on Acrobot-v1 / MountainCar-v0, rl-zoo's budget)")
    s.add_argument("--json", action="store_true", help="print the result as JSON")
    s.add_argument("--steps", type=_positive_int, default=2000, help="control steps (env)")
    s.add_argument("--seeds", type=_nonneg_int, nargs="+", metavar="SEED",
                   help="seeds of bench cartpole / acrobot / mountaincar (default: 0 1 2)")
    s.add_argument("--budget", type=_positive_int, default=None, metavar="STEPS",
                   help="training steps of bench acrobot / mountaincar (default: rl-zoo's "
                        "100,000 / 120,000)")
    from .experiments.executor import add_engine_args

    add_engine_args(s)  # bench sweep --engine ray: Ray beside local processes
    s.set_defaults(func=cmd_bench)


def main(argv=None) -> int:
    return _flushed(_main(argv))


def _main(argv=None) -> int:
    import os
    import warnings

    try:  # mujoco loads its GL back end (MUJOCO_GL) on import; some fail right there
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # glfw warns without a display; render says why
            import mujoco  # noqa: F401
    except KeyboardInterrupt:  # Ctrl-C while MuJoCo loads: an interrupt, not a GL problem
        print("qoselm-mj: interrupted", file=sys.stderr)
        return 130
    except (ImportError, RuntimeError, AttributeError, OSError) as e:
        cause = e
        while cause is not None and not isinstance(cause, KeyboardInterrupt):
            cause = cause.__cause__ or cause.__context__
        if cause is not None:  # the interrupt surfaced as an import error
            print("qoselm-mj: interrupted", file=sys.stderr)
            return 130
        msg = " ".join(str(e).split()) or type(e).__name__
        print(f"qoselm-mj: error: cannot load MuJoCo with MUJOCO_GL="
              f"{os.environ.get('MUJOCO_GL', '(unset)')}: {msg} (unset it, or MUJOCO_GL=egl "
              f"for off-screen rendering)", file=sys.stderr)
        return 2
    errors = _user_errors()
    args = None
    try:
        try:
            args = build_parser().parse_args(argv)
        except SystemExit as e:  # --help, --version
            return int(e.code or 0)
        for name in ("out", "output", "config", "tensorboard"):  # '' is no path (and no default)
            if getattr(args, name, None) == "":
                flag = {"out": "--out", "output": "-o/--output"}.get(name, f"--{name}")
                raise UsageError(f"{flag}: an empty path; give a file or folder name")
        rc = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe or a full disk is handled below, like any write
        return rc
    except errors as e:
        msg = " ".join(str(e).split())
        if not msg.startswith("qoselm-mj"):
            msg = f"qoselm-mj: error: {msg}"
        else:
            msg = msg.replace(": ", ": error: ", 1) if ": error:" not in msg else msg
        print(msg, file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("qoselm-mj: interrupted" + _resume_hint(args, argv), file=sys.stderr)
        return 130
    except BrokenPipeError:  # `qoselm-mj ... | head`: the reader left; not an error of ours
        _quiet_stdout()
        return 141
    except OSError as e:  # the system refused (disk full, read-only, ...): files stay whole
        if e.errno is None:
            raise
        _quiet_stdout()  # what could not be written stays unwritten, also at exit
        _system_error(e)
        return 1


def _system_error(e: OSError) -> None:
    where = f"{e.filename}: " if e.filename else ""
    print(f"qoselm-mj: error: {where}{e.strerror or e}", file=sys.stderr)


def _flushed(rc: int) -> int:
    """Flush what an error path left in stdout now, so a closed pipe or a full disk is
    one line here, not a traceback at exit (the success path flushes inside _main)."""
    try:
        sys.stdout.flush()
    except BrokenPipeError:
        _quiet_stdout()
        return 141
    except OSError as e:
        _quiet_stdout()
        _system_error(e)
        return rc or 1
    return rc


def _quiet_stdout():
    """Point stdout at /dev/null so the interpreter's final flush cannot fail again."""
    import os

    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass


def _resume_hint(args, argv) -> str:
    """'; resume with: COMMAND' for the commands that continue where they stopped."""
    import shlex

    command = getattr(args, "command", None)
    if command == "train" and getattr(args, "out", None):
        from .training.rundir import RunDir

        if not RunDir(args.out).is_run():
            return ""  # interrupted before the run directory existed: nothing to resume
        cmd = ["qoselm-mj", "train", "--out", str(args.out), "--resume"]
        if args.resume and args.episodes is not None:  # not saved in the run's config.toml
            cmd += ["--episodes", str(args.episodes)]
        if args.resume and args.tensorboard is not None:
            cmd += ["--tensorboard", args.tensorboard]
        return f"; resume with: {shlex.join(cmd)}"
    if command in ("demo", "reproduce"):  # finished runs are reused, the rest resumed
        words = sys.argv[1:] if argv is None else list(argv)
        return f"; run the same command again to continue: {shlex.join(['qoselm-mj', *words])}"
    return ""


if __name__ == "__main__":
    sys.exit(main())
