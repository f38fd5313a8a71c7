"""The judges of tiltmap.evaluation.judge on tiny hand-made inputs: a right answer scores at its target, and a
deliberately wrong map (blocks off their surface, a table top missing, a plane tilted or elsewhere,
a pit called free, points a few centimetres off their beam, a point given its neighbour's beam)
is caught, each as a number."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tiltmap.evaluation import judge
from tiltmap import planes_io as pio
from tiltmap.evaluation import truth_grid as tg
from tiltmap.nav_io import FREE, NEGATIVE, OBSTACLE
from tiltmap.scene import Scene, synthetic_sweep
from tiltmap_lcm import laser_scan_t, point_cloud_t, sim_scan_truth_t

CELL = 0.05
ORIGIN = (-1.0, -1.0)


def small_room(extra=()) -> Scene:
    """4 x 3 m, walls 2 m high, a table top at 0.7 m, a 0.4 m box, a 0.6 m pit 0.4 m deep."""
    boxes = [
        {"name": "floor_w", "center": [1.25, 1.5, -0.05], "size": [2.5, 3.0, 0.1], "label": "floor"},
        {"name": "floor_s", "center": [2.8, 0.6, -0.05], "size": [0.6, 1.2, 0.1], "label": "floor"},
        {"name": "floor_n", "center": [2.8, 2.4, -0.05], "size": [0.6, 1.2, 0.1], "label": "floor"},
        {"name": "floor_e", "center": [3.55, 1.5, -0.05], "size": [0.9, 3.0, 0.1], "label": "floor"},
        {"name": "pit_bottom", "center": [2.8, 1.5, -0.45], "size": [0.6, 0.6, 0.1], "label": "floor"},
        {"name": "pit_wall_e", "center": [3.15, 1.5, -0.2], "size": [0.1, 0.6, 0.4], "label": "wall"},
        {"name": "pit_wall_w", "center": [2.45, 1.5, -0.2], "size": [0.1, 0.6, 0.4], "label": "wall"},
        {"name": "pit_wall_s", "center": [2.8, 1.15, -0.2], "size": [0.6, 0.1, 0.4], "label": "wall"},
        {"name": "pit_wall_n", "center": [2.8, 1.85, -0.2], "size": [0.6, 0.1, 0.4], "label": "wall"},
        {"name": "wall_e", "center": [4.05, 1.5, 1.0], "size": [0.1, 3.2, 2.0], "label": "wall"},
        {"name": "wall_w", "center": [-0.05, 1.5, 1.0], "size": [0.1, 3.2, 2.0], "label": "wall"},
        {"name": "wall_s", "center": [2.0, -0.05, 1.0], "size": [4.2, 0.1, 2.0], "label": "wall"},
        {"name": "wall_n", "center": [2.0, 3.05, 1.0], "size": [4.2, 0.1, 2.0], "label": "wall"},
        {"name": "table_top", "center": [2.0, 2.4, 0.685], "size": [1.0, 0.6, 0.03], "label": "table"},
        {"name": "box", "center": [3.3, 0.6, 0.2], "size": [0.4, 0.4, 0.4], "label": "obstacle"},
        *extra]
    return Scene.from_dict({"robot": {"x": 0.8, "y": 1.5, "theta_deg": 0}, "mount": {"h0": 1.0}, "boxes": boxes})


def sweep_hits(scene: Scene, inc: float = 1.0) -> judge.Hits:
    """The true hits of a coarse simulated sweep, found by the judge's own ray casting."""
    scans = synthetic_sweep(scene, -45, 15, inc)
    o = np.concatenate([s["origins"] for s in scans])
    d = np.concatenate([s["points"] for s in scans]) - o
    return judge.cast(scene, o, d / np.linalg.norm(d, axis=1)[:, None], "test sweep")


def blocks_of(points: np.ndarray) -> dict:
    """An MLS-like block set of these points (planes_io's simple binning), with `bottom`."""
    b = pio.blocks_from_points(points, 0.002, CELL, ORIGIN)
    b = {k: np.asarray(v) if isinstance(v, np.ndarray) else v for k, v in b.items()}
    b["bottom"] = b["z"] - b["height"]
    return b


@pytest.fixture(scope="module")
def room():
    scene = small_room()
    return scene, sweep_hits(scene)


# ------------------------------------------------------------------------------ MLS coverage
def test_coverage_of_a_right_map_and_of_wrong_ones(room):
    scene, hits = room
    blocks = blocks_of(hits.point)
    right = judge.mls_coverage(scene, hits, blocks, CELL, ORIGIN)
    assert right.pairs > 500 and right.fraction == 1.0, right.missed[:5]

    # the table top's blocks lost (the sensor, 1.1 m up, saw the top at 0.7 m): caught, and the
    # misses name the table
    keep = ~((np.abs(blocks["z"] - 0.7) < 0.01) & (blocks["kind"] == 0))
    no_table = {k: (v[keep] if isinstance(v, np.ndarray) else v) for k, v in blocks.items()}
    cov = judge.mls_coverage(scene, hits, no_table, CELL, ORIGIN)
    assert cov.fraction < 1.0 and set(cov.missed_by_box()) == {"table_top"}

    # every block 5 cm too high: nothing is covered within 3 cm
    high = dict(blocks, z=blocks["z"] + 0.05, bottom=blocks["bottom"] + 0.05)
    assert judge.mls_coverage(scene, hits, high, CELL, ORIGIN).fraction < 0.05
    # 2 cm too high is within the 3 cm
    assert judge.mls_coverage(scene, hits, dict(blocks, z=blocks["z"] + 0.02, bottom=blocks["bottom"] + 0.02),
                              CELL, ORIGIN).fraction == 1.0


def test_faces_of_hits_name_the_face_hit(room):
    scene, hits = room
    faces = scene.faces()
    f = [faces[k] for k in hits.face[:2000]]
    # every hit lies on the plane of the face it is given
    assert max(abs(float(ff.normal @ p) - ff.offset) for ff, p in zip(f, hits.point[:2000])) < 1e-6
    assert {faces[k].box for k in np.unique(hits.face)} >= {"floor_w", "wall_e", "table_top", "box"}


# ------------------------------------------------------------------------------ spurious blocks
def test_spurious_blocks_counts_blocks_off_every_surface(room):
    scene, hits = room
    blocks = blocks_of(hits.point)
    assert judge.spurious_blocks(scene, blocks, 0.0).spurious == 0
    # one block floating in the middle of the room, one 6 cm in front of the east wall at 3.1 m
    extra = {"x": [1.5, 3.94], "y": [1.0, 1.5], "z": [1.2, 1.0], "height": [0.0, 0.0]}
    bad = {k: np.concatenate([blocks[k], extra[k]]) for k in extra}
    bad["bottom"] = bad["z"] - bad["height"]
    exact = judge.spurious_blocks(scene, bad, 0.0)
    assert exact.spurious == 2 and exact.fraction == pytest.approx(2 / len(bad["x"]))
    # with the sensor's noise the gate is 2.5 sigma at the block's range (7.9 cm): 6 cm passes
    noisy = judge.spurious_blocks(scene, bad, 1.0)
    assert noisy.spurious == 1 and noisy.worst[0][:2] == (1.5, 1.0)


# ------------------------------------------------------------------------------ planes
def plane(pid: int, point, normal, au, av, u=(-1.0, 1.0), v=(-1.0, 1.0), n: int = 100) -> dict:
    point, normal, au, av = (np.asarray(x, float) for x in (point, normal, au, av))
    normal /= np.linalg.norm(normal)
    corners = [(point + a * au + b * av).tolist() for a, b in ((u[0], v[0]), (u[1], v[0]), (u[1], v[1]), (u[0], v[1]))]
    return {"id": pid, "point": point.tolist(), "normal": normal.tolist(), "inliers": list(range(n)), "rms": 0.001,
            "label": "other", "extent": {"axis_u": au.tolist(), "axis_v": av.tolist(), "min_u": u[0], "max_u": u[1],
                                         "min_v": v[0], "max_v": v[1], "corners": corners}}


RULES = judge.PlanesRules(min_inliers=50, fan_distance_m=0.16)


def test_planes_found_missed_and_false(room):
    scene, hits = room
    areas = judge.face_hit_areas(scene, hits)
    faces = scene.faces()
    big = {faces[k].box for k, a in areas.items() if a >= judge.PLANE_MIN_AREA_M2}
    assert {"floor_w", "floor_e", "wall_e", "wall_s", "wall_n", "table_top"} <= big
    floor = plane(0, [1.5, 1.5, 0.0], [0, 0, 1], [1, 0, 0], [0, 1, 0], (-1.5, 2.4), (-1.5, 1.5))
    walls = [plane(1, [4.0, 1.5, 1.0], [-1, 0, 0], [0, 1, 0], [0, 0, 1], (-1.5, 1.5), (-1, 1)),
             plane(2, [2.0, 0.0, 1.0], [0, 1, 0], [1, 0, 0], [0, 0, 1], (-2, 2), (-1, 1)),
             plane(3, [2.0, 3.0, 1.0], [0, -1, 0], [1, 0, 0], [0, 0, 1], (-2, 2), (-1, 1))]
    table = plane(4, [2.0, 2.4, 0.7], [0, 0, 1], [1, 0, 0], [0, 1, 0], (-0.5, 0.5), (-0.3, 0.3))
    right = [floor, *walls, table]
    j = judge.judge_planes(scene, hits, right, rules=RULES)
    assert not j.false
    missed = {f.box for f in j.missed}
    assert not missed & {"floor_w", "floor_e", "wall_e", "wall_s", "wall_n", "table_top"}, missed

    # the table top 3 cm too high: it matches nothing and the table top is missed
    wrong = [floor, *walls, plane(4, [2.0, 2.4, 0.73], [0, 0, 1], [1, 0, 0], [0, 1, 0], (-0.5, 0.5), (-0.3, 0.3))]
    j = judge.judge_planes(scene, hits, wrong, rules=RULES)
    assert j.false == [4] and "table_top" in {f.box for f in j.missed}
    # the east wall tilted by 3 degrees about its vertical axis
    t = math.radians(3)
    tilted = [floor, plane(1, [4.0, 1.5, 1.0], [-math.cos(t), math.sin(t), 0], [math.sin(t), math.cos(t), 0],
                           [0, 0, 1], (-1.5, 1.5), (-1, 1)), *walls[1:], table]
    j = judge.judge_planes(scene, hits, tilted, rules=RULES)
    assert j.false == [1] and "wall_e" in {f.box for f in j.missed}
    # a plane in the floor's plane but nowhere near the room (its extent overlaps no face): false
    away = plane(9, [20.0, 20.0, 0.0], [0, 0, 1], [1, 0, 0], [0, 1, 0], (-1, 1), (-1, 1))
    assert judge.judge_planes(scene, hits, right + [away], rules=RULES).false == [9]


def test_planes_today_rules(room):
    """What the planes stage can find today: enough blocks, and a plane not through the tilt axis."""
    scene, hits = room
    j = judge.judge_planes(scene, hits, [], blocks_of(hits.point), CELL, ORIGIN, rules=RULES)
    by = {(f.box, tuple(np.round(f.normal))): f for f in j.faces}
    floor = by[("floor_w", (0, 0, 1))]
    assert floor.blocks > 500 and floor.supported_today(RULES)
    assert abs(floor.axis_distance_m - 1.0) < 1e-9          # z = 0 from the tilt axis at h0 = 1
    table = by[("table_top", (0, 0, 1))]
    assert table.axis_distance_m == pytest.approx(0.3)
    assert not table.supported_today(judge.PlanesRules(50, 0.35))   # within the fan distance: refused today
    assert len(j.missed) == len(j.faces)                   # no planes at all: every face missed


# ------------------------------------------------------------------------------ the grid
GEOM = tg.GridGeometry(-0.5, -0.5, 0.05, 100, 80)


def grid_dict(classes: np.ndarray) -> dict:
    return {"classes": classes, "origin": [GEOM.x_min, GEOM.y_min], "resolution": GEOM.resolution,
            "robot_size": 0.5, "step_height": 0.1}


def test_grid_right_wrong_and_unknown(room):
    scene, hits = room
    obs = tg.observe([{"points": hits.point, "origins": hits.origin}], GEOM)
    truth = tg.reachable_truth(scene, GEOM, obs, 0.5, 0.1, noise_scale=0.0).classes
    right = judge.judge_grid(scene, hits, grid_dict(truth), 0.0)
    for name in ("free", "obstacle", "negative"):
        s = right.scores[name]
        assert s.truth >= (5 if name == "obstacle" else 10) and s.precision == 1.0 and s.recall == 1.0, (name, s)
    assert right.excluded > 0                     # cells along the walls, box and pit edges left out

    # the pit called free: negative recall and free precision fall
    pit = tg.box_cells(scene, "pit_bottom", GEOM)
    wrong = truth.copy()
    wrong[pit & (truth == NEGATIVE)] = FREE
    w = judge.judge_grid(scene, hits, grid_dict(wrong), 0.0)
    assert w.scores["negative"].recall == 0.0 and w.scores["free"].precision < 0.99
    # the box left out of the grid (free): obstacle recall 0
    box = tg.box_cells(scene, "box", GEOM)
    wrong = truth.copy()
    wrong[box & (truth == OBSTACLE)] = FREE
    assert judge.judge_grid(scene, hits, grid_dict(wrong), 0.0).scores["obstacle"].recall == 0.0

    # a grid that says nothing: unknown where the truth is unknown does not count as agreement,
    # and every class's recall is 0
    none = judge.judge_grid(scene, hits, grid_dict(np.zeros_like(truth)), 0.0)
    assert all(none.scores[c].recall == 0.0 and none.scores[c].predicted == 0 for c in ("free", "obstacle", "negative"))
    assert none.confusion[1:, 1:].sum() == 0 and none.confusion[0].sum() == 0


def test_reachable_truth_climbs_a_ramp_not_a_high_step():
    t = math.radians(10)
    rise, run = 0.25, 0.25 / math.tan(t)
    thick = rise / math.cos(t) + 0.05
    up, normal = np.array([math.cos(t), 0, math.sin(t)]), np.array([-math.sin(t), 0, math.cos(t)])
    centre = np.array([1.0, 1.5, 0.0]) + up * run / math.cos(t) / 2 - normal * thick / 2
    extra = [{"name": "ramp", "center": centre.tolist(), "size": [run / math.cos(t), 0.8, thick],
              "rpy_deg": [0, -10, 0], "label": "floor"},
             {"name": "platform", "center": [1.0 + run + 0.4, 1.5, rise / 2], "size": [0.8, 1.0, rise],
              "label": "floor"},
             {"name": "high_step", "center": [0.5, 0.4, 0.1], "size": [0.6, 0.4, 0.2], "label": "obstacle"},
             {"name": "low_step", "center": [0.5, 2.6, 0.03], "size": [0.6, 0.4, 0.06], "label": "obstacle"}]
    boxes = [{"name": "floor", "center": [2.0, 1.5, -0.05], "size": [4.0, 3.0, 0.1], "label": "floor"}, *extra]
    scene = Scene.from_dict({"robot": {"x": 0.3, "y": 1.5}, "mount": {"h0": 1.0}, "boxes": boxes})
    ground = tg.reachable_physical(scene, GEOM, 0.5, 0.1).ground
    gx, gy = GEOM.centres()

    def at(x, y):
        return ground[int((y - GEOM.y_min) / GEOM.resolution), int((x - GEOM.x_min) / GEOM.resolution)]

    assert at(1.0 + 0.9 * run, 1.5) == pytest.approx(0.9 * rise, abs=0.02)   # up the ramp
    assert at(1.0 + run + 0.4, 1.5) == pytest.approx(rise)                    # the platform
    assert math.isnan(at(0.5, 0.4))                                           # 0.2 m: not climbed
    assert at(0.5, 2.6) == pytest.approx(0.06)                                # 6 cm: climbed
    assert at(3.5, 0.3) == pytest.approx(0.0)
    # truth_grid's rule makes the upper ramp and the platform obstacles; the reachable truth, free
    phys = tg.physical_classes(scene, GEOM, 0.5, 0.1)[0]
    on_platform = (np.abs(gx - (1.0 + run + 0.4)) < 0.3) & (np.abs(gy - 1.5) < 0.4)
    assert (phys[on_platform] == OBSTACLE).all() and np.isfinite(ground[on_platform]).all()
    # a false plane is "at a ramp" when its blocks lie on the ramp's top, not on the floor
    on_ramp = np.array([[1.0 + 0.5 * run, 1.5, 0.5 * rise], [1.0 + 0.2 * run, 1.3, 0.2 * rise]])
    on_floor = np.array([[3.5, 0.3, 0.0], [1.0 + 0.5 * run, 0.5, 0.0]])
    assert judge.at_slope(scene, on_ramp).all() and not judge.at_slope(scene, on_floor).any()


# ------------------------------------------------------------------------------ points per beam
STAMP, SEQ, PERIOD = 123456, 7, 0.1


def truth_msg(stamp=STAMP, n=40, start=1_000_500, first=44) -> sim_scan_truth_t:
    t = sim_scan_truth_t()
    t.device_timestamp_raw, t.scan_start_utime, t.scan_index, t.utime = stamp, start, 3, start
    t.nbeams, t.first_step = n, first
    ang = np.radians(np.linspace(-60, 60, n))
    t.origin = [[0.0, 0.0, 1.1]] * n
    t.direction = np.column_stack([np.cos(ang), np.sin(ang), np.zeros(n)]).tolist()
    t.range_m = np.linspace(0.5, 4.4, n).tolist()
    t.range_m[5] = float("nan")                   # nothing hit: no point, no error
    t.surface_id = [0] * n
    return t


def scan_msg(seq=SEQ, stamp=STAMP, start=1_000_000, n=40) -> laser_scan_t:
    s = laser_scan_t()
    s.seq, s.device_timestamp_raw, s.scan_start_utime, s.scan_period_s = seq, stamp, start, PERIOD
    s.first_step, s.last_step, s.cluster, s.nranges, s.ranges_mm = 44, 44 + n - 1, 1, n, [1000] * n
    return s


def cloud_msg(truth: sim_scan_truth_t, seq=SEQ, error=None, step_shift=0) -> point_cloud_t:
    """The points sync would publish for the truth's beams (steps as dt_s = step * period / 1024)."""
    k = np.array([i for i in range(truth.nbeams) if math.isfinite(truth.range_m[i])])
    o, d, r = (np.asarray(truth.origin)[k], np.asarray(truth.direction)[k], np.asarray(truth.range_m)[k])
    xyz = o + d * r[:, None] + (0 if error is None else error[k])
    c = point_cloud_t()
    c.scan_seq, c.scan_start_utime, c.npoints = seq, 1_000_000, len(k)
    c.xyz = xyz.tolist()
    c.variance = [1e-4] * len(k)
    c.dt_s = ((truth.first_step + k + step_shift) * PERIOD / 1024).tolist()
    c.origin_index, c.norigins, c.origins = [0] * len(k), 1, [[0.0, 0.0, 1.1]]
    c.sweep_id, c.source, c.ground_truth = 0, "test", False
    return c


def test_points_per_beam_exact_offset_and_wrong_beam():
    t = truth_msg()
    exact = judge.points_per_beam([cloud_msg(t)], [scan_msg()], [t])
    assert exact.available and exact.matched == exact.points == 39
    assert sum(b.n for b in exact.bands) == 39 and all(b.n for b in exact.bands[:3])
    assert all(b.max_mm < 0.01 for b in exact.bands if b.n)      # float32 rounding only

    # one point 20 mm off its beam's end, in the 1.5-3 m band
    err = np.zeros((40, 3))
    k = int(np.flatnonzero((np.asarray(t.range_m) > 2.0) & (np.asarray(t.range_m) < 2.5))[0])
    err[k, 2] = 0.020
    off = judge.points_per_beam([cloud_msg(t, error=err)], [scan_msg()], [t])
    band = next(b for b in off.bands if b.lo == 1.5)
    assert band.max_mm == pytest.approx(20.0, abs=0.01)
    assert band.rms_mm == pytest.approx(20.0 / math.sqrt(band.n), abs=0.01)
    assert all(b.max_mm < 0.01 for b in off.bands if b.lo != 1.5 and b.n)

    # every point given its neighbour's beam (dt_s one step late): centimetres off, caught
    shifted = judge.points_per_beam([cloud_msg(t, step_shift=1)], [scan_msg()], [t])
    assert min(b.rms_mm for b in shifted.bands if b.n) > 10


def test_points_per_beam_matches_scans_by_stamp_and_time():
    a, b = truth_msg(STAMP, start=1_000_500), truth_msg(STAMP + 100, start=1_100_500)
    b.range_m = [r + 0.5 if math.isfinite(r) else r for r in b.range_m]
    # a repeated stamp much later (the 24-bit clock wrapped): the nearest in time is taken
    late = truth_msg(STAMP, start=17_000_000_000)
    late.range_m = [r + 1.0 for r in late.range_m]
    clouds = [cloud_msg(a, seq=7), cloud_msg(b, seq=8)]
    scans = [scan_msg(7, STAMP, 1_000_000), scan_msg(8, STAMP + 100, 1_100_000)]
    res = judge.points_per_beam(clouds, scans, [late, b, a])
    assert res.matched == 78 and max(x.max_mm for x in res.bands if x.n) < 0.01


def test_points_per_beam_without_truth_says_why():
    t = truth_msg()
    empty = truth_msg()
    empty.nbeams, empty.origin, empty.direction, empty.range_m, empty.surface_id = 0, [], [], [], []
    r = judge.points_per_beam([cloud_msg(t)], [scan_msg()], [empty])
    assert not r.available and "nbeams = 0" in r.why
    assert "no SIM_TRUTH" in judge.points_per_beam([cloud_msg(t)], [scan_msg()], []).why


def test_hits_from_truth_use_the_simulators_rays(room):
    scene, _ = room
    n = 5
    wall = next(k for k, b in enumerate(scene.boxes) if b.name == "wall_e")
    beams = judge.TruthBeams(np.tile([0.8, 1.5, 1.1], (n, 1)), np.tile([1.0, 0.0, 0.0], (n, 1)),
                             np.array([3.2, 3.2, np.nan, 9.0, 3.2]), np.array([wall, wall, -1, -1, -1]))
    h = judge.hits_from_truth(scene, beams)
    faces = scene.faces()
    # the NaN and the out-of-range beams are left out; a missing surface id is ray-cast again
    assert len(h.range) == 3 and {faces[k].box for k in h.face} == {"wall_e"}
    assert np.allclose(h.point[:, 0], 4.0)


def test_hits_from_points_put_each_point_on_its_nearest_face(room):
    """What the map was given: a point a little off its surface (sync's error) still counts for
    that surface, in the cell it is in; one far from every surface counts for none."""
    scene, hits = room
    rng = np.random.default_rng(1)
    pts = hits.point[::50] + rng.normal(0, 0.005, (len(hits.point[::50]), 3))
    stray = np.array([[1.5, 1.0, 1.2]])                       # 0.8 m from every surface
    got = judge.hits_from_points(scene, {"xyz": np.vstack([pts, stray]),
                                         "origin": np.vstack([hits.origin[::50], hits.origin[:1]])})
    assert len(got.point) == len(pts)
    assert (got.face == hits.face[::50]).mean() > 0.97        # the same faces, up to edges
    assert np.allclose(got.point, pts)
    # a map of these points covers every surface they hit, in the cells they fell in, at the
    # face's own height; the same map 4 cm low does not
    blocks = blocks_of(pts)
    assert judge.mls_coverage(scene, got, blocks, CELL, ORIGIN).fraction == 1.0
    low = dict(blocks, z=blocks["z"] - 0.04, bottom=blocks["bottom"] - 0.04)
    assert judge.mls_coverage(scene, got, low, CELL, ORIGIN).fraction < 0.2
