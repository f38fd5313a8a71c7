"""PNG files from numpy arrays, and a tiny bitmap font for legends and labels.

Only numpy and zlib: the pictures a run leaves behind (nav_grid.png, map.png, planes.png,
sections) need no imaging library."""
from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

# ---------------------------------------------------------------------------- the one palette
# The colours of the project's pictures (map.png, planes.png, blocks.ply through render.py) and of
# the live viewer: tools/tiltmap/viewer_server.py sends palette() to every page, and
# tools/viewer/app.js has no colours of its own for these.  RGB, 0..255.
KIND_RGB = {"vertical": (205, 45, 35), "horizontal": (40, 85, 205)}    # blocks by kind
NO_PLANE_RGB = (150, 150, 150)                                        # a block in no plane
# Plane colours, in the order of the planes' ids: distinct hues, none too close to the kind colours.
PLANE_RGB = ((46, 160, 67), (255, 140, 0), (148, 103, 189), (23, 190, 207), (188, 189, 34),
             (227, 119, 194), (140, 86, 75), (31, 119, 180), (214, 39, 40), (255, 215, 0),
             (0, 128, 128), (128, 0, 128), (100, 200, 100), (250, 128, 114), (70, 70, 200),
             (160, 82, 45))
# Nav grid classes 0 unknown, 1 free, 2 obstacle, 3 negative obstacle.  None of them is a block's
# colour, so the grid reads over the blocks in the viewer; there unknown is drawn transparent.
NAV_CLASS_RGB = ((150, 150, 150), (80, 200, 100), (40, 40, 40), (170, 60, 210))
NAV_CLASS_NAMES = ("unknown", "free", "obstacle", "negative")


def palette() -> dict:
    """The palette as the viewer's page receives it (README of tools/viewer: `palette`)."""
    return {"kind": {k: list(v) for k, v in KIND_RGB.items()}, "no_plane": list(NO_PLANE_RGB),
            "planes": [list(c) for c in PLANE_RGB], "nav_classes": [list(c) for c in NAV_CLASS_RGB],
            "nav_class_names": list(NAV_CLASS_NAMES)}


def encode_png(image: np.ndarray) -> bytes:
    """image: (H, W) uint8 grey, (H, W, 3) RGB or (H, W, 4) RGBA."""
    img = np.ascontiguousarray(image, dtype=np.uint8)
    if img.ndim == 2:
        color_type, channels = 0, 1
    elif img.ndim == 3 and img.shape[2] in (3, 4):
        color_type, channels = (2, 3) if img.shape[2] == 3 else (6, 4)
    else:
        raise ValueError(f"png: unsupported image shape {img.shape}")
    h, w = img.shape[:2]
    rows = img.reshape(h, w * channels)
    raw = np.zeros((h, w * channels + 1), dtype=np.uint8)  # filter byte 0 (None) per row
    raw[:, 1:] = rows

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", w, h, 8, color_type, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) +
            chunk(b"IDAT", zlib.compress(raw.tobytes(), 6)) + chunk(b"IEND", b""))


def write_png(path: str | Path, image: np.ndarray) -> None:
    Path(path).write_bytes(encode_png(image))


def read_png(path: str | Path) -> np.ndarray:
    """Reads the 8-bit, non-interlaced PNGs (grey/RGB/RGBA) that encode_png and Chromium write."""
    data = Path(path).read_bytes()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{path}: not a PNG file")
    pos, idat, header = 8, b"", None
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos:pos + 4])
        kind, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
        pos += 12 + n
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        elif kind == b"IEND":
            break
    if header is None:
        raise ValueError(f"{path}: no IHDR chunk")
    w, h, depth, color_type, _, _, interlace = header
    channels = {0: 1, 2: 3, 6: 4, 4: 2}.get(color_type)
    if depth != 8 or channels is None or interlace:
        raise ValueError(f"{path}: unsupported PNG (depth {depth}, colour type {color_type}, interlace {interlace})")
    raw = np.frombuffer(zlib.decompress(idat), dtype=np.uint8).reshape(h, w * channels + 1)
    out = np.zeros((h, w * channels), dtype=np.int32)
    bpp = channels
    for y in range(h):
        f, line = raw[y, 0], raw[y, 1:].astype(np.int32)
        prev = out[y - 1] if y else np.zeros(w * channels, dtype=np.int32)
        if f == 0:
            out[y] = line
        elif f == 2:
            out[y] = (line + prev) & 255
        else:  # Sub, Average, Paeth depend on the left neighbour: byte by byte
            cur = np.zeros(w * channels, dtype=np.int32)
            for x in range(w * channels):
                a = cur[x - bpp] if x >= bpp else 0
                b = prev[x]
                c = prev[x - bpp] if x >= bpp else 0
                if f == 1:
                    pred = a
                elif f == 3:
                    pred = (a + b) // 2
                else:
                    p = a + b - c
                    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                    pred = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                cur[x] = (line[x] + pred) & 255
            out[y] = cur
    img = out.astype(np.uint8).reshape(h, w, channels)
    return img[:, :, 0] if channels == 1 else img


# 5x7 glyphs: 7 rows of 5 pixels per character ('1' = ink); a character not here is blank.
_FONT_ROWS = {
    "A": ["01110", "10001", "10001", "11111", "10001", "10001", "10001"],
    "B": ["11110", "10001", "10001", "11110", "10001", "10001", "11110"],
    "C": ["01110", "10001", "10000", "10000", "10000", "10001", "01110"],
    "D": ["11110", "10001", "10001", "10001", "10001", "10001", "11110"],
    "E": ["11111", "10000", "10000", "11110", "10000", "10000", "11111"],
    "F": ["11111", "10000", "10000", "11110", "10000", "10000", "10000"],
    "G": ["01110", "10001", "10000", "10111", "10001", "10001", "01111"],
    "H": ["10001", "10001", "10001", "11111", "10001", "10001", "10001"],
    "I": ["01110", "00100", "00100", "00100", "00100", "00100", "01110"],
    "J": ["00111", "00010", "00010", "00010", "00010", "10010", "01100"],
    "K": ["10001", "10010", "10100", "11000", "10100", "10010", "10001"],
    "L": ["10000", "10000", "10000", "10000", "10000", "10000", "11111"],
    "M": ["10001", "11011", "10101", "10101", "10001", "10001", "10001"],
    "N": ["10001", "10001", "11001", "10101", "10011", "10001", "10001"],
    "O": ["01110", "10001", "10001", "10001", "10001", "10001", "01110"],
    "P": ["11110", "10001", "10001", "11110", "10000", "10000", "10000"],
    "Q": ["01110", "10001", "10001", "10001", "10101", "10010", "01101"],
    "R": ["11110", "10001", "10001", "11110", "10100", "10010", "10001"],
    "S": ["01111", "10000", "10000", "01110", "00001", "00001", "11110"],
    "T": ["11111", "00100", "00100", "00100", "00100", "00100", "00100"],
    "U": ["10001", "10001", "10001", "10001", "10001", "10001", "01110"],
    "V": ["10001", "10001", "10001", "10001", "10001", "01010", "00100"],
    "W": ["10001", "10001", "10001", "10101", "10101", "10101", "01010"],
    "X": ["10001", "10001", "01010", "00100", "01010", "10001", "10001"],
    "Y": ["10001", "10001", "01010", "00100", "00100", "00100", "00100"],
    "Z": ["11111", "00001", "00010", "00100", "01000", "10000", "11111"],
    "0": ["01110", "10001", "10011", "10101", "11001", "10001", "01110"],
    "1": ["00100", "01100", "00100", "00100", "00100", "00100", "01110"],
    "2": ["01110", "10001", "00001", "00010", "00100", "01000", "11111"],
    "3": ["11111", "00010", "00100", "00010", "00001", "10001", "01110"],
    "4": ["00010", "00110", "01010", "10010", "11111", "00010", "00010"],
    "5": ["11111", "10000", "11110", "00001", "00001", "10001", "01110"],
    "6": ["00110", "01000", "10000", "11110", "10001", "10001", "01110"],
    "7": ["11111", "00001", "00010", "00100", "01000", "01000", "01000"],
    "8": ["01110", "10001", "10001", "01110", "10001", "10001", "01110"],
    "9": ["01110", "10001", "10001", "01111", "00001", "00010", "01100"],
    ".": ["00000", "00000", "00000", "00000", "00000", "01100", "01100"],
    ",": ["00000", "00000", "00000", "00000", "01100", "00100", "01000"],
    ":": ["00000", "01100", "01100", "00000", "01100", "01100", "00000"],
    "-": ["00000", "00000", "00000", "11111", "00000", "00000", "00000"],
    "_": ["00000", "00000", "00000", "00000", "00000", "00000", "11111"],
    "=": ["00000", "00000", "11111", "00000", "11111", "00000", "00000"],
    "/": ["00001", "00010", "00010", "00100", "01000", "01000", "10000"],
    "(": ["00010", "00100", "01000", "01000", "01000", "00100", "00010"],
    ")": ["01000", "00100", "00010", "00010", "00010", "00100", "01000"],
    "%": ["11001", "11010", "00010", "00100", "01000", "01011", "10011"],
    "+": ["00000", "00100", "00100", "11111", "00100", "00100", "00000"],
    "#": ["01010", "11111", "01010", "01010", "01010", "11111", "01010"],
}
GLYPH_W, GLYPH_H = 5, 7


def _glyph(ch: str) -> np.ndarray:
    rows = _FONT_ROWS.get(ch.upper())
    if rows is None:
        return np.zeros((GLYPH_H, GLYPH_W), dtype=bool)
    return np.array([[c == "1" for c in r] for r in rows], dtype=bool)


def draw_text(image: np.ndarray, x: int, y: int, text: str, color=(0, 0, 0), scale: int = 2) -> int:
    """Draws `text` with its top-left corner at (x, y) in place; returns the x after the text.
    Upper case only (lower case is drawn as upper case); unknown characters are blank."""
    h, w = image.shape[:2]
    for ch in text:
        g = np.kron(_glyph(ch), np.ones((scale, scale), dtype=bool))
        y0, x0 = y, x
        y1, x1 = min(h, y0 + g.shape[0]), min(w, x0 + g.shape[1])
        if y0 < h and x0 < w and y1 > max(0, y0) and x1 > max(0, x0):
            sub = g[max(0, -y0):y1 - y0, max(0, -x0):x1 - x0]
            region = image[max(0, y0):y1, max(0, x0):x1]
            region[sub] = color
        x += (GLYPH_W + 1) * scale
    return x


def text_width(text: str, scale: int = 2) -> int:
    return len(text) * (GLYPH_W + 1) * scale


def add_legend(image: np.ndarray, entries: list[tuple[str, tuple[int, int, int]]], scale: int = 2,
               background=(255, 255, 255)) -> np.ndarray:
    """A copy of `image` (RGB) with a legend strip below it: a colour swatch and a name per entry."""
    pad = 4 * scale
    row_h = (GLYPH_H + 3) * scale
    strip = np.empty((pad * 2 + row_h * len(entries), image.shape[1], 3), dtype=np.uint8)
    strip[:] = background
    for k, (name, color) in enumerate(entries):
        y = pad + k * row_h
        strip[y:y + GLYPH_H * scale, pad:pad + GLYPH_H * scale] = color
        draw_text(strip, pad + (GLYPH_H + 3) * scale, y, name, (0, 0, 0), scale)
    return np.concatenate([np.asarray(image, dtype=np.uint8), strip], axis=0)
