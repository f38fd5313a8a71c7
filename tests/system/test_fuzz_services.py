"""Hostile publishers against every C++ service: the service binary built with ASan +
UBSan (build/sanitize, see tests/reliability/CMakeLists.txt) runs alone on a private bus; for
every channel it subscribes, with that channel's LCM type, it gets in three phases (each on a
fresh process, so that one death does not hide the others):

  semantic     hand-made plausible messages with one lying field (tests/reliability/lies.py
               semantic(): zero/negative speeds and resolutions, timestamps far or backwards,
               points 1000 km away, a snapshot body of 10^10 cells, a 64 MiB zlib bomb, ...)
  decodable    counts agree with arrays, values lie: NaN/Inf, negative, huge, points far outside
               the grid, zero/negative speeds, timestamps backwards, huge arrays
  disagreeing  valid encodings with lying 32-bit counts/lengths (negative, INT32_MAX, off by one)
  garbage      random bytes, behind the type's fingerprint or not

After each phase the process must be alive, still publish heartbeats, show more rejected-input
counters than before, and have written no sanitizer report.  A death is pinned down by replaying
the phase's last messages one at a time to a fresh process; the finding (input hex, sanitizer
summary / stderr, file:line) goes to the reliability report.

The sanitized binaries are not part of `make setup`; build them with
  cmake -S . -B build/sanitize -G Ninja -DTILTMAP_SANITIZE=ON -DCMAKE_BUILD_TYPE=RelWithDebInfo \
        -DCMAKE_CXX_COMPILER_LAUNCHER=$PWD/tests/reliability/sanitize-cxx \
        -DLCM_PREFIX=$(.venv/bin/python -m tiltmap.paths lcm_prefix)
  cmake --build build/sanitize --target tiltmap-sync tiltmap-mls-map tiltmap-planes tiltmap-projection2d tiltmap-nav
or set TILTMAP_FUZZ_BUILD=1 to let this file build them.  A finding fails the test: a known one
that is understood and waits for its fix is a strict xfail naming it, never a silent pass."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
import zlib
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "reliability"))
import metrics  # noqa: E402
from lies import Liar, lengths_disagree, semantic_all  # noqa: E402

from tiltmap import paths  # noqa: E402
from tiltmap_lcm import (error_t, heartbeat_t, laser_scan_t, mls_block_list_t, mls_request_t,  # noqa: E402
                         mls_snapshot_t, nav_grid_t, point_cloud_t, pose2d_t, projection_params_t,
                         ptu_command_t, ptu_motion_t, ptu_state_t, sweep_request_t, sweep_status_t)

REPO = paths.REPO
SAN = Path(os.environ.get("TILTMAP_FUZZ_BIN", metrics.SANITIZE_BIN))   # another build to aim at
RELEASE = paths.REPO / "build" / "cmake" / "bin"
# Without the sanitized tree (CI's default), the release binaries are fuzzed under an address-space
# limit (prlimit --as, like a MemoryMax in production): a lying count then fails its allocation at
# once (bad_alloc) instead of zero-filling gigabytes, and whether the service survives it is the test.
AS_LIMIT = str(3 << 30)
PER_CHANNEL = int(os.environ.get("TILTMAP_FUZZ_MESSAGES", "30"))   # per channel and phase

SERVICES = {
    "sync": ("tiltmap-sync", ["--config", REPO / "services/sync/sync.toml"],
             {"LASER_SCAN": laser_scan_t, "PTU_MOTION": ptu_motion_t, "PTU_STATE": ptu_state_t,
              "ROBOT_POSE": pose2d_t, "PTU_COMMAND": ptu_command_t, "ERRORS": error_t,
              "SWEEP_REQUEST": sweep_request_t}),
    "mls_map": ("tiltmap-mls-map", ["--config", REPO / "services/mls_map/mls_map.toml"],
                {"POINTS": point_cloud_t, "SWEEP_STATUS": sweep_status_t,
                 "MLS_REQUEST": mls_request_t, "MLS_LOAD": mls_snapshot_t}),
    "planes": ("tiltmap-planes", ["--config", REPO / "services/planes/planes.toml"],
               {"MLS_SNAPSHOT": mls_snapshot_t}),
    "projection2d": ("tiltmap-projection2d",
                     ["--config", REPO / "services/projection2d/projection2d.toml"],
                     {"MLS_SNAPSHOT": mls_snapshot_t, "PROJECTION_PARAMS": projection_params_t}),
    "nav": ("tiltmap-nav", [], {"NAV_GRID": nav_grid_t, "NAV_GOAL": pose2d_t, "ROBOT_POSE": pose2d_t}),
}
PHASES = ["semantic", "decodable", "disagreeing", "garbage"]
REJECT_WORDS = ("reject", "drop", "invalid", "refused", "bad", "skipped", "lying", "error", "unplaced")

SAN_ENV = {
    # a 2 GB cap: a message that makes a service allocate more is a finding (in a release build it
    # zero-fills gigabytes or throws bad_alloc)
    "ASAN_OPTIONS": "detect_leaks=0:allocator_may_return_null=1:max_allocation_size_mb=2048:"
                    "abort_on_error=1:symbolize=1",
    "UBSAN_OPTIONS": "print_stacktrace=1:halt_on_error=1",
}


def _maybe_build():
    if os.environ.get("TILTMAP_FUZZ_BUILD") != "1":
        return
    lock = REPO / "build" / ".build.lock"
    prefix = subprocess.run([sys.executable, "-m", "tiltmap.paths", "lcm_prefix"], text=True,
                            capture_output=True).stdout.strip()
    b = REPO / "build" / "sanitize"
    if not (b / "build.ninja").exists():
        subprocess.run(["flock", lock, "cmake", "-S", REPO, "-B", b, "-G", "Ninja", "-DTILTMAP_SANITIZE=ON",
                        "-DCMAKE_BUILD_TYPE=RelWithDebInfo", f"-DLCM_PREFIX={prefix}",
                        f"-DCMAKE_CXX_COMPILER_LAUNCHER={REPO / 'tests/reliability/sanitize-cxx'}"], check=True,
                       capture_output=True)
    targets = [v[0] for v in SERVICES.values()] + ["tiltmap-fuzz-decoders"]
    for t in targets:   # one at a time: a missing or broken stage does not stop the others
        subprocess.run(["flock", lock, "cmake", "--build", b, "-j", "2", "--target", t], capture_output=True)


_maybe_build()


def envelope(body: bytes, compress: bool, seq: int = 1, lie_raw: int | None = None) -> bytes:
    s = mls_snapshot_t()
    s.utime = seq
    s.seq = seq
    s.encoding = 1 if compress else 0
    s.payload = zlib.compress(body) if compress else body
    s.nbytes = len(s.payload)
    s.raw_bytes = len(body) if lie_raw is None else lie_raw
    s.cell_size_m = 0.05
    return s.encode()


def messages(liar: Liar, cls, phase: str, n: int) -> list[bytes]:
    if phase == "semantic":
        return semantic_all(cls)
    out = []
    for k in range(n):
        if phase == "decodable":
            if cls is mls_snapshot_t and k % 2:
                body = liar.decodable(mls_block_list_t)       # a lying body in an honest envelope
                out.append(envelope(body, compress=k % 4 == 1, seq=k))
            else:
                out.append(liar.decodable(cls))
        elif phase == "disagreeing":
            if cls is mls_snapshot_t and k % 2:
                out.append(envelope(liar.disagreeing(mls_block_list_t), compress=k % 4 == 1, seq=k))
            else:
                out.append(liar.disagreeing(cls))
        else:
            out.append(liar.garbage(cls))
    return out


def counters(hb: heartbeat_t) -> dict[str, int]:
    return dict(zip(hb.counter_names, hb.counter_values))


def rejected(c: dict[str, int]) -> int:
    return sum(v for k, v in c.items() if any(w in k for w in REJECT_WORDS))


def sanitizer_reports(workdir: Path, name: str) -> str:
    log = (workdir / f"{name}.log").read_text(errors="replace") if (workdir / f"{name}.log").exists() else ""
    keep = [line for line in log.splitlines()
            if any(w in line for w in ("ERROR: AddressSanitizer", "runtime error:", "SUMMARY:",
                                       "terminate called", "what():", "Aborted", "#0 ", "#1 ", "#2 ",
                                       "#3 ", "#4 ", "#5 "))]
    return "\n".join(keep[:30])


def binary_of(service: str) -> tuple[list, str] | None:
    """(argv prefix, which build) of the service: sanitized if built, else release under prlimit."""
    name = SERVICES[service][0]
    if (SAN / name).exists():
        return [SAN / name], "sanitized"
    if (RELEASE / name).exists() and shutil.which("prlimit"):
        return ["prlimit", f"--as={AS_LIMIT}", "--", RELEASE / name], "release+prlimit"
    return None


class Instance:
    def __init__(self, bus, service, tag, workdir):
        _, args, self.channels = SERVICES[service]
        argv0, self.build = binary_of(service)
        self.service = service
        self.name = f"{service}-{tag}"
        extra = []
        if service == "mls_map":
            extra = ["--set", f"checkpoint_dir={workdir}/ckpt-{tag}"]
        self.p = bus.spawn([*argv0, *args, *extra], self.name, env=SAN_ENV)
        self.bus = bus
        self.hb = bus.listen({"HEARTBEAT": heartbeat_t})

    def mine(self) -> list:
        with self.hb.cond:
            return [m for m in self.hb.messages["HEARTBEAT"] if m.pid == self.p.pid]

    def heartbeat(self, seen: int = 0, timeout: float = 8.0) -> heartbeat_t:
        """A heartbeat of this process newer than the first `seen` ones."""
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            mine = self.mine()
            if len(mine) > seen:
                return mine[-1]
            if self.p.poll() is not None:
                raise ProcessLookupError(f"{self.name} exited with {self.p.returncode}")
            time.sleep(0.05)
        raise TimeoutError(f"no heartbeat from {self.name} in {timeout} s")


def send(bus, channel, data, pace_s=0.002):
    bus.lcm().publish(channel, data)
    time.sleep(pace_s)


@pytest.mark.parametrize("service", list(SERVICES))
def test_service_survives_hostile_publishers(bus, service, tmp_path):
    if binary_of(service) is None:
        pytest.skip(f"{SERVICES[service][0]} not built (neither sanitized nor release)")
    findings = []
    total = 0
    for pi, phase in enumerate(PHASES):
        liar = Liar(seed=1000 * pi + zlib.crc32(service.encode()) % 1000)
        inst = Instance(bus, service, phase, tmp_path)
        try:
            first = inst.heartbeat(0, timeout=15.0)
        except (TimeoutError, ProcessLookupError) as e:
            pytest.fail(f"{service} did not start: {e}\n{bus.log_of(inst.p)[-2000:]}")
        before = rejected(counters(first))
        sent: list[tuple[str, bytes]] = []
        for channel, cls in inst.channels.items():
            for data in messages(liar, cls, phase, PER_CHANNEL):
                sent.append((channel, data))
                send(bus, channel, data)
                if inst.p.poll() is not None:
                    break
            if inst.p.poll() is not None:
                break
        total += len(sent)
        seen = len(inst.mine())
        time.sleep(1.0)
        alive = inst.p.poll() is None
        hb = None
        if alive:
            try:
                hb = inst.heartbeat(seen, timeout=4.0)
            except (TimeoutError, ProcessLookupError):
                alive = inst.p.poll() is None
        report = sanitizer_reports(bus.workdir, inst.name)
        metrics.record(f"fuzz.{service}.{phase}.inputs", len(sent), "count")
        if not alive or hb is None or report:
            culprit = pin_down(bus, service, sent[-20:], tmp_path, phase) if not alive else None
            text = (f"{service} ({inst.build}) [{phase}] "
                    + ('died (rc %s)' % inst.p.returncode if not alive
                       else 'stopped answering' if hb is None else 'sanitizer report')
                    + f" after {len(sent)} messages; "
                    + (f"culprit {culprit[0]} {culprit[1][:120].hex()} ({len(culprit[1])} bytes): {culprit[2]}"
                       if culprit else f"log: {report[-1500:] or bus.log_of(inst.p)[-800:]}"))
            findings.append(text)
            metrics.record(f"fuzz.{service}.{phase}.crashes", 1, "count")
            metrics.finding(f"{service}.{phase}", text)
        else:
            after = rejected(counters(hb))
            metrics.record(f"fuzz.{service}.{phase}.crashes", 0, "count")
            metrics.record(f"fuzz.{service}.{phase}.rejected", after - before, "count")
            if after <= before:
                findings.append(f"{service} [{phase}]: {len(sent)} hostile messages and no rejected-input "
                                f"counter went up ({counters(hb)})")
        bus.stop(inst.p)
    metrics.record(f"fuzz.{service}.inputs", total, "count")
    if findings:
        msg = "FINDING(S):\n" + "\n".join(findings)
        pytest.fail(msg)


def pin_down(bus, service, last: list[tuple[str, bytes]], tmp_path, phase):
    """Replays the last messages one at a time to fresh processes: (channel, bytes, summary) of the
    first one that kills the service, or None."""
    deadline = time.monotonic() + 15.0
    k = 0
    for attempt in range(3):
        if time.monotonic() > deadline or k >= len(last):
            return None
        inst = Instance(bus, service, f"{phase}-pin{attempt}", tmp_path)
        try:
            inst.heartbeat(0, timeout=15.0)
        except (TimeoutError, ProcessLookupError):
            return None
        while k < len(last):
            channel, data = last[k]
            k += 1
            bus.lcm().publish(channel, data)
            t = time.monotonic()
            while time.monotonic() - t < 0.25 and inst.p.poll() is None:
                time.sleep(0.02)
            if inst.p.poll() is not None:
                time.sleep(0.3)
                tail = " | ".join(bus.log_of(inst.p).strip().splitlines()[-3:])
                return channel, data, (sanitizer_reports(bus.workdir, inst.name)[-1200:] + " || log: " + tail[-600:])
        bus.stop(inst.p)
    return None


def first_count(cls):
    """The first int32 count field that sizes an array of cls (None when it has no arrays)."""
    for name, dims in zip(cls.__slots__, cls.__dimensions__):
        if dims and isinstance(dims[0], str):
            return dims[0]
    return None


def bomb(cls, value: int = 0x3FFFFFFF) -> bytes:
    """A tiny message whose first array count says `value` elements and whose arrays are empty:
    LCM's generated C++ decode() resizes the vector to `value` before it checks the buffer."""
    return lengths_disagree(cls, first_count(cls), value)


def rss_kb(pid: int) -> int:
    try:
        for line in open(f"/proc/{pid}/status"):
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


@pytest.mark.parametrize("service", list(SERVICES))
def test_service_tiny_message_huge_count(bus, service, tmp_path):
    """One ~100-byte message per subscribed channel whose array count is 2^30 - 1: the service must
    refuse it at once (no multi-second stall of its loop, no gigabyte allocation), count it, and
    keep its heartbeat.  Measures the longest heartbeat gap and the RSS peak."""
    if binary_of(service) is None:
        pytest.skip(f"{SERVICES[service][0]} not built (neither sanitized nor release)")
    findings = []
    for channel, cls in SERVICES[service][2].items():
        if first_count(cls) is None:
            continue
        inst = Instance(bus, service, f"bomb-{channel.lower()}", tmp_path)
        inst.heartbeat(0, timeout=15.0)
        seen = len(inst.mine())
        base = rss_kb(inst.p.pid)
        data = bomb(cls)
        t0 = time.monotonic()
        bus.lcm().publish(channel, data)
        peak, gap = base, None
        while time.monotonic() - t0 < 6.0 and inst.p.poll() is None:
            peak = max(peak, rss_kb(inst.p.pid))
            if len(inst.mine()) > seen + 1:          # two fresh heartbeats: the loop runs again
                gap = time.monotonic() - t0
                break
            time.sleep(0.02)
        alive = inst.p.poll() is None
        metrics.record(f"fuzz.{service}.bomb.{channel}.rss_peak", (peak - base) / 1024.0, "MiB")
        if not alive or gap is None or gap > 2.6 or peak - base > 100_000:
            what = ("died: " + sanitizer_reports(bus.workdir, inst.name)[-600:]) if not alive else \
                (f"loop stalled (no 2 heartbeats within {gap if gap else '>6'} s)"
                 if gap is None or gap > 2.6 else "") + \
                (f" RSS +{(peak - base) / 1024:.0f} MiB" if peak - base > 100_000 else "")
            text = (f"{service} ({inst.build}): {len(data)}-byte {cls.__name__} on {channel} with "
                    f"{first_count(cls)}=0x3FFFFFFF and empty arrays -> {what}; input {data.hex()}; "
                    f"cause: LCM-generated {cls.__name__}::_decodeNoHash resizes the vector before "
                    f"checking maxlen (build/cmake/lcmgen/tiltmap_lcm/{cls.__name__}.hpp)")
            findings.append(text)
            metrics.finding(f"{service}.bomb.{channel}", text)
            metrics.record(f"fuzz.{service}.bomb.{channel}.crashes", 0 if alive else 1, "count")
        bus.stop(inst.p)
    if findings:
        msg = "FINDING(S):\n" + "\n".join(findings)
        pytest.fail(msg)


def test_decoder_fuzz_driver(tmp_path):
    """tiltmap-fuzz-decoders (tests/reliability/fuzz_decoders.cc): every generated decode(), the
    snapshot codec and zlib under ASan/UBSan, mutated inputs, bounded time."""
    exe = SAN / "tiltmap-fuzz-decoders"
    if not exe.exists():
        why = f"{exe} not built (`make sanitize` builds it; `make test` does so first)"
        if os.environ.get("CI"):  # CI runs `make test`: a missing fuzzer there is a broken set-up
            pytest.fail(why)
        pytest.skip(why)
    seconds = float(os.environ.get("TILTMAP_FUZZ_DECODER_S", "15"))
    env = dict(os.environ, ASAN_OPTIONS="detect_leaks=0:allocator_may_return_null=1:max_allocation_size_mb=256",
               UBSAN_OPTIONS="print_stacktrace=1")
    r = subprocess.run([exe, "--seconds", str(seconds), "--log-dir", tmp_path], capture_output=True,
                       text=True, env=env, timeout=seconds + 120)
    figures = {}
    findings = []
    for line in r.stdout.splitlines():
        name, _, rest = line.partition(": ")
        if name.startswith("finding."):
            findings.append(f"{name}: {rest}")
            metrics.finding("decoders." + name[len("finding."):], rest)
        elif name.startswith("fuzz."):
            v = float(rest.split()[0])
            figures[name] = v
            metrics.record(name, v, "count")
    assert figures.get("fuzz.decoders.inputs", 0) > 1000, r.stdout[-2000:] + r.stderr[-2000:]
    bad = figures.get("fuzz.decoders.threw", 0) + figures.get("fuzz.decoders.crashes", 0) + \
        figures.get("fuzz.decoders.ub_reports", 0)
    if bad:
        msg = "FINDINGS in the decoders (an exception escaping decode() kills a service that " \
              "does not catch it; an ASan out-of-memory is a >256 MB allocation from a tiny " \
              "message):\n" + "\n".join(f[:400] for f in findings)
        pytest.fail(msg)
