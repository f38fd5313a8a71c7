"""Calibrating the rig from its own sweeps (docs/calibration.md).

An up sweep and a down sweep of any room, at different tilt speeds, are placed with a candidate
mount (the same model sync applies with `--calibration`), and the mount is the one that makes the
room's planes flat and the two sweeps agree: a least-squares problem over point-to-plane distances,
the planes being nuisance unknowns estimated together with the mount (Levenberg-Marquardt on the
joint problem), the floor held level (the only absolute reference a room gives).

The parameters it estimates (`PARAMS`) are the combinations a room can determine at all: the laser's
roll and yaw on the bracket, `effective_tilt_zero` (the encoder's zero minus the laser's pitch: both
turn about the tilt axis), the scan centre's offset in the convention "pitch 0, tilt zero =
effective" and the laser's clock offset.  Which of those this room determines is decided from the
problem's own information matrix (a parameter whose standard deviation is beyond `LIMITS`, or that
lies in a near-null direction of the information, is undetermined: left at its nominal value and
reported as such).  pan_zero (the whole map turned about the vertical) and the split of the tilt
turn between pitch and encoder zero are never determined.

Nothing here reads the scene's truth: the scene is only the simulator's world (`simulate`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .jsonfile import read_json
from .scene import (FIRST_STEP, LAST_STEP, MAX_RANGE_M, MIN_RANGE_M, SENSOR_BACK_M, SENSOR_UP_M, STEPS_PER_REV,
                    Mount, Scene, beam_angle, rotation_rpy, sigma_of_range)

# The estimated parameters, in their file units (degrees, mm, ms).  Internally SI (rad, m, s).
PARAMS = ("roll_deg", "yaw_deg", "effective_tilt_zero_deg", "dx_mm", "dy_mm", "dz_mm", "laser_time_offset_ms")
TO_SI = np.array([math.pi / 180, math.pi / 180, math.pi / 180, 1e-3, 1e-3, 1e-3, 1e-3])
# A weak prior on every parameter (file units): a few times the deviations a rig is built with.
# It keeps a direction the room does not fix from drifting while the others converge; whether the
# room fixes a parameter is judged from the data's information alone.
PRIOR = np.array([3.0, 3.0, 3.0, 30.0, 30.0, 30.0, 50.0])
# The floor's height: at z = 0 by the scene's (and sync's) convention, h0 being the tilt axis' height
# over it as measured; held there to this (m), since a floor's height is what ties the scan
# centre's offsets down (docs/calibration.md).  None: the floor's height is free.
FLOOR_HEIGHT_SIGMA = 0.005
# Readings meeting their plane at less than this |n·beam| (about 9°) are left out.
MIN_INCIDENCE = 0.15
# A floor is level within this (cos 3.6°): an uncalibrated floor leans by a few degrees at most, a
# ramp (6-8° in the rooms) is not a floor.
FLOOR_COS = 0.998
# A reading further than this many σ from its plane is left out (a piece of another surface).
OUTLIER_SIGMAS = 4.0
# Beyond these standard deviations (file units) a parameter counts as undetermined by this room.
LIMITS = np.array([0.1, 0.1, 0.1, 5.0, 5.0, 5.0, 2.0])
# A near-null direction of the information matrix (scaled to LIMITS): eigenvalue below this
# fraction of the largest.
NULL_RATIO = 1e-7
# What a calibration file may hold at most: anything beyond is a wrong file, not a rig.
ABSURD = {"laser_offset_mm": 50.0, "laser_rpy_deg": 5.0, "tilt_zero_deg": 5.0, "pan_zero_deg": 5.0,
          "effective_tilt_zero_deg": 5.0, "laser_time_offset_ms": 100.0}
# Never determined by a room (docs/calibration.md): named in every file's "undetermined".
ALWAYS_UNDETERMINED = ["laser_rpy_deg[1]", "tilt_zero_deg", "pan_zero_deg"]


class CalibrationError(ValueError):
    pass


# ------------------------------------------------------------------------------------ readings
@dataclass
class Sweep:
    """One sweep's valid readings, as the laser and the unit report them, in scan order."""
    name: str
    pan: np.ndarray        # (N,) reported pan + robot heading (rad)
    tilt: np.ndarray       # (N,) reported tilt at the reading's stamped instant (rad)
    rate: np.ndarray       # (N,) tilt speed there (rad/s), for the clock offset
    angle: np.ndarray      # (N,) beam angle L (rad)
    range_m: np.ndarray    # (N,)
    row: np.ndarray        # (N,) revolution index within the sweep
    col: np.ndarray        # (N,) step - FIRST_STEP
    robot_xy: tuple[float, float]
    h0: float

    @property
    def sigma(self) -> np.ndarray:
        return sigma_of_range(self.range_m)


def simulate(scene: Scene, tilt_lo: float = -45.0, tilt_hi: float = 15.0, up_inc: float = 0.5,
             down_inc: float = 1.0, pan_deg: float = 0.0, down_pan_deg: float | None = None,
             noise_scale: float = 1.0, seed: int = 0, clock_drift_ppm: float | None = None) -> list[Sweep]:
    """An up sweep (tilt_lo -> tilt_hi, up_inc a revolution) and a down sweep (back, down_inc a
    revolution) of the scene by devsim's direct mode (its stepper physics, mirror timing and noise;
    the scene's true mount applied to the beams).  The clock drift is drawn from the seed (±50 ppm)
    unless given."""
    from .devsim import direct

    rng = np.random.default_rng([seed, 24])
    if clock_drift_ppm is None:
        clock_drift_ppm = float(rng.uniform(-50, 50))
    steps = np.arange(FIRST_STEP, LAST_STEP + 1)
    sweeps = []
    plan = [("up", tilt_lo, tilt_hi, up_inc, pan_deg),
            ("down", tilt_hi, tilt_lo, down_inc, pan_deg if down_pan_deg is None else down_pan_deg)]
    for name, a, b, inc, pan in plan:
        rows = []
        for k, (ts, dt, p, tilt, r) in enumerate(direct.sweep_readings(
                scene, a, b, inc, pan, noise_scale, rng, continuous=True, clock_drift_ppm=clock_drift_ppm,
                period_jitter_ms=0.2, period_rng=rng)):
            rate = np.gradient(tilt, dt) if len(dt) > 1 else np.zeros_like(tilt)
            ok = np.isfinite(r) & (r >= MIN_RANGE_M) & (r <= MAX_RANGE_M)
            rows.append((np.full(ok.sum(), p + scene.robot[2]), tilt[ok], rate[ok], beam_angle(steps[ok]),
                         r[ok], np.full(ok.sum(), k), steps[ok] - FIRST_STEP))
        cols = [np.concatenate(c) for c in zip(*rows)]
        sweeps.append(Sweep(name, *cols[:5], cols[5].astype(int), cols[6].astype(int),
                            (scene.robot[0], scene.robot[1]), scene.h0))
    return sweeps


SWEEP_FIELDS = ("pan", "tilt", "rate", "angle", "range_m", "row", "col")


def save_readings(path: str | Path, sweeps: list[Sweep]) -> None:
    """The sweeps' readings as one .npz (what `tiltmap calibrate --log FILE.npz` reads back)."""
    arrays = {}
    for k, s in enumerate(sweeps):
        for f in SWEEP_FIELDS:
            arrays[f"{k}_{f}"] = getattr(s, f)
        arrays[f"{k}_meta"] = np.array([s.robot_xy[0], s.robot_xy[1], s.h0])
    arrays["names"] = np.array([s.name for s in sweeps])
    np.savez_compressed(path, **arrays)


def load_readings(path: str | Path) -> list[Sweep]:
    try:
        with np.load(path, allow_pickle=False) as z:
            out = []
            for k, name in enumerate(z["names"]):
                meta = z[f"{k}_meta"]
                cols = [np.asarray(z[f"{k}_{f}"]) for f in SWEEP_FIELDS]
                if len({len(c) for c in cols}) != 1 or not all(np.isfinite(c).all() for c in cols):
                    raise CalibrationError(f"readings {path}: sweep {k}'s arrays differ in length or are not finite")
                out.append(Sweep(str(name), *[c.astype(float) for c in cols[:5]], cols[5].astype(int),
                                 cols[6].astype(int), (float(meta[0]), float(meta[1])), float(meta[2])))
    except (OSError, KeyError, ValueError) as e:
        raise CalibrationError(f"readings {path}: not a readings file of tiltmap calibrate ({e})") from e
    return out


class LogReadings:
    """What a bus log holds for calibration: its LASER_SCANs, the tilt and pan moves of its
    PTU_MOTIONs (tiltmap.ptu_driver.profile, the drivers' model of a move, which sync evaluates
    too), the unit's first reported pan and the first ROBOT_POSE."""

    def __init__(self, path: str | Path):
        from tiltmap_lcm import laser_scan_t, pose2d_t, ptu_command_t, ptu_motion_t, ptu_state_t

        from .lcmlog import events
        from .ptu_driver.profile import AxisMove

        self.path = path
        self.scans, self.tilt_moves, self.pan_moves = [], [], []
        self.pan_rest, self.tilt_rest, self.pose = None, None, None
        try:
            for e in events(path, {"LASER_SCAN", "PTU_MOTION", "ROBOT_POSE", "PTU_STATE"}):
                if e.channel == "LASER_SCAN":
                    self.scans.append(laser_scan_t.decode(e.data))
                elif e.channel == "PTU_MOTION":
                    m = ptu_motion_t.decode(e.data)
                    try:
                        mv = AxisMove(m.t0_utime * 1e-6, m.from_rad, m.to_rad, m.speed_rad_s, m.base_speed_rad_s,
                                      m.accel_rad_s2, m.start_speed_rad_s)
                    except ValueError:
                        continue
                    (self.tilt_moves if m.axis == ptu_command_t.AXIS_TILT else self.pan_moves).append(mv)
                elif e.channel == "ROBOT_POSE" and self.pose is None:
                    q = pose2d_t.decode(e.data)
                    self.pose = (q.x, q.y, q.theta)
                elif e.channel == "PTU_STATE" and self.pan_rest is None:
                    st = ptu_state_t.decode(e.data)
                    self.pan_rest, self.tilt_rest = st.pan_rad, st.tilt_rad
        except (OSError, ValueError) as err:
            raise CalibrationError(f"log {path}: cannot read it as an lcm-logger file ({err})") from err

    def axis_at(self, moves, rest, t: np.ndarray) -> np.ndarray:
        """An axis' position at host times t (s): the move in force (the last one started)."""
        out = np.full(len(t), rest if rest is not None else 0.0)
        for mv in moves:   # in order: a later move replaces an earlier one from its t0 on
            m = t >= mv.t0
            if m.any():
                out[m] = mv.positions(t[m])
        return out

    def scan(self, sc, h0: float, robot, time_offset_s: float = 0.0, row: int = 0) -> Sweep:
        """One scan's valid readings, each timed as sync times it (docs/design.md §4.2), its axes
        looked up time_offset_s later."""
        period = float(sc.scan_period_s)
        c = max(int(sc.cluster), 1)
        step = sc.first_step + np.arange(sc.nranges) * c + (c - 1) / 2.0
        t = sc.scan_start_utime * 1e-6 + step * period / STEPS_PER_REV + time_offset_s
        r = np.asarray(sc.ranges_mm, float) * 1e-3
        ok = (r >= MIN_RANGE_M) & (r <= MAX_RANGE_M)
        t, step, r = t[ok], step[ok], r[ok]
        tilt = self.axis_at(self.tilt_moves, self.tilt_rest, t)
        rate = (self.axis_at(self.tilt_moves, self.tilt_rest, t + 1e-3)
                - self.axis_at(self.tilt_moves, self.tilt_rest, t - 1e-3)) / 2e-3
        pan = self.axis_at(self.pan_moves, self.pan_rest, t) + robot[2]
        return Sweep(f"scan {sc.seq}", pan, tilt, rate, beam_angle(step), r, np.full(len(r), row),
                     np.rint(step - FIRST_STEP).astype(int), (robot[0], robot[1]), h0)


def readings_from_log(path: str | Path, h0: float, robot: tuple[float, float, float] | None = None) -> list[Sweep]:
    """The up and the down sweep of a bus log (LASER_SCAN and PTU_MOTION, as `tiltmap run` records
    them): the two longest tilt moves up and down, each with the scans that lie wholly within it.
    The robot's pose: `robot`, else the log's first ROBOT_POSE, else the origin."""
    log = LogReadings(path)
    robot = robot or log.pose or (0.0, 0.0, 0.0)
    by_length = sorted(log.tilt_moves, key=lambda mv: -abs(mv.target - mv.p0))
    up = next((mv for mv in by_length if mv.target > mv.p0), None)
    down = next((mv for mv in by_length if mv.target < mv.p0), None)
    if up is None or down is None:
        raise CalibrationError(f"log {path}: calibration needs an up and a down tilt sweep (PTU_MOTION), "
                               f"found {len(log.tilt_moves)} tilt moves")
    sweeps = []
    for name, mv in (("up", up), ("down", down)):
        rows = [log.scan(sc, h0, robot, row=k) for k, sc in enumerate(
            sc for sc in log.scans if sc.scan_period_s > 0 and sc.nranges > 0
            and mv.t0 <= sc.scan_start_utime * 1e-6 and sc.scan_start_utime * 1e-6 + sc.scan_period_s <= mv.end_time)]
        if len(rows) < 10:
            raise CalibrationError(f"log {path}: the {name} sweep has only {len(rows)} scans")
        cols = [np.concatenate([getattr(r, f) for r in rows]) for f in SWEEP_FIELDS]
        keep = (cols[6] >= 0) & (cols[6] <= LAST_STEP - FIRST_STEP)
        sweeps.append(Sweep(name, *[c[keep] for c in cols[:5]], cols[5][keep].astype(int),
                            cols[6][keep].astype(int), (robot[0], robot[1]), h0))
    return sweeps


# ------------------------------------------------------------------------- the model sync applies
def place(sweep: Sweep, theta: np.ndarray, idx: np.ndarray | slice = slice(None),
          origins: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """World points of the readings `idx` with the parameters theta (SI, PARAMS' order), and their
    beams' origins (the scan centre) with `origins`: the tilt evaluated laser_time_offset later and
    turned by effective_tilt_zero, the scan centre offset in the tilted head, the beam turned by
    Rz(yaw)·Rx(roll) about the scan centre.  The equations of sync's calibrated chain
    (services/sync/calibration.h)."""
    roll, yaw, tz, dx, dy, dz, dt = theta
    V = sweep.tilt[idx] + sweep.rate[idx] * dt + tz
    P = sweep.pan[idx]
    L, r = sweep.angle[idx], sweep.range_m[idx]
    R = rotation_rpy(roll, 0.0, yaw)
    beam = np.stack([np.cos(L), np.sin(L), np.zeros_like(L)], axis=-1) @ R.T
    cV, sV, cP, sP = np.cos(V), np.sin(V), np.cos(P), np.sin(P)

    def world(hx, hy, hz):
        x = cV * hx - sV * hz
        return np.stack([sweep.robot_xy[0] + cP * x - sP * hy, sweep.robot_xy[1] + sP * x + cP * hy,
                         sweep.h0 + sV * hx + cV * hz], axis=-1)
    ox, oy, oz = -SENSOR_BACK_M + dx, dy, SENSOR_UP_M + dz
    pts = world(ox + r * beam[:, 0], oy + r * beam[:, 1], oz + r * beam[:, 2])
    if not origins:
        return pts
    zero = np.zeros_like(r)
    return pts, world(zero + ox, zero + oy, zero + oz)


def effective_truth(mount: Mount) -> np.ndarray:
    """The values of PARAMS (SI) that a scene's true mount amounts to: the tilt turn split off the
    laser's pitch (Ry(e)·Ry(-tilt_zero)·R_laser without pitch), and the scan centre's offset as it
    then sits in the head placed by effective_tilt_zero."""
    r_true = _ry_up(mount.tilt_zero) @ rotation_rpy(*mount.laser_rpy)
    # e with no pitch left in Ry_up(-e)·r_true: its [2, 0] element, c·r[2,0] - s·r[0,0], vanishes
    e = math.atan2(r_true[2, 0], r_true[0, 0])
    m = _ry_up(-e) @ r_true
    roll = math.atan2(m[2, 1], m[2, 2])
    yaw = math.atan2(m[1, 0], m[0, 0])
    nominal = np.array([-SENSOR_BACK_M, 0.0, SENSOR_UP_M])
    off = _ry_up(-e) @ _ry_up(mount.tilt_zero) @ (nominal + np.array(mount.laser_offset)) - nominal
    return np.array([roll, yaw, e, *off, mount.laser_time_offset])


def _ry_up(t: float) -> np.ndarray:
    """The head tilted up by t (a turn of -t about +y)."""
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])


# ------------------------------------------------------------------------------------- planes
def _local_normals(sweep: Sweep, pts: np.ndarray, with_spread: bool = False):
    """A normal per reading from its neighbours in the sweep's range image (rows = revolutions,
    columns = steps): the least-variance axis of the 5 × 5 readings up to 6 revolutions and 8 steps
    around it.  NaN where fewer than 12 neighbours exist, or where they do not spread as a patch well
    beyond the range noise, or not on a plane (an edge, a corner, a thin thing): such readings are
    kept out of every plane.  (Beams near L = ±90° run along the tilt axis: the readings of
    successive revolutions nearly coincide, and their spread across the scan plane is only noise.)
    With `with_spread` also the patch's thickness over its width (about the normal's uncertainty,
    rad)."""
    nrow, ncol = sweep.row.max() + 1, LAST_STEP - FIRST_STEP + 1
    img = np.full((nrow + 12, ncol + 16, 3), np.nan)
    img[sweep.row + 6, sweep.col + 8] = pts
    nb = np.stack([img[sweep.row + 6 + dr, sweep.col + 8 + dc]
                   for dr in (-6, -3, 0, 3, 6) for dc in (-8, -4, 0, 4, 8)], axis=1)      # (N, 25, 3)
    ok = np.isfinite(nb[..., 0])
    cnt = ok.sum(axis=1)
    nb0 = np.where(ok[..., None], nb, 0.0)
    mean = nb0.sum(axis=1) / np.maximum(cnt, 1)[:, None]
    d = np.where(ok[..., None], nb - mean[:, None, :], 0.0)
    cov = np.einsum("nki,nkj->nij", d, d) / np.maximum(cnt, 1)[:, None, None]
    w, v = np.linalg.eigh(cov)
    n = v[:, :, 0]
    var = sweep.sigma ** 2
    # the scan plane's own normal: a patch whose "normal" is that one is a patch of readings of
    # nearly one revolution (the first or last ones of a sweep, a surface seen edge on), not a surface
    scan_normal = np.stack([-np.sin(sweep.tilt) * np.cos(sweep.pan), -np.sin(sweep.tilt) * np.sin(sweep.pan),
                            np.cos(sweep.tilt)], axis=-1)
    flat = ((cnt >= 12) & (w[:, 1] > 4 * var) & (w[:, 0] < 0.05 * w[:, 1]) & (w[:, 0] < 2 * var)
            & (np.abs(np.einsum("ij,ij->i", n, scan_normal)) < math.cos(math.radians(15))))
    n[~flat] = np.nan
    if with_spread:
        return n, np.sqrt(np.maximum(w[:, 0], 0) / np.maximum(w[:, 1], 1e-30))
    return n


def segments(sweep: Sweep, pts: np.ndarray, min_size: int = 150) -> np.ndarray:
    """Planar segments of one sweep's range image: readings joined to their neighbours (next step,
    next revolution) when both are flat, their normals agree within what their patches' noise
    allows (2° to 6° each) and the neighbour lies within 3σ (across the plane) of the reading's
    tangent plane.  A label per reading (-1: in no segment of at least
    `min_size` readings and 5 revolutions).  Made once, from the uncalibrated readings: a mount's
    error bends the map over metres, not a neighbourhood's shape."""
    n = len(pts)
    normals, spread = _local_normals(sweep, pts, with_spread=True)
    flat = np.isfinite(normals[:, 0])
    beam = (pts - place(sweep, np.zeros(len(PARAMS)), origins=True)[1]) / sweep.range_m[:, None]
    # the reading's σ across its own tangent plane, and how far its normal may be off
    across = sweep.sigma * np.maximum(np.abs(np.einsum("ij,ij->i", normals, beam)), 0.1)
    slack = np.clip(3 * spread, math.radians(2), math.radians(6))
    nrow, ncol = sweep.row.max() + 1, LAST_STEP - FIRST_STEP + 1
    img = np.full((nrow + 1, ncol + 1), -1)
    img[sweep.row, sweep.col] = np.arange(n)
    ea, eb = [], []
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = img[sweep.row, sweep.col]
        b = img[sweep.row + dr, (sweep.col + dc) % (ncol + 1)]
        ok = (b >= 0) & flat & flat[np.maximum(b, 0)]
        a, b = a[ok], b[ok]
        agree = np.abs(np.einsum("ij,ij->i", normals[a], normals[b])) > np.cos(slack[a] + slack[b])
        near = np.abs(np.einsum("ij,ij->i", normals[a], pts[b] - pts[a])) < 3 * (across[a] + across[b]) + 0.002
        keep = agree & near
        ea.append(a[keep])
        eb.append(b[keep])
    ea, eb = np.concatenate(ea), np.concatenate(eb)
    lab = np.arange(n)
    while True:   # connected components: hook roots to the smaller label, then jump to the root
        la, lb = lab[ea], lab[eb]
        m = np.minimum(la, lb)
        new = lab.copy()
        np.minimum.at(new, la, m)
        np.minimum.at(new, lb, m)
        for _ in range(8):
            new = new[new]
        if np.array_equal(new, lab):
            break
        lab = new
    lab[~flat] = -1
    out = np.full(n, -1)
    k = 0
    rng = np.random.default_rng(0)
    for label in (u for u, c in zip(*np.unique(lab[lab >= 0], return_counts=True)) if c >= min_size):
        m = _main_plane(pts, across, np.flatnonzero(lab == label), rng)
        if len(m) >= min_size and len(np.unique(sweep.row[m])) >= 5:
            out[m] = k
            k += 1
    return out


def _main_plane(pts: np.ndarray, sigma: np.ndarray, m: np.ndarray, rng: np.random.Generator,
                tol: float = 0.03, tries: int = 150) -> np.ndarray:
    """The readings of a segment on its largest plane (RANSAC, within tol + 2σ, σ across the plane).  Neighbour by
    neighbour a floor can run onto a ramp through a gentle kink; the ramp is then off the floor's
    plane by more than a mount's error bends it (a few centimetres)."""
    p = pts[m]
    best = None
    for _ in range(tries):
        a, b, c = p[rng.choice(len(p), 3, replace=False)]
        nrm = np.cross(b - a, c - a)
        if np.linalg.norm(nrm) < 1e-9:
            continue
        nrm /= np.linalg.norm(nrm)
        inl = np.abs((p - a) @ nrm) < tol + 2 * sigma[m]
        if best is None or inl.sum() > best.sum():
            best = inl
    return m if best is None else m[best]


def _fit_plane(p: np.ndarray) -> tuple[np.ndarray, float]:
    c = p.mean(axis=0)
    n = np.linalg.svd(p - c, full_matrices=False)[2][-1]
    return n, float(n @ c)


@dataclass
class Result:
    theta: np.ndarray                 # SI, PARAMS' order; undetermined ones at 0
    sigma: np.ndarray                 # SI; NaN for undetermined
    determined: np.ndarray            # bool per parameter
    rms_before: float                 # m, point-to-plane over the planes' readings
    rms_after: float
    disagreement_before: float        # m, RMS of the down sweep's readings to the up sweep's planes
    disagreement_after: float
    offset_before: float              # m, RMS over the planes of the down sweep's mean offset from the up one's
    offset_after: float
    planes: int
    points: int
    floor: bool                       # a floor was found and held level
    info_eigen: list = field(default_factory=list)   # eigenvalues of the scaled information (theta)
    notes: list = field(default_factory=list)


@dataclass
class _Assigned:
    """Readings of one sweep that belong to planes: their indices and each one's plane."""
    sweep: Sweep
    idx: np.ndarray
    plane: np.ndarray


class _Planes:
    """The room's planes: segments of both sweeps grouped when they are one surface."""

    def __init__(self, sweeps: list[Sweep], labels: list[np.ndarray]):
        self.sweeps = sweeps
        self.labels = labels                        # per sweep: segment per reading
        self.segs = [(k, j) for k, lab in enumerate(labels) for j in range(lab.max() + 1)]
        self.group = np.arange(len(self.segs))      # segment -> plane
        self.dropped: set[int] = set()              # segments left out (not planar after all)

    def fit_segments(self, theta):
        out = []
        for k, j in self.segs:
            m = self.labels[k] == j
            p = place(self.sweeps[k], theta, np.flatnonzero(m))
            n, d = _fit_plane(p)
            out.append((n, d, p.min(axis=0), p.max(axis=0), int(m.sum())))
        return out

    def merge(self, theta, angle_deg: float, offset_m: float, h0: float) -> None:
        """Segments become one plane when their normals agree within angle_deg, their offsets
        within offset_m and their extents touch (within 0.2 m); floor-like segments (level, within
        2 cm of the floor's height under the robot: a kerb is 5 cm) join the floor wherever they
        are.  Dropped segments stay out."""
        segs = self.fit_segments(theta)
        parent = list(range(len(segs)))

        def root(i):
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i
        floor_z = None
        xy = self.sweeps[0].robot_xy
        low = [s for s in segs if abs(s[0][2]) > FLOOR_COS and abs(_floor_height(s[0], s[1], xy)) < 0.15]
        if low:
            big = max(low, key=lambda s: s[4])
            floor_z = _floor_height(big[0], big[1], xy)
        cos_ok = math.cos(math.radians(angle_deg))
        for i, (ni, di, lo_i, hi_i, _) in enumerate(segs):
            for j in range(i + 1, len(segs)):
                nj, dj, lo_j, hi_j, _ = segs[j]
                c = float(ni @ nj)
                if abs(c) < cos_ok or abs(di - np.sign(c) * dj) > offset_m:
                    continue
                touch = np.all(lo_i - 0.2 <= hi_j) and np.all(lo_j - 0.2 <= hi_i)
                floorish = (floor_z is not None and abs(ni[2]) > FLOOR_COS and abs(nj[2]) > FLOOR_COS
                            and abs(_floor_height(ni, di, xy) - floor_z) < 0.02
                            and abs(_floor_height(nj, dj, xy) - floor_z) < 0.02)
                if touch or floorish:
                    parent[root(i)] = root(j)
        roots = [root(i) for i in range(len(segs))]
        _, self.group = np.unique(roots, return_inverse=True)

    def members(self, k: int) -> np.ndarray:
        """Plane per reading of sweep k (-1: none)."""
        lut = np.array([-1 if i in self.dropped else self.group[i] for i, (kk, j) in enumerate(self.segs) if kk == k]
                       + [-1])
        return lut[self.labels[k]]

    def drop(self, planes: set[int]) -> None:
        """Leaves out every segment of these planes from now on."""
        self.dropped |= {i for i, g in enumerate(self.group) if g in planes}

    @property
    def count(self) -> int:
        return int(self.group.max()) + 1 if len(self.group) else 0


def _fit_planes(assigned: list[_Assigned], theta, count: int) -> list[tuple[np.ndarray, float]]:
    pts = [[] for _ in range(count)]
    for a in assigned:
        p = place(a.sweep, theta, a.idx)
        for j in range(count):
            pts[j].append(p[a.plane == j])
    out = []
    for j in range(count):
        q = np.vstack(pts[j]) if pts[j] else np.zeros((0, 3))
        out.append(_fit_plane(q) if len(q) >= 3 else (np.array([0.0, 0.0, 1.0]), 0.0))
    return out


def _floor_height(n: np.ndarray, d: float, xy: tuple[float, float]) -> float:
    """The height of the plane n·p = d under the robot."""
    return (d - n[0] * xy[0] - n[1] * xy[1]) / n[2]


def _floor_index(planes, counts, xy: tuple[float, float]) -> int | None:
    """The floor: of the level planes within 0.15 m of z = 0 under the robot (where h0, the tilt
    axis' height over the floor, puts it), the one with the most readings."""
    cands = [k for k, (n, d) in enumerate(planes) if abs(n[2]) > FLOOR_COS and abs(_floor_height(n, d, xy)) < 0.15]
    return max(cands, key=lambda k: counts[k]) if cands else None


def _incidence(s: Sweep, theta, idx, normals) -> np.ndarray:
    """|n·beam| of each reading on its plane."""
    p, o = place(s, theta, idx, origins=True)
    return np.abs(np.einsum("ij,ij->i", (p - o) / s.range_m[idx, None], normals))


def _sigma_across(s: Sweep, theta, idx, normals) -> np.ndarray:
    """The range noise seen across a plane: σ(range)·|n·beam|.  It depends on theta and is
    evaluated with it: a weight held fixed (or clipped) would let the fit turn the beams towards
    grazing to shrink the noise's share of the residuals, a bias of errors in variables.  (Grazing
    readings, |n·beam| < MIN_INCIDENCE, are left out of the planes for that reason.)"""
    return s.sigma[idx] * np.maximum(_incidence(s, theta, idx, normals), 1e-3)


def _residuals(assigned: list[_Assigned], theta, planes, weighted: bool = True) -> np.ndarray:
    """(n·p − d) per assigned reading, divided by its σ across the plane with `weighted`."""
    out = []
    nn = np.array([pl[0] for pl in planes])
    dd = np.array([pl[1] for pl in planes])
    for a in assigned:
        p = place(a.sweep, theta, a.idx)
        n = nn[a.plane]
        r = np.einsum("ij,ij->i", p, n) - dd[a.plane]
        out.append(r / _sigma_across(a.sweep, theta, a.idx, n) if weighted else r)
    return np.concatenate(out) if out else np.zeros(0)


def _rms(assigned, theta, planes) -> float:
    r = _residuals(assigned, theta, planes, weighted=False)
    return float(np.sqrt(np.mean(r ** 2))) if len(r) else math.nan


def _tangents(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    t1 = np.cross(n, a)
    t1 /= np.linalg.norm(t1)
    return t1, np.cross(n, t1)


def _solve(assigned, theta0, planes, floor, free, iterations=25, floor_sigma=FLOOR_HEIGHT_SIGMA):
    """Levenberg-Marquardt on the mount (the `free` parameters, with the weak prior PRIOR) and
    every plane (its normal by two tangent turns, its offset; the floor's normal held at +z),
    residuals (n·p − d)/σ.  Returns theta, the planes, the data's information on the free
    parameters once the planes are eliminated (the Schur complement of the normal matrix, without
    the prior) and the residuals' variance factor χ²/dof."""
    theta = theta0.copy()
    planes = [(n.copy(), d) for n, d in planes]
    if floor is not None:
        planes[floor] = (np.array([0.0, 0.0, 1.0]) * np.sign(planes[floor][0][2]), planes[floor][1])
    cols = np.flatnonzero(free)
    nf = len(cols)
    h = TO_SI * 1e-3

    def jacobian(theta, planes):
        blocks = []
        for a in assigned:
            p, o = place(a.sweep, theta, a.idx, origins=True)
            beam = (p - o) / a.sweep.range_m[a.idx, None]
            n = np.array([pl[0] for pl in planes])[a.plane]
            w = 1.0 / _sigma_across(a.sweep, theta, a.idx, n)
            r0 = _residuals([a], theta, planes)
            J = np.zeros((len(a.idx), nf + 3 * len(planes)))
            for c, j in enumerate(cols):
                th = theta.copy()
                th[j] += h[j]
                J[:, c] = (_residuals([a], th, planes) - r0) / h[j]
            # a turn of the normal changes the distance and the weight (through n·beam): both
            # count, or the fit's fixed point is not the minimum and the planes come out biased
            nb = np.einsum("ij,ij->i", n, beam)
            for j, (nj, _) in enumerate(planes):
                m = a.plane == j
                if j != floor:
                    res = r0[m] / w[m]
                    for k, t in enumerate(_tangents(nj)):
                        J[m, nf + 3 * j + k] = w[m] * (p[m] @ t - res * (beam[m] @ t) / nb[m])
                J[m, nf + 3 * j + 2] = -w[m]
            blocks.append(J)
        return np.vstack(blocks)

    def update(theta, planes, delta):
        th = theta.copy()
        th[cols] += delta[:nf]
        new = []
        for j, (n, d) in enumerate(planes):
            u, v, dd = delta[nf + 3 * j: nf + 3 * j + 3]
            t1, t2 = _tangents(n)
            n2 = n + u * t1 + v * t2
            new.append((n2 / np.linalg.norm(n2), d + dd))
        return th, new

    prior_w = 1.0 / (PRIOR * TO_SI)[cols]
    # the prior's rows, and the floor's height (z of the floor plane = sign(n_z)·d) as one more
    prior_J = np.hstack([np.diag(prior_w), np.zeros((nf, 3 * len(planes)))])
    use_floor = floor is not None and floor_sigma is not None
    if use_floor:
        row = np.zeros((1, nf + 3 * len(planes)))
        row[0, nf + 3 * floor + 2] = np.sign(planes[floor][0][2]) / floor_sigma
        prior_J = np.vstack([prior_J, row])

    def residuals(theta, planes):
        extra = [theta[cols] * prior_w]
        if use_floor:
            extra.append([np.sign(planes[floor][0][2]) * planes[floor][1] / floor_sigma])
        return np.concatenate([_residuals(assigned, theta, planes)] + extra)

    r = residuals(theta, planes)
    cost = float(r @ r)
    lam = 1e-3
    for _ in range(iterations):
        J = np.vstack([jacobian(theta, planes), prior_J])
        A, g = J.T @ J, J.T @ r
        keep = np.diag(A) > 0          # a plane no reading supports, the floor's turns: fixed
        done = True
        for _ in range(10):
            delta = np.zeros(len(g))
            Ak = A[np.ix_(keep, keep)]
            delta[keep] = np.linalg.solve(Ak + lam * np.diag(np.diag(Ak)), -g[keep])
            th, pl = update(theta, planes, delta)
            r1 = residuals(th, pl)
            if float(r1 @ r1) < cost:
                small = np.max(np.abs(delta[:nf] / TO_SI[cols]), initial=0) < 1e-3
                theta, planes, r, cost = th, pl, r1, float(r1 @ r1)
                lam = max(lam / 5, 1e-9)
                done = small
                break
            lam *= 10
        if done:
            break
    J = jacobian(theta, planes)
    if use_floor:
        J = np.vstack([J, prior_J[nf:]])
    A = J.T @ J
    keep = np.diag(A) > 0
    keep[:nf] = True
    A = A[np.ix_(keep, keep)]
    att, atp, app = A[:nf, :nf], A[:nf, nf:], A[nf:, nf:]
    info = att - atp @ np.linalg.solve(app, atp.T)
    rd = _residuals(assigned, theta, planes)
    chi2 = float(rd @ rd) / max(len(rd) - A.shape[0], 1)
    return theta, planes, info, chi2


def estimate(sweeps: list[Sweep], seed: int = 0, max_points: int = 80000, log=None) -> Result:
    """The mount from an up and a down sweep (docs/calibration.md).  `log(str)` hears each round."""
    log = log or (lambda _msg: None)
    if len(sweeps) != 2 or min(len(s.range_m) for s in sweeps) < 1000:
        raise CalibrationError("calibration needs two sweeps of at least 1000 valid readings each")
    rng = np.random.default_rng(seed)
    theta = np.zeros(len(PARAMS))
    free = np.ones(len(PARAMS), bool)
    notes = []
    h0 = sweeps[0].h0
    planes_of = _Planes(sweeps, [segments(s, place(s, theta)) for s in sweeps])
    planes_of.merge(theta, 3.0, 0.06, h0)

    def assign(planes_of, theta, planes=None, limit=None):
        """A subsample of every plane's readings (at most max_points in all), without the grazing
        ones (at `planes`, else at planes fitted to each sweep) and, with `limit`, without the
        readings further than limit σ from their plane."""
        out = []
        for k, s in enumerate(sweeps):
            mem = planes_of.members(k)
            idx = np.flatnonzero(mem >= 0)
            if len(idx) > max_points // 2:
                idx = np.sort(rng.choice(idx, max_points // 2, replace=False))
            a = _Assigned(s, idx, mem[idx])
            if planes is None:
                planes = _fit_planes([a], theta, planes_of.count)
            normals = np.array([pl[0] for pl in planes])[a.plane]
            keep = _incidence(s, theta, idx, normals) >= MIN_INCIDENCE
            if limit is not None:
                keep &= np.abs(_residuals([a], theta, planes)) < limit
            out.append(_Assigned(s, idx[keep], a.plane[keep]))
        return out

    def counts(assigned, n):
        return np.bincount(np.concatenate([a.plane for a in assigned]), minlength=n)

    def drop_unflat(assigned, theta, planes, limit):
        """A plane whose readings scatter beyond `limit` σ is several surfaces (a floor run onto
        a ramp): out, before the planes are grouped again."""
        r = _residuals(assigned, theta, planes)
        k = np.concatenate([a.plane for a in assigned])
        bad = {j for j in range(planes_of.count) if (k == j).any() and np.sqrt(np.mean(r[k == j] ** 2)) > limit}
        if bad:
            log(f"   planes left out (not flat within {limit} σ): {sorted(bad)}")
            planes_of.drop(bad)

    assigned = assign(planes_of, theta)
    planes = _fit_planes(assigned, theta, planes_of.count)
    if len({g for i, g in enumerate(planes_of.group) if i not in planes_of.dropped}) < 3:
        raise CalibrationError(f"the room shows only {planes_of.count} planes: calibration needs at least 3")
    floor = _floor_index(planes, counts(assigned, planes_of.count), sweeps[0].robot_xy)
    for rnd in range(3):
        theta, planes, info, chi2 = _solve(assigned, theta, planes, floor, free)
        log(f"round {rnd}: {planes_of.count} planes, {sum(len(a.idx) for a in assigned)} readings, "
            f"chi2 {chi2:.2f}, theta {np.round(theta / TO_SI, 3)}")
        drop_unflat(assigned, theta, planes, 1.6)
        planes_of.merge(theta, 2.0, 0.04, h0)
        assigned = assign(planes_of, theta)
        planes = _fit_planes(assigned, theta, planes_of.count)
        assigned = assign(planes_of, theta, planes, OUTLIER_SIGMAS)      # readings of another surface out
        floor = _floor_index(planes, counts(assigned, planes_of.count), sweeps[0].robot_xy)
    if floor is None:
        notes.append("no floor found: effective_tilt_zero_deg has no level reference")
    theta, planes, info, chi2 = _solve(assigned, theta, planes, floor, free)
    # what this room determines, from the data's information scaled to each parameter's limit
    scale = TO_SI * LIMITS
    w, v = np.linalg.eigh(info * np.outer(scale, scale) / max(chi2, 1e-12))
    null = np.zeros(len(PARAMS), bool)
    for k in np.flatnonzero(w < NULL_RATIO * max(w.max(), 1e-300)):
        null |= np.abs(v[:, k]) > 0.3
    sd = np.sqrt(np.maximum(np.diag(np.linalg.pinv(info)) * chi2, 0))
    determined = ~null & (sd <= LIMITS * TO_SI)
    log(f"chi2 {chi2:.2f}, sd {np.round(sd / TO_SI, 4)}, determined {determined.astype(int)}")
    # The undetermined ones stay nominal.  When they are all in the information's null space (no
    # reading depends on them) the others are estimated again without them, which changes nothing
    # but the bookkeeping.  When one is only weakly fixed (its sigma beyond its limit) the others
    # keep their values from the fit with it free: re-fitting with it held at a wrong nominal
    # value would make the parameters tied to it stand in for it (the corridor: the scan
    # centre's forward offset for the tilt zero).
    weak = ~determined & ~null
    if determined.any() and not determined.all() and not weak.any():
        theta = np.where(determined, theta, 0.0)
        theta, planes, info, chi2 = _solve(assigned, theta, planes, floor, determined)
        sd = np.full(len(PARAMS), np.nan)
        sd[determined] = np.sqrt(np.maximum(np.diag(np.linalg.pinv(info)) * chi2, 0))
    else:
        sd = np.where(determined, sd, np.nan)
    if weak.any():
        notes.append("weakly determined, left nominal: " + ", ".join(PARAMS[i] for i in np.flatnonzero(weak)))
    theta = np.where(determined, theta, 0.0)
    # A fit that ends beyond what a mounting error can be, or leaves the planes less flat than it
    # found them, has locked onto something that is not this rig (a wrong floor, planes merged
    # wrongly): it is refused, not written.
    limits = np.array([ABSURD["laser_rpy_deg"]] * 2 + [ABSURD["effective_tilt_zero_deg"]]
                      + [ABSURD["laser_offset_mm"]] * 3 + [ABSURD["laser_time_offset_ms"]])
    zero = np.zeros(len(PARAMS))
    rms_nominal = _rms(assigned, zero, _fit_planes(assigned, zero, planes_of.count))
    rms_after = _rms(assigned, theta, _fit_planes(assigned, theta, planes_of.count))
    if (np.abs(theta / TO_SI) > limits).any() or rms_after > 1.05 * rms_nominal:
        raise CalibrationError(
            f"the fit did not settle on a plausible rig (parameters {np.round(theta / TO_SI, 3)} in "
            f"{', '.join(PARAMS)}; point-to-plane RMS {rms_nominal * 1e3:.1f} mm before, {rms_after * 1e3:.1f} mm "
            "after): this room's planes do not constrain the mount, or they were not found right")
    planes = _fit_planes(assigned, theta, planes_of.count) if not determined.any() else planes
    # the figures before and after on the same readings: the final planes' readings at nominal
    dis_before, off_before = _disagreement(assigned, zero, planes_of.count)
    dis_after, off_after = _disagreement(assigned, theta, planes_of.count)
    return Result(theta, sd, determined, rms_nominal, rms_after, dis_before, dis_after,
                  off_before, off_after, planes_of.count, sum(len(a.idx) for a in assigned), floor is not None,
                  [float(x) for x in w], notes)


def _disagreement(assigned: list[_Assigned], theta, count: int) -> tuple[float, float]:
    """How far the down sweep lies from the up sweep: each plane that both see fitted to the up
    sweep's readings alone; the RMS distance of the down sweep's readings to it (m), and the RMS
    over those planes of the down sweep's mean signed offset (m, the noise averaged out)."""
    up, down = assigned
    pu, pd = place(up.sweep, theta, up.idx), place(down.sweep, theta, down.idx)
    res, offs, wts = [], [], []
    for j in range(count):
        mu, md = up.plane == j, down.plane == j
        if mu.sum() < 50 or md.sum() < 50:
            continue
        n, d = _fit_plane(pu[mu])
        r = pd[md] @ n - d
        res.append(r)
        offs.append(float(np.mean(r)))
        wts.append(len(r))
    if not res:
        return math.nan, math.nan
    r = np.concatenate(res)
    return float(np.sqrt(np.mean(r ** 2))), float(np.sqrt(np.average(np.square(offs), weights=wts)))


# ------------------------------------------------------------------------- identifiability
PHYSICAL = ("roll_deg", "pitch_deg", "yaw_deg", "tilt_zero_deg", "pan_zero_deg", "dx_mm", "dy_mm", "dz_mm",
            "laser_time_offset_ms")


def identifiability(sweeps: list[Sweep], n: int = 3000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The numerical rank check of docs/calibration.md: the Jacobian of the readings' points with
    respect to the nine physical deviations (PHYSICAL, by the simulator's own geometry,
    tiltmap.scene.beam_origin_and_direction, in degrees, mm and ms), with the motions of the whole
    map that no room reveals projected out (a shift along x and y, a turn about the vertical: the
    planes' offsets are free and only the floor's height and level are known).  Returns the
    singular values (largest first) and the right singular vectors (rows)."""
    from .scene import beam_origin_and_direction

    rng = np.random.default_rng(seed)
    rows = []
    for s in sweeps:
        idx = rng.choice(len(s.range_m), min(n // len(sweeps), len(s.range_m)), replace=False)
        rows.append((s, idx))

    def points(q):
        roll, pitch, yaw, tz, pz, dx, dy, dz, dt = q
        mount = Mount((dx * 1e-3, dy * 1e-3, dz * 1e-3), tuple(math.radians(v) for v in (roll, pitch, yaw)))
        out = []
        for s, idx in rows:
            tilt = s.tilt[idx] + s.rate[idx] * dt * 1e-3 + math.radians(tz)
            steps = s.angle[idx] * STEPS_PER_REV / (2 * math.pi) + 384
            o, d = beam_origin_and_direction(s.pan[idx] + math.radians(pz), tilt, steps,
                                             (s.robot_xy[0], s.robot_xy[1], 0.0), s.h0, mount=mount)
            out.append(o + d * s.range_m[idx, None])
        return np.vstack(out).ravel()

    q0 = np.zeros(len(PHYSICAL))
    p0 = points(q0)
    J = np.column_stack([(points(q0 + 1e-4 * np.eye(len(PHYSICAL))[j]) - p0) / 1e-4 for j in range(len(PHYSICAL))])
    xyz = p0.reshape(-1, 3)
    rx, ry = sweeps[0].robot_xy
    G = np.zeros((len(p0), 3))
    G[0::3, 0] = 1.0
    G[1::3, 1] = 1.0
    G[0::3, 2] = -(xyz[:, 1] - ry)
    G[1::3, 2] = xyz[:, 0] - rx
    J = J - G @ np.linalg.lstsq(G, J, rcond=None)[0]
    _, sv, vt = np.linalg.svd(J / math.sqrt(len(xyz)), full_matrices=False)
    return sv, vt


# ----------------------------------------------------------------------------------- the file
def calibration_dict(res: Result, source: str) -> dict:
    """calibration.json (docs/calibration.md): each field under the scene's `mount` name."""
    v = res.theta / TO_SI
    s = res.sigma / TO_SI

    def val(i):
        return round(float(v[i]), 5)

    def sig(i):
        return None if not res.determined[i] else round(float(s[i]), 5)
    undetermined = list(ALWAYS_UNDETERMINED)
    names = {0: "laser_rpy_deg[0]", 1: "laser_rpy_deg[2]", 2: "effective_tilt_zero_deg", 3: "laser_offset_mm[0]",
             4: "laser_offset_mm[1]", 5: "laser_offset_mm[2]", 6: "laser_time_offset_ms"}
    undetermined += [names[i] for i in range(len(PARAMS)) if not res.determined[i]]
    return {
        "laser_rpy_deg": {"value": [val(0), 0.0, val(1)], "sigma": [sig(0), None, sig(1)]},
        "effective_tilt_zero_deg": {"value": val(2), "sigma": sig(2)},
        "tilt_zero_deg": {"value": 0.0, "sigma": None},
        "pan_zero_deg": {"value": 0.0, "sigma": None},
        "laser_offset_mm": {"value": [val(3), val(4), val(5)], "sigma": [sig(3), sig(4), sig(5)]},
        "laser_time_offset_ms": {"value": val(6), "sigma": sig(6)},
        "undetermined": undetermined,
        "figures": {"rms_point_to_plane_mm": {"before": round(res.rms_before * 1e3, 3),
                                              "after": round(res.rms_after * 1e3, 3)},
                    "up_down_disagreement_mm": {"before": round(res.disagreement_before * 1e3, 3),
                                                "after": round(res.disagreement_after * 1e3, 3)},
                    "up_down_mean_offset_mm": {"before": round(res.offset_before * 1e3, 3),
                                               "after": round(res.offset_after * 1e3, 3)},
                    "planes": res.planes, "points": res.points},
        "notes": res.notes,
        "source": source,
    }


def load_calibration(path: str | Path) -> dict:
    """Reads and checks a calibration file as sync does (services/sync/calibration.cc): the values
    in SI under the Mount's names.  Raises CalibrationError naming the file and the field."""
    path = Path(path)
    data = read_json(path, CalibrationError, "calibration")
    if not isinstance(data, dict):
        raise CalibrationError(f"calibration {path}: the top level must be an object")
    out = {}
    for key, n in (("laser_offset_mm", 3), ("laser_rpy_deg", 3), ("tilt_zero_deg", 1), ("pan_zero_deg", 1),
                   ("effective_tilt_zero_deg", 1), ("laser_time_offset_ms", 1)):
        if key not in data:
            continue
        entry = data[key]
        if not isinstance(entry, dict) or "value" not in entry:
            raise CalibrationError(f"calibration {path}: {key} must be an object with a 'value'")
        value = entry["value"] if n == 3 else [entry["value"]]
        if not isinstance(value, list) or len(value) != n or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in value):
            raise CalibrationError(f"calibration {path}: {key}.value must be "
                                   f"{'a list of 3 finite numbers' if n == 3 else 'a finite number'}")
        if max(abs(x) for x in value) > ABSURD[key]:
            raise CalibrationError(f"calibration {path}: {key} = {entry['value']} is beyond ±{ABSURD[key]:g}: "
                                   "not a mounting error but a wrong file or a wrong mount description")
        out[key] = value if n == 3 else value[0]
    return out


# --------------------------------------------------------------------------------- the picture
def section_picture(sweeps: list[Sweep], theta: np.ndarray, path: str | Path, width: int = 1000) -> None:
    """Two sections before (left) and after (right) calibration, the up sweep red, the down sweep
    blue: top, the vertical plane of the up sweep's heading (|sideways| < 0.1 m; a tilted or bent
    floor, a leaning wall); bottom, the horizontal slice at the tilt axis' height (|z − h0| < 0.05 m;
    walls seen from above, doubled where the sweeps disagree)."""
    from .png import add_legend, draw_text, write_png

    s0 = sweeps[0]
    c, sn = math.cos(float(s0.pan[0])), math.sin(float(s0.pan[0]))

    def cut(p, which):
        fwd = (p[:, 0] - s0.robot_xy[0]) * c + (p[:, 1] - s0.robot_xy[1]) * sn
        side = -(p[:, 0] - s0.robot_xy[0]) * sn + (p[:, 1] - s0.robot_xy[1]) * c
        if which == "vertical":
            m = np.abs(side) < 0.1
            return np.column_stack([fwd[m], p[m, 2]])
        m = np.abs(p[:, 2] - s0.h0) < 0.05
        return np.column_stack([fwd[m], side[m]])

    colours = [(200, 30, 30), (30, 60, 200)]
    half = width // 2
    rows = []
    for which in ("vertical", "horizontal"):
        panels = [(label, [cut(place(s, th), which) for s in sweeps])
                  for label, th in (("before", np.zeros(len(PARAMS))), ("after", theta))]
        allp = np.vstack([q for _, qs in panels for q in qs] + [np.zeros((1, 2))])
        lo, hi = allp.min(axis=0) - 0.1, allp.max(axis=0) + 0.1
        scale = (half - 20) / max(hi[0] - lo[0], 1e-3)
        height = int(min((hi[1] - lo[1]) * scale, 2.0 * half)) + 40
        img = np.full((height, width, 3), 255, np.uint8)
        for k, (label, qs) in enumerate(panels):
            x0 = k * half + 10
            for col, q in zip(colours, qs):
                u = (x0 + (q[:, 0] - lo[0]) * scale).astype(int)
                v = (height - 10 - (q[:, 1] - lo[1]) * scale).astype(int)
                ok = (u >= x0) & (u < x0 + half - 10) & (v >= 0) & (v < height)
                img[v[ok], u[ok]] = col
            draw_text(img, x0, 6, f"{label}: {which} section", scale=2)
        img[:, half - 1: half + 1] = 128
        img[-2:] = 128
        rows.append(img)
    write_png(path, add_legend(np.concatenate(rows, axis=0), [("up sweep", colours[0]), ("down sweep", colours[1])]))
