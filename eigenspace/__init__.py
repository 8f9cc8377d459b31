"""eigenspace package (being built)."""
