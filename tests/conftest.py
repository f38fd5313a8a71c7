"""The one LCM bus fixture for every test (see tiltmap.testbus)."""
from __future__ import annotations

import faulthandler
import os
import sys
import threading
import traceback
from pathlib import Path

import pytest

from tiltmap import paths
from tiltmap.testbus import Bus


def pytest_addoption(parser):
    parser.addoption("--soak-minutes", type=float, default=3.0,
                     help="length of the soak test (make test: 3, make soak: 30)")
    parser.addoption("--rooms", type=int, default=5,
                     help="random rooms (seeds 0..N-1) mapped and judged by tests/system/test_random_rooms.py "
                          "(make test: 5)")


# --------------------------------------------------------------------------- a hang ends the run
# pytest-timeout's thread cannot fire while a C call holds the GIL (an LCM object destroyed in the
# wrong thread joins LCM's receive thread with the GIL held: the whole run stopped there, once for
# an hour).  faulthandler's watchdog is C code: past the test's timeout and a margin it prints every
# thread's stack and ends the process (under xdist, the worker; the run goes on without it).
WATCHDOG_MARGIN_S = float(os.environ.get("TILTMAP_WATCHDOG_MARGIN_S", "120"))


def _test_timeout(item) -> float:
    marker = item.get_closest_marker("timeout")
    if marker and marker.args:
        return float(marker.args[0])
    return float(item.config.getini("timeout") or 300)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item, nextitem):
    faulthandler.dump_traceback_later(_test_timeout(item) + WATCHDOG_MARGIN_S, exit=True, file=sys.stderr)
    try:
        return (yield)
    finally:
        faulthandler.cancel_dump_traceback_later()


@pytest.hookimpl(trylast=True)     # after pytest's own thread-exception plugin has set its hook
def pytest_configure(config):
    # A thread that dies with an exception: its frames' locals are released in that thread, before
    # pytest keeps the exception to report it (and drops it later in the main thread).
    reporting_hook = threading.excepthook

    def release_locals_then_report(args):
        try:
            reporting_hook(args)
        finally:
            if args.exc_traceback is not None:
                traceback.clear_frames(args.exc_traceback)

    threading.excepthook = release_locals_then_report


# ----------------------------------------------------------------------- longest files first
# Under `--dist loadfile` a file runs on one worker; starting the longest ones first keeps a long
# file from starting last and running alone at the end (measured with --durations, seconds).
LONGEST_FIRST = ["test_soak.py", "test_random_rooms.py", "test_reachability.py", "test_calibrate.py",
                 "test_reliability_crashes.py", "test_laser_driver.py",
                 "test_stage_swap.py", "test_run_e2e.py", "test_ptu_driver.py", "test_sync_accuracy.py",
                 "test_import_real.py", "test_mls_accuracy.py", "test_stage_replay.py", "test_nav_mrpt.py",
                 "test_probe.py", "test_multihost.py", "test_viewer_browser.py", "test_projection_accuracy.py"]


def pytest_collection_modifyitems(session, config, items):
    rank = {name: k for k, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))   # stable: file order kept otherwise


@pytest.fixture
def bus(tmp_path):
    """A private LCM bus URL (own port, ttl=0, inside the suite's network namespace) and a
    process launcher on it that always cleans up."""
    b = Bus(tmp_path / "bus")
    yield b
    b.close()


@pytest.fixture(scope="session")
def repo() -> Path:
    return paths.REPO


@pytest.fixture(scope="session")
def scenes() -> Path:
    return paths.SCENES


def pytest_report_header(config):
    isolated = os.environ.get("TILTMAP_NETNS") == "1"
    return f"tiltmap: LCM bus {'in a private network namespace' if isolated else 'NOT isolated (ttl=0, own ports)'}"
