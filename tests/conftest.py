"""Shared pytest configuration."""

import os

from hypothesis import settings

os.environ.setdefault("MPLBACKEND", "Agg")

# The machine is small and shared (2 cores): wall-clock deadlines per example
# would make property tests flaky without testing anything about correctness.
# On CI the examples are derandomised so that a landing is reproducible.
settings.register_profile("default", deadline=None)
settings.register_profile("ci", deadline=None, derandomize=True)
settings.load_profile("ci" if os.environ.get("CI") else "default")
