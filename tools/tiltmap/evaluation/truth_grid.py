"""The navigation class every cell should have, from the scene's truth (docs/design.md §6), and what a sweep
could observe of it: the reference the projection's agreement is judged by.

Two truths.  The single-level one (`physical_classes`, `truth_classes`; projection2d's rule before the
ground by reachability): from the solid intervals on the vertical line through each cell's centre
(Scene.vertical_intervals), support = the highest solid top at or below floor_z + step_height;
obstacle when a solid reaches into (support + step_height, support + robot_size); negative when the
support is lower than floor_z - step_height (or there is none: a hole); free otherwise.

The reachable one (`reachable_physical`, `reachable_truth`), the same rule as projection2d's
(docs/design.md §6.2) applied to the scene's true surfaces instead of a map: a point's levels are the
tops of its solids that no other solid covers; a level is a place to stand when no solid reaches
into (level + step_height, level + robot_size) and its face is no steeper than max_slope.  The ground
grows from the level the robot stands on (the highest below its tilt axis at its position) to a
4-neighbour's level within step_height, through places to stand only; a level reached with
something in its band is an obstacle.  A place to stand next to a point whose column has no solid
within step_height of it is a drop edge (negative).  A point never reached takes the ground of the
nearest reached one, r: obstacle when a solid reaches into (r + step_height, r + robot_size),
negative when its highest top at or below r + step_height is lower than r - step_height (or it has
none), unknown otherwise (ground at the robot's level that nothing connects to it).  It is computed on
a raster twice as fine as the grid, whose every other point is a cell centre; a cell takes its
centre's class, and a cell with a different class within max(5 cm, 2σ of the range noise at its
distance) of its centre is near a class boundary and is not judged (`ReachableTruth.judge`).

In both, a cell keeps its class only when the beams could see what decides it (`SweepObservation`):
the ground level for a free cell, below the ground for a negative one, a hit and the band for an
obstacle; otherwise it is unknown.

Also `synthetic_mls`: an MLS block list built directly from a sweep's exact points (hits clustered
per cell, observed band from the rays), for tests that must not wait for the map server."""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ..nav_io import FREE, NEGATIVE, OBSTACLE, UNKNOWN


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
    from ..scene import synthetic_sweep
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


# ------------------------------------------------------------------ the truth by reachability
MAX_SLOPE_DEG = 15.0        # projection2d's max_slope default
MAX_LEVELS = 8              # levels and merged solid intervals kept per raster point


@dataclass
class Surfaces:
    """The solids along the vertical line of every point of a raster [iy, ix]: the tops one could
    stand on (`level`, ascending, NaN padded) with the slope of their face in degrees, and the union
    of the solid intervals (`lo`, `hi`, NaN padded)."""
    level: np.ndarray
    slope: np.ndarray
    lo: np.ndarray
    hi: np.ndarray


def _top_slopes(box, xy: np.ndarray) -> np.ndarray:
    """The slope (deg) of the face through which the vertical line at each (x, y) leaves `box` upwards."""
    o = box.to_local(np.column_stack([xy, np.full(len(xy), -1e3)]))
    d = box.rotation[2]                       # the world's +z in the box's frame
    with np.errstate(divide="ignore", invalid="ignore"):
        t_exit = np.maximum((-box.half - o) / d, (box.half - o) / d)
    t_exit = np.where(d == 0, np.inf, t_exit)
    axis = np.argmin(t_exit, axis=1)
    return np.degrees(np.arccos(np.clip(np.abs(box.rotation[2, axis]), 0.0, 1.0)))


def surfaces(scene, geom: GridGeometry, t: float | None = None, chunk: int = 8192, nudge: float = 1e-6) -> Surfaces:
    """The Surfaces of `geom`'s points, each moved by `nudge` m in x and y: a raster point exactly on
    the seam of two touching boxes (a cell edge, where scenes put their seams) would otherwise fall
    in neither by rounding."""
    gx, gy = geom.centres()
    xy = np.column_stack([gx.ravel() + nudge, gy.ravel() + nudge])
    n, k = len(xy), MAX_LEVELS
    level = np.full((n, k), np.nan)
    slope = np.full((n, k), np.nan)
    lo_u = np.full((n, k), np.nan)
    hi_u = np.full((n, k), np.nan)
    boxes = [b for b in scene.boxes if b.visible(t)]
    for a in range(0, n, chunk):
        p = xy[a:a + chunk]
        iv = scene.vertical_intervals(p, t)                      # (m, nboxes, 2)
        lo, hi = iv[:, :, 0], iv[:, :, 1]
        sl = np.full(lo.shape, np.nan)
        for j, b in enumerate(scene.boxes):
            if b in boxes:
                hit = np.isfinite(hi[:, j])
                if hit.any():
                    sl[hit, j] = _top_slopes(b, p[hit])
        with np.errstate(invalid="ignore"):
            # a top inside another solid, or under one resting on it (the floor under a low step),
            # is no surface
            buried = ((lo[:, None, :] <= hi[:, :, None] + 1e-6) & (hi[:, None, :] > hi[:, :, None] + 1e-6)).any(axis=2)
        tops = np.where(np.isfinite(hi) & ~buried, hi, np.inf)
        order = np.argsort(tops, axis=1)[:, :k]
        tk = np.take_along_axis(tops, order, axis=1)
        sk = np.take_along_axis(sl, order, axis=1)
        ok = np.isfinite(tk)
        level[a:a + chunk, :order.shape[1]] = np.where(ok, tk, np.nan)
        slope[a:a + chunk, :order.shape[1]] = np.where(ok, sk, np.nan)
        # the union of the intervals, merged where they touch or overlap
        lo_s = np.where(np.isfinite(lo), lo, np.inf)
        o2 = np.argsort(lo_s, axis=1)
        los = np.take_along_axis(lo_s, o2, axis=1)
        his = np.take_along_axis(np.where(np.isfinite(hi), hi, -np.inf), o2, axis=1)
        run_hi = np.maximum.accumulate(his, axis=1)
        start = np.ones(los.shape, dtype=bool)
        start[:, 1:] = los[:, 1:] > run_hi[:, :-1] + 1e-9
        valid = np.isfinite(los)
        start &= valid
        gid = np.cumsum(start, axis=1) - 1                      # the merged interval each belongs to
        keep = valid & (gid < k)
        rows = np.broadcast_to(np.arange(len(p))[:, None], gid.shape)
        lo_c = np.full((len(p), k), np.nan)
        hi_c = np.full((len(p), k), -np.inf)
        first = start & keep
        lo_c[rows[first], gid[first]] = los[first]
        np.maximum.at(hi_c, (rows[keep], gid[keep]), his[keep])
        lo_u[a:a + chunk] = lo_c
        hi_u[a:a + chunk] = np.where(np.isfinite(hi_c), hi_c, np.nan)
    shape = (geom.height, geom.width, k)
    return Surfaces(level.reshape(shape), slope.reshape(shape), lo_u.reshape(shape), hi_u.reshape(shape))


def _shift(a: np.ndarray, dy: int, dx: int, fill) -> np.ndarray:
    """a moved by (dy, dx) raster steps (out[y, x] = a[y - dy, x - dx]), `fill` where nothing moved in."""
    out = np.full_like(a, fill)
    h, w = a.shape[:2]
    out[max(dy, 0): h + min(dy, 0), max(dx, 0): w + min(dx, 0)] = a[max(-dy, 0): h - max(dy, 0),
                                                                    max(-dx, 0): w - max(dx, 0)]
    return out


def _any_in(lo: np.ndarray, hi: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether some interval [lo, hi] of each point overlaps [a, b] (NaN intervals never do)."""
    with np.errstate(invalid="ignore"):
        return ((lo <= b[..., None]) & (hi >= a[..., None])).any(axis=-1)


@dataclass
class ReachablePhysical:
    """The reachable rule on the scene's surfaces, raster [iy, ix] (no observation)."""
    geom: GridGeometry
    classes: np.ndarray          # FREE, OBSTACLE, NEGATIVE, or UNKNOWN (ground nothing connects to)
    ground: np.ndarray           # the level reached (a place to stand, else the blocked level), NaN
    ref: np.ndarray              # ground where one stands, else the nearest such point's
    stand: np.ndarray            # reached at a place to stand
    robot_ground: float


def robot_level(scene, surf: Surfaces, geom: GridGeometry, robot: tuple[float, float] | None = None,
                sensor_z: float | None = None) -> tuple[int, int, float]:
    """(iy, ix, z) of the level the robot stands on: the highest top below its tilt axis at its
    position (the scene's robot and h0 unless given)."""
    x, y = robot if robot is not None else scene.robot[:2]
    top = scene.h0 if sensor_z is None else sensor_z
    ix, iy, ok = geom.index(np.array([x]), np.array([y]))
    if not ok[0]:
        raise ValueError(f"the robot ({x:.2f}, {y:.2f}) is outside the raster")
    lv = surf.level[iy[0], ix[0]]
    below = lv[np.isfinite(lv) & (lv < top)]
    if len(below) == 0:
        raise ValueError(f"nothing to stand on under the robot at ({x:.2f}, {y:.2f})")
    return int(iy[0]), int(ix[0]), float(below.max())


def reachable_physical(scene, geom: GridGeometry, robot_size: float, step_height: float,
                       max_slope_deg: float = MAX_SLOPE_DEG, t: float | None = None,
                       robot: tuple[float, float] | None = None, surf: Surfaces | None = None) -> ReachablePhysical:
    """The classes of the reachable rule at every point of `geom` (see the module's docstring)."""
    surf = surf if surf is not None else surfaces(scene, geom, t)
    h, w, k = surf.level.shape
    n = h * w
    level = surf.level.reshape(n, k)
    lo = surf.lo.reshape(n, k)
    hi = surf.hi.reshape(n, k)
    with np.errstate(invalid="ignore"):
        blocked = np.zeros((n, k), dtype=bool)
        for j in range(k):   # something of the point's solids in the band above level j
            z = level[:, j]
            blocked[:, j] = ((hi > (z + step_height)[:, None]) & (lo < (z + robot_size)[:, None])).any(axis=1)
        stand = np.isfinite(level) & ~blocked & (surf.slope.reshape(n, k) <= max_slope_deg)
    ry, rx, zr = robot_level(scene, surf, geom, robot)
    # breadth first over (point, level)
    lv = [[z for z in row if z == z] for row in level.tolist()]
    st = stand.tolist()
    visited = [bytearray(len(r)) for r in lv]
    ground = [math.nan] * n
    kind = bytearray(n)      # 1 place to stand reached, 2 only a blocked level reached
    start = ry * w + rx
    k0 = min(range(len(lv[start])), key=lambda j: abs(lv[start][j] - zr))
    visited[start][k0] = 1
    queue = deque([(start, k0)])
    while queue:
        c, j = queue.popleft()
        z = lv[c][j]
        if not st[c][j]:
            if kind[c] == 0:
                ground[c], kind[c] = z, 2
            continue
        if kind[c] != 1 or abs(z - zr) < abs(ground[c] - zr):
            ground[c] = z
        kind[c] = 1
        cy, cx = divmod(c, w)
        for nb in (c + 1 if cx + 1 < w else -1, c - 1 if cx > 0 else -1, c + w if cy + 1 < h else -1,
                   c - w if cy > 0 else -1):
            if nb < 0:
                continue
            row, seen = lv[nb], visited[nb]
            for jj in range(len(row)):
                if not seen[jj] and abs(row[jj] - z) <= step_height:
                    seen[jj] = 1
                    queue.append((nb, jj))
    ground_a = np.asarray(ground).reshape(h, w)
    kind_a = np.frombuffer(bytes(kind), dtype=np.uint8).reshape(h, w)
    # the reference of the points not reached: the nearest place to stand's ground
    ref = np.where(kind_a == 1, ground_a, np.nan)
    while True:
        missing = np.isnan(ref)
        if not missing.any():
            break
        grown = ref.copy()
        for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            src = _shift(ref, dy, dx, np.nan)
            take = np.isnan(grown) & ~np.isnan(src)
            grown[take] = src[take]
        if np.array_equal(np.isnan(grown), missing):
            grown[np.isnan(grown)] = zr
            ref = grown
            break
        ref = grown
    lo3, hi3, lev3 = surf.lo, surf.hi, surf.level
    classes = np.full((h, w), UNKNOWN, dtype=np.int8)
    standing = kind_a == 1
    # drop edges: a 4-neighbour whose column has no solid within a step of the ground
    drop = np.zeros((h, w), dtype=bool)
    for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        nlo, nhi = _shift(lo3, dy, dx, np.nan), _shift(hi3, dy, dx, np.nan)
        inside = _shift(np.ones((h, w), dtype=bool), dy, dx, False)
        near = _any_in(nlo, nhi, ground_a - step_height, ground_a + step_height)
        drop |= inside & ~near
    classes[standing] = np.where(drop[standing], NEGATIVE, FREE)
    classes[kind_a == 2] = OBSTACLE
    out = kind_a == 0
    with np.errstate(invalid="ignore"):
        band = ((hi3 > (ref + step_height)[..., None]) & (lo3 < (ref + robot_size)[..., None])).any(axis=-1)
        below = np.where(lev3 <= (ref + step_height)[..., None], lev3, -np.inf).max(axis=-1)
    low = (below < ref - step_height)                       # -inf: nothing below at all, a hole
    classes[out & band] = OBSTACLE
    classes[out & ~band & low] = NEGATIVE
    return ReachablePhysical(geom, classes, ground_a, ref, standing, zr)


@dataclass
class ClassScore:
    truth: int                   # judged cells of this class in the truth
    predicted: int               # judged cells the grid gives this class
    correct: int

    @property
    def precision(self) -> float:
        return self.correct / self.predicted if self.predicted else float("nan")

    @property
    def recall(self) -> float:
        return self.correct / self.truth if self.truth else float("nan")


@dataclass
class GridScore:
    """A grid against a truth on the judged cells (truth known, not near a class boundary)."""
    confusion: np.ndarray        # 4x4, rows truth, columns grid
    scores: dict[str, ClassScore]
    judged: int
    excluded: int                # known cells left out as near a boundary
    agreement: float

    def worst(self) -> float:
        vals = [v for sc in self.scores.values() if sc.truth for v in (sc.precision, sc.recall)]
        vals += [sc.precision for sc in self.scores.values() if not sc.truth and sc.predicted]
        return min(vals) if vals else float("nan")

    def table(self) -> str:
        rows = [format_confusion(self.confusion),
                f"judged {self.judged} cells, {self.excluded} near a boundary left out"]
        for name, sc in self.scores.items():
            rows.append(f"{name:>9}: truth {sc.truth:6d} grid {sc.predicted:6d} precision {sc.precision:7.4f} "
                        f"recall {sc.recall:7.4f}")
        return "\n".join(rows)


@dataclass
class ReachableTruth:
    """The reachable truth of a grid's cells [iy, ix] given what the sweep observed."""
    geom: GridGeometry
    classes: np.ndarray          # with observability: UNKNOWN where the beams could not tell
    physical: np.ndarray         # the class at the cell centre, observed or not
    ground: np.ndarray           # the reached ground at the cell centre (NaN: not reached)
    near_boundary: np.ndarray    # a different class within the margin of the centre
    margin: np.ndarray           # m, per cell
    robot_ground: float
    fine: ReachablePhysical = field(repr=False, default=None)

    def judge(self, got: np.ndarray) -> GridScore:
        judged = (self.classes != UNKNOWN) & ~self.near_boundary
        conf = confusion(np.where(judged, self.classes, UNKNOWN), np.where(judged, got, UNKNOWN))
        conf[0, :] = 0
        scores = {name: ClassScore(int(conf[c, :].sum()), int(conf[1:, c].sum()), int(conf[c, c]))
                  for c, name in ((FREE, "free"), (OBSTACLE, "obstacle"), (NEGATIVE, "negative"))}
        n = int(judged.sum())
        return GridScore(conf, scores, n, int(((self.classes != UNKNOWN) & self.near_boundary).sum()),
                         float(np.trace(conf) / n) if n else float("nan"))


def range_margin(scene, geom: GridGeometry, ground: np.ndarray, noise_scale: float) -> np.ndarray:
    """max(5 cm, 2σ of the range noise) per cell, σ at the distance from the sensor to the cell's
    centre at its ground height (0 where it has none), at most the laser's range (nothing farther
    is seen)."""
    from ..scene import MAX_RANGE_M, SENSOR_UP_M, sigma_of_range
    gx, gy = geom.centres()
    gz = np.where(np.isfinite(ground), ground, 0.0)
    r = np.sqrt((gx - scene.robot[0]) ** 2 + (gy - scene.robot[1]) ** 2 + (gz - scene.h0 - SENSOR_UP_M) ** 2)
    return np.maximum(0.05, 2.0 * noise_scale * sigma_of_range(np.minimum(r, MAX_RANGE_M)))


def reachable_truth(scene, geom: GridGeometry, obs: SweepObservation, robot_size: float, step_height: float,
                    max_slope_deg: float = MAX_SLOPE_DEG, noise_scale: float = 1.0, t: float | None = None,
                    robot: tuple[float, float] | None = None) -> ReachableTruth:
    """The reachable truth of every cell of `geom` (see the module's docstring), with the cells near
    a class boundary marked."""
    from ..scene import MAX_RANGE_M, sigma_of_range
    s = geom.resolution / 2
    worst = max(0.05, 2.0 * noise_scale * float(sigma_of_range(MAX_RANGE_M)))
    pad = int(math.ceil((worst + geom.resolution) / s)) + 1
    fine = GridGeometry(geom.x_min + geom.resolution / 2 - pad * s - s / 2,
                        geom.y_min + geom.resolution / 2 - pad * s - s / 2, s,
                        2 * (geom.width - 1) + 2 * pad + 1, 2 * (geom.height - 1) + 2 * pad + 1)
    phys = reachable_physical(scene, fine, robot_size, step_height, max_slope_deg, t, robot)
    cy = slice(pad, pad + 2 * (geom.height - 1) + 1, 2)
    cx = slice(pad, pad + 2 * (geom.width - 1) + 1, 2)
    centre = phys.classes[cy, cx]
    ground = phys.ground[cy, cx]
    ref = phys.ref[cy, cx]
    margin = range_margin(scene, geom, ground, noise_scale)
    # Near a boundary: another class at a fine point within the margin of the cell, the cell being
    # its whole square (a cell's class is what its square holds, and a point of a wall 6 cm away
    # lands in the cell whose centre is 8.5 cm away): within margin + half a cell of the centre
    # along x and along y, and half a fine step more, the raster's own reach.
    half = geom.resolution / 2
    reach = np.floor((margin + half + s / 2) / s + 1e-9).astype(int)
    near = np.zeros(centre.shape, dtype=bool)
    for dy in range(-reach.max(), reach.max() + 1):
        for dx in range(-reach.max(), reach.max() + 1):
            if not (dy or dx):
                continue
            d = max(abs(dy), abs(dx)) * s
            within = margin + half + s / 2 >= d - 1e-9
            if not within.any():
                continue
            other = phys.classes[pad + dy: pad + dy + 2 * (geom.height - 1) + 1: 2,
                                 pad + dx: pad + dx + 2 * (geom.width - 1) + 1: 2]
            near |= within & (other != centre)
    out = np.full(centre.shape, UNKNOWN, dtype=np.int8)
    with np.errstate(invalid="ignore"):
        stand = phys.stand[cy, cx]
        seen_ground = obs.z_min <= ground + step_height
        on_ground = stand & seen_ground & np.isin(centre, (FREE, NEGATIVE))
        out[on_ground] = centre[on_ground]
        reached = np.isfinite(ground)
        level = np.where(reached, ground, ref)
        hit_band = (obs.hits > 0) & (obs.z_min < level + robot_size)
        out[(centre == OBSTACLE) & hit_band] = OBSTACLE
        below_seen = obs.z_min < ref - step_height
        out[~reached & (centre == NEGATIVE) & below_seen] = NEGATIVE
    return ReachableTruth(geom, out, centre, ground, near, margin, phys.robot_ground, phys)


# ------------------------------------------------------------------ what a run saw, and its grid
def true_hits(scene, points: dict, t: float | None = None, chunk: int = 4096) -> list[dict]:
    """What each beam of points.npz could observe, as one 'scan' for `observe`: its ray from the
    origin towards the measured point, up to where it truly hit the scene (ray-cast), or up to the
    measured point when the reading fell short of that (beyond what the sensor reported, the map
    was told nothing).  The noise cannot make the truth see into a solid, and a short reading does
    not make it see farther than the sensor said."""
    from ..scene import MAX_RANGE_M
    o = np.asarray(points["origin"], float)
    d = np.asarray(points["xyz"], float) - o
    measured = np.linalg.norm(d, axis=1)
    d /= np.maximum(measured, 1e-12)[:, None]
    r = np.concatenate([scene.raycast(o[a:a + chunk], d[a:a + chunk], t, math.inf)
                        for a in range(0, len(o), chunk)]) if len(o) else np.zeros(0)
    ok = np.isfinite(r) & (r <= MAX_RANGE_M)
    r = np.minimum(r, measured)
    return [{"points": o[ok] + d[ok] * r[ok, None], "origins": o[ok]}]
