"""The URG-04LX emulator: SCIP 2.0 (and the SCIP 1.1 start-up) on a pseudo-terminal, with the
sensor's timing (a revolution every 60/rpm s on the device's own clock, optionally with a
revolution-to-revolution jitter, reading s at T + s/(1024 f) of its revolution), its 24-bit
millisecond stamp (offset, drift, wrap) and its status codes (Hokuyo's C-42-03320B, and what
MRPT's CHokuyoURG expects of it).  Uses the one SCIP codec of the laser driver.  Every frame sent
is reported to `on_truth` with what was simulated for it, down to each beam's true ray."""
from __future__ import annotations

import select
import threading
from dataclasses import dataclass, field

import numpy as np

from tiltmap.laser_driver import scip
from tiltmap.laser_driver.scip import CommandError, info_line, reply

from .clock import DeviceClock, SimClock
from .link import PtyLink
from .physics import LaserPhysics, Measurement, Revolutions, cluster_values

VV_LINES = [("VEND", "Hokuyo Automatic Co.,Ltd."),
            ("PROD", "SOKUIKI Sensor URG-04LX"),
            ("FIRM", "3.4.03(17/Dec./2012)"),
            ("PROT", "SCIP 2.0"),
            ("SERI", "H0000devsim")]
MODL = "URG-04LX(Hokuyo Automatic Co.,Ltd.)"
PP_LINES = [("MODL", MODL), ("DMIN", "20"), ("DMAX", "5600"), ("ARES", "1024"), ("AMIN", "44"),
            ("AMAX", "725"), ("AFRT", "384"), ("SCAN", "600")]
BITRATES = {19200, 38400, 57600, 115200, 250000, 500000, 750000}
DEFAULT_RPM = 600.0
LAST_VALID_STEP = 725


@dataclass
class UrgFaults:
    corrupt_rate: float = 0.0        # fraction of frames with one data character altered
    drop_rate: float = 0.0           # fraction of frames with a run of bytes missing
    stalls: list[tuple[float, float]] = field(default_factory=list)   # [T, T2): no frames
    jitter_ms: float = 0.0           # serial latency, uniform in [0, jitter] per reply/frame


@dataclass
class Stream:
    req: scip.ScanRequest
    echo_head: bytes                 # the echo's first 13 characters
    tag: bytes
    next_k: int                      # next revolution index to consider
    remaining: int                   # scans still to send (nscans > 0)
    skip: int = 0                    # revolutions still to skip before the next sent one


class UrgEmulator:
    def __init__(self, link: PtyLink, clock: SimClock, device_clock: DeviceClock,
                 physics: LaserPhysics, faults: UrgFaults | None = None, seed: int = 0,
                 scip1_startup: bool = False, on_truth=None, counters=None,
                 motor_error_ppm: float = 250.0, state_version=None, prepare_s: float = 0.07,
                 period_jitter_ms: float = 0.0, period_lock_revs: float = float("inf")):
        self.link, self.clock, self.devclock, self.physics = link, clock, device_clock, physics
        self.faults = faults or UrgFaults()
        self.rng = np.random.default_rng(seed + 7919)
        # each revolution's period error (sigma, device ms): its own stream, so that switching it
        # on does not change the faults' and the serial jitter's draws
        self.period_jitter_ms = float(period_jitter_ms)
        self.period_lock_revs = float(period_lock_revs)
        self.motor_rng = np.random.default_rng([seed, 7927])
        self.on_truth = on_truth or (lambda **kw: None)
        self.counters = counters if counters is not None else {}
        self.scip1_startup = scip1_startup
        # a frame is measured `prepare_s` before it is due (ray casting takes milliseconds) and
        # measured again at its due time if the pan-tilt started a move since (state_version)
        self.state_version = state_version or (lambda: 0)
        self.prepare_s = prepare_s
        self.cache = None
        # a real motor is servoed to ~600 rpm, not to a whole number of timer milliseconds
        self.motor_factor = 1.0 + motor_error_ppm * 1e-6
        self.inbuf = bytearray()
        self.out: list[tuple[float, bytes]] = []       # (due sim time, bytes), FIFO
        self.lock = threading.Lock()
        self.stop_event = threading.Event()
        self.power_on()

    # ------------------------------------------------------------------ device state
    def power_on(self) -> None:
        self.scip2 = not self.scip1_startup
        self.laser_on = False
        self.tm_mode = False
        self.high_sensitivity = False
        self.speed_level = 0
        self.bitrate = 19200
        self.stream: Stream | None = None
        self.set_speed(0, self.clock.now())

    @property
    def rpm(self) -> float:
        return DEFAULT_RPM - 6.0 * self.speed_level

    def set_speed(self, level: int, t: float) -> None:
        """Revolutions are timed on the device's clock (periodic up to their jitter); a new motor
        speed re-phases them."""
        self.speed_level = level
        self.period_dev_ms = 60000.0 / self.rpm * self.motor_factor
        self.revs = Revolutions(self.devclock.ms(t), self.period_dev_ms, self.period_jitter_ms,
                                self.motor_rng, self.period_lock_revs)

    def revolution_start(self, k: int) -> float:
        """Simulation time at which revolution k (step 0) starts."""
        return self.devclock.sim_of(self.revs.start(k))

    def revolution_period_s(self, k: int) -> float:
        """Duration of revolution k in simulation seconds."""
        return self.revs.period(k) / 1000.0 / self.devclock.rate

    def revolution_at(self, t: float) -> int:
        """Index of the first revolution starting at or after t."""
        return self.revs.first_at_or_after(self.devclock.ms(t))

    @property
    def period_s(self) -> float:
        """The nominal revolution period (simulation s), without the jitter."""
        return self.period_dev_ms / 1000.0 / self.devclock.rate

    # ------------------------------------------------------------------ I/O loop
    def count(self, name: str, n: int = 1) -> None:
        self.counters[name] = self.counters.get(name, 0) + n

    def send(self, data: bytes, t: float) -> None:
        jitter = self.rng.uniform(0.0, self.faults.jitter_ms) / 1000.0 if self.faults.jitter_ms else 0.0
        due = t + jitter
        if self.out:
            due = max(due, self.out[-1][0])          # a serial line keeps bytes in order
        self.out.append((due, data))

    def flush_due(self, now: float) -> None:
        while self.out and self.out[0][0] <= now:
            _, data = self.out.pop(0)
            self.link.write(data)

    def next_event(self, now: float) -> float:
        t = now + 0.5
        if self.out:
            t = min(t, self.out[0][0])
        if self.stream is not None:
            k = self.stream.next_k
            t = min(t, self.frame_due(k))
            if not self.is_prepared(k, self.stream.req):
                t = min(t, self.frame_due(k) - self.prepare_s)
        return t

    def frame_due(self, k: int) -> float:
        """A frame leaves once its last reading is taken."""
        return self.revolution_start(k) + (LAST_VALID_STEP + 1) / 1024.0 * self.revolution_period_s(k)

    def step(self, timeout: float) -> None:
        """One pass of the loop: read what arrived, answer it, send due frames and bytes."""
        fd = self.link.master
        if fd is None:
            self.stop_event.wait(min(timeout, 0.05))
            self.inbuf.clear()
            return
        try:
            r, _, _ = select.select([fd], [], [], max(timeout, 0.0))
        except (OSError, ValueError):
            r = []
        now = self.clock.now()
        if r:
            data = self.link.read()
            self.count("laser_bytes_in", len(data))
            self.inbuf += data
            if len(self.inbuf) > 4096:              # a command never gets this long
                self.inbuf.clear()
                self.count("laser_garbage")
            for text in scip.split_commands(self.inbuf):
                self.handle(text, now)
        self.stream_frames(now)
        self.flush_due(self.clock.now())

    def run(self) -> None:
        while not self.stop_event.is_set():
            with self.lock:
                now = self.clock.now()
                timeout = self.next_event(now) - now
            self.step(min(max(timeout, 0.0), 0.05))

    # ------------------------------------------------------------------ commands
    def handle(self, text: bytes, t: float) -> None:
        self.count("laser_commands")
        if not text:
            return
        if not self.scip2:
            self.handle_scip1(text, t)
            return
        try:
            cmd = scip.parse_command(text)
            out = self.dispatch(cmd, t)
        except CommandError as e:
            self.count("laser_refused")
            out = reply(text, e.status)
        if out:
            self.send(out, t)

    def handle_scip1(self, text: bytes, t: float) -> None:
        """SCIP 1.1 (A.8): one-character status without a sum; only the switch and V matter."""
        if text == b"SCIP2.0":
            self.scip2 = True
            self.send(text + b"\n0\n\n", t)
        elif text == b"V":
            body = b"".join(f"{k}:{v}\n".encode() for k, v in VV_LINES[:3]) + b"PROT:SCIP 1.1\n"
            self.send(text + b"\n0\n" + body + b"\n", t)
        else:
            self.send(text + b"\nE\n\n", t)

    def dispatch(self, cmd: scip.Command, t: float) -> bytes:
        s, p, echo = cmd.symbol, cmd.params, cmd.text
        if self.tm_mode and s not in ("TM", "RS", "QT", "VV", "PP", "II", "SCIP2.0"):
            raise CommandError(b"0B", "refused in time-adjust mode")
        if s == "SCIP2.0":
            return reply(echo, b"0E")
        if s in ("VV", "PP", "II", "BM", "QT", "RS") and p:
            raise CommandError(b"0F", "too many parameters")
        if s == "VV":
            return reply(echo, b"00", b"".join(info_line(k, v) for k, v in VV_LINES))
        if s == "PP":
            return reply(echo, b"00", b"".join(info_line(k, v) for k, v in PP_LINES))
        if s == "II":
            lines = [("MODL", MODL), ("LASR", "ON" if self.laser_on else "OFF"),
                     ("SCSP", f"{'Initial' if self.speed_level == 0 else 'Changed'}({self.rpm:.0f}[rpm])"),
                     ("MESM", "High sensitivity" if self.high_sensitivity else "Normal"),
                     ("SBPS", f"{self.bitrate}[bps]"),
                     ("TIME", f"{self.devclock.stamp(t):06X}"),
                     ("STAT", "Sensor works well.")]
            return reply(echo, b"00", b"".join(info_line(k, v) for k, v in lines))
        if s == "BM":
            if self.laser_on:
                return reply(echo, b"02")
            self.laser_on = True
            return reply(echo, b"00")
        if s == "QT":
            self.laser_on = False
            self.stream = None
            return reply(echo, b"00")
        if s == "RS":
            self.laser_on = False
            self.stream = None
            self.tm_mode = False
            self.bitrate = 19200
            self.high_sensitivity = False
            self.devclock.reset(t)
            self.set_speed(0, t)
            return reply(echo, b"00")
        if s == "TM":
            if len(p) == 0:
                raise CommandError(b"0C", "insufficient parameters")
            if len(p) > 1:
                raise CommandError(b"0F", "too many parameters")
            if p == b"0":
                if self.tm_mode:
                    return reply(echo, b"02")
                self.tm_mode, self.laser_on, self.stream = True, False, None
                return reply(echo, b"00")
            if p == b"1":
                if not self.tm_mode:
                    return reply(echo, b"04")
                stamp = scip.with_sum(scip.encode(self.devclock.stamp(t), 4)) + b"\n"
                return reply(echo, b"00", stamp)
            if p == b"2":
                if not self.tm_mode:
                    return reply(echo, b"03")
                self.tm_mode = False
                return reply(echo, b"00")
            return reply(echo, b"01")
        if s == "SS":
            if len(p) != 6:
                raise CommandError(b"0C" if len(p) < 6 else b"0F", "bit rate needs 6 digits")
            if not p.isdigit():
                return reply(echo, b"01")
            rate = int(p)
            if rate not in BITRATES:
                return reply(echo, b"02")
            if rate == self.bitrate:
                return reply(echo, b"03")
            self.bitrate = rate                       # a pty has no baud rate: no other effect
            return reply(echo, b"00")
        if s == "CR":
            if len(p) != 2:
                raise CommandError(b"0C" if len(p) < 2 else b"0F", "speed needs 2 digits")
            if not p.isdigit():
                return reply(echo, b"01")
            level = int(p)
            if level == 99:
                level = 0
            if level > 10:
                return reply(echo, b"02")
            if level == self.speed_level:
                return reply(echo, b"03")
            self.set_speed(level, t)
            if self.stream is not None:
                self.stream.next_k = self.revolution_at(t)
            return reply(echo, b"00")
        if s == "HS":
            if len(p) != 1:
                raise CommandError(b"0C" if not p else b"0F", "HS needs 1 digit")
            if p not in (b"0", b"1"):
                return reply(echo, b"01")
            want = p == b"1"
            if want == self.high_sensitivity:
                return reply(echo, b"02")
            self.high_sensitivity = want
            return reply(echo, b"00")
        if s in ("MD", "MS"):
            req = scip.parse_scan_request(cmd)
            self.laser_on = True
            self.stream = Stream(req, echo[:13], cmd.tag, self.revolution_at(t), req.nscans)
            self.count("laser_streams")
            return reply(echo, b"00")
        if s in ("GD", "GS"):
            req = scip.parse_scan_request(cmd)
            if not self.laser_on:
                return reply(echo, b"10")
            k = self.revolution_at(t) - 1
            while self.frame_due(k) > t:               # the last complete revolution
                k -= 1
            return self.frame(k, req, echo, b"00", t)
        raise CommandError(b"0E", f"undefined command {s!r}")

    # ------------------------------------------------------------------ scans
    def in_stall(self, t: float) -> bool:
        return any(a <= t < b for a, b in self.faults.stalls)

    def cache_key(self, k: int, req: scip.ScanRequest):
        return (k, req.start, req.end, req.cluster, req.nchars)

    def is_prepared(self, k: int, req: scip.ScanRequest) -> bool:
        return self.cache is not None and self.cache[0] == self.cache_key(k, req)

    def measure(self, k: int, req: scip.ScanRequest) -> tuple[np.ndarray, Measurement]:
        """(values sent, the step-by-step measurement) of revolution k, cached while the
        pan-tilt's plan is unchanged."""
        key, version = self.cache_key(k, req), self.state_version()
        if self.cache is not None and self.cache[0] == key and self.cache[1] == version:
            return self.cache[2]
        t_start = self.revolution_start(k)
        steps = np.arange(req.start, req.end + 1)
        m = self.physics.measure_beams(t_start, self.revolution_period_s(k), steps)
        values = cluster_values(m.values, req.cluster)
        if req.nchars == 2:
            values = np.where(values > 4095, 0, values)
        self.cache = (key, version, (values, m))
        return self.cache[2]

    def stream_frames(self, now: float) -> None:
        st = self.stream
        if st is not None and not self.is_prepared(st.next_k, st.req) and \
                now >= self.frame_due(st.next_k) - self.prepare_s:
            self.measure(st.next_k, st.req)
        while st is not None and self.frame_due(st.next_k) <= now:
            k = st.next_k
            st.next_k += 1
            if st.skip > 0:
                st.skip -= 1
                continue
            st.skip = st.req.interval
            t_due = self.frame_due(k)
            if self.in_stall(t_due):
                self.count("laser_frames_stalled")
                continue
            if st.req.nscans > 0:
                st.remaining -= 1
                left = st.remaining
            else:
                left = 0
            echo = st.echo_head + f"{left:02d}".encode() + st.tag
            self.send(self.frame(k, st.req, echo, b"99", t_due), t_due)
            if st.req.nscans > 0 and st.remaining <= 0:
                self.stream = None
                self.laser_on = False                 # a finite MD switches the laser off
            st = self.stream

    def frame(self, k: int, req: scip.ScanRequest, echo: bytes, status: bytes, t: float) -> bytes:
        t_start = self.revolution_start(k)
        values, m = self.measure(k, req)
        stamp = self.devclock.stamp(t_start)
        data = scip.scan_frame(echo, status, stamp, values, req.nchars)
        fault = 0
        u = self.rng.random()
        if u < self.faults.corrupt_rate:
            data = self.corrupt(data)
            fault = 1
            self.count("laser_frames_corrupted")
        elif u < self.faults.corrupt_rate + self.faults.drop_rate:
            data = self.drop_bytes(data)
            fault = 2
            self.count("laser_frames_dropped_bytes")
        self.count("laser_frames")
        self.on_truth(scan_index=k, t_start=t_start, stamp=stamp, pan=m.pan, tilt=m.tilt, fault=fault,
                      beams=m, t_sent=t)
        return data

    def corrupt(self, data: bytes) -> bytes:
        """Alter one data character so its line's sum no longer matches (a line noise hit)."""
        lines = data.split(b"\n")
        cand = [i for i in range(3, len(lines)) if len(lines[i]) > 2]
        if not cand:
            return data
        i = int(self.rng.choice(cand))
        line = bytearray(lines[i])
        j = int(self.rng.integers(0, len(line) - 1))
        c = line[j] - 0x30
        line[j] = 0x30 + ((c + 1 + int(self.rng.integers(0, 62))) % 64)
        lines[i] = bytes(line)
        return b"\n".join(lines)

    def drop_bytes(self, data: bytes) -> bytes:
        a = int(self.rng.integers(0, len(data) - 2))
        n = int(self.rng.integers(1, 40))
        return data[:a] + data[a + n:]
