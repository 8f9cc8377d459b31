"""The closed-loop cascade of smaller boxes (positioning.locate_cascade, --fine-model A,B)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np
import pytest

from app.experiments.config import PositionConfig
from app.experiments.errors import ConfigError
from app.experiments.options import parse_position
from app.experiments.positioning import (
    DESCENT_SLACK,
    SHAPED_BOX_TOLERANCE,
    cascade_stages,
    locate_cascade,
    locate_cascade_stage,
    model_half_range,
)


@dataclass
class _Loc:
    q: np.ndarray
    distance: float
    in_range: bool


@dataclass
class _Manifold:
    lower: np.ndarray
    upper: np.ndarray


@dataclass
class _Stage:
    """A model over the box [-half, half] that knows the true q of the 'image' it gets."""

    half: float
    calls: list[str] = field(default_factory=list)
    name: str = ""

    @property
    def manifold(self) -> _Manifold:
        return _Manifold(np.array([-self.half, -self.half]), np.array([self.half, self.half]))

    def locate(self, image: np.ndarray) -> _Loc:
        self.calls.append(self.name)
        q = np.clip(image, -self.half, self.half)  # the estimate is clamped to its box
        return _Loc(q, 0.0, bool(np.all(np.abs(image) <= self.half)))


def test_the_stages_are_tried_coarse_to_fine_while_the_estimate_fits_the_next_box() -> None:
    log: list[str] = []
    coarse, mid, fine = (
        _Stage(h, log, n) for h, n in ((5.0, "coarse"), (1.0, "mid"), (0.2, "fine"))
    )
    loc, frac = locate_cascade(coarse, (mid, fine), np.array([0.1, -0.05]))
    assert log == ["mid", "fine"] and frac is None
    np.testing.assert_allclose(loc.q, [0.1, -0.05])
    log.clear()
    # mid's estimate lies beyond (1 + DESCENT_SLACK) x fine's box: fine is not tried
    assert 0.5 > (1 + DESCENT_SLACK) * fine.half
    loc, _ = locate_cascade(coarse, (mid, fine), np.array([0.5, 0.0]))
    assert log == ["mid"]
    np.testing.assert_allclose(loc.q, [0.5, 0.0])
    log.clear()
    # within the slack fine is tried, and its own test rejects the view beyond its box
    loc, _ = locate_cascade(coarse, (mid, fine), np.array([0.25, 0.0]))
    assert log == ["mid", "fine"]
    np.testing.assert_allclose(loc.q, [0.25, 0.0])
    log.clear()
    loc, _ = locate_cascade(coarse, (mid, fine), np.array([3.0, 0.0]))
    assert log == ["mid", "coarse"]
    np.testing.assert_allclose(loc.q, [3.0, 0.0])


@dataclass
class _Overconfident(_Stage):
    """A tiny box whose tests pass a view from far beyond it, with an estimate inside."""

    def locate(self, image: np.ndarray) -> _Loc:
        self.calls.append(self.name)
        return _Loc(0.1 * np.asarray(image, float), 0.0, True)


def test_a_view_beyond_a_tiny_box_is_decided_by_the_stage_whose_box_holds_it() -> None:
    log: list[str] = []
    coarse, mid = _Stage(5.0, log, "coarse"), _Stage(1.0, log, "mid")
    tiny = _Overconfident(0.2, log, "tiny")
    loc, _ = locate_cascade(coarse, (mid, tiny), np.array([0.6, 0.0]))
    assert log == ["mid"]  # tried finest first, tiny would have said 0.06
    np.testing.assert_allclose(loc.q, [0.6, 0.0])


@dataclass
class _Shaped(_Stage):
    """A stage learned over the diamond {B u : |u| <= 1}, B = half / 2 [[1, 1], [-1, 1]]
    (its bounding box [-half, half]^2), that reads the true q anywhere in that box.
    Its learn config is in metres: half / 100."""

    @property
    def metadata(self) -> dict:
        from app.experiments.config import LearnConfig, config_to_dict
        from app.experiments.learning import METADATA_KEY

        h = self.half / 100
        b = h / 2
        cfg = LearnConfig(
            dofs=("x", "y"), half_range=(h, h), sampling="sobol", samples=16,
            box_axes=(b, b, -b, b),
        )  # fmt: skip
        return {METADATA_KEY: config_to_dict(cfg)}

    @property
    def manifold(self) -> _Manifold:
        h = self.half / 100
        return _Manifold(np.array([-h, -h]), np.array([h, h]))

    def locate(self, image: np.ndarray) -> _Loc:
        self.calls.append(self.name)
        return _Loc(np.asarray(image, float), 0.0, bool(np.all(np.abs(image) < self.half / 100)))


def test_the_first_stage_may_decide_a_view_just_beyond_its_shaped_box() -> None:
    log: list[str] = []
    coarse = _Stage(0.05, log, "coarse")
    first, fine = _Shaped(1.0, log, "first"), _Shaped(0.2, log, "fine")  # +-1 cm, +-2 mm
    # (0.6, 0.6) is u = (0, 1.2) in the first stage's box: beyond it, inside its slack
    assert SHAPED_BOX_TOLERANCE < 0.2 < DESCENT_SLACK
    loc, _, used = locate_cascade_stage(coarse, (first, fine), np.array([0.6, 0.6]) / 100)
    assert used is first and log == ["first"]  # before, the coarse model decided
    np.testing.assert_allclose(loc.q, [0.006, 0.006])
    log.clear()
    # u = (0, 1.8): beyond the slack too, so the coarse model decides
    loc, _, used = locate_cascade_stage(coarse, (first, fine), np.array([0.9, 0.9]) / 100)
    assert used is coarse and log == ["first", "coarse"]
    log.clear()
    # a finer stage keeps its own shaped box: u = (0, 1.2) in fine's is tried, not taken
    loc, _, used = locate_cascade_stage(coarse, (first, fine), np.array([0.12, 0.12]) / 100)
    assert used is first and log == ["first", "fine"]
    loc, _, used = locate_cascade_stage(coarse, (first, fine), np.array([0.05, 0.05]) / 100)
    assert used is fine


def test_stages_and_their_boxes() -> None:
    a, b = _Stage(1.0), _Stage(0.2)
    assert cascade_stages(None) == () and cascade_stages(a) == (a,)
    assert cascade_stages([a, b]) == (a, b)
    np.testing.assert_allclose(model_half_range(b), [0.2, 0.2])


def test_fine_model_option_reads_a_list() -> None:
    cfg = parse_position({"fine_model": "a.npz, b.npz", "mode": "closed_loop"})
    assert cfg.fine_model == ("a.npz", "b.npz")
    assert parse_position({"fine_model": ["x.npz"]}).fine_model == ("x.npz",)
    assert PositionConfig().fine_model == ()
    with pytest.raises(ValueError, match="fine_model"):
        parse_position({"fine_model": ""})


def test_the_cascade_camera_renders_as_the_finest_stage_learned(tmp_path) -> None:
    # a coarse model at the rig's supersampling and a finer one learned at 3: position
    # and basin with --fine-model must render the trials' images as the finest stage
    # learned, as the dof bench's closed loop does
    from app.cli import main
    from app.experiments.commands._common import with_fine_model
    from app.experiments.learning import load_model

    paths = {}
    for name, rng, extra in (
        ("coarse", "1mm,1mm", []),
        ("fine", "0.2mm,0.2mm", ["--supersample", "3"]),
    ):
        paths[name] = tmp_path / f"{name}.npz"
        assert main(["learn", "--scene", "pcb", "--range", rng, "--grid", "3,3", "--window", "32",
                     "--dims", "4", "--workers", "1", "--quiet", *extra, "--out", str(paths[name]),
                     "--run-dir", str(tmp_path / name)]) == 0  # fmt: skip
    coarse = load_model(paths["coarse"])
    assert coarse.config.supersample is None
    cascade = with_fine_model(coarse, str(paths["fine"]))
    assert cascade.config.supersample == 3 and cascade.fine is not None
    assert cascade.config.half_range == coarse.config.half_range
    # without a fine model nothing changes
    assert with_fine_model(coarse, None) is coarse
    # a script's position step with a cascade renders the same way (its written config is
    # the one its trials' camera used)
    script = tmp_path / "cascade.toml"
    script.write_text(
        f'[[steps]]\nkind = "position"\nmodel = "{paths["coarse"]}"\ntrials = 1\n'
        f'workers = 1\nmode = "closed_loop"\nfine_model = ["{paths["fine"]}"]\n'
    )
    assert main(["run", str(script), "--run-dir", str(tmp_path / "run"), "--quiet"]) == 0
    written = json.loads((tmp_path / "run" / "01-position" / "config.json").read_text())
    assert written["learn"]["supersample"] == 3


@dataclass
class _PrecisionStage(_Stage):
    """A stage whose locate takes the arithmetic, as EigenspaceModel.locate does."""

    precisions: list[str] = field(default_factory=list)

    def locate(self, image: np.ndarray, precision: str = "float64") -> _Loc:  # type: ignore[override]
        self.precisions.append(precision)
        return super().locate(image)


def test_the_precision_reaches_every_stage_and_float64_needs_no_argument() -> None:
    coarse, mid, fine = (_PrecisionStage(h) for h in (5.0, 1.0, 0.2))
    locate_cascade(coarse, (mid, fine), np.array([0.1, -0.05]), precision="float32")
    assert mid.precisions == ["float32"] and fine.precisions == ["float32"]
    # the coarse model decides when the first stage fails
    locate_cascade(coarse, (mid, fine), np.array([3.0, 0.0]), precision="float32")
    assert coarse.precisions == ["float32"]
    # the default passes nothing: a model whose locate has no precision still works
    plain = (_Stage(1.0), _Stage(0.2))
    loc, _ = locate_cascade(_Stage(5.0), plain, np.array([0.1, -0.05]))
    assert np.allclose(loc.q, [0.1, -0.05])


def test_position_precision_is_an_option_and_checked() -> None:
    assert parse_position({"precision": "float32"}).precision == "float32"
    assert PositionConfig().precision == "float64"
    with pytest.raises(ConfigError, match="one of float64, float32"):
        parse_position({"precision": "float16"})
