"""Independent clients: MRPT's CHokuyoURG and CPtuDPerception (Debian libmrpt-hwdrivers, not our
code) against devsim.  tests/mrpt_clients/ builds the program that drives them."""
import math
import subprocess

import numpy as np
import pytest

from tiltmap import paths
from tiltmap.devsim.testing import OFFICE, spawn_devsim
from tiltmap.scene import Scene, beam_origin_and_direction, sigma_of_range

CLIENT = paths.binary("tiltmap-mrpt-clients")
RES = math.radians(46.2857 / 3600)

pytestmark = pytest.mark.skipif(not CLIENT.exists(), reason=f"{CLIENT} not built (cmake target "
                                                            "tiltmap-mrpt-clients)")


def run(args, timeout=60):
    p = subprocess.run([str(CLIENT)] + [str(a) for a in args], capture_output=True, text=True,
                       timeout=timeout)
    return p.returncode, p.stdout, p.stderr


def test_chokuyourg_reads_the_scene_within_noise(bus, tmp_path):
    sim, laser, _ = spawn_devsim(bus, tmp_path, "--noise-scale", "1", "--seed", "3", ptu=False)
    code, out, err = run(["hokuyo", laser, 5])
    assert code == 0, out + err
    scans = [line.split() for line in out.splitlines() if line.startswith("scan ")]
    assert len(scans) == 5
    scene = Scene.load(OFFICE)
    steps = np.arange(44, 726)
    o, d = beam_origin_and_direction(0.0, 0.0, steps, scene.robot, scene.h0)
    truth = scene.raycast(o, d, 0.0, 8.0)   # a return just beyond 5.6 m may be read at 5.6 - noise
    for s in scans:
        assert float(s[2]) == pytest.approx(682 * 2 * math.pi / 1024, abs=1e-3)   # aperture
        ranges = np.array(s[4:], dtype=float)
        assert len(ranges) == 682
        # MRPT's index i is step 44 + i (scans run right to left)
        ok = np.isfinite(truth) & (ranges > 0)
        # the realistic world's error model (79 end beams never valid, 5.7 % dropouts) leaves about
        # 390 of the office's beams at tilt 0 with a range
        assert ok.sum() > 350
        z = (ranges[ok] - truth[ok]) / sigma_of_range(truth[ok])
        assert np.mean(np.abs(z) < 3) > 0.99 and abs(z.mean()) < 0.2
        assert np.all(ranges[~np.isfinite(truth)] == 0)                           # invalid there
        assert np.all(ranges[truth > 5.8] == 0)                                   # beyond DMAX


def test_cptudperception_moves_the_unit_and_reads_it_back(bus, tmp_path):
    sim, _, ptu = spawn_devsim(bus, tmp_path, laser=False)
    code, out, err = run(["ptu", ptu])
    assert code == 0, out + err
    r = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[1] in "01":
            r.setdefault(parts[0], []).append((int(parts[1]), float(parts[2])))
    assert all(ok for v in r.values() for ok, _ in v), out
    pan_after, tilt_after = r["absPosQ_P"][1][1], r["absPosQ_T"][0][1]
    assert pan_after == pytest.approx(int(0.2 / RES) * RES, abs=1e-9)       # MRPT truncates (%li)
    assert tilt_after == pytest.approx(int(-0.1 / RES) * RES, abs=1e-9)
    assert r["maxPosQ_T"][0][1] == pytest.approx(2411 * RES, abs=1e-9)
    assert r["minPosQ_T"][0][1] == pytest.approx(-3655 * RES, abs=1e-9)
    assert r["baseSpeedQ_T"][0][1] == pytest.approx(1000 * RES, abs=1e-9)
    assert r["acelerationQ_T"][0][1] == pytest.approx(8000 * RES, abs=1e-9)
    assert "beyond 0 maxLimitError 1" in out                                # refused with "! Maximum"
    assert r["reset"][0][0] == 1                                            # saw !T and !P
    assert r["absPosQ_T"][1][1] == 0.0                                      # homed by the reset
