"""The figures of bench/projection2d/run (see there)."""
from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

from tiltmap import paths
from tiltmap.evaluation import truth_grid as tg
from tiltmap.scene import Scene
from tiltmap.snapshot import encode_snapshot
from tiltmap_lcm import mls_snapshot_t

REPS = 1400
ROUNDS = 14


def main(reps: int = REPS, rounds: int = ROUNDS) -> int:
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
            out = subprocess.run([str(paths.binary("tiltmap-projection2d-bench")), str(snap), str(reps), robot,
                                  "--pose", str(scene.robot[0]), str(scene.robot[1]), "--rounds", str(rounds)],
                                 capture_output=True, text=True, check=True).stdout
            figures[robot] = dict(line.split(" ", 1) for line in out.strip().splitlines())
    worst = lambda key: max(float(f[key]) for f in figures.values())  # noqa: E731
    print(f"projection2d.ms_per_grid: {worst('ms_per_grid'):.3f} ms")
    print(f"projection2d.ms_per_grid_floor_rule: {worst('ms_per_grid_floor'):.3f} ms")
    print(f"projection2d.ms_snapshot_to_grid: {worst('ms_snapshot_to_grid'):.3f} ms")
    print(f"projection2d.ms_snapshot_to_grid_before: {worst('ms_snapshot_to_grid_before'):.3f} ms")
    print(f"projection2d.nav_grid_msg_bytes: {max(int(f['nav_grid_msg_bytes']) for f in figures.values())} bytes")
    print(f"projection2d.mrpt_raw_bytes: {int(figures['0.5']['mrpt_raw_bytes'])} bytes")
    print(f"projection2d.wall_ms_per_grid: {worst('wall_ms_per_grid'):.3f} ms")
    print(f"projection2d.office_blocks: {body.nblocks} blocks")
    for robot, f in figures.items():
        print(f"projection2d.status_robot_{robot.replace('.', '_')}: {f['status']} (ground {f['ground_z']} m)")
    return 0


if __name__ == "__main__":
    sys.exit(main(*(int(a) for a in sys.argv[1:3])))
