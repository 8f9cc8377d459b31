"""The scattered model's refinement (eigenspace.scattered_locate.ScatteredRefiner).

A sparse 6-DOF model of the synthetic textured plane (256 Sobol poses, 32 px):
too few samples for the network to carry the pose between them, so on some
views the cost has a long flat valley and Levenberg-Marquardt crawls along it,
the case of the six-axis arm's coarse model.  No simulator.
"""

from __future__ import annotations

import numpy as np
import pytest

import eigenspace
from eigenspace import synthetic as syn
from eigenspace.scattered import sobol_poses
from eigenspace.scattered_locate import ScatteredRefiner
from eigenspace.uncertainty import gauss_newton_covariance

DOFS = ("x", "y", "z", "rx", "ry", "rz")
HALF = [1.0, 1.0, 1.0, 0.01, 0.01, 0.02]  # mm, rad


@pytest.fixture(scope="module")
def sparse6():
    tex = syn.texture(512, seed=2, blur_px=3.0)
    cam = syn.PlaneCamera(height_mm=120.0, mm_per_px=0.25)

    def render(q, seed):
        views = syn.plane_windows(tex, q, 32, dofs=DOFS, camera=cam, supersample=2)
        return syn.to_sensor(views, noise_sigma=2.0, seed=seed)

    q = sobol_poses(256, HALF, seed=1)
    model = eigenspace.fit(render(q, 1), poses=q, dims=12)
    qt = np.random.default_rng(5).uniform(-0.8, 0.8, (40, 6)) * np.array(HALF)
    starts = []
    for im in render(qt, 2):
        f = model.project(im)
        i, _ = model._index.nearest(f)
        starts.append((f, model.manifold_q[i]))
    return model, starts


def _refiner(model, **kw):
    return ScatteredRefiner(model.manifold, model._step, model.box_tolerance, **kw)


def test_the_refiner_evaluates_the_network(sparse6):
    model, starts = sparse6
    fr = model.refiner
    for _, q0 in starts[:5]:
        q = q0 + 0.1 * np.array(HALF)
        value, at = fr.value(q)
        jet = model.manifold.jet(q)
        np.testing.assert_allclose(value, jet[0], rtol=0, atol=1e-12)
        # the gradient's product is in float32 (it steers the steps only): here the kernel
        # sums cancel by ~1e3, so each row is exact to ~1e-4 of its norm
        err = np.linalg.norm(fr.gradient(at) - jet[1:], axis=1)
        assert np.all(err <= 1e-3 * np.linalg.norm(jet[1:], axis=1))


def test_a_refinement_that_stalls_stops_early_at_the_same_answer(sparse6):
    model, starts = sparse6
    new = model.refiner  # the model's: the stall test on
    capped = _refiner(model, stall=0.0)  # iterates to tol or the cap, as search.refine does
    converged = _refiner(model, stall=0.0, max_iter=300)
    crawls = 0
    its_new = its_capped = 0
    for f, q0 in starts:
        a, b, c = new.refine(f, q0), capped.refine(f, q0), converged.refine(f, q0)
        assert a.distance <= b.distance * 1.02  # never far above where the cap leaves it
        if b.iterations < capped.max_iter:
            continue
        cov = gauss_newton_covariance(c.jtj, c.distance, model.dims, model._floor_variance)
        white = np.linalg.cholesky(np.linalg.inv(cov))  # |white^T dq|: dq in standard deviations
        off_capped = float(np.linalg.norm(white.T @ (b.q - c.q)))
        if off_capped > 1.0:
            continue  # the cap left it in another valley: nothing to compare with
        crawls += 1
        its_new += a.iterations
        its_capped += b.iterations
        # stopped early, within a fraction of a standard deviation of the converged answer
        assert float(np.linalg.norm(white.T @ (a.q - c.q))) <= off_capped + 0.2
    assert crawls >= 5  # the views that crawl to the cap: the case the stall test is for
    assert its_new <= 0.8 * its_capped
