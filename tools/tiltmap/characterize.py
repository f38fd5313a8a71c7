"""`tiltmap characterize`: the founding thesis' appendix B for a real URG-04LX (or the emulated one).

N scans at each tilt step of the pan-tilt, the unit at rest; per beam the valid count, the mean and
sigma of the range, the error codes seen; the sigma-versus-range curve and the dropout map as PNG;
and a noise model (`noise_model.json`) that devsim loads with `--noise-model FILE`.

The devices are driven straight over their serial ports with the drivers' own codecs
(tiltmap.laser_driver.scip, tiltmap.ptu_driver.protocol), not through the driver processes and
LCM: a characterisation needs every scan of a unit that is known to be at rest, nothing else
running, and no bus; the same code then runs on a real unit's /dev/ttyACM0 and on devsim's
pseudo-terminals.  The statistics (`step_stats`, `summarize`) are the same for scans from the
devices and for a recorded log (`read_breezyslam`), so the real logs in tests/data/real check them.
"""
from __future__ import annotations

import csv
import json
import lzma
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .devsim.physics import NoiseModel
from .scene import FIRST_STEP, FRONT_STEP, LAST_STEP, MAX_RANGE_M

N_CODES = 20                      # values below 20 are error codes (DESIGN §3.1)
N_BEAMS = LAST_STEP - FIRST_STEP + 1
BIN_M = 0.25                      # width of the sigma-versus-range bins
MIN_BEAMS_PER_BIN = 5             # a bin with fewer static beams is not reported
OUTLIER_VARIANCE = 9.0            # a beam whose variance is 9x its bin's median (an edge) is left out
MD_MAX_SCANS = 99                 # the most scans one MD command may ask for (two digits)


class CharacterizeError(Exception):
    """A device that does not answer as it should, or input that cannot be used; the message says
    which and why."""


# ------------------------------------------------------------------------------ statistics
@dataclass
class StepStats:
    """One tilt step: per beam (steps[i]) what N scans of a static unit gave."""
    tilt_deg: float | None        # None: unknown (a log)
    steps: np.ndarray             # (B,) the laser steps
    n_scans: int
    valid: np.ndarray             # (B,) readings of 20 mm or more
    mean_mm: np.ndarray           # (B,) mean of the valid readings, NaN without one
    sigma_mm: np.ndarray          # (B,) their sample standard deviation, NaN with fewer than 2
    codes: np.ndarray             # (B, 20) how often each error code was read
    max_mm: np.ndarray            # (B,) the longest valid reading, 0 without one

    @property
    def errors(self) -> np.ndarray:
        return self.codes.sum(axis=1)


def step_stats(values, steps=None, tilt_deg: float | None = None) -> StepStats:
    """values: (scans, beams) raw readings (mm, error codes < 20) of one tilt step."""
    v = np.asarray(values, dtype=np.int64)
    if v.ndim != 2 or v.shape[0] == 0 or v.shape[1] == 0:
        raise CharacterizeError(f"want scans x beams readings, got shape {v.shape}")
    if steps is None:
        steps = np.arange(FIRST_STEP, FIRST_STEP + v.shape[1])
    steps = np.asarray(steps)
    if len(steps) != v.shape[1]:
        raise CharacterizeError(f"{len(steps)} steps for {v.shape[1]} beams")
    if (v < 0).any():
        raise CharacterizeError("negative readings")
    ok = v >= N_CODES
    n = ok.sum(axis=0)
    vals = np.where(ok, v, 0).astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(n > 0, vals.sum(axis=0) / np.maximum(n, 1), np.nan)
        dev = np.where(ok, vals - mean, 0.0)
        var = np.where(n > 1, (dev ** 2).sum(axis=0) / np.maximum(n - 1, 1), np.nan)
    codes = np.zeros((v.shape[1], N_CODES), dtype=np.int64)
    for c in range(N_CODES):
        codes[:, c] = (v == c).sum(axis=0)
    return StepStats(tilt_deg, steps, v.shape[0], n, mean, np.sqrt(var), codes, np.where(ok, v, 0).max(axis=0))


def _shares(counts: dict[int, int]) -> dict[int, float]:
    total = sum(counts.values())
    return {k: v / total for k, v in sorted(counts.items()) if v} if total else {}


def _code_counts(codes: np.ndarray) -> dict[int, int]:
    return {c: int(codes[..., c].sum()) for c in range(N_CODES) if codes[..., c].sum()}


def sigma_curve(stats: list[StepStats], bin_m: float = BIN_M, min_beams: int = MIN_BEAMS_PER_BIN) -> list[dict]:
    """sigma against range from the static beams: beams binned by their mean range; per bin the
    pooled sigma sqrt(mean variance), beams far off their bin's median (an edge: two surfaces in
    one beam) left out.  Only beams valid in at least half the scans (and 2) count."""
    r, var = [], []
    for s in stats:
        use = (s.valid >= max(2, s.n_scans / 2)) & np.isfinite(s.sigma_mm)
        r.append(s.mean_mm[use] / 1000.0)
        var.append(s.sigma_mm[use] ** 2)
    r, var = np.concatenate(r), np.concatenate(var)
    rows = []
    if not len(r):
        return rows
    idx = np.floor(r / bin_m).astype(int)
    for b in np.unique(idx):
        sel = idx == b
        v = var[sel]
        med = np.median(v)
        keep = v <= OUTLIER_VARIANCE * max(med, 1.0)
        if keep.sum() < min_beams:
            continue
        rows.append({"range_m": float(r[sel][keep].mean()), "sigma_mm": float(math.sqrt(v[keep].mean())),
                     "beams": int(keep.sum()), "outliers": int((~keep).sum()),
                     "lo_m": float(b * bin_m), "hi_m": float((b + 1) * bin_m)})
    return rows


def fit_sigma(rows: list[dict]) -> tuple[float, float] | None:
    """The datasheet's form sigma = max(floor, fraction * range) fitted to the curve: least squares
    of the log ratio, weighted by beams (a grid search: two parameters, a few bins)."""
    if len(rows) < 2:
        return None
    r = np.array([x["range_m"] for x in rows]) * 1000.0
    s = np.array([x["sigma_mm"] for x in rows])
    w = np.array([x["beams"] for x in rows], dtype=float)
    if (s <= 0).any():
        s = np.maximum(s, 0.1)
    floors = np.linspace(0.5, max(2 * s.max(), 1.0), 400)
    fractions = np.linspace(0.0, max(2 * (s / r).max(), 1e-4), 400)
    model = np.maximum(floors[:, None, None], fractions[None, :, None] * r[None, None, :])
    cost = (w * np.log(model / s) ** 2).sum(axis=-1)
    i, j = np.unravel_index(np.argmin(cost), cost.shape)
    return float(floors[i]), float(fractions[j])


def summarize(stats: list[StepStats], static: bool = True) -> dict:
    """Everything the report, the plots' captions and the noise model need.
    - always-invalid beams: no valid reading at any step (the low/high ones: below/above the
      front step 384);
    - on the other beams: code 0 is "nothing measurable in range" (the room's), every other code a
      dropout: dropout rate = those readings / (valid + those readings), and their mix;
    - static (the unit at rest at each step): the sigma-versus-range curve and its fit."""
    if not stats:
        raise CharacterizeError("no scans")
    steps = stats[0].steps
    if any(len(s.steps) != len(steps) or (s.steps != steps).any() for s in stats):
        raise CharacterizeError("the steps differ between tilt steps")
    valid = np.sum([s.valid for s in stats], axis=0)
    codes = np.sum([s.codes for s in stats], axis=0)            # (B, 20)
    dead = valid == 0
    live = ~dead
    live_codes = codes[live]
    nonzero = live_codes[:, 1:].sum()
    n_valid = int(valid[live].sum())
    readings = sum(s.n_scans for s in stats) * len(steps)
    drop_counts = {c: int(live_codes[:, c].sum()) for c in range(1, N_CODES) if live_codes[:, c].sum()}
    ranges = [s.mean_mm[s.valid > 0] for s in stats]
    out = {
        "scans": int(sum(s.n_scans for s in stats)),
        "tilt_steps": [s.tilt_deg for s in stats],
        "scans_per_step": [int(s.n_scans) for s in stats],
        "beams": int(len(steps)),
        "readings": int(readings),
        "valid_readings": int(valid.sum()),
        "code_counts": {str(k): v for k, v in _code_counts(codes).items()},
        "always_invalid": {"count": int(dead.sum()),
                           "low": int((dead & (steps < FRONT_STEP)).sum()),
                           "high": int((dead & (steps >= FRONT_STEP)).sum()),
                           "steps": [int(x) for x in steps[dead]],
                           "codes": {str(k): v for k, v in _code_counts(codes[dead]).items()}},
        "no_return_share": float(live_codes[:, 0].sum() / max(live_codes.sum() + n_valid, 1)),
        "dropout": {"rate": float(nonzero / max(nonzero + n_valid, 1)), "readings": int(nonzero),
                    "codes": {str(k): v for k, v in drop_counts.items()},
                    "shares": {str(k): round(v, 6) for k, v in _shares(drop_counts).items()}},
        "max_range_mm": int(max(s.max_mm.max() for s in stats)),
        "static": static,
    }
    if ranges and any(len(x) for x in ranges):
        out["mean_range_mm"] = {"min": float(np.min(np.concatenate(ranges))),
                                "max": float(np.max(np.concatenate(ranges)))}
    if static:
        rows = sigma_curve(stats)
        out["sigma_curve"] = rows
        fit = fit_sigma(rows)
        out["sigma_fit"] = None if fit is None else {"floor_mm": fit[0], "fraction": fit[1]}
    return out


def noise_model_from(summary: dict, name: str = "characterized") -> NoiseModel:
    """devsim's noise model (physics.NoiseModel) from a summary: the measured sigma (its fit, and
    the table where it was measured), the dropouts and the always-invalid beams.  Without a static
    sigma curve (a log of a moving unit) the datasheet's sigma stays."""
    m = NoiseModel(name=name)
    fit = summary.get("sigma_fit")
    if fit:
        m.sigma_floor_mm, m.sigma_fraction = fit["floor_mm"], fit["fraction"]
        rows = summary.get("sigma_curve") or []
        if len(rows) >= 2:
            m.sigma_table_m = np.array([x["range_m"] for x in rows])
            m.sigma_table_mm = np.array([x["sigma_mm"] for x in rows])
    d = summary["dropout"]
    m.dropout_rate = d["rate"]
    if d["shares"]:
        m.dropout_codes = {int(k): v for k, v in d["shares"].items()}
    a = summary["always_invalid"]
    m.end_low, m.end_high = a["low"], a["high"]
    if a["codes"]:
        m.end_codes = {int(k): v for k, v in _shares({int(k): v for k, v in a["codes"].items()}).items()}
    return m


# ------------------------------------------------------------------------------ a recorded log
def read_breezyslam(path: str | Path) -> np.ndarray:
    """BreezySLAM's URG-04LX logs (exp1.dat, plain or .xz): one scan a line, fields 24 .. 705 the
    682 readings of steps 44 .. 725 (tests/data/real/urg04lx_2d_breezyslam/README.md)."""
    path = Path(path)
    try:
        raw = lzma.decompress(path.read_bytes()) if path.suffix == ".xz" else path.read_bytes()
        text = raw.decode("ascii")
    except (OSError, lzma.LZMAError, UnicodeDecodeError) as e:
        raise CharacterizeError(f"{path}: cannot read: {e}") from e
    scans = []
    for k, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        fields = line.split()
        if len(fields) < 24 + N_BEAMS:
            raise CharacterizeError(f"{path}:{k}: {len(fields)} fields, want at least {24 + N_BEAMS}")
        try:
            scans.append([int(x) for x in fields[24:24 + N_BEAMS]])
        except ValueError:
            raise CharacterizeError(f"{path}:{k}: a reading is not a whole number") from None
    if not scans:
        raise CharacterizeError(f"{path}: no scans")
    return np.array(scans, dtype=np.int64)


# ------------------------------------------------------------------------------ the devices
class LaserPort:
    """The URG-04LX over its serial port, with the laser driver's SCIP codec: SCIP 2.0, PP, then
    MD for a given number of scans."""

    def __init__(self, path: str, baud: int = 115200, timeout_s: float = 0.3):
        import serial
        from tiltmap.laser_driver import scip
        self.scip = scip
        try:
            self.port = serial.Serial(path, baud, timeout=0.02, write_timeout=1.0)
        except (OSError, serial.SerialException) as e:
            raise CharacterizeError(f"laser {path}: cannot open: {e}") from e
        self.path, self.timeout_s = path, timeout_s
        self.splitter = scip.ReplySplitter()
        self.corrupt = 0
        self.info: dict[str, str] = {}

    def read(self) -> bytes:
        try:
            return self.port.read(max(self.port.in_waiting, 1))
        except OSError as e:
            raise CharacterizeError(f"laser {self.path}: read failed: {e}") from e

    def command(self, text: bytes, info: bool = False):
        self.port.write(text + b"\n")
        deadline = time.monotonic() + self.timeout_s
        while time.monotonic() < deadline:
            for block in self.splitter.feed(self.read()):
                if block.split(b"\n", 1)[0] != text:
                    continue                     # a frame of a stream still running, an old reply
                try:
                    return self.scip.parse_reply(block, info=info)
                except self.scip.ScipError as e:
                    raise CharacterizeError(f"laser {self.path}: bad reply to {text!r}: {e}") from None
        raise CharacterizeError(f"laser {self.path}: no reply to {text.decode()} within {self.timeout_s} s "
                                "(is it the URG-04LX? `tiltmap probe` says)")

    def start(self) -> dict:
        self.port.write(b"\n")                   # end whatever partial command the line holds
        time.sleep(0.05)
        self.read()
        rep = self.command(b"SCIP2.0")
        if rep.status not in (b"0", b"0E", b"00"):
            raise CharacterizeError(f"laser {self.path}: SCIP2.0 answered {rep.status!r}")
        self.command(b"QT")
        rep = self.command(b"PP", info=True)
        if rep.status != b"00":
            raise CharacterizeError(f"laser {self.path}: PP answered {rep.status!r}")
        for line in rep.lines:
            key, _, value = line.decode("ascii", "replace").partition(":")
            self.info[key] = value
        return self.info

    def scans(self, n: int, start: int = FIRST_STEP, end: int = LAST_STEP, frame_timeout_s: float = 1.0) -> np.ndarray:
        """n complete scans of steps start..end (MD, at most 99 a command); frames whose sums fail
        are dropped and counted (`corrupt`), and asked for again."""
        out: list[list[int]] = []
        idle_chunks = 0
        while len(out) < n:
            want = min(MD_MAX_SCANS, n - len(out))
            sent = self.scip.scan_request("MD", start, end, 1, 0, want)
            rep = self.command(sent.rstrip(b"\n"))
            if rep.status != b"00":
                raise CharacterizeError(f"laser {self.path}: MD answered {rep.status!r}")
            got_before = len(out)
            last = time.monotonic()
            done = False
            while not done and time.monotonic() - last < frame_timeout_s:
                for block in self.splitter.feed(self.read()):
                    echo = block.split(b"\n", 1)[0]
                    if not self.scip.echo_matches(echo, sent):
                        continue
                    last = time.monotonic()
                    try:
                        rep = self.scip.parse_reply(block)
                        scan = self.scip.decode_scan(rep, 3)
                    except self.scip.ScipError:
                        self.corrupt += 1
                        continue
                    if rep.status != b"99" or len(scan.values) != end - start + 1:
                        self.corrupt += 1
                        continue
                    if len(out) < n:
                        out.append(scan.values)
                    done = scan.remaining == 0
            if len(out) == got_before:
                idle_chunks += 1
                if idle_chunks >= 3:
                    raise CharacterizeError(f"laser {self.path}: no scan frame came within {frame_timeout_s} s "
                                            f"of MD, three times")
            else:
                idle_chunks = 0
        return np.array(out, dtype=np.int64)

    def close(self) -> None:
        try:
            self.port.write(b"QT\n")
            self.port.close()
        except Exception:  # noqa: BLE001 - closing a port that went away: nothing left to do
            pass


class PanTiltPort:
    """The PTU-46 over its serial port, with the PTU driver's protocol module: the tilt's
    resolution and limits, absolute tilt moves waited out by polling the position."""

    def __init__(self, path: str, baud: int = 9600, timeout_s: float = 1.0):
        import serial
        from tiltmap.ptu_driver import protocol
        self.protocol = protocol
        try:
            self.port = serial.Serial(path, baud, timeout=0.02, write_timeout=1.0)
        except (OSError, serial.SerialException) as e:
            raise CharacterizeError(f"pan-tilt {path}: cannot open: {e}") from e
        self.path, self.timeout_s = path, timeout_s
        self.rx = bytearray()
        self.res_deg = {"P": 0.0, "T": 0.0}
        self.limits = {"P": (0, 0), "T": (0, 0)}
        self.start_position = {"P": 0, "T": 0}

    def ask(self, name: str, value: int | None = None):
        self.port.write(self.protocol.command(name, value))
        deadline = time.monotonic() + self.timeout_s
        while time.monotonic() < deadline:
            k = self.rx.find(b"\n")
            if k >= 0:
                line = bytes(self.rx[:k + 1])
                del self.rx[:k + 1]
                try:
                    return self.protocol.parse_reply_line(line)
                except self.protocol.PtuProtocolError:
                    continue                     # an echo line, noise
            try:
                self.rx += self.port.read(max(self.port.in_waiting, 1))
            except OSError as e:
                raise CharacterizeError(f"pan-tilt {self.path}: read failed: {e}") from e
            if len(self.rx) > 4096:
                self.rx.clear()
        raise CharacterizeError(f"pan-tilt {self.path}: no reply to {name}{'' if value is None else value} "
                                f"within {self.timeout_s} s (is it the PTU-46? `tiltmap probe` says)")

    def query(self, name: str, number: bool = False):
        reply = self.ask(name)
        if not reply.ok:
            raise CharacterizeError(f"pan-tilt {self.path}: {name} refused: {reply.text}")
        try:
            return reply.number if number else reply.value
        except self.protocol.PtuProtocolError as e:
            raise CharacterizeError(f"pan-tilt {self.path}: {name}: {e}") from None

    def start(self) -> None:
        version = self.ask("V")
        if not version.ok:
            version = self.ask("V")              # the first may have ended a partial word on the line
        if not version.ok:
            raise CharacterizeError(f"pan-tilt {self.path}: V answered {version.text[:60]!r}")
        for axis in ("P", "T"):
            self.res_deg[axis] = self.query(axis + "R", number=True) / 3600.0
            self.limits[axis] = (self.query(axis + "N"), self.query(axis + "X"))
            self.start_position[axis] = self.query(axis + "P")
            if not self.res_deg[axis] > 0:
                raise CharacterizeError(f"pan-tilt {self.path}: {axis}R gave resolution {self.res_deg[axis]}")

    def steps_of(self, axis: str, deg: float) -> int:
        n = int(round(deg / self.res_deg[axis]))
        lo, hi = self.limits[axis]
        if not lo <= n <= hi:
            name = "tilt" if axis == "T" else "pan"
            raise CharacterizeError(f"{name} {deg:g}° is outside the unit's limits "
                                    f"{lo * self.res_deg[axis]:.2f}..{hi * self.res_deg[axis]:.2f}°")
        return n

    def move(self, axis: str, target: int, timeout_s: float = 30.0, settle_s: float = 0.3) -> None:
        """Absolute move, returns once the axis has read the target twice in a row, plus settle_s
        (the head's own vibration) at rest."""
        reply = self.ask(axis + "P", target)
        if not reply.ok:
            raise CharacterizeError(f"pan-tilt {self.path}: {axis}P{target} refused: {reply.text}")
        deadline = time.monotonic() + timeout_s
        hits = 0
        while hits < 2:
            if time.monotonic() > deadline:
                raise CharacterizeError(f"pan-tilt {self.path}: {axis} did not reach {target} within {timeout_s} s")
            hits = hits + 1 if self.query(axis + "P") == target else 0
            time.sleep(0.05)
        time.sleep(settle_s)

    def close(self, restore: bool = True) -> None:
        try:
            if restore:
                self.move("T", self.start_position["T"], settle_s=0.0)
                self.move("P", self.start_position["P"], settle_s=0.0)
        except CharacterizeError:
            pass
        finally:
            self.port.close()


def tilt_steps(init: float, end: float, inc: float) -> list[float]:
    if not (math.isfinite(init) and math.isfinite(end) and math.isfinite(inc)) or inc <= 0:
        raise CharacterizeError("want finite tilts and --tilt-inc > 0")
    n = int(math.floor(abs(end - init) / inc + 1e-9)) + 1
    sign = 1.0 if end >= init else -1.0
    return [round(init + sign * k * inc, 6) for k in range(n)]


@dataclass
class Run:
    stats: list[StepStats] = field(default_factory=list)
    laser_info: dict = field(default_factory=dict)
    corrupt_frames: int = 0
    seconds: float = 0.0


def characterize_devices(laser_path: str, ptu_path: str | None, tilts: list[float], n_scans: int,
                         pan_deg: float | None = None, laser_baud: int = 115200, ptu_baud: int = 9600,
                         progress=lambda text: None) -> Run:
    """N scans at each tilt, the unit at rest; without a PTU (ptu_path None) one step, tilt unknown."""
    if n_scans < 2:
        raise CharacterizeError("want at least 2 scans a step (a sigma needs two)")
    t0 = time.monotonic()
    run = Run()
    laser = LaserPort(laser_path, laser_baud)
    ptu = None
    try:
        run.laser_info = laser.start()
        try:
            lo, hi = int(run.laser_info.get("AMIN", FIRST_STEP)), int(run.laser_info.get("AMAX", LAST_STEP))
        except ValueError:
            lo, hi = FIRST_STEP, LAST_STEP
        if (lo, hi) != (FIRST_STEP, LAST_STEP):
            raise CharacterizeError(f"laser {laser_path}: steps {lo}..{hi}, not the URG-04LX's "
                                    f"{FIRST_STEP}..{LAST_STEP}")
        if ptu_path:
            ptu = PanTiltPort(ptu_path, ptu_baud)
            ptu.start()
            if pan_deg is not None:
                ptu.move("P", ptu.steps_of("P", pan_deg))
            targets = [ptu.steps_of("T", t) for t in tilts]      # every limit checked before moving
        for k, tilt in enumerate(tilts if ptu else [None]):
            if ptu:
                ptu.move("T", targets[k])
            progress(f"step {k + 1}/{len(tilts) if ptu else 1}: " +
                     (f"tilt {tilt:g}°, " if tilt is not None else "") + f"{n_scans} scans")
            values = laser.scans(n_scans)
            run.stats.append(step_stats(values, np.arange(FIRST_STEP, LAST_STEP + 1), tilt))
    finally:
        run.corrupt_frames = laser.corrupt
        laser.close()
        if ptu is not None:
            ptu.close()
    run.seconds = time.monotonic() - t0
    return run


# ------------------------------------------------------------------------------ the files
def write_beams_csv(path: Path, stats: list[StepStats]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["tilt_deg", "step", "angle_deg", "scans", "valid", "mean_mm", "sigma_mm", "codes"])
        for s in stats:
            for i, step in enumerate(s.steps):
                codes = " ".join(f"{c}:{n}" for c, n in enumerate(s.codes[i]) if n)
                w.writerow(["" if s.tilt_deg is None else f"{s.tilt_deg:g}", int(step),
                            f"{(step - FRONT_STEP) * 360.0 / 1024:.3f}", s.n_scans, int(s.valid[i]),
                            "" if not np.isfinite(s.mean_mm[i]) else f"{s.mean_mm[i]:.2f}",
                            "" if not np.isfinite(s.sigma_mm[i]) else f"{s.sigma_mm[i]:.3f}", codes])


def _clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_clean(x) for x in v]
    return v


def write_outputs(out: Path, stats: list[StepStats], summary: dict, source: str) -> dict[str, Path]:
    """beams.csv, noise_model.json (devsim --noise-model; `measured` holds the summary),
    sigma_vs_range.png (static runs), dropout_map.png."""
    from . import png
    out.mkdir(parents=True, exist_ok=True)
    files = {"beams": out / "beams.csv", "model": out / "noise_model.json", "dropouts": out / "dropout_map.png"}
    write_beams_csv(files["beams"], stats)
    model = noise_model_from(summary, name=source).to_dict()
    model["measured"] = _clean(summary)
    files["model"].write_text(json.dumps(model, indent=1) + "\n")
    png.write_png(files["dropouts"], dropout_map(stats))
    if summary.get("static") and summary.get("sigma_curve"):
        files["sigma"] = out / "sigma_vs_range.png"
        png.write_png(files["sigma"], sigma_plot(stats, summary))
    return files


def report(summary: dict, source: str) -> str:
    s = summary
    a = s["always_invalid"]
    lines = [f"{source}: {s['scans']} scans over {len(s['tilt_steps'])} step(s), {s['beams']} beams, "
             f"{s['valid_readings']} of {s['readings']} readings valid"]
    lines.append("error codes: " + ", ".join(f"{k} x {v}" for k, v in s["code_counts"].items()))
    lines.append(f"always invalid: {a['count']} beams ({a['low']} at the low end, {a['high']} at the high end)")
    d = s["dropout"]
    lines.append(f"dropouts (codes 1..19 on the other beams): {100 * d['rate']:.2f} % of the readings that "
                 "were not code 0; mix " + ", ".join(f"{k}: {100 * v:.1f} %" for k, v in d["shares"].items()))
    lines.append(f"code 0 (nothing in range) on those beams: {100 * s['no_return_share']:.1f} % of their readings")
    if s.get("sigma_fit"):
        f = s["sigma_fit"]
        lines.append(f"sigma = max({f['floor_mm']:.2f} mm, {100 * f['fraction']:.3f} % of range) fitted over "
                     f"{len(s['sigma_curve'])} bins (datasheet: max(10 mm, 1 %))")
        for row in s["sigma_curve"]:
            ds = max(10.0, row["range_m"] * 10.0)
            lines.append(f"  {row['range_m']:5.2f} m: sigma {row['sigma_mm']:6.2f} mm over {row['beams']:4d} beams "
                         f"(datasheet {ds:5.2f} mm)")
    elif s.get("static") is False:
        lines.append("sigma: not measured (the unit moved between scans)")
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------ the plots
def sigma_plot(stats: list[StepStats], summary: dict, width: int = 720, height: int = 440) -> np.ndarray:
    """Per-beam sigma (grey dots) and the binned curve (blue) against the mean range, the datasheet's
    max(10 mm, 1 %) (red) and the fit (green)."""
    from . import png
    img = np.full((height, width, 3), 255, dtype=np.uint8)
    left, right, top, bottom = 70, 20, 30, 50
    pw, ph = width - left - right, height - top - bottom
    rows = summary["sigma_curve"]
    xmax = MAX_RANGE_M
    ymax = max(60.0, 1.3 * max(x["sigma_mm"] for x in rows), 1.3 * 10.0 * MAX_RANGE_M)

    def px(r_m, s_mm):
        x = left + np.clip(np.asarray(r_m) / xmax, 0, 1) * (pw - 1)
        y = top + ph - 1 - np.clip(np.asarray(s_mm) / ymax, 0, 1) * (ph - 1)
        return x.astype(int), y.astype(int)

    # axes, grid and labels
    img[top:top + ph, left] = 0
    img[top + ph - 1, left:left + pw] = 0
    for r in range(0, int(xmax) + 1):
        x, _ = px(r, 0)
        if r:
            img[top:top + ph - 1, x] = 225
        png.draw_text(img, int(x) - 3, top + ph + 6, str(r), scale=2)
    step = 10 if ymax <= 80 else 20
    for s in range(0, int(ymax) + 1, step):
        _, y = px(0, s)
        if s:
            img[y, left + 1:left + pw] = 225
        png.draw_text(img, left - 8 - png.text_width(str(s)), int(y) - 6, str(s), scale=2)
    png.draw_text(img, left + pw // 2 - 60, height - 18, "RANGE (M)", scale=2)
    png.draw_text(img, 6, 8, "SIGMA (MM) VS RANGE", scale=2)
    # per-beam sigmas
    for s in stats:
        use = (s.valid >= max(2, s.n_scans / 2)) & np.isfinite(s.sigma_mm)
        x, y = px(s.mean_mm[use] / 1000.0, s.sigma_mm[use])
        img[y, x] = (170, 170, 170)
    # the fit, and the datasheet's curve dashed over it (they often coincide)
    rr = np.linspace(0, xmax, pw)
    fit = summary.get("sigma_fit")
    if fit:
        x, y = px(rr, np.maximum(fit["floor_mm"], fit["fraction"] * rr * 1000.0))
        img[np.clip(y + 1, 0, height - 1), x] = png.PLANE_RGB[0]
        img[y, x] = png.PLANE_RGB[0]
    x, y = px(rr, np.maximum(10.0, rr * 10.0))
    dash = (np.arange(len(rr)) // 6) % 2 == 0
    img[y[dash], x[dash]] = png.PLANE_RGB[8]
    for row in rows:
        x, y = px(row["range_m"], row["sigma_mm"])
        img[max(y - 3, 0):y + 4, max(x - 3, 0):x + 4] = png.PLANE_RGB[7]
    entries = [("PER BEAM", (170, 170, 170)), ("BINNED", png.PLANE_RGB[7]),
               ("DATASHEET MAX(10 MM, 1%)", png.PLANE_RGB[8])]
    if fit:
        entries.append((f"FIT MAX({fit['floor_mm']:.1f} MM, {100 * fit['fraction']:.2f}%)", png.PLANE_RGB[0]))
    return png.add_legend(img, entries)


def dropout_map(stats: list[StepStats], max_height: int = 360) -> np.ndarray:
    """One row band per tilt step, one column per beam (step 44 on the left): the fraction of the
    step's readings that were error codes, white (none) to red (all); always-invalid beams dark."""
    from . import png
    band = max(4, min(40, max_height // len(stats)))
    width = N_BEAMS if len(stats[0].steps) == N_BEAMS else len(stats[0].steps)
    left, top = 60, 28
    img = np.full((top + band * len(stats) + 30, left + width + 10, 3), 255, dtype=np.uint8)
    dead = np.sum([s.valid for s in stats], axis=0) == 0
    for k, s in enumerate(stats):
        frac = s.errors / max(s.n_scans, 1)
        colour = np.stack([np.full_like(frac, 255), 255 * (1 - frac), 255 * (1 - frac)], axis=-1)
        colour[dead] = (60, 60, 60)
        img[top + k * band:top + (k + 1) * band, left:left + width] = colour.astype(np.uint8)[None, :, :]
        label = "" if s.tilt_deg is None else f"{s.tilt_deg:g}"
        png.draw_text(img, 4, top + k * band + max(band // 2 - 7, 0), label, scale=2)
    png.draw_text(img, 4, 6, "ERROR SHARE PER BEAM (ROWS: TILT DEG)", scale=2)
    y = top + band * len(stats) + 8
    png.draw_text(img, left, y, f"STEP {int(stats[0].steps[0])}", scale=2)
    end = f"STEP {int(stats[0].steps[-1])}"
    png.draw_text(img, left + width - png.text_width(end), y, end, scale=2)
    return png.add_legend(img, [("NO ERRORS", (255, 255, 255)), ("ALL ERRORS", (255, 0, 0)),
                                ("NEVER VALID", (60, 60, 60))])
