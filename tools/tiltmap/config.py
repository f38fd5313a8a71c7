"""Service parameters: one TOML file plus command-line overrides (docs/design.md §2, §7).

Same rules as the C++ side (services/common/tiltmap/config.h): dotted keys, `--set key=value`
with the value parsed as TOML (a bare word is a string), and an unknown key is an error that
names the key and where it was given.

Known keys of a Python service: the keys of its defaults file (the TOML beside its code, which
states every key it reads with its default, docs/design.md §2) plus the ones every service has
(BUILTIN_KEYS).  `config_from_args(args, defaults)` refuses any other key, from `--config FILE` or
from `--set`, before the service starts; tests/unit/test_cli_conventions.py checks that the keys the
drivers read are exactly their defaults file's.
"""
from __future__ import annotations

import argparse
import difflib
import json
import os
import sys
import tomllib
from pathlib import Path
from typing import Any

# Read by tiltmap.service.Service for every service (key -> its default, as --help shows it).
BUILTIN_KEYS = {"name": "(the service's own name)", "heartbeat_channel": '"HEARTBEAT"',
                "lcm_url": "$LCM_DEFAULT_URL, else this host only (ttl=0)"}


class ConfigError(ValueError):
    pass


def project_version() -> str:
    """The project's version, one source: pyproject.toml's (CMake passes the same to the C++
    services); the installed metadata when the file is not there."""
    from .paths import REPO
    try:
        return tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["version"]
    except (OSError, KeyError, tomllib.TOMLDecodeError):
        from importlib.metadata import PackageNotFoundError, version
        try:
            return version("tiltmap")
        except PackageNotFoundError:
            return "unknown"


def parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def flatten(table: dict, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in table.items():
        name = f"{prefix}.{key}" if prefix else key
        if isinstance(value, dict):
            out.update(flatten(value, name))
        else:
            out[name] = value
    return out


def where(origin: str) -> str:
    """'in FILE' or 'on the command line (--set k=v)'."""
    return f"on the command line ({origin})" if origin.startswith("--") else f"in {origin}"


class Config:
    def __init__(self, values: dict[str, Any] | None = None):
        self.values: dict[str, Any] = dict(values or {})
        self.origins: dict[str, str] = {}          # key -> the file or the --set that gave it
        self.read: dict[str, Any] = {}             # key -> the default it was read with

    @classmethod
    def load(cls, path: str | Path | None, overrides: list[str] = ()) -> "Config":
        values: dict[str, Any] = {}
        if path:
            try:
                values = flatten(tomllib.loads(Path(path).read_text()))
            except (OSError, tomllib.TOMLDecodeError) as e:
                raise ConfigError(f"config: {path}: {e}") from e
        config = cls(values)
        config.origins = {k: str(path) for k in values}
        for item in overrides:
            key, eq, value = item.partition("=")
            if not eq:
                raise ConfigError(f"config: --set wants key=value, got {item!r}")
            config.values[key.strip()] = parse_value(value.strip())
            config.origins[key.strip()] = f"--set {item}"
        return config

    def get(self, key: str, default: Any = None, kind: type | None = None) -> Any:
        self.read.setdefault(key, default)
        if key not in self.values:
            return default
        value = self.values[key]
        want = kind or (type(default) if default is not None else None)
        if want is float and isinstance(value, int) and not isinstance(value, bool):
            return float(value)
        if want is not None and not isinstance(value, want):
            raise ConfigError(f"config: {key!r} must be {want.__name__}, got {value!r} "
                              f"{where(self.origins.get(key, '?'))}")
        return value

    def check_known(self, known, program: str = "the service") -> None:
        """ConfigError naming every key not in `known`, where it was given and the nearest known key."""
        problems = []
        for key in sorted(set(self.values) - set(known)):
            text = f"unknown key {key!r} {where(self.origins.get(key, '?'))}"
            near = difflib.get_close_matches(key, list(known), n=1, cutoff=0.75)
            if near:
                text += f" (did you mean {near[0]!r}?)"
            problems.append(text)
        if problems:
            raise ConfigError("config: " + "; ".join(problems) + f"; `{program} --help` lists the keys it knows")


def defaults_of(path: str | Path | None) -> dict[str, Any]:
    """A service's known keys and their defaults: its defaults file, plus BUILTIN_KEYS."""
    out: dict[str, Any] = dict(BUILTIN_KEYS)
    if path and Path(path).is_file():
        out.update(flatten(tomllib.loads(Path(path).read_text())))
    return out


def toml_text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(map(toml_text, value)) + "]"
    return repr(value)


def keys_help(path: str | Path) -> str:
    """The --help epilog of a service: every key with its default."""
    keys = defaults_of(path)
    width = min(max(map(len, keys)), 32)
    lines = [f"keys (--config FILE or --set KEY=VALUE; the defaults are {Path(path).name}'s; an unknown "
             "key is an error):"]
    for k in sorted(keys):
        shown = keys[k] if k in BUILTIN_KEYS else toml_text(keys[k])
        lines.append(f"  {k:<{width}} = {shown}")
    return "\n".join(lines)


def program_name() -> str:
    """This program's name for messages: `python -m tiltmap.laser_driver` is laser_driver."""
    argv0 = Path(sys.argv[0])
    return argv0.parent.name if argv0.name == "__main__.py" else argv0.name


def add_config_arguments(parser: argparse.ArgumentParser, defaults: str | Path | None = None) -> None:
    """--config, --set, --lcm-url and --version; with the service's defaults file (by default the
    `DEFAULTS` of the program's __main__ module, as the drivers define it) --help lists its keys."""
    parser.add_argument("--config", help="TOML file with the service's parameters")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override one parameter (repeatable)")
    parser.add_argument("--lcm-url", default=None, help="LCM URL (default: $LCM_DEFAULT_URL, ttl=0)")
    parser.add_argument("--version", action="version", version=f"%(prog)s {project_version()}")
    if defaults is None:
        defaults = getattr(sys.modules.get("__main__"), "DEFAULTS", None)
    if defaults is not None and Path(defaults).is_file():
        parser.formatter_class = argparse.RawDescriptionHelpFormatter
        parser.epilog = ((parser.epilog + "\n\n") if parser.epilog else "") + keys_help(defaults)


def config_from_args(args: argparse.Namespace, defaults: str | Path | None = None,
                     program: str | None = None) -> Config:
    """--config FILE (or the service's defaults file), then every --set, then --lcm-url.  With a
    defaults file, a key that file does not state (nor BUILTIN_KEYS) is a ConfigError."""
    config = Config.load(args.config or defaults, args.set)
    if defaults is not None:
        config.check_known(defaults_of(defaults), program or program_name())
    if getattr(args, "lcm_url", None):
        config.values["lcm_url"] = args.lcm_url
        config.origins["lcm_url"] = f"--lcm-url {args.lcm_url}"
    return config


def lcm_url(config: Config | None = None) -> str:
    """--lcm-url / lcm_url, else $LCM_DEFAULT_URL, else this host only (ttl=0)."""
    if config is not None and "lcm_url" in config.values:
        return str(config.values["lcm_url"])
    return os.environ.get("LCM_DEFAULT_URL", "udpm://239.255.76.67:7667?ttl=0&recv_buf_size=4194304")
