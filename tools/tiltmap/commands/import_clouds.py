"""./tiltmap import: recorded point clouds (PCD, PLY, XYZ) into the map, with the same outputs as
a run."""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} wants {n} comma-separated numbers, got {text!r}")
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{what} wants {n} finite comma-separated numbers, got {text!r}")
    return values


def option_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tiltmap import", add_help=False)
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--min-range", type=float, default=0.0, help="drop points closer than this to the origin (m)")
    p.add_argument("--max-range", type=float, default=math.inf, help="drop points farther than this (m)")
    p.add_argument("--units", choices=("mm", "cm", "m"), default="m", help="units of the files")
    p.add_argument("--level", action="store_true",
                   help="find the floor plane and rotate so that the floor is z = 0 and level")
    p.add_argument("--up", default=(0.0, 0.0, 1.0), type=lambda s: _floats(s, 3, "--up"),
                   help="with --level: the sensor-frame direction that is roughly up (default 0,0,1; "
                        "most cameras: 0,-1,0)")
    p.add_argument("--robot-size", type=float, default=0.5, help="robot height for the 2D grid (m)")
    p.add_argument("--set", action="append", default=[], metavar="SVC.FIELD=VALUE", help="supervisor override")
    p.add_argument("--lcm-url", help="LCM URL (default: a private port on this host, ttl=0)")
    return p


PER_CLOUD = {"--origin": 3, "--pose": 6}
FLAGS = {"--level"}


def split_clouds(tokens: list[str]) -> tuple[list[dict], list[str]]:
    """Clouds with their own --origin/--pose (given after the cloud's name, or before any cloud for
    all of them), and the remaining options."""
    clouds: list[dict] = []
    defaults: dict = {}
    rest: list[str] = []
    k = 0
    while k < len(tokens):
        tok = tokens[k]
        name, eq, value = tok.partition("=")
        if name in PER_CLOUD:
            if not eq:
                if k + 1 >= len(tokens):
                    raise argparse.ArgumentTypeError(f"{name} needs a value")
                value = tokens[k + 1]
                k += 1
            target = clouds[-1] if clouds else defaults
            target[name[2:]] = _floats(value, PER_CLOUD[name], name)
        elif tok.startswith("--"):
            rest.append(tok)
            if not eq and tok not in FLAGS and k + 1 < len(tokens):
                rest.append(tokens[k + 1])
                k += 1
        else:
            clouds.append({"path": tok})
        k += 1
    for c in clouds:
        for key, v in defaults.items():
            c.setdefault(key, v)
    return clouds, rest


def register(sub) -> None:
    options = option_parser()
    p = sub.add_parser(
        "import", help="map recorded point clouds (PCD, PLY, XYZ)",
        usage="tiltmap import CLOUD [--origin X,Y,Z] [--pose X,Y,Z,ROLL,PITCH,YAW] [CLOUD ...] --out DIR [options]",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Feeds point clouds (PCD ascii/binary/binary_compressed, PLY, XYZ text) through the map "
                    "server, planes and projection2d and writes the same files as `tiltmap run`.\n"
                    "--origin (the sensor origin in the cloud's frame; default the PCD VIEWPOINT, else 0,0,0) "
                    "and --pose (the cloud's pose in the world: x,y,z in m, roll,pitch,yaw in deg) apply to "
                    "the cloud named just before them, or to every cloud when given before the first.\n\n"
                    + options.format_help().split("\n", 2)[-1])
    p.add_argument("items", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from .. import pipeline
    from ..cloud_import import cloud_messages, prepare_cloud
    from ..cloud_io import CloudError, read_cloud

    try:
        specs, rest = split_clouds(args.items)
    except argparse.ArgumentTypeError as e:
        print(f"tiltmap import: {e}", file=sys.stderr)
        return 2
    args = option_parser().parse_args(rest)
    try:
        if not specs:
            raise ValueError("no cloud given")
        clouds = []
        for spec in specs:
            path = spec["path"]
            points, file_origin = read_cloud(path)
            cloud = prepare_cloud(Path(path).name, points, file_origin, units=args.units,
                                  origin=spec.get("origin"), pose=spec.get("pose"), min_range=args.min_range,
                                  max_range=args.max_range, level=args.level, up_hint=args.up)
            print(f"tiltmap import: {path}: {len(cloud.points)} points, sensor at "
                  f"({cloud.origin[0]:.2f}, {cloud.origin[1]:.2f}, {cloud.origin[2]:.2f}) m", file=sys.stderr)
            clouds.append(cloud)
    except (CloudError, ValueError) as e:
        print(f"tiltmap import: {e}", file=sys.stderr)
        return 2

    sent = 0

    def feed(session: pipeline.Session) -> None:
        nonlocal sent
        t0 = time.monotonic()
        seq, utime = 0, int(time.time() * 1e6)
        total = sum(len(c.points) for c in clouds)
        for cloud in clouds:
            for msg in cloud_messages(cloud, seq, utime):
                session.publish("POINTS", msg)
                seq += 1
                sent += msg.npoints
                pipeline.progress_bar(sent / max(total, 1), f"{sent} points")
                time.sleep(0.01)  # pace the datagrams (200 k points/s) so no receiver's socket buffer overflows
        sys.stderr.write("\n")
        session.timings["insert_s"] = time.monotonic() - t0
        session.check = check

    def check(collected) -> None:
        lost = sent - collected.snapshot.points_inserted
        if lost > 0:
            print(f"tiltmap import: warning: the map server holds {collected.snapshot.points_inserted} of the "
                  f"{sent} points sent ({lost} lost or rejected; see its heartbeat counters)", file=sys.stderr)

    params = {"clouds": [c["path"] for c in specs], "units": args.units, "level": args.level,
              "min_range": args.min_range, "max_range": args.max_range, "robot_size_m": args.robot_size}
    return pipeline.run_session("import", Path(args.out).resolve(), feed, overrides=args.set,
                                variables={"robot_size_mm": str(round(args.robot_size * 1000))},
                                only=["mls_map", "planes", "projection2d"], lcm_url=args.lcm_url, params=params)
