"""The parametric eigenspace model: :class:`EigenspaceModel` (built by :func:`eigenspace.fit`).

A model holds the eigenspace (mean c and eigenvectors e_k, eq. 4-10), the
learning projections f_j on the grid (eq. 11), the B-spline manifold through
them (eq. 12), its dense resampling with a KD-tree index, and the
out-of-range threshold.  It is immutable after construction: :meth:`locate`
can be called from several threads at once, and pickling transfers only the
compact state (the dense manifold and index are rebuilt on unpickling, in
well under a second), so worker processes can receive a model cheaply — or
call :func:`eigenspace.load` on the model file themselves.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np

from . import io as _io
from .errors import EigenspaceError
from .fastlocate import HotPath, covariance_of
from .fields import checked_block_points, checked_min_residual, checked_residual_rms
from .location import EdgeBand, Location, readonly
from .manifold import SplineManifold
from .normalize import Prefilter
from .projection import Precision, Projector, checked_point, edge_threshold_of, residual_range_of
from .registered import with_registration
from .robust import RobustLocation, locate_robust
from .robust.faces import face_ok, face_threshold_of
from .scattered import InverseNetwork, RbfManifold
from .scattered_locate import ScatteredRefiner, check_estimate, estimated, scattered_projector
from .search import DenseIndex, Refinement, refine
from .uncertainty import checked_scale, gauss_newton_covariance

SearchMethod = Literal["auto", "grid", "index", "exhaustive", "inverse"]
Estimate = Literal["forward", "inverse"]


class EigenspaceModel:
    """A learned parametric eigenspace.  Build with :func:`fit` or :func:`eigenspace.load`.

    Attributes
    ----------
    image_shape : (H, W)
    axes : tuple of m ndarrays
        The learning grid, in the caller's units.
    order : int
        B-spline degree.
    dims : int
        K, eigenspace dimension.
    prefilter : Prefilter or None
    mean : ndarray of shape (N,)
        c (eq. 4), N = H * W.
    eigenvalues : ndarray of shape (K,)
        Decreasing eigenvalues of P^T P (eq. 9).
    grid_points : ndarray of shape (M, K)
        Learning projections f_j (eq. 11), C order over the grid.
    manifold_points : ndarray of shape (P, K)
        Dense resampling of the manifold.
    manifold_q : ndarray of shape (P, m)
        Displacement of each dense sample.
    threshold : float
        Out-of-range threshold on d (see :func:`fit`).
    residual_rms : ndarray of shape (N,) or None
        Per pixel, the rms over the learning images of the part the K
        eigenvectors do not represent (unit-energy units): the expected
        reconstruction error, used by :mod:`eigenspace.robust` to standardise
        residuals (None for models saved before it existed).
    robust_min_residual : float or None
        The robust projection's residual cut (``RobustOptions.min_residual``)
        calibrated on held-out in-range images
        (:func:`eigenspace.calibrate_min_residual_from_images`); None: not
        calibrated (the robust locate uses ``UNCALIBRATED_MIN_RESIDUAL``).
    residual_range : (float, float) or None
        The ordinary locate's residual test: the accepted range of the distance
        from feature space (:attr:`Location.feature_residual`), calibrated on
        held-out in-range images
        (:func:`eigenspace.calibrate_residual_range_from_images`); None: no test
        (models saved before it existed, or not calibrated).
    edge_threshold : float or None
        The edge test: the threshold on d for an estimate within
        :data:`eigenspace.location.EDGE_BAND_STEPS` learning steps of the box's boundary, calibrated on held-out
        in-range images (:func:`eigenspace.calibrate_edge_threshold_from_images`:
        their largest d, without the margin of ``threshold``).  A view just
        outside the box fits the box's edge with a d only a little above what
        in-range views give, anywhere in the box, and below ``threshold``'s
        margin; None: no edge test (models saved before it existed, or not
        calibrated).
    face_threshold : float or None
        The face test's threshold on d for an estimate the box clamps
        (:mod:`eigenspace.robust.faces`); None: no face test.
    metadata : dict
        Opaque JSON-serialisable data of the caller (e.g. the config that made the model).
    covariance_scale : ndarray of shape (m,) or None
        Per-DOF factor of the predicted std of :attr:`Location.covariance`,
        measured on held-out images (:func:`eigenspace.uncertainty.calibrate_covariance`);
        None: the uncalibrated Gauss-Newton covariance.
    estimate : {"forward", "inverse"}
        Where a located ``q`` comes from (:func:`eigenspace.scattered_locate.estimated`):
        the refinement on the forward network (the paper's search), or, for a scattered
        model, the inverse network q(f) at the image's projection, the refinement then
        deciding only whether it is in range.
    registration, reference : dict and ndarray of shape (H, W), optional
        A window that follows the object (:mod:`eigenspace.registered`; a scattered
        model): :class:`~eigenspace.registered.Registration`'s fields with the
        ``outer_shape`` of the images :meth:`locate` takes, and the reference window;
        ``grid_points`` then have K + 10 columns (``feature_dims``).
    """

    def __init__(
        self,
        *,
        image_shape: tuple[int, int],
        axes: Sequence[np.ndarray] | None,
        order: int,
        prefilter: Prefilter | None,
        mean: np.ndarray,
        eigenvectors: np.ndarray,
        eigenvalues: np.ndarray,
        total_variance: float,
        grid_points: np.ndarray,
        density: Sequence[int],
        threshold: float,
        threshold_source: str,
        box_tolerance: float,
        metadata: Mapping[str, Any] | None = None,
        residual_rms: np.ndarray | None = None,
        block_points: np.ndarray | None = None,
        robust_min_residual: float | None = None,
        poses: np.ndarray | None = None,
        networks: Mapping[str, np.ndarray] | None = None,
        covariance_scale: np.ndarray | None = None,
        residual_range: Sequence[float] | None = None,
        edge_threshold: float | None = None,
        face_threshold: float | None = None,
        estimate: Estimate = "forward",
        registration: Mapping[str, Any] | None = None,
        reference: np.ndarray | None = None,
    ) -> None:
        self.image_shape = (int(image_shape[0]), int(image_shape[1]))
        self.poses = None if poses is None else readonly(np.asarray(poses, dtype=np.float64))
        if (axes is None) == (poses is None):
            raise EigenspaceError("give exactly one of axes (a grid) or poses (scattered samples)")
        self.order = int(order)
        self.prefilter = prefilter
        self.mean = readonly(mean)
        self._eigenvectors = readonly(eigenvectors)
        self.eigenvalues = readonly(np.asarray(eigenvalues, dtype=np.float64))
        self.total_variance = float(total_variance)
        self.grid_points = readonly(np.asarray(grid_points, dtype=np.float64))
        self.density = tuple(int(d) for d in density)
        self.threshold = float(threshold)
        self.threshold_source = str(threshold_source)
        self.box_tolerance = float(box_tolerance)
        self.estimate: Estimate = check_estimate(estimate, poses is not None)
        self.metadata: dict[str, Any] = json.loads(json.dumps(dict(metadata or {})))
        self.residual_rms = checked_residual_rms(residual_rms, self.mean.size)
        self.robust_min_residual = checked_min_residual(robust_min_residual)
        self.residual_range = residual_range_of(residual_range)
        self.edge_threshold = edge_threshold_of(edge_threshold)
        self.face_threshold = face_threshold_of(face_threshold)
        self.block_points = checked_block_points(
            block_points, self.grid_points.shape[0], self.eigenvalues.shape[0], self.image_shape
        )
        self.dims = int(self.eigenvalues.shape[0])
        # Projection of the mean, so that f = E i_hat - E c (eq. 14) costs one matvec.
        self._mean_proj = readonly(
            self._eigenvectors.astype(np.float64) @ self.mean.astype(np.float64)
        )
        self._projector = Projector(
            self._eigenvectors, self.mean, self._mean_proj, self.image_shape, self.prefilter,
            self.residual_rms,
        )  # fmt: skip
        self.manifold: SplineManifold | RbfManifold
        self.inverse: InverseNetwork | None = None
        if self.poses is None:
            assert axes is not None
            self.axes = tuple(readonly(np.asarray(a, dtype=np.float64)) for a in axes)
            self.m = len(self.axes)
            shape = tuple(a.size for a in self.axes)
            self._shape = shape
            self._step = np.array([float(np.median(np.diff(a))) for a in self.axes])
            self.manifold = SplineManifold.interpolate(
                self.axes, self.grid_points.reshape(*shape, self.dims), self.order
            )
            points, q = self.manifold.resample(self.density)
        else:
            self._init_scattered(networks)
            points, q = self.grid_points, self.poses
        # a registered window (eigenspace.registered): the projector registers first, and
        # the points carry the warp's parameters after the K coordinates (feature_dims)
        self.registration, self.reference, self._projector, self.feature_dims = with_registration(
            self._projector, registration, reference, scattered=self.poses is not None,
            image_shape=self.image_shape, prefilter=self.prefilter, points=self.grid_points,
        )  # fmt: skip
        self.manifold_points = readonly(points)
        self.manifold_q = readonly(q)
        self._index = DenseIndex(self.manifold_points)
        # the window search and the step table of grid models (eigenspace.fastlocate)
        self._hot = None if not isinstance(self.manifold, SplineManifold) else HotPath(
            self.manifold, self.axes, self.grid_points, points, self.density, self._step,
            self.box_tolerance, self._index, self.threshold)  # fmt: skip
        # sigma^2 of the covariance when K = m leaves no residual direction: the variance
        # per image of the least significant eigenvector, an upper bound of the noise
        self._floor_variance = float(self.eigenvalues[-1]) / max(self.grid_points.shape[0], 1)
        self.covariance_scale = checked_scale(covariance_scale, self.m)
        self._edge_band = EdgeBand(self.manifold.lower, self.manifold.upper, self._step)

    def _init_scattered(self, networks: Mapping[str, np.ndarray] | None) -> None:
        """The regularization networks over scattered poses (:mod:`eigenspace.scattered`)."""
        poses = self.poses
        assert poses is not None
        if poses.ndim != 2 or poses.shape[0] != self.grid_points.shape[0]:
            raise EigenspaceError(
                f"poses must have shape (M, m) with M = {self.grid_points.shape[0]} "
                f"(one per learning projection), got {poses.shape}"
            )
        if self.block_points is not None:
            raise EigenspaceError(
                "block projections (the robust block method) need a grid model; "
                "scattered models use the robust pixel method"
            )
        self.m = poses.shape[1]
        self._shape = (poses.shape[0],)
        lower, upper = poses.min(axis=0), poses.max(axis=0)
        #: for a scattered model: the learned box per axis, [lower, upper]
        self.axes = tuple(readonly(np.array([lo, hi])) for lo, hi in zip(lower, upper, strict=True))
        # a typical learning step per axis: the box over the samples per axis, M^(1/m)
        self._step = (upper - lower) / max(poses.shape[0] ** (1.0 / self.m) - 1.0, 1.0)
        nets, pts = dict(networks or {}), self.grid_points
        self.manifold = RbfManifold.from_arrays(nets) if nets else RbfManifold.fit(poses, pts)
        self.inverse = InverseNetwork.from_arrays(nets) if nets else InverseNetwork.fit(pts, poses)
        self.refiner = ScatteredRefiner(self.manifold, self._step, self.box_tolerance)
        self._projector = scattered_projector(self._projector)  # float32: half resolution

    @property
    def input_shape(self) -> tuple[int, int]:
        """(H, W) of the images :meth:`locate` takes: the window, or the larger image a
        registered window is found in."""
        if self.registration is None:
            return self.image_shape
        return self._projector.outer_shape  # type: ignore[attr-defined,no-any-return]

    @property
    def layout(self) -> Literal["grid", "scattered"]:
        """``"grid"`` (a tensor grid of axes, B-spline manifold) or ``"scattered"`` (poses, RBF)."""
        return "grid" if self.poses is None else "scattered"

    # -- state: what a model file and a pickle hold -------------------------------------
    def state(self) -> dict[str, Any]:
        """The compact state: the constructor's keyword arguments.

        ``EigenspaceModel(**model.state())`` rebuilds the model (the dense
        manifold and the index are derived); :func:`eigenspace.io.write_state`
        writes it to a model file.
        """
        return self._state()

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> EigenspaceModel:
        """Build a model from a state dictionary (:meth:`state`, :func:`eigenspace.io.read_state`)."""
        return cls(**state)

    def _state(self) -> dict[str, Any]:
        return {
            "image_shape": self.image_shape,
            "axes": self.axes,
            "order": self.order,
            "prefilter": self.prefilter,
            "mean": self.mean,
            "eigenvectors": self._eigenvectors,
            "eigenvalues": self.eigenvalues,
            "total_variance": self.total_variance,
            "grid_points": self.grid_points,
            "density": self.density,
            "threshold": self.threshold,
            "threshold_source": self.threshold_source,
            "box_tolerance": self.box_tolerance,
            "metadata": self.metadata,
            "residual_rms": self.residual_rms,
            "block_points": self.block_points,
            "robust_min_residual": self.robust_min_residual,
            "residual_range": self.residual_range,
            "edge_threshold": self.edge_threshold,
            "face_threshold": self.face_threshold,
            "poses": self.poses,
            "covariance_scale": self.covariance_scale,
            "estimate": self.estimate,
            "networks": None if self.poses is None else self._network_arrays(),
            "registration": None if self.registration is None else {
                **self.registration.to_dict(), "outer_shape": list(self.input_shape)},
            "reference": self.reference,
            **({} if self.poses is None else {"axes": None}),
        }

    def _network_arrays(self) -> dict[str, np.ndarray]:
        assert isinstance(self.manifold, RbfManifold) and self.inverse is not None
        return {**self.manifold.arrays(), **self.inverse.arrays()}

    def __reduce__(self) -> tuple[Any, ...]:
        return (_rebuild, (self._state(),))

    def replace(self, **changes: Any) -> EigenspaceModel:
        """A copy with some constructor fields changed, e.g. ``threshold=0.05``."""
        state = self._state()
        unknown = set(changes) - set(state)
        if unknown:
            raise TypeError(f"unknown model field(s): {sorted(unknown)}")
        if "threshold" in changes:
            state["threshold_source"] = "override"
        state.update(changes)
        return EigenspaceModel(**state)

    def __repr__(self) -> str:
        return (
            f"EigenspaceModel(image_shape={self.image_shape}, m={self.m}, grid={self._shape}, "
            f"dims={self.dims}, order={self.order}, density={self.density}, threshold={self.threshold:.4g})"
        )

    # -- eigenspace ------------------------------------------------------------------------
    @property
    def eigenvectors(self) -> np.ndarray:
        """The eigenvectors as images, shape (K, H, W)."""
        return self._eigenvectors.reshape(self.dims, *self.image_shape)

    @property
    def eigenvectors_flat(self) -> np.ndarray:
        """E, the eigenvectors as rows, shape (K, N) (float64, or float32 for large M)."""
        return self._eigenvectors

    @property
    def mean_projection(self) -> np.ndarray:
        """E c, shape (K,): f = E i_hat - E c (eq. 14) costs one matrix-vector product."""
        return self._mean_proj

    @property
    def learning_step(self) -> np.ndarray:
        """Median learning step per axis, shape (m,), in the axes' units."""
        return self._step

    @property
    def mean_image(self) -> np.ndarray:
        """c (eq. 4) as an image, shape (H, W), unit-energy units."""
        return self.mean.reshape(self.image_shape)

    @property
    def explained_variance(self) -> np.ndarray:
        """Fraction of the image set's variance captured by each eigenvector, shape (K,)."""
        return self.eigenvalues / self.total_variance

    @property
    def grid_shape(self) -> tuple[int, ...]:
        """Learning grid size per axis (n_1, ..., n_m)."""
        return self._shape

    @property
    def manifold_shape(self) -> tuple[int, ...]:
        """Dense resampling size per axis."""
        return self.density

    def project(self, image: Any) -> np.ndarray:
        """Project one image into the eigenspace (eq. 14).

        Parameters
        ----------
        image : array_like of shape (H, W) or (N,)
            uint8 or float, any brightness scale.

        Returns
        -------
        ndarray of shape (K,)
            f_c = [e_1..e_K]^T (i_hat - c).

        Notes
        -----
        A robust (occlusion-tolerant) projection can live in its own module and
        hand its point to :meth:`locate_point`.
        """
        return self._projector.project(image, "float64")[0]

    def feature_residual(self, f: np.ndarray, mean_product: float) -> float:
        """The distance from feature space of a unit image, relative to the learning images'.

        See :meth:`eigenspace.projection.Projector.feature_residual`.
        """
        return self._projector.feature_residual(f, mean_product)

    def project_many(self, images: Any) -> np.ndarray:
        """Project a stack of images, (M, H, W) or (M, N) -> (M, K)."""
        return self._projector.project_many(images)[0]

    def reconstruct(self, image_or_point: Any) -> np.ndarray:
        """Reconstruct an image from its eigenspace coordinates.

        Parameters
        ----------
        image_or_point : array_like of shape (K,), (H, W) or (N,)
            An eigenspace point, or an image that is first projected (eq. 14).

        Returns
        -------
        ndarray of shape (H, W), float64
            c + sum_k f_k e_k.  For a point: in unit-energy units.  For an image:
            multiplied by the (prefiltered) image's norm, so it is on the image's
            own brightness scale and can be compared pixel by pixel.
        """
        return self._projector.reconstruct(image_or_point)

    # -- locate ----------------------------------------------------------------------------
    def locate(
        self,
        image: Any,
        *,
        refine: bool = True,
        search: SearchMethod = "auto",
        precision: Precision = "float64",
    ) -> Location:
        """Find the displacement of an image (eq. 14-15).

        Parameters
        ----------
        image : array_like of shape (H, W) or (N,)
            uint8 or float; brightness scale does not matter (eq. 3).
        refine : bool
            Refine q continuously on the spline (default) or return the nearest
            dense manifold sample.
        search : {"auto", "grid", "index", "exhaustive", "inverse"}
            Start of the refinement: the nearest dense point (grid) or learning projection
            (scattered) by a window search (``"grid"``, :mod:`eigenspace.fastlocate`), a
            KD-tree (``"index"``) or the exhaustive reference; or the inverse network q(f)
            (scattered).  ``"auto"``: ``"grid"`` where it agrees with the KD-tree.
        precision : {"float64", "float32"}
            Arithmetic of the prefilter and projection (eq. 14).  ``"float32"`` streams less
            memory (caches are cold after every render): float32, or int16 eigenvectors in the
            compiled locate (:mod:`eigenspace.kernels`); f differs by 1e-6 to 3e-6 relative.

        Returns
        -------
        Location
        """
        if precision not in ("float64", "float32"):
            raise EigenspaceError(f"precision must be 'float64' or 'float32', got {precision!r}")
        if refine and self._hot and (loc := self._hot.locate_image(self, image, search, precision)):
            return loc  # the whole locate in one compiled call (eigenspace.kernels)
        f, mean_product = self._projector.project(image, precision)  # finite, bounded
        return estimated(self, self._locate(f, refine, search, self.feature_residual(f, mean_product)))

    def locate_point(
        self, f: np.ndarray, *, refine: bool = True, search: SearchMethod = "auto"
    ) -> Location:
        """Locate an eigenspace point f (K,) on the manifold; see :meth:`locate`."""
        return estimated(self, self._locate(checked_point(f, self.feature_dims), refine, search))

    def _locate(
        self, f: np.ndarray, refine: bool, search: str, residual: float | None = None
    ) -> Location:
        """:meth:`locate_point` without validation of f (float64, shape (K,), finite);
        ``residual``: the image's :meth:`feature_residual` (None: no residual test)."""
        hot = self._hot
        if refine and hot is not None and (loc := hot.locate_point(self, f, residual, search)):
            return loc  # one compiled call (eigenspace.kernels)
        search = ("index" if hot is None else hot.auto()) if search == "auto" else search
        if search in ("grid", "index", "exhaustive"):
            if hot is not None:
                i, d0, r0 = hot.nearest(f, search)
            elif search == "grid":
                raise EigenspaceError("search='grid' needs a grid model; use 'index'")
            else:
                i, d0 = (self._index.nearest if search == "index"
                         else self._index.nearest_exhaustive)(f)  # fmt: skip
            q0 = self.manifold_q[i]
            fast = None if hot is None or not refine else hot.step(f, i, q0, r0, d0)
            if fast is not None:  # the common case: one Gauss-Newton step from the table
                cov = covariance_of(*fast, self.feature_dims, self._floor_variance, self.covariance_scale)
                return self._location(fast[0], f, q0, d0, cov, residual)
        elif search == "inverse":
            if self.inverse is None:
                raise EigenspaceError("search='inverse' needs a scattered model (fit(poses=...))")
            q0 = np.clip(self.inverse(f), self.manifold.lower, self.manifold.upper)
            r0 = self.manifold.value(q0) - f
            d0 = float(np.sqrt(r0 @ r0))
        else:
            raise EigenspaceError(f"search must be one of {get_args(SearchMethod)}, got {search!r}")
        # the covariance is computed when asked for (Location.covariance): the inverse ~15 us
        if not refine:
            # Without refinement only the distance test applies (no box or edge test).
            ok = d0 <= self.threshold and self._residual_ok(residual)
            cov = functools.partial(self.covariance_at, q0.copy(), d0)
            return Location(q0.copy(), d0, bool(ok), f, q0.copy(), d0, 0, cov, residual)
        fr = self.refiner if hot is None else hot.refiner  # scattered: eigenspace.scattered_locate
        res = (_refine(self.manifold, f, q0, step=self._step, box_tolerance=self.box_tolerance)
               if fr is None else fr.refine(f, q0))  # fmt: skip
        if res.distance > d0:  # cannot happen with a monotone LM, kept as a guard
            res = Refinement(q0.copy(), d0, res.iterations, res.outside)
        cov = (functools.partial(self.covariance_at, res.q, res.distance) if res.jtj is None
               else functools.partial(gauss_newton_covariance, res.jtj, res.distance, self.feature_dims,
                                      self._floor_variance, self.covariance_scale))  # fmt: skip
        return self._location(res, f, q0, d0, cov, residual)

    def warm_up(self) -> EigenspaceModel:
        """Build what the first locate builds (auto's search, step table, compiled locate); -> self."""
        if self._hot is not None:
            self._hot.warm_up(self)
        return self

    def _location(self, res: Refinement, f: np.ndarray, q0: np.ndarray, d0: float, cov: Any,
                  residual: float | None) -> Location:  # fmt: skip
        """The Location of a refinement from q0 (distance d0), with the in-range tests."""
        q, d = res.q, res.distance  # q0: a row of the read-only dense samples, shared
        ok = d <= self.threshold and not res.outside and self.edge_ok(q, d) and self._residual_ok(residual)
        return Location(q, d, bool(ok), f, q0, d0, res.iterations, cov, residual)

    def near_edge(self, q: np.ndarray) -> bool:
        """Whether q (m,) lies in the edge test's band (:class:`eigenspace.location.EdgeBand`)."""
        return self._edge_band.contains(q)

    def edge_ok(self, q: np.ndarray, d: float) -> bool:
        """The edge test (see ``edge_threshold``): False when q (m,) is near the box's
        boundary (:meth:`near_edge`) and d exceeds ``edge_threshold``, or fails the face test."""
        et = self.edge_threshold
        return (et is None or d <= et or not self.near_edge(q)) and face_ok(self, q, d)

    def _residual_ok(self, residual: float | None) -> bool:
        """The residual test: inside the calibrated range (or no test for this model or point)."""
        rr = self.residual_range
        return residual is None or rr is None or rr[0] <= residual <= rr[1]

    # -- the manifold as a function of q -----------------------------------------------
    def manifold_value(self, q: Any) -> np.ndarray:
        """f(q), the manifold point at displacement q (m,), shape (K,).

        q is clamped to the learned box (the spline is not extrapolated).
        """
        return self.manifold.value(self._clamped(q))

    def manifold_jacobian(self, q: Any) -> np.ndarray:
        """df/dq at displacement q (m,), shape (K, m), eigenspace units per axis unit.

        The derivative of the interpolated manifold (eq. 12), clamped to the
        learned box.  With the sensor noise sigma_f per eigenspace coordinate,
        sigma_f^2 (J^T J)^-1 is the Cramer-Rao bound of q (see
        :mod:`eigenspace.uncertainty`).
        """
        return self.manifold.jet(self._clamped(q))[1:].T

    def covariance_at(self, q: Any, distance: float) -> np.ndarray:
        """Covariance (m, m) of an estimate at q whose eq. (15) residual is ``distance``.

        sigma^2 (J^T J)^-1 with sigma^2 = distance^2 / (K - m); see
        :mod:`eigenspace.uncertainty` for why the residual sets sigma.
        """
        j = self.manifold_jacobian(q)
        return gauss_newton_covariance(
            j.T @ j, float(distance), self.feature_dims, self._floor_variance, self.covariance_scale
        )

    def _clamped(self, q: Any) -> np.ndarray:
        qa = np.asarray(q, dtype=np.float64).reshape(-1)
        if qa.shape != (self.m,) or not np.all(np.isfinite(qa)):
            raise EigenspaceError(f"q must be {self.m} finite numbers, got {np.asarray(q)!r}")
        return np.clip(qa, self.manifold.lower, self.manifold.upper)

    def locate_robust(self, image: Any, **kwargs: Any) -> RobustLocation:
        """Occlusion-tolerant :meth:`locate`; see :func:`eigenspace.robust.locate_robust`.

        Returns a :class:`eigenspace.robust.RobustLocation` (``.location``, ``.rejected``
        (H, W) mask, ``.trusted``, ``.in_range``).  Not for a registered window (the
        registration itself is not robust to occlusion).
        """
        if self.registration is not None:
            raise EigenspaceError("the robust locate does not take a registered window's model")
        return locate_robust(self, image, **kwargs)

    def locate_many(self, images: Any, *, refine: bool = True,
                    search: SearchMethod = "auto") -> list[Location]:  # fmt: skip
        """:meth:`locate` for a stack (M, H, W); returns M locations."""
        if search not in get_args(SearchMethod):
            raise EigenspaceError(f"search must be one of {get_args(SearchMethod)}, got {search!r}")
        fs, xc = self._projector.project_many(images)
        return [
            estimated(self, self._locate(f, refine, search, self.feature_residual(f, float(c))))
            for f, c in zip(fs, xc, strict=True)
        ]

    def save(self, path: str | Path) -> Path:
        """Write the model to one ``.npz`` file atomically; see :func:`eigenspace.save`."""
        return _io.write_state(self.state(), path)


_refine = refine


def _rebuild(state: dict[str, Any]) -> EigenspaceModel:
    return EigenspaceModel(**state)
