"""A plane extractor written with the stage kit (docs/stages.md): plain RANSAC on the block centres
of each MLS_SNAPSHOT, horizontal patches and vertical blocks apart, published as PLANES.

    tiltmap run --scene scenes/office.json --out out/ransac \\
        --set 'planes.command=${python} tools/examples/planes_ransac.py'

Parameters keep the C++ planes stage's names and units where they mean the same (mm, degrees), so
`--set planes.epsilon=40` works on either."""
import time

import numpy as np

from tiltmap.planes_io import LABEL_CODES, block_centres
from tiltmap.stage import Stage
from tiltmap_lcm import mls_snapshot_t, plane_list_t, plane_t

stage = Stage("planes", __doc__, params={
    "epsilon": (30.0, "mm, largest distance of an inlier centre to its plane"),
    "max_angle": (5.0, "deg, how far from horizontal (patches) or vertical (blocks) a plane may lean"),
    "merge_distance": (100.0, "mm, parallel planes of one kind this close are one (a noisy wall's layers)"),
    "min_inliers": (50, "blocks, the smallest plane kept"),
    "iterations": (200, "RANSAC draws per plane"),
    "seed": (1, "random draws (the output is deterministic for a seed and a snapshot)"),
    "robot_laser_height": (1000.0, "mm, horizontal planes above it are ceilings"),
    "floor_max_abs_z": (250.0, "mm, a horizontal plane this close to z = 0 is the floor"),
})
stage.writes("PLANES", plane_list_t)


def fit(points):
    """Least-squares plane through points: (centroid, unit normal)."""
    c = points.mean(axis=0)
    return c, np.linalg.svd(points - c, full_matrices=False)[2][2]


def ransac(points, rng, eps, want_vertical, max_angle, iterations):
    """The best plane's inlier indices among `points`, its normal kept within max_angle of
    horizontal (want_vertical) or vertical."""
    best = np.zeros(0, dtype=int)
    for _ in range(iterations):
        a, b, c = points[rng.choice(len(points), 3, replace=False)]
        n = np.cross(b - a, c - a)
        if np.linalg.norm(n) < 1e-9:
            continue
        n /= np.linalg.norm(n)
        if (abs(n[2]) > np.sin(max_angle)) if want_vertical else (abs(n[2]) < np.cos(max_angle)):
            continue
        inliers = np.flatnonzero(np.abs((points - a) @ n) < eps)
        if len(inliers) > len(best):
            best = inliers
    return best


def dense(blocks, idx):
    """The blocks of idx with at least 2 of their 8 neighbour cells in idx too: scattered blocks
    that only happen to lie in a plane's slab are not the plane."""
    i, j = blocks["i"][idx].astype(int), blocks["j"][idx].astype(int)
    i, j = i - i.min() + 1, j - j.min() + 1
    occ = np.zeros((i.max() + 2, j.max() + 2), dtype=np.int32)
    occ[i, j] = 1
    near = sum(np.roll(occ, (di, dj), (0, 1)) for di in (-1, 0, 1) for dj in (-1, 0, 1)) - occ
    return idx[near[i, j] >= 2]


def find_planes(blocks, params):
    """plane_t list for the block columns of one snapshot (tiltmap.mls_io.columns)."""
    rng = np.random.default_rng(params["seed"])
    centres = block_centres(blocks).astype(float)
    eps, angle = params["epsilon"] / 1000.0, np.radians(params["max_angle"])
    found = []
    for vertical in (False, True):
        left = np.flatnonzero(blocks["kind"] == (1 if vertical else 0))
        while len(left) >= max(params["min_inliers"], 3):
            inl = ransac(centres[left], rng, eps, vertical, angle, params["iterations"])
            if len(inl) < params["min_inliers"]:
                break
            point, normal = fit(centres[left[inl]])  # refit, then gather the inliers again
            again = np.flatnonzero(np.abs((centres[left] - point) @ normal) < eps)
            inl = again if len(again) >= len(inl) else inl
            idx, left = dense(blocks, left[inl]), np.delete(left, inl)  # junk leaves the pool too
            if len(idx) >= params["min_inliers"]:
                found.append((vertical, idx))
    merged = []  # parallel planes of one kind within merge_distance become one
    for vertical, idx in found:
        for k, (v2, idx2) in enumerate(merged):
            (p1, n1), (p2, n2) = fit(centres[idx]), fit(centres[idx2])
            if v2 == vertical and abs(n1 @ n2) > np.cos(angle) and abs((p2 - p1) @ n1) < params["merge_distance"] / 1e3:
                merged[k] = (vertical, np.concatenate([idx2, idx]))
                break
        else:
            merged.append((vertical, idx))
    planes = []
    for vertical, idx in merged:
        point, normal = fit(centres[idx])
        normal = normal if normal[2] >= 0 or vertical else -normal
        planes.append(make_plane(len(planes), point, normal, idx, centres[idx], vertical, params))
    return planes


def make_plane(pid, point, normal, idx, pts, vertical, params):
    p = plane_t()
    p.id, p.point, p.normal = pid, point.tolist(), normal.tolist()
    p.ninliers, p.inlier_block = len(idx), [int(k) for k in idx]
    p.rms_m = float(np.sqrt(np.mean(((pts - point) @ normal) ** 2)))
    helper = np.array([0.0, 0.0, 1.0]) if vertical else np.array([1.0, 0.0, 0.0])
    u = np.cross(normal, helper)
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    pu, pv = (pts - point) @ u, (pts - point) @ v
    p.axis_u, p.axis_v = u.tolist(), v.tolist()
    p.min_u, p.max_u, p.min_v, p.max_v = (float(f(a)) for a in (pu, pv) for f in (np.min, np.max))
    z = point[2] * 1000.0
    label = "wall" if vertical else ("floor" if abs(z) <= params["floor_max_abs_z"] else
                                     "ceiling" if z > params["robot_laser_height"] else "table")
    p.label = LABEL_CODES[label]
    return p


@stage.reads("MLS_SNAPSHOT", mls_snapshot_t, latest_only=True)
def on_snapshot(snap):
    t0 = time.monotonic()
    out = plane_list_t()
    out.planes = find_planes(snap.blocks, stage.params)
    out.utime = out.snapshot_utime = snap.msg.utime      # the input's time, never the clock
    out.snapshot_seq, out.nblocks, out.nplanes = snap.msg.seq, snap.body.nblocks, len(out.planes)
    out.nleftover = out.nblocks - sum(p.ninliers for p in out.planes)
    out.candidates = stage.params["iterations"] * (len(out.planes) + 2)
    out.skipped_snapshots = stage.counters.get("mls_snapshot_skipped", 0)
    out.compute_ms = (time.monotonic() - t0) * 1000.0
    stage.publish("PLANES", out)


if __name__ == "__main__":
    raise SystemExit(stage.main())
