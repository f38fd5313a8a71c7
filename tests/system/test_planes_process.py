"""tiltmap-planes on the isolated bus: a snapshot in gives PLANES out; under a flood the newest
snapshot is processed and the skipped ones counted; hostile snapshots are counted, logged and do
not stop it; a committed log replayed twice with lcm-logplayer gives identical PLANES."""
from __future__ import annotations

import math
import shutil
import subprocess
import time
import zlib
from pathlib import Path

import pytest

from tiltmap import paths
from tiltmap import planes_io as pio
from tiltmap.scene import Scene
from tiltmap_lcm import heartbeat_t, mls_snapshot_t, plane_list_t

BIN = paths.binary("tiltmap-planes")
TOML = paths.REPO / "services" / "planes" / "planes.toml"
REPLAY_LOG = paths.REPO / "tests" / "data" / "planes_replay.lcmlog"


@pytest.fixture(scope="module")
def office_blocks():
    return pio.blocks_from_sweep(Scene.load(paths.SCENES / "office.json"))


def counters(hb) -> dict:
    return dict(zip(hb.counter_names, hb.counter_values))


def start(bus, *extra):
    p = bus.spawn([BIN, "--config", TOML, *extra], "planes")
    return p


def wait_heartbeat(listener, predicate, timeout=10.0):
    return listener.wait_for("HEARTBEAT", lambda m: m.name == "planes" and predicate(counters(m)), timeout)


def test_snapshot_in_planes_out(bus, office_blocks):
    listener = bus.listen({"PLANES": plane_list_t, "HEARTBEAT": heartbeat_t})
    start(bus)
    wait_heartbeat(listener, lambda c: True)
    snap = pio.snapshot_msg(office_blocks, seq=42, utime=123_456_789)
    bus.publish("MLS_SNAPSHOT", snap)
    msg = listener.wait_for("PLANES", timeout=10)
    assert msg.snapshot_seq == 42 and msg.utime == 123_456_789 and msg.snapshot_utime == 123_456_789
    assert msg.nblocks == len(office_blocks["x"])
    assert msg.nplanes >= 4 and msg.candidates > 0 and msg.skipped_snapshots == 0
    assert msg.nleftover + sum(p.ninliers for p in msg.planes) == msg.nblocks
    labels = [pio.LABELS[p.label] for p in msg.planes]
    assert labels.count("floor") == 1 and labels.count("wall") >= 2 and "table" in labels
    floor = msg.planes[labels.index("floor")]
    assert abs(floor.normal[2]) > math.cos(math.radians(2)) and abs(floor.point[2]) < 0.02
    assert 0 < msg.compute_ms < 2000
    wait_heartbeat(listener, lambda c: c.get("snapshots_processed") == 1 and c.get("planes_out") == msg.nplanes)


def test_flood_processes_the_newest_and_counts_skipped(bus, office_blocks):
    listener = bus.listen({"PLANES": plane_list_t, "HEARTBEAT": heartbeat_t})
    start(bus)
    wait_heartbeat(listener, lambda c: True)
    n = 40
    encoded = [pio.snapshot_msg(office_blocks, seq=k + 1, utime=(k + 1) * 1000).encode() for k in range(n + 1)]
    for data in encoded[:n]:
        bus.publish("MLS_SNAPSHOT", data)
    time.sleep(1.0)  # the flood is over; the next one finds the worker idle
    bus.publish("MLS_SNAPSHOT", encoded[n])
    last = listener.wait_for("PLANES", lambda m: m.snapshot_seq == n + 1, timeout=20)
    hb = wait_heartbeat(listener, lambda c: c.get("snapshots_processed", 0) == len(listener.messages["PLANES"]) and
                        c.get("snapshots_processed", 0) + c.get("snapshots_skipped", 0) == c.get("snapshots_in", -1),
                        timeout=10)
    c = counters(hb)
    got = listener.messages["PLANES"]
    # UDP may lose a fragment of a 100 kB message under a flood; everything that arrived is counted
    assert c["snapshots_in"] >= n // 2
    assert len(got) < c["snapshots_in"], "nothing was skipped: the flood was too slow to test anything"
    assert c["snapshots_skipped"] > 0 and last.skipped_snapshots == c["snapshots_skipped"]
    seqs = [m.snapshot_seq for m in got]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)  # forward only, never an old one again
    # while flooded it jumped to the newest waiting snapshot, not the next one in line (maybe at
    # the very start: on a loaded machine the whole flood can be in before the worker first looks)
    assert any(b - a > 1 for a, b in zip([0] + seqs, seqs)), seqs


def test_hostile_snapshots_are_counted_and_it_keeps_serving(bus, office_blocks):
    listener = bus.listen({"PLANES": plane_list_t, "HEARTBEAT": heartbeat_t})
    p = start(bus)
    wait_heartbeat(listener, lambda c: True)
    good = pio.snapshot_msg(office_blocks, seq=1)

    bad_zlib = pio.snapshot_msg(office_blocks, seq=2)
    bad_zlib.payload = b"\x78\x9c" + b"\xff" * 200
    bad_zlib.nbytes = len(bad_zlib.payload)
    lying_size = pio.snapshot_msg(office_blocks, seq=3)
    lying_size.nbytes = lying_size.nbytes + 10
    bomb = mls_snapshot_t()  # a zlib bomb that claims little
    bomb.utime, bomb.seq, bomb.encoding = 1, 4, mls_snapshot_t.ZLIB
    bomb.payload = zlib.compress(b"\x00" * (600 << 20), 9)
    bomb.nbytes = len(bomb.payload)
    bomb.nblocks, bomb.raw_bytes, bomb.cell_size_m = 10, 100, 0.05

    body = pio.block_list_msg(office_blocks)
    body.z[0] = float("nan")
    body.x[5] = float("inf")
    body.height[9] = -1.0
    from tiltmap.snapshot import encode_snapshot
    nan_snap = mls_snapshot_t()
    nan_snap.utime, nan_snap.seq = 5, 5
    encode_snapshot(body, nan_snap)

    # count disagreeing with the arrays inside the body: re-encode a body with nblocks too big
    raw = bytearray(pio.block_list_msg(office_blocks).encode())
    for channel_data in (b"garbage", bad_zlib.encode(), lying_size.encode(), bomb.encode(), bytes(raw[:50])):
        bus.publish("MLS_SNAPSHOT", channel_data)
        time.sleep(0.05)
    bus.publish("MLS_SNAPSHOT", nan_snap)
    nan_out = listener.wait_for("PLANES", lambda m: m.snapshot_seq == 5, timeout=20)
    for pl in nan_out.planes:
        assert not set(pl.inlier_block) & {0, 5, 9}
    bus.publish("MLS_SNAPSHOT", good)
    listener.wait_for("PLANES", lambda m: m.snapshot_seq == 1, timeout=20)
    # (a heartbeat sent before the good snapshot was processed already has the rejections: wait
    # for one that has both, then check that nothing else was processed)
    # (the garbage, the lying size and the truncated message do not decode as mls_snapshot_t; the
    # bad zlib stream and the bomb do, and their payload is refused)
    hb = wait_heartbeat(listener, lambda c: c.get("rejected_decode", 0) >= 3 and c.get("rejected_snapshot", 0) >= 2
                        and c.get("rejected_blocks_nan", 0) >= 3 and c.get("snapshots_processed", 0) >= 2)
    c = counters(hb)
    assert c["rejected_decode"] == 3 and c["rejected_snapshot"] == 2, c
    assert c["snapshots_processed"] == 2
    assert p.poll() is None
    log = bus.log_of(p)
    assert "does not decode as mls_snapshot_t" in log and "MLS_SNAPSHOT" in log, log[-2000:]


def test_replay_twice_gives_identical_planes(bus, tmp_path):
    """The committed log (two MLS_SNAPSHOTs, tests/data/planes_replay.lcmlog) through the stage twice."""
    assert REPLAY_LOG.exists(), "make it with: .venv/bin/python tests/system/test_planes_process.py"
    player = shutil.which("lcm-logplayer") or str(paths.REPO / ".venv" / "bin" / "lcm-logplayer")
    runs = []
    for attempt in range(2):
        listener = bus.listen({"PLANES": plane_list_t, "HEARTBEAT": heartbeat_t})
        p = start(bus, "--set", "planes.report_timing=false")
        wait_heartbeat(listener, lambda c: True)
        r = subprocess.run([player, "--lcm-url", bus.url, str(REPLAY_LOG)], timeout=60, capture_output=True)
        assert r.returncode == 0, r.stderr
        listener.wait_for("PLANES", timeout=20, count=2)
        time.sleep(0.3)
        runs.append(list(listener.raw["PLANES"]))
        bus.stop(p)
        listener.close()
    assert len(runs[0]) == len(runs[1]) == 2
    assert runs[0] == runs[1], "replays differ"
    msgs = [plane_list_t.decode(d) for d in runs[0]]
    assert [m.snapshot_seq for m in msgs] == [1, 2]
    assert all(m.nplanes >= 3 and m.compute_ms == 0 for m in msgs)


def make_replay_log(path: Path = REPLAY_LOG) -> None:
    """Writes the replay log: the corridor after one sweep, then after a second one from another pan."""
    import lcm
    scene = Scene.load(paths.SCENES / "corridor.json")
    first = pio.blocks_from_sweep(scene, tilt_inc_deg=1.0)
    second = pio.blocks_from_sweep(scene, pans_deg=(0.0, 180.0), tilt_inc_deg=1.0)
    path.parent.mkdir(parents=True, exist_ok=True)
    log = lcm.EventLog(str(path), "w", overwrite=True)
    log.write_event(1_000_000, "MLS_SNAPSHOT", pio.snapshot_msg(first, seq=1, utime=1_000_000).encode())
    log.write_event(1_500_000, "MLS_SNAPSHOT", pio.snapshot_msg(second, seq=2, utime=1_500_000).encode())
    log.close()


if __name__ == "__main__":
    make_replay_log()
    print(REPLAY_LOG, REPLAY_LOG.stat().st_size, "bytes")


@pytest.mark.skipif(not paths.binary("tiltmap-mls-map").exists(), reason="tiltmap-mls-map not built")
def test_robot_pose_enables_the_fan_test(bus, tmp_path):
    """The noisy corridor map holds scan-line fans on the stairs (planes through the sensor): with
    ROBOT_POSE heard they are refused; a bad pose is counted."""
    from tiltmap import mls_io
    from tiltmap_lcm import pose2d_t
    from tiltmap.evaluation import mls_eval
    scene = Scene.load(paths.SCENES / "corridor.json")
    _, clouds = mls_eval.sweep_clouds(scene, noise_scale=1.0, seed=3)
    log = tmp_path / "sweep.lcmlog"
    mls_eval.write_sweeps_log(log, [clouds])
    ck = tmp_path / "map.mlsck"
    mls_eval.replay(log, ck, mls_eval.grid_settings(scene), holdout=0)
    snap = mls_io.snapshot_of_checkpoint(ck)
    sensor = (scene.robot[0], scene.robot[1], scene.h0)

    def fans(msg):
        return [p for p in msg.planes
                if abs(sum(n * (s - q) for n, s, q in zip(p.normal, sensor, p.point))) < 0.16]

    listener = bus.listen({"PLANES": plane_list_t, "HEARTBEAT": heartbeat_t})
    start(bus)
    wait_heartbeat(listener, lambda c: True)
    snap.seq = 1
    bus.publish("MLS_SNAPSHOT", snap)
    without = listener.wait_for("PLANES", lambda m: m.snapshot_seq == 1, timeout=20)
    assert fans(without), "expected the stairs' fans without a pose (else this test proves nothing)"
    bus.publish("ROBOT_POSE", b"not a pose")
    pose = pose2d_t()
    pose.utime, pose.x, pose.y, pose.theta = 1, scene.robot[0], scene.robot[1], 0.0
    pose.vx = pose.vy = pose.omega = 0.0
    bus.publish("ROBOT_POSE", pose)
    time.sleep(0.3)
    snap.seq = 2
    bus.publish("MLS_SNAPSHOT", snap)
    with_pose = listener.wait_for("PLANES", lambda m: m.snapshot_seq == 2, timeout=20)
    assert not fans(with_pose), [(list(p.normal), list(p.point), p.ninliers) for p in fans(with_pose)]
    labels = [pio.LABELS[p.label] for p in with_pose.planes]
    assert labels.count("floor") >= 1 and labels.count("wall") >= 2
    wait_heartbeat(listener, lambda c: c.get("rejected_decode", 0) == 1)
