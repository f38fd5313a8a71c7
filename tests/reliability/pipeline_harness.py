"""The whole service set under the supervisor, for the crash / soak / multi-host tests: start it,
sweep, ask for the map, compare maps, kill services and time their return.  Only public APIs of
the stages (tiltmap.supervisor.Supervisor, the LCM channels) are used."""
from __future__ import annotations

import itertools
import math
import shutil
import time
from pathlib import Path

import lcm

from tiltmap import paths, pipeline
from tiltmap.testbus import Listener
from tiltmap_lcm import (heartbeat_t, mls_request_t, mls_snapshot_t, nav_grid_t, plane_list_t,
                         point_cloud_t, sweep_status_t)

REPO = paths.REPO
SERVICES_TOML = REPO / "tools" / "services.toml"
OFFICE = REPO / "scenes" / "office.json"
BINARIES = ["tiltmap-sync", "tiltmap-mls-map", "tiltmap-planes", "tiltmap-projection2d"]
_ids = itertools.count(int(time.time()) % 100000 * 1000 + 500)


def missing_stages() -> list[str]:
    out = [b for b in BINARIES if not (REPO / "build" / "cmake" / "bin" / b).exists()]
    for mod in ("tiltmap.supervisor", "tiltmap.laser_driver.__main__", "tiltmap.ptu_driver.__main__",
                "tiltmap.devsim.main"):
        try:
            __import__(mod)
        except Exception as e:  # noqa: BLE001 - any import problem means the stage is not there
            out.append(f"{mod} ({e.__class__.__name__})")
    if not SERVICES_TOML.exists():
        out.append(str(SERVICES_TOML))
    return out


def scene_vars(scene: Path) -> dict[str, str]:
    from tiltmap.scene import Scene
    s = Scene.load(scene)
    return {"scene": str(Path(scene).resolve()), "h0_mm": str(round(s.h0 * 1000)),
            "robot_x_mm": str(round(s.robot[0] * 1000)), "robot_y_mm": str(round(s.robot[1] * 1000)),
            "robot_angle_deg": str(math.degrees(s.robot[2]))}


class Client:
    """Sweeps and map requests on a bus, from anywhere (the multi-host observer uses it alone)."""

    def __init__(self, url: str):
        self.url = url
        self.listener = Listener(url, {"SWEEP_STATUS": sweep_status_t, "MLS_SNAPSHOT": mls_snapshot_t,
                                       "PLANES": plane_list_t, "NAV_GRID": nav_grid_t,
                                       "HEARTBEAT": heartbeat_t})
        self.lc = lcm.LCM(url)

    def close(self):
        self.listener.close()

    def publish(self, channel, msg):
        self.lc.publish(channel, msg.encode())

    def wait_heartbeats(self, names, timeout: float = 60.0) -> set:
        """Waits until every name has sent a heartbeat in state ready; returns the missing ones."""
        t_end = time.monotonic() + timeout
        while True:
            with self.listener.cond:
                ready = {m.name for m in self.listener.messages["HEARTBEAT"] if m.state == "ready"}
            missing = set(names) - ready
            if not missing or time.monotonic() > t_end:
                return missing
            time.sleep(0.2)


    # ---------------------------------------------------------------- sweeps
    def request_sweep(self, tilt_init_deg=-30.0, tilt_end_deg=0.0, tilt_inc_deg=0.5, pan_deg=0.0) -> int:
        req = pipeline.sweep_request("reliability", pan_deg, tilt_init_deg, tilt_end_deg, tilt_inc_deg)
        self.publish("SWEEP_REQUEST", req)
        return req.request_id

    def statuses(self, request_id: int) -> list[sweep_status_t]:
        with self.listener.cond:
            return [s for s in self.listener.messages["SWEEP_STATUS"] if s.request_id == request_id]

    def wait_sweep(self, request_id: int, timeout: float = 60.0, resend=None) -> sweep_status_t | None:
        """The final (DONE/FAILED) status of the request, None on timeout.  `resend` re-publishes
        the request when no status at all arrived within 3 s (UDP may lose it)."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            mine = self.statuses(request_id)
            if mine and mine[-1].state in (sweep_status_t.DONE, sweep_status_t.FAILED):
                return mine[-1]
            if not mine and resend and time.monotonic() - t0 > 3.0:
                resend()
                t0 += 3.0
            time.sleep(0.1)
        return None

    def sweep(self, timeout: float = 60.0, **kw) -> sweep_status_t | None:
        rid = self.request_sweep(**kw)
        return self.wait_sweep(rid, timeout)

    # ---------------------------------------------------------------- map
    def snapshot(self, timeout: float = 10.0) -> mls_snapshot_t | None:
        req = mls_request_t()
        req.utime = int(time.time() * 1e6)
        req.request_id = next(_ids)
        req.sender = "reliability"
        req.kind = mls_request_t.SNAPSHOT
        for _ in range(3):
            self.publish("MLS_REQUEST", req)
            try:
                return self.listener.wait_for("MLS_SNAPSHOT", lambda m: m.request_id == req.request_id,
                                              timeout / 3)
            except TimeoutError:
                continue
        return None

    # ---------------------------------------------------------------- crashes
    def heartbeat_from(self, name: str, pid_not: int | None, after: float, timeout: float) -> float | None:
        """Monotonic time of the first heartbeat of `name` with a pid other than `pid_not` seen
        after `after` (polling), None on timeout."""
        t_end = time.monotonic() + timeout
        seen_idx = 0
        while time.monotonic() < t_end:
            with self.listener.cond:
                msgs = self.listener.messages["HEARTBEAT"]
                new = msgs[seen_idx:]
                seen_idx = len(msgs)
            for m in new:
                if m.name == name and m.pid != pid_not and m.state in ("ready", "degraded") and \
                        time.monotonic() > after:
                    return time.monotonic()
            time.sleep(0.01)
        return None


class ServiceSet(Client):
    """One supervised service set on `url` with its own run directory."""

    def __init__(self, url: str, workdir: Path, scene: Path = OFFICE, overrides: list[str] = (),
                 noise_scale: float = 0.0, seed: int = 1, config: Path = SERVICES_TOML,
                 only: list[str] | None = None, extra_vars: dict | None = None):
        from tiltmap.supervisor import Supervisor
        self.url = url
        self.workdir = Path(workdir)
        self.run_dir = self.workdir / "run"
        self.run_dir.mkdir(parents=True, exist_ok=True)
        variables = {"run_dir": str(self.run_dir), "noise_scale": str(noise_scale), "seed": str(seed)}
        variables.update(scene_vars(scene))
        variables.update(extra_vars or {})
        kwargs = dict(overrides=list(overrides), vars=variables, log_dir=self.workdir / "logs",
                      lcm_url=url, run_dir=self.run_dir)
        if only is not None:
            kwargs["only"] = only
        self.sup = Supervisor(config, **kwargs)
        Client.__init__(self, url)

    def start(self):
        self.sup_started = time.monotonic()
        self.sup.start()
        return self

    def stop(self):
        try:
            self.sup.stop()
        finally:
            self.listener.close()

    def pid_of(self, name: str) -> int | None:
        for row in self.sup.status():
            if row["name"] == name:
                return row["pid"]
        return None

    def row(self, name: str) -> dict:
        return next(r for r in self.sup.status() if r["name"] == name)

def cells(snapshot: mls_snapshot_t) -> set[tuple[int, int]]:
    from tiltmap.snapshot import decode_snapshot
    body = decode_snapshot(snapshot)
    return set(zip(body.cell_i, body.cell_j))


def dilate(cs: set[tuple[int, int]], r: int = 1) -> set[tuple[int, int]]:
    return {(i + di, j + dj) for i, j in cs for di in range(-r, r + 1) for dj in range(-r, r + 1)}


def compare(test: set, ref: set, r: int = 2) -> tuple[float, float]:
    """(coverage: ref cells found in test within r cells, precision: test cells within r cells
    of a ref cell).  r = 2 (10 cm): two runs of the same sweep differ by the timing of the scans
    against the tilt (host load moves a far beam by a cell or two)."""
    if not ref or not test:
        return 0.0, 0.0
    dt, dr = dilate(test, r), dilate(ref, r)
    return sum(c in dt for c in ref) / len(ref), sum(c in dr for c in test) / len(test)


def rss_kb(pid: int | None) -> int:
    if not pid:
        return 0
    try:
        for line in open(f"/proc/{pid}/status"):
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def points_listener(url: str) -> Listener:
    return Listener(url, {"POINTS": point_cloud_t})


def clean(path: Path) -> None:
    shutil.rmtree(path, ignore_errors=True)
