"""The learnability report as a picture: one group of bars per DOF (log scale).

Per DOF: the Cramer-Rao bound of the learning images under the sensor noise
(what the window's pixels hold), after a batch of trials also the mean
predicted std of the estimates (``Location.covariance``, calibrated on
held-out renders) and the measured std of their error; a tick marks half a
learning step, beyond which ``learn`` refuses the DOF.  Pure numpy + OpenCV,
so the picture is tested without a browser.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from app.experiments.config import LearnConfig

__all__ = ["BAR_COLOURS", "learnability_picture", "report_picture"]

#: RGB of the bars: Cramer-Rao bound, predicted std, measured std.
BAR_COLOURS = {"bound": (59, 91, 219), "predicted": (47, 158, 68), "measured": (232, 89, 12)}
_LEGEND = {"bound": "CRB (noise)", "predicted": "predicted", "measured": "measured"}
_W, _LEFT, _ROW, _BAR, _TOP = 320, 58, 40, 10, 18


def learnability_picture(
    bound: Mapping[str, float | None],
    units: Mapping[str, str],
    half_step: Mapping[str, float],
    *,
    predicted: Mapping[str, float | None] | None = None,
    measured: Mapping[str, float | None] | None = None,
) -> NDArray[np.uint8]:
    """Draw the report.

    Parameters
    ----------
    bound : mapping DOF -> float or None
        Cramer-Rao std per DOF [mm / deg] (None: unobservable, drawn as a full red bar).
    units : mapping DOF -> str
    half_step : mapping DOF -> float
        Half a learning step per DOF [same units].
    predicted, measured : mapping DOF -> float or None, optional
        Mean predicted std and measured std of a batch of trials [same units].

    Returns
    -------
    ndarray of shape (H, 320, 3) uint8
        RGB, H = 18 + 40 per DOF + 16.
    """
    import cv2

    dofs = list(bound)
    if not dofs:
        raise ValueError("no DOFs to draw")
    series = {"bound": bound, "predicted": predicted or {}, "measured": measured or {}}
    vals = [float(v) for s in series.values() for v in s.values() if v is not None and v > 0]
    vals += [float(h) for h in half_step.values() if h > 0]
    lo = 10 ** math.floor(math.log10(min(vals)))
    hi = 10 ** math.ceil(math.log10(max(vals) * 1.01))
    span = math.log10(hi / lo) or 1.0
    h = _TOP + _ROW * len(dofs) + 16
    img = np.full((h, _W, 3), 255, np.uint8)

    def x_of(v: float) -> int:
        return _LEFT + round((_W - _LEFT - 8) * math.log10(max(v, lo) / lo) / span)

    font = cv2.FONT_HERSHEY_SIMPLEX
    for k in range(round(span) + 1):  # decades
        v = lo * 10**k
        x = x_of(v)
        cv2.line(img, (x, _TOP - 4), (x, h - 16), (225, 225, 225), 1)
        cv2.putText(img, f"{v:g}", (x - 8, h - 4), font, 0.3, (90, 90, 90), 1, cv2.LINE_AA)
    cv2.putText(img, "std (log)", (4, 11), font, 0.33, (60, 60, 60), 1, cv2.LINE_AA)
    for i, (name, rgb) in enumerate(BAR_COLOURS.items()):
        x = 70 + 84 * i
        cv2.rectangle(img, (x, 4), (x + 8, 11), rgb, -1)
        cv2.putText(img, _LEGEND[name], (x + 11, 11), font, 0.3, (60, 60, 60), 1, cv2.LINE_AA)
    for r, d in enumerate(dofs):
        y0 = _TOP + r * _ROW
        label = f"{d} ({units.get(d, '')})"
        cv2.putText(img, label, (4, y0 + 20), font, 0.35, (0, 0, 0), 1, cv2.LINE_AA)
        for b, (name, s) in enumerate(series.items()):
            v = s.get(d)
            if name != "bound" and v is None:
                continue
            y = y0 + 4 + b * (_BAR + 1)
            if v is None or not math.isfinite(v):  # unobservable: the whole axis, in red
                cv2.rectangle(img, (_LEFT, y), (_W - 8, y + _BAR - 1), (224, 49, 49), -1)
                continue
            cv2.rectangle(img, (_LEFT, y), (x_of(float(v)), y + _BAR - 1), BAR_COLOURS[name], -1)
        hs = half_step.get(d)
        if hs:  # the refusal limit: half a learning step
            x = x_of(float(hs))
            cv2.line(img, (x, y0 + 1), (x, y0 + _ROW - 4), (0, 0, 0), 2)
    return img


def report_picture(
    report: Mapping[str, Any], config: LearnConfig, batch: Mapping[str, Any] | None = None
) -> NDArray[np.uint8]:
    """:func:`learnability_picture` of a ``Learnability.to_dict()`` report.

    ``config`` gives half a learning step per DOF (its box over its grid);
    ``batch`` is a ``PositionResult.to_json()`` whose ``predicted_std`` and
    ``measured_std`` are drawn beside the bound.
    """
    from app.experiments.config import ANGLE_DOFS

    half_step = {
        d: (math.degrees(h) if d in ANGLE_DOFS else h * 1e3) / (n - 1)
        for d, h, n in zip(config.dofs, config.half_range, config.grid, strict=True)
    }
    bound = dict(report.get("predicted_std") or {})
    b = batch or {}
    return learnability_picture(
        {d: bound.get(d) for d in config.dofs}, dict(report.get("units") or {}), half_step,
        predicted=b.get("predicted_std"), measured=b.get("measured_std"),
    )  # fmt: skip
