"""Deterministic replay: the committed log tests/data/projection_replay.lcmlog (two MLS snapshots and
a robot-size change, made by tests/data/projection_make_replay_log.py with tools/record) played
through projection2d twice with lcm-logplayer gives byte-identical NAV_GRID messages."""
from __future__ import annotations

import subprocess
from pathlib import Path

from tiltmap import nav_io, paths
from tiltmap_lcm import heartbeat_t, nav_grid_t

LOG = Path(__file__).resolve().parent / "data" / "projection_replay.lcmlog"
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
    grids = [nav_io.decode_nav_grid(nav_grid_t.decode(b)) for b in first]
    assert [g.snapshot_seq for g in grids] == [1, 1, 2]
    assert [round(g.robot_size, 2) for g in grids] == [0.5, 1.0, 1.0]
    assert [g.utime for g in grids] == [10_000_000, 10_000_000, 20_000_000]  # the snapshots' times
    # The tall robot's grid has more obstacles (the table) from the same map.
    assert grids[1].counts[nav_io.OBSTACLE] > grids[0].counts[nav_io.OBSTACLE] + 100
    assert grids[2].counts[nav_io.NEGATIVE] > 500  # the corridor's stair well
