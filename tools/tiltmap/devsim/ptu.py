"""The PTU-46 emulator: the Directed Perception ASCII command set on a pseudo-terminal
(the maker's command reference, and what MRPT's CPtuDPerception expects of it): echo of every
character as it arrives, terse/verbose feedback, limits with their `!` errors, immediate/slaved
execution, await, halt, reset, and each axis moved by devsim's own stepper physics (stepper.py: a
controller stepped at a fine tick, independent of the driver's closed-form model of a move), with
an optional latency and jitter between a command and the instant the controller acts on it."""
from __future__ import annotations

import math
import select
import threading
from dataclasses import dataclass

import numpy as np

from tiltmap.ptu_driver import protocol
from tiltmap.ptu_driver.protocol import PtuCommand, PtuProtocolError, verbose_text

from .clock import SimClock
from .link import PtyLink
from .stepper import DEFAULT_TICK_S, StepperAxis

VERSION = "Pan-Tilt Controller v2.14.0, (C)2006 Directed Perception, Inc., All Rights Reserved"
ARCSEC_PER_STEP = 46.2857          # PTU-46-17.5: 0.012857 deg a step (configurable)


@dataclass
class PtuModel:
    """The unit's factory settings (steps, steps/s, steps/s^2)."""
    resolution_arcsec: float = ARCSEC_PER_STEP
    pan_limits_deg: tuple[float, float] = (-159.0, 159.0)
    tilt_limits_deg: tuple[float, float] = (-47.0, 31.0)
    base_speed: int = 1000
    accel: int = 8000
    desired_speed: int = 2000
    upper_speed: int = 12000
    lower_speed: int = 31
    reset_s: float = 1.5           # a reset calibration (limit hits spread over it, gaps < 1 s)
    command_ms: float = 0.0        # processing time of one command (input waits meanwhile)
    # between the reply to a motion command and the instant the controller acts on it: the
    # latency plus a jitter uniform in [0, jitter] per command (0 = at once)
    command_latency_s: float = 0.0
    command_jitter_s: float = 0.0
    tick_s: float = DEFAULT_TICK_S  # the stepper controller's update period
    # how far back an axis' position can still be asked for (s): the laser asks within its frame;
    # a test that judges a whole move afterwards asks for more (math.inf: all of it)
    history_s: float = 10.0


@dataclass
class Axis:
    name: str                      # "P" or "T"
    min_pos: int
    max_pos: int
    speed: int
    base: int
    accel: int
    upper: int
    lower: int
    model: StepperAxis             # the axis' physics (steps, seconds)
    target: int = 0
    version: int = 0               # +1 on every move: lets the laser know its readings are stale
    last_command_t: float = 0.0    # when the controller acted on the last motion command

    def state(self, t: float) -> tuple[float, float]:
        return self.model.state(t)

    def positions(self, times: np.ndarray) -> np.ndarray:
        """Vectorised position at many instants (the laser's readings)."""
        return self.model.positions(times)


class PtuEmulator:
    def __init__(self, link: PtyLink, clock: SimClock, model: PtuModel | None = None,
                 fail_commands: set[str] | None = None, counters=None, seed: int = 0):
        self.link, self.clock = link, clock
        self.model = model or PtuModel()
        self.rng = np.random.default_rng(seed + 104729)
        self.last_effect = -math.inf   # the controller acts on commands in their order
        self.fail_commands = {c.upper() for c in (fail_commands or set())}
        self.counters = counters if counters is not None else {}
        self.stop_event = threading.Event()
        self.res_rad = math.radians(self.model.resolution_arcsec / 3600.0)
        self.inbuf = bytearray()
        self.word = bytearray()
        self.out: list[tuple[float, bytes]] = []
        self.busy_until = 0.0          # await / reset / processing: input waits
        self.pending_await = False     # an `A` waiting for both axes to come to rest
        self.await_from = 0.0          # ... and not answered before this instant
        self.power_on(self.clock.now())

    # ------------------------------------------------------------------ state
    def steps_of_deg(self, d: float) -> int:
        return int(math.floor(d * 3600.0 / self.model.resolution_arcsec + 1e-9)) if d >= 0 else \
            int(math.ceil(d * 3600.0 / self.model.resolution_arcsec - 1e-9))

    def power_on(self, t: float) -> None:
        m = self.model
        self.echo = True
        self.verbose = True
        self.immediate = True
        self.limits = True
        self.velocity_mode = False
        self.axes = {}
        for name, lim in (("P", m.pan_limits_deg), ("T", m.tilt_limits_deg)):
            stepper = StepperAxis(t, 0.0, m.desired_speed, m.base_speed, m.accel, m.tick_s,
                                  keep_s=m.history_s)
            self.axes[name] = Axis(name, self.steps_of_deg(lim[0]), self.steps_of_deg(lim[1]),
                                   m.desired_speed, m.base_speed, m.accel, m.upper_speed,
                                   m.lower_speed, stepper, last_command_t=t)
        self.last_effect = t
        self.pending_await = False
        self.generation = getattr(self, "generation", 0) + 1000
        self.slaved_targets: dict[str, int] = {}

    @property
    def version(self) -> int:
        return sum(ax.version for ax in self.axes.values()) + self.generation

    def pan_tilt_at(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """True pan and tilt (rad) at the given simulation instants."""
        return (self.axes["P"].positions(times) * self.res_rad,
                self.axes["T"].positions(times) * self.res_rad)

    def count(self, name: str, n: int = 1) -> None:
        self.counters[name] = self.counters.get(name, 0) + n

    # ------------------------------------------------------------------ I/O loop
    def send(self, data: bytes, t: float) -> None:
        due = max(t, self.out[-1][0]) if self.out else t
        self.out.append((due, data))

    def step(self, timeout: float) -> None:
        fd = self.link.master
        if fd is None:
            self.stop_event.wait(min(timeout, 0.05))
            self.inbuf.clear()
            self.word.clear()
            return
        try:
            r, _, _ = select.select([fd], [], [], max(timeout, 0.0))
        except (OSError, ValueError):
            r = []
        if r:
            data = self.link.read()
            self.count("ptu_bytes_in", len(data))
            self.inbuf += data
            if len(self.inbuf) > 4096:
                self.inbuf.clear()
                self.count("ptu_garbage")
        self.process_input()
        now = self.clock.now()
        if self.pending_await:
            self.check_await(now)
        while self.out and self.out[0][0] <= now:
            self.link.write(self.out.pop(0)[1])

    def next_event(self, now: float) -> float:
        t = now + 0.05
        if self.out:
            t = min(t, self.out[0][0])
        if self.inbuf and self.busy_until > now:
            t = min(t, self.busy_until)
        if self.pending_await:
            t = min(t, now + 0.01)
        return t

    def run(self) -> None:
        while not self.stop_event.is_set():
            now = self.clock.now()
            self.step(min(max(self.next_event(now) - now, 0.0), 0.05))

    def process_input(self) -> None:
        """Echo each character as it arrives (CR as CR LF) and run each delimited command."""
        while self.inbuf:
            now = self.clock.now()
            if self.busy_until > now:
                return                      # the unit is awaiting / resetting: bytes wait
            c = self.inbuf[0]
            del self.inbuf[0]
            if self.echo:
                self.send(b"\r\n" if c == 0x0D else bytes([c]), now)
            if c in protocol.DELIMITERS:
                if self.word:
                    text = bytes(self.word)
                    self.word.clear()
                    t = now + self.model.command_ms / 1000.0
                    self.busy_until = t
                    self.execute(text, t)
            else:
                self.word.append(c)
                if len(self.word) > 64:
                    self.word.clear()
                    self.send(b"! Illegal command\r\n", now)

    # ------------------------------------------------------------------ commands
    def ok(self, t: float, text: str | None = None) -> None:
        self.send(b"*\r\n" if text is None else f"* {text}\r\n".encode(), t)

    def err(self, t: float, text: str) -> None:
        self.count("ptu_refused")
        self.send(f"! {text}\r\n".encode(), t)

    def query(self, t: float, cmd: str, axis: str, value) -> None:
        self.ok(t, verbose_text(cmd, axis, value) if self.verbose else str(value))

    def execute(self, text: bytes, t: float) -> None:
        self.count("ptu_commands")
        try:
            cmd = protocol.parse_command(text)
        except PtuProtocolError:
            self.err(t, "Illegal command")
            return
        if cmd.name in self.fail_commands or (cmd.name + ("" if cmd.value is None else "=")) in self.fail_commands:
            self.err(t, "Axis Error (devsim fault)")
            return
        if cmd.axis:
            self.axis_command(cmd, t)
        else:
            self.plain_command(cmd, t)

    def axis_command(self, cmd: PtuCommand, t: float) -> None:
        ax = self.axes[cmd.axis]
        what, v = cmd.name[1], cmd.value
        name = protocol.AXIS_NAME[cmd.axis]
        pos, vel = ax.state(t)
        if v is None:
            value = {"P": int(round(pos)), "O": ax.target, "S": ax.speed, "D": int(round(abs(vel))),
                     "A": ax.accel, "B": ax.base, "U": ax.upper, "L": ax.lower, "N": ax.min_pos,
                     "X": ax.max_pos, "R": f"{self.model.resolution_arcsec:.4f}"}[what]
            self.query(t, what, cmd.axis, value)
            return
        if what in ("P", "O"):
            target = v if what == "P" else int(round(pos)) + v
            if self.limits and target > ax.max_pos:
                self.err(t, f"Maximum allowable {name} position is {ax.max_pos}")
                return
            if self.limits and target < ax.min_pos:
                self.err(t, f"Minimum allowable {name} position is {ax.min_pos}")
                return
            if self.immediate:
                self.move(ax, target, t)
            else:
                self.slaved_targets[cmd.axis] = target
            self.ok(t)
        elif what in ("S", "D"):
            speed = v if what == "S" else ax.speed + v
            if speed > ax.upper:
                self.err(t, f"{name} speed cannot exceed {ax.upper} positions/sec")
                return
            if speed < ax.lower:
                self.err(t, f"Motor speed cannot be less than {ax.lower} pos/sec")
                return
            ax.speed = speed                            # changeable on the fly
            te = self.effect_time(t)
            moving = ax.model.moving(te)
            ax.model.command(te, speed=float(speed), base=float(ax.base), accel=float(ax.accel))
            ax.last_command_t = te
            if moving:
                ax.version += 1
                self.count("ptu_moves")
            self.ok(t)
        elif what == "A":
            if v <= 0:
                self.err(t, f"Value out of range: {name} acceleration")
                return
            ax.accel = v                                # takes effect from the next move
            self.ok(t)
        elif what == "B":
            if v < 0 or v > ax.upper:
                self.err(t, f"Value out of range: {name} base speed")
                return
            ax.base = v
            self.ok(t)
        elif what == "U":
            if v <= 0 or v < ax.base:
                self.err(t, f"Value out of range: {name} upper speed")
                return
            ax.upper = v
            self.ok(t)
        elif what == "L":
            if v < 0 or v > ax.upper:
                self.err(t, f"Value out of range: {name} lower speed")
                return
            ax.lower = v
            self.ok(t)
        else:                                           # N, X, R are read-only here
            self.err(t, "Illegal command argument")

    def effect_time(self, t: float) -> float:
        """When the controller acts on a motion command answered at t: after the latency and
        its jitter, and never before the command before it."""
        m = self.model
        jitter = self.rng.uniform(0.0, m.command_jitter_s) if m.command_jitter_s > 0 else 0.0
        self.last_effect = max(t + m.command_latency_s + jitter, self.last_effect)
        return self.last_effect

    def move(self, ax: Axis, target: int, t: float) -> None:
        """A new target from the state the axis has when the controller acts (speed, base speed
        and acceleration as set now)."""
        ax.target = target
        te = self.effect_time(t)
        ax.model.command(te, target=float(target), speed=float(ax.speed), base=float(ax.base),
                         accel=float(ax.accel))
        ax.last_command_t = te
        ax.version += 1
        self.count("ptu_moves")

    def check_await(self, now: float) -> None:
        """`A` answers once both axes are at rest (the model is integrated a little ahead, so
        the reply leaves at the instant they stop)."""
        ends = [ax.model.rest_time(now + 0.1) for ax in self.axes.values()]
        if any(e is None for e in ends):
            return
        end = max(ends + [self.await_from])
        self.pending_await = False
        self.busy_until = end
        self.ok(end)

    def plain_command(self, cmd: PtuCommand, t: float) -> None:
        n = cmd.name
        if n == "A":
            if not self.immediate:
                for axis, target in self.slaved_targets.items():
                    self.move(self.axes[axis], target, t)
                self.slaved_targets.clear()
            self.await_from = max([t] + [ax.last_command_t for ax in self.axes.values()])
            self.pending_await = True
            self.busy_until = math.inf
            self.check_await(self.clock.now())
        elif n == "I":
            self.immediate = True
            self.ok(t)
        elif n == "S":
            self.immediate = False
            self.ok(t)
        elif n in ("H", "HP", "HT"):
            for axis in ("P", "T") if n == "H" else (n[1],):
                ax = self.axes[axis]
                te = self.effect_time(t)
                moving = ax.model.moving(te)
                stop = ax.model.halt(te)                # brake at a to the base speed, stop
                ax.last_command_t = te
                if moving:
                    ax.target = int(round(stop))
                    ax.version += 1
                    self.count("ptu_moves")
            self.ok(t)
        elif n in ("R", "RP", "RT"):
            self.reset(t, "PT" if n == "R" else n[1])
        elif n in ("RE", "RD", "DS", "DR", "DF", "CI"):
            if n == "CI":
                self.velocity_mode = False
            self.ok(t)
        elif n == "CV":
            self.velocity_mode = True
            self.ok(t)
        elif n == "C":
            self.ok(t, ("Pure velocity control mode" if self.velocity_mode else
                        "Independent control mode") if self.verbose else
                    ("v" if self.velocity_mode else "i"))
        elif n in ("L", "LE", "LD"):
            if n == "L":
                self.ok(t, ("Limit bounds are ENABLED (soft limits enabled)" if self.limits else
                            "Limit bounds are DISABLED") if self.verbose else
                        ("E" if self.limits else "D"))
            else:
                self.limits = n == "LE"
                self.ok(t)
        elif n in ("E", "EE", "ED"):
            if n == "E":
                self.ok(t, "Echoing enabled" if self.echo else "Echoing disabled")
            else:
                self.echo = n == "EE"
                self.ok(t)
        elif n in ("F", "FV", "FT"):
            if n == "F":
                self.ok(t, "ASCII verbose mode" if self.verbose else "ASCII terse mode")
            else:
                self.verbose = n == "FV"
                self.ok(t)
        elif n == "V":
            self.ok(t, VERSION)
        elif n == "O":
            self.ok(t, "Input 30 VDC @ 86 degF" if self.verbose else "30 86")
        elif n in protocol.POWER_COMMANDS:
            self.ok(t) if cmd.letter else self.ok(t, "Regular" if self.verbose else "R")
        else:
            self.err(t, "Illegal command")

    def reset(self, t: float, axes: str) -> None:
        """Reset calibration: each axis hits its limits (`!T!T` then `!P!P`), then rests at 0."""
        hits = [c for a in ("T", "P") if a in axes for c in (a, a)]
        dt = self.model.reset_s / (len(hits) + 1)
        for k, a in enumerate(hits):
            self.send(f"!{a}".encode(), t + dt * (k + 1))
        end = max(t + self.model.reset_s, self.last_effect)
        self.last_effect = end
        for a in axes:
            ax = self.axes[a]
            ax.model.place(end, 0.0)
            ax.last_command_t = end
            ax.version += 1
            ax.target = 0
        self.busy_until = end
        self.send(b"*\r\n", end)
        self.count("ptu_resets")
