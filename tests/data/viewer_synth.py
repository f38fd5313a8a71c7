"""Synthetic messages for the viewer's and the renderer's tests: an MLS map, its planes and a nav
grid made from the office scene WITHOUT the real stages (they are tested on their own), so the
viewer and render.py are tested against the message contract alone.

`python tests/data/viewer_synth.py` regenerates tests/data/viewer_office.lcmlog (committed, small).

The map here is a crude stand-in for mls_map: points of scene.synthetic_sweep binned per 50 mm
cell, each cell's z values split where they are more than one cell apart, a cluster spanning less
than half a cell is a horizontal patch (z = mean), else a vertical block (z = top).
"""
from __future__ import annotations

import math
import sys
import zlib
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
sys.path.insert(0, str(REPO / "tools"))

from tiltmap import paths  # noqa: E402
from tiltmap.scene import Scene, synthetic_sweep  # noqa: E402
from tiltmap.snapshot import encode_snapshot  # noqa: E402
from tiltmap_lcm import (heartbeat_t, mls_block_list_t, mls_snapshot_t, nav_grid_t,  # noqa: E402
                         plane_list_t, plane_t, pose2d_t, ptu_state_t, sweep_status_t)

CELL = 0.05
LOG = HERE / "viewer_office.lcmlog"


def blocks_from_points(points: np.ndarray, cell: float = CELL) -> mls_block_list_t:
    """A block list (cells in order, blocks of a cell lowest first) from world points."""
    ij = np.floor(points[:, :2] / cell).astype(np.int64)
    order = np.lexsort((points[:, 2], ij[:, 1], ij[:, 0]))
    ij, pts = ij[order], points[order]
    cols = {k: [] for k in ("i", "j", "x", "y", "z", "h", "kind", "n")}
    key = ij[:, 0] * 100000 + ij[:, 1]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    ends = np.r_[starts[1:], len(key)]
    for s, e in zip(starts, ends):
        z = pts[s:e, 2]
        cuts = np.flatnonzero(np.diff(z) > cell) + 1
        for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(z)]):
            seg = pts[s + a:s + b]
            span = float(seg[-1, 2] - seg[0, 2])
            vertical = span >= cell / 2
            cols["i"].append(int(ij[s, 0]))
            cols["j"].append(int(ij[s, 1]))
            cols["x"].append(float(seg[:, 0].mean()))
            cols["y"].append(float(seg[:, 1].mean()))
            cols["z"].append(float(seg[-1, 2] if vertical else seg[:, 2].mean()))
            cols["h"].append(span if vertical else 0.0)
            cols["kind"].append(1 if vertical else 0)
            cols["n"].append(len(seg))
    b = mls_block_list_t()
    b.cell_size_m = cell
    b.origin_x_m = b.origin_y_m = 0.0
    n = len(cols["i"])
    b.nblocks = n
    b.cell_i, b.cell_j = cols["i"], cols["j"]
    b.x, b.y, b.z = cols["x"], cols["y"], cols["z"]
    b.variance = [1e-4] * n
    b.height = cols["h"]
    b.hits = cols["n"]
    b.kind = cols["kind"]
    b.flags = [0] * n
    if n:
        b.min_i, b.min_j = min(cols["i"]), min(cols["j"])
        b.ni, b.nj = max(cols["i"]) - b.min_i + 1, max(cols["j"]) - b.min_j + 1
    else:
        b.min_i = b.min_j = b.ni = b.nj = 0
    b.ncells = 0
    b.observed_z_min, b.observed_z_max = [], []
    return b


def columns(body: mls_block_list_t) -> dict[str, np.ndarray]:
    return {"i": np.asarray(body.cell_i), "j": np.asarray(body.cell_j), "x": np.asarray(body.x),
            "y": np.asarray(body.y), "z": np.asarray(body.z), "h": np.asarray(body.height),
            "kind": np.asarray(body.kind)}


def synth_planes(body: mls_block_list_t, seq: int = 0) -> plane_list_t:
    """Planes by rule from the known office layout: floor, table tops, four walls."""
    c = columns(body)
    horiz, vert = c["kind"] == 0, c["kind"] == 1
    groups = [
        ("floor", plane_t.FLOOR, horiz & (np.abs(c["z"]) < 0.04), (0, 0, 1)),
        ("table", plane_t.TABLE, horiz & (np.abs(c["z"] - 0.75) < 0.04) & (np.abs(c["x"] - 4.6) < 0.62)
         & (np.abs(c["y"] - 4.0) < 0.42), (0, 0, 1)),
        ("wall_w", plane_t.WALL, vert & (c["x"] < 0.05), (1, 0, 0)),
        ("wall_e", plane_t.WALL, vert & (c["x"] > 7.95), (-1, 0, 0)),
        ("wall_s", plane_t.WALL, vert & (c["y"] < 0.05) & (c["x"] > 0.05) & (c["x"] < 7.95), (0, 1, 0)),
        ("wall_n", plane_t.WALL, vert & (c["y"] > 5.95) & (c["x"] > 0.05) & (c["x"] < 7.95), (0, -1, 0)),
    ]
    msg = plane_list_t()
    msg.utime = 0
    msg.snapshot_seq = seq
    msg.nblocks = body.nblocks
    msg.candidates = 100
    msg.compute_ms = 1.0
    msg.skipped_snapshots = 0
    used = np.zeros(body.nblocks, bool)
    for pid, (_, label, mask, normal) in enumerate(g for g in groups if g[2].sum() >= 3):
        idx = np.flatnonzero(mask)
        used[idx] = True
        pts = np.column_stack([c["x"][idx], c["y"][idx], c["z"][idx] - c["h"][idx] / 2])
        p = plane_t()
        p.id = pid
        p.point = [float(v) for v in pts.mean(axis=0)]
        p.normal = [float(v) for v in normal]
        p.label = label
        n = np.asarray(normal, float)
        u = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.5 else np.array([1.0, 0.0, 0.0])
        v = np.cross(n, u)
        p.axis_u, p.axis_v = [float(x) for x in u], [float(x) for x in v]
        if abs(n[2]) < 0.5:  # a wall's extent spans its blocks' full height
            tops = c["z"][idx]
            bottoms = tops - c["h"][idx]
            du = np.r_[bottoms, tops] - p.point[2]
            dv = np.r_[(pts - p.point) @ v, (pts - p.point) @ v]
        else:
            du, dv = (pts - p.point) @ u, (pts - p.point) @ v
        p.min_u, p.max_u, p.min_v, p.max_v = map(float, (du.min(), du.max(), dv.min(), dv.max()))
        p.rms_m = 0.005
        p.ninliers = len(idx)
        p.inlier_block = [int(k) for k in idx]
        msg.planes.append(p)
    msg.nplanes = len(msg.planes)
    msg.nleftover = int((~used).sum())
    return msg


def synth_grid(body: mls_block_list_t, robot_size: float = 1.0, seq: int = 0) -> nav_grid_t:
    c = columns(body)
    res = body.cell_size_m
    x_min, y_min, w, h = 0.0, 0.0, 160, 120
    classes = np.zeros((h, w), np.int8)
    ok = (c["i"] >= 0) & (c["i"] < w) & (c["j"] >= 0) & (c["j"] < h)
    i, j = c["i"][ok], c["j"][ok]
    z, hh, kind = c["z"][ok], c["h"][ok], c["kind"][ok]
    floor = (kind == 0) & (np.abs(z) < 0.04)
    pit = (kind == 0) & (z < -0.2)
    band = (z > 0.05) & (z - hh < robot_size)
    classes[j[floor], i[floor]] = nav_grid_t.FREE
    classes[j[pit], i[pit]] = nav_grid_t.NEGATIVE_OBSTACLE
    classes[j[band], i[band]] = nav_grid_t.OBSTACLE
    g = nav_grid_t()
    g.snapshot_seq = seq
    g.robot_size_m = robot_size
    g.step_height_m = 0.05
    g.resolution_m = res
    g.x_min_m, g.y_min_m = x_min, y_min
    g.width, g.height = w, h
    g.encoding = mls_snapshot_t.ZLIB
    g.mrpt_gridmap = b""
    g.n_mrpt_bytes = 0
    g.classes = zlib.compress(classes.tobytes())
    g.n_class_bytes = len(g.classes)
    g.counts = [int((classes == k).sum()) for k in range(4)]
    return g


def heartbeat(name: str, utime: int, seq: int, state: str = "ready") -> heartbeat_t:
    m = heartbeat_t()
    m.utime, m.name, m.pid, m.seq, m.state, m.detail = utime, name, 1000 + len(name), seq, state, ""
    m.counter_names, m.counter_values = ["processed"], [seq * 10]
    m.ncounters = 1
    return m


def office_sweep_points(tilt_inc_deg: float = 1.0):
    scene = Scene.load(paths.SCENES / "office.json")
    return scene, synthetic_sweep(scene, tilt_inc_deg=tilt_inc_deg)


def make_log(path: Path = LOG, tilt_inc_deg: float = 0.5, nsnapshots: int = 3) -> Path:
    """A replayable log of one sweep of the office: ~4 s of messages (t = 0 .. 4 s)."""
    import lcm
    scene, scans = office_sweep_points(tilt_inc_deg)
    path = Path(path)
    if path.exists():
        path.unlink()
    log = lcm.EventLog(str(path), "w", overwrite=True)
    t0 = 1_700_000_000_000_000
    dt = 4_000_000 // len(scans)

    def put(utime: int, channel: str, msg):
        msg.utime = utime
        log.write_event(utime, channel, msg.encode())

    for k in range(3):
        for name in ("laser_driver", "ptu_driver", "sync", "mls_map", "planes", "projection2d"):
            put(t0 + k * 1_000_000 + 1000, "HEARTBEAT", heartbeat(name, 0, k))
    pose = pose2d_t()
    pose.x, pose.y, pose.theta = scene.robot
    pose.vx = pose.vy = pose.omega = 0.0
    put(t0, "ROBOT_POSE", pose)
    snap_at = {int(round(len(scans) * (q + 1) / nsnapshots)) - 1 for q in range(nsnapshots)}
    seq = 0
    for k, scan in enumerate(scans):
        ut = t0 + 10_000 + k * dt
        st = sweep_status_t()
        st.request_id, st.sweep_id, st.state = 1, 1, sweep_status_t.SWEEPING
        st.pan_index, st.npans = 0, 1
        st.progress = (k + 1) / len(scans)
        st.scans = k + 1
        st.message = ""
        put(ut, "SWEEP_STATUS", st)
        ptu = ptu_state_t()
        ptu.connected, ptu.moving = True, True
        ptu.pan_rad, ptu.tilt_rad = scan["pan"], scan["tilt"]
        ptu.pan_resolution_rad = ptu.tilt_resolution_rad = math.radians(0.0129)
        put(ut + 100, "PTU_STATE", ptu)
        if k in snap_at:
            seq += 1
            pts = np.concatenate([s["points"] for s in scans[:k + 1]])
            body = blocks_from_points(pts)
            env = mls_snapshot_t()
            env.seq, env.request_id, env.sweep_id, env.points_inserted = seq, 0, 1, len(pts)
            put(ut + 200, "MLS_SNAPSHOT", encode_snapshot(body, env))
            put(ut + 300, "PLANES", synth_planes(body, seq))
            put(ut + 400, "NAV_GRID", synth_grid(body, 1.0, seq))
    st.state, st.progress = sweep_status_t.DONE, 1.0
    put(t0 + 4_100_000, "SWEEP_STATUS", st)
    log.close()
    return path


if __name__ == "__main__":
    p = make_log()
    print(p, p.stat().st_size, "bytes")
