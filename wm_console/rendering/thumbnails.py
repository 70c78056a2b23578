"""Snapshot thumbnails on the map: owns when the view has room for them (`thumbnails_fit`),
turning a snapshot's JPEG thumbnail into a small half-block `Thumbnail` (at most
`THUMB_COLS` x `THUMB_ROWS` characters, aspect kept), and `ThumbnailCache`, which keeps each
snapshot's, so it is made once.

Room: thumbnails are drawn in the braille mode at zoom `THUMB_ZOOM_MAX` (1: a character is
2 x 4 grid cells, so an 8 x 4 character image covers 16 x 16 cells, 1.6 m at the robots'
0.1 m cells); zoomed out (the fitted view of a large map) each snapshot is its glyph. The
ASCII mode never draws them (the half block is an East Asian "ambiguous" width character).

Decoding: pillow reads the JPEG at 1/8 of its size (its draft mode) and averages boxes of
pixels down to the thumbnail: 0.3-0.5 ms a snapshot on this machine (measured with 160 x 120
thumbnails at a load of 5), too slow for a map with tens of snapshots to do while drawing it:
the map view decodes the missing ones in a thread (`decode_thumbnail` is pure) and draws
their glyphs meanwhile. The cache keeps the result by snapshot id (checked against the bytes;
a bounded number of them). A thumbnail that is not a readable JPEG, or whose header claims
more than `THUMB_PIXELS_MAX` pixels, is never decoded: its snapshot stays a glyph. Pillow is
imported when the first thumbnail is decoded. No Textual here.
"""

from __future__ import annotations

import io
from collections import OrderedDict
from typing import Final

from wm_console.rendering.grid import MapMode, Viewport
from wm_console.rendering.overlay import Thumbnail

__all__ = [
    "THUMB_COLS",
    "THUMB_ROWS",
    "THUMB_ZOOM_MAX",
    "ThumbnailCache",
    "decode_thumbnail",
    "thumbnails_fit",
]

THUMB_COLS: Final = 8
THUMB_ROWS: Final = 4
THUMB_ZOOM_MAX: Final = 1
THUMB_PIXELS_MAX: Final = 4_000_000
CACHE_MAX: Final = 512  # snapshots whose thumbnail is kept decoded


def thumbnails_fit(vp: Viewport) -> bool:
    """Whether the view has room for thumbnails (zoomed in, braille)."""
    return vp.mode is MapMode.BRAILLE and vp.zoom <= THUMB_ZOOM_MAX


def decode_thumbnail(
    data: bytes, cols: int = THUMB_COLS, rows: int = THUMB_ROWS
) -> Thumbnail | None:
    """The JPEG in `data` as at most `cols` x `rows` half-block characters, or None when it
    is not a JPEG that can be read (or claims too many pixels)."""
    from PIL import Image, UnidentifiedImageError

    from wm_console.rendering.image import half_block_cells

    try:
        image = Image.open(io.BytesIO(data))
        if image.format != "JPEG" or image.width * image.height > THUMB_PIXELS_MAX:
            return None
        image.draft("RGB", (cols, rows * 2))
        cells = half_block_cells(image.convert("RGB"), cols, rows, upscale=False)
    except (UnidentifiedImageError, OSError, ValueError, Image.DecompressionBombError):
        return None
    return Thumbnail(cells) if cells else None


class ThumbnailCache:
    """Each snapshot's `Thumbnail` by snapshot id, made once (None when it cannot be made:
    remembered too); the least recently used are forgotten past `size`. Used from one thread
    (the decoding is not: see `decode_thumbnail`)."""

    def __init__(self, size: int = CACHE_MAX) -> None:
        self.size = size
        self._held: OrderedDict[str, tuple[bytes, Thumbnail | None]] = OrderedDict()

    def lookup(self, snapshot_id: str, data: bytes) -> tuple[bool, Thumbnail | None]:
        """``(known, thumbnail)``: known is False when `data` was never decoded for the id."""
        held = self._held.get(snapshot_id)
        if held is None or held[0] != data:
            return False, None
        self._held.move_to_end(snapshot_id)
        return True, held[1]

    def store(self, snapshot_id: str, data: bytes, thumbnail: Thumbnail | None) -> None:
        self._held[snapshot_id] = (data, thumbnail)
        self._held.move_to_end(snapshot_id)
        while len(self._held) > self.size:
            self._held.popitem(last=False)

    def get(self, snapshot_id: str, data: bytes) -> Thumbnail | None:
        """The thumbnail, decoded now if it is not held."""
        known, thumbnail = self.lookup(snapshot_id, data)
        if not known:
            thumbnail = decode_thumbnail(data) if data else None
            self.store(snapshot_id, data, thumbnail)
        return thumbnail

    def __len__(self) -> int:
        return len(self._held)
