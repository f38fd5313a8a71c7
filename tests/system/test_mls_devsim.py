"""The map from the simulator's direct mode (`tools/devsim --emit-points`: POINTS of a continuous
sweep of office.json, exact ranges, no devices) through the server on the bus: the accuracy
criteria of the map's accuracy tests on what the server publishes."""
from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from tiltmap import paths
from tiltmap.scene import Scene
from tiltmap.snapshot import decode_snapshot
from tiltmap_lcm import heartbeat_t, mls_request_t, mls_snapshot_t, point_cloud_t

from tiltmap.evaluation import mls_eval

BINARY = Path(os.environ.get("MLS_MAP_BINARY", paths.binary("tiltmap-mls-map")))


def test_devsim_direct_sweep_into_the_server(bus, tmp_path):
    scene = Scene.load(paths.SCENES / "office.json")
    listener = bus.listen({"MLS_SNAPSHOT": mls_snapshot_t, "HEARTBEAT": heartbeat_t, "POINTS": point_cloud_t})
    bus.spawn([BINARY, "--config", paths.REPO / "services/mls_map/mls_map.toml", "--set",
               f'checkpoint_dir="{tmp_path / "ck"}"', "--set", "snapshot_period_s=0",
               "--set", f"robot_pos_x={scene.robot[0] * 1000}", "--set", f"robot_pos_y={scene.robot[1] * 1000}"],
              "mls_map")
    listener.wait_for("HEARTBEAT", lambda m: m.name == "mls_map", timeout=15)
    sim = bus.spawn([paths.REPO / "tools" / "devsim", "--scene", paths.SCENES / "office.json", "--emit-points",
                     "--sweep-mode", "continuous", "--rate-hz", "40", "--start-delay", "0.5",
                     "--noise-scale", "0"], "devsim")
    sim.wait(120)
    assert sim.returncode == 0, bus.log_of(sim)
    clouds = listener.messages["POINTS"]
    assert len(clouds) >= 100
    total = sum(c.npoints for c in clouds)
    # everything published is in the map
    deadline = time.monotonic() + 20
    while True:
        hb = [m for m in listener.messages["HEARTBEAT"] if m.name == "mls_map"][-1]
        c = dict(zip(hb.counter_names, hb.counter_values))
        if c.get("points_in", 0) >= total or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    assert c["points_in"] == total and c["scans_dropped_overload"] == 0
    req = mls_request_t()
    req.request_id, req.sender, req.kind = 11, "test", mls_request_t.SNAPSHOT
    for _ in range(10):
        bus.publish("MLS_REQUEST", req)
        try:
            snap = listener.wait_for("MLS_SNAPSHOT", lambda m: m.request_id == 11, timeout=1.5)
            break
        except TimeoutError:
            continue
    body = decode_snapshot(snap)
    points = np.concatenate([np.asarray(m.xyz, dtype=float) for m in clouds])
    acc = mls_eval.accuracy(scene, body, points)
    assert acc["horizontal_fraction"] >= 0.98, acc["horizontal_fraction"]
    assert acc["off_surface_fraction"] <= 0.01, (acc["blocks_off_surface"], acc["blocks"])
    n_table, both = mls_eval.cells_with_levels(body, acc["cols"], acc["cells"], 4.0, 5.2, 3.6, 4.4, [0.75, 0.0])
    assert n_table >= 100 and both >= 0.5 * n_table
