"""The console's terminal driver: Textual's Linux driver, ending cleanly when the terminal goes
away (`wm_console.hangup`), and reporting a lone Esc promptly.

A terminal sends Esc as the byte that also starts every escape sequence (arrows, function
keys), so a parser must wait a moment after it to know which it was. Textual waits
``ESCDELAY`` (100 ms by default), but its input thread looks at that deadline only when its
0.1 s poll of the terminal returns: Esc reached the app 100-200 ms after it was pressed, the
largest part of closing a dialog or cancelling a pick. `ConsoleDriver` polls until the
parser's deadline instead, and waits `ESCAPE_DELAY_S` unless ``ESCDELAY`` (milliseconds, as
for curses) says otherwise. A sequence's bytes are written at once by a terminal and arrive
together, over SSH too (tmux 3.5 waits 10 ms by default, `escape-time`).
"""

from __future__ import annotations

import os
import selectors
from codecs import getincrementaldecoder

from textual import constants
from textual._time import get_time
from textual._xterm_parser import XTermParser
from textual.drivers.linux_driver import LinuxDriver

from wm_console.hangup import HangupDriver, same_tty

ESCAPE_DELAY_S = 0.025
IDLE_POLL_S = 0.1  # how often the input thread looks at its exit event when no key comes


class ConsoleDriver(HangupDriver):
    """`HangupDriver` whose input thread reports Esc `ESCAPE_DELAY_S` after it came."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        constants.ESCAPE_DELAY = escape_delay()  # type: ignore[misc]  # (read at each Esc)

    def run_input_thread(self) -> None:
        parser = XTermParser(self._debug)
        decode = getincrementaldecoder("utf-8")().decode
        fd = self.fileno
        selector = selectors.SelectSelector()  # as Textual's: a tty on every platform
        selector.register(fd, selectors.EVENT_READ)
        try:
            while not self.exit_event.is_set():
                if selector.select(_wait(parser)):
                    try:
                        data = decode(os.read(fd, 4096))
                    except OSError:  # EIO: a tty hung up
                        data = ""
                    if not data:  # EOF: the input is gone (a pipe closed, a tty hung up)
                        self._terminal_gone(output=same_tty(fd, self._output.fileno()))
                        return
                    for message in parser.feed(data):
                        self.process_message(message)
                for message in parser.tick():  # a lone Esc once its deadline passed
                    self.process_message(message)
        finally:
            selector.close()


def escape_delay() -> float:
    """`ESCAPE_DELAY_S`, or what ``ESCDELAY`` says (Textual read it when imported)."""
    return constants.ESCAPE_DELAY if "ESCDELAY" in os.environ else ESCAPE_DELAY_S


def _wait(parser: XTermParser) -> float:
    """Until the parser's deadline (a pending Esc), at most `IDLE_POLL_S`."""
    deadline = getattr(parser, "_timeout_time", None)  # Textual's, absent: poll at Esc's pace
    if deadline is None:
        return IDLE_POLL_S if hasattr(parser, "_timeout_time") else ESCAPE_DELAY_S
    return min(IDLE_POLL_S, max(0.0, deadline - get_time()))


def driver_class_for(driver_class: type) -> type:
    """`ConsoleDriver` in place of Textual's Linux driver; any other driver (headless, web,
    Windows, one chosen through TEXTUAL_DRIVER) as it is."""
    return ConsoleDriver if driver_class is LinuxDriver else driver_class
