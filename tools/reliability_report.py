"""`make reliability-report`: runs the reliability suite and prints one table - inputs
tried per entry point, crashes, restarts and recovery times, load held per stage with drop rates
and latencies, soak memory slopes, findings - then every figure as a `name: value unit` line.

    tools/netns-run .venv/bin/python tools/reliability_report.py [--from METRICS.jsonl] [--only K]
        [--soak-minutes M]

--from formats an existing metrics file (the tests append to $TILTMAP_RELIABILITY_OUT) without
running anything; --only passes -k to pytest.  Exit code 0 when the suite ran, whatever it found
(the figures say it); 2 when it could not run."""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TESTS = ["tests/unit/test_fuzz_parsers.py", "tests/unit/test_fuzz_drivers.py", "tests/system/test_fuzz_services.py",
         "tests/system/test_reliability_crashes.py", "tests/system/test_load.py", "tests/system/test_soak.py",
         "tests/system/test_multihost.py"]


def run_suite(out: Path, only: str | None, soak_minutes: float | None) -> int:
    # TILTMAP_FUZZ_BUILD=1: build the sanitized tree's services and decoder fuzzer (build/sanitize)
    # when they are missing, so that the report covers them (make test skips what is not built)
    env = dict(os.environ, TILTMAP_RELIABILITY_OUT=str(out))
    env.setdefault("TILTMAP_FUZZ_BUILD", "1")
    cmd = [sys.executable, "-m", "pytest", "-q", "-rxs", "-p", "no:cacheprovider", *TESTS]
    if only:
        cmd += ["-k", only]
    if soak_minutes is not None:
        cmd += ["--soak-minutes", str(soak_minutes)]
    print("reliability-report: running " + " ".join(cmd[3:]), file=sys.stderr, flush=True)
    t0 = time.monotonic()
    r = subprocess.run(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    (out.parent / "pytest.log").write_text(r.stdout)
    tail = [line for line in r.stdout.splitlines() if re.search(r"\d+ (passed|failed|xfailed|skipped)", line)]
    print(f"reliability-report: pytest exit {r.returncode} in {time.monotonic() - t0:.0f} s: "
          f"{tail[-1] if tail else '?'} (log: {out.parent / 'pytest.log'})", file=sys.stderr)
    return r.returncode


def load(path: Path) -> tuple[dict[str, tuple[float, str]], list[dict]]:
    figures: dict[str, tuple[float, str]] = {}
    findings = []
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if row["name"].startswith("finding."):
            findings.append(row)
            continue
        figures[row["name"]] = (row["value"], row.get("unit", ""))
    return figures, findings


def fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) < 1e5 else f"{v:.0f}"
    return str(v)


def report(figures: dict, findings: list[dict]) -> list[tuple[str, float, str]]:
    lines: list[tuple[str, float, str]] = []
    rows: list[tuple[str, str, str]] = []

    # inputs tried per entry point
    inputs = {k: v for k, (v, _) in figures.items() if k.startswith("fuzz.") and k.endswith(".inputs")
              and k.count(".") == 2}
    total_inputs = sum(inputs.values())
    for k, v in sorted(inputs.items()):
        entry = k[len("fuzz."):-len(".inputs")]
        if entry.endswith("_t") or entry in ("decode_snapshot", "zlib_decompress"):
            entry = "decode:" + entry
        rows.append(("inputs", entry, f"{int(v)}"))
        lines.append((f"reliability.inputs.{entry}", int(v), "count"))
    lines.append(("reliability.inputs", int(total_inputs), "count"))

    # crashes: a service process that died (hostile publishers, bombs); decoder failures: an
    # exception escaping a generated decode(), an ASan abort (huge allocation) or a UBSan report in
    # the in-process decoder fuzzer
    svc_keys = [k for k in figures
                if re.match(r"fuzz\.[a-z0-9_]+\.(decodable|disagreeing|garbage|bomb\.[A-Z_]+)\.crashes$", k)]
    crashes = int(sum(figures[k][0] for k in svc_keys))
    dec_keys = [k for k in figures if k in ("fuzz.decoders.threw", "fuzz.decoders.crashes", "fuzz.decoders.ub_reports")]
    decoder_failures = int(sum(figures[k][0] for k in dec_keys))
    for k in sorted(svc_keys + dec_keys):
        if figures[k][0]:
            rows.append(("crashes", k[len("fuzz."):], fmt(figures[k][0])))
    lines.append(("reliability.crashes", crashes, "count"))
    lines.append(("reliability.decoder_failures", decoder_failures, "count"))
    lines.append(("reliability.findings", len(findings), "count"))

    # restarts and recovery
    rec = {k.split(".")[1]: v for k, (v, _) in figures.items() if re.match(r"crash\.[^.]+\.recovery$", k)}
    for name, v in sorted(rec.items()):
        rows.append(("recovery", name, "did not return" if v < 0 else f"{v:.2f} s"))
        lines.append((f"reliability.recovery.{name}", v, "s"))
    if rec:
        good = [v for v in rec.values() if v >= 0]
        lines.append(("reliability.recovery_max", max(good) if good else -1, "s"))
        lines.append(("reliability.recovery_over_2s", sum(1 for v in rec.values() if v < 0 or v > 2.0), "count"))
    for k in ("crash.restarts", "crash.mls_map.checkpoint_recovery", "crash.mls_map.map_coverage",
              "crash.mls_map.map_precision", "crash.mls_map.restored_cells"):
        if k in figures:
            v, u = figures[k]
            rows.append(("crash", k[len("crash."):], f"{fmt(v)} {u}"))
            lines.append((f"reliability.{k}", v, u))
    for k, (v, u) in sorted(figures.items()):
        if re.match(r"crash\.[^.]+\.sweep_(done|failed|hang)$", k) or k.startswith("unplug."):
            rows.append(("sweep after", k, f"{fmt(v)} {u}"))
            lines.append((f"reliability.{k}", v, u))

    # load per stage
    stages = defaultdict(dict)
    for k, (v, u) in figures.items():
        m = re.match(r"load\.([^.]+)\.x([\d.]+)\.(\w+)$", k)
        if m:
            stages[(m.group(1), float(m.group(2)))][m.group(3)] = v
    for (stage, x), f in sorted(stages.items()):
        rows.append(("load", f"{stage} {x:g}x",
                     f"{fmt(f.get('achieved', 0))}/{fmt(f.get('offered', 0))} per s, drop "
                     f"{f.get('drop_rate', 0) * 100:.1f} %, p50 {fmt(f.get('latency_p50', float('nan')))} ms, "
                     f"p99 {fmt(f.get('latency_p99', float('nan')))} ms, RSS peak {fmt(f.get('rss_peak', 0))} MiB"))
        for key, unit in (("achieved", "per_s"), ("drop_rate", "fraction"), ("latency_p50", "ms"),
                          ("latency_p99", "ms"), ("rss_peak", "MiB"), ("rss_slope", "MiB/min")):
            if key in f:
                lines.append((f"reliability.load.{stage}.x{x:g}.{key}", f[key], unit))
    for k in ("load.mls_map.limit", "load.mls_map.limit_x_device"):
        if k in figures:
            v, u = figures[k]
            rows.append(("load", k[len("load."):], f"{fmt(v)} {u}"))
            lines.append((f"reliability.{k}", v, u))

    # soak
    for k, (v, u) in sorted(figures.items()):
        if k.startswith("soak."):
            rows.append(("soak", k[len("soak."):], f"{fmt(v)} {u}"))
            lines.append((f"reliability.{k}", v, u))
    slopes = [v for k, (v, _) in figures.items() if k.startswith("soak.") and k.endswith(".rss_slope")]
    if slopes:
        lines.append(("reliability.soak_memory_slope_max", max(slopes), "MiB/min"))

    # several hosts
    for k, (v, u) in sorted(figures.items()):
        if k.startswith("multihost."):
            rows.append(("hosts", k[len("multihost."):], f"{fmt(v)} {u}"))
            lines.append((f"reliability.{k}", v, u))

    w0 = max((len(r[0]) for r in rows), default=5)
    w1 = max((len(r[1]) for r in rows), default=5)
    print(f"{'what':<{w0}}  {'entry / stage':<{w1}}  figure")
    print(f"{'-' * w0}  {'-' * w1}  {'-' * 40}")
    for a, b, c in rows:
        print(f"{a:<{w0}}  {b:<{w1}}  {c}")
    if findings:
        print(f"\nFINDINGS ({len(findings)}):")
        seen = set()
        for f in findings:
            text = f.get("text", "")
            key = (f["name"], text[:80])
            if key in seen:
                continue
            seen.add(key)
            first = " | ".join(x.strip() for x in text.splitlines()[:3])
            print(f"- {f['name'][len('finding.'):]}: {first[:400]}")
    print()
    for name, v, unit in lines:
        print(f"{name}: {fmt(v)} {unit}".rstrip())
    return lines


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--from", dest="source", help="format this metrics file, run nothing")
    p.add_argument("--only", help="pytest -k expression")
    p.add_argument("--soak-minutes", type=float)
    args = p.parse_args()
    if args.source:
        path = Path(args.source)
    else:
        path = REPO / "build" / "reliability" / f"metrics-{time.strftime('%Y%m%d-%H%M%S')}.jsonl"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("")
        if os.environ.get("TILTMAP_NETNS") != "1":
            print("reliability-report: run me inside tools/netns-run (make reliability-report does)", file=sys.stderr)
            return 2
        run_suite(path, args.only, args.soak_minutes)
    if not path.exists():
        print(f"reliability-report: {path} does not exist", file=sys.stderr)
        return 2
    figures, findings = load(path)
    report(figures, findings)
    return 0


if __name__ == "__main__":
    sys.exit(main())
