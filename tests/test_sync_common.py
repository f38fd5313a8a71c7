"""Shared pieces of the sync tests: message builders and an independent beam model.

The beam model is written from plain rotations (pan about z, tilt about y with positive looking
up, the scan centre 50 mm behind and 100 mm above the tilt axis), not from sync's DH chain, so a
sign error in one is caught by the other (STYLE.md)."""
from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np

from tiltmap import paths
from tiltmap_lcm import (heartbeat_t, laser_scan_t, point_cloud_t, pose2d_t, ptu_motion_t,
                         ptu_state_t)

REPO = paths.REPO
SYNC_TOML = REPO / "services" / "sync" / "sync.toml"
DEG = math.pi / 180


def sync_binary() -> Path:
    return Path(os.environ.get("TILTMAP_SYNC_BIN", paths.binary("tiltmap-sync")))


def spawn_sync(bus, *sets: str, name: str = "sync"):
    args = [sync_binary(), "--config", SYNC_TOML]
    for s in sets:
        args += ["--set", s]
    return bus.spawn(args, name)


def wait_ready(bus, listener, proc, timeout=10.0):
    try:
        listener.wait_for("HEARTBEAT", lambda m: m.name == "sync", timeout)
    except TimeoutError:
        raise AssertionError(f"sync gave no heartbeat; log:\n{bus.log_of(proc)}")


def counters(hb: heartbeat_t) -> dict[str, int]:
    return dict(zip(hb.counter_names, hb.counter_values))


def latest_counters(listener, after: float | None = None, timeout=3.0) -> dict[str, int]:
    """Counters of the first sync heartbeat that arrives from now on."""
    n = len(listener.messages["HEARTBEAT"])
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        new = [m for m in listener.messages["HEARTBEAT"][n:] if m.name == "sync"]
        if new:
            return counters(new[-1])
        time.sleep(0.05)
    raise TimeoutError("no sync heartbeat")


def now_us() -> int:
    return int(time.time() * 1e6)


def make_scan(seq: int, start_us: int, ranges, period=0.1, first=44, cluster=1) -> laser_scan_t:
    m = laser_scan_t()
    m.utime = start_us + int(period * 1e6) + 5000
    m.seq = seq
    m.scan_start_utime = start_us
    m.device_time_ms = start_us // 1000
    m.device_timestamp_raw = (start_us // 1000) & 0xFFFFFF
    m.scan_period_s = period
    m.first_step = first
    m.cluster = cluster
    m.nranges = len(ranges)
    m.last_step = first + cluster * len(ranges) - 1
    m.ranges_mm = [int(r) for r in ranges]
    return m


def make_state(utime: int, pan: float, tilt: float, moving=False) -> ptu_state_t:
    s = ptu_state_t()
    s.utime = utime
    s.connected = True
    res = 0.0129 * DEG
    s.pan_rad, s.tilt_rad = pan, tilt
    s.pan_steps, s.tilt_steps = round(pan / res), round(tilt / res)
    s.pan_target_steps, s.tilt_target_steps = s.pan_steps, s.tilt_steps
    s.moving = moving
    s.pan_resolution_rad = s.tilt_resolution_rad = res
    s.pan_min_steps, s.pan_max_steps, s.tilt_min_steps, s.tilt_max_steps = -12000, 12000, -3600, 2400
    return s


def make_motion(seq, t0_us, axis, frm, to, v, vb, a, u0=0.0, request_id=0) -> ptu_motion_t:
    m = ptu_motion_t()
    m.utime = t0_us + 2000
    m.seq = seq
    m.request_id = request_id
    m.axis = axis
    m.t0_before_utime, m.t0_after_utime, m.t0_utime = t0_us - 3000, t0_us + 3000, t0_us
    res = 0.0129 * DEG

    def steps(x):
        return round(x / res) if math.isfinite(x) else 0
    m.from_rad, m.to_rad = frm, to
    m.speed_rad_s, m.base_speed_rad_s, m.accel_rad_s2, m.start_speed_rad_s = v, vb, a, u0
    m.from_steps, m.to_steps = steps(frm), steps(to)
    m.speed_steps_s, m.base_speed_steps_s = steps(v), steps(vb)
    m.accel_steps_s2, m.start_speed_steps_s = steps(a), steps(u0)
    m.resolution_rad = res
    return m


def make_pose(utime, x, y, theta, vx=0.0, vy=0.0, omega=0.0) -> pose2d_t:
    p = pose2d_t()
    p.utime, p.x, p.y, p.theta, p.vx, p.vy, p.omega = utime, x, y, theta, vx, vy, omega
    return p


def beam_points(pan, tilt, steps, ranges_m, h0=1.0, robot=(0.0, 0.0, 0.0), back=0.05, up=0.10):
    """World points by plain rotations: T + Rz(pan + heading) · Ry(-tilt) · (centre + r·beam)."""
    pan, tilt, steps, r = (np.broadcast_to(np.asarray(a, float), np.shape(steps))
                           for a in (pan, tilt, steps, ranges_m))
    L = (steps - 384) * 2 * math.pi / 1024
    local = np.stack([-back + r * np.cos(L), r * np.sin(L), np.full_like(r, up)], axis=-1)
    ct, st = np.cos(tilt), np.sin(tilt)
    # Ry(-tilt): positive tilt raises the forward axis.
    x1 = ct * local[:, 0] - st * local[:, 2]
    z1 = st * local[:, 0] + ct * local[:, 2]
    y1 = local[:, 1]
    P = pan + robot[2]
    cp, sp = np.cos(P), np.sin(P)
    return np.stack([robot[0] + cp * x1 - sp * y1, robot[1] + sp * x1 + cp * y1, h0 + z1], axis=-1)


def cloud_xyz(msg: point_cloud_t) -> np.ndarray:
    return np.asarray(msg.xyz, dtype=np.float64).reshape(-1, 3)


def cloud_origins(msg: point_cloud_t) -> np.ndarray:
    return np.asarray(msg.origins, dtype=np.float64).reshape(-1, 3)[np.asarray(msg.origin_index)]


# ------------------------------------------------------------------ synthetic recorded sweeps
PTU_RES = math.radians(46.2857 / 3600)      # PTU-46-17.5, rad per step
PTU_VB = 1000 * PTU_RES                     # devsim's factory base speed and acceleration
PTU_ACC = 8000 * PTU_RES


def synth_sweep_events(scene, tilt_init_deg=-40.0, tilt_end_deg=-20.0, tilt_inc_deg=1.5,
                       pan_deg=0.0, t_start_us=1_700_000_000_000_000, rest_scans=2, period=0.1):
    """The messages a recorded sweep holds (LASER_SCAN, PTU_MOTION, PTU_STATE, ROBOT_POSE), made
    without devsim: every reading ranged in the scene (scene.raycast) along the beam of the
    scene module's own geometry, at the tilt of its own instant from the PTU driver's shared move
    model.  Returns [(utime, channel, bytes)] in publication order."""
    from tiltmap.ptu_driver.profile import AxisMove
    from tiltmap.scene import beam_origin_and_direction

    steps = np.arange(44, 726)
    pan = math.radians(pan_deg)
    v = math.radians(tilt_inc_deg) / period
    t0 = t_start_us + int((rest_scans + 0.37) * period * 1e6)
    move = AxisMove(t0 * 1e-6, math.radians(tilt_init_deg), math.radians(tilt_end_deg), v, PTU_VB, PTU_ACC)
    n_scans = rest_scans * 2 + int(math.ceil(move.duration / period)) + 1
    events = []
    rx, ry, rth = scene.robot
    for k in range(int(n_scans * period / 0.05) + 2):
        t = t_start_us + k * 50_000
        events.append((t, "PTU_STATE", make_state(t, pan, move.position(t * 1e-6),
                                                  move.moving(t * 1e-6)).encode()))
        if k % 2 == 0:
            events.append((t + 10, "ROBOT_POSE", make_pose(t, rx, ry, rth).encode()))
    events.append((t0 + 4000, "PTU_MOTION", make_motion(1, t0, 2, move.p0, move.target, v, PTU_VB, PTU_ACC,
                                                        request_id=0).encode()))
    for k in range(n_scans):
        ts = t_start_us + k * int(period * 1e6) + 1234
        ti = ts * 1e-6 + steps * period / 1024
        tilt = np.array([move.position(x) for x in ti])
        o, d = beam_origin_and_direction(pan, tilt, steps, scene.robot, scene.h0)
        r = scene.raycast(o, d, None, 5.6)
        mm = np.where(np.isfinite(r), np.round(r * 1000), 0).astype(int)
        mm[(mm > 0) & (mm < 20)] = 0
        msg = make_scan(k + 1, ts, mm, period)
        events.append((msg.utime, "LASER_SCAN", msg.encode()))
    events.sort(key=lambda e: e[0])
    return events


def write_lcmlog(path, events):
    import lcm
    log = lcm.EventLog(str(path), "w", overwrite=True)
    for utime, channel, data in events:
        log.write_event(utime, channel, data)
    log.close()
