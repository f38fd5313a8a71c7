"""`./tiltmap status`: every service on the bus, from its heartbeats (= tools/supervise status)."""
from __future__ import annotations

import argparse

from ..config import lcm_url as default_lcm_url
from .supervise import run_status


def run(args: argparse.Namespace) -> int:
    return run_status(args.lcm_url or default_lcm_url(), args.listen_s, args.channel)


def register(subparsers) -> None:
    p = subparsers.add_parser("status", help="print each service's state, restarts and counters from HEARTBEAT",
                              description=__doc__)
    p.add_argument("--lcm-url", default=None, help="LCM URL (default: $LCM_DEFAULT_URL, ttl=0)")
    p.add_argument("--listen-s", type=float, default=1.5, help="how long to listen (s)")
    p.add_argument("--channel", default="HEARTBEAT", help="heartbeat channel")
    p.set_defaults(func=run)
