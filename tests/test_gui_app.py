"""The GUI's wiring against a real viser server and the real rig, without a browser.

Handlers are called as the buttons' callbacks would call them; each test
checks the state the experiment layer leaves behind and which buttons are
enabled then.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest
from gui_harness import collect_and_train

from app.gui.app import App
from app.gui.state import BUTTONS


def _enabled(app: App) -> dict[str, bool]:
    return {label: not app.controls.buttons[label].disabled for label in BUTTONS}


def test_starts_with_the_default_scene_and_only_sensible_buttons(app: App) -> None:
    assert app.world is not None and app.world.config.scene == "pcb"
    assert app.state.phase == "idle"
    assert "pcb" in app.controls.status_md.content
    enabled = _enabled(app)
    assert enabled["Collect learning images"] and enabled["Load model"]
    for label in (
        "Train",
        "Position",
        "Run trials",
        "Save model",
        "Start tracking",
        "Stop tracking",
        "Cancel",
    ):
        assert not enabled[label], label
    # The robot and the camera are in the 3-D scene at once.
    assert app.scene_view.frustum is not None
    assert app.scene_view.robot is not None


def test_collect_train_position_run_through_the_experiment_layer(app: App) -> None:
    from app.experiments.learning import grid_points

    assert app.on_collect()
    assert app.wait_idle(60)
    images = app.state.images
    assert images is not None and images.shape == (25, 32, 32) and images.dtype == np.uint8
    cfg = app.state.images_config
    assert cfg.grid == (5, 5) and cfg.window_px == 32 and cfg.dofs == ("x", "y")
    assert app.scene_view.grid_points is not None
    assert len(grid_points(cfg)) == 25
    assert _enabled(app)["Train"] and not _enabled(app)["Position"]

    assert app.on_train()
    assert app.wait_idle(60)
    model = app.state.loaded.model
    assert model.dims == 4 and model.image_shape == (32, 32)
    _k, frac = app.controls.spectrum_plot.data
    np.testing.assert_allclose(frac, model.eigenvalues / model.eigenvalues.sum())
    assert app.scene_view.eigen_view is not None
    e = _enabled(app)
    assert e["Position"] and e["Run trials"] and e["Save model"]
    assert not e["Start tracking"], "pcb has no turntable"

    assert app.on_position()
    assert app.wait_idle(60)
    text = app.controls.status_md.content
    assert "Estimate:" in text and "Error after" in text and " mm" in text, text
    assert app.state.trial_index == 1


def test_position_to_a_displacement_set_with_the_sliders(app: App) -> None:
    collect_and_train(app)
    app.controls.random_check.value = False
    app.controls.buttons["Position"]  # exists
    app.controls.disp_sliders["x"].value = 2.0
    app.controls.disp_sliders["y"].value = -1.5
    assert app.on_position()
    assert app.wait_idle(60)
    assert "Start: x = +2.000 mm, y = -1.500 mm" in app.controls.status_md.content, (
        app.controls.status_md.content
    )


def test_batch_fills_the_histogram_and_summary(app: App) -> None:
    collect_and_train(app)
    assert app.on_batch()
    assert app.wait_idle(120)
    assert not app.state.errors, app.state.errors
    report = app.state.batch_json
    assert report is not None and report["trials"] == 4
    x, _y, mean_line, p95_line = app.controls.hist_plot.data
    t = report["translation_error_mm"]
    # The mean and the 95th percentile are vertical lines at their values [mm].
    assert x[np.argmax(mean_line)] == pytest.approx(t["mean"], rel=1e-5)
    assert x[np.argmax(p95_line)] == pytest.approx(t["p95"], rel=1e-5)
    assert "4 trials" in app.controls.summary_md.content
    assert f"p95 {t['p95']:.3f} mm" in app.controls.summary_md.content


def test_one_job_at_a_time_cancel_and_errors_never_stop_the_server(
    app: App, tmp_path: Path
) -> None:
    # A long collection (15 x 15), cancelled soon after it starts.
    app.controls.grid_number.value = 15
    assert app.on_collect()
    assert not app.on_train(), "a second job must be refused while one runs"
    deadline = time.monotonic() + 10
    while app.state.phase != "collecting" and time.monotonic() < deadline:
        time.sleep(0.01)
    assert _enabled(app)["Cancel"] and not _enabled(app)["Collect learning images"]
    assert app.runner_cancel()
    assert app.wait_idle(60)
    assert app.state.images is None
    assert "cancelled" in app.controls.status_md.content
    # An error (a model file that is not there) becomes a message; the server carries on.
    app.controls.model_path_text.value = "missing.npz"
    assert not app.on_load()
    assert (
        "Load model" in app.controls.status_md.content
        and "missing.npz" in app.controls.status_md.content
    )
    app.controls.grid_number.value = 5
    assert app.on_collect()
    assert app.wait_idle(60)
    assert app.state.images is not None and len(app.state.images) == 25


def test_save_and_load_round_trip(app: App, tmp_path: Path) -> None:
    collect_and_train(app)
    path = app.files.root / "gui-model.npz"
    app.controls.model_path_text.value = "gui-model.npz"
    assert app.on_save()
    assert app.wait_idle(30)
    assert path.is_file()
    before = app.state.loaded
    app.state.loaded = None
    assert app.on_load()
    assert app.wait_idle(30)
    after = app.state.loaded
    assert after is not None and after.config == before.config
    np.testing.assert_allclose(after.model.eigenvalues, before.model.eigenvalues)
    assert _enabled(app)["Position"]


def test_scene_change_reloads_the_world_and_defaults(app: App) -> None:
    import rig

    collect_and_train(app)
    app.controls.scene_dropdown.value = "hole-slot"  # as if chosen in the page
    app._on_scene_change()
    assert app.wait_idle(60)
    assert app.world.config.scene == "hole-slot"
    d = rig.scene_defaults("hole-slot")
    assert app.controls.range_sliders["theta"].visible and app.controls.dims_number.value == d.dims
    assert app.state.loaded is None and app.state.images is None
    assert not _enabled(app)["Position"]


def test_view_thread_drops_frames_rather_than_queueing(app: App) -> None:
    from app.gui.app import LiveFrame
    from app.gui.scene_view import ViewFrame

    taken_before = app.view.slot.n_taken
    t0 = time.perf_counter()
    for _ in range(2000):
        app.view.slot.put(LiveFrame(ViewFrame()))
    put_s = time.perf_counter() - t0
    time.sleep(0.3)
    assert put_s < 0.5, f"offering frames must not wait on the viewer ({put_s:.3f} s)"
    assert app.view.slot.n_dropped > 1000
    assert app.view.slot.n_taken - taken_before < 100


def test_uploaded_mesh_becomes_the_scene(app: App, tmp_path: Path) -> None:
    import trimesh
    from viser._gui_handles import UploadedFile

    mesh = trimesh.creation.box(extents=(0.06, 0.05, 0.01))
    path = tmp_path / "part.stl"
    mesh.export(path)
    app.controls.upload._impl.value = UploadedFile(
        "part.stl", path.read_bytes()
    )  # as the page would
    app._on_upload()
    assert app.wait_idle(60)
    assert not app.state.errors, app.state.errors
    assert app.world.config.scene == "mesh" and app.world.config.mesh_path.endswith("part.stl")
    assert (
        app.controls.scene_dropdown.value == "mesh" and app.controls.range_sliders["theta"].visible
    )
    cfg = app.learn_config()
    assert cfg.scene == "mesh" and cfg.dofs == ("x", "y", "theta")
    # the GUI learns with the scene defaults the CLI uses: the prefilter and the held-out threshold
    from app.experiments.learning import learn_config_for_scene

    default = learn_config_for_scene("mesh", mesh_path=cfg.mesh_path)
    assert (cfg.prefilter, cfg.prefilter_sigma_px) == (
        default.prefilter,
        default.prefilter_sigma_px,
    )
    assert cfg.prefilter is not None and cfg.threshold_images == default.threshold_images > 0
    app.controls.upload._impl.value = UploadedFile("notes.txt", b"hello")
    with pytest.raises(ValueError, match="unsupported mesh file"):
        app._on_upload()


def test_dragging_the_gizmo_sets_the_displacement(app: App) -> None:
    import viser.transforms as tf

    g = app.gizmo
    rest = np.asarray(g.position)
    # What the page sends when the user drags the handle by (+3 mm, -2 mm) and turns it 5 deg.
    g.wxyz = (tf.SO3(np.asarray(g.wxyz)) @ tf.SO3.from_z_radians(np.radians(5.0))).wxyz
    g.position = rest + np.array([0.003, -0.002, 0.0])
    for cb in g._impl_aux.update_cb:
        cb(None)
    assert app.controls.disp_sliders["x"].value == pytest.approx(3.0)
    assert app.controls.disp_sliders["y"].value == pytest.approx(-2.0)
    assert app.controls.disp_sliders["theta"].value == pytest.approx(5.0)
    assert app.controls.random_check.value is False


def test_after_training_the_camera_frames_the_manifold_and_the_marker_has_its_nearest_point(
    app: App,
) -> None:
    from app.gui.framing import RIG_BOX, corners, free_rect, project

    collect_and_train(app)
    eig = app.scene_view.eigen
    bounds = eig.drawn_bounds()
    assert bounds is not None
    # New pages open on a camera that shows the rig and the whole manifold clear of
    # the panels (a 1280 x 720 window: 936 x 720 of canvas beside the docked panel).
    cam = app.server.initial_camera
    uv = project(
        np.concatenate([corners(*RIG_BOX), corners(*bounds)]),
        cam.position,
        cam.look_at,
        cam.fov,
        936,
        720,
    )
    u0, u1, v0, v1 = free_rect(936, 720)
    assert np.all(
        (uv[:, 0] >= u0 - 0.5)
        & (uv[:, 0] <= u1 + 0.5)
        & (uv[:, 1] >= v0 - 0.5)
        & (uv[:, 1] <= v1 + 0.5)
    )
    # "View: rig" and "View: manifold" frame one box each.
    ((rig_lo, rig_hi),) = app.director.boxes("rig")
    ((m_lo, m_hi),) = app.director.boxes("manifold")
    np.testing.assert_array_equal(np.r_[rig_lo, rig_hi], np.r_[RIG_BOX[0], RIG_BOX[1]])
    np.testing.assert_array_equal(np.r_[m_lo, m_hi], np.r_[bounds[0], bounds[1]])
    assert len(app.director.boxes("both")) == 2
    # The current projection, its nearest manifold point (drawn beside it) and their gap.
    model = app.state.loaded.model
    f = model.project(app.world.window())
    eig.set_projection(f)
    dense = np.asarray(model.manifold_points)
    nearest = dense[np.argmin(np.sum((dense - f) ** 2, axis=1))]
    np.testing.assert_allclose(eig.nearest.position, eig.view.to_world(nearest), atol=1e-6)
    np.testing.assert_allclose(eig.marker.position, eig.view.to_world(f), atol=1e-6)
    np.testing.assert_allclose(
        np.asarray(eig.gap_line.points)[0],
        [eig.view.to_world(f), eig.view.to_world(nearest)],
        atol=1e-5,
    )
    # The marker is sized to the manifold's drawn box.
    assert eig.marker.radius == pytest.approx(0.045 * eig.size_m)


def test_plots_and_labels_a_person_can_read(app: App) -> None:
    c = app.controls
    # The batch button says how many trials the field beside it asks for.
    assert c.buttons["Run trials"].label == "Run 4 trials"
    c.trials_number.value = 25
    app._on_trials_change()  # what the field's update callback runs
    assert c.buttons["Run trials"].label == "Run 25 trials"
    # The distance error has its own (right) axis in the tracking plot.
    error_series = [
        s for s in c.track_plot.series if str(s.get("label", "")).startswith("distance error")
    ]
    assert len(error_series) == 1 and error_series[0]["scale"] == "error"
    assert any(a.get("scale") == "error" and a.get("side") == 1 for a in c.track_plot.axes)
    # The histogram says its unit and draws its mean and 95th percentile.
    assert "(mm)" in c.hist_plot.title
    assert [s["label"] for s in c.hist_plot.series][2:] == ["mean", "p95"]


def test_the_six_axis_arm_learns_six_dofs_and_its_manifold_is_a_coloured_cloud(app: App) -> None:
    """Robot picker: the arm drawn from its URDF; 6 DOFs from scattered samples; the
    manifold of m > 3 as the learning projections on e1..e3, coloured by a chosen DOF."""
    from app.gui.widgets import COLOUR_ALL

    scara_joints = app.scene_view.robot.get_actuated_joint_names()
    app.controls.robot_dropdown.value = "arm6"  # as if chosen in the page
    app._on_robot_change()
    assert app.wait_idle(60)
    assert app.world.config.robot == "arm6"
    arm_joints = app.scene_view.robot.get_actuated_joint_names()
    assert len(arm_joints) == 6 and len(scara_joints) == 4
    assert "arm6" in app.controls.status_md.content

    app.controls.dofs_text.value = "x, y, z, rx, ry, rz"
    app._on_dofs_change()
    assert (
        app.controls.range_sliders["rx"].visible and not app.controls.range_sliders["theta"].visible
    )
    for d in ("x", "y", "z"):
        app.controls.range_sliders[d].value = 2.0  # mm
    for d in ("rx", "ry", "rz"):
        app.controls.range_sliders[d].value = 1.0  # deg
    app.controls.sampling_dropdown.value = "sobol"
    app._on_sampling_change()
    assert app.controls.samples_number.visible and not app.controls.grid_number.visible
    app.controls.samples_number.value = 64
    collect_and_train(app)
    cfg = app.state.loaded.config
    assert cfg.robot == "arm6" and cfg.dofs == ("x", "y", "z", "rx", "ry", "rz")
    assert cfg.scattered and app.state.images.shape == (64, 32, 32)
    assert app.scene_view.grid_points is not None  # the 64 learning poses in the rig

    eigen = app.scene_view.eigen
    (cloud,) = eigen._nodes  # m > 3: no surface, one point cloud of the learning projections
    assert len(cloud.points) == len(app.state.loaded.model.manifold_points)
    assert tuple(app.controls.colour_dropdown.options) == (COLOUR_ALL, *cfg.dofs)
    by_size = np.array(cloud.colors)
    app.controls.colour_dropdown.value = "rz"
    app._on_colour_change()
    (cloud2,) = eigen._nodes
    q_rz = app.state.loaded.model.manifold_q[:, 5]
    c = np.asarray(cloud2.colors, dtype=float)
    assert not np.array_equal(c, by_size)
    # blue (-rz) to red (+rz): red minus blue rises with rz
    assert np.corrcoef(c[:, 0] - c[:, 2], q_rz)[0, 1] > 0.9
    assert eigen.marker is not None  # the current point and its trail stay

    assert app.on_position()
    assert app.wait_idle(60)
    assert not app.state.errors, app.state.errors
    text = app.controls.status_md.content
    assert "rx = " in text and "Error after" in text and " deg" in text, text
    # a displacement set with the sliders, rotations about the camera's axes included
    app.controls.random_check.value = False
    assert (
        app.controls.disp_sliders["rx"].visible and not app.controls.disp_sliders["theta"].visible
    )
    app.controls.disp_sliders["z"].value = 1.0  # mm
    app.controls.disp_sliders["rx"].value = 0.5  # deg
    assert app.on_position()
    assert app.wait_idle(60)
    assert not app.state.errors, app.state.errors
    start = app.controls.status_md.content.split("  \n")[0]
    assert "z = +1.000 mm" in start and "rx = +0.500 deg" in start, start


def test_dofs_the_robot_lacks_are_refused_at_collect(app: App) -> None:
    app.controls.dofs_text.value = "x, rx"  # the SCARA has no rx
    app._on_dofs_change()
    assert not app.on_collect()
    assert app.state.images is None


def test_a_sobol_set_learns_a_window_that_follows_with_the_follow_margin(app: App) -> None:
    app.controls.dofs_text.value = "x, y"
    app._on_dofs_change()
    for d in ("x", "y"):
        app.controls.range_sliders[d].value = 1.0  # mm: the view's shift within the margin
    assert not app.controls.follow_number.visible  # a grid cannot follow
    app.controls.sampling_dropdown.value = "sobol"
    app._on_sampling_change()
    assert app.controls.follow_number.visible
    app.controls.samples_number.value = 48
    app.controls.follow_number.value = 8
    collect_and_train(app)
    model = app.state.loaded.model
    w = app.state.loaded.config.window_px
    assert app.state.images.shape == (48, w + 16, w + 16)
    assert model.input_shape == (w + 16, w + 16) and model.image_shape == (w, w)
    # the scene loaded again with other controls: positioning renders the model's image
    app.controls.window_number.value = w - 8
    app._job_load_scene(threading.Event())
    assert app.world.config.window_px == w - 8 + 16  # smaller than the model's image
    assert app.on_position()
    assert app.wait_idle(60)
    assert not app.state.errors, app.state.errors
    assert "Error after" in app.controls.status_md.content
