"""The viewer as a person meets it: `tiltmap view` on a replayed log (and on the live bus), the page
loaded in headless Chromium, a screenshot judged by its pixels (blocks in both colours, the nav
grid), a click on a block, the colour-by-plane toggle and a stale service greyed."""
from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tools" / "viewer"))
sys.path.insert(0, str(REPO / "tests" / "data"))
import headless  # noqa: E402
import viewer_synth as vs  # noqa: E402

from tiltmap import lcmlog  # noqa: E402
from tiltmap.png import read_png  # noqa: E402
from tiltmap.snapshot import decode_snapshot, encode_snapshot  # noqa: E402
from tiltmap_lcm import mls_snapshot_t, plane_list_t  # noqa: E402

LOG = REPO / "tests" / "data" / "viewer_office.lcmlog"
PANEL_W = 340        # the panel's width at the left; the map is judged right of it

# Without chromium (make setup installs it) the test is skipped on a developer's machine, never in CI.
pytestmark = pytest.mark.skipif(headless.find_chromium() is None and not os.environ.get("CI"),
                                reason="needs Debian's chromium (make setup)")


@pytest.fixture(scope="module", autouse=True)
def viewer_libraries():
    """three.js in tools/viewer/node_modules: setup.sh is idempotent and quick when it is there."""
    r = subprocess.run([str(REPO / "tools/viewer/setup.sh")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, "tools/viewer/setup.sh failed: " + r.stderr[-2000:]


def classify(img):
    r, g, b = (img[..., k].astype(int) for k in range(3))
    return {
        "red": (r > 110) & (r > 2 * g) & (r > 2 * b),
        "blue": (b > 110) & (b > 1.6 * r) & (b > 1.3 * g),
        "green": (g > 110) & (g > 1.3 * r) & (g > 1.15 * b),      # free cells of the grid
        "dark": (r < 80) & (g < 80) & (b < 80),                   # obstacle cells (and edges)
    }


def start_view(bus, *args):
    p = bus.spawn([REPO / "tiltmap", "view", "--port", "0", *args], "view")
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        m = re.search(r"http://127\.0\.0\.1:(\d+)/", bus.log_of(p))
        if m:
            return p, int(m.group(1))
        assert p.poll() is None, bus.log_of(p)
        time.sleep(0.05)
    raise AssertionError("tiltmap view printed no URL: " + bus.log_of(p))


def listening_addresses(port: int) -> set[str]:
    """Local addresses of LISTEN sockets on `port` (/proc/net/tcp and tcp6)."""
    out = set()
    for name in ("tcp", "tcp6"):
        for line in Path(f"/proc/net/{name}").read_text().splitlines()[1:]:
            local, _, st = line.split()[1], line.split()[2], line.split()[3]
            addr, p = local.split(":")
            if int(p, 16) == port and st == "0A":
                out.add(addr)
    return out


@pytest.fixture(scope="module")
def browser():
    b = headless.Browser(1200, 800)
    yield b
    b.close()


def test_replayed_log_renders_blocks_in_both_colours_and_the_grid(bus, browser, tmp_path):
    final = decode_snapshot(lcmlog.decode_all(LOG, "MLS_SNAPSHOT", mls_snapshot_t)[-1])
    view, port = start_view(bus, "--log", LOG, "--speed", "8")
    assert listening_addresses(port) == {"0100007F"}        # 127.0.0.1 only
    browser.navigate(f"http://127.0.0.1:{port}/")
    title = browser.wait_for(f"document.title === 'rendered {final.nblocks} blocks and grid' && document.title", 40)
    assert title
    browser.wait_for("document.getElementById('progresstext').textContent.startsWith('100%')", 10)
    time.sleep(0.3)
    shot = read_png(browser.screenshot(tmp_path / "view.png"))
    assert shot.shape[:2] == (800, 1200)
    c = {k: v[:, PANEL_W:].sum() for k, v in classify(shot[:, :, :3]).items()}
    assert c["red"] > 3000, c          # walls (vertical)
    assert c["blue"] > 3000, c         # horizontal patches
    assert c["green"] > 20000, c       # free cells of the nav grid over the floor
    assert c["dark"] > 300, c          # obstacle cells
    # the panel: sweep done, the map's numbers, six services all fresh
    text = browser.evaluate("document.getElementById('panel').innerText")
    assert "sweep 1: done" in text and f"{final.nblocks} blocks" in text and "4 planes" in text
    rows = browser.evaluate("[...document.querySelectorAll('#services tbody tr')]"
                            ".map(r => r.className + ':' + r.cells[1].textContent)")
    assert sorted(rows) == [":ready"] * 6
    # the robot where the log put it, the laser at the sweep's last tilt (15°), drawn in magenta
    pose_tilt = browser.evaluate("[tiltmapViewer.pose.x, tiltmapViewer.pose.y, tiltmapViewer.ptu.tilt]")
    assert pose_tilt == pytest.approx([2.0, 3.0, np.radians(15.0)], abs=1e-6)
    r, g, b = (shot[:, PANEL_W:, k].astype(int) for k in range(3))
    magenta = (r > 180) & (g < 90) & (b > 100) & (b < 180)
    assert magenta.sum() > 30, magenta.sum()
    errors = [m for m in browser.console if "exception" in m or "Error" in m]
    assert not errors, errors

    # click on red pixels (away from the panel): the block under the cursor is a vertical one,
    # and the numbers shown are that block's
    red = classify(shot[:, :, :3])["red"]
    red[:, :PANEL_W] = False
    core = red.copy()
    for dy in (-2, 2):
        core &= np.roll(red, dy, axis=0)
    for dx in (-2, 2):
        core &= np.roll(red, dx, axis=1)
    ys, xs = np.nonzero(core)
    pick_at = np.random.default_rng(0).choice(len(ys), size=min(6, len(ys)), replace=False)
    vertical = 0
    for k in pick_at:
        browser.click(int(xs[k]), int(ys[k]))
        info = browser.wait_for("window.tiltmapViewer.picked && window.tiltmapViewer.picked", 5)
        b = info["block"]
        assert info["x"] == pytest.approx(final.x[b], abs=1e-4)
        assert info["z"] == pytest.approx(final.z[b], abs=1e-4)
        assert info["cell"] == [final.cell_i[b], final.cell_j[b]]
        vertical += info["kind"] == "vertical" and final.kind[b] == 1
        browser.evaluate("window.tiltmapViewer.picked = null")
    assert vertical >= len(pick_at) - 1, vertical
    assert "block" in browser.evaluate("document.getElementById('pick').textContent")

    # colour by plane: the plane colours replace red and blue
    browser.evaluate("document.querySelector('input[name=colour][value=plane]').click()")
    time.sleep(0.5)
    by_plane = read_png(browser.screenshot(tmp_path / "planes.png"))[:, PANEL_W:, :3]
    cp = {k: v.sum() for k, v in classify(by_plane).items()}
    assert cp["red"] < 0.2 * c["red"], (cp, c)
    planes = lcmlog.decode_all(LOG, "PLANES", plane_list_t)[-1]
    legend = browser.evaluate("document.getElementById('legend').innerText")
    for p in planes.planes:
        assert f"{p.id} {['other', 'floor', 'ceiling', 'wall', 'table'][p.label]}" in legend
    bus.stop(view)
    assert "page_rendered_blocks=%d" % final.nblocks in bus.log_of(view)


def test_live_bus_shows_the_map_and_greys_a_silent_service(bus, browser, tmp_path):
    view, port = start_view(bus)
    browser.navigate(f"http://127.0.0.1:{port}/")
    browser.wait_for("document.getElementById('source').textContent === 'live bus'", 20)
    scene, scans = vs.office_sweep_points(3.0)
    body = vs.blocks_from_points(np.concatenate([s["points"] for s in scans]))
    env = mls_snapshot_t()
    env.seq, env.sweep_id, env.points_inserted = 1, 1, 1000
    now = lambda: int(time.time() * 1e6)  # noqa: E731
    bus.publish("HEARTBEAT", vs.heartbeat("sync", now(), 1))          # then silent
    bus.publish("MLS_SNAPSHOT", encode_snapshot(body, env))
    bus.publish("NAV_GRID", vs.synth_grid(body, 1.0, 1))
    deadline = time.monotonic() + 4.5
    while time.monotonic() < deadline:                                 # mls_map keeps beating
        bus.publish("HEARTBEAT", vs.heartbeat("mls_map", now(), 2))
        time.sleep(0.5)
    browser.wait_for(f"document.title === 'rendered {body.nblocks} blocks and grid'", 20)
    rows = browser.evaluate("[...document.querySelectorAll('#services tbody tr')]"
                            ".map(r => r.cells[0].textContent + ':' + r.className)")
    assert sorted(rows) == ["mls_map:", "sync:stale"], rows
    time.sleep(0.3)
    shot = read_png(browser.screenshot(tmp_path / "live.png"))[:, PANEL_W:, :3]
    c = {k: v.sum() for k, v in classify(shot).items()}
    assert c["red"] > 1000 and c["blue"] > 1000 and c["green"] > 10000, c
