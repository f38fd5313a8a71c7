"""Direct mode (--emit-points): the world points of sweeps, straight onto POINTS, without the
devices, drivers or sync: for the map, planes and projection stages' accuracy tests.

Stop-and-go: one revolution at each tilt, the unit at rest.  Continuous: the tilt is commanded
from init to end at one tilt_inc per revolution and moves by devsim's own stepper physics
(stepper.py, with the unit's base speed and acceleration); every reading is placed at its own
instant.

Of the world's imperfections (main.WORLDS) only the mirror's own timing applies here: each
revolution lasts 0.1 s of the laser's clock (so 0.1 / (1 + drift) host s) plus its jitter
(physics.Revolutions), and its readings are at T_k + s/1024 of that revolution's period.  The
clock's offset, the serial jitter and the PTU's command latency do not: there is no stamp, no
serial line and no driver estimating anything; the points are placed from the simulated state at
each reading's true instant."""
from __future__ import annotations

import math
import time

import numpy as np

from tiltmap.scene import (FIRST_STEP, LAST_STEP, MAX_RANGE_M, MIN_RANGE_M, STEPS_PER_REV, Scene,
                           beam_origin_and_direction, sigma_of_range)
from tiltmap_lcm import point_cloud_t

from .physics import Revolutions
from .stepper import DEFAULT_TICK_S, StepperAxis

SCAN_HZ = 10.0


def sweep_readings(scene: Scene, tilt_init_deg: float, tilt_end_deg: float, tilt_inc_deg: float,
                   pan_deg: float, noise_scale: float, rng: np.random.Generator,
                   continuous: bool = False, t_start: float = 0.0, base_speed_deg_s: float = 12.857,
                   accel_deg_s2: float = 102.86, upside_down: bool = False,
                   tick_s: float = DEFAULT_TICK_S, clock_drift_ppm: float = 0.0,
                   period_jitter_ms: float = 0.0, period_rng: np.random.Generator | None = None,
                   period_lock_revs: float = math.inf):
    """Yields, per revolution, what the laser and the unit report: (scan start sim time, dt_s of
    every step 44..725, the unit's reported pan (rad), its reported tilt at each reading's nominal
    instant (rad), the measured range (m, rounded to 1 mm with noise; inf where nothing was hit)).

    The ranges are measured with the scene's true mount (scene.Mount): the beam placed by the true
    pan and tilt (zero errors added) at the reading's true instant (laser_time_offset after its
    nominal one) and by the laser's true pose on the bracket."""
    steps = np.arange(FIRST_STEP, LAST_STEP + 1)
    period = 1.0 / SCAN_HZ / (1.0 + clock_drift_ppm * 1e-6)       # nominal, host seconds
    revs = Revolutions(0.0, period * 1000.0, period_jitter_ms, period_rng, period_lock_revs)
    span = tilt_end_deg - tilt_init_deg
    n = int(round(abs(span) / tilt_inc_deg)) + 1
    axis = None
    if continuous:
        v = tilt_inc_deg * SCAN_HZ                       # DESIGN §4: v = tilt_inc · f
        # the whole sweep is integrated at once and read back scan by scan: keep all of it
        axis = StepperAxis(t_start, tilt_init_deg, v, base_speed_deg_s, accel_deg_s2, tick_s,
                           keep_s=math.inf)
        axis.command(t_start, target=tilt_end_deg)
        duration = axis.rest_time() - t_start
        # every revolution that starts before the move ends
        n = revs.first_at_or_after(duration * 1000.0 + 2e-9 * period * 1000.0)
    sign = 1.0 if span >= 0 else -1.0
    pan = math.radians(pan_deg)

    def tilt_at(times):
        if continuous:
            return np.radians(axis.positions(times))
        return np.full(len(times), math.radians(tilt_init_deg + sign * k * tilt_inc_deg))
    true_pan_tilt = scene.mount.true_pan_tilt(lambda times: (np.full(len(times), pan), tilt_at(times)))
    for k in range(n):
        ts = t_start + revs.start(k) / 1000.0
        dt = steps * (revs.period(k) / 1000.0 / STEPS_PER_REV)
        tilt = tilt_at(ts + dt)
        if scene.mount.nominal:
            o, d = beam_origin_and_direction(pan, tilt, steps, scene.robot, scene.h0, upside_down)
        else:
            true_pan, true_tilt = true_pan_tilt(ts + dt)
            o, d = beam_origin_and_direction(true_pan, true_tilt, steps, scene.robot, scene.h0,
                                             upside_down, scene.mount)
        r = scene.raycast(o, d, ts + period / 2, MAX_RANGE_M * 1.2)
        hit = np.isfinite(r)
        if noise_scale > 0:
            sig = sigma_of_range(np.where(hit, r, 0.0)) * noise_scale
            r = np.where(hit, np.rint((r + rng.normal(0.0, 1.0, len(r)) * sig) * 1000) / 1000, r)
        yield ts, dt, pan, tilt, r


def sweep_scans(scene: Scene, tilt_init_deg: float, tilt_end_deg: float, tilt_inc_deg: float,
                pan_deg: float, noise_scale: float, rng: np.random.Generator, upside_down: bool = False,
                **options):
    """Yields, per revolution: (scan start sim time, points, origins per point, variance, dt_s).
    The points are placed as a sync that knows only the nominal mount places them: from the
    reported pan and tilt at each reading's nominal instant (for a nominal scene, the truth)."""
    steps = np.arange(FIRST_STEP, LAST_STEP + 1)
    for ts, dt, pan, tilt, r in sweep_readings(scene, tilt_init_deg, tilt_end_deg, tilt_inc_deg, pan_deg,
                                               noise_scale, rng, upside_down=upside_down, **options):
        o, d = beam_origin_and_direction(pan, tilt, steps, scene.robot, scene.h0, upside_down)
        ok = np.isfinite(r) & (r >= MIN_RANGE_M) & (r <= MAX_RANGE_M)
        yield ts, o[ok] + d[ok] * r[ok, None], o[ok], sigma_of_range(r[ok]) ** 2, dt[ok]


def cloud_message(points, origins, variance, dt_s, scan_seq: int, sweep_id: int, start_utime: int,
                  ground_truth: bool, shared_origin: bool) -> point_cloud_t:
    msg = point_cloud_t()
    msg.utime = start_utime
    msg.scan_seq = scan_seq
    msg.sweep_id = sweep_id
    msg.scan_start_utime = start_utime
    msg.ground_truth = ground_truth
    msg.source = "devsim"
    msg.npoints = len(points)
    msg.xyz = points.astype(np.float32).tolist()
    msg.variance = variance.astype(np.float32).tolist()
    msg.dt_s = dt_s.astype(np.float32).tolist()
    if shared_origin and len(points):
        msg.origin_index = [0] * len(points)
        msg.origins = [origins[0].astype(np.float32).tolist()]
    else:
        msg.origin_index = list(range(len(points)))
        msg.origins = origins.astype(np.float32).tolist()
    msg.norigins = len(msg.origins)
    return msg


def emit_points(args, scene: Scene, clock, publish, counters, stop_event) -> int:
    rng = np.random.default_rng(args.seed)
    period_rng = np.random.default_rng([args.seed, 7927])
    seq = 0
    time.sleep(max(args.start_delay, 0.0))
    for sweep in range(args.sweeps):
        t0 = clock.now()
        for k, (ts, pts, orig, var, dt) in enumerate(sweep_scans(
                scene, args.tilt_init, args.tilt_end, args.tilt_inc, args.pan, args.noise_scale,
                rng, continuous=args.sweep_mode == "continuous", t_start=t0,
                base_speed_deg_s=args.ptu_base_speed * args.ptu_resolution / 3600.0,
                accel_deg_s2=args.ptu_accel * args.ptu_resolution / 3600.0,
                upside_down=args.laser_upside_down, tick_s=args.ptu_tick_ms / 1000.0,
                clock_drift_ppm=args.clock_drift_ppm, period_jitter_ms=args.laser_period_jitter_ms,
                period_rng=period_rng, period_lock_revs=args.laser_period_lock_revs)):
            if stop_event.is_set():
                return 0
            if args.rate_hz > 0:
                clock.sleep_until(t0 + k / args.rate_hz)
            msg = cloud_message(pts, orig, var, dt, seq, sweep, clock.host_utime(ts),
                                args.noise_scale == 0, args.sweep_mode != "continuous")
            publish(args.points_channel, msg)
            counters["points_scans"] = counters.get("points_scans", 0) + 1
            counters["points_published"] = counters.get("points_published", 0) + len(pts)
            seq += 1
    return 0

