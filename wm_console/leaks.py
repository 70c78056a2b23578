"""Workarounds for what Textual keeps of widgets that have left the screen.

A console runs for hours and opens a dialog every few seconds; what each dialog leaves behind
adds up (measured: about 130 kB a dialog before these, some 90 MB an hour):

- `release_render_caches`: Textual memoises `StylesCache.get_inner_outer` per instance
  (``functools.lru_cache`` on a method: its 1024 entries keep the styles caches, and their
  rendered lines, of up to 1024 widgets long gone). Called when a dialog screen closes, and
  every minute for the notifications (each a widget mounted, then removed); the cache refills
  in microseconds.
- the footer's watchers: `wm_console.widgets.footer.ConsoleFooter`.
"""

from __future__ import annotations

from textual._styles_cache import StylesCache


def release_render_caches() -> None:
    """Forget the rendering memo that keeps closed widgets alive."""
    StylesCache.get_inner_outer.cache_clear()
