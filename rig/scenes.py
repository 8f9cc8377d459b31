"""The paper's objects, each a pure function of a seed, and user meshes.

Object frame: origin at the object's centre on the table (z = 0 at its
base), z up. Each builder returns a :class:`SceneBuild` saying where the
camera window must look at q = 0 (``look_point``, object frame, on the top
surface) and how the scene is lit. Textures are drawn with OpenCV at about
25 texels/mm (window pixels are 0.25 mm, rendered at 0.25/supersample mm;
TinyRenderer samples textures nearest-neighbour, so the texture is finer than
a rendered pixel and band-limited by a small blur).

Why one module of ~750 lines: the three scene builders share the texture
and mesh drawing helpers and the caching by seed; a user's own meshes are
read in ``rig.user_mesh``.
"""

from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
from numpy.typing import NDArray

from .bullet import pybullet as p

if TYPE_CHECKING:
    import trimesh

from .assets import (
    atomic_write,
    blurred_png,
    cache_dir,
    cached_obj,
    cached_png,
    obj_text,
    planar_uv,
)
from .user_mesh import load_user_object

__all__ = ["SceneBuild", "build_scene", "hole_slot_features"]


@dataclass
class SceneBuild:
    """What a scene builder made in a pybullet client."""

    body: int  # the object's body id (moves with the turntable)
    look_point: NDArray[np.float64]  # (3,) object frame [m]
    T_world_object: NDArray[np.float64]  # (4, 4) at rest (turntable angle 0)
    ambient: float = 0.12
    diffuse: float = 0.88
    specular: float = 0.15
    top_half_extents: tuple[float, float] | None = None
    # (hx, hy) [m] of the object's flat top face (centred, at look_point z): while the
    # window's footprint lies inside it, the bodies under the object cannot be seen
    turntable_body: int | None = None
    turntable_center: NDArray[np.float64] | None = None  # (3,) world [m], axis +z
    extra_bodies: list[tuple[int, NDArray[np.float64]]] = field(default_factory=list)
    # (body id, T_object_body) for bodies rigidly attached to the object
    textures: dict[int, str] = field(default_factory=dict)  # body id -> texture file
    hidden_in_window: list[int] = field(default_factory=list)
    # bodies the window never sees (under the object): left out of window renders for speed


OBJECT_XY = np.array([0.50, 0.0])  # where objects stand on the table (world) [m]


def _pose_T(xy: NDArray[np.float64], z: float = 0.0, yaw: float = 0.0) -> NDArray[np.float64]:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = [xy[0], xy[1], z]
    return T


_TEXTURES: dict[tuple[int, int], str] = {}  # (client, body) -> texture file


def _mesh_body(cid: int, obj: Path, rgba: tuple[float, ...], texture: Path | None) -> int:
    vs = p.createVisualShape(p.GEOM_MESH, fileName=str(obj), rgbaColor=rgba, physicsClientId=cid)
    body = p.createMultiBody(0, -1, vs, physicsClientId=cid)
    if texture is not None:
        _TEXTURES[(cid, body)] = str(texture)
        tex = p.loadTexture(str(texture), physicsClientId=cid)
        p.changeVisualShape(body, -1, textureUniqueId=tex, rgbaColor=rgba, physicsClientId=cid)
    return body


def _box_body(cid: int, half: tuple[float, float, float], pos, rgba, yaw: float = 0.0) -> int:
    vs = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=cid)
    return p.createMultiBody(
        0,
        -1,
        vs,
        basePosition=pos,
        baseOrientation=p.getQuaternionFromEuler([0, 0, yaw]),
        physicsClientId=cid,
    )


def build_table(cid: int) -> int:
    """A large grey work table, top at z = 0."""
    return _box_body(cid, (0.8, 0.8, 0.01), (0.3, 0.0, -0.01), (0.52, 0.53, 0.55, 1.0))


# ---------------------------------------------------------------- pcb
PCB_SIZE = (0.120, 0.090, 0.0016)  # m
TPM = 25.6  # texels per mm


def _pcb_texture(seed: int) -> tuple[NDArray[np.uint8], list[tuple[float, ...]]]:
    """Board texture (H, W, 3) RGB and its chip packages (x, y, w, h, height [m], grey)."""
    rng = np.random.default_rng([seed, 1001])
    W, H = round(PCB_SIZE[0] * 1e3 * TPM), round(PCB_SIZE[1] * 1e3 * TPM)

    def px(x_mm: float, y_mm: float) -> tuple[int, int]:  # board mm (centre origin) -> texel
        return round((x_mm + PCB_SIZE[0] * 500) * TPM), round((PCB_SIZE[1] * 500 - y_mm) * TPM)

    def L(mm: float) -> int:
        return max(1, round(mm * TPM))

    # solder mask with low-frequency mottling
    mott = cv2.resize(
        rng.normal(0, 1, (H // 64, W // 64)).astype(np.float32),
        (W, H),
        interpolation=cv2.INTER_CUBIC,
    )
    img = np.empty((H, W, 3), np.float32)
    for c, base in enumerate((22.0, 92.0, 46.0)):
        img[:, :, c] = base + 5 * mott
    img = np.clip(img, 0, 255).astype(np.uint8)
    copper = (48, 136, 66)
    gold = (206, 182, 108)
    silk = (232, 232, 222)
    hx, hy = PCB_SIZE[0] * 500 - 3, PCB_SIZE[1] * 500 - 3
    # ground pour patches
    for _ in range(6):
        x, y = rng.uniform(-hx, hx), rng.uniform(-hy, hy)
        w, h = rng.uniform(5, 20, 2)
        cv2.rectangle(img, px(x, y), px(x + w, y - h), (34, 112, 56), -1, cv2.LINE_AA)
    # traces: Manhattan / 45 degree polylines
    for _ in range(170):
        pts = [np.array([rng.uniform(-hx, hx), rng.uniform(-hy, hy)])]
        for _ in range(rng.integers(2, 6)):
            ang = rng.integers(0, 8) * np.pi / 4
            pts.append(pts[-1] + rng.uniform(2, 18) * np.array([np.cos(ang), np.sin(ang)]))
        width = L(rng.choice([0.2, 0.25, 0.3, 0.4, 0.6, 1.0]))
        poly = np.array([px(*q) for q in pts], np.int32)
        cv2.polylines(img, [poly], False, copper, width, cv2.LINE_AA)
        for q in (pts[0], pts[-1]):  # vias at the ends
            cv2.circle(img, px(*q), L(0.45), gold, -1, cv2.LINE_AA)
            cv2.circle(img, px(*q), L(0.18), (20, 24, 20), -1, cv2.LINE_AA)
    chips: list[tuple[float, ...]] = []
    font = cv2.FONT_HERSHEY_SIMPLEX
    # ICs: pads in rows + silkscreen outline + label; central region gets most of them
    specs = [(0.0, 0.0)] + [
        tuple(rng.uniform([-hx + 12, -hy + 10], [hx - 12, hy - 10])) for _ in range(5)
    ]
    specs += [(rng.uniform(-16, 16), rng.uniform(-16, 16)) for _ in range(3)]
    for k, (x, y) in enumerate(specs):
        w, h = (rng.uniform(6, 14), rng.uniform(4, 10)) if k else (12.0, 12.0)
        x, y = (
            float(x) + (rng.uniform(-8, 8) if k == 0 else 0.0),
            float(y) + (rng.uniform(-8, 8) if k == 0 else 0.0),
        )
        pitch = rng.choice([0.65, 0.8, 1.27])
        quad = k == 0 or rng.random() < 0.3
        sides = [(1, 0), (-1, 0), (0, 1), (0, -1)] if quad else [(0, 1), (0, -1)]
        for sx, sy in sides:
            n = int((h if sx else w) / pitch) - 1
            for i in range(n):
                t = (i - (n - 1) / 2) * pitch
                cx_, cy_ = (
                    (x + sx * (w / 2 + 0.9), y + t) if sx else (x + t, y + sy * (h / 2 + 0.9))
                )
                a, b = (1.4, pitch * 0.30) if sx else (pitch * 0.30, 1.4)
                cv2.rectangle(
                    img,
                    px(cx_ - a / 2, cy_ + b / 2),
                    px(cx_ + a / 2, cy_ - b / 2),
                    gold,
                    -1,
                    cv2.LINE_AA,
                )
        cv2.rectangle(
            img,
            px(x - w / 2 - 2.0, y + h / 2 + 2.0),
            px(x + w / 2 + 2.0, y - h / 2 - 2.0),
            silk,
            L(0.15),
            cv2.LINE_AA,
        )
        cv2.circle(img, px(x - w / 2 - 1.2, y + h / 2 + 1.2), L(0.35), silk, -1, cv2.LINE_AA)
        cv2.putText(
            img,
            f"U{k + 1}",
            px(x - w / 2, y - h / 2 - 3.5),
            font,
            0.045 * TPM,
            silk,
            L(0.18),
            cv2.LINE_AA,
        )
        chips.append((x, y, w, h, float(rng.uniform(1.0, 2.2)), float(rng.uniform(0.08, 0.14))))
    # passives: two pads, silkscreen label, small raised body
    for k in range(60):
        x, y = rng.uniform(-hx + 2, hx - 2), rng.uniform(-hy + 2, hy - 2)
        vert = rng.random() < 0.5
        ln, wd = rng.choice([1.6, 2.0, 3.2]), rng.choice([0.8, 1.25, 1.6])
        a, b = (wd, ln) if vert else (ln, wd)
        for s in (-1, 1):
            cx_, cy_ = (x, y + s * b * 0.45) if vert else (x + s * a * 0.45, y)
            cv2.rectangle(
                img,
                px(cx_ - a * 0.3 if not vert else cx_ - a / 2, cy_ + (b * 0.15 if vert else b / 2)),
                px(cx_ + (a * 0.3 if not vert else a / 2), cy_ - (b * 0.15 if vert else b / 2)),
                gold,
                -1,
                cv2.LINE_AA,
            )
        cv2.putText(
            img,
            f"{'RC'[k % 2]}{k + 1}",
            px(x + a / 2 + 0.5, y - b / 2),
            font,
            0.03 * TPM,
            silk,
            L(0.12),
            cv2.LINE_AA,
        )
        if k % 3 == 0:
            chips.append((float(x), float(y), a * 0.55, b * 0.55, 0.5, 0.55 if k % 2 else 0.15))
    # board text and fiducials
    for _ in range(5):
        x, y = rng.uniform(-hx + 5, hx - 25), rng.uniform(-hy + 5, hy - 5)
        txt = f"{rng.choice(['REV', 'SN', 'V', 'J', 'TP'])}{rng.integers(1, 99)}"
        cv2.putText(img, txt, px(x, y), font, 0.06 * TPM, silk, L(0.25), cv2.LINE_AA)
    for x, y in ((-hx + 2, -hy + 2), (hx - 2, hy - 2), (hx - 2, -hy + 2)):
        cv2.circle(img, px(x, y), L(0.8), gold, -1, cv2.LINE_AA)
    return np.asarray(cv2.GaussianBlur(img, (0, 0), 1.2), dtype=np.uint8), chips


def _resampled_png(path: Path, scale: float) -> Path:
    """``path`` resampled by ``scale`` (cubic up, area down), cached beside it."""
    if scale == 1.0:
        return path

    def make() -> NDArray[np.uint8]:
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise OSError(f"could not read texture {path}")
        interp = cv2.INTER_CUBIC if scale > 1.0 else cv2.INTER_AREA
        out = cv2.resize(img, None, fx=scale, fy=scale, interpolation=interp)
        return np.asarray(out[:, :, ::-1], dtype=np.uint8)

    return cached_png(f"{path.stem}-x{scale:g}.png", make)


def build_pcb(
    cid: int, seed: int, texture_scale: float = 1.0, texture_blur_m: float = 0.0
) -> SceneBuild:
    """The pcb; ``texture_scale`` resamples the board texture (``RigConfig.texture_scale``),
    then a Gaussian of ``texture_blur_m`` [m on the board] low-passes it."""
    import trimesh

    tex_holder: dict[str, list[tuple[float, ...]]] = {}

    def make_tex() -> NDArray[np.uint8]:
        img, chips = _pcb_texture(seed)
        tex_holder["chips"] = chips
        return img

    tex = cached_png(f"pcb-{seed}.png", make_tex)
    chips_path = tex.with_suffix(".json")
    if "chips" in tex_holder or not chips_path.exists():
        chips = tex_holder.get("chips") or _pcb_texture(seed)[1]
        text = json.dumps(chips)
        atomic_write(chips_path, lambda p: p.write_text(text))
    else:
        chips = [tuple(c) for c in json.loads(chips_path.read_text())]
    sx, sy, sz = PCB_SIZE

    def make_board() -> tuple[trimesh.Trimesh, NDArray[np.float64]]:
        m = trimesh.creation.box(extents=(sx, sy, sz))
        m.apply_translation((0, 0, sz / 2))
        m.unmerge_vertices()
        return m, planar_uv(m.vertices, -sx / 2, -sy / 2, sx, sy)

    board_obj = cached_obj("pcb-board.obj", make_board)
    T = _pose_T(OBJECT_XY)
    tex = blurred_png(
        _resampled_png(tex, texture_scale), texture_blur_m * TPM * 1e3 * texture_scale
    )
    board = _mesh_body(cid, board_obj, (1, 1, 1, 1), tex)
    p.resetBasePositionAndOrientation(board, T[:3, 3].tolist(), [0, 0, 0, 1], physicsClientId=cid)
    # all chip packages in one mesh (one body is cheaper to render); each chip's grey
    # comes from its own column of a tiny palette texture
    n = len(chips)

    def make_palette() -> NDArray[np.uint8]:
        pal = np.zeros((4, n, 3), np.uint8)
        for i, c in enumerate(chips):
            pal[:, i] = np.clip(np.array([c[5], c[5], c[5] * 1.05]) * 255, 0, 255)
        return pal

    def make_chips() -> tuple[trimesh.Trimesh, NDArray[np.float64]]:
        parts, uvs = [], []
        for i, (x, y, w, h, height, _) in enumerate(chips):
            b = trimesh.creation.box(extents=(w * 1e-3, h * 1e-3, height * 1e-3))
            b.apply_translation((x * 1e-3, y * 1e-3, sz + height * 5e-4))
            b.unmerge_vertices()
            parts.append(b)
            uvs.append(np.tile([(i + 0.5) / n, 0.5], (len(b.vertices), 1)))
        m = trimesh.util.concatenate(parts)
        assert isinstance(m, trimesh.Trimesh)
        return m, np.concatenate(uvs)

    pal = cached_png(f"pcb-{seed}-palette.png", make_palette)
    chips_obj = cached_obj(f"pcb-{seed}-chips.obj", make_chips)
    chip_body = _mesh_body(cid, chips_obj, (1, 1, 1, 1), pal)
    p.resetBasePositionAndOrientation(
        chip_body, T[:3, 3].tolist(), [0, 0, 0, 1], physicsClientId=cid
    )
    return SceneBuild(
        board,
        np.array([0.0, 0.0, sz]),
        T,
        specular=0.25,
        extra_bodies=[(chip_body, np.eye(4))],
        top_half_extents=(sx / 2, sy / 2),
    )


def _gridded_box(extents: tuple[float, float, float], max_edge: float = 0.01) -> trimesh.Trimesh:
    """A box whose faces are split into triangles of at most ``max_edge`` [m].

    A boolean cut then re-triangulates only the cells it touches. Without this the
    top face becomes a fan of long slivers, and TinyRenderer (which scans every
    triangle's bounding box) renders it about twice as slowly.
    """
    import trimesh

    b = trimesh.creation.box(extents=extents)
    v, f = trimesh.remesh.subdivide_to_size(b.vertices, b.faces, max_edge=max_edge)
    return trimesh.Trimesh(v, f)


# ---------------------------------------------------------------- hole-slot
BLOCK = (0.100, 0.090, 0.025)


def _metal_texture(seed: int, size_m: tuple[float, float], base: float) -> NDArray[np.uint8]:
    """Machined-metal texture: fly-cut arcs, scratches, stamped marks (H, W, 3) RGB."""
    rng = np.random.default_rng([seed, 2002])
    W, H = round(size_m[0] * 1e3 * TPM * 0.8), round(size_m[1] * 1e3 * TPM * 0.8)
    tpm = TPM * 0.8
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32) / tpm  # mm
    cx, cy = -120.0 + rng.uniform(-10, 10), H / tpm / 2 + rng.uniform(-10, 10)
    r = np.hypot(xx - cx, yy - cy)
    spacing = rng.uniform(0.5, 0.8)
    arcs = np.cos(2 * np.pi * r / spacing) + 0.5 * np.cos(2 * np.pi * r / (spacing * 3.7))
    mott = cv2.resize(
        rng.normal(0, 1, (H // 40 + 1, W // 40 + 1)).astype(np.float32),
        (W, H),
        interpolation=cv2.INTER_CUBIC,
    )
    g = base + 9 * arcs + 10 * mott
    img = np.clip(np.stack([g, g * 1.01, g * 1.04], -1), 0, 255).astype(np.uint8)
    for _ in range(80):
        x0, y0 = rng.uniform(0, W), rng.uniform(0, H)
        ang, ln = rng.uniform(0, np.pi), rng.uniform(2, 25) * tpm
        x1, y1 = x0 + ln * np.cos(ang), y0 + ln * np.sin(ang)
        v = int(rng.choice([base - 45, base + 40]))
        cv2.line(
            img,
            (int(x0), int(y0)),
            (int(x1), int(y1)),
            (v, v, v),
            max(1, int(rng.uniform(0.05, 0.2) * tpm)),
            cv2.LINE_AA,
        )
    for _ in range(4):
        txt = str(rng.choice(["A7", "HS-2", "04", "X", "Q3"]))
        pos = (int(rng.uniform(0.05, 0.8) * W), int(rng.uniform(0.1, 0.95) * H))
        v = int(base - 70)
        cv2.putText(
            img,
            txt,
            pos,
            cv2.FONT_HERSHEY_SIMPLEX,
            0.12 * tpm,
            (v, v, v),
            max(1, int(0.5 * tpm)),
            cv2.LINE_AA,
        )
    for _ in range(3):  # oil stains
        c = (int(rng.uniform(0, W)), int(rng.uniform(0, H)))
        ax = (int(rng.uniform(2, 6) * tpm), int(rng.uniform(1, 4) * tpm))
        ov = img.copy()
        cv2.ellipse(ov, c, ax, rng.uniform(0, 180), 0, 360, (int(base * 0.7),) * 3, -1, cv2.LINE_AA)
        img = cv2.addWeighted(img, 0.6, ov, 0.4, 0)
    return np.asarray(cv2.GaussianBlur(img, (0, 0), 1.0), dtype=np.uint8)


def hole_slot_features(seed: int) -> dict[str, float]:
    """Seeded geometry of the hole and the slot [m, rad], object frame."""
    rng = np.random.default_rng([seed, 2003])
    return {
        "hole_r": 0.006 + rng.uniform(0, 0.001),
        "hole_x": -0.007 + rng.uniform(-0.002, 0.002),
        "hole_y": 0.005,
        "slot_angle": np.radians(25 + rng.uniform(-5, 5)),
        "slot_x": 0.011,
        "slot_y": -0.007,
        "slot_len": 0.026,
        "slot_w": 0.007,
        "bore_x": 0.028,
        "bore_y": 0.022,
        "bore_r": 0.0025,
    }


def _hole_slot_mesh(seed: int) -> trimesh.Trimesh:
    import trimesh

    f = hole_slot_features(seed)
    bz = BLOCK[2]
    block = _gridded_box(BLOCK)
    block.apply_translation((0, 0, bz / 2))
    hole = trimesh.creation.cylinder(radius=f["hole_r"], height=0.04, sections=64)
    hole.apply_translation((f["hole_x"], f["hole_y"], bz))  # 20 mm deep
    cham = trimesh.creation.cone(
        radius=f["hole_r"] + 0.0012, height=f["hole_r"] + 0.0012, sections=64
    )
    cham.apply_transform(trimesh.transformations.rotation_matrix(np.pi, (1, 0, 0)))
    cham.apply_translation((f["hole_x"], f["hole_y"], bz + 0.0012))  # 1.2 mm x 45 deg chamfer
    slot = trimesh.creation.box(extents=(f["slot_len"], f["slot_w"], 0.02))
    slot.apply_transform(trimesh.transformations.rotation_matrix(f["slot_angle"], (0, 0, 1)))
    slot.apply_translation((f["slot_x"], f["slot_y"], bz))  # 10 mm deep
    bore = trimesh.creation.cylinder(radius=f["bore_r"], height=0.012, sections=32)
    bore.apply_translation((f["bore_x"], f["bore_y"], bz))
    return trimesh.boolean.difference([block, hole, cham, slot, bore], engine="manifold")


def _darken_cavities(img: NDArray[np.uint8], seed: int, tpm: float) -> NDArray[np.uint8]:
    """Bake the hand light's falling-off inside the hole and slot into the texture.

    Planar UVs put a cavity's floor and walls on its footprint; deep narrow cavities
    receive little light (TinyRenderer has no occlusion), so darken the footprints.
    """
    f = hole_slot_features(seed)
    H, W = img.shape[:2]
    bx, by = BLOCK[0], BLOCK[1]

    def px(x: float, y: float) -> tuple[int, int]:
        return round((x + bx / 2) * 1e3 * tpm), round((by / 2 - y) * 1e3 * tpm)

    mask = np.zeros((H, W), np.float32)
    cv2.circle(
        mask, px(f["hole_x"], f["hole_y"]), round(f["hole_r"] * 1e3 * tpm), 0.7, -1, cv2.LINE_AA
    )
    cv2.circle(
        mask, px(f["bore_x"], f["bore_y"]), round(f["bore_r"] * 1e3 * tpm), 0.6, -1, cv2.LINE_AA
    )
    c, s_ = np.cos(f["slot_angle"]), np.sin(f["slot_angle"])
    hl, hw = f["slot_len"] / 2, f["slot_w"] / 2
    corners = [
        (f["slot_x"] + c * a - s_ * b, f["slot_y"] + s_ * a + c * b)
        for a, b in ((-hl, -hw), (hl, -hw), (hl, hw), (-hl, hw))
    ]
    cv2.fillPoly(mask, [np.array([px(*q) for q in corners], np.int32)], 0.5, cv2.LINE_AA)
    mask = np.asarray(cv2.GaussianBlur(mask, (0, 0), 0.4 * tpm), dtype=np.float32)
    return np.clip(img * (1.0 - mask[:, :, None]), 0, 255).astype(np.uint8)


def build_hole_slot(cid: int, seed: int, texture_blur_m: float = 0.0) -> SceneBuild:
    bx, by, bz = BLOCK
    tex = cached_png(
        f"hole-slot-{seed}.png",
        lambda: _darken_cavities(_metal_texture(seed, (bx, by), 165.0), seed, TPM * 0.8),
    )

    def make() -> tuple[trimesh.Trimesh, NDArray[np.float64]]:
        m = _hole_slot_mesh(seed)
        m.unmerge_vertices()
        return m, planar_uv(m.vertices, -bx / 2, -by / 2, bx, by)

    obj = cached_obj(f"hole-slot-{seed}.obj", make)
    T = _pose_T(OBJECT_XY)
    body = _mesh_body(
        cid, obj, (0.85, 0.87, 0.9, 1.0), blurred_png(tex, texture_blur_m * TPM * 800)
    )
    p.resetBasePositionAndOrientation(body, T[:3, 3].tolist(), [0, 0, 0, 1], physicsClientId=cid)
    return SceneBuild(
        body,
        np.array([0.0, 0.0, bz]),
        T,
        ambient=0.10,
        diffuse=0.90,
        specular=0.6,
        top_half_extents=(bx / 2, by / 2),
    )


# ---------------------------------------------------------------- socket on a turntable
PLATE = (0.070, 0.115, 0.008)
TURNTABLE_RADIUS = 0.16
TURNTABLE_TOP = 0.03
SOCKET_RADIUS = 0.12  # socket centre to turntable axis (paper: 90 deg ~ 19 cm)
TURNTABLE_CENTER = np.array([0.42, 0.0, TURNTABLE_TOP])
SOCKET_START_ANGLE = np.radians(-45.0)  # polar angle of the socket about the axis at rest


def _socket_mesh(seed: int) -> trimesh.Trimesh:
    import trimesh

    rng = np.random.default_rng([seed, 3003])
    pz = PLATE[2]
    plate = _gridded_box(PLATE)
    plate.apply_translation((0, 0, pz / 2))
    cuts = []
    for oy in (-0.0195, 0.0195):
        rec = trimesh.creation.cylinder(radius=0.0165, height=0.004, sections=72)
        rec.apply_translation((0, oy, pz))
        cuts.append(rec)
        for sx, wslot in ((-0.00635, 0.0024), (0.00635, 0.0020)):
            s = trimesh.creation.box(extents=(wslot, 0.0072, 0.012))
            s.apply_translation((sx, oy + 0.003, pz))
            cuts.append(s)
        g = trimesh.creation.cylinder(radius=0.0024, height=0.012, sections=32)
        g.apply_translation((0, oy - 0.0085, pz))
        cuts.append(g)
    screw = trimesh.creation.cylinder(radius=0.0035, height=0.003, sections=48)
    screw.apply_translation((0, 0, pz))
    cuts.append(screw)
    m = trimesh.boolean.difference([plate, *cuts], engine="manifold")
    slot_head = trimesh.creation.box(extents=(0.0055, 0.0008, 0.002))
    slot_head.apply_transform(
        trimesh.transformations.rotation_matrix(rng.uniform(0, np.pi), (0, 0, 1))
    )
    slot_head.apply_translation((0, 0, pz - 0.0015))
    head = trimesh.creation.cylinder(radius=0.0034, height=0.001, sections=48)
    head.apply_translation((0, 0, pz - 0.002))
    head = trimesh.boolean.difference([head, slot_head], engine="manifold")
    out = trimesh.util.concatenate([m, head])
    assert isinstance(out, trimesh.Trimesh)
    return out


def _socket_texture(seed: int) -> NDArray[np.uint8]:
    rng = np.random.default_rng([seed, 3004])
    sx, sy = PLATE[0], PLATE[1]
    W, H = round(sx * 1e3 * TPM * 0.8), round(sy * 1e3 * TPM * 0.8)
    tpm = TPM * 0.8
    mott = cv2.resize(
        rng.normal(0, 1, (H // 30 + 1, W // 30 + 1)).astype(np.float32),
        (W, H),
        interpolation=cv2.INTER_CUBIC,
    )
    fine = cv2.GaussianBlur(rng.normal(0, 1, (H, W)).astype(np.float32), (0, 0), 3.0) * 6
    g = 214 + 6 * mott + fine
    img = np.clip(np.stack([g * 1.0, g * 0.98, g * 0.9], -1), 0, 255).astype(np.uint8)

    def px(x_mm: float, y_mm: float) -> tuple[int, int]:
        return round((x_mm + sx * 500) * tpm), round((sy * 500 - y_mm) * tpm)

    dark = (40, 38, 34)
    for oy in (-19.5, 19.5):  # slot and ground-hole interiors are dark
        for sxm, w in ((-6.35, 2.4), (6.35, 2.0)):
            cv2.rectangle(
                img,
                px(sxm - w / 2, oy + 3 + 3.6),
                px(sxm + w / 2, oy + 3 - 3.6),
                dark,
                -1,
                cv2.LINE_AA,
            )
        cv2.circle(img, px(0, oy - 8.5), round(2.4 * tpm), dark, -1, cv2.LINE_AA)
        cv2.putText(
            img,
            "15A 125V",
            px(-9, oy + 12.8),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.055 * tpm,
            (150, 146, 132),
            max(1, round(0.3 * tpm)),
            cv2.LINE_AA,
        )
        cv2.putText(
            img,
            "W",
            px(9.5, oy - 9),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.06 * tpm,
            (150, 146, 132),
            max(1, round(0.3 * tpm)),
            cv2.LINE_AA,
        )
    cv2.circle(img, px(0, 0), round(3.4 * tpm), (190, 186, 176), -1, cv2.LINE_AA)
    cv2.putText(
        img,
        f"UL {rng.integers(10, 99)}",
        px(-25, -52),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.05 * tpm,
        (170, 166, 150),
        max(1, round(0.25 * tpm)),
        cv2.LINE_AA,
    )
    return np.asarray(cv2.GaussianBlur(img, (0, 0), 1.0), dtype=np.uint8)


def socket_rest_pose(angle: float = 0.0) -> NDArray[np.float64]:
    """T_world_object of the socket plate at turntable angle ``angle`` [rad]."""
    a = SOCKET_START_ANGLE + angle
    xy = TURNTABLE_CENTER[:2] + SOCKET_RADIUS * np.array([np.cos(a), np.sin(a)])
    return _pose_T(xy, TURNTABLE_TOP, a)


def _add_turntable(
    cid: int, T_world_object: NDArray[np.float64]
) -> tuple[int, tuple[int, NDArray[np.float64]]]:
    """The turntable and its index mark; returns (turntable body, (mark, T_object_mark))."""
    T = T_world_object
    vs = p.createVisualShape(
        p.GEOM_CYLINDER,
        radius=TURNTABLE_RADIUS,
        length=TURNTABLE_TOP - 0.005,
        rgbaColor=(0.18, 0.19, 0.21, 1),
        physicsClientId=cid,
    )
    tt = p.createMultiBody(
        0,
        -1,
        vs,
        basePosition=[*TURNTABLE_CENTER[:2], (TURNTABLE_TOP + 0.005) / 2],
        physicsClientId=cid,
    )
    # a white index mark on the turntable so its rotation is visible
    mark = _box_body(cid, (0.02, 0.004, 0.0005), (0, 0, 0), (0.9, 0.9, 0.9, 1))
    T_obj_mark = np.linalg.inv(T) @ _pose_T(
        TURNTABLE_CENTER[:2]
        + 0.13 * np.array([np.cos(SOCKET_START_ANGLE + 0.5), np.sin(SOCKET_START_ANGLE + 0.5)]),
        TURNTABLE_TOP + 0.0005,
        SOCKET_START_ANGLE + 0.5,
    )
    return tt, (mark, T_obj_mark)


def build_socket(cid: int, seed: int, texture_blur_m: float = 0.0) -> SceneBuild:
    sx, sy, _ = PLATE
    tex = cached_png(f"socket-{seed}.png", lambda: _socket_texture(seed))

    def make() -> tuple[trimesh.Trimesh, NDArray[np.float64]]:
        m = _socket_mesh(seed)
        m.unmerge_vertices()
        return m, planar_uv(m.vertices, -sx / 2, -sy / 2, sx, sy)

    obj = cached_obj(f"socket-{seed}.obj", make)
    T = socket_rest_pose(0.0)
    body = _mesh_body(cid, obj, (1, 1, 1, 1), blurred_png(tex, texture_blur_m * TPM * 800))
    pos, quat = T[:3, 3], p.getQuaternionFromEuler([0, 0, SOCKET_START_ANGLE])
    p.resetBasePositionAndOrientation(body, pos.tolist(), quat, physicsClientId=cid)
    tt, mark = _add_turntable(cid, T)
    return SceneBuild(
        body,
        np.array([0.0, 0.0195, PLATE[2]]),
        T,
        top_half_extents=(PLATE[0] / 2, PLATE[1] / 2),
        ambient=0.10,
        diffuse=0.90,
        specular=0.3,
        turntable_body=tt,
        turntable_center=TURNTABLE_CENTER.copy(),
        extra_bodies=[mark],
    )


# ---------------------------------------------------------------- user mesh
def load_user_mesh(mesh_path: str | Path, scale: float) -> trimesh.Trimesh:
    """The user's mesh as one trimesh (appearance dropped), scaled to metres.

    Raises FileNotFoundError / ValueError with the reason (see
    :func:`rig.user_mesh.load_user_object`, which keeps the appearance).
    """
    import trimesh

    obj = load_user_object(mesh_path, None, scale)
    v = np.concatenate([p_.vertices for p_ in obj.parts])
    return trimesh.Trimesh(v, np.arange(len(v)).reshape(-1, 3), process=False)


def _write_text(path: Path, text: str) -> None:
    path.write_text(text)


def build_user_mesh(
    cid: int,
    mesh_path: str | Path,
    texture_path: str | Path | None,
    scale: float,
    on_turntable: bool = False,
) -> SceneBuild:
    """The user's object, one body per material (see :mod:`rig.user_mesh`).

    ``on_turntable`` stands it on the turntable where the socket stands (to track it).
    """
    import trimesh

    obj = load_user_object(mesh_path, texture_path, scale)
    st = Path(mesh_path).stat()
    key = hashlib.sha1(
        f"{Path(mesh_path).resolve()}|{st.st_mtime_ns}|{st.st_size}|{scale}|{texture_path}".encode()
    ).hexdigest()[:16]
    T = socket_rest_pose(0.0) if on_turntable else _pose_T(OBJECT_XY)
    quat = p.getQuaternionFromEuler([0, 0, SOCKET_START_ANGLE if on_turntable else 0.0])
    bodies = []
    for i, part in enumerate(obj.parts):
        path = cache_dir() / f"user-{key}-{i}.obj"
        if not path.exists():
            faces = np.arange(len(part.vertices)).reshape(-1, 3)
            mesh = trimesh.Trimesh(part.vertices, faces, process=False)
            atomic_write(path, functools.partial(_write_text, text=obj_text(mesh, part.uv)))
        body = _mesh_body(cid, path, part.rgba, part.texture)
        p.resetBasePositionAndOrientation(body, T[:3, 3].tolist(), quat, physicsClientId=cid)
        bodies.append(body)
    hi = obj.bounds_m[1]
    out = SceneBuild(
        bodies[0],
        np.array([0.0, 0.0, hi[2]]),
        T,
        specular=0.3,
        extra_bodies=[(b, np.eye(4)) for b in bodies[1:]],
    )
    if on_turntable:
        out.turntable_body, mark = _add_turntable(cid, T)
        out.turntable_center = TURNTABLE_CENTER.copy()
        out.extra_bodies.append(mark)
    return out


def build_scene(
    cid: int,
    scene: str,
    seed: int,
    mesh_path=None,
    texture_path=None,
    mesh_scale: float = 1.0,
    on_turntable: bool = False,
    *,
    texture_scale: float = 1.0,
    texture_blur_m: float = 0.0,
) -> SceneBuild:
    """Build the table and scene ``scene`` in client ``cid`` (``on_turntable``: a user mesh;
    ``texture_scale``: the pcb's texel pitch, see ``RigConfig.texture_scale``;
    ``texture_blur_m``: a built-in scene's texture low-passed by a Gaussian of this
    standard deviation on the object [m], see ``RigConfig.texture_prefilter_px``)."""
    for k in [k for k in _TEXTURES if k[0] == cid]:
        del _TEXTURES[k]
    out = _build_scene(
        cid, scene, seed, mesh_path, texture_path, mesh_scale, on_turntable, texture_scale,
        texture_blur_m,
    )  # fmt: skip
    out.textures = {b: t for (c, b), t in _TEXTURES.items() if c == cid}
    return out


def _build_scene(
    cid: int,
    scene: str,
    seed: int,
    mesh_path,
    texture_path,
    mesh_scale: float,
    on_turntable: bool,
    texture_scale: float = 1.0,
    texture_blur_m: float = 0.0,
) -> SceneBuild:
    table = build_table(cid)
    if scene == "pcb":
        out = build_pcb(cid, seed, texture_scale, texture_blur_m)
    elif scene == "hole-slot":
        out = build_hole_slot(cid, seed, texture_blur_m)
    elif scene == "socket":
        out = build_socket(cid, seed, texture_blur_m)
        out.hidden_in_window += [b for b, _ in out.extra_bodies]
        if out.turntable_body is not None:
            out.hidden_in_window.append(out.turntable_body)
    elif scene == "mesh":
        # a user object may be smaller than the window: keep the table in view
        return build_user_mesh(cid, mesh_path, texture_path, mesh_scale, on_turntable)
    else:
        raise ValueError(f"unknown scene {scene!r}")
    out.hidden_in_window.append(table)
    return out
