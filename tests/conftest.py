"""Suite-wide hooks: the tests run on both cores (pytest-xdist, README's test line), and the ones
marked ``exclusive`` (wall-clock timing: real-time flights, link-loss timeouts, "never blocks"
bounds) run alone.

Why a lock and not xdist groups: a group only keeps tests on one worker, while a real-time flight
must not share the CPU with another worker's lockstep flight (a lockstep pair takes a whole core;
on a loaded 2-core machine a real-time flight's late periods and tilt grow, see README
"Reliability"). Every test holds a shared lock on one file for its whole run protocol (fixture
setup and teardown included); an exclusive test holds it exclusively. A turnstile lock taken
before it keeps a waiting exclusive test from being starved by the other worker's stream of
shared holders. Without xdist there is one process and nothing to lock.

The exclusive tests are collected last (a stable sort): scattered among the others, each one
waited for whatever long flight the other worker had just started, and the suite lost minutes
to a worker idling behind the lock.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

# Campaign flights in Python unless a test asks for the compiled loop (tests/unit/test_cosim_compiled.py,
# the replay test): a cold numba cache costs each compiling process tens of seconds (docs/campaigns.md).
# Set here, so the campaign subprocesses and their Dask workers inherit it.
os.environ.setdefault("MARSCOAX_JIT", "0")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "exclusive: wall-clock timing; never runs beside another test")


def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config,
                                  items: list[pytest.Item]) -> None:
    items.sort(key=lambda item: item.get_closest_marker("exclusive") is not None)


@contextmanager
def _cpu_share(exclusive: bool) -> Iterator[None]:
    run = os.environ.get("PYTEST_XDIST_TESTRUNUID")
    if run is None:
        yield
        return
    base = Path(tempfile.gettempdir()) / f"marscoax-tests-{run}"
    with open(f"{base}.turnstile", "a+") as turnstile, open(f"{base}.cpu", "a+") as cpu:
        fcntl.flock(turnstile, fcntl.LOCK_EX)
        try:
            fcntl.flock(cpu, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        finally:
            fcntl.flock(turnstile, fcntl.LOCK_UN)
        try:
            yield
        finally:
            fcntl.flock(cpu, fcntl.LOCK_UN)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    with _cpu_share(item.get_closest_marker("exclusive") is not None):
        yield
