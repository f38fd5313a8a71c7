"""The grid from the real map server: tiltmap-mls-map builds the MLS map of a simulated office
sweep (exact points, as devsim's direct mode sends them), projection2d projects its snapshot, and
the grid is judged against the scene's truth where the map says the beams went (confusion matrix
printed).  The robot's pose is the run's configured one (robot_pos_x/y), no ROBOT_POSE."""
from __future__ import annotations

import time

import numpy as np

from tiltmap import nav_io, paths
from tiltmap.evaluation import truth_grid as tg
from tiltmap.scene import Scene, synthetic_sweep
from tiltmap.snapshot import decode_snapshot
from tiltmap_lcm import heartbeat_t, mls_request_t, mls_snapshot_t, nav_grid_t, point_cloud_t


def clouds(scene):
    for k, s in enumerate(synthetic_sweep(scene)):
        m = point_cloud_t()
        m.utime, m.scan_seq, m.sweep_id, m.scan_start_utime = 1_000_000 + k * 100_000, k, 0, 1_000_000 + k * 100_000
        m.ground_truth, m.source = True, "test"
        pts = np.asarray(s["points"], dtype=np.float32)
        m.npoints = len(pts)
        m.xyz = pts.tolist()
        m.variance = np.asarray(s["variance"], dtype=np.float32).tolist()
        m.dt_s = [0.0] * len(pts)
        origins = np.asarray(s["origins"], dtype=np.float32)
        m.norigins = len(origins)
        m.origins = origins.tolist()
        m.origin_index = list(range(len(pts)))
        yield m


def test_office_grid_from_the_map_server(bus, tmp_path):
    scene = Scene.load(paths.SCENES / "office.json")
    listener = bus.listen({"MLS_SNAPSHOT": mls_snapshot_t, "NAV_GRID": nav_grid_t, "HEARTBEAT": heartbeat_t})
    bus.spawn([paths.binary("tiltmap-mls-map"), "--config", paths.REPO / "services/mls_map/mls_map.toml",
               "--set", f'checkpoint_dir="{tmp_path / "ckpt"}"', "--set", "restore=false",
               "--set", "snapshot_period_s=0", "--set", "checkpoint_period_s=0"], "mls_map")
    bus.spawn([paths.binary("tiltmap-projection2d"), "--config",
               paths.REPO / "services/projection2d/projection2d.toml",  # the run's configured pose (mm)
               "--set", f"robot_pos_x={scene.robot[0] * 1000:g}", "--set", f"robot_pos_y={scene.robot[1] * 1000:g}"],
              "projection2d")
    for name in ("mls_map", "projection2d"):
        listener.wait_for("HEARTBEAT", lambda m, n=name: m.name == n, timeout=15)
    for m in clouds(scene):
        bus.publish("POINTS", m)
        time.sleep(0.01)
    time.sleep(2.0)  # the map server inserts the last scans
    req = mls_request_t()
    req.utime, req.request_id, req.sender, req.kind, req.has_region = 1, 77, "test", mls_request_t.SNAPSHOT, False
    bus.publish("MLS_REQUEST", req)
    snap = listener.wait_for("MLS_SNAPSHOT", lambda m: m.request_id == 77, timeout=20)
    msg = listener.wait_for("NAV_GRID", lambda m: m.snapshot_seq == snap.seq, timeout=20)
    body = decode_snapshot(snap)
    grid = nav_io.decode_nav_grid(msg)
    geom, obs = tg.geometry_of(body), tg.observation_of(body)
    assert grid.classes.shape == (geom.height, geom.width)
    assert abs(grid.x_min - geom.x_min) < 1e-4 and abs(grid.y_min - geom.y_min) < 1e-4
    truth = tg.truth_classes(scene, geom, obs, 0.5, 0.10)
    judged = tg.judged(truth, grid.classes, tg.boundary_obstacles(scene, geom, 0.5, 0.10))
    m = tg.confusion(judged, grid.classes)
    print(f"\noffice from tiltmap-mls-map ({body.nblocks} blocks, {geom.width} x {geom.height} cells):\n"
          f"{tg.format_confusion(m)}")
    assert np.trace(m) / m.sum() >= 0.97
    pit = tg.box_cells(scene, "pit_bottom", geom) & (judged == nav_io.NEGATIVE)
    assert pit.sum() >= 100 and (grid.classes[pit] == nav_io.FREE).sum() == 0
    assert len(msg.encode()) <= 16 * 1024

