"""A stage swapped for a kit-based Python example by one `--set` of `tiltmap run` (docs/stages.md):
the office mapped with tools/examples/planes_ransac.py as the planes stage, then with
tools/examples/projection_floor.py as projection2d.  The run's planes.json (nav_classes.pgm) must be
exactly what the example computes from the run's final snapshot, the stage's heartbeat must be the
kit's, and the C++ stage must not have run.  ~25 s per run."""
from __future__ import annotations

import json
import runpy
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tiltmap import lcmlog, nav_io, paths, planes_io
from tiltmap_lcm import heartbeat_t, mls_snapshot_t, nav_grid_t, plane_list_t

REPO = paths.REPO
EXAMPLES = REPO / "tools" / "examples"


def run_office(out: Path, swap: str) -> dict:
    r = subprocess.run([REPO / "tiltmap", "run", "--scene", paths.SCENES / "office.json", "--out", out,
                        "--set", swap], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads((out / "summary.json").read_text())


def example(name: str):
    """The example's Stage, configured as the swapped command ran it."""
    stage = runpy.run_path(str(EXAMPLES / name), run_name="example")["stage"]
    return stage


def snapshot(log: Path, seq: int) -> mls_snapshot_t:
    snaps = [s for s in lcmlog.decode_all(log, "MLS_SNAPSHOT", mls_snapshot_t) if s.seq == seq]
    assert snaps, f"no MLS_SNAPSHOT {seq} in {log}"
    return snaps[-1]


def assert_the_kit_ran_it(out: Path, summary: dict, stage: str, cxx_binary: str, script: str) -> None:
    counters = summary["services"][stage]["counters"]
    assert counters.get("mls_snapshot_in", 0) >= 1 and "handler_exceptions" not in counters, counters
    log = (out / "logs" / f"{stage}.log").read_text()
    assert script in log.splitlines()[0] and cxx_binary not in log  # the supervisor's start line
    assert "reads MLS_SNAPSHOT" in log


def test_planes_swapped_for_the_python_example(tmp_path):
    out = tmp_path / "ransac"
    summary = run_office(out, "planes.command=${python} tools/examples/planes_ransac.py")
    assert_the_kit_ran_it(out, summary, "planes", "tiltmap-planes", "tools/examples/planes_ransac.py")
    planes = planes_io.read_planes_json(out / "planes.json")
    # the PLANES message planes.json came from, and the snapshot it answered
    msgs = [m for m in lcmlog.decode_all(out / "bus.lcmlog", "PLANES", plane_list_t)
            if planes_io.planes_to_json_list(m) == planes]
    assert msgs, "planes.json is none of the PLANES on the bus"
    stage = example("planes_ransac.py")
    stage.configure([])
    published = stage.handle("MLS_SNAPSHOT", snapshot(out / "bus.lcmlog", msgs[-1].snapshot_seq))
    assert [ch for ch, _ in published] == ["PLANES"]
    on_the_bus = plane_list_t.decode(published[0][1].encode())  # float32 fields as they travel
    assert planes_io.planes_to_json_list(on_the_bus) == planes  # exactly the example's planes
    labels = sorted(p["label"] for p in planes)
    assert "floor" in labels and labels.count("wall") >= 2, labels
    floor = max((p for p in planes if p["label"] == "floor"), key=lambda p: len(p["inliers"]))
    assert abs(floor["point"][2]) < 0.03 and floor["normal"][2] > 0.99


def test_projection_swapped_for_the_python_example(tmp_path):
    out = tmp_path / "floorgrid"
    swap = "projection2d.command=${python} tools/examples/projection_floor.py --set robot_size=${robot_size_mm}"
    summary = run_office(out, swap)
    assert_the_kit_ran_it(out, summary, "projection2d", "tiltmap-projection2d", "tools/examples/projection_floor.py")
    grids = lcmlog.decode_all(out / "bus.lcmlog", "NAV_GRID", nav_grid_t)
    assert grids and all(g.n_mrpt_bytes == 0 for g in grids)  # the example leaves MRPT's grid out
    # nav takes such a grid (it makes MRPT's grid from the classes) and refuses none of them
    beats = [h for h in lcmlog.decode_all(out / "bus.lcmlog", "HEARTBEAT", heartbeat_t) if h.name == "nav"]
    nav = dict(zip(beats[-1].counter_names, beats[-1].counter_values))
    assert nav.get("grids_in", 0) >= 1 and nav.get("rejected_grid", 0) == 0, nav
    files = nav_io.read_nav_files(out)
    final = [g for g in grids if np.array_equal(nav_io.decode_nav_grid(g).classes, files["classes"])]
    assert final, "nav_classes.pgm is none of the NAV_GRIDs on the bus"
    g = final[-1]
    stage = example("projection_floor.py")
    stage.configure(["--set", "robot_size=500"])  # ./tiltmap run's default robot, 0.5 m
    published = stage.handle("MLS_SNAPSHOT", snapshot(out / "bus.lcmlog", g.snapshot_seq))
    assert [ch for ch, _ in published] == ["NAV_GRID"]
    mine = published[0][1]
    assert mine.encode() == g.encode()  # every field, as the run's grid
    assert np.array_equal(nav_io.decode_nav_grid(mine).classes, files["classes"])
    assert summary["grid"] == dict(zip(("unknown", "free", "obstacle", "negative"), mine.counts))
    assert abs(mine.robot_size_m - 0.5) < 1e-6 and abs(mine.step_height_m - 0.1) < 1e-6
    assert mine.status == nav_grid_t.STATUS_NO_POSE and mine.status_detail
    counts = dict(zip(("unknown", "free", "obstacle", "negative"), mine.counts))
    assert counts["free"] > 3000 and counts["obstacle"] > 200 and counts["negative"] > 50, counts


@pytest.mark.parametrize("name,types", [("planes_ransac.py", ("plane_list_t", "plane_t")),
                                        ("projection_floor.py", ("nav_grid_t",))])
def test_examples_fill_every_field_of_their_output(name, types, monkeypatch):
    """Every field of the output type (as generated from lcmtypes/ now) is set by the example: the
    output types are made to start with a marker in every field, and none may be left."""
    import tiltmap_lcm
    from tiltmap.scene import Scene
    unset = object()
    for type_name in types:
        cls = getattr(tiltmap_lcm, type_name)
        monkeypatch.setattr(cls, "__init__", lambda self, cls=cls: [setattr(self, f, unset) for f in cls.__slots__]
                            and None)
    scene = Scene.load(paths.SCENES / "office.json")
    snap = planes_io.snapshot_msg(planes_io.blocks_from_faces(scene, spacing=0.04), seq=3, utime=3_000_000)
    stage = example(name)
    stage.configure([])
    (_, msg), = stage.handle("MLS_SNAPSHOT", snap)

    def left(m, where: str) -> list[str]:
        out = []
        for f in type(m).__slots__:
            v = getattr(m, f)
            if v is unset:
                out.append(f"{where}{f}")
            for k, item in enumerate(v if isinstance(v, list) else []):
                if hasattr(type(item), "__slots__"):
                    out += left(item, f"{where}{f}[{k}].")
        return out
    assert left(msg, f"{type(msg).__name__}.") == []
    type(msg).decode(msg.encode())  # and it encodes
