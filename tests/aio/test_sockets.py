"""Tests of `wmds.aio.sockets`: options read back with getsockopt, and setup errors."""

from __future__ import annotations

import socket

import pytest

from tests.aio.conftest import Net, random_port
from wmds.aio import SocketOptions, SocketSetupError, open_sockets
from wmds.aio.sockets import multicast_options


def options(net: Net, **kw: object) -> SocketOptions:
    settings: dict[str, object] = {"group": net.group, "port": net.port, **kw}
    return SocketOptions(**settings)  # type: ignore[arg-type]


def test_defaults_keep_datagrams_on_this_machine() -> None:
    default = SocketOptions()
    assert (default.iface, default.group, default.port) == ("127.0.0.1", "239.255.70.70", 47070)
    assert default.ttl == 1 and default.loopback


@pytest.mark.parametrize(("ttl", "loopback"), [(1, True), (0, False), (3, True)])
def test_options_are_set_as_configured(net: Net, ttl: int, loopback: bool) -> None:
    sockets = open_sockets(options(net, ttl=ttl, loopback=loopback))
    try:
        sender = sockets.unicast
        assert multicast_options(sender) == {"iface": "127.0.0.1", "ttl": ttl, "loopback": loopback}
        if ttl:
            assert sender.getsockopt(socket.IPPROTO_IP, socket.IP_TTL) == ttl
        assert sockets.unicast_address[0] == "127.0.0.1" and sockets.unicast_address[1] > 0
        receiver = sockets.multicast
        assert receiver.getsockname() == (net.group, net.port)
        assert receiver.getsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR)
        if hasattr(socket, "SO_REUSEPORT"):
            assert receiver.getsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT)
        for sock in (sender, receiver):
            assert not sock.getblocking()
            assert sock.type == socket.SOCK_DGRAM and sock.family == socket.AF_INET
            # Asked for 4 MiB; Linux reports double what it grants, capped by rmem_max.
            assert sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) >= 200_000
    finally:
        sockets.close()


def test_group_traffic_reaches_every_socket_on_the_port(net: Net) -> None:
    """Two nodes share the group port; a multicast from one unicast socket reaches both."""
    first = open_sockets(options(net))
    second = open_sockets(options(net))
    try:
        first.unicast.sendto(b"hello", (net.group, net.port))
        for receiver in (first.multicast, second.multicast):
            receiver.settimeout(2.0)
            data, source = receiver.recvfrom(100)
            assert data == b"hello"
            assert source == first.unicast_address  # the source is the unicast address
    finally:
        first.close()
        second.close()


def test_other_groups_on_the_port_are_not_received(net: Net) -> None:
    other = Net(net.group.rsplit(".", 1)[0] + ".255", net.port)
    mine, theirs = open_sockets(options(net)), open_sockets(options(other))
    try:
        theirs.unicast.sendto(b"not for you", (other.group, other.port))
        theirs.multicast.settimeout(2.0)
        assert theirs.multicast.recvfrom(100)[0] == b"not for you"
        with pytest.raises(BlockingIOError):
            mine.multicast.recvfrom(100)
    finally:
        mine.close()
        theirs.close()


def test_unicast_port_can_be_given(net: Net) -> None:
    port = random_port()
    try:
        sockets = open_sockets(options(net, unicast_port=port))
    except SocketSetupError:
        pytest.skip(f"port {port} is in use")
    try:
        assert sockets.unicast_address == ("127.0.0.1", port)
        with pytest.raises(SocketSetupError, match=r"unicast port 127\.0\.0\.1:\d+: .*in use"):
            open_sockets(options(net, unicast_port=port))
    finally:
        sockets.close()


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"iface": "192.0.2.77"}, r"interface address 192\.0\.2\.77 is not an address of this"),
        ({"iface": "0.0.0.0"}, r"unicast address of one interface"),
        ({"iface": "localhost"}, r"not an IPv4 address"),
        ({"group": "10.1.2.3"}, r"10\.1\.2\.3 is not a multicast address"),
        ({"group": "239.300.1.1"}, r"not an IPv4 address"),
        ({"port": 0}, r"port must be in 1\.\.65535"),
        ({"unicast_port": 70000}, r"unicast port must be in"),
        ({"ttl": 256}, r"TTL must be in 0\.\.255"),
    ],
)
def test_setup_errors_say_what_is_wrong(net: Net, kw: dict[str, object], message: str) -> None:
    with pytest.raises(SocketSetupError, match=message):
        open_sockets(options(net, **kw))


def test_a_group_port_held_without_reuse_is_reported(net: Net) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as squatter:
        squatter.bind((net.group, net.port))  # no SO_REUSEADDR: nobody can share the port
        with pytest.raises(SocketSetupError, match=r"multicast port .*in use by another program"):
            open_sockets(options(net))
