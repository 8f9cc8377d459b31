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

Binned (:attr:`Registration.subsample`).  Under a blur of 4 px the image holds
nothing a grid of every other pixel loses, so the registration runs on the
image binned by 2, and the window is the registration's own blurred image
sampled at the warp on that grid: a 384 px image and a 256 px window become
192 and 128 px, a quarter of the pixels to register and to project, and the
window's blur costs nothing more.  On 2048 renders of the arm's box (200
held-out at seed 7, K = 40, the same images; mean |error| x, y, z [mm], rx,
ry, rz [deg]) binned 0.096, 0.100, 0.015, 0.047, 0.044, 0.0065, unbinned 0.103,
0.102, 0.012, 0.048, 0.049, 0.0047; the fit 9 s against 39; the locate (one
thread) 2-3 ms against 11 when the same image is located twice in a row, and
4.2 ms against 10.8 right after a render (``bench dof-timing --model``).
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
    "RegisteredProjector", "RegisteredView", "Registration", "WindowFinder", "bin_image",
    "lost_views", "register_images", "registered_view", "with_registration",
]  # fmt: skip

#: Parameters of the warp appended to the eigenspace point (four corners and the centre).
N_PARAMETERS = 10
#: The warp's parameters [px] of a view the registration loses: beyond any margin.
LOST_PX = 1e3
#: Least blur [px] under which a registration is binned by 2 on its own
#: (``Registration.subsample``): a Gaussian of sigma keeps exp(-2 pi^2 sigma^2 f^2) of
#: the amplitude at frequency f, at the binned grid's Nyquist f = 1/4 1.5e-5 for 3 px
#: (7e-3 for 2 px).
SUBSAMPLE_MIN_SIGMA_PX = 3.0
#: The fine alignment stops when a step moves no corner by this much [px of the image
#: given]: half the corners' noise (~0.02 px, eigenspace.registration).  On 2248
#: renders of the six-axis arm's box binned by 2 the warp's parameters stay within
#: 1.2e-3 px of those at the Registrar's 1e-3 (binned) px, with 6.7 Gauss-Newton steps
#: on the mean against 7.8.
FINE_TOL_PX = 0.01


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
        The largest shift [px] the coarse search tries (None: the whole margin).
    subsample : int or None
        The registration and the window work on the image binned by this factor
        (the means of its s x s blocks), and the window the eigenspace sees is the
        image blurred by ``sigma_px`` and sampled at the warp on the binned grid,
        instead of the raw image resampled and then prefiltered (the model's own
        prefilter is then none).  Under a blur of 3 px or more the binned grid
        loses nothing of the blurred image (see :data:`SUBSAMPLE_MIN_SIGMA_PX`) and
        costs a quarter.  None: 2 when the blur is at least that and the window
        and the margin divide by 2, else 1 (fixed when the model is learned; a
        model file without the field was learned at 1).
    """

    window_px: int
    weight: float = 0.01
    sigma_px: float | None = None
    search_px: int | None = None
    subsample: int | None = None

    def __post_init__(self) -> None:
        if int(self.window_px) != self.window_px or self.window_px < 8:
            raise EigenspaceError(f"registration window_px must be an integer >= 8, got {self.window_px!r}")
        if not (math.isfinite(self.weight) and self.weight > 0):
            raise EigenspaceError(f"registration weight must be > 0, got {self.weight!r}")
        if self.sigma_px is not None and not (math.isfinite(self.sigma_px) and self.sigma_px > 0):
            raise EigenspaceError(f"registration sigma_px must be > 0, got {self.sigma_px!r}")
        if self.subsample is not None and (
            int(self.subsample) != self.subsample or not 1 <= self.subsample <= 4
        ):
            raise EigenspaceError(
                f"registration subsample must be an integer in 1..4, got {self.subsample!r}"
            )

    def resolved(self, prefilter_sigma: float | None, outer_shape: tuple[int, int]) -> Registration:
        """This registration with its blur and its subsampling fixed for images of
        ``outer_shape`` (the blur: the registration's, the prefilter's, else 2 px).

        Raises ImageError when an explicit ``subsample`` does not divide the window and
        the margin.
        """
        sigma = float(self.sigma_px or prefilter_sigma or 2.0)
        margin = (outer_shape[0] - self.window_px, outer_shape[1] - self.window_px)
        sizes = (self.window_px, margin[0] // 2, margin[1] // 2, *margin)

        def divides(k: int) -> bool:
            return all(v % k == 0 for v in sizes)

        sub = self.subsample
        if sub is None:
            sub = 2 if sigma >= SUBSAMPLE_MIN_SIGMA_PX and divides(2) else 1
        elif not divides(sub):
            raise ImageError(
                f"a registration subsampled by {sub} needs the {self.window_px} px window and "
                f"the margin on each side of it ({margin[0] / 2:g} x {margin[1] / 2:g} px) to "
                f"divide by {sub}"
            )
        return Registration(self.window_px, self.weight, sigma, self.search_px, int(sub))

    def to_dict(self) -> dict[str, Any]:
        return {"window_px": int(self.window_px), "weight": float(self.weight),
                "sigma_px": self.sigma_px, "search_px": self.search_px,
                "subsample": self.subsample}  # fmt: skip

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Registration:
        try:
            return cls(int(d["window_px"]), float(d["weight"]),
                       None if d.get("sigma_px") is None else float(d["sigma_px"]),
                       None if d.get("search_px") is None else int(d["search_px"]),
                       # a file from before the field: its model was learned unbinned
                       int(d.get("subsample") or 1))  # fmt: skip
        except (KeyError, TypeError, ValueError) as exc:
            raise EigenspaceError(f"bad registration {dict(d)!r}: {exc}") from None


@dataclass(frozen=True)
class RegisteredView:
    """Where a registered model found its window in an image, and what it sees there.

    Attributes
    ----------
    window : ndarray of shape (h, w), float64
        The window the eigenspace projects (before eq. 3): the raw image resampled
        through the warp, or with ``subsample`` > 1 the registration's blurred, binned
        image sampled there (the model's ``image_shape``).
    corners : ndarray of shape (4, 2), float64
        (x, y) [px of the image given] of the window's corners: top left, top right,
        bottom left, bottom right.
    """

    window: np.ndarray
    corners: np.ndarray


def registered_view(model: Any, image: Any) -> RegisteredView | None:
    """The window a registered model finds in ``image`` (None: the registration lost it).

    Raises EigenspaceError for a model without a registration, ImageError for an image
    of another shape than the model's ``input_shape``.
    """
    if getattr(model, "registration", None) is None:
        raise EigenspaceError("the model has no registration: its window is fixed in the image")
    finder: WindowFinder = model._projector.finder
    try:
        window, params = finder.find(image)
    except RegistrationError:
        return None
    s = finder.subsample
    h, w = finder.window_shape
    oy = (finder.outer_shape[0] // s - h) / 2.0
    ox = (finder.outer_shape[1] // s - w) / 2.0
    # the reference placement's corners in binned pixels, then in the image's: a binned
    # pixel i covers image pixels s i .. s i + s - 1, its centre at s i + (s - 1) / 2
    ref = np.array([[ox, oy], [ox + w - 1, oy], [ox, oy + h - 1], [ox + w - 1, oy + h - 1]])
    return RegisteredView(window, s * ref + (s - 1) / 2.0 + params[:8].reshape(4, 2))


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


def bin_image(image: Any, s: int) -> np.ndarray:
    """The means of the s x s blocks of a 2-D image, float32 (H and W divisible by s)."""
    img = np.asarray(image)
    if img.dtype.kind not in "iuf":
        raise ImageError(f"image must hold integer or float grey levels, got dtype {img.dtype}")
    if s == 1:
        return img
    a = img.astype(np.float32, copy=False)
    out = a[0::s, 0::s].copy()
    for dy in range(s):
        for dx in range(s):
            if dy or dx:
                out += a[dy::s, dx::s]
    out *= 1.0 / (s * s)
    return out


class WindowFinder:
    """Finds a registered model's window in an image: the window and the warp's parameters.

    With ``registration.subsample`` s > 1 it bins the image by s, registers on the
    binned image under a blur of sigma_px / s, and samples the window from that
    blurred image; the parameters stay in pixels of the image given.
    """

    def __init__(
        self, registration: Registration, reference: np.ndarray, outer_shape: tuple[int, int]
    ) -> None:
        s = int(registration.subsample or 1)
        assert registration.sigma_px is not None, "a resolved registration"
        self.subsample = s
        self.outer_shape = (int(outer_shape[0]), int(outer_shape[1]))
        if self.outer_shape[0] % s or self.outer_shape[1] % s:
            raise EigenspaceError(
                f"images of {self.outer_shape[0]} x {self.outer_shape[1]} px do not bin by {s}"
            )
        search = registration.search_px
        self.registrar = Registrar(
            reference, (self.outer_shape[0] // s, self.outer_shape[1] // s),
            sigma_px=registration.sigma_px / s, search_px=None if search is None else search // s,
            tol_px=FINE_TOL_PX / s,
        )  # fmt: skip

    @property
    def window_shape(self) -> tuple[int, int]:
        """(h, w) of the windows found: the model's window, binned."""
        return self.registrar.window_shape

    def find(self, image: Any) -> tuple[np.ndarray, np.ndarray]:
        """(window (h, w) float64, the warp's 10 parameters [px of ``image``]).

        Raises ImageError for an image of another shape, RegistrationError when the
        registration loses the object.
        """
        img = np.asarray(image)
        if img.shape != self.outer_shape:
            raise ImageError(
                f"a registered model takes images of {self.outer_shape[0]} x "
                f"{self.outer_shape[1]} px (its window plus the margin), got shape {img.shape}"
            )
        s = self.subsample
        warp, window = self.registrar.register(bin_image(img, s), blurred=s > 1)
        return window, s * self.registrar.parameters(warp)

    def centre(self, image: Any) -> np.ndarray:
        """The window where the object is at q = 0 (a lost view's), as :meth:`find`'s."""
        img = bin_image(np.asarray(image), self.subsample)
        h, w = self.window_shape
        oy, ox = (img.shape[0] - h) // 2, (img.shape[1] - w) // 2
        return np.asarray(img[oy : oy + h, ox : ox + w], dtype=np.float64)


def reference_of(
    images: np.ndarray, poses: np.ndarray, window_px: int, subsample: int = 1
) -> np.ndarray:
    """The centred (window_px, window_px) crop of the image at q = 0, binned by
    ``subsample``, float64.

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
    window = images[zero[0], oy : oy + window_px, ox : ox + window_px]
    return np.asarray(bin_image(window, subsample), dtype=np.float64)


def register_images(finder: WindowFinder, images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each image's window through its warp (M, h, w) float32 (a large set's memory) and
    the warp's parameters (M, 10)."""
    h, w = finder.window_shape
    windows = np.empty((images.shape[0], h, w), dtype=np.float32)
    params = np.empty((images.shape[0], N_PARAMETERS))
    for i, image in enumerate(images):
        try:
            windows[i], params[i] = finder.find(image)
        except RegistrationError as exc:
            raise RegistrationError(
                f"learning image {i} cannot be registered ({exc}): the object may leave the "
                "margin over the box; learn with a larger margin or a smaller box"
            ) from None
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
    reg = reg.resolved(sigma, (outer[0], outer[1]))
    if reg.subsample != 1 and prefilter is not None:
        raise EigenspaceError(
            "a registration subsampled by "
            f"{reg.subsample} blurs the window itself: the model has no prefilter of its own"
        )
    finder = WindowFinder(reg, ref, (outer[0], outer[1]))
    return reg, ref, RegisteredProjector(projector, finder, reg.weight), dims + N_PARAMETERS


class RegisteredProjector:
    """A model's projection with the registration first: f = [E (i_hat - c), w * p].

    Wraps the window's :class:`~eigenspace.projection.Projector`; what it does not
    define (its eigenvectors, mean, prefilter, ``image_shape`` of the window) is the
    inner projector's.  ``dims`` is the feature dimension K + 10.
    """

    def __init__(self, inner: Any, finder: WindowFinder, weight: float) -> None:
        self.inner = inner
        self.finder = finder
        self.weight = float(weight)
        self.dims = int(inner.dims) + N_PARAMETERS

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    @property
    def outer_shape(self) -> tuple[int, int]:
        """(H, W) of the images the model takes."""
        return self.finder.outer_shape

    def _window(self, image: Any) -> tuple[np.ndarray, np.ndarray]:
        try:
            return self.finder.find(image)
        except RegistrationError:
            # a view the registration loses (the object beyond the margin, no contrast) is
            # out of range: the window where the object is at q = 0, and the warp's
            # parameters far from every learned one, so that d calls it so
            return self.finder.centre(image), np.full(N_PARAMETERS, LOST_PX)

    def project(self, image: Any, precision: Any) -> tuple[np.ndarray, float]:
        window, p = self._window(image)
        f, mean_product = self.inner.project(window, precision)
        return np.concatenate([f, self.weight * p]), mean_product

    def project_many(self, images: Any) -> tuple[np.ndarray, np.ndarray]:
        stack = as_image_stack(images, self.finder.outer_shape)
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
