"""The one LCM bus fixture for every test (see tiltmap.testbus)."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from tiltmap import paths
from tiltmap.testbus import Bus


def pytest_addoption(parser):
    parser.addoption("--soak-minutes", type=float, default=3.0,
                     help="length of the soak test (make test: 3, make soak: 30)")
    parser.addoption("--rooms", type=int, default=5,
                     help="random rooms (seeds 0..N-1) mapped and judged by tests/test_random_rooms.py "
                          "(make test: 5)")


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
