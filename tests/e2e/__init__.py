"""End-to-end tests: the seed's CONOP with six real processes (robots and headless consoles)."""
