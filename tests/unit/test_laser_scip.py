"""The one SCIP 2.0 codec (services/laser_driver/scip.py) and the scan timing estimator, against
the spec's and protocols.md's worked bytes; garbage never crashes the parsers."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tiltmap.laser_driver import scip
from tiltmap.laser_driver.timing import ScanTiming, Unwrapper, offset_from_round_trips


def test_checksums_of_status_lines_and_info_lines():
    # protocols.md A.3: 00 -> P, 99 -> b, 0E -> e; PP lines of the spec; a real VV capture
    assert scip.status_line(b"00") == b"00P\n"
    assert scip.status_line(b"99") == b"99b\n"
    assert scip.status_line(b"0E") == b"0Ee\n"
    for code, s in (("01", "Q"), ("04", "T"), ("0A", "a"), ("0I", "i"), ("10", "Q")):
        assert chr(scip.checksum(code.encode())) == s
    assert scip.info_line("DMAX", "5600") == b"DMAX:5600;_\n"
    assert scip.info_line("ARES", "1024") == b"ARES:1024;\\\n"
    assert scip.info_line("SCAN", "600") == b"SCAN:600;e\n"
    assert scip.info_line("PROT", "SCIP 2.0") == b"PROT:SCIP 2.0;N\n"
    assert scip.info_line("VEND", "Hokuyo Automatic Co.,Ltd.") == b"VEND:Hokuyo Automatic Co.,Ltd.;[\n"
    assert scip.info_line("MODL", "URG-04LX(Hokuyo Automatic Co.,Ltd.)").endswith(b";N\n")


def test_encodings_of_the_spec():
    assert scip.encode(1234, 2) == b"CB"
    assert scip.encode(5432, 3) == b"1Dh"
    assert scip.encode(16000000, 4) == b"m2@0"
    assert scip.decode(b"m2@0") == 16000000
    assert scip.decode_values(b"CB1D", 2) == [1234, 1 * 64 + 20]
    values = [0, 19, 20, 1000, 5600, 262143]
    assert scip.decode_values(scip.encode_values(values, 3), 3) == values
    with pytest.raises(ValueError):
        scip.encode(4096, 2)
    with pytest.raises(scip.ScipError):
        scip.decode(b"0\x7f")


def test_gd_reply_of_protocols_a9_decodes_across_the_line_break():
    block = (b"GD0380040501\n00P\n018dm\n"
             b"0?X0@=0@b00?0Al0BQ0C60C[0D@0De0EJ0Eo0FT0G90G^0HC0Hh0IM0J20JW0K<00\n"
             b"Ka0LF0Lk0MP0N5E\n")
    rep = scip.parse_reply(block)
    assert rep.echo == b"GD0380040501" and rep.status == b"00"
    scan = scip.decode_scan(rep, 3)
    assert scan.timestamp_raw == 4660
    assert len(scan.values) == 26
    assert scan.values[0] == 1000 and scan.values[3] == 15          # step 383: error code 15
    # and our encoder produces exactly those bytes
    assert scip.scan_frame(b"GD0380040501", b"00", 4660, scan.values, 3) == block + b"\n"


def test_md_frames_of_protocols_a9():
    frame = b"MD0384038701001;ab\n99b\n001TU\n07d07e07f07gb\n"
    rep = scip.parse_reply(frame)
    scan = scip.decode_scan(rep, 3)
    assert scan.timestamp_raw == 100 and scan.values == [500, 501, 502, 503] and scan.remaining == 1
    assert scip.echo_matches(rep.echo, b"MD0384038701002;ab\n")
    assert not scip.echo_matches(b"MD0384038801001;ab", b"MD0384038701002;ab\n")
    assert scip.scan_frame(b"MD0384038701001;ab", b"99", 100, [500, 501, 502, 503], 3) == frame + b"\n"
    tm = scip.reply(b"TM1", b"00", scip.with_sum(scip.encode(123456, 4)) + b"\n")
    assert tm == b"TM1\n00P\n0N90W\n\n"


def test_a_full_scan_is_31_lines_of_64_and_one_of_62():
    lines = scip.data_lines(scip.encode_values(range(682), 3))
    assert [len(x) for x in lines] == [66] * 31 + [64]


def test_corrupt_sum_is_detected():
    frame = bytearray(scip.scan_frame(b"MD0044072501000", b"99", 5, [1000] * 682, 3))
    frame[30] = ord("1") if frame[30] != ord("1") else ord("2")
    with pytest.raises(scip.ChecksumError):
        scip.parse_reply(bytes(frame[:-1]))


def test_command_parsing_and_its_status_codes():
    c = scip.parse_command(b"MD0044072501000;tag")
    assert (c.symbol, c.params, c.tag) == ("MD", b"0044072501000", b";tag")
    req = scip.parse_scan_request(c)
    assert (req.start, req.end, req.cluster, req.interval, req.nscans, req.nvalues) == (44, 725, 1, 0, 0, 682)
    assert scip.parse_command(b"SCIP2.0").symbol == "SCIP2.0"

    def status(text):
        try:
            scip.parse_scan_request(scip.parse_command(text))
        except scip.CommandError as e:
            return e.status
        return b"00"
    assert status(b"MDx044072501000") == b"01"
    assert status(b"MD00440x2501000") == b"02"
    assert status(b"MD004407250x000") == b"03"
    assert status(b"MD0044080001000") == b"04"
    assert status(b"MD0100005001000") == b"05"
    assert status(b"MD004407250100x") == b"07"
    assert status(b"MD00440725") == b"0C"
    assert status(b"MD0044072501000;" + b"x" * 17) == b"0G"
    assert status(b"MD0044072501000;a!") == b"0H"
    assert scip.parse_scan_request(scip.parse_command(b"GD0044072503")).nvalues == 228
    assert scip.scan_request("MD", 44, 725) == b"MD0044072501000\n"


def test_split_commands_accepts_lf_cr_and_crlf():
    buf = bytearray(b"VV\nPP\r\nII\rBM")
    assert scip.split_commands(buf) == [b"VV", b"PP", b"II"]
    assert buf == b"BM"


def test_reply_splitter_reassembles_chunks():
    data = scip.reply(b"VV", b"00", scip.info_line("PROT", "SCIP 2.0")) + scip.reply(b"BM", b"02")
    sp = scip.ReplySplitter()
    out = []
    for k in range(0, len(data), 3):
        out += sp.feed(data[k:k + 3])
    assert [scip.parse_reply(b, info=(i == 0)).status for i, b in enumerate(out)] == [b"00", b"02"]


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=600))
def test_garbage_never_crashes_the_parsers(data):
    sp = scip.ReplySplitter(max_bytes=2048)
    for block in sp.feed(data) + sp.feed(b"\n\n"):
        for info in (False, True):
            try:
                rep = scip.parse_reply(block, info=info)
                scip.decode_scan(rep, 3)
            except scip.ScipError:
                pass
    try:
        scip.parse_scan_request(scip.parse_command(data.split(b"\n")[0]))
    except (scip.CommandError, UnicodeDecodeError):
        pass


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(0, 4095), min_size=1, max_size=700), st.sampled_from([2, 3]))
def test_round_trip_of_any_scan(values, nchars):
    frame = scip.scan_frame(b"GD0044072501", b"00", 77, values, nchars)
    rep = scip.parse_reply(frame[:-1])
    assert scip.decode_scan(rep, nchars).values == values


# --------------------------------------------------------------------------- timing
def test_unwrap_24_bits():
    u = Unwrapper()
    assert [u(x) for x in (16777000, 16777215, 5, 100)] == [16777000, 16777215, 16777221, 16777316]


def test_offset_from_round_trips_is_sub_millisecond():
    rng = np.random.default_rng(3)
    theta = -1234567.3          # host - device: the device counter is ahead
    samples = []
    for k in range(40):
        h1 = 1000.0 + 7.3 * k
        hp = h1 + rng.uniform(0.05, 0.3)
        ts = int(hp - theta)
        samples.append((h1, hp + rng.uniform(0.05, 2.0), ts))
    est, half = offset_from_round_trips(samples)
    assert abs(est - theta) < 0.3 and half < 0.5


def test_scan_timing_tracks_drift_and_jitter_below_a_millisecond():
    """Synthetic stream: 50 ppm drift, 2 ms uniform jitter, a 24-bit wrap, 60 s."""
    rng = np.random.default_rng(5)
    drift, off, host0 = 50e-6, 16777216.0 - 20000.0, 1.7e12
    dev = lambda h: off + (h - host0) * (1 + drift)
    host = lambda d: host0 + (d - off) / (1 + drift)
    timing = ScanTiming()
    h, samples = host0 + 100, []
    for _ in range(40):
        hp = h + 0.1
        samples.append((h, hp + 0.05 + rng.uniform(0, 2), int(dev(hp)) % (1 << 24)))
        h = samples[-1][1] + 0.1
    timing.calibrate(samples)
    d0 = dev(h + 3)
    errs = []
    for k in range(600):
        d = d0 + k * 100.025
        est, unwrapped = timing.on_frame(host(d) + 71.0 + rng.uniform(0, 2), int(d) % (1 << 24))
        assert unwrapped == int(d)
        errs.append(est - host(d))
    assert np.percentile(np.abs(errs), 99) < 1.0
    assert abs(timing.drift_ppm - 50) < 10
