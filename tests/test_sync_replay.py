"""Replay: a recorded sweep (tests/data/sync_sweep.lcmlog) played by lcm-logplayer through a
fresh tiltmap-sync twice gives byte-identical POINTS; and those points sit on the scene's true
surfaces (per-beam timing, algorithm 3) while one tilt per revolution (algorithm 2) does not."""
from __future__ import annotations

import subprocess

import numpy as np
import pytest

from test_sync_common import REPO, cloud_origins, cloud_xyz, spawn_sync, sync_binary, wait_ready
from tiltmap import lcmlog, paths
from tiltmap_lcm import heartbeat_t, laser_scan_t, point_cloud_t

pytestmark = pytest.mark.skipif(not sync_binary().exists(), reason="tiltmap-sync not built")

LOG = REPO / "tests" / "data" / "sync_sweep.lcmlog"
PLAYER = REPO / ".venv" / "bin" / "lcm-logplayer"


def replay(bus, name, *sets, speed=2.0):
    lis = bus.listen({"POINTS": point_cloud_t, "HEARTBEAT": heartbeat_t})
    p = spawn_sync(bus, "robot_laser_height=1000", *sets, name=name)
    wait_ready(bus, lis, p)
    nscans = len(lcmlog.decode_all(LOG, "LASER_SCAN", laser_scan_t))
    subprocess.run([PLAYER, "-s", str(speed), "-l", bus.url, LOG], check=True, timeout=60,
                   stdout=subprocess.DEVNULL)
    lis.wait_for("POINTS", lambda m: True, timeout=5, count=nscans)
    bus.stop(p)
    lis.close()
    return list(lis.raw["POINTS"]), list(lis.messages["POINTS"])


def test_replay_twice_gives_identical_points(bus):
    raw1, msgs = replay(bus, "sync1")
    raw2, _ = replay(bus, "sync2")
    assert len(raw1) == len(lcmlog.decode_all(LOG, "LASER_SCAN", laser_scan_t)) >= 15
    assert raw1 == raw2
    assert sum(m.npoints for m in msgs) > 10000


def test_replayed_points_on_the_true_surfaces(bus):
    from tiltmap.scene import Scene
    scene = Scene.load(paths.SCENES / "office.json")
    _, alg3 = replay(bus, "alg3", "sync.algorithm=3")
    _, alg2 = replay(bus, "alg2", "sync.algorithm=2")

    def distances(msgs):
        xyz = np.concatenate([cloud_xyz(m) for m in msgs])
        origin = np.concatenate([cloud_origins(m) for m in msgs])
        near = np.linalg.norm(xyz - origin, axis=1) <= 4.5
        return scene.distance_to_surfaces(xyz[near])

    d3, d2 = distances(alg3), distances(alg2)
    # Ranges are whole millimetres: the only error left for algorithm 3 is that rounding.
    rms3 = float(np.sqrt(np.mean(d3 ** 2)))
    assert rms3 <= 0.001 and d3.max() <= 0.003, (rms3, d3.max())
    # At 15 deg/s one revolution tilts 1.5 deg: tens of mm at 4.5 m with one tilt per revolution.
    assert d2.max() >= 0.02, d2.max()
    assert np.sqrt(np.mean(d2 ** 2)) > 5 * rms3
