"""`tiltmap replay LOG --only STAGE` (tools/tiltmap/stage_replay.py, docs/stages.md): one stage
against the demo's log.  For planes, mls_map and projection2d: a parameter changed shows in the
comparison, the same parameter at its recorded value gives "no difference".  Also: the recorded
pace, a stage swapped for the Python example in the replay, `--against` between two logs, and the
comparisons themselves on made-up inputs.

The demo's log is made once per session (`./tiltmap run --scene scenes/office.json`, ~25 s); each
replay takes a few seconds."""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tiltmap import paths
from tiltmap.nav_io import NavGrid
from tiltmap.png import read_png
from tiltmap.stage_replay import compare_grids, compare_planes, parameter_arguments, split_overrides
from tiltmap_lcm import plane_list_t, plane_t

REPO = paths.REPO


@pytest.fixture(scope="session")
def demo(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("demo") / "office"
    r = subprocess.run([REPO / "tiltmap", "run", "--scene", paths.SCENES / "office.json", "--out", out],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return out / "bus.lcmlog"


def replay(log: Path, out: Path, stage: str, *args: str, fast: bool = True) -> tuple[str, dict]:
    cmd = [REPO / "tiltmap", "replay", log, "--only", stage, "--out", out, *args] + (["--fast"] if fast else [])
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    text = (out / "comparison.txt").read_text()
    assert r.stdout == text
    return text, json.loads((out / "comparison.json").read_text())


CASES = {  # stage: (parameter, another value, its recorded value)
    "planes": ("planes.min_inliers", "300", "50"),
    "mls_map": ("mls_map.carve_margin_sigmas", "1", "3"),
    "projection2d": ("projection2d.step_height", "200", "100"),
}


@pytest.mark.parametrize("stage", list(CASES))
def test_a_changed_parameter_shows_and_the_recorded_value_gives_no_difference(demo, tmp_path, stage):
    key, other, recorded = CASES[stage]
    text, report = replay(demo, tmp_path / "other", stage, "--set", f"{key}={other}")
    assert not text.startswith(f"{stage}: no difference"), text
    assert report["comparison"]["different"]
    assert any(f"={other}" in a for a in report["command"])  # given to the stage as --set KEY=VALUE
    c = report["comparison"]
    if stage == "planes":   # the table (~200 blocks) is smaller than 300 blocks
        assert any(p["label"] == "table" for p in c["lost"]) and not c["added"], text
        assert (tmp_path / "other" / "planes.json").exists()
    elif stage == "mls_map":
        assert c["added"] + c["removed"] + c["moved"] > 100, text
        rc = c["ray_consistency"]
        assert rc["before"]["value"] > 0.9 and rc["after"]["value"] < rc["before"]["value"] - 0.05, text
        assert "ray consistency before" in text and "ray consistency after" in text
    else:
        assert c["header_changed"]["step_height"] == [pytest.approx(0.1), pytest.approx(0.2)]
        assert c["changed"] > 0 and sum(v["gained"] for v in c["per_class"].values()) == c["changed"]
        png = read_png(tmp_path / "other" / "grid_diff.png")
        assert png.shape[0] > 100 and png.shape[1] > 100
    text, report = replay(demo, tmp_path / "recorded", stage, "--set", f"{key}={recorded}")
    assert text.splitlines()[0] == f"{stage}: no difference", text
    assert report["fed"]["timeouts"] == 0
    if report["per_snapshot"]:  # every snapshot both answered, not only the last
        assert report["per_snapshot"]["compared"] >= 5 and report["per_snapshot"]["differ"] == 0


def test_at_the_recorded_pace_the_same_stage_gives_the_same_output(demo, tmp_path):
    text, report = replay(demo, tmp_path / "paced", "planes", "--speed", "4", fast=False)
    assert text.splitlines()[0] == "planes: no difference", text
    assert not report["fast"] and report["fed"]["feed_s"] > 1.0  # the snapshots span ~14 s of the log


def test_the_python_example_replayed_in_place_of_planes(demo, tmp_path):
    """The researcher's loop: my stage on the recorded input, against the C++ stage's output."""
    text, report = replay(demo, tmp_path / "mine", "planes",
                          "--set", "planes.command=${python} tools/examples/planes_ransac.py",
                          "--set", "planes.min_inliers=60")
    assert report["command"][1:] == ["tools/examples/planes_ransac.py", "--set", "min_inliers=60"]
    assert "mls_snapshot_in" in report["stage_counters"]  # the kit's counters: it ran
    c = report["comparison"]
    assert c["after_planes"] >= 3 and c["matched"], text
    floor = [m for m in c["matched"] if m["before"]["label"] == "floor"]
    assert floor and floor[0]["after"]["label"] == "floor" and floor[0]["angle_deg"] < 1.0


def test_against_compares_two_logs_without_starting_anything(demo, tmp_path):
    replay(demo, tmp_path / "changed", "projection2d", "--set", "projection2d.step_height=200")
    text, report = replay(demo, tmp_path / "cmp", "projection2d", "--against", tmp_path / "changed" / "bus.lcmlog",
                          fast=False)
    assert report["mode"] == "against" and report["comparison"]["different"]
    assert report["comparison"]["header_changed"]["step_height"] == [pytest.approx(0.1), pytest.approx(0.2)]
    text, _ = replay(demo, tmp_path / "self", "planes", "--against", demo, fast=False)
    assert text.splitlines()[0] == "planes: no difference"


def test_bad_requests_are_refused_plainly(demo, tmp_path):
    def run(*args):
        return subprocess.run([REPO / "tiltmap", "replay", demo, "--out", tmp_path / "x", *args],
                              capture_output=True, text=True, timeout=60)
    r = run("--only", "sync")
    assert r.returncode == 2 and "one of planes, projection2d, mls_map" in r.stderr
    r = run("--only", "planes", "--set", "mls_map.carve_margin_sigmas=1")
    assert r.returncode == 2 and "only planes runs" in r.stderr
    r = run("--only", "planes", "--against", demo, "--set", "planes.min_inliers=3")
    assert r.returncode == 2
    r = subprocess.run([REPO / "tiltmap", "replay", REPO / "tests" / "data" / "mls_replay_small.lcmlog",
                        "--only", "planes", "--out", tmp_path / "y"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "has no MLS_SNAPSHOT" in r.stderr


# ----------------------------------------------------------------------------- the comparisons
def plane(pid, normal, point, n=100, label=plane_t.WALL):
    p = plane_t()
    p.id, p.normal, p.point, p.label = pid, list(normal), list(point), label
    p.inlier_block, p.ninliers = list(range(pid * 1000, pid * 1000 + n)), n
    p.axis_u = p.axis_v = [0.0, 0.0, 0.0]
    return p


def planes(*ps):
    m = plane_list_t()
    m.planes, m.nplanes = list(ps), len(ps)
    return m


def test_planes_are_matched_by_normal_and_offset():
    tilt = np.radians(2.0)
    before = planes(plane(0, (0, 0, 1), (1, 1, 0), label=plane_t.FLOOR), plane(1, (1, 0, 0), (3, 0, 1)),
                    plane(2, (0, 1, 0), (0, 5, 1)))
    after = planes(plane(0, (0, -1, 0), (0, 5.02, 1)),                       # the wall at y=5, 2 cm on, flipped
                   plane(1, (0, np.sin(tilt), np.cos(tilt)), (1, 1, 0), label=plane_t.FLOOR),  # floor tilted 2 deg
                   plane(2, (0, 0, 1), (2, 2, 0.75), label=plane_t.TABLE))  # a table appears
    c = compare_planes(before, after)
    assert [p["id"] for p in c["lost"]] == [1] and [p["label"] for p in c["added"]] == ["table"]
    moves = {m["before"]["id"]: m for m in c["matched"]}
    assert moves[0]["angle_deg"] == pytest.approx(2.0, abs=1e-6) and moves[0]["moved"]
    assert moves[2]["offset_m"] == pytest.approx(0.02, abs=1e-9) and moves[2]["angle_deg"] < 1e-6
    assert c["different"]
    assert not compare_planes(before, before)["different"]


def test_grids_are_compared_cell_by_cell_on_their_union():
    a = NavGrid(np.array([[1, 1, 2], [0, 1, 3]], np.int8), 0.5, 0.0, 0.0, 0.5, 0.1, 1, 1, b"")
    b = NavGrid(np.array([[1, 2, 2, 1], [0, 1, 1, 1]], np.int8), 0.5, 0.0, 0.0, 0.5, 0.1, 1, 1, b"")
    c = compare_grids(a, b, None)
    # (0,1) free->obstacle, (1,2) negative->free, and b's new column: 2 unknown->free
    assert c["changed"] == 4 and c["cells"] == 8
    assert c["per_class"]["free"]["gained"] == 3 and c["per_class"]["obstacle"]["gained"] == 1
    assert c["per_class"]["negative obstacle"]["lost"] == 1 and not c["same_geometry"]
    assert not compare_grids(a, a, None)["different"]


def test_parameters_are_spelt_as_the_stage_spells_them():
    fields, params = split_overrides("planes", ["planes.command=python3 x.py", "planes.min_inliers=80",
                                                "planes.ready=started"])
    assert fields == ["planes.command=python3 x.py", "planes.ready=started"] and params == [("min_inliers", "80")]
    planes_argv = ["tiltmap-planes", "--config", str(REPO / "services/planes/planes.toml"),
                   "--set", "planes.robot_pos_x=2000"]
    assert parameter_arguments("planes", planes_argv, [("min_inliers", "80"), ("robot_pos_x", "1")])[0] == \
        ["--set", "planes.min_inliers=80", "--set", "planes.robot_pos_x=1"]
    grid_argv = ["tiltmap-projection2d", "--config", str(REPO / "services/projection2d/projection2d.toml")]
    assert parameter_arguments("projection2d", grid_argv, [("step_height", "200"), ("scan_gap", "3")])[0] == \
        ["--set", "step_height=200", "--set", "projection2d.scan_gap=3"]
    assert parameter_arguments("planes", ["python", "mine.py"], [("min_inliers", "80")])[0] == \
        ["--set", "min_inliers=80"]  # a kit stage: its own names
