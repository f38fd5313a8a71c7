"""tools/devsim: the emulated URG-04LX and PTU-46 on pseudo-terminals (DESIGN §8), direct mode,
and `tools/devsim truth`.  See README.md beside this file."""
from __future__ import annotations

import argparse
import json
import math
import queue
import sys
import threading
from pathlib import Path

import numpy as np

from tiltmap.config import add_config_arguments, config_from_args
from tiltmap.scene import Scene, SceneError
from tiltmap_lcm import pose2d_t, sim_scan_truth_t

from .clock import DeviceClock, SimClock
from .link import PlugSchedule, PtyLink
from .physics import NOISE_MODELS, LaserPhysics, NoiseModelError, noise_model
from .ptu import ARCSEC_PER_STEP, PtuEmulator, PtuModel
from .urg import UrgEmulator, UrgFaults


def window(text: str) -> tuple[float, float]:
    """'T:T2' (simulation seconds) -> (T, T2)."""
    try:
        a, b = text.split(":")
        a, b = float(a), float(b)
    except ValueError:
        raise argparse.ArgumentTypeError(f"want T:T2 in seconds, got {text!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)) or b <= a:
        raise argparse.ArgumentTypeError(f"want T < T2, got {text!r}")
    return a, b


def rate(text: str) -> float:
    v = float(text)
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError("a rate is in [0, 1]")
    return v


# The worlds devsim can emulate: the device imperfections the drivers and sync must live with.
# `realistic` is the default (tools/services.toml, `tiltmap run`, the accuracy tests); `ideal` is
# the zero-drift, zero-jitter world the mechanism tests ask for with --ideal.  An option given on
# the command line always wins over its world's value.  RANDOM_* values are drawn from --seed.
RANDOM_DRIFT = "random drift"          # uniform in +-DRIFT_PPM_MAX
RANDOM_OFFSET = "random offset"        # uniform in [0, 2^24) ms: a unit powered up long before
DRIFT_PPM_MAX = 50.0
WORLDS = {
    "ideal": {
        "clock_offset_ms": 0.0,
        "clock_drift_ppm": 0.0,
        "jitter_ms": 0.0,
        "laser_period_jitter_ms": 0.0,
        "laser_period_lock_revs": 0.0,
        "ptu_command_latency_ms": 0.0,
        "ptu_command_jitter_ms": 0.0,
    },
    "realistic": {
        # the laser's crystal against the host's clock: +-50 ppm
        "clock_offset_ms": RANDOM_OFFSET,
        "clock_drift_ppm": RANDOM_DRIFT,
        # host receive jitter: the delay from the emulator writing a reply or frame to the bytes
        # reaching the pty reader (USB-CDC polling, scheduling), uniform in [0, 5] ms
        "jitter_ms": 5.0,
        # the motor's revolution-to-revolution variation: sigma 0.2 ms of each revolution's period
        "laser_period_jitter_ms": 0.2,
        "laser_period_lock_revs": 10.0,
        # the PTU controller acts on a motion command 5 + uniform[0, 10] ms after its reply,
        # i.e. 10 +- 5 ms
        "ptu_command_latency_ms": 5.0,
        "ptu_command_jitter_ms": 10.0,
    },
}


# The laser's noise model in each world unless --noise-model says otherwise (physics.NOISE_MODELS)
WORLD_NOISE_MODELS = {"ideal": "datasheet", "realistic": "urg04lx"}


def resolve_world(args: argparse.Namespace) -> dict:
    """Fills every world option not given on the command line from the chosen world (drawing
    the random ones from the seed); returns {option: value} as used."""
    world = WORLDS[args.world]
    rng = np.random.default_rng([int(args.seed), 0x5EED])
    drawn = {RANDOM_DRIFT: float(rng.uniform(-DRIFT_PPM_MAX, DRIFT_PPM_MAX)),
             RANDOM_OFFSET: float(rng.uniform(0.0, float(1 << 24)))}
    used = {}
    for key, value in world.items():
        if getattr(args, key) is None:
            setattr(args, key, drawn.get(value, value) if isinstance(value, str) else float(value))
        used[key] = getattr(args, key)
    return used


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="devsim",
        description="Emulated Hokuyo URG-04LX (SCIP 2.0) and Directed Perception PTU-46 on "
                    "pseudo-terminals, on one simulated clock, with a scene's physics. Runs until "
                    "killed. `devsim truth --scene F --out DIR` writes the ground truth instead.")
    p.add_argument("--scene", required=True, help="scene JSON (the shared format)")
    p.add_argument("--laser-link", help="symlink to create for the laser's pty")
    p.add_argument("--ptu-link", help="symlink to create for the pan-tilt's pty")
    p.add_argument("--noise-scale", type=float, default=1.0,
                   help="range noise as a multiple of sigma = max(10 mm, 1%%); 0 = exact")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--noise-model", metavar="FILE|NAME", default=None,
                   help="the laser's range noise and error codes: a file written by `tiltmap characterize` "
                        f"(noise_model.json) or one of {', '.join(sorted(NOISE_MODELS))}; default from the "
                        "world (realistic: urg04lx, the datasheet's sigma with a real unit's dropouts and "
                        "end beams; ideal: datasheet, no error codes)")
    # the last of --realistic / --ideal given wins, so that a command line asking for one (such
    # as tools/services.toml's) can be overridden by appending the other
    w = p.add_argument_group("world")
    w.add_argument("--realistic", dest="world", action="store_const", const="realistic",
                   default="realistic",
                   help="the realistic world (the default): the laser's clock drifts by a seeded "
                        "random value in +-50 ppm from a random offset, 5 ms serial jitter, 0.2 ms "
                        "revolution jitter (phase pulled back over 10 revolutions), PTU commands "
                        "acting 5 + uniform[0, 10] ms after their reply")
    w.add_argument("--ideal", dest="world", action="store_const", const="ideal",
                   help="the ideal world: no clock offset or drift, no serial, revolution or PTU "
                        "command jitter or latency (options given explicitly still apply)")
    p.add_argument("--clock-offset-ms", type=float, default=None,
                   help="laser timestamp at simulation start (ms); default from the world")
    p.add_argument("--clock-drift-ppm", type=float, default=None,
                   help="laser clock rate error against the host (ppm, + = fast); default from the world")
    p.add_argument("--jitter-ms", type=float, default=None,
                   help="laser serial latency, uniform in [0, J] ms per reply and frame; default "
                        "from the world")
    p.add_argument("--laser-period-jitter-ms", type=float, default=None,
                   help="sigma of the laser's revolution-to-revolution period variation (ms); "
                        "default from the world")
    p.add_argument("--laser-period-lock-revs", type=float, default=None,
                   help="time constant (revolutions) with which the motor's servo pulls its phase "
                        "back: inf = free-running (the phase a random walk), 0 = phase-locked; "
                        "default from the world")
    p.add_argument("--laser-motor-ppm", type=float, default=250.0,
                   help="the laser motor's period error against 60/rpm on its own clock (ppm)")
    p.add_argument("--truth-beams", action=argparse.BooleanOptionalAction, default=True,
                   help="SIM_TRUTH carries every beam's true ray, range and surface (~20 kB a "
                        "scan); on by default")
    p.add_argument("--scip1", action="store_true", help="the laser powers up in SCIP 1.1")
    p.add_argument("--laser-upside-down", action="store_true")
    g = p.add_argument_group("faults")
    g.add_argument("--corrupt-rate", type=rate, default=0.0,
                   help="fraction of laser frames with one data character altered")
    g.add_argument("--drop-rate", type=rate, default=0.0,
                   help="fraction of laser frames with a run of bytes missing")
    g.add_argument("--laser-unplug", type=window, action="append", default=[], metavar="T:T2",
                   help="the laser's pty disappears at T and comes back at T2 (repeatable)")
    g.add_argument("--ptu-unplug", type=window, action="append", default=[], metavar="T:T2")
    g.add_argument("--laser-stall", type=window, action="append", default=[], metavar="T:T2",
                   help="no scan frames in [T, T2) (commands still answered)")
    g.add_argument("--ptu-fail", action="append", default=[], metavar="CMD",
                   help="the PTU answers `!` to this command, e.g. TP (queries and sets) or TP= "
                        "(sets only)")
    u = p.add_argument_group("pan-tilt unit")
    u.add_argument("--ptu-resolution", type=float, default=ARCSEC_PER_STEP,
                   help="arc-seconds per step (PR/TR), default %(default)s")
    u.add_argument("--ptu-base-speed", type=int, default=PtuModel.base_speed, help="steps/s")
    u.add_argument("--ptu-accel", type=int, default=PtuModel.accel, help="steps/s^2")
    u.add_argument("--ptu-speed", type=int, default=PtuModel.desired_speed, help="steps/s")
    u.add_argument("--ptu-upper-speed", type=int, default=PtuModel.upper_speed, help="steps/s")
    u.add_argument("--ptu-command-ms", type=float, default=0.0,
                   help="processing time of one PTU command (ms)")
    u.add_argument("--ptu-command-latency-ms", type=float, default=None,
                   help="from the reply to a motion command to the instant the controller acts "
                        "on it (ms); default from the world")
    u.add_argument("--ptu-command-jitter-ms", type=float, default=None,
                   help="plus a uniform [0, J] ms per command; default from the world")
    u.add_argument("--ptu-tick-ms", type=float, default=PtuModel.tick_s * 1000.0,
                   help="update period of the stepper controller (ms), default %(default)s")
    u.add_argument("--ptu-reset-s", type=float, default=PtuModel.reset_s)
    d = p.add_argument_group("direct mode")
    d.add_argument("--emit-points", action="store_true",
                   help="publish POINTS of sweeps (no devices), then exit")
    d.add_argument("--tilt-init", type=float, default=-45.0, help="deg")
    d.add_argument("--tilt-end", type=float, default=15.0, help="deg")
    d.add_argument("--tilt-inc", type=float, default=0.5, help="deg per revolution")
    d.add_argument("--pan", type=float, default=0.0, help="deg")
    d.add_argument("--sweeps", type=int, default=1)
    d.add_argument("--sweep-mode", choices=("stop-and-go", "continuous"), default="stop-and-go")
    d.add_argument("--rate-hz", type=float, default=10.0,
                   help="scans published per second (0: as fast as possible)")
    d.add_argument("--start-delay", type=float, default=0.5,
                   help="seconds to wait before the first scan (listeners subscribe)")
    c = p.add_argument_group("channels")
    c.add_argument("--points-channel", default="POINTS")
    c.add_argument("--truth-channel", default="SIM_TRUTH")
    c.add_argument("--pose-channel", default="ROBOT_POSE")
    c.add_argument("--pose-hz", type=float, default=20.0)
    add_config_arguments(p)
    return p


def truth_message(utime: int, scan_index: int, t_start: float, stamp: int, fault: int, beams,
                  clock: SimClock, scene: Scene, with_beams: bool = True) -> sim_scan_truth_t:
    """SIM_TRUTH for one frame sent.  The per-beam part is the emulator's own measurement
    (LaserPhysics.measure_beams): one entry per step of the request, entry k = step
    first_step + k, with the origin, direction and range the reading was made from before noise
    and the box the ray met.  With a cluster count c > 1 the entries stay per step: value i of the
    frame covers entries i*c .. i*c + c - 1 and is the smallest valid reading among them."""
    msg = sim_scan_truth_t()
    msg.utime = utime
    msg.scan_index = scan_index
    msg.scan_start_utime = clock.host_utime(t_start)
    msg.device_timestamp_raw = int(stamp)
    msg.pan_first_rad, msg.tilt_first_rad = float(beams.pan[0]), float(beams.tilt[0])
    msg.pan_last_rad, msg.tilt_last_rad = float(beams.pan[-1]), float(beams.tilt[-1])
    msg.robot_x, msg.robot_y, msg.robot_theta = scene.robot
    msg.fault = fault
    msg.first_step = int(beams.steps[0])
    if with_beams:
        msg.nbeams = len(beams.steps)
        msg.origin = beams.origin.astype(np.float32).tolist()
        msg.direction = beams.direction.astype(np.float32).tolist()
        msg.range_m = beams.range_m.astype(np.float32).tolist()
        msg.surface_id = beams.surface.astype(np.int16).tolist()
    else:
        msg.nbeams = 0
        msg.origin, msg.direction, msg.range_m, msg.surface_id = [], [], [], []
    return msg


def truth_main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="devsim truth",
                                description="Write a scene's true planes (JSON) and height raster (npz).")
    p.add_argument("--scene", required=True)
    p.add_argument("--out", required=True, help="directory")
    p.add_argument("--cell-size", type=float, default=0.05, help="raster cell (m)")
    a = p.parse_args(argv)
    try:
        scene = Scene.load(a.scene)
    except SceneError as e:
        print(f"devsim: {e}", file=sys.stderr)
        return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    planes = [{"box": f.box, "label": f.label, "normal": [float(x) for x in f.normal],
               "offset": float(f.offset), "center": [float(x) for x in f.center],
               "axis_u": [float(x) for x in f.axis_u], "axis_v": [float(x) for x in f.axis_v],
               "half_u": float(f.half_u), "half_v": float(f.half_v)} for f in scene.faces()]
    (out / "truth_planes.json").write_text(json.dumps(planes, indent=1))
    lo = np.min([b.center - np.abs(b.rotation) @ b.half for b in scene.boxes], axis=0)
    hi = np.max([b.center + np.abs(b.rotation) @ b.half for b in scene.boxes], axis=0)
    raster = scene.height_raster(a.cell_size, (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1])))
    np.savez_compressed(out / "truth_height.npz", cell_size=a.cell_size, **raster)
    print(f"devsim truth: {len(planes)} faces -> {out / 'truth_planes.json'}, "
          f"raster {raster['top'].shape} -> {out / 'truth_height.npz'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["truth"]:
        return truth_main(argv[1:])
    args = build_parser().parse_args(argv)
    world = resolve_world(args)
    try:
        scene = Scene.load(args.scene)
        args.model = noise_model(args.noise_model, WORLD_NOISE_MODELS[args.world])
    except (SceneError, NoiseModelError) as e:
        print(f"devsim: {e}", file=sys.stderr)
        return 2
    if not args.emit_points and not (args.laser_link or args.ptu_link):
        print("devsim: give --laser-link and/or --ptu-link (or --emit-points)", file=sys.stderr)
        return 2
    if args.emit_points and args.noise_model is not None:
        # direct mode keeps the datasheet's sigma and no error codes: the map's accuracy tests and
        # golden digests feed on it (docs/characterize.md)
        print("devsim: --noise-model applies to the emulated devices, not to --emit-points", file=sys.stderr)
        return 2
    if args.emit_points and not (args.tilt_inc > 0 and args.sweeps >= 0):
        print("devsim: --tilt-inc must be > 0", file=sys.stderr)
        return 2
    if not (0 < args.ptu_tick_ms <= 1.0 and args.ptu_command_latency_ms >= 0
            and args.ptu_command_jitter_ms >= 0 and args.jitter_ms >= 0
            and args.laser_period_jitter_ms >= 0):
        print("devsim: want 0 < --ptu-tick-ms <= 1 and non-negative latencies and jitters",
              file=sys.stderr)
        return 2

    from tiltmap.service import Service
    config = config_from_args(args)
    service = Service("devsim", config)
    clock = SimClock()
    service.detail = f"scene {scene.name}, {args.world} world"
    service.log.info(f"{args.world} world: " + ", ".join(f"{k} {v:g}" for k, v in world.items())
                     + f", noise model {args.model.name}")

    # ROBOT_POSE: the scene's robot, static, at pose_hz
    def publish_pose():
        period = 1.0 / max(args.pose_hz, 0.1)
        while not service.stop_event.wait(period):
            msg = pose2d_t()
            msg.utime = clock.host_utime(clock.now())
            msg.x, msg.y, msg.theta = scene.robot
            service.publish(args.pose_channel, msg)
    threading.Thread(target=publish_pose, daemon=True, name="pose").start()

    if args.emit_points:
        from .direct import emit_points
        done = threading.Event()

        def run_direct():
            try:
                emit_points(args, scene, clock, service.publish, service.counters, service.stop_event)
            finally:
                done.set()
        threading.Thread(target=run_direct, daemon=True, name="direct").start()
        service.run(on_tick=lambda: done.is_set() and service.stop_event.set())
        done.wait(2.0)
        return 0

    model = PtuModel(resolution_arcsec=args.ptu_resolution, base_speed=args.ptu_base_speed,
                     accel=args.ptu_accel, desired_speed=args.ptu_speed,
                     upper_speed=args.ptu_upper_speed, command_ms=args.ptu_command_ms,
                     reset_s=args.ptu_reset_s,
                     command_latency_s=args.ptu_command_latency_ms / 1000.0,
                     command_jitter_s=args.ptu_command_jitter_ms / 1000.0,
                     tick_s=args.ptu_tick_ms / 1000.0)
    links: list[PtyLink] = []
    threads = []
    ptu_link = PtyLink(args.ptu_link) if args.ptu_link else PtyLink("/nonexistent/devsim-ptu")
    ptu = PtuEmulator(ptu_link, clock, model, set(args.ptu_fail), service.counters, args.seed)
    devices = []
    if args.ptu_link:
        links.append(ptu_link)
        devices.append((ptu, PlugSchedule(args.ptu_unplug), "ptu"))
    if args.laser_link:
        laser_link = PtyLink(args.laser_link)
        links.append(laser_link)
        # the scene's encoder zeros and laser clock offset act on what the readings saw, not on
        # what the unit reports (scene.Mount.true_pan_tilt)
        physics = LaserPhysics(scene, scene.mount.true_pan_tilt(ptu.pan_tilt_at), args.noise_scale,
                               args.seed, args.laser_upside_down, args.model)
        faults = UrgFaults(args.corrupt_rate, args.drop_rate, args.laser_stall, args.jitter_ms)
        # SIM_TRUTH is built and published by a thread of its own, once the frame's bytes are out
        # (its serial jitter past): encoding a scan's beams holds the interpreter for about half
        # a millisecond, which must not delay the device loop writing the frame
        truths: queue.Queue = queue.Queue(maxsize=256)
        truth_delay_s = args.jitter_ms / 1000.0 + 0.002

        def on_truth(scan_index, t_start, stamp, pan, tilt, fault, beams, t_sent):
            try:
                truths.put_nowait((t_sent + truth_delay_s, scan_index, t_start, stamp, fault, beams))
            except queue.Full:
                service.counters.count("truth_dropped")

        def publish_truths():
            while not service.stop_event.is_set():
                try:
                    release, *item = truths.get(timeout=0.2)
                except queue.Empty:
                    continue
                clock.sleep_until(release)
                service.publish(args.truth_channel, truth_message(
                    clock.host_utime(clock.now()), *item, clock, scene, args.truth_beams))

        threading.Thread(target=publish_truths, daemon=True, name="truth").start()
        urg = UrgEmulator(laser_link, clock, DeviceClock(args.clock_offset_ms, args.clock_drift_ppm),
                          physics, faults, args.seed, args.scip1, on_truth, service.counters,
                          args.laser_motor_ppm, state_version=lambda: ptu.version,
                          period_jitter_ms=args.laser_period_jitter_ms,
                          period_lock_revs=args.laser_period_lock_revs)
        devices.append((urg, PlugSchedule(args.laser_unplug), "laser"))

    def device_loop(dev, schedule, name):
        while not service.stop_event.is_set():
            change = schedule.update(dev.link, clock.now())
            if change:
                service.log.info(f"{name} {change} at t={clock.now():.3f} s ({dev.link.path})")
                service.counters.count(f"{name}_{change}")
                if change == "plugged" and name == "laser" and hasattr(dev, "power_on"):
                    dev.out.clear()
                    dev.power_on()                   # USB unplug = the sensor's power cycle
                if change == "unplugged":
                    dev.out.clear()
            now = clock.now()
            dev.step(min(max(dev.next_event(now) - now, 0.0), 0.02))

    for dev, schedule, name in devices:
        schedule.update(dev.link, clock.now())
        if not dev.link.plugged:
            pass
        else:
            service.log.info(f"{name} on {dev.link.path} -> {dev.link.slave_name}")
        th = threading.Thread(target=device_loop, args=(dev, schedule, name), daemon=True, name=name)
        th.start()
        threads.append(th)
    try:
        service.run()
    finally:
        service.stop_event.set()
        for th in threads:
            th.join(timeout=2)
        for link in links:
            link.unplug()
    return 0


if __name__ == "__main__":
    sys.exit(main())
