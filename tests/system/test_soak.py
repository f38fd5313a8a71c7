"""Soak: continuous sweeps of a scene where things come and go
(tests/reliability/soak_scene.json: two obstacles taking turns every 30 s) under the supervisor.
Memory of every service sampled every 5 s (VmRSS): flat (no growth beyond the map's own, the map
server's memory_bytes counter); no restart; the map still matches the truth at the end.

`make test` runs the bounded version (3 minutes, unmarked); `make soak` runs the marked one for
--soak-minutes (30)."""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "reliability"))
import metrics  # noqa: E402
import pipeline_harness as H  # noqa: E402

from tiltmap_lcm import sweep_status_t  # noqa: E402

SCENE = Path(__file__).resolve().parents[1] / "reliability" / "soak_scene.json"
CI_MINUTES = 3.0  # the issue: "a 3-minute version in make test"

pytestmark = pytest.mark.skipif(bool(H.missing_stages()), reason=f"stages missing: {H.missing_stages()}")


def slope_mib_per_min(samples: list[tuple[float, int]]) -> float:
    half = samples[len(samples) // 3:]
    if len(half) < 3:
        return 0.0
    t = np.array([s[0] for s in half]) / 60.0
    m = np.array([s[1] for s in half]) / 1024.0
    return float(np.polyfit(t, m, 1)[0]) if np.ptp(t) > 0 else 0.0


def soak(bus, tmp_path, minutes: float, tag: str):
    from tiltmap.scene import Scene
    scene = Scene.load(SCENE)
    s = H.ServiceSet(bus.url, tmp_path / "soak", scene=SCENE, noise_scale=1.0,
                     overrides=['mls_map.args=["--set","checkpoint_period_s=10"]'])
    rss: dict[str, list[tuple[float, int]]] = {}
    map_bytes: list[tuple[float, int]] = []
    sweeps = failed = 0
    try:
        s.start()
        t_sim0 = time.monotonic()      # devsim's simulation clock starts with its process (~)
        pids = {r["name"]: r["pid"] for r in s.sup.status() if r["pid"]}
        t0 = time.monotonic()
        next_sample = t0
        last_mid = None
        while time.monotonic() - t0 < minutes * 60:
            rid = s.request_sweep()
            t_req = time.monotonic()
            while True:
                now = time.monotonic()
                if now >= next_sample:
                    for name, pid in pids.items():
                        rss.setdefault(name, []).append((now - t0, H.rss_kb(pid)))
                    with s.listener.cond:
                        beats = [m for m in s.listener.messages["HEARTBEAT"] if m.name == "mls_map"]
                        del s.listener.messages["HEARTBEAT"][:-50]       # bounded test memory
                        del s.listener.messages["MLS_SNAPSHOT"][:-5]
                        del s.listener.messages["PLANES"][:-5]
                        del s.listener.messages["NAV_GRID"][:-5]
                    if beats:
                        c = dict(zip(beats[-1].counter_names, beats[-1].counter_values))
                        map_bytes.append((now - t0, c.get("memory_bytes", 0)))
                    next_sample += 5.0
                st = s.statuses(rid)
                if st and st[-1].state in (sweep_status_t.DONE, sweep_status_t.FAILED):
                    sweeps += 1
                    failed += st[-1].state == sweep_status_t.FAILED
                    last_mid = (t_req + now) / 2 - t_sim0
                    break
                if now - t_req > 60:
                    pytest.fail(f"sweep {sweeps + 1} hung (no DONE/FAILED in 60 s)")
                time.sleep(0.1)
            with s.listener.cond:
                del s.listener.messages["SWEEP_STATUS"][:-20]
        rows = s.sup.status()
        restarts = {r["name"]: r["restarts"] for r in rows}
        final = s.snapshot()
    finally:
        s.stop()
    metrics.record(f"soak.{tag}.minutes", round(minutes, 2), "min")
    metrics.record(f"soak.{tag}.sweeps", sweeps, "count")
    metrics.record(f"soak.{tag}.sweeps_failed", failed, "count")
    metrics.record(f"soak.{tag}.restarts", sum(restarts.values()), "count")
    slopes = {}
    for name, samples in rss.items():
        slopes[name] = slope_mib_per_min(samples)
        metrics.record(f"soak.{tag}.{name}.rss_slope", round(slopes[name], 3), "MiB/min")
        metrics.record(f"soak.{tag}.{name}.rss_last", round(samples[-1][1] / 1024, 1), "MiB")
    map_slope = slope_mib_per_min(map_bytes and [(t, b / 1024) for t, b in map_bytes])
    metrics.record(f"soak.{tag}.mls_map.map_memory_slope", round(map_slope, 3), "MiB/min")
    assert sweeps >= 3 and failed == 0, (sweeps, failed)
    assert sum(restarts.values()) == 0, restarts
    # memory flat: beyond the map's own growth, < 0.3 MiB/min (+ the start-up's weight in a short
    # run) per service.  Measured over 3 min: every service <= 0.08 MiB/min; over 1 min start-up
    # alone showed 1.8 MiB/min.
    allowance = 0.3 + 1.5 / max(minutes, 1.0)
    grow = {n: v for n, v in slopes.items() if v > allowance + (max(map_slope, 0) if n == "mls_map" else 0)}
    # the map against the truth at the last sweep (visitors come and go: the map must follow)
    from tiltmap.snapshot import decode_snapshot
    body = decode_snapshot(final)
    xyz = np.stack([body.x, body.y, body.z], axis=1).astype(float)
    top = xyz.copy()
    mid = xyz.copy()
    mid[:, 2] = xyz[:, 2] - np.asarray(body.height) / 2.0
    d = np.minimum(scene.distance_to_surfaces(top, t=last_mid), scene.distance_to_surfaces(mid, t=last_mid))
    on_truth = float((d < 0.15).mean())
    metrics.record(f"soak.{tag}.blocks_on_truth", round(on_truth, 4), "fraction")
    metrics.record(f"soak.{tag}.blocks", int(body.nblocks), "count")
    assert on_truth > 0.9, f"{on_truth:.3f} of {body.nblocks} blocks within 15 cm of the scene at t={last_mid:.0f} s"
    if grow:
        metrics.finding(f"soak.{tag}.memory", f"RSS growing beyond the map: {grow} MiB/min over {minutes} min")
        pytest.fail(f"memory grows: {grow} MiB/min (allowance {allowance:.1f}; map {map_slope:.2f})")


def test_soak_bounded(bus, tmp_path, request):
    soak(bus, tmp_path, min(CI_MINUTES, request.config.getoption("--soak-minutes")), "ci")


@pytest.mark.soak
def test_soak_long(bus, tmp_path, request):
    soak(bus, tmp_path, request.config.getoption("--soak-minutes"), "long")
