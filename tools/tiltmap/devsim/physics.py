"""What the laser measures: each reading's beam placed by the pan-tilt where it is at that
reading's instant (scene.beam_origin_and_direction, the simulator's own geometry, independent of
sync's DH chain), cast against the scene's boxes visible at that instant, plus the sensor's noise.
"""
from __future__ import annotations

import math

import numpy as np

from tiltmap.scene import (FIRST_STEP, LAST_STEP, MAX_RANGE_M, MIN_RANGE_M, STEPS_PER_REV, Scene,
                           beam_origin_and_direction, sigma_of_range)

ERROR_NO_RETURN = 0          # "object possibly at 22 m": nothing within range (spec Table 3)
ERROR_TOO_NEAR = 19          # "non-measurable step"
DMAX_MM = int(MAX_RANGE_M * 1000)
DMIN_MM = int(MIN_RANGE_M * 1000)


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
        if steps is None:
            steps = np.arange(FIRST_STEP, LAST_STEP + 1)
        times = self.reading_times(t_start, period, steps)
        pan, tilt = self.pan_tilt_at(times)
        origin, direction = beam_origin_and_direction(pan, tilt, steps, self.scene.robot,
                                                      self.scene.h0, self.upside_down)
        # boxes appear and vanish at their times: one visibility instant per revolution (the
        # middle) is exact to 100 ms, the scan's own resolution in time
        r = self.scene.raycast(origin, direction, t_start + period / 2, MAX_RANGE_M * 1.2)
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
        return out, pan, tilt, times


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
