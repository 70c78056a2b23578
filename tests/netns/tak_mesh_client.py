"""A TAK client on the SA multicast, for tests/netns/test_cot_mesh.py (run inside a namespace).

``python tak_mesh_client.py IFACE GROUP PORT UID CALLSIGN LAT LON WANTED TIMEOUT``: joins
GROUP:PORT on IFACE, sends a PLI (built with pytak, as a TAK client would) every half second,
and prints one JSON line per event it receives (``{"uid", "type"}``) until it has seen the uid
WANTED or TIMEOUT seconds have passed (exit 0 when seen, 1 if not).
"""

from __future__ import annotations

import json
import select
import socket
import sys
import time
import xml.etree.ElementTree as ET

import pytak


def pli(uid: str, callsign: str, lat: float, lon: float) -> bytes:
    detail = ET.Element("detail")
    ET.SubElement(detail, "contact", {"callsign": callsign, "endpoint": "*:-1:stcp"})
    ET.SubElement(detail, "__group", {"name": "Cyan", "role": "Team Member"})
    point = pytak.cot_point(lat=lat, lon=lon, precision=7)
    event = pytak.cot_event(uid=uid, stale=60, cot_type="a-f-G-U-C", how="m-g", point=point,
                            detail=detail)  # fmt: skip
    return bytes(pytak.serialize_cot(event))


def main() -> int:
    iface, group, port_text, uid, callsign, lat, lon, wanted, timeout = sys.argv[1:]
    port = int(port_text)
    receive = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    receive.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    receive.bind((group, port))
    receive.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                       socket.inet_aton(group) + socket.inet_aton(iface))  # fmt: skip
    send = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    send.bind((iface, 0))
    send.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(iface))
    send.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
    message = pli(uid, callsign, float(lat), float(lon))
    deadline = time.monotonic() + float(timeout)
    next_send = 0.0
    while time.monotonic() < deadline:
        if time.monotonic() >= next_send:
            send.sendto(message, (group, port))
            next_send = time.monotonic() + 0.5
        ready, _, _ = select.select([receive], [], [], 0.1)
        if not ready:
            continue
        data = receive.recv(65536)
        try:
            root = ET.fromstring(data)
        except ET.ParseError:
            print(json.dumps({"unreadable": len(data)}), flush=True)
            continue
        print(json.dumps({"uid": root.get("uid"), "type": root.get("type")}), flush=True)
        if root.get("uid") == wanted:
            return 0
    return 1


if __name__ == "__main__":
    raise SystemExit(main())
