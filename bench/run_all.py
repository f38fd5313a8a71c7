"""make bench: runs every benchmark (each executable `bench/<stage>/run`), prints their figures, one
`name: value unit` line each, so runs can be compared by name, and writes them all to
bench/figures.md with the date, the commit and the CPU, one table per stage.  The README's table of
figures is a summary of that file."""
from __future__ import annotations

import datetime
import os
import platform
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
FIGURES_MD = HERE / "figures.md"


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def commit() -> str:
    r = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=HERE.parent, capture_output=True, text=True)
    return r.stdout.strip() or "unknown"


def figure_rows(text: str) -> list[tuple[str, str, str]]:
    """(name, value, unit) of each `name: value unit` line; other lines are left out."""
    rows = []
    for line in text.splitlines():
        name, sep, rest = line.partition(": ")
        if not sep or " " in name or not rest.strip():
            continue
        value, _, unit = rest.strip().partition(" ")
        try:
            float(value)
        except ValueError:
            continue
        rows.append((name, value, unit))
    return rows


def write_figures_md(results: dict[str, tuple[int, str]]) -> None:
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    out = ["# Benchmark figures (`make bench`)", "",
           f"- date: {now}", f"- commit: {commit()}", f"- CPU: {cpu_model()}, {os.cpu_count()} cores", "",
           "Every figure of one run; a ratio's baseline was measured in the same program run, on the same",
           "input, doing the same work (see each stage's README for what a figure means).", ""]
    for stage, (rc, text) in results.items():
        out += [f"## {stage}" + ("" if rc == 0 else f" (FAILED, exit {rc})"), "", "| figure | value | unit |",
                "|---|---|---|"]
        out += [f"| `{n}` | {v} | {u} |" for n, v, u in figure_rows(text)]
        out.append("")
    FIGURES_MD.write_text("\n".join(out))


def main() -> int:
    results: dict[str, tuple[int, str]] = {}
    for run in sorted(HERE.glob("*/run")):
        if not os.access(run, os.X_OK):
            continue
        print(f"# {run.parent.name}", flush=True)
        p = subprocess.Popen([str(run)], cwd=HERE.parent, stdout=subprocess.PIPE, text=True)
        lines = []
        for line in p.stdout:  # printed as it comes, kept for figures.md
            sys.stdout.write(line)
            sys.stdout.flush()
            lines.append(line)
        results[run.parent.name] = (p.wait(), "".join(lines))
    write_figures_md(results)
    print(f"# figures written to {FIGURES_MD.relative_to(HERE.parent)}")
    failed = [name for name, (rc, _) in results.items() if rc != 0]
    if failed:
        print(f"# failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
