"""Rendering without Textual: occupancy grids as braille or ASCII text, images as half blocks.

numpy is imported when a map is first drawn, not with these modules (the console's first screen
shows no map: issue 14); `preload` imports it ahead of that, for a caller with time to spare
(the app, in a thread, once its first screen is up), so the first map draws without a pause.
"""


def preload() -> None:
    """Import what drawing a map needs and the console's first screen did not (numpy)."""
    import numpy  # noqa: F401
