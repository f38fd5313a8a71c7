"""Which serial port has the URG-04LX and which the PTU-46 (`tiltmap probe`), without moving
anything or changing any setting.

Every candidate port is opened at the devices' speeds and asked only queries, with short timeouts:
- the URG-04LX: `SCIP2.0` (a unit that powered up in SCIP 1.1 switches; one in 2.0 says 0E), then
  `VV`, `PP`, `II`, with the laser driver's own codec (services/laser_driver/scip.py).  Not `QT`,
  `TM`, `MD`, `BM` (what the driver sends next).
- the PTU-46: `V`, then per axis `R` (resolution), `N`/`X` (limits), `B`/`A`/`U`/`L`/`S` (base speed,
  acceleration, upper and lower speed limits, desired speed) and `P` (position), with the PTU
  driver's protocol module (services/ptu_driver/protocol.py).  Not `ED`/`FT`/`I`, the settings
  the driver makes at start-up: the replies are read with echo on and in verbose mode as well.

A port is classified by what answers, whatever its name: a URG, a PTU, silent (no byte came
back), in use (another process of this user has it open), unknown (bytes that are neither
device's replies: another device, the wrong bit rate, line noise), or an error opening it.  The
name only chooses which device is tried first (ttyACM and Hokuyo names: the URG; the rest: the
PTU), so that a PTU behind a USB-serial adapter never gets the URG's bytes before its own.
"""
from __future__ import annotations

import glob
import json
import math
import os
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from .paths import REPO

URG_BAUD = 115200            # the laser driver's default (no effect over USB-CDC)
PTU_BAUD = 9600              # the PTU-D46's factory rate and the PTU driver's default
URG_TIMEOUT_S = 0.3          # one SCIP command's reply (the laser driver's command_timeout_s)
PTU_TIMEOUT_S = 0.5          # one PTU query's reply (the unit does about 10 commands a second)
SEEN_BYTES_KEPT = 256        # of what an unknown device sent, for the report
BY_ID = "/dev/serial/by-id"
PATTERNS = ("/dev/tiltmap-*", "/dev/ttyACM*", "/dev/ttyUSB*")   # tiltmap-*: tools/hardware/99-tiltmap.rules
HARDWARE_TEMPLATE = REPO / "tools" / "services.hardware.toml"

URG, PTU, SILENT, UNKNOWN, IN_USE, ERROR = "urg", "ptu", "silent", "unknown", "in use", "error"


@dataclass
class Port:
    path: str                       # the name to use: a by-id link when there is one, else as given
    device: str                     # the device node it resolves to
    aliases: list[str] = field(default_factory=list)   # other names of the same device


@dataclass
class Finding:
    port: Port
    kind: str                       # URG, PTU, SILENT, UNKNOWN, IN_USE, ERROR
    summary: str                    # one line
    info: dict = field(default_factory=dict)
    lines: list[str] = field(default_factory=list)      # the report's further lines

    def as_dict(self) -> dict:
        return asdict(self)


# ------------------------------------------------------------------------------ ports
def list_ports(extra=(), scan: bool = True, by_id_dir: str = BY_ID, patterns=PATTERNS) -> list[Port]:
    """The serial ports to probe, one per device: /dev/serial/by-id/* (named after the USB device,
    stable across reboots and replugging), /dev/tiltmap-* (the project's udev names), /dev/ttyACM*,
    /dev/ttyUSB*, and `extra` paths.  A device seen under several names is one port, named by its
    stable name: a /dev/tiltmap-* link, else its by-id link, else the extra path as given (a pty's
    link, stable where /dev/pts/N is not), else its node."""
    names: list[str] = []
    by_id: list[str] = []
    if scan:
        by_id = sorted(glob.glob(os.path.join(by_id_dir, "*")))
        names += by_id
        for pattern in patterns:
            names += sorted(glob.glob(pattern))
    names += [str(p) for p in extra]
    groups: dict[str, list[str]] = {}
    for name in names:
        real = os.path.realpath(name)
        if name not in groups.setdefault(real, []):
            groups[real].append(name)
    ports = []
    for real, group in groups.items():
        ours = [n for n in group if os.path.basename(n).startswith("tiltmap-") and n.startswith("/dev/")]
        ids = [n for n in group if n in by_id]
        given = [n for n in group if n in map(str, extra)]
        path = (ours or ids or given or group)[0]
        ports.append(Port(path, real, [n for n in group if n != path]))
    return ports


def users_of(device: str) -> list[str]:
    """Other processes (of this user: /proc shows only those) that have `device` open, as
    'pid (command)'.  A port in use is not probed: two readers steal each other's bytes."""
    out = []
    me = os.getpid()
    for fd_dir in glob.glob("/proc/[0-9]*/fd"):
        pid = int(fd_dir.split("/")[2])
        if pid == me:
            continue
        try:
            fds = os.listdir(fd_dir)
        except OSError:
            continue
        for fd in fds:
            try:
                if os.readlink(os.path.join(fd_dir, fd)) == device:
                    cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
                    out.append(f"{pid} ({cmd.strip()[:80]})")
                    break
            except OSError:
                continue
    return out


class _Line:
    """A serial port for probing: reads with a deadline, keeps the start of what came back."""

    def __init__(self, path: str, baud: int):
        import serial
        self.serial = serial.Serial(path, baud, timeout=0.02, write_timeout=1.0)
        self.seen = bytearray()
        self.nseen = 0
        try:
            self.serial.reset_input_buffer()
        except Exception:  # noqa: BLE001 - a pty may refuse the ioctl; nothing to flush then
            pass

    def read(self) -> bytes:
        data = self.serial.read(max(self.serial.in_waiting, 1))
        self.nseen += len(data)
        if len(self.seen) < SEEN_BYTES_KEPT:
            self.seen += data[:SEEN_BYTES_KEPT - len(self.seen)]
        return data

    def write(self, data: bytes) -> None:
        self.serial.write(data)

    def close(self) -> None:
        try:
            self.serial.close()
        except Exception:  # noqa: BLE001
            pass


# ------------------------------------------------------------------------------ URG-04LX
def probe_urg(path: str, baud: int = URG_BAUD, timeout_s: float = URG_TIMEOUT_S) -> tuple[dict | None, int, bytes]:
    """SCIP2.0, VV, PP, II.  Returns (info or None, bytes received, the first of them)."""
    from tiltmap.laser_driver import scip

    line = _Line(path, baud)
    try:
        splitter = scip.ReplySplitter()
        stale = 0

        def command(text: bytes, info: bool = False):
            nonlocal stale
            line.write(text + b"\n")
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                for block in splitter.feed(line.read()):
                    if block.split(b"\n", 1)[0] != text:
                        stale += 1              # a scan frame of a unit still streaming, an old reply
                        continue
                    try:
                        return scip.parse_reply(block, info=info)
                    except scip.ScipError:
                        return None
            return None

        # A lone LF ends whatever partial command the line holds (the PTU's probe, noise), so that
        # SCIP2.0 is a command of its own; whatever it answers is skipped.
        line.write(b"\n")
        end = time.monotonic() + 0.05
        while time.monotonic() < end:
            splitter.feed(line.read())
        rep = command(b"SCIP2.0")
        if rep is None or rep.status not in (b"0", b"0E", b"00"):
            return None, line.nseen, bytes(line.seen)
        info: dict = {"scip_switched": rep.status == b"0"}
        for cmd in (b"VV", b"PP", b"II"):
            rep = command(cmd, info=True)
            if rep is None or rep.status != b"00":
                return None, line.nseen, bytes(line.seen)
            for text in rep.lines:
                key, _, value = text.decode("ascii", "replace").partition(":")
                info.setdefault(key, value)
        if not any(k in info for k in ("PROD", "MODL", "AMAX", "DMAX")):
            return None, line.nseen, bytes(line.seen)
        info["streaming_frames_skipped"] = stale
        return info, line.nseen, bytes(line.seen)
    finally:
        line.close()


def urg_lines(info: dict) -> tuple[str, list[str]]:
    model = info.get("PROD") or info.get("MODL") or "?"
    summary = (f"URG: {model}, serial {info.get('SERI', '?')}, firmware {info.get('FIRM', '?')}, "
               f"{info.get('PROT', 'SCIP 2.0')}")
    lines = [f"range {info.get('DMIN', '?')}..{info.get('DMAX', '?')} mm, steps {info.get('AMIN', '?')}.."
             f"{info.get('AMAX', '?')} (front {info.get('AFRT', '?')}, {info.get('ARES', '?')} a revolution), "
             f"{info.get('SCAN', '?')} rpm"]
    status = [f"laser {info['LASR']}" if "LASR" in info else "", info.get("STAT", "")]
    if any(status):
        lines.append("status: " + "; ".join(s for s in status if s))
    if info.get("scip_switched"):
        lines.append("it answered in SCIP 1.1 and is now in SCIP 2.0 (until it is powered off)")
    if info.get("streaming_frames_skipped"):
        lines.append(f"it was streaming scans ({info['streaming_frames_skipped']} frames skipped): "
                     "a driver may have left it so")
    return summary, lines


# ------------------------------------------------------------------------------ PTU-46
PTU_QUERIES = (("R", "resolution_arcsec"), ("N", "min_steps"), ("X", "max_steps"), ("B", "base_speed"),
               ("A", "accel"), ("U", "upper_speed"), ("L", "lower_speed"), ("S", "speed"), ("P", "position"))


class _NotPtu(Exception):
    pass


def probe_ptu(path: str, baud: int = PTU_BAUD, timeout_s: float = PTU_TIMEOUT_S) -> tuple[dict | None, int, bytes, str]:
    """V and the per-axis queries.  Returns (info or None, bytes received, the first of them, why not)."""
    from tiltmap.ptu_driver import protocol

    line = _Line(path, baud)
    rx = bytearray()
    try:
        def ask(name: str):
            line.write(protocol.command(name))
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                while (k := rx.find(b"\n")) >= 0:
                    text = bytes(rx[:k + 1])
                    del rx[:k + 1]
                    try:
                        return protocol.parse_reply_line(text)
                    except protocol.PtuProtocolError:
                        continue                 # an echo, noise: not a reply
                rx.extend(line.read())
                if len(rx) > 4096:
                    del rx[:-64]
            return None

        version = ask("V")
        if version is not None and not version.ok:
            version = ask("V")                   # the first one may have ended a partial word
        if version is None or not version.ok or not version.text.isprintable() or not version.text:
            why = "no reply to V" if version is None else f"V answered {version.text[:60]!r}"
            return None, line.nseen, bytes(line.seen), why
        info: dict = {"version": version.text}
        for axis in ("P", "T"):
            for letter, name in PTU_QUERIES:
                reply = ask(axis + letter)
                if reply is None or not reply.ok:
                    raise _NotPtu(f"{axis}{letter}: " + ("no reply" if reply is None else f"! {reply.text}"))
                try:
                    value = reply.number if letter == "R" else reply.value
                except protocol.PtuProtocolError as e:
                    raise _NotPtu(f"{axis}{letter}: {e}") from None
                info[f"{'pan' if axis == 'P' else 'tilt'}_{name}"] = value
        for a in ("pan", "tilt"):
            if not (0 < info[f"{a}_resolution_arcsec"] < 36000 and info[f"{a}_min_steps"] < info[f"{a}_max_steps"]):
                raise _NotPtu(f"{a}: implausible resolution or limits")
        return info, line.nseen, bytes(line.seen), ""
    except _NotPtu as e:
        return None, line.nseen, bytes(line.seen), f"answered V ({info['version'][:40]!r}) but {e}"
    finally:
        line.close()


def ptu_lines(info: dict) -> tuple[str, list[str]]:
    def deg(a: str, steps: int) -> float:
        return steps * info[f"{a}_resolution_arcsec"] / 3600.0

    lines = []
    res = [f"{a} {info[f'{a}_resolution_arcsec']:g}\"/step ({info[f'{a}_resolution_arcsec'] / 3600:.6f}°)"
           for a in ("pan", "tilt")]
    lines.append("resolution " + ", ".join(res))
    lim = [f"{a} {info[f'{a}_min_steps']}..{info[f'{a}_max_steps']} steps "
           f"({deg(a, info[f'{a}_min_steps']):.1f}..{deg(a, info[f'{a}_max_steps']):.1f}°)" for a in ("pan", "tilt")]
    lines.append("limits " + ", ".join(lim))
    for a in ("pan", "tilt"):
        lines.append(f"{a} speeds: base {info[f'{a}_base_speed']}, desired {info[f'{a}_speed']}, upper "
                     f"{info[f'{a}_upper_speed']}, lower {info[f'{a}_lower_speed']} steps/s; acceleration "
                     f"{info[f'{a}_accel']} steps/s²")
    lines.append(f"position pan {info['pan_position']}, tilt {info['tilt_position']} steps "
                 f"({deg('pan', info['pan_position']):.2f}°, {deg('tilt', info['tilt_position']):.2f}°)")
    return f"PTU: {info['version']}", lines


# ------------------------------------------------------------------------------ one port
def _urg_first(port: Port) -> bool:
    names = " ".join([port.path, port.device, *port.aliases]).lower()
    return "ttyacm" in names or "hokuyo" in names or "urg" in names


def probe_port(port: Port, urg_baud: int = URG_BAUD, ptu_baud: int = PTU_BAUD,
               urg_timeout_s: float = URG_TIMEOUT_S, ptu_timeout_s: float = PTU_TIMEOUT_S,
               force: bool = False) -> Finding:
    """What is on one port.  Never raises: every outcome is a Finding."""
    # Only serial device nodes (/dev/tty*) are checked for other users: a pseudo-terminal's slave
    # is held open by its emulator itself (devsim keeps it so).
    if not force and port.device.startswith("/dev/tty"):
        users = users_of(port.device)
        if users:
            more = f" and {len(users) - 3} more" if len(users) > 3 else ""
            return Finding(port, IN_USE, "in use by " + ", ".join(users[:3]) + more + ": stop it first (or --force)")
    received, sample, notes = 0, b"", []
    try:
        order = ("urg", "ptu") if _urg_first(port) else ("ptu", "urg")
        for which in order:
            if which == "urg":
                info, n, seen = probe_urg(port.path, urg_baud, urg_timeout_s)
                if info is not None:
                    summary, lines = urg_lines(info)
                    return Finding(port, URG, summary, info, lines)
                notes.append("no SCIP 2.0 reply" if n else "")
            else:
                info, n, seen, why = probe_ptu(port.path, ptu_baud, ptu_timeout_s)
                if info is not None:
                    summary, lines = ptu_lines(info)
                    return Finding(port, PTU, summary, info, lines)
                notes.append(why if n else "")
            received += n
            sample = sample or seen
    except Exception as e:  # noqa: BLE001 - whatever the port does (gone, no permission), report it
        text = f"{type(e).__name__}: {e}"
        if isinstance(e, OSError) and e.errno == 13 or "Permission denied" in text:
            text += " (add yourself to the dialout group: README.md, On the real devices)"
        return Finding(port, ERROR, f"cannot use it: {text}")
    if received == 0:
        return Finding(port, SILENT, f"nothing answered (no byte within {urg_timeout_s + 0.05:g} s at "
                                     f"{urg_baud} bit/s, nor {2 * ptu_timeout_s:g} s at {ptu_baud} bit/s)")
    return Finding(port, UNKNOWN, f"answers, but neither as a URG-04LX (SCIP 2.0) nor as a PTU: {received} bytes, "
                                  f"starting {sample[:48]!r}",
                   {"bytes": received, "sample": sample.hex()},
                   ["another device, a wrong bit rate, or a unit still starting up"] +
                   [n for n in notes if n])


def probe_all(ports: list[Port], **options) -> list[Finding]:
    return [probe_port(p, **options) for p in ports]


# ------------------------------------------------------------------------------ report, file
def report(findings: list[Finding]) -> str:
    if not findings:
        return ("tiltmap probe: no serial port (/dev/serial/by-id/*, /dev/ttyACM*, /dev/ttyUSB*): is the "
                "device plugged in and powered? (README.md, On the real devices)\n")
    out = []
    for f in findings:
        aliases = [a for a in f.port.aliases if a != f.port.device]
        names = f.port.path + (f" (= {', '.join(aliases)})" if aliases else "") + \
            (f" -> {f.port.device}" if f.port.device != f.port.path else "")
        out.append(names)
        out.append(f"  {f.summary}")
        out += [f"  {line}" for line in f.lines]
    kinds = [f.kind for f in findings]
    out.append("")
    for kind, name in ((URG, "URG-04LX"), (PTU, "PTU-46")):
        n = kinds.count(kind)
        out.append(f"{name}: " + ("not found" if n == 0 else
                                  ", ".join(f.port.path for f in findings if f.kind == kind)))
    return "\n".join(out) + "\n"


def chosen(findings: list[Finding]) -> tuple[Finding | None, Finding | None]:
    urg = next((f for f in findings if f.kind == URG), None)
    ptu = next((f for f in findings if f.kind == PTU), None)
    return urg, ptu


def toml_string(s: str) -> str:
    return json.dumps(s)                      # a TOML basic string is a JSON string for these paths


def hardware_config_text(urg: Finding, ptu: Finding, template: Path = HARDWARE_TEMPLATE) -> str:
    """tools/services.hardware.toml with the found ports in [vars] and what was found on top."""
    text = template.read_text()
    body = text.split("\n")
    k = 0
    while k < len(body) and body[k].startswith("#"):
        k += 1                                 # the template's own header: replaced by ours
    rest = "\n".join(body[k:])
    for key, path in (("laser_port", urg.port.path), ("ptu_port", ptu.port.path)):
        rest, n = re.subn(rf'(?m)^{key}\s*=\s*"[^"\n]*"', f"{key} = {toml_string(path)}", rest, count=1)
        if n != 1:
            raise ValueError(f"{template}: no {key} in [vars]")
    u, p = urg.info, ptu.info
    head = [
        "# The tiltmap service set on the real devices, written by `tiltmap probe --write` from",
        "# tools/services.hardware.toml with the ports it found (by-id names when the system gives them):",
        f"#   laser_port: {urg.port.path} -> {urg.port.device}",
        f"#     {u.get('PROD') or u.get('MODL', '?')}, serial {u.get('SERI', '?')}, firmware {u.get('FIRM', '?')}",
        f"#   ptu_port:   {ptu.port.path} -> {ptu.port.device}",
        f"#     {p['version'][:80]}",
        f"#     {p['pan_resolution_arcsec']:g}/{p['tilt_resolution_arcsec']:g} arc-s a step (pan/tilt); "
        f"pan {p['pan_min_steps']}..{p['pan_max_steps']}, tilt {p['tilt_min_steps']}..{p['tilt_max_steps']} steps",
        "# Use it:  ./tiltmap run --hardware --config THIS_FILE --out DIR",
        "#          tools/supervise --config THIS_FILE",
        "# Set the mount and the robot's pose below (h0_mm, robot_*_mm) to your robot's.",
    ]
    return "\n".join(head) + "\n" + rest


def write_hardware_config(path: Path, urg: Finding, ptu: Finding) -> None:
    text = hardware_config_text(urg, ptu)
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def to_json(findings: list[Finding]) -> str:
    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        return v
    return json.dumps([{k: clean(v) for k, v in f.as_dict().items()} for f in findings], indent=1)
