"""Waiting in tests: on a condition (bounded), never on a clock.

The rule (tests/test_code_checks.py holds it): no test sleeps to let something happen. It waits
for the thing itself with :func:`wait_until`, which fails naming what it waited for; it checks
that something does *not* happen with :func:`holds` over a window tied to the component's own
timeout; and a peer that must send at a rate (a simulated camera, a flood) paces itself with
:func:`pace`, the one place here that sleeps.
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")

POLL_S = 0.02


def describe(pred: Callable[..., object], what: str | None = None) -> str:
    """``what``, or else the predicate's source line (a lambda's names the condition)."""
    if what:
        return what
    try:
        return inspect.getsource(pred).strip()  # a lambda: its line names the condition
    except (OSError, TypeError):
        return repr(pred)


def wait_until(pred: Callable[[], T], timeout_s: float, what: str | None = None, poll_s: float = POLL_S) -> T:
    """``pred()``'s first truthy result within ``timeout_s``; AssertionError naming ``what`` otherwise."""
    end = time.monotonic() + timeout_s
    while True:
        got = pred()
        if got:
            return got
        if time.monotonic() >= end:
            raise AssertionError(f"not within {timeout_s} s: {describe(pred, what)} (last: {got!r})")
        pace(poll_s)


def eventually(pred: Callable[[], T], timeout_s: float, poll_s: float = POLL_S) -> T:
    """``pred()``'s first truthy result within ``timeout_s``, else its last (falsy) one: for a
    wait whose caller asserts on the result with a message that says more than a timeout."""
    try:
        return wait_until(pred, timeout_s, poll_s=poll_s)
    except AssertionError:
        return pred()


def holds(pred: Callable[[], object], window_s: float, what: str | None = None, poll_s: float = POLL_S) -> None:
    """``pred()`` stays truthy for the whole ``window_s`` (AssertionError at the first time it is not).

    For "X does not happen within the component's timeout" and "the counter reached N and stays".
    """
    end = time.monotonic() + window_s
    while True:
        got = pred()
        if not got:
            raise AssertionError(f"stopped holding within {window_s} s: {describe(pred, what)} (got: {got!r})")
        if time.monotonic() >= end:
            return
        pace(poll_s)


def pace(period_s: float) -> None:
    """Wait ``period_s``: only for a peer that must act at a rate, or between polls above."""
    time.sleep(period_s)
