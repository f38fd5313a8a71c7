"""Seeded random rooms in the scene format (scenes/README.md): rooms the code was never tuned on.

`tiltmap rooms --seed N --out FILE` writes one; `generate(seed)` returns the same scene as a dict
and `dumps(scene)` its text.  The same seed gives the same file byte for byte (a numpy Generator
seeded with N draws everything in a fixed order; every number is rounded to 0.1 mm or 0.001°
before it is written, and the ramp's centre is computed from its rounded angle).

What a room holds (lengths in metres, angles in degrees, every range drawn uniformly):

- the room: x 0…W, y 0…D with W 5–10, D 4–8, the ceiling at H 2.4–3.2 (a 0.1 m slab above it);
  four 0.1 m walls outside that rectangle from z = 0 to H; the floor top at z = 0, a 0.1 m slab
  made of as many boxes as it takes to leave the pits' openings (as office.json does);
- the robot first, at ≥ 1 m from the walls, heading so that its sweep sees most of the room: of
  24 random poses the one whose 240° fan (the URG's, about the heading) holds the most floor
  within 5 m; the mount's tilt axis at h0 0.5–1.5 over the floor.  Nothing is placed within
  0.8 m of the robot (the sensor, h0 + 0.1 m up, is outside every box);
- pits (1, or 1–2 in rooms over 45 m²): a 0.6–1.2 m square-ish opening 0.3–0.6 m deep, its bottom
  slab and four 0.1 m side walls below the floor;
- a platform (0.8–1.5 m a side, top 0.15–0.35 m) reached by a ramp of 5–12° (most rooms): the ramp
  is a slab turned with rpy_deg [0, −slope, heading], its top from z = 0 to the platform's top,
  thick enough that its underside stays below the floor (no gap under it);
- 1–2 shelves against walls: two side panels 1.0–2.0 m high, 0.3–0.45 m deep, and 2–4 boards,
  the lowest of them sometimes ≥ 0.6 m up (a passage under the shelf, like the office's);
- one cabinet 0.6–1.2 × 0.4–0.6 × 1.2–2.0 m turned by yaw 15–75°;
- 1–2 tables (tops 0.8–1.8 × 0.6–1.0 m, 30 mm thick, at 0.6–0.9 m, four 50 mm legs), each with an
  object under it most of the time (a box at least 0.15 m below the top, inside the legs);
- sometimes a desk against a wall (a top at 0.6–0.9 m on two side panels);
- 1–3 boxes (0.3–0.6 m a side, 0.2–0.6 m high);
- sometimes a step: a low block 0.03–0.07 m (climbable) or 0.14–0.22 m high (not), away from the
  0.1 m step height projection2d uses, so that its class does not hinge on a millimetre.

Footprints (the ground rectangles of the things above, oriented for the cabinet) are kept at
least 0.25 m apart and inside the room (0.15 m from the walls, 0.01 m for what stands against a
wall); only the objects under tables share a footprint, and the ramp touches its platform.  A
thing that finds no place in 300 tries is left out, so small rooms hold fewer things.  Tall
things (shelves, cabinet) are the only ones above 1 m, and none stands within 0.8 m of the robot,
so the sweep sees most of the room."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

ROOM_X = (5.0, 10.0)
ROOM_Y = (4.0, 8.0)
CEILING = (2.4, 3.2)
H0 = (0.5, 1.5)
SLAB = 0.1                  # floor, ceiling and wall thickness
ROBOT_CLEARANCE = 0.8       # nothing within this of the robot's position
ROBOT_WALL = 1.0            # the robot from the walls
GAP = 0.25                  # between two footprints
WALL_MARGIN = 0.15          # free-standing things from the walls
AGAINST_WALL = 0.01         # things standing against a wall
VIEW_RANGE = 5.0            # m: "seen" for the robot's pose score (the URG reaches 5.6)
VIEW_HALF_ANGLE = 115.0     # deg: the URG's fan is ±119.5° about the heading
TRIES = 300

GENERATOR_VERSION = 1


# ------------------------------------------------------------------------------ footprints
def rect(cx: float, cy: float, sx: float, sy: float, yaw_deg: float = 0.0) -> np.ndarray:
    """The 4 corners (counter-clockwise) of a sx × sy rectangle centred at (cx, cy), turned by yaw."""
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    local = np.array([[-sx, -sy], [sx, -sy], [sx, sy], [-sx, sy]]) / 2
    return local @ np.array([[c, s], [-s, c]]) + (cx, cy)


def _axes(poly: np.ndarray) -> np.ndarray:
    """Unit normals of the polygon's edges (the candidate separating axes)."""
    edges = np.roll(poly, -1, axis=0) - poly
    normals = np.column_stack([-edges[:, 1], edges[:, 0]])
    return normals / np.linalg.norm(normals, axis=1)[:, None]


def separated(a: np.ndarray, b: np.ndarray, gap: float = 0.0) -> bool:
    """True when the convex polygons a and b are at least `gap` apart along one of their edge
    normals (separating axes): then their true distance is at least `gap` too."""
    for axis in np.vstack([_axes(a), _axes(b)]):
        pa, pb = a @ axis, b @ axis
        if pa.min() - pb.max() >= gap or pb.min() - pa.max() >= gap:
            return True
    return False


def point_polygon_distance(p: np.ndarray, poly: np.ndarray) -> float:
    """Distance from point p to the convex polygon (0 inside)."""
    p = np.asarray(p, float)
    # inside: on the inner side of every edge of the counter-clockwise polygon
    edges = np.roll(poly, -1, axis=0) - poly
    cross = edges[:, 0] * (p[1] - poly[:, 1]) - edges[:, 1] * (p[0] - poly[:, 0])
    if (cross >= 0).all():
        return 0.0
    best = math.inf
    for k in range(len(poly)):
        a, e = poly[k], edges[k]
        t = float(np.clip((p - a) @ e / (e @ e), 0.0, 1.0))
        best = min(best, float(np.linalg.norm(p - (a + t * e))))
    return best


# ------------------------------------------------------------------------------ the builder
class _Room:
    def __init__(self, seed: int):
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.boxes: list[dict] = []
        self.footprints: list[np.ndarray] = []
        self.holes: list[tuple[float, float, float, float]] = []
        self.contents: dict[str, int] = {}

    def u(self, lo: float, hi: float) -> float:
        return float(self.rng.uniform(lo, hi))

    def box(self, name, center, size, label, **extra) -> None:
        b = {"name": name, "center": [_r(v) for v in center], "size": [_r(v) for v in size], "label": label}
        b.update(extra)
        self.boxes.append(b)

    def count(self, what: str) -> int:
        self.contents[what] = self.contents.get(what, 0) + 1
        return self.contents[what] - 1

    def fits(self, polys: list[np.ndarray], wall_margin: float = WALL_MARGIN,
             against: str | None = None) -> bool:
        """Inside the room (wall_margin from every wall, AGAINST_WALL from the wall `against`),
        GAP from every footprint placed, ROBOT_CLEARANCE from the robot."""
        lo = {"w": wall_margin, "s": wall_margin}
        hi = {"e": wall_margin, "n": wall_margin}
        if against in lo:
            lo[against] = AGAINST_WALL
        if against in hi:
            hi[against] = AGAINST_WALL
        for p in polys:
            if (p[:, 0].min() < lo["w"] - 1e-9 or p[:, 1].min() < lo["s"] - 1e-9 or
                    p[:, 0].max() > self.W - hi["e"] + 1e-9 or p[:, 1].max() > self.D - hi["n"] + 1e-9):
                return False
            if point_polygon_distance(self.robot_xy, p) < ROBOT_CLEARANCE:
                return False
            if not all(separated(p, q, GAP) for q in self.footprints):
                return False
        return True

    def reserve(self, polys: list[np.ndarray]) -> None:
        self.footprints.extend(polys)

    def random_spot(self, sx: float, sy: float, yaw: float = 0.0, margin: float = WALL_MARGIN):
        cx = self.u(margin + sx / 2, self.W - margin - sx / 2) if self.W - 2 * margin > sx else self.W / 2
        cy = self.u(margin + sy / 2, self.D - margin - sy / 2) if self.D - 2 * margin > sy else self.D / 2
        return cx, cy, rect(cx, cy, sx, sy, yaw)

    def against_wall(self, width: float, depth: float):
        """A width × depth footprint with its back against a random wall: (centre x, y, the wall,
        the yaw that turns the thing's local +y (its front) into the room, the footprint)."""
        wall = ["s", "n", "w", "e"][int(self.rng.integers(4))]
        if wall in "sn":
            cx = self.u(WALL_MARGIN + width / 2, self.W - WALL_MARGIN - width / 2)
            cy = AGAINST_WALL + depth / 2 if wall == "s" else self.D - AGAINST_WALL - depth / 2
            return cx, cy, wall, 0.0, rect(cx, cy, width, depth)
        cy = self.u(WALL_MARGIN + width / 2, self.D - WALL_MARGIN - width / 2)
        cx = AGAINST_WALL + depth / 2 if wall == "w" else self.W - AGAINST_WALL - depth / 2
        return cx, cy, wall, 90.0, rect(cx, cy, depth, width)


def _r(v: float, nd: int = 4) -> float:
    out = round(float(v), nd)
    return 0.0 if out == 0 else out  # no "-0.0" in the file


def _choose_robot(room: _Room) -> None:
    """Of 24 random poses, the one whose fan (±VIEW_HALF_ANGLE about the heading) holds the most
    floor within VIEW_RANGE (floor sampled every 0.25 m)."""
    gx, gy = np.meshgrid(np.arange(0.125, room.W, 0.25), np.arange(0.125, room.D, 0.25))
    floor = np.column_stack([gx.ravel(), gy.ravel()])
    best = None
    for _ in range(24):
        x = room.u(ROBOT_WALL, room.W - ROBOT_WALL)
        y = room.u(ROBOT_WALL, room.D - ROBOT_WALL)
        theta = room.u(-180.0, 180.0)
        d = floor - (x, y)
        dist = np.hypot(d[:, 0], d[:, 1])
        bearing = np.degrees(np.arctan2(d[:, 1], d[:, 0])) - theta
        bearing = (bearing + 180.0) % 360.0 - 180.0
        score = float(np.mean((dist <= VIEW_RANGE) & (np.abs(bearing) <= VIEW_HALF_ANGLE)))
        if best is None or score > best[0]:
            best = (score, x, y, theta)
    room.view_score, x, y, theta = best
    room.robot_xy = np.array([_r(x, 3), _r(y, 3)])
    room.theta = _r(theta, 3)


# ------------------------------------------------------------------------------ the things
def _pit(room: _Room) -> bool:
    sx, sy, depth = room.u(0.6, 1.2), room.u(0.6, 1.2), room.u(0.3, 0.6)
    for _ in range(TRIES):
        cx, cy, _ = room.random_spot(sx + 2 * SLAB, sy + 2 * SLAB, margin=0.3)
        outer = rect(cx, cy, sx + 2 * SLAB, sy + 2 * SLAB)
        if room.fits([outer], wall_margin=0.3):
            k = room.count("pit")
            room.reserve([outer])
            # the opening's edges on a millimetre grid, so that the floor slabs around it (and
            # its walls) meet it exactly once the numbers are rounded for the file
            x0, x1, y0, y1 = (_r(v, 3) for v in (cx - sx / 2, cx + sx / 2, cy - sy / 2, cy + sy / 2))
            cx, cy, sx, sy, depth = (x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0, _r(depth, 3)
            room.holes.append((x0, x1, y0, y1))
            room.box(f"pit{k}_bottom", [cx, cy, -depth - SLAB / 2], [sx, sy, SLAB], "floor")
            room.box(f"pit{k}_wall_s", [cx, cy - sy / 2 - SLAB / 2, -depth / 2], [sx, SLAB, depth], "wall")
            room.box(f"pit{k}_wall_n", [cx, cy + sy / 2 + SLAB / 2, -depth / 2], [sx, SLAB, depth], "wall")
            room.box(f"pit{k}_wall_w", [cx - sx / 2 - SLAB / 2, cy, -depth / 2], [SLAB, sy, depth], "wall")
            room.box(f"pit{k}_wall_e", [cx + sx / 2 + SLAB / 2, cy, -depth / 2], [SLAB, sy, depth], "wall")
            return True
    return False


def _ramp_platform(room: _Room) -> bool:
    slope = _r(room.u(5.0, 12.0), 3)
    t = math.radians(slope)
    rise = room.u(0.15, 0.35)
    run = rise / math.tan(t)
    if run > 2.5:                      # a gentle ramp to a high platform would be too long
        run = 2.5
    rise = _r(run * math.tan(t))
    run = rise / math.tan(t)
    px, py = room.u(0.8, 1.5), room.u(0.8, 1.5)     # platform: px along the ramp, py across
    width = room.u(0.7, min(1.2, py))
    offset = room.u(-(py - width) / 2, (py - width) / 2)  # the ramp's place along the platform's side
    heading = 90.0 * int(room.rng.integers(4))            # the direction the ramp rises in
    for _ in range(TRIES):
        # the assembly in its own frame: the ramp's low edge at s = 0, the platform from s = run
        ox, oy = room.u(0.0, room.W), room.u(0.0, room.D)
        c, s = round(math.cos(math.radians(heading))), round(math.sin(math.radians(heading)))

        def world(a, b):  # assembly frame (a along the ramp, b across) -> world
            return ox + c * a - s * b, oy + s * a + c * b

        ramp_c = world(run / 2, offset)
        plat_c = world(run + px / 2, 0.0)
        ramp_fp = rect(*ramp_c, run, width, heading)
        plat_fp = rect(*plat_c, px, py, heading)
        if room.fits([ramp_fp]) and room.fits([plat_fp]):
            k = room.count("ramp")
            room.reserve([ramp_fp, plat_fp])
            if heading % 180 == 0:
                psx, psy = px, py
            else:
                psx, psy = py, px
            room.box(f"platform{k}", [plat_c[0], plat_c[1], rise / 2], [psx, psy, rise], "floor")
            # the ramp slab: its top face rises from z = 0 at the low edge to `rise` at the high one;
            # thickness so that the underside of the high end is below the floor top
            length = run / math.cos(t)
            thick = rise / math.cos(t) + 0.05
            low = np.array([*world(0.0, offset), 0.0])
            up_slope = np.array([c * math.cos(t), s * math.cos(t), math.sin(t)])      # local +x
            normal = np.array([-c * math.sin(t), -s * math.sin(t), math.cos(t)])      # local +z
            centre = low + up_slope * length / 2 - normal * thick / 2
            room.box(f"ramp{k}", centre, [length, width, thick], "floor", rpy_deg=[0.0, -slope, heading])
            return True
    return False


def _shelf(room: _Room) -> bool:
    width, depth = room.u(0.6, 1.2), room.u(0.3, 0.45)
    height = room.u(1.0, min(2.0, room.H - 0.3))
    nboards = int(room.rng.integers(2, 5))
    passage = room.rng.random() < 0.5          # the lowest board high enough to pass under
    lowest = room.u(0.6, 0.8) if passage else room.u(0.1, 0.4)
    side = 0.03
    for _ in range(TRIES):
        cx, cy, wall, yaw, fp = room.against_wall(width, depth)
        if not room.fits([fp], against=wall):
            continue
        k = room.count("shelf")
        room.reserve([fp])
        along = np.array([1.0, 0.0]) if yaw == 0 else np.array([0.0, 1.0])
        for name, sgn in (("a", -1), ("b", 1)):
            p = np.array([cx, cy]) + along * sgn * (width - side) / 2
            size = [side, depth, height] if yaw == 0 else [depth, side, height]
            room.box(f"shelf{k}_side_{name}", [p[0], p[1], height / 2], size, "obstacle")
        inner = width - 2 * side
        tops = np.linspace(lowest, height, nboards) if nboards > 1 else [height]
        for b, top in enumerate(tops):
            size = [inner, depth, 0.03] if yaw == 0 else [depth, inner, 0.03]
            room.box(f"shelf{k}_board{b}", [cx, cy, top - 0.015], size, "table")
        return True
    return False


def _cabinet(room: _Room) -> bool:
    sx, sy = room.u(0.6, 1.2), room.u(0.4, 0.6)
    sz = room.u(1.2, min(2.0, room.H - 0.3))
    yaw = _r(room.u(15.0, 75.0), 3)
    for _ in range(TRIES):
        cx, cy, fp = room.random_spot(max(sx, sy) * 1.42, max(sx, sy) * 1.42)
        fp = rect(cx, cy, sx, sy, yaw)
        if room.fits([fp]):
            k = room.count("cabinet")
            room.reserve([fp])
            room.box(f"cabinet{k}", [cx, cy, sz / 2], [sx, sy, sz], "obstacle", yaw_deg=yaw)
            return True
    return False


def _table(room: _Room) -> bool:
    sx, sy = room.u(0.8, 1.8), room.u(0.6, 1.0)
    top = room.u(0.6, 0.9)
    under = room.rng.random() < 0.75
    usx, usy = room.u(0.25, min(0.5, sx - 0.3)), room.u(0.25, min(0.5, sy - 0.3))
    uh = room.u(0.15, top - 0.03 - 0.15)
    ux, uy = room.u(-(sx - 0.2 - usx) / 2, (sx - 0.2 - usx) / 2), room.u(-(sy - 0.2 - usy) / 2, (sy - 0.2 - usy) / 2)
    for _ in range(TRIES):
        cx, cy, fp = room.random_spot(sx, sy)
        if not room.fits([fp]):
            continue
        k = room.count("table")
        room.reserve([fp])
        room.box(f"table{k}_top", [cx, cy, top - 0.015], [sx, sy, 0.03], "table")
        leg = top - 0.03
        for n, (a, b) in enumerate(((-1, -1), (1, -1), (-1, 1), (1, 1))):
            room.box(f"table{k}_leg{n}", [cx + a * (sx / 2 - 0.025), cy + b * (sy / 2 - 0.025), leg / 2],
                     [0.05, 0.05, leg], "obstacle")
        if under:  # inside the legs (0.1 m from the top's edges), at least 0.15 m below the top
            room.box(f"table{k}_under", [cx + ux, cy + uy, uh / 2], [usx, usy, uh], "obstacle")
        return True
    return False


def _desk(room: _Room) -> bool:
    width, depth = room.u(1.2, 1.6), room.u(0.6, 0.8)
    top = room.u(0.6, 0.9)
    panel = 0.03
    for _ in range(TRIES):
        cx, cy, wall, yaw, fp = room.against_wall(width, depth)
        if not room.fits([fp], against=wall):
            continue
        k = room.count("desk")
        room.reserve([fp])
        size = [width, depth, 0.03] if yaw == 0 else [depth, width, 0.03]
        room.box(f"desk{k}_top", [cx, cy, top - 0.015], size, "table")
        along = np.array([1.0, 0.0]) if yaw == 0 else np.array([0.0, 1.0])
        for name, sgn in (("a", -1), ("b", 1)):
            p = np.array([cx, cy]) + along * sgn * (width - panel) / 2
            size = [panel, depth, top - 0.03] if yaw == 0 else [depth, panel, top - 0.03]
            room.box(f"desk{k}_panel_{name}", [p[0], p[1], (top - 0.03) / 2], size, "obstacle")
        return True
    return False


def _box(room: _Room) -> bool:
    sx, sy, sz = room.u(0.3, 0.6), room.u(0.3, 0.6), room.u(0.2, 0.6)
    for _ in range(TRIES):
        cx, cy, fp = room.random_spot(sx, sy)
        if room.fits([fp]):
            k = room.count("box")
            room.reserve([fp])
            room.box(f"box{k}", [cx, cy, sz / 2], [sx, sy, sz], "obstacle")
            return True
    return False


def _step(room: _Room) -> bool:
    sx, sy = room.u(0.6, 1.5), room.u(0.4, 1.0)
    sz = room.u(0.03, 0.07) if room.rng.random() < 0.5 else room.u(0.14, 0.22)
    for _ in range(TRIES):
        cx, cy, fp = room.random_spot(sx, sy)
        if room.fits([fp]):
            k = room.count("step")
            room.reserve([fp])
            room.box(f"step{k}", [cx, cy, sz / 2], [sx, sy, sz], "obstacle")
            return True
    return False


def _floor_slabs(room: _Room) -> list[dict]:
    """The floor x 0…W, y 0…D as boxes leaving the pits' openings: strips between the openings'
    x edges, each cut where an opening crosses it."""
    xs = sorted({0.0, room.W} | {v for h in room.holes for v in h[:2]})
    out = []
    for xa, xb in zip(xs[:-1], xs[1:]):
        cuts = sorted((h[2], h[3]) for h in room.holes if h[0] < xb - 1e-9 and h[1] > xa + 1e-9)
        y = 0.0
        for ya, yb in cuts + [(room.D, room.D)]:
            if ya > y + 1e-9:
                out.append({"name": f"floor_{_r(xa, 3)}_{_r(y, 3)}",
                            "center": [_r((xa + xb) / 2), _r((y + ya) / 2), -SLAB / 2],
                            "size": [_r(xb - xa), _r(ya - y), SLAB], "label": "floor"})
            y = max(y, yb)
    return out


def generate(seed: int) -> dict:
    """The scene of random room `seed` (a dict in the scene format)."""
    room = _Room(int(seed))
    room.W = _r(room.u(*ROOM_X), 2)
    room.D = _r(room.u(*ROOM_Y), 2)
    room.H = _r(room.u(*CEILING), 2)
    h0 = _r(room.u(*H0), 3)
    _choose_robot(room)
    area = room.W * room.D
    # the big and the wall-bound things first, then the small ones, so that a crowded small room
    # loses a box rather than its pit or its ramp
    for _ in range(1 if area < 45 or room.rng.random() < 0.5 else 2):
        _pit(room)
    if room.rng.random() < 0.8:
        _ramp_platform(room)
    for _ in range(int(room.rng.integers(1, 3))):
        _shelf(room)
    _cabinet(room)
    for _ in range(int(room.rng.integers(1, 3))):
        _table(room)
    if room.rng.random() < 0.5:
        _desk(room)
    for _ in range(int(room.rng.integers(1, 4))):
        _box(room)
    if room.rng.random() < 0.6:
        _step(room)

    W, D, H = room.W, room.D, room.H
    shell = _floor_slabs(room) + [
        {"name": "ceiling", "center": [_r(W / 2), _r(D / 2), _r(H + SLAB / 2)], "size": [W, D, SLAB],
         "label": "ceiling"},
        {"name": "wall_south", "center": [_r(W / 2), -SLAB / 2, _r(H / 2)], "size": [_r(W + 2 * SLAB), SLAB, H],
         "label": "wall"},
        {"name": "wall_north", "center": [_r(W / 2), _r(D + SLAB / 2), _r(H / 2)],
         "size": [_r(W + 2 * SLAB), SLAB, H], "label": "wall"},
        {"name": "wall_west", "center": [-SLAB / 2, _r(D / 2), _r(H / 2)], "size": [SLAB, D, H], "label": "wall"},
        {"name": "wall_east", "center": [_r(W + SLAB / 2), _r(D / 2), _r(H / 2)], "size": [SLAB, D, H],
         "label": "wall"},
    ]
    things = ", ".join(f"{k} {n}" for k, n in room.contents.items())
    return {
        "name": f"room-{seed}",
        "description": f"random room {seed} (tiltmap rooms, generator {GENERATOR_VERSION}): "
                       f"{W} x {D} m, ceiling {H} m; {things}",
        "units": "m",
        "generator": {"tool": "tiltmap rooms", "version": GENERATOR_VERSION, "seed": int(seed),
                      "view_score": _r(room.view_score, 3)},
        "robot": {"x": float(room.robot_xy[0]), "y": float(room.robot_xy[1]), "theta_deg": room.theta},
        "mount": {"h0": h0},
        "boxes": shell + room.boxes,
    }


def dumps(scene: dict) -> str:
    """The scene as text in office.json's layout: one box per line."""
    head = {k: v for k, v in scene.items() if k != "boxes"}
    lines = ["{"]
    lines += [f" {json.dumps(k)}: {json.dumps(v)}," for k, v in head.items()]
    lines.append(' "boxes": [')
    lines.append(",\n".join("  " + json.dumps(b) for b in scene["boxes"]))
    lines += [" ]", "}"]
    return "\n".join(lines) + "\n"


def write(seed: int, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(dumps(generate(seed)))
    return path
