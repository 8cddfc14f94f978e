"""The scenario studio's server and API without a browser (tests/test_studio_browser.py
drives the page): the token, the Host check, the caps, byte-preserving saves, conflicts,
two saves at once, read-only shipped scenarios, the agent, the command's errors."""

import json
import shutil
import threading
import urllib.error
import urllib.request
from pathlib import Path

import pytest

pytest.importorskip("tornado", reason="the studio needs the 'studio' extra (tornado)")

from qoselm_mj.cli import main  # noqa: E402
from qoselm_mj.studio.document import Document, StudioError  # noqa: E402
from qoselm_mj.studio.server import MAX_REQUEST, Server, Studio  # noqa: E402
from qoselm_mj.world.scenario import load_scenario, resolve  # noqa: E402


@pytest.fixture
def arena(tmp_path):
    """A user's copy of paper_fig7 (one small, three large squares), with a comment."""
    p = tmp_path / "arena.xml"
    text = resolve("paper_fig7").read_text()
    p.write_text(text.replace("<worldbody>", "<worldbody>\n    <!-- keep me -->", 1))
    return p


class Client:
    def __init__(self, server):
        self.server = server
        self.base = f"http://127.0.0.1:{server.port}"
        self.token = server.studio.token

    def request(self, path, body=None, token=True, headers=None, raw=None):
        data = raw if raw is not None else (json.dumps(body).encode() if body is not None
                                            else None)
        h = {"Content-Type": "application/json"}
        if token:
            h["X-Studio-Token"] = self.token
        h.update(headers or {})
        req = urllib.request.Request(self.base + path, data=data, headers=h,
                                     method="POST" if data is not None else "GET")
        try:
            with urllib.request.urlopen(req, timeout=60) as r:
                return r.status, r.read()
        except urllib.error.HTTPError as e:
            return e.code, e.read()

    def api(self, op, body=None, **kw):
        status, data = self.request(f"/api/{op}", body if body is not None else {}, **kw)
        return status, json.loads(data)


@pytest.fixture
def serve():
    servers = []

    def start(scenario, **kw):
        srv = Server(Studio(scenario, **kw), port=0).start()
        servers.append(srv)
        return Client(srv)

    yield start
    for s in servers:
        s.stop()


def _box(state, name):
    return next(b for b in state["boxes"] if b["name"] == name)


def test_every_request_needs_the_token_and_a_local_host(arena, serve):
    c = serve(arena)
    assert c.request("/")[0] == 403
    assert c.request("/?token=wrong")[0] == 403
    status, page = c.request(f"/?token={c.token}")
    assert status == 200 and c.token.encode() in page and b"studio.js" in page
    assert c.request(f"/static/{c.token}/studio.js")[0] == 200
    assert c.request("/static/x/studio.js")[0] == 403
    assert c.request(f"/static/{c.token}/../server.py")[0] in (403, 404)
    assert c.request(f"/static/{c.token}/server.py")[0] == 404
    status, body = c.api("state", token=False)
    assert status == 403 and "token" in body["error"]
    status, body = c.api("state", headers={"X-Studio-Token": c.token[:-1] + "x"})
    assert status == 403
    # DNS rebinding: a page of another name that resolves to 127.0.0.1 is refused.
    status, body = c.api("state", headers={"Host": f"evil.example:{c.server.port}"})
    assert status == 403 and "Host" in body["error"]
    status, body = c.api("state")
    assert status == 200 and body["info"]["name"] == "arena"
    assert c.server.sockets[0].getsockname()[0] == "127.0.0.1"


def test_evaluate_gives_the_planners_path_and_the_rules_live(arena, serve):
    c = serve(arena)
    st = c.api("state")[1]
    state = st["state"]
    status, ev = c.api("evaluate", {"state": state})
    assert status == 200 and ev["problems"] == [] and c.api("check", {"state": state})[1][
        "check"]["ok"]
    assert ev["path"]["length"] == pytest.approx(load_scenario(arena).shortest.length, rel=1e-9)
    # A box over the start: marked, the check says why, the edit is not blocked.
    s = state["start"]
    state["boxes"].append({"name": "crate", "x": s["x"], "y": s["y"], "hx": 0.3, "hy": 0.3,
                           "yaw": 0})
    status, ev = c.api("evaluate", {"state": state})
    check = c.api("check", {"state": state})[1]["check"]
    assert status == 200 and not check["ok"]
    assert any(p["what"] == "start" and p.get("box") == "crate" for p in ev["problems"])
    assert "crate" in check["message"] and str(arena) in check["message"]
    # A box off the floor and a goal walled in.
    state["boxes"][-1].update(x=30.0, y=30.0)
    g = state["goal"]
    for i, (dx, dy) in enumerate(((0, 0.8), (0, -0.8), (0.8, 0), (-0.8, 0))):
        state["boxes"].append({"name": f"w{i}", "x": g["x"] + dx, "y": g["y"] + dy,
                               "hx": 0.1 if dx else 1.0, "hy": 1.0 if dx else 0.1, "yaw": 0})
    status, ev = c.api("evaluate", {"state": state})
    whats = {p["what"] for p in ev["problems"]}
    assert {"crate", "goal"} <= whats and ev["path"] is None
    assert any("unreachable" in p["message"] for p in ev["problems"])
    check = c.api("check", {"state": state})[1]["check"]
    assert not check["ok"] and "crate" in check["message"]  # the first rule broken
    state["boxes"][-5].update(x=5.0, y=5.0)  # the crate back on the floor, off the start
    check = c.api("check", {"state": state})[1]["check"]
    assert not check["ok"] and "unreachable" in check["message"], check


def test_an_unchanged_arena_saves_byte_identical_and_an_edit_touches_one_line(arena, serve):
    before = arena.read_bytes()
    c = serve(arena)
    state = c.api("state")[1]["state"]
    status, res = c.api("save", {"state": state})
    assert status == 200 and res["unchanged"] and arena.read_bytes() == before
    name = next(b["name"] for b in state["boxes"] if not b["name"].startswith("wall"))
    _box(state, name).update(x=_box(state, name)["x"] + 0.5, yaw=20.0)
    status, res = c.api("save", {"state": state})
    assert status == 200, res
    after = arena.read_bytes()
    old, new = before.splitlines(), after.splitlines()
    changed = [i for i, (a, b) in enumerate(zip(old, new)) if a != b]
    assert len(old) == len(new) and len(changed) == 1
    assert f'name="{name}"'.encode() in new[changed[0]] and b'euler="0 0 20"' in new[changed[0]]
    sc = load_scenario(arena)  # `scenario check` passes on what it saved
    b = next(b for b in sc.boxes if b.name == name)
    assert b.center[0] == pytest.approx(_box(state, name)["x"])
    assert main(["scenario", "check", str(arena)]) == 0
    # The saved file is the new baseline: saving its state again changes nothing.
    again = res["state"]
    assert c.api("save", {"state": again})[1]["unchanged"] and arena.read_bytes() == after


def test_add_delete_start_and_goal_edits(arena, serve):
    c = serve(arena)
    state = c.api("state")[1]["state"]
    victim = next(b["name"] for b in state["boxes"] if not b["name"].startswith("wall"))
    state["boxes"] = [b for b in state["boxes"] if b["name"] != victim]
    state["boxes"].append({"name": "new_box", "x": 5.0, "y": 2.0, "hx": 0.2, "hy": 0.4,
                           "yaw": 10, "height": 0.6})
    state["start"]["heading"] = 90.0
    state["goal"]["r"] = 0.4
    status, res = c.api("save", {"state": state})
    assert status == 200, res
    text = arena.read_text()
    assert victim not in text and 'name="new_box"' in text and "<!-- keep me -->" in text
    sc = load_scenario(arena)
    assert sc.goal_radius == pytest.approx(0.4) and sc.start[2] == pytest.approx(1.5707963)
    nb = next(b for b in sc.boxes if b.name == "new_box")
    assert nb.top == pytest.approx(0.6) and nb.half == pytest.approx((0.2, 0.4))


def test_a_failing_arena_is_shown_but_not_saved(arena, serve):
    before = arena.read_bytes()
    c = serve(arena)
    state = c.api("state")[1]["state"]
    state["goal"].update(x=-5.0)
    status, res = c.api("save", {"state": state})
    assert status == 400 and "nothing written" in res["error"] and arena.read_bytes() == before


def test_a_file_changed_on_disk_is_not_overwritten_and_can_be_reloaded(arena, serve):
    c = serve(arena)
    state = c.api("state")[1]["state"]
    theirs = arena.read_text().replace("<!-- keep me -->", "<!-- someone else -->")
    arena.write_text(theirs)
    state["goal"]["r"] = 0.45
    status, res = c.api("save", {"state": state})
    assert status == 409 and res["conflict"] and res["reload"] and "changed on disk" in res["error"]
    assert arena.read_text() == theirs
    status, st = c.api("reload")
    assert status == 200
    st["state"]["goal"]["r"] = 0.45
    assert c.api("save", {"state": st["state"]})[0] == 200
    assert "<!-- someone else -->" in arena.read_text()
    assert load_scenario(arena).goal_radius == pytest.approx(0.45)


def _two_edits(c):
    """The page's state, a (goal radius 0.4) and b (a, plus start heading 10 degrees)."""
    state = c.api("state")[1]["state"]
    a = json.loads(json.dumps(state))
    a["goal"]["r"] = 0.4
    b = json.loads(json.dumps(a))
    b["start"]["heading"] = 10.0
    return state, a, b


def test_two_saves_at_once_lose_nothing(arena, serve):
    c = serve(arena)
    state, a, b = _two_edits(c)
    results = {}

    def save(key, st):
        results[key] = c.api("save", {"state": st})

    t1 = threading.Thread(target=save, args=("a", a))
    t1.start()
    save("b", b)
    t1.join()
    assert results["a"][0] == 200 and results["b"][0] == 200, results
    last = max(results, key=lambda k: results[k][1]["number"])
    assert sorted(r[1]["number"] for r in results.values()) == [1, 2]
    sc = load_scenario(arena)  # the later save is on disk, whole; the goal edit in both
    assert sc.goal_radius == pytest.approx(0.4)
    assert sc.start[2] == pytest.approx(0.17453293 if last == "b" else state["start"]["heading"]
                                        * 3.141592653589793 / 180)


def test_of_two_saves_of_a_page_arriving_out_of_order_the_later_stays(arena, serve):
    c = serve(arena)
    state, a, b = _two_edits(c)
    assert c.api("save", {"state": b, "version": 7, "session": "p1"})[0] == 200
    status, res = c.api("save", {"state": a, "version": 6, "session": "p1"})  # late
    assert status == 200 and res["skipped"]
    sc = load_scenario(arena)
    assert sc.goal_radius == pytest.approx(0.4) and sc.start[2] == pytest.approx(0.17453293)
    # another page (a reload) starts its own count
    assert not c.api("save", {"state": a, "version": 1, "session": "p2"})[1].get("skipped")
    assert load_scenario(arena).start[2] == pytest.approx(state["start"]["heading"]
                                                          * 3.141592653589793 / 180)
    assert c.api("save", {"state": a, "version": "x", "session": "p2"})[0] == 400


def test_two_saves_in_a_row_of_different_edits(arena, serve):
    c = serve(arena)
    state = c.api("state")[1]["state"]
    state["goal"]["r"] = 0.4
    assert c.api("save", {"state": state})[0] == 200
    state["start"]["heading"] = 10.0  # the page's state, not the reloaded one
    assert c.api("save", {"state": state})[0] == 200
    sc = load_scenario(arena)
    assert sc.goal_radius == pytest.approx(0.4) and sc.start[2] == pytest.approx(0.17453293)


def test_bad_requests_get_one_line_and_change_nothing(arena, serve, capfd):
    before = arena.read_bytes()
    c = serve(arena)
    state = c.api("state")[1]["state"]
    cases = [
        ({"state": {**state, "boxes": [{**state["boxes"][0], "x": "nan"}] + state["boxes"][1:]}},
         "finite number"),
        ({"state": {**state, "boxes": state["boxes"] + [{**state["boxes"][-1]}]}}, "used twice"),
        ({"state": {**state, "boxes": [{"name": f"b{i}", "x": 1, "y": 1, "hx": .1, "hy": .1,
                                        "yaw": 0} for i in range(401)]}}, "limited to 400"),
        ({"state": {**state, "boxes": state["boxes"] + [{"name": "<x>", "x": 1, "y": 1,
                                                         "hx": .1, "hy": .1, "yaw": 0}]}},
         "invalid name"),
        ({"state": {**state, "goal": {"x": 1, "y": 1, "r": -1}}}, "positive"),
        ({"state": {**state, "start": {"x": 1e308, "y": 1, "heading": 0}}}, "out of range"),
        ({"nothing": 1}, "lacks 'state'"),
        ([1, 2], "lacks 'state'"),
    ]
    for body, words in cases:
        for op in ("evaluate", "check", "save"):
            status, res = c.api(op, body)
            assert status == 400 and words in res["error"], (op, words, res)
    assert c.api("evaluate", raw=b"{not json")[0] == 400
    assert c.api("evaluate", raw=b"[" * 100_000 + b"]" * 100_000)[0] == 400
    status, res = c.api("evaluate", raw=b"x" * (MAX_REQUEST + 10))
    assert status == 413 and "limit" in res["error"]
    try:  # far beyond the limit the server cuts the connection
        status = c.request("/api/evaluate", raw=b"x" * (5 * MAX_REQUEST))[0]
    except (ConnectionError, urllib.error.URLError):
        status = None
    assert status in (None, 400, 413)
    status, res = c.api("evaluate", raw=b"{}", headers={"Content-Type": "text/plain"})
    assert status == 415
    assert c.api("nosuch")[0] == 404
    assert c.api("agent", {"state": state})[0] == 400  # no --run
    assert arena.read_bytes() == before
    err = capfd.readouterr().err
    assert "Traceback" not in err


def test_a_shipped_scenario_is_read_only_unless_saved_elsewhere(tmp_path, serve):
    shipped = resolve("paper_pso14")
    before = shipped.read_bytes()
    c = serve("paper_pso14")
    st = c.api("state")[1]
    assert "shipped" in st["save"]
    status, res = c.api("save", {"state": st["state"]})
    assert status == 400 and "-o FILE" in res["error"]
    out = tmp_path / "mine.xml"
    c2 = serve("paper_pso14", output=out)
    state = c2.api("state")[1]["state"]
    _box(state, "obstacle_01")["x"] = 2.0
    assert c2.api("save", {"state": state})[0] == 200
    assert shipped.read_bytes() == before
    assert load_scenario(out).boxes[4].center[0] == pytest.approx(2.0)
    # Saves go on to the same output (the studio wrote it) ...
    _box(state, "obstacle_01")["x"] = 2.1
    assert c2.api("save", {"state": state})[0] == 200
    # ... but not over someone else's version of it.
    out.write_text(out.read_text() + "<!-- theirs -->\n")
    status, res = c2.api("save", {"state": state})
    assert status == 409 and not res["reload"] and "theirs" in out.read_text()
    with pytest.raises(StudioError, match="already exists"):
        Studio("paper_pso14", output=out)
    with pytest.raises(StudioError, match="end in .xml"):
        Studio("paper_pso14", output=tmp_path / "mine.txt")


def test_boxes_the_editor_cannot_reach_are_locked(tmp_path, serve):
    p = tmp_path / "body.xml"
    text = resolve("paper_fig7").read_text()
    p.write_text(text.replace("</worldbody>", '<body name="shelf" pos="5 8.5 0"><geom '
                              'name="inbody" type="box" pos="0 0 0.25" size="0.3 0.3 0.25"/>'
                              "</body>\n  </worldbody>", 1))
    doc = Document.open(p)
    assert "inbody" in doc.locked and "<body" in doc.locked["inbody"]
    c = serve(p)
    state = c.api("state")[1]["state"]
    _box(state, "inbody")["x"] = 4.0
    status, res = c.api("save", {"state": state})
    assert status == 400 and "'inbody' cannot be changed" in res["error"]


def test_the_saved_agent_drives_the_edited_arena(tmp_path, arena, serve):
    from conftest import make_run

    run = tmp_path / "run"
    make_run(run, episodes=2, time_limit=8.0)
    c = serve(arena, run=run)
    st = c.api("state")[1]
    assert st["agent"]["algo"] == "td"
    state = st["state"]
    results = {}

    def ask(v):
        results[v] = c.api("agent", {"state": state, "version": v})

    threads = [threading.Thread(target=ask, args=(v,)) for v in (1, 2, 3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert all(s == 200 for s, _ in results.values())
    done = [r for _, r in results.values() if not r.get("superseded")]
    assert done and all(r["outcome"] in ("success", "collision", "timeout") for r in done)
    assert all(len(r["points"]) >= 2 and r["length"] > 0 for r in done)
    assert done[0]["points"][0] == pytest.approx(list(load_scenario(arena).start[:2]), abs=1e-3)
    state["goal"]["x"] = -3.0  # fails the check: a message, no rollout
    status, res = c.api("agent", {"state": state, "version": 9})
    assert status == 200 and res["error"].startswith("not driven")


def test_the_command_refuses_bad_input_in_one_line(tmp_path, capsys, arena):
    assert main(["studio", str(tmp_path / "missing.xml"), "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "missing.xml" in err
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody>")
    assert main(["studio", str(bad), "--port", "0"]) == 2
    assert "bad.xml" in capsys.readouterr().err
    assert main(["studio", str(arena), "--run", str(tmp_path / "norun"), "--port", "0"]) == 2
    assert "norun" in capsys.readouterr().err
    assert main(["studio", str(arena), "--port", "70000"]) == 2
    out = tmp_path / "exists.xml"
    shutil.copy(arena, out)
    assert main(["studio", str(arena), "-o", str(out), "--port", "0"]) == 2
    assert "--force" in capsys.readouterr().err
    assert Path(out).read_bytes() == arena.read_bytes()


def test_a_bug_in_the_studio_is_one_line_on_the_page_and_in_the_terminal(arena, serve,
                                                                          capfd, monkeypatch):
    c = serve(arena)

    def broken(self, body):
        raise KeyError("boom")

    monkeypatch.setattr(Studio, "api_evaluate", broken)
    status, res = c.api("evaluate", {"state": {}})
    assert status == 500 and "KeyError" in res["error"] and "boom" in res["error"]
    err = capfd.readouterr().err
    assert "Traceback" not in err and err.count("\n") == 1 and "boom" in err


def test_the_page_forbids_other_scripts_and_framing(arena, serve):
    c = serve(arena)
    req = urllib.request.Request(f"{c.base}/?token={c.token}")
    with urllib.request.urlopen(req, timeout=30) as r:
        csp = r.headers["Content-Security-Policy"]
        assert "script-src 'self'" in csp and "frame-ancestors 'none'" in csp
        assert r.headers["Referrer-Policy"] == "no-referrer"  # the token stays here
        assert r.headers["Cache-Control"] == "no-store"


def test_the_command_serves_the_printed_url_until_ctrl_c(arena):
    import signal
    import subprocess
    import sys

    p = subprocess.Popen([sys.executable, "-m", "qoselm_mj", "studio", str(arena), "--port",
                          "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        lines = [p.stdout.readline() for _ in range(2)]
        url = lines[1].split()[-1]
        assert lines[1].startswith("open http://127.0.0.1:") and "?token=" in url
        with urllib.request.urlopen(url, timeout=30) as r:
            assert r.status == 200 and b"studio.js" in r.read()
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0 and "studio stopped (0 saves)" in out
    assert "Traceback" not in err


def test_a_file_whose_start_breaks_the_rules_opens_and_can_be_fixed(arena, serve):
    text = arena.read_text()
    sc = load_scenario(arena)
    box = sc.obstacles[0]
    bad = text.replace('<site name="start" pos="1 1 0"',
                       f'<site name="start" pos="{box.center[0]} {box.center[1]} 0"', 1)
    assert bad != text
    arena.write_text(bad)
    c = serve(arena)
    st = c.api("state")[1]
    assert not st["check"]["ok"] and box.name in st["check"]["message"]
    state = st["state"]
    ev = c.api("evaluate", {"state": state})[1]
    assert any(p["what"] == "start" and p.get("box") == box.name for p in ev["problems"])
    assert c.api("save", {"state": state})[0] == 400  # not while it fails
    state["start"].update(x=1.0, y=1.0)
    assert c.api("save", {"state": state})[0] == 200
    assert load_scenario(arena).start[:2] == pytest.approx((1.0, 1.0))
    assert arena.read_text() == text  # the one attribute back as it was
