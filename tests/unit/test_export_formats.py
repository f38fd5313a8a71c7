"""A run's map in the formats other tools open (tiltmap.export_formats): points.pcd, blocks.ply and
map.bt, each read back by a reader that shares no code with the writer:

  points.pcd  PCL itself (Debian's pcl-tools): pcl_pcd2ply parses the PCD (fields by name, the
              packed rgb float unpacked into red/green/blue) and writes a binary PLY, read here with
              plyfile; pcl_convert_pcd_ascii_binary gives the ASCII form the C++ exporter reads too
  blocks.ply  plyfile (vertices, faces, colours), and PCL's PLY reader for the vertex count
  map.bt      liboctomap's own reader (tests/octomap_reader: OcTree::readBinary, leaf count,
              resolution, occupancy of query points)

The run is a `tiltmap replay --out` of the committed office log tests/data/mls_replay_small.lcmlog
(16 scans, 3300 points, the office scene with the sensor at (2, 3, 1.1)).
"""
from __future__ import annotations

import json
import math
import shutil
import subprocess

import numpy as np
import pytest
from plyfile import PlyData

from tiltmap import export_formats, lcmlog, mls_io, paths, pipeline, render
from tiltmap_lcm import mls_snapshot_t

LOG = paths.REPO / "tests" / "data" / "mls_replay_small.lcmlog"
EXPORT = paths.binary("tiltmap-octomap-export")
READER = paths.binary("tiltmap-octomap-reader")
CELL = 0.05   # services/mls_map/mls_map.toml cell_size


def pcl(tool: str) -> str:
    path = shutil.which(tool)
    assert path, f"{tool} not found: Debian's pcl-tools is one of the Makefile's APT_PACKAGES (make setup)"
    return path


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from tiltmap.testbus import Bus
    base = tmp_path_factory.mktemp("export_run")
    bus = Bus(base / "bus")
    try:
        r = subprocess.run([str(paths.REPO / "tiltmap"), "replay", str(LOG), "--out", str(base / "out"),
                            "--speed", "4"], env=bus.env | {"TILTMAP_RUN_LCM_URL": bus.url},
                           capture_output=True, text=True, timeout=120)
    finally:
        bus.close()
    assert r.returncode == 0, f"tiltmap replay failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return base / "out", r


def pcd_via_pcl(pcd, tmp_path):
    """points.pcd as PCL reads it: PCL's own PLY of it, read with plyfile."""
    ply = tmp_path / (pcd.stem + "_by_pcl.ply")
    r = subprocess.run([pcl("pcl_pcd2ply"), str(pcd), str(ply)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and ply.is_file(), r.stdout + r.stderr
    return PlyData.read(str(ply))["vertex"].data


def octomap_query(bt, points):
    r = subprocess.run([str(READER), str(bt), *[f"{v:.6f}" for p in points for v in p]],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    figures, states = {}, []
    for line in r.stdout.splitlines():
        key, *rest = line.split()
        if key == "query":
            states.append(rest[3])
        else:
            figures[key] = rest[0]
    return figures, states


# ----------------------------------------------------------------------------- points.pcd
def test_every_run_writes_the_three_files(run):
    out, r = run
    for name in ("points.pcd", "blocks.ply", "map.bt"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
        assert name in r.stdout   # the run's table lists its files
    assert "not written" not in r.stderr and "written without" not in r.stderr


def test_points_pcd_has_the_points_and_their_viewpoints_for_pcl(run, tmp_path):
    out, _ = run
    npz = np.load(out / "points.npz")
    v = pcd_via_pcl(out / "points.pcd", tmp_path)
    assert len(v) == len(npz["xyz"]) == 3300
    got = np.stack([v[k] for k in ("x", "y", "z")], axis=1)
    vp = np.stack([v[k] for k in ("vp_x", "vp_y", "vp_z")], axis=1)
    assert np.array_equal(got, npz["xyz"])            # float32 through and through: exact
    assert np.array_equal(vp, npz["origin"])
    assert "red" not in v.dtype.names and "intensity" not in v.dtype.names   # a replay has neither
    # the sensor sat at (2, 3, ~1.1): every viewpoint is that of the office's scans
    assert np.all(np.abs(vp - [2.0, 3.0, 1.1]) < 0.07)


def test_rgb_and_intensity_reach_points_pcd(run, tmp_path):
    """point_attributes through write_outputs (the path `tiltmap import` takes), read back by PCL."""
    out, _ = run
    snapshot = lcmlog.decode_all(out / "bus.lcmlog", "MLS_SNAPSHOT", mls_snapshot_t)[-1]
    n = len(np.load(out / "points.npz")["xyz"])
    k = np.arange(n, dtype=np.uint32)
    rgb = ((k * 2654435761) & 0xFFFFFF).astype(np.uint32)     # every byte value turns up
    rgb[:3] = [0xFF0000, 0x00FF00, 0x0000FF]
    intensity = (k * 0.25).astype(np.float32)
    dest = tmp_path / "with_attributes"
    pipeline.write_outputs(dest, pipeline.Collected(snapshot, None, None), out / "bus.lcmlog", {}, {},
                           point_attributes={"rgb": rgb, "intensity": intensity})
    head = (dest / "points.pcd").read_bytes().split(b"DATA")[0].decode()
    assert "FIELDS x y z vp_x vp_y vp_z rgb intensity" in head and "TYPE F F F F F F F F" in head
    v = pcd_via_pcl(dest / "points.pcd", tmp_path)
    assert len(v) == n
    # PCL unpacked the packed float into its three bytes
    assert np.array_equal(v["red"], (rgb >> 16) & 0xFF)
    assert np.array_equal(v["green"], (rgb >> 8) & 0xFF)
    assert np.array_equal(v["blue"], rgb & 0xFF)
    assert (v["red"][0], v["green"][0], v["blue"][0]) == (255, 0, 0)
    assert np.array_equal(v["intensity"], intensity)
    assert (dest / "map.bt").is_file()   # the extra columns do not bother the exporter


def test_attributes_of_another_length_are_left_out_with_one_warning(run, tmp_path, capsys):
    out, _ = run
    snapshot = lcmlog.decode_all(out / "bus.lcmlog", "MLS_SNAPSHOT", mls_snapshot_t)[-1]
    n = len(np.load(out / "points.npz")["xyz"])
    dest = tmp_path / "lost_points"
    pipeline.write_outputs(dest, pipeline.Collected(snapshot, None, None), out / "bus.lcmlog", {}, {},
                           point_attributes={"rgb": np.zeros(n + 5, np.uint32),
                                             "intensity": np.zeros(n + 5, np.float32)})
    err = capsys.readouterr().err
    warnings = [line for line in err.splitlines() if "points.pcd written without" in line]
    assert len(warnings) == 1 and str(n + 5) in warnings[0] and str(n) in warnings[0]
    v = pcd_via_pcl(dest / "points.pcd", tmp_path)
    assert len(v) == n and "red" not in v.dtype.names and "intensity" not in v.dtype.names
    with pytest.raises(ValueError, match="unknown key"):
        export_formats.check_attributes({"colour": np.zeros(n)}, n)


# ----------------------------------------------------------------------------- blocks.ply
def test_blocks_ply_is_a_box_per_block_coloured_by_kind(run):
    out, _ = run
    rows = mls_io.read_blocks_csv(out / "blocks.csv")
    n = len(rows["i"])
    summary = json.loads((out / "summary.json").read_text())
    assert n == summary["blocks"] > 1000
    ply = PlyData.read(str(out / "blocks.ply"))
    assert ply.text is False and ply.byte_order == "<"
    v, f = ply["vertex"].data, ply["face"]["vertex_indices"]
    assert len(v) == 8 * n and len(f) == 12 * n
    faces = np.stack(f).astype(np.int64)
    assert faces.shape == (12 * n, 3) and faces.min() == 0 and faces.max() == 8 * n - 1
    xyz = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64).reshape(n, 8, 3)
    colour = np.stack([v["red"], v["green"], v["blue"]], axis=1).reshape(n, 8, 3)
    vertical = rows["kind"] == 1         # mls_io.read_blocks_csv: 1 vertical ("v" in the file)
    assert vertical.any() and (~vertical).any()
    # the colours of map.png
    assert np.all(colour[vertical] == render.RED) and np.all(colour[~vertical] == render.BLUE)
    # each block's faces use its own 8 vertices only
    assert np.all(faces.reshape(n, 12, 3) // 8 == np.arange(n)[:, None, None])
    lo, hi = xyz.min(axis=1), xyz.max(axis=1)
    # the box spans its cell: cs wide, at a common origin + i·cs, holding the block's mean x, y
    assert np.allclose(hi[:, :2] - lo[:, :2], CELL, atol=1e-5)
    origin_x, origin_y = lo[:, 0] - rows["i"] * CELL, lo[:, 1] - rows["j"] * CELL
    assert np.ptp(origin_x) < 1e-4 and np.ptp(origin_y) < 1e-4
    # (a mean on a cell's edge, rounded to float32 and to blocks.csv's 6 decimals, may sit 1e-5 out)
    assert np.all((rows["x"] >= lo[:, 0] - 1e-4) & (rows["x"] <= hi[:, 0] + 1e-4))
    assert np.all((rows["y"] >= lo[:, 1] - 1e-4) & (rows["y"] <= hi[:, 1] + 1e-4))
    # z: a vertical block spans [z − height, z], a horizontal one a 1 cm slab around its mean
    z, h = rows["z"], rows["height"]
    assert np.allclose(hi[vertical, 2], z[vertical], atol=1e-5)
    assert np.allclose(lo[vertical, 2], z[vertical] - h[vertical], atol=1e-5)
    slab = export_formats.HORIZONTAL_SLAB_CELLS * CELL
    assert math.isclose(slab, 0.01)
    assert np.allclose(lo[~vertical, 2], z[~vertical] - slab / 2, atol=1e-5)
    assert np.allclose(hi[~vertical, 2], z[~vertical] + slab / 2, atol=1e-5)
    # every triangle faces outwards (viewers cull back faces)
    tri = xyz.reshape(-1, 3)[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    centre = np.repeat((lo + hi) / 2, 12, axis=0)
    assert np.all(np.einsum("ij,ij->i", normal, tri.mean(axis=1) - centre) > 0)


def test_pcl_reads_blocks_ply(run, tmp_path):
    out, _ = run
    r = subprocess.run([pcl("pcl_ply2pcd"), str(out / "blocks.ply"), str(tmp_path / "b.pcd")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    n = len(mls_io.read_blocks_csv(out / "blocks.csv")["i"])
    assert f"{8 * n} points" in r.stdout and "rgb" in r.stdout


# ----------------------------------------------------------------------------- map.bt
def test_map_bt_reads_in_octomap_with_floor_walls_and_free_air(run):
    out, _ = run
    npz = np.load(out / "points.npz")
    p, o = npz["xyz"].astype(np.float64), npz["origin"].astype(np.float64)
    floor = p[np.abs(p[:, 2]) < 0.005]
    wall = p[(np.abs(p[:, 1]) < 0.005) & (p[:, 2] > 0.3)]        # the south wall, y = 0
    rng = np.random.default_rng(0)
    floor = floor[rng.choice(len(floor), 40, replace=False)]
    wall = wall[rng.choice(len(wall), 40, replace=False)]
    # free air: halfway along beams longer than 2 m, in the middle of the room
    long = np.linalg.norm(p - o, axis=1) > 2.0
    mid = ((p + o) / 2)[long]
    mid = mid[rng.choice(len(mid), 40, replace=False)]
    # the room's air halfway to the south wall, on the beam that hit it nearest straight across
    across = np.argmin(np.where(np.abs(p[:, 1]) < 0.005, np.linalg.norm(p - [o[0, 0], 0.0, o[0, 2]], axis=1), np.inf))
    air = ((p[across] + o[across]) / 2)[None, :]
    assert np.linalg.norm(air[0] - [2.0, 1.5, 1.1]) < 0.3
    above = np.array([[2.0, 3.0, 4.0]])                         # above the ceiling: never seen
    figures, states = octomap_query(out / "map.bt", np.concatenate([floor, wall, mid, air, above]))
    assert float(figures["resolution"]) == pytest.approx(CELL)
    assert figures["tree_type"] == "OcTree"
    assert int(figures["leaves"]) > int(figures["occupied_leaves"]) > 1000
    s = np.array(states)
    assert (s[:40] == "occupied").mean() >= 0.9, s[:40]
    assert (s[40:80] == "occupied").mean() >= 0.9, s[40:80]
    assert (s[80:120] == "free").mean() >= 0.95, s[80:120]
    assert s[120] == "free" and s[121] == "unknown"


def test_the_exporter_reads_ascii_pcd_as_pcl_writes_it(run, tmp_path):
    out, _ = run
    ascii_pcd = tmp_path / "ascii.pcd"
    r = subprocess.run([pcl("pcl_convert_pcd_ascii_binary"), str(out / "points.pcd"), str(ascii_pcd), "0"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and b"DATA ascii" in ascii_pcd.read_bytes()[:400]
    r = subprocess.run([str(EXPORT), "--resolution", "0.05", str(ascii_pcd), str(tmp_path / "a.bt")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "3300 points, 16 scans" in r.stdout    # one insertPointCloud per scan of the log
    mine, _ = octomap_query(out / "map.bt", [])
    theirs, _ = octomap_query(tmp_path / "a.bt", [])
    # PCL's ASCII has 7 significant digits: the same map up to a few boundary voxels
    assert abs(int(theirs["occupied_leaves"]) - int(mine["occupied_leaves"])) <= 0.01 * int(mine["occupied_leaves"])


GOOD_HEAD = ("VERSION 0.7\nFIELDS x y z vp_x vp_y vp_z\nSIZE 4 4 4 4 4 4\nTYPE F F F F F F\nCOUNT 1 1 1 1 1 1\n"
             "WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {mode}\n")


def rows_bytes(rows) -> bytes:
    return np.asarray(rows, dtype="<f4").tobytes()


@pytest.mark.parametrize("name, body, message", [
    ("truncated", GOOD_HEAD.format(n=10, mode="binary").encode() + rows_bytes([[1, 2, 3, 0, 0, 1]] * 9),
     "truncated binary data"),
    ("no_data_line", b"VERSION 0.7\nFIELDS x y z vp_x vp_y vp_z\nSIZE 4 4 4 4 4 4\n", "no DATA line"),
    ("not_pcd", b"\x89PNG\r\n\x1a\n" + bytes(200), "no DATA line"),
    ("nan", GOOD_HEAD.format(n=2, mode="binary").encode() + rows_bytes([[1, 2, 3, 0, 0, 1], [np.nan, 2, 3, 0, 0, 1]]),
     "point 1 has a non-finite"),
    ("inf_viewpoint", GOOD_HEAD.format(n=1, mode="ascii").encode() + b"1 2 3 0 inf 1\n", "non-finite"),
    ("no_viewpoint", b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nHEIGHT 1\n"
     b"POINTS 1\nDATA ascii\n1 2 3\n", "no 'vp_x' field"),
    ("int_field", GOOD_HEAD.replace("TYPE F F F", "TYPE I F F").format(n=1, mode="ascii").encode() + b"1 2 3 0 0 1\n",
     "'x' must be one float"),
    ("counts_disagree", GOOD_HEAD.replace("SIZE 4 4 4 4 4 4", "SIZE 4 4 4 4 4").format(n=1, mode="ascii").encode()
     + b"1 2 3 0 0 1\n", "different numbers of fields"),
    ("points_vs_width", GOOD_HEAD.format(n=2, mode="ascii").replace("POINTS 2", "POINTS 3").encode()
     + b"1 2 3 0 0 1\n" * 3, "disagrees with WIDTH"),
    ("bad_number", GOOD_HEAD.format(n=1, mode="ascii").encode() + b"1 two 3 0 0 1\n", "is not a number"),
    ("short_ascii", GOOD_HEAD.format(n=3, mode="ascii").encode() + b"1 2 3 0 0 1\n", "truncated ASCII data"),
    ("negative_points", GOOD_HEAD.format(n=-1, mode="binary").encode(), "bad WIDTH"),
    ("huge_points", GOOD_HEAD.format(n=10 ** 12, mode="binary").encode() + bytes(24), "truncated binary data"),
    ("compressed", GOOD_HEAD.format(n=1, mode="binary_compressed").encode() + bytes(32), "binary_compressed"),
    ("far_away", GOOD_HEAD.format(n=1, mode="ascii").encode() + b"1e6 0 0 0 0 1\n", "outside the tree's range"),
])
def test_bad_input_is_a_clear_error_with_exit_2(tmp_path, name, body, message):
    pcd = tmp_path / f"{name}.pcd"
    pcd.write_bytes(body)
    r = subprocess.run([str(EXPORT), str(pcd), str(tmp_path / "out.bt")], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2, (r.returncode, r.stderr)   # never a signal (negative) or an abort
    assert message in r.stderr and r.stderr.count("\n") == 1, r.stderr
    assert not (tmp_path / "out.bt").exists() and not (tmp_path / "out.bt.tmp").exists()


def test_bad_arguments_and_a_missing_file(tmp_path):
    for args, message in ([[], "needs IN.pcd and OUT.bt"], [["--resolution", "-1", "a", "b"], "positive"],
                          [["--resolution", "nan", "a", "b"], "positive"], [["--bogus", "a", "b"], "unknown option"],
                          [[str(tmp_path / "missing.pcd"), str(tmp_path / "o.bt")], "cannot open"]):
        r = subprocess.run([str(EXPORT), *args], capture_output=True, text=True, timeout=30)
        assert r.returncode == 2 and message in r.stderr, (args, r.stderr)


def test_a_missing_or_failing_exporter_leaves_map_bt_out_with_a_warning(run, tmp_path, capsys):
    out, _ = run
    assert not export_formats.write_octomap(out / "points.pcd", tmp_path / "m.bt", CELL, binary=tmp_path / "nope")
    assert "map.bt not written" in capsys.readouterr().err and not (tmp_path / "m.bt").exists()
    bad = tmp_path / "bad.pcd"
    bad.write_bytes(GOOD_HEAD.format(n=10, mode="binary").encode())
    assert not export_formats.write_octomap(bad, tmp_path / "m.bt", CELL)
    err = capsys.readouterr().err
    assert "exited 2" in err and "truncated binary data" in err and not (tmp_path / "m.bt").exists()
