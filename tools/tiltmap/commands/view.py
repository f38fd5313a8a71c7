"""`tiltmap view`: the live 3D viewer, served on http://127.0.0.1:PORT/ (tools/viewer/README.md).
It bridges the LCM bus — or a replayed log with --log — to the page over a WebSocket, which only
pages of the viewer's own origin may open.  On a robot's computer keep the default address and
tunnel: `ssh -L 8080:localhost:8080 robot`, then http://localhost:8080/ on your own."""
from __future__ import annotations

import argparse
import sys


def run(args) -> int:
    from ..stopflag import StopFlag
    from ..viewer_server import ViewerServer, missing_libraries

    missing = missing_libraries()
    if missing:
        print("tiltmap view: the viewer's libraries are not installed (" + ", ".join(missing) +
              "): run tools/viewer/setup.sh (or make setup)", file=sys.stderr)
        return 2
    if args.log:
        from pathlib import Path

        from .render import LCM_LOG_MAGIC
        if not Path(args.log).is_file():
            print(f"tiltmap view: {args.log}: no such file", file=sys.stderr)
            return 2
        with open(args.log, "rb") as f:
            if f.read(4) != LCM_LOG_MAGIC:
                print(f"tiltmap view: {args.log}: not an lcm log", file=sys.stderr)
                return 2
    if args.speed <= 0:
        print("tiltmap view: --speed must be positive", file=sys.stderr)
        return 2
    channels = {}
    for item in args.channel:
        kind, eq, name = item.partition("=")
        if not eq:
            print(f"tiltmap view: --channel wants KIND=NAME, got {item!r}", file=sys.stderr)
            return 2
        channels[kind] = name
    try:
        server = ViewerServer(port=args.port, lcm_url=args.lcm_url, log=args.log, speed=args.speed,
                              channels=channels, loop=args.loop, bind=args.bind,
                              allow_origins=args.allow_origin)
    except OSError as e:
        print(f"tiltmap view: cannot listen on {args.bind}:{args.port}: {e}", file=sys.stderr)
        return 2
    except KeyError as e:
        print(f"tiltmap view: unknown channel kind {e}", file=sys.stderr)
        return 2
    done = StopFlag()  # its handler takes no lock (see stopflag)
    server.start()
    source = f"replaying {args.log} at {args.speed:g}x" if args.log else "on the live LCM bus"
    print(f"tiltmap view: {server.url} ({source})", flush=True)
    try:
        while not done.sleep(0.5):
            pass
    finally:
        server.stop()
        counters = " ".join(f"{k}={v}" for k, v in sorted(server.counters.items()))
        print(f"tiltmap view: stopped ({counters})", flush=True)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("view", help="live 3D viewer in the browser (localhost)", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--port", type=int, default=8080, help="HTTP port (0: any free one)")
    p.add_argument("--bind", default="127.0.0.1", metavar="ADDR",
                   help="address to listen on (default 127.0.0.1, this computer only; 0.0.0.0: every "
                        "interface, anyone on the network can then see the map)")
    p.add_argument("--allow-origin", action="append", default=[], metavar="ORIGIN",
                   help="another page origin that may open the WebSocket, e.g. http://localhost:9000 "
                        "behind `ssh -L 9000:localhost:8080` (default: only the viewer's own)")
    p.add_argument("--log", help="replay this lcm log instead of listening to the bus")
    p.add_argument("--speed", type=float, default=1.0, help="replay speed factor (with --log)")
    p.add_argument("--loop", action="store_true", help="replay the log over and over")
    p.add_argument("--lcm-url", default=None, help="LCM URL (default: $LCM_DEFAULT_URL, ttl=0)")
    p.add_argument("--channel", action="append", default=[], metavar="KIND=NAME",
                   help="another channel name for a kind (snapshot, planes, grid, pose, ptu, sweep, "
                        "heartbeat, points)")
    p.set_defaults(func=run)
