"""Files the program reads at run time (URDFs, meshes, textures), shipped inside the package.

Everything below this folder is package data (``[tool.setuptools.package-data]``
in ``pyproject.toml``), so a wheel, ``pip install .``, an editable install and a
checkout on ``PYTHONPATH`` all carry the same files. Code finds them with
:func:`asset_path`, never with paths relative to the checkout. pybullet and
other C libraries need a real file, so from a zipped install the folder is
extracted once per process into a temporary directory, whole, so that a URDF's
relative references (meshes, textures) still resolve.
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import tempfile
from importlib import resources
from importlib.abc import Traversable
from pathlib import Path, PurePosixPath

__all__ = ["AssetMissing", "asset_path"]


class AssetMissing(FileNotFoundError):
    """A file the program needs is not in this installation (a broken or partial install).

    A ``FileNotFoundError``, so the command line reports it as one line (exit status 2).
    """


_extracted = contextlib.ExitStack()
atexit.register(_extracted.close)


def _copy_tree(src: Traversable, dst: Path) -> None:
    dst.mkdir(parents=True, exist_ok=True)
    for entry in src.iterdir():
        if entry.is_dir():
            if entry.name != "__pycache__":
                _copy_tree(entry, dst / entry.name)
        elif not entry.name.endswith((".py", ".pyc")):
            (dst / entry.name).write_bytes(entry.read_bytes())


@functools.cache
def _root() -> Path:
    """The data folder as a real directory (a temporary copy if the package is zipped)."""
    root = resources.files(__name__)
    if isinstance(root, Path):
        return root
    # ``resources.as_file`` extracts directories only from Python 3.12 on; the
    # project supports 3.11, so the tree is copied here, once, and removed at exit.
    tmp = Path(_extracted.enter_context(tempfile.TemporaryDirectory(prefix="eigenservo-data-")))
    _copy_tree(root, tmp)
    return tmp


def asset_path(relative: str) -> Path:
    """A real file path for a shipped asset, valid for the life of the process.

    Parameters
    ----------
    relative : str
        POSIX path relative to the data folder, e.g. ``"robot/scara.urdf"``
        (the file ``rig/data/robot/scara.urdf`` of the source tree).

    Returns
    -------
    pathlib.Path
        An existing file or directory.

    Raises
    ------
    ValueError
        If ``relative`` is absolute or leaves the data folder (``..``).
    AssetMissing
        If this installation does not contain the asset.
    """
    parts = PurePosixPath(relative).parts
    if not parts or PurePosixPath(relative).is_absolute() or ".." in parts:
        raise ValueError(
            f"asset path {relative!r} must be relative to the package's data folder, "
            "without '..' (e.g. 'robot/scara.urdf')"
        )
    path = _root().joinpath(*parts)
    if not path.exists():
        raise AssetMissing(
            f"the file {relative!r} is missing from this eigenservo installation "
            f"(looked in {_root()}); reinstall the package, or from a checkout "
            f"restore rig/data/{relative}"
        )
    return path
