"""services/nav on the bus: MRPT's PlannerSimple2D on the published NAV_GRID passes under the office
table with a 0.5 m robot and around it with 1.0 m, never through the pit; MRPT's reactive navigator
drives the simulated robot to the goal with no pose in an obstacle or a drop of the scene's truth;
a second MRPT program loads nav_grid.gridmap from disk and reads the same cells."""
from __future__ import annotations

import math
import subprocess

import numpy as np
import pytest

from tiltmap import nav_io, paths
from tiltmap.evaluation import truth_grid as tg
from tiltmap.scene import Scene
from tiltmap.snapshot import encode_snapshot
from tiltmap_lcm import heartbeat_t, mls_snapshot_t, nav_grid_t, nav_path_t, pose2d_t, projection_params_t

GEOM = tg.GridGeometry(-1.0, -1.0, 0.05, 200, 160)
# From the robot's pose in the scene to the far side of the office, diagonally across the table.
ROBOT, FAR_SIDE = (2.0, 3.0), (6.3, 4.7)
WEST_OF_PIT, EAST_OF_PIT = (5.0, 1.5), (7.2, 1.5)
RADIUS = 0.2


@pytest.fixture(scope="module")
def office():
    """The office seen by four sweeps (pans 0, 90, 180, 270), so the room is in view."""
    scene = Scene.load(paths.SCENES / "office.json")
    _, obs, body = tg.sweep_map(scene, GEOM, pans_deg=(0.0, 90.0, 180.0, 270.0))
    return scene, obs, body


def pose(x, y, theta=0.0):
    p = pose2d_t()
    p.utime, p.x, p.y, p.theta = 1, x, y, theta
    return p


def start(bus, body, robot_xy=None):
    """projection2d and nav on the bus, the robot's pose (when given) and then the snapshot sent:
    (listener, nav's process, the first NAV_GRID)."""
    listener = bus.listen({"NAV_GRID": nav_grid_t, "NAV_PATH": nav_path_t, "NAV_SIM_POSE": pose2d_t,
                           "NAV_CMD_VEL": pose2d_t, "HEARTBEAT": heartbeat_t})
    bus.spawn([paths.binary("tiltmap-projection2d"), "--config",
               paths.REPO / "services/projection2d/projection2d.toml"], "projection2d")
    nav = bus.spawn([paths.binary("tiltmap-nav"), "--config", paths.REPO / "services/nav/nav.toml",
                     "--set", "nav.realtime_factor=0", "--set", f"nav.robot_radius={RADIUS * 1000:g}"], "nav")
    for name in ("projection2d", "nav"):
        listener.wait_for("HEARTBEAT", lambda m, n=name: m.name == n, timeout=15)
    if robot_xy is not None:
        bus.publish("ROBOT_POSE", pose(*robot_xy))
        listener.wait_for("HEARTBEAT", lambda m: m.name == "projection2d" and counter(m, "poses_in") >= 1,
                          timeout=5)
    env = mls_snapshot_t()
    env.utime, env.seq, env.request_id, env.sweep_id, env.points_inserted = 5_000_000, 1, 0, 0, 0
    bus.publish("MLS_SNAPSHOT", encode_snapshot(body, env))
    grid = listener.wait_for("NAV_GRID", timeout=10)
    return listener, nav, grid


def plan(bus, listener, start_xy, goal_xy, n_before):
    bus.publish("ROBOT_POSE", pose(*start_xy))
    # The pose is taken when idle; a short wait lets it arrive before the goal.
    listener.wait_for("HEARTBEAT", lambda m: m.name == "nav" and
                      dict(zip(m.counter_names, m.counter_values)).get("poses_in", 0) >= 1, timeout=5)
    bus.publish("NAV_GOAL", pose(*goal_xy))
    listener.wait_for("NAV_PATH", timeout=10, count=n_before + 1)
    return listener.messages["NAV_PATH"][n_before]


def in_box(scene, name, x, y, margin=0.0):
    b = next(b for b in scene.boxes if b.name == name)
    return abs(x - b.center[0]) <= b.half[0] + margin and abs(y - b.center[1]) <= b.half[1] + margin


def drive(listener, goal_xy, timeout=60.0):
    """The simulated poses until the robot stops within the tolerance of the goal."""
    listener.wait_for("NAV_SIM_POSE", lambda m: math.hypot(m.x - goal_xy[0], m.y - goal_xy[1]) < 0.2
                      and abs(m.vx) + abs(m.vy) < 0.05, timeout=timeout)
    return list(listener.messages["NAV_SIM_POSE"])


def test_planner_and_reactive_navigator_on_the_grid(bus, office, tmp_path):
    scene, obs, body = office
    listener, nav, grid_msg = start(bus, body)

    # 0.5 m robot: the path goes under the table, between its legs.
    low = plan(bus, listener, ROBOT, FAR_SIDE, 0)
    assert low.found and low.npoints >= 2
    assert any(in_box(scene, "table_top", x, y) for x, y in zip(low.x, low.y))
    assert low.length_m < 1.05 * math.dist(ROBOT, FAR_SIDE) + 0.1  # nearly the straight line
    poses = drive(listener, FAR_SIDE)
    phys, _ = tg.physical_classes(scene, GEOM, 0.5, 0.10)
    assert len(poses) > 20
    bad = [(p.x, p.y) for p in poses if phys[int((p.y - GEOM.y_min) / 0.05), int((p.x - GEOM.x_min) / 0.05)]
           in (nav_io.OBSTACLE, nav_io.NEGATIVE)]
    assert not bad, f"simulated robot inside an obstacle or a drop at {bad[:5]}"
    assert (low.start_x, low.start_y) == pytest.approx(ROBOT, abs=0.01)
    # (The reactive layer picks its own way between the waypoints: under the table or round a leg.)
    cmds = listener.messages["NAV_CMD_VEL"]
    assert max(math.hypot(c.vx, c.vy) for c in cmds) > 0.2

    # The same robot across the pit's row: around the pit, never through it.
    n = len(listener.messages["NAV_PATH"])
    pit = plan(bus, listener, WEST_OF_PIT, EAST_OF_PIT, n)
    assert pit.found
    assert not any(in_box(scene, "pit_bottom", x, y) for x, y in zip(pit.x, pit.y))
    assert pit.length_m > 2.3  # longer than the straight 2.2 m across it
    listener.messages["NAV_SIM_POSE"].clear()
    poses = drive(listener, EAST_OF_PIT)
    assert not any(in_box(scene, "pit_bottom", p.x, p.y) for p in poses)

    # 1.0 m robot, re-projected at run time: the table is an obstacle, the path goes round it.
    p = projection_params_t()
    p.utime, p.robot_size_m, p.step_height_m = 2, 1.0, math.nan
    bus.publish("PROJECTION_PARAMS", p)
    listener.wait_for("NAV_GRID", lambda m: abs(m.robot_size_m - 1.0) < 1e-6, timeout=10)
    listener.wait_for("HEARTBEAT", lambda m: m.name == "nav" and
                      dict(zip(m.counter_names, m.counter_values)).get("grids_in", 0) >= 2, timeout=5)
    n = len(listener.messages["NAV_PATH"])
    high = plan(bus, listener, ROBOT, FAR_SIDE, n)
    assert high.found
    assert not any(in_box(scene, "table_top", x, y) for x, y in zip(high.x, high.y))
    assert high.length_m > low.length_m  # round the table: longer than under it
    listener.messages["NAV_SIM_POSE"].clear()
    poses = drive(listener, FAR_SIDE)
    phys_tall, _ = tg.physical_classes(scene, GEOM, 1.0, 0.10)
    assert not any(phys_tall[int((q.y - GEOM.y_min) / 0.05), int((q.x - GEOM.x_min) / 0.05)]
                   in (nav_io.OBSTACLE, nav_io.NEGATIVE) for q in poses)
    assert nav.poll() is None

    # A second MRPT program reads nav_grid.gridmap from disk: the same cells.
    grid = nav_io.decode_nav_grid(grid_msg)
    nav_io.write_nav_files(grid, tmp_path)
    cells = tmp_path / "cells.bin"
    out = subprocess.run([paths.binary("tiltmap-nav-offline"), tmp_path / "nav_grid.gridmap", "--cells", cells],
                         capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    w, h, x0, y0, res = out.stdout.split()[1:6]
    assert (int(w), int(h)) == (200, 160)
    assert (float(x0), float(y0), float(res)) == pytest.approx((GEOM.x_min, GEOM.y_min, 0.05), abs=1e-5)
    read = np.frombuffer(cells.read_bytes(), dtype=np.uint8).reshape(160, 200)
    expected = np.array([255, 255, 0, 0], dtype=np.uint8)[grid.classes]
    expected[grid.classes == nav_io.UNKNOWN] = 128
    assert np.abs(read.astype(int) - expected.astype(int)).max() <= 1
    # ... and the map-server files carry the same classes.
    back = nav_io.read_nav_files(tmp_path)
    assert np.array_equal(back["classes"], grid.classes)
    assert back["origin"][:2] == pytest.approx([GEOM.x_min, GEOM.y_min])


# ---------------------------------------------------------------- a ramp, a pit, a desk: lab_ramp.json
LAB_GEOM = tg.GridGeometry(-0.5, -0.5, 0.05, 170, 140)
ON_PLATFORM = (6.0, 4.4)   # the platform (0.21 m up), reached by the ramp at y 4.0 .. 5.2
IN_PIT, ON_DESK = (3.7, 1.0), (2.8, 5.5)   # the pit; the floor desk's top (0.75 m)


@pytest.fixture(scope="module")
def lab():
    scene = Scene.load(paths.SCENES / "lab_ramp.json")
    _, obs, body = tg.sweep_map(scene, LAB_GEOM, pans_deg=(0.0, 90.0, 180.0, 270.0))
    return scene, obs, body


def counter(m, name):
    return dict(zip(m.counter_names, m.counter_values)).get(name, 0)


def test_plans_up_the_ramp_and_refuses_a_pit_or_a_desk(bus, lab):
    """MRPT's planner on the grid as it is goes up the ramp to a goal on the platform (the
    platform's other edges are drops or obstacles) and the reactive navigator drives there; a goal
    in the pit, or on the desk's top for a 1.0 m robot, is refused with the reason; so is any goal
    once the grid says the robot stands where no ground can be."""
    scene, obs, body = lab
    listener, nav, grid_msg = start(bus, body, robot_xy=scene.robot[:2])
    grid = nav_io.decode_nav_grid(grid_msg)
    assert grid.status == nav_io.STATUS_OK
    listener.wait_for("HEARTBEAT", lambda m: m.name == "nav" and counter(m, "grids_in") >= 1, timeout=5)

    up = plan(bus, listener, scene.robot[:2], ON_PLATFORM, 0)
    assert up.found, "no path up the ramp"
    ramp = next(b for b in scene.boxes if b.name == "ramp")
    on_ramp = [(x, y) for x, y in zip(up.x, up.y) if 3.9 < x < 5.3 and abs(y - ramp.center[1]) < 0.6]
    assert on_ramp, list(zip(up.x, up.y))
    poses = drive(listener, ON_PLATFORM, timeout=90)
    assert math.hypot(poses[-1].x - ON_PLATFORM[0], poses[-1].y - ON_PLATFORM[1]) < 0.2

    def refused(goal, word):
        n = len(listener.messages["NAV_PATH"])
        beats = len([m for m in listener.messages["HEARTBEAT"] if m.name == "nav"])
        bus.publish("NAV_GOAL", pose(*goal))
        path = listener.wait_for("NAV_PATH", timeout=10, count=n + 1)
        path = listener.messages["NAV_PATH"][n]
        assert not path.found
        try:
            beat = listener.wait_for("HEARTBEAT", lambda m: m.name == "nav" and "goal refused" in m.detail
                                     and word in m.detail, timeout=10)
        except TimeoutError:
            raise AssertionError(f"nav did not refuse {goal}: {bus.log_of(nav)[-2000:]}")
        assert counter(beat, "goals_refused") >= 1
        return beat.detail, beats

    detail, _ = refused(IN_PIT, "drop")
    print("\n" + detail)
    # A 1.0 m robot: the desk's top is an obstacle (a 0.5 m robot would pass under it).
    p = projection_params_t()
    p.utime, p.robot_size_m, p.step_height_m = 2, 1.0, math.nan
    bus.publish("PROJECTION_PARAMS", p)
    listener.wait_for("NAV_GRID", lambda m: abs(m.robot_size_m - 1.0) < 1e-6, timeout=10)
    listener.wait_for("HEARTBEAT", lambda m: m.name == "nav" and counter(m, "grids_in") >= 2, timeout=5)
    detail, _ = refused(ON_DESK, "obstacle")
    print(detail)
    # A grid for a robot where no ground can be: nav plans on nothing, and says why.
    bad = nav_grid_t.decode(grid_msg.encode())
    bad.status, bad.status_detail = nav_grid_t.STATUS_NO_GROUND, "the robot's own cell holds an obstacle"
    bus.publish("NAV_GRID", bad)
    listener.wait_for("HEARTBEAT", lambda m: m.name == "nav" and counter(m, "grids_unusable") >= 1, timeout=5)
    detail, _ = refused(ON_PLATFORM, "no usable grid")
    print(detail)
    assert nav.poll() is None
