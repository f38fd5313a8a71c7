"""Planes of real mls_map maps (accuracy): the scenes' simulated sweeps (exact and with the
sensor's noise) through `tiltmap-mls-map --replay` (the server's own code path), then
`tiltmap-planes --offline` on its checkpoint, judged against the scene's faces."""
from __future__ import annotations

import subprocess

import numpy as np
import pytest

from tiltmap import mls_io, paths
from tiltmap import planes_io as pio
from tiltmap.scene import Scene

BIN = paths.binary("tiltmap-planes")
TOML = paths.REPO / "services" / "planes" / "planes.toml"

pytestmark = pytest.mark.skipif(not paths.binary("tiltmap-mls-map").exists(), reason="tiltmap-mls-map not built")


def mls_checkpoint(tmp_path, scene, noise):
    """The map server's map of one simulated sweep of the scene (its --replay), as a checkpoint."""
    from tiltmap.evaluation import mls_eval  # the map stage's own sweep log writer and replay driver
    _, clouds = mls_eval.sweep_clouds(scene, noise_scale=noise, seed=3)
    log = tmp_path / "sweep.lcmlog"
    mls_eval.write_sweeps_log(log, [clouds])
    ck = tmp_path / "map.mlsck"
    mls_eval.replay(log, ck, mls_eval.grid_settings(scene), holdout=0)
    return ck


@pytest.mark.parametrize("scene_name,noise", [("office", 0.0), ("corridor", 0.0), ("office", 1.0)])
def test_planes_of_an_mls_map_snapshot(tmp_path, scene_name, noise):
    j, stderr = judged_planes(tmp_path, scene_name, noise)
    assert j["major"] >= 4, j
    assert not j["missed"], f"true faces not found: {j['missed']}\n{stderr}"
    assert not j["false"], f"planes matching no true face: {j['false']}\n{stderr}"
    assert not j["mislabelled"], j["mislabelled"]
    assert {"floor", "wall"} <= {f["truth"] for f in j["found"]}
    if scene_name == "office":
        assert any(f["face"] == "table_top" and f["label"] == "table" for f in j["found"])

def judged_planes(tmp_path, scene_name, noise):
    scene = Scene.load(paths.SCENES / f"{scene_name}.json")
    ck = mls_checkpoint(tmp_path, scene, noise)
    body, _ = mls_io.read_checkpoint(ck)
    blocks = pio.blocks_of_list(body)
    out = tmp_path / "planes.json"
    rx, ry, _ = scene.robot
    r = subprocess.run([str(BIN), "--config", str(TOML), "--offline", str(ck), "--out", str(out),
                        "--set", f"planes.robot_pos_x={rx * 1000}", "--set", f"planes.robot_pos_y={ry * 1000}",
                        "--set", f"planes.robot_laser_height={scene.h0 * 1000}"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return pio.judge(scene, blocks, pio.read_planes_json(out)), r.stderr


@pytest.fixture(scope="module")
def noisy_corridor(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("noisy_corridor")
    return (*judged_planes(tmp, "corridor", 1.0), tmp / "map.mlsck")


# The noisy corridor's stairs (a known shortfall): the range noise at grazing incidence spreads
# the far tread's hits along the beams.  Its visible strip (the nosing in front hides the rest) is
# narrower than that smear, so its patches lie on streaks through the sensor and every normal
# there comes out 20 deg from vertical, past max_angle: no horizontal candidate can gather them.
# How narrow: the sensor sees the tread only along the edge of the nosing's shadow, a line (see
# test_the_far_tread_is_seen_as_a_line).  It is a face of >= 50 blocks only with noise, which
# spreads the line's hits over the cells of a 14 cm smear.
# (The landing used to be lost too: the streaks of all the treads make one slab through the
# sensor, refused as a fan, and the refusal retired the landing's blocks it crossed.)
STAIRS = {"stairs_tread1"}


def test_planes_of_the_noisy_corridor_but_its_stairs(noisy_corridor):
    """Every other true face of the noisy corridor map, the landing 5.5 m away included, is found
    (<= 2 deg, <= 2 cm) and labelled right; no plane matches no face."""
    j, stderr, _ = noisy_corridor
    missed = {m[0] for m in j["missed"]}
    assert missed <= STAIRS, f"true faces not found: {j['missed']}\n{stderr}"
    assert {"floor_0_0", "wall_south", "wall_north", "bench", "shelf"} <= {f["face"] for f in j["found"]}, j
    assert not j["false"], f"planes matching no true face: {j['false']}\n{stderr}"
    assert not j["mislabelled"], j["mislabelled"]


@pytest.mark.xfail(strict=True, reason="noisy corridor stairs: hits smeared along the beams (see STAIRS)")
def test_planes_of_the_noisy_corridor_every_face(noisy_corridor):
    j, _, _ = noisy_corridor
    assert not j["missed"] and not j["false"]


def _tread_patches(blocks, face):
    """The horizontal patches standing for the true face (within 3 cm of its plane, inside it)."""
    c = pio.block_centres(blocks)
    rel = c - face.center
    inside = (np.abs(rel @ face.axis_u) <= face.half_u + 0.05) & (np.abs(rel @ face.axis_v) <= face.half_v + 0.05)
    on = (np.abs(c @ face.normal - face.offset) <= 0.03) & inside & (np.asarray(blocks["kind"]) == 0)
    return c[on], np.asarray(blocks["hits"])[on]


def test_the_far_tread_is_seen_as_a_line(tmp_path, noisy_corridor):
    """Why the far tread's plane is not asked for (the strict xfail above): with exact ranges the
    sweep sees its top only along the edge of the nosing's shadow, one column of cells (48
    patches, under the 50 of a major face, all within 1 mm in x).  A line fixes no plane: any
    tilt about it fits.  With the sensor's noise the same ~90 hits spread over the cells of a
    ~14 cm smear along the beams, which makes it a 'face' of 69 patches whose spread is noise."""
    scene = Scene.load(paths.SCENES / "corridor.json")
    tread = next(f for f in scene.faces() if f.box == "stairs_tread1" and f.normal[2] > 0.9)
    exact, _ = mls_io.read_checkpoint(mls_checkpoint(tmp_path, scene, 0.0))
    c, hits = _tread_patches(pio.blocks_of_list(exact), tread)
    across = c @ np.array([1.0, 0.0, 0.0])  # the stairs fall along x, the line of sight's direction
    assert 20 <= len(c) < 50, len(c)
    assert np.ptp(across) < 0.01, np.ptp(across)   # a line: one column of cells
    assert np.ptp(c[:, 1]) > 1.0                    # along the tread, across the corridor
    noisy_blocks = pio.blocks_of_list(mls_io.read_checkpoint(noisy_corridor[2])[0])
    cn, hits_n = _tread_patches(noisy_blocks, tread)
    assert len(cn) >= 50, len(cn)
    assert np.ptp(cn[:, 0]) > 0.08, np.ptp(cn[:, 0])  # the smear, not the tread, is what has depth
    assert abs(int(hits_n.sum()) - int(hits.sum())) <= 0.3 * hits.sum(), (hits_n.sum(), hits.sum())
