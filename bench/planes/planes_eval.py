"""The planes benchmark: the office snapshot through our extraction (similar-normal test
and the original test) and through CGAL's Efficient RANSAC on the same block centres and normals
(tiltmap-planes-bench), each judged against the scene's faces.  Prints `name: value unit` lines.

The office snapshot is the map of one simulated sweep (scene.synthetic_sweep binned as the MLS
map holds it, tiltmap.planes_io.blocks_from_sweep), or a snapshot file given as the first argument."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from tiltmap import paths
from tiltmap import planes_io as pio
from tiltmap.scene import Scene
from tiltmap.snapshot import decode_snapshot
from tiltmap_lcm import mls_snapshot_t


def office_map(work: Path, scene: Scene, noise: float) -> tuple[Path, dict, str]:
    """The office after one sweep as tiltmap-mls-map builds it (its --replay), else binned."""
    if paths.binary("tiltmap-mls-map").exists():
        from tiltmap import mls_io
        from tiltmap.evaluation import mls_eval
        ck = work / f"office_noise{noise:g}.mlsck"
        # Made again when the map server was rebuilt since (its map of the same sweep may differ).
        if not ck.exists() or ck.stat().st_mtime < paths.binary("tiltmap-mls-map").stat().st_mtime:
            _, clouds = mls_eval.sweep_clouds(scene, noise_scale=noise, seed=3)
            log = work / f"office_noise{noise:g}.lcmlog"
            mls_eval.write_sweeps_log(log, [clouds])
            mls_eval.replay(log, ck, mls_eval.grid_settings(scene), holdout=0)
        body, _ = mls_io.read_checkpoint(ck)
        return ck, pio.blocks_of_list(body), f"tiltmap-mls-map, one sweep, noise x{noise:g}"
    snap = work / f"office_binned{noise:g}.snap"
    blocks = pio.blocks_from_sweep(scene, noise_scale=noise)
    snap.write_bytes(pio.snapshot_msg(blocks).encode())
    return snap, blocks, f"one sweep binned, noise x{noise:g}"


def main() -> int:
    work = paths.BUILD / "bench_planes"
    work.mkdir(parents=True, exist_ok=True)
    scene = Scene.load(paths.SCENES / "office.json")
    if len(sys.argv) > 1:
        snap_path = Path(sys.argv[1])
        blocks = pio.blocks_of_list(decode_snapshot(mls_snapshot_t.decode(snap_path.read_bytes())))
        source = snap_path.name
        return report(scene, snap_path, blocks, source, "")
    snap_path, blocks, source = office_map(work, scene, 0.0)
    rc = report(scene, snap_path, blocks, source, "")
    snap_path, blocks, source = office_map(work, scene, 1.0)
    return rc or report(scene, snap_path, blocks, source, "_noisy")


def report(scene: Scene, snap_path: Path, blocks: dict, source: str, suffix: str) -> int:
    rx, ry, _ = scene.robot
    r = subprocess.run([str(paths.binary("tiltmap-planes-bench")), "--config",
                        str(paths.REPO / "services" / "planes" / "planes.toml"), "--input", str(snap_path),
                        "--set", f"planes.robot_pos_x={rx * 1000}", "--set", f"planes.robot_pos_y={ry * 1000}",
                        "--repeat", "21"], capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        print(r.stderr, file=sys.stderr)
        return 1
    res = json.loads(r.stdout)
    judged = {k: pio.judge(scene, blocks, res[k]["planes"]) for k in ("similar", "original", "cgal")}
    major = judged["similar"]["major"]
    print(f"# office snapshot ({source}): {res['nblocks']} blocks, {major} true faces with >= 50 blocks")
    ours = res["similar"]["ms"]
    ransac_ours = max(1e-3, ours - res["normals_ms"])
    s = suffix
    print(f"planes.ms_per_snapshot{s}: {ours:.2f} ms")
    print(f"planes.ms_per_snapshot_best{s}: {res['similar']['ms_min']:.2f} ms")
    print(f"planes.normals_ms{s}: {res['normals_ms']:.2f} ms")
    print(f"planes.ms_original_test{s}: {res['original']['ms']:.2f} ms")
    print(f"planes.candidates_similar{s}: {res['similar']['candidates']} candidates")
    print(f"planes.candidates_original{s}: {res['original']['candidates']} candidates")
    print(f"planes.cgal_ms{s}: {res['cgal']['ms']:.2f} ms")
    # Same input for both (block centres + our normals): RANSAC against RANSAC; and with the
    # normals' time added to both sides.
    print(f"planes.speedup_vs_cgal{s}: {res['cgal']['ms'] / ransac_ours:.1f} x")
    print(f"planes.speedup_vs_cgal_with_normals{s}: {(res['cgal']['ms'] + res['normals_ms']) / ours:.1f} x")
    # Ours and CGAL run in alternate rounds: the median of the rounds' own ratios is the figure a
    # drift of the machine moves least.
    if res.get("round_ratio"):
        print(f"planes.speedup_vs_cgal_median_round{s}: {res['round_ratio']:.1f} x")
        print(f"planes.speedup_vs_cgal_with_normals_median_round{s}: {res['round_ratio_with_normals']:.1f} x")
    # The same on this thread's CPU time: on a shared machine (other builds, a VM's stolen time)
    # the wall clock measures the neighbours as much as the code.
    if "cpu_ms" in res["similar"]:
        ours_cpu, normals_cpu, cgal_cpu = res["similar"]["cpu_ms"], res["normals_cpu_ms"], res["cgal"]["cpu_ms"]
        print(f"planes.cpu_ms_per_snapshot{s}: {ours_cpu:.2f} ms")
        print(f"planes.cpu_normals_ms{s}: {normals_cpu:.2f} ms")
        print(f"planes.cgal_cpu_ms{s}: {cgal_cpu:.2f} ms")
        print(f"planes.cpu_speedup_vs_cgal{s}: {cgal_cpu / max(1e-3, ours_cpu - normals_cpu):.1f} x")
    for k in ("similar", "original", "cgal"):
        j = judged[k]
        print(f"planes.{k}_true_found{s}: {len(j['found'])} of {major}")
        print(f"planes.{k}_false{s}: {len(j['false'])} planes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
