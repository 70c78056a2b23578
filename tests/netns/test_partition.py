"""A partition and its healing, with three `wmds run` nodes in three network namespaces.

The test builds a private network of its own and removes it afterwards, even on failure:
a "switch" namespace holding a bridge, and three host namespaces, each joined to the bridge
by a veth pair, with addresses in 10.213.X.0/24. Nothing is added to the machine's own
network stack, and every process (nodes and clients) runs inside its namespace: the nodes
bind to their namespace address, use a multicast group 239.255.213.Y with TTL 1, and serve
REST on 127.0.0.1 of their namespace, so the test talks to them with `wmds` client commands
run inside the namespace too.

Scenario: a write replicates to all three; host C is cut off (its link set down); both sides
write, including concurrent writes to the same key; each side sees only its own writes; the
link is healed; all three converge, with both versions of the contested key kept as siblings.

Needs root and `ip netns` (CI runs as root); skipped with the reason otherwise.
"""

from __future__ import annotations

import json
import os
import queue
import random
import secrets
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from tests.helpers import ip, namespaces

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="network namespaces are Linux only"
)

TIMEOUT = 20.0  # s for one command, or for a node to serve
CONVERGE = 30.0  # s for replication and for convergence after healing
TOPIC = "team"
DEV = "eth0"  # the host side of each veth pair, inside its host namespace


@dataclass
class Host:
    ns: str
    addr: str
    url: str = ""
    proc: subprocess.Popen[str] | None = None
    stderr: list[str] = field(default_factory=list)
    readers: list[threading.Thread] = field(default_factory=list)


@dataclass
class Net:
    switch: str
    hosts: dict[str, Host]
    group: str
    port: int
    env: dict[str, str]
    cwd: Path

    # -- links ------------------------------------------------------------------------------

    def cut(self, name: str) -> None:
        ip("-n", self.hosts[name].ns, "link", "set", DEV, "down")

    def heal(self, name: str) -> None:
        ns = self.hosts[name].ns
        ip("-n", ns, "link", "set", DEV, "up")
        # Setting the link down removed its routes: the connected one comes back with the
        # link, the multicast one is the test's own.
        ip("-n", ns, "route", "replace", "224.0.0.0/4", "dev", DEV)

    # -- processes --------------------------------------------------------------------------

    def start(self, name: str) -> Host:
        host = self.hosts[name]
        proc = subprocess.Popen(
            [
                *("ip", "netns", "exec", host.ns, sys.executable, "-m", "wmds", "run"),
                *("--name", name, "--data", str(self.cwd / name), "--insecure"),
                *("--iface", host.addr, "--group", self.group, "--port", str(self.port)),
                *("--rest", "127.0.0.1:0"),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=self.env,
            cwd=self.cwd,
        )
        host.proc = proc
        lines: queue.Queue[str | None] = queue.Queue()

        def read_out() -> None:
            assert proc.stdout is not None
            for line in proc.stdout:
                lines.put(line)
            lines.put(None)

        def read_err() -> None:
            assert proc.stderr is not None
            for line in proc.stderr:
                host.stderr.append(line)

        host.readers = [
            threading.Thread(target=read_out, daemon=True),
            threading.Thread(target=read_err, daemon=True),
        ]
        for reader in host.readers:
            reader.start()
        deadline = time.monotonic() + TIMEOUT
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = lines.get(timeout=left)
            except queue.Empty:
                break
            if line is None:
                break
            if line.startswith("REST "):
                host.url = line.split()[1]
                return host
        raise AssertionError(f"node {name} did not serve; stderr:\n{''.join(host.stderr)}")

    def stop_all(self) -> None:
        for host in self.hosts.values():
            if host.proc is not None and host.proc.poll() is None:
                host.proc.send_signal(signal.SIGTERM)
        for host in self.hosts.values():
            if host.proc is None:
                continue
            try:
                host.proc.wait(timeout=TIMEOUT)
            except subprocess.TimeoutExpired:
                host.proc.kill()
                host.proc.wait()
            for reader in host.readers:
                reader.join(timeout=TIMEOUT)

    def wmds(self, name: str, *args: str) -> subprocess.CompletedProcess[str]:
        """A `wmds` client command run inside host `name`'s namespace, against its node (found
        by its data directory: its URL and REST token)."""
        host = self.hosts[name]
        command, *rest = args
        return subprocess.run(
            [
                *("ip", "netns", "exec", host.ns, sys.executable, "-m", "wmds", command),
                *("--node", str(self.cwd / name), *rest),
            ],
            capture_output=True,
            text=True,
            env=self.env,
            cwd=self.cwd,
            timeout=TIMEOUT,
        )

    def put(self, name: str, key: str, value: dict[str, Any]) -> str:
        done = self.wmds(name, "put", "--json", TOPIC, key, json.dumps(value))
        assert done.returncode == 0, done.stderr
        return str(json.loads(done.stdout)["dot"])

    def get(self, name: str, key: str) -> dict[str, Any] | None:
        """The whole item (value, dot, siblings), or None when the node holds none."""
        got = self.wmds(name, "get", "--json", TOPIC, key)
        if got.returncode == 1 and "not held" in got.stderr:
            return None
        assert got.returncode == 0, got.stderr
        item: dict[str, Any] = json.loads(got.stdout)
        return item


@pytest.fixture
def net(tmp_path: Path) -> Iterator[Net]:
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root (CI runs as root)")
    if shutil.which("ip") is None:
        pytest.skip("`ip` (iproute2) is not installed")
    suffix = secrets.token_hex(2)
    subnet = f"10.213.{random.randrange(256)}"
    switch = f"wmdsns-sw-{suffix}"
    hosts = {
        name: Host(ns=f"wmdsns-{name}-{suffix}", addr=f"{subnet}.{number}")
        for number, name in enumerate(("a", "b", "c"), start=1)
    }
    env = dict(os.environ)
    env["WMDS_CONFIG_DIR"] = str(tmp_path / "config")
    env.pop("WMDS_NODE", None)
    env.pop("WMDS_TEAM_KEY_FILE", None)
    env["PYTHONUNBUFFERED"] = "1"
    made = Net(
        switch=switch,
        hosts=hosts,
        group=f"239.255.213.{random.randrange(1, 255)}",
        port=40000 + random.randrange(20000),
        env=env,
        cwd=tmp_path,
    )
    created: list[str] = []
    try:
        probe = ip("netns", "add", switch, check=False)
        if probe.returncode != 0:
            pytest.skip(f"`ip netns add` does not work here: {probe.stderr.strip()}")
        created.append(switch)
        ip("-n", switch, "link", "set", "lo", "up")
        # No IGMP snooping: no querier runs here, and the bridge should simply flood.
        ip("-n", switch, "link", "add", "br0", "type", "bridge", "mcast_snooping", "0")
        ip("-n", switch, "link", "set", "br0", "up")
        for name, host in hosts.items():
            ip("netns", "add", host.ns)
            created.append(host.ns)
            port = f"port-{name}"
            # Both ends are made in namespaces: the pair never exists in the host's stack.
            pair = ["type", "veth", "peer", "name", DEV, "netns", host.ns]
            ip("-n", switch, "link", "add", port, *pair)
            ip("-n", switch, "link", "set", port, "master", "br0")
            ip("-n", switch, "link", "set", port, "up")
            ip("-n", host.ns, "link", "set", "lo", "up")
            ip("-n", host.ns, "addr", "add", f"{host.addr}/24", "dev", DEV)
            ip("-n", host.ns, "link", "set", DEV, "up")
            ip("-n", host.ns, "route", "add", "224.0.0.0/4", "dev", DEV)
        yield made
    finally:
        made.stop_all()
        for ns in reversed(created):
            ip("netns", "delete", ns, check=False)
        left = namespaces() & set(created)
        assert not left, f"namespaces left behind: {left}"
        for host in hosts.values():
            assert "Traceback" not in "".join(host.stderr), "".join(host.stderr)


def until(check: Callable[[], bool], what: str, timeout: float = CONVERGE) -> None:
    deadline = time.monotonic() + timeout
    while not check():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {timeout} s")
        time.sleep(0.2)


def values(item: dict[str, Any] | None) -> list[Any]:
    """The values of all siblings of an item, sorted by their JSON text."""
    if item is None:
        return []
    return sorted((sibling["value"] for sibling in item["siblings"]), key=json.dumps)


def test_a_partition_heals_and_keeps_concurrent_writes_as_siblings(net: Net) -> None:
    names = list(net.hosts)
    for name in names:
        net.start(name)

    # Connected: a write on A reaches B and C.
    net.put("a", "/start", {"v": 0})
    for name in ("b", "c"):
        until(lambda name=name: net.get(name, "/start") is not None, f"{name} has A's write")

    # C is cut off; both sides write, and both write the same key.
    net.cut("c")
    net.put("a", "/side/ab", {"by": "a"})
    net.put("c", "/side/c", {"by": "c"})
    dots: dict[str, str] = {}
    writers = [
        threading.Thread(
            target=lambda name=name: dots.update({name: net.put(name, "/shared", {"by": name})})
        )
        for name in ("a", "c")
    ]
    for writer in writers:
        writer.start()
    for writer in writers:
        writer.join()
    assert set(dots) == {"a", "c"} and dots["a"] != dots["c"]

    # Each side sees only its own writes.
    until(lambda: values(net.get("b", "/shared")) == [{"by": "a"}], "B has A's /shared")
    until(lambda: net.get("b", "/side/ab") is not None, "B has A's /side/ab")
    time.sleep(2.0)  # several beacon intervals: nothing crosses the cut
    for name in ("a", "b"):
        assert net.get(name, "/side/c") is None, f"{name} got C's write across the cut"
        assert values(net.get(name, "/shared")) == [{"by": "a"}]
    assert net.get("c", "/side/ab") is None, "C got A's write across the cut"
    assert values(net.get("c", "/shared")) == [{"by": "c"}]
    assert net.get("c", "/start") is not None

    # Healed: all three converge, with both versions of /shared kept.
    net.heal("c")
    both = [{"by": "a"}, {"by": "c"}]

    def converged() -> bool:
        for name in names:
            if net.get(name, "/side/ab") is None or net.get(name, "/side/c") is None:
                return False
            if values(net.get(name, "/shared")) != both:
                return False
        return True

    until(converged, "all three converge after healing")
    items = {name: net.get(name, "/shared") for name in names}
    for name, item in items.items():
        assert item is not None
        assert sorted(s["dot"] for s in item["siblings"]) == sorted(dots.values()), name
        assert not any(s["tombstone"] for s in item["siblings"]), name
    winners = {item["dot"] for item in items.values() if item is not None}
    assert len(winners) == 1, f"the nodes disagree on the winner: {winners}"
    for name in names:
        keys = net.wmds(name, "keys", "--json", TOPIC)
        assert keys.returncode == 0, keys.stderr
        assert json.loads(keys.stdout) == ["/shared", "/side/ab", "/side/c", "/start"]
