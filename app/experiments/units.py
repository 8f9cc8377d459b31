"""Parsing of quantities with units from the command line and TOML files.

Every API of the project works in metres, radians and seconds; the command
line and JSON reports speak millimetres and degrees.  This module turns user
strings such as ``10mm``, ``1.5cm``, ``3deg``, ``5cm/s``, ``10s`` or ``30Hz``
into SI floats, with one clear :class:`ValueError` when the input is wrong.

Bare numbers follow the README convention: metres for lengths, degrees for
angles, seconds for durations, hertz for rates, metres per second for speeds.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from typing import Literal

__all__ = [
    "Quantity",
    "parse_angle_rad",
    "parse_dof_values",
    "parse_duration_s",
    "parse_int_list",
    "parse_length_m",
    "parse_rate_hz",
    "parse_speed_m_s",
]

Quantity = Literal["length", "angle", "duration", "rate", "speed", "angular_speed"]

# unit -> factor to SI (m, rad, s, Hz, m/s, rad/s)
_UNITS: dict[Quantity, dict[str, float]] = {
    "length": {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6, "µm": 1e-6},
    "angle": {"deg": math.pi / 180.0, "rad": 1.0, "°": math.pi / 180.0},
    "duration": {"s": 1.0, "ms": 1e-3, "min": 60.0},
    "rate": {"hz": 1.0, "khz": 1e3},
    "speed": {"m/s": 1.0, "cm/s": 1e-2, "mm/s": 1e-3},
    "angular_speed": {"deg/s": math.pi / 180.0, "rad/s": 1.0},
}
# factor applied to a bare number
_BARE: dict[Quantity, float] = {
    "length": 1.0,
    "angle": math.pi / 180.0,
    "duration": 1.0,
    "rate": 1.0,
    "speed": 1.0,
    "angular_speed": math.pi / 180.0,
}
_NUMBER = re.compile(r"^\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*([^\d\s].*?)?\s*$")


def parse_quantity(text: str | float | int, kind: Quantity) -> float:
    """Parse ``text`` as a ``kind`` quantity and return it in SI units.

    Parameters
    ----------
    text : str or float
        ``"10mm"``, ``"1.5 cm"``, ``"3deg"``, ``"5cm/s"``, ``"30Hz"``; a bare
        number (or a float) is taken in metres / degrees / seconds / hertz /
        metres per second / degrees per second depending on ``kind``.
    kind : {"length", "angle", "duration", "rate", "speed", "angular_speed"}

    Returns
    -------
    float
        Metres, radians, seconds, hertz, m/s or rad/s.

    Raises
    ------
    ValueError
        Unparseable text, a unit of another kind, or a non-finite value.
    """
    if isinstance(text, bool):
        raise ValueError(f"expected a {kind}, got {text!r}")
    if isinstance(text, int | float):
        value = float(text) * _BARE[kind]
    else:
        m = _NUMBER.match(str(text))
        if m is None:
            raise ValueError(
                f"cannot read {text!r} as a {kind.replace('_', ' ')} "
                f"(expected a number with an optional unit: {', '.join(_UNITS[kind])})"
            )
        number, unit = float(m.group(1)), (m.group(2) or "").strip()
        if not unit:
            value = number * _BARE[kind]
        else:
            table = _UNITS[kind]
            key = unit if unit in table else unit.lower()
            if key not in table:
                raise ValueError(
                    f"unknown unit {unit!r} in {text!r} for a {kind.replace('_', ' ')} "
                    f"(use one of: {', '.join(table)})"
                )
            value = number * table[key]
    if not math.isfinite(value):
        raise ValueError(f"{text!r} is not a finite {kind}")
    return value


def parse_length_m(text: str | float) -> float:
    """Length in metres from ``"10mm"``, ``"1.5cm"``, ``"0.01m"`` or bare metres."""
    return parse_quantity(text, "length")


def parse_angle_rad(text: str | float) -> float:
    """Angle in radians from ``"3deg"``, ``"0.05rad"`` or bare degrees."""
    return parse_quantity(text, "angle")


def parse_duration_s(text: str | float) -> float:
    """Duration in seconds from ``"10s"``, ``"500ms"``, ``"2min"`` or bare seconds."""
    return parse_quantity(text, "duration")


def parse_rate_hz(text: str | float) -> float:
    """Rate in hertz from ``"30Hz"`` or a bare number."""
    return parse_quantity(text, "rate")


def parse_speed_m_s(text: str | float) -> float:
    """Speed in m/s from ``"5cm/s"``, ``"50mm/s"`` or bare m/s."""
    return parse_quantity(text, "speed")


def parse_dof_values(text: str | Sequence[str | float], dofs: Sequence[str]) -> tuple[float, ...]:
    """Parse a comma list of per-DOF quantities: lengths for x/y/z, angles for theta/rx/ry/rz.

    Parameters
    ----------
    text : str or sequence
        ``"10mm,10mm,10deg"`` or ``["10mm", "10mm", "10deg"]``; one entry per DOF,
        or a single entry broadcast to all translational DOFs (angles must be given).
    dofs : sequence of str
        DOF names, each one of ``x``, ``y``, ``z``, ``theta``, ``rx``, ``ry``, ``rz``.

    Returns
    -------
    tuple of float
        Metres for translations, radians for the angles, in ``dofs`` order.
    """
    parts = [p.strip() for p in text.split(",")] if isinstance(text, str) else list(text)
    parts = [p for p in parts if p != ""]
    if len(parts) == 1 and len(dofs) > 1 and all(d in ("x", "y", "z") for d in dofs):
        parts = parts * len(dofs)
    if len(parts) != len(dofs):
        raise ValueError(
            f"expected {len(dofs)} comma-separated values for dofs {','.join(dofs)}, "
            f"got {len(parts)}: {text!r}"
        )
    out = []
    for dof, p in zip(dofs, parts, strict=True):
        if dof in ("theta", "rx", "ry", "rz"):
            out.append(parse_angle_rad(p))
        elif dof in ("x", "y", "z"):
            out.append(parse_length_m(p))
        else:
            raise ValueError(f"unknown dof {dof!r} (use x, y, z, theta, rx, ry, rz)")
    return tuple(out)


def parse_int_list(text: str | Sequence[int], n: int, *, name: str) -> tuple[int, ...]:
    """Parse ``"21,21"`` (or a single ``"21"`` broadcast to ``n``) into ``n`` ints."""
    if isinstance(text, str):
        parts = [p.strip() for p in text.split(",") if p.strip()]
        try:
            values = [int(p) for p in parts]
        except ValueError:
            raise ValueError(f"{name} must be integers separated by commas, got {text!r}") from None
    elif isinstance(text, int):
        values = [text]
    else:
        values = [int(v) for v in text]
    if len(values) == 1 and n > 1:
        values = values * n
    if len(values) != n:
        raise ValueError(f"{name} needs {n} values (one per dof), got {len(values)}: {text!r}")
    return tuple(values)
