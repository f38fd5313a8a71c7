"""The benchmark programs in a bounded form: on small committed inputs and with few repeats they
start, read their input, run every method they compare (ours and the baseline in the same
program) and print every figure `make bench` reports.  Their timings are not judged here (they
depend on the machine; `make bench` prints them); what is judged does not depend on it."""
from __future__ import annotations

import json
import subprocess

from tiltmap import paths
from tiltmap.figures import parse as figures

MLS_LOG = paths.REPO / "tests" / "data" / "mls_replay_small.lcmlog"  # 16 scans of the office sweep
PLANES_LOG = paths.REPO / "tests" / "data" / "planes_replay.lcmlog"  # two corridor snapshots


def test_mls_bench_runs_both_maps_and_prints_its_figures():
    r = subprocess.run([str(paths.binary("tiltmap-mls-bench")), str(MLS_LOG), "-8.0", "-7.0"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    f = figures(r.stdout)
    assert f["mls.bench_scans"] == 16 and f["mls.bench_points"] > 1000, r.stdout
    for name in ("mls.points_per_s", "mls.us_per_scan", "mls.office_map_bytes", "mls.us_per_scan_25mm",
                 "octomap.points_per_s", "octomap.memory_bytes", "mls.speedup_vs_octomap",
                 "mls.speedup_vs_octomap_median_round", "mls.speedup_vs_octomap_25mm"):
        assert f.get(name, 0) > 0, (name, r.stdout)
    # The same points in both: the MLS grid holds them in less memory than OctoMap's tree, and
    # the finer grid in more than the coarse one.
    assert f["mls.office_map_bytes"] < f["octomap.memory_bytes"]
    assert f["mls.map_bytes_25mm"] > f["mls.office_map_bytes"]


def test_mls_bench_refuses_a_log_without_points(tmp_path):
    r = subprocess.run([str(paths.binary("tiltmap-mls-bench")), str(PLANES_LOG)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and "no POINTS" in r.stderr


def test_planes_bench_runs_the_three_methods_in_alternate_rounds():
    r = subprocess.run([str(paths.binary("tiltmap-planes-bench")), "--config",
                        str(paths.REPO / "services" / "planes" / "planes.toml"), "--input", str(PLANES_LOG),
                        "--repeat", "3"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["nblocks"] > 1000 and res["repeat"] == 3
    for method in ("similar", "original", "cgal"):
        assert res[method]["planes"] and res[method]["ms"] > 0, method
    # The thesis' speed-up, on the corridor too: the similar-normal test needs fewer candidates.
    assert 0 < res["similar"]["candidates"] < res["original"]["candidates"]
    # Ours and CGAL alternated, each round's ratio kept: its median is there.
    assert res["round_ratio"] > 0 and res["round_ratio_with_normals"] > 0


def test_planes_bench_refuses_a_missing_input(tmp_path):
    r = subprocess.run([str(paths.binary("tiltmap-planes-bench")), "--input", str(tmp_path / "none.snap")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "none.snap" in r.stderr
