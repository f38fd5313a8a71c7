"""Judging an MLS map against a scene's ground truth, and the recorded sweeps the tests and the
benchmark feed it (bench/mls/run, tests/system/test_mls_*.py).

Sweeps come from the scene's own geometry (tiltmap.scene.synthetic_sweep: the simulator's beam
model, exact ranges); the map is built offline by `tiltmap-mls-map --replay LOG --replay-out FILE`,
the same code path as the server."""
from __future__ import annotations

import dataclasses
import json
import math
import subprocess
from pathlib import Path

import numpy as np

from tiltmap import figures, mls_io, paths
from tiltmap.scene import Scene, synthetic_sweep
from tiltmap_lcm import sweep_status_t

CONFIG = paths.REPO / "services" / "mls_map" / "mls_map.toml"


def sweep_clouds(scene: Scene, sweep_id: int = 0, t: float | None = None, seq0: int = 0, t0_utime: int = 1_000_000_000,
                 **kw):
    scans = synthetic_sweep(scene, t=t, **kw)
    clouds = mls_io.clouds_from_sweep(scans, sweep_id=sweep_id, seq0=seq0, t0_utime=t0_utime)
    return scans, clouds


# A robot session for OctoMap's held-out protocol: ten sweeps, each a 3D scan from its own pose
# along the office's free middle (y = 3, clear of the table, the box and the pit), turning 36° a
# stop so that together they look every way.
SESSION_POSES = [(1.0 + 0.5 * k, 3.0, math.radians(36.0 * k)) for k in range(10)]


def session_clouds(scene: Scene, poses=SESSION_POSES, **kw) -> list[list]:
    """One sweep's clouds per pose (sweep ids 0..), scan sequence and time running on."""
    sweeps, seq, t0 = [], 0, 1_000_000_000
    for k, pose in enumerate(poses):
        _, clouds = sweep_clouds(dataclasses.replace(scene, robot=pose), sweep_id=k, seq0=seq, t0_utime=t0, **kw)
        sweeps.append(clouds)
        seq += len(clouds)
        t0 = clouds[-1].utime + 1_000_000
    return sweeps


def done_event(utime: int, sweep_id: int) -> tuple[int, str, bytes]:
    st = sweep_status_t()
    st.utime = utime
    st.request_id = 0
    st.sweep_id = sweep_id
    st.state = sweep_status_t.DONE
    st.npans = 1
    st.progress = 1.0
    st.message = ""
    return (utime, "SWEEP_STATUS", st.encode())


def write_sweeps_log(path: Path, sweeps: list[list]) -> None:
    """A log of several sweeps' clouds, each followed by its SWEEP_STATUS DONE."""
    clouds, extra = [], []
    for k, cl in enumerate(sweeps):
        clouds += cl
        extra.append(done_event(cl[-1].utime + 50_000, cl[-1].sweep_id))
    mls_io.write_points_log(path, clouds, extra=extra)


def grid_settings(scene: Scene) -> list[str]:
    rx, ry, _ = scene.robot
    return ["--set", f"robot_pos_x={rx * 1000.0}", "--set", f"robot_pos_y={ry * 1000.0}"]


def replay(log: Path, out: Path | None = None, settings: list[str] | None = None, holdout: int = 5,
           binary: Path | None = None, timeout: float = 300) -> dict[str, float]:
    """Runs the offline replay; returns its figures {name: value}."""
    args = [str(binary or paths.binary("tiltmap-mls-map")), "--config", str(CONFIG), *(settings or []),
            "--replay", str(log), "--holdout", str(holdout)]
    if out is not None:
        args += ["--replay-out", str(out)]
    r = subprocess.run(args, capture_output=True, text=True, timeout=timeout)
    if r.returncode != 0:
        raise RuntimeError(f"replay failed ({r.returncode}): {r.stderr}")
    return figures.parse(r.stdout)


# ----------------------------------------------------------------------------- judging
def top_faces(scene: Scene, t: float | None = None):
    return [f for f in scene.faces(t) if f.normal[2] > 0.99]


def horizontal_cells_seen(scene: Scene, body, points: np.ndarray, t: float | None = None):
    """(i, j, true height) of every cell where the sweep hit an upward horizontal face."""
    cs = body.cell_size_m
    out = set()
    for f in top_faces(scene, t):
        on = f.contains(points, tol=1e-6) & (np.abs(points[:, 2] - f.center[2]) < 1e-4)
        if not on.any():
            continue
        p = points[on]
        # the map's cell of a hit (its boundary rule moves the hit a hair toward the sensor only
        # along the beam; for a face seen from above that is the cell of the point itself)
        i = np.floor((p[:, 0] - body.origin_x_m) / cs).astype(int)
        j = np.floor((p[:, 1] - body.origin_y_m) / cs).astype(int)
        for a, b in set(zip(i.tolist(), j.tolist())):
            out.add((a, b, round(float(f.center[2]), 4)))
    return out


def blocks_by_cell(cols) -> dict:
    cells: dict = {}
    for k in range(len(cols["i"])):
        cells.setdefault((int(cols["i"][k]), int(cols["j"][k])), []).append(k)
    return cells


def has_block_at(cols, ks, z: float, tol: float) -> bool:
    for k in ks:
        bottom, top = float(cols["bottom"][k]), float(cols["z"][k])
        if bottom - tol <= z <= top + tol:
            return True
    return False


def block_surface_distance(scene: Scene, cols, t: float | None = None) -> np.ndarray:
    """Each block's distance to the nearest true surface: the worst of its bottom, middle and top
    (a vertical block must lie along a surface over its whole span)."""
    xy = np.column_stack([cols["x"], cols["y"]]).astype(float)
    worst = np.zeros(len(xy))
    for z in (cols["bottom"], 0.5 * (cols["bottom"] + cols["z"]), cols["z"]):
        p = np.column_stack([xy, np.asarray(z, dtype=float)])
        worst = np.maximum(worst, scene.distance_to_surfaces(p, t))
    return worst


def accuracy(scene: Scene, body, points: np.ndarray, t: float | None = None) -> dict:
    cols = mls_io.columns(body)
    cells = blocks_by_cell(cols)
    seen = horizontal_cells_seen(scene, body, points, t)
    good = sum(1 for (i, j, z) in seen if has_block_at(cols, cells.get((i, j), []), z, 0.02))
    dist = block_surface_distance(scene, cols, t)
    return {
        "horizontal_cells_seen": len(seen),
        "horizontal_cells_ok": good,
        "horizontal_fraction": good / max(1, len(seen)),
        "blocks": int(body.nblocks),
        "blocks_off_surface": int((dist > 0.05).sum()),
        "off_surface_fraction": float((dist > 0.05).mean()) if len(dist) else 0.0,
        "cols": cols,
        "cells": cells,
        "seen": seen,
    }


def cells_with_levels(body, cols, cells, x0, x1, y0, y1, levels, tol=0.02) -> tuple[int, int]:
    """(cells in the rectangle holding a block at the first level, those also holding every other)."""
    cs = body.cell_size_m
    n_first = n_all = 0
    for (i, j), ks in cells.items():
        x = body.origin_x_m + (i + 0.5) * cs
        y = body.origin_y_m + (j + 0.5) * cs
        if not (x0 <= x <= x1 and y0 <= y <= y1):
            continue
        if has_block_at(cols, ks, levels[0], tol):
            n_first += 1
            if all(has_block_at(cols, ks, z, tol) for z in levels[1:]):
                n_all += 1
    return n_first, n_all


def scene_with(scene_path: Path, changes: dict[str, dict]) -> Scene:
    data = json.loads(Path(scene_path).read_text())
    for box in data["boxes"]:
        box.update(changes.get(box["name"], {}))
    return Scene.from_dict(data, str(scene_path))
