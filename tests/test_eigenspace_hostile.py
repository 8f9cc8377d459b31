"""eigenspace under bad input and hostile files (issue 7).

Property tests (hypothesis) over the public API's inputs: every call either
returns a sane result or raises an ``EigenspaceError`` (a ``ValueError``)
with a message -- never another exception, never NaN.  Model files:
truncated at any length, any single bit flipped, another version, another
window size, a pickle that would write a file if it were executed, huge
headers and zip bombs: each rejected with a ``ModelFileError``.
"""

from __future__ import annotations

import io
import json
import os
import pickle
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import eigenspace
from eigenspace import synthetic as syn

W = 24


@pytest.fixture(scope="module")
def model():
    spec = syn.texture_spectrum(64, seed=5)
    ax = np.linspace(-3.0, 3.0, 7)
    imgs = syn.to_sensor(syn.shifted_windows(spec, syn.grid(ax, ax), W), seed=1)
    return eigenspace.fit(imgs, [ax, ax], dims=6, density=41, blocks=4)


@pytest.fixture(scope="module")
def model_file(model, tmp_path_factory):
    return model.save(tmp_path_factory.mktemp("m") / "model.npz")


SETTINGS = settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)

dtypes = st.sampled_from(
    [np.uint8, np.uint16, np.int32, np.int64, np.float32, np.float64, np.bool_, np.complex64]
)


def _arrays(shape_strategy):
    return dtypes.flatmap(
        lambda dt: hnp.arrays(
            dt,
            shape_strategy,
            elements=None
            if dt in (np.bool_, np.complex64)
            else hnp.from_dtype(np.dtype(dt), allow_nan=True, allow_infinity=True),
        )
    )


shapes = st.one_of(
    st.just((W, W)),
    st.just((W * W,)),
    hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=30),
)


@SETTINGS
@given(img=_arrays(shapes))
def test_locate_any_array_is_an_answer_or_a_clear_error(model, img):
    for name in ("locate", "project", "locate_robust", "reconstruct"):
        try:
            out = getattr(model, name)(img)
        except eigenspace.EigenspaceError as exc:
            assert str(exc)  # a message, never empty
            continue
        if name == "locate":
            assert np.all(np.isfinite(out.q)) and np.isfinite(out.distance)
            assert isinstance(out.in_range, bool)
        elif name == "locate_robust":
            assert np.all(np.isfinite(out.q)) and out.rejected.shape == (W, W)
        else:
            assert np.all(np.isfinite(out))


@SETTINGS
@given(value=st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6))
def test_constant_images_never_crash(model, value):
    img = np.full((W, W), value)
    for name in ("locate", "locate_robust"):
        try:
            res = getattr(model, name)(img)
        except eigenspace.ImageError as exc:
            assert "zero energy" in str(exc)
            assert abs(value) < 1e-150  # zero, or its energy underflows float64
            continue
        assert np.all(np.isfinite(res.q))


@SETTINGS
@given(
    f=hnp.arrays(
        np.float64,
        st.integers(0, 10),
        elements=st.floats(allow_nan=True, allow_infinity=True, width=64),
    )
)
def test_locate_point_any_vector(model, f):
    try:
        res = model.locate_point(f)
    except eigenspace.EigenspaceError as exc:
        assert "eigenspace point" in str(exc)
        return
    # accepted: the right shape, finite, and a norm that does not overflow (|f_i| up to
    # ~1e154; the refusal is for ||f||^2 = inf, not for a fixed bound)
    assert f.shape == (model.dims,) and np.all(np.isfinite(f))
    with np.errstate(over="ignore"):
        assert np.isfinite(float(f @ f))
    assert np.all(np.isfinite(res.q))
    lo = np.array([a[0] for a in model.axes])
    hi = np.array([a[-1] for a in model.axes])
    assert np.all(res.q >= lo - 1e-12) and np.all(res.q <= hi + 1e-12)


@SETTINGS
@given(
    dims=st.one_of(st.integers(-3, 60), st.floats(allow_nan=True), st.booleans()),
    order=st.one_of(st.integers(-2, 8), st.just(2.5)),
    density=st.one_of(st.none(), st.integers(-2, 5), st.just((3, 4, 5))),
    threshold=st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True)),
)
def test_fit_out_of_range_parameters_raise_clear_errors(dims, order, density, threshold):
    ax = np.linspace(-1.0, 1.0, 5)
    imgs = np.random.default_rng(0).uniform(1, 255, (25, 8, 8))
    try:
        m = eigenspace.fit(
            imgs, [ax, ax], dims=dims, order=order, density=density, threshold=threshold
        )
    except (eigenspace.EigenspaceError, TypeError) as exc:
        assert str(exc)
        return
    assert 1 <= m.dims < 25 and m.threshold > 0


@SETTINGS
@given(
    n_axes=st.integers(0, 3),
    sizes=st.lists(st.integers(0, 6), min_size=3, max_size=3),
    descending=st.booleans(),
)
def test_fit_bad_axes(n_axes, sizes, descending):
    axes = [np.linspace(-1, 1, n)[:: -1 if descending else 1] for n in sizes[:n_axes]]
    imgs = np.random.default_rng(1).uniform(1, 255, (16, 8, 8))
    try:
        eigenspace.fit(imgs, axes, dims=3)
    except eigenspace.EigenspaceError as exc:
        assert str(exc)
        return
    # accepted only when the grid really has 16 points, increasing, usable for the order
    assert np.prod([len(a) for a in axes]) == 16 and not descending


# --------------------------------------------------------------------------- files
class _WritesAFile:
    """Unpickling this creates ``marker`` (proof that the pickle was executed)."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_pickle_disguised_as_a_model_is_never_executed(model_file, tmp_path):
    marker = tmp_path / "pwned"
    payload = pickle.dumps(_WritesAFile(str(marker)))
    # 1) a plain pickle named like a model
    raw = tmp_path / "raw.npz"
    raw.write_bytes(payload)
    # 2) an .npz whose header entry is an object array (np.save pickles it)
    obj = tmp_path / "obj.npz"
    buf = io.BytesIO()
    np.save(buf, np.array([_WritesAFile(str(marker))], dtype=object), allow_pickle=True)
    with zipfile.ZipFile(model_file) as src, zipfile.ZipFile(obj, "w") as dst:
        for info in src.infolist():
            if info.filename == "header.npy":
                dst.writestr("header.npy", buf.getvalue())
            else:
                dst.writestr(info, src.read(info))
    # 3) the same as an extra array beside a valid header
    extra = tmp_path / "extra.npz"
    with zipfile.ZipFile(model_file) as src, zipfile.ZipFile(extra, "w") as dst:
        for info in src.infolist():
            dst.writestr(info, src.read(info))
        dst.writestr("mean.npy.evil.npy", buf.getvalue())
    for path in (raw, obj, extra):
        with pytest.raises(eigenspace.ModelFileError, match=r"pickle|[Oo]bject"):
            eigenspace.load(path)
        assert not marker.exists(), f"{path.name}: the pickle was executed"
    # the loader never enables pickles
    import inspect

    from eigenspace import io as eio

    src_text = inspect.getsource(eio)
    assert "allow_pickle=False" in src_text and "allow_pickle=True" not in src_text


@settings(max_examples=25, deadline=None)
@given(frac=st.floats(0.0, 0.999))
def test_truncated_anywhere_is_rejected(model_file, tmp_path_factory, frac):
    data = model_file.read_bytes()
    bad = tmp_path_factory.mktemp("t") / "cut.npz"
    bad.write_bytes(data[: int(frac * len(data))])
    with pytest.raises(eigenspace.ModelFileError):
        eigenspace.load(bad)


@settings(max_examples=int(os.environ.get("EIGENSERVO_FLIPS", "60")), deadline=None)
@given(pos=st.floats(0.0, 1.0, exclude_max=True), bit=st.integers(0, 7))
def test_any_bit_flip_is_rejected_or_harmless(model, model_file, tmp_path_factory, pos, bit):
    data = bytearray(model_file.read_bytes())
    i = int(pos * len(data))
    data[i] ^= 1 << bit
    bad = tmp_path_factory.mktemp("b") / "flip.npz"
    bad.write_bytes(bytes(data))
    try:
        loaded = eigenspace.load(bad)
    except eigenspace.ModelFileError as exc:
        assert str(bad) in str(exc)
        return
    # the flip hit bytes that do not matter (zip metadata such as timestamps):
    # the model must then be exactly the original
    for a, b in zip(loaded._state().items(), model._state().items(), strict=True):
        assert a[0] == b[0]
        if isinstance(a[1], np.ndarray):
            assert np.array_equal(a[1], b[1]), a[0]
        elif isinstance(a[1], tuple) and a[1] and isinstance(a[1][0], np.ndarray):
            assert all(np.array_equal(x, y) for x, y in zip(a[1], b[1], strict=True))
        else:
            assert a[1] == b[1], a[0]


def _rewrite(src, dst, header_change=None, drop=(), add=None):
    with np.load(src, allow_pickle=False) as npz:
        arrays = {n: npz[n] for n in npz.files}
    header = json.loads(str(arrays.pop("header")[()]))
    header.update(header_change or {})
    for k in drop:
        header.pop(k, None)
    arrays.update(add or {})
    np.savez(dst, header=np.array(json.dumps(header)), **arrays)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"version": 4}, "version 4"),
        ({"version": "1"}, "version 1"),
        ({"density": [100000, 100000]}, "header checksum mismatch"),
        ({"threshold": 1e9}, "header checksum mismatch"),
        ({"image_shape": [32, 32]}, "header checksum mismatch"),
    ],
)
def test_header_tampering_is_rejected(model_file, tmp_path, change, message):
    bad = tmp_path / "bad.npz"
    _rewrite(model_file, bad, header_change=change)
    with pytest.raises(eigenspace.ModelFileError, match=message):
        eigenspace.load(bad)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"density": [100000, 100000]}, "density"),
        ({"image_shape": [32, 32]}, "do not match"),
        ({"order": 9}, "order"),
        ({"grid_shape": [7]}, "checksum|corrupt"),
        ({"image_shape": "24x24"}, "corrupt"),
    ],
)
def test_header_without_its_checksum_is_still_validated(model_file, tmp_path, change, message):
    """An (older-style) header without header_checksum: limits and consistency still hold."""
    bad = tmp_path / "bad.npz"
    _rewrite(model_file, bad, header_change=change, drop=("header_checksum",))
    with pytest.raises(eigenspace.ModelFileError, match=message):
        eigenspace.load(bad)


def test_model_of_another_window_size_loads_but_refuses_other_images(tmp_path):
    spec = syn.texture_spectrum(64, seed=5)
    ax = np.linspace(-3.0, 3.0, 5)
    other = eigenspace.fit(
        syn.to_sensor(syn.shifted_windows(spec, syn.grid(ax, ax), 16), seed=2), [ax, ax], dims=4
    )
    loaded = eigenspace.load(other.save(tmp_path / "m16.npz"))
    assert loaded.image_shape == (16, 16)
    with pytest.raises(eigenspace.ImageError, match=r"16x16"):
        loaded.locate(np.ones((W, W)))
    with pytest.raises(eigenspace.ImageError, match=r"16x16"):
        loaded.locate_robust(np.ones((W, W)))


def test_huge_header_and_zip_bomb_are_refused_before_reading(model_file, tmp_path, monkeypatch):
    from eigenspace import io as eio

    big = tmp_path / "bighead.npz"
    with zipfile.ZipFile(model_file) as src, zipfile.ZipFile(big, "w", zipfile.ZIP_DEFLATED) as d:
        for info in src.infolist():
            if info.filename == "header.npy":
                buf = io.BytesIO()
                np.save(buf, np.array(" " * (2 * eio.MAX_HEADER_BYTES)))
                d.writestr("header.npy", buf.getvalue())
            else:
                d.writestr(info.filename, src.read(info))
    assert big.stat().st_size < eio.MAX_HEADER_BYTES  # compressed: small on disk
    with pytest.raises(eigenspace.ModelFileError, match="header entry is"):
        eigenspace.load(big)
    # a (small, for the test) limit on the total: the same check as for a real zip bomb
    monkeypatch.setattr(eio, "MAX_MODEL_BYTES", 1000)
    with pytest.raises(eigenspace.ModelFileError, match="unpack to"):
        eigenspace.load(model_file)


def test_a_directory_and_an_empty_file(tmp_path):
    with pytest.raises(eigenspace.ModelFileError, match="not a file"):
        eigenspace.load(tmp_path)
    empty = tmp_path / "empty.npz"
    empty.write_bytes(b"")
    with pytest.raises(eigenspace.ModelFileError):
        eigenspace.load(empty)


def test_numpy_header_bomb_is_rejected(tmp_path):
    """A .npy header claiming a gigantic shape must not allocate it."""
    bad = tmp_path / "bomb.npz"
    hdr = "{'descr': '<f8', 'fortran_order': False, 'shape': (100000000000,), }"
    npy = b"\x93NUMPY\x01\x00" + len(hdr).to_bytes(2, "little") + hdr.encode()
    with zipfile.ZipFile(bad, "w") as z:
        buf = io.BytesIO()
        np.save(buf, np.array(json.dumps({"format": "x"})))
        z.writestr("header.npy", buf.getvalue())
        z.writestr("mean.npy", npy)
    with pytest.raises(eigenspace.ModelFileError):
        eigenspace.load(bad)


def test_valid_file_still_loads(model, model_file):
    loaded = eigenspace.load(model_file)
    img = np.asarray(model.reconstruct(model.grid_points[10]))
    np.testing.assert_array_equal(loaded.locate(img).q, model.locate(img).q)
