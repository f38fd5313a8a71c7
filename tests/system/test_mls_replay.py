"""Deterministic replay: a small committed log (tests/data/mls_replay_small.lcmlog, 16
scans of the office sweep and the sweep's DONE) played twice with lcm-logplayer through fresh
servers gives byte-identical snapshots; the offline --replay prints the benchmark's figures."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # golden.py
import golden
import pytest
from tiltmap import paths
from tiltmap.figures import parse as parse_figures
from tiltmap.snapshot import decode_snapshot
from tiltmap_lcm import heartbeat_t, mls_snapshot_t

BINARY = Path(os.environ.get("MLS_MAP_BINARY", paths.binary("tiltmap-mls-map")))
LOG = paths.REPO / "tests" / "data" / "mls_replay_small.lcmlog"
PLAYER = paths.REPO / ".venv" / "bin" / "lcm-logplayer"


def play_once(bus, workdir: Path, name: str) -> bytes:
    listener = bus.listen({"MLS_SNAPSHOT": mls_snapshot_t, "HEARTBEAT": heartbeat_t})
    bus.spawn([BINARY, "--config", paths.REPO / "services/mls_map/mls_map.toml", "--set",
               f'checkpoint_dir="{workdir / name}"', "--set", "restore=false", "--set", "snapshot_period_s=0",
               "--set", "checkpoint_period_s=0"], name)
    listener.wait_for("HEARTBEAT", lambda m: m.name == "mls_map", timeout=15)
    r = subprocess.run([str(PLAYER), "-s", "1.0", "-l", bus.url, str(LOG)], timeout=60, capture_output=True)
    assert r.returncode == 0, r.stderr
    snap = listener.wait_for("MLS_SNAPSHOT", lambda m: m.request_id == 0 and m.sweep_id == 7, timeout=15)
    time.sleep(0.3)
    with listener.cond:
        raws = list(listener.raw["MLS_SNAPSHOT"])
    assert len(raws) == 1, "exactly one snapshot: the end of the sweep"
    for p in list(bus.processes):
        bus.stop(p)
    assert snap.points_inserted > 1000
    return raws[0]


def test_replay_through_logplayer_twice_is_identical(bus, tmp_path):
    first = play_once(bus, tmp_path, "run1")
    second = play_once(bus, tmp_path, "run2")
    assert first == second
    golden.check("mls_map.replay_small.MLS_SNAPSHOT", [first])
    body = decode_snapshot(mls_snapshot_t.decode(first))
    assert body.nblocks > 300


@pytest.mark.timing
def test_offline_replay_prints_the_figures(tmp_path):
    out = tmp_path / "map.mlsck"
    r = subprocess.run([str(BINARY), "--config", str(paths.REPO / "services/mls_map/mls_map.toml"),
                        "--replay", str(LOG), "--replay-out", str(out)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    figures = parse_figures(r.stdout)
    for name in ("mls.points_per_s", "mls.us_per_scan", "mls.map_bytes", "mls.ray_consistency",
                 "mls.ray_consistency_holdout"):
        assert name in figures
    assert figures["mls.replay_scans"] == 16
    assert figures["mls.points_per_s"] > 50_000
    assert figures["mls.ray_consistency"] > 0.95
    assert out.stat().st_size > 1000
