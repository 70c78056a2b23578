"""Tile compression of the Annotated 2D Grid: owns the codecs a map tile's ``data`` is stored in.

A tile is a 2-D int8 (or uint8) numpy array, stored as its row-major bytes, compressed:

- ``"zstdq5"``, the default, lossy: each occupancy 0..100 floored to a multiple of 5 (-1,
  unknown, kept), then Zstandard level 1 with a second shipped dictionary (``tile_dict_q5.zstd``,
  2 KB, trained by ``bench/train_tile_dict.py --q5`` on the simulator's tiles so floored, never
  on bench/bench_grid.py's map). What it loses: up to 4 points of occupancy, always toward
  free; what it keeps: every test ``cell >= t`` or ``cell < t`` with `t` a multiple of 5 (the
  console's occupied 65, the planner's obstacle 50, exploration's free 25, localisation's 65)
  answers the same on the decoded cells, unknown stays unknown, and a thresholded map
  (0 / 100 / -1) is unchanged. A test ``cell <= t`` may not (26..29 decode as 25). int8 tiles
  only. Measured (docs/performance.md): in bench/bench_grid.py 0.89x zlib-6 record bytes on the
  graded map, 1.08x on the thresholded one, at 0.2-0.3x zlib-6's CPU (the flooring is one
  `bytes.translate` pass); 0.90-0.93x on the simulator's own map traffic. No lossless zstd
  setting reached 1.05x on the graded map under 0.35x CPU;
- ``"zstd1d"``: Zstandard level 1 with the dictionary shipped with the code
  (``tile_dict.zstd`` next to this module, 2 KB, trained by bench/train_tile_dict.py on the
  tiles the robot simulator's mapper publishes). The default before ``"zstdq5"``, and its
  fallback when that dictionary cannot be loaded: a changed 64x64 tile compresses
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

`decode_tile` accepts all four (a ``"zstdq5"`` tile decodes to its floored cells), checks the
decoded size against the tile's ``rows`` x ``cols`` before inflating anything (a zstd frame must
declare its content size; zlib output is capped), and raises `TileCodecError` with a readable
reason for any bad input: a node of an earlier version, which does not know ``"zstdq5"``, counts
such a tile as malformed (`GridSubscriber.problems` names the codec) and keeps the rest.
Codec objects are kept per thread (zstandard compressors must not be shared by concurrent
threads); each dictionary file is read once, on first use, and numpy is imported with the
first tile (not at import: a console with no map yet does without it).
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

ZSTDQ5: Final = "zstdq5"
ZSTD1D: Final = "zstd1d"
ZSTD1: Final = "zstd1"
ZLIB6: Final = "zlib6"
CODECS: Final = (ZSTDQ5, ZSTD1D, ZSTD1, ZLIB6)
LOSSLESS: Final = (ZSTD1D, ZSTD1, ZLIB6)  # decode to exactly the cells encoded
QUANTUM: Final = 5  # ``"zstdq5"`` floors occupancy to multiples of this (percent)
TILE_CELLS_MAX: Final = 1 << 22  # cells of one tile (2048 x 2048): refuse anything larger

# The dictionary of "zstd1d" (bench/train_tile_dict.py writes it): its file, ID and SHA-256.
TILE_DICT_FILE: Final = "tile_dict.zstd"
TILE_DICT_ID: Final = 0x9D1E
TILE_DICT_SHA256: Final = "cadb0f54f14b5576e0cc71cd277c3ed8a2c04858b185bbe41dfce5bccb876adc"
TILE_DICT_BYTES_MAX: Final = 16 * 1024
# The dictionary of "zstdq5" (bench/train_tile_dict.py --q5 writes it).
Q5_DICT_FILE: Final = "tile_dict_q5.zstd"
Q5_DICT_ID: Final = 0x9D1F
Q5_DICT_SHA256: Final = "7e572c038ad0f877f416907864ee8081bff6e84fb17d56e827e9b4f06b1730ea"

# bytes.translate table of the floor to QUANTUM: int8 cells as their unsigned bytes; negative
# ones (-1, unknown) are kept.
Q5_TABLE: Final = bytes(v - v % QUANTUM if v < 128 else v for v in range(256))

log = logging.getLogger(__name__)
_local = threading.local()


class TileCodecError(ValueError):
    """A tile cannot be encoded or decoded (unknown codec, corrupt data, wrong size)."""


def zstd_available() -> bool:
    return _zstd is not None


def dictionary_available() -> bool:
    """True when ``"zstd1d"`` can be used: zstandard imports and the shipped dictionary loads."""
    return _zstd is not None and _dictionary() is not None


def q5_dictionary_available() -> bool:
    """True when ``"zstdq5"`` can be used: zstandard imports and its dictionary loads."""
    return _zstd is not None and _q5_dictionary() is not None


def default_codec() -> str:
    """``"zstdq5"`` when zstandard imports and its dictionary loads, else ``"zstd1d"`` (the
    lossless dictionary), else ``"zstd1"`` (zstandard without a dictionary), else ``"zlib6"``."""
    if _zstd is None:
        return ZLIB6
    if _q5_dictionary() is not None:
        return ZSTDQ5
    return ZSTD1D if _dictionary() is not None else ZSTD1


def _load_dictionary() -> bytes | None:
    """The bytes of the ``"zstd1d"`` dictionary, None (logged) if missing or not the expected
    one."""
    return _read_dictionary(TILE_DICT_FILE, TILE_DICT_SHA256, TILE_DICT_ID, ZSTD1)


def _load_q5_dictionary() -> bytes | None:
    """The bytes of the ``"zstdq5"`` dictionary, None (logged) if missing or not the expected
    one."""
    return _read_dictionary(Q5_DICT_FILE, Q5_DICT_SHA256, Q5_DICT_ID, ZSTD1D)


def _read_dictionary(name: str, sha256: str, expected_id: int, instead: str) -> bytes | None:
    if _zstd is None:
        return None
    try:
        data = resources.files(__package__ or "wmds.services").joinpath(name)
        raw = data.read_bytes()
    except (OSError, ValueError) as exc:
        log.warning("tile dictionary %s cannot be read (%s): using %s", name, exc, instead)
        return None
    if len(raw) > TILE_DICT_BYTES_MAX or hashlib.sha256(raw).hexdigest() != sha256:
        log.warning("tile dictionary %s is not the expected one: using %s", name, instead)
        return None
    try:
        dict_id = _zstd.ZstdCompressionDict(raw).dict_id()
    except _zstd.ZstdError as exc:  # pragma: no cover - the hash matched a valid dictionary
        log.warning("tile dictionary %s is corrupt (%s): using %s", name, exc, instead)
        return None
    if dict_id != expected_id:  # pragma: no cover - the hash matched the expected dictionary
        log.warning("tile dictionary %s has ID %d: using %s", name, dict_id, instead)
        return None
    return raw


@functools.cache
def _dictionary() -> bytes | None:
    """The ``"zstd1d"`` dictionary, loaded once (None: unavailable, the codec is not used)."""
    return _load_dictionary()


@functools.cache
def _q5_dictionary() -> bytes | None:
    """The ``"zstdq5"`` dictionary, loaded once (None: unavailable, the codec is not used)."""
    return _load_q5_dictionary()


if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt

    Tile = npt.NDArray[np.int8] | npt.NDArray[np.uint8]


def quantise(tile: npt.NDArray[np.int8]) -> npt.NDArray[np.int8]:
    """The cells ``"zstdq5"`` stores for int8 `tile`: occupancy floored to a multiple of
    `QUANTUM`, negative cells (unknown) kept."""
    import numpy as np

    raw = np.ascontiguousarray(tile, dtype=np.int8).tobytes().translate(Q5_TABLE)
    return np.frombuffer(raw, dtype=np.int8).reshape(tile.shape).copy()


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
    if codec == ZSTDQ5:
        if tile.dtype != np.int8:
            raise TileCodecError(f"tile codec {ZSTDQ5!r} quantises occupancy: int8 tiles only")
        # One C pass over the bytes: cheaper than a numpy lookup (which widens the indices).
        return _compressor(ZSTDQ5).compress(raw.translate(Q5_TABLE))
    if codec in (ZSTD1D, ZSTD1):
        return _compressor(codec).compress(raw)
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
    if codec in (ZSTDQ5, ZSTD1D, ZSTD1):
        assert isinstance(codec, str)
        raw = _zstd_decode(payload, cells, codec)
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
    decompressor = _decompressor(codec)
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


# -- this thread's zstd objects, per codec -----------------------------------------------------


def _thread_dictionary(codec: str) -> Any:
    """This thread's `ZstdCompressionDict` for `codec` (TileCodecError if not loaded here)."""
    dicts: dict[str, Any] = _local.__dict__.setdefault("dictionaries", {})
    zdict = dicts.get(codec)
    if zdict is None:
        name, raw = (
            (Q5_DICT_FILE, _q5_dictionary()) if codec == ZSTDQ5 else (TILE_DICT_FILE, _dictionary())
        )
        if _zstd is None or raw is None:
            raise TileCodecError(
                f"tile codec {codec!r} needs the dictionary {name}, not loaded here"
            )
        zdict = dicts[codec] = _zstd.ZstdCompressionDict(raw)
    return zdict


def _compressor(codec: str) -> Any:
    compressors: dict[str, Any] = _local.__dict__.setdefault("compressors", {})
    compressor = compressors.get(codec)
    if compressor is None:
        # TileCodecError without the dictionary (or without zstandard, which it needs)
        zdict = None if codec == ZSTD1 else _thread_dictionary(codec)
        if _zstd is None:
            raise TileCodecError(f"tile codec {codec!r} needs the zstandard package")
        if zdict is None:
            compressor = _zstd.ZstdCompressor(level=1, write_content_size=True)
        else:
            zdict.precompute_compress(level=1)
            compressor = _zstd.ZstdCompressor(
                level=1, dict_data=zdict, write_content_size=True, write_dict_id=False
            )
        compressors[codec] = compressor
    return compressor


def _decompressor(codec: str) -> Any:
    decompressors: dict[str, Any] = _local.__dict__.setdefault("decompressors", {})
    decompressor = decompressors.get(codec)
    if decompressor is None:
        assert _zstd is not None
        if codec == ZSTD1:
            decompressor = _zstd.ZstdDecompressor()
        else:
            decompressor = _zstd.ZstdDecompressor(dict_data=_thread_dictionary(codec))
        decompressors[codec] = decompressor
    return decompressor
