"""The PTU-46 driver's serial side: initialise the unit, execute commands (a move command always
goes before a position poll: the unit handles about 10 commands a second), poll positions,
describe every move it starts (the shared profile model), reopen the port with backoff.
LCM lives in __main__.py; this class talks to it through callbacks, so tests drive it alone."""
from __future__ import annotations

import math
import queue
import time
from dataclasses import dataclass, field

import serial

from . import protocol
from .profile import AxisMove, retarget, stopping_point
from .protocol import PtuProtocolError, PtuReply
from tiltmap.device_link import DeviceError, ReconnectingDevice

# error_t codes on ERRORS
E_LIMIT = 1            # outside the unit's position or speed limits
E_REFUSED = 2          # the unit answered `!`
E_NOT_CONNECTED = 3
E_BAD_COMMAND = 4

MOVE_ABSOLUTE, MOVE_RELATIVE, SET_SPEED, SET_ACCELERATION, SET_BASE_SPEED, HALT = 1, 2, 3, 4, 5, 6
AXIS_BITS = {"P": 1, "T": 2}
AXIS_NAMES = {"P": "pan", "T": "tilt"}



class Refused(Exception):
    def __init__(self, code: int, reason: str):
        super().__init__(reason)
        self.code, self.reason = code, reason


@dataclass
class PtuParams:
    port: str
    baud: int = 9600
    reply_timeout_s: float = 1.0
    poll_hz: float = 10.0            # position queries per second (both axes together)
    state_hz: float = 10.0
    backoff_min_s: float = 0.2
    backoff_max_s: float = 2.0
    # 0: keep what the unit has
    base_speed: dict = field(default_factory=lambda: {"P": 0, "T": 0})
    accel: dict = field(default_factory=lambda: {"P": 0, "T": 0})
    upper_speed: dict = field(default_factory=lambda: {"P": 0, "T": 0})
    speed: dict = field(default_factory=lambda: {"P": 0, "T": 0})


@dataclass
class AxisState:
    name: str
    resolution_rad: float = 0.0
    min_steps: int = 0
    max_steps: int = 0
    speed: int = 0
    base: int = 0
    accel: int = 0
    upper: int = 0
    lower: int = 0
    position: int = 0                # last read
    position_utime: int = 0
    target: int = 0
    move: AxisMove | None = None     # the driver's model of the move in force (host seconds)

    def model(self, t: float) -> tuple[float, float]:
        if self.move is None:
            return float(self.position), 0.0
        return self.move.state(t)

    def moving(self, t: float) -> bool:
        return self.move is not None and self.move.moving(t)


def now_us() -> int:
    return int(time.time() * 1e6)


class PtuDriver(ReconnectingDevice):
    device_name = "ptu"
    reconnected_message = "reconnected"

    def __init__(self, params: PtuParams, counters, log, stop_event, on_motion, on_state, on_error):
        self.p = params
        self.counters = counters
        self.log = log
        self.stop_event = stop_event
        self.on_motion, self.on_state, self.on_error = on_motion, on_state, on_error
        self.port: serial.Serial | None = None
        self.commands: queue.Queue = queue.Queue()
        self.axes = {a: AxisState(a) for a in ("P", "T")}
        self.connected = False
        self.state = "starting"
        self.detail = ""
        self.motion_seq = 0
        self.rx = bytearray()

    # ------------------------------------------------------------------ serial
    def open(self) -> None:
        self.port = serial.Serial(self.p.port, self.p.baud, timeout=0.02, write_timeout=1.0)
        self.rx.clear()

    def close(self) -> None:
        self.connected = False
        if self.port is not None:
            try:
                self.port.close()
            except (OSError, serial.SerialException):
                pass
        self.port = None

    def transact(self, name: str, value: int | None = None) -> tuple[PtuReply, int, int]:
        """One command and its reply line: (reply, host us before the write, after the reply)."""
        data = protocol.command(name, value)
        try:
            before = now_us()
            self.port.write(data)
            deadline = time.monotonic() + self.p.reply_timeout_s
            while True:
                k = self.rx.find(b"\n")
                if k >= 0:
                    line = bytes(self.rx[:k + 1])
                    del self.rx[:k + 1]
                    try:
                        reply = protocol.parse_reply_line(line)
                    except PtuProtocolError:
                        self.counters.count("ptu_lines_skipped")
                        continue
                    after = now_us()
                    return reply, before, after
                if time.monotonic() > deadline:
                    raise DeviceError(f"no reply to {data!r} within {self.p.reply_timeout_s} s")
                chunk = self.port.read(max(self.port.in_waiting, 1))
                self.rx += chunk
                if len(self.rx) > 4096:
                    self.rx.clear()
                    self.counters.count("ptu_garbage")
        except (OSError, serial.SerialException, TypeError, AttributeError) as e:
            raise DeviceError(f"serial: {e}") from e

    def ask(self, name: str, value: int | None = None) -> PtuReply:
        reply, _, _ = self.transact(name, value)
        if not reply.ok:
            raise DeviceError(f"{name}{'' if value is None else value}: unit says ! {reply.text}")
        return reply

    # ------------------------------------------------------------------ start-up
    def initialise(self) -> None:
        self.port.reset_input_buffer()
        self.ask("ED")                        # echo off (the reply to this one still has its echo)
        self.ask("FT")                        # terse
        self.ask("I")                         # immediate execution
        for a, ax in self.axes.items():
            for key, setting in (("B", self.p.base_speed), ("A", self.p.accel),
                                 ("U", self.p.upper_speed), ("S", self.p.speed)):
                if setting.get(a):
                    self.ask(a + key, int(setting[a]))
            ax.resolution_rad = math.radians(self.ask(a + "R").number / 3600.0)
            ax.min_steps = self.ask(a + "N").value
            ax.max_steps = self.ask(a + "X").value
            ax.base = self.ask(a + "B").value
            ax.accel = self.ask(a + "A").value
            ax.upper = self.ask(a + "U").value
            ax.lower = self.ask(a + "L").value
            ax.speed = self.ask(a + "S").value
            reply, _, after = self.transact(a + "P")
            ax.position = ax.target = reply.value
            ax.position_utime = after
            ax.move = None
        pa, ta = self.axes["P"], self.axes["T"]
        self.detail = (f"PTU {math.degrees(pa.resolution_rad) * 3600:.4f}\"/step pan, "
                       f"{math.degrees(ta.resolution_rad) * 3600:.4f}\"/step tilt; pan "
                       f"{pa.min_steps}..{pa.max_steps}, tilt {ta.min_steps}..{ta.max_steps} steps")
        self.log.info(f"ptu: {self.detail}; base {pa.base}/{ta.base}, accel {pa.accel}/{ta.accel}, "
                      f"upper {pa.upper}/{ta.upper} steps/s")

    # ------------------------------------------------------------------ moves
    def start_motion(self, ax: AxisState, target: int, request_id: int, command: str,
                     value: int) -> None:
        """Send a command that starts (or reshapes) a move and describe the move it starts."""
        reply, before, after = self.transact(command, value)
        if not reply.ok:
            self.counters.count("ptu_refused_by_unit")
            raise Refused(E_REFUSED, f"{command}{value}: unit says ! {reply.text}")
        t0_us = (before + after) // 2
        t0 = t0_us / 1e6
        prev = ax.move
        move = retarget(prev, t0, float(target), float(ax.speed), float(ax.base), float(ax.accel),
                        rest_position=float(ax.position))
        ax.move = move
        ax.target = target
        self.motion_seq += 1
        self.counters.count("motions")
        res = ax.resolution_rad
        self.on_motion({
            "seq": self.motion_seq, "request_id": request_id, "axis": AXIS_BITS[ax.name],
            "t0_before_utime": before, "t0_after_utime": after, "t0_utime": t0_us,
            "from_steps": int(round(move.p0)), "to_steps": target, "speed_steps_s": ax.speed,
            "base_speed_steps_s": ax.base, "accel_steps_s2": ax.accel,
            "start_speed_steps_s": int(round(move.u0)),
            "from_rad": move.p0 * res, "to_rad": target * res, "speed_rad_s": ax.speed * res,
            "base_speed_rad_s": ax.base * res, "accel_rad_s2": ax.accel * res,
            "start_speed_rad_s": move.u0 * res, "resolution_rad": res,
        })

    def steps(self, ax: AxisState, rad: float) -> int:
        return int(round(rad / ax.resolution_rad))

    def execute(self, cmd) -> None:
        """A ptu_command_t; raises Refused with the reason for the error_t."""
        if not self.connected:
            raise Refused(E_NOT_CONNECTED, f"{self.p.port} is not connected")
        axes = [a for a in ("P", "T") if cmd.axes & AXIS_BITS[a]]
        if not axes and cmd.kind != HALT:
            raise Refused(E_BAD_COMMAND, "no axis selected (axes mask)")
        values = {"P": cmd.pan, "T": cmd.tilt}
        speeds = {"P": cmd.pan_speed_rad_s, "T": cmd.tilt_speed_rad_s}
        for a in axes:
            if not math.isfinite(values[a]) or not math.isfinite(speeds[a]):
                raise Refused(E_BAD_COMMAND, f"{AXIS_NAMES[a]} value is not finite")
        if cmd.kind in (MOVE_ABSOLUTE, MOVE_RELATIVE):
            plan = {}
            for a in axes:                             # check everything before moving anything
                ax = self.axes[a]
                target = self.steps(ax, values[a]) + (ax.target if cmd.kind == MOVE_RELATIVE else 0)
                if target > ax.max_steps or target < ax.min_steps:
                    which = "maximum" if target > ax.max_steps else "minimum"
                    limit = ax.max_steps if target > ax.max_steps else ax.min_steps
                    raise Refused(E_LIMIT, f"{AXIS_NAMES[a]} target {target * ax.resolution_rad:.5f} rad "
                                           f"({target} steps) is beyond the {which} {AXIS_NAMES[a]} "
                                           f"position {limit} steps ({limit * ax.resolution_rad:.5f} rad)")
                speed = None
                if speeds[a] > 0:
                    speed = self.checked_speed(ax, speeds[a])
                plan[a] = (target, speed)
            for a, (target, speed) in plan.items():
                ax = self.axes[a]
                if speed is not None and speed != ax.speed:
                    if ax.moving(time.time()):
                        # a new speed reshapes the move in progress: that is a move too
                        ax.speed = speed
                        self.start_motion(ax, ax.target, cmd.request_id, a + "S", speed)
                    else:
                        self.ask(a + "S", speed)
                        ax.speed = speed
                self.start_motion(ax, target, cmd.request_id, a + "P", target)
        elif cmd.kind == SET_SPEED:
            for a in axes:
                ax = self.axes[a]
                speed = self.checked_speed(ax, values[a])
                ax.speed = speed
                if ax.moving(time.time()):
                    self.start_motion(ax, ax.target, cmd.request_id, a + "S", speed)
                else:
                    self.ask(a + "S", speed)
        elif cmd.kind in (SET_ACCELERATION, SET_BASE_SPEED):
            key = "A" if cmd.kind == SET_ACCELERATION else "B"
            for a in axes:
                ax = self.axes[a]
                v = int(round(values[a] / ax.resolution_rad))
                if v <= 0 and key == "A" or v < 0:
                    raise Refused(E_BAD_COMMAND, f"{AXIS_NAMES[a]} value {values[a]} must be positive")
                if key == "B" and v > ax.upper:
                    raise Refused(E_LIMIT, f"{AXIS_NAMES[a]} base speed {v} steps/s exceeds the upper "
                                           f"speed limit {ax.upper} steps/s")
                reply, _, _ = self.transact(a + key, v)
                if not reply.ok:
                    raise Refused(E_REFUSED, f"{a}{key}{v}: unit says ! {reply.text}")
                if key == "A":
                    ax.accel = v
                else:
                    ax.base = v
        elif cmd.kind == HALT:
            for a in axes or ["P", "T"]:
                ax = self.axes[a]
                t = time.time()
                if ax.moving(t):
                    stop = int(round(stopping_point(ax.move, t)))
                    self.start_motion(ax, stop, cmd.request_id, "H" + a, None)
                else:
                    self.ask("H" + a)
        else:
            raise Refused(E_BAD_COMMAND, f"unknown command kind {cmd.kind}")

    def checked_speed(self, ax: AxisState, rad_s: float) -> int:
        v = int(round(abs(rad_s) / ax.resolution_rad))
        if v > ax.upper:
            raise Refused(E_LIMIT, f"{AXIS_NAMES[ax.name]} speed {abs(rad_s):.5f} rad/s ({v} steps/s) "
                                   f"exceeds the upper speed limit {ax.upper} steps/s")
        if v < ax.lower:
            raise Refused(E_LIMIT, f"{AXIS_NAMES[ax.name]} speed {abs(rad_s):.5f} rad/s ({v} steps/s) "
                                   f"is below the lower speed limit {ax.lower} steps/s")
        return v

    # ------------------------------------------------------------------ state
    def poll(self, axis: str) -> None:
        ax = self.axes[axis]
        reply, _, after = self.transact(axis + "P")
        if reply.ok:
            ax.position = reply.value
            ax.position_utime = after
            self.counters.count("polls")

    def state_dict(self) -> dict:
        t = time.time()
        pa, ta = self.axes["P"], self.axes["T"]
        return {"utime": max(pa.position_utime, ta.position_utime), "connected": self.connected,
                "moving": pa.moving(t) or ta.moving(t), "axes": self.axes}

    # ------------------------------------------------------------------ lifetime
    def serve(self) -> None:
        poll_period = 1.0 / max(self.p.poll_hz, 0.1)
        state_period = 1.0 / max(self.p.state_hz, 0.1)
        next_poll = next_state = time.monotonic()
        turn = 0
        while not self.stop_event.is_set():
            try:
                cmd = self.commands.get(timeout=0.005)
            except queue.Empty:
                cmd = None
            if cmd is not None:                       # commands first, always
                try:
                    self.execute(cmd)
                    self.counters.count("commands_done")
                except Refused as r:
                    self.counters.count("commands_refused")
                    self.log.once("refused", f"ptu: refused request {cmd.request_id}: {r.reason}")
                    self.on_error(cmd, r.code, r.reason)
                continue
            now = time.monotonic()
            if now >= next_poll:
                self.poll("PT"[turn % 2])
                turn += 1
                next_poll = max(next_poll + poll_period, now)
            if now >= next_state:
                self.on_state(self.state_dict())
                next_state = max(next_state + state_period, now)

    def bring_up(self) -> None:
        self.open()
        self.initialise()
        self.connected = True

    def serve_until_lost(self) -> None:
        self.serve()

    def while_away(self, backoff_s: float) -> None:
        self.on_state(self.state_dict())
        # commands that arrive while the unit is away are refused, not queued
        self.drain_refusing()
        self.stop_event.wait(backoff_s)
        self.drain_refusing()

    def drain_refusing(self) -> None:
        while True:
            try:
                cmd = self.commands.get_nowait()
            except queue.Empty:
                return
            self.counters.count("commands_refused")
            self.on_error(cmd, E_NOT_CONNECTED, f"{self.p.port} is not connected")
