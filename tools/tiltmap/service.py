"""The thin process shell for Python services: LCM bus, heartbeat, counters, rate-limited logs,
clean exit on SIGINT/SIGTERM.  Mirrors services/common/tiltmap/service.h."""
from __future__ import annotations

import os
import select
import signal
import sys
import threading
import time

import lcm

from tiltmap_lcm import heartbeat_t

from .config import Config, lcm_url


class Counters(dict):
    def count(self, name: str, n: int = 1) -> None:
        self[name] = self.get(name, 0) + n


class Log:
    """One line per event on stderr; `once(kind, msg)` logs the 1st, 2nd, 4th, 8th... occurrence."""

    def __init__(self, name: str):
        self.name = name
        self.kinds: dict[str, int] = {}
        self.lock = threading.Lock()

    def _emit(self, level: str, msg: str) -> None:
        print(f"{self.name} {level}: {msg}", file=sys.stderr, flush=True)

    def info(self, msg: str) -> None:
        self._emit("info", msg)

    def warn(self, msg: str) -> None:
        self._emit("warning", msg)

    def error(self, msg: str) -> None:
        self._emit("error", msg)

    def once(self, kind: str, msg: str) -> int:
        with self.lock:
            n = self.kinds[kind] = self.kinds.get(kind, 0) + 1
        if n & (n - 1) == 0:
            self._emit("warning", f"{msg} [{kind} x{n}]")
        return n


class Service:
    def __init__(self, default_name: str, config: Config):
        self.config = config
        self.name = str(config.get("name", default_name))
        self.url = lcm_url(config)
        self.lc = lcm.LCM(self.url)
        self.counters = Counters()
        self.log = Log(self.name)
        self.state = "ready"
        self.detail = ""
        self.heartbeat_channel = str(config.get("heartbeat_channel", "HEARTBEAT"))
        self._hb_seq = 0
        self._hb_last = 0.0
        self.stop_event = threading.Event()
        self._publish_lock = threading.Lock()
        # Event.set() in a handler is safe here only because the main thread never waits on
        # stop_event (run() polls is_set() between selects; the drivers wait in their own
        # threads): a handler interrupting stop_event.wait() in the main thread would deadlock on
        # the event's lock (tiltmap.stopflag).
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                signal.signal(sig, lambda *_: self.stop_event.set())
            except ValueError:  # not the main thread (tests driving a service in-process)
                pass
        self.log.info(f"started on {self.url}")

    def publish(self, channel: str, msg) -> None:
        data = msg.encode() if hasattr(msg, "encode") else msg
        with self._publish_lock:
            self.lc.publish(channel, data)

    def reject(self, counter: str, why: str) -> None:
        self.counters.count(counter)
        self.log.once(counter, why)

    def heartbeat(self, force: bool = False) -> None:
        now = time.time()
        if not force and now - self._hb_last < 1.0:
            return
        self._hb_last = now
        self._hb_seq += 1
        msg = heartbeat_t()
        msg.utime = int(now * 1e6)
        msg.name = self.name
        msg.pid = os.getpid()
        msg.seq = self._hb_seq
        msg.state = self.state
        msg.detail = self.detail
        items = sorted(self.counters.items())
        msg.counter_names = [k for k, _ in items]
        msg.counter_values = [int(v) for _, v in items]
        msg.ncounters = len(items)
        self.publish(self.heartbeat_channel, msg)

    def run(self, on_tick=None, tick_s: float = 0.05) -> int:
        """Dispatch LCM messages until a signal; on_tick() runs at least every tick_s."""
        fd = self.lc.fileno()
        self.heartbeat(force=True)
        while not self.stop_event.is_set():
            ready, _, _ = select.select([fd], [], [], tick_s)
            if ready:
                self.lc.handle()
            if on_tick:
                on_tick()
            self.heartbeat()
        self.state = "stopping"
        self.heartbeat(force=True)
        self.log.info("stopping on signal")
        return 0
