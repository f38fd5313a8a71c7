"""3D pictures of an MLS map (map.png, planes.png of docs/design.md §8), in software, numpy only.

Every block is drawn as a box of cell_size × cell_size × max(height, thin) (a horizontal patch is a
thin slab around its mean z, a vertical block spans [z − height, z]) in an orthographic oblique
view.  Only the three faces of a box that can face the camera are drawn (the top and the two sides
towards it); each face is splatted as a grid of samples denser than the pixels and a z-buffer keeps
the nearest sample per pixel, so the picture is exact about occlusion without sorting faces.
Faces are shaded by orientation (top brightest) and edged with a darker line so that cells read.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .planes_io import LABELS as LABEL_NAMES  # plane_t's label code -> name
from .png import GLYPH_H, KIND_RGB, NO_PLANE_RGB, PLANE_RGB, draw_text, text_width, write_png

RED = KIND_RGB["vertical"]           # vertical blocks (docs/design.md §8); the palette is png.py's
BLUE = KIND_RGB["horizontal"]        # horizontal blocks
GREY = NO_PLANE_RGB                  # blocks in no plane
BACKGROUND = (255, 255, 255)
PLANE_PALETTE = list(PLANE_RGB)
# Brightness of the three visible face orientations: top, the side facing ±x, the side facing ±y.
SHADE = np.array([1.0, 0.86, 0.70], dtype=np.float32)
EDGE_SHADE = 0.78
SAMPLE_PX = 0.6              # sample spacing on a face, in pixels (< 1 px: no holes)


class RenderError(ValueError):
    pass


@dataclass
class BlockColumns:
    """The columns of a block list the renderer needs (metres)."""
    cell_size: float
    origin: tuple[float, float]
    i: np.ndarray
    j: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    height: np.ndarray
    kind: np.ndarray          # 0 horizontal, 1 vertical
    plane: np.ndarray | None = None   # plane id per block, −1 none (blocks.csv has it)

    @property
    def n(self) -> int:
        return len(self.z)

    @classmethod
    def of(cls, body) -> "BlockColumns":
        """From an mls_block_list_t, or a BlockColumns as it is."""
        if isinstance(body, BlockColumns):
            return body
        try:
            return cls(float(body.cell_size_m), (float(body.origin_x_m), float(body.origin_y_m)),
                       np.asarray(body.cell_i, np.int64), np.asarray(body.cell_j, np.int64),
                       np.asarray(body.x, np.float64), np.asarray(body.y, np.float64),
                       np.asarray(body.z, np.float64), np.asarray(body.height, np.float64),
                       np.asarray(body.kind, np.int8))
        except AttributeError as e:
            raise RenderError(f"render: not a block list: {e}") from e

    @classmethod
    def from_csv(cls, path: str | Path, cell_size: float | None = None) -> "BlockColumns":
        """blocks.csv of docs/design.md §8: i,j,x,y,z,variance,height,hits,kind,plane."""
        from .mls_io import read_blocks_csv
        try:
            c = read_blocks_csv(path)
        except ValueError as e:      # mls_io.BlocksCsvError (missing columns) or a malformed row
            raise RenderError(str(e)) from e
        i, j, x, y, z, h, kind, plane = (c[k] for k in ("i", "j", "x", "y", "z", "height", "kind", "plane"))
        n = len(i)
        if cell_size is None:
            # Neighbouring cells' means differ by about a cell: the spread of x − i·cs is least
            # at the right cell size; design.md's default first.
            cell_size = 0.05
            if n > 1 and np.ptp(i) > 0:
                for cs in (0.05, 0.025, 0.1, 0.02, 0.04, 0.2):
                    if np.ptp(x - (i + 0.5) * cs) < 2 * cs:
                        cell_size = cs
                        break
        ox = float(np.median(x - (i + 0.5) * cell_size)) if n else 0.0
        oy = float(np.median(y - (j + 0.5) * cell_size)) if n else 0.0
        ox = round(ox / cell_size) * cell_size
        oy = round(oy / cell_size) * cell_size
        return cls(cell_size, (ox, oy), i, j, x, y, z, h, kind, plane)


def plane_ids(planes, nblocks: int) -> np.ndarray:
    """plane id per block (−1 none) from plane_list_t / plane_t objects' inlier_block."""
    out = np.full(nblocks, -1, np.int64)
    items = planes.planes if hasattr(planes, "planes") else planes
    for p in items or []:
        idx = np.asarray(getattr(p, "inlier_block", []), np.int64)
        idx = idx[(idx >= 0) & (idx < nblocks)]
        out[idx] = int(p.id)
    return out


def _plane_label(p) -> str:
    label = p.get("label") if isinstance(p, dict) else getattr(p, "label", None)
    if isinstance(label, (int, np.integer)):
        return LABEL_NAMES.get(int(label), "other")
    return str(label or "other")


def _plane_id(p) -> int:
    return int(p["id"] if isinstance(p, dict) else p.id)


def view_basis(azimuth_deg: float, elevation_deg: float):
    """Orthographic camera: `forward` points from the camera into the scene; screen x = p·right,
    screen y (down) = −p·up."""
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    forward = -np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return forward, right, up


def _faces(cols: BlockColumns, forward: np.ndarray, thin: float):
    """For every block its three camera-facing faces: corner p0 (n,3), edges e1, e2 (n,3) and the
    orientation index (0 top, 1 x side, 2 y side), stacked over blocks."""
    cs = cols.cell_size
    x0 = cols.origin[0] + cols.i * cs
    y0 = cols.origin[1] + cols.j * cs
    vertical = cols.kind == 1
    h = np.maximum(np.where(vertical, cols.height, 0.0), thin)
    top = np.where(vertical, cols.z, cols.z + thin / 2)
    bottom = top - h
    n = cols.n
    zeros = np.zeros(n)
    # top face: at z = top, spanning x and y
    p_top = np.column_stack([x0, y0, top])
    ex = np.column_stack([np.full(n, cs), zeros, zeros])
    ey = np.column_stack([zeros, np.full(n, cs), zeros])
    ez = np.column_stack([zeros, zeros, h])
    # the x side the camera sees: x0 when it looks towards +x, else x0 + cs
    sx = x0 if forward[0] > 0 else x0 + cs
    sy = y0 if forward[1] > 0 else y0 + cs
    p_xs = np.column_stack([sx, y0, bottom])
    p_ys = np.column_stack([x0, sy, bottom])
    p0 = np.concatenate([p_top, p_xs, p_ys])
    e1 = np.concatenate([ex, ey, ex])
    e2 = np.concatenate([ey, ez, ez])
    orient = np.repeat(np.arange(3, dtype=np.int8), n)
    block = np.tile(np.arange(n), 3)
    return p0, e1, e2, orient, block


def render_image(body, color_by: str = "kind", plane_of_block=None, planes=None,
                 size: tuple[int, int] = (1000, 700), azimuth_deg: float = -125.0,
                 elevation_deg: float = 50.0, clip_z: float | None = None,
                 thin: float | None = None, title: str | None = None, cutaway: bool = True) -> np.ndarray:
    """The picture as an (H, W, 3) uint8 array (legend strip included).  See render_map."""
    cols = BlockColumns.of(body)
    if color_by not in ("kind", "plane"):
        raise RenderError(f"render: color_by must be 'kind' or 'plane', not {color_by!r}")
    width, height = size
    keep = np.isfinite(cols.z) & np.isfinite(cols.height)
    if clip_z is not None:
        keep &= (cols.z - np.where(cols.kind == 1, cols.height, 0.0)) <= clip_z
    # colours per block
    if color_by == "kind":
        base = np.where((cols.kind == 1)[:, None], np.array(RED), np.array(BLUE)).astype(np.float32)
        legend = [("vertical", RED), ("horizontal", BLUE)]
    else:
        if plane_of_block is None:
            if planes is not None and not isinstance(planes, (list, tuple)) or (
                    planes and not isinstance(planes[0], dict) and hasattr(planes[0], "inlier_block")):
                plane_of_block = plane_ids(planes, cols.n)
            elif cols.plane is not None:
                plane_of_block = cols.plane
            else:
                plane_of_block = np.full(cols.n, -1)
        pob = np.asarray(plane_of_block, np.int64)
        if len(pob) != cols.n:
            raise RenderError(f"render: plane_of_block has {len(pob)} entries for {cols.n} blocks")
        items = planes.planes if hasattr(planes, "planes") else (planes or [])
        ids = sorted({_plane_id(p) for p in items} | set(np.unique(pob[pob >= 0]).tolist()))
        colour_of = {pid: PLANE_PALETTE[k % len(PLANE_PALETTE)] for k, pid in enumerate(ids)}
        base = np.tile(np.array(GREY, np.float32), (cols.n, 1))
        for pid, c in colour_of.items():
            base[pob == pid] = c
        labels = {_plane_id(p): _plane_label(p) for p in items}
        legend = [(f"{pid} {labels.get(pid, 'plane')} ({int((pob == pid).sum())})", colour_of[pid])
                  for pid in ids]
        legend.append((f"no plane ({int((pob < 0).sum())})", GREY))
    canvas = np.empty((height, width, 3), np.uint8)
    canvas[:] = BACKGROUND
    idx = np.flatnonzero(keep)
    if len(idx):
        sub = BlockColumns(cols.cell_size, cols.origin, cols.i[idx], cols.j[idx], cols.x[idx], cols.y[idx],
                           cols.z[idx], cols.height[idx], cols.kind[idx])
        ghost = near_side_walls(sub, view_basis(azimuth_deg, elevation_deg)[0]) if cutaway else None
        _draw(canvas, sub, base[idx], azimuth_deg, elevation_deg,
              thin if thin is not None else cols.cell_size * 0.2, ghost)
    text = title if title is not None else (
        f"{cols.n} blocks, cell {cols.cell_size * 1000:.0f} mm" + (", by plane" if color_by == "plane" else ""))
    draw_text(canvas, 8, 8, text, (0, 0, 0), 2)
    return _with_legend(canvas, legend)


def _with_legend(image: np.ndarray, entries: list[tuple[str, tuple[int, int, int]]],
                 scale: int = 2) -> np.ndarray:
    """The image with a legend strip below: a swatch and a name per entry, in as many columns as
    the width holds (a map with many planes keeps its picture's proportions)."""
    pad, row_h = 4 * scale, (GLYPH_H + 3) * scale
    swatch = GLYPH_H * scale
    col_w = max(text_width(name, scale) for name, _ in entries) + swatch + 3 * scale + 6 * pad
    ncols = max(1, min(len(entries), (image.shape[1] - pad) // col_w))
    nrows = -(-len(entries) // ncols)
    strip = np.empty((2 * pad + nrows * row_h, image.shape[1], 3), np.uint8)
    strip[:] = BACKGROUND
    for k, (name, colour) in enumerate(entries):
        x, y = pad + (k // nrows) * col_w, pad + (k % nrows) * row_h
        strip[y:y + swatch, x:x + swatch] = colour
        draw_text(strip, x + swatch + 3 * scale, y, name, (0, 0, 0), scale)
    return np.concatenate([image, strip], axis=0)


def near_side_walls(cols: BlockColumns, forward: np.ndarray, reach: float = 1.0,
                    floor_band: float = 0.3) -> np.ndarray:
    """Blocks off the floor (vertical ones, and patches above `floor_band` m) with no floor patch
    between them and the camera (within `reach` m along the camera's ground direction): the room's
    walls on the camera's side, which would hide the room.  They are drawn see-through (a cutaway);
    walls and furniture inside the room stay opaque."""
    out = np.zeros(cols.n, bool)
    vertical = np.flatnonzero((cols.kind == 1) | (np.abs(cols.z) >= floor_band))
    floor = (cols.kind == 0) & (np.abs(cols.z) < floor_band)
    if not len(vertical) or not floor.any():
        return out
    towards = -np.asarray(forward[:2], float)
    norm = np.linalg.norm(towards)
    if norm < 1e-6:             # looking straight down: nothing is in front of anything
        return out
    towards /= norm
    i0, j0 = cols.i.min() - 1, cols.j.min() - 1
    ni, nj = cols.i.max() - i0 + 2, cols.j.max() - j0 + 2
    raster = np.zeros((ni, nj), bool)
    raster[cols.i[floor] - i0, cols.j[floor] - j0] = True
    steps = np.arange(1, int(np.ceil(reach / cols.cell_size)) + 1)
    ci = cols.i[vertical][:, None] + np.rint(steps[None, :] * towards[0]).astype(np.int64) - i0
    cj = cols.j[vertical][:, None] + np.rint(steps[None, :] * towards[1]).astype(np.int64) - j0
    inside = (ci >= 0) & (ci < ni) & (cj >= 0) & (cj < nj)
    seen = np.zeros(ci.shape, bool)
    seen[inside] = raster[ci[inside], cj[inside]]
    out[vertical] = ~seen.any(axis=1)
    return out


def _draw(canvas: np.ndarray, cols: BlockColumns, base: np.ndarray, az: float, el: float,
          thin: float, ghost: np.ndarray | None = None, ghost_alpha: float = 0.3,
          margin: int = 30, chunk: int = 3_000_000) -> None:
    height, width = canvas.shape[:2]
    forward, right, up = view_basis(az, el)
    p0, e1, e2, orient, block = _faces(cols, forward, thin)
    proj = np.stack([right, -up], axis=1)            # 3 -> screen (x right, y down), metres
    corners = np.concatenate([p0, p0 + e1, p0 + e2, p0 + e1 + e2]) @ proj
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    top_pad = 30                                   # room for the title
    span = np.maximum(hi - lo, 1e-6)
    scale = min((width - 2 * margin) / span[0], (height - 2 * margin - top_pad) / span[1])
    offset = np.array([margin, margin + top_pad]) + (
        np.array([width - 2 * margin, height - 2 * margin - top_pad]) - span * scale) / 2 - lo * scale
    s0 = p0 @ proj * scale + offset
    s1, s2 = e1 @ proj * scale, e2 @ proj * scale
    d0, d1, d2 = p0 @ forward, e1 @ forward, e2 @ forward
    len1, len2 = np.linalg.norm(s1, axis=1), np.linalg.norm(s2, axis=1)
    n1 = np.ceil(len1 / SAMPLE_PX).astype(np.int64) + 1
    n2 = np.ceil(len2 / SAMPLE_PX).astype(np.int64) + 1
    colour = (base[block] * SHADE[orient][:, None]).astype(np.float32)

    def zbuffer(faces: np.ndarray):
        """Nearest sample per pixel of the given faces: (depth, colour) buffers."""
        zbuf = np.full(height * width, np.inf, np.float32)
        cbuf = np.zeros((height * width, 3), np.float32)
        counts = n1[faces] * n2[faces]
        ends = np.cumsum(counts)
        start = 0
        # faces in batches of about `chunk` samples (bounded memory for big maps)
        while start < len(faces):
            stop = int(np.searchsorted(ends, (ends[start - 1] if start else 0) + chunk, side="right"))
            stop = max(stop, start + 1)
            f = faces[start:stop]
            cnt = counts[start:stop]
            face = np.repeat(f, cnt)
            first = np.repeat(np.cumsum(cnt) - cnt, cnt)
            k = np.arange(len(face)) - first
            a = (k % n1[face]) / (n1[face] - 1)
            b = (k // n1[face]) / (n2[face] - 1)
            px = s0[face, 0] + a * s1[face, 0] + b * s2[face, 0]
            py = s0[face, 1] + a * s1[face, 1] + b * s2[face, 1]
            depth = (d0[face] + a * d1[face] + b * d2[face]).astype(np.float32)
            xi, yi = px.astype(np.int64), py.astype(np.int64)
            ok = (xi >= 0) & (xi < width) & (yi >= 0) & (yi < height)
            # darker edges (about a pixel wide) on faces large enough to show them
            l1, l2 = len1[face], len2[face]
            edge = (((a * l1 < 1.0) | ((1 - a) * l1 < 1.0)) & (l1 > 4)) | \
                   (((b * l2 < 1.0) | ((1 - b) * l2 < 1.0)) & (l2 > 4))
            pix = (yi * width + xi)[ok]
            depth, face, edge = depth[ok], face[ok], edge[ok]
            order = np.lexsort((depth, pix))
            pix, depth, face, edge = pix[order], depth[order], face[order], edge[order]
            nearest = np.r_[True, pix[1:] != pix[:-1]]
            pix, depth, face, edge = pix[nearest], depth[nearest], face[nearest], edge[nearest]
            closer = depth < zbuf[pix]
            pix, face, edge = pix[closer], face[closer], edge[closer]
            zbuf[pix] = depth[closer]
            cbuf[pix] = colour[face] * np.where(edge, EDGE_SHADE, 1.0)[:, None]
            start = stop
        return zbuf, cbuf

    ghost_face = np.zeros(len(block), bool) if ghost is None else ghost[block]
    zbuf, cbuf = zbuffer(np.flatnonzero(~ghost_face))
    flat = canvas.reshape(-1, 3)
    drawn = np.isfinite(zbuf)
    flat[drawn] = np.clip(cbuf[drawn], 0, 255).astype(np.uint8)
    if ghost_face.any():
        gz, gc = zbuffer(np.flatnonzero(ghost_face))
        over = np.isfinite(gz) & (gz < zbuf)
        mixed = ghost_alpha * gc[over] + (1 - ghost_alpha) * flat[over].astype(np.float32)
        flat[over] = np.clip(mixed, 0, 255).astype(np.uint8)


def render_map(body, path: str | Path, color_by: str = "kind", plane_of_block=None, planes=None,
               **options) -> Path:
    """Writes a PNG of the map's blocks in an oblique view (~1000×700 px plus a legend strip).

    body: an mls_block_list_t (or BlockColumns, e.g. BlockColumns.from_csv('blocks.csv')).
    color_by: "kind" (vertical red, horizontal blue) or "plane" (a colour per plane id from
    plane_of_block — one id per block, −1 none — or from the planes' inlier_block lists; planes —
    plane_list_t, plane_t objects or planes.json dicts — give the legend's labels).
    options: size=(w, h), azimuth_deg, elevation_deg, clip_z (m; hide blocks starting above it,
    e.g. a ceiling), thin (m, slab thickness of horizontal patches), title, cutaway (default True:
    the walls on the camera's side, with no floor between them and the camera, are see-through)."""
    image = render_image(body, color_by, plane_of_block, planes, **options)
    path = Path(path)
    write_png(path, image)
    return path
