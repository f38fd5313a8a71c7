"""./tiltmap section: cuts of the MLS map (docs/design.md §5, §6) as rasters (.npy) and pictures (.png).

  tiltmap section horizontal --z Z            the cells at height Z: occupied, seen empty, unknown
  tiltmap section vertical --from X,Y --to X,Y   a vertical cut along a segment (z up)
  tiltmap section plane --plane ID            a detected plane's blocks projected onto it (a wall's elevation)

The map is the last MLS_SNAPSHOT (and PLANES) of a log (--from-log) or the map server's answer to
an MLS_REQUEST on the bus.  Raster values: 0 unknown, 1 seen empty, 2 occupied."""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

UNKNOWN, EMPTY, OCCUPIED = 0, 1, 2
COLOURS = np.array([(150, 150, 150), (255, 255, 255), (20, 20, 20)], dtype=np.uint8)
NAMES = ("unknown", "seen empty", "occupied")


# ------------------------------------------------------------------------------ the cuts
def _blocks(body):
    n = body.nblocks
    i = np.asarray(body.cell_i[:n], dtype=np.int64) - body.min_i
    j = np.asarray(body.cell_j[:n], dtype=np.int64) - body.min_j
    top = np.asarray(body.z[:n], dtype=float)
    bottom = top - np.asarray(body.height[:n], dtype=float)
    ok = (i >= 0) & (j >= 0) & (i < body.ni) & (j < body.nj) & np.isfinite(top) & np.isfinite(bottom)
    return i[ok], j[ok], top[ok], bottom[ok], np.flatnonzero(ok)


def _observed(body):
    shape = (body.nj, body.ni)
    if body.ncells == body.ni * body.nj and body.ncells:
        return (np.asarray(body.observed_z_min, float).reshape(shape),
                np.asarray(body.observed_z_max, float).reshape(shape))
    return np.full(shape, np.nan), np.full(shape, np.nan)


def horizontal_section(body, z: float, thickness: float | None = None) -> np.ndarray:
    """[j, i] over the map's region: occupied where a block spans z ± thickness/2 (default half a
    cell), seen empty where the observed band holds z, else unknown."""
    half = (thickness if thickness is not None else body.cell_size_m) / 2
    out = np.full((body.nj, body.ni), UNKNOWN, dtype=np.uint8)
    lo, hi = _observed(body)
    with np.errstate(invalid="ignore"):
        out[(lo <= z) & (hi >= z)] = EMPTY
    i, j, top, bottom, _ = _blocks(body)
    hit = (top >= z - half) & (bottom <= z + half)
    out[j[hit], i[hit]] = OCCUPIED
    return out


def vertical_section(body, p0: tuple[float, float], p1: tuple[float, float], z_min: float, z_max: float) -> np.ndarray:
    """[row, u]: samples every cell along p0 -> p1 (columns) and every cell in z (rows, highest z
    first)."""
    cs = body.cell_size_m
    length = math.hypot(p1[0] - p0[0], p1[1] - p0[1])
    nu = max(1, int(math.ceil(length / cs)))
    nz = max(1, int(math.ceil((z_max - z_min) / cs)))
    f = (np.arange(nu) + 0.5) / nu
    xs, ys = p0[0] + f * (p1[0] - p0[0]), p0[1] + f * (p1[1] - p0[1])
    ci = np.floor((xs - body.origin_x_m) / cs).astype(np.int64) - body.min_i
    cj = np.floor((ys - body.origin_y_m) / cs).astype(np.int64) - body.min_j
    inside = (ci >= 0) & (cj >= 0) & (ci < body.ni) & (cj < body.nj)
    zc = z_max - (np.arange(nz) + 0.5) * cs  # row centres, top first
    out = np.full((nz, nu), UNKNOWN, dtype=np.uint8)
    lo, hi = _observed(body)
    for u in np.flatnonzero(inside):
        with np.errstate(invalid="ignore"):
            out[(zc >= lo[cj[u], ci[u]]) & (zc <= hi[cj[u], ci[u]]), u] = EMPTY
    i, j, top, bottom, _ = _blocks(body)
    key = {}
    for k in range(len(i)):
        key.setdefault((int(i[k]), int(j[k])), []).append(k)
    for u in np.flatnonzero(inside):
        for k in key.get((int(ci[u]), int(cj[u])), []):
            out[(zc + cs / 2 >= bottom[k]) & (zc - cs / 2 <= top[k]), u] = OCCUPIED
    return out


def plane_elevation(body, plane) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """[row, u] raster of the plane's inlier blocks projected onto it (u along axis_u, v along
    axis_v, highest v first): occupied where a block lies, else unknown.  Also (min_u, max_u, min_v,
    max_v)."""
    cs = body.cell_size_m
    point, au, av = (np.asarray(v, dtype=float) for v in (plane.point, plane.axis_u, plane.axis_v))
    idx = np.asarray([k for k in plane.inlier_block if 0 <= k < body.nblocks], dtype=np.int64)
    pts = []
    for k in idx:
        top, h = float(body.z[k]), float(body.height[k])
        for z in np.arange(top - h, top + 1e-9, cs / 2) if h > 0 else [top]:
            pts.append((body.x[k], body.y[k], z))
    extent = (plane.min_u, plane.max_u, plane.min_v, plane.max_v)
    nu = max(1, int(math.ceil((plane.max_u - plane.min_u) / cs)) + 1)
    nv = max(1, int(math.ceil((plane.max_v - plane.min_v) / cs)) + 1)
    out = np.full((nv, nu), UNKNOWN, dtype=np.uint8)
    if pts:
        d = np.asarray(pts, dtype=float) - point
        u = np.floor((d @ au - plane.min_u) / cs).astype(np.int64)
        v = np.floor((plane.max_v - d @ av) / cs).astype(np.int64)
        ok = (u >= 0) & (v >= 0) & (u < nu) & (v < nv)
        out[v[ok], u[ok]] = OCCUPIED
    return out, extent


# ------------------------------------------------------------------------------ the map source
def _from_log(path: Path):
    from tiltmap_lcm import mls_snapshot_t, plane_list_t

    from .. import lcmlog
    from ..snapshot import decode_snapshot
    snap = planes = None
    for e in lcmlog.events(path, {"MLS_SNAPSHOT", "PLANES"}):
        try:
            if e.channel == "MLS_SNAPSHOT":
                snap = mls_snapshot_t.decode(e.data)
            else:
                planes = plane_list_t.decode(e.data)
        except Exception:  # noqa: BLE001 - skip what does not decode
            continue
    if snap is None:
        raise RuntimeError(f"no MLS_SNAPSHOT in {path}")
    return decode_snapshot(snap), planes


def _from_bus(url: str, timeout: float, want_planes: bool):
    import lcm
    from tiltmap_lcm import mls_request_t, mls_snapshot_t, plane_list_t

    from ..snapshot import decode_snapshot
    got: dict = {}
    request_id = int(time.time() * 1000) & 0x7FFFFFFF
    lc = lcm.LCM(url)

    def on_snapshot(_c, data):
        m = mls_snapshot_t.decode(data)
        if m.request_id == request_id:
            got["snap"] = m

    def on_planes(_c, data):
        got["planes"] = plane_list_t.decode(data)

    lc.subscribe("MLS_SNAPSHOT", on_snapshot)
    lc.subscribe("PLANES", on_planes)
    req = mls_request_t()
    req.utime, req.request_id, req.sender, req.kind, req.has_region = int(time.time() * 1e6), request_id, \
        "tiltmap section", mls_request_t.SNAPSHOT, False
    lc.publish("MLS_REQUEST", req.encode())
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and ("snap" not in got or (want_planes and "planes" not in got)):
        lc.handle_timeout(100)
    if "snap" not in got:
        raise RuntimeError(f"no MLS_SNAPSHOT answered the request within {timeout:g} s")
    return decode_snapshot(got["snap"]), got.get("planes")


def _pair(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"want X,Y in metres, got {text!r}")
    if not (math.isfinite(x) and math.isfinite(y)):
        raise argparse.ArgumentTypeError("coordinates must be finite")
    return x, y


def _write(out_dir: Path, name: str, raster: np.ndarray, title: str, scale: int) -> None:
    from ..nav_io import legend_picture
    from ..png import write_png
    out_dir.mkdir(parents=True, exist_ok=True)
    np.save(out_dir / f"{name}.npy", raster)
    picture = np.repeat(np.repeat(COLOURS[raster], scale, axis=0), scale, axis=1)
    counts = [int((raster == c).sum()) for c in range(3)]
    entries = [(f"{NAMES[c]} {counts[c]}", tuple(int(v) for v in COLOURS[c])) for c in (2, 1, 0)]
    entries.append((title, (255, 255, 255)))
    write_png(out_dir / f"{name}.png", legend_picture(picture, entries))
    print(out_dir / f"{name}.png")
    print(out_dir / f"{name}.npy")


def _run(args) -> int:
    from ..config import lcm_url
    try:
        if args.from_log:
            body, planes = _from_log(Path(args.from_log))
        else:
            body, planes = _from_bus(args.lcm_url or lcm_url(), args.timeout, args.kind == "plane")
    except Exception as e:  # noqa: BLE001 - any failure to get a map is a clear message
        print(f"tiltmap section: {e}", file=sys.stderr)
        return 1
    out = Path(args.out)
    if args.kind == "horizontal":
        r = horizontal_section(body, args.z, args.thickness)
        _write(out, f"section_h_{args.z:.2f}", r[::-1], f"z {args.z:.2f} m", args.scale)  # north up
    elif args.kind == "vertical":
        r = vertical_section(body, args.start, args.end, args.z_min, args.z_max)
        _write(out, "section_v", r, f"{args.start} to {args.end} z {args.z_min:g}..{args.z_max:g} m", args.scale)
    else:
        if planes is None:
            print("tiltmap section: no PLANES for this map", file=sys.stderr)
            return 1
        match = [p for p in planes.planes if p.id == args.plane]
        if not match:
            print(f"tiltmap section: no plane {args.plane} (ids: {[p.id for p in planes.planes]})", file=sys.stderr)
            return 1
        r, _ = plane_elevation(body, match[0])
        _write(out, f"section_plane_{args.plane}", r, f"plane {args.plane}", args.scale)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("section", help="horizontal / vertical cuts and plane elevations of the MLS map")
    sub = p.add_subparsers(dest="kind", metavar="KIND")

    def common(q):
        q.add_argument("--out", default=".", help="output directory (default: here)")
        q.add_argument("--from-log", metavar="LOG", help="use the last MLS_SNAPSHOT / PLANES of an lcm-logger file")
        q.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the map server")
        q.add_argument("--scale", type=int, default=2, help="pixels per cell")
        q.add_argument("--lcm-url", help="LCM URL (default: $LCM_DEFAULT_URL, ttl=0)")
        q.set_defaults(func=_run)

    h = sub.add_parser("horizontal", help="the cells at one height")
    h.add_argument("--z", type=float, required=True, help="height (m)")
    h.add_argument("--thickness", type=float, help="slab thickness (m, default half a cell either side)")
    common(h)
    v = sub.add_parser("vertical", help="a vertical cut along a segment")
    v.add_argument("--from", dest="start", type=_pair, required=True, metavar="X,Y")
    v.add_argument("--to", dest="end", type=_pair, required=True, metavar="X,Y")
    v.add_argument("--z-min", type=float, default=-1.0)
    v.add_argument("--z-max", type=float, default=3.0)
    common(v)
    e = sub.add_parser("plane", help="a detected plane's blocks projected onto it (a wall's elevation)")
    e.add_argument("--plane", type=int, required=True, help="plane id (PLANES)")
    common(e)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])
