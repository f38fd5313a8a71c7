"""render.py: map.png / planes.png judged by their pixels, as a person looking at them would."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data"))
import viewer_synth as vs  # noqa: E402

from tiltmap.png import read_png  # noqa: E402
from tiltmap.render import (BLUE, PLANE_PALETTE, RED, BlockColumns, RenderError,  # noqa: E402
                            render_image, render_map)

REPO = Path(__file__).resolve().parents[2]


def reds(img):
    r, g, b = (img[..., k].astype(int) for k in range(3))
    return (r > 110) & (r > 2 * g) & (r > 2 * b)


def blues(img):
    r, g, b = (img[..., k].astype(int) for k in range(3))
    return (b > 110) & (b > 1.6 * r) & (b > 1.3 * g)


def near(img, colour, tol=40):
    """Pixels of `colour` under any of the renderer's shades (0.7 .. 1.0)."""
    c = np.asarray(colour, float)
    best = np.zeros(img.shape[:2], bool)
    for shade in (1.0, 0.86, 0.7, 0.78, 0.67, 0.55):
        best |= np.abs(img.astype(float) - c * shade).max(axis=2) < tol * shade
    return best


@pytest.fixture(scope="module")
def office():
    scene, scans = vs.office_sweep_points(1.0)
    body = vs.blocks_from_points(np.concatenate([s["points"] for s in scans]))
    return body, vs.synth_planes(body)


def test_map_png_shows_vertical_red_and_horizontal_blue(office, tmp_path):
    body, _ = office
    path = render_map(body, tmp_path / "map.png")
    img = read_png(path)
    assert 650 <= img.shape[0] <= 900 and img.shape[1] == 1000
    pic = img[:700]
    nred, nblue = reds(pic).sum(), blues(pic).sum()
    # walls (vertical) and floor (horizontal) both cover a good share of the picture
    assert nred > 8_000, nred
    assert nblue > 50_000, nblue
    white = (pic == 255).all(axis=2).sum()
    assert white < 0.92 * pic.shape[0] * pic.shape[1]
    # the legend strip names both kinds with swatches of the kind colours
    legend = img[700:]
    assert (np.abs(legend.astype(int) - RED).max(axis=2) == 0).sum() >= 100
    assert (np.abs(legend.astype(int) - BLUE).max(axis=2) == 0).sum() >= 100


def test_planes_png_colours_each_plane(office, tmp_path):
    body, planes = office
    path = render_map(body, tmp_path / "planes.png", color_by="plane", planes=planes)
    img = read_png(path)
    pic = img[:700]
    assert planes.nplanes >= 4
    ids = sorted(p.id for p in planes.planes)
    for k, pid in enumerate(ids):
        share = near(pic, PLANE_PALETTE[k % len(PLANE_PALETTE)]).sum()
        ninl = next(p.ninliers for p in planes.planes if p.id == pid)
        assert share > min(150, ninl), (pid, share)
    # the floor (the biggest plane) dominates; kind colours are gone
    floor = near(pic, PLANE_PALETTE[ids.index(next(p.id for p in planes.planes if p.label == 1))]).sum()
    assert floor > 30_000
    assert blues(pic).sum() < 0.02 * floor
    # the same picture from an explicit per-block id array
    pob = np.full(body.nblocks, -1)
    for p in planes.planes:
        pob[p.inlier_block] = p.id
    img2 = render_image(body, "plane", plane_of_block=pob, planes=planes)
    assert np.array_equal(img2, img)


def _blocks(spec, cell=0.05):
    """BlockColumns from (i, j, z, height, kind) tuples."""
    a = np.array(spec, float)
    i, j = a[:, 0].astype(int), a[:, 1].astype(int)
    return BlockColumns(cell, (0.0, 0.0), i, j, (i + 0.5) * cell, (j + 0.5) * cell, a[:, 2], a[:, 3],
                        a[:, 4].astype(np.int8))


def test_nearer_blocks_hide_farther_ones():
    # a floor patch of 10 x 10 cells; the camera looks from -x, -y (azimuth -125°)
    floor = [(i, j, 0.0, 0.0, 0) for i in range(10) for j in range(10)]
    alone = blues(render_image(_blocks(floor), title="", cutaway=False))
    # a 1 m tall wall of cells on the camera's side of the patch hides part of it...
    wall_front = [(i, -1, 1.0, 1.0, 1) for i in range(10)]
    front = render_image(_blocks(floor + wall_front), title="", cutaway=False)
    # ...the same wall behind the patch hides none of it
    wall_back = [(i, 10, 1.0, 1.0, 1) for i in range(10)]
    back = render_image(_blocks(floor + wall_back), title="", cutaway=False)
    # compare in the frame of the floor: both fits share the floor's x extent but rescale, so
    # count the floor's share of the drawn pixels instead of pixel positions
    def floor_share(img):
        pic = img[:700]
        b, r = blues(pic).sum(), reds(pic).sum()
        return b / (b + r)
    assert alone.sum() > 0
    assert reds(back[:700]).sum() > 0 and reds(front[:700]).sum() > 0
    assert floor_share(front) < floor_share(back) - 0.1, (floor_share(front), floor_share(back))


def test_cutaway_makes_the_near_walls_see_through(office):
    body, _ = office
    c = vs.columns(body)
    # colour the floor alone (as "plane 0") to count how much of it the picture shows
    floor_only = np.where((c["kind"] == 0) & (np.abs(c["z"]) < 0.04), 0, -1)

    def floor_pixels(img):      # the floor's green, pure or seen through a see-through wall
        r, g, b = (img[:700, :, k].astype(int) for k in range(3))
        return ((g > r + 40) & (g > b + 40)).sum()

    opaque = render_image(body, "plane", plane_of_block=floor_only, cutaway=False)
    cut = render_image(body, "plane", plane_of_block=floor_only)
    # the near walls no longer hide the floor: more of it shows in its own colour
    assert floor_pixels(cut) > floor_pixels(opaque) + 3000, (floor_pixels(cut), floor_pixels(opaque))
    k_opaque, k_cut = render_image(body, cutaway=False)[:700], render_image(body)[:700]
    assert reds(k_cut).sum() < 0.6 * reds(k_opaque).sum()
    # what they hid shows through them: floor blue blended with wall red (purple), and pale red
    # over the white background
    r, g, b = (k_cut[..., k].astype(int) for k in range(3))
    purple = (b > 120) & (r > 60) & (r > g + 8)          # blue has r < g
    pale = (r > 200) & (g > 150) & (g < 230) & (np.abs(g - b) < 25) & (r - g > 25)
    assert purple.sum() > 1000 and pale.sum() > 3000, (purple.sum(), pale.sum())
    # an inner obstacle (floor in front of it) stays opaque: the box at (4.4, 1.4), 0.4 m tall
    from tiltmap.render import near_side_walls, view_basis
    c = vs.columns(body)
    ghost = near_side_walls(BlockColumns.of(body),
                            view_basis(-125, 50)[0])
    box = (c["kind"] == 1) & (np.abs(c["x"] - 4.4) < 0.25) & (np.abs(c["y"] - 1.4) < 0.25)
    south = (c["kind"] == 1) & (c["y"] < 0.03) & (c["x"] > 2.5) & (c["x"] < 7.5)
    assert box.sum() > 5 and south.sum() > 20
    assert not ghost[box].any()
    assert ghost[south].mean() > 0.9


def test_big_map_renders_in_seconds():
    # ~20 k blocks: a 10 x 8 m floor and 2.6 m walls round it
    n_i, n_j = 200, 100
    floor = [(i, j, 0.0, 0.0, 0) for i in range(n_i) for j in range(n_j)]
    walls = [(i, j, 2.6, 2.6, 1) for i in range(n_i) for j in (0, n_j - 1)] + \
            [(i, j, 2.6, 2.6, 1) for i in (0, n_i - 1) for j in range(n_j)]
    body = _blocks(floor + walls)
    t = time.process_time()          # this process' CPU: other processes' load does not count
    img = render_image(body)
    dt = time.process_time() - t
    assert body.n >= 20_000
    assert dt < 6.0, dt
    assert reds(img).sum() > 5000 and blues(img).sum() > 50_000


def test_bad_arguments_are_clear_errors(office):
    body, _ = office
    with pytest.raises(RenderError):
        render_image(body, "colour")
    with pytest.raises(RenderError):
        render_image(body, "plane", plane_of_block=[1, 2, 3])
    with pytest.raises(RenderError):
        render_image(object())


def test_render_command_on_a_log_and_on_blocks_csv(office, tmp_path):
    out = tmp_path / "out"
    log = REPO / "tests" / "data" / "viewer_office.lcmlog"
    r = subprocess.run([str(REPO / "tiltmap"), "render", str(log), "--out", str(out)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    for name in ("map.png", "planes.png"):
        img = read_png(out / name)[:700]
        assert (img != 255).any(axis=2).sum() > 20_000
    assert reds(read_png(out / "map.png")).sum() > 5000
    # blocks.csv (docs/design.md §8 format) with planes.json beside it
    body, planes = office
    c = vs.columns(body)
    pob = np.full(body.nblocks, -1)
    for p in planes.planes:
        pob[p.inlier_block] = p.id
    csv = tmp_path / "run" / "blocks.csv"
    csv.parent.mkdir()
    with csv.open("w") as f:
        f.write("i,j,x,y,z,variance,height,hits,kind,plane\n")
        for k in range(body.nblocks):
            f.write(f"{c['i'][k]},{c['j'][k]},{c['x'][k]:.4f},{c['y'][k]:.4f},{c['z'][k]:.4f},0.0001,"
                    f"{c['h'][k]:.4f},3,{'v' if c['kind'][k] else 'h'},{pob[k]}\n")
    import json
    (csv.parent / "planes.json").write_text(json.dumps(
        [{"id": p.id, "label": ["other", "floor", "ceiling", "wall", "table"][p.label]} for p in planes.planes]))
    r = subprocess.run([str(REPO / "tiltmap"), "render", str(csv), "--out", str(out / "csv")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    direct = render_image(body, "plane", plane_of_block=pob, planes=planes)
    from_csv = read_png(out / "csv" / "planes.png")
    assert from_csv.shape == direct.shape
    # same geometry: the drawn pixels agree almost everywhere (csv rounds to 0.1 mm)
    agree = ((from_csv != 255).any(axis=2) == (direct != 255).any(axis=2)).mean()
    assert agree > 0.99
    # garbage is a clear error, not a traceback
    bad = tmp_path / "bad.bin"
    bad.write_bytes(b"\x00garbage" * 10)
    r = subprocess.run([str(REPO / "tiltmap"), "render", str(bad), "--out", str(out)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "neither" in r.stderr and "Traceback" not in r.stderr


def _checkpoint_bytes(body, points=100, sweep=1):
    """A checkpoint file as services/mls_map/checkpoint.h lays it out."""
    import struct
    import zlib
    payload = zlib.compress(body.encode())
    head = b"TMLSCKPT" + struct.pack("<IIQIIqq", 1, 48, len(payload), zlib.crc32(payload) & 0xFFFFFFFF,
                                     len(body.encode()), points, sweep)
    assert len(head) == 48
    return head + payload


def test_render_command_on_a_checkpoint_and_a_snapshot_file(office, tmp_path):
    from tiltmap.snapshot import encode_snapshot
    body, _ = office
    ck = tmp_path / "checkpoint-3.mlsck"
    ck.write_bytes(_checkpoint_bytes(body))
    snap = tmp_path / "snap.bin"
    snap.write_bytes(encode_snapshot(body).encode())
    from tiltmap_lcm import mls_block_list_t
    want = render_image(mls_block_list_t.decode(body.encode()))      # as float32 on the wire
    for src in (ck, snap):
        out = tmp_path / src.stem
        r = subprocess.run([str(REPO / "tiltmap"), "render", str(src), "--out", str(out)],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        assert np.array_equal(read_png(out / "map.png"), want)
    # a damaged checkpoint is refused with the reason
    data = bytearray(ck.read_bytes())
    data[60] ^= 0xFF
    ck.write_bytes(bytes(data))
    r = subprocess.run([str(REPO / "tiltmap"), "render", str(ck), "--out", str(tmp_path / "x")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "CRC" in r.stderr
    ck.write_bytes(bytes(data[:100]))
    r = subprocess.run([str(REPO / "tiltmap"), "render", str(ck), "--out", str(tmp_path / "x")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "truncated" in r.stderr


def test_a_bad_blocks_csv_is_a_clear_error(tmp_path):
    """blocks.csv missing a column, or with a row that is not numbers: the one reader
    (mls_io.read_blocks_csv) says what is wrong, and `tiltmap render` exits 2 with it, no traceback."""
    header = "i,j,x,y,z,variance,height,hits,kind,plane"
    cases = {"no_plane.csv": ("i,j,x,y,z,variance,height,hits,kind\n1,2,0.1,0.2,0.3,0.0001,0,3,h\n", "['plane']"),
             "bad_row.csv": (f"{header}\n1,2,0.1,0.2,zero,0.0001,0,3,h,-1\n", "")}
    for name, (text, says) in cases.items():
        path = tmp_path / name
        path.write_text(text)
        with pytest.raises(RenderError) as e:
            BlockColumns.from_csv(path)
        assert says in str(e.value)
        r = subprocess.run([str(REPO / "tiltmap"), "render", str(path), "--out", str(tmp_path / "out")],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and "Traceback" not in r.stderr and str(path) in r.stderr, r.stderr
