"""Point clouds from files: PCD (ascii, binary, binary_compressed), PLY (ascii and binary) and
plain XYZ text, for `tiltmap import`.  Every reader returns (points (N,3) float64, origin (3,) or
None) and raises CloudError naming the file and the problem for anything malformed or truncated."""
from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np


class CloudError(ValueError):
    pass


_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4",
              ("I", 8): "i8", ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}


def lzf_decompress(data: bytes, expected: int) -> bytes:
    """LZF (liblzf) decompression, as PCD's binary_compressed uses."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        ctrl = data[i]
        i += 1
        if ctrl < 32:  # literal run of ctrl + 1 bytes
            length = ctrl + 1
            if i + length > n:
                raise CloudError("lzf: literal run past the end of the data")
            out += data[i:i + length]
            i += length
        else:  # back reference
            length = ctrl >> 5
            if length == 7:
                if i >= n:
                    raise CloudError("lzf: truncated back reference")
                length += data[i]
                i += 1
            if i >= n:
                raise CloudError("lzf: truncated back reference")
            ref = len(out) - ((ctrl & 0x1F) << 8) - data[i] - 1
            i += 1
            if ref < 0:
                raise CloudError("lzf: back reference before the start")
            for _ in range(length + 2):  # may overlap itself: byte by byte
                out.append(out[ref])
                ref += 1
        if len(out) > expected:
            raise CloudError("lzf: more data than the header announced")
    if len(out) != expected:
        raise CloudError(f"lzf: {len(out)} bytes decompressed, {expected} expected")
    return bytes(out)


def read_pcd(path: str | Path):
    path = Path(path)
    data = path.read_bytes()
    header: dict[str, list[str]] = {}
    pos = 0
    while True:
        end = data.find(b"\n", pos)
        if end < 0:
            raise CloudError(f"{path}: PCD header ends before DATA")
        line = data[pos:end].decode("ascii", "replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        header[key.upper()] = values
        if key.upper() == "DATA":
            break
    try:
        fields = header["FIELDS"]
        sizes = [int(s) for s in header["SIZE"]]
        types = header["TYPE"]
        counts = [int(c) for c in header.get("COUNT", ["1"] * len(fields))]
        npoints = int(header["POINTS"][0]) if "POINTS" in header else \
            int(header["WIDTH"][0]) * int(header.get("HEIGHT", ["1"])[0])
        mode = header["DATA"][0].lower()
    except (KeyError, ValueError, IndexError) as e:
        raise CloudError(f"{path}: malformed PCD header ({e})") from e
    if not (len(fields) == len(sizes) == len(types) == len(counts)):
        raise CloudError(f"{path}: FIELDS, SIZE, TYPE and COUNT disagree")
    for axis in "xyz":
        if axis not in fields:
            raise CloudError(f"{path}: no '{axis}' field")
    if npoints < 0:
        raise CloudError(f"{path}: negative point count")
    try:
        dtypes = [_PCD_TYPES[(t.upper(), s)] for t, s in zip(types, sizes)]
    except KeyError as e:
        raise CloudError(f"{path}: unsupported field type {e}") from e
    columns = {}
    if mode == "ascii":
        text = data[pos:].decode("ascii", "replace").split("\n")
        rows = [r.split() for r in text if r.strip()]
        width = sum(counts)
        if len(rows) < npoints or any(len(r) < width for r in rows[:npoints]):
            raise CloudError(f"{path}: truncated ASCII data ({len(rows)} of {npoints} rows)")
        try:
            table = np.array([[float(v) for v in r[:width]] for r in rows[:npoints]], dtype=float).reshape(npoints, width)
        except ValueError as e:
            raise CloudError(f"{path}: bad number in ASCII data ({e})") from e
        col = 0
        for f, c in zip(fields, counts):
            columns[f] = table[:, col]
            col += c
    elif mode == "binary":
        dt = np.dtype([(f"{f}_{k}", d, (c,)) for k, (f, d, c) in enumerate(zip(fields, dtypes, counts))])
        need = dt.itemsize * npoints
        if len(data) - pos < need:
            raise CloudError(f"{path}: truncated binary data ({len(data) - pos} of {need} bytes)")
        rec = np.frombuffer(data, dtype=dt, count=npoints, offset=pos)
        for k, f in enumerate(fields):
            columns[f] = rec[f"{f}_{k}"][:, 0].astype(float)
    elif mode == "binary_compressed":
        if len(data) - pos < 8:
            raise CloudError(f"{path}: truncated compressed data")
        csize, usize = struct.unpack("<II", data[pos:pos + 8])
        if len(data) - pos - 8 < csize:
            raise CloudError(f"{path}: truncated compressed data ({len(data) - pos - 8} of {csize} bytes)")
        raw = lzf_decompress(data[pos + 8:pos + 8 + csize], usize)
        # Column-major: all of field 0, then all of field 1, ...
        offset = 0
        for f, d, c, s in zip(fields, dtypes, counts, sizes):
            n = npoints * c * s
            if offset + n > len(raw):
                raise CloudError(f"{path}: compressed data shorter than its fields")
            columns[f] = np.frombuffer(raw, dtype=d, count=npoints * c, offset=offset).reshape(npoints, c)[:, 0].astype(float)
            offset += n
    else:
        raise CloudError(f"{path}: unknown DATA mode {mode!r}")
    points = np.column_stack([columns["x"], columns["y"], columns["z"]])
    origin = None
    if "VIEWPOINT" in header:
        try:
            vp = [float(v) for v in header["VIEWPOINT"]]
        except ValueError as e:
            raise CloudError(f"{path}: malformed VIEWPOINT") from e
        if len(vp) == 7:
            origin = np.array(vp[:3])
    return points, origin


_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def read_ply(path: str | Path):
    path = Path(path)
    data = path.read_bytes()
    if not data.startswith(b"ply"):
        raise CloudError(f"{path}: not a PLY file")
    end = data.find(b"end_header")
    if end < 0:
        raise CloudError(f"{path}: PLY header has no end_header")
    body = data.index(b"\n", end) + 1
    lines = data[:end].decode("ascii", "replace").splitlines()
    fmt = None
    elements: list[tuple[str, int, list]] = []
    for line in lines:
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "format":
            fmt = parts[1]
        elif parts[0] == "element":
            elements.append((parts[1], int(parts[2]), []))
        elif parts[0] == "property":
            if not elements:
                raise CloudError(f"{path}: property before any element")
            if parts[1] == "list":
                elements[-1][2].append((parts[4], "list", parts[2], parts[3]))
            else:
                if parts[1] not in _PLY_TYPES:
                    raise CloudError(f"{path}: unknown PLY type {parts[1]!r}")
                elements[-1][2].append((parts[2], _PLY_TYPES[parts[1]]))
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise CloudError(f"{path}: unsupported PLY format {fmt!r}")
    if not elements or elements[0][0] != "vertex":
        raise CloudError(f"{path}: the first PLY element must be 'vertex'")
    name, count, props = elements[0]
    if any(p[1] == "list" for p in props):
        raise CloudError(f"{path}: list properties on vertices are not supported")
    names = [p[0] for p in props]
    for axis in "xyz":
        if axis not in names:
            raise CloudError(f"{path}: no vertex property '{axis}'")
    if fmt == "ascii":
        rows = data[body:].decode("ascii", "replace").split("\n")
        rows = [r.split() for r in rows if r.strip()][:count]
        if len(rows) < count or any(len(r) < len(props) for r in rows):
            raise CloudError(f"{path}: truncated ASCII vertex data ({len(rows)} of {count})")
        try:
            table = np.array([[float(v) for v in r[:len(props)]] for r in rows])
        except ValueError as e:
            raise CloudError(f"{path}: bad number in vertex data ({e})") from e
        cols = {n: table[:, k] for k, n in enumerate(names)}
    else:
        order = "<" if fmt == "binary_little_endian" else ">"
        dt = np.dtype([(n, order + d) for n, d in props])
        need = dt.itemsize * count
        if len(data) - body < need:
            raise CloudError(f"{path}: truncated binary vertex data ({len(data) - body} of {need} bytes)")
        rec = np.frombuffer(data, dtype=dt, count=count, offset=body)
        cols = {n: rec[n].astype(float) for n in names}
    return np.column_stack([cols["x"], cols["y"], cols["z"]]), None


def read_xyz(path: str | Path):
    path = Path(path)
    rows = []
    for k, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
        line = line.split("#", 1)[0].strip().replace(",", " ")
        if not line:
            continue
        parts = line.split()
        if len(parts) < 3:
            raise CloudError(f"{path}:{k}: expected x y z, got {line!r}")
        try:
            rows.append([float(parts[0]), float(parts[1]), float(parts[2])])
        except ValueError as e:
            raise CloudError(f"{path}:{k}: bad number ({e})") from e
    if not rows:
        raise CloudError(f"{path}: no points")
    return np.array(rows), None


def read_cloud(path: str | Path):
    path = Path(path)
    if not path.exists():
        raise CloudError(f"{path}: no such file")
    suffix = path.suffix.lower()
    reader = {".pcd": read_pcd, ".ply": read_ply, ".xyz": read_xyz, ".txt": read_xyz, ".csv": read_xyz}.get(suffix)
    if reader is None:
        raise CloudError(f"{path}: unknown cloud format (use .pcd, .ply, .xyz or .txt)")
    points, origin = reader(path)
    finite = np.isfinite(points).all(axis=1)
    return points[finite], origin


def write_pcd(path: str | Path, points: np.ndarray, origin=None, mode: str = "binary") -> None:
    """Writes x y z float32 (ascii or binary), with the sensor origin as VIEWPOINT."""
    pts = np.asarray(points, dtype=np.float32)
    o = [0.0, 0.0, 0.0] if origin is None else list(map(float, origin))
    head = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\n"
            f"TYPE F F F\nCOUNT 1 1 1\nWIDTH {len(pts)}\nHEIGHT 1\n"
            f"VIEWPOINT {o[0]} {o[1]} {o[2]} 1 0 0 0\nPOINTS {len(pts)}\nDATA {mode}\n")
    with open(path, "wb") as f:
        f.write(head.encode())
        if mode == "ascii":
            f.write("".join(f"{x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in pts).encode())
        elif mode == "binary":
            f.write(pts.tobytes())
        else:
            raise ValueError(mode)
