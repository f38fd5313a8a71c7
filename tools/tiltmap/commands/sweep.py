"""./tiltmap sweep: ask sync for a tilt sweep (SWEEP_REQUEST) and follow SWEEP_STATUS with a
progress bar until DONE (exit 0) or FAILED / timeout (exit 1).  Defaults: docs/design.md §7
(-45 .. 15 deg by 0.5 deg per laser revolution, pan 0)."""
from __future__ import annotations

import math
import os
import sys
import time

from tiltmap.config import lcm_url


def register(subparsers) -> None:
    p = subparsers.add_parser("sweep", help="run a tilt sweep through sync and show its progress",
                              description=__doc__)
    p.add_argument("--pan", type=float, default=0.0, help="pan of the sweep (deg, default 0)")
    p.add_argument("--pans", default=None,
                   help="several pans, comma-separated (deg): one sweep each, e.g. 0,90,180,270")
    p.add_argument("--tilt-init", type=float, default=-45.0, help="start tilt (deg, default -45)")
    p.add_argument("--tilt-end", type=float, default=15.0, help="end tilt (deg, default 15)")
    p.add_argument("--tilt-inc", type=float, default=0.5,
                   help="tilt per laser revolution (deg, default 0.5)")
    p.add_argument("--timeout", type=float, default=None,
                   help="seconds to wait for DONE (default: 3 x the expected time + 30 s)")
    p.add_argument("--lcm-url", default=None, help="LCM URL (default: $LCM_DEFAULT_URL, ttl=0)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    import lcm
    from tiltmap.pipeline import progress_bar, progress_end
    from tiltmap.testbus import Listener
    from tiltmap_lcm import sweep_request_t, sweep_status_t

    try:
        pans = ([float(x) for x in args.pans.split(",") if x.strip()] if args.pans else [args.pan])
    except ValueError:
        print(f"tiltmap sweep: --pans wants numbers separated by commas, got {args.pans!r}",
              file=sys.stderr)
        return 2
    if not pans or args.tilt_inc <= 0 or args.tilt_init == args.tilt_end:
        print("tiltmap sweep: needs a pan, --tilt-inc > 0 and --tilt-init != --tilt-end", file=sys.stderr)
        return 2
    revolutions = abs(args.tilt_end - args.tilt_init) / args.tilt_inc
    expected = len(pans) * (revolutions * 0.1 + 5.0)
    timeout = args.timeout if args.timeout is not None else 3 * expected + 30

    url = args.lcm_url or lcm_url()
    listener = Listener(url, {"SWEEP_STATUS": sweep_status_t})
    lc = lcm.LCM(url)
    req = sweep_request_t()
    req.utime = int(time.time() * 1e6)
    req.request_id = (os.getpid() << 20) + int(time.time() * 1000) % (1 << 20)
    req.sender = "tiltmap-sweep"
    req.pans_rad = [math.radians(p) for p in pans]
    req.npans = len(pans)
    req.tilt_init_rad = math.radians(args.tilt_init)
    req.tilt_end_rad = math.radians(args.tilt_end)
    req.tilt_inc_rad = math.radians(args.tilt_inc)
    names = {sweep_status_t.IDLE: "idle", sweep_status_t.MOVING_TO_START: "moving to start",
             sweep_status_t.SWEEPING: "sweeping", sweep_status_t.DONE: "done",
             sweep_status_t.FAILED: "failed"}
    try:
        lc.publish("SWEEP_REQUEST", req.encode())
        deadline = time.monotonic() + timeout
        last = None
        resent = False
        while time.monotonic() < deadline:
            with listener.cond:
                listener.cond.wait(0.2)
                mine = [s for s in listener.messages["SWEEP_STATUS"] if s.request_id == req.request_id]
            if not mine and not resent and time.monotonic() > deadline - timeout + 2.0:
                lc.publish("SWEEP_REQUEST", req.encode())  # UDP can lose a request: once more
                resent = True
            if not mine:
                continue
            last = mine[-1]
            if not args.quiet:
                progress_bar(last.progress, f"pan {last.pan_index + 1}/{last.npans} "
                                            f"{names.get(last.state, '?')}, {last.scans} scans", key="sweep")
            if last.state in (sweep_status_t.DONE, sweep_status_t.FAILED):
                break
        if not args.quiet:
            progress_end("sweep")
        if last is None:
            print(f"tiltmap sweep: no SWEEP_STATUS within {timeout:.0f} s (is tiltmap-sync running on "
                  f"{url}?)", file=sys.stderr)
            return 1
        if last.state == sweep_status_t.DONE:
            print(f"sweep done: {last.scans} scans, {len(pans)} pan(s)")
            return 0
        if last.state == sweep_status_t.FAILED:
            print(f"sweep failed: {last.message}", file=sys.stderr)
            return 1
        print(f"tiltmap sweep: not done within {timeout:.0f} s (last: {names.get(last.state, '?')}, "
              f"{last.scans} scans)", file=sys.stderr)
        return 1
    finally:
        listener.close()
