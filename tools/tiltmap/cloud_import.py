"""Recorded point clouds into the map: units, range gates, poses, levelling, and POINTS messages.

Several clouds from several poses fuse into one map: each is transformed into the world frame with
its own pose, and its sensor origin (from the file's VIEWPOINT, --origin, or the pose) goes with
every point so the map server carves the free space along each ray.  Levelling (`--level`) is
computed once from the fused cloud, after the poses, and applied to every cloud, so clouds that
were registered stay registered."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tiltmap_lcm import point_cloud_t

from .scene import rotation_rpy, sigma_of_range

UNITS = {"mm": 0.001, "cm": 0.01, "m": 1.0}
POINTS_PER_MESSAGE = 2000  # 2000 points with origins and variances fit one 64 kB datagram
MAX_EXTENT_M = 1000.0      # a cloud wider than this in metres was read in the wrong units


@dataclass
class CloudInWorld:
    name: str
    points: np.ndarray   # (N,3) world, m
    origin: np.ndarray   # (3,) world, m
    attrs: dict = field(default_factory=dict)   # per point, aligned with `points`


# ------------------------------------------------------------------------------------ poses
def pose_matrix(pose: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(x, y, z, roll, pitch, yaw) in m and degrees -> rotation, translation."""
    x, y, z, roll, pitch, yaw = pose
    return rotation_rpy(math.radians(roll), math.radians(pitch), math.radians(yaw)), np.array([x, y, z], dtype=float)


def quaternion_matrix(qx: float, qy: float, qz: float, qw: float) -> np.ndarray:
    """The rotation of a unit quaternion (x, y, z, w), as TUM trajectories give it."""
    q = np.array([qw, qx, qy, qz], dtype=float)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


class PoseFileError(ValueError):
    pass


@dataclass
class PoseLine:
    name: str | None      # the cloud it is for (named lines), None for TUM lines (taken in order)
    rotation: np.ndarray
    translation: np.ndarray   # m
    line: int


def read_poses(path: str | Path) -> list[PoseLine]:
    """A trajectory file for many clouds (metres, world frame), one pose per line, either
        NAME x y z roll pitch yaw        (degrees, R = Rz(yaw)·Ry(pitch)·Rx(roll)), or
        t x y z qx qy qz qw              (TUM: 8 numbers, a unit quaternion),
    not mixed; blank lines and `#` comments are skipped."""
    path = Path(path)
    try:
        text = path.read_text(errors="replace")
    except OSError as e:
        raise PoseFileError(f"{path}: cannot read: {e.strerror or e}") from e
    out: list[PoseLine] = []
    style = None
    for k, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").split()
        if len(parts) == 7:
            kind, name, nums = "named", parts[0], parts[1:]
        elif len(parts) == 8:
            kind, name, nums = "tum", None, parts
        else:
            raise PoseFileError(f"{path}:{k}: expected `NAME x y z roll pitch yaw` (7 fields) or a TUM line "
                                f"`t x y z qx qy qz qw` (8 numbers), got {len(parts)} fields: {line!r}")
        try:
            values = [float(v) for v in nums]
        except ValueError:
            raise PoseFileError(f"{path}:{k}: bad number in {line!r}") from None
        if not all(math.isfinite(v) for v in values):
            raise PoseFileError(f"{path}:{k}: poses must be finite numbers: {line!r}")
        if style is None:
            style = kind
        elif style != kind:
            raise PoseFileError(f"{path}:{k}: a {kind} line in a file of {style} lines (do not mix the two styles)")
        if kind == "named":
            R, t = pose_matrix(tuple(values))
        else:
            q = values[4:8]
            if not 0.5 < math.sqrt(sum(v * v for v in q)) < 2.0:
                raise PoseFileError(f"{path}:{k}: the quaternion (qx qy qz qw) is not a unit quaternion: {line!r}")
            R, t = quaternion_matrix(*q), np.array(values[1:4])
        out.append(PoseLine(name, R, t, k))
    if not out:
        raise PoseFileError(f"{path}: no poses in the file")
    if style == "named":
        seen: dict[str, int] = {}
        for p in out:
            if p.name in seen:
                raise PoseFileError(f"{path}:{p.line}: a second pose for {p.name!r} (first on line {seen[p.name]})")
            seen[p.name] = p.line
    return out


def cloud_aliases(path: str | Path) -> list[str]:
    """The names a poses file may use for a cloud: the path as given, the file name, the name
    without a compression suffix, and the bare stem (scan000.3d.xz -> scan000)."""
    from .cloud_io import plain_name
    p = Path(path)
    plain = plain_name(p)
    stem = plain.rsplit(".", 1)[0] if "." in plain else plain
    return list(dict.fromkeys([str(path), p.name, plain, stem]))


def match_poses(poses: list[PoseLine], clouds: list[str], poses_path: str | Path) -> list[PoseLine]:
    """The pose of every cloud: named lines by the cloud's name (any of cloud_aliases; lines for
    other clouds are ignored), TUM lines in order (the k-th line for the k-th cloud; the timestamps
    are not used to match and there must be exactly one line per cloud)."""
    if poses[0].name is None:
        if len(poses) != len(clouds):
            raise PoseFileError(f"{poses_path}:{poses[min(len(poses), len(clouds)) - 1].line}: {len(poses)} TUM poses "
                                f"for {len(clouds)} clouds (TUM lines go to the clouds in order, one each)")
        return poses
    by_name = {p.name: p for p in poses}
    out = []
    for c in clouds:
        hit = next((by_name[a] for a in cloud_aliases(c) if a in by_name), None)
        if hit is None:
            raise PoseFileError(f"{poses_path}: no pose for {c} (named lines match the file name, "
                                f"e.g. {Path(c).name} or {cloud_aliases(c)[-1]})")
        out.append(hit)
    return out


def parse_up(text: str) -> np.ndarray:
    """--up: an axis (`z`, `+z`, `-y`, `x`, ...) or a comma vector (`0,-1,0`), as a unit vector."""
    t = text.strip().lower()
    axes = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
    if t.lstrip("+-") in axes and len(t) <= 2:
        v = np.array(axes[t.lstrip("+-")]) * (-1.0 if t.startswith("-") else 1.0)
        return v
    try:
        v = np.array([float(p) for p in t.split(",")])
    except ValueError:
        raise ValueError(f"--up wants an axis (x, -y, z, ...) or three comma-separated numbers, got {text!r}") from None
    if len(v) != 3 or not np.isfinite(v).all() or np.linalg.norm(v) < 1e-9:
        raise ValueError(f"--up wants an axis (x, -y, z, ...) or a non-zero vector X,Y,Z, got {text!r}")
    return v / np.linalg.norm(v)


# ------------------------------------------------------------------------------------ planes
def fit_plane_ransac(points: np.ndarray, threshold: float, iterations: int = 300, seed: int = 0,
                     local_radius: float | None = None):
    """The plane with the most points within `threshold`: (unit normal, offset, inlier mask).
    With `local_radius`, the second and third point of every other sample are drawn near the first,
    so that planes with a few per cent of the points are found as surely as the big ones."""
    rng = np.random.default_rng(seed)
    best = (None, 0.0, np.zeros(len(points), dtype=bool))
    if len(points) < 3:
        return best
    best_count = 0
    for it in range(iterations):
        a = points[rng.integers(len(points))]
        if local_radius is not None and it % 2 == 1:
            near = np.nonzero(np.abs(points - a).max(axis=1) < local_radius)[0]
            if len(near) < 3:
                continue
            b, c = points[rng.choice(near, 2, replace=False)]
        else:
            b, c = points[rng.choice(len(points), 2, replace=False)]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n)
        if norm < 1e-9:
            continue
        n /= norm
        inliers = np.abs(points @ n - n @ a) < threshold
        count = int(inliers.sum())
        if count > best_count:
            best, best_count = (n, float(n @ a), inliers), count
    n, d, inliers = best
    if n is not None and inliers.sum() >= 3:  # least-squares refit on the inliers
        for _ in range(2):
            p = points[inliers]
            centre = p.mean(axis=0)
            _, _, vt = np.linalg.svd(p - centre, full_matrices=False)
            n = vt[2] * (1 if vt[2] @ n >= 0 else -1)
            d = float(n @ centre)
            inliers = np.abs(points @ n - d) < threshold
    return n, d, inliers


@dataclass
class PlaneFit:
    normal: np.ndarray    # unit, turned towards the sensors
    offset: float         # normal·p = offset on the plane
    inliers: int          # of the sample
    centroid: np.ndarray
    index: int            # extraction order (0 = largest)


def extract_planes(points: np.ndarray, origins: np.ndarray, threshold: float = 0.04, max_planes: int = 10,
                   min_fraction: float = 0.02, sample: int = 40000, seed: int = 0):
    """The large planes of a cloud, largest first, each taken out before the next is looked for;
    normals turned towards the sensors (their median position).  Works on a seeded sample of at
    most `sample` points (returned too): the same cloud gives the same planes."""
    rng = np.random.default_rng(seed)
    pts = points if len(points) <= sample else points[np.sort(rng.choice(len(points), sample, replace=False))]
    centre = np.median(np.atleast_2d(origins), axis=0)
    rest = pts
    planes: list[PlaneFit] = []
    for k in range(max_planes):
        if len(rest) < max(100, min_fraction * len(pts)):
            break
        n, d, inl = fit_plane_ransac(rest, threshold, seed=seed + 1 + k, local_radius=0.5)
        if n is None or inl.sum() < min_fraction * len(pts):
            break
        if n @ centre - d < 0:
            n, d = -n, -d
        planes.append(PlaneFit(n, d, int(inl.sum()), rest[inl].mean(axis=0), k))
        rest = rest[~inl]
    return planes, pts


# Floor rule (auto): the sensor this high above it, this little of the cloud below it, and the
# other planes related to it like walls (perpendicular) or table tops and ceilings (parallel, above).
FLOOR_SENSOR_HEIGHT_M = (0.2, 3.0)
FLOOR_MAX_BELOW = 0.05           # fraction of the cloud allowed below the floor (pits, noise)
BELOW_MARGIN_M = 0.10            # how far below the plane a point must be to count as below
RELATION_ANGLE_DEG = 10.0        # perpendicular / parallel within this
TABLE_HEIGHT_M = (0.3, 1.3)      # parallel planes this high above a floor are table tops, seats
UP_MAX_ANGLE_DEG = 30.0          # with --up: the floor's normal within this of the axis


def ray_moment(points: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """The second moment (3x3, summed) of the unit beam directions from `origin` to `points`."""
    d = np.asarray(points, float) - np.asarray(origin, float)
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    d = d[norm[:, 0] > 1e-9] / norm[norm[:, 0] > 1e-9]
    return d.T @ d


def spread_axis(moment: np.ndarray | None) -> tuple[np.ndarray, float]:
    """The direction in which the beams spread least, and how much less than the next
    (anisotropy 1 − λ_min/λ_mid: 0 for beams spread alike both ways, up to 1)."""
    if moment is None or not np.isfinite(moment).all() or np.trace(moment) <= 0:
        return np.array([0.0, 0.0, 1.0]), 0.0
    w, v = np.linalg.eigh(moment)
    return v[:, 0], float(1.0 - w[0] / w[1]) if w[1] > 0 else 0.0


@dataclass
class FloorCandidate:
    plane: PlaneFit
    height: float            # median sensor height above it (m)
    below: float             # fraction of the sample below it
    score: float
    reason: str = ""         # why it is not a floor ("" = it could be)

    def describe(self, n_sample: int) -> str:
        n = self.plane.normal
        text = (f"plane {self.plane.index + 1} ({self.plane.inliers / n_sample * 100:.0f} % of the points, normal "
                f"({n[0]:+.2f}, {n[1]:+.2f}, {n[2]:+.2f}), sensor {self.height:.2f} m above it, "
                f"{self.below * 100:.1f} % of the cloud below it, score {self.score / n_sample * 100:.1f})")
        return text + (f": {self.reason}" if self.reason else "")


@dataclass
class FloorChoice:
    normal: np.ndarray
    offset: float
    chosen: FloorCandidate
    runner_up: FloorCandidate | None
    candidates: list
    n_sample: int
    rule: str

    def report(self) -> str:
        lines = [f"--level ({self.rule}): floor = {self.chosen.describe(self.n_sample)}"]
        if self.runner_up is not None:
            lines.append(f"--level: runner-up = {self.runner_up.describe(self.n_sample)}")
        lines.append("--level: not the floor you meant? give --up AXIS (the direction that is up in the "
                     "clouds' frame: z, -y, x, ... or X,Y,Z)")
        return "\n".join(lines)


def _relations(c: PlaneFit, others: list[PlaneFit]) -> tuple[float, int]:
    """How well the other planes fit `c` as a floor: the fraction of their points on planes
    perpendicular to it or parallel above it, and the points on parallel planes at table height."""
    sin_tol, cos_tol = math.sin(math.radians(RELATION_ANGLE_DEG)), math.cos(math.radians(RELATION_ANGLE_DEG))
    good = total = tables = 0
    for o in others:
        total += o.inliers
        cos = abs(float(c.normal @ o.normal))
        above = float(c.normal @ o.centroid - c.offset)
        if cos < sin_tol:
            good += o.inliers
        elif cos > cos_tol and above > 0.05:
            good += o.inliers
            if TABLE_HEIGHT_M[0] <= above <= TABLE_HEIGHT_M[1]:
                tables += o.inliers
    return (good + 1.0) / (total + 1.0), tables


def choose_floor(planes: list[PlaneFit], sample: np.ndarray, origins: np.ndarray,
                 up: np.ndarray | None = None, up_from: str = "--up",
                 moment: np.ndarray | None = None) -> FloorChoice:
    """The floor among `planes` (extract_planes).

    With `up`: the largest plane whose normal (towards the sensors) is within 30° of `up`, with the
    sensors above it.  Without: every plane is judged as a floor: the sensors must be 0.2–3 m above
    it (the median; every one above it), at most 5 % of the cloud more than 10 cm below it; among
    those, the score is its own points plus the points of parallel planes 0.3–1.3 m above it (table
    tops, seats), times the share of the other planes' points that lie on planes perpendicular to it
    (walls) or parallel and above it (tables, ceiling) — an oblique plane or one below counts
    against it — times 1 − (share of the cloud below it) / 5 %, times the scan pattern's word:
    sensors sweep wider across than up and down (a laser's scan line, a pan-tilt's or a nodding
    laser's sweep, a landscape camera image), so the direction in which the beams spread least
    (`moment`: ray_moment) is roughly up, and a plane is weighted (1 − a) + a·|n·that direction|
    with a the anisotropy of the spread (spread_axis; 0 when the beams spread alike).  Walls are
    where this is needed: in a corridor or a small room a wall can have more points than the
    floor and fit the other rules as well.  The best score wins; the runner-up is reported so
    that a user can override."""
    origins = np.atleast_2d(origins)
    if not planes:
        raise ValueError("--level: no large plane in the cloud (is it empty, or all clutter?)")
    axis, anisotropy = spread_axis(moment)
    cands = []
    for p in planes:
        h_all = origins @ p.normal - p.offset
        h = float(np.median(h_all))
        below = float(np.mean(sample @ p.normal - p.offset < -BELOW_MARGIN_M))
        reason = ""
        if up is not None:
            angle = math.degrees(math.acos(np.clip(p.normal @ up, -1, 1)))
            if angle > UP_MAX_ANGLE_DEG:
                reason = f"{angle:.0f}° from {up_from} (more than {UP_MAX_ANGLE_DEG:.0f}°)"
            elif (h_all <= 0).any():
                reason = "a sensor is below it"
            score = float(p.inliers)
        else:
            consistent, tables = _relations(p, [o for o in planes if o is not p])
            # a floor is rarely seen through: every point below it counts against it
            score = (p.inliers + tables) * consistent * max(0.0, 1.0 - below / FLOOR_MAX_BELOW)
            score *= (1.0 - anisotropy) + anisotropy * abs(float(p.normal @ axis))
            if (h_all <= 0).any():
                reason = "a sensor is on its other side"
            elif not FLOOR_SENSOR_HEIGHT_M[0] <= h <= FLOOR_SENSOR_HEIGHT_M[1]:
                reason = (f"the sensor is {h:.2f} m from it, not {FLOOR_SENSOR_HEIGHT_M[0]}–"
                          f"{FLOOR_SENSOR_HEIGHT_M[1]} m above a floor")
            elif below > FLOOR_MAX_BELOW:
                reason = (f"{below * 100:.0f} % of the cloud is below it "
                          f"(a floor has at most {FLOOR_MAX_BELOW * 100:.0f} %)")
        cands.append(FloorCandidate(p, h, below, score, reason))
    ok = sorted((c for c in cands if not c.reason), key=lambda c: (-c.score, c.plane.index))
    rule = f"the largest plane within 30° of {up_from}" if up is not None else "the plane that best explains a floor"
    if not ok:
        listing = "\n  ".join(c.describe(len(sample)) for c in cands)
        hint = "" if up is not None else " Give --up AXIS (the direction that is up in the clouds' frame)."
        raise ValueError(f"--level: no plane looks like a floor ({rule}):\n  {listing}\n {hint}")
    rest = ok[1:] + sorted((c for c in cands if c.reason), key=lambda c: (-c.score, c.plane.index))
    chosen = ok[0]
    return FloorChoice(chosen.plane.normal, chosen.plane.offset, chosen, rest[0] if rest else None, cands,
                       len(sample), rule)


def rotation_onto_z(n: np.ndarray) -> np.ndarray:
    """The smallest rotation taking the unit vector n to +z."""
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(n, z)
    s, c = np.linalg.norm(v), float(n @ z)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx * ((1 - c) / s ** 2)


def find_floor(points: np.ndarray, origins: np.ndarray, up=None, threshold: float = 0.04,
               seed: int = 0, up_from: str = "--up", moment: np.ndarray | None = None) -> FloorChoice:
    """The floor of a cloud (choose_floor on its large planes), refitted by least squares on
    every point of the cloud within `threshold` of it.  `moment`: the beams' ray_moment (computed
    here when there is one origin)."""
    origins = np.atleast_2d(np.asarray(origins, dtype=float))
    up = None if up is None else np.asarray(up, dtype=float) / np.linalg.norm(up)
    if moment is None and len(origins) == 1:
        moment = ray_moment(points, origins[0])
    planes, sample = extract_planes(points, origins, threshold, seed=seed)
    choice = choose_floor(planes, sample, origins, up, up_from, moment)
    n, d = choice.normal, choice.offset
    for _ in range(2):
        near = np.abs(points @ n - d) < threshold
        if near.sum() < 3:
            break
        p = points[near]
        centre = p.mean(axis=0)
        _, _, vt = np.linalg.svd(p - centre, full_matrices=False)
        n = vt[2] * (1 if vt[2] @ n >= 0 else -1)
        d = float(n @ centre)
    choice.normal, choice.offset = n, d
    return choice


def level_transform(points: np.ndarray, origin: np.ndarray, up_hint=None, threshold: float = 0.04,
                    seed: int = 0, choice_out: list | None = None, up_from: str = "--up",
                    moment: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A rigid transform (R, t) that puts the floor at z = 0, level, with the sensor(s) above it
    (find_floor; `origin` one sensor position or one per row; `up_hint` None for the automatic
    rule).  R is the smallest rotation that makes the floor level, t moves it to z = 0 only, so x, y
    and the heading stay what they were as far as a level floor allows.  The FloorChoice is
    appended to `choice_out` when given."""
    choice = find_floor(points, origin, up_hint, threshold, seed, up_from, moment)
    if choice_out is not None:
        choice_out.append(choice)
    R = rotation_onto_z(choice.normal)
    return R, np.array([0.0, 0.0, -choice.offset])


# ------------------------------------------------------------------------------------ clouds
def prepare_cloud(name: str, points: np.ndarray, file_origin: np.ndarray | None, *, units: str = "m",
                  origin: tuple[float, float, float] | None = None,
                  pose: tuple | None = None, min_range: float = 0.0,
                  max_range: float = math.inf, attrs: dict | None = None,
                  source: str | None = None) -> CloudInWorld:
    """One cloud into the world: scaled to metres, its sensor origin (`origin` in m, else the
    file's, else 0,0,0), the range gates (m, from the origin), then its pose: (x, y, z, roll,
    pitch, yaw) in m and degrees, or (R, t) with t in m.  Attributes follow their points.  A cloud
    more than 1 km across is refused: it was read in the wrong units."""
    scale = UNITS[units]
    pts = np.asarray(points, dtype=float) * scale
    o = np.array(origin, dtype=float) if origin is not None else (
        np.asarray(file_origin, dtype=float) * scale if file_origin is not None else np.zeros(3))
    r = np.linalg.norm(pts - o, axis=1)
    keep = (r >= min_range) & (r <= max_range) & np.isfinite(r)
    pts = pts[keep]
    attrs = {k: np.asarray(v)[keep] for k, v in (attrs or {}).items()}
    if len(pts):
        extent = float((pts.max(axis=0) - pts.min(axis=0)).max())
        if extent > MAX_EXTENT_M:
            others = ", ".join(f"--units {u} gives {extent * UNITS[u] / scale:.0f} m"
                               for u in ("cm", "mm") if u != units)
            raise ValueError(f"{source or name}: the cloud is {extent:.0f} m across read in {units}: more than "
                             f"{MAX_EXTENT_M / 1000:.0f} km, so it is not in {units}; say its units with --units "
                             f"({others}), or drop far points with --max-range")
    if pose is not None:
        R, t = pose_matrix(pose) if len(pose) == 6 else (np.asarray(pose[0], float), np.asarray(pose[1], float))
        pts = pts @ R.T + t
        o = R @ o + t
    return CloudInWorld(name, pts, o, attrs)


def level_clouds(clouds: list[CloudInWorld], up=None, seed: int = 0, up_from: str = "--up") -> FloorChoice:
    """Levels every cloud with one transform found on all of them fused (find_floor), in place."""
    points = np.concatenate([c.points for c in clouds])
    origins = np.array([c.origin for c in clouds])
    moment = sum(ray_moment(c.points, c.origin) for c in clouds)
    choices: list[FloorChoice] = []
    R, t = level_transform(points, origins, up, seed=seed, choice_out=choices, up_from=up_from, moment=moment)
    for c in clouds:
        c.points = c.points @ R.T + t
        c.origin = R @ c.origin + t
    return choices[0]


def declared_up(ups: list, rotations: list) -> np.ndarray | None:
    """The up direction every cloud's format declares (3DTK: y up), turned by each cloud's pose
    rotation, when all declare one and they agree within 10°; else None."""
    if not ups or any(u is None for u in ups):
        return None
    world = [np.asarray(R, float) @ np.asarray(u, float) for u, R in zip(ups, rotations)]
    mean = np.sum(world, axis=0)
    mean /= np.linalg.norm(mean)
    if min(float(w @ mean) for w in world) < math.cos(math.radians(10.0)):
        return None
    return mean


def fused_attributes(clouds: list[CloudInWorld]) -> dict[str, np.ndarray]:
    """The per-point attributes of all clouds concatenated in the order their points go out on
    POINTS; only the keys every cloud has."""
    if not clouds:
        return {}
    keys = set(clouds[0].attrs)
    for c in clouds[1:]:
        keys &= set(c.attrs)
    return {k: np.concatenate([c.attrs[k] for c in clouds]) for k in sorted(keys)}


def cloud_messages(cloud: CloudInWorld, first_seq: int, utime: int) -> list[point_cloud_t]:
    """POINTS messages for one cloud, in chunks that fit a datagram, variance from the range."""
    out = []
    ranges = np.linalg.norm(cloud.points - cloud.origin, axis=1)
    variance = sigma_of_range(ranges) ** 2
    for k, start in enumerate(range(0, len(cloud.points), POINTS_PER_MESSAGE)):
        sl = slice(start, start + POINTS_PER_MESSAGE)
        msg = point_cloud_t()
        msg.utime = utime
        msg.scan_seq = first_seq + k
        msg.sweep_id = -1
        msg.scan_start_utime = utime
        msg.ground_truth = False
        msg.source = f"import:{cloud.name}"
        pts = cloud.points[sl].astype(np.float32)
        msg.npoints = len(pts)
        msg.xyz = pts.tolist()
        msg.variance = variance[sl].astype(np.float32).tolist()
        msg.dt_s = [0.0] * len(pts)
        msg.origin_index = [0] * len(pts)
        msg.norigins = 1
        msg.origins = [cloud.origin.astype(np.float32).tolist()]
        out.append(msg)
    return out
