"""`./tiltmap supervise` (= tools/supervise): run a service set under the supervisor, or print its
status from the heartbeats (`supervise status`)."""
from __future__ import annotations

import argparse
import signal
import sys

from ..config import ConfigError
from ..config import lcm_url as default_lcm_url
from ..stopflag import StopFlag


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", nargs="?", choices=("up", "status", "check"), default="up",
                   help="up: start the set and keep it running until SIGINT/SIGTERM (default); "
                        "status: print every service's state from the HEARTBEAT channel; "
                        "check: print the resolved commands and exit")
    p.add_argument("--config", default=None,
                   help="service file (default: tools/services.toml)")
    p.add_argument("--set", action="append", default=[], metavar="SVC.FIELD=VALUE",
                   help="override one field of one service, e.g. planes.command=\"python3 my_planes.py\" "
                        "(value parsed as TOML, else a plain string; repeatable)")
    p.add_argument("--var", action="append", default=[], metavar="KEY=VALUE",
                   help="set a ${KEY} of the file's [vars] (repeatable)")
    p.add_argument("--only", default=None, metavar="A,B",
                   help="start only these services (their other dependencies are assumed running)")
    p.add_argument("--log-dir", default=None, help="one log file per service (default: RUN_DIR/logs)")
    p.add_argument("--run-dir", default=None,
                   help="${run_dir}: device links, checkpoints (default: out/supervise-<time>)")
    p.add_argument("--lcm-url", default=None, help="LCM URL (default: $LCM_DEFAULT_URL, ttl=0)")
    p.add_argument("--keep-going", action="store_true",
                   help="keep the others running when a required service is given up on "
                        "(default: stop everything and exit 1)")
    p.add_argument("--listen-s", type=float, default=1.5, help="status: how long to listen (s)")


def run_status(url: str, listen_s: float, channel: str = "HEARTBEAT") -> int:
    from ..status_view import collect_heartbeats, format_table, status_rows
    latest = collect_heartbeats(url, listen_s, channel)
    if not latest:
        print(f"no heartbeat on {channel} within {listen_s:g} s ({url})", file=sys.stderr)
        return 1
    print(format_table(status_rows(latest)))
    return 0


def run(args: argparse.Namespace) -> int:
    url = args.lcm_url or default_lcm_url()
    if args.action == "status":
        return run_status(url, args.listen_s)

    from ..status_view import format_table
    from ..supervisor import DEFAULT_CONFIG, Supervisor, SupervisorError
    from ..supervisor_config import parse_var_items
    try:
        sup = Supervisor(args.config or DEFAULT_CONFIG, overrides=args.set, vars=parse_var_items(args.var),
                         log_dir=args.log_dir, lcm_url=url, run_dir=args.run_dir,
                         only=[s for s in args.only.split(",") if s] if args.only else None)
    except ConfigError as e:
        print(f"supervise: {e}", file=sys.stderr)
        return 2
    if args.action == "check":
        for s in sup.set.services:
            deps = f"  (after {', '.join(s.depends_on)})" if s.depends_on else ""
            print(f"{s.name}: {' '.join(s.argv) if not s.external else '(external: awaited, not started)'}{deps}")
        return 0

    # the handler only records the signal (see stopflag), and makes a start in progress give up
    stop = StopFlag(on_signal=sup.interrupt)
    code = 0
    try:
        sup.start()
        print(format_table([{**r, "age_s": r["heartbeat_age_s"]} for r in sup.status()]), flush=True)
        print(f"supervise: all services up (logs in {sup.log_dir}); Ctrl-C stops them", file=sys.stderr,
              flush=True)
        while not stop.sleep(0.2):
            failed = sup.failed_required()
            if failed and not args.keep_going:
                print(f"supervise: required service(s) given up: {', '.join(failed)}; stopping everything",
                      file=sys.stderr, flush=True)
                code = 1
                break
    except SupervisorError as e:
        print(f"supervise: {e}", file=sys.stderr, flush=True)
        code = 130 if stop.is_set() else 1
    finally:
        # a second Ctrl-C during the stop must not leave processes: ignore it, the stop is bounded
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)
        sup.stop(stop.signum or signal.SIGTERM)
    return code


def register(subparsers) -> None:
    p = subparsers.add_parser("supervise", help="run the service set (tools/services.toml) under the supervisor",
                              description=__doc__)
    add_arguments(p)
    p.set_defaults(func=run)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="supervise", description=__doc__)
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
