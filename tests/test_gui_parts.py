"""The GUI's pure parts, without a server: slots, the job runner, enabling rules, plot data, manifold geometry."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from app.gui.jobs import Job, JobRunner
from app.gui.manifold_view import EigenView, grid_shape, manifold_geometry
from app.gui.plots import TRACK_SERIES, TrackHistory, histogram_steps, spectrum_series
from app.gui.slots import LatestSlot
from app.gui.state import BUTTONS, Snapshot, availability
from app.gui.status import StatusLine


def test_latest_slot_keeps_only_the_newest() -> None:
    slot: LatestSlot[int] = LatestSlot()
    assert slot.take() is None
    for i in range(5):
        slot.put(i)
    assert slot.take() == 4
    assert slot.take() is None
    assert (slot.n_put, slot.n_taken, slot.n_dropped) == (5, 1, 4)


def test_job_runner_runs_one_at_a_time_and_survives_errors() -> None:
    errors: list[str] = []
    finished: list[str] = []
    runner = JobRunner(
        on_error=lambda job, exc, tb: errors.append(f"{job.name}: {exc}"),
        on_finish=lambda job: finished.append(job.name),
    )
    try:
        gate = threading.Event()
        ran_on: list[threading.Thread] = []

        def slow(cancel: threading.Event) -> None:
            ran_on.append(threading.current_thread())
            gate.wait(5)

        assert runner.submit(Job("slow", slow))
        assert not runner.submit(Job("second", lambda c: None)), "a second job must be refused"
        assert runner.busy
        gate.set()
        assert runner.wait_idle(5)
        assert ran_on == [runner.thread]

        def boom(cancel: threading.Event) -> None:
            raise RuntimeError("kaput")

        assert runner.submit(Job("boom", boom))
        assert runner.wait_idle(5)
        assert errors == ["boom: kaput"]
        # Still alive after the error.
        done = threading.Event()
        assert runner.submit(Job("after", lambda c: done.set()))
        assert done.wait(5)
        assert runner.wait_idle(5)
        assert finished == ["slow", "boom", "after"]
    finally:
        runner.stop()


def test_job_runner_cancel_sets_the_jobs_event() -> None:
    runner = JobRunner()
    try:
        seen = threading.Event()

        def loop(cancel: threading.Event) -> None:
            while not cancel.wait(0.01):
                pass
            seen.set()

        assert not runner.cancel()
        assert runner.submit(Job("loop", loop))
        time.sleep(0.05)
        assert runner.cancel()
        assert seen.wait(5)
        assert runner.wait_idle(5)
    finally:
        runner.stop()


def _snap(**kw: object) -> Snapshot:
    base = dict(phase="idle", has_world=True, has_images=False, has_model=False, can_track=True)
    base.update(kw)
    return Snapshot(**base)  # type: ignore[arg-type]


class _Markdown:
    def __init__(self) -> None:
        self.writes: list[str] = []

    @property
    def content(self) -> str:
        return self.writes[-1]

    @content.setter
    def content(self, text: str) -> None:
        self.writes.append(text)


def test_a_frames_status_made_before_a_jobs_message_never_overwrites_it() -> None:
    md = _Markdown()
    line = StatusLine(md)
    seq = line.seq  # a tracking frame is made ...
    line.set("Tracking stopped after 12 frames")  # ... the job ends while it is drawn ...
    assert not line.offer("Tracking: estimate x = 0", seq)  # ... and its text comes late
    assert md.content == "Tracking stopped after 12 frames" == line.text
    assert line.offer("Tracking: estimate x = 1", line.seq)
    assert md.content == "Tracking: estimate x = 1"


def test_status_line_under_threads_ends_with_the_jobs_last_message() -> None:
    md = _Markdown()
    line = StatusLine(md)
    done = threading.Event()

    def frames() -> None:
        while True:
            seq = line.seq  # made before the check below: so before any final message
            if done.is_set():  # the job has ended: no frame is made after its message
                return
            time.sleep(0.0005)  # drawing the frame's images
            line.offer("Tracking: estimate", seq)

    threads = [threading.Thread(target=frames) for _ in range(3)]
    for t in threads:
        t.start()
    for i in range(100):
        line.set(f"message {i}")
        time.sleep(0.0002)
    done.set()
    line.set("Tracking stopped")
    for t in threads:
        t.join()
    assert md.content == "Tracking stopped" == line.text


def test_availability_rules() -> None:
    a = availability(_snap())
    assert set(a.buttons) == set(BUTTONS)
    assert a.enabled("Collect learning images") and a.enabled("Load model")
    for label in ("Train", "Position", "Run trials", "Save model", "Start tracking"):
        assert not a.enabled(label), label
    assert not a.enabled("Cancel") and not a.enabled("Stop tracking")
    assert availability(_snap(has_images=True)).enabled("Train")
    m = availability(_snap(has_model=True))
    assert m.enabled("Position") and m.enabled("Run trials") and m.enabled("Start tracking")
    assert not availability(_snap(has_model=True, can_track=False)).enabled("Start tracking")
    busy = availability(_snap(phase="collecting", has_model=True, has_images=True))
    assert busy.enabled("Cancel") and not busy.settings
    assert not any(busy.enabled(b) for b in BUTTONS if b != "Cancel")
    tracking = availability(_snap(phase="tracking", has_model=True))
    assert tracking.enabled("Stop tracking") and not tracking.enabled("Start tracking")
    assert not availability(_snap(has_world=False)).enabled("Collect learning images")


def test_spectrum_and_histogram() -> None:
    k, frac = spectrum_series(np.array([4.0, 3.0, 2.0, 1.0]))
    np.testing.assert_allclose(k, [1, 2, 3, 4])
    np.testing.assert_allclose(frac, [0.4, 0.3, 0.2, 0.1])
    rng = np.random.default_rng(0)
    errors = rng.rayleigh(0.2, size=1000)
    x, y, counts = histogram_steps(errors, bins=20)
    assert counts.sum() == 1000
    assert np.all(np.diff(x) > 0), "uPlot needs an increasing x"
    assert y.max() == counts.max() and y[0] == 0 and y[-1] == 0
    with pytest.raises(ValueError):
        histogram_steps(np.array([np.nan]))


def test_track_history_units_and_ring() -> None:
    h = TrackHistory(maxlen=3)
    for i in range(5):
        h.append(i * 0.1, np.array([0.001 * i, 0.002, np.radians(10)]), np.zeros(3), 0.0005)
    arrays = h.arrays()
    assert len(arrays) == 1 + len(TRACK_SERIES)
    t, dx, _ax, _dy, _ay, dth, _ath, err = arrays
    np.testing.assert_allclose(t, [0.2, 0.3, 0.4])
    np.testing.assert_allclose(dx, [2.0, 3.0, 4.0])  # mm
    np.testing.assert_allclose(dth, [10.0] * 3)  # deg
    np.testing.assert_allclose(err, [0.5] * 3)  # mm


def _grid_manifold(shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    axes = [np.linspace(-1, 1, n) for n in shape]
    mesh = np.meshgrid(*axes, indexing="ij")
    q = np.stack([m.ravel() for m in mesh], axis=1)
    # A known embedding into K = 5: f = (q0, q1, q0*q1, ...); shuffled order.
    f = np.concatenate([q, q[:, :1] * q[:, 1:2], np.zeros((len(q), 5 - q.shape[1] - 1))], axis=1)
    perm = np.random.default_rng(1).permutation(len(q))
    return f[perm], q[perm]


def test_grid_shape_recognises_a_shuffled_grid() -> None:
    _f, q = _grid_manifold((4, 6))
    found = grid_shape(q)
    assert found is not None
    shape, order = found
    assert shape == (4, 6)
    sorted_q = q[order].reshape(4, 6, 2)
    assert np.all(np.diff(sorted_q[:, 0, 0]) > 0) and np.all(np.diff(sorted_q[0, :, 1]) > 0)
    assert grid_shape(q[:-1]) is None


def test_manifold_geometry_two_and_three_parameters() -> None:
    f, q = _grid_manifold((9, 7))
    view = EigenView.fit(f, origin=(1.0, 0.0, 0.2), size_m=0.3)
    g = manifold_geometry(f, q, view)
    assert g.surface_vertices.shape == (63, 3) and g.points.shape[0] == 0
    assert g.surface_faces.shape == (2 * 8 * 6, 3) and g.surface_faces.max() == 62
    ext = g.surface_vertices.max(0) - g.surface_vertices.min(0)
    assert np.isclose(ext.max(), 0.3)
    np.testing.assert_allclose(
        (g.surface_vertices.max(0) + g.surface_vertices.min(0)) / 2, [1.0, 0.0, 0.2]
    )
    # The vertex whose q = 0 is mapped where the view puts f = 0 (the surface is the manifold).
    f3, q3 = _grid_manifold((5, 5, 5))
    view3 = EigenView.fit(f3, origin=(0.0, 0.0, 0.0), size_m=1.0)
    g3 = manifold_geometry(f3, q3, view3)
    assert g3.surface_vertices.shape == (25, 3)
    # The surface is the theta = 0 slice: here f[:3] = (x, y, theta), so theta = 0 there.
    expected = view3.to_world(np.c_[_xy(5), np.zeros(25)])
    np.testing.assert_allclose(g3.surface_vertices, expected, atol=1e-12)
    assert g3.points.shape[0] > 0 and g3.point_colors.shape == (g3.points.shape[0], 3)


def test_six_parameters_are_points_coloured_by_one_chosen_dof() -> None:
    from app.gui.manifold_view import displacement_colors

    rng = np.random.default_rng(5)
    half = np.array([2e-3, 2e-3, 2e-3, 0.02, 0.02, 0.03])
    q = rng.uniform(-1, 1, (200, 6)) * half
    f = rng.normal(size=(200, 12))
    view = EigenView.fit(f, origin=(0.0, 0.0, 0.0), size_m=1.0)
    g = manifold_geometry(f, q, view, half_range=half)
    assert g.surface_faces.shape[0] == 0 and g.points.shape == (200, 3)
    np.testing.assert_allclose(g.points, view.to_world(f))  # the projections on e1..e3
    by_rz = manifold_geometry(f, q, view, half_range=half, colour_dof=5)
    c = by_rz.point_colors.astype(float)
    # diverging: red minus blue has rz's sign (away from white at 0) ...
    clear = np.abs(q[:, 5]) > 0.1 * half[5]
    assert np.all(np.sign(c[clear, 0] - c[clear, 2]) == np.sign(q[clear, 5]))
    # ... and the other DOFs do not change it
    q_rz = np.zeros_like(q)
    q_rz[:, 5] = q[:, 5]
    np.testing.assert_array_equal(displacement_colors(q_rz, half, dof=5), by_rz.point_colors)
    with pytest.raises(ValueError, match="parameter 6"):
        displacement_colors(q, dof=6)


def test_dofs_typed_in_the_page_are_checked_against_the_robot() -> None:
    from app.gui.widgets import parse_dofs

    assert parse_dofs(" x, y ,theta", "scara") == ("x", "y", "theta")
    assert parse_dofs("x;rx", "arm6") == ("x", "rx")
    with pytest.raises(ValueError, match="the scara has no DOF 'rx'"):
        parse_dofs("x, rx", "scara")
    with pytest.raises(ValueError, match="twice"):
        parse_dofs("x, x", "arm6")
    with pytest.raises(ValueError, match="at least one"):
        parse_dofs(" , ", "scara")


def _xy(n: int) -> np.ndarray:
    a = np.linspace(-1, 1, n)
    X, Y = np.meshgrid(a, a, indexing="ij")
    return np.c_[X.ravel(), Y.ravel()]


def test_marked_histogram_keeps_the_counts_and_marks_mean_and_p95() -> None:
    from app.gui.plots import histogram_marked, histogram_steps

    v = np.random.default_rng(3).gamma(2.0, 0.05, 500)
    x, y, mean_line, p95_line = histogram_marked(v, bins=12)
    assert np.all(np.isfinite(np.c_[x, y, mean_line, p95_line])), "uPlot needs finite data"
    assert np.all(np.diff(x) >= 0)
    _x0, _y0, counts = histogram_steps(v, bins=12)
    assert x[np.argmax(mean_line)] == pytest.approx(v.mean(), rel=1e-6)
    assert x[np.argmax(p95_line)] == pytest.approx(np.percentile(v, 95), rel=1e-6)
    assert mean_line.max() == p95_line.max() == counts.max()
    assert np.count_nonzero(mean_line) == np.count_nonzero(p95_line) == 1
    added = np.zeros(x.shape, bool)
    for m in (v.mean(), np.percentile(v, 95)):
        added |= np.abs(x - m) <= 2e-6 * (x[-1] - x[0])
    np.testing.assert_array_equal(x[~added], _x0)  # the stepped curve itself is unchanged
    np.testing.assert_array_equal(y[~added], _y0)


@pytest.mark.parametrize(("w", "h"), [(936, 720), (1056, 900), (1576, 1080), (1200, 1000)])
def test_framing_puts_every_box_corner_in_the_free_part_of_the_canvas(w: int, h: int) -> None:
    from app.gui.framing import RIG_BOX, corners, frame_boxes, free_rect, project

    manifold = (np.array([0.8, 0.12, 0.12]), np.array([1.16, 0.48, 0.55]))
    pose = frame_boxes([RIG_BOX, manifold], canvas_w_px=w, canvas_h_px=h, fov_y_rad=0.9)
    uv = project(
        np.concatenate([corners(*RIG_BOX), corners(*manifold)]),
        pose.position,
        pose.look_at,
        0.9,
        w,
        h,
    )
    u0, u1, v0, v1 = free_rect(w, h)
    assert np.all((uv[:, 0] >= u0 - 1e-6) & (uv[:, 0] <= u1 + 1e-6)), uv
    assert np.all((uv[:, 1] >= v0 - 1e-6) & (uv[:, 1] <= v1 + 1e-6)), uv
    # As close as it can: the boxes touch the free part's edge on some side.
    gaps = [uv[:, 0].min() - u0, u1 - uv[:, 0].max(), uv[:, 1].min() - v0, v1 - uv[:, 1].max()]
    assert min(gaps) < 1.0, gaps


def test_the_batch_button_says_how_many_trials_it_runs() -> None:
    from app.gui.widgets import trials_label

    assert trials_label(1000) == "Run 1000 trials"
    assert trials_label(25) == "Run 25 trials"
    assert trials_label(1) == "Run 1 trial"


def test_the_normalised_window_is_the_models_input() -> None:
    import eigenspace
    from app.gui.compositing import model_input
    from eigenspace.normalize import as_prefilter

    rng = np.random.default_rng(0)
    win = rng.integers(0, 255, (24, 24)).astype(np.uint8)
    pf = as_prefilter({"kind": "gaussian", "sigma_px": 1.0})
    shown = model_input(win, pf)
    assert np.linalg.norm(shown) == pytest.approx(1.0)
    assert not np.allclose(shown, model_input(win, None)), "the prefilter must show"
    # What the model projects is exactly this image: f = E i_hat - E c (eq. 14).
    images = rng.integers(0, 255, (25, 24, 24)).astype(np.uint8)
    axes = [np.linspace(-1.0, 1.0, 5), np.linspace(-1.0, 1.0, 5)]
    model = eigenspace.fit(images, axes, dims=4, prefilter=pf)
    f = model.eigenvectors_flat @ model_input(win, model.prefilter).ravel() - model.mean_projection
    np.testing.assert_allclose(model.project(win), f, atol=1e-9)


def test_the_batch_summary_names_the_rotation_and_gives_each_dofs_error() -> None:
    from app.gui.status import batch_summary

    def report(dofs: list[str], rotation: bool) -> dict:
        s = {"mean": 0.0123, "std": 0.001, "median": 0.01, "p95": 0.02, "max": 0.03}
        out = {"trials": 8, "mode": "closed_loop", "dofs": dofs, "translation_error_mm": s,
               "out_of_range": 0, "locate_ms": {"median": 2.5},
               "axis_error": {d: {**s, "mean": 0.001 * (k + 1)} for k, d in enumerate(dofs)}}  # fmt: skip
        if rotation:
            out["rotation_error_deg"] = s
        return out

    arm = batch_summary(report(["x", "y", "z", "rx", "ry", "rz"], True))
    assert "rotation mean 0.012 deg" in arm and "theta" not in arm
    assert (
        "mean per DOF x 0.001 mm, y 0.002 mm, z 0.003 mm, rx 0.004 deg, ry 0.005 deg, rz 0.006 deg"
        in arm
    )
    scara = batch_summary(report(["x", "y", "theta"], True))
    assert "theta mean 0.012 deg" in scara and "theta 0.003 deg" in scara
    # one DOF: its error is the norm already
    assert "per DOF" not in batch_summary(report(["x"], False))


def test_a_window_that_follows_shows_what_the_model_sees_and_where() -> None:
    import eigenspace
    from app.gui.compositing import model_view, outline_quad
    from eigenspace import synthetic as syn

    tex = syn.texture(128, seed=2, blur_px=1.5)
    q = eigenspace.sobol_poses(24, np.array([1.0, 1.0]), seed=0)
    views = syn.plane_windows(tex, q, 48, dofs=("x", "y"), supersample=2, order=1)
    images = syn.to_sensor(views, seed=1)
    model = eigenspace.fit(images, poses=q, dims=4, registration=eigenspace.Registration(32))
    shown, quad = model_view(model, images[0])
    assert shown.shape == model.image_shape == (32, 32)
    assert np.linalg.norm(shown) == pytest.approx(1.0)  # what the model projects (eq. 3)
    np.testing.assert_allclose(quad[0], [8.0, 8.0], atol=0.1)  # centred in the margin at q = 0
    # a fixed window: the whole window, no quadrilateral
    fixed = eigenspace.fit(images[:, 8:40, 8:40], poses=q, dims=4)
    shown, quad2 = model_view(fixed, images[0, 8:40, 8:40])
    assert quad2 is None and shown.shape == (32, 32)
    # the quadrilateral drawn on the camera image, offset by the window's box
    rgb = np.zeros((100, 120, 3), np.uint8)
    out = outline_quad(rgb, (20.0, 10.0, 48.0, 48.0), quad, (48, 48))
    assert tuple(out[18, 28]) == (255, 60, 40)  # its top left corner: (8, 8) + (20, 10)
    assert not out[60:, :].any() and not out[:, :25].any()
    assert not rgb.any()  # a copy
    # the camera panel's image at half the sensor's size: the window's box is halved too
    half = outline_quad(rgb, (10.0, 5.0, 24.0, 24.0), quad, (48, 48))
    assert tuple(half[9, 14]) == (255, 60, 40)  # (8.5 / 2 - 0.5, ...) + (10, 5), rounded
    assert not half[31:, :].any() and not half[:, :12].any()
