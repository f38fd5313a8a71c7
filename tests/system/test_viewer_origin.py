"""The viewer's WebSocket opens only to pages of the viewer's own origin (a page of another site
open in the same browser must not read the map), `--bind` chooses the address, and the page's
colours are the project's one palette (tools/tiltmap/png.py), sent by the server."""
from __future__ import annotations

import base64
import io
import json
import os
import re
import socket
import sys
import time

import numpy as np
import pytest

from tiltmap import paths, png, render
from tiltmap import websocket as ws
from tiltmap.viewer_server import ViewerServer, allowed_origins

LOG = paths.REPO / "tests" / "data" / "viewer_office.lcmlog"


def handshake(host: str, port: int, origin: str | None, host_header: str | None = None):
    """A WebSocket opening request with the given Origin (None: no Origin header, as a
    non-browser client); returns (status code, the socket just after the answer's headers)."""
    sock = socket.create_connection((host, port), timeout=10)
    key = base64.b64encode(os.urandom(16)).decode()
    lines = ["GET /ws HTTP/1.1", f"Host: {host_header or f'{host}:{port}'}", "Upgrade: websocket",
             "Connection: Upgrade", f"Sec-WebSocket-Key: {key}", "Sec-WebSocket-Version: 13"]
    if origin is not None:
        lines.append(f"Origin: {origin}")
    sock.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
    head = b""
    while not head.endswith(b"\r\n\r\n"):    # byte by byte: the first frame may follow at once
        chunk = sock.recv(1)
        if not chunk:
            break
        head += chunk
    status = int(head.split(b" ", 2)[1])
    return status, sock


@pytest.fixture
def server(bus):
    out = io.StringIO()
    s = ViewerServer(port=0, lcm_url=bus.url, out=out).start()
    s.test_out = out
    yield s
    s.stop()


@pytest.mark.parametrize("origin", ["http://evil.example", "https://evil.example",
                                    "http://evil.example:{port}",      # DNS rebinding: same port, other name
                                    "http://127.0.0.1:1", "http://localhost:{port}.evil.example", "null"])
def test_a_forged_origin_cannot_open_the_websocket(server, origin):
    origin = origin.format(port=server.port)
    status, sock = handshake("127.0.0.1", server.port, origin, host_header=f"evil.example:{server.port}")
    sock.close()
    assert status == 403
    assert server.counters.get("refused_origin") == 1 and server.counters.get("pages_connected") is None
    assert f"refused a WebSocket from origin {origin!r}" in server.test_out.getvalue()


@pytest.mark.parametrize("origin", ["http://127.0.0.1:{port}", "http://localhost:{port}", "http://LOCALHOST:{port}/",
                                    "http://[::1]:{port}", None])
def test_the_viewers_own_origin_opens_it_and_gets_the_palette_first(server, origin):
    status, sock = handshake("127.0.0.1", server.port, origin and origin.format(port=server.port))
    assert status == 101
    conn = ws.Connection(sock, is_server=False)
    op, data = conn.recv_message()
    first = json.loads(data)
    assert op == ws.OP_TEXT and first["type"] == "palette"
    assert {k: v for k, v in first.items() if k != "type"} == png.palette()
    op, data = conn.recv_message()
    assert json.loads(data)["type"] == "status"
    conn.close()
    assert server.counters.get("refused_origin") is None


def test_allowed_origins_by_address():
    assert allowed_origins("127.0.0.1", 8080) == {"http://localhost:8080", "http://127.0.0.1:8080",
                                                  "http://[::1]:8080"}
    assert "http://192.168.1.5:8080" in allowed_origins("192.168.1.5", 8080)
    every = allowed_origins("0.0.0.0", 8080)
    assert f"http://{socket.gethostname().lower()}:8080" in every
    assert "http://localhost:9000" in allowed_origins("127.0.0.1", 8080, ["http://localhost:9000/"])


def test_bind_and_allow_origin_on_the_command_line(bus):
    """`tiltmap view --bind 127.0.0.2`: listens there only, says so, and takes that address's origin
    (plus an --allow-origin) but not another's."""
    p = bus.spawn([sys.executable, "-m", "tiltmap.cli", "view", "--port", "0", "--bind", "127.0.0.2", "--log", str(LOG),
                   "--allow-origin", "http://localhost:9000"], "view")
    try:
        deadline = time.monotonic() + 30
        while "tiltmap view: http" not in bus.log_of(p) and time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.1)
        line = bus.log_of(p).encode()
        m = re.search(rb"http://127\.0\.0\.2:(\d+)/", line)
        assert m, line
        port = int(m.group(1))
        for origin, want in ((f"http://127.0.0.2:{port}", 101), ("http://localhost:9000", 101),
                             (f"http://localhost:{port}", 101), ("http://evil.example", 403)):
            status, sock = handshake("127.0.0.2", port, origin)
            sock.close()
            assert status == want, origin
        with pytest.raises(OSError):
            socket.create_connection(("127.0.0.1", port), timeout=2).close()
    finally:
        bus.stop(p)


def test_one_palette_for_the_pictures_and_the_page():
    app = (paths.REPO / "tools" / "viewer" / "app.js").read_text()
    # the page has no colours of its own for blocks, planes and grid classes
    for rgb in [*png.KIND_RGB.values(), png.NO_PLANE_RGB, *png.PLANE_RGB, *png.NAV_CLASS_RGB]:
        assert f"0x{rgb[0]:02x}{rgb[1]:02x}{rgb[2]:02x}" not in app.lower(), rgb
        assert f"[{rgb[0]}, {rgb[1]}, {rgb[2]}" not in app, rgb
    assert "case 'palette'" in app
    assert render.RED == png.KIND_RGB["vertical"] and render.BLUE == png.KIND_RGB["horizontal"]
    assert render.GREY == png.NO_PLANE_RGB and list(render.PLANE_PALETTE) == list(png.PLANE_RGB)


@pytest.mark.xfail(strict=True, reason="tools/tiltmap/nav_io.py (nav_grid.png) keeps its own CLASS_COLOURS "
                                       "(white free, red obstacle, blue negative: red and blue are the blocks' "
                                       "colours in the viewer); it should take png.NAV_CLASS_RGB")
def test_nav_grid_png_uses_the_palette():
    from tiltmap import nav_io
    assert np.array_equal(np.asarray(nav_io.CLASS_COLOURS), np.asarray(png.NAV_CLASS_RGB))
