"""points.npz (docs/design.md §8) from the POINTS messages of an lcm-logger file.

Arrays, one row per world point of the run, in log order:
  xyz      N×3 float32  world frame, m
  origin   N×3 float32  the sensor origin of that point's beam, m
  variance N   float32  m², σ(m)² of the reading
  scan     N   int32    the scan's sequence number (point_cloud_t.scan_seq)
  t        N   float64  time of the reading, s (scan_start_utime + dt_s)
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from tiltmap import lcmlog
from tiltmap_lcm import point_cloud_t


def cloud_arrays(msg: point_cloud_t) -> dict[str, np.ndarray]:
    """The points.npz columns of one point_cloud_t."""
    n = msg.npoints
    xyz = np.asarray(msg.xyz, dtype=np.float32).reshape(n, 3)
    origins = np.asarray(msg.origins, dtype=np.float32).reshape(msg.norigins, 3)
    idx = np.asarray(msg.origin_index, dtype=np.int64)
    if n and (idx.min() < 0 or idx.max() >= msg.norigins):
        raise ValueError(f"POINTS of scan {msg.scan_seq}: origin_index out of range")
    return {
        "xyz": xyz,
        "origin": origins[idx] if n else np.zeros((0, 3), np.float32),
        "variance": np.asarray(msg.variance, dtype=np.float32),
        "scan": np.full(n, msg.scan_seq, dtype=np.int32),
        "t": msg.scan_start_utime * 1e-6 + np.asarray(msg.dt_s, dtype=np.float64),
    }


def read_points(lcmlog_path: str | Path, channel: str = "POINTS") -> dict[str, np.ndarray]:
    parts = [cloud_arrays(m) for m in lcmlog.decode_all(lcmlog_path, channel, point_cloud_t)]
    if not parts:
        return {"xyz": np.zeros((0, 3), np.float32), "origin": np.zeros((0, 3), np.float32),
                "variance": np.zeros(0, np.float32), "scan": np.zeros(0, np.int32),
                "t": np.zeros(0, np.float64)}
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def write_points_npz(lcmlog_path: str | Path, out_path: str | Path, channel: str = "POINTS") -> int:
    """Writes points.npz; returns the number of points."""
    arrays = read_points(lcmlog_path, channel)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out_path, **arrays)
    return len(arrays["variance"])
