"""GUI uploads of a user's object with its appearance: a ZIP of OBJ + MTL + PNG, or a GLB."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import pytest

from app.experiments.user_bench import textured_board
from app.gui.files import FileRefused, FilesFolder
from app.gui.uploads import check_uploaded_mesh
from rig.user_mesh import load_user_object


def _zip(files: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in files.items():
            z.writestr(name, data)
    return buf.getvalue()


@pytest.fixture(scope="module")
def board(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    obj = textured_board(tmp_path_factory.mktemp("board"))
    return {p.name: p.read_bytes() for p in obj.parent.iterdir()}


def test_a_zip_of_obj_mtl_png_is_stored_with_its_texture(board, tmp_path: Path) -> None:
    assert set(board) == {"board.obj", "material.mtl", "material_0.png"}
    folder = FilesFolder.at(tmp_path / "files")
    path = check_uploaded_mesh("board.zip", _zip({f"board/{n}": d for n, d in board.items()}),
                               folder)  # fmt: skip
    assert path == folder.root / "board" / "board.obj"
    assert sorted(p.name for p in path.parent.iterdir()) == sorted(board)
    obj = load_user_object(path)
    assert obj.textured and "material_0.png" in obj.appearance
    # uploading it again replaces the folder; no temporary folders are left
    check_uploaded_mesh("board.zip", _zip(board), folder)
    assert sorted(p.name for p in folder.root.iterdir()) == ["board"]


def test_a_glb_upload_keeps_its_embedded_texture(board, tmp_path: Path) -> None:
    import trimesh

    src = tmp_path / "src"
    src.mkdir()
    for n, d in board.items():
        (src / n).write_bytes(d)
    glb = trimesh.load(src / "board.obj", force="mesh").export(file_type="glb")
    folder = FilesFolder.at(tmp_path / "files")
    path = check_uploaded_mesh("board.glb", glb, folder)
    assert load_user_object(path).textured


@pytest.mark.parametrize(
    ("drop", "extra", "match"),
    [
        ("material_0.png", {}, "material_0.png"),  # the texture the MTL names is missing
        ("", {"material_0.png": b"not an image"}, "material_0.png"),  # unreadable texture
        ("board.obj", {}, "0 meshes"),
        ("", {"second.obj": b"v 0 0 0\n"}, "2 meshes"),
        ("", {"run.sh": b"echo"}, "run.sh"),
        ("", {"../evil.png": b"x"}, "out of the bundle"),
    ],
)
def test_bad_bundles_are_refused_and_leave_nothing(board, tmp_path, drop, extra, match) -> None:
    files = {n: d for n, d in board.items() if n != drop}
    files.update(extra)
    folder = FilesFolder.at(tmp_path / "files")
    with pytest.raises(FileRefused, match=match):
        check_uploaded_mesh("board.zip", _zip(files), folder)
    assert not folder.root.exists() or list(folder.root.iterdir()) == []


def test_a_file_that_is_not_a_zip_is_refused(tmp_path: Path) -> None:
    folder = FilesFolder.at(tmp_path / "files")
    with pytest.raises(FileRefused, match="ZIP"):
        check_uploaded_mesh("board.zip", b"PK not really", folder)
    assert not folder.root.exists() or list(folder.root.iterdir()) == []
