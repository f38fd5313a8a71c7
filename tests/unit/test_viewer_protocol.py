"""The viewer's server without a browser: the WebSocket (RFC 6455), the binary frame layout, the
translation of LCM messages, the newest-only policy for slow pages, and the server on a log and on
the live bus seen through our own WebSocket client."""
from __future__ import annotations

import json
import socket
import struct
import sys
import threading
import time
import zlib
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data"))
import viewer_synth as vs  # noqa: E402

from tiltmap import lcmlog  # noqa: E402
from tiltmap import websocket as ws  # noqa: E402
from tiltmap.snapshot import decode_snapshot, encode_snapshot  # noqa: E402
from tiltmap.viewer_server import Client, Translator, ViewerServer, pack_binary, unpack_binary  # noqa: E402
from tiltmap_lcm import mls_snapshot_t, nav_grid_t, plane_list_t  # noqa: E402

LOG = Path(__file__).resolve().parents[1] / "data" / "viewer_office.lcmlog"


# ------------------------------------------------------------------ RFC 6455
def test_accept_key_is_the_rfc_example():
    assert ws.accept_key("dGhlIHNhbXBsZSBub25jZQ==") == "s3pPLMBiTxaQ9kYGzzhZRbK+xOo="


def test_handshake_refuses_a_plain_request():
    with pytest.raises(ws.ProtocolError):
        ws.handshake_response({"Sec-WebSocket-Key": "x", "Upgrade": "h2c"})


@pytest.mark.parametrize("n", [0, 1, 125, 126, 65535, 65536, 200_000])
@pytest.mark.parametrize("masked", [False, True])
def test_frames_round_trip_at_every_length_encoding(n, masked):
    payload = bytes(np.random.default_rng(n).integers(0, 256, n, dtype=np.uint8))
    a, b = socket.socketpair()
    with a, b:
        frame = ws.encode_frame(ws.OP_BINARY, payload, mask=masked)
        # the header: 2 bytes, +2 for 126..65535, +8 beyond, +4 mask
        assert len(frame) == n + 2 + (2 if 126 <= n < 65536 else 8 if n >= 65536 else 0) + (4 if masked else 0)
        t = threading.Thread(target=a.sendall, args=(frame,))
        t.start()
        fin, op, got = ws.read_frame(b, require_mask=masked)
        t.join()
        assert fin and op == ws.OP_BINARY and got == payload


def test_server_side_reassembles_fragments_answers_ping_and_close():
    a, b = socket.socketpair()
    with a, b:
        server = ws.Connection(b, is_server=True)
        a.sendall(ws.encode_frame(ws.OP_TEXT, b"hel", mask=True, fin=False) +
                  ws.encode_frame(ws.OP_PING, b"p1", mask=True) +
                  ws.encode_frame(ws.OP_CONT, b"lo", mask=True, fin=True))
        assert server.recv_message() == (ws.OP_TEXT, b"hello")
        fin, op, data = ws.read_frame(a, require_mask=False)
        assert (op, data) == (ws.OP_PONG, b"p1")
        a.sendall(ws.encode_frame(ws.OP_CLOSE, struct.pack(">H", 1000), mask=True))
        with pytest.raises(ws.ConnectionClosed):
            server.recv_message()
        fin, op, data = ws.read_frame(a, require_mask=False)
        assert op == ws.OP_CLOSE and struct.unpack(">H", data)[0] == 1000


def test_unmasked_client_frames_are_a_protocol_error():
    a, b = socket.socketpair()
    with a, b:
        a.sendall(ws.encode_frame(ws.OP_TEXT, b"x", mask=False))
        with pytest.raises(ws.ProtocolError):
            ws.Connection(b, is_server=True).recv_message()


# ------------------------------------------------------------------ frames and translation
def test_binary_frames_keep_arrays_aligned_and_exact():
    arrays = {"a": np.arange(7, dtype=np.float32), "b": np.array([1, -2, 3], np.int8),
              "c": np.arange(5, dtype=np.int32) * -3, "d": np.zeros(0, np.uint8)}
    frame = pack_binary({"type": "t", "x": 1.5}, arrays)
    header, back = unpack_binary(frame)
    assert header["type"] == "t" and header["x"] == 1.5
    for m in header["arrays"]:
        assert m["offset"] % 8 == 0
    for k, v in arrays.items():
        assert back[k].dtype == v.dtype and np.array_equal(back[k], v)


@pytest.fixture(scope="module")
def log_messages():
    snaps = lcmlog.decode_all(LOG, "MLS_SNAPSHOT", mls_snapshot_t)
    planes = lcmlog.decode_all(LOG, "PLANES", plane_list_t)
    grids = lcmlog.decode_all(LOG, "NAV_GRID", nav_grid_t)
    return snaps, planes, grids


def test_snapshot_planes_and_grid_translate_to_exact_columns(log_messages):
    snaps, planes, grids = log_messages
    tr = Translator()
    key, frame = tr.translate("MLS_SNAPSHOT", snaps[-1].encode(), 5)
    header, a = unpack_binary(frame)
    body = decode_snapshot(snaps[-1])
    assert key == "snapshot" and header["nblocks"] == body.nblocks == len(a["x"]) > 5000
    assert header["seq"] == snaps[-1].seq and header["cell_size"] == pytest.approx(0.05)
    assert np.array_equal(a["x"], np.asarray(body.x, np.float32))
    assert np.array_equal(a["cell_j"], np.asarray(body.cell_j, np.int32))
    assert np.array_equal(a["kind"], np.asarray(body.kind, np.int8))
    key, frame = tr.translate("PLANES", planes[-1].encode(), 5)
    header, a = unpack_binary(frame)
    assert [p["id"] for p in header["planes"]] == [p.id for p in planes[-1].planes]
    assert header["planes"][0]["label_name"] == "floor"
    assert len(a["inlier_block"]) == sum(p.ninliers for p in planes[-1].planes)
    key, frame = tr.translate("NAV_GRID", grids[-1].encode(), 5)
    header, a = unpack_binary(frame)
    classes = np.frombuffer(zlib.decompress(grids[-1].classes), np.int8)
    assert np.array_equal(a["classes"], classes.astype(np.uint8))
    assert np.bincount(a["classes"], minlength=4).tolist() == list(grids[-1].counts)


def test_bad_messages_are_value_errors_not_crashes(log_messages):
    snaps, _, grids = log_messages
    tr = Translator()
    with pytest.raises(ValueError):
        tr.translate("MLS_SNAPSHOT", b"\x00" * 40, 0)
    bad = mls_snapshot_t.decode(snaps[0].encode())
    bad.payload = b"not zlib at all"
    bad.nbytes = len(bad.payload)
    with pytest.raises(ValueError):
        tr.translate("MLS_SNAPSHOT", bad.encode(), 0)
    g = nav_grid_t.decode(grids[0].encode())
    g.width += 1                                  # classes no longer fill width x height
    with pytest.raises(ValueError):
        tr.translate("NAV_GRID", g.encode(), 0)
    assert tr.translate("SOMETHING_ELSE", b"xx", 0) is None


def test_region_snapshots_for_other_requests_do_not_replace_the_map():
    pts = np.array([[x, y, 0.0] for x in np.arange(0.01, 2.0, 0.05) for y in np.arange(0.01, 2.0, 0.05)])
    whole = vs.blocks_from_points(pts)
    region = vs.blocks_from_points(pts[(pts[:, 0] < 1.0) & (pts[:, 1] < 1.0)])
    tr = Translator()

    def snap(body, request_id, seq):
        env = mls_snapshot_t()
        env.seq, env.request_id = seq, request_id
        return encode_snapshot(body, env).encode()

    assert tr.translate("MLS_SNAPSHOT", snap(whole, 0, 1), 0)[0] == "snapshot"
    assert tr.translate("MLS_SNAPSHOT", snap(region, 42, 2), 0) is None     # an answer to a region request
    assert tr.regions_skipped == 1
    assert tr.translate("MLS_SNAPSHOT", snap(whole, 43, 3), 0)[0] == "snapshot"   # a requested whole map
    header, _ = unpack_binary(tr.translate("MLS_SNAPSHOT", snap(region, 0, 4), 0)[1])
    assert header["nblocks"] == region.nblocks                               # periodic: always the map


def test_a_slow_page_gets_only_the_newest_frame_of_each_kind():
    class Fake:
        counters = {}

        def count(self, name, n=1):
            self.counters[name] = self.counters.get(name, 0) + n

    fake = Fake()
    c = Client(conn=None, server=fake)          # writer not started: the page "is behind"
    for k in range(5):
        c.offer("snapshot", f"s{k}")
        c.offer("heartbeat:a", f"a{k}")
    c.offer("heartbeat:b", "b0")
    assert c.pending == {"snapshot": "s4", "heartbeat:a": "a4", "heartbeat:b": "b0"}
    assert fake.counters["frames_replaced"] == 8


# ------------------------------------------------------------------ the server, through a client
def _read_until(conn, want, timeout=20.0):
    """Frames until want(frames) is true; returns all frames read as (header, arrays|None)."""
    frames = []
    conn.sock.settimeout(timeout)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        op, data = conn.recv_message()
        frames.append((json.loads(data), None) if op == ws.OP_TEXT else unpack_binary(data))
        if want(frames):
            return frames
    raise TimeoutError(f"got {[h['type'] for h, _ in frames]}")


def test_server_replays_a_log_to_a_page_and_listens_on_loopback_only():
    server = ViewerServer(port=0, log=LOG, speed=20.0).start()
    try:
        assert server.http.server_address[0] == "127.0.0.1"
        conn = ws.connect("127.0.0.1", server.port, "/ws")
        frames = _read_until(conn, lambda fs: any(h["type"] == "status" and h["replay_done"] for h, _ in fs))
        types = {h["type"] for h, _ in frames}
        assert {"snapshot", "planes", "grid", "heartbeat", "sweep", "ptu", "pose", "status"} <= types
        last = [h for h, _ in frames if h["type"] == "snapshot"][-1]
        assert last["seq"] == 3 and last["nblocks"] == decode_snapshot(
            lcmlog.decode_all(LOG, "MLS_SNAPSHOT", mls_snapshot_t)[-1]).nblocks
        sweeps = [h for h, _ in frames if h["type"] == "sweep"]
        assert sweeps[-1]["state_name"] == "done" and sweeps[-1]["progress"] == 1.0
        names = {h["name"] for h, _ in frames if h["type"] == "heartbeat"}
        assert len(names) == 6
        # a page connecting after the replay is sent the current state at once
        late = ws.connect("127.0.0.1", server.port, "/ws")
        frames = _read_until(late, lambda fs: {"snapshot", "grid", "planes"} <= {h["type"] for h, _ in fs}, 5)
        assert [h for h, _ in frames if h["type"] == "snapshot"][0]["seq"] == 3
        late.close()
        conn.close()
        # static files: the page and the locally installed three.js; nothing else
        import urllib.request
        with urllib.request.urlopen(server.url) as r:
            assert b"importmap" in r.read()
        with urllib.request.urlopen(server.url + "lib/three.module.js") as r:
            assert r.headers["Content-Type"].startswith("text/javascript") and b"REVISION" in r.read()
        with pytest.raises(urllib.error.HTTPError):
            urllib.request.urlopen(server.url + "../tiltmap/cli.py")
    finally:
        server.stop()


def test_server_on_the_live_bus_forwards_and_counts_bad_input(bus):
    server = ViewerServer(port=0, lcm_url=bus.url).start()
    try:
        conn = ws.connect("127.0.0.1", server.port, "/ws")
        _read_until(conn, lambda fs: any(h["type"] == "status" for h, _ in fs), 5)
        body = vs.blocks_from_points(np.array([[1.02, 2.03, 0.0], [1.03, 2.04, 0.01], [3.0, 1.0, 0.5],
                                               [3.01, 1.01, 0.54]]))
        env = mls_snapshot_t()
        env.seq, env.sweep_id, env.points_inserted = 7, 1, 4
        time.sleep(0.3)
        bus.publish("MLS_SNAPSHOT", b"garbage that is no snapshot")
        bus.publish("MLS_SNAPSHOT", encode_snapshot(body, env))
        bus.publish("HEARTBEAT", vs.heartbeat("mls_map", int(time.time() * 1e6), 3))
        frames = _read_until(conn, lambda fs: {"snapshot", "heartbeat"} <= {h["type"] for h, _ in fs}, 10)
        h, a = next((h, a) for h, a in frames if h["type"] == "snapshot")
        assert h["seq"] == 7 and h["nblocks"] == 2
        assert sorted(a["kind"].tolist()) == [0, 1]          # one floor patch, one vertical block
        hb = next(h for h, _ in frames if h["type"] == "heartbeat")
        assert hb["name"] == "mls_map" and hb["state"] == "ready"
        deadline = time.monotonic() + 5
        while server.counters.get("rejected_decode", 0) < 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert server.counters["rejected_decode"] == 1
        assert server.counters["in_mls_snapshot"] == 1
        conn.close()
    finally:
        server.stop()
