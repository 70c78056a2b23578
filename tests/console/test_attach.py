"""Attach mode (``wm-console --attach``): the session over a `RestStore` of a node served in
another thread's event loop (real nodes on 127.0.0.1, real HTTP). Its read model is filled off
the test's loop (every blocking request of the start and of the peer polls runs in a worker
thread), its queries make no request at all, a write shows at once from the write's own
answer; the node view shows the node's own heard times and the node's own name (the console
never renames it), and a peer that left fades out as with an embedded node."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import AsyncIterator, Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.aio.conftest import Net, node_config
from tests.api.conftest import TOKEN
from tests.helpers import eventually
from wm_console.cli import UsageError, parse_args
from wm_console.services import ConsoleSession
from wmds.aio import Node
from wmds.api import RestServer, create_app
from wmds.services.grid import GridMeta, GridPublisher, OccupancyGrid
from wmds.services.world import WorldModel

NAME = "field-node"  # the attached node's own name


class Served:
    """A node named `NAME` (role analyst) whose REST API is served, and a peer `visitor` (a
    commander's one-off console), in a background thread's event loop."""

    def __init__(self, root: Path, net: Net) -> None:
        self.root, self.net = root, net
        self.url = ""
        self.node: Node | None = None
        self.visitor: Node | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=lambda: asyncio.run(self._serve()), daemon=True)

    def start(self) -> Served:
        self._thread.start()
        if not self._ready.wait(20):
            raise RuntimeError("the nodes did not start within 20 s")
        if self._error is not None:
            raise self._error
        return self

    def call(self, fn: Callable[[], Any], timeout: float = 20.0) -> Any:
        """`fn()` in the nodes' loop."""
        assert self._loop is not None

        async def run() -> Any:
            return await fn() if asyncio.iscoroutinefunction(fn) else fn()

        return asyncio.run_coroutine_threadsafe(run(), self._loop).result(timeout)

    def stop(self) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(20)

    async def _serve(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        try:
            node = Node(node_config(self.net, self.root / "node", NAME, role="analyst"))
            visitor = Node(
                node_config(self.net, self.root / "visitor", "visitor", role="commander")
            )
            async with node, RestServer(create_app(node, token=TOKEN), "127.0.0.1", 0) as server:
                await visitor.start()
                WorldModel(visitor).set_info("commander", name="visitor")
                self.node, self.visitor, self.url = node, visitor, server.url
                self._ready.set()
                await self._stop.wait()
                await visitor.stop()
        except BaseException as exc:
            self._error = exc
            self._ready.set()


@pytest.fixture
def served(tmp_path: Path, net: Net) -> Iterator[Served]:
    team = Served(tmp_path, net).start()
    yield team
    team.stop()


class Requests:
    """Every request a `RestStore` makes: (method, path, ran on the test's loop thread)."""

    def __init__(self, store: Any) -> None:
        self.made: list[tuple[str, str, bool]] = []
        self._loop_thread = threading.get_ident()
        request = store.request

        def counted(method: str, path: str, **kw: Any) -> Any:
            self.made.append((method, path, threading.get_ident() == self._loop_thread))
            return request(method, path, **kw)

        store.request = counted

    def on_loop(self) -> list[tuple[str, str, bool]]:
        return [made for made in self.made if made[2]]


@pytest.fixture
async def attached(served: Served) -> AsyncIterator[Any]:
    from wmds.api.client import RestStore

    store = RestStore(served.url, token=TOKEN, timeout=5.0)
    store.node_id  # noqa: B018 - as the console does before its screen (cli.run_console)
    yield store
    store.close()


async def test_an_attached_session_reads_off_the_loop_and_never_per_query(
    served: Served, attached: Any
) -> None:
    node = served.node
    assert node is not None
    room = OccupancyGrid(GridMeta(0.1, 40, 30, tile_size=16))
    room.data[5:10, 5:20] = 100
    served.call(lambda: GridPublisher(node).publish(room))  # a map held before the start
    requests = Requests(attached)
    session = ConsoleSession(
        attached, attached, role="analyst", peer_poll=0.05, stale_after=0.4, peer_timeout=1.2
    )  # as `wm-console --attach` makes it: the node's name, the node's peers
    await session.start()
    try:
        assert requests.made and not requests.on_loop(), "a start-up request blocked the loop"
        assert session.name == NAME
        grid = session.grid()  # the map, fetched off the loop
        assert (
            grid is not None and (grid.width, grid.height) == (40, 30) and grid.grid[7, 10] == 100
        )

        def visitor_heard() -> bool:
            shown = {n.name: n for n in session.nodes()}
            return "visitor" in shown and shown["visitor"].last_heard_s is not None

        await eventually(visitor_heard, what="the visitor heard by the attached node")
        shown = {n.name: n for n in session.nodes()}
        assert shown[NAME].is_self and shown["visitor"].last_heard_s < 3.0  # type: ignore[operator]
        assert shown["visitor"].caught_up and shown["visitor"].role == "commander"
        polls = [made for made in requests.made if made[1].endswith("/node")]
        assert polls and not requests.on_loop()  # the peer polls ran in a worker thread

        before = len(requests.made)
        for _ in range(3):
            session.nodes(), session.alerts(), session.operation(), session.pois()
            session.objects(), session.snapshots(), session.robots(), session.holds_command()
        made = [m for m in requests.made[before:] if not m[1].endswith("/node")]
        assert made == [], "a query made a request"

        session.start_alert("water rising")  # one write, shown at once from its answer
        (alert,) = session.alerts()
        assert alert.reason == "water rising" and alert.node_name == NAME
        writes = [m for m in requests.made[before:] if not m[1].endswith("/node")]
        assert [m[0] for m in writes] == ["PUT"]

        bigger = OccupancyGrid(GridMeta(0.1, 64, 48, tile_size=16))  # a new layout: reloaded
        bigger.data[40:44, 50:60] = 100
        served.call(lambda: GridPublisher(node).publish(bigger))

        def reloaded() -> bool:
            grid = session.grid()
            return grid is not None and grid.width == 64 and grid.grid[42, 55] == 100

        await eventually(reloaded, what="the new map, reloaded from what the watch brought")
        info = served.call(lambda: WorldModel(node).info(node.node_id))
        assert info is not None and info.name == NAME  # never renamed by the console

        visitor = served.visitor
        assert visitor is not None
        served.call(visitor.stop)  # the one-off console leaves: it fades, then its row goes
        names = lambda: {n.name for n in session.nodes()}  # noqa: E731
        await eventually(lambda: "visitor" not in names(), what="the visitor gone")
        assert [m[0] for m in requests.on_loop()] == ["PUT"]  # the write only: never a read
    finally:
        await session.close()


async def test_wm_console_attach_keeps_the_nodes_name(
    served: Served, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``wm-console --attach URL`` (token in $WMDS_TOKEN): the session it makes names the
    console by its node and polls that node's peers; ``--name`` with ``--attach`` is refused."""
    from wm_console.app import ConsoleApp
    from wm_console.cli import run_console

    made: list[ConsoleSession] = []

    async def run_async(app: ConsoleApp) -> int:
        made.append(app.session)
        return 0

    monkeypatch.setattr(ConsoleApp, "run_async", run_async)
    monkeypatch.setenv("WMDS_TOKEN", TOKEN)
    assert await run_console(parse_args(["--role", "commander", "--attach", served.url]), None) == 0
    (session,) = made
    assert session.name == NAME and session.node is session.store
    with pytest.raises(UsageError, match="--name names an embedded node"):
        parse_args(["--role", "commander", "--attach", served.url, "--name", "cmdr"])
