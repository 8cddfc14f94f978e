"""REPORT.html beside REPORT.md for `qoselm-mj reproduce`: the same text and tables as a
page to look at, the plots embedded, and per experiment the still of one of its runs
(all greedy paths of the seed-0 run over its arena, as `render --still` draws it).

The page is one self-contained file (PNG data: URIs, the run report's style sheet); it is
made from REPORT.md's own lines (a small reader of the Markdown that report_md writes:
headings, paragraphs, bullet lists, tables, code blocks, images, `code` and **bold**), so
the two never disagree.  Stills are cached as OUT/plots/still_EXPERIMENT.png and drawn
again only when their run changed.
"""

from __future__ import annotations

import base64
import html
import re
from pathlib import Path

# REPORT.md's section headings -> the experiment, and the runs whose still shows it
# (the first one present under OUT/runs/; else the first name starting with the prefix).
SECTIONS = (
    ("Table 1", "table1", ("table1_qoselm_s0", "table1_td_s0"), "table1_"),
    ("Sec. 4.2, phase 1", "pso10", ("pso10_s0",), "pso10_s"),
    ("Sec. 4.2, phase 2", "pso14", ("pso14_s0",), "pso14_s"),
    ("Figs. 10-12", "adapt", ("adapt_s0",), "adapt_s"),
    ("Fig. 13", "fig13", ("fig13_psoelm_s0", "fig13_qoselm_s0"), "fig13_"),
    ("Beyond the paper: generalisation", "heldout", ("heldout_q-oselm_s0",), "heldout_"),
    ("Beyond the paper: hand-made", "hand", (), "hand_"),
    ("A standard deep-RL baseline", "dqn", ("dqn_s0",), "dqn_s"),
    ("Beyond the paper: what keeps", "ablate", (), "ablate_"),
    ("Beyond the paper: the new learners", "learners",
     ("learners_pso14_influence_0.3_q-oselm-ensemble_s0",), "learners_pso14_"),
)

STILL_SIZE = (640, 480)


def _e(x) -> str:
    return html.escape(str(x), quote=True)


def _inline(text: str) -> str:
    """`code`, **bold**, *emphasis*; everything else escaped."""
    out = []
    for i, part in enumerate(re.split(r"(`[^`]*`)", text)):
        if i % 2:
            out.append(f"<code>{_e(part[1:-1])}</code>")
            continue
        s = _e(part)
        s = re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", s)
        s = re.sub(r"(?<![\w*])\*(?!\s)(.+?)(?<!\s)\*(?![\w*])", r"<em>\1</em>", s)
        out.append(s)
    return "".join(out)


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def _png_uri(path: Path) -> str | None:
    if path.is_symlink() or not path.is_file():
        return None
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def markdown_to_html(md: str, out: Path, figures: dict | None = None) -> str:
    """The body HTML of REPORT.md's lines; images (only files under OUT/plots/) embedded;
    figures: {experiment: HTML} inserted at the end of that experiment's section."""
    figures = figures or {}
    lines = md.splitlines()
    body: list[str] = []
    para: list[str] = []
    pending: list[str] = []
    i = 0

    def flush():
        if para:
            body.append("<p>" + _inline(" ".join(para)) + "</p>")
            para.clear()

    while i < len(lines):
        ln = lines[i]
        if not ln.strip():
            flush()
            i += 1
            continue
        m = re.match(r"(#{1,4}) (.*)", ln)
        if m:
            flush()
            level, text = len(m.group(1)), m.group(2)
            if level <= 2 and pending:  # the still closes its experiment's section
                body.append(pending.pop())
            body.append(f"<h{level}>{_inline(text)}</h{level}>")
            for prefix, key, *_ in SECTIONS:
                if level == 2 and text.startswith(prefix) and key in figures:
                    pending.append(figures.pop(key))
            i += 1
            continue
        if ln.startswith("```"):
            flush()
            j = i + 1
            while j < len(lines) and not lines[j].startswith("```"):
                j += 1
            body.append("<pre>" + _e("\n".join(lines[i + 1:j])) + "</pre>")
            i = j + 1
            continue
        if ln.startswith("|") and i + 1 < len(lines) and re.fullmatch(
                r"\|?(\s*:?-+:?\s*\|)+\s*:?-*:?\s*", lines[i + 1].strip()):
            flush()
            head = _cells(ln)
            rows = []
            j = i + 2
            while j < len(lines) and lines[j].startswith("|"):
                rows.append(_cells(lines[j]))
                j += 1
            t = ['<table class="repro">', "<tr>" + "".join(f"<th>{_inline(h)}</th>"
                                                         for h in head) + "</tr>"]
            t += ["<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in rows]
            body.append('<div class="tablewrap">' + "\n".join(t) + "</table></div>")
            i = j
            continue
        m = re.fullmatch(r"!\[([^\]]*)\]\(([^)]+)\)", ln.strip())
        if m:
            flush()
            alt, src = m.group(1), m.group(2)
            target = (out / src).resolve()
            uri = _png_uri(out / src) if target.parent == (out / "plots").resolve() else None
            body.append(f'<figure><img data-role="plot" alt="{_e(alt)}" src="{uri}">'
                        f"<figcaption>{_e(alt)}</figcaption></figure>" if uri else
                        f"<p><small>(plot {_e(src)} missing)</small></p>")
            i += 1
            continue
        if re.match(r"[*-] ", ln):
            flush()
            items = []
            while i < len(lines) and (re.match(r"[*-] ", lines[i]) or (
                    lines[i].startswith("  ") and items)):
                if re.match(r"[*-] ", lines[i]):
                    items.append(lines[i][2:].strip())
                else:
                    items[-1] += " " + lines[i].strip()
                i += 1
            body.append("<ul>" + "".join(f"<li>{_inline(t)}</li>" for t in items) + "</ul>")
            continue
        para.append(ln.strip())
        i += 1
    flush()
    return "\n".join(body + pending + list(figures.values()))


def _still_run(out: Path, names, prefix):
    from ..training.rundir import RunDir

    runs = out / "runs"
    for n in names:
        if RunDir(runs / n).is_run():
            return RunDir(runs / n)
    for p in sorted(runs.glob(prefix + "*")) if runs.is_dir() else ():
        if RunDir(p).is_run():
            return RunDir(p)
    return None


def experiment_stills(out: Path, experiments) -> dict:
    """{experiment: figure HTML}: the greedy paths of one run of each experiment, drawn
    into OUT/plots/still_KEY.png when missing or older than the run's metrics."""
    import imageio.v3 as iio

    from ..fileio import atomic_path
    from ..media.frame import STILL_SAMPLES
    from ..media.replay import RunRenderer

    figs = {}
    for _, key, names, prefix in SECTIONS:
        if key not in experiments:
            continue
        run = _still_run(out, names, prefix)
        if run is None:
            continue
        png = out / "plots" / f"still_{key}.png"
        note = ""
        try:
            fresh = png.is_file() and not png.is_symlink() and \
                png.stat().st_mtime >= run.metrics_path.stat().st_mtime
            if not fresh:
                with RunRenderer(run, STILL_SIZE, samples=STILL_SAMPLES) as rr:
                    img = rr.still()
                png.parent.mkdir(exist_ok=True)
                with atomic_path(png) as tmp:
                    iio.imwrite(tmp, img, extension=".png")
        except Exception as e:  # a still is a picture, not a result: say why, go on
            note = f"no still of {run.path.name}: {' '.join(str(e).split())}"
        uri = None if note else _png_uri(png)
        caption = (f"{run.path.name}: every greedy path of the run over its arena (faint = "
                   f"early episodes; red = the route, blue = the shortest path)")
        figs[key] = (f'<figure class="still"><img data-role="still" alt="{_e(caption)}" '
                     f'src="{uri}"><figcaption>{_e(caption)}</figcaption></figure>' if uri
                     else f"<p><small>{_e(note or 'no still')}</small></p>")
    return figs


CSS_EXTRA = """
.tablewrap{max-width:100%;overflow-x:auto}
table.repro td{font-size:.88em}
pre{background:#f6f6f6;padding:.6em;overflow-x:auto;font-size:.8em;white-space:pre-wrap}
figure.still img{max-width:640px}
"""


def write_report_html(out: Path, md: str, experiments) -> Path:
    """OUT/REPORT.html from REPORT.md's text `md`."""
    from ..fileio import write_text
    from ..media.report import CSS, JS

    figs = experiment_stills(out, experiments)
    body = markdown_to_html(md, out, figs)
    page = ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
            f"<title>Reproduction of the paper's experiments</title><style>{CSS}{CSS_EXTRA}"
            f"</style></head><body>\n{body}\n<script>{JS}</script></body></html>\n")
    path = out / "REPORT.html"
    write_text(path, page)
    return path
