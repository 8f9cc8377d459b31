"""Validation of an uploaded mesh before it is stored in the viewer's files folder."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from .files import MAX_MESH_BYTES, MESH_SUFFIXES, FileRefused, FilesFolder

__all__ = ["MAX_UPLOAD_FACES", "check_uploaded_mesh"]

#: Largest face count of an uploaded mesh.
MAX_UPLOAD_FACES = 2_000_000


def check_uploaded_mesh(
    name: str, content: bytes, folder: FilesFolder, *, max_bytes: int = MAX_MESH_BYTES
) -> Path:
    """Validate an uploaded mesh in memory, then store it in ``folder`` under its name.

    Refuses (:class:`FileRefused`, a ``ValueError`` with a message for the
    status line) a name the folder refuses (:meth:`FilesFolder.path_for`),
    files of an unsupported type, empty or larger than ``max_bytes``, that
    trimesh cannot read, or that hold no faces, non-finite vertices or more
    than :data:`MAX_UPLOAD_FACES` faces. Nothing is written for a refused file.

    Returns
    -------
    Path
        The stored file, inside ``folder``.
    """
    text = str(name).strip()
    suffix = Path(text).suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise FileRefused(f"unsupported mesh file {text!r}: use OBJ, STL, PLY or GLB")
    folder.path_for(text, suffixes=MESH_SUFFIXES)  # the name, before any parsing
    size = len(content)
    if size == 0:
        raise FileRefused(f"the uploaded file {text!r} is empty")
    if size > max_bytes:
        raise FileRefused(
            f"the uploaded file {text!r} is {size / 2**20:.1f} MiB; the limit is "
            f"{max_bytes / 2**20:.0f} MiB"
        )
    import trimesh

    try:
        mesh = trimesh.load(io.BytesIO(content), file_type=suffix[1:], force="mesh")
    except Exception as exc:  # trimesh raises many types on bad files
        raise FileRefused(f"could not read {text!r} as a mesh: {exc}") from None
    faces = getattr(mesh, "faces", None)
    verts = getattr(mesh, "vertices", None)
    if faces is None or verts is None or len(faces) == 0:
        raise FileRefused(f"{text!r} holds no triangles")
    if len(faces) > MAX_UPLOAD_FACES:
        raise FileRefused(f"{text!r} has {len(faces)} faces; the limit is {MAX_UPLOAD_FACES}")
    if not np.all(np.isfinite(np.asarray(verts))):
        raise FileRefused(f"{text!r} has NaN or infinite vertex coordinates")
    return folder.write_upload(text, content, suffixes=MESH_SUFFIXES, max_bytes=max_bytes)
