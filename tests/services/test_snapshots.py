"""Snapshots: JPEG with a pillow thumbnail, pose and POI; size limit; fragmented replication."""

from __future__ import annotations

import asyncio
import io
import random

import pytest
from PIL import Image

from tests.aio.conftest import MakeNode
from tests.helpers import eventually
from wmds.core.errors import LimitError
from wmds.services import ontology as o
from wmds.services.snapshots import (
    DEFAULT_LIMIT,
    THUMB_SIZE,
    ImageTooLarge,
    SnapshotError,
    SnapshotStore,
    SnapshotTooLarge,
    open_jpeg,
)
from wmds.services.world import WorldModel


def noisy_image(width: int, height: int, seed: int = 1) -> Image.Image:
    """A photo-like image that JPEG cannot squeeze much (random pixels)."""
    rng = random.Random(seed)
    return Image.frombytes("RGB", (width, height), rng.randbytes(width * height * 3))


def jpeg_of(image: Image.Image, quality: int = 90) -> bytes:
    out = io.BytesIO()
    image.save(out, format="JPEG", quality=quality)
    return out.getvalue()


def test_the_default_limit_is_well_under_the_node_value_limit() -> None:
    assert DEFAULT_LIMIT <= o.JPEG_MAX < 4 * 1024 * 1024
    with pytest.raises(ValueError, match="limit must be"):
        SnapshotStore(None, limit=o.JPEG_MAX + 1)  # type: ignore[arg-type]


async def test_a_jpeg_is_stored_with_thumbnail_pose_and_poi(make_node: MakeNode) -> None:
    node = await make_node("surveyor")
    shots = SnapshotStore(node)
    jpeg = jpeg_of(noisy_image(640, 480))
    shot = shots.store(jpeg, x=1.5, y=-2.0, heading=0.7, poi="poi-1", taken_ms=123)
    assert shot.snapshot_id.startswith("snap-")
    got = shots.get(shot.snapshot_id)
    assert got is not None and got.value == shot.value
    assert got.jpeg == jpeg  # raw bytes stored as given
    value = got.value
    assert (value.robot, value.width, value.height) == (node.node_id, 640, 480)
    assert (value.x, value.y, value.heading, value.poi, value.taken_ms) == (
        1.5,
        -2.0,
        0.7,
        "poi-1",
        123,
    )
    thumb = got.thumbnail()
    assert thumb.format == "JPEG"
    assert thumb.size == THUMB_SIZE  # 640x480 scales to exactly 160x120
    assert len(got.thumb) < len(jpeg) // 10
    assert got.image().size == (640, 480)
    assert [s.snapshot_id for s in shots.list()] == [shot.snapshot_id]


async def test_a_pil_image_is_encoded_and_a_tall_one_keeps_its_aspect(
    make_node: MakeNode,
) -> None:
    shots = SnapshotStore(await make_node("surveyor"))
    shot = shots.store(Image.new("RGBA", (100, 400), (0, 128, 0, 255)), x=0, y=0, heading=0)
    assert shot.jpeg.startswith(b"\xff\xd8\xff")
    assert shot.image().size == (100, 400)
    assert shot.thumbnail().size == (30, 120)


async def test_a_snapshot_over_the_limit_is_refused_naming_size_and_limit(
    make_node: MakeNode,
) -> None:
    node = await make_node("surveyor")
    shots = SnapshotStore(node, limit=50_000)
    jpeg = jpeg_of(noisy_image(400, 300))
    assert len(jpeg) > 50_000
    with pytest.raises(SnapshotTooLarge) as refused:
        shots.store(jpeg, x=0, y=0, heading=0)
    message = str(refused.value)
    assert f"{len(jpeg)} bytes" in message and "limit of 50000 bytes" in message
    assert isinstance(refused.value, LimitError)
    with pytest.raises(SnapshotTooLarge, match="limit of 50000 bytes"):
        shots.store(noisy_image(400, 300), x=0, y=0, heading=0)
    assert shots.ids() == []


async def test_not_a_jpeg_or_a_bad_pose_is_refused(make_node: MakeNode) -> None:
    shots = SnapshotStore(await make_node("surveyor"))
    png = io.BytesIO()
    Image.new("RGB", (8, 8)).save(png, format="PNG")
    with pytest.raises(SnapshotError, match="must be a JPEG image, got PNG"):
        shots.store(png.getvalue(), x=0, y=0, heading=0)
    with pytest.raises(SnapshotError, match="not a readable JPEG"):
        shots.store(b"\xff\xd8\xff garbage", x=0, y=0, heading=0)
    with pytest.raises(o.OntologyError, match="field 'x'"):
        shots.store(Image.new("RGB", (8, 8)), x=float("nan"), y=0, heading=0)
    with pytest.raises(TypeError):
        shots.store("a path", x=0, y=0, heading=0)  # type: ignore[arg-type]
    assert shots.ids() == []


async def test_a_snapshot_replicates_fragmented_with_its_thumbnail(make_node: MakeNode) -> None:
    robot = await make_node("surveyor", role="robot")
    operator = await make_node("operator", role="operator")
    jpeg = jpeg_of(noisy_image(640, 480, seed=7))
    assert len(jpeg) > 100_000  # about a hundred datagrams of 1200 bytes
    remote = SnapshotStore(operator)
    arrivals = remote.watch()
    shot = SnapshotStore(robot).store(jpeg, x=3.0, y=4.0, heading=1.0, poi="poi-9")
    arrived = await asyncio.wait_for(anext(arrivals), 10)
    await arrivals.aclose()
    assert arrived.snapshot_id == shot.snapshot_id and arrived.jpeg == jpeg
    await eventually(
        lambda: remote.get(shot.snapshot_id) is not None, timeout=10, what="the snapshot"
    )
    got = remote.get(shot.snapshot_id)
    assert got is not None
    assert got.jpeg == jpeg and got.thumb == shot.thumb
    assert got.thumbnail().size == THUMB_SIZE
    assert (got.value.robot, got.value.poi) == (robot.node_id, "poi-9")
    assert operator.counters()["received_by_type"].get("fragment", 0) > 50


def jpeg_claiming(width: int, height: int) -> bytes:
    """A small JPEG whose header claims `width` x `height` pixels (a decompression bomb: a few
    hundred bytes that would decode to gigabytes)."""
    data = bytearray(jpeg_of(Image.new("RGB", (16, 16), (90, 90, 90))))
    sof = data.index(b"\xff\xc0")
    data[sof + 5 : sof + 9] = height.to_bytes(2, "big") + width.to_bytes(2, "big")
    return bytes(data)


@pytest.mark.parametrize("side", [5000, 14000])
async def test_an_image_too_large_is_refused_before_it_is_decoded(
    make_node: MakeNode, side: int
) -> None:
    """14000x14000 is above pillow's own bound (it raised an uncaught DecompressionBombError);
    5000x5000 is below pillow's but above ours: both refused, named, nothing decoded."""
    bomb = jpeg_claiming(side, side)
    assert len(bomb) < 1000
    with pytest.raises(ImageTooLarge, match="image too large") as refused:
        open_jpeg(bomb)
    assert isinstance(refused.value, SnapshotError)
    node = await make_node("surveyor")
    shots = SnapshotStore(node)
    with pytest.raises(ImageTooLarge):
        shots.store(bomb, x=0, y=0, heading=0)
    assert shots.ids() == []
    # A raw client's record holding such a JPEG reads as an error, never a crash.
    key = o.snapshot_key("snap-bomb")
    small = jpeg_of(Image.new("RGB", (4, 4)))
    WorldModel(node).put(
        o.SNAPSHOTS, key,
        o.build(o.SnapshotValue, o.SNAPSHOTS, key, robot=node.node_id, jpeg=bomb, thumb=small,
                width=side, height=side, x=0.0, y=0.0, heading=0.0, poi="", taken_ms=1),
    )  # fmt: skip
    shot = shots.get("snap-bomb")
    assert shot is not None
    with pytest.raises(ImageTooLarge):
        shot.image()
    assert open_jpeg(jpeg_of(Image.new("RGB", (4096, 4096)))).size == (4096, 4096)
