"""Control laws for visual tracking (the paper's Fig. 4 position controller).

Each law receives, once per camera frame, the *measured* desired pose
``z = (x, y, theta)`` (m, m, rad) from an image captured at time ``t_s`` —
already delayed by the vision processing — together with the hand's pose at
capture, and returns the reference ``q_r`` for the low-level joint controller
at the current time.  The paper's own law is "a simple interpolation /
prediction scheme"; we provide:

* :class:`PID` — feedback on the measured pose error e = z - h (no model of
  the motion), so a moving target leaves a lag of about v x (delay + joint lag)
  unless the integral term removes it.
* :class:`AlphaBeta` — constant-velocity alpha-beta filter on z, and the
  reference is the prediction to now (+ ``lead_s``), which removes the lag.
* :class:`Kalman` — the same constant-velocity model with a steady Kalman gain
  recomputed per step (white-acceleration process noise).

All laws are deterministic and pure numpy so they can be unit-tested on
synthetic signals.  Their theta errors and residuals are wrapped
(:func:`pose_difference`): a yaw read from the joints wraps at +-180 deg
while the turntable keeps turning.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from rig.frames import angle_difference_rad

from .config import TrackConfig

__all__ = ["PID", "AlphaBeta", "ControlLaw", "Kalman", "make_controller", "pose_difference"]


def pose_difference(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """``a - b`` for poses (x [m], y [m], theta [rad]) of shape (3,) or (N, 3), theta wrapped.

    The theta component is :func:`rig.frames.angle_difference_rad`, in [-pi, pi).
    """
    d = np.asarray(a, float) - np.asarray(b, float)
    d[..., 2] = angle_difference_rad(np.asarray(a, float)[..., 2], np.asarray(b, float)[..., 2])
    return d


class ControlLaw:
    """Base class: ``update(t_s, z, hand, t_now_s) -> reference``."""

    def reset(self, q0: np.ndarray) -> None:
        """Start from reference ``q0`` (3,) with no measurements."""
        raise NotImplementedError

    def update(self, t_s: float, z: np.ndarray, hand: np.ndarray, t_now_s: float) -> np.ndarray:
        """Take the measurement ``z`` (3,) captured at ``t_s`` and return the reference.

        Parameters
        ----------
        t_s : float
            Capture time of the image the measurement came from [s].
        z : ndarray of shape (3,)
            Measured desired pose (x [m], y [m], theta [rad]).
        hand : ndarray of shape (3,)
            The hand's pose at capture (the robot's own joint readings).
        t_now_s : float
            Time the reference will be applied [s] (>= ``t_s``).

        Returns
        -------
        ndarray of shape (3,)
            Reference pose for the joint controller.
        """
        raise NotImplementedError

    def hold(self, t_now_s: float) -> np.ndarray:
        """Reference while the object is lost: stay where the last reference was."""
        raise NotImplementedError


@dataclass
class PID(ControlLaw):
    """PID on the measured pose error e_k = z_k - h_k, per frame.

    ``q_r = h_k + kp e_k + ki sum_j e_j + kd (e_k - e_{k-1})``; ``kp = 1``,
    ``ki = kd = 0`` means "go to where the object was seen".
    """

    kp: float = 1.0
    ki: float = 0.0
    kd: float = 0.0
    _integral: np.ndarray = field(default_factory=lambda: np.zeros(3))
    _last_e: np.ndarray | None = None
    _last_ref: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def reset(self, q0: np.ndarray) -> None:
        self._integral = np.zeros(3)
        self._last_e = None
        self._last_ref = np.asarray(q0, float).copy()

    def update(self, t_s: float, z: np.ndarray, hand: np.ndarray, t_now_s: float) -> np.ndarray:
        e = pose_difference(z, hand)
        self._integral = self._integral + e
        de = np.zeros(3) if self._last_e is None else e - self._last_e
        self._last_e = e
        self._last_ref = (
            np.asarray(hand, float) + self.kp * e + self.ki * self._integral + self.kd * de
        )
        return self._last_ref.copy()

    def hold(self, t_now_s: float) -> np.ndarray:
        return self._last_ref.copy()


@dataclass
class _ConstantVelocity(ControlLaw):
    """Shared state of the predictive laws: position and velocity estimates of z."""

    lead_s: float = 0.0
    _x: np.ndarray | None = None
    _v: np.ndarray = field(default_factory=lambda: np.zeros(3))
    _t: float = 0.0
    _last_ref: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def reset(self, q0: np.ndarray) -> None:
        self._x = None
        self._v = np.zeros(3)
        self._t = 0.0
        self._last_ref = np.asarray(q0, float).copy()

    def _correct(self, dt: float, residual: np.ndarray) -> None:
        raise NotImplementedError

    def update(self, t_s: float, z: np.ndarray, hand: np.ndarray, t_now_s: float) -> np.ndarray:
        z = np.asarray(z, float)
        if self._x is None:
            self._x, self._t = z.copy(), t_s
        else:
            dt = t_s - self._t
            if dt <= 0:
                raise ValueError(f"measurements must come in time order (dt = {dt} s)")
            self._x = self._x + self._v * dt  # predict
            self._correct(dt, pose_difference(z, self._x))
            self._t = t_s
        # predict from the capture time to when the reference acts (removes the lag)
        self._last_ref = self._x + self._v * (t_now_s - t_s + self.lead_s)
        return self._last_ref.copy()

    def hold(self, t_now_s: float) -> np.ndarray:
        return self._last_ref.copy()

    @property
    def velocity(self) -> np.ndarray:
        """Current velocity estimate (3,) [m/s, m/s, rad/s]."""
        return self._v.copy()


@dataclass
class AlphaBeta(_ConstantVelocity):
    """alpha-beta tracker: x += alpha r, v += beta r / dt (r = z - predicted z)."""

    alpha: float = 0.7
    beta: float = 0.3

    def _correct(self, dt: float, residual: np.ndarray) -> None:
        assert self._x is not None
        self._x = self._x + self.alpha * residual
        self._v = self._v + (self.beta / dt) * residual


@dataclass
class Kalman(_ConstantVelocity):
    """Constant-velocity Kalman filter per axis (white-acceleration noise ``q``).

    State (x, v) with F = [[1, dt], [0, 1]], Q = q [[dt^3/3, dt^2/2],
    [dt^2/2, dt]], measurement H = [1, 0] with variance ``r``.
    """

    q: float = 3e-5  # TrackConfig's defaults (why: TrackConfig.process_noise)
    r: float = 1e-8
    _p: np.ndarray = field(default_factory=lambda: np.array([[1e-4, 0.0], [0.0, 1e-2]]))

    def reset(self, q0: np.ndarray) -> None:
        super().reset(q0)
        self._p = np.array([[self.r, 0.0], [0.0, 1e-2]])

    def _correct(self, dt: float, residual: np.ndarray) -> None:
        assert self._x is not None
        f = np.array([[1.0, dt], [0.0, 1.0]])
        qm = self.q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
        p = f @ self._p @ f.T + qm
        s = p[0, 0] + self.r
        k = p[:, 0] / s  # (2,) gain for (x, v)
        self._x = self._x + k[0] * residual
        self._v = self._v + k[1] * residual
        self._p = p - np.outer(k, p[0, :])


def make_controller(config: TrackConfig) -> ControlLaw:
    """The control law selected by ``config.controller``, with its gains."""
    if config.controller == "pid":
        return PID(kp=config.kp, ki=config.ki, kd=config.kd)
    if config.controller == "alpha_beta":
        return AlphaBeta(lead_s=config.lead_s, alpha=config.alpha, beta=config.beta)
    return Kalman(lead_s=config.lead_s, q=config.process_noise, r=config.measurement_noise_m**2)
