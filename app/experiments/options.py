"""User options (command-line flags, TOML keys, docs) derived from the config dataclasses.

The frozen configs of :mod:`.config` are the one declaration of every option:
a field declared with :func:`~app.experiments.option_field.option` carries its
TOML key, help, unit and reader in its metadata.  From it this module derives

- the argparse flags of ``eigenservo learn / position / track / snapshot``
  (:func:`add_options`, :func:`options_from_args`);
- the reader of user values, shared by the command line and the TOML steps of
  ``eigenservo run`` (:func:`read_options`): each value is type-checked or
  unit-parsed, a TOML ``noise = "false"`` is an error naming the key, an
  unknown key is an error listing the known ones;
- the docs table ``docs/options.md`` (:func:`render_docs`;
  ``python -m app.experiments.options --write docs/options.md``, and a test
  checks that the committed file matches).

How to add an option: one field in the config dataclass, e.g.
``lead_s: float = option(0.0, "extra prediction horizon", key="lead",
unit="duration")``, validated in ``__post_init__``; then regenerate
``docs/options.md`` (the recipe in full: :mod:`.option_field`).

Why hand-written and not tyro or simple-parsing: both build argparse from a
dataclass, but (1) the flags and TOML keys are short user names (``--range``,
``--window``, ``--no-noise``) while the fields carry units (``half_range``,
``window_px``), so every field would need a rename annotation anyway;
(2) values are unit strings whose meaning depends on other options (``--range
10mm,10mm,10deg`` is per DOF of ``--dofs``) and on the scene's defaults; (3)
neither reads TOML steps with the same names and checks; (4) tyro brings rich,
typeguard and docstring parsing for what is ~250 lines here.  The metadata
approach keeps the dataclass the single source with stdlib argparse.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

from .config import (
    CameraConfig,
    InsertConfig,
    LearnConfig,
    PositionConfig,
    RecordedConfig,
    SnapshotConfig,
    TrackConfig,
)
from .errors import ConfigError
from .option_field import OPTION, Fields, Option
from .units import parse_quantity

__all__ = [
    "OptionSpec",
    "add_options",
    "options_from_args",
    "options_of",
    "parse_insert",
    "parse_learn",
    "parse_position",
    "parse_snapshot",
    "parse_track",
    "read_options",
    "render_docs",
]

Source = Literal["toml", "cli"]


@dataclass(frozen=True)
class OptionSpec:
    """One resolved user option of a config class."""

    field: str  # the config field it sets
    key: str  # TOML key (and argparse dest)
    option: Option
    annotation: Any  # the field's resolved type
    default: Any  # the field's default

    @property
    def flag(self) -> str:
        return "--" + self.key.replace("_", "-")

    @property
    def is_bool(self) -> bool:
        return _strip_none(self.annotation)[0] is bool and self.option.read is None


def _strip_none(tp: Any) -> tuple[Any, bool]:
    """(type without ``| None``, whether None was allowed)."""
    if get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return tp, False


@cache
def options_of(cls: type) -> tuple[OptionSpec, ...]:
    """The user options of config class ``cls``, in field order."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        opt = f.metadata.get(OPTION)
        if opt is None:
            continue
        spec = OptionSpec(f.name, opt.key or f.name, opt, hints[f.name], f.default)
        base, _ = _strip_none(spec.annotation)
        if opt.read is None and opt.unit is None and base not in (int, float, bool, str):
            if get_origin(base) is not Literal:
                raise TypeError(f"{cls.__name__}.{f.name}: option of type {base} needs read=")
        out.append(spec)
    return tuple(out)


def _choices(spec: OptionSpec) -> tuple[str, ...] | None:
    base, _ = _strip_none(spec.annotation)
    if get_origin(base) is Literal:
        return tuple(str(a) for a in get_args(base))
    return None


def _read_value(spec: OptionSpec, value: Any, context: Mapping[str, Any], label: str) -> Any:
    """One user value (a CLI string or a TOML value) -> the field's value."""
    opt = spec.option

    def bad(allowed: str) -> ConfigError:
        return ConfigError(f"{label}={value!r} is invalid: {allowed}")

    try:
        if opt.read is not None:
            return opt.read(value, context)
        if opt.unit is not None:
            if isinstance(value, bool) or not isinstance(value, str | int | float):
                raise bad(f"a {opt.unit.replace('_', ' ')} such as {_unit_example(opt.unit)}")
            return parse_quantity(value, opt.unit)
    except ConfigError:
        raise
    except ValueError as exc:
        raise ConfigError(f"{label}: {exc}") from None
    base, _ = _strip_none(spec.annotation)
    choices = _choices(spec)
    if choices is not None:
        if not isinstance(value, str) or value.replace("-", "_") not in choices:
            raise bad(f"one of {', '.join(choices)}")
        return value.replace("-", "_")
    if base is bool:
        # a TOML/CLI switch must be a real bool: bool("false") would be True
        if not isinstance(value, bool):
            raise bad("true or false")
        return value
    if base is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, str):
            try:
                return int(value.strip())
            except ValueError:
                pass
        raise bad("an integer")
    if base is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, str):
            try:
                v = float(value.strip())
            except ValueError:
                pass
            else:
                if math.isfinite(v):
                    return v
        raise bad("a number")
    if base is str:
        if not isinstance(value, str):
            raise bad("a string")
        return value
    raise TypeError(f"no reader for {spec.field}: {spec.annotation}")  # caught in options_of


def read_options(
    cls: type,
    opts: Mapping[str, Any],
    *,
    context: Mapping[str, Any] | None = None,
    source: Source = "toml",
) -> dict[str, Any]:
    """Read user options (TOML keys / argparse dests) into keyword arguments of ``cls``.

    Parameters
    ----------
    cls : type
        A config dataclass with :func:`option` fields.
    opts : mapping
        Key -> value; None values are "not given" and skipped.
    context : mapping, optional
        Field values that stand for the defaults while reading (e.g. the
        scene's ``dofs`` for a per-DOF ``range``).
    source : {"toml", "cli"}
        Names keys in errors as TOML keys or as ``--flags``.

    Returns
    -------
    dict
        Field name -> value, only for the options given.

    Raises
    ------
    ConfigError
        An unknown key, or a value of the wrong type or syntax (one line, naming the key).
    """
    specs = options_of(cls)
    known = {s.key for s in specs} | {w.key for s in specs for w in s.option.switches}
    unknown = sorted(k for k in opts if k not in known)
    if unknown:
        what = cls.__name__.removesuffix("Config").lower()
        raise ConfigError(
            f"unknown {what} option(s): {', '.join(unknown)} (known: {', '.join(sorted(known))})"
        )

    def label(key: str) -> str:
        return "--" + key.replace("_", "-") if source == "cli" else key

    ctx = dict(context or {})
    out: dict[str, Any] = {}
    for s in specs:
        given: dict[str, Any] = {}
        if opts.get(s.key) is not None:
            v = _read_value(s, opts[s.key], ctx, label(s.key))
            given = dict(v) if isinstance(v, Fields) else {s.field: v}
        for w in s.option.switches:
            on = opts.get(w.key)
            if on is None:
                continue
            if not isinstance(on, bool):
                raise ConfigError(f"{label(w.key)}={on!r} is invalid: true or false")
            if on:
                given = {s.field: w.value}
        out.update(given)
        ctx.update(given)
    return out


# -- the command line --------------------------------------------------------------------------


def _help(spec: OptionSpec) -> str:
    text = spec.option.help
    d = _default_text(spec)
    if d:
        text += f" (default {d})"
    return text.replace("%", "%%")


def add_options(
    parser: argparse.ArgumentParser, cls: type, *, only: Sequence[str] | None = None
) -> None:
    """Add a flag per option of ``cls`` (dest = the TOML key, default None = not given).

    ``only``: just these keys (the options of ``cls`` that apply to the command).
    """
    for s in options_of(cls):
        if only is not None and s.key not in only:
            continue
        if s.is_bool:
            parser.add_argument(
                s.flag, dest=s.key, action=argparse.BooleanOptionalAction, default=None,
                help=_help(s),
            )  # fmt: skip
        else:
            choices = _choices(s)
            metavar = s.option.metavar or ("{" + ",".join(choices) + "}" if choices else None)
            parser.add_argument(s.flag, dest=s.key, metavar=metavar, default=None, help=_help(s))
        for w in s.option.switches:
            flag = "--" + w.key.replace("_", "-")
            parser.add_argument(flag, dest=w.key, action="store_true", default=None, help=w.help)


def options_from_args(
    args: argparse.Namespace, cls: type, *, only: Sequence[str] | None = None
) -> dict[str, Any]:
    """The options of ``cls`` given on the command line (key -> value), or of its ``only`` keys."""
    specs = [s for s in options_of(cls) if only is None or s.key in only]
    keys = [s.key for s in specs] + [w.key for s in specs for w in s.option.switches]
    return {k: getattr(args, k) for k in keys if getattr(args, k, None) is not None}


# -- the configs -----------------------------------------------------------------------------


def parse_learn(opts: Mapping[str, Any], *, source: Source = "toml") -> LearnConfig:
    """A :class:`LearnConfig` from user options; missing ones from the scene's defaults."""
    from .learning import learn_config_for_scene  # needs rig for the scene defaults

    o = {k: v for k, v in opts.items() if v is not None}
    scene = "mesh" if "mesh" in o else o.get("scene", "pcb")
    if not isinstance(scene, str):
        raise ConfigError(f"scene={scene!r} is invalid: a scene name")
    mesh = o.get("mesh")
    base = learn_config_for_scene(scene, mesh_path=mesh if isinstance(mesh, str) else None)
    kw = read_options(LearnConfig, o, context=dataclasses.asdict(base), source=source)
    kw.pop("scene", None)  # read (type-checked) above; "mesh" when a mesh is given
    dofs = kw.get("dofs", base.dofs)
    if tuple(dofs) != base.dofs:
        # other DOFs than the scene's: a range and grid for them unless given
        defaults = dict(zip(base.dofs, base.half_range, strict=True))
        fallback = {"x": 0.01, "y": 0.01, "z": 0.005, "theta": math.radians(10.0)}
        fallback.update({r: math.radians(3.0) for r in ("rx", "ry", "rz")})
        kw.setdefault("half_range", tuple(defaults.get(d, fallback[d]) for d in dofs))
        kw.setdefault("grid", (base.grid[0],) * len(dofs))
    return learn_config_for_scene(scene, **kw)


def parse_position(opts: Mapping[str, Any], *, source: Source = "toml") -> PositionConfig:
    """A :class:`PositionConfig` from user options."""
    return PositionConfig(**read_options(PositionConfig, opts, source=source))


def parse_insert(opts: Mapping[str, Any], *, source: Source = "toml") -> InsertConfig:
    """An :class:`InsertConfig` from user options."""
    return InsertConfig(**read_options(InsertConfig, opts, source=source))


def parse_track(opts: Mapping[str, Any], *, source: Source = "toml") -> TrackConfig:
    """A :class:`TrackConfig` from user options."""
    return TrackConfig(**read_options(TrackConfig, opts, source=source))


def parse_snapshot(opts: Mapping[str, Any], *, source: Source = "toml") -> SnapshotConfig:
    """A :class:`SnapshotConfig` from user options."""
    return SnapshotConfig(**read_options(SnapshotConfig, opts, source=source))


# -- the docs table ------------------------------------------------------------------------------

_UNIT_SHOW = {
    "length": ("mm", 1e3),
    "angle": ("deg", 180.0 / math.pi),
    "duration": ("s", 1.0),
    "rate": ("Hz", 1.0),
    "speed": ("cm/s", 1e2),
    "angular_speed": ("deg/s", 180.0 / math.pi),
}


def _unit_example(unit: str) -> str:
    return {
        "length": "10mm", "angle": "3deg", "duration": "10s", "rate": "30Hz",
        "speed": "5cm/s", "angular_speed": "20deg/s",
    }[unit]  # fmt: skip


def _default_text(spec: OptionSpec) -> str:
    if spec.option.default_text is not None:
        return spec.option.default_text
    d = spec.default
    if d is None or d is dataclasses.MISSING:
        return ""
    if isinstance(d, bool):
        return "on" if d else "off"
    if spec.option.unit is not None:
        name, factor = _UNIT_SHOW[spec.option.unit]
        return f"{float(d) * factor:.6g}{name}"
    return str(d)


def _value_text(spec: OptionSpec) -> str:
    if spec.option.value_text is not None:
        return spec.option.value_text
    if spec.option.unit is not None:
        return f"{spec.option.unit.replace('_', ' ')}, e.g. {_unit_example(spec.option.unit)}"
    choices = _choices(spec)
    if choices is not None:
        return " / ".join(choices)
    base, _ = _strip_none(spec.annotation)
    return {bool: "true / false", int: "integer", float: "number", str: "string"}.get(
        base, str(base)
    )


DOC_CONFIGS: tuple[tuple[str, type], ...] = (
    ("eigenservo learn", LearnConfig),
    ("eigenservo position", PositionConfig),
    ("eigenservo track", TrackConfig),
    ("eigenservo insert", InsertConfig),
    ("eigenservo snapshot", SnapshotConfig),
    ("eigenservo learn --images", RecordedConfig),
    ("eigenservo track / locate / position / learn --camera", CameraConfig),
)


def options_table(cls: type) -> str:
    """The markdown table of the options of ``cls``."""

    def cell(text: str) -> str:
        return text.replace("|", "\\|")

    rows = [
        "| TOML key | flag | field | value | default | meaning |",
        "|---|---|---|---|---|---|",
    ]
    for s in options_of(cls):
        flag = f"`--[no-]{s.flag[2:]}`" if s.is_bool else f"`{s.flag}`"
        rows.append(
            f"| `{s.key}` | {flag} | `{s.field}` | {cell(_value_text(s))} | "
            f"{cell(_default_text(s)) or '-'} | {cell(s.option.help)} |"
        )
        for w in s.option.switches:
            rows.append(
                f"| `{w.key}` | `--{w.key.replace('_', '-')}` | `{s.field}` | true / false | "
                f"off | {cell(w.help)} |"
            )
    return "\n".join(rows)


def render_docs() -> str:
    """The text of ``docs/options.md``."""
    parts = [
        "# Options",
        "",
        "Generated from the config dataclasses (`app/experiments/config.py`) by",
        "`python -m app.experiments.options --write docs/options.md`; do not edit by hand",
        "(`tests/test_options.py` checks that this file matches).",
        "",
        "Every option is a command-line flag and the same key in a step of an",
        "`eigenservo run` script (`examples/*.toml`). Lengths accept mm, cm, m (bare",
        "numbers are metres), angles deg, rad (bare: degrees), durations s, ms, min,",
        "rates Hz, speeds mm/s, cm/s, m/s. A switch is `--key` / `--no-key` on the",
        "command line and `key = true` / `false` in TOML (a string is an error).",
    ]
    for title, cls in DOC_CONFIGS:
        parts += ["", f"## `{title}` ({cls.__name__})", "", options_table(cls)]
    return "\n".join(parts) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m app.experiments.options [--write PATH | --check PATH]``."""
    ap = argparse.ArgumentParser(prog="python -m app.experiments.options", description=__doc__)
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--write", metavar="PATH", help="write the docs table (docs/options.md)")
    g.add_argument("--check", metavar="PATH", help="exit 1 if PATH differs from the generated")
    args = ap.parse_args(argv)
    text = render_docs()
    if args.write:
        Path(args.write).write_text(text)
    elif args.check:
        if Path(args.check).read_text() != text:
            print(f"{args.check} is out of date: run --write {args.check}", file=sys.stderr)
            return 1
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
