"""Fixtures of the gateway tests: the live node fixtures of `tests.aio` (a private multicast
group and port per test, started nodes stopped at teardown)."""

from __future__ import annotations

from tests.aio.conftest import make_node, net

__all__ = ["make_node", "net"]
