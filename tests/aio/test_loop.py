"""`wmds.aio.loop`: which loop a process runs on (asyncio's by default, uvloop when asked)."""

from __future__ import annotations

import asyncio
import inspect
import os
import subprocess
import sys
from pathlib import Path

import pytest

from wmds.aio import loop as aio_loop
from wmds.aio.loop import ENV, LoopChoiceError, loop_name, run


async def running_loop_module() -> str:
    return type(asyncio.get_running_loop()).__module__


def test_uvloop_is_picked_when_asked_and_installed(monkeypatch: pytest.MonkeyPatch) -> None:
    uvloop = pytest.importorskip("uvloop")
    assert loop_name("uvloop", environ={}) == "uvloop"
    assert loop_name(environ={ENV: "uvloop"}) == "uvloop"
    assert run(running_loop_module(), loop="uvloop").startswith(uvloop.__name__)
    monkeypatch.setenv(ENV, "UVloop ")
    assert run(running_loop_module()).startswith(uvloop.__name__)


def test_asyncio_is_the_default_and_can_be_forced(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(ENV, raising=False)
    assert loop_name() == "asyncio"
    assert run(running_loop_module()).startswith("asyncio")
    # the argument wins over the environment
    assert loop_name("asyncio", environ={ENV: "uvloop"}) == "asyncio"
    monkeypatch.setenv(ENV, "asyncio")
    assert run(running_loop_module()).startswith("asyncio")


def test_run_returns_the_result_and_raises_what_main_raises() -> None:
    async def answer() -> int:
        await asyncio.sleep(0)
        return 42

    async def fail() -> None:
        raise ValueError("from main")

    assert run(answer(), loop="asyncio") == 42
    with pytest.raises(ValueError, match="from main"):
        run(fail(), loop="asyncio")


def test_a_bad_choice_is_a_clear_error_and_closes_main() -> None:
    with pytest.raises(LoopChoiceError, match="WMDS_LOOP='tokio' is not one of asyncio, uvloop"):
        loop_name(environ={ENV: "tokio"})
    main = running_loop_module()
    with pytest.raises(LoopChoiceError):
        run(main, loop="tokio")
    assert inspect.getcoroutinestate(main) == inspect.CORO_CLOSED


def test_uvloop_asked_but_missing_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    # uvloop cannot be uninstalled for a test: its presence is what is replaced
    monkeypatch.setattr(aio_loop, "uvloop_installed", lambda: False)
    with pytest.raises(LoopChoiceError, match="uvloop is not installed"):
        loop_name("uvloop", environ={})
    assert loop_name(environ={}) == "asyncio"


def test_wmds_run_says_a_bad_loop_choice_in_one_line(tmp_path: Path) -> None:
    env = {**os.environ, ENV: "bogus"}
    command = [sys.executable, "-m", "wmds", "run", "--name", "n", "--data", str(tmp_path)]
    command += ["--insecure", "--rest", "127.0.0.1:0"]
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode != 0
    assert "WMDS_LOOP='bogus' is not one of asyncio, uvloop" in done.stderr
    assert "Traceback" not in done.stderr
