"""Live-node fixtures for the console tests (the same as tests/aio: a private group per test)."""

from tests.aio.conftest import make_node, net

__all__ = ["make_node", "net"]
