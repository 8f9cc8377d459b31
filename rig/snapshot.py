"""Save what the camera sees: the window and the full image with the window box drawn."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .world import Capture

__all__ = ["save_snapshot"]


def save_snapshot(capture: Capture, path: str | Path) -> tuple[Path, Path]:
    """Write ``capture.window`` to ``path`` (PNG) and the full image to ``<stem>_full.png``.

    The full image has the window box (every window's) outlined in red. Returns both paths.
    """
    out = Path(path)
    if out.suffix.lower() != ".png":
        raise ValueError(f"snapshot path must end in .png, got {str(out)!r}")
    out.parent.mkdir(parents=True, exist_ok=True)
    full = out.with_name(out.stem + "_full.png")
    bgr = np.ascontiguousarray(capture.rgb[:, :, ::-1])
    for u0, v0, w, h in capture.window_boxes or (capture.window_box,):
        cv2.rectangle(
            bgr, (round(u0), round(v0)), (round(u0 + w) - 1, round(v0 + h) - 1), (0, 0, 255), 1
        )
    for p_, img in ((out, capture.window), (full, bgr)):
        if not cv2.imwrite(str(p_), img):
            raise OSError(f"could not write {str(p_)!r}")
    return out, full
