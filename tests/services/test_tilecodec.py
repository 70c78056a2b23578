"""Tests of `wmds.services.tilecodec`: round trips in every codec, the lossy ``"zstdq5"``
keeping what the console, planner, explorer and localiser read, old tiles still decoding, the
shipped dictionaries, the fallbacks (no dictionary, no zstandard), bad input."""

from __future__ import annotations

import hashlib
import threading
import zlib
from collections.abc import Iterator
from types import SimpleNamespace

import numpy as np
import pytest
import zstandard
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from wm_console.rendering.grid import MapMode, Viewport, render_grid
from wm_robots.exploration import frontier_mask
from wm_robots.localisation import LikelihoodField
from wm_robots.planner import PlannerConfig, cost_map
from wmds.services import tilecodec
from wmds.services.grid import (
    GridMeta,
    GridPublisher,
    GridSubscriber,
    OccupancyGrid,
    encode_tile_value,
)
from wmds.services.tilecodec import (
    CODECS,
    LOSSLESS,
    Q5_DICT_ID,
    Q5_DICT_SHA256,
    QUANTUM,
    TILE_DICT_BYTES_MAX,
    TILE_DICT_ID,
    TILE_DICT_SHA256,
    ZLIB6,
    ZSTD1,
    ZSTD1D,
    ZSTDQ5,
    TileCodecError,
    decode_tile,
    default_codec,
    encode_tile,
    quantise,
)

tiles = hnp.arrays(
    dtype=np.int8,
    shape=st.tuples(st.integers(1, 70), st.integers(1, 70)),
    elements=st.integers(-1, 100),
)


@settings(max_examples=60, deadline=None)
@given(tile=tiles, codec=st.sampled_from(LOSSLESS))
def test_round_trip(tile: np.ndarray, codec: str) -> None:
    data = encode_tile(tile, codec)
    back = decode_tile(codec, data, *tile.shape)
    assert back.dtype == np.int8
    assert np.array_equal(back, tile)


THRESHOLDS = range(0, 101, QUANTUM)


@settings(max_examples=80, deadline=None)
@given(tile=tiles)
def test_q5_round_trip_floors_occupancy_and_keeps_every_threshold(tile: np.ndarray) -> None:
    back = decode_tile(ZSTDQ5, encode_tile(tile, ZSTDQ5), *tile.shape)
    assert back.dtype == np.int8
    assert np.array_equal(back, quantise(tile))
    assert np.array_equal(back == -1, tile == -1)  # unknown stays unknown, nothing becomes it
    known = tile >= 0
    loss = tile[known].astype(int) - back[known]
    assert ((loss >= 0) & (loss < QUANTUM)).all()  # at most 4 points, toward free
    assert (back[known] % QUANTUM == 0).all()
    for t in THRESHOLDS:
        assert np.array_equal(back >= t, tile >= t)
        assert np.array_equal(back < t, tile < t)
    # Idempotent: a floored tile is stored as it is (a republished map does not drift).
    assert np.array_equal(decode_tile(ZSTDQ5, encode_tile(back, ZSTDQ5), *tile.shape), back)


@settings(max_examples=25, deadline=None)
@given(
    tile=hnp.arrays(
        dtype=np.int8,
        shape=st.tuples(st.integers(8, 48), st.integers(8, 48)),
        elements=st.integers(-1, 100),
    )
)
def test_q5_tiles_look_and_plan_the_same(tile: np.ndarray) -> None:
    """What reads the map reads the same classes from the decoded cells: the console's braille
    and ASCII views, the planner's cost map, the explorer's frontiers, the localiser's field."""
    back = decode_tile(ZSTDQ5, encode_tile(tile, ZSTDQ5), *tile.shape)
    rows, cols = tile.shape
    for mode in MapMode:
        for zoom in (1, 2):
            vp = Viewport(cols // 2, rows // 2, 12, 6, zoom=zoom, mode=mode)
            ours, theirs = render_grid(back, vp), render_grid(tile, vp)
            assert ours.lines == theirs.lines
            assert np.array_equal(ours.kinds, theirs.kinds)
    for config in (PlannerConfig(), PlannerConfig(unknown="blocked", robot_radius_m=0.0)):
        assert np.array_equal(cost_map(back, 0.05, config), cost_map(tile, 0.05, config))
    assert np.array_equal(frontier_mask(back), frontier_mask(tile))
    ours_field = LikelihoodField.from_occupancy(back, 0.05)
    assert np.array_equal(ours_field.dist, LikelihoodField.from_occupancy(tile, 0.05).dist)


def test_q5_keeps_thresholded_maps_exactly() -> None:
    rng = np.random.default_rng(3)
    tile = rng.choice(np.array([-1, 0, 100], np.int8), size=(64, 64))
    assert np.array_equal(decode_tile(ZSTDQ5, encode_tile(tile, ZSTDQ5), 64, 64), tile)


def test_q5_refuses_uint8_tiles() -> None:
    with pytest.raises(TileCodecError, match="int8 tiles only"):
        encode_tile(np.zeros((4, 4), np.uint8), ZSTDQ5)


def test_uint8_tiles_round_trip() -> None:
    tile = np.arange(64 * 64, dtype=np.uint32).reshape(64, 64).astype(np.uint8)
    data = encode_tile(tile, ZSTD1)
    assert np.array_equal(decode_tile(ZSTD1, data, 64, 64, dtype=np.uint8), tile)


@pytest.fixture
def fresh_codecs(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Forget the loaded dictionaries and this thread's codec objects, before and after."""
    tilecodec._dictionary.cache_clear()
    tilecodec._q5_dictionary.cache_clear()
    monkeypatch.setattr(tilecodec, "_local", threading.local())
    yield
    monkeypatch.undo()
    tilecodec._dictionary.cache_clear()
    tilecodec._q5_dictionary.cache_clear()


def test_the_q5_codec_is_the_default_and_compresses() -> None:
    assert default_codec() == ZSTDQ5
    assert tilecodec.q5_dictionary_available() and tilecodec.dictionary_available()
    tile = np.full((64, 64), -1, np.int8)
    assert len(encode_tile(tile)) < 64
    assert encode_tile(tile) == encode_tile(tile, ZSTDQ5)


def test_the_shipped_q5_dictionary_loads_and_is_the_expected_one() -> None:
    raw = tilecodec._load_q5_dictionary()
    assert raw is not None
    assert len(raw) <= TILE_DICT_BYTES_MAX
    assert hashlib.sha256(raw).hexdigest() == Q5_DICT_SHA256
    assert zstandard.ZstdCompressionDict(raw).dict_id() == Q5_DICT_ID
    frame = encode_tile(np.zeros((8, 8), np.int8), ZSTDQ5)
    assert zstandard.get_frame_parameters(frame).dict_id == 0
    assert zstandard.frame_content_size(frame) == 64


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
    ZSTDQ5: b"(\xb5/\xfd  \x85\x00\x00\x93\x00\x01\xff\xff+\xf3\x03\xfcsz)\x93\xd7d\xd6",
}


@pytest.mark.parametrize("codec", sorted(OLD_PAYLOADS))
def test_stored_tiles_of_every_codec_still_decode(codec: str) -> None:
    expected = quantise(OLD_TILE) if codec == ZSTDQ5 else OLD_TILE
    assert np.array_equal(decode_tile(codec, OLD_PAYLOADS[codec], 4, 8), expected)


def test_a_node_not_knowing_a_codec_counts_the_tile_as_malformed() -> None:
    """What a node of an earlier version does with a ``"zstdq5"`` tile (or this one with a
    codec of a later version): the tile is skipped, counted and named, the rest still shows."""
    meta = GridMeta(0.1, 128, 64, tile_size=64)
    grid = OccupancyGrid(meta)
    grid.data[:, :] = 0
    topic = _Topic()
    topic.data["/meta"] = meta.to_value()
    topic.data["/tiles/0/0"] = {**encode_tile_value(grid, 0, 0), "codec": "zstdq9"}
    topic.data["/tiles/1/0"] = encode_tile_value(grid, 1, 0, ZSTD1D)
    subscriber = GridSubscriber(topic)  # type: ignore[arg-type]
    subscriber.load()
    assert subscriber.malformed == 1
    assert "unknown tile codec 'zstdq9'" in subscriber.problems["/tiles/0/0"]
    assert subscriber.grid is not None
    assert (subscriber.grid.data[:, 64:] == 0).all() and (subscriber.grid.data[:, :64] == -1).all()


def test_zstd1_fallback_when_the_dictionary_cannot_be_loaded(
    monkeypatch: pytest.MonkeyPatch, fresh_codecs: None
) -> None:
    tile = np.zeros((8, 8), np.int8)
    monkeypatch.setattr(tilecodec, "_load_dictionary", lambda: None)
    monkeypatch.setattr(tilecodec, "_load_q5_dictionary", lambda: None)
    assert default_codec() == ZSTD1
    assert not tilecodec.dictionary_available()
    assert not tilecodec.q5_dictionary_available()
    data = encode_tile(tile)
    assert np.array_equal(decode_tile(ZSTD1, data, 8, 8), tile)
    assert np.array_equal(decode_tile(ZSTD1, OLD_PAYLOADS[ZSTD1], 4, 8), OLD_TILE)
    with pytest.raises(TileCodecError, match="needs the dictionary"):
        encode_tile(tile, ZSTD1D)
    with pytest.raises(TileCodecError, match="needs the dictionary"):
        decode_tile(ZSTD1D, OLD_PAYLOADS[ZSTD1D], 4, 8)
    with pytest.raises(TileCodecError, match=r"needs the dictionary tile_dict_q5\.zstd"):
        decode_tile(ZSTDQ5, OLD_PAYLOADS[ZSTDQ5], 4, 8)


def test_zstd1d_fallback_when_the_q5_dictionary_cannot_be_loaded(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture, fresh_codecs: None
) -> None:
    monkeypatch.setattr(tilecodec, "Q5_DICT_SHA256", "0" * 64)  # as if the file were altered
    assert default_codec() == ZSTD1D
    assert "tile_dict_q5.zstd is not the expected one: using zstd1d" in caplog.text
    assert np.array_equal(decode_tile(ZSTD1D, OLD_PAYLOADS[ZSTD1D], 4, 8), OLD_TILE)
    with pytest.raises(TileCodecError, match=r"needs the dictionary tile_dict_q5\.zstd"):
        encode_tile(OLD_TILE, ZSTDQ5)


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
    assert default_codec() == ZSTDQ5  # its own dictionary still loads
    monkeypatch.setattr(tilecodec, "Q5_DICT_FILE", "no_such_q5_dict.zstd")
    tilecodec._q5_dictionary.cache_clear()
    assert default_codec() == ZSTD1
    assert "no_such_q5_dict.zstd cannot be read" in caplog.text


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
    q5_data = encode_tile(tile, ZSTDQ5)
    monkeypatch.setattr(tilecodec, "_zstd", None)
    tilecodec._dictionary.cache_clear()
    tilecodec._q5_dictionary.cache_clear()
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
    with pytest.raises(TileCodecError, match="needs the zstandard package"):
        decode_tile(ZSTDQ5, q5_data, 8, 8)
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
        (ZSTDQ5, b"garbage", 2, 2, "not a zstd frame"),
        (ZSTDQ5, b"(\xb5/\xfd", 2, 2, "not a zstd frame"),
        (ZSTDQ5, [1, 2], 2, 2, "must be bytes"),
        ("ZSTDQ5", b"x", 1, 1, "unknown tile codec 'ZSTDQ5'"),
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


@pytest.mark.parametrize("codec", [ZSTD1, ZSTD1D, ZSTDQ5])
def test_truncated_zstd_payload(codec: str) -> None:
    # No checksum (datagrams are sealed with an AEAD): a damaged frame is caught by its
    # structure and size only.
    tile = (np.arange(256, dtype=np.int16).reshape(16, 16) % 102 - 1).astype(np.int8)
    data = encode_tile(tile, codec)
    with pytest.raises(TileCodecError):
        decode_tile(codec, data[:-10], 16, 16)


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


def test_a_q5_publisher_sends_only_tiles_whose_floored_cells_changed() -> None:
    meta = GridMeta(0.05, 128, 64, tile_size=64)
    grid = OccupancyGrid(meta)
    grid.data[10:20, 10:100] = 12
    topic, now = _Topic(), [0.0]
    publisher = GridPublisher(topic, codec=ZSTDQ5, clock=lambda: now[0])
    assert publisher.publish(grid) == [(0, 0), (1, 0)]

    def publish() -> list[tuple[int, int]] | None:
        now[0] += 1.0
        return publisher.publish(grid)

    grid.data[11, 11] = 14  # still 10 once floored: nothing to send
    assert publish() == []
    grid.data[11, 11] = 15
    grid.data[12, 70] = 13
    assert publish() == [(0, 0)]
    subscriber = GridSubscriber(topic)
    subscriber.load()
    assert subscriber.grid is not None and subscriber.malformed == 0
    assert np.array_equal(subscriber.grid.data, quantise(grid.data))
    assert subscriber.grid.data[11, 11] == 15 and subscriber.grid.data[12, 70] == 10


class _Topic:
    """Enough of a `TopicStore` for `GridSubscriber.load`: the records it holds."""

    name = "map"

    def __init__(self) -> None:
        self.data: dict[str, object] = {}

    def put(self, key: str, value: object) -> None:
        self.data[key] = value

    def keys(self, prefix: str = "/") -> list[str]:
        return sorted(k for k in self.data if k.startswith(prefix))

    def get(self, key: str) -> SimpleNamespace | None:
        return SimpleNamespace(value=self.data[key]) if key in self.data else None
