"""`./tiltmap map save|load|export|status`: work on a running map server (services/mls_map).

  save FILE     ask the server for its whole map, write it locally as a checkpoint-format file
  load FILE     send a checkpoint-format file to the server on MLS_LOAD (it replaces its map)
  export DIR    write the server's map (or --from FILE) as DIR/blocks.csv (docs/design.md §8)
  status        the server's heartbeat counters and the map's size
"""
from __future__ import annotations

import argparse
import os
import select
import sys
import time
from pathlib import Path

import lcm

from tiltmap_lcm import error_t, heartbeat_t, mls_request_t, mls_snapshot_t

from .. import mls_io
from ..config import lcm_url as default_lcm_url
from ..snapshot import SnapshotError, decode_snapshot


class MapRequestError(RuntimeError):
    pass


def _request_id() -> int:
    return (time.time_ns() // 1000) ^ (os.getpid() << 40)


def _wait(lc: lcm.LCM, deadline: float) -> None:
    r, _, _ = select.select([lc.fileno()], [], [], max(0.0, deadline - time.monotonic()))
    if r:
        lc.handle()


def request_snapshot(url: str, timeout_s: float = 10.0, region=None, channel_prefix: str = "MLS") -> mls_snapshot_t:
    """The server's map (whole, or region = (min_x, min_y, max_x, max_y) m) as an mls_snapshot_t."""
    lc = lcm.LCM(url)
    rid = _request_id()
    got: dict = {}

    def on_snap(_ch, data):
        m = mls_snapshot_t.decode(data)
        if m.request_id == rid:
            got["snap"] = m

    def on_err(_ch, data):
        e = error_t.decode(data)
        if e.request_id == rid:
            got["err"] = e

    lc.subscribe(f"{channel_prefix}_SNAPSHOT", on_snap)
    lc.subscribe("ERRORS", on_err)
    req = mls_request_t()
    req.utime = time.time_ns() // 1000
    req.request_id = rid
    req.sender = "tiltmap map"
    req.kind = mls_request_t.SNAPSHOT
    if region is not None:
        req.has_region = True
        req.min_x, req.min_y, req.max_x, req.max_y = (float(v) for v in region)
    deadline = time.monotonic() + timeout_s
    next_send = 0.0
    while "snap" not in got and "err" not in got:
        if time.monotonic() > deadline:
            raise MapRequestError(f"no answer from the map server within {timeout_s} s")
        if time.monotonic() >= next_send:  # the request is a datagram: repeat it until answered
            lc.publish(f"{channel_prefix}_REQUEST", req.encode())
            next_send = time.monotonic() + 1.0
        _wait(lc, min(deadline, next_send))
    if "err" in got:
        raise MapRequestError(f"the map server refused: {got['err'].reason}")
    return got["snap"]


def send_load(url: str, path: str | Path, timeout_s: float = 10.0) -> mls_snapshot_t:
    rid = _request_id()
    snap = mls_io.snapshot_of_checkpoint(path, request_id=rid)
    snap.utime = time.time_ns() // 1000
    lc = lcm.LCM(url)
    got: dict = {}
    lc.subscribe("MLS_SNAPSHOT",
                 lambda _c, d: got.setdefault("snap", m) if (m := mls_snapshot_t.decode(d)).request_id == rid else None)
    lc.subscribe("ERRORS",
                 lambda _c, d: got.setdefault("err", e) if (e := error_t.decode(d)).request_id == rid else None)
    lc.publish("MLS_LOAD", snap.encode())
    deadline = time.monotonic() + timeout_s
    while "snap" not in got and "err" not in got:
        if time.monotonic() > deadline:
            raise MapRequestError(f"the map server did not acknowledge the load within {timeout_s} s")
        _wait(lc, deadline)
    if "err" in got:
        raise MapRequestError(f"the map server refused the map: {got['err'].reason}")
    return got["snap"]


def run_save(args) -> int:
    snap = request_snapshot(args.lcm_url or default_lcm_url(), args.timeout)
    body = decode_snapshot(snap)
    mls_io.write_checkpoint(args.file, body, snap.points_inserted, snap.sweep_id)
    print(f"map saved: {body.nblocks} blocks, {snap.points_inserted} points -> {args.file}")
    return 0


def run_load(args) -> int:
    ack = send_load(args.lcm_url or default_lcm_url(), args.file, args.timeout)
    print(f"map loaded by the server: {ack.nblocks} blocks")
    return 0


def run_export(args) -> int:
    if args.from_file:
        body, _ = mls_io.read_checkpoint(args.from_file)
    else:
        body = decode_snapshot(request_snapshot(args.lcm_url or default_lcm_url(), args.timeout))
    out = Path(args.dir) / "blocks.csv"
    n = mls_io.write_blocks_csv(body, out)
    print(f"{n} blocks -> {out}")
    return 0


def run_status(args) -> int:
    lc = lcm.LCM(args.lcm_url or default_lcm_url())
    got: dict = {}

    def on_hb(_c, data):
        hb = heartbeat_t.decode(data)
        if hb.name == args.name:
            got["hb"] = hb

    lc.subscribe("HEARTBEAT", on_hb)
    deadline = time.monotonic() + args.timeout
    while "hb" not in got and time.monotonic() < deadline:
        _wait(lc, deadline)
    if "hb" not in got:
        print(f"no heartbeat from {args.name!r} within {args.timeout} s", file=sys.stderr)
        return 1
    hb = got["hb"]
    print(f"{hb.name} pid {hb.pid} state {hb.state} {hb.detail}".rstrip())
    for name, value in zip(hb.counter_names, hb.counter_values):
        print(f"  {name}: {value}")
    return 0


def _wrap(fn):
    def run(args) -> int:
        try:
            return fn(args)
        except (MapRequestError, mls_io.CheckpointError, SnapshotError, OSError) as e:
            print(f"tiltmap map: {e}", file=sys.stderr)
            return 1
    return run


def register(subparsers) -> None:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--lcm-url", default=None, help="LCM URL (default: $LCM_DEFAULT_URL, ttl=0)")
    common.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the server")
    p = subparsers.add_parser("map", help="save, load, export or inspect the running MLS map",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="map_command", metavar="ACTION")
    s = sub.add_parser("save", parents=[common], help="write the server's map to FILE (checkpoint format)")
    s.add_argument("file")
    s.set_defaults(func=_wrap(run_save))
    s = sub.add_parser("load", parents=[common], help="replace the server's map with FILE (checkpoint format)")
    s.add_argument("file")
    s.set_defaults(func=_wrap(run_load))
    s = sub.add_parser("export", parents=[common], help="write DIR/blocks.csv (docs/design.md §8)")
    s.add_argument("dir")
    s.add_argument("--from", dest="from_file", default=None, help="a checkpoint file instead of the server")
    s.set_defaults(func=_wrap(run_export))
    s = sub.add_parser("status", parents=[common], help="the map server's counters")
    s.add_argument("--name", default="mls_map", help="the server's heartbeat name")
    s.set_defaults(func=_wrap(run_status))
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])
