"""planes.json (docs/design.md §8) from PLANES messages and back, the block -> plane map for the `plane`
column of blocks.csv, and what the planes stage is judged by: MLS-like block sets made from a
scene (its faces or a simulated sweep) and the match of found planes against the scene's faces.

planes.json is a list, one object per plane:
  {"id", "point": [x, y, z], "normal": [nx, ny, nz], "inliers": [block indices], "rms" (m),
   "label": floor|ceiling|wall|table|ramp|other,
   "extent": {"axis_u", "axis_v", "min_u", "max_u", "min_v", "max_v", "corners": 4 x [x, y, z]}}
Block indices count rows of the snapshot's block list, which is also the row order of blocks.csv.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from tiltmap_lcm import plane_t

# plane_t's label codes -> names: the one map (render and the viewer use it)
LABELS = {plane_t.OTHER: "other", plane_t.FLOOR: "floor", plane_t.CEILING: "ceiling", plane_t.WALL: "wall",
          plane_t.TABLE: "table", plane_t.RAMP: "ramp"}
LABEL_CODES = {v: k for k, v in LABELS.items()}


# ------------------------------------------------------------------------------- planes.json
def plane_to_dict(p) -> dict:
    """One plane_t as its planes.json object."""
    point = [float(v) for v in p.point]
    au, av = [float(v) for v in p.axis_u], [float(v) for v in p.axis_v]
    us, vs = (p.min_u, p.max_u, p.max_u, p.min_u), (p.min_v, p.min_v, p.max_v, p.max_v)
    corners = [[point[a] + u * au[a] + v * av[a] for a in range(3)] for u, v in zip(us, vs)]
    return {
        "id": int(p.id), "point": point, "normal": [float(v) for v in p.normal],
        "inliers": [int(k) for k in p.inlier_block], "rms": float(p.rms_m),
        "label": LABELS.get(int(p.label), "other"),
        "extent": {"axis_u": au, "axis_v": av, "min_u": float(p.min_u), "max_u": float(p.max_u),
                   "min_v": float(p.min_v), "max_v": float(p.max_v), "corners": corners},
    }


def planes_to_json_list(msg) -> list[dict]:
    """A plane_list_t as the planes.json list."""
    return [plane_to_dict(p) for p in msg.planes]


def write_planes_json(msg_or_list, path: str | Path) -> Path:
    """Writes planes.json from a plane_list_t (or an already converted list)."""
    planes = msg_or_list if isinstance(msg_or_list, list) else planes_to_json_list(msg_or_list)
    path = Path(path)
    path.write_text(json.dumps(planes, indent=None, separators=(", ", ": ")).replace("}, {", "},\n {") + "\n")
    return path


def read_planes_json(path: str | Path) -> list[dict]:
    """planes.json as a list of dicts; checks the docs/design.md §8 keys so a bad file is a clear error."""
    planes = json.loads(Path(path).read_text())
    if not isinstance(planes, list):
        raise ValueError(f"{path}: planes.json must be a list")
    for k, p in enumerate(planes):
        missing = {"id", "point", "normal", "inliers", "rms", "label", "extent"} - set(p)
        if missing:
            raise ValueError(f"{path}: plane {k} lacks {sorted(missing)}")
        if p["label"] not in LABEL_CODES:
            raise ValueError(f"{path}: plane {k} has label {p['label']!r}")
    return planes


def block_plane_map(planes, nblocks: int) -> np.ndarray:
    """Plane id of every block (-1 in no plane), from planes.json dicts or a plane_list_t: the
    `plane` column of blocks.csv."""
    out = np.full(nblocks, -1, dtype=np.int32)
    items = planes.planes if hasattr(planes, "planes") else planes
    for p in items:
        pid = p["id"] if isinstance(p, dict) else p.id
        idx = np.asarray(p["inliers"] if isinstance(p, dict) else p.inlier_block, dtype=np.int64)
        idx = idx[(idx >= 0) & (idx < nblocks)]
        out[idx] = pid
    return out


# ------------------------------------------------------------------ block sets like an MLS map
def blocks_from_points(points: np.ndarray, sigma: np.ndarray | float = 0.01, cell_size: float = 0.05,
                       origin: tuple[float, float] | None = None) -> dict[str, np.ndarray]:
    """What an MLS map holds for these hits, without ray carving (docs/design.md §5, simplified): per cell,
    hits closer than cell_size in height form one block; a block is vertical when a hit lies
    beyond 3 sigma of its mean (height = span, z = top), else a horizontal patch (z = mean).
    Returns columns i, j, x, y, z, height, kind (0 h, 1 v), hits, variance, and cell_size, origin."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    sig = np.broadcast_to(np.asarray(sigma, dtype=float), (len(pts),))
    if origin is None:
        origin = (math.floor(pts[:, 0].min() / cell_size) * cell_size - cell_size,
                  math.floor(pts[:, 1].min() / cell_size) * cell_size - cell_size) if len(pts) else (0.0, 0.0)
    ci = np.floor((pts[:, 0] - origin[0]) / cell_size).astype(np.int64)
    cj = np.floor((pts[:, 1] - origin[1]) / cell_size).astype(np.int64)
    order = np.lexsort((pts[:, 2], cj, ci))
    ci, cj, pts, sig = ci[order], cj[order], pts[order], sig[order]
    new = np.ones(len(pts), dtype=bool)
    if len(pts) > 1:
        new[1:] = (ci[1:] != ci[:-1]) | (cj[1:] != cj[:-1]) | (np.diff(pts[:, 2]) > cell_size)
    start = np.flatnonzero(new)
    group = np.cumsum(new) - 1
    count = np.diff(np.append(start, len(pts)))
    mean = np.add.reduceat(pts, start, axis=0) / count[:, None] if len(pts) else np.zeros((0, 3))
    zmin = np.minimum.reduceat(pts[:, 2], start) if len(pts) else np.zeros(0)
    zmax = np.maximum.reduceat(pts[:, 2], start) if len(pts) else np.zeros(0)
    beyond = np.abs(pts[:, 2] - mean[group, 2]) > 3 * sig
    vertical = np.zeros(len(start), dtype=bool)
    np.logical_or.at(vertical, group, beyond)
    height = np.where(vertical, zmax - zmin, 0.0)
    z = np.where(vertical, zmax, mean[:, 2])
    var = np.add.reduceat(sig ** 2, start) / count ** 2 if len(pts) else np.zeros(0)
    return {"i": ci[start].astype(np.int32), "j": cj[start].astype(np.int32),
            "x": mean[:, 0], "y": mean[:, 1], "z": z, "height": height,
            "kind": vertical.astype(np.int8), "hits": count.astype(np.int32), "variance": var,
            "cell_size": cell_size, "origin": origin}


def blocks_from_sweep(scene, noise_scale: float = 0.0, seed: int = 0, pans_deg=(0.0,),
                      cell_size: float = 0.05, **sweep_args) -> dict[str, np.ndarray]:
    """The blocks of the scene's simulated stop-and-go sweep(s) (scene.synthetic_sweep), one per pan."""
    from tiltmap.scene import synthetic_sweep
    pts, sig = [], []
    for k, pan in enumerate(pans_deg):
        for scan in synthetic_sweep(scene, pan_deg=pan, noise_scale=noise_scale, seed=seed + k, **sweep_args):
            pts.append(scan["points"])
            sig.append(np.sqrt(scan["variance"]))
    return blocks_from_points(np.concatenate(pts), np.concatenate(sig), cell_size)


def blocks_from_faces(scene, sensor: np.ndarray | None = None, cell_size: float = 0.05,
                      spacing: float = 0.01, max_range: float = 5.6) -> dict[str, np.ndarray]:
    """The blocks of every scene face sampled on a `spacing` grid where the sensor sees it
    (nothing in between, within max_range): horizontal faces give one patch per cell, vertical
    faces vertical blocks with their z-span."""
    if sensor is None:
        sensor = np.array([scene.robot[0], scene.robot[1], scene.h0 + 0.1])
    sensor = np.asarray(sensor, dtype=float)
    pts = []
    for face in scene.faces():
        nu = max(1, int(round(2 * face.half_u / spacing)))
        nv = max(1, int(round(2 * face.half_v / spacing)))
        u = (np.arange(nu) + 0.5) / nu * 2 * face.half_u - face.half_u
        v = (np.arange(nv) + 0.5) / nv * 2 * face.half_v - face.half_v
        gu, gv = np.meshgrid(u, v)
        p = face.center + gu.reshape(-1, 1) * face.axis_u + gv.reshape(-1, 1) * face.axis_v
        to = p - sensor
        dist = np.linalg.norm(to, axis=1)
        facing = (to @ face.normal) < 0
        p, to, dist = p[facing], to[facing], dist[facing]
        if not len(p):
            continue
        hit = scene.raycast(np.broadcast_to(sensor, p.shape), to / dist[:, None])
        seen = np.abs(hit - dist) < 2e-3
        seen &= dist <= max_range
        pts.append(p[seen])
    pts = np.concatenate(pts) if pts else np.zeros((0, 3))
    return blocks_from_points(pts, 0.01, cell_size)


def block_list_msg(blocks: dict[str, np.ndarray]):
    """The block columns as an mls_block_list_t (the body of a snapshot)."""
    from tiltmap_lcm import mls_block_list_t
    m = mls_block_list_t()
    n = len(blocks["x"])
    m.cell_size_m = float(blocks["cell_size"])
    m.origin_x_m, m.origin_y_m = (float(v) for v in blocks["origin"])
    m.nblocks = n
    if n:
        m.min_i, m.min_j = int(blocks["i"].min()), int(blocks["j"].min())
        m.ni, m.nj = int(blocks["i"].max()) - m.min_i + 1, int(blocks["j"].max()) - m.min_j + 1
    m.cell_i = [int(v) for v in blocks["i"]]
    m.cell_j = [int(v) for v in blocks["j"]]
    m.x = [float(v) for v in blocks["x"]]
    m.y = [float(v) for v in blocks["y"]]
    m.z = [float(v) for v in blocks["z"]]
    m.variance = [float(v) for v in blocks["variance"]]
    m.height = [float(v) for v in blocks["height"]]
    m.hits = [int(v) for v in blocks["hits"]]
    m.kind = [int(v) for v in blocks["kind"]]
    m.flags = [0] * n
    m.ncells = 0
    m.observed_z_min, m.observed_z_max = [], []
    return m


def snapshot_msg(blocks: dict[str, np.ndarray], seq: int = 1, utime: int = 1_000_000):
    """An mls_snapshot_t (zlib body) carrying these blocks."""
    from tiltmap_lcm import mls_snapshot_t
    from tiltmap.snapshot import encode_snapshot
    env = mls_snapshot_t()
    env.utime, env.seq, env.request_id, env.sweep_id, env.points_inserted = utime, seq, 0, 0, 0
    return encode_snapshot(block_list_msg(blocks), env)


def blocks_of_list(body) -> dict[str, np.ndarray]:
    """Columns of a decoded mls_block_list_t."""
    return {"i": np.asarray(body.cell_i, np.int32), "j": np.asarray(body.cell_j, np.int32),
            "x": np.asarray(body.x, float), "y": np.asarray(body.y, float), "z": np.asarray(body.z, float),
            "height": np.asarray(body.height, float), "kind": np.asarray(body.kind, np.int8),
            "hits": np.asarray(body.hits, np.int32), "variance": np.asarray(body.variance, float),
            "cell_size": body.cell_size_m, "origin": (body.origin_x_m, body.origin_y_m)}


# ------------------------------------------------------------------------ judging by the truth
def block_centres(blocks: dict[str, np.ndarray]) -> np.ndarray:
    return np.column_stack([blocks["x"], blocks["y"], blocks["z"] - 0.5 * blocks["height"]])


def face_block_counts(scene, blocks: dict[str, np.ndarray], tol: float = 0.03) -> list[tuple]:
    """For each scene face: (face, number of blocks that stand for it).  A block stands for the
    nearest face within `tol` that it lies on (inside its extent), a vertical block only for a
    vertical face and a patch only for a non-vertical one."""
    c = block_centres(blocks)
    vertical = np.asarray(blocks["kind"]) == 1
    faces = scene.faces()
    best = np.full(len(c), np.inf)
    which = np.full(len(c), -1)
    for k, f in enumerate(faces):
        d = np.abs(c @ f.normal - f.offset)
        face_vertical = abs(f.normal[2]) < 0.5
        rel = c - f.center
        outside = (np.maximum(np.abs(rel @ f.axis_u) - f.half_u, 0) +
                   np.maximum(np.abs(rel @ f.axis_v) - f.half_v, 0))
        # nearest by distance plus how far outside the face's extent (a block at the edge of two
        # coplanar faces goes to the one it is on)
        key = d + outside
        ok = (d <= tol) & (outside <= 0.05) & (vertical == face_vertical)
        closer = ok & (key < best)
        best[closer] = key[closer]
        which[closer] = k
    counts = np.bincount(which[which >= 0], minlength=len(faces))
    return [(f, int(counts[k])) for k, f in enumerate(faces)]


def plane_face_errors(plane: dict, face) -> tuple[float, float]:
    """(normal error in degrees, offset error in m) of a found plane against a true face.  The offset
    error is measured where the plane is (its point, the inliers' barycentre, to the face's plane),
    so a small tilt far from the origin does not read as an offset."""
    n = np.asarray(plane["normal"], float)
    n = n / np.linalg.norm(n)
    cos = float(np.clip(abs(n @ face.normal), 0, 1))
    return math.degrees(math.acos(cos)), abs(float(face.normal @ np.asarray(plane["point"], float)) - face.offset)


def judge(scene, blocks: dict[str, np.ndarray], planes: list[dict], min_blocks: int = 50,
          max_angle_deg: float = 2.0, max_offset_m: float = 0.02) -> dict:
    """How the planes answer the truth: every face with >= min_blocks blocks must be matched by a
    plane within max_angle_deg and max_offset_m (`missed` lists the others); a plane that matches
    no face at all is `false`; `mislabelled` lists (face, plane label) for matched major faces whose
    label is floor/wall/ceiling/table/ramp and differs."""
    faces = face_block_counts(scene, blocks)
    major = [(f, n) for f, n in faces if n >= min_blocks]
    found, missed, mislabelled = [], [], []
    for f, n in major:
        hits = [p for p in planes if all(np.array(plane_face_errors(p, f)) <= (max_angle_deg, max_offset_m))]
        if not hits:
            missed.append((f.box, f.normal.round(3).tolist(), n))
            continue
        p = max(hits, key=lambda p: len(p["inliers"]))
        errs = plane_face_errors(p, f)
        found.append({"face": f.box, "normal": f.normal.round(3).tolist(), "blocks": n, "plane": p["id"],
                      "angle_deg": errs[0], "offset_m": errs[1], "label": p["label"], "truth": f.label})
        if f.label in ("floor", "wall", "ceiling", "table", "ramp") and p["label"] != f.label:
            mislabelled.append((f.box, f.label, p["label"]))
    all_faces = [f for f, _ in faces]
    false = [p["id"] for p in planes
             if not any(all(np.array(plane_face_errors(p, f)) <= (max_angle_deg, max_offset_m)) for f in all_faces)]
    return {"major": len(major), "found": found, "missed": missed, "false": false,
            "mislabelled": mislabelled}
