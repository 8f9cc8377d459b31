"""User meshes: their own appearance (OBJ/MTL textures, GLB, PLY vertex colours) and bad files."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

import rig
from app import experiments as ex
from app.experiments.config import LearnConfig, PositionConfig

ROOT = Path(__file__).resolve().parents[1]


def _texture(seed: int, size: int = 512) -> np.ndarray:
    """Smooth random blobs, (size, size, 3) uint8."""
    rng = np.random.default_rng(seed)
    from scipy import ndimage

    img = ndimage.gaussian_filter(rng.normal(0, 1, (size, size, 3)), (4, 4, 0))
    img = 128 + 60 * img / img.std()
    return np.clip(img, 0, 255).astype(np.uint8)


def _board(size_m: float = 0.06, seed: int = 3) -> trimesh.Trimesh:
    """A textured board (planar UVs over its top), as a user would write it with trimesh."""
    m = trimesh.creation.box(extents=(size_m, size_m, 0.004))
    m.apply_translation((0, 0, 0.002))
    m.unmerge_vertices()
    uv = (m.vertices[:, :2] + size_m / 2) / size_m
    m.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(_texture(seed)))
    return m


@pytest.fixture
def board_obj(tmp_path):
    d = tmp_path / "board"
    d.mkdir()
    _board().export(d / "board.obj")
    assert sorted(os.listdir(d)) == ["board.obj", "material.mtl", "material_0.png"]
    return d / "board.obj"


def test_obj_mtl_texture_is_the_meshs_own(board_obj):
    obj = rig.load_user_object(board_obj)
    assert obj.textured and len(obj.parts) == 1
    assert "material_0.png" in obj.appearance
    part = obj.parts[0]
    # the cached texture is the MTL's image, pixel for pixel
    own = np.asarray(Image.open(board_obj.parent / "material_0.png").convert("RGB"))
    np.testing.assert_array_equal(np.asarray(Image.open(part.texture)), own)
    np.testing.assert_allclose(obj.bounds_m, [[-0.03, -0.03, 0.0], [0.03, 0.03, 0.004]], atol=1e-7)


def test_texture_option_overrides_the_meshs_own(board_obj, tmp_path):
    other = tmp_path / "other.png"
    Image.fromarray(_texture(9, 64)).save(other)
    obj = rig.load_user_object(board_obj, other)
    assert obj.appearance == "--texture other.png"
    assert np.asarray(Image.open(obj.parts[0].texture)).shape == (64, 64, 3)


def test_several_materials_become_one_body_each(tmp_path):
    halves = []
    for i, x0 in enumerate((-0.02, 0.02)):
        m = trimesh.creation.box(extents=(0.04, 0.08, 0.004))
        m.apply_translation((x0, 0, 0.002))
        m.unmerge_vertices()
        uv = np.stack([(m.vertices[:, 0] - x0 + 0.02) / 0.04, (m.vertices[:, 1] + 0.04) / 0.08], 1)
        img = np.full((8, 8, 3), 40 + 160 * i, np.uint8)  # dark left, bright right
        m.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(img))
        halves.append(m)
    path = tmp_path / "two.obj"
    trimesh.Scene(halves).export(path)
    obj = rig.load_user_object(path)
    assert len(obj.parts) == 2 and obj.appearance.count(".png") == 2
    with rig.World(rig.RigConfig(mesh_path=path, window_px=64, noise=False)) as w:
        assert len(w.object_visuals()) >= 3  # table + two parts
        w.move_to([0.0, -0.012, 0.0, 0.0])
        a = w.window().mean()
        w.move_to([0.0, 0.012, 0.0, 0.0])
        b = w.window().mean()
        w.move_to([-0.012, 0.0, 0.0, 0.0])
        left = w.window().mean()
        w.move_to([0.012, 0.0, 0.0, 0.0])
        right = w.window().mean()
    assert abs(a - b) < 0.2 * abs(left - right)  # moving along y stays on the seam
    assert right - left > 50  # each half shows its own material


def test_glb_texture_and_ply_vertex_colours(tmp_path):
    glb = tmp_path / "board.glb"
    _board().export(glb)
    obj = rig.load_user_object(glb)
    assert obj.textured and "own texture" in obj.appearance
    m = trimesh.creation.box(extents=(0.06, 0.06, 0.004)).subdivide().subdivide()
    rng = np.random.default_rng(0)
    colours = rng.integers(0, 256, (len(m.vertices), 4)).astype(np.uint8)
    colours[:, 3] = 255
    m.visual.vertex_colors = colours
    ply = tmp_path / "vc.ply"
    m.export(ply)
    obj = rig.load_user_object(ply)
    assert obj.textured and "vertex colours baked" in obj.appearance
    part = obj.parts[0]
    tex = np.asarray(Image.open(part.texture)).astype(float)
    # each face corner's UV lands on a texel holding that vertex's colour
    loaded = trimesh.load(ply, process=False)
    corner_colour = np.asarray(loaded.visual.vertex_colors)[
        np.asarray(loaded.faces).reshape(-1), :3
    ]
    H, W = tex.shape[:2]
    col = np.floor(part.uv[:, 0] * W).astype(int)
    row = np.floor((1 - part.uv[:, 1]) * H).astype(int)
    np.testing.assert_allclose(tex[row, col], corner_colour, atol=1.0)


def _write_garbage(path: Path) -> Path:
    path.write_bytes(b"this is not an image or a mesh at all")
    return path


def test_bad_meshes_raise_one_clear_reason(tmp_path, board_obj):
    with pytest.raises(ValueError, match=r"could not read mesh|no triangles"):
        rig.load_user_object(_write_garbage(tmp_path / "bad.stl"))
    cloud = tmp_path / "cloud.ply"
    trimesh.PointCloud(np.random.default_rng(0).random((50, 3))).export(cloud)
    with pytest.raises(ValueError, match="no triangles"):
        rig.load_user_object(cloud)
    with pytest.raises(FileNotFoundError, match="texture"):
        rig.load_user_object(board_obj, tmp_path / "missing.png")
    with pytest.raises(ValueError, match="could not read texture"):
        rig.load_user_object(board_obj, _write_garbage(tmp_path / "bad.png"))
    (board_obj.parent / "material_0.png").unlink()
    with pytest.raises(FileNotFoundError, match=r"material_0\.png"):
        rig.load_user_object(board_obj)


def test_an_object_smaller_than_the_window_is_refused(tmp_path):
    path = tmp_path / "small.obj"
    _board(size_m=0.02).export(path)
    obj = rig.load_user_object(path)
    rig.check_window_on_object(obj, 64)  # 16 mm window on a 20 mm board: fine
    with pytest.raises(ValueError, match="would see the table"):
        rig.check_window_on_object(obj, 128)  # 32 mm window


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", "app.cli", *args], cwd=cwd, env=env, capture_output=True, text=True
    )


def test_snapshot_of_a_user_mesh_and_bad_ones_exit_2_writing_nothing(tmp_path, board_obj):
    out = tmp_path / "shots"
    r = _cli("snapshot", "--mesh", str(board_obj), "--q", "1mm,0", "--window", "64",
             "--out", str(out / "view.png"), cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert sorted(os.listdir(out)) == ["view.png", "view_full.png"]
    view = np.asarray(Image.open(out / "view.png"))
    assert view.shape == (64, 64) and view.std() > 10  # the texture, not a grey board
    bad = _write_garbage(tmp_path / "bad.obj")
    for args in (
        ("snapshot", "--mesh", str(bad), "--q", "0,0", "--out", str(tmp_path / "b1" / "v.png")),
        ("snapshot", "--mesh", str(board_obj), "--q", "0,0", "--window", "256",
         "--out", str(tmp_path / "b2" / "v.png")),
        ("learn", "--mesh", str(bad), "--dofs", "x,y", "--range", "1mm,1mm", "--grid", "3,3",
         "--run-dir", str(tmp_path / "b3")),
    ):  # fmt: skip
        r = _cli(*args, cwd=tmp_path)
        assert r.returncode == 2, (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert not any((tmp_path / b).exists() for b in ("b1", "b2", "b3"))


@pytest.mark.slow
@pytest.mark.parametrize("suffix", [".obj", ".glb"])
def test_textured_mesh_learns_and_positions_without_texture_option(tmp_path, suffix):
    path = tmp_path / f"board{suffix}"
    _board().export(path)
    cfg = LearnConfig(scene="mesh", mesh_path=str(path), dofs=("x", "y"),
                      half_range=(0.002, 0.002), grid=(9, 9), window_px=64, dims=10,
                      workers=2, prefilter="gaussian")  # fmt: skip
    res = ex.learn(cfg, out=tmp_path / "m.npz")
    pr = ex.position(ex.load_model(res.path), PositionConfig(trials=20, workers=2, seed=1))
    js = pr.to_json()
    assert js["out_of_range"] <= 2
    assert js["translation_error_mm"]["mean"] < 0.05  # an untextured board gives millimetres


# ---------------------------------------------------------------- learnability on the rig
def _plain(tmp_path: Path) -> Path:
    path = tmp_path / "plain.stl"
    m = trimesh.creation.box(extents=(0.06, 0.06, 0.004))
    m.apply_translation((0, 0, 0.002))
    m.export(path)
    return path


SMALL = dict(dofs=("x", "y"), half_range=(0.001, 0.001), grid=(7, 7), window_px=64, dims=6,
             workers=2)  # fmt: skip


def test_a_uniform_mesh_is_refused_unless_allow_weak(tmp_path):
    from app.experiments.errors import LearnabilityError

    cfg = LearnConfig(scene="mesh", mesh_path=str(_plain(tmp_path)), **SMALL)
    with pytest.raises(LearnabilityError, match=r"cannot tell x, y apart.*--allow-weak"):
        ex.learn(cfg, out=tmp_path / "no.npz")
    assert not (tmp_path / "no.npz").exists()
    res = ex.learn(LearnConfig(**{**cfg.__dict__, "allow_weak": True}), out=tmp_path / "weak.npz")
    rep = res.summary()["learnability"]
    assert rep["weak_dofs"] == ["x", "y"] and rep["units"] == {"x": "mm", "y": "mm"}
    pr = ex.position(ex.load_model(res.path), PositionConfig(trials=2, workers=1))
    js = pr.to_json()
    assert "allow-weak" in js["warning"] and js["learnability"]["weak_dofs"] == ["x", "y"]


def test_a_textured_mesh_reports_its_learnability(tmp_path):
    path = tmp_path / "board.obj"
    _board().export(path)
    res = ex.learn(LearnConfig(scene="mesh", mesh_path=str(path), **SMALL))
    rep = res.summary()["learnability"]
    assert rep["weak_dofs"] == []
    for d in ("x", "y"):  # far below the 0.33 mm step on a textured board
        assert 0 < rep["predicted_std"][d] < 0.01
    assert set(rep["weakest_direction"]) == {"x", "y"} and rep["condition"] >= 1.0


@pytest.mark.slow
def test_cli_refuses_an_untextured_mesh_with_the_learnability_message(tmp_path):
    r = _cli("learn", "--mesh", str(_plain(tmp_path)), "--dofs", "x,y", "--range", "1mm,1mm",
             "--grid", "7,7", "--window", "64", "--dims", "6", "--run-dir", str(tmp_path / "run"),
             "--out", str(tmp_path / "m.npz"), cwd=tmp_path)  # fmt: skip
    assert r.returncode == 2, r.stderr
    # stderr holds the acquisition's progress bar, then the one line of the refusal
    line = [ln for ln in r.stderr.splitlines() if ln.strip() and "%|" not in ln]
    assert len(line) == 1 and "cannot tell x, y apart" in line[0] and "--texture" in line[0]
    assert not (tmp_path / "m.npz").exists()


@pytest.mark.slow
def test_a_user_mesh_on_the_turntable_is_tracked(tmp_path):
    from app.experiments.config import TrackConfig

    path = tmp_path / "board.obj"
    _board(size_m=0.07).export(path)
    cfg = LearnConfig(scene="mesh", mesh_path=str(path), turntable=True,
                      dofs=("x", "y", "theta"), half_range=(0.002, 0.002, np.radians(2.0)),
                      grid=(7, 7, 7), window_px=64, dims=8, workers=2)  # fmt: skip
    res = ex.learn(cfg, out=tmp_path / "tt.npz")
    tr = ex.track(ex.load_model(res.path), TrackConfig(speed_m_s=0.01, duration_s=2.0))
    js = tr.to_json()
    assert js["lost_frames"] == 0 and js["rms_distance_error_mm"] < 0.5
