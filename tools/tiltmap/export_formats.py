"""Maps out in the formats other tools open: every run's points as a PCD with per-point viewpoints
(PCL, CloudCompare), the MLS blocks as coloured boxes in a PLY mesh (MeshLab, CloudCompare,
Blender), and an OctoMap binary tree of the same points (octovis), made by the C++ program
tools/octomap_export (liboctomap).

points.pcd   binary PCD v0.7, one row per point of points.npz in its order (the order the points
             went out on POINTS): x y z (world, m), vp_x vp_y vp_z (the sensor origin of that
             point's beam, PCL's PointWithViewpoint names), then `rgb` (PCL's packed float: the
             uint32 0x00RRGGBB bits stored as a float32) and/or `intensity` (float32) when the run
             has them.  The header's VIEWPOINT is the identity: the viewpoints are per point.
blocks.ply   binary little-endian PLY, 8 vertices and 12 outward-facing triangles per MLS block,
             per-vertex `red green blue` uchar by kind, the colours of map.png (render.RED vertical,
             render.BLUE horizontal).  Each box spans its cell's square [origin + i·cs, origin +
             (i+1)·cs] × [same for j].  A vertical block spans [z − height, z]; a horizontal block
             (a surface patch, z its mean) is a slab of HORIZONTAL_SLAB_CELLS × cs centred on z,
             the thickness map.png draws it with (1 cm at the default 5 cm cells).
map.bt       OctoMap binary tree (OcTree::writeBinary) at the map's cell size, every point a ray
             from its viewpoint (tools/octomap_export/README.md).
"""
from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from . import paths
from .render import BLUE, RED

HORIZONTAL_SLAB_CELLS = 0.2   # a horizontal block's thickness in cells (render.py's `thin`)
OCTOMAP_EXPORT = "tiltmap-octomap-export"
OCTOMAP_TIMEOUT_S = 600.0
ATTRIBUTE_TYPES = {"rgb": np.uint32, "intensity": np.float32}   # the point_attributes keys


def warn(text: str) -> None:
    print(f"tiltmap: warning: {text}", file=sys.stderr)


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


# ----------------------------------------------------------------------------- points.pcd
def check_attributes(attributes: dict | None, npoints: int) -> dict[str, np.ndarray]:
    """The per-point attributes that can go into points.pcd: known keys, 1-D, cast to their type.
    An unknown key or a non-1-D array is a programming error (ValueError); a length that differs
    from the points (points lost on the bus, so the rows no longer line up) drops them all with one
    warning naming the counts."""
    if not attributes:
        return {}
    out = {}
    for key, values in attributes.items():
        if key not in ATTRIBUTE_TYPES:
            raise ValueError(f"point_attributes: unknown key {key!r} (known: {sorted(ATTRIBUTE_TYPES)})")
        arr = np.asarray(values)
        if arr.ndim != 1:
            raise ValueError(f"point_attributes[{key!r}] must be one value per point, has shape {arr.shape}")
        out[key] = arr.astype(ATTRIBUTE_TYPES[key], copy=False)
    lengths = {key: len(arr) for key, arr in out.items()}
    if any(n != npoints for n in lengths.values()):
        given = ", ".join(f"{key} {n}" for key, n in sorted(lengths.items()))
        warn(f"points.pcd written without {'/'.join(sorted(out))}: {given} values for the "
             f"{npoints} points that arrived on POINTS (points lost on the bus?)")
        return {}
    return out


def write_points_pcd(path: str | Path, xyz: np.ndarray, origin: np.ndarray,
                     attributes: dict[str, np.ndarray] | None = None) -> int:
    """Writes points.pcd (module docstring); returns the number of points.  `attributes` as
    check_attributes() returns them (or None)."""
    xyz = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
    origin = np.asarray(origin, dtype=np.float32).reshape(-1, 3)
    n = len(xyz)
    if len(origin) != n:
        raise ValueError(f"points.pcd: {n} points but {len(origin)} origins")
    attributes = attributes or {}
    names = ["x", "y", "z", "vp_x", "vp_y", "vp_z"]
    columns = [xyz[:, 0], xyz[:, 1], xyz[:, 2], origin[:, 0], origin[:, 1], origin[:, 2]]
    if "rgb" in attributes:
        names.append("rgb")
        # PCL's packed float: the bits of 0x00RRGGBB go into the float32 field as they are
        columns.append(np.asarray(attributes["rgb"], np.uint32) & 0x00FFFFFF)
    if "intensity" in attributes:
        names.append("intensity")
        columns.append(np.asarray(attributes["intensity"], np.float32))
    k = len(names)
    header = ("# .PCD v0.7 - Point Cloud Data file format (tiltmap run output)\n"
              "VERSION 0.7\n"
              f"FIELDS {' '.join(names)}\n"
              f"SIZE {' '.join(['4'] * k)}\n"
              f"TYPE {' '.join(['F'] * k)}\n"
              f"COUNT {' '.join(['1'] * k)}\n"
              f"WIDTH {n}\n"
              "HEIGHT 1\n"
              "VIEWPOINT 0 0 0 1 0 0 0\n"
              f"POINTS {n}\n"
              "DATA binary\n")
    # built as raw 32-bit words so the rgb bits are copied, never converted
    table = np.empty((n, k), dtype="<u4")
    for c, col in enumerate(columns):
        table[:, c] = col if col.dtype == np.uint32 else np.ascontiguousarray(col, "<f4").view("<u4")
    path = Path(path)
    _atomic_write(path, header.encode("ascii") + table.tobytes())
    return n


# ----------------------------------------------------------------------------- blocks.ply
# The 8 corners of a box as (x, y, z) picks from (lo, hi), and its 12 triangles, counter-clockwise
# seen from outside (outward normals by the right-hand rule).
_CORNERS = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                     [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=np.int64)
_TRIANGLES = np.array([[0, 2, 1], [0, 3, 2],     # bottom (−z)
                       [4, 5, 6], [4, 6, 7],     # top (+z)
                       [0, 1, 5], [0, 5, 4],     # −y
                       [2, 3, 7], [2, 7, 6],     # +y
                       [1, 2, 6], [1, 6, 5],     # +x
                       [3, 0, 4], [3, 4, 7]],    # −x
                      dtype=np.int32)


def block_boxes(body) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lo (N,3), hi (N,3), vertical (N,) bool) of every block of an mls_block_list_t, metres."""
    cs = float(body.cell_size_m)
    n = int(body.nblocks)
    i = np.asarray(body.cell_i, np.float64).reshape(n)
    j = np.asarray(body.cell_j, np.float64).reshape(n)
    z = np.asarray(body.z, np.float64).reshape(n)
    height = np.asarray(body.height, np.float64).reshape(n)
    vertical = np.asarray(body.kind, np.int8).reshape(n) == 1
    x0 = float(body.origin_x_m) + i * cs
    y0 = float(body.origin_y_m) + j * cs
    slab = HORIZONTAL_SLAB_CELLS * cs
    z0 = np.where(vertical, z - height, z - slab / 2)
    z1 = np.where(vertical, z, z + slab / 2)
    lo = np.stack([x0, y0, z0], axis=1)
    hi = np.stack([x0 + cs, y0 + cs, z1], axis=1)
    return lo, hi, vertical


def write_blocks_ply(path: str | Path, body) -> int:
    """Writes blocks.ply (module docstring); returns the number of blocks."""
    lo, hi, vertical = block_boxes(body)
    n = len(lo)
    # vertex v of block b: lo + corner * (hi - lo), picked per axis
    verts = lo[:, None, :] + _CORNERS[None, :, :] * (hi - lo)[:, None, :]
    colour = np.where(vertical[:, None], np.array(RED, np.uint8), np.array(BLUE, np.uint8)).astype(np.uint8)
    vtype = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    vrec = np.empty(n * 8, dtype=vtype)
    flat = verts.reshape(-1, 3)
    vrec["x"], vrec["y"], vrec["z"] = flat[:, 0], flat[:, 1], flat[:, 2]
    rgb = np.repeat(colour, 8, axis=0)
    vrec["red"], vrec["green"], vrec["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    ftype = np.dtype([("n", "u1"), ("v", "<i4", (3,))])   # packed: 13 bytes a face
    frec = np.empty(n * 12, dtype=ftype)
    frec["n"] = 3
    frec["v"] = (_TRIANGLES[None, :, :] + 8 * np.arange(n, dtype=np.int32)[:, None, None]).reshape(-1, 3)
    header = ("ply\n"
              "format binary_little_endian 1.0\n"
              "comment tiltmap MLS blocks: one box per block, vertical red, horizontal blue\n"
              f"comment cell_size_m {float(body.cell_size_m):.6g}, horizontal slab "
              f"{HORIZONTAL_SLAB_CELLS * float(body.cell_size_m):.6g} m centred on the mean z\n"
              f"element vertex {n * 8}\n"
              "property float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\n"
              f"element face {n * 12}\n"
              "property list uchar int vertex_indices\n"
              "end_header\n")
    _atomic_write(Path(path), header.encode("ascii") + vrec.tobytes() + frec.tobytes())
    return n


# ----------------------------------------------------------------------------- map.bt
def write_octomap(pcd_path: str | Path, bt_path: str | Path, resolution_m: float,
                  binary: Path | None = None) -> bool:
    """map.bt from points.pcd by tools/octomap_export.  A missing or failing program is a warning
    (the run's other files stand without it) and leaves no map.bt behind; returns whether it was
    written."""
    bt_path = Path(bt_path)
    binary = Path(binary) if binary is not None else paths.binary(OCTOMAP_EXPORT)
    bt_path.unlink(missing_ok=True)
    if not binary.is_file():
        warn(f"map.bt not written: {binary} is missing (make build; liboctomap-dev installed?)")
        return False
    if not (math.isfinite(resolution_m) and resolution_m > 0):
        warn(f"map.bt not written: cell size {resolution_m!r} is not a resolution")
        return False
    cmd = [str(binary), "--resolution", repr(float(resolution_m)), str(pcd_path), str(bt_path)]
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=OCTOMAP_TIMEOUT_S)
    except (OSError, subprocess.TimeoutExpired) as e:
        warn(f"map.bt not written: {OCTOMAP_EXPORT} did not run: {e}")
        bt_path.unlink(missing_ok=True)
        return False
    if r.returncode != 0 or not bt_path.is_file():
        detail = (r.stderr.strip() or r.stdout.strip() or "no output").splitlines()[-1]
        warn(f"map.bt not written: {OCTOMAP_EXPORT} exited {r.returncode}: {detail}")
        bt_path.unlink(missing_ok=True)
        return False
    return True


# ----------------------------------------------------------------------------- a run's exports
def write_run_exports(out: str | Path, body, points_npz: str | Path | None,
                      point_attributes: dict[str, np.ndarray] | None = None) -> list[str]:
    """blocks.ply from the snapshot body; points.pcd and map.bt from the run's points.npz (None: the
    run has none, and a points.pcd or map.bt of an earlier run in `out` is removed rather than left
    to disagree with the new map).  Returns the names written."""
    out = Path(out)
    written = []
    write_blocks_ply(out / "blocks.ply", body)
    written.append("blocks.ply")
    if points_npz is None or not Path(points_npz).is_file():
        for name in ("points.pcd", "map.bt"):
            (out / name).unlink(missing_ok=True)
        warn("points.pcd and map.bt not written: the run has no points.npz (no bus log)")
        return written
    with np.load(points_npz) as arrays:
        xyz, origin = arrays["xyz"], arrays["origin"]
    write_points_pcd(out / "points.pcd", xyz, origin, check_attributes(point_attributes, len(xyz)))
    written.append("points.pcd")
    if write_octomap(out / "points.pcd", out / "map.bt", float(body.cell_size_m)):
        written.append("map.bt")
    return written
