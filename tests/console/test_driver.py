"""The console's driver reports a lone Esc at its own delay, not at Textual's next poll."""

from __future__ import annotations

import time

import pytest
from textual import constants, events
from textual._xterm_parser import XTermParser

from wm_console.driver import ESCAPE_DELAY_S, IDLE_POLL_S, _wait, escape_delay


def test_the_input_thread_waits_for_a_pending_esc_only_as_long_as_its_delay(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.delenv("ESCDELAY", raising=False)
    monkeypatch.setattr(constants, "ESCAPE_DELAY", escape_delay())  # as the driver does
    parser = XTermParser()
    assert _wait(parser) == IDLE_POLL_S  # nothing pending: the idle poll
    assert list(parser.feed("\x1b")) == []  # Esc, or the start of a sequence: not known yet
    wait = _wait(parser)
    assert 0.0 < wait <= ESCAPE_DELAY_S < IDLE_POLL_S
    time.sleep(wait)
    keys = [message for message in parser.tick() if isinstance(message, events.Key)]
    assert [key.key for key in keys] == ["escape"]
    assert _wait(parser) == IDLE_POLL_S


def test_an_escape_sequence_that_arrives_whole_is_one_key() -> None:
    parser = XTermParser()
    keys = [m.key for m in parser.feed("\x1b[A") if isinstance(m, events.Key)]
    assert keys == ["up"] and _wait(parser) == IDLE_POLL_S
