"""The navigation class every cell should have, from the scene's truth (docs/design.md §6), and what a sweep
could observe of it: the reference the projection's ≥ 97 % agreement is judged by.

The physical class of a cell comes from the solid intervals on the vertical line through its centre
(Scene.vertical_intervals): support = the highest solid top at or below floor_z + step_height;
obstacle when a solid reaches into (support + step_height, support + robot_size); negative when the
support is lower than floor_z - step_height (or there is none: a hole); free otherwise.  A cell keeps
its class only when the beams could see what decides it (`SweepObservation`): the floor level for a
free cell, below the floor for a negative one, a hit and the band for an obstacle; otherwise it is
unknown.

Also `synthetic_mls`: an MLS block list built directly from a sweep's exact points (hits clustered
per cell, observed band from the rays), for tests that must not wait for the map server."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .nav_io import FREE, NEGATIVE, OBSTACLE, UNKNOWN


@dataclass
class GridGeometry:
    x_min: float
    y_min: float
    resolution: float
    width: int
    height: int

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        xs = self.x_min + (np.arange(self.width) + 0.5) * self.resolution
        ys = self.y_min + (np.arange(self.height) + 0.5) * self.resolution
        return np.meshgrid(xs, ys)  # [iy, ix]

    def index(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ix = np.floor((x - self.x_min) / self.resolution).astype(np.int64)
        iy = np.floor((y - self.y_min) / self.resolution).astype(np.int64)
        ok = (ix >= 0) & (iy >= 0) & (ix < self.width) & (iy < self.height)
        return ix, iy, ok


def physical_classes(scene, geom: GridGeometry, robot_size: float, step_height: float,
                     floor_z: float = 0.0, t: float | None = None,
                     offset: tuple[float, float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """(classes[iy, ix], support[iy, ix]) from the scene's boxes at the cell centres (moved by
    `offset` m), ignoring what can be seen."""
    gx, gy = geom.centres()
    gx, gy = gx + offset[0], gy + offset[1]
    iv = scene.vertical_intervals(np.column_stack([gx.ravel(), gy.ravel()]), t)  # (N, nboxes, 2)
    lo, hi = iv[:, :, 0], iv[:, :, 1]
    with np.errstate(invalid="ignore"):
        cand = np.where(hi <= floor_z + step_height, hi, -np.inf)
    support = cand.max(axis=1)
    support[~np.isfinite(support)] = np.nan
    ref = np.where(support >= floor_z - step_height, support, floor_z)
    with np.errstate(invalid="ignore"):
        in_band = (hi > ref[:, None] + step_height) & (lo < ref[:, None] + robot_size)
    obstacle = np.nan_to_num(in_band, nan=0).astype(bool).any(axis=1)
    classes = np.full(len(support), FREE, dtype=np.int8)
    with np.errstate(invalid="ignore"):
        classes[np.isnan(support) | (support < floor_z - step_height)] = NEGATIVE
    classes[obstacle] = OBSTACLE
    shape = gx.shape
    return classes.reshape(shape), support.reshape(shape)


@dataclass
class SweepObservation:
    """Per cell [iy, ix]: the lowest and highest z a beam passed through or ended in (NaN: never),
    and the number of beam endpoints."""
    z_min: np.ndarray
    z_max: np.ndarray
    hits: np.ndarray


def observe(scans: list[dict], geom: GridGeometry, sample_m: float | None = None) -> SweepObservation:
    """Samples every ray of `scans` (tiltmap.scene.synthetic_sweep output, valid returns only) from
    its origin to its end point every `sample_m` (default a quarter cell) and records the cells'
    observed band."""
    sample_m = sample_m or geom.resolution / 4
    n = geom.width * geom.height
    z_min = np.full(n, np.inf)
    z_max = np.full(n, -np.inf)
    hits = np.zeros(n, dtype=np.int64)
    for s in scans:
        p, o = np.asarray(s["points"], float), np.asarray(s["origins"], float)
        if len(p) == 0:
            continue
        d = p - o
        length = np.linalg.norm(d, axis=1)
        steps = int(math.ceil(length.max() / sample_m)) + 1
        f = np.linspace(0.0, 1.0, steps)
        for chunk in range(0, len(p), 256):
            oo, dd = o[chunk:chunk + 256], d[chunk:chunk + 256]
            q = oo[:, None, :] + dd[:, None, :] * f[None, :, None]
            ix, iy, ok = geom.index(q[..., 0], q[..., 1])
            k = (iy * geom.width + ix)[ok]
            z = q[..., 2][ok]
            np.minimum.at(z_min, k, z)
            np.maximum.at(z_max, k, z)
        ix, iy, ok = geom.index(p[:, 0], p[:, 1])
        np.add.at(hits, (iy * geom.width + ix)[ok], 1)
    z_min[~np.isfinite(z_min)] = np.nan
    z_max[~np.isfinite(z_max)] = np.nan
    shape = (geom.height, geom.width)
    return SweepObservation(z_min.reshape(shape), z_max.reshape(shape), hits.reshape(shape))


def boundary_obstacles(scene, geom: GridGeometry, robot_size: float, step_height: float,
                       floor_z: float = 0.0, t: float | None = None) -> np.ndarray:
    """Cells an obstacle touches only along their border (a wall face exactly on a cell edge): the
    hits on that face fall in this cell or its neighbour by rounding, so either class is right."""
    edge = geom.resolution / 2 + 1e-6
    touched = np.zeros((geom.height, geom.width), dtype=bool)
    for dx, dy in ((edge, 0), (-edge, 0), (0, edge), (0, -edge), (edge, edge), (-edge, edge), (edge, -edge),
                   (-edge, -edge)):
        touched |= physical_classes(scene, geom, robot_size, step_height, floor_z, t, (dx, dy))[0] == OBSTACLE
    return touched & (physical_classes(scene, geom, robot_size, step_height, floor_z, t)[0] != OBSTACLE)


def judged(truth: np.ndarray, got: np.ndarray, ambiguous: np.ndarray) -> np.ndarray:
    """The truth to score `got` against: on an ambiguous border cell an obstacle is right too."""
    return np.where(ambiguous & (got == OBSTACLE) & (truth != UNKNOWN), OBSTACLE, truth).astype(np.int8)


def truth_classes(scene, geom: GridGeometry, obs: SweepObservation, robot_size: float, step_height: float,
                  floor_z: float = 0.0, t: float | None = None) -> np.ndarray:
    """The class each cell should have, given what the sweep could observe."""
    phys, support = physical_classes(scene, geom, robot_size, step_height, floor_z, t)
    out = np.full(phys.shape, UNKNOWN, dtype=np.int8)
    with np.errstate(invalid="ignore"):
        floor_seen = obs.z_min <= floor_z + step_height
        below_seen = obs.z_min < floor_z - step_height
    out[(phys == FREE) & floor_seen] = FREE
    out[(phys == NEGATIVE) & below_seen] = NEGATIVE
    with np.errstate(invalid="ignore"):
        band_seen = obs.z_min < floor_z + robot_size  # a beam reached down into the band
    out[(phys == OBSTACLE) & (obs.hits > 0) & band_seen] = OBSTACLE
    return out


def confusion(truth: np.ndarray, got: np.ndarray) -> np.ndarray:
    """4x4 counts, rows = truth class, columns = projected class (unknown, free, obstacle, negative)."""
    m = np.zeros((4, 4), dtype=np.int64)
    np.add.at(m, (truth.ravel().astype(int), got.ravel().astype(int)), 1)
    return m


def format_confusion(m: np.ndarray) -> str:
    names = ("unknown", "free", "obstacle", "negative")
    lines = ["truth \\ grid " + "".join(f"{n:>10}" for n in names)]
    for r in range(4):
        lines.append(f"{names[r]:>13}" + "".join(f"{m[r, c]:>10d}" for c in range(4)))
    agree = np.trace(m) / max(1, m.sum())
    lines.append(f"agreement {100 * agree:.2f} % of {m.sum()} cells")
    return "\n".join(lines)


# ------------------------------------------------------------------ an MLS from exact points
def synthetic_mls(scans: list[dict], geom: GridGeometry, obs: SweepObservation | None = None):
    """An mls_block_list_t of the sweep's end points: per cell, hits sorted by z and split where
    consecutive hits are more than a cell apart; a cluster spanning more than 2 cm is a vertical
    block (top, height), else a horizontal patch (mean).  Observed band from `obs`."""
    from tiltmap_lcm import mls_block_list_t

    pts = np.concatenate([np.asarray(s["points"], float) for s in scans if len(s["points"])])
    var = np.concatenate([np.asarray(s["variance"], float) for s in scans if len(s["points"])])
    ix, iy, ok = geom.index(pts[:, 0], pts[:, 1])
    pts, var, ix, iy = pts[ok], var[ok], ix[ok], iy[ok]
    order = np.lexsort((pts[:, 2], ix, iy))
    pts, var, ix, iy = pts[order], var[order], ix[order], iy[order]
    cell = iy * geom.width + ix
    new_cell = np.r_[True, cell[1:] != cell[:-1]]
    gap = np.r_[True, np.diff(pts[:, 2]) > geom.resolution]
    start = np.flatnonzero(new_cell | gap)
    end = np.r_[start[1:], len(pts)]
    m = mls_block_list_t()
    m.cell_size_m = geom.resolution
    m.origin_x_m, m.origin_y_m = geom.x_min, geom.y_min
    m.min_i = m.min_j = 0
    m.ni, m.nj = geom.width, geom.height
    ci, cj, bx, by, bz, bv, bh, bn, bk, bf = ([] for _ in range(10))
    for a, b in zip(start, end):
        seg = pts[a:b]
        span = float(seg[-1, 2] - seg[0, 2])
        vertical = span > 0.02
        ci.append(int(ix[a]))
        cj.append(int(iy[a]))
        bx.append(float(seg[:, 0].mean()))
        by.append(float(seg[:, 1].mean()))
        bz.append(float(seg[-1, 2]) if vertical else float(seg[:, 2].mean()))
        bv.append(float(var[a:b].mean()))
        bh.append(span if vertical else 0.0)
        bn.append(int(b - a))
        bk.append(1 if vertical else 0)
        bf.append(0 if vertical else 1)
    m.nblocks = len(ci)
    m.cell_i, m.cell_j, m.x, m.y, m.z = ci, cj, bx, by, bz
    m.variance, m.height, m.hits, m.kind, m.flags = bv, bh, bn, bk, bf
    if obs is not None:
        m.ncells = geom.width * geom.height
        m.observed_z_min = [float(v) for v in obs.z_min.ravel()]
        m.observed_z_max = [float(v) for v in obs.z_max.ravel()]
    else:
        m.ncells = 0
        m.observed_z_min, m.observed_z_max = [], []
    return m


# ------------------------------------------------------------------ helpers for tests and tools
def geometry_of(body) -> GridGeometry:
    """The grid of an mls_block_list_t's region (the projection's grid)."""
    return GridGeometry(body.origin_x_m + body.min_i * body.cell_size_m,
                        body.origin_y_m + body.min_j * body.cell_size_m, body.cell_size_m, body.ni, body.nj)


def observation_of(body) -> SweepObservation:
    """What an MLS map says was observed: its observed band per cell, and a cell with a block as hit."""
    shape = (body.nj, body.ni)
    if body.ncells == body.ni * body.nj and body.ncells > 0:
        z_min = np.asarray(body.observed_z_min, dtype=float).reshape(shape)
        z_max = np.asarray(body.observed_z_max, dtype=float).reshape(shape)
    else:
        z_min = np.full(shape, np.nan)
        z_max = np.full(shape, np.nan)
    hits = np.zeros(shape, dtype=np.int64)
    if body.nblocks:
        i = np.asarray(body.cell_i) - body.min_i
        j = np.asarray(body.cell_j) - body.min_j
        ok = (i >= 0) & (j >= 0) & (i < body.ni) & (j < body.nj)
        np.add.at(hits, (j[ok], i[ok]), np.asarray(body.hits)[ok])
    return SweepObservation(z_min, z_max, hits)


def sweep_map(scene, geom: GridGeometry, pans_deg=(0.0,), noise_scale: float = 0.0, seed: int = 0):
    """(scans, observation, synthetic mls_block_list_t) of one sweep per pan of the scene's robot."""
    from .scene import synthetic_sweep
    scans = [s for k, pan in enumerate(pans_deg)
             for s in synthetic_sweep(scene, pan_deg=pan, noise_scale=noise_scale, seed=seed + k)]
    obs = observe(scans, geom)
    return scans, obs, synthetic_mls(scans, geom, obs)


def box_cells(scene, name: str, geom: GridGeometry) -> np.ndarray:
    """Mask [iy, ix] of the cells whose centre lies in the footprint of the named box (axis-aligned
    boxes; a box thinner than a cell gets the cells it crosses)."""
    box = next(b for b in scene.boxes if b.name == name)
    gx, gy = geom.centres()
    half = np.maximum(box.half[:2], geom.resolution / 2)
    return (np.abs(gx - box.center[0]) <= half[0] + 1e-9) & (np.abs(gy - box.center[1]) <= half[1] + 1e-9)
