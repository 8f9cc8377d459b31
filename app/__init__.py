"""app package (being built)."""
