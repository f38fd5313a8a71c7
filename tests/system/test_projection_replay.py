"""Deterministic replay: the committed log tests/data/projection_replay.lcmlog (two MLS snapshots and
a robot-size change, made by tests/data/projection_make_replay_log.py with tools/record) played
through projection2d twice with lcm-logplayer gives byte-identical NAV_GRID messages."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # golden.py
import golden
from tiltmap import nav_io, paths
from tiltmap_lcm import heartbeat_t, nav_grid_t

LOG = Path(__file__).resolve().parents[1] / "data" / "projection_replay.lcmlog"
PLAYER = paths.REPO / ".venv" / "bin" / "lcm-logplayer"


def replay_once(bus, k: int) -> list[bytes]:
    listener = bus.listen({"NAV_GRID": nav_grid_t, "HEARTBEAT": heartbeat_t})
    proc = bus.spawn([paths.binary("tiltmap-projection2d"), "--config",
                      paths.REPO / "services/projection2d/projection2d.toml"], f"projection2d-{k}")
    listener.wait_for("HEARTBEAT", lambda m: m.name == "projection2d" and m.pid == proc.pid, timeout=10)
    subprocess.run([str(PLAYER), "-s", "4", "-l", bus.url, str(LOG)], check=True, timeout=60)
    listener.wait_for("NAV_GRID", timeout=10, count=3)  # snapshot 1, the new robot size, snapshot 2
    bus.stop(proc)
    listener.close()
    return list(listener.raw["NAV_GRID"])


def test_replay_twice_gives_identical_grids(bus):
    first = replay_once(bus, 1)
    second = replay_once(bus, 2)
    assert len(first) == len(second) == 3
    assert first == second
    golden.check("projection2d.replay.NAV_GRID", first)
    grids = [nav_io.decode_nav_grid(nav_grid_t.decode(b)) for b in first]
    assert [g.snapshot_seq for g in grids] == [1, 1, 2]
    assert [round(g.robot_size, 2) for g in grids] == [0.5, 1.0, 1.0]
    assert [g.utime for g in grids] == [10_000_000, 10_000_000, 20_000_000]  # the snapshots' times
    # The tall robot's grid has more obstacles (the table) from the same map.
    assert grids[1].counts[nav_io.OBSTACLE] > grids[0].counts[nav_io.OBSTACLE] + 100
    assert grids[2].counts[nav_io.NEGATIVE] > 500  # the corridor's stair well


def test_grid_save_from_the_bus_and_from_a_log(bus, tmp_path):
    """./tiltmap grid save writes the docs/design.md §8 files from the next NAV_GRID on the bus, and the same
    files from a log."""
    import lcm
    import numpy as np
    listener = bus.listen({"NAV_GRID": nav_grid_t, "HEARTBEAT": heartbeat_t})
    bus.spawn([paths.binary("tiltmap-projection2d"), "--config",
               paths.REPO / "services/projection2d/projection2d.toml"], "projection2d")
    listener.wait_for("HEARTBEAT", lambda m: m.name == "projection2d", timeout=10)
    saver = bus.spawn([paths.REPO / "tiltmap", "grid", "save", tmp_path / "bus", "--timeout", "30"], "grid-save")
    import time
    time.sleep(1.5)  # the saver is listening
    subprocess.run([str(PLAYER), "-s", "4", "-l", bus.url, str(LOG)], check=True, timeout=60)
    assert saver.wait(30) == 0, bus.log_of(saver)
    first = listener.wait_for("NAV_GRID", timeout=10)
    log = lcm.EventLog(str(tmp_path / "grids.lcmlog"), "w", overwrite=True)
    log.write_event(1, "NAV_GRID", first.encode())
    log.close()
    r = subprocess.run([str(paths.REPO / "tiltmap"), "grid", "save", str(tmp_path / "log"), "--from",
                        str(tmp_path / "grids.lcmlog")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    for d in ("bus", "log"):
        for name in ("nav_grid.gridmap", "nav_grid.png", "nav_grid.pgm", "nav_grid.yaml", "nav_classes.pgm"):
            assert (tmp_path / d / name).stat().st_size > 0, (d, name)
        assert (tmp_path / d / "nav_grid.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "bus" / "nav_grid.gridmap").read_bytes() == (tmp_path / "log" / "nav_grid.gridmap").read_bytes()
    back = nav_io.read_nav_files(tmp_path / "log")
    grid = nav_io.decode_nav_grid(first)
    assert np.array_equal(back["classes"], grid.classes)
    pgm = back["occupancy_pgm"]
    assert set(np.unique(pgm)) <= {0, 205, 254}
    assert np.array_equal(pgm == 254, grid.classes == nav_io.FREE)
    yaml = (tmp_path / "log" / "nav_grid.yaml").read_text()
    assert "image: nav_grid.pgm" in yaml and "resolution: 0.050000" in yaml
