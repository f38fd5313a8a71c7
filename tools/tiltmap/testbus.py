"""An isolated LCM bus for tests and benchmarks, and processes started on it.

Every run of the test suite sits in its own network namespace (tools/netns-run); on top of that
each Bus gets its own UDP port with ttl=0, so two tests (or a leftover process of an earlier
test) never hear each other.  Processes are started in their own process group and are always
killed at the end, children included.
"""
from __future__ import annotations

import os
import select
import signal
import socket
import sys
import subprocess
import threading
import time
from pathlib import Path
from typing import Callable

import lcm



# A large receive buffer: snapshots are several datagrams, and one lost fragment loses the whole
# message (docs/design.md §2).  The kernel caps it at net.core.rmem_max.
RECV_BUF_BYTES = 4 << 20


_handed_out: set[int] = set()


def _unused_udp_port() -> int:
    """A UDP port no socket of this host (namespace) is bound to now, from the kernel's own choice,
    never one this process handed out before: tests in parallel processes, and the processes a
    test starts, each get their own bus without agreeing on port ranges."""
    while True:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("0.0.0.0", 0))
            port = s.getsockname()[1]
        if port not in _handed_out:
            _handed_out.add(port)
            return port


def fresh_url() -> str:
    return f"udpm://239.255.76.67:{_unused_udp_port()}?ttl=0&recv_buf_size={RECV_BUF_BYTES}"


class Listener:
    """Collects decoded messages of some channels in a background thread."""

    def __init__(self, url: str, channels: dict[str, type]):
        self.lc = lcm.LCM(url)
        self.types = channels
        self.messages: dict[str, list] = {c: [] for c in channels}
        self.raw: dict[str, list[bytes]] = {c: [] for c in channels}
        self.undecodable: dict[str, int] = {}
        self.cond = threading.Condition()
        self._stop = False
        for channel in channels:
            self.lc.subscribe(channel, self._on_message)
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _on_message(self, channel: str, data: bytes) -> None:
        try:
            msg = self.types[channel].decode(data)
        except Exception as e:  # a message of another type or version: counted, never the thread's end
            with self.cond:
                self.undecodable[channel] = self.undecodable.get(channel, 0) + 1
                if self.undecodable[channel] == 1:
                    print(f"tiltmap: {channel}: a message that does not decode as "
                          f"{self.types[channel].__name__} ({type(e).__name__}: {e}); counting the rest",
                          file=sys.stderr)
            return
        with self.cond:
            self.messages[channel].append(msg)
            self.raw[channel].append(data)
            self.cond.notify_all()

    def _loop(self) -> None:
        fd = self.lc.fileno()
        while not self._stop:
            r, _, _ = select.select([fd], [], [], 0.05)
            if r:
                self.lc.handle()

    def wait_for(self, channel: str, predicate: Callable = lambda m: True, timeout: float = 10.0,
                 count: int = 1):
        """The first message (or the first `count`) on `channel` satisfying predicate."""
        deadline = time.monotonic() + timeout
        with self.cond:
            while True:
                hits = [m for m in self.messages[channel] if predicate(m)]
                if len(hits) >= count:
                    return hits[0] if count == 1 else hits[:count]
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no {'message' if count == 1 else f'{count} messages'} "
                                       f"on {channel} within {timeout} s (got {len(hits)})")
                self.cond.wait(left)

    def close(self) -> None:
        self._stop = True
        self.thread.join(timeout=2)


class Bus:
    def __init__(self, workdir: Path, url: str | None = None):
        self.url = url or fresh_url()
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.processes: list[subprocess.Popen] = []
        self.listeners: list[Listener] = []
        self._lc = None

    @property
    def env(self) -> dict[str, str]:
        env = dict(os.environ)
        env["LCM_DEFAULT_URL"] = self.url
        env["PYTHONUNBUFFERED"] = "1"
        return env

    def lcm(self) -> lcm.LCM:
        if self._lc is None:
            self._lc = lcm.LCM(self.url)
        return self._lc

    def publish(self, channel: str, msg) -> None:
        self.lcm().publish(channel, msg.encode() if hasattr(msg, "encode") else msg)

    def listen(self, channels: dict[str, type]) -> Listener:
        listener = Listener(self.url, channels)
        self.listeners.append(listener)
        return listener

    def spawn(self, args: list[str], name: str, env: dict[str, str] | None = None,
              cwd: str | Path | None = None) -> subprocess.Popen:
        """Starts a process on this bus; stdout+stderr go to <workdir>/<name>.log."""
        log = open(self.workdir / f"{name}.log", "ab")
        full_env = self.env
        if env:
            full_env.update(env)
        p = subprocess.Popen([str(a) for a in args], stdout=log, stderr=subprocess.STDOUT,
                             env=full_env, cwd=cwd, process_group=0)  # as the supervisor does
        p.log_path = self.workdir / f"{name}.log"  # type: ignore[attr-defined]
        self.processes.append(p)
        return p

    def log_of(self, p: subprocess.Popen) -> str:
        return Path(p.log_path).read_text(errors="replace")  # type: ignore[attr-defined]

    @staticmethod
    def stop(p: subprocess.Popen, timeout: float = 5.0) -> int | None:
        """SIGTERM to the process group, SIGKILL after `timeout`."""
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                pass
        try:
            os.killpg(p.pid, signal.SIGKILL)  # children left behind by the group leader
        except (ProcessLookupError, PermissionError):
            pass
        try:
            return p.wait(2)
        except subprocess.TimeoutExpired:
            return None

    def close(self) -> None:
        for p in reversed(self.processes):
            self.stop(p)
        for listener in self.listeners:
            listener.close()
