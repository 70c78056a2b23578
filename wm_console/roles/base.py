"""`RoleScreen`: what every role's screen shares.

The top bar (operation indicator, who this console is), the map, the node list, the status
line and the footer; the actions for everyone (Update Position: pick the point on the map, then
Enter; Start Alert with a reason; Clear own alert); the help screen and the command palette
(`RoleCommands`, listing every action of the role). It is the only place that calls the
`ConsoleSession`: `act` runs an action and turns `ActionError` into a notification.

Keys are handled in the order they are typed, and those typed while a dialog opens go to the
dialog, never to this screen. Every key of a role screen and of its widgets (the map, the
lists) is a priority binding: the app runs it when it reads the key, before it reads the next
(a key that bubbles up from the focused widget, Textual's default, would be handled after keys
typed later). The one-line questions and the help are panels over this screen, composed once
(`PromptPanel`, `HelpPanel`): a key that opens one shows it and gives it the focus at once, and
while one is open this screen's keys and clicks do nothing (`check_action`, `covered`). The
other dialogs are screens pushed at once (Enter on the map or on a list too: `action_choose`
does synchronously what the widgets' `CellSelected` / `Chosen` messages would do later); they
take the characters typed before their field had the focus (`TypeAhead`), and hand back the
keys typed right after they closed (`KeyRelay`).

Changes arrive as `WorldChanged` messages; map and positions are redrawn at most every
`REDRAW_S` (high-rate updates are coalesced), everything else at once. A TAK emergency (an
alert a gateway raised for a TAK user) is said on the status line and in a toast, once per
reason, as from TAK via the gateway.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from functools import partial
from typing import Any, ClassVar, TypeVar

from rich.text import Text
from textual import events
from textual.actions import SkipAction
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.command import DiscoveryHit, Hit, Hits, Provider
from textual.containers import Horizontal
from textual.widget import Widget
from textual.widgets import Static

from wm_console.leaks import release_render_caches
from wm_console.rendering.annotations import annotation_highlights
from wm_console.rendering.overlay import Marker, MarkerKind
from wm_console.screens.common import ConsoleScreen
from wm_console.services import (
    ActionError,
    AlertsChanged,
    AnnotationsChanged,
    ConsoleSession,
    MapChanged,
    NodesChanged,
    Notice,
    ObjectsChanged,
    OperationChanged,
    PoisChanged,
    PositionsChanged,
    ProposalsChanged,
    RobotsChanged,
    SnapshotsChanged,
    SnapshotView,
)
from wm_console.services.actions import ACTIONS, Action
from wm_console.services.models import ConsoleRole
from wm_console.widgets.events import WorldChanged
from wm_console.widgets.footer import ConsoleFooter
from wm_console.widgets.help import HelpPanel
from wm_console.widgets.indicator import OperationIndicator
from wm_console.widgets.mapview import MapView
from wm_console.widgets.prompt import ALERT_REASON, Answer, Prompt, PromptPanel
from wm_console.widgets.status import StatusLine
from wm_console.widgets.tables import ModelTable, NodeList
from wmds.core.errors import WmdsError

T = TypeVar("T")
W = TypeVar("W", bound=Widget)
A = TypeVar("A")
REDRAW_S = 0.3  # map and markers are redrawn at most this often
TROUBLE_EVERY_S = 5.0  # a failing store is reported at most this often

PERSON_KINDS = {
    "commander": MarkerKind.COMMANDER,
    "operator": MarkerKind.OPERATOR,
    "analyst": MarkerKind.ANALYST,
}
ROBOT_KINDS = {"mapper": MarkerKind.MAPPER, "surveyor": MarkerKind.SURVEYOR}


def role_bindings(role: ConsoleRole) -> list[BindingType]:
    """The key bindings of `role`'s screen, made from the action registry
    (`wm_console.services.actions`), in its order (the footer's): every one a priority
    binding (see above)."""
    return [
        Binding(a.keys, a.action, a.footer or a.title, show=bool(a.footer), priority=True)
        for a in ACTIONS
        if role in a.roles_allowed()
    ]


class RoleCommands(Provider):
    """The command palette: every action of the role's screen."""

    def _actions(self) -> list[tuple[str, Action, Callable[[], Any]]]:
        screen = self.screen
        if not isinstance(screen, RoleScreen):
            return []
        return [
            (f"{a.title} ({a.key})", a, partial(screen.run_action, a.action))  # Textual's
            for a in screen.role_actions()
        ]

    async def discover(self) -> Hits:
        for text, action, run in self._actions():
            yield DiscoveryHit(text, run, help=action.help)

    async def search(self, query: str) -> Hits:
        matcher = self.matcher(query)
        for text, action, run in self._actions():
            score = matcher.match(text)
            if score > 0:
                yield Hit(score, matcher.highlight(text), run, help=action.help)


class RoleScreen(ConsoleScreen[None]):
    """The main screen of one role; subclasses add panels and set `ROLE`, with
    ``BINDINGS = role_bindings(ROLE)`` and ``ACTIONS = actions_for(ROLE)``."""

    COMMANDS: ClassVar[set[Any]] = {RoleCommands}
    ROLE_TITLE = "Console"
    ACTIONS: ClassVar[tuple[Action, ...]] = ()  # help and palette order
    # Every key of a role screen (its widgets' too) is a priority binding: see above. These
    # are the keys of every screen that are not actions of the registry.
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("escape", "cancel", "Cancel", show=False, priority=True),
        Binding("enter", "choose", "Choose", show=False, priority=True),
        Binding("tab", "app.focus_next", "Next panel", show=False, priority=True),
        Binding("shift+tab", "app.focus_previous", "Previous panel", show=False, priority=True),
    ]

    def __init__(self, session: ConsoleSession) -> None:
        super().__init__()
        self.session = session
        self.picking: str | None = None  # what the next point picked on the map is for
        self.picks = 0  # picks started: a dialog's late answer knows whether another began
        self._dirty: set[type[Notice]] = set()
        self._redraw_pending = False
        self._trouble_at = -math.inf
        self._widgets: dict[type[Widget], tuple[Widget, ...]] = {}  # (`widgets_of`)
        self._tak_alerts: set[tuple[str, str]] = set()  # (node, reason) said already

    # -- layout ------------------------------------------------------------------------------

    def compose(self) -> ComposeResult:
        # The panels first: Textual numbers the painting order from the last child, so showing
        # or hiding a panel composed last would renumber (and repaint) every widget before it.
        yield PromptPanel(id="prompt")
        yield HelpPanel()
        with Horizontal(id="topbar"):
            yield OperationIndicator(id="operation")
            yield Static(id="identity")
        yield from self.compose_body()
        yield StatusLine(id="status")
        yield ConsoleFooter()

    def compose_body(self) -> ComposeResult:
        yield MapView(id="map")
        yield NodeList(id="nodes")

    def on_mount(self) -> None:
        try:
            self.refresh_all()
            self.say(self.ready_text(), about="ready")
        except WmdsError as exc:
            self.store_trouble(exc)

    # -- questions -----------------------------------------------------------------------------

    @property
    def prompt(self) -> PromptPanel:
        return self.query_one(PromptPanel)

    def ask(self, prompt: Prompt, answer: Answer, detail: str = "", value: str = "") -> None:
        """Ask `prompt` in the panel over this screen (`PromptPanel`); `answer` gets the text,
        or None on Esc. Until it answers, this screen's keys and clicks do nothing."""
        self.prompt.ask(prompt, answer, detail, value)

    def covered(self) -> bool:
        """A panel is open over the screen (a question, the help): its keys are the panel's."""
        return self.prompt.is_open or self.query_one(HelpPanel).is_open

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        return not self.covered()  # a key typed while a panel is open is the panel's

    def on_descendant_focus(self, event: events.DescendantFocus) -> None:
        self.prompt.keep_focus(event.widget)
        self.query_one(HelpPanel).keep_focus(event.widget)

    def on_screen_resume(self) -> None:
        release_render_caches()  # a dialog above closed: nothing of it may stay (wm_console.leaks)

    def ready_text(self) -> str:
        return "Ready. ? help, ctrl+p every action."

    # -- helpers -----------------------------------------------------------------------------

    def act(self, what: Callable[[], T], done: str | Callable[[T], str] | None = None) -> T | None:
        """Run a session action; a refusal or failure is a notification, never a traceback."""
        try:
            result = what()
        except ActionError as exc:
            self.notify(str(exc), title="Not done", severity="error", timeout=6)
            self.say(str(exc), "error")
            return None
        except WmdsError as exc:  # the store itself failed (e.g. an attached node is gone)
            self.store_trouble(exc)
            return None
        if done is not None:
            message = done(result) if callable(done) else done
            self.notify(message, timeout=3)
            self.say(message, "ok")
        return result

    def store_trouble(self, exc: Exception) -> None:
        """Say (at most every few seconds) that the world model could not be read/written."""
        now = time.monotonic()
        if now - self._trouble_at > TROUBLE_EVERY_S:
            self._trouble_at = now
            message = f"world model unavailable: {exc}"
            self.notify(message, title="Store", severity="error", timeout=6)
            self.say(message, "error")

    def say(self, message: str, kind: str = "info", about: str = "") -> None:
        """Say `message` on the status line (`about` tags it: see `StatusLine.say`)."""
        for status in self.query(StatusLine):
            status.say(message, kind, about)

    def saying(self) -> str:
        """What the status line's message is about ("" when untagged)."""
        return next((s.about for s in self.query(StatusLine)), "")

    def role_actions(self) -> list[Action]:
        return list(self.ACTIONS)

    def focus_now(self, widget: Widget) -> None:
        """Focus `widget` before the next key is read (`Widget.focus` waits its turn in the
        app's queue, behind keys typed already: Enter after ``p`` would go elsewhere)."""
        self.set_focus(widget)
        if self.focused is not widget:  # not focusable yet (a tab being shown): when it is
            widget.focus()

    @property
    def map_view(self) -> MapView:
        return self.query_one(MapView)

    # -- picking on the map ------------------------------------------------------------------

    PICK_PROMPTS: ClassVar[dict[str, str]] = {
        "position": "Update Position: move the cursor to where you are, Enter to confirm",
        "poi": "Designate POI: move the cursor to the point, Enter to confirm",
        "initial_pose": "Initial pose: move the cursor to the robot, Enter to confirm",
    }

    def start_pick(self, purpose: str) -> None:
        self.picking = purpose
        self.picks += 1
        self.show_map()
        self.focus_now(self.map_view)
        self.say(self.PICK_PROMPTS[purpose] + " (Esc cancels)", "prompt", about="pick")

    def show_map(self) -> None:
        """Make the map visible (roles whose map is in a tab switch to it)."""

    def action_choose(self) -> None:
        """Enter: on the map, the point under the cursor (a pick, or what is there); on a
        list, its row. Done now, when the key arrives, so a dialog it opens is on top before
        the next key is read; elsewhere Enter does what the focused widget does with it."""
        focused = self.focused
        if isinstance(focused, MapView):
            self.map_point_chosen(focused, *focused.select_point())
        elif isinstance(focused, ModelTable) and focused.selected is not None:
            self.row_chosen(focused, focused.selected)
        else:
            raise SkipAction()

    def on_map_view_cell_selected(self, event: MapView.CellSelected) -> None:
        event.stop()
        if self.covered():
            return  # a click on the map while a panel is open
        self.map_point_chosen(event.map_view, event.x, event.y, event.gx, event.gy)

    def map_point_chosen(self, view: MapView, x: float, y: float, gx: int, gy: int) -> None:
        purpose, self.picking = self.picking, None
        if purpose is None:
            self.opened_on_map(view, gx, gy)
            return
        self.picked(purpose, x, y)

    def picked(self, purpose: str, x: float, y: float) -> None:
        if purpose == "position":
            self.act(
                lambda: self.session.update_position(x, y),
                lambda p: f"position updated to ({p.x:.1f}, {p.y:.1f})",
            )
            self.redraw_now()

    def opened_on_map(self, view: MapView, gx: int, gy: int) -> None:
        """Enter / click on the map outside of a pick: roles open what is there."""

    def on_model_table_chosen(self, event: ModelTable.Chosen) -> None:
        event.stop()
        if self.covered():
            return
        self.row_chosen(event.table, event.key)

    def row_chosen(self, table: ModelTable, key: str) -> None:
        """Enter / click on a list's row: roles open (or go to) what it names."""

    def answered_late(self, pick: int) -> bool:
        """A dialog of pick number `pick` answers after another pick began: say nothing."""
        return pick != self.picks or self.picking is not None

    def pick_answer(
        self, cancelled: str, answered: Callable[[A], None]
    ) -> Callable[[A | None], None]:
        """The callback of the dialog the current pick opens: `answered` gets its answer; a
        cancel (None) says `cancelled`, unless another pick began meanwhile."""
        pick = self.picks

        def given(answer: A | None) -> None:
            if answer is None:
                if not self.answered_late(pick):
                    self.say(cancelled)
                return
            answered(answer)

        return given

    def action_cancel(self) -> None:
        if self.picking is not None:
            self.picking = None
            self.say("cancelled: nothing picked")

    # -- actions for everyone ----------------------------------------------------------------

    def action_update_position(self) -> None:
        self.start_pick("position")

    def action_start_alert(self) -> None:
        def reason_given(reason: str | None) -> None:
            if reason and self.act(lambda: self.session.start_alert(reason)) is not None:
                message = f"alert started: {reason}"
                self.notify(message, timeout=3)
                self.say(message, "ok", about="alert")
                self.refresh_nodes()

        self.ask(ALERT_REASON, reason_given)

    def action_clear_alert(self) -> None:
        self.act(self.session.clear_own_alert, "your alert is cleared")
        self.refresh_nodes()

    def action_help(self) -> None:
        keys = [(a.key, f"{a.title}: {a.help}") for a in self.role_actions()]
        self.query_one(HelpPanel).open(f"{self.ROLE_TITLE}: keys", keys)

    # -- changes -----------------------------------------------------------------------------

    def on_world_changed(self, message: WorldChanged) -> None:
        try:
            self.world_changed(message.notice)
        except WmdsError as exc:
            self.store_trouble(exc)

    def world_changed(self, notice: Notice) -> None:
        if isinstance(notice, OperationChanged):
            self.refresh_indicator()
            self.refresh_identity()
        elif isinstance(notice, NodesChanged | AlertsChanged):
            self.refresh_nodes()
            self.schedule_redraw(PositionsChanged)
            if isinstance(notice, AlertsChanged) and self.session.node_id in notice.nodes:
                self.own_alert_changed()
            if isinstance(notice, AlertsChanged):
                self.tak_alerts_changed(notice.nodes)
        elif isinstance(notice, MapChanged | PositionsChanged | RobotsChanged):
            self.schedule_redraw(type(notice))
        else:
            self.changed(notice)

    def changed(self, notice: Notice) -> None:
        """POIs, snapshots, objects, annotations: subclasses refresh their panels."""
        if isinstance(
            notice,
            PoisChanged | ProposalsChanged | SnapshotsChanged | ObjectsChanged | AnnotationsChanged,
        ):
            self.schedule_redraw(PositionsChanged)

    def schedule_redraw(self, kind: type[Notice]) -> None:
        self._dirty.add(kind)
        if not self._redraw_pending:
            self._redraw_pending = True
            self.set_timer(REDRAW_S, self._redraw)

    def _redraw(self) -> None:
        self._redraw_pending = False
        try:
            self.redraw()
        except WmdsError as exc:
            self.store_trouble(exc)

    def redraw(self) -> None:
        dirty, self._dirty = self._dirty, set()
        if MapChanged in dirty:
            self.refresh_map()
        self.refresh_markers()
        if RobotsChanged in dirty or PositionsChanged in dirty:
            self.refresh_robots()

    def redraw_now(self) -> None:
        self.refresh_markers()
        self.refresh_nodes()

    def own_alert_changed(self) -> None:
        """This node's alert changed: a status line still saying it started is replaced
        when it is no longer raised (cleared here, or by the commander)."""
        if self.saying() != "alert":
            return
        me = self.session.node_id
        mine = next((a for a in self.session.alerts(active_only=False) if a.node_id == me), None)
        if mine is not None and mine.active:
            return
        writer = mine.set_by_writer if mine is not None else None
        by = writer.text if writer is not None and writer.node_id != me else ""
        self.say(f"your alert was cleared by {by}" if by else "your alert is cleared")

    def tak_alerts_changed(self, nodes: Iterable[str]) -> None:
        """Say a TAK emergency raised (by a gateway, for a TAK user) among `nodes`, once."""
        changed = set(nodes)
        if not changed:
            return
        for alert in self.session.alerts(active_only=False):
            if alert.node_id not in changed or not alert.from_tak:
                continue
            said = (alert.node_id, alert.reason)
            if not alert.active:
                self._tak_alerts = {a for a in self._tak_alerts if a[0] != alert.node_id}
            elif said not in self._tak_alerts:
                self._tak_alerts.add(said)
                message = f"TAK emergency: {alert.source_text}: {alert.reason}"
                self.notify(message, title="Alert", severity="warning", timeout=8)
                self.say(message, "warning", about="tak-alert")

    # -- refreshing --------------------------------------------------------------------------

    def refresh_all(self) -> None:
        self.refresh_indicator()
        self.refresh_identity()
        self.refresh_trust()
        self.refresh_nodes()
        self.refresh_map()
        self.refresh_panels()
        self.refresh_markers()
        self.refresh_robots()

    def refresh_identity(self) -> None:
        op = self.session.operation()
        text = Text(no_wrap=True, overflow="ellipsis")
        text.append(f" {self.ROLE_TITLE} ", style="bold reverse")
        text.append(f" {self.session.name}")
        if self.session.role == "commander":
            if op.holds_command:
                text.append("  COMMAND HELD", style="bold green")
            else:
                text.append("  a: assume command", style="yellow")
        for identity in self.query("#identity").results(Static):
            identity.update(text)

    def widgets_of(self, kind: type[W]) -> tuple[W, ...]:
        """The screen's widgets of `kind`, found once (a query walks the whole screen: about
        0.7 ms, several times a second on a live map); a role composes them once."""
        found = self._widgets.get(kind)
        if found is None:
            found = tuple(self.query(kind).results(kind))
            if found:
                self._widgets[kind] = found
        return found  # type: ignore[return-value]

    def refresh_trust(self) -> None:
        """The node view's title: whose records the node believes (development mode: none)."""
        trust = self.session.trust()
        for table in self.widgets_of(NodeList):
            table.show_trust(trust)

    def refresh_nodes(self) -> None:
        for table in self.widgets_of(NodeList):
            table.show(self.session.nodes())

    def refresh_map(self) -> None:
        for view in self.widgets_of(MapView):
            view.set_grid(self.session.grid())

    def refresh_panels(self) -> None:
        """Role panels (POIs, snapshots, objects)."""

    def refresh_robots(self) -> None:
        """Robot status panels."""

    def refresh_markers(self) -> None:
        shots = self.session.snapshots()
        markers = list(self.markers(shots))
        annotations = annotation_highlights(self.session.annotations())  # beneath the markers
        thumbnails = {shot.snapshot_id: shot.thumbnail for shot in shots}
        for view in self.widgets_of(MapView):
            view.set_markers(markers, annotations, thumbnails)

    def markers(self, shots: Iterable[SnapshotView]) -> Iterable[Marker]:
        session = self.session
        for poi in session.pois():
            yield Marker(MarkerKind.POI, poi.x, poi.y, label=str(poi.number), key=poi.poi_id)
        for proposal in session.proposals():
            yield Marker(MarkerKind.PROPOSAL, proposal.x, proposal.y, label=proposal.label,
                         key=proposal.proposal_id)  # fmt: skip
        for shot in shots:
            yield Marker(MarkerKind.SNAPSHOT, shot.pose.x, shot.pose.y, key=shot.snapshot_id)
        for obj in session.objects():
            if obj.x is None or obj.y is None:
                continue
            kind = MarkerKind.HAZARD if obj.hazard else MarkerKind.OBJECT
            yield Marker(kind, obj.x, obj.y, label=obj.title, key=obj.object_id)
        for node in session.nodes():
            pose = node.pose
            if pose is None or not (math.isfinite(pose.x) and math.isfinite(pose.y)):
                continue
            if node.is_robot:
                kind = ROBOT_KINDS.get(node.robot_kind, MarkerKind.ROBOT)
                yield Marker(kind, pose.x, pose.y, label=node.name, heading=pose.heading,
                             pin=True, key=node.node_id)  # fmt: skip
            else:
                kind = (
                    MarkerKind.TAK
                    if node.is_tak
                    else PERSON_KINDS.get(node.role, MarkerKind.PERSON)
                )
                style = "bold white on red" if node.alert_active else None
                yield Marker(kind, pose.x, pose.y, label=node.name, style=style, key=node.node_id)
