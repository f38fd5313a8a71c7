"""What the laser measures: each reading's beam placed by the pan-tilt where it is at that
reading's instant (scene.beam_origin_and_direction, the simulator's own geometry, independent of
sync's DH chain), cast against the scene's boxes visible at that instant, plus the sensor's noise.
Also the mirror's revolutions (`Revolutions`): when each one starts and how long it lasts.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tiltmap.scene import (FIRST_STEP, LAST_STEP, MAX_RANGE_M, MIN_RANGE_M, STEPS_PER_REV, Scene,
                           beam_origin_and_direction, sigma_of_range)

ERROR_NO_RETURN = 0          # "object possibly at 22 m": nothing within range (spec Table 3)
ERROR_TOO_NEAR = 19          # "non-measurable step"
DMAX_MM = int(MAX_RANGE_M * 1000)
DMIN_MM = int(MIN_RANGE_M * 1000)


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
                 upside_down: bool = False):
        """pan_tilt_at(times (N,) sim s) -> (pan (N,), tilt (N,)) in rad, the unit's true state."""
        self.scene = scene
        self.pan_tilt_at = pan_tilt_at
        self.noise_scale = float(noise_scale)
        self.rng = np.random.default_rng(seed)
        self.upside_down = upside_down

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
                                                      self.scene.h0, self.upside_down)
        # boxes appear and vanish at their times: one visibility instant per revolution (the
        # middle) is exact to 100 ms, the scan's own resolution in time.  The cast reaches 1.2x
        # the sensor's maximum, so that noise can bring a surface just beyond it into range.
        r, box = self.scene.raycast(origin, direction, t_start + period / 2, MAX_RANGE_M * 1.2,
                                    return_box=True)
        true_range = np.where(np.isfinite(r), r, np.nan)
        mm = r * 1000.0
        hit = np.isfinite(mm)
        if self.noise_scale > 0:
            sigma = sigma_of_range(np.where(hit, r, 0.0)) * 1000.0 * self.noise_scale
            mm = np.where(hit, mm + self.rng.normal(0.0, 1.0, len(mm)) * sigma, mm)
        out = np.full(len(mm), ERROR_NO_RETURN, dtype=np.int64)
        rounded = np.where(hit, np.rint(np.where(hit, mm, 0.0)), 0).astype(np.int64)
        valid = hit & (rounded >= DMIN_MM) & (rounded <= DMAX_MM)
        out[valid] = rounded[valid]
        out[hit & (rounded < DMIN_MM)] = ERROR_TOO_NEAR
        # (beyond DMAX: ERROR_NO_RETURN, the sensor sees nothing it can measure)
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
