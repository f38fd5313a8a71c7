"""One source of defaults per C++ service: the code.  Each service's `--help` prints every key it
reads with the default its code applies (services/common/README.md); the service's TOML file and
its README's key table must say the same.  A default changed in the code alone, or in the TOML
alone, or a README row left behind, fails here.  (The Python drivers' defaults *are* their TOML
files: test_cli_conventions.test_python_drivers_read_exactly_their_defaults_file.)"""
from __future__ import annotations

import re
import subprocess
import tomllib

import pytest

from tiltmap import paths
from tiltmap.config import flatten

# program: (its TOML, its README)
SERVICES = {
    "tiltmap-sync": ("services/sync/sync.toml", "services/sync/README.md"),
    "tiltmap-mls-map": ("services/mls_map/mls_map.toml", "services/mls_map/README.md"),
    "tiltmap-planes": ("services/planes/planes.toml", "services/planes/README.md"),
    "tiltmap-projection2d": ("services/projection2d/projection2d.toml", "services/projection2d/README.md"),
    "tiltmap-nav": ("services/nav/nav.toml", "services/nav/README.md"),
}
# A README row of the key table: | `key`[, `key`...] | default[, default...] | ...
ROW = re.compile(r"^\|\s*(`[^|]+`)\s*\|\s*([^|]*?)\s*\|")


def help_defaults(program: str) -> dict[str, str]:
    """key -> the default as --help prints it (a TOML literal, or '(unset)')."""
    out = subprocess.run([str(paths.binary(program)), "--help"], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    keys, section = {}, False
    for line in out.stdout.splitlines():
        if line.startswith("keys"):
            section = True
        elif section and line.startswith("  ") and " = " in line:
            k, v = line.strip().split(" = ", 1)
            keys[k.strip()] = v.strip()
        elif section and not line.strip():
            section = False
    assert keys, f"{program} --help lists no keys"
    return keys


def value(text: str):
    """A default as a Python value: a TOML literal, a bare word as a string, 'unset' as None."""
    text = text.strip().strip("`").replace("\u2212", "-")
    if text in ("unset", "(unset)"):
        return None
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text.strip('"')


def same(a, b) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool) \
            and not isinstance(b, bool):
        return abs(float(a) - float(b)) <= 1e-9 * max(1.0, abs(float(a)))
    return a == b


def expand(keys: str) -> list[str]:
    """'`a`, `b.{x,y}_c`' -> ['a', 'b.x_c', 'b.y_c']."""
    out = []
    for k in re.findall(r"`([^`]+)`", keys):
        m = re.search(r"\{([^}]*)\}", k)
        out += [k[:m.start()] + alt + k[m.end():] for alt in m.group(1).split(",")] if m else [k]
    return out


def readme_defaults(readme: str, known: dict[str, str]) -> dict[str, str]:
    """key -> the default its README's table gives, for the rows naming keys the service knows
    (a key under a section may be written without it, as the TOML's [section] does)."""
    sections = {k.split(".", 1)[0] for k in known if "." in k}
    out = {}
    for line in (paths.REPO / readme).read_text().splitlines():
        m = ROW.match(line)
        if not m:
            continue
        keys = expand(m.group(1))
        resolved = [k if k in known else next((f"{s}.{k}" for s in sorted(sections) if f"{s}.{k}" in known), None)
                    for k in keys]
        if not any(resolved):
            continue
        cell = re.sub(r"\s*\(.*\)\s*$", "", m.group(2))     # a remark after the value
        values = [v.strip() for v in cell.split(",")] if len(keys) > 1 else [cell]
        if len(values) == 1:
            values *= len(keys)                              # one default for all of them
        assert len(values) == len(keys), f"{readme}: {len(keys)} keys and {len(values)} defaults in: {line}"
        for k, v in zip(resolved, values):
            if k is not None:
                out[k] = v
    return out


@pytest.mark.parametrize("program", sorted(SERVICES))
def test_the_toml_states_the_codes_defaults(program):
    toml, _ = SERVICES[program]
    code = help_defaults(program)
    stated = flatten(tomllib.loads((paths.REPO / toml).read_text()))
    wrong = {k: (v, code.get(k)) for k, v in stated.items() if k not in code or not same(v, value(code[k]))}
    assert not wrong, f"{toml} disagrees with {program}'s code (key: (file, code)): {wrong}"


@pytest.mark.parametrize("program", sorted(SERVICES))
def test_the_readme_table_states_the_codes_defaults(program):
    _, readme = SERVICES[program]
    code = help_defaults(program)
    rows = readme_defaults(readme, code)
    assert len(rows) >= 5, f"{readme}: its key table was not found ({rows})"
    wrong = {k: (v, code[k]) for k, v in rows.items() if not same(value(v), value(code[k]))}
    assert not wrong, f"{readme} disagrees with {program}'s code (key: (README, code)): {wrong}"


def test_a_changed_default_is_caught():
    """The check itself can fail: a README row or a TOML value off by one is reported."""
    code = {"a.step": "100", "a.name": '"x"', "a.off": "(unset)"}
    assert not same(value("101"), value(code["a.step"]))
    assert same(value("`x`"), value(code["a.name"])) and value("unset") is None
    assert expand("`a.{b,c}_d`, `e`") == ["a.b_d", "a.c_d", "e"]
