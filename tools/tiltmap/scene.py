"""Scenes: the simulator's world and the ground truth of every accuracy test.

The format is scenes/README.md's: solid boxes in the world frame
(x forward, y left, z up, metres, floor top at z = 0), optionally rotated (yaw_deg, or rpy_deg with
R = Rz(yaw)·Ry(pitch)·Rx(roll)), optionally present only in [visible_from_s, visible_until_s).

Also here: the simulator's own beam geometry (`beam_origin_and_direction`), written from plain
rotations and the unit's offsets, independently of sync's DH chain (STYLE.md), so that a sign
error in one is caught by the other instead of cancelling out.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from .jsonfile import read_json

LABELS = ("floor", "wall", "ceiling", "table", "obstacle", "other")
# An upward face sloped between these (cosines of 3° and 20°: planes.toml's ramp_min_slope and
# ramp_max_slope) is a ramp's surface.
RAMP_COS = (math.cos(math.radians(3.0)), math.cos(math.radians(20.0)))

# URG-04LX (docs/design.md §3)
STEPS_PER_REV = 1024
FIRST_STEP, LAST_STEP, FRONT_STEP = 44, 725, 384
MIN_RANGE_M, MAX_RANGE_M = 0.020, 5.600
# The scan centre sits 50 mm behind and 100 mm above the tilt axis (docs/design.md §4).
SENSOR_BACK_M, SENSOR_UP_M = 0.050, 0.100


class SceneError(ValueError):
    pass


@dataclass(frozen=True)
class Mount:
    """How the real rig deviates from the drawing (scenes/README.md, `mount`): the truth the
    simulator applies and sync does not know.  All zero is the nominal rig.

    laser_offset: the scan centre from its nominal place (50 mm back, 100 mm up), in the tilted
        head's frame (x forward, y left along the tilt axis, z up), m;
    laser_rpy: the laser's mounting angles about its scan centre, R = Rz(yaw)·Ry(pitch)·Rx(roll)
        in the head's frame (the boxes' convention), rad;
    tilt_zero, pan_zero: encoder zero errors: the true angle is the reported one plus this, rad;
    laser_time_offset: a reading is taken this long after the time its stamp gives it, s."""
    laser_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    laser_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tilt_zero: float = 0.0
    pan_zero: float = 0.0
    laser_time_offset: float = 0.0

    @property
    def nominal(self) -> bool:
        return (not any(self.laser_offset) and not any(self.laser_rpy) and self.tilt_zero == 0
                and self.pan_zero == 0 and self.laser_time_offset == 0)

    @property
    def geometric_nominal(self) -> bool:
        """No offset and no mounting angle: the beam geometry on the bracket is the drawing's."""
        return not any(self.laser_offset) and not any(self.laser_rpy)

    def true_pan_tilt(self, pan_tilt_at):
        """Wraps pan_tilt_at(times) -> (pan, tilt), the unit's reported state at sim times, into
        the state the laser's readings really saw: each reading is taken laser_time_offset after
        its nominal instant, and the axes stand at the reported angle plus their zero error."""
        if self.tilt_zero == 0 and self.pan_zero == 0 and self.laser_time_offset == 0:
            return pan_tilt_at

        def wrapped(times):
            pan, tilt = pan_tilt_at(np.asarray(times, dtype=float) + self.laser_time_offset)
            return np.asarray(pan) + self.pan_zero, np.asarray(tilt) + self.tilt_zero
        return wrapped

    def as_fields(self) -> dict:
        """The scene's `mount` fields (mm, degrees, ms)."""
        return {"laser_offset_mm": [v * 1e3 for v in self.laser_offset],
                "laser_rpy_deg": [math.degrees(v) for v in self.laser_rpy],
                "tilt_zero_deg": math.degrees(self.tilt_zero), "pan_zero_deg": math.degrees(self.pan_zero),
                "laser_time_offset_ms": self.laser_time_offset * 1e3}


def rotation_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw)·Ry(pitch)·Rx(roll), radians."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


@dataclass
class Box:
    name: str
    center: np.ndarray          # (3,)
    size: np.ndarray            # (3,) full lengths along the box's own axes
    rotation: np.ndarray        # (3,3) box axes in world (columns)
    label: str
    visible_from_s: float = -math.inf
    visible_until_s: float = math.inf

    @property
    def half(self) -> np.ndarray:
        return self.size / 2.0

    def visible(self, t: float | None) -> bool:
        return t is None or (self.visible_from_s <= t < self.visible_until_s)

    def to_local(self, p: np.ndarray) -> np.ndarray:
        return (p - self.center) @ self.rotation  # R^T (p - c), row-vector form

    def slab_interval(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where each line origin + s·dir is inside the box (slab test in the box's frame):
        entry s, exit s, and whether it meets the box at all."""
        o = self.to_local(origins)
        d = dirs @ self.rotation
        h = self.half
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-h - o) / d
            t2 = (h - o) / d
        tmin = np.where(np.isnan(t1), -math.inf, np.minimum(t1, t2))
        tmax = np.where(np.isnan(t2), math.inf, np.maximum(t1, t2))
        # a line parallel to a slab and outside it never enters
        outside = ((d == 0) & (np.abs(o) > h)).any(axis=-1)
        near, far = tmin.max(axis=-1), tmax.min(axis=-1)
        return near, far, (near <= far) & ~outside


@dataclass
class Face:
    """One face of a box: the plane n·x = offset, its centre, in-plane axes and half extents."""
    box: str
    label: str
    normal: np.ndarray
    offset: float
    center: np.ndarray
    axis_u: np.ndarray
    axis_v: np.ndarray
    half_u: float
    half_v: float

    def contains(self, p: np.ndarray, tol: float = 1e-6) -> np.ndarray:
        d = p - self.center
        return ((np.abs(d @ self.axis_u) <= self.half_u + tol) &
                (np.abs(d @ self.axis_v) <= self.half_v + tol))


@dataclass
class Scene:
    name: str
    boxes: list[Box]
    robot: tuple[float, float, float]      # x, y (m), theta (rad)
    h0: float                              # tilt axis height (m)
    description: str = ""
    path: Path | None = None
    raw: dict = field(default_factory=dict)
    mount: Mount = field(default_factory=Mount)   # the rig's true deviations (zero: nominal)

    # ---------------------------------------------------------------- loading
    @classmethod
    def load(cls, path: str | Path) -> "Scene":
        path = Path(path)
        data = read_json(path, SceneError, "scene")
        scene = cls.from_dict(data, origin=str(path))
        scene.path = path
        return scene

    @classmethod
    def from_dict(cls, data: dict, origin: str = "<scene>") -> "Scene":
        def fail(msg: str):
            raise SceneError(f"scene {origin}: {msg}")

        def number(value, what: str) -> float:
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                fail(f"{what} must be a finite number, got {value!r}")
            return float(value)

        def vector(value, what: str) -> np.ndarray:
            if not isinstance(value, list) or len(value) != 3:
                fail(f"{what} must be a list of 3 numbers, got {value!r}")
            return np.array([number(v, what) for v in value])

        if not isinstance(data, dict):
            fail("the top level must be an object")
        if data.get("units", "m") != "m":
            fail(f"units must be 'm', got {data.get('units')!r}")
        for key in ("robot", "mount", "boxes"):
            if key not in data:
                fail(f"missing required key '{key}'")
        robot = data["robot"]
        if not isinstance(robot, dict):
            fail("'robot' must be an object")
        rx = number(robot.get("x"), "robot.x")
        ry = number(robot.get("y"), "robot.y")
        rt = math.radians(number(robot.get("theta_deg", 0.0), "robot.theta_deg"))
        mount = data["mount"]
        if not isinstance(mount, dict) or "h0" not in mount:
            fail("mount.h0 is required")
        h0 = number(mount["h0"], "mount.h0")
        if h0 <= 0:
            fail("mount.h0 must be positive")
        deviations = {}
        for key, scale in (("laser_offset_mm", 1e-3), ("laser_rpy_deg", math.pi / 180)):
            if key in mount:
                deviations[key[:key.rindex("_")]] = tuple(float(v) * scale for v in vector(mount[key], f"mount.{key}"))
        for key, scale in (("tilt_zero_deg", math.pi / 180), ("pan_zero_deg", math.pi / 180),
                           ("laser_time_offset_ms", 1e-3)):
            if key in mount:
                deviations[key[:key.rindex("_")]] = number(mount[key], f"mount.{key}") * scale
        if not isinstance(data["boxes"], list) or not data["boxes"]:
            fail("'boxes' must be a non-empty list")
        boxes = []
        for k, b in enumerate(data["boxes"]):
            if not isinstance(b, dict):
                fail(f"box #{k} must be an object")
            name = str(b.get("name", f"#{k}"))
            where = f"box '{name}'"
            for key in ("center", "size", "label"):
                if key not in b:
                    fail(f"{where}: missing required key '{key}'")
            center = vector(b["center"], f"{where}: center")
            size = vector(b["size"], f"{where}: size")
            if np.any(size <= 0):
                fail(f"{where}: size must be positive, got {b['size']}")
            label = b["label"]
            if label not in LABELS:
                fail(f"{where}: label must be one of {', '.join(LABELS)}, got {label!r}")
            if "yaw_deg" in b and "rpy_deg" in b:
                fail(f"{where}: give yaw_deg or rpy_deg, not both")
            if "rpy_deg" in b:
                r, p, y = (math.radians(v) for v in vector(b["rpy_deg"], f"{where}: rpy_deg"))
            else:
                r, p, y = 0.0, 0.0, math.radians(number(b.get("yaw_deg", 0.0), f"{where}: yaw_deg"))
            t_from = number(b["visible_from_s"], f"{where}: visible_from_s") if "visible_from_s" in b else -math.inf
            t_until = number(b["visible_until_s"], f"{where}: visible_until_s") if "visible_until_s" in b else math.inf
            if t_until <= t_from:
                fail(f"{where}: visible_until_s must be after visible_from_s")
            boxes.append(Box(name, center, size, rotation_rpy(r, p, y), label, t_from, t_until))
        return cls(name=str(data.get("name", "scene")), boxes=boxes, robot=(rx, ry, rt), h0=h0,
                   description=str(data.get("description", "")), raw=data, mount=Mount(**deviations))

    def visible_boxes(self, t: float | None = None) -> list[Box]:
        return [b for b in self.boxes if b.visible(t)]

    # ------------------------------------------------------------- ray casting
    def raycast(self, origins: np.ndarray, dirs: np.ndarray, t: float | None = None,
                max_range: float = math.inf, return_box: bool = False):
        """Distance along each ray (unit `dirs`) to the first box surface, inf where nothing is hit
        within max_range.  Slab test in each box's frame, vectorised over rays and boxes."""
        origins = np.atleast_2d(np.asarray(origins, dtype=float))
        dirs = np.atleast_2d(np.asarray(dirs, dtype=float))
        origins = np.broadcast_to(origins, dirs.shape)
        visible = [k for k, b in enumerate(self.boxes) if b.visible(t)]
        best = np.full(len(dirs), math.inf)
        which = np.full(len(dirs), -1)
        if visible:
            # all rays against all boxes at once: (rays, boxes, axis) arrays, one slab test
            centers = np.array([self.boxes[k].center for k in visible])
            rotations = np.array([self.boxes[k].rotation for k in visible])
            halves = np.array([self.boxes[k].half for k in visible])
            o = np.matmul(origins[None, :, :] - centers[:, None, :], rotations).transpose(1, 0, 2)
            d = np.matmul(dirs[None, :, :], rotations).transpose(1, 0, 2)
            with np.errstate(divide="ignore", invalid="ignore"):
                t1 = (-halves - o) / d
                t2 = (halves - o) / d
            tmin = np.where(np.isnan(t1), -math.inf, np.minimum(t1, t2))
            tmax = np.where(np.isnan(t2), math.inf, np.maximum(t1, t2))
            outside = ((d == 0) & (np.abs(o) > halves)).any(axis=2)
            near, far = tmin.max(axis=2), tmax.min(axis=2)
            near = np.where((near <= far) & ~outside & (near > 1e-9), near, math.inf)
            first = near.argmin(axis=1)
            best = near[np.arange(len(dirs)), first]
            which = np.where(np.isfinite(best), np.asarray(visible)[first], -1)
        best[best > max_range] = math.inf
        which[~np.isfinite(best)] = -1
        return (best, which) if return_box else best

    # ------------------------------------------------------------------- truth
    def distance_to_surfaces(self, points: np.ndarray, t: float | None = None,
                             return_box: bool = False):
        """Unsigned distance of each point to the nearest surface of a visible box (m)."""
        points = np.atleast_2d(np.asarray(points, dtype=float))
        best = np.full(len(points), math.inf)
        which = np.full(len(points), -1)
        for k, box in enumerate(self.boxes):
            if not box.visible(t):
                continue
            q = np.abs(box.to_local(points)) - box.half
            outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
            inside = -np.minimum(q.max(axis=1), 0.0)
            dist = outside + inside
            closer = dist < best
            best[closer] = dist[closer]
            which[closer] = k
        return (best, which) if return_box else best

    def faces(self, t: float | None = None) -> list[Face]:
        """The six faces of every visible box, as planes with extents and labels.  The upward face of
        an `obstacle` is labelled `table` (a horizontal surface), as the scene format says; an upward
        face sloped 3-20° (a ramp's surface) is labelled `ramp`, as the planes stage labels it."""
        out = []
        for box in self.visible_boxes(t):
            for axis in range(3):
                for sign in (-1.0, 1.0):
                    n = sign * box.rotation[:, axis]
                    c = box.center + n * box.half[axis]
                    others = [a for a in range(3) if a != axis]
                    label = box.label
                    if label == "obstacle" and n[2] > 0.99:
                        label = "table"
                    elif RAMP_COS[1] <= n[2] <= RAMP_COS[0]:
                        label = "ramp"
                    out.append(Face(box.name, label, n, float(n @ c), c,
                                    box.rotation[:, others[0]], box.rotation[:, others[1]],
                                    float(box.half[others[0]]), float(box.half[others[1]])))
        return out

    def vertical_intervals(self, xy: np.ndarray, t: float | None = None) -> np.ndarray:
        """For each (x, y): the solid z-intervals along the vertical line there, one per box,
        shape (N, nboxes, 2), NaN where the line misses that box."""
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        out = np.full((len(xy), len(self.boxes), 2), np.nan)
        origins = np.column_stack([xy, np.full(len(xy), -1e3)])
        up = np.array([0.0, 0.0, 1.0])
        for k, box in enumerate(self.boxes):
            if not box.visible(t):
                continue
            near, far, hit = box.slab_interval(origins, np.broadcast_to(up, origins.shape))
            out[hit, k, 0] = near[hit] - 1e3
            out[hit, k, 1] = far[hit] - 1e3
        return out

    def height_raster(self, cell_size: float, x_range: tuple[float, float], y_range: tuple[float, float],
                      t: float | None = None, below: float | None = None) -> dict[str, np.ndarray]:
        """The true surface at every cell centre: `top` = highest solid top (or the highest one below
        `below` m, e.g. the robot's reach), `floor` = top of the lowest solid, NaN where none.
        Arrays are indexed [j, i] (y rows, x columns) from (x_range[0], y_range[0])."""
        xs = np.arange(x_range[0] + cell_size / 2, x_range[1], cell_size)
        ys = np.arange(y_range[0] + cell_size / 2, y_range[1], cell_size)
        gx, gy = np.meshgrid(xs, ys)
        iv = self.vertical_intervals(np.column_stack([gx.ravel(), gy.ravel()]), t)
        tops = iv[:, :, 1]
        if below is not None:
            tops = np.where(iv[:, :, 0] < below, np.minimum(tops, below), np.nan)
        with np.errstate(all="ignore"):
            top = np.nanmax(np.where(np.isnan(tops), -np.inf, tops), axis=1)
            low = np.nanargmin(np.where(np.isnan(iv[:, :, 0]), np.inf, iv[:, :, 0]), axis=1)
        floor = iv[np.arange(len(iv)), low, 1]
        top[~np.isfinite(top)] = np.nan
        shape = gy.shape
        return {"x": xs, "y": ys, "top": top.reshape(shape), "floor": floor.reshape(shape)}


# ------------------------------------------------------------------ the simulator's beam geometry
def beam_angle(step: np.ndarray | int, upside_down: bool = False) -> np.ndarray:
    """Beam angle L (rad) about the sensor's vertical axis; positive = to the left of an upright URG."""
    angle = (np.asarray(step, dtype=float) - FRONT_STEP) * (2 * math.pi / STEPS_PER_REV)
    return -angle if upside_down else angle


def beam_origin_and_direction(pan: np.ndarray | float, tilt: np.ndarray | float, step: np.ndarray | int,
                              robot: tuple[float, float, float] = (0.0, 0.0, 0.0), h0: float = 1.0,
                              upside_down: bool = False, mount: Mount | None = None
                              ) -> tuple[np.ndarray, np.ndarray]:
    """World origin and unit direction of the beam at `step` for a pan-tilt at (pan, tilt) rad
    (arrays broadcast): the true pan and tilt, encoder zero errors already added (see
    `Mount.true_pan_tilt`).  Plain rotations: the head turns by robot heading + pan about z, then
    tilts about its y axis (positive tilt looks up); the sensor's scan centre is 50 mm behind and
    100 mm above the tilt axis in the tilted head (plus `mount.laser_offset`); the beam lies in the
    sensor's scan plane at angle L, that plane turned by `mount.laser_rpy` about the scan centre."""
    pan, tilt, L = np.broadcast_arrays(np.asarray(pan, dtype=float), np.asarray(tilt, dtype=float),
                                       beam_angle(step, upside_down))
    yaw = robot[2] + pan
    cy, sy, ct, st = np.cos(yaw), np.sin(yaw), np.cos(tilt), np.sin(tilt)

    def head_to_world(v):  # v in the tilted head frame -> world offset (rotation only)
        # tilt up by `tilt` about the head's y axis: x_h -> (cos t, 0, sin t), z_h -> (-sin t, 0, cos t)
        x = v[0] * ct - v[2] * st
        z = v[0] * st + v[2] * ct
        y = v[1]
        return np.stack([x * cy - y * sy, x * sy + y * cy, z], axis=-1)

    zero = np.zeros_like(L)
    if mount is None or mount.geometric_nominal:
        origin = head_to_world((zero - SENSOR_BACK_M, zero, zero + SENSOR_UP_M))
        direction = head_to_world((np.cos(L), np.sin(L), zero))
    else:
        dx, dy, dz = mount.laser_offset
        origin = head_to_world((zero - SENSOR_BACK_M + dx, zero + dy, zero + SENSOR_UP_M + dz))
        r = rotation_rpy(*mount.laser_rpy)          # the laser's own axes in the head's frame
        beam = np.stack([np.cos(L), np.sin(L), zero], axis=-1) @ r.T
        direction = head_to_world((beam[..., 0], beam[..., 1], beam[..., 2]))
    origin = origin + np.array([robot[0], robot[1], h0])
    return origin, direction


def sigma_of_range(range_m: np.ndarray) -> np.ndarray:
    """Measurement standard deviation, docs/design.md §3: max(10 mm, 1 % of the reading)."""
    return np.maximum(0.010, 0.01 * np.asarray(range_m))


def synthetic_sweep(scene: Scene, tilt_init_deg: float = -45.0, tilt_end_deg: float = 15.0,
                    tilt_inc_deg: float = 0.5, pan_deg: float = 0.0, noise_scale: float = 0.0,
                    seed: int = 0, t: float | None = None, upside_down: bool = False):
    """Exact (or noisy) stop-and-go scans of a scene: one scan per tilt, all steps 44..725.
    Returns a list of dicts with `points`, `origins`, `variance`, `ranges` (m, inf = no return),
    `tilt`, `pan` per scan; only valid returns (20 mm .. 5.6 m) are in points/origins/variance.
    For tests of the map, planes and projection before (and besides) the full pipeline."""
    rng = np.random.default_rng(seed)
    steps = np.arange(FIRST_STEP, LAST_STEP + 1)
    n = int(round((tilt_end_deg - tilt_init_deg) / tilt_inc_deg)) + 1
    scans = []
    for k in range(n):
        tilt = math.radians(tilt_init_deg + k * tilt_inc_deg)
        pan = math.radians(pan_deg)
        o, d = beam_origin_and_direction(pan, tilt, steps, scene.robot, scene.h0, upside_down)
        r = scene.raycast(o, d, t, MAX_RANGE_M)
        if noise_scale > 0:
            r = r + rng.normal(0.0, 1.0, len(r)) * sigma_of_range(np.where(np.isfinite(r), r, 0)) * noise_scale
        ok = np.isfinite(r) & (r >= MIN_RANGE_M) & (r <= MAX_RANGE_M)
        scans.append({
            "tilt": tilt, "pan": pan, "ranges": np.where(ok, r, np.inf), "steps": steps,
            "points": o[ok] + d[ok] * r[ok, None], "origins": o[ok],
            "variance": sigma_of_range(r[ok]) ** 2,
        })
    return scans
