"""`wm-console`: the terminal console of the team's people (operator, commander, analyst)."""
