"""The URG-04LX driver's serial side: bring the sensor to SCIP 2.0, read VV/PP/II, measure the
clock offset with TM, stream MD (or poll GD), validate, decode, time and hand out scans; reopen
the port with backoff when it goes away.  LCM lives in __main__.py; this class only needs a
`publish(scan_dict)` callback, so tests drive it without a bus."""
from __future__ import annotations

import time
from dataclasses import dataclass

import serial

from . import scip
from .scip import ChecksumError, ReplySplitter, ScipError
from .timing import ScanTiming
from tiltmap.device_link import DeviceError, ReconnectingDevice



@dataclass
class LaserParams:
    port: str
    baud: int = 115200
    cluster: int = 1
    interval: int = 0
    mode: str = "md"                 # "md" streaming, "gd" polling
    command_timeout_s: float = 0.3
    tm_round_trips: int = 150
    stall_timeout_s: float = 1.0
    backoff_min_s: float = 0.2
    backoff_max_s: float = 2.0
    latency_frames: int = 100


def host_ms() -> float:
    return time.time() * 1000.0


class LaserDriver(ReconnectingDevice):
    device_name = "laser"
    reconnected_message = "reconnected, streaming again"

    def __init__(self, params: LaserParams, on_scan, counters, log, stop_event):
        self.p = params
        self.on_scan = on_scan
        self.counters = counters
        self.log = log
        self.stop_event = stop_event
        self.port: serial.Serial | None = None
        self.splitter = ReplySplitter()
        self.timing = ScanTiming(latency_frames=params.latency_frames)
        self.info: dict[str, str] = {}
        self.amin, self.amax, self.dmax = 44, 725, 5600
        self.request = b""
        self.state = "starting"
        self.detail = ""
        self.last_frame = 0.0

    # ------------------------------------------------------------------ low level
    def count(self, name: str, n: int = 1) -> None:
        self.counters.count(name, n)

    def open(self) -> None:
        self.port = serial.Serial(self.p.port, self.p.baud, timeout=0.02, write_timeout=1.0)
        self.splitter.clear()

    def close(self) -> None:
        if self.port is not None:
            try:
                self.port.close()
            except (OSError, serial.SerialException):
                pass
        self.port = None

    def read_some(self) -> bytes:
        try:
            n = self.port.in_waiting
            return self.port.read(max(n, 1))
        except (OSError, serial.SerialException, TypeError, AttributeError) as e:
            raise DeviceError(f"read failed: {e}") from e

    def write(self, data: bytes) -> None:
        try:
            self.port.write(data)
        except (OSError, serial.SerialException, AttributeError) as e:
            raise DeviceError(f"write failed: {e}") from e

    def command(self, text: bytes, info: bool = False, timeout: float | None = None):
        """Send one command, return its Reply (the first reply whose echo matches; anything else
        that arrives meanwhile, e.g. a scan frame still on the line, is skipped)."""
        sent = text.rstrip(b"\n")
        self.write(sent + b"\n")
        deadline = time.monotonic() + (timeout or self.p.command_timeout_s)
        while time.monotonic() < deadline:
            for block in self.splitter.feed(self.read_some()):
                first = block.split(b"\n", 1)[0]
                if first != sent:
                    self.count("stale_replies_skipped")
                    continue
                try:
                    return scip.parse_reply(block, info=info)
                except ScipError as e:
                    self.count("bad_replies")
                    raise DeviceError(f"{sent!r}: {e}") from e
        raise DeviceError(f"no reply to {sent!r} within {timeout or self.p.command_timeout_s} s")

    # ------------------------------------------------------------------ start-up
    def handshake(self) -> None:
        try:
            self.command(b"QT")
        except DeviceError:
            self.count("qt_unanswered")                  # SCIP 1.1 answers QT with 'E'; fine
        # a SCIP 1.1 unit switches ('0'); one in 2.0 says 0E
        try:
            rep = self.command(b"SCIP2.0")
            if rep.status not in (b"0", b"0E", b"00"):
                raise DeviceError(f"SCIP2.0 refused with status {rep.status!r}")
        except DeviceError:
            rep = self.command(b"SCIP2.0")
        self.command(b"QT")
        for cmd in (b"VV", b"PP", b"II"):
            rep = self.command(cmd, info=True)
            for line in rep.lines:
                key, _, value = line.decode("ascii", "replace").partition(":")
                self.info[key] = value
        self.amin = int(self.info.get("AMIN", 44))
        self.amax = int(self.info.get("AMAX", 725))
        self.dmax = int(self.info.get("DMAX", 5600))
        scan_rpm = float(self.info.get("SCAN", 600))
        self.timing.nominal_period_ms = 60000.0 / scan_rpm
        self.detail = (f"{self.info.get('MODL', '?')} firm {self.info.get('FIRM', '?')} "
                       f"serial {self.info.get('SERI', '?')}")
        self.log.info(f"laser: {self.detail}; steps {self.amin}..{self.amax}, DMAX {self.dmax} mm, "
                      f"{scan_rpm:.0f} rpm")

    def calibrate_clock(self) -> None:
        """TM0, n x TM1 round trips, TM2 (protocols.md A.6)."""
        self.timing.reset()  # a new connection: offsets and fits start again
        rep = self.command(b"TM0")
        if rep.status not in (b"00", b"02"):
            self.log.once("tm_refused", f"laser: TM0 refused ({rep.status!r}); timing from arrivals only")
            return
        samples = []
        for _ in range(self.p.tm_round_trips):
            h1 = host_ms()
            rep = self.command(b"TM1")
            h2 = host_ms()
            if rep.status == b"00" and rep.lines and len(rep.lines[0]) == 4:
                samples.append((h1, h2, scip.decode(rep.lines[0])))
        self.command(b"TM2")
        if samples:
            half = self.timing.calibrate(samples)
            self.log.info(f"laser: clock offset from {len(samples)} TM round trips, +-{half:.3f} ms")

    def start_stream(self) -> None:
        kind = "MD" if self.p.mode == "md" else "GD"
        if kind == "MD":
            self.request = scip.scan_request("MD", self.amin, self.amax, self.p.cluster,
                                             self.p.interval, 0)
            rep = self.command(self.request)
            if rep.status == b"00":
                self.mode = "md"
                self.last_frame = time.monotonic()
                return
            self.log.once("md_refused", f"laser: MD refused ({rep.status!r}); polling with GD")
        self.mode = "gd"
        rep = self.command(b"BM")
        if rep.status not in (b"00", b"02"):
            raise DeviceError(f"BM refused with status {rep.status!r}")
        self.request = scip.scan_request("GD", self.amin, self.amax, self.p.cluster)
        self.last_frame = time.monotonic()

    # ------------------------------------------------------------------ frames
    def handle_frame(self, block: bytes, arrival_ms: float) -> None:
        first = block.split(b"\n", 1)[0]
        if not scip.echo_matches(first, self.request):
            self.count("frames_unexpected")
            return
        try:
            rep = scip.parse_reply(block)
            if rep.status not in (scip.STATUS_DATA, scip.STATUS_OK):
                self.count("frames_error_status")
                self.log.once("frame_status", f"laser: frame with status {rep.status!r}")
                return
            scan = scip.decode_scan(rep, 3)
        except ChecksumError as e:
            self.count("frames_corrupt")
            self.log.once("frames_corrupt", f"laser: frame dropped, {e}")
            return
        except ScipError as e:
            self.count("frames_malformed")
            self.log.once("frames_malformed", f"laser: frame dropped, {e}")
            return
        cluster = max(self.p.cluster, 1)
        want = -(-(self.amax - self.amin + 1) // cluster)
        if len(scan.values) != want:
            self.count("frames_malformed")
            self.log.once("frames_length", f"laser: frame with {len(scan.values)} values, want {want}")
            return
        start_ms, unwrapped = self.timing.on_frame(arrival_ms, scan.timestamp_raw)
        self.last_frame = time.monotonic()
        self.on_scan({
            "scan_start_utime": int(round(start_ms * 1000.0)),
            "device_time_ms": unwrapped,
            "device_timestamp_raw": scan.timestamp_raw,
            "scan_period_s": self.timing.period_s,
            "first_step": self.amin,
            "last_step": self.amin + (want - 1) * cluster,
            "cluster": cluster,
            "ranges_mm": scan.values,
        })

    def stream(self) -> None:
        """Read frames until stop, stall or a device error."""
        next_poll = 0.0
        while not self.stop_event.is_set():
            now = time.monotonic()
            if self.mode == "gd" and now >= next_poll:
                self.write(self.request)
                next_poll = now + self.timing.nominal_period_ms / 1000.0
            data = self.read_some()
            arrival = host_ms()
            if self.splitter.overflows:
                self.count("garbage_overflows", self.splitter.overflows)
                self.splitter.overflows = 0
            for block in self.splitter.feed(data):
                self.handle_frame(block, arrival)
            if time.monotonic() - self.last_frame > self.p.stall_timeout_s:
                self.count("stream_stalls")
                self.log.once("stall", f"laser: no frame for {self.p.stall_timeout_s} s; restarting the stream")
                self.command(b"QT")
                self.start_stream()

    # ------------------------------------------------------------------ lifetime
    def bring_up(self) -> None:
        self.open()
        self.handshake()
        self.calibrate_clock()
        self.start_stream()

    def serve_until_lost(self) -> None:
        self.stream()

    def shutdown(self) -> None:
        if self.port is not None:
            try:
                self.write(b"QT\n")
            except DeviceError:
                pass
        self.close()
