"""eigenspace model files and bad inputs: every failure names its problem."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

import eigenspace
from eigenspace import synthetic as syn


@pytest.fixture(scope="module")
def data():
    spec = syn.texture_spectrum(64, seed=1, blur_px=1.5)
    ax = np.linspace(-3.0, 3.0, 7)
    ay = np.linspace(-2.0, 2.0, 5)
    imgs = syn.to_sensor(syn.shifted_windows(spec, syn.grid(ax, ay), 32), seed=0)
    test = syn.to_sensor(
        syn.shifted_windows(spec, np.array([[0.3, -1.1], [2.2, 1.7], [-2.9, 0.0]]), 32), seed=1
    )
    return imgs, [ax, ay], test


@pytest.fixture(scope="module")
def model(data):
    imgs, axes, _ = data
    return eigenspace.fit(
        imgs,
        axes,
        dims=6,
        density=(31, 21),
        prefilter=eigenspace.Prefilter("gaussian", 0.7),
        metadata={"scene": "pcb", "grid": [7, 5], "half_range_m": 0.003},
    )


def test_round_trip_bit_identical(tmp_path, data, model):
    path = model.save(tmp_path / "m.npz")
    assert path.exists() and not list(tmp_path.glob("*.tmp"))
    loaded = eigenspace.load(path)
    assert loaded.image_shape == model.image_shape == (32, 32)
    assert loaded.metadata == {"scene": "pcb", "grid": [7, 5], "half_range_m": 0.003}
    assert loaded.prefilter == model.prefilter
    assert loaded.threshold == model.threshold and loaded.density == model.density
    assert np.array_equal(loaded.manifold_points, model.manifold_points)
    assert np.array_equal(loaded.manifold_q, model.manifold_q)
    for img in data[2]:
        a, b = model.locate(img), loaded.locate(img)
        assert np.array_equal(a.q, b.q) and a.distance == b.distance and a.in_range == b.in_range


def test_threshold_override_survives_save(tmp_path, model):
    m2 = model.replace(threshold=0.123)
    loaded = eigenspace.load(m2.save(tmp_path / "t.npz"))
    assert loaded.threshold == 0.123 and loaded.threshold_source == "override"


def test_save_overwrites_atomically(tmp_path, model):
    p = tmp_path / "m.npz"
    p.write_bytes(b"old")
    model.save(p)
    assert eigenspace.load(p).dims == model.dims
    assert sorted(x.name for x in tmp_path.iterdir()) == ["m.npz"]


def test_file_has_no_pickles(tmp_path, model):
    p = model.save(tmp_path / "m.npz")
    with np.load(p, allow_pickle=False) as npz:  # would raise on object arrays
        for name in npz.files:
            assert npz[name].dtype != object


def _rewrite(src, dst, header_change=None, array_change=None):
    with np.load(src, allow_pickle=False) as npz:
        arrays = {n: npz[n] for n in npz.files}
    header = json.loads(str(arrays.pop("header")[()]))
    if header_change:
        header.update(header_change)
    if array_change:
        arrays.update(array_change)
    np.savez(dst, header=np.array(json.dumps(header)), **arrays)


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda p, src: p.write_bytes(b"this is not a model"), "not an .npz archive"),
        (
            lambda p, src: p.write_bytes(src.read_bytes()[: len(src.read_bytes()) // 2]),
            "truncated or corrupt",
        ),
        (lambda p, src: np.savez(p, a=np.zeros(3)), "not an eigenspace model file"),
        (lambda p, src: _rewrite(src, p, header_change={"version": 99}), "format version 99"),
        (
            lambda p, src: _rewrite(src, p, header_change={"format": "other"}),
            "not an eigenspace model",
        ),
        (
            lambda p, src: _rewrite(src, p, array_change={"eigenvalues": np.ones(6)}),
            "checksum mismatch",
        ),
    ],
)
def test_bad_files_rejected(tmp_path, model, make, message):
    src = model.save(tmp_path / "good.npz")
    bad = tmp_path / "bad.npz"
    make(bad, src)
    with pytest.raises(eigenspace.ModelFileError, match=message):
        eigenspace.load(bad)


def test_missing_file(tmp_path):
    with pytest.raises(eigenspace.ModelFileError, match="does not exist"):
        eigenspace.load(tmp_path / "nope.npz")


def test_corrupted_byte_in_array(tmp_path, model):
    src = model.save(tmp_path / "good.npz")
    # Store uncompressed arrays, flip a byte inside grid_points' data.
    with zipfile.ZipFile(src) as z:
        info = z.getinfo("grid_points.npy")
        start = info.header_offset + 30 + len(info.filename) + len(info.extra)
    raw = bytearray(src.read_bytes())
    raw[start + info.file_size - 5] ^= 0xFF
    bad = tmp_path / "bad.npz"
    bad.write_bytes(bytes(raw))
    with pytest.raises(eigenspace.ModelFileError, match="corrupt"):
        eigenspace.load(bad)


# -- bad inputs to fit / locate ----------------------------------------------------------


def test_locate_rejects_bad_images(model):
    img = np.full((32, 32), 100, np.uint8)
    with pytest.raises(
        eigenspace.ImageError, match=r"image size 31x32 does not match the model's 32x32"
    ):
        model.locate(img[:-1])
    with pytest.raises(eigenspace.ImageError, match="must have shape"):
        model.locate(np.zeros((2, 32, 32)))
    with pytest.raises(eigenspace.ImageError, match="pixels per image but the model expects"):
        model.locate(np.ones(100))
    with pytest.raises(eigenspace.ImageError, match="real numeric dtype"):
        model.locate(np.full((32, 32), "a"))
    with pytest.raises(eigenspace.ImageError, match="real numeric dtype"):
        model.locate(np.ones((32, 32), bool))
    with pytest.raises(eigenspace.ImageError, match="real numeric dtype"):
        model.locate(np.ones((32, 32), complex))
    bad = img.astype(float)
    bad[3, 4] = np.nan
    with pytest.raises(eigenspace.ImageError, match="NaN or inf"):
        model.locate(bad)
    bad[3, 4] = np.inf
    with pytest.raises(eigenspace.ImageError, match="NaN or inf"):
        model.project(bad)
    with pytest.raises(eigenspace.ImageError, match="zero energy"):
        model.locate(np.zeros((32, 32), np.uint8))
    # Flattened input of the right size works.
    assert model.locate(img.ravel()).q.shape == (2,)


def test_fit_rejects_bad_inputs(data):
    imgs, axes, _ = data
    ax, ay = axes
    with pytest.raises(eigenspace.AxesError, match="got 34 images but the axes"):
        eigenspace.fit(imgs[:34], axes, dims=4)
    with pytest.raises(eigenspace.AxesError, match="strictly increasing"):
        eigenspace.fit(imgs, [ax[::-1], ay], dims=4)
    with pytest.raises(eigenspace.AxesError, match="strictly increasing"):
        eigenspace.fit(imgs, [ax, np.array([0, 1, 1, 2, 3.0])], dims=4)
    with pytest.raises(
        eigenspace.EigenspaceError, match="must be smaller than the number of images M = 35"
    ):
        eigenspace.fit(imgs, axes, dims=35)
    with pytest.raises(eigenspace.EigenspaceError, match="must be smaller"):
        eigenspace.fit(imgs, axes, dims=40)
    with pytest.raises(eigenspace.EigenspaceError, match="dims must be >= 1"):
        eigenspace.fit(imgs, axes, dims=0)
    zero = imgs.copy()
    zero[7] = 0
    with pytest.raises(eigenspace.ImageError, match="image 7 has zero energy"):
        eigenspace.fit(zero, axes, dims=4)
    nan = imgs.astype(float)
    nan[3, 0, 0] = np.nan
    with pytest.raises(eigenspace.ImageError, match=r"NaN or inf values \(image indices \[3\]\)"):
        eigenspace.fit(nan, axes, dims=4)
    with pytest.raises(eigenspace.ImageError, match="real numeric dtype"):
        eigenspace.fit(imgs.astype(object), axes, dims=4)
    with pytest.raises(eigenspace.ImageError, match="must have shape"):
        eigenspace.fit(imgs[..., None], axes, dims=4)
    with pytest.raises(eigenspace.AxesError, match="needs at least 3"):
        eigenspace.fit(imgs[:14], [ax, ay[:2]], dims=4)
    with pytest.raises(eigenspace.AxesError, match="NaN or inf"):
        eigenspace.fit(imgs, [ax, np.array([0, 1, np.nan, 2, 3.0])], dims=4)
    with pytest.raises(eigenspace.EigenspaceError, match="JSON-serialisable"):
        eigenspace.fit(imgs, axes, dims=4, metadata={"f": object()})
    with pytest.raises(TypeError, match="callables are not accepted"):
        eigenspace.fit(imgs, axes, dims=4, prefilter=lambda x: x)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="prefilter kind"):
        eigenspace.Prefilter("median")  # type: ignore[arg-type]


def test_flattened_images_and_1dof_axis_array(data):
    imgs, axes, _ = data
    flat = imgs.reshape(len(imgs), -1)
    m = eigenspace.fit(flat, axes, dims=4, image_shape=(32, 32), density=11)
    assert m.image_shape == (32, 32)
    with pytest.raises(eigenspace.ImageError, match="pixels per image"):
        eigenspace.fit(flat, axes, dims=4, image_shape=(16, 16))
    one = eigenspace.fit(imgs[:7], np.linspace(0, 1, 7), dims=3, density=15)
    assert one.manifold_q.shape == (15, 1) and one.manifold_points.shape == (15, 3)


def test_crash_during_save_keeps_old_file(tmp_path, model, monkeypatch):
    p = model.save(tmp_path / "m.npz")
    before = p.read_bytes()

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", boom)
    with pytest.raises(OSError, match="disk full"):
        model.replace(threshold=0.5).save(p)
    assert p.read_bytes() == before
    assert sorted(x.name for x in tmp_path.iterdir()) == ["m.npz"]
