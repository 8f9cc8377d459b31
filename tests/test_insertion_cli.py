"""``eigenservo insert``: the JSON report, and bad arguments refused with exit status 2."""

from __future__ import annotations

import json

import pytest

from app.cli import main

TINY = ["--range", "1mm,1mm,1deg", "--grid", "3,3,3", "--window", "32", "--dims", "4",
        "--workers", "1", "--quiet"]  # fmt: skip


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp("insert")
    out = {}
    for scene in ("hole-slot", "socket"):
        out[scene] = d / f"{scene}.npz"
        assert main(["learn", "--scene", scene, *TINY, "--out", str(out[scene]),
                     "--run-dir", str(d / f"learn-{scene}")]) == 0  # fmt: skip
    return out


def test_insert_json_has_the_documented_fields(models, tmp_path, capsys):
    js = tmp_path / "ins.json"
    assert main(["insert", "--model", str(models["hole-slot"]), "--trials", "3",
                 "--clearance", "0.5mm", "--method", "closed-loop", "--json", str(js),
                 "--run-dir", str(tmp_path / "run"), "--quiet"]) == 0  # fmt: skip
    data = json.loads(js.read_text())
    assert data["trials"] == 3 and data["method"] == "closed_loop" and data["part"] == "peg"
    assert data["clearance_mm"] == pytest.approx(0.5)
    assert 0.0 <= data["success_rate"] <= 1.0
    lo, hi = data["success_ci95"]
    assert 0.0 <= lo <= data["success_rate"] <= hi <= 1.0
    assert set(data["failures"]) == {"jam", "miss", "top_face", "no_contact", "refused"}
    assert sum(data["failures"].values()) + round(data["success_rate"] * 3) == 3
    for key in ("mean", "p95", "max"):
        assert key in data["positioning_error_mm"]
    assert len(data["trials_detail"]) == 3
    assert "insertions at 0.5 mm clearance" in capsys.readouterr().out


def test_blind_insertion_from_far_starts_fails(models, tmp_path):
    # the tiny model's box is +-1 mm: blind starts up to 1 mm off miss a 0.05 mm clearance
    js = tmp_path / "blind.json"
    assert main(["insert", "--model", str(models["hole-slot"]), "--trials", "2", "--seed", "3",
                 "--clearance", "0.05mm", "--method", "none", "--json", str(js),
                 "--run-dir", str(tmp_path / "run"), "--quiet"]) == 0  # fmt: skip
    data = json.loads(js.read_text())
    assert data["success_rate"] == 0.0
    assert data["failures"]["miss"] == 2
    assert all(t["part_offset_mm"] > 0.05 for t in data["trials_detail"])


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--clearance=-0.1mm"], "clearance"),
        (["--clearance", "3mm"], "at most 2 mm"),
        (["--method", "magic"], "eigenspace, closed_loop, ecc, none"),
        (["--trials", "0"], "trials"),
    ],
)
def test_bad_arguments_exit_2(models, extra, message, capsys):
    assert main(["insert", "--model", str(models["hole-slot"]), *extra, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_a_model_of_a_scene_without_a_hole_exits_2(models, tmp_path, capsys):
    args = ["insert", "--model", str(models["socket"]), "--run-dir", str(tmp_path / "r")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "no hole or holder" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r").exists()  # refused before any run folder or render
