"""`tiltmap calibrate`: the rig's mounting angles, offsets and clock offset from an up and a down sweep
(tiltmap.calibrate, docs/calibration.md)."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser(
        "calibrate", help="estimate the rig's mounting errors and clock offset from an up and a down sweep",
        description="Sweeps up and down at two speeds (simulated: --scene; or from a recorded bus log: --log) "
                    "and estimates the laser's mounting angles, the scan centre's offset, the tilt encoder's "
                    "effective zero and the laser's clock offset that make the room's planes flat and the two "
                    "sweeps agree.  Writes DIR/calibration.json (for sync --calibration and tiltmap run "
                    "--calibration), DIR/section.png (a section before and after) and DIR/readings.npz.",
        epilog="example: ./tiltmap calibrate --scene scenes/office.json --out out/cal && "
               "./tiltmap run --scene scenes/office.json --calibration out/cal/calibration.json --out out/office")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--scene", help="simulate the two sweeps of this scene (its mount's deviations applied)")
    src.add_argument("--log", help="an lcm-logger file with LASER_SCAN and PTU_MOTION of an up and a down sweep, "
                                   "or the readings.npz of an earlier calibrate")
    src.add_argument("--hardware", action="store_true",
                     help="sweep the real devices: `tiltmap run --hardware --return-inc` (its files in DIR/run), "
                          "then the estimate from that run's log")
    p.add_argument("--config", help="with --hardware: the service file of the devices (tiltmap probe --write), "
                                    "else tiltmap run's default")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--h0", type=float, default=1.0,
                   help="with --log or --hardware: the tilt axis' height over the floor (m)")
    p.add_argument("--tilt-init", type=float, default=-45.0, help="lower end of the sweeps (deg)")
    p.add_argument("--tilt-end", type=float, default=15.0, help="upper end of the sweeps (deg)")
    p.add_argument("--up-inc", type=float, default=0.5, help="tilt per revolution going up (deg): 5°/s at 10 Hz")
    p.add_argument("--down-inc", type=float, default=1.0, help="tilt per revolution going down (deg): 10°/s")
    p.add_argument("--pan", type=float, default=0.0, help="pan of the up sweep (deg)")
    p.add_argument("--pan-offset", type=float, default=0.0,
                   help="the down sweep this much further in pan (deg), if the rig may turn: it makes the "
                        "scan centre's sideways offset identifiable, which one pan cannot (not yet reliable: "
                        "the two sweeps then share fewer surfaces and the clock offset suffers, "
                        "docs/calibration.md)")
    p.add_argument("--noise-scale", type=float, default=1.0, help="with --scene: sensor noise factor")
    p.add_argument("--seed", type=int, default=1, help="with --scene: simulator seed")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    import numpy as np

    from .. import calibrate as cal
    from ..scene import Scene, SceneError

    if args.config and not args.hardware:
        print("tiltmap calibrate: --config goes with --hardware", file=sys.stderr)
        return 2
    if args.hardware and args.pan_offset:
        print("tiltmap calibrate: --pan-offset is not there with --hardware (its sweeps share one pan)",
              file=sys.stderr)
        return 2
    if (args.hardware or (args.log and not args.log.endswith(".npz"))) and not args.h0 > 0:
        print("tiltmap calibrate: --h0 must be positive", file=sys.stderr)
        return 2
    if not (0 < args.up_inc <= 5 and 0 < args.down_inc <= 5 and args.up_inc != args.down_inc):
        print("tiltmap calibrate: --up-inc and --down-inc must be in (0, 5] and differ (two speeds tell the "
              "clock offset from the tilt zero)", file=sys.stderr)
        return 2
    if not args.tilt_init < args.tilt_end:
        print("tiltmap calibrate: --tilt-init must be below --tilt-end", file=sys.stderr)
        return 2
    out = Path(args.out)
    scene = None
    try:
        if args.scene:
            scene = Scene.load(args.scene)
            sweeps = cal.simulate(scene, args.tilt_init, args.tilt_end, args.up_inc, args.down_inc, args.pan,
                                  args.pan + args.pan_offset, args.noise_scale, args.seed)
            source = f"scene {args.scene} (simulated, noise {args.noise_scale:g}, seed {args.seed})"
        elif args.hardware:
            log = sweep_the_devices(args, out / "run")
            if log is None:
                return 2
            sweeps = cal.readings_from_log(str(log), args.h0)
            source = f"hardware (log {log})"
        elif args.log.endswith(".npz"):
            sweeps = cal.load_readings(args.log)
            source = f"readings {args.log}"
        else:
            sweeps = cal.readings_from_log(args.log, args.h0)
            source = f"log {args.log}"
        out.mkdir(parents=True, exist_ok=True)
        cal.save_readings(out / "readings.npz", sweeps)
        res = cal.estimate(sweeps, seed=args.seed)
    except (SceneError, cal.CalibrationError) as e:
        print(f"tiltmap calibrate: {e}", file=sys.stderr)
        return 2
    doc = cal.calibration_dict(res, source)
    if scene is not None:
        truth = cal.effective_truth(scene.mount)
        doc["figures"]["scene_effective_truth"] = {n: round(float(v), 5) for n, v in zip(cal.PARAMS, truth / cal.TO_SI)}
        p0 = np.vstack([cal.place(s, np.zeros(len(cal.PARAMS)))[::5] for s in sweeps])
        p1 = np.vstack([cal.place(s, res.theta)[::5] for s in sweeps])
        doc["figures"]["point_error_rms_mm"] = {
            "before": round(float(np.sqrt(np.mean(scene.distance_to_surfaces(p0) ** 2))) * 1e3, 3),
            "after": round(float(np.sqrt(np.mean(scene.distance_to_surfaces(p1) ** 2))) * 1e3, 3)}
    (out / "calibration.json").write_text(json.dumps(doc, indent=1) + "\n")
    cal.section_picture(sweeps, res.theta, out / "section.png")
    print_report(doc, res, out)
    return 0


def sweep_the_devices(args: argparse.Namespace, run_dir: Path) -> Path | None:
    """`tiltmap run --hardware` with an up sweep at --up-inc and one back at --down-inc; its bus.lcmlog,
    or None (said why) when the run failed."""
    import subprocess
    cmd = [sys.executable, "-m", "tiltmap.cli", "run", "--hardware", "--out", str(run_dir), "--pan", str(args.pan),
           "--tilt-init", str(args.tilt_init), "--tilt-end", str(args.tilt_end), "--tilt-inc", str(args.up_inc),
           "--return-inc", str(args.down_inc)] + (["--config", args.config] if args.config else [])
    print("tiltmap calibrate: sweeping the devices: " + " ".join(cmd[2:]), flush=True)
    r = subprocess.run(cmd, stdin=subprocess.DEVNULL)
    log = run_dir / "bus.lcmlog"
    if r.returncode != 0 or not log.is_file():
        print(f"tiltmap calibrate: the sweeps failed (tiltmap run exit {r.returncode}; its logs in {run_dir})",
              file=sys.stderr)
        return None
    return log


def print_report(doc: dict, res, out: Path) -> None:
    from .. import calibrate as cal

    truth = doc["figures"].get("scene_effective_truth")
    print(f"{'parameter':28s} {'estimate':>10s} {'sigma':>8s}" + (f" {'scene':>9s}" if truth else ""))
    for i, name in enumerate(cal.PARAMS):
        v = res.theta[i] / cal.TO_SI[i]
        sd = res.sigma[i] / cal.TO_SI[i]
        line = f"{name:28s} {v:10.3f} {sd:8.3f}" if res.determined[i] else f"{name:28s} {'undetermined':>19s}"
        if truth:
            line += f" {truth[name]:9.3f}"
        print(line)
    fig = doc["figures"]
    print(f"point-to-plane RMS: {fig['rms_point_to_plane_mm']['before']:.1f} mm before, "
          f"{fig['rms_point_to_plane_mm']['after']:.1f} mm after ({fig['planes']} planes, {fig['points']} readings)")
    print(f"up/down mean offset: {fig['up_down_mean_offset_mm']['before']:.2f} mm before, "
          f"{fig['up_down_mean_offset_mm']['after']:.2f} mm after")
    if "point_error_rms_mm" in fig:
        print(f"point error against the scene: {fig['point_error_rms_mm']['before']:.1f} mm before, "
              f"{fig['point_error_rms_mm']['after']:.1f} mm after")
    print("undetermined: " + ", ".join(doc["undetermined"]))
    for note in doc["notes"]:
        print(f"note: {note}")
    print(f"wrote {out / 'calibration.json'}, {out / 'section.png'}, {out / 'readings.npz'}")
