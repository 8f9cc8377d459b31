"""The cases of ``bench dof``: what each robot learns, stage by stage, and its targets.

A :class:`DofCase` names the robot, the DOFs and their box, the window, and issue 18's
targets; its :class:`Stage` tuple is the cascade, coarse to fine.  :func:`stage_config`
turns one stage into the :class:`~app.experiments.config.LearnConfig` that ``learn``
runs, so the bench, the tests and ``render_smoothness`` learn exactly the same models.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .config import Estimate, LearnConfig, Precision

__all__ = ["CASES", "DofCase", "Stage", "stage_config"]


@dataclass(frozen=True)
class Stage:
    """One model of a cascade: a box (a fraction of the case's) and how it is learned.

    Attributes
    ----------
    box_fraction : float or tuple of float
        Half-range of this stage over the case's half-range (1 for the coarse model),
        one for all DOFs or one per DOF.
    samples : int or None
        Sobol poses (None: a tensor grid, this stage's ``grid`` or else the case's).
    dims : int
        Eigenspace dimension K.
    prefilter_sigma_px : float or None
        Gaussian prefilter [px] (None: none).
    grid : tuple of int or None
        Samples per DOF of this stage's tensor grid (B-spline manifold), with
        ``samples=None``; None: the case's ``grid``.
    shaped_margin : float or None
        None: the box is ``box_fraction`` of the case's, along the DOFs.  A
        number: the box lies along the principal axes of the previous stage's
        held-out error (:func:`shaped_box`), this factor times the largest
        |error| along each axis wide (``box_fraction`` is then unused).
    smoothing : float or None
        The forward network's ridge (``LearnConfig.rbf_smoothing``; None: the
        default, nearly interpolating).
    supersample : int or None
        Render supersampling of this stage's learning images (``LearnConfig.supersample``;
        None: the rig's).  The closed loop's trials are rendered with the finest
        stage's, the single shot's with the coarse model's.
    inbetween : int or tuple of int
        The manifold through a grid this many times finer per DOF, its new samples
        synthesised from the learning images (``LearnConfig.inbetween``; a grid stage).
    estimate : {"forward", "inverse"}
        Where the stage's located q comes from (``LearnConfig.estimate``; a Sobol stage).
    threshold_images, held_out_fraction : int or None, float or None
        The held-out renders that calibrate the stage's out-of-range tests
        (``LearnConfig``'s; None: the scene's).
    follow_margin_px : int
        The window follows the object within this margin (``LearnConfig.follow_margin_px``;
        0: fixed).
    """

    box_fraction: float | tuple[float, ...]
    samples: int | None
    dims: int
    prefilter_sigma_px: float | None = 1.0
    grid: tuple[int, ...] | None = None
    shaped_margin: float | None = None
    smoothing: float | None = None
    supersample: int | None = None
    inbetween: int | tuple[int, ...] = 1
    estimate: Estimate = "forward"
    threshold_images: int | None = None
    held_out_fraction: float | None = None
    follow_margin_px: int = 0


@dataclass(frozen=True)
class DofCase:
    """A positioning case of issue 18 and its targets.

    Attributes
    ----------
    robot : {"scara", "arm6"}
    dofs : tuple of str
    half_range : tuple of float
        Half-width of the box per DOF [m, rad].
    window_px : int
    stages : tuple of Stage
        The coarse model first, then the cascade's finer boxes.
    grid : tuple of int or None
        A tensor grid for a stage with ``samples=None``.
    single_mm, single_deg : float
        Single-shot targets on the mean error [mm, deg].
    closed_mm, closed_deg : float
        Closed-loop targets [mm, deg] (``closed_deg`` inf: none).
    closed_fraction : float or None
        The closed-loop targets hold for this fraction of the starts (within
        ``max_moves``); None: on the mean.
    max_moves : int
    error_renders : int
        Held-out renders per stage, uniform in its box, on which its error is
        measured at learn time (reported per stage; a shaped stage's box is
        built from the previous stage's); 0: none (no stage may be shaped).
    window_centers_px : tuple of (u, v) or None
        Where the window sits in the 512 x 384 sensor image [px] (None: its centre).
    supersample : int or None
        The rig's render supersampling (None: its default); a property of the world,
        so every stage's, since all stages locate from the same image.
    texture_scale : float
        The pcb texture's resampling (``rig.RigConfig.texture_scale``), every stage's.
    texture_prefilter_px : float
        The texture's low-pass (``rig.RigConfig.texture_prefilter_px``), every stage's.
    fuse_moves : bool
        The closed loop fuses each estimate with the one before it, less the move
        (``PositionConfig.fuse_moves``, :mod:`app.experiments.move_fusion`).
    fuse_stages : bool
        The closed loop acts on the passing stages' estimates fused
        (``PositionConfig.fuse_stages``, :func:`app.experiments.move_fusion.fuse_stages`).
    precision : {"float64", "float32"}
        The arithmetic of every locate in the trials (``PositionConfig.precision``).
    assist : Stage or None
        A second model over the coarse stage's box whose estimate gives ``assist_dofs``
        of the coarse locate (:mod:`app.experiments.assist`): the single shot, the
        first move, and the residuals that shape stage 1's box.
    assist_dofs : tuple of str
    single : Stage or None
        The model of the single-shot trials, over the coarse stage's box (None: the
        coarse model with its assist, the closed loop's first move); ``bench dof
        --single-shot`` learns it and runs those trials alone.
    """

    robot: str
    dofs: tuple[str, ...]
    half_range: tuple[float, ...]
    window_px: int
    stages: tuple[Stage, ...]
    grid: tuple[int, ...] | None
    single_mm: float
    single_deg: float
    closed_mm: float
    closed_deg: float
    closed_fraction: float | None
    max_moves: int = 5
    error_renders: int = 0
    window_centers_px: tuple[tuple[float, float], ...] | None = None
    supersample: int | None = None
    texture_scale: float = 1.0
    texture_prefilter_px: float = 0.0
    fuse_moves: bool = False
    fuse_stages: bool = False
    precision: Precision = "float64"
    assist: Stage | None = None
    assist_dofs: tuple[str, ...] = ()
    single: Stage | None = None


_DEG = math.pi / 180.0
#: The arm6 case's shaped margin from its stage 3 on (see the case).
MARGIN_FINE = 1.6

# The stages: a coarse model over the whole box, blurred (a smoother manifold between
# the few samples per axis that 4-6 DOF afford: on the scara4 box at 2048 Sobol poses,
# single-shot mean |error| y 0.79 mm, z 2.3 mm, theta 0.95 deg with a 4 px Gaussian
# against 1.09 mm, 2.7 mm, 1.3 deg with 1 px), then boxes that hold the previous stage's
# estimate, each shrinking the error by about its own relative accuracy.  The SCARA's
# stages are tensor grids (B-spline manifold): at 4 DOF they fit in a bench's learning
# time, and beat the scattered network there (centred window, single-shot mean: 9 x 9 x
# 5 x 9 with a 4 px Gaussian 1.0 mm, 2048 Sobol poses 2.8 mm).
CASES: dict[str, DofCase] = {
    "scara4": DofCase(
        robot="scara",
        dofs=("x", "y", "z", "theta"),
        half_range=(0.010, 0.010, 0.005, 10 * _DEG),
        window_px=128,
        # theta turns the camera about the tool point, 5 cm beside the optical axis: seen
        # through a centred window a 2.5 deg step of theta shifts the view by ~9 px, and
        # interpolating between such steps leaves errors along y against theta (scattered
        # or gridded alike: a 17 x 17 x 5 x 9 grid, centred window, left y 0.59 mm, theta
        # 0.67 deg single shot).  A window over the tool point's image (8 px from it)
        # sees theta as a turn about its own centre, but z then shifts its view by
        # 1.5 px/mm and the error moves to x against z (9 x 9 x 5 x 9: x 0.59 mm, z 1.4
        # mm, y 0.14 mm, theta 0.26 deg).  Two windows, one vector, each resolving the
        # other's weak direction: with the tool point's window, a second one on the far
        # side of the principal point (448, 192) instead of the centred one sees z shift
        # its view the other way along u and theta shift it with a lever of ~390 px
        # against ~8 (coarse stage, 200 held-out renders, seed 1, K = 40, mean |error| x,
        # y, z [mm], theta [deg]: with the centred window 0.023, 0.060, 0.082, 0.071; with
        # (448, 192) 0.019, 0.028, 0.047, 0.045; all three 0.017, 0.056, 0.048, 0.068)
        window_centers_px=((64.0, 192.0), (448.0, 192.0)),
        stages=(
            # the spline between learning steps of ~10 px cross-fades the images instead of
            # shifting them: the coarse manifold runs through a grid twice as fine, its new
            # samples synthesised from the learning images by the view's motion (the quill's
            # zoom included; app.experiments.inbetween).  200 held-out renders (seed 1), mean
            # |error| x, y, z [mm], theta [deg], with the centred window and K = 40: the grid
            # alone 0.10, 0.41, 0.30, 0.51; (2, 2, 1, 2) 0.023, 0.060, 0.082, 0.071; (2, 2, 2,
            # 2) 0.024, 0.063, 0.090, 0.075 (z's error was not its own step but lay along x
            # against z, as y's along theta); K = 60 0.022, 0.050, 0.078, 0.060 (a 2 px
            # Gaussian 0.023, 0.058, 0.073, 0.074 at K = 40, 1.5 px 0.024, 0.067, 0.075,
            # 0.084).  With the far window (the case's) and K = 60: (2, 2, 1, 2) 0.020, 0.031,
            # 0.048, 0.048; (2, 2, 2, 2) 0.019, 0.031, 0.037, 0.048 (z now seen well enough
            # for its own in-between samples to count); a 2 px Gaussian 0.024, 0.032, 0.054,
            # 0.051; (2, 3, 2, 3), y and theta three times finer, 0.019, 0.023, 0.037, 0.041;
            # with the view's motion fitted robustly (one stuck registration had bent it to a
            # roll of 0.69 per rad: inbetween.estimate_motion) 0.016, 0.014, 0.033, 0.021, and
            # on renders with the principal point corrected 0.016, 0.014, 0.032, 0.023.  What
            # is left grows with |x| (|x| < 5 mm: 0.034 mm mean, > 8 mm: 0.068 mm, mostly z):
            # the windows near the sensor's edges see past the board's edges there (up to
            # ~40 % of the near window off the board at x = -10 mm), the likely cause.  Not
            # better: a real grid of 9 in z with (2, 3, 1, 3) 0.017, 0.014, 0.033, 0.020;
            # the windows moved in to (128, 192) and (376, 192), clear of the board's edges
            # but with a shorter lever for z, 0.033, 0.027, 0.157, 0.037; a cubic spline
            # through the same samples 0.017, 0.023, 0.038, 0.042 (before the motion fix)
            Stage(1.0, None, 60, 3.0, grid=(9, 9, 5, 9), inbetween=(2, 3, 2, 3)),
            Stage((0.2, 0.2, 0.4, 0.2), None, 40, 1.5, grid=(7, 7, 5, 7)),
            Stage((0.04, 0.04, 0.08, 0.04), None, 30, 1.0, grid=(5, 5, 5, 5)),
            # the last box is limited by the renderer, not by interpolation: TinyRenderer
            # samples the texture nearest-neighbour and the subpixels' sample points repeat
            # every few texels, so a sub-micrometre move flips whole families of them at
            # once and the view changes in steps, as large as z's scale change over tens
            # of micrometres (the closed loop's z error, 20 x its Cramer-Rao bound); at
            # exactly q = 0 the sample points sit on texel boundaries and the image differs
            # from every neighbour's by more still.  Hence an even grid (no sample on q = 0)
            # rendered at supersampling 4, as the closed loop's camera then is (60 held-out
            # starts, seed 1, closed-loop mean: 5^4 at 2: 0.0095 mm (27 of 30 starts); 5^4 at
            # 4: 0.017 mm, a z bias; 4^4 at 2: 0.029 mm; 4^4 at 4: 0.0087 mm)
            Stage((0.008, 0.008, 0.016, 0.008), None, 30, None, grid=(4, 4, 4, 4), supersample=4),
        ),
        grid=None,
        single_mm=0.05,
        single_deg=0.05,
        closed_mm=0.01,
        closed_deg=math.inf,
        closed_fraction=None,
    ),
    "arm6": DofCase(
        robot="arm6",
        dofs=("x", "y", "z", "rx", "ry", "rz"),
        half_range=(0.005, 0.005, 0.005, 3 * _DEG, 3 * _DEG, 5 * _DEG),
        window_px=256,
        # each finer box lies along the previous stage's measured error axes (shaped),
        # wide along the weak directions, tight along the strong ones; box_fraction only
        # says the stage's nominal size when unshaped
        stages=(
            # the first move: a window that follows the object.  A fixed window resolves
            # x - ry and y - rx by the keystone alone, under the interpolation error of the
            # large shifts, zooms and turns between 4.5 samples per axis (8192 poses, a 4 px
            # blur and an 8 px model for z and rz: single shot 3.05 mm / 1.40 deg at seed 0,
            # and eight finer stages for 99.2 % of 1000 starts within target in 4.78 moves).
            # A window that follows affinely sees the keystone alone, and the warp gives the
            # rest (eigenspace.registered, with the figures it was chosen on: 200 held-out
            # renders, 4096 poses, 0.15 mm / 0.071 deg mean against 4.65 mm / 1.95 deg).  64
            # px of margin hold the view's shift over the box (47 px at most).  Under the 4
            # px blur the registration works on the image binned by 2
            # (eigenspace.Registration.subsample).  2048 poses, not 8192: the registered view
            # is smooth enough in the pose that four times the samples gain little, and each
            # costs the refinement (200 held-out renders at seed 7, binned, mean |error| x, y,
            # z [mm], rx, ry, rz [deg]: 2048 poses 0.096, 0.100, 0.015, 0.047, 0.044, 0.0065;
            # 8192 unbinned, 1000 starts, 0.090, 0.098, 0.0094, 0.046, 0.042, 0.0045).  Its
            # out-of-range tests are set on 1000 held-out renders up to the box's faces
            # (Stage.held_out_fraction; the box tolerance and the edge and face tests'
            # margin too, app.experiments.learning.calibrate_on_held_out): the trials start
            # anywhere in the box.  After it the next box is about 3x the old cascade's
            # fourth (z +-0.13 mm against +-3.6 mm for the old second stage), and five finer
            # stages do (200 starts at seed 1: 100 % within target in 4.16 moves on the
            # mean, 1.3 um mean; the same stages at a quarter of the poses in stages 1 and 5
            # 98 %, 4.0 um)
            Stage(1.0, 2048, 40, 4.0, threshold_images=1000, held_out_fraction=1.0,
                  follow_margin_px=64),
            # the stages after it are the old cascade's last five (its stages 3-7, the
            # numbers in the figures below, measured behind its fixed-window first moves)
            # the finer boxes are 1.6 x the largest of the 96 held-out errors before them,
            # not 1.25 x: in the loop the pose a move leaves goes beyond that largest one
            # more often than 96 renders tell (200 starts at seed 1, the same stages 0-2:
            # stages 3-7 shaped on 1.25 x errors from that stage 2, 82.5 % within target;
            # shaped on the larger errors of a stage 2 of 2048 poses, 94.5 %); at 1.6 the
            # whole cascade learned again gives 97.8 % of 1000 starts at seed 0 (at 1.25,
            # 87.2 %)
            # small boxes: a ridge on the network averages the learning images' noise
            # (stage 3's held-out x error 0.144 -> 0.071 mm RMS; on stage 2 it doubles it)
            # the two smallest boxes are a pixel or two wide, where the render is not smooth
            # in the pose: TinyRenderer samples the texture nearest-texel, and at
            # supersampling 2 the samples fall 3.2 texels apart (5 phases), so their
            # rounding errors add up coherently; at 3 (2.13 texels, 15 phases) they spread.
            # Stage 4 learned again in its committed box (512 poses, 96 held-out renders,
            # x / y RMS): supersampling 2 24 / 25 um, 3 13 / 17 um; the pcb texture
            # resampled x1.37 21 / 22 um (x1.37 at 3: 17 / 15 um); low-passed by 0.5 px
            # (texture_prefilter_px) 32 / 27 um, worse.  Hence these two stages at 3, the
            # closed loop's camera then at 3 too (stages 0-1 learned at the rig's 2 locate
            # its renders alike: since rig.camera.gl_projection puts TinyRenderer's
            # samples on the pinhole model, renders at 2 and 3 no longer differ by a
            # sub-pixel shift, which had made this cascade worse than at 2: 0.098 against
            # 0.059 mm mean over 200 starts)
            # from this stage on the inverse network gives q (Stage.estimate;
            # eigenspace.scattered_locate.estimated): 200 starts at --samples-scale 0.25 on
            # the same models, within target: refined everywhere 64.5 %; the inverse on
            # stage 7 alone 76 %, on 4-7 89 %, on 3-7 89.5 %, on every stage 81.5 %
            Stage(0.05, 8192, 40, 1.0, shaped_margin=MARGIN_FINE, smoothing=1.0, supersample=3,
                  estimate="inverse"),
            Stage(0.015, 2048, 40, None, shaped_margin=MARGIN_FINE, smoothing=1.0, supersample=3,
                  estimate="inverse"),
            # each further box shaped by the last one's held-out error shrinks it again,
            # less each time (96 renders, x / y RMS: stage 4 26 / 26 um, 5 14 / 15, 6 9.0
            # / 9.7, 7 8.9 / 7.4 at --samples-scale 0.25), down to the floor that the
            # nearest-texel lookup sets in such boxes (app.experiments.plane_smoothness);
            # 200 starts, closed-loop mean with 5, 6, 7, 8 stages 0.036, 0.025, 0.017,
            # 0.014 mm, within the target 2.5, 4, 15, 22 %; the five moves are nearly all
            # used (4.8 on the mean from 6 stages on)
            Stage(0.005, 2048, 40, None, shaped_margin=MARGIN_FINE, smoothing=1.0, supersample=3,
                  estimate="inverse"),
            Stage(0.005, 2048, 40, None, shaped_margin=MARGIN_FINE, smoothing=1.0, supersample=3,
                  estimate="inverse"),
            # the last stage decides the end, and its floor is the render's non-smoothness,
            # which the ridge averages over more samples (its box on the x1.618 texture, 160
            # held-out renders, x / y RMS: 512 poses 5.6 / 6.2 um, 2048 poses 4.5 / 4.4; a
            # ridge of 3 5.2 / 5.0 at 2048): four times the others' (stage 6 at four times as
            # well made stage 7's shaped box wider and the closed loop worse: 54 % within target
            # against 64.5 %, the same 200 starts)
            Stage(0.005, 8192, 40, None, shaped_margin=MARGIN_FINE, smoothing=1.0, supersample=3,
                  estimate="inverse"),
        ),
        grid=None,
        single_mm=0.2,
        single_deg=0.1,
        closed_mm=0.007,
        closed_deg=0.004,
        closed_fraction=0.99,
        error_renders=96,
        # the finest stages' floor is the render's.  Stage 7 learned again in its box (512
        # poses, 160 held-out renders, x / y RMS [um]): as committed 8.5 / 7.4; noise off in
        # learning and test 9.9 / 8.7; a linear model of the pixels in the pose 9.9 / 8.3
        # (noise off 10.2 / 8.5), quadratic 9.1 / 8.1; pixels weighted by their learning
        # residual 8.1 / 7.9; supersampling 6 7.0 / 6.4; the texture resampled x1.618 6.4 /
        # 6.9; two 256 px windows side by side, (128, 192) and (384, 192), one model 3.8 /
        # 5.3.  A line of renders along x stays bit for bit the same over 2.5 um, then jumps.
        # Fusing the last moves' estimates (PositionConfig.fuse_moves) took the cascade at
        # texture 1 from 23.5 to 33.5 % within target; at x1.618 (below) it does not help
        # (200 starts: 56.0 % fused, 57.5 % not), hence off
        fuse_moves=False,
        # one image's estimates by the stages that passed on it, weighted by their
        # covariances (move_fusion.STAGE_FUSION_RATIO, with the figures it was chosen on)
        fuse_stages=True,
        # the trials locate in float64 (measured on the old cascade): in float32
        # (PositionConfig.precision), which projects stages 0 and 1 at half resolution (their 4 and 2 px prefilters; stage 1's
        # q moves by 3 % of its error, stages 3-7's by less than 0.002 um), the cascade
        # takes 3.8 ms per image against 8.8, and 98.75 / 98.5 % of 400 starts at seeds 1
        # and 3 ended within target against 99.25 / 99.0 %
        precision="float64",
        # the golden ratio: the render samples' phases on the texels never repeat, and the
        # staircase that the nearest-texel lookup makes of the view shrinks (a line of renders
        # along x: 1.8 -> 0.4 um RMS from a straight line).  The same cascade learned again
        # (200 starts, fused moves): stage 3's x / y RMS 96 / 87 -> 43 / 34 um, stage 7's 8.9 /
        # 7.4 -> 4.9 / 6.5 um; within target 33.5 -> 56 %.  The Cramer-Rao bound rises (0.53
        # -> 0.92 um, 0.00025 -> 0.00043 deg): the cubic resampling softens the finest detail
        texture_scale=1.618,
    ),
}


def stage_config(
    case: DofCase, stage: Stage, seed: int = 0, box: np.ndarray | None = None
) -> LearnConfig:
    """The learn config of one stage (the pcb, sensor noise on, the scene's defaults).

    ``box``: the (m, m) matrix B of a shaped stage's box {B u : u in [-1, 1]^m}
    [m, rad] (:func:`shaped_box`); its half-range is then B's bounding box.
    """
    from .learning import learn_config_for_scene

    kw: dict[str, Any] = {}
    if box is not None:
        b = np.asarray(box, dtype=float)
        half = tuple(float(v) for v in np.abs(b).sum(axis=1))
        kw["box_axes"] = tuple(float(v) for v in b.ravel())
    else:
        frac = stage.box_fraction
        fracs = (frac,) * len(case.dofs) if isinstance(frac, int | float) else tuple(frac)
        if len(fracs) != len(case.dofs):
            raise ValueError(f"box_fraction {frac!r}: one value or {len(case.dofs)} (one per DOF)")
        half = tuple(h * f for h, f in zip(case.half_range, fracs, strict=True))
    kw |= {
        "robot": case.robot,
        "dofs": case.dofs,
        "half_range": half,
        "window_px": case.window_px,
        "dims": stage.dims,
        "seed": seed,
        "prefilter": "none" if stage.prefilter_sigma_px is None else "gaussian",
        "window_centers_px": case.window_centers_px,
        "supersample": case.supersample,
        "texture_scale": case.texture_scale,
        "texture_prefilter_px": case.texture_prefilter_px,
    }
    if stage.prefilter_sigma_px is not None:
        kw["prefilter_sigma_px"] = stage.prefilter_sigma_px
    if stage.smoothing is not None:
        kw["rbf_smoothing"] = stage.smoothing
    if stage.supersample is not None:
        kw["supersample"] = stage.supersample
    if stage.inbetween != 1:
        kw["inbetween"] = stage.inbetween
    if stage.estimate != "forward":
        kw["estimate"] = stage.estimate
    if stage.threshold_images is not None:
        kw["threshold_images"] = stage.threshold_images
    if stage.held_out_fraction is not None:
        kw["held_out_fraction"] = stage.held_out_fraction
    if stage.follow_margin_px:
        kw["follow_margin_px"] = stage.follow_margin_px
    if stage.samples is None:
        grid = stage.grid if stage.grid is not None else case.grid
        if grid is None:
            raise ValueError("a stage without samples needs a grid (the stage's or the case's)")
        kw.update(grid=grid)
    else:
        kw.update(sampling="sobol", samples=stage.samples, grid=(3,) * len(case.dofs))
    return learn_config_for_scene("pcb", **kw)
