"""The GUI under bad uploads, rapid clicks and cancellation at every stage (issue 7).

Against a real viser server and the real rig, without a browser (the browser
version with five clients is in ``tests/browser/test_gui_load_browser.py``).
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from app.gui import uploads
from app.gui.app import App, GuiOptions
from app.gui.browser import free_port
from app.gui.files import FilesFolder
from app.gui.state import BUTTONS
from app.gui.uploads import check_uploaded_mesh


# --------------------------------------------------------------------------- uploads
def _stl_bytes(tmp_path: Path) -> bytes:
    import trimesh

    path = tmp_path / "part.stl"
    trimesh.creation.box(extents=(0.06, 0.05, 0.01)).export(path)
    return path.read_bytes()


def test_a_good_mesh_is_stored_in_the_files_folder(tmp_path: Path) -> None:
    folder = FilesFolder.at(tmp_path / "files")
    path = check_uploaded_mesh("part.stl", _stl_bytes(tmp_path), folder)
    assert path.is_file() and path == folder.root / "part.stl"


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("notes.txt", b"hello", "unsupported mesh file"),
        ("part.obj", b"", "is empty"),
        ("part.obj", b"\x00\xff" * 500, "could not read|no triangles"),
        ("part.stl", b"solid x\nfacet normal 0 0 1\nendsolid x\n", "could not read|no triangles"),
        ("part.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no triangles|could not read"),
        ("part.obj", b"v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "NaN|could not|no triangles"),
        ("../../etc/part.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "is a path"),
        ("/tmp/part.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "is a path"),
        (".part.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "not a usable file name"),
    ],
)
def test_bad_uploads_are_refused_and_leave_nothing(
    tmp_path: Path, name: str, content: bytes, message: str
) -> None:
    folder = FilesFolder.at(tmp_path / "files")
    with pytest.raises(ValueError, match=message):
        check_uploaded_mesh(name, content, folder)
    left = list(folder.root.iterdir()) if folder.root.exists() else []
    assert left == [], f"a refused upload left files behind: {left}"
    assert not (tmp_path / "etc").exists()


def test_upload_size_limit(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    data = _stl_bytes(tmp_path)
    folder = FilesFolder.at(tmp_path / "files")
    with pytest.raises(ValueError, match="the limit is"):
        check_uploaded_mesh("part.stl", data, folder, max_bytes=len(data) - 1)
    monkeypatch.setattr(uploads, "MAX_UPLOAD_FACES", 4)
    with pytest.raises(ValueError, match="faces; the limit is 4"):
        check_uploaded_mesh("part.stl", data, folder)
    assert not folder.root.exists() or not list(folder.root.iterdir())


def test_unreadable_upload_is_a_notification_and_the_scene_stays(app: App) -> None:
    from viser._gui_handles import UploadedFile

    before = app.world
    app.controls.upload._impl.value = UploadedFile("part.obj", b"\x00garbage\xff" * 100)
    app._guarded(app._on_upload)  # as the upload callback runs it
    assert app.state.scene == "pcb" and app.state.mesh_path is None
    assert app.world is before and app.world.config.scene == "pcb"
    # still serving: a job runs normally afterwards
    assert app.on_collect() and app.wait_idle(60)
    assert app.state.images is not None


# --------------------------------------------------------------------------- clicks, cancel
def _handlers(app: App) -> list:
    return [
        app.on_collect,
        app.on_train,
        app.on_position,
        app.on_batch,
        app.on_save,
        app.on_load,
        app.on_start_tracking,
        app.on_stop_tracking,
        app.runner_cancel,
    ]


def test_rapid_repeated_clicks_start_one_job_and_keep_the_state_consistent(app: App) -> None:
    accepted = sum(bool(app._guarded(app.on_collect)) for _ in range(25))
    assert accepted == 1
    # hammer every button while the job runs: nothing raises, nothing else starts
    for _ in range(5):
        for h in _handlers(app)[:-1]:
            app._guarded(h)
    assert app.wait_idle(60)
    assert app.state.images is not None and len(app.state.images) == 25
    assert app.state.phase == "idle"
    enabled = {b: not app.controls.buttons[b].disabled for b in BUTTONS}
    assert enabled["Train"] and not enabled["Cancel"]


def _cancel_when(app: App, phase: str, timeout: float = 30.0) -> bool:
    deadline = time.monotonic() + timeout
    while app.state.phase != phase:
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return app.runner_cancel()


def test_a_job_cancelled_at_every_stage_leaves_a_consistent_state(app: App, tmp_path: Path) -> None:
    # collection cancelled: no images
    app.controls.grid_number.value = 11
    assert app.on_collect()
    assert _cancel_when(app, "collecting")
    assert app.wait_idle(60)
    assert app.state.images is None and app.state.phase == "idle"
    # a full collection, then training cancelled (or finished first: then it is whole)
    app.controls.grid_number.value = 5
    assert app.on_collect() and app.wait_idle(60)
    assert app.on_train()
    app.runner_cancel()
    assert app.wait_idle(60)
    loaded = app.state.loaded
    assert loaded is None or loaded.model.dims == 4
    if loaded is None:
        assert app.on_train() and app.wait_idle(60)
    # save, then a batch cancelled mid-way: the saved model file is intact
    path = app.files.root / "m.npz"
    app.controls.model_path_text.value = "m.npz"
    assert app.on_save() and app.wait_idle(30)
    import eigenspace

    size = path.stat().st_size
    assert app.on_batch()
    app.runner_cancel()
    assert app.wait_idle(60)
    assert path.stat().st_size == size and eigenspace.load(path).dims == 4
    assert sorted(p.name for p in app.files.root.iterdir()) == ["m.npz"]  # no temp files left
    # and everything still works
    assert app.on_position() and app.wait_idle(60)
    assert "Error after" in app.controls.status_md.content
    assert not app.state.errors, app.state.errors


def test_tracking_stopped_at_once_and_after_frames_then_positioning_works(tmp_path: Path) -> None:
    a = App(
        GuiOptions(
            scene="socket",
            grid=4,
            window_px=32,
            dims=4,
            workers=1,
            trials=2,
            files_dir=str(tmp_path / "files"),
        ),
        port=free_port(),
    )
    try:
        assert a.wait_idle(60)
        assert a.on_collect() and a.wait_idle(120)
        assert a.on_train() and a.wait_idle(60)
        for wait_s in (0.0, 1.5):
            assert a.on_start_tracking()
            time.sleep(wait_s)
            a.on_stop_tracking() or a.runner_cancel()
            assert a.wait_idle(60)
            assert a.state.phase == "idle"
        assert not a.state.errors, a.state.errors
        assert a.on_position() and a.wait_idle(60)
        assert "Error after" in a.controls.status_md.content
    finally:
        a.stop()
