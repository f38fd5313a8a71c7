"""./tiltmap probe: which serial port has the URG-04LX and which the PTU-46, what each says about
itself, and (with --write) a service file for `tiltmap run --hardware --config FILE`."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("probe", help="find the URG-04LX and the PTU-46 on the serial ports (moves nothing)",
                       description="Lists the serial ports (/dev/serial/by-id/*, /dev/tiltmap-*, /dev/ttyACM*, "
                                   "/dev/ttyUSB*, and every --port), asks each one the devices' identity and "
                                   "settings with queries only (nothing moves, no setting changes) and prints "
                                   "what answered: the URG's model, serial, firmware, range and steps; the PTU's "
                                   "version, resolution, limits and speeds; or that a port is silent, in use, or "
                                   "answers as neither. Exit 0 when both devices were found, 1 otherwise.",
                       epilog="Then: ./tiltmap probe --write hw.toml && ./tiltmap run --hardware --config hw.toml "
                              "--out out/room (README.md, On the real devices).")
    p.add_argument("--port", action="append", default=[], metavar="PATH",
                   help="another port to probe (repeatable), e.g. a pseudo-terminal")
    p.add_argument("--no-scan", action="store_true", help="probe only the --port paths")
    p.add_argument("--write", metavar="FILE", type=Path,
                   help="write a service file (tools/services.hardware.toml with the ports found, by their "
                        "stable names when they have them) for tiltmap run --hardware --config FILE / tools/supervise")
    p.add_argument("--json", action="store_true", help="print the findings as JSON instead of text")
    p.add_argument("--laser-baud", type=int, default=None, metavar="N",
                   help="URG bit rate (RS-232 only; default 115200)")
    p.add_argument("--ptu-baud", type=int, default=None, metavar="N", help="PTU bit rate (default 9600)")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="seconds a device has to answer one command (default 0.3 URG, 0.5 PTU)")
    p.add_argument("--force", action="store_true", help="probe a port even when another process has it open")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from .. import probe

    ports = probe.list_ports(args.port, scan=not args.no_scan)
    options = {"force": args.force}
    if args.laser_baud:
        options["urg_baud"] = args.laser_baud
    if args.ptu_baud:
        options["ptu_baud"] = args.ptu_baud
    if args.timeout:
        options["urg_timeout_s"] = options["ptu_timeout_s"] = args.timeout
    findings = probe.probe_all(ports, **options)
    print(probe.to_json(findings) if args.json else probe.report(findings), end="" if not args.json else "\n")
    urg, ptu = probe.chosen(findings)
    if args.write:
        missing = [name for name, f in (("the URG-04LX", urg), ("the PTU-46", ptu)) if f is None]
        if missing:
            print(f"tiltmap probe: {args.write} not written: {' and '.join(missing)} not found", file=sys.stderr)
            return 1
        try:
            probe.write_hardware_config(args.write, urg, ptu)
        except (OSError, ValueError) as e:
            print(f"tiltmap probe: cannot write {args.write}: {e}", file=sys.stderr)
            return 1
        print(f"tiltmap probe: wrote {args.write}; next: ./tiltmap run --hardware --config {args.write} --out DIR",
              file=sys.stderr)
    return 0 if urg and ptu else 1
