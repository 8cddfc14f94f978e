"""`qoselm-mj studio SCENARIO`: the scenario studio's command (the server needs the
`studio` extra; this module imports it only when the command runs)."""

from __future__ import annotations

from .. import argtypes
from .document import StudioError


def _cmd_studio(args):
    try:
        from . import server
    except ImportError as e:
        raise StudioError(f"studio needs the 'studio' extra ({e.name or e}): "
                          f"pip install -e '.[studio]'") from None
    studio = server.Studio(args.scenario, output=args.output, force=args.force,
                           run=args.run)
    try:
        srv = server.Server(studio, args.port)
    except BaseException:
        studio.close()
        raise
    where = ("read-only: " + studio.read_only) if studio.read_only else \
        f"saves go to {studio.target}"
    agent = f"; agent: {studio.agent.run} ({studio.agent.algo})" if studio.agent else ""
    print(f"studio: {studio.source} ({where}){agent}")
    print(f"open {srv.url}", flush=True)
    print("(127.0.0.1 only; the token in the URL is required; Ctrl-C stops)", flush=True)
    if args.open:
        import webbrowser

        webbrowser.open(srv.url)
    try:
        srv.serve_forever()
    except KeyboardInterrupt:
        print(f"studio stopped ({studio.saves} save{'s' * (studio.saves != 1)})")
    return 0


def register_cli(sub, parser_class):
    p = sub.add_parser(
        "studio", help="edit a scenario in the browser: live shortest path, checks, a run's agent",
        description="A local web page to edit a scenario file: drag, resize and rotate boxes, "
                    "move the start, its heading and the goal, with the exact shortest path, "
                    "the rules of `scenario check` and (with --run) the saved agent's greedy "
                    "path redrawn after every change.  Saving rewrites only what changed, "
                    "as `scenario edit` does.")
    p.add_argument("scenario", help="the scenario's MJCF file (or a shipped name, with -o)")
    p.add_argument("-o", "--output",
                   help="save to this file instead of the scenario (default: in place)")
    p.add_argument("--force", action="store_true",
                   help="let saves overwrite an existing -o file")
    p.add_argument("--run", help="a run directory: its saved agent drives each edited arena")
    p.add_argument("--port", type=argtypes.integer(0, 65535), default=None,
                   help="port on 127.0.0.1 (0: any free one; default: 8790 or the next free)")
    p.add_argument("--open", action="store_true", help="open the page in a web browser")
    p.set_defaults(func=_cmd_studio)

