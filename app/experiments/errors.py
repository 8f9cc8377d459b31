"""Exceptions of the experiment layer.

They subclass ``ValueError`` so that the command line reports them as bad
input (one line, exit status 2) and the GUI can show them in a notification.
"""

from __future__ import annotations

__all__ = ["ConfigError", "ExperimentError", "LearnabilityError", "ModelMismatch"]


class ExperimentError(ValueError):
    """Base class: an experiment cannot run with the given input."""


class ConfigError(ExperimentError):
    """A config field is invalid (names the field, the value and what is allowed)."""


class ModelMismatch(ExperimentError):
    """A model file does not match the scene, window or DOFs it is used with."""


class LearnabilityError(ExperimentError):
    """The learning images cannot tell a DOF apart (says why and what to do)."""
