"""points.npz (docs/design.md §8) from the POINTS of an lcm-logger file."""
from __future__ import annotations

import numpy as np

from test_sync_common import write_lcmlog
from tiltmap.points_npz import write_points_npz
from tiltmap_lcm import laser_scan_t, point_cloud_t


def cloud(seq, start_us, xyz, origins, origin_index, dt):
    m = point_cloud_t()
    m.utime, m.scan_seq, m.sweep_id, m.scan_start_utime = start_us + 100_000, seq, 1, start_us
    m.ground_truth, m.source = False, "sync"
    m.npoints = len(xyz)
    m.xyz = [list(p) for p in xyz]
    m.variance = [1e-4 * (k + 1) for k in range(len(xyz))]
    m.dt_s = list(dt)
    m.origin_index = list(origin_index)
    m.norigins = len(origins)
    m.origins = [list(o) for o in origins]
    return m


def test_points_npz_columns(tmp_path):
    a = cloud(7, 1_700_000_000_000_000, [(1, 2, 3), (4, 5, 6)], [(0, 0, 1), (0, 0, 1.001)], [0, 1], [0.01, 0.02])
    b = cloud(8, 1_700_000_000_100_000, [(7, 8, 9)], [(0.1, 0, 1)], [0], [0.05])
    other = laser_scan_t()
    other.nranges, other.ranges_mm = 0, []
    log = tmp_path / "bus.lcmlog"
    write_lcmlog(log, [(1, "POINTS", a.encode()), (2, "LASER_SCAN", other.encode()), (3, "POINTS", b.encode())])
    n = write_points_npz(log, tmp_path / "out" / "points.npz")
    assert n == 3
    z = np.load(tmp_path / "out" / "points.npz")
    assert sorted(z.files) == ["origin", "scan", "t", "variance", "xyz"]
    assert z["xyz"].dtype == np.float32 and z["xyz"].shape == (3, 3)
    assert z["origin"].dtype == np.float32 and z["origin"].shape == (3, 3)
    assert z["variance"].dtype == np.float32 and z["scan"].dtype == np.int32 and z["t"].dtype == np.float64
    np.testing.assert_allclose(z["xyz"][2], [7, 8, 9])
    np.testing.assert_allclose(z["origin"][1], [0, 0, 1.001], rtol=1e-6)
    assert list(z["scan"]) == [7, 7, 8]
    np.testing.assert_allclose(z["t"], [1_700_000_000.01, 1_700_000_000.02, 1_700_000_000.15], atol=1e-6)


def test_points_npz_empty_log(tmp_path):
    log = tmp_path / "empty.lcmlog"
    write_lcmlog(log, [])
    assert write_points_npz(log, tmp_path / "points.npz") == 0
    z = np.load(tmp_path / "points.npz")
    assert z["xyz"].shape == (0, 3) and z["t"].dtype == np.float64
