"""The one simulated clock of devsim: the host's monotonic clock mapped to simulation seconds
since start, and to host time (the time.time() microseconds the drivers and SIM_TRUTH use)."""
from __future__ import annotations

import time


class SimClock:
    def __init__(self):
        self.mono0 = time.monotonic()
        # host wall time at simulation time 0 (taken once: the data path never reads the wall
        # clock again, so a wall-clock step cannot bend the simulation)
        self.wall0 = time.time() - (time.monotonic() - self.mono0)

    def now(self) -> float:
        """Simulation seconds since start."""
        return time.monotonic() - self.mono0

    def host_utime(self, t_sim: float) -> int:
        return int(round((self.wall0 + t_sim) * 1e6))

    def sim_of_host(self, host_s: float) -> float:
        return host_s - self.wall0

    def sleep_until(self, t_sim: float) -> None:
        dt = t_sim - self.now()
        if dt > 0:
            time.sleep(dt)


class DeviceClock:
    """The URG's millisecond counter: offset and drift against the simulated clock, 24 bits."""

    WRAP = 1 << 24

    def __init__(self, offset_ms: float = 0.0, drift_ppm: float = 0.0):
        self.offset_ms = float(offset_ms)
        self.rate = 1.0 + float(drift_ppm) * 1e-6

    def ms(self, t_sim: float) -> float:
        """Device time (ms, unwrapped, fractional) at simulation time t."""
        return self.offset_ms + t_sim * 1000.0 * self.rate

    def sim_of(self, device_ms: float) -> float:
        return (device_ms - self.offset_ms) / (1000.0 * self.rate)

    def stamp(self, t_sim: float) -> int:
        """The 24-bit timestamp the device reports for an event at t_sim."""
        return int(self.ms(t_sim)) % self.WRAP

    def reset(self, t_sim: float) -> None:
        """RS resets the timer to 0 [spec p.14]."""
        self.offset_ms = -t_sim * 1000.0 * self.rate
