"""Several hosts: the service set split over three network namespaces joined by a bridge
(tools/hosts/netns-up): devsim + drivers on h1, sync + mls_map on h2, planes + projection2d + nav on
h3, each started by its own supervisor with its own file (tools/services.host-K.toml), LCM
multicast with ttl=1 between them.  An observer on h3 sweeps; the map must be the one-host map.

All of it inside this test run's private network namespace (tools/netns-run): the bridge, the
veths and the 10.99.0.x addresses exist only there, and everything is removed at the end."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "reliability"))
import metrics  # noqa: E402
import pipeline_harness as H  # noqa: E402

from tiltmap.testbus import fresh_url  # noqa: E402
from tiltmap_lcm import sweep_status_t  # noqa: E402

REPO = H.REPO
HOSTS = REPO / "tools" / "hosts"

pytestmark = [
    pytest.mark.skipif(os.environ.get("TILTMAP_NETNS") != "1",
                       reason="needs the private network namespace of tools/netns-run"),
    pytest.mark.skipif(os.geteuid() != 0 or not shutil.which("ip"), reason="needs root and iproute2"),
    pytest.mark.skipif(bool(H.missing_stages()), reason=f"stages missing: {H.missing_stages()}"),
]


@pytest.fixture
def hosts():
    prefix = f"tm{os.getpid() % 100000}"
    subprocess.run([HOSTS / "netns-down", prefix], capture_output=True)
    r = subprocess.run([HOSTS / "netns-up", prefix], capture_output=True, text=True)
    if r.returncode != 0:
        subprocess.run([HOSTS / "netns-down", prefix], capture_output=True)
        pytest.skip(f"cannot make network namespaces here: {r.stderr.strip()}")
    try:
        yield prefix
    finally:
        subprocess.run([HOSTS / "netns-down", prefix], capture_output=True)
        left = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        assert prefix not in left, f"namespaces left behind: {left}"


def _vars():
    v = H.scene_vars(H.OFFICE)
    return [f"--var={k}={val}" for k, val in v.items()] + ["--var=noise_scale=0", "--var=seed=1"]


def test_three_hosts_same_map_as_one(hosts, bus, tmp_path):
    prefix = hosts
    url = fresh_url().replace("ttl=0", "ttl=1")
    procs = []
    try:
        for k in (1, 2, 3):
            log = open(tmp_path / f"host{k}.log", "wb")
            procs.append(subprocess.Popen([HOSTS / "run-host", prefix, str(k), url, tmp_path / f"h{k}", *_vars()],
                                          stdout=log, stderr=subprocess.STDOUT, start_new_session=True))
        out = tmp_path / "observer.json"
        t0 = time.monotonic()
        obs = subprocess.run(["ip", "netns", "exec", f"{prefix}-h3", sys.executable,
                              REPO / "tests" / "reliability" / "observer.py", url, out],
                             capture_output=True, text=True, timeout=200)
        metrics.record("multihost.observer_s", round(time.monotonic() - t0, 1), "s")
        result = json.loads(out.read_text()) if out.exists() else {}
        logs = "\n".join(f"--- host{k}:\n" + (tmp_path / f"host{k}.log").read_text(errors="replace")[-1500:]
                         for k in (1, 2, 3))
        assert result, obs.stderr[-2000:] + logs
        assert not result["missing"], f"heartbeats not heard on h3 from {result['missing']}\n{logs}"
        assert result["state"] == sweep_status_t.DONE, f"{result.get('state')}\n{logs}"
        assert result["grid"] and result["planes"], result
        multi = {tuple(c) for c in result["cells"]}
    finally:
        for p in procs:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)

    # the same sweep on one host
    one = H.ServiceSet(bus.url, tmp_path / "one")
    try:
        one.start()
        st = one.sweep(timeout=60.0)
        assert st is not None and st.state == sweep_status_t.DONE
        single = H.cells(one.snapshot())
    finally:
        one.stop()
    coverage, precision = H.compare(multi, single)
    c1, p1 = H.compare(multi, single, r=1)
    metrics.record("multihost.map_coverage_1cell", round(c1, 4), "fraction")
    metrics.record("multihost.map_precision_1cell", round(p1, 4), "fraction")
    metrics.record("multihost.cells", len(multi), "count")
    metrics.record("multihost.map_coverage", round(coverage, 4), "fraction")
    metrics.record("multihost.map_precision", round(precision, 4), "fraction")
    assert len(multi) > 1000
    assert coverage > 0.97 and precision > 0.97, (coverage, precision, c1, p1, len(multi), len(single))
