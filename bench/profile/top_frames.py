"""The top frames of a `py-spy record --format raw` profile: self and total samples per function.

``python bench/profile/top_frames.py FILE [--top N] [--rate HZ] [--under NAME]`` prints a table
per file: the functions that most samples were in (self) and under (total), with their share of
all samples and the seconds that stands for at the sampling rate. ``--under NAME`` keeps only
the stacks that pass through a function whose name contains NAME (e.g. ``_on_readable``).
"""

from __future__ import annotations

import argparse
import re
import sys
from collections import Counter
from pathlib import Path

# a raw frame is "function (path:line)"; the line is left out so a function is counted once
FRAME = re.compile(r"^(?P<func>.*?) \((?P<path>[^()]*?)(?::\d+)?\)$")


def short(frame: str) -> str:
    match = FRAME.match(frame)
    if match is None:
        return frame
    path = match["path"]
    for marker in ("/site-packages/", "/work/main/", "/lib/python3.11/"):
        if marker in path:
            path = path.split(marker, 1)[1]
            break
    return f"{path}:{match['func']}"


def read_stacks(path: Path) -> Counter[tuple[str, ...]]:
    stacks: Counter[tuple[str, ...]] = Counter()
    for line in path.read_text().splitlines():
        stack, _, count = line.rpartition(" ")
        if not stack or not count.isdigit():
            continue  # not a stack line: dropped
        stacks[tuple(short(f) for f in stack.split(";"))] += int(count)
    return stacks


def tables(
    stacks: Counter[tuple[str, ...]], under: str | None
) -> tuple[int, Counter[str], Counter[str]]:
    total = 0
    own: Counter[str] = Counter()
    inclusive: Counter[str] = Counter()
    for stack, count in stacks.items():
        if under is not None and not any(under in frame for frame in stack):
            continue
        total += count
        own[stack[-1]] += count
        for frame in set(stack):
            inclusive[frame] += count
    return total, own, inclusive


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="+", type=Path)
    parser.add_argument("--top", type=int, default=20)
    parser.add_argument("--rate", type=float, default=500.0, help="py-spy's --rate (Hz)")
    parser.add_argument("--under", help="only stacks through a function containing this")
    args = parser.parse_args(argv)
    for path in args.files:
        try:
            stacks = read_stacks(path)
        except OSError as exc:
            print(f"{path}: {exc.strerror or exc}", file=sys.stderr)
            return 1
        total, own, inclusive = tables(stacks, args.under)
        print(f"== {path.name}: {total} samples ({total / args.rate:.2f} s at {args.rate:.0f} Hz)")
        if not total:
            continue
        for title, counts in (("self", own), ("total", inclusive)):
            print(f"-- {title}")
            for frame, count in counts.most_common(args.top):
                print(f"{100 * count / total:6.1f}% {count / args.rate:7.3f} s  {frame}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
