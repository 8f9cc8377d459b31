"""The coarse locate with an assist (app.experiments.assist, position --assist-model)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import rig
from app.cli import main
from app.experiments import learning as L
from app.experiments.assist import ASSIST_KEY, AssistedModel, assist_record
from app.experiments.errors import ConfigError, ModelMismatch
from app.experiments.positioning import MOVE_GAIN_KEY, move_of
from eigenspace.location import Location


class _Fixed:
    """A model whose locate gives a fixed q and covariance."""

    def __init__(self, q, cov, metadata=None) -> None:
        self.q, self.cov = np.asarray(q, float), np.asarray(cov, float)
        self.metadata = metadata or {}
        self.box_tolerance = 0.25

    def locate(self, image, **kw) -> Location:
        return Location(self.q, 0.5, True, np.zeros(3), self.q, 0.6, 2, self.cov)


def test_the_assist_gives_its_dofs_and_the_base_the_rest() -> None:
    base = _Fixed([1.0, 2.0, 3.0], np.diag([1.0, 2.0, 3.0]) + 0.1, {MOVE_GAIN_KEY: np.eye(3)})
    other = _Fixed([10.0, 20.0, 30.0], np.diag([4.0, 5.0, 6.0]))
    m = AssistedModel(base, other, ("x", "y", "rz"), ("rz",))
    loc = m.locate(None)
    np.testing.assert_array_equal(loc.q, [1.0, 2.0, 30.0])
    assert (loc.distance, loc.in_range, loc.iterations) == (0.5, True, 2)  # the base's tests
    c = loc.covariance
    np.testing.assert_allclose(c[:2, :2], base.cov[:2, :2])
    assert c[2, 2] == 6.0 and not np.any(c[2, :2]) and not np.any(c[:2, 2])
    assert m.box_tolerance == 0.25  # the rest is the base model's
    # the base's move gain is not the combined estimate's: without a record, no gain
    assert MOVE_GAIN_KEY not in m.metadata
    np.testing.assert_array_equal(move_of(m, loc.q), loc.q)


def test_the_combined_move_gain_comes_from_the_assists_record_for_its_dofs() -> None:
    gain = np.diag([0.5, 1.0, 1.0])
    other = _Fixed([0.0, 0.0, 4.0], np.eye(3), {ASSIST_KEY: assist_record(("rz",), gain)})
    base = _Fixed([2.0, 2.0, 2.0], np.eye(3))
    m = AssistedModel(base, other, ("x", "y", "rz"), ("rz",))
    np.testing.assert_allclose(move_of(m, m.locate(None).q), [1.0, 2.0, 4.0])
    # a record for other DOFs does not apply
    m = AssistedModel(base, other, ("x", "y", "rz"), ("y", "rz"))
    assert MOVE_GAIN_KEY not in m.metadata


@pytest.mark.parametrize("dofs", [(), ("theta",), ("x", "y", "rz")])
def test_the_assist_dofs_are_a_proper_subset_of_the_learned(dofs) -> None:
    with pytest.raises(ConfigError, match="assist_dofs"):
        AssistedModel(_Fixed([0, 0, 0], np.eye(3)), _Fixed([0, 0, 0], np.eye(3)),
                      ("x", "y", "rz"), dofs)  # fmt: skip


def _learn(tmp_path, name: str, *extra: str) -> str:
    out = tmp_path / f"{name}.npz"
    code = main(
        ["learn", "--scene", "pcb", "--dofs", "x,y,theta", "--range", "2mm,2mm,2deg",
         "--samples", "96", "--sampling", "sobol", "--window", "64", "--dims", "8",
         "--workers", "1", "--threshold-images", "10", "--out", str(out), "--quiet",
         "--run-dir", str(tmp_path / f"run-{name}"), *extra]
    )  # fmt: skip
    assert code == 0
    return str(out)


@pytest.fixture(scope="module")
def two_models(tmp_path_factory):
    """The same Sobol poses learned with a 1 px and a 3 px prefilter, and one over another box."""
    d = tmp_path_factory.mktemp("assist")
    sharp = _learn(d, "sharp", "--prefilter", "gaussian:1")
    blurred = _learn(d, "blurred", "--prefilter", "gaussian:3")
    other = d / "other.npz"
    code = main(
        ["learn", "--scene", "pcb", "--dofs", "x,y,theta", "--range", "1mm,1mm,2deg",
         "--samples", "96", "--sampling", "sobol", "--window", "64", "--dims", "8",
         "--workers", "1", "--threshold-images", "10", "--out", str(other), "--quiet",
         "--run-dir", str(d / "run-other")]
    )  # fmt: skip
    assert code == 0
    return sharp, blurred, str(other)


def test_an_assisted_locate_of_a_real_render(two_models) -> None:
    sharp, blurred = (L.load_model(p) for p in two_models[:2])
    q = np.array([[0.0012, -0.0007, 0.0, np.radians(1.3)]])  # x, y, z, theta
    image = np.asarray(rig.acquire(L.rig_config(sharp.config), q, workers=1))[0]
    m = sharp.with_assist(blurred, ("theta",)).trial_model
    a, b, c = sharp.model.locate(image), blurred.model.locate(image), m.locate(image)
    np.testing.assert_array_equal(c.q, [a.q[0], a.q[1], b.q[2]])
    assert a.q[2] != b.q[2] and c.in_range == a.in_range and c.distance == a.distance


def _position(tmp_path, model: str, name: str, *extra: str) -> dict:
    out = tmp_path / f"{name}.json"
    code = main(
        ["position", "--model", model, "--trials", "6", "--json", str(out), "--quiet",
         "--run-dir", str(tmp_path / name), *extra]
    )  # fmt: skip
    assert code == 0
    return json.loads(out.read_text())


def test_position_with_an_assist_in_one_process_and_in_workers(two_models, tmp_path) -> None:
    sharp, blurred, _ = two_models
    assist = ("--assist-model", blurred, "--assist-dofs", "theta")
    plain = _position(tmp_path, sharp, "plain", "--workers", "1")
    one = _position(tmp_path, sharp, "one", "--workers", "1", *assist)
    two = _position(tmp_path, sharp, "two", "--workers", "2", *assist)
    err = lambda r, d: [t["error"][d] for t in r["errors"]]  # noqa: E731
    # the trial workers load the assist as the single process does
    assert err(one, "theta") == err(two, "theta") and err(one, "x") == err(two, "x")
    # and it changes theta's estimate: without it every move's theta differs
    assert all(a != b for a, b in zip(err(one, "theta"), err(plain, "theta"), strict=True))


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        (["--assist-dofs", "theta"], "given with --assist-model"),
        (["--assist-model", "BLURRED"], "given with --assist-model"),
        (["--assist-model", "BLURRED", "--assist-dofs", "rz"], "learned DOFs x,y,theta"),
        (["--assist-model", "BLURRED", "--assist-dofs", "x,y,theta"], "not all of them"),
        (["--assist-model", "BLURRED", "--assist-dofs", "q"], "assist_dofs='q' is invalid"),
        (["--assist-model", "OTHER", "--assist-dofs", "theta"], "another box"),
        (["--assist-model", "missing.npz", "--assist-dofs", "theta"], "does not exist"),
    ],
)
def test_bad_assist_input_is_one_line_and_exit_2(two_models, capsys, extra, match) -> None:
    sharp, blurred, other = two_models
    extra = [blurred if a == "BLURRED" else other if a == "OTHER" else a for a in extra]
    code = main(["position", "--model", sharp, "--trials", "2", "--quiet", *extra])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert match in err


def test_another_box_is_a_model_mismatch(two_models) -> None:
    sharp, _, other = (L.load_model(p) for p in two_models)
    with pytest.raises(ModelMismatch, match="same box"):
        sharp.with_assist(other, ("theta",))


def test_a_script_position_step_takes_an_assist_model(two_models, tmp_path) -> None:
    sharp, blurred, _ = two_models
    script = tmp_path / "exp.toml"
    script.write_text(
        'name = "assist"\n'
        '[[steps]]\nkind = "position"\nmodel = "' + sharp + '"\ntrials = 6\nworkers = 1\n'
        'assist_model = "' + blurred + '"\nassist_dofs = "theta"\n'
    )
    assert main(["run", str(script), "--run-dir", str(tmp_path / "run"), "--quiet"]) == 0
    got = json.loads((tmp_path / "run" / "01-position" / "results.json").read_text())
    want = _position(tmp_path, sharp, "cli", "--workers", "1", "--assist-model", blurred,
                     "--assist-dofs", "theta")  # fmt: skip
    assert [t["error"] for t in got["errors"]] == [t["error"] for t in want["errors"]]
