"""Baselines the parametric eigenspace is measured against, and their benchmark.

Every method answers "what is the hand displacement q, given this window
image?" behind one interface (:mod:`app.peers.base`):

- :class:`EigenspaceEstimator` -- the eigenspace (``model.locate``), no calibration;
- :class:`TemplateMatcher` -- nearest learning image by normalised correlation
  (the paper's brute-force strawman), no calibration;
- :class:`PhaseCorrelation` -- ``cv2.phaseCorrelate`` against the desired image
  (translation only);
- :class:`ECCAlignment` -- Euclidean ECC (``cv2.findTransformECC``, phase-correlation start)
  against the desired image;
- :class:`PhotometricServo` -- closed-loop direct photometric visual servoing
  (Collewet and Marchand).

The registration baselines are given the *true* pixel scale and image/robot
axis mapping (:class:`Calibration`), an advantage the eigenspace does not need.
``python -m app.peers.bench`` (``eigenservo bench peers``) runs them side by side.
"""

from app.peers.base import ClosedLoopEstimator, Estimate, Estimator, MoveFn
from app.peers.calibration import Calibration, fit_calibration
from app.peers.eigen import EigenspaceEstimator
from app.peers.photometric import PhotometricServo, gradient_jacobian, learning_jacobian
from app.peers.registration import ECCAlignment, PhaseCorrelation
from app.peers.template import TemplateMatcher

__all__ = [
    "Calibration",
    "ClosedLoopEstimator",
    "ECCAlignment",
    "EigenspaceEstimator",
    "Estimate",
    "Estimator",
    "MoveFn",
    "PhaseCorrelation",
    "PhotometricServo",
    "TemplateMatcher",
    "fit_calibration",
    "gradient_jacobian",
    "learning_jacobian",
]
