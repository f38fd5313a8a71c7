"""./tiltmap characterize: N scans of the URG-04LX at each tilt step of the PTU-46, per beam the
valid count, mean and sigma of the range and the error codes; plots and a noise model for
`devsim --noise-model FILE` (docs/characterize.md).  `--log FILE` runs the same statistics on a
recorded URG-04LX log instead of the devices."""
from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("characterize", help="measure the laser's noise and error codes (the thesis' appendix B)",
                       description="Moves the pan-tilt to each tilt step, takes N scans with the unit at rest, and "
                                   "writes into --out: beams.csv (per tilt and beam: valid count, mean and sigma of "
                                   "the range, error codes seen), sigma_vs_range.png, dropout_map.png and "
                                   "noise_model.json (load it with `tools/devsim --noise-model FILE`). The ports "
                                   "are --laser-port/--ptu-port, else those of --config FILE (what `tiltmap probe "
                                   "--write FILE` writes), else what `tiltmap probe` finds. Keep the scene static "
                                   "while it runs. With --log, the same statistics of a recorded log.",
                       epilog="docs/characterize.md says what each figure means.")
    p.add_argument("--out", required=True, type=Path, help="output directory")
    p.add_argument("--scans", type=int, default=500, help="scans per tilt step (default 500)")
    p.add_argument("--tilt-init", type=float, default=-30.0, help="first tilt (deg, default -30)")
    p.add_argument("--tilt-end", type=float, default=30.0, help="last tilt (deg, default 30)")
    p.add_argument("--tilt-inc", type=float, default=10.0, help="tilt step (deg, default 10)")
    p.add_argument("--pan", type=float, default=None, help="pan to hold (deg; default: where it is)")
    p.add_argument("--laser-port", metavar="PATH", help="the URG-04LX's port")
    p.add_argument("--ptu-port", metavar="PATH", help="the PTU-46's port")
    p.add_argument("--no-ptu", action="store_true", help="no pan-tilt: one step at the laser's present attitude")
    p.add_argument("--config", type=Path, metavar="FILE",
                   help="a service file with laser_port/ptu_port in [vars] (tiltmap probe --write FILE)")
    p.add_argument("--port", action="append", default=[], metavar="PATH",
                   help="another port for the probe to try (repeatable), as in tiltmap probe")
    p.add_argument("--laser-baud", type=int, default=115200, metavar="N", help="URG bit rate (RS-232 only)")
    p.add_argument("--ptu-baud", type=int, default=9600, metavar="N", help="PTU bit rate")
    p.add_argument("--log", type=Path, metavar="FILE",
                   help="instead of the devices: a BreezySLAM-format URG-04LX log (.dat or .dat.xz)")
    p.set_defaults(func=main)


def ports_from_config(path: Path) -> tuple[str | None, str | None]:
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise ValueError(f"{path}: cannot read: {e}") from None
    v = data.get("vars", {})
    return v.get("laser_port"), v.get("ptu_port")


def find_ports(args) -> tuple[str, str | None]:
    laser, ptu = args.laser_port, args.ptu_port
    if args.config and not (laser and (ptu or args.no_ptu)):
        c_laser, c_ptu = ports_from_config(args.config)
        laser, ptu = laser or c_laser, ptu or c_ptu
    if not laser or not (ptu or args.no_ptu):
        from .. import probe
        print("tiltmap characterize: probing the serial ports (tiltmap probe)", file=sys.stderr)
        urg, found_ptu = probe.chosen(probe.probe_all(probe.list_ports(args.port)))
        laser = laser or (urg.port.path if urg else None)
        ptu = ptu or (found_ptu.port.path if found_ptu else None)
    if not laser:
        raise ValueError("no URG-04LX found: give --laser-port PATH (tiltmap probe lists the ports)")
    if not ptu and not args.no_ptu:
        raise ValueError("no PTU-46 found: give --ptu-port PATH, or --no-ptu for one step without it")
    return laser, None if args.no_ptu else ptu


def main(args: argparse.Namespace) -> int:
    from .. import characterize as ch

    def progress(text: str) -> None:
        print(f"tiltmap characterize: {text}", file=sys.stderr, flush=True)

    try:
        if args.log:
            stats = [ch.step_stats(ch.read_breezyslam(args.log))]
            source, static = args.log.name, False
        else:
            if args.scans < 2:
                raise ValueError("--scans must be at least 2")
            laser, ptu = find_ports(args)
            tilts = ch.tilt_steps(args.tilt_init, args.tilt_end, args.tilt_inc)
            progress(f"laser {laser}, " + (f"pan-tilt {ptu}, tilts {tilts}" if ptu else "no pan-tilt"))
            run = ch.characterize_devices(laser, ptu, tilts, args.scans, args.pan, args.laser_baud,
                                          args.ptu_baud, progress)
            stats, static = run.stats, True
            source = f"{run.laser_info.get('MODL', 'URG-04LX').split('(')[0]} on {laser}"
            if run.corrupt_frames:
                progress(f"{run.corrupt_frames} frames failed their checksum and were taken again")
        summary = ch.summarize(stats, static=static)
        files = ch.write_outputs(args.out, stats, summary, source)
    except (ch.CharacterizeError, ValueError, OSError) as e:
        print(f"tiltmap characterize: {e}", file=sys.stderr)
        return 2
    print(ch.report(summary, source), end="")
    print("wrote " + ", ".join(str(p) for p in files.values()))
    return 0
