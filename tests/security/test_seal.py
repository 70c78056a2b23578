"""TeamSealer and PlainSealer: round trips, wrong keys, forgeries, truncation, replays, layout."""

from __future__ import annotations

from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from wmds.security import (
    INSECURE_WARNING,
    MAX_OVERHEAD,
    MemoryNonceSource,
    NonceError,
    PlainSealer,
    SealError,
    TeamSealer,
    derive_subkey,
    key_id,
    status_line,
)
from wmds.security.seal import FIXED_OVERHEAD, FORMAT_TAG

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))


def sealer(node: str = "r1", key: bytes = KEY, start: int = 1, **kw: Any) -> TeamSealer:
    return TeamSealer(key, node, MemoryNonceSource(start), **kw)


def reason(opener: TeamSealer, datagram: bytes) -> str:
    with pytest.raises(SealError) as info:
        opener.open(datagram)
    assert str(info.value).startswith(info.value.reason + ": ")
    return info.value.reason


@given(st.binary(max_size=2000))
def test_round_trip_and_exact_overhead(plaintext: bytes) -> None:
    a, b = sealer("robot-1.a_b"), sealer("o1")
    datagram = a.seal(plaintext)
    assert len(datagram) == len(plaintext) + a.overhead
    assert a.overhead == FIXED_OVERHEAD + len("robot-1.a_b") == 30 + 11
    assert sealer("r" * 32).overhead == MAX_OVERHEAD == 62
    assert b.open(datagram) == plaintext
    if len(plaintext) >= 16:  # encrypted, not only authenticated
        assert datagram[a.overhead - 16 : -16] != plaintext


def test_layout_is_as_documented() -> None:
    a = sealer("r1", start=0x0102030405060708)
    datagram = a.seal(b"hello")
    assert datagram[0] == FORMAT_TAG == 0xA1
    assert datagram[1:5] == key_id(KEY)
    assert datagram[5] == 2 and datagram[6:8] == b"r1"
    assert datagram[8:16] == bytes.fromhex("0102030405060708")
    # The rest is ChaCha20-Poly1305 under the sender's subkey, the header as associated data.
    from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305

    aead = ChaCha20Poly1305(derive_subkey(KEY, "r1"))
    assert aead.decrypt(bytes(4) + datagram[8:16], datagram[16:], datagram[:16]) == b"hello"


def test_key_id_and_subkeys() -> None:
    assert key_id(KEY) != key_id(OTHER_KEY) and len(key_id(KEY)) == 4
    subkeys = {derive_subkey(KEY, n) for n in ("r1", "r2", "o1", "R1")}
    assert len(subkeys) == 4 and all(len(k) == 32 for k in subkeys)
    assert derive_subkey(KEY, "r1") != derive_subkey(OTHER_KEY, "r1")
    assert KEY not in subkeys
    with pytest.raises(ValueError, match="32 bytes"):
        key_id(b"short")


def test_same_counter_from_two_senders_gives_different_ciphertexts() -> None:
    a, b = sealer("r1"), sealer("r2")
    da, db = a.seal(b"same plaintext"), b.seal(b"same plaintext")
    assert da[8:16] == db[8:16]  # both used counter 1
    assert da[16:] != db[16:]  # but under different subkeys, so the nonce is never shared


def test_wrong_team_key_is_wrong_team_and_never_decrypted() -> None:
    datagram = sealer("r1").seal(b"secret")
    outsider = sealer("x1", key=OTHER_KEY)
    assert reason(outsider, datagram) == "wrong_team"
    assert outsider.replay_top("r1") == 0
    # And the team refuses what the outsider seals.
    assert reason(sealer("o1"), outsider.seal(b"forged record")) == "wrong_team"


def test_outsider_copying_our_key_id_is_bad_seal() -> None:
    outsider = sealer("r1", key=OTHER_KEY)
    datagram = bytearray(outsider.seal(b"forged"))
    datagram[1:5] = key_id(KEY)
    team = sealer("o1")
    assert reason(team, bytes(datagram)) == "bad_seal"
    assert team.replay_top("r1") == 0


@given(st.data())
def test_any_bit_flip_is_rejected_and_does_not_move_the_window(data: st.DataObject) -> None:
    a = sealer("robot-7", start=data.draw(st.integers(1, 2**64 - 2)))
    plaintext = data.draw(st.binary(max_size=64))
    datagram = a.seal(plaintext)
    position = data.draw(st.integers(0, len(datagram) - 1))
    bit = data.draw(st.integers(0, 7))
    forged = bytearray(datagram)
    forged[position] ^= 1 << bit
    b = sealer("o1")
    assert reason(b, bytes(forged)) in {"malformed", "bad_seal", "wrong_team", "replay"}
    assert b.replay_top("robot-7") == 0 and len(b._windows) == 0
    assert b.open(datagram) == plaintext  # the genuine one still gets in


@given(st.data())
def test_any_byte_replaced_is_rejected(data: st.DataObject) -> None:
    datagram = sealer("r1").seal(data.draw(st.binary(max_size=64)))
    position = data.draw(st.integers(0, len(datagram) - 1))
    value = data.draw(st.integers(0, 255).filter(lambda v: v != datagram[position]))
    forged = datagram[:position] + bytes([value]) + datagram[position + 1 :]
    with pytest.raises(SealError):
        sealer("o1").open(forged)


@given(st.binary(max_size=40), st.data())
def test_truncated_is_malformed(plaintext: bytes, data: st.DataObject) -> None:
    datagram = sealer("r1").seal(plaintext)
    minimum = len(datagram) - len(plaintext)  # header + AEAD tag
    cut = data.draw(st.integers(0, minimum - 1))
    assert reason(sealer("o1"), datagram[:cut]) == "malformed"


def test_truncated_ciphertext_is_bad_seal() -> None:
    datagram = sealer("r1").seal(b"0123456789")
    assert reason(sealer("o1"), datagram[:-1]) == "bad_seal"
    assert reason(sealer("o1"), datagram + b"\x00") == "bad_seal"


@pytest.mark.parametrize(
    ("datagram", "what"),
    [
        (b"", "too short"),
        (bytes([0x97, 1, 2, 3, 4, 5, 6]) + bytes(40), "--insecure"),  # a plaintext core message
        (bytes([0xA2]) + bytes(60), "format tag"),
        (bytes([0xA1]) + key_id(KEY) + bytes([0]) + bytes(40), "length 0"),
        (bytes([0xA1]) + key_id(KEY) + bytes([33]) + b"a" * 33 + bytes(30), "length 33"),
        (bytes([0xA1]) + key_id(KEY) + bytes([2]) + b"-x" + bytes(30), "not a valid node id"),
        (bytes([0xA1]) + key_id(KEY) + bytes([2]) + b"\xff1" + bytes(30), "not a valid node id"),
        (bytes([0xA1]) + key_id(KEY) + bytes([2]) + b"r1" + bytes(30), "counter 0"),
    ],
)
def test_malformed_headers_say_what_is_wrong(datagram: bytes, what: str) -> None:
    with pytest.raises(SealError, match=what) as info:
        sealer("o1").open(datagram)
    assert info.value.reason == "malformed"


def test_replayed_datagram_is_replay() -> None:
    a, b = sealer("r1"), sealer("o1")
    datagram = a.seal(b"once")
    assert b.open(datagram) == b"once"
    with pytest.raises(SealError, match="seen") as info:
        b.open(datagram)
    assert info.value.reason == "replay" and info.value.sender == "r1"


def test_window_accepts_out_of_order_within_it_and_rejects_too_old() -> None:
    a, b = sealer("r1"), sealer("o1", window=64)
    datagrams = [a.seal(bytes([i % 256])) for i in range(200)]  # counters 1..200
    assert b.open(datagrams[199]) == bytes([199])  # counter 200 first
    for i in range(198, 135, -1):  # counters 199 down to 137: inside the window of 64
        assert b.open(datagrams[i]) == bytes([i])
    assert reason(b, datagrams[135]) == "replay"  # counter 136 = 200 - 64: too old
    assert reason(b, datagrams[0]) == "replay"
    assert reason(b, datagrams[150]) == "replay"  # already accepted
    # Each sender has its own window: another sender's counters are independent.
    c = sealer("r2")
    assert b.open(c.seal(b"x")) == b"x"


def test_own_datagrams_of_an_earlier_run_are_replays() -> None:
    first_run = sealer("r1")
    old = first_run.seal(b"from the first run")
    second_run = sealer("r1", start=65537)  # restarted at the reserved mark
    assert reason(second_run, old) == "replay"
    assert second_run.open(second_run.seal(b"looped back")) == b"looped back"


def test_sender_windows_are_bounded() -> None:
    b = sealer("o1", max_senders=3)
    for n in range(5):
        b.open(sealer(f"n{n}").seal(b"x"))
    assert len(b._windows) == 3 and len(b._aeads) == 3
    assert "n0" not in b._windows and "n4" in b._windows


def test_forged_senders_are_not_cached() -> None:
    b = sealer("o1")
    for n in range(50):
        forged = bytearray(sealer(f"f{n}").seal(b"x"))
        forged[-1] ^= 1
        with pytest.raises(SealError):
            b.open(bytes(forged))
    assert len(b._aeads) == 0 and len(b._windows) == 0


def test_exhausted_counters_refuse_to_seal() -> None:
    a = sealer("r1", start=2**64 - 1)
    datagram = a.seal(b"last")
    assert datagram[8:16] == b"\xff" * 8
    with pytest.raises(NonceError, match="exhausted"):
        a.seal(b"one too many")
    assert sealer("o1").open(datagram) == b"last"


def test_bad_constructor_arguments() -> None:
    with pytest.raises(ValueError, match="32 bytes"):
        TeamSealer(b"x" * 31, "r1", MemoryNonceSource())
    with pytest.raises(ValueError, match="node id"):
        TeamSealer(KEY, "not valid!", MemoryNonceSource())
    with pytest.raises(ValueError, match="window"):
        TeamSealer(KEY, "r1", MemoryNonceSource(), window=0)


def test_plain_sealer_is_identity_and_loud() -> None:
    plain = PlainSealer()
    assert plain.insecure and plain.overhead == 0
    assert plain.seal(b"abc") == b"abc" and plain.open(b"abc") == b"abc"
    assert status_line(plain) == INSECURE_WARNING and "INSECURE" in status_line(plain)
    team = sealer("r1")
    assert not team.insecure
    assert key_id(KEY).hex() in status_line(team)
    # A team node receiving an insecure node's datagram drops it as malformed, with a hint.
    with pytest.raises(SealError, match="--insecure"):
        team.open(plain.seal(bytes([0x9B]) + bytes(60)))


def test_known_answer_of_docs_security_md() -> None:
    """The example of docs/security.md §2, so another implementation can check itself."""
    assert key_id(KEY).hex() == "2839ec72"
    assert derive_subkey(KEY, "r1").hex() == (
        "3d6044693585880083226139499d99f1c800ae8ab4f21dde1ff3a6750f31fcaf"
    )
    sealed = sealer("r1").seal(b"hello")
    assert sealed.hex() == (
        "a12839ec72027231000000000000000179362c0b242f4464005b22af6537c4d5001db1186e"
    )
    assert sealer("o1").open(sealed) == b"hello"
