"""Affine registration against a reference window, so that the window follows the object.

A learned appearance model sees a window of h x w pixels inside a larger image
of H x W.  When the object shifts, turns and scales in the image, a fixed
window spends the model's capacity on those motions; :class:`Registrar` finds
the affine warp that maps the reference window (the object at the desired
pose) onto each image and resamples the window through it, so the model sees
the object's patch with shift, scale and in-plane rotation removed (what an
affine map cannot express, e.g. a keystone, remains).  The warp's own
parameters (:meth:`Registrar.parameters`) serve as features too.

Conventions: pixel centres at integers, x = column, y = row, 0-based.  A warp
is a (2, 3) matrix A that maps window coordinates to image coordinates,
[x', y'] = A[:, :2] @ [x, y] + A[:, 2]; at the reference pose the window is
centred, A = [[1, 0, (W - w) / 2], [0, 1, (H - h) / 2]] (a half-integer
offset when the parities differ).  The window is the raw image sampled
bilinearly at A, the nearest edge pixel outside, as ``cv2.warpAffine(img,
A, (w, h), flags=INTER_LINEAR | WARP_INVERSE_MAP, borderMode=BORDER_REPLICATE)``
does for a float32 image (to ~1e-3 grey levels, its float32 arithmetic; for
uint8 or float64 images OpenCV rounds the positions to a fixed-point grid).

Method.  The warp is estimated on images blurred by a Gaussian of
``sigma_px`` (:func:`scipy.ndimage.gaussian_filter`'s kernel and reflecting
border, applied through the FFT).  The coarse search and the first
iterations use a blur of at least :data:`COARSE_SIGMA` = 4 px instead (a
64th of the window's side if that is less: a turn moves the corners of a
smaller window less, and 4 px would wash it out).  On a circuit board's buses of parallel traces (a 9 px pitch) a 2 px blur keeps the
traces, and a 5 deg turn moves the window's corners by 16 px, more than a
pitch: with 2 px throughout, the iterations locked onto neighbouring traces
in 11 of 60 images (``tests/test_registration.py``'s board texture, random
affines over the box below; the coarse shift was right to 4 px, the corners
ended 12-14 px off), with 4 px first in none.

1. Coarse: normalised cross-correlation (zero mean, normalised as OpenCV's
   ``TM_CCOEFF_NORMED``) of the central 3/4 of the blurred reference over the
   blurred image, at every shift within +-``search_px`` of the reference
   placement: the numerator through the FFT (the template's spectrum is
   precomputed), the image's local sums by running sums.  It runs on every
   ``floor(sigma)``-th pixel of the coarse blur: the correlation peak of
   images blurred by sigma is at least sigma sqrt(2) wide (one standard
   deviation), so a grid of sigma misses its top by at most half a step per
   axis and loses at most ~12 % of its height, and the iterations start
   within a pixel or two of the alignment, well inside their basin (on 2248
   renders of the six-axis arm's box binned by 2, sigma 2: the same final
   warps to 2e-7 px as on every pixel, the search in 0.24 ms against 0.55).
   Integer peak, then a parabola through its neighbours per axis.  Template
   matching, unlike FFT phase correlation, stays reliable on textures of many
   repeated lines.
2. Fine: inverse-compositional Gauss-Newton (Baker & Matthews 2004) over the
   six affine parameters and a photometric gain and offset (the image may be
   brighter or darker), from the coarse shift.  The steepest-descent images
   and the Hessian depend on the blurred reference alone and are
   precomputed; the gain and offset are solved jointly with the geometry, so
   they do not bias it, and the fixed point is the least-squares alignment of
   the blurred images (up to gain and offset: the criterion of ECC,
   Evangelidis & Psarakis 2008).  The iterations use the reference's pixels
   ``ceil(3 sigma)`` px inside its border (a cut-out window's blurred border
   holds reflected pixels, not the scene), first on a grid of stride 4 under
   the coarse blur, then of stride 2 under ``sigma_px``, each until no corner
   moves by ``tol_px``; the grids subsample without averaging, the blur having
   done the low-pass.  For sigma_px >= 2 the stride-2 grid is the last: its
   sums are those over every pixel up to aliasing of exp(-pi^2 sigma^2 / 4) <
   1e-4, and its result lies within 0.0021 px of every pixel's (median
   0.0005 px; 180 images of three textures, sigma 2-4) with a quarter of the
   pixels; below 2 px a grid of every pixel follows.
   Template pixels that the warp carries out of the image (or within the
   blur's ``ceil(3 sigma)`` of its border, where it reflected) are left out,
   with the Hessian corrected for them.
3. Blur scaling.  Blurring the image and then warping it back is not
   blurring the warped-back image: the image's isotropic blur becomes, in
   window coordinates, a Gaussian of covariance sigma^2 L^-1 L^-T
   (L = A[:, :2]), so at a scale of 1.04 the warped-back image is blurred 4 %
   less than the reference.  That biases every registration on blurred
   images (OpenCV's ECC included), by up to 0.04 px at the corners on a
   circuit-board texture with sigma = 4.  The template is corrected to first
   order, T + 1/2 tr(D grad^2 T) with D = sigma^2 (L^-1 L^-T - I) (the second
   derivatives are precomputed), which removes the bias (noise-free, 12
   random affines: 0.037 -> 0.005 px).  The correction assumes that all of
   the blur warps with the scene: true of the ``sigma_px`` blur, not of a
   camera's own optical blur, which stays uncorrected.

Accuracy (``tests/test_registration.py``: 384 px images, a 256 px window,
shifts up to 45 px, scales 0.96-1.04, turns up to 5 deg, shears up to 0.02,
8-bit with noise of sigma 2 grey levels, sigma_px = 4): corners within
~0.02 px of the truth, a limit set by the noise (noise-free: 0.003 px).

Cost per :meth:`Registrar.register` (one core of a shared 2-core VM; the 200
held-out renders of the six-axis arm's box, medians of two runs, the best in
brackets): 384 x 384 with a 256 px window, sigma_px = 4, tol_px = 0.01: 4.1-4.5
ms (3.5 ms): the FFT blur ~1.2 ms, the coarse search ~0.3 ms, the iterations
~1.2 ms (mostly bilinear resampling), the window's resampling ~1.3 ms.  The
same images binned by 2 (192 px, a 128 px window, sigma_px = 2,
:attr:`eigenspace.registered.Registration.subsample`): 1.3-1.4 ms (1.1 ms):
0.33, 0.21, 0.43 and 0.33 ms.  OpenCV's matchTemplate and findTransformECC on
384 px synthetic images of this size: 6-7 ms (4.7-5.3 ms).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy import fft, linalg, ndimage

from .errors import EigenspaceError, ImageError
from .registration_parts import (
    COARSE_FRACTION,
    COARSE_SIGMA,
    COARSE_WINDOW,
    MAX_SCALE,
    MIN_INSIDE,
    TRUNCATE,
    Level,
    RegistrationError,
    border_margin,
    box_sums,
    kernel_dft,
    outer_shape_of,
    peak_offset,
    reference_array,
    stride_for,
)

__all__ = ["Registrar", "RegistrationError"]


class Registrar:
    """Registers images of one shape against a reference window by an affine warp.

    See the module docstring for the method, its accuracy and its cost.

    Parameters
    ----------
    reference : array_like of shape (h, w)
        The reference window at the desired pose, raw (unblurred) grey levels, at
        least 8 x 8.  At that pose it sits centred in the image, at offset
        ((H - h) / 2, (W - w) / 2).
    outer_shape : (int, int)
        (H, W) of the images to register, H >= h, W >= w.
    sigma_px : float
        Standard deviation [px] of the Gaussian blur of the reference and of each
        image under which the warp is estimated.
    search_px : int or None
        Largest shift [px] per axis the coarse search tries around the reference
        placement (None: the whole margin, min((H - h) // 2, (W - w) // 2)).
    max_iter : int
        Gauss-Newton iterations at most on each pixel grid of the fine step.
    tol_px : float
        Each grid's iterations stop when one moves no corner of the window by
        ``tol_px`` or more.

    Raises
    ------
    EigenspaceError
        A reference that is not a finite 2-D array of at least 8 x 8 with texture,
        a reference larger than ``outer_shape``, sigma_px <= 0, search_px < 0,
        max_iter < 1 or tol_px <= 0.
    """

    def __init__(
        self,
        reference: object,
        outer_shape: Sequence[int],
        *,
        sigma_px: float,
        search_px: int | None = None,
        max_iter: int = 50,
        tol_px: float = 1e-3,
    ) -> None:
        ref = reference_array(reference)
        h, w = ref.shape
        big_h, big_w = outer_shape_of(outer_shape, (h, w))
        if (
            isinstance(sigma_px, bool)
            or not isinstance(sigma_px, int | float | np.integer | np.floating)
            or not (math.isfinite(sigma_px) and sigma_px > 0)
        ):
            raise EigenspaceError(f"sigma_px must be a finite number > 0, got {sigma_px!r}")
        if search_px is None:
            search_px = min((big_h - h) // 2, (big_w - w) // 2)
        if (
            isinstance(search_px, bool)
            or not isinstance(search_px, int | np.integer)
            or search_px < 0
        ):
            raise EigenspaceError(f"search_px must be an integer >= 0 or None, got {search_px!r}")
        if isinstance(max_iter, bool) or not isinstance(max_iter, int | np.integer) or max_iter < 1:
            raise EigenspaceError(f"max_iter must be an integer >= 1, got {max_iter!r}")
        if (
            isinstance(tol_px, bool)
            or not isinstance(tol_px, int | float | np.integer | np.floating)
            or not (math.isfinite(tol_px) and tol_px > 0)
        ):
            raise EigenspaceError(f"tol_px must be a finite number > 0, got {tol_px!r}")
        sigma = float(sigma_px)
        # A turn moves the corners in proportion to the window: a smaller window needs less
        # of a blur to keep its iterations off neighbouring lines, and drowns in 4 px.
        coarse_sigma = max(sigma, min(COARSE_SIGMA, min(h, w) / COARSE_WINDOW))
        self._shape = (h, w)
        self._outer = (big_h, big_w)
        self._sigma = sigma
        self._search = int(search_px)
        self._max_iter = int(max_iter)
        self._tol = float(tol_px)
        self._placement = np.array([[1.0, 0.0, (big_w - w) / 2.0], [0.0, 1.0, (big_h - h) / 2.0]])
        self._centre = ((w - 1) / 2.0, (h - 1) / 2.0)
        self._half = max(h, w) / 2.0
        cx, cy = self._centre
        self._points = np.array(
            [[0, 0, 1], [w - 1, 0, 1], [0, h - 1, 1], [w - 1, h - 1, 1], [cx, cy, 1]],
            dtype=np.float64,
        ).T
        #: The first-order correction of the blur's scaling (module docstring, 3.); the
        #: tests switch it off to compare with OpenCV's ECC, which has none.
        self._correct_blur = True
        #: Iterations per grid of the last register() (diagnostics).
        self._iterations: tuple[int, ...] = ()

        # The blur through the FFT: in float32 one transform each way is ~3x faster than
        # gaussian_filter's direct convolution at these sizes, and its rounding (~1e-5
        # grey levels) is far below an 8-bit image's.  Mirroring the image by the
        # largest kernel radius is gaussian_filter's "reflect" border, and a transform
        # at least H + 2 radius long keeps the circular wrap-around out of the image.
        sigmas = sorted({sigma, coarse_sigma})
        self._radius = int(TRUNCATE * sigmas[-1] + 0.5)
        self._fshape = (
            fft.next_fast_len(big_h + 2 * self._radius, real=True),
            fft.next_fast_len(big_w + 2 * self._radius, real=True),
        )
        self._kernels: dict[float, np.ndarray] = {}
        refs: dict[float, dict[str, np.ndarray]] = {}
        orders = {"t": (0, 0), "x": (0, 1), "y": (1, 0), "xx": (0, 2), "xy": (1, 1), "yy": (2, 0)}
        for s in sigmas:
            r = int(TRUNCATE * s + 0.5)
            ky = kernel_dft(s, self._fshape[0], r, real=False)
            kx = kernel_dft(s, self._fshape[1], r, real=True)
            self._kernels[s] = (ky[:, None] * kx[None, :]).astype(np.float32)
            refs[s] = {
                k: ndimage.gaussian_filter(ref, s, order=o, truncate=TRUNCATE)
                for k, o in orders.items()
            }

        # The coarse blur on the sparsest grid it allows, then stride 2 under sigma_px, and
        # last every pixel, or every other one when sigma_px >= 2, where its sums are those
        # of every pixel (module docstring, 2.).  A grid of fewer than 8 points a side, or
        # one already planned, is left out.
        def side(s: float, st: int) -> int:
            return (min(h, w) - 2 * border_margin(s, (h, w))) // st

        last = (sigma, 2 if sigma >= 2.0 and side(sigma, 2) >= 8 else 1)
        plan = [(coarse_sigma, stride_for(coarse_sigma)), (sigma, min(2, stride_for(sigma)))]
        plan = [p for p in plan if side(*p) >= 8 and p != last] + [last]
        self._stages = [
            Level(s, st, refs[s], self._centre, self._half) for s, st in dict.fromkeys(plan)
        ]
        self._init_coarse(refs[coarse_sigma]["t"], coarse_sigma)

    def _init_coarse(self, blurred: np.ndarray, sigma: float) -> None:
        """The coarse search's template, its spectrum and the range of its placements."""
        h, w = self._shape
        big_h, big_w = self._outer
        st = max(1, int(sigma))
        hc, wc = max(2, round(COARSE_FRACTION * h)), max(2, round(COARSE_FRACTION * w))
        y0, x0 = (h - hc) // 2, (w - wc) // 2
        tmpl = blurred[y0 : y0 + hc : st, x0 : x0 + wc : st]
        tmpl = tmpl - tmpl.mean()
        norm = float(np.sqrt(np.sum(tmpl * tmpl)))
        if not norm > 1e-6 * max(1.0, float(np.abs(blurred).max())) * math.sqrt(tmpl.size):
            raise EigenspaceError("reference window is constant: there is nothing to register on")
        th, tw = tmpl.shape
        oy, ox = self._placement[1, 2], self._placement[0, 2]
        s = self._search
        # Placements on the grid of every st-th image pixel: the template's first row on
        # image row st * i is a shift of st * i - y0 - oy, to be within +-s; and the
        # template must stay inside the image.
        i_lo = max(math.ceil((oy + y0 - s) / st), 0)
        i_hi = min(math.floor((oy + y0 + s) / st), (big_h - 1) // st - (th - 1))
        j_lo = max(math.ceil((ox + x0 - s) / st), 0)
        j_hi = min(math.floor((ox + x0 + s) / st), (big_w - 1) // st - (tw - 1))
        # No grid placement within +-s (s = 0 at a half-integer offset): the nearest one.
        if i_hi < i_lo:
            i_lo = i_hi = min(max(round((oy + y0) / st), 0), (big_h - 1) // st - (th - 1))
        if j_hi < j_lo:
            j_lo = j_hi = min(max(round((ox + x0) / st), 0), (big_w - 1) // st - (tw - 1))
        region = (i_hi - i_lo + th, j_hi - j_lo + tw)
        # The valid part of a circular correlation as long as the region: no padding needed.
        shape = (fft.next_fast_len(region[0], real=True), fft.next_fast_len(region[1], real=True))
        self._coarse_sigma = sigma
        self._c_stride = st
        self._c_origin = (y0, x0)
        self._c_lo = (i_lo, j_lo)
        self._c_count = (i_hi - i_lo + 1, j_hi - j_lo + 1)
        self._c_region = region
        self._c_fshape = shape
        self._c_tshape = (th, tw)
        self._c_norm = norm
        self._c_spectrum = np.conj(fft.rfft2(tmpl.astype(np.float32), s=shape))

    @property
    def window_shape(self) -> tuple[int, int]:
        """(h, w) of the reference and of every returned window."""
        return self._shape

    @property
    def outer_shape(self) -> tuple[int, int]:
        """(H, W) of the images :meth:`register` takes."""
        return self._outer

    def register(self, image: object, *, blurred: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """The affine warp of the reference onto ``image``, and the window resampled through it.

        Parameters
        ----------
        image : array_like of shape (H, W)
            Grey levels, uint8 (or any integer type) or float, finite.
        blurred : bool
            Resample the window from the image blurred by ``sigma_px`` (the blur the
            warp was estimated under, already computed) instead of the raw image.

        Returns
        -------
        warp : ndarray of shape (2, 3), float64
            Maps window coordinates (x, y) to image coordinates:
            [x', y'] = warp[:, :2] @ [x, y] + warp[:, 2].
        window : ndarray of shape (h, w), float64
            The raw (or blurred) image sampled bilinearly at the warp (the nearest edge
            pixel outside).

        Raises
        ------
        ImageError
            Not a 2-D numeric array of ``outer_shape``, or NaN / inf in it.
        RegistrationError
            No contrast where the reference is searched for, or the alignment left the
            image or diverged.
        """
        img = self._image(image)
        blurred_images = self._blur(img)
        tx, ty = self._coarse(blurred_images[self._coarse_sigma])
        warp = self._fine(blurred_images, np.array([[1.0, 0.0, tx], [0.0, 1.0, ty]]))
        h, w = self._shape
        window = ndimage.affine_transform(
            blurred_images[self._sigma] if blurred else img,
            np.array([[warp[1, 1], warp[1, 0]], [warp[0, 1], warp[0, 0]]]),  # (row, column) order
            (warp[1, 2], warp[0, 2]),
            output_shape=(h, w),
            output=np.float64,
            order=1,
            mode="nearest",
            prefilter=False,
        )
        return warp, window

    def parameters(self, warp: object) -> np.ndarray:
        """Displacements [px] of the window's corners and centre under ``warp``.

        Parameters
        ----------
        warp : array_like of shape (2, 3)
            As returned by :meth:`register`.

        Returns
        -------
        ndarray of shape (10,), float64
            (dx, dy) of the window points (0, 0), (w - 1, 0), (0, h - 1), (w - 1, h - 1)
            and ((w - 1) / 2, (h - 1) / 2) relative to the reference placement: zero at
            the reference pose, linear in the warp, pixels whatever the window's size.

        Raises
        ------
        EigenspaceError
            ``warp`` is not a finite (2, 3) array.
        """
        a = np.asarray(warp, dtype=np.float64)
        if a.shape != (2, 3) or not np.all(np.isfinite(a)):
            raise EigenspaceError(f"warp must be a finite (2, 3) array, got shape {a.shape}")
        return np.ascontiguousarray(((a - self._placement) @ self._points).T).reshape(-1)

    def _image(self, image: object) -> np.ndarray:
        img = np.asarray(image)
        if img.shape != self._outer:
            raise ImageError(
                f"image must have the outer shape {self._outer}, got shape {img.shape}"
            )
        if img.dtype.kind in "iu":
            return img
        if img.dtype.kind != "f":
            raise ImageError(f"image must hold integer or float grey levels, got dtype {img.dtype}")
        if not np.all(np.isfinite(img)):
            raise ImageError("image contains NaN or inf")
        return img

    def _blur(self, img: np.ndarray) -> dict[float, np.ndarray]:
        """gaussian_filter(img, sigma) for each sigma in use (float32), from one transform."""
        r = self._radius
        big_h, big_w = self._outer
        spectrum = fft.rfft2(np.pad(img, r, mode="symmetric").astype(np.float32), s=self._fshape)
        # contiguous: scipy's resampling runs ~2x slower on a strided view
        return {
            s: np.ascontiguousarray(
                fft.irfft2(spectrum * k, s=self._fshape)[r : r + big_h, r : r + big_w]
            )
            for s, k in self._kernels.items()
        }

    def _coarse(self, blurred: np.ndarray) -> tuple[float, float]:
        """The shift (tx, ty) of the warp that best places the central template."""
        st = self._c_stride
        (i_lo, j_lo), (ny, nx) = self._c_lo, self._c_count
        region = blurred[::st, ::st][
            i_lo : i_lo + self._c_region[0], j_lo : j_lo + self._c_region[1]
        ]
        # Centred: the template has zero mean, so the correlation is unchanged, and neither
        # the float32 transform nor the variances below then carry the mean's magnitude.
        reg = region.astype(np.float64)
        scale = float(np.max(np.abs(reg)))
        reg -= reg.mean()
        spec = fft.rfft2(reg.astype(np.float32), s=self._c_fshape)
        spec *= self._c_spectrum
        num = fft.irfft2(spec, s=self._c_fshape)[:ny, :nx].astype(np.float64)
        th, tw = self._c_tshape
        s1 = box_sums(reg, th, tw)
        var = box_sums(reg * reg, th, tw) - s1 * s1 / (th * tw)
        # A flat patch has no defined correlation: flat is a variance per pixel below 1e-9
        # of the largest grey level squared (above the float32 blur's rounding, ~1e-14).
        ok = var > 1e-9 * scale**2 * (th * tw)
        if not np.any(ok):
            raise RegistrationError("image has no contrast where the reference is searched for")
        ncc = np.full((ny, nx), -np.inf)
        ncc[ok] = num[ok] / (np.sqrt(var[ok]) * self._c_norm)
        iy, ix = divmod(int(np.argmax(ncc)), nx)
        fy = peak_offset(ncc[iy - 1, ix], ncc[iy, ix], ncc[iy + 1, ix]) if 0 < iy < ny - 1 else 0.0
        fx = peak_offset(ncc[iy, ix - 1], ncc[iy, ix], ncc[iy, ix + 1]) if 0 < ix < nx - 1 else 0.0
        y0, x0 = self._c_origin
        return st * (j_lo + ix + fx) - x0, st * (i_lo + iy + fy) - y0

    def _fine(self, blurred: dict[float, np.ndarray], warp: np.ndarray) -> np.ndarray:
        """Inverse-compositional Gauss-Newton from ``warp`` on each pixel grid in turn.

        The warp's six numbers are Python floats between the grids' products: its 2 x 2
        algebra costs less so than numpy's per-call overhead, most of an iteration on the
        coarse grid's few hundred pixels.
        """
        gain, offset = 1.0, 0.0
        cx, cy = self._centre
        half = self._half
        big_h, big_w = self._outer
        # the window points whose moves end the iterations: corners and centre
        pts = [(float(x), float(y)) for x, y in self._points[:2].T]
        a, b, tx = (float(v) for v in warp[0])
        c, d, ty = (float(v) for v in warp[1])
        iterations = []
        for stage in self._stages:
            image = blurred[stage.sigma]
            s2 = stage.sigma**2
            lo = float(stage.margin)
            hi_x, hi_y = big_w - 1.0 - lo, big_h - 1.0 - lo
            x0, y0 = stage.origin
            (rx0, ry0, _), _, _, (rx1, ry1, _) = stage.rect.tolist()
            n_all = stage.t.size
            st = float(stage.stride)
            count = 0
            for count in range(1, self._max_iter + 1):  # noqa: B007 (reported below)
                det = a * d - b * c
                if not (math.isfinite(det) and MAX_SCALE**-2 < det < MAX_SCALE**2):
                    raise RegistrationError(
                        f"the alignment diverged (the warp's scale became {math.sqrt(abs(det)):.3g})"
                    )
                # The grid's pixel (i, j) is window point (x0 + stride j, y0 + stride i);
                # affine_transform wants the map from it to (row, column) of the image.
                sampled = ndimage.affine_transform(
                    image,
                    np.array([[st * d, st * c], [st * b, st * a]]),
                    (c * x0 + d * y0 + ty, a * x0 + b * y0 + tx),
                    output_shape=stage.shape,
                    output=np.float64,
                    order=1,
                    mode="nearest",
                    prefilter=False,
                ).reshape(-1)
                template = stage.t
                if self._correct_blur:
                    # cov = s2 L^-1 L^-T, L^-1 = [[d, -b], [-c, a]] / det
                    k = s2 / (det * det)
                    coef = np.array(
                        [0.5 * (k * (d * d + b * b) - s2), 0.5 * k * -(d * c + b * a),
                         0.5 * (k * (c * c + a * a) - s2)]
                    )  # fmt: skip
                    template = template + coef @ stage.second
                resid = (sampled - offset) * (1.0 / gain) - template
                xs = (a * rx0, a * rx1)
                ys = (b * ry0, b * ry1)
                us = (c * rx0, c * rx1)
                vs = (d * ry0, d * ry1)
                if (
                    min(xs) + min(ys) + tx >= lo
                    and max(xs) + max(ys) + tx <= hi_x
                    and min(us) + min(vs) + ty >= lo
                    and max(us) + max(vs) + ty <= hi_y
                ):
                    step = stage.descent @ resid
                else:
                    px = a * stage.xs + b * stage.ys + tx
                    py = c * stage.xs + d * stage.ys + ty
                    out = (px < lo) | (px > hi_x) | (py < lo) | (py > hi_y)
                    if n_all - np.count_nonzero(out) < MIN_INSIDE * n_all:
                        raise RegistrationError(
                            "the aligned window left the image (under a quarter of it inside)"
                        )
                    # The Hessian of the pixels inside: the whole one less the (usually
                    # few) outside pixels' share, cheaper than summing over those kept.
                    resid[out] = 0.0
                    j_out = stage.jac[out]
                    try:
                        step = linalg.solve(
                            stage.hess - j_out.T @ j_out, stage.jac.T @ resid, assume_a="pos"
                        )
                    except linalg.LinAlgError:
                        raise RegistrationError(
                            "the alignment diverged (the template's part inside the image "
                            "has too little texture)"
                        ) from None
                p0, p1, p2, p3, p4, p5, p6, p7 = step.tolist()
                if not all(map(math.isfinite, (p0, p1, p2, p3, p4, p5, p6, p7))):
                    raise RegistrationError("the alignment diverged (a non-finite step)")
                # Compose with the inverse of the increment, an affine map of window
                # coordinates: x -> x + M (x - c) / half + t.
                m00, m01, m10, m11 = p0 / half, p1 / half, p3 / half, p4 / half
                e00, e01, e10, e11 = 1.0 + m00, m01, m10, 1.0 + m11
                ed = e00 * e11 - e01 * e10
                i00, i01, i10, i11 = e11 / ed, -e01 / ed, -e10 / ed, e00 / ed
                na, nb = a * i00 + b * i10, a * i01 + b * i11
                nc, nd = c * i00 + d * i10, c * i01 + d * i11
                sx = p2 - (m00 * cx + m01 * cy)
                sy = p5 - (m10 * cx + m11 * cy)
                ntx = tx - (na * sx + nb * sy)
                nty = ty - (nc * sx + nd * sy)
                # The gain's column is the centred template (see Level):
                # (sampled - offset) / gain ~ (1 + step[6]) (t - t_mean) + t_mean + step[7].
                offset += gain * (p7 - p6 * stage.t_mean)
                gain *= 1.0 + p6
                if not gain > 0.0:
                    raise RegistrationError("the alignment diverged (the contrast inverted)")
                da, db, dc, dd = na - a, nb - b, nc - c, nd - d
                dtx, dty = ntx - tx, nty - ty
                move = max(
                    math.hypot(da * x + db * y + dtx, dc * x + dd * y + dty) for x, y in pts
                )
                a, b, c, d, tx, ty = na, nb, nc, nd, ntx, nty
                if move < self._tol:
                    break
            iterations.append(count)
        self._iterations = tuple(iterations)
        return np.array([[a, b, tx], [c, d, ty]])
