"""./tiltmap grid: the navigation grid (docs/design.md §6, §8).

  tiltmap grid save DIR [--from LOG] [--timeout S]     the nav_* files of the next (or the log's last) NAV_GRID
  tiltmap grid params --robot-size M [--step-height M] re-project the last map for another robot
"""
from __future__ import annotations

import math
import sys
import threading
import time
from pathlib import Path

from ..config import lcm_url


def _last_grid_in_log(path: Path, channel: str):
    from tiltmap_lcm import nav_grid_t

    from .. import lcmlog
    last = None
    for event in lcmlog.events(path, {channel}):
        try:
            last = nav_grid_t.decode(event.data)
        except Exception as e:  # noqa: BLE001 - a bad message in a log is reported, not fatal
            print(f"tiltmap grid: skipping an undecodable {channel} message: {e}", file=sys.stderr)
    return last


def _wait_for_grid(url: str, channel: str, timeout: float):
    import lcm
    from tiltmap_lcm import nav_grid_t

    got: list = []
    done = threading.Event()

    def on_message(_channel, data):
        try:
            got.append(nav_grid_t.decode(data))
            done.set()
        except Exception as e:  # noqa: BLE001
            print(f"tiltmap grid: undecodable {channel} message: {e}", file=sys.stderr)

    lc = lcm.LCM(url)
    sub = lc.subscribe(channel, on_message)
    deadline = time.monotonic() + timeout
    try:
        while not done.is_set() and time.monotonic() < deadline:
            lc.handle_timeout(100)
    finally:
        lc.unsubscribe(sub)
    return got[0] if got else None


def _save(args) -> int:
    from .. import nav_io
    if args.from_log:
        if not Path(args.from_log).is_file():
            print(f"tiltmap grid: no such log: {args.from_log}", file=sys.stderr)
            return 1
        try:
            msg = _last_grid_in_log(Path(args.from_log), args.channel)
        except (OSError, ValueError) as e:
            print(f"tiltmap grid: cannot read {args.from_log}: {e}", file=sys.stderr)
            return 1
        if msg is None:
            print(f"tiltmap grid: no {args.channel} message in {args.from_log}", file=sys.stderr)
            return 1
    else:
        msg = _wait_for_grid(args.lcm_url or lcm_url(), args.channel, args.timeout)
        if msg is None:
            print(f"tiltmap grid: no {args.channel} within {args.timeout:g} s", file=sys.stderr)
            return 1
    try:
        grid = nav_io.decode_nav_grid(msg)
    except nav_io.NavGridError as e:
        print(f"tiltmap grid: {e}", file=sys.stderr)
        return 1
    paths = nav_io.write_nav_files(grid, args.dir)
    counts = grid.counts
    print(f"tiltmap grid: {grid.classes.shape[1]} x {grid.classes.shape[0]} cells of {grid.resolution:g} m, "
          f"robot {grid.robot_size:g} m: free {counts[1]}, obstacle {counts[2]}, negative {counts[3]}, "
          f"unknown {counts[0]}")
    for p in paths.values():
        print(p)
    return 0


def _params(args) -> int:
    import lcm
    from tiltmap_lcm import projection_params_t
    for name, v in (("--robot-size", args.robot_size), ("--step-height", args.step_height)):
        if v is not None and not (math.isfinite(v) and v >= 0):
            print(f"tiltmap grid: {name} must be a non-negative number", file=sys.stderr)
            return 2
    msg = projection_params_t()
    msg.utime = int(time.time() * 1e6)
    msg.robot_size_m = args.robot_size if args.robot_size is not None else math.nan
    msg.step_height_m = args.step_height if args.step_height is not None else math.nan
    lcm.LCM(args.lcm_url or lcm_url()).publish(args.channel, msg.encode())
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("grid", help="the 2D navigation grid: save its files, change the robot size")
    sub = p.add_subparsers(dest="grid_command", metavar="ACTION")
    s = sub.add_parser("save", help="write nav_grid.gridmap/.png/.pgm/.yaml and nav_classes.pgm (docs/design.md §8)")
    s.add_argument("dir", help="output directory")
    s.add_argument("--from", dest="from_log", metavar="LOG", help="take the last NAV_GRID of an lcm-logger file")
    s.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for a NAV_GRID on the bus")
    s.add_argument("--channel", default="NAV_GRID")
    s.add_argument("--lcm-url", help="LCM URL (default: $LCM_DEFAULT_URL, ttl=0)")
    s.set_defaults(func=_save)
    q = sub.add_parser("params", help="send new robot_size / step_height to projection2d (re-projects at once)")
    q.add_argument("--robot-size", type=float, help="robot height (m)")
    q.add_argument("--step-height", type=float, help="highest climbable step (m)")
    q.add_argument("--channel", default="PROJECTION_PARAMS")
    q.add_argument("--lcm-url", help="LCM URL (default: $LCM_DEFAULT_URL, ttl=0)")
    q.set_defaults(func=_params)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])
