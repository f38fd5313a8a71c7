"""devsim's direct mode (POINTS without devices) and `devsim truth`, judged by the scene."""
import json
import subprocess

import numpy as np

from tiltmap.devsim.testing import DEVSIM, OFFICE
from tiltmap.scene import Scene, sigma_of_range
from tiltmap_lcm import point_cloud_t


def run_direct(bus, *args, timeout=60):
    L = bus.listen({"POINTS": point_cloud_t})
    p = bus.spawn([DEVSIM, "--scene", OFFICE, "--emit-points", "--rate-hz", "0", *args], "direct")
    assert p.wait(timeout) == 0, bus.log_of(p)
    import time
    time.sleep(0.5)
    return L.messages["POINTS"]


def points_of(msgs):
    xyz = np.concatenate([np.asarray(m.xyz, float).reshape(-1, 3) for m in msgs])
    origin = np.concatenate([np.asarray(m.origins, float).reshape(-1, 3)[np.asarray(m.origin_index, int)]
                             for m in msgs if m.npoints])
    var = np.concatenate([np.asarray(m.variance, float) for m in msgs])
    return xyz, origin, var


def test_one_noisy_sweep_of_the_office_is_within_3_sigma(bus):
    msgs = run_direct(bus, "--noise-scale", "1", "--seed", "2")
    assert len(msgs) == 121                                   # -45..15 deg by 0.5
    assert [m.scan_seq for m in msgs] == list(range(121))
    assert all(m.source == "devsim" and not m.ground_truth and m.sweep_id == 0 for m in msgs)
    xyz, origin, var = points_of(msgs)
    scene = Scene.load(OFFICE)
    r = np.linalg.norm(xyz - origin, axis=1)
    dist = scene.distance_to_surfaces(xyz)
    within = np.mean(dist <= 3 * sigma_of_range(r))
    print(f"direct mode, noise 1: {len(xyz)} points, {within * 100:.2f} % within 3 sigma")
    assert len(xyz) > 60000 and within >= 0.99
    assert np.allclose(var, sigma_of_range(r) ** 2, rtol=0.05)
    assert np.all((r >= 0.02 - 1e-6) & (r <= 5.6 + 1e-6))


def test_exact_continuous_sweep_lies_on_the_surfaces(bus):
    msgs = run_direct(bus, "--noise-scale", "0", "--sweep-mode", "continuous", "--sweeps", "2")
    assert all(m.ground_truth for m in msgs)
    assert sorted({m.sweep_id for m in msgs}) == [0, 1]
    xyz, origin, var = points_of(msgs)
    dist = Scene.load(OFFICE).distance_to_surfaces(xyz)
    assert np.max(dist) < 1e-5
    one = msgs[60]
    assert one.norigins == one.npoints                      # every reading at its own instant
    dt = np.asarray(one.dt_s)
    assert 0.004 < dt.min() and dt.max() < 0.071


def test_truth_writes_planes_and_height_raster(tmp_path):
    out = tmp_path / "truth"
    p = subprocess.run([str(DEVSIM), "truth", "--scene", str(OFFICE), "--out", str(out)],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    planes = json.loads((out / "truth_planes.json").read_text())
    scene = Scene.load(OFFICE)
    assert len(planes) == 6 * len(scene.boxes)
    floor_top = [f for f in planes if f["box"] == "floor_0_0" and f["normal"][2] > 0.99]
    assert floor_top and abs(floor_top[0]["offset"]) < 1e-9
    table = [f for f in planes if f["box"] == "table_top" and f["normal"][2] > 0.99][0]
    assert table["label"] == "table" and abs(table["offset"] - 0.75) < 1e-9
    raster = np.load(out / "truth_height.npz")
    top = raster["top"]
    i = np.argmin(np.abs(raster["x"] - 4.6))
    j = np.argmin(np.abs(raster["y"] - 4.0))
    assert abs(top[j, i] - 2.7) < 1e-6 or abs(top[j, i] - 0.75) < 1e-6   # ceiling over all, or table
    k = np.argmin(np.abs(raster["x"] - 6.0))
    m = np.argmin(np.abs(raster["y"] - 1.5))
    assert abs(raster["floor"][m, k] + 0.5) < 1e-6                      # the pit's bottom


def test_bad_scene_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"name": "x", "robot": {"x": 0, "y": 0, "theta_deg": 0},
                               "mount": {"h0": 1}, "boxes": [{"name": "b1", "center": [0, 0, 0],
                                                              "size": [1, -1, 1], "label": "wall"}]}))
    p = subprocess.run([str(DEVSIM), "--scene", str(bad), "--emit-points"], capture_output=True,
                       text=True, timeout=30)
    assert p.returncode == 2 and "b1" in p.stderr
