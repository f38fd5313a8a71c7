"""The one SCIP 2.0 codec (Hokuyo's specification C-42-03320B), used by the
laser driver and by devsim's URG-04LX emulator alike.

Pure functions on bytes: character encodings, sums, 64-byte data blocks, whole replies, command
parsing and a stream splitter.  No I/O here, so tests and the fuzzer drive it directly.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

LF = b"\n"
BLOCK = 64                      # data characters per line before its sum [spec p.9]
TAG_MAX = 16                    # ';string' length limit (error 0G beyond)
_TAG_OK = re.compile(rb"^[A-Za-z0-9 ._+@]*$")

STATUS_OK = b"00"
STATUS_DATA = b"99"             # an MD/MS data frame


class ScipError(ValueError):
    """Malformed bytes from the other side: bad sum, bad framing, bad encoding."""


class ChecksumError(ScipError):
    pass


class CommandError(ValueError):
    """A command the sensor refuses; `status` is the 2-character code it answers with."""

    def __init__(self, status: bytes, why: str):
        super().__init__(why)
        self.status = status


# --- sums and encodings (A.3, A.4) -----------------------------------------------------------
def checksum(data: bytes) -> int:
    """(sum of bytes) & 0x3F + 0x30 [spec p.9]."""
    return (sum(data) & 0x3F) + 0x30


def with_sum(data: bytes) -> bytes:
    return data + bytes([checksum(data)])


def encode(value: int, nchars: int) -> bytes:
    """6 bits a character, '0'-offset, most significant first."""
    if value < 0 or value >= 1 << (6 * nchars):
        raise ValueError(f"{value} does not fit {nchars} SCIP characters")
    return bytes(((value >> (6 * (nchars - 1 - k))) & 0x3F) + 0x30 for k in range(nchars))


def decode(chars: bytes) -> int:
    value = 0
    for c in chars:
        if not 0x30 <= c <= 0x6F:
            raise ScipError(f"byte {c:#04x} is not a SCIP character")
        value = (value << 6) | (c - 0x30)
    return value


def encode_values(values, nchars: int) -> bytes:
    v = np.asarray(values, dtype=np.int64)
    if v.size and (v.min() < 0 or v.max() >= 1 << (6 * nchars)):
        raise ValueError(f"a value does not fit {nchars} SCIP characters")
    shifts = 6 * np.arange(nchars - 1, -1, -1)
    chars = ((v[:, None] >> shifts[None, :]) & 0x3F) + 0x30
    return chars.astype(np.uint8).tobytes()


def decode_values(payload: bytes, nchars: int) -> list[int]:
    if len(payload) % nchars:
        raise ScipError(f"{len(payload)} data characters are not a multiple of {nchars}")
    a = np.frombuffer(payload, dtype=np.uint8)
    if a.size and (a.min() < 0x30 or a.max() > 0x6F):
        raise ScipError("a byte outside '0'..'o' in the data")
    a = (a.astype(np.int64) - 0x30).reshape(-1, nchars)
    shifts = 6 * np.arange(nchars - 1, -1, -1)
    return (a << shifts[None, :]).sum(axis=1).tolist()


# --- building replies (sensor side) ---------------------------------------------------------
def data_lines(payload: bytes) -> list[bytes]:
    """Cut measurement data into <= 64-character blocks, each followed by its sum and LF."""
    return [with_sum(payload[k:k + BLOCK]) + LF for k in range(0, len(payload), BLOCK)]


def status_line(status: bytes) -> bytes:
    return with_sum(status) + LF


def info_line(name: str, value: str) -> bytes:
    """VV/PP/II line `NAME:value;<sum>`; the sum excludes the ';' (A.3)."""
    body = f"{name}:{value}".encode("ascii")
    return body + b";" + bytes([checksum(body)]) + LF


def reply(echo: bytes, status: bytes, body: bytes = b"") -> bytes:
    """echo LF, status+sum LF, [lines already framed], LF."""
    return echo + LF + status_line(status) + body + LF


def scan_frame(echo: bytes, status: bytes, timestamp_ms: int, values, nchars: int) -> bytes:
    ts = with_sum(encode(timestamp_ms & 0xFFFFFF, 4)) + LF
    return echo + LF + status_line(status) + ts + b"".join(data_lines(encode_values(values, nchars))) + LF


# --- parsing commands (sensor side) ---------------------------------------------------------
@dataclass
class Command:
    text: bytes                  # the command without its terminator: the echo
    symbol: str                  # "MD", "VV", ..., or "SCIP2.0"
    params: bytes                # the characters after the symbol, before ';'
    tag: bytes = b""             # the ';string' including ';', or b""


def parse_command(text: bytes) -> Command:
    """Split one command (terminator already removed).  Raises CommandError with the
    protocol-level status (0C, 0E, 0G, 0H; A.7) when it cannot even be split."""
    body, sep, tag = text.partition(b";")
    if sep:
        if len(tag) > TAG_MAX:
            raise CommandError(b"0G", "string longer than 16 characters")
        if not _TAG_OK.match(tag):
            raise CommandError(b"0H", "string with invalid characters")
    if body == b"SCIP2.0":
        return Command(text, "SCIP2.0", b"", sep + tag)
    if len(body) < 2:
        raise CommandError(b"0C", "insufficient parameters")
    try:
        symbol = body[:2].decode("ascii")
    except UnicodeDecodeError:
        raise CommandError(b"0E", "undefined command") from None
    return Command(text, symbol, body[2:], sep + tag)


def split_commands(buffer: bytearray) -> list[bytes]:
    """Take every complete command (LF, CR or CR LF terminated) out of buffer."""
    out = []
    while True:
        m = re.search(rb"\r\n|\r|\n", buffer)
        if not m:
            return out
        if m.group() == b"\r" and m.end() == len(buffer):
            # a CR at the end may be the first half of CR LF: only the next byte tells
            # (a lone CR is still accepted once anything follows it).
            return out
        out.append(bytes(buffer[:m.start()]))
        del buffer[:m.end()]


@dataclass
class ScanRequest:
    """MD/MS/GD/GS fields (A.5)."""
    kind: str                    # "MD", "MS", "GD", "GS"
    start: int
    end: int
    cluster: int
    interval: int = 0
    nscans: int = 0

    @property
    def nchars(self) -> int:
        return 3 if self.kind[1] == "D" else 2

    @property
    def nvalues(self) -> int:
        c = max(self.cluster, 1)
        return -(-(self.end - self.start + 1) // c)


def parse_scan_request(cmd: Command, max_step: int = 768) -> ScanRequest:
    """Validate MD/MS (13 digits) or GD/GS (10 digits); CommandError with the per-command status."""
    p = cmd.params
    streaming = cmd.symbol[0] == "M"
    need = 13 if streaming else 10
    if len(p) < need:
        raise CommandError(b"0C", "insufficient parameters")
    if len(p) > need:
        raise CommandError(b"0F", "too many parameters")

    def field_(a, b, status):
        s = p[a:b]
        if not s.isdigit():
            raise CommandError(status, "parameter not numeric")
        return int(s)

    start = field_(0, 4, b"01")
    end = field_(4, 8, b"02")
    cluster = field_(8, 10, b"03")
    if end > max_step or start > max_step:
        raise CommandError(b"04", "end step out of range")
    if end < start:
        raise CommandError(b"05", "end step before start step")
    interval = nscans = 0
    if streaming:
        interval = field_(10, 11, b"06")
        nscans = field_(11, 13, b"07")
    return ScanRequest(cmd.symbol, start, end, cluster, interval, nscans)


def scan_request(kind: str, start: int, end: int, cluster: int = 1, interval: int = 0,
                 nscans: int = 0, tag: str = "") -> bytes:
    """The host's MD/MS/GD/GS command bytes, LF-terminated."""
    text = f"{kind}{start:04d}{end:04d}{cluster:02d}"
    if kind[0] == "M":
        text += f"{interval:01d}{nscans:02d}"
    if tag:
        text += ";" + tag
    return text.encode("ascii") + LF


# --- parsing replies (host side) ------------------------------------------------------------
@dataclass
class Reply:
    echo: bytes
    status: bytes
    lines: list[bytes] = field(default_factory=list)   # data/info lines, sums verified and removed
    raw: bytes = b""

    @property
    def ok(self) -> bool:
        return self.status in (STATUS_OK, STATUS_DATA)


def verify_line(line: bytes) -> bytes:
    """A data line's payload after checking its last byte against the sum of the others."""
    if len(line) < 2:
        raise ScipError(f"data line too short: {line!r}")
    payload, s = line[:-1], line[-1]
    if checksum(payload) != s:
        raise ChecksumError(f"bad sum {chr(s)!r} (want {chr(checksum(payload))!r}) in {line[:20]!r}")
    return payload


def verify_info_line(line: bytes) -> bytes:
    """`NAME:value;<sum>` -> b'NAME:value' (sum over the text before ';', A.3); tolerates the
    variant whose sum includes the ';' as urg_c does."""
    if len(line) < 3 or line[-2:-1] != b";":
        raise ScipError(f"info line without ';<sum>': {line!r}")
    body, s = line[:-2], line[-1]
    if checksum(body) != s and checksum(body + b";") != s:
        raise ChecksumError(f"bad sum in info line {line!r}")
    return body


def parse_reply(block: bytes, info: bool = False) -> Reply:
    """One reply as split by ReplySplitter (without the final empty line).  The status line is a
    SCIP 2.0 status (2 characters + sum) or a SCIP 1.1 one (1 character, no sum)."""
    lines = block.split(LF)
    if lines and lines[-1] == b"":
        lines.pop()
    if len(lines) < 2:
        raise ScipError(f"reply without a status line: {block[:40]!r}")
    echo, st = lines[0], lines[1]
    if len(st) == 1:
        status = st                                     # SCIP 1.1, no sum
    elif len(st) == 3:
        if checksum(st[:2]) != st[2]:
            raise ChecksumError(f"bad status sum in {st!r}")
        status = st[:2]
    else:
        raise ScipError(f"bad status line {st!r}")
    verify = verify_info_line if info else verify_line
    return Reply(echo, status, [verify(x) for x in lines[2:]], block)


@dataclass
class Scan:
    timestamp_raw: int           # 24-bit ms
    values: list[int]
    remaining: int | None        # MD/MS: scans still to come (the echo's NN field)


def decode_scan(rep: Reply, nchars: int) -> Scan:
    """GD/GS/MD/MS data reply -> timestamp and values; the blocks are joined before decoding
    (a value may straddle a line break, A.9 ex. 2)."""
    if not rep.lines:
        raise ScipError("scan reply without a timestamp line")
    ts = rep.lines[0]
    if len(ts) != 4:
        raise ScipError(f"timestamp of {len(ts)} characters")
    remaining = None
    if rep.echo[:1] == b"M" and len(rep.echo) >= 15 and rep.echo[13:15].isdigit():
        remaining = int(rep.echo[13:15])
    return Scan(decode(ts), decode_values(b"".join(rep.lines[1:]), nchars), remaining)


class ReplySplitter:
    """Bytes in, complete replies out: a reply ends with an empty line (LF LF).  Bounded: a
    buffer that grows past max_bytes without a terminator is dropped and counted."""

    def __init__(self, max_bytes: int = 16384):
        self.buf = bytearray()
        self.max_bytes = max_bytes
        self.overflows = 0

    def feed(self, data: bytes) -> list[bytes]:
        self.buf += data
        out = []
        while True:
            k = self.buf.find(b"\n\n")
            if k < 0:
                break
            out.append(bytes(self.buf[:k + 1]))
            del self.buf[:k + 2]
        if len(self.buf) > self.max_bytes:
            self.overflows += 1
            self.buf.clear()
        return out

    def clear(self) -> None:
        self.buf.clear()


def echo_matches(echo: bytes, sent: bytes) -> bool:
    """The echo of an MD/MS frame carries the remaining count instead of NN (A.5)."""
    sent = sent.rstrip(b"\r\n")
    if echo == sent:
        return True
    if sent[:1] == b"M" and len(sent) >= 15 and len(echo) == len(sent):
        return echo[:13] == sent[:13] and echo[15:] == sent[15:]
    return False
