"""World Model Data Store (WMDS): a peer-to-peer replicated key-value store for robot teams."""

__version__ = "0.1.0"
