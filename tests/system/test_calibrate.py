"""Calibration of a mis-mounted rig (docs/calibration.md, issue 24).

- the scene's mount deviations: read, checked, and applied by the simulator's own geometry
  (tiltmap.scene), which the calibrated model (tiltmap.calibrate.place, the equations sync applies)
  must reproduce exactly at the deviations' effective values;
- the estimate from an up and a down sweep (devsim's direct mode: its stepper, mirror timing,
  clock drift and range noise) on the office and random rooms 0-4, judged against each scene's true
  deviations, which nothing in the estimate reads; the corridor's undetermined parameters;
- calibration files: refused whole when malformed or absurd (Python's reader, tiltmap run, sync);
  sync's calibrated chain against the scene's plain rotations on a replayed log.
The rooms' deviations are drawn per room from a fixed seed; nothing was tuned on rooms 0-4 after
they became these tests (tune on seeds >= 1000)."""
from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "unit"))  # test_sync_common
from test_sync_common import REPO, cloud_xyz, spawn_sync, sync_binary, wait_ready
from tiltmap import calibrate as cal
from tiltmap import lcmlog, paths, rooms
from tiltmap.scene import Mount, Scene, SceneError, beam_origin_and_direction
from tiltmap_lcm import heartbeat_t, laser_scan_t, point_cloud_t

TILTMAP = [str(REPO / "tiltmap")]
SYNC_LOG = REPO / "tests" / "data" / "sync_sweep.lcmlog"


def deviations(seed: int) -> dict:
    """Random deviations within the issue's bounds: angles ±2°, offsets ±15 mm, encoder zero ±0.5°,
    clock offset ±25 ms."""
    rng = np.random.default_rng([seed, 24])
    return {"laser_rpy_deg": [round(float(x), 3) for x in rng.uniform(-2, 2, 3)],
            "laser_offset_mm": [round(float(x), 2) for x in rng.uniform(-15, 15, 3)],
            "tilt_zero_deg": round(float(rng.uniform(-0.5, 0.5)), 3),
            "laser_time_offset_ms": round(float(rng.uniform(-25, 25)), 2)}


def scene_data(name) -> dict:
    if isinstance(name, int):
        return rooms.generate(name)
    return json.loads((paths.SCENES / f"{name}.json").read_text())


def point_rms(scene: Scene, sweeps, theta) -> float:
    p = np.vstack([cal.place(s, theta)[::5] for s in sweeps])
    return float(np.sqrt(np.mean(scene.distance_to_surfaces(p) ** 2)))


# ------------------------------------------------------------------------- the scene's mount
def test_mount_fields_default_to_the_nominal_rig_and_are_checked():
    data = scene_data("office")
    assert Scene.from_dict(data).mount == Mount() and Mount().nominal
    data["mount"].update(deviations(1))
    m = Scene.from_dict(data).mount
    assert not m.nominal and m.laser_time_offset == pytest.approx(data["mount"]["laser_time_offset_ms"] * 1e-3)
    assert m.as_fields()["laser_rpy_deg"] == pytest.approx(data["mount"]["laser_rpy_deg"])
    for key, bad in (("laser_offset_mm", [1, 2]), ("laser_rpy_deg", "0,0,0"), ("tilt_zero_deg", float("nan")),
                     ("laser_time_offset_ms", True), ("pan_zero_deg", [0.1])):
        broken = scene_data("office")
        broken["mount"][key] = bad
        with pytest.raises(SceneError, match=f"mount.{key}"):
            Scene.from_dict(broken)


def test_nominal_mount_leaves_the_beams_as_they_were():
    steps = np.arange(44, 726)
    o0, d0 = beam_origin_and_direction(0.3, -0.2, steps, (2.0, 3.0, 0.1), 1.0)
    o1, d1 = beam_origin_and_direction(0.3, -0.2, steps, (2.0, 3.0, 0.1), 1.0, mount=Mount())
    assert o0.tobytes() == o1.tobytes() and d0.tobytes() == d1.tobytes()
    # encoder zeros and clock offset act on the pan/tilt the readings saw, not on the bracket
    only_time = Mount(tilt_zero=0.01, laser_time_offset=0.02)
    o2, d2 = beam_origin_and_direction(0.3, -0.2, steps, (2.0, 3.0, 0.1), 1.0, mount=only_time)
    assert o0.tobytes() == o2.tobytes() and d0.tobytes() == d2.tobytes()
    pan, tilt = only_time.true_pan_tilt(lambda t: (np.zeros(len(t)), 0.1 * np.asarray(t)))(np.array([1.0, 2.0]))
    assert tilt == pytest.approx([0.1 * 1.02 + 0.01, 0.1 * 2.02 + 0.01])


def test_the_emulated_laser_takes_the_mount():
    """devsim's device mode (physics.LaserPhysics) places its beams from the laser's true pose on the
    bracket, as the direct mode does."""
    from tiltmap.devsim.physics import LaserPhysics
    data = scene_data("office")
    data["mount"].update(deviations(2))
    scene = Scene.from_dict(data)
    nominal = LaserPhysics(Scene.from_dict(scene_data("office")), lambda t: (0 * t, 0 * t), noise_scale=0)
    mis = LaserPhysics(scene, lambda t: (0 * t, 0 * t), noise_scale=0)
    a, b = nominal.measure_beams(0.0, 0.1), mis.measure_beams(0.0, 0.1)
    o, d = beam_origin_and_direction(0.0, 0.0, b.steps, scene.robot, scene.h0, False, scene.mount)
    assert np.allclose(b.origin, o) and np.allclose(b.direction, d)
    assert np.degrees(np.arccos(np.clip(np.sum(a.direction * b.direction, axis=1), -1, 1))).max() > 0.5


def test_calibrated_model_at_the_effective_truth_reproduces_the_simulator():
    """The simulator's plain rotations with the true mount (pitch and encoder zero apart) and the
    calibrated model with the identifiable combinations (pitch 0, effective tilt zero, the offset
    turned with it) place every reading at the same point: the combinations are exact.  (Only the
    clock offset is linearised, tilt + speed·offset: exact at the sweeps' constant speeds, a
    fraction of a millimetre where the tilt starts or stops within the offset.)"""
    data = scene_data(3)
    data["mount"].update(deviations(7))
    scene = Scene.from_dict(data)
    sweeps = cal.simulate(scene, noise_scale=0, seed=3)
    truth = cal.effective_truth(scene.mount)
    for s in sweeps:
        d = scene.distance_to_surfaces(cal.place(s, truth)[::3])
        assert np.percentile(d, 99) < 1e-6 and d.max() < 2e-3, (np.percentile(d, 99), d.max())
        assert np.sqrt(np.mean(scene.distance_to_surfaces(cal.place(s, 0 * truth)[::3]) ** 2)) > 0.005


@pytest.mark.parametrize("pan_offset, rank", [(0.0, 6), (90.0, 7)])
def test_rank_check_of_what_a_room_can_determine(pan_offset, rank):
    """Nine physical deviations, and the motions of the whole map no room reveals projected out:
    one pan leaves three directions free (pan zero; pitch against encoder zero; the sideways
    offset), a second pan fixes the sideways offset (docs/calibration.md)."""
    sweeps = cal.simulate(Scene.load(paths.SCENES / "office.json"), down_pan_deg=pan_offset, noise_scale=0, seed=1)
    sv, vt = cal.identifiability(sweeps, n=1500)
    assert int((sv > 1e-3 * sv[0]).sum()) == rank, sv
    null = vt[sv <= 1e-3 * sv[0]]
    k = {n: i for i, n in enumerate(cal.PHYSICAL)}
    # pitch and encoder zero move together in the null space: only their difference is seen
    assert np.allclose(null[:, k["pitch_deg"]], null[:, k["tilt_zero_deg"]], atol=1e-3)
    assert np.linalg.norm(null[:, k["pan_zero_deg"]]) > 0.9
    assert (np.linalg.norm(null[:, k["dy_mm"]]) > 0.9) == (pan_offset == 0)


# ---------------------------------------------------------------------------------- the estimate
ROOMS = ["office", 0, 1, 2, 3, 4]


@pytest.fixture(scope="module")
def estimates():
    """Each room with its deviations, estimated once for the tests below (about 5 s a room)."""
    out = {}
    for name in ROOMS + ["corridor"]:
        base = scene_data(name)
        seed = name if isinstance(name, int) else {"office": 100, "corridor": 200}[name]
        data = json.loads(json.dumps(base))
        data["mount"].update(deviations(seed + 1000))
        scene, perfect = Scene.from_dict(data), Scene.from_dict(base)
        sweeps = cal.simulate(scene, seed=seed)
        t0 = time.monotonic()
        res = cal.estimate(sweeps, seed=seed)
        elapsed = time.monotonic() - t0
        truth = cal.effective_truth(scene.mount)
        figures = {"perfect": point_rms(perfect, cal.simulate(perfect, seed=seed), np.zeros(len(cal.PARAMS))),
                   "before": point_rms(scene, sweeps, np.zeros(len(cal.PARAMS))),
                   "after": point_rms(scene, sweeps, res.theta), "seconds": elapsed}
        out[name] = (scene, res, truth, figures)
        err = (res.theta - truth) / cal.TO_SI
        print(f"{name}: " + ", ".join(f"{n} {t / u:.3f}->{v / u:.3f}{'' if d else ' (undetermined)'}"
                                      for n, t, v, u, d in zip(cal.PARAMS, truth, res.theta, cal.TO_SI, res.determined))
              + f"; error {np.round(err, 3)}; point RMS perfect {figures['perfect'] * 1e3:.1f} mm, uncalibrated "
              f"{figures['before'] * 1e3:.1f} mm, calibrated {figures['after'] * 1e3:.1f} mm; {elapsed:.1f} s")
    return out


@pytest.mark.parametrize("name", ROOMS)
def test_identifiable_parameters_of_every_room(estimates, name):
    scene, res, truth, fig = estimates[name]
    err = np.abs(res.theta - truth) / cal.TO_SI
    roll, yaw, tilt, dx, dy, dz, clock = range(7)
    assert res.floor, "no floor found"
    assert res.determined[[roll, tilt, clock]].all(), res.determined
    assert err[clock] <= 2.0, err            # the 2 ms
    assert err[roll] <= 0.1 and err[tilt] <= 0.1, err   # the 0.1°
    assert not res.determined[dy]            # one pan: the sideways offset moves the whole map
    # the uncertainty is honest: no determined parameter is off by more than 4 of its sigmas,
    # yaw and the offsets apart (their bias: docs/calibration.md)
    sd = res.sigma / cal.TO_SI
    ok = res.determined.copy()
    ok[[yaw, dx, dz]] = False
    assert (err[ok] <= 4 * sd[ok] + np.array([0.02, 0.02, 0.02, 1, 1, 1, 0.3])[ok]).all(), (err, sd)


@pytest.mark.parametrize("name", ROOMS)
def test_the_calibrated_map_is_as_good_as_a_perfect_rig(estimates, name):
    _, res, _, fig = estimates[name]
    assert fig["after"] <= 1.5 * fig["perfect"], fig
    assert fig["after"] < fig["before"], fig
    assert res.offset_after < res.offset_before      # the up and down sweeps agree better
    # (the estimate's time is printed, not asserted: 5 s a room alone, 34-52 s under make test's load)


def test_corridor_reports_what_it_cannot_determine(estimates):
    _, res, _, fig = estimates["corridor"]
    assert fig["after"] <= 1.5 * fig["perfect"] and fig["after"] < fig["before"], fig
    doc = cal.calibration_dict(res, "corridor")
    assert "laser_offset_mm[1]" in doc["undetermined"] and "pan_zero_deg" in doc["undetermined"]
    for i, n in enumerate(cal.PARAMS):
        if not res.determined[i]:
            assert res.theta[i] == 0 and math.isnan(res.sigma[i]), n      # left at the nominal value
    assert doc["laser_offset_mm"]["value"][1] == 0 and doc["laser_offset_mm"]["sigma"][1] is None


def test_a_room_without_planes_enough_is_refused(tmp_path):
    data = {"robot": {"x": 0, "y": 0}, "mount": {"h0": 1.0},
            "boxes": [{"center": [0, 0, -0.05], "size": [12, 12, 0.1], "label": "floor"}]}
    path = tmp_path / "floor_only.json"
    path.write_text(json.dumps(data))
    with pytest.raises(cal.CalibrationError, match="planes"):
        cal.estimate(cal.simulate(Scene.load(path), seed=1))
    r = subprocess.run(TILTMAP + ["calibrate", "--scene", str(path), "--out", str(tmp_path / "out")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "tiltmap calibrate:" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_calibrate_command_writes_the_file_sync_reads(tmp_path):
    data = scene_data(1)
    data["mount"].update(deviations(5))
    scene_path = tmp_path / "room.json"
    scene_path.write_text(json.dumps(data))
    out = tmp_path / "cal"
    r = subprocess.run(TILTMAP + ["calibrate", "--scene", str(scene_path), "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "undetermined" in r.stdout and "point error against the scene" in r.stdout
    doc = json.loads((out / "calibration.json").read_text())
    for key in ("laser_rpy_deg", "laser_offset_mm", "effective_tilt_zero_deg", "laser_time_offset_ms",
                "tilt_zero_deg", "pan_zero_deg"):
        assert "value" in doc[key] and "sigma" in doc[key]
    assert "laser_rpy_deg[1]" in doc["undetermined"]
    assert doc["figures"]["point_error_rms_mm"]["after"] < doc["figures"]["point_error_rms_mm"]["before"]
    assert (out / "section.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    loaded = cal.load_calibration(out / "calibration.json")
    assert loaded["laser_time_offset_ms"] == doc["laser_time_offset_ms"]["value"]
    # the same readings again from the file: the same estimate
    r2 = subprocess.run(TILTMAP + ["calibrate", "--log", str(out / "readings.npz"), "--out", str(tmp_path / "again")],
                        capture_output=True, text=True, timeout=120)
    assert r2.returncode == 0, r2.stderr
    again = json.loads((tmp_path / "again" / "calibration.json").read_text())
    assert again["laser_rpy_deg"] == doc["laser_rpy_deg"] and again["undetermined"] == doc["undetermined"]
    # sync takes it (--help: it reads and checks its configuration, then exits)
    if sync_binary().exists():
        ok = subprocess.run([str(sync_binary()), "--calibration", str(out / "calibration.json"), "--help"],
                            capture_output=True, text=True, timeout=30)
        assert ok.returncode == 0, ok.stderr


def test_calibrate_from_a_recorded_log_of_a_perfect_rig(tmp_path):
    """`--log` on an lcm-logger file: an up sweep (0.5° a revolution) and a down sweep (1°) of the
    office made without devsim (the shared move model, the scene's geometry, exact ranges), read
    back as sync times and places them: a perfect rig calibrates to nothing."""
    from test_sync_common import synth_sweep_events, write_lcmlog

    scene = Scene.load(paths.SCENES / "office.json")
    up = synth_sweep_events(scene, -45.0, 15.0, 0.5)
    t_down = max(u for u, _, _ in up) + 500_000
    down = synth_sweep_events(scene, 15.0, -45.0, 1.0, t_start_us=t_down)
    log = tmp_path / "sweeps.lcmlog"
    write_lcmlog(log, up + down)
    r = subprocess.run(TILTMAP + ["calibrate", "--log", str(log), "--h0", "1.0", "--out", str(tmp_path / "cal")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "cal" / "calibration.json").read_text())
    assert max(abs(v) for v in doc["laser_rpy_deg"]["value"]) < 0.02, doc["laser_rpy_deg"]
    assert abs(doc["effective_tilt_zero_deg"]["value"]) < 0.02, doc["effective_tilt_zero_deg"]
    assert abs(doc["laser_time_offset_ms"]["value"]) < 0.5, doc["laser_time_offset_ms"]
    assert max(abs(v) for v in doc["laser_offset_mm"]["value"]) < 2.0, doc["laser_offset_mm"]
    # a log without two sweeps says so
    one = tmp_path / "one.lcmlog"
    write_lcmlog(one, up)
    r = subprocess.run(TILTMAP + ["calibrate", "--log", str(one), "--out", str(tmp_path / "cal1")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "an up and a down tilt sweep" in r.stderr, r.stderr


def test_hardware_options_that_do_not_go_together_are_refused(tmp_path):
    """Refused before anything starts, with what is wrong: --pan-offset with --hardware (its sweeps
    share one pan), --config without --hardware."""
    for args, words in ((["--hardware", "--pan-offset", "30"], "--pan-offset is not there with --hardware"),
                        (["--log", "x.lcmlog", "--config", "hw.toml"], "--config goes with --hardware")):
        r = subprocess.run(TILTMAP + ["calibrate", *args, "--out", str(tmp_path / "cal")], capture_output=True,
                           text=True, timeout=60)
        assert r.returncode == 2 and words in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert not (tmp_path / "cal").exists()


def test_hardware_sweeps_the_devices_then_calibrates(tmp_path, bus):
    """`--hardware` on the path a robot takes: devsim as the two devices on their ptys (the office,
    the laser rolled 1.2° on its bracket, on its own bus: on the robot nothing simulates), `tiltmap
    probe --write` finds them, then `tiltmap calibrate --hardware --config FILE` sweeps up and down
    through the real drivers and sync and estimates the rig from that run's log."""
    from tiltmap.devsim.testing import spawn_devsim
    from tiltmap.testbus import Bus

    data = json.loads((paths.SCENES / "office.json").read_text())
    data["mount"]["laser_rpy_deg"] = [1.2, 0.0, 0.0]
    scene = tmp_path / "office-rolled.json"
    scene.write_text(json.dumps(data))
    devbus = Bus(tmp_path / "devbus")
    (tmp_path / "dev").mkdir()
    try:
        _, laser, ptu = spawn_devsim(devbus, tmp_path / "dev", "--realistic", "--seed", "2", scene=scene)
        hw = tmp_path / "hw.toml"
        r = subprocess.run([sys.executable, "-m", "tiltmap.cli", "probe", "--no-scan", "--port", str(laser),
                            "--port", str(ptu), "--write", str(hw)], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stdout + r.stderr
        out = tmp_path / "cal"
        r = subprocess.run(TILTMAP + ["calibrate", "--hardware", "--config", str(hw), "--h0", "1.0",
                                      "--out", str(out)], env=bus.env | {"TILTMAP_RUN_LCM_URL": bus.url},
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, f"{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    finally:
        devbus.close()
    assert (out / "run" / "bus.lcmlog").is_file() and (out / "run" / "summary.json").is_file()
    doc = json.loads((out / "calibration.json").read_text())
    assert doc["laser_rpy_deg"]["value"][0] == pytest.approx(1.2, abs=0.1), doc["laser_rpy_deg"]
    assert abs(doc["effective_tilt_zero_deg"]["value"]) < 0.1, doc["effective_tilt_zero_deg"]
    assert "hardware" in doc["source"], doc["source"]
    print(r.stdout[-1500:])


# ------------------------------------------------------------------------------ calibration files
BAD_FILES = {
    "thirty_degrees.json": ('{"laser_rpy_deg": {"value": [30, 0, 0]}}', "beyond"),
    "not_json.json": ('{"laser_rpy_deg": {"value": [1, 2', "not valid JSON"),
    "short.json": ('{"laser_offset_mm": {"value": [1, 2]}}', "list of 3"),
    "bare.json": ('{"laser_time_offset_ms": 12}', "object with a"),
    "huge_clock.json": ('{"laser_time_offset_ms": {"value": 400}}', "beyond"),
}


@pytest.mark.parametrize("name", sorted(BAD_FILES))
def test_bad_calibration_files_are_refused_whole(tmp_path, name):
    text, words = BAD_FILES[name]
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(cal.CalibrationError, match=words):
        cal.load_calibration(path)
    if sync_binary().exists():
        r = subprocess.run([str(sync_binary()), "--config", str(REPO / "services/sync/sync.toml"),
                            "--calibration", str(path)], capture_output=True, text=True, timeout=30)
        assert r.returncode == 2 and words in r.stderr and str(path) in r.stderr, r.stderr
    r = subprocess.run(TILTMAP + ["run", "--scene", str(paths.SCENES / "office.json"), "--out", str(tmp_path / "o"),
                                  "--calibration", str(path)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and words in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "o" / "bus.lcmlog").exists()      # nothing started


@pytest.mark.skipif(not sync_binary().exists(), reason="tiltmap-sync not built")
def test_sync_applies_a_calibration_as_the_scene_geometry_does(bus, tmp_path):
    """A recorded sweep through sync with a calibration lands where the scene's plain rotations put
    the beams of a rig with those deviations (pitch and encoder zero included, not combined)."""
    fields = {"laser_rpy_deg": [0.7, -0.9, 1.3], "laser_offset_mm": [6.0, -4.0, 9.0], "tilt_zero_deg": 0.2,
              "effective_tilt_zero_deg": 0.15, "pan_zero_deg": 0.4, "laser_time_offset_ms": 12.5}
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps({k: {"value": v} for k, v in fields.items()}))
    lis = bus.listen({"POINTS": point_cloud_t, "HEARTBEAT": heartbeat_t})
    p = spawn_sync(bus, "robot_laser_height=1000", f"calibration={path}", name="sync_cal")
    wait_ready(bus, lis, p)
    nscans = len(lcmlog.decode_all(SYNC_LOG, "LASER_SCAN", laser_scan_t))
    subprocess.run([str(REPO / ".venv/bin/lcm-logplayer"), "-s", "2", "-l", bus.url, str(SYNC_LOG)], check=True,
                   timeout=60, stdout=subprocess.DEVNULL)
    lis.wait_for("POINTS", lambda m: True, timeout=5, count=max(1, nscans - 5))
    time.sleep(1.0)
    bus.stop(p)
    log = cal.LogReadings(SYNC_LOG)
    mount = Mount(tuple(v * 1e-3 for v in fields["laser_offset_mm"]),
                  tuple(math.radians(v) for v in fields["laser_rpy_deg"]))
    scans = {sc.seq: sc for sc in log.scans}
    checked = 0
    for msg in lis.messages["POINTS"]:
        s = log.scan(scans[msg.scan_seq], 1.0, log.pose, fields["laser_time_offset_ms"] * 1e-3)
        tilt = s.tilt + math.radians(fields["tilt_zero_deg"] + fields["effective_tilt_zero_deg"])
        pan = s.pan - log.pose[2] + math.radians(fields["pan_zero_deg"])
        steps = np.rint(s.angle * 1024 / (2 * math.pi) + 384).astype(int)
        o, d = beam_origin_and_direction(pan, tilt, steps, log.pose, 1.0, mount=mount)
        want = o + d * s.range_m[:, None]
        got = cloud_xyz(msg)
        assert got.shape == want.shape
        assert np.abs(got - want).max() < 2e-4, np.abs(got - want).max()   # float32 points
        checked += len(got)
    assert checked > 5000
