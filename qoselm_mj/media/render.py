"""The render command: a video of one episode of a run, or a still of all its paths.

    qoselm-mj render runs/q-oselm_paper_fig7_s0                      # RUN/video_best.mp4
    qoselm-mj render runs/q-oselm_paper_fig7_s0 --episode 12 --beams --camera chase
    qoselm-mj render runs/q-oselm_paper_fig7_s0 --still              # RUN/paths.png

The work is `replay.RunRenderer`'s; this module checks the flags and names the output.
"""

from __future__ import annotations

import argparse
import contextlib
import re
from pathlib import Path

from .. import argtypes
from ..fileio import check_output
from .frame import STILL_SAMPLES, VIDEO_SAMPLES, parse_size, write_png
from .gl import RenderError
from .replay import KINDS, RunRenderer, parse_episode

# The names of the videos `render` writes into a run (default_output; report embeds the
# MP4 ones).
VIDEO_NAME = re.compile(r"video_(first|last|best|greedy|\d+)(_(greedy|train))?\.(mp4|gif)")


def default_output(run_path, which, kind_given: str | None, still: bool, gif: bool):
    """RUN/video_<episode>[_<kind>].mp4|.gif, or RUN/paths[_<kind>].png for --still."""
    suffix = f"_{kind_given}" if kind_given else ""
    if still:
        return Path(run_path) / f"paths{suffix}.png"
    return Path(run_path) / f"video_{which}{suffix}{'.gif' if gif else '.mp4'}"


def _cmd_render(args):
    try:
        size = parse_size(args.size)
    except ValueError as e:
        raise RenderError(f"--size: {e}") from None
    if args.still and (args.gif or args.beams or args.camera != "top" or args.fps
                       or args.episode is not None):
        raise RenderError("--still draws all paths from above; it takes only --kind, --size "
                          "and -o")
    which = args.episode if args.episode is not None else "best"
    if which == "greedy" and args.kind == "train":
        raise RenderError("--episode greedy rolls out the saved agent greedily; --kind "
                          "train does not apply")
    out = Path(args.output) if args.output else None
    if out is not None:
        want = ".png" if args.still else (".gif" if args.gif else None)
        ext = out.suffix.lower()
        if want and ext != want:
            raise RenderError(f"{out}: must end in {want}"
                              + (" with --still" if args.still else " with --gif"))
        if not want and ext not in (".mp4", ".gif"):
            raise RenderError(f"{out}: a video must end in .mp4 (or .gif)")
    samples = args.msaa if args.msaa is not None else (STILL_SAMPLES if args.still
                                                      else VIDEO_SAMPLES)
    with RunRenderer(args.run, size, samples=samples) as rr, contextlib.ExitStack() as hold:
        explicit = out is not None
        if out is None:  # the project's own output name in the run: rewritten as it is
            out = default_output(rr.run.path, which, args.kind, args.still, args.gif)
        into_run = out.resolve().parent == rr.run.path.resolve()
        # The run's own output is rewritten as it is; a file there its records do not
        # name (a user's look-alike) only with --force.
        check_output(out, force=args.force or (not explicit and rr.run.is_recorded(out)))
        if args.still:
            img = rr.still(args.kind)
            if into_run:  # writing into the run: its one writer, recorded
                hold.enter_context(rr.run.lock("render"))
                with rr.run.output(out) as made:
                    write_png(made, img)
            else:
                write_png(out, img)
            print(f"wrote {out}")
            return 0
        ep = rr.episode(which, args.kind)
        if into_run:
            hold.enter_context(rr.run.lock("render"))
        with rr.run.output(out) if into_run else contextlib.nullcontext(out) as made:
            info = rr.video(ep, made, fps=args.fps, camera=args.camera, beams=args.beams,
                            hold_s=args.hold, text=not args.no_text)
    what = ep.title + ("" if ep.number is None or which == ep.number else f" ({which})")
    print(f"wrote {out}: {what}, {ep.steps} steps, {ep.outcome}; {info['frames']} frames "
          f"{size[0]}x{size[1]} at {info['fps']:g} fps")
    return 0


def register_cli(sub, parser_class):
    def episode(text):
        try:
            return parse_episode(text)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    fps = argtypes.number(0.0, 240.0, lo_open=True)
    seconds = argtypes.number(0.0, 60.0)

    p = sub.add_parser(
        "render", help="video of an episode of a run, or a still of all its paths",
        description="Replay the stored MuJoCo states (qpos/qvel) of one episode of a run "
                    "directory exactly (no re-simulation) into an H.264 MP4 (or a GIF), "
                    "with the route so far (red), the planner's shortest path (blue), start "
                    "and goal, optionally the rangefinder beams, and a text line (episode, "
                    "step, return so far, outcome).  --still draws every stored path over "
                    "the arena instead (early episodes faint, later ones strong).")
    p.add_argument("run", help="run directory (from qoselm-mj train)")
    p.add_argument("--episode", type=episode, default=None,
                   help="N (1-based), first, last, best (default) or greedy.  best: of the "
                        "stored episodes whose rollout of --kind reached the goal, the one "
                        "with the shortest path; if none did, the one with the highest "
                        "return (earliest on ties).  greedy: roll out the agent saved in "
                        "the checkpoint greedily now and render that")
    p.add_argument("--kind", choices=KINDS, default=None,
                   help="which stored rollout of the episode: greedy (the evaluation "
                        "after training episode N; default when stored) or train (the "
                        "exploring, learning episode)")
    p.add_argument("--camera", choices=("top", "chase"), default="top",
                   help="top: the whole arena from above (default); chase: behind the robot")
    p.add_argument("--size", default="640x480", help="WxH, multiples of 16 (default 640x480)")
    p.add_argument("--fps", type=fps, default=None,
                   help="frames per second (default 1 / control_timestep: real time)")
    p.add_argument("--hold", type=seconds, default=1.0,
                   help="seconds to hold the last frame (default 1)")
    p.add_argument("--beams", action="store_true", help="draw the rangefinder beams")
    p.add_argument("--no-text", action="store_true", help="no text line")
    p.add_argument("--gif", action="store_true", help="write a GIF instead of an MP4")
    p.add_argument("--force", action="store_true",
                   help="replace an existing -o file (a run's records never)")
    p.add_argument("--msaa", type=int, choices=(0, 2, 4, 8), default=None,
                   help=f"anti-aliasing samples (default {VIDEO_SAMPLES} for videos: "
                        f"fastest; {STILL_SAMPLES} for --still)")
    p.add_argument("--still", action="store_true",
                   help="a PNG of all stored paths of --kind (default RUN/paths.png)")
    p.add_argument("-o", "--output",
                   help="output file (default RUN/video_<episode>[_<kind>].mp4|.gif)")
    p.set_defaults(func=_cmd_render)

