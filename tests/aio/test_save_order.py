"""The grouped save of received records runs after the watchers woken in its loop turn: a
save timer that fires in the turn of a reception must not hold the watchers up (issue 16)."""

from __future__ import annotations

import asyncio

from tests.aio.conftest import MakeNode


async def test_the_grouped_save_waits_for_the_watchers_woken_in_its_turn(
    make_node: MakeNode,
) -> None:
    node = await make_node("alpha")
    order: list[str] = []
    save = node._save

    def saving(replica):  # type: ignore[no-untyped-def]
        order.append("save")
        return save(replica)

    node._save = saving  # type: ignore[method-assign]
    loop = asyncio.get_running_loop()
    done = asyncio.Event()

    def reception() -> None:
        loop.call_soon(lambda: order.append("watcher"))  # as a woken watcher's step is queued
        node._on_save_due()  # the save timer firing in the same turn
        loop.call_soon(done.set)

    loop.call_soon(reception)
    await done.wait()
    await asyncio.sleep(0)
    assert order == ["watcher", "save"]
