"""`qoselm-mj bench studio`: how soon the studio's page shows a change, measured in the
browser (headless Chromium through Playwright), on paper_pso14 with a trained run.

Each change is one arrow-key step of an obstacle (alternately right and left); the page
times, with performance.now(), the key's handler to the frame after the new shortest path
is drawn, and to the frame after the saved agent's new greedy path is drawn.  The targets
(issue 18: 100 ms and 1 s on the 2-core machine) are printed beside the medians as ratios,
never asserted.
"""

from __future__ import annotations

import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

from .document import StudioError

TARGET_PATH_MS = 100.0
TARGET_AGENT_MS = 1000.0


def _stats(values):
    v = sorted(x for x in values if x is not None)
    if not v:
        return None
    return {"median": statistics.median(v), "p90": v[min(len(v) - 1, int(0.9 * len(v)))],
            "max": v[-1], "n": len(v)}


def bench_studio(changes: int = 12, episodes: int = 20, scenario: str = "paper_pso14",
                 progress: bool = True) -> dict:
    from .browser import StudioPage, chromium, why_no_browser

    why = why_no_browser()
    if why:
        raise StudioError(f"bench studio needs a browser: {why}")
    try:
        from .server import Server, Studio
    except ImportError as e:
        raise StudioError(f"bench studio needs the 'studio' extra ({e.name or e}): "
                          f"pip install -e '.[studio]'") from None
    from ..config import resolve as resolve_config
    from ..training.train import train
    from ..world.scenario import resolve

    tmp = Path(tempfile.mkdtemp(prefix="qoselm-bench-studio-"))
    try:
        run = tmp / "run"
        if progress:
            print(f"training q-oselm on {scenario} for {episodes} episodes (seed 0) ...",
                  flush=True)
        cfg = resolve_config("q-oselm", None, None, scenario=scenario, episodes=episodes,
                             seed=0)
        t0 = time.perf_counter()
        train(cfg, run, quiet=True)
        train_s = time.perf_counter() - t0
        arena = tmp / f"{scenario}.xml"
        shutil.copy(resolve(scenario), arena)
        srv = Server(Studio(arena, run=run), port=0).start()
        try:
            with chromium() as browser:
                page = StudioPage(browser, srv.url)
                page.wait_agent()
                names = [b["name"] for b in page.state["boxes"]
                         if not b["name"].startswith("wall")]
                path_ms, agent_ms, server, rollouts, answer = [], [], [], [], []
                for k in range(changes):
                    page.js(f"window.studio.select('box', '{names[(k // 2) % len(names)]}')")
                    page.key("ArrowRight" if k % 2 == 0 else "ArrowLeft")
                    page.wait_path()
                    v = page.version
                    path_ms.append(page.bench("path", v))
                    answer.append(page.bench("path", v, "response_ms"))
                    server.append(page.result()["ms"]["total"])
                    page.wait_agent()
                    agent_ms.append(page.bench("agent", v))
                    rollouts.append(page.js("window.studio.agent"))
                    if progress:
                        print(f"  change {k + 1}/{changes}: path {path_ms[-1]:.0f} ms, "
                              f"agent {agent_ms[-1]:.0f} ms", flush=True)
                errors = page.errors
                page.close()
        finally:
            srv.stop()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    p, a = _stats(path_ms), _stats(agent_ms)
    return {
        "benchmark": "studio", "scenario": scenario, "changes": changes,
        "run": f"q-oselm, {episodes} episodes, seed 0 (trained in {train_s:.0f} s)",
        "path_ms": p, "agent_ms": a,
        "server_evaluate_ms": _stats(server), "path_answer_ms": _stats(answer),
        "rollout_s": _stats([r.get("seconds") for r in rollouts]),
        "outcomes": sorted({r.get("outcome", r.get("error", "?")) for r in rollouts}),
        "target_path_ms": TARGET_PATH_MS, "target_agent_ms": TARGET_AGENT_MS,
        "path_vs_target": p["median"] / TARGET_PATH_MS if p else None,
        "agent_vs_target": a["median"] / TARGET_AGENT_MS if a else None,
        "load_average": os.getloadavg()[0], "cpus": os.cpu_count(),
        "page_errors": errors,
    }


def format_studio(res: dict) -> str:
    def line(label, s, target):
        if not s:
            return f"  {label}: no measurement"
        return (f"  {label}: median {s['median']:.0f} ms, p90 {s['p90']:.0f}, max "
                f"{s['max']:.0f} over {s['n']} changes (target {target:.0f} ms: "
                f"{s['median'] / target:.2f}x)")

    ev, ro = res["server_evaluate_ms"], res["rollout_s"]
    return "\n".join([
        f"studio on {res['scenario']} with a {res['run']}; {res['cpus']} CPUs, load "
        f"average {res['load_average']:.1f}",
        line("change -> shortest path drawn", res["path_ms"], res["target_path_ms"]),
        line("change -> agent path drawn   ", res["agent_ms"], res["target_agent_ms"]),
        f"  of which: the server's answer arrived after {res['path_answer_ms']['median']:.0f} "
        f"ms, the plan and rules took {ev['median']:.0f} ms in the server (medians); greedy "
        f"rollout {1000 * ro['median']:.0f} ms (median), outcomes "
        f"{', '.join(res['outcomes'])}" if ev and ro else "  server: no measurement",
    ])
