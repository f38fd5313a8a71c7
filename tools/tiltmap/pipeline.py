"""The main job: the whole service set on a bus, sweeps, then the files of docs/design.md §8.

`tiltmap run` (simulated devices from a scene, or the real ones), `tiltmap replay LOG --out DIR`
and `tiltmap import CLOUD... --out DIR` differ only in where the data comes from; all three end in
`collect_outputs` and `write_outputs`, so every source leaves the same files behind.
"""
from __future__ import annotations

import itertools
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from tiltmap_lcm import (heartbeat_t, mls_request_t, mls_snapshot_t, nav_grid_t, plane_list_t,
                         sweep_request_t, sweep_status_t)

from . import paths
from .testbus import Listener, fresh_url

DEFAULT_CONFIG = paths.REPO / "tools" / "services.toml"
HARDWARE_CONFIG = paths.REPO / "tools" / "services.hardware.toml"
CLASS_NAMES = ("unknown", "free", "obstacle", "negative")


class RunError(RuntimeError):
    pass


@dataclass
class Collected:
    snapshot: mls_snapshot_t
    planes: plane_list_t | None
    grid: nav_grid_t | None
    heartbeats: dict[str, heartbeat_t] = field(default_factory=dict)
    sweeps: list[sweep_status_t] = field(default_factory=list)
    timings_s: dict[str, float] = field(default_factory=dict)


_request_ids = itertools.count(int(time.time()) % 100000 * 1000)


_progress_logged: dict[str, int] = {}


def progress_bar(fraction: float, text: str, width: int = 30, key: str = "progress") -> None:
    """A bar redrawn in place on a terminal; in a log (stderr not a terminal) one plain line each
    time `key`'s progress passes another tenth, so logs stay readable."""
    fraction = min(max(fraction, 0.0), 1.0)
    if sys.stderr.isatty():
        filled = int(round(fraction * width))
        sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {fraction * 100:5.1f}% {text}   ")
    else:
        tenth = int(fraction * 10)
        if _progress_logged.get(key) == tenth:
            return
        _progress_logged[key] = tenth
        sys.stderr.write(f"{key}: {fraction * 100:3.0f}% {text}\n")
    sys.stderr.flush()


def progress_end(key: str = "progress") -> None:
    """Ends a bar: a new line on a terminal; in a log the next bar of `key` starts afresh."""
    _progress_logged.pop(key, None)
    if sys.stderr.isatty():
        sys.stderr.write("\n")


def listen_outputs(url: str) -> Listener:
    return Listener(url, {"SWEEP_STATUS": sweep_status_t, "MLS_SNAPSHOT": mls_snapshot_t,
                          "PLANES": plane_list_t, "NAV_GRID": nav_grid_t, "HEARTBEAT": heartbeat_t})


def run_sweeps(listener: Listener, publish, sweeps: int, pan_deg: float, tilt_init_deg: float,
               tilt_end_deg: float, tilt_inc_deg: float, timeout_s: float = 120.0) -> list[sweep_status_t]:
    """Sends one SWEEP_REQUEST per sweep and follows SWEEP_STATUS with a progress bar.  A sweep that
    sync lost to a restart (the supervisor brought it back mid-sweep) is requested once more."""
    done = []
    for k in range(sweeps):
        for attempt in (1, 2):
            final = _one_sweep(listener, publish, f"sweep {k + 1}/{sweeps}", pan_deg, tilt_init_deg,
                               tilt_end_deg, tilt_inc_deg, timeout_s)
            if final.state == sweep_status_t.FAILED and final.message.startswith(SYNC_RESTARTED) and attempt == 1:
                sys.stderr.write(f"sweep {k + 1}: {final.message}: requesting it again\n")
                continue
            break
        if final.state == sweep_status_t.FAILED:
            raise RunError(f"sweep {k + 1} failed: {final.message}")
        done.append(final)
    return done


# How sync's SWEEP_STATUS FAILED begins when a restart lost the request (services/sync).
SYNC_RESTARTED = "sync restarted mid-sweep"


def sweep_request(sender: str, pan_deg: float, tilt_init_deg: float, tilt_end_deg: float,
                  tilt_inc_deg: float) -> sweep_request_t:
    """A one-pan SWEEP_REQUEST with a fresh request id (degrees in, radians on the wire)."""
    req = sweep_request_t()
    req.utime = int(time.time() * 1e6)
    req.request_id = next(_request_ids)
    req.sender = sender
    req.pans_rad = [math.radians(pan_deg)]
    req.npans = 1
    req.tilt_init_rad = math.radians(tilt_init_deg)
    req.tilt_end_rad = math.radians(tilt_end_deg)
    req.tilt_inc_rad = math.radians(tilt_inc_deg)
    return req


def _one_sweep(listener: Listener, publish, label: str, pan_deg: float, tilt_init_deg: float,
               tilt_end_deg: float, tilt_inc_deg: float, timeout_s: float) -> sweep_status_t:
    req = sweep_request("tiltmap-run", pan_deg, tilt_init_deg, tilt_end_deg, tilt_inc_deg)
    seen = len(listener.messages["SWEEP_STATUS"])
    publish("SWEEP_REQUEST", req)
    deadline = time.monotonic() + timeout_s
    final = None
    while time.monotonic() < deadline:
        with listener.cond:
            listener.cond.wait(0.2)
            mine = [s for s in listener.messages["SWEEP_STATUS"][seen:] if s.request_id == req.request_id]
        if mine and mine[-1] is not final:
            final = mine[-1]
            progress_bar(final.progress, f"{final.scans} scans", key=label)
            if final.state in (sweep_status_t.DONE, sweep_status_t.FAILED):
                break
    progress_end(label)
    if final is None or final.state not in (sweep_status_t.DONE, sweep_status_t.FAILED):
        raise RunError(f"{label}: no DONE/FAILED on SWEEP_STATUS within {timeout_s:.0f} s "
                       "(is sync running? see the service logs)")
    return final


def collect_outputs(listener: Listener, publish, timeout_s: float = 60.0) -> Collected:
    """Asks the map server for a full snapshot and waits for the planes and the grid made from it."""
    t0 = time.monotonic()
    req = mls_request_t()
    req.utime = int(time.time() * 1e6)
    req.request_id = next(_request_ids)
    req.sender = "tiltmap-run"
    req.kind = mls_request_t.SNAPSHOT
    snapshot = None
    for attempt in range(3):  # a request can be lost on UDP: ask again
        publish("MLS_REQUEST", req)
        try:
            snapshot = listener.wait_for("MLS_SNAPSHOT", lambda m: m.request_id == req.request_id, timeout_s / 3)
            break
        except TimeoutError:
            continue
    if snapshot is None:
        raise RunError("the map server did not answer MLS_REQUEST (is mls_map running?)")
    t_snap = time.monotonic()
    # planes and projection2d work on the newest snapshot they have (they skip older ones when the
    # map server publishes faster than they finish), so take the first snapshot at or after ours
    # that both have answered; fall back to what there is.
    deadline = time.monotonic() + timeout_s
    planes = grid = None
    while True:
        with listener.cond:
            snaps = {m.seq: m for m in listener.messages["MLS_SNAPSHOT"] if m.seq >= snapshot.seq}
            by_planes = {m.snapshot_seq: m for m in listener.messages["PLANES"] if m.snapshot_seq in snaps}
            by_grid = {m.snapshot_seq: m for m in listener.messages["NAV_GRID"] if m.snapshot_seq in snaps}
            both = sorted(set(by_planes) & set(by_grid))
            if both:
                seq = both[0]
                snapshot, planes, grid = snaps[seq], by_planes[seq], by_grid[seq]
                break
            if time.monotonic() > deadline:
                if by_planes or by_grid:  # one stage is down: keep what the other made
                    seq = min(set(by_planes) | set(by_grid))
                    snapshot, planes, grid = snaps[seq], by_planes.get(seq), by_grid.get(seq)
                if planes is None:
                    print("tiltmap: warning: no PLANES for the final map (planes stage down?)", file=sys.stderr)
                if grid is None:
                    print("tiltmap: warning: no NAV_GRID for the final map (projection2d down?)", file=sys.stderr)
                break
            listener.cond.wait(0.2)
    t_planes = t_grid = time.monotonic()
    beats: dict[str, heartbeat_t] = {}
    for hb in listener.messages["HEARTBEAT"]:
        beats[hb.name] = hb
    return Collected(snapshot, planes, grid, beats, list(listener.messages["SWEEP_STATUS"]),
                     {"snapshot_wait_s": t_snap - t0, "planes_wait_s": t_planes - t_snap,
                      "grid_wait_s": t_grid - t_planes})


def counters(hb: heartbeat_t | None) -> dict[str, int]:
    if hb is None:
        return {}
    return dict(zip(hb.counter_names, hb.counter_values))


def write_outputs(out: Path, collected: Collected, log_path: Path | None, params: dict,
                  timings: dict[str, float], point_attributes: dict | None = None) -> dict:
    """Writes the files of docs/design.md §8 into `out` and returns the summary, plus the same map in the
    formats other tools open (export_formats: points.pcd, blocks.ply, map.bt).  `point_attributes`:
    optional per-point arrays ("rgb" uint32 0x00RRGGBB, "intensity" float32) in the order the
    points went out on POINTS, for points.pcd."""
    from . import export_formats, mls_io, nav_io, planes_io, points_npz, render, rig_check
    from .snapshot import decode_snapshot

    out.mkdir(parents=True, exist_ok=True)
    body = decode_snapshot(collected.snapshot)
    plane_of_block = planes_io.block_plane_map(collected.planes, body.nblocks) if collected.planes else None
    mls_io.write_blocks_csv(body, out / "blocks.csv", plane_of_block)
    if collected.planes is not None:
        planes_io.write_planes_json(collected.planes, out / "planes.json")
    else:
        (out / "planes.json").write_text("[]\n")
    if collected.grid is not None:
        nav_io.write_nav_files(nav_io.decode_nav_grid(collected.grid), out)
    if log_path is not None and log_path.exists():
        points_npz.write_points_npz(log_path, out / "points.npz")
    render.render_map(body, out / "map.png", color_by="kind")
    render.render_map(body, out / "planes.png", color_by="plane", plane_of_block=plane_of_block,
                      planes=collected.planes)
    export_formats.write_run_exports(out, body, out / "points.npz" if log_path is not None and log_path.exists()
                                     else None, point_attributes)

    summary = {
        "scans": int(sum(s.scans for s in collected.sweeps if s.state == sweep_status_t.DONE)) or
                 int(counters(collected.heartbeats.get("sync")).get("scans_in", 0)),
        "points_inserted": int(collected.snapshot.points_inserted),
        "blocks": int(body.nblocks),
        "planes": [] if collected.planes is None else [
            {"id": p.id, "label": planes_io.LABELS.get(p.label, "other"), "inliers": p.ninliers,
             "normal": list(p.normal), "point": list(p.point)} for p in collected.planes.planes],
        "grid": {} if collected.grid is None else dict(zip(CLASS_NAMES, [int(c) for c in collected.grid.counts])),
        "timings_s": timings,
        "services": {name: {"state": hb.state, "counters": counters(hb)}
                     for name, hb in sorted(collected.heartbeats.items())},
        "parameters": params,
    }
    if collected.planes is not None:
        summary["timings_s"]["planes_compute_s"] = collected.planes.compute_ms / 1000.0
    summary["rig_check"] = rig_check.check_run(out, params.get("noise_scale", 1.0))
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str) + "\n")
    return summary


def print_table(summary: dict, out: Path) -> None:
    rows = [("scans", summary["scans"]), ("points", summary["points_inserted"]),
            ("blocks", summary["blocks"]), ("planes", len(summary["planes"]))]
    labels: dict[str, int] = {}
    for p in summary["planes"]:
        labels[p["label"]] = labels.get(p["label"], 0) + 1
    rows.append(("  by label", ", ".join(f"{k} {v}" for k, v in sorted(labels.items())) or "-"))
    for name in CLASS_NAMES:
        if name in summary["grid"]:
            rows.append((f"grid {name} cells", summary["grid"][name]))
    for k, v in summary["timings_s"].items():
        rows.append((f"time {k}", f"{v:.2f} s"))
    mem = summary["services"].get("mls_map", {}).get("counters", {}).get("memory_bytes")
    if mem is not None:
        rows.append(("map server memory", f"{mem / 1024:.0f} KiB"))
    width = max(len(r[0]) for r in rows)
    print(f"\ntiltmap -> {out}")
    for k, v in rows:
        print(f"  {k:<{width}}  {v}")
    print("  files: " + ", ".join(sorted(p.name for p in out.iterdir() if p.is_file())))


def fresh_run_dir(out: Path) -> Path:
    """DIR/run for the ptys and the map server's checkpoints, emptied: a new run starts from an empty
    map (restoring a checkpoint is for a server restarted within one run)."""
    import shutil
    run_dir = out / "run"
    shutil.rmtree(run_dir, ignore_errors=True)
    run_dir.mkdir(parents=True)
    return run_dir


def bus_url(explicit: str | None) -> str:
    """A run gets its own port (ttl=0) unless told otherwise, so two runs never mix."""
    return explicit or os.environ.get("TILTMAP_RUN_LCM_URL") or fresh_url()


UPSTREAM_OF_SYNC = ("LASER_SCAN", "PTU_MOTION", "PTU_STATE", "ROBOT_POSE")


@dataclass
class Session:
    """What a run's data source needs: the bus, a way to publish, the output listener, the timings,
    and an optional check of the final map (e.g. that every point sent arrived)."""
    url: str
    publish: object
    listener: Listener
    timings: dict
    check: object = lambda collected: None


def run_session(command: str, out: Path, feed, *, config: Path = DEFAULT_CONFIG, overrides=(),
                variables: dict[str, str] | None = None, only: list[str] | None = None,
                lcm_url: str | None = None, params: dict | None = None,
                point_attributes: dict | None = None) -> int:
    """One run of the service set on its own bus, recorded into DIR/bus.lcmlog: start the services,
    `feed(session)` brings the data (sweeps, a replayed log, clouds), then the final map, planes and
    grid are collected and the files of docs/design.md §8 written (`point_attributes`: see write_outputs).
    Returns the exit code."""
    import lcm

    from .recording import Recorder
    from .supervisor import Supervisor, SupervisorError

    out.mkdir(parents=True, exist_ok=True)
    url = bus_url(lcm_url)
    log_path = out / "bus.lcmlog"
    recorder = Recorder(log_path, ".*", url)
    listener = listen_outputs(url)
    supervisor = Supervisor(config, overrides=list(overrides), vars=dict(variables or {}), log_dir=out / "logs",
                            lcm_url=url, only=only, run_dir=fresh_run_dir(out))
    timings: dict[str, float] = {}
    try:
        t0 = time.monotonic()
        recorder.start()
        print(f"tiltmap {command}: starting the service set ({config.name}) on {url}", file=sys.stderr)
        supervisor.start()
        timings["startup_s"] = time.monotonic() - t0
        bus = lcm.LCM(url)

        def publish(channel: str, msg) -> None:
            bus.publish(channel, msg.encode())

        session = Session(url, publish, listener, timings)
        feed(session)
        t0 = time.monotonic()
        collected = collect_outputs(listener, publish)
        session.check(collected)
        timings["final_map_planes_grid_s"] = time.monotonic() - t0
    except (RunError, SupervisorError) as e:
        print(f"tiltmap {command}: {e}\n  service logs: {out / 'logs'}", file=sys.stderr)
        return 1
    finally:
        supervisor.stop()
        recorder.stop()
        listener.close()
    t0 = time.monotonic()
    summary = write_outputs(out, collected, log_path, dict(params or {}, lcm_url=url), timings,
                            point_attributes=point_attributes)
    summary["timings_s"]["write_outputs_s"] = time.monotonic() - t0
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str) + "\n")
    print_table(summary, out)
    from .rig_check import print_warning
    print_warning(summary.get("rig_check"), command)
    return 0


def replay_to_outputs(log: Path, out: Path, speed: float = 1.0, overrides: list[str] = (),
                      lcm_url: str | None = None, robot_size_m: float = 0.5) -> int:
    """`tiltmap replay LOG --out DIR`: the stages downstream of the log's data, fed by lcm-logplayer,
    then the same files as a run.  A log with laser scans is converted by sync; one with POINTS
    only (an import, devsim's direct mode) starts at the map server."""
    from . import lcmlog
    from .recording import replay

    channels = {e.channel for e in lcmlog.events(log)}
    if "LASER_SCAN" in channels:
        stages, play = ["sync", "mls_map", "planes", "projection2d"], UPSTREAM_OF_SYNC
    elif "POINTS" in channels:
        stages, play = ["mls_map", "planes", "projection2d"], ("POINTS", "SWEEP_STATUS")
    else:
        print(f"tiltmap replay: {log} has neither LASER_SCAN nor POINTS (channels: {sorted(channels)})",
              file=sys.stderr)
        return 2

    def feed(session: Session) -> None:
        t0 = time.monotonic()
        replay(log, session.url, speed, channels="|".join(play))
        session.timings["replay_s"] = time.monotonic() - t0
        time.sleep(0.5)  # let the last scans through sync and the map

    return run_session("replay", out, feed, overrides=overrides, lcm_url=lcm_url, only=stages,
                       variables={"robot_size_mm": str(round(robot_size_m * 1000))},
                       params={"log": str(log), "speed": speed, "robot_size_m": robot_size_m})
