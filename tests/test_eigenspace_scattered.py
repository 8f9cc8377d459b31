"""Scattered learning: eigenspace.fit(images, poses=Q) against synthetic 6-DOF ground truth.

The images are windows of a textured plane seen by a pinhole camera from 120
mm under a known displacement (``eigenspace.synthetic.plane_windows``: the
exact plane-to-image homography, supersampled), 8-bit with sigma = 2 grey
levels of noise, for learning and test images alike.  No simulator.
"""

from __future__ import annotations

import numpy as np
import pytest

import eigenspace
from eigenspace import synthetic as syn
from eigenspace.scattered import PoseError, RbfManifold, pose_frame, sobol_poses


def _render(tex, q, window, dofs, seed, cam):
    return syn.to_sensor(
        syn.plane_windows(tex, q, window, dofs=dofs, camera=cam, supersample=2),
        noise_sigma=2.0,
        seed=seed,
    )


@pytest.fixture(scope="module")
def tex():
    return syn.texture(512, seed=2, blur_px=3.0)


def test_plane_renderer_is_exact_for_a_translation_of_one_pixel(tex):
    cam = syn.PlaneCamera(height_mm=120.0, mm_per_px=0.25)
    w0 = syn.plane_windows(tex, np.zeros((1, 2)), 32, camera=cam)[0]
    # the camera moves +x (+y) by one pixel's footprint: the view moves one pixel left (down)
    wx = syn.plane_windows(tex, np.array([[0.25, 0.0]]), 32, camera=cam)[0]
    wy = syn.plane_windows(tex, np.array([[0.0, 0.25]]), 32, camera=cam)[0]
    np.testing.assert_allclose(wx[:, :-1], w0[:, 1:], atol=1e-9)
    np.testing.assert_allclose(wy[1:, :], w0[:-1, :], atol=1e-9)
    # moving up by z scales the view about the centre: the centre pixel's content stays
    wz = syn.plane_windows(tex, np.array([[0.0, 0.0, 12.0]]), 32, dofs=("x", "y", "z"), camera=cam)
    assert not np.allclose(wz[0], w0)
    hs = syn.plane_homographies(
        syn.full_plane_poses(np.array([[0, 0, 12.0]]), ("x", "y", "z")), 32, cam
    )
    centre = hs[0] @ np.array([16.0, 16.0, 1.0])
    np.testing.assert_allclose(centre[:2] / centre[2], [0.0, 0.0], atol=1e-12)


def test_sobol_poses_cover_the_box_and_start_at_zero():
    q = sobol_poses(256, [2.0, 1.0, 5.0], seed=3)
    assert q.shape == (256, 3)
    assert np.array_equal(q[0], np.zeros(3))
    assert np.all(np.abs(q) <= [2.0, 1.0, 5.0])
    # spread: every octant of the box holds about an eighth of the points
    counts = np.bincount(((q > 0) * [1, 2, 4]).sum(axis=1), minlength=8)
    assert counts.min() >= 24


def test_rbf_manifold_interpolates_and_its_jet_is_the_derivative():
    q = sobol_poses(200, [1.0, 2.0, 3.0, 1.0], seed=0)
    f = np.column_stack([np.sin(q[:, 0] + q[:, 1]), q[:, 2] ** 2 / 9, np.cos(q[:, 3] * q[:, 0])])
    net = RbfManifold.fit(q, f)
    np.testing.assert_allclose(net.evaluate(q), f, atol=1e-6)
    q0 = np.array([0.3, -1.2, 0.4, 0.1])
    jet = net.jet(q0)
    h = 1e-6
    fd = np.array([(net.value(q0 + h * e) - net.value(q0 - h * e)) / (2 * h) for e in np.eye(4)])
    np.testing.assert_allclose(jet[0], net.value(q0), atol=1e-12)
    np.testing.assert_allclose(jet[1:], fd, atol=1e-6)


def _rotated_box(n=256, seed=0):
    """Sobol poses in a thin box along (1, -1) and (1, 1) of (x, y), aspect 8, and a 3rd DOF."""
    b = np.array([[1.0, 0.125, 0.0], [-1.0, 0.125, 0.0], [0.0, 0.0, 0.5]])
    return sobol_poses(n, [1.0, 1.0, 1.0], seed=seed) @ b.T, b


def test_pose_frame_is_the_box_for_dof_aligned_poses_and_whitens_a_diagonal_box():
    q = sobol_poses(256, [2.0, 1.0, 5.0], seed=3)
    offset, axes, scale = pose_frame(q)
    assert np.array_equal(axes, np.eye(3))
    np.testing.assert_allclose(scale, 0.5 * (q.max(axis=0) - q.min(axis=0)))
    qr, _ = _rotated_box()
    offset, axes, scale = pose_frame(qr)
    u = ((qr - offset) @ axes) / scale
    assert np.abs(u).max() == pytest.approx(1.0)
    # whitened: the diagonal box's thin side is as wide in u as its long one
    cov = np.cov(u, rowvar=False)
    np.testing.assert_allclose(cov, cov[0, 0] * np.eye(3), atol=1e-9)


def test_rbf_on_a_diagonal_box_interpolates_better_than_on_its_bounding_box_and_jet_is_exact():
    qr, b = _rotated_box(256)

    # varies fast across the thin side (1, 1) and slowly along the long one (1, -1)
    def fn(q):
        s, t = q[:, 0] + q[:, 1], q[:, 0] - q[:, 1]
        return np.column_stack([np.sin(12 * s + 0.5 * t), np.cos(8 * s) * t, q[:, 2] ** 2])

    net = RbfManifold.fit(qr, fn(qr), max_centers=128)
    box = RbfManifold.fit(qr, fn(qr), max_centers=128, whiten=False)
    assert not np.allclose(net.axes, np.eye(3)) and np.array_equal(box.axes, np.eye(3))
    test = np.random.default_rng(5).uniform(-0.9, 0.9, (300, 3)) @ b.T
    err_white = np.abs(net.evaluate(test) - fn(test)).mean()
    err_box = np.abs(box.evaluate(test) - fn(test)).mean()
    assert err_white < 0.5 * err_box
    q0 = test[7]
    jet = net.jet(q0)
    h = 1e-6
    fd = np.array([(net.value(q0 + h * e) - net.value(q0 - h * e)) / (2 * h) for e in np.eye(3)])
    np.testing.assert_allclose(jet[0], net.value(q0), atol=1e-12)
    np.testing.assert_allclose(jet[1:], fd, rtol=1e-5, atol=1e-5)
    # the model-file arrays carry the frame; files without it load as the identity
    back = RbfManifold.from_arrays(net.arrays())
    np.testing.assert_array_equal(back.evaluate(test), net.evaluate(test))
    old = {k: v for k, v in RbfManifold.fit(sobol_poses(64, [1, 1], seed=1), np.ones((64, 1)))
           .arrays().items() if k != "rbf_axes"}  # fmt: skip
    assert np.array_equal(RbfManifold.from_arrays(old).axes, np.eye(2))


@pytest.fixture(scope="module")
def grid_pair(tex):
    """A 2-DOF (x, y) 9 x 9 grid over +-2 mm, fitted as a grid and as scattered poses."""
    cam = syn.PlaneCamera(mm_per_px=0.5)
    ax = np.linspace(-2.0, 2.0, 9)
    q = syn.grid(ax, ax)
    imgs = _render(tex, q, 32, ("x", "y"), 1, cam)
    grid = eigenspace.fit(imgs, [ax, ax], dims=8)
    order = np.random.default_rng(0).permutation(len(q))  # any order
    scattered = eigenspace.fit(imgs[order], poses=q[order], dims=8)
    rng = np.random.default_rng(1)
    qt = rng.uniform(-1.8, 1.8, (40, 2))
    return grid, scattered, qt, _render(tex, qt, 32, ("x", "y"), 2, cam)


def test_grid_and_scattered_paths_agree_on_a_2dof_grid(grid_pair):
    grid, scattered, qt, test = grid_pair
    assert scattered.layout == "scattered" and grid.layout == "grid"
    a = np.array([grid.locate(im).q for im in test])
    b = np.array([scattered.locate(im).q for im in test])
    # both recover the truth (0.5 mm pixels, 0.5 mm learning step) ...
    assert np.abs(a - qt).mean() < 0.01 and np.abs(b - qt).mean() < 0.01
    # ... and each other, to a fraction of their own error
    assert np.abs(a - b).mean() < 0.01
    assert scattered.threshold == pytest.approx(grid.threshold, rel=0.5)


def test_scattered_2dof_recovers_q(tex):
    cam = syn.PlaneCamera(mm_per_px=0.5)
    q = sobol_poses(128, [2.0, 2.0], seed=1)
    model = eigenspace.fit(_render(tex, q, 32, ("x", "y"), 1, cam), poses=q, dims=8)
    qt = np.random.default_rng(4).uniform(-1.8, 1.8, (40, 2))
    test = _render(tex, qt, 32, ("x", "y"), 3, cam)
    for search in ("index", "inverse"):
        locs = [model.locate(im, search=search) for im in test]
        err = np.abs(np.array([loc.q for loc in locs]) - qt)
        assert err.mean() < 0.01 and err.max() < 0.05, (search, err.mean(), err.max())
        assert all(loc.in_range for loc in locs)
        assert all(loc.covariance.shape == (2, 2) for loc in locs)


@pytest.mark.slow
def test_scattered_4dof_recovers_q(tex):
    """x, y, z [mm], rz [deg] (the SCARA's x, y, z, theta): 512 Sobol samples, 48 px."""
    cam = syn.PlaneCamera(mm_per_px=0.5)
    dofs = ("x", "y", "z", "rz")
    half = np.array([2.0, 2.0, 4.0, 3.0])
    q = sobol_poses(512, half, seed=1)
    model = eigenspace.fit(_render(tex, q, 48, dofs, 1, cam), poses=q, dims=16)
    qt = np.random.default_rng(4).uniform(-0.8, 0.8, (40, 4)) * half
    err = np.abs(np.array([model.locate(im).q for im in _render(tex, qt, 48, dofs, 3, cam)]) - qt)
    assert np.all(err.mean(axis=0) < [0.02, 0.02, 0.1, 0.02]), err.mean(axis=0)


@pytest.mark.slow
def test_scattered_6dof_recovers_q(tex):
    """All six DOF: 2048 Sobol samples, 64 px at 120 mm (a badly conditioned window)."""
    cam = syn.PlaneCamera(mm_per_px=0.25)
    half = np.array([1.0, 1.0, 2.0, 0.5, 0.5, 2.0])
    q = sobol_poses(2048, half, seed=1)
    model = eigenspace.fit(_render(tex, q, 64, None, 1, cam), poses=q, dims=30)
    qt = np.random.default_rng(4).uniform(-0.8, 0.8, (30, 6)) * half
    err = np.abs(np.array([model.locate(im).q for im in _render(tex, qt, 64, None, 3, cam)]) - qt)
    assert np.all(err.mean(axis=0) < 0.5 * half), err.mean(axis=0) / half


def test_scattered_model_round_trips_through_its_file(grid_pair, tmp_path):
    _, scattered, _, test = grid_pair
    path = scattered.save(tmp_path / "s.npz")
    loaded = eigenspace.load(path)
    assert loaded.layout == "scattered" and np.array_equal(loaded.poses, scattered.poses)
    for im in test[:5]:
        a, b = scattered.locate(im), loaded.locate(im)
        assert np.array_equal(a.q, b.q) and a.distance == b.distance
        c, d = scattered.locate(im, search="inverse"), loaded.locate(im, search="inverse")
        assert np.array_equal(c.q, d.q)
    # the robust locate works on it (its pixel method)
    r = loaded.locate_robust(test[0])
    assert r.method == "pixels" and r.in_range


def test_a_version_1_file_still_loads():
    """tests/test_eigenspace_v1_model.npz was written by the version 1 writer (grid only)."""
    from pathlib import Path

    model = eigenspace.load(Path(__file__).with_name("test_eigenspace_v1_model.npz"))
    assert model.layout == "grid" and model.grid_shape == (5, 5)
    assert model.metadata == {"made_by": "format version 1"}
    spec = syn.texture_spectrum(64, seed=11, blur_px=1.5)
    img = syn.to_sensor(syn.shifted_windows(spec, np.array([[0.7, -1.1]]), 16), seed=3)[0]
    loc = model.locate(img)
    # the figures the version 1 code gave for this image
    np.testing.assert_allclose(loc.q, [0.6788098, -1.09707154], atol=1e-6)
    assert loc.in_range


def test_inverse_search_needs_a_scattered_model(grid_pair):
    grid, _, _, test = grid_pair
    with pytest.raises(eigenspace.EigenspaceError, match="scattered"):
        grid.locate(test[0], search="inverse")


@pytest.mark.parametrize(
    ("poses", "match"),
    [
        (np.zeros(20), r"shape \(M, m\)"),
        (np.zeros((20, 7)), "m = 1..6"),
        ("nan", "NaN"),
        ("dup", "duplicate"),
        ("few", "too few"),
        ("count", "one pose per image"),
        ("flat", "do not vary"),
    ],
)
def test_bad_poses_are_refused_with_a_pose_error(poses, match):
    rng = np.random.default_rng(0)
    q = sobol_poses(20, [1.0, 1.0])
    imgs = rng.integers(0, 255, (20, 8, 8)).astype(np.uint8)
    if isinstance(poses, str):
        if poses == "nan":
            q[3, 1] = np.nan
        elif poses == "dup":
            q[7] = q[2]
        elif poses == "few":
            q, imgs = q[:4], imgs[:4]
        elif poses == "count":
            imgs = imgs[:-1]
        elif poses == "flat":
            q[:, 1] = 0.5
        poses = q
    with pytest.raises(PoseError, match=match):
        eigenspace.fit(imgs, poses=poses, dims=4)


def test_exactly_one_of_axes_and_poses():
    imgs = np.random.default_rng(0).integers(0, 255, (9, 8, 8)).astype(np.uint8)
    ax = np.linspace(-1, 1, 3)
    with pytest.raises(eigenspace.EigenspaceError, match="exactly one"):
        eigenspace.fit(imgs, [ax, ax], poses=syn.grid(ax, ax), dims=3)
    with pytest.raises(eigenspace.EigenspaceError, match="exactly one"):
        eigenspace.fit(imgs, dims=3)


def test_smoothing_averages_the_learning_noise_over_a_small_box(tex):
    """A box of +-0.2 px: the sensor noise is a fair part of the learning images' differences."""
    cam = syn.PlaneCamera(mm_per_px=0.5)
    q = sobol_poses(256, [0.1, 0.1], seed=1)
    imgs = _render(tex, q, 32, ("x", "y"), 1, cam)
    qt = np.random.default_rng(4).uniform(-0.08, 0.08, (60, 2))
    test = _render(tex, qt, 32, ("x", "y"), 3, cam)
    errs = {}
    for sm in (None, 1.0):
        model = eigenspace.fit(imgs, poses=q, dims=8, smoothing=sm)
        errs[sm] = np.abs(np.array([model.locate(im).q for im in test]) - qt).mean()
    assert errs[1.0] < 0.8 * errs[None], errs
    with pytest.raises(eigenspace.EigenspaceError, match="smoothing must be a positive"):
        eigenspace.fit(imgs, poses=q, dims=8, smoothing=-1.0)
    with pytest.raises(eigenspace.EigenspaceError, match="scattered poses"):
        eigenspace.fit(imgs[:9], [np.arange(3.0), np.arange(3.0)], dims=4, smoothing=1.0)
