"""A user's object: its mesh and its own appearance, as trimesh reads them.

The file's appearance is kept: OBJ materials (``map_Kd`` texture images, or
``Kd`` colours), glTF/GLB base-colour textures and factors, PLY vertex or
face colours; ``texture_path`` overrides all of them with one image.

pybullet's TinyRenderer takes one texture per visual shape, so a mesh with
several materials becomes one body per material (one :class:`MeshPart`
each), rigidly attached to the first.  That keeps every texture at its own
resolution and the UVs exactly as the file gives them (an atlas would
resample the images and break UVs that tile outside [0, 1]).  Vertex and
face colours have no texture at all: they are baked into one generated
texture, each face owning a small cell painted with the barycentric blend of
its three vertex colours.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from .assets import cache_dir
from .camera import PIXEL_FOOTPRINT

if TYPE_CHECKING:
    import trimesh

__all__ = ["MeshPart", "UserObject", "check_window_on_object", "load_user_object"]

#: Longest side of a baked vertex-colour texture [texels].
_BAKE_MAX_PX = 4096


@dataclass(frozen=True)
class MeshPart:
    """One visual shape of a user object (one material).

    Attributes
    ----------
    vertices : ndarray of shape (3F, 3)
        Triangle corners [m], object frame (origin at the footprint's centre on the
        table, z up), three per face (unmerged: flat normals).
    uv : ndarray of shape (3F, 2) or None
        Texture coordinates per corner (OBJ convention: v = 0 is the image's bottom row).
    texture : Path or None
        Image file the renderer maps (a PNG in the asset cache).
    rgba : tuple of 4 floats
        Colour in [0, 1]; the renderer multiplies the texture by it.
    source : str
        Where the appearance came from, for the learn output.
    """

    vertices: NDArray[np.float64]
    uv: NDArray[np.float64] | None
    texture: Path | None
    rgba: tuple[float, float, float, float]
    source: str


@dataclass(frozen=True)
class UserObject:
    """A user mesh ready for the rig: its parts and its bounds [m] (object frame)."""

    parts: tuple[MeshPart, ...]
    bounds_m: NDArray[np.float64]  # (2, 3): lower and upper corner

    @property
    def appearance(self) -> str:
        """One line saying which texture(s) or colours the renderer uses."""
        seen: list[str] = []
        for part in self.parts:
            if part.source not in seen:
                seen.append(part.source)
        return "; ".join(seen)

    @property
    def textured(self) -> bool:
        """Whether any part carries a texture image (own, baked or ``--texture``)."""
        return any(part.texture is not None for part in self.parts)


def _fail(msg: str) -> ValueError:
    return ValueError(msg)


def _check_image(path: Path, what: str) -> None:
    from PIL import Image, UnidentifiedImageError

    if not path.is_file():
        raise FileNotFoundError(f"{what} {str(path)!r} does not exist")
    try:
        with Image.open(path) as im:
            im.load()
    except (OSError, UnidentifiedImageError, ValueError) as exc:
        raise _fail(f"could not read {what} {str(path)!r}: {exc}") from exc


def _obj_texture_files(path: Path) -> dict[str, Path]:
    """Material name -> ``map_Kd`` image of an OBJ's MTL files (raising if a file is missing)."""
    text = path.read_text(errors="replace")
    out: dict[str, Path] = {}
    for lib in re.findall(r"^\s*mtllib\s+(.+?)\s*$", text, flags=re.M):
        mtl = path.parent / lib
        if not mtl.is_file():
            raise FileNotFoundError(
                f"mesh {path.name!r} names material file {lib!r}, which does not exist "
                f"beside it (copy it there, or pass --texture IMAGE)"
            )
        current = ""
        for line in mtl.read_text(errors="replace").splitlines():
            m = re.match(r"^\s*newmtl\s+(.+?)\s*$", line)
            if m:
                current = m.group(1)
            m = re.match(r"^\s*map_Kd\s+(.+?)\s*$", line)
            if m:
                # options such as "-s 1 1 1" may precede the file name: it is the last token
                img = mtl.parent / m.group(1).split()[-1]
                _check_image(img, f"texture file of {mtl.name!r}")
                out[current] = img
    return out


def _cached_image_png(image: Any, label: str) -> Path:
    """Write a PIL image as an RGB PNG in the asset cache, keyed by its content."""
    rgb = image.convert("RGB")
    key = hashlib.sha1(rgb.tobytes() + repr(rgb.size).encode()).hexdigest()[:16]
    path = cache_dir() / f"user-tex-{key}.png"
    if not path.exists():
        tmp = path.with_suffix(f".{label}.tmp.png")
        rgb.save(tmp)
        tmp.replace(path)
    return path


def _bake_corner_colours(colours: NDArray[np.uint8], key: str) -> tuple[Path, NDArray[np.float64]]:
    """Bake (F, 3, 3) per-corner RGB into a texture; return it and (3F, 2) UVs.

    Face k owns an s x s cell; texel (a, b) of it holds the barycentric blend
    with weights (1 - a' - b', a', b'), a' = a / (s - 1), so the corners sit on
    texel centres and TinyRenderer's nearest-neighbour lookup reads the blend.
    """
    from PIL import Image

    n = len(colours)
    cols = int(np.ceil(np.sqrt(n)))
    s = int(np.clip(_BAKE_MAX_PX // max(cols, 1), 2, 8))
    rows = int(np.ceil(n / cols))
    if cols * s > _BAKE_MAX_PX * 2:
        raise _fail(f"too many coloured faces ({n}) to bake into a texture")
    W, H = cols * s, rows * s
    a = np.arange(s, dtype=np.float64) / (s - 1)
    wa, wb = np.meshgrid(a, a, indexing="xy")  # wa along columns (u), wb along rows
    w0 = np.clip(1.0 - wa - wb, 0.0, None)
    wsum = w0 + wa + wb
    weights = np.stack([w0, wa, wb], -1) / wsum[..., None]  # (s, s, 3)
    cells = np.einsum("yxc,fcr->fyxr", weights, colours.astype(np.float64))
    tiles = np.zeros((rows * cols, s, s, 3))
    tiles[:n] = cells
    img = tiles.reshape(rows, cols, s, s, 3).transpose(0, 2, 1, 3, 4).reshape(H, W, 3)
    k = np.arange(n)
    r, c = k // cols, k % cols
    u0 = (c * s + 0.5) / W
    u1 = (c * s + s - 0.5) / W
    v_top = 1.0 - (r * s + 0.5) / H  # image row r*s (v = 1 is the top row)
    v_low = 1.0 - (r * s + s - 0.5) / H
    uv = np.stack(
        [np.stack([u0, v_top], -1), np.stack([u1, v_top], -1), np.stack([u0, v_low], -1)], 1
    )
    path = cache_dir() / f"user-bake-{key}.png"
    if not path.exists():
        tmp = path.with_suffix(".tmp.png")
        Image.fromarray(np.clip(np.rint(img), 0, 255).astype(np.uint8)).save(tmp)
        tmp.replace(path)
    return path, uv.reshape(-1, 2)


def _parts_of(geom: trimesh.Trimesh, name: str, key: str, files: dict[str, Path]) -> MeshPart:
    """One :class:`MeshPart` from a trimesh geometry and its visual."""
    v = np.asarray(geom.vertices, dtype=np.float64)
    f = np.asarray(geom.faces)
    corners = v[f.reshape(-1)]
    vis: Any = geom.visual
    kind = getattr(vis, "kind", None)
    if kind == "texture":
        mat = vis.material
        uv = getattr(vis, "uv", None)
        image = getattr(mat, "image", None)
        if image is None:
            image = getattr(mat, "baseColorTexture", None)
        factor = getattr(mat, "baseColorFactor", None)
        # glTF multiplies the texture by baseColorFactor; an OBJ's Kd beside a map_Kd
        # is left out: trimesh writes Kd 0.4 by default, which would darken its own files
        rgba = (1.0, 1.0, 1.0, 1.0)
        if factor is not None:
            fa = np.asarray(factor, dtype=np.float64).ravel()
            fa = fa / 255.0 if fa.max() > 1.0 else fa
            rgba = (float(fa[0]), float(fa[1]), float(fa[2]), 1.0)
        if image is not None and uv is not None and len(uv) == len(v):
            tex = _cached_image_png(image, key)
            mname = str(getattr(mat, "name", None) or "")
            label = files[mname].name if mname in files else f"material {mname or 0}"
            src = f"{name}'s own texture {label} ({image.size[0]}x{image.size[1]} px)"
            return MeshPart(corners, np.asarray(uv, np.float64)[f.reshape(-1)], tex, rgba, src)
        diffuse = getattr(mat, "diffuse", None)
        if factor is None and diffuse is not None:
            d = np.asarray(diffuse, dtype=np.float64).ravel() / 255.0
            rgba = (float(d[0]), float(d[1]), float(d[2]), 1.0)
        return MeshPart(corners, None, None, rgba, f"{name}: uniform colour, no texture")
    if kind in ("vertex", "face"):
        if kind == "vertex":
            vc = np.asarray(vis.vertex_colors)[:, :3]
            cc = vc[f]  # (F, 3, 3)
        else:
            fc = np.asarray(vis.face_colors)[:, :3]
            cc = np.repeat(fc[:, None, :], 3, axis=1)
        if np.ptp(cc.reshape(-1, 3), axis=0).max() == 0:
            c0 = cc[0, 0] / 255.0
            rgba = (float(c0[0]), float(c0[1]), float(c0[2]), 1.0)
            return MeshPart(corners, None, None, rgba, f"{name}: uniform colour, no texture")
        tex, uv = _bake_corner_colours(cc.astype(np.uint8), key)
        return MeshPart(
            corners, uv, tex, (1.0, 1.0, 1.0, 1.0), f"{name}'s {kind} colours baked into {tex.name}"
        )
    main = np.asarray(getattr(vis, "main_color", (204, 204, 204, 255)), dtype=np.float64) / 255
    rgba = (float(main[0]), float(main[1]), float(main[2]), 1.0)
    return MeshPart(corners, None, None, rgba, f"{name}: uniform colour, no texture")


def load_user_object(
    mesh_path: str | Path, texture_path: str | Path | None = None, scale: float = 1.0
) -> UserObject:
    """Read a user mesh and its appearance; centre it on the table.

    Parameters
    ----------
    mesh_path : path
        Any mesh trimesh reads (OBJ with MTL, glTF/GLB, PLY, STL, ...).
    texture_path : path, optional
        One image that replaces the file's own appearance, mapped with the file's
        UVs (top-down planar UVs over the footprint when it has none).
    scale : float
        Factor from the file's units to metres (0.001 for a file in mm).

    Raises
    ------
    FileNotFoundError
        The mesh, a material file it names, a texture it names, or ``texture_path``
        does not exist.
    ValueError
        Not a mesh, no faces, or an image that cannot be read.
    """
    import trimesh

    path = Path(mesh_path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file {str(path)!r} does not exist")
    if not (np.isfinite(scale) and scale > 0):
        raise _fail(f"mesh scale must be positive, got {scale!r}")
    files: dict[str, Path] = {}
    if texture_path is not None:
        _check_image(Path(texture_path), "texture file")
    elif path.suffix.lower() == ".obj":
        files = _obj_texture_files(path)
    try:
        scene = trimesh.load_scene(str(path))
    except Exception as exc:  # trimesh raises many types for files it cannot parse
        raise _fail(f"could not read mesh {str(path)!r}: {exc}") from exc
    geoms = [g for g in scene.dump() if isinstance(g, trimesh.Trimesh) and len(g.faces) > 0]
    if not geoms:
        raise _fail(f"{str(path)!r} holds no triangles (not a mesh, or no faces)")
    st = path.stat()
    key = hashlib.sha1(f"{path.resolve()}|{st.st_mtime_ns}|{st.st_size}".encode()).hexdigest()[:12]
    parts = [_parts_of(g, path.name, f"{key}-{i}", files) for i, g in enumerate(geoms)]
    corners = np.concatenate([p_.vertices for p_ in parts]) * scale
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    shift = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    out: list[MeshPart] = []
    for part in parts:
        verts = part.vertices * scale + shift
        if texture_path is not None:
            uv = part.uv
            if uv is None:
                ext = np.maximum(hi[:2] - lo[:2], 1e-9)
                uv = (verts[:, :2] - (lo[:2] + shift[:2])) / ext
            tex = _cached_image_png(_open_rgb(Path(texture_path)), "override")
            src = f"--texture {Path(texture_path).name}"
            out.append(MeshPart(verts, uv, tex, (1.0, 1.0, 1.0, 1.0), src))
        else:
            out.append(MeshPart(verts, part.uv, part.texture, part.rgba, part.source))
    bounds = np.stack([lo + shift, hi + shift])
    return UserObject(tuple(out), bounds)


def _open_rgb(path: Path) -> Any:
    from PIL import Image

    with Image.open(path) as im:
        return im.convert("RGB")


def check_window_on_object(obj: UserObject, window_px: int) -> None:
    """Raise ValueError when the object is smaller than the window's footprint at q = 0.

    The window (``window_px`` pixels of 0.25 mm on the object's top at q = 0) must see
    the object only: over a table edge the appearance is the table's, not the object's.
    """
    side = window_px * PIXEL_FOOTPRINT
    ext = obj.bounds_m[1, :2] - obj.bounds_m[0, :2]
    if ext.min() < side:
        raise _fail(
            f"the object is {ext[0] * 1e3:.1f} x {ext[1] * 1e3:.1f} mm but the {window_px} px "
            f"window covers {side * 1e3:.0f} x {side * 1e3:.0f} mm at q = 0, so it would see "
            f"the table: use a smaller --window or a larger --mesh-scale"
        )
