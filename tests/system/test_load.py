"""Load: tools/tiltmap/loadgen.py publishes POINTS at 1, 2, 5, 10 x the device rate
(682 points x 10 Hz) and beyond (20, 40 x) into the map server, and LASER_SCAN at 10 x into sync.
Per stage: throughput, p50/p99 latency from publication to the snapshot / POINTS that reflect it,
dropped messages (at the receiver, by sequence numbers; the server's overload counters), memory
(VmRSS) over time.  Under overload a stage must drop the oldest work and count it, and its memory
must stay bounded."""
from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "reliability"))
import metrics  # noqa: E402

from tiltmap import loadgen, paths  # noqa: E402

# throughput and latency figures: judged on a machine doing nothing else (tests/run's second pass)
pytestmark = pytest.mark.timing

SECONDS = 2.5
RATES = (1, 2, 5, 10, 20, 40, 80)     # x the device rate; 80 x = 545 600 points/s


def _need(name):
    if not paths.binary(name).exists():
        pytest.skip(f"{name} not built")


def _record(r: loadgen.StageResult):
    for line in r.lines():
        name, _, rest = line.partition(": ")
        v, _, unit = rest.partition(" ")
        try:
            metrics.record(name, float(v), unit)
        except ValueError:
            pass


def test_map_server_under_points_load(bus, tmp_path):
    _need("tiltmap-mls-map")
    mls = bus.spawn([paths.binary("tiltmap-mls-map"), "--config", paths.REPO / "services/mls_map/mls_map.toml",
                     "--set", f"checkpoint_dir={tmp_path}/ckpt", "--set", "snapshot_period_s=0.2",
                     "--set", "queue_max_scans=200"], "mls_map")
    cnt = loadgen.heartbeat_counters(bus.url, "mls_map")
    time.sleep(1.5)
    results = {}
    try:
        for x in RATES:
            r = loadgen.run_points(bus.url, x, SECONDS, mls.pid, counters_of=cnt)
            results[x] = r
            _record(r)
            assert mls.poll() is None, f"mls_map died at {x} x:\n{bus.log_of(mls)[-2000:]}"
        final = _settled(cnt)
    finally:
        cnt.receiver.close()
    limit = max(r.achieved for r in results.values())
    metrics.record("load.mls_map.limit", round(limit), "points/s")
    metrics.record("load.mls_map.limit_x_device", round(limit / loadgen.DEVICE_POINTS_S, 2), "x")
    # the device rate and twice it: everything in, nothing lost, reflected in < 2 s
    for x in (1, 2):
        r = results[x]
        assert r.dropped == 0, r
        assert r.reflected >= 0.95 * r.sent, r
        assert r.achieved > 0.8 * r.offered, r
        assert r.p99_ms < 2000, r
    # overload: whatever is not inserted is counted, and memory stays bounded (the queue holds
    # 200 scans of 682 points: ~6 MB)
    r = results[RATES[-1]]
    metrics.record("load.mls_map.saturated", int(r.achieved < 0.9 * r.offered), "bool")
    # Nothing lost uncounted: every scan sent went in, was dropped from the full queue, or never
    # reached the server (a gap in its scan_seq: the kernel drops what the socket cannot hold
    # while the process does not run).  What is not inserted during a burst may still be queued
    # and go in after it.  Only a loss among the last messages of a burst goes unseen (the next
    # burst starts a new numbering).
    sent = sum(res.sent for res in results.values())
    accounted = final["scans_in"] + final["scans_dropped_overload"] + final["scans_seq_gaps"]
    assert 0.99 * sent <= accounted <= sent, (sent, final)
    if r.achieved < 0.9 * r.offered and final["scans_in"] < sent:
        assert r.dropped > 0, (f"overloaded ({r.achieved / r.offered:.2f} of the offered rate inserted), "
                               f"scans lost, none counted: {r}")
    peaks = [res.rss_peak_mb for res in results.values()]
    assert max(peaks) < 300, peaks
    assert results[RATES[-1]].rss_peak_mb < results[1].rss_peak_mb + 150, peaks


def _settled(counters, timeout=20.0) -> dict:
    """The map server's counters once its queue is empty and two heartbeats in a row agree."""
    deadline = time.monotonic() + timeout
    key = lambda c: (c.get("scans_in"), c.get("scans_dropped_overload"), c.get("scans_seq_gaps"))
    while True:
        hbs = [dict(zip(m.counter_names, m.counter_values)) for _, m in counters.receiver.got["HEARTBEAT"]
               if m.name == "mls_map"]
        if len(hbs) >= 2 and hbs[-1].get("queue_scans", 1) == 0 and key(hbs[-1]) == key(hbs[-2]):
            return hbs[-1]
        assert time.monotonic() < deadline, hbs[-1:]
        time.sleep(0.2)


def test_sync_under_scan_load(bus):
    _need("tiltmap-sync")
    sync = bus.spawn([paths.binary("tiltmap-sync"), "--config", paths.REPO / "services/sync/sync.toml",
                      "--set", "robot_pos_x=2000", "--set", "robot_pos_y=3000"], "sync")
    cnt = loadgen.heartbeat_counters(bus.url, "sync")
    time.sleep(1.5)
    try:
        r = loadgen.run_scans(bus.url, 10, SECONDS, sync.pid, counters_of=cnt)
    finally:
        cnt.receiver.close()
    _record(r)
    assert sync.poll() is None, bus.log_of(sync)[-2000:]
    # 100 scans/s of 682 readings: sync keeps up or counts what it drops
    assert r.reflected > 0, f"sync placed no scan: {r}\n{bus.log_of(sync)[-1500:]}"
    counted = sum(int(v.split()[0]) for k, v in r.extra.items() if k != "points_out_per_s")
    assert r.dropped <= 0.05 * r.sent or counted >= 0.5 * r.dropped, r
    assert r.rss_peak_mb < 200, r


def test_snapshot_consumers_under_snapshot_flood(bus, tmp_path):
    """MLS_SNAPSHOT of a real room map (built by the map server from loadgen's room cloud) re-sent
    at 20 Hz for 3 s into planes and projection2d: they must keep working on the newest one (skip
    the rest and count it), keep their memory bounded, and answer for the last snapshot."""
    for b in ("tiltmap-mls-map", "tiltmap-planes", "tiltmap-projection2d"):
        _need(b)
    import struct
    import lcm as _lcm
    from tiltmap_lcm import heartbeat_t, mls_snapshot_t, nav_grid_t, plane_list_t
    mls = bus.spawn([paths.binary("tiltmap-mls-map"), "--config", paths.REPO / "services/mls_map/mls_map.toml",
                     "--set", f"checkpoint_dir={tmp_path}/ckpt", "--set", "snapshot_period_s=0.5",
                     "--set", "snapshot_channel=MLS_SNAPSHOT_SRC"], "mls_map")
    time.sleep(1.0)
    src = bus.listen({"MLS_SNAPSHOT_SRC": mls_snapshot_t})
    loadgen.run_points(bus.url, 5, 2.0, mls.pid, snapshot_channel="MLS_SNAPSHOT_SRC")
    snap = src.wait_for("MLS_SNAPSHOT_SRC", lambda m: m.nblocks > 1000, timeout=10)
    bus.stop(mls)
    data = snap.encode()
    planes = bus.spawn([paths.binary("tiltmap-planes"), "--config",
                        paths.REPO / "services/planes/planes.toml"], "planes")
    proj = bus.spawn([paths.binary("tiltmap-projection2d"), "--config",
                      paths.REPO / "services/projection2d/projection2d.toml"], "projection2d")
    out = bus.listen({"PLANES": plane_list_t, "NAV_GRID": nav_grid_t, "HEARTBEAT": heartbeat_t})
    time.sleep(1.5)
    lc = _lcm.LCM(bus.url)
    rss = {"planes": [], "projection2d": []}
    t0 = time.monotonic()
    seq = 1000
    while time.monotonic() - t0 < 3.0:
        seq += 1
        b = bytearray(data)
        b[16:24] = struct.pack(">q", seq)
        lc.publish("MLS_SNAPSHOT", bytes(b))
        for name, p in (("planes", planes), ("projection2d", proj)):
            rss[name].append(loadgen.rss_kb(p.pid))
        time.sleep(0.05)
    last = seq
    sent = seq - 1000
    got_p = out.wait_for("PLANES", lambda m: m.snapshot_seq == last, timeout=30)
    got_g = out.wait_for("NAV_GRID", lambda m: m.snapshot_seq == last, timeout=30)
    assert planes.poll() is None and proj.poll() is None
    n_planes = len({m.snapshot_seq for m in out.messages["PLANES"]})
    n_grids = len({m.snapshot_seq for m in out.messages["NAV_GRID"]})
    metrics.record("load.planes.snapshots_sent", sent, "count")
    metrics.record("load.planes.snapshots_processed", n_planes, "count")
    metrics.record("load.projection2d.snapshots_processed", n_grids, "count")
    for name, r in rss.items():
        metrics.record(f"load.{name}.flood_rss_peak", round(max(r) / 1024, 1), "MiB")
        metrics.record(f"load.{name}.flood_rss_growth", round((r[-1] - r[len(r) // 3]) / 1024, 1), "MiB")
        assert max(r) / 1024 < 500, (name, max(r))
        assert (r[-1] - r[len(r) // 3]) / 1024 < 100, f"{name} grows under a snapshot flood: {r[::10]}"
    assert got_p.nblocks == snap.nblocks and got_g.snapshot_seq == last
