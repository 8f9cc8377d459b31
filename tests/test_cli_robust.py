"""``--robust`` on ``eigenservo position`` / ``track`` and ``robust = true`` in scripts."""

import json

import pytest

from app.cli import main


@pytest.mark.parametrize("cmd", ["position", "track"])
def test_robust_flag_is_documented(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        main([cmd, "--help"])
    assert e.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "--robust" in text and "occlusion-tolerant" in text and "slower" in text


def test_position_robust_flag_reaches_the_json_config(tmp_path, capsys):
    model = tmp_path / "pcb.npz"
    assert main(["learn", "--scene", "pcb", "--range", "1mm,1mm", "--grid", "5,5", "--window",
                 "48", "--dims", "6", "--workers", "1", "--quiet", "--out", str(model),
                 "--run-dir", str(tmp_path / "l")]) == 0  # fmt: skip
    js = tmp_path / "pos.json"
    assert main(["position", "--model", str(model), "--trials", "3", "--workers", "1",
                 "--robust", "--json", str(js), "--run-dir", str(tmp_path / "p"),
                 "--quiet"]) == 0  # fmt: skip
    data = json.loads(js.read_text())
    assert data["robust"] is True and data["config"]["robust"] is True
    assert 0.0 <= data["rejected_fraction"]["mean"] <= 1.0
    run_cfg = json.loads((tmp_path / "p" / "config.json").read_text())
    assert run_cfg["position"]["robust"] is True
    # and off by default
    js2 = tmp_path / "plain.json"
    assert main(["position", "--model", str(model), "--trials", "2", "--workers", "1",
                 "--json", str(js2), "--run-dir", str(tmp_path / "p2"), "--quiet"]) == 0  # fmt: skip
    assert json.loads(js2.read_text())["config"]["robust"] is False


def test_track_robust_flag_reaches_the_json_config(tmp_path):
    model = tmp_path / "socket.npz"
    assert main(["learn", "--scene", "socket", "--range", "1mm,1mm,1deg", "--grid", "3,3,3",
                 "--window", "32", "--dims", "4", "--workers", "1", "--out", str(model),
                 "--run-dir", str(tmp_path / "l"), "--quiet"]) == 0  # fmt: skip
    js = tmp_path / "track.json"
    assert main(["track", "--model", str(model), "--speed", "2mm/s", "--duration", "0.3s",
                 "--robust", "--json", str(js), "--run-dir", str(tmp_path / "t"),
                 "--quiet"]) == 0  # fmt: skip
    data = json.loads(js.read_text())
    assert data["robust"] is True and data["config"]["robust"] is True
    assert "rejected_fraction" in data


def test_script_robust_key(tmp_path):
    script = tmp_path / "exp.toml"
    script.write_text(
        '[[steps]]\nkind = "learn"\nname = "m"\nscene = "pcb"\nrange = "1mm,1mm"\n'
        'grid = "5,5"\nwindow = 48\ndims = 6\nworkers = 1\n'
        '[[steps]]\nkind = "position"\nmodel = "m"\ntrials = 2\nworkers = 1\nrobust = true\n'
    )
    assert main(["run", str(script), "--run-dir", str(tmp_path / "run"), "--quiet"]) == 0
    res = json.loads((tmp_path / "run" / "02-position" / "results.json").read_text())
    assert res["config"]["robust"] is True


def test_script_robust_must_be_a_switch(tmp_path, capsys):
    script = tmp_path / "bad.toml"
    script.write_text(
        '[[steps]]\nkind = "learn"\nscene = "pcb"\n[[steps]]\nkind = "position"\nrobust = "yes"\n'
    )
    assert main(["run", str(script), "--run-dir", str(tmp_path / "run"), "--quiet"]) == 2
    assert "robust" in capsys.readouterr().err
