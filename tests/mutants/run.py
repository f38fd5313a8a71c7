#!/usr/bin/env python3
"""`make mutants`: tests that can fail.  Every committed mutant (tests/mutants/NN-name.patch, a
deliberate, realistic bug) is applied to a scratch clone of HEAD, and the tests its header names
must fail there; the same tests must pass on an unpatched clone first, so that a test failing for
another reason never counts as a kill.  Nothing in the repository's work tree is touched.

The header of a patch (lines before the diff; `git apply` skips them):
    # mutant: what the bug is
    # breaks: what it breaks
    # build:  CMake targets the named tests need (empty for a Python-only mutant)
    # ctest:  ctest names (gtest Suite.Name), each run alone as -R '^name$'
    # pytest: pytest node ids, each run alone through tools/netns-run
Every named test must fail for KILLED; a named test that passes makes the mutant SURVIVED.

Each clone gets its own fresh CMake build dir (configured like the Makefile's `build` target, with
the lcm prefix of this repository's .venv) and builds only the targets named.  Python runs with this
repository's .venv, but a sitecustomize on PYTHONPATH maps the `tiltmap` packages onto the clone (as
the editable install's finder maps them onto the work tree, from pyproject's package-dir), and each
run prints and checks which files were imported.

    tests/mutants/run.py [--keep] [--jobs N] [PATCH_SUBSTRING ...]
Exit status 0 only when every mutant selected is KILLED.
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
VENV_PY = ROOT / ".venv" / "bin" / "python"
CTEST_TIMEOUT_S = 180
PYTEST_TIMEOUT_S = 600


@dataclass
class Mutant:
    path: Path
    what: str = ""
    breaks: str = ""
    build: list[str] = field(default_factory=list)
    ctest: list[str] = field(default_factory=list)
    pytest: list[str] = field(default_factory=list)
    files: list[str] = field(default_factory=list)     # files the diff changes
    result: str = "NOT RUN"
    detail: str = ""
    seconds: float = 0.0

    @property
    def name(self) -> str:
        return self.path.stem

    def tests(self) -> list[tuple[str, str]]:
        return [("ctest", t) for t in self.ctest] + [("pytest", t) for t in self.pytest]


def parse(path: Path) -> Mutant:
    m = Mutant(path)
    lists = {"build": m.build, "ctest": m.ctest, "pytest": m.pytest}
    in_header = True
    for line in path.read_text().splitlines():
        if line.startswith("diff --git ") or line.startswith("--- "):
            in_header = False
        if in_header:
            hit = re.match(r"#\s*(\w+):\s*(.*)$", line)
            if not hit:
                continue
            key, value = hit.group(1).lower(), hit.group(2).strip()
            if key in lists:
                lists[key].extend(v for v in re.split(r"[\s,]+", value) if v)
            elif key == "mutant":
                m.what = value
            elif key == "breaks":
                m.breaks = value
        elif line.startswith("+++ b/"):
            m.files.append(line[6:].strip())
    if in_header:
        raise SystemExit(f"{path}: no diff in it")
    if not m.tests():
        raise SystemExit(f"{path}: names no test (# ctest: or # pytest:)")
    if m.ctest and not m.build:
        raise SystemExit(f"{path}: names ctest tests but no # build: targets")
    return m


def log_run(cmd, log: Path, cwd: Path, env=None, timeout=None) -> int:
    """Runs cmd with its output appended to log; returns its exit status (124 on a timeout)."""
    with log.open("a") as f:
        f.write(f"\n$ (cd {cwd} && {' '.join(map(str, cmd))})\n")
        f.flush()
        try:
            return subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, stdout=f, stderr=subprocess.STDOUT,
                                  timeout=timeout).returncode
        except subprocess.TimeoutExpired:
            f.write(f"\n*** timed out after {timeout} s\n")
            return 124


class Scratch:
    """A clone of one commit in a temporary directory, its own build dir, its own Python mapping."""

    def __init__(self, base: Path, label: str, commit: str, lcm_prefix: str, jobs: int):
        self.src = base / label
        self.boot = base / f"{label}.pyboot"
        self.log = base / "logs" / f"{label}.log"
        self.log.parent.mkdir(parents=True, exist_ok=True)
        self.jobs, self.lcm_prefix = jobs, lcm_prefix
        self.configured = False
        for cmd in (["git", "clone", "-q", "--shared", "--no-checkout", ROOT, self.src],
                    ["git", "-C", self.src, "checkout", "-q", "--detach", commit]):
            if log_run(cmd, self.log, base) != 0:
                raise RuntimeError(f"cannot clone {commit} into {self.src} (see {self.log})")
        # The generated LCM Python types come from this repository's build (the venv's .pth), and
        # tiltmap.paths.types_jar() looks in the clone's build/lcmgen: the same files.  Scripts
        # (tools/devsim, ./tiltmap, ...) run "$repo/.venv/bin/python": the same venv, whose imports
        # of tiltmap still go to the clone (PYTHONPATH's sitecustomize is inherited).
        (self.src / "build").mkdir(exist_ok=True)
        (self.src / ".venv").symlink_to(ROOT / ".venv")
        if (ROOT / "build" / "lcmgen").exists():
            (self.src / "build" / "lcmgen").symlink_to(ROOT / "build" / "lcmgen")
        self._python_mapping()

    def _python_mapping(self):
        setup = tomllib.loads((self.src / "pyproject.toml").read_text())["tool"]["setuptools"]
        mapping = {pkg: str(self.src / d) for pkg, d in setup.get("package-dir", {}).items()}
        self.mapping = mapping
        self.boot.mkdir()
        (self.boot / "sitecustomize.py").write_text(f'''\
# written by tests/mutants/run.py: import the tiltmap packages from the scratch clone, not from the
# work tree the editable install points at (its finder sits after this one on sys.meta_path).
import importlib.util
import sys

MAPPING = {mapping!r}


class _ScratchFinder:
    @classmethod
    def find_spec(cls, fullname, path=None, target=None):
        where = MAPPING.get(fullname)
        if where is None:
            return None
        return importlib.util.spec_from_file_location(fullname, where + "/__init__.py",
                                                      submodule_search_locations=[where])


sys.meta_path.insert(0, _ScratchFinder)
''')

    def env(self) -> dict:
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTEST_ADDOPTS", "PYTHONHOME")}
        env["PYTHONPATH"] = str(self.boot)
        env["PYTHONDONTWRITEBYTECODE"] = "1"
        return env

    def apply(self, patch: Path) -> str:
        """Applies the patch; returns '' or a note when it needed reduced context."""
        if log_run(["git", "apply", "--check", patch], self.log, self.src) == 0:
            rc = log_run(["git", "apply", patch], self.log, self.src)
            note = ""
        else:
            rc = log_run(["git", "apply", "-C1", patch], self.log, self.src)
            note = "applied with 1 line of context: refresh the patch"
        if rc != 0:
            raise RuntimeError(f"{patch.name} does not apply to HEAD (see {self.log})")
        return note

    def build(self, targets: list[str]):
        if not targets:
            return
        if not self.configured:
            cmd = ["cmake", "-S", ".", "-B", "build/cmake", "-G", "Ninja", "-DCMAKE_BUILD_TYPE=Release",
                   f"-DLCM_PREFIX={self.lcm_prefix}"]
            if log_run(cmd, self.log, self.src) != 0:
                raise RuntimeError(f"cmake configure failed (see {self.log})")
            self.configured = True
        cmd = ["cmake", "--build", "build/cmake", "-j", str(self.jobs), "--target", *targets]
        if log_run(cmd, self.log, self.src) != 0:
            raise RuntimeError(f"build of {' '.join(targets)} failed (see {self.log})")

    def check_imports(self, modules: list[str]) -> str:
        """Imports the modules with the clone's mapping; prints where from; fails unless the clone."""
        code = ("import importlib, sys\n"
                "for name in sys.argv[1:]:\n"
                "    print(name, importlib.import_module(name).__file__)\n")
        out = subprocess.run([VENV_PY, "-c", code, *modules], cwd=self.src, env=self.env(), capture_output=True,
                             text=True)
        with self.log.open("a") as f:
            f.write(f"\n$ imports {' '.join(modules)}\n{out.stdout}{out.stderr}")
        if out.returncode != 0:
            raise RuntimeError(f"cannot import {modules} from the clone: {out.stderr.strip()[-300:]}")
        for line in out.stdout.splitlines():
            name, where = line.split(" ", 1)
            if not Path(where).resolve().is_relative_to(self.src.resolve()):
                raise RuntimeError(f"{name} was imported from {where}, not from the clone {self.src}")
        return out.stdout

    def run_test(self, kind: str, name: str) -> str:
        """'pass', 'fail', or 'error: ...' (the test could not be run at all)."""
        if kind == "ctest":
            regex = "^" + re.escape(name) + "$"
            listed = subprocess.run(["ctest", "--test-dir", "build/cmake", "-N", "-R", regex], cwd=self.src,
                                    capture_output=True, text=True).stdout
            count = re.search(r"Total Tests:\s*(\d+)", listed)
            if not count or int(count.group(1)) != 1:
                return f"error: ctest -R {regex} matches {count.group(1) if count else '?'} tests, not 1"
            rc = log_run(["ctest", "--test-dir", "build/cmake", "-R", regex, "--no-tests=error",
                          "--timeout", str(CTEST_TIMEOUT_S), "--output-on-failure"], self.log, self.src)
            return "pass" if rc == 0 else "fail"
        rc = log_run([self.src / "tools" / "netns-run", VENV_PY, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                      name], self.log, self.src, env=self.env(), timeout=PYTEST_TIMEOUT_S)
        if rc == 0:
            return "pass"
        if rc in (1, 124):  # failed (or hung: pytest-timeout fails it, else our timeout)
            return "fail"
        return f"error: pytest exit status {rc} (not a test failure: no such test, usage, internal)"


def python_modules(files: list[str], mapping: dict[str, str], src: Path) -> list[str]:
    """The module names of the changed .py files under the packages' directories."""
    out = []
    for f in files:
        if not f.endswith(".py"):
            continue
        p = (src / f).resolve()
        for pkg, d in sorted(mapping.items(), key=lambda kv: -len(kv[1])):
            if p.is_relative_to(Path(d).resolve()):
                rel = p.relative_to(Path(d).resolve()).with_suffix("")
                parts = [x for x in rel.parts if x != "__init__"]
                out.append(".".join([pkg, *parts]))
                break
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("only", nargs="*", help="run only the patches whose name contains one of these")
    ap.add_argument("--keep", action="store_true", help="keep the scratch clones (their path is printed)")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 2)
    args = ap.parse_args()
    t_start = time.monotonic()

    mutants = [parse(p) for p in sorted(HERE.glob("*.patch"))]
    if args.only:
        mutants = [m for m in mutants if any(s in m.name for s in args.only)]
    if not mutants:
        print("mutants: no patch selected", file=sys.stderr)
        return 2
    commit = subprocess.run(["git", "-C", ROOT, "rev-parse", "HEAD"], capture_output=True, text=True,
                            check=True).stdout.strip()
    lcm_prefix = subprocess.run([VENV_PY, "-m", "tiltmap.paths", "lcm_prefix"], cwd=ROOT, capture_output=True,
                                text=True, check=True).stdout.strip()
    base = Path(tempfile.mkdtemp(prefix="tiltmap-mutants-"))
    print(f"mutants: {len(mutants)} patches against HEAD {commit[:12]}, scratch clones in {base}", flush=True)

    # 1. One unpatched clone: every named test must pass there, or it judges nothing.
    t0 = time.monotonic()
    try:
        ref = Scratch(base, "00-unpatched", commit, lcm_prefix, args.jobs)
        for m in mutants:  # every patch must apply to HEAD (checked here, applied in its own clone)
            if log_run(["git", "apply", "--check", "-C1", m.path], ref.log, ref.src) != 0:
                m.result, m.detail = "STALE", "does not apply to HEAD: refresh the patch"
        targets = sorted({t for m in mutants for t in m.build})
        print(f"unpatched: building {' '.join(targets) or '(nothing)'}", flush=True)
        ref.build(targets)
        if any(m.pytest for m in mutants):
            print("unpatched: " + ref.check_imports(sorted(ref.mapping)).replace("\n", "\n  ")
                  .rstrip(), flush=True)
        baseline: dict[tuple[str, str], str] = {}
        for kind, name in sorted({t for m in mutants for t in m.tests()}):
            baseline[kind, name] = ref.run_test(kind, name)
            print(f"unpatched: {kind} {name}: {baseline[kind, name]}", flush=True)
    except RuntimeError as e:
        print(f"mutants: the unpatched clone failed: {e}", file=sys.stderr)
        return 2
    t_ref = time.monotonic() - t0
    for m in mutants:
        bad = [f"{n} ({baseline[k, n]})" for k, n in m.tests() if baseline[k, n] != "pass"]
        if bad and m.result == "NOT RUN":
            m.result, m.detail = "BASELINE", "fails unpatched: " + ", ".join(bad)
    if not args.keep:
        shutil.rmtree(ref.src, ignore_errors=True)

    # 2. Each mutant in its own clone.
    for m in mutants:
        if m.result != "NOT RUN":
            print(f"{m.name}: {m.result} ({m.detail})", flush=True)
            continue
        t0 = time.monotonic()
        print(f"{m.name}: {m.what}", flush=True)
        try:
            s = Scratch(base, m.name, commit, lcm_prefix, args.jobs)
            note = s.apply(m.path)
            s.build(m.build)
            mods = python_modules(m.files, s.mapping, s.src)
            if m.pytest and mods:
                print("  " + s.check_imports(mods).replace("\n", "\n  ").rstrip(), flush=True)
            outcome = {}
            for kind, name in m.tests():
                outcome[kind, name] = s.run_test(kind, name)
                print(f"  {kind} {name}: {outcome[kind, name]}", flush=True)
            errors = [f"{n}: {o}" for (k, n), o in outcome.items() if o.startswith("error")]
            passed = [n for (k, n), o in outcome.items() if o == "pass"]
            if errors:
                m.result, m.detail = "ERROR", "; ".join(errors)
            elif passed:
                m.result, m.detail = "SURVIVED", "passes with the bug: " + ", ".join(passed)
            else:
                m.result, m.detail = "KILLED", f"{len(outcome)}/{len(outcome)} named tests fail"
            if note:
                m.detail += f" ({note})"
        except RuntimeError as e:
            m.result, m.detail = "ERROR", str(e)
        m.seconds = time.monotonic() - t0
        print(f"  -> {m.result}: {m.detail} [{m.seconds:.0f} s]", flush=True)
        if not args.keep and m.result in ("KILLED", "SURVIVED"):
            shutil.rmtree(s.src, ignore_errors=True)

    # 3. The table.
    total = time.monotonic() - t_start
    w = max(len(m.name) for m in mutants)
    print(f"\n{'mutant':<{w}}  {'result':<8}  {'time':>5}  tests that must fail")
    print(f"{'-' * w}  {'-' * 8}  {'-' * 5}  {'-' * 40}")
    for m in mutants:
        print(f"{m.name:<{w}}  {m.result:<8}  {m.seconds:4.0f}s  {' '.join(n for _, n in m.tests())}")
        if m.result != "KILLED":
            print(f"{'':<{w}}  {'':<8}  {'':>5}  ^ {m.detail}")
    killed = sum(m.result == "KILLED" for m in mutants)
    print(f"\n{killed}/{len(mutants)} killed; unpatched clone {t_ref:.0f} s; total {total:.0f} s "
          f"({total / 60:.1f} min); logs in {base / 'logs'}")
    if not args.keep:
        for p in base.iterdir():
            if p.name != "logs":
                shutil.rmtree(p, ignore_errors=True)
    return 0 if killed == len(mutants) else 1


if __name__ == "__main__":
    sys.exit(main())
