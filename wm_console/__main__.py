"""``python -m wm_console``: the `wm-console` command."""

from __future__ import annotations

import sys

from wm_console.cli import main

if __name__ == "__main__":
    sys.exit(main())
