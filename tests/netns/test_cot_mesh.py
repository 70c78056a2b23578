"""The gateway on TAK's SA multicast (239.2.3.1:6969), only inside namespaces the test made.

Two namespaces joined by a veth pair (both ends made inside them, addresses 10.214.X.1 and .2;
nothing is added to the machine's own network stack): in the first, a team member (`wmds
run`) and the gateway (`wm-cot --mesh udp://239.2.3.1:6969 --iface 10.214.X.1`); in the
second, a TAK client on the SA multicast (tests/netns/tak_mesh_client.py, its PLI built with
pytak). The member designates a POI before the TAK client joins: the gateway, hearing a client
new on the mesh, sends the picture again, so the client receives the POI as a CoT event from
the multicast; the TAK client's PLI makes a TAK user at the member's node. The namespaces are
removed afterwards, even on failure.

Needs root and `ip netns` (CI runs as root); skipped with the reason otherwise.
"""

from __future__ import annotations

import json
import os
import random
import secrets
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.helpers import ip, namespaces
from wm_cot.geo import MapOrigin, to_geo
from wm_cot.intake import tak_id

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="network namespaces are Linux only"
)

TIMEOUT = 20.0
DEV = "eth0"
ORIGIN = "52.0907,5.1214,0"
SA = ("239.2.3.1", 6969)
CLIENT = Path(__file__).with_name("tak_mesh_client.py")


@dataclass
class Pair:
    gw: str
    tak: str
    gw_addr: str
    tak_addr: str
    env: dict[str, str]
    cwd: Path

    def run(self, ns: str, *args: str, **kw: object) -> subprocess.Popen[str]:
        return subprocess.Popen(
            ["ip", "netns", "exec", ns, sys.executable, *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=self.env,
            cwd=self.cwd, **kw,  # type: ignore[call-overload]
        )  # fmt: skip

    def wmds(self, *args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            ["ip", "netns", "exec", self.gw, sys.executable, "-m", "wmds", *args],
            capture_output=True, text=True, env=self.env, cwd=self.cwd, timeout=TIMEOUT,
        )  # fmt: skip


@pytest.fixture
def pair(tmp_path: Path) -> Iterator[Pair]:
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root (CI runs as root)")
    if shutil.which("ip") is None:
        pytest.skip("`ip` (iproute2) is not installed")
    suffix = secrets.token_hex(2)
    subnet = f"10.214.{random.randrange(256)}"
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "WMDS_CONFIG_DIR": str(tmp_path / "config")}
    env.pop("WMDS_NODE", None)
    env.pop("WMDS_TEAM_KEY_FILE", None)
    made = Pair(f"wmdsns-gw-{suffix}", f"wmdsns-tak-{suffix}", f"{subnet}.1", f"{subnet}.2",
                env, tmp_path)  # fmt: skip
    created: list[str] = []
    try:
        probe = ip("netns", "add", made.gw, check=False)
        if probe.returncode != 0:
            pytest.skip(f"`ip netns add` does not work here: {probe.stderr.strip()}")
        created.append(made.gw)
        ip("netns", "add", made.tak)
        created.append(made.tak)
        # Both ends are made in namespaces: the pair never exists in the host's stack.
        ip("-n", made.gw, "link", "add", DEV, "type", "veth", "peer", "name", DEV, "netns",
           made.tak)  # fmt: skip
        for ns, addr in ((made.gw, made.gw_addr), (made.tak, made.tak_addr)):
            ip("-n", ns, "link", "set", "lo", "up")
            ip("-n", ns, "addr", "add", f"{addr}/24", "dev", DEV)
            ip("-n", ns, "link", "set", DEV, "up")
            ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", DEV)
        yield made
    finally:
        for ns in reversed(created):
            ip("netns", "delete", ns, check=False)
        left = namespaces() & set(created)
        assert not left, f"namespaces left behind: {left}"


def stop(proc: subprocess.Popen[str]) -> str:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return err


def test_the_sa_multicast_carries_the_team_to_tak_and_tak_users_in(pair: Pair) -> None:
    group, port = f"239.255.214.{random.randrange(1, 255)}", 40000 + random.randrange(20000)
    net = ["--iface", pair.gw_addr, "--group", group, "--port", str(port), "--insecure"]
    member = pair.run(
        pair.gw, "-m", "wmds", "run", "--name", "member", "--role", "commander",
        "--data", str(pair.cwd / "member"), "--rest", "127.0.0.1:0", *net,
    )  # fmt: skip
    gateway = pair.run(pair.gw, "-m", "wm_cot", "--name", "cot", "--data",
                       str(pair.cwd / "cot"), "--origin", ORIGIN,
                       "--mesh", f"udp://{SA[0]}:{SA[1]}", *net)  # fmt: skip
    client: subprocess.Popen[str] | None = None
    try:
        assert gateway.stdout is not None
        up = gateway.stdout.readline()
        assert f"mesh udp://{SA[0]}:{SA[1]} via {pair.gw_addr}" in up, stop(gateway)
        deadline = time.monotonic() + TIMEOUT
        while not (pair.cwd / "member" / "node.json").exists():
            assert time.monotonic() < deadline and member.poll() is None, stop(member)
            time.sleep(0.1)
        node = ["--node", str(pair.cwd / "member")]
        poi = '{"x": 10.0, "y": 20.0, "label": "gate"}'
        put = pair.wmds("put", *node, "pois", "/pois/p1", poi)
        assert put.returncode == 0, put.stderr

        lat, lon = to_geo(MapOrigin.parse(ORIGIN), -15.0, 25.0)
        team = f"{group.replace('.', '-')}-{port}"
        client = pair.run(pair.tak, str(CLIENT), pair.tak_addr, *SA[:1], str(SA[1]),
                          "ANDROID-mesh-1", "MESH", f"{lat:.7f}", f"{lon:.7f}",
                          f"wm.{team}.poi.p1", str(TIMEOUT))  # fmt: skip
        out, err = client.communicate(timeout=TIMEOUT + 10)
        seen = [json.loads(line) for line in out.splitlines() if line.strip()]
        assert client.returncode == 0, (seen[-3:], err, stop(gateway)[-2000:])
        assert {"uid": f"wm.{team}.poi.p1", "type": "b-m-p-s-m"} in seen

        key = f"/nodes/{tak_id('ANDROID-mesh-1')}/info"
        deadline = time.monotonic() + TIMEOUT
        while True:
            got = pair.wmds("get", *node, "--json", "team", key)
            if got.returncode == 0:
                break
            assert time.monotonic() < deadline, got.stderr
            time.sleep(0.2)
        value = json.loads(got.stdout)["value"]
        assert value["name"] == "MESH" and value["role"] == "tak"
    finally:
        if client is not None and client.poll() is None:
            client.kill()
            client.communicate()
        errors = stop(gateway) + stop(member)
        assert "Traceback" not in errors, errors
