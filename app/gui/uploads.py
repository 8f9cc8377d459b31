"""Validation of an uploaded mesh before it is stored in the viewer's files folder.

Two kinds of upload:

* one mesh file (OBJ, STL, PLY, GLB, ...): a GLB carries its own textures;
* a ZIP bundle of a mesh with the files it names (an OBJ with its MTL and
  ``map_Kd`` images, as trimesh exports it): the browser's upload button
  takes one file, and an OBJ without its MTL and images would lose its
  appearance (a uniform object the window cannot position on).

A bundle is unpacked into a folder named after the ZIP and read by the same
reader ``eigenservo learn --mesh`` uses (:func:`rig.user_mesh.load_user_object`),
so a missing or unreadable texture is refused here, not at learning time.
"""

from __future__ import annotations

import io
import shutil
import tempfile
import zipfile
from pathlib import Path, PurePosixPath

import numpy as np

from .files import MAX_MESH_BYTES, MESH_SUFFIXES, TEXTURE_SUFFIXES, FileRefused, FilesFolder

__all__ = ["BUNDLE_SUFFIXES", "MAX_BUNDLE_FILES", "MAX_UPLOAD_FACES", "check_uploaded_mesh"]

#: Largest face count of an uploaded mesh.
MAX_UPLOAD_FACES = 2_000_000
#: An upload of one of these is a bundle: a mesh and its material and texture files.
BUNDLE_SUFFIXES: tuple[str, ...] = (".zip",)
#: Most files in a bundle.
MAX_BUNDLE_FILES = 64
_COMPANION_SUFFIXES = (".mtl", ".bin", *TEXTURE_SUFFIXES)


def check_uploaded_mesh(
    name: str, content: bytes, folder: FilesFolder, *, max_bytes: int = MAX_MESH_BYTES
) -> Path:
    """Validate an uploaded mesh (or a ZIP bundle of one) in memory, then store it in ``folder``.

    Refuses (:class:`FileRefused`, a ``ValueError`` with a message for the
    status line) a name the folder refuses (:meth:`FilesFolder.path_for`),
    files of an unsupported type, empty or larger than ``max_bytes``, that
    trimesh cannot read, or that hold no faces, non-finite vertices or more
    than :data:`MAX_UPLOAD_FACES` faces; for a bundle also one that holds no
    mesh or several, a file of another kind, a path out of the bundle, or a
    material or texture the mesh names that is missing or cannot be read.
    Nothing is written for a refused file.

    Returns
    -------
    Path
        The stored mesh file, inside ``folder`` (for a bundle, inside its folder).
    """
    text = str(name).strip()
    suffix = Path(text).suffix.lower()
    if suffix in BUNDLE_SUFFIXES:
        return _store_bundle(text, content, folder, max_bytes=max_bytes)
    if suffix not in MESH_SUFFIXES:
        raise FileRefused(
            f"unsupported mesh file {text!r}: use OBJ, STL, PLY or GLB, or a ZIP of an OBJ "
            f"with its MTL and texture images"
        )
    folder.path_for(text, suffixes=MESH_SUFFIXES)  # the name, before any parsing
    _check_size(text, len(content), max_bytes)
    import trimesh

    try:
        mesh = trimesh.load(io.BytesIO(content), file_type=suffix[1:], force="mesh")
    except Exception as exc:  # trimesh raises many types on bad files
        raise FileRefused(f"could not read {text!r} as a mesh: {exc}") from None
    _check_geometry(text, mesh)
    return folder.write_upload(text, content, suffixes=MESH_SUFFIXES, max_bytes=max_bytes)


def _check_size(text: str, size: int, max_bytes: int) -> None:
    if size == 0:
        raise FileRefused(f"the uploaded file {text!r} is empty")
    if size > max_bytes:
        raise FileRefused(
            f"the uploaded file {text!r} is {size / 2**20:.1f} MiB; the limit is "
            f"{max_bytes / 2**20:.0f} MiB"
        )


def _check_geometry(text: str, mesh: object) -> None:
    faces = getattr(mesh, "faces", None)
    verts = getattr(mesh, "vertices", None)
    if faces is None or verts is None or len(faces) == 0:
        raise FileRefused(f"{text!r} holds no triangles")
    if len(faces) > MAX_UPLOAD_FACES:
        raise FileRefused(f"{text!r} has {len(faces)} faces; the limit is {MAX_UPLOAD_FACES}")
    if not np.all(np.isfinite(np.asarray(verts))):
        raise FileRefused(f"{text!r} has NaN or infinite vertex coordinates")


def _bundle_members(text: str, archive: zipfile.ZipFile, max_bytes: int) -> dict[str, bytes]:
    """File name -> content of a bundle's files (folders inside the ZIP flattened)."""
    infos = [i for i in archive.infolist() if not i.is_dir()]
    if len(infos) > MAX_BUNDLE_FILES:
        raise FileRefused(f"{text!r} holds {len(infos)} files; the limit is {MAX_BUNDLE_FILES}")
    if sum(i.file_size for i in infos) > max_bytes:
        raise FileRefused(f"{text!r} unpacks to more than {max_bytes / 2**20:.0f} MiB")
    out: dict[str, bytes] = {}
    for info in infos:
        parts = PurePosixPath(info.filename.replace("\\", "/")).parts
        if not parts or ".." in parts or info.filename.startswith("/"):
            raise FileRefused(f"{text!r} holds the path {info.filename!r} out of the bundle")
        base = parts[-1]
        if base.startswith(".") or "__MACOSX" in parts:
            continue  # hidden files and the Finder's resource forks
        kind = Path(base).suffix.lower()
        if kind not in (*MESH_SUFFIXES, *_COMPANION_SUFFIXES):
            raise FileRefused(
                f"{text!r} holds {base!r}: a bundle holds one mesh and its MTL, BIN and "
                f"PNG/JPEG files only"
            )
        if base in out:
            raise FileRefused(f"{text!r} holds two files named {base!r}")
        out[base] = archive.read(info)
    return out


def _store_bundle(text: str, content: bytes, folder: FilesFolder, *, max_bytes: int) -> Path:
    from rig.user_mesh import load_user_object

    stem = Path(text).stem
    folder.check_name(text, suffixes=BUNDLE_SUFFIXES)
    _check_size(text, len(content), max_bytes)
    try:
        with zipfile.ZipFile(io.BytesIO(content)) as archive:
            members = _bundle_members(text, archive, max_bytes)
    except zipfile.BadZipFile as exc:
        raise FileRefused(f"could not read {text!r} as a ZIP bundle: {exc}") from None
    meshes = [n for n in members if Path(n).suffix.lower() in MESH_SUFFIXES]
    if len(meshes) != 1:
        raise FileRefused(
            f"{text!r} holds {len(meshes)} meshes ({', '.join(meshes) or 'none'}); a bundle "
            f"holds one mesh and its material and texture files"
        )
    root = folder.ensure()
    target = root / stem
    if target.is_symlink() or (target.exists() and not target.is_dir()):
        raise FileRefused(f"{stem!r} in the files folder is not a folder: refused")
    tmp = Path(tempfile.mkdtemp(prefix=f".{stem}.", suffix=".part", dir=root))
    try:
        for base, data in members.items():
            (tmp / base).write_bytes(data)
        try:
            obj = load_user_object(tmp / meshes[0])
        except (FileNotFoundError, ValueError) as exc:
            raise FileRefused(f"{text!r}: {exc}".replace(str(tmp) + "/", "")) from None
        faces = sum(len(p.vertices) // 3 for p in obj.parts)  # 3 vertices per face
        if faces > MAX_UPLOAD_FACES:
            raise FileRefused(f"{text!r} has {faces} faces; the limit is {MAX_UPLOAD_FACES}")
        if target.exists():  # a new upload of the same bundle replaces the old one
            shutil.rmtree(target)
        tmp.rename(target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return target / meshes[0]
