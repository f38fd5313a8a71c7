"""The live viewer's server: plain files of tools/viewer/ over HTTP and the LCM bus (or a replayed
log) to every page over a WebSocket (tools/viewer/README.md has the message protocol).

It listens on 127.0.0.1 unless told another address (`bind`), and opens the WebSocket only to a
page of its own origin (http://HOST:PORT as served, and the localhost / 127.0.0.1 / [::1] names of
it): a page of another site open in the same browser cannot read the map (a refusal is a 403, a
log line and the `refused_origin` counter).  Every page gets the project's palette first
(tiltmap.png.palette).  Messages are decoded here (snapshots inflated into typed columns, the nav
grid's classes inflated) and sent as compact frames; a page that falls behind gets only the newest
message of each kind (one slot per kind, and per service for heartbeats), never a growing queue.
"""
from __future__ import annotations

import json
import mimetypes
import select
import socket
import struct
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np

from . import websocket as ws
from .paths import REPO
from .planes_io import LABELS as PLANE_LABELS  # plane_t's label code -> name
from .png import palette

VIEWER_DIR = REPO / "tools" / "viewer"
# URL path -> file under tools/viewer (nothing else is served)
STATIC = {
    "/": "index.html",
    "/index.html": "index.html",
    "/app.js": "app.js",
    "/style.css": "style.css",
    "/lib/three.module.js": "node_modules/three/build/three.module.js",
    "/lib/OrbitControls.js": "node_modules/three/examples/jsm/controls/OrbitControls.js",
}
CHANNELS = {
    "snapshot": "MLS_SNAPSHOT", "planes": "PLANES", "grid": "NAV_GRID", "pose": "ROBOT_POSE",
    "ptu": "PTU_STATE", "sweep": "SWEEP_STATUS", "heartbeat": "HEARTBEAT", "points": "POINTS",
}
SWEEP_STATES = {0: "idle", 1: "moving to start", 2: "sweeping", 3: "done", 4: "failed"}


def pack_binary(header: dict, arrays: dict[str, np.ndarray]) -> bytes:
    """Binary frame: u32 LE length of a JSON header, the header, then each array at an 8-byte
    aligned offset from the frame's start.  header["arrays"] says name, dtype, offset, length."""
    dtypes = {np.dtype(np.float32): "f32", np.dtype(np.int32): "i32", np.dtype(np.uint8): "u8",
              np.dtype(np.int8): "i8", np.dtype(np.float64): "f64"}
    items = [(k, np.ascontiguousarray(v)) for k, v in arrays.items()]
    # the header's size depends on the offsets: lay out with room to spare, then fix up
    meta = [{"name": k, "dtype": dtypes[v.dtype], "offset": 0, "length": int(v.size)} for k, v in items]
    header = dict(header, arrays=meta)
    for _ in range(3):
        head = json.dumps(header, separators=(",", ":")).encode()
        pos = (4 + len(head) + 7) & ~7
        changed = False
        for m, (_, v) in zip(meta, items):
            if m["offset"] != pos:
                m["offset"], changed = pos, True
            pos = (pos + v.nbytes + 7) & ~7
        if not changed:
            break
    head = json.dumps(header, separators=(",", ":")).encode()
    out = bytearray(struct.pack("<I", len(head)) + head)
    for m, (_, v) in zip(meta, items):
        out += b"\0" * (m["offset"] - len(out))
        out += v.tobytes()
    return bytes(out)


def unpack_binary(frame: bytes) -> tuple[dict, dict[str, np.ndarray]]:
    """The inverse of pack_binary (tests)."""
    (n,) = struct.unpack_from("<I", frame)
    header = json.loads(frame[4:4 + n])
    types = {"f32": np.float32, "i32": np.int32, "u8": np.uint8, "i8": np.int8, "f64": np.float64}
    arrays = {m["name"]: np.frombuffer(frame, types[m["dtype"]], m["length"], m["offset"])
              for m in header["arrays"]}
    return header, arrays


class Translator:
    """LCM messages -> page frames: (slot key, frame) with frame a str (JSON) or bytes (binary).
    Bad messages raise ValueError (tiltmap.stage.Refused, with its counter, for what the message check
    and the snapshot codec refuse); the server counts and logs them."""

    def __init__(self, channels: dict[str, str] | None = None):
        from tiltmap_lcm import (heartbeat_t, mls_snapshot_t, nav_grid_t, plane_list_t,
                                 point_cloud_t, pose2d_t, ptu_state_t, sweep_status_t)
        self.channels = dict(CHANNELS, **(channels or {}))
        types = {"snapshot": mls_snapshot_t, "planes": plane_list_t, "grid": nav_grid_t,
                 "pose": pose2d_t, "ptu": ptu_state_t, "sweep": sweep_status_t,
                 "heartbeat": heartbeat_t, "points": point_cloud_t}
        self.by_channel = {self.channels[k]: (k, types[k]) for k in types}
        self.full_region: tuple[int, int, int, int] | None = None   # of the last whole-map snapshot
        self.regions_skipped = 0

    def translate(self, channel: str, data: bytes, t_us: int) -> tuple[str, str | bytes] | None:
        entry = self.by_channel.get(channel)
        if entry is None:
            return None
        kind, lcm_type = entry
        from .stage import RAW, decode_message   # the one LCM message check (raises Refused)
        msg = decode_message(lcm_type, channel, data, RAW)
        return getattr(self, "_" + kind)(msg, t_us)

    @staticmethod
    def _json(obj) -> str:
        return json.dumps(obj, separators=(",", ":"), allow_nan=False)

    def _snapshot(self, m, t_us):
        from .snapshot import SnapshotError, decode_snapshot
        from .stage import Refused
        try:
            b = decode_snapshot(m)
        except SnapshotError as e:
            raise Refused("rejected_snapshot", str(e)) from e
        region = (b.min_i, b.min_j, b.ni, b.nj)
        if m.request_id != 0 and self.full_region is not None and _inside(region, self.full_region) \
                and region != self.full_region:
            # someone's request for a region of the map: not the whole map the page shows
            self.regions_skipped += 1
            return None
        self.full_region = region
        n = b.nblocks
        cols = {"cell_i": (b.cell_i, np.int32), "cell_j": (b.cell_j, np.int32), "x": (b.x, np.float32),
                "y": (b.y, np.float32), "z": (b.z, np.float32), "height": (b.height, np.float32),
                "variance": (b.variance, np.float32), "hits": (b.hits, np.int32),
                "kind": (b.kind, np.int8), "flags": (b.flags, np.int8)}
        arrays = {}
        for name, (v, dt) in cols.items():
            a = np.asarray(v, dt)
            if a.shape != (n,):
                raise ValueError(f"snapshot: column {name} has {a.size} entries for {n} blocks")
            arrays[name] = a
        header = {"type": "snapshot", "t": t_us, "seq": m.seq, "sweep_id": m.sweep_id,
                  "points_inserted": m.points_inserted, "nblocks": n, "cell_size": b.cell_size_m,
                  "origin": [b.origin_x_m, b.origin_y_m]}
        return "snapshot", pack_binary(header, arrays)

    def _planes(self, m, t_us):
        planes, inliers = [], []
        for p in m.planes:
            vals = [*p.point, *p.normal, *p.axis_u, *p.axis_v, p.min_u, p.max_u, p.min_v, p.max_v]
            if not all(np.isfinite(vals)):
                raise ValueError(f"planes: plane {p.id} has a non-finite number")
            planes.append({"id": p.id, "label": int(p.label), "label_name": PLANE_LABELS.get(p.label, "other"),
                           "point": list(p.point), "normal": list(p.normal), "axis_u": list(p.axis_u),
                           "axis_v": list(p.axis_v), "extent": [p.min_u, p.max_u, p.min_v, p.max_v],
                           "ninliers": p.ninliers, "rms": float(p.rms_m)})
            inliers.append(np.asarray(p.inlier_block, np.int32))
        header = {"type": "planes", "t": t_us, "snapshot_seq": m.snapshot_seq, "nblocks": m.nblocks,
                  "nleftover": m.nleftover, "compute_ms": float(m.compute_ms), "planes": planes}
        flat = np.concatenate(inliers) if inliers else np.zeros(0, np.int32)
        return "planes", pack_binary(header, {"inlier_block": flat})

    def _grid(self, m, t_us):
        from .nav_io import decode_nav_grid     # the one nav grid codec (raises NavGridError, a ValueError)
        grid = decode_nav_grid(m)
        raw = grid.classes.tobytes()             # row-major from (x_min, y_min), as the message has it
        header = {"type": "grid", "t": t_us, "snapshot_seq": m.snapshot_seq, "width": m.width,
                  "height": m.height, "resolution": m.resolution_m, "x_min": m.x_min_m, "y_min": m.y_min_m,
                  "robot_size": m.robot_size_m, "counts": list(m.counts)}
        if not all(np.isfinite([m.resolution_m, m.x_min_m, m.y_min_m])) or m.resolution_m <= 0:
            raise ValueError("nav grid: bad geometry")
        return "grid", pack_binary(header, {"classes": np.frombuffer(raw, np.uint8)})

    def _pose(self, m, t_us):
        return "pose", self._json({"type": "pose", "t": t_us, "x": m.x, "y": m.y, "theta": m.theta})

    def _ptu(self, m, t_us):
        return "ptu", self._json({"type": "ptu", "t": t_us, "pan": m.pan_rad, "tilt": m.tilt_rad,
                                  "moving": bool(m.moving), "connected": bool(m.connected)})

    def _sweep(self, m, t_us):
        return "sweep", self._json({"type": "sweep", "t": t_us, "sweep_id": m.sweep_id, "state": m.state,
                                    "state_name": SWEEP_STATES.get(m.state, "?"), "progress": float(m.progress),
                                    "scans": m.scans, "pan_index": m.pan_index, "npans": m.npans,
                                    "message": m.message})

    def _heartbeat(self, m, t_us):
        counters = dict(zip(m.counter_names, (int(v) for v in m.counter_values)))
        return "heartbeat:" + m.name, self._json({
            "type": "heartbeat", "t": t_us, "name": m.name, "pid": m.pid, "seq": m.seq, "state": m.state,
            "detail": m.detail, "counters": counters})

    def _points(self, m, t_us):
        xyz = np.asarray(m.xyz, np.float32).reshape(-1)
        if xyz.size != 3 * m.npoints:
            raise ValueError("points: xyz size disagrees with npoints")
        header = {"type": "points", "t": t_us, "scan_seq": m.scan_seq, "sweep_id": m.sweep_id,
                  "npoints": m.npoints}
        return "points", pack_binary(header, {"xyz": xyz})


def _inside(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> bool:
    """Cell region a = (min_i, min_j, ni, nj) lies within region b."""
    return a[0] >= b[0] and a[1] >= b[1] and a[0] + a[2] <= b[0] + b[2] and a[1] + a[3] <= b[1] + b[3]


class Client:
    """One page: newest frame per slot, sent by its own writer thread."""

    def __init__(self, conn: ws.Connection, server: "ViewerServer"):
        self.conn = conn
        self.server = server
        self.pending: dict[str, str | bytes] = {}
        self.cond = threading.Condition()
        self.alive = True
        self.writer = threading.Thread(target=self._write_loop, daemon=True)

    def offer(self, key: str, frame: str | bytes) -> None:
        with self.cond:
            if key in self.pending:
                self.server.count("frames_replaced")
                del self.pending[key]   # re-insert: the order of arrival is the order of sending
            self.pending[key] = frame
            self.cond.notify()

    def _write_loop(self) -> None:
        while self.alive:
            with self.cond:
                while self.alive and not self.pending:
                    self.cond.wait(1.0)
                if not self.alive:
                    return
                key = next(iter(self.pending))
                frame = self.pending.pop(key)
            try:
                if isinstance(frame, bytes):
                    self.conn.send_binary(frame)
                else:
                    self.conn.send_text(frame)
                self.server.count("frames_sent")
            except ws.ConnectionClosed:
                self.stop()

    def stop(self) -> None:
        with self.cond:
            self.alive = False
            self.cond.notify()


LOCAL_NAMES = ("localhost", "127.0.0.1", "[::1]")
WILDCARDS = ("0.0.0.0", "::", "")


def allowed_origins(bind: str, port: int, extra=()) -> set[str]:
    """The origins whose pages may open the WebSocket: http://NAME:PORT for the local names, the
    bound address, and (bound to every address) this host's names; plus `extra` as given
    (e.g. http://localhost:9000 behind an ssh tunnel to another local port)."""
    names = set(LOCAL_NAMES)
    if bind in WILDCARDS:
        names |= {socket.gethostname().lower(), socket.getfqdn().lower()}
    elif bind not in ("127.0.0.1", "localhost", "::1"):
        names.add(f"[{bind}]" if ":" in bind else bind.lower())
    return {f"http://{n}:{port}" for n in names} | {o.rstrip("/").lower() for o in extra}


class _HTTPServer(ThreadingHTTPServer):
    """socketserver prints a traceback for a request that raised (a page closed mid-answer);
    here it is counted (request_errors) and logged once per kind of error.  ViewerServer sets
    `viewer` right after making it, before it serves a request."""
    viewer: "ViewerServer"

    def handle_error(self, request, client_address):
        err = sys.exc_info()[1]
        self.viewer.count("request_errors")
        self.viewer.log_once(f"request_error:{type(err).__name__}",
                             f"a request from {client_address[0]} ended with {type(err).__name__}: {err} "
                             "(counted as request_errors; logged once per kind)")


class _HTTPServer6(_HTTPServer):
    address_family = socket.AF_INET6


class ViewerServer:
    """HTTP + WebSocket on bind:port (127.0.0.1 by default), fed by the LCM bus (url) or by a log
    (log, speed).  `allow_origins`: origins allowed besides the server's own (allowed_origins)."""

    def __init__(self, port: int = 8080, lcm_url: str | None = None, log: str | Path | None = None,
                 speed: float = 1.0, channels: dict[str, str] | None = None, loop: bool = False,
                 viewer_dir: Path = VIEWER_DIR, out=sys.stdout, bind: str = "127.0.0.1",
                 allow_origins=()):
        self.translator = Translator(channels)
        self.lcm_url = lcm_url
        self.log = Path(log) if log else None
        self.speed = speed
        self.loop = loop
        self.viewer_dir = Path(viewer_dir)
        self.out = out
        self.clients: list[Client] = []
        self.latest: dict[str, str | bytes] = {}    # what a page that connects now is sent first
        self.lock = threading.Lock()
        self.counters: dict[str, int] = {}
        self.logged: set[str] = set()
        self.stopping = threading.Event()
        self.bus_time_us = 0
        self.source_done = False
        self.bind = bind
        server_class = _HTTPServer6 if ":" in bind else _HTTPServer
        self.http = server_class((bind, port), self._handler_class())
        self.http.viewer = self
        self.http.daemon_threads = True
        self.port = self.http.server_address[1]
        self.origins = allowed_origins(bind, self.port, allow_origins)
        self.palette_frame = json.dumps(dict(palette(), type="palette"), separators=(",", ":"))
        self.threads: list[threading.Thread] = []

    # -------------------------------------------------------------- bookkeeping
    def count(self, name: str, n: int = 1) -> None:
        with self.lock:
            self.counters[name] = self.counters.get(name, 0) + n

    def log_once(self, key: str, text: str) -> None:
        if key not in self.logged:
            self.logged.add(key)
            print(f"tiltmap view: {text}", file=self.out, flush=True)

    # -------------------------------------------------------------- messages to pages
    def dispatch(self, channel: str, data: bytes, t_us: int) -> None:
        self.bus_time_us = max(self.bus_time_us, t_us)
        try:
            item = self.translator.translate(channel, data, t_us)
        except ValueError as e:   # tiltmap.stage.Refused says its counter; any other: a bad value
            counter = getattr(e, "counter", "rejected_invalid")
            self.count(counter)
            self.log_once(f"{counter}:{channel}",
                          f"rejected a message on {channel} ({counter}): {e} (counted; more are not logged)")
            return
        if item is None:      # a region snapshot answering someone's request: not the whole map
            self.count("skipped_" + channel.lower())
            return
        self.count("in_" + channel.lower())
        self.broadcast(*item)

    def broadcast(self, key: str, frame: str | bytes) -> None:
        with self.lock:
            self.latest[key] = frame
            clients = list(self.clients)
        for c in clients:
            c.offer(key, frame)

    def status_frame(self) -> str:
        with self.lock:
            counters = dict(self.counters)
            npages = len(self.clients)
        return json.dumps({"type": "status", "now": self.bus_time_us, "source": "log" if self.log else "bus",
                           "log": self.log.name if self.log else None, "speed": self.speed,
                           "replay_done": self.source_done, "pages": npages, "counters": counters},
                          separators=(",", ":"))

    # -------------------------------------------------------------- sources
    def _bus_loop(self) -> None:
        import lcm
        from .config import lcm_url
        url = with_receive_buffer(self.lcm_url or lcm_url())
        lc = lcm.LCM(url)
        for channel in self.translator.by_channel:
            sub = lc.subscribe(channel, lambda ch, data: self.dispatch(ch, data, int(time.time() * 1e6)))
            try:
                sub.set_queue_capacity(64)
            except AttributeError:
                pass
        try:
            fd = lc.fileno()
            while not self.stopping.is_set():
                r, _, _ = select.select([fd], [], [], 0.1)
                if r:
                    lc.handle()
                else:
                    self.bus_time_us = max(self.bus_time_us, int(time.time() * 1e6))
        finally:
            # The LCM object ends here, in the thread that owns it: dropped later by whoever holds
            # this frame (a traceback kept by a test runner), its destructor joins LCM's receive
            # thread while holding the GIL, and has been seen to hang the whole process.
            del lc

    def _log_loop(self) -> None:
        from .lcmlog import events
        while not self.stopping.is_set():
            start_wall, start_log = time.monotonic(), None
            try:
                for e in events(self.log, set(self.translator.by_channel)):
                    if start_log is None:
                        start_log = e.timestamp
                    due = start_wall + (e.timestamp - start_log) / 1e6 / self.speed
                    while not self.stopping.is_set():
                        left = due - time.monotonic()
                        if left <= 0:
                            break
                        self.bus_time_us = max(self.bus_time_us, start_log + int(
                            (time.monotonic() - start_wall) * self.speed * 1e6))
                        time.sleep(min(left, 0.1))
                    if self.stopping.is_set():
                        return
                    self.dispatch(e.channel, e.data, e.timestamp)
            except (OSError, ValueError) as e:
                self.log_once("log", f"{self.log}: {e}")
                self.count("log_errors")
            if not self.loop:
                break
        self.source_done = True
        self.log_once("done", f"replay of {self.log} done; still serving (Ctrl-C to stop)")

    def _status_loop(self) -> None:
        while not self.stopping.wait(0.5):
            if self.log and self.source_done:
                pass  # the replay clock stays where the log ended: heartbeats stay as they were
            self.broadcast("status", self.status_frame())

    # -------------------------------------------------------------- HTTP and WebSocket
    def _handler_class(self):
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"
            server_version = "tiltmap-view"

            def log_message(self, fmt, *args):  # quiet: one line per request is noise
                pass

            def do_GET(self):
                path = self.path.split("?", 1)[0]
                if path == "/ws":
                    return self._websocket()
                if path == "/favicon.ico":
                    self.send_response(204)
                    self.send_header("Content-Length", "0")
                    self.end_headers()
                    return None
                rel = STATIC.get(path)
                if rel is None:
                    return self._send(404, b"not found\n", "text/plain")
                f = server.viewer_dir / rel
                if not f.is_file():
                    hint = b" (run tools/viewer/setup.sh)" if "node_modules" in rel else b""
                    return self._send(404, b"missing: " + rel.encode() + hint + b"\n", "text/plain")
                ctype = "text/javascript" if f.suffix == ".js" else (
                    mimetypes.guess_type(f.name)[0] or "application/octet-stream")
                return self._send(200, f.read_bytes(), ctype)

            def _send(self, code, body, ctype):
                self.send_response(code)
                self.send_header("Content-Type", ctype + ("; charset=utf-8" if ctype.startswith("text") else ""))
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(body)

            def _websocket(self):
                # Browsers send Origin with every WebSocket handshake (RFC 6455 §4.1): a page of
                # another origin is refused.  A client without one is not a browser page (tests,
                # tools), which Origin cannot restrict anyway.
                origin = self.headers.get("Origin")
                if origin is not None and origin.rstrip("/").lower() not in server.origins:
                    server.count("refused_origin")
                    server.log_once("origin:" + origin[:100], f"refused a WebSocket from origin {origin[:100]!r} "
                                    f"(allowed: {', '.join(sorted(server.origins))}); counted as refused_origin")
                    return self._send(403, b"forbidden: this origin may not open the viewer's WebSocket\n",
                                      "text/plain")
                try:
                    answer = ws.handshake_response(self.headers)
                except ws.ProtocolError as e:
                    return self._send(400, f"{e}\n".encode(), "text/plain")
                self.wfile.write(answer)
                self.wfile.flush()
                self.close_connection = True
                conn = ws.Connection(self.connection, is_server=True)
                client = Client(conn, server)
                with server.lock:
                    server.clients.append(client)
                    current = dict(server.latest)
                server.count("pages_connected")
                client.offer("palette", server.palette_frame)    # first: the page draws with it
                for key, frame in current.items():
                    client.offer(key, frame)
                client.offer("status", server.status_frame())
                client.writer.start()
                try:
                    while client.alive and not server.stopping.is_set():
                        op, payload = conn.recv_message()
                        if op == ws.OP_TEXT:
                            server._from_page(client, payload)
                except (ws.ConnectionClosed, ws.ProtocolError, OSError):
                    pass
                finally:
                    client.stop()
                    with server.lock:
                        if client in server.clients:
                            server.clients.remove(client)
                    try:
                        conn.close()
                    except OSError:
                        pass

        return Handler

    def _from_page(self, client: Client, payload: bytes) -> None:
        """Pages say what they have drawn (tests read it from the status counters)."""
        try:
            msg = json.loads(payload)
        except ValueError:
            self.count("rejected_page_messages")
            return
        if isinstance(msg, dict) and msg.get("type") == "rendered":
            with self.lock:
                self.counters["page_rendered_blocks"] = int(msg.get("blocks", 0))

    # -------------------------------------------------------------- life cycle
    def start(self) -> "ViewerServer":
        targets = [self.http.serve_forever, self._status_loop,
                   self._log_loop if self.log else self._bus_loop]
        for target in targets:
            t = threading.Thread(target=target, daemon=True)
            t.start()
            self.threads.append(t)
        return self

    def stop(self) -> None:
        self.stopping.set()
        self.http.shutdown()
        with self.lock:
            clients = list(self.clients)
        for c in clients:
            c.stop()
            try:
                c.conn.close(1001, "server stopping")
            except OSError:
                pass
        self.http.server_close()
        for t in self.threads:
            if t is not threading.current_thread():
                t.join(timeout=5)

    @property
    def url(self) -> str:
        if self.bind in WILDCARDS:
            host = socket.gethostname()
        else:
            host = f"[{self.bind}]" if ":" in self.bind else self.bind
        return f"http://{host}:{self.port}/"


def with_receive_buffer(url: str, size: int = 4 << 20) -> str:
    """Snapshots are megabytes of UDP fragments (docs/design.md §2): a large socket buffer unless the URL
    already sets one."""
    if url.startswith("udpm://") and "recv_buf_size" not in url:
        url += ("&" if "?" in url else "?") + f"recv_buf_size={size}"
    return url


def missing_libraries(viewer_dir: Path = VIEWER_DIR) -> list[str]:
    return [rel for rel in STATIC.values() if not (viewer_dir / rel).is_file()]
