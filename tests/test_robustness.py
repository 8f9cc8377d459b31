"""app.robustness: perturbations, bench configuration and CLI; the real benchmark is slow."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from app.robustness import bench
from app.robustness.perturb import add_noise, occlude


def test_add_noise_has_the_requested_sigma_and_stays_8_bit():
    img = np.full((128, 128), 100, np.uint8)
    rng = np.random.default_rng(0)
    out = add_noise(img, 4.0, rng)
    assert out.dtype == np.uint8
    assert abs(out.astype(float).std() - 4.0) < 0.15
    assert abs(out.astype(float).mean() - 100.0) < 0.1
    assert np.array_equal(add_noise(img, 0.0, rng), img)
    with pytest.raises(ValueError, match="sigma"):
        add_noise(img, -1.0, rng)


@pytest.mark.parametrize("frac", [0.0, 0.05, 0.1, 0.2])
def test_occlude_covers_the_fraction_with_the_source(frac):
    img = np.zeros((96, 96), np.uint8)
    src = np.full((96, 96), 200, np.uint8)
    out, mask = occlude(img, src, frac, np.random.default_rng(3))
    assert abs(mask.mean() - frac) < 0.01
    assert np.all(out[mask] == 200) and np.all(out[~mask] == 0)
    assert img.max() == 0  # the input is not modified
    with pytest.raises(ValueError, match="fraction"):
        occlude(img, src, 1.0, np.random.default_rng(0))


def test_out_of_range_displacements_are_1_2_to_3_times_the_range():
    half = np.array([0.01, 0.01, np.radians(10)])
    q = bench.out_of_range_q(half, 500, np.random.default_rng(1))
    r = np.max(np.abs(q) / half, axis=1)
    assert r.min() >= 1.2 - 1e-12 and r.max() <= 3.0 + 1e-12
    assert r.min() < 1.3 and r.max() > 2.9
    qi = bench.in_range_q(half, 500, np.random.default_rng(2))
    assert np.all(np.abs(qi) <= half)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"scenes": ("nowhere",)}, "unknown scene"),
        ({"scenes": ()}, "at least one"),
        ({"appearance_scenes": ("moon",)}, "unknown appearance scene"),
        ({"parts": ("speed",)}, "unknown part"),
        ({"n_calibrate": 3}, "n_calibrate"),
        ({"n_in": 0}, "n_in"),
        ({"n_appearance": 500}, "n_appearance"),
        ({"margin": 0.5}, "margin"),
        ({"workers": 0}, "workers"),
    ],
)
def test_bench_config_validation(kwargs, message):
    with pytest.raises(ValueError, match=message):
        bench.RobustnessBenchConfig(**kwargs)


def test_bench_cli_bad_input_is_one_line_and_exit_2(capsys):
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    assert bench.run(parser.parse_args(["--scenes", "moon"])) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown scene 'moon'" in err[0]


def test_format_tables_renders_a_result():
    row = {
        "n": 2,
        "translation_mm": {"mean": 0.1, "p95": 0.2, "max": 0.3},
        "flagged": 0,
        "locate_ms_median": 1.0,
        "ratio_to_nominal": 1.0,
    }
    det_row = {"in_range": {"n": 10, "flagged": 0}, "empty_table": {"n": 5, "flagged": 5}}
    det_row.update(false_alarm_rate=0.0, detection_rate=1.0, target_met=True)
    result = {
        "scenes": {
            "pcb": {
                "threshold": {
                    "model": 0.05,
                    "calibrated": 0.06,
                    "calibrated_robust": 0.05,
                    "held_out_d": {"median": 0.02, "max": 0.04},
                },
                "detection": {"calibrated": det_row},
                "appearance": {
                    "nominal": {"plain": row, "robust": row, "reference": "nominal"},
                    "highpass 16 px: ambient 0.3": {
                        "plain": {**row, "ratio_to_nominal": 0.5},
                        "reference": "highpass 16 px: nominal",
                        "clipped_fraction": 0.25,
                    },
                },
                "locate_ms": {"plain": 0.5, "robust": 20.0},
            }
        }
    }
    text = bench.format_tables(result)
    assert "| calibrated | 0/10 | 5/5 | 100.0% | 0.0% | met |" in text
    assert "| nominal | - | 0.100 | 0.200 | 1.00 | 0/2 | 0.100 |" in text
    # a row without the robust projection, relative to another row, with its clipped share
    assert (
        "| highpass 16 px: ambient 0.3 | 25.0% | 0.100 | 0.200 | 0.50 | 0/2 | - | - | - | - "
        "| highpass 16 px: nominal |" in text
    )


@pytest.mark.slow
def test_bench_pcb_meets_detection_and_occlusion_targets(tmp_path):
    """The real thing, small: learn pcb, calibrate, measure (about 2 minutes)."""
    cfg = bench.RobustnessBenchConfig(
        scenes=("pcb",),
        n_calibrate=20,
        n_in=60,
        n_out=30,
        n_other=10,
        n_empty=10,
        n_appearance=12,
        cache=str(tmp_path / "cache"),
    )
    res = bench.run_bench(cfg, log=lambda m: None)
    json.dumps(res)  # JSON-able
    sec = res["scenes"]["pcb"]
    det = sec["detection"]["calibrated"]
    assert det["false_alarm_rate"] <= 1 / 60 and det["detection_rate"] >= 0.98
    app_rows = sec["appearance"]
    clean = app_rows["nominal"]["plain"]["translation_mm"]["mean"]
    occ = app_rows["occlusion 10%"]
    assert occ["robust"]["translation_mm"]["mean"] <= 3.0 * clean
    assert occ["plain"]["translation_mm"]["mean"] > occ["robust"]["translation_mm"]["mean"]


def test_soak_cli_bad_input_and_rss():
    from app.robustness import soak

    assert 1.0 < soak.rss_mb() < 1e5
    parser = argparse.ArgumentParser()
    soak.add_arguments(parser)
    assert soak.run(parser.parse_args(["--duration", "0"])) == 2
    assert soak.run(parser.parse_args(["--every", "0"])) == 2


@pytest.mark.slow
def test_soak_short_run_reports_memory(tmp_path):
    from app.robustness import soak

    rep = soak.run_soak(
        duration_s=4.0, frame_rate_hz=10.0, grid=3, segment_s=2.0, every=5, log=lambda m: None
    )
    assert rep["frames"] >= 35
    assert rep["rss_mb_end"] > 0 and abs(rep["rss_growth_mb"]) < 200
    json.dumps(rep)


def _cli(argv):
    from app.cli import main

    try:
        return main(argv)
    except SystemExit as exc:  # argparse errors
        return exc.code


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["learn", "--scene", "moon"], "unknown scene 'moon'"),
        (["snapshot", "--scene", "pcb", "--q", "5parsec,0", "--out", "x.png"], "unknown unit"),
        (["snapshot", "--scene", "pcb", "--q", "50cm,0", "--out", "x.png"], "the arm reaches"),
        (["learn", "--scene", "pcb", "--range", "50cm"], "half-range"),
        (["track", "--model", "m.npz", "--speed", "fast"], "speed"),
    ],
)
def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys, argv, message):
    monkeypatch.chdir(tmp_path)
    assert _cli(argv) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if "pybullet build time" not in ln]
    assert len(err) == 1 and message in err[0], err
    assert "Traceback" not in err[0]


@pytest.mark.parametrize("kind", ["text", "pickle", "truncated"])
def test_cli_refuses_hostile_model_files(tmp_path, monkeypatch, capsys, kind):
    import pickle

    monkeypatch.chdir(tmp_path)
    marker = tmp_path / "pwned"
    bad = tmp_path / "model.npz"
    if kind == "text":
        bad.write_text("not a model\n")
    elif kind == "pickle":

        class Evil:
            def __reduce__(self):
                return (open, (str(marker), "w"))

        bad.write_bytes(pickle.dumps(Evil()))
    else:
        bad.write_bytes(b"PK\x03\x04" + b"\x00" * 100)
    assert _cli(["position", "--model", str(bad), "--trials", "1"]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if "pybullet build time" not in ln]
    assert len(err) == 1 and "model" in err[0] and "Traceback" not in err[0], err
    assert not marker.exists()


def test_exposure_check_bad_input_and_table(capsys):
    from app.robustness import exposure

    assert exposure.main(["--scenes", "moon"]) == 2
    assert exposure.main(["--trials", "0"]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if "pybullet build time" not in ln]
    assert len(err) == 2 and "unknown scene 'moon'" in err[0]
    row = {
        "scene": "pcb",
        "auto_exposure": True,
        "trials": 10,
        "acted": 9,
        "learning_p99_grey": 178.0,
        "learning_clipped_fraction": 0.0,
        "translation_mm": {"mean": 0.07, "median": 0.06, "p95": 0.15, "max": 0.3},
    }
    assert "| pcb | auto | 9/10 | 0.0700 | 0.0600 | 0.1500 | - | 178 | 0.000% |" in (
        exposure.format_table([row])
    )


@pytest.mark.slow
def test_exposure_check_learns_and_positions_with_auto_exposure():
    """pcb, a few trials with auto-exposure: a sub-millimetre error, images below saturation."""
    from app.robustness import exposure

    r = exposure.measure("pcb", True, 8, 2)
    assert r["acted"] >= 6 and r["translation_mm"]["mean"] < 0.3
    # below saturation: the metered 99th percentile sits well under 255, and at most a few
    # pixels in a million reach it (shot noise on the brightest texels: 3 of the learning
    # set's 7.2 million on the centred renders); a saturated window clips whole regions
    # (the fixed exposure clips 4e-4 of the same learning set, p99 grey 213)
    assert r["learning_clipped_fraction"] < 1e-5 and 150 < r["learning_p99_grey"] < 200
