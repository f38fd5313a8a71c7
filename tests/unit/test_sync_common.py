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


# -------------------------------------------------------------- the real chain on devsim
def chain_available() -> str | None:
    """None when devsim and both drivers are there; else the reason the chain cannot run."""
    if not (REPO / "tools" / "devsim").exists():
        return "tools/devsim is not there yet (issue Devices)"
    for mod in ("laser_driver", "ptu_driver"):
        if not (REPO / "services" / mod / "__main__.py").exists():
            return f"services/{mod} is not there yet (issue Devices)"
    if not sync_binary().exists():
        return "tiltmap-sync not built"
    return None


def run_chain_sweep(bus, scene_path, algorithms=(3, 2), tilt_init=-45.0, tilt_end=15.0,
                    tilt_inc=0.5, pan=0.0, noise_scale=0.0, timeout=90.0):
    """devsim (noise off) -> laser and PTU drivers -> sync on `bus`; one sweep requested from the
    first algorithm's sync, the others convert the same scans on their own POINTS channels.
    Returns ({algorithm: [point_cloud_t of the sweep]}, final sweep_status_t)."""
    import json
    from tiltmap_lcm import sweep_request_t, sweep_status_t
    scene = json.loads(Path(scene_path).read_text())
    rx, ry = scene["robot"]["x"], scene["robot"]["y"]
    th = scene["robot"].get("theta_deg", 0.0)
    h0 = scene.get("mount", {}).get("h0", 1.0)
    py = str(REPO / ".venv" / "bin" / "python")
    wd = bus.workdir
    channels = {"SWEEP_STATUS": sweep_status_t, "HEARTBEAT": heartbeat_t}
    for a in algorithms:
        channels[f"POINTS_ALG{a}"] = point_cloud_t
    lis = bus.listen(channels)
    bus.spawn([REPO / "tools" / "devsim", "--scene", scene_path, "--laser-link", wd / "laser",
               "--ptu-link", wd / "ptu", "--noise-scale", str(noise_scale), "--seed", "1"], "devsim")
    deadline = time.monotonic() + 20
    while not ((wd / "laser").exists() and (wd / "ptu").exists()):
        if time.monotonic() > deadline:
            raise AssertionError("devsim made no pty links")
        time.sleep(0.1)
    bus.spawn([py, "-m", "tiltmap.laser_driver", "--port", wd / "laser"], "laser_driver")
    bus.spawn([py, "-m", "tiltmap.ptu_driver", "--port", wd / "ptu"], "ptu_driver")
    procs = {}
    for k, a in enumerate(algorithms):
        sets = [f"robot_laser_height={h0 * 1000}", f"robot_pos_x={rx * 1000}", f"robot_pos_y={ry * 1000}",
                f"robot_angle={th}", f"sync.algorithm={a}", f"channels.points=\"POINTS_ALG{a}\"",
                f"name=\"sync{a}\""]
        if k > 0:  # only the first one runs sweeps
            sets += ["channels.sweep_request=\"SWEEP_REQUEST_NONE\"", "channels.sweep_status=\"SWEEP_STATUS_NONE\""]
        procs[a] = spawn_sync(bus, *sets, name=f"sync{a}")
    first = f"POINTS_ALG{algorithms[0]}"
    try:
        lis.wait_for(first, timeout=40)  # scans flow and the PTU's position is known
    except TimeoutError:
        raise AssertionError("no POINTS from sync: " + "; ".join(
            f"{n}: {bus.log_of(p)[-400:]}" for n, p in zip(["devsim", "laser", "ptu"], bus.processes[:3])))
    req = sweep_request_t()
    req.utime, req.request_id, req.sender = now_us(), 4242, "test_sync"
    req.pans_rad, req.npans = [math.radians(pan)], 1
    req.tilt_init_rad, req.tilt_end_rad = math.radians(tilt_init), math.radians(tilt_end)
    req.tilt_inc_rad = math.radians(tilt_inc)
    bus.publish("SWEEP_REQUEST", req)
    final = lis.wait_for("SWEEP_STATUS", lambda s: s.request_id == 4242 and s.state in
                         (sweep_status_t.DONE, sweep_status_t.FAILED), timeout)
    time.sleep(0.5)
    clouds = {}
    sweep = [m for m in lis.messages[first] if m.sweep_id == final.sweep_id]
    seqs = {m.scan_seq for m in sweep}
    for a in algorithms:
        clouds[a] = [m for m in lis.messages[f"POINTS_ALG{a}"] if m.scan_seq in seqs]
    return clouds, final


def truth_errors(scene, clouds, max_range=4.5):
    """Distance (m) of every point within max_range of its origin to the nearest true surface."""
    xyz = np.concatenate([cloud_xyz(m) for m in clouds])
    origin = np.concatenate([cloud_origins(m) for m in clouds])
    near = np.linalg.norm(xyz - origin, axis=1) <= max_range
    return scene.distance_to_surfaces(xyz[near])


def alg2_displacement(clouds_a, clouds_b, max_range=4.5):
    """Per-point distance between two conversions of the same scans (same readings kept)."""
    out = []
    by_seq = {m.scan_seq: m for m in clouds_b}
    for m in clouds_a:
        o = by_seq.get(m.scan_seq)
        if o is None or o.npoints != m.npoints:
            continue
        a, b = cloud_xyz(m), cloud_xyz(o)
        near = np.linalg.norm(b - cloud_origins(o), axis=1) <= max_range
        out.append(np.linalg.norm(a - b, axis=1)[near])
    return np.concatenate(out)
