"""Figures of the reliability suite: every test appends `name value unit` records to one JSON-lines
file, which tools/reliability_report.py turns into the table and the `name: value unit` lines.

The file is $TILTMAP_RELIABILITY_OUT, or build/reliability/metrics.jsonl."""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SANITIZE_BIN = REPO / "build" / "sanitize" / "bin"


def out_path() -> Path:
    p = Path(os.environ.get("TILTMAP_RELIABILITY_OUT", REPO / "build" / "reliability" / "metrics.jsonl"))
    p.parent.mkdir(parents=True, exist_ok=True)
    return p


def record(name: str, value, unit: str = "", **extra) -> None:
    row = {"name": name, "value": value, "unit": unit, "time": time.time(), **extra}
    with open(out_path(), "a") as f:
        f.write(json.dumps(row) + "\n")


def finding(entry: str, text: str) -> None:
    """A crash, hang or unbounded growth, with its input and location."""
    record(f"finding.{entry}", 1, "count", text=text)
