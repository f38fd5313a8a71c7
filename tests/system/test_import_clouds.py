"""tiltmap import's readers and geometry: PCD (ascii, binary, binary_compressed), PLY, XYZ and
3DTK scans, compressed files, colours and intensities, malformed and self-contradictory files,
poses (3DTK's left-handed frame, trajectory files), levelling in any sensor frame; and the command
itself on bad input (one error, exit code 2, nothing written) and on a tabletop scan from a camera
(through the real services)."""
import gzip
import json
import lzma
import math
import re
import struct
import subprocess

import numpy as np
import pytest

from tiltmap import paths
from tiltmap.cloud_import import cloud_messages, level_transform, prepare_cloud
from tiltmap.cloud_io import CloudError, lzf_decompress, read_cloud, write_pcd
from tiltmap.scene import Scene, rotation_rpy, synthetic_sweep


def lzf_compress(data: bytes) -> bytes:
    """A small greedy LZF compressor (back references of 3..264 bytes within 8 kB), for tests."""
    out, lit, i = bytearray(), bytearray(), 0

    def flush():
        nonlocal lit
        while lit:
            chunk, lit = lit[:32], lit[32:]
            out.append(len(chunk) - 1)
            out.extend(chunk)

    while i < len(data):
        best_len, best_off = 0, 0
        for j in range(max(0, i - 8191), i):
            n = 0
            while n < 264 and i + n < len(data) and data[j + n] == data[i + n]:
                n += 1
            if n > best_len:
                best_len, best_off = n, i - j - 1
        if best_len >= 3:
            flush()
            n = best_len - 2
            if n < 7:
                out.append((n << 5) | (best_off >> 8))
            else:
                out.append((7 << 5) | (best_off >> 8))
                out.append(n - 7)
            out.append(best_off & 0xFF)
            i += best_len
        else:
            lit.append(data[i])
            i += 1
    flush()
    return bytes(out)


@pytest.fixture(scope="module")
def cloud():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-2, 2, (200, 3)).astype(np.float32)
    pts[:50] = pts[0]  # repeats, so the compressor finds back references
    return pts


def test_lzf_round_trip():
    data = b"abcabcabcabcabcXYZ" * 40 + bytes(range(256))
    assert lzf_decompress(lzf_compress(data), len(data)) == data
    with pytest.raises(CloudError):
        lzf_decompress(lzf_compress(data)[:-5], len(data))


def test_pcd_ascii_and_binary(tmp_path, cloud):
    for mode in ("ascii", "binary"):
        path = tmp_path / f"c_{mode}.pcd"
        write_pcd(path, cloud, origin=(0.1, 0.2, 1.5), mode=mode)
        c = read_cloud(path)
        assert np.allclose(c.points, cloud, atol=1e-5)
        assert np.allclose(c.origin, (0.1, 0.2, 1.5))
        assert c.attrs == {} and c.dropped == {"nan": 0, "invalid_beams": 0}


def test_pcd_binary_compressed_with_extra_fields(tmp_path, cloud):
    n = len(cloud)
    intensity = np.arange(n, dtype=np.float32)
    raw = cloud[:, 0].tobytes() + cloud[:, 1].tobytes() + cloud[:, 2].tobytes() + intensity.tobytes()
    packed = lzf_compress(raw)
    head = (f"VERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH {n}\n"
            f"HEIGHT 1\nVIEWPOINT 1 2 3 1 0 0 0\nPOINTS {n}\nDATA binary_compressed\n").encode()
    path = tmp_path / "c.pcd"
    path.write_bytes(head + struct.pack("<II", len(packed), len(raw)) + packed)
    c = read_cloud(path)
    assert np.allclose(c.points, cloud)
    assert np.allclose(c.origin, (1, 2, 3))
    assert np.array_equal(c.attrs["intensity"], intensity)  # an extra field read is kept
    path.write_bytes(head + struct.pack("<II", len(packed), len(raw)) + packed[: len(packed) // 2])
    with pytest.raises(CloudError, match="truncated"):
        read_cloud(path)


def test_ply_and_xyz(tmp_path, cloud):
    n = len(cloud)
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {n}\n"
            "property float x\nproperty float y\nproperty float z\nend_header\n")
    (tmp_path / "c.ply").write_bytes(head.encode() + cloud.tobytes())
    assert np.allclose(read_cloud(tmp_path / "c.ply")[0], cloud)
    head_a = head.replace("binary_little_endian", "ascii")
    (tmp_path / "a.ply").write_text(head_a + "".join(f"{x} {y} {z}\n" for x, y, z in cloud))
    assert np.allclose(read_cloud(tmp_path / "a.ply")[0], cloud, atol=1e-6)
    (tmp_path / "c.xyz").write_text("# x y z\n" + "".join(f"{x},{y},{z}\n" for x, y, z in cloud))
    assert np.allclose(read_cloud(tmp_path / "c.xyz")[0], cloud, atol=1e-6)


@pytest.mark.parametrize("name, body, message", [
    ("t.pcd", b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 10\nHEIGHT 1\nPOINTS 10\n"
              b"DATA binary\n" + b"\0" * 20, "truncated"),
    ("h.pcd", b"VERSION 0.7\nFIELDS x y\nSIZE 4 4\nTYPE F F\nPOINTS 1\nDATA ascii\n1 2\n", "no 'z' field"),
    ("n.pcd", b"VERSION 0.7\nFIELDS x y z\n", "header ends before DATA"),
    ("b.ply", b"ply\nformat binary_little_endian 1.0\nelement vertex 5\nproperty float x\nproperty float y\n"
              b"property float z\nend_header\n\0\0", "truncated"),
    ("x.xyz", b"1 2 3\n4 five 6\n", "bad number"),
    ("e.xyz", b"# nothing\n", "no points"),
    ("u.obj", b"v 1 2 3\n", "unknown cloud format"),
])
def test_malformed_files_are_clear_errors(tmp_path, name, body, message):
    (tmp_path / name).write_bytes(body)
    with pytest.raises(CloudError, match=message):
        read_cloud(tmp_path / name)


def test_pose_units_range_gate_and_messages():
    pts = np.array([[1000.0, 0, 0], [0, 2000.0, 0], [10.0, 0, 0]])
    c = prepare_cloud("t", pts, None, units="mm", origin=(0, 0, 0), pose=(1, 2, 0.5, 0, 0, 90), min_range=0.05)
    assert len(c.points) == 2  # the 10 mm self-hit is gone
    assert np.allclose(c.points[0], (1, 3, 0.5)) and np.allclose(c.points[1], (-1, 2, 0.5))
    assert np.allclose(c.origin, (1, 2, 0.5))
    msgs = cloud_messages(c, 0, 1)
    assert len(msgs) == 1 and msgs[0].npoints == 2 and msgs[0].norigins == 1
    assert msgs[0].variance[0] == pytest.approx(0.01 ** 2)


@pytest.mark.parametrize("up, rpy_deg", [(None, (25, -20, 130)),          # 32° off upright, no hint
                                         ((0.0, 0.0, 1.0), (18, -13, 130))])  # 22°: within --up's 30°
def test_level_brings_a_room_from_a_sensor_frame_to_the_floor(up, rpy_deg):
    """The office as a sensor turned off upright records it, levelled by the automatic rule and by
    the --up rule."""
    scene = Scene.load(paths.SCENES / "office.json")
    scans = synthetic_sweep(scene, -45, 15, 1.0)
    world = np.concatenate([s["points"] for s in scans])[::3]
    origin_world = scans[0]["origins"][0]
    # the same cloud as a sensor would record it: sensor at the origin, axes turned arbitrarily
    R = rotation_rpy(*np.radians(rpy_deg))
    sensor = (world - origin_world) @ R
    Rl, tl = level_transform(sensor, np.zeros(3), up)
    leveled = sensor @ Rl.T + tl
    # the floor (points that were at z = 0 in the world) is now at z = 0 and level
    floor = np.abs(world[:, 2]) < 1e-6
    assert floor.sum() > 1000
    assert np.abs(leveled[floor, 2]).max() < 0.02
    # the sensor is at its true height above it, and the table top at its own
    assert (Rl @ np.zeros(3) + tl)[2] == pytest.approx(origin_world[2], abs=0.02)
    table = np.abs(world[:, 2] - 0.75) < 1e-6
    assert table.sum() > 20
    assert np.abs(leveled[table, 2] - 0.75).max() < 0.03


# ------------------------------------------------------------------ compressed files, attributes
def test_compressed_files_are_read_directly(tmp_path, cloud):
    write_pcd(tmp_path / "c.pcd", cloud, origin=(1, 2, 3))
    (tmp_path / "c.pcd.gz").write_bytes(gzip.compress((tmp_path / "c.pcd").read_bytes()))
    (tmp_path / "c.xyz.xz").write_bytes(lzma.compress("".join(f"{x} {y} {z}\n" for x, y, z in cloud).encode()))
    a, b = read_cloud(tmp_path / "c.pcd.gz"), read_cloud(tmp_path / "c.xyz.xz")
    assert np.allclose(a.points, cloud) and np.allclose(a.origin, (1, 2, 3))
    assert np.allclose(b.points, cloud, atol=1e-6)
    (tmp_path / "bad.pcd.xz").write_bytes(lzma.compress(b"VERSION 0.7\n")[:-8])
    with pytest.raises(CloudError, match="bad.pcd.xz: cannot decompress"):
        read_cloud(tmp_path / "bad.pcd.xz")


def test_pcd_rgb_intensity_and_nan_rows_are_kept_aligned(tmp_path, cloud):
    n = len(cloud)
    rgb = (np.arange(n, dtype=np.uint32) * 0x010203) & 0xFFFFFF
    rgb[:3] = [0xFF0000, 0x00FF00, 0x0000FF]
    intensity = np.linspace(0, 1, n).astype(np.float32)
    pts = cloud.copy()
    pts[[5, 17, 40]] = np.nan  # an organized cloud's missing returns
    for mode in ("binary", "ascii"):
        write_pcd(tmp_path / f"{mode}.pcd", pts, attrs={"rgb": rgb, "intensity": intensity}, mode=mode, height=2)
        c = read_cloud(tmp_path / f"{mode}.pcd")
        keep = np.isfinite(pts).all(axis=1)
        assert c.dropped["nan"] == 3 and len(c.points) == n - 3
        assert np.allclose(c.points, cloud[keep], atol=1e-5)
        assert c.attrs["rgb"].dtype == np.uint32 and np.array_equal(c.attrs["rgb"], rgb[keep])  # exact bits
        assert c.attrs["intensity"].dtype == np.float32 and np.allclose(c.attrs["intensity"], intensity[keep])
    # rgba as an unsigned integer field (alpha dropped), ascii
    head = ("VERSION 0.7\nFIELDS x y z rgba\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\n"
            "DATA ascii\n")
    (tmp_path / "u.pcd").write_text(head + f"0 0 1 {0xFF102030}\n1 0 1 {0x80A0B0C0}\n")
    assert list(read_cloud(tmp_path / "u.pcd").attrs["rgb"]) == [0x102030, 0xA0B0C0]


def test_ply_colours_and_intensity(tmp_path, cloud):
    n = len(cloud)
    rec = np.zeros(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"),
                             ("blue", "u1"), ("scalar_Intensity", "<f4")])
    rec["x"], rec["y"], rec["z"] = cloud.T
    rec["red"], rec["green"], rec["blue"] = np.arange(n) % 256, 7, 255 - np.arange(n) % 256
    rec["scalar_Intensity"] = np.arange(n) * 0.5
    head = (f"ply\nformat binary_little_endian 1.0\ncomment CloudCompare style\nelement vertex {n}\n"
            "property float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\n"
            "property uchar blue\nproperty float scalar_Intensity\nend_header\n")
    (tmp_path / "c.ply").write_bytes(head.encode() + rec.tobytes())
    c = read_cloud(tmp_path / "c.ply")
    expect = (rec["red"].astype(np.uint32) << 16) | (7 << 8) | rec["blue"].astype(np.uint32)
    assert np.array_equal(c.attrs["rgb"], expect)
    assert np.allclose(c.attrs["intensity"], rec["scalar_Intensity"])
    ascii_head = head.replace("binary_little_endian", "ascii")
    rows = "".join(f"{r['x']} {r['y']} {r['z']} {r['red']} {r['green']} {r['blue']} {r['scalar_Intensity']}\n"
                   for r in rec)
    (tmp_path / "a.ply").write_text(ascii_head + rows)
    assert np.array_equal(read_cloud(tmp_path / "a.ply").attrs["rgb"], expect)


PCD_HEAD = ("# a comment\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {w}\nHEIGHT {h}\n"
            "POINTS {n}\nDATA ascii\n")
PLY_HEAD = ("ply\nformat ascii 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
            "end_header\n")


@pytest.mark.parametrize("name, body, where", [
    ("wh.pcd", PCD_HEAD.format(w=5, h=2, n=9) + "1 2 3\n" * 9, "wh.pcd:9: POINTS 9 but WIDTH x HEIGHT"),
    ("row.pcd", PCD_HEAD.format(w=3, h=1, n=3) + "1 2 3\n1 2\n1 2 3\n", "row.pcd:12: 2 values, FIELDS/COUNT say 3"),
    ("long.pcd", PCD_HEAD.format(w=2, h=1, n=2) + "1 2 3\n1 2 3\n1 2 3\n", "long.pcd:13: more rows than"),
    ("short.pcd", PCD_HEAD.format(w=3, h=1, n=3) + "1 2 3\n1 2 3\n", "short.pcd:13: truncated ASCII data"),
    ("count.ply", PLY_HEAD.format(n=2) + "1 2 3\n1 2 3\n1 2 3\n",
     "count.ply:10: more rows than the header's vertex count 2"),
    ("row.ply", PLY_HEAD.format(n=3) + "1 2 3\n1 2 3 4\n1 2 3\n", "row.ply:9: 4 values, the vertex element has 3"),
    ("num.ply", PLY_HEAD.format(n=2) + "1 2 3\n1 x 3\n", "num.ply:9: bad number 'x'"),
])
def test_header_and_data_that_disagree_are_refused_at_their_line(tmp_path, name, body, where):
    (tmp_path / name).write_text(body)
    with pytest.raises(CloudError) as e:
        read_cloud(tmp_path / name)
    assert str(e.value).startswith(str(tmp_path / where)), str(e.value)


# ------------------------------------------------------------------ 3DTK scans
def write_3dtk(folder, k, rows, pose=None, newline_at_end=True):
    text = "".join(f"{x} {y} {z}\n" for x, y, z in rows)
    (folder / f"scan{k:03d}.3d").write_text(text if newline_at_end else text.rstrip("\n"))
    if pose is not None:
        (folder / f"scan{k:03d}.pose").write_text(pose)


def test_3dtk_frame_units_invalid_beams_and_pose(tmp_path):
    from tiltmap.cloud_io import C_3DTK, pose_from_3dtk, rx_ry_rz
    rows = [(100, 50, 200),     # 1 m right, 0.5 m up, 2 m forward
            (10.1, 0, 0),       # "no echo" marker: closer than 48
            (0, 0, 3276.4),     # a max-range reading
            (-30, -40, 60)]     # 81 cm away: valid
    write_3dtk(tmp_path, 0, rows, "100 20 0\n0 90 0\n")
    (tmp_path / "config.ini").write_text("max=3276 # maximum point distance\nmin=48   # minimum\n")
    c = read_cloud(tmp_path / "scan000.3d")
    assert c.units == "cm" and c.dropped == {"invalid_beams": 2, "nan": 0}
    # (x, y, z)_3dtk -> (z, -x, y): forward, left, up
    assert np.allclose(c.points, [(200, -100, 50), (60, 30, -40)])
    assert np.allclose(c.origin, 0) and np.allclose(c.up, (0, 0, 1))
    R, t = c.pose
    assert np.allclose(t, (0, -100, 20))  # 1 m right = -y, 20 cm up = +z
    # 3DTK's ry = +90° turns forward (z) to the right (x): a yaw of -90° in the project's frame
    assert np.allclose(R, rotation_rpy(0, 0, math.radians(-90)), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    # for any pose: transforming in 3DTK's frame then converting = converting then transforming
    rng = np.random.default_rng(1)
    for _ in range(20):
        Rl = rx_ry_rz(*rng.uniform(-math.pi, math.pi, 3))
        tl = rng.normal(0, 100, 3)
        p = rng.normal(0, 500, (10, 3))
        Rr, tr = pose_from_3dtk(Rl, tl)
        assert np.allclose((p @ Rl.T + tl) @ C_3DTK.T, (p @ C_3DTK.T) @ Rr.T + tr)
        assert np.linalg.det(Rr) == pytest.approx(1.0) and np.allclose(Rr @ Rr.T, np.eye(3))
    # and through prepare_cloud, in metres: the point 2 m ahead of a sensor turned right is 2 m to its right
    w = prepare_cloud("s", c.points, c.origin, units="cm", pose=(R, t * 0.01))
    assert np.allclose(w.origin, (0, -1, 0.2)) and np.allclose(w.points[0], (0 - 1.0, -1 - 2.0, 0.2 + 0.5))


def test_3dtk_folder_header_line_and_compression(tmp_path):
    from tiltmap.cloud_io import cloud_files_in
    write_3dtk(tmp_path, 1, [(100, 0, 100)], "0 0 0\n0 0 0\n")
    (tmp_path / "scan000.3d.xz").write_bytes(lzma.compress(b"2 x 1\n100 0 100\n0 0 300\n"))  # "W x H" first line
    (tmp_path / "scan000.pose").write_text("0 0 0\n0 0 0\n")
    (tmp_path / "notes.txt").write_text("not a scan")
    files = cloud_files_in(tmp_path)
    assert [f.name for f in files] == ["scan000.3d.xz", "scan001.3d"]
    assert len(read_cloud(files[0]).points) == 2
    # no config.ini: the UOS gates (48 cm, 3276 cm) in the scan's units
    write_3dtk(tmp_path, 2, [(0, 0, 30), (0, 0, 100)])
    c = read_cloud(tmp_path / "scan002.3d")
    assert c.pose is None and len(c.points) == 1 and c.dropped["invalid_beams"] == 1
    assert len(read_cloud(tmp_path / "scan002.3d", units="mm").points) == 0  # 48 cm = 480 mm


@pytest.mark.parametrize("body, pose, where", [
    ("1 2 3\n4 5\n6 7 8\n", None, "scan000.3d:2: 2 values, expected x y z"),
    ("1 2 3\n4 5 6\n7 8 9", None, "scan000.3d:3: the file ends in the middle of a line"),
    ("1 2 3\n4 5 x\n", None, "scan000.3d:2: bad number 'x'"),
    ("100 0 0\n", "0 0 0\n", "scan000.pose:2: expected rx ry rz in degrees, the file ends"),
    ("100 0 0\n", "0 0\n1 2 3\n", "scan000.pose:1: expected tx ty tz (3 numbers)"),
])
def test_bad_3dtk_files_name_their_line(tmp_path, body, pose, where):
    (tmp_path / "scan000.3d").write_text(body)
    if pose is not None:
        (tmp_path / "scan000.pose").write_text(pose)
    with pytest.raises(CloudError) as e:
        read_cloud(tmp_path / "scan000.3d")
    assert str(e.value).startswith(str(tmp_path / where)), str(e.value)


# ------------------------------------------------------------------ trajectory files, --up
def test_poses_file_named_and_tum(tmp_path):
    from tiltmap.cloud_import import PoseFileError, match_poses, quaternion_matrix, read_poses
    named = tmp_path / "named.txt"
    named.write_text("# name x y z roll pitch yaw\nscan001 1 2 0.5 0 0 90\nscan000.3d 0 0 0 0 0 0  # origin\n"
                     "other.pcd 9 9 9 0 0 0\n")
    poses = match_poses(read_poses(named), ["d/scan000.3d.xz", "d/scan001.3d.xz"], named)
    assert [p.line for p in poses] == [3, 2]
    assert (np.allclose(poses[1].translation, (1, 2, 0.5)) and
            np.allclose(poses[1].rotation, rotation_rpy(0, 0, math.pi / 2)))
    with pytest.raises(PoseFileError, match="no pose for d/scan002.pcd"):
        match_poses(read_poses(named), ["d/scan002.pcd"], named)
    tum = tmp_path / "tum.txt"
    half = math.sqrt(0.5)
    tum.write_text(f"0.0 0 0 0 0 0 0 1\n1.5 1 0 0 0 0 {half} {half}\n")
    poses = match_poses(read_poses(tum), ["a.pcd", "b.pcd"], tum)  # in order
    assert np.allclose(poses[1].rotation, rotation_rpy(0, 0, math.pi / 2))
    assert np.allclose(quaternion_matrix(0, 0, half, half), rotation_rpy(0, 0, math.pi / 2))
    with pytest.raises(PoseFileError, match=r"tum.txt:2: 2 TUM poses for 3 clouds"):
        match_poses(read_poses(tum), ["a.pcd", "b.pcd", "c.pcd"], tum)
    for text, message in [("a 1 2 3 0 0 0\n0 1 2 3 0 0 0 1\n", r"bad.txt:2: a tum line in a file of named lines"),
                          ("a 1 2 3 0 0\n", r"bad.txt:1: expected `NAME x y z roll pitch yaw`"),
                          ("a 1 2 3 0 0 zero\n", r"bad.txt:1: bad number"),
                          ("a 1 2 3 0 0 0\na 1 2 3 0 0 0\n", r"bad.txt:2: a second pose for 'a'"),
                          ("0 1 2 3 0 0 0 0\n", r"bad.txt:1: the quaternion"),
                          ("# only a comment\n", r"bad.txt: no poses")]:
        (tmp_path / "bad.txt").write_text(text)
        with pytest.raises(PoseFileError, match=message):
            read_poses(tmp_path / "bad.txt")


def test_up_axes():
    from tiltmap.cloud_import import parse_up
    assert np.allclose(parse_up("z"), (0, 0, 1)) and np.allclose(parse_up("-y"), (0, -1, 0))
    assert np.allclose(parse_up("+x"), (1, 0, 0)) and np.allclose(parse_up("0,-2,0"), (0, -1, 0))
    for bad in ("w", "0,0,0", "1,2", "up"):
        with pytest.raises(ValueError, match="--up"):
            parse_up(bad)


# ------------------------------------------------------------------ levelling in a camera's frame
TABLE_TOP_Z = 0.72


def tabletop_scene() -> Scene:
    """A floor, a wall 2.9 m ahead, a table 0.72 m high (top 1.2 x 0.8 m) on four legs, a box on it."""
    boxes = [
        {"name": "floor", "center": [1.5, 0.0, -0.05], "size": [4.0, 5.0, 0.1], "label": "floor"},
        {"name": "wall", "center": [2.95, 0.0, 1.25], "size": [0.1, 5.0, 2.5], "label": "wall"},
        {"name": "top", "center": [1.9, 0.0, TABLE_TOP_Z - 0.015], "size": [1.2, 0.8, 0.03], "label": "table"},
        {"name": "box", "center": [2.0, 0.15, TABLE_TOP_Z + 0.125], "size": [0.3, 0.3, 0.25], "label": "obstacle"},
    ]
    for k, (dx, dy) in enumerate([(-0.55, -0.35), (0.55, -0.35), (-0.55, 0.35), (0.55, 0.35)]):
        boxes.append({"name": f"leg{k}", "center": [1.9 + dx, dy, (TABLE_TOP_Z - 0.03) / 2],
                      "size": [0.05, 0.05, TABLE_TOP_Z - 0.03], "label": "obstacle"})
    return Scene.from_dict({"robot": {"x": 0, "y": 0}, "mount": {"h0": 1.0}, "boxes": boxes})


def camera_scan(scene: Scene, height: float = 1.25, pitch_deg: float = 35.0, step_deg: float = 0.4):
    """A depth camera's cloud in its own frame (z forward, x right, y down), 80° x 60° field of
    view, at `height` above the floor looking down `pitch_deg`: points, the box each hit, and the
    camera's rotation into the world."""
    axes = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # columns: x_c, y_c, z_c in the world
    R_wc = rotation_rpy(0.0, math.radians(pitch_deg), 0.0) @ axes
    u, v = np.meshgrid(np.tan(np.radians(np.arange(-40, 40 + 1e-9, step_deg))),
                       np.tan(np.radians(np.arange(-30, 30 + 1e-9, step_deg))))
    d = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r, which = scene.raycast(np.array([0.0, 0.0, height]), d @ R_wc.T, max_range=6.0, return_box=True)
    hit = np.isfinite(r)
    return d[hit] * r[hit, None], which[hit], R_wc


@pytest.mark.parametrize("pitch_deg", [20.0, 35.0, 55.0])
def test_level_finds_the_floor_in_a_camera_frame_without_a_hint(pitch_deg):
    """The frame has z forward (a SICK LMS400 or a depth camera): the floor is found by the rule,
    not by an axis, and comes out at z = 0 with the table at its height."""
    from tiltmap.cloud_import import find_floor
    scene = tabletop_scene()
    pts, which, R_wc = camera_scan(scene, pitch_deg=pitch_deg)
    choice = find_floor(pts, np.zeros(3))
    floor_true = R_wc.T @ np.array([0.0, 0.0, 1.0])  # the world's up in the camera frame
    assert math.degrees(math.acos(min(1.0, choice.normal @ floor_true))) < 0.5
    assert choice.chosen.height == pytest.approx(1.25, abs=0.02)
    Rl, tl = level_transform(pts, np.zeros(3))
    leveled = pts @ Rl.T + tl
    world_z = (pts @ R_wc.T)[:, 2] + 1.25  # every point's true height: floor 0, table top 0.72, ...
    assert np.abs(leveled[:, 2] - world_z).max() < 0.01
    # the old default (+z = up) takes the camera's forward axis for up: no floor there
    with pytest.raises(ValueError, match="no plane looks like a floor"):
        find_floor(pts, np.zeros(3), up=(0.0, 0.0, 1.0))


def test_level_up_axis_allows_30_degrees():
    from tiltmap.cloud_import import find_floor
    pts, _, _ = camera_scan(tabletop_scene(), pitch_deg=35.0)
    with pytest.raises(ValueError, match=r"35° from --up \(more than 30°\)"):
        find_floor(pts, np.zeros(3), up=(0.0, -1.0, 0.0))
    pts, _, R_wc = camera_scan(tabletop_scene(), pitch_deg=25.0)
    choice = find_floor(pts, np.zeros(3), up=(0.0, -1.0, 0.0))
    assert choice.normal @ (R_wc.T @ np.array([0.0, 0.0, 1.0])) > math.cos(math.radians(0.5))


def test_level_of_several_clouds_keeps_them_registered():
    """Two sweeps of the office from two places, posed in a tilted frame: levelled together, their
    sensors keep their distance and the floor of both is z = 0."""
    from tiltmap.cloud_import import level_clouds
    scene = Scene.load(paths.SCENES / "office.json")
    tilt = rotation_rpy(math.radians(8), math.radians(-5), 0)  # the frame both poses are in
    clouds = []
    for pan in (0, 180):
        scans = synthetic_sweep(scene, -45, 15, 1.0, pan_deg=pan)
        pts = np.concatenate([s["points"] for s in scans])[::3]
        o = scans[0]["origins"][0]
        clouds.append(prepare_cloud(f"p{pan}", pts @ tilt.T, o @ tilt))
        clouds[-1].origin = tilt @ o
    truth = [c.points @ tilt for c in clouds]
    gap = np.linalg.norm(clouds[0].origin - clouds[1].origin)
    choice = level_clouds(clouds)
    assert np.linalg.norm(clouds[0].origin - clouds[1].origin) == pytest.approx(gap, abs=1e-9)
    for c, w in zip(clouds, truth):
        floor = np.abs(w[:, 2]) < 1e-6
        assert np.abs(c.points[floor, 2]).max() < 0.02
    assert "runner-up" in choice.report()


# ------------------------------------------------------------------ the command on bad input
def tiltmap_import(*args, env=None, timeout=240):
    return subprocess.run([str(paths.REPO / "tiltmap"), "import", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, env=env)


def corridor_scan_cm() -> np.ndarray:
    """Scan 0 of the real corridor (tests/data/real/3dtk_uos_corridor), as its file has it (cm)."""
    text = lzma.decompress((paths.REPO / "tests/data/real/3dtk_uos_corridor/scan000.3d.xz").read_bytes())
    return np.array(text.split(), dtype=float).reshape(-1, 3)


@pytest.mark.parametrize("case", ["two_numbers", "cut_mid_line", "pose_line_missing", "cm_read_as_m",
                                  "pcd_header_lies", "tum_count"])
def test_bad_input_is_one_error_exit_2_and_nothing_written(tmp_path, case):
    data = tmp_path / "data"
    data.mkdir()
    good = "".join(f"{x} {y} {z}\n" for x, y, z in [(100, -40, 200), (-80, -40, 150), (0, 120, 300)] * 20)
    write_3dtk(data, 0, [], "0 0 0\n0 0 0\n")
    (data / "scan000.3d").write_text(good)
    write_3dtk(data, 1, [], "150 0 0\n0 0 0\n")
    (data / "scan001.3d").write_text(good)
    args, where = [data], None
    if case == "two_numbers":
        (data / "scan001.3d").write_text(good + "12.5 40\n" + good)
        where = f"{data / 'scan001.3d'}:61: 2 values, expected x y z"
    elif case == "cut_mid_line":
        (data / "scan001.3d").write_text(good + "12.5 40 3")
        where = f"{data / 'scan001.3d'}:61: the file ends in the middle of a line"
    elif case == "pose_line_missing":
        (data / "scan001.pose").write_text("150 0 0\n")
        where = f"{data / 'scan001.pose'}:2: expected rx ry rz"
    elif case == "cm_read_as_m":
        np.savetxt(data / "corridor.xyz", corridor_scan_cm(), fmt="%.4f")
        args, where = [data / "corridor.xyz"], f"{data / 'corridor.xyz'}: the cloud is "
    elif case == "pcd_header_lies":
        (data / "c.pcd").write_text(PCD_HEAD.format(w=4, h=1, n=3) + "1 2 3\n" * 3)
        args, where = [data / "scan000.3d", data / "c.pcd"], f"{data / 'c.pcd'}:9: POINTS 3 but WIDTH x HEIGHT"
    elif case == "tum_count":
        (data / "tum.txt").write_text("0 0 0 0 0 0 0 1\n")
        args, where = [data, "--poses", data / "tum.txt"], f"{data / 'tum.txt'}:1: 1 TUM poses for 2 clouds"
    out = tmp_path / "out"
    r = tiltmap_import(*args, "--level", "--out", out)
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert r.returncode == 2, r.stderr
    assert len(lines) == 1 and lines[0].startswith(f"tiltmap import: {where}"), r.stderr
    if case == "cm_read_as_m":  # ~35 m of corridor read as 3.5 km
        assert re.search(r"is \d{4} m across read in m: more than 1 km.*--units cm gives \d\d m", lines[0])
    assert not out.exists()


# ------------------------------------------------------------------ a tabletop scan, mapped
@pytest.fixture(scope="module")
def tabletop_pcd(tmp_path_factory):
    """The tabletop seen by a camera 1.25 m above the floor looking down 28° (within --up's 30°),
    as a PCD in the camera's frame with a colour and an intensity per point."""
    scene = tabletop_scene()
    pts, which, _ = camera_scan(scene, pitch_deg=28.0, step_deg=0.35)
    palette = np.array([0x808080, 0xF0F0F0, 0x8B4513, 0xD02020] + [0x202020] * 4, dtype=np.uint32)
    path = tmp_path_factory.mktemp("tabletop") / "tabletop.pcd"
    rgb, intensity = palette[which], (which + 1).astype(np.float32) / 10
    write_pcd(path, pts, origin=(0, 0, 0), attrs={"rgb": rgb, "intensity": intensity})
    return path, rgb, intensity


@pytest.mark.parametrize("up", [None, "-y"])
def test_tabletop_scan_levelled_floor_and_table(tmp_path, bus, tabletop_pcd, up):
    path, rgb, intensity = tabletop_pcd
    out = tmp_path / "out"
    r = tiltmap_import(path, "--level", *(["--up", up] if up else []), "--out", out,
                       env=bus.env | {"TILTMAP_RUN_LCM_URL": bus.url})
    assert r.returncode == 0, r.stderr[-3000:]
    assert "--level (" in r.stderr and "runner-up" in r.stderr
    planes = json.loads((out / "planes.json").read_text())
    floors = [p for p in planes if p["label"] == "floor"]
    assert floors, [(p["label"], p["point"]) for p in planes]
    floor = max(floors, key=lambda p: len(p["inliers"]))
    assert math.degrees(math.acos(abs(floor["normal"][2]))) < 1.0
    assert abs(floor["point"][2]) < 0.02
    tables = [p for p in planes if p["label"] == "table" and abs(p["point"][2] - TABLE_TOP_Z) < 0.03]
    assert tables, [(p["label"], round(p["point"][2], 3)) for p in planes]
    assert math.degrees(math.acos(abs(tables[0]["normal"][2]))) < 2.0
    # the colours and intensities went along with their points into points.pcd
    summary = json.loads((out / "summary.json").read_text())
    assert summary["parameters"]["point_attributes"] == ["intensity", "rgb"]
    back = read_cloud(out / "points.pcd")
    if len(back.points) == len(rgb):  # every datagram arrived: the same rows in the same order
        assert np.array_equal(back.attrs["rgb"], rgb) and np.allclose(back.attrs["intensity"], intensity)
