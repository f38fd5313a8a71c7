"""Recorded point clouds into the map: units, range gates, poses, levelling, and POINTS messages.

Several clouds from several poses fuse into one map: each is transformed into the world frame with
its own pose, and its sensor origin (from the file's VIEWPOINT, --origin, or the pose) goes with
every point so the map server carves the free space along each ray."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tiltmap_lcm import point_cloud_t

from .scene import rotation_rpy, sigma_of_range

UNITS = {"mm": 0.001, "cm": 0.01, "m": 1.0}
POINTS_PER_MESSAGE = 2000  # 2000 points with origins and variances fit one 64 kB datagram


@dataclass
class CloudInWorld:
    name: str
    points: np.ndarray   # (N,3) world, m
    origin: np.ndarray   # (3,) world, m


def pose_matrix(pose: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(x, y, z, roll, pitch, yaw) in m and degrees -> rotation, translation."""
    x, y, z, roll, pitch, yaw = pose
    return rotation_rpy(math.radians(roll), math.radians(pitch), math.radians(yaw)), np.array([x, y, z])


def fit_plane_ransac(points: np.ndarray, threshold: float, iterations: int = 300, seed: int = 0):
    """The plane with the most points within `threshold`: (unit normal, offset, inlier mask)."""
    rng = np.random.default_rng(seed)
    best = (None, 0.0, np.zeros(len(points), dtype=bool))
    if len(points) < 3:
        return best
    for _ in range(iterations):
        a, b, c = points[rng.choice(len(points), 3, replace=False)]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n)
        if norm < 1e-9:
            continue
        n /= norm
        inliers = np.abs(points @ n - n @ a) < threshold
        if inliers.sum() > best[2].sum():
            best = (n, float(n @ a), inliers)
    n, d, inliers = best
    if n is not None and inliers.sum() >= 3:  # least-squares refit on the inliers
        p = points[inliers]
        centre = p.mean(axis=0)
        _, _, vt = np.linalg.svd(p - centre, full_matrices=False)
        n = vt[2] * (1 if vt[2] @ n >= 0 else -1)
        d = float(n @ centre)
        inliers = np.abs(points @ n - d) < threshold
    return n, d, inliers


def level_transform(points: np.ndarray, origin: np.ndarray, up_hint=(0.0, 0.0, 1.0),
                    threshold: float = 0.03, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A rigid transform (R, t) that puts the floor at z = 0, level, with the sensor above it,
    for clouds recorded in a sensor frame.

    A box-shaped room is symmetric (floor, ceiling and walls are all mutually perpendicular), so the
    cloud alone cannot say which way is up: `up_hint` is the sensor-frame direction that is roughly
    up (within 45°; +z for a laser, -y for most cameras).  The largest planes are extracted one after
    another, each normal turned towards the sensor; the floor is the largest of those whose normal is
    within 45° of the hint (a plane the sensor sees from above), refitted by least squares."""
    hint = np.asarray(up_hint, dtype=float)
    hint /= np.linalg.norm(hint)
    rest = points.copy()
    floor = None
    for k in range(8):
        if len(rest) < 100:
            break
        n, d, inl = fit_plane_ransac(rest, threshold, seed=seed + k)
        if n is None or inl.sum() < 0.03 * len(points):
            break
        if n @ origin - d < 0:  # orient towards the sensor
            n, d = -n, -d
        if n @ hint > math.cos(math.radians(45)) and (floor is None or inl.sum() > floor[2]):
            floor = (n, d, int(inl.sum()))
        rest = rest[~inl]
    if floor is None:
        raise ValueError("level: no large plane below the sensor within 45° of the up hint")
    n, d = floor[0], floor[1]
    # rotation taking n to +z
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(n, z)
    s, c = np.linalg.norm(v), float(n @ z)
    if s < 1e-12:
        R = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
        R = np.eye(3) + vx + vx @ vx * ((1 - c) / s ** 2)
    t = np.array([0.0, 0.0, -d])
    return R, t


def prepare_cloud(name: str, points: np.ndarray, file_origin: np.ndarray | None, *, units: str = "m",
                  origin: tuple[float, float, float] | None = None,
                  pose: tuple[float, ...] | None = None, min_range: float = 0.0,
                  max_range: float = math.inf, level: bool = False,
                  up_hint=(0.0, 0.0, 1.0)) -> CloudInWorld:
    scale = UNITS[units]
    pts = np.asarray(points, dtype=float) * scale
    o = np.array(origin, dtype=float) if origin is not None else (
        file_origin * scale if file_origin is not None else np.zeros(3))
    r = np.linalg.norm(pts - o, axis=1)
    keep = (r >= min_range) & (r <= max_range) & np.isfinite(r)
    pts = pts[keep]
    if level:
        R, t = level_transform(pts, o, up_hint)
        pts = pts @ R.T + t
        o = R @ o + t
    if pose is not None:
        R, t = pose_matrix(pose)
        pts = pts @ R.T + t
        o = R @ o + t
    return CloudInWorld(name, pts, o)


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
