"""The conventions people expect of every program: `--help` (the keys with their defaults) and
`--version` (pyproject.toml's version) exit 0, and an unknown or misspelt key in a service's file
or on its command line is an error naming the key and where it was given (services/common/README.md).
Also: no shipped configuration carries a key its service does not know."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path
import tomllib
from argparse import Namespace

import pytest

from tiltmap import paths
from tiltmap.config import BUILTIN_KEYS, Config, ConfigError, defaults_of, flatten
from tiltmap.supervisor_config import load_service_set

VERSION = tomllib.loads((paths.REPO / "pyproject.toml").read_text())["project"]["version"]
# program, its file (the keys it states must all be known to it), an extra argument for --help
CXX = {
    "tiltmap-sync": paths.REPO / "services/sync/sync.toml",
    "tiltmap-mls-map": paths.REPO / "services/mls_map/mls_map.toml",
    "tiltmap-planes": paths.REPO / "services/planes/planes.toml",
    "tiltmap-projection2d": paths.REPO / "services/projection2d/projection2d.toml",
    "tiltmap-nav": paths.REPO / "services/nav/nav.toml",
}
PY = {"laser_driver": paths.REPO / "services/laser_driver/laser_driver.toml",
      "ptu_driver": paths.REPO / "services/ptu_driver/ptu_driver.toml"}


def run(args, timeout=30, **kw):
    return subprocess.run([str(a) for a in args], capture_output=True, text=True, timeout=timeout, **kw)


def toml_keys(path) -> set[str]:
    return set(flatten(tomllib.loads(path.read_text())))


def help_keys(text: str) -> set[str]:
    keys, section = set(), False
    for line in text.splitlines():
        if line.startswith("keys"):
            section = True
        elif section and line.startswith("  ") and " = " in line:
            keys.add(line.split()[0])
        elif section and not line.strip():
            section = False
    return keys


@pytest.mark.parametrize("program", sorted(CXX))
def test_cxx_version_and_help(program, tmp_path):
    binary = paths.binary(program)
    r = run([binary, "--version"])
    assert r.returncode == 0 and r.stdout == f"{program} {VERSION}\n", r
    r = run([binary, "--config", CXX[program], "--help", "--set", f"checkpoint_dir={tmp_path}"]
            if program == "tiltmap-mls-map" else [binary, "--config", CXX[program], "--help"])
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f"usage: {program} [--config FILE]") and "--help | --version" in r.stdout
    known = help_keys(r.stdout)
    assert {"name", "lcm_url", "heartbeat_channel"} <= known
    # every key of the service's own file is one it reads, and the help shows it with its value
    assert toml_keys(CXX[program]) <= known, toml_keys(CXX[program]) - known
    assert "unknown keys" not in r.stdout
    assert r.stderr == ""                   # --help runs on an in-process bus, silently


def test_cxx_help_shows_defaults_and_values_in_force():
    r = run([paths.binary("tiltmap-sync"), "--help", "--set", "sync.algorithm=2"])
    assert re.search(r"^  sync\.algorithm += 3 +\(now 2 on the command line \(--set sync\.algorithm=2\)\)$",
                     r.stdout, re.M), r.stdout
    assert re.search(r'^  channels\.points += "POINTS"$', r.stdout, re.M), r.stdout
    r = run([paths.binary("tiltmap-mls-map"), "--help", "--set", "checkpoint_dir=/tmp"])
    assert "--replay LOG" in r.stdout and re.search(r"^  grid_origin_x += \(unset\)$", r.stdout, re.M), r.stdout


def with_typo(text: str, key: str, typo: str) -> str:
    """The file's text with `typo = 1` where `key` lives: at the top, or under its table's header."""
    if "." not in key:
        return f"{typo} = 1\n" + text
    table, leaf = typo.rsplit(".", 1)
    header = f"[{table}]\n"
    assert header in text
    return text.replace(header, header + f"{leaf} = 1\n", 1)


@pytest.mark.parametrize("program", sorted(CXX))
def test_cxx_unknown_key_in_the_file_or_on_the_command_line_is_an_error(program, tmp_path, bus):
    binary = paths.binary(program)
    bad = tmp_path / "bad.toml"
    text = CXX[program].read_text()
    # a typo of the file's first key, at the top level or in its table, as a user would make it
    key = sorted(toml_keys(CXX[program]), key=lambda k: (k.count("."), k))[0]
    typo = key[:-1] + key[-1] * 2 + "x"
    bad.write_text(with_typo(text, key, typo))
    extra = ["--set", f"checkpoint_dir={tmp_path}"] if program == "tiltmap-mls-map" else []
    r = run([binary, "--config", bad, *extra], env=bus.env, timeout=20)
    assert r.returncode != 0
    assert f"unknown key '{typo}' in {bad}" in r.stderr and f"did you mean '{key}'" in r.stderr, r.stderr
    r = run([binary, "--config", CXX[program], *extra, "--set", "no_such_key=3"], env=bus.env, timeout=20)
    assert r.returncode != 0
    assert "unknown key 'no_such_key' on the command line (--set no_such_key=3)" in r.stderr, r.stderr
    # --help says so too (and still exits 0)
    r = run([binary, "--config", bad, *extra, "--help"])
    assert r.returncode == 0 and f"  {typo} in {bad}" in r.stdout.split("unknown keys")[1]


@pytest.mark.parametrize("name", sorted(p.name for p in (paths.REPO / "tools").glob("services*.toml")))
def test_no_shipped_service_file_passes_a_key_a_service_does_not_know(name, tmp_path):
    """Each C++ service exactly as the supervisor would start it, asked for --help: every key its
    file and its --set overrides give is known; the Python drivers' --set (if any) likewise."""
    s = load_service_set(paths.REPO / "tools" / name, [], {}, {"repo": str(paths.REPO), "run_dir": str(tmp_path),
                                                              "scenes": str(paths.SCENES)})
    checked = 0
    for spec in s.services:
        if spec.external or not spec.argv:
            continue
        if spec.argv[0].startswith(str(paths.BIN)):
            r = run(spec.argv + ["--help"])
            assert r.returncode == 0, (spec.name, r.stderr)
            assert "unknown keys" not in r.stdout, (spec.name, r.stdout.split("unknown keys")[1])
            checked += 1
        elif "-m" in spec.argv and spec.argv[spec.argv.index("-m") + 1] in (f"tiltmap.{k}" for k in PY):
            service = spec.argv[spec.argv.index("-m") + 1].split(".")[1]
            sets = [spec.argv[k + 1] for k, a in enumerate(spec.argv) if a == "--set"]
            Config.load(PY[service], sets).check_known(defaults_of(PY[service]), service)
            checked += 1
    assert checked >= 1


@pytest.mark.parametrize("service", sorted(PY))
def test_python_services_version_help_and_unknown_keys(service, tmp_path, bus):
    module = ["-m", f"tiltmap.{service}"]
    r = run([sys.executable, *module, "--version"])
    assert r.returncode == 0 and r.stdout == f"{service} {VERSION}\n", r
    r = run([sys.executable, *module, "--help"])
    assert r.returncode == 0
    assert toml_keys(PY[service]) | set(BUILTIN_KEYS) == help_keys(r.stdout)
    r = run([sys.executable, *module, "--port", tmp_path / "none", "--set", "bauds=9600"], env=bus.env)
    assert r.returncode == 2 and "unknown key 'bauds' on the command line (--set bauds=9600) (did you mean 'baud'?)" \
        in r.stderr, r.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text(PY[service].read_text() + "\nbackoff_maxs = 3.0\n")
    r = run([sys.executable, *module, "--port", tmp_path / "none", "--config", bad], env=bus.env)
    assert r.returncode == 2 and f"unknown key 'backoff_maxs' in {bad} (did you mean 'backoff_max_s'?)" in r.stderr


def test_python_drivers_read_exactly_their_defaults_file():
    """The known keys of a Python service are its defaults file's: it must state every key the
    driver reads, and hold none it does not."""
    from tiltmap.laser_driver.__main__ import DEFAULTS as LASER, params_from as laser_params
    from tiltmap.ptu_driver.__main__ import DEFAULTS as PTU, params_from as ptu_params

    # the channels are read in main(), after the Service starts (services/*_driver/__main__.py)
    channels = {LASER: {"laser_channel"},
                PTU: {"ptu_command_channel", "ptu_state_channel", "ptu_motion_channel", "errors_channel"}}
    for defaults, params_from in ((LASER, laser_params), (PTU, ptu_params)):
        config = Config.load(defaults)
        params_from(config, Namespace(port=None, baud=None))
        assert set(config.read) | channels[defaults] == toml_keys(defaults), defaults
        assert set(defaults_of(defaults)) == toml_keys(defaults) | set(BUILTIN_KEYS)


def test_python_unknown_key_error_names_key_file_and_neighbour(tmp_path):
    f = tmp_path / "x.toml"
    f.write_text("cluster = 1\nclustr = 2\n")
    with pytest.raises(ConfigError, match=r"unknown key 'clustr' in .*x\.toml \(did you mean 'cluster'\?\)"):
        Config.load(f).check_known({"cluster": 1}, "laser_driver")


def test_tiltmap_version_and_help():
    r = run([paths.REPO / "tiltmap", "--version"])
    assert r.returncode == 0 and r.stdout == f"tiltmap {VERSION}\n"
    r = run([paths.REPO / "tiltmap", "--help"])
    assert r.returncode == 0 and "probe" in r.stdout and "--version" in r.stdout


@pytest.mark.parametrize("argv", [["tiltmap-nav-offline"], ["tiltmap-example-nav-grid-consumer"],
                                  [sys.executable, "tools/examples/nav_grid_consumer.py"]],
                         ids=["nav-offline", "example-cxx", "example-py"])
def test_the_tools_and_examples_answer_help_and_version(argv):
    """The programs that are not services (an offline tool, the NAV_GRID consumer examples) keep the
    same conventions: --help exits 0 with a usage line, --version prints the project's version."""
    cmd = [str(paths.binary(argv[0]))] if len(argv) == 1 else [argv[0], str(paths.REPO / argv[1])]
    name = Path(cmd[-1]).name
    r = run([*cmd, "--version"])
    assert r.returncode == 0 and r.stdout == f"{name} {VERSION}\n", r
    r = run([*cmd, "--help"])
    assert r.returncode == 0 and "usage:" in r.stdout, r
