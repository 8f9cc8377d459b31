"""Packaging: run-time assets come from the package (importlib.resources), and the built
wheel works in a fresh virtual environment, outside the checkout."""

from __future__ import annotations

import ast
import json
import os
import re
import shutil
import subprocess
import sys
import time
import urllib.request
import zipfile
from pathlib import Path

import pytest

import rig
from rig import robot
from rig.data import AssetMissing, asset_path

ROOT = Path(__file__).resolve().parents[1]
LEARN_SMALL = "--scene pcb --range 1mm,1mm --grid 5,5 --window 32 --dims 4 --workers 1 --quiet"
SERVE_SMALL = "--scene pcb --grid 5 --window 32 --dims 4 --workers 1 --trials 4"


def _env_without_checkout(**extra: str) -> dict[str, str]:
    """The test's environment minus PYTHONPATH (a worktree puts the checkout there)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(extra)
    return env


def test_asset_path_finds_the_urdf_inside_the_package():
    path = asset_path(robot.URDF_ASSET)
    assert path.is_file()
    assert Path(rig.__file__).parent in path.parents
    assert path == rig.urdf_path()


@pytest.mark.parametrize("bad", ["", "/etc/passwd", "../pyproject.toml", "robot/../../x"])
def test_asset_path_refuses_paths_outside_the_data_folder(bad):
    with pytest.raises(ValueError, match="relative to the package's data folder"):
        asset_path(bad)


def test_a_missing_asset_is_a_clear_error():
    with pytest.raises(
        AssetMissing, match=r"'robot/no-such\.urdf' is missing from this eigenservo"
    ):
        asset_path("robot/no-such.urdf")
    assert issubclass(AssetMissing, FileNotFoundError)  # the CLI's one-line, exit-2 errors


def test_cli_reports_a_missing_asset_in_one_line(monkeypatch, capsys, tmp_path):
    from app.cli import main

    monkeypatch.setattr(robot, "URDF_ASSET", "robot/no-such.urdf")
    code = main(["snapshot", "--scene", "pcb", "--out", str(tmp_path / "s.png")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and "'robot/no-such.urdf' is missing" in err[0], err
    assert not (tmp_path / "s.png").exists()


def test_assets_are_extracted_from_a_zipped_install(tmp_path):
    """A zipped package (zipimport) has no real file for pybullet: the data folder is
    copied out, whole, for the life of the process, and removed at exit."""
    archive = tmp_path / "rig.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        for f in sorted((ROOT / "rig").rglob("*")):
            if f.is_file() and "__pycache__" not in f.parts:
                zf.write(f, f.relative_to(ROOT).as_posix())
    code = (
        "import sys; sys.path.insert(0, sys.argv[1])\n"
        "import pybullet as p\n"
        "import rig.data\n"
        "assert rig.data.__file__.startswith(sys.argv[1]), rig.data.__file__\n"
        "path = rig.data.asset_path('robot/scara.urdf')\n"
        "assert path.is_file() and not str(path).startswith(sys.argv[1])\n"
        "cid = p.connect(p.DIRECT)\n"
        "body = p.loadURDF(str(path), physicsClientId=cid)\n"
        "print(path.parents[1], p.getNumJoints(body, physicsClientId=cid))\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code, str(archive)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
        env=_env_without_checkout(),
    )
    assert r.returncode == 0, r.stderr
    extracted, n_joints = r.stdout.split()[-2:]
    assert int(n_joints) >= len(robot.JOINT_NAMES)
    assert not Path(extracted).exists(), "the extracted copy outlived its process"


def test_version_comes_from_the_package_metadata(capsys):
    from importlib import metadata

    from app.cli import main

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"eigenservo {metadata.version('eigenservo')}"


def _declared_distributions() -> set[str]:
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"].values()
    reqs = [*project["dependencies"], *(r for extra in extras for r in extra)]
    return {re.split(r"[\s<>=!~\[;]", r, maxsplit=1)[0].lower().replace("_", "-") for r in reqs}


def test_every_third_party_import_is_a_declared_dependency():
    """A fresh machine gets only what pyproject.toml declares (``pip install -e ".[test]"``
    in .ci/run): a package imported by the code or the tests but arriving only as some
    other package's dependency can vanish with that package's next release."""
    from importlib import metadata

    declared = _declared_distributions()
    providers = metadata.packages_distributions()
    local = {"app", "rig", "eigenspace"} | {f.stem for f in (ROOT / "tests").rglob("*.py")}
    undeclared: dict[str, str] = {}
    for folder in ("app", "rig", "eigenspace", "tests", "examples"):
        for f in sorted((ROOT / folder).rglob("*.py")):
            for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
                if isinstance(node, ast.Import):
                    modules = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    modules = [node.module]
                else:
                    continue
                for top in {m.split(".")[0] for m in modules}:
                    if top in sys.stdlib_module_names or top in local:
                        continue
                    dists = {d.lower().replace("_", "-") for d in providers.get(top, [])}
                    if not dists & declared:
                        undeclared.setdefault(top, str(f.relative_to(ROOT)))
    assert not undeclared, f"imported but not declared in pyproject.toml: {undeclared}"


# ----------------------------------------------------------------- the wheel, end to end


def _run(cmd: list[str], *, cwd: Path, env: dict[str, str], timeout: float = 300):
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"{' '.join(cmd)} exited {r.returncode}:\n{r.stdout}\n{r.stderr}"
    return r


def _serve_answers_http(eigenservo: Path, *, cwd: Path, env: dict[str, str]) -> str:
    from app.gui.browser import free_port

    port = free_port()
    proc = subprocess.Popen(
        [str(eigenservo), "serve", "--port", str(port), *SERVE_SMALL.split()],
        cwd=cwd,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 90
        while True:
            if proc.poll() is not None:
                raise AssertionError(f"serve exited {proc.returncode}: {proc.stderr.read()}")  # type: ignore[union-attr]
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=5) as resp:
                    assert resp.status == 200
                    return resp.read().decode("utf-8", "replace")
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.mark.slow
def test_the_wheel_works_outside_the_checkout(tmp_path):
    # Build from a copy so that the checkout gets no build/ or egg-info.
    src = tmp_path / "src"
    shutil.copytree(
        ROOT,
        src,
        ignore=shutil.ignore_patterns(
            ".git", "build", "dist", "*.egg-info", "__pycache__", "runs", ".*_cache", ".hypothesis"
        ),
    )
    env = _env_without_checkout(EIGENSERVO_CACHE=str(tmp_path / "cache"), MPLBACKEND="Agg")
    pip_wheel = [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q"]
    _run([*pip_wheel, "-w", str(tmp_path / "dist"), str(src)], cwd=tmp_path, env=env)
    (wheel,) = (tmp_path / "dist").glob("eigenservo-*.whl")
    with zipfile.ZipFile(wheel) as zf:
        assert "rig/data/robot/scara.urdf" in zf.namelist()

    # The dependencies (and pip) come from this interpreter's site-packages, so
    # nothing is downloaded; eigenservo itself must come from the wheel.
    venv = tmp_path / "venv"
    make_venv = [sys.executable, "-m", "venv", "--system-site-packages", "--without-pip"]
    _run([*make_venv, str(venv)], cwd=tmp_path, env=env)
    py, eigenservo = venv / "bin" / "python", venv / "bin" / "eigenservo"
    pip_install = [
        str(py),
        "-m",
        "pip",
        "install",
        "-q",
        "--no-index",
        "--disable-pip-version-check",
    ]
    _run([*pip_install, str(wheel)], cwd=tmp_path, env=env)
    shutil.rmtree(src)  # nothing may still read the source tree
    work = tmp_path / "elsewhere"
    work.mkdir()

    code = "import app, eigenspace, rig; print(app.__file__, eigenspace.__file__, rig.__file__)"
    where = _run([str(py), "-c", code], cwd=work, env=env).stdout.split()
    for f in where:
        assert Path(f).resolve().is_relative_to(venv.resolve()), f"{f} is not from the wheel"
        assert not Path(f).resolve().is_relative_to(ROOT), f

    version = _run([str(eigenservo), "--version"], cwd=work, env=env).stdout.strip()
    assert version == f"eigenservo {wheel.name.split('-')[1]}"

    _run([str(eigenservo), *"snapshot --scene pcb --q 0,0 --out s.png".split()], cwd=work, env=env)
    assert (work / "s.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    learn = [str(eigenservo), "learn", *LEARN_SMALL.split(), "--out", "m.npz", "--run-dir", "l"]
    _run(learn, cwd=work, env=env)
    assert (work / "m.npz").is_file()
    position = "position --model m.npz --trials 3 --seed 1 --workers 1 --quiet --json p.json"
    _run([str(eigenservo), *position.split(), "--run-dir", "p"], cwd=work, env=env)
    assert json.loads((work / "p.json").read_text())["trials"] == 3

    page = _serve_answers_http(eigenservo, cwd=work, env=env)
    assert "<html" in page.lower()

    # An install that lost an asset says so in one line (exit status 2), no traceback.
    urdf = Path(where[2]).parent / "data" / robot.URDF_ASSET
    urdf.unlink()
    snapshot = [str(eigenservo), "snapshot", "--scene", "pcb", "--out", "t.png"]
    r = subprocess.run(snapshot, cwd=work, env=env, capture_output=True, text=True, timeout=120)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, r.stderr
    assert len(lines) == 1 and "'robot/scara.urdf' is missing" in lines[0], r.stderr
