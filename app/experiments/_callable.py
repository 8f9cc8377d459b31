"""Modules that are also their main function (``learn``, ``position``, ``track``, ``snapshot``).

``app.experiments.learn`` is both a module (``from app.experiments.learn import
acquire_images``; ``from app.experiments import learn as L; L.fit_images``) and
the function of the same name (``ex.learn(config)``).  Without this, which of
the two ``ex.learn`` meant would depend on whether the submodule had already
been imported.
"""

from __future__ import annotations

import sys
import types
from collections.abc import Callable
from typing import Any


class CallableModule(types.ModuleType):
    """A module whose call runs its ``__call_target__``."""

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self.__dict__["__call_target__"](*args, **kwargs)


def make_module_callable(name: str, fn: Callable[..., Any]) -> None:
    """Make module ``name`` callable as ``fn``."""
    mod = sys.modules[name]
    mod.__dict__["__call_target__"] = fn
    mod.__class__ = CallableModule
