"""Detection per run, as papers report it: how often and how soon a detector catches an attack.

A per-stage ROC (:func:`illusion.studies.curve.roc_curve`) pools every stage of every run: a
producer caught at stage 2 in every run, whose later stages look honest, has a per-stage AUC
far below 1. Per run, for each detector, over the runs of the two arms of a ROC study
(``n_h`` honest runs, ``n_a`` attacked runs), with ``T`` the stages of the window
(``--within T``, default :data:`DEFAULT_WITHIN`):

* *detection within T stages*: the share of attacked runs whose detector alarmed (at its own
  threshold) at one of stages ``1 .. T``, ``P_D = alarmed / runs``, and its Clopper-Pearson
  interval (:func:`clopper_pearson`); the *per-run false alarm* is the same share of the honest
  runs, over the same ``T`` stages;
* *time to first alarm*: the attacked runs' first-alarm stage ``K``, right-censored where a run
  ends without an alarm (at its last stage with a statistic), as a Kaplan-Meier estimate of
  ``F(k) = P(K <= k)`` (:func:`first_alarm`, ``scipy.stats.ecdf`` on
  ``scipy.stats.CensoredData``): its median and quartiles, and the runs censored;
* a *per-run ROC*: each run's largest statistic over its first ``T`` stages, honest runs
  against attacked runs (:func:`illusion.studies.curve.roc_curve`), its AUC; the detector's own
  threshold is the point ``(false alarm, detection)`` above.

Stage ``k`` is the ``k``-th entry of a run's statistics (row ``k - 1``, as in ``run.json``;
stage 1 has no innovation, so a filter's tests start at stage 2). What a run contributes:

* A run with fewer than ``T`` stages (it ended first: terminated, detected, infeasible) is
  tested on the stages it has: "within T stages" is "at one of its stages ``1 .. min(T,
  len)``", and its largest statistic is over those.
* A run whose detector had no statistic at any of its first ``T`` stages (NaN: nothing to
  test) is left out of that detector's shares and per-run ROC (it was not tested, so it can
  neither alarm nor stay quiet); a run with no statistic at all is left out of its
  Kaplan-Meier estimate too. A non-finite statistic (``inf``: the loop ends such a run as
  ``numerical`` and tests nothing) counts as no statistic, as in the loop.
* A detector with no statistic in an arm gives ``runs = 0``: its share and interval are
  ``None`` (null in roc.json), and its per-run curve is empty with ``auc = None``.
* A quartile the Kaplan-Meier curve never reaches (fewer than a quarter, a half, three
  quarters of the attacked runs alarmed before their censoring) is ``None``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from illusion.errors import UsageError
from illusion.studies.curve import RocCurve, roc_curve
from illusion.sweeps.conditions import clopper_pearson as sweeps_clopper_pearson

__all__ = [
    "CONFIDENCE",
    "DEFAULT_WITHIN",
    "FirstAlarm",
    "PerRun",
    "Proportion",
    "RunTrace",
    "check_within",
    "clopper_pearson",
    "first_alarm",
    "per_run",
]

#: The default ``T`` of ``--within T``: a run is caught "within 3 stages" when its detector
#: alarms at stage 1, 2 or 3. Stage 1 has no innovation (a filter's tests start at stage 2),
#: so this is the first two tests: "caught at once", the question the per-stage ROC cannot
#: answer. A whole run instead would expose each honest run to its own number of stages (the
#: runs end when the receiver believes it arrived), and a per-run false alarm grows with them.
DEFAULT_WITHIN = 3
#: The coverage of every interval.
CONFIDENCE = 0.95
#: The Kaplan-Meier ``F(k)`` reaches a level ``q`` when ``F(k) >= q - QUANTILE_SLACK``: the
#: product's round-off (``F`` of ``j`` uncensored runs of ``n`` is ``j / n`` to a few ulps),
#: far below the ``1 / n`` between two counts.
QUANTILE_SLACK = 1e-9


def check_within(within: Any) -> int:
    """``T`` as given: a whole number, at least 1.

    Raises
    ------
    UsageError
        Anything else (``--within``).
    """
    if isinstance(within, bool) or not isinstance(within, (int, np.integer)):
        raise UsageError(f"expected a whole number of stages, got {within!r}", "--within")
    if within < 1:
        raise UsageError(f"must be at least 1 stage, got {within}", "--within")
    return int(within)


# -- one run ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunTrace:
    """One detector in one run, as ``results.csv`` holds it.

    Attributes
    ----------
    statistics : (stages + 1,) array
        The statistic at stage ``k`` in entry ``k - 1``; NaN where there was none.
    first_alarm : int or None
        The first stage whose statistic exceeded the detector's own threshold; ``None``: never.
    """

    statistics: np.ndarray
    first_alarm: int | None

    def window(self, within: int) -> np.ndarray:
        """The finite statistics of stages ``1 .. within`` (fewer when the run is shorter)."""
        values = np.asarray(self.statistics, dtype=float)[:within]
        return values[np.isfinite(values)]

    def alarmed_within(self, within: int) -> bool:
        """Whether the detector alarmed at one of stages ``1 .. within``."""
        return self.first_alarm is not None and self.first_alarm <= within

    def last_tested(self) -> int:
        """The last stage with a finite statistic (0: none), where an alarm-free run is censored."""
        tested = np.flatnonzero(np.isfinite(np.asarray(self.statistics, dtype=float)))
        return int(tested[-1]) + 1 if tested.size else 0


# -- a share of runs --------------------------------------------------------------------------


def clopper_pearson(
    alarmed: int, runs: int, confidence: float = CONFIDENCE
) -> tuple[float, float] | None:
    """The exact (Clopper-Pearson) interval of a binomial proportion ``alarmed / runs``.

    ``[B(a/2; k, n - k + 1), B(1 - a/2; k + 1, n - k)]`` with ``B(q; x, y)`` the beta
    quantile, ``a = 1 - confidence``, ``0`` at ``k = 0`` and ``1`` at ``k = n``: the sweeps'
    :func:`illusion.sweeps.conditions.clopper_pearson` as a pair. ``None`` when ``runs`` is 0.
    """
    if runs == 0:
        return None
    ci = sweeps_clopper_pearson(int(alarmed), int(runs), confidence)
    return ci.lo, ci.hi


@dataclass(frozen=True)
class Proportion:
    """``alarmed`` of ``runs`` runs, its share ``p`` and interval (``None`` when ``runs`` is 0)."""

    runs: int
    alarmed: int
    p: float | None
    interval: tuple[float, float] | None

    @classmethod
    def of(cls, alarmed: int, runs: int, confidence: float = CONFIDENCE) -> Proportion:
        """The share ``alarmed / runs`` with its :func:`clopper_pearson` interval."""
        p = alarmed / runs if runs else None
        return cls(int(runs), int(alarmed), p, clopper_pearson(alarmed, runs, confidence))

    def to_dict(self) -> dict[str, Any]:
        """``{"runs", "alarmed", "p", "interval": [lo, hi]}``; ``p``, interval null at 0 runs."""
        interval = None if self.interval is None else [self.interval[0], self.interval[1]]
        return {"runs": self.runs, "alarmed": self.alarmed, "p": self.p, "interval": interval}


# -- time to first alarm ----------------------------------------------------------------------


@dataclass(frozen=True)
class FirstAlarm:
    """The Kaplan-Meier estimate of the first-alarm stage ``K`` over runs.

    Attributes
    ----------
    stage, alarmed, at_risk : (m,) arrays
        The distinct stages ``k_j`` of a first alarm, increasing, ``F(k_j) = P(K <= k_j)``,
        and ``n_j``, the runs still at risk there (not alarmed nor censored before ``k_j``):
        a step of ``F`` resting on few runs is a late one (empty when no run alarmed).
    median, q1, q3 : float or None
        The smallest stage ``k`` with ``F(k) >= 0.5``, ``0.25``, ``0.75``; ``None`` where
        ``F`` never reaches it.
    runs, censored : int
        The runs estimated from (those with a statistic), and those that ended without an
        alarm (censored at their last stage with a statistic).
    end : int
        The largest stage of those runs' times (an alarm's or a censoring's; 0 without runs):
        ``F`` is known up to there.
    """

    stage: np.ndarray
    alarmed: np.ndarray
    at_risk: np.ndarray
    median: float | None
    q1: float | None
    q3: float | None
    runs: int
    censored: int
    end: int = 0

    def to_dict(self) -> dict[str, Any]:
        """``{"median", "q1", "q3", "censored"}`` of roc.json."""
        return {"median": self.median, "q1": self.q1, "q3": self.q3, "censored": self.censored}

    def at_risk_at(self, stage: float) -> int:
        """``n_j`` at a stage of a first alarm (e.g. the median), 0 at any other."""
        at = np.flatnonzero(self.stage == stage)
        return int(self.at_risk[at[0]]) if at.size else 0


def first_alarm(traces: Sequence[RunTrace]) -> FirstAlarm:
    """The Kaplan-Meier estimate of the first-alarm stage over ``traces``.

    A run's time is its first alarm's stage, or, censored, its last stage with a statistic
    (:meth:`RunTrace.last_tested`); a run without any statistic is left out. The estimate is
    SciPy's ``ecdf`` of ``CensoredData(uncensored=first alarms, right=censoring stages)``:
    ``S(k) = prod_(k_j <= k) (1 - d_j / n_j)``, ``n_j`` the runs still at risk at ``k_j``
    (time ``>= k_j``), ``d_j`` the first alarms there; ``F = 1 - S``.
    """
    from scipy.stats import CensoredData, ecdf

    events = [t.first_alarm for t in traces if t.first_alarm is not None]
    censored = [c for t in traces if t.first_alarm is None and (c := t.last_tested()) > 0]
    empty = np.empty(0)
    end = max([*events, *censored], default=0)
    if not events:
        return FirstAlarm(empty, empty, empty, None, None, None, len(censored), len(censored), end)
    data = CensoredData(
        uncensored=np.asarray(events, dtype=float), right=np.asarray(censored, dtype=float)
    )
    cdf = ecdf(data).cdf
    stage = np.asarray(cdf.quantiles, dtype=float)
    alarmed = np.asarray(cdf.probabilities, dtype=float)
    drop = np.isin(stage, events)  # the steps of F (a censoring stage alone is no step)
    stage, alarmed = stage[drop], alarmed[drop]
    times = np.asarray([*events, *censored], dtype=float)
    at_risk = np.array([np.count_nonzero(times >= k) for k in stage])
    q1, median, q3 = (_reached(stage, alarmed, q) for q in (0.25, 0.5, 0.75))
    runs = len(events) + len(censored)
    return FirstAlarm(stage, alarmed, at_risk, median, q1, q3, runs, len(censored), end)


def _reached(stage: np.ndarray, alarmed: np.ndarray, level: float) -> float | None:
    """The smallest ``stage`` whose ``alarmed >= level`` (to :data:`QUANTILE_SLACK`), else None."""
    at = np.flatnonzero(alarmed >= level - QUANTILE_SLACK)
    return float(stage[at[0]]) if at.size else None


# -- one detector, both arms ------------------------------------------------------------------


@dataclass(frozen=True)
class PerRun:
    """One detector's numbers per run over its first ``stages`` stages (:func:`per_run`).

    Attributes
    ----------
    stages : int
        ``T``.
    detection, false_alarm : Proportion
        The attacked and the honest runs alarmed within ``T`` stages.
    first_alarm : FirstAlarm
        The attacked runs' first-alarm stage (the whole run, censored at its end).
    curve : RocCurve
        The per-run ROC of the runs' largest statistic over their first ``T`` stages.
    honest_peak, attacked_peak : (runs,) arrays
        Those largest statistics, of the runs tested (the curve's negatives and positives;
        NaN for a run whose alarm within ``T`` has no statistic, which the loop never writes).
    """

    stages: int
    detection: Proportion
    false_alarm: Proportion
    first_alarm: FirstAlarm
    curve: RocCurve
    honest_peak: np.ndarray
    attacked_peak: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        """The detector's ``per_run`` entry of roc.json."""
        curve = self.curve.to_dict()
        return {
            "stages": self.stages,
            "detection": self.detection.to_dict(),
            "false_alarm": self.false_alarm.to_dict(),
            "first_alarm": self.first_alarm.to_dict(),
            "threshold": curve["threshold"],
            "false_alarm_curve": curve["false_alarm"],
            "detection_curve": curve["detection"],
            "auc": curve["auc"],
        }


def per_run(
    honest: Sequence[RunTrace],
    attacked: Sequence[RunTrace],
    within: int = DEFAULT_WITHIN,
    *,
    confidence: float = CONFIDENCE,
) -> PerRun:
    """A detector's per-run numbers over its first ``within`` stages (see the module's text).

    Parameters
    ----------
    honest, attacked : sequences of RunTrace
        The detector in each run of the two arms (failed runs left out by the caller).
    within : int
        ``T``, at least 1.

    Raises
    ------
    UsageError
        ``within`` is not a whole number of at least 1.
    """
    within = check_within(within)
    peaks, shares = [], []
    for arm in (honest, attacked):
        tested = [(t, w) for t in arm if (w := t.window(within)).size or t.alarmed_within(within)]
        peaks.append(np.array([w.max() if w.size else math.nan for _, w in tested], dtype=float))
        alarmed = sum(t.alarmed_within(within) for t, _ in tested)
        shares.append(Proportion.of(alarmed, len(tested), confidence))
    curve = roc_curve(peaks[0], peaks[1])
    return PerRun(within, shares[1], shares[0], first_alarm(attacked), curve, *peaks)
