"""tiltmap.stopflag: a loop stops on SIGTERM/SIGINT promptly, and the handler takes no lock (the
supervisor once hung on SIGTERM: its handler called Event.set() while the main thread was inside
that event's wait(), holding its lock)."""
from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time

import pytest

from tiltmap import paths

LOOP = textwrap.dedent("""
    import sys, threading
    sys.path.insert(0, sys.argv[1])
    from tiltmap.stopflag import StopFlag
    woken = []
    stop = StopFlag(on_signal=lambda: woken.append(1))
    busy = threading.Event()   # other threads taking locks meanwhile do not matter
    threading.Thread(target=lambda: [busy.wait(0.001) for _ in iter(int, 1)], daemon=True).start()
    print("ready", flush=True)
    while not stop.sleep(0.2):
        pass
    print(stop.signum, len(woken), flush=True)
""")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_loop_on_a_stop_flag_ends_promptly_on_a_signal(tmp_path, sig):
    script = tmp_path / "loop.py"
    script.write_text(LOOP)
    p = subprocess.Popen([sys.executable, str(script), str(paths.REPO / "tools")], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "ready"
        time.sleep(0.3)
        t0 = time.monotonic()
        p.send_signal(sig)
        out, _ = p.communicate(timeout=5)
        assert time.monotonic() - t0 < 1.0
        assert p.returncode == 0
        assert out.split() == [str(int(sig)), "1"]
    finally:
        p.kill()
