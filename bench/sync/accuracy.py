"""sync's accuracy figures: devsim (noise off) sweeps office.json (-45..15 deg by 0.5) through the
real drivers; algorithms 3 and 2 convert the same scans; every point within 4.5 m is judged by
its distance to the scene's true surfaces.  Also sync's latency from its heartbeat."""
from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tests" / "unit"))

from test_sync_common import (alg2_displacement, chain_available, counters, run_chain_sweep,  # noqa: E402
                              truth_errors)
from tiltmap import paths  # noqa: E402
from tiltmap.scene import Scene  # noqa: E402
from tiltmap.testbus import Bus  # noqa: E402


def main() -> int:
    reason = chain_available()
    if reason:
        print(f"# sync accuracy skipped: {reason}")
        return 0
    scene_path = paths.SCENES / "office.json"
    with tempfile.TemporaryDirectory() as tmp:
        bus = Bus(Path(tmp))
        try:
            hb = bus.listen({"HEARTBEAT": __import__("tiltmap_lcm").heartbeat_t})
            clouds, final = run_chain_sweep(bus, scene_path, algorithms=(3, 2))
            beats = [m for m in hb.messages["HEARTBEAT"] if m.name == "sync3"]
        finally:
            bus.close()
    if final.state != 3:
        print(f"# sync accuracy: the sweep failed: {final.message}")
        return 1
    scene = Scene.load(scene_path)
    d3, d2 = truth_errors(scene, clouds[3]), truth_errors(scene, clouds[2])
    disp = alg2_displacement(clouds[2], clouds[3])
    print(f"sync.alg3_rms_mm: {np.sqrt(np.mean(d3 ** 2)) * 1e3:.3f} mm")
    print(f"sync.alg3_max_mm: {d3.max() * 1e3:.3f} mm")
    print(f"sync.alg2_rms_mm: {np.sqrt(np.mean(d2 ** 2)) * 1e3:.3f} mm")
    print(f"sync.alg2_max_mm: {d2.max() * 1e3:.3f} mm")
    print(f"sync.alg2_max_displacement_mm: {disp.max() * 1e3:.3f} mm")
    print(f"sync.sweep_scans: {len(clouds[3])} scans")
    print(f"sync.sweep_points: {sum(m.npoints for m in clouds[3])} points")
    if beats:
        c = counters(beats[-1])
        print(f"sync.latency_p50_us: {c.get('latency_p50_us', 0)} us")
        print(f"sync.latency_p99_us: {c.get('latency_p99_us', 0)} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
