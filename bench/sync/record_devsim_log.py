#!/usr/bin/env python3
"""Records tests/data/sync_devsim_sweep.lcmlog: a short real sweep (office.json, -30..-20 deg by
0.5, noise off) from devsim through the real laser and PTU drivers, sync running it, logged by
lcm-logger on LASER_SCAN|PTU_MOTION|PTU_STATE|ROBOT_POSE (the inputs sync needs to replay).
Run inside tools/netns-run; re-run only to change the committed log."""
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tests" / "unit"))

from test_sync_common import run_chain_sweep  # noqa: E402
from tiltmap import paths  # noqa: E402
from tiltmap.testbus import Bus  # noqa: E402

out = Path(sys.argv[1]) if len(sys.argv) > 1 else REPO / "tests" / "data" / "sync_devsim_sweep.lcmlog"
with tempfile.TemporaryDirectory() as tmp:
    bus = Bus(Path(tmp))
    raw = Path(tmp) / "raw.lcmlog"
    logger = bus.spawn([REPO / ".venv" / "bin" / "lcm-logger", "-q", "-f", "-l", bus.url,
                        "-c", "LASER_SCAN|PTU_MOTION|PTU_STATE|ROBOT_POSE", raw], "logger")
    try:
        clouds, final = run_chain_sweep(bus, paths.SCENES / "office.json", algorithms=(3,),
                                        tilt_init=-30.0, tilt_end=-20.0, tilt_inc=0.5)
        time.sleep(0.3)
    finally:
        bus.stop(logger)
        bus.close()
    if final.state != 3:
        sys.exit(f"sweep failed: {final.message}")
    # Keep from just before the sweep's first scan (the move to the start is over) to its end.
    import lcm
    first = min(m.scan_start_utime for m in clouds[3]) - 250_000
    last = max(m.scan_start_utime for m in clouds[3]) + 300_000
    src = lcm.EventLog(str(raw), "r")
    dst = lcm.EventLog(str(out), "w", overwrite=True)
    n = 0
    for e in src:
        if first <= e.timestamp <= last:
            dst.write_event(e.timestamp, e.channel, e.data)
            n += 1
    dst.close()
    print(f"{out}: {n} events, {out.stat().st_size} bytes, {len(clouds[3])} scans in the sweep")
