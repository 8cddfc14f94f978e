"""One self-contained HTML page about one or several training runs.

    qoselm-mj report runs/q-oselm_paper_fig7_s0                 # -> RUN/report.html
    qoselm-mj report runs/a runs/b runs/c -o compare.html      # several: one page

Per run: the configuration, an outcome summary (converged at = the first episode
whose greedy evaluation succeeds and so do the next 4, as in `train.summarize`), learning
curves (return, greedy success, greedy path error per episode), the still of all greedy
paths over the arena and a video of the best episode (rendered into RUN/video_best.mp4
if the run has no video yet).  Several runs add a comparison table and overlaid curves.

Everything is embedded as data: URIs (PNG images, the H.264 MP4 in a <video> element),
so the page is one file that opens anywhere; a video larger than `embed_limit_mb` is
written beside the page instead and linked relatively.
"""

from __future__ import annotations

import base64
import contextlib
import datetime
import html
import math
import os
import shutil
from pathlib import Path

import numpy as np

from ..errors import QoselmError
from ..fileio import OutputError, check_output, check_writable, write_text
from ..training.rundir import RunDir, RunError
from .curves import config_groups, curves_png, flatten_config

EMBED_LIMIT_MB = 20.0


class ReportError(QoselmError, ValueError):
    """A report that cannot be made (one-line message)."""


# ------------------------------------------------------------------------------ data

def run_summary(rows: list[dict]) -> dict:
    """train.summarize plus rates and the best greedy path error."""
    from ..training.train import summarize

    s = summarize(rows)
    n = len(rows)
    g = [bool(r.get("greedy_success")) for r in rows]
    errs = [r.get("greedy_path_error") for r in rows if r.get("greedy_success")]
    errs = [e for e in errs if e is not None]
    last = g[-10:]
    s.update({
        "greedy_success_rate": (sum(g) / n) if n else None,
        "greedy_success_rate_last10": (sum(last) / len(last)) if last else None,
        "train_success_rate": (s["train_successes"] / n) if n else None,
        "greedy_collisions": int(sum(bool(r.get("greedy_collision")) for r in rows)),
        "best_greedy_path_error": min(errs) if errs else None,
        "shortest_length": rows[0].get("shortest_length") if rows else None,
        "env_steps": int(sum(int(r.get("steps") or 0) for r in rows)),
        "env_steps_to_convergence": None if s["converged_at"] is None else int(sum(
            int(r.get("steps") or 0) for r in rows if r["episode"] <= s["converged_at"])),
    })
    return s


class _Run:
    def __init__(self, path):
        self.run = RunDir(path)
        self.cfg = self.run.load_config()
        self.rows = self.run.read_metrics()
        if not self.rows:
            raise RunError(f"{self.run.path}: metrics.csv has no episodes yet")
        self.run.check_records(self.rows)  # one run's records, not a mix of several
        self.summary = run_summary(self.rows)
        self.status = self.run.status()
        self.name = self.run.path.name or str(self.run.path)

    def series(self, key: str) -> np.ndarray:
        return np.array([np.nan if r.get(key) is None else float(r[key]) for r in self.rows])

    @property
    def episodes(self) -> np.ndarray:
        return np.array([r["episode"] for r in self.rows])

    @property
    def env_steps(self) -> np.ndarray:
        """Training environment steps taken by the end of each episode (greedy evaluation
        episodes not counted, as in SB3's num_timesteps and the TensorBoard logs)."""
        return np.cumsum([int(r.get("steps") or 0) for r in self.rows])


def find_video(run: RunDir) -> Path | None:
    """RUN/video_best.mp4, else the newest video `render` wrote into RUN, else None.

    Only regular MP4 files are embedded: a link (which could point anywhere) or a file
    that is not an MP4 is refused (ReportError)."""
    from .render import VIDEO_NAME

    best = run.path / "video_best.mp4"
    if best.exists() or best.is_symlink():
        vids = [best]
    else:
        vids = sorted((p for p in run.path.glob("video_*.mp4") if VIDEO_NAME.fullmatch(p.name)),
                      key=lambda p: p.lstat().st_mtime)[-1:]
    for v in vids:
        if v.is_symlink():
            raise ReportError(f"{v}: is a symbolic link; a report embeds only the run's own "
                              f"videos (remove it, or use --no-video)")
        if not v.is_file():
            raise ReportError(f"{v}: not a regular file")
        with open(v, "rb") as f:
            head = f.read(12)
        if len(head) < 12 or head[4:8] != b"ftyp":
            raise ReportError(f"{v}: not an MP4 video (render it again, or use --no-video)")
        if not run.is_recorded(v):
            raise ReportError(f"{v}: not a video this run's records name (another run's or "
                              f"a copied file; render it again, or use --no-video)")
    return vids[0] if vids else None


def _render_assets(r: _Run, size, video: bool, tmpdir: Path,
                   may_write: bool = True) -> tuple[bytes | None, Path | None, str]:
    """The still (PNG bytes) and the video path (existing or rendered now) of one run.
    may_write: a video rendered now may go into the run (this process holds its lock)."""
    from .frame import STILL_SAMPLES, VIDEO_SAMPLES
    from .replay import RunRenderer

    still = None
    vid = find_video(r.run) if video else None
    note = ""
    stored = bool(r.run.stored_episodes())
    if not stored and not video:
        return None, None, "no stored episodes (train.save_trajectories off)"
    with RunRenderer(r.run, size, samples=STILL_SAMPLES) as rr:
        if stored:
            import imageio.v3 as iio

            still = iio.imwrite("<bytes>", rr.still(), extension=".png")
        if video and vid is None:
            rr.close()  # the video is rendered without multisampling: a new context
            rr.samples = VIDEO_SAMPLES
            which = "best" if stored else "greedy"
            ep = rr.episode(which)
            target = r.run.path / "video_best.mp4"
            try:
                if not may_write:
                    raise OutputError(f"{target}: the run is locked by another process")
                check_writable(target)
            except OutputError:
                target = tmpdir / f"{r.name}_video_best.mp4"
            if target.parent == r.run.path:  # into the run: recorded as the run's
                with r.run.output(target) as made:
                    rr.video(ep, made)
            else:
                rr.video(ep, target)
            vid = target
            note = f"rendered now: {ep.title}, {ep.steps} steps, {ep.outcome}"
        elif vid is not None:
            note = f"{vid.name}"
    return still, vid, note


# ------------------------------------------------------------------------------ HTML

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:2em auto;
max-width:1100px;color:#222;padding:0 1em}
h1{font-size:1.6em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}
table{border-collapse:collapse;margin:.5em 0 1em}
td,th{border:1px solid #ccc;padding:.25em .6em;text-align:left;font-size:.92em}
th{background:#f3f3f3}td.num{text-align:right;font-variant-numeric:tabular-nums}
img{max-width:100%;border:1px solid #ddd}video{max-width:100%;background:#000}
.grid{display:flex;flex-wrap:wrap;gap:1em;align-items:flex-start}
.grid figure{margin:0;flex:1 1 480px}figcaption{font-size:.85em;color:#555}
details{margin:.5em 0}small{color:#666}
table.comparison{font-size:.85em;width:100%}table.comparison td.num{white-space:nowrap}table.comparison td,table.comparison th{
padding:.2em .4em}table.comparison th{vertical-align:bottom}
table.comparison td:first-child{overflow-wrap:normal}.nb{white-space:nowrap}
"""

JS = """
window.addEventListener('load', function () {  // layout facts, for checks in a browser
  var root = document.documentElement;
  root.setAttribute('data-scroll-width', root.scrollWidth);
  document.querySelectorAll('table').forEach(function (t) {
    t.setAttribute('data-right', Math.ceil(t.getBoundingClientRect().right));
  });
});
document.querySelectorAll('video').forEach(function (v) {
  var info = v.parentElement.querySelector('.vinfo');
  v.addEventListener('loadeddata', function () {
    v.setAttribute('data-state', 'loaded');
    v.setAttribute('data-video-width', v.videoWidth);
    v.setAttribute('data-video-height', v.videoHeight);
    v.setAttribute('data-duration', v.duration.toFixed(2));
    if (info) info.textContent = v.videoWidth + 'x' + v.videoHeight + ', ' +
      v.duration.toFixed(1) + ' s';
  });
  v.addEventListener('error', function () {
    v.setAttribute('data-state', 'error ' + (v.error ? v.error.code : ''));
    if (info) info.textContent = 'this browser cannot play the video';
  });
});
"""


def _e(x) -> str:
    return html.escape(str(x), quote=True)


def _fmt(v, kind: str = "") -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if kind == "pct":
        return f"{100 * v:.1f} %"
    if kind == "s":
        return f"{v:.1f} s"
    if kind == "m":
        return f"{v:.3f} m"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


SUMMARY_ROWS = (
    ("episodes", "episodes", ""),
    ("converged at (episode)", "converged_at", ""),
    ("first greedy success (episode)", "first_greedy_success", ""),
    ("greedy success rate", "greedy_success_rate", "pct"),
    ("greedy success rate, last 10", "greedy_success_rate_last10", "pct"),
    ("training success rate", "train_success_rate", "pct"),
    ("greedy collisions", "greedy_collisions", ""),
    ("path error at convergence", "path_error_at_convergence", "pct"),
    ("final greedy path error", "final_greedy_path_error", "pct"),
    ("best greedy path error", "best_greedy_path_error", "pct"),
    ("shortest path", "shortest_length", "m"),
    ("training environment steps", "env_steps", ""),
    ("env steps to convergence", "env_steps_to_convergence", ""),
    ("wall time", "wall_s", "s"),
)

# The comparison table: (header, tooltip, summary key, format); narrow enough for a
# 1280 px page with twenty runs (every number is also in each run's own section).
COMPARISON_COLUMNS = (
    ("episodes", "training episodes", "episodes", ""),
    ("converged at", "converged at (episode): greedy success there and in the "
                    "next 4", "converged_at", ""),
    ("env steps to conv.", "training environment steps through that episode",
     "env_steps_to_convergence", ""),
    ("greedy ok", "greedy success rate over all episodes", "greedy_success_rate", "pct"),
    ("greedy ok last 10", "greedy success rate, last 10 episodes",
     "greedy_success_rate_last10", "pct"),
    ("path error at conv.", "greedy path error at convergence",
     "path_error_at_convergence", "pct"),
    ("best path error", "best greedy path error", "best_greedy_path_error", "pct"),
    ("wall", "wall time of training and greedy episodes", "wall_s", "s"),
)


def _table(rows, header=None, cls="", titles=None) -> str:
    out = [f'<table class="{cls}">']
    if header:
        tips = titles or [None] * len(header)
        out.append("<tr>" + "".join(
            f'<th title="{_e(t)}">{_e(h)}</th>' if t else f"<th>{_e(h)}</th>"
            for h, t in zip(header, tips)) + "</tr>")
    for row in rows:
        cells = []
        for i, c in enumerate(row):
            tag = "th" if (i == 0 and not header) else "td"
            num = ' class="num"' if tag == "td" and _numeric(c) else ""
            cells.append(f"<{tag}{num}>{c if isinstance(c, _Html) else _e(c)}</{tag}>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


class _Html(str):
    """A table cell that is HTML already (escaped where it holds text)."""


def _breakable_name(name: str) -> _Html:
    """A run name that may wrap only after its underscores, never inside a word
    ("q-oselm_paper_fig7_s0" -> "q-oselm_ / paper_ / fig7_ / s0", not "q- / oselm")."""
    parts = str(name).split("_")
    return _Html("_<wbr>".join(f'<span class="nb">{_e(p)}</span>' for p in parts))


def _numeric(text) -> bool:
    t = str(text).replace("%", "").replace(" s", "").replace(" m", "").strip()
    try:
        float(t)
        return True
    except ValueError:
        return False


def _img(data: bytes, alt: str, role: str) -> str:
    b64 = base64.b64encode(data).decode("ascii")
    return f'<img data-role="{role}" alt="{_e(alt)}" src="data:image/png;base64,{b64}">'


def _video(path: Path, out: Path, name: str, limit_mb: float,
           into: RunDir | None = None) -> tuple[str, str]:
    """(HTML, how) with how 'embedded' or 'beside'.  into: the run the page is written
    into (a video beside it is recorded there)."""
    size_mb = path.stat().st_size / 1e6
    if size_mb <= limit_mb:
        b64 = base64.b64encode(path.read_bytes()).decode("ascii")
        src, how = f"data:video/mp4;base64,{b64}", "embedded"
    else:
        beside = out.parent / f"{out.stem}_{name}.mp4"
        if beside.resolve() != path.resolve():
            if into is not None:
                into.put(beside, path.read_bytes())
            else:
                shutil.copyfile(path, beside)
        src, how = beside.name, "beside"
    return (f'<video data-role="episode-video" controls muted playsinline preload="auto" '
            f'src="{_e(src)}"></video>'), how


def _run_section(r: _Run, still, vid, note, out, limit_mb, index: int,
                 into: RunDir | None = None) -> tuple[str, str]:
    parts = [f'<section class="run" id="run-{index}">',
             f"<h2>{_e(r.name)}</h2>",
             f"<p><small>{_e(r.run.path.resolve())} &middot; {_e(r.cfg.get('algo'))} on "
             f"{_e(r.cfg.get('scenario'))}, seed {_e(r.cfg.get('seed'))}, "
             f"{r.status.get('episodes_done')} of {r.status.get('episodes_planned')} "
             f"episodes{'' if r.status.get('complete') else ' (incomplete)'}</small></p>",
             "<h3>Outcome</h3>",
             _table([(label, _fmt(r.summary.get(key), kind)) for label, key, kind in SUMMARY_ROWS],
                    cls="summary")]
    parts.append("<h3>Learning curves</h3>")
    parts.append(_img(curves_png([r]), f"learning curves of {r.name}", "curves"))
    parts.append('<div class="grid">')
    how = "none"
    if still is not None:
        parts.append("<figure>" + _img(still, f"greedy paths of {r.name}", "still")
                     + "<figcaption>All stored greedy paths (red; early episodes faint, later "
                       "ones strong) and the exact shortest path (blue).</figcaption></figure>")
    if vid is not None:
        tag, how = _video(vid, out, r.name, limit_mb, into)
        parts.append(f"<figure>{tag}<figcaption>{_e(note)}"
                     f"{' (file beside this page)' if how == 'beside' else ''}; "
                     f'<span class="vinfo"></span></figcaption></figure>')
    parts.append("</div>")
    parts.append(f"<details{' open' if index == 1 else ''}><summary>Configuration</summary>"
                 + _table(flatten_config(r.cfg), header=("setting", "value"), cls="config")
                 + "</details>")
    parts.append("</section>")
    return "\n".join(parts), how


def _quartile_text(values, kind="") -> str:
    xs = [v for v in values if v is not None]
    if not xs:
        return "-"
    q1, med, q3 = np.percentile(xs, [25, 50, 75])
    return f"{_fmt(float(med), kind)} [{_fmt(float(q1), kind)}, {_fmt(float(q3), kind)}]"


def _comparison(loaded: list[_Run]) -> list[str]:
    """The comparison section: one row per run, one per configuration with several runs
    (medians and quartiles over its runs), and the overlaid curves."""
    out = ["<h2>Comparison</h2>"]
    hdr = ["run", "algo", "scenario", "seed"] + [h for h, _, _, _ in COMPARISON_COLUMNS]
    tips = [None, None, None, None] + [t for _, t, _, _ in COMPARISON_COLUMNS]
    rows = [[_breakable_name(r.name), r.cfg.get("algo"), Path(str(r.cfg.get("scenario"))).stem,
             r.cfg.get("seed")] + [_fmt(r.summary.get(k), kind)
                                   for _, _, k, kind in COMPARISON_COLUMNS] for r in loaded]
    out.append(_table(rows, header=hdr, cls="comparison", titles=tips))
    groups = [(label, rs) for label, rs in config_groups(loaded) if len(rs) > 1]
    if groups:
        out.append("<h3>Configurations with several runs</h3>")
        g_rows = []
        for label, rs in groups:
            s = [r.summary for r in rs]
            conv = [x["converged_at"] for x in s]
            g_rows.append([label, len(rs), sum(c is not None for c in conv),
                           _quartile_text(conv),
                           _quartile_text([x["env_steps_to_convergence"] for x in s]),
                           _quartile_text([x["path_error_at_convergence"] for x in s], "pct"),
                           _quartile_text([x["greedy_success_rate_last10"] for x in s], "pct")])
        out.append(_table(g_rows, cls="comparison groups", header=(
            "configuration", "runs", "converged", "converged at", "env steps to conv.",
            "path error at conv.", "greedy ok last 10"), titles=(
            None, None, "runs that converged", *(
                "median [first quartile, third quartile] over the runs that have it",) * 4)))
    out.append(_img(curves_png(loaded), "learning curves of all runs", "curves-overlay"))
    return out


def write_report(runs, out=None, video: bool = True, size=(640, 480),
                 embed_limit_mb: float = EMBED_LIMIT_MB, force: bool = True) -> dict:
    """Write one HTML page about `runs` (paths of run directories) to `out` (default
    RUN/report.html for one run, ./report.html for several).  video: include a video of
    each run's best episode (rendered into RUN/video_best.mp4 if it has none).
    Returns {"path", "bytes", "runs", "videos": [embedded|beside|none, ...]}."""
    import tempfile

    runs = [runs] if isinstance(runs, (str, Path)) else list(runs)
    if not runs:
        raise ReportError("report: give at least one run directory")
    loaded = [_Run(p) for p in runs]
    names = [r.name for r in loaded]
    for i, r in enumerate(loaded):  # distinct names for sections and beside-files
        if names.count(r.name) > 1:
            r.name = f"{r.name}_{i + 1}"
    in_run = out is None and len(loaded) == 1  # RUN/report.html: the project's own output
    if out is None:
        out = loaded[0].run.path / "report.html" if len(loaded) == 1 else Path("report.html")
    out = Path(out)
    if out.suffix.lower() not in (".html", ".htm"):
        raise ReportError(f"{out}: the report must end in .html")
    # A run's records never; RUN/report.html as the run wrote it; anything else: --force.
    check_output(out, force=force or (in_run and loaded[0].run.is_recorded(out)))
    into = next((r.run for r in loaded if out.resolve().parent == r.run.path.resolve()),
                None)  # a page written into a run is recorded as the run's

    body, hows = [], []
    with tempfile.TemporaryDirectory() as tmp, contextlib.ExitStack() as hold:
        for r in loaded:  # a report written into a run holds the run's lock
            if out.resolve().parent == r.run.path.resolve():
                hold.enter_context(r.run.lock("report"))
        for i, r in enumerate(loaded):
            may_write = r.run.lock_held()
            if video and not may_write and os.access(r.run.path, os.W_OK):
                try:  # a video rendered now goes into the run only under its lock
                    hold.enter_context(r.run.lock("report"))
                    may_write = True
                except RunError:
                    pass
            still, vid, note = _render_assets(r, size, video, Path(tmp), may_write)
            section, how = _run_section(r, still, vid, note, out, embed_limit_mb, i + 1, into)
            body.append(section)
            hows.append(how)

        head = ["<h1>Training report</h1>",
                f"<p><small>qoselm-mj, generated {_e(datetime.datetime.now().isoformat(timespec='seconds'))}"
                f" &middot; converged at: the first episode whose greedy evaluation "
                f"reaches the goal and so do the next 4 (as the CLI's \"converged\"); path error: greedy path length / "
                f"shortest path - 1.</small></p>"]
        if len(loaded) > 1:
            head += _comparison(loaded)
        title = "Training report: " + ", ".join(r.name for r in loaded)
        page = ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
                f"<title>{_e(title)}</title><style>{CSS}</style></head><body>\n"
                + "\n".join(head) + "\n" + "\n".join(body)
                + f"\n<script>{JS}</script>\n</body></html>\n")
        if into is not None:  # (under the run's lock, taken above)
            into.put(out, page.encode("utf-8"))
        else:
            write_text(out, page)
    return {"path": str(out), "bytes": len(page.encode()), "runs": [str(r.run.path) for r in loaded],
            "videos": hows}


# ------------------------------------------------------------------------------ CLI

def _cmd_report(args):
    from .frame import parse_size
    from .gl import RenderError

    try:
        size = parse_size(args.size)
    except ValueError as e:
        raise RenderError(f"--size: {e}") from None
    res = write_report(args.runs, args.output, video=not args.no_video, size=size,
                       embed_limit_mb=args.embed_limit, force=args.force)
    vids = ", ".join(res["videos"])
    print(f"wrote {res['path']} ({res['bytes'] / 1e6:.1f} MB; {len(res['runs'])} run(s); "
          f"video: {vids})")
    return 0


def register_cli(sub, parser_class):
    from .. import argtypes

    limit = argtypes.number(0.0)

    p = sub.add_parser("report", help="one self-contained HTML page about one or more runs",
                       description="Configuration, outcome summary (convergence, "
                                   "success rate, path error at convergence and final, wall "
                                   "time), learning curves, the still of all greedy paths and "
                                   "a video of the best episode, all embedded in one HTML "
                                   "file; several runs add a comparison table and overlaid "
                                   "curves.")
    p.add_argument("runs", nargs="+", metavar="RUN", help="run directories")
    p.add_argument("-o", "--output",
                   help="HTML file (default RUN/report.html for one run, ./report.html for "
                        "several)")
    p.add_argument("--no-video", action="store_true", help="leave the videos out")
    p.add_argument("--force", action="store_true",
                   help="replace an existing -o file or ./report.html (a run's records never)")
    p.add_argument("--size", default="640x480", help="still and video size (default 640x480)")
    p.add_argument("--embed-limit", type=limit, default=EMBED_LIMIT_MB, metavar="MB",
                   help=f"videos larger than this are written beside the page instead of "
                        f"embedded (default {EMBED_LIMIT_MB:g})")
    p.set_defaults(func=_cmd_report)
