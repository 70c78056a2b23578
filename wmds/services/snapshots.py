"""Snapshots (topic ``snapshots``): JPEG images a robot took, with a thumbnail, pose and POI.

`SnapshotStore` accepts raw JPEG bytes or a PIL image, makes a small JPEG thumbnail with pillow
(at most `THUMB_SIZE`), and writes one record per snapshot; the core fragments it over the
network. A snapshot whose JPEG is above the store's size limit (`DEFAULT_LIMIT`, well under the
node's 4 MiB value limit) is refused with `SnapshotTooLarge`, naming the size and the limit.

`open_jpeg` is the one way to decode a snapshot's bytes (robots, consoles, this store): it reads
the image's dimensions from its header and refuses one above `PIXELS_MAX` before decoding it
(`ImageTooLarge`), so a small file that would inflate to gigabytes of pixels costs nothing.
"""

from __future__ import annotations

import builtins
import io
from dataclasses import dataclass

from PIL import Image, UnidentifiedImageError

from wmds.core.errors import LimitError
from wmds.core.events import KeyChanged
from wmds.core.ids import format_bytes
from wmds.services import ontology as o
from wmds.services.store import WorldStore
from wmds.services.world import Changes, WorldModel, now_ms

DEFAULT_LIMIT = 1024 * 1024  # bytes of JPEG
PIXELS_MAX = 4096 * 4096  # pixels of a decoded snapshot: a 4K camera frame fits twice
THUMB_SIZE = (160, 120)
JPEG_QUALITY = 85
THUMB_QUALITY = 70


class SnapshotError(ValueError):
    """A snapshot could not be made (not a JPEG image, or a bad pose)."""


class SnapshotTooLarge(LimitError):
    """A snapshot's JPEG is above the store's size limit."""

    def __init__(self, size: int, limit: int) -> None:
        super().__init__(
            f"snapshot JPEG is {size} bytes ({format_bytes(size)}), over the limit of"
            f" {limit} bytes ({format_bytes(limit)}): lower the resolution or JPEG quality"
        )
        self.size = size
        self.limit = limit


class ImageTooLarge(SnapshotError):
    """A JPEG whose dimensions are above `PIXELS_MAX`: refused before it is decoded."""

    def __init__(self, size: str, limit: int = PIXELS_MAX) -> None:
        super().__init__(f"image too large: {size}, over the limit of {limit:,} pixels")
        self.limit = limit


@dataclass(frozen=True, slots=True)
class Snapshot:
    """A snapshot held; `origin` is its version's dot origin (`writer_id` names the member
    who stored it, which the typed `value.robot` may not be), "" when not read from a store."""

    snapshot_id: str
    value: o.SnapshotValue
    origin: str = ""

    @property
    def jpeg(self) -> bytes:
        return self.value.jpeg

    @property
    def thumb(self) -> bytes:
        return self.value.thumb

    def image(self) -> Image.Image:
        return open_jpeg(self.value.jpeg)

    def thumbnail(self) -> Image.Image:
        return open_jpeg(self.value.thumb)


class SnapshotStore:
    """``shots = SnapshotStore(node); shot = shots.store(jpeg, x=1, y=2, heading=0)``."""

    def __init__(self, store: WorldStore | WorldModel, *, limit: int = DEFAULT_LIMIT) -> None:
        if not 0 < limit <= o.JPEG_MAX:
            raise ValueError(f"limit must be in 1..{o.JPEG_MAX} bytes (the ontology's bound)")
        self.world = store if isinstance(store, WorldModel) else WorldModel(store)
        self.limit = limit

    def store(
        self, image: bytes | Image.Image, *, x: float, y: float, heading: float, poi: str = "",
        robot: str | None = None, taken_ms: int | None = None, snapshot_id: str | None = None,
    ) -> Snapshot:  # fmt: skip
        """Store a snapshot taken by `robot` (this node by default) at pose (x, y, heading),
        for POI `poi` ("" if none); raw bytes must be a JPEG, a PIL image is encoded."""
        if isinstance(image, Image.Image):
            jpeg = _encode(image, JPEG_QUALITY)
            self._check_size(len(jpeg))
            picture = image
        elif isinstance(image, bytes | bytearray | memoryview):
            jpeg = bytes(image)
            self._check_size(len(jpeg))  # before decoding anything large
            picture = open_jpeg(jpeg)
        else:
            raise TypeError(f"a snapshot is JPEG bytes or a PIL image, not {type(image).__name__}")
        thumb = picture.copy()
        thumb.thumbnail(THUMB_SIZE)
        snapshot_id = snapshot_id or o.new_id("snap")
        key = o.snapshot_key(snapshot_id)
        value = o.build(
            o.SnapshotValue, o.SNAPSHOTS, key,
            robot=robot or self.world.node_id, jpeg=jpeg, thumb=_encode(thumb, THUMB_QUALITY),
            width=picture.width, height=picture.height, x=x, y=y, heading=heading, poi=poi,
            taken_ms=now_ms() if taken_ms is None else taken_ms,
        )  # fmt: skip
        self.world.put(o.SNAPSHOTS, key, value)
        return Snapshot(snapshot_id, value)

    def get(self, snapshot_id: str) -> Snapshot | None:
        seen = self.world.read_seen(o.SNAPSHOTS, o.snapshot_key(snapshot_id), o.SnapshotValue)
        return None if seen is None else Snapshot(snapshot_id, seen.value, seen.origin)

    def ids(self) -> builtins.list[str]:
        return [
            o.key_param(o.SNAPSHOTS, key, "id")
            for key in self.world.keys(o.SNAPSHOTS, o.SNAPSHOTS_PREFIX)
        ]

    def list(self) -> builtins.list[Snapshot]:
        """Every snapshot held, oldest first (by the robot's stamp, for display)."""
        found = [shot for sid in self.ids() if (shot := self.get(sid)) is not None]
        return sorted(found, key=lambda shot: (shot.value.taken_ms, shot.snapshot_id))

    def watch(self) -> Changes[Snapshot]:
        """Snapshots arriving or written from now on, fully reassembled (deletes skipped)."""

        def convert(change: KeyChanged) -> Snapshot | None:
            if change.entry is None or change.entry.value is None:
                return None
            return self.get(o.key_param(o.SNAPSHOTS, change.key, "id"))

        return Changes(self.world.watch(o.SNAPSHOTS, o.SNAPSHOTS_PREFIX), convert)

    def _check_size(self, size: int) -> None:
        if size > self.limit:
            raise SnapshotTooLarge(size, self.limit)


def _encode(image: Image.Image, quality: int) -> bytes:
    if image.mode not in ("RGB", "L"):
        image = image.convert("RGB")
    out = io.BytesIO()
    image.save(out, format="JPEG", quality=quality)
    return out.getvalue()


def open_jpeg(data: bytes, *, pixels_max: int = PIXELS_MAX) -> Image.Image:
    """The JPEG image in `data`, decoded; `ImageTooLarge` (checked from the header, before
    decoding) or `SnapshotError` (not a readable JPEG)."""
    try:
        image = Image.open(io.BytesIO(data))
        if image.format != "JPEG":
            raise SnapshotError(f"snapshot must be a JPEG image, got {image.format}")
        width, height = image.size
        if width * height > pixels_max:
            raise ImageTooLarge(f"{width}x{height} pixels", pixels_max)
        image.load()
    except Image.DecompressionBombError:  # pillow's own bound, met at open: far above ours
        raise ImageTooLarge("more pixels than pillow opens", pixels_max) from None
    except (UnidentifiedImageError, OSError) as exc:
        raise SnapshotError(f"snapshot is not a readable JPEG image: {exc}") from None
    return image
