"""devsim's PTU-46 emulator on a real pty through pyserial: the ASCII command set byte for byte,
limits, await, slaved execution, halt, reset, and the motion (devsim's own stepper physics)
against the DESIGN §4 formulas.  tests/unit/test_ptu_physics.py judges the driver's model by it."""
import time

import numpy as np
import pytest
import serial

from tiltmap.devsim.testing import LocalDevices, tilt_formula

RES_DEG = 46.2857 / 3600


def talk(port, data: bytes, settle: float = 0.08) -> bytes:
    port.write(data)
    time.sleep(settle)
    out = b""
    while True:
        chunk = port.read(4096)
        if not chunk:
            return out
        out += chunk


def read_line(port, timeout: float) -> bytes:
    deadline = time.monotonic() + timeout
    out = b""
    while not out.endswith(b"\n") and time.monotonic() < deadline:
        out += port.read(1)
    return out


@pytest.fixture
def unit(tmp_path):
    with LocalDevices(tmp_path) as d:
        d.port = serial.Serial(str(d.ptu_link.path), 9600, timeout=0.05)
        yield d
        d.port.close()


def test_power_up_is_echo_on_and_verbose_like_the_mrpt_transcript(unit):
    p = unit.port
    assert talk(p, b"FV ") == b"FV *\r\n"
    assert talk(p, b"PR ") == b"PR * 46.2857 seconds arc per Pan position\r\n"
    assert talk(p, b"TR ") == b"TR * 46.2857 seconds arc per Tilt position\r\n"
    assert talk(p, b"PP ") == b"PP * Current Pan position is 0\r\n"
    assert talk(p, b"PP557 ") == b"PP557 *\r\n"
    assert talk(p, b"PP3899999 ") == b"PP3899999 ! Maximum allowable Pan position is 12366\r\n"
    assert talk(p, b"TP-4000 ") == b"TP-4000 ! Minimum allowable Tilt position is -3655\r\n"
    assert talk(p, b"TX ") == b"TX * Maximum Tilt position is 2411\r\n"
    assert talk(p, b"TN ") == b"TN * Minimum Tilt position is -3655\r\n"
    assert talk(p, b"PN ") == b"PN * Minimum Pan position is -12366\r\n"
    assert talk(p, b"PS ") == b"PS * Target Pan speed is 2000 positions/sec\r\n"
    assert talk(p, b"TB ") == b"TB * Current Tilt base speed is 1000 positions/sec\r\n"
    assert talk(p, b"TA ") == b"TA * Tilt acceleration is 8000 positions/sec^2\r\n"
    assert talk(p, b"TU ") == b"TU * Maximum Tilt speed is 12000 positions/sec\r\n"
    assert talk(p, b"TL ") == b"TL * Minimum Tilt speed is 31 positions/sec\r\n"
    assert talk(p, b"L ") == b"L * Limit bounds are ENABLED (soft limits enabled)\r\n"
    assert talk(p, b"E ") == b"E * Echoing enabled\r\n"
    assert talk(p, b"F ") == b"F * ASCII verbose mode\r\n"
    assert talk(p, b"V ").startswith(b"V * Pan-Tilt Controller v2.14.0")
    assert talk(p, b"XYZ ") == b"XYZ ! Illegal command\r\n"
    assert talk(p, b"pp\r") == b"pp\r\n* Current Pan position is 557\r\n"   # CR echoed as CR LF


def test_terse_without_echo_like_flir_ptu(unit):
    p = unit.port
    assert talk(p, b"ED ") == b"ED *\r\n"
    assert talk(p, b"FT ") == b"*\r\n"
    assert talk(p, b"PP ") == b"* 0\r\n"
    assert talk(p, b"TR ") == b"* 46.2857\r\n"
    assert talk(p, b"F ") == b"* ASCII terse mode\r\n"
    assert talk(p, b"E ") == b"* Echoing disabled\r\n"
    assert talk(p, b"PS20000 ") == b"! Pan speed cannot exceed 12000 positions/sec\r\n"
    assert talk(p, b"PS10 ") == b"! Motor speed cannot be less than 31 pos/sec\r\n"
    assert talk(p, b"PS500 PB300 PA4000 PU9000 PL40 ") == b"*\r\n" * 5
    assert talk(p, b"PS PB PA PU PL ") == b"* 500\r\n* 300\r\n* 4000\r\n* 9000\r\n* 40\r\n"
    assert talk(p, b"LD ") == b"*\r\n"
    assert talk(p, b"TP5000 ") == b"*\r\n"                 # limits disabled: allowed
    assert talk(p, b"H LE DS DR DF CI PMH ") == b"*\r\n" * 7
    assert talk(p, b"C ") == b"* i\r\n"


def test_await_returns_when_the_move_ends(unit):
    p = unit.port
    talk(p, b"ED FT ")
    # pan 5000 steps at 2000 with base 1000 and accel 8000: a trapezoid of
    # ta = 0.125 s, da = 187.5 steps, tb = 0.125 + (5000 - 375)/2000 -> 2.5625 s in all
    expect = 0.125 + (5000 - 375) / 2000 + 0.125
    t = time.monotonic()
    p.write(b"PP5000 A ")
    got = b""
    while got.count(b"*") < 2 and time.monotonic() - t < 5:
        got += p.read(100)
    dt = time.monotonic() - t
    assert got == b"*\r\n*\r\n"
    ax = unit.ptu.axes["P"]
    assert ax.model.rest_time() - ax.last_command_t == pytest.approx(expect, abs=1e-9)
    assert expect - 0.03 < dt < expect + 0.3          # never early; late only by the host's load
    assert talk(p, b"PP ") == b"* 5000\r\n"


def test_slaved_moves_start_on_await(unit):
    p = unit.port
    talk(p, b"ED FT ")
    assert talk(p, b"S TP-1000 ") == b"*\r\n*\r\n"
    time.sleep(0.3)
    assert talk(p, b"TP ") == b"* 0\r\n"                    # stored, not started
    t = time.monotonic()
    p.write(b"A ")
    assert read_line(p, 3) == b"*\r\n"
    assert time.monotonic() - t > 0.4
    assert talk(p, b"TP ") == b"* -1000\r\n"
    assert talk(p, b"I ") == b"*\r\n"


def test_halt_decelerates_to_the_base_speed(unit):
    p = unit.port
    talk(p, b"ED FT ")
    talk(p, b"PP10000 ", settle=0.6)                     # cruising at 2000 by now
    talk(p, b"H ", settle=0.3)
    a = int(talk(p, b"PP ")[2:])
    time.sleep(0.3)
    b = int(talk(p, b"PP ")[2:])
    assert a == b and 500 < a < 2000                     # stopped well short of 10000
    model = unit.ptu.axes["P"].model
    halted = model.last_command_t
    assert abs(model.velocity(halted)) == pytest.approx(2000)
    braking = [p for p in model.pieces(halted) if p[3] != 0]
    assert braking and all(p[3] == pytest.approx(-8000) for p in braking)   # a deceleration at a
    # ... from 2000 to the base speed 1000: (2000² − 1000²) / (2 · 8000) steps, then a stop
    assert model.rest_time() - halted == pytest.approx(0.125, abs=1e-9)
    assert model.position(model.rest_time()) - model.position(halted) == pytest.approx(187.5, abs=1e-6)


def test_reset_prints_the_limit_hits_and_homes(unit):
    p = unit.port
    talk(p, b"ED FT PP700 TP-300 ", settle=0.5)
    t = time.monotonic()
    p.write(b"R ")
    got = b""
    while not got.endswith(b"*\r\n") and time.monotonic() - t < 5:
        got += p.read(100)
    assert got == b"!T!T!P!P*\r\n"
    assert 1.3 < time.monotonic() - t < 2.5
    assert talk(p, b"PP TP ") == b"* 0\r\n* 0\r\n"


def test_the_tilt_at_any_instant_matches_design_section_4_to_0_01_deg(unit):
    """The positions the laser uses (the emulator's truth) against the formulas, written out
    independently in the test helpers, for a trapezoid, a triangle and a constant speed move."""
    p = unit.port
    talk(p, b"ED FT ")
    ptu = unit.ptu
    for cmd, init, end, v, vb, a in (
            (b"TS2000 TB1000 TA8000 TP-3000 ", 0, -3000, 2000, 1000, 8000),   # trapezoid
            (b"TS3000 TB200 TA4000 TP-2500 ", -3000, -2500, 3000, 200, 4000),  # triangle
            (b"TS389 TB1000 TP-1500 ", -2500, -1500, 389, 1000, 4000)):          # v < vb: constant
        talk(p, cmd, settle=0.05)
        ax = ptu.axes["T"]
        t0 = ax.last_command_t
        duration = ax.model.rest_time() - t0
        assert ax.model.position(t0) == init and ax.target == end
        taus = np.linspace(-0.1, duration + 0.2, 4000)
        _, tilt = ptu.pan_tilt_at(t0 + taus)
        want = tilt_formula(taus, init, end, v, vb, a) * RES_DEG
        assert np.max(np.abs(np.degrees(tilt) - want)) < 0.01
        time.sleep(duration + 0.05)
    # and what the unit reports over the line follows the same curve (to a step)
    talk(p, b"TS2000 TB1000 TA8000 ")
    t_cmd = time.monotonic()
    p.write(b"TP-3000 ")
    assert read_line(p, 1) == b"*\r\n"
    t0 = ptu.axes["T"].last_command_t
    duration = ptu.axes["T"].model.rest_time() - t0
    errors = []
    while time.monotonic() - t_cmd < duration + 0.1:
        t1 = unit.clock.now()
        p.write(b"TP ")
        line = read_line(p, 1)
        t2 = unit.clock.now()
        if line.startswith(b"* "):
            pos = int(line[2:])
            lo, hi = sorted(tilt_formula(np.array([t1, t2]) - t0, -1500, -3000, 2000, 1000, 8000))
            errors.append(max(lo - pos, pos - hi, 0))
    assert len(errors) > 20 and max(errors) <= 1.0


def test_speed_change_mid_move_takes_effect_from_the_current_state(unit):
    """Cruising at 2000, told 500 (below the base speed 1000): the controller carries on from
    where it is at the speed it has, brakes at a to the base speed, then runs at 500."""
    p = unit.port
    talk(p, b"ED FT TS2000 TP-3000 ", settle=0.4)
    ax = unit.ptu.axes["T"]
    start = ax.last_command_t
    talk(p, b"TS500 ", settle=0.0)
    t_c = ax.last_command_t
    assert t_c > start + 0.3 and ax.target == -3000
    m = ax.model
    assert m.velocity(t_c - 1e-6) == pytest.approx(-2000) and m.velocity(t_c) == pytest.approx(-2000)
    assert m.position(t_c + 1e-9) == pytest.approx(m.position(t_c - 1e-9), abs=1e-5)
    assert m.velocity(t_c + 0.0625) == pytest.approx(-1500)    # halfway down at 8000 steps/s²
    assert m.velocity(t_c + 0.2) == pytest.approx(-500)        # 1000 -> 500: at once


def test_offsets_delta_speed_axis_halts_axis_resets_and_the_rest(unit):
    p = unit.port
    talk(p, b"ED FT ")
    assert talk(p, b"PO300 ", settle=0.5) == b"*\r\n"         # relative to where it is
    assert talk(p, b"PP PO ") == b"* 300\r\n* 300\r\n"
    assert talk(p, b"TO-200 ", settle=0.5) == b"*\r\n"
    assert talk(p, b"TP ") == b"* -200\r\n"
    assert talk(p, b"PO99999 ") == b"! Maximum allowable Pan position is 12366\r\n"
    assert talk(p, b"PD100 PS ") == b"*\r\n* 2100\r\n"       # delta speed adds to the desired one
    assert talk(p, b"PD ") == b"* 0\r\n"                      # at rest: current speed 0
    talk(p, b"PP5000 TP2000 ", settle=0.3)
    assert talk(p, b"HP ", settle=0.4) == b"*\r\n"
    pan1 = talk(p, b"PP ")
    time.sleep(0.2)
    assert talk(p, b"PP ") == pan1 and int(pan1[2:]) < 5000   # pan halted ...
    assert unit.ptu.axes["T"].target == 2000 and unit.ptu.axes["T"].model.target == 2000   # ... the tilt not
    assert talk(p, b"HT ") == b"*\r\n"
    t = time.monotonic()
    p.write(b"RT ")
    got = b""
    while not got.endswith(b"*\r\n") and time.monotonic() - t < 4:
        got += p.read(100)
    assert got == b"!T!T*\r\n"
    assert talk(p, b"TP ") == b"* 0\r\n" and talk(p, b"PP ") == pan1   # only the tilt homed
    assert talk(p, b"CV C CI ") == b"*\r\n* v\r\n*\r\n"
    assert talk(p, b"O ") == b"* 30 86\r\n"
    assert talk(p, b"FV O ") == b"*\r\n* Input 30 VDC @ 86 degF\r\n"
    assert talk(p, b"PM ") == b"* Regular\r\n"
