"""./tiltmap run: the whole service set on the simulated devices (or the real ones), sweeps, and
the files of docs/design.md §8."""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("run", help="map a scene (simulated devices) or the room (--hardware) end to end",
                       description="Starts the whole service set under the supervisor, runs the sweep(s) "
                                   "and writes bus.lcmlog, points.npz, blocks.csv, planes.json, the nav_* "
                                   "files, map.png, planes.png and summary.json into --out.")
    p.add_argument("--scene", help="scene file (the shared format); required unless --hardware")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--robot-size", type=float, default=0.5, help="robot height for the 2D grid (m)")
    p.add_argument("--sweeps", type=int, default=1, help="number of sweeps")
    p.add_argument("--noise-scale", type=float, default=1.0, help="sensor noise factor (0 = exact ranges)")
    p.add_argument("--seed", type=int, default=1, help="simulator seed")
    p.add_argument("--noise-model", metavar="FILE|NAME",
                   help="the simulated laser's noise and error codes: a `tiltmap characterize` noise_model.json "
                        "or a built-in name (devsim --noise-model; default: the realistic world's urg04lx)")
    p.add_argument("--calibration", metavar="FILE",
                   help="a `tiltmap calibrate` calibration.json for sync (sync --calibration): the rig's "
                        "mounting angles, offsets, encoder zeros and clock offset (docs/calibration.md)")
    p.add_argument("--hardware", action="store_true",
                   help="the real devices instead of the simulator: the ports of --config FILE (the file "
                        "`tiltmap probe --write FILE` writes), else tools/services.hardware.toml's "
                        "/dev/ttyACM0 and /dev/ttyUSB0")
    p.add_argument("--pan", type=float, default=0.0, help="pan of the sweep (deg)")
    p.add_argument("--tilt-init", type=float, default=-45.0, help="first tilt (deg)")
    p.add_argument("--tilt-end", type=float, default=15.0, help="last tilt (deg)")
    p.add_argument("--tilt-inc", type=float, default=0.5, help="tilt per laser revolution (deg)")
    p.add_argument("--return-inc", type=float, metavar="DEG",
                   help="after each sweep, sweep back (tilt-end to tilt-init) at DEG per revolution: the "
                        "up/down pair summary.json's rig check measures the mount and the clock by (a "
                        "different speed each way, e.g. 3)")
    p.add_argument("--config", help="supervisor file (default tools/services.toml, or with --hardware "
                                    "tools/services.hardware.toml)")
    p.add_argument("--set", action="append", default=[], metavar="SVC.FIELD=VALUE",
                   help="override a service field, e.g. planes.command=\"python3 my_planes.py\"")
    p.add_argument("--lcm-url", help="LCM URL (default: a private port on this host, ttl=0)")
    p.add_argument("--sweep-timeout", type=float, default=180.0, help="seconds allowed per sweep")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from .. import pipeline
    from ..scene import Scene

    if not args.hardware and not args.scene:
        print("tiltmap run: --scene FILE is required (or --hardware)", file=sys.stderr)
        return 2
    out = Path(args.out).resolve()
    variables = {"noise_scale": str(args.noise_scale), "seed": str(args.seed),
                 "robot_size_mm": str(round(args.robot_size * 1000))}
    params = {"robot_size_m": args.robot_size, "sweeps": args.sweeps, "noise_scale": args.noise_scale,
              "seed": args.seed, "pan_deg": args.pan, "tilt_init_deg": args.tilt_init,
              "tilt_end_deg": args.tilt_end, "tilt_inc_deg": args.tilt_inc, "return_inc_deg": args.return_inc}
    if args.return_inc is not None and not 0 < args.return_inc <= 10:
        print("tiltmap run: --return-inc must be in (0, 10] degrees a revolution", file=sys.stderr)
        return 2
    if not args.hardware:
        try:
            scene = Scene.load(args.scene)
        except ValueError as e:
            print(f"tiltmap run: {e}", file=sys.stderr)
            return 2
        variables.update({"scene": str(Path(args.scene).resolve()), "h0_mm": str(round(scene.h0 * 1000)),
                          "robot_x_mm": str(round(scene.robot[0] * 1000)),
                          "robot_y_mm": str(round(scene.robot[1] * 1000)),
                          "robot_angle_deg": str(math.degrees(scene.robot[2]))})
        params["scene"] = variables["scene"]
    config = Path(args.config) if args.config else (
        pipeline.HARDWARE_CONFIG if args.hardware else pipeline.DEFAULT_CONFIG)
    overrides = list(args.set)
    if args.noise_model:
        try:
            overrides.insert(0, noise_model_override(config, args.noise_model, args.hardware))
        except ValueError as e:
            print(f"tiltmap run: {e}", file=sys.stderr)
            return 2

    if args.calibration:
        try:
            overrides.insert(0, calibration_override(config, args.calibration))
        except ValueError as e:
            print(f"tiltmap run: {e}", file=sys.stderr)
            return 2
        params["calibration"] = str(Path(args.calibration).resolve())

    def feed(session: pipeline.Session) -> None:
        t0 = time.monotonic()
        if args.return_inc is None:
            pipeline.run_sweeps(session.listener, session.publish, args.sweeps, args.pan, args.tilt_init,
                                args.tilt_end, args.tilt_inc, args.sweep_timeout)
        else:
            for _ in range(args.sweeps):
                pipeline.run_sweeps(session.listener, session.publish, 1, args.pan, args.tilt_init,
                                    args.tilt_end, args.tilt_inc, args.sweep_timeout)
                pipeline.run_sweeps(session.listener, session.publish, 1, args.pan, args.tilt_end,
                                    args.tilt_init, args.return_inc, args.sweep_timeout)
        session.timings["sweeps_s"] = time.monotonic() - t0

    return pipeline.run_session("run", out, feed, config=config, overrides=overrides, variables=variables,
                                lcm_url=args.lcm_url, params=params)


def noise_model_override(config: Path, spec: str, hardware: bool) -> str:
    """`--set devsim.command=...` that appends --noise-model to the service file's devsim command (a
    later --set devsim.command still wins).  The model is loaded once here, so a bad file is refused
    before anything starts."""
    import json
    import tomllib

    from ..devsim.physics import NOISE_MODELS, NoiseModel, NoiseModelError
    if hardware:
        raise ValueError("--noise-model is for the simulated devices, not --hardware")
    if spec not in NOISE_MODELS:
        try:
            NoiseModel.load(spec)
        except NoiseModelError as e:
            raise ValueError(str(e)) from None
        spec = str(Path(spec).resolve())
    try:
        command = tomllib.loads(config.read_text())["devsim"]["command"]
    except (OSError, tomllib.TOMLDecodeError, KeyError, TypeError) as e:
        raise ValueError(f"{config}: no devsim command to give --noise-model to ({e})") from None
    return "devsim.command=" + json.dumps(f"{command} --noise-model {json.dumps(spec)}")


def calibration_override(config: Path, path: str) -> str:
    """`--set sync.command=...` that appends --calibration to the service file's sync command.  The
    file is checked here as sync checks it (tiltmap.calibrate.load_calibration), so a bad one is
    refused before anything starts; sync refuses it again on its own."""
    import json
    import tomllib

    from ..calibrate import CalibrationError, load_calibration
    try:
        load_calibration(path)
    except CalibrationError as e:
        raise ValueError(str(e)) from None
    try:
        command = tomllib.loads(config.read_text())["sync"]["command"]
    except (OSError, tomllib.TOMLDecodeError, KeyError, TypeError) as e:
        raise ValueError(f"{config}: no sync command to give --calibration to ({e})") from None
    return "sync.command=" + json.dumps(f"{command} --calibration {json.dumps(str(Path(path).resolve()))}")
