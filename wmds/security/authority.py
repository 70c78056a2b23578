"""The team authority and what it signs: member certificates, credentials and revocations.

A team that has an authority names every member by a certificate: the member's id (the node
id its node runs as), name, role, for an operator the robot it commands, and its Ed25519
public key, signed by the team's authority key (Ed25519, `cryptography`). A member's
**credential** is its private key, its certificate and the authority's public key, so that its
node signs its records and checks everyone else's certificates without the authority's private
key. A **revocation**, signed by the authority too, names the cut of a member: for each of its
origins (its node id, and ``<node id>.<epoch>`` for later epochs), the last counter that stays
valid; everything the member wrote beyond it is refused.

Pure functions and frozen dataclasses; no I/O here (the files of a team directory are
`wmds.security.team_dir`). Every encoding is a msgpack array of fixed order behind a format
version, signed with a domain-separation prefix, and accepted only in its one canonical form;
anything malformed raises `AuthorityError` with a one-line message. docs/security.md
("Team authority and member credentials") describes the formats.
"""

from __future__ import annotations

import base64
import binascii
import functools
import hashlib
import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import msgpack
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from nacl.exceptions import BadSignatureError, CryptoError
from nacl.signing import SigningKey, VerifyKey

from wmds.core.codec import MAX_COUNTER, TEXT_MAX, packb
from wmds.core.errors import ValidationError, WmdsError
from wmds.core.ids import check_node_id, check_origin

FORMAT_VERSION = 1
CERTIFICATE_DOMAIN = b"wmds-cert-v1"
REVOCATION_DOMAIN = b"wmds-revocation-v1"
CREDENTIAL_FORMAT = "wmds-credential"
AUTHORITY_FORMAT = "wmds-team-authority"

PUBLIC_KEY_SIZE = 32
PRIVATE_KEY_SIZE = 32
SIGNATURE_SIZE = 64
TEAM_ID_SIZE = 8  # bytes of SHA-256 of the authority's public key; 16 hex digits
NAME_MAX = TEXT_MAX  # characters of a member's name (as in beacons)
ROLE_MAX = 16
SERIAL_MAX = 2**63 - 1
MILLIS_MAX = 2**63 - 1
COUNTER_MAX = MAX_COUNTER
CUT_MAX = 128  # origins in one revocation's cut
CERTIFICATE_MAX_BYTES = 512
REVOCATION_MAX_BYTES = 8192
CREDENTIAL_MAX_BYTES = 4096
AUTHORITY_MAX_BYTES = 4096

MEMBERS_PREFIX = "/members"
CERTIFICATE_KEY_PATTERN = "/members/<member>/cert"
REVOCATION_KEY_PATTERN = "/members/<member>/revoked"
CERTIFICATE_FIELD = "cert"  # the field of a certificate's value in the `team` topic
REVOCATION_FIELD = "revocation"  # the field of a revocation's value in the `team` topic

_TEAM_ID_RE = re.compile(f"[0-9a-f]{{{2 * TEAM_ID_SIZE}}}")
_ROLE_RE = re.compile(f"[a-z][a-z0-9_-]{{0,{ROLE_MAX - 1}}}")
_EPOCH_SUFFIX_RE = re.compile(r"\.[0-9]+\Z")


class AuthorityError(WmdsError):
    """A certificate, credential, revocation, team value or team file is malformed or invalid."""


# -- identifiers -------------------------------------------------------------------------------


def team_id(authority_public_key: bytes) -> str:
    """The id of the team whose authority has `authority_public_key`: 16 hex digits."""
    _check_bytes(authority_public_key, PUBLIC_KEY_SIZE, "authority public key")
    return hashlib.sha256(authority_public_key).digest()[:TEAM_ID_SIZE].hex()


RESERVED_MEMBER_PREFIX = "tak-"  # wmds.services.ontology.TAK_PREFIX: a gateway writes for them


def check_member_id(member: object, what: str = "member id") -> str:
    """A member id: a valid node id (`check_node_id`) that does not end in ``.<digits>``.

    Origins of later epochs are ``<node id>.<epoch>``, so such a member id would be ambiguous
    (`origin_member`). Ids made by `wmds.aio.config.new_node_id` never are.
    """
    try:
        check_node_id(member)
    except ValidationError as exc:
        raise AuthorityError(f"{what}: {exc}") from None
    if _EPOCH_SUFFIX_RE.search(str(member)):
        raise AuthorityError(
            f"{what} {member!r} ends in '.<digits>', which names an epoch of a node id"
        )
    if str(member).startswith(RESERVED_MEMBER_PREFIX):
        raise AuthorityError(
            f"{what} {member!r} starts with {RESERVED_MEMBER_PREFIX!r}, which names the TAK"
            " users a gateway brings in"
        )
    return str(member)


def origin_member(origin: str) -> str:
    """The member id that writes under `origin`: the origin itself, or, for the origin of a
    later epoch (``<node id>.<epoch>``, `wmds.core.ids.origin_of`), its node id.

    Pure string work, never raises: the result may name no member at all.
    """
    match = _EPOCH_SUFFIX_RE.search(origin)
    if match is None or match.start() == 0:
        return origin
    return origin[: match.start()]


def certificate_key(member: str) -> str:
    """The `team` key of `member`'s certificate: ``/members/<member>/cert``."""
    return f"{MEMBERS_PREFIX}/{check_member_id(member)}/cert"


def revocation_key(member: str) -> str:
    """The `team` key of `member`'s revocation: ``/members/<member>/revoked``."""
    return f"{MEMBERS_PREFIX}/{check_member_id(member)}/revoked"


def parse_member_key(key: str) -> tuple[str, str] | None:
    """``(member, "cert")`` or ``(member, "revoked")`` for the two key patterns, else None."""
    parts = key.split("/")
    if len(parts) != 4 or parts[0] != "" or "/" + parts[1] != MEMBERS_PREFIX:
        return None
    if parts[3] not in ("cert", "revoked"):
        return None
    try:
        return check_member_id(parts[2]), parts[3]
    except AuthorityError:
        return None


# -- signatures --------------------------------------------------------------------------------


def verify_signature(public_key: bytes, payload: bytes, signature: bytes) -> bool:
    """True when `signature` is the Ed25519 signature of `payload` by `public_key`.

    False (never an exception) for a wrong signature and for keys or signatures of the wrong
    type or size.
    """
    if (
        not isinstance(public_key, bytes)
        or len(public_key) != PUBLIC_KEY_SIZE
        or not isinstance(signature, bytes)
        or len(signature) != SIGNATURE_SIZE
        or not isinstance(payload, bytes | bytearray | memoryview)
    ):
        return False
    try:
        _verify_key(public_key).verify(bytes(payload), signature)
    except (BadSignatureError, CryptoError, ValueError, TypeError):
        return False
    return True


@functools.lru_cache(maxsize=1024)  # a team's members' keys: parsed once, not per record
def _verify_key(raw: bytes) -> VerifyKey:
    # libsodium (PyNaCl) checks a signature in about half the time OpenSSL (cryptography)
    # takes on this machine, and it runs for every record a node receives (issue 16)
    return VerifyKey(raw)


def public_key_of(private_key: Ed25519PrivateKey) -> bytes:
    """The 32 raw bytes of the public key of `private_key`."""
    return private_key.public_key().public_bytes_raw()


def private_key_from_bytes(raw: bytes, what: str = "private key") -> Ed25519PrivateKey:
    """The Ed25519 private key whose 32-byte seed is `raw`."""
    _check_bytes(raw, PRIVATE_KEY_SIZE, what)
    return Ed25519PrivateKey.from_private_bytes(raw)


# -- certificates ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Certificate:
    """A member of team `team`, as its authority certifies it.

    `member` is the node id the member's node runs as; `robot` is, for an operator, the
    member id of the robot it commands ("" otherwise); `public_key` the member's Ed25519
    public key (32 bytes); `signature` the authority's over `signed_bytes()`. Construction
    checks the form of every field (`AuthorityError`), not the signature: `verify` does.
    """

    team: str
    member: str
    name: str
    role: str
    robot: str
    public_key: bytes
    serial: int
    issued_ms: int
    signature: bytes = field(repr=False)

    def __post_init__(self) -> None:
        _check_team(self.team)
        check_member_id(self.member)
        _check_name(self.name)
        _check_role(self.role)
        if self.robot != "":
            check_member_id(self.robot, "robot")
        _check_bytes(self.public_key, PUBLIC_KEY_SIZE, "public key")
        _check_int(self.serial, 0, SERIAL_MAX, "serial")
        _check_int(self.issued_ms, 0, MILLIS_MAX, "issued_ms")
        _check_bytes(self.signature, SIGNATURE_SIZE, "signature")

    def _fields(self) -> list[Any]:
        return [
            FORMAT_VERSION,
            self.team,
            self.member,
            self.name,
            self.role,
            self.robot,
            self.public_key,
            self.serial,
            self.issued_ms,
        ]

    def signed_bytes(self) -> bytes:
        """What the authority signs: the domain prefix and the fields but the signature."""
        return CERTIFICATE_DOMAIN + packb(self._fields())

    def verify(self, authority_public_key: bytes) -> bool:
        """True when the authority with `authority_public_key` signed this certificate (and
        `team` is that authority's team id)."""
        if type(authority_public_key) is not bytes or len(authority_public_key) != PUBLIC_KEY_SIZE:
            return False
        return self.team == team_id(authority_public_key) and verify_signature(
            authority_public_key, self.signed_bytes(), self.signature
        )

    def to_bytes(self) -> bytes:
        """The compact encoding: ``[version, team, member, name, role, robot, public_key,
        serial, issued_ms, signature]`` in msgpack (at most `CERTIFICATE_MAX_BYTES`)."""
        return packb([*self._fields(), self.signature])

    @classmethod
    def from_bytes(cls, data: bytes) -> Certificate:
        """The certificate encoded in `data` (its signature not checked: `verify`)."""
        items = _unpack_array(data, CERTIFICATE_MAX_BYTES, "certificate", 10)
        try:
            cert = cls(*items[1:])
        except AuthorityError as exc:
            raise AuthorityError(f"certificate: {exc}") from None
        except TypeError:
            raise AuthorityError("certificate: a field has the wrong type") from None
        _check_canonical(cert.to_bytes(), data, "certificate")
        return cert


# -- revocations -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Revocation:
    """The authority's revocation of `member`: for each origin of the member in `cut`, the
    last counter that stays valid (0: none). Everything else the member wrote, beyond those
    counters or under any origin not in `cut`, is refused (`allows`).

    `cut` is kept as a read-only mapping sorted by origin; every origin must be the member's
    (`origin_member`). Construction checks the form of every field, `verify` the signature.
    """

    team: str
    member: str
    cut: Mapping[str, int] = field(hash=False)  # hashed without it: equal ones hash equal
    serial: int
    issued_ms: int
    signature: bytes = field(repr=False)

    def __post_init__(self) -> None:
        _check_team(self.team)
        check_member_id(self.member)
        if not isinstance(self.cut, Mapping):
            raise AuthorityError(f"cut must be a mapping origin -> counter, not {self.cut!r}")
        if len(self.cut) > CUT_MAX:
            raise AuthorityError(f"cut names {len(self.cut)} origins, over {CUT_MAX}")
        for origin, counter in self.cut.items():
            try:
                check_origin(origin)
            except ValidationError as exc:
                raise AuthorityError(f"cut: {exc}") from None
            if origin_member(origin) != self.member:
                raise AuthorityError(
                    f"cut: origin {origin!r} is not an origin of member {self.member!r} (its"
                    f" member id, or '{self.member}.<epoch>')"
                )
            _check_int(counter, 0, COUNTER_MAX, f"cut counter of {origin!r}")
        object.__setattr__(self, "cut", MappingProxyType(dict(sorted(self.cut.items()))))
        _check_int(self.serial, 0, SERIAL_MAX, "serial")
        _check_int(self.issued_ms, 0, MILLIS_MAX, "issued_ms")
        _check_bytes(self.signature, SIGNATURE_SIZE, "signature")

    def _fields(self) -> list[Any]:
        cut = [[origin, counter] for origin, counter in self.cut.items()]
        return [FORMAT_VERSION, self.team, self.member, cut, self.serial, self.issued_ms]

    def signed_bytes(self) -> bytes:
        """What the authority signs: the domain prefix and the fields but the signature."""
        return REVOCATION_DOMAIN + packb(self._fields())

    def verify(self, authority_public_key: bytes) -> bool:
        """True when the authority with `authority_public_key` signed this revocation."""
        if type(authority_public_key) is not bytes or len(authority_public_key) != PUBLIC_KEY_SIZE:
            return False
        return self.team == team_id(authority_public_key) and verify_signature(
            authority_public_key, self.signed_bytes(), self.signature
        )

    def allows(self, origin: str, counter: int) -> bool:
        """Whether this revocation leaves the record with dot (`origin`, `counter`) valid:
        True for an origin of the member in the cut up to its counter, and for origins of
        other members (it does not concern them); False for everything else of the member."""
        last = self.cut.get(origin)
        if last is not None:
            return counter <= last
        return origin_member(origin) != self.member

    def to_bytes(self) -> bytes:
        """The compact encoding: ``[version, team, member, [[origin, counter], ...],
        serial, issued_ms, signature]`` in msgpack, the cut sorted by origin."""
        return packb([*self._fields(), self.signature])

    @classmethod
    def from_bytes(cls, data: bytes) -> Revocation:
        """The revocation encoded in `data` (its signature not checked: `verify`)."""
        items = _unpack_array(data, REVOCATION_MAX_BYTES, "revocation", 7)
        _, team, member, cut_items, serial, issued_ms, signature = items
        if not isinstance(cut_items, list) or not all(
            isinstance(pair, list) and len(pair) == 2 and isinstance(pair[0], str)
            for pair in cut_items
        ):
            raise AuthorityError("revocation: the cut is not a list of [origin, counter]")
        try:
            revocation = cls(team, member, dict(cut_items), serial, issued_ms, signature)
        except AuthorityError as exc:
            raise AuthorityError(f"revocation: {exc}") from None
        _check_canonical(revocation.to_bytes(), data, "revocation")
        return revocation


def allowed_by_all(revocations: Any, origin: str, counter: int) -> bool:
    """Whether every revocation of `revocations` allows (`origin`, `counter`).

    A member may be revoked more than once (a tighter cut later, or two nodes publishing);
    refusing what any of them refuses gives every node the same verdict, whatever arrived
    first.
    """
    return all(revocation.allows(origin, counter) for revocation in revocations)


# -- the authority -----------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class TeamAuthority:
    """The team's authority: an Ed25519 private key. Its public key names the team
    (`team_id`); it signs certificates (`issue`) and revocations (`revoke`)."""

    private_key: Ed25519PrivateKey = field(repr=False)

    @classmethod
    def generate(cls) -> TeamAuthority:
        """A new authority, hence a new team."""
        return cls(Ed25519PrivateKey.generate())

    @property
    def public_key(self) -> bytes:
        return public_key_of(self.private_key)

    @property
    def team_id(self) -> str:
        return team_id(self.public_key)

    def issue(
        self,
        member: str,
        name: str,
        role: str,
        public_key: bytes,
        *,
        robot: str = "",
        serial: int,
        issued_ms: int,
    ) -> Certificate:
        """The certificate of `member`, signed."""
        unsigned = Certificate(
            self.team_id, member, name, role, robot, public_key, serial, issued_ms, bytes(64)
        )
        signature = self.private_key.sign(unsigned.signed_bytes())
        return Certificate(
            self.team_id, member, name, role, robot, public_key, serial, issued_ms, signature
        )

    def revoke(
        self, member: str, cut: Mapping[str, int], *, serial: int, issued_ms: int
    ) -> Revocation:
        """The revocation of `member` with `cut` (origin -> last valid counter), signed."""
        unsigned = Revocation(self.team_id, member, cut, serial, issued_ms, bytes(64))
        signature = self.private_key.sign(unsigned.signed_bytes())
        return Revocation(self.team_id, member, unsigned.cut, serial, issued_ms, signature)

    def to_bytes(self) -> bytes:
        """The authority key file's content: JSON ``{"format": "wmds-team-authority",
        "version": 1, "team": <team id>, "private_key": <base64 of the 32-byte seed>}``."""
        return _json_file(
            {
                "format": AUTHORITY_FORMAT,
                "version": FORMAT_VERSION,
                "team": self.team_id,
                "private_key": _b64(self.private_key.private_bytes_raw()),
            }
        )

    @classmethod
    def from_bytes(cls, data: bytes) -> TeamAuthority:
        """The authority of an authority key file's content (`to_bytes`)."""
        fields = _read_json_file(
            data, AUTHORITY_MAX_BYTES, AUTHORITY_FORMAT, ("team", "private_key"), "authority key"
        )
        authority = cls(private_key_from_bytes(_unb64(fields["private_key"], "private_key")))
        if fields["team"] != authority.team_id:
            raise AuthorityError(
                f"authority key: its team id {str(fields['team'])[:20]!r} is not its key's"
                f" ({authority.team_id})"
            )
        return authority


# -- credentials -------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Credential:
    """A member's credential: its private key, its certificate, and the public key of the
    authority that signed it (to check the certificates of the others)."""

    private_key: Ed25519PrivateKey = field(repr=False)
    certificate: Certificate
    authority_public_key: bytes
    # The same key in libsodium, which signs the same bytes (Ed25519 is deterministic) in
    # about 80% of the time here: every write of a member is signed (issue 16).
    _signer: SigningKey = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_signer", SigningKey(self.private_key.private_bytes_raw()))
        _check_bytes(self.authority_public_key, PUBLIC_KEY_SIZE, "authority public key")
        if public_key_of(self.private_key) != self.certificate.public_key:
            raise AuthorityError("credential: its private key does not match its certificate")
        if not self.certificate.verify(self.authority_public_key):
            raise AuthorityError(
                "credential: its certificate is not signed by the authority it names"
            )

    @property
    def team(self) -> str:
        return self.certificate.team

    @property
    def member(self) -> str:
        return self.certificate.member

    @property
    def name(self) -> str:
        return self.certificate.name

    @property
    def role(self) -> str:
        return self.certificate.role

    @property
    def robot(self) -> str:
        return self.certificate.robot

    @property
    def public_key(self) -> bytes:
        return self.certificate.public_key

    def sign(self, payload: bytes) -> bytes:
        """The member's Ed25519 signature of `payload` (64 bytes). It signs exactly these
        bytes: callers put their own domain prefix in them."""
        return self._signer.sign(bytes(payload)).signature

    def to_bytes(self) -> bytes:
        """The credential file's content: JSON ``{"format": "wmds-credential", "version": 1,
        "private_key": b64, "certificate": b64, "authority_public_key": b64}`` (standard
        base64 of the 32-byte seed, of `Certificate.to_bytes()`, of the 32-byte key)."""
        return _json_file(
            {
                "format": CREDENTIAL_FORMAT,
                "version": FORMAT_VERSION,
                "private_key": _b64(self.private_key.private_bytes_raw()),
                "certificate": _b64(self.certificate.to_bytes()),
                "authority_public_key": _b64(self.authority_public_key),
            }
        )

    @classmethod
    def from_bytes(cls, data: bytes) -> Credential:
        """The credential of a credential file's content (`to_bytes`), checked: the key
        matches the certificate and the certificate is signed by the authority named."""
        fields = _read_json_file(
            data,
            CREDENTIAL_MAX_BYTES,
            CREDENTIAL_FORMAT,
            ("private_key", "certificate", "authority_public_key"),
            "credential",
        )
        private_key = private_key_from_bytes(_unb64(fields["private_key"], "private_key"))
        certificate = Certificate.from_bytes(_unb64(fields["certificate"], "certificate"))
        authority = _unb64(fields["authority_public_key"], "authority_public_key")
        return cls(private_key, certificate, authority)


# -- values in the `team` topic ----------------------------------------------------------------


def certificate_value(certificate: Certificate) -> dict[str, Any]:
    """The value of ``/members/<member>/cert`` in `team`: ``{"cert": <certificate bytes>}``."""
    return {CERTIFICATE_FIELD: certificate.to_bytes()}


def certificate_from_value(value: object) -> Certificate:
    """The certificate in a `team` value made by `certificate_value` (not verified)."""
    return Certificate.from_bytes(_only_field(value, CERTIFICATE_FIELD, "certificate"))


def revocation_value(revocation: Revocation) -> dict[str, Any]:
    """The value of ``/members/<member>/revoked`` in `team`:
    ``{"revocation": <revocation bytes>}``."""
    return {REVOCATION_FIELD: revocation.to_bytes()}


def revocation_from_value(value: object) -> Revocation:
    """The revocation in a `team` value made by `revocation_value` (not verified)."""
    return Revocation.from_bytes(_only_field(value, REVOCATION_FIELD, "revocation"))


# -- helpers -----------------------------------------------------------------------------------


def _check_team(team: object) -> None:
    if not isinstance(team, str) or not _TEAM_ID_RE.fullmatch(team):
        raise AuthorityError(f"team id must be {2 * TEAM_ID_SIZE} lower-case hex digits")


def _check_name(name: object) -> None:
    if not isinstance(name, str) or not name:
        raise AuthorityError("name must be a non-empty string")
    if len(name) > NAME_MAX:
        raise AuthorityError(f"name {name[:20]!r}... is longer than {NAME_MAX} characters")
    if not name.isprintable():
        raise AuthorityError(f"name {name!r} holds characters that are not printable")


def _check_role(role: object) -> None:
    if not isinstance(role, str) or not _ROLE_RE.fullmatch(role):
        raise AuthorityError(
            f"role {str(role)[:20]!r} is not a short lower-case word (a-z, then a-z, 0-9,"
            f" '_' or '-', at most {ROLE_MAX})"
        )


def _check_int(value: object, low: int, high: int, what: str) -> None:
    if type(value) is not int or not low <= value <= high:
        raise AuthorityError(f"{what} must be an integer in {low}..{high}, not {value!r}")


def _check_bytes(value: object, size: int, what: str) -> None:
    if type(value) is not bytes:
        raise AuthorityError(f"{what} must be bytes, not {type(value).__name__}")
    if len(value) != size:
        raise AuthorityError(f"{what} must be {size} bytes, not {len(value)}")


def _unpack_array(data: object, limit: int, what: str, length: int) -> list[Any]:
    if not isinstance(data, bytes | bytearray | memoryview):
        raise AuthorityError(f"{what} must be bytes, not {type(data).__name__}")
    if len(data) > limit:
        raise AuthorityError(f"{what} of {len(data)} bytes is over the limit of {limit}")
    try:
        items = msgpack.unpackb(bytes(data), raw=False, strict_map_key=True)
    except Exception:  # whatever msgpack raises on malformed input: one clear line instead
        raise AuthorityError(f"{what} is not valid msgpack") from None
    if not isinstance(items, list) or not items:
        raise AuthorityError(f"{what} is not a msgpack array")
    if items[0] != FORMAT_VERSION or type(items[0]) is not int:
        raise AuthorityError(
            f"{what} has format version {repr(items[0])[:20]}; this version reads {FORMAT_VERSION}"
        )
    if len(items) != length:
        raise AuthorityError(f"{what} has {len(items)} fields, not {length}")
    return items


def _check_canonical(encoded: bytes, data: object, what: str) -> None:
    if encoded != bytes(data):  # type: ignore[arg-type]
        raise AuthorityError(f"{what} is not in its canonical encoding")


def _only_field(value: object, name: str, what: str) -> bytes:
    if not isinstance(value, Mapping) or set(value) != {name}:
        raise AuthorityError(f"a {what} value must be an object with the one field {name!r}")
    data = value[name]
    if not isinstance(data, bytes):
        raise AuthorityError(f"the {name!r} field of a {what} value must be bytes")
    return data


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


def _unb64(text: object, what: str) -> bytes:
    if not isinstance(text, str):
        raise AuthorityError(f"field {what!r} must be a base64 string")
    try:
        return base64.b64decode(text.encode("ascii"), validate=True)
    except (binascii.Error, UnicodeEncodeError):
        raise AuthorityError(f"field {what!r} is not valid base64") from None


def _json_file(fields: dict[str, Any]) -> bytes:
    return (json.dumps(fields, indent=2) + "\n").encode("ascii")


def _read_json_file(
    data: bytes, limit: int, format_name: str, names: tuple[str, ...], what: str
) -> dict[str, Any]:
    if len(data) > limit:
        raise AuthorityError(f"{what} file of {len(data)} bytes is over the limit of {limit}")
    try:
        fields = json.loads(bytes(data).decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError):
        raise AuthorityError(f"not a WMDS {what} file: it is not JSON") from None
    if not isinstance(fields, dict) or fields.get("format") != format_name:
        raise AuthorityError(f"not a WMDS {what} file: its format is not {format_name!r}")
    version = fields.get("version")
    if version != FORMAT_VERSION or type(version) is not int:
        raise AuthorityError(
            f"{what} file has format version {repr(version)[:20]}; this version reads"
            f" {FORMAT_VERSION}"
        )
    expected = {"format", "version", *names}
    if set(fields) != expected:
        odd = sorted(set(fields) ^ expected)
        raise AuthorityError(f"{what} file: fields {', '.join(map(repr, odd))} missing or unknown")
    return fields
