"""Receiver-side detectors: tests that see every stage's record (``[[detectors]]``).

Each kind is registered here (:func:`illusion.registry.register`, kind ``"detector"``) and
satisfies :class:`illusion.loop.Detector`: ``name``, ``kind``, ``threshold``, ``false_alarm``
and ``statistic(record)``; an alarm is ``statistic > threshold``, ``None`` is a stage with
nothing to test. ``calibration`` says where the threshold came from.

=============== ========================================= ====================================
kind            statistic                                 threshold for a per-stage rate alpha
=============== ========================================= ====================================
``chi-square``  NIS of a Kalman receiver's innovation     ``chi2_n^-1(1 - alpha)``, exact
``window``      sum of the last ``window`` NIS            ``chi2_(n w)^-1(1 - alpha)``, exact
``cusum``       one-sided CUSUM of the NIS, restarted     calibrated on honest runs
``residual``    weighted residual of the ML fix (RAIM)    ``chi2_(n-2)^-1(1 - alpha)``, first
                                                          order (or calibrated)
``gate``        distance outside the paper's box          0; deterministic (no alpha)
=============== ========================================= ====================================

Modules: :mod:`~illusion.detectors.innovation` (the NIS tests),
:mod:`~illusion.detectors.residual`, :mod:`~illusion.detectors.gate` and
:mod:`~illusion.detectors.calibration` (thresholds by simulation, cached). SciPy is imported
only inside the functions that compute quantiles.
"""

from illusion.detectors.base import CLOSED_FORM, DETERMINISTIC, FIRST_ORDER, PENDING
from illusion.detectors.gate import GateDetector
from illusion.detectors.innovation import ChiSquareDetector, CusumDetector, WindowDetector
from illusion.detectors.residual import ResidualDetector

__all__ = [
    "CLOSED_FORM",
    "DETERMINISTIC",
    "FIRST_ORDER",
    "PENDING",
    "ChiSquareDetector",
    "CusumDetector",
    "GateDetector",
    "ResidualDetector",
    "WindowDetector",
]
