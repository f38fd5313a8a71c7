"""Point clouds from files, for `tiltmap import`: PCD (ascii, binary, binary_compressed), PLY (ascii
and binary), plain XYZ text and 3DTK scans (`scanNNN.3d` with `scanNNN.pose` beside it).  Any of
them may be compressed (`.gz`, `.xz`, `.bz2` after the format's suffix: `scan000.3d.xz`) and is read
without unpacking it on disk.

`read_cloud(path)` returns a `Cloud`: the points (N,3) float64 in the file's own units but in the
project's axes (right-handed; a 3DTK scan is converted from its left-handed frame), the sensor
origin when the file says it, the per-point attributes the file carries (`attrs["rgb"]` uint32
0x00RRGGBB, `attrs["intensity"]` float32, aligned with the points), the cloud's own pose when the
format has one (3DTK), the units the format implies, how many points were dropped and why (NaN
rows of organized clouds, a 3DTK scanner's invalid beams), and which way is up when the format
says so (3DTK: its y axis, +z once converted).

Anything malformed, truncated or self-contradictory (PCD POINTS vs WIDTH×HEIGHT, a row width that is
not what FIELDS/COUNT say, a PLY vertex count that is not the number of rows) raises CloudError
with "FILE:LINE: what is wrong" (or "FILE: ..." when no line applies)."""
from __future__ import annotations

import bz2
import gzip
import lzma
import math
import re
import struct
import zlib
from pathlib import Path
from typing import NamedTuple

import numpy as np


class CloudError(ValueError):
    pass


class Cloud(NamedTuple):
    points: np.ndarray                 # (N,3) float64, file units, project axes; finite rows only
    origin: np.ndarray | None          # (3,) sensor origin in the cloud's frame, file units
    attrs: dict                        # "rgb" -> uint32 (N,), "intensity" -> float32 (N,)
    pose: tuple | None = None          # (R (3,3), t (3,) file units): the cloud's frame in the world
    units: str | None = None           # the units the format implies ("cm" for 3DTK), None: not said
    dropped: dict | None = None        # {"nan": n, "invalid_beams": n}: rows not in `points`
    up: np.ndarray | None = None       # the direction the format says is up (project axes), if any


COMPRESSED = {".gz": gzip.decompress, ".xz": lzma.decompress, ".bz2": bz2.decompress}
FORMATS = (".pcd", ".ply", ".xyz", ".txt", ".csv", ".3d")

_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4",
              ("I", 8): "i8", ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}


def format_suffix(path: str | Path) -> str:
    """The format's suffix, under a compression suffix: scan000.3d.xz -> .3d."""
    path = Path(path)
    suffixes = [s.lower() for s in path.suffixes]
    if suffixes and suffixes[-1] in COMPRESSED:
        suffixes = suffixes[:-1]
    return suffixes[-1] if suffixes else ""


def plain_name(path: str | Path) -> str:
    """The file name without its compression suffix: scan000.3d.xz -> scan000.3d."""
    name = Path(path).name
    for s in COMPRESSED:
        if name.lower().endswith(s):
            return name[: -len(s)]
    return name


def load_bytes(path: str | Path) -> bytes:
    """The file's bytes, decompressed when its name ends in .gz, .xz or .bz2."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise CloudError(f"{path}: cannot read: {e.strerror or e}") from e
    unpack = COMPRESSED.get(path.suffix.lower())
    if unpack is None:
        return data
    try:
        return unpack(data)
    except (OSError, EOFError, lzma.LZMAError, zlib.error, ValueError) as e:
        raise CloudError(f"{path}: cannot decompress ({path.suffix}): {e} (file cut short?)") from e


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


# ------------------------------------------------------------------------ ASCII tables
def _text_rows(path: Path, text: str, first_line: int):
    """The non-blank lines of `text` (whose first line is line `first_line` of the file): their
    line numbers and token counts."""
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    counts = np.fromiter((len(line.split()) for line in lines), dtype=np.int64, count=len(lines))
    numbers = np.arange(first_line, first_line + len(lines))
    keep = counts > 0
    return [line for line, k in zip(lines, keep) if k], numbers[keep], counts[keep]


def _parse_table(path: Path, lines: list[str], numbers: np.ndarray, width: int) -> np.ndarray:
    """The rows (each exactly `width` numbers, already checked) as one float64 table; a token that
    is not a number is reported with its line."""
    try:
        return np.array(" ".join(lines).split(), dtype=np.float64).reshape(len(lines), width)
    except ValueError:
        for line, k in zip(lines, numbers):
            for tok in line.split():
                try:
                    float(tok)
                except ValueError:
                    raise CloudError(f"{path}:{k}: bad number {tok!r}") from None
        raise


def _rgb_from_float_bits(values: np.ndarray) -> np.ndarray:
    """PCL's packed rgb: the uint32 0x00RRGGBB bits stored in a float32 field."""
    return np.ascontiguousarray(values, dtype=np.float32).view(np.uint32) & np.uint32(0x00FFFFFF)


def _attrs_from_pcd_columns(columns: dict, ftypes: dict) -> dict:
    attrs = {}
    for name in ("rgb", "rgba"):
        if name in columns and "rgb" not in attrs:
            col, (t, size) = columns[name], ftypes[name]
            if t == "F" and size == 4:
                attrs["rgb"] = _rgb_from_float_bits(col)
            else:
                attrs["rgb"] = np.asarray(col).astype(np.uint64).astype(np.uint32) & np.uint32(0x00FFFFFF)
    if "intensity" in columns:
        attrs["intensity"] = np.asarray(columns["intensity"], dtype=np.float32)
    return attrs


# ------------------------------------------------------------------------------------ PCD
def read_pcd(path: str | Path, data: bytes | None = None) -> Cloud:
    path = Path(path)
    data = load_bytes(path) if data is None else data
    header: dict[str, list[str]] = {}
    where: dict[str, int] = {}        # the line of each header key, for the messages
    pos, lineno = 0, 0
    while True:
        end = data.find(b"\n", pos)
        if end < 0:
            raise CloudError(f"{path}: PCD header ends before DATA")
        lineno += 1
        line = data[pos:end].decode("ascii", "replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        header[key.upper()] = values
        where[key.upper()] = lineno
        if key.upper() == "DATA":
            break

    def at(key: str) -> str:
        return f"{path}:{where[key]}" if key in where else f"{path}"

    try:
        fields = header["FIELDS"]
        sizes = [int(s) for s in header["SIZE"]]
        types = [t.upper() for t in header["TYPE"]]
        counts = [int(c) for c in header.get("COUNT", ["1"] * len(fields))]
        mode = header["DATA"][0].lower()
    except (KeyError, ValueError, IndexError) as e:
        raise CloudError(f"{path}: malformed PCD header ({e})") from e
    for key, values in (("SIZE", sizes), ("TYPE", types), ("COUNT", counts)):
        if len(values) != len(fields):
            raise CloudError(f"{at(key)}: {key} has {len(values)} entries, FIELDS has {len(fields)} "
                             "(FIELDS, SIZE, TYPE and COUNT disagree)")
    for axis in "xyz":
        if axis not in fields:
            raise CloudError(f"{at('FIELDS')}: no '{axis}' field")
    try:
        width = int(header["WIDTH"][0]) if "WIDTH" in header else None
        height = int(header["HEIGHT"][0]) if "HEIGHT" in header else 1
        npoints = int(header["POINTS"][0]) if "POINTS" in header else None
    except (ValueError, IndexError) as e:
        raise CloudError(f"{path}: malformed WIDTH, HEIGHT or POINTS ({e})") from e
    if npoints is None:
        if width is None:
            raise CloudError(f"{path}: PCD header has neither POINTS nor WIDTH")
        npoints = width * height
    if npoints < 0 or (width is not None and (width < 0 or height < 0)):
        raise CloudError(f"{at('POINTS')}: negative point count")
    if width is not None and width * height != npoints:
        raise CloudError(f"{at('POINTS')}: POINTS {npoints} but WIDTH x HEIGHT = {width} x {height} = "
                         f"{width * height} (the header contradicts itself)")
    if any(c < 1 for c in counts):
        raise CloudError(f"{at('COUNT')}: COUNT must be at least 1")
    try:
        dtypes = [_PCD_TYPES[(t, s)] for t, s in zip(types, sizes)]
    except KeyError as e:
        raise CloudError(f"{at('TYPE')}: unsupported field type {e}") from e
    ftypes = {f: (t, s) for f, t, s in zip(fields, types, sizes)}
    columns: dict[str, np.ndarray] = {}
    if mode == "ascii":
        text = data[pos:].decode("ascii", "replace")
        lines, numbers, ntok = _text_rows(path, text, lineno + 1)
        row_width = sum(counts)
        if len(lines) > npoints:
            raise CloudError(f"{path}:{numbers[npoints]}: more rows than the header's POINTS {npoints}")
        bad = np.nonzero(ntok != row_width)[0]
        if len(bad):
            k = bad[0]
            raise CloudError(f"{path}:{numbers[k]}: {ntok[k]} values, FIELDS/COUNT say {row_width} per row")
        if len(lines) < npoints:
            after = int(numbers[-1]) + 1 if len(numbers) else lineno + 1
            raise CloudError(f"{path}:{after}: truncated ASCII data ({len(lines)} of {npoints} rows)")
        table = _parse_table(path, lines, numbers, row_width)
        col = 0
        for f, c in zip(fields, counts):
            columns[f] = table[:, col]
            col += c
    elif mode == "binary":
        dt = np.dtype([(f"{f}_{k}", "<" + d, (c,)) for k, (f, d, c) in enumerate(zip(fields, dtypes, counts))])
        need = dt.itemsize * npoints
        if len(data) - pos < need:
            raise CloudError(f"{at('DATA')}: truncated binary data ({len(data) - pos} of {need} bytes)")
        rec = np.frombuffer(data, dtype=dt, count=npoints, offset=pos)
        for k, f in enumerate(fields):
            columns.setdefault(f, rec[f"{f}_{k}"][:, 0])
    elif mode == "binary_compressed":
        if len(data) - pos < 8:
            raise CloudError(f"{at('DATA')}: truncated compressed data")
        csize, usize = struct.unpack("<II", data[pos:pos + 8])
        if len(data) - pos - 8 < csize:
            raise CloudError(f"{at('DATA')}: truncated compressed data ({len(data) - pos - 8} of {csize} bytes)")
        try:
            raw = lzf_decompress(data[pos + 8:pos + 8 + csize], usize)
        except CloudError as e:
            raise CloudError(f"{at('DATA')}: {e}") from e
        # Column-major: all of field 0, then all of field 1, ...
        offset = 0
        for f, d, c, s in zip(fields, dtypes, counts, sizes):
            n = npoints * c * s
            if offset + n > len(raw):
                raise CloudError(f"{at('DATA')}: compressed data shorter than its fields")
            columns.setdefault(f, np.frombuffer(raw, dtype="<" + d, count=npoints * c, offset=offset)
                               .reshape(npoints, c)[:, 0])
            offset += n
    else:
        raise CloudError(f"{at('DATA')}: unknown DATA mode {mode!r}")
    points = np.column_stack([columns["x"], columns["y"], columns["z"]]).astype(np.float64)
    origin = None
    if "VIEWPOINT" in header:
        try:
            vp = [float(v) for v in header["VIEWPOINT"]]
        except ValueError as e:
            raise CloudError(f"{at('VIEWPOINT')}: malformed VIEWPOINT") from e
        if len(vp) != 7:
            raise CloudError(f"{at('VIEWPOINT')}: VIEWPOINT wants 7 numbers (tx ty tz qw qx qy qz)")
        origin = np.array(vp[:3])
    return Cloud(points, origin, _attrs_from_pcd_columns(columns, ftypes))


# ------------------------------------------------------------------------------------ PLY
_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def _colour_byte(values: np.ndarray, dtype: str) -> np.ndarray:
    """A PLY colour channel as 0..255: uchar as is, ushort's high byte, floats in 0..1 scaled."""
    v = np.asarray(values, dtype=np.float64)
    if dtype == "u2":
        v = v / 257.0
    elif dtype.startswith("f") and len(v) and np.nanmax(v) <= 1.0:
        v = v * 255.0
    return np.clip(np.rint(np.nan_to_num(v)), 0, 255).astype(np.uint32)


def _ply_attrs(cols: dict, types: dict) -> dict:
    attrs = {}
    lower = {n.lower(): n for n in cols}
    for prefix in ("", "diffuse_"):
        names = [lower.get(prefix + c) for c in ("red", "green", "blue")]
        if all(names):
            r, g, b = (_colour_byte(cols[n], types[n]) for n in names)
            attrs["rgb"] = (r << 16) | (g << 8) | b
            break
    for name in ("intensity", "scalar_intensity"):
        if name in lower:
            attrs["intensity"] = np.asarray(cols[lower[name]], dtype=np.float32)
            break
    return attrs


def read_ply(path: str | Path, data: bytes | None = None) -> Cloud:
    path = Path(path)
    data = load_bytes(path) if data is None else data
    if not data.startswith(b"ply"):
        raise CloudError(f"{path}:1: not a PLY file")
    end = data.find(b"end_header")
    if end < 0:
        raise CloudError(f"{path}: PLY header has no end_header")
    nl = data.find(b"\n", end)
    body = len(data) if nl < 0 else nl + 1
    lines = data[:end].decode("ascii", "replace").splitlines()
    header_lines = len(lines) + 1  # the end_header line
    fmt = None
    elements: list[tuple[str, int, list]] = []
    for k, line in enumerate(lines, 1):
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "format":
            fmt = parts[1] if len(parts) > 1 else None
        elif parts[0] == "element":
            try:
                elements.append((parts[1], int(parts[2]), []))
            except (IndexError, ValueError):
                raise CloudError(f"{path}:{k}: malformed element line {line.strip()!r}") from None
            if elements[-1][1] < 0:
                raise CloudError(f"{path}:{k}: negative element count")
        elif parts[0] == "property":
            if not elements:
                raise CloudError(f"{path}:{k}: property before any element")
            if len(parts) >= 5 and parts[1] == "list":
                elements[-1][2].append((parts[4], "list", parts[2], parts[3]))
            elif len(parts) >= 3:
                if parts[1] not in _PLY_TYPES:
                    raise CloudError(f"{path}:{k}: unknown PLY type {parts[1]!r}")
                elements[-1][2].append((parts[2], _PLY_TYPES[parts[1]]))
            else:
                raise CloudError(f"{path}:{k}: malformed property line {line.strip()!r}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise CloudError(f"{path}: unsupported PLY format {fmt!r}")
    if not elements or elements[0][0] != "vertex":
        raise CloudError(f"{path}: the first PLY element must be 'vertex'")
    name, count, props = elements[0]
    if any(p[1] == "list" for p in props):
        raise CloudError(f"{path}: list properties on vertices are not supported")
    names = [p[0] for p in props]
    types = {p[0]: p[1] for p in props}
    for axis in "xyz":
        if axis not in names:
            raise CloudError(f"{path}: no vertex property '{axis}'")
    if fmt == "ascii":
        text = data[body:].decode("ascii", "replace")
        rows, numbers, ntok = _text_rows(path, text, header_lines + 1)
        only_vertices = len(elements) == 1
        if only_vertices and len(rows) > count:
            raise CloudError(f"{path}:{numbers[count]}: more rows than the header's vertex count {count}")
        if len(rows) < count:
            after = int(numbers[-1]) + 1 if len(numbers) else header_lines + 1
            raise CloudError(f"{path}:{after}: truncated ASCII vertex data ({len(rows)} of {count} rows)")
        bad = np.nonzero(ntok[:count] != len(props))[0]
        if len(bad):
            k = bad[0]
            raise CloudError(f"{path}:{numbers[k]}: {ntok[k]} values, the vertex element has "
                             f"{len(props)} properties")
        table = _parse_table(path, rows[:count], numbers[:count], len(props))
        cols = {n: table[:, k] for k, n in enumerate(names)}
    else:
        order = "<" if fmt == "binary_little_endian" else ">"
        dt = np.dtype([(n, order + d) for n, d in props])
        need = dt.itemsize * count
        if len(data) - body < need:
            raise CloudError(f"{path}: truncated binary vertex data ({len(data) - body} of {need} bytes)")
        rec = np.frombuffer(data, dtype=dt, count=count, offset=body)
        cols = {n: rec[n] for n in names}
    points = np.column_stack([cols["x"], cols["y"], cols["z"]]).astype(np.float64)
    return Cloud(points, None, _ply_attrs(cols, types))


# ------------------------------------------------------------------------------------ XYZ
def read_xyz(path: str | Path, data: bytes | None = None) -> Cloud:
    """x y z per line (commas or blanks between), `#` comments; further columns ignored."""
    path = Path(path)
    data = load_bytes(path) if data is None else data
    rows = []
    for k, line in enumerate(data.decode("utf-8", "replace").splitlines(), 1):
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
    return Cloud(np.array(rows), None, {})


# ------------------------------------------------------------------------------------ 3DTK
# 3DTK's frame is left-handed: x right, y up, z forward.  The project's is right-handed: x forward,
# y left, z up.  p_project = C · p_3dtk with C below (det C = −1: a change of handedness).
C_3DTK = np.array([[0.0, 0.0, 1.0],
                   [-1.0, 0.0, 0.0],
                   [0.0, 1.0, 0.0]])
# The UOS scanners' invalid-beam gates (3DTK's dat/config.ini: min=48, max=3276, centimetres):
# beams closer than this are the scanner's "no echo" markers (e.g. 10.1 0 0), beams at the
# maximum are max-range readings.  In metres; a config.ini beside the scans overrides them.
UOS_MIN_RANGE_M, UOS_MAX_RANGE_M = 0.48, 32.76
MAX_RANGE_TOLERANCE = 0.001  # a beam within 0.1 % of the maximum is a max-range reading
_3DTK_HEADER = re.compile(r"^\s*\d+\s*x\s*\d+\s*$")  # the "W x H" first line of some uos files


def rx_ry_rz(rx: float, ry: float, rz: float) -> np.ndarray:
    """3DTK's pose rotation R = Rx(rx)·Ry(ry)·Rz(rz), radians, with the usual matrices applied to
    the left-handed coordinates as numbers (3DTK's EulerToMatrix4)."""
    cx, sx, cy, sy, cz, sz = math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry), math.cos(rz), math.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rx @ Ry @ Rz


def pose_from_3dtk(R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A 3DTK pose (world = R·p + t, left-handed) in the project's axes: R' = C·R·C⁻¹, t' = C·t.
    Conjugating by C keeps det R' = +1, so R' is a proper rotation of the right-handed frame, and
    C·(R·p + t) = R'·(C·p) + t' for every p: converting then transforming = transforming then
    converting."""
    Cinv = C_3DTK.T  # C is orthogonal
    return C_3DTK @ R @ Cinv, C_3DTK @ np.asarray(t, dtype=float)


def _three_numbers(path: Path, lineno: int, line: str | None, what: str) -> np.ndarray:
    if line is None:
        raise CloudError(f"{path}:{lineno}: expected {what}, the file ends (a line is missing)")
    parts = line.split()
    if len(parts) != 3:
        raise CloudError(f"{path}:{lineno}: expected {what} (3 numbers), got {line.strip()!r}")
    try:
        values = np.array([float(p) for p in parts])
    except ValueError:
        raise CloudError(f"{path}:{lineno}: bad number in {line.strip()!r} (expected {what})") from None
    if not np.isfinite(values).all():
        raise CloudError(f"{path}:{lineno}: {what} must be finite, got {line.strip()!r}")
    return values


def read_3dtk_pose(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """A 3DTK .pose file: line 1 tx ty tz (the scan's units), line 2 rx ry rz (degrees), in 3DTK's
    left-handed frame.  Returned in the project's axes (pose_from_3dtk), t in the file's units."""
    path = Path(path)
    try:
        text = path.read_text(errors="replace")
    except OSError as e:
        raise CloudError(f"{path}: cannot read: {e.strerror or e}") from e
    lines = text.splitlines()
    t = _three_numbers(path, 1, lines[0] if len(lines) > 0 else None, "tx ty tz")
    r = _three_numbers(path, 2, lines[1] if len(lines) > 1 else None, "rx ry rz in degrees")
    for k, extra in enumerate(lines[2:], 3):
        if extra.strip():
            raise CloudError(f"{path}:{k}: a .pose file has two lines (tx ty tz, rx ry rz), this is a third")
    R = rx_ry_rz(*np.radians(r))
    return pose_from_3dtk(R, t)


def read_3dtk_config(folder: Path, scale: float) -> tuple[float, float]:
    """The invalid-beam gates (min, max range) in the scan's units: config.ini's min= and max= when
    the folder has one (3DTK reads them in the scan's units), else the UOS defaults."""
    lo, hi = UOS_MIN_RANGE_M / scale, UOS_MAX_RANGE_M / scale
    ini = folder / "config.ini"
    if ini.is_file():
        for k, line in enumerate(ini.read_text(errors="replace").splitlines(), 1):
            key, eq, value = line.split("#", 1)[0].partition("=")
            key = key.strip().lower()
            if eq and key in ("min", "max"):
                try:
                    v = float(value)
                except ValueError:
                    raise CloudError(f"{ini}:{k}: {key} wants a number, got {value.strip()!r}") from None
                if key == "min":
                    lo = v
                else:
                    hi = v
    return lo, hi


def pose_path_of(path: str | Path) -> Path:
    """scanNNN.3d[.xz] -> scanNNN.pose beside it."""
    path = Path(path)
    stem = plain_name(path)
    stem = stem[: -len(".3d")] if stem.lower().endswith(".3d") else stem
    return path.with_name(stem + ".pose")


def read_3dtk(path: str | Path, data: bytes | None = None, units: str | None = None) -> Cloud:
    """A 3DTK scan `scanNNN.3d`: ASCII `x y z` per line (further columns ignored), centimetres
    unless told otherwise, 3DTK's left-handed frame with the sensor at (0, 0, 0); its pose from
    `scanNNN.pose` beside it (none when there is no such file).  Points are returned in the
    project's axes, the scan's units; invalid beams (closer than the minimum or at the maximum
    range) are dropped and counted."""
    path = Path(path)
    data = load_bytes(path) if data is None else data
    text = data.decode("ascii", "replace")
    lines, numbers, ntok = _text_rows(path, text, 1)
    if not lines:
        raise CloudError(f"{path}: no points")
    if _3DTK_HEADER.match(lines[0]):
        lines, numbers, ntok = lines[1:], numbers[1:], ntok[1:]
    if not text.rstrip(" \t\r").endswith("\n"):
        # a writer ends every line; a last line without its end is where a copy was cut
        raise CloudError(f"{path}:{numbers[-1]}: the file ends in the middle of a line "
                         f"({lines[-1].strip()!r}): cut short?")
    if not len(lines):
        raise CloudError(f"{path}: no points")
    width = int(ntok[0])
    bad = np.nonzero((ntok < 3) | (ntok != width))[0]
    if len(bad):
        k = bad[0]
        raise CloudError(f"{path}:{numbers[k]}: {ntok[k]} values, expected x y z"
                         + (f" and {width - 3} more as on line {numbers[0]}" if width > 3 else "")
                         + f" ({lines[k].strip()!r})")
    table = _parse_table(path, lines, numbers, width)
    raw = table[:, :3]
    scale = {"mm": 0.001, "cm": 0.01, "m": 1.0}[units or "cm"]
    lo, hi = read_3dtk_config(path.parent, scale)
    r = np.linalg.norm(raw, axis=1)
    valid = (r >= lo) & (r < hi * (1.0 - MAX_RANGE_TOLERANCE))
    finite = np.isfinite(raw).all(axis=1)
    points = raw[valid & finite] @ C_3DTK.T
    pose_file = pose_path_of(path)
    pose = read_3dtk_pose(pose_file) if pose_file.is_file() else None
    return Cloud(points, np.zeros(3), {}, pose, units or "cm",
                 {"invalid_beams": int((~valid & finite).sum()), "nan": int((~finite).sum())},
                 C_3DTK @ np.array([0.0, 1.0, 0.0]))  # 3DTK's y is up


# ------------------------------------------------------------------------------------ any
def cloud_files_in(folder: str | Path) -> list[Path]:
    """The clouds of a folder, in order: its 3DTK scans (scanNNN.3d, optionally compressed) by
    number; a folder without any: every cloud file by name."""
    folder = Path(folder)
    scans = []
    for p in folder.iterdir():
        m = re.fullmatch(r"scan(\d+)\.3d", plain_name(p), flags=re.IGNORECASE)
        if m and p.is_file():
            scans.append((int(m.group(1)), p.name, p))
    if scans:
        numbers = [n for n, _, _ in scans]
        if len(set(numbers)) != len(numbers):
            dup = sorted(n for n in set(numbers) if numbers.count(n) > 1)
            raise CloudError(f"{folder}: scan{dup[0]:03d} is there more than once (plain and compressed?)")
        return [p for _, _, p in sorted(scans)]
    files = sorted(p for p in folder.iterdir() if p.is_file() and format_suffix(p) in FORMATS)
    if not files:
        raise CloudError(f"{folder}: no scanNNN.3d and no cloud file (.pcd, .ply, .xyz, .txt, .csv) in this folder")
    return files


def read_cloud(path: str | Path, units: str | None = None) -> Cloud:
    """Any supported cloud file (see the module docstring).  `units` is what the user said (it
    changes only the 3DTK reader's invalid-beam gates, which are ranges); rows with a NaN or
    infinite coordinate are dropped and counted in `dropped["nan"]`, with their attributes."""
    path = Path(path)
    if not path.exists():
        raise CloudError(f"{path}: no such file")
    if path.is_dir():
        raise CloudError(f"{path}: is a folder (give it to `tiltmap import` to read every scan in it)")
    suffix = format_suffix(path)
    readers = {".pcd": read_pcd, ".ply": read_ply, ".xyz": read_xyz, ".txt": read_xyz, ".csv": read_xyz,
               ".3d": read_3dtk}
    reader = readers.get(suffix)
    if reader is None:
        raise CloudError(f"{path}: unknown cloud format (use .pcd, .ply, .xyz, .txt, .csv or a 3DTK "
                         "scanNNN.3d, optionally .gz/.xz/.bz2 compressed)")
    data = load_bytes(path)
    cloud = reader(path, data, units) if reader is read_3dtk else reader(path, data)
    dropped = dict(cloud.dropped or {})
    finite = np.isfinite(cloud.points).all(axis=1)
    nan = int((~finite).sum())
    dropped["nan"] = dropped.get("nan", 0) + nan
    dropped.setdefault("invalid_beams", 0)
    points, attrs = cloud.points, cloud.attrs
    if nan:
        points = points[finite]
        attrs = {k: v[finite] for k, v in attrs.items()}
    attrs = {k: np.ascontiguousarray(v) for k, v in attrs.items()}
    return cloud._replace(points=points, attrs=attrs, dropped=dropped)


def write_pcd(path: str | Path, points: np.ndarray, origin=None, mode: str = "binary",
              attrs: dict | None = None, height: int = 1) -> None:
    """Writes x y z float32 (ascii or binary), with the sensor origin as VIEWPOINT, and optionally
    `rgb` (PCL's packed float: the 0x00RRGGBB bits in a float32) and `intensity` (float32).
    `height` > 1 writes an organized cloud (WIDTH x HEIGHT = POINTS)."""
    pts = np.asarray(points, dtype=np.float32)
    attrs = attrs or {}
    o = [0.0, 0.0, 0.0] if origin is None else list(map(float, origin))
    names = ["x", "y", "z"]
    cols = [pts[:, 0], pts[:, 1], pts[:, 2]]
    if "rgb" in attrs:
        names.append("rgb")
        cols.append((np.asarray(attrs["rgb"], np.uint32) & np.uint32(0xFFFFFF)).view(np.float32))
    if "intensity" in attrs:
        names.append("intensity")
        cols.append(np.asarray(attrs["intensity"], np.float32))
    k = len(names)
    if len(pts) % height:
        raise ValueError(f"{len(pts)} points do not fill {height} rows")
    head = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
            f"FIELDS {' '.join(names)}\nSIZE {' '.join(['4'] * k)}\nTYPE {' '.join(['F'] * k)}\n"
            f"COUNT {' '.join(['1'] * k)}\nWIDTH {len(pts) // height}\nHEIGHT {height}\n"
            f"VIEWPOINT {o[0]} {o[1]} {o[2]} 1 0 0 0\nPOINTS {len(pts)}\nDATA {mode}\n")
    table = np.column_stack(cols).astype(np.float32) if cols else np.zeros((0, 3), np.float32)
    with open(path, "wb") as f:
        f.write(head.encode())
        if mode == "ascii":
            # %.9g keeps every float32 exact, the packed rgb's denormal floats included
            f.write("".join(" ".join(f"{v:.9g}" for v in row) + "\n" for row in table.tolist()).encode())
        elif mode == "binary":
            f.write(table.astype("<f4").tobytes())
        else:
            raise ValueError(mode)
