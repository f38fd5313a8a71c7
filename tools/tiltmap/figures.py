"""The figures benchmark programs print, one `name: value unit` line each (bench/README.md)."""
from __future__ import annotations


def parse(text: str) -> dict[str, float]:
    """{name: value} of every line that has a colon (a line that is not a figure raises)."""
    figures = {}
    for line in text.splitlines():
        name, _, rest = line.partition(":")
        if rest:
            figures[name.strip()] = float(rest.split()[0])
    return figures
