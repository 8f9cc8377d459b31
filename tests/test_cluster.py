"""The learning stage on a real Dask LocalCluster (2 worker processes) equals the local path."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

import eigenspace
import rig
from app.cluster import (
    ClusterAddress,
    ClusterUnreachable,
    fit_chunked,
    learn_on_cluster,
    open_cluster,
    parse_cluster,
    render_on_cluster,
)
from app.experiments import learning as learn_mod
from app.experiments.errors import ConfigError
from app.experiments.events import Cancelled

# small: 5 x 5 windows of 32 px, noise on (the noise is a function of the pose too)
CFG = learn_mod.learn_config_for_scene(
    "pcb", grid=(5, 5), window_px=32, dims=6, workers=1, threshold_images=10
)


@pytest.fixture(scope="module")
def client():
    with open_cluster("local:2") as c:
        yield c


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("local", ClusterAddress("local")),
        ("local:3", ClusterAddress("local", workers=3)),
        ("tcp://127.0.0.1:8786", ClusterAddress("tcp", address="tcp://127.0.0.1:8786")),
        ("tcp://node-7.lab:9000", ClusterAddress("tcp", address="tcp://node-7.lab:9000")),
    ],
)
def test_parse_cluster(text, expected):
    assert parse_cluster(text) == expected
    assert str(parse_cluster(text)) == text


@pytest.mark.parametrize(
    "text", ["", "locale", "local:", "local:0", "local:x", "tcp://host", "http://h:1", "tcp://h:0"]
)
def test_parse_cluster_rejects(text):
    with pytest.raises(ConfigError, match="cluster"):
        parse_cluster(text)


def test_unreachable_scheduler_is_one_error_within_10_s():
    t0 = time.perf_counter()
    with pytest.raises(ClusterUnreachable, match="cannot reach the Dask scheduler"):
        with open_cluster(f"tcp://127.0.0.1:{_free_port()}"):
            pass
    assert time.perf_counter() - t0 < 10.0


@pytest.mark.parametrize("storage", ["memory", "shards"])
def test_render_equals_local_bit_for_bit(client, tmp_path, storage):
    rcfg = learn_mod.rig_config(CFG)
    qs = learn_mod.to_full_q(learn_mod.grid_points(CFG), CFG.dofs)
    local = rig.acquire(rcfg, qs, workers=1)
    # blocks of 4: uneven last block, several blocks per worker
    blocks = render_on_cluster(client, rcfg, qs, storage=storage, folder=tmp_path, block=4)
    try:
        assert blocks.storage == storage
        assert blocks.array.chunks[0] == (4,) * 6 + (1,)
        assert len(blocks.shards) == (7 if storage == "shards" else 0)
        got = blocks.array.compute()
        assert got.dtype == np.uint8 and got.shape == local.shape
        assert np.array_equal(got, local)
    finally:
        blocks.release()
    assert not list(tmp_path.glob("*.npy"))


def test_learn_on_cluster_equals_local_model(client, tmp_path):
    ref = learn_mod.learn(CFG)
    out = tmp_path / "model.npz"
    got = learn_on_cluster(CFG, "local:2", client=client, out=out, work_dir=tmp_path)
    a, b = ref.model, eigenspace.load(out)
    np.testing.assert_allclose(b.eigenvalues, a.eigenvalues, rtol=1e-10)
    np.testing.assert_allclose(b.mean, a.mean, rtol=0, atol=1e-12)
    signs = np.sign(np.sum(a.eigenvectors * b.eigenvectors, axis=(1, 2)))
    assert np.all(signs == 1)  # the same sign convention as eigenspace.pca
    np.testing.assert_allclose(b.eigenvectors, a.eigenvectors, rtol=0, atol=1e-10)
    np.testing.assert_allclose(b.grid_points, a.grid_points, rtol=0, atol=1e-10)
    np.testing.assert_allclose(b.residual_rms, a.residual_rms, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.block_points, a.block_points, rtol=0, atol=1e-6)
    assert b.threshold == pytest.approx(a.threshold, rel=1e-9)
    assert b.robust_min_residual == pytest.approx(a.robust_min_residual, rel=1e-9)
    assert b.face_threshold == pytest.approx(a.face_threshold, rel=1e-9)
    # the learnability report (an in-memory pass over all images) is not made on a cluster
    assert {k: v for k, v in a.metadata.items() if k != learn_mod.LEARNABILITY_KEY} == b.metadata
    # the same located displacement for a fresh image
    with rig.World(learn_mod.rig_config(CFG)) as w:
        w.move_to(np.array([0.003, -0.002, 0.0, 0.0]), teleport=True)
        img = w.window()
    qa, qb = a.locate(img).q, b.locate(img).q
    np.testing.assert_allclose(qb, qa, rtol=0, atol=1e-9)  # metres: 1e-6 mm
    assert got.acquire_s > 0 and got.fit_s > 0


@pytest.mark.slow
def test_randomized_route_equals_local_fit(client):
    # M >= 10^4 selects the randomised solver in both eigenspace.fit and fit_chunked
    import dask.array as da

    from eigenspace import synthetic as syn

    axes = [np.linspace(-3.0, 3.0, 100), np.linspace(-3.0, 3.0, 100)]
    imgs = syn.to_sensor(syn.shifted_windows(syn.texture_spectrum(32), syn.grid(*axes), 8), seed=1)
    pf = {"kind": "gaussian", "sigma_px": 1.0}
    ref = eigenspace.fit(imgs, axes, dims=6, prefilter=pf, density=40, seed=3)
    got = fit_chunked(
        client, da.from_array(imgs, chunks=(1250, 8, 8)), axes, dims=6, prefilter=pf,
        density=40, seed=3,
    )  # fmt: skip
    np.testing.assert_allclose(got.eigenvalues, ref.eigenvalues, rtol=1e-5)
    np.testing.assert_allclose(got.eigenvectors, ref.eigenvectors, rtol=0, atol=1e-4)
    np.testing.assert_allclose(got.grid_points, ref.grid_points, rtol=0, atol=1e-5)


def test_cancel_leaves_no_model_and_no_shards(client, tmp_path):
    cancel = threading.Event()

    def _progress(p):
        if p.stage == "acquire" and p.done > 0:
            cancel.set()

    out = tmp_path / "model.npz"
    with pytest.raises(Cancelled):
        learn_on_cluster(
            CFG, "local:2", client=client, out=out, work_dir=tmp_path, storage="shards",
            progress=_progress, cancel=cancel,
        )  # fmt: skip
    assert not out.exists()
    assert not list(tmp_path.rglob("*.npy")) and not list(tmp_path.rglob("*.tmp"))


@pytest.mark.parametrize(
    ("address", "message"),
    [
        ("local:zero", "is invalid: must be local, local:N"),
        ("tcp://127.0.0.1", "is invalid: must be local, local:N"),
        ("tcp://127.0.0.1:{port}", "cannot reach the Dask scheduler"),
    ],
)
def test_cli_bad_cluster_address_exits_2_with_one_line(tmp_path, capsys, address, message):
    from app.cli import main

    address = address.format(port=_free_port())
    argv = ["learn", "--grid", "3,3", "--window", "32", "--dims", "2", "--cluster", address,
            "--run-dir", str(tmp_path), "--quiet"]  # fmt: skip
    t0 = time.perf_counter()
    assert main(argv) == 2
    assert time.perf_counter() - t0 < 10.0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not list(tmp_path.rglob("model.npz"))


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--dofs", "x,y,theta", "--grid", "3,3,3", "--inbetween", "2"], "--inbetween runs on"),
        (["--grid", "3,3", "--windows", "2"], "several windows runs on"),
    ],
)
def test_cli_local_only_options_are_refused_with_a_cluster(tmp_path, capsys, extra, message):
    from app.cli import main

    argv = ["learn", "--window", "32", "--dims", "2", "--cluster", "local:1", *extra,
            "--run-dir", str(tmp_path), "--quiet"]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not list(tmp_path.rglob("model.npz"))


def test_toml_learn_step_takes_the_cluster_key():
    from app.experiments.options import parse_learn

    assert parse_learn({"scene": "pcb", "cluster": "local:2"}).cluster == "local:2"
    assert parse_learn({"scene": "pcb"}).cluster is None
    with pytest.raises(ConfigError, match="cluster"):
        parse_learn({"scene": "pcb", "cluster": "tcp://nowhere"})
    with pytest.raises(ConfigError):
        parse_learn({"scene": "pcb", "cluster": 2})


@pytest.mark.parametrize("method", ["gram", "randomized"])
def test_fit_through_shards_equals_local_fit_and_leaves_no_shards(client, tmp_path, method):
    # rows kept as .npy shards between passes (the path of large local sets), both solvers,
    # uneven chunks spread over several groups and Gram panels
    import dask.array as da

    from eigenspace import synthetic as syn

    axes = [np.linspace(-2.0, 2.0, 9), np.linspace(-2.0, 2.0, 7)]
    imgs = syn.to_sensor(syn.shifted_windows(syn.texture_spectrum(32), syn.grid(*axes), 12), seed=2)
    pf = {"kind": "gaussian", "sigma_px": 1.0}
    ref = eigenspace.fit(imgs, axes, dims=5, prefilter=pf, density=30, seed=4, pca_method=method)
    got = fit_chunked(
        client, da.from_array(imgs, chunks=(5, 12, 12)), axes, dims=5, prefilter=pf,
        density=30, seed=4, pca_method=method, work_dir=tmp_path,
    )  # fmt: skip
    rtol, atol = (1e-10, 1e-10) if method == "gram" else (1e-5, 1e-4)
    np.testing.assert_allclose(got.eigenvalues, ref.eigenvalues, rtol=rtol)
    np.testing.assert_allclose(got.eigenvectors, ref.eigenvectors, rtol=0, atol=atol)
    np.testing.assert_allclose(got.grid_points, ref.grid_points, rtol=0, atol=atol)
    np.testing.assert_allclose(got.block_points, ref.block_points, rtol=0, atol=atol)
    assert not list(tmp_path.rglob("*.npy"))
