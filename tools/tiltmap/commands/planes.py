"""./tiltmap planes FILE_OR_LOG [--out DIR]: the planes of a saved map, offline (docs/design.md §6, §8).
FILE is a snapshot, a checkpoint (an mls_block_list_t, raw or zlib) or a run's blocks.csv; LOG is
an lcm log with MLS_SNAPSHOTs (the last one, or --snapshot N).  Runs the C++ tiltmap-planes
binary with the stage's own defaults and writes DIR/planes.json."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser("planes", help="find the planes of a saved map (snapshot, checkpoint, "
                                             "blocks.csv or lcm log) and write planes.json",
                              description=__doc__)
    p.add_argument("input", help="snapshot / checkpoint / blocks.csv / lcm log")
    p.add_argument("--out", default=".", help="output directory (default: the current one)")
    p.add_argument("--snapshot", type=int, default=-1,
                   help="in a log: which MLS_SNAPSHOT (0 = first, -1 = last; default -1)")
    p.add_argument("--channel", default="MLS_SNAPSHOT", help="the snapshot channel in a log")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="parameter override, e.g. planes.epsilon=25 (see services/planes/planes.toml)")
    p.set_defaults(func=run)


def run(args) -> int:
    from tiltmap import paths

    binary = paths.binary("tiltmap-planes")
    if not binary.exists():
        print(f"tiltmap planes: {binary} is not built (make setup)", file=sys.stderr)
        return 2
    src = Path(args.input)
    if not src.is_file():
        print(f"tiltmap planes: no such file {src}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    target = out / "planes.json"
    cmd = [str(binary), "--config", str(paths.REPO / "services" / "planes" / "planes.toml"),
           "--offline", str(src), "--out", str(target), "--snapshot_index", str(args.snapshot),
           "--set", f"planes.snapshot_channel={args.channel}"]
    for kv in args.set:
        cmd += ["--set", kv]
    r = subprocess.run(cmd)
    if r.returncode != 0:
        return r.returncode
    planes = json.loads(target.read_text())
    print(f"{target}: {len(planes)} planes")
    return 0
