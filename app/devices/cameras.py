"""``--camera 0|FILE|URL|tcp://HOST:PORT`` -> the camera it names."""

from __future__ import annotations

from typing import Any

__all__ = ["open_camera"]


def open_camera(
    source: str | int,
    *,
    window_px: int | tuple[int, int],
    window_at_px: tuple[int, int] | None = None,
) -> Any:
    """The :class:`~app.devices.Camera` of a ``--camera`` value, opened.

    ``tcp://HOST:PORT``: the camera of a robot server
    (:class:`~app.devices.tcp_camera.TcpCamera`); a device index, a video file
    or another URL: :class:`~app.devices.opencv_camera.OpenCVCamera`.  Both
    have ``close()`` and are context managers.

    Raises
    ------
    ConfigError
        A source that cannot be opened or a window that does not fit its frames.
    """
    if isinstance(source, str) and source.strip().startswith("tcp://"):
        from .tcp_camera import TcpCamera

        return TcpCamera(source.strip(), window_px=window_px, window_at_px=window_at_px)
    from .opencv_camera import OpenCVCamera

    return OpenCVCamera(source, window_px=window_px, window_at_px=window_at_px)
