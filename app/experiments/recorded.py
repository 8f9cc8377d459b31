"""Learning sets on disk: a folder of PNG images and ``poses.csv`` (reader, writer, fit).

The format (documented in the README, "Learning sets on disk")::

    poses.csv            file,x_mm,y_mm
                         img_00000.png,-10,-10
                         img_00001.png,-10,-9
    img_00000.png ...    one image per row

- ``poses.csv`` has a ``file`` column (a file name in the folder) and one
  column per DOF named with its unit: ``x_mm, y_mm, z_mm, theta_deg, rx_deg,
  ry_deg, rz_deg`` (any subset, in any column order).  The value is the
  displacement of the hand from the desired pose at which the image was taken.
- Images are PNG, 8- or 16-bit, grey or colour, all of one size.  Colour is
  turned into grey with OpenCV's ``COLOR_BGR2GRAY`` weights (0.299 R + 0.587 G
  + 0.114 B, rounded); an alpha channel is dropped; 16-bit values become 8-bit
  by ``>> 8`` (the high byte).
- A set whose poses form a full tensor grid (every combination of the distinct
  values per DOF, each once) is a grid set and learns like ``eigenservo
  learn`` (a B-spline manifold); the row order does not matter.  Any other
  set is scattered and learns with ``eigenspace.fit(poses=...)`` (a
  regularization network over the samples; its learned box is their bounding box).

This module imports numpy, OpenCV and eigenspace only (never pybullet), so a
user without the simulator can learn from and locate in recorded images.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from .config import DOF_COLUMNS, DOF_NAMES
from .errors import ConfigError

__all__ = [
    "COLUMNS",
    "POSES_FILE",
    "RecordedSet",
    "RecordedSetError",
    "SetWriter",
    "column_values",
    "cut_window",
    "fit_recorded",
    "grid_order",
    "read_image",
    "read_set",
    "to_grey",
    "write_set",
]

POSES_FILE = "poses.csv"
RECORDED_KEY = "eigenservo_recorded"
#: DOF -> (poses.csv column, factor from SI (m, rad) to the column's unit)
COLUMNS = DOF_COLUMNS
_BY_COLUMN = {col: dof for dof, (col, _) in COLUMNS.items()}


class RecordedSetError(ConfigError):
    """A learning-set folder or image that cannot be read (one line, naming the file)."""


@dataclass(frozen=True)
class RecordedSet:
    """A learning set read from a folder.

    Attributes
    ----------
    folder : Path
    files : tuple of str
        Image file names, in the order of ``q`` and ``images``.
    dofs : tuple of str
        DOF names, in ``DOF_NAMES`` order.
    q : ndarray of shape (M, m)
        Displacements in SI units (metres, radians).
    images : ndarray of shape (M, H, W) uint8
    """

    folder: Path
    files: tuple[str, ...]
    dofs: tuple[str, ...]
    q: np.ndarray
    images: np.ndarray


def read_image(path: str | Path) -> np.ndarray:
    """Read an image file as (H, W) uint8 grey (conversions in the module docstring).

    Raises
    ------
    RecordedSetError
        Missing file, or not an image OpenCV can read.
    """
    p = Path(path)
    if not p.is_file():
        raise RecordedSetError(f"image {str(p)!r} does not exist")
    img: np.ndarray | None = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise RecordedSetError(f"{str(p)!r} is not an image (OpenCV cannot read it)")
    return to_grey(img, repr(str(p)))


def to_grey(img: np.ndarray, what: str) -> np.ndarray:
    """A decoded image (OpenCV's BGR/BGRA or grey, 8 or 16 bit) -> (H, W) uint8 grey.

    The conversions of the module docstring; ``what`` names the image in errors.
    """
    if img.dtype == np.uint16:
        img = np.right_shift(img, 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise RecordedSetError(f"{what} has {img.dtype} pixels: use 8- or 16-bit images")
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = img[:, :, :3]
        if img.shape[2] == 3:
            img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_BGR2GRAY)
        elif img.shape[2] == 1:
            img = img[:, :, 0]
        else:
            raise RecordedSetError(f"{what} has {img.shape[2]} channels: use grey or colour")
    return np.ascontiguousarray(img)


def column_values(q: np.ndarray, dofs: Sequence[str]) -> np.ndarray:
    """SI displacements (..., m) -> the values in the poses.csv units (mm, deg)."""
    factors = np.array([COLUMNS[d][1] for d in dofs])
    return np.asarray(q, dtype=float) * factors


def _read_poses(folder: Path) -> tuple[list[str], tuple[str, ...], np.ndarray]:
    path = folder / POSES_FILE
    if not path.is_file():
        raise RecordedSetError(f"{str(folder)!r} has no {POSES_FILE}")
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise RecordedSetError(f"{path} is empty")
    header = [h.strip() for h in rows[0]]
    if "file" not in header:
        raise RecordedSetError(f"{path} has no 'file' column (columns: {', '.join(header)})")
    unknown = [h for h in header if h != "file" and h not in _BY_COLUMN]
    if unknown:
        raise RecordedSetError(
            f"{path}: unknown column(s) {', '.join(unknown)} (use file and "
            f"{', '.join(c for c, _ in COLUMNS.values())})"
        )
    if len(set(header)) != len(header):
        raise RecordedSetError(f"{path} repeats a column")
    dofs = tuple(d for d in DOF_NAMES if COLUMNS[d][0] in header)
    if not dofs:
        raise RecordedSetError(f"{path} has no DOF column (e.g. x_mm, y_mm, theta_deg)")
    idx_file = header.index("file")
    idx = [header.index(COLUMNS[d][0]) for d in dofs]
    files: list[str] = []
    values = np.empty((len(rows) - 1, len(dofs)))
    for n, row in enumerate(rows[1:]):
        line = n + 2
        if len(row) != len(header):
            raise RecordedSetError(
                f"{path} line {line}: {len(row)} values, the header has {len(header)}"
            )
        name = row[idx_file].strip()
        if not name:
            raise RecordedSetError(f"{path} line {line}: empty file name")
        files.append(name)
        for j, (i, d) in enumerate(zip(idx, dofs, strict=True)):
            try:
                v = float(row[i])
            except ValueError:
                raise RecordedSetError(
                    f"{path} line {line}: {COLUMNS[d][0]}={row[i]!r} is not a number"
                ) from None
            if not math.isfinite(v):
                raise RecordedSetError(f"{path} line {line}: {COLUMNS[d][0]}={row[i]!r}")
            values[n, j] = v / COLUMNS[d][1]
    if not files:
        raise RecordedSetError(f"{path} has no rows")
    seen: dict[str, int] = {}
    for n, name in enumerate(files):
        if name in seen:
            raise RecordedSetError(
                f"{path}: file {name!r} on lines {seen[name] + 2} and {n + 2} (each image once)"
            )
        seen[name] = n
    return files, dofs, values


def read_set(folder: str | Path) -> RecordedSet:
    """Read a learning-set folder (``poses.csv`` and its images).

    Raises
    ------
    RecordedSetError
        No folder or poses.csv, a malformed poses.csv (missing column,
        non-numeric value, duplicate file), a missing or non-image file, or
        images of different sizes.
    """
    root = Path(folder)
    if not root.is_dir():
        raise RecordedSetError(f"learning-set folder {str(root)!r} does not exist")
    files, dofs, q = _read_poses(root)
    images: list[np.ndarray] = []
    for name in files:
        img = read_image(root / name)
        if images and img.shape != images[0].shape:
            raise RecordedSetError(
                f"{name} is {img.shape[1]}x{img.shape[0]} px but {files[0]} is "
                f"{images[0].shape[1]}x{images[0].shape[0]} px (all images of one size)"
            )
        images.append(img)
    return RecordedSet(root, tuple(files), dofs, q, np.stack(images))


def grid_order(q: np.ndarray) -> tuple[tuple[np.ndarray, ...], np.ndarray] | None:
    """The tensor grid the poses form, or None if they are scattered.

    Parameters
    ----------
    q : ndarray of shape (M, m)

    Returns
    -------
    (axes, order) or None
        ``axes``: the sorted distinct values per DOF; ``order``: (M,) row
        indices of ``q`` in C order over the axes (last DOF fastest).  None
        unless every combination of the axes' values occurs exactly once.
    """
    q = np.asarray(q, dtype=float)
    axes, codes = [], []
    for j in range(q.shape[1]):
        values, inverse = np.unique(q[:, j], return_inverse=True)
        axes.append(values)
        codes.append(inverse.ravel())
    shape = tuple(a.size for a in axes)
    if math.prod(shape) != len(q):
        return None
    flat = np.ravel_multi_index(tuple(codes), shape)
    if np.unique(flat).size != len(q):
        return None
    order = np.empty(len(q), dtype=np.intp)
    order[flat] = np.arange(len(q))
    return tuple(axes), order


def cut_window(
    images: np.ndarray, window_px: int, center_px: tuple[int, int] | None = None
) -> np.ndarray:
    """Cut the square window out of (M, H, W) images.

    ``center_px`` = (x, y) of the window's centre in image pixels (column,
    row); None: the images must be the window already (H = W = window_px).
    """
    _, h, w = images.shape
    if center_px is None:
        if (h, w) != (window_px, window_px):
            raise RecordedSetError(
                f"the images are {w}x{h} px, not the {window_px} px window: give --window-at X,Y "
                "to cut the window out of them"
            )
        return images
    x, y = center_px
    u0, v0 = x - window_px // 2, y - window_px // 2
    if u0 < 0 or v0 < 0 or u0 + window_px > w or v0 + window_px > h:
        raise RecordedSetError(
            f"a {window_px} px window centred at {x},{y} does not fit in the {w}x{h} px images"
        )
    return np.ascontiguousarray(images[:, v0 : v0 + window_px, u0 : u0 + window_px])


class SetWriter:
    """Writes a learning set one image at a time: the PNG, then its ``poses.csv`` row, flushed.

    At any moment (a robot that disconnects mid-acquisition, a crash) the
    folder is a valid learning set of the images taken so far.

    Parameters
    ----------
    folder : path
        Created if needed; an existing ``poses.csv`` is replaced.
    dofs : sequence of str
        The DOFs of the poses (``DOF_NAMES`` order), one column each.
    """

    def __init__(self, folder: str | Path, dofs: Sequence[str]) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.dofs = tuple(dofs)
        #: images written so far
        self.count = 0
        self._fh = open(self.folder / POSES_FILE, "w", newline="")
        self._csv = csv.writer(self._fh)
        self._csv.writerow(["file", *(COLUMNS[d][0] for d in self.dofs)])
        self._fh.flush()

    @property
    def poses_path(self) -> Path:
        return self.folder / POSES_FILE

    def add(self, image: np.ndarray, q: np.ndarray, name: str | None = None) -> str:
        """Write one (H, W) uint8 image taken at SI displacement ``q`` (m,); returns its name."""
        name = name if name is not None else f"img_{self.count:05d}.png"
        if not cv2.imwrite(str(self.folder / name), np.ascontiguousarray(image)):
            raise OSError(f"could not write {str(self.folder / name)!r}")
        # repr precision: reading the row back gives the same floats
        values = column_values(np.asarray(q, dtype=float).reshape(-1), self.dofs)
        self._csv.writerow([name, *(repr(float(v)) for v in values)])
        self._fh.flush()
        self.count += 1
        return name

    def close(self) -> None:
        self._fh.close()

    def __enter__(self) -> SetWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_set(
    folder: str | Path,
    images: np.ndarray,
    q: np.ndarray,
    dofs: Sequence[str],
    *,
    files: Sequence[str] | None = None,
) -> Path:
    """Write images (M, H, W) uint8 and their SI displacements (M, m) as a learning set.

    Returns the path of ``poses.csv``.  Values are written with ``repr``
    precision so that reading them back gives the same floats.
    """
    images = np.asarray(images)
    q = np.asarray(q, dtype=float)
    names = list(files) if files is not None else [f"img_{i:05d}.png" for i in range(len(q))]
    if not (len(images) == len(q) == len(names)):
        raise ValueError(f"{len(images)} images, {len(q)} poses and {len(names)} file names")
    with SetWriter(folder, dofs) as writer:
        for name, img, row in zip(names, images, q, strict=True):
            writer.add(img, row, name)
    return writer.poses_path


def fit_recorded(
    recorded: RecordedSet,
    *,
    window_px: int | None = None,
    window_at_px: tuple[int, int] | None = None,
    dims: int = 15,
    prefilter: dict[str, Any] | None = None,
    density: int | None = None,
    seed: int = 0,
    follow_margin_px: int = 0,
) -> Any:
    """Fit an eigenspace model to a recorded set (a grid as ``eigenservo learn`` does).

    Parameters
    ----------
    recorded : RecordedSet
    window_px : int, optional
        Window side; default the images' side (they must be square then).
    window_at_px : (x, y), optional
        Centre of the window in the images (for images larger than the window).
    dims, prefilter, density, seed
        As for ``eigenspace.fit`` (quadratic B-spline, the paper's).
    follow_margin_px : int
        More than 0: the window follows the object within this margin
        (``eigenspace.Registration``; a scattered set): the model learns from, and
        locates, the window plus the margin on each side cut from the images.

    Returns
    -------
    eigenspace.EigenspaceModel
        Axes in metres / radians; metadata ``dofs`` and the set's description.

    Raises
    ------
    RecordedSetError
        A window that does not fit, too few images for ``dims``, a grid DOF
        with fewer than 3 values, scattered poses ``eigenspace.fit`` refuses.
    """
    import eigenspace

    grid = grid_order(recorded.q)
    if grid is not None:
        axes, order = grid
        for d, a in zip(recorded.dofs, axes, strict=True):
            if a.size < 3:
                raise RecordedSetError(
                    f"{COLUMNS[d][0]} has {a.size} distinct value(s): a quadratic manifold "
                    "needs >= 3"
                )
    else:
        order = np.arange(len(recorded.q))
        # a scattered set: the rows as they are; fit checks the poses (duplicates, spread)
        for d, col in zip(recorded.dofs, recorded.q.T, strict=True):
            if np.ptp(col) == 0:
                raise RecordedSetError(
                    f"{COLUMNS[d][0]} has one value in every row of {recorded.folder / POSES_FILE}"
                    ": drop the column or vary it"
                )
    _, h, w = recorded.images.shape
    margin = int(follow_margin_px)
    if margin < 0 or (margin and grid is not None):
        raise RecordedSetError(
            f"--follow {margin}: a window that follows the object needs a margin > 0 and a "
            "scattered set (its poses.csv rows not a grid)"
        )
    if window_px is None:
        window_px = (min(h, w) if window_at_px is not None else w) - 2 * margin
    if len(recorded.q) <= dims:
        raise RecordedSetError(f"dims={dims} needs more than the {len(recorded.q)} images")
    images = cut_window(recorded.images[order], window_px + 2 * margin, window_at_px)
    meta = {
        "dofs": list(recorded.dofs),
        RECORDED_KEY: {
            "folder": str(recorded.folder),
            "images": len(recorded.q),
            "window_px": window_px,
            "window_at_px": list(window_at_px) if window_at_px is not None else None,
            "follow_margin_px": margin,
            "layout": "grid" if grid is not None else "scattered",
        },
    }
    if grid is None:
        try:
            return eigenspace.fit(
                images, poses=recorded.q, dims=dims, prefilter=prefilter, metadata=meta, seed=seed,
                registration=eigenspace.Registration(window_px) if margin else None,
            )
        except eigenspace.EigenspaceError as exc:
            raise RecordedSetError(f"{recorded.folder / POSES_FILE}: {exc}") from None
    return eigenspace.fit(
        images, grid[0], dims=dims, order=2, density=density, prefilter=prefilter, metadata=meta,
        seed=seed,
    )  # fmt: skip
