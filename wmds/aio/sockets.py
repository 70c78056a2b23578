"""Socket setup for a live node: the multicast receive socket and the unicast socket.

This module owns only the creation and options of sockets (in the style of python-zeroconf's
``new_socket``): it never reads, writes or interprets a datagram. Every option has a default
that keeps each datagram on this machine (interface 127.0.0.1, group 239.255.70.70, port
47070, TTL 1, multicast loopback on).

- The **multicast socket** is bound to ``(group, port)`` with ``SO_REUSEADDR`` (and
  ``SO_REUSEPORT`` where the system has it), so many nodes on one machine share the port, and
  joins the group on the configured interface only. It only receives.
- The **unicast socket** is bound to ``(iface, unicast_port)`` (0: any free port). It sends
  everything, multicast too (``IP_MULTICAST_IF`` pinned to the interface, ``IP_MULTICAST_TTL``,
  ``IP_MULTICAST_LOOP``; ``IP_TTL`` is set to the same TTL), and receives unicast catch-up
  traffic. So the source address of every datagram a node sends is its unicast address, which
  is where peers' replies come back.

Both sockets are non-blocking, IPv4, with a receive buffer of up to `RCVBUF` bytes. Errors
are raised as `SocketSetupError` naming the address and what to change.
"""

from __future__ import annotations

import errno
import ipaddress
import socket
from contextlib import suppress
from dataclasses import dataclass

from wmds.aio.errors import SocketSetupError

DEFAULT_IFACE = "127.0.0.1"
DEFAULT_GROUP = "239.255.70.70"
DEFAULT_PORT = 47070
DEFAULT_TTL = 1
RCVBUF = 4 * 1024 * 1024  # asked for; the system may grant less (net.core.rmem_max)


@dataclass(frozen=True, slots=True)
class SocketOptions:
    """Where a node listens and sends. Validate with `check()` (done by `open_sockets`)."""

    iface: str = DEFAULT_IFACE
    group: str = DEFAULT_GROUP
    port: int = DEFAULT_PORT
    unicast_port: int = 0
    ttl: int = DEFAULT_TTL
    loopback: bool = True
    rcvbuf: int = RCVBUF

    def check(self) -> None:
        """Raise `SocketSetupError` for an option that cannot work."""
        check_iface(self.iface)
        check_group(self.group)
        if not 1 <= self.port <= 65535:
            raise SocketSetupError(f"multicast port must be in 1..65535, got {self.port}")
        if not 0 <= self.unicast_port <= 65535:
            raise SocketSetupError(
                f"unicast port must be in 0..65535 (0: any free port), got {self.unicast_port}"
            )
        if not 0 <= self.ttl <= 255:
            raise SocketSetupError(
                f"multicast TTL must be in 0..255 (1 keeps datagrams on the link), got {self.ttl}"
            )
        if self.rcvbuf <= 0:
            raise SocketSetupError(f"receive buffer size must be positive, got {self.rcvbuf}")


@dataclass(slots=True)
class NodeSockets:
    """The two sockets of a node; `close()` closes both (idempotent)."""

    multicast: socket.socket
    unicast: socket.socket
    options: SocketOptions

    @property
    def unicast_address(self) -> tuple[str, int]:
        host, port = self.unicast.getsockname()[:2]
        return str(host), int(port)

    @property
    def group_address(self) -> tuple[str, int]:
        return self.options.group, self.options.port

    def close(self) -> None:
        self.multicast.close()
        self.unicast.close()


def check_iface(iface: str) -> ipaddress.IPv4Address:
    """The interface address: an IPv4 unicast address (of this machine: checked by binding)."""
    try:
        address = ipaddress.IPv4Address(iface)
    except ValueError:
        raise SocketSetupError(
            f"interface address {iface!r} is not an IPv4 address (use e.g. 127.0.0.1, or the"
            " address of the radio interface)"
        ) from None
    if address.is_multicast or address.is_unspecified or iface == "255.255.255.255":
        raise SocketSetupError(
            f"interface address {iface} must be the unicast address of one interface"
            " (0.0.0.0 would let datagrams leave through any interface)"
        )
    return address


def check_group(group: str) -> ipaddress.IPv4Address:
    try:
        address = ipaddress.IPv4Address(group)
    except ValueError:
        raise SocketSetupError(
            f"multicast group {group!r} is not an IPv4 address (use e.g. 239.255.70.70)"
        ) from None
    if not address.is_multicast:
        raise SocketSetupError(
            f"multicast group {group} is not a multicast address (224.0.0.0/4; the"
            " administratively scoped 239.0.0.0/8 is the usual choice)"
        )
    return address


def is_loopback(host: str) -> bool:
    try:
        return ipaddress.IPv4Address(host).is_loopback
    except ValueError:
        return False


def new_multicast_socket(options: SocketOptions) -> socket.socket:
    """A non-blocking socket bound to the group port, joined to the group on `iface` only."""
    group, iface, port = options.group, options.iface, options.port
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    try:
        sock.setblocking(False)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        reuseport = getattr(socket, "SO_REUSEPORT", None)
        if reuseport is not None:
            # Declared but maybe not supported by this kernel: SO_REUSEADDR suffices then.
            with suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, reuseport, 1)
        _set_rcvbuf(sock, options.rcvbuf)
        try:
            # Bound to the group address, the socket receives that group's datagrams only
            # (not other groups on the same port, nor unicast to the port).
            sock.bind((group, port))
        except OSError as exc:
            if exc.errno not in (errno.EADDRNOTAVAIL, errno.EINVAL):
                raise _bind_error(exc, f"{group}:{port}", "multicast port") from exc
            try:
                sock.bind(("", port))  # systems that cannot bind a group address
            except OSError as exc2:
                raise _bind_error(exc2, f"{group}:{port}", "multicast port") from exc2
        membership = socket.inet_aton(group) + socket.inet_aton(iface)
        try:
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
        except OSError as exc:
            raise SocketSetupError(
                f"cannot join multicast group {group} on {iface}: {exc.strerror or exc}"
                + _iface_hint(exc)
            ) from exc
    except BaseException:
        sock.close()
        raise
    return sock


def new_unicast_socket(options: SocketOptions) -> socket.socket:
    """A non-blocking socket bound to ``(iface, unicast_port)`` that sends all datagrams."""
    iface = options.iface
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    try:
        sock.setblocking(False)
        _set_rcvbuf(sock, options.rcvbuf)
        try:
            sock.bind((iface, options.unicast_port))
        except OSError as exc:
            if exc.errno == errno.EADDRNOTAVAIL:
                raise SocketSetupError(
                    f"interface address {iface} is not an address of this machine"
                    " (see `ip -4 addr`; 127.0.0.1 keeps the node on this machine)"
                ) from exc
            raise _bind_error(exc, f"{iface}:{options.unicast_port}", "unicast port") from exc
        try:
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(iface))
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, options.ttl)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, int(options.loopback))
            if options.ttl > 0:
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_TTL, options.ttl)
        except OSError as exc:
            raise SocketSetupError(
                f"cannot set the multicast options (interface {iface}, TTL {options.ttl},"
                f" loopback {options.loopback}): {exc.strerror or exc}" + _iface_hint(exc)
            ) from exc
    except BaseException:
        sock.close()
        raise
    return sock


def open_sockets(options: SocketOptions | None = None) -> NodeSockets:
    """Check the options and open both sockets (closing any already open on failure)."""
    options = options or SocketOptions()
    options.check()
    unicast = new_unicast_socket(options)
    try:
        multicast = new_multicast_socket(options)
    except BaseException:
        unicast.close()
        raise
    return NodeSockets(multicast, unicast, options)


def multicast_options(sock: socket.socket) -> dict[str, object]:
    """The multicast options of a sending socket as set, read back with getsockopt."""
    return {
        "iface": socket.inet_ntoa(sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, 4)),
        "ttl": sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL),
        "loopback": bool(sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP)),
    }


def _set_rcvbuf(sock: socket.socket, size: int) -> None:
    # The system default is small but works; the node counts what it loses.
    with suppress(OSError):
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)


def _bind_error(exc: OSError, where: str, what: str) -> SocketSetupError:
    if exc.errno == errno.EADDRINUSE:
        hint = f"the {what} is in use by another program" + (
            " (give another port, or 0 for any free one)" if what == "unicast port" else ""
        )
    elif exc.errno == errno.EADDRNOTAVAIL:
        hint = "the address is not an address of this machine (see `ip -4 addr`)"
    elif exc.errno in (errno.EACCES, errno.EPERM):
        hint = "permission denied (ports below 1024 need privileges)"
    else:
        hint = exc.strerror or str(exc)
    return SocketSetupError(f"cannot bind the {what} {where}: {hint}")


def _iface_hint(exc: OSError) -> str:
    if exc.errno in (errno.EADDRNOTAVAIL, errno.ENODEV):
        return " (is the interface address an address of this machine? see `ip -4 addr`)"
    return ""
