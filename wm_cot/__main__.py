"""``python -m wm_cot``: the `wm-cot` command."""

import sys

from wm_cot.cli import main

sys.exit(main())
