"""The PTU ASCII protocol module and the stepper profile (docs/design.md §4 and the shared mid-move model)
that devsim's emulator and the PTU driver both use."""
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tiltmap import paths
from tiltmap.devsim.testing import tilt_formula
from tiltmap.ptu_driver import protocol
from tiltmap.ptu_driver.profile import AxisMove, retarget, stopping_point


def test_the_design_vectors_to_1e6():
    cases = json.loads((paths.VECTORS / "tilt_profile.json").read_text())["cases"]
    assert len(cases) >= 30
    for c in cases:
        m = AxisMove(0.0, c["init"], c["end"], c["v"], c["vb"], c["a"])
        assert m.position(c["tau"]) == pytest.approx(c["tilt"], abs=1e-6), c
        # the tests' own independent transcription of docs/design.md §4 agrees too
        assert float(tilt_formula(c["tau"], c["init"], c["end"], c["v"], c["vb"], c["a"])) == \
            pytest.approx(c["tilt"], abs=1e-6), c


def test_trapezoid_triangle_and_constant_speed_shapes():
    tri = AxisMove(0, 0, 800, 2000, 500, 4000)            # 2 da = 937.5 > 800: a triangle
    tri_peak = math.sqrt(4000 * 800 + 500 ** 2)
    assert max(abs(tri.velocity(t)) for t in np.linspace(0, tri.duration, 2001)) == \
        pytest.approx(tri_peak, rel=1e-3)
    long = AxisMove(0, 0, 20000, 2000, 500, 4000)
    assert long.velocity(long.duration / 2) == pytest.approx(2000)
    assert long.duration == pytest.approx(2 * (2000 - 500) / 4000 + (20000 - 2 * 468.75) / 2000)
    slow = AxisMove(0, 100, -300, 400, 1000, 4000)
    assert slow.velocity(0.1) == -400 and slow.duration == pytest.approx(1.0)
    assert slow.position(5) == -300 and slow.position(-1) == 100


def _continuity(old: AxisMove, t0: float, new: AxisMove):
    p_old, v_old = old.state(t0)
    p_new, v_new = new.state(t0 + 1e-9)
    assert p_new == pytest.approx(p_old, abs=1e-4)
    return v_old, v_new


def test_retarget_forward_keeps_position_and_speed():
    m = AxisMove(0, 0, 10000, 2000, 500, 4000)
    t0 = 1.0                                             # cruising at 2000
    n = retarget(m, t0, 15000, 2000, 500, 4000)
    v_old, v_new = _continuity(m, t0, n)
    assert v_new == pytest.approx(v_old, rel=1e-6)
    assert n.position(n.end_time) == 15000
    # a new, lower speed while cruising: decelerate at a down to it
    s = retarget(m, t0, 10000, 1000, 500, 4000)
    assert s.velocity(t0 + 0.1) == pytest.approx(2000 - 400)
    assert s.velocity(t0 + 0.5) == pytest.approx(1000)


def test_retarget_backwards_decelerates_then_starts_from_rest():
    m = AxisMove(0, 0, 10000, 2000, 500, 4000)
    t0 = 1.0
    n = retarget(m, t0, 0, 2000, 500, 4000)
    assert n.u0 == pytest.approx(-2000)
    _continuity(m, t0, n)
    # first it keeps going away, slowing to vb, for (2000 - 500) / 4000 s
    t_turn = t0 + 1500 / 4000
    assert n.velocity(t_turn - 1e-6) == pytest.approx(500, abs=0.1)
    assert n.velocity(t_turn + 1e-6) == pytest.approx(-500, abs=0.1)
    overshoot = (2000 ** 2 - 500 ** 2) / (2 * 4000)
    assert n.position(t_turn) == pytest.approx(m.position(t0) + overshoot)
    assert n.position(n.end_time + 1) == 0


def test_cannot_slow_down_in_time_stops_at_the_target():
    m = AxisMove(0, 0, 10000, 2000, 500, 4000)
    t0 = 1.0
    p0 = m.position(t0)
    n = retarget(m, t0, p0 + 100, 2000, 500, 4000)       # 100 steps ahead at 2000 steps/s
    assert len(n.segments) == 1 and n.segments[0].acc == pytest.approx(-4000)
    u_end = math.sqrt(2000 ** 2 - 2 * 4000 * 100)
    assert n.duration == pytest.approx((2000 - u_end) / 4000)
    assert n.position(n.end_time) == pytest.approx(p0 + 100)


def test_halt_is_a_retarget_to_the_stopping_point():
    m = AxisMove(0, 0, 10000, 2000, 500, 4000)
    stop = stopping_point(m, 1.0)
    n = retarget(m, 1.0, stop, 2000, 500, 4000)
    assert n.segments[0].acc == pytest.approx(-4000)
    assert n.duration == pytest.approx(1500 / 4000)


@settings(max_examples=300, deadline=None)
@given(st.floats(-5000, 5000), st.floats(-5000, 5000), st.floats(50, 5000), st.floats(0, 2000),
       st.floats(100, 20000), st.floats(0.0, 3.0), st.floats(-5000, 5000))
def test_any_retarget_is_continuous_and_ends_at_its_target(p0, target, v, vb, a, t0, target2):
    m = AxisMove(0, p0, target, v, vb, a)
    n = retarget(m, t0, target2, v, vb, a)
    assert n.position(t0) == pytest.approx(m.position(t0), abs=1e-6)
    assert n.position(n.end_time + 1e-6) == pytest.approx(target2, abs=1e-6)
    ts = np.linspace(t0, n.end_time, 50)
    speeds = [abs(n.velocity(t)) for t in ts]
    assert max(speeds) <= max(v, abs(m.velocity(t0)), vb) + 1e-6


def test_commands_and_replies():
    assert protocol.command("PP", 557) == b"PP557 "
    assert protocol.command("A") == b"A "
    c = protocol.parse_command(b"tp-222")
    assert (c.name, c.value, c.axis) == ("TP", -222, "T")
    assert protocol.parse_command(b"PMH").letter == "H"
    assert protocol.parse_command(b"R").axis is None
    with pytest.raises(protocol.PtuProtocolError):
        protocol.parse_command(b"ZZ12")
    r = protocol.parse_reply_line(b"PP * Current Pan position is -557\r\n")
    assert r.ok and r.value == -557
    assert protocol.parse_reply_line(b"* 46.2857\r\n").number == pytest.approx(46.2857)
    r = protocol.parse_reply_line(b"PP3899 ! Maximum allowable Pan position is 3090\r\n")
    assert not r.ok and r.text.startswith("Maximum")
    assert protocol.parse_reply_line(b"!T!T!P!P*\r\n").ok
    buf = bytearray(b" pp557 a\rtp\n  x")
    assert protocol.split_commands(buf) == [b"pp557", b"a", b"tp"] and buf == b"x"


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=200))
def test_garbage_never_crashes_the_ptu_parsers(data):
    for line in data.split(b"\n"):
        try:
            r = protocol.parse_reply_line(line + b"\n")
            try:
                r.value
            except protocol.PtuProtocolError:
                pass
        except protocol.PtuProtocolError:
            pass
    for word in protocol.split_commands(bytearray(data + b" ")):
        try:
            protocol.parse_command(word)
        except protocol.PtuProtocolError:
            pass
