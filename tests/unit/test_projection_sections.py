"""Sections of the MLS map (tiltmap section): a horizontal cut, a vertical cut along a segment, and
a plane's blocks projected onto it, on the MLS map of a simulated office sweep, against the scene."""
from __future__ import annotations

import numpy as np
import pytest

from tiltmap import paths
from tiltmap.evaluation import truth_grid as tg
from tiltmap.commands.section import EMPTY, OCCUPIED, UNKNOWN, horizontal_section, plane_elevation, vertical_section
from tiltmap.scene import Scene
from tiltmap_lcm import plane_t

GEOM = tg.GridGeometry(-1.0, -1.0, 0.05, 200, 160)


@pytest.fixture(scope="module")
def office():
    scene = Scene.load(paths.SCENES / "office.json")
    _, obs, body = tg.sweep_map(scene, GEOM)
    return scene, obs, body


def test_horizontal_cut_at_leg_height(office):
    scene, obs, body = office
    cut = horizontal_section(body, 0.3)
    for name in ("table_leg0", "table_leg1"):
        cells = tg.box_cells(scene, name, GEOM) & (obs.hits > 0)
        assert (cut[cells] == OCCUPIED).mean() >= 0.9, name
    box = tg.box_cells(scene, "box", GEOM) & (obs.hits > 0)  # seen as its top at 0.4 m
    assert (horizontal_section(body, 0.39)[box] == OCCUPIED).mean() >= 0.9
    assert (cut[tg.box_cells(scene, "shelf_side_b", GEOM)] == OCCUPIED).sum() >= 3  # its face towards the robot
    # The floor at 0.3 m over the open room is seen empty, never occupied.
    gx, gy = GEOM.centres()
    open_floor = (gx > 5.6) & (gx < 7.0) & (gy > 2.5) & (gy < 3.4)
    assert (cut[open_floor] == OCCUPIED).sum() == 0 and (cut[open_floor] == EMPTY).any()
    top = horizontal_section(body, 0.75)
    table = tg.box_cells(scene, "table_top", GEOM) & (obs.hits > 0)
    assert (top[table] == OCCUPIED).mean() >= 0.3  # scan lines of the top (every 2-4 cells)
    assert (top[open_floor] == OCCUPIED).sum() == 0


def test_vertical_cut_through_table_and_pit(office):
    scene, _, body = office
    cut = vertical_section(body, (3.0, 4.0), (6.0, 4.0), -1.0, 2.0)  # 60 columns, 60 rows, top first
    assert cut.shape == (60, 60)
    row = lambda z: int((2.0 - z) / 0.05)  # noqa: E731
    col = lambda x: int((x - 3.0) / 0.05)  # noqa: E731
    assert (cut[row(0.75) - 1:row(0.75) + 2, col(4.3):col(5.0)] == OCCUPIED).any(axis=0).mean() >= 0.2  # scan lines
    assert (cut[row(0.4), col(3.2):col(6.0)] != OCCUPIED).all()  # under the top, between the legs: nothing
    assert (cut[row(0.0):row(0.0) + 2, col(3.2):col(4.0)] == OCCUPIED).any()  # the floor
    assert (cut[row(-0.6)] == UNKNOWN).all()  # below the floor nothing was seen here
    pit = vertical_section(body, (5.2, 1.5), (6.8, 1.5), -1.0, 1.0)
    below_floor = pit[int((1.0 - -0.05) / 0.05):int((1.0 - -0.45) / 0.05)]
    assert (below_floor == EMPTY).any()  # the beams went down into the pit


def test_wall_elevation(office):
    scene, _, body = office
    # A plane as planes would report the north wall: its inlier blocks, axes along x and z.
    y = np.asarray(body.y[:body.nblocks])
    kind = np.asarray(body.kind[:body.nblocks])
    inliers = np.flatnonzero((y > 5.97) & (kind == 1))
    assert len(inliers) > 50
    p = plane_t()
    p.id, p.point, p.normal = 7, [4.0, 6.0, 1.3], [0.0, -1.0, 0.0]
    p.axis_u, p.axis_v = [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]
    p.min_u, p.max_u, p.min_v, p.max_v = -4.0, 4.0, -1.3, 1.3
    p.ninliers, p.inlier_block = len(inliers), [int(k) for k in inliers]
    p.rms_m, p.label = 0.01, plane_t.WALL
    r, _ = plane_elevation(body, p)
    assert r.shape == (53, 161)
    # The wall is seen from x ~3 to ~7 up to about 2.4 m (the sweep's top): mostly covered there.
    u = lambda x: int((x - 4.0 + 4.0) / 0.05)  # noqa: E731
    v = lambda z: int((1.3 - (z - 1.3)) / 0.05)  # noqa: E731
    assert (r[v(1.5):v(0.2), u(4.0):u(6.0)] == OCCUPIED).mean() >= 0.8
    assert (r[:, :u(0.2)] == OCCUPIED).sum() == 0  # the west end is behind the robot: not seen


def test_section_command_writes_png_and_raster(tmp_path, office):
    import subprocess

    from tiltmap.snapshot import encode_snapshot
    from tiltmap_lcm import mls_snapshot_t
    import lcm
    _, _, body = office
    env = mls_snapshot_t()
    env.utime, env.seq, env.request_id, env.sweep_id, env.points_inserted = 1, 1, 0, 0, 0
    log = lcm.EventLog(str(tmp_path / "map.lcmlog"), "w", overwrite=True)
    log.write_event(1, "MLS_SNAPSHOT", encode_snapshot(body, env).encode())
    log.close()
    r = subprocess.run([str(paths.REPO / "tiltmap"), "section", "horizontal", "--z", "0.3", "--from-log",
                        str(tmp_path / "map.lcmlog"), "--out", str(tmp_path / "s")], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    raster = np.load(tmp_path / "s" / "section_h_0.30.npy")
    assert raster.shape == (160, 200) and (raster == OCCUPIED).sum() > 100
    assert (tmp_path / "s" / "section_h_0.30.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
