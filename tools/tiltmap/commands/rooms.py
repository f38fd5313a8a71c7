"""`tiltmap rooms --seed N --out FILE`: a seeded random room in the scene format (tiltmap.rooms)."""
from __future__ import annotations

import argparse
import sys


def register(sub) -> None:
    from .. import rooms

    p = sub.add_parser(
        "rooms", help="write a seeded random room (a scene file) for runs on rooms the code never saw",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Writes random room N as a scene file (scenes/README.md's format): the same seed "
                    "gives the same file byte for byte.\n\n" + rooms.__doc__.split("\n\n", 1)[1],
        epilog="example: ./tiltmap rooms --seed 3 --out /tmp/room3.json && "
               "./tiltmap run --scene /tmp/room3.json --out /tmp/room3 --noise-scale 0")
    p.add_argument("--seed", type=int, required=True, help="the room's number (numpy Generator seed), >= 0")
    p.add_argument("--out", required=True, help="scene file to write ('-': standard output)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from .. import rooms
    from ..scene import Scene

    if args.seed < 0:
        print("tiltmap rooms: --seed must be >= 0", file=sys.stderr)
        return 2
    scene = rooms.generate(args.seed)
    text = rooms.dumps(scene)
    Scene.from_dict(scene, f"room {args.seed}")  # what the reader refuses is never written
    if args.out == "-":
        sys.stdout.write(text)
    else:
        from pathlib import Path
        path = Path(args.out)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        print(f"tiltmap rooms: {path}: {scene['description']}", file=sys.stderr)
    return 0
