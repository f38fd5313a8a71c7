"""Bad input to tiltmap-sync: garbage and lying messages are rejected with a counter and a log
line, and the process keeps serving."""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "unit"))  # test_sync_common
from test_sync_common import (DEG, latest_counters, make_motion, make_pose, make_scan, make_state,
                              now_us, spawn_sync, sync_binary, wait_ready)
from tiltmap_lcm import heartbeat_t, point_cloud_t, sweep_request_t, sweep_status_t

pytestmark = pytest.mark.skipif(not sync_binary().exists(), reason="tiltmap-sync not built")


def test_bad_input_is_counted_and_sync_keeps_serving(bus):
    lis = bus.listen({"POINTS": point_cloud_t, "HEARTBEAT": heartbeat_t, "SWEEP_STATUS": sweep_status_t})
    p = spawn_sync(bus)
    wait_ready(bus, lis, p)
    t = now_us()
    good = np.full(682, 1500)

    # Garbage bytes on every input channel.
    for ch in ("LASER_SCAN", "PTU_MOTION", "PTU_STATE", "ROBOT_POSE", "PTU_COMMAND", "ERRORS",
               "SWEEP_REQUEST"):
        bus.publish(ch, b"\x00\x01garbage" * 3)
    # A scan whose length does not match its steps; a lying cluster; a zero period.
    bad = make_scan(1, t, good)
    bad.last_step = 500
    bus.publish("LASER_SCAN", bad)
    bad = make_scan(2, t, good)
    bad.cluster = 0
    bus.publish("LASER_SCAN", bad)
    bad = make_scan(3, t, good, period=0.0)
    bus.publish("LASER_SCAN", bad)
    # A scan whose start is an hour away from its own utime.
    bad = make_scan(4, t, good)
    bad.scan_start_utime -= 3600 * 10**6
    bus.publish("LASER_SCAN", bad)
    # Motions with zero and negative speed, NaN, bad axis, no acceleration.
    bus.publish("PTU_MOTION", make_motion(1, t, 2, 0.0, 0.5, 0.0, 0.1, 1.0))
    bus.publish("PTU_MOTION", make_motion(2, t, 2, 0.0, 0.5, -0.1, 0.1, 1.0))
    bus.publish("PTU_MOTION", make_motion(3, t, 2, math.nan, 0.5, 0.2, 0.1, 1.0))
    bus.publish("PTU_MOTION", make_motion(4, t, 5, 0.0, 0.5, 0.2, 0.1, 1.0))
    bus.publish("PTU_MOTION", make_motion(5, t, 2, 0.0, 0.5, 0.2, 0.1, 0.0))
    # NaN and backwards poses.
    bus.publish("ROBOT_POSE", make_pose(t, math.nan, 0.0, 0.0))
    bus.publish("ROBOT_POSE", make_pose(t, 1.0, 0.0, math.inf))
    bus.publish("ROBOT_POSE", make_pose(t + 1000, 1.0, 2.0, 0.0))
    bus.publish("ROBOT_POSE", make_pose(t, 1.0, 2.0, 0.0))
    # A sweep request with a zero increment.
    req = sweep_request_t()
    req.utime, req.request_id, req.sender, req.npans, req.pans_rad = t, 5, "test", 1, [0.0]
    req.tilt_init_rad, req.tilt_end_rad, req.tilt_inc_rad = -0.5, 0.2, 0.0
    bus.publish("SWEEP_REQUEST", req)

    # Still serving: a good state, motion and scan give points.
    bus.publish("PTU_STATE", make_state(t, 0.0, -10 * DEG))
    bus.publish("PTU_MOTION", make_motion(6, t + 1000, 2, -10 * DEG, 0.0, 5 * DEG, 10 * DEG, 50 * DEG))
    bus.publish("LASER_SCAN", make_scan(10, t + 200_000, good))
    msg = lis.wait_for("POINTS", lambda m: m.scan_seq == 10, timeout=3)
    assert msg.npoints == 682
    # Backwards after it.
    bus.publish("LASER_SCAN", make_scan(11, t + 100_000, good))
    bus.publish("PTU_MOTION", make_motion(7, t - 500_000, 2, 0.0, 0.1, 5 * DEG, 10 * DEG, 50 * DEG))
    status = lis.wait_for("SWEEP_STATUS", lambda s: s.request_id == 5, timeout=3)
    assert status.state == sweep_status_t.FAILED and "tilt_inc" in status.message

    time.sleep(0.3)
    c = latest_counters(lis)
    assert c["rejected_decode"] == 7
    assert c["rejected_length"] == 2
    assert c["rejected_period"] == 1
    assert c["rejected_time_jump"] == 1
    assert c["rejected_speed"] == 2
    assert c["rejected_nan"] == 3
    assert c["rejected_axis"] == 1
    assert c["rejected_accel"] == 1
    assert c["rejected_time_backwards"] == 3   # the pose, the scan, the motion
    assert c["rejected_sweep"] == 1
    assert c["scans_in"] == 6 and c["scans_out"] == 1
    assert p.poll() is None
    log = bus.log_of(p)
    for word in ("malformed length", "scan_period_s", "does not decode", "non-finite", "speed"):
        assert word in log, word
    # And it still serves after all that.
    bus.publish("LASER_SCAN", make_scan(12, t + 300_000, good))
    lis.wait_for("POINTS", lambda m: m.scan_seq == 12, timeout=3)


def test_laser_scans_that_never_came_are_counted_by_their_seq(bus):
    """The laser driver numbers its scans +1 each; a gap is a scan lost on the bus
    (scans_seq_gaps).  A scan refused for its content did arrive: it makes no gap."""
    lis = bus.listen({"HEARTBEAT": heartbeat_t})
    p = spawn_sync(bus)
    wait_ready(bus, lis, p)
    t = now_us()
    good = np.full(682, 1500)
    bus.publish("PTU_STATE", make_state(t, 0.0, -10 * DEG))
    for k, seq in enumerate((10, 11, 14, 15, 16, 17)):
        m = make_scan(seq, t + k * 100_000, good)
        if seq == 16:
            m.cluster = 0  # refused (lying cluster), but it came
        bus.publish("LASER_SCAN", m)
        time.sleep(0.02)
    deadline = time.monotonic() + 5
    while True:
        c = latest_counters(lis)
        if c.get("scans_in", 0) >= 6 or time.monotonic() > deadline:
            break
    assert c["scans_in"] == 6, c
    assert c["scans_seq_gaps"] == 2, c  # 12 and 13
    assert c["rejected_length"] >= 1, c
