"""The viewer takes a user's object with its textures (a ZIP bundle) and draws the learnability."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np
import pytest

from app.experiments.user_bench import textured_board
from app.gui.app import App
from app.gui.learnability_view import BAR_COLOURS, learnability_picture, report_picture


def _pixels(img: np.ndarray, rgb: tuple[int, int, int]) -> int:
    return int(np.all(img == np.array(rgb, np.uint8), axis=-1).sum())


def test_the_picture_draws_a_bar_per_dof_and_series():
    units = {"x": "mm", "theta": "deg"}
    only = learnability_picture({"x": 0.001, "theta": 0.002}, units, {"x": 0.5, "theta": 1.0})
    assert only.shape == (18 + 2 * 40 + 16, 320, 3) and only.dtype == np.uint8
    legend = _pixels(learnability_picture({"x": 1.0}, {"x": "mm"}, {"x": 1.0}),
                     BAR_COLOURS["measured"])  # fmt: skip
    assert _pixels(only, BAR_COLOURS["measured"]) == legend  # the legend swatch alone
    both = learnability_picture({"x": 0.001, "theta": 0.002}, units, {"x": 0.5, "theta": 1.0},
                                predicted={"x": 0.01, "theta": 0.02},
                                measured={"x": 0.1, "theta": 0.2})  # fmt: skip
    assert _pixels(both, BAR_COLOURS["measured"]) > legend + 100
    # a longer std is a longer bar (log scale; the half step and the batch fix the axis)
    axis = {"predicted": {"x": 0.001}, "measured": {"x": 0.001}}
    short = learnability_picture({"x": 0.01}, {"x": "mm"}, {"x": 1.0}, **axis)
    long = learnability_picture({"x": 0.1}, {"x": "mm"}, {"x": 1.0}, **axis)
    assert _pixels(long, BAR_COLOURS["bound"]) > _pixels(short, BAR_COLOURS["bound"])
    # an unobservable DOF is a full red bar
    red = learnability_picture({"x": None}, {"x": "mm"}, {"x": 1.0})
    assert _pixels(red, (224, 49, 49)) > 2000


@pytest.mark.slow  # collects, trains and runs a batch in a real viewer
def test_a_zip_bundle_upload_is_learned_with_its_texture_and_the_report_drawn(
    app: App, tmp_path: Path
) -> None:
    from viser._gui_handles import UploadedFile

    obj = textured_board(tmp_path / "board")
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for p in obj.parent.iterdir():
            z.writestr(p.name, p.read_bytes())
    app.controls.upload._impl.value = UploadedFile("board.zip", buf.getvalue())  # as the page
    app._on_upload()
    assert app.wait_idle(60)
    assert not app.state.errors, app.state.errors
    assert app.world.config.mesh_path.endswith("board/board.obj")
    blank = np.asarray(app.controls.learnability_image.image).copy()
    app.controls.set_learning(("x", "y"), (0.005, 0.005), 5, 32, 4)  # small: a fast test
    assert app.on_collect() and app.wait_idle(120)
    assert not app.state.errors, app.state.errors
    assert "Learnability: predicted std" in app.controls.status_md.content
    drawn = np.asarray(app.controls.learnability_image.image)
    assert drawn.shape != blank.shape and _pixels(drawn, BAR_COLOURS["bound"]) > 50
    # after a batch: the estimates' predicted std and the measured std beside the bound
    assert app.on_train() and app.wait_idle(120)
    assert not app.state.errors, app.state.errors
    assert app.on_batch() and app.wait_idle(120)
    after = np.asarray(app.controls.learnability_image.image)
    loaded = app.state.loaded
    expected = report_picture(loaded.model.metadata["learnability"], loaded.config,
                              app.state.batch_json)  # fmt: skip
    np.testing.assert_array_equal(after, expected)
    legend = _pixels(learnability_picture({"x": 1.0}, {"x": "mm"}, {"x": 1.0}),
                     BAR_COLOURS["predicted"])  # fmt: skip
    assert _pixels(after, BAR_COLOURS["predicted"]) > legend
