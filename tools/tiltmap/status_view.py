"""The status of a running service set as its heartbeats tell it (`tiltmap supervise status`, and
the table `supervise up` prints once every service is up): listen to the HEARTBEAT channel, merge
each supervisor's heartbeat (the state, pid and restarts of its services, in its counters) with
the services' own (age, counters), and format one table row per service.

Apart from the supervisor (tiltmap.supervisor) because it only reads what is on the bus: it works
for services started by any supervisor, on any host, or by hand; its one tie to the supervisor is
STATES, the order that turns a "<service>.state" counter back into a word.
"""
from __future__ import annotations

import select
import time
from typing import Any

import lcm

from tiltmap_lcm import heartbeat_t

from .supervisor import STATES


def collect_heartbeats(url: str, listen_s: float = 1.5, channel: str = "HEARTBEAT") -> dict[str, heartbeat_t]:
    """The latest heartbeat of each name heard on `channel` within listen_s seconds."""
    lc = lcm.LCM(url)
    latest: dict[str, heartbeat_t] = {}

    def on(_ch: str, data: bytes) -> None:
        try:
            hb = heartbeat_t.decode(data)
        except Exception:
            return
        latest[hb.name] = hb

    lc.subscribe(channel, on)
    deadline = time.monotonic() + listen_s
    fd = lc.fileno()
    while (left := deadline - time.monotonic()) > 0:
        r, _, _ = select.select([fd], [], [], left)
        if r:
            lc.handle()
    return latest


def status_rows(latest: dict[str, heartbeat_t], now_s: float | None = None) -> list[dict[str, Any]]:
    """One row per service: from the supervisors' heartbeats (state, pid, restarts) merged with the
    services' own heartbeats (age, counters); services nobody supervises are listed too."""
    now_s = time.time() if now_s is None else now_s
    rows: dict[str, dict[str, Any]] = {}

    def row(name: str) -> dict[str, Any]:
        return rows.setdefault(name, {"name": name, "state": "-", "pid": None, "restarts": None,
                                      "age_s": None, "counters": {}, "supervised_by": None})

    sups = [hb for hb in latest.values() if any(n.endswith(".state") for n in hb.counter_names)]
    for sup in sups:
        r = row(sup.name)
        r.update(state=sup.state, pid=sup.pid, age_s=now_s - sup.utime / 1e6)
        counters = dict(zip(sup.counter_names, sup.counter_values))
        r["counters"] = {k: v for k, v in counters.items() if "." not in k}
        for key, value in counters.items():
            svc, dot, what = key.rpartition(".")
            if not dot:
                continue
            s = row(svc)
            s["supervised_by"] = sup.name
            if what == "state":
                s["state"] = STATES[value] if 0 <= value < len(STATES) else str(value)
            elif what == "restarts":
                s["restarts"] = value
            elif what == "pid":
                s["pid"] = value or None
    for name, hb in latest.items():
        if hb in sups:
            continue
        r = row(name)
        r["age_s"] = now_s - hb.utime / 1e6
        r["counters"] = dict(zip(hb.counter_names, hb.counter_values))
        r["heartbeat_state"] = hb.state
        if r["pid"] is None:
            r["pid"] = hb.pid
        if r["state"] == "-":
            r["state"] = hb.state
        elif hb.state not in ("ready", r["state"]):
            r["state"] = f"{r['state']}:{hb.state}"  # e.g. ready:degraded (its own word)
    return list(rows.values())


def format_table(rows: list[dict[str, Any]], max_counters: int = 6) -> str:
    """Rows (status_rows, or Supervisor.status() with "age_s") as an aligned text table."""
    head = ("SERVICE", "STATE", "PID", "RESTARTS", "HEARTBEAT", "COUNTERS")
    lines = [head]
    for r in rows:
        age = r.get("age_s")
        counters = r.get("counters") or {}
        shown = " ".join(f"{k}={v}" for k, v in list(counters.items())[:max_counters])
        if len(counters) > max_counters:
            shown += f" (+{len(counters) - max_counters})"
        lines.append((str(r["name"]), str(r["state"]), str(r["pid"] or "-"),
                      "-" if r.get("restarts") is None else str(r["restarts"]),
                      "-" if age is None else f"{age:.1f} s ago", shown))
    widths = [max(len(l[i]) for l in lines) for i in range(len(head) - 1)]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(l[:-1], widths)) + "  " + l[-1] for l in lines)
