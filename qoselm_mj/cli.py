"""The `qoselm-mj` command line.

Every user error (bad flag, bad file, missing run, ...) ends with one line on stderr,
``qoselm-mj: error: ...``, and exit status 2, with no traceback and nothing written.
"""

from __future__ import annotations

import argparse
import json
import sys

from . import argtypes


class UsageError(ValueError):
    """A bad command-line request (one-line message)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse's default prints the usage too)
        raise UsageError(f"{self.prog}: {message}")


def _user_errors():
    """Exception classes whose message is shown as the one-line error."""
    from .editing import EditError
    from .fileio import OutputError
    from .generator import GenerationError
    from .render import RenderError
    from .scenario import ScenarioError

    errs = [UsageError, ScenarioError, EditError, GenerationError, OutputError, RenderError]
    for mod, name in (("train", "TrainError"), ("config", "ConfigError"),
                      ("rundir", "RunError"), ("report", "ReportError"),
                      ("experiments", "ExperimentError"), ("trace", "TraceError")):
        try:
            m = __import__(f"qoselm_mj.{mod}", fromlist=[name])
        except ModuleNotFoundError as e:
            if e.name != f"qoselm_mj.{mod}":
                raise
            continue
        errs.append(getattr(m, name))
    return tuple(errs)


_float = argtypes.number()
_positive = argtypes.number(0.0, lo_open=True)
_nonneg_int = argtypes.integer(0)
_positive_int = argtypes.integer(1)


# ------------------------------------------------------------------------------ commands

def cmd_list(args):
    from .scenario import load_scenario, shipped_scenarios

    for name, path in shipped_scenarios().items():
        try:
            print(load_scenario(path).summary())
        except ValueError as e:
            print(f"{name}: BROKEN: {e}")
    return 0


def cmd_scenario_check(args):
    from .scenario import load_scenario

    print(load_scenario(args.file).summary())
    return 0


def cmd_scenario_new(args):
    from pathlib import Path

    from .fileio import check_writable, write_text
    from .generator import generate
    from .scenario import load_scenario

    out = Path(args.output)
    if out.exists() and not args.force:
        raise UsageError(f"{out}: already exists (use --force to overwrite)")
    check_writable(out)
    text = generate(args.obstacles, args.seed, arena=tuple(args.arena),
                    clearance=args.clearance, name=args.name or out.stem)
    write_text(out, text)
    print(load_scenario(out).summary())
    print(f"wrote {out}")
    return 0


def cmd_scenario_preview(args):
    from .fileio import check_writable
    from .render import parse_size, preview_scenario
    from .scenario import load_scenario

    try:
        size = parse_size(args.size)
    except ValueError as e:
        raise UsageError(f"--size: {e}") from None
    check_writable(args.output)
    sc = load_scenario(args.file)
    preview_scenario(sc, args.output, size)
    print(f"wrote {args.output}")
    return 0


def cmd_scenario_edit(args):
    from .editing import ScenarioEditor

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
    sc = ed.save(args.output)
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
    from .render import RunRenderer
    from .report import write_report
    from .rundir import RunDir
    from .train import summarize, train

    cfg = resolve("q-oselm", None, None, scenario="paper_fig7", episodes=args.episodes,
                  seed=args.seed)
    out = Path(args.out)
    run = RunDir(out)
    if run.is_run():
        from .experiments import _toml_roundtrip

        if run.load_config() != _toml_roundtrip(cfg):
            raise UsageError(f"{out}: holds a run with other settings; use --out elsewhere")
        if not run.status().get("complete"):
            train(cfg, out, resume=True, quiet=args.quiet)
    else:
        train(cfg, out, quiet=args.quiet)
    s = summarize(run.read_metrics())
    video = out / "video_greedy.mp4"
    with RunRenderer(run) as rr:
        ep = rr.episode("greedy")
        rr.video(ep, video, fps=args.fps)
    rep = write_report([out], out / "report.html", video=True)
    conv = s["converged_at"]
    err = s["path_error_at_convergence"]
    print(f"trained Q-OSELM on paper_fig7 for {s['episodes']} episodes: "
          + (f"converged at episode {conv}, path error {100 * err:.1f}%" if conv else
             "did not converge") + f"; greedy episode now: {ep.outcome}")
    print(f"video:  {video}")
    print(f"report: {rep['path']}")
    return 0


def cmd_bench(args):
    from . import bench

    which = args.which
    if which == "env":
        res = bench.bench_env_substeps(steps=args.steps)
    else:
        fn = getattr(bench, f"bench_{which}", None)
        if fn is None:
            raise UsageError(f"bench: unknown benchmark {which!r}")
        res = fn()
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(bench.format_result(res))
    return 0


# ------------------------------------------------------------------------------ parser

def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="qoselm-mj", description="Q-OSELM / PSO-ELM robot navigation in MuJoCo")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    s = sub.add_parser("list", help="the shipped scenarios")
    s.set_defaults(func=cmd_list)

    sc = sub.add_parser("scenario", help="check, generate, preview and edit scenario files")
    ssub = sc.add_subparsers(dest="scenario_command", required=True, parser_class=_Parser)

    s = ssub.add_parser("check", help="check a scenario file")
    s.add_argument("file")
    s.set_defaults(func=cmd_scenario_check)

    s = ssub.add_parser("new", help="write a random, reachable scenario")
    s.add_argument("--obstacles", type=_nonneg_int, required=True)
    s.add_argument("--seed", type=_nonneg_int, required=True)
    s.add_argument("--arena", type=_positive, nargs=2, default=[10.0, 10.0], metavar=("W", "H"))
    s.add_argument("--clearance", type=_float, default=0.3,
                   help="free width kept around a corridor from start to goal (m)")
    s.add_argument("--name", help="model name (default: the file name)")
    s.add_argument("-o", "--output", required=True)
    s.add_argument("--force", action="store_true", help="overwrite an existing file")
    s.set_defaults(func=cmd_scenario_new)

    s = ssub.add_parser("preview", help="top-down PNG with start, goal and the shortest path")
    s.add_argument("file")
    s.add_argument("-o", "--output", required=True)
    s.add_argument("--size", default="640x480")
    s.set_defaults(func=cmd_scenario_preview)

    ed = ssub.add_parser("edit", help="add, move, rotate, resize or remove a box; move start/goal")
    ed.add_argument("file")
    esub = ed.add_subparsers(dest="op", required=True, parser_class=_Parser)
    e = esub.add_parser("add", help="add a box obstacle")
    e.add_argument("name")
    e.add_argument("--pos", type=_float, nargs=2, required=True, metavar=("X", "Y"))
    e.add_argument("--size", type=_positive, nargs=2, required=True, metavar=("HX", "HY"),
                   help="half-extents (m)")
    e.add_argument("--yaw", type=_float, help="degrees")
    e.add_argument("--height", type=_positive, default=0.5)
    e = esub.add_parser("move", help="move a box, the start or the goal")
    e.add_argument("name")
    e.add_argument("--pos", type=_float, nargs=2, required=True, metavar=("X", "Y"))
    e.add_argument("--yaw", type=_float, help="degrees (box yaw or start heading)")
    e = esub.add_parser("rotate", help="set a box's yaw or the start heading")
    e.add_argument("name")
    e.add_argument("--yaw", type=_float, required=True, help="degrees")
    e = esub.add_parser("resize", help="resize a box (half-extents, height) or the goal radius")
    e.add_argument("name")
    e.add_argument("--size", type=_positive, nargs=2, metavar=("HX", "HY"))
    e.add_argument("--height", type=_positive)
    e.add_argument("--radius", type=_positive)
    e = esub.add_parser("remove", help="remove a box")
    e.add_argument("name")
    for e in esub.choices.values():
        e.add_argument("-o", "--output", help="write here instead of editing in place")
    ed.set_defaults(func=cmd_scenario_edit)

    s = sub.add_parser("demo", help="the main job: train Q-OSELM on paper_fig7, video + report")
    s.add_argument("--out", default="runs/demo")
    s.add_argument("--episodes", type=_positive_int, default=40)
    s.add_argument("--seed", type=_nonneg_int, default=0)
    s.add_argument("--fps", type=_positive, default=12.0,
                   help="video frame rate (12 = 3x real time at 0.25 s per decision)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_demo)

    s = sub.add_parser("bench", help="benchmarks (ratios measured side by side)")
    s.add_argument("which", choices=["env", "learn", "render", "sweep", "all"])
    s.add_argument("--json", action="store_true")
    s.add_argument("--steps", type=_nonneg_int, default=2000, help="control steps (env)")
    s.set_defaults(func=cmd_bench)

    _register_extra(sub)
    return p


def _register_extra(sub):
    """Commands from later modules (training, rendering, experiments) register here."""
    for mod in ("train", "render", "report", "experiments", "trace"):
        try:
            m = __import__(f"qoselm_mj.{mod}", fromlist=["register_cli"])
        except ModuleNotFoundError as e:
            if e.name != f"qoselm_mj.{mod}":
                raise
            continue
        reg = getattr(m, "register_cli", None)
        if reg is not None:
            reg(sub, _Parser)


def main(argv=None) -> int:
    import os
    import warnings

    try:  # mujoco loads its GL back end (MUJOCO_GL) on import; some fail right there
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # glfw warns without a display; render says why
            import mujoco  # noqa: F401
    except (ImportError, RuntimeError, AttributeError, OSError) as e:
        msg = " ".join(str(e).split()) or type(e).__name__
        print(f"qoselm-mj: error: cannot load MuJoCo with MUJOCO_GL="
              f"{os.environ.get('MUJOCO_GL', '(unset)')}: {msg} (unset it, or MUJOCO_GL=egl "
              f"for off-screen rendering)", file=sys.stderr)
        return 2
    errors = _user_errors()
    try:
        args = build_parser().parse_args(argv)
        return int(args.func(args) or 0)
    except errors as e:
        msg = " ".join(str(e).split())
        if not msg.startswith("qoselm-mj"):
            msg = f"qoselm-mj: error: {msg}"
        else:
            msg = msg.replace(": ", ": error: ", 1) if ": error:" not in msg else msg
        print(msg, file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("qoselm-mj: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
