"""Judges of a run against its scene: offline, from the files a run leaves (docs/design.md §8) and
the scene's geometry alone, never from the stages under test.

What is true comes from the scene (tiltmap.scene: ray casting, faces, distances, vertical
intervals; tiltmap.truth_grid: the navigation class of a cell).  What was hit, for the map, planes
and grid judges: the points of points.npz themselves, each on the true face nearest to it (within
5 cm), and the true height of that face under it: each stage after sync is judged on the input it
got, wherever sync put a point (`judge_run(rays="truth")` takes the ends of SIM_TRUTH's rays
instead, sync's errors then counting too).  Ray casting points.npz's rays was the other choice;
it moves a far floor hit by centimetres along the floor for every milliradian sync's tilt is off,
out of the cell the map holds the point in.  The points themselves are judged beam by beam
against SIM_TRUTH: the simulator's own origin, direction and range of every beam (nbeams > 0),
matched to a point by its scan and its reading's time.
Each judge returns a dataclass of numbers (and the lists that explain them), never a bare bool.

- `mls_coverage`: of the (cell, face) pairs where a beam hit a true upward-facing face (normal
  within 20° of +z: floors, tops, ramps), the share whose cell holds a block reaching within 3 cm
  of the true height there (the face's mean height under those hits).
- `spurious_blocks`: blocks whose bottom, middle or top lies farther than max(5 cm, 2.5σ) from
  every true surface (σ of the range noise at the block's distance; noise-scale 0: 5 cm).
- `judge_planes`: every true face of which beams hit at least 0.4 m² (the distinct 5 × 5 cm
  squares of the face holding a hit) must be matched by a plane within 2° and 2 cm whose extent
  overlaps the face; a plane that matches no face at all is false.
- `judge_grid`: per-class precision and recall (free, obstacle, negative) on the cells whose class
  the sweep could observe (truth_grid's rules), leaving out cells within max(5 cm, 2σ) of a class
  boundary; cells unknown in the truth never count, agreement or not.  Two truths: `floor` is
  truth_grid's (ground within step_height of z = 0, as projection2d defines it today);
  `reachable` also makes free what the robot reaches from its position, cell to neighbouring cell,
  standing heights never more than step_height apart (a ramp and the platform at its top; there
  is no slope limit: the rooms' ramps are 5–12°).
- `points_per_beam`: RMS, p99 and max of the distance between each point and its beam's true hit
  (SIM_TRUTH), by range band 0–1.5, 1.5–3, 3–4.5 m (and beyond).
`checks` puts every figure beside its target (and, where a stage is known to fall short today,
beside today's level and why), `format_table` prints them, `figure_lines` gives bench lines.
"""
from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import mls_io, paths
from . import truth_grid as tg
from ..nav_io import FREE, NEGATIVE, OBSTACLE, read_nav_files
from ..rooms import separated
from ..scene import MAX_RANGE_M, MIN_RANGE_M, STEPS_PER_REV, Scene, sigma_of_range

# Targets (the issue's): figures beside them in every table
POINTS_RMS_MM = 3.0
POINTS_P99_MM = 10.0
POINTS_BANDS = ((0.0, 1.5), (1.5, 3.0), (3.0, 4.5))
COVERAGE_TOL_M = 0.03
COVERAGE_TARGET = 0.98
SPURIOUS_TARGET = 0.005
PLANE_MIN_AREA_M2 = 0.4
PLANE_ANGLE_DEG = 2.0
PLANE_OFFSET_M = 0.02
GRID_TARGET = 0.95          # per-class precision and recall
UPWARD_COS = math.cos(math.radians(20.0))
FACE_BIN_M = 0.05           # the squares a face's hit area is counted in


# ======================================================================== what a run left
@dataclass
class Run:
    out: Path
    scene: Scene
    points: dict                 # points.npz arrays
    blocks: dict                 # blocks.csv columns, plus `bottom`
    cell_size: float
    origin: tuple[float, float]  # the MLS grid's origin (m)
    planes: list[dict]
    grid: dict                   # classes[iy, ix], resolution, origin, robot_size, step_height
    noise_scale: float
    log: Path


def mls_geometry(log: Path) -> tuple[float, tuple[float, float]]:
    """(cell size, grid origin) of the map, from the last MLS_SNAPSHOT in the run's log (they are
    the same in every snapshot of a run)."""
    from tiltmap_lcm import mls_snapshot_t

    from ..lcmlog import events
    from ..snapshot import decode_snapshot
    last = None
    for e in events(log, {"MLS_SNAPSHOT"}):
        last = e.data
    if last is None:
        raise ValueError(f"{log}: no MLS_SNAPSHOT")
    body = decode_snapshot(mls_snapshot_t.decode(last))
    return float(body.cell_size_m), (float(body.origin_x_m), float(body.origin_y_m))


def load_run(out: str | Path, scene: Scene | str | Path | None = None) -> Run:
    """A run's output folder; the scene defaults to the one its summary.json names."""
    out = Path(out)
    summary = json.loads((out / "summary.json").read_text())
    if scene is None:
        scene = summary["parameters"]["scene"]
    if not isinstance(scene, Scene):
        scene = Scene.load(scene)
    pts = dict(np.load(out / "points.npz"))
    cs, origin = mls_geometry(out / "bus.lcmlog")
    return Run(out, scene, pts, mls_io.read_blocks_csv(out / "blocks.csv"), cs, origin,
               json.loads((out / "planes.json").read_text()), read_nav_files(out),
               float(summary["parameters"].get("noise_scale", 1.0)), out / "bus.lcmlog")


# ======================================================================== true hits
@dataclass
class Hits:
    """The true end of each beam that returned: origin, unit direction, range, hit point, the box
    and the face (index into scene.faces()) it ended on."""
    origin: np.ndarray
    direction: np.ndarray
    range: np.ndarray
    point: np.ndarray
    box: np.ndarray
    face: np.ndarray
    source: str


def face_of_hits(scene: Scene, points: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Index into scene.faces() (all boxes: 6 per box, axis-major, − then +) of the face of `box`
    that each point lies on: the axis where the point is closest to the box's boundary."""
    out = np.full(len(points), -1, dtype=np.int64)
    for k in np.unique(box[box >= 0]):
        m = box == k
        b = scene.boxes[k]
        local = b.to_local(points[m])
        axis = np.argmin(b.half - np.abs(local), axis=1)
        sign = np.take_along_axis(local, axis[:, None], axis=1)[:, 0] > 0
        out[m] = 6 * k + 2 * axis + sign
    return out


def cast(scene: Scene, origins: np.ndarray, dirs: np.ndarray, source: str, chunk: int = 4096) -> Hits:
    """Ray-casts unit rays in the scene (all boxes); keeps those ending within the URG's range."""
    r = np.empty(len(origins))
    box = np.empty(len(origins), dtype=np.int64)
    for a in range(0, len(origins), chunk):
        r[a:a + chunk], box[a:a + chunk] = scene.raycast(origins[a:a + chunk], dirs[a:a + chunk],
                                                         None, math.inf, return_box=True)
    ok = np.isfinite(r) & (r >= MIN_RANGE_M) & (r <= MAX_RANGE_M)
    return hits_of(scene, origins[ok], dirs[ok], r[ok], box[ok], source)


def hits_of(scene: Scene, origins, dirs, ranges, box, source: str) -> Hits:
    """Hits at origin + range · direction on the given boxes."""
    p = origins + dirs * ranges[:, None]
    return Hits(origins, dirs, ranges, p, box, face_of_hits(scene, p, box), source)


def hits_from_points(scene: Scene, points: dict, max_distance: float = 0.05) -> Hits:
    """The points themselves as what was hit, each on the true face nearest to it (points farther
    than max_distance from every surface are left out).  A point is where the map put it, so the
    map is judged on the input it got; ray casting sync's rays instead would move a far floor hit
    by centimetres along the floor for a milliradian of tilt error."""
    o = np.asarray(points["origin"], float)
    p = np.asarray(points["xyz"], float)
    dist, box = scene.distance_to_surfaces(p, return_box=True)
    ok = dist <= max_distance
    o, p, box = o[ok], p[ok], box[ok]
    d = p - o
    r = np.linalg.norm(d, axis=1)
    return Hits(o, d / r[:, None], r, p, box, face_of_hits(scene, p, box),
                "points.npz, each point on its nearest true face")


def hits_from_truth(scene: Scene, beams: "TruthBeams") -> Hits:
    """The ends of SIM_TRUTH's beams that returned within the URG's range, on their surfaces."""
    ok = np.isfinite(beams.range) & (beams.range >= MIN_RANGE_M) & (beams.range <= MAX_RANGE_M)
    box = beams.surface[ok].astype(np.int64)
    # a beam whose surface id the scene does not have (another scene?) is found again by ray casting
    bad = (box < 0) | (box >= len(scene.boxes))
    if bad.any():
        _, again = scene.raycast(beams.origin[ok][bad], beams.direction[ok][bad], None, math.inf, return_box=True)
        box[bad] = again
    return hits_of(scene, beams.origin[ok], beams.direction[ok], beams.range[ok], box,
                   "SIM_TRUTH per-beam rays")


# ======================================================================== MLS coverage
@dataclass
class Coverage:
    pairs: int                   # (cell, upward face) pairs hit
    covered: int
    fraction: float
    missed: list = field(default_factory=list)   # (i, j, true z, box name)

    def missed_by_box(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for *_, name in self.missed:
            out[name] = out.get(name, 0) + 1
        return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def blocks_by_cell(blocks: dict) -> dict[tuple[int, int], np.ndarray]:
    order = np.lexsort((blocks["j"], blocks["i"]))
    i, j = blocks["i"][order], blocks["j"][order]
    start = np.flatnonzero(np.r_[True, (i[1:] != i[:-1]) | (j[1:] != j[:-1])])
    end = np.r_[start[1:], len(order)]
    return {(int(i[a]), int(j[a])): order[a:b] for a, b in zip(start, end)}


def mls_coverage(scene: Scene, hits: Hits, blocks: dict, cell_size: float, origin: tuple[float, float],
                 tol: float = COVERAGE_TOL_M) -> Coverage:
    faces = scene.faces()
    normals_z = np.array([f.normal[2] for f in faces])
    up = (hits.face >= 0) & (normals_z[np.maximum(hits.face, 0)] > UPWARD_COS)
    p = hits.point[up] - 1e-4 * hits.direction[up]    # the map's cell of a hit: a hair toward the sensor
    i = np.floor((p[:, 0] - origin[0]) / cell_size).astype(np.int64)
    j = np.floor((p[:, 1] - origin[1]) / cell_size).astype(np.int64)
    f = hits.face[up]
    # the face's height under each hit (the hit itself may be off it by sync's error)
    nrm = np.array([faces[k].normal for k in f]).reshape(-1, 3)
    off = np.array([faces[k].offset for k in f])
    q = hits.point[up]
    z = (off - nrm[:, 0] * q[:, 0] - nrm[:, 1] * q[:, 1]) / nrm[:, 2]
    key = np.column_stack([i, j, f])
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.ravel()
    zsum = np.bincount(inv, weights=z, minlength=len(uniq))
    zmean = zsum / np.bincount(inv, minlength=len(uniq))
    cells = blocks_by_cell(blocks)
    bottom, top = blocks["bottom"], blocks["z"]
    covered = 0
    missed = []
    for (a, b, face), zt in zip(uniq.tolist(), zmean.tolist()):
        ks = cells.get((a, b))
        if ks is not None and np.any((bottom[ks] - tol <= zt) & (zt <= top[ks] + tol)):
            covered += 1
        else:
            missed.append((a, b, round(zt, 4), faces[face].box))
    n = len(uniq)
    return Coverage(n, covered, covered / n if n else float("nan"), missed)


# ======================================================================== spurious blocks
@dataclass
class Spurious:
    blocks: int
    spurious: int
    fraction: float
    tol_min_m: float
    worst: list = field(default_factory=list)    # (x, y, bottom, top, distance) of the worst ones


def sensor_position(scene: Scene) -> np.ndarray:
    return np.array([scene.robot[0], scene.robot[1], scene.h0 + 0.1])


def block_surface_distance(scene: Scene, blocks: dict) -> np.ndarray:
    """Each block's distance to the nearest true surface: the worst of its bottom, middle and top
    (a vertical block must lie along a surface over its whole span)."""
    xy = np.column_stack([blocks["x"], blocks["y"]])
    worst = np.zeros(len(xy))
    for zz in (blocks["bottom"], 0.5 * (blocks["bottom"] + blocks["z"]), blocks["z"]):
        worst = np.maximum(worst, scene.distance_to_surfaces(np.column_stack([xy, zz])))
    return worst


def spurious_blocks(scene: Scene, blocks: dict, noise_scale: float) -> Spurious:
    n = len(blocks["x"])
    if n == 0:
        return Spurious(0, 0, float("nan"), 0.05)
    dist = block_surface_distance(scene, blocks)
    rng = np.linalg.norm(np.column_stack([blocks["x"], blocks["y"], blocks["z"]]) - sensor_position(scene), axis=1)
    tol = np.maximum(0.05, 2.5 * noise_scale * sigma_of_range(rng))
    bad = dist > tol
    order = np.argsort(-dist)[: min(10, int(bad.sum()))]
    worst = [(round(float(blocks["x"][k]), 3), round(float(blocks["y"][k]), 3), round(float(blocks["bottom"][k]), 3),
              round(float(blocks["z"][k]), 3), round(float(dist[k]), 3)) for k in order]
    return Spurious(n, int(bad.sum()), float(bad.mean()), float(tol.min()), worst)


# ======================================================================== planes
@dataclass
class FaceResult:
    box: str
    normal: list
    area_m2: float               # hit area (distinct 5 cm squares with a hit)
    blocks: int                  # the map's blocks standing for it (planes_io.face_block_counts)
    axis_distance_m: float       # of the face's plane from the tilt axis (the planes stage's fan test)
    plane: int | None            # the matching plane's id
    angle_deg: float | None
    offset_m: float | None
    nearest: str | None = None   # when missed: the closest plane in angle and offset (why it missed)

    def supported_today(self, rules: "PlanesRules") -> bool:
        """What the planes stage can find today: min_inliers blocks, and a plane not refused as a
        scan line's fan (passing within fan_distance of the tilt axis)."""
        return self.blocks >= rules.min_inliers and self.axis_distance_m >= rules.fan_distance_m


@dataclass
class PlanesRules:
    """The planes stage's own limits (services/planes/planes.toml), to tell today's level."""
    min_inliers: int
    fan_distance_m: float


def planes_rules() -> PlanesRules:
    cfg = tomllib.loads((paths.REPO / "services" / "planes" / "planes.toml").read_text())["planes"]
    return PlanesRules(int(cfg["min_inliers"]), float(cfg["fan_distance"]) / 1000.0)


@dataclass
class PlanesJudgement:
    faces: list[FaceResult]      # every face hit over PLANE_MIN_AREA_M2
    false: list[int]             # ids of planes matching no true face
    planes: int
    rules: PlanesRules
    false_at_slopes: list[int] = field(default_factory=list)   # of them, those lying at a ramp

    @property
    def missed(self) -> list[FaceResult]:
        return [f for f in self.faces if f.plane is None]

    @property
    def found(self) -> list[FaceResult]:
        return [f for f in self.faces if f.plane is not None]

    @property
    def supported(self) -> list[FaceResult]:
        return [f for f in self.faces if f.supported_today(self.rules)]


def _overlaps(plane: dict, face, margin: float = 0.05) -> bool:
    """Does the plane's extent rectangle overlap the face's rectangle (within margin)?  Both in the
    plane's own (u, v) coordinates; they are within 2° of each other when this is asked."""
    e = plane["extent"]
    point = np.asarray(plane["point"], float)
    au, av = np.asarray(e["axis_u"], float), np.asarray(e["axis_v"], float)
    ext = np.array([[e["min_u"], e["min_v"]], [e["max_u"], e["min_v"]], [e["max_u"], e["max_v"]],
                    [e["min_u"], e["max_v"]]])
    corners = [face.center + su * face.half_u * face.axis_u + sv * face.half_v * face.axis_v
               for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    poly = np.array([[(c - point) @ au, (c - point) @ av] for c in corners])
    return not separated(ext, poly, margin)


def plane_matches(plane: dict, face, max_angle_deg: float = PLANE_ANGLE_DEG,
                  max_offset_m: float = PLANE_OFFSET_M) -> tuple[bool, float, float]:
    from ..planes_io import plane_face_errors
    angle, offset = plane_face_errors(plane, face)
    return (angle <= max_angle_deg and offset <= max_offset_m and _overlaps(plane, face)), angle, offset


def face_hit_areas(scene: Scene, hits: Hits) -> dict[int, float]:
    """Face index -> hit area (m²): distinct FACE_BIN_M squares of the face (in its own u, v) that
    hold a beam's end."""
    faces = scene.faces()
    out = {}
    for fi in np.unique(hits.face[hits.face >= 0]):
        f = faces[fi]
        d = hits.point[hits.face == fi] - f.center
        u = np.floor((d @ f.axis_u + f.half_u) / FACE_BIN_M).astype(np.int64)
        v = np.floor((d @ f.axis_v + f.half_v) / FACE_BIN_M).astype(np.int64)
        out[int(fi)] = len(np.unique(u * 100003 + v)) * FACE_BIN_M ** 2
    return out


def judge_planes(scene: Scene, hits: Hits, planes: list[dict], blocks: dict | None = None,
                 cell_size: float = 0.05, origin: tuple[float, float] = (0.0, 0.0),
                 min_area_m2: float = PLANE_MIN_AREA_M2, rules: PlanesRules | None = None) -> PlanesJudgement:
    faces = scene.faces()
    rules = rules or planes_rules()
    support = {}
    if blocks is not None and len(blocks["x"]):
        from ..planes_io import face_block_counts
        cols = dict(blocks, cell_size=cell_size, origin=origin)
        support = {k: n for k, (_, n) in enumerate(face_block_counts(scene, cols))}
    axis = np.array([scene.robot[0], scene.robot[1], scene.h0])
    results = []
    for fi, area in sorted(face_hit_areas(scene, hits).items()):
        if area < min_area_m2:
            continue
        f = faces[fi]
        best = None
        for p in planes:
            ok, angle, offset = plane_matches(p, f)
            if ok and (best is None or len(p["inliers"]) > len(best[0]["inliers"])):
                best = (p, angle, offset)
        nearest = None
        if best is None and planes:
            from ..planes_io import plane_face_errors
            errs = [(plane_face_errors(p, f), p) for p in planes]
            (angle, offset), p = min(errs, key=lambda e: e[0][0] / PLANE_ANGLE_DEG + e[0][1] / PLANE_OFFSET_M)
            nearest = (f"plane {p['id']}: {angle:.2f} deg, {100 * offset:.1f} cm, {len(p['inliers'])} inliers, "
                       f"{'overlaps' if _overlaps(p, f) else 'elsewhere'}")
        results.append(FaceResult(f.box, [round(float(v), 3) for v in f.normal], round(area, 3),
                                  support.get(fi, 0), round(abs(float(f.normal @ axis) - f.offset), 3),
                                  best[0]["id"] if best else None,
                                  round(best[1], 3) if best else None, round(best[2], 4) if best else None,
                                  nearest))
    false = [p["id"] for p in planes if not any(plane_matches(p, f)[0] for f in faces)]
    at_slopes = []
    if blocks is not None and len(blocks["x"]):
        centres = np.column_stack([blocks["x"], blocks["y"], blocks["z"] - 0.5 * blocks["height"]])
        by_id = {p["id"]: p for p in planes}
        for pid in false:
            idx = np.asarray(by_id[pid]["inliers"], dtype=np.int64)
            idx = idx[(idx >= 0) & (idx < len(centres))]
            if len(idx) and at_slope(scene, centres[idx]).mean() >= 0.5:
                at_slopes.append(pid)
    return PlanesJudgement(results, false, len(planes), rules, at_slopes)


def at_slope(scene: Scene, points: np.ndarray, within: float = 0.05) -> np.ndarray:
    """Points within `within` of a sloped upward face (a ramp's top: 1°..20° from horizontal)."""
    out = np.zeros(len(points), dtype=bool)
    for f in scene.faces():
        if UPWARD_COS < f.normal[2] < math.cos(math.radians(1.0)):
            out |= (np.abs(points @ f.normal - f.offset) <= within) & f.contains(points, tol=within)
    return out


# ======================================================================== the grid
@dataclass
class GridJudgement:
    scores: dict[str, tg.ClassScore]  # free, obstacle, negative; and climbed (free's recall where
                                      # the ground is above step_height: up ramps, on the platforms)
    judged: int                  # cells with a known truth away from boundaries
    excluded: int                # known cells left out as near a boundary
    confusion: np.ndarray        # 4x4 on the judged cells, rows truth, columns grid
    wrong: list[str] = field(default_factory=list)  # where the misclassified cells lie (wrong_places)


CLASS_NAMES = ("unknown", "free", "obstacle", "negative")


def wrong_places(truth: np.ndarray, got: np.ndarray, judged: np.ndarray, geom: "tg.GridGeometry",
                 largest: int = 4) -> list[str]:
    """The largest groups (8-connected) of judged cells of one true class given another, each as
    'N truth->grid cells around (x, y) m, x0..x1 x y0..y1': where to look when a figure falls short."""
    out = []
    for t in (FREE, OBSTACLE, NEGATIVE):
        for g in range(4):
            if g == t:
                continue
            mask = judged & (truth == t) & (got == g)
            if not mask.any():
                continue
            todo = set(zip(*np.nonzero(mask)))
            groups = []
            while todo:
                stack = [todo.pop()]
                cells = []
                while stack:
                    y, x = stack.pop()
                    cells.append((y, x))
                    for dy in (-1, 0, 1):
                        for dx in (-1, 0, 1):
                            if (y + dy, x + dx) in todo:
                                todo.remove((y + dy, x + dx))
                                stack.append((y + dy, x + dx))
                groups.append(np.array(cells))
            for c in sorted(groups, key=len, reverse=True)[:largest]:
                if len(c) < 3:
                    break
                xs = geom.x_min + (c[:, 1] + 0.5) * geom.resolution
                ys = geom.y_min + (c[:, 0] + 0.5) * geom.resolution
                out.append(f"{len(c)} {CLASS_NAMES[t]}->{CLASS_NAMES[g]} around ({xs.mean():.2f}, {ys.mean():.2f}) m, "
                           f"x {xs.min():.2f}..{xs.max():.2f}, y {ys.min():.2f}..{ys.max():.2f}")
    return out


def judge_grid(scene: Scene, hits: Hits, grid: dict, noise_scale: float) -> GridJudgement:
    """The run's grid against truth_grid's reachable truth (the ground the robot reaches from its
    position, the band over each cell's own ground), on the cells whose class the hits could
    observe, at least max(5 cm, 2σ) from a class boundary."""
    classes = np.asarray(grid["classes"])
    geom = tg.GridGeometry(grid["origin"][0], grid["origin"][1], grid["resolution"], classes.shape[1], classes.shape[0])
    obs = tg.observe([{"points": hits.point, "origins": hits.origin}], geom)
    truth = tg.reachable_truth(scene, geom, obs, grid["robot_size"], grid["step_height"], noise_scale=noise_scale)
    score = truth.judge(classes)
    scores = dict(score.scores)
    judged = (truth.classes == FREE) & ~truth.near_boundary
    with np.errstate(invalid="ignore"):
        climbed = judged & (truth.ground > truth.robot_ground + grid["step_height"])
    n, correct = int(climbed.sum()), int((climbed & (classes == FREE)).sum())
    scores["climbed"] = tg.ClassScore(n, correct, correct)
    wrong = wrong_places(truth.classes, classes, (truth.classes != tg.UNKNOWN) & ~truth.near_boundary, geom)
    return GridJudgement(scores, score.judged, score.excluded, score.confusion, wrong)


# ======================================================================== points per beam
@dataclass
class TruthBeams:
    """The SIM_TRUTH beams of the scans that became POINTS, one row per beam."""
    origin: np.ndarray
    direction: np.ndarray
    range: np.ndarray
    surface: np.ndarray


@dataclass
class Band:
    lo: float
    hi: float
    n: int
    rms_mm: float
    p99_mm: float
    max_mm: float


@dataclass
class PointsPerBeam:
    available: bool              # SIM_TRUTH carried per-beam rays for the scans of the points
    points: int
    matched: int                 # points whose beam's truth was found
    bands: list[Band]
    why: str = ""

    def within(self, max_range: float = 4.5) -> list[Band]:
        return [b for b in self.bands if b.hi <= max_range + 1e-9]


def match_truth(clouds: list, scans: list, truths: list):
    """For each POINTS message, its laser scan (by scan_seq = laser_scan_t.seq) and that scan's
    SIM_TRUTH (by device_timestamp_raw, the nearest in scan_start_utime when the 24-bit stamp
    repeats): a list of (cloud, scan, truth or None)."""
    by_seq = {s.seq: s for s in scans}
    by_stamp: dict[int, list] = {}
    for t in truths:
        by_stamp.setdefault(int(t.device_timestamp_raw), []).append(t)
    out = []
    for c in clouds:
        s = by_seq.get(c.scan_seq)
        if s is None:
            out.append((c, None, None))
            continue
        cands = by_stamp.get(int(s.device_timestamp_raw), [])
        t = min(cands, key=lambda t: abs(t.scan_start_utime - s.scan_start_utime)) if cands else None
        out.append((c, s, t))
    return out


def beam_index(cloud, scan, truth) -> np.ndarray:
    """Each point's beam in the truth: its step from dt_s (sync: dt = centre step · period / 1024,
    services/sync/scan_timing.h), minus the truth's first step."""
    dt = np.asarray(cloud.dt_s, dtype=float)
    step = np.rint(dt * STEPS_PER_REV / float(scan.scan_period_s)).astype(np.int64)
    return step - int(truth.first_step)


def points_per_beam(clouds: list, scans: list, truths: list, bands=POINTS_BANDS) -> PointsPerBeam:
    errs, rngs = [], []
    total = matched = 0
    with_beams = 0
    for c, s, t in match_truth(clouds, scans, truths):
        total += c.npoints
        if t is None or t.nbeams <= 0 or c.npoints == 0:
            continue
        with_beams += 1
        k = beam_index(c, s, t)
        ok = (k >= 0) & (k < t.nbeams)
        origin = np.asarray(t.origin, float).reshape(-1, 3)
        direction = np.asarray(t.direction, float).reshape(-1, 3)
        r = np.asarray(t.range_m, float)
        kk = k[ok]
        good = np.isfinite(r[kk])
        kk = kk[good]
        xyz = np.asarray(c.xyz, float).reshape(-1, 3)[ok][good]
        true = origin[kk] + direction[kk] * r[kk, None]
        errs.append(np.linalg.norm(xyz - true, axis=1))
        rngs.append(r[kk])
        matched += len(kk)
    if not with_beams:
        why = ("no SIM_TRUTH messages" if not truths else
               "SIM_TRUTH has no per-beam rays (nbeams = 0)" if all(t.nbeams <= 0 for t in truths) else
               "no POINTS scan matched a SIM_TRUTH scan with beams")
        return PointsPerBeam(False, total, 0, [], why)
    e, r = np.concatenate(errs), np.concatenate(rngs)
    out = []
    for lo, hi in list(bands) + [(bands[-1][1], MAX_RANGE_M)]:
        m = (r >= lo) & (r < hi)
        if m.any():
            x = e[m] * 1000
            out.append(Band(lo, hi, int(m.sum()), float(np.sqrt(np.mean(x ** 2))), float(np.percentile(x, 99)),
                            float(x.max())))
        else:
            out.append(Band(lo, hi, 0, float("nan"), float("nan"), float("nan")))
    return PointsPerBeam(True, total, matched, out)


def read_truth_messages(log: Path):
    """(POINTS clouds, LASER_SCANs, SIM_TRUTHs) of a run's log."""
    from tiltmap_lcm import laser_scan_t, point_cloud_t, sim_scan_truth_t

    from ..lcmlog import events
    types = {"POINTS": point_cloud_t, "LASER_SCAN": laser_scan_t, "SIM_TRUTH": sim_scan_truth_t}
    got = {k: [] for k in types}
    for e in events(log, set(types)):
        got[e.channel].append(types[e.channel].decode(e.data))
    return got["POINTS"], got["LASER_SCAN"], got["SIM_TRUTH"]


def truth_beams(clouds: list, scans: list, truths: list) -> TruthBeams | None:
    """The per-beam truth of the scans that became POINTS, or None when there is none."""
    used, seen = [], set()
    for _, _, t in match_truth(clouds, scans, truths):
        if t is not None and t.nbeams > 0 and id(t) not in seen:
            seen.add(id(t))
            used.append(t)
    if not used:
        return None
    return TruthBeams(np.concatenate([np.asarray(t.origin, float).reshape(-1, 3) for t in used]),
                      np.concatenate([np.asarray(t.direction, float).reshape(-1, 3) for t in used]),
                      np.concatenate([np.asarray(t.range_m, float) for t in used]),
                      np.concatenate([np.asarray(t.surface_id, np.int64) for t in used]))


# ======================================================================== a whole run
@dataclass
class RunJudgement:
    name: str
    scene: Scene
    hits_source: str
    points: PointsPerBeam
    coverage: Coverage
    spurious: Spurious
    planes: PlanesJudgement
    grid: GridJudgement


def judge_run(out: str | Path, scene: Scene | str | Path | None = None, name: str = "",
              rays: str = "points") -> RunJudgement:
    """Every judge on a run's output folder.  `rays`: what was hit for the map, planes and grid
    judges: "points" (points.npz's points, each on its nearest true face: each stage after sync
    judged on the input it got) or "truth" (the ends of SIM_TRUTH's rays where the run has them:
    sync's errors count too).  Points per beam always use SIM_TRUTH."""
    run = load_run(out, scene)
    clouds, scans, truths = read_truth_messages(run.log)
    ppb = points_per_beam(clouds, scans, truths)
    beams = truth_beams(clouds, scans, truths) if ppb.available and rays == "truth" else None
    hits = hits_from_truth(run.scene, beams) if beams is not None else hits_from_points(run.scene, run.points)
    return RunJudgement(
        name or run.scene.name, run.scene, hits.source, ppb,
        mls_coverage(run.scene, hits, run.blocks, run.cell_size, run.origin),
        spurious_blocks(run.scene, run.blocks, run.noise_scale),
        judge_planes(run.scene, hits, run.planes, run.blocks, run.cell_size, run.origin),
        judge_grid(run.scene, hits, run.grid, run.noise_scale))


# ======================================================================== figures and targets
# Why a target is out of reach today; each is asserted at its target by a strict xfail of
# tests/system/test_random_rooms.py, and at today's level by the passing test.
PLANES_SHORT = ("planes counts a face's support in map blocks (min_inliers): a vertical face gives one "
                "block per map column it crosses, so a narrow or turned face (the cabinet, a shelf side, a "
                "pit wall) has 10-40; and it refuses every plane passing within fan_distance of the tilt "
                "axis (a table top near h0) as a scan line's fan")
SLOPE_SHORT = ("planes accepts blocks within epsilon (30 mm) and max_angle (15 deg) of a candidate, so at "
               "the foot of a 5-12 deg ramp a compromise plane through ramp and floor blocks can pass "
               "(now and then: it depends on the candidates drawn)")
SYNC_SHORT = ("sync's tilt at each beam differs from the emulated PTU's (devsim's realistic world: "
              "the controller acts 10 +- 5 ms after a command, and moves by its own stepper physics, "
              "tests/unit/test_ptu_physics.py): the error lies across the scan plane, about 1 mrad "
              "during the sweep and 2-5 mrad while the tilt moves to the sweep's start")
GRID_SHORT = ("projection2d grows the ground over what the sweep saw: a platform whose ramp lies behind it is "
              "not reached (seed 2: 0 of its 36 cells free, 34 called obstacle), a few cells of a shelf and a "
              "step seen a hit or two a cell stay unknown (seed 3: obstacle recall 0.87-0.95 over runs), and "
              "seed 4's negative recall moves with the run (0.94-0.99 in quiet runs, 0.65 in one beside a "
              "benchmark, not looked into yet), and seed 2's free recall did too in one CI run (0.944, 169 "
              "free cells unknown; 0.977-0.984 in four other runs, one of them beside three busy loops)")
GRID_TODAY = 0.85            # negative precision and recall, obstacle recall; seeds 0-4 over three runs: 0.87-1.0
GRID_FREE_TODAY = 0.90       # free recall: seed 2 0.944-0.984 over five runs
GRID_CLIMBED_MIN_CELLS = 20  # the strict target also judges the climbed cells of a small platform
POINTS_RMS_TODAY_MM = 7.0    # seeds 0-4 measure up to 5.6 mm (3-4.5 m)
POINTS_P99_TODAY_MM = 25.0   # and up to 20 mm
GRID_MIN_CELLS = 50          # a class's precision or recall over fewer judged cells is not judged


@dataclass
class Check:
    key: str                     # figure name for bench lines, e.g. "grid_free_recall"
    value: float                 # NaN: not judged (no truth, too few cells)
    target: float
    higher_is_better: bool
    unit: str = "fraction"
    n: int | None = None         # what the value is a share of
    known_short: str = ""        # why the target is out of reach today
    today: float | None = None   # the level asserted today instead of the target (None: another check's)

    def meets(self, level: float | None) -> bool:
        if level is None or math.isnan(self.value):
            return True
        return self.value >= level - 1e-12 if self.higher_is_better else self.value <= level + 1e-12

    @property
    def ok(self) -> bool:
        return self.meets(self.target)

    @property
    def ok_today(self) -> bool:
        return self.meets(self.today if self.known_short else self.target)

    def describe(self) -> str:
        op = ">=" if self.higher_is_better else "<="
        n = f" (n {self.n})" if self.n is not None else ""
        unit = "" if self.unit == "fraction" else f" {self.unit}"
        return f"{self.key} = {_value(self)}{n}, target {op} {self.target:g}{unit}"


def _ratio(num: int, den: int, min_den: int = 1) -> float:
    return num / den if den >= min_den and den > 0 else float("nan")


def checks(j: RunJudgement) -> list[Check]:
    """Every figure of a run beside its target (and today's level where the target is known to be
    out of reach)."""
    out = []
    if j.points.available:
        for b in j.points.within(POINTS_BANDS[-1][1]):
            band = f"{b.lo:g}-{b.hi:g}m"
            out.append(Check(f"points_{band}_rms", b.rms_mm, POINTS_RMS_MM, False, "mm", b.n,
                             SYNC_SHORT, POINTS_RMS_TODAY_MM))
            out.append(Check(f"points_{band}_p99", b.p99_mm, POINTS_P99_MM, False, "mm", b.n,
                             SYNC_SHORT, POINTS_P99_TODAY_MM))
    c, sp, p = j.coverage, j.spurious, j.planes
    out.append(Check("mls_coverage", c.fraction, COVERAGE_TARGET, True, n=c.pairs))
    out.append(Check("spurious_blocks", sp.fraction, SPURIOUS_TARGET, False, n=sp.blocks))
    sup = p.supported
    out.append(Check("planes_supported_found", _ratio(sum(f.plane is not None for f in sup), len(sup)), 1.0, True,
                     n=len(sup)))
    out.append(Check("planes_found", _ratio(len(p.found), len(p.faces)), 1.0, True, n=len(p.faces),
                     known_short=PLANES_SHORT))
    out.append(Check("planes_false_elsewhere", float(len(set(p.false) - set(p.false_at_slopes))), 0.0, False,
                     "count", n=p.planes))
    out.append(Check("planes_false", float(len(p.false)), 0.0, False, "count", n=p.planes, known_short=SLOPE_SHORT))
    for name in ("free", "obstacle", "negative"):
        sc = j.grid.scores[name]
        short_p = GRID_SHORT if name == "negative" else ""
        short_r = GRID_SHORT
        today_r = GRID_FREE_TODAY if name == "free" else GRID_TODAY
        out.append(Check(f"grid_{name}_precision", _ratio(sc.correct, sc.predicted, GRID_MIN_CELLS), GRID_TARGET,
                         True, n=sc.predicted, known_short=short_p, today=GRID_TODAY if short_p else None))
        out.append(Check(f"grid_{name}_recall", _ratio(sc.correct, sc.truth, GRID_MIN_CELLS), GRID_TARGET, True,
                         n=sc.truth, known_short=short_r, today=today_r))
    up = j.grid.scores["climbed"]
    out.append(Check("grid_climbed_free_recall", _ratio(up.correct, up.truth, GRID_MIN_CELLS), GRID_TARGET, True,
                     n=up.truth))
    return out


def _fmt(v: float | None, nd: int = 3) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{nd}f}"


def room_header(scene: Scene, title: str = "") -> str:
    rx, ry, rt = scene.robot
    size = ""
    ceiling = next((b for b in scene.boxes if b.name == "ceiling"), None)
    if ceiling is not None:
        size = f"{ceiling.size[0]:.2f} x {ceiling.size[1]:.2f} x {ceiling.center[2] - ceiling.half[2]:.2f} m, "
    return (f"{title or scene.name}: {size}h0 {scene.h0:.3f} m, robot ({rx:.2f}, {ry:.2f}) "
            f"heading {math.degrees(rt):.0f} deg")


def format_table(j: RunJudgement, title: str = "") -> str:
    """One room's figures beside their targets, and what explains the shortfalls."""
    rows = [("figure", "value", "n", "target", "today", "")]
    for ch in checks(j):
        op = ">=" if ch.higher_is_better else "<="
        status = ("not judged" if math.isnan(ch.value) else "ok" if ch.ok else
                  ("short (known)" if ch.known_short else "SHORT"))
        today = "" if not ch.known_short else ("xfail only" if ch.today is None else f"{op} {ch.today:g}")
        rows.append((ch.key, _value(ch),
                     "" if ch.n is None else str(ch.n), f"{op} {ch.target:g}", today, status))
    w = [max(len(r[k]) for r in rows) for k in range(5)]
    lines = [room_header(j.scene, title or j.name)]
    desc = j.scene.description
    if ";" in desc:
        lines.append("  contents: " + desc.split(";", 1)[1].strip())
    lines.append(f"  what was hit: {j.hits_source}")
    if not j.points.available:
        lines.append(f"  points per beam: not judged ({j.points.why})")
    lines += ["  " + "  ".join(f"{r[k]:<{w[k]}}" for k in range(5)) + "  " + r[5] for r in rows]
    p = j.planes
    if p.missed:
        lines.append("  faces missed: " + "; ".join(
            f"{f.box} {f.normal} {f.area_m2:.2f} m2 {f.blocks} blocks {f.axis_distance_m:.2f} m from the tilt axis"
            + ("" if f.supported_today(p.rules) else " (not supported today)") for f in p.missed))
    if p.false:
        lines.append(f"  false planes: {p.false} (at a ramp: {p.false_at_slopes})")
    if j.coverage.missed:
        lines.append("  coverage misses by box: " + ", ".join(
            f"{k} {v}" for k, v in list(j.coverage.missed_by_box().items())[:8]))
    if j.spurious.worst:
        lines.append(f"  worst spurious blocks (x, y, bottom, top, distance): {j.spurious.worst[:3]}")
    return "\n".join(lines)


def _value(ch: Check) -> str:
    if ch.unit == "fraction":
        return _fmt(ch.value, 4)
    if ch.unit == "count":
        return f"{ch.value:.0f}"
    return f"{_fmt(ch.value, 2)} {ch.unit}"


def figure_lines(j: RunJudgement, prefix: str) -> list[str]:
    """`name: value unit` lines (bench/run_all.py's format) of a run's figures."""
    return [f"{prefix}.{ch.key}: {_value(ch).split()[0]} {ch.unit}" for ch in checks(j) if not math.isnan(ch.value)]


def worst_lines(judgements: list[RunJudgement], prefix: str) -> list[str]:
    """The worst value of each figure over runs, as `name: value unit` lines."""
    by_key: dict[str, list[Check]] = {}
    for j in judgements:
        for ch in checks(j):
            if not math.isnan(ch.value):
                by_key.setdefault(ch.key, []).append(ch)
    out = []
    for key, chs in by_key.items():
        v = min(c.value for c in chs) if chs[0].higher_is_better else max(c.value for c in chs)
        out.append(f"{prefix}.{key}: {_value(dataclasses.replace(chs[0], value=v)).split()[0]} {chs[0].unit}")
    return out


# ======================================================================== run a room
def run_room(seed: int, workdir: str | Path, env: dict | None = None, timeout: float = 300.0,
             extra_args: tuple = ()) -> tuple[Path, Path]:
    """Writes random room `seed` and maps it with `./tiltmap run` (simulated devices, exact ranges,
    one default sweep).  Returns (scene file, output folder); raises RuntimeError on failure."""
    from .. import rooms
    workdir = Path(workdir)
    scene = rooms.write(seed, workdir / f"room{seed}.json")
    out = workdir / f"room{seed}"
    cmd = [str(paths.REPO / "tiltmap"), "run", "--scene", str(scene), "--out", str(out), "--noise-scale", "0",
           *map(str, extra_args)]
    r = subprocess.run(cmd, env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=timeout)
    if r.returncode != 0:
        raise RuntimeError(f"room {seed}: tiltmap run failed ({r.returncode}):\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}")
    return scene, out
