"""The supervisor: starts a service set (tools/services.toml) in dependency order, waits for each to
be ready (its first heartbeat), restarts crashed ones with bounded exponential backoff, gives up
loudly after too many failures, stops everything in reverse order and leaves no process behind.

    sup = Supervisor("tools/services.toml", overrides=["planes.command=python3 my_planes.py"],
                     vars={"scene": "corridor.json"}, log_dir="out/run/logs", lcm_url=bus_url)
    sup.start()          # raises SupervisorError when a required service cannot be made ready
    sup.status()         # [{"name", "state", "pid", "restarts", ...}, ...]
    sup.stop()           # reverse order, SIGTERM then SIGKILL, then every leftover descendant

How no process survives: every service is the leader of its own process group (a stop signals
the whole group); every process started carries TILTMAP_SUPERVISOR_ID=<unique id> in
its environment, so a grandchild that left the group (setsid, a daemon) is still found in /proc;
and the supervisor is a child subreaper (PR_SET_CHILD_SUBREAPER), so such orphans become its
children, are reaped when they exit, and are killed when the set stops.

Threads: one monitor thread reaps children (waitpid on known pids only, never -1, so other code
in the same process keeps its own children), reads heartbeats, runs restarts and publishes the
supervisor's own heartbeat; start()/stop()/status() may be called from any thread.

This module is the state machine only (Supervisor, SupervisorError, the service states): what
/proc says about a process and the other process helpers are tiltmap.processes; the status table
built from the bus's heartbeats (`supervise status`) is tiltmap.status_view.
"""
from __future__ import annotations

import collections
import os
import re
import select
import signal
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import lcm

from tiltmap_lcm import error_t, heartbeat_t

from . import paths
from .config import lcm_url as default_lcm_url
from .processes import (SETPRIV, all_pids, describe_status, descendants, exit_code_of, has_env_entry,
                        proc_stat, resolve_program, set_child_subreaper)
from .supervisor_config import ServiceSet, ServiceSpec, load_service_set

DEFAULT_CONFIG = paths.REPO / "tools" / "services.toml"
MARKER_ENV = "TILTMAP_SUPERVISOR_ID"

# Service states, and their codes in the supervisor's heartbeat counters ("<service>.state").
STATES = ("pending", "starting", "ready", "backoff", "failed", "exited", "stopping", "stopped", "disabled")
STATE_CODE = {s: i for i, s in enumerate(STATES)}


class SupervisorError(RuntimeError):
    pass


EARLY_LINES = 6  # lines of a service's own output quoted when it dies before it is ready


def last_output_lines(log_path: Path, n: int = EARLY_LINES) -> list[str]:
    """The last n lines a service wrote in its latest start (its log file, without the
    supervisor's own `---` lines)."""
    try:
        with open(log_path, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 16384))
            text = f.read().decode(errors="replace")
    except OSError:
        return []
    lines = text.splitlines()
    starts = [k for k, line in enumerate(lines) if line.startswith("--- supervisor: start #")]
    if starts:
        lines = lines[starts[-1] + 1:]
    return [line for line in lines if line.strip() and not line.startswith("--- supervisor:")][-n:]


def early_death_text(run: "ServiceRun", ended_at: float | None) -> str:
    """What a service that ended before it was ready last said, for the error: its last lines,
    and the usual fix when they say the program lacks the project's Python packages."""
    lines = last_output_lines(run.log_path)
    after = f" {ended_at - run.started_at:.1f} s after its start," if ended_at is not None else ""
    text = f"it ended{after} before it was ready"
    if not lines:
        return text + ", and wrote nothing"
    text += "; its last lines:\n" + "\n".join(f"    | {line}" for line in lines)
    if any(re.search(r"No module named '(lcm|tiltmap|tiltmap_lcm|numpy)\b", line) for line in lines):
        text += ("\n    (run it with the project's Python, which has lcm, numpy and tiltmap: "
                 "${python} in the service file, i.e. .venv/bin/python)")
    return text


@dataclass
class ServiceRun:
    """The live state of one service."""
    spec: ServiceSpec
    log_path: Path
    state: str = "pending"
    proc: subprocess.Popen | None = None
    pid: int | None = None
    starts: int = 0
    restarts: int = 0
    consecutive_failures: int = 0
    failures: collections.deque = field(default_factory=collections.deque)  # monotonic times
    started_at: float = 0.0
    ready_at: float | None = None
    next_start_at: float = 0.0
    last_exit: str = ""
    last_exit_code: int | None = None
    give_up_reason: str = ""
    stop_signal: int = signal.SIGTERM
    start_requested: bool = False


class Supervisor:
    def __init__(self, config_path: str | Path | None = None, overrides: list[str] = (),
                 vars: dict[str, str] | None = None, log_dir: str | Path | None = None,
                 lcm_url: str | None = None, only: list[str] | None = None,
                 run_dir: str | Path | None = None, echo: bool = True):
        self.config_path = Path(config_path or DEFAULT_CONFIG)
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        user_vars = dict(vars or {})
        if run_dir is None:
            run_dir = user_vars.get("run_dir") or (Path(log_dir).parent if log_dir else
                                                   paths.REPO / "out" / f"supervise-{stamp}")
        self.run_dir = Path(run_dir).resolve()
        self.log_dir = Path(log_dir or self.run_dir / "logs").resolve()
        builtins = {"repo": str(paths.REPO), "run_dir": str(self.run_dir), "scenes": str(paths.SCENES)}
        self.set: ServiceSet = load_service_set(self.config_path, list(overrides), user_vars, builtins, only)
        self.run_dir = Path(self.set.vars.get("run_dir", self.run_dir))
        self.lcm_url = lcm_url or default_lcm_url()
        self.name = str(self.set.supervisor["name"])
        self.hb_channel = str(self.set.supervisor["heartbeat_channel"])
        self.errors_channel = str(self.set.supervisor["errors_channel"])
        self.echo = echo
        self.marker = f"{self.name}-{os.getpid()}-{uuid.uuid4().hex[:12]}"
        self._marker_bytes = f"{MARKER_ENV}={self.marker}".encode()
        self.runs: list[ServiceRun] = [ServiceRun(s, self.log_dir / f"{s.name}.log") for s in self.set.services]
        self._by_name = {r.spec.name: r for r in self.runs}
        self.heard: dict[str, tuple[heartbeat_t, float]] = {}  # last heartbeat per name, monotonic arrival
        self._cond = threading.Condition(threading.RLock())
        self._stopping = False
        self._interrupted = False
        self._quit = False
        self._thread: threading.Thread | None = None
        self._lc: lcm.LCM | None = None
        self._adopted: set[int] = set()  # orphaned descendants re-parented to us
        self._hb_seq = 0
        self._hb_last = 0.0
        self._scan_last = 0.0
        self._log_file = None
        self.subreaper = False
        self.state = "starting"

    # --- public API ----------------------------------------------------------------------------
    def start(self) -> None:
        """Starts every enabled service in dependency order, waiting for each to be ready.
        Raises SupervisorError (services already started keep running: call stop())."""
        self._open()
        for run in self.runs:
            spec = run.spec
            if not spec.enabled:
                with self._cond:
                    run.state = "disabled"
                self._say(f"{spec.name}: disabled, not started")
                continue
            with self._cond:
                if self._stopping or self._interrupted:
                    raise SupervisorError("interrupted while starting")
                if spec.external:
                    run.state = "starting"  # awaited, started by someone else
                    run.started_at = time.monotonic()
                    self._say(f"{spec.name}: external, waiting for its heartbeat")
                    heard = self.heard.get(spec.ready_name)
                    if heard and heard[0].state in spec.ready_states and time.monotonic() - heard[1] < 2.0:
                        self._mark_ready(run, time.monotonic())
                else:
                    run.start_requested = True  # the monitor thread starts it (see _spawn)
                    self._cond.notify_all()
            ok, why = self._wait_service_ready(run, spec.ready_timeout_s, patient=spec.required)
            if ok:
                pid = f"pid {run.pid}" if not spec.external else f"external, pid {self.heard[spec.ready_name][0].pid}"
                self._say(f"{spec.name}: ready ({pid}) after {run.ready_at - run.started_at:.2f} s")
                continue
            if self._interrupted:
                raise SupervisorError(f"interrupted while starting {spec.name}")
            message = f"{spec.name} is not ready: {why}"
            if str(run.log_path) not in message:
                message += f"; its log: {run.log_path}"
            if spec.required:
                self._say(message, level="error")
                self.state = "degraded"
                raise SupervisorError(message)
            self._say(message + " (not required: going on without it)", level="warning")
        with self._cond:
            self.state = "ready" if not self._failed_required() else "degraded"
        self._publish_heartbeat(force=True)

    def interrupt(self) -> None:
        """Makes a start() in progress give up at once (safe from a signal handler); call stop()."""
        self._interrupted = True

    def wait_ready(self, timeout: float | None = None) -> bool:
        """True when every enabled required service is ready (within timeout); raises
        SupervisorError when one of them has been given up."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while True:
                failed = self._failed_required()
                if failed:
                    raise SupervisorError("; ".join(r.give_up_reason or f"{r.spec.name}: {r.state}" for r in failed))
                want = [r for r in self.runs if r.spec.enabled and r.spec.required]
                if all(r.state == "ready" for r in want):
                    return True
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return False
                self._cond.wait(0.1 if left is None else min(left, 0.1))

    def status(self) -> list[dict[str, Any]]:
        now = time.monotonic()
        rows = []
        with self._cond:
            for r in self.runs:
                hb = self.heard.get(r.spec.ready_name)
                rows.append({
                    "name": r.spec.name, "state": r.state, "pid": r.pid, "restarts": r.restarts,
                    "starts": r.starts, "required": r.spec.required, "last_exit": r.last_exit,
                    "last_exit_code": r.last_exit_code, "give_up_reason": r.give_up_reason,
                    "heartbeat_age_s": (now - hb[1]) if hb else None,
                    "heartbeat_state": hb[0].state if hb else None,
                    "counters": dict(zip(hb[0].counter_names, hb[0].counter_values)) if hb else {},
                    "log": str(r.log_path), "argv": list(r.spec.argv),
                })
        return rows

    def failed(self) -> list[str]:
        with self._cond:
            return [r.spec.name for r in self.runs if r.state == "failed"]

    def failed_required(self) -> list[str]:
        with self._cond:
            return [r.spec.name for r in self._failed_required()]

    def stop(self, sig: int = signal.SIGTERM) -> None:
        """Stops every service in reverse start order: `sig` to its process group, SIGKILL after
        its stop_timeout_s; then kills whatever descendant is left.  Idempotent."""
        with self._cond:
            if self._quit:
                return
            self._stopping = True
            self.state = "stopping"
        self._publish_heartbeat(force=True)
        for run in reversed(self.runs):
            self._stop_one(run, sig)
        self._kill_leftovers()
        with self._cond:
            self._quit = True
            self._cond.notify_all()
        if self._thread:
            self._thread.join(timeout=5)
        self.state = "stopped"
        self._publish_heartbeat(force=True)
        if self.subreaper:  # give the process back its normal self (./tiltmap run goes on after us)
            set_child_subreaper(False)
        self._say("all services stopped")
        if self._log_file:
            self._log_file.close()
            self._log_file = None

    def __enter__(self) -> "Supervisor":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    # --- starting ------------------------------------------------------------------------------
    def _open(self) -> None:
        if self._thread:
            return
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._log_file = open(self.log_dir / "supervisor.log", "a", buffering=1)
        self.subreaper = set_child_subreaper()
        if not self.subreaper:
            self._say("PR_SET_CHILD_SUBREAPER unavailable: orphans are found through the marker only",
                      level="warning")
        self._lc = lcm.LCM(self.lcm_url)
        self._lc.subscribe(self.hb_channel, self._on_heartbeat)
        self._say(f"{self.config_path}: {len(self.runs)} services "
                  f"({', '.join(r.spec.name for r in self.runs)}), bus {self.lcm_url}, logs {self.log_dir}")
        self._thread = threading.Thread(target=self._monitor, name="supervisor", daemon=True)
        self._thread.start()

    def _child_env(self, spec: ServiceSpec) -> dict[str, str]:
        env = dict(os.environ)
        env["LCM_DEFAULT_URL"] = self.lcm_url
        env["PYTHONUNBUFFERED"] = "1"
        env[MARKER_ENV] = self.marker
        env["TILTMAP_SERVICE_NAME"] = spec.name
        env.update(spec.env)
        return env

    def _spawn(self, run: ServiceRun) -> None:
        """Starts one instance (lock held; monitor thread only, see the pdeathsig note below)."""
        spec = run.spec
        now = time.monotonic()
        run.starts += 1
        if run.starts > 1:
            run.restarts += 1
        run.started_at = now
        run.ready_at = None
        stamp = datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ")
        env = self._child_env(spec)
        with open(run.log_path, "ab") as log:
            log.write(f"--- supervisor: start #{run.starts} at {stamp}: {' '.join(spec.argv)}\n".encode())
            log.flush()
            try:
                program = resolve_program(spec.argv[0], env.get("PATH", os.defpath), spec.cwd)
                # setpriv --pdeathsig: the service gets SIGKILL if the thread that started it (this
                # monitor thread, alive until stop() is done) dies, even by SIGKILL
                prefix = [SETPRIV, "--pdeathsig", "KILL", "--"] if SETPRIV else []
                # Its own process group, but the supervisor's session (not setsid): with the
                # kernel's autogroup scheduling (on by default in Debian) every session is a
                # scheduling group of its own, and a service alone in one is starved whenever
                # another session keeps the CPUs busy.  Its LCM receive thread then waits seconds
                # to run and the kernel drops the datagrams its socket cannot hold (the map
                # server under two busy loops in another session: 7-73 % of POINTS lost at 20x
                # the laser's rate; none at 40x in the supervisor's session).
                run.proc = subprocess.Popen(prefix + [program] + spec.argv[1:], stdin=subprocess.DEVNULL,
                                            stdout=log, stderr=subprocess.STDOUT, env=env,
                                            cwd=spec.cwd, process_group=0, close_fds=True)
            except OSError as e:
                # a missing or non-executable program: restarting cannot help, give up now
                what = f"cannot start {spec.argv[0]}: {e.strerror or e}"
                log.write(f"--- supervisor: {what}\n".encode())
                run.proc = None
                run.pid = None
                run.state = "failed"
                run.last_exit, run.last_exit_code = what, 127
                run.give_up_reason = f"gave up on {spec.name}: {what}; see {run.log_path}"
                self._say("GIVING UP: " + run.give_up_reason, level="error" if spec.required else "warning")
                self._publish_error(run.give_up_reason)
                self._cond.notify_all()
                return
        run.pid = run.proc.pid
        run.state = "starting"
        if run.starts > 1:
            self._say(f"{spec.name}: restarted (restart {run.restarts}, pid {run.pid})")
        self._cond.notify_all()

    def _wait_service_ready(self, run: ServiceRun, timeout: float, patient: bool = True) -> tuple[bool, str]:
        """Until ready, given up, or timeout; not `patient` (an optional service): also returns at
        its first crash, and the monitor goes on restarting it in the background."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                if run.state == "ready":
                    return True, ""
                if run.state == "backoff" and not patient:
                    return False, f"it ended ({run.last_exit}); restarting it in the background"
                if run.state == "failed":
                    return False, run.give_up_reason
                if run.state == "exited":
                    early = early_death_text(run, None) if run.ready_at is None else ""
                    return False, (f"it ended ({run.last_exit}) and its restart policy is {run.spec.restart!r}"
                                   + (f"; {early}" if early else ""))
                if self._stopping or self._interrupted:
                    return False, "the supervisor is stopping"
                left = deadline - time.monotonic()
                if left <= 0:
                    what = (f"no heartbeat named {run.spec.ready_name!r} on {self.hb_channel}"
                            if run.spec.ready == "heartbeat" else "it did not stay up")
                    heard = self.heard.get(run.spec.ready_name)
                    if run.spec.ready == "heartbeat" and heard and heard[1] >= run.started_at:
                        what = (f"no heartbeat of {run.spec.ready_name!r} in state "
                                f"{'/'.join(run.spec.ready_states)} (last: {heard[0].state!r}"
                                + (f", {heard[0].detail!r}" if heard[0].detail else "") + ")")
                    extra = f", {run.restarts} restarts, last {run.last_exit}" if run.restarts else ""
                    why = f"{what} within {timeout:g} s (state {run.state}{extra})"
                    if run.spec.ready == "heartbeat" and not (heard and heard[1] >= run.started_at):
                        why += self._no_heartbeat_help(run)
                    return False, why
                self._cond.wait(min(left, 0.1))

    def _no_heartbeat_help(self, run: ServiceRun) -> str:
        """The rest of the one-line error for a program that never sent its heartbeat: what the
        supervisor waits for and the two fixes (lock held)."""
        name = run.spec.name
        text = (f": the supervisor takes a service as ready at its first heartbeat_t named {name!r}; "
                f"a program that sends none needs {name}.ready = \"started\" (--set {name}.ready=started), "
                f"or write it with the stage kit (tiltmap.stage, docs/stages.md), which beats under the "
                f"name the supervisor gives it ($TILTMAP_SERVICE_NAME)")
        if run.pid is not None:
            others = sorted({hb.name for hb, _ in self.heard.values()
                             if hb.name != run.spec.ready_name and self._is_ours(hb.pid, run.pid)})
            if others:
                text += f"; its process beats as {', '.join(map(repr, others))} instead"
        return text

    # --- the monitor thread --------------------------------------------------------------------
    def _monitor(self) -> None:
        fd = self._lc.fileno()
        while True:
            with self._cond:
                if self._quit:
                    break
            try:
                r, _, _ = select.select([fd], [], [], 0.05)
                if r:
                    self._lc.handle()
                with self._cond:
                    self._tick()
                self._publish_heartbeat()
            except Exception as e:  # the monitor must survive anything a service does
                self._say(f"monitor: {type(e).__name__}: {e}", level="error")
                time.sleep(0.05)

    def _tick(self) -> None:
        now = time.monotonic()
        for run in self.runs:
            if run.pid is not None:
                try:
                    pid, status = os.waitpid(run.pid, os.WNOHANG)
                except ChildProcessError:
                    pid, status = run.pid, 0
                if pid == run.pid:
                    self._on_exit(run, status, now)
            if (run.state == "starting" and run.spec.ready == "started" and run.pid is not None
                    and not run.spec.external
                    and now - run.started_at >= run.spec.ready_delay_s):
                self._mark_ready(run, now)
            if run.start_requested and not self._stopping:
                run.start_requested = False
                self._spawn(run)
            if run.state == "backoff" and now >= run.next_start_at and not self._stopping:
                self._spawn(run)
        if now - self._scan_last >= 0.5:
            self._scan_last = now
            self._adopt_and_reap_orphans()
        self._cond.notify_all()

    def _on_exit(self, run: ServiceRun, status: int, now: float) -> None:
        if run.proc is not None:
            run.proc.returncode = exit_code_of(status)  # reaped here; Popen must not wait again
        pgid = run.pid
        run.pid = None
        run.proc = None
        try:
            os.killpg(pgid, signal.SIGKILL)  # whatever it left in its group dies with it
        except (ProcessLookupError, PermissionError, TypeError):
            pass
        self._after_exit(run, describe_status(status), exit_code_of(status), now)

    def _after_exit(self, run: ServiceRun, what: str, code: int, now: float) -> None:
        spec = run.spec
        run.last_exit = what
        run.last_exit_code = code
        with open(run.log_path, "ab") as log:
            log.write(f"--- supervisor: {spec.name} ended: {what}\n".encode())
        if self._stopping or run.state == "stopping":
            run.state = "stopped"
            return
        early = early_death_text(run, now) if run.ready_at is None else ""
        if spec.restart == "never" or (spec.restart == "on-failure" and code == 0):
            run.state = "exited"
            self._say(f"{spec.name}: ended ({what}); restart = {spec.restart!r}, not restarted"
                      + (f"; {early}" if early else ""), level="warning" if code != 0 else "info")
            return
        if now - run.started_at >= spec.backoff_reset_s:
            run.consecutive_failures = 0
        run.consecutive_failures += 1
        run.failures.append(now)
        while run.failures and now - run.failures[0] > spec.restart_window_s:
            run.failures.popleft()
        if len(run.failures) > spec.max_restarts:
            run.state = "failed"
            run.give_up_reason = (
                f"gave up on {spec.name}: {len(run.failures)} failure{'s' if len(run.failures) != 1 else ''} "
                f"within {spec.restart_window_s:g} s "
                f"(max_restarts = {spec.max_restarts}), last: {what}; see {run.log_path}"
                + (f"; {early}" if early else ""))
            self._say("GIVING UP: " + run.give_up_reason, level="error")
            self._publish_error(run.give_up_reason)
            return
        delay = spec.backoff_s(run.consecutive_failures)
        run.state = "backoff"
        run.next_start_at = now + delay
        self._say(f"{spec.name}: ended ({what}); restart in {delay:.2f} s "
                  f"(failure {len(run.failures)} of at most {spec.max_restarts} within {spec.restart_window_s:g} s)"
                  + (f"; {early}" if early and run.consecutive_failures == 1 else ""),
                  level="warning")

    def _mark_ready(self, run: ServiceRun, now: float) -> None:
        run.state = "ready"
        run.ready_at = now
        self._cond.notify_all()

    def _on_heartbeat(self, channel: str, data: bytes) -> None:
        try:
            hb = heartbeat_t.decode(data)
        except Exception:  # a foreign message on the channel: not ours to die of
            return
        now = time.monotonic()
        with self._cond:
            self.heard[hb.name] = (hb, now)
            for run in self.runs:
                if run.spec.ready_name != hb.name or run.state != "starting":
                    continue
                if run.spec.external:
                    if hb.state in run.spec.ready_states:
                        self._mark_ready(run, now)
                elif (run.spec.ready == "heartbeat" and run.pid is not None
                        and hb.state in run.spec.ready_states and self._is_ours(hb.pid, run.pid)):
                    self._mark_ready(run, now)

    def _is_ours(self, hb_pid: int, service_pid: int) -> bool:
        """The heartbeat comes from this instance (itself, or a process of its group/session)."""
        if hb_pid == service_pid:
            return True
        st = proc_stat(hb_pid)
        if not st:
            return False
        return st[2] == service_pid or hb_pid in descendants(service_pid)

    def _failed_required(self) -> list[ServiceRun]:
        return [r for r in self.runs if r.state == "failed" and r.spec.required]

    # --- stopping ------------------------------------------------------------------------------
    def _stop_one(self, run: ServiceRun, sig: int) -> None:
        with self._cond:
            if run.pid is None:
                if run.state in ("starting", "ready", "backoff", "pending"):
                    run.state = "stopped"
                return
            run.state = "stopping"
            pgid = run.pid
        try:
            os.killpg(pgid, sig)
        except ProcessLookupError:
            pass
        self._say(f"{run.spec.name}: {signal.Signals(sig).name} to process group {pgid}")
        if not self._wait_gone(run, run.spec.stop_timeout_s):
            self._say(f"{run.spec.name}: still running after {run.spec.stop_timeout_s:g} s: SIGKILL",
                      level="warning")
            try:
                os.killpg(pgid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self._wait_gone(run, 3.0)

    def _wait_gone(self, run: ServiceRun, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        with self._cond:
            while run.pid is not None:
                if self._thread is None or not self._thread.is_alive():
                    self._tick()  # no monitor (never started or died): reap here
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.05))
        return True

    def _ours_alive(self) -> set[int]:
        """Every live process started by this supervisor, however far it wandered."""
        me = os.getpid()
        found = set(self._adopted)
        for pid in all_pids():
            if pid != me and has_env_entry(pid, self._marker_bytes):
                found.add(pid)
        for r in self.runs:
            if r.pid is not None:
                found |= {r.pid} | descendants(r.pid)
        return {p for p in found if (proc_stat(p) or ("Z",))[0] != "Z"}

    def _kill_leftovers(self) -> None:
        for sig, grace in ((signal.SIGTERM, 1.0), (signal.SIGKILL, 2.0)):
            left = self._ours_alive()
            if not left:
                break
            self._say(f"{len(left)} leftover process(es) {sorted(left)}: {signal.Signals(sig).name}",
                      level="warning")
            for pid in left:
                try:
                    os.kill(pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + grace
            while time.monotonic() < deadline:
                with self._cond:
                    self._adopt_and_reap_orphans()
                if not self._ours_alive():
                    break
                time.sleep(0.05)
        with self._cond:
            self._adopt_and_reap_orphans()

    def _adopt_and_reap_orphans(self) -> None:
        """Descendants re-parented to us (we are a subreaper) are remembered while alive (their
        environment shows the marker) and reaped when they end."""
        me = os.getpid()
        service_pids = {r.pid for r in self.runs if r.pid is not None}
        for pid in all_pids():
            if pid in service_pids:
                continue
            st = proc_stat(pid)
            if not st or st[1] != me:
                continue
            if st[0] != "Z" and pid not in self._adopted and has_env_entry(pid, self._marker_bytes):
                self._adopted.add(pid)
        for pid in list(self._adopted):
            try:
                done, _ = os.waitpid(pid, os.WNOHANG)
            except ChildProcessError:
                done = pid
            if done == pid:
                self._adopted.discard(pid)

    # --- the supervisor's own heartbeat, errors and log ----------------------------------------
    def _publish_heartbeat(self, force: bool = False) -> None:
        now = time.time()
        if self._lc is None or (not force and now - self._hb_last < 1.0):
            return
        self._hb_last = now
        self._hb_seq += 1
        msg = heartbeat_t()
        msg.utime = int(now * 1e6)
        msg.name = self.name
        msg.pid = os.getpid()
        msg.seq = self._hb_seq
        with self._cond:
            msg.state = self.state
            msg.detail = " ".join(f"{r.spec.name}:{r.state}" for r in self.runs)
            names, values = [], []
            for r in self.runs:
                names += [f"{r.spec.name}.state", f"{r.spec.name}.restarts", f"{r.spec.name}.pid"]
                values += [STATE_CODE[r.state], r.restarts, r.pid or 0]
            names += ["services_ready", "services_failed"]
            values += [sum(r.state == "ready" for r in self.runs), sum(r.state == "failed" for r in self.runs)]
        msg.counter_names = names
        msg.counter_values = values
        msg.ncounters = len(names)
        try:
            self._lc.publish(self.hb_channel, msg.encode())
        except OSError:
            pass

    def _publish_error(self, reason: str) -> None:
        if self._lc is None:
            return
        msg = error_t()
        msg.utime = int(time.time() * 1e6)
        msg.request_id = 0
        msg.source = self.name
        msg.channel = self.hb_channel
        msg.code = 1
        msg.reason = reason
        try:
            self._lc.publish(self.errors_channel, msg.encode())
        except OSError:
            pass

    def _say(self, message: str, level: str = "info") -> None:
        line = f"supervisor {level}: {message}"
        if self.echo:
            print(line, file=sys.stderr, flush=True)
        if self._log_file:
            stamp = datetime.now(timezone.utc).strftime("%H:%M:%S.%f")[:-3]
            try:
                self._log_file.write(f"{stamp} {line}\n")
            except ValueError:
                pass


__all__ = ["Supervisor", "SupervisorError", "DEFAULT_CONFIG", "STATES"]
