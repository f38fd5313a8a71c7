"""Reading lcm-logger files in tests and tools (LCM's own EventLog)."""
from __future__ import annotations

from pathlib import Path
from typing import Iterator

import lcm


def events(path: str | Path, channels: set[str] | None = None) -> Iterator[lcm.Event]:
    log = lcm.EventLog(str(path), "r")
    try:
        for event in log:
            if channels is None or event.channel in channels:
                yield event
    finally:
        log.close()


def decode_all(path: str | Path, channel: str, lcm_type) -> list:
    return [lcm_type.decode(e.data) for e in events(path, {channel})]
