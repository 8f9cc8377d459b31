"""Model files: one ``.npz`` without pickle, versioned, checksummed, written atomically.

Layout: a JSON header (``header`` entry, a 0-d unicode array) and plain
numeric arrays.  The header holds the format name and version, the image
shape, axis lengths, order, dims, density, prefilter (by name and
parameters), threshold, the caller's ``metadata`` and a SHA-256 checksum over
the arrays (name, dtype, shape and bytes).  The dense manifold and the search
index are not stored: they are rebuilt deterministically from the learning
projections on load, so a loaded model locates bit-identically.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import ModelFileError
from .normalize import Prefilter

if TYPE_CHECKING:
    from .model import EigenspaceModel

FORMAT_NAME = "eigenservo.eigenspace-model"
FORMAT_VERSION = 1


def _arrays(model: EigenspaceModel) -> dict[str, np.ndarray]:
    out = {f"axis_{i}": np.asarray(a) for i, a in enumerate(model.axes)}
    out["mean"] = np.asarray(model.mean)
    out["eigenvectors"] = np.asarray(model._eigenvectors)
    out["eigenvalues"] = np.asarray(model.eigenvalues)
    out["grid_points"] = np.asarray(model.grid_points)
    if model.residual_rms is not None:
        out["residual_rms"] = np.asarray(model.residual_rms)
    if model.block_points is not None:
        out["block_points"] = np.asarray(model.block_points)
    return out


def _checksum(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save(model: EigenspaceModel, path: str | Path) -> Path:
    """Write ``model`` to ``path`` (a ``.npz`` file), atomically.

    The file is written to a temporary file in the same directory, flushed to
    disk, then renamed over ``path``, so a crash never leaves half a model.

    Returns
    -------
    Path
        The path written.
    """
    path = Path(path)
    arrays = _arrays(model)
    header = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "image_shape": list(model.image_shape),
        "grid_shape": list(model.grid_shape),
        "order": model.order,
        "dims": model.dims,
        "density": list(model.density),
        "prefilter": model.prefilter.to_dict() if model.prefilter is not None else None,
        "total_variance": model.total_variance,
        "threshold": model.threshold,
        "threshold_source": model.threshold_source,
        "box_tolerance": model.box_tolerance,
        "metadata": model.metadata,
        "residual_rms": model.residual_rms is not None,
        "block_points": model.block_points is not None,
        "checksum": _checksum(arrays),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            entries: dict[str, Any] = {"header": np.array(json.dumps(header)), **arrays}
            np.savez(fh, **entries)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _read(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    if not path.exists():
        raise ModelFileError(f"model file {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as npz:
            names = list(npz.files)
            if "header" not in names:
                raise ModelFileError(f"{path} is not an eigenspace model file (no header entry)")
            header = json.loads(str(npz["header"][()]))
            arrays = {n: np.asarray(npz[n]) for n in names if n != "header"}
    except ModelFileError:
        raise
    except (
        zipfile.BadZipFile,
        EOFError,
        OSError,
        ValueError,
        KeyError,
        json.JSONDecodeError,
    ) as exc:
        raise ModelFileError(
            f"{path} is not a readable eigenspace model file (truncated or corrupt?): {exc}"
        ) from None
    return header, arrays


def load(path: str | Path) -> EigenspaceModel:
    """Read a model written by :func:`save`.

    Raises
    ------
    ModelFileError
        The file is missing, not a model, of another format version, or its
        contents do not match the stored checksum (truncated or corrupt).
    """
    from .model import EigenspaceModel

    path = Path(path)
    header, arrays = _read(path)
    if not isinstance(header, dict) or header.get("format") != FORMAT_NAME:
        raise ModelFileError(
            f"{path} is not an eigenspace model file (format {header.get('format')!r})"
        )
    version = header.get("version")
    if version != FORMAT_VERSION:
        raise ModelFileError(
            f"{path} has model format version {version}, this eigenspace reads version {FORMAT_VERSION}; "
            "re-learn the model with this version"
        )
    try:
        m = len(header["grid_shape"])
        expected = {f"axis_{i}" for i in range(m)} | {
            "mean",
            "eigenvectors",
            "eigenvalues",
            "grid_points",
        }
        for optional in ("residual_rms", "block_points"):
            if header.get(optional) is True:
                expected.add(optional)
        missing = expected - set(arrays)
        if missing:
            raise ModelFileError(f"{path} is corrupt: missing arrays {sorted(missing)}")
        if _checksum({k: arrays[k] for k in expected}) != header["checksum"]:
            raise ModelFileError(f"{path} is corrupt: checksum mismatch")
        pf = header["prefilter"]
        return EigenspaceModel(
            image_shape=tuple(header["image_shape"]),
            axes=[arrays[f"axis_{i}"] for i in range(m)],
            order=int(header["order"]),
            prefilter=Prefilter.from_dict(pf) if pf is not None else None,
            mean=arrays["mean"],
            eigenvectors=arrays["eigenvectors"],
            eigenvalues=arrays["eigenvalues"],
            total_variance=float(header["total_variance"]),
            grid_points=arrays["grid_points"],
            density=header["density"],
            threshold=float(header["threshold"]),
            threshold_source=str(header["threshold_source"]),
            box_tolerance=float(header["box_tolerance"]),
            metadata=header["metadata"],
            residual_rms=arrays.get("residual_rms") if "residual_rms" in expected else None,
            block_points=arrays.get("block_points") if "block_points" in expected else None,
        )
    except ModelFileError:
        raise
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(f"{path} is corrupt: bad header or arrays ({exc})") from None
