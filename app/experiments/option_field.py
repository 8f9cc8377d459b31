"""The declaration of a user option on a config field: ``option(default, help, ...)``.

A config field declared with :func:`option` is a user option: its TOML key in
``eigenservo run`` scripts, its command-line flag, its reader (type check or
unit parser) and its row in ``docs/options.md`` all come from this one
declaration (:mod:`app.experiments.options` derives them).  This module is a
leaf (it imports only :mod:`.units`) so that :mod:`.config` can use it.

How to add an option
--------------------
1. Add one field to the config dataclass in ``app/experiments/config.py``::

       lead_s: float = option(0.0, "extra prediction horizon", key="lead", unit="duration")

   ``key`` is the TOML key and the flag (``--lead``; underscores become
   dashes); it defaults to the field name.  ``unit`` picks the parser of
   :mod:`.units` (``"20ms"``); without it the field's annotation is checked
   (int, float, bool, str, a ``Literal``, optionally ``| None``).
2. Validate the value in the config's ``__post_init__`` (``_check``).
3. Run ``python -m app.experiments.options --write docs/options.md``.
The command's argparse flags and the script reader pick the option up with no
further change; a bool becomes ``--key/--no-key``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from .units import Quantity

__all__ = ["OPTION", "Fields", "Option", "Switch", "option"]

OPTION = "option"  # the key of the Option in a dataclass field's metadata


class Fields(dict[str, Any]):
    """What a custom reader returns when one user value sets several fields."""


@dataclass(frozen=True)
class Switch:
    """An extra on-only flag (and TOML boolean) that sets the field to ``value``."""

    key: str
    value: Any
    help: str


@dataclass(frozen=True)
class Option:
    """How a config field is exposed to the user (see :func:`option`)."""

    help: str
    key: str | None = None
    unit: Quantity | None = None
    read: Callable[[Any, Mapping[str, Any]], Any] | None = None
    metavar: str | None = None
    default_text: str | None = None
    switches: tuple[Switch, ...] = ()
    value_text: str | None = None


def option(
    default: Any,
    help: str,
    *,
    key: str | None = None,
    unit: Quantity | None = None,
    read: Callable[[Any, Mapping[str, Any]], Any] | None = None,
    metavar: str | None = None,
    default_text: str | None = None,
    switches: tuple[Switch, ...] = (),
    value_text: str | None = None,
    repr: bool = True,
) -> Any:
    """A dataclass field that is also a user option.

    Parameters
    ----------
    default : object
        The field's default (immutable).
    help : str
        One line for ``--help`` and the docs table.
    key : str, optional
        TOML key; the flag is ``--`` + key with dashes.  Default: the field name.
    unit : {"length", "angle", "duration", "rate", "speed", "angular_speed"}, optional
        Read with :func:`app.experiments.units.parse_quantity` (``"10mm"``, ``"5cm/s"``).
    read : callable, optional
        ``read(value, context) -> field value`` (or :class:`Fields`) for values
        with their own syntax; ``context`` maps field names to the values
        read so far over the defaults (e.g. ``dofs`` for a per-DOF range).
        Raise ``ValueError`` on bad input.
    metavar, default_text, value_text : str, optional
        The flag's metavar, the default as the user writes it (when it is not
        the field's default, e.g. "the scene's"), and the value's syntax in the
        docs table (default: derived from the annotation or unit).
    switches : tuple of Switch
        Extra on-only flags, e.g. ``--closed-loop`` for ``mode="closed_loop"``.
    """
    spec = Option(
        help=help, key=key, unit=unit, read=read, metavar=metavar, default_text=default_text,
        switches=switches, value_text=value_text,
    )  # fmt: skip
    return field(default=default, metadata={OPTION: spec}, repr=repr)
