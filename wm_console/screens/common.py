"""What the console's screens share: the operation indicator, kept current from the app's
`WorldChanged` messages (the app's `session` is the one source of it); `TypeAhead`, which
gives a dialog's field the keys typed before it had the focus; `KeyRelay`, which hands the
keys typed right after a dialog closed to the screen now on top; `ImageLoader`, which reads and
decodes a snapshot's image after the screen is shown (never before it opens)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar, TypeVar

from textual import events, work
from textual.css.query import NoMatches
from textual.reactive import Reactive
from textual.screen import ModalScreen, Screen
from textual.widget import Widget
from textual.widgets import Input

from wm_console.services import ConsoleSession, OperationChanged, OperationView
from wm_console.widgets.events import WorldChanged
from wm_console.widgets.image import ImageView, Picture, decode_jpeg
from wm_console.widgets.indicator import OperationIndicator

R = TypeVar("R")


def app_session(screen: Screen[Any]) -> ConsoleSession | None:
    session = getattr(screen.app, "session", None)
    return session if isinstance(session, ConsoleSession) else None


class IndicatorMixin:
    """Refreshes every `OperationIndicator` of the screen on `OperationChanged`."""

    def refresh_indicator(self: Any) -> None:
        session = app_session(self)
        view = session.operation() if session is not None else OperationView()
        for indicator in self.query(OperationIndicator):
            indicator.show(view)

    def on_world_changed(self: Any, message: WorldChanged) -> None:
        if isinstance(message.notice, OperationChanged):
            self.refresh_indicator()


# The screens' size classes, for app.tcss: its rules for a small terminal (80x24).
WIDTHS: list[tuple[int, str]] = [(0, "-narrow"), (110, "-wide")]
HEIGHTS: list[tuple[int, str]] = [(0, "-short"), (32, "-tall")]


class ConsoleScreen(IndicatorMixin, Screen[R]):
    """A full screen with the operation indicator (and the size classes)."""

    HORIZONTAL_BREAKPOINTS: ClassVar[list[tuple[int, str]] | None] = WIDTHS
    VERTICAL_BREAKPOINTS: ClassVar[list[tuple[int, str]] | None] = HEIGHTS
    # Textual's `Screen.focused` repaints the whole terminal on every focus change (a question
    # asked, Tab): tens of kilobytes and milliseconds on a loaded machine. What a change of
    # focus changes on screen is repainted anyway: the styles of the widgets it concerns.
    focused: Reactive[Widget | None] = Reactive(None, repaint=False)

    def on_mount(self) -> None:
        self.refresh_indicator()


class ConsoleModal(IndicatorMixin, ModalScreen[R]):
    """A dialog over a screen (whose indicator stays visible around it)."""


class TypeAhead:
    """The keys typed while the screen opens go to its first field (`TYPE_AHEAD`, an
    `Input`), in order, never elsewhere.

    Until a screen has mounted and focused a widget, the app hands each key to the screen
    itself. This catches them: a character goes into the field (the first one replaces a
    default value, as selecting it on focus would), Backspace deletes one, Enter submits the
    field. The screen focuses the field from its own message queue (`focus_type_ahead` in
    `on_mount`), behind the keys it already holds, so the text keeps the order it was typed in.
    """

    TYPE_AHEAD: ClassVar[str] = ""  # the field's selector
    AUTO_FOCUS: ClassVar[str | None] = ""  # the field is focused by `focus_type_ahead`
    typed_ahead: str = ""  # what this caught, for tests and logs

    def focus_type_ahead(self: Any) -> None:
        def focus() -> None:
            try:
                field = self.query_one(self.TYPE_AHEAD, Input)
            except NoMatches:
                return
            if self.focused is None:
                self.set_focus(field)

        self.call_later(focus)

    def on_key(self: Any, event: events.Key) -> None:
        try:
            field = self.query_one(self.TYPE_AHEAD, Input)
        except NoMatches:
            return
        focused = self.focused
        if focused is not None and focused is not field:
            return  # another widget had the key, and left it alone
        # With the field focused, a character reaching the screen was never the field's (it
        # would have taken it): it was handed to the screen before the focus moved.
        if event.is_printable and event.character:
            if not self.typed_ahead and focused is None and field.select_on_focus:
                field.value = ""  # replaced, as the default selected on focus would be
            field.select_on_focus = False  # focusing must not select what was typed
            if field.selection.is_empty:
                field.insert_text_at_cursor(event.character)
            else:
                field.replace(event.character, *field.selection)
            self.typed_ahead += event.character
        elif focused is None and event.key == "backspace":
            field.action_delete_left()
        elif focused is None and event.key == "enter":
            self.type_ahead_enter(field)
        else:
            return
        event.stop()
        event.prevent_default()

    def type_ahead_enter(self: Any, field: Input) -> None:
        """Enter typed ahead: what Enter in the field does (submits it)."""
        field.post_message(Input.Submitted(field, field.value))


def relay_if_closed(node: Any, event: events.Key) -> bool:
    """If `node`'s screen is no longer on top, give `event` back to the app (which hands it
    to the screen on top now, its priority keys included) and True; else False."""
    try:
        closed = node.app.screen is not node.screen
    except Exception:  # no screen stack any more: the app is ending
        return False
    if not closed:
        return False
    event.stop()
    event.prevent_default()
    node.app.post_message(events.Key(event.key, event.character))
    return True


class KeyRelay:
    """A screen that closes on a key: the keys the app had already handed it (typed right
    after the one that closed it) go to the screen on top now, instead of being lost."""

    def on_key(self: Any, event: events.Key) -> None:
        relay_if_closed(self, event)


class ImageLoader:
    """Shows a snapshot's image once read and decoded: `load_image` (a store read) runs after
    the screen is first drawn, the JPEG decoding in a thread; the `ImageView` shows
    "loading the image" until then."""

    load_image: Callable[[], bytes | None] | None = None
    image_placeholder = "no image held"

    def start_image_load(self: Any) -> None:
        if self.load_image is None:
            return
        for view in self.query(ImageView):
            view.set_image(None, placeholder="loading the image…")
        self.call_after_refresh(self._read_image)

    def _read_image(self: Any) -> None:
        load = self.load_image
        if load is None:
            return
        try:
            data = load()
        except Exception as exc:  # the store could not be read: say so where the image goes
            self.show_picture(Picture(None, f"the image cannot be read: {exc}"))
            return
        if not data:
            self.show_picture(Picture(None))
            return
        self._decode_image(data)

    @work(thread=True, exclusive=True, group="image", exit_on_error=False)
    def _decode_image(self: Any, data: bytes) -> None:
        picture = decode_jpeg(data)
        self.app.call_from_thread(self.show_picture, picture)  # (closed meanwhile: no-op)

    def show_picture(self: Any, picture: Picture) -> None:
        if not self.is_attached:
            return
        placeholder = picture.problem or self.image_placeholder
        for view in self.query(ImageView):
            view.set_image(picture.image, placeholder=placeholder)
