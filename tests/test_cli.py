"""The eigenservo command line: lazy help, documented JSON fields, exit status 2 on bad input."""

import json
import subprocess
import sys

import pytest

from app.cli import main

LEARN_SMALL = ["--range", "1mm,1mm", "--grid", "5,5", "--window", "48", "--dims", "6",
               "--workers", "1", "--quiet"]  # fmt: skip


def test_help_is_lazy_and_fast():
    code = (
        "import sys\nfrom app.cli import main\n"
        "try:\n    main(['--help'])\nexcept SystemExit as e:\n    assert e.code == 0\n"
        "bad = [m for m in ('numpy', 'pybullet', 'viser', 'rig', 'eigenspace') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "learn" in r.stdout and "bench" in r.stdout and "units:" in r.stdout


@pytest.mark.parametrize(
    "cmd", [["learn"], ["position"], ["track"], ["snapshot"], ["run"], ["bench", "paper"]]
)
def test_subcommand_help(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        main([*cmd, "--help"])
    assert e.value.code == 0
    assert "usage: eigenservo" in capsys.readouterr().out


@pytest.fixture(scope="module")
def pcb_model(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    out = d / "pcb.npz"
    assert main(["learn", "--scene", "pcb", *LEARN_SMALL, "--out", str(out),
                 "--run-dir", str(d / "learn-run")]) == 0  # fmt: skip
    return out, d


def test_learn_writes_model_and_run_folder(pcb_model):
    out, d = pcb_model
    assert out.is_file()
    run = d / "learn-run"
    for name in ("config.json", "results.json", "model.npz"):
        assert (run / name).is_file()
    cfg = json.loads((run / "config.json").read_text())["learn"]
    assert cfg["half_range"] == [0.001, 0.001] and cfg["grid"] == [5, 5]
    res = json.loads((run / "results.json").read_text())
    assert res["images"] == 25 and res["learn_s"] > 0


@pytest.mark.parametrize("closed", [False, True])
def test_position_json_has_the_documented_fields(pcb_model, tmp_path, closed, capsys):
    out, _ = pcb_model
    js = tmp_path / "pos.json"
    args = ["position", "--model", str(out), "--trials", "4", "--seed", "1", "--workers", "1",
            "--json", str(js), "--run-dir", str(tmp_path / "run"), "--quiet"]  # fmt: skip
    assert main(args + (["--closed-loop"] if closed else [])) == 0
    data = json.loads(js.read_text())
    assert data["trials"] == 4
    assert data["mode"] == ("closed_loop" if closed else "single_shot")
    for key in ("mean", "std", "median", "p95", "max"):
        assert key in data["translation_error_mm"]
    assert "rotation_error_deg" not in data  # theta is not a learned DOF
    assert isinstance(data["out_of_range"], int)
    assert data["locate_ms"]["median"] > 0
    assert len(data["errors"]) == 4 and "translation_mm" in data["errors"][0]
    assert (tmp_path / "run" / "errors.png").stat().st_size > 1000
    assert json.loads((tmp_path / "run" / "results.json").read_text())["trials"] == 4
    assert "translation error mean" in capsys.readouterr().out


def test_track_json_has_the_documented_fields(tmp_path):
    model = tmp_path / "socket.npz"
    assert main(["learn", "--scene", "socket", "--range", "1mm,1mm,1deg", "--grid", "3,3,3",
                 "--window", "32", "--dims", "4", "--workers", "1", "--out", str(model),
                 "--run-dir", str(tmp_path / "l"), "--quiet"]) == 0  # fmt: skip
    js = tmp_path / "track.json"
    assert main(["track", "--model", str(model), "--speed", "2mm/s", "--duration", "0.4s",
                 "--rate", "30Hz", "--json", str(js), "--run-dir", str(tmp_path / "t"),
                 "--quiet"]) == 0  # fmt: skip
    data = json.loads(js.read_text())
    for key in ("rms_distance_error_mm", "max_distance_error_mm", "lost_frames"):
        assert isinstance(data[key], int | float)
    assert data["cycle_ms"]["median"] > 0
    assert data["frames"] == 12 and len(data["series"]["t_s"]) == 12
    assert data["speed_mm_s"] == pytest.approx(2.0)
    assert (tmp_path / "t" / "tracking.png").stat().st_size > 1000


def test_snapshot_writes_png(tmp_path, capsys):
    out = tmp_path / "snap.png"
    assert main(["snapshot", "--scene", "pcb", "--q", "2mm,-1mm", "--window", "48",
                 "--out", str(out)]) == 0  # fmt: skip
    assert out.is_file() and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "wrote" in capsys.readouterr().out


def test_run_script(tmp_path, capsys):
    script = tmp_path / "exp.toml"
    script.write_text(
        'name = "tiny"\n'
        '[[steps]]\nkind = "learn"\nname = "m"\nscene = "pcb"\nrange = "1mm,1mm"\n'
        'grid = "5,5"\nwindow = 48\ndims = 6\nworkers = 1\n'
        '[[steps]]\nkind = "position"\nmodel = "m"\ntrials = 3\nworkers = 1\nmode = "closed_loop"\n'
    )
    assert main(["run", str(script), "--run-dir", str(tmp_path / "run"), "--quiet"]) == 0
    res = json.loads((tmp_path / "run" / "results.json").read_text())
    assert [s["kind"] for s in res["steps"]] == ["learn", "position"]
    assert res["steps"][1]["trials"] == 3
    assert (tmp_path / "run" / "02-position" / "results.json").is_file()
    assert (tmp_path / "run" / "01-learn-m" / "model.npz").is_file()


def _one_line_error(capsys, code):
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["learn", "--scene", "moon"], "unknown scene 'moon'"),
        (["learn", "--range", "10kg,1mm"], "unknown unit 'kg'"),
        (["learn", "--grid", "2,2"], "grid"),
        (["learn", "--dofs", "x,q"], "dofs"),
        (["learn", "--dofs", "x,y,z", "--range", "1mm,1mm,8cm", "--grid", "3,3,3",
          "--window", "32", "--dims", "2", "--workers", "1"], "cannot be reached"),
        (["position", "--model", "/nonexistent/model.npz"], "does not exist"),
        (["position"], "--model"),
        (["track", "--model", "m.npz", "--speed", "fast"], "cannot read 'fast'"),
        (["track", "--model", "m.npz", "--delay", "0"], "delay"),
        (["snapshot", "--scene", "pcb", "--q", "1,2,3,4", "--out", "x.png"], "--q: needs X,Y"),
        (["bench", "paper", "--only", "pcb-99"], "unknown experiment"),
        (["run", "/nonexistent.toml"], "does not exist"),
        (["lern"], "invalid choice"),
    ],
)  # fmt: skip
def test_bad_arguments_exit_2_with_one_line(args, match, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "m.npz").write_bytes(b"not a model")
    try:
        code = main(args)
    except SystemExit as e:
        code = e.code
    err = _one_line_error(capsys, code)
    assert match in err


def test_model_of_another_scene_is_refused(pcb_model, capsys, tmp_path):
    out, _ = pcb_model
    code = main(["position", "--model", str(out), "--scene", "socket", "--run-dir", str(tmp_path)])
    assert "learned on scene 'pcb', not 'socket'" in _one_line_error(capsys, code)
    code = main(["track", "--model", str(out), "--run-dir", str(tmp_path)])
    assert "no turntable" in _one_line_error(capsys, code)


def test_bad_toml_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[[steps]]\nkind = "learn"\nrange = "1mm"\ncolour = "red"\n')
    code = main(["run", str(bad), "--run-dir", str(tmp_path / "r")])
    assert "colour" in _one_line_error(capsys, code)


def test_unavailable_module_says_so(capsys, monkeypatch):
    import app.cli as cli

    monkeypatch.setitem(cli.BENCH_COMMANDS, "rig", cli._Command("rig.no_such_bench", "x"))
    code = main(["bench", "rig"])
    assert "not available" in _one_line_error(capsys, code)


@pytest.mark.parametrize("name", ["quick-pcb", "paper-pcb", "hole-slot", "track-socket"])
def test_shipped_examples_parse(name):
    from pathlib import Path

    from app.experiments.script import _validate, load_script

    path = Path(__file__).resolve().parents[1] / "examples" / f"{name}.toml"
    data = load_script(path)
    _validate(data)  # every step's options parse into a valid config
    assert data["steps"][0]["kind"] == "learn"
