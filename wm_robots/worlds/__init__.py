"""Ground-truth world files shipped with the package (``building.json``: the default building)."""
