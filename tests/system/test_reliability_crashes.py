"""Crashes: the whole service set under the supervisor (tools/services.toml, office
scene, exact ranges), a sweep of -30..0 deg (61 scans) per case.

- every service SIGKILLed in turn in the middle of a sweep: back (a heartbeat from a new pid)
  within 2 s, measured; the sweep ends DONE, or FAILED with a message, never hangs;
- the map server killed mid-sweep restores its checkpoint (checkpoint_period_s = 1): right after
  its return the map is not empty, and after the sweep the map matches an uninterrupted run's
  (the scans lost are those of the checkpoint interval and the downtime); the final artefacts
  (docs/design.md §8, written by tiltmap.pipeline) are complete;
- the devices unplugged and replugged mid-sweep (devsim --laser-unplug / --ptu-unplug): the sweep
  reports failure clearly or resumes, and the points it placed are not garbage.
Figures go to the reliability report."""
from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "reliability"))
import metrics  # noqa: E402
import pipeline_harness as H  # noqa: E402

from tiltmap_lcm import sweep_status_t  # noqa: E402

RECOVERY_S = 2.0
CKPT = ['mls_map.args=["--set","checkpoint_period_s=1"]']

pytestmark = pytest.mark.skipif(bool(H.missing_stages()), reason=f"stages missing: {H.missing_stages()}")


def _fail_on(findings: list[str], entry: str = "crash"):
    """Records each finding for the reliability report, then fails the test with all of them."""
    for f in findings:
        metrics.finding(entry, f)
    if findings:
        pytest.fail("FINDING(S):\n" + "\n".join(findings))


def test_sigkill_each_service_mid_sweep(bus, tmp_path):
    s = H.ServiceSet(bus.url, tmp_path / "set", overrides=CKPT)
    findings = []
    try:
        s.start()
        names = [r["name"] for r in s.sup.status() if r["state"] in ("ready", "running") and r["pid"]]
        assert {"sync", "mls_map", "devsim"} <= set(names), s.sup.status()
        for name in names:
            pid = s.pid_of(name)
            rid = s.request_sweep(tilt_init_deg=-20.0)      # 41 scans, ~4 s
            # kill it once the sweep is under way
            t_end = time.monotonic() + 10
            while time.monotonic() < t_end:
                st = s.statuses(rid)
                if st and st[-1].state == sweep_status_t.SWEEPING and st[-1].scans >= 10:
                    break
                time.sleep(0.05)
            t_kill = time.monotonic()
            os.kill(pid, signal.SIGKILL)
            back = s.heartbeat_from(name, pid_not=pid, after=t_kill, timeout=10.0)
            recovery = (back - t_kill) if back else None
            metrics.record(f"crash.{name}.recovery", round(recovery, 3) if recovery else -1, "s")
            final = s.wait_sweep(rid, timeout=20.0)
            outcome = "hang" if final is None else ("done" if final.state == sweep_status_t.DONE else "failed")
            metrics.record(f"crash.{name}.sweep_{outcome}", 1, "count")
            if recovery is None or recovery > RECOVERY_S:
                findings.append(f"{name}: SIGKILL -> back after {recovery if recovery else '>10'} s "
                                f"(want <= {RECOVERY_S} s); supervisor row {s.row(name)}")
            if final is None:
                findings.append(f"{name} killed mid-sweep: the sweep neither finished nor failed in 20 s "
                                f"(last status {s.statuses(rid)[-1:] and vars_of(s.statuses(rid)[-1])})")
            elif final.state == sweep_status_t.FAILED and not final.message.strip():
                findings.append(f"{name} killed mid-sweep: FAILED without a message")
            if name == "sync":  # the restarted sync reports the request its predecessor lost
                assert final is not None and final.state == sweep_status_t.FAILED, final and vars_of(final)
                assert final.message.startswith("sync restarted mid-sweep"), final.message
            # everything ready again before the next case
            t_end = time.monotonic() + 15
            while time.monotonic() < t_end and any(r["state"] not in ("ready", "failed", "disabled")
                                                  for r in s.sup.status()):
                time.sleep(0.1)
        rows = s.sup.status()
        restarts = sum(r["restarts"] for r in rows)
        metrics.record("crash.restarts", restarts, "count")
        assert restarts >= len(names) - 1, rows
        # the set still maps after all that
        final = s.sweep(timeout=45.0)
        assert final is not None and final.state == sweep_status_t.DONE, final and vars_of(final)
    finally:
        s.stop()
    _fail_on(findings, "crash.kill")


def vars_of(m) -> dict:
    return {k: getattr(m, k) for k in m.__slots__}


def test_map_server_checkpoint_and_artefacts(bus, tmp_path):
    from tiltmap.testbus import fresh_url
    ref_set = H.ServiceSet(fresh_url(), tmp_path / "ref", overrides=CKPT)
    try:
        ref_set.start()
        st = ref_set.sweep(timeout=45.0)
        assert st is not None and st.state == sweep_status_t.DONE
        ref = H.cells(ref_set.snapshot())
    finally:
        ref_set.stop()
    assert len(ref) > 1000

    s = H.ServiceSet(bus.url, tmp_path / "kill", overrides=CKPT)
    findings = []
    try:
        s.start()
        rid = s.request_sweep()
        t_end = time.monotonic() + 10
        while time.monotonic() < t_end:
            st = s.statuses(rid)
            if st and st[-1].state == sweep_status_t.SWEEPING and st[-1].scans >= 35:
                break
            time.sleep(0.05)
        time.sleep(1.2)     # at least one checkpoint of the first half
        pid = s.pid_of("mls_map")
        t_kill = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        back = s.heartbeat_from("mls_map", pid_not=pid, after=t_kill, timeout=10.0)
        assert back is not None, "mls_map did not come back"
        metrics.record("crash.mls_map.checkpoint_recovery", round(back - t_kill, 3), "s")
        restored = s.snapshot()
        n_restored = len(H.cells(restored)) if restored and restored.nblocks else 0
        metrics.record("crash.mls_map.restored_cells", n_restored, "count")
        if n_restored == 0:
            findings.append("mls_map after SIGKILL: the map is empty right after its return (no checkpoint restored)")
        final = s.wait_sweep(rid, timeout=45.0)
        assert final is not None and final.state == sweep_status_t.DONE, final and vars_of(final)
        time.sleep(0.5)
        snap = s.snapshot()
        got = H.cells(snap)
        coverage, precision = H.compare(got, ref)
        metrics.record("crash.mls_map.map_precision_1cell", round(H.compare(got, ref, r=1)[1], 4), "fraction")
        metrics.record("crash.mls_map.map_coverage", round(coverage, 4), "fraction")
        metrics.record("crash.mls_map.map_precision", round(precision, 4), "fraction")
        # a kill at ~60 % of the sweep loses <= ~3 s of 6 s of scans (1 s checkpoint interval + the
        # downtime); everything it has must be where the uninterrupted map has it
        assert precision > 0.97, (coverage, precision)
        assert coverage > 0.6, (coverage, precision)
        assert n_restored <= len(got)

        from tiltmap import pipeline
        collected = pipeline.collect_outputs(s.listener, s.publish, timeout_s=30.0)
        out = tmp_path / "out"
        pipeline.write_outputs(out, collected, None, {"case": "mls_map killed"}, {})
        for f in ("blocks.csv", "planes.json", "nav_grid.gridmap", "nav_grid.pgm", "nav_grid.yaml",
                  "nav_classes.pgm", "nav_grid.png", "map.png", "planes.png", "summary.json"):
            assert (out / f).exists() and (out / f).stat().st_size > 0, f"{f} missing after the kill"
        rows = (out / "blocks.csv").read_text().count("\n") - 1
        assert rows == snap.nblocks or rows == collected.snapshot.nblocks
    finally:
        s.stop()
    _fail_on(findings, "crash.checkpoint")


def test_devices_unplugged_mid_sweep(bus, tmp_path):
    """devsim takes the laser's pty away from t=25 s to t=26.5 s of its clock and the PTU's from
    t=27.5 to 29 s: the sweep started at t=23 s must end DONE or FAILED with a message (then a
    second sweep, after both are back, must be DONE), and the points it placed are not garbage."""
    over = CKPT + ['devsim.args=["--laser-unplug","25:26.5","--ptu-unplug","27.5:29"]']
    s = H.ServiceSet(bus.url, tmp_path / "unplug", overrides=over)
    pts = H.points_listener(bus.url)
    try:
        s.start()
        t_up = time.monotonic() - s.sup_started
        assert t_up < 22, f"the set took {t_up:.1f} s to start: the unplug windows would miss the sweep"
        time.sleep(max(0.0, 23.0 - (time.monotonic() - s.sup_started)))   # devsim's clock ~ 23 s
        rid = s.request_sweep()
        final = s.wait_sweep(rid, timeout=60.0)
        assert final is not None, "devices unplugged: the sweep neither finished nor failed in 60 s"
        metrics.record("unplug.sweep_start_after_devsim", round(t_up, 2), "s")
        time.sleep(2.5)
        c = {r["name"]: r["counters"] for r in s.sup.status()}
        for drv in ("laser_driver", "ptu_driver"):
            n = c.get(drv, {}).get("reconnects", 0) + c.get(drv, {}).get("device_errors", 0)
            metrics.record(f"unplug.{drv}.reconnects", c.get(drv, {}).get("reconnects", 0), "count")
            assert n > 0, f"{drv}: no device error / reconnect counted: was it unplugged at all? {c.get(drv)}"
        metrics.record(f"unplug.sweep_{'done' if final.state == sweep_status_t.DONE else 'failed'}", 1, "count")
        metrics.record("unplug.sweep_scans", int(final.scans), "count")
        findings = []
        if final.state == sweep_status_t.DONE and final.scans < 0.9 * 61:
            findings.append(f"devices unplugged mid-sweep: SWEEP_STATUS DONE with {final.scans} of the 61 scans "
                            f"of -30..0 deg at 0.5 deg (a hole in the sweep reported as success)")
        if final.state == sweep_status_t.FAILED:
            assert final.message.strip(), "FAILED without a reason"
            metrics.record("unplug.failed_message", 1, "count", text=final.message)
            time.sleep(3.0)                       # both devices are back by now
            again = s.sweep(timeout=45.0)
            assert again is not None and again.state == sweep_status_t.DONE, \
                f"after the replug the next sweep is not DONE: {again and vars_of(again)}"
        # not garbage: every point of the run finite and in the room (office: 2.6 m high; the pit
        # goes 0.5 m down)
        import numpy as np
        xyz = [np.asarray(m.xyz, dtype=float).reshape(-1, 3) for m in pts.messages["POINTS"] if m.npoints]
        assert xyz, "no points at all"
        xyz = np.concatenate(xyz)
        assert np.isfinite(xyz).all()
        ok = ((xyz[:, 2] > -0.6) & (xyz[:, 2] < 2.75) & (xyz[:, 0] > -0.2) & (xyz[:, 0] < 8.2) &
              (xyz[:, 1] > -0.2) & (xyz[:, 1] < 6.2)).mean()
        metrics.record("unplug.points_in_room", round(float(ok), 4), "fraction")
        assert ok > 0.995, f"{(1 - ok) * 100:.2f} % of the points are outside the room"
    finally:
        pts.close()
        s.stop()
    _fail_on(findings, "unplug")
