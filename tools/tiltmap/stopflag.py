"""Stopping on SIGINT/SIGTERM with nothing but an assignment in the signal handler.

A Python signal handler runs in the main thread between two bytecodes, wherever that thread is.
Inside threading.Event.wait() it can be holding the event's lock, and Event.set() called from
the handler then waits for that lock forever: `tools/supervise` once hung like this on SIGTERM
(its main loop was `while not wake.wait(0.2)`, its handler `wake.set()`).  Here the handler only
stores the signal, and whoever waits polls for it in short sleeps (a signal cuts a sleep short).

    stop = StopFlag()                 # installs the handlers (main thread only)
    while not stop.sleep(0.2):        # True once SIGINT or SIGTERM came
        ...
"""
from __future__ import annotations

import signal
import time
from typing import Callable


class StopFlag:
    def __init__(self, signals=(signal.SIGINT, signal.SIGTERM), on_signal: Callable[[], None] | None = None):
        """on_signal runs in the handler: it must not take a lock either (set a flag)."""
        self.signum: int | None = None
        self._on_signal = on_signal
        for sig in signals:
            signal.signal(sig, self._handler)

    def _handler(self, signum, _frame) -> None:
        self.signum = signum
        if self._on_signal:
            self._on_signal()

    def is_set(self) -> bool:
        return self.signum is not None

    def sleep(self, seconds: float) -> bool:
        """Sleeps up to `seconds` (less once a signal came); returns is_set()."""
        deadline = time.monotonic() + seconds
        while self.signum is None:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            time.sleep(min(left, 0.05))
        return self.signum is not None
