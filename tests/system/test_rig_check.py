"""The rig check of every run (tiltmap.rig_check, docs/calibration.md "The check on every run").

- through the whole pipeline on the emulated devices (`tiltmap run --return-inc`; devsim's
  realistic world: its noise, clock drift and PTU command latency), an up sweep at 5°/s and a
  down sweep at 30°/s: a perfectly
  mounted rig passes; a rig with a clock offset of -25 ms and the laser rolled 1.5° on its bracket
  is warned about (the sweeps' disagreement from the clock, the floor's lean from the roll), on the
  terminal and in summary.json;
- `tiltmap run` as it is (one up sweep) says the disagreement was not measured, and why;
- on synthetic sweeps (no bus): a known turn between the sweeps is found with its sign, and odd
  input (nothing, NaNs, wrong shapes) gives reasons, never an exception.
About 90 s, most of it the three runs."""
from __future__ import annotations

import json
import math
import subprocess

import numpy as np
import pytest

from tiltmap import paths, rig_check
from tiltmap.scene import Scene, synthetic_sweep
from tiltmap.testbus import fresh_url

OFFICE = paths.SCENES / "office.json"
UP_INC, DOWN_INC = 0.5, 3.0          # degrees a revolution at 10 Hz: 5°/s up, 30°/s down


def run_up_and_down(out, scene_path, noise_scale=1.0) -> subprocess.CompletedProcess:
    """`tiltmap run` on its own bus with an up sweep and then a down sweep (--return-inc)."""
    return subprocess.run([str(paths.REPO / "tiltmap"), "run", "--scene", str(scene_path), "--out", str(out),
                           "--noise-scale", str(noise_scale), "--tilt-inc", str(UP_INC), "--return-inc", str(DOWN_INC),
                           "--lcm-url", fresh_url()], stdin=subprocess.DEVNULL, capture_output=True, text=True,
                          timeout=600)


def up_and_down(tmp_path_factory, name, mount):
    tmp = tmp_path_factory.mktemp(name)
    data = json.loads(OFFICE.read_text())
    data["mount"].update(mount)
    scene_path = tmp / "scene.json"
    scene_path.write_text(json.dumps(data))
    return tmp / "out", scene_path


def run_and_read(out, scene):
    """The run's summary.json and what it wrote on stderr."""
    r = run_up_and_down(out, scene)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads((out / "summary.json").read_text()), r.stderr


@pytest.fixture(scope="module")
def nominal_run(tmp_path_factory):
    return run_and_read(*up_and_down(tmp_path_factory, "nominal", {}))


@pytest.fixture(scope="module")
def mismounted_run(tmp_path_factory):
    return run_and_read(*up_and_down(tmp_path_factory, "mismounted", {"laser_time_offset_ms": -25.0,
                                                                      "laser_rpy_deg": [1.5, 0.0, 0.0]}))


def test_a_perfect_rig_passes(nominal_run):
    summary, stderr = nominal_run
    rc = summary["rig_check"]
    ud = rc["updown"]
    print(json.dumps(rc, indent=1))
    assert rc["verdict"] == "ok" and "warning" not in stderr, rc["message"]
    assert rc["sweeps"]["up"]["sweeps"] == 1 and rc["sweeps"]["down"]["sweeps"] == 1
    assert rc["sweeps"]["up"]["speed_deg_s"] == pytest.approx(5.0, abs=0.1)
    assert rc["sweeps"]["down"]["speed_deg_s"] == pytest.approx(30.0, abs=0.5)
    assert not ud["exceeds"] and ud["disagreement_mm"] < 0.85 * ud["threshold_mm"], ud
    # 2σ of the noise across the floor (σ(range)·|n·beam| ≈ 1 % of the sensor's height) and the ceiling
    assert 15 < ud["threshold_mm"] < 35, ud
    assert ud["points_compared"] > 2000 and ud["cells"] > 100, ud
    # what is left is the PTU's command latency (5-15 ms in the realistic world), seen as a clock offset
    assert -20 < ud["as_clock_offset_ms"] < 0, ud
    fl = rc["floor"]
    assert fl["tilt_deg"] < 0.3 and not fl["leans"], fl
    assert fl["rms_mm"] < 1.3 * fl["noise_rms_mm"], fl      # flat within the noise
    assert rc["seconds"] < 2.0, rc["seconds"]


def test_a_mismounted_rig_is_warned_about(mismounted_run):
    summary, stderr = mismounted_run
    rc = summary["rig_check"]
    ud, fl = rc["updown"], rc["floor"]
    print(json.dumps(rc, indent=1))
    assert rc["verdict"] == "warning", rc
    assert ud["exceeds"] and ud["disagreement_mm"] > 1.2 * ud["threshold_mm"], ud
    # the clock offset (plus the PTU's latency), found again from the sweeps' turn alone
    assert -45 < ud["as_clock_offset_ms"] < -25, ud
    assert ud["down_vs_up_tilt_deg"] < -0.7, ud
    # the roll does not separate the sweeps; it tilts the floor
    assert fl["leans"] and 1.0 < fl["tilt_deg"] < 1.8, fl
    lines = [ln for ln in stderr.splitlines() if "warning: rig check" in ln]
    assert len(lines) == 1, stderr[-3000:]
    assert lines[0].startswith("tiltmap run: warning: rig check:") and "tiltmap calibrate" in lines[0]
    assert "disagree" in lines[0] and "floor leans" in lines[0], lines[0]
    assert rc["seconds"] < 2.0, rc["seconds"]


def test_tiltmap_run_sweeping_one_way_says_so(tmp_path):
    out = tmp_path / "out"
    r = subprocess.run([str(paths.REPO / "tiltmap"), "run", "--scene", str(OFFICE), "--out", str(out),
                        "--lcm-url", fresh_url()], capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-3000:]
    rc = json.loads((out / "summary.json").read_text())["rig_check"]
    assert rc["updown"] is None and rc["verdict"] == "not checked", rc
    assert "only up sweeps" in rc["updown_reason"], rc["updown_reason"]
    assert rc["sweeps"]["up"]["sweeps"] == 1 and rc["sweeps"]["down"]["sweeps"] == 0
    # the move to the sweep's start (0° down to -45° at 30°/s) is not a sweep
    assert rc["sweeps"]["outside"] > 0
    assert rc["floor"]["tilt_deg"] < 0.3
    assert "warning: rig check" not in r.stderr


# ------------------------------------------------------------------------------ synthetic sweeps
def synthetic_pair(turn_deg: float, noise_scale: float = 0.0):
    """An up sweep (0.5° a revolution) and a down sweep (1.5°) of the office, stop and go, the down
    sweep's points and origins turned nose-up by turn_deg about the tilt axis (the map a rig whose
    two sweeps disagree in tilt makes).  Returns points.npz-like arrays and the directions."""
    scene = Scene.load(OFFICE)
    up = synthetic_sweep(scene, -45.0, 15.0, 0.5, noise_scale=noise_scale, seed=1)
    down = synthetic_sweep(scene, 15.0, -45.0, -1.5, noise_scale=noise_scale, seed=2)
    axis_point = np.array([scene.robot[0], scene.robot[1], scene.h0])
    # nose-up about the tilt axis: heading x, a turn about -y
    c, s = math.cos(math.radians(turn_deg)), math.sin(math.radians(turn_deg))
    turn = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])
    xyz, origin, t, direction = [], [], [], []
    for k, sc in enumerate(up + down):
        p, o = sc["points"], sc["origins"]
        if k >= len(up):
            p, o = (p - axis_point) @ turn.T + axis_point, (o - axis_point) @ turn.T + axis_point
        xyz.append(p)
        origin.append(o)
        t.append(np.full(len(p), 0.1 * k))
        direction.append(np.full(len(p), rig_check.UP if k < len(up) else rig_check.DOWN))
    points = {"xyz": np.vstack(xyz).astype(np.float32), "origin": np.vstack(origin).astype(np.float32),
              "t": np.concatenate(t)}
    return points, np.concatenate(direction)


def test_a_turn_between_the_sweeps_is_measured_with_its_sign():
    points, direction = synthetic_pair(0.0)
    same = rig_check.check(points, direction, noise_scale=0.0)
    assert same["verdict"] == "ok" and same["updown"]["disagreement_mm"] < 1.0, same
    assert same["updown"]["threshold_mm"] == pytest.approx(rig_check.THRESHOLD_FLOOR_M * 1e3)
    assert same["floor"]["tilt_deg"] < 0.01 and same["floor"]["rms_mm"] < 1.0, same["floor"]
    points, direction = synthetic_pair(0.8)
    turned = rig_check.check(points, direction, noise_scale=0.0)
    assert turned["verdict"] == "warning" and turned["updown"]["exceeds"], turned
    assert turned["updown"]["down_vs_up_tilt_deg"] == pytest.approx(0.8, abs=0.05), turned["updown"]
    points, direction = synthetic_pair(-0.8)
    assert rig_check.check(points, direction, 0.0)["updown"]["down_vs_up_tilt_deg"] == pytest.approx(-0.8, abs=0.05)


def test_the_threshold_follows_the_noise():
    quiet = rig_check.check(*synthetic_pair(0.0, noise_scale=1.0), noise_scale=1.0)
    assert quiet["verdict"] == "ok" and quiet["updown"]["ratio"] < 0.7, quiet["updown"]
    loud = rig_check.check(*synthetic_pair(1.5, noise_scale=1.0), noise_scale=1.0)
    assert loud["verdict"] == "warning" and loud["updown"]["ratio"] > 1.2, loud["updown"]
    # NaNs among the points change nothing but the count
    points, direction = synthetic_pair(1.5, noise_scale=1.0)
    points["xyz"][::7] = np.nan
    points["origin"][3::11] = np.inf
    holes = rig_check.check(points, direction, noise_scale=1.0)
    assert holes["verdict"] == "warning" and holes["updown"]["ratio"] > 1.2, holes["updown"]


@pytest.mark.parametrize("case", ["empty", "few", "nan", "shapes", "directions", "one_way", "no_direction",
                                  "garbage", "bad_scale"])
def test_odd_input_gives_reasons_not_exceptions(case):
    rng = np.random.default_rng(3)
    xyz = rng.uniform(0, 5, (3000, 3))
    origin = np.tile([2.0, 3.0, 1.1], (3000, 1))
    direction = np.where(np.arange(3000) < 1500, 1, -1)
    kwargs = {}
    if case == "empty":
        points, direction = {}, None
    elif case == "few":
        points, direction = {"xyz": xyz[:5], "origin": origin[:5]}, direction[:5]
    elif case == "nan":
        points = {"xyz": np.full((3000, 3), np.nan), "origin": origin}
    elif case == "shapes":
        points = {"xyz": xyz, "origin": origin[:10]}
    elif case == "directions":
        points, direction = {"xyz": xyz, "origin": origin}, direction[:7]
    elif case == "one_way":
        points, direction = {"xyz": xyz, "origin": origin}, np.ones(3000)
    elif case == "no_direction":
        points, direction = {"xyz": xyz, "origin": origin}, None
    elif case == "garbage":
        points = {"xyz": "not points", "origin": [[1, 2]]}
    else:
        points, kwargs = {"xyz": xyz, "origin": origin}, {"noise_scale": float("nan")}
    res = rig_check.check(points, direction, **kwargs)
    assert res["verdict"] in ("not checked", "ok", "warning")
    assert (res["updown"] is None) == bool(res["updown_reason"]), res
    assert (res["floor"] is None) == bool(res["floor_reason"]), res
    json.dumps(res)                              # goes into summary.json as it is
    if case in ("empty", "few", "nan", "shapes", "directions", "one_way", "no_direction", "garbage"):
        assert res["updown"] is None, res
    if case == "one_way":
        assert "only up sweeps" in res["updown_reason"]
    assert rig_check.warning_line(res) is None or res["verdict"] == "warning"


def test_a_run_directory_without_files_gives_reasons(tmp_path):
    res = rig_check.check_run(tmp_path)
    assert res["updown"] is None and "points.npz" in res["updown_reason"], res
    np.savez(tmp_path / "points.npz", xyz=np.zeros((4, 3)), origin=np.ones((4, 3)), scan=np.zeros(4),
             t=np.zeros(4))
    (tmp_path / "bus.lcmlog").write_bytes(b"not a log")
    res = rig_check.check_run(tmp_path)
    assert res["updown"] is None and res["updown_reason"], res
    json.dumps(res)
