"""view: the live view in the browser (rtbench.view)."""

from __future__ import annotations

import sys

from .core import BACKEND_HELP, SCENE_HELP, models_folder


def port_number(s):
    from ..core.limits import COUNTS
    from .core import BadValue

    try:
        v = int(s)
    except (TypeError, ValueError):
        raise BadValue(f"expected a port number, got '{s}'") from None
    lo, hi = COUNTS["port"]
    if not lo <= v <= hi:
        raise BadValue(f"a port is {lo}..{hi}, got {v}")
    return v


def cmd_view(args):
    import asyncio

    from rtbench import tracers
    from ..core.camera import check_resolution
    from ..core.scenes import load_scene
    from ..view.render import Renderer
    from ..view.server import LOCAL_HOSTS, LiveView, ViewServer, host_name

    from ..core.bvh import BUILDERS
    from ..core.errors import RtbenchError

    width, height = check_resolution(args.width, args.height)
    if args.builder not in BUILDERS:
        raise RtbenchError(f"unknown BVH builder '{args.builder}'; valid: {', '.join(BUILDERS)}")
    backend = tracers.get(args.backend)  # an unknown or unavailable backend: one line, here
    if args.host not in LOCAL_HOSTS:
        print(f"rtbench view: warning: listening on {args.host}: anyone who can reach this machine on port "
              f"{args.port} can watch and steer the view", file=sys.stderr)
    ViewServer.check_port(args.host, args.port)
    for name in args.allow_host:
        host_name(name)  # a name that cannot be a Host: one line, before the scene loads
    scene = load_scene(args.scene, args.models).materialize()  # loading, not the first frame
    offered = [n for n in tracers.available()]
    if args.backend not in offered:
        offered.insert(0, args.backend)
    print(f"rtbench view: preparing {args.scene} for {args.backend} ...", file=sys.stderr, flush=True)
    from ..core import compiling

    compiling.watch("view")
    renderer = Renderer(scene, args.scene, offered, instances={args.backend: backend}, builder=args.builder)
    server = None
    try:
        view = LiveView(renderer, width, height, args.backend)
        # the first frame before the address: its one-time compile is not the page's first wait
        renderer.render(args.backend, view.state.effect, view.state.camera, width, height)
        server = ViewServer(view, args.host, args.port, exit_when_closed=None if args.keep else 3.0,
                            allow_hosts=args.allow_host)

        async def main():
            await server.start()
            print(f"rtbench view: {server.url} (Ctrl-C stops{'' if args.keep else '; so does closing the page'})",
                  file=sys.stderr, flush=True)
            if not args.no_browser:
                import webbrowser

                webbrowser.open(server.url)
            try:
                await server.serve()
            finally:
                await server.close()

        try:
            asyncio.run(main())
        except KeyboardInterrupt:
            pass
        c = view.counters
        print(f"rtbench view: stopped ({c.sent} frames sent, {c.dropped_render + c.dropped_send} dropped, "
              f"{c.bad_messages} bad messages)", file=sys.stderr)
    finally:
        renderer.close()
        backend.close()
    return 0


def register(sub):
    p = sub.add_parser("view", help="show a backend's frames live in the browser and steer the camera")
    p.add_argument("--scene", required=True, help=SCENE_HELP)
    p.add_argument("--backend", default="numba", help=BACKEND_HELP + "; the page offers the others available")
    p.add_argument("--width", default="640", help="image width in pixels")
    p.add_argument("--height", default="480", help="image height in pixels")
    p.add_argument("--port", type=port_number, default=8765, help="the port to listen on (default 8765; 0: any free port)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1: this machine only)")
    p.add_argument("--allow-host", action="append", default=[], metavar="NAME",
                   help="a name the page may be reached by (the Host it sends), besides localhost and this "
                        "machine's own names and addresses; repeatable")
    p.add_argument("--no-browser", action="store_true", help="print the address, open no browser")
    p.add_argument("--keep", action="store_true", help="keep serving when the page is closed")
    p.add_argument("--models", type=models_folder, default=None,
                   help="folder holding the models (else $RTBENCH_MODELS, else the cache)")
    p.add_argument("--builder", default="binned", help="BVH builder: binned or thesis")
    p.set_defaults(func=cmd_view)

