"""The navigation grid's files (docs/design.md §8): nav_grid.gridmap (MRPT's own serialized
COccupancyGridMap2D), nav_grid.pgm + nav_grid.yaml (map-server layout), nav_classes.pgm (0 unknown,
1 free, 2 obstacle, 3 negative obstacle) and nav_grid.png (colours and a legend, via tiltmap.png)."""
from __future__ import annotations

import math
import zlib
from dataclasses import dataclass
import sys
from pathlib import Path

import numpy as np

from .png import add_legend, text_width, write_png

UNKNOWN, FREE, OBSTACLE, NEGATIVE = 0, 1, 2, 3
CLASS_NAMES = ("unknown", "free", "obstacle", "negative obstacle")
# nav_grid_t.status: OK and NO_POSE are grids to use; NO_GROUND and OFF_MAP are all unknown, with the reason
STATUS_OK, STATUS_NO_POSE, STATUS_NO_GROUND, STATUS_OFF_MAP = 0, 1, 2, 3
STATUS_NAMES = ("ok", "no pose", "no ground at the robot", "robot off the map")
CLASS_COLOURS = np.array([(150, 150, 150), (250, 250, 250), (200, 40, 40), (40, 90, 220)], dtype=np.uint8)
# map_server's trinary values: free 254, occupied 0, unknown 205.
PGM_VALUES = np.array([205, 254, 0, 0], dtype=np.uint8)
MAX_BLOB_BYTES = (16 << 20) + 4096


class NavGridError(ValueError):
    pass


@dataclass
class NavGrid:
    """A NAV_GRID message inflated: classes[iy, ix] from (x_min, y_min), y rows upward."""
    classes: np.ndarray          # (height, width) int8
    resolution: float
    x_min: float
    y_min: float
    robot_size: float
    step_height: float
    utime: int
    snapshot_seq: int
    mrpt_gridmap: bytes          # MRPT's serialization, inflated
    status: int = STATUS_OK      # nav_grid_t.STATUS_*
    status_detail: str = ""
    robot_xy: tuple[float, float] | None = None  # the pose the ground was grown from
    ground_z: float = math.nan   # the height the robot stands at
    max_slope_deg: float = math.nan

    @property
    def counts(self) -> list[int]:
        return [int((self.classes == c).sum()) for c in range(4)]

    @property
    def usable(self) -> bool:
        """False for a grid made for a pose where the robot cannot stand (all unknown)."""
        return self.status in (STATUS_OK, STATUS_NO_POSE)

    @property
    def status_name(self) -> str:
        return STATUS_NAMES[self.status]

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        return int(math.floor((x - self.x_min) / self.resolution)), int(math.floor((y - self.y_min) / self.resolution))


def _inflate(blob: bytes, encoding: int) -> bytes:
    if encoding == 0:
        return bytes(blob)
    if encoding != 1:
        raise NavGridError(f"nav_grid: unknown encoding {encoding}")
    d = zlib.decompressobj()
    try:
        out = d.decompress(bytes(blob), MAX_BLOB_BYTES)
    except zlib.error as e:
        raise NavGridError(f"nav_grid: {e}") from e
    if d.unconsumed_tail:
        raise NavGridError("nav_grid: inflated blob larger than the limit")
    return out


def decode_nav_grid(msg) -> NavGrid:
    """Checks a nav_grid_t against its own geometry and inflates both blobs."""
    if msg.width <= 0 or msg.height <= 0 or msg.width * msg.height > (16 << 20):
        raise NavGridError("nav_grid: bad size")
    if not (math.isfinite(msg.resolution_m) and msg.resolution_m > 0):
        raise NavGridError("nav_grid: bad resolution")
    if msg.n_class_bytes != len(msg.classes) or msg.n_mrpt_bytes != len(msg.mrpt_gridmap):
        raise NavGridError("nav_grid: blob sizes disagree with their counts")
    raw = _inflate(msg.classes, msg.encoding)
    if len(raw) != msg.width * msg.height:
        raise NavGridError("nav_grid: class raster size disagrees with width * height")
    classes = np.frombuffer(raw, dtype=np.int8).reshape(msg.height, msg.width).copy()
    if classes.min() < 0 or classes.max() > 3:
        raise NavGridError("nav_grid: class value out of range")
    if not 0 <= msg.status < len(STATUS_NAMES):
        raise NavGridError(f"nav_grid: unknown status {msg.status}")
    pose = (float(msg.robot_x_m), float(msg.robot_y_m))
    return NavGrid(classes, float(msg.resolution_m), float(msg.x_min_m), float(msg.y_min_m),
                   float(msg.robot_size_m), float(msg.step_height_m), int(msg.utime), int(msg.snapshot_seq),
                   _inflate(msg.mrpt_gridmap, msg.encoding), int(msg.status), str(msg.status_detail),
                   pose if all(math.isfinite(v) for v in pose) else None, float(msg.ground_z_m),
                   float(msg.max_slope_deg))


# ------------------------------------------------------------------------------ image writers
def write_pgm(path: str | Path, image: np.ndarray) -> None:
    """Binary PGM (P5, maxval 255), first row on top."""
    image = np.ascontiguousarray(image, dtype=np.uint8)
    h, w = image.shape
    Path(path).write_bytes(f"P5\n{w} {h}\n255\n".encode() + image.tobytes())


def read_pgm(path: str | Path) -> np.ndarray:
    data = Path(path).read_bytes()
    fields, pos = [], 0
    while len(fields) < 4:
        while data[pos:pos + 1].isspace():
            pos += 1
        if data[pos:pos + 1] == b"#":
            pos = data.index(b"\n", pos) + 1
            continue
        end = pos
        while not data[end:end + 1].isspace():
            end += 1
        fields.append(data[pos:end])
        pos = end
    if fields[0] != b"P5":
        raise ValueError("pgm: not a binary PGM")
    w, h = int(fields[1]), int(fields[2])
    return np.frombuffer(data[pos + 1:pos + 1 + w * h], dtype=np.uint8).reshape(h, w)


# ------------------------------------------------------------------------------ the nav_* files
def class_picture(classes: np.ndarray, scale: int = 2) -> np.ndarray:
    """RGB picture of a class raster, north (+y) up."""
    rgb = CLASS_COLOURS[np.clip(classes, 0, 3)][::-1]
    return np.repeat(np.repeat(rgb, scale, axis=0), scale, axis=1)


def legend_picture(picture: np.ndarray, entries: list[tuple[str, tuple[int, int, int]]]) -> np.ndarray:
    """The picture with tiltmap.png's legend strip below, widened so the longest entry fits."""
    need = max(text_width(name) for name, _ in entries) + 40
    if picture.shape[1] < need:
        wide = np.full((picture.shape[0], need, 3), 255, dtype=np.uint8)
        wide[:, :picture.shape[1]] = picture
        picture = wide
    return add_legend(picture, entries)


def write_nav_files(grid: NavGrid, out_dir: str | Path) -> dict[str, Path]:
    """The nav_* files of docs/design.md §8 for one grid; returns name -> path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {k: out / k for k in ("nav_grid.gridmap", "nav_grid.pgm", "nav_grid.yaml", "nav_classes.pgm",
                                  "nav_grid.png")}
    # MRPT's own serialization, as MRPT's CFileInputStream / CFileGZInputStream + archive read it.
    # A projection stage may leave it out (tools/examples/projection_floor.py does): then there is
    # no .gridmap, and the reader who needs one is told so, not handed an empty file.
    if grid.mrpt_gridmap:
        paths["nav_grid.gridmap"].write_bytes(grid.mrpt_gridmap)
    else:
        paths.pop("nav_grid.gridmap").unlink(missing_ok=True)
        print(f"tiltmap: the NAV_GRID carries no MRPT grid (the projection stage left it out): no "
              f"nav_grid.gridmap in {out}; MRPT's planners need the grid from tiltmap-projection2d",
              file=sys.stderr)
    flipped = grid.classes[::-1]  # image rows go down, y goes up: the map-server layout
    write_pgm(paths["nav_grid.pgm"], PGM_VALUES[np.clip(flipped, 0, 3)])
    write_pgm(paths["nav_classes.pgm"], flipped.astype(np.uint8))
    paths["nav_grid.yaml"].write_text(
        "image: nav_grid.pgm\n"
        f"resolution: {grid.resolution:.6f}\n"
        f"origin: [{grid.x_min:.6f}, {grid.y_min:.6f}, 0.0]\n"
        "negate: 0\n"
        "occupied_thresh: 0.65\n"
        "free_thresh: 0.196\n"
        "mode: trinary\n"
        f"# tiltmap: robot_size {grid.robot_size:.3f} m, step_height {grid.step_height:.3f} m, "
        f"snapshot {grid.snapshot_seq}; nav_classes.pgm: 0 unknown, 1 free, 2 obstacle, 3 negative obstacle\n"
        f"# tiltmap: status {grid.status_name}{': ' + grid.status_detail if grid.status_detail else ''}; "
        f"ground {grid.ground_z:.3f} m"
        + (f" at ({grid.robot_xy[0]:.3f}, {grid.robot_xy[1]:.3f})" if grid.robot_xy else "")
        + (f", max_slope {grid.max_slope_deg:.1f} deg" if math.isfinite(grid.max_slope_deg) else "") + "\n")
    counts = grid.counts
    entries = [(f"{CLASS_NAMES[c]} {counts[c]}", tuple(int(v) for v in CLASS_COLOURS[c])) for c in (1, 2, 3, 0)]
    entries.append((f"robot {grid.robot_size:.2f} m step {grid.step_height:.2f} m cell {grid.resolution:.2f} m",
                    (255, 255, 255)))
    if not grid.usable:  # an error grid says so on its picture too
        entries.append((f"no grid: {grid.status_name}", (255, 255, 255)))
    write_png(paths["nav_grid.png"], legend_picture(class_picture(grid.classes), entries))
    return paths


def read_nav_files(out_dir: str | Path) -> dict:
    """The map-server files back (the project's one reader of them): classes[iy, ix] (y up),
    occupancy_pgm, resolution, origin, and robot_size and step_height (m) from the tiltmap line of
    nav_grid.yaml (None in a file without it)."""
    out = Path(out_dir)
    meta, robot = {}, {"robot_size": None, "step_height": None}
    for line in (out / "nav_grid.yaml").read_text().splitlines():
        if line.startswith("# tiltmap:"):
            words = line.replace(",", " ").split()
            for key in robot:
                if key in words:
                    robot[key] = float(words[words.index(key) + 1])
        elif ":" in line and not line.startswith("#"):
            k, v = line.split(":", 1)
            meta[k.strip()] = v.strip()
    origin = [float(v) for v in meta["origin"].strip("[]").split(",")]
    return {"classes": read_pgm(out / "nav_classes.pgm")[::-1].astype(np.int8),
            "occupancy_pgm": read_pgm(out / "nav_grid.pgm")[::-1], "resolution": float(meta["resolution"]),
            "origin": origin, **robot}
