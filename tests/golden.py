"""Golden outputs for the replay tests: each compares the messages a stage sent on a committed log
with a committed digest of the expected ones (tests/data/golden.json), so a deterministic change of
behaviour fails as surely as a nondeterministic one.

When a change of output is intended, regenerate the digests on purpose and commit them with the
change that explains them:  `make golden`  (runs the replay tests with TILTMAP_UPDATE_GOLDEN=1)."""
from __future__ import annotations

import hashlib
import json
import os
import struct
from pathlib import Path

GOLDEN = Path(__file__).resolve().parent / "data" / "golden.json"
UPDATE = os.environ.get("TILTMAP_UPDATE_GOLDEN") == "1"


def digest(messages: list[bytes]) -> str:
    """sha256 of the messages in order, each behind its length (so a split cannot collide)."""
    h = hashlib.sha256()
    for m in messages:
        h.update(struct.pack("<Q", len(m)))
        h.update(m)
    return h.hexdigest()


def check(name: str, messages: list[bytes]) -> None:
    """Asserts that `messages` are the golden ones for `name` (or records them, with UPDATE)."""
    table = json.loads(GOLDEN.read_text()) if GOLDEN.exists() else {}
    got = {"sha256": digest(messages), "messages": len(messages), "bytes": sum(map(len, messages))}
    if UPDATE:
        table[name] = got
        GOLDEN.write_text(json.dumps(dict(sorted(table.items())), indent=1) + "\n")
        return
    want = table.get(name)
    assert want is not None, f"no golden digest for {name!r} in {GOLDEN}: run `make golden` and commit it"
    assert got == want, (f"{name}: the output differs from the golden one ({got} != {want}). If the change "
                         f"is intended, run `make golden` and commit tests/data/golden.json with it.")
