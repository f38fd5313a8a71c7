"""Makes tests/data/projection_replay.lcmlog (run inside tools/netns-run): tools/record records the
bus while this publishes two MLS snapshots of simulated sweeps (the office, then the corridor) and,
between them, a PROJECTION_PARAMS for a 1 m robot.  test_projection_replay replays it through
projection2d twice and compares the NAV_GRID messages."""
from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

from tiltmap import paths
from tiltmap.evaluation import truth_grid as tg
from tiltmap.scene import Scene
from tiltmap.snapshot import encode_snapshot
from tiltmap.testbus import fresh_url
from tiltmap_lcm import mls_snapshot_t, projection_params_t

OUT = Path(__file__).resolve().parent / "projection_replay.lcmlog"


def snapshot(scene_name: str, geom: tg.GridGeometry, seq: int) -> mls_snapshot_t:
    scene = Scene.load(paths.SCENES / f"{scene_name}.json")
    _, _, body = tg.sweep_map(scene, geom)
    env = mls_snapshot_t()
    env.utime, env.seq, env.request_id, env.sweep_id, env.points_inserted = seq * 10_000_000, seq, 0, seq, 0
    return encode_snapshot(body, env)


def main() -> int:
    import lcm
    url = fresh_url()
    messages = [("MLS_SNAPSHOT", snapshot("office", tg.GridGeometry(1.0, -0.5, 0.05, 140, 140), 1))]
    p = projection_params_t()
    p.utime, p.robot_size_m, p.step_height_m = 15_000_000, 1.0, math.nan
    messages.append(("PROJECTION_PARAMS", p))
    messages.append(("MLS_SNAPSHOT", snapshot("corridor", tg.GridGeometry(2.0, -0.5, 0.05, 180, 70), 2)))
    rec = subprocess.Popen([str(paths.REPO / "tools/record"), "--out", str(OUT), "--channels",
                            "MLS_SNAPSHOT|PROJECTION_PARAMS", "--duration", "6", "--lcm-url", url])
    time.sleep(2.0)
    lc = lcm.LCM(url)
    for channel, msg in messages:
        lc.publish(channel, msg.encode())
        time.sleep(0.5)
    rec.wait(timeout=20)
    print(OUT, OUT.stat().st_size, "bytes")
    return rec.returncode


if __name__ == "__main__":
    sys.exit(main())
