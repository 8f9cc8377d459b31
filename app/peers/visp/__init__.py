"""ViSP's photometric visual servoing (``vpFeatureLuminance``) as a peer, through a compiled helper.

The helper (``visp_luminance.cpp`` beside this file) is built on first use
with the system C++ compiler against the ``libvisp-dev`` of the machine
(``pkg-config visp``), cached under ``~/.cache/eigenservo/visp/`` by a hash
of its source and flags, and run as a filter process: the desired image, the
depth, the intrinsics and the robot's camera Jacobian go in once, then each
current image in gives the commanded move out (the protocol is in the C++
file).  Without ViSP, :func:`build_helper` raises :class:`ViSPUnavailable`
saying what is missing.

ViSP 3.5's luminance feature takes one depth Z for the whole image; the peer
gives it the median of the simulator's true depth over the pixels it uses.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from app.peers.base import Estimate, MoveFn
from app.peers.photometric6 import WindowIntrinsics, servo_loop

__all__ = ["SOURCE", "ViSPLuminanceServo", "ViSPUnavailable", "build_helper"]

SOURCE = Path(__file__).with_name("visp_luminance.cpp")
_BUILD_TIMEOUT_S = 600.0


class ViSPUnavailable(RuntimeError):
    """The ViSP helper cannot be built here (the message says why and what to install)."""


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "eigenservo" / "visp"


def _pkg_config_flags() -> tuple[str, list[str]]:
    if shutil.which("pkg-config") is None:
        raise ViSPUnavailable(
            "pkg-config is not installed, so ViSP cannot be found (apt-get install pkg-config libvisp-dev)"
        )
    r = subprocess.run(["pkg-config", "--modversion", "visp"], capture_output=True, text=True)
    if r.returncode != 0:
        raise ViSPUnavailable(
            "libvisp-dev is not installed (pkg-config finds no 'visp'); "
            "apt-get install libvisp-dev to add the ViSP peer"
        )
    flags = subprocess.run(
        ["pkg-config", "--cflags", "--libs", "visp"], capture_output=True, text=True, check=True
    ).stdout.split()
    return r.stdout.strip(), flags


def build_helper(*, cache_dir: str | os.PathLike[str] | None = None) -> Path:
    """The helper executable, compiled if needed; raises :class:`ViSPUnavailable` if it cannot be.

    Returns
    -------
    Path of the executable (cached by a hash of the source, the compiler and the flags).
    """
    compiler = os.environ.get("CXX") or shutil.which("c++") or shutil.which("g++")
    if compiler is None:
        raise ViSPUnavailable("no C++ compiler (c++ or g++) on PATH: apt-get install g++")
    version, flags = _pkg_config_flags()
    key = hashlib.sha256(
        "\0".join([SOURCE.read_text(), compiler, version, *flags]).encode()
    ).hexdigest()[:16]
    out_dir = Path(cache_dir) if cache_dir is not None else _cache_dir()
    exe = out_dir / f"visp_luminance-{key}"
    if exe.exists():
        return exe
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = exe.with_name(exe.name + f".{os.getpid()}.tmp")
    cmd = [compiler, "-O2", "-std=c++17", str(SOURCE), "-o", str(tmp), *flags]
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=_BUILD_TIMEOUT_S)
    except subprocess.TimeoutExpired as exc:
        raise ViSPUnavailable(
            f"compiling the ViSP helper took over {_BUILD_TIMEOUT_S:.0f} s"
        ) from exc
    if r.returncode != 0:
        tail = " | ".join(r.stderr.strip().splitlines()[-3:])
        raise ViSPUnavailable(f"the ViSP helper did not compile against ViSP {version}: {tail}")
    os.replace(tmp, exe)  # atomic: a concurrent build finds a whole file or none
    return exe


class ViSPLuminanceServo:
    """ViSP's luminance feature and Levenberg-Marquardt law behind the closed-loop interface.

    The same parameters as :class:`app.peers.photometric6.LuminanceServo`
    (fixed ``mu``, as ViSP's example law); ``depth`` is reduced to its median
    over the pixels inside ``border`` (ViSP 3.5 takes one Z).  The helper
    process lives until :meth:`close` (use as a context manager).

    Raises
    ------
    ViSPUnavailable
        When the helper cannot be built or started.
    """

    name = "visp"

    def __init__(
        self,
        desired: np.ndarray,
        depth: np.ndarray | float,
        intrinsics: WindowIntrinsics,
        jacobian: np.ndarray,
        *,
        dofs: Sequence[str],
        gain: float = 1.0,
        mu: float = 0.01,
        border: int = 10,
        max_moves: int = 10,
        step_tol: Sequence[float] | np.ndarray,
        executable: str | os.PathLike[str] | None = None,
    ) -> None:
        self.dofs = tuple(dofs)
        m = len(self.dofs)
        img = np.asarray(desired)
        if img.ndim != 2 or img.dtype != np.uint8:
            raise ValueError(
                f"the ViSP peer takes (H, W) uint8 images, got {img.dtype} {img.shape}"
            )
        J = np.ascontiguousarray(jacobian, dtype=np.float64)
        if J.shape != (6, m) or not np.all(np.isfinite(J)):
            raise ValueError(f"jacobian must be a finite (6, {m}) array, got shape {J.shape}")
        h, w = img.shape
        if border < 3 or 2 * border >= min(h, w):
            raise ValueError(
                f"border must be >= 3 px and leave pixels inside {h} x {w}, got {border}"
            )
        d = np.broadcast_to(np.asarray(depth, dtype=np.float64), img.shape)
        z = float(np.median(d[border : h - border, border : w - border]))
        if not (np.isfinite(z) and z > 0):
            raise ValueError(f"depth must be positive, got median {z}")
        self.depth_m = z
        self.shape = (h, w)
        self.max_moves = max_moves
        self.step_tol = np.asarray(step_tol, dtype=np.float64).reshape(m)
        exe = Path(executable) if executable is not None else build_helper()
        # ViSP puts pixel (i, j) at image coordinates (j, i); ours has its centre at (j + .5, i + .5)
        header = (
            f"eigenservo-visp-luminance 1 {h} {w} {m} {border} {intrinsics.fx!r} {intrinsics.fy!r} "
            f"{intrinsics.cx - 0.5!r} {intrinsics.cy - 0.5!r} {z!r} {float(gain)!r} {float(mu)!r}\n"
        )
        try:
            self._proc = subprocess.Popen(
                [str(exe)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE
            )
        except OSError as exc:
            raise ViSPUnavailable(f"cannot start the ViSP helper {exe}: {exc}") from exc
        assert self._proc.stdin is not None and self._proc.stdout is not None
        self._proc.stdin.write(header.encode())
        self._proc.stdin.write(np.ascontiguousarray(img).tobytes())
        self._proc.stdin.write(J.tobytes())
        self._proc.stdin.flush()
        reply = self._proc.stdout.readline().decode().split()
        if len(reply) != 2 or reply[0] != "ready":
            raise ViSPUnavailable(f"the ViSP helper did not start: {self._stderr()}")
        self.pixels = int(reply[1])

    def _stderr(self) -> str:
        self.close()
        err = self._proc.stderr.read().decode().strip() if self._proc.stderr else ""
        return err or f"exit status {self._proc.returncode}"

    def step(self, image: np.ndarray) -> np.ndarray:
        """The commanded move dq (m,) for the current image (H, W) uint8, from ViSP."""
        img = np.asarray(image)
        if img.shape != self.shape or img.dtype != np.uint8:
            raise ValueError(f"expected a {self.shape} uint8 image, got {img.dtype} {img.shape}")
        assert self._proc.stdin is not None and self._proc.stdout is not None
        try:
            self._proc.stdin.write(np.ascontiguousarray(img).tobytes())
            self._proc.stdin.flush()
        except BrokenPipeError as exc:
            raise RuntimeError(f"the ViSP helper died: {self._stderr()}") from exc
        vals = self._proc.stdout.readline().split()
        if len(vals) != len(self.dofs):
            raise RuntimeError(f"the ViSP helper died: {self._stderr()}")
        return np.array([float(v) for v in vals])

    def servo(self, image: np.ndarray, move: MoveFn) -> Estimate:
        """Servo to the desired image; see :func:`app.peers.photometric6.servo_loop`."""
        return servo_loop(self.step, image, move, max_moves=self.max_moves, step_tol=self.step_tol)

    def close(self) -> None:
        """End the helper process (idempotent)."""
        if self._proc.poll() is None:
            if self._proc.stdin is not None:
                self._proc.stdin.close()
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()

    def __enter__(self) -> ViSPLuminanceServo:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
