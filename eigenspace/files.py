"""Model files: :func:`save` and :func:`load` (the layout is :mod:`eigenspace.io`'s)."""

from __future__ import annotations

from pathlib import Path

from . import io as _io
from .errors import ModelFileError
from .model import EigenspaceModel

__all__ = ["load", "save"]


def save(model: EigenspaceModel, path: str | Path) -> Path:
    """Write ``model`` to ``path`` (a ``.npz`` file, no pickle), atomically.

    See :mod:`eigenspace.io` for the layout.

    Returns
    -------
    Path
        The path written.
    """
    return _io.write_state(model.state(), path)


def load(path: str | Path) -> EigenspaceModel:
    """Read a model written by :func:`save`.

    Raises
    ------
    ModelFileError
        The file is missing, not a model, of another format version, or its
        contents do not match the stored checksum or each other (truncated or corrupt).
    """
    state = _io.read_state(path)
    try:
        return EigenspaceModel.from_state(state)
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
        raise ModelFileError(f"{path} is corrupt: bad header or arrays ({exc})") from None
