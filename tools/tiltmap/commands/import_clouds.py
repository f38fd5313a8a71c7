"""./tiltmap import: recorded point clouds (PCD, PLY, XYZ, 3DTK scans) into the map, with the same
outputs as a run."""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

DESCRIPTION = """\
Feeds point clouds through the map server, planes and projection2d and writes the same files as
`tiltmap run`.  Every file is read and checked, and the whole set posed and levelled, before
anything is written: a bad file is one error naming it (FILE:LINE), exit code 2, and --out is not
touched.

Clouds: PCD (ascii, binary, binary_compressed; rgb and intensity fields kept), PLY (ascii, binary;
red/green/blue and intensity kept), XYZ text (.xyz .txt .csv), 3DTK scans (scanNNN.3d: x y z in
cm, 3DTK's left-handed frame x right, y up, z forward, converted to x forward, y left, z up; its
scanNNN.pose beside it; invalid beams closer than min or at max of a config.ini beside the scans,
else 48 cm / 3276 cm, dropped and counted).  Any of them may be .gz, .xz or .bz2 compressed.  A
FOLDER imports every scanNNN.3d in it in number order (a folder without any: every cloud file in
it by name).  Rows with NaN coordinates (organized clouds) are dropped and counted.

Poses, first that applies: --pose after the cloud (or before every cloud: for all of them);
--poses FILE; the scan's own .pose (3DTK); none.  The sensor origin: --origin (in the cloud's
frame, m), else the PCD VIEWPOINT, else the cloud frame's 0,0,0 (a 3DTK scan's sensor), then
moved with the pose.
  --poses FILE: one pose per line, `#` comments allowed, either
      NAME x y z roll pitch yaw     metres and degrees, R = Rz(yaw)·Ry(pitch)·Rx(roll); NAME is
                                    the cloud's file name, with or without .gz/.xz, or its stem
                                    (scan000.3d.xz, scan000.3d, scan000); lines for other clouds
                                    are ignored, a cloud without a line is an error
      t x y z qx qy qz qw           TUM: the k-th line is the k-th cloud (command-line order,
                                    folders expanded); one line per cloud; t is not used to match

--level finds the floor once, on all clouds fused after their poses, and turns and lifts them all
together so that it is z = 0 and level (the smallest rotation that does; x, y kept).  It prints
the plane chosen and the runner-up.  The floor is
  with --up AXIS (z, -y, +x, ... or X,Y,Z in the clouds' frame after the poses): the largest plane
      whose normal is within 30° of AXIS, with the sensors above it;
  without --up, for 3DTK scans: as with --up, their own up (3DTK's y, z once converted);
  without --up otherwise: the plane that best explains a floor: the sensors 0.2-3 m above it, at
      most 5 % of the cloud more than 10 cm below it, and the other large planes perpendicular to
      it (walls) or parallel above it (table tops, ceiling); ranked by its points plus those of
      parallel planes 0.3-1.3 m above it, times the share of the other planes' points that fit,
      times 1 - (share of the cloud below it) / 5 %.  In a bare corridor a wall can fit as well as
      the floor: check the printed choice, or give --up.
  Without --level the clouds' frame is the world: the floor must already be z = 0 (the 2D grid's
  floor_z), e.g. a 3DTK scan's floor is at minus the sensor height until levelled.

Units: --units for all files; else a 3DTK scan is cm and the rest metres.  A cloud more than 1 km
across in metres is refused (it was read in the wrong units).
"""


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
    p.add_argument("--units", choices=("mm", "cm", "m"), default=None,
                   help="units of the files (default: cm for 3DTK scans, m for the others)")
    p.add_argument("--poses", metavar="FILE", help="a trajectory file: one pose per cloud (see above)")
    p.add_argument("--level", action="store_true",
                   help="find the floor (see above) and move all clouds so that it is z = 0 and level")
    p.add_argument("--up", metavar="AXIS", default=None,
                   help="with --level: the direction that is up in the clouds' frame (z, -y, x, ... or X,Y,Z; "
                        "cameras: -y); the floor is then the largest plane within 30° of it")
    p.add_argument("--robot-size", type=float, default=0.5, help="robot height for the 2D grid (m)")
    p.add_argument("--set", action="append", default=[], metavar="SVC.FIELD=VALUE", help="supervisor override")
    p.add_argument("--lcm-url", help="LCM URL (default: a private port on this host, ttl=0)")
    return p


PER_CLOUD = {"--origin": 3, "--pose": 6}
FLAGS = {"--level"}


def split_clouds(tokens: list[str]) -> tuple[list[dict], list[str]]:
    """Clouds with their own --origin/--pose (given after the cloud's name, or before any cloud for
    all of them), and the remaining options (as OPTION=VALUE, so that a value such as `-y` is not
    taken for an option)."""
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
            if not eq and tok not in FLAGS and k + 1 < len(tokens):
                rest.append(f"{tok}={tokens[k + 1]}")
                k += 1
            else:
                rest.append(tok)
        else:
            clouds.append({"path": tok})
        k += 1
    for c in clouds:
        for key, v in defaults.items():
            c.setdefault(key, v)
    return clouds, rest


def _option_help(options: argparse.ArgumentParser) -> str:
    """The option list of `options`, without its usage lines."""
    text = options.format_help()
    start = text.find("options:")
    return text[start:] if start >= 0 else text


def register(sub) -> None:
    options = option_parser()
    p = sub.add_parser(
        "import", help="map recorded point clouds (PCD, PLY, XYZ, 3DTK scans)",
        usage="tiltmap import CLOUD|FOLDER [--origin X,Y,Z] [--pose X,Y,Z,ROLL,PITCH,YAW] [CLOUD ...] --out DIR "
              "[--poses FILE] [--level [--up AXIS]] [options]",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=DESCRIPTION + "\n" + _option_help(options))
    p.add_argument("items", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    p.set_defaults(func=main)


def expand_folders(specs: list[dict]) -> list[dict]:
    """A folder becomes its clouds (cloud_io.cloud_files_in), each with the folder's options."""
    from ..cloud_io import cloud_files_in
    out = []
    for spec in specs:
        path = Path(spec["path"])
        if path.is_dir():
            out += [dict(spec, path=str(f)) for f in cloud_files_in(path)]
        else:
            out.append(spec)
    return out


def main(args: argparse.Namespace) -> int:
    from .. import pipeline
    from ..cloud_import import (UNITS, PoseFileError, cloud_messages, declared_up, fused_attributes,
                                level_clouds, match_poses, parse_up, pose_matrix, prepare_cloud, read_poses)
    from ..cloud_io import CloudError, read_cloud

    try:
        specs, rest = split_clouds(args.items)
    except argparse.ArgumentTypeError as e:
        print(f"tiltmap import: {e}", file=sys.stderr)
        return 2
    args = option_parser().parse_args(rest)

    def say(text: str) -> None:
        print(f"tiltmap import: {text}", file=sys.stderr)

    try:
        if not specs:
            raise ValueError("no cloud given")
        up = parse_up(args.up) if args.up is not None else None
        if up is not None and not args.level:
            raise ValueError("--up says where up is for --level; give --level too")
        specs = expand_folders(specs)
        from_file = None
        if args.poses:
            from_file = match_poses(read_poses(args.poses), [s["path"] for s in specs], args.poses)
        # what each file gave is printed once all are read: a bad file is then the only line
        clouds, units_used, ups, rotations, notes = [], [], [], [], []
        for k, spec in enumerate(specs):
            path = spec["path"]
            cloud = read_cloud(path, units=args.units)
            if not len(cloud.points):
                raise ValueError(f"{path}: no valid points ({cloud.dropped['nan']} NaN and "
                                 f"{cloud.dropped['invalid_beams']} invalid beams dropped)")
            units = args.units or cloud.units or "m"
            if "pose" in spec:
                pose, pose_from = spec["pose"], "--pose"
            elif from_file is not None:
                pose, pose_from = (from_file[k].rotation, from_file[k].translation), f"{args.poses}:{from_file[k].line}"
            elif cloud.pose is not None:
                pose, pose_from = (cloud.pose[0], cloud.pose[1] * UNITS[units]), "its .pose file"
            else:
                pose, pose_from = None, "none"
            world = prepare_cloud(Path(path).name, cloud.points, cloud.origin, units=units, origin=spec.get("origin"),
                                  pose=pose, min_range=args.min_range, max_range=args.max_range,
                                  attrs=cloud.attrs, source=path)
            if not len(world.points):
                raise ValueError(f"{path}: no points left (the range gates --min-range/--max-range dropped all "
                                 f"{len(cloud.points)})")
            gated = len(cloud.points) - len(world.points)
            o = world.origin
            notes.append(f"{path}: {len(world.points)} points in {units} (dropped: {cloud.dropped['nan']} NaN, "
                         f"{cloud.dropped['invalid_beams']} invalid beams, {gated} by the range gates); pose: "
                         f"{pose_from}; sensor at ({o[0]:.2f}, {o[1]:.2f}, {o[2]:.2f}) m")
            clouds.append(world)
            units_used.append(units)
            ups.append(cloud.up)
            rotations.append(np.eye(3) if pose is None else pose_matrix(pose)[0] if len(pose) == 6 else pose[0])
        floor = None
        for line in notes:
            say(line)
        if args.level:
            level_up, up_from = up, "--up"
            if level_up is None and declared_up(ups, rotations) is not None:
                level_up, up_from = declared_up(ups, rotations), "the scans' own up (3DTK's y)"
            floor = level_clouds(clouds, level_up, up_from=up_from)
            for line in floor.report().splitlines():
                say(line)
            for spec, c in zip(specs, clouds):
                say(f"levelled: {Path(spec['path']).name}: sensor at ({c.origin[0]:.2f}, {c.origin[1]:.2f}, "
                    f"{c.origin[2]:.2f}) m")
    except (CloudError, PoseFileError, ValueError) as e:
        say(str(e))
        return 2
    attributes = fused_attributes(clouds)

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
                pipeline.progress_bar(sent / max(total, 1), f"{sent} points", key="import")
                time.sleep(0.01)  # pace the datagrams (200 k points/s) so no receiver's socket buffer overflows
        pipeline.progress_end("import")
        session.timings["insert_s"] = time.monotonic() - t0
        session.check = check

    def check(collected) -> None:
        lost = sent - collected.snapshot.points_inserted
        if lost > 0:
            print(f"tiltmap import: warning: the map server holds {collected.snapshot.points_inserted} of the "
                  f"{sent} points sent ({lost} lost or rejected; see its heartbeat counters)", file=sys.stderr)

    # The planes stage wants the sensor's position (its fan test, and ceilings are above the
    # sensor): the first cloud's, when it stands above the floor (z = 0).
    variables = {"robot_size_mm": str(round(args.robot_size * 1000))}
    first = clouds[0].origin
    if first[2] > 0.05:
        variables.update(robot_x_mm=str(round(first[0] * 1000)), robot_y_mm=str(round(first[1] * 1000)),
                         h0_mm=str(round(first[2] * 1000)))
    params = {"clouds": [c["path"] for c in specs], "units": units_used, "poses": args.poses,
              "level": args.level, "up": None if up is None else [float(v) for v in up],
              "floor": None if floor is None else {"normal_before": [float(v) for v in floor.normal],
                                                   "offset_before_m": float(floor.offset),
                                                   "rule": floor.rule},
              "min_range": args.min_range, "max_range": args.max_range, "robot_size_m": args.robot_size,
              "point_attributes": sorted(attributes)}
    return pipeline.run_session("import", Path(args.out).resolve(), feed, overrides=args.set,
                                variables=variables, only=["mls_map", "planes", "projection2d"],
                                lcm_url=args.lcm_url, params=params, point_attributes=attributes)
