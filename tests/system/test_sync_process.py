"""tiltmap-sync on the isolated bus, fed hand-made messages: the POINTS numbers are checked
against an independent beam model (test_sync_common.beam_points)."""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "unit"))  # test_sync_common
from test_sync_common import (DEG, beam_points, cloud_origins, cloud_xyz, latest_counters,
                              make_motion, make_pose, make_scan, make_state, now_us, spawn_sync,
                              sync_binary, wait_ready)
from tiltmap_lcm import heartbeat_t, point_cloud_t, ptu_command_t

pytestmark = pytest.mark.skipif(not sync_binary().exists(), reason="tiltmap-sync not built")

CHANNELS = {"POINTS": point_cloud_t, "HEARTBEAT": heartbeat_t}
STEPS = np.arange(44, 726)


def start(bus, *sets):
    lis = bus.listen(CHANNELS)
    p = spawn_sync(bus, "robot_laser_height=1000", *sets)
    wait_ready(bus, lis, p)
    return p, lis


def test_static_scan_matches_plain_rotations(bus):
    p, lis = start(bus)
    t = now_us()
    bus.publish("PTU_STATE", make_state(t, 20 * DEG, -10 * DEG))
    bus.publish("ROBOT_POSE", make_pose(t, 2.0, 3.0, 0.3))
    ranges = 500 + (np.arange(682) * 7) % 4000
    ranges[10], ranges[11], ranges[300] = 0, 7, 19          # URG error codes
    bus.publish("LASER_SCAN", make_scan(1, t + 1000, ranges))
    msg = lis.wait_for("POINTS", timeout=3)
    assert msg.source == "sync" and msg.scan_seq == 1 and msg.sweep_id == -1
    assert msg.npoints == 679
    keep = ranges >= 20
    want = beam_points(20 * DEG, -10 * DEG, STEPS[keep], ranges[keep] / 1000.0, 1.0, (2.0, 3.0, 0.3))
    got = cloud_xyz(msg)
    assert np.abs(got - want).max() < 2e-5
    # Variance: sigma = max(10 mm, 1 %).
    r = ranges[keep] / 1000.0
    np.testing.assert_allclose(msg.variance, np.maximum(0.01, 0.01 * r) ** 2, rtol=1e-6)
    # Origin: the scan centre, i.e. the beam model at range 0; the time of each reading.
    np.testing.assert_allclose(cloud_origins(msg),
                               beam_points(20 * DEG, -10 * DEG, STEPS[keep], 0.0, 1.0, (2.0, 3.0, 0.3)),
                               atol=2e-6)
    np.testing.assert_allclose(msg.dt_s, STEPS[keep] * 0.1 / 1024, atol=1e-7)
    c = latest_counters(lis)
    assert c["dropped_code_0"] == 1 and c["dropped_code_7"] == 1 and c["dropped_code_19"] == 1
    assert c["scans_in"] == 1 and c["points_out"] == 679
    assert p.poll() is None


@pytest.mark.parametrize("algorithm", [2, 3])
def test_tilt_during_a_move(bus, algorithm):
    """The default sweep speed (5 deg/s, below the base speed): per beam (3) the tilt of each
    reading's instant; per revolution (2) the tilt of step 0 for all."""
    p, lis = start(bus, f"sync.algorithm={algorithm}")
    t = now_us()
    bus.publish("PTU_STATE", make_state(t, 0.0, -45 * DEG))
    bus.publish("ROBOT_POSE", make_pose(t, 2.0, 3.0, 0.0))
    t0 = t + 10_000
    bus.publish("PTU_MOTION", make_motion(1, t0, 2, -45 * DEG, 15 * DEG, 5 * DEG, 10 * DEG, 50 * DEG))
    start_us = t0 + 2_000_000
    ranges = np.full(682, 4500)
    bus.publish("LASER_SCAN", make_scan(7, start_us, ranges))
    msg = lis.wait_for("POINTS", timeout=3)
    dt = STEPS * 0.1 / 1024
    if algorithm == 3:
        tilt = -45 * DEG + 5 * DEG * (2.0 + dt)
    else:
        tilt = np.full(682, -45 * DEG + 5 * DEG * 2.0)
    want = beam_points(0.0, tilt, STEPS, 4.5, 1.0, (2.0, 3.0, 0.0))
    err = np.linalg.norm(cloud_xyz(msg) - want, axis=1)
    assert err.max() < 3e-5, err.max()
    if algorithm == 2:
        # The same scan by per-beam timing differs by up to 4.5 m x 0.354 deg = 27.8 mm.
        true = beam_points(0.0, -45 * DEG + 5 * DEG * (2.0 + dt), STEPS, 4.5, 1.0, (2.0, 3.0, 0.0))
        off = np.linalg.norm(cloud_xyz(msg) - true, axis=1).max()
        assert 0.015 < off < 0.03, off


def test_scan_waits_for_the_motion_of_a_pending_command(bus):
    p, lis = start(bus, "sync.wait_timeout_s=0.5")
    t = now_us()
    bus.publish("PTU_STATE", make_state(t, 0.0, 0.0))
    # Someone commands the tilt; the scan that follows must wait for the PTU_MOTION.
    cmd = ptu_command_t()
    cmd.utime, cmd.request_id, cmd.sender = t + 1000, 77, "test"
    cmd.kind, cmd.axes, cmd.tilt = ptu_command_t.MOVE_ABSOLUTE, ptu_command_t.AXIS_TILT, 10 * DEG
    bus.publish("PTU_COMMAND", cmd)
    time.sleep(0.05)
    t0 = t + 20_000
    bus.publish("LASER_SCAN", make_scan(1, t0 + 10_000, np.full(682, 2000)))
    time.sleep(0.3)
    assert lis.messages["POINTS"] == [], "placed before the move was known"
    bus.publish("PTU_MOTION", make_motion(1, t0, 2, 0.0, 10 * DEG, 5 * DEG, 10 * DEG, 50 * DEG, request_id=77))
    msg = lis.wait_for("POINTS", timeout=2)
    dt = STEPS * 0.1 / 1024
    want = beam_points(0.0, 5 * DEG * (0.010 + dt), STEPS, 2.0)
    assert np.abs(cloud_xyz(msg) - want).max() < 2e-5
    # A command nobody answers: the scan waits wait_timeout_s of bus time, then is placed anyway.
    cmd.request_id, cmd.utime = 78, t + 3_000_000
    bus.publish("PTU_COMMAND", cmd)
    time.sleep(0.05)
    bus.publish("LASER_SCAN", make_scan(2, t + 3_100_000, np.full(682, 2000)))
    time.sleep(0.2)
    assert len(lis.messages["POINTS"]) == 1
    for k in range(8):
        bus.publish("LASER_SCAN", make_scan(3 + k, t + 3_200_000 + k * 100_000, np.full(682, 2000)))
    lis.wait_for("POINTS", lambda m: m.scan_seq == 2, timeout=2)
    c = latest_counters(lis)
    assert c["scans_wait_timeout"] >= 1
    assert c["commands_unanswered"] == 1


def test_robot_driving_during_the_scan(bus):
    """ROBOT_POSE interpolated per beam: driving forward at 1 m/s, straight-ahead readings shift
    by the distance driven since step 0."""
    p, lis = start(bus)
    t = now_us()
    bus.publish("PTU_STATE", make_state(t, 0.0, 0.0))
    for k in range(5):
        bus.publish("ROBOT_POSE", make_pose(t + k * 50_000, 1.0 + 0.05 * k, 0.0, 0.0, vx=1.0))
    start_us = t + 50_000
    bus.publish("LASER_SCAN", make_scan(1, start_us, np.full(682, 3000)))
    msg = lis.wait_for("POINTS", timeout=3)
    dt = STEPS * 0.1 / 1024
    xs = 1.0 + 0.05 + dt * 1.0
    want = np.concatenate([beam_points(0.0, 0.0, STEPS[i:i + 1], 3.0, 1.0, (xs[i], 0.0, 0.0))
                           for i in range(682)])
    assert np.abs(cloud_xyz(msg) - want).max() < 1e-4


@pytest.mark.timing
def test_latency_p99_under_2ms(bus):
    p, lis = start(bus)
    t = now_us()
    bus.publish("PTU_STATE", make_state(t, 0.0, -45 * DEG))
    bus.publish("PTU_MOTION", make_motion(1, t + 1000, 2, -45 * DEG, 15 * DEG, 5 * DEG, 10 * DEG, 50 * DEG))
    ranges = 500 + (np.arange(682) * 13) % 5000
    n = 150
    for k in range(n):
        bus.publish("LASER_SCAN", make_scan(k + 1, t + 10_000 + k * 100_000, ranges))
        time.sleep(0.01)
    lis.wait_for("POINTS", lambda m: m.scan_seq == n, timeout=5)
    c = latest_counters(lis)
    assert c["scans_out"] == n
    # From the scan's arrival to its POINTS published, measured inside sync.
    assert c["latency_p50_us"] <= 2000, c
    load = os.getloadavg()[0]
    if load > 1.5 * (os.cpu_count() or 1):
        pytest.skip(f"p99 {c['latency_p99_us']} us not judged: the machine is overloaded (load {load:.1f}); "
                    f"median {c['latency_p50_us']} us")
    assert c["latency_p99_us"] <= 2000, c
