"""devsim's worlds and its per-beam truth: the realistic and ideal presets (main.WORLDS), the
mirror's revolution jitter (physics.Revolutions), and SIM_TRUTH's beams, which must be exactly the
rays, ranges and surfaces the readings sent were made from."""
import math
import time

import numpy as np
import pytest
import serial

from tiltmap.devsim import direct
from tiltmap.devsim.main import WORLDS, build_parser, resolve_world
from tiltmap.devsim.physics import Revolutions, cluster_values
from tiltmap.devsim.testing import OFFICE, LocalDevices, spawn_devsim, spawn_laser_driver
from tiltmap.laser_driver import scip
from tiltmap.scene import MAX_RANGE_M, Scene, beam_origin_and_direction
from tiltmap_lcm import laser_scan_t, sim_scan_truth_t


def world_of(*argv):
    args = build_parser().parse_args(["--scene", str(OFFICE), *argv])
    return resolve_world(args), args


# ------------------------------------------------------------------ the presets
def test_the_default_world_is_the_realistic_one_drawn_from_the_seed():
    used, args = world_of("--seed", "3")
    assert args.world == "realistic"
    assert -50.0 <= used["clock_drift_ppm"] <= 50.0 and used["clock_drift_ppm"] != 0.0
    assert 0.0 <= used["clock_offset_ms"] < 1 << 24
    assert (used["jitter_ms"], used["laser_period_jitter_ms"], used["laser_period_lock_revs"]) == (5.0, 0.2, 10.0)
    assert (used["ptu_command_latency_ms"], used["ptu_command_jitter_ms"]) == (5.0, 10.0)   # 10 +- 5 ms
    again, _ = world_of("--seed", "3", "--realistic")
    other, _ = world_of("--seed", "4")
    assert again == used and other["clock_drift_ppm"] != used["clock_drift_ppm"]
    drifts = [world_of("--seed", str(s))[0]["clock_drift_ppm"] for s in range(40)]
    assert min(drifts) < -25 and max(drifts) > 25 and max(map(abs, drifts)) <= 50


def test_ideal_is_zero_and_explicit_options_win():
    used, args = world_of("--ideal")
    assert args.world == "ideal" and set(used) == set(WORLDS["realistic"])
    assert all(v == 0.0 for v in used.values())
    used, _ = world_of("--ideal", "--jitter-ms", "2", "--clock-drift-ppm", "50")
    assert used["jitter_ms"] == 2.0 and used["clock_drift_ppm"] == 50.0 and used["ptu_command_latency_ms"] == 0.0
    used, _ = world_of("--clock-drift-ppm", "-7", "--ptu-command-latency-ms", "0")
    assert used["clock_drift_ppm"] == -7.0 and used["ptu_command_latency_ms"] == 0.0
    assert used["jitter_ms"] == 5.0
    # the last one given wins: tools/services.toml says --realistic, an override appends --ideal
    assert world_of("--realistic", "--ideal")[1].world == "ideal"
    assert world_of("--ideal", "--realistic")[1].world == "realistic"


# ------------------------------------------------------------------ the mirror's revolutions
@pytest.mark.parametrize("lock", [math.inf, 10.0, 0.0])
def test_revolution_periods_jitter_by_sigma(lock):
    r = Revolutions(5.0, 100.025, 0.2, np.random.default_rng(1), lock)
    starts = np.array([r.start(k) for k in range(20000)])
    periods = np.diff(starts)
    assert periods.mean() == pytest.approx(100.025, abs=0.01)
    assert periods.std() == pytest.approx(0.2, rel=0.05)
    phase = starts - 5.0 - np.arange(20000) * 100.025
    if math.isinf(lock):
        assert np.abs(phase).max() > 5.0               # a free-running servo: a random walk
    else:
        # pulled back: sd = sigma_w / sqrt(1 - a^2), 0.45 ms at 10 revolutions, 0.14 at 0
        a = 0.0 if lock == 0 else math.exp(-1 / lock)
        sd = 0.2 * math.sqrt((1 + a) / 2) / math.sqrt(1 - a * a)
        assert phase.std() == pytest.approx(sd, rel=0.15)
    assert [r.period(k) for k in (3, 7)] == [periods[3], periods[7]]


def test_revolutions_are_the_same_whatever_is_asked_first():
    a = Revolutions(0.0, 100.0, 0.2, np.random.default_rng(7), 10.0)
    b = Revolutions(0.0, 100.0, 0.2, np.random.default_rng(7), 10.0)
    late = b.start(5000)
    assert a.start(5000) == late and a.start(3) == b.start(3)
    for d in (0.0, 50.0, a.start(10), a.start(10) + 1e-6, 123456.7):
        k = a.first_at_or_after(d)
        assert a.start(k) >= d - 1e-6 and (k == 0 or a.start(k - 1) < d)
    exact = Revolutions(2.0, 100.0, 0.0)
    assert [exact.start(k) for k in (0, 1, 10)] == [2.0, 102.0, 1002.0]
    assert exact.first_at_or_after(1002.0) == 10 and exact.first_at_or_after(1002.001) == 11


def test_the_emulator_runs_each_revolution_on_its_own_period(tmp_path):
    """Revolution starts jitter; every reading is at T_k + s/1024 of its own revolution."""
    with LocalDevices(tmp_path, noise_scale=0.0, period_jitter_ms=0.2, period_lock_revs=10.0) as d:
        p = serial.Serial(str(d.laser_link.path), 115200, timeout=0.05)
        p.write(b"MD0044072501025\n")
        deadline = time.monotonic() + 6
        while len(d.truth) < 25 and time.monotonic() < deadline:
            p.read(max(p.in_waiting, 1))              # keep the line drained
        p.close()
        truths = list(d.truth)
        assert len(truths) >= 20
        starts = np.array([t["t_start"] for t in truths])
        gaps = np.diff(starts) * 1000
        assert 0.05 < gaps.std() < 0.6 and abs(gaps.mean() - 100.025) < 0.3, gaps
        for t in truths:
            m, k = t["beams"], t["scan_index"]
            period = d.urg.revolution_period_s(k)
            assert np.allclose(m.times, t["t_start"] + m.steps * period / 1024, rtol=0, atol=1e-9)
            assert t["stamp"] == int(d.urg.devclock.ms(t["t_start"])) % (1 << 24)


# ------------------------------------------------------------------ SIM_TRUTH's beams
def test_the_truth_is_what_the_readings_were_made_from(tmp_path):
    """A tilt moving at 20 deg/s: each frame's beams (one per step asked for) are the rays at
    each reading's instant, their ranges and boxes those the scene's ray casting gives, and the
    values sent are those ranges rounded (noise off); with a cluster of 3, each value is the
    smallest valid reading of its three beams."""
    scene = Scene.load(OFFICE)
    with LocalDevices(tmp_path, noise_scale=0.0) as d:
        laser = serial.Serial(str(d.laser_link.path), 115200, timeout=0.05)
        ptu = serial.Serial(str(d.ptu_link.path), 9600, timeout=0.05)
        ptu.write(b"ED FT TS1555 TB100 TP-2000 ")
        time.sleep(0.2)
        ptu.read(1000)
        frames = {}
        for cmd, cluster in ((b"MD0044072501004\n", 1), (b"MD0100060003004\n", 3)):
            n0 = len(d.truth)
            sp = scip.ReplySplitter()
            blocks = []
            laser.write(cmd)
            deadline = time.monotonic() + 3
            while len(blocks) < 5 and time.monotonic() < deadline:
                blocks += sp.feed(laser.read(max(laser.in_waiting, 1)))
            scans = [scip.decode_scan(scip.parse_reply(b), 3) for b in blocks[1:]]
            assert len(scans) == 4
            frames[cluster] = (scans, d.truth[n0:])
        laser.close()
        ptu.close()
        for cluster, (scans, truths) in frames.items():
            by_stamp = {t["stamp"]: t for t in truths}
            for s in scans:
                t = by_stamp[s.timestamp_raw]
                m = t["beams"]
                first = 44 if cluster == 1 else 100
                assert m.steps[0] == first and len(m.steps) == (726 - 44 if cluster == 1 else 501)
                pan, tilt = d.ptu.pan_tilt_at(m.times)
                assert np.array_equal(pan, m.pan) and np.array_equal(tilt, m.tilt)
                o, u = beam_origin_and_direction(pan, tilt, m.steps, scene.robot, scene.h0)
                assert np.allclose(o, m.origin, rtol=0, atol=1e-12) and np.allclose(u, m.direction, rtol=0, atol=1e-12)
                period = d.urg.revolution_period_s(t["scan_index"])
                r, box = scene.raycast(o, u, t["t_start"] + period / 2, MAX_RANGE_M * 1.2, return_box=True)
                assert np.array_equal(np.where(np.isfinite(r), r, np.nan), m.range_m, equal_nan=True)
                assert np.array_equal(box, m.surface)
                assert np.all(np.isnan(m.range_m) == (m.surface < 0))
                mm = np.where(np.isfinite(m.range_m), np.rint(m.range_m * 1000), 0)
                ok = (mm >= 20) & (mm <= 5600)
                per_step = np.where(ok, mm, 0).astype(np.int64)
                assert np.array_equal(cluster_values(per_step, cluster), np.asarray(s.values))
                if cluster == 1:
                    assert abs(math.degrees(m.tilt[-1] - m.tilt[0])) > 1.0     # the tilt moved


def truth_beams_over_the_bus(bus, tmp_path, *devsim_args):
    L = bus.listen({"LASER_SCAN": laser_scan_t, "SIM_TRUTH": sim_scan_truth_t})
    sim, laser, _ = spawn_devsim(bus, tmp_path, "--noise-scale", "0", *devsim_args, ptu=False)
    spawn_laser_driver(bus, laser)
    L.wait_for("LASER_SCAN", timeout=20, count=5)
    scans = list(L.messages["LASER_SCAN"])
    time.sleep(0.3)       # a frame's truth follows it by its serial jitter + 2 ms (main.py)
    return scans, list(L.messages["SIM_TRUTH"])


def test_sim_truth_carries_every_beam_over_the_bus(bus, tmp_path):
    scans, truths = truth_beams_over_the_bus(bus, tmp_path)
    scene = Scene.load(OFFICE)
    by_stamp = {t.device_timestamp_raw: t for t in truths}
    matched = [(s, by_stamp[s.device_timestamp_raw]) for s in scans if s.device_timestamp_raw in by_stamp]
    assert len(matched) >= 4
    for s, t in matched:
        assert (t.nbeams, t.first_step) == (682, 44)
        o = np.asarray(t.origin, float)
        u = np.asarray(t.direction, float)
        r = np.asarray(t.range_m, float)
        box = np.asarray(t.surface_id)
        assert o.shape == (682, 3) and u.shape == (682, 3) and len(r) == len(box) == 682
        assert np.allclose(np.linalg.norm(u, axis=1), 1.0, atol=1e-6)
        assert np.all(np.isnan(r) == (box < 0)) and box.max() < len(scene.boxes)
        got = np.asarray(s.ranges_mm, float)
        valid = got >= 20
        assert valid.sum() > 400
        assert np.all(np.abs(got[valid] - r[valid] * 1000) <= 0.5 + 1e-3)   # rounded, noise off
        hit = np.isfinite(r)
        ends = o[hit] + u[hit] * r[hit, None]
        # each ray ends on the surface of the box reported for it
        for b in np.unique(box[hit]):
            q = np.abs(scene.boxes[b].to_local(ends[box[hit] == b])) - scene.boxes[b].half
            assert np.abs(q.max(axis=1)).max() < 1e-5, scene.boxes[b].name


def test_no_truth_beams_leaves_the_scan_timing_only(bus, tmp_path):
    scans, truths = truth_beams_over_the_bus(bus, tmp_path, "--no-truth-beams")
    assert truths and all(t.nbeams == 0 and not t.origin and t.first_step == 44 for t in truths)
    assert {s.device_timestamp_raw for s in scans} <= {t.device_timestamp_raw for t in truths}


# ------------------------------------------------------------------ direct mode
def test_direct_mode_revolutions_jitter_and_the_points_stay_true():
    scene = Scene.load(OFFICE)
    scans = list(direct.sweep_scans(scene, -40.0, -30.0, 0.5, 0.0, 0.0, np.random.default_rng(0),
                                    continuous=True, clock_drift_ppm=40.0, period_jitter_ms=0.2,
                                    period_rng=np.random.default_rng(1), period_lock_revs=10.0))
    starts = np.array([s[0] for s in scans])
    gaps = np.diff(starts) * 1000
    assert gaps.std() > 0.05 and abs(gaps.mean() - 100 / (1 + 40e-6)) < 0.3
    for ts, pts, origins, var, dt in scans[::5]:
        assert scene.distance_to_surfaces(pts).max() < 1e-5
        assert np.all(np.diff(dt) > 0)
