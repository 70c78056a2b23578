"""Annotations of the map (the Annotated 2D Grid) as overlay highlights: owns how each label
is drawn and in which order.

- ``hazard``: the cells tinted red;
- ``blocked``: tinted grey and hatched (U+2571, ``/`` in ASCII, on every character of the
  region that shows no occupied cell, so walls stay visible);
- ``text``: tinted yellow, with the text's first letters on the region's top row, as many
  as the region is wide (one letter for a single character).

Every version is drawn, concurrent siblings included. Text first, then blocked, then hazard,
so the tint that matters most wins where annotations overlap. All of it lies beneath the
markers (`wm_console.rendering.overlay`): a robot, person, POI or snapshot glyph is drawn
over any annotation, and so is the cursor. No Textual here.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Final, Protocol

from wm_console.rendering.overlay import Highlight

__all__ = [
    "ASCII_HATCH",
    "DRAW_ORDER",
    "HATCH",
    "AnnotationShape",
    "AnnotationStyles",
    "annotation_highlights",
]

DRAW_ORDER: Final = {"text": 0, "blocked": 1, "hazard": 2}


class AnnotationShape(Protocol):
    """What is drawn of an annotation (`wm_console.services.models.AnnotationView` is one):
    cells ``x0..x1`` x ``y0..y1``, inclusive."""

    @property
    def x0(self) -> int: ...

    @property
    def y0(self) -> int: ...

    @property
    def x1(self) -> int: ...

    @property
    def y1(self) -> int: ...

    @property
    def label(self) -> str: ...

    @property
    def text(self) -> str: ...


@dataclass(frozen=True, slots=True)
class AnnotationStyles:
    """rich styles of the annotations' tints, hatch and letters."""

    hazard: str = "on #870000"
    blocked: str = "on #4e4e4e"
    text: str = "on #5f5f00"
    hatch: str = "#a8a8a8"
    letters: str = "bold #ffff5f"


HATCH: Final = "\u2571"  # a diagonal line (box drawing)
ASCII_HATCH: Final = "/"


def annotation_highlights(
    annotations: Iterable[AnnotationShape], styles: AnnotationStyles | None = None
) -> list[Highlight]:
    """One `Highlight` per annotation, in drawing order; an unknown label is skipped."""
    st = styles or AnnotationStyles()
    found = []
    for a in annotations:
        order = DRAW_ORDER.get(a.label)
        if order is None:
            continue
        if a.label == "hazard":
            h = Highlight(a.x0, a.y0, a.x1, a.y1, st.hazard)
        elif a.label == "blocked":
            h = Highlight(
                a.x0, a.y0, a.x1, a.y1, st.blocked,
                fill=HATCH, fill_style=st.hatch, ascii_fill=ASCII_HATCH,
            )  # fmt: skip
        else:
            letters = " ".join(a.text.split())
            h = Highlight(a.x0, a.y0, a.x1, a.y1, st.text, text=letters, text_style=st.letters)
        found.append((order, h))
    found.sort(key=lambda item: item[0])  # stable: the given order within a label
    return [h for _, h in found]
