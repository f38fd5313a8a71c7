"""A module that is not MRPT reading tiltmap's navigation grid: it subscribes to NAV_GRID, decodes
each message with lcm, zlib and numpy only (no tiltmap package), refuses a grid whose status is
an error, prints a one-line summary and plans a shortest 8-connected path over the free cells.

    .venv/bin/python tools/examples/nav_grid_consumer.py --once --goal 6.3 4.7
    .venv/bin/python tools/examples/nav_grid_consumer.py --start 2 3 --goal 6.3 4.7 --lcm-url udpm://...

The grid (lcmtypes/nav_grid_t.lcm): `classes` is an int8 raster, one byte a cell, row-major from
(x_min_m, y_min_m) with x along a row and y upward, zlib-compressed when encoding == 1; values
UNKNOWN 0, FREE 1, OBSTACLE 2, NEGATIVE_OBSTACLE 3. status OK and NO_POSE are grids to use;
NO_GROUND and OFF_MAP are all-unknown grids made for a pose where the robot cannot stand.

The path starts from the grid's own robot pose (robot_x_m, robot_y_m), or --start. A step goes to
one of the 8 neighbours; a diagonal step only when both cells beside it are free too, so the path
never squeezes between two obstacles touching at a corner. The laser never sees the floor right
round the robot, so on a fresh grid the robot's free footprint sits in a ring of unknown cells:
--through-unknown lets the path cross unknown cells (services/nav's default, nav.unknown_is_obstacle =
false), never an obstacle or a drop. Exit code with --once: 0 a path (or no --goal), 1 no path, 3
the grid was refused (2 is a bad command line)."""
from __future__ import annotations

import argparse
import heapq
import math
import select
import signal
import sys
import zlib

import lcm
import numpy as np

from tiltmap_lcm import nav_grid_t

CLASS_NAMES = ("unknown", "free", "obstacle", "negative_obstacle")
STATUS_NAMES = {nav_grid_t.STATUS_OK: "OK", nav_grid_t.STATUS_NO_POSE: "NO_POSE",
                nav_grid_t.STATUS_NO_GROUND: "NO_GROUND", nav_grid_t.STATUS_OFF_MAP: "OFF_MAP"}
USABLE = (nav_grid_t.STATUS_OK, nav_grid_t.STATUS_NO_POSE)
MAX_CELLS = 16 << 20      # a bound on width * height: a message cannot make us allocate more
ENCODING_RAW, ENCODING_ZLIB = 0, 1   # mls_snapshot_t.RAW / ZLIB, as nav_grid_t.encoding says


class BadGrid(ValueError):
    """A NAV_GRID message that cannot be read: dropped with this reason."""


def decode_grid(data: bytes):
    """The message and its class raster classes[iy, ix] (int8), every field checked first: the bus
    has no authentication, so sizes, counts and the inflated length are never trusted."""
    try:
        msg = nav_grid_t.decode(data)
    except Exception as e:       # garbage, a message of another type, a truncated one
        raise BadGrid(f"does not decode as nav_grid_t ({e})") from None
    if not (0 < msg.width and 0 < msg.height and msg.width * msg.height <= MAX_CELLS):
        raise BadGrid(f"bad size {msg.width}x{msg.height}")
    if not (math.isfinite(msg.resolution_m) and msg.resolution_m > 0
            and math.isfinite(msg.x_min_m) and math.isfinite(msg.y_min_m)):
        raise BadGrid("resolution or origin not a positive finite number")
    # LCM's Python decoder reads a short byte array without complaint: compare with its count.
    if msg.n_class_bytes != len(msg.classes):
        raise BadGrid(f"classes holds {len(msg.classes)} bytes, n_class_bytes says {msg.n_class_bytes}")
    cells = msg.width * msg.height
    if msg.encoding == ENCODING_ZLIB:
        inflater = zlib.decompressobj()
        try:
            raw = inflater.decompress(msg.classes, cells + 1)   # never more than one cell too many
        except zlib.error as e:
            raise BadGrid(f"classes do not inflate ({e})") from None
    elif msg.encoding == ENCODING_RAW:
        raw = msg.classes
    else:
        raise BadGrid(f"unknown encoding {msg.encoding}")
    if len(raw) != cells:
        raise BadGrid(f"classes hold {len(raw)} cells, width * height is {cells}")
    classes = np.frombuffer(raw, dtype=np.int8).reshape(msg.height, msg.width)
    if classes.min() < 0 or classes.max() > 3:
        raise BadGrid("a class value outside 0..3")
    if msg.status not in STATUS_NAMES:
        raise BadGrid(f"unknown status {msg.status}")
    return msg, classes


def summary(msg, classes) -> str:
    """One line: size, resolution, origin, status and the cells of each class (counted on the raster)."""
    counts = np.bincount(classes.ravel(), minlength=4)
    status = STATUS_NAMES[msg.status] + (f" ({msg.status_detail})" if msg.status_detail else "")
    per_class = ", ".join(f"{name} {int(n)}" for name, n in zip(CLASS_NAMES, counts))
    return (f"NAV_GRID {msg.width}x{msg.height} cells of {msg.resolution_m:.3f} m from "
            f"({msg.x_min_m:.3f}, {msg.y_min_m:.3f}), status {status}: {per_class}")


def cell_of(msg, x: float, y: float) -> tuple[int, int]:
    return math.floor((x - msg.x_min_m) / msg.resolution_m), math.floor((y - msg.y_min_m) / msg.resolution_m)


def centre_of(msg, ix: int, iy: int) -> tuple[float, float]:
    return msg.x_min_m + (ix + 0.5) * msg.resolution_m, msg.y_min_m + (iy + 0.5) * msg.resolution_m


def shortest_path(passable: np.ndarray, start: tuple[int, int], goal: tuple[int, int]):
    """A* over the cells where passable[iy, ix], 8-connected, a step costing 1 or sqrt(2) cells;
    the octile distance is the heuristic (never more than the true cost, so the path is a
    shortest one). Returns [(ix, iy), ...] from start to goal, or None when the goal cannot be
    reached."""
    height, width = passable.shape
    diagonal = math.sqrt(2.0)

    def octile(ix, iy):
        dx, dy = abs(ix - goal[0]), abs(iy - goal[1])
        return max(dx, dy) + (diagonal - 1.0) * min(dx, dy)

    cost = {start: 0.0}
    came_from = {}
    frontier = [(octile(*start), 0.0, start)]
    while frontier:
        _, g, cell = heapq.heappop(frontier)
        if cell == goal:
            path = [cell]
            while cell in came_from:
                cell = came_from[cell]
                path.append(cell)
            return path[::-1]
        if g > cost[cell]:
            continue                     # an older, longer entry for a cell already improved
        ix, iy = cell
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                nx, ny = ix + dx, iy + dy
                if (dx == dy == 0) or not (0 <= nx < width and 0 <= ny < height) or not passable[ny, nx]:
                    continue
                if dx and dy and not (passable[iy, nx] and passable[ny, ix]):
                    continue             # no cutting a corner between two blocked cells
                step = diagonal if dx and dy else 1.0
                if g + step < cost.get((nx, ny), math.inf):
                    cost[(nx, ny)] = g + step
                    came_from[(nx, ny)] = cell
                    heapq.heappush(frontier, (g + step + octile(nx, ny), g + step, (nx, ny)))
    return None


def plan(msg, classes, start_xy, goal_xy, through_unknown=False) -> bool:
    """Prints the path from start_xy (or the grid's robot pose) to goal_xy, or "no path" and why."""
    passable = classes == nav_grid_t.FREE
    if through_unknown:
        passable |= classes == nav_grid_t.UNKNOWN
    over = "free and unknown cells" if through_unknown else "free cells"
    if start_xy is None:
        if not (math.isfinite(msg.robot_x_m) and math.isfinite(msg.robot_y_m)):
            print("no path: no start (the grid carries no robot pose); give --start X Y")
            return False
        start_xy = (msg.robot_x_m, msg.robot_y_m)
    ends = {}
    for what, (x, y) in (("start", start_xy), ("goal", goal_xy)):
        ix, iy = cell_of(msg, x, y)
        if not (0 <= ix < msg.width and 0 <= iy < msg.height):
            print(f"no path: the {what} ({x:.3f}, {y:.3f}) is outside the grid")
            return False
        if not passable[iy, ix]:
            print(f"no path: the {what} ({x:.3f}, {y:.3f}) is not free but {CLASS_NAMES[classes[iy, ix]]}")
            return False
        ends[what] = (ix, iy)
    path = shortest_path(passable, ends["start"], ends["goal"])
    if path is None:
        print(f"no path: the goal ({goal_xy[0]:.3f}, {goal_xy[1]:.3f}) is unreachable from the start "
              f"({start_xy[0]:.3f}, {start_xy[1]:.3f}) over {over}")
        return False
    length = sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(path, path[1:])) * msg.resolution_m
    first, last = centre_of(msg, *path[0]), centre_of(msg, *path[-1])
    print(f"path {length:.3f} m, {len(path)} cells from ({first[0]:.3f}, {first[1]:.3f}) "
          f"to ({last[0]:.3f}, {last[1]:.3f}) over {over}:")
    for ix, iy in path:
        x, y = centre_of(msg, ix, iy)
        print(f"  {x:.3f} {y:.3f}")
    return True


def _version() -> str:
    """The installed tiltmap's version (the project is installed into its venv), else unknown."""
    try:
        from importlib.metadata import version
        return version("tiltmap")
    except Exception:  # noqa: BLE001 - a copy of this file outside the project has none
        return "unknown"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lcm-url", default=None, help="LCM URL (default: $LCM_DEFAULT_URL, else LCM's own default)")
    ap.add_argument("--channel", default="NAV_GRID", help="the grid's channel (default NAV_GRID)")
    ap.add_argument("--goal", nargs=2, type=float, metavar=("X", "Y"), help="plan to this point (m, map frame)")
    ap.add_argument("--start", nargs=2, type=float, metavar=("X", "Y"),
                    help="plan from here instead of the grid's robot pose (m)")
    ap.add_argument("--through-unknown", action="store_true",
                    help="let the path cross unknown cells too (never obstacles or drops)")
    ap.add_argument("--once", action="store_true", help="exit after the first grid (exit code: see above)")
    ap.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    args = ap.parse_args(argv)

    lc = lcm.LCM(args.lcm_url) if args.lcm_url else lcm.LCM()   # no URL: LCM reads $LCM_DEFAULT_URL
    result = []      # exit codes of the grids handled, the last one counts

    def on_grid(channel, data):
        try:
            msg, classes = decode_grid(data)
        except BadGrid as e:    # a corrupt message is dropped with its reason; we wait for the next
            print(f"error: {channel} message dropped: {e}", file=sys.stderr, flush=True)
            return
        if msg.status not in USABLE:
            print(f"refused {channel}: status {STATUS_NAMES[msg.status]}: {msg.status_detail or 'no reason given'} "
                  "(an all-unknown grid, nothing to plan on)", flush=True)
            result.append(3)
            return
        print(summary(msg, classes), flush=True)
        ok = True
        if args.goal is not None:
            ok = plan(msg, classes, tuple(args.start) if args.start else None, tuple(args.goal),
                      args.through_unknown)
        sys.stdout.flush()
        result.append(0 if ok else 1)

    lc.subscribe(args.channel, on_grid)
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(True))
    while not stop and not (args.once and result):
        ready, _, _ = select.select([lc.fileno()], [], [], 0.2)
        if ready:
            lc.handle()
    return result[-1] if args.once and result else 0


if __name__ == "__main__":
    raise SystemExit(main())
