"""Where a stepper axis of the PTU-46 is at any instant of a move (DESIGN §4, and the shared
model of a move changed in its middle).  Used by devsim's emulator (its physics) and by the PTU
driver (from_steps / start_speed of every ptu_motion_t); sync implements the same model in C++.

A move starts at t0 from p0 with signed speed u0 (positive = towards the target), desired speed
v, base speed vb, acceleration a.  Units are whatever the caller uses consistently (steps and
seconds in the emulator, degrees in the test vectors).
- v <= vb: constant speed v throughout (speed changes at or below vb are instant).
- u0 < 0 (going away): decelerate at a from |u0| to vb (skipped when |u0| <= vb), stop instantly,
  then a move from rest (start speed vb).
- else w = max(u0, vb): change speed at rate a from w towards v, cruise, decelerate to vb exactly
  at the target and stop.  Too short for v: triangle with peak vm = sqrt((2aD + w² + vb²)/2);
  if even vm < w: decelerate at a all the way and stop at the target.
With u0 = 0 this is DESIGN §4 to the letter (trapezoid / triangle / constant speed).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np


@dataclass(frozen=True)
class Segment:
    t: float          # start time
    p: float          # position at t
    u: float          # signed velocity at t
    acc: float        # signed constant acceleration over the segment
    dur: float

    def at(self, tau: float) -> tuple[float, float]:
        return self.p + self.u * tau + 0.5 * self.acc * tau * tau, self.u + self.acc * tau


class AxisMove:
    def __init__(self, t0: float, p0: float, target: float, v: float, vb: float, a: float,
                 u0: float = 0.0):
        if v <= 0 or a <= 0 or vb < 0:
            raise ValueError(f"move needs v > 0, a > 0, vb >= 0 (v={v}, vb={vb}, a={a})")
        self.t0, self.p0, self.target = float(t0), float(p0), float(target)
        self.v, self.vb, self.a, self.u0 = float(v), float(vb), float(a), float(u0)
        self.segments: list[Segment] = []
        dist = self.target - self.p0
        s = 1.0 if dist > 0 else -1.0 if dist < 0 else (1.0 if u0 >= 0 else -1.0)
        self.direction = s
        t, p = self.t0, self.p0
        D = abs(dist)
        if v <= vb:
            if D > 0:
                self._add(t, p, s * v, 0.0, D / v)
            return
        if u0 < 0:
            w = -u0
            if w > vb:
                dur = (w - vb) / a
                self._add(t, p, -s * w, s * a, dur)
                t += dur
                p -= s * (w * w - vb * vb) / (2 * a)
                D = abs(self.target - p)
            self._from_speed(t, p, s, D, vb)
        else:
            self._from_speed(t, p, s, D, max(u0, vb))

    def _add(self, t, p, u, acc, dur):
        if dur > 0:
            self.segments.append(Segment(t, p, u, acc, dur))

    def _from_speed(self, t, p, s, D, w):
        v, vb, a = self.v, self.vb, self.a
        if D <= 0:
            return
        d1 = abs(v * v - w * w) / (2 * a)
        d3 = (v * v - vb * vb) / (2 * a)
        if d1 + d3 <= D:
            peak, cruise = v, (D - d1 - d3) / v
        else:
            peak = math.sqrt((2 * a * D + w * w + vb * vb) / 2)
            cruise = 0.0
            if peak < w:
                # cannot slow down in time: decelerate all the way, stop at the target
                u_end = math.sqrt(max(w * w - 2 * a * D, 0.0))
                self._add(t, p, s * w, -s * a, (w - u_end) / a)
                return
        acc1 = a if peak >= w else -a
        dur1 = abs(peak - w) / a
        self._add(t, p, s * w, s * acc1, dur1)
        t += dur1
        p += s * (peak * peak - w * w) / (2 * acc1) if dur1 > 0 else 0.0
        self._add(t, p, s * peak, 0.0, cruise)
        t += cruise
        p += s * peak * cruise
        self._add(t, p, s * peak, -s * a, (peak - vb) / a)

    @property
    def end_time(self) -> float:
        if not self.segments:
            return self.t0
        last = self.segments[-1]
        return last.t + last.dur

    @property
    def duration(self) -> float:
        return self.end_time - self.t0

    def state(self, t: float) -> tuple[float, float]:
        """(position, signed velocity) at time t; before t0 the start, after the end the target
        at rest (the final instant stop)."""
        if t < self.t0:
            return self.p0, 0.0
        for seg in self.segments:
            if t < seg.t + seg.dur:
                return seg.at(t - seg.t)
        return self.target, 0.0

    def positions(self, times) -> "np.ndarray":
        """Vectorised position() over an array of instants."""
        import numpy as np
        times = np.asarray(times, dtype=float)
        out = np.full(times.shape, self.target)
        for seg in self.segments:
            tau = times - seg.t
            inside = (tau >= 0) & (tau < seg.dur)
            out = np.where(inside, seg.p + seg.u * tau + 0.5 * seg.acc * tau * tau, out)
        return np.where(times < self.t0, self.p0, out)

    def position(self, t: float) -> float:
        return self.state(t)[0]

    def velocity(self, t: float) -> float:
        return self.state(t)[1]

    def moving(self, t: float) -> bool:
        return self.t0 <= t < self.end_time


def resting(t: float, position: float) -> AxisMove:
    """An axis at rest at `position` (a move of length zero)."""
    return AxisMove(t, position, position, 1.0, 0.0, 1.0)


def retarget(current: AxisMove | None, t0: float, target: float, v: float, vb: float, a: float,
             rest_position: float = 0.0) -> AxisMove:
    """The move that replaces `current` at t0 (the shared mid-move model): from the position
    and signed speed the axis has at t0, along the direction to the new target."""
    if current is None:
        return AxisMove(t0, rest_position, target, v, vb, a)
    p0, vel = current.state(t0)
    s = 1.0 if target > p0 else -1.0 if target < p0 else (1.0 if vel >= 0 else -1.0)
    return AxisMove(t0, p0, target, v, vb, a, u0=s * vel)


def stopping_point(current: AxisMove, t0: float) -> float:
    """Where a halt at t0 ends: decelerating from the current speed to vb at a, then an instant
    stop (a retarget to this point reproduces exactly that deceleration)."""
    p0, vel = current.state(t0)
    u, vb, a = abs(vel), current.vb, current.a
    if u <= vb:
        return p0
    return p0 + math.copysign((u * u - vb * vb) / (2 * a), vel)
