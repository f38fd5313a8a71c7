"""make bench: runs every benchmark (each executable `bench/<stage>/run`) and prints their
figures, one `name: value unit` line each, so runs can be compared by name."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main() -> int:
    failed = []
    for run in sorted(HERE.glob("*/run")):
        if not os.access(run, os.X_OK):
            continue
        print(f"# {run.parent.name}", flush=True)
        r = subprocess.run([str(run)], cwd=HERE.parent)
        if r.returncode != 0:
            failed.append(run.parent.name)
    if failed:
        print(f"# failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
