"""The supervisor with real processes on the isolated bus: restart after SIGKILL, giving up,
no process left after SIGINT/SIGTERM, dependency order, a stage swapped with --set, status."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
import uuid
from pathlib import Path

import pytest

from tiltmap import paths
from tiltmap_lcm import error_t, heartbeat_t

SUPERVISE = str(paths.REPO / "tools" / "supervise")

# A stand-in service: heartbeats with its name (5 Hz so tests are quick), optionally crashes,
# ignores SIGTERM, or leaves a grandchild that escapes its process group.  The test's marker is
# in every argv so /proc shows whatever is left behind.
STANDIN = textwrap.dedent(r'''
    import os, signal, sys, time
    import lcm
    from tiltmap_lcm import heartbeat_t
    mode, name, marker = sys.argv[1], sys.argv[2], sys.argv[3]
    journal = os.environ.get("STANDIN_JOURNAL")
    def note(what):
        if journal:
            with open(journal, "a") as f:
                f.write(f"{time.monotonic():.6f} {what} {name} {os.getpid()}\n")
    note("start")
    if mode == "crash":
        time.sleep(0.05)
        sys.exit(3)
    stop = []
    def on_term(sig, _):
        note("stop")
        stop.append(sig)
    signal.signal(signal.SIGTERM, signal.SIG_IGN if mode == "stubborn" else on_term)
    signal.signal(signal.SIGINT, signal.SIG_IGN if mode == "stubborn" else on_term)
    if mode == "forker":
        if os.fork() == 0:          # a grandchild that leaves the group and ignores SIGTERM
            os.setsid()
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            while True:
                time.sleep(1)
    until = time.monotonic() + float(os.environ.get("STANDIN_DELAY", "0"))
    while time.monotonic() < until and not stop:
        time.sleep(0.02)
    lc = lcm.LCM(os.environ["LCM_DEFAULT_URL"])
    seq = 0
    ready_at = time.monotonic() + float(os.environ.get("STANDIN_STARTING_S", "0"))
    was_ready = False
    while not stop:
        seq += 1
        hb = heartbeat_t()
        hb.utime = int(time.time() * 1e6)
        ready = time.monotonic() >= ready_at
        if ready and not was_ready:
            note("ready")
            was_ready = True
        hb.name, hb.pid, hb.seq, hb.state = name, os.getpid(), seq, "ready" if ready else "starting"
        hb.detail = "" if ready else "connecting to the device"
        hb.counter_names, hb.counter_values = ["ticks", "rejected"], [seq, 0]
        hb.ncounters = 2
        lc.publish("HEARTBEAT", hb.encode())
        time.sleep(0.2)
    sys.exit(0)
''')


@pytest.fixture
def standin(tmp_path):
    path = tmp_path / "standin.py"
    path.write_text(STANDIN)
    return path


@pytest.fixture
def marker():
    return f"sv-marker-{uuid.uuid4().hex[:10]}"


def command(standin: Path, mode: str, name: str, marker: str) -> str:
    return f"{sys.executable} {standin} {mode} {name} {marker}"


def write_set(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "services.toml"
    path.write_text(textwrap.dedent(body))
    return path


def marked_processes(marker: str) -> list[tuple[int, str]]:
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit() or int(d) == os.getpid():
            continue
        try:
            cmd = Path(f"/proc/{d}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if marker in cmd:
            out.append((int(d), cmd))
    return out


def sup_counters(hb: heartbeat_t) -> dict[str, int]:
    return dict(zip(hb.counter_names, hb.counter_values))


def is_sup(hb: heartbeat_t) -> bool:
    return hb.name == "supervisor"


def wait_sup(listener, predicate, timeout=15.0) -> heartbeat_t:
    return listener.wait_for("HEARTBEAT", lambda m: is_sup(m) and predicate(sup_counters(m)), timeout)


def start_supervisor(bus, cfg: Path, tmp_path: Path, *extra: str, env=None):
    return bus.spawn([SUPERVISE, "--config", cfg, "--log-dir", tmp_path / "logs",
                      "--run-dir", tmp_path / "run", *extra], "supervise", env=env)


def test_sigkilled_service_is_back_within_2s_and_counted(bus, tmp_path, standin, marker):
    cfg = write_set(tmp_path, f"""
        [alpha]
        command = "{command(standin, 'hb', 'alpha', marker)}"
        [beta]
        command = "{command(standin, 'hb', 'beta', marker)}"
        depends_on = ["alpha"]
        """)
    hb = bus.listen({"HEARTBEAT": heartbeat_t})
    sup = start_supervisor(bus, cfg, tmp_path)
    c = sup_counters(wait_sup(hb, lambda c: c.get("services_ready") == 2))
    old = c["alpha.pid"]
    assert c["alpha.restarts"] == 0 and old > 0

    os.kill(old, signal.SIGKILL)
    t_kill = time.monotonic()
    back = hb.wait_for("HEARTBEAT", lambda m: m.name == "alpha" and m.pid != old, timeout=5)
    elapsed = time.monotonic() - t_kill
    assert elapsed < 2.0, f"alpha back after {elapsed:.2f} s"
    c = sup_counters(wait_sup(hb, lambda c: c["alpha.restarts"] == 1 and c.get("services_ready") == 2, 5))
    assert c["alpha.pid"] == back.pid
    assert c["beta.restarts"] == 0

    # `tools/supervise status` prints the same from the heartbeats
    out = subprocess.run([SUPERVISE, "status", "--lcm-url", bus.url], capture_output=True, text=True,
                         timeout=10, env=bus.env)
    assert out.returncode == 0, out.stderr
    rows = {line.split()[0]: line.split() for line in out.stdout.splitlines()[1:]}
    assert rows["alpha"][1] == "ready" and rows["alpha"][2] == str(back.pid) and rows["alpha"][3] == "1"
    assert rows["beta"][1] == "ready" and rows["beta"][3] == "0"
    assert "ticks=" in " ".join(rows["alpha"])              # the service's own counters
    assert rows["supervisor"][1] == "ready"
    assert "killed by SIGKILL" in (tmp_path / "logs" / "alpha.log").read_text()

    sup.send_signal(signal.SIGTERM)
    assert sup.wait(15) == 0
    assert marked_processes(marker) == []


def test_each_service_leads_its_group_in_the_supervisors_session(bus, tmp_path, standin, marker):
    """A stop signals a service's whole group, so each service leads one.  But not a session of
    its own: with autogroup scheduling (Debian's default) every session is a scheduling group,
    and a service alone in one starved under load from other sessions (the map server's LCM
    receive thread waited seconds to run; the kernel dropped the POINTS its socket could not
    hold)."""
    cfg = write_set(tmp_path, f"""
        [alpha]
        command = "{command(standin, 'hb', 'alpha', marker)}"
        """)
    hb = bus.listen({"HEARTBEAT": heartbeat_t})
    sup = start_supervisor(bus, cfg, tmp_path)
    pid = sup_counters(wait_sup(hb, lambda c: c.get("services_ready") == 1))["alpha.pid"]
    assert os.getpgid(pid) == pid
    assert os.getsid(pid) == os.getsid(sup.pid)
    sup.send_signal(signal.SIGTERM)
    assert sup.wait(15) == 0
    assert marked_processes(marker) == []


def test_always_crashing_service_is_given_up_loudly(bus, tmp_path, standin, marker):
    cfg = write_set(tmp_path, f"""
        [stable]
        command = "{command(standin, 'hb', 'stable', marker)}"
        [crasher]
        command = "{command(standin, 'crash', 'crasher', marker)}"
        max_restarts = 3
        backoff_initial_s = 0.05
        backoff_max_s = 0.2
        """)
    errors = bus.listen({"ERRORS": error_t})
    t0 = time.monotonic()
    sup = start_supervisor(bus, cfg, tmp_path)
    code = sup.wait(30)
    took = time.monotonic() - t0
    out = bus.log_of(sup)
    assert code == 1, out
    assert "gave up on crasher: 4 failures within 60 s (max_restarts = 3), last: exit code 3" in out
    assert took < 15
    log = (tmp_path / "logs" / "crasher.log").read_text()
    assert log.count("--- supervisor: start #") == 4       # the first start + max_restarts restarts
    err = errors.wait_for("ERRORS", lambda e: "crasher" in e.reason, timeout=1)
    assert err.source == "supervisor"
    assert marked_processes(marker) == []                  # `stable` was stopped on the way out


def test_crashing_optional_service_does_not_stop_the_set(bus, tmp_path, standin, marker):
    cfg = write_set(tmp_path, f"""
        [stable]
        command = "{command(standin, 'hb', 'stable', marker)}"
        [extra]
        command = "{command(standin, 'crash', 'extra', marker)}"
        restart = "on-failure"
        required = false
        max_restarts = 1
        backoff_initial_s = 0.05
        """)
    hb = bus.listen({"HEARTBEAT": heartbeat_t})
    sup = start_supervisor(bus, cfg, tmp_path)
    wait_sup(hb, lambda c: c.get("extra.state") == 4 and c.get("stable.state") == 2)  # failed, ready
    assert sup.poll() is None
    sup.send_signal(signal.SIGINT)
    assert sup.wait(15) == 0
    assert "gave up on extra" in bus.log_of(sup)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_to_supervisor_leaves_no_process(bus, tmp_path, standin, marker, sig):
    cfg = write_set(tmp_path, f"""
        [plain]
        command = "{command(standin, 'hb', 'plain', marker)}"
        [stubborn]
        command = "{command(standin, 'stubborn', 'stubborn', marker)}"
        stop_timeout_s = 0.5
        [forker]
        command = "{command(standin, 'forker', 'forker', marker)}"
        """)
    hb = bus.listen({"HEARTBEAT": heartbeat_t})
    sup = start_supervisor(bus, cfg, tmp_path)
    wait_sup(hb, lambda c: c.get("services_ready") == 3)
    before = marked_processes(marker)
    assert len(before) == 4, before                         # 3 services + the forker's grandchild
    t0 = time.monotonic()
    sup.send_signal(sig)
    assert sup.wait(15) == 0, bus.log_of(sup)
    assert time.monotonic() - t0 < 6
    assert marked_processes(marker) == []
    out = bus.log_of(sup)
    assert "stubborn: still running after 0.5 s: SIGKILL" in out
    assert "leftover process" in out                        # the grandchild that left the group


def test_dependency_order_and_reverse_stop(bus, tmp_path, standin, marker):
    journal = tmp_path / "journal.txt"
    cfg = write_set(tmp_path, f"""
        [third]
        command = "{command(standin, 'hb', 'third', marker)}"
        depends_on = ["second"]
        [second]
        command = "{command(standin, 'hb', 'second', marker)}"
        depends_on = ["first"]
        [first]
        command = "{command(standin, 'hb', 'first', marker)}"
        """)
    hb = bus.listen({"HEARTBEAT": heartbeat_t})
    sup = start_supervisor(bus, cfg, tmp_path, env={"STANDIN_JOURNAL": str(journal), "STANDIN_DELAY": "0.3"})
    wait_sup(hb, lambda c: c.get("services_ready") == 3)
    sup.send_signal(signal.SIGTERM)
    assert sup.wait(15) == 0
    events = [line.split() for line in journal.read_text().splitlines()]
    starts = [(float(t), n) for t, what, n, _ in events if what == "start"]
    stops = [n for _, what, n, _ in events if what == "stop"]
    assert [n for _, n in starts] == ["first", "second", "third"]
    # each waited for the one before to be ready: its first heartbeat comes 0.3 s after its start
    assert starts[1][0] - starts[0][0] >= 0.3 and starts[2][0] - starts[1][0] >= 0.3
    assert stops == ["third", "second", "first"]


def test_stage_swapped_with_set_runs_instead_of_default(bus, tmp_path, standin, marker):
    """The real tools/services.toml: planes replaced by a stand-in from the command line."""
    swapped = command(standin, "hb", "planes", marker)
    check = subprocess.run([SUPERVISE, "check", "--only", "planes", "--set", f"planes.command={swapped}"],
                           capture_output=True, text=True, timeout=10)
    assert check.returncode == 0, check.stderr
    assert check.stdout.strip() == f"planes: {swapped}"
    default = subprocess.run([SUPERVISE, "check", "--only", "planes"], capture_output=True, text=True, timeout=10)
    assert "build/cmake/bin/tiltmap-planes --config" in default.stdout

    hb = bus.listen({"HEARTBEAT": heartbeat_t})
    sup = bus.spawn([SUPERVISE, "--only", "planes", "--set", f"planes.command={swapped}",
                     "--log-dir", tmp_path / "logs", "--run-dir", tmp_path / "run"], "supervise")
    c = sup_counters(wait_sup(hb, lambda c: c.get("planes.state") == 2))
    planes = hb.wait_for("HEARTBEAT", lambda m: m.name == "planes", timeout=2)
    assert planes.pid == c["planes.pid"]
    cmdline = Path(f"/proc/{planes.pid}/cmdline").read_bytes().split(b"\0")
    assert str(standin).encode() in cmdline and marker.encode() in cmdline
    sup.send_signal(signal.SIGINT)
    assert sup.wait(15) == 0
    assert marked_processes(marker) == []


def test_service_not_ready_in_time_fails_the_start(bus, tmp_path, standin, marker):
    cfg = write_set(tmp_path, f"""
        [silent]
        command = "{command(standin, 'hb', 'someone_else', marker)}"
        ready_timeout_s = 1.0
        """)
    sup = start_supervisor(bus, cfg, tmp_path)
    assert sup.wait(15) == 1
    assert "silent is not ready: no heartbeat named 'silent' on HEARTBEAT within 1 s" in bus.log_of(sup)
    assert marked_processes(marker) == []


def test_missing_program_is_a_clear_error(bus, tmp_path):
    cfg = write_set(tmp_path, """
        [ghost]
        command = "/nonexistent/tiltmap-ghost --flag"
        max_restarts = 1
        backoff_initial_s = 0.05
        """)
    sup = start_supervisor(bus, cfg, tmp_path)
    assert sup.wait(15) == 1
    out = bus.log_of(sup)
    assert "gave up on ghost: cannot start /nonexistent/tiltmap-ghost: No such file or directory" in out
    assert "ghost is not ready" in out


def test_heartbeat_in_state_starting_is_not_ready(bus, tmp_path, standin, marker):
    """A driver heartbeats "starting" while it connects: what depends on it waits for "ready"."""
    journal = tmp_path / "journal.txt"
    cfg = write_set(tmp_path, f"""
        [driver]
        command = "{command(standin, 'hb', 'driver', marker)}"
        [consumer]
        command = "{command(standin, 'hb', 'consumer', marker)}"
        depends_on = ["driver"]
        """)
    hb = bus.listen({"HEARTBEAT": heartbeat_t})
    sup = start_supervisor(bus, cfg, tmp_path, env={"STANDIN_JOURNAL": str(journal), "STANDIN_STARTING_S": "1.0"})
    wait_sup(hb, lambda c: c.get("services_ready") == 2)
    sup.send_signal(signal.SIGTERM)
    assert sup.wait(15) == 0
    events = {(what, n): float(t) for t, what, n, _ in (l.split() for l in journal.read_text().splitlines())}
    assert events[("start", "consumer")] >= events[("ready", "driver")]
    assert events[("ready", "driver")] - events[("start", "driver")] >= 1.0

    # and one that never gets past "starting" is reported with its own words
    cfg = write_set(tmp_path, f"""
        [driver]
        command = "{command(standin, 'hb', 'driver', marker)}"
        ready_timeout_s = 1.0
        """)
    sup = start_supervisor(bus, cfg, tmp_path, env={"STANDIN_STARTING_S": "100"})
    assert sup.wait(15) == 1
    assert ("no heartbeat of 'driver' in state ready (last: 'starting', 'connecting to the device')"
            in bus.log_of(sup))
    assert marked_processes(marker) == []


def test_ctrl_c_during_start_stops_at_once(bus, tmp_path, standin, marker):
    cfg = write_set(tmp_path, f"""
        [first]
        command = "{command(standin, 'hb', 'first', marker)}"
        [slow]
        command = "{command(standin, 'hb', 'slow', marker)}"
        env = {{STANDIN_DELAY = "30"}}
        ready_timeout_s = 60
        [never_started]
        command = "{command(standin, 'hb', 'never_started', marker)}"
        """)
    hb = bus.listen({"HEARTBEAT": heartbeat_t})
    sup = start_supervisor(bus, cfg, tmp_path)
    wait_sup(hb, lambda c: c.get("first.state") == 2 and c.get("slow.state") == 1)  # slow is starting
    t0 = time.monotonic()
    sup.send_signal(signal.SIGINT)
    assert sup.wait(10) == 130
    assert time.monotonic() - t0 < 3.0
    assert "interrupted while starting slow" in bus.log_of(sup)
    assert marked_processes(marker) == []
    assert not (tmp_path / "logs" / "never_started.log").exists()


def test_two_hosts_external_service_is_awaited_not_started(bus, tmp_path, standin, marker):
    """Two supervisors on one bus, as on two hosts: the base waits for the robot's service."""
    journal = tmp_path / "journal.txt"
    base_cfg = tmp_path / "base.toml"
    base_cfg.write_text(textwrap.dedent(f"""
        [supervisor]
        name = "supervisor_base"
        [producer]
        external = true
        [consumer]
        command = "{command(standin, 'hb', 'consumer', marker)}"
        depends_on = ["producer"]
        """))
    robot_cfg = tmp_path / "robot.toml"
    robot_cfg.write_text(textwrap.dedent(f"""
        [supervisor]
        name = "supervisor_robot"
        [producer]
        command = "{command(standin, 'hb', 'producer', marker)}"
        """))
    hb = bus.listen({"HEARTBEAT": heartbeat_t})
    env = {"STANDIN_JOURNAL": str(journal)}
    base = bus.spawn([SUPERVISE, "--config", base_cfg, "--log-dir", tmp_path / "base"], "base", env=env)
    hb.wait_for("HEARTBEAT", lambda m: m.name == "supervisor_base" and "producer:starting" in m.detail, 10)
    time.sleep(0.5)
    assert not journal.exists() or "consumer" not in journal.read_text()   # still waiting
    robot = bus.spawn([SUPERVISE, "--config", robot_cfg, "--log-dir", tmp_path / "robot"], "robot", env=env)
    hb.wait_for("HEARTBEAT", lambda m: m.name == "supervisor_base" and "consumer:ready" in m.detail, 15)
    starts = [l.split()[2] for l in journal.read_text().splitlines() if l.split()[1] == "start"]
    assert starts == ["producer", "consumer"]

    out = subprocess.run([SUPERVISE, "status", "--lcm-url", bus.url], capture_output=True, text=True, timeout=10)
    names = [l.split()[0] for l in out.stdout.splitlines()[1:]]
    assert {"supervisor_base", "supervisor_robot", "producer", "consumer"} <= set(names)

    base.send_signal(signal.SIGTERM)                    # stopping the base leaves the robot's alone
    assert base.wait(15) == 0
    producer = [p for p, cmd in marked_processes(marker) if " producer " in cmd]
    assert len(producer) == 1
    robot.send_signal(signal.SIGTERM)
    assert robot.wait(15) == 0
    assert marked_processes(marker) == []


def test_services_die_with_a_sigkilled_supervisor(bus, tmp_path, standin, marker):
    """Even SIGKILL of the supervisor (no chance to clean up) takes its services with it
    (parent-death signal); restarted instances were started by the same thread."""
    cfg = write_set(tmp_path, f"""
        [plain]
        command = "{command(standin, 'hb', 'plain', marker)}"
        [stubborn]
        command = "{command(standin, 'stubborn', 'stubborn', marker)}"
        """)
    hb = bus.listen({"HEARTBEAT": heartbeat_t})
    sup = start_supervisor(bus, cfg, tmp_path)
    c = sup_counters(wait_sup(hb, lambda c: c.get("services_ready") == 2))
    os.kill(c["plain.pid"], signal.SIGKILL)
    wait_sup(hb, lambda c: c["plain.restarts"] == 1 and c.get("services_ready") == 2, 5)
    assert len(marked_processes(marker)) == 2
    sup.kill()
    sup.wait(5)
    deadline = time.monotonic() + 3
    while marked_processes(marker) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert marked_processes(marker) == []


def test_status_on_a_silent_bus_says_so(bus):
    out = subprocess.run([SUPERVISE, "status", "--lcm-url", bus.url, "--listen-s", "0.5"], capture_output=True,
                         text=True, timeout=10)
    assert out.returncode == 1
    assert f"no heartbeat on HEARTBEAT within 0.5 s ({bus.url})" in out.stderr
