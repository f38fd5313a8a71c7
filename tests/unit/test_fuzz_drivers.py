"""The drivers' read loops fed garbage over a real pty.  A fake device on the master side
of a pseudo-terminal answers the driver's start-up as the real one does, then mixes valid data with
hostile bytes (random blobs, one corrupted character, truncated frames, 20 kB without a terminator,
wrong lengths, error statuses).  The driver thread must stay alive, count what it refused, and every
scan it hands out must be exactly one the device sent (never silent garbage)."""
from __future__ import annotations

import os
import random
import sys
import threading
import time
import tty
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "reliability"))
import metrics  # noqa: E402

from tiltmap.laser_driver import scip  # noqa: E402
from tiltmap.service import Counters, Log  # noqa: E402

SECONDS = 4.0


def open_pty():
    master, slave = os.openpty()
    tty.setraw(slave)
    return master, os.ttyname(slave), slave


def values_for(ts: int) -> list[int]:
    return [(700 + 13 * i + ts) % 5000 + 20 for i in range(682)]


class FakeUrg(threading.Thread):
    """SCIP 2.0 URG-04LX on the master side; after MD, a frame every 50 ms, `hostile` of them not valid."""

    def __init__(self, master: int, seed: int, hostile: float = 0.5):
        super().__init__(daemon=True)
        self.m = master
        self.r = random.Random(seed)
        self.hostile = hostile
        self.stop = False
        self.streaming = None
        self.ts = 1000
        self.sent_valid: dict[int, list[int]] = {}
        self.kinds: dict[str, int] = {}

    def w(self, data: bytes):
        try:
            os.write(self.m, data)
        except OSError:
            pass

    def answer(self, cmd: bytes):
        echo = cmd
        if cmd in (b"QT", b"TM0", b"TM2", b"BM", b"RS"):
            self.w(scip.reply(echo, b"00"))
            if cmd == b"QT":
                self.streaming = None
        elif cmd == b"SCIP2.0":
            self.w(scip.reply(echo, b"0E"))
        elif cmd in (b"VV", b"PP", b"II"):
            info = {b"VV": [("VEND", "Hokuyo"), ("PROD", "URG-04LX"), ("FIRM", "3.4"), ("PROT", "SCIP 2.0"),
                            ("SERI", "H0")],
                    b"PP": [("MODL", "URG-04LX"), ("DMIN", "20"), ("DMAX", "5600"), ("ARES", "1024"),
                            ("AMIN", "44"), ("AMAX", "725"), ("AFRT", "384"), ("SCAN", "600")],
                    b"II": [("MODL", "URG-04LX"), ("LASR", "ON"), ("SCSP", "600"), ("MESM", "Normal"),
                            ("TIME", "000000"), ("STAT", "OK")]}[cmd]
            self.w(scip.reply(echo, b"00", b"".join(scip.info_line(k, v) for k, v in info)))
        elif cmd == b"TM1":
            self.w(scip.reply(echo, b"00", scip.with_sum(scip.encode(self.ts, 4)) + b"\n"))
        elif cmd.startswith(b"MD"):
            self.w(scip.reply(echo, b"00"))
            self.streaming = cmd
        else:
            self.w(scip.reply(echo, b"0E"))

    def frame(self):
        self.ts += 100
        vals = values_for(self.ts)
        good = scip.scan_frame(self.streaming, b"99", self.ts, vals, 3)
        if self.r.random() >= self.hostile:
            self.sent_valid[self.ts] = vals
            self.w(good)
            self.kinds["valid"] = self.kinds.get("valid", 0) + 1
            return
        kind = self.r.choice(["blob", "corrupt", "truncated", "flood", "short", "status", "lf_storm", "echo"])
        self.kinds[kind] = self.kinds.get(kind, 0) + 1
        if kind == "blob":
            self.w(bytes(self.r.randrange(256) for _ in range(self.r.randint(1, 300))))
        elif kind == "corrupt":
            b = bytearray(good)
            k = self.r.randrange(len(self.streaming) + 8, len(b) - 3)
            b[k] = (b[k] + self.r.randint(1, 63)) & 0xFF or 1
            if b[k] == 10:
                b[k] = 11
            self.w(bytes(b))
        elif kind == "truncated":
            self.w(good[:self.r.randrange(10, len(good) - 2)] + b"\n\n")
        elif kind == "flood":
            self.w(b"x" * 20000)
        elif kind == "short":
            self.w(scip.scan_frame(self.streaming, b"99", self.ts, vals[:600], 3))
        elif kind == "status":
            self.w(scip.reply(self.streaming, b"0D"))
        elif kind == "lf_storm":
            self.w(b"\n" * self.r.randint(2, 50))
        else:   # the echo's NN field (scans remaining) differs: still this stream's frame (A.5)
            self.sent_valid[self.ts] = vals
            self.w(scip.scan_frame(self.streaming[:13] + b"01" + self.streaming[15:], b"99", self.ts, vals, 3))

    def run(self):
        buf = bytearray()
        next_frame = time.monotonic()
        import select
        while not self.stop:
            r, _, _ = select.select([self.m], [], [], 0.01)
            if r:
                try:
                    buf += os.read(self.m, 4096)
                except OSError:
                    return
                for cmd in scip.split_commands(buf):
                    self.answer(cmd)
            if self.streaming and time.monotonic() >= next_frame:
                self.frame()
                next_frame = time.monotonic() + 0.05


def test_laser_driver_read_loop_survives_garbage():
    from tiltmap.laser_driver.driver import LaserDriver, LaserParams
    master, path, slave = open_pty()
    dev = FakeUrg(master, seed=7)
    dev.start()
    scans = []
    counters = Counters()
    stop = threading.Event()
    drv = LaserDriver(LaserParams(port=path, tm_round_trips=5, stall_timeout_s=2.0), scans.append,
                      counters, Log("laser_driver"), stop)
    th = threading.Thread(target=drv.run, daemon=True)
    th.start()
    try:
        time.sleep(SECONDS)
        alive = th.is_alive()
    finally:
        stop.set()
        th.join(timeout=5)
        dev.stop = True
        os.close(slave)
    bad = [s for s in scans if dev.sent_valid.get(s["device_timestamp_raw"]) != list(s["ranges_mm"])]
    if bad:
        metrics.finding("laser_driver.pty", f"{len(bad)} scans published that the device never sent validly, "
                        f"e.g. timestamp {bad[0]['device_timestamp_raw']} (kinds sent: {dev.kinds})")
    refused = sum(v for k, v in counters.items()
                  if k.startswith("frames_") or k in ("garbage_overflows", "bad_replies"))
    metrics.record("fuzz.laser_driver.pty.inputs", sum(dev.kinds.values()), "count")
    metrics.record("fuzz.laser_driver.pty.crashes", 0 if alive else 1, "count")
    metrics.record("fuzz.laser_driver.pty.silent_garbage", len(bad), "count")
    assert alive, "the laser driver's thread died"
    assert not bad, f"{len(bad)} scans handed out that the device never sent validly: {bad[0]['device_timestamp_raw']}"
    assert len(scans) >= 0.5 * dev.kinds.get("valid", 0) > 5, (len(scans), dev.kinds, dict(counters))
    assert refused >= 0.3 * (sum(dev.kinds.values()) - dev.kinds.get("valid", 0) - dev.kinds.get("lf_storm", 0)), \
        (dict(counters), dev.kinds)


class FakePtu(threading.Thread):
    """PTU-46 answering terse replies; `poison` maps a query to a hostile reply line."""

    def __init__(self, master: int, seed: int, noise: float = 0.2, poison: dict | None = None):
        super().__init__(daemon=True)
        self.m, self.r, self.noise, self.poison = master, random.Random(seed), noise, poison or {}
        self.stop = False
        self.replies = 0
        self.values = {"PR": "185.1428", "TR": "185.1428", "PN": "-3090", "PX": "3090", "TN": "-907",
                       "TX": "604", "PB": "0", "TB": "0", "PA": "2000", "TA": "2000", "PU": "4000", "TU": "4000",
                       "PL": "0", "TL": "0", "PS": "1000", "TS": "1000", "PP": "0", "TP": "0", "PD": "0", "TD": "0",
                       "PO": "0", "TO": "0"}

    def w(self, data):
        try:
            os.write(self.m, data)
        except OSError:
            pass

    def run(self):
        from tiltmap.ptu_driver import protocol
        import select
        buf = bytearray()
        while not self.stop:
            r, _, _ = select.select([self.m], [], [], 0.01)
            if not r:
                continue
            try:
                buf += os.read(self.m, 4096)
            except OSError:
                return
            for word in protocol.split_commands(buf):
                name = word.decode("ascii", "replace").upper()
                if self.r.random() < self.noise:        # garbage before the reply
                    self.w(bytes(self.r.randrange(256) for _ in range(self.r.randint(1, 80))) + b"\r\n")
                if name in self.poison:
                    self.w(self.poison[name])
                elif name in self.values:
                    self.w(f"* {self.values[name]}\r\n".encode())
                else:
                    self.w(b"*\r\n")
                self.replies += 1


def _run_ptu(poison=None, noise=0.3, seconds=SECONDS):
    from tiltmap.ptu_driver.driver import PtuDriver, PtuParams
    master, path, slave = open_pty()
    dev = FakePtu(master, seed=3, noise=noise, poison=poison)
    dev.start()
    counters = Counters()
    stop = threading.Event()
    errors = []
    drv = PtuDriver(PtuParams(port=path, reply_timeout_s=0.3), counters, Log("ptu_driver"), stop,
                    on_motion=lambda *a: None, on_state=lambda *a: None, on_error=lambda *a: errors.append(a))
    died = []

    def target():
        try:
            drv.run()
        except BaseException as e:  # noqa: BLE001 - what kills the thread is the finding
            died.append(e)
            raise

    th = threading.Thread(target=target, daemon=True)
    th.start()
    try:
        time.sleep(seconds)
        alive = th.is_alive()
    finally:
        stop.set()
        th.join(timeout=5)
        dev.stop = True
        os.close(slave)
    return alive, died, counters, dev


def test_ptu_driver_read_loop_survives_garbage_lines():
    alive, died, counters, dev = _run_ptu()
    metrics.record("fuzz.ptu_driver.pty.inputs", dev.replies, "count")
    metrics.record("fuzz.ptu_driver.pty.crashes", 0 if alive else 1, "count")
    assert alive, f"the PTU driver's thread died: {died!r}"
    assert dev.replies > 20
    assert counters.get("ptu_lines_skipped", 0) + counters.get("ptu_garbage", 0) > 0, dict(counters)


@pytest.mark.parametrize("reply", [b"* " + b"9" * 400 + b"\r\n", b"* 0\r\n"], ids=["huge_number", "zero_resolution"])
def test_ptu_driver_survives_hostile_reply_values(reply):
    """A reply with a 400-digit number to the position query (OverflowError in PtuReply.value) and
    a resolution of 0 arc-seconds per step: the driver must refuse the unit (device error, retry),
    not lose its thread."""
    poison = {"PP": reply} if reply.startswith(b"* 9") else {"PR": reply, "TR": reply}
    alive, died, counters, dev = _run_ptu(poison=poison, noise=0.0, seconds=3.0)
    metrics.record(f"fuzz.ptu_driver.pty.{'huge' if b'9' * 10 in reply else 'zero_res'}.crashes",
                   0 if alive else 1, "count")
    if not alive:
        text = (f"PtuDriver.run thread died on reply {reply[:24]!r}...: {died[0]!r} "
                f"(services/ptu_driver/driver.py run() catches DeviceError/OSError/SerialException/"
                f"PtuProtocolError/ValueError only; protocol.py PtuReply.value int(float(...)))")
        metrics.finding("ptu_driver.pty", text)
        pytest.fail("FINDING: " + text)
