"""User-facing options (CLI flags and TOML keys, with units) -> typed configs.

One parser per config so the command line and ``eigenservo run`` scripts
accept exactly the same names and units:

learn: ``scene``, ``dofs`` ("x,y"), ``range`` (half-widths, "10mm,10mm" /
  "1cm,1cm,10deg"), ``grid`` ("21,21"), ``window`` (px), ``dims``, ``seed``,
  ``noise``, ``supersample``, ``prefilter`` ("gaussian" / "gaussian:1.5" /
  "highpass:4" / "none"; default the scene's, a 1 px Gaussian), ``density``,
  ``mesh``, ``texture``, ``workers``, ``threshold_images`` (held-out renders
  that set the out-of-range threshold; 0 = the spacing heuristic),
  ``auto_exposure`` (the rig's per-frame auto-exposure; default off).
position: ``trials``, ``seed``, ``mode`` / ``closed_loop``, ``max_iterations``,
  ``tolerance`` (length), ``tolerance_angle``, ``range_fraction``, ``noise``,
  ``repeatability`` (length), ``workers``, ``robust``.
track: ``speed`` ("5cm/s"), ``duration`` ("10s"), ``rate`` ("30Hz"),
  ``delay`` (frames), ``controller``, ``kp``, ``ki``, ``kd``, ``alpha``,
  ``beta``, ``process_noise``, ``measurement_noise`` (length), ``lead``
  (duration), ``lost_distance``, ``settle`` (duration), ``noise``, ``seed``,
  ``robust``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from .config import DOF_NAMES, LearnConfig, PositionConfig, TrackConfig
from .errors import ConfigError
from .units import (
    parse_angle_rad,
    parse_dof_values,
    parse_duration_s,
    parse_int_list,
    parse_length_m,
    parse_rate_hz,
    parse_speed_m_s,
)

__all__ = ["parse_learn", "parse_position", "parse_track"]

LEARN_KEYS = {
    "scene", "dofs", "range", "grid", "window", "dims", "seed", "noise", "supersample",
    "prefilter", "density", "mesh", "texture", "workers", "threshold_images",
    "auto_exposure",
}  # fmt: skip
POSITION_KEYS = {
    "trials", "seed", "mode", "closed_loop", "max_iterations", "tolerance", "tolerance_angle",
    "range_fraction", "noise", "repeatability", "workers", "robust",
}  # fmt: skip
TRACK_KEYS = {
    "speed", "duration", "rate", "delay", "controller", "kp", "ki", "kd", "alpha", "beta",
    "process_noise", "measurement_noise", "lead", "lost_distance", "settle", "noise", "seed",
    "robust",
}  # fmt: skip


def _given(opts: Mapping[str, Any], keys: set[str], what: str) -> dict[str, Any]:
    unknown = sorted(k for k in opts if k not in keys)
    if unknown:
        raise ConfigError(
            f"unknown {what} option(s): {', '.join(unknown)} (known: {', '.join(sorted(keys))})"
        )
    return {k: v for k, v in opts.items() if v is not None}


def _flag(name: str, value: Any) -> bool:
    # a TOML/CLI switch: a real bool (bool("false") would be True)
    if isinstance(value, bool):
        return value
    raise ConfigError(f"{name}={value!r} is invalid: true or false")


def _dofs(value: Any) -> tuple[str, ...]:
    parts = value.split(",") if isinstance(value, str) else list(value)
    dofs = tuple(str(p).strip() for p in parts if str(p).strip())
    bad = [d for d in dofs if d not in DOF_NAMES]
    if bad or not dofs:
        raise ConfigError(f"dofs={value!r} is invalid: use a comma-separated subset of x,y,z,theta")
    return dofs


def parse_learn(opts: Mapping[str, Any]) -> LearnConfig:
    """A :class:`LearnConfig` from user options; missing ones from the scene's defaults."""
    from .learn import learn_config_for_scene  # needs rig for the scene defaults

    o = _given(opts, LEARN_KEYS, "learn")
    scene = "mesh" if "mesh" in o else str(o.get("scene", "pcb"))
    kw: dict[str, Any] = {}
    if "dofs" in o:
        kw["dofs"] = _dofs(o["dofs"])
    base = learn_config_for_scene(scene, mesh_path=o.get("mesh"))
    dofs = kw.get("dofs", base.dofs)
    if "range" in o:
        kw["half_range"] = parse_dof_values(o["range"], dofs)
    elif "dofs" in o and tuple(dofs) != base.dofs:
        defaults = dict(zip(base.dofs, base.half_range, strict=True))
        fallback = {"x": 0.01, "y": 0.01, "z": 0.005, "theta": parse_angle_rad("10deg")}
        kw["half_range"] = tuple(defaults.get(d, fallback[d]) for d in dofs)
    if "grid" in o:
        kw["grid"] = parse_int_list(o["grid"], len(dofs), name="grid")
    elif "dofs" in o and tuple(dofs) != base.dofs:
        kw["grid"] = (base.grid[0],) * len(dofs)
    for src, dst, conv in (
        ("window", "window_px", int),
        ("dims", "dims", int),
        ("seed", "seed", int),
        ("noise", "noise", bool),
        ("supersample", "supersample", int),
        ("density", "density", int),
        ("mesh", "mesh_path", str),
        ("texture", "texture_path", str),
        ("workers", "workers", int),
        ("threshold_images", "threshold_images", int),
        ("auto_exposure", "auto_exposure", bool),
    ):
        if src in o:
            kw[dst] = conv(o[src])
    if "prefilter" in o:
        # the scene default is a 1 px Gaussian; "none" (or "") turns it off
        if str(o["prefilter"]).strip().lower() in ("", "none"):
            kw["prefilter"] = "none"
        else:
            kind, _, sigma = str(o["prefilter"]).partition(":")
            kw["prefilter"] = kind.strip().lower()
            if sigma:
                try:
                    kw["prefilter_sigma_px"] = float(sigma)
                except ValueError:
                    raise ConfigError(
                        f"prefilter={o['prefilter']!r} is invalid: gaussian[:SIGMA_PX], "
                        "highpass[:SIGMA_PX] or none"
                    ) from None
    return learn_config_for_scene(scene, **kw)


def parse_position(opts: Mapping[str, Any]) -> PositionConfig:
    """A :class:`PositionConfig` from user options."""
    o = _given(opts, POSITION_KEYS, "position")
    kw: dict[str, Any] = {}
    for src, dst, conv in (
        ("trials", "trials", int),
        ("seed", "seed", int),
        ("max_iterations", "max_iterations", int),
        ("range_fraction", "range_fraction", float),
        ("noise", "noise", bool),
        ("workers", "workers", int),
    ):
        if src in o:
            kw[dst] = conv(o[src])
    if "mode" in o:
        kw["mode"] = str(o["mode"]).replace("-", "_")
    if o.get("closed_loop"):
        kw["mode"] = "closed_loop"
    if "tolerance" in o:
        kw["tolerance_m"] = parse_length_m(o["tolerance"])
    if "tolerance_angle" in o:
        kw["tolerance_rad"] = parse_angle_rad(o["tolerance_angle"])
    if "repeatability" in o:
        kw["repeatability_m"] = parse_length_m(o["repeatability"])
    if "robust" in o:
        kw["robust"] = _flag("robust", o["robust"])
    return PositionConfig(**kw)


def parse_track(opts: Mapping[str, Any]) -> TrackConfig:
    """A :class:`TrackConfig` from user options."""
    o = _given(opts, TRACK_KEYS, "track")
    kw: dict[str, Any] = {}
    if "speed" in o:
        kw["speed_m_s"] = parse_speed_m_s(o["speed"])
    if "duration" in o:
        kw["duration_s"] = parse_duration_s(o["duration"])
    if "rate" in o:
        kw["frame_rate_hz"] = parse_rate_hz(o["rate"])
    if "lead" in o:
        kw["lead_s"] = parse_duration_s(o["lead"])
    if "settle" in o:
        kw["settle_s"] = parse_duration_s(o["settle"])
    if "measurement_noise" in o:
        kw["measurement_noise_m"] = parse_length_m(o["measurement_noise"])
    for src, dst, conv in (
        ("delay", "delay_frames", int),
        ("kp", "kp", float),
        ("ki", "ki", float),
        ("kd", "kd", float),
        ("alpha", "alpha", float),
        ("beta", "beta", float),
        ("process_noise", "process_noise", float),
        ("lost_distance", "lost_distance", float),
        ("noise", "noise", bool),
        ("seed", "seed", int),
    ):
        if src in o:
            kw[dst] = conv(o[src])
    if "controller" in o:
        kw["controller"] = str(o["controller"]).replace("-", "_")
    if "robust" in o:
        kw["robust"] = _flag("robust", o["robust"])
    return TrackConfig(**kw)
