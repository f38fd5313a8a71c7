"""`./tiltmap record` (= tools/record): lcm-logger to a file, for some channels, for a duration or
until a message arrives on a channel (or until Ctrl-C)."""
from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

from ..config import lcm_url as default_lcm_url


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="the log file to write (lcm-logger format)")
    p.add_argument("--channels", default=None, metavar="REGEX",
                   help="channels to record, a regex such as 'LASER_SCAN|PTU_.*' (default: all)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--until", default=None, metavar="CHANNEL",
                   help="stop once a message arrives on CHANNEL (bounded by --duration if given)")
    p.add_argument("--lcm-url", default=None, help="LCM URL (default: $LCM_DEFAULT_URL, ttl=0)")


def run(args: argparse.Namespace) -> int:
    from ..recording import Recorder, RecorderError, summary, wait_for_message
    from ..stopflag import StopFlag
    if args.duration is not None and not args.duration > 0:
        print("record: --duration must be > 0", file=sys.stderr)
        return 2
    url = args.lcm_url or default_lcm_url()
    stop = StopFlag()  # its handler takes no lock (see stopflag)
    rec = Recorder(args.out, args.channels, url)
    until_seen = threading.Event()
    subscribed = threading.Event()
    if args.until:
        # subscribed before the logger starts, so the stop message cannot slip by
        threading.Thread(target=lambda: wait_for_message(url, args.until, None, subscribed.set) and until_seen.set(),
                         daemon=True).start()
        subscribed.wait(5)
    try:
        rec.start()
    except RecorderError as e:
        print(f"record: {e}", file=sys.stderr)
        return 1
    what = f"channels {rec.regex}" if args.channels else "all channels"
    print(f"record: recording {what} on {url} to {args.out}", file=sys.stderr, flush=True)
    t0 = time.monotonic()
    reason = "signal"
    while not stop.is_set():
        if until_seen.is_set():  # Recorder.stop() drains the logger's socket first
            reason = f"message on {args.until}"
            break
        if args.duration is not None and time.monotonic() - t0 >= args.duration:
            reason = f"{args.duration:g} s"
            break
        if not rec.running():
            print("record: lcm-logger ended on its own", file=sys.stderr)
            reason = "logger ended"
            break
        stop.sleep(0.02)
    code = rec.stop()
    n, per, span = summary(args.out)
    detail = ", ".join(f"{c}: {k}" for c, k in sorted(per.items()))
    print(f"record: stopped ({reason}); {n} events over {span:.2f} s in {args.out}"
          + (f" ({detail})" if detail else ""), file=sys.stderr, flush=True)
    if args.until and not until_seen.is_set() and reason != "signal":
        return 3  # the stop message never came
    return 0 if code in (0, -signal.SIGINT) else 1


def register(subparsers) -> None:
    p = subparsers.add_parser("record", help="record channels of the bus to an lcm-logger file",
                              description=__doc__)
    add_arguments(p)
    p.set_defaults(func=run)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="record", description=__doc__)
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
