"""`tiltmap render INPUT --out DIR`: map.png and planes.png (docs/design.md §8) from a map on disk.

INPUT is one of: an lcm log (the last MLS_SNAPSHOT in it, with the PLANES of that snapshot), a
snapshot file (an encoded mls_snapshot_t), a checkpoint (an encoded mls_block_list_t, raw or
zlib-compressed), or a run's blocks.csv (with planes.json beside it for the planes' labels)."""
from __future__ import annotations

import json
import sys
import zlib
from pathlib import Path

from .. import mls_io

LCM_LOG_MAGIC = bytes.fromhex("EDA1DA01")


class InputError(ValueError):
    pass


def load_map(path: str | Path, snapshot_channel: str = "MLS_SNAPSHOT", planes_channel: str = "PLANES"):
    """(blocks, planes, planes_blocks) from any INPUT form: the map; its planes (a plane_list_t, a
    planes.json list or None); the block list those planes are of (the map itself, except in a log
    whose last snapshot's planes were not recorded: then the newest snapshot that has them)."""
    from tiltmap_lcm import mls_block_list_t, mls_snapshot_t, plane_list_t

    from ..render import BlockColumns, RenderError
    from ..snapshot import SnapshotError, decode_snapshot

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    if path.suffix == ".csv":
        try:
            blocks = BlockColumns.from_csv(path)
        except RenderError as e:              # a blocks.csv that does not read: the user's input
            raise InputError(str(e)) from e
        pj = path.with_name("planes.json")
        planes = json.loads(pj.read_text()) if pj.exists() else None
        return blocks, planes, blocks
    data = path.read_bytes()
    if data[:4] == LCM_LOG_MAGIC:
        from ..lcmlog import events
        snaps, plane_msgs = [], {}
        for e in events(path, {snapshot_channel, planes_channel}):
            try:
                if e.channel == snapshot_channel:
                    snaps.append(mls_snapshot_t.decode(e.data))
                else:
                    p = plane_list_t.decode(e.data)
                    plane_msgs[(p.snapshot_seq, p.nblocks)] = p
            except Exception:  # noqa: BLE001 - a bad message in a log is skipped, not fatal
                continue
        if not snaps:
            raise InputError(f"{path}: no {snapshot_channel} message in this log")
        try:
            body = decode_snapshot(snaps[-1])
        except SnapshotError as e:
            raise InputError(f"{path}: last snapshot: {e}") from e
        # planes.png: the newest snapshot whose PLANES are in the log (the last snapshot's planes
        # may not have been published before the log ended)
        for snap in reversed(snaps):
            planes = plane_msgs.get((snap.seq, snap.nblocks))
            if planes is not None:
                try:
                    return body, planes, (body if snap is snaps[-1] else decode_snapshot(snap))
                except SnapshotError:
                    continue
        return body, None, body
    if data[:8] == mls_io.MAGIC:
        body = read_checkpoint(path, data)
        return body, None, body
    # a snapshot file, or a bare block list (raw or zlib)
    for attempt in ("snapshot", "raw", "zlib"):
        try:
            if attempt == "snapshot":
                body = decode_snapshot(mls_snapshot_t.decode(data))
            elif attempt == "raw":
                body = mls_block_list_t.decode(data)
            else:
                body = mls_block_list_t.decode(zlib.decompress(data))
            return body, None, body
        except Exception:  # noqa: BLE001 - try the next form
            continue
    raise InputError(f"{path}: neither an lcm log, a snapshot, a checkpoint nor a blocks.csv")


def read_checkpoint(path: Path, data: bytes):
    """The map server's checkpoint file, by the project's one checkpoint codec (tiltmap.mls_io)."""
    try:
        return mls_io.decode_checkpoint(data)[0]
    except mls_io.CheckpointError as e:
        raise InputError(f"{path}: checkpoint: {e}") from e


def run(args) -> int:
    from ..render import RenderError, render_map

    try:
        blocks, planes, planes_blocks = load_map(args.input)
    except InputError as e:
        print(f"tiltmap render: {e}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    options = {}
    if args.clip_z is not None:
        options["clip_z"] = args.clip_z
    if args.azimuth is not None:
        options["azimuth_deg"] = args.azimuth
    if args.elevation is not None:
        options["elevation_deg"] = args.elevation
    try:
        a = render_map(blocks, out / "map.png", "kind", **options)
        b = render_map(planes_blocks, out / "planes.png", "plane", planes=planes, **options)
    except RenderError as e:
        print(f"tiltmap render: {e}", file=sys.stderr)
        return 2
    print(a)
    print(b)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("render", help="3D pictures map.png and planes.png of a map",
                              description=__doc__)
    p.add_argument("input", help="lcm log, snapshot file, checkpoint or blocks.csv")
    p.add_argument("--out", required=True, help="directory for map.png and planes.png")
    p.add_argument("--clip-z", type=float, default=None, help="hide blocks starting above this height (m)")
    p.add_argument("--azimuth", type=float, default=None, help="view azimuth (deg, default -125)")
    p.add_argument("--elevation", type=float, default=None, help="view elevation (deg, default 50)")
    p.set_defaults(func=run)
