"""Reading a JSON file for a loader that reports its own error type (a scene, a noise model, a
calibration): the file's name and why in one message, never a bare traceback."""
from __future__ import annotations

import json
from pathlib import Path


def read_json(path: str | Path, error: type[Exception], what: str):
    """The parsed contents of `path`; raises `error("<what> <path>: cannot read: ...")` or
    `error("<what> <path>: not valid JSON: ...")`."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except OSError as e:
        raise error(f"{what} {path}: cannot read: {e}") from e
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise error(f"{what} {path}: not valid JSON: {e}") from e
