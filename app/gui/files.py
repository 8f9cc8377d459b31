"""The one folder the viewer reads and writes (models, uploaded meshes and textures).

A web page can type anything into a text field, so a name coming from the GUI
is never a path: :meth:`FilesFolder.path_for` accepts a bare file name with
an expected suffix and refuses (:class:`FileRefused`, a ``ValueError`` whose
message is fit for the status line) absolute paths, separators, ``..``,
hidden names and a name that is a symlink leading out of the folder.
:meth:`FilesFolder.write_upload` adds a size limit and writes atomically
(temporary file in the folder, then ``os.replace``, which replaces a link
rather than following it), so a refused upload leaves nothing behind.

    folder = FilesFolder.at("eigenservo-files")
    path = folder.path_for("pcb.npz", suffixes=MODEL_SUFFIXES)
    stored = folder.write_upload("part.stl", data, suffixes=MESH_SUFFIXES,
                                 max_bytes=MAX_MESH_BYTES)
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "DEFAULT_FOLDER",
    "MAX_MESH_BYTES",
    "MAX_TEXTURE_BYTES",
    "MESH_SUFFIXES",
    "MODEL_SUFFIXES",
    "TEXTURE_SUFFIXES",
    "FileRefused",
    "FilesFolder",
]

#: Folder used when ``eigenservo serve --files`` is not given (relative to the working directory).
DEFAULT_FOLDER = "eigenservo-files"
MODEL_SUFFIXES: tuple[str, ...] = (".npz",)
MESH_SUFFIXES: tuple[str, ...] = (".obj", ".stl", ".ply", ".glb", ".gltf", ".off")
TEXTURE_SUFFIXES: tuple[str, ...] = (".png", ".jpg", ".jpeg")
#: Largest uploaded mesh [bytes] and texture [bytes].
MAX_MESH_BYTES = 64 * 2**20
MAX_TEXTURE_BYTES = 16 * 2**20


class FileRefused(ValueError):
    """A file name or upload the viewer will not read or write (the message says why)."""


@dataclass(frozen=True)
class FilesFolder:
    """The viewer's files folder.

    Attributes
    ----------
    root : Path
        The folder, resolved (symlinks in its own path are the user's choice
        and are followed once, here).
    """

    root: Path

    @classmethod
    def at(cls, folder: str | Path) -> FilesFolder:
        """The folder ``folder``; it is created by the first write (:meth:`ensure`).

        Raises
        ------
        ValueError
            If ``folder`` exists and is not a directory.
        """
        p = Path(folder).expanduser()
        if p.exists() and not p.is_dir():
            raise ValueError(f"--files {str(folder)!r} is not a folder")
        return cls(p.resolve())

    def ensure(self) -> Path:
        """Create the folder if missing; return it."""
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise FileRefused(f"cannot create the files folder {self.root}: {exc}") from None
        return self.root

    def check_name(self, name: str, *, suffixes: tuple[str, ...]) -> str:
        """``name`` stripped, if it is a bare file name with one of ``suffixes``.

        Raises
        ------
        FileRefused
            For an empty name, a path (absolute, with ``/`` or ``\\``), ``.``,
            ``..``, a hidden name, a control character or another suffix.
        """
        text = str(name).strip()
        kinds = ", ".join(suffixes)
        if not text:
            raise FileRefused(f"a file name is needed ({kinds}) in the folder {self.root}")
        if "/" in text or "\\" in text or os.path.isabs(text):
            raise FileRefused(
                f"{text!r} is a path: give a file name only (files live in {self.root})"
            )
        if text in (".", "..") or text.startswith("."):
            raise FileRefused(f"{text!r} is not a usable file name (no leading '.')")
        if any(ord(c) < 32 for c in text):
            raise FileRefused(f"{text!r} holds a control character")
        if Path(text).suffix.lower() not in suffixes:
            raise FileRefused(f"{text!r}: the file must end in {kinds}")
        return text

    def path_for(self, name: str, *, suffixes: tuple[str, ...], must_exist: bool = False) -> Path:
        """The path of the file ``name`` in the folder, after :meth:`check_name`.

        Raises
        ------
        FileRefused
            If the name is refused, or the folder's entry of that name is a
            symlink to somewhere outside the folder or not a regular file.
        FileNotFoundError
            If ``must_exist`` and there is no such file.
        """
        text = self.check_name(name, suffixes=suffixes)
        path = self.root / text
        if path.is_symlink() or path.exists():
            target = path.resolve()
            if not target.is_relative_to(self.root):
                raise FileRefused(f"{text!r} is a link out of the folder {self.root}: refused")
            if target.exists() and not target.is_file():
                raise FileRefused(f"{text!r} is not a regular file")
        if must_exist and not path.is_file():
            raise FileNotFoundError(f"no file {text!r} in the folder {self.root}")
        return path

    def write_upload(
        self, name: str, content: bytes, *, suffixes: tuple[str, ...], max_bytes: int
    ) -> Path:
        """Store an uploaded file under its (checked) name, atomically.

        Raises
        ------
        FileRefused
            If the name is refused (:meth:`path_for`), the content is empty or
            larger than ``max_bytes``.
        """
        path = self.path_for(name, suffixes=suffixes)
        size = len(content)
        if size == 0:
            raise FileRefused(f"the uploaded file {path.name!r} is empty")
        if size > max_bytes:
            raise FileRefused(
                f"the uploaded file {path.name!r} is {size / 2**20:.1f} MiB; the limit is "
                f"{max_bytes / 2**20:.0f} MiB"
            )
        self.ensure()
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=self.root)
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(content)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path
