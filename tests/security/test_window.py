"""ReplayWindow against a model: every counter at most once, none older than the window."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from wmds.security import ReplayWindow, SenderWindows


@given(st.integers(1, 80), st.lists(st.integers(1, 400), max_size=300))
def test_window_matches_a_model(size: int, counters: list[int]) -> None:
    window = ReplayWindow(size)
    seen: set[int] = set()
    top = 0
    for counter in counters:
        expected_ok = counter not in seen and counter > top - size
        assert (window.check(counter) is None) == expected_ok
        if expected_ok:
            window.accept(counter)
            seen.add(counter)
            top = max(top, counter)
        assert window.top == top


def test_reasons_and_large_jumps() -> None:
    window = ReplayWindow(1024)
    window.accept(5)
    assert window.check(5) == "seen"
    window.accept(2**64 - 1)  # a jump far beyond the window clears it
    assert window.check(5) == "too old"
    assert window.check(2**64 - 1) == "seen"
    assert window.check(2**64 - 1024) is None
    assert window.check(2**64 - 1025) == "too old"


def test_sender_windows_evict_least_recently_seen() -> None:
    windows = SenderWindows(16, max_senders=2)
    windows.accept("a", 1)
    windows.accept("b", 1)
    windows.accept("a", 2)  # a is now the most recent
    windows.accept("c", 1)
    assert "a" in windows and "c" in windows and "b" not in windows
    assert windows.check("b", 1) is None  # forgotten: a replay to it would be accepted once
    assert windows.check("a", 2) == "seen" and windows.top("a") == 2 and windows.top("b") == 0


def test_bad_sizes() -> None:
    with pytest.raises(ValueError):
        ReplayWindow(0)
    with pytest.raises(ValueError):
        SenderWindows(16, max_senders=0)
