"""`tiltmap replay LOG --only STAGE`: one stage against a recorded log, and what changed.

    tiltmap replay out/demo/bus.lcmlog --only planes --set planes.min_inliers=80 --out out/p80
    tiltmap replay out/demo/bus.lcmlog --only planes --against out/other/bus.lcmlog --out out/cmp

The stage is started alone under the supervisor (its table of tools/services.toml, with the
`--set`s: a service field such as `planes.command=...` changes how it is run, any other key is a
parameter of the stage, appended to its command as `--set KEY=VALUE`), fed the log's input
channels of that stage at their recorded times (`--speed K`) or as fast as it takes them
(`--fast`: each snapshot waits for its answer; POINTS go in batches, each ended by a request the
map server answers only once it holds everything before it), and its output is recorded into
DIR/bus.lcmlog.  Then its final output is compared with the log's own output of that stage:

- planes: planes matched by normal and offset; added, lost, and how far the matched ones moved;
- mls_map: blocks matched per cell by kind and height; added, removed, moved; and the ray
  consistency of both maps (the map server's own offline `--replay`, services/mls_map/README.md);
- projection2d: cells per class that changed, and DIR/grid_diff.png.

`--against OTHER_LOG` starts nothing: it compares the two logs' outputs of the stage.

The parameters the log was recorded with (the scene's pose and height, the robot size) come from
the run's summary.json beside the log; a log without one is taken as made with the service
file's defaults, and the report says so.  Files in DIR: comparison.txt (its first line is
"STAGE: no difference" or "STAGE: ..."), comparison.json, the final outputs in the run's formats
(planes.json, blocks.csv or the nav_* files; planes_before.json, blocks_before.csv or nav_before/
for the log's own), bus.lcmlog and logs/.
"""
from __future__ import annotations

import json
import math
import re
import select
import subprocess
import sys
import threading
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tiltmap_lcm import (error_t, heartbeat_t, mls_request_t, mls_snapshot_t, nav_grid_t, plane_list_t,
                         point_cloud_t)

from . import lcmlog, paths
from .supervisor_config import SERVICE_DEFAULTS, load_service_set

DEFAULT_CONFIG = paths.REPO / "tools" / "services.toml"
PLANE_MATCH_ANGLE_DEG = 10.0     # planes this far apart in normal ...
PLANE_MATCH_OFFSET_M = 0.10      # ... or in offset are different planes, not one plane moved
SAME_ANGLE_DEG = 1e-3            # below these a matched plane has not moved
SAME_OFFSET_M = 1e-4
SAME_BLOCK_M = 1e-4              # a matched block whose mean, top or height moved less has not moved
FAST_BATCH = 25                  # POINTS per batch in --fast
ANSWER_TIMEOUT_S = 30.0


@dataclass
class StageIO:
    inputs: tuple[str, ...]
    output: str
    output_type: type
    trigger: str | None          # the input each of which gets one output (matched by snapshot_seq)


STAGES = {
    "planes": StageIO(("MLS_SNAPSHOT", "ROBOT_POSE"), "PLANES", plane_list_t, "MLS_SNAPSHOT"),
    "projection2d": StageIO(("MLS_SNAPSHOT", "PROJECTION_PARAMS", "ROBOT_POSE"), "NAV_GRID", nav_grid_t,
                            "MLS_SNAPSHOT"),
    "mls_map": StageIO(("POINTS", "SWEEP_STATUS", "MLS_REQUEST", "MLS_LOAD"), "MLS_SNAPSHOT", mls_snapshot_t, None),
}


class StageReplayError(RuntimeError):
    pass


def say(text: str) -> None:
    print(f"tiltmap replay: {text}", file=sys.stderr, flush=True)


# ----------------------------------------------------------------------- what the log was made with
def recorded_variables(log: Path) -> tuple[dict[str, str], str]:
    """The service file's ${vars} the log's run used, from the summary.json (or the comparison.json
    of a stage replay) beside it, and where they came from."""
    folder = log.resolve().parent
    cmp = folder / "comparison.json"
    if cmp.exists():
        try:
            return dict(json.loads(cmp.read_text())["variables"]), str(cmp)
        except (ValueError, KeyError, TypeError):
            pass
    summary = folder / "summary.json"
    if not summary.exists():
        return {}, f"no summary.json beside {log}: the service file's defaults are taken as the recorded parameters"
    try:
        params = json.loads(summary.read_text()).get("parameters", {})
    except ValueError as e:
        return {}, f"{summary} does not parse ({e}): the service file's defaults are taken"
    out: dict[str, str] = {}
    if params.get("robot_size_m") is not None:
        out["robot_size_mm"] = str(round(float(params["robot_size_m"]) * 1000))
    if params.get("scene"):
        from .scene import Scene
        try:
            scene = Scene.load(params["scene"])
            # as `tiltmap run` sets them (tools/tiltmap/commands/run.py)
            out.update({"scene": str(Path(params["scene"]).resolve()), "h0_mm": str(round(scene.h0 * 1000)),
                        "robot_x_mm": str(round(scene.robot[0] * 1000)),
                        "robot_y_mm": str(round(scene.robot[1] * 1000)),
                        "robot_angle_deg": str(math.degrees(scene.robot[2]))})
        except (OSError, ValueError) as e:
            return out, f"{summary}: its scene {params['scene']} cannot be read ({e}): its pose is the default"
    return out, str(summary)


def recorded_command(log: Path, stage: str) -> list[str] | None:
    """The command line the stage ran with in the log's run: the supervisor's start line in
    logs/STAGE.log beside the log (None when there is none)."""
    path = log.resolve().parent / "logs" / f"{stage}.log"
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return None
    starts = [m.group(1) for m in map(re.compile(r"^--- supervisor: start #\d+ at \S+: (.*)$").match, lines) if m]
    return starts[-1].split() if starts else None


# ----------------------------------------------------------------------- --set: fields and parameters
def split_overrides(stage: str, items: list[str]) -> tuple[list[str], list[tuple[str, str]]]:
    """`STAGE.FIELD=V` for a supervisor field (command, ready, ...) stays a field override; any
    other `STAGE.KEY=V` is a parameter of the stage: (KEY, V)."""
    fields, params = [], []
    for item in items:
        key, eq, value = item.partition("=")
        svc, dot, rest = key.strip().partition(".")
        if not eq or not dot or not rest:
            raise StageReplayError(f"--set wants {stage}.KEY=VALUE, got {item!r}")
        if svc != stage:
            raise StageReplayError(f"--set {item!r}: only {stage} runs (--only {stage}); its keys are {stage}.KEY")
        if rest in SERVICE_DEFAULTS:
            fields.append(item)
        else:
            params.append((rest, value.strip()))
    return fields, params


def _config_keys(argv: list[str]) -> tuple[Path | None, set[str]]:
    """The keys a C++-style command line knows: its --config file's and its own --set keys."""
    keys: set[str] = set()
    path = None
    for k, a in enumerate(argv):
        if a == "--config" and k + 1 < len(argv):
            path = Path(argv[k + 1])
        elif a.startswith("--config="):
            path = Path(a.split("=", 1)[1])
        elif a == "--set" and k + 1 < len(argv):
            keys.add(argv[k + 1].split("=", 1)[0].strip())
    if path is not None:
        from .config import flatten
        try:
            keys |= set(flatten(tomllib.loads(path.read_text())))
        except (OSError, tomllib.TOMLDecodeError):
            pass
    return path, keys


def parameter_arguments(stage: str, argv: list[str], params: list[tuple[str, str]]) -> tuple[list[str], list[str]]:
    """`--set KEY=V` arguments for the stage's command, with KEY spelt as the stage spells it:
    the C++ planes stage keeps its keys under [planes] (planes.min_inliers), mls_map and part of
    projection2d's at the top (carve_margin_sigmas, step_height); a kit stage takes either.
    Returns (arguments, notes)."""
    path, known = _config_keys(argv)
    out, notes = [], []
    for key, value in params:
        if key in known:
            name = key
        elif f"{stage}.{key}" in known:
            name = f"{stage}.{key}"
        elif path is not None:
            sectioned = any(k.startswith(stage + ".") for k in known)
            name = f"{stage}.{key}" if sectioned else key
            notes.append(f"{key} is not in {path}; passed as --set {name}={value} (the stage refuses it if unknown)")
        else:
            name = key
        out += ["--set", f"{name}={value}"]
    return out, notes


# ----------------------------------------------------------------------- the bus
class Tap:
    """Every message of some channels, raw, with its arrival order; decoding is the caller's (a
    message that does not decode must not stop the tap)."""

    def __init__(self, url: str, channels: list[str]):
        import lcm
        self.lc = lcm.LCM(url)
        self.messages: list[tuple[str, bytes]] = []
        self.cond = threading.Condition()
        self._quit = False
        for ch in channels:
            self.lc.subscribe(re.escape(ch), self._on)
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _on(self, channel: str, data: bytes) -> None:
        with self.cond:
            self.messages.append((channel, data))
            self.cond.notify_all()

    def _loop(self) -> None:
        fd = self.lc.fileno()
        while not self._quit:
            if select.select([fd], [], [], 0.05)[0]:
                self.lc.handle()

    def decoded(self, channel: str, lcm_type: type, start: int = 0) -> list:
        out = []
        with self.cond:
            items = list(self.messages[start:])
        for ch, data in items:
            if ch == channel:
                try:
                    out.append(lcm_type.decode(data))
                except Exception:  # noqa: BLE001 - someone else's message on the channel
                    pass
        return out

    def undecodable(self, channel: str, lcm_type: type) -> int:
        """How many messages on channel do not decode as lcm_type."""
        with self.cond:
            items = [d for ch, d in self.messages if ch == channel]
        bad = 0
        for data in items:
            try:
                lcm_type.decode(data)
            except Exception:  # noqa: BLE001
                bad += 1
        return bad

    def wait(self, predicate, timeout: float) -> bool:
        """Waits until predicate() (called under the lock-free snapshot) is true."""
        deadline = time.monotonic() + timeout
        while True:
            if predicate():
                return True
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            with self.cond:
                self.cond.wait(min(left, 0.1))

    def close(self) -> None:
        self._quit = True
        self.thread.join(timeout=2)


_request_ids = iter(range(int(time.time()) % 100000 * 1000 + 500, 1 << 62))


def _map_request(region: tuple[float, float] | None) -> mls_request_t:
    req = mls_request_t()
    req.utime = int(time.time() * 1e6)
    req.request_id = next(_request_ids)
    req.sender = "tiltmap-replay-only"
    req.kind = mls_request_t.SNAPSHOT
    if region is not None:  # a barrier: a one-cell answer, sent only once the queue before it is in
        req.has_region = True
        req.min_x, req.min_y = region[0] - 0.01, region[1] - 0.01
        req.max_x, req.max_y = region[0] + 0.01, region[1] + 0.01
    return req


def _answered(tap: Tap, request_id: int, start: int = 0) -> bool:
    return any(m.request_id == request_id for m in tap.decoded("MLS_SNAPSHOT", mls_snapshot_t, start)) or \
        any(m.request_id == request_id for m in tap.decoded("ERRORS", error_t, start))


def feed(events: list, io: StageIO, stage: str, tap: Tap, publish, speed: float, fast: bool,
         target_points: int | None = None) -> dict:
    """Publishes the log's input events; returns what the feed did (counts, waits, timeouts).
    target_points (the map, --fast): no more POINTS once the map holds that many points."""
    from .pipeline import progress_bar, progress_end
    done = {"published": 0, "timeouts": 0, "barriers": 0, "points_held_back": 0}
    inserted = 0       # the map's points at the last barrier
    pending = 0        # points sent since
    fed_points: list = []
    done["_points"] = fed_points  # (what the map was built from, for its ray consistency)
    if not events:
        return done
    t_first = events[0].timestamp
    wall0 = time.monotonic()
    timeout = ANSWER_TIMEOUT_S
    since_barrier = 0
    origin_xy = None
    out_channel = io.output
    for k, e in enumerate(events):
        if fast and stage == "mls_map" and e.channel != "POINTS" and since_barrier:
            inserted, pending = _barrier(tap, publish, origin_xy, done, timeout, inserted + pending), 0
            since_barrier = 0
        if fast and stage == "mls_map" and e.channel == "POINTS" and target_points is not None:
            try:
                n = point_cloud_t.decode(e.data).npoints
            except Exception:  # noqa: BLE001
                n = 0
            if inserted + pending + n >= target_points - 1000 and since_barrier:  # near the end: exactly
                inserted, pending = _barrier(tap, publish, origin_xy, done, timeout, inserted + pending), 0
                since_barrier = 0
            if inserted + pending >= target_points:
                done["points_held_back"] += 1
                continue
            pending += n
        if not fast:
            wait = wall0 + (e.timestamp - t_first) / 1e6 / speed - time.monotonic()
            if wait > 0:
                time.sleep(wait)
        seen = len(tap.messages)
        publish(e.channel, e.data)
        done["published"] += 1
        if e.channel == "POINTS":
            fed_points.append(e)
        if fast and e.channel == io.trigger:
            try:
                seq = mls_snapshot_t.decode(e.data).seq
            except Exception:  # noqa: BLE001 - a bad snapshot in the log: the stage refuses it too
                continue
            ok = tap.wait(lambda: any(m.snapshot_seq == seq for m in tap.decoded(out_channel, io.output_type, seen)),
                          timeout)
            if not ok:
                _no_garbage(tap, out_channel, io.output_type)
                done["timeouts"] += 1
                say(f"warning: {stage} gave no {out_channel} for snapshot {seq} within {timeout:g} s "
                    f"(an answer is its {out_channel} with snapshot_seq = {seq}: does the stage set it?)")
                timeout = 2.0  # the stage does not answer each one: go on without long waits
        if fast and stage == "mls_map" and e.channel == "POINTS":
            if origin_xy is None:
                try:
                    c = point_cloud_t.decode(e.data)
                    origin_xy = (c.origins[0][0], c.origins[0][1]) if c.norigins else None
                except Exception:  # noqa: BLE001
                    pass
            since_barrier += 1
            if since_barrier >= FAST_BATCH:
                inserted, pending = _barrier(tap, publish, origin_xy, done, timeout, inserted + pending), 0
                since_barrier = 0
        progress_bar((k + 1) / len(events), f"{done['published']} messages", key=f"replay {stage}")
    if fast and stage == "mls_map" and since_barrier:
        _barrier(tap, publish, origin_xy, done, timeout, inserted + pending)
    progress_end(f"replay {stage}")
    return done


def _no_garbage(tap: Tap, channel: str, lcm_type: type) -> None:
    """Raises when the stage's output arrives but does not decode: waiting longer cannot help."""
    bad = tap.undecodable(channel, lcm_type)
    if bad:
        raise StageReplayError(f"{bad} message(s) on {channel} do not decode as {lcm_type.__name__}: the stage "
                               f"and this program disagree on the type (changed lcmtypes/? run `make setup` "
                               f"so both are generated from the same .lcm files)")


def _barrier(tap: Tap, publish, origin_xy, done: dict, timeout: float, guess: int) -> int:
    """A request the map server answers only once every POINTS before it is in; returns the
    points its map then holds (`guess` when the answer does not say)."""
    req = _map_request(origin_xy or (0.0, 0.0))
    seen = len(tap.messages)
    publish("MLS_REQUEST", req.encode())
    done["barriers"] += 1
    if not tap.wait(lambda: _answered(tap, req.request_id, seen), timeout):
        _no_garbage(tap, "MLS_SNAPSHOT", mls_snapshot_t)
        done["timeouts"] += 1
        say(f"warning: the map server did not answer request {req.request_id} within {timeout:g} s")
        return guess
    answers = [m for m in tap.decoded("MLS_SNAPSHOT", mls_snapshot_t, seen) if m.request_id == req.request_id]
    return int(answers[-1].points_inserted) if answers else guess


def inputs_heard_by(events: list, log: Path, stage: str) -> tuple[list, str]:
    """The input events the recorded stage can have heard: from its first heartbeat in the log on
    (it subscribes just before it; what came earlier, e.g. the scans sync publishes before the
    map server is up, never reached it)."""
    t_start = None
    for e in lcmlog.events(log, {"HEARTBEAT"}):
        try:
            if heartbeat_t.decode(e.data).name == stage:
                t_start = e.timestamp
                break
        except Exception:  # noqa: BLE001
            pass
    if t_start is None:
        return events, ""
    kept = [e for e in events if e.timestamp >= t_start]
    dropped = len(events) - len(kept)
    return kept, (f"{dropped} input messages recorded before {stage} was up in the recorded run are not fed"
                  if dropped else "")


def map_inputs_of(events: list, log: Path, final: mls_snapshot_t) -> tuple[list, str]:
    """The map server's inputs recorded before the log's final map was published.  (The log's
    order of POINTS against a request is the recorder's, which can differ from the map server's
    by a scan: --fast stops the POINTS where the replayed map holds as many points as the log's.)"""
    t_final = None
    for e in lcmlog.events(log, {"MLS_SNAPSHOT"}):
        try:
            if mls_snapshot_t.decode(e.data).seq == final.seq:
                t_final = e.timestamp
        except Exception:  # noqa: BLE001
            pass
    if t_final is None:
        return events, ""
    kept = [e for e in events if e.timestamp <= t_final]
    dropped = len(events) - len(kept)
    note = (f"{dropped} input messages after the log's final map (snapshot {final.seq}) are not fed"
            if dropped else "")
    return kept, note


# ----------------------------------------------------------------------- the outputs to compare
def final_map(snapshots: list[mls_snapshot_t], requests: list[mls_request_t]) -> mls_snapshot_t | None:
    """The last whole-map snapshot: an answer to a whole-map request, or a periodic one."""
    whole = {r.request_id for r in requests if r.kind == mls_request_t.SNAPSHOT and not r.has_region}
    whole |= {r.request_id for r in requests if r.kind == mls_request_t.CLEAR}
    full = [s for s in snapshots if s.request_id == 0 or s.request_id in whole]
    return full[-1] if full else (snapshots[-1] if snapshots else None)


def by_snapshot(msgs: list) -> dict[int, object]:
    out = {}
    for m in msgs:
        out[int(m.snapshot_seq)] = m  # the last answer to a snapshot wins (a re-projection)
    return out


# ----------------------------------------------------------------------- planes
def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    n = np.linalg.norm(v)
    return v / n if n > 0 else v


def compare_planes(before: plane_list_t, after: plane_list_t) -> dict:
    """Planes matched by normal and offset: each pair within PLANE_MATCH_* of each other, nearest
    first; the rest are lost (before only) or added (after only)."""
    from .planes_io import LABELS
    a, b = list(before.planes), list(after.planes)
    pairs = []
    for ia, pa in enumerate(a):
        na, xa = _unit(pa.normal), np.asarray(pa.point, float)
        for ib, pb in enumerate(b):
            nb, xb = _unit(pb.normal), np.asarray(pb.point, float)
            angle = math.degrees(math.acos(min(1.0, abs(float(na @ nb)))))
            offset = 0.5 * (abs(float(na @ (xb - xa))) + abs(float(nb @ (xa - xb))))
            if angle <= PLANE_MATCH_ANGLE_DEG and offset <= PLANE_MATCH_OFFSET_M:
                pairs.append((angle / PLANE_MATCH_ANGLE_DEG + offset / PLANE_MATCH_OFFSET_M, ia, ib, angle, offset))
    pairs.sort()
    used_a, used_b, matched = set(), set(), []

    def desc(p) -> dict:
        return {"id": int(p.id), "label": LABELS.get(int(p.label), "other"), "inliers": int(p.ninliers),
                "point": [round(float(v), 4) for v in p.point], "normal": [round(float(v), 4) for v in _unit(p.normal)]}

    for _, ia, ib, angle, offset in pairs:
        if ia in used_a or ib in used_b:
            continue
        used_a.add(ia)
        used_b.add(ib)
        pa, pb = a[ia], b[ib]
        moved = angle > SAME_ANGLE_DEG or offset > SAME_OFFSET_M
        same_blocks = sorted(pa.inlier_block) == sorted(pb.inlier_block)
        matched.append({"before": desc(pa), "after": desc(pb), "angle_deg": angle, "offset_m": offset,
                        "moved": moved, "relabelled": int(pa.label) != int(pb.label),
                        "inliers_changed": not same_blocks,
                        "changed": moved or int(pa.label) != int(pb.label) or not same_blocks})
    lost = [desc(a[i]) for i in range(len(a)) if i not in used_a]
    added = [desc(b[i]) for i in range(len(b)) if i not in used_b]
    changed = [m for m in matched if m["changed"]]
    return {"before_planes": len(a), "after_planes": len(b), "added": added, "lost": lost, "matched": matched,
            "moved": sum(m["moved"] for m in matched), "changed": len(changed),
            "max_angle_deg": max((m["angle_deg"] for m in matched), default=0.0),
            "max_offset_m": max((m["offset_m"] for m in matched), default=0.0),
            "different": bool(added or lost or changed)}


def planes_text(c: dict) -> list[str]:
    lines = [f"planes: {c['before_planes']} before, {c['after_planes']} after: {len(c['added'])} added, "
             f"{len(c['lost'])} lost, {c['moved']} moved (largest {c['max_angle_deg']:.3f} deg, "
             f"{c['max_offset_m'] * 1000:.1f} mm), {c['changed']} of {len(c['matched'])} matched changed"]

    def one(p: dict) -> str:
        return (f"#{p['id']} {p['label']} {p['inliers']} blocks at ({', '.join(f'{v:.2f}' for v in p['point'])}) "
                f"normal ({', '.join(f'{v:.2f}' for v in p['normal'])})")
    lines += [f"  added: {one(p)}" for p in c["added"]]
    lines += [f"  lost:  {one(p)}" for p in c["lost"]]
    for m in c["matched"]:
        what = "same" if not m["changed"] else ", ".join(
            w for w, on in (("moved", m["moved"]), ("relabelled", m["relabelled"]),
                            ("other inliers", m["inliers_changed"])) if on)
        lines.append(f"  {one(m['before'])} -> #{m['after']['id']} {m['after']['label']} {m['after']['inliers']} "
                     f"blocks: {m['angle_deg']:.3f} deg, {m['offset_m'] * 1000:.1f} mm ({what})")
    return lines


# ----------------------------------------------------------------------- the map
def compare_maps(before, after) -> dict:
    """Blocks (decoded mls_block_list_t) matched per world cell: same kind, the nearest in height
    whose spans, widened by half a cell, overlap.  Unmatched ones are removed / added; matched
    ones whose mean, top or height differ by more than SAME_BLOCK_M moved."""
    from .mls_io import columns
    if before.encode() == after.encode():
        n = int(before.nblocks)
        return {"before_blocks": n, "after_blocks": n, "added": 0, "removed": 0, "moved": 0,
                "max_move_m": 0.0, "mean_move_m": 0.0, "identical": True, "different": False,
                "added_by_kind": {}, "removed_by_kind": {}}
    ca, cb = columns(before), columns(after)
    cs = float(before.cell_size_m)

    def cells(c: dict, body) -> list:
        x = body.origin_x_m + (c["i"].astype(float) + 0.5) * body.cell_size_m
        y = body.origin_y_m + (c["j"].astype(float) + 0.5) * body.cell_size_m
        return list(zip(np.floor((x - before.origin_x_m) / cs).astype(int).tolist(),
                        np.floor((y - before.origin_y_m) / cs).astype(int).tolist()))

    groups: dict[tuple, tuple[list, list]] = {}
    for k, key in enumerate(cells(ca, before)):
        groups.setdefault(key, ([], []))[0].append(k)
    for k, key in enumerate(cells(cb, after)):
        groups.setdefault(key, ([], []))[1].append(k)
    half = 0.5 * cs
    moves, removed, added = [], [], []
    for ka, kb in groups.values():
        free_b = list(kb)
        for i in ka:
            best, best_d = None, None
            for j in free_b:
                if ca["kind"][i] != cb["kind"][j]:
                    continue
                if cb["bottom"][j] - half > ca["z"][i] + half or ca["bottom"][i] - half > cb["z"][j] + half:
                    continue
                d = abs(float(ca["z"][i]) - float(cb["z"][j]))
                if best is None or d < best_d:
                    best, best_d = j, d
            if best is None:
                removed.append(i)
                continue
            free_b.remove(best)
            move = max(abs(float(ca[f][i]) - float(cb[f][best])) for f in ("x", "y", "z", "height"))
            moves.append(move)
        added += free_b
    moved = [m for m in moves if m > SAME_BLOCK_M]
    kind_name = {0: "horizontal", 1: "vertical"}

    def by_kind(c: dict, idx: list) -> dict:
        return {kind_name[k]: int(np.sum(c["kind"][idx] == k)) for k in (0, 1)} if idx else {}
    return {"before_blocks": int(before.nblocks), "after_blocks": int(after.nblocks), "added": len(added),
            "removed": len(removed), "moved": len(moved), "max_move_m": max(moved, default=0.0),
            "mean_move_m": float(np.mean(moved)) if moved else 0.0, "identical": False,
            "different": bool(added or removed or moved),
            "added_by_kind": by_kind(cb, added), "removed_by_kind": by_kind(ca, removed)}


def ray_consistency(argv: list[str], log: Path) -> tuple[float | None, str]:
    """mls.ray_consistency of the map the map server's offline --replay builds from the log's
    POINTS with this command line's parameters; (None, why) for a program that is not the map server."""
    if not argv or not Path(argv[0]).name.startswith("tiltmap-mls-map"):
        return None, (f"not computed: {Path(argv[0]).name if argv else '?'} is not tiltmap-mls-map "
                      "(only its --replay judges a map)")
    try:
        r = subprocess.run(list(argv) + ["--replay", str(log), "--holdout", "1"], capture_output=True,
                           text=True, timeout=300)
    except (OSError, subprocess.SubprocessError) as e:
        return None, f"not computed: {e}"
    m = re.search(r"^mls\.ray_consistency:\s*([0-9.eE+-]+)", r.stdout, re.M)
    if r.returncode != 0 or not m:
        tail = (r.stderr or r.stdout).strip().splitlines()[-1:] or [""]
        return None, f"not computed: --replay exit {r.returncode}: {tail[0]}"
    return float(m.group(1)), " ".join(argv[1:] + ["--replay", str(log)])


def map_text(c: dict) -> list[str]:
    lines = [f"map: {c['before_blocks']} blocks before, {c['after_blocks']} after: {c['added']} added, "
             f"{c['removed']} removed, {c['moved']} moved (largest {c['max_move_m'] * 1000:.1f} mm, "
             f"mean {c['mean_move_m'] * 1000:.1f} mm)"]
    if c.get("points_before") != c.get("points_after"):
        lines.append(f"  points in the map: {c.get('points_before')} before, {c.get('points_after')} after")
    if c.get("added_by_kind") or c.get("removed_by_kind"):
        lines.append(f"  added by kind {c['added_by_kind']}, removed by kind {c['removed_by_kind']}")
    rc = c.get("ray_consistency", {})
    for side in ("before", "after"):
        if side in rc:
            v = rc[side]["value"]
            lines.append(f"  ray consistency {side}: " + (f"{v:.4f}" if v is not None else "-") +
                         f"  ({rc[side]['how']})")
    return lines


# ----------------------------------------------------------------------- the grid
CHANGE_COLOURS = {0: (110, 110, 110), 1: (30, 170, 60), 2: (220, 30, 30), 3: (30, 80, 230)}


def _aligned(a, b) -> tuple[np.ndarray, np.ndarray, dict]:
    """Both class rasters on one grid: a's cells, extended to cover b; b resampled at those cell
    centres; unknown outside each grid."""
    res = a.resolution
    x0 = min(a.x_min, b.x_min)
    y0 = min(a.y_min, b.y_min)
    x1 = max(a.x_min + a.classes.shape[1] * a.resolution, b.x_min + b.classes.shape[1] * b.resolution)
    y1 = max(a.y_min + a.classes.shape[0] * a.resolution, b.y_min + b.classes.shape[0] * b.resolution)
    # keep a's cell edges
    x0 = a.x_min - math.ceil(round((a.x_min - x0) / res, 6)) * res
    y0 = a.y_min - math.ceil(round((a.y_min - y0) / res, 6)) * res
    w, h = int(math.ceil(round((x1 - x0) / res, 6))), int(math.ceil(round((y1 - y0) / res, 6)))
    xs = x0 + (np.arange(w) + 0.5) * res
    ys = y0 + (np.arange(h) + 0.5) * res

    def sample(g) -> np.ndarray:
        ix = np.floor((xs - g.x_min) / g.resolution).astype(int)
        iy = np.floor((ys - g.y_min) / g.resolution).astype(int)
        out = np.zeros((h, w), dtype=np.int8)
        okx, oky = (ix >= 0) & (ix < g.classes.shape[1]), (iy >= 0) & (iy < g.classes.shape[0])
        out[np.ix_(oky, okx)] = g.classes[np.ix_(iy[oky], ix[okx])]
        return out
    return sample(a), sample(b), {"x_min": x0, "y_min": y0, "resolution": res, "width": w, "height": h}


def compare_grids(before, after, png: Path | None) -> dict:
    """Cells per class that changed between two NavGrids (tiltmap.nav_io), and a picture of them."""
    from .nav_io import CLASS_NAMES
    a, b, geo = _aligned(before, after)
    changed = a != b
    confusion = [[int(np.sum((a == i) & (b == j))) for j in range(4)] for i in range(4)]
    per_class = {CLASS_NAMES[c]: {"before": int(np.sum(a == c)), "after": int(np.sum(b == c)),
                                  "lost": int(np.sum((a == c) & changed)), "gained": int(np.sum((b == c) & changed))}
                 for c in range(4)}
    header = {k: (getattr(before, k), getattr(after, k)) for k in ("robot_size", "step_height", "resolution")}
    header_changed = {k: v for k, v in header.items() if abs(float(v[0]) - float(v[1])) > 1e-6}
    result = {"cells": int(a.size), "changed": int(changed.sum()), "per_class": per_class,
              "confusion": confusion, "geometry": geo, "header_changed": header_changed,
              "same_geometry": before.classes.shape == after.classes.shape and
              abs(before.x_min - after.x_min) < 1e-6 and abs(before.y_min - after.y_min) < 1e-6,
              "different": bool(changed.any() or header_changed)}
    if png is not None:
        write_grid_diff_png(a, b, png, result)
        result["png"] = str(png)
    return result


def write_grid_diff_png(a: np.ndarray, b: np.ndarray, path: Path, result: dict, scale: int = 3) -> None:
    """Unchanged cells in their class colour, faded; changed ones in a strong colour of what they
    became; north (+y) up, legend below."""
    from .nav_io import CLASS_COLOURS, CLASS_NAMES, legend_picture
    from .png import write_png
    faded = (CLASS_COLOURS.astype(float) * 0.35 + 255 * 0.65).astype(np.uint8)
    rgb = faded[np.clip(a, 0, 3)].copy()
    changed = a != b
    strong = np.array([CHANGE_COLOURS[c] for c in range(4)], dtype=np.uint8)
    rgb[changed] = strong[np.clip(b, 0, 3)][changed]
    rgb = np.repeat(np.repeat(rgb[::-1], scale, axis=0), scale, axis=1)
    entries = [(f"now {CLASS_NAMES[c]} {result['per_class'][CLASS_NAMES[c]]['gained']}", CHANGE_COLOURS[c])
               for c in (1, 2, 3, 0)]
    entries.append((f"unchanged (faded) {result['cells'] - result['changed']}", (200, 200, 200)))
    write_png(path, legend_picture(rgb, entries))


def grid_text(c: dict) -> list[str]:
    lines = [f"grid: {c['changed']} of {c['cells']} cells changed class"]
    for name, v in c["per_class"].items():
        lines.append(f"  {name:<17} {v['before']:>6} -> {v['after']:>6}  (lost {v['lost']}, gained {v['gained']})")
    for k, (x, y) in c["header_changed"].items():
        lines.append(f"  {k}: {x:g} -> {y:g}")
    if not c["same_geometry"]:
        lines.append(f"  the grids differ in extent; compared on their union ({c['geometry']['width']} x "
                     f"{c['geometry']['height']} cells)")
    if c.get("png"):
        lines.append(f"  picture: {c['png']}")
    return lines


# ----------------------------------------------------------------------- comparing and writing
def compare(stage: str, before_msg, after_msg, out: Path, log_before: Path | None, argv_before: list[str],
            argv_after: list[str] | None, log_after: Path | None) -> tuple[dict, list[str]]:
    """The comparison of one stage's final outputs, and its lines of text; writes the outputs."""
    if stage == "planes":
        from .planes_io import write_planes_json
        write_planes_json(before_msg, out / "planes_before.json")
        write_planes_json(after_msg, out / "planes.json")
        c = compare_planes(before_msg, after_msg)
        return c, planes_text(c)
    if stage == "mls_map":
        from .mls_io import write_blocks_csv
        from .snapshot import decode_snapshot
        a, b = decode_snapshot(before_msg), decode_snapshot(after_msg)
        write_blocks_csv(a, out / "blocks_before.csv")
        write_blocks_csv(b, out / "blocks.csv")
        c = compare_maps(a, b)
        c["points_before"], c["points_after"] = int(before_msg.points_inserted), int(after_msg.points_inserted)
        rc = {}
        if log_before is not None:
            v, how = ray_consistency(argv_before, log_before)
            rc["before"] = {"value": v, "how": how}
        if argv_after is not None and log_after is not None:
            v, how = ray_consistency(argv_after, log_after)
            rc["after"] = {"value": v, "how": how}
        c["ray_consistency"] = rc
        return c, map_text(c)
    from .nav_io import decode_nav_grid, write_nav_files
    a, b = decode_nav_grid(before_msg), decode_nav_grid(after_msg)
    before_dir = out / "nav_before"
    write_nav_files(a, before_dir)
    write_nav_files(b, out)
    c = compare_grids(a, b, out / "grid_diff.png")
    return c, grid_text(c)


def write_report(out: Path, stage: str, report: dict, lines: list[str]) -> str:
    first = lines[0].split(": ", 1)[-1]
    headline = f"{stage}: no difference" if not report["comparison"]["different"] else f"{stage}: {first}"
    text = "\n".join([headline, ""] + report["context"] + [""] + lines) + "\n"
    (out / "comparison.txt").write_text(text)
    (out / "comparison.json").write_text(json.dumps(report, indent=1, default=str) + "\n")
    return text


def valid_output(stage: str, msg) -> str:
    """'' when a stage's output passes the checks its consumers make (the stage kit's: counts, and
    tiltmap.snapshot / tiltmap.nav_io for snapshots and grids), else why not."""
    from .stage import Refused, check_counts, nav_grid_codec, snapshot_codec
    try:
        check_counts(msg)
        if stage == "mls_map":
            snapshot_codec(msg)
        elif stage == "projection2d":
            nav_grid_codec(msg)
    except Refused as r:
        return str(r)
    return ""


def _outputs_of_log(log: Path, stage: str) -> tuple[object | None, dict, int]:
    """(final output, outputs by snapshot seq, count) of the stage in a log; outputs that do not
    pass the checks are left out, and said so."""
    io = STAGES[stage]
    msgs = []
    requests = []
    bad, first_bad = 0, ""
    for e in lcmlog.events(log, {io.output, "MLS_REQUEST"}):
        try:
            if e.channel == io.output:
                m = io.output_type.decode(e.data)
                why = valid_output(stage, m)
                if why:
                    bad, first_bad = bad + 1, first_bad or why
                    continue
                msgs.append(m)
            else:
                requests.append(mls_request_t.decode(e.data))
        except Exception:  # noqa: BLE001 - a message that does not decode is no output
            bad += 1
    if bad:
        say(f"warning: {bad} {io.output} message(s) in {log} do not decode or pass the checks, left out"
            + (f" (first: {first_bad})" if first_bad else ""))
    if stage == "mls_map":
        return final_map(msgs, requests), {}, len(msgs)
    return (msgs[-1] if msgs else None), by_snapshot(msgs), len(msgs)


def against(log: Path, other: Path, stage: str, out: Path) -> int:
    """Compares two logs' outputs of one stage; nothing is started."""
    out.mkdir(parents=True, exist_ok=True)
    a, _, na = _outputs_of_log(log, stage)
    b, _, nb = _outputs_of_log(other, stage)
    io = STAGES[stage]
    for name, msg, path in (("LOG", a, log), ("OTHER_LOG", b, other)):
        if msg is None:
            say(f"{path} has no {io.output} (the output of {stage})")
            return 2
    variables, source = recorded_variables(log)
    default = _stage_argv(stage, [], variables, out)
    argv_a = recorded_command(log, stage) or default
    argv_b = recorded_command(other, stage) or default
    context = [f"before: {log} (its last {io.output} of {na})", f"after:  {other} (its last {io.output} of {nb})"]
    comparison, lines = compare(stage, a, b, out, log, argv_a, argv_b, other)
    report = {"stage": stage, "mode": "against", "before": str(log), "after": str(other), "context": context,
              "variables": variables, "variables_from": source, "comparison": comparison}
    print(write_report(out, stage, report, lines), end="")
    return 0


def _stage_argv(stage: str, field_overrides: list[str], variables: dict, out: Path, config: Path = DEFAULT_CONFIG):
    builtins = {"repo": str(paths.REPO), "run_dir": str(out / "run"), "scenes": str(paths.SCENES)}
    return list(load_service_set(config, field_overrides, variables, builtins, [stage]).get(stage).argv)


def replay_stage(log: Path, stage: str, out: Path, overrides: list[str] = (), speed: float = 1.0,
                 fast: bool = False, other: Path | None = None, lcm_url: str | None = None,
                 robot_size_m: float | None = None, config: Path = DEFAULT_CONFIG) -> int:
    """`tiltmap replay LOG --only STAGE [--set ...] [--against OTHER] --out DIR`; returns the exit code."""
    from .config import ConfigError
    from .pipeline import bus_url, fresh_run_dir
    from .recording import Recorder
    from .supervisor import Supervisor, SupervisorError

    if stage not in STAGES:
        say(f"--only {stage}: one of {', '.join(STAGES)}")
        return 2
    io = STAGES[stage]
    log, out = Path(log), Path(out).resolve()
    try:
        if other is not None:
            return against(log, Path(other), stage, out)
        fields, params = split_overrides(stage, list(overrides))
    except StageReplayError as e:
        say(str(e))
        return 2
    channels = {e.channel for e in lcmlog.events(log)}
    main_input = io.trigger or "POINTS"
    if main_input not in channels:
        say(f"{log} has no {main_input}, what {stage} reads (channels: {', '.join(sorted(channels))})")
        return 2
    before_final, before_by_seq, n_before = _outputs_of_log(log, stage)
    if before_final is None:
        say(f"{log} holds no {io.output} of its own to compare with")
        return 2
    variables, source = recorded_variables(log)
    if robot_size_m is not None:
        variables["robot_size_mm"] = str(round(robot_size_m * 1000))
    out.mkdir(parents=True, exist_ok=True)
    run_dir = fresh_run_dir(out)
    try:
        # the ray consistency's "before": the map server as the log's run started it, if the log's
        # folder says (logs/mls_map.log), else as the service file starts it with those variables
        argv_before = recorded_command(log, stage) or _stage_argv(stage, [], variables, out, config)
        sup = Supervisor(config, overrides=fields, vars=variables, log_dir=out / "logs", lcm_url=bus_url(lcm_url),
                         only=[stage], run_dir=run_dir)
    except ConfigError as e:
        say(str(e))
        return 2
    spec = sup.set.get(stage)
    extra, notes = parameter_arguments(stage, spec.argv, params)
    spec.argv.extend(extra)
    for n in notes:
        say(f"warning: {n}")
    say(f"{stage} alone: {' '.join(spec.argv)}")
    say(f"recorded parameters from {source}")
    events = list(lcmlog.events(log, set(io.inputs)))
    events, start_note = inputs_heard_by(events, log, stage)
    if start_note:
        say(start_note)
    if stage == "mls_map":
        events, cut_note = map_inputs_of(events, log, before_final)
        if cut_note:
            say(cut_note)
    url = sup.lcm_url
    recorder = Recorder(out / "bus.lcmlog", ".*", url)
    tap = Tap(url, [io.output, "ERRORS", "HEARTBEAT"])
    fed: dict = {}
    after_final = None
    try:
        import lcm
        recorder.start()
        sup.start()
        bus = lcm.LCM(url)
        t0 = time.monotonic()
        fed = feed(events, io, stage, tap, lambda ch, data: bus.publish(ch, data), speed, fast,
                   int(before_final.points_inserted) if stage == "mls_map" else None)
        fed["feed_s"] = time.monotonic() - t0
        after_final = _final_answer(stage, io, tap, events, bus)
    except (SupervisorError, StageReplayError) as e:
        say(f"{e}\n  its log: {out / 'logs' / (stage + '.log')}")
        return 1
    finally:
        sup.stop()
        recorder.stop()
        tap.close()
    after_msgs = [m for m in tap.decoded(io.output, io.output_type) if not valid_output(stage, m)]
    beats = [hb for hb in tap.decoded("HEARTBEAT", heartbeat_t) if hb.name == stage]
    counters = dict(zip(beats[-1].counter_names, beats[-1].counter_values)) if beats else {}
    context = [f"before: the log's own {io.output} ({log}, {n_before} messages)",
               f"after:  {stage} replayed alone: {' '.join(spec.argv)}",
               f"        fed {fed.get('published', 0)} messages of {', '.join(io.inputs)} "
               + ("as fast as it took them" if fast else f"at {speed:g}x their recorded times")
               + f" in {fed.get('feed_s', 0):.1f} s; {len(after_msgs)} {io.output} out",
               f"recorded parameters: {source}"]
    if fed.get("timeouts"):
        context.append(f"warning: {fed['timeouts']} answers did not come in time")
    if after_final is not None and valid_output(stage, after_final):
        say(f"{stage}'s final {io.output} does not pass the checks its consumers make: "
            f"{valid_output(stage, after_final)}; its log: {out / 'logs' / (stage + '.log')}")
        return 1
    if after_final is None:
        say(f"{stage} gave no {io.output} for the final input" +
            (f" (a {io.output} with snapshot_seq = that snapshot's seq)" if io.trigger else "") +
            f"; its log: {out / 'logs' / (stage + '.log')}")
        return 1
    before_msg = before_final
    per_snapshot = None
    if io.trigger:
        after_by_seq = by_snapshot(after_msgs)
        common = sorted(set(before_by_seq) & set(after_by_seq))
        if int(after_final.snapshot_seq) in before_by_seq:
            before_msg = before_by_seq[int(after_final.snapshot_seq)]
        differ = [s for s in common if _differs(stage, before_by_seq[s], after_by_seq[s])]
        per_snapshot = {"compared": len(common), "differ": len(differ), "differ_seqs": differ}
        context.append(f"compared on snapshot {after_final.snapshot_seq} (the last); of the {len(common)} snapshots "
                       f"both answered, {len(differ)} differ")
    # the map's ray consistency, both sides: the POINTS fed (those the recorded map was made of)
    # through the map server's offline --replay, with the recorded command line, then the replayed one
    points_log = log
    if stage == "mls_map":
        import lcm
        points_log = out / "points_fed.lcmlog"
        writer = lcm.EventLog(str(points_log), "w", overwrite=True)
        for e in fed.get("_points", []):
            writer.write_event(e.timestamp, e.channel, e.data)
        writer.close()
    fed.pop("_points", None)
    comparison, lines = compare(stage, before_msg, after_final, out, points_log, argv_before, list(spec.argv),
                                points_log)
    report = {"stage": stage, "mode": "replay", "log": str(log), "command": list(spec.argv),
              "overrides": list(overrides), "fast": fast, "speed": speed, "fed": fed, "variables": variables,
              "variables_from": source, "stage_counters": counters, "per_snapshot": per_snapshot, "context": context,
              "comparison": comparison}
    print(write_report(out, stage, report, lines), end="")
    return 0


def _differs(stage: str, a, b) -> bool:
    if stage == "planes":
        return compare_planes(a, b)["different"]
    from .nav_io import decode_nav_grid
    try:
        return compare_grids(decode_nav_grid(a), decode_nav_grid(b), None)["different"]
    except ValueError:
        return True


def _final_answer(stage: str, io: StageIO, tap: Tap, events: list, bus):
    """The stage's output for the end of the feed: the answer to the last snapshot fed; for the
    map, the answer to a whole-map request sent once everything is in."""
    if io.trigger:
        seqs = []
        for e in events:
            if e.channel == io.trigger:
                try:
                    seqs.append(mls_snapshot_t.decode(e.data).seq)
                except Exception:  # noqa: BLE001
                    pass
        if not seqs:
            return None
        last = seqs[-1]

        def found():
            return [m for m in tap.decoded(io.output, io.output_type) if m.snapshot_seq == last]
        if not tap.wait(lambda: bool(found()), ANSWER_TIMEOUT_S):
            _no_garbage(tap, io.output, io.output_type)
        time.sleep(0.3)  # a re-projection (PROJECTION_PARAMS) may follow
        hits = found()
        return hits[-1] if hits else None
    req = _map_request(None)
    seen = len(tap.messages)

    def answers():
        return [m for m in tap.decoded("MLS_SNAPSHOT", mls_snapshot_t, seen) if m.request_id == req.request_id]
    for _ in range(3):  # UDP: ask again
        bus.publish("MLS_REQUEST", req.encode())
        if tap.wait(lambda: bool(answers()), ANSWER_TIMEOUT_S / 3):
            return answers()[-1]
    return None


__all__ = ["replay_stage", "STAGES", "compare_planes", "compare_maps", "compare_grids", "recorded_variables",
           "split_overrides", "parameter_arguments"]
