"""`python -m wm_robots mapper|surveyor ...`: the `wm-robot` command (see `wm_robots.cli`)."""

from __future__ import annotations

import sys

from wm_robots.cli import main

if __name__ == "__main__":
    sys.exit(main())
