"""What every full screen of the console shares: the operation indicator, kept current from
the app's `WorldChanged` messages (the app's `session` is the one source of it)."""

from __future__ import annotations

from typing import Any, TypeVar

from textual.screen import ModalScreen, Screen

from wm_console.services import ConsoleSession, OperationChanged, OperationView
from wm_console.widgets.events import WorldChanged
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


class ConsoleScreen(IndicatorMixin, Screen[R]):
    """A full screen with the operation indicator."""

    def on_mount(self) -> None:
        self.refresh_indicator()


class ConsoleModal(IndicatorMixin, ModalScreen[R]):
    """A dialog over a screen (whose indicator stays visible around it)."""
