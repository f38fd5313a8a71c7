"""Headless Chromium driven over the DevTools protocol (our own WebSocket client, no extra
dependency): open a page, wait for a JavaScript condition, evaluate, take a screenshot.

Used by the viewer's browser test and to make the README's pictures:
    python tools/viewer/headless.py http://127.0.0.1:8080/ out.png --until 'document.title.startsWith("rendered")'
"""
from __future__ import annotations

import argparse
import base64
import itertools
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tiltmap import websocket as ws  # noqa: E402

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--disable-default-apps", "--disable-extensions", "--mute-audio",
                  "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                  "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0"]


class BrowserError(RuntimeError):
    pass


def find_chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


class Browser:
    def __init__(self, width: int = 1200, height: int = 800, timeout: float = 30.0):
        exe = find_chromium()
        if exe is None:
            raise BrowserError("no chromium found (apt-get install chromium)")
        self.profile = tempfile.mkdtemp(prefix="tiltmap-chromium-")
        self.proc = subprocess.Popen(
            [exe, *CHROMIUM_FLAGS, f"--user-data-dir={self.profile}", f"--window-size={width},{height}",
             "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
        self.width, self.height = width, height
        self.ids = itertools.count(1)
        self.console: list[str] = []
        deadline = time.monotonic() + timeout
        url = None
        self._stderr = b""
        os.set_blocking(self.proc.stderr.fileno(), False)
        while time.monotonic() < deadline and url is None:
            chunk = self.proc.stderr.read() or b""
            self._stderr += chunk
            m = re.search(rb"DevTools listening on (ws://[^\s]+)", self._stderr)
            if m:
                url = m.group(1).decode()
            elif self.proc.poll() is not None:
                raise BrowserError("chromium exited: " + self._stderr.decode(errors="replace")[-2000:])
            else:
                time.sleep(0.05)
        if url is None:
            self.close()
            raise BrowserError("chromium did not open its DevTools port")
        m = re.match(r"ws://([^:/]+):(\d+)(/.*)", url)
        self.conn = ws.connect(m.group(1), int(m.group(2)), m.group(3), timeout=timeout)
        target = self.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        self.session = self.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        self.call("Page.enable", session=True)
        self.call("Runtime.enable", session=True)
        self.call("Emulation.setDeviceMetricsOverride",
                  {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False}, session=True)

    def call(self, method: str, params: dict | None = None, session: bool = False, timeout: float = 30.0):
        mid = next(self.ids)
        msg = {"id": mid, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = self.session
        self.conn.send_text(json.dumps(msg))
        self.conn.sock.settimeout(timeout)
        while True:
            _, data = self.conn.recv_message()
            reply = json.loads(data)
            if reply.get("method") == "Runtime.consoleAPICalled":
                args = reply["params"].get("args", [])
                self.console.append(" ".join(str(a.get("value", a.get("description", ""))) for a in args))
            elif reply.get("method") == "Runtime.exceptionThrown":
                d = reply["params"]["exceptionDetails"]
                self.console.append("exception: " + str(d.get("exception", {}).get("description", d.get("text"))))
            if reply.get("id") == mid:
                if "error" in reply:
                    raise BrowserError(f"{method}: {reply['error']}")
                return reply.get("result", {})

    def navigate(self, url: str, timeout: float = 30.0) -> None:
        """Opens url and waits until its document has loaded."""
        self.call("Page.navigate", {"url": url}, session=True)
        self.wait_for(f"location.href === {json.dumps(url)} && document.readyState === 'complete'", timeout)

    def evaluate(self, expression: str):
        r = self.call("Runtime.evaluate", {"expression": expression, "returnByValue": True}, session=True)
        if "exceptionDetails" in r:
            raise BrowserError(f"evaluate {expression!r}: {r['exceptionDetails'].get('text')}")
        return r.get("result", {}).get("value")

    def wait_for(self, expression: str, timeout: float = 30.0, poll: float = 0.2):
        deadline = time.monotonic() + timeout
        last_error = None
        while True:
            try:
                value = self.evaluate(expression)
                if value:
                    return value
            except BrowserError as e:      # e.g. the page is still loading: not yet
                last_error = e
            if time.monotonic() > deadline:
                raise BrowserError(f"timed out waiting for {expression!r} ({last_error}); "
                                   f"console: {self.console[-10:]}")
            time.sleep(poll)

    def screenshot(self, path: str | Path) -> Path:
        r = self.call("Page.captureScreenshot", {"format": "png"}, session=True)
        path = Path(path)
        path.write_bytes(base64.b64decode(r["data"]))
        return path

    def click(self, x: int, y: int) -> None:
        for kind in ("mousePressed", "mouseReleased"):
            self.call("Input.dispatchMouseEvent", {"type": kind, "x": x, "y": y, "button": "left",
                                                   "clickCount": 1}, session=True)

    def close(self) -> None:
        try:
            self.conn.close()
        except Exception:  # noqa: BLE001 - closing anyway
            pass
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, 15)
                self.proc.wait(5)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                try:
                    os.killpg(self.proc.pid, 9)
                except ProcessLookupError:
                    pass
        shutil.rmtree(self.profile, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("url")
    ap.add_argument("out")
    ap.add_argument("--until", default="document.title.startsWith('rendered')")
    ap.add_argument("--timeout", type=float, default=30.0)
    ap.add_argument("--size", default="1200x800")
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    with Browser(w, h) as b:
        b.navigate(args.url)
        b.wait_for(args.until, args.timeout)
        time.sleep(0.3)
        b.screenshot(args.out)
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
