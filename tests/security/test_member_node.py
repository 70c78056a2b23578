"""Live nodes of a team with an authority (issue 13): real nodes on a private multicast group
of 127.0.0.1, real SQLite files, the REST app over them.

A member's node runs as its credential's member, publishes its certificate, signs its
writes and checks everyone's; a write its member may not make is a 403 naming the rule; a
rogue member whose node skips its own check is dropped and counted by the others; a node
without a credential hears the team but none of its writes is taken.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.api.conftest import AUTH, TOKEN, Net, node_config, random_net
from wmds.aio import Node
from wmds.aio.errors import NodeError
from wmds.api import create_app
from wmds.core.errors import UnauthorizedError
from wmds.security.authority import Credential
from wmds.security.team_dir import add_member, init_team
from wmds.services import ontology as o
from wmds.services.rules import team_rules

API = "/api/v1"


@pytest.fixture(scope="module")
def team(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Credential]:
    """A team directory with a commander, a robot and its operator, and a second operator."""
    directory = tmp_path_factory.mktemp("team")
    init_team(directory)
    made = {}
    for name, role, member, robot in (
        ("commander", "commander", "commander-aa0001", ""),
        ("mapper", "robot", "mapper-aa0002", ""),
        ("operator-1", "operator", "operator-1-aa0003", "mapper-aa0002"),
        ("operator-2", "operator", "operator-2-aa0004", ""),
    ):
        made[name] = add_member(directory, name, role, member, robot=robot, issued_ms=1)
    return made


Make = Callable[..., Any]


@pytest.fixture
async def make(tmp_path: Path) -> AsyncIterator[Make]:
    net = random_net()
    nodes: list[Node] = []

    async def start(name: str, credential: Credential | None, *, rules: Any = team_rules) -> Node:
        role = credential.role if credential is not None else "operator"
        config = node_config(
            net,
            tmp_path / name,
            name,
            role=role,
            credential=credential,
            rules=rules if credential is not None else None,
        )
        node = Node(config)
        await node.start()
        nodes.append(node)
        return node

    yield start
    for node in nodes:
        await node.stop()


async def eventually(check: Callable[[], Any], what: str, timeout: float = 5.0) -> Any:
    deadline = asyncio.get_running_loop().time() + timeout
    while True:
        got = check()
        if got:
            return got
        if asyncio.get_running_loop().time() > deadline:
            raise AssertionError(f"timed out waiting until {what}")
        await asyncio.sleep(0.02)


def client(node: Node) -> httpx.AsyncClient:
    transport = httpx.ASGITransport(app=create_app(node, token=TOKEN))
    return httpx.AsyncClient(transport=transport, base_url="http://wmds.test", headers=AUTH)


async def test_a_member_node_runs_as_its_member_and_knows_the_others(
    make: Make, team: dict[str, Credential]
) -> None:
    commander = await make("commander", team["commander"])
    operator = await make("operator-1", team["operator-1"])
    assert commander.node_id == team["commander"].member
    assert operator.member is not None and operator.member.robot == "mapper-aa0002"
    # each origin is the member id in a random epoch: a new data directory of the same
    # member can never write dots it wrote from another
    assert commander.replica.origin.startswith(commander.node_id + ".")
    await eventually(lambda: operator.writer(commander.replica.origin), "certificates crossed")
    assert commander.writer(operator.replica.origin) == operator.member
    assert "member commander (commander)" in commander.trust


async def test_a_write_the_member_may_not_make_is_a_403_naming_the_rule(
    make: Make, team: dict[str, Credential]
) -> None:
    operator = await make("operator-1", team["operator-1"])
    async with client(operator) as http:
        state = {"running": True, "changed_by": "commander-aa0001"}
        refused = await http.put(f"{API}/topics/operation/items/state", json=state)
        assert refused.status_code == 403
        assert "only the commander writes the operation state" in refused.json()["error"]
        assert operator.topic(o.OPERATION).get("/state") is None  # nothing was written
        allowed = await http.put(
            f"{API}/topics/positions/items/nodes/{operator.node_id}/location",
            json={"x": 1.0, "y": 2.0},
        )
        assert allowed.status_code == 200, allowed.text
        writer = allowed.json()["writer"]
        assert writer == {
            "id": operator.node_id,
            "name": "operator-1",
            "role": "operator",
            "verified": True,
        }
        info = (await http.get(f"{API}/node")).json()
        assert info["member"]["id"] == operator.node_id and info["member"]["role"] == "operator"
        assert info["member"]["robot"] == "mapper-aa0002" and info["member"]["team"]
        assert info["counters"]["rejected"]["unauthorized"] == 0
    with pytest.raises(UnauthorizedError, match="only the commander"):
        operator.topic(o.OPERATION).put("/state", {"running": True})


async def test_the_commander_s_write_shows_its_verified_writer_everywhere(
    make: Make, team: dict[str, Credential]
) -> None:
    commander = await make("commander", team["commander"])
    operator = await make("operator-1", team["operator-1"])
    commander.topic(o.OPERATION).put("/state", {"running": True, "changed_by": "anyone"})
    entry = await eventually(lambda: operator.topic(o.OPERATION).get("/state"), "state arrived")
    async with client(operator) as http:
        item = (await http.get(f"{API}/topics/operation/items/state")).json()
    assert item["writer"] == {
        "id": commander.node_id,
        "name": "commander",
        "role": "commander",
        "verified": True,
    }
    assert operator.writer(entry.versions[0].dot.node) == commander.member


async def test_a_rogue_member_is_dropped_and_counted_by_the_others(
    make: Make, team: dict[str, Credential]
) -> None:
    commander = await make("commander", team["commander"])
    # operator-2 with a node that skips its own check (no rules): its write goes out
    rogue = await make("operator-2", team["operator-2"], rules=None)
    await eventually(lambda: commander.writer(rogue.replica.origin), "the rogue's certificate")
    rogue.topic(o.OPERATION).put("/state", {"running": True, "changed_by": commander.node_id})
    rogue.topic(o.POSITIONS).put(f"/nodes/{rogue.node_id}/location", {"x": 0.0, "y": 0.0})
    key = f"/nodes/{rogue.node_id}/location"
    await eventually(lambda: commander.topic(o.POSITIONS).get(key), "the allowed write arrived")

    def counted() -> bool:
        counters = commander.counters()
        return counters["rejected"]["unauthorized"] >= 1 and bool(counters["rejected_from"])

    await eventually(counted, "the forged state was refused")
    assert commander.topic(o.OPERATION).get("/state") is None
    assert commander.counters()["rejected_from"][rogue.node_id]["unauthorized"] >= 1
    await asyncio.sleep(0.5)  # catch-up rounds: never taken, never relayed
    assert commander.topic(o.OPERATION).get("/state") is None


async def test_a_node_without_credential_hears_the_team_but_is_not_heard(
    make: Make, team: dict[str, Credential]
) -> None:
    commander = await make("commander", team["commander"])
    stranger = await make("stranger", None)
    assert stranger.member is None and "development mode" in stranger.trust
    commander.topic(o.POIS).put("/pois/p1", {"label": "door"})
    await eventually(lambda: stranger.topic(o.POIS).get("/pois/p1"), "the team's POI arrived")
    stranger.topic(o.POIS).put("/pois/p2", {"label": "forged"})
    await eventually(
        lambda: commander.counters()["rejected"]["unsigned"] >= 1, "the unsigned POI refused"
    )
    assert commander.topic(o.POIS).get("/pois/p2") is None


async def test_a_data_directory_belongs_to_one_member(
    tmp_path: Path, team: dict[str, Credential]
) -> None:
    net: Net = random_net()
    config = node_config(net, tmp_path / "d", "commander", role="commander")
    async with Node(config):
        pass
    other = node_config(
        net,
        tmp_path / "d",
        "commander",
        role="commander",
        credential=team["commander"],
        rules=team_rules,
    )
    with pytest.raises(NodeError, match="holds node"):
        await Node(other).start()


def test_a_name_or_role_other_than_the_credential_s_is_refused(
    tmp_path: Path, team: dict[str, Credential]
) -> None:
    net = random_net()
    with pytest.raises(NodeError, match="not its credential's"):
        node_config(net, tmp_path, "boss", role="commander", credential=team["commander"])
    with pytest.raises(NodeError, match="not its credential's"):
        node_config(net, tmp_path, "commander", role="analyst", credential=team["commander"])


async def test_wmds_team_publish_sends_a_revocation_through_a_member_s_node(
    make: Make, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from wmds.api import RestServer
    from wmds.cli import main
    from wmds.security.authority import revocation_key
    from wmds.security.team_dir import revoke_member

    directory = tmp_path / "team"
    init_team(directory)
    commander_credential = add_member(
        directory, "commander", "commander", "cmd-ab0001", issued_ms=1
    )
    analyst = add_member(directory, "analyst", "analyst", "analyst-ab0002", issued_ms=1)
    stranger = await make("stranger", None)
    commander = await make("commander", commander_credential)
    monkeypatch.setenv("WMDS_TOKEN", TOKEN)
    assert await asyncio.to_thread(main, ["team", "publish", str(directory), "--node", "x"]) == 1
    revoke_member(directory, "analyst", issued_ms=2)
    async with RestServer(create_app(stranger, token=TOKEN), "127.0.0.1", 0) as server:
        refused = ["team", "publish", str(directory), "--node", server.url]
        assert await asyncio.to_thread(main, refused) == 1  # no member: nothing published
    assert stranger.topic("team").get(revocation_key(analyst.member)) is None
    async with RestServer(create_app(commander, token=TOKEN), "127.0.0.1", 0) as server:
        published = ["team", "publish", str(directory), "analyst", "--node", server.url]
        assert await asyncio.to_thread(main, published) == 0
        assert await asyncio.to_thread(main, published) == 0  # again: nothing new written
    entry = commander.topic("team").get(revocation_key(analyst.member))
    assert entry is not None and len(entry.versions) == 1
    policy = commander.policy
    assert policy is not None and policy.revoked(analyst.member)
