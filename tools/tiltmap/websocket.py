"""A minimal WebSocket (RFC 6455) for the viewer, standard library only: the server side of the
opening handshake, unmasked server frames, masked client frames (text, binary, ping/pong, close,
continuations), and a tiny client for tests and the DevTools protocol."""
from __future__ import annotations

import base64
import hashlib
import os
import socket
import struct
import threading

GUID = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11"
OP_CONT, OP_TEXT, OP_BINARY, OP_CLOSE, OP_PING, OP_PONG = 0x0, 0x1, 0x2, 0x8, 0x9, 0xA
MAX_MESSAGE = 64 << 20          # a client message larger than this closes the connection


class ProtocolError(Exception):
    pass


class ConnectionClosed(Exception):
    pass


def accept_key(key: str) -> str:
    """Sec-WebSocket-Accept for a Sec-WebSocket-Key (RFC 6455 §4.2.2)."""
    return base64.b64encode(hashlib.sha1((key.strip() + GUID).encode()).digest()).decode()


def handshake_response(headers) -> bytes:
    """The 101 answer to an upgrade request (headers: a mapping, case-insensitive get)."""
    key = headers.get("Sec-WebSocket-Key")
    if not key or headers.get("Upgrade", "").lower() != "websocket" or \
            headers.get("Sec-WebSocket-Version", "13") != "13":
        raise ProtocolError("not a WebSocket version 13 upgrade request")
    return ("HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Accept: {accept_key(key)}\r\n\r\n").encode()


def encode_frame(opcode: int, payload: bytes, mask: bool = False, fin: bool = True) -> bytes:
    n = len(payload)
    head = bytearray([(0x80 if fin else 0) | opcode])
    mbit = 0x80 if mask else 0
    if n < 126:
        head.append(mbit | n)
    elif n < 1 << 16:
        head.append(mbit | 126)
        head += struct.pack(">H", n)
    else:
        head.append(mbit | 127)
        head += struct.pack(">Q", n)
    if mask:
        key = os.urandom(4)
        head += key
        payload = _xor(payload, key)
    return bytes(head) + payload


def _xor(data: bytes, key: bytes) -> bytes:
    n = len(data)
    if n == 0:
        return b""
    k = (key * (n // 4 + 1))[:n]
    return (int.from_bytes(data, "little") ^ int.from_bytes(k, "little")).to_bytes(n, "little")


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise ConnectionClosed("peer closed the connection")
        buf += chunk
    return bytes(buf)


def read_frame(sock: socket.socket, require_mask: bool) -> tuple[bool, int, bytes]:
    """One frame: (fin, opcode, unmasked payload)."""
    b0, b1 = _recv_exact(sock, 2)
    if b0 & 0x70:
        raise ProtocolError("reserved bits set (no extension was negotiated)")
    fin, opcode, masked, n = bool(b0 & 0x80), b0 & 0x0F, bool(b1 & 0x80), b1 & 0x7F
    if require_mask and not masked:
        raise ProtocolError("client frames must be masked")
    if n == 126:
        (n,) = struct.unpack(">H", _recv_exact(sock, 2))
    elif n == 127:
        (n,) = struct.unpack(">Q", _recv_exact(sock, 8))
    if opcode >= 0x8 and (n > 125 or not fin):
        raise ProtocolError("control frames are short and unfragmented")
    if n > MAX_MESSAGE:
        raise ProtocolError(f"frame of {n} bytes is too large")
    key = _recv_exact(sock, 4) if masked else None
    payload = _recv_exact(sock, n)
    return fin, opcode, (_xor(payload, key) if key else payload)


class Connection:
    """One open WebSocket over a connected socket; send_* may be called from one thread while
    another reads with recv_message."""

    def __init__(self, sock: socket.socket, is_server: bool):
        self.sock = sock
        self.is_server = is_server
        self.closed = False
        self._send_lock = threading.Lock()   # a pong from the reader must not split a data frame

    def send(self, opcode: int, payload: bytes) -> None:
        if self.closed:
            raise ConnectionClosed("connection closed")
        frame = encode_frame(opcode, payload, mask=not self.is_server)
        try:
            with self._send_lock:
                self.sock.sendall(frame)
        except OSError as e:
            self.closed = True
            raise ConnectionClosed(str(e)) from e

    def send_text(self, text: str) -> None:
        self.send(OP_TEXT, text.encode())

    def send_binary(self, data: bytes) -> None:
        self.send(OP_BINARY, data)

    def ping(self, data: bytes = b"") -> None:
        self.send(OP_PING, data)

    def close(self, code: int = 1000, reason: str = "") -> None:
        if not self.closed:
            try:
                frame = encode_frame(OP_CLOSE, struct.pack(">H", code) + reason.encode()[:120],
                                     mask=not self.is_server)
                if self._send_lock.acquire(timeout=1.0):
                    try:
                        self.sock.sendall(frame)
                    finally:
                        self._send_lock.release()
            except OSError:
                pass
            self.closed = True
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()

    def recv_message(self) -> tuple[int, bytes]:
        """The next data message (OP_TEXT or OP_BINARY, payload); answers pings on the way;
        raises ConnectionClosed on a close frame or a dropped connection."""
        parts, first = [], None
        while True:
            fin, op, payload = read_frame(self.sock, require_mask=self.is_server)
            if op == OP_PING:
                self.send(OP_PONG, payload)
                continue
            if op == OP_PONG:
                continue
            if op == OP_CLOSE:
                code = struct.unpack(">H", payload[:2])[0] if len(payload) >= 2 else 1005
                if not self.closed:
                    try:
                        with self._send_lock:
                            self.sock.sendall(encode_frame(OP_CLOSE, payload[:2], mask=not self.is_server))
                    except OSError:
                        pass
                self.closed = True
                raise ConnectionClosed(f"closed by peer ({code})")
            if op in (OP_TEXT, OP_BINARY):
                if first is not None:
                    raise ProtocolError("a new message inside a fragmented one")
                first = op
            elif op == OP_CONT:
                if first is None:
                    raise ProtocolError("continuation without a message")
            else:
                raise ProtocolError(f"unknown opcode {op}")
            parts.append(payload)
            if sum(map(len, parts)) > MAX_MESSAGE:
                raise ProtocolError("message too large")
            if fin:
                return first, b"".join(parts)


def connect(host: str, port: int, path: str = "/", timeout: float = 10.0) -> Connection:
    """A client connection (tests, and the DevTools protocol of headless Chromium)."""
    sock = socket.create_connection((host, port), timeout=timeout)
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall((f"GET {path} HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
                  f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
    head = b""
    while b"\r\n\r\n" not in head:
        chunk = sock.recv(1)
        if not chunk:
            raise ConnectionClosed("no handshake answer")
        head += chunk
    status, *lines = head.decode("latin-1").split("\r\n")
    if " 101 " not in status + " ":
        raise ProtocolError(f"handshake refused: {status}")
    headers = {k.strip().lower(): v.strip() for k, _, v in (l.partition(":") for l in lines if l)}
    if headers.get("sec-websocket-accept") != accept_key(key):
        raise ProtocolError("bad Sec-WebSocket-Accept")
    return Connection(sock, is_server=False)
