"""The studio's web server: one page and a small JSON API, on 127.0.0.1 only.

Tornado serves it (the `studio` extra).  Every request must carry the session's random
token: the page's URL has it as `?token=`, its static files under `/static/TOKEN/`, and
the API calls in the `X-Studio-Token` header (which no other site's page can set without
a CORS grant this server never gives).  The Host header must name 127.0.0.1 or localhost
(no DNS rebinding).  Request bodies are capped (MAX_REQUEST) and so are boxes
(world.scenario.MAX_BOXES).  Only the scenario given, or the output file given, is ever
written, and only through `world.editing.ScenarioEditor.save`.

API (POST, JSON in and out; an error is {"error": one line}, status 400, or 409 with
"conflict": true for a file changed on disk):

* ``state``: the arena as opened ({"info", "state", "check", "target", "save"}).
* ``evaluate`` {"state"}: the shortest path and every rule it breaks; ``check``
  {"state"}: `scenario check`'s verdict on the file it would save.
* ``save`` {"state"}: write the edited file; ``reload``: read the scenario from disk again.
* ``agent`` {"state", "version"}: the saved agent's greedy episode (with --run).
"""

from __future__ import annotations

import asyncio
import hashlib
import hmac
import json
import os
import secrets
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from importlib import resources
from pathlib import Path

import tornado.httpserver
import tornado.netutil
import tornado.web

from ..world.editing import EditError, ScenarioEditor
from ..world.scenario import ScenarioError, resolve, scenarios_dir
from .document import Document, StudioError, parse_state, problems, shortest

MAX_REQUEST = 512 * 1024  # bytes of one request body (400 boxes are about 60 kB)
DEFAULT_PORT = 8790
PORT_RETRIES = 20  # like Jupyter: without --port, try the next ports when one is taken
STATIC = {"studio.js": "text/javascript", "api.js": "text/javascript", "studio.css": "text/css",
          "favicon.svg": "image/svg+xml"}


class Conflict(StudioError):
    """The file to be written changed on disk since the studio read or wrote it; reload:
    reading the scenario again would help (it is the file saves go to)."""

    def __init__(self, message, reload: bool = False):
        super().__init__(message)
        self.reload = reload


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _read(path: Path) -> bytes | None:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as e:
        raise StudioError(f"{path}: cannot read: {e.strerror or e}") from None


class Studio:
    """One editing session of one scenario file: what the API does, without HTTP.

    scenario: a file (or a shipped name: then only `output` can be written); output: the
    file saves go to (default: the scenario in place); force: `output` may exist
    already; run: a run directory whose saved agent drives each edited arena."""

    def __init__(self, scenario, output=None, force: bool = False, run=None):
        self.source = Path(resolve(scenario))
        try:
            self.doc = Document.open(self.source)
        except EditError as e:
            raise StudioError(str(e)) from None
        shipped = Path(os.path.realpath(self.source)).parent == \
            Path(os.path.realpath(scenarios_dir()))
        self.output = Path(output) if output is not None else None
        if self.output is not None:
            if self.output.is_dir():
                raise StudioError(f"{self.output}: is a directory")
            if self.output.suffix.lower() != ".xml":
                raise StudioError(f"{self.output}: a scenario file must end in .xml")
            if self.output.exists() and os.path.samefile(self.output, self.source):
                self.output = None  # -o the scenario itself: in place
            elif self.output.exists() and not force:
                raise StudioError(f"{self.output}: already exists (use --force to let the "
                                  f"studio overwrite it)")
            elif not self.output.parent.is_dir():
                raise StudioError(f"{self.output.parent}: no such directory")
        self.read_only = None
        if self.output is None and shipped:
            self.read_only = (f"{self.source.name} is a shipped scenario; start the studio "
                              f"with -o FILE to save your version of it")
        # What the studio last saw of the file it writes: a different file there now is
        # someone else's, and is not overwritten.
        self._out_sha = None
        if self.output is not None:
            data = _read(self.output)
            self._out_sha = _sha(data) if data is not None else None
        self.token = secrets.token_urlsafe(32)
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="studio")  # one writer
        self.agent = None
        if run is not None:
            from .agent import AgentDriver

            self.agent = AgentDriver(run)
        self.saves = 0
        self._last_plan = None  # (state, path) of the last evaluate, for its check
        self._saved = {}  # page session -> the newest change of it saved

    @property
    def target(self) -> Path:
        return self.output if self.output is not None else self.source

    def close(self):
        if self.agent is not None:
            self.agent.close()
        self.pool.shutdown(wait=False, cancel_futures=True)

    # -- the API, one method a call (run on self.pool: one at a time) --------------------

    def api_state(self, body=None) -> dict:
        doc = self.doc
        planned = doc.scenario.shortest  # None: the file as opened breaks a rule
        sc, verdict = doc.check(doc.data, planned if planned is not None else ...)
        return {"info": doc.info(), "state": doc.state,
                "check": {"ok": sc is not None, "message": verdict},
                "target": str(self.target), "save": self.read_only,
                "agent": ({"run": self.agent.run, "algo": self.agent.algo}
                          if self.agent is not None else None)}

    def api_evaluate(self, body) -> dict:
        t0 = time.perf_counter()
        state = parse_state(_get(body, "state"))
        info = self.doc.info()
        path = shortest(state, info)
        t1 = time.perf_counter()
        out = {"path": None if path is None else
               {"length": path.length, "points": path.waypoints.round(5).tolist()},
               "problems": problems(state, info, path)}
        self._last_plan = (state, path)
        out["ms"] = {"plan": 1000 * (t1 - t0), "total": 1000 * (time.perf_counter() - t0)}
        return out

    def api_check(self, body) -> dict:
        """`scenario check` on the file the state would save (the page asks after the path
        is drawn); the plan of the last evaluate is reused when it was of this state."""
        state = parse_state(_get(body, "state"))
        last = self._last_plan
        path = last[1] if last is not None and last[0] == state else \
            shortest(state, self.doc.info())
        try:
            data = self.doc.edited_bytes(state)
        except StudioError as e:
            return {"check": {"ok": False, "message": str(e)}}
        sc, verdict = self.doc.check(data, path)
        return {"check": {"ok": sc is not None, "message": verdict}}

    def api_save(self, body) -> dict:
        if self.read_only:
            raise StudioError(f"not saved: {self.read_only}")
        state = parse_state(_get(body, "state"))
        page, version = body.get("session"), body.get("version")
        if page is not None and (not isinstance(page, str) or len(page) > 64):
            raise StudioError("session must be a short string")
        if version is not None and (isinstance(version, bool) or not isinstance(version, int)):
            raise StudioError("version must be an integer")
        last = self._saved.get(page) if page is not None else None
        if last is not None and version is not None and version <= last:
            # Two quick saves may reach the server in either order: the later state of
            # a page stays on disk, an earlier one that arrives after it is not written.
            return {"message": f"not written again: this page's later state (change "
                               f"{last}) is saved already", "skipped": True,
                    "target": str(self.target), "number": self.saves}
        data = self.doc.edited_bytes(state)
        target = self.target
        on_disk = _read(target)
        if self.output is None:
            if on_disk is None:
                raise Conflict(f"{target}: was removed or moved since the studio opened it; "
                               f"not saved")
            if _sha(on_disk) != _sha(self.doc.data):
                raise Conflict(f"{target}: changed on disk since the studio opened it; not "
                               f"overwritten (reload it from disk to edit what is there now)",
                               reload=True)
        elif on_disk is not None and _sha(on_disk) != self._out_sha:
            raise Conflict(f"{target}: changed on disk since the studio last wrote it; not "
                           f"overwritten")
        ed = ScenarioEditor.from_bytes(self.source, data)
        try:
            sc = ed.save(self.output, force=True)
        except (EditError, ScenarioError) as e:
            raise StudioError(" ".join(str(e).split())) from None
        self.saves += 1
        if page is not None and version is not None:
            self._saved[page] = version
            while len(self._saved) > 32:  # pages of this session, newest kept
                self._saved.pop(next(iter(self._saved)))
        out = {"message": f"wrote {target}: {sc.summary()}", "target": str(target),
               "unchanged": data == self.doc.data, "number": self.saves}
        if self.output is None:  # the file as saved is what the next save starts from
            self.doc = Document.open(self.source, data)
            out["state"] = self.doc.state
            out["info"] = self.doc.info()
        else:
            self._out_sha = _sha(data)
        return out

    def api_reload(self, body=None) -> dict:
        try:
            self.doc = Document.open(self.source)
        except EditError as e:
            raise StudioError(str(e)) from None
        return self.api_state()

    def agent_bytes(self, body) -> tuple[int, bytes]:
        if self.agent is None:
            raise StudioError("no agent: start the studio with --run RUN to see one drive")
        version = body.get("version", 0) if isinstance(body, dict) else 0
        if isinstance(version, bool) or not isinstance(version, int):
            raise StudioError("version must be an integer")
        state = parse_state(_get(body, "state"))
        return version, self.doc.edited_bytes(state)


def _get(body, key):
    if not isinstance(body, dict) or key not in body:
        raise StudioError(f"the request lacks '{key}'")
    return body[key]


# --------------------------------------------------------------------------- HTTP


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__


class _Handler(tornado.web.RequestHandler):
    def initialize(self, studio: Studio, port: list):
        self.studio = studio
        self.port = port

    def set_default_headers(self):
        self.set_header("Cache-Control", "no-store")
        self.set_header("X-Content-Type-Options", "nosniff")
        self.set_header("Referrer-Policy", "no-referrer")
        self.set_header("X-Frame-Options", "DENY")

    def _token_ok(self, given) -> bool:
        return isinstance(given, str) and hmac.compare_digest(given.encode(),
                                                              self.studio.token.encode())

    def prepare(self):
        port = self.port[0]
        if self.request.host not in (f"127.0.0.1:{port}", f"localhost:{port}"):
            raise tornado.web.HTTPError(403, reason="wrong Host")
        if not self._token_ok(self.given_token()):
            raise tornado.web.HTTPError(403, reason="missing or wrong token")

    def given_token(self):
        return self.request.headers.get("X-Studio-Token")

    def write_error(self, status_code, **kwargs):
        reason = self._reason
        exc = kwargs.get("exc_info", (None, None))[1]
        if isinstance(exc, tornado.web.HTTPError) and exc.reason:
            reason = exc.reason
        if status_code == 403:
            reason = (f"{reason}: open the URL the studio printed (it holds the session's "
                      f"token)")
        self.set_header("Content-Type", "application/json")
        self.finish(json.dumps({"error": reason}))

    def log_exception(self, typ, value, tb):  # one line, never a traceback
        if not isinstance(value, tornado.web.HTTPError):
            print(f"qoselm-mj studio: error in {self.request.method} {self.request.path}: "
                  f"{typ.__name__}: {_one_line(value)[:300]}", file=sys.stderr)


class _Page(_Handler):
    def given_token(self):
        return self.get_query_argument("token", None)

    def get(self):
        html = (resources.files(__package__) / "static" / "index.html").read_text("utf-8")
        self.set_header("Content-Type", "text/html; charset=utf-8")
        self.set_header("Content-Security-Policy",
                        "default-src 'self'; img-src 'self' data:; style-src 'self'; "
                        "script-src 'self'; connect-src 'self'; frame-ancestors 'none'; "
                        "base-uri 'none'; form-action 'none'")
        self.finish(html.replace("{{TOKEN}}", self.studio.token))


class _Static(_Handler):
    def given_token(self):
        return self.path_args[0] if self.path_args else None

    def get(self, token, name):
        if name not in STATIC:
            raise tornado.web.HTTPError(404, reason=f"no such file: {name[:60]}")
        self.set_header("Content-Type", STATIC[name])
        self.finish((resources.files(__package__) / "static" / name).read_bytes())


class _Api(_Handler):
    OPS = {"state": "api_state", "evaluate": "api_evaluate", "check": "api_check",
           "save": "api_save", "reload": "api_reload"}

    async def post(self, op):
        ctype = self.request.headers.get("Content-Type", "").split(";")[0].strip()
        if ctype != "application/json":
            return self._fail(415, "requests must be JSON (Content-Type: application/json)")
        if len(self.request.body) > MAX_REQUEST:
            return self._fail(413, f"request of {len(self.request.body)} bytes; the limit is "
                                   f"{MAX_REQUEST}")
        try:
            body = json.loads(self.request.body or b"{}")
        except (ValueError, RecursionError) as e:
            return self._fail(400, f"the request is not JSON: {_one_line(e)[:120]}")
        loop = asyncio.get_running_loop()
        try:
            if op == "agent":
                version, data = await loop.run_in_executor(self.studio.pool,
                                                           self.studio.agent_bytes, body)
                res = await asyncio.wrap_future(self.studio.agent.submit(
                    version, data, self.studio.doc))
            elif op in self.OPS:
                res = await loop.run_in_executor(self.studio.pool,
                                                 getattr(self.studio, self.OPS[op]), body)
            else:
                return self._fail(404, f"no such call: {op[:40]}")
        except Conflict as e:
            return self._fail(409, _one_line(e), conflict=True, reload=e.reload)
        except (StudioError, EditError, ScenarioError, RecursionError) as e:
            return self._fail(400, _one_line(e))
        except Exception as e:  # noqa: BLE001 - a bug of ours: one line here and on the page
            msg = f"{type(e).__name__}: {_one_line(e)[:300]}"
            print(f"qoselm-mj studio: error in {op}: {msg}", file=sys.stderr)
            return self._fail(500, f"internal error in the studio ({msg})")
        self.set_header("Content-Type", "application/json")
        self.finish(json.dumps(res, allow_nan=False))

    def _fail(self, status, message, **extra):
        self.set_status(status)
        self.set_header("Content-Type", "application/json")
        self.finish(json.dumps({"error": message, **extra}))


def make_app(studio: Studio, port: list) -> tornado.web.Application:
    kw = {"studio": studio, "port": port}
    return tornado.web.Application(
        [(r"/", _Page, kw), (r"/static/([^/]*)/([^/]*)", _Static, kw),
         (r"/api/([a-z]+)", _Api, kw)],
        log_function=lambda handler: None, compress_response=False)


class Server:
    """The studio's HTTP server on 127.0.0.1, in a thread of its own (start / stop), or
    in the foreground (serve_forever, until Ctrl-C)."""

    def __init__(self, studio: Studio, port: int | None = None):
        self.studio = studio
        self._port = [0]
        self.sockets = self._bind(port)
        self._port[0] = self.port
        self._loop = None
        self._stop = None
        self._thread = None

    def _bind(self, port):
        tries = [port] if port is not None else [DEFAULT_PORT + i for i in range(PORT_RETRIES)]
        last = None
        for p in tries:
            try:
                return tornado.netutil.bind_sockets(p, address="127.0.0.1")
            except OSError as e:
                last = e
        if port is not None:
            raise StudioError(f"--port {port}: cannot listen on 127.0.0.1:{port}: "
                              f"{last.strerror or last}")
        raise StudioError(f"ports {tries[0]}-{tries[-1]} on 127.0.0.1 are all taken; choose "
                          f"one with --port (0: any free port)")

    @property
    def port(self) -> int:
        return self.sockets[0].getsockname()[1]

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/?token={self.studio.token}"

    async def _serve(self, ready: threading.Event | None = None):
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        server = tornado.httpserver.HTTPServer(make_app(self.studio, self._port),
                                               # beyond this the connection is cut;
                                               # up to it, the handler's message
                                               max_body_size=4 * MAX_REQUEST,
                                               max_buffer_size=8 * MAX_REQUEST)
        server.add_sockets(self.sockets)
        if ready is not None:
            ready.set()
        try:
            await self._stop.wait()
        finally:
            server.stop()
            await server.close_all_connections()

    def serve_forever(self):
        try:
            asyncio.run(self._serve())
        finally:
            self.studio.close()

    def start(self) -> "Server":
        ready = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._serve(ready)),
                                        name="studio-server", daemon=True)
        self._thread.start()
        if not ready.wait(30):
            raise RuntimeError("the studio server did not start")
        return self

    def stop(self):
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        if self._thread is not None:
            self._thread.join(10)
        self.studio.close()
