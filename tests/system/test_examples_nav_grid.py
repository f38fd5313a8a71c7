"""The example NAV_GRID consumers (tools/examples/nav_grid_consumer.py and .cc, the path for a
module that is not MRPT) on the bus, fed real grids: projection2d projects the office snapshot of
tests/data/viewer_office.lcmlog without a pose (NO_POSE), from the robot's pose (OK) and from a
pose off the map (OFF_MAP). Each example, run with --once --goal, must print the counts
nav_io.decode_nav_grid finds, a path from the start to the goal through free cells only that is a
shortest one, "no path" with the reason for a goal in an obstacle or cut off, refuse the error
grid with its reason, and outlive corrupt messages."""
from __future__ import annotations

import heapq
import math
import re
import sys
import time
import zlib

import numpy as np
import pytest

from tiltmap import lcmlog, nav_io, paths
from tiltmap.testbus import Bus
from tiltmap_lcm import heartbeat_t, mls_snapshot_t, nav_grid_t, pose2d_t

EXAMPLES = {
    "python": [sys.executable, str(paths.REPO / "tools/examples/nav_grid_consumer.py")],
    "cpp": [str(paths.binary("tiltmap-example-nav-grid-consumer"))],
}
ROBOT = (2.0, 3.0)            # the office log's robot pose
OFF_MAP = (50.0, 50.0)
SUMMARY = re.compile(r"^NAV_GRID (\d+)x(\d+) cells of ([\d.]+) m from \(([-\d.]+), ([-\d.]+)\), status (\w+)"
                     r"(?: \(.*\))?: unknown (\d+), free (\d+), obstacle (\d+), negative_obstacle (\d+)$", re.M)
PATH = re.compile(r"^path ([\d.]+) m, (\d+) cells from .* over .*:$", re.M)
WAYPOINT = re.compile(r"^  (-?[\d.]+) (-?[\d.]+)$", re.M)


def counter(beat, name):
    return dict(zip(beat.counter_names, beat.counter_values)).get(name, 0)


@pytest.fixture(scope="module")
def grids(tmp_path_factory):
    """Real NAV_GRID messages (encoded) from projection2d: {"no_pose", "ok", "off_map"}."""
    bus = Bus(tmp_path_factory.mktemp("projection2d"))
    try:
        listener = bus.listen({"NAV_GRID": nav_grid_t, "HEARTBEAT": heartbeat_t})
        bus.spawn([paths.binary("tiltmap-projection2d"), "--config",
                   paths.REPO / "services/projection2d/projection2d.toml"], "projection2d")
        listener.wait_for("HEARTBEAT", lambda m: m.name == "projection2d", timeout=15)
        snap = lcmlog.decode_all(paths.REPO / "tests/data/viewer_office.lcmlog", "MLS_SNAPSHOT", mls_snapshot_t)[-1]
        out = {}
        for key, pose, status in (("no_pose", None, nav_grid_t.STATUS_NO_POSE), ("ok", ROBOT, nav_grid_t.STATUS_OK),
                                  ("off_map", OFF_MAP, nav_grid_t.STATUS_OFF_MAP)):
            if pose is not None:
                p = pose2d_t()
                p.utime, (p.x, p.y) = 1, pose
                n = counter(listener.wait_for("HEARTBEAT", lambda m: m.name == "projection2d"), "poses_in")
                bus.publish("ROBOT_POSE", p)
                listener.wait_for("HEARTBEAT", lambda m: m.name == "projection2d" and counter(m, "poses_in") > n,
                                  timeout=5)
            snap.seq += 1       # a new snapshot: projection2d makes a grid for the pose it has now
            bus.publish("MLS_SNAPSHOT", snap)
            want = (lambda m: m.status == status and (pose is None or (m.robot_x_m, m.robot_y_m) == pose))
            msg = listener.wait_for("NAV_GRID", want, timeout=10)
            out[key] = msg.encode()
        return out
    finally:
        bus.close()


def run_example(bus, kind, grid: bytes, *args, corrupt=(), timeout=15.0):
    """Starts the example with --once and args, sends the corrupt messages until it has said it
    dropped each one (so it was listening and lived on), then the grid until it exits: (exit code,
    its output)."""
    name = f"{kind}-{len(bus.processes)}"      # a log of its own for each run
    p = bus.spawn(EXAMPLES[kind] + ["--once", *map(str, args)], name)
    deadline = time.monotonic() + timeout
    while corrupt and bus.log_of(p).count("message dropped") < len(corrupt):
        assert p.poll() is None, f"{kind} died on a corrupt message: {bus.log_of(p)}"
        assert time.monotonic() < deadline, f"{kind} said nothing of the corrupt messages: {bus.log_of(p)}"
        for data in corrupt:
            bus.publish("NAV_GRID", data)
        time.sleep(0.1)
    while p.poll() is None:
        assert time.monotonic() < deadline, f"{kind} did not exit after a grid: {bus.log_of(p)}"
        bus.publish("NAV_GRID", grid)
        try:
            p.wait(0.1)
        except Exception:
            pass
    return p.returncode, bus.log_of(p)


def decoded(grid: bytes) -> nav_io.NavGrid:
    return nav_io.decode_nav_grid(nav_grid_t.decode(grid))


def distances(free: np.ndarray, start: tuple[int, int]) -> dict:
    """Dijkstra over free[iy, ix] with the examples' moves (8 neighbours, a diagonal only between
    two free cells): the shortest length in cells to every cell reached."""
    h, w = free.shape
    dist, todo = {start: 0.0}, [(0.0, start)]
    while todo:
        d, (ix, iy) = heapq.heappop(todo)
        if d > dist[(ix, iy)]:
            continue
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                nx, ny = ix + dx, iy + dy
                if (dx or dy) and 0 <= nx < w and 0 <= ny < h and free[ny, nx] and \
                        (not (dx and dy) or (free[iy, nx] and free[ny, ix])):
                    nd = d + (math.sqrt(2.0) if dx and dy else 1.0)
                    if nd < dist.get((nx, ny), math.inf):
                        dist[(nx, ny)] = nd
                        heapq.heappush(todo, (nd, (nx, ny)))
    return dist


def centre(g: nav_io.NavGrid, cell) -> tuple[float, float]:
    return g.x_min + (cell[0] + 0.5) * g.resolution, g.y_min + (cell[1] + 0.5) * g.resolution


def check_summary(out: str, g: nav_io.NavGrid, status: str):
    m = SUMMARY.search(out)
    assert m, f"no summary line in: {out}"
    assert (int(m[1]), int(m[2])) == (g.classes.shape[1], g.classes.shape[0])
    assert float(m[3]) == pytest.approx(g.resolution, abs=1e-3)
    assert m[6] == status
    assert [int(v) for v in m.group(7, 8, 9, 10)] == g.counts


def check_path(out: str, g: nav_io.NavGrid, start, goal, passable: np.ndarray, length_cells: float):
    """The printed path: from the start's cell to the goal's, every cell passable (free, or with
    --through-unknown free or unknown), every step to one of 8 neighbours without cutting a corner,
    its length the printed one and the shortest."""
    m = PATH.search(out)
    assert m, f"no path line in: {out}"
    cells = [g.cell_of(float(x), float(y)) for x, y in WAYPOINT.findall(out)]
    assert len(cells) == int(m[2])
    assert cells[0] == g.cell_of(*start) and cells[-1] == g.cell_of(*goal)
    assert all(passable[iy, ix] for ix, iy in cells), "the path crosses a cell it may not"
    assert not any(g.classes[iy, ix] in (nav_io.OBSTACLE, nav_io.NEGATIVE) for ix, iy in cells)
    for (ax, ay), (bx, by) in zip(cells, cells[1:]):
        assert max(abs(bx - ax), abs(by - ay)) == 1, f"a jump from {(ax, ay)} to {(bx, by)}"
        if ax != bx and ay != by:
            assert passable[ay, bx] and passable[by, ax], f"a corner cut from {(ax, ay)} to {(bx, by)}"
    steps = sum(math.hypot(bx - ax, by - ay) for (ax, ay), (bx, by) in zip(cells, cells[1:]))
    assert float(m[1]) == pytest.approx(steps * g.resolution, abs=2e-3)
    assert steps == pytest.approx(length_cells, abs=1e-6), "not a shortest path"


def floor_region(g: nav_io.NavGrid) -> dict:
    """The largest region of free cells joined by the examples' moves: {cell: cells from its first}."""
    free = g.classes == nav_io.FREE
    best, seen = {}, set()
    for iy, ix in np.argwhere(free):
        if (ix, iy) not in seen:
            region = distances(free, (ix, iy))
            seen |= region.keys()
            best = max(best, region, key=len)
    return best


def farthest(passable: np.ndarray, start_cell) -> tuple[tuple[int, int], float]:
    dist = distances(passable, start_cell)
    cell = max(dist, key=dist.get)
    return cell, dist[cell]


@pytest.mark.parametrize("kind", EXAMPLES)
def test_path_over_free_cells_from_start(bus, grids, kind):
    """--start on the floor the laser saw, to the far end of it: free cells only, a shortest path.
    Without --start a grid without a pose has nothing to start from."""
    g = decoded(grids["no_pose"])
    assert g.robot_xy is None
    free = g.classes == nav_io.FREE
    start_cell = next(iter(floor_region(g)))
    goal_cell, length = farthest(free, start_cell)
    start, goal = centre(g, start_cell), centre(g, goal_cell)
    code, out = run_example(bus, kind, grids["no_pose"], "--start", *start, "--goal", *goal)
    print(f"\n{kind}: " + "\n".join(out.splitlines()[:3]))
    assert code == 0, out
    check_summary(out, g, "NO_POSE")
    check_path(out, g, start, goal, free, length)
    assert length > 40, "a path this short proves little"
    code, out = run_example(bus, kind, grids["no_pose"], "--goal", *goal)
    assert code == 1 and "no path: no start" in out, out


@pytest.mark.parametrize("kind", EXAMPLES)
def test_from_the_grids_robot_pose_after_corrupt_messages(bus, grids, kind):
    """From the grid's own robot pose: over free cells only the far floor is cut off (the laser
    never saw the ring round the robot: unknown), through unknown cells the path gets there and
    touches no obstacle or drop. Corrupt messages before the grid are dropped, each with its line."""
    good = nav_grid_t.decode(grids["ok"])
    too_big = nav_grid_t.decode(grids["ok"])
    too_big.width = too_big.height = 100_000
    bomb = nav_grid_t.decode(grids["ok"])                 # inflates to twice width * height
    bomb.classes = zlib.compress(bytes(2 * good.width * good.height))
    bomb.n_class_bytes = len(bomb.classes)
    cut = nav_grid_t.decode(grids["ok"])                  # the zlib stream cut short
    cut.classes = cut.classes[: len(cut.classes) // 2]
    cut.n_class_bytes = len(cut.classes)
    corrupt = [b"\x00not a grid at all", too_big.encode(), bomb.encode(), cut.encode()]
    g = decoded(grids["ok"])
    assert g.robot_xy == ROBOT
    floor = floor_region(g)
    assert g.cell_of(*ROBOT) not in floor
    passable = (g.classes == nav_io.FREE) | (g.classes == nav_io.UNKNOWN)
    dist = distances(passable, g.cell_of(*ROBOT))
    goal_cell = max(floor, key=lambda c: dist.get(c, -1.0))    # the floor's farthest cell from the robot
    goal = centre(g, goal_cell)

    code, out = run_example(bus, kind, grids["ok"], "--goal", *goal, corrupt=corrupt)
    print(f"\n{kind}: " + "\n".join(out.splitlines()[:6]))
    assert code == 1, out
    assert out.count("error: NAV_GRID message dropped") >= len(corrupt)
    check_summary(out, g, "OK")
    assert re.search(r"^no path: the goal \(.*\) is unreachable from the start \(2\.000, 3\.000\) over free cells$",
                     out, re.M), out

    code, out = run_example(bus, kind, grids["ok"], "--goal", *goal, "--through-unknown")
    assert code == 0, out
    check_summary(out, g, "OK")
    check_path(out, g, ROBOT, goal, passable, dist[goal_cell])
    assert dist[goal_cell] > 40


@pytest.mark.parametrize("kind", EXAMPLES)
def test_no_path_to_an_obstacle(bus, grids, kind):
    g = decoded(grids["ok"])
    iy, ix = np.argwhere(g.classes == nav_io.OBSTACLE)[0]
    wall = centre(g, (ix, iy))
    code, out = run_example(bus, kind, grids["ok"], "--goal", *wall, "--through-unknown")
    assert code == 1, out
    check_summary(out, g, "OK")
    assert re.search(r"^no path: the goal \(.*\) is not free but obstacle$", out, re.M), out
    assert not PATH.search(out)


@pytest.mark.parametrize("kind", EXAMPLES)
def test_an_error_grid_is_refused_with_its_reason(bus, grids, kind):
    msg = nav_grid_t.decode(grids["off_map"])
    code, out = run_example(bus, kind, grids["off_map"], "--goal", *ROBOT)
    assert code == 3, out
    assert f"refused NAV_GRID: status OFF_MAP: {msg.status_detail}" in out, out
    assert "outside the map" in msg.status_detail
    assert not SUMMARY.search(out) and not PATH.search(out)
