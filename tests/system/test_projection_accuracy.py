"""projection2d on the bus against the scene's truth (docs/design.md §6.2): the office's table, pit, box,
shelf and walls, the corridor's stairs, ≥ 97 % agreement with the class computed from the truth
(confusion matrix printed), the robot size changed at run time, hostile input counted.  The robot's
pose is the scene's (ROBOT_POSE, as devsim publishes it): the ground is grown from there.  Two
truths are printed: the single-level one of truth_grid.truth_classes (agreement over every cell,
unknown ones included, as before) and the reachable one (tiltmap.evaluation.truth_grid.reachable_truth: over
the cells whose truth is known, away from class boundaries), which must agree on ≥ 97 % too."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tiltmap import nav_io, paths
from tiltmap.evaluation import truth_grid as tg
from tiltmap.scene import Scene
from tiltmap.snapshot import encode_snapshot
from tiltmap_lcm import heartbeat_t, mls_snapshot_t, nav_grid_t, pose2d_t, projection_params_t

STEP = 0.10
OFFICE_GEOM = tg.GridGeometry(-1.0, -1.0, 0.05, 200, 160)
CORRIDOR_GEOM = tg.GridGeometry(-1.0, -1.0, 0.05, 240, 100)


@pytest.fixture(scope="module")
def office():
    scene = Scene.load(paths.SCENES / "office.json")
    _, obs, body = tg.sweep_map(scene, OFFICE_GEOM)
    return scene, obs, body


@pytest.fixture(scope="module")
def corridor():
    scene = Scene.load(paths.SCENES / "corridor.json")
    _, obs, body = tg.sweep_map(scene, CORRIDOR_GEOM)
    return scene, obs, body


def snapshot_of(body, seq: int = 1) -> mls_snapshot_t:
    env = mls_snapshot_t()
    env.utime, env.seq, env.request_id, env.sweep_id, env.points_inserted = 1_000_000 * seq, seq, 0, 0, 0
    return encode_snapshot(body, env)


def robot_pose(scene) -> pose2d_t:
    p = pose2d_t()
    p.utime, (p.x, p.y, p.theta) = 1, scene.robot
    p.vx = p.vy = p.omega = 0.0
    return p


def start_projection(bus, *extra, scene=None):
    """projection2d on the bus; with `scene`, the scene's robot pose sent on ROBOT_POSE first."""
    listener = bus.listen({"NAV_GRID": nav_grid_t, "HEARTBEAT": heartbeat_t})
    proc = bus.spawn([paths.binary("tiltmap-projection2d"), "--config",
                      paths.REPO / "services/projection2d/projection2d.toml", *extra], "projection2d")
    listener.wait_for("HEARTBEAT", lambda m: m.name == "projection2d", timeout=10)
    if scene is not None:
        bus.publish("ROBOT_POSE", robot_pose(scene))
        listener.wait_for("HEARTBEAT", lambda m: m.name == "projection2d" and
                          dict(zip(m.counter_names, m.counter_values)).get("poses_in", 0) >= 1, timeout=10)
    return proc, listener


def scored(scene, geom, obs, grid: nav_io.NavGrid, robot: float, label: str):
    truth = tg.truth_classes(scene, geom, obs, robot, STEP)
    judged = tg.judged(truth, grid.classes, tg.boundary_obstacles(scene, geom, robot, STEP))
    m = tg.confusion(judged, grid.classes)
    print(f"\n{label}, robot_size {robot} m, single-level truth:\n{tg.format_confusion(m)}")
    reach = tg.reachable_truth(scene, geom, obs, robot, STEP, noise_scale=0.0).judge(grid.classes)
    print(f"{label}, robot_size {robot} m, reachable truth (known cells):\n{reach.table()}")
    assert reach.agreement >= 0.97
    return judged, np.trace(m) / m.sum()


def test_office_grid_against_truth(bus, office):
    scene, obs, body = office
    proc, listener = start_projection(bus, "--set", "robot_size=500", scene=scene)
    bus.publish("MLS_SNAPSHOT", snapshot_of(body))
    msg = listener.wait_for("NAV_GRID", timeout=10)
    assert len(msg.encode()) <= 16 * 1024  # one datagram
    grid = nav_io.decode_nav_grid(msg)
    assert grid.status == nav_io.STATUS_OK and grid.robot_xy == pytest.approx(scene.robot[:2])
    assert grid.ground_z == pytest.approx(0.0, abs=0.01)
    # The robot's own cell is ground: it stands there though no beam sees under it.
    ix, iy = grid.cell_of(*scene.robot[:2])
    assert grid.classes[iy, ix] == nav_io.FREE
    assert (grid.classes.shape, grid.resolution) == ((160, 200), pytest.approx(0.05))
    assert grid.counts == list(msg.counts)
    truth, agree = scored(scene, OFFICE_GEOM, obs, grid, 0.5, "office")
    assert agree >= 0.97

    # The pit: every cell the beams saw into is a negative obstacle, none is free.
    pit = tg.box_cells(scene, "pit_bottom", OFFICE_GEOM) & (truth == nav_io.NEGATIVE)
    assert pit.sum() >= 150  # a 1 x 1 m pit, mostly in view
    assert (grid.classes[pit] == nav_io.FREE).sum() == 0
    assert (grid.classes[pit] == nav_io.NEGATIVE).mean() >= 0.97

    # Legs, box, shelf sides and the walls the sweep reached: obstacles.
    for name in ("table_leg0", "table_leg1", "table_leg2", "table_leg3", "box", "shelf_side_a", "shelf_side_b"):
        cells = tg.box_cells(scene, name, OFFICE_GEOM) & (truth == nav_io.OBSTACLE)
        assert cells.any(), name
        assert (grid.classes[cells] == nav_io.OBSTACLE).mean() >= 0.9, name
    for name, least in (("wall_north", 60),):  # the south one is mostly behind the shelf and the box
        wall = tg.box_cells(scene, name, OFFICE_GEOM) & (truth == nav_io.OBSTACLE)
        assert wall.sum() >= least and (grid.classes[wall] == nav_io.OBSTACLE).mean() >= 0.97, name

    # A 0.5 m robot passes under the 0.75 m table top: the floor between the legs is free.
    under = tg.box_cells(scene, "table_top", OFFICE_GEOM) & (truth == nav_io.FREE)
    assert under.sum() >= 200 and (grid.classes[under] == nav_io.FREE).mean() >= 0.95

    # Behind the box (seen from the robot) no beam reached the floor: unknown, never free.
    gx, gy = OFFICE_GEOM.centres()
    shadow = (gx > 4.65) & (gx < 5.3) & (np.abs((gy - 3.0) - (gx - 2.0) * (1.4 - 3.0) / (4.4 - 2.0)) < 0.08)
    assert shadow.sum() >= 10
    assert (grid.classes[shadow] == nav_io.UNKNOWN).mean() >= 0.9
    assert (grid.classes[shadow] == nav_io.FREE).sum() == 0

    # A 1.0 m robot, at run time, without re-mapping: the whole table is an obstacle.
    p = projection_params_t()
    p.utime, p.robot_size_m, p.step_height_m = 1, 1.0, math.nan
    bus.publish("PROJECTION_PARAMS", p)
    tall_msg = listener.wait_for("NAV_GRID", lambda m: abs(m.robot_size_m - 1.0) < 1e-6, timeout=10)
    tall = nav_io.decode_nav_grid(tall_msg)
    assert tall_msg.snapshot_seq == msg.snapshot_seq
    truth_tall, agree_tall = scored(scene, OFFICE_GEOM, obs, tall, 1.0, "office")
    assert agree_tall >= 0.97
    top = tg.box_cells(scene, "table_top", OFFICE_GEOM) & (truth_tall == nav_io.OBSTACLE)
    assert top.sum() >= 300 and (tall.classes[top] == nav_io.OBSTACLE).mean() >= 0.95
    assert proc.poll() is None


def test_corridor_stairs_are_negative(bus, corridor):
    scene, obs, body = corridor
    _, listener = start_projection(bus, scene=scene)
    bus.publish("MLS_SNAPSHOT", snapshot_of(body))
    grid = nav_io.decode_nav_grid(listener.wait_for("NAV_GRID", timeout=10))
    truth, agree = scored(scene, CORRIDOR_GEOM, obs, grid, 0.5, "corridor")
    assert agree >= 0.97
    for name in ("stairs_tread0", "stairs_tread1", "stairs_tread2", "stairs_tread3", "stair_landing"):
        seen = tg.box_cells(scene, name, CORRIDOR_GEOM) & (truth == nav_io.NEGATIVE)
        assert seen.sum() >= 20, name
        assert (grid.classes[seen] == nav_io.FREE).sum() == 0, name
        assert (grid.classes[seen] == nav_io.NEGATIVE).mean() >= 0.97, name
    bench = tg.box_cells(scene, "bench", CORRIDOR_GEOM) & (truth == nav_io.OBSTACLE)
    assert bench.sum() >= 20
    assert (grid.classes[bench] == nav_io.OBSTACLE).mean() >= 0.9
    # The shelf at 1.5 m is above any robot here: the floor under it is free.
    under_shelf = tg.box_cells(scene, "shelf", CORRIDOR_GEOM) & (truth == nav_io.FREE)
    assert under_shelf.sum() >= 10 and (grid.classes[under_shelf] == nav_io.FREE).mean() >= 0.9


def test_hostile_input_is_counted_not_fatal(bus, corridor):
    _, _, body = corridor
    proc, listener = start_projection(bus)
    bad = mls_snapshot_t()
    bad.utime, bad.seq, bad.encoding, bad.payload, bad.nbytes = 1, 1, 1, b"not zlib at all", 15
    bus.publish("MLS_SNAPSHOT", bad)
    bus.publish("MLS_SNAPSHOT", b"\x00\x01garbage that is no LCM message")
    import copy
    lying_body = copy.copy(body)  # a body whose observed band disagrees with its region
    lying_body.ncells, lying_body.observed_z_min, lying_body.observed_z_max = 3, [0.0] * 3, [0.0] * 3
    bus.publish("MLS_SNAPSHOT", snapshot_of(lying_body, seq=2))
    p = projection_params_t()
    p.utime, p.robot_size_m, p.step_height_m = 1, 0.05, 0.10  # smaller than the step: refused
    bus.publish("PROJECTION_PARAMS", p)
    bus.publish("MLS_SNAPSHOT", snapshot_of(body, seq=3))
    grid = listener.wait_for("NAV_GRID", timeout=10)
    assert grid.snapshot_seq == 3 and abs(grid.robot_size_m - 0.5) < 1e-6

    def counter(m, name):
        return dict(zip(m.counter_names, m.counter_values)).get(name, 0)

    try:
        beat = listener.wait_for("HEARTBEAT", lambda m: m.name == "projection2d"
                                 and counter(m, "rejected_snapshot") >= 2 and counter(m, "rejected_params") >= 1,
                                 timeout=5)
    except TimeoutError:
        last = [m for m in listener.messages["HEARTBEAT"] if m.name == "projection2d"][-1]
        raise AssertionError(f"counters: {dict(zip(last.counter_names, last.counter_values))}")
    assert counter(beat, "grids_out") >= 1
    assert proc.poll() is None
