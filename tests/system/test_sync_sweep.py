"""Sweeps: SWEEP_REQUEST -> sync commands the PTU (PTU_COMMAND), waits at the start, sets
v = tilt_inc · f, follows the move, stamps POINTS with the sweep id, and reports SWEEP_STATUS.
The PTU and the laser are stand-ins in this file (the shared move model of the PTU driver),
so the test needs nothing but sync; the full chain is in test_sync_accuracy.py."""
from __future__ import annotations

import math
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "unit"))  # test_sync_common
from test_sync_common import (DEG, REPO, counters, make_motion, make_scan, make_state, now_us, spawn_sync,
                              sync_binary, wait_ready)
from tiltmap_lcm import (error_t, heartbeat_t, point_cloud_t, ptu_command_t, sweep_request_t,
                         sweep_status_t)

pytestmark = pytest.mark.skipif(not sync_binary().exists(), reason="tiltmap-sync not built")

try:
    from tiltmap.ptu_driver.profile import AxisMove, retarget
except ImportError:  # the PTU driver's shared model is not there yet
    AxisMove = retarget = None

VB, ACC = 10 * DEG, 100 * DEG


class FakeDevices:
    """A PTU (moves by the shared profile; refuses tilts beyond tilt_max) and a 10 Hz laser."""

    def __init__(self, bus, tilt_max=31 * DEG, with_state=True, with_laser=True):
        self.bus, self.tilt_max = bus, tilt_max
        self.with_state, self.with_laser = with_state, with_laser
        self.lc = bus.lcm()
        self.moves = {1: None, 2: None}
        self.pos = {1: 0.0, 2: 0.0}
        self.speed = {1: 30 * DEG, 2: 30 * DEG}
        self.commands: list[ptu_command_t] = []
        self.lock = threading.Lock()
        self.stop = False
        self.seq = 0
        import lcm
        self.sub_lc = lcm.LCM(bus.url)
        self.sub_lc.subscribe("PTU_COMMAND", self._on_command)
        self.threads = [threading.Thread(target=self._loop, daemon=True),
                        threading.Thread(target=self._handle, daemon=True)]
        for t in self.threads:
            t.start()

    def position(self, axis, t):
        m = self.moves[axis]
        return m.position(t) if m else self.pos[axis]

    def moving(self, t):
        return any(m is not None and m.moving(t) for m in self.moves.values())

    def _handle(self):
        import select
        while not self.stop:
            r, _, _ = select.select([self.sub_lc.fileno()], [], [], 0.05)
            if r:
                self.sub_lc.handle()

    def _on_command(self, channel, data):
        c = ptu_command_t.decode(data)
        self.commands.append(c)
        if c.kind != ptu_command_t.MOVE_ABSOLUTE:
            return
        if c.axes & ptu_command_t.AXIS_TILT and c.tilt > self.tilt_max:
            e = error_t()
            e.utime, e.request_id, e.source, e.channel = now_us(), c.request_id, "fake_ptu", "PTU_COMMAND"
            e.code, e.reason = 1, f"Maximum allowable Tilt position is {self.tilt_max / DEG:.1f} deg"
            self.lc.publish("ERRORS", e.encode())
            return
        t0 = time.time()
        with self.lock:
            for axis, target, speed in ((1, c.pan, c.pan_speed_rad_s), (2, c.tilt, c.tilt_speed_rad_s)):
                if not c.axes & axis:
                    continue
                if speed > 0:
                    self.speed[axis] = speed
                cur = self.moves[axis]
                move = retarget(cur, t0, target, self.speed[axis], VB, ACC, rest_position=self.pos[axis])
                self.moves[axis] = move
                self.seq += 1
                msg = make_motion(self.seq, int(t0 * 1e6), axis, move.p0, target, self.speed[axis], VB,
                                  ACC, move.u0, request_id=c.request_id)
                self.lc.publish("PTU_MOTION", msg.encode())

    def _loop(self):
        k = 0
        next_scan = time.time()
        while not self.stop:
            t = time.time()
            with self.lock:
                pan, tilt, moving = self.position(1, t), self.position(2, t), self.moving(t)
            if self.with_state:
                self.lc.publish("PTU_STATE", make_state(int(t * 1e6), pan, tilt, moving).encode())
            if self.with_laser and t >= next_scan:
                k += 1
                start = int((next_scan - 0.1) * 1e6)
                self.lc.publish("LASER_SCAN", make_scan(k, start, np.full(682, 2500)).encode())
                next_scan += 0.1
            time.sleep(0.02)

    def close(self):
        self.stop = True
        for t in self.threads:
            t.join(2)


# Device timeouts longer than a stall of this test process: its fake devices are Python threads
# in it, which a garbage collection or a loaded machine can hold still for a second or more (seen
# in CI: "laser silent" with the fake laser running).  The tests of the timeouts set their own.
PATIENT = ("sync.laser_timeout_s=5.0", "sync.state_timeout_s=5.0")


def request(bus, rid, pans_deg, init=-10.0, end=0.0, inc=0.5):
    r = sweep_request_t()
    r.utime, r.request_id, r.sender = now_us(), rid, "test"
    r.pans_rad = [p * DEG for p in pans_deg]
    r.npans = len(r.pans_rad)
    r.tilt_init_rad, r.tilt_end_rad, r.tilt_inc_rad = init * DEG, end * DEG, inc * DEG
    bus.publish("SWEEP_REQUEST", r)


def final_status(lis, rid, timeout):
    return lis.wait_for("SWEEP_STATUS", lambda s: s.request_id == rid and s.state in
                        (sweep_status_t.DONE, sweep_status_t.FAILED), timeout)


@pytest.mark.skipif(retarget is None, reason="services/ptu_driver/profile.py not there yet")
def test_sweep_two_pans(bus):
    lis = bus.listen({"SWEEP_STATUS": sweep_status_t, "POINTS": point_cloud_t, "HEARTBEAT": heartbeat_t})
    p = spawn_sync(bus, *PATIENT)
    wait_ready(bus, lis, p)
    dev = FakeDevices(bus)
    try:
        time.sleep(0.3)
        request(bus, 41, [0.0, 30.0])
        s = final_status(lis, 41, 30)
        assert s.state == sweep_status_t.DONE, s.message
        assert s.progress == pytest.approx(1.0)
        states = [m.state for m in lis.messages["SWEEP_STATUS"] if m.request_id == 41]
        assert states[0] == sweep_status_t.MOVING_TO_START
        assert sweep_status_t.SWEEPING in states
        # The commands: go to (pan, -10) and wait, then the tilt alone at 0.5 deg x 10 Hz = 5 deg/s.
        moves = [c for c in dev.commands if c.sender == "sync"]
        assert len(moves) == 4
        assert moves[0].axes == 3 and moves[0].pan == pytest.approx(0) and moves[0].tilt == pytest.approx(-10 * DEG)
        assert moves[1].axes == 2 and moves[1].tilt == pytest.approx(0.0)
        assert moves[1].tilt_speed_rad_s == pytest.approx(5 * DEG, rel=1e-3)
        assert moves[2].pan == pytest.approx(30 * DEG)
        # POINTS of each sweep carry its id; about 20 scans per sweep (2 s at 10 Hz).
        ids = [m.sweep_id for m in lis.messages["POINTS"] if m.sweep_id >= 0]
        per = {i: ids.count(i) for i in set(ids)}
        assert len(per) == 2, per
        assert all(19 <= n <= 23 for n in per.values()), per
        assert s.scans == sum(per.values())
        # In a sweep's points of scan-ahead readings (step 384), the tilt climbs -10 -> 0 deg.
        first = min(per)
        pts = [m for m in lis.messages["POINTS"] if m.sweep_id == first]
        z = [np.asarray(m.xyz).reshape(-1, 3)[340, 2] for m in pts]
        assert z[1] < 1.1 - 2.45 * math.sin(8 * DEG) and z[-1] > 1.1 - 2.45 * math.sin(1 * DEG)
        # (the first scan straddles the start: its early readings saw the end of the move to -10;
        # the last one may straddle the stop, where the tilt slows to a halt mid-scan)
        assert np.all(np.diff(z[1:-1]) > 0.02) and z[-1] > z[-2], np.diff(z)
    finally:
        dev.close()


@pytest.mark.skipif(retarget is None, reason="services/ptu_driver/profile.py not there yet")
def test_sweep_fails_when_the_ptu_refuses(bus):
    lis = bus.listen({"SWEEP_STATUS": sweep_status_t, "HEARTBEAT": heartbeat_t})
    p = spawn_sync(bus, *PATIENT)
    wait_ready(bus, lis, p)
    dev = FakeDevices(bus, tilt_max=-5 * DEG)
    try:
        time.sleep(0.3)
        request(bus, 42, [0.0])
        s = final_status(lis, 42, 15)
        assert s.state == sweep_status_t.FAILED and "refused" in s.message and "Maximum" in s.message
    finally:
        dev.close()


def test_sweep_fails_without_ptu_state_or_laser(bus):
    lis = bus.listen({"SWEEP_STATUS": sweep_status_t, "HEARTBEAT": heartbeat_t})
    p = spawn_sync(bus, "sync.state_timeout_s=1.0")
    wait_ready(bus, lis, p)
    request(bus, 43, [0.0])
    s = final_status(lis, 43, 10)
    assert s.state == sweep_status_t.FAILED and "no PTU_STATE" in s.message
    # The PTU is there and at the start, but the laser is silent.
    stop = threading.Event()

    def states():
        while not stop.is_set():
            bus.publish("PTU_STATE", make_state(now_us(), 0.0, -10 * DEG))
            time.sleep(0.05)
    th = threading.Thread(target=states, daemon=True)
    th.start()
    try:
        time.sleep(0.2)
        request(bus, 44, [0.0])
        s = final_status(lis, 44, 10)
        assert s.state == sweep_status_t.FAILED and "laser silent" in s.message
    finally:
        stop.set()
        th.join()


def test_tiltmap_sweep_command_exit_codes(bus):
    """`./tiltmap sweep` returns 1 with the reason when the sweep fails (no PTU here)."""
    lis = bus.listen({"HEARTBEAT": heartbeat_t})
    p = spawn_sync(bus, "sync.state_timeout_s=0.5")
    wait_ready(bus, lis, p)
    r = subprocess.run([sys.executable, "-m", "tiltmap.cli", "sweep", "--pan", "0", "--tilt-init", "-5",
                        "--tilt-end", "0", "--timeout", "10", "--quiet"], env=bus.env, cwd=REPO,
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 1, r.stderr
    assert "no PTU_STATE" in r.stderr


def test_sync_killed_mid_sweep_reports_the_lost_request_when_restarted(bus, tmp_path):
    """The request under way lives in sync.sweep_state_file: a sync killed mid-sweep and started
    again (as the supervisor does) says FAILED for it, with why, instead of leaving its client
    waiting for a DONE that will never come."""
    import signal
    state = tmp_path / "sync-sweep.state"
    lis = bus.listen({"SWEEP_STATUS": sweep_status_t, "HEARTBEAT": heartbeat_t})
    p = spawn_sync(bus, *PATIENT, f'sync.sweep_state_file="{state}"')
    wait_ready(bus, lis, p)
    dev = FakeDevices(bus)
    try:
        time.sleep(0.3)
        request(bus, 44, [0.0])
        lis.wait_for("SWEEP_STATUS", lambda m: m.request_id == 44 and m.state == sweep_status_t.SWEEPING
                     and m.scans >= 3, 15)
        assert state.read_text().split()[0] == "44"
        p.send_signal(signal.SIGKILL)
        p.wait(5)
        n_hb = len(lis.messages["HEARTBEAT"])
        p2 = spawn_sync(bus, *PATIENT, f'sync.sweep_state_file="{state}"', name="sync2")
        s = lis.wait_for("SWEEP_STATUS", lambda m: m.request_id == 44 and m.state == sweep_status_t.FAILED, 10)
        assert s.message.startswith("sync restarted mid-sweep") and "request 44" in s.message, s.message
        assert not state.exists()
        # the new sync serves the next request, and a finished one leaves no state behind
        lis.wait_for("HEARTBEAT", lambda m: m.name == "sync" and lis.messages["HEARTBEAT"].index(m) >= n_hb, 10)
        request(bus, 45, [0.0])
        done = final_status(lis, 45, 30)
        assert done.state == sweep_status_t.DONE, done.message
        # sync removes the file right after publishing DONE (a crash between the two then reports
        # the request FAILED on restart, never leaves its client waiting): wait for it
        deadline = time.monotonic() + 2.0
        while state.exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not state.exists()
        assert p2.poll() is None
    finally:
        dev.close()


def test_sync_refuses_a_garbled_sweep_state_file(bus, tmp_path):
    """A state file that does not parse (a torn write cannot happen: it is renamed into place, but
    a hand-edited or foreign file can) is removed with a log line; nothing is reported for it."""
    state = tmp_path / "sync-sweep.state"
    state.write_bytes(b"\x00garbage \xff\n")
    lis = bus.listen({"SWEEP_STATUS": sweep_status_t, "HEARTBEAT": heartbeat_t})
    p = spawn_sync(bus, *PATIENT, f'sync.sweep_state_file="{state}"')
    wait_ready(bus, lis, p)
    time.sleep(0.5)
    assert not state.exists()
    assert not lis.messages["SWEEP_STATUS"]
    assert p.poll() is None
    assert "unreadable" in bus.log_of(p)


def test_sync_stalled_mid_sweep_does_not_count_the_stall_as_silence(bus):
    """A sync descheduled for longer than laser_timeout_s (a loaded 2-core robot computer; here
    SIGSTOP for 2 s) gets the scans of the stall only after it resumes (LCM's receive thread hands
    them over then): the time it did not run must not count as the laser's silence.  (Seen in CI:
    a sweep FAILED "laser silent" with the laser running.)"""
    import signal
    lis = bus.listen({"SWEEP_STATUS": sweep_status_t, "HEARTBEAT": heartbeat_t})
    p = spawn_sync(bus)
    wait_ready(bus, lis, p)
    dev = FakeDevices(bus)
    try:
        time.sleep(0.3)
        request(bus, 46, [0.0], init=-15.0)     # 3 s of sweep at 5 deg/s
        lis.wait_for("SWEEP_STATUS", lambda m: m.request_id == 46 and m.state == sweep_status_t.SWEEPING
                     and m.scans >= 3, 15)
        p.send_signal(signal.SIGSTOP)
        time.sleep(2.0)                         # > sync.laser_timeout_s (1.5 s)
        p.send_signal(signal.SIGCONT)
        done = final_status(lis, 46, 30)
        assert done.state == sweep_status_t.DONE, (done.message, bus.log_of(p)[-2000:])
        assert done.scans >= 25, done.scans     # the stall's scans were placed, not lost
        hb = lis.wait_for("HEARTBEAT", lambda m: m.name == "sync" and counters(m).get("stalls", 0) >= 1, 5)
        assert counters(hb)["stalls"] == 1, counters(hb)
    finally:
        p.send_signal(signal.SIGCONT)
        dev.close()
