"""Tests of `wmds.services.grid`: the model, world/grid conversions, tiling, the publisher's
change detection, rate cap and re-tiling, and the subscriber, in memory and through real nodes."""

from __future__ import annotations

import asyncio
import math
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.aio.conftest import MakeNode
from tests.helpers import eventually
from wmds.core.events import KeyChanged
from wmds.core.ids import Value
from wmds.services.grid import (
    META_KEY,
    GridError,
    GridMeta,
    GridPublisher,
    GridSubscriber,
    GridUpdate,
    OccupancyGrid,
    assemble,
    changed_tiles,
    decode_tile_value,
    encode_tile_value,
    parse_tile_key,
    tile_key,
)
from wmds.services.tilecodec import ZLIB6, ZSTD1, TileCodecError

MAP = frozenset({"map"})


class FakeTopic:
    """An in-memory topic: enough of `TopicStore` for the publisher, counting writes."""

    name = "map"

    def __init__(self, *, many: bool = True) -> None:
        self.data: dict[str, Value] = {}
        self.calls: list[list[str]] = []
        self.deleted: list[str] = []
        if not many:
            self.put_many = None  # type: ignore[assignment]

    def put(self, key: str, value: Value) -> None:
        self.calls.append([key])
        self.data[key] = value

    def put_many(self, items: list[tuple[str, Value]]) -> None:
        self.calls.append([key for key, _ in items])
        self.data.update(items)

    def delete(self, key: str) -> None:
        self.deleted.append(key)
        self.data.pop(key, None)

    def get(self, key: str) -> Any:
        return SimpleNamespace(value=self.data[key]) if key in self.data else None

    def keys(self, prefix: str = "/") -> list[str]:
        return sorted(k for k in self.data if k == prefix or k.startswith(prefix + "/"))

    def watch(self, prefix: str = "/") -> Any:
        raise NotImplementedError


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def sample_grid(meta: GridMeta, seed: int = 1) -> OccupancyGrid:
    rng = np.random.default_rng(seed)
    grid = OccupancyGrid(meta)
    known = rng.random(grid.data.shape) < 0.4
    # Multiples of 5: the default codec ("zstdq5") floors occupancy to them, so these grids
    # travel exactly (tests/services/test_tilecodec.py tests the flooring itself).
    grid.data[known] = rng.integers(0, 21, size=int(known.sum())) * 5
    return grid


def fake_assembled(topic: FakeTopic) -> OccupancyGrid:
    meta = GridMeta.from_value(topic.data[META_KEY])
    return assemble(meta, [(k, v) for k, v in topic.data.items() if k != META_KEY])


# -- the model -----------------------------------------------------------------------------


def test_meta_round_trips_and_tiles() -> None:
    meta = GridMeta(0.05, 150, 100, origin_x=-2.5, origin_y=1.0, tile_size=64)
    assert GridMeta.from_value(meta.to_value()) == meta
    assert (meta.tiles_x, meta.tiles_y) == (3, 2)
    assert meta.tile_shape(0, 0) == (64, 64)
    assert meta.tile_shape(2, 1) == (36, 22)
    assert list(meta.tile_indices())[:4] == [(0, 0), (1, 0), (2, 0), (0, 1)]
    with pytest.raises(GridError, match="outside"):
        meta.tile_slices(3, 0)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"resolution": 0}, "resolution"),
        ({"resolution": math.nan}, "resolution"),
        ({"width": 0}, "width"),
        ({"height": 1.5}, "height"),
        ({"width": 1 << 15, "height": 1 << 15}, "at most"),
        ({"origin_x": math.inf}, "origin_x"),
        ({"origin_y": "0"}, "origin_y"),
        ({"tile_size": 2}, "tile_size"),
        ({"frame": ""}, "frame"),
        ({"width": True}, "width"),
    ],
)
def test_bad_meta_names_the_field(change: dict[str, Any], match: str) -> None:
    value = {**GridMeta(0.1, 10, 10).to_value(), **change}
    with pytest.raises(GridError, match=match):
        GridMeta.from_value(value)


def test_meta_value_must_be_complete() -> None:
    with pytest.raises(GridError, match="lacks frame"):
        GridMeta.from_value(
            {k: v for k, v in GridMeta(0.1, 4, 4).to_value().items() if k != "frame"}
        )
    with pytest.raises(GridError, match="JSON object"):
        GridMeta.from_value([1, 2])


resolutions = st.floats(0.01, 10.0)
origins = st.floats(-1e4, 1e4)
cells = st.integers(-100_000, 100_000)


@settings(max_examples=200, deadline=None)
@given(res=resolutions, ox=origins, oy=origins, gx=cells, gy=cells)
def test_grid_to_world_to_grid_is_identity(
    res: float, ox: float, oy: float, gx: int, gy: int
) -> None:
    meta = GridMeta(res, 100, 100, origin_x=ox, origin_y=oy)
    assert meta.world_to_grid(*meta.grid_to_world(gx, gy)) == (gx, gy)


@settings(max_examples=200, deadline=None)
@given(res=resolutions, ox=origins, oy=origins, x=st.floats(-1e4, 1e4), y=st.floats(-1e4, 1e4))
def test_world_points_fall_in_their_cell(
    res: float, ox: float, oy: float, x: float, y: float
) -> None:
    meta = GridMeta(res, 100, 100, origin_x=ox, origin_y=oy)
    cx, cy = meta.grid_to_world(*meta.world_to_grid(x, y))
    slack = res * (0.5 + 1e-6) + 1e-9
    assert abs(cx - x) <= slack and abs(cy - y) <= slack


def test_cell_corner_convention() -> None:
    meta = GridMeta(0.5, 10, 10, origin_x=-1.0, origin_y=2.0)
    assert meta.world_to_grid(-1.0, 2.0) == (0, 0)  # the origin is the corner of cell (0, 0)
    assert meta.world_to_grid(-0.51, 2.49) == (0, 0)
    assert meta.world_to_grid(-1.01, 2.0) == (-1, 0)
    assert meta.grid_to_world(0, 0) == (-0.75, 2.25)
    grid = OccupancyGrid(meta)
    grid.data[1, 3] = 100
    assert grid.cell_at(0.9, 2.6) == 100
    assert grid.cell_at(-5.0, 0.0) is None


def test_grid_data_is_checked() -> None:
    meta = GridMeta(0.1, 4, 3)
    with pytest.raises(GridError, match="shape"):
        OccupancyGrid(meta, np.zeros((4, 3)))
    with pytest.raises(GridError, match="-1"):
        OccupancyGrid(meta, np.full((3, 4), 101))
    grid = OccupancyGrid(meta, np.full((3, 4), 50, dtype=np.int64))
    assert grid.data.dtype == np.int8
    assert grid == grid.copy()


@settings(max_examples=60, deadline=None)
@given(
    gx0=st.integers(-150, 150),
    gy0=st.integers(-150, 150),
    gx1=st.integers(-150, 150),
    gy1=st.integers(-150, 150),
)
def test_growth_keeps_cells_in_place(gx0: int, gy0: int, gx1: int, gy1: int) -> None:
    meta = GridMeta(0.1, 70, 50, origin_x=3.0, origin_y=-4.0, tile_size=16)
    grid = sample_grid(meta)
    grown = grid.grown_to_include(gx0, gy0, gx1, gy1)
    new = grown.meta
    for gx, gy in ((gx0, gy0), (gx1, gy1)):  # the asked cells are now inside
        assert new.contains(*new.world_to_grid(*meta.grid_to_world(gx, gy)))
    sx, sy = new.world_to_grid(*meta.grid_to_world(0, 0))
    assert sx % 16 == 0 and sy % 16 == 0  # whole tiles
    assert np.array_equal(grown.data[sy : sy + 50, sx : sx + 70], grid.data)
    assert int(np.count_nonzero(grown.data != -1)) == int(np.count_nonzero(grid.data != -1))
    assert (new.resolution, new.tile_size, new.frame) == (0.1, 16, "map")


def test_growth_is_a_no_op_inside() -> None:
    grid = sample_grid(GridMeta(0.1, 64, 64))
    assert grid.grown_to_include(0, 0, 63, 63) is grid


def test_tile_keys() -> None:
    assert tile_key(3, 12) == "/tiles/3/12"
    assert parse_tile_key("/tiles/3/12") == (3, 12)
    for bad in ("/tiles/3", "/tiles/-1/0", "/tiles/01/0", "/tiles/a/b", "/meta", "/tiles/1/2/3"):
        assert parse_tile_key(bad) is None


def test_tile_values_round_trip_and_are_checked() -> None:
    meta = GridMeta(0.05, 100, 70, tile_size=64)
    grid = sample_grid(meta)
    for codec in (ZSTD1, ZLIB6):
        value = encode_tile_value(grid, 1, 1, codec)
        assert set(value) == {"tx", "ty", "codec", "rows", "cols", "data"}
        assert (value["rows"], value["cols"], value["codec"]) == (6, 36, codec)
        assert isinstance(value["data"], bytes)
        index, cells = decode_tile_value(meta, "/tiles/1/1", value)
        assert index == (1, 1) and np.array_equal(cells, grid.tile(1, 1))
    value = encode_tile_value(grid, 1, 1)
    for key, bad, error in [
        ("/tiles/0/1", value, GridError),  # key and value disagree
        ("/tiles/1/1", {**value, "rows": 64}, GridError),
        ("/tiles/1/1", {**value, "codec": "lzma"}, TileCodecError),
        ("/tiles/1/1", {**value, "data": b"\x00" * 9}, TileCodecError),
        ("/tiles/1/1", {"tx": 1}, GridError),
        ("/tiles/1/1", "tile", GridError),
        ("/tiles/9/9", {**value, "tx": 9, "ty": 9}, GridError),
        ("/other", value, GridError),
    ]:
        with pytest.raises(error):
            decode_tile_value(meta, key, bad)
    high = OccupancyGrid(meta)
    high.data.view(np.uint8)[:] = 200  # -56 as int8: outside -1..100
    with pytest.raises(GridError, match=r"outside -1\.\.100"):
        decode_tile_value(meta, "/tiles/0/0", encode_tile_value(high, 0, 0))


def test_changed_tiles() -> None:
    meta = GridMeta(0.1, 100, 100, tile_size=32)
    before = OccupancyGrid(meta)
    assert changed_tiles(meta, before.data, None) == []
    after = before.copy()
    after.data[0, 0] = 0
    after.data[99, 40] = 100
    assert changed_tiles(meta, after.data, before.data) == [(0, 0), (1, 3)]
    assert changed_tiles(meta, after.data, None) == [(0, 0), (1, 3)]


# -- the publisher (in memory) -------------------------------------------------------------


def test_publisher_writes_only_changed_tiles() -> None:
    topic, clock = FakeTopic(), Clock()
    publisher = GridPublisher(topic, max_rate_hz=2.0, clock=clock)
    meta = GridMeta(0.05, 200, 130, tile_size=64)
    grid = OccupancyGrid(meta)
    grid.data[10:20, 10:20] = 0
    grid.data[100, 150] = 100
    assert publisher.publish(grid) == [(0, 0), (2, 1)]
    assert topic.calls == [[META_KEY, "/tiles/0/0", "/tiles/2/1"]]  # one put_many
    assert topic.data[META_KEY] == meta.to_value()
    clock.now += 1.0
    assert publisher.publish(grid) == []  # nothing changed: nothing written
    assert len(topic.calls) == 1
    grid.data[70, 70] = 40
    clock.now += 1.0
    assert publisher.publish(grid) == [(1, 1)]
    assert topic.calls[-1] == ["/tiles/1/1"]
    assert fake_assembled(topic) == grid
    stats = publisher.stats
    assert (stats.publishes, stats.tiles, stats.metas) == (2, 3, 1)
    assert stats.bytes == sum(len(v["data"]) for k, v in topic.data.items() if k != META_KEY)


def test_publisher_without_put_many_uses_put() -> None:
    topic = FakeTopic(many=False)
    publisher = GridPublisher(topic, codec=ZLIB6, clock=Clock())
    grid = sample_grid(GridMeta(0.1, 70, 70, tile_size=32))
    publisher.publish(grid)
    assert all(len(call) == 1 for call in topic.calls) and len(topic.calls) == 10
    assert {v.get("codec") for k, v in topic.data.items() if k != META_KEY} == {ZLIB6}
    assert fake_assembled(topic) == grid


def test_rate_cap_defers_and_coalesces_without_loss() -> None:
    topic, clock = FakeTopic(), Clock()
    publisher = GridPublisher(topic, max_rate_hz=2.0, clock=clock)
    grid = OccupancyGrid(GridMeta(0.1, 128, 128, tile_size=64))
    grid.data[0, 0] = 0
    assert publisher.publish(grid) is not None
    clock.now += 0.1
    grid.data[0, 100] = 0
    assert publisher.publish(grid) is None  # too soon: held (no loop, so no timer)
    clock.now += 0.1
    grid.data[100, 100] = 0
    assert publisher.publish(grid) is None
    assert publisher.pending and len(topic.calls) == 1
    assert publisher.stats.deferred == 2 and publisher.stats.coalesced == 1
    clock.now += 0.31  # the slot has come: the latest state goes out, with every change
    assert publisher.publish(grid) == [(1, 0), (1, 1)]
    assert not publisher.pending
    assert fake_assembled(topic) == grid
    clock.now += 0.01
    grid.data[127, 0] = 0
    assert publisher.publish(grid) is None
    assert publisher.flush() == [(0, 1)]  # flush ignores the cap
    assert fake_assembled(topic) == grid


async def test_held_grid_is_flushed_by_the_timer() -> None:
    topic = FakeTopic()
    publisher = GridPublisher(topic, max_rate_hz=20.0)  # real clock: 50 ms slots
    grid = OccupancyGrid(GridMeta(0.1, 64, 64, tile_size=32))
    grid.data[0, 0] = 0
    publisher.publish(grid)
    for i in range(1, 6):
        grid.data[i, 40] = 5 * i
        publisher.publish(grid)
    assert publisher.pending
    await eventually(lambda: not publisher.pending, timeout=2.0, what="the timer flush")
    assert len(topic.calls) == 2
    assert fake_assembled(topic) == grid
    publisher.close()


def test_growth_retiles_and_deletes_stale_tiles() -> None:
    topic, clock = FakeTopic(), Clock()
    publisher = GridPublisher(topic, clock=clock)
    grid = OccupancyGrid(GridMeta(0.1, 64, 64, tile_size=32))
    grid.data[:, :] = 0
    grid.data[32:, 32:] = -1  # tile (1, 1) unknown
    publisher.publish(grid)
    assert set(topic.data) == {META_KEY, "/tiles/0/0", "/tiles/1/0", "/tiles/0/1"}
    grown = grid.grown_to_include(-1, 0, 63, 63)  # one tile column to the west
    assert grown.meta.width == 96 and grown.meta.origin_x == pytest.approx(-3.2)
    clock.now += 1.0
    written = publisher.publish(grown)
    assert written == [(1, 0), (2, 0), (1, 1)]
    assert topic.deleted == ["/tiles/0/0", "/tiles/0/1"]  # old keys holding nothing now
    assert fake_assembled(topic) == grown
    shrunk = OccupancyGrid(GridMeta(0.1, 32, 32, tile_size=32), grown.data[:32, 32:64])
    clock.now += 1.0
    assert publisher.publish(shrunk) == [(0, 0)]
    assert set(topic.data) == {META_KEY, "/tiles/0/0"}
    assert fake_assembled(topic) == shrunk


def test_a_restarted_publisher_replaces_what_a_previous_run_left() -> None:
    topic = FakeTopic()
    old = sample_grid(GridMeta(0.1, 128, 128, tile_size=64))
    GridPublisher(topic, clock=Clock()).publish(old)
    new = OccupancyGrid(GridMeta(0.1, 128, 128, tile_size=64))
    new.data[0, 0] = 0
    GridPublisher(topic, clock=Clock()).publish(new)
    assert set(topic.data) == {META_KEY, "/tiles/0/0"}
    assert fake_assembled(topic) == new


def test_publisher_refuses_cells_out_of_range() -> None:
    topic = FakeTopic()
    grid = OccupancyGrid(GridMeta(0.1, 8, 8))
    grid.data[0, 0] = 120
    with pytest.raises(GridError, match="not published"):
        GridPublisher(topic, clock=Clock()).publish(grid)
    assert topic.data == {}


def test_publisher_options_are_checked() -> None:
    with pytest.raises(GridError, match="max_rate_hz"):
        GridPublisher(FakeTopic(), max_rate_hz=0)
    with pytest.raises(TileCodecError, match="unknown tile codec"):
        GridPublisher(FakeTopic(), codec="png")


# -- the subscriber ------------------------------------------------------------------------


def change(key: str, value: Value | None) -> KeyChanged:
    entry: Any = SimpleNamespace(value=value)
    return KeyChanged("map", key, entry, False)


def test_subscriber_applies_changes_and_counts_malformed_tiles() -> None:
    topic = FakeTopic()
    subscriber = GridSubscriber(topic)
    meta = GridMeta(0.1, 100, 100, tile_size=64)
    grid = sample_grid(meta)
    assert subscriber.apply(change("/tiles/0/0", encode_tile_value(grid, 0, 0))) is None
    topic.data["/tiles/0/0"] = encode_tile_value(grid, 0, 0)  # arrived before the meta
    topic.data[META_KEY] = meta.to_value()
    update = subscriber.apply(change(META_KEY, meta.to_value()))
    assert update == GridUpdate(meta, frozenset(), reloaded=True)
    assert subscriber.grid is not None
    assert np.array_equal(subscriber.grid.tile(0, 0), grid.tile(0, 0))
    assert subscriber.apply(change(META_KEY, meta.to_value())) is None  # same meta
    update = subscriber.apply(change("/tiles/1/1", encode_tile_value(grid, 1, 1)))
    assert update == GridUpdate(meta, frozenset({(1, 1)}))
    bad = {**encode_tile_value(grid, 1, 0), "data": b"junk"}
    assert subscriber.apply(change("/tiles/1/0", bad)) is None
    assert subscriber.apply(change("/tiles/x", {"a": 1})) is None
    assert subscriber.apply(change("/tiles/1/0", "oops")) is None  # type: ignore[arg-type]
    assert subscriber.malformed == 3
    assert set(subscriber.problems) == {"/tiles/1/0", "/tiles/x"}
    assert subscriber.apply(change("/tiles/1/0", encode_tile_value(grid, 1, 0))) is not None
    assert "/tiles/1/0" not in subscriber.problems
    assert subscriber.apply(change("/tiles/1/1", None)) == GridUpdate(meta, frozenset({(1, 1)}))
    assert (subscriber.grid.tile(1, 1) == -1).all()
    assert subscriber.apply(change(META_KEY, {"width": 3})) is None  # bad meta: map kept
    assert subscriber.meta == meta and META_KEY in subscriber.problems
    assert subscriber.apply(change("/other", {"a": 1})) is None


async def test_one_node_publishes_and_assembles(make_node: MakeNode) -> None:
    node = await make_node("mapper", topics=MAP)
    publisher = GridPublisher(node, max_rate_hz=50.0)
    grid = sample_grid(GridMeta(0.05, 150, 90, origin_x=-3.0, tile_size=32))
    publisher.publish(grid)
    async with GridSubscriber(node) as subscriber:
        assert subscriber.grid == grid  # initial load from the keys held
        seen: list[GridUpdate] = []
        remove = subscriber.add_listener(seen.append)
        grid.data[5, 5] = 100
        await asyncio.sleep(0.03)
        publisher.publish(grid)
        await eventually(lambda: subscriber.grid == grid, what="the change applied")
        await eventually(lambda: bool(seen), what="the listener called")
        assert seen[-1].tiles == frozenset({(0, 0)})
        remove()
        remove()


async def test_grid_published_on_one_node_is_assembled_on_another(make_node: MakeNode) -> None:
    mapper = await make_node("mapper", topics=MAP)
    viewer = await make_node("viewer", topics=MAP)
    publisher = GridPublisher(mapper, max_rate_hz=20.0)
    rng = np.random.default_rng(4)
    meta = GridMeta(0.05, 400, 400, origin_x=-10.0, origin_y=-10.0)
    grid = OccupancyGrid(meta)
    async with GridSubscriber(viewer) as subscriber:
        updates = subscriber.updates()
        for step in range(6):  # a robot revealing the map
            x, y = 40 + 60 * step, 200
            grid.data[y - 30 : y + 30, x - 30 : x + 30] = rng.integers(0, 21, (60, 60)) * 5
            publisher.publish(grid)
            await asyncio.sleep(0.06)
        publisher.flush()
        await eventually(
            lambda: subscriber.grid is not None and np.array_equal(subscriber.grid.data, grid.data),
            timeout=10.0,
            what="the viewer's grid equal to the mapper's",
        )
        assert subscriber.meta == meta and subscriber.malformed == 0
        update = await asyncio.wait_for(anext(updates), 1.0)
        assert update.meta == meta and (update.tiles or update.reloaded)

        grown = grid.grown_to_include(-20, 0, 420, 399)  # the map outgrows its bounds
        assert (grown.meta.width, grown.meta.height) == (512, 400)
        grown.data[0:10, 0:10] = 0
        publisher.publish(grown)
        publisher.flush()
        await eventually(
            lambda: subscriber.grid is not None and subscriber.grid == grown,
            timeout=10.0,
            what="the grown grid on the viewer",
        )
        updates.close()
    assert sorted(mapper.topic("map").keys("/tiles")) == sorted(viewer.topic("map").keys("/tiles"))


async def test_a_late_subscriber_loads_the_whole_grid(make_node: MakeNode) -> None:
    mapper = await make_node("mapper", topics=MAP)
    grid = sample_grid(GridMeta(0.1, 200, 200, tile_size=64), seed=9)
    GridPublisher(mapper).publish(grid)
    late = await make_node("late", topics=MAP)
    await eventually(lambda: len(late.topic("map").keys("/")) == 17, timeout=10.0)
    async with GridSubscriber(late) as subscriber:
        assert subscriber.grid == grid
