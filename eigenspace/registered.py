"""A window that follows the object: affine registration before the projection.

The paper's window is fixed in the image.  Over a 6-DOF box that is a poor
compromise: on the six-axis arm (+-5 mm, +-3 deg tilts, +-5 deg roll, a 256 px
window at 120 mm) the view shifts by up to 47 px, scales by 4 % and turns by
5 deg, and a manifold through 8192 poses (4.5 per axis) spends its
interpolation on those large motions, while what tells x from ry (and y from
rx) is the perspective change left when the shift cancels: a keystone of about
1.4 px at the window's edge across the box.  The single-shot estimate then
missed along those diagonals by about the box's own spread.

A registered model renders a larger image (the window plus a margin), finds
the affine warp that best maps a reference window (the learning image at
q = 0) onto it (:class:`eigenspace.registration.Registrar`), and projects the
window resampled through that warp: shift, scale and turn are removed and
the eigenspace sees the perspective alone.  The warp is not thrown away: its
ten parameters (the displacements of the window's corners and centre [px]),
weighted by :attr:`Registration.weight`, are appended to the K eigenspace
coordinates, and the manifold f(q) is learned and searched over those K + 10
features.  The warp carries the strong directions (the shift and the
similarity: x + ry, y - rx, z, rz), the registered appearance the weak ones.

Held-out renders of the arm's coarse box (200, uniform, seed 7; 4096 Sobol
poses, K = 40, a 4 px prefilter, mean error of translation / rotation; the
images registered by OpenCV's matchTemplate and findTransformECC, which the
registrar here agrees with to 0.002 px):

===============================================  ================
fixed window                                      4.65 mm, 1.95 deg
window registered by its shift, appearance only   1.61 mm, 0.29 deg
registered by its shift, + the shift (w = 0.01)   0.83 mm, 0.40 deg
registered affinely, + its parameters (w = 0.01)  0.15 mm, 0.071 deg
the affine parameters alone                       0.83 mm, 0.39 deg
===============================================  ================

The weight matters little (0.003: 0.16 mm, 0.075 deg; 0.03 close to 0.01); a
weaker (2 px) or stronger (6 px) prefilter is worse (1.1 and 1.5 mm with the
shift alone).  The model is scattered only (``fit(poses=...)``), and the
poses must include q = 0, whose image gives the reference.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import EigenspaceError, ImageError
from .normalize import as_image_stack
from .registration import Registrar, RegistrationError

__all__ = [
    "RegisteredProjector", "Registration", "lost_views", "register_images", "with_registration",
]  # fmt: skip

#: Parameters of the warp appended to the eigenspace point (four corners and the centre).
N_PARAMETERS = 10
#: The warp's parameters [px] of a view the registration loses: beyond any margin.
LOST_PX = 1e3


@dataclass(frozen=True)
class Registration:
    """How a registered model finds its window (see the module docstring).

    Attributes
    ----------
    window_px : int
        Side of the window the eigenspace is learned on; the images are larger
        (the window plus a margin on each side that holds the object's motion).
    weight : float
        Weight of the warp's parameters [per px] beside the eigenspace
        coordinates (unit-energy units, the coefficients' spread is ~0.01-0.1).
    sigma_px : float or None
        The Gaussian blur of the registration (None: the prefilter's, else 2 px).
    search_px : int or None
        The largest shift the coarse search tries (None: the whole margin).
    """

    window_px: int
    weight: float = 0.01
    sigma_px: float | None = None
    search_px: int | None = None

    def __post_init__(self) -> None:
        if int(self.window_px) != self.window_px or self.window_px < 8:
            raise EigenspaceError(f"registration window_px must be an integer >= 8, got {self.window_px!r}")
        if not (math.isfinite(self.weight) and self.weight > 0):
            raise EigenspaceError(f"registration weight must be > 0, got {self.weight!r}")
        if self.sigma_px is not None and not (math.isfinite(self.sigma_px) and self.sigma_px > 0):
            raise EigenspaceError(f"registration sigma_px must be > 0, got {self.sigma_px!r}")

    def to_dict(self) -> dict[str, Any]:
        return {"window_px": int(self.window_px), "weight": float(self.weight),
                "sigma_px": self.sigma_px, "search_px": self.search_px}  # fmt: skip

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Registration:
        try:
            return cls(int(d["window_px"]), float(d["weight"]),
                       None if d.get("sigma_px") is None else float(d["sigma_px"]),
                       None if d.get("search_px") is None else int(d["search_px"]))  # fmt: skip
        except (KeyError, TypeError, ValueError) as exc:
            raise EigenspaceError(f"bad registration {dict(d)!r}: {exc}") from None


def lost_views(model: Any, distances: np.ndarray) -> np.ndarray:
    """Indices of the views whose d (eq. 15) says the registration lost them.

    A lost view's point carries ``LOST_PX`` x weight in each of the warp's coordinates,
    and its d is at least about that; half of it lies far above any d of a view the
    model sees (the arm's: 0.003 held out, 0.05 on its box's faces, against 10).  None
    for a model without a registration.
    """
    reg = getattr(model, "registration", None)
    if reg is None:
        return np.zeros(0, dtype=int)
    return np.flatnonzero(np.asarray(distances) > 0.5 * LOST_PX * reg.weight)


def registrar_for(
    registration: Registration, reference: np.ndarray, outer_shape: tuple[int, int],
    prefilter_sigma: float | None,
) -> Registrar:  # fmt: skip
    """The :class:`Registrar` of a registered model (its blur: the registration's, the
    prefilter's, else 2 px)."""
    sigma = registration.sigma_px or prefilter_sigma or 2.0
    return Registrar(reference, outer_shape, sigma_px=float(sigma), search_px=registration.search_px)


def reference_of(images: np.ndarray, poses: np.ndarray, window_px: int) -> np.ndarray:
    """The centred (window_px, window_px) crop of the image at q = 0, float64.

    Raises ImageError when the images are not larger than the window by the same
    margin on both sides, EigenspaceError when no pose is q = 0.
    """
    h, w = images.shape[1:]
    if h <= window_px or w <= window_px:
        raise ImageError(
            f"registered learning needs images larger than the {window_px} px window, got {h} x {w}"
        )
    if (h - window_px) % 2 or (w - window_px) % 2:
        raise ImageError(
            f"registered learning needs the same margin on both sides of the {window_px} px "
            f"window: {h} x {w} images leave an odd one"
        )
    zero = np.flatnonzero(np.all(poses == 0.0, axis=1))
    if zero.size == 0:
        raise EigenspaceError("a registered model needs the desired pose q = 0 among the poses")
    oy, ox = (h - window_px) // 2, (w - window_px) // 2
    return np.asarray(images[zero[0], oy : oy + window_px, ox : ox + window_px], dtype=np.float64)


def register_images(registrar: Registrar, images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each image's window through its warp (M, h, w) float32 (a large set's memory) and
    the warp's parameters (M, 10)."""
    h, w = registrar.window_shape
    windows = np.empty((images.shape[0], h, w), dtype=np.float32)
    params = np.empty((images.shape[0], N_PARAMETERS))
    for i, image in enumerate(images):
        try:
            warp, windows[i] = registrar.register(image)
        except RegistrationError as exc:
            raise RegistrationError(
                f"learning image {i} cannot be registered ({exc}): the object may leave the "
                "margin over the box; learn with a larger margin or a smaller box"
            ) from None
        params[i] = registrar.parameters(warp)
    return windows, params


def with_registration(
    projector: Any,
    registration: Mapping[str, Any] | None,
    reference: np.ndarray | None,
    *,
    scattered: bool,
    image_shape: tuple[int, int],
    prefilter: Any,
    points: np.ndarray,
) -> tuple[Registration | None, np.ndarray | None, Any, int]:
    """A model's registration fields, checked: (registration, reference, projector, the
    length of its points), the projector wrapped in a :class:`RegisteredProjector`."""
    dims = int(projector.dims)
    if registration is None:
        if reference is not None:
            raise EigenspaceError("a reference window needs a registration")
        return None, None, projector, dims
    if not scattered or reference is None:
        raise EigenspaceError("a registered model is scattered and has a reference window")
    reg = Registration.from_dict(registration)
    ref = np.asarray(reference, dtype=np.float64)
    ref.setflags(write=False)
    if ref.shape != tuple(image_shape):
        raise EigenspaceError(
            f"the reference window must be the model's window {tuple(image_shape)}, got {ref.shape}"
        )
    outer = tuple(int(v) for v in registration.get("outer_shape", ()))
    if len(outer) != 2:
        raise EigenspaceError("a registration needs the outer image shape (outer_shape)")
    if points.shape[1] != dims + N_PARAMETERS:
        raise EigenspaceError(
            f"a registered model's points have K + {N_PARAMETERS} = {dims + N_PARAMETERS} "
            f"coordinates, got {points.shape[1]}"
        )
    sigma = None if prefilter is None else getattr(prefilter, "sigma_px", None)
    registrar = registrar_for(reg, ref, (outer[0], outer[1]), sigma)
    return reg, ref, RegisteredProjector(projector, registrar, reg.weight), dims + N_PARAMETERS


class RegisteredProjector:
    """A model's projection with the registration first: f = [E (i_hat - c), w * p].

    Wraps the window's :class:`~eigenspace.projection.Projector`; what it does not
    define (its eigenvectors, mean, prefilter, ``image_shape`` of the window) is the
    inner projector's.  ``dims`` is the feature dimension K + 10.
    """

    def __init__(self, inner: Any, registrar: Registrar, weight: float) -> None:
        self.inner = inner
        self.registrar = registrar
        self.weight = float(weight)
        self.dims = int(inner.dims) + N_PARAMETERS

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def _window(self, image: Any) -> tuple[np.ndarray, np.ndarray]:
        img = np.asarray(image)
        if img.shape != self.registrar.outer_shape:
            raise ImageError(
                f"a registered model takes images of {self.registrar.outer_shape[0]} x "
                f"{self.registrar.outer_shape[1]} px (its window plus the margin), got shape {img.shape}"
            )
        try:
            warp, window = self.registrar.register(img)
        except RegistrationError:
            # a view the registration loses (the object beyond the margin, no contrast) is
            # out of range: the window where the object is at q = 0, and the warp's
            # parameters far from every learned one, so that d calls it so
            h, w = self.registrar.window_shape
            oy, ox = (img.shape[0] - h) // 2, (img.shape[1] - w) // 2
            window = np.asarray(img[oy : oy + h, ox : ox + w], dtype=np.float64)
            return window, np.full(N_PARAMETERS, LOST_PX)
        return window, self.registrar.parameters(warp)

    def project(self, image: Any, precision: Any) -> tuple[np.ndarray, float]:
        window, p = self._window(image)
        f, mean_product = self.inner.project(window, precision)
        return np.concatenate([f, self.weight * p]), mean_product

    def project_many(self, images: Any) -> tuple[np.ndarray, np.ndarray]:
        stack = as_image_stack(images, self.registrar.outer_shape)
        out = [self.project(im, "float64") for im in stack]
        return np.array([f for f, _ in out]), np.array([c for _, c in out])

    def feature_residual(self, f: np.ndarray, mean_product: float) -> float:
        return float(self.inner.feature_residual(f[: self.inner.dims], mean_product))

    def reconstruct(self, image_or_point: Any) -> np.ndarray:
        arr = np.asarray(image_or_point)
        if arr.ndim == 1 and arr.shape[0] == self.dims:
            return np.asarray(self.inner.reconstruct(arr[: self.inner.dims]))
        window, _ = self._window(arr)
        return np.asarray(self.inner.reconstruct(window))
