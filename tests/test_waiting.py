"""The waiting helpers every loopback test uses (tests/waiting.py): bounded, and they say what
they waited for."""

from __future__ import annotations

import pytest

from tests.waiting import eventually, holds, wait_until


def calls_until(n: int, value: object = "ready"):
    """A predicate that is falsy for its first ``n - 1`` calls, then ``value``; counts its calls."""
    seen = [0]

    def pred() -> object:
        seen[0] += 1
        return value if seen[0] >= n else None

    return pred, seen


def test_wait_until_returns_the_first_truthy_result_without_calling_again() -> None:
    pred, seen = calls_until(3, value=[7])
    assert wait_until(pred, 5.0, poll_s=0.001) == [7]
    assert seen == [3]


def test_wait_until_fails_naming_what_it_waited_for() -> None:
    with pytest.raises(AssertionError, match=r"not within 0.05 s: the vehicle's heartbeat \(last: None\)"):
        wait_until(lambda: None, 0.05, "the vehicle's heartbeat", poll_s=0.01)
    with pytest.raises(AssertionError, match=r"lambda: 0 > 1"):  # no name given: the lambda's source
        wait_until(lambda: 0 > 1, 0.05, poll_s=0.01)


def test_eventually_gives_the_last_falsy_result_instead_of_failing() -> None:
    assert eventually(lambda: [], 0.05, poll_s=0.01) == []
    pred, _seen = calls_until(2)
    assert eventually(pred, 5.0, poll_s=0.001) == "ready"


def test_holds_fails_at_the_first_falsy_result() -> None:
    results = iter([True, True, 0, True])
    with pytest.raises(AssertionError, match=r"stopped holding within 5.0 s: no refusal \(got: 0\)"):
        holds(lambda: next(results), 5.0, "no refusal", poll_s=0.001)
    assert next(results) is True  # it stopped at the falsy one, not at the end of the window
    holds(lambda: True, 0.05, poll_s=0.01)
