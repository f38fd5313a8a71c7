"""`./tiltmap replay` (= tools/replay): publish a recorded log again with lcm-logplayer, at a speed
factor, optionally only some channels.  With --out DIR: run the stages downstream of the log's data
under the supervisor, feed them the log, and write the files of a run (docs/design.md §8) into DIR."""
from __future__ import annotations

import argparse
import sys
import time

from ..config import lcm_url as default_lcm_url


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", help="an lcm-logger file")
    p.add_argument("--speed", type=float, default=1.0, metavar="K",
                   help="K times the recorded pace (default 1)")
    p.add_argument("--channels", default=None, metavar="REGEX", help="only these channels (default: all)")
    p.add_argument("--lcm-url", default=None, help="LCM URL (default: $LCM_DEFAULT_URL, ttl=0)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="map the log: start sync/mls_map/planes/projection2d (as the log needs), "
                        "replay into them and write the run's files into DIR")
    p.add_argument("--set", action="append", default=[], metavar="SVC.FIELD=VALUE",
                   help="with --out: override a service field (repeatable)")
    p.add_argument("--robot-size", type=float, default=0.5, metavar="M", help="with --out: robot height (m)")


def run(args: argparse.Namespace) -> int:
    from ..recording import replay, summary
    url = args.lcm_url or default_lcm_url()
    try:
        n, per, span = summary(args.log)
    except (OSError, ValueError) as e:
        print(f"replay: cannot read {args.log}: {e}", file=sys.stderr)
        return 2
    if not args.speed > 0:
        print("replay: --speed must be > 0", file=sys.stderr)
        return 2
    if args.out:
        from pathlib import Path

        from ..pipeline import replay_to_outputs
        return replay_to_outputs(Path(args.log), Path(args.out).resolve(), args.speed, args.set,
                                 args.lcm_url, args.robot_size)
    print(f"replay: {n} events over {span:.2f} s from {args.log} at speed {args.speed:g} on {url}",
          file=sys.stderr, flush=True)
    t0 = time.monotonic()
    try:
        code = replay(args.log, url, args.speed, args.channels)
    except KeyboardInterrupt:
        return 130
    print(f"replay: done in {time.monotonic() - t0:.2f} s (lcm-logplayer exit {code})", file=sys.stderr)
    return code


def register(subparsers) -> None:
    p = subparsers.add_parser("replay", help="publish a recorded log again (lcm-logplayer)", description=__doc__)
    add_arguments(p)
    p.set_defaults(func=run)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="replay", description=__doc__)
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
