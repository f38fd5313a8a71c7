"""A 2D projection written with the stage kit (docs/stages.md): each MLS_SNAPSHOT becomes a NAV_GRID
by the single-level rule (docs/design.md §6.2 before the ground was grown from the robot's pose):
support = the highest patch at or below floor_z + step_height; obstacle = a block reaching into
the band (support + step_height, support + robot_size); negative = support (or, without one, a
beam) more than a step below the floor; free = a support; unknown otherwise.

    tiltmap run --scene scenes/office.json --out out/floorgrid \\
        --set 'projection2d.command=${python} tools/examples/projection_floor.py --set robot_size=${robot_size_mm}'

It fills the classes, the heights and the counts, and leaves MRPT's serialized grid out
(n_mrpt_bytes = 0): services/nav and the nav_grid.gridmap file need it and will not have it.
Parameters keep projection2d's names and units (mm)."""
import zlib

import numpy as np

from tiltmap.stage import Stage
from tiltmap_lcm import mls_snapshot_t, nav_grid_t

stage = Stage("projection2d", __doc__, params={
    "robot_size": (500.0, "mm, robot height: the band floor + step_height .. floor + robot_size must be clear"),
    "step_height": (100.0, "mm, highest step the robot climbs"),
    "floor_z": (0.0, "mm, nominal floor height"),
})
stage.writes("NAV_GRID", nav_grid_t)
UNKNOWN, FREE, OBSTACLE, NEGATIVE = (nav_grid_t.UNKNOWN, nav_grid_t.FREE, nav_grid_t.OBSTACLE,
                                     nav_grid_t.NEGATIVE_OBSTACLE)


def classify(body, b, robot, step, floor):
    """Class raster (nj rows along y, ni columns along x) of a snapshot's region; b = its columns."""
    ni, nj = body.ni, body.nj
    cell = (b["j"] - body.min_j) * ni + (b["i"] - body.min_i)
    ok = (b["i"] >= body.min_i) & (b["i"] < body.min_i + ni) & (b["j"] >= body.min_j) & (b["j"] < body.min_j + nj)
    cell, top, bottom = cell[ok], b["z"][ok].astype(float), b["bottom"][ok].astype(float)
    stands = (bottom >= top - step) & (top <= floor + step)          # a patch, or a block no taller than a step
    support = np.full(ni * nj, -np.inf)
    np.maximum.at(support, cell[stands], top[stands])
    has = np.isfinite(support)
    ref = np.where(has & (support >= floor - step), support, floor)
    band = (top > ref[cell] + step) & (bottom < ref[cell] + robot)   # reaches into the robot's band
    blocked = np.zeros(ni * nj, dtype=bool)
    np.logical_or.at(blocked, cell[band], True)
    low = has & (support < floor - step)
    if "observed_z_min" in b:                                        # no support, beams went lower
        low |= ~has & (np.nan_to_num(b["observed_z_min"].reshape(-1), nan=np.inf) < floor - step)
    classes = np.full(ni * nj, UNKNOWN, dtype=np.int8)
    classes[has] = FREE
    classes[blocked] = OBSTACLE
    classes[low] = NEGATIVE
    return classes.reshape(nj, ni)


@stage.reads("MLS_SNAPSHOT", mls_snapshot_t, latest_only=True)
def on_snapshot(snap):
    p = stage.params
    robot, step, floor = p["robot_size"] / 1e3, p["step_height"] / 1e3, p["floor_z"] / 1e3
    body = snap.body
    classes = classify(body, snap.blocks, robot, step, floor)
    g = nav_grid_t()
    g.utime, g.snapshot_seq = snap.msg.utime, snap.msg.seq          # the snapshot's time, never the clock
    g.robot_size_m, g.step_height_m, g.resolution_m = robot, step, body.cell_size_m
    g.x_min_m = body.origin_x_m + body.min_i * body.cell_size_m
    g.y_min_m = body.origin_y_m + body.min_j * body.cell_size_m
    g.height, g.width = classes.shape
    g.encoding = mls_snapshot_t.ZLIB
    g.mrpt_gridmap, g.n_mrpt_bytes = b"", 0                          # no MRPT grid (see above)
    g.classes = zlib.compress(classes.tobytes())
    g.n_class_bytes = len(g.classes)
    g.counts = [int((classes == c).sum()) for c in range(4)]
    g.status = nav_grid_t.STATUS_NO_POSE                             # ground from the nominal floor, not a pose
    g.status_detail = "single-level rule from floor_z (tools/examples/projection_floor.py); no MRPT grid"
    g.robot_x_m = g.robot_y_m = float("nan")
    g.ground_z_m = floor
    g.max_slope_deg = 90.0                                           # no slope limit in this rule
    stage.publish("NAV_GRID", g)


if __name__ == "__main__":
    raise SystemExit(stage.main())
