"""Host time of each scan's start from the URG's millisecond clock (`ScanTiming`).

Three pieces, all in milliseconds:
1. The 24-bit stamp is unwrapped (it wraps every 2^24 ms = 4 h 39 min).
2. TM round trips at start-up give the clock offset theta = host - device.  A stamp `ts` taken
   between the host times h1 (before the request) and h2 (after the reply) bounds theta to
   [h1 - ts - 1, h2 - ts] (the stamp is the floor of the device time); the intersection of the
   bounds of all round trips, whose midpoint we take, is far narrower than any one round trip.
3. Streaming: revolutions are periodic on the device clock, so a line fitted to the stamps of
   consecutive scans against their revolution index recovers each scan's device start time
   below the 1 ms stamp resolution (the motor's period is not a whole number of ms).  The host
   arrival of a frame is its start + a constant latency L + serial jitter >= 0, so the lower
   envelope of (arrival - device start), fitted as a line over a sliding window, tracks the
   offset and the drift; L is learnt once against the TM offset.
"""
from __future__ import annotations

from collections import deque

import numpy as np

WRAP = 1 << 24


class Unwrapper:
    def __init__(self):
        self.last: int | None = None
        self.wraps = 0

    def __call__(self, raw: int) -> int:
        if self.last is not None and raw < self.last and self.last - raw > WRAP // 2:
            self.wraps += 1
        self.last = raw
        return raw + self.wraps * WRAP

    def reset(self) -> None:
        self.last, self.wraps = None, 0


def offset_from_round_trips(samples: list[tuple[float, float, int]]) -> tuple[float, float]:
    """theta = host - device (ms) and its half-width from (h1, h2, unwrapped stamp) triples."""
    if not samples:
        raise ValueError("no round trips")
    lo = max(h1 - ts - 1.0 for h1, _, ts in samples)
    hi = min(h2 - ts for _, h2, ts in samples)
    if lo <= hi:
        return (lo + hi) / 2, (hi - lo) / 2
    # inconsistent bounds (a clock step, a stamp taken outside the round trip): the median of the
    # round trips' midpoints, with the shortest round trip as the uncertainty
    mids = sorted((h1 + h2) / 2 - ts - 0.5 for h1, h2, ts in samples)
    return mids[len(mids) // 2], min(h2 - h1 for h1, h2, _ in samples) / 2


class ScanTiming:
    def __init__(self, nominal_period_ms: float = 100.0, fit_window: int = 600,
                 envelope_block: int = 20, envelope_blocks: int = 30, latency_frames: int = 100,
                 min_slope_blocks: int = 5):
        self.nominal_period_ms = nominal_period_ms
        self.fit_window = fit_window
        self.envelope_block = envelope_block
        self.envelope_blocks = envelope_blocks
        self.latency_frames = latency_frames
        self.min_slope_blocks = min_slope_blocks
        self.unwrap = Unwrapper()
        self.theta0: float | None = None
        self.reset()

    def reset(self) -> None:
        """Forget the stream (a new connection); the TM offset must be measured again."""
        self.unwrap.reset()
        self.theta0 = None
        self.d_cal = 0.0                                 # device time of the TM calibration
        self.stamps: deque[tuple[int, int]] = deque(maxlen=self.fit_window)    # (rev index, stamp)
        self.first_stamp: int | None = None
        self.period_ms = self.nominal_period_ms
        self.fit: tuple[float, float, float] | None = None  # (n0, d at n0, period)
        self.early: list[tuple[int, float]] = []             # (rev index, arrival) after TM
        self._block: list[tuple[int, float, float]] = []     # (n, arrival, excess)
        self.envelope: deque[tuple[int, float]] = deque(maxlen=self.envelope_blocks)
        self.latency = 0.0
        self.line: tuple[float, float, float] | None = None  # (d_ref, a, b): excess = a + b (d - ref)

    def calibrate(self, samples: list[tuple[float, float, int]]) -> float:
        """TM round trips (h1_ms, h2_ms, raw 24-bit stamp) -> theta0; returns its half-width."""
        u = Unwrapper()
        unwrapped = [(h1, h2, u(raw)) for h1, h2, raw in samples]
        self.theta0, half = offset_from_round_trips(unwrapped)
        self.d_cal = float(np.mean([ts for _, _, ts in unwrapped]))
        return half

    # ------------------------------------------------------------------ streaming
    def d_of_n(self, n: int, stamp: int | None = None) -> float:
        """Sub-ms device time of revolution n (from the stamp fit; the stamp + 0.5 before it)."""
        if self.fit is None:
            return (stamp if stamp is not None else self.first_stamp + n * self.period_ms) + 0.5
        n0, d0, period = self.fit
        return d0 + period * (n - n0)

    def _index(self, stamp: int) -> int:
        if self.first_stamp is None:
            self.first_stamp = stamp
        n = int(round((stamp - self.first_stamp) / self.period_ms))
        if self.stamps and (n < self.stamps[-1][0] or
                            (n == self.stamps[-1][0] and stamp != self.stamps[-1][1])):
            # out of order or a clock jump (a reset): start the timing again from here
            theta0, d_cal = self.theta0, self.d_cal
            self.reset()
            self.theta0, self.d_cal = theta0, d_cal
            self.first_stamp = stamp
            n = 0
        if not self.stamps or self.stamps[-1][0] != n:
            self.stamps.append((n, stamp))
        if len(self.stamps) >= 10:
            ns = np.array([x[0] for x in self.stamps], dtype=float)
            ts = np.array([x[1] for x in self.stamps], dtype=float) + 0.5
            n0, m = ns.mean(), ts.mean()
            b = float(((ns - n0) * (ts - m)).sum() / max(((ns - n0) ** 2).sum(), 1e-12))
            if abs(b / self.nominal_period_ms - 1) < 0.1:
                self.period_ms = b
                self.fit = (n0, m, b)
        return n

    def on_frame(self, arrival_ms: float, raw_stamp: int) -> tuple[float, int]:
        """A frame's host arrival time and raw stamp -> (estimated host ms of its step 0,
        unwrapped stamp)."""
        stamp = self.unwrap(raw_stamp)
        n = self._index(stamp)
        d = self.d_of_n(n, stamp)
        if self.theta0 is None:
            # no TM offset (a unit that refused TM): the arrivals' envelope alone, latency 0
            self.theta0 = arrival_ms - d
            self.d_cal = d
        if len(self.early) < self.latency_frames:
            self.early.append((n, arrival_ms))
        self._block.append((n, arrival_ms, arrival_ms - d))
        if len(self._block) >= self.envelope_block:
            k = int(np.argmin([e for _, _, e in self._block]))
            self.envelope.append(self._block[k][:2])
            self._block = []
            self._refit()
        return self.host_of_device(d), stamp

    def _refit(self) -> None:
        """Envelope line through the block minima and the latency against the TM offset, both
        with the current stamp fit (which improves as the stream goes on)."""
        if len(self.envelope) < 2:
            return
        ds = np.array([self.d_of_n(n) for n, _ in self.envelope])
        es = np.array([a for _, a in self.envelope]) - ds
        ref = ds.mean()
        b = 0.0
        if len(self.envelope) >= self.min_slope_blocks:
            # a slope from a short baseline amplifies the minima's scatter: wait for ~10 s of blocks
            # a lower-envelope fit: blocks whose minimum sits well above the line (a stretch of
            # late frames on a loaded host) are dropped and the line refitted, keeping >= half
            keep = np.ones(len(ds), dtype=bool)
            for _ in range(4):
                x, y = ds[keep], es[keep]
                xm = x.mean()
                b = float(((x - xm) * (y - y.mean())).sum() / max(((x - xm) ** 2).sum(), 1e-9))
                resid = es - (y.mean() + b * (ds - xm))
                order = np.argsort(resid)
                new = np.zeros(len(ds), dtype=bool)
                new[order[:max(len(ds) // 2, 3)]] = True
                new |= resid < 0.2
                if np.array_equal(new, keep):
                    break
                keep = new
            if abs(b) > 1e-3:                           # |drift| > 1000 ppm: not a clock, ignore
                return
        else:
            ds, es = ds[-3:], es[-3:]                   # offset only, from the latest blocks
        a = float(np.min(es - b * (ds - ref)))          # the line touches the lowest minimum
        # latency: the early frames' excess over the TM offset (carried by the drift to each frame)
        self.latency = min(arr - self.d_of_n(n) - self.theta0 - b * (self.d_of_n(n) - self.d_cal)
                           for n, arr in self.early)
        self.line = (ref, a, b)

    def host_of_device(self, d: float) -> float:
        if self.line is not None:
            ref, a, b = self.line
            return d + a + b * (d - ref) - self.latency
        return d + self.theta0

    @property
    def drift_ppm(self) -> float:
        return -self.line[2] * 1e6 if self.line else 0.0

    @property
    def period_s(self) -> float:
        b = self.line[2] if self.line else 0.0
        return self.period_ms * (1 + b) / 1000.0
