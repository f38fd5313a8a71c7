"""Plane accuracy against the scenes' ground truth: every true face with >= 50 blocks is
found with normal error <= 2 deg and offset <= 2 cm, no plane matches no true face, and the floor,
walls, ceiling and table tops get their labels.  Block sets: the scenes' faces sampled as an MLS
map holds them, and the blocks of simulated sweeps (scene.synthetic_sweep binned like the map)."""
from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from tiltmap import paths
from tiltmap import planes_io as pio
from tiltmap.scene import Scene

BIN = paths.binary("tiltmap-planes")
TOML = paths.REPO / "services" / "planes" / "planes.toml"


def run_offline(tmp_path, blocks, name="map.snap", extra=()):
    snap = tmp_path / name
    snap.write_bytes(pio.snapshot_msg(blocks).encode())
    out = tmp_path / (name + ".json")
    r = subprocess.run([str(BIN), "--config", str(TOML), "--offline", str(snap), "--out", str(out), *extra],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return pio.read_planes_json(out), r.stderr


def assert_judged(scene, blocks, planes, log):
    j = pio.judge(scene, blocks, planes)
    assert j["major"] >= 4, j
    assert not j["missed"], f"true faces not found: {j['missed']}\n{log}"
    assert not j["false"], f"planes matching no true face: {[planes[k] for k in j['false']]}\n{log}"
    assert not j["mislabelled"], f"wrong labels: {j['mislabelled']}\n{log}"
    for f in j["found"]:
        assert f["angle_deg"] <= 2.0 and f["offset_m"] <= 0.02, f
    return j


@pytest.mark.parametrize("scene_name", ["office", "corridor"])
def test_planes_of_scene_faces(tmp_path, scene_name):
    scene = Scene.load(paths.SCENES / f"{scene_name}.json")
    blocks = pio.blocks_from_faces(scene, spacing=0.025)
    planes, log = run_offline(tmp_path, blocks)
    j = assert_judged(scene, blocks, planes, log)
    labels = {f["truth"] for f in j["found"]}
    # the faces model sees the whole room: floor, walls, ceiling and a table top are all major
    assert {"floor", "wall", "ceiling", "table"} <= labels, labels


@pytest.mark.parametrize("scene_name", ["office", "corridor"])
def test_planes_of_one_sweep(tmp_path, scene_name):
    scene = Scene.load(paths.SCENES / f"{scene_name}.json")
    blocks = pio.blocks_from_sweep(scene)
    planes, log = run_offline(tmp_path, blocks)
    j = assert_judged(scene, blocks, planes, log)
    assert {"floor", "wall"} <= {f["truth"] for f in j["found"]}
    if scene_name == "office":
        assert any(f["face"] == "table_top" for f in j["found"]), j["found"]
    # the planes hold most blocks; the rest are small faces (legs, box sides, rims)
    taken = sum(len(p["inliers"]) for p in planes)
    assert taken >= 0.85 * len(blocks["x"])


def test_corner_takes_every_block(tmp_path):
    """Thesis fig. 7.8: floor and two walls of the office's corner (x, y < 2.9 m) take all of it."""
    scene = Scene.load(paths.SCENES / "office.json")
    blocks = pio.blocks_from_faces(scene, spacing=0.025)
    c = pio.block_centres(blocks)
    keep = (c[:, 0] < 2.9) & (c[:, 1] < 2.9) & (c[:, 2] < 2.55)
    corner = {k: (v[keep] if isinstance(v, np.ndarray) else v) for k, v in blocks.items()}
    planes, log = run_offline(tmp_path, corner)
    assert len(planes) == 3, log
    assert sorted(p["label"] for p in planes) == ["floor", "wall", "wall"]
    taken = np.zeros(int(keep.sum()), bool)
    for p in planes:
        taken[p["inliers"]] = True
    assert taken.all(), f"{(~taken).sum()} corner blocks in no plane\n{log}"


def test_tiltmap_planes_command_on_snapshot_csv_and_log(tmp_path):
    import lcm
    from tiltmap_lcm import plane_list_t

    scene = Scene.load(paths.SCENES / "corridor.json")
    blocks = pio.blocks_from_sweep(scene)
    snap = pio.snapshot_msg(blocks, seq=7)
    (tmp_path / "map.snap").write_bytes(snap.encode())
    # blocks.csv with docs/design.md §8's header
    rows = ["i,j,x,y,z,variance,height,hits,kind,plane"]
    for k in range(len(blocks["x"])):
        rows.append(f"{blocks['i'][k]},{blocks['j'][k]},{blocks['x'][k]:.6f},{blocks['y'][k]:.6f},"
                    f"{blocks['z'][k]:.6f},{blocks['variance'][k]:.3e},{blocks['height'][k]:.6f},"
                    f"{blocks['hits'][k]},{'v' if blocks['kind'][k] else 'h'},-1")
    (tmp_path / "blocks.csv").write_text("\n".join(rows) + "\n")
    log = lcm.EventLog(str(tmp_path / "bus.lcmlog"), "w", overwrite=True)
    log.write_event(1_000_000, "MLS_SNAPSHOT", pio.snapshot_msg(blocks, seq=1).encode())
    log.write_event(2_000_000, "OTHER", b"noise")
    log.write_event(3_000_000, "MLS_SNAPSHOT", snap.encode())
    log.close()
    results = {}
    for src in ("map.snap", "blocks.csv", "bus.lcmlog"):
        out = tmp_path / src.replace(".", "_")
        r = subprocess.run([str(paths.REPO / "tiltmap"), "planes", str(tmp_path / src), "--out", str(out),
                            "--set", "planes.probability=0.99"], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr + r.stdout
        results[src] = pio.read_planes_json(out / "planes.json")
    # same map, same seed: the same planes whatever the container (csv rounds to the micrometre)
    ref = results["map.snap"]
    assert len(ref) >= 4
    for src in ("blocks.csv", "bus.lcmlog"):
        assert [p["label"] for p in results[src]] == [p["label"] for p in ref]
        for a, b in zip(results[src], ref):
            assert np.allclose(a["normal"], b["normal"], atol=1e-3) and abs(len(a["inliers"]) - len(b["inliers"])) <= 2
    # a junk file is refused with a message, not a crash
    (tmp_path / "junk").write_bytes(b"\x00garbage" * 10)
    r = subprocess.run([str(paths.REPO / "tiltmap"), "planes", str(tmp_path / "junk"), "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "neither" in r.stderr
    # the Python planes.json writer says the same as the C++ one
    r = subprocess.run([str(BIN), "--offline", str(tmp_path / "map.snap"), "--out", str(tmp_path / "c.json"),
                        "--out_lcm", str(tmp_path / "planes.bin")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    msg = plane_list_t.decode((tmp_path / "planes.bin").read_bytes())
    assert msg.snapshot_seq == 7 and msg.nplanes == len(ref)
    pio.write_planes_json(msg, tmp_path / "py.json")
    py, cc = pio.read_planes_json(tmp_path / "py.json"), json.loads((tmp_path / "c.json").read_text())
    assert [p["inliers"] for p in py] == [p["inliers"] for p in cc]
    for a, b in zip(py, cc):
        assert a["label"] == b["label"] and np.allclose(a["point"], b["point"], atol=1e-5)
        assert np.allclose(a["extent"]["corners"], b["extent"]["corners"], atol=1e-4)
    # the block -> plane map for blocks.csv
    plane_of = pio.block_plane_map(msg, len(blocks["x"]))
    assert (plane_of >= 0).sum() == sum(p.ninliers for p in msg.planes)
    assert (plane_of == -1).sum() == msg.nleftover
