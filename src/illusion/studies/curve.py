"""The ROC curve of a detector's statistic: positives (attacked) against negatives (honest).

:func:`roc_curve` is both views of :mod:`illusion.studies.roc`: per stage (every stage's
statistic pooled per arm) and per run (each run's largest statistic over its first ``T``
stages, :mod:`illusion.studies.perrun`). An alarm at threshold ``t`` is ``statistic >= t``::

    false_alarm(t) = #{negatives >= t} / #negatives
    detection(t)   = #{positives >= t} / #positives

and the area by the trapezoid rule is the Mann-Whitney probability ``P(positive > negative)
+ P(positive = negative) / 2``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["RocCurve", "roc_curve"]


@dataclass(frozen=True)
class RocCurve:
    """One detector's ROC: per stage (pooled stages) or per run (each run's largest statistic).

    Attributes
    ----------
    threshold, false_alarm, detection : (m,) arrays
        ``t_j`` decreasing, and the fractions of negatives and of positives ``>= t_j``
        (non-decreasing, from 0 to 1); empty when an arm has no statistic.
    auc : float or None
        The trapezoid area under ``(false_alarm, detection)``.
    negatives, positives : int
        The values in each arm (NaN and non-finite dropped).
    """

    threshold: np.ndarray
    false_alarm: np.ndarray
    detection: np.ndarray
    auc: float | None
    negatives: int
    positives: int

    def to_dict(self) -> dict[str, Any]:
        """The curve's entry of roc.json."""
        return {
            "threshold": [float(t) for t in self.threshold],
            "false_alarm": [float(f) for f in self.false_alarm],
            "detection": [float(d) for d in self.detection],
            "auc": self.auc,
        }


def roc_curve(
    negatives: np.ndarray, positives: np.ndarray, *, every_threshold: bool = False
) -> RocCurve:
    """The ROC of ``positives`` (attacked) against ``negatives`` (honest), alarm ``s >= t``.

    Thresholds: just above the largest pooled value (``np.nextafter``: no alarm), then every
    distinct pooled value, decreasing. NaN values (no statistic) are dropped, and so are
    ``inf`` and ``-inf`` (the loop tests no non-finite statistic: it ends the run). The AUC is
    the trapezoid rule over the points, which is ``(#{p > n} + #{p = n} / 2) / (#p #n)`` over
    all pairs.

    Unless ``every_threshold``, only the curve's corners are kept (``_corners``): a
    threshold inside a run of steps that move along the false-alarm axis alone (or the
    detection axis alone) adds a point on a straight segment, so leaving it out changes
    neither the curve nor its area (the paper's LQR against chi-square, 50 runs per arm:
    569 of 1,393 points; arms far apart: three points, whatever the stages).
    """
    neg = np.sort(_finite(negatives))
    pos = np.sort(_finite(positives))
    if neg.size == 0 or pos.size == 0:
        empty = np.empty(0)
        return RocCurve(empty, empty, empty, None, int(neg.size), int(pos.size))
    values = np.unique(np.concatenate([neg, pos]))[::-1]
    threshold = np.concatenate([[np.nextafter(values[0], np.inf)], values])
    false_alarm = _fraction_at_least(neg, threshold)
    detection = _fraction_at_least(pos, threshold)
    auc = float(np.sum(np.diff(false_alarm) * (detection[1:] + detection[:-1]) / 2.0))
    keep = slice(None) if every_threshold else _corners(false_alarm, detection)
    return RocCurve(
        threshold[keep], false_alarm[keep], detection[keep], auc, int(neg.size), int(pos.size)
    )


def _corners(false_alarm: np.ndarray, detection: np.ndarray) -> np.ndarray:
    """The points of a curve that are not inside a straight axis-parallel run: the ends, and
    every point whose steps before and after do not both keep ``detection`` (or both keep
    ``false_alarm``) fixed. A boolean mask."""
    flat = np.diff(detection) == 0  # step j -> j+1 along the false-alarm axis only
    upright = np.diff(false_alarm) == 0  # along the detection axis only
    inside = (flat[:-1] & flat[1:]) | (upright[:-1] & upright[1:])
    return np.concatenate([[True], ~inside, [True]])


def _finite(values: np.ndarray) -> np.ndarray:
    """The finite entries of ``values``, flattened."""
    values = np.asarray(values, dtype=float).ravel()
    return values[np.isfinite(values)]


def _fraction_at_least(ordered: np.ndarray, threshold: np.ndarray) -> np.ndarray:
    """``#{ordered >= t} / n`` for each ``t`` (``ordered`` sorted increasing)."""
    return (ordered.size - np.searchsorted(ordered, threshold, side="left")) / ordered.size
