"""bench/load/run: see the script.  Options: --seconds S per stage (default 4), --rates X..."""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from tiltmap import loadgen, paths
from tiltmap.testbus import Bus


def start(bus: Bus, work: Path):
    mls = bus.spawn([paths.binary("tiltmap-mls-map"), "--config", paths.REPO / "services/mls_map/mls_map.toml",
                     "--set", f"checkpoint_dir={work}/ckpt", "--set", "snapshot_period_s=0.2"], "mls_map")
    sync = bus.spawn([paths.binary("tiltmap-sync"), "--config", paths.REPO / "services/sync/sync.toml",
                      "--set", "robot_pos_x=2000", "--set", "robot_pos_y=3000"], "sync")
    time.sleep(1.5)
    return mls, sync


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--seconds", type=float, default=4.0)
    p.add_argument("--rates", type=float, nargs="+", default=[1, 2, 5, 10, 20, 40, 80])
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as d:
        bus = Bus(Path(d))
        try:
            mls, sync = start(bus, Path(d))
            cnt = loadgen.heartbeat_counters(bus.url, "mls_map")
            limit = 0.0
            for x in args.rates:
                r = loadgen.run_points(bus.url, x, args.seconds, mls.pid, counters_of=cnt)
                print("\n".join(r.lines()), flush=True)
                limit = max(limit, r.achieved)
            print(f"load.mls_map.limit: {limit:.0f} points/s")
            print(f"load.mls_map.limit_x_device: {limit / loadgen.DEVICE_POINTS_S:.1f} x")
            cs = loadgen.heartbeat_counters(bus.url, "sync")
            r = loadgen.run_scans(bus.url, 10, args.seconds, sync.pid, counters_of=cs)
            print("\n".join(r.lines()), flush=True)
        finally:
            bus.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
