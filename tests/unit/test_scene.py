"""The ground truth itself: scene loading, the simulator's beam geometry, ray casting."""
import copy
import json
import math

import numpy as np
import pytest

from tiltmap import paths
from tiltmap.scene import (Scene, SceneError, beam_origin_and_direction, synthetic_sweep)


@pytest.fixture(scope="module")
def office():
    return Scene.load(paths.SCENES / "office.json")


def test_beam_geometry_matches_the_shared_vectors():
    cases = json.loads((paths.VECTORS / "kinematics.json").read_text())["cases"]
    assert len(cases) > 100
    for c in cases:
        o, d = beam_origin_and_direction(math.radians(c["pan_deg"]), math.radians(c["tilt_deg"]),
                                         c["step"], (0.0, 0.0, 0.0), c["h0_mm"] / 1000.0)
        xyz_mm = (o + d * c["range_mm"] / 1000.0) * 1000.0
        assert np.allclose(xyz_mm, c["xyz_mm"], rtol=0, atol=1e-6), c


def test_a_higher_step_looks_left():
    # robot heading +x: step 640 (90° left of the front step 384) points along +y
    _, d = beam_origin_and_direction(0.0, 0.0, 640, (2.0, 3.0, 0.0), 1.0)
    assert d[1] == pytest.approx(1.0)
    # and the robot's heading turns it
    _, d = beam_origin_and_direction(0.0, 0.0, 384, (0.0, 0.0, math.pi / 2), 1.0)
    assert d[1] == pytest.approx(1.0)


def test_raycast_hits_the_nearest_face(office):
    # from the robot's tilt axis straight ahead (+x): the east wall's inner face at x = 8.0
    r, box = office.raycast(np.array([[2.0, 3.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]), return_box=True)
    assert r[0] == pytest.approx(6.0)
    assert office.boxes[box[0]].name == "wall_east"
    # straight down onto the floor; into the pit from above its centre: 0.5 m deeper
    assert office.raycast(np.array([2.0, 3.0, 1.0]), np.array([0.0, 0.0, -1.0]))[0] == pytest.approx(1.0)
    assert office.raycast(np.array([6.0, 1.5, 1.0]), np.array([0.0, 0.0, -1.0]))[0] == pytest.approx(1.5)
    # the table top hides the floor below it
    assert office.raycast(np.array([4.6, 4.0, 2.0]), np.array([0.0, 0.0, -1.0]))[0] == pytest.approx(1.25)
    assert office.raycast(np.array([2.0, 3.0, 1.0]), np.array([1.0, 0.0, 0.0]), max_range=5.0)[0] == math.inf


def test_exact_sweep_points_lie_on_surfaces(office):
    scans = synthetic_sweep(office, -45, 15, 0.5)
    assert len(scans) == 121
    points = np.concatenate([s["points"] for s in scans])
    assert len(points) > 50000
    assert office.distance_to_surfaces(points).max() < 1e-9


def test_boxes_come_and_go(office):
    data = copy.deepcopy(office.raw)
    for b in data["boxes"]:
        if b["name"] == "box":
            b["visible_until_s"] = 10.0
    scene = Scene.from_dict(data)
    o, d = np.array([[4.4, 1.4, 2.0]]), np.array([[0.0, 0.0, -1.0]])
    assert scene.raycast(o, d, t=5.0)[0] == pytest.approx(1.6)   # box top at 0.4
    assert scene.raycast(o, d, t=15.0)[0] == pytest.approx(2.0)  # floor


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.pop("mount"), "missing required key 'mount'"),
    (lambda d: d["boxes"][3].__setitem__("size", [1, 0, 1]), "box 'floor_6.5_0': size must be positive"),
    (lambda d: d["boxes"][0].__setitem__("center", [1, float("nan"), 0]), "box 'floor_0_0': center"),
    (lambda d: d["boxes"][1].pop("label"), "box 'floor_5.5_0': missing required key 'label'"),
    (lambda d: d["boxes"][1].update(yaw_deg=3, rpy_deg=[0, 0, 3]), "yaw_deg or rpy_deg"),
])
def test_bad_scenes_are_clear_errors(office, mutate, message):
    data = copy.deepcopy(office.raw)
    mutate(data)
    with pytest.raises(SceneError, match=message.replace("(", r"\(")):
        Scene.from_dict(data)


def test_rotated_box_truth():
    scene = Scene.from_dict({"robot": {"x": 0, "y": 0}, "mount": {"h0": 1.0}, "boxes": [
        {"name": "ramp", "center": [3, 0, 0.5], "size": [2, 2, 0.1], "rpy_deg": [0, -30, 0], "label": "other"}]})
    r = scene.raycast(np.array([3.0, 0.0, 3.0]), np.array([0.0, 0.0, -1.0]))[0]
    # the top face of a slab pitched by -30° (rising along +x) over its centre: 0.05/cos(30°) above it
    assert r == pytest.approx(3.0 - 0.5 - 0.05 / math.cos(math.radians(30)), abs=1e-9)
