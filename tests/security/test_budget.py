"""Cheap drops: forged datagrams cost a bounded amount of cryptography, teammates none extra.

`FailureBudget` is tested with an injected clock; `TeamSealer` with floods of forged datagrams
(a copied key id, a new sender id each) interleaved with a teammate's.
"""

from __future__ import annotations

import os
from collections import Counter

import pytest
from hypothesis import given
from hypothesis import strategies as st

from wmds.security import FailureBudget, MemoryNonceSource, SealError, TeamSealer, derive_subkey
from wmds.security.seal import FORMAT_TAG, _SubkeyDeriver

KEY = bytes(range(32))
FLOODER = ("10.0.0.66", 40000)


def sealer(node: str, **kw: object) -> TeamSealer:
    return TeamSealer(KEY, node, MemoryNonceSource(), **kw)  # type: ignore[arg-type]


def forged(n: int, key_id: bytes) -> bytes:
    """What an outsider can make: our key id (copied from the air), a new sender id."""
    sender = f"forger-{n}".encode()
    header = bytes([FORMAT_TAG]) + key_id + bytes([len(sender)]) + sender + (1).to_bytes(8, "big")
    return header + os.urandom(60)


def outcome(opener: TeamSealer, datagram: bytes, source: object, now: float) -> str:
    try:
        opener.open(datagram, source, now)
    except SealError as exc:
        return exc.reason
    return "ok"


# -- the budget ------------------------------------------------------------------------------


def test_a_source_gets_its_burst_then_its_rate() -> None:
    budget = FailureBudget(source_burst=3, source_rate=2.0, total_burst=100, total_rate=100)
    for _ in range(3):
        assert budget.allows("a", 0.0)
        budget.charge("a", 0.0)
    assert not budget.allows("a", 0.0) and not budget.allows("a", 0.49)
    assert budget.allows("a", 0.5)  # one token back after 1/rate s
    budget.charge("a", 0.5)
    assert not budget.allows("a", 0.5)
    assert budget.allows("b", 0.5)  # another source has its own bucket
    assert budget.allows("a", 10.0)
    for _ in range(3):
        budget.charge("a", 10.0)
    assert not budget.allows("a", 10.0)  # refilled to the burst, not beyond
    assert budget.throttled == 4


def test_all_sources_together_have_a_budget_too() -> None:
    budget = FailureBudget(source_burst=3, source_rate=1.0, total_burst=5, total_rate=10.0)
    for source in ("a", "a", "a", "b", "b"):
        budget.charge(source, 0.0)
    assert not budget.allows("c", 0.0)  # spoofed new addresses do not escape
    assert budget.allows("c", 0.1) and not budget.allows("a", 0.1)
    budget.charge("c", 0.1)
    assert not budget.allows("d", 0.1)


def test_the_source_table_is_bounded_and_forgets_the_oldest() -> None:
    budget = FailureBudget(source_burst=1, source_rate=0.0, total_burst=10**6, max_sources=4)
    for n in range(100):
        budget.charge(n, 0.0)
    assert len(budget) == 4
    assert not budget.allows(99, 0.0) and budget.allows(0, 0.0)  # 0 was forgotten


def test_a_clock_going_backwards_refills_nothing() -> None:
    budget = FailureBudget(source_burst=1, source_rate=1.0)
    budget.charge("a", 5.0)
    assert not budget.allows("a", 1.0)
    assert budget.allows("a", 6.0)


def test_bad_budget_arguments() -> None:
    with pytest.raises(ValueError):
        FailureBudget(source_burst=0)
    with pytest.raises(ValueError):
        FailureBudget(total_rate=-1)


# -- the sealer ------------------------------------------------------------------------------


@given(st.text("abcdefghijklmnopqrstuvwxyz0123456789-._", min_size=1, max_size=32))
def test_the_cheaper_derivation_gives_the_hkdf_subkeys(sender: str) -> None:
    for key in (KEY, bytes(range(100, 132))):
        assert _SubkeyDeriver(key)(sender.encode()) == derive_subkey(key, sender)


def test_a_flooding_source_is_throttled_and_teammates_are_still_accepted() -> None:
    b = sealer("o1")
    known = sealer("r1")
    assert b.open(known.seal(b"hello"), ("10.0.0.1", 47070), 0.0) == b"hello"
    outcomes: Counter[str] = Counter()
    accepted = 0
    now = 0.0
    for n in range(10_000):
        now = n * 0.001  # 1000 forged datagrams a second for 10 s
        outcomes[outcome(b, forged(n, b.key_id), FLOODER, now)] += 1
        if n % 100 == 0:  # the teammate, interleaved with the flood
            accepted += outcome(b, known.seal(b"w"), ("10.0.0.1", 47070), now) == "ok"
        if n == 5000:  # a teammate heard for the first time, from its own address
            newcomer = sealer("r2")
            assert outcome(b, newcomer.seal(b"hi"), ("10.0.0.2", 47070), now) == "ok"
    assert accepted == 100
    budget = b.budget
    assert outcomes["bad_seal"] <= budget.source_burst + budget.source_rate * now + 1
    assert outcomes["throttled"] >= 9_000 and budget.throttled == outcomes["throttled"]
    assert set(outcomes) == {"bad_seal", "throttled"}


def test_caches_stay_bounded_under_100k_distinct_sender_ids() -> None:
    """100k forgeries, each from a new sender id and a new (spoofed) address: the budget's
    table and the sealer's caches stay bounded, and teammates' subkeys stay cached (their
    datagrams are decrypted at once, never throttled)."""
    b = sealer("o1", max_senders=64)
    teammates = [sealer(f"t{n}") for n in range(8)]
    for n, teammate in enumerate(teammates):
        b.open(teammate.seal(b"x"), (f"10.0.1.{n}", 47070), 0.0)
    outcomes: Counter[str] = Counter()
    for n in range(100_000):
        source = (f"10.{n >> 16 & 255}.{n >> 8 & 255}.{n & 255}", 1024 + n % 60000)
        outcomes[outcome(b, forged(n, b.key_id), source, n * 1e-5)] += 1
        if n % 10_000 == 0:
            for teammate in teammates:
                assert outcome(b, teammate.seal(b"x"), ("10.0.1.1", 1), n * 1e-5) == "ok"
    assert len(b.budget) <= b.budget.max_sources
    assert set(b._aeads) == {t.sender_id for t in teammates}
    assert len(b._windows) == len(teammates)
    assert outcomes["bad_seal"] <= b.budget.total_burst + b.budget.total_rate * 1.0 + 1
    assert outcomes["throttled"] >= 99_000


def test_without_the_time_there_is_no_budget_and_the_caches_stay_bounded() -> None:
    b = sealer("o1", max_senders=16)
    for n in range(2000):
        with pytest.raises(SealError, match="bad_seal"):
            b.open(forged(n, b.key_id))
    assert len(b._aeads) == 0 and len(b._windows) == 0 and len(b.budget) == 0
    for n in range(100):  # genuine senders: the least recently heard are forgotten
        b.open(sealer(f"n{n}").seal(b"x"))
    assert len(b._aeads) == 16 and "n99" in b._aeads and "n0" not in b._aeads


def test_forgeries_under_a_teammates_id_cost_a_decryption_and_are_charged() -> None:
    b = sealer("o1")
    known = sealer("r1")
    b.open(known.seal(b"x"), ("10.0.0.1", 1), 0.0)
    fake = bytearray(known.seal(b"y"))
    fake[-1] ^= 1
    for n in range(b.budget.source_burst + 5):
        fake[8:16] = (1000 + n).to_bytes(8, "big")  # a fresh counter each time
        assert outcome(b, bytes(fake), FLOODER, 0.0) == "bad_seal"  # cached: never throttled
    assert not b.budget.allows(FLOODER, 0.0)  # charged: its uncached senders now throttled
    assert outcome(b, forged(1, b.key_id), FLOODER, 0.0) == "throttled"
    assert outcome(b, known.seal(b"z"), FLOODER, 0.0) == "ok"  # even from a spoofed address
