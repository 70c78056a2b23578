"""A fake `WorldStore` for the console's snapshot tests ONLY: deterministic screens.

Live nodes get random node ids (per data directory) and records carry wall-clock stamps, so
their screens differ on every run. `FakeStore` is an in-memory `WorldStore` with a fixed node
id over the real sans-IO `wmds.core.store.TopicStore` (so entries, dots and siblings are the
real thing); `fixed_clock` pins the services' ``now_ms`` while the content is written. Two fake
stores can be synced by hand (`sync`), which is how the conflict (concurrent versions) is made.
The pilot tests of `test_app.py` use real nodes, never these fakes.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
from collections.abc import Iterator
from typing import Any

from PIL import Image, ImageDraw

from wmds.core.config import TEAM_WINNER_ONLY
from wmds.core.events import KeyChanged
from wmds.core.ids import Value
from wmds.core.record import Entry, Record
from wmds.core.store import TopicStore as CoreTopicStore
from wmds.core.vclock import VersionVector
from wmds.services.grid import GridMeta, GridPublisher, OccupancyGrid
from wmds.services.snapshots import SnapshotStore
from wmds.services.world import WorldModel

BASE_MS = 1_780_000_000_000


class FakeWatch:
    def __init__(self, topic: FakeTopic, prefix: str) -> None:
        self.topic = topic
        self.prefix = prefix
        self.queue: asyncio.Queue[KeyChanged | None] = asyncio.Queue()

    def __aiter__(self) -> FakeWatch:
        return self

    async def __anext__(self) -> KeyChanged:
        item = await self.queue.get()
        if item is None:
            raise StopAsyncIteration
        return item

    def close(self) -> None:
        self.queue.put_nowait(None)
        with contextlib.suppress(ValueError):
            self.topic.watches.remove(self)


class FakeTopic:
    def __init__(self, store: FakeStore, name: str) -> None:
        self.name = name
        self.core = CoreTopicStore(name, store.node_id, winner_only=name in TEAM_WINNER_ONLY)
        self.watches: list[FakeWatch] = []

    def _changed(self, key: str, local: bool) -> None:
        change = KeyChanged(self.name, key, self.core.get(key), local)
        for watch in self.watches:
            if key.startswith(watch.prefix.rstrip("/")):
                watch.queue.put_nowait(change)

    def put(self, key: str, value: Value, context: VersionVector | None = None) -> Record:
        record = self.core.put(key, value, context)
        self._changed(key, True)
        return record

    def delete(self, key: str, context: VersionVector | None = None) -> Record | None:
        record = self.core.delete(key, context)
        self._changed(key, True)
        return record

    def get(self, key: str) -> Entry | None:
        return self.core.get(key)

    def keys(self, prefix: str = "/") -> list[str]:
        return self.core.keys(prefix)

    def watch(self, prefix: str = "/") -> FakeWatch:
        watch = FakeWatch(self, prefix)
        self.watches.append(watch)
        return watch

    def apply(self, record: Record) -> None:
        if self.core.apply(record):
            self._changed(record.key, False)


class FakeStore:
    """An in-memory `WorldStore` with a fixed identity."""

    def __init__(self, node_id: str, name: str, role: str) -> None:
        self._node_id, self._name, self._role = node_id, name, role
        self.topics: dict[str, FakeTopic] = {}

    @property
    def node_id(self) -> str:
        return self._node_id

    @property
    def name(self) -> str:
        return self._name

    @property
    def role(self) -> str:
        return self._role

    def topic(self, name: str) -> FakeTopic:
        if name not in self.topics:
            self.topics[name] = FakeTopic(self, name)
        return self.topics[name]

    def subscribe(self, topic: str) -> None:
        self.topic(topic)

    def unsubscribe(self, topic: str) -> None:
        pass


def sync(source: FakeStore, target: FakeStore) -> None:
    """Give `target` every record `source` holds (one direction of replication)."""
    for name, topic in list(source.topics.items()):
        for record in list(topic.core.records()):
            target.topic(name).apply(record)


@contextlib.contextmanager
def fixed_clock() -> Iterator[None]:
    """Pin ``now_ms`` of the services (1 s per call from `BASE_MS`)."""
    ticks = itertools.count(BASE_MS, 1000)
    patches = []
    import wmds.services.objects as objects_mod
    import wmds.services.snapshots as snapshots_mod
    import wmds.services.world as world_mod

    for module in (world_mod, objects_mod, snapshots_mod):
        patches.append((module, module.now_ms))
        module.now_ms = lambda: next(ticks)  # type: ignore[assignment]
    try:
        yield
    finally:
        for module, original in patches:
            module.now_ms = original  # type: ignore[assignment]


def sample_image() -> Image.Image:
    image = Image.new("RGB", (160, 120), (40, 60, 90))
    draw = ImageDraw.Draw(image)
    draw.rectangle((50, 40, 110, 100), fill=(200, 40, 40))
    draw.ellipse((10, 10, 40, 40), fill=(240, 220, 60))
    return image


def room_grid() -> OccupancyGrid:
    grid = OccupancyGrid(GridMeta(0.1, 120, 80, tile_size=16))
    grid.data[:, :] = -1
    grid.data[5:75, 5:115] = 0
    grid.data[5:7, 5:115] = 100
    grid.data[73:75, 5:115] = 100
    grid.data[5:75, 5:7] = 100
    grid.data[5:75, 113:115] = 100
    grid.data[30:32, 40:90] = 100
    return grid


def team_content(store: FakeStore) -> dict[str, str]:
    """A fixed world seen by `store`: a team of five, the map, 2 POIs, a snapshot, an object.
    Returns ids by name (``poi1``, ``poi2``, ``shot``, ``object``, ``surveyor``)."""
    others = {
        "op-1": ("operator 1", "operator", "", (2.0, 1.0)),
        "mapper-01": ("mapper", "robot", "mapper", (4.0, 2.0)),
        "surveyor-01": ("surveyor", "robot", "surveyor", (8.0, 5.0)),
        "analyst-01": ("analyst", "analyst", "", None),
    }
    ids: dict[str, str] = {"surveyor": "surveyor-01"}
    with fixed_clock():
        me = WorldModel(store)
        me.set_info(store.role, name=store.name)  # type: ignore[arg-type]
        me.set_location(1.0, 1.0, 0.0, source="manual")
        for node, (name, role, kind, pose) in others.items():
            peer = FakeStore(node, name, role)
            world = WorldModel(peer)
            world.set_info(role, name=name, robot_kind=kind)  # type: ignore[arg-type]
            if pose is not None:
                world.set_location(*pose, 0.7)
            if node == "op-1":
                world.start_alert("robot stuck at the door")
            if node == "surveyor-01":
                world.set_status("navigating", message="on the way", path_progress=0.4)
            sync(peer, store)
        GridPublisher(store).publish(room_grid())
        ids["poi1"] = "poi-1780000000001-aaaa"
        ids["poi2"] = "poi-1780000000002-bbbb"
        me.add_poi(3.0, 4.0, "door", poi_id=ids["poi1"])
        me.add_poi(9.5, 6.0, "stairs", poi_id=ids["poi2"])
        surveyor = FakeStore("surveyor-01", "surveyor", "robot")  # the robot stores it
        shot = SnapshotStore(surveyor).store(
            sample_image(), x=8.0, y=5.0, heading=0.7, poi=ids["poi2"], snapshot_id="snap-0001"
        )
        sync(surveyor, store)
        ids["shot"] = shot.snapshot_id
    return ids


def asking(app: Any) -> str | None:
    """The kind of the question open in the role screen's prompt panel (None: none open)."""
    from wm_console.widgets.prompt import PromptPanel

    panels = app.screen.query(PromptPanel)
    prompt = panels.first().prompt if panels else None
    return None if prompt is None else prompt.kind


def prompt_field(app: Any) -> Any:
    """The field of the role screen's prompt panel."""
    from wm_console.widgets.prompt import PromptField

    return app.screen.query_one(PromptField)


def help_shown(app: Any) -> Any:
    """The role screen's help panel if it is open, else None."""
    from wm_console.widgets.help import HelpPanel

    panels = app.screen.query(HelpPanel)
    return panels.first() if panels and panels.first().is_open else None


__all__ = [
    "FakeStore",
    "asking",
    "fixed_clock",
    "help_shown",
    "prompt_field",
    "sync",
    "team_content",
]
