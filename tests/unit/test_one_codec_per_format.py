"""One codec per format, in one place per language: the map server's checkpoint, blocks.csv, the
nav grid (the NAV_GRID message's blobs and the files a run writes), and the check of an LCM message
as it arrives (C++: Service::subscribe_checked; Python: tiltmap.stage.decode_message).  Each format's tell-tale (its
magic, a CSV parser, inflating a grid's blobs, parsing nav_grid.yaml) may appear only in that
format's codec; a second reader anywhere in the project's code (services/, tools/, bench/) fails
this test.  The tests themselves are left out: some read a format on purpose without the codec,
as an independent check of the writer, and so are the examples of what a module outside the
project needs to read NAV_GRID (tools/examples/nav_grid_consumer.*: decoding it without the codec is
their point)."""
from __future__ import annotations

import re
import subprocess

from tiltmap import paths

# format: (language suffixes, a pattern or a tuple of patterns all found in one file, the files
# allowed to hold it)
RULES = {
    "checkpoint (Python)": ((".py",), re.compile(r"TMLSCKPT|<8sIIQIIqq"), {"tools/tiltmap/mls_io.py"}),
    "checkpoint (C++)": ((".cc", ".h"), re.compile(r"TMLSCKPT|'T', 'M', 'L', 'S'"),
                         {"services/mls_map/checkpoint.cc", "services/mls_map/checkpoint.h"}),
    "blocks.csv (Python)": ((".py",), re.compile(r"genfromtxt\(|csv\.DictReader|csv\.reader|loadtxt\("),
                            {"tools/tiltmap/mls_io.py"}),
    # a file that handles nav_grid_t's blobs and inflates something (both patterns)
    "nav grid blobs (Python)": ((".py",), (re.compile(r"\b(nav_grid_t|n_class_bytes|m\.classes|msg\.classes)\b"),
                                           re.compile(r"decompress")),
                                {"tools/tiltmap/nav_io.py", "tools/examples/nav_grid_consumer.py"}),
    "nav grid blobs (C++)": ((".cc", ".h"), re.compile(r"zlib_decompress\([^)]*\b(classes|mrpt_gridmap)\b"),
                             {"services/projection2d/nav_grid_codec.cc"}),
    # an LCM handler that decodes the raw buffer itself (the one decode check is
    # Service::subscribe_checked; the example consumer stands alone on purpose)
    "LCM message check (C++)": ((".cc", ".h"), re.compile(r"rbuf->data\b"),
                                {"services/common/tiltmap/service.h", "tools/examples/nav_grid_consumer.cc"}),
    "nav_grid.yaml (Python)": ((".py",), re.compile(r"nav_grid\.yaml\"\)\.read_text|# tiltmap:\"\)"),
                               {"tools/tiltmap/nav_io.py"}),
}


def project_sources() -> list[str]:
    out = subprocess.run(["git", "ls-files", "services", "tools", "bench"], cwd=paths.REPO,
                         capture_output=True, text=True, check=True).stdout.split()
    return [f for f in out if f.endswith((".py", ".cc", ".h")) and "node_modules" not in f]


def readers(suffixes, pattern, files=None, root=paths.REPO) -> set[str]:
    patterns = pattern if isinstance(pattern, tuple) else (pattern,)
    found = set()
    for f in (project_sources() if files is None else files):
        if f.endswith(suffixes):
            text = (root / f).read_text(errors="replace")
            if all(p.search(text) for p in patterns):
                found.add(f)
    return found


def test_each_format_has_one_reader_per_language():
    extra = {}
    for name, (suffixes, pattern, allowed) in RULES.items():
        found = readers(suffixes, pattern)
        assert found & allowed, f"{name}: the codec itself no longer matches the rule: fix the rule"
        if found - allowed:
            extra[name] = sorted(found - allowed)
    assert not extra, f"a second reader of a format (use its codec instead): {extra}"


def test_the_rule_sees_a_second_reader(tmp_path):
    """The check itself can fail: a file that parses blocks.csv on its own is found, the codec's
    own reader is allowed."""
    (tmp_path / "tools").mkdir()
    (tmp_path / "tools" / "second.py").write_text(
        "import numpy as np\nrows = np.genfromtxt('blocks.csv', delimiter=',')\n")
    (tmp_path / "tools" / "mls_io.py").write_text((paths.REPO / "tools/tiltmap/mls_io.py").read_text())
    suffixes, pattern, _ = RULES["blocks.csv (Python)"]
    assert readers(suffixes, pattern, ["tools/second.py", "tools/mls_io.py"], tmp_path) == \
        {"tools/second.py", "tools/mls_io.py"}
    assert readers(suffixes, pattern, ["tools/mls_io.py"], tmp_path) == {"tools/mls_io.py"}
