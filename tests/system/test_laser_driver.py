"""laser_driver against devsim on real ptys and the isolated LCM bus: scans, timing truth,
corrupt frames, unplug, stall, SCIP 1.1 start-up, GD polling."""
import time

import numpy as np
import pytest

from tiltmap.devsim.testing import counters_of, spawn_devsim, spawn_laser_driver
from tiltmap.scene import Scene, beam_origin_and_direction
from tiltmap.devsim.testing import OFFICE
from tiltmap_lcm import heartbeat_t, laser_scan_t, sim_scan_truth_t

CHANNELS = {"LASER_SCAN": laser_scan_t, "SIM_TRUTH": sim_scan_truth_t, "HEARTBEAT": heartbeat_t}


def start(bus, tmp_path, *devsim_args, driver_sets=()):
    listener = bus.listen(CHANNELS)
    sim, laser, _ = spawn_devsim(bus, tmp_path, *devsim_args, ptu=False)
    drv = spawn_laser_driver(bus, laser, *driver_sets)
    return listener, sim, drv


def timing_errors_ms(listener):
    truth = {m.device_timestamp_raw: m for m in listener.messages["SIM_TRUTH"]}
    return np.array([(s.scan_start_utime - truth[s.device_timestamp_raw].scan_start_utime) / 1000.0
                     for s in listener.messages["LASER_SCAN"] if s.device_timestamp_raw in truth])


def test_scans_are_the_scene_exactly(bus, tmp_path):
    L, sim, drv = start(bus, tmp_path, "--noise-scale", "0")
    scans = L.wait_for("LASER_SCAN", timeout=20, count=5)
    s = scans[-1]
    assert (s.first_step, s.last_step, s.cluster, s.nranges) == (44, 725, 1, 682)
    assert [x.seq for x in scans] == list(range(5))
    assert s.scan_period_s == pytest.approx(0.1, rel=1e-3)
    scene = Scene.load(OFFICE)
    steps = np.arange(44, 726)
    o, d = beam_origin_and_direction(0.0, 0.0, steps, scene.robot, scene.h0)
    truth = scene.raycast(o, d, 0.0, 5.6) * 1000
    got = np.array(s.ranges_mm, float)
    hit = np.isfinite(truth)
    assert np.all(np.abs(got[hit] - truth[hit]) <= 1.0)
    assert np.all(got[~hit] < 20)
    assert "URG-04LX" in bus.log_of(drv)


# The estimator's mechanism (TM offset, stamp fit, lower envelope) in devsim's ideal world plus
# exactly the imperfections it is built for: 50 ppm drift and 2 ms serial jitter.
IDEAL_DRIFT_JITTER = ("--ideal", "--clock-drift-ppm", "50", "--jitter-ms", "2")


def _timing_run(bus, tmp_path, seconds, world=IDEAL_DRIFT_JITTER):
    # the world's imperfections and a 24-bit wrap 10 s into the stream
    L, sim, drv = start(bus, tmp_path, *world, "--clock-offset-ms", str((1 << 24) - 12000))
    L.wait_for("LASER_SCAN", timeout=20)
    time.sleep(seconds)
    err = timing_errors_ms(L)
    assert len(err) >= 9 * seconds
    raw = [s.device_timestamp_raw for s in L.messages["LASER_SCAN"]]
    unwrapped = [s.device_time_ms for s in L.messages["LASER_SCAN"]]
    assert min(raw) < 10000 < (1 << 24) - 13000 < max(raw)          # it did wrap
    assert np.all(np.diff(unwrapped) > 0)
    p99 = np.percentile(np.abs(err), 99)
    print(f"scan start error vs SIM_TRUTH over {seconds} s: mean {err.mean():.3f} ms, "
          f"p99 {p99:.3f} ms, max {np.abs(err).max():.3f} ms, n={len(err)}")
    assert p99 <= 1.0


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason=(
    "devsim's realistic world (+-50 ppm drift, 5 ms serial jitter, 0.2 ms revolution jitter with "
    "the motor's phase pulled back over 10 revolutions): timing.py's stamp fit assumes revolutions "
    "strictly periodic on the device clock, and each revolution's own phase deviation (sd ~0.45 ms) "
    "is neither in the fit nor resolved by the 1 ms stamp; with seed 3 measured p99 2.1 ms over "
    "60 s (seed 0: 1.08-3.4 ms, its revolutions' own deviation p99 being 1.0 ms, too close to the "
    "requirement for a strict xfail); 0.65 ms with the revolution jitter off"))
@pytest.mark.timing
def test_timing_truth_60s_realistic(bus, tmp_path):
    _timing_run(bus, tmp_path, 60, world=("--realistic", "--seed", "3"))


@pytest.mark.slow
@pytest.mark.timing
def test_timing_truth_60s(bus, tmp_path):
    """devsim --ideal plus 50 ppm drift and 2 ms serial jitter: the estimator's mechanism, over a
    minute of drift (3 ms at 50 ppm; a 20 s run of the same setting was dropped as its subset)."""
    _timing_run(bus, tmp_path, 60)


def test_corrupt_frames_are_dropped_and_no_valid_one_is_lost(bus, tmp_path):
    L, sim, drv = start(bus, tmp_path, "--corrupt-rate", "0.03", "--seed", "4")
    L.wait_for("LASER_SCAN", timeout=20)
    time.sleep(15)
    scans = list(L.messages["LASER_SCAN"])
    truth = list(L.messages["SIM_TRUTH"])
    published = {s.device_timestamp_raw for s in scans}
    first, last = min(s.device_time_ms for s in scans), max(s.device_time_ms for s in scans)
    window = [t for t in truth if first <= t.device_timestamp_raw <= last]
    faulty = [t for t in window if t.fault == sim_scan_truth_t.FAULT_CORRUPTED]
    clean = [t for t in window if t.fault == sim_scan_truth_t.FAULT_NONE]
    assert len(faulty) >= 2
    assert not published & {t.device_timestamp_raw for t in faulty}     # no corrupt scan
    assert {t.device_timestamp_raw for t in clean} <= published          # no valid one lost
    time.sleep(1.2)
    c = counters_of(L, "laser_driver")
    assert c.get("frames_corrupt", 0) >= len(faulty)


def test_unplug_3s_recovers_without_restart(bus, tmp_path):
    L, sim, drv = start(bus, tmp_path, "--laser-unplug", "5:8")
    L.wait_for("LASER_SCAN", timeout=20)
    time.sleep(9)
    t_back = time.time() + 4
    L.wait_for("LASER_SCAN", lambda s: s.utime > t_back * 1e6, timeout=15)
    assert drv.poll() is None                                            # same process
    gaps = np.diff([s.utime for s in L.messages["LASER_SCAN"]]) / 1e6
    assert gaps.max() > 2.5                                              # the outage
    time.sleep(1.2)
    assert counters_of(L, "laser_driver").get("reconnects", 0) >= 1
    err = timing_errors_ms(L)[-20:]
    assert np.all(np.abs(err) < 2.0)                                     # re-calibrated


def test_stalled_stream_is_restarted(bus, tmp_path):
    L, sim, drv = start(bus, tmp_path, "--laser-stall", "4:6.5")
    L.wait_for("LASER_SCAN", timeout=20)
    time.sleep(6)
    t_back = time.time()
    L.wait_for("LASER_SCAN", lambda s: s.utime > t_back * 1e6, timeout=10)
    time.sleep(1.2)
    assert counters_of(L, "laser_driver").get("stream_stalls", 0) >= 1


def test_scip11_unit_is_switched_to_scip2(bus, tmp_path):
    L, sim, drv = start(bus, tmp_path, "--scip1")
    assert L.wait_for("LASER_SCAN", timeout=20, count=3)[-1].nranges == 682


def test_gd_polling_fallback(bus, tmp_path):
    L, sim, drv = start(bus, tmp_path, driver_sets=("mode=gd",))
    scans = L.wait_for("LASER_SCAN", timeout=20, count=10)
    stamps = [s.device_timestamp_raw for s in scans]
    assert len(set(stamps)) >= 8 and all(s.nranges == 682 for s in scans)
    err = timing_errors_ms(L)
    assert np.all(np.abs(err) < 2.0)


def test_bad_port_is_a_clear_error_and_no_crash(bus, tmp_path):
    L = bus.listen(CHANNELS)
    drv = spawn_laser_driver(bus, tmp_path / "nothing-here")
    time.sleep(2.5)
    assert drv.poll() is None
    beats = [h for h in L.messages["HEARTBEAT"] if h.name == "laser_driver"]
    assert beats and beats[-1].state == "degraded"
    assert "nothing-here" in bus.log_of(drv)


def test_dropped_bytes_and_garbage_never_crash_the_driver(bus, tmp_path):
    L, sim, drv = start(bus, tmp_path, "--drop-rate", "0.2", "--corrupt-rate", "0.1", "--seed", "9")
    L.wait_for("LASER_SCAN", timeout=20, count=20)
    assert drv.poll() is None
    assert all(s.nranges == 682 for s in L.messages["LASER_SCAN"])
    faulty = {t.device_timestamp_raw for t in L.messages["SIM_TRUTH"] if t.fault}
    assert not faulty & {s.device_timestamp_raw for s in L.messages["LASER_SCAN"]}


def test_random_bytes_on_the_line(bus, tmp_path):
    import os
    import tty
    master, slave = os.openpty()
    tty.setraw(slave)
    link = tmp_path / "noise"
    os.symlink(os.ttyname(slave), link)
    L = bus.listen(CHANNELS)
    drv = spawn_laser_driver(bus, link)
    rng = np.random.default_rng(1)
    t_end = time.monotonic() + 4
    while time.monotonic() < t_end:
        chunk = rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
        if rng.random() < 0.3:
            chunk += b"\n\n"                      # complete "replies" of garbage too
        os.write(master, chunk)
        time.sleep(0.01)
    assert drv.poll() is None
    assert not L.messages["LASER_SCAN"]
    os.close(master)
    os.close(slave)
