"""Replay: recorded sweeps played by lcm-logplayer through a fresh tiltmap-sync twice give
byte-identical POINTS; and those points sit on the scene's true surfaces (per-beam timing,
algorithm 3) while one tilt per revolution (algorithm 2) does not.
- tests/data/sync_sweep.lcmlog: made without devsim (bench/sync/make_replay_log.py), a 15 deg/s
  sweep with its acceleration ramps;
- tests/data/sync_devsim_sweep.lcmlog: recorded by lcm-logger from devsim and the real drivers
  (bench/sync/record_devsim_log.py), -30..-20 deg by 0.5."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # golden.py
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "unit"))  # test_sync_common
import golden
from test_sync_common import REPO, cloud_origins, cloud_xyz, spawn_sync, sync_binary, wait_ready
from tiltmap import lcmlog, paths
from tiltmap_lcm import heartbeat_t, laser_scan_t, point_cloud_t

pytestmark = pytest.mark.skipif(not sync_binary().exists(), reason="tiltmap-sync not built")

LOG = REPO / "tests" / "data" / "sync_sweep.lcmlog"
DEVSIM_LOG = REPO / "tests" / "data" / "sync_devsim_sweep.lcmlog"
PLAYER = REPO / ".venv" / "bin" / "lcm-logplayer"


def replay(bus, name, *sets, speed=2.0, log=LOG):
    lis = bus.listen({"POINTS": point_cloud_t, "HEARTBEAT": heartbeat_t})
    p = spawn_sync(bus, "robot_laser_height=1000", *sets, name=name)
    wait_ready(bus, lis, p)
    nscans = len(lcmlog.decode_all(log, "LASER_SCAN", laser_scan_t))
    subprocess.run([PLAYER, "-s", str(speed), "-l", bus.url, log], check=True, timeout=60,
                   stdout=subprocess.DEVNULL)
    # Every scan is placed, except those of a PTU moving with no PTU_MOTION known yet (a log that
    # starts in the middle of a move): wait until nothing more comes.
    lis.wait_for("POINTS", lambda m: True, timeout=5, count=max(1, nscans - 5))
    n = -1
    while n != len(lis.messages["POINTS"]):
        n = len(lis.messages["POINTS"])
        time.sleep(0.5)
    bus.stop(p)
    lis.close()
    return list(lis.raw["POINTS"]), list(lis.messages["POINTS"])


@pytest.mark.parametrize("log", [LOG, DEVSIM_LOG], ids=["synthetic", "devsim"])
def test_replay_twice_gives_identical_points(bus, log):
    raw1, msgs = replay(bus, "sync1", log=log)
    raw2, _ = replay(bus, "sync2", log=log)
    assert len(lcmlog.decode_all(log, "LASER_SCAN", laser_scan_t)) - 4 <= len(raw1) >= 15
    assert raw1 == raw2
    golden.check(f"sync.replay_{log.stem}.POINTS", raw1)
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


def test_replayed_devsim_sweep_on_the_true_surfaces(bus):
    from tiltmap.scene import Scene
    scene = Scene.load(paths.SCENES / "office.json")
    _, msgs = replay(bus, "alg3", "robot_pos_x=2000", "robot_pos_y=3000", log=DEVSIM_LOG)
    xyz = np.concatenate([cloud_xyz(m) for m in msgs])
    origin = np.concatenate([cloud_origins(m) for m in msgs])
    d = scene.distance_to_surfaces(xyz[np.linalg.norm(xyz - origin, axis=1) <= 4.5])
    assert np.sqrt(np.mean(d ** 2)) <= 0.003 and d.max() <= 0.010, (np.sqrt(np.mean(d ** 2)), d.max())
