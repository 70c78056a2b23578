"""Tile compression of the Annotated 2D Grid: owns the codecs a map tile's ``data`` is stored in.

A tile is a 2-D int8 (or uint8) numpy array, stored as its row-major bytes, compressed:

- ``"zstd1d"``: Zstandard level 1 with the dictionary shipped with the code
  (``tile_dict.zstd`` next to this module, 2 KB, trained by bench/train_tile_dict.py on the
  tiles the robot simulator's mapper publishes). The default: a changed 64x64 tile compresses
  to a few hundred bytes, where a plain frame pays its entropy tables and cold start; the
  dictionary carries both. Measured: 0.99x zlib-6 size on the simulator's tiles (plain zstd 1:
  1.12x); in bench/bench_grid.py 1.07x on the thresholded map (plain: 1.24x) but still 1.10x
  on the graded one (plain: 1.10x), whose values the dictionary's tables fit less well; about
  0.15x zlib-6 CPU (plain: 0.23x).
  Frames declare their content size but not the dictionary ID: the codec name pins the
  dictionary, whose SHA-256 is checked when it is loaded. A new dictionary needs a new codec
  name (tiles stored with this one must keep decoding);
- ``"zstd1"``: Zstandard level 1 without a dictionary, the default when the dictionary file is
  missing or does not match (logged once), and the default of earlier versions;
- ``"zlib6"``: zlib level 6, the fallback when the `zstandard` package cannot be imported.

`decode_tile` accepts all three, checks the decoded size against the tile's ``rows`` x ``cols``
before inflating anything (a zstd frame must declare its content size; zlib output is capped),
and raises `TileCodecError` with a readable reason for any bad input. Codec objects are kept
per thread (zstandard compressors must not be shared by concurrent threads); the dictionary
file is read once, on first use, and numpy is imported with the first tile (not at import: a
console with no map yet does without it).
"""

from __future__ import annotations

import functools
import hashlib
import logging
import threading
import zlib
from importlib import resources
from types import ModuleType
from typing import TYPE_CHECKING, Any, Final

try:  # the fallback codec keeps the grid working where zstandard is not installed
    import zstandard as _zstd_module

    _zstd: ModuleType | None = _zstd_module
except ImportError:  # pragma: no cover - depends on the environment
    _zstd = None

ZSTD1D: Final = "zstd1d"
ZSTD1: Final = "zstd1"
ZLIB6: Final = "zlib6"
CODECS: Final = (ZSTD1D, ZSTD1, ZLIB6)
TILE_CELLS_MAX: Final = 1 << 22  # cells of one tile (2048 x 2048): refuse anything larger

# The dictionary of "zstd1d" (bench/train_tile_dict.py writes it): its file, ID and SHA-256.
TILE_DICT_FILE: Final = "tile_dict.zstd"
TILE_DICT_ID: Final = 0x9D1E
TILE_DICT_SHA256: Final = "cadb0f54f14b5576e0cc71cd277c3ed8a2c04858b185bbe41dfce5bccb876adc"
TILE_DICT_BYTES_MAX: Final = 16 * 1024

log = logging.getLogger(__name__)
_local = threading.local()


class TileCodecError(ValueError):
    """A tile cannot be encoded or decoded (unknown codec, corrupt data, wrong size)."""


def zstd_available() -> bool:
    return _zstd is not None


def dictionary_available() -> bool:
    """True when ``"zstd1d"`` can be used: zstandard imports and the shipped dictionary loads."""
    return _zstd is not None and _dictionary() is not None


def default_codec() -> str:
    """``"zstd1d"`` when zstandard imports and the shipped dictionary loads, else ``"zstd1"``
    (zstandard without the dictionary), else ``"zlib6"``."""
    if _zstd is None:
        return ZLIB6
    return ZSTD1D if _dictionary() is not None else ZSTD1


def _load_dictionary() -> bytes | None:
    """The bytes of the shipped dictionary, None (logged) if missing or not the expected one."""
    if _zstd is None:
        return None
    try:
        data = resources.files(__package__ or "wmds.services").joinpath(TILE_DICT_FILE)
        raw = data.read_bytes()
    except (OSError, ValueError) as exc:
        log.warning("tile dictionary %s cannot be read (%s): using %s", TILE_DICT_FILE, exc, ZSTD1)
        return None
    if len(raw) > TILE_DICT_BYTES_MAX or hashlib.sha256(raw).hexdigest() != TILE_DICT_SHA256:
        log.warning("tile dictionary %s is not the expected one: using %s", TILE_DICT_FILE, ZSTD1)
        return None
    try:
        dict_id = _zstd.ZstdCompressionDict(raw).dict_id()
    except _zstd.ZstdError as exc:  # pragma: no cover - the hash matched a valid dictionary
        log.warning("tile dictionary %s is corrupt (%s): using %s", TILE_DICT_FILE, exc, ZSTD1)
        return None
    if dict_id != TILE_DICT_ID:  # pragma: no cover - the hash matched the expected dictionary
        log.warning("tile dictionary %s has ID %d: using %s", TILE_DICT_FILE, dict_id, ZSTD1)
        return None
    return raw


@functools.cache
def _dictionary() -> bytes | None:
    """The shipped dictionary, loaded once (None: unavailable, ``"zstd1d"`` is not used)."""
    return _load_dictionary()


if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt

    Tile = npt.NDArray[np.int8] | npt.NDArray[np.uint8]


def encode_tile(tile: Tile, codec: str | None = None) -> bytes:
    """The compressed row-major bytes of a 2-D int8/uint8 tile in `codec` (default: best)."""
    import numpy as np

    codec = default_codec() if codec is None else codec
    if not isinstance(tile, np.ndarray) or tile.ndim != 2:
        raise TileCodecError("a tile must be a 2-D numpy array")
    if tile.dtype not in (np.int8, np.uint8):
        raise TileCodecError(f"a tile must be int8 or uint8, not {tile.dtype}")
    if tile.size == 0 or tile.size > TILE_CELLS_MAX:
        raise TileCodecError(f"a tile must hold 1 to {TILE_CELLS_MAX} cells, not {tile.size}")
    raw = tile.tobytes(order="C")
    if codec == ZSTD1D:
        return _zstd_dict_compressor().compress(raw)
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
    dtype: type[np.int8] | type[np.uint8] | None = None,
) -> Tile:
    """The `rows` x `cols` tile compressed in `data` (int8 unless `dtype` says uint8);
    `TileCodecError` if anything is off."""
    import numpy as np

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
    if codec == ZSTD1D:
        raw = _zstd_decode(payload, cells, ZSTD1D)
    elif codec == ZSTD1:
        raw = _zstd_decode(payload, cells, ZSTD1)
    elif codec == ZLIB6:
        raw = _zlib_decode(payload, cells)
    else:
        raise TileCodecError(f"unknown tile codec {codec!r} (known: {', '.join(CODECS)})")
    if len(raw) != cells:
        raise TileCodecError(f"tile data holds {len(raw)} cells, expected {rows} x {cols}")
    return np.frombuffer(raw, dtype=np.int8 if dtype is None else dtype).reshape(rows, cols).copy()


def _zstd_decode(payload: bytes, cells: int, codec: str) -> bytes:
    if _zstd is None:
        raise TileCodecError(
            f"tile codec {codec!r} needs the zstandard package, not installed here"
        )
    decompressor = _zstd_dict_decompressor() if codec == ZSTD1D else _zstd_decompressor()
    try:
        size = _zstd.frame_content_size(payload)
    except _zstd.ZstdError as exc:
        raise TileCodecError(f"tile data is not a zstd frame: {exc}") from None
    if size != cells:  # -1: size not declared; either way nothing is inflated
        raise TileCodecError(f"zstd tile declares {size} bytes, expected {cells}")
    try:
        return decompressor.decompress(payload, max_output_size=cells)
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


def _thread_dictionary() -> Any:
    """This thread's `ZstdCompressionDict` of the shipped dictionary (TileCodecError if none)."""
    zdict = getattr(_local, "dictionary", None)
    if zdict is None:
        raw = _dictionary()
        if _zstd is None or raw is None:
            raise TileCodecError(
                f"tile codec {ZSTD1D!r} needs the dictionary {TILE_DICT_FILE}, not loaded here"
            )
        zdict = _local.dictionary = _zstd.ZstdCompressionDict(raw)
    return zdict


def _zstd_dict_compressor() -> Any:
    compressor = getattr(_local, "dict_compressor", None)
    if compressor is None:
        zdict = _thread_dictionary()  # TileCodecError without zstandard or the dictionary
        assert _zstd is not None
        zdict.precompute_compress(level=1)
        compressor = _local.dict_compressor = _zstd.ZstdCompressor(
            level=1, dict_data=zdict, write_content_size=True, write_dict_id=False
        )
    return compressor


def _zstd_dict_decompressor() -> Any:
    decompressor = getattr(_local, "dict_decompressor", None)
    if decompressor is None:
        zdict = _thread_dictionary()
        assert _zstd is not None
        decompressor = _zstd.ZstdDecompressor(dict_data=zdict)
        _local.dict_decompressor = decompressor
    return decompressor
