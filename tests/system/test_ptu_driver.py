"""ptu_driver against devsim on real ptys and the isolated LCM bus: initialisation, PTU_STATE,
PTU_MOTION judged against the emulator's true tilt, limits, faults, unplug."""
import math
import time

import numpy as np
import pytest

from tiltmap.devsim.testing import (counters_of, ptu_command, spawn_devsim, spawn_laser_driver,
                                    spawn_ptu_driver, tilt_formula)
from tiltmap_lcm import (error_t, heartbeat_t, laser_scan_t, ptu_command_t, ptu_motion_t,
                         ptu_state_t, sim_scan_truth_t)

CHANNELS = {"PTU_STATE": ptu_state_t, "PTU_MOTION": ptu_motion_t, "ERRORS": error_t,
            "HEARTBEAT": heartbeat_t, "SIM_TRUTH": sim_scan_truth_t, "LASER_SCAN": laser_scan_t}
RES = math.radians(46.2857 / 3600)
PAN, TILT = ptu_command_t.AXIS_PAN, ptu_command_t.AXIS_TILT


def start(bus, tmp_path, *devsim_args, laser=False, sets=()):
    L = bus.listen(CHANNELS)
    sim, laser_link, ptu_link = spawn_devsim(bus, tmp_path, *devsim_args, laser=laser)
    drv = spawn_ptu_driver(bus, ptu_link, *sets)
    L.wait_for("PTU_STATE", lambda m: m.connected, timeout=20)
    return L, sim, drv, laser_link


@pytest.mark.timing
def test_initialises_and_publishes_state_at_10_hz(bus, tmp_path):
    L, sim, drv, _ = start(bus, tmp_path)
    time.sleep(2.0)
    states = [m for m in L.messages["PTU_STATE"] if m.connected]
    rate = (len(states) - 1) / ((states[-1].utime - states[0].utime) / 1e6)
    assert rate >= 9.5
    s = states[-1]
    assert s.tilt_resolution_rad == pytest.approx(RES, rel=1e-6)
    assert (s.pan_min_steps, s.pan_max_steps, s.tilt_min_steps, s.tilt_max_steps) == \
        (-12366, 12366, -3655, 2411)
    assert (s.tilt_base_speed_steps_s, s.tilt_accel_steps_s2, s.tilt_upper_speed_steps_s) == \
        (1000, 8000, 12000)
    log = bus.log_of(drv)
    assert "46.2857" in log and "-3655..2411" in log


def test_moves_publish_motions_and_out_of_limit_commands_are_refused(bus, tmp_path):
    L, sim, drv, _ = start(bus, tmp_path)
    bus.publish("PTU_COMMAND", ptu_command(ptu_command_t.MOVE_ABSOLUTE, PAN | TILT,
                                           math.radians(10), math.radians(-20), request_id=7))
    motions = L.wait_for("PTU_MOTION", lambda m: m.request_id == 7, timeout=5, count=2)
    by_axis = {m.axis: m for m in motions}
    t = by_axis[TILT]
    assert t.from_steps == 0 and t.to_steps == round(math.radians(-20) / RES)
    assert t.t0_utime == (t.t0_before_utime + t.t0_after_utime) // 2
    assert 0 < t.t0_after_utime - t.t0_before_utime < 50000
    assert (t.speed_steps_s, t.base_speed_steps_s, t.accel_steps_s2, t.start_speed_steps_s) == \
        (2000, 1000, 8000, 0)
    assert t.to_rad == pytest.approx(t.to_steps * RES) and t.resolution_rad == pytest.approx(RES)
    L.wait_for("PTU_STATE", lambda m: m.tilt_steps == t.to_steps and m.pan_steps == by_axis[PAN].to_steps,
               timeout=5)
    # beyond +31 deg of tilt: refused, naming the limit, nothing sent to the unit
    bus.publish("PTU_COMMAND", ptu_command(ptu_command_t.MOVE_ABSOLUTE, TILT, 0, math.radians(40),
                                           request_id=8))
    err = L.wait_for("ERRORS", lambda e: e.request_id == 8, timeout=5)
    assert err.code == 1 and "maximum tilt position 2411 steps" in err.reason
    assert err.source == "ptu_driver" and err.channel == "PTU_COMMAND"
    bus.publish("PTU_COMMAND", ptu_command(ptu_command_t.MOVE_ABSOLUTE, PAN, 0, 0, pan_speed=100.0,
                                           request_id=9))
    err = L.wait_for("ERRORS", lambda e: e.request_id == 9, timeout=5)
    assert "exceeds the upper speed limit 12000" in err.reason
    time.sleep(0.5)
    assert not [m for m in L.messages["PTU_MOTION"] if m.request_id in (8, 9)]
    # a relative move and a speed change in the middle of a move
    bus.publish("PTU_COMMAND", ptu_command(ptu_command_t.MOVE_RELATIVE, TILT, 0, math.radians(-10),
                                           tilt_speed=math.radians(20), request_id=10))
    m = L.wait_for("PTU_MOTION", lambda m: m.request_id == 10, timeout=5)
    assert (m.to_steps == t.to_steps + round(math.radians(-10) / RES) and
            m.speed_steps_s == round(math.radians(20) / RES))
    bus.publish("PTU_COMMAND", ptu_command(ptu_command_t.SET_SPEED, TILT, 0, math.radians(5),
                                           request_id=11))
    m2 = L.wait_for("PTU_MOTION", lambda m: m.request_id == 11, timeout=5)
    assert m2.to_steps == m.to_steps and m2.speed_steps_s == round(math.radians(5) / RES) and m2.start_speed_steps_s > 0


def _motions_against_the_true_tilt(bus, tmp_path, *world):
    """The thesis' sweep (-45..15 deg at 5 deg/s, below the base speed) plus fast trapezoids:
    docs/design.md §4 evaluated from each PTU_MOTION (t0 = mean of the host clock around the command)
    against the emulator's true tilt at the first reading of every scan (SIM_TRUTH)."""
    L, sim, drv, laser = start(bus, tmp_path, *world, laser=True)
    spawn_laser_driver(bus, laser)
    L.wait_for("SIM_TRUTH", timeout=20)
    plan = [(math.radians(-45), math.radians(40), 21), (math.radians(15), math.radians(5), 22),
            (math.radians(-30), math.radians(60), 23)]
    for tilt, speed, rid in plan:
        bus.publish("PTU_COMMAND", ptu_command(ptu_command_t.MOVE_ABSOLUTE, TILT, 0, tilt,
                                               tilt_speed=speed, request_id=rid))
        m = L.wait_for("PTU_MOTION", lambda m: m.request_id == rid, timeout=5)
        L.wait_for("PTU_STATE", lambda s: s.tilt_steps == m.to_steps and s.utime > m.t0_utime, timeout=30)
        time.sleep(0.3)
    motions = sorted(L.messages["PTU_MOTION"], key=lambda m: m.t0_utime)
    errors, errors_t0 = [], []
    for tr in L.messages["SIM_TRUTH"]:
        t_first = tr.scan_start_utime / 1e6 + 44 / 1024 * 0.1
        before = [m for m in motions if m.t0_utime / 1e6 <= t_first]
        if not before:
            continue
        m = before[-1]

        def formula(t0_us):
            return float(tilt_formula(t_first - t0_us / 1e6, m.from_steps, m.to_steps, m.speed_steps_s,
                                      m.base_speed_steps_s, m.accel_steps_s2)) * m.resolution_rad
        errors_t0.append(math.degrees(abs(formula(m.t0_utime) - tr.tilt_first_rad)))
        # the unit started the move somewhere between the driver's before and after stamps; on a
        # loaded host that window can be wide, so judge the formula over it
        lo, hi = sorted((formula(m.t0_before_utime), formula(m.t0_after_utime)))
        errors.append(math.degrees(max(lo - tr.tilt_first_rad, tr.tilt_first_rad - hi, 0.0)))
    errors, errors_t0 = np.array(errors), np.array(errors_t0)
    print(f"tilt from PTU_MOTION vs true tilt: n={len(errors)}, outside the t0 window max "
          f"{errors.max():.5f} deg; with t0 = mean: max {errors_t0.max():.5f}, "
          f"p50 {np.percentile(errors_t0, 50):.5f} deg")
    assert len(errors) > 100 and errors.max() < 0.01


@pytest.mark.timing
def test_motions_describe_the_true_tilt_to_0_01_deg(bus, tmp_path):
    """The driver's model of a move against the unit's physics, a mechanism: devsim --ideal, so
    the unit acts on a command at its reply, within the driver's t0 window."""
    _motions_against_the_true_tilt(bus, tmp_path, "--ideal")


@pytest.mark.xfail(strict=True, reason=(
    "devsim's realistic world: the unit acts on a motion command 5 + uniform[0, 10] ms after its "
    "reply, after the driver's t0 window; nothing in the driver or in PTU_MOTION models that "
    "latency, so the tilt is off by v * latency: measured max 0.81 deg (at 60 deg/s), p50 0.07 deg"))
@pytest.mark.timing
def test_motions_describe_the_true_tilt_to_0_01_deg_realistic(bus, tmp_path):
    _motions_against_the_true_tilt(bus, tmp_path, "--realistic")


def test_unit_refusing_a_command_becomes_an_error_reply(bus, tmp_path):
    L, sim, drv, _ = start(bus, tmp_path, "--ptu-fail", "TP=")
    bus.publish("PTU_COMMAND", ptu_command(ptu_command_t.MOVE_ABSOLUTE, TILT, 0, -0.1, request_id=31))
    err = L.wait_for("ERRORS", lambda e: e.request_id == 31, timeout=5)
    assert err.code == 2 and "Axis Error" in err.reason
    assert drv.poll() is None


def test_unplug_3s_recovers_without_restart(bus, tmp_path):
    L, sim, drv, _ = start(bus, tmp_path, "--ptu-unplug", "4:7")
    L.wait_for("PTU_STATE", lambda m: not m.connected, timeout=10)
    bus.publish("PTU_COMMAND", ptu_command(ptu_command_t.MOVE_ABSOLUTE, PAN, 0.1, 0, request_id=41))
    err = L.wait_for("ERRORS", lambda e: e.request_id == 41, timeout=5)
    assert err.code == 3
    t_lost = time.time()
    L.wait_for("PTU_STATE", lambda m: m.connected and m.utime > t_lost * 1e6, timeout=15)
    bus.publish("PTU_COMMAND", ptu_command(ptu_command_t.MOVE_ABSOLUTE, PAN, 0.1, 0, request_id=42))
    L.wait_for("PTU_MOTION", lambda m: m.request_id == 42, timeout=5)
    assert drv.poll() is None
    time.sleep(1.2)
    assert counters_of(L, "ptu_driver").get("reconnects", 0) >= 1


def test_a_move_command_never_waits_behind_polls(bus, tmp_path):
    """A unit that takes 40 ms a command (about 10-25 commands a second): a move is sent at most
    one poll after it arrives."""
    L, sim, drv, _ = start(bus, tmp_path, "--ptu-command-ms", "40")
    delays = []
    for k in range(8):
        time.sleep(0.23)
        sent = time.time()
        bus.publish("PTU_COMMAND", ptu_command(ptu_command_t.MOVE_ABSOLUTE, PAN, 0.01 * (k + 1), 0,
                                               request_id=50 + k))
        m = L.wait_for("PTU_MOTION", lambda m, r=50 + k: m.request_id == r, timeout=5)
        delays.append(m.t0_before_utime / 1e6 - sent)
    assert max(delays) < 0.1


def test_undecodable_commands_are_counted_and_the_driver_goes_on(bus, tmp_path):
    """Garbage, a message of another type and a truncated command on PTU_COMMAND: each refused
    under rejected_decode (the one counter for it, tiltmap.stage.decode_message), nothing moved, and
    the next good command is carried out."""
    L, sim, drv, _ = start(bus, tmp_path)
    good = ptu_command(ptu_command_t.MOVE_ABSOLUTE, TILT, 0, math.radians(-5), request_id=21)
    for bad in (b"\x00garbage" * 4, heartbeat_t().encode(), good.encode()[:-6]):
        bus.publish("PTU_COMMAND", bad)
    bus.publish("PTU_COMMAND", good)
    L.wait_for("PTU_MOTION", lambda m: m.request_id == 21, timeout=5)
    deadline = time.monotonic() + 5
    while counters_of(L, "ptu_driver").get("rejected_decode", 0) < 3 and time.monotonic() < deadline:
        time.sleep(0.1)
    c = counters_of(L, "ptu_driver")
    assert c.get("rejected_decode") == 3 and c.get("commands_in") == 1, c
    assert drv.poll() is None
    assert "does not decode as ptu_command_t" in bus.log_of(drv)
