"""`./tiltmap spy` (= tools/spy, make spy): lcm-spy with the tiltmap types on its CLASSPATH."""
from __future__ import annotations

import argparse
import os
import subprocess

from .. import paths


def run(args: argparse.Namespace) -> int:
    argv = [str(paths.REPO / "tools" / "spy")]
    if args.classpath:
        argv.append("--classpath")
    if args.lcm_url:
        argv += ["--lcm-url", args.lcm_url]
    try:
        return subprocess.call(argv, env=dict(os.environ))
    except KeyboardInterrupt:
        return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("spy", help="inspect the live bus with lcm-spy (every tiltmap type decoded)",
                              description=__doc__)
    p.add_argument("--lcm-url", default=None, help="LCM URL (default: $LCM_DEFAULT_URL, ttl=0)")
    p.add_argument("--classpath", action="store_true", help="print the CLASSPATH it uses and exit")
    p.set_defaults(func=run)
