"""Record and replay the bus with LCM's own tools (lcm-logger, lcm-logplayer).

    with Recorder("run.lcmlog", channels=["LASER_SCAN", "PTU_MOTION"], url=url):
        ...                                   # everything on those channels goes to the file
    replay("run.lcmlog", url=url, speed=2.0)  # publishes it again, same order, same timing / 2

The binaries are the ones the lcm wheel ships (its bin/ directory), started directly: the
.venv/bin/lcm-logger of the wheel is a Python wrapper that swallows SIGINT (and SIGKILLs the
real logger on Ctrl-C, losing its unwritten buffer), so the clean stop on SIGINT that lets
lcm-logger flush and close the file needs the real program.  Read logs with tiltmap.lcmlog.
"""
from __future__ import annotations

import os
import re
import select
import signal
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from urllib.parse import urlparse

import lcm

from . import paths
from .config import lcm_url as default_lcm_url
from .lcmlog import events


def lcm_tool(name: str) -> Path:
    """A program of the lcm wheel (lcm-logger, lcm-logplayer, lcm-spy, ...)."""
    return paths.lcm_prefix() / "bin" / name


def channel_regex(channels: str | list[str] | tuple[str, ...] | None) -> str:
    """A list of channel names, or a regex; LCM anchors a subscription as ^...$, so an alternation
    is grouped here to mean what it says ('A|B' = exactly A or exactly B)."""
    if channels is None or channels == "":
        return ".*"
    if isinstance(channels, (list, tuple)):
        return "(" + "|".join(re.escape(c) for c in channels) + ")"
    re.compile(channels)  # a bad regex is an error here, not a silent empty log
    return f"({channels})"


def _udpm_port(url: str) -> int | None:
    u = urlparse(url)
    return u.port if u.scheme == "udpm" else None


def _bound_udp_ports(pid: int) -> dict[int, int]:
    """UDP ports bound by sockets of process `pid` -> bytes waiting in their receive queues."""
    inodes = set()
    try:
        for fd in os.listdir(f"/proc/{pid}/fd"):
            try:
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if target.startswith("socket:["):
                inodes.add(target[8:-1])
        lines = Path(f"/proc/{pid}/net/udp").read_text().splitlines()[1:]
    except OSError:
        return {}
    ports: dict[int, int] = {}
    for line in lines:
        cols = line.split()
        if len(cols) > 9 and cols[9] in inodes:
            port = int(cols[1].rsplit(":", 1)[1], 16)
            ports[port] = ports.get(port, 0) + int(cols[4].split(":")[1], 16)
    return ports


class RecorderError(RuntimeError):
    pass


class Recorder:
    """lcm-logger writing `path`, for the channels given (a list of names or a regex; all if None)."""

    def __init__(self, path: str | Path, channels: str | list[str] | None = None, url: str | None = None):
        self.path = Path(path)
        self.regex = channel_regex(channels)
        self.url = url or default_lcm_url()
        self.proc: subprocess.Popen | None = None
        self._err = None
        # A tap on the same channels adds up the bytes lcm-logger must write for what it heard
        # (28 + channel + data per event), so stop() can wait for the file to hold all of it:
        # lcm-logger drops what its write thread has not written yet when it is told to quit.
        self._tap_bytes = 0
        self._tap_quit = threading.Event()
        self._tap_thread: threading.Thread | None = None
        self._expected_base = 0

    def start(self, timeout: float = 5.0) -> "Recorder":
        """Returns once lcm-logger listens (its socket is bound to the bus port), so nothing
        published after start() is missed."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._start_tap()
        self._err = tempfile.TemporaryFile()
        argv = [str(lcm_tool("lcm-logger")), "-f", "-l", self.url, "-c", self.regex, str(self.path)]
        # own process group, same session: a session of its own is a scheduling group of its own
        # (autogroup), starved, and its socket drops datagrams, when other sessions load the CPUs
        self.proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=self._err, stderr=self._err,
                                     process_group=0)
        port = _udpm_port(self.url)
        deadline = time.monotonic() + timeout
        while True:
            if self.proc.poll() is not None:
                raise RecorderError(f"lcm-logger ended at once ({self.proc.returncode}): {self._stderr()}")
            if port is None:
                time.sleep(0.3)  # no socket to watch for (file:// or memq:// URLs): a fixed delay
                break
            if port in _bound_udp_ports(self.proc.pid):
                time.sleep(0.02)  # bound, then it joins the group
                break
            if time.monotonic() > deadline:
                self.stop()
                raise RecorderError(f"lcm-logger does not listen on {self.url} after {timeout:g} s")
            time.sleep(0.02)
        self._expected_base = self._file_size() - self._tap_bytes
        return self

    def _start_tap(self) -> None:
        tap = lcm.LCM(self.url)

        def on(channel: str, data: bytes) -> None:
            self._tap_bytes += 28 + len(channel.encode()) + len(data)

        tap.subscribe(self.regex, on)

        def loop() -> None:
            fd = tap.fileno()
            while not self._tap_quit.is_set():
                r, _, _ = select.select([fd], [], [], 0.05)
                if r:
                    tap.handle()

        self._tap_thread = threading.Thread(target=loop, name="recorder-tap", daemon=True)
        self._tap_thread.start()

    def _file_size(self) -> int:
        try:
            return self.path.stat().st_size
        except OSError:
            return 0

    def _stderr(self) -> str:
        if not self._err:
            return ""
        self._err.seek(0)
        return self._err.read().decode(errors="replace").strip()

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def drain(self, timeout: float = 1.0) -> None:
        """Waits until lcm-logger has taken every datagram already sent off its socket (a stop
        right after a publish must not lose the message)."""
        port = _udpm_port(self.url)
        if port is None or not self.running():
            time.sleep(0.2)
            return
        deadline = time.monotonic() + timeout
        quiet = 0
        while quiet < 2 and time.monotonic() < deadline:
            quiet = quiet + 1 if _bound_udp_ports(self.proc.pid).get(port, 0) == 0 else 0
            time.sleep(0.02)
        # then until the file holds every byte the tap heard (the logger flushes every 100 ms)
        deadline = time.monotonic() + max(timeout, 3.0)
        while self._file_size() < self._expected_base + self._tap_bytes and time.monotonic() < deadline:
            if not self.running():
                break
            time.sleep(0.02)

    def stop(self, timeout: float = 5.0) -> int:
        """Drains the socket, then SIGINT (lcm-logger writes what it holds and closes the file);
        SIGKILL after timeout.  Returns lcm-logger's exit code."""
        if self.proc is None:
            return 0
        if self.proc.poll() is None:
            self.drain()
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(2)
        code = self.proc.returncode
        self._tap_quit.set()
        if self._tap_thread:
            self._tap_thread.join(timeout=1)
        if self._err:
            self._err.close()
            self._err = None
        return code

    def __enter__(self) -> "Recorder":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def wait_for_message(url: str, channel: str, timeout: float | None, ready=None) -> bool:
    """Blocks until a message arrives on `channel` (True) or timeout (False).  `ready()` is called
    once subscribed."""
    lc = lcm.LCM(url)
    got = []
    lc.subscribe(channel, lambda *_: got.append(1))
    if ready:
        ready()
    deadline = None if timeout is None else time.monotonic() + timeout
    fd = lc.fileno()
    while not got:
        left = 0.2 if deadline is None else min(0.2, deadline - time.monotonic())
        if left <= 0:
            return False
        r, _, _ = select.select([fd], [], [], left)
        if r:
            lc.handle()
    return True


def replay(log: str | Path, url: str | None = None, speed: float = 1.0, channels: str | None = None,
           timeout: float | None = None) -> int:
    """Publishes a log with lcm-logplayer at `speed` times its recorded pace; returns its exit code."""
    if not Path(log).is_file():
        raise FileNotFoundError(f"replay: no log file {log}")
    if not speed > 0:
        raise ValueError(f"replay: speed must be > 0, got {speed}")
    argv = [str(lcm_tool("lcm-logplayer")), "-s", repr(float(speed)), "-l", url or default_lcm_url()]
    if channels:
        argv += ["-e", f"^({channels})$"]
    argv.append(str(log))
    p = subprocess.Popen(argv, stdin=subprocess.DEVNULL, process_group=0)
    try:
        return p.wait(timeout)
    except BaseException:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(2)
        raise


def summary(path: str | Path) -> tuple[int, dict[str, int], float]:
    """(events, events per channel, seconds spanned) of a log."""
    per: dict[str, int] = {}
    first = last = None
    n = 0
    for e in events(path):
        n += 1
        per[e.channel] = per.get(e.channel, 0) + 1
        first = e.timestamp if first is None else first
        last = e.timestamp
    return n, per, ((last - first) / 1e6 if n else 0.0)
