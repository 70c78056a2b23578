"""Tests of `wmds.services.tilecodec`: round trips in every codec, old tiles still decoding,
the shipped dictionary, the fallbacks (no dictionary, no zstandard), bad input."""

from __future__ import annotations

import hashlib
import threading
import zlib
from collections.abc import Iterator

import numpy as np
import pytest
import zstandard
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from wmds.services import tilecodec
from wmds.services.tilecodec import (
    CODECS,
    TILE_DICT_BYTES_MAX,
    TILE_DICT_ID,
    TILE_DICT_SHA256,
    ZLIB6,
    ZSTD1,
    ZSTD1D,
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


@pytest.fixture
def fresh_codecs(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Forget the loaded dictionary and this thread's codec objects, before and after."""
    tilecodec._dictionary.cache_clear()
    monkeypatch.setattr(tilecodec, "_local", threading.local())
    yield
    monkeypatch.undo()
    tilecodec._dictionary.cache_clear()


def test_zstd_with_the_dictionary_is_the_default_and_compresses() -> None:
    assert default_codec() == ZSTD1D
    assert tilecodec.dictionary_available()
    tile = np.full((64, 64), -1, np.int8)
    assert len(encode_tile(tile)) < 64
    assert encode_tile(tile) == encode_tile(tile, ZSTD1D)


def test_the_shipped_dictionary_loads_and_is_the_expected_one() -> None:
    raw = tilecodec._load_dictionary()
    assert raw is not None
    assert len(raw) <= TILE_DICT_BYTES_MAX
    assert hashlib.sha256(raw).hexdigest() == TILE_DICT_SHA256
    assert zstandard.ZstdCompressionDict(raw).dict_id() == TILE_DICT_ID
    # Frames do not carry the dictionary ID (the codec name pins the dictionary).
    frame = encode_tile(np.zeros((8, 8), np.int8), ZSTD1D)
    assert zstandard.get_frame_parameters(frame).dict_id == 0
    assert zstandard.frame_content_size(frame) == 64


# Tiles written by earlier versions (and by this one) must keep decoding: fixed payloads.
OLD_TILE = np.full((4, 8), -1, np.int8)
OLD_TILE[1:3, 2:6] = 12
OLD_TILE[2, 3] = 97
OLD_PAYLOADS = {
    ZSTD1: b"(\xb5/\xfd  \xd5\x00\x00\x90\xff\xff\x0c\x0c\x0c\x0c\xff\xff\xff\xff\x0ca"
    b"\xff\xff\xff\xff\xff\xff\x02\x00+\x03\x11\x00\x0b",
    ZLIB6: b"x\x9c\xfb\xff\x1f\x06x\x80\x00L'Bh\x08\x00\x00\x95$\x18\x9e",
    ZSTD1D: b"(\xb5/\xfd  \x95\x00\x00\xc3\x80\x01\xff\xffO23\x1f\x03\xfc3\x03J\xc3+MB",
}


@pytest.mark.parametrize("codec", sorted(OLD_PAYLOADS))
def test_stored_tiles_of_every_codec_still_decode(codec: str) -> None:
    assert np.array_equal(decode_tile(codec, OLD_PAYLOADS[codec], 4, 8), OLD_TILE)


def test_zstd1_fallback_when_the_dictionary_cannot_be_loaded(
    monkeypatch: pytest.MonkeyPatch, fresh_codecs: None
) -> None:
    tile = np.zeros((8, 8), np.int8)
    monkeypatch.setattr(tilecodec, "_load_dictionary", lambda: None)
    assert default_codec() == ZSTD1
    assert not tilecodec.dictionary_available()
    data = encode_tile(tile)
    assert np.array_equal(decode_tile(ZSTD1, data, 8, 8), tile)
    assert np.array_equal(decode_tile(ZSTD1, OLD_PAYLOADS[ZSTD1], 4, 8), OLD_TILE)
    with pytest.raises(TileCodecError, match="needs the dictionary"):
        encode_tile(tile, ZSTD1D)
    with pytest.raises(TileCodecError, match="needs the dictionary"):
        decode_tile(ZSTD1D, OLD_PAYLOADS[ZSTD1D], 4, 8)


def test_a_missing_or_altered_dictionary_file_is_refused(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture, fresh_codecs: None
) -> None:
    monkeypatch.setattr(tilecodec, "TILE_DICT_FILE", "no_such_dict.zstd")
    assert tilecodec._load_dictionary() is None
    assert "cannot be read" in caplog.text
    monkeypatch.undo()
    monkeypatch.setattr(tilecodec, "TILE_DICT_SHA256", "0" * 64)  # as if the file were altered
    assert tilecodec._load_dictionary() is None
    assert "not the expected one" in caplog.text
    assert default_codec() == ZSTD1


def test_dictionary_codec_objects_are_per_thread() -> None:
    rng = np.random.default_rng(5)
    tiles = [rng.integers(-1, 101, (64, 64)).astype(np.int8) for _ in range(8)]
    errors: list[BaseException] = []

    def work() -> None:
        try:
            for _ in range(20):
                for tile in tiles:
                    back = decode_tile(ZSTD1D, encode_tile(tile, ZSTD1D), 64, 64)
                    assert np.array_equal(back, tile)
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=work) for _ in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert not errors


def test_zlib_fallback_when_zstandard_is_missing(
    monkeypatch: pytest.MonkeyPatch, fresh_codecs: None
) -> None:
    tile = np.zeros((8, 8), np.int8)
    zstd_data = encode_tile(tile, ZSTD1)
    dict_data = encode_tile(tile, ZSTD1D)
    monkeypatch.setattr(tilecodec, "_zstd", None)
    tilecodec._dictionary.cache_clear()
    monkeypatch.setattr(tilecodec, "_local", threading.local())
    assert default_codec() == ZLIB6
    assert not tilecodec.zstd_available()
    assert not tilecodec.dictionary_available()
    data = encode_tile(tile)
    assert np.array_equal(decode_tile(ZLIB6, data, 8, 8), tile)
    with pytest.raises(TileCodecError, match="needs the zstandard package"):
        decode_tile(ZSTD1, zstd_data, 8, 8)
    with pytest.raises(TileCodecError, match="needs the zstandard package"):
        decode_tile(ZSTD1D, dict_data, 8, 8)
    with pytest.raises(TileCodecError, match="needs the dictionary"):
        encode_tile(tile, ZSTD1D)


@pytest.mark.parametrize(
    ("codec", "data", "rows", "cols", "match"),
    [
        ("lz4", b"x", 1, 1, "unknown tile codec"),
        (ZSTD1, "text", 1, 1, "must be bytes"),
        (ZSTD1, b"", 0, 1, "rows must be a positive integer"),
        (ZSTD1, b"", 1, True, "cols must be a positive integer"),
        (ZSTD1, b"garbage", 2, 2, "not a zstd frame"),
        (ZSTD1D, b"garbage", 2, 2, "not a zstd frame"),
        (ZSTD1D, b"", 2, 2, "not a zstd frame"),
        (ZSTD1D, b"", 5000, 5000, "over"),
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


@pytest.mark.parametrize("codec", [ZSTD1, ZSTD1D])
def test_truncated_zstd_payload(codec: str) -> None:
    # No checksum (datagrams are sealed with an AEAD): a damaged frame is caught by its
    # structure and size only.
    data = encode_tile(np.arange(256, dtype=np.uint8).reshape(16, 16), codec)
    with pytest.raises(TileCodecError):
        decode_tile(codec, data[:-10], 16, 16, dtype=np.uint8)


def test_a_dictionary_frame_declaring_more_than_the_tile_is_not_inflated() -> None:
    big = encode_tile(np.zeros((2048, 2048), np.int8), ZSTD1D)  # declares 4 MiB
    with pytest.raises(TileCodecError, match="declares 4194304 bytes, expected 4096"):
        decode_tile(ZSTD1D, big, 64, 64)
    plain = zstandard.ZstdCompressor(write_content_size=False).compress(bytes(4096))
    with pytest.raises(TileCodecError, match="declares -1 bytes"):
        decode_tile(ZSTD1D, plain, 64, 64)


def test_encode_refuses_what_is_not_a_tile() -> None:
    with pytest.raises(TileCodecError, match="2-D"):
        encode_tile(np.zeros(4, np.int8))
    with pytest.raises(TileCodecError, match="int8 or uint8"):
        encode_tile(np.zeros((2, 2), np.int16))  # type: ignore[arg-type]
    with pytest.raises(TileCodecError, match="unknown tile codec"):
        encode_tile(np.zeros((2, 2), np.int8), "brotli")
