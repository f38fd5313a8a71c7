"""`tiltmap import` on real recorded scans: three 3D scans of a corridor from a nodding 2D laser.

The data (tests/data/real/3dtk_uos_corridor/, its README.md gives source, licence and checksums)
comes from the 3DTK toolkit repository (3DTK/3DTK, folder dat/, GPL-3.0): example scans of the
Osnabrück 3D scan repository, a Kurt3D-style robot with a SICK-class laser nodded to sweep in 3D,
81,360 points per scan, centimetres, 3DTK's left-handed frame (x right, y up, z forward), with the
robot's odometry-grade poses (not refined by scan matching).  The scans stay compressed (.3d.xz)
and are read as they are.

The three scans are imported from their folder with their own poses and `--level`: levelling is
needed because the map's floor must be z = 0 (projection2d's floor_z; in the scans' frame the floor
is about 0.36 m below the sensor, and the frame is pitched 3-5° against it).  Without --up the
3DTK scans' own up (y, z once converted) picks the floor: the largest plane within 30° of it.

What was measured on this data (2-core machine): the floor 0.27° from level, the ceiling 2.47 m
above it and labelled so, the corridor's two long walls (19 m and 15 m) 2.34 m apart and 0.02° from parallel; of
the floor cells between them within 5 m of a sensor 57 % free (92 % over the first 5.4 m; beyond,
a false drop: see the xfail), the same files from two imports; an import takes 15-18 s, of which
reading, posing and levelling 2-3 s, the map, planes and grid under 4 s, the output files the rest.
Nothing is subsampled."""
from __future__ import annotations

import hashlib
import json
import lzma
import math
import re
import subprocess
import time

import numpy as np
import pytest

from tiltmap import paths

pytestmark = pytest.mark.real_data

DATA = paths.REPO / "tests" / "data" / "real" / "3dtk_uos_corridor"
SHA256 = {"scan000.3d": "0814652e3c1cd4ec2ad5a39ab282bdd278b9a0df0ac3866d0ab651a7b5b07652",
          "scan001.3d": "003fdca12af6d51818eb7febd9f2799db642f6847845910d1f957d086a756b37",
          "scan002.3d": "c9f36cc07a1ddc8aba36f8165cb6176a5899ed1bd1d1a39c4d8dc7251af9f584"}
HORIZONTAL = math.cos(math.radians(5.0))   # |n_z| above this: a horizontal plane
VERTICAL = math.sin(math.radians(10.0))    # |n_z| below this: a vertical plane


def test_the_copies_are_the_original_bytes():
    for name, digest in SHA256.items():
        assert hashlib.sha256(lzma.decompress((DATA / (name + ".xz")).read_bytes())).hexdigest() == digest, name


def nearest_distances(queries: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Brute-force nearest-neighbour distances (no KD-tree without scipy), in chunks."""
    out = []
    r2 = (reference ** 2).sum(axis=1)
    for start in range(0, len(queries), 256):
        q = queries[start:start + 256]
        d2 = (q ** 2).sum(axis=1)[:, None] - 2 * q @ reference.T + r2[None, :]
        out.append(np.sqrt(np.maximum(d2.min(axis=1), 0.0)))
    return np.concatenate(out)


def test_reader_counts_and_the_poses_register_the_scans():
    """Every line is a point or a counted invalid beam; after their poses (converted from 3DTK's
    left-handed frame) the scans lie on each other as the data's README says (median nearest
    neighbour 3 cm and 8 cm from scan 0): a wrong handedness or rotation order would not."""
    from tiltmap.cloud_import import prepare_cloud
    from tiltmap.cloud_io import cloud_files_in, read_cloud
    files = cloud_files_in(DATA)
    assert [f.name for f in files] == ["scan000.3d.xz", "scan001.3d.xz", "scan002.3d.xz"]
    clouds = []
    for f in files:
        c = read_cloud(f)
        assert len(c.points) + c.dropped["invalid_beams"] == 81360 and c.dropped["nan"] == 0
        assert 2000 < c.dropped["invalid_beams"] < 4000
        r = np.linalg.norm(c.points, axis=1)
        assert r.min() >= 48 and r.max() < 3276 * 0.999
        clouds.append(prepare_cloud(f.name, c.points, c.origin, units=c.units, pose=(c.pose[0], c.pose[1] * 0.01)))
    assert np.allclose([c.origin for c in clouds], [(0, 0, 0), (1.569, 0.031, -0.075), (3.380, 0.080, -0.154)],
                       atol=2e-3)
    rng = np.random.default_rng(0)
    ref = clouds[0].points[np.linalg.norm(clouds[0].points, axis=1) < 8]
    for c, limit in zip(clouds[1:], (0.05, 0.12)):
        near = c.points[np.linalg.norm(c.points, axis=1) < 8]  # where scan 0 saw the same surfaces
        q = near[rng.choice(len(near), 1500, replace=False)]
        assert np.median(nearest_distances(q, ref)) < limit, c.name


@pytest.fixture(scope="module")
def corridor(tmp_path_factory):
    """The three scans imported twice (from the folder, --level), each on its own bus."""
    from tiltmap.testbus import Bus
    base = tmp_path_factory.mktemp("corridor")
    runs = []
    for k in range(2):
        bus = Bus(base / f"bus{k}")
        out = base / f"out{k}"
        t0 = time.monotonic()
        try:
            r = subprocess.run([str(paths.REPO / "tiltmap"), "import", str(DATA), "--level", "--out", str(out)],
                               env=bus.env | {"TILTMAP_RUN_LCM_URL": bus.url}, capture_output=True, text=True,
                               timeout=300)
        finally:
            bus.close()
        assert r.returncode == 0, r.stderr[-3000:]
        runs.append({"out": out, "stderr": r.stderr, "seconds": time.monotonic() - t0})
    return runs


def planes_of(run) -> list[dict]:
    return json.loads((run["out"] / "planes.json").read_text())


def sensors_of(run) -> np.ndarray:
    """The sensor positions after levelling, as the import printed them."""
    found = re.findall(r"levelled: scan\d+\.3d\.xz: sensor at \(([-\d.]+), ([-\d.]+), ([-\d.]+)\) m", run["stderr"])
    assert len(found) == 3, run["stderr"][-2000:]
    return np.array(found, dtype=float)


def the_floor(planes):
    floors = [p for p in planes if p["label"] == "floor"]
    assert floors, [(p["label"], p["point"]) for p in planes]
    return max(floors, key=lambda p: len(p["inliers"]))


def the_ceiling(planes, sensors):
    """The largest horizontal plane above every sensor, whatever its label."""
    above = [p for p in planes if abs(p["normal"][2]) > HORIZONTAL and p["point"][2] > sensors[:, 2].max() + 0.5]
    assert above, [(p["label"], p["point"]) for p in planes]
    return max(above, key=lambda p: len(p["inliers"]))


def test_import_runtime(corridor):
    for run in corridor:
        assert run["seconds"] < 60, run["seconds"]
        assert "floor = plane" in run["stderr"] and "the scans' own up" in run["stderr"]


def test_floor_is_level_at_zero_and_the_ceiling_above_it(corridor):
    """Floor within 0.5° of level at z = 0; the ceiling 2.3-2.6 m above it (the data's README: about
    2 m above the sensor, which is 0.36 m above the floor; measured 2.47 m)."""
    planes, sensors = planes_of(corridor[0]), sensors_of(corridor[0])
    floor = the_floor(planes)
    tilt = math.degrees(math.acos(abs(floor["normal"][2])))
    assert tilt < 0.5, tilt
    assert abs(floor["point"][2]) < 0.05
    assert np.all(np.abs(sensors[:, 2] - 0.37) < 0.05)  # the robot's laser, 0.36-0.38 m up
    ceiling = the_ceiling(planes, sensors)
    height = ceiling["point"][2] - floor["point"][2]
    assert 2.3 < height < 2.6, height
    assert math.degrees(math.acos(abs(ceiling["normal"][2]))) < 1.0
    assert len(ceiling["inliers"]) > 1000  # the corridor's ceiling, not a patch of it


def test_the_ceiling_is_labelled_ceiling(corridor):
    """The corridor's ceiling (z 2.44 m, 5651 blocks), though a 368-block piece tilted 2.7° comes
    out 6 cm higher: the planes stage labels the best supported plane above the sensor, not the
    highest."""
    planes, sensors = planes_of(corridor[0]), sensors_of(corridor[0])
    assert the_ceiling(planes, sensors)["label"] == "ceiling"


def corridor_walls(planes, sensors):
    """The nearest long wall (≥ 5 m) on each side of the sensors: (right, left), normals turned
    towards the sensors."""
    s = sensors.mean(axis=0)
    walls = []
    for p in planes:
        n = np.array(p["normal"])
        if p["label"] != "wall" or abs(n[2]) > VERTICAL or p["extent"]["max_u"] - p["extent"]["min_u"] < 5.0:
            continue
        n = np.array([n[0], n[1], 0.0]) / math.hypot(n[0], n[1])
        point = np.array(p["point"])
        if n @ (s - point) < 0:
            n = -n
        walls.append((float(n @ (s - point)), n, point, p))
    assert walls, [(p["label"], p["point"]) for p in planes]
    first = min(walls, key=lambda w: w[0])
    other = [w for w in walls if w[1] @ first[1] < 0]  # facing the other way: the other side
    assert other, [(round(w[0], 2), w[1].round(2)) for w in walls]
    return first, min(other, key=lambda w: w[0])


def test_two_long_walls_2_5_m_apart_and_parallel(corridor):
    """The corridor's walls: 2.2-2.8 m apart (the data's README: about 2.5 m; measured 2.34 m between
    the wall planes), parallel within 2° (measured 0.02°)."""
    planes, sensors = planes_of(corridor[0]), sensors_of(corridor[0])
    (da, na, pa, _), (db, nb, pb, _) = corridor_walls(planes, sensors)
    angle = math.degrees(math.acos(min(1.0, abs(float(na @ nb)))))
    assert angle < 2.0, angle
    spacing = abs(float(na @ (pb - pa)))
    assert 2.2 < spacing < 2.8, spacing
    assert da + db == pytest.approx(spacing, abs=0.1)  # the sensors are between them


def corridor_grid(run):
    """The grid's classes, its cell centres, the cells between the two walls (0.25 m in from each:
    the walls' own cells and their noise), and the sensors."""
    from tiltmap.nav_io import read_nav_files
    planes, sensors = planes_of(run), sensors_of(run)
    (_, na, pa, _), (_, nb, pb, _) = corridor_walls(planes, sensors)
    g = read_nav_files(run["out"])
    classes, res = g["classes"], g["resolution"]
    ys, xs = np.mgrid[0:classes.shape[0], 0:classes.shape[1]]
    cx, cy = g["origin"][0] + (xs + 0.5) * res, g["origin"][1] + (ys + 0.5) * res
    inside = ((na[0] * (cx - pa[0]) + na[1] * (cy - pa[1]) > 0.25) &
              (nb[0] * (cx - pb[0]) + nb[1] * (cy - pb[1]) > 0.25))
    return classes, cx, cy, inside, sensors


def free_floor_between_walls(run) -> tuple[float, dict]:
    """The free share of the cells between the walls within 5 m of a sensor, in front of the
    first scan (the scanner's 180° looks forward: nothing behind it was measured)."""
    classes, cx, cy, inside, sensors = corridor_grid(run)
    near = np.min([np.hypot(cx - x, cy - y) for x, y in sensors[:, :2]], axis=0) < 5.0
    cells = inside & near & (cx >= sensors[0, 0])
    counts = {name: int((classes[cells] == k).sum())
              for k, name in enumerate(("unknown", "free", "obstacle", "negative"))}
    return counts["free"] / max(cells.sum(), 1), counts


@pytest.mark.xfail(strict=True, reason=(
    "the data's odometry-grade poses: once posed, the three scans' floors are 1-2° apart in pitch "
    "and 4-10 cm in height, so no one plane is every scan's floor; levelled on the fused floor, the "
    "floor 5.5-8.5 m ahead (seen from 3-8 m away at grazing angles) lies 13-29 cm (median) below "
    "z = 0 in every scan, though within 10 cm of each scan's own near floor in its own frame. The "
    "ground by reachability does not reach it: it is seen as separate scan lines, each a little "
    "lower, and the cells beyond the near floor read as lower than its ground by more than a step "
    "(negative obstacles). Measured 57 % free (the first 5.4 m: 92 %). Waits for poses refined by "
    "scan matching, or a ground that follows a floor seen only as sparse lines"))
def test_the_floor_between_the_walls_is_free(corridor):
    fraction, counts = free_floor_between_walls(corridor[0])
    assert fraction >= 0.9, counts


def test_the_floor_near_the_sensors_is_free(corridor):
    """Where the three scans' floors meet at z = 0 (from 0.5 m ahead of the first sensor to 2 m
    past the last), the grid is the free corridor floor: at least 90 % (measured 92 %; the rest are
    the things standing along the left wall)."""
    classes, cx, cy, inside, sensors = corridor_grid(corridor[0])
    cells = inside & (cx >= sensors[0, 0] + 0.5) & (cx < sensors[-1, 0] + 2.0)
    free = (classes[cells] == 1).mean()
    assert free >= 0.9, free


def test_the_same_import_twice_gives_the_same_map(corridor):
    a, b = corridor[0]["out"], corridor[1]["out"]
    for name in ("blocks.csv", "planes.json", "nav_classes.pgm"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
