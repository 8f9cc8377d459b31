"""Shaped cascade stages: a box along the previous stage's error axes (no rendering)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from app.experiments.config import LearnConfig
from app.experiments.dof_bench import SHAPED_FLOOR, shaped_box
from app.experiments.dof_cases import CASES, Stage, stage_config
from app.experiments.errors import ConfigError
from app.experiments.learning import box_matrix, face_points, held_out_points, learning_points
from app.experiments.positioning import in_shaped_box


def _weak_diagonal_errors(n: int = 200, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Errors along x - ry (wide) and everything else small, in m / rad (arm6's DOFs)."""
    h = np.asarray(CASES["arm6"].half_range)
    rng = np.random.default_rng(seed)
    weak = np.zeros(6)
    weak[0], weak[4] = 1.0, -1.0  # x - ry in half-range units
    weak /= np.linalg.norm(weak)
    e = rng.uniform(-0.6, 0.6, (n, 1)) * weak + rng.normal(0.0, 0.01, (n, 6))
    return e * h, h


def test_shaped_box_lies_along_the_weak_diagonal_and_holds_the_errors() -> None:
    err, h = _weak_diagonal_errors()
    b = shaped_box(err, h, 1.25)
    # its widest axis (in half-range units) is x - ry
    bn = b / h[:, None]
    widths = np.linalg.norm(bn, axis=0)
    axis = bn[:, int(np.argmax(widths))] / widths.max()
    assert abs(axis[0]) == pytest.approx(abs(axis[4]), abs=0.05) and abs(axis[0]) > 0.69
    assert widths.max() == pytest.approx(1.25 * np.abs(err / h @ axis).max(), rel=1e-9)
    # every error is inside, with the margin: |B^-1 e| <= 1 / 1.25
    u = np.linalg.solve(b, err.T).T
    assert np.abs(u).max() <= 1 / 1.25 + 1e-9
    # the strong directions stay narrow: the narrowest axes are ~20 x thinner
    assert np.sort(widths)[0] < widths.max() / 10
    assert np.sort(widths)[0] >= SHAPED_FLOOR * widths.max() * (1 - 1e-12)
    with pytest.raises(ValueError, match="errors must be"):
        shaped_box(err[:3], h, 1.25)
    with pytest.raises(ValueError, match="margin"):
        shaped_box(err, h, 0.0)


def test_a_shaped_stage_config_learns_and_holds_out_in_its_box() -> None:
    err, h = _weak_diagonal_errors()
    case = CASES["arm6"]
    b = shaped_box(err, h, 1.25)
    cfg = stage_config(case, Stage(1.0, 256, 20, 1.0, shaped_margin=1.25), box=b)
    assert cfg.box_axes is not None and cfg.scattered
    np.testing.assert_allclose(box_matrix(cfg), b)
    np.testing.assert_allclose(cfg.half_range, np.abs(b).sum(axis=1))
    q = learning_points(cfg)
    assert q.shape == (256, 6) and np.array_equal(q[0], np.zeros(6))
    u = np.linalg.solve(b, q.T).T
    assert np.abs(u).max() <= 1 + 1e-9 and np.abs(u).max() > 0.95
    ho = held_out_points(cfg)
    assert np.abs(np.linalg.solve(b, ho.T)).max() <= 0.9 + 1e-9
    # the face test's renders lie on the shaped box's faces, not its bounding box's
    uf = np.abs(np.linalg.solve(b, face_points(cfg).T))
    np.testing.assert_allclose(uf.max(axis=0), 1.0)
    # the model's learn config round-trips with its box
    from app.experiments.config import config_from_dict, config_to_dict

    assert config_from_dict(config_to_dict(cfg), LearnConfig) == cfg


def test_box_axes_bad_input() -> None:
    base = {"dofs": ("x", "y"), "half_range": (0.01, 0.01), "sampling": "sobol", "samples": 64}
    with pytest.raises(ConfigError, match="box_axes"):
        LearnConfig(**base, box_axes=(0.01, 0.0, 0.0))
    with pytest.raises(ConfigError, match="inside half_range"):
        LearnConfig(**base, box_axes=(0.01, 0.01, -0.01, 0.01))
    with pytest.raises(ConfigError, match="box_axes"):
        LearnConfig(dofs=("x", "y"), half_range=(0.01, 0.01), box_axes=(0.01, 0, 0, 0.01))
    LearnConfig(**base, box_axes=(0.005, 0.005, -0.005, 0.005))


class _Model:
    """The two things in_shaped_box reads: a learn config in the metadata."""

    def __init__(self, cfg: LearnConfig | None) -> None:
        from app.experiments.config import config_to_dict
        from app.experiments.learning import METADATA_KEY

        self.metadata = {} if cfg is None else {METADATA_KEY: config_to_dict(cfg)}


def test_in_shaped_box_rejects_the_bounding_box_corners() -> None:
    b = (0.005, 0.001, -0.005, 0.001)  # a thin box along (1, -1) in (x, y)
    cfg = LearnConfig(dofs=("x", "y"), half_range=(0.006, 0.006), sampling="sobol", samples=64,
                      box_axes=b)  # fmt: skip
    m = _Model(cfg)
    assert in_shaped_box(m, [0.004, -0.004]) and in_shaped_box(m, [0.0, 0.0])
    # inside the bounding box (+-6 mm) but far off the diagonal
    assert not in_shaped_box(m, [0.004, 0.004])
    # a box along the DOFs, or a model without a learn config: no extra test
    assert in_shaped_box(_Model(None), [1.0, 1.0])
    plain = LearnConfig(dofs=("x", "y"), half_range=(0.006, 0.006))
    assert in_shaped_box(_Model(plain), [0.004, 0.004])
    assert math.isfinite(float(np.linalg.det(box_matrix(cfg))))


def test_move_gain_drops_the_unresolved_axis_and_the_residuals_keep_its_offset() -> None:
    from app.experiments.dof_bench import move_gain, residuals_after_move
    from app.experiments.positioning import MOVE_GAIN_KEY, move_of

    h = np.array([0.005, 0.05])
    rng = np.random.default_rng(3)
    q = rng.uniform(-1, 1, (300, 2)) * h
    # x + 0.1 y (normalised) is found to 1 %, the other diagonal not at all
    a = np.array([1.0, 1.0]) / np.sqrt(2)
    b = np.array([1.0, -1.0]) / np.sqrt(2)
    e = (rng.normal(0, 0.01, (300, 1)) * a + rng.uniform(-1, 1, (300, 1)) * b) * h
    g = move_gain(e, q, h)
    assert g is not None
    # the gain passes the resolved diagonal and stops the other (in half-range units)
    np.testing.assert_allclose((g @ (a * h)) / h, a, atol=0.05)
    np.testing.assert_allclose((g @ (b * h)) / h, 0.0, atol=0.05)
    r = residuals_after_move(e, q, g, np.diag(h), count=2000)
    assert r.shape == (2300, 2)
    # along the dropped diagonal the residual is the pose's own offset: up to the box's
    # support there (sqrt(2) in half-range units), not the error's
    along_b = np.abs((r / h) @ b)
    assert 1.2 < along_b.max() <= np.sqrt(2) + 0.05
    assert np.abs((r / h) @ a).max() < 0.1
    # every axis resolved: no gain; a model moves by G q with one in its metadata
    assert move_gain(e * 0.001, q, h) is None

    with_gain = SimpleNamespace(metadata={MOVE_GAIN_KEY: g.tolist()})
    np.testing.assert_allclose(move_of(with_gain, q[0]), g @ q[0])
    np.testing.assert_array_equal(move_of(_Model(None), q[0]), q[0])
