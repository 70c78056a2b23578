"""Tests of live nodes in Linux network namespaces (root only)."""
