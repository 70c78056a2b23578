"""WM Annotated 2D Grid Service, the grid part: owns the occupancy grid model, its tiling into
records of the ``map`` topic, publishing them (`GridPublisher`) and assembling them on any node
(`GridSubscriber`). Annotations of cells live in `wmds.services.annotations`.

Records of topic ``map`` (winner-only: a tile's latest version is all that matters):

- ``/meta``: ``{resolution, width, height, origin_x, origin_y, tile_size, frame}``; resolution
  in metres per cell, width/height in cells, origin in metres: the world position of the outer
  corner of cell (0, 0) (the corner of least x and y, as in ROS ``nav_msgs/OccupancyGrid``).
- ``/tiles/<tx>/<ty>``: ``{tx, ty, codec, rows, cols, data}``: tile column `tx`, row `ty` of the
  grid cut into `tile_size` squares from cell (0, 0) (edge tiles are smaller: `rows` x `cols`),
  `data` its int8 cells row-major, compressed (`wmds.services.tilecodec`).

Cells are int8: -1 unknown, 0..100 occupancy (percent). Arrays are indexed ``[gy, gx]`` (row,
column); cell (gx, gy) covers x in [origin_x + gx*res, origin_x + (gx+1)*res), likewise y.

Growth: a map that outgrows its first bounds gets a new meta (new origin and size, e.g. from
`OccupancyGrid.grown_to_include`, which grows by whole tiles so old cells stay tile-aligned).
Tile indices count from cell (0, 0), so a new meta re-tiles the map: the publisher then writes
the new meta with every tile holding known cells, and deletes tile keys it had written that
the new layout no longer has or that hold nothing known. A subscriber seeing a new meta rebuilds
its grid from the tile records it holds; tiles of the old layout not yet replaced may show
misplaced for a moment (replication does not order records), and are overwritten as the new
ones arrive, so every node converges to the publisher's grid. Growth therefore costs one full
republish (a few kB per explored tile); it is rare. One publisher per ``map`` topic is assumed.

numpy is imported with the first grid, not with this module (a console's first screen, with no
map yet, does without it).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import re
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Final

from wmds.core.events import KeyChanged
from wmds.core.ids import Value
from wmds.services import ontology
from wmds.services.store import ChangeStream, TopicStore, WorldStore
from wmds.services.tilecodec import (
    ZSTDQ5,
    TileCodecError,
    decode_tile,
    default_codec,
    encode_tile,
    quantise,
)

log = logging.getLogger("wmds.services.grid")

TOPIC: Final = "map"
META_KEY: Final = "/meta"
TILES_PREFIX: Final = "/tiles"
UNKNOWN: Final = -1
OCCUPIED_MAX: Final = 100
DEFAULT_TILE_SIZE: Final = 64
DEFAULT_RATE_HZ: Final = 2.0
SIDE_MAX: Final = 1 << 15  # cells along one side
CELLS_MAX: Final = 1 << 26  # cells of a whole grid (64 MiB)
TILE_SIZE_RANGE: Final = (4, 1024)
FRAME_MAX: Final = 64

_TILE_KEY = re.compile(r"/tiles/(0|[1-9][0-9]{0,5})/(0|[1-9][0-9]{0,5})")

if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt

    Grid = npt.NDArray[np.int8]
TileIndex = tuple[int, int]  # (tx, ty)


class GridError(ValueError):
    """A grid, meta or tile value is invalid (the message names the field)."""


# -- the model ---------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class GridMeta:
    """Geometry of a grid: `resolution` m/cell, `width` x `height` cells, origin of cell (0, 0)."""

    resolution: float
    width: int
    height: int
    origin_x: float = 0.0
    origin_y: float = 0.0
    tile_size: int = DEFAULT_TILE_SIZE
    frame: str = "map"

    def __post_init__(self) -> None:
        res = self.resolution
        if _not_number(res) or not math.isfinite(res) or res <= 0:
            raise GridError(f"resolution must be a positive number of metres, got {res!r}")
        for name in ("width", "height"):
            size = getattr(self, name)
            if not _is_int(size) or not 1 <= size <= SIDE_MAX:
                raise GridError(f"{name} must be an integer in 1..{SIDE_MAX}, got {size!r}")
        if self.width * self.height > CELLS_MAX:
            raise GridError(f"width x height must be at most {CELLS_MAX} cells")
        for name in ("origin_x", "origin_y"):
            value = getattr(self, name)
            if _not_number(value) or not math.isfinite(value):
                raise GridError(f"{name} must be a finite number of metres, got {value!r}")
        low, high = TILE_SIZE_RANGE
        if not _is_int(self.tile_size) or not low <= self.tile_size <= high:
            raise GridError(
                f"tile_size must be an integer in {low}..{high}, got {self.tile_size!r}"
            )
        if not isinstance(self.frame, str) or not 1 <= len(self.frame) <= FRAME_MAX:
            raise GridError(f"frame must be a name of 1..{FRAME_MAX} characters")

    @property
    def tiles_x(self) -> int:
        return -(-self.width // self.tile_size)

    @property
    def tiles_y(self) -> int:
        return -(-self.height // self.tile_size)

    def world_to_grid(self, x: float, y: float) -> tuple[int, int]:
        """The cell (gx, gy) holding world point (x, y); it may lie outside the grid."""
        return (
            math.floor((x - self.origin_x) / self.resolution),
            math.floor((y - self.origin_y) / self.resolution),
        )

    def grid_to_world(self, gx: int, gy: int) -> tuple[float, float]:
        """The world position of the centre of cell (gx, gy)."""
        return (
            self.origin_x + (gx + 0.5) * self.resolution,
            self.origin_y + (gy + 0.5) * self.resolution,
        )

    def contains(self, gx: int, gy: int) -> bool:
        return 0 <= gx < self.width and 0 <= gy < self.height

    def has_tile(self, tx: int, ty: int) -> bool:
        return 0 <= tx < self.tiles_x and 0 <= ty < self.tiles_y

    def tile_slices(self, tx: int, ty: int) -> tuple[slice, slice]:
        """(rows, columns) of the grid array that tile (tx, ty) covers."""
        if not self.has_tile(tx, ty):
            raise GridError(f"tile ({tx}, {ty}) is outside a {self.tiles_x}x{self.tiles_y} layout")
        size = self.tile_size
        return (
            slice(ty * size, min((ty + 1) * size, self.height)),
            slice(tx * size, min((tx + 1) * size, self.width)),
        )

    def tile_shape(self, tx: int, ty: int) -> tuple[int, int]:
        """(rows, cols) of tile (tx, ty)."""
        rows, cols = self.tile_slices(tx, ty)
        return rows.stop - rows.start, cols.stop - cols.start

    def tile_indices(self) -> Iterator[TileIndex]:
        for ty in range(self.tiles_y):
            for tx in range(self.tiles_x):
                yield tx, ty

    def to_value(self) -> Value:
        return {
            "resolution": float(self.resolution),
            "width": self.width,
            "height": self.height,
            "origin_x": float(self.origin_x),
            "origin_y": float(self.origin_y),
            "tile_size": self.tile_size,
            "frame": self.frame,
        }

    @classmethod
    def from_value(cls, value: object) -> GridMeta:
        """The meta a ``/meta`` value describes; `GridError` naming the bad field otherwise."""
        if not isinstance(value, dict):
            raise GridError("grid meta must be a JSON object")
        names = ("resolution", "width", "height", "origin_x", "origin_y", "tile_size", "frame")
        missing = [name for name in names if name not in value]
        if missing:
            raise GridError(f"grid meta lacks {', '.join(missing)}")
        return cls(**{name: value[name] for name in names})


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _not_number(value: object) -> bool:
    return isinstance(value, bool) or not isinstance(value, int | float)


class OccupancyGrid:
    """A grid's meta and cells: ``data[gy, gx]`` int8, -1 unknown, 0..100 occupancy."""

    def __init__(self, meta: GridMeta, data: npt.ArrayLike | None = None) -> None:
        import numpy as np

        shape = (meta.height, meta.width)
        if data is None:
            array = np.full(shape, UNKNOWN, dtype=np.int8)
        else:
            array = np.asarray(data)
            if array.shape != shape:
                raise GridError(f"grid data has shape {array.shape}, meta says {shape}")
            if array.dtype != np.int8:
                if array.size and (array.min() < UNKNOWN or array.max() > OCCUPIED_MAX):
                    raise GridError("grid cells must be -1 (unknown) or 0..100")
                array = array.astype(np.int8)
        self.meta = meta
        self.data: Grid = array

    def copy(self) -> OccupancyGrid:
        return OccupancyGrid(self.meta, self.data.copy())

    def tile(self, tx: int, ty: int) -> Grid:
        """A view of tile (tx, ty)."""
        return self.data[self.meta.tile_slices(tx, ty)]

    def cell_at(self, x: float, y: float) -> int | None:
        """The cell value at world point (x, y), None outside the grid."""
        gx, gy = self.meta.world_to_grid(x, y)
        return int(self.data[gy, gx]) if self.meta.contains(gx, gy) else None

    def grown_to_include(self, gx0: int, gy0: int, gx1: int, gy1: int) -> OccupancyGrid:
        """A grid covering this one and cells (gx0, gy0)..(gx1, gy1) of this grid's indexing
        (possibly negative), grown by whole tiles so old cells keep their place in their tile;
        cells are copied, new ones unknown. Returns `self` when nothing needs to grow."""
        meta, size = self.meta, self.meta.tile_size
        lo_x, hi_x = min(gx0, gx1), max(gx0, gx1)
        lo_y, hi_y = min(gy0, gy1), max(gy0, gy1)
        shift_x = -(-max(0, -lo_x) // size) * size
        shift_y = -(-max(0, -lo_y) // size) * size
        width = _extent(meta.width + shift_x, hi_x + 1 + shift_x, size)
        height = _extent(meta.height + shift_y, hi_y + 1 + shift_y, size)
        if (shift_x, shift_y, width, height) == (0, 0, meta.width, meta.height):
            return self
        grown_meta = GridMeta(
            resolution=meta.resolution,
            width=width,
            height=height,
            origin_x=meta.origin_x - shift_x * meta.resolution,
            origin_y=meta.origin_y - shift_y * meta.resolution,
            tile_size=size,
            frame=meta.frame,
        )
        grown = OccupancyGrid(grown_meta)
        grown.data[shift_y : shift_y + meta.height, shift_x : shift_x + meta.width] = self.data
        return grown

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, OccupancyGrid):
            return NotImplemented
        import numpy as np

        return self.meta == other.meta and np.array_equal(self.data, other.data)

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        known = int((self.data != UNKNOWN).sum())
        return f"OccupancyGrid({self.meta.width}x{self.meta.height}, {known} known)"


def _extent(current: int, needed: int, step: int) -> int:
    """`current` if it reaches `needed`, else `needed` rounded up to whole tiles."""
    return current if needed <= current else -(-needed // step) * step


def tiles_where(meta: GridMeta, mask: npt.NDArray[np.bool_]) -> list[TileIndex]:
    """Indices (tx, ty) of the tiles holding any True cell of `mask` (shape of the grid)."""
    import numpy as np

    size = meta.tile_size
    padded = np.zeros((meta.tiles_y * size, meta.tiles_x * size), dtype=bool)
    padded[: meta.height, : meta.width] = mask
    hits = padded.reshape(meta.tiles_y, size, meta.tiles_x, size).any(axis=(1, 3))
    return [(int(tx), int(ty)) for ty, tx in np.argwhere(hits)]


def changed_tiles(meta: GridMeta, current: Grid, previous: Grid | None) -> list[TileIndex]:
    """Tiles whose cells differ (every tile holding a known cell when `previous` is None)."""
    mask = current != UNKNOWN if previous is None else current != previous
    return tiles_where(meta, mask)


def tile_key(tx: int, ty: int) -> str:
    return f"{TILES_PREFIX}/{tx}/{ty}"


def parse_tile_key(key: str) -> TileIndex | None:
    """(tx, ty) of a ``/tiles/<tx>/<ty>`` key, None for any other key."""
    match = _TILE_KEY.fullmatch(key)
    return (int(match.group(1)), int(match.group(2))) if match else None


def encode_tile_value(grid: OccupancyGrid, tx: int, ty: int, codec: str | None = None) -> Value:
    """The record value of tile (tx, ty) of `grid`."""
    tile = grid.tile(tx, ty)
    codec = default_codec() if codec is None else codec
    rows, cols = tile.shape
    data = encode_tile(tile, codec)
    return {"tx": tx, "ty": ty, "codec": codec, "rows": rows, "cols": cols, "data": data}


def decode_tile_value(meta: GridMeta, key: str, value: object) -> tuple[TileIndex, Grid]:
    """The index and cells of a tile record under `meta`; `GridError` / `TileCodecError`."""
    index = parse_tile_key(key)
    if index is None:
        raise GridError(f"{key!r} is not a tile key (/tiles/<tx>/<ty>)")
    if not isinstance(value, dict):
        raise GridError(f"tile {key} must be a JSON object")
    missing = [n for n in ("tx", "ty", "codec", "rows", "cols", "data") if n not in value]
    if missing:
        raise GridError(f"tile {key} lacks {', '.join(missing)}")
    if (value["tx"], value["ty"]) != index or not all(map(_is_int, (value["tx"], value["ty"]))):
        raise GridError(f"tile {key} says tx={value['tx']!r}, ty={value['ty']!r}")
    tx, ty = index
    if not meta.has_tile(tx, ty):
        raise GridError(f"tile {key} is outside the {meta.tiles_x}x{meta.tiles_y} tile layout")
    shape = meta.tile_shape(tx, ty)
    if (value["rows"], value["cols"]) != shape:
        raise GridError(f"tile {key} is {value['rows']!r}x{value['cols']!r}, layout says {shape}")
    cells = decode_tile(value["codec"], value["data"], shape[0], shape[1])
    if cells.size and (cells.min() < UNKNOWN or cells.max() > OCCUPIED_MAX):
        raise GridError(f"tile {key} holds cells outside -1..100")
    return index, cells


def topic_of(store: WorldStore | TopicStore, topic: str) -> TopicStore:
    """The topic handle of `store` (subscribing a node to `topic`), or `store` itself if it is
    already one topic."""
    if hasattr(store, "put"):
        return store  # type: ignore[return-value]
    world: Any = store
    world.subscribe(topic)
    handle: TopicStore = world.topic(topic)
    return handle


# -- publishing --------------------------------------------------------------------------------


@dataclass(slots=True)
class PublishStats:
    """What publishers have done so far (cumulative)."""

    publishes: int = 0  # flushes that wrote something
    tiles: int = 0  # tile records written
    deleted: int = 0  # stale tile keys deleted on re-tiling
    metas: int = 0  # meta records written
    bytes: int = 0  # compressed tile data written
    deferred: int = 0  # publish calls held back by the rate cap
    coalesced: int = 0  # held-back calls replaced by a later one before their flush


class GridPublisher:
    """Publishes a grid as tile records, writing only tiles that changed since the last flush,
    at most `max_rate_hz` flushes a second.

    `publish(grid)` flushes at once when the rate allows; otherwise the grid is held and
    flushed when the next slot comes (an asyncio timer, when a loop runs; else at the next
    `publish` or `flush` call). A later call replaces a held grid: states are coalesced, never
    lost, since a flush diffs the latest grid against what was last sent. The publisher reads
    the grid at flush time (it keeps a reference, and a copy of what it sent).
    """

    def __init__(
        self,
        store: WorldStore | TopicStore,
        *,
        max_rate_hz: float = DEFAULT_RATE_HZ,
        codec: str | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not max_rate_hz > 0:
            raise GridError(f"max_rate_hz must be positive, got {max_rate_hz!r}")
        self._topic = topic_of(store, TOPIC)
        self._period = 1.0 / max_rate_hz
        self._codec = default_codec() if codec is None else codec
        import numpy as np

        encode_tile(np.zeros((1, 1), np.int8), self._codec)  # unknown codec: fail now
        self._clock = clock
        self._last_flush = -math.inf
        self._pending: OccupancyGrid | None = None
        self._timer: asyncio.TimerHandle | None = None
        self._meta: GridMeta | None = None
        self._sent: Grid | None = None  # cells as last written
        self._floored: Grid | None = None  # as subscribers decode them (codec "zstdq5")
        self._written: set[TileIndex] | None = None  # tile keys held in the store
        self.stats = PublishStats()

    @property
    def pending(self) -> bool:
        """True while a grid waits for its slot."""
        return self._pending is not None

    def publish(self, grid: OccupancyGrid) -> list[TileIndex] | None:
        """Publish `grid` now if the rate cap allows (returning the tiles written), else hold
        it for the next slot (returning None)."""
        if self._pending is not None:
            self.stats.coalesced += 1
        self._pending = grid
        wait = self._last_flush + self._period - self._clock()
        if wait <= 0:
            return self.flush()
        self.stats.deferred += 1
        self._schedule(wait)
        return None

    def flush(self) -> list[TileIndex]:
        """Write the held grid now, whatever the rate; the tiles written (none if none held)."""
        self._cancel_timer()
        grid, self._pending = self._pending, None
        if grid is None:
            return []
        self._last_flush = self._clock()
        return self._write(grid)

    def close(self) -> None:
        """Flush a held grid and stop the timer."""
        self.flush()

    def _schedule(self, wait: float) -> None:
        if self._timer is not None:
            return
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            return  # no loop: the next publish() or flush() writes it
        self._timer = loop.call_later(wait, self._on_timer)

    def _on_timer(self) -> None:
        self._timer = None
        try:
            self.flush()
        except Exception:
            log.exception("publishing the held grid failed")

    def _cancel_timer(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def _write(self, grid: OccupancyGrid) -> list[TileIndex]:
        meta = grid.meta
        if grid.data.shape != (meta.height, meta.width) or grid.data.dtype != "int8":
            raise GridError("grid data must be int8 of the meta's height x width")
        if grid.data.min() < UNKNOWN or grid.data.max() > OCCUPIED_MAX:
            raise GridError("grid cells must be -1 (unknown) or 0..100: not published")
        items: list[tuple[str, Value]] = []
        written = self._written
        if written is None:  # first flush: tiles a previous run left are ours to replace
            written = {i for k in self._topic.keys(TILES_PREFIX) if (i := parse_tile_key(k))}
        retile = meta != self._meta
        if retile:
            items.append((META_KEY, meta.to_value()))
            tiles = changed_tiles(meta, grid.data, None)
            stale = sorted(written - set(tiles), key=lambda i: (i[1], i[0]))
        else:
            tiles = changed_tiles(meta, grid.data, self._sent)
            stale = []
        floored = self._floored_changes(grid, tiles, retile) if self._codec == ZSTDQ5 else None
        if floored is not None:
            tiles = list(floored)
        for tx, ty in tiles:
            items.append((tile_key(tx, ty), encode_tile_value(grid, tx, ty, self._codec)))
        self._put(items)
        for tx, ty in stale:
            self._topic.delete(tile_key(tx, ty))
        self._written = (written - set(stale)) | set(tiles)
        if floored is not None:
            self._commit_floored(grid, floored, retile)
        self._meta, self._sent = meta, grid.data.copy()
        stats = self.stats
        stats.metas += retile
        stats.tiles += len(tiles)
        stats.deleted += len(stale)
        stats.bytes += sum(len(value["data"]) for key, value in items if key != META_KEY)
        stats.publishes += bool(items or stale)
        return tiles

    def _floored_changes(
        self, grid: OccupancyGrid, tiles: list[TileIndex], retile: bool
    ) -> dict[TileIndex, Grid]:
        """Of the `tiles` whose cells changed, those whose floored cells ("zstdq5") changed,
        with them: a change within 5 points of occupancy sends nothing."""
        import numpy as np

        previous = None if retile else self._floored
        changed = {}
        for index in tiles:
            cells = quantise(grid.tile(*index))
            if previous is None or not np.array_equal(
                cells, previous[grid.meta.tile_slices(*index)]
            ):
                changed[index] = cells
        return changed

    def _commit_floored(
        self, grid: OccupancyGrid, written: dict[TileIndex, Grid], retile: bool
    ) -> None:
        """Remember the floored cells of the tiles just written (all of them on re-tiling)."""
        import numpy as np

        if retile or self._floored is None:
            self._floored = np.full(grid.data.shape, UNKNOWN, np.int8)
        for index, cells in written.items():
            self._floored[grid.meta.tile_slices(*index)] = cells

    def _put(self, items: list[tuple[str, Value]]) -> None:
        if not items:
            return
        for key, value in items:
            ontology.check(self._topic.name, key, value)
        put_many = getattr(self._topic, "put_many", None)
        if put_many is not None:
            put_many(items)
        else:
            for key, value in items:
                self._topic.put(key, value)


# -- subscribing -------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class GridUpdate:
    """What changed in a subscriber's grid: these tiles, or everything when `reloaded`."""

    meta: GridMeta | None
    tiles: frozenset[TileIndex]
    reloaded: bool = False

    def merge(self, later: GridUpdate) -> GridUpdate:
        return GridUpdate(later.meta, self.tiles | later.tiles, self.reloaded or later.reloaded)


Listener = Callable[[GridUpdate], None]


class GridUpdates:
    """``async for update in subscriber.updates()``: updates merged while the reader is busy."""

    def __init__(self, on_close: Callable[[GridUpdates], None]) -> None:
        self._pending: GridUpdate | None = None
        self._ready = asyncio.Event()
        self._closed = False
        self._on_close = on_close

    def push(self, update: GridUpdate) -> None:
        if self._closed:
            return
        self._pending = update if self._pending is None else self._pending.merge(update)
        self._ready.set()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._ready.set()
            self._on_close(self)

    def __aiter__(self) -> GridUpdates:
        return self

    async def __anext__(self) -> GridUpdate:
        while True:
            if self._pending is not None:
                update, self._pending = self._pending, None
                self._ready.clear()
                return update
            if self._closed:
                raise StopAsyncIteration
            await self._ready.wait()


class GridSubscriber:
    """Assembles the grid published on topic ``map`` from the tile records the local store
    holds, and keeps it current from a watch.

    ``async with GridSubscriber(node) as sub:`` loads what is held and starts watching;
    `grid` is the assembled `OccupancyGrid` (None until a meta is held). Listeners (callbacks,
    or the async iterator `updates()`) hear which tiles changed. A malformed tile or meta is
    skipped and counted in `malformed` (the reason per key in `problems`), never raised; during
    a re-tiling, tiles of the old layout that do not fit the new one are counted there too.
    """

    def __init__(self, store: WorldStore | TopicStore) -> None:
        self._topic = topic_of(store, TOPIC)
        self.grid: OccupancyGrid | None = None
        self.malformed = 0
        self.problems: dict[str, str] = {}
        self._listeners: list[Listener] = []
        self._iterators: list[GridUpdates] = []
        self._watch: ChangeStream | None = None
        self._task: asyncio.Task[None] | None = None

    @property
    def meta(self) -> GridMeta | None:
        return self.grid.meta if self.grid is not None else None

    # -- lifecycle

    async def start(self) -> None:
        """Watch (first, so nothing is missed), then load what the store holds."""
        if self._task is not None:
            return
        self._watch = self._topic.watch("/")
        self._notify(self.load())
        self._task = asyncio.create_task(self._run(self._watch), name="grid-subscriber")

    async def close(self) -> None:
        if self._watch is not None:
            self._watch.close()
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        for iterator in list(self._iterators):
            iterator.close()

    async def __aenter__(self) -> GridSubscriber:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # -- listeners

    def add_listener(self, listener: Listener) -> Callable[[], None]:
        """Call `listener(update)` after each change; returns a function that removes it."""
        self._listeners.append(listener)
        return lambda: self._listeners.remove(listener) if listener in self._listeners else None

    def updates(self) -> GridUpdates:
        """An async iterator of updates from now on (close it, or close the subscriber)."""
        iterator = GridUpdates(self._iterators.remove)
        self._iterators.append(iterator)
        return iterator

    def _notify(self, update: GridUpdate | None) -> None:
        if update is None:
            return
        for listener in list(self._listeners):
            try:
                listener(update)
            except Exception:
                log.exception("a grid listener failed")
        for iterator in self._iterators:
            iterator.push(update)

    async def _run(self, watch: ChangeStream) -> None:
        get_nowait = getattr(watch, "get_nowait", None)
        async for change in watch:
            update = self.apply(change)
            while get_nowait is not None and (more := get_nowait()) is not None:
                later = self.apply(more)  # drain what is waiting: one notification
                if later is not None:
                    update = later if update is None else update.merge(later)
            self._notify(update)

    # -- assembling

    def load(self) -> GridUpdate:
        """Rebuild the grid from every record held (the meta, then each tile)."""
        entry = self._topic.get(META_KEY)
        meta = self._read_meta(entry.value if entry is not None else None)
        self.grid = OccupancyGrid(meta) if meta is not None else None
        if self.grid is not None:
            for key in self._topic.keys(TILES_PREFIX):
                tile = self._topic.get(key)
                self._apply_tile(key, tile.value if tile is not None else None)
        return GridUpdate(meta, frozenset(), reloaded=True)

    def apply(self, change: KeyChanged) -> GridUpdate | None:
        """Apply one change of the topic; what changed in the grid, None if nothing did."""
        value = change.entry.value if change.entry is not None else None
        if change.key == META_KEY:
            meta = self._read_meta(value)
            if meta == self.meta:
                return None
            return self.load()
        if self.grid is None:
            return None  # tiles before the meta: `load` places them when the meta comes
        index = self._apply_tile(change.key, value)
        return GridUpdate(self.grid.meta, frozenset({index})) if index is not None else None

    def _read_meta(self, value: object) -> GridMeta | None:
        if value is None:
            return None
        try:
            meta = GridMeta.from_value(value)
        except GridError as exc:
            self._problem(META_KEY, str(exc))
            return self.meta  # keep the map we have rather than none
        self.problems.pop(META_KEY, None)
        return meta

    def _apply_tile(self, key: str, value: object) -> TileIndex | None:
        grid = self.grid
        assert grid is not None
        index = parse_tile_key(key)
        if index is None:
            if key.startswith(TILES_PREFIX + "/"):
                self._problem(key, f"{key!r} is not a tile key")
            return None
        if value is None:  # deleted: nothing known there
            if not grid.meta.has_tile(*index):
                return None
            grid.tile(*index)[...] = UNKNOWN
            self.problems.pop(key, None)
            return index
        try:
            index, cells = decode_tile_value(grid.meta, key, value)
        except (GridError, TileCodecError) as exc:
            self._problem(key, str(exc))
            return None
        grid.tile(*index)[...] = cells
        self.problems.pop(key, None)
        return index

    def _problem(self, key: str, reason: str) -> None:
        self.malformed += 1
        self.problems[key] = reason
        log.debug("skipping %s: %s", key, reason)


def assemble(meta: GridMeta, tiles: Iterable[tuple[str, Value]]) -> OccupancyGrid:
    """A grid from tile records (key, value) under `meta`; malformed tiles raise."""
    grid = OccupancyGrid(meta)
    for key, value in tiles:
        index, cells = decode_tile_value(meta, key, value)
        grid.tile(*index)[...] = cells
    return grid
