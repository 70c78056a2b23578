"""Team authority objects: certificates, revocations, credentials, authority keys, team values.

Round trips; tamper detection (a changed field, any flipped bit of an encoding, a signature of
another authority); malformed input always an `AuthorityError` with one line, never another
exception.
"""

from __future__ import annotations

import base64
import dataclasses
import hashlib
import json
from typing import Any

import msgpack
import pytest
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from hypothesis import given
from hypothesis import strategies as st

from wmds.core.ids import check_value
from wmds.security import (
    AuthorityError,
    Certificate,
    Credential,
    Revocation,
    TeamAuthority,
    certificate_from_value,
    certificate_key,
    certificate_value,
    origin_member,
    parse_member_key,
    revocation_from_value,
    revocation_key,
    revocation_value,
    team_id,
    verify_signature,
)
from wmds.security.authority import (
    CERTIFICATE_DOMAIN,
    CERTIFICATE_MAX_BYTES,
    CUT_MAX,
    REVOCATION_DOMAIN,
    REVOCATION_MAX_BYTES,
    allowed_by_all,
    check_member_id,
    public_key_of,
)

AUTHORITY = TeamAuthority(Ed25519PrivateKey.from_private_bytes(bytes(range(32))))
OTHER = TeamAuthority(Ed25519PrivateKey.from_private_bytes(bytes(range(1, 33))))
MEMBER_KEY = Ed25519PrivateKey.from_private_bytes(bytes(range(2, 34)))
MEMBER = "operator-1-a1b2c3"


def cert(authority: TeamAuthority = AUTHORITY, **fields: Any) -> Certificate:
    args: dict[str, Any] = {
        "member": MEMBER,
        "name": "operator-1",
        "role": "operator",
        "public_key": public_key_of(MEMBER_KEY),
        "robot": "mapper-d4e5f6",
        "serial": 7,
        "issued_ms": 1_700_000_000_000,
    }
    args.update(fields)
    return authority.issue(
        args.pop("member"), args.pop("name"), args.pop("role"), args.pop("public_key"), **args
    )


def revocation(authority: TeamAuthority = AUTHORITY, **fields: Any) -> Revocation:
    cut = fields.pop("cut", {MEMBER: 120, f"{MEMBER}.2": 0, f"{MEMBER}.1": 35})
    member = fields.pop("member", MEMBER)
    args: dict[str, Any] = {"serial": 9, "issued_ms": 1_700_000_000_001, **fields}
    return authority.revoke(member, cut, **args)


def one_line(exc: pytest.ExceptionInfo[BaseException]) -> str:
    text = str(exc.value)
    assert text and "\n" not in text
    return text


def flipped(value: Any) -> Any:
    """`value` with one bit changed (a field of a certificate or a revocation)."""
    if isinstance(value, bytes):
        return bytes([value[0] ^ 1]) + value[1:]
    if isinstance(value, int):
        return value ^ 1
    if isinstance(value, str):
        # Same character class, so the field stays well formed: only the signature can tell.
        swap = {"a": "b", "b": "a", "0": "1", "1": "0"}
        for index, char in enumerate(value):
            if char in swap:
                return value[:index] + swap[char] + value[index + 1 :]
        return value[:-1] + ("x" if value[-1] != "x" else "y")
    raise AssertionError(type(value))


# -- ids and keys ------------------------------------------------------------------------------


def test_team_id_is_the_first_8_bytes_of_sha256_of_the_authority_key() -> None:
    expected = hashlib.sha256(AUTHORITY.public_key).digest()[:8].hex()
    assert AUTHORITY.team_id == team_id(AUTHORITY.public_key) == expected
    assert len(expected) == 16 and OTHER.team_id != expected
    with pytest.raises(AuthorityError, match="32 bytes"):
        team_id(b"short")


@pytest.mark.parametrize("member", ["mapper-a1b2c3", "a", "x.y-z_1", "n1.beta"])
def test_member_ids_are_node_ids(member: str) -> None:
    assert check_member_id(member) == member
    assert origin_member(member) == member
    assert origin_member(f"{member}.3") == member
    assert origin_member(f"{member}.12") == member


@pytest.mark.parametrize(
    "member", ["", "-a", "a b", "x" * 33, "mapper.3", "a.0", "tak-1a2b", 7, None]
)
def test_bad_member_ids(member: object) -> None:
    with pytest.raises(AuthorityError) as exc:
        check_member_id(member)
    one_line(exc)


def test_origin_member_strips_one_epoch_only() -> None:
    assert origin_member("a.1.2") == "a.1"  # not a member id: no certificate can name it
    assert origin_member(".3") == ".3"
    assert origin_member("a.") == "a."
    assert origin_member("a.x") == "a.x"


def test_team_keys() -> None:
    assert certificate_key(MEMBER) == f"/members/{MEMBER}/cert"
    assert revocation_key(MEMBER) == f"/members/{MEMBER}/revoked"
    assert parse_member_key(certificate_key(MEMBER)) == (MEMBER, "cert")
    assert parse_member_key(revocation_key(MEMBER)) == (MEMBER, "revoked")
    for key in (
        "/members",
        f"/members/{MEMBER}",
        f"/members/{MEMBER}/info",
        f"/members/{MEMBER}/cert/x",
        f"/nodes/{MEMBER}/cert",
        "/members/a.3/cert",
        f"members/{MEMBER}/cert",
    ):
        assert parse_member_key(key) is None, key
    with pytest.raises(AuthorityError):
        certificate_key("bad id")


def test_verify_signature() -> None:
    signature = MEMBER_KEY.sign(b"payload")
    public = public_key_of(MEMBER_KEY)
    assert len(signature) == 64
    assert verify_signature(public, b"payload", signature)
    assert verify_signature(public, bytearray(b"payload"), signature)
    assert not verify_signature(public, b"payloaD", signature)
    assert not verify_signature(public, b"payload", flipped(signature))
    assert not verify_signature(AUTHORITY.public_key, b"payload", signature)
    assert not verify_signature(public[:31], b"payload", signature)
    assert not verify_signature(public, b"payload", signature[:63])
    assert not verify_signature(bytes(32), b"payload", signature)
    assert not verify_signature("key", b"payload", signature)  # type: ignore[arg-type]
    assert not verify_signature(public, "payload", signature)  # type: ignore[arg-type]


# -- certificates ------------------------------------------------------------------------------


def test_certificate_round_trip_and_verify() -> None:
    made = cert()
    data = made.to_bytes()
    assert len(data) <= CERTIFICATE_MAX_BYTES
    back = Certificate.from_bytes(data)
    assert back == made and back.to_bytes() == data
    assert back.verify(AUTHORITY.public_key)
    assert not back.verify(OTHER.public_key)
    assert back.signed_bytes().startswith(CERTIFICATE_DOMAIN)
    assert back.team == AUTHORITY.team_id and back.robot == "mapper-d4e5f6"
    assert Certificate.from_bytes(bytearray(data)) == made
    assert Certificate.from_bytes(memoryview(data)) == made


def test_the_largest_certificate_fits_its_bound() -> None:
    big = cert(name="\U0001f600" * 64, member="m" * 32, robot="r" * 32, role="r" * 16)
    big = dataclasses.replace(big, serial=2**63 - 1, issued_ms=2**63 - 1)
    assert len(big.to_bytes()) <= CERTIFICATE_MAX_BYTES
    assert Certificate.from_bytes(big.to_bytes()) == big


@pytest.mark.parametrize(
    "field", ["team", "member", "name", "role", "robot", "public_key", "serial", "issued_ms"]
)
def test_a_changed_certificate_field_fails_verification(field: str) -> None:
    made = cert()
    changed = dataclasses.replace(made, **{field: flipped(getattr(made, field))})
    assert changed != made
    assert not changed.verify(AUTHORITY.public_key)
    assert not Certificate.from_bytes(changed.to_bytes()).verify(AUTHORITY.public_key)


def test_a_flipped_signature_bit_fails_verification() -> None:
    made = cert()
    for bit in range(0, 512, 7):
        signature = bytearray(made.signature)
        signature[bit // 8] ^= 1 << (bit % 8)
        assert not dataclasses.replace(made, signature=bytes(signature)).verify(
            AUTHORITY.public_key
        )


def test_every_flipped_bit_of_an_encoded_certificate_is_caught() -> None:
    data = cert().to_bytes()
    for bit in range(8 * len(data)):
        broken = bytearray(data)
        broken[bit // 8] ^= 1 << (bit % 8)
        try:
            decoded = Certificate.from_bytes(bytes(broken))
        except AuthorityError as exc:
            assert "\n" not in str(exc)
            continue
        assert not decoded.verify(AUTHORITY.public_key), bit


def test_a_certificate_of_another_authority_fails() -> None:
    theirs = cert(OTHER)
    assert theirs.verify(OTHER.public_key) and not theirs.verify(AUTHORITY.public_key)
    # Their signature under our team id: still not ours.
    relabelled = dataclasses.replace(theirs, team=AUTHORITY.team_id)
    assert not relabelled.verify(AUTHORITY.public_key)
    # Our signature, presented as another team's: refused for the team id.
    ours = cert()
    assert not dataclasses.replace(ours, team=OTHER.team_id).verify(AUTHORITY.public_key)
    assert not ours.verify(b"x" * 31) and not ours.verify("key")  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("fields", "fragment"),
    [
        ({"member": "a b"}, "member id"),
        ({"member": "mapper.3"}, "epoch"),
        ({"name": ""}, "non-empty"),
        ({"name": "x" * 65}, "longer than 64"),
        ({"name": "tab\there"}, "printable"),
        ({"role": "Operator"}, "lower-case word"),
        ({"role": "r" * 17}, "lower-case word"),
        ({"role": ""}, "lower-case word"),
        ({"robot": "bad robot"}, "robot"),
        ({"public_key": b"x" * 31}, "32 bytes"),
        ({"public_key": "x" * 32}, "must be bytes"),
        ({"serial": -1}, "serial"),
        ({"serial": True}, "serial"),
        ({"issued_ms": 2**63}, "issued_ms"),
        ({"issued_ms": 1.5}, "issued_ms"),
    ],
)
def test_bad_certificate_fields(fields: dict[str, Any], fragment: str) -> None:
    with pytest.raises(AuthorityError) as exc:
        cert(**fields)
    assert fragment in one_line(exc)


def test_bad_certificate_team_and_signature() -> None:
    made = cert()
    for team in ("", "ABCDEF0123456789", "0" * 15, 7):
        with pytest.raises(AuthorityError, match="team id"):
            dataclasses.replace(made, team=team)
    with pytest.raises(AuthorityError, match="signature must be 64 bytes"):
        dataclasses.replace(made, signature=b"x")


def _raw_certificate(**changes: Any) -> list[Any]:
    made = cert()
    items = msgpack.unpackb(made.to_bytes())
    names = ["version", "team", "member", "name", "role", "robot", "public_key", "serial"]
    names += ["issued_ms", "signature"]
    for name, value in changes.items():
        items[names.index(name)] = value
    return items


@pytest.mark.parametrize(
    ("data", "fragment"),
    [
        (b"", "not valid msgpack"),
        (b"\xc1", "not valid msgpack"),
        (msgpack.packb({"a": 1}), "not a msgpack array"),
        (msgpack.packb([]), "not a msgpack array"),
        (msgpack.packb([2, 1, 2]), "format version 2"),
        (msgpack.packb(["1"]), "format version '1'"),
        (msgpack.packb([True]), "format version True"),
        (msgpack.packb([1, 2, 3]), "3 fields, not 10"),
        (msgpack.packb(_raw_certificate(public_key="x" * 32)), "must be bytes"),
        (msgpack.packb(_raw_certificate(serial=[1])), "serial"),
        (msgpack.packb(_raw_certificate(name=b"bytes")), "name"),
        (msgpack.packb(_raw_certificate(), use_bin_type=False), "not valid msgpack"),
        (b"\xdc\x00\x0a" + msgpack.packb(_raw_certificate())[1:], "canonical"),
        (cert().to_bytes() + b"\x00", "not valid msgpack"),
        (b"\x9a" + b"\xff" * 600, "over the limit of 512"),
        ("text", "must be bytes"),
    ],
)
def test_malformed_certificates(data: Any, fragment: str) -> None:
    with pytest.raises(AuthorityError) as exc:
        Certificate.from_bytes(data)
    assert fragment in one_line(exc)


def test_a_non_canonical_integer_is_refused() -> None:
    data = cert().to_bytes()
    items = msgpack.unpackb(data)
    assert items[7] == 7  # serial: one byte in msgpack (a positive fixint)
    index = data.index(b"\x07" + msgpack.packb(items[8]))
    wide = data[:index] + b"\xcf" + (7).to_bytes(8, "big") + data[index + 1 :]
    assert msgpack.unpackb(wide) == items
    with pytest.raises(AuthorityError, match="canonical"):
        Certificate.from_bytes(wide)


def test_every_truncation_of_a_certificate_is_refused() -> None:
    data = cert().to_bytes()
    for size in range(len(data)):
        with pytest.raises(AuthorityError):
            Certificate.from_bytes(data[:size])


@given(st.binary(max_size=600))
def test_random_bytes_are_never_a_traceback(data: bytes) -> None:
    for parse in (Certificate.from_bytes, Revocation.from_bytes, Credential.from_bytes):
        try:
            parse(data)
        except AuthorityError as exc:
            assert str(exc) and "\n" not in str(exc)


# -- revocations -------------------------------------------------------------------------------


def test_revocation_round_trip_and_verify() -> None:
    made = revocation()
    data = made.to_bytes()
    back = Revocation.from_bytes(data)
    assert back == made and back.to_bytes() == data
    assert hash(back) == hash(made) and len({back, made}) == 1
    assert back.verify(AUTHORITY.public_key) and not back.verify(OTHER.public_key)
    assert back.signed_bytes().startswith(REVOCATION_DOMAIN)
    assert list(back.cut) == sorted(back.cut)  # kept sorted, whatever order it was given in
    assert dict(back.cut) == {MEMBER: 120, f"{MEMBER}.1": 35, f"{MEMBER}.2": 0}
    with pytest.raises(TypeError):
        back.cut[MEMBER] = 10**6  # type: ignore[index]


def test_revocation_allows_only_what_the_cut_keeps() -> None:
    made = revocation()
    assert made.allows(MEMBER, 1) and made.allows(MEMBER, 120)
    assert not made.allows(MEMBER, 121)
    assert made.allows(f"{MEMBER}.1", 35) and not made.allows(f"{MEMBER}.1", 36)
    assert not made.allows(f"{MEMBER}.2", 1)  # counter 0: nothing valid
    assert not made.allows(f"{MEMBER}.3", 1)  # an origin not in the cut: nothing valid
    assert not made.allows(f"{MEMBER}.30", 1)
    assert made.allows("mapper-d4e5f6", 10**9)  # another member's: not concerned
    assert made.allows(f"{MEMBER}x", 10**9)
    nothing = revocation(cut={MEMBER: 0})
    assert not nothing.allows(MEMBER, 1) and not nothing.allows(f"{MEMBER}.1", 1)
    empty = revocation(cut={})
    assert not empty.allows(MEMBER, 1) and empty.allows("other", 1)


def test_revocations_combine_to_the_strictest() -> None:
    first = revocation(cut={MEMBER: 100, f"{MEMBER}.1": 50})
    second = revocation(cut={MEMBER: 80}, serial=10)
    both = [first, second]
    assert allowed_by_all(both, MEMBER, 80) and not allowed_by_all(both, MEMBER, 81)
    assert not allowed_by_all(both, f"{MEMBER}.1", 1)  # the second keeps nothing of epoch 1
    assert allowed_by_all(both[::-1], MEMBER, 80) and allowed_by_all([], MEMBER, 10**6)


@pytest.mark.parametrize("field", ["team", "member", "serial", "issued_ms", "signature"])
def test_a_changed_revocation_field_fails_verification(field: str) -> None:
    made = revocation()
    if field == "member":  # the cut must name the member's origins: change both
        other = flipped(MEMBER)
        changed = dataclasses.replace(
            made,
            member=other,
            cut={origin.replace(MEMBER, other): counter for origin, counter in made.cut.items()},
        )
    else:
        changed = dataclasses.replace(made, **{field: flipped(getattr(made, field))})
    assert changed != made and not changed.verify(AUTHORITY.public_key)


def test_a_changed_cut_fails_verification() -> None:
    made = revocation()
    for cut in (
        {**made.cut, MEMBER: 121},
        {**made.cut, f"{MEMBER}.3": 1},
        {k: v for k, v in made.cut.items() if k != f"{MEMBER}.2"},
    ):
        assert not dataclasses.replace(made, cut=cut).verify(AUTHORITY.public_key)


def test_every_flipped_bit_of_an_encoded_revocation_is_caught() -> None:
    data = revocation().to_bytes()
    for bit in range(8 * len(data)):
        broken = bytearray(data)
        broken[bit // 8] ^= 1 << (bit % 8)
        try:
            decoded = Revocation.from_bytes(bytes(broken))
        except AuthorityError:
            continue
        assert not decoded.verify(AUTHORITY.public_key), bit


def test_a_revocation_of_another_authority_fails() -> None:
    theirs = revocation(OTHER)
    assert theirs.verify(OTHER.public_key) and not theirs.verify(AUTHORITY.public_key)
    assert not dataclasses.replace(theirs, team=AUTHORITY.team_id).verify(AUTHORITY.public_key)


@pytest.mark.parametrize(
    ("cut", "fragment"),
    [
        ({"mapper-d4e5f6": 1}, "not an origin of member"),
        ({f"{MEMBER}.x": 1}, "not an origin of member"),
        ({f"{MEMBER}.1.2": 1}, "not an origin of member"),
        ({"bad origin": 1}, "cut: node id"),
        ({MEMBER: -1}, "cut counter"),
        ({MEMBER: 2**63}, "cut counter"),
        ({MEMBER: "1"}, "cut counter"),
        ({f"{MEMBER}.{n}": 1 for n in range(CUT_MAX + 1)}, f"over {CUT_MAX}"),
        ([(MEMBER, 1)], "mapping"),
    ],
)
def test_bad_cuts(cut: Any, fragment: str) -> None:
    with pytest.raises(AuthorityError) as exc:
        revocation(cut=cut)
    assert fragment in one_line(exc)


def test_the_largest_revocation_fits_its_bound() -> None:
    member = "m" * 32
    cut = {f"{member}.{2**30 - 1 - n}": 2**63 - 1 for n in range(CUT_MAX - 1)}
    made = revocation(member=member, cut={**cut, member: 2**63 - 1})
    assert len(made.to_bytes()) <= REVOCATION_MAX_BYTES
    assert Revocation.from_bytes(made.to_bytes()) == made


def _raw_revocation(cut: Any) -> bytes:
    items = msgpack.unpackb(revocation().to_bytes())
    items[3] = cut
    return msgpack.packb(items)


@pytest.mark.parametrize(
    ("data", "fragment"),
    [
        (msgpack.packb([1, 2]), "2 fields, not 7"),
        (_raw_revocation({MEMBER: 1}), "not a list of [origin, counter]"),
        (_raw_revocation([[MEMBER]]), "not a list of [origin, counter]"),
        (_raw_revocation([[1, 2]]), "not a list of [origin, counter]"),
        (_raw_revocation([[f"{MEMBER}.1", 1], [MEMBER, 2]]), "canonical"),  # unsorted
        (_raw_revocation([[MEMBER, 1], [MEMBER, 2]]), "canonical"),  # an origin twice
        (b"\x97" + b"\xff" * REVOCATION_MAX_BYTES, "over the limit"),
    ],
)
def test_malformed_revocations(data: bytes, fragment: str) -> None:
    with pytest.raises(AuthorityError) as exc:
        Revocation.from_bytes(data)
    assert fragment in one_line(exc)


# -- credentials and authority key files -------------------------------------------------------


def credential() -> Credential:
    return Credential(MEMBER_KEY, cert(), AUTHORITY.public_key)


def test_credential_signs_what_its_certificate_names() -> None:
    made = credential()
    signature = made.sign(b"a record")
    assert len(signature) == 64
    assert verify_signature(made.certificate.public_key, b"a record", signature)
    assert not verify_signature(made.certificate.public_key, b"another record", signature)
    assert (made.member, made.name, made.role, made.robot, made.team) == (
        MEMBER,
        "operator-1",
        "operator",
        "mapper-d4e5f6",
        AUTHORITY.team_id,
    )
    assert made.public_key == public_key_of(MEMBER_KEY)


def test_credential_file_round_trip() -> None:
    made = credential()
    data = made.to_bytes()
    fields = json.loads(data)
    assert fields["format"] == "wmds-credential" and fields["version"] == 1
    back = Credential.from_bytes(data)
    assert back.certificate == made.certificate
    assert back.authority_public_key == AUTHORITY.public_key
    assert verify_signature(made.public_key, b"x", back.sign(b"x"))
    assert back.to_bytes() == data
    assert "private_key" not in repr(back) and "Ed25519PrivateKey" not in repr(back)


def _credential_file(**changes: Any) -> bytes:
    fields = json.loads(credential().to_bytes())
    fields.update(changes)
    for name, value in changes.items():
        if value is None:
            del fields[name]
    return json.dumps(fields).encode()


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode()


@pytest.mark.parametrize(
    ("data", "fragment"),
    [
        (b"not json", "not JSON"),
        (b"\xff\xfe", "not JSON"),
        (b"[]", "its format is not 'wmds-credential'"),
        (_credential_file(format="wmds-team-authority"), "format is not"),
        (_credential_file(version=2), "format version 2"),
        (_credential_file(version="1"), "format version '1'"),
        (_credential_file(extra=1), "'extra' missing or unknown"),
        (_credential_file(certificate=None), "'certificate' missing or unknown"),
        (_credential_file(private_key="***"), "not valid base64"),
        (_credential_file(private_key=7), "base64 string"),
        (_credential_file(private_key=_b64(b"x" * 31)), "32 bytes"),
        (_credential_file(certificate=_b64(b"\x93\x01\x02\x03")), "certificate"),
        (_credential_file(authority_public_key=_b64(b"x" * 33)), "32 bytes"),
        (
            _credential_file(private_key=_b64(bytes(range(5, 37)))),
            "private key does not match its certificate",
        ),
        (
            _credential_file(authority_public_key=_b64(OTHER.public_key)),
            "not signed by the authority it names",
        ),
        (
            _credential_file(certificate=_b64(cert(OTHER).to_bytes())),
            "not signed by the authority it names",
        ),
        (b" " * 5000, "over the limit"),
    ],
)
def test_malformed_credentials(data: bytes, fragment: str) -> None:
    with pytest.raises(AuthorityError) as exc:
        Credential.from_bytes(data)
    assert fragment in one_line(exc)


def test_authority_key_file_round_trip() -> None:
    data = AUTHORITY.to_bytes()
    fields = json.loads(data)
    assert fields["format"] == "wmds-team-authority" and fields["team"] == AUTHORITY.team_id
    back = TeamAuthority.from_bytes(data)
    assert back.public_key == AUTHORITY.public_key
    assert cert(back).verify(AUTHORITY.public_key)
    fields["team"] = OTHER.team_id
    with pytest.raises(AuthorityError, match="is not its key's"):
        TeamAuthority.from_bytes(json.dumps(fields).encode())
    with pytest.raises(AuthorityError, match="format is not 'wmds-team-authority'"):
        TeamAuthority.from_bytes(credential().to_bytes())
    assert TeamAuthority.generate().team_id != AUTHORITY.team_id


# -- values in the team topic ------------------------------------------------------------------


def test_team_values_round_trip() -> None:
    made, revoked = cert(), revocation()
    value = certificate_value(made)
    assert check_value(value) == {"cert": made.to_bytes()}
    assert certificate_from_value(value) == made
    value = revocation_value(revoked)
    assert check_value(value) == {"revocation": revoked.to_bytes()}
    assert revocation_from_value(value) == revoked


@pytest.mark.parametrize(
    "value",
    [
        None,
        [],
        {},
        {"cert": "text"},
        {"cert": b"x", "extra": 1},
        {"revocation": b"x"},
        {"cert": b"\x93"},
    ],
)
def test_bad_certificate_values(value: Any) -> None:
    with pytest.raises(AuthorityError) as exc:
        certificate_from_value(value)
    one_line(exc)


def test_bad_revocation_values() -> None:
    with pytest.raises(AuthorityError, match="the one field 'revocation'"):
        revocation_from_value(certificate_value(cert()))
    with pytest.raises(AuthorityError, match="revocation"):
        revocation_from_value({"revocation": cert().to_bytes()})


@given(st.binary(max_size=300), st.integers(0, 63), st.integers(1, 255))
def test_the_check_agrees_with_openssl_on_our_signatures_and_tampered_ones(
    payload: bytes, where: int, flip: int
) -> None:
    """`verify_signature` runs on libsodium (PyNaCl, faster) while members sign with
    `cryptography` (OpenSSL): both must give the same verdicts."""
    key = Ed25519PrivateKey.generate()
    public = key.public_key()
    raw = public.public_bytes_raw()
    signature = key.sign(payload)
    assert verify_signature(raw, payload, signature)
    tampered = bytearray(signature)
    tampered[where] ^= flip
    try:
        public.verify(bytes(tampered), payload)
        openssl = True
    except InvalidSignature:
        openssl = False
    assert verify_signature(raw, payload, bytes(tampered)) is openssl
    assert not verify_signature(raw, payload + b"x", signature)


@given(st.binary(max_size=300))
def test_a_credential_signs_as_openssl_would(payload: bytes) -> None:
    """Members sign with libsodium: Ed25519 is deterministic, so the signature is the very
    one `cryptography` (OpenSSL) makes with the same key."""
    assert credential().sign(payload) == MEMBER_KEY.sign(payload)
