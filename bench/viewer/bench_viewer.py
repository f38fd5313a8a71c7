"""Figures of the viewer and the renderer, one per line as `name: value unit` (bench/ convention):
the software renderer on a ~20 k-block map, and the server's translation of a snapshot of the same
size into the page's frame.  CPU seconds of this process, so other load does not count.

    .venv/bin/python bench/viewer/bench_viewer.py
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tests" / "data"))
import viewer_synth as vs  # noqa: E402

from tiltmap.render import render_image  # noqa: E402
from tiltmap.snapshot import encode_snapshot  # noqa: E402
from tiltmap.viewer_server import Translator  # noqa: E402
from tiltmap_lcm import mls_snapshot_t  # noqa: E402


def cpu(f, repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.process_time()
        f()
        best = min(best, time.process_time() - t)
    return best


def main() -> int:
    _, scans = vs.office_sweep_points(0.5)
    pts = np.concatenate([s["points"] for s in scans])
    office = vs.blocks_from_points(pts)
    big = vs.blocks_from_points(np.concatenate([pts, pts + [0, 7, 0], pts + [9, 0, 0]]))
    print(f"office_blocks: {office.nblocks} blocks")
    print(f"render_office: {cpu(lambda: render_image(office)):.3f} s")
    print(f"big_blocks: {big.nblocks} blocks")
    print(f"render_big: {cpu(lambda: render_image(big)):.3f} s")
    print(f"render_big_no_cutaway: {cpu(lambda: render_image(big, cutaway=False)):.3f} s")
    env = mls_snapshot_t()
    env.seq = 1
    data = encode_snapshot(big, env).encode()
    tr = Translator()
    frame = tr.translate("MLS_SNAPSHOT", data, 0)[1]
    print(f"snapshot_lcm_bytes_big: {len(data)} bytes")
    print(f"snapshot_frame_bytes_big: {len(frame)} bytes")
    print(f"snapshot_translate_big: {cpu(lambda: tr.translate('MLS_SNAPSHOT', data, 0), 5) * 1e3:.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
