"""A window that follows the object (eigenspace.registered), on a synthetic textured plane."""

from __future__ import annotations

import numpy as np
import pytest

import eigenspace
from eigenspace import synthetic as syn
from eigenspace.errors import EigenspaceError, ImageError

DOFS = ("x", "y", "z", "rz")
HALF = np.array([2.0, 2.0, 4.0, 4.0])  # mm, mm, mm, deg: a shift of +-8 px, a zoom of +-3 %
WINDOW, OUTER = 64, 112
PREFILTER = {"kind": "gaussian", "sigma_px": 2.0}


@pytest.fixture(scope="module")
def plane() -> dict[str, np.ndarray]:
    tex = syn.texture(256, seed=3, blur_px=1.5)
    q = eigenspace.sobol_poses(512, HALF, seed=0)
    held = np.random.default_rng(1).uniform(-0.8, 0.8, (40, 4)) * HALF
    views = syn.plane_windows(tex, np.vstack([q, held]), OUTER, dofs=DOFS, supersample=2, order=1)
    images = syn.to_sensor(views, seed=2)
    return {"q": q, "held": held, "learn": images[: len(q)], "test": images[len(q) :]}


def _centre(images: np.ndarray) -> np.ndarray:
    c = (OUTER - WINDOW) // 2
    return images[..., c : c + WINDOW, c : c + WINDOW]


@pytest.fixture(scope="module")
def registered(plane: dict[str, np.ndarray]) -> eigenspace.EigenspaceModel:
    return eigenspace.fit(
        plane["learn"], poses=plane["q"], dims=20, prefilter=PREFILTER,
        registration=eigenspace.Registration(WINDOW),
    )  # fmt: skip


def test_a_registered_window_locates_far_better_than_a_fixed_one(plane, registered) -> None:
    # the same 512 poses and prefilter; the fixed window sees the centre of the same views.
    # Measured: fixed 0.0086, 0.0116 mm, 0.61 mm, 0.083 deg; registered 0.0009, 0.0009,
    # 0.024 mm, 0.0094 deg (mean |error| over 40 held-out views)
    fixed = eigenspace.fit(_centre(plane["learn"]), poses=plane["q"], dims=20, prefilter=PREFILTER)
    e_fixed = np.abs(np.array([fixed.locate(v).q for v in _centre(plane["test"])]) - plane["held"])
    e_reg = np.abs(np.array([registered.locate(v).q for v in plane["test"]]) - plane["held"])
    assert np.all(e_reg.mean(0) < e_fixed.mean(0) / 3.0), (e_reg.mean(0), e_fixed.mean(0))
    assert np.all(e_reg.mean(0) < [0.003, 0.003, 0.08, 0.03]), e_reg.mean(0)
    assert all(registered.locate(v).in_range for v in plane["test"][:10])


def test_the_model_takes_the_larger_image_and_its_points_carry_the_warp(registered) -> None:
    assert registered.input_shape == (OUTER, OUTER)
    assert registered.image_shape == (WINDOW, WINDOW)
    assert registered.feature_dims == registered.dims + 10
    assert registered.manifold_points.shape[1] == registered.feature_dims


def test_a_registered_model_file_locates_bit_identically(registered, plane, tmp_path) -> None:
    path = registered.save(tmp_path / "reg.npz")
    back = eigenspace.load(path)
    for v in plane["test"][:5]:
        a, b = registered.locate(v), back.locate(v)
        assert np.array_equal(a.q, b.q) and a.distance == b.distance
    assert back.registration == registered.registration


def test_bad_input_to_a_registered_model_is_named(registered, plane) -> None:
    with pytest.raises(ImageError, match="112 x 112"):
        registered.locate(_centre(plane["test"][0]))
    with pytest.raises(EigenspaceError, match="robust"):
        registered.locate_robust(plane["test"][0])
    with pytest.raises(EigenspaceError, match="q = 0"):
        eigenspace.fit(plane["learn"][1:], poses=plane["q"][1:], dims=5,
                       registration=eigenspace.Registration(WINDOW))  # fmt: skip
    with pytest.raises(ImageError, match="larger than"):
        eigenspace.fit(_centre(plane["learn"]), poses=plane["q"], dims=5,
                       registration=eigenspace.Registration(WINDOW))  # fmt: skip
    with pytest.raises(ImageError, match="same margin"):
        eigenspace.fit(plane["learn"][:, 1:, 1:], poses=plane["q"], dims=5,
                       registration=eigenspace.Registration(WINDOW))  # fmt: skip
    with pytest.raises(EigenspaceError, match="scattered poses"):
        eigenspace.fit(plane["learn"][:9], [np.arange(3.0), np.arange(3.0)], dims=3,
                       registration=eigenspace.Registration(WINDOW))  # fmt: skip
    with pytest.raises(EigenspaceError, match="weight"):
        eigenspace.Registration(WINDOW, weight=0.0)


def test_a_view_the_registration_loses_is_out_of_range_and_a_learning_one_is_named(
    registered, plane
) -> None:
    from eigenspace.registered import lost_views

    flat = np.full((OUTER, OUTER), 90.0)  # no contrast: nothing to register on
    lost = registered.locate(flat)
    assert not lost.in_range
    seen = [registered.locate(v).distance for v in plane["test"][:3]]
    assert lost_views(registered, np.array([*seen, lost.distance])).tolist() == [3]
    bad = plane["learn"].astype(np.float64)
    bad[5] = 90.0
    with pytest.raises(EigenspaceError, match="learning image 5 cannot be registered"):
        eigenspace.fit(bad, poses=plane["q"], dims=5, registration=eigenspace.Registration(WINDOW))


# -- a registration binned by 2 (Registration.subsample) under a 4 px blur -----------------
WIDE_WINDOW, WIDE_OUTER = 128, 176
WIDE_PREFILTER = {"kind": "gaussian", "sigma_px": 4.0}


@pytest.fixture(scope="module")
def wide() -> dict[str, np.ndarray]:
    tex = syn.texture(384, seed=4, blur_px=1.5)
    half = np.array([2.0, 2.0, 4.0, 4.0])
    q = eigenspace.sobol_poses(256, half, seed=1)
    held = np.random.default_rng(5).uniform(-0.8, 0.8, (30, 4)) * half
    views = syn.plane_windows(
        tex, np.vstack([q, held]), WIDE_OUTER, dofs=DOFS, supersample=2, order=1
    )
    images = syn.to_sensor(views, seed=6)
    return {"q": q, "held": held, "learn": images[: len(q)], "test": images[len(q) :]}


def _wide_fit(wide: dict[str, np.ndarray], subsample: int | None) -> eigenspace.EigenspaceModel:
    return eigenspace.fit(
        wide["learn"], poses=wide["q"], dims=20, prefilter=WIDE_PREFILTER,
        registration=eigenspace.Registration(WIDE_WINDOW, subsample=subsample),
    )  # fmt: skip


def _mean_error(model: eigenspace.EigenspaceModel, wide: dict[str, np.ndarray]) -> np.ndarray:
    est = np.array([model.locate(v).q for v in wide["test"]])
    return np.abs(est - wide["held"]).mean(axis=0)


def test_a_4px_blur_bins_the_registration_by_2_and_locates_as_well_as_unbinned(wide) -> None:
    binned, full = _wide_fit(wide, None), _wide_fit(wide, 1)
    assert binned.registration.subsample == 2 and full.registration.subsample == 1
    # the binned model's window is the image blurred by the registration, half the size,
    # and it has no prefilter of its own; it takes the same images
    assert binned.image_shape == (WIDE_WINDOW // 2, WIDE_WINDOW // 2)
    assert binned.prefilter is None and full.prefilter is not None
    assert binned.registration.sigma_px == 4.0
    assert binned.input_shape == full.input_shape == (WIDE_OUTER, WIDE_OUTER)
    e_bin, e_full = _mean_error(binned, wide), _mean_error(full, wide)
    # measured (mean |error| over 30 held-out views): binned 0.0013, 0.0010, 0.014 mm,
    # 0.0063 deg; unbinned 0.0011, 0.0011, 0.010 mm, 0.0054 deg
    assert np.all(e_bin < 1.5 * e_full + [2e-4, 2e-4, 5e-3, 1e-3]), (e_bin, e_full)
    assert np.all(e_bin < [0.003, 0.003, 0.04, 0.015]), e_bin


def test_a_binned_model_file_round_trips_and_an_older_file_loads_unbinned(wide, tmp_path) -> None:
    binned = _wide_fit(wide, None)
    back = eigenspace.load(binned.save(tmp_path / "binned.npz"))
    assert back.registration == binned.registration
    for v in wide["test"][:3]:
        a, b = binned.locate(v), back.locate(v)
        assert np.array_equal(a.q, b.q) and a.distance == b.distance
    # a file written before the field existed was learned unbinned, with the prefilter's blur
    full = _wide_fit(wide, 1)
    state = full.state()
    state["registration"] = {
        k: v for k, v in state["registration"].items() if k not in ("subsample", "sigma_px")
    }
    old = eigenspace.EigenspaceModel.from_state(state)
    assert old.registration.subsample == 1 and old.registration.sigma_px == 4.0
    assert np.array_equal(old.locate(wide["test"][0]).q, full.locate(wide["test"][0]).q)


def test_a_subsampling_that_does_not_fit_the_window_is_named(wide) -> None:
    with pytest.raises(ImageError, match="divide by 3"):
        _wide_fit(wide, 3)
    with pytest.raises(EigenspaceError, match="subsample"):
        eigenspace.Registration(WIDE_WINDOW, subsample=0)
    with pytest.raises(EigenspaceError, match="subsample"):
        eigenspace.Registration(WIDE_WINDOW, subsample=1.5)  # type: ignore[arg-type]
    # a 2 px blur stays unbinned: the binned grid would alias
    two = eigenspace.fit(
        wide["learn"], poses=wide["q"], dims=10, prefilter={"kind": "gaussian", "sigma_px": 2.0},
        registration=eigenspace.Registration(WIDE_WINDOW),
    )  # fmt: skip
    assert two.registration.subsample == 1


@pytest.mark.parametrize("binned", [False, True])
def test_the_registered_view_says_where_the_window_was_found(plane, registered, wide, binned) -> None:
    from eigenspace.registered import registered_view

    model = _wide_fit(wide, None) if binned else registered
    outer, window = (WIDE_OUTER, WIDE_WINDOW) if binned else (OUTER, WINDOW)
    images = wide["learn"] if binned else plane["learn"]
    at_zero = images[0]  # Sobol poses start at q = 0
    o = (outer - window) / 2.0
    # a binned window's corners are the centres of its corner bins, half a pixel in
    c = 0.5 if binned else 0.0
    expected = np.array([[o + c, o + c], [o + window - 1 - c, o + c],
                         [o + c, o + window - 1 - c], [o + window - 1 - c, o + window - 1 - c]])  # fmt: skip
    view = registered_view(model, at_zero)
    assert view is not None and view.window.shape == model.image_shape
    np.testing.assert_allclose(view.corners, expected, atol=0.05)
    # the image moved by 4 px right and 2 px down: the window follows it
    moved = registered_view(model, np.roll(at_zero, (2, 4), axis=(0, 1)))
    assert moved is not None
    np.testing.assert_allclose(moved.corners, expected + np.array([4.0, 2.0]), atol=0.05)
    assert registered_view(model, np.full((outer, outer), 90.0)) is None  # no contrast: lost
    fixed = eigenspace.fit(_centre(plane["learn"]), poses=plane["q"], dims=5)
    with pytest.raises(EigenspaceError, match="no registration"):
        registered_view(fixed, _centre(plane["test"][0]))
