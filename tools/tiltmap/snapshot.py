"""MLS snapshots on the wire (Python side of services/common/tiltmap/snapshot.h):
mls_snapshot_t.payload = zlib(mls_block_list_t)."""
from __future__ import annotations

import math
import zlib

from tiltmap_lcm import mls_block_list_t, mls_snapshot_t

MAX_BODY_BYTES = 64 << 20
MAX_CELLS = 1 << 26


class SnapshotError(ValueError):
    pass


def encode_snapshot(body: mls_block_list_t, envelope: mls_snapshot_t | None = None,
                    compress: bool = True) -> mls_snapshot_t:
    out = envelope or mls_snapshot_t()
    raw = body.encode()
    out.raw_bytes = len(raw)
    out.nblocks = body.nblocks
    out.cell_size_m = body.cell_size_m
    out.encoding = mls_snapshot_t.ZLIB if compress else mls_snapshot_t.RAW
    out.payload = zlib.compress(raw) if compress else raw
    out.nbytes = len(out.payload)
    return out


def decode_snapshot(s: mls_snapshot_t) -> mls_block_list_t:
    if s.nbytes != len(s.payload) or s.nbytes <= 0:
        raise SnapshotError("snapshot: payload size disagrees with nbytes")
    if s.encoding == mls_snapshot_t.ZLIB:
        d = zlib.decompressobj()
        try:
            raw = d.decompress(s.payload, MAX_BODY_BYTES)
        except zlib.error as e:
            raise SnapshotError(f"snapshot: {e}") from e
        if d.unconsumed_tail:
            raise SnapshotError("snapshot: inflated data larger than the limit")
    elif s.encoding == mls_snapshot_t.RAW:
        raw = bytes(s.payload)
    else:
        raise SnapshotError(f"snapshot: unknown encoding {s.encoding}")
    try:
        body = mls_block_list_t.decode(raw)
    except Exception as e:  # noqa: BLE001 - any decode failure is a bad message
        raise SnapshotError(f"snapshot: body does not decode: {e}") from e
    if min(body.nblocks, body.ni, body.nj, body.ncells) < 0:
        raise SnapshotError("snapshot: negative count")
    if not (math.isfinite(body.cell_size_m) and body.cell_size_m > 0):
        raise SnapshotError("snapshot: cell size must be positive")
    if body.ni * body.nj > MAX_CELLS:
        raise SnapshotError(f"snapshot: region larger than {MAX_CELLS} cells")
    return body
