"""Shared by the live benchmarks (bench_live, bench_scale): nodes on a private group, stats."""

from __future__ import annotations

import argparse
import random
from pathlib import Path
from typing import Any

IFACE = "127.0.0.1"


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    index = min(len(ordered) - 1, max(0, round(q / 100 * (len(ordered) - 1))))
    return ordered[index]


def private_group() -> tuple[str, int]:
    """A multicast group and port of this run's own, so parallel runs never cross."""
    return f"239.255.{random.randrange(256)}.{random.randrange(1, 255)}", 40000 + random.randrange(
        20000
    )


def make_node(args: argparse.Namespace, name: str, data_dir: Path) -> Any:
    """A Node on 127.0.0.1 and `args.group`/`args.port`, sealed with `args.team_key` if set."""
    from wmds.aio import Node, NodeConfig

    sealer: Any = None
    if args.team_key:
        from wmds.security import make_sealer, resolve_team_key

        resolved = resolve_team_key(args.team_key, False)

        def sealer(node_id: str, path: Path) -> Any:
            return make_sealer(resolved, node_id, path)

    config = NodeConfig(
        name=name,
        data_dir=data_dir,
        iface=IFACE,
        group=args.group,
        port=args.port,
        sealer=sealer,
        beacon_interval=1.0,
        synchronous="NORMAL" if getattr(args, "sync", "full") == "normal" else "FULL",
    )
    return Node(config)
