"""OpenCVCamera and ``track --camera``: a video of simulated frames tracked offline."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

import rig
from app.cli import main
from app.devices import DeviceError
from app.devices.fake_robot import FakeRobotServer
from app.devices.opencv_camera import CameraEnded, OpenCVCamera
from app.experiments.errors import ConfigError
from app.experiments.learning import learn, learn_config_for_scene, rig_config

FRAMES, FPS = 40, 30.0
FRAME_HW = (130, 170)  # the camera frame (rows, columns); the window sits inside it
CENTRE = (90, 60)  # the window's centre in the frame (x, y)


def _truth(k: int) -> np.ndarray:
    """The known motion: a 3 mm circle in x, y over the video (m)."""
    a = 2 * math.pi * k / FRAMES
    return np.array([0.003 * math.cos(a), 0.003 * math.sin(a)])


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    root = tmp_path_factory.mktemp("camera")
    config = learn_config_for_scene(
        "pcb", dofs=("x", "y"), half_range=(0.006, 0.006), grid=(9, 9), window_px=96, dims=10,
        threshold_images=10, workers=1,
    )  # fmt: skip
    model = root / "m.npz"
    learn(config, out=model)
    windows = []
    with rig.World(rig_config(config)) as world:
        for k in range(FRAMES):
            world.move_to(np.array([*_truth(k), 0.0, 0.0]), teleport=True)
            windows.append(world.window())
    videos = {}
    for name, fourcc in (("lossless.avi", "FFV1"), ("video.mp4", "mp4v")):
        path = root / name
        out = cv2.VideoWriter(
            str(path), cv2.VideoWriter.fourcc(*fourcc), FPS, (FRAME_HW[1], FRAME_HW[0])
        )
        assert out.isOpened()
        for win in windows:
            frame = np.full(FRAME_HW, 40, np.uint8)
            x0, y0 = CENTRE[0] - 48, CENTRE[1] - 48
            frame[y0 : y0 + 96, x0 : x0 + 96] = win
            out.write(cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR))
        out.release()
        videos[name] = path
    return {"root": root, "model": model, "windows": windows, **videos}


def test_opencv_camera_cuts_the_window_out_of_each_frame(setup: dict[str, object]) -> None:
    windows = setup["windows"]
    assert isinstance(windows, list)
    with OpenCVCamera(str(setup["lossless.avi"]), window_px=96, window_at_px=CENTRE) as cam:
        assert cam.fps == FPS and cam.is_file
        for k in range(FRAMES):
            f = cam.grab()
            np.testing.assert_array_equal(f.window, windows[k])  # FFV1 is lossless
            assert f.time_s == pytest.approx(k / FPS)
            assert f.full is not None and f.full.shape == (*FRAME_HW, 3)
        with pytest.raises(CameraEnded, match=f"ended after {FRAMES} frames"):
            cam.grab()
        assert issubclass(CameraEnded, DeviceError)
    with pytest.raises(ConfigError, match="does not fit"):
        OpenCVCamera(str(setup["lossless.avi"]), window_px=96, window_at_px=(20, 20)).grab()
    with pytest.raises(ConfigError, match="no such video file"):
        OpenCVCamera(str(setup["root"]) + "/missing.mp4", window_px=96)


@pytest.mark.parametrize(("video", "tol_mm"), [("lossless.avi", 0.25), ("video.mp4", 0.5)])
def test_track_camera_recovers_the_known_motion(
    setup: dict[str, object], video: str, tol_mm: float, tmp_path: Path
) -> None:
    out = tmp_path / "track.json"
    argv = ["track", "--model", str(setup["model"]), "--camera", str(setup[video]),
            "--window-at", f"{CENTRE[0]},{CENTRE[1]}", "--json", str(out),
            "--run-dir", str(tmp_path / "run")]  # fmt: skip
    assert main(argv) == 0
    data = json.loads(out.read_text())
    assert data["frames"] == FRAMES and data["stop_reason"] is None and data["robot"] is None
    assert data["lost_frames"] == 0 and data["source_fps"] == FPS
    err = [
        np.hypot(r["q"]["x_mm"] - 1e3 * _truth(k)[0], r["q"]["y_mm"] - 1e3 * _truth(k)[1])
        for k, r in enumerate(data["results"])
    ]
    assert max(err) < tol_mm, max(err)
    if video == "lossless.avi":  # the frames are the rendered windows: the model's own estimates
        import eigenspace

        model = eigenspace.load(setup["model"])  # type: ignore[arg-type]
        windows = setup["windows"]
        assert isinstance(windows, list)
        for r, win in zip(data["results"], windows, strict=True):
            q = model.locate(win).q * 1e3
            np.testing.assert_allclose([r["q"]["x_mm"], r["q"]["y_mm"]], q, rtol=0, atol=1e-9)
    assert [r["time_s"] for r in data["results"]] == pytest.approx([k / FPS for k in range(FRAMES)])
    assert json.loads((tmp_path / "run" / "results.json").read_text()) == data


def test_track_camera_commands_the_robot(setup: dict[str, object], tmp_path: Path) -> None:
    out = tmp_path / "track.json"
    with FakeRobotServer({"x_mm": 20.0, "y_mm": 20.0}) as server:
        argv = ["track", "--model", str(setup["model"]), "--camera", str(setup["lossless.avi"]),
                "--window-at", f"{CENTRE[0]},{CENTRE[1]}", "--robot-at", server.address,
                "--gain", "0.5", "--frames", "12", "--json", str(out),
                "--run-dir", str(tmp_path / "run")]  # fmt: skip
        assert main(argv) == 0
        targets = [r["q"] for r in server.requests if r["op"] == "target"]
    data = json.loads(out.read_text())
    assert data["frames"] == 12 and len(targets) == 12
    # each reference is the robot's reading minus half the estimate (a proportional servo)
    hand = np.zeros(2)
    for r, t in zip(data["results"], targets, strict=True):
        est = np.array([r["q"]["x_mm"], r["q"]["y_mm"]])
        hand = hand - 0.5 * est
        np.testing.assert_allclose([t["x_mm"], t["y_mm"]], hand, atol=1e-9)
        assert r["target"] == pytest.approx({**t, "z_mm": 0.0, "theta_deg": 0.0})


def test_a_robot_that_disconnects_stops_the_run_and_keeps_it(
    setup: dict[str, object], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    # hello, where (the robot's DOFs), then (where, target) per frame: the 8th
    # request, frame 2's target, finds the connection closed
    with FakeRobotServer({"x_mm": 20.0, "y_mm": 20.0}, disconnect_after=7) as server:
        argv = ["track", "--model", str(setup["model"]), "--camera", str(setup["lossless.avi"]),
                "--window-at", f"{CENTRE[0]},{CENTRE[1]}", "--robot-at", server.address,
                "--run-dir", str(run)]  # fmt: skip
        capsys.readouterr()
        assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "closed the connection" in err, err
    data = json.loads((run / "results.json").read_text())
    assert data["frames"] == 3 and "stopped at frame 2" in data["stop_reason"]
    assert [r["frame"] for r in data["results"]] == [0, 1, 2]
    assert "target" in data["results"][1] and "target" not in data["results"][2]
    assert (run / "config.json").is_file() and (run / "model.npz").is_file()


@pytest.mark.parametrize(
    ("extra", "expect"),
    [
        (["--camera", "/no/such/video.mp4"], "no such video file"),
        (["--camera", "TEXT"], "OpenCV cannot open it"),
        (["--camera", "99"], "OpenCV cannot open it"),
        (["--camera", "VIDEO", "--window-at", "10,10"], "does not fit"),
        (["--robot-at", "tcp://127.0.0.1:9"], "only with --camera"),
        (["--camera", "VIDEO", "--kp", "2"], "--kp"),
        (["--camera", "VIDEO", "--robot-at", "127.0.0.1:9"], "tcp://HOST:PORT"),
        (["--camera", "VIDEO", "--gain", "2"], "gain"),
    ],
)
# capfd, not capsys: OpenCV and FFmpeg write their warnings to the stderr file descriptor
def test_bad_camera_input(
    setup: dict[str, object], extra: list[str], expect: str, tmp_path: Path,
    capfd: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    (tmp_path / "text.mp4").write_text("not a video\n")
    files = {"VIDEO": str(setup["lossless.avi"]), "TEXT": str(tmp_path / "text.mp4")}
    extra = [files.get(a, a) for a in extra]
    capfd.readouterr()
    run = tmp_path / "run"
    argv = ["track", "--model", str(setup["model"]), *extra, "--run-dir", str(run)]
    assert main(argv) == 2
    err = capfd.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and expect in err and "Traceback" not in err, err
    assert not run.exists()


class _CountingCapture:
    """A stand-in for ``cv2.VideoCapture`` of a live source: frame k is filled with k."""

    def __init__(self, source: object) -> None:
        self.k = 0

    def isOpened(self) -> bool:  # OpenCV's name
        return True

    def get(self, prop: int) -> float:
        return {cv2.CAP_PROP_FRAME_WIDTH: 40.0, cv2.CAP_PROP_FRAME_HEIGHT: 30.0}.get(prop, 0.0)

    def grab(self) -> bool:
        self.k += 1
        return True

    def read(self) -> tuple[bool, np.ndarray]:
        self.k += 1
        return True, np.full((30, 40, 3), self.k - 1, np.uint8)

    def release(self) -> None:
        pass


def test_window_of_a_live_camera_drops_the_buffered_frames(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """After a robot's move the window must be a frame taken after it, not one buffered before."""
    monkeypatch.setattr(cv2, "VideoCapture", _CountingCapture)
    with OpenCVCamera("rtsp://camera.local/stream", window_px=8) as cam:
        assert cam.flush_frames == 4
        assert int(cam.window()[0, 0]) == 4  # frames 0-3 dropped
        assert int(cam.grab().window[0, 0]) == 5  # a stream of frames: the next one
        assert int(cam.window()[0, 0]) == 10
    with OpenCVCamera("rtsp://camera.local/stream", window_px=8, flush_frames=0) as cam:
        assert int(cam.window()[0, 0]) == 0
