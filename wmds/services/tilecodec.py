"""Tile compression of the Annotated 2D Grid: owns the codecs a map tile's ``data`` is stored in.

A tile is a 2-D int8 (or uint8) numpy array, stored as its row-major bytes, compressed:

- ``"zstd1"``: Zstandard level 1 (the default; measured in bench/bench_grid.py at zlib-6 size
  for a fraction of its CPU);
- ``"zlib6"``: zlib level 6, the fallback when the `zstandard` package cannot be imported.

`decode_tile` accepts both, checks the decoded size against the tile's ``rows`` x ``cols``
before inflating anything (a zstd frame must declare its content size; zlib output is capped),
and raises `TileCodecError` with a readable reason for any bad input. Codec objects are kept
per thread (zstandard compressors must not be shared by concurrent threads).
"""

from __future__ import annotations

import threading
import zlib
from types import ModuleType
from typing import Any, Final

import numpy as np
import numpy.typing as npt

try:  # the fallback codec keeps the grid working where zstandard is not installed
    import zstandard as _zstd_module

    _zstd: ModuleType | None = _zstd_module
except ImportError:  # pragma: no cover - depends on the environment
    _zstd = None

ZSTD1: Final = "zstd1"
ZLIB6: Final = "zlib6"
CODECS: Final = (ZSTD1, ZLIB6)
TILE_CELLS_MAX: Final = 1 << 22  # cells of one tile (2048 x 2048): refuse anything larger

_local = threading.local()


class TileCodecError(ValueError):
    """A tile cannot be encoded or decoded (unknown codec, corrupt data, wrong size)."""


def zstd_available() -> bool:
    return _zstd is not None


def default_codec() -> str:
    """``"zstd1"`` when zstandard can be imported, else ``"zlib6"``."""
    return ZSTD1 if _zstd is not None else ZLIB6


Tile = npt.NDArray[np.int8] | npt.NDArray[np.uint8]


def encode_tile(tile: Tile, codec: str | None = None) -> bytes:
    """The compressed row-major bytes of a 2-D int8/uint8 tile in `codec` (default: best)."""
    codec = default_codec() if codec is None else codec
    if not isinstance(tile, np.ndarray) or tile.ndim != 2:
        raise TileCodecError("a tile must be a 2-D numpy array")
    if tile.dtype not in (np.int8, np.uint8):
        raise TileCodecError(f"a tile must be int8 or uint8, not {tile.dtype}")
    if tile.size == 0 or tile.size > TILE_CELLS_MAX:
        raise TileCodecError(f"a tile must hold 1 to {TILE_CELLS_MAX} cells, not {tile.size}")
    raw = tile.tobytes(order="C")
    if codec == ZSTD1:
        return _zstd_compressor().compress(raw)
    if codec == ZLIB6:
        return zlib.compress(raw, 6)
    raise TileCodecError(f"unknown tile codec {codec!r} (known: {', '.join(CODECS)})")


def decode_tile(
    codec: object,
    data: object,
    rows: object,
    cols: object,
    dtype: type[np.int8] | type[np.uint8] = np.int8,
) -> Tile:
    """The `rows` x `cols` tile compressed in `data`; `TileCodecError` if anything is off."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise TileCodecError(f"tile data must be bytes, not {type(data).__name__}")
    for name, size in (("rows", rows), ("cols", cols)):
        if not isinstance(size, int) or isinstance(size, bool) or size < 1:
            raise TileCodecError(f"tile {name} must be a positive integer, got {size!r}")
    assert isinstance(rows, int) and isinstance(cols, int)
    cells = rows * cols
    if cells > TILE_CELLS_MAX:
        raise TileCodecError(f"a tile of {rows} x {cols} cells is over {TILE_CELLS_MAX} cells")
    payload = bytes(data)
    if codec == ZSTD1:
        raw = _zstd_decode(payload, cells)
    elif codec == ZLIB6:
        raw = _zlib_decode(payload, cells)
    else:
        raise TileCodecError(f"unknown tile codec {codec!r} (known: {', '.join(CODECS)})")
    if len(raw) != cells:
        raise TileCodecError(f"tile data holds {len(raw)} cells, expected {rows} x {cols}")
    return np.frombuffer(raw, dtype=dtype).reshape(rows, cols).copy()


def _zstd_decode(payload: bytes, cells: int) -> bytes:
    if _zstd is None:
        raise TileCodecError("tile codec 'zstd1' needs the zstandard package, not installed here")
    try:
        size = _zstd.frame_content_size(payload)
    except _zstd.ZstdError as exc:
        raise TileCodecError(f"tile data is not a zstd frame: {exc}") from None
    if size != cells:  # -1: size not declared; either way nothing is inflated
        raise TileCodecError(f"zstd tile declares {size} bytes, expected {cells}")
    try:
        return _zstd_decompressor().decompress(payload, max_output_size=cells)
    except _zstd.ZstdError as exc:
        raise TileCodecError(f"corrupt zstd tile data: {exc}") from None


def _zlib_decode(payload: bytes, cells: int) -> bytes:
    inflater = zlib.decompressobj()
    try:
        raw = inflater.decompress(payload, cells)
    except zlib.error as exc:
        raise TileCodecError(f"corrupt zlib tile data: {exc}") from None
    if inflater.unconsumed_tail or not inflater.eof:
        raise TileCodecError(f"zlib tile data is truncated or inflates beyond {cells} bytes")
    if inflater.unused_data:
        raise TileCodecError("zlib tile data has trailing bytes")
    return raw


def _zstd_compressor() -> Any:
    compressor = getattr(_local, "compressor", None)
    if compressor is None:
        assert _zstd is not None
        compressor = _local.compressor = _zstd.ZstdCompressor(level=1, write_content_size=True)
    return compressor


def _zstd_decompressor() -> Any:
    decompressor = getattr(_local, "decompressor", None)
    if decompressor is None:
        assert _zstd is not None
        decompressor = _local.decompressor = _zstd.ZstdDecompressor()
    return decompressor
