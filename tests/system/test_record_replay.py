"""tools/record and tools/replay on the real lcm-logger / lcm-logplayer: what is recorded is what
was published (only the channels asked for, in order), and a replay publishes it again, the same
bytes in the same order, at the requested speed."""
from __future__ import annotations

import math
import subprocess
import time

import lcm
import pytest

from tiltmap import lcmlog, paths
from tiltmap.recording import Recorder, channel_regex, replay
from tiltmap_lcm import point_cloud_t, pose2d_t, sweep_status_t

RECORD = str(paths.REPO / "tools" / "record")
REPLAY = str(paths.REPO / "tools" / "replay")


def pose(k: int) -> pose2d_t:
    m = pose2d_t()
    m.utime = 1_000_000 + k
    m.x, m.y, m.theta = 2.0 + 0.01 * k, 3.0 - 0.02 * k, math.radians(k)
    m.vx, m.vy, m.omega = 0.1 * k, -0.05, 0.001 * k
    return m


def big_cloud(k: int) -> point_cloud_t:
    """~110 kB: LCM fragments it, a lost fragment would lose it."""
    m = point_cloud_t()
    m.utime, m.scan_seq, m.sweep_id, m.scan_start_utime = 2_000_000 + k, k, 7, 1_999_000 + k
    m.ground_truth, m.source = False, "test"
    n = 5000
    m.npoints = n
    m.xyz = [[0.001 * i, -0.002 * i + k, 1.0 + 1e-4 * i] for i in range(n)]
    m.variance = [1e-4 * (1 + i % 7) for i in range(n)]
    m.dt_s = [i * 1e-5 for i in range(n)]
    m.origin_index = [i % 3 for i in range(n)]
    m.norigins = 3
    m.origins = [[0.0, 0.0, 1.0], [0.01, 0.0, 1.0], [0.02, 0.0, 1.0]]
    return m


def status(k: int, state: int) -> sweep_status_t:
    m = sweep_status_t()
    m.utime, m.request_id, m.sweep_id, m.state = 3_000_000 + k, 11, 7, state
    m.pan_index, m.npans, m.progress, m.scans, m.message = 0, 1, k / 10, k, f"step {k}"
    return m


def publish_mixed(bus) -> list[tuple[str, bytes]]:
    """Poses, a few fragmented clouds and an unrecorded channel, paced like a live bus; returns
    what should be recorded."""
    lc = lcm.LCM(bus.url)
    sent = []
    for k in range(30):
        items = [("ROBOT_POSE", pose(k).encode()), ("IGNORED", pose(100 + k).encode())]
        if k % 10 == 3:
            items.append(("POINTS", big_cloud(k).encode()))
        for channel, data in items:
            lc.publish(channel, data)
            if channel != "IGNORED":
                sent.append((channel, data))
        time.sleep(0.01)
    return sent


def wait_line(bus, proc, text: str, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while text not in bus.log_of(proc):
        assert proc.poll() is None, bus.log_of(proc)
        assert time.monotonic() < deadline, f"no {text!r} in: {bus.log_of(proc)}"
        time.sleep(0.02)


def test_record_then_replay_gives_the_same_messages_in_order(bus, tmp_path):
    log = tmp_path / "run.lcmlog"
    rec = bus.spawn([RECORD, "--out", log, "--channels", "ROBOT_POSE|POINTS|SWEEP_STATUS",
                     "--until", "SWEEP_STATUS", "--duration", "30"], "record")
    wait_line(bus, rec, "record: recording")
    # --until SWEEP_STATUS: the recording ends with the first message on it, published last
    lc = lcm.LCM(bus.url)
    wanted = publish_mixed(bus)
    stop_msg = status(99, sweep_status_t.DONE).encode()
    lc.publish("SWEEP_STATUS", stop_msg)
    wanted.append(("SWEEP_STATUS", stop_msg))
    assert rec.wait(15) == 0, bus.log_of(rec)
    assert f"{len(wanted)} events" in bus.log_of(rec)

    got = [(e.channel, bytes(e.data)) for e in lcmlog.events(log)]
    assert [c for c, _ in got] == [c for c, _ in wanted]
    assert got == wanted
    stamps = [e.timestamp for e in lcmlog.events(log)]
    assert stamps == sorted(stamps) and (stamps[-1] - stamps[0]) / 1e6 > 0.25
    assert lcmlog.decode_all(log, "ROBOT_POSE", pose2d_t)[5].x == pytest.approx(2.05)

    # the replay, heard by a live listener, at 4x: same bytes, same order, ~1/4 of the span
    listener = bus.listen({"ROBOT_POSE": pose2d_t, "POINTS": point_cloud_t, "SWEEP_STATUS": sweep_status_t})
    order: list[tuple[str, bytes]] = []
    tap = lcm.LCM(bus.url)
    for ch in ("ROBOT_POSE", "POINTS", "SWEEP_STATUS"):
        tap.subscribe(ch, lambda c, d: order.append((c, bytes(d))))
    t0 = time.monotonic()
    out = subprocess.run([REPLAY, str(log), "--speed", "4", "--lcm-url", bus.url], capture_output=True,
                         text=True, timeout=30)
    took = time.monotonic() - t0
    assert out.returncode == 0, out.stderr
    assert f"replay: {len(wanted)} events" in out.stderr
    listener.wait_for("SWEEP_STATUS", lambda m: m.utime == 3_000_099, timeout=5)
    deadline = time.monotonic() + 2
    while len(order) < len(wanted) and time.monotonic() < deadline:
        tap.handle_timeout(50)
    assert order == wanted
    assert len(listener.messages["POINTS"]) == 3 and listener.messages["POINTS"][1].npoints == 5000
    span = (stamps[-1] - stamps[0]) / 1e6
    assert took >= span / 4 * 0.8, (took, span)


def test_record_for_a_duration_and_python_api(bus, tmp_path):
    log = tmp_path / "d.lcmlog"
    t0 = time.monotonic()
    rec = bus.spawn([RECORD, "--out", log, "--duration", "1.0"], "record")
    wait_line(bus, rec, "record: recording all channels")
    bus.publish("A_CHANNEL", pose(1))
    assert rec.wait(10) == 0
    assert 1.0 <= time.monotonic() - t0 < 6
    assert [e.channel for e in lcmlog.events(log)] == ["A_CHANNEL"]

    # the same through the Python API, replayed with replay()
    log2 = tmp_path / "api.lcmlog"
    with Recorder(log2, channels=["ROBOT_POSE"], url=bus.url):
        for k in range(5):
            bus.publish("ROBOT_POSE", pose(k))
            bus.publish("ROBOT_POSE_X", pose(50 + k))   # not the same channel: anchored match
    assert [pose2d_t.decode(e.data).utime for e in lcmlog.events(log2)] == [1_000_000 + k for k in range(5)]
    listener = bus.listen({"ROBOT_POSE": pose2d_t})
    assert replay(log2, url=bus.url, speed=10.0, timeout=10) == 0
    got = listener.wait_for("ROBOT_POSE", count=5, timeout=3)
    assert [m.utime for m in got] == [1_000_000 + k for k in range(5)]


def test_until_without_the_message_times_out(bus, tmp_path):
    rec = bus.spawn([RECORD, "--out", tmp_path / "x.lcmlog", "--until", "NEVER", "--duration", "0.5"], "record")
    assert rec.wait(10) == 3
    assert "stopped (0.5 s)" in bus.log_of(rec)


def test_channel_regex():
    assert channel_regex(None) == ".*"
    assert channel_regex("A|B") == "(A|B)"
    assert channel_regex(["A.B", "C"]) == r"(A\.B|C)"
    with pytest.raises(Exception):
        channel_regex("(")


def test_listener_counts_a_message_it_cannot_decode_and_lives_on(bus):
    """A message of another type (or an older version of the type) on a channel a Listener follows
    is counted in `undecodable` and the thread goes on: a run waiting for its outputs must not
    stall on one foreign message."""
    from tiltmap_lcm import heartbeat_t, nav_grid_t
    listener = bus.listen({"NAV_GRID": nav_grid_t, "HEARTBEAT": heartbeat_t})
    bus.lcm().publish("NAV_GRID", b"\x00" * 40)
    hb = heartbeat_t()
    hb.name = "after"
    bus.lcm().publish("HEARTBEAT", hb.encode())
    assert listener.wait_for("HEARTBEAT", lambda m: m.name == "after", timeout=5).name == "after"
    assert listener.undecodable == {"NAV_GRID": 1} and listener.thread.is_alive()
