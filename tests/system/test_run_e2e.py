"""The main job as a user meets it: `./tiltmap run` on a scene, the whole service set under the
supervisor on the simulated devices, and the files of docs/design.md §8 judged without our code where
possible (numpy, csv, json, the PGM/YAML layout) and against the scene's truth."""
from __future__ import annotations

import csv
import json
import subprocess

import numpy as np
import pytest

from tiltmap import paths
from tiltmap.png import read_png
from tiltmap.scene import Scene, sigma_of_range

FILES = ["bus.lcmlog", "points.npz", "blocks.csv", "planes.json", "nav_grid.gridmap", "nav_grid.pgm",
         "nav_grid.yaml", "nav_classes.pgm", "nav_grid.png", "map.png", "planes.png", "summary.json"]


def tiltmap_run(bus, out, *args, timeout=240):
    cmd = [str(paths.REPO / "tiltmap"), "run", "--out", str(out), *map(str, args)]
    r = subprocess.run(cmd, env=bus.env | {"TILTMAP_RUN_LCM_URL": bus.url}, capture_output=True, text=True,
                       timeout=timeout)
    assert r.returncode == 0, f"tiltmap run failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r


def read_pgm(path):
    data = path.read_bytes()
    parts = data.split(maxsplit=4)
    assert parts[0] == b"P5"
    w, h, maxval = int(parts[1]), int(parts[2]), int(parts[3])
    assert maxval <= 255
    return np.frombuffer(parts[4][: w * h], dtype=np.uint8).reshape(h, w)


@pytest.fixture(scope="module")
def office_run(tmp_path_factory):
    from tiltmap.testbus import Bus
    out = tmp_path_factory.mktemp("office_run")
    bus = Bus(out / "bus")
    try:
        r = tiltmap_run(bus, out / "out", "--scene", paths.SCENES / "office.json", "--robot-size", "0.5")
    finally:
        bus.close()
    return out / "out", r


def test_run_writes_every_file_and_the_table(office_run):
    out, r = office_run
    for name in FILES:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    for word in ("scans", "points", "blocks", "planes", "grid free cells", "map server memory"):
        assert word in r.stdout


def test_points_npz_is_the_design_format_and_true(office_run):
    out, _ = office_run
    scene = Scene.load(paths.SCENES / "office.json")
    d = np.load(out / "points.npz")
    assert d["xyz"].dtype == np.float32 and d["xyz"].shape[1] == 3
    assert d["origin"].shape == d["xyz"].shape and d["origin"].dtype == np.float32
    assert d["variance"].dtype == np.float32 and d["scan"].dtype == np.int32 and d["t"].dtype == np.float64
    n = len(d["xyz"])
    assert n > 60_000  # at least a 121-scan sweep of the office (682 beams a scan, most return)
    dist = scene.distance_to_surfaces(d["xyz"].astype(float))
    sigma = sigma_of_range(np.linalg.norm(d["xyz"] - d["origin"], axis=1))
    assert np.mean(dist <= 3 * sigma) >= 0.99


def test_blocks_csv_and_planes_json(office_run):
    out, _ = office_run
    with open(out / "blocks.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0].keys()) == ["i", "j", "x", "y", "z", "variance", "height", "hits", "kind", "plane"]
    assert {r["kind"] for r in rows} <= {"h", "v"} and len(rows) > 3000
    planes = json.loads((out / "planes.json").read_text())
    labels = [p["label"] for p in planes]
    assert labels.count("floor") == 1 and "wall" in labels and "table" in labels
    for p in planes:
        assert {"id", "point", "normal", "inliers", "rms", "label", "extent"} <= set(p)
        assert abs(np.linalg.norm(p["normal"]) - 1) < 1e-6
    floor = next(p for p in planes if p["label"] == "floor")
    assert abs(floor["point"][2]) < 0.02 and floor["normal"][2] > 0.999
    in_plane = {int(r["plane"]) for r in rows} - {-1}
    assert in_plane == {p["id"] for p in planes}


def test_nav_files_share_one_geometry(office_run):
    out, _ = office_run
    classes = read_pgm(out / "nav_classes.pgm")
    grid = read_pgm(out / "nav_grid.pgm")
    assert classes.shape == grid.shape
    counts = np.bincount(classes.ravel(), minlength=4)
    assert set(np.unique(classes)) <= {0, 1, 2, 3}
    assert counts[1] > 3000 and counts[2] > 100 and counts[3] > 50  # free, obstacles, the pit
    yaml = (out / "nav_grid.yaml").read_text()
    assert "image: nav_grid.pgm" in yaml and "resolution: 0.05" in yaml
    summary = json.loads((out / "summary.json").read_text())
    assert summary["grid"]["negative"] == counts[3] and summary["blocks"] > 3000
    assert 119 <= summary["scans"] <= 123  # one scan per 0.5° of tilt, give or take the phase of the first


def test_pictures_show_both_kinds_of_blocks(office_run):
    out, _ = office_run
    img = read_png(out / "map.png")[:, :, :3].astype(int)
    red = (img[:, :, 0] > 150) & (img[:, :, 1] < 100) & (img[:, :, 2] < 100)
    blue = (img[:, :, 2] > 150) & (img[:, :, 0] < 100)
    assert red.sum() > 2000 and blue.sum() > 2000
    legend = read_png(out / "nav_grid.png")
    assert legend.shape[0] > classes_rows(out)


def classes_rows(out):
    return read_pgm(out / "nav_classes.pgm").shape[0]


@pytest.mark.slow
def test_run_on_a_scene_it_has_never_seen(tmp_path, bus):
    """An L-shaped room with a ramp and a low bench, written here: the shared format is all run needs."""
    scene = {"name": "unseen", "units": "m", "robot": {"x": 1.5, "y": 1.5, "theta_deg": 30},
             "mount": {"h0": 0.9}, "boxes": [
                 {"name": "floor", "center": [3, 3, -0.05], "size": [6, 6, 0.1], "label": "floor"},
                 {"name": "w_s", "center": [3, -0.05, 1.2], "size": [6.2, 0.1, 2.4], "label": "wall"},
                 {"name": "w_w", "center": [-0.05, 3, 1.2], "size": [0.1, 6, 2.4], "label": "wall"},
                 {"name": "w_n", "center": [3, 6.05, 1.2], "size": [6.2, 0.1, 2.4], "label": "wall"},
                 {"name": "w_e", "center": [6.05, 3, 1.2], "size": [0.1, 6, 2.4], "label": "wall"},
                 {"name": "block", "center": [4.5, 4.5, 1.2], "size": [3, 3, 2.4], "label": "wall"},
                 {"name": "ramp", "center": [3.5, 1.0, 0.1], "size": [1.5, 1.0, 0.05], "rpy_deg": [0, -8, 0],
                  "label": "other"},
                 {"name": "bench", "center": [1.5, 4.0, 0.2], "size": [1.0, 0.4, 0.4], "yaw_deg": 20,
                  "label": "obstacle"}]}
    path = tmp_path / "unseen.json"
    path.write_text(json.dumps(scene))
    tiltmap_run(bus, tmp_path / "out", "--scene", path, "--noise-scale", "0")
    planes = json.loads((tmp_path / "out" / "planes.json").read_text())
    assert [p["label"] for p in planes].count("floor") == 1
    classes = read_pgm(tmp_path / "out" / "nav_classes.pgm")
    assert (classes == 2).sum() > 100


def test_a_bad_scene_is_a_clear_error(tmp_path):
    (tmp_path / "bad.json").write_text('{"robot": {"x": 0, "y": 0}, "boxes": []}')
    r = subprocess.run([str(paths.REPO / "tiltmap"), "run", "--scene", str(tmp_path / "bad.json"),
                        "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "missing required key 'mount'" in r.stderr


def test_replay_of_the_run_gives_the_same_map(office_run, tmp_path, bus):
    out, _ = office_run
    r = subprocess.run([str(paths.REPO / "tiltmap"), "replay", str(out / "bus.lcmlog"), "--out",
                        str(tmp_path / "replayed"), "--speed", "2", "--robot-size", "0.5"],
                       env=bus.env | {"TILTMAP_RUN_LCM_URL": bus.url}, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-3000:]
    for name in FILES:
        assert (tmp_path / "replayed" / name).is_file(), name
    live = json.loads((out / "summary.json").read_text())
    again = json.loads((tmp_path / "replayed" / "summary.json").read_text())
    # the same scans through the same sync and map: the same map, up to the scans that arrived
    # around the final snapshot (the laser streams on after the sweep)
    assert abs(again["blocks"] - live["blocks"]) <= 0.03 * live["blocks"]
    def major(summary):
        return {p["label"] for p in summary["planes"] if p["inliers"] >= 200}
    assert major(again) == major(live) and "floor" in major(live)


def test_import_fuses_clouds_from_two_poses(tmp_path, bus):
    import math

    from tiltmap.cloud_io import write_pcd
    from tiltmap.scene import rotation_rpy, synthetic_sweep
    scene = Scene.load(paths.SCENES / "office.json")
    args = []
    for pan, name in ((0, "front.pcd"), (180, "back.ply")):
        scans = synthetic_sweep(scene, -45, 15, 1.0, pan_deg=pan, noise_scale=1.0, seed=pan)
        pts = np.concatenate([s["points"] for s in scans])
        o = scans[0]["origins"][0]
        local = (pts - o) @ rotation_rpy(0, 0, math.radians(pan))  # the sensor's own frame, in mm
        if name.endswith(".pcd"):
            write_pcd(tmp_path / name, local * 1000, origin=(0, 0, 0), mode="binary")
        else:
            head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(local)}\nproperty float x\n"
                    "property float y\nproperty float z\nend_header\n")
            (tmp_path / name).write_bytes(head.encode() + (local * 1000).astype("<f4").tobytes())
        args += [str(tmp_path / name), "--pose", f"{o[0]},{o[1]},{o[2]},0,0,{pan}"]
    r = subprocess.run([str(paths.REPO / "tiltmap"), "import", *args, "--units", "mm", "--min-range", "0.05",
                        "--out", str(tmp_path / "out")], env=bus.env | {"TILTMAP_RUN_LCM_URL": bus.url},
                       capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-3000:]
    out = tmp_path / "out"
    planes = json.loads((out / "planes.json").read_text())
    labels = [p["label"] for p in planes]
    assert labels.count("floor") == 1 and labels.count("wall") >= 3
    # both halves of the room are in one map: walls east and west of the robot
    walls_x = [p["point"][0] for p in planes if p["label"] == "wall" and abs(p["normal"][0]) > 0.9]
    assert walls_x and min(walls_x) < 0.3
    classes = read_pgm(out / "nav_classes.pgm")
    assert (classes == 1).sum() > 5000 and (classes == 3).sum() > 50  # the floor and the pit


def test_import_refuses_a_truncated_file(tmp_path):
    (tmp_path / "t.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 9\n"
                                     b"property float x\nproperty float y\nproperty float z\nend_header\n\0\0\0")
    r = subprocess.run([str(paths.REPO / "tiltmap"), "import", str(tmp_path / "t.ply"), "--out",
                        str(tmp_path / "out")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "truncated" in r.stderr
