"""Service parameters: one TOML file plus command-line overrides (docs/design.md §2, §7).

Same rules as the C++ side (services/common/tiltmap/config.h): dotted keys, `--set key=value`
with the value parsed as TOML (a bare word is a string).
"""
from __future__ import annotations

import argparse
import os
import tomllib
from pathlib import Path
from typing import Any


class ConfigError(ValueError):
    pass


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


class Config:
    def __init__(self, values: dict[str, Any] | None = None):
        self.values: dict[str, Any] = dict(values or {})

    @classmethod
    def load(cls, path: str | Path | None, overrides: list[str] = ()) -> "Config":
        values: dict[str, Any] = {}
        if path:
            try:
                values = flatten(tomllib.loads(Path(path).read_text()))
            except (OSError, tomllib.TOMLDecodeError) as e:
                raise ConfigError(f"config: {path}: {e}") from e
        config = cls(values)
        for item in overrides:
            key, eq, value = item.partition("=")
            if not eq:
                raise ConfigError(f"config: --set wants key=value, got {item!r}")
            config.values[key.strip()] = parse_value(value.strip())
        return config

    def get(self, key: str, default: Any = None, kind: type | None = None) -> Any:
        if key not in self.values:
            return default
        value = self.values[key]
        want = kind or (type(default) if default is not None else None)
        if want is float and isinstance(value, int) and not isinstance(value, bool):
            return float(value)
        if want is not None and not isinstance(value, want):
            raise ConfigError(f"config: {key!r} must be {want.__name__}, got {value!r}")
        return value


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", help="TOML file with the service's parameters")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override one parameter (repeatable)")
    parser.add_argument("--lcm-url", default=None, help="LCM URL (default: $LCM_DEFAULT_URL, ttl=0)")


def config_from_args(args: argparse.Namespace, defaults: str | Path | None = None) -> Config:
    """--config FILE (or the service's defaults file), then every --set, then --lcm-url."""
    config = Config.load(args.config or defaults, args.set)
    if getattr(args, "lcm_url", None):
        config.values["lcm_url"] = args.lcm_url
    return config


def lcm_url(config: Config | None = None) -> str:
    """--lcm-url / lcm_url, else $LCM_DEFAULT_URL, else this host only (ttl=0)."""
    if config is not None and "lcm_url" in config.values:
        return str(config.values["lcm_url"])
    return os.environ.get("LCM_DEFAULT_URL", "udpm://239.255.76.67:7667?ttl=0&recv_buf_size=4194304")
