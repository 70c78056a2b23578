"""Simulated robots of the team (the mapping robot and the surveillance robot), each a separate
process with its own WMDS node, talking to people only through the world model."""
