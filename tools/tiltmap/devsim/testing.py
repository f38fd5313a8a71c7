"""Helpers for the device tests (tests/*/test_devsim_*, test_laser_*, test_ptu_*): emulators in
this process on real pseudo-terminals, and devsim / the drivers as processes on a test bus."""
from __future__ import annotations

import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

from tiltmap import paths
from tiltmap.scene import Scene

from .clock import DeviceClock, SimClock
from .link import PtyLink
from .physics import LaserPhysics
from .ptu import PtuEmulator, PtuModel
from .urg import UrgEmulator, UrgFaults

OFFICE = paths.SCENES / "office.json"
DEVSIM = paths.REPO / "tools" / "devsim"
PYTHON = sys.executable


class LocalDevices:
    """Both emulators in background threads on ptys under `workdir` (no LCM), in the ideal world
    unless told otherwise.  `truth` collects on_truth's keyword arguments for every frame sent
    (`beams` is the frame's physics.Measurement)."""

    def __init__(self, workdir: Path, scene: Path = OFFICE, noise_scale: float = 0.0,
                 faults: UrgFaults | None = None, model: PtuModel | None = None,
                 scip1: bool = False, offset_ms: float = 0.0, drift_ppm: float = 0.0,
                 fail_commands=None, period_jitter_ms: float = 0.0,
                 period_lock_revs: float = float("inf")):
        self.scene = Scene.load(scene)
        self.clock = SimClock()
        self.counters: dict = {}
        self.truth: list[dict] = []
        self.ptu_link = PtyLink(Path(workdir) / "ptu")
        self.laser_link = PtyLink(Path(workdir) / "laser")
        self.ptu = PtuEmulator(self.ptu_link, self.clock, model, fail_commands, self.counters)
        physics = LaserPhysics(self.scene, self.ptu.pan_tilt_at, noise_scale, 0)
        self.urg = UrgEmulator(self.laser_link, self.clock, DeviceClock(offset_ms, drift_ppm),
                               physics, faults, 0, scip1, lambda **kw: self.truth.append(kw),
                               self.counters, state_version=lambda: self.ptu.version,
                               period_jitter_ms=period_jitter_ms,
                               period_lock_revs=period_lock_revs)
        self.stop = threading.Event()
        self.threads = []

    def __enter__(self):
        for dev in (self.ptu, self.urg):
            dev.link.plug()
            dev.stop_event = self.stop
            th = threading.Thread(target=self._loop, args=(dev,), daemon=True)
            th.start()
            self.threads.append(th)
        return self

    def _loop(self, dev):
        while not self.stop.is_set():
            now = self.clock.now()
            dev.step(min(max(dev.next_event(now) - now, 0.0), 0.02))

    def __exit__(self, *exc):
        self.stop.set()
        for th in self.threads:
            th.join(timeout=2)
        self.ptu_link.unplug()
        self.laser_link.unplug()


def wait_for_path(path: Path, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not os.path.exists(path):
        if time.monotonic() > deadline:
            raise TimeoutError(f"{path} did not appear within {timeout} s")
        time.sleep(0.02)


def spawn_devsim(bus, workdir: Path, *extra, scene: Path = OFFICE, name: str = "devsim",
                 laser: bool = True, ptu: bool = True):
    """devsim on the bus; returns (process, laser link, ptu link) once the links exist."""
    workdir = Path(workdir)
    laser_link, ptu_link = workdir / "laser", workdir / "ptu"
    args = [DEVSIM, "--scene", scene]
    if laser:
        args += ["--laser-link", laser_link]
    if ptu:
        args += ["--ptu-link", ptu_link]
    p = bus.spawn(args + list(extra), name)
    for link, want in ((laser_link, laser), (ptu_link, ptu)):
        if want:
            wait_for_path(link)
    return p, laser_link, ptu_link


def spawn_laser_driver(bus, port: Path, *sets: str, name: str = "laser_driver"):
    args = [PYTHON, "-m", "tiltmap.laser_driver", "--port", port]
    for s in sets:
        args += ["--set", s]
    return bus.spawn(args, name)


def spawn_ptu_driver(bus, port: Path, *sets: str, name: str = "ptu_driver"):
    args = [PYTHON, "-m", "tiltmap.ptu_driver", "--port", port]
    for s in sets:
        args += ["--set", s]
    return bus.spawn(args, name)


def counters_of(listener, name: str) -> dict:
    """The latest heartbeat counters of service `name` seen by a listener of HEARTBEAT."""
    beats = [h for h in listener.messages["HEARTBEAT"] if h.name == name]
    if not beats:
        return {}
    h = beats[-1]
    return dict(zip(h.counter_names, h.counter_values))


def ptu_command(kind: int, axes: int, pan: float = 0.0, tilt: float = 0.0, pan_speed: float = 0.0,
                tilt_speed: float = 0.0, request_id: int = 1):
    from tiltmap_lcm import ptu_command_t
    c = ptu_command_t()
    c.utime = int(time.time() * 1e6)
    c.request_id = request_id
    c.sender = "test"
    c.kind = kind
    c.axes = axes
    c.pan, c.tilt = pan, tilt
    c.pan_speed_rad_s, c.tilt_speed_rad_s = pan_speed, tilt_speed
    return c


def tilt_formula(tau: np.ndarray, init: float, end: float, v: float, vb: float, a: float) -> np.ndarray:
    """DESIGN §4 written out once more, independently of tiltmap.ptu_driver.profile, for the tests
    that judge the emulator by it."""
    tau = np.asarray(tau, dtype=float)
    D = abs(end - init)
    s = 1.0 if end >= init else -1.0
    out = np.empty_like(tau)
    if v <= vb:
        out = init + s * v * np.clip(tau, 0, D / v)
    else:
        ta = (v - vb) / a
        da = vb * ta + a * ta * ta / 2
        if 2 * da >= D:
            tm = (-vb + np.sqrt(vb * vb + a * D)) / a
            vm = vb + a * tm
            x = np.clip(tau, 0, 2 * tm)
            up = init + s * (vb * x + a * x * x / 2)
            y = x - tm
            down = (init + end) / 2 + s * (vm * y - a * y * y / 2)
            out = np.where(x <= tm, up, down)
        else:
            tb = ta + (D - 2 * da) / v
            x = np.clip(tau, 0, tb + ta)
            acc = init + s * (vb * x + a * x * x / 2)
            cruise = init + s * (da + v * (x - ta))
            y = x - tb
            dec = init + s * (da + v * (tb - ta)) + s * (v * y - a * y * y / 2)
            out = np.where(x <= ta, acc, np.where(x <= tb, cruise, dec))
    return np.where(tau < 0, init, out)
