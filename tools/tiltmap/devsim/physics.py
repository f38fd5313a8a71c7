"""What the laser measures: each reading's beam placed by the pan-tilt where it is at that
reading's instant (scene.beam_origin_and_direction, the simulator's own geometry, independent of
sync's DH chain), cast against the scene's boxes visible at that instant, plus the sensor's noise
and its error codes (`NoiseModel`).
Also the mirror's revolutions (`Revolutions`): when each one starts and how long it lasts.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tiltmap.jsonfile import read_json
from tiltmap.scene import (FIRST_STEP, LAST_STEP, MAX_RANGE_M, MIN_RANGE_M, STEPS_PER_REV, Scene,
                           beam_origin_and_direction)

ERROR_NO_RETURN = 0          # "object possibly at 22 m": nothing within range (spec Table 3)
ERROR_TOO_NEAR = 19          # "non-measurable step"
DMAX_MM = int(MAX_RANGE_M * 1000)
DMIN_MM = int(MIN_RANGE_M * 1000)
NOISE_MODEL_FORMAT = "tiltmap-noise-model"
NOISE_MODEL_VERSION = 1
N_STEPS = LAST_STEP - FIRST_STEP + 1


class NoiseModelError(ValueError):
    """A noise model file that cannot be used; the message names the file and the field."""


def _shares(value, what: str, fail) -> dict[int, float]:
    """{"code": weight} -> {code: share}, the weights normalised to 1."""
    if not isinstance(value, dict) or not value:
        fail(f"{what} must be a non-empty object of error code -> share")
    out = {}
    for key, w in value.items():
        try:
            code = int(key)
        except (TypeError, ValueError):
            fail(f"{what}: {key!r} is not an error code (0..19)")
        if not 0 <= code < DMIN_MM:
            fail(f"{what}: error code {code} is not in 0..19")
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not math.isfinite(w) or w < 0:
            fail(f"{what}[{key}] must be a share >= 0, got {w!r}")
        out[code] = float(w)
    total = sum(out.values())
    if total <= 0:
        fail(f"{what}: the shares sum to 0")
    return {k: v / total for k, v in sorted(out.items())}


@dataclass
class NoiseModel:
    """What the emulated URG-04LX does to a range it measures, beyond the geometry:
    - range noise: Gaussian, sigma = max(floor, fraction * range) (the datasheet's 10 mm / 1 %),
      or, where a measured table is given (`tiltmap characterize`), sigma interpolated in it
      between its first and last range and the formula outside;
    - dropouts: a reading of a surface in range (20 .. 5600 mm) reports an error code instead,
      with probability `dropout_rate`, the code drawn from `dropout_codes`;
    - always-invalid end beams: the first `end_low` and the last `end_high` of steps 44..725
      never measure (what a real unit's housing and mount do), each reading a code drawn from
      `end_codes`.
    Nothing in range stays code 0 and a surface nearer than 20 mm code 19 (DESIGN §3.1).
    The file format is `to_dict()`'s (docs/characterize.md)."""
    sigma_floor_mm: float = 10.0
    sigma_fraction: float = 0.01
    sigma_table_m: np.ndarray | None = None        # ranges (m), increasing
    sigma_table_mm: np.ndarray | None = None       # sigma there (mm)
    dropout_rate: float = 0.0
    dropout_codes: dict[int, float] = field(default_factory=lambda: {0: 1.0})
    end_low: int = 0
    end_high: int = 0
    end_codes: dict[int, float] = field(default_factory=lambda: {0: 1.0})
    name: str = "datasheet"

    def sigma_m(self, range_m: np.ndarray) -> np.ndarray:
        """sigma (m) of a reading at range_m (m)."""
        r = np.asarray(range_m, dtype=float)
        sigma = np.maximum(self.sigma_floor_mm / 1000.0, self.sigma_fraction * r)
        if self.sigma_table_m is not None and len(self.sigma_table_m) >= 2:
            lo, hi = self.sigma_table_m[0], self.sigma_table_m[-1]
            inside = (r >= lo) & (r <= hi)
            table = np.interp(r, self.sigma_table_m, self.sigma_table_mm) / 1000.0
            sigma = np.where(inside, table, sigma)
        return sigma

    @property
    def has_errors(self) -> bool:
        return self.dropout_rate > 0 or self.end_low > 0 or self.end_high > 0

    def apply_errors(self, steps: np.ndarray, values: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The values the sensor reports: `values` (mm, codes < 20) with the dropouts and the
        end beams' codes.  Draws a fixed number of variates per reading, so a stream stays in step
        whatever the scene."""
        values = np.asarray(values)
        steps = np.asarray(steps)
        n = len(values)
        u = rng.random(n)
        pick = rng.random(n)
        out = values.copy()
        if self.dropout_rate > 0:
            drop = (values >= DMIN_MM) & (u < self.dropout_rate)
            out[drop] = _draw(self.dropout_codes, pick[drop])
        end = (steps < FIRST_STEP + self.end_low) | (steps > LAST_STEP - self.end_high)
        if end.any():
            out[end] = _draw(self.end_codes, pick[end])
        return out

    # -------------------------------------------------------------- the file
    def to_dict(self) -> dict:
        d = {"format": NOISE_MODEL_FORMAT, "version": NOISE_MODEL_VERSION, "name": self.name,
             "sigma": {"floor_mm": self.sigma_floor_mm, "fraction": self.sigma_fraction},
             "dropout": {"rate": self.dropout_rate,
                         "codes": {str(k): round(v, 6) for k, v in self.dropout_codes.items()}},
             "end_beams": {"low": self.end_low, "high": self.end_high,
                           "codes": {str(k): round(v, 6) for k, v in self.end_codes.items()}}}
        if self.sigma_table_m is not None:
            d["sigma"]["table"] = [[round(float(r), 4), round(float(s), 3)]
                                   for r, s in zip(self.sigma_table_m, self.sigma_table_mm)]
        return d

    @classmethod
    def from_dict(cls, data, origin: str = "<noise model>") -> "NoiseModel":
        def fail(msg: str):
            raise NoiseModelError(f"noise model {origin}: {msg}")

        def number(value, what: str, lo: float, hi: float) -> float:
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or not lo <= value <= hi:
                fail(f"{what} must be a number in [{lo:g}, {hi:g}], got {value!r}")
            return float(value)

        def section(name: str, keys: set[str]) -> dict:
            sec = data.get(name, {})
            if not isinstance(sec, dict):
                fail(f"{name} must be an object")
            unknown = set(sec) - keys
            if unknown:
                fail(f"unknown key {name}.{sorted(unknown)[0]} (known: {', '.join(sorted(keys))})")
            return sec

        if not isinstance(data, dict):
            fail("the top level must be an object")
        if data.get("format") != NOISE_MODEL_FORMAT:
            fail(f"format must be {NOISE_MODEL_FORMAT!r}, got {data.get('format')!r}")
        if data.get("version") != NOISE_MODEL_VERSION:
            fail(f"version {data.get('version')!r} is not supported (want {NOISE_MODEL_VERSION})")
        known = {"format", "version", "name", "sigma", "dropout", "end_beams", "measured", "comment"}
        unknown = set(data) - known
        if unknown:
            fail(f"unknown key {sorted(unknown)[0]!r} (known: {', '.join(sorted(known))})")
        m = cls(name=str(data.get("name", origin)))
        sig = section("sigma", {"floor_mm", "fraction", "table"})
        m.sigma_floor_mm = number(sig.get("floor_mm", 10.0), "sigma.floor_mm", 0.0, 1000.0)
        m.sigma_fraction = number(sig.get("fraction", 0.01), "sigma.fraction", 0.0, 1.0)
        if "table" in sig:
            rows = sig["table"]
            if not isinstance(rows, list) or not all(isinstance(r, list) and len(r) == 2 for r in rows):
                fail("sigma.table must be a list of [range_m, sigma_mm] pairs")
            r = np.array([number(a, "sigma.table range_m", 0.0, 100.0) for a, _ in rows])
            s = np.array([number(b, "sigma.table sigma_mm", 0.0, 1000.0) for _, b in rows])
            if len(r) and np.any(np.diff(r) <= 0):
                fail("sigma.table ranges must increase")
            if len(r) >= 2:
                m.sigma_table_m, m.sigma_table_mm = r, s
        drop = section("dropout", {"rate", "codes"})
        m.dropout_rate = number(drop.get("rate", 0.0), "dropout.rate", 0.0, 1.0)
        if "codes" in drop:
            m.dropout_codes = _shares(drop["codes"], "dropout.codes", fail)
        ends = section("end_beams", {"low", "high", "codes"})
        for key in ("low", "high"):
            v = ends.get(key, 0)
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= N_STEPS:
                fail(f"end_beams.{key} must be a whole number of beams in 0..{N_STEPS}, got {v!r}")
            setattr(m, f"end_{key}", v)
        if m.end_low + m.end_high > N_STEPS:
            fail(f"end_beams.low + end_beams.high exceed the {N_STEPS} beams")
        if "codes" in ends:
            m.end_codes = _shares(ends["codes"], "end_beams.codes", fail)
        return m

    @classmethod
    def load(cls, path: str | Path) -> "NoiseModel":
        path = Path(path)
        data = read_json(path, NoiseModelError, "noise model")
        return cls.from_dict(data, str(path))


def _draw(shares: dict[int, float], u: np.ndarray) -> np.ndarray:
    """Error codes for uniforms u in [0, 1) by their shares."""
    codes = np.array(list(shares), dtype=np.int64)
    edges = np.cumsum(list(shares.values()))
    return codes[np.minimum(np.searchsorted(edges, u, side="right"), len(codes) - 1)]


# The emulator's models by name (--noise-model NAME).
# `datasheet`: the maker's sigma and no error codes beyond the geometry's (the ideal world's).
# `urg04lx`: the realistic world's default: the datasheet's sigma, which the project's accuracy
# targets are stated at, with the dropouts and end beams of a real URG-04LX: the BreezySLAM log
# exp1 (tests/data/real/urg04lx_2d_breezyslam, 756 scans; tests/system/test_characterize.py derives these
# figures from it again).  Of the beams that measured at least once, 5.71 % of the readings that
# were not code 0 carry a code (code 0, nothing measurable, is the scene's: it stays the
# geometry's); 79 beams never measured, 56 at the low end and 23 at the high end.
URG04LX_DROPOUT_CODES = {1: 0.06591, 2: 0.02955, 6: 0.30328, 7: 0.53965, 8: 0.01882, 10: 0.02991,
                         15: 0.01288}
URG04LX_END_CODES = {0: 0.99329, 1: 0.00645, 6: 0.00027}
NOISE_MODELS = {
    "datasheet": NoiseModel(name="datasheet"),
    "urg04lx": NoiseModel(dropout_rate=0.0571, dropout_codes=URG04LX_DROPOUT_CODES, end_low=56,
                          end_high=23, end_codes=URG04LX_END_CODES, name="urg04lx"),
}


def noise_model(spec: str | None, default: str = "datasheet") -> NoiseModel:
    """A built-in model's name or a file (NoiseModelError when it does not load)."""
    if spec is None:
        spec = default
    if spec in NOISE_MODELS:
        return NOISE_MODELS[spec]
    return NoiseModel.load(spec)


class Revolutions:
    """Start times of the mirror's revolutions on the device's own clock (ms).

    Revolution k starts at phase + k*P + x_k, where x is the motor's phase error against its
    servo's reference: x_0 = 0, x_{k+1} = a*x_k + w_k, w_k normal and independent per revolution,
    a = exp(-1 / lock_revs).  So each revolution lasts P + x_{k+1} - x_k, whose spread
    revolution to revolution is `jitter_ms` (sigma; w's sigma is jitter_ms * sqrt((1 + a) / 2)):
      - lock_revs = inf: a free-running speed servo, the periods independent and the phase a
        random walk;
      - lock_revs = N: a servo that pulls the phase back with a time constant of N revolutions
        (the phase error stays within ~jitter_ms * sqrt(N / 2));
      - lock_revs = 0: a phase-locked mirror whose start times alone jitter.
    Within a revolution the readings stay at T_k + s/1024 * (its period) (DESIGN §3).
    jitter_ms = 0 gives the strictly periodic mirror.  Revolutions before k = 0 (only asked for
    right after a speed change) are nominal."""

    def __init__(self, phase_ms: float, period_ms: float, jitter_ms: float = 0.0,
                 rng: np.random.Generator | None = None, lock_revs: float = math.inf):
        self.phase_ms = float(phase_ms)
        self.period_ms = float(period_ms)
        self.jitter_ms = max(float(jitter_ms), 0.0)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        lock = float(lock_revs)
        self.a = 0.0 if lock <= 0 else (1.0 if math.isinf(lock) else math.exp(-1.0 / lock))
        self.sigma_w = self.jitter_ms * math.sqrt((1.0 + self.a) / 2.0)
        self.x = 0.0                     # phase error of the last revolution known (ms)
        self.rel = np.zeros(1)           # start of revolution k - phase, for k = 0 .. len - 1

    def _extend_to(self, k: int) -> None:
        """Make revolutions 0 .. k + 1 known (drawn in order, so the same seed gives the same
        revolutions whatever is asked first)."""
        while len(self.rel) <= k + 1:
            n0 = len(self.rel)
            n = max(1024, n0)
            idx = np.arange(n0, n0 + n, dtype=float)
            if self.jitter_ms > 0:
                # |w| <= P/16 keeps every period within P +- P/8 (|x| <= P/16 / (1 - a))
                lim = self.period_ms / 16
                w = np.clip(self.rng.normal(0.0, self.sigma_w, n), -lim, lim)
                x = np.empty(n)
                xk, a = self.x, self.a
                for i in range(n):
                    xk = a * xk + w[i]
                    x[i] = xk
                self.x = xk
            else:
                x = np.zeros(n)
            self.rel = np.concatenate([self.rel, idx * self.period_ms + x])

    def start(self, k: int) -> float:
        """Device time (ms) at which revolution k (step 0) starts."""
        if k < 0:
            return self.phase_ms + k * self.period_ms
        self._extend_to(k)
        return self.phase_ms + float(self.rel[k])

    def period(self, k: int) -> float:
        """Duration (device ms) of revolution k."""
        return self.start(k + 1) - self.start(k)

    def first_at_or_after(self, device_ms: float) -> int:
        """Index of the first revolution starting at or after device_ms."""
        d = device_ms - self.phase_ms
        eps = 1e-9 * self.period_ms
        if d <= eps:
            return int(math.ceil(d / self.period_ms - 1e-9))
        while self.rel[-1] < d:
            self._extend_to(2 * len(self.rel))
        return int(np.searchsorted(self.rel, d - eps, side="left"))


@dataclass
class Measurement:
    """One revolution as the emulator measured it, step by step (before any clustering)."""
    steps: np.ndarray        # the steps measured (the request's start .. end)
    values: np.ndarray       # what the sensor reports (mm, or an error code < 20)
    pan: np.ndarray          # the unit's true pan and tilt at each reading (rad)
    tilt: np.ndarray
    times: np.ndarray        # each reading's true instant (simulation s)
    origin: np.ndarray       # (n, 3) the beam's true origin (the scan centre), world (m)
    direction: np.ndarray    # (n, 3) unit
    range_m: np.ndarray      # true range to the first surface the cast met, NaN where none
    surface: np.ndarray      # index of that box in the scene's order, -1 where none


class LaserPhysics:
    def __init__(self, scene: Scene, pan_tilt_at, noise_scale: float = 1.0, seed: int = 0,
                 upside_down: bool = False, model: NoiseModel | None = None):
        """pan_tilt_at(times (N,) sim s) -> (pan (N,), tilt (N,)) in rad, the unit's true state.
        model: the sensor's noise and error codes (default: the datasheet's sigma, no dropouts);
        noise_scale scales its sigma, and 0 switches the error codes off as well."""
        self.scene = scene
        self.pan_tilt_at = pan_tilt_at
        self.noise_scale = float(noise_scale)
        self.rng = np.random.default_rng(seed)
        # the error codes draw from a stream of their own: the range noise stays the same draws
        # whether they are on or off
        self.error_rng = np.random.default_rng([seed, 0xE0C0DE])
        self.upside_down = upside_down
        self.model = model or NOISE_MODELS["datasheet"]

    def reading_times(self, t_start: float, period: float, steps: np.ndarray) -> np.ndarray:
        """Reading at step s of a revolution starting at T is taken at T + s/(1024 f) (DESIGN §3)."""
        return t_start + steps * (period / STEPS_PER_REV)

    def measure(self, t_start: float, period: float, steps: np.ndarray | None = None):
        """Ranges (mm, int, error codes < 20 where nothing is measured) at `steps` of the
        revolution starting at t_start, and the true pan/tilt at each reading."""
        m = self.measure_beams(t_start, period, steps)
        return m.values, m.pan, m.tilt, m.times

    def measure_beams(self, t_start: float, period: float, steps: np.ndarray | None = None) -> Measurement:
        """The revolution starting at t_start measured at `steps`: the values the sensor reports
        and, per reading, the true ray and range they were made from (the per-beam truth)."""
        if steps is None:
            steps = np.arange(FIRST_STEP, LAST_STEP + 1)
        steps = np.asarray(steps)
        times = self.reading_times(t_start, period, steps)
        pan, tilt = self.pan_tilt_at(times)
        origin, direction = beam_origin_and_direction(pan, tilt, steps, self.scene.robot,
                                                      self.scene.h0, self.upside_down, self.scene.mount)
        # boxes appear and vanish at their times: one visibility instant per revolution (the
        # middle) is exact to 100 ms, the scan's own resolution in time.  The cast reaches 1.2x
        # the sensor's maximum, so that noise can bring a surface just beyond it into range.
        r, box = self.scene.raycast(origin, direction, t_start + period / 2, MAX_RANGE_M * 1.2,
                                    return_box=True)
        true_range = np.where(np.isfinite(r), r, np.nan)
        mm = r * 1000.0
        hit = np.isfinite(mm)
        if self.noise_scale > 0:
            sigma = self.model.sigma_m(np.where(hit, r, 0.0)) * 1000.0 * self.noise_scale
            mm = np.where(hit, mm + self.rng.normal(0.0, 1.0, len(mm)) * sigma, mm)
        out = np.full(len(mm), ERROR_NO_RETURN, dtype=np.int64)
        rounded = np.where(hit, np.rint(np.where(hit, mm, 0.0)), 0).astype(np.int64)
        valid = hit & (rounded >= DMIN_MM) & (rounded <= DMAX_MM)
        out[valid] = rounded[valid]
        out[hit & (rounded < DMIN_MM)] = ERROR_TOO_NEAR
        # (beyond DMAX: ERROR_NO_RETURN, the sensor sees nothing it can measure)
        # noise_scale 0 is the exact sensor (`--noise-scale 0`: exact ranges): no error codes either
        if self.model.has_errors and self.noise_scale > 0:
            out = self.model.apply_errors(steps, out, self.error_rng)
        return Measurement(steps, out, pan, tilt, times, origin, direction, true_range,
                           box.astype(np.int64))


def cluster_values(values: np.ndarray, cluster: int) -> np.ndarray:
    """Merge `cluster` adjacent steps: the minimum valid value of each group, else its first
    error code (spec p.10)."""
    c = max(int(cluster), 1)
    if c == 1:
        return values
    n = len(values)
    groups = -(-n // c)
    pad = np.full(groups * c, -1, dtype=np.int64)
    pad[:n] = values
    g = pad.reshape(groups, c)
    valid = np.where(g >= 20, g, np.iinfo(np.int64).max)
    best = valid.min(axis=1)
    first_err = np.where(g[:, 0] >= 0, g[:, 0], 0)
    return np.where(best < np.iinfo(np.int64).max, best, np.where(first_err < 20, first_err, 0))


def revolution_period(rpm: float) -> float:
    return 60.0 / rpm


def deg(x) -> float:
    return math.degrees(float(x))
