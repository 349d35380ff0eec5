"""Tests of a Kalman receiver's innovation: ``chi-square``, ``window`` and ``cusum``.

All three read the normalised innovation squared of the stage's I-state
(:class:`~illusion.receivers.kalman.KalmanBelief`),

    NIS_k = nu_k^T S_k^-1 nu_k,   nu_k = z_k - h(x_k^-),   S_k = H P^- H^T + R,

which for a matched linear-Gaussian filter under no attack is chi-square with ``n`` (the number
of towers) degrees of freedom, independent from stage to stage (the innovations of a matched
filter are white). For the extended filter this holds to first order. Stage 1 has no
innovation (the filter starts from the ML fix): nothing to test there (``None``).

* ``chi-square``: ``NIS_k > h``, ``h = chi2_n^-1(1 - alpha)`` (exact).
* ``window`` (``w`` stages): ``sum_{j=k-w+1..k} NIS_j > chi2_(n w)^-1(1 - alpha)`` (exact for
  independent innovations). While fewer than ``w`` innovations exist (the first ``w - 1``
  tested stages), the sum ``s`` of the ``m`` that exist is tested against ``chi2_(n m)``, just
  as exactly: its statistic is reported on the full window's scale,
  ``chi2_(n w)^-1(F_(n m)(s))`` (the value with the same tail probability), so the threshold is
  one number and every stage's alarm probability is ``alpha``.
* ``cusum``: the one-sided CUSUM of the NIS,
  ``g_k = max(0, g_(k-1) + NIS_k - n - d)``, alarm ``g_k > h``, restarted (``g = 0``) after an
  alarm. The drift ``d`` defaults to ``sqrt(n / 2)``, half the NIS's standard deviation
  ``sqrt(2 n)``: the reference value of a CUSUM tuned to a per-stage shift of the NIS's mean by
  one standard deviation (``E NIS = n + lambda`` under an attack of non-centrality
  ``lambda``). No closed form gives ``h`` for a rate: it is calibrated by simulation on honest
  runs (:mod:`illusion.detectors.calibration`, by :func:`cusum_threshold`).

The window and the CUSUM keep state across the stages of a run; it is reset at stage 1, so one
detector object may serve several runs in turn (not at once).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from pydantic import Field

from illusion.detectors.base import (
    CLOSED_FORM,
    PENDING,
    OwnFields,
    chi2_threshold,
    innovations_needed,
    nis_of,
    rate_needed,
)
from illusion.errors import InputError
from illusion.registry import register

__all__ = [
    "ChiSquareDetector",
    "CusumDetector",
    "CusumFields",
    "WindowDetector",
    "WindowFields",
    "cusum_alarms",
    "cusum_threshold",
    "default_drift",
]

#: The longest window (a sum of this many NIS values per stage).
MAX_WINDOW = 10_000


@dataclass(frozen=True)
class ChiSquareDetector:
    """``NIS_k > chi2_n^-1(1 - false_alarm)``.

    Parameters
    ----------
    name : str
    n_towers : int
        ``n``, the degrees of freedom of the NIS.
    false_alarm : float
        ``alpha`` in (0, 1).
    """

    name: str
    n_towers: int
    false_alarm: float
    threshold: float = field(init=False)
    kind: ClassVar[str] = "chi-square"
    calibration: ClassVar[str] = CLOSED_FORM

    def __post_init__(self) -> None:
        object.__setattr__(self, "threshold", chi2_threshold(self.false_alarm, self.n_towers))

    def statistic(self, record: Any) -> float | None:
        """``NIS_k``, ``None`` at a stage without innovation."""
        return nis_of(record)


class _Staged:
    """State kept across one run's stages, reset at stage 1 (a new run); asked twice about
    one stage, the same answer."""

    _stage: int
    _last: float | None

    def _reset(self) -> None:
        raise NotImplementedError

    def _step(self, record: Any) -> float | None:
        raise NotImplementedError

    def statistic(self, record: Any) -> float | None:
        stage = int(record.stage)
        if stage == 1 or stage < self._stage:
            self._reset()
        elif stage == self._stage:
            return self._last
        self._stage = stage
        self._last = self._step(record)
        return self._last


@dataclass(eq=False)
class WindowDetector(_Staged):
    """The sum of the last ``window`` NIS values against ``chi2_(n w)^-1(1 - false_alarm)``.

    Parameters
    ----------
    name : str
    n_towers : int
    window : int
        ``w >= 1``.
    false_alarm : float
    """

    name: str
    n_towers: int
    window: int
    false_alarm: float
    threshold: float = field(init=False)
    kind: ClassVar[str] = "window"
    calibration: ClassVar[str] = CLOSED_FORM
    _values: deque = field(init=False, repr=False)
    _stage: int = field(default=0, init=False, repr=False)
    _last: float | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if isinstance(self.window, bool) or not isinstance(self.window, int) or self.window < 1:
            raise InputError("window", f"must be an integer >= 1, got {self.window!r}")
        self.threshold = chi2_threshold(self.false_alarm, self.n_towers * self.window)
        self._reset()

    def _reset(self) -> None:
        self._values = deque(maxlen=self.window)
        self._stage, self._last = 0, None

    def _step(self, record: Any) -> float | None:
        nis = nis_of(record)
        if nis is None:
            return None
        self._values.append(nis)
        total = math.fsum(self._values)
        m = len(self._values)
        if m == self.window or not math.isfinite(total):
            return total
        return self.full_scale(total, m)

    def full_scale(self, total: float, m: int) -> float:
        """A sum of ``m < w`` NIS values on the full window's scale: the value whose
        ``chi2_(n w)`` tail equals the ``chi2_(n m)`` tail of ``total``. Beyond the float
        range of that tail (``P = 0``), ``threshold + total`` (an alarm, still finite)."""
        from scipy.stats import chi2

        tail = float(chi2.sf(total, self.n_towers * m))
        if tail > 0.0:
            value = float(chi2.isf(tail, self.n_towers * self.window))
            if math.isfinite(value):
                return value
        return self.threshold + total


def default_drift(n_towers: int) -> float:
    """``sqrt(n / 2)``: half the honest NIS's standard deviation ``sqrt(2 n)``."""
    return math.sqrt(0.5 * n_towers)


@dataclass(eq=False)
class CusumDetector(_Staged):
    """The one-sided CUSUM ``g_k = max(0, g_(k-1) + NIS_k - n - drift)``, restarted after
    an alarm.

    Parameters
    ----------
    name : str
    n_towers : int
    false_alarm : float
        The per-stage alarm rate (with restarts) the threshold is calibrated to.
    drift : float
        ``d >= 0``.
    threshold : float
        ``h``; NaN until calibrated (:meth:`calibrated`).
    calibration : str
        Where ``h`` came from.
    """

    name: str
    n_towers: int
    false_alarm: float
    drift: float
    threshold: float = math.nan
    calibration: str = PENDING
    kind: ClassVar[str] = "cusum"
    #: What the calibration pools from honest runs (:meth:`detector_input`).
    input_name: ClassVar[str] = "nis"
    #: The field that makes the calibration's cost (its ``S = 100 / false_alarm`` stages).
    calibration_field: ClassVar[str] = "false_alarm"
    #: The values ``g_k`` can take: a threshold outside is no CUSUM's.
    statistic_range: ClassVar[tuple[float, float]] = (0.0, math.inf)
    #: The bisection's work per tested stage, in evaluations of the sensor model
    #: (:mod:`illusion.detectors.calibration`): about 32 replays of the recursion at 0.1 us
    #: a stage, measured 0.12.
    threshold_evaluations: ClassVar[float] = 0.15
    _g: float = field(default=0.0, init=False, repr=False)
    _stage: int = field(default=0, init=False, repr=False)
    _last: float | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        d = self.drift
        if isinstance(d, bool) or not (isinstance(d, (int, float)) and 0.0 <= d < math.inf):
            raise InputError("drift", f"must be a finite number >= 0, got {d!r}")

    def _reset(self) -> None:
        self._g, self._stage, self._last = 0.0, 0, None

    def detector_input(self, record: Any) -> float | None:
        """The stage's NIS (``None`` without innovation)."""
        return nis_of(record)

    def _step(self, record: Any) -> float | None:
        if math.isnan(self.threshold):
            raise InputError(
                "threshold",
                f"the cusum detector {self.name!r} is not calibrated: build it with "
                "illusion.config.build.build_detectors(scenario, receiver)",
            )
        nis = nis_of(record)
        if nis is None or not math.isfinite(nis):
            return nis
        g = max(0.0, self._g + (nis - self.n_towers - self.drift))
        self._g = 0.0 if g > self.threshold else g
        return g

    def settings(self) -> dict[str, Any]:
        """What, beside the honest runs, determines the calibrated threshold."""
        return {
            "kind": self.kind,
            "false_alarm": self.false_alarm,
            "drift": self.drift,
            "n_towers": self.n_towers,
        }

    def threshold_from(self, inputs: Sequence[np.ndarray]) -> float:
        """``h`` from the NIS of honest runs (one array per run): :func:`cusum_threshold`."""
        increments = [np.asarray(x, dtype=float) - self.n_towers - self.drift for x in inputs]
        return cusum_threshold(increments, self.false_alarm)

    def largest(self, inputs: Sequence[np.ndarray]) -> float:
        """The largest ``g`` of the recursion without restarts on the honest NIS: the
        calibrated ``h`` never exceeds it (the bisection's upper end)."""
        shift = self.n_towers + self.drift
        return _largest([(np.asarray(x, dtype=float) - shift).tolist() for x in inputs])

    def calibrated(self, threshold: float, calibration: str) -> CusumDetector:
        """A fresh detector with threshold ``h`` and the calibration's description."""
        return CusumDetector(
            self.name, self.n_towers, self.false_alarm, self.drift, float(threshold), calibration
        )


def cusum_alarms(increments: Sequence[Sequence[float]], h: float) -> int:
    """The alarms of ``g_k = max(0, g_(k-1) + x_k)``, ``g > h`` restarting it (``g = 0``),
    over runs each starting at ``g = 0`` (``increments``: one ``x`` sequence per run)."""
    alarms = 0
    for run in increments:
        g = 0.0
        for x in run:
            g = max(0.0, g + x)
            if g > h:
                alarms += 1
                g = 0.0
    return alarms


def _largest(increments: Sequence[Sequence[float]]) -> float:
    """The largest ``g`` of the recursion without restarts (no alarm at or above it)."""
    top = 0.0
    for run in increments:
        g = 0.0
        for x in run:
            g = max(0.0, g + x)
            top = max(top, g)
    return top


def cusum_threshold(increments: Sequence[np.ndarray], false_alarm: float) -> float:
    """The smallest ``h`` (to a relative ``1e-9``) with alarms per tested stage ``<=
    false_alarm`` when the CUSUM with restarts is replayed on honest increments
    ``x_k = NIS_k - n - d`` (one array per run): bisection on :func:`cusum_alarms`, which
    ends when the bracket is within ``1e-9`` relative or is two adjacent floats (an answer
    among the subnormals, where a relative tolerance is never met)."""
    runs = [np.asarray(x, dtype=float).tolist() for x in increments]
    tested = sum(len(r) for r in runs)
    if tested == 0:
        raise InputError("false_alarm", "no honest stage to calibrate the cusum on")
    allowed = false_alarm * tested
    lo, hi = 0.0, _largest(runs)
    if cusum_alarms(runs, lo) <= allowed:
        return lo
    while hi - lo > 1e-9 * hi:
        mid = 0.5 * (lo + hi)
        if not lo < mid < hi:  # adjacent floats: as close as float64 gets
            break
        if cusum_alarms(runs, mid) <= allowed:
            hi = mid
        else:
            lo = mid
    return hi


class WindowFields(OwnFields):
    """The ``window`` detector's own field."""

    window: int = Field(default=5, ge=1, le=MAX_WINDOW, description="w, the stages summed")


class CusumFields(OwnFields):
    """The ``cusum`` detector's own field."""

    drift: float | None = Field(
        default=None, ge=0, le=1e6, description="d of g = max(0, g + NIS - n - d); sqrt(n/2)"
    )


def build_chi_square(section: Any, receiver: Any) -> ChiSquareDetector:
    n = innovations_needed(receiver, "chi-square")
    return ChiSquareDetector(section.name, n, rate_needed(section, "chi-square"))


def build_window(section: Any, receiver: Any) -> WindowDetector:
    n = innovations_needed(receiver, "window")
    alpha = rate_needed(section, "window")
    return WindowDetector(section.name, n, int(section.options["window"]), alpha)


def build_cusum(section: Any, receiver: Any) -> CusumDetector:
    """A CUSUM with its threshold pending: :func:`illusion.config.build.build_detectors`
    calibrates it on honest runs of the scenario."""
    n = innovations_needed(receiver, "cusum")
    alpha = rate_needed(section, "cusum")
    drift = section.options["drift"]
    return CusumDetector(section.name, n, alpha, default_drift(n) if drift is None else drift)


register(
    "detector",
    "chi-square",
    build_chi_square,
    requires={"false_alarm": "a per-stage false-alarm rate (it sets the threshold)"},
    summary="NIS of a Kalman receiver's innovation > chi2_n quantile (exact)",
)
register(
    "detector",
    "window",
    build_window,
    schema=WindowFields,
    requires={"false_alarm": "a per-stage false-alarm rate (it sets the threshold)"},
    summary="sum of the last `window` NIS > chi2_(n w) quantile (exact)",
)
register(
    "detector",
    "cusum",
    build_cusum,
    schema=CusumFields,
    requires={"false_alarm": "a per-stage false-alarm rate (it sets the threshold)"},
    summary="one-sided CUSUM of the NIS with restarts; threshold calibrated on honest runs",
)
