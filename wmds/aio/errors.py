"""Errors of the live node layer: each says what is wrong with the setup and what to change."""

from __future__ import annotations

from wmds.core.errors import WmdsError


class NodeError(WmdsError):
    """A node cannot start or run as configured (data directory, node state, options)."""


class SocketSetupError(NodeError, OSError):
    """A socket cannot be set up: an address that is not local, a port in use, a group that
    cannot be joined. The message names the address and option involved."""
