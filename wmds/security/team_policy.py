"""`TeamPolicy`: the record policy of a team that has an authority (`wmds.core.policy`).

Every node of such a team checks every record by itself, whoever relayed it: its writer is the
member of its dot's origin (`origin_member`), known by a certificate the authority signed, and
its signature must be that member's over the record (`wmds.core.codec.signing_bytes`).
Certificates and revocations travel in the ``team`` topic (``/members/<id>/cert``,
``/members/<id>/revoked``) and verify themselves against the authority's public key, so a node
learns a new member, or a revocation, from any peer. What a member may write (its role, its
own keys, the robot it commands) is the team's `Rules`, given by the caller (the ontology's,
`wmds.services.rules`): this module knows no ontology.

Verdicts, in order: a record without a signature is rejected (``unsigned``); a certificate or
revocation is checked on its own (``bad_certificate``, ``bad_revocation``); a record whose
writer has no certificate here yet is held (``unknown_writer``); one beyond its writer's
revocation cut is refused (``revoked``); a signature that does not verify is refused
(``bad_signature``); a write the rules do not allow is refused (``unauthorized``). Each depends
only on the record and the certificates and revocations held, never on the order of arrival.

A revocation that arrives after some of the records it refuses withdraws them (`withdrawn`):
the replica looks at the stored records of the revoked member's origins only, and removes
those beyond the cut, so that every node ends without them whichever arrived first.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from wmds.core.codec import signing_bytes
from wmds.core.policy import ACCEPTED, Judgement, Verdict, Withdrawal
from wmds.core.record import Record
from wmds.security.authority import (
    AuthorityError,
    Certificate,
    Credential,
    Revocation,
    allowed_by_all,
    certificate_from_value,
    origin_member,
    parse_member_key,
    revocation_from_value,
    team_id,
    verify_signature,
)

TEAM_TOPIC = "team"


@dataclass(frozen=True, slots=True)
class Member:
    """A member as its certificate names it: the verified writer of a record."""

    id: str
    name: str
    role: str
    robot: str = ""  # for an operator, the member id of the robot it commands

    @classmethod
    def of(cls, certificate: Certificate) -> Member:
        return cls(certificate.member, certificate.name, certificate.role, certificate.robot)


Rules = Callable[[Member, str, str, object], str | None]
"""(writer, topic, key, value or None for a delete) -> why it may not write it, or None."""


def _reject(reason: str) -> Judgement:
    return Judgement(Verdict.REJECT, reason)


HOLD_UNKNOWN = Judgement(Verdict.HOLD, "unknown_writer")


class TeamPolicy:
    """``TeamPolicy(authority_public_key, rules=team_rules, me=credential)``."""

    def __init__(
        self,
        authority_public_key: bytes,
        *,
        rules: Rules | None = None,
        me: Credential | None = None,
    ) -> None:
        self.authority = authority_public_key
        self.team = team_id(authority_public_key)
        self.rules = rules
        self.me = me
        self._members: dict[str, Certificate] = {}
        self._revocations: dict[str, set[Revocation]] = {}
        if me is not None:
            if me.certificate.team != self.team or not me.certificate.verify(self.authority):
                raise AuthorityError("the credential was not issued by this team's authority")
            self._members[me.member] = me.certificate

    # -- what it knows ---------------------------------------------------------------------

    def member(self, origin: str) -> Member | None:
        """The verified member writing under `origin` (None while its certificate is not
        held)."""
        certificate = self._members.get(origin_member(origin))
        return None if certificate is None else Member.of(certificate)

    def members(self) -> list[Member]:
        return [Member.of(c) for _, c in sorted(self._members.items())]

    def revoked(self, member: str) -> bool:
        return bool(self._revocations.get(member))

    # -- the core's seam -------------------------------------------------------------------

    def judge(self, record: Record) -> Judgement:
        if record.signature is None:
            return _reject("unsigned")
        if record.topic == TEAM_TOPIC:
            named = parse_member_key(record.key)
            if named is not None:
                return self._judge_team_record(record, *named)
        writer = origin_member(record.dot.node)
        certificate = self._members.get(writer)
        if certificate is None:
            return HOLD_UNKNOWN
        return self._judge_written(record, certificate)

    def learn(self, record: Record) -> bool:
        if record.topic != TEAM_TOPIC or record.value is None:
            return False
        named = parse_member_key(record.key)
        if named is None:
            return False
        member, kind = named
        try:
            if kind == "cert":
                certificate = certificate_from_value(record.value)
                if certificate.member != member or not certificate.verify(self.authority):
                    return False
                known = self._members.get(member)
                if known is not None and known.serial >= certificate.serial:
                    return False
                self._members[member] = certificate
                return True
            revocation = revocation_from_value(record.value)
        except AuthorityError:
            return False
        if revocation.member != member or not revocation.verify(self.authority):
            return False
        held = self._revocations.setdefault(member, set())
        if revocation in held:
            return False
        held.add(revocation)
        return True

    def withdrawn(self, record: Record) -> Withdrawal | None:
        """After `learn(record)` returned True: for a revocation, the stored records of its
        member that the policy refuses now (beyond the cut of any revocation of the member,
        or under an origin no cut names); None for a certificate, which refuses nothing."""
        named = parse_member_key(record.key) if record.topic == TEAM_TOPIC else None
        if named is None or named[1] != "revoked" or named[0] not in self._revocations:
            return None
        member = named[0]

        def origins(origin: str) -> bool:
            return origin_member(origin) == member

        def refuses(stored: Record) -> str | None:
            if allowed_by_all(self._revocations[member], stored.dot.node, stored.dot.counter):
                return None  # within every cut: the revocation changes nothing for it
            judgement = self.judge(stored)  # as a node that knew the revocation first
            if judgement.verdict is Verdict.REJECT:
                return judgement.reason or "revoked"
            return None  # its certificate, a revocation it relayed: they stay valid

        return Withdrawal(origins, refuses)

    def refuse_write(self, topic: str, key: str, value: object) -> str | None:
        """Why this node's own member may not write `value` at `key` (None: it may)."""
        if self.me is None:
            return "this node has no member credential: none of its writes would be taken"
        if self.revoked(self.me.member):
            return (
                f"member {self.me.name} ({self.me.member}) is revoked: the team refuses its writes"
            )
        named = parse_member_key(key) if topic == TEAM_TOPIC else None
        if named is not None:  # its own certificate; any revocation the authority signed
            if named[1] == "cert" and named[0] != self.me.member:
                return f"{topic} {key}: only {named[0]} publishes its own certificate"
            return None
        if self.rules is None:
            return None
        return self.rules(Member.of(self.me.certificate), topic, key, value)

    # -- verdicts ----------------------------------------------------------------------------

    def _judge_written(self, record: Record, certificate: Certificate) -> Judgement:
        revocations = self._revocations.get(certificate.member)
        if revocations and not allowed_by_all(revocations, record.dot.node, record.dot.counter):
            return _reject("revoked")
        if not _signed_by(certificate, record):
            return _reject("bad_signature")
        if self.rules is not None:
            why = self.rules(Member.of(certificate), record.topic, record.key, record.value)
            if why is not None:
                return _reject("unauthorized")
        return ACCEPTED

    def _judge_team_record(self, record: Record, member: str, kind: str) -> Judgement:
        """A certificate is its own member's to publish (checked with the key it names); a
        revocation any member may relay. Both must verify against the authority."""
        if record.value is None:
            return _reject("unauthorized")  # neither is ever deleted
        writer = origin_member(record.dot.node)
        try:
            if kind == "cert":
                certificate = certificate_from_value(record.value)
                if certificate.member != member or not certificate.verify(self.authority):
                    return _reject("bad_certificate")
                if writer != member:
                    return _reject("unauthorized")
                # Not cut by a revocation: the member's earlier writes need it to be read.
                if not _signed_by(certificate, record):
                    return _reject("bad_signature")
                return ACCEPTED
            revocation = revocation_from_value(record.value)
        except AuthorityError:
            return _reject("bad_certificate" if kind == "cert" else "bad_revocation")
        if revocation.member != member or not revocation.verify(self.authority):
            return _reject("bad_revocation")
        if record.context.total():
            # A revocation supersedes nothing (`wmds team publish` writes it so): every one
            # published stays a sibling, so no relay can hide a tighter cut from late nodes.
            return _reject("unauthorized")
        writer_certificate = self._members.get(writer)
        if writer_certificate is None:
            return HOLD_UNKNOWN
        if not _signed_by(writer_certificate, record):
            return _reject("bad_signature")
        return ACCEPTED


def _signed_by(certificate: Certificate, record: Record) -> bool:
    signature = record.signature or b""
    return verify_signature(certificate.public_key, signing_bytes(record), signature)
