"""The event loop a long-running WMDS process runs on: asyncio's, or uvloop when asked for.

`run(main)` is `asyncio.run(main)` on the chosen loop. The choice is ``WMDS_LOOP`` (or the
`loop` argument): ``asyncio`` (the default) or ``uvloop`` (an error if it is not installed).
uvloop is not the default: on this machine it did not win where it counts (docs/performance.md,
"Record path profile": bench_live's latency and ingest within their run-to-run spread, the
robots' ticks the same; it saves 3-50 us of loop work a hop, against 1-2 ms of the node's own),
and its clock and timers have millisecond resolution (`loop.time()` moves in whole
milliseconds, a `call_later` under half a millisecond fires at once), which the node's pacing
would meet. `wmds run`, the robots and the CoT gateway run through here; the console keeps
Textual's own loop.
"""

from __future__ import annotations

import asyncio
import importlib.util
import os
from collections.abc import Callable, Coroutine, Mapping
from typing import Any, TypeVar

from wmds.core.errors import WmdsError

ENV = "WMDS_LOOP"
CHOICES = ("asyncio", "uvloop")
DEFAULT = "asyncio"

T = TypeVar("T")


class LoopChoiceError(WmdsError):
    """``WMDS_LOOP`` names no loop, or uvloop was asked for and is not installed."""


def uvloop_installed() -> bool:
    return importlib.util.find_spec("uvloop") is not None


def loop_name(choice: str | None = None, environ: Mapping[str, str] | None = None) -> str:
    """``"asyncio"`` or ``"uvloop"``: `choice`, else ``WMDS_LOOP``, else the default."""
    env = os.environ if environ is None else environ
    wanted = (choice or env.get(ENV) or DEFAULT).strip().lower()
    if wanted not in CHOICES:
        raise LoopChoiceError(f"{ENV}={wanted!r} is not one of {', '.join(CHOICES)}")
    if wanted == "uvloop" and not uvloop_installed():
        raise LoopChoiceError(f"{ENV}=uvloop but uvloop is not installed (pip install uvloop)")
    return wanted


def loop_factory(name: str) -> Callable[[], asyncio.AbstractEventLoop] | None:
    """The loop factory for `asyncio.Runner` (None: asyncio's default loop)."""
    if name == "uvloop":
        import uvloop

        return uvloop.new_event_loop
    return None


def run(main: Coroutine[Any, Any, T], *, loop: str | None = None) -> T:
    """Run `main` to completion on the chosen loop, as `asyncio.run` does."""
    try:
        name = loop_name(loop)
    except LoopChoiceError:
        main.close()  # never awaited: close it so Python does not warn about it
        raise
    with asyncio.Runner(loop_factory=loop_factory(name)) as runner:
        return runner.run(main)
