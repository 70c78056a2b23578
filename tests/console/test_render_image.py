"""Half-block and ASCII rendering of images."""

from __future__ import annotations

import pytest
from PIL import Image
from rich.color import Color
from rich.segment import Segment
from rich.style import Style

from wm_console.rendering.image import (
    ascii_lines,
    fit_size,
    half_block_lines,
    half_block_segments,
)

RED = (255, 0, 0)
BLUE = (0, 0, 255)
GREEN = (0, 255, 0)


def rgb_style(fg: tuple[int, int, int], bg: tuple[int, int, int] | None) -> Style:
    return Style(color=Color.from_rgb(*fg), bgcolor=None if bg is None else Color.from_rgb(*bg))


def test_red_2x2_is_two_red_half_blocks() -> None:
    image = Image.new("RGB", (2, 2), RED)
    (line,) = half_block_lines(image, 2, 1)
    assert line.plain == "▀▀"
    assert [(s.start, s.end, s.style) for s in line.spans] == [(0, 2, rgb_style(RED, RED))]
    assert half_block_segments(image, 2, 1) == [[Segment("▀▀", rgb_style(RED, RED))]]


def test_upper_pixel_is_foreground_lower_is_background() -> None:
    image = Image.new("RGB", (1, 2))
    image.putpixel((0, 0), RED)
    image.putpixel((0, 1), BLUE)
    (line,) = half_block_lines(image, 1, 1)
    assert line.plain == "▀"
    assert line.spans[0].style == rgb_style(RED, BLUE)


def test_odd_pixel_row_has_no_background() -> None:
    image = Image.new("RGB", (1, 3), GREEN)
    image.putpixel((0, 0), RED)
    lines = half_block_lines(image, 1, 2, upscale=False)
    assert [t.plain for t in lines] == ["▀", "▀"]
    assert lines[0].spans[0].style == rgb_style(RED, GREEN)
    assert lines[1].spans[0].style == rgb_style(GREEN, None)


def test_runs_of_equal_colours_share_a_span() -> None:
    image = Image.new("RGB", (4, 2), RED)
    for y in range(2):
        for x in (2, 3):
            image.putpixel((x, y), GREEN)
    (line,) = half_block_lines(image, 4, 1)
    assert [(s.start, s.end, s.style) for s in line.spans] == [
        (0, 2, rgb_style(RED, RED)),
        (2, 4, rgb_style(GREEN, GREEN)),
    ]
    (segments,) = half_block_segments(image, 4, 1)
    assert [(s.text, s.style) for s in segments] == [
        ("▀▀", rgb_style(RED, RED)),
        ("▀▀", rgb_style(GREEN, GREEN)),
    ]


@pytest.mark.parametrize(
    ("image_size", "box", "upscale", "expected"),
    [
        ((100, 50), (10, 10), True, (10, 5)),  # width bound
        ((10, 100), (80, 24), True, (5, 48)),  # height bound: 2 pixels per row
        ((2, 2), (80, 24), True, (48, 48)),  # upscaled to fill the height
        ((2, 2), (80, 24), False, (2, 2)),
        ((640, 480), (80, 24), True, (64, 48)),
        ((1000, 1), (10, 10), True, (10, 1)),  # never below one pixel
        ((0, 10), (10, 10), True, (0, 0)),
        ((10, 10), (0, 10), True, (0, 0)),
    ],
)
def test_fit_size(
    image_size: tuple[int, int],
    box: tuple[int, int],
    upscale: bool,
    expected: tuple[int, int],
) -> None:
    assert fit_size(*image_size, *box, upscale=upscale) == expected


def test_fitted_output_size_keeps_aspect() -> None:
    image = Image.new("RGB", (640, 480), BLUE)
    lines = half_block_lines(image, 80, 24)
    assert len(lines) == 24
    assert {t.cell_len for t in lines} == {64}
    assert half_block_lines(image, 0, 24) == []


def test_transparent_image_over_background() -> None:
    image = Image.new("RGBA", (1, 2), (255, 0, 0, 0))
    (line,) = half_block_lines(image, 1, 1, background=(0, 0, 255))
    assert line.spans[0].style == rgb_style(BLUE, BLUE)


def test_greyscale_and_palette_images() -> None:
    grey = Image.new("L", (2, 2), 128)
    (line,) = half_block_lines(grey, 2, 1)
    assert line.spans[0].style == rgb_style((128, 128, 128), (128, 128, 128))
    pal = Image.new("RGB", (2, 2), RED).convert("P")
    (line,) = half_block_lines(pal, 2, 1)
    assert line.spans[0].style == rgb_style(RED, RED)


def test_ascii_fallback() -> None:
    image = Image.new("RGB", (2, 2), (0, 0, 0))
    image.putpixel((0, 0), (255, 255, 255))
    image.putpixel((0, 1), (255, 255, 255))
    assert ascii_lines(image, 2, 1) == ["@ "]
    assert ascii_lines(image, 2, 1, invert=True) == [" @"]
    assert ascii_lines(image, 2, 1, ramp=".#") == ["#."]
    assert ascii_lines(image, 0, 1) == []
    with pytest.raises(ValueError):
        ascii_lines(image, 2, 1, ramp="")


def test_ascii_fallback_size() -> None:
    image = Image.new("L", (640, 480), 200)
    lines = ascii_lines(image, 80, 24)
    assert len(lines) == 24
    assert {len(t) for t in lines} == {64}
    assert set("".join(lines)) == {"#"}  # 200 * 9 // 255 = 7: the ramp's "#"
