"""`python -m wmds ...`: the `wmds` command (see `wmds.cli`)."""

from wmds.cli import main

raise SystemExit(main())
