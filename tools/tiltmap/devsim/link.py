"""A device link: a pseudo-terminal whose slave is exposed as a symlink (the "port" a driver
opens).  Unplug closes the pty and removes the link; plug makes a fresh one (a new /dev/pts/N),
as a USB device that disappears and comes back."""
from __future__ import annotations

import os
import termios
import tty
from pathlib import Path


class PtyLink:
    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.master: int | None = None
        self.slave: int | None = None
        self.slave_name = ""

    @property
    def plugged(self) -> bool:
        return self.master is not None

    def plug(self) -> None:
        if self.plugged:
            return
        master, slave = os.openpty()
        tty.setraw(slave, termios.TCSANOW)       # no line discipline: bytes are bytes
        attrs = termios.tcgetattr(slave)
        attrs[3] &= ~termios.ECHO
        termios.tcsetattr(slave, termios.TCSANOW, attrs)
        os.set_blocking(master, False)
        self.master, self.slave = master, slave   # our slave fd keeps the master readable
        self.slave_name = os.ttyname(slave)
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass
        os.symlink(self.slave_name, tmp)
        os.replace(tmp, self.path)

    def unplug(self) -> None:
        try:
            if self.path.is_symlink():
                self.path.unlink()
        except FileNotFoundError:
            pass
        for fd in (self.master, self.slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.master = self.slave = None

    def read(self) -> bytes:
        if self.master is None:
            return b""
        try:
            return os.read(self.master, 65536)
        except BlockingIOError:
            return b""
        except OSError:
            return b""

    def write(self, data: bytes) -> None:
        """Write all of data (the slave's input queue is large; a slow reader blocks us briefly,
        as a real UART's FIFO would)."""
        if self.master is None or not data:
            return
        view = memoryview(data)
        import select
        while view:
            try:
                n = os.write(self.master, view)
                view = view[n:]
            except BlockingIOError:
                select.select([], [self.master], [], 0.05)
            except OSError:
                return


class PlugSchedule:
    """Unplug windows [T, T2) in simulation seconds: the link is gone inside them."""

    def __init__(self, windows: list[tuple[float, float]] | None = None):
        self.windows = sorted(windows or [])

    def plugged_at(self, t: float) -> bool:
        return not any(a <= t < b for a, b in self.windows)

    def update(self, link: PtyLink, t: float) -> str | None:
        """Plug or unplug the link to match the schedule; returns "unplugged"/"plugged" on a change."""
        want = self.plugged_at(t)
        if want and not link.plugged:
            link.plug()
            return "plugged"
        if not want and link.plugged:
            link.unplug()
            return "unplugged"
        return None
