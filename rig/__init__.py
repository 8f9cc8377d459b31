"""rig package (being built)."""
