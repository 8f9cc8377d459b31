"""``bench dof``: the cases' learn configs, bad input, and the README table from a results file."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from app.cli import main
from app.experiments.dof_cases import CASES, stage_config
from app.experiments.readme import render_table


def test_stage_configs_shrink_the_box_and_keep_the_scene() -> None:
    case = CASES["arm6"]
    coarse = stage_config(case, case.stages[0])
    finest = stage_config(case, case.stages[-1])
    assert coarse.robot == "arm6" and coarse.dofs == ("x", "y", "z", "rx", "ry", "rz")
    assert coarse.scattered and coarse.samples == 2048 and coarse.window_px == 256
    # the first move's window follows the object: the camera renders it with its margin
    assert coarse.follow_margin_px == 64 and coarse.render_window_px == 384
    assert all(st.follow_margin_px == 0 for st in case.stages[1:])
    assert finest.half_range == pytest.approx(
        [h * case.stages[-1].box_fraction for h in case.half_range]
    )
    assert finest.prefilter is None and coarse.prefilter == "gaussian"
    assert coarse.half_range[3] == pytest.approx(math.radians(3))


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--only", "puma"], "unknown case(s) puma"),
        (["--trials", "1"], "--trials must be >= 2"),
        (["--samples-scale", "2"], "--samples-scale must be in (0, 1]"),
        (["--single-shot", "--only", "scara4"], "scara4 declares no single-shot model"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(capsys, extra, message) -> None:
    assert main(["bench", "dof", *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def _case(mean_mm: float, frac: float) -> dict:
    fig = {"trials": 10, "mean_mm": mean_mm, "mean_deg": 0.01, "p99_mm": 2 * mean_mm,
           "p99_deg": 0.02, "moves_mean": 3.0, "moves_max": 5}  # fmt: skip
    return {
        "robot": "arm6", "dofs": ["x", "y"], "window_px": 256,
        "stages": [{"box_fraction": 1.0, "samples": 64, "dims": 8}],
        "cramer_rao": {"translation_mm": 0.0003, "rotation_deg": 0.0001},
        "single_shot": fig, "closed_loop": fig,
        "targets": [
            {"figure": "single-shot mean", "measured": mean_mm, "at_most": 0.2, "unit": "mm",
             "met": mean_mm <= 0.2},
            {"figure": "closed loop", "measured": frac, "at_least": 0.99, "unit": "of starts",
             "met": frac >= 0.99},
        ],
    }  # fmt: skip


def test_the_readme_table_says_met_and_missed_from_the_file(tmp_path: Path) -> None:
    data = {"cases": {"arm6": _case(0.5, 0.995)}}
    (tmp_path / "dof.json").write_text(json.dumps(data))
    text = render_table("dof", tmp_path)
    assert "0.500 mm" in text and "0.000300 mm, 0.000100 deg" in text
    assert "single-shot mean: 0.500 mm (<= 0.2 mm) — **missed**" in text
    assert "closed loop: 99.5% (>= 99.0%) — met" in text


def test_the_readme_table_names_the_stages_that_take_the_inverse_estimate(tmp_path: Path) -> None:
    case = _case(0.5, 0.995)
    case["stages"] = [
        {"box_fraction": 1.0, "samples": 64, "dims": 8, "estimate": "forward"},
        {"box_fraction": 0.1, "samples": 32, "dims": 8, "estimate": "inverse"},
    ]
    (tmp_path / "dof.json").write_text(json.dumps({"cases": {"arm6": case}}))
    text = render_table("dof", tmp_path)
    assert "1.00x, 64, 8; 0.100x, 32, 8 (inverse)" in text
    assert "| 1.00x, 64, 8 (coarse) |" in text


def test_the_readme_table_says_what_the_closed_loop_fuses(tmp_path: Path) -> None:
    case = _case(0.5, 0.995)
    (tmp_path / "dof.json").write_text(json.dumps({"cases": {"arm6": case}}))
    assert "| closed loop |" in render_table("dof", tmp_path)  # a file from before the key
    case["closed_loop_fusion"] = {"moves": False, "stages": True}
    (tmp_path / "dof.json").write_text(json.dumps({"cases": {"arm6": case}}))
    assert "| closed loop (stages fused) |" in render_table("dof", tmp_path)
    case["precision"] = "float32"
    (tmp_path / "dof.json").write_text(json.dumps({"cases": {"arm6": case}}))
    assert "| closed loop (stages fused), float32 |" in render_table("dof", tmp_path)


def test_the_readme_pools_the_closed_loop_share_over_runs_at_other_seeds(tmp_path: Path) -> None:
    def run(frac: float, **extra) -> dict:
        case = _case(0.5, frac)
        case["closed_loop"] = {**case["closed_loop"], "trials": 1000}
        return {"cases": {"arm6": {**case, **extra}}}

    (tmp_path / "dof.json").write_text(json.dumps(run(0.993)))  # no seed recorded: the default
    (tmp_path / "dof-seed2.json").write_text(json.dumps(run(0.985, seed=2)))
    older = run(0.99, provenance={"command": "eigenservo bench dof --seed 5 --trials 1000"})
    (tmp_path / "dof-seed5.json").write_text(json.dumps(older))
    (tmp_path / "dof-seed9.json").write_text(json.dumps({"cases": {"scara4": _case(0.5, 0.9)}}))
    text = render_table("dof", tmp_path)
    assert "closed loop: 99.3% (>= 99.0%) — met" in text
    assert (
        "closed loop, the same at seed 2 (1000 starts, `results/dof-seed2.json`): 98.5% (>= 99.0%) — **missed**"
        in text
    )
    assert (
        "closed loop, the same at seed 5 (1000 starts, `results/dof-seed5.json`): 99.0% (>= 99.0%) — met"
        in text
    )
    # (993 + 985 + 990) / 3000: below 99 % though two of the three runs meet it
    assert (
        "closed loop, pooled over seeds 0, 2, 5 (3000 starts): 98.9% (>= 99.0%) — **missed**"
        in text
    )
    assert "seed 9" not in text  # a case the committed file does not hold


def test_the_readme_refuses_to_pool_a_run_on_other_models(tmp_path: Path) -> None:
    case = _case(0.5, 0.993)
    case["stages"] = [{"box_fraction": 1.0, "samples": 64, "dims": 8},
                      {"shaped_margin": 1.1, "samples": 32, "dims": 8, "box_axes": [[1.0]]}]  # fmt: skip
    (tmp_path / "dof.json").write_text(json.dumps({"cases": {"arm6": case}}))
    other = json.loads(json.dumps(case))
    other["stages"][1]["box_axes"] = [[0.9]]  # another cascade: its shaped box was measured
    (tmp_path / "dof-seed2.json").write_text(json.dumps({"cases": {"arm6": {**other, "seed": 2}}}))
    with pytest.raises(ValueError, match=r"dof-seed2\.json: arm6 was measured on other models"):
        render_table("dof", tmp_path)
    (tmp_path / "dof-seed2.json").write_text(json.dumps({"cases": {"arm6": {**case, "seed": 2}}}))
    assert "pooled over seeds 0, 2" in render_table("dof", tmp_path)


def test_the_readme_table_names_the_coarse_stages_assist(tmp_path: Path) -> None:
    case = _case(0.5, 0.995)
    case["stages"] = [
        {"box_fraction": 1.0, "samples": 64, "dims": 8,
         "assist": {"dofs": ["z", "rz"], "samples": 64, "dims": 8, "prefilter_sigma_px": 8.0}},
        {"box_fraction": 0.1, "samples": 32, "dims": 8},
    ]  # fmt: skip
    (tmp_path / "dof.json").write_text(json.dumps({"cases": {"arm6": case}}))
    text = render_table("dof", tmp_path)
    assert "| 1.00x, 64, 8 + z, rz from 64, 8, 8.00 px blur (coarse) |" in text


def test_a_case_with_an_assist_learns_it_and_shapes_the_next_stage_on_the_combined_error(
    tmp_path: Path, monkeypatch
) -> None:
    """A small case end to end (the real renderer): the assist is learned over the coarse
    box, measured on the coarse stage's renders, and its record is in its file."""
    from app.experiments import dof_bench, dof_cases
    from app.experiments.assist import ASSIST_KEY
    from app.experiments.dof_cases import DofCase, Stage
    from app.experiments.learning import load_model

    case = DofCase(
        robot="scara", dofs=("x", "y"), half_range=(0.002, 0.002), window_px=32,
        stages=(Stage(1.0, 64, 6, 1.0, threshold_images=10),
                Stage(0.3, 64, 6, 1.0, shaped_margin=1.5, threshold_images=10)),
        grid=None, single_mm=0.2, single_deg=math.inf, closed_mm=0.05, closed_deg=math.inf,
        closed_fraction=None, max_moves=3, error_renders=12,
        assist=Stage(1.0, 64, 6, 3.0, threshold_images=10), assist_dofs=("y",),
    )  # fmt: skip
    monkeypatch.setitem(dof_cases.CASES, "tiny", case)
    monkeypatch.setitem(dof_bench.CASES, "tiny", case)
    events: list = []
    out = dof_bench.bench_case("tiny", trials=4, workers=1, seed=3, models_dir=tmp_path,
                               progress=events.append)  # fmt: skip
    # the progress names what is at work: each stage's learning and held-out renders,
    # the assist's, then the trials
    said = [(p.stage, p.message.split(":")[0]) for p in events]
    for what in [("acquire", "tiny stage 0"), ("fit", "tiny stage 0"), ("acquire", "tiny assist"),
                 ("acquire", "tiny stage 1"), ("trials", "tiny single shot"),
                 ("trials", "tiny closed loop")]:  # fmt: skip
        assert what in said, what
    assert said.index(("acquire", "tiny assist")) < said.index(("acquire", "tiny stage 1"))
    row = out["stages"][0]["assist"]
    assert row["dofs"] == ["y"] and row["reused"] is False
    he, ce = row["held_out_error"]["rms"], row["combined_held_out_error"]["rms"]
    coarse = out["stages"][0]["held_out_error"]["rms"]
    # x is the coarse stage's, y the assist's, on the renders the coarse stage calls in range
    import numpy as np

    with (
        np.load(tmp_path / "tiny-stage0-errors.npz") as z0,
        np.load(tmp_path / "tiny-assist-errors.npz") as za,
    ):
        assert np.array_equal(z0["truths"], za["truths"])  # the same poses
        ok, ya = z0["in_range"], za["errors"][:, 1]
        np.testing.assert_allclose(ce["y"], 1e3 * np.sqrt(np.mean(ya[ok] ** 2)))
        assert he["y"] != coarse["y"]
    assert ce["x"] == coarse["x"]
    saved = load_model(tmp_path / "tiny-assist.npz").model.metadata[ASSIST_KEY]
    assert saved["dofs"] == ["y"] and saved["move_gain"] == row["move_gain"]
    assert "box_axes" in out["stages"][1] and out["closed_loop"]["trials"] == 4
    # learned again with --reuse: every model read back, the same figures
    again = dof_bench.bench_case("tiny", trials=4, workers=1, seed=3, models_dir=tmp_path,
                                 reuse=True)  # fmt: skip
    assert again["stages"][0]["assist"]["reused"] and again["stages"][1]["reused"]
    assert again["closed_loop"]["mean_mm"] == out["closed_loop"]["mean_mm"]


def test_a_case_with_its_own_single_shot_model_learns_a_window_that_follows(
    tmp_path: Path, monkeypatch
) -> None:
    """``bench dof --single-shot`` end to end (the real renderer): the case's single-shot
    model is learned on renders of the window plus its margin, and only its trials run."""
    from app.experiments import dof_bench, dof_cases
    from app.experiments.dof_cases import DofCase, Stage
    from app.experiments.learning import load_model

    case = DofCase(
        robot="scara", dofs=("x", "y"), half_range=(0.002, 0.002), window_px=32,
        stages=(Stage(1.0, 64, 6, 1.0, threshold_images=10),),
        grid=None, single_mm=0.2, single_deg=math.inf, closed_mm=0.05, closed_deg=math.inf,
        closed_fraction=None, error_renders=12,
        single=Stage(1.0, 64, 6, 1.0, threshold_images=10, follow_margin_px=8),
    )  # fmt: skip
    monkeypatch.setitem(dof_cases.CASES, "tiny", case)
    monkeypatch.setitem(dof_bench.CASES, "tiny", case)
    events: list = []
    out = dof_bench.bench_single("tiny", trials=4, workers=1, seed=3, models_dir=tmp_path,
                                 progress=events.append)  # fmt: skip
    said = {(p.stage, p.message.split(":")[0]) for p in events}
    assert {("acquire", "tiny single-shot model"), ("trials", "tiny single shot")} <= said
    model = load_model(tmp_path / "tiny-single.npz").model
    assert model.input_shape == (48, 48) and model.image_shape == (32, 32)
    assert out["single_model"]["follow_margin_px"] == 8 and out["closed_loop"] is None
    assert out["single_model"]["subsample"] == model.registration.subsample == 1  # a 1 px blur
    assert out["single_shot"]["trials"] == 4 and out["single_model"]["held_out_error"]["rms"]
    assert [t["figure"] for t in out["targets"]] == ["single-shot mean", "single-shot mean"]
    again = dof_bench.bench_single("tiny", trials=4, workers=1, seed=3, models_dir=tmp_path,
                                   reuse=True)  # fmt: skip
    assert again["single_model"]["reused"]
    assert again["single_shot"]["mean_mm"] == out["single_shot"]["mean_mm"]


def test_the_readme_takes_the_single_shot_from_the_cases_own_model(tmp_path: Path) -> None:
    (tmp_path / "dof.json").write_text(json.dumps({"cases": {"arm6": _case(3.0, 0.995)}}))
    single = _case(0.15, 0.0)
    del single["stages"]
    single.update(closed_loop=None, targets=single["targets"][:1],
                  single_model={"samples": 64, "dims": 8, "prefilter_sigma_px": 4.0,
                                "follow_margin_px": 64, "subsample": 2, "reused": True})  # fmt: skip
    (tmp_path / "dof-single.json").write_text(json.dumps({"cases": {"arm6": single}}))
    text = render_table("dof", tmp_path)
    assert "single-shot mean: 0.150 mm (<= 0.2 mm) — met" in text
    # the coarse model's own single shot stays in the table (the closed loop's first move),
    # but the target is the case's single-shot model's
    assert "3.00 mm" in text and "single-shot mean: 3.00 mm" not in text
    assert "window following the object within 64 px: 64, 8, 4.00 px blur, binned by 2" in text
    assert "the model loaded from an earlier run (--reuse)" in text


@pytest.mark.parametrize("name", ["scara4", "arm6"])
def test_the_committed_runs_were_measured_on_the_case_as_declared(name: str) -> None:
    """The README's dof figures stand for the case in ``dof_cases``: a change to a stage
    (or its assist) without measuring it again fails here, not silently in the README."""
    from app.experiments.dof_cases import CASES

    root = Path(__file__).resolve().parents[1] / "results"
    case = CASES[name]
    single = root / "dof-single.json"
    run = json.loads(single.read_text(encoding="utf-8"))["cases"].get(name) if single.is_file() else None
    if case.single is None:
        assert run is None, f"{single.name}: {name} declares no single-shot model"
    else:
        assert run is not None, f"{name} declares a single-shot model: bench dof --single-shot"
        row, st = run["single_model"], case.single
        assert [row["samples"], row["dims"], row["prefilter_sigma_px"], row["follow_margin_px"]] == [
            st.samples, st.dims, st.prefilter_sigma_px, st.follow_margin_px], single.name
        assert run["learn"]["texture_scale"] == case.texture_scale, single.name
    for path in [root / "dof.json", *sorted(root.glob("dof-seed*.json"))]:
        run = json.loads(path.read_text(encoding="utf-8"))["cases"].get(name)
        if run is None:
            continue
        assert len(run["stages"]) == len(case.stages), path.name
        for k, (row, st) in enumerate(zip(run["stages"], case.stages, strict=True)):
            declared = [st.samples, st.dims, st.prefilter_sigma_px, st.shaped_margin,
                        st.smoothing, st.estimate]  # fmt: skip
            measured = [row["samples"], row["dims"], row["prefilter_sigma_px"],
                        row["shaped_margin"], row["smoothing"], row["estimate"]]  # fmt: skip
            assert measured == declared, f"{path.name} stage {k}"
        assist = run["stages"][0].get("assist")
        if case.assist is None:
            assert assist is None, path.name
        else:
            assert assist is not None, f"{path.name}: the case declares an assist"
            assert assist["dofs"] == list(case.assist_dofs), path.name
            assert [assist["samples"], assist["dims"], assist["prefilter_sigma_px"]] == [
                case.assist.samples, case.assist.dims, case.assist.prefilter_sigma_px
            ], path.name
        learn = run["learn"]
        assert learn["texture_scale"] == case.texture_scale, path.name
