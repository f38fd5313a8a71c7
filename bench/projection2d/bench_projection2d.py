"""The figures of bench/projection2d/run (see there)."""
from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

from tiltmap import paths
from tiltmap import truth_grid as tg
from tiltmap.scene import Scene
from tiltmap.snapshot import encode_snapshot
from tiltmap_lcm import mls_snapshot_t

REPS = 500


def main() -> int:
    scene = Scene.load(paths.SCENES / "office.json")
    # 400 x 400 cells of 5 cm centred on the robot, as the map server's default extent (docs/design.md §7).
    geom = tg.GridGeometry(scene.robot[0] - 10.0, scene.robot[1] - 10.0, 0.05, 400, 400)
    _, _, body = tg.sweep_map(scene, geom)
    env = mls_snapshot_t()
    env.utime, env.seq, env.request_id, env.sweep_id, env.points_inserted = 1, 1, 0, 0, 0
    with tempfile.TemporaryDirectory() as tmp:
        snap = Path(tmp) / "office.snapshot"
        snap.write_bytes(encode_snapshot(body, env).encode())
        figures = {}
        for robot in ("0.5", "1.0"):
            out = subprocess.run([str(paths.binary("tiltmap-projection2d-bench")), str(snap), str(REPS), robot],
                                 capture_output=True, text=True, check=True).stdout
            figures[robot] = dict(line.split(" ", 1) for line in out.strip().splitlines())
    ms = max(float(f["ms_per_grid"]) for f in figures.values())
    size = max(int(f["nav_grid_msg_bytes"]) for f in figures.values())
    raw = int(figures["0.5"]["mrpt_raw_bytes"])
    print(f"projection2d.ms_per_grid: {ms:.3f} ms")
    print(f"projection2d.nav_grid_msg_bytes: {size} bytes")
    print(f"projection2d.mrpt_raw_bytes: {raw} bytes")
    wall = max(float(f["wall_ms_per_grid"]) for f in figures.values())
    print(f"projection2d.wall_ms_per_grid: {wall:.3f} ms")
    print(f"projection2d.encode_ms: {float(figures['0.5']['encode_ms']):.2f} ms")
    print(f"projection2d.office_blocks: {body.nblocks} blocks")
    return 0


if __name__ == "__main__":
    sys.exit(main())
