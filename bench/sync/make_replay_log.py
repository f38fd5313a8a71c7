#!/usr/bin/env python3
"""Writes tests/data/sync_sweep.lcmlog: a small recorded sweep of office.json (LASER_SCAN,
PTU_MOTION, PTU_STATE, ROBOT_POSE) for the replay test and the benchmark, made without devsim
(see tests/unit/test_sync_common.synth_sweep_events).  Re-run only to change the committed log."""
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tests" / "unit"))

from test_sync_common import synth_sweep_events, write_lcmlog  # noqa: E402
from tiltmap import paths  # noqa: E402
from tiltmap.scene import Scene  # noqa: E402

out = Path(sys.argv[1]) if len(sys.argv) > 1 else REPO / "tests" / "data" / "sync_sweep.lcmlog"
out.parent.mkdir(parents=True, exist_ok=True)
events = synth_sweep_events(Scene.load(paths.SCENES / "office.json"))
write_lcmlog(out, events)
print(f"{out}: {len(events)} events, {out.stat().st_size} bytes")
