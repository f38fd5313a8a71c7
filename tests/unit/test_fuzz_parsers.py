"""Hostile input for the device protocol parsers: hypothesis drives the SCIP 2.0 codec
(services/laser_driver/scip.py) and the PTU-46 protocol (services/ptu_driver/protocol.py) with
arbitrary and mutated bytes.  Every parser either returns or raises its own documented error
(ScipError / CommandError / PtuProtocolError); a corrupted frame is never decoded into different
values silently.  Each property is bounded (max_examples) to a few seconds on 2 cores; the count
of inputs tried goes to the reliability report."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "reliability"))
import metrics  # noqa: E402

from tiltmap.laser_driver import scip  # noqa: E402
from tiltmap.ptu_driver import protocol  # noqa: E402

N = 150           # examples per property (~1-3 s each on a busy 2-core machine)
FAST = settings(max_examples=N, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

_tried: dict[str, int] = {}


def tried(entry: str) -> None:
    _tried[entry] = _tried.get(entry, 0) + 1


@pytest.fixture(scope="module", autouse=True)
def _report():
    yield
    for entry, n in sorted(_tried.items()):
        metrics.record(f"fuzz.{entry}.inputs", n, "count")


SCIP_ALPHABET = st.sampled_from(list(b"0123456789:;<=>?@ABCDEFGHIJKLMNOPQRSTUVWXYZ[\\]^_`abcdefghijklmno\n;MDGS"))
scip_like = st.lists(SCIP_ALPHABET, max_size=400).map(bytes)
any_bytes = st.binary(max_size=600)


# --- SCIP ------------------------------------------------------------------------------------
@FAST
@given(st.one_of(any_bytes, scip_like), st.booleans())
def test_scip_parse_reply_raises_only_scip_error(block, info):
    tried("scip.parse_reply")
    try:
        rep = scip.parse_reply(block, info=info)
    except scip.ScipError:
        return
    try:
        scip.decode_scan(rep, 3)
        scip.decode_scan(rep, 2)
    except scip.ScipError:
        pass


@FAST
@given(st.lists(st.one_of(any_bytes, scip_like), max_size=20), st.integers(16, 4096))
def test_scip_reply_splitter_is_bounded(chunks, max_bytes):
    tried("scip.ReplySplitter")
    sp = scip.ReplySplitter(max_bytes=max_bytes)
    for c in chunks:
        for block in sp.feed(c):
            assert block.endswith(b"\n") and b"\n\n" not in block
        assert len(sp.buf) <= max_bytes


@FAST
@given(st.one_of(any_bytes, scip_like, st.text(max_size=40).map(lambda s: s.encode("utf-8", "replace"))))
def test_scip_command_parsers_raise_only_command_error(text):
    tried("scip.parse_command")
    try:
        cmd = scip.parse_command(text)
    except scip.CommandError as e:
        assert len(e.status) == 2
        return
    if cmd.symbol in ("MD", "MS", "GD", "GS"):
        try:
            req = scip.parse_scan_request(cmd)
            assert 0 <= req.start <= req.end <= 768
            assert req.nvalues >= 1
        except scip.CommandError:
            pass


@FAST
@given(st.lists(st.one_of(any_bytes, st.just(b"\r"), st.just(b"\r\n")), max_size=10))
def test_scip_split_commands_consumes_only_complete(chunks):
    tried("scip.split_commands")
    buf = bytearray()
    for c in chunks:
        buf += c
        for cmd in scip.split_commands(buf):
            assert b"\n" not in cmd and b"\r" not in cmd


def _frame(values, ts=123456):
    echo = b"MD0044072501000"
    return echo, scip.scan_frame(echo, b"99", ts, values, 3)


@FAST
@given(st.lists(st.integers(0, 5600), min_size=1, max_size=682), st.data())
def test_scip_corrupted_frame_never_decodes_to_other_values(values, data):
    """One byte of a data/timestamp line replaced: the frame is refused, or it decodes to the very
    same values (a substitution the sum cannot see would be silent garbage)."""
    tried("scip.frame_corruption")
    echo, frame = _frame(values)
    body_start = len(echo) + 1
    k = data.draw(st.integers(body_start, len(frame) - 3))
    b = data.draw(st.integers(0, 255))
    bad = bytearray(frame)
    if bad[k] == b:
        return
    bad[k] = b
    sp = scip.ReplySplitter()
    blocks = sp.feed(bytes(bad))
    for block in blocks:
        try:
            rep = scip.parse_reply(block)
            scan = scip.decode_scan(rep, 3)
        except scip.ScipError:
            continue
        if len(scan.values) == len(values):      # the driver refuses other lengths itself
            assert scan.values == values and scan.timestamp_raw == 123456, \
                f"silent garbage: byte {k} {frame[k]:#x}->{b:#x} decoded to other values"


@FAST
@given(st.lists(st.integers(0, (1 << 18) - 1), max_size=700), st.integers(0, (1 << 24) - 1))
def test_scip_frame_round_trip(values, ts):
    tried("scip.round_trip")
    echo, frame = _frame(values, ts)
    blocks = scip.ReplySplitter().feed(frame)
    assert len(blocks) == 1
    scan = scip.decode_scan(scip.parse_reply(blocks[0]), 3)
    assert scan.values == values and scan.timestamp_raw == ts


# --- PTU ----------------------------------------------------------------------------------------
ptu_like = st.lists(st.sampled_from(list(b"PTSAOBUNXRDLHIE0123456789-+ *!\r\n")), max_size=60).map(bytes)


@FAST
@given(st.one_of(any_bytes, ptu_like))
def test_ptu_parse_command_raises_only_protocol_error(text):
    tried("ptu.parse_command")
    try:
        cmd = protocol.parse_command(text)
    except protocol.PtuProtocolError:
        return
    assert cmd.name.isupper()
    assert cmd.value is None or abs(cmd.value) <= 10_000_000


@FAST
@given(st.lists(st.one_of(any_bytes, ptu_like), max_size=10))
def test_ptu_split_commands(chunks):
    tried("ptu.split_commands")
    buf = bytearray()
    for c in chunks:
        buf += c
        for word in protocol.split_commands(buf):
            assert word and not any(ch in protocol.DELIMITERS for ch in word)


digits = st.integers(1, 500).map(lambda n: b"9" * n)
reply_like = st.one_of(any_bytes, ptu_like,
                       st.tuples(st.sampled_from([b"* ", b"! ", b"*", b"!T!T!P!P*", b"PP * "]),
                                 st.one_of(digits, ptu_like), st.sampled_from([b"\r\n", b"\n", b""]))
                       .map(b"".join))


@FAST
@given(reply_like)
def test_ptu_parse_reply_raises_only_protocol_error(line):
    """The driver reads `.value` / `.number` of replies it gets; only PtuProtocolError is caught by
    its loop, so anything else raised here (an OverflowError from a 309+-digit number once did,
    see test_ptu_huge_number_reply_is_protocol_error) would kill its thread: the test fails on it."""
    tried("ptu.parse_reply_line")
    try:
        rep = protocol.parse_reply_line(line)
    except protocol.PtuProtocolError:
        return
    for attr in ("value", "number"):
        try:
            getattr(rep, attr)
        except protocol.PtuProtocolError:
            pass


def test_ptu_huge_number_reply_is_protocol_error():
    """Regression of an issue-9 finding (PtuReply.value did int(float('9' * 400)): OverflowError,
    which killed PtuDriver.run's thread); fixed in 63b83f5."""
    rep = protocol.parse_reply_line(b"* " + b"9" * 400 + b"\r\n")
    with pytest.raises(protocol.PtuProtocolError):
        rep.value
