"""The MLS map's files and columns (Python side of services/mls_map): snapshots as numpy
columns, blocks.csv (docs/design.md §8), checkpoint files (services/mls_map/checkpoint.h), and POINTS logs
made from synthetic sweeps (tests and benchmarks)."""
from __future__ import annotations

import math
import os
import struct
import zlib
from pathlib import Path

import numpy as np

from tiltmap_lcm import mls_block_list_t, mls_snapshot_t, point_cloud_t

from .snapshot import decode_snapshot, encode_snapshot

MAGIC = b"TMLSCKPT"
VERSION = 1
HEADER = struct.Struct("<8sIIQIIqq")  # magic, version, header bytes, payload bytes, crc32, raw bytes,
#                                       points inserted, sweep id
assert HEADER.size == 48
MAX_BODY_BYTES = 512 << 20


class CheckpointError(ValueError):
    pass


# ----------------------------------------------------------------------------- columns
def columns(body: mls_block_list_t) -> dict[str, np.ndarray]:
    """The body's blocks as numpy columns (i, j, x, y, z, variance, height, hits, kind, flags) and
    the observed bands as (nj, ni) rasters `observed_z_min`/`observed_z_max` (NaN: unexplored)."""
    n = body.nblocks
    out = {
        "i": np.asarray(body.cell_i, dtype=np.int32).reshape(n),
        "j": np.asarray(body.cell_j, dtype=np.int32).reshape(n),
        "x": np.asarray(body.x, dtype=np.float32).reshape(n),
        "y": np.asarray(body.y, dtype=np.float32).reshape(n),
        "z": np.asarray(body.z, dtype=np.float32).reshape(n),
        "variance": np.asarray(body.variance, dtype=np.float32).reshape(n),
        "height": np.asarray(body.height, dtype=np.float32).reshape(n),
        "hits": np.asarray(body.hits, dtype=np.int32).reshape(n),
        "kind": np.asarray(body.kind, dtype=np.int8).reshape(n),
        "flags": np.asarray(body.flags, dtype=np.int8).reshape(n),
    }
    if body.ncells and body.ncells == body.ni * body.nj:
        out["observed_z_min"] = np.asarray(body.observed_z_min, dtype=np.float32).reshape(body.nj, body.ni)
        out["observed_z_max"] = np.asarray(body.observed_z_max, dtype=np.float32).reshape(body.nj, body.ni)
    out["bottom"] = out["z"] - out["height"]
    return out


def decode_columns(snapshot: mls_snapshot_t) -> tuple[mls_block_list_t, dict[str, np.ndarray]]:
    body = decode_snapshot(snapshot)
    return body, columns(body)


# ----------------------------------------------------------------------------- blocks.csv
def write_blocks_csv(body: mls_block_list_t, path: str | Path, plane_of_block=None) -> int:
    """docs/design.md §8: `i,j,x,y,z,variance,height,hits,kind,plane`, metres, kind h/v, plane id or -1.
    z is the top of a vertical block, the mean of a horizontal one (as the body carries it).
    Returns the number of rows."""
    c = columns(body)
    n = len(c["i"])
    plane = np.full(n, -1, dtype=np.int64) if plane_of_block is None else np.asarray(plane_of_block, dtype=np.int64)
    if len(plane) != n:
        raise ValueError(f"plane_of_block has {len(plane)} entries for {n} blocks")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        f.write("i,j,x,y,z,variance,height,hits,kind,plane\n")
        for k in range(n):
            f.write(f"{c['i'][k]},{c['j'][k]},{c['x'][k]:.6f},{c['y'][k]:.6f},{c['z'][k]:.6f},"
                    f"{c['variance'][k]:.9g},{c['height'][k]:.6f},{c['hits'][k]},"
                    f"{'v' if c['kind'][k] == mls_block_list_t.VERTICAL else 'h'},{plane[k]}\n")
    os.replace(tmp, path)
    return n


BLOCKS_CSV_COLUMNS = ("i", "j", "x", "y", "z", "variance", "height", "hits", "kind", "plane")


class BlocksCsvError(ValueError):
    pass


def read_blocks_csv(path: str | Path) -> dict[str, np.ndarray]:
    """blocks.csv (docs/design.md §8), the project's one reader of it, as typed numpy columns: i, j,
    hits, plane (int64, plane -1: none), x, y, z, variance, height (float64; z is the top of a
    vertical block), kind (int8: 1 vertical, 0 horizontal), and bottom = z - height (a horizontal
    block's is its z).  BlocksCsvError names what is missing."""
    path = Path(path)
    with open(path, encoding="ascii") as f:
        header = f.readline().strip().split(",")
    missing = [c for c in BLOCKS_CSV_COLUMNS if c not in header]
    if missing:
        raise BlocksCsvError(f"{path}: blocks.csv without the columns {missing} (its header: {header})")
    data = np.atleast_1d(np.genfromtxt(path, delimiter=",", names=True, dtype=None, encoding="ascii"))
    if data.size == 0 or data.dtype.names is None:
        data = np.zeros(0, dtype=[(c, "f8") for c in BLOCKS_CSV_COLUMNS[:8]] + [("kind", "U1"), ("plane", "i8")])
    try:
        out = {k: np.asarray(data[k], dtype=np.float64) for k in ("x", "y", "z", "variance", "height")}
        for k in ("i", "j", "hits", "plane"):
            out[k] = np.asarray(data[k], dtype=np.int64)
    except ValueError as e:        # a field that is not a number
        raise BlocksCsvError(f"{path}: blocks.csv has a value that is not a number: {e}") from e
    kind = np.char.strip(np.asarray(data["kind"]).astype(str))
    out["kind"] = np.isin(kind, ("v", "1")).astype(np.int8)
    out["bottom"] = out["z"] - out["height"]
    return out


# ----------------------------------------------------------------------------- checkpoints
def encode_checkpoint(body: mls_block_list_t, points_inserted: int = 0, sweep_id: int = -1) -> bytes:
    raw = body.encode()
    payload = zlib.compress(raw)
    header = HEADER.pack(MAGIC, VERSION, HEADER.size, len(payload), zlib.crc32(payload) & 0xFFFFFFFF,
                         len(raw), int(points_inserted), int(sweep_id))
    return header + payload


def decode_checkpoint(data: bytes) -> tuple[mls_block_list_t, dict]:
    """The body and {points_inserted, sweep_id}; CheckpointError naming what is wrong."""
    if len(data) < HEADER.size:
        raise CheckpointError(f"truncated: {len(data)} bytes, shorter than the header")
    magic, version, header, length, crc, raw_bytes, points, sweep = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise CheckpointError("not a tiltmap MLS checkpoint (bad magic)")
    if version != VERSION:
        raise CheckpointError(f"unsupported version {version}")
    if header != HEADER.size:
        raise CheckpointError(f"bad header size {header}")
    payload = data[HEADER.size:]
    if length != len(payload):
        raise CheckpointError(f"truncated or padded: header says {length} payload bytes, file has {len(payload)}")
    if zlib.crc32(payload) & 0xFFFFFFFF != crc:
        raise CheckpointError("CRC mismatch (corrupt file)")
    d = zlib.decompressobj()
    try:
        raw = d.decompress(payload, MAX_BODY_BYTES)
    except zlib.error as e:
        raise CheckpointError(f"payload does not inflate: {e}") from e
    if len(raw) != raw_bytes:
        raise CheckpointError("inflated size disagrees with the header")
    try:
        body = mls_block_list_t.decode(raw)
    except Exception as e:  # noqa: BLE001
        raise CheckpointError(f"body does not decode: {e}") from e
    return body, {"points_inserted": points, "sweep_id": sweep}


def write_checkpoint(path: str | Path, body: mls_block_list_t, points_inserted: int = 0, sweep_id: int = -1) -> None:
    """Atomically: temp file, fsync, rename, fsync of the directory."""
    path = Path(path)
    data = encode_checkpoint(body, points_inserted, sweep_id)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fd = os.open(path.parent if str(path.parent) else ".", os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def read_checkpoint(path: str | Path) -> tuple[mls_block_list_t, dict]:
    return decode_checkpoint(Path(path).read_bytes())


def snapshot_of_checkpoint(path: str | Path, request_id: int = 0) -> mls_snapshot_t:
    """A checkpoint file as an mls_snapshot_t (for MLS_LOAD)."""
    body, meta = read_checkpoint(path)
    env = mls_snapshot_t()
    env.request_id = request_id
    env.seq = 0
    env.sweep_id = meta["sweep_id"]
    env.points_inserted = meta["points_inserted"]
    return encode_snapshot(body, env)


# ----------------------------------------------------------------------------- POINTS from sweeps
def clouds_from_sweep(scans: list[dict], sweep_id: int = 0, t0_utime: int = 1_000_000_000,
                      scan_period_s: float = 0.1, source: str = "synthetic", seq0: int = 0) -> list[point_cloud_t]:
    """point_cloud_t messages of tiltmap.scene.synthetic_sweep scans (exact, one origin per
    beam as the simulator gives it, deduplicated)."""
    out = []
    for k, s in enumerate(scans):
        pts = np.asarray(s["points"], dtype=np.float32)
        org = np.asarray(s["origins"], dtype=np.float32)
        uniq, inverse = np.unique(org, axis=0, return_inverse=True)
        m = point_cloud_t()
        m.utime = t0_utime + int(round((seq0 + k) * scan_period_s * 1e6))
        m.scan_seq = seq0 + k
        m.sweep_id = sweep_id
        m.scan_start_utime = m.utime
        m.ground_truth = True
        m.source = source
        m.npoints = len(pts)
        m.xyz = pts.tolist()
        m.variance = np.asarray(s["variance"], dtype=np.float32).tolist()
        m.dt_s = [0.0] * len(pts)
        m.origin_index = np.asarray(inverse, dtype=np.int32).reshape(-1).tolist()
        m.norigins = len(uniq)
        m.origins = uniq.tolist()
        out.append(m)
    return out


def write_points_log(path: str | Path, clouds: list[point_cloud_t], channel: str = "POINTS",
                     extra: list[tuple[int, str, bytes]] | None = None) -> None:
    """An lcm-logger file of the clouds (timestamps from their utime), plus `extra` events
    (utime, channel, data) merged in time order."""
    import lcm
    events = [(c.utime, channel, c.encode()) for c in clouds] + list(extra or [])
    events.sort(key=lambda e: e[0])
    log = lcm.EventLog(str(path), "w", overwrite=True)
    try:
        for utime, ch, data in events:
            log.write_event(utime, ch, data)
    finally:
        log.close()


def cell_centres(body: mls_block_list_t, i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    cs = body.cell_size_m
    return body.origin_x_m + (np.asarray(i) + 0.5) * cs, body.origin_y_m + (np.asarray(j) + 0.5) * cs


def isfinite_region(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)
