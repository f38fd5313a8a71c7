"""Device benchmarks: `bench/devices/run [--seconds S]` (this file) prints `name: value unit`
lines (run inside tools/netns-run; it re-executes itself there when needed).

- the laser driver's scan-start error against SIM_TRUTH (devsim --ideal plus 50 ppm drift and
  2 ms jitter), with the naive baseline measured in the same run (arrival time minus the nominal
  frame latency)
- the PTU_MOTION-predicted tilt against the true tilt during a sweep (devsim --ideal: the model
  against the physics, the unit acting at its reply)
- the emulator's cost per frame, and direct mode's throughput
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from tiltmap import paths


def laser_timing(bus, work: Path, seconds: float) -> None:
    from tiltmap_lcm import laser_scan_t, sim_scan_truth_t
    from tiltmap.devsim.testing import spawn_devsim, spawn_laser_driver
    L = bus.listen({"LASER_SCAN": laser_scan_t, "SIM_TRUTH": sim_scan_truth_t})
    sim, laser, _ = spawn_devsim(bus, work, "--ideal", "--clock-drift-ppm", "50", "--jitter-ms", "2",
                                 ptu=False)
    spawn_laser_driver(bus, laser)
    L.wait_for("LASER_SCAN", timeout=30)
    time.sleep(seconds)
    truth = {m.device_timestamp_raw: m for m in L.messages["SIM_TRUTH"]}
    pairs = [(s, truth[s.device_timestamp_raw]) for s in L.messages["LASER_SCAN"]
             if s.device_timestamp_raw in truth]
    est = np.array([(s.scan_start_utime - t.scan_start_utime) / 1000 for s, t in pairs])
    naive = np.array([(s.utime - 726 / 1024 * 100000 - t.scan_start_utime) / 1000 for s, t in pairs])
    print(f"laser_scan_start_error_p50: {np.percentile(np.abs(est), 50):.3f} ms")
    print(f"laser_scan_start_error_p99: {np.percentile(np.abs(est), 99):.3f} ms")
    print(f"laser_scan_start_error_max: {np.abs(est).max():.3f} ms")
    print(f"baseline_arrival_minus_latency_error_p99: {np.percentile(np.abs(naive), 99):.3f} ms")
    print(f"laser_scans_timed: {len(est)} scans")


def ptu_tilt(bus, work: Path) -> None:
    from tiltmap_lcm import ptu_command_t, ptu_motion_t, ptu_state_t, sim_scan_truth_t
    from tiltmap.devsim.testing import (ptu_command, spawn_devsim, spawn_laser_driver, spawn_ptu_driver,
                          tilt_formula)
    L = bus.listen({"PTU_MOTION": ptu_motion_t, "PTU_STATE": ptu_state_t, "SIM_TRUTH": sim_scan_truth_t})
    (work / "p").mkdir(exist_ok=True)
    sim, laser, ptu = spawn_devsim(bus, work / "p", "--ideal")
    spawn_laser_driver(bus, laser, name="laser2")
    spawn_ptu_driver(bus, ptu)
    L.wait_for("PTU_STATE", lambda m: m.connected, timeout=30)
    L.wait_for("SIM_TRUTH", timeout=30)
    for tilt, speed, rid in ((-45, 40, 1), (15, 5, 2)):
        bus.publish("PTU_COMMAND", ptu_command(ptu_command_t.MOVE_ABSOLUTE, ptu_command_t.AXIS_TILT, 0,
                                               math.radians(tilt), tilt_speed=math.radians(speed),
                                               request_id=rid))
        m = L.wait_for("PTU_MOTION", lambda m, r=rid: m.request_id == r, timeout=10)
        L.wait_for("PTU_STATE", lambda s, m=m: s.tilt_steps == m.to_steps and s.utime > m.t0_utime,
                   timeout=40)
    motions = sorted(L.messages["PTU_MOTION"], key=lambda m: m.t0_utime)
    err, const = [], []
    for tr in L.messages["SIM_TRUTH"]:
        t = tr.scan_start_utime / 1e6 + 44 / 1024 * 0.1
        before = [m for m in motions if m.t0_utime / 1e6 <= t]
        if not before or before[-1].request_id != 2:
            continue
        m = before[-1]
        want = tilt_formula(t - m.t0_utime / 1e6, m.from_steps, m.to_steps, m.speed_steps_s,
                            m.base_speed_steps_s, m.accel_steps_s2) * m.resolution_rad
        err.append(math.degrees(abs(float(want) - tr.tilt_first_rad)))
        # baseline: the thesis' algorithm 2, one tilt per revolution (the tilt at step 0)
        const.append(math.degrees(abs(tr.tilt_last_rad - tr.tilt_first_rad)))
    print(f"ptu_tilt_from_motion_error_max: {max(err):.5f} deg")
    print(f"baseline_one_tilt_per_revolution_error_max: {max(const):.5f} deg")


def emulator_cost() -> None:
    from tiltmap.laser_driver import scip
    from tiltmap.scene import Scene
    from tiltmap.devsim.physics import LaserPhysics
    scene = Scene.load(paths.SCENES / "office.json")
    ph = LaserPhysics(scene, lambda t: (np.zeros_like(t), np.full_like(t, -0.5)), 1.0, 0)
    steps = np.arange(44, 726)
    n = 30
    t0 = time.perf_counter()
    for _ in range(n):
        values, *_ = ph.measure(0.0, 0.1, steps)
    t1 = time.perf_counter()
    for _ in range(n):
        scip.scan_frame(b"MD0044072501000", b"99", 1234, values, 3)
    t2 = time.perf_counter()
    print(f"devsim_raycast_per_frame: {(t1 - t0) / n * 1e3:.2f} ms")
    print(f"devsim_encode_per_frame: {(t2 - t1) / n * 1e3:.2f} ms")
    from tiltmap.devsim.direct import sweep_scans
    t0 = time.perf_counter()
    k = sum(1 for _ in sweep_scans(scene, -45, 15, 0.5, 0, 1.0, np.random.default_rng(0)))
    print(f"direct_mode_scans_per_s: {k / (time.perf_counter() - t0):.1f} scans/s")


def main() -> int:
    if os.environ.get("TILTMAP_NETNS") != "1":
        os.execv(str(paths.REPO / "tools" / "netns-run"),
                 [str(paths.REPO / "tools" / "netns-run"), sys.executable, str(Path(__file__).resolve()),
                  *sys.argv[1:]])
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0)
    a = ap.parse_args()
    from tiltmap.testbus import Bus
    emulator_cost()
    with tempfile.TemporaryDirectory() as tmp:
        for fn in (lambda b, w: laser_timing(b, w, a.seconds), ptu_tilt):
            bus = Bus(Path(tmp) / f"bus{id(fn)}")
            try:
                fn(bus, Path(tmp))
            finally:
                bus.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
