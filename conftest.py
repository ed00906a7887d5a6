"""The test suite under pytest-xdist (``-n 2``): tests that run services on the clock have the machine to
themselves; the others share it.

A test that starts processes and watches them in real time (a stack, a viewer in a browser, a CAN bridge
with its watchdogs) must not find the other core busy with a closed-loop matrix: its timing is what it
checks. So every test takes a lock shared by the two workers: the *exclusive* ones (marker ``exclusive``, and
every test in a module that runs processes or sessions on the clock: it mentions ``subprocess``, ``zenoh``,
``uarr.deploy``, ``serve_async`` or ``time.sleep``) take it exclusively, the others shared. A turnstile in front
of it keeps a waiting exclusive test from being starved by the other worker's stream of shared ones.
Without xdist the locks are not taken.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

_CLOCKED = re.compile(r"\bsubprocess\b|\bzenoh\b|uarr\.deploy|serve_async|time\.sleep")
_classified: dict[str, bool] = {}


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "exclusive: runs alone under xdist (it watches processes in real time)")


def _exclusive(item: pytest.Item) -> bool:
    if item.get_closest_marker("exclusive") is not None:
        return True
    path = str(item.path)
    if path not in _classified:
        _classified[path] = bool(_CLOCKED.search(Path(path).read_text(errors="replace")))
    return _classified[path]


@contextlib.contextmanager
def _machine_share(item: pytest.Item) -> Iterator[None]:
    run = os.environ.get("PYTEST_XDIST_TESTRUNUID")
    if not run:
        yield
        return
    base = Path(tempfile.gettempdir()) / f"uarr-tests-{run}"
    with open(f"{base}.turnstile", "a+") as turnstile, open(f"{base}.lock", "a+") as lock:
        fcntl.flock(turnstile, fcntl.LOCK_EX)
        try:
            fcntl.flock(lock, fcntl.LOCK_EX if _exclusive(item) else fcntl.LOCK_SH)
        finally:
            fcntl.flock(turnstile, fcntl.LOCK_UN)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    """Around the whole protocol of a test: its setup (a module's fixture that runs a stack or a matrix of
    closed-loop runs is set up in its first test's), call and teardown."""
    with _machine_share(item):
        yield
