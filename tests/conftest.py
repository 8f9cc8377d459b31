"""Shared pytest configuration."""

import os

import pytest
from hypothesis import settings

os.environ.setdefault("MPLBACKEND", "Agg")

# The machine is small and shared (2 cores): wall-clock deadlines per example
# would make property tests flaky without testing anything about correctness.
# On CI the examples are derandomised so that a landing is reproducible.
settings.register_profile("default", deadline=None)
settings.register_profile("ci", deadline=None, derandomize=True)
settings.load_profile("ci" if os.environ.get("CI") else "default")


@pytest.fixture
def app(tmp_path):
    """A real viewer (viser server on a free loopback port) on a tiny pcb set-up, loaded;
    its files folder is ``tmp_path / "files"``."""
    from app.gui.app import App, GuiOptions
    from app.gui.browser import free_port

    small = GuiOptions(
        scene="pcb",
        grid=5,
        window_px=32,
        dims=4,
        workers=1,
        trials=4,
        view_hz=30.0,
        files_dir=str(tmp_path / "files"),
    )
    a = App(small, port=free_port())
    try:
        assert a.wait_idle(60), "the default scene never loaded"
        yield a
    finally:
        a.stop()
