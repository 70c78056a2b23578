"""Sealing of datagrams under the team key: ChaCha20-Poly1305 with per-sender subkeys.

Every datagram the core produces is sealed before it is sent and opened before the core sees
it. A `DatagramSealer` does both: `TeamSealer` under a team key, `PlainSealer` (``--insecure``)
not at all. A datagram that fails to open raises `SealError`, whose `reason` is the counter the
node drops it under: "malformed", "wrong_team", "replay" or "bad_seal".

Sealed datagram (format 1, all integers big-endian; docs/security.md says why)::

    offset  size  field
    0       1     format tag 0xA1
    1       4     key id: HKDF-SHA256(team_key, salt=b"wmds-v1", info=b"key-id", length=4)
    5       1     n, the length of the sender id (1..32)
    6       n     sender id, ASCII, a valid node id (wmds.core.ids.check_node_id)
    6+n     8     counter, 1..2**64-1, never repeated by the sender (`NonceSource`)
    14+n    ...   ChaCha20-Poly1305 ciphertext of the plaintext, then its 16-byte tag

    subkey = HKDF-SHA256(team_key, salt=b"wmds-v1", info=b"datagram:" + sender, length=32)
    nonce  = 4 zero bytes || counter (8 bytes)
    associated data = bytes 0 .. 14+n (tag, key id, sender, counter)

Each sender has its own subkey, so the 96-bit nonce made of its own counter never repeats for
a key however many senders share the team key. A sealed datagram is `30 + n` bytes longer than
its plaintext (`overhead`). The key id lets a node tell another team's datagrams
("wrong_team") from forgeries ("bad_seal") without trying to decrypt them. Receiving, a
`TeamSealer` keeps a replay window per sender (`wmds.security.window`), updated only by
datagrams that authenticate, caches the subkeys of senders that authenticated, and, given the
source address and the time, drops datagrams of uncached senders from a source that keeps
sending forgeries before any cryptography (`wmds.security.budget`, reason "throttled").
"""

from __future__ import annotations

import hashlib
import hmac
from collections import OrderedDict
from collections.abc import Hashable
from typing import Literal, Protocol

from cryptography.exceptions import InvalidTag
from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305
from cryptography.hazmat.primitives.hashes import SHA256
from cryptography.hazmat.primitives.kdf.hkdf import HKDF

from wmds.core.errors import ValidationError, WmdsError
from wmds.core.ids import NODE_ID_MAX, check_node_id
from wmds.security.budget import FailureBudget
from wmds.security.nonces import COUNTER_MAX, NonceSource
from wmds.security.window import DEFAULT_MAX_SENDERS, DEFAULT_WINDOW, SenderWindows

FORMAT_TAG = 0xA1
KEY_SIZE = 32
KEY_ID_SIZE = 4
COUNTER_SIZE = 8
TAG_SIZE = 16
SALT = b"wmds-v1"
# tag + key id + sender length + counter + AEAD tag; add the sender id's length
FIXED_OVERHEAD = 1 + KEY_ID_SIZE + 1 + COUNTER_SIZE + TAG_SIZE
MAX_OVERHEAD = FIXED_OVERHEAD + NODE_ID_MAX  # for a 32-character node id: 62 bytes
_SENDER_AT = 1 + KEY_ID_SIZE + 1
_NONCE_PAD = bytes(12 - COUNTER_SIZE)

INSECURE_WARNING = (
    "INSECURE: datagrams are not encrypted or authenticated;"
    " anyone on the network can read and change the world model"
)

SealReason = Literal["malformed", "bad_seal", "replay", "wrong_team", "throttled"]


class SealError(WmdsError):
    """A datagram that cannot be opened; `reason` is what it is counted under."""

    def __init__(self, reason: SealReason, detail: str, sender: str | None = None) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason: SealReason = reason
        self.detail = detail
        self.sender = sender  # the claimed sender, once the header could be parsed


class DatagramSealer(Protocol):
    insecure: bool
    overhead: int  # bytes a sealed datagram adds to the plaintext

    def seal(self, plaintext: bytes) -> bytes: ...

    def open(self, datagram: bytes, source: Hashable = None, now: float | None = None) -> bytes:
        """The plaintext of `datagram` (received from `source` at `now`); raises `SealError`."""
        ...


class PlainSealer:
    """``--insecure``: datagrams travel as they are. Say so in every status output."""

    insecure = True
    overhead = 0
    status = INSECURE_WARNING

    def seal(self, plaintext: bytes) -> bytes:
        return bytes(plaintext)

    def open(self, datagram: bytes, source: Hashable = None, now: float | None = None) -> bytes:
        return bytes(datagram)


def derive_subkey(key: bytes, sender_id: str) -> bytes:
    """The 32-byte key that seals the datagrams of `sender_id` under team key `key`."""
    return _hkdf(key, b"datagram:" + sender_id.encode("ascii"), KEY_SIZE)


def key_id(key: bytes) -> bytes:
    """The 4 bytes that name team key `key` in every datagram (and to users, in hex)."""
    return _hkdf(key, b"key-id", KEY_ID_SIZE)


def _hkdf(key: bytes, info: bytes, length: int) -> bytes:
    if len(key) != KEY_SIZE:
        raise ValueError(f"a team key is {KEY_SIZE} bytes, not {len(key)}")
    return HKDF(algorithm=SHA256(), length=length, salt=SALT, info=info).derive(key)


class _SubkeyDeriver:
    """`derive_subkey` for one team key, cheaper: HKDF's extract step is done once.

    HKDF-SHA256 (RFC 5869) of a 32-byte output is ``HMAC(PRK, info || 0x01)`` with
    ``PRK = HMAC(salt, key)``; the HMAC keyed with the PRK is kept and copied per sender.
    The subkeys are the same bytes (tests compare them with `derive_subkey`).
    """

    __slots__ = ("_expand",)

    def __init__(self, key: bytes) -> None:
        prk = hmac.digest(SALT, key, hashlib.sha256)
        self._expand = hmac.new(prk, digestmod=hashlib.sha256)

    def __call__(self, sender: bytes) -> bytes:
        mac = self._expand.copy()
        mac.update(b"datagram:" + sender + b"\x01")
        return mac.digest()


class TeamSealer:
    """Seals as `sender_id` with counters from `nonces`; opens what teammates sealed.

    `window` counters per sender are remembered for replay protection (out-of-order arrival
    within the window is fine); at most `max_senders` senders are tracked, and their subkeys
    cached, the least recently heard forgotten first. `budget` bounds the decryptions spent
    on forgeries when `open` is given the time (None: no budget). Not thread-safe: use it
    from one thread (the event loop).
    """

    insecure = False

    def __init__(
        self,
        key: bytes,
        sender_id: str,
        nonces: NonceSource,
        *,
        window: int = DEFAULT_WINDOW,
        max_senders: int = DEFAULT_MAX_SENDERS,
        budget: FailureBudget | None = None,
    ) -> None:
        key = bytes(key)
        self.sender_id = check_node_id(sender_id)
        self.key_id = key_id(key)
        self._derive = _SubkeyDeriver(key)
        self._nonces = nonces
        self._windows = SenderWindows(window, max_senders)
        self._aeads: OrderedDict[str, ChaCha20Poly1305] = OrderedDict()
        self._max_senders = max_senders
        self.budget = FailureBudget() if budget is None else budget
        self._own_aead = ChaCha20Poly1305(derive_subkey(key, sender_id))
        sender = sender_id.encode("ascii")
        self._prefix = bytes([FORMAT_TAG]) + self.key_id + bytes([len(sender)]) + sender
        self.overhead = FIXED_OVERHEAD + len(sender)
        self.status = f"sealed with team key {self.key_id.hex()}"

    def seal(self, plaintext: bytes) -> bytes:
        counter = self._nonces.next()
        header = self._prefix + counter.to_bytes(COUNTER_SIZE, "big")
        return header + self._own_aead.encrypt(
            _NONCE_PAD + header[-COUNTER_SIZE:], plaintext, header
        )

    def open(self, datagram: bytes, source: Hashable = None, now: float | None = None) -> bytes:
        """The plaintext of `datagram`, received from `source` (its address) at `now`.

        With `now`, a datagram of a sender whose subkey is not cached is dropped as
        "throttled", before any cryptography, while `source` (or all sources together) is
        out of its budget of failed decryptions (`FailureBudget`).
        """
        data = bytes(datagram)
        sender, counter, body_at = self._parse(data)
        if data[1 : _SENDER_AT - 1] != self.key_id:
            raise SealError(
                "wrong_team",
                f"datagram from {sender!r} is sealed with another team key"
                f" (key id {data[1 : _SENDER_AT - 1].hex()}, ours {self.key_id.hex()})",
                sender,
            )
        if sender == self.sender_id and counter < self._nonces.start:
            raise SealError(
                "replay", f"counter {counter} is from an earlier run of this node", sender
            )
        why = self._windows.check(sender, counter)
        if why is not None:
            raise SealError("replay", f"counter {counter} of {sender!r} is {why}", sender)
        aead = self._own_aead if sender == self.sender_id else self._aeads.get(sender)
        cached = aead is not None
        if aead is None:
            # Not cached until a datagram authenticates: forged sender ids cannot evict teammates.
            if now is not None and not self.budget.allows(source, now):
                raise SealError(
                    "throttled",
                    f"datagram claiming to be from {sender!r} not decrypted: its source sent"
                    " too many that did not authenticate",
                    sender,
                )
            aead = ChaCha20Poly1305(self._derive(data[_SENDER_AT : body_at - COUNTER_SIZE]))
        nonce = _NONCE_PAD + data[body_at - COUNTER_SIZE : body_at]
        try:
            plaintext = aead.decrypt(nonce, data[body_at:], data[:body_at])
        except InvalidTag:
            if now is not None:
                self.budget.charge(source, now)
            raise SealError(
                "bad_seal", f"datagram claiming to be from {sender!r} does not authenticate", sender
            ) from None
        self._windows.accept(sender, counter)
        if not cached:
            self._remember(sender, aead)
        elif sender != self.sender_id:
            self._aeads.move_to_end(sender)
        return plaintext

    def replay_top(self, sender: str) -> int:
        """The highest counter accepted from `sender` (0 when none is remembered)."""
        return self._windows.top(sender)

    def _parse(self, data: bytes) -> tuple[str, int, int]:
        if len(data) < _SENDER_AT:
            raise SealError("malformed", f"datagram of {len(data)} bytes is too short to be sealed")
        if data[0] != FORMAT_TAG:
            hint = (
                " (a plaintext WMDS datagram: is the sender running with --insecure?)"
                if 0x90 <= data[0] <= 0x9F
                else ""
            )
            raise SealError("malformed", f"unknown format tag 0x{data[0]:02x}{hint}")
        size = data[_SENDER_AT - 1]
        if not 1 <= size <= NODE_ID_MAX:
            raise SealError("malformed", f"sender id length {size} is not in 1..{NODE_ID_MAX}")
        body_at = _SENDER_AT + size + COUNTER_SIZE
        if len(data) < body_at + TAG_SIZE:
            raise SealError("malformed", f"datagram of {len(data)} bytes is truncated")
        try:
            sender = check_node_id(data[_SENDER_AT : _SENDER_AT + size].decode("ascii"))
        except (UnicodeDecodeError, ValidationError):
            raise SealError("malformed", "sender id is not a valid node id") from None
        counter = int.from_bytes(data[body_at - COUNTER_SIZE : body_at], "big")
        if not 1 <= counter <= COUNTER_MAX:
            raise SealError("malformed", f"counter {counter} of {sender!r} is not in 1..2**64-1")
        return sender, counter, body_at

    def _remember(self, sender: str, aead: ChaCha20Poly1305) -> None:
        if sender == self.sender_id:
            return
        self._aeads[sender] = aead
        if len(self._aeads) > self._max_senders:
            self._aeads.popitem(last=False)


def status_line(sealer: DatagramSealer) -> str:
    """What a status output must show about security: loud when insecure."""
    if sealer.insecure:
        return INSECURE_WARNING
    status = getattr(sealer, "status", None)
    return status if isinstance(status, str) else "sealed with the team key"
