"""Exceptions raised by the eigenspace package.

Every error names the problem and, where it helps, the fix.  They subclass
``ValueError`` so callers that only care about "bad input" can catch that.
"""

from __future__ import annotations


class EigenspaceError(ValueError):
    """Base class of every error the eigenspace package raises on bad input."""


class ImageError(EigenspaceError):
    """An image (or image stack) is unusable: wrong size, dtype, NaN/inf, all zero."""


class AxesError(EigenspaceError):
    """The learning axes are malformed or do not match the number of images."""


class ModelFileError(EigenspaceError):
    """A model file is missing, not a model, of another version, or corrupt."""
