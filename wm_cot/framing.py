"""How CoT events are framed on a mesh (UDP datagrams) and on a stream (TCP), sans-IO.

Following ATAK's ``takproto/README.md``:

- **mesh**: a datagram holds one event, either as XML or as TAK protocol v1 mesh: the magic
  byte ``0xbf``, the protocol version as a varint (1), ``0xbf``, then the `TakMessage`
  (`decode_datagram`, `encode_datagram`);
- **stream** (a TAK server's port 8087): events back to back, either XML (each prefaced by
  an ``<?xml ...?>`` header and a newline when we send; whitespace and headers are allowed
  between them when we read) or TAK protocol v1 streaming: ``0xbf``, the payload's length as
  a varint, the `TakMessage` (`encode_stream`, `StreamDecoder`). The decoder tells the two
  apart per message, so a peer may switch after negotiating.

Nothing here raises on bad input but `CotError`; the decoder returns each refused message as
a `CotError` value among the events, so the caller drops and counts it and reads on. TAK's
pings (``t-x-c-t``) and control messages are returned like any other event (or as
`wm_cot.proto.ControlOnly`); the gateway decides what to ignore.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Literal

from wm_cot.cot import MAX_EVENT_BYTES, CotError, CotEvent, encode_xml, parse_xml
from wm_cot.proto import encode_proto, parse_proto

Proto = Literal["xml", "protobuf"]
Overflow = Literal["resync", "close"]
MAGIC = 0xBF
MESH_HEADER = b"\xbf\x01\xbf"
XML_HEADER = b'<?xml version="1.0" encoding="UTF-8"?>\n'
_MAX_VARINT = 10  # bytes: a uint64
_MAX_SKIP = 16 * 1024 * 1024  # an oversize frame longer than this is taken for garbage
_CHUNK = MAX_EVENT_BYTES  # fed data is taken this much at a time, to bound the buffer
_START = re.compile(rb"<\?xml|<event[\s>/]")  # where an XML event (or its header) begins
_END = b"</event>"
# an event that is only its start tag, "<event .../>" (pytak's takPong): it ends there
_EMPTY_EVENT = re.compile(rb"""<event(?:\s+[^\s=/>]+\s*=\s*(?:"[^"]*"|'[^']*'))*\s*/>""")
_MAX_TAG = 4096  # how far to look for such a tag's end
_WHITESPACE = b" \t\r\n"
_BOM = b"\xef\xbb\xbf"


def encode_datagram(event: CotEvent, proto: Proto = "xml") -> bytes:
    """The event as one mesh datagram."""
    if proto == "protobuf":
        return MESH_HEADER + encode_proto(event)
    return encode_xml(event)


def decode_datagram(data: bytes) -> CotEvent:
    """The event in one mesh datagram (XML or TAK protocol v1 mesh); `CotError` if refused."""
    if data[:1] == bytes([MAGIC]):
        version, at = _varint(data, 1)
        if version is None:
            raise CotError("a TAK protocol header with a broken version")
        if version != 1:
            raise CotError(f"TAK protocol version {version} (only 1 is read)")
        if data[at : at + 1] != bytes([MAGIC]):
            raise CotError("a TAK protocol header without its closing magic byte")
        return parse_proto(data[at + 1 :])
    return parse_xml(data.lstrip(_WHITESPACE).removeprefix(_BOM))


def encode_stream(event: CotEvent, proto: Proto = "xml") -> bytes:
    """The event as it goes on a stream: XML with its header, or TAK protocol v1 streaming."""
    if proto == "protobuf":
        payload = encode_proto(event)
        return bytes([MAGIC]) + encode_varint(len(payload)) + payload
    return XML_HEADER + encode_xml(event)


def encode_varint(value: int) -> bytes:
    """`value` as a protobuf varint (7 bits a byte, least significant first)."""
    out = bytearray()
    while True:
        byte, value = value & 0x7F, value >> 7
        out.append(byte | (0x80 if value else 0))
        if not value:
            return bytes(out)


class StreamDecoder:
    """The events in a stream's bytes, as they arrive (sans-IO: the caller reads the socket).

    `feed` returns the events completed by the bytes given, and a `CotError` for each message
    refused: malformed, hostile or oversize XML or protobuf, a run of bytes that is neither
    (garbage), an XML event cut short by the start of another. At most `MAX_EVENT_BYTES` of an
    unfinished message are held: an XML event that grows past it without ``</event>`` is
    refused, and then, as `on_overflow` says, the decoder either skips to the next ``<event``
    or ``<?xml`` (``"resync"``, the default) or stops reading (``"close"``: `closed` turns
    true, and the caller should drop the connection). An oversize TAK protocol frame is
    refused, and then either its bytes are skipped as they come (its length says where it
    ends; a length over 16 MiB is taken for garbage instead) or, with ``"close"``, the
    decoder stops reading too.
    """

    def __init__(self, on_overflow: Overflow = "resync") -> None:
        self.on_overflow: Overflow = on_overflow
        self.closed = False
        self._buf = bytearray()
        self._skip = 0  # bytes of an oversize protobuf frame still to drop
        self._garbage = False  # inside a run of bytes already refused: drop it silently
        self._scanned = 0  # how far the search for the current XML event's end has gone

    @property
    def buffered(self) -> int:
        """Bytes held of a message not yet complete (bounded: see the class doc)."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[CotEvent | CotError]:
        """The events (and refusals) the bytes `data` complete, in stream order."""
        out: list[CotEvent | CotError] = []
        for at in range(0, len(data), _CHUNK):
            if self.closed:
                break
            chunk = data[at : at + _CHUNK]
            if self._skip:
                dropped = min(self._skip, len(chunk))
                self._skip -= dropped
                chunk = chunk[dropped:]
            self._buf += chunk
            self._drain(out)
        return out

    def _drain(self, out: list[CotEvent | CotError]) -> None:
        buf = self._buf
        while buf and not self.closed and not self._skip:
            if buf[0] in _WHITESPACE:
                del buf[: len(buf) - len(buf.lstrip(_WHITESPACE))]
            elif buf.startswith(_BOM):
                del buf[:3]
            elif buf[0] == MAGIC:
                if not self._frame(out):
                    return
            elif buf[:1] == b"<" and self._may_start_xml():
                if not self._xml(out):
                    return
            else:
                self._drop_garbage(out)
                if not buf:
                    return
                if buf[0] != MAGIC and not _START.match(buf) and len(buf) < 8:
                    return  # a "<" that may begin "<event" once more bytes come

    def _may_start_xml(self) -> bool:
        """Whether the ``<`` at the start begins an event or its header (or may, when more
        bytes come)."""
        head = bytes(self._buf[:7])
        if _START.match(head):
            return True
        return len(head) < 7 and any(p.startswith(head) for p in (b"<?xml", b"<event "))

    def _frame(self, out: list[CotEvent | CotError]) -> bool:
        """A TAK protocol v1 streaming frame at the start; False if more bytes are needed."""
        buf = self._buf
        length, at = _varint(buf, 1)
        if length is None:
            if at - 1 < _MAX_VARINT and at == len(buf):
                return False  # the varint goes on in bytes not yet here
            out.append(CotError("a TAK protocol frame with a broken length"))
            del buf[:1]
            self._garbage = True
            return True
        self._garbage = False
        if length == 0:
            out.append(CotError("a zero-length TAK protocol frame"))
            del buf[:at]
            return True
        if length > MAX_EVENT_BYTES:
            out.append(CotError(f"TAK message of {length} bytes (at most {MAX_EVENT_BYTES})"))
            if self.on_overflow == "close":
                self.closed = True
                buf.clear()
            elif length > _MAX_SKIP:  # no TAK client sends that: a length read from garbage
                del buf[:1]
                self._garbage = True
            else:
                held = len(buf) - at
                self._skip = max(0, length - held)
                del buf[: at + min(length, held)]
            return True
        if len(buf) < at + length:
            return False
        payload = bytes(buf[at : at + length])
        del buf[: at + length]
        out.append(_decoded(parse_proto, payload))
        return True

    def _xml(self, out: list[CotEvent | CotError]) -> bool:
        """An XML event at the start; False if more bytes are needed."""
        buf = self._buf
        self._garbage = False
        body = 0
        if buf.startswith(b"<?xml"):  # its header, then the event itself
            close = buf.find(b"?>")
            if close < 0:
                return self._unfinished(out, 1)
            body = close + 2
            while body < len(buf) and buf[body] in _WHITESPACE:
                body += 1
            if buf.startswith(b"<!", body):  # a DOCTYPE or comment: parse_xml judges it
                found = _START.search(buf, body)
                if found is None:
                    return self._unfinished(out, 1)
                body = found.start()
            elif len(buf) - body < 7:
                return self._unfinished(out, 1)
            elif not _START.match(buf, body) or buf.startswith(b"<?xml", body):
                out.append(CotError("an <?xml?> header not followed by an <event>"))
                del buf[:body]
                self._scanned = 0
                self._garbage = True  # what follows it, up to the next event
                return True
        empty = _EMPTY_EVENT.match(buf, body, min(len(buf), body + _MAX_TAG))
        if empty is not None:
            return self._document(out, empty.end())
        scan_from = max(body + 1, self._scanned)
        end = buf.find(_END, scan_from)
        nxt = _START.search(buf, scan_from, end if end >= 0 else len(buf))
        if nxt is not None:  # another event begins before this one ends
            out.append(CotError("an XML event cut short by the start of the next one"))
            del buf[: nxt.start()]
            self._scanned = 0
            return True
        if end < 0:
            self._scanned = max(body + 1, len(buf) - len(_END))
            return self._unfinished(out, body + 1)
        return self._document(out, end + len(_END))

    def _document(self, out: list[CotEvent | CotError], end: int) -> bool:
        document = bytes(self._buf[:end])
        del self._buf[:end]
        self._scanned = 0
        out.append(_decoded(parse_xml, document))
        return True

    def _unfinished(self, out: list[CotError | CotEvent], searched_from: int) -> bool:
        """An XML message not complete yet: wait for more, unless it already holds more than an
        event may (then refuse it, and resync or close)."""
        if len(self._buf) <= MAX_EVENT_BYTES:
            return False
        out.append(CotError(f"an XML event longer than {MAX_EVENT_BYTES} bytes without {_END!r}"))
        self._scanned = 0
        if self.on_overflow == "close":
            self.closed = True
            self._buf.clear()
            return False
        self._garbage = True  # what is left of it, up to the next event, is dropped silently
        del self._buf[:searched_from]
        self._drop_garbage(out)
        return True

    def _drop_garbage(self, out: list[CotEvent | CotError]) -> None:
        """Drop bytes up to the next place a message may start (``<event``, ``<?xml``, 0xbf),
        keeping a tail that may be the beginning of one; one refusal per run of garbage."""
        buf = self._buf
        found = _START.search(buf, 1)
        magic = buf.find(bytes([MAGIC]), 1)
        cut = min(i for i in (found.start() if found else -1, magic, len(buf)) if i >= 0)
        if cut == len(buf):
            lt = buf.rfind(b"<", max(1, len(buf) - 7))
            cut = lt if lt > 0 else len(buf)  # keep a "<" that may begin the next event
        if cut == 0:
            return
        if not self._garbage:
            out.append(CotError(f"{cut} bytes that are neither XML nor a TAK protocol frame"))
            self._garbage = True
        del buf[:cut]
        self._scanned = 0


def _decoded(parse: Callable[[bytes], CotEvent], data: bytes) -> CotEvent | CotError:
    try:
        return parse(data)
    except CotError as exc:
        return exc


def _varint(data: bytes | bytearray, at: int) -> tuple[int | None, int]:
    """The varint at `at` and the offset after it; None (and where it stopped) if it is
    unfinished in `data` or longer than a uint64."""
    value = shift = 0
    for i in range(at, min(len(data), at + _MAX_VARINT)):
        value |= (data[i] & 0x7F) << shift
        shift += 7
        if not data[i] & 0x80:
            return value, i + 1
    return None, min(len(data), at + _MAX_VARINT)
