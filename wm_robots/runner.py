"""The robots' runners: the only part of `wm_robots` that knows asyncio and the WMDS node.

A runner owns one `RobotSim` (ground truth) and one agent (`MapperAgent` or `SurveyorAgent`)
and steps them in a fixed-rate loop (10 Hz by default, drift-free: each tick is scheduled at
``start + n * period`` on ``loop.time()``; a tick that starts late counts as an overrun, and
ticks that could not be run in time are skipped rather than bunched). Per tick it

1. reads this robot's inputs from the local store: the latest command (``commands``
   ``/robots/<node id>/command``; a command is handled once, by its id) and the teleoperation
   velocity (``teleop`` ``/robots/<node id>/velocity``; its age is the time since this node
   received the latest version, so a robot stops when commands stop arriving); both are
   obeyed only from their verified writer's authority (`wm_robots.authority`: a command from
   the operator bound to this robot or the commander, a velocity from the bound operator; a
   refused command is acked ``refused`` with the reason, a refused velocity ignored; in the
   development mode, no credential, everyone is obeyed),
2. steps the simulator with the previous command, senses (odometry, lidar) and ticks the agent,
3. writes what operators see: acks (``/robots/<id>/ack``, state ``refused`` with a reason for
   bad commands), its status (``/robots/<id>/status``, on change, at most `status_hz`), its
   self-location (``positions``, `location_hz`), and the map (mapper, through `GridPublisher`,
   about 1 Hz, changed tiles only) or snapshots (surveyor, through `SnapshotStore`).

Where it writes: the robot's team info, status, acks and self-location go through a JAUS
`TransportService` (the robot is a local component of its node's Transport Service, as in the
seed). The map and snapshots are written by their world model services (`GridPublisher`,
`SnapshotStore`), which sit beside the Transport Service on the node and write its store
directly (they batch tiles and fragment images; Publish messages would only add a copy). Reads
are local store reads: every input is the latest value of a key, so polling it each tick is
enough and catches up by itself after a network loss (the node keeps running, not hearing
anyone, and replication brings the missed records when the network is back).

Ids: a robot's key segment is its node id (what `wm_console.services.session` uses).
Identifiers of robots are stable across restarts (the node keeps its id in its data
directory); a command already acknowledged (the ack names its id) is not run again.

Restarts (`wm_robots.resume`): a robot whose store holds its own last self-location starts
there (simulated truth and localisation, heading too) unless told where (`start_pose`) or
told not to (`resume=False`); a stored pose the world does not allow gives the spawn pose,
with a log line saying why. On stopping it writes its self-location once more, so the next
start is where it stopped. The mapper starts from the map its store holds (its own earlier
tiles and whatever it received, the held meta's geometry kept), waiting at most
`RunnerConfig.map_wait_s` for the team's when it holds none, and keeps taking in cells of
held tiles it does not know: a tile it publishes never has fewer known cells than the
version it held (a version arriving between a merge and the next publication excepted; the
mapper is the map's only writer, so only a store that lost its own writes meets one).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel

from wm_robots.agent import (
    MapperAgent,
    MapperMode,
    MapperOutput,
    SnapshotRequest,
    SurveyorAgent,
    SurveyorOutput,
    SurveyorState,
)
from wm_robots.authority import Writer, may_command, may_teleoperate
from wm_robots.kinematics import Pose
from wm_robots.resume import StartPose, choose_start, map_settled
from wm_robots.sim import RobotSim, SimConfig
from wm_robots.world import World, spawn_pose
from wmds.aio import Node
from wmds.core.errors import WmdsError
from wmds.core.record import Entry, Record
from wmds.services import ontology as o
from wmds.services.grid import (
    GridMeta,
    GridPublisher,
    GridSubscriber,
    GridUpdate,
    OccupancyGrid,
    tiles_where,
)
from wmds.services.jaus import Code, LocalComponent, TransportService
from wmds.services.jaus_messages import JausId, parse_node
from wmds.services.snapshots import SnapshotStore
from wmds.services.world import WorldModel

log = logging.getLogger("wm_robots.runner")

ROBOT_COMPONENT = 2  # the robot's JAUS component on its node (the Transport Service is 1)
DEFAULT_JAUS_NODE = {"mapper": "1.2", "surveyor": "1.3"}  # subsystem.node, unless configured
# Topics a robot reads or writes: the node must hold them even when started with --topics.
ROBOT_TOPICS = (o.TEAM, o.POSITIONS, o.POIS, o.COMMANDS, o.TELEOP, o.MAP, o.SNAPSHOTS)


@dataclass(frozen=True, slots=True)
class RunnerConfig:
    """Rates of a runner: the control loop (`rate_hz`), the self-location, the status (at most,
    and at least every `status_heartbeat_s`), the map (mapper: publish; surveyor: take the
    received map into the agent), how long a goto_poi waits for its POI to arrive, and how
    long a mapper holding no map waits at start for the team's (at most)."""

    rate_hz: float = 10.0
    location_hz: float = 4.0
    status_hz: float = 2.0
    status_heartbeat_s: float = 5.0
    map_hz: float = 1.0
    poi_wait_s: float = 3.0
    map_wait_s: float = 3.0

    def __post_init__(self) -> None:
        for name in ("rate_hz", "location_hz", "status_hz", "map_hz"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        if not self.map_wait_s >= 0:
            raise ValueError(f"map_wait_s must be >= 0, got {self.map_wait_s!r}")


@dataclass(slots=True)
class LoopStats:
    """What the loop did: ticks run, overruns (ticks that ended after the next one was due),
    ticks skipped (whole periods lost to an overrun), the longest tick and the total time spent
    in ticks (s, loop time), and counts of snapshots, map publications, commands, refusals
    (acks ``refused``), and commands and velocities not obeyed for their writer
    (`wm_robots.authority`)."""

    ticks: int = 0
    overruns: int = 0
    skipped: int = 0
    max_tick_s: float = 0.0
    tick_s: float = 0.0
    snapshots: int = 0
    map_publishes: int = 0
    commands: int = 0
    refused: int = 0
    unauthorized: int = 0


@dataclass(slots=True)
class _Pending:
    """The command being carried out: its id, kind and what its ack last said."""

    command: o.RobotCommand
    received: float
    acked: tuple[str, str, float] = ("", "", -1.0)
    extra: dict[str, Any] = field(default_factory=dict)


def _wrap(theta: float) -> float:
    return math.atan2(math.sin(theta), math.cos(theta))


def _text(message: str) -> str:
    return message if len(message) <= o.TEXT_MAX else message[: o.TEXT_MAX - 3] + "..."


class RobotRunner(ABC):
    """The common part of both runners: node services, inputs, fixed-rate loop, outputs.

    ``runner = MapperRunner(node, world, seed=1); await runner.start(); await runner.run(stop)``
    where `stop` is an `asyncio.Event`; ``await runner.close()`` after. The node is the
    caller's (started before the runner is made: its store says where the robot stopped,
    stopped after `close`). `start_pose` puts the robot there; without it, it resumes at its
    stored pose (unless `resume` is False) or starts at the world's spawn pose.
    """

    kind: ClassVar[str]

    def __init__(
        self,
        node: Node,
        world: World,
        *,
        seed: int = 1,
        start_pose: tuple[float, float, float] | None = None,
        resume: bool = True,
        jaus_node: str | None = None,
        config: RunnerConfig | None = None,
    ) -> None:
        self.node = node
        self.world_truth = world
        self.config = config or RunnerConfig()
        self.dt = 1.0 / self.config.rate_hz
        # Independent seeded streams: the simulator's noise must not depend on the agent's draws.
        sim_seed, agent_seed = np.random.SeedSequence(seed).spawn(2)
        sim_rng = np.random.default_rng(sim_seed)
        self.agent_rng = np.random.default_rng(agent_seed)
        self.wm = WorldModel(node)
        self.start_at: StartPose = self._start_pose(world, start_pose, resume)
        self.sim = RobotSim(world, self.start_at.pose, sim_rng)
        subsystem, number = parse_node(
            jaus_node or node.config.jaus_id or DEFAULT_JAUS_NODE[self.kind]
        )
        self.jaus_transport = JausId(subsystem, number, 1)
        self.jaus_robot = JausId(subsystem, number, ROBOT_COMPONENT)
        self.stats = LoopStats()
        self.v = 0.0
        self.w = 0.0
        self.now = 0.0  # simulated time of the agent (s): ticks x dt
        self._transport: TransportService | None = None
        self._component: LocalComponent | None = None
        self._pending: _Pending | None = None
        self._command_dot: object = None  # the version of the command last obeyed
        self._command_dots: frozenset[object] = frozenset()  # every version already judged
        self._velocity_dot: object = None
        self._velocity: o.Velocity | None = None
        self._velocity_at = -math.inf  # loop time the latest velocity was received
        self._teleop_refusal: str | None = None  # the latest velocity's, logged once
        self._last_location = -math.inf
        self._last_status = -math.inf
        self._status_sent: tuple[Any, ...] | None = None
        self._started = False
        self._publish_failures = 0

    # -- identity --------------------------------------------------------------------------

    @property
    def robot_id(self) -> str:
        """The robot's key segment in ``commands`` and ``teleop``: its node id."""
        return self.node.node_id

    @property
    def pose(self) -> Pose | None:
        """The robot's own pose estimate (None while it is not localised)."""
        return None

    # -- lifecycle -------------------------------------------------------------------------

    def _start_pose(
        self, world: World, given: tuple[float, float, float] | None, resume: bool
    ) -> StartPose:
        if given is not None:
            pose = (float(given[0]), float(given[1]), float(given[2]))
            return StartPose(pose, False, "at the given start pose")
        spawn = spawn_pose(world, self.kind)
        if not resume:
            return StartPose(spawn, False, "at its spawn pose (not resuming its stored one)")
        try:
            entry = self.wm.get(o.POSITIONS, o.location_key(self.robot_id))
        except WmdsError as exc:  # a node not holding positions: nothing to resume from
            log.warning("%s: cannot read its stored pose: %s", self.kind, exc)
            entry = None
        start = choose_start(world, entry, self.robot_id, spawn, SimConfig().radius)
        if start.resumed:
            log.info("%s %s", self.kind, start.note)
        elif entry is not None and entry.value is not None:
            log.warning("%s starts %s", self.kind, start.note)
        return start

    async def start(self) -> None:
        """Connect to the node's Transport Service and publish the robot's team info."""
        if self._started:
            return
        node = self.node
        if not node.subscribes_all:
            for topic in ROBOT_TOPICS:
                if topic not in node.topics:
                    node.subscribe(topic)
        self._transport = TransportService(node, self.jaus_transport)
        self._component = self._transport.connect(self.jaus_robot)
        self._started = True
        self._publish_model(
            o.TEAM,
            o.info_key(node.node_id),
            o.NodeInfo,
            name=node.name,
            role="robot",
            robot_kind=self.kind,
            jaus_id=str(self.jaus_transport),
        )
        # A command acknowledged before a restart is done: do not run (or refuse) it again.
        entry = self.wm.get(o.COMMANDS, o.command_key(self.robot_id))
        ack = self.wm.ack_of(self.robot_id) if entry is not None else None
        if entry is not None and ack is not None:
            ids = {c.id for c in map(self._parse_command, entry.versions) if c is not None}
            if ack.command_id in ids:
                self._command_dots = frozenset(r.dot for r in entry.versions)
                obeyed = self._obeyed_command(entry)
                self._command_dot = None if obeyed is None else obeyed[0].dot
        entry = self.wm.get(o.TELEOP, o.velocity_key(self.robot_id))
        self._velocity_dot = _dot(entry)  # an old velocity is old: age infinite

    async def close(self) -> None:
        """Stop the robot (zero command), write where it stopped and disconnect; the node
        stays the caller's."""
        self.v = self.w = 0.0
        if self._component is not None and self.stats.ticks:
            with contextlib.suppress(Exception):  # stopping must not fail on a last write
                self._publish_location()
        if self._component is not None:
            self._component.close()
            self._component = None
        if self._transport is not None:
            await self._transport.close()
            self._transport = None
        self._started = False

    async def __aenter__(self) -> RobotRunner:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # -- the fixed-rate loop ---------------------------------------------------------------

    async def run(
        self, stop: asyncio.Event | None = None, *, duration: float | None = None
    ) -> None:
        """Tick at `config.rate_hz` until `stop` is set (or `duration` s of loop time pass)."""
        if not self._started:
            await self.start()
        loop = asyncio.get_running_loop()
        stop = stop or asyncio.Event()
        period = self.dt
        t0 = loop.time()
        end = math.inf if duration is None else t0 + duration
        n = 0  # index of the next tick: it is due at t0 + n * period
        while not stop.is_set():
            begin = loop.time()
            if begin >= end:
                break
            try:
                self.tick(begin)
            except Exception:  # a bug in one tick must not stop the robot's loop
                log.exception("%s tick failed", self.kind)
            finished = loop.time()
            spent = finished - begin
            self.stats.tick_s += spent
            self.stats.max_tick_s = max(self.stats.max_tick_s, spent)
            n += 1
            delay = t0 + n * period - finished
            if delay <= 0:  # an overrun: the next tick was due before this one ended
                self.stats.overruns += 1
                behind = int(-delay // period)
                if behind:  # whole periods lost: skip them (no bunching, still on the grid)
                    self.stats.skipped += behind
                    n += behind
                    delay += behind * period
                await asyncio.sleep(0)  # let the node's I/O run even when behind
            if delay > 0:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), delay)
        self.v = self.w = 0.0

    def tick(self, wall: float) -> None:
        """One control period at loop time `wall`: inputs, simulator, agent, outputs."""
        self.stats.ticks += 1
        self.now = self.stats.ticks * self.dt
        self._read_inputs(wall)
        self.sim.step(self.v, self.w, self.dt)
        self.step(wall, self.sim.odometry, self.sim.scan)
        self._publish_outputs(wall)

    # -- what each robot does --------------------------------------------------------------

    @abstractmethod
    def step(self, wall: float, odom: Pose, scan: Callable[[], Any]) -> None:
        """Tick the agent (set `self.v`, `self.w`); `scan()` senses the lidar."""

    @abstractmethod
    def handle_command(self, pending: _Pending) -> None:
        """Start carrying out a new command (ack it: accepted, refused, done...)."""

    @abstractmethod
    def status(self) -> tuple[o.RobotMode, o.Goal | None, float, str]:
        """(mode, goal, path progress, message) for the status record."""

    # -- inputs ----------------------------------------------------------------------------

    def _parse_command(self, record: Record) -> o.RobotCommand | None:
        if record.value is None:
            return None
        try:
            command = o.parse(o.COMMANDS, record.key, record.value)
        except o.OntologyError as exc:
            log.warning("ignoring a malformed command: %s", exc)
            return None
        return command if isinstance(command, o.RobotCommand) else None

    def _read_inputs(self, wall: float) -> None:
        entry = self.wm.get(o.COMMANDS, o.command_key(self.robot_id))
        if entry is not None and self._command_dots != {r.dot for r in entry.versions}:
            self._read_command(entry)
        entry = self.wm.get(o.TELEOP, o.velocity_key(self.robot_id))
        dot = _dot(entry)
        if entry is not None and dot != self._velocity_dot:
            self._velocity_dot = dot
            writer, robot = self._authority()
            refusal = may_teleoperate(writer(entry.winner), robot)
            if refusal is not None:  # ignored: the latest obeyed velocity ages and times out
                self.stats.unauthorized += 1
                if refusal != self._teleop_refusal:
                    log.warning("ignoring teleoperation: %s", refusal)
                self._teleop_refusal = refusal
            else:
                self._teleop_refusal = None
                self._take_velocity(entry, wall)

    def _read_command(self, entry: Entry) -> None:
        """New versions of the command key: ack a refusal of each new one whose writer this
        robot does not obey, then carry out the obeyed one if it is new."""
        judged, self._command_dots = self._command_dots, frozenset(r.dot for r in entry.versions)
        writer, robot = self._authority()
        for record in entry.versions:
            command = None if record.dot in judged else self._parse_command(record)
            refusal = None if command is None else may_command(writer(record), robot)
            if command is not None and refusal is not None:
                self.stats.commands += 1
                self.stats.unauthorized += 1
                self.ack(_Pending(command, self.now), "refused", refusal)  # the current goes on
        obeyed = self._obeyed_command(entry)
        if obeyed is None or obeyed[0].dot == self._command_dot:
            return
        record, command = obeyed
        self._command_dot = record.dot
        self.stats.commands += 1
        self._pending = _Pending(command, self.now)
        log.info("command %s %s", command.kind, command.id)
        self.handle_command(self._pending)

    def _obeyed_command(self, entry: Entry) -> tuple[Record, o.RobotCommand] | None:
        """The command to carry out: the first version (winner first) that is a command and
        whose writer this robot obeys. A refused version never hides a concurrent one that is
        obeyed (a rogue's write concurrent with the operator's could otherwise win)."""
        writer, robot = self._authority()
        for record in entry.versions:
            command = self._parse_command(record)
            if command is not None and may_command(writer(record), robot) is None:
                return record, command
        return None

    def _authority(self) -> tuple[Callable[[Record], Writer | None], str | None]:
        """(the verified writer of a record, this robot's member id); in the development mode
        (no credential, nobody verified) no writer and no member id: `may_command` obeys."""
        member = self.node.member
        if member is None:
            return (lambda record: None), None
        return (lambda record: self.node.writer(record.dot.node)), member.id

    def _take_velocity(self, entry: Entry, wall: float) -> None:
        try:
            self._velocity = self.wm.read(o.TELEOP, entry.key, o.Velocity, entry)
        except o.OntologyError as exc:
            log.warning("ignoring a malformed velocity: %s", exc)
            self._velocity = None
        if self._velocity is not None:
            self._velocity_at = wall
            self.on_velocity(self._velocity)

    @abstractmethod
    def on_velocity(self, velocity: o.Velocity) -> None:
        """A new teleoperation velocity arrived."""

    def teleop_input(self, wall: float) -> tuple[tuple[float, float] | None, float]:
        """The latest velocity and its age (s since it was received here)."""
        if self._velocity is None:
            return None, math.inf
        return (self._velocity.linear, self._velocity.angular), wall - self._velocity_at

    # -- outputs ---------------------------------------------------------------------------

    def ack(
        self, pending: _Pending, state: o.AckState, reason: str = "", progress: float = 0.0
    ) -> None:
        """Acknowledge the current command (written only when state, reason or progress
        changed)."""
        progress = max(0.0, min(1.0, round(progress, 2)))
        said = (state, reason, progress)
        if pending.acked == said:
            return
        pending.acked = said
        if state == "refused":
            self.stats.refused += 1
            log.info("refused %s %s: %s", pending.command.kind, pending.command.id, reason)
        self._publish_model(
            o.COMMANDS,
            o.ack_key(self.robot_id),
            o.CommandAck,
            command_id=pending.command.id,
            state=state,
            reason=_text(reason),
            progress=progress,
        )

    def _publish_location(self) -> None:
        pose = self.pose
        if pose is None:
            return
        self._publish_model(
            o.POSITIONS,
            o.location_key(self.node.node_id),
            o.Location,
            x=float(pose.x),
            y=float(pose.y),
            heading=_wrap(float(pose.theta)),
            source="self-located",
            stamp_ms=_now_ms(),
        )

    def _publish_outputs(self, wall: float) -> None:
        if wall - self._last_location >= 1.0 / self.config.location_hz and self.pose is not None:
            self._last_location = wall
            self._publish_location()
        mode, goal, progress, message = self.status()
        progress = max(0.0, min(1.0, round(progress, 2)))
        said = (mode, goal, progress, _text(message))
        since = wall - self._last_status
        changed = said != self._status_sent and since >= 1.0 / self.config.status_hz
        if changed or since >= self.config.status_heartbeat_s:
            self._last_status = wall
            self._status_sent = said
            self._publish_model(
                o.COMMANDS,
                o.status_key(self.robot_id),
                o.RobotStatus,
                mode=mode,
                goal=goal,
                path_progress=progress,
                message=said[3],
            )

    def _publish_model(self, topic: str, key: str, model: type[o.Schema], **fields: Any) -> None:
        """Validate a value against the ontology and publish it through the Transport Service."""
        component = self._component
        if component is None:
            return
        value: BaseModel = o.build(model, topic, key, **fields)
        reply = component.publish(topic, key, o.to_value(value))
        if reply is not None and reply.code == Code.REJECT_REQUEST:
            self._publish_failures += 1
            log.warning("publishing %s %s was rejected: %s", topic, key, reply.body)


def _dot(entry: Entry | None) -> object:
    return None if entry is None else entry.winner.dot


def _now_ms() -> int:
    from wmds.services.world import now_ms

    return now_ms()


# ----------------------------------------------------------------------------------- mapper
class MapperRunner(RobotRunner):
    """The mapping robot: teleoperated (or exploring), publishes its map about once a second."""

    kind = "mapper"

    def __init__(self, node: Node, world: World, *, explore: bool = False, **kw: Any) -> None:
        super().__init__(node, world, **kw)
        x, y, theta = self.sim.pose  # the start pose is known: the global frame starts here
        self.agent = MapperAgent(
            (x, y, theta), self.agent_rng, mode=MapperMode.EXPLORE if explore else "teleop"
        )
        self.output: MapperOutput | None = None
        self.publisher: GridPublisher | None = None
        self.held: GridSubscriber | None = None  # the map this node holds (own tiles too)
        self.resumed_cells = 0  # known cells taken from the held map at start
        self._held_tiles: set[tuple[int, int]] | None = set()  # changed since a merge; None: all
        self._merge_problem = ""
        self._map_dirty = True
        self._last_map = -math.inf
        self._exploring_command: _Pending | None = None

    async def start(self) -> None:
        await super().start()
        if self.held is None:
            self.held = GridSubscriber(self.node)
            self.held.add_listener(self._on_held)
            await self.held.start()
            if self.held.grid is None and self.config.map_wait_s > 0:
                await self._wait_for_team_map(self.held)
            self._resume_map(self.held)
        if self.publisher is None:
            self.publisher = GridPublisher(self.node, max_rate_hz=self.config.map_hz * 1.25)

    async def close(self) -> None:
        if self.publisher is not None:
            with contextlib.suppress(Exception):
                self.publish_map(force=True)
            self.publisher.close()
            self.publisher = None
        if self.held is not None:
            await self.held.close()
            self.held = None
        await super().close()

    # -- the held map ----------------------------------------------------------------------

    def _on_held(self, update: GridUpdate) -> None:
        if update.reloaded or self._held_tiles is None:
            self._held_tiles = None
        else:
            self._held_tiles |= update.tiles

    async def _wait_for_team_map(self, held: GridSubscriber) -> None:
        """Holding no map: wait (at most `map_wait_s`) for the team's to arrive by catch-up,
        until no peer heard knows map records this node lacks."""
        loop = asyncio.get_running_loop()
        began = loop.time()
        changed = asyncio.Event()
        remove = held.add_listener(lambda update: changed.set())
        interval = self.node.config.beacon_interval
        try:
            while True:
                elapsed = loop.time() - began
                if map_settled(self.node.peers(), held.grid is not None, elapsed, interval):
                    break
                left = self.config.map_wait_s - elapsed
                if left <= 0:
                    log.warning("mapper: the team's map did not arrive in %.1f s", elapsed)
                    break
                changed.clear()  # peers' states change without an event: look again soon
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(changed.wait(), min(left, 0.1))
        finally:
            remove()

    def _resume_map(self, held: GridSubscriber) -> None:
        """Start the agent's map from the held one (its geometry and cells)."""
        self._held_tiles = set()
        grid = held.grid
        if grid is None:
            return
        try:
            self.resumed_cells = self.agent.resume_map(grid.data, grid.meta.to_value())
        except ValueError as exc:
            log.warning("mapper: not starting from the held map: %s", exc)
            return
        tiles = len(tiles_where(grid.meta, grid.data >= 0))
        log.info("mapper: starting from the held map, %d tiles with %d known cells",
                 tiles, self.resumed_cells)  # fmt: skip

    def _merge_held(self) -> None:
        """Take the cells of the held map the agent's does not know (tiles received, or a
        held version with more known cells than the agent's)."""
        held, tiles = self.held, self._held_tiles
        if tiles == set() or held is None or held.grid is None:
            return
        self._held_tiles = set()
        grid = held.grid
        meta = grid.meta.to_value()
        parts = [(grid.data, meta)] if tiles is None else []
        for tx, ty in sorted(tiles or ()):  # only the tiles that changed: cheap at 1 Hz
            if grid.meta.has_tile(tx, ty):
                rows, cols = grid.meta.tile_slices(tx, ty)
                res = grid.meta.resolution
                where = {**meta, "origin_x": grid.meta.origin_x + cols.start * res,
                         "origin_y": grid.meta.origin_y + rows.start * res}  # fmt: skip
                parts.append((grid.tile(tx, ty), where))
        try:
            taken = sum(self.agent.merge_map(cells, where) for cells, where in parts)
        except ValueError as exc:
            if str(exc) != self._merge_problem:  # once per problem, not once a second
                log.warning("mapper: the held map cannot be merged: %s", exc)
            self._merge_problem = str(exc)
            return
        self._merge_problem = ""
        if taken:
            self._map_dirty = True
            log.info("mapper: took %d known cells of the held map", taken)

    @property
    def pose(self) -> Pose | None:
        return self.agent.pose

    def step(self, wall: float, odom: Pose, scan: Callable[[], Any]) -> None:
        teleop, age = self.teleop_input(wall)
        out = self.agent.tick(self.now, tuple(odom), scan(), teleop, age)
        self.output = out
        self.v, self.w = out.v, out.w
        if out.changed_tiles:
            self._map_dirty = True
        if wall - self._last_map >= 1.0 / self.config.map_hz:
            self._last_map = wall
            self.publish_map()
        pending = self._exploring_command
        if pending is not None and self._pending is pending:
            if self.agent.mode is not MapperMode.EXPLORE:
                self._exploring_command = None
            elif out.exploration_done:
                self.ack(pending, "done", "exploration done: no reachable frontier left", 1.0)
                self._exploring_command = None
            else:
                self.ack(pending, "in_progress", "exploring")

    def publish_map(self, *, force: bool = False) -> None:
        """Publish the map if it changed (the publisher sends only the changed tiles), with
        the cells of the held map it lacked: known cells are never taken back."""
        self._merge_held()
        if self.publisher is None or not (self._map_dirty or force):
            return
        self._map_dirty = False
        m = self.agent.map
        grid = OccupancyGrid(GridMeta(**m.meta()), m.to_occupancy())
        if force:
            self.publisher.publish(grid)
            self.publisher.flush()
        else:
            self.publisher.publish(grid)
        self.stats.map_publishes += 1

    def on_velocity(self, velocity: o.Velocity) -> None:
        # Teleoperation overrides: a fresh velocity puts an exploring or stopped mapper back
        # under the operator's control (a zero velocity is how consoles stop a robot, so it
        # does not take the robot out of exploration).
        moving = velocity.linear != 0.0 or velocity.angular != 0.0
        if moving and self.agent.mode is not MapperMode.TELEOP:
            self.agent.set_mode(MapperMode.TELEOP)

    def handle_command(self, pending: _Pending) -> None:
        kind = pending.command.kind
        if kind == "explore":
            self.agent.set_mode(MapperMode.EXPLORE)
            self._exploring_command = pending
            self.ack(pending, "accepted", "exploring")
        elif kind == "stop":
            self.agent.set_mode(MapperMode.STOPPED)
            self.ack(pending, "done", "stopped")
        elif kind == "snapshot":
            take_snapshot(self, self.agent.pose, pending.command.poi or "")
            self.ack(pending, "done", "snapshot taken", 1.0)
        elif kind == "goto_poi":
            self.ack(pending, "refused", "the mapper does not navigate to POIs: send the surveyor")
        else:  # initial_pose
            self.ack(
                pending,
                "refused",
                "the mapper knows its start pose: its map defines the global frame",
            )

    def status(self) -> tuple[o.RobotMode, o.Goal | None, float, str]:
        out = self.output
        if out is None:
            return "idle", None, 0.0, "starting"
        if out.mode is MapperMode.EXPLORE:
            mode: o.RobotMode = "idle" if out.exploration_done else "exploring"
        elif out.mode is MapperMode.STOPPED:
            mode = "stopped"
        else:
            mode = "teleop"
        return mode, None, 0.0, out.status


# --------------------------------------------------------------------------------- surveyor
_SURVEYOR_MODES: dict[SurveyorState, o.RobotMode] = {
    SurveyorState.IDLE: "idle",
    SurveyorState.NAVIGATING: "navigating",
    SurveyorState.ARRIVED: "idle",
    SurveyorState.TELEOP: "teleop",
    SurveyorState.STOPPED: "stopped",
    SurveyorState.FAILED: "idle",
}


class SurveyorRunner(RobotRunner):
    """The surveillance robot: localises in the received map, drives to POIs, takes snapshots.

    Until a map holding its initial pose estimate (the world's spawn, or `initial_pose`, or an
    operator's initial_pose command) has arrived, it waits, still, and says so in its status.
    """

    kind = "surveyor"

    def __init__(
        self,
        node: Node,
        world: World,
        *,
        initial_pose: tuple[float, float, float] | None = None,
        **kw: Any,
    ) -> None:
        super().__init__(node, world, **kw)
        self.initial_pose: tuple[float, float, float] = initial_pose or tuple(self.sim.pose)  # type: ignore[assignment]
        self.agent: SurveyorAgent | None = None
        self.output: SurveyorOutput | None = None
        self.subscriber: GridSubscriber | None = None
        self._map_dirty = False
        self._last_map = -math.inf
        self._waiting = "waiting for the map"
        self._snapshot_for: _Pending | None = None
        self._goto: _Pending | None = None
        self._poi_wait: _Pending | None = None

    async def start(self) -> None:
        await super().start()
        if self.subscriber is None:
            self.subscriber = GridSubscriber(self.node)
            self.subscriber.add_listener(self._on_map)
            await self.subscriber.start()
            self._map_dirty = self.subscriber.grid is not None

    async def close(self) -> None:
        if self.subscriber is not None:
            await self.subscriber.close()
            self.subscriber = None
        await super().close()

    def _on_map(self, update: GridUpdate) -> None:
        self._map_dirty = True

    @property
    def pose(self) -> Pose | None:
        return self.agent.pose if self.agent is not None else None

    # -- map -------------------------------------------------------------------------------

    def _apply_map(self, wall: float) -> None:
        sub = self.subscriber
        if not self._map_dirty or sub is None or sub.grid is None:
            return
        if wall - self._last_map < 1.0 / self.config.map_hz:
            return
        self._last_map = wall
        self._map_dirty = False
        grid = sub.grid
        cells = grid.data.copy()
        meta = grid.meta.to_value()
        if self.agent is not None:
            try:
                self.agent.set_map(cells, meta)
            except ValueError as exc:
                log.warning("ignoring a map: %s", exc)
            return
        try:
            self.agent = SurveyorAgent(cells, meta, self.initial_pose, self.agent_rng)
        except ValueError as exc:
            self._waiting = f"waiting for a map around its pose estimate: {exc}"
            return
        log.info("localising in the received map from %s", self.initial_pose)
        if self._goto is not None and self._pending is self._goto:  # a goto that waited
            self.handle_command(self._goto)

    # -- tick ------------------------------------------------------------------------------

    def step(self, wall: float, odom: Pose, scan: Callable[[], Any]) -> None:
        self._apply_map(wall)
        agent = self.agent
        if agent is None:
            self.v = self.w = 0.0
            self._retry_poi(wall)
            return
        self._retry_poi(wall)
        out = agent.tick(self.now, tuple(odom), scan())
        self.output = out
        self.v, self.w = out.v, out.w
        if out.snapshot is not None:
            self._serve_snapshot(out.snapshot)
        goto = self._goto
        if goto is not None and self._pending is goto:
            if "arrived" in out.events or out.state is SurveyorState.ARRIVED:
                self.ack(goto, "done", "arrived", 1.0)
                self._goto = None
            elif out.state is SurveyorState.FAILED:
                self.ack(goto, "failed", out.status)
                self._goto = None
            elif out.state is SurveyorState.STOPPED:
                self._goto = None
            elif out.state in (SurveyorState.NAVIGATING, SurveyorState.TELEOP):
                # A replanned path restarts the agent's progress: the ack's never goes back.
                done = max(goto.acked[2], round(out.progress, 1))
                self.ack(goto, "in_progress", "", done)

    def _serve_snapshot(self, request: SnapshotRequest) -> None:
        shot = take_snapshot(self, request.pose, request.poi or "")
        pending = self._snapshot_for
        if pending is not None and self._pending is pending:
            if shot is None:
                self.ack(pending, "failed", "the snapshot could not be stored")
            else:
                self.ack(pending, "done", f"snapshot {shot}", 1.0)
            self._snapshot_for = None

    # -- commands --------------------------------------------------------------------------

    def handle_command(self, pending: _Pending) -> None:
        command, agent = pending.command, self.agent
        kind = command.kind
        if kind == "initial_pose":
            assert command.x is not None and command.y is not None
            pose = (command.x, command.y, command.heading or 0.0)
            if agent is None:
                self.initial_pose = pose
                self._map_dirty = self.subscriber is not None and self.subscriber.grid is not None
                self._last_map = -math.inf
                self.ack(pending, "accepted", "no map yet: localises there when it arrives")
                return
            result = agent.set_pose_estimate(pose)
            if result.accepted:
                self.initial_pose = pose
                self.ack(pending, "done", "pose estimate set", 1.0)
            else:
                self.ack(pending, "refused", result.reason)
            return
        if kind == "explore":
            self.ack(pending, "refused", "the surveyor does not explore: the mapper does")
            return
        if agent is None:
            if kind == "goto_poi":  # run it when the map comes
                self._goto = pending
                self.ack(pending, "accepted", f"{self._waiting}: will go when localised")
                return
            if kind == "stop":
                self.ack(pending, "done", "stopped (not localised yet)")
                return
            self.ack(pending, "refused", f"not localised yet ({self._waiting})")
            return
        if kind == "stop":
            agent.stop(self.now)
            self._goto = None
            self.ack(pending, "done", "stopped")
        elif kind == "snapshot":
            agent.snapshot(self.now, command.poi)
            self._snapshot_for = pending
            self.ack(pending, "accepted", "taking a snapshot")
        else:  # goto_poi
            self._goto_poi(pending, agent)

    def _goto_poi(self, pending: _Pending, agent: SurveyorAgent) -> None:
        poi_id = pending.command.poi or ""
        try:
            poi = self.wm.poi(poi_id)
        except o.OntologyError as exc:
            self.ack(pending, "refused", f"POI {poi_id!r} is malformed: {exc}")
            return
        if poi is None:  # it may still be on its way (replication does not order keys)
            self._poi_wait = pending
            self.ack(pending, "accepted", f"waiting for POI {poi_id!r} to arrive")
            return
        self._poi_wait = None
        if poi.status == "removed":
            self.ack(pending, "refused", f"POI {poi_id!r} was removed")
            return
        result = agent.goto_poi(self.now, poi.x, poi.y, poi_id)
        if not result.accepted:
            self._goto = None
            self.ack(pending, "refused", f"POI {poi.label or poi_id}: {result.reason}")
            return
        self._goto = pending
        self.ack(pending, "accepted", f"navigating to {poi.label or poi_id}")

    def _retry_poi(self, wall: float) -> None:
        pending = self._poi_wait
        if pending is None or self._pending is not pending:
            self._poi_wait = None
            return
        if self.agent is not None and self.wm.poi(pending.command.poi or "") is not None:
            self._goto_poi(pending, self.agent)
        elif self.now - pending.received > self.config.poi_wait_s:
            self._poi_wait = None
            self._goto = None
            self.ack(pending, "refused", f"unknown POI {pending.command.poi!r}")

    def on_velocity(self, velocity: o.Velocity) -> None:
        if self.agent is not None:
            self.agent.teleop(self.now, velocity.linear, velocity.angular)

    def status(self) -> tuple[o.RobotMode, o.Goal | None, float, str]:
        out = self.output
        if self.agent is None or out is None:
            return "idle", None, 0.0, self._waiting
        goal = None
        if out.goal is not None:
            goal = o.Goal(x=out.goal[0], y=out.goal[1], poi=out.poi or "")
        return _SURVEYOR_MODES[out.state], goal, out.progress, out.status


# -------------------------------------------------------------------------------- snapshots
def take_snapshot(runner: RobotRunner, pose: Pose, poi: str) -> str | None:
    """Render the camera from the simulator (the true pose) and store the snapshot with the
    robot's pose estimate `pose`; returns its id (None if it could not be stored)."""
    try:
        view = runner.sim.snapshot()
        store = SnapshotStore(runner.wm)
        shot = store.store(
            view.image,
            x=float(pose.x),
            y=float(pose.y),
            heading=_wrap(float(pose.theta)),
            poi=poi if poi and len(poi) <= o.ID_MAX else "",
            robot=runner.node.node_id,
        )
    except Exception as exc:  # a snapshot must never stop the robot
        log.warning("snapshot failed: %s", exc)
        return None
    runner.stats.snapshots += 1
    log.info("snapshot %s at (%.2f, %.2f)", shot.snapshot_id, pose.x, pose.y)
    return shot.snapshot_id


def make_runner(kind: str, node: Node, world: World, **kw: Any) -> RobotRunner:
    """A runner of `kind` ("mapper" or "surveyor")."""
    if kind == "mapper":
        return MapperRunner(node, world, **kw)
    if kind == "surveyor":
        return SurveyorRunner(node, world, **kw)
    raise ValueError(f"unknown robot kind {kind!r} (mapper or surveyor)")


__all__ = [
    "ROBOT_COMPONENT",
    "LoopStats",
    "MapperRunner",
    "RobotRunner",
    "RunnerConfig",
    "SurveyorRunner",
    "make_runner",
]
