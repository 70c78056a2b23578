"""Tests of `wmds.services.tilecodec`: round trips in both codecs, the fallback, bad input."""

from __future__ import annotations

import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from wmds.services import tilecodec
from wmds.services.tilecodec import (
    CODECS,
    ZLIB6,
    ZSTD1,
    TileCodecError,
    decode_tile,
    default_codec,
    encode_tile,
)

tiles = hnp.arrays(
    dtype=np.int8,
    shape=st.tuples(st.integers(1, 70), st.integers(1, 70)),
    elements=st.integers(-1, 100),
)


@settings(max_examples=60, deadline=None)
@given(tile=tiles, codec=st.sampled_from(CODECS))
def test_round_trip(tile: np.ndarray, codec: str) -> None:
    data = encode_tile(tile, codec)
    back = decode_tile(codec, data, *tile.shape)
    assert back.dtype == np.int8
    assert np.array_equal(back, tile)


def test_uint8_tiles_round_trip() -> None:
    tile = np.arange(64 * 64, dtype=np.uint32).reshape(64, 64).astype(np.uint8)
    data = encode_tile(tile, ZSTD1)
    assert np.array_equal(decode_tile(ZSTD1, data, 64, 64, dtype=np.uint8), tile)


def test_zstd_is_the_default_and_compresses() -> None:
    assert default_codec() == ZSTD1
    tile = np.full((64, 64), -1, np.int8)
    assert len(encode_tile(tile)) < 64


def test_zlib_fallback_when_zstandard_is_missing(monkeypatch: pytest.MonkeyPatch) -> None:
    tile = np.zeros((8, 8), np.int8)
    zstd_data = encode_tile(tile, ZSTD1)
    monkeypatch.setattr(tilecodec, "_zstd", None)
    assert default_codec() == ZLIB6
    assert not tilecodec.zstd_available()
    data = encode_tile(tile)
    assert np.array_equal(decode_tile(ZLIB6, data, 8, 8), tile)
    with pytest.raises(TileCodecError, match="needs the zstandard package"):
        decode_tile(ZSTD1, zstd_data, 8, 8)


@pytest.mark.parametrize(
    ("codec", "data", "rows", "cols", "match"),
    [
        ("lz4", b"x", 1, 1, "unknown tile codec"),
        (ZSTD1, "text", 1, 1, "must be bytes"),
        (ZSTD1, b"", 0, 1, "rows must be a positive integer"),
        (ZSTD1, b"", 1, True, "cols must be a positive integer"),
        (ZSTD1, b"garbage", 2, 2, "not a zstd frame"),
        (ZLIB6, b"garbage", 2, 2, "corrupt zlib"),
        (ZSTD1, b"", 5000, 5000, "over"),
    ],
)
def test_bad_input_is_a_clear_error(
    codec: str, data: object, rows: object, cols: object, match: str
) -> None:
    with pytest.raises(TileCodecError, match=match):
        decode_tile(codec, data, rows, cols)


def test_wrong_sizes_are_refused_before_inflating() -> None:
    tile = np.zeros((64, 64), np.int8)
    for codec in CODECS:
        with pytest.raises(TileCodecError):
            decode_tile(codec, encode_tile(tile, codec), 32, 32)  # declares 4096, expected 1024
        with pytest.raises(TileCodecError):
            decode_tile(codec, encode_tile(tile[:8], codec), 64, 64)  # too little
    bomb = zlib.compress(bytes(10_000_000), 6)
    with pytest.raises(TileCodecError, match="inflates beyond"):
        decode_tile(ZLIB6, bomb, 64, 64)
    with pytest.raises(TileCodecError, match="trailing"):
        decode_tile(ZLIB6, zlib.compress(bytes(16), 6) + b"x", 4, 4)
    with pytest.raises(TileCodecError, match="truncated"):
        decode_tile(ZLIB6, zlib.compress(bytes(range(16)), 6)[:-3], 4, 4)


def test_truncated_zstd_payload() -> None:
    # No checksum (datagrams are sealed with an AEAD): a damaged frame is caught by its
    # structure and size only.
    data = encode_tile(np.arange(256, dtype=np.uint8).reshape(16, 16), ZSTD1)
    with pytest.raises(TileCodecError):
        decode_tile(ZSTD1, data[:-10], 16, 16, dtype=np.uint8)


def test_encode_refuses_what_is_not_a_tile() -> None:
    with pytest.raises(TileCodecError, match="2-D"):
        encode_tile(np.zeros(4, np.int8))
    with pytest.raises(TileCodecError, match="int8 or uint8"):
        encode_tile(np.zeros((2, 2), np.int16))  # type: ignore[arg-type]
    with pytest.raises(TileCodecError, match="unknown tile codec"):
        encode_tile(np.zeros((2, 2), np.int8), "brotli")
