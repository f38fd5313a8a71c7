"""`tiltmap characterize` (issue 20): on the emulated devices it recovers the sigma(range) and the
dropout rate devsim was configured with; a noise model file goes into devsim (`--noise-model`)
and comes back out of a characterisation; on the real URG-04LX log (tests/data/real) its
statistics give the log's error-code counts; and devsim's default error model (physics.NOISE_MODELS
["urg04lx"]) matches that log: each code's share within 30 %, the always-invalid beams +-5.

The device tests spawn devsim, so run this file through tools/netns-run."""
from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from tiltmap import characterize as ch
from tiltmap import paths, png
from tiltmap.devsim.physics import NOISE_MODELS, LaserPhysics, NoiseModel, NoiseModelError
from tiltmap.devsim.testing import DEVSIM, spawn_devsim
from tiltmap.scene import FIRST_STEP, LAST_STEP, Scene

REAL_LOG = paths.REPO / "tests" / "data" / "real" / "urg04lx_2d_breezyslam" / "exp1.dat.xz"
# tests/data/real/urg04lx_2d_breezyslam/README.md: the counts of exp1 as published with the data
REAL_COUNTS = {0: 270547, 1: 1306, 2: 413, 6: 4254, 7: 7541, 8: 263, 10: 418, 15: 180}
REAL_ALWAYS_INVALID = 79
CLI = [sys.executable, "-m", "tiltmap.cli", "characterize"]

# A small closed room around the sensor: ranges from 0.6 m (the side walls) to 3.3 m (the front
# wall), both sides of the datasheet's 1 m knee, and every beam meets a surface.
ROOM = {"name": "characterize_room", "units": "m", "robot": {"x": 0.0, "y": 0.0, "theta_deg": 0.0},
        "mount": {"h0": 1.0},
        "boxes": [{"name": n, "center": c, "size": s, "label": lab} for n, c, s, lab in (
            ("floor", [1.0, 0.0, -0.05], [4.6, 1.6, 0.1], "floor"),
            ("ceiling", [1.0, 0.0, 2.05], [4.6, 1.6, 0.1], "ceiling"),
            ("left", [1.0, 0.75, 1.0], [4.6, 0.1, 2.2], "wall"),
            ("right", [1.0, -0.75, 1.0], [4.6, 0.1, 2.2], "wall"),
            ("front", [3.25, 0.0, 1.0], [0.1, 1.6, 2.2], "wall"),
            ("back", [-1.25, 0.0, 1.0], [0.1, 1.6, 2.2], "wall"))]}


@pytest.fixture
def room(tmp_path):
    path = tmp_path / "room.json"
    path.write_text(json.dumps(ROOM))
    return path


@pytest.fixture(scope="module")
def real_summary():
    return ch.summarize([ch.step_stats(ch.read_breezyslam(REAL_LOG))], static=False)


def expected_sigma_mm(row: dict, floor_mm: float, fraction: float) -> float:
    """The configured sigma at a bin's range, with the 1 mm rounding's variance (1/12 mm^2)."""
    s = max(floor_mm, fraction * row["range_m"] * 1000.0)
    return float(np.sqrt(s * s + 1.0 / 12.0))


def check_sigma(summary: dict, floor_mm: float, fraction: float, tol: float = 0.10) -> None:
    rows = [r for r in summary["sigma_curve"] if r["beams"] >= 30]
    assert len(rows) >= 5, summary["sigma_curve"]
    assert any(r["range_m"] < 0.9 * floor_mm / fraction / 1000 for r in rows), "no bin below the knee"
    assert any(r["range_m"] > 1.5 * floor_mm / fraction / 1000 for r in rows), "no bin above the knee"
    for r in rows:
        want = expected_sigma_mm(r, floor_mm, fraction)
        assert abs(r["sigma_mm"] / want - 1) < tol, (r, want)
    fit = summary["sigma_fit"]
    assert abs(fit["floor_mm"] / floor_mm - 1) < tol, fit
    assert abs(fit["fraction"] / fraction - 1) < tol, fit


# ------------------------------------------------------------------------------ the real logs
def test_real_log_error_codes_reproduced(real_summary):
    s = real_summary
    assert s["scans"] == 756 and s["beams"] == 682
    assert {int(k): v for k, v in s["code_counts"].items()} == REAL_COUNTS
    assert s["always_invalid"]["count"] == REAL_ALWAYS_INVALID
    assert s["max_range_mm"] == 5562                       # the README's longest range
    assert s["readings"] - s["valid_readings"] == sum(REAL_COUNTS.values())


def test_real_log_through_the_command(tmp_path):
    out = tmp_path / "exp1"
    r = subprocess.run(CLI + ["--log", str(REAL_LOG), "--out", str(out)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    assert "0 x 270547, 1 x 1306, 2 x 413, 6 x 4254, 7 x 7541, 8 x 263, 10 x 418, 15 x 180" in r.stdout
    model = NoiseModel.load(out / "noise_model.json")      # what devsim --noise-model does with it
    default = NOISE_MODELS["urg04lx"]
    assert (model.end_low, model.end_high) == (default.end_low, default.end_high)
    assert png.read_png(out / "dropout_map.png").shape[1] > 682
    assert not (out / "sigma_vs_range.png").exists()      # a moving rover: no sigma


def test_default_model_is_the_real_logs(real_summary):
    """physics.NOISE_MODELS['urg04lx'] holds the figures the statistics give for the log."""
    got = ch.noise_model_from(real_summary)
    default = NOISE_MODELS["urg04lx"]
    assert abs(got.dropout_rate - default.dropout_rate) < 5e-4
    assert set(got.dropout_codes) == set(default.dropout_codes)
    for code, share in got.dropout_codes.items():
        assert abs(default.dropout_codes[code] - share) < 1e-4, code
    for code, share in got.end_codes.items():
        assert abs(default.end_codes[code] - share) < 1e-4, code
    assert (got.end_low, got.end_high) == (default.end_low, default.end_high)
    # the range noise stays the datasheet's, at which the accuracy targets are stated
    assert (default.sigma_floor_mm, default.sigma_fraction, default.sigma_table_m) == (10.0, 0.01, None)


def test_emulator_default_matches_real_statistics(room, real_summary):
    """400 revolutions of the emulated laser (in-process, its default error model) through the same
    statistics: each error code's share within 30 % of the log's, the always-invalid beams +-5."""
    scene = Scene.load(room)
    physics = LaserPhysics(scene, lambda t: (np.zeros(len(t)), np.zeros(len(t))), 1.0, 11,
                           model=NOISE_MODELS["urg04lx"])
    values = np.array([physics.measure(0.1 * k, 0.1)[0] for k in range(400)])
    sim = ch.summarize([ch.step_stats(values)], static=False)
    real = real_summary
    assert abs(sim["always_invalid"]["count"] - real["always_invalid"]["count"]) <= 5
    for code, share in real["dropout"]["shares"].items():
        got = sim["dropout"]["shares"].get(code, 0.0)
        assert abs(got / share - 1) < 0.30, (code, got, share)
    # the end beams' codes: as the log's (nearly all 0)
    def end_shares(s):
        n = sum(s["always_invalid"]["codes"].values())
        return {k: v / n for k, v in s["always_invalid"]["codes"].items()}
    assert abs(end_shares(sim)["0"] / end_shares(real)["0"] - 1) < 0.30
    assert abs(sim["dropout"]["rate"] - real["dropout"]["rate"]) < 0.02


# ------------------------------------------------------------------------------ the emulator
def test_characterize_recovers_the_emulator(bus, tmp_path, room):
    """devsim's realistic world (its default noise model) on ptys, 20 scans at each of 3 tilts,
    through the serial ports as on a real unit: sigma(range) within 10 %, the dropout rate within
    2 points, the end beams exact; the files written and readable."""
    t0 = time.monotonic()
    _, laser, ptu = spawn_devsim(bus, tmp_path, "--seed", "5", scene=room)
    run = ch.characterize_devices(str(laser), str(ptu), [-20.0, 0.0, 20.0], 20)
    summary = ch.summarize(run.stats)
    check_sigma(summary, 10.0, 0.01)
    default = NOISE_MODELS["urg04lx"]
    assert abs(summary["dropout"]["rate"] - default.dropout_rate) < 0.02, summary["dropout"]
    assert summary["always_invalid"]["low"] == default.end_low
    assert summary["always_invalid"]["high"] == default.end_high
    assert summary["no_return_share"] == 0.0                # a closed room: every beam met a wall
    assert [s.tilt_deg for s in run.stats] == [-20.0, 0.0, 20.0]
    files = ch.write_outputs(tmp_path / "out", run.stats, summary, "devsim")
    for key in ("sigma", "dropouts"):
        assert png.read_png(files[key]).ndim == 3
    lines = files["beams"].read_text().splitlines()
    assert len(lines) == 1 + 3 * (LAST_STEP - FIRST_STEP + 1)
    assert time.monotonic() - t0 < 60


def test_noise_model_round_trip(bus, tmp_path, room):
    """A model file into devsim --noise-model, `tiltmap characterize` on it: the same sigma, dropout
    rate, code mix and end beams come back out in its noise_model.json."""
    model = NoiseModel(sigma_floor_mm=20.0, sigma_fraction=0.02, dropout_rate=0.15,
                       dropout_codes={7: 0.5, 10: 0.3, 1: 0.2}, end_low=10, end_high=30,
                       end_codes={0: 1.0}, name="round trip")
    path = tmp_path / "model.json"
    path.write_text(json.dumps(model.to_dict()))
    _, laser, ptu = spawn_devsim(bus, tmp_path, "--noise-model", path, "--seed", "9", scene=room)
    out = tmp_path / "out"
    r = subprocess.run(CLI + ["--out", str(out), "--scans", "20", "--tilt-init", "-10", "--tilt-end", "10",
                              "--tilt-inc", "20", "--laser-port", str(laser), "--ptu-port", str(ptu)],
                       capture_output=True, text=True, timeout=120, env=bus.env)
    assert r.returncode == 0, r.stderr
    back = NoiseModel.load(out / "noise_model.json")
    measured = json.loads((out / "noise_model.json").read_text())["measured"]
    check_sigma(measured, 20.0, 0.02)
    assert abs(back.dropout_rate - 0.15) < 0.02
    for code, share in model.dropout_codes.items():
        assert abs(back.dropout_codes[code] / share - 1) < 0.15, back.dropout_codes
    assert (back.end_low, back.end_high) == (10, 30)
    assert back.sigma_table_m is not None and abs(back.sigma_m(3.0) * 1000 / 60.0 - 1) < 0.10


# ------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("change, words", [
    ({"format": "something"}, "format"),
    ({"version": 7}, "version"),
    ({"sigma": {"floor_mm": -1}}, "sigma.floor_mm"),
    ({"sigma": {"floor": 10}}, "sigma.floor"),
    ({"dropout": {"rate": 1.5}}, "dropout.rate"),
    ({"dropout": {"rate": 0.1, "codes": {"25": 1}}}, "error code 25"),
    ({"end_beams": {"low": 600, "high": 600}}, "exceed"),
    ({"end_beams": {"low": 2.5}}, "end_beams.low"),
    ({"sigma": {"table": [[1.0, 10.0], [0.5, 12.0]]}}, "increase"),
    ({"extra": 1}, "unknown key 'extra'"),
])
def test_bad_noise_model_named(change, words):
    data = NOISE_MODELS["urg04lx"].to_dict()
    data.update(change)
    with pytest.raises(NoiseModelError, match=words.replace(".", r"\.")):
        NoiseModel.from_dict(data, "f.json")


def test_devsim_refuses_a_bad_model_file(tmp_path, room):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    r = subprocess.run([str(DEVSIM), "--scene", str(room), "--laser-link", str(tmp_path / "l"),
                        "--noise-model", str(bad)], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "bad.json: not valid JSON" in r.stderr, r.stderr
    r = subprocess.run([str(DEVSIM), "--scene", str(room), "--emit-points", "--noise-model", "urg04lx"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "not to --emit-points" in r.stderr, r.stderr


def test_bad_input_to_the_command(tmp_path):
    log = tmp_path / "short.dat"
    log.write_text("1 2 3\n")
    r = subprocess.run(CLI + ["--log", str(log), "--out", str(tmp_path / "o")], capture_output=True, text=True,
                       timeout=30)
    assert r.returncode == 2 and "short.dat:1: 3 fields" in r.stderr, r.stderr
    r = subprocess.run(CLI + ["--out", str(tmp_path / "o"), "--laser-port", str(tmp_path / "none"),
                              "--no-ptu", "--scans", "5"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "cannot open" in r.stderr, r.stderr
    r = subprocess.run(CLI + ["--out", str(tmp_path / "o"), "--laser-port", "x", "--no-ptu", "--scans", "1"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "--scans" in r.stderr, r.stderr
    with pytest.raises(ch.CharacterizeError, match="tilt-inc"):
        ch.tilt_steps(0, 10, 0)
