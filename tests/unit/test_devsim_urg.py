"""devsim's URG-04LX emulator on a real pty through pyserial: every SCIP command, byte for byte,
the status codes, the stamp (offset, drift, wrap), the scan timing, the ranges against the scene."""
import math
import time

import numpy as np
import pytest
import serial

from tiltmap.devsim.testing import LocalDevices
from tiltmap.devsim.urg import UrgFaults
from tiltmap.laser_driver import scip
from tiltmap.scene import beam_origin_and_direction, sigma_of_range


def exchange(port, cmd: bytes, wait_blocks: int = 1, timeout: float = 1.0) -> list[bytes]:
    port.write(cmd)
    sp = scip.ReplySplitter()
    out = []
    deadline = time.monotonic() + timeout
    while len(out) < wait_blocks and time.monotonic() < deadline:
        out += sp.feed(port.read(max(port.in_waiting, 1)))
    return out


@pytest.fixture
def dev(tmp_path):
    with LocalDevices(tmp_path) as d:
        d.port = serial.Serial(str(d.laser_link.path), 115200, timeout=0.05)
        yield d
        d.port.close()


def one(port, cmd: bytes) -> bytes:
    blocks = exchange(port, cmd)
    assert blocks, f"no reply to {cmd!r}"
    return blocks[0] + b"\n"


def test_info_commands_bytes(dev):
    assert one(dev.port, b"VV\n") == (
        b"VV\n00P\nVEND:Hokuyo Automatic Co.,Ltd.;[\nPROD:SOKUIKI Sensor URG-04LX;[\n"
        b"FIRM:3.4.03(17/Dec./2012);T\nPROT:SCIP 2.0;N\nSERI:H0000devsim;m\n\n")
    assert one(dev.port, b"PP\n") == (
        b"PP\n00P\nMODL:URG-04LX(Hokuyo Automatic Co.,Ltd.);N\nDMIN:20;4\nDMAX:5600;_\n"
        b"ARES:1024;\\\nAMIN:44;7\nAMAX:725;o\nAFRT:384;6\nSCAN:600;e\n\n")
    ii = scip.parse_reply(one(dev.port, b"II\n")[:-1], info=True)
    keys = [line.split(b":")[0] for line in ii.lines]
    assert keys == [b"MODL", b"LASR", b"SCSP", b"MESM", b"SBPS", b"TIME", b"STAT"]
    assert b"LASR:OFF" in ii.lines


def test_laser_power_and_reset_commands(dev):
    p = dev.port
    assert one(p, b"BM\n") == b"BM\n00P\n\n"
    assert one(p, b"BM\n") == b"BM\n02R\n\n"           # already on (real capture)
    assert one(p, b"QT\n") == b"QT\n00P\n\n"
    assert one(p, b"BM;x1\n") == b"BM;x1\n00P\n\n"      # the tag comes back in the echo
    assert one(p, b"RS\n") == b"RS\n00P\n\n"
    assert one(p, b"BM\n") == b"BM\n00P\n\n"            # RS switched the laser off
    assert one(p, b"SCIP2.0\n") == b"SCIP2.0\n0Ee\n\n"  # already in 2.0
    assert one(p, b"XX\n") == b"XX\n0Ee\n\n"
    assert one(p, b"BM0\n") == b"BM0\n0Ff\n\n"
    assert one(p, b"B\n") == b"B\n0Cc\n\n"
    assert one(p, b"VV;" + b"a" * 17 + b"\n").endswith(b"\n0Gg\n\n")
    assert one(p, b"VV;a*\n") == b"VV;a*\n0Hh\n\n"
    assert one(p, b"QT\r\n") == b"QT\n00P\n\n"          # CR LF terminator


def test_bit_rate_speed_and_sensitivity_commands(dev):
    p = dev.port
    assert one(p, b"SS115200\n") == b"SS115200\n00P\n\n"
    assert one(p, b"SS115200\n") == b"SS115200\n03S\n\n"
    assert one(p, b"SS123456\n") == b"SS123456\n02R\n\n"
    assert one(p, b"SS11520x\n") == b"SS11520x\n01Q\n\n"
    assert one(p, b"CR05\n") == b"CR05\n00P\n\n"
    assert one(p, b"CR05\n") == b"CR05\n03S\n\n"
    assert one(p, b"CR11\n") == b"CR11\n02R\n\n"
    assert one(p, b"CRx1\n") == b"CRx1\n01Q\n\n"
    ii = one(p, b"II\n")
    assert b"SCSP:Changed(570[rpm])" in ii
    assert one(p, b"CR99\n") == b"CR99\n00P\n\n"
    assert one(p, b"HS1\n") == b"HS1\n00P\n\n"
    assert one(p, b"HS1\n") == b"HS1\n02R\n\n"
    assert one(p, b"HS2\n") == b"HS2\n01Q\n\n"


def test_time_adjust_mode_and_the_stamp(tmp_path):
    with LocalDevices(tmp_path, offset_ms=16777216 - 300, drift_ppm=0) as d:
        p = serial.Serial(str(d.laser_link.path), 115200, timeout=0.05)
        assert one(p, b"TM1\n") == b"TM1\n04T\n\n"      # not in the mode
        assert one(p, b"TM2\n") == b"TM2\n03S\n\n"
        assert one(p, b"TM3\n") == b"TM3\n01Q\n\n"
        assert one(p, b"TM0\n") == b"TM0\n00P\n\n"
        assert one(p, b"TM0\n") == b"TM0\n02R\n\n"
        assert one(p, b"BM\n") == b"BM\n0Bb\n\n"        # refused in time-adjust mode
        stamps = []
        for _ in range(5):
            t = d.clock.now()
            rep = scip.parse_reply(one(p, b"TM1\n")[:-1])
            assert rep.status == b"00" and len(rep.lines[0]) == 4
            stamps.append((t, scip.decode(rep.lines[0])))
            time.sleep(0.1)
        assert one(p, b"TM2\n") == b"TM2\n00P\n\n"
        # the counter wraps at 2^24 ms: it started 300 ms before the wrap
        for t, s in stamps:
            expect = (16777216 - 300 + t * 1000.0) % (1 << 24)
            gap = abs(s - expect)
            assert min(gap, (1 << 24) - gap) <= 25           # (the read-back instant is late by the reply's trip)
        assert stamps[-1][1] < stamps[0][1]              # wrapped meanwhile
        p.close()


def test_gd_needs_the_laser_and_returns_the_last_scan(dev):
    p = dev.port
    assert one(p, b"GD0044072501\n") == b"GD0044072501\n10Q\n\n"
    one(p, b"BM\n")
    time.sleep(0.25)
    rep = scip.parse_reply(one(p, b"GD0044072501\n")[:-1])
    scan = scip.decode_scan(rep, 3)
    assert rep.status == b"00" and len(scan.values) == 682
    rep = scip.parse_reply(one(p, b"GS0044072510\n")[:-1])
    assert len(scip.decode_scan(rep, 2).values) == 69   # clusters of 10 steps
    assert one(p, b"GD0044080001\n") == b"GD0044080001\n04T\n\n"
    assert one(p, b"GD0100005001\n") == b"GD0100005001\n05U\n\n"


def truth_ranges(dev, steps, pan=0.0, tilt=0.0):
    o, d = beam_origin_and_direction(pan, tilt, steps, dev.scene.robot, dev.scene.h0)
    return dev.scene.raycast(o, d, 0.0, 5.6) * 1000.0


def test_md_streams_exact_ranges_of_the_scene_every_100_ms(dev):
    p = dev.port
    blocks = exchange(p, b"MD0044072501003\n", wait_blocks=4, timeout=2.0)
    assert blocks[0] == b"MD0044072501003\n00P\n"
    frames = [scip.parse_reply(b) for b in blocks[1:]]
    assert [f.echo for f in frames] == [b"MD0044072501002", b"MD0044072501001", b"MD0044072501000"]
    assert all(f.status == b"99" for f in frames)
    scans = [scip.decode_scan(f, 3) for f in frames]
    assert np.diff([s.timestamp_raw for s in scans]).tolist() in ([100, 100], [100, 101], [101, 100])
    steps = np.arange(44, 726)
    truth = truth_ranges(dev, steps)
    got = np.array(scans[0].values, dtype=float)
    hit = np.isfinite(truth)
    assert hit.sum() > 400
    assert np.all(np.abs(got[hit] - np.rint(truth[hit])) <= 1)   # noise 0: the scene to 1 mm
    assert np.all(got[~hit] < 20)                                 # nothing in range: error code
    # the finite MD switched the laser off again
    assert one(p, b"GD0044072501\n") == b"GD0044072501\n10Q\n\n"


def test_md_unlimited_stream_stops_on_qt_at_a_frame_boundary(dev):
    p = dev.port
    blocks = exchange(p, b"MD0044072501000\n", wait_blocks=3, timeout=2.0)
    assert all(scip.parse_reply(b).echo == b"MD0044072501000" for b in blocks[1:])
    p.write(b"QT\n")
    time.sleep(0.35)
    rest = scip.ReplySplitter().feed(p.read(100000))
    assert rest and rest[-1] == b"QT\n00P\n"
    for b in rest[:-1]:                                   # whole frames only, never a torn one
        assert scip.decode_scan(scip.parse_reply(b), 3).values
    time.sleep(0.3)
    assert p.read(10000) == b""


def test_ms_interval_and_errors(dev):
    p = dev.port
    blocks = exchange(p, b"MS0044072502102\n", wait_blocks=3, timeout=2.0)
    scans = [scip.decode_scan(scip.parse_reply(b), 2) for b in blocks[1:]]
    assert len(scans[0].values) == 341
    assert 195 <= scans[1].timestamp_raw - scans[0].timestamp_raw <= 205   # skip 1: every 200 ms
    assert one(p, b"MD0044080001000\n") == b"MD0044080001000\n04T\n\n"
    assert one(p, b"MD004407250x000\n") == b"MD004407250x000\n03S\n\n"
    assert one(p, b"MD00440725010x0\n") == b"MD00440725010x0\n07W\n\n"
    assert one(p, b"MD004407250100\n") == b"MD004407250100\n0Cc\n\n"


def test_scip11_start_up_and_switch(tmp_path):
    with LocalDevices(tmp_path, scip1=True) as d:
        p = serial.Serial(str(d.laser_link.path), 115200, timeout=0.05)
        assert one(p, b"QT\n") == b"QT\nE\n\n"
        v = one(p, b"V\n")
        assert v.startswith(b"V\n0\n") and b"FIRM:3.4.03" in v
        assert one(p, b"SCIP2.0\n") == b"SCIP2.0\n0\n\n"
        assert one(p, b"SCIP2.0\n") == b"SCIP2.0\n0Ee\n\n"
        assert one(p, b"QT\n") == b"QT\n00P\n\n"
        p.close()


def test_readings_are_taken_where_the_tilt_is_at_their_instant(tmp_path):
    """A tilt moving at 20 deg/s during a scan: step s is read at T + s/(1024 f), so the first
    and the last reading see different tilts; the ranges match rays cast at those tilts."""
    with LocalDevices(tmp_path, noise_scale=0.0) as d:
        p = serial.Serial(str(d.laser_link.path), 115200, timeout=0.05)
        ptu = serial.Serial(str(d.ptu_link.path), 9600, timeout=0.05)
        ptu.write(b"ED FT TS1555 TB100 TP-2000 ")      # 1555 steps/s = 20 deg/s
        time.sleep(0.2)
        ptu.read(1000)
        blocks = exchange(p, b"MD0044072501005\n", wait_blocks=6, timeout=2.0)
        truths = d.truth[-5:]
        scans = [scip.decode_scan(scip.parse_reply(b), 3) for b in blocks[1:]]
        assert len(scans) == 5
        k = 3
        tr = next(t for t in truths if t["stamp"] == scans[k].timestamp_raw)
        pan, tilt = tr["pan"], tr["tilt"]
        assert abs(math.degrees(tilt[-1] - tilt[0])) > 1.0       # the tilt moved during the scan
        steps = np.arange(44, 726)
        times = tr["t_start"] + steps * d.urg.period_s / 1024
        _, tilt_again = d.ptu.pan_tilt_at(times)
        assert np.allclose(tilt_again, tilt)
        truth = truth_ranges(d, steps, pan, tilt)
        got = np.array(scans[k].values, dtype=float)
        hit = np.isfinite(truth)
        assert np.all(np.abs(got[hit] - np.rint(truth[hit])) <= 1)
        frozen = truth_ranges(d, steps, pan[0], tilt[0])        # one tilt for the whole scan
        both = hit & np.isfinite(frozen)
        assert np.max(np.abs(frozen[both] - truth[both])) > 20    # ... would be wrong by cm
        p.close()
        ptu.close()


def test_noise_is_sigma_of_the_range(tmp_path):
    with LocalDevices(tmp_path, noise_scale=1.0) as d:
        p = serial.Serial(str(d.laser_link.path), 115200, timeout=0.05)
        blocks = exchange(p, b"MD0044072501020\n", wait_blocks=21, timeout=4.0)
        scans = np.array([scip.decode_scan(scip.parse_reply(b), 3).values for b in blocks[1:]], float)
        truth = truth_ranges(d, np.arange(44, 726))
        ok = np.isfinite(truth) & np.all(scans >= 20, axis=0)
        z = (scans[:, ok] - truth[ok]) / (sigma_of_range(truth[ok] / 1000) * 1000)
        assert abs(z.mean()) < 0.05 and 0.93 < z.std() < 1.07
        p.close()


def test_corrupt_frames_fail_their_sums(tmp_path):
    with LocalDevices(tmp_path, faults=UrgFaults(corrupt_rate=0.5)) as d:
        p = serial.Serial(str(d.laser_link.path), 115200, timeout=0.05)
        blocks = exchange(p, b"MD0044072501020\n", wait_blocks=21, timeout=4.0)
        bad = 0
        for b, tr in zip(blocks[1:], d.truth[-20:]):
            try:
                scip.parse_reply(b)
                assert tr["fault"] == 0
            except scip.ChecksumError:
                bad += 1
                assert tr["fault"] == 1
        assert 4 <= bad <= 16
        p.close()
