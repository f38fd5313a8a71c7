"""The supervisor's service file: overrides, ${var} substitution, order, validation, backoff; and the
Python API driven in-process (as `./tiltmap run` does)."""
from __future__ import annotations

import sys
import textwrap
import time
from pathlib import Path

import pytest

from tiltmap import paths
from tiltmap.config import ConfigError
from tiltmap.supervisor import Supervisor, SupervisorError
from tiltmap.supervisor_config import load_service_set, parse_var_items

BUILTINS = {"repo": "/r", "run_dir": "/run/x"}


def write(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(textwrap.dedent(body))
    return p


def test_vars_substitution_overrides_and_argv(tmp_path):
    p = write(tmp_path, """
        [vars]
        scene = "${repo}/scenes/office.json"
        seed = 1
        [sim]
        command = "${repo}/tools/devsim --scene ${scene} --seed ${seed} --link '${run_dir}/a b'"
        env = {SEED = "${seed}"}
        [other]
        command = ["prog", "${seed}"]
        args = ["--x", "$${literal}"]
        """)
    s = load_service_set(p, ["sim.restart=never", "other.max_restarts=9"], {"seed": "42"}, BUILTINS)
    sim = s.get("sim")
    assert sim.argv == ["/r/tools/devsim", "--scene", "/r/scenes/office.json", "--seed", "42",
                        "--link", "/run/x/a b"]
    assert sim.env == {"SEED": "42"} and sim.restart == "never"
    other = s.get("other")
    assert other.argv == ["prog", "42", "--x", "${literal}"] and other.max_restarts == 9


def test_set_replaces_a_command_and_can_add_a_service(tmp_path):
    p = write(tmp_path, """
        [planes]
        command = "tiltmap-planes --config planes.toml"
        """)
    s = load_service_set(p, ["planes.command=python3 my_planes.py --fast",
                             'probe.command=["python3", "probe.py"]', "probe.depends_on=planes"], {}, BUILTINS)
    assert s.get("planes").argv == ["python3", "my_planes.py", "--fast"]
    assert [x.name for x in s.services] == ["planes", "probe"]
    assert s.get("probe").depends_on == ["planes"]


def test_dependency_order_keeps_file_order_where_free(tmp_path):
    p = write(tmp_path, """
        [d]
        command = "d"
        depends_on = ["b"]
        [a]
        command = "a"
        [b]
        command = "b"
        depends_on = ["a"]
        [c]
        command = "c"
        """)
    assert [x.name for x in load_service_set(p, [], {}, BUILTINS).services] == ["a", "b", "d", "c"]
    only = load_service_set(p, [], {}, BUILTINS, only=["d", "c"])
    assert [x.name for x in only.services] == ["d", "c"] and only.get("d").depends_on == []


@pytest.mark.parametrize("body,overrides,message", [
    ('[a]\ncommand = "x ${nope}"\n', [], "a.command: unknown variable ${nope}"),
    ('[vars]\nx = "${y}"\ny = "${x}"\n[a]\ncommand = "p"\n', [], "cycle"),
    ('[a]\ncommand = "p"\ndepends_on = ["b"]\n', [], "no service named 'b'"),
    ('[a]\ncommand = "p"\ndepends_on = ["b"]\n[b]\ncommand = "q"\ndepends_on = ["a"]\n', [], "dependency cycle"),
    ('[a]\ncommand = "p"\n', ["a.restrat=never"], "unknown field(s) restrat"),
    ('[a]\ncommand = "p"\n', ["a.restart=sometimes"], "one of always, on-failure, never"),
    ('[a]\ncommand = "p"\n', ["a.max_restarts=-1"], "max_restarts must be >= 0"),
    ('[a]\ncommand = "p"\n', ["a.max_restarts=two"], "max_restarts must be a integer"),
    ('[a]\nargs = ["x"]\n', [], "`command` (a string or a list of strings) is required"),
    ('[a]\ncommand = "p"\n', ["nodot=1"], "SERVICE.FIELD=VALUE"),
    ('[a\ncommand = "p"\n', [], "s.toml"),
])
def test_bad_files_are_clear_errors(tmp_path, body, overrides, message):
    p = tmp_path / "s.toml"
    p.write_text(body)
    with pytest.raises(ConfigError) as e:
        load_service_set(p, overrides, {}, BUILTINS)
    assert message in str(e.value)


def test_backoff_is_bounded_exponential(tmp_path):
    s = load_service_set(write(tmp_path, '[a]\ncommand = "p"\n'), [], {}, BUILTINS).get("a")
    assert [s.backoff_s(n) for n in range(1, 8)] == pytest.approx([0.2, 0.4, 0.8, 1.6, 3.2, 5.0, 5.0])


def test_var_items():
    assert parse_var_items(["a=1", "b=x=y", "c="]) == {"a": "1", "b": "x=y", "c": ""}
    with pytest.raises(ConfigError):
        parse_var_items(["novalue"])


@pytest.mark.parametrize("name", ["services.toml", "services.hardware.toml"])
def test_shipped_service_files(name, tmp_path):
    s = load_service_set(paths.REPO / "tools" / name, [], {}, {"repo": str(paths.REPO),
                                                               "run_dir": str(tmp_path),
                                                               "scenes": str(paths.SCENES)})
    names = [x.name for x in s.services]
    core = ["laser_driver", "ptu_driver", "sync", "mls_map", "planes", "projection2d", "nav"]
    if name == "services.toml":
        assert names == ["devsim"] + core
        devsim = s.get("devsim").argv
        assert devsim[0] == str(paths.REPO / "tools" / "devsim")
        assert devsim[devsim.index("--scene") + 1] == str(paths.SCENES / "office.json")
        assert devsim[devsim.index("--laser-link") + 1] == f"{tmp_path}/laser"
        assert s.get("laser_driver").argv[-1] == f"{tmp_path}/laser"
    else:
        assert names == core
        assert s.get("laser_driver").argv[-1] == "/dev/ttyACM0"
        assert s.get("ptu_driver").argv[-1] == "/dev/ttyUSB0"
    assert s.get("sync").argv[0] == str(paths.BIN / "tiltmap-sync")
    assert "robot_laser_height=1000" in s.get("sync").argv
    assert f"checkpoint_dir={tmp_path}/checkpoints" in s.get("mls_map").argv
    assert s.get("nav").required is False and s.get("nav").restart == "on-failure"
    assert all(x.required for x in s.services if x.name != "nav")


HEARTBEATER = textwrap.dedent(r'''
    import os, signal, sys, time, lcm
    from tiltmap_lcm import heartbeat_t
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    lc = lcm.LCM(os.environ["LCM_DEFAULT_URL"])
    n = 0
    while not stop:
        n += 1
        hb = heartbeat_t(); hb.utime = int(time.time() * 1e6); hb.name = sys.argv[1]; hb.pid = os.getpid()
        hb.seq = n; hb.state = "ready"; hb.counter_names = ["scans_in"]; hb.counter_values = [n]; hb.ncounters = 1
        lc.publish("HEARTBEAT", hb.encode()); time.sleep(0.2)
''')


def test_python_api_in_process(bus, tmp_path):
    script = tmp_path / "hb.py"
    script.write_text(HEARTBEATER)
    cfg = write(tmp_path, f"""
        [one]
        command = "{sys.executable} {script} one ${{run_dir}}"
        [logger]
        command = "sleep 30"
        ready = "started"
        depends_on = ["one"]
        """)
    sup = Supervisor(cfg, overrides=[], vars={}, log_dir=tmp_path / "logs", lcm_url=bus.url, echo=False)
    try:
        sup.start()
        assert sup.wait_ready(5)
        rows = {r["name"]: r for r in sup.status()}
        assert rows["one"]["state"] == "ready" and rows["logger"]["state"] == "ready"
        assert rows["one"]["argv"][-1] == str(tmp_path)          # ${run_dir} = parent of the log dir
        time.sleep(0.5)
        rows = {r["name"]: r for r in sup.status()}
        assert rows["one"]["counters"]["scans_in"] >= 2 and rows["one"]["heartbeat_age_s"] < 1.0
        pids = [rows["one"]["pid"], rows["logger"]["pid"]]
    finally:
        sup.stop()
    assert all(not Path(f"/proc/{p}").exists() or "Z" in Path(f"/proc/{p}/stat").read_text().split()[2]
               for p in pids)
    assert {r["state"] for r in sup.status()} == {"stopped"}
    assert (tmp_path / "logs" / "one.log").exists() and (tmp_path / "logs" / "supervisor.log").exists()


def test_python_api_start_failure_raises(bus, tmp_path):
    cfg = write(tmp_path, '[bad]\ncommand = "false"\nmax_restarts = 0\n')
    sup = Supervisor(cfg, log_dir=tmp_path / "logs", lcm_url=bus.url, echo=False)
    try:
        with pytest.raises(SupervisorError, match="gave up on bad: 1 failure within"):
            sup.start()
    finally:
        sup.stop()


@pytest.mark.parametrize("argv,expect", [
    (["supervise", "--help"], "--set SVC.FIELD=VALUE"),
    (["status", "--help"], "--listen-s"),
    (["record", "--help"], "--until CHANNEL"),
    (["replay", "--help"], "--speed K"),
    (["spy", "--help"], "lcm-spy"),
])
def test_tiltmap_subcommands_have_help(argv, expect):
    import subprocess
    out = subprocess.run([str(paths.REPO / "tiltmap"), *argv], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    assert expect in out.stdout


def test_tools_and_subcommands_are_the_same_code(tmp_path):
    import subprocess
    # one run directory for both: the default is out/supervise-<second>, which two runs can straddle
    args = ["check", "--only", "sync", "--run-dir", str(tmp_path), "--var", "h0_mm=812"]
    a = subprocess.run([str(paths.REPO / "tools" / "supervise"), *args], capture_output=True, text=True, timeout=30)
    b = subprocess.run([str(paths.REPO / "tiltmap"), "supervise", *args], capture_output=True, text=True, timeout=30)
    assert a.returncode == b.returncode == 0, a.stderr + b.stderr
    assert a.stdout == b.stdout and "robot_laser_height=812" in a.stdout
    assert f"sync.sweep_state_file={tmp_path}/sync-sweep.state" in a.stdout


def test_multihost_files_split_the_pipeline(tmp_path):
    builtins = {"repo": str(paths.REPO), "run_dir": str(tmp_path), "scenes": str(paths.SCENES)}
    robot = load_service_set(paths.REPO / "tools/services.multihost/robot.toml", [], {}, builtins)
    base = load_service_set(paths.REPO / "tools/services.multihost/base.toml", [], {}, builtins)
    assert [s.name for s in robot.services] == ["laser_driver", "ptu_driver", "sync"]
    assert [s.name for s in base.services] == ["sync", "mls_map", "planes", "projection2d", "nav"]
    assert base.get("sync").external and base.get("sync").argv == []
    assert not any(s.external for s in robot.services)
    assert robot.supervisor["name"] != base.supervisor["name"]
    started_here = {s.name for s in robot.services} | {s.name for s in base.services if not s.external}
    assert started_here == {"laser_driver", "ptu_driver", "sync", "mls_map", "planes", "projection2d", "nav"}


def test_status_table_merges_supervisor_and_service_heartbeats():
    from tiltmap.status_view import format_table, status_rows
    from tiltmap_lcm import heartbeat_t

    def hb(name, state, counters, pid, age_s):
        m = heartbeat_t()
        m.name, m.state, m.pid, m.utime = name, state, pid, int((1000.0 - age_s) * 1e6)
        m.counter_names, m.counter_values, m.ncounters = list(counters), list(counters.values()), len(counters)
        return m

    sup = hb("supervisor", "ready", {"a.state": 2, "a.restarts": 1, "a.pid": 42, "b.state": 3, "b.restarts": 4,
                                     "b.pid": 0, "services_ready": 1, "services_failed": 0}, 7, 0.2)
    latest = {"supervisor": sup, "a": hb("a", "degraded", {"scans_in": 5, "rejected": 2}, 42, 0.4),
              "lone": hb("lone", "ready", {"x": 1}, 99, 2.5)}
    rows = {r["name"]: r for r in status_rows(latest, now_s=1000.0)}
    assert rows["a"]["state"] == "ready:degraded" and rows["a"]["restarts"] == 1 and rows["a"]["pid"] == 42
    assert rows["a"]["age_s"] == pytest.approx(0.4) and rows["a"]["counters"] == {"scans_in": 5, "rejected": 2}
    assert rows["b"]["state"] == "backoff" and rows["b"]["pid"] is None and rows["b"]["age_s"] is None
    assert rows["lone"]["supervised_by"] is None and rows["lone"]["state"] == "ready"
    assert rows["supervisor"]["counters"] == {"services_ready": 1, "services_failed": 0}
    lines = format_table(list(rows.values())).splitlines()
    assert lines[0].split() == ["SERVICE", "STATE", "PID", "RESTARTS", "HEARTBEAT", "COUNTERS"]
    assert lines[2].split() == ["a", "ready:degraded", "42", "1", "0.4", "s", "ago", "scans_in=5", "rejected=2"]
    assert lines[4].split()[:6] == ["lone", "ready", "99", "-", "2.5", "s"]
