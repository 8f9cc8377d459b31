"""A module and a function never share a name in app.experiments (STYLE.md 16)."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import app.experiments as ex


def test_no_module_shares_a_name_with_a_public_function():
    modules = {m.name for m in pkgutil.iter_modules(ex.__path__)}
    assert {"learning", "positioning", "tracking", "snapshots"} <= modules
    for name in ex.__all__:
        assert name not in modules, f"app.experiments.{name} is a module and a public name"
    # the engine functions stay functions after their modules are imported
    for mod in ("learning", "positioning", "tracking", "snapshots"):
        importlib.import_module(f"app.experiments.{mod}")
    for fn in ("learn", "position", "track", "snapshot"):
        assert inspect.isfunction(getattr(ex, fn)), fn
    assert inspect.ismodule(ex.learning) and ex.learning.learn is ex.learn
