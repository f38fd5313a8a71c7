"""The multi-host test's observer, run inside one of the host namespaces:
    observer.py URL OUT.json [--names a,b,...] [--timeout S]
waits for every service's heartbeat, sweeps (-30..0 deg), asks for the map and writes
{"missing": [...], "state": ..., "scans": ..., "cells": [[i, j], ...], "planes": n, "grid": bool}."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import pipeline_harness as H  # noqa: E402


def main() -> int:
    url, out = sys.argv[1], Path(sys.argv[2])
    names = ["laser_driver", "ptu_driver", "sync", "mls_map", "planes", "projection2d"]
    if "--names" in sys.argv:
        names = sys.argv[sys.argv.index("--names") + 1].split(",")
    c = H.Client(url)
    result = {"missing": [], "state": None, "scans": 0, "cells": [], "planes": None, "grid": False,
              "heartbeat_names": []}
    try:
        missing = c.wait_heartbeats(names, timeout=90.0)
        result["missing"] = sorted(missing)
        if not missing:
            st = c.sweep(timeout=60.0)
            if st is not None:
                result["state"], result["scans"] = int(st.state), int(st.scans)
                time.sleep(0.5)
                snap = c.snapshot()
                if snap is not None:
                    result["cells"] = sorted(map(list, H.cells(snap)))
                    t_end = time.monotonic() + 15
                    while time.monotonic() < t_end:
                        with c.listener.cond:
                            planes = [m for m in c.listener.messages["PLANES"] if m.snapshot_seq >= snap.seq]
                            grids = [m for m in c.listener.messages["NAV_GRID"] if m.snapshot_seq >= snap.seq]
                        if planes and grids:
                            break
                        time.sleep(0.2)
                    result["planes"] = planes[0].nplanes if planes else None
                    result["grid"] = bool(grids)
        with c.listener.cond:
            result["heartbeat_names"] = sorted({m.name for m in c.listener.messages["HEARTBEAT"]})
    finally:
        c.close()
        out.write_text(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
