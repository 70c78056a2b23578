"""Errors raised by the replication core; every message says what was wrong and what is allowed."""

from __future__ import annotations


class WmdsError(Exception):
    """Base of every error the WMDS raises on purpose."""


class ValidationError(WmdsError, ValueError):
    """A node id, topic, key or value does not have the required form."""


class ContextError(ValidationError):
    """A write's causal context cannot be one a read returned (it names writes never made)."""


class LimitError(ValidationError):
    """A value or message is larger than a configured limit."""


class UnauthorizedError(WmdsError):
    """The node's own member may not make this write (the team's rules say why)."""


class NotSubscribedError(WmdsError):
    """A local operation names a topic this replica does not subscribe to."""


class DecodeError(WmdsError):
    """A datagram could not be decoded; `reason` is the counter it is dropped under."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail
