"""`NodeConfig`: what a live node is (name, role, data, topics) and where it talks (sockets).

It also owns the two translations the node makes at start: a new node id from the name
(`new_node_id`), and the core's `ReplicaConfig` for the node (`replica_config`).

A node of a team that has an authority runs with its member's `credential`
(`wmds.security.authority.Credential`): its id is the member id, its name and role are the
certificate's, it holds the ``team`` topic (where certificates travel) whatever `topics`
says, and it signs its writes and checks everyone's with a `TeamPolicy` under `rules` (the
team's: `wmds.services.rules.team_rules`; None checks signatures and certificates only).
"""

from __future__ import annotations

import re
import secrets
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Literal

from wmds.aio.errors import NodeError
from wmds.aio.sealing import DatagramSealer, SealerFactory
from wmds.aio.sockets import (
    DEFAULT_GROUP,
    DEFAULT_IFACE,
    DEFAULT_PORT,
    DEFAULT_TTL,
    RCVBUF,
    SocketOptions,
)
from wmds.core.config import TEAM_WINNER_ONLY, ReplicaConfig
from wmds.core.ids import check_node_id
from wmds.core.messages import Address
from wmds.core.policy import RecordPolicy
from wmds.security.authority import Credential
from wmds.security.team_policy import TEAM_TOPIC, Rules

MAX_DATAGRAM = 1200  # bytes on the wire, sealed: fits any link MTU without IP fragmentation
DB_NAME = "node.db"
SLUG_MAX = 24

_NOT_SLUG = re.compile(r"[^a-z0-9]+")


@dataclass(frozen=True, kw_only=True)
class NodeConfig:
    """Configuration of one `Node`; every field but `name` and `data_dir` has a default.

    `topics` None subscribes to every topic seen; `budget` is the send budget in bytes/s for
    catch-up answers and fragments; `sealer` is a sealer or a factory of one (see
    `wmds.aio.sealing`), None sending datagrams in the clear (insecure). `loopback` False
    keeps this node's multicasts from every socket of this machine, other nodes' too: only
    for a team of one node per host. `replica_options` passes further `ReplicaConfig` fields
    (tuning; e.g. ``batch_delay``).
    """

    name: str
    role: str = ""
    data_dir: Path
    topics: frozenset[str] | None = None
    winner_only: frozenset[str] = TEAM_WINNER_ONLY  # the same on every node of a team
    iface: str = DEFAULT_IFACE
    group: str = DEFAULT_GROUP
    port: int = DEFAULT_PORT
    unicast_port: int = 0
    ttl: int = DEFAULT_TTL
    loopback: bool = True
    budget: int = 250_000
    jaus_id: str = ""
    sealer: DatagramSealer | SealerFactory | None = None
    beacon_interval: float = 1.0
    synchronous: Literal["FULL", "NORMAL"] = "FULL"
    rcvbuf: int = RCVBUF
    replica_options: Mapping[str, Any] = field(default_factory=dict)
    credential: Credential | None = field(default=None, repr=False)
    rules: Rules | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise NodeError("a node needs a name (e.g. 'operator-1' or 'mapper')")
        credential = self.credential
        if credential is not None:
            if not isinstance(credential, Credential):
                raise NodeError("credential must be a wmds.security.authority.Credential")
            for what, given, certified in (
                ("name", self.name, credential.name),
                ("role", self.role, credential.role),
            ):
                if given != certified:
                    raise NodeError(
                        f"the node's {what} {given!r} is not its credential's ({certified!r},"
                        f" member {credential.member})"
                    )
            if self.topics is not None:  # certificates travel in `team`: the policy needs it
                object.__setattr__(self, "topics", frozenset(self.topics) | {TEAM_TOPIC})
        elif self.rules is not None:
            raise NodeError("rules apply to a node with a credential only")
        object.__setattr__(self, "data_dir", Path(self.data_dir))
        if self.topics is not None:
            object.__setattr__(self, "topics", frozenset(self.topics))
        object.__setattr__(self, "winner_only", frozenset(self.winner_only))
        if self.budget <= 0:
            raise NodeError(f"send budget must be a positive number of bytes/s, got {self.budget}")
        if self.synchronous not in ("FULL", "NORMAL"):
            raise NodeError(f"synchronous must be 'FULL' or 'NORMAL', not {self.synchronous!r}")
        known = {f.name for f in fields(ReplicaConfig)}
        fixed = {
            "node_id",
            "address",
            "name",
            "role",
            "jaus_id",
            "topics",
            "subscribe_all",
            "winner_only",
            "max_datagram",
            "send_budget",
            "beacon_interval",
            "incarnation",
            "policy",
            "signer",
        }
        for option in self.replica_options:
            if option not in known:
                raise NodeError(f"replica option {option!r} is not a ReplicaConfig field")
            if option in fixed:
                raise NodeError(f"replica option {option!r} is set through NodeConfig itself")
        self.socket_options().check()
        overhead = self.sealer.overhead if isinstance(self.sealer, DatagramSealer) else 0
        self.replica_config("check", (self.iface, 0), overhead)  # ValidationError if bad

    @property
    def db_path(self) -> Path:
        return self.data_dir / DB_NAME

    def socket_options(self) -> SocketOptions:
        return SocketOptions(
            iface=self.iface,
            group=self.group,
            port=self.port,
            unicast_port=self.unicast_port,
            ttl=self.ttl,
            loopback=self.loopback,
            rcvbuf=self.rcvbuf,
        )

    def replica_config(
        self,
        node_id: str,
        address: Address,
        overhead: int = 0,
        policy: RecordPolicy | None = None,
    ) -> ReplicaConfig:
        """The core's configuration; its datagrams leave `overhead` bytes for the sealer.
        With a credential, local writes are signed with it and `policy` judges records."""
        max_datagram = MAX_DATAGRAM - overhead
        options: dict[str, Any] = dict(self.replica_options)
        options.setdefault("send_burst", max(24_000, max_datagram))
        if self.credential is not None:
            options["policy"] = policy
            options["signer"] = self.credential.sign
        return ReplicaConfig(
            node_id=node_id,
            address=address,
            name=self.name,
            role=self.role,
            jaus_id=self.jaus_id,
            topics=self.topics or frozenset(),
            subscribe_all=self.topics is None,
            winner_only=self.winner_only,
            max_datagram=max_datagram,
            send_budget=self.budget,
            beacon_interval=self.beacon_interval,
            **options,
        )


def slug(name: str) -> str:
    """'Operator 1 (East)' -> 'operator-1-east', at most `SLUG_MAX` characters."""
    text = _NOT_SLUG.sub("-", name.lower()).strip("-")
    return text[:SLUG_MAX].rstrip("-") or "node"


def new_node_id(name: str) -> str:
    """A fresh node id for a node called `name`: its slug, '-', and 6 random hex digits."""
    return check_node_id(f"{slug(name)}-{secrets.token_hex(3)}")
