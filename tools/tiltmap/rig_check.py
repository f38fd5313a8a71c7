"""The rig's sanity check on every run (docs/calibration.md, "The check on every run").

A rig that is mounted or timed otherwise than sync assumes shows in a run's own points in two ways:
- the up and the down sweep disagree.  Everything but the tilt's direction and speed is the same in
  both, so whatever differs between them (a clock offset, the PTU's command latency) is a
  difference in tilt: one sweep's map is turned about the tilt axis against the other's, and the
  surfaces that turn moves across (the floor ahead, the ceiling) come out doubled;
- the floor leans: a static error of the bracket (the laser's roll, the tilt encoder's zero) places
  both sweeps alike, so it does not show between them but in the floor.

`check(points, direction)` measures both on the arrays of points.npz and each point's sweep
direction; `check_run(out_dir)` reads a run's points.npz and finds the sweeps in its bus.lcmlog.
Neither raises: what cannot be measured is null, with the reason.

The disagreement: one sweep's points against planes fitted to the other sweep's points in CELL_M
cells, both ways; per cell the mean distance (the two local surfaces' distance, the noise averaged
out), RMS over the cells where the tilt moves the surface across itself, each cell weighted by its
points over its σ².  Judged against twice the laser's range noise there, σ(range)·|n·beam| at the
compared points' ranges times the run's noise scale, but never below THRESHOLD_FLOOR_M.
"""
from __future__ import annotations

import itertools
import math
import time
from pathlib import Path

import numpy as np

from .calibrate import FLOOR_COS, MIN_INCIDENCE
from .scene import sigma_of_range

# The cells (m).  A cell's plane must be determined well beyond the URG's noise (10 mm, 1 % of the
# range: a 10 cm patch at 3 m is as thin as it is noisy), and the sparse sweep (3° a revolution:
# its lines 25 cm apart on the floor at 2 m) must still put points into the dense one's cells.
CELL_M = 0.2
# A cell's plane needs this many points of its sweep ...
MIN_CELL_POINTS = 10
# ... spread as a patch, not a line (its second axis' standard deviation at least this fraction of
# the cell: one revolution's readings do not fix a plane) ...
MIN_PATCH_SPREAD = 1.0 / 6.0
# ... its normal known within this (rad) ...
MAX_NORMAL_SD = math.radians(4.0)
# ... and thin within the noise: at most this many σ across it, plus 2 mm (an edge, a corner, two
# surfaces in the cell are thicker).
MAX_THICKNESS_SIGMAS = 2.0
# A point is compared with the plane of the cell (its own or a neighbour) whose centroid is nearest
# along the plane, if within this many cells.
MAX_ALONG_CELLS = 0.6
# Points further than this from the other sweep's plane (4σ across it plus 3 cm) are of another
# surface in the cell, not a disagreement.
OUTLIER_SIGMAS, OUTLIER_EXTRA_M = 4.0, 0.03
# A tilt difference Δ between the sweeps moves a surface across itself by Δ·|n·(a × (p − A))|
# (a the tilt axis' direction, A a point on it): the floor by its distance ahead, a wall ahead not
# at all.  Only cells where that lever is at least this (m) are compared: elsewhere a tilt
# difference hardly shows, and the cells would only dilute it with noise.
MIN_LEVER_M = 1.0
# Never warn below this (m): the URG's stated accuracy (10 mm).  A run without noise (noise scale
# 0) has σ = 0, and the drivers' timing alone (the PTU's command latency, 5-15 ms in devsim's
# realistic world) turns a 30°/s sweep against a 5°/s one by about 0.3°.
THRESHOLD_FLOOR_M = 0.010
# The floor leaning by more than this (degrees) is a warning too.
FLOOR_TILT_WARN_DEG = 1.0
# Floor candidates: level cells (normal within FLOOR_COS of vertical, calibrate's floor test) at
# least this far below the sensor.
FLOOR_BELOW_SENSOR_M = 0.3
# Per sweep direction at most this many points (a random subsample, fixed seed): the check must
# take well under 2 s.
MAX_POINTS = 60000
# A direction with fewer points than this, or fewer compared points in all, is not measured.
MIN_SWEEP_POINTS = 2000
MIN_COMPARED = 500
# Without sweep ids on the POINTS (a replay), a tilt move with at least this many scans' points
# counts as a sweep.
MIN_MOVE_SCANS = 20

UP, DOWN = 1, -1


# ------------------------------------------------------------------------------ which sweep
def sweeps_from_log(log_path: str | Path, scan: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, dict]:
    """Each point's sweep direction (UP, DOWN, 0 outside a sweep) from a run's bus log: the sweep
    id sync stamps on each scan's POINTS, and the tilt move (PTU_MOTION) in force at the sweep's
    middle.  The moves to a sweep's start are not sweeps (sync stamps their scans -1).  A log whose
    POINTS carry no sweep id (a replay: sync saw no SWEEP_REQUEST) takes the tilt moves with at
    least MIN_MOVE_SCANS scans' points as its sweeps.  Also returns, per direction, the number of
    sweeps and their tilt speed (deg/s), and how the sweeps were found."""
    from tiltmap_lcm import point_cloud_t, ptu_command_t, ptu_motion_t

    from .lcmlog import events

    sweep_of_scan: dict[int, int] = {}
    moves = []          # (t0 s, from rad, to rad, speed rad/s, end s)
    for e in events(log_path, {"POINTS", "PTU_MOTION"}):
        if e.channel == "POINTS":
            m = point_cloud_t.decode(e.data)
            sweep_of_scan[int(m.scan_seq)] = int(m.sweep_id)
        else:
            m = ptu_motion_t.decode(e.data)
            if m.axis == ptu_command_t.AXIS_TILT and all(map(math.isfinite, (m.from_rad, m.to_rad, m.speed_rad_s))):
                moves.append((m.t0_utime * 1e-6, m.from_rad, m.to_rad, abs(m.speed_rad_s), _move_end(m)))
    moves.sort()
    direction = np.zeros(len(t), np.int8)
    info = {"up": {"sweeps": 0, "speed_deg_s": None}, "down": {"sweeps": 0, "speed_deg_s": None}}
    speeds = {"up": [], "down": []}
    if not moves:
        info["from"] = "no tilt moves (PTU_MOTION) in the log"
        return direction, info
    t0s = np.array([mv[0] for mv in moves])

    def move_direction(k: int) -> int:
        d = moves[k][2] - moves[k][1]
        return UP if d > math.radians(1.0) else DOWN if d < -math.radians(1.0) else 0

    def count(k: int, d: int) -> None:
        name = "up" if d == UP else "down"
        info[name]["sweeps"] += 1
        speeds[name].append(math.degrees(moves[k][3]))

    ids = np.array([sweep_of_scan.get(int(s), -1) for s in scan], np.int64)
    if (ids >= 0).any():
        info["from"] = "the sweep ids on POINTS, each sweep's direction from its tilt move (PTU_MOTION)"
        for sid in np.unique(ids[ids >= 0]):
            m = ids == sid
            k = int(np.searchsorted(t0s, float(np.median(t[m])), side="right")) - 1
            d = move_direction(k) if k >= 0 else 0
            direction[m] = d
            if d:
                count(k, d)
    else:
        info["from"] = (f"the tilt moves (PTU_MOTION) with at least {MIN_MOVE_SCANS} scans' points "
                        "(the POINTS carry no sweep ids)")
        for k, (t0, _, _, _, end) in enumerate(moves):
            m = (t >= t0) & (t <= end)
            d = move_direction(k)
            if d and len(np.unique(scan[m])) >= MIN_MOVE_SCANS:
                direction[m] = d
                count(k, d)
    for name in ("up", "down"):
        if speeds[name]:
            info[name]["speed_deg_s"] = round(float(np.median(speeds[name])), 3)
    return direction, info


def _move_end(m) -> float:
    """When a tilt move ends (the drivers' model of a move), or its start if it cannot be modelled."""
    from .ptu_driver.profile import AxisMove
    try:
        return AxisMove(m.t0_utime * 1e-6, m.from_rad, m.to_rad, m.speed_rad_s, m.base_speed_rad_s,
                        m.accel_rad_s2, m.start_speed_rad_s).end_time
    except (ValueError, ZeroDivisionError):
        return m.t0_utime * 1e-6


# ------------------------------------------------------------------------------------ cells
def _cell_keys(xyz: np.ndarray, cell: float) -> np.ndarray:
    return _keys(np.floor(xyz / cell).astype(np.int64))


def _keys(ijk: np.ndarray) -> np.ndarray:
    ijk = np.clip(ijk + (1 << 20), 0, (1 << 21) - 1)
    return (ijk[:, 0] << 42) | (ijk[:, 1] << 21) | ijk[:, 2]


def _unit_beams(xyz: np.ndarray, origin: np.ndarray) -> np.ndarray:
    beam = xyz - origin
    return beam / np.maximum(np.linalg.norm(beam, axis=1), 1e-9)[:, None]


class _Cells:
    """One point set cut into cells, with each cell's plane: centroid, normal (the least-variance
    axis) and the covariance's eigenvalues."""

    def __init__(self, xyz: np.ndarray, cell: float):
        key = _cell_keys(xyz, cell)
        self.order = np.argsort(key, kind="stable")
        self.keys, start, self.count = np.unique(key[self.order], return_index=True, return_counts=True)
        if not len(xyz):
            self.mean, self.eig, self.normal = np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3))
            self.of_point = np.zeros(0, np.int64)
            return
        p = xyz[self.order]
        self.mean = np.add.reduceat(p, start, axis=0) / self.count[:, None]
        d = p - np.repeat(self.mean, self.count, axis=0)
        cov = np.add.reduceat(d[:, :, None] * d[:, None, :], start, axis=0) / self.count[:, None, None]
        w, v = np.linalg.eigh(cov)
        self.eig = np.maximum(w, 0.0)
        self.normal = v[:, :, 0]
        self.of_point = np.empty(len(xyz), np.int64)          # each point's cell
        self.of_point[self.order] = np.repeat(np.arange(len(self.keys)), self.count)

    def index_of(self, key: np.ndarray) -> np.ndarray:
        """The cell of each key (-1: no such cell)."""
        if not len(self.keys):
            return np.full(len(key), -1)
        i = np.clip(np.searchsorted(self.keys, key), 0, len(self.keys) - 1)
        return np.where(self.keys[i] == key, i, -1)

    def planar(self, xyz: np.ndarray, origin: np.ndarray, sigma: np.ndarray, cell: float) -> np.ndarray:
        """The cells whose points determine a plane well: enough points, a patch and not a line, the
        normal known within MAX_NORMAL_SD, thin within the noise across the plane."""
        if not len(self.keys):
            return np.zeros(0, bool)
        across = sigma * np.abs(np.einsum("ij,ij->i", _unit_beams(xyz, origin), self.normal[self.of_point]))
        s2 = np.bincount(self.of_point, across ** 2, minlength=len(self.keys)) / self.count
        l0, l1 = self.eig[:, 0], self.eig[:, 1]
        return ((self.count >= MIN_CELL_POINTS) & (l1 >= (MIN_PATCH_SPREAD * cell) ** 2)
                & (l0 <= MAX_NORMAL_SD ** 2 * self.count * l1)
                & (np.sqrt(l0) <= MAX_THICKNESS_SIGMAS * np.sqrt(s2) + 0.002))


def _against(planes: _Cells, ok: np.ndarray, xyz: np.ndarray, origin: np.ndarray, sigma: np.ndarray,
             cell: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The other sweep's points against `planes`' good planes (`ok`): each point against the plane
    of the cell, its own or one of the 26 around it, whose centroid is nearest along the plane (a
    disagreement moves points across the cells' boundaries: the point's own cell alone would lose
    just the points that disagree most).  Returns the signed distances, the σ across the plane and
    each point's cell; grazing readings, points beyond MAX_ALONG_CELLS along the plane and points
    of another surface left out."""
    base = np.floor(xyz / cell).astype(np.int64)
    best = np.full(len(xyz), -1)
    best_along = np.full(len(xyz), np.inf)
    for off in itertools.product((-1, 0, 1), repeat=3):
        idx = planes.index_of(_keys(base + np.array(off)))
        k = np.flatnonzero(idx >= 0)
        k = k[ok[idx[k]]]
        d = xyz[k] - planes.mean[idx[k]]
        across = np.einsum("ij,ij->i", d, planes.normal[idx[k]])
        along = np.sqrt(np.maximum(np.einsum("ij,ij->i", d, d) - across ** 2, 0.0))
        better = along < best_along[k]
        best[k[better]] = idx[k[better]]
        best_along[k[better]] = along[better]
    m = np.flatnonzero((best >= 0) & (best_along <= MAX_ALONG_CELLS * cell))
    idx = best[m]
    n = planes.normal[idx]
    inc = np.abs(np.einsum("ij,ij->i", _unit_beams(xyz[m], origin[m]), n))
    r = np.einsum("ij,ij->i", xyz[m] - planes.mean[idx], n)
    across = sigma[m] * inc
    keep = (inc >= MIN_INCIDENCE) & (np.abs(r) <= OUTLIER_SIGMAS * across + OUTLIER_EXTRA_M)
    return r[keep], across[keep], idx[keep]


# ------------------------------------------------------------------------------- the tilt axis
def _tilt_axis(origin: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The tilt axis (a point on it, its direction) from one sweep direction's beam origins: sync
    places the scan centre on a circle about the axis, in the vertical plane of the pan.  None when
    the origins are not on one such arc (several pans, too short a tilt range)."""
    if len(origin) < 10:
        return None
    c = origin.mean(axis=0)
    x = origin - c
    w, v = np.linalg.eigh(x.T @ x / len(x))
    a = v[:, 0]
    if not (w[2] > 1e-4 and w[0] < 1e-3 * w[1] and abs(a[2]) < 0.1):
        return None
    e1, e2 = v[:, 2], v[:, 1]
    u, s = x @ e1, x @ e2
    sol = np.linalg.lstsq(np.column_stack([2 * u, 2 * s, np.ones(len(u))]), u ** 2 + s ** 2, rcond=None)[0]
    radius = math.sqrt(max(sol[2] + sol[0] ** 2 + sol[1] ** 2, 0.0))
    if not 0.01 < radius < 1.0:
        return None
    return c + sol[0] * e1 + sol[1] * e2, a


def _common_tilt_axis(origin_up: np.ndarray, t_up: np.ndarray | None, origin_down: np.ndarray):
    """The tilt axis both directions turned about, its direction the one the up sweep turned
    positively about when its times are known (None: unknown, or the two differ)."""
    au, ad = _tilt_axis(origin_up), _tilt_axis(origin_down)
    if au is None or ad is None:
        return None
    if abs(float(au[1] @ ad[1])) < math.cos(math.radians(3)) or np.linalg.norm(au[0] - ad[0]) > 0.05:
        return None
    point, a = (au[0] + ad[0]) / 2, au[1]
    oriented = False
    if t_up is not None and len(t_up) == len(origin_up) and np.isfinite(t_up).all():
        first, last = origin_up[np.argmin(t_up)] - point, origin_up[np.argmax(t_up)] - point
        turn = float(np.cross(first, last) @ a)
        if turn != 0:
            a, oriented = (a if turn > 0 else -a), True
    return point, a, oriented


def _lever(mean: np.ndarray, normal: np.ndarray, axis) -> np.ndarray:
    """How far a turn about the tilt axis moves each surface across itself, per radian (m, signed)."""
    point, a = axis[0], axis[1]
    return np.einsum("ij,ij->i", normal, np.cross(a, mean - point))


# ------------------------------------------------------------------------------------ the check
def _empty(noise_scale: float) -> dict:
    return {"verdict": "not checked", "message": "", "updown": None, "updown_reason": None,
            "floor": None, "floor_reason": None,
            "sweeps": {"up": {"sweeps": 0, "points": 0, "speed_deg_s": None},
                       "down": {"sweeps": 0, "points": 0, "speed_deg_s": None}, "outside": 0, "from": None},
            "noise_scale": noise_scale, "seconds": 0.0}


def check(points: dict, direction: np.ndarray | None, noise_scale: float = 1.0, sweeps: dict | None = None,
          cell: float = CELL_M, seed: int = 0) -> dict:
    """The check on a run's points (points.npz's arrays: xyz, origin, optionally t) with each
    point's sweep direction (UP, DOWN, 0 outside a sweep; None: unknown) and optionally what
    sweeps_from_log found.  Never raises."""
    t_start = time.monotonic()
    ok_scale = isinstance(noise_scale, (int, float)) and not isinstance(noise_scale, bool) \
        and math.isfinite(noise_scale) and noise_scale >= 0
    res = _empty(float(noise_scale) if ok_scale else 1.0)
    if sweeps:
        for name in ("up", "down"):
            res["sweeps"][name].update({k: v for k, v in sweeps.get(name, {}).items() if k != "points"})
        res["sweeps"]["from"] = sweeps.get("from")
    try:
        with np.errstate(all="ignore"):
            _measure(points, direction, res, cell, seed)
    except Exception as e:      # the run's files must be written whatever these points are
        res["updown"] = res["floor"] = None
        res["updown_reason"] = res["floor_reason"] = f"the check failed on these points ({type(e).__name__}: {e})"
    return _finish(res, t_start)


def _measure(points: dict, direction, res: dict, cell: float, seed: int) -> None:
    xyz = np.asarray(points.get("xyz", np.zeros((0, 3))), float)
    origin = np.asarray(points.get("origin", np.zeros((0, 3))), float)
    if xyz.ndim != 2 or xyz.shape[1:] != (3,) or origin.shape != xyz.shape:
        res["updown_reason"] = res["floor_reason"] = (
            f"points of shape {xyz.shape} and origins of shape {origin.shape}: not N×3 each")
        return
    t = points.get("t")
    t = np.asarray(t, float).reshape(-1) if t is not None and np.size(t) == len(xyz) else None
    if direction is None:
        direction = np.zeros(len(xyz), np.int8)
        res["updown_reason"] = "the sweeps are not known"
    direction = np.asarray(direction).reshape(-1)
    if len(direction) != len(xyz):
        res["updown_reason"] = f"{len(direction)} sweep directions for {len(xyz)} points"
        direction = np.zeros(len(xyz), np.int8)
    rng_m = np.linalg.norm(xyz - origin, axis=1)
    good = np.isfinite(xyz).all(axis=1) & np.isfinite(origin).all(axis=1) & np.isfinite(rng_m) & (rng_m > 1e-3)
    xyz, origin, direction, rng_m = xyz[good], origin[good], direction[good], rng_m[good]
    t = t[good] if t is not None else None
    sigma = res["noise_scale"] * sigma_of_range(rng_m)
    rng = np.random.default_rng(seed)
    sets = {}
    for name, d in (("up", UP), ("down", DOWN)):
        idx = np.flatnonzero(direction == d)
        res["sweeps"][name]["points"] = int(len(idx))
        if len(idx) > MAX_POINTS:
            idx = np.sort(rng.choice(idx, MAX_POINTS, replace=False))
        sets[name] = idx
    res["sweeps"]["outside"] = int(len(xyz) - len(sets["up"]) - len(sets["down"]))
    if res["updown_reason"] is None:
        res["updown"], res["updown_reason"] = _updown(xyz, origin, sigma, t, sets, cell, res)
    # the floor from the sweeps' points (all points when no sweep is known)
    idx = np.concatenate([sets["up"], sets["down"]])
    if not len(idx):
        idx = np.arange(len(xyz))
    if len(idx) > MAX_POINTS:
        idx = np.sort(rng.choice(idx, MAX_POINTS, replace=False))
    res["floor"], res["floor_reason"] = _floor(xyz[idx], origin[idx], sigma[idx], cell)


def _updown(xyz, origin, sigma, t, sets, cell, res):
    up, down = sets["up"], sets["down"]
    if not len(up) and not len(down):
        return None, "no points of a sweep in this run"
    if not len(up) or not len(down):
        have = "up" if len(up) else "down"
        return None, (f"only {have} sweeps in this run: the check needs an up and a down sweep "
                      "(the rig's timing shows as their disagreement)")
    if min(len(up), len(down)) < MIN_SWEEP_POINTS:
        return None, f"too few points to compare ({len(up)} up, {len(down)} down; at least {MIN_SWEEP_POINTS} each)"
    axis = _common_tilt_axis(origin[up], t[up] if t is not None else None, origin[down])
    if axis is None:
        return None, ("the sweeps' tilt axis is not known from their origins (several pans, the two "
                      "directions at different pans, or too short a tilt range)")
    parts = []
    for sign, (a, b) in ((1.0, (up, down)), (-1.0, (down, up))):
        planes = _Cells(xyz[a], cell)
        lever = _lever(planes.mean, planes.normal, axis)
        ok = planes.planar(xyz[a], origin[a], sigma[a], cell) & (np.abs(lever) >= MIN_LEVER_M)
        r, across, idx = _against(planes, ok, xyz[b], origin[b], sigma[b], cell)
        # per cell: the mean distance of the down sweep's surface from the up sweep's
        c = np.bincount(idx, minlength=len(ok))
        m = np.flatnonzero(c > 0)
        parts.append((sign * np.bincount(idx, r, minlength=len(ok))[m] / c[m],
                      np.bincount(idx, across ** 2, minlength=len(ok))[m] / c[m], c[m], lever[m], r))
    offs, sig2, cnt, lever = (np.concatenate([p[k] for p in parts]) for k in range(4))
    r = np.concatenate([p[4] for p in parts])
    if len(r) < MIN_COMPARED:
        return None, (f"the two sweeps share too few well-determined planar cells that the tilt moves "
                      f"across (the floor ahead, the ceiling): {len(r)} points compared, at least {MIN_COMPARED}")
    # cells weighted by their points over their variance: the comparison with 2σ is the comparison
    # of each cell's offset with 2σ at its own surface's range, averaged over the cells
    w = cnt / np.maximum(sig2, 1e-12) if res["noise_scale"] > 0 else cnt.astype(float)
    dis = float(np.sqrt(np.average(offs ** 2, weights=w)))
    sig = float(np.sqrt(np.average(sig2, weights=w)))
    threshold = max(2.0 * sig, THRESHOLD_FLOOR_M)
    # the tilt difference that best explains the offsets (offset = Δ·lever)
    turn = float(np.sum(w * offs * lever) / np.sum(w * lever ** 2))
    out = {"disagreement_mm": round(dis * 1e3, 2), "threshold_mm": round(threshold * 1e3, 2),
           "sigma_mm": round(sig * 1e3, 2), "ratio": round(dis / threshold, 3), "exceeds": bool(dis > threshold),
           "threshold_rule": f"max(2σ, {THRESHOLD_FLOOR_M * 1e3:g} mm); σ = σ(range)·|n·beam| × noise scale "
                             f"{res['noise_scale']:g} at the compared points",
           "point_rms_mm": round(float(np.sqrt(np.mean(r ** 2))) * 1e3, 2),
           "down_vs_up_tilt_deg": round(math.degrees(turn), 4) if axis[2] else None,
           "as_clock_offset_ms": None,
           "points_compared": int(len(r)), "cells": int(len(offs)), "cell_m": cell}
    # a clock offset δ turns the down sweep against the up one by (v_up + v_down)·δ
    v_up, v_down = res["sweeps"]["up"].get("speed_deg_s"), res["sweeps"]["down"].get("speed_deg_s")
    if axis[2] and v_up and v_down:
        out["as_clock_offset_ms"] = round(math.degrees(turn) / (v_up + v_down) * 1e3, 2)
    return out, None


def _floor(xyz, origin, sigma, cell):
    """The floor: the most populated height (2 cm bins) of the level, well-determined cells below
    the sensor, then a plane fitted to the points of level cells near it, four rounds (each keeping
    the points within 4σ + 2 cm of the last plane).  Its RMS, the noise expected, its tilt."""
    if len(xyz) < MIN_SWEEP_POINTS:
        return None, f"too few points ({len(xyz)}) to find a floor"
    cells = _Cells(xyz, cell)
    level = (cells.planar(xyz, origin, sigma, cell) & (np.abs(cells.normal[:, 2]) > FLOOR_COS)
             & (cells.mean[:, 2] < np.median(origin[:, 2]) - FLOOR_BELOW_SENSOR_M))
    if level.sum() < 10:
        return None, "no level, flat surface below the sensor (no floor seen)"
    bins = np.floor(cells.mean[level, 2] / 0.02).astype(np.int64)
    values, inv = np.unique(bins, return_inverse=True)
    score = np.bincount(inv, cells.count[level]).astype(float)
    # a floor's points spread over neighbouring bins: score each bin with its two neighbours
    near = np.searchsorted(values, values - 1), np.searchsorted(values, values + 1)
    band = score.copy()
    for j in near:
        j = np.clip(j, 0, len(values) - 1)
        band += np.where(np.abs(values[j] - values) == 1, score[j], 0.0)
    height = (values[int(np.argmax(band))] + 0.5) * 0.02
    in_level = level[cells.of_point]
    sel = in_level & (np.abs(xyz[:, 2] - height) < 0.06)
    beam = _unit_beams(xyz, origin)
    for _ in range(4):
        if sel.sum() < 50:
            return None, "no level, flat surface below the sensor (no floor seen)"
        c = xyz[sel].mean(axis=0)
        n = np.linalg.svd(xyz[sel] - c, full_matrices=False)[2][-1]
        r = (xyz - c) @ n
        across = sigma * np.abs(beam @ n)
        sel = in_level & (np.abs(r) <= OUTLIER_SIGMAS * across + 0.02)
    if sel.sum() < 50:
        return None, "no level, flat surface below the sensor (no floor seen)"
    tilt = math.degrees(math.acos(min(1.0, abs(float(n[2])))))
    return {"rms_mm": round(float(np.sqrt(np.mean(r[sel] ** 2))) * 1e3, 2),
            "noise_rms_mm": round(float(np.sqrt(np.mean(across[sel] ** 2))) * 1e3, 2),
            "tilt_deg": round(tilt, 3), "leans": bool(tilt > FLOOR_TILT_WARN_DEG),
            "height_m": round(float(c[2]), 4), "points": int(sel.sum())}, None


def _finish(res: dict, t_start: float) -> dict:
    ud, fl = res["updown"], res["floor"]
    problems = []
    if ud is not None and ud["exceeds"]:
        turn = ""
        if ud.get("down_vs_up_tilt_deg") is not None:
            turn = f"; the down sweep turned {ud['down_vs_up_tilt_deg']:+.2f}° against the up one"
            if ud.get("as_clock_offset_ms") is not None:
                turn += f", as a clock offset of {ud['as_clock_offset_ms']:+.0f} ms would"
        problems.append(f"the up and the down sweep disagree by {ud['disagreement_mm']:.1f} mm RMS, beyond "
                        f"{ud['threshold_mm']:.1f} mm (2σ of the range noise there): surfaces doubled between "
                        f"the sweeps{turn}")
    if fl is not None and fl["leans"]:
        problems.append(f"the floor leans {fl['tilt_deg']:.1f}° (more than {FLOOR_TILT_WARN_DEG:g}°: the laser's "
                        "roll or the tilt encoder's zero, unless the robot stands tilted)")
    if problems:
        res["verdict"] = "warning"
        res["message"] = ("rig check: " + "; and ".join(problems) + ". The laser is mounted or timed otherwise "
                          "than sync assumes: run `tiltmap calibrate` and give its calibration.json to "
                          "`tiltmap run --calibration` (docs/calibration.md)")
    elif ud is not None:
        res["verdict"] = "ok"
        res["message"] = (f"rig check: the up and the down sweep agree within {ud['disagreement_mm']:.1f} mm RMS "
                          f"(threshold {ud['threshold_mm']:.1f} mm)"
                          + (f"; the floor is level within {fl['tilt_deg']:.2f}°" if fl is not None else ""))
    else:
        res["verdict"] = "not checked"
        res["message"] = (f"rig check: up/down disagreement not measured ({res['updown_reason']})"
                          + (f"; the floor is level within {fl['tilt_deg']:.2f}°" if fl is not None else
                             f"; floor not measured ({res['floor_reason']})"))
    res["seconds"] = round(time.monotonic() - t_start, 3)
    return res


def check_run(out_dir: str | Path, noise_scale: float = 1.0) -> dict:
    """The check on a run's directory: DIR/points.npz, the sweeps from DIR/bus.lcmlog.  Never raises."""
    t_start = time.monotonic()
    out_dir = Path(out_dir)
    try:
        with np.load(out_dir / "points.npz", allow_pickle=False) as z:
            points = {k: np.asarray(z[k]) for k in ("xyz", "origin", "scan", "t") if k in z.files}
    except Exception as e:      # a missing or broken file: a reason, not an exception
        res = _empty(noise_scale)
        res["updown_reason"] = res["floor_reason"] = f"no points to check ({out_dir / 'points.npz'}: {e})"
        return _finish(res, t_start)
    direction, sweeps = None, {"from": None}
    n = len(points.get("xyz", ()))
    try:
        if len(points.get("scan", ())) == n and len(points.get("t", ())) == n:
            direction, sweeps = sweeps_from_log(out_dir / "bus.lcmlog", points["scan"], points["t"].astype(float))
        else:
            sweeps["from"] = "points.npz has no scan and time per point"
    except Exception as e:      # no log, or one that does not read: the floor can still be checked
        sweeps["from"] = f"{out_dir / 'bus.lcmlog'}: the sweeps cannot be read ({type(e).__name__}: {e})"
    res = check(points, direction, noise_scale, sweeps)
    if direction is None or not (np.asarray(direction) != 0).any():
        res["updown_reason"] = f"no sweeps found ({sweeps['from']})"
    res = _finish(res, t_start)
    return res


def warning_line(result: dict | None, command: str = "run") -> str | None:
    """The one line `tiltmap run` prints when the check warns, else None."""
    if isinstance(result, dict) and result.get("verdict") == "warning":
        return f"tiltmap {command}: warning: {result.get('message', '')}"
    return None


def print_warning(result: dict | None, command: str = "run") -> None:
    """Prints the warning line (stderr, after what is already on stdout), if the check warns."""
    import sys
    line = warning_line(result, command)
    if line:
        sys.stdout.flush()
        print(line, file=sys.stderr, flush=True)
