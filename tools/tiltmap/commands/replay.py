"""`./tiltmap replay` (= tools/replay): publish a recorded log again with lcm-logplayer, at a speed
factor, optionally only some channels.  With --out DIR: run the stages downstream of the log's data
under the supervisor, feed them the log, and write the files of a run (docs/design.md §8) into DIR.

With --only STAGE (planes, mls_map, projection2d) --out DIR: start only that stage, feed it the
log's input channels of it (at their recorded times, or --fast), record its output and compare it
with the log's own output of that stage (DIR/comparison.txt; docs/stages.md):

    ./tiltmap replay out/demo/bus.lcmlog --only planes --set planes.min_inliers=80 --out out/p80
    ./tiltmap replay out/demo/bus.lcmlog --only planes --set 'planes.command=${python} my_planes.py' --out out/mine
    ./tiltmap replay out/demo/bus.lcmlog --only planes --against out/p80/bus.lcmlog --out out/cmp

--set STAGE.FIELD=V changes a field of the stage's service table (command, ready, ...); any other
--set STAGE.KEY=V is a parameter of the stage, passed to it as --set KEY=V."""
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
                   help="with --out: override a service field (repeatable); with --only STAGE also "
                        "STAGE.KEY=VALUE for a parameter of the stage")
    p.add_argument("--robot-size", type=float, default=None, metavar="M",
                   help="with --out: robot height (m; default 0.5, with --only the log's own)")
    p.add_argument("--only", default=None, metavar="STAGE",
                   help="with --out: replay one stage (planes, mls_map, projection2d) against the log and "
                        "compare its output with the log's own")
    p.add_argument("--fast", action="store_true",
                   help="with --only: as fast as the stage takes the messages instead of their recorded times")
    p.add_argument("--against", default=None, metavar="OTHER_LOG",
                   help="with --only: start nothing, compare the stage's output in LOG with OTHER_LOG's")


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
    if args.only or args.against or args.fast:
        from pathlib import Path

        from ..stage_replay import replay_stage
        if not args.only or not args.out:
            print("replay: --fast and --against go with --only STAGE and --out DIR", file=sys.stderr)
            return 2
        if args.against and args.set:
            print("replay: --against compares two logs; --set has nothing to change there", file=sys.stderr)
            return 2
        return replay_stage(Path(args.log), args.only, Path(args.out), args.set, args.speed, args.fast,
                            Path(args.against) if args.against else None, args.lcm_url, args.robot_size)
    if args.out:
        from pathlib import Path

        from ..pipeline import replay_to_outputs
        return replay_to_outputs(Path(args.log), Path(args.out).resolve(), args.speed, args.set,
                                 args.lcm_url, 0.5 if args.robot_size is None else args.robot_size)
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
    p = subparsers.add_parser("replay", help="publish a recorded log again (lcm-logplayer); --only: one stage "
                              "against it", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    p.set_defaults(func=run)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="replay", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
