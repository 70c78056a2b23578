"""The SA mesh's sockets (``--mesh udp://GROUP:PORT``): setup only, apart from what is sent.

TAK clients share situational awareness over the multicast group 239.2.3.1:6969 by default.
The gateway joins it on its interface only (``--iface``, as its node does) and sends with TTL 1
from that interface, so no datagram leaves through another one (`wmds.aio.sockets`, which the
node's own sockets use too).
"""

from __future__ import annotations

import socket

from wmds.aio.sockets import SocketOptions, new_multicast_socket, new_unicast_socket

SA_GROUP = "239.2.3.1"
SA_PORT = 6969


def open_mesh_sockets(group: str, port: int, iface: str) -> tuple[socket.socket, socket.socket]:
    """(receiving socket joined to `group`:`port` on `iface`, sending socket bound to
    `iface` with TTL 1); `wmds.aio.errors.SocketSetupError` saying why if it cannot."""
    options = SocketOptions(iface=iface, group=group, port=port, ttl=1, loopback=True)
    options.check()
    receive = new_multicast_socket(options)
    try:
        send = new_unicast_socket(options)
    except BaseException:
        receive.close()
        raise
    return receive, send
