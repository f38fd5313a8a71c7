"""The supervisor's service file (tools/services.toml): parsing, `--set`/`--var` overrides,
${var} substitution and the dependency order.  No processes here; see tiltmap.supervisor.

File layout: a `[vars]` table, an optional `[supervisor]` table, and one table per service, in the
order they should start (depends_on can only add constraints to that order):

    [vars]
    scene = "${scenes}/office.json"

    [planes]
    command = "${repo}/build/cmake/bin/tiltmap-planes --config ${repo}/services/planes/planes.toml"
    depends_on = ["mls_map"]
"""
from __future__ import annotations

import os
import re
import shlex
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .config import ConfigError, parse_value

RESTART_POLICIES = ("always", "on-failure", "never")
READY_MODES = ("heartbeat", "started")
RESERVED_TABLES = ("vars", "supervisor")

# Defaults of every service field (units in the names).
SERVICE_DEFAULTS: dict[str, Any] = {
    "command": None,             # string (split like a shell would, no shell run) or argv list
    "args": [],                  # appended to command
    "env": {},                   # added to the supervisor's environment
    "depends_on": [],            # names that must be ready before this one starts
    "restart": "always",         # "always" | "on-failure" | "never"
    "max_restarts": 5,           # give up after this many failures within restart_window_s
    "restart_window_s": 60.0,
    "backoff_initial_s": 0.2,    # first restart delay, doubled per consecutive failure...
    "backoff_max_s": 5.0,        # ...up to this
    "backoff_reset_s": 10.0,     # a run this long resets the doubling
    "ready": "heartbeat",        # "heartbeat": its first heartbeat_t with name == ready_name;
                                 # "started": alive ready_delay_s after the start
    "ready_name": None,          # default: the service's name
    "ready_states": ["ready"],   # heartbeat states that count as ready ("starting" = still connecting)
    "ready_delay_s": 0.2,
    "ready_timeout_s": 15.0,
    "stop_timeout_s": 5.0,       # SIGTERM, then SIGKILL after this
    "required": True,            # false: a run goes on without it (start() does not fail)
    "enabled": True,             # false: listed but not started (e.g. --set nav.enabled=false)
    "cwd": None,                 # working directory (default: the repository)
    "external": False,           # true: runs elsewhere (another host); not started or stopped here,
                                 # only awaited: ready at its first heartbeat in a ready state
}

SUPERVISOR_DEFAULTS: dict[str, Any] = {
    "name": "supervisor",
    "heartbeat_channel": "HEARTBEAT",
    "errors_channel": "ERRORS",
}

_VAR = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)\}")


@dataclass
class ServiceSpec:
    name: str
    argv: list[str]
    env: dict[str, str]
    depends_on: list[str]
    restart: str
    max_restarts: int
    restart_window_s: float
    backoff_initial_s: float
    backoff_max_s: float
    backoff_reset_s: float
    ready: str
    ready_name: str
    ready_states: list[str]
    ready_delay_s: float
    ready_timeout_s: float
    stop_timeout_s: float
    required: bool
    enabled: bool
    cwd: str
    external: bool = False

    def backoff_s(self, consecutive_failures: int) -> float:
        """Bounded exponential backoff: initial, 2x, 4x, ... capped at backoff_max_s."""
        n = max(consecutive_failures, 1)
        return min(self.backoff_initial_s * (2.0 ** (n - 1)), self.backoff_max_s)


@dataclass
class ServiceSet:
    path: str
    vars: dict[str, str]
    supervisor: dict[str, Any]
    services: list[ServiceSpec] = field(default_factory=list)  # in start order

    def get(self, name: str) -> ServiceSpec:
        for s in self.services:
            if s.name == name:
                return s
        raise KeyError(name)


def substitute(text: str, variables: dict[str, str], where: str) -> str:
    """${name} -> variables[name]; `$${` is a literal `${`."""
    def one(m: re.Match) -> str:
        key = m.group(1)
        if key not in variables:
            known = ", ".join(sorted(variables))
            raise ConfigError(f"services: {where}: unknown variable ${{{key}}} (known: {known})")
        return variables[key]
    parts = text.split("$${")
    return "${".join(_VAR.sub(one, p) for p in parts)


def resolve_vars(raw: dict[str, Any]) -> dict[str, str]:
    """Variables may use each other (${repo}/...); cycles are an error."""
    values = {k: str(v) for k, v in raw.items()}
    resolved: dict[str, str] = {}

    def get(key: str, chain: tuple[str, ...]) -> str:
        if key in resolved:
            return resolved[key]
        if key in chain:
            raise ConfigError(f"services: [vars]: cycle {' -> '.join(chain + (key,))}")
        if key not in values:
            raise ConfigError(f"services: [vars]: unknown variable ${{{key}}}")
        out = _VAR.sub(lambda m: get(m.group(1), chain + (key,)), values[key])
        resolved[key] = out
        return out

    for k in values:
        get(k, ())
    return resolved


def _split_set(item: str) -> tuple[str, str, Any]:
    key, eq, value = item.partition("=")
    if not eq or "." not in key:
        raise ConfigError(f"services: --set wants SERVICE.FIELD=VALUE, got {item!r}")
    svc, _, fld = key.strip().partition(".")
    return svc, fld, parse_value(value.strip())


def load_service_set(path: str | Path, overrides: list[str] = (), variables: dict[str, str] | None = None,
                     builtins: dict[str, str] | None = None, only: list[str] | None = None) -> ServiceSet:
    """Reads the file, applies `--set SVC.FIELD=VALUE` (value parsed as TOML, else a bare string;
    an unknown SVC adds a service), then substitutes ${var}: built-ins (repo, run_dir), then [vars],
    then --var KEY=VALUE, later ones winning."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(f"services: {path}: {e}") from e

    for item in overrides:
        svc, fld, value = _split_set(item)
        if svc in RESERVED_TABLES:
            data.setdefault(svc, {})[fld] = value
            continue
        table = data.setdefault(svc, {})
        if not isinstance(table, dict):
            raise ConfigError(f"services: --set {item!r}: {svc!r} is not a service table")
        table[fld] = value

    raw_vars: dict[str, Any] = dict(builtins or {})
    raw_vars.update(data.get("vars", {}))
    raw_vars.update(variables or {})
    var_values = resolve_vars(raw_vars)

    supervisor = dict(SUPERVISOR_DEFAULTS)
    supervisor.update(data.get("supervisor", {}))

    specs: list[ServiceSpec] = []
    for name, table in data.items():
        if name in RESERVED_TABLES:
            continue
        if not isinstance(table, dict):
            raise ConfigError(f"services: {path}: top-level {name!r} must be a [table] of a service")
        specs.append(_spec(name, table, var_values, str(path)))

    names = [s.name for s in specs]
    for s in specs:
        for dep in s.depends_on:
            if dep not in names:
                raise ConfigError(f"services: {s.name}.depends_on: no service named {dep!r}")
    ordered = dependency_order(specs)
    if only:
        unknown = [n for n in only if n not in names]
        if unknown:
            raise ConfigError(f"services: --only: no service named {', '.join(unknown)} (have {', '.join(names)})")
        keep = set(only)
        ordered = [s for s in ordered if s.name in keep]
        for s in ordered:  # a dependency left out is assumed to be provided by someone else
            s.depends_on = [d for d in s.depends_on if d in keep]
    return ServiceSet(str(path), var_values, supervisor, ordered)


def _spec(name: str, table: dict[str, Any], var_values: dict[str, str], origin: str) -> ServiceSpec:
    unknown = sorted(set(table) - set(SERVICE_DEFAULTS))
    if unknown:
        raise ConfigError(f"services: {name}: unknown field(s) {', '.join(unknown)} "
                          f"(fields: {', '.join(SERVICE_DEFAULTS)})")
    t = dict(SERVICE_DEFAULTS)
    t.update(table)
    where = f"{name}"

    if not isinstance(t["external"], bool):
        raise ConfigError(f"services: {name}.external must be true or false, got {t['external']!r}")
    command = t["command"]
    if t["external"] and command is None:
        argv = []
    elif isinstance(command, str):
        try:
            argv = shlex.split(command)
        except ValueError as e:
            raise ConfigError(f"services: {name}.command: {e}") from e
    elif isinstance(command, list) and all(isinstance(a, (str, int, float)) for a in command):
        argv = [str(a) for a in command]
    else:
        raise ConfigError(f"services: {name}: `command` (a string or a list of strings) is required")
    if not argv and not t["external"]:
        raise ConfigError(f"services: {name}: empty command")
    args = t["args"]
    if isinstance(args, str):
        args = shlex.split(args)
    if not isinstance(args, list):
        raise ConfigError(f"services: {name}.args must be a list")
    argv = [substitute(str(a), var_values, f"{where}.command") for a in argv + list(args)]

    env = t["env"]
    if not isinstance(env, dict):
        raise ConfigError(f"services: {name}.env must be a table")
    env = {str(k): substitute(str(v), var_values, f"{where}.env.{k}") for k, v in env.items()}

    deps = t["depends_on"]
    if isinstance(deps, str):
        deps = [deps]
    if not isinstance(deps, list):
        raise ConfigError(f"services: {name}.depends_on must be a list of names")

    if t["restart"] not in RESTART_POLICIES:
        raise ConfigError(f"services: {name}.restart = {t['restart']!r}: one of {', '.join(RESTART_POLICIES)}")
    if t["ready"] not in READY_MODES:
        raise ConfigError(f"services: {name}.ready = {t['ready']!r}: one of {', '.join(READY_MODES)}")

    def num(key: str, kind=float, minimum: float = 0.0):
        v = t[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or (kind is int and not isinstance(v, int)):
            raise ConfigError(f"services: {name}.{key} must be a {'integer' if kind is int else 'number'}, got {v!r}")
        if v < minimum:
            raise ConfigError(f"services: {name}.{key} must be >= {minimum}, got {v!r}")
        return kind(v)

    for key in ("required", "enabled"):
        if not isinstance(t[key], bool):
            raise ConfigError(f"services: {name}.{key} must be true or false, got {t[key]!r}")

    cwd = t["cwd"]
    cwd = substitute(str(cwd), var_values, f"{where}.cwd") if cwd else var_values.get("repo", os.getcwd())

    return ServiceSpec(
        name=name, argv=argv, env=env, depends_on=[str(d) for d in deps], restart=t["restart"],
        max_restarts=num("max_restarts", int), restart_window_s=num("restart_window_s"),
        backoff_initial_s=num("backoff_initial_s"), backoff_max_s=num("backoff_max_s"),
        backoff_reset_s=num("backoff_reset_s"), ready=t["ready"],
        ready_name=str(t["ready_name"] or name), ready_states=_states(name, t["ready_states"]),
        ready_delay_s=num("ready_delay_s"),
        ready_timeout_s=num("ready_timeout_s"), stop_timeout_s=num("stop_timeout_s"),
        required=t["required"], enabled=t["enabled"], cwd=cwd, external=t["external"])


def _states(name: str, value: Any) -> list[str]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"services: {name}.ready_states must be a list of heartbeat states, got {value!r}")
    return value


def dependency_order(specs: list[ServiceSpec]) -> list[ServiceSpec]:
    """Topological order that keeps the file's order wherever depends_on allows it."""
    remaining = list(specs)
    done: list[ServiceSpec] = []
    done_names: set[str] = set()
    while remaining:
        for s in remaining:
            if all(d in done_names for d in s.depends_on):
                done.append(s)
                done_names.add(s.name)
                remaining.remove(s)
                break
        else:
            cycle = ", ".join(f"{s.name} -> {s.depends_on}" for s in remaining)
            raise ConfigError(f"services: dependency cycle among: {cycle}")
    return done


def parse_var_items(items: list[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        key, eq, value = item.partition("=")
        if not eq or not key.strip():
            raise ConfigError(f"services: --var wants KEY=VALUE, got {item!r}")
        out[key.strip()] = value
    return out
