"""tiltmap import's readers and geometry: PCD (ascii, binary, binary_compressed), PLY, XYZ,
malformed files, poses and levelling."""
import math
import struct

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
        pts, origin = read_cloud(path)
        assert np.allclose(pts, cloud, atol=1e-5)
        assert np.allclose(origin, (0.1, 0.2, 1.5))


def test_pcd_binary_compressed_with_extra_fields(tmp_path, cloud):
    n = len(cloud)
    intensity = np.arange(n, dtype=np.float32)
    raw = cloud[:, 0].tobytes() + cloud[:, 1].tobytes() + cloud[:, 2].tobytes() + intensity.tobytes()
    packed = lzf_compress(raw)
    head = (f"VERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH {n}\n"
            f"HEIGHT 1\nVIEWPOINT 1 2 3 1 0 0 0\nPOINTS {n}\nDATA binary_compressed\n").encode()
    path = tmp_path / "c.pcd"
    path.write_bytes(head + struct.pack("<II", len(packed), len(raw)) + packed)
    pts, origin = read_cloud(path)
    assert np.allclose(pts, cloud)
    assert np.allclose(origin, (1, 2, 3))
    path.write_bytes(head + struct.pack("<II", len(packed), len(raw)) + packed[: len(packed) // 2])
    with pytest.raises(CloudError, match="truncated"):
        read_cloud(path)


def test_ply_and_xyz(tmp_path, cloud):
    n = len(cloud)
    head = f"ply\nformat binary_little_endian 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    (tmp_path / "c.ply").write_bytes(head.encode() + cloud.tobytes())
    assert np.allclose(read_cloud(tmp_path / "c.ply")[0], cloud)
    head_a = head.replace("binary_little_endian", "ascii")
    (tmp_path / "a.ply").write_text(head_a + "".join(f"{x} {y} {z}\n" for x, y, z in cloud))
    assert np.allclose(read_cloud(tmp_path / "a.ply")[0], cloud, atol=1e-6)
    (tmp_path / "c.xyz").write_text("# x y z\n" + "".join(f"{x},{y},{z}\n" for x, y, z in cloud))
    assert np.allclose(read_cloud(tmp_path / "c.xyz")[0], cloud, atol=1e-6)


@pytest.mark.parametrize("name, body, message", [
    ("t.pcd", b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 10\nHEIGHT 1\nPOINTS 10\nDATA binary\n" + b"\0" * 20, "truncated"),
    ("h.pcd", b"VERSION 0.7\nFIELDS x y\nSIZE 4 4\nTYPE F F\nPOINTS 1\nDATA ascii\n1 2\n", "no 'z' field"),
    ("n.pcd", b"VERSION 0.7\nFIELDS x y z\n", "header ends before DATA"),
    ("b.ply", b"ply\nformat binary_little_endian 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\nend_header\n\0\0", "truncated"),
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


def test_level_brings_a_room_from_a_sensor_frame_to_the_floor():
    scene = Scene.load(paths.SCENES / "office.json")
    scans = synthetic_sweep(scene, -45, 15, 1.0)
    world = np.concatenate([s["points"] for s in scans])[::3]
    origin_world = scans[0]["origins"][0]
    # the same cloud as a sensor would record it: sensor at the origin, axes turned arbitrarily
    R = rotation_rpy(math.radians(25), math.radians(-20), math.radians(130))  # within 45° of upright
    sensor = (world - origin_world) @ R
    Rl, tl = level_transform(sensor, np.zeros(3))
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
