"""Model files: one ``.npz`` without pickle, versioned, checksummed, written atomically.

This module reads and writes a model's *state dictionary* (the keyword
arguments of :class:`eigenspace.EigenspaceModel`, see
``EigenspaceModel.state``); it never imports the model, which is built from
the dictionary by :func:`eigenspace.load`.

Layout: a JSON header (``header`` entry, a 0-d unicode array) and plain
numeric arrays.  Version 2 added ``layout``: ``"grid"`` (axes ``axis_i``) or
``"scattered"`` (``poses`` (M, m) and the regularization networks' arrays
``net_*``, stored so that loading does not refit them); version 3 (written)
the registered window's ``registration`` (header) and its ``reference`` window
(:mod:`eigenspace.registered`); version 1 files are grid models and still load.  The header holds the format name and version, the image
shape, axis lengths, order, dims, density, prefilter (by name and
parameters), threshold, the covariance calibration (``covariance_scale``, absent
or null in older files), the ``estimate`` (absent in older files: ``"forward"``), the caller's ``metadata`` and a SHA-256 checksum over
the arrays (name, dtype, shape and bytes).  The dense manifold and the search
index are not stored: they are rebuilt deterministically from the learning
projections on load, so a loaded model locates bit-identically.
"""

from __future__ import annotations

import hashlib
import json
import math
import tokenize
import zipfile
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from .atomic import write_atomic
from .errors import ModelFileError
from .normalize import Prefilter

FORMAT_NAME = "eigenservo.eigenspace-model"
#: Version written.  2 added scattered models (``layout``, ``poses`` and the
#: regularization networks), 3 the registered window (``registration``, ``reference``);
#: version 1 files (grid models) still load.
FORMAT_VERSION = 3
READABLE_VERSIONS = (1, 2, 3)
#: Largest header entry accepted [bytes] (the JSON is a few kB; a huge one is hostile).
MAX_HEADER_BYTES = 1 << 20
#: Largest total uncompressed size of a model file's entries [bytes].
MAX_MODEL_BYTES = 8 << 30


def _arrays(state: Mapping[str, Any]) -> dict[str, np.ndarray]:
    if state.get("poses") is None:
        out = {f"axis_{i}": np.asarray(a) for i, a in enumerate(state["axes"])}
    else:
        out = {"poses": np.asarray(state["poses"])}
        for name, a in dict(state["networks"]).items():
            out[f"net_{name}"] = np.asarray(a)
    for name in ("mean", "eigenvectors", "eigenvalues", "grid_points"):
        out[name] = np.asarray(state[name])
    for optional in ("residual_rms", "block_points", "reference"):
        if state.get(optional) is not None:
            out[optional] = np.asarray(state[optional])
    return out


def _checksum(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _header_checksum(header: dict[str, Any]) -> str:
    """SHA-256 of the canonical JSON of the header without its checksum fields."""
    body = {k: v for k, v in header.items() if k not in ("checksum", "header_checksum")}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def write_state(state: Mapping[str, Any], path: str | Path) -> Path:
    """Write a model's state dictionary to ``path`` (a ``.npz`` file), atomically.

    Parameters
    ----------
    state : mapping
        The keyword arguments of :class:`eigenspace.EigenspaceModel`
        (``model.state()``).
    path : str or Path

    Returns
    -------
    Path
        The path written (see :func:`eigenspace.atomic.write_atomic`: a crash
        never leaves half a model).
    """
    arrays = _arrays(state)
    pf = state["prefilter"]
    scattered = state.get("poses") is not None
    header = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "layout": "scattered" if scattered else "grid",
        "image_shape": [int(v) for v in state["image_shape"]],
        "grid_shape": ([] if scattered else [int(np.asarray(a).size) for a in state["axes"]]),
        "pose_shape": list(np.asarray(state["poses"]).shape) if scattered else None,
        "networks": sorted(dict(state["networks"])) if scattered else None,
        "order": int(state["order"]),
        "dims": int(np.asarray(state["eigenvalues"]).shape[0]),
        "density": [int(d) for d in state["density"]],
        "prefilter": pf.to_dict() if pf is not None else None,
        "total_variance": float(state["total_variance"]),
        "threshold": float(state["threshold"]),
        "threshold_source": str(state["threshold_source"]),
        "box_tolerance": float(state["box_tolerance"]),
        "estimate": str(state.get("estimate", "forward")),
        "metadata": state["metadata"],
        "residual_rms": state.get("residual_rms") is not None,
        "block_points": state.get("block_points") is not None,
        "robust_min_residual": (
            None
            if state.get("robust_min_residual") is None
            else float(state["robust_min_residual"])
        ),
        "covariance_scale": (
            None
            if state.get("covariance_scale") is None
            else [float(v) for v in np.asarray(state["covariance_scale"]).reshape(-1)]
        ),
        "residual_range": (
            None
            if state.get("residual_range") is None
            else [float(v) for v in state["residual_range"]]
        ),
        "edge_threshold": (
            None if state.get("edge_threshold") is None else float(state["edge_threshold"])
        ),
        "face_threshold": (
            None if state.get("face_threshold") is None else float(state["face_threshold"])
        ),
        # a registered window (version 3): how its images are registered; its reference array
        "registration": None if state.get("registration") is None else dict(state["registration"]),
        "checksum": _checksum(arrays),
    }
    header["header_checksum"] = _header_checksum(header)
    entries: dict[str, Any] = {"header": np.array(json.dumps(header)), **arrays}

    def write(fh: BinaryIO) -> None:
        np.savez(fh, **entries)

    return write_atomic(path, write)


def _read(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    if not path.exists():
        raise ModelFileError(f"model file {path} does not exist")
    if not path.is_file():
        raise ModelFileError(f"{path} is not a file")
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if magic != b"PK\x03\x04":
        what = (
            "it looks like a Python pickle (model files never contain pickles, and pickles are "
            "never loaded)"
            if magic[:1] == b"\x80"
            else "empty"
            if not magic
            else "it is not an .npz archive"
        )
        raise ModelFileError(f"{path} is not an eigenspace model file: {what}")
    _check_sizes(path)
    try:
        # allow_pickle=False: a pickle inside the file is refused, never executed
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
        IndexError,
        RecursionError,
        SyntaxError,
        tokenize.TokenError,
        MemoryError,
        NotImplementedError,
        RuntimeError,
        zlib.error,
        json.JSONDecodeError,
    ) as exc:
        raise ModelFileError(
            f"{path} is not a readable eigenspace model file (truncated or corrupt?): {exc}"
        ) from None
    return header, arrays


def _check_sizes(path: Path) -> None:
    """Refuse zip entries that are huge before anything is read (zip bombs, huge headers)."""
    try:
        with zipfile.ZipFile(path) as z:
            infos = z.infolist()
    except (zipfile.BadZipFile, OSError, ValueError, NotImplementedError, RuntimeError) as exc:
        raise ModelFileError(
            f"{path} is not a readable eigenspace model file (truncated or corrupt?): {exc}"
        ) from None
    total = 0
    for info in infos:
        total += info.file_size
        if info.filename == "header.npy" and info.file_size > MAX_HEADER_BYTES:
            raise ModelFileError(
                f"{path} is not a usable model file: its header entry is {info.file_size} bytes "
                f"(more than {MAX_HEADER_BYTES}); refusing to read it"
            )
        if info.filename.endswith(".npy"):
            _check_npy_entry(path, z_path=path, info=info)
    if total > MAX_MODEL_BYTES:
        raise ModelFileError(
            f"{path} is not a usable model file: its entries unpack to {total} bytes "
            f"(more than {MAX_MODEL_BYTES}); refusing to read it"
        )


def _check_npy_entry(path: Path, *, z_path: Path, info: zipfile.ZipInfo) -> None:
    """The array an .npy entry declares must fit in the entry (no allocation bombs)."""
    try:
        with zipfile.ZipFile(z_path) as z, z.open(info) as fh:
            version = np.lib.format.read_magic(fh)
            if version == (1, 0):
                shape, _, dtype = np.lib.format.read_array_header_1_0(fh, max_header_size=10000)
            else:
                shape, _, dtype = np.lib.format.read_array_header_2_0(fh, max_header_size=10000)
    except (
        ValueError,
        OSError,
        EOFError,
        zipfile.BadZipFile,
        zlib.error,
        NotImplementedError,  # a flipped compression-method field
        RuntimeError,  # a flipped "encrypted" flag
    ) as exc:
        raise ModelFileError(
            f"{path} is corrupt: entry {info.filename} has an unreadable array header ({exc})"
        ) from None
    except (SyntaxError, tokenize.TokenError, RecursionError, MemoryError):
        raise ModelFileError(
            f"{path} is corrupt: entry {info.filename} has an unreadable array header"
        ) from None
    if dtype.hasobject:
        raise ModelFileError(
            f"{path} is not a usable model file: entry {info.filename} holds Python objects "
            "(a pickle); model files never do, and pickles are not loaded"
        )
    need = math.prod(shape) * dtype.itemsize
    if need > info.file_size:
        raise ModelFileError(
            f"{path} is corrupt: entry {info.filename} declares {need} bytes of data "
            f"in {info.file_size} bytes"
        )


def _validate_header(path: Path, header: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
    """Header fields consistent with the arrays and within limits (before building anything)."""
    hs = header.get("header_checksum")
    if hs is not None and hs != _header_checksum(header):
        raise ModelFileError(f"{path} is corrupt: header checksum mismatch")
    shape = header["image_shape"]
    grid = header["grid_shape"]
    dens = header["density"]
    order = header["order"]
    scattered = header.get("layout", "grid") == "scattered"
    ok_ints = all(
        isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in [*shape, *grid, *dens]
    )
    if not (isinstance(shape, list) and len(shape) == 2 and ok_ints):
        raise ModelFileError(f"{path} is corrupt: bad image_shape/grid_shape/density in header")
    if not (isinstance(order, int) and 1 <= order <= 5):
        raise ModelFileError(f"{path} is corrupt: spline order {order!r} not in 1..5")
    if scattered:
        ps = header["pose_shape"]
        if not (
            isinstance(ps, list)
            and len(ps) == 2
            and arrays["poses"].shape == tuple(ps)
            and 1 <= ps[1] <= 6
            and arrays["grid_points"].shape[0] == ps[0]
            and not grid
            and not dens
        ):
            raise ModelFileError(f"{path} is corrupt: poses do not match pose_shape {ps}")
    elif len(dens) != len(grid) or math.prod(dens) > 5_000_000 or min(dens) < 2:
        raise ModelFileError(
            f"{path} is corrupt: density {dens} (one value >= 2 per axis, at most 5e6 points)"
        )
    n = shape[0] * shape[1]
    mean, ev = arrays["mean"], arrays["eigenvectors"]
    if mean.shape != (n,) or ev.ndim != 2 or ev.shape[1] != n:
        raise ModelFileError(
            f"{path} is corrupt: arrays of {mean.shape} / {ev.shape} do not match the "
            f"{shape[0]}x{shape[1]} window in its header"
        )
    for i, g in enumerate(grid):
        if arrays[f"axis_{i}"].shape != (g,):
            raise ModelFileError(f"{path} is corrupt: axis {i} does not have {g} samples")
    for name, a in arrays.items():
        if a.dtype.kind not in "fiu":
            raise ModelFileError(f"{path} is corrupt: array {name} has dtype {a.dtype}")


def _optional_cut(path: Path, value: Any) -> float | None:
    """The header's ``robust_min_residual``: absent or null (not calibrated), or in [0, 1)."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0.0 <= value < 1.0:
        raise ModelFileError(f"{path} is corrupt: robust_min_residual {value!r} not in [0, 1)")
    return float(value)


def _estimate(path: Path, value: Any, scattered: bool) -> str:
    """The header's ``estimate``: absent in older files (``"forward"``), else a known one."""
    if value == "forward" or (value == "inverse" and scattered):
        return str(value)
    raise ModelFileError(f"{path} is corrupt: estimate {value!r} is not 'forward' or 'inverse'"
                         + ("" if scattered else " (a grid model)"))


def _optional_scale(path: Path, value: Any) -> np.ndarray | None:
    """The header's ``covariance_scale``: absent or null (not calibrated), or positive numbers."""
    if value is None:
        return None
    if not isinstance(value, list) or not all(
        isinstance(v, int | float) and not isinstance(v, bool) and 0.0 < v < math.inf for v in value
    ):
        raise ModelFileError(
            f"{path} is corrupt: covariance_scale {value!r} is not positive numbers"
        )
    return np.array(value, dtype=np.float64)


def _optional_positive(path: Path, name: str, value: Any) -> float | None:
    """An optional header number: absent or null (files before it, or not calibrated), or > 0."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0.0 < value < math.inf:
        raise ModelFileError(f"{path} is corrupt: {name} {value!r} is not a number > 0")
    return float(value)


def _optional_range(path: Path, value: Any) -> tuple[float, float] | None:
    """The header's ``residual_range``: absent or null (files before it, or not
    calibrated: no residual test), or [lower, upper] with 0 <= lower <= upper."""
    if value is None:
        return None
    ok = (
        isinstance(value, list)
        and len(value) == 2
        and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        and all(math.isfinite(v) for v in value)
        and 0.0 <= value[0] <= value[1]
    )
    if not ok:
        raise ModelFileError(
            f"{path} is corrupt: residual_range {value!r} is not [lower, upper] with "
            "0 <= lower <= upper"
        )
    return (float(value[0]), float(value[1]))


def read_state(path: str | Path) -> dict[str, Any]:
    """Read the state dictionary of a model file written by :func:`write_state`.

    Returns
    -------
    dict
        The keyword arguments of :class:`eigenspace.EigenspaceModel`, checked
        against the file's checksums and for consistency (shapes, limits).

    Raises
    ------
    ModelFileError
        The file is missing, not a model, of another format version, or its
        contents do not match the stored checksum (truncated or corrupt).
    """
    path = Path(path)
    header, arrays = _read(path)
    if not isinstance(header, dict):
        raise ModelFileError(f"{path} is not an eigenspace model file (header is not an object)")
    if header.get("format") != FORMAT_NAME:
        raise ModelFileError(
            f"{path} is not an eigenspace model file (format {header.get('format')!r})"
        )
    version = header.get("version")
    if not (isinstance(version, int) and version in READABLE_VERSIONS):
        raise ModelFileError(
            f"{path} has model format version {version}, this eigenspace reads versions "
            f"{', '.join(map(str, READABLE_VERSIONS))}; re-learn the model with this version"
        )
    try:
        layout = header.get("layout", "grid") if version >= 2 else "grid"
        if layout not in ("grid", "scattered"):
            raise ModelFileError(f"{path} is corrupt: layout {layout!r}")
        scattered = layout == "scattered"
        m = len(header["grid_shape"])
        nets = [str(n) for n in header["networks"]] if scattered else []
        expected = (
            ({"poses"} | {f"net_{n}" for n in nets})
            if scattered
            else {f"axis_{i}" for i in range(m)}
        ) | {
            "mean",
            "eigenvectors",
            "eigenvalues",
            "grid_points",
        }
        for optional in ("residual_rms", "block_points"):
            if header.get(optional) is True:
                expected.add(optional)
        registration = header.get("registration") if version >= 3 else None
        if registration is not None:
            if not isinstance(registration, dict):
                raise ModelFileError(f"{path} is corrupt: registration is not an object")
            expected.add("reference")
        missing = expected - set(arrays)
        if missing:
            raise ModelFileError(f"{path} is corrupt: missing arrays {sorted(missing)}")
        if _checksum({k: arrays[k] for k in expected}) != header["checksum"]:
            raise ModelFileError(f"{path} is corrupt: checksum mismatch")
        _validate_header(path, header, arrays)
        pf = header["prefilter"]
        return dict(
            image_shape=tuple(header["image_shape"]),
            axes=None if scattered else [arrays[f"axis_{i}"] for i in range(m)],
            poses=arrays["poses"] if scattered else None,
            networks={n: arrays[f"net_{n}"] for n in nets} if scattered else None,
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
            robust_min_residual=_optional_cut(path, header.get("robust_min_residual")),
            covariance_scale=_optional_scale(path, header.get("covariance_scale")),
            residual_range=_optional_range(path, header.get("residual_range")),
            edge_threshold=_optional_positive(path, "edge_threshold", header.get("edge_threshold")),
            face_threshold=_optional_positive(path, "face_threshold", header.get("face_threshold")),
            estimate=_estimate(path, header.get("estimate", "forward"), scattered),
            registration=registration,
            reference=arrays["reference"] if registration is not None else None,
        )
    except ModelFileError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
        raise ModelFileError(f"{path} is corrupt: bad header or arrays ({exc})") from None
