"""The eigenspace's reference locate in ``bench peers`` (float64, exhaustive search,
``search.refine``) and the accuracy target computed from it on the same trials."""

from __future__ import annotations

import math

import numpy as np
import pytest

import eigenspace
from app.peers import bench
from app.peers.eigen import EigenspaceEstimator, ReferenceEigenspace
from eigenspace import synthetic as syn


@pytest.fixture(scope="module")
def pcb_like():
    spec = syn.texture_spectrum(128, seed=51, blur_px=1.5)
    ax = np.linspace(-4.0, 4.0, 9)
    learn = syn.to_sensor(syn.shifted_windows(spec, syn.grid(ax, ax), 40), seed=52)
    model = eigenspace.fit(
        learn, [ax, ax], dims=8, density=81, prefilter={"kind": "gaussian", "sigma_px": 1.0}
    )
    q = np.random.default_rng(53).uniform(-6.0, 6.0, (30, 2))  # in range and beyond
    return model, q, syn.to_sensor(syn.shifted_windows(spec, q, 40), seed=54)


def test_the_reference_is_the_fast_locate_without_running_it(pcb_like, monkeypatch):
    model, q, test = pcb_like
    fast = EigenspaceEstimator(model, dofs=("x", "y"))
    ref = ReferenceEigenspace(model, dofs=("x", "y"))
    expected = [fast.estimate(img) for img in test]

    def no_locate(*args, **kwargs):
        raise AssertionError("the reference ran the locate it is the reference of")

    monkeypatch.setattr(model, "locate", no_locate)
    inside = 0
    for img, qt, a in zip(test, q, expected, strict=True):
        b = ref.estimate(img)
        # the compiled locate's f is within ~3e-6 of float64 (int16 rows, float32 filter)
        np.testing.assert_allclose(a.q, b.q, rtol=0, atol=1e-4 * model.learning_step.min())
        assert a.ok == b.ok
        if np.all(np.abs(qt) <= 4.0):
            inside += 1
            assert np.linalg.norm(b.q - qt) < 0.05
    assert inside >= 8


def test_the_accuracy_target_is_the_relative_difference_on_the_same_trials():
    cfg = bench.PeersBenchConfig(scenes=("pcb",))

    def entry(err_mm: float) -> dict:
        return bench._summarise([bench._Record(True, True, err_mm, math.nan, 0.1)], cfg)

    def verdict(ref_mm: float | None) -> tuple[bool | None, str]:
        methods = {m: entry(0.03 if m == "eigenspace" else 0.05) for m in bench.METHODS}
        if ref_mm is not None:
            records = [bench._Record(True, True, ref_mm, math.nan)]
            methods["eigenspace"].update(
                bench._reference_summary(methods["eigenspace"], records, cfg)
            )
        (row,) = [t for t in bench.targets({"scenes": {"pcb": methods}, "scaling": []})
                  if "reference" in t[0]]  # fmt: skip
        return row[1], row[2]

    ok, detail = verdict(0.0294)  # +2.0 %
    assert ok is True and "+2.04 %" in detail
    ok, detail = verdict(0.0280)  # +7.1 %
    assert ok is False and "+7.14 %" in detail
    assert verdict(0.0320)[0] is True  # more accurate than the reference: no loss
    assert verdict(None) == (None, "no reference in this results file")
