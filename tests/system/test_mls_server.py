"""The map server on an isolated bus: POINTS in, snapshots and sections out with the request id,
hostile input counted while it keeps serving, checkpoints surviving SIGKILL, a truncated
checkpoint refused, tiltmap map save/load/export."""
from __future__ import annotations

import copy
import os
import signal
import struct
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from tiltmap import mls_io, paths
from tiltmap.scene import Scene
from tiltmap.snapshot import decode_snapshot
from tiltmap_lcm import (error_t, heartbeat_t, mls_request_t, mls_section_t, mls_snapshot_t, point_cloud_t,
                         sweep_status_t)

from tiltmap.evaluation import mls_eval

BINARY = Path(os.environ.get("MLS_MAP_BINARY", paths.binary("tiltmap-mls-map")))
CHANNELS = {"MLS_SNAPSHOT": mls_snapshot_t, "MLS_SECTION": mls_section_t, "ERRORS": error_t,
            "HEARTBEAT": heartbeat_t}


@pytest.fixture(scope="module")
def office_clouds():
    scene = Scene.load(paths.SCENES / "office.json")
    scans, clouds = mls_eval.sweep_clouds(scene, tilt_init_deg=-40.0, tilt_end_deg=0.0, tilt_inc_deg=2.0)
    return scene, clouds


def start(bus, ckpt_dir: Path, *extra: str, name: str = "mls_map"):
    return bus.spawn([BINARY, "--config", paths.REPO / "services/mls_map/mls_map.toml",
                      "--set", f'checkpoint_dir="{ckpt_dir}"', "--set", "snapshot_period_s=0",
                      "--set", "checkpoint_period_s=0", *extra], name)


def heartbeat(listener, predicate=lambda c: True, timeout=10.0) -> dict:
    """The counters of the newest mls_map heartbeat satisfying predicate, waited for."""
    deadline = time.monotonic() + timeout
    while True:
        with listener.cond:
            hbs = [m for m in listener.messages["HEARTBEAT"] if m.name == "mls_map"]
        for m in reversed(hbs):
            c = dict(zip(m.counter_names, m.counter_values))
            if predicate(c):
                return c
        if time.monotonic() > deadline:
            raise TimeoutError("no mls_map heartbeat satisfying the condition")
        time.sleep(0.1)


def request(bus, rid: int, kind: int = mls_request_t.SNAPSHOT, **fields) -> None:
    r = mls_request_t()
    r.utime = 1
    r.request_id = rid
    r.sender = "test"
    r.kind = kind
    r.has_region = False
    r.min_x = r.min_y = r.max_x = r.max_y = 0.0
    r.section_z = r.section_tolerance = r.x0 = r.y0 = r.x1 = r.y1 = 0.0
    for k, v in fields.items():
        setattr(r, k, v)
    bus.publish("MLS_REQUEST", r)


def ask(bus, listener, rid, kind=mls_request_t.SNAPSHOT, channel="MLS_SNAPSHOT", timeout=10.0, **fields):
    """Repeats the request (datagrams) until the reply with this id arrives."""
    deadline = time.monotonic() + timeout
    while True:
        request(bus, rid, kind, **fields)
        try:
            return listener.wait_for(channel, lambda m: m.request_id == rid, timeout=1.0)
        except TimeoutError:
            if time.monotonic() > deadline:
                raise


def feed(bus, listener, clouds) -> None:
    """Publishes the clouds paced, then waits until the server has inserted them all."""
    want = sum(c.npoints for c in clouds)
    for c in clouds:
        bus.publish("POINTS", c)
        time.sleep(0.01)
    heartbeat(listener, lambda c: c.get("points_inserted", 0) >= want, timeout=20)


def wait_ready(listener):
    heartbeat(listener, timeout=15)


def test_points_in_snapshot_out_with_request_id(bus, tmp_path, office_clouds):
    scene, clouds = office_clouds
    listener = bus.listen(CHANNELS)
    start(bus, tmp_path / "ck")
    wait_ready(listener)
    feed(bus, listener, clouds)
    snap = ask(bus, listener, 4242)
    body = decode_snapshot(snap)
    total = sum(c.npoints for c in clouds)
    assert snap.points_inserted == total
    assert snap.nblocks == body.nblocks > 1000
    assert snap.sweep_id == 0
    # the blocks lie on the scene's surfaces
    cols = mls_io.columns(body)
    dist = mls_eval.block_surface_distance(scene, cols)
    assert (dist > 0.05).mean() <= 0.01
    # the observed bands travel with it; cells under the robot's sight are observed
    assert body.ncells == body.ni * body.nj
    assert np.isfinite(cols["observed_z_min"]).sum() > body.nblocks / 2
    # a region answers with only its cells
    reg = decode_snapshot(ask(bus, listener, 4243, has_region=True, min_x=4.0, min_y=3.6, max_x=5.2, max_y=4.4))
    rc = mls_io.columns(reg)
    assert 0 < reg.nblocks < body.nblocks
    xc, yc = mls_io.cell_centres(reg, rc["i"], rc["j"])
    assert (xc > 3.95).all() and (xc < 5.25).all() and (yc > 3.55).all() and (yc < 4.45).all()
    assert (np.abs(rc["z"] - 0.75) < 0.02).sum() > 10  # the table top
    # sections
    hs = ask(bus, listener, 4244, mls_request_t.HORIZONTAL_SECTION, "MLS_SECTION", section_z=0.75,
             section_tolerance=0.01)
    hb = decode_snapshot(hs.map)
    assert hs.kind == mls_request_t.HORIZONTAL_SECTION and hb.nblocks > 50
    hz = mls_io.columns(hb)
    assert ((hz["bottom"] - 0.011 <= 0.75) & (0.75 <= hz["z"] + 0.011)).all()
    vs = decode_snapshot(ask(bus, listener, 4245, mls_request_t.VERTICAL_SECTION, "MLS_SECTION",
                             x0=2.0, y0=4.0, x1=7.9, y1=4.0).map)
    vz = mls_io.columns(vs)
    assert vs.nblocks > 10 and (vz["j"] == vz["j"][0]).all()
    assert (np.abs(vz["z"] - 0.75) < 0.02).any() and (np.abs(vz["z"]) < 0.02).any()
    un = decode_snapshot(ask(bus, listener, 4246, mls_request_t.UNEXPLORED, "MLS_SECTION").map)
    assert un.nblocks == 0 and un.ncells == un.ni * un.nj
    explored = np.isfinite(np.asarray(un.observed_z_min))
    assert 0.2 < explored.mean() < 1.0
    # an unknown kind is refused on ERRORS with the id
    request(bus, 4247, kind=42)
    err = listener.wait_for("ERRORS", lambda m: m.request_id == 4247, timeout=5)
    assert "unknown request kind" in err.reason


def test_sweep_done_publishes_a_snapshot(bus, tmp_path, office_clouds):
    _, clouds = office_clouds
    listener = bus.listen(CHANNELS)
    start(bus, tmp_path / "ck")
    wait_ready(listener)
    feed(bus, listener, clouds[:5])
    st = sweep_status_t()
    st.utime, st.request_id, st.sweep_id, st.state, st.npans, st.progress, st.message = (
        5, 1, 0, sweep_status_t.DONE, 1, 1.0, "")
    bus.publish("SWEEP_STATUS", st)
    snap = listener.wait_for("MLS_SNAPSHOT", lambda m: m.request_id == 0, timeout=5)
    assert snap.points_inserted == sum(c.npoints for c in clouds[:5])


def lying_bytes(cloud: point_cloud_t, npoints: int) -> bytes:
    """The encoding of `cloud` with its npoints field replaced (after the fingerprint, utime,
    scan_seq, sweep_id, scan_start_utime, ground_truth and the source string)."""
    data = bytearray(cloud.encode())
    off = 8 + 8 * 4 + 1
    slen = struct.unpack_from(">i", data, off)[0]
    off += 4 + slen
    struct.pack_into(">i", data, off, npoints)
    return bytes(data)


def test_hostile_input_is_counted_and_the_server_keeps_serving(bus, tmp_path, office_clouds):
    _, clouds = office_clouds
    listener = bus.listen(CHANNELS)
    proc = start(bus, tmp_path / "ck")
    wait_ready(listener)
    good = clouds[3]
    bus.publish("POINTS", b"\x00garbage" * 10)
    bus.publish("POINTS", lying_bytes(good, -5))
    bus.publish("POINTS", lying_bytes(good, good.npoints + 1000))
    bus.publish("POINTS", lying_bytes(good, 2**31 - 1))
    bus.publish("MLS_REQUEST", b"nonsense")
    bus.publish("MLS_LOAD", b"nonsense")
    bad = point_cloud_t.decode(good.encode())
    bad.origin_index = [5] * bad.npoints  # only one origin
    bus.publish("POINTS", bad)
    nan = point_cloud_t.decode(good.encode())
    nan.xyz = [[float("nan"), 0.0, 0.0]] * 3 + [list(p) for p in nan.xyz[3:]]
    nan.variance = list(nan.variance[:3]) + [-1.0] * 2 + list(nan.variance[5:])
    nan.xyz[5] = [1e9, 0.0, 0.0]
    bus.publish("POINTS", nan)
    c = heartbeat(listener, lambda c: c.get("points_rejected_origin", 0) >= good.npoints and
                  c.get("points_rejected_nonfinite", 0) >= 3, timeout=10)
    assert c["rejected_decode"] >= 6
    assert c["points_rejected_origin"] == good.npoints
    assert c["points_rejected_nonfinite"] == 3
    assert c["points_rejected_variance"] == 2
    assert c["points_rejected_range"] + c["points_rejected_bounds"] == 1
    assert c["points_inserted"] == good.npoints - 6
    # a lying load is refused with a reason, the map is kept
    env = mls_snapshot_t()
    env.request_id, env.encoding, env.payload, env.nbytes = 77, mls_snapshot_t.ZLIB, b"\x78\x9cnotzlib", 9
    bus.publish("MLS_LOAD", env)
    err = listener.wait_for("ERRORS", lambda m: m.request_id == 77, timeout=5)
    assert "not loaded" in err.reason
    snap = ask(bus, listener, 99)
    assert snap.points_inserted == good.npoints - 6 and snap.nblocks > 0
    assert proc.poll() is None


def test_scans_that_never_came_are_counted_by_their_scan_seq(bus, tmp_path, office_clouds):
    """The bus is UDP: a POINTS message lost on the way (a full socket buffer) leaves a gap in
    its source's scan_seq, counted as scans_seq_gaps.  A source starting again (its numbering
    going back, or jumping far) and a second source are not losses."""
    _, clouds = office_clouds
    listener = bus.listen(CHANNELS)
    start(bus, tmp_path / "ck")
    wait_ready(listener)
    sent = [("sync", 10), ("sync", 11), ("sync", 15), ("devsim", 1), ("devsim", 2), ("sync", 3),
            ("sync", 4), ("sync", 10**9), ("sync", 10**9 + 2)]
    for k, (source, seq) in enumerate(sent):
        c = copy.deepcopy(clouds[k % len(clouds)])
        c.source, c.scan_seq = source, seq
        bus.publish("POINTS", c)
        time.sleep(0.02)
    c = heartbeat(listener, lambda c: c.get("scans_in", 0) == len(sent), timeout=20)
    assert c["scans_seq_gaps"] == 3 + 1, c  # 12..14, then 10**9 + 1


def test_overload_drops_the_oldest_and_counts(bus, tmp_path, office_clouds):
    _, clouds = office_clouds
    listener = bus.listen(CHANNELS)
    start(bus, tmp_path / "ck", "--set", "queue_max_scans=2")
    wait_ready(listener)
    # bursts of the whole sweep, pre-encoded, as fast as the bus takes them: a queue of 2 overflows
    data = [c.encode() for c in clouds]
    sent = 0
    for _ in range(4):
        for d in data:
            bus.publish("POINTS", d)
            sent += 1
    # The burst is over when two heartbeats in a row show the same scans in and dropped (the first
    # one with an empty queue can come in the middle of the burst, when a loaded machine
    # deschedules the publisher and the server catches up).
    settled = lambda c: (c.get("scans_in", 0), c.get("scans_dropped_overload", 0))
    deadline = time.monotonic() + 30
    while True:
        with listener.cond:
            hbs = [dict(zip(m.counter_names, m.counter_values)) for m in listener.messages["HEARTBEAT"]
                   if m.name == "mls_map"]
        if len(hbs) >= 2 and hbs[-1].get("queue_scans", 1) == 0 and hbs[-1].get("scans_in", 0) > 0 \
                and settled(hbs[-1]) == settled(hbs[-2]):
            c = hbs[-1]
            break
        assert time.monotonic() < deadline, hbs[-1:]
        time.sleep(0.1)
    assert c["scans_dropped_overload"] > 0, c
    assert c["points_dropped_overload"] >= c["scans_dropped_overload"] * min(x.npoints for x in clouds)
    # Every scan either went in or was counted as dropped (the kernel may lose some of a burst
    # from the socket's buffer too: then fewer are accounted for, never more).
    assert c["scans_in"] + c["scans_dropped_overload"] <= sent
    total_points = 4 * sum(x.npoints for x in clouds)
    assert c["points_in"] + c["points_dropped_overload"] <= total_points
    if c["scans_in"] + c["scans_dropped_overload"] == sent:
        assert c["points_in"] + c["points_dropped_overload"] == total_points, c
    assert c["points_inserted"] > 0


def test_checkpoint_survives_sigkill_and_a_truncated_one_is_refused(bus, tmp_path, office_clouds):
    _, clouds = office_clouds
    ck = tmp_path / "ck"
    listener = bus.listen(CHANNELS)
    proc = start(bus, ck, name="first")
    wait_ready(listener)
    half = len(clouds) // 2
    feed(bus, listener, clouds[:half])
    request(bus, 1, mls_request_t.CHECKPOINT)
    heartbeat(listener, lambda c: c.get("checkpoints_written", 0) >= 1)
    first = decode_snapshot(ask(bus, listener, 2))
    feed(bus, listener, clouds[half:])
    request(bus, 3, mls_request_t.CHECKPOINT)
    heartbeat(listener, lambda c: c.get("checkpoints_written", 0) >= 2)
    second = ask(bus, listener, 4)
    os.killpg(proc.pid, signal.SIGKILL)  # no chance to write anything more
    proc.wait(5)
    files = sorted(ck.glob("checkpoint-*.mlsck"))
    assert len(files) == 2 and not list(ck.glob("*.tmp"))
    # restart: the map is back, exactly
    listener2 = bus.listen(CHANNELS)
    proc2 = start(bus, ck, name="second")
    wait_ready(listener2)
    again = ask(bus, listener2, 5)
    assert again.points_inserted == second.points_inserted
    assert decode_snapshot(again).encode() == decode_snapshot(second).encode()
    Bus_stop = type(bus).stop
    Bus_stop(proc2)
    # the newest file truncated (a crash while copying it, a full disk): refused, the previous used
    newest = sorted(ck.glob("checkpoint-*.mlsck"))[-1]
    data = newest.read_bytes()
    newest.write_bytes(data[: len(data) // 2])
    listener3 = bus.listen(CHANNELS)
    proc3 = start(bus, ck, name="third")
    wait_ready(listener3)
    back = ask(bus, listener3, 6)
    log = bus.log_of(proc3)
    assert "checkpoint refused" in log and "truncated" in log
    assert newest.exists()
    assert decode_snapshot(back).nblocks == first.nblocks
    with pytest.raises(mls_io.CheckpointError, match="truncated"):
        mls_io.read_checkpoint(newest)
    # SIGTERM writes a final checkpoint
    Bus_stop(proc3)
    assert len(list(ck.glob("checkpoint-*.mlsck"))) >= 2


def test_map_save_load_export_cli(bus, tmp_path, office_clouds):
    _, clouds = office_clouds
    listener = bus.listen(CHANNELS)
    start(bus, tmp_path / "ck")
    wait_ready(listener)
    feed(bus, listener, clouds[:8])
    tiltmap = [str(paths.REPO / "tiltmap")]
    saved = tmp_path / "map.mlsck"
    r = subprocess.run(tiltmap + ["map", "save", str(saved)], env=bus.env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    body, meta = mls_io.read_checkpoint(saved)
    assert meta["points_inserted"] == sum(c.npoints for c in clouds[:8]) and body.nblocks > 100
    r = subprocess.run(tiltmap + ["map", "export", str(tmp_path / "out")], env=bus.env, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    lines = (tmp_path / "out" / "blocks.csv").read_text().splitlines()
    assert lines[0] == "i,j,x,y,z,variance,height,hits,kind,plane"
    assert len(lines) == body.nblocks + 1
    assert {ln.split(",")[8] for ln in lines[1:]} <= {"h", "v"}
    # clear, then load the saved map back: the server holds it again
    request(bus, 50, mls_request_t.CLEAR)
    cleared = listener.wait_for("MLS_SNAPSHOT", lambda m: m.request_id == 50, timeout=5)
    assert cleared.nblocks == 0
    r = subprocess.run(tiltmap + ["map", "load", str(saved)], env=bus.env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    back = decode_snapshot(ask(bus, listener, 51))
    assert back.encode() == body.encode()
    # a corrupt file is refused locally with a clear message
    bad = tmp_path / "bad.mlsck"
    bad.write_bytes(saved.read_bytes()[:-10])
    r = subprocess.run(tiltmap + ["map", "load", str(bad)], env=bus.env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "truncated" in r.stderr
