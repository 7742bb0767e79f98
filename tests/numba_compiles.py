"""A pytest plug-in that tells which tests compile numba code, and at what CPU cost.

``python -m pytest -p tests.numba_compiles -m "not slow"`` prints, after the
run, every test during which numba compiled a function: the thread CPU time
of its compiles [s] and the functions compiled at the top (a function
compiled inside another one's compilation counts towards the outer one).
numba announces a compilation (its ``numba:compile`` event) only when it
compiles: a function loaded from the on-disk cache is not listed.  Run it
from a fresh clone (or after deleting the ``*.nbi``/``*.nbc`` files) to see
what the cold fast set compiles and which test pays for it
(docs/testing.md, "The slow marker").  The first test that calls a function
pays for its compilation; mark that test ``slow`` and the next caller pays.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import pytest
from numba.core import event

MIN_REPORTED_S = 0.2
"""Tests that compiled for less CPU time than this [s] are left out of the summary."""


@dataclass
class _Compiles:
    """The compiles of one test: CPU time [s] and the top-level functions with theirs."""

    cpu_s: float = 0.0
    functions: list[tuple[str, float]] = field(default_factory=list)


class _Listener(event.Listener):
    """Accumulates the thread CPU time of top-level compiles under the current test's id."""

    def __init__(self) -> None:
        self.current = "(collection)"
        self.by_test: dict[str, _Compiles] = {}
        self._started: list[float] = []

    def on_start(self, ev: event.Event) -> None:
        self._started.append(time.thread_time())

    def on_end(self, ev: event.Event) -> None:
        spent = time.thread_time() - self._started.pop()
        if self._started:  # compiled inside another function's compilation
            return
        func = ev.data["dispatcher"].py_func
        record = self.by_test.setdefault(self.current, _Compiles())
        record.cpu_s += spent
        record.functions.append((f"{func.__module__}.{func.__qualname__}", spent))


_LISTENER = _Listener()


def pytest_configure(config: pytest.Config) -> None:
    """Listen to numba's compile events for the whole session."""
    event.register("numba:compile", _LISTENER)


def pytest_unconfigure(config: pytest.Config) -> None:
    """Stop listening."""
    event.unregister("numba:compile", _LISTENER)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Any:
    """Attribute compiles during a test (its fixtures' set-up included) to that test."""
    _LISTENER.current = item.nodeid
    try:
        return (yield)
    finally:
        _LISTENER.current = "(between tests)"


def pytest_terminal_summary(terminalreporter: Any) -> None:
    """Print the tests that compiled, costliest first, with the functions they compiled."""
    rows = sorted(_LISTENER.by_test.items(), key=lambda kv: -kv[1].cpu_s)
    total = sum(r.cpu_s for _, r in rows)
    terminalreporter.section(f"numba compiles: {total:.1f} s of CPU in all")
    for nodeid, record in rows:
        if record.cpu_s < MIN_REPORTED_S:
            break
        terminalreporter.write_line(f"{record.cpu_s:7.2f} s  {nodeid}")
        for name, spent in sorted(record.functions, key=lambda f: -f[1]):
            if spent >= MIN_REPORTED_S:
                terminalreporter.write_line(f"{'':12}{spent:6.2f} s  {name}")
