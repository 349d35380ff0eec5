"""The trilateration residual (RAIM-like): ``residual``.

Each stage's readings are fitted by the maximum-likelihood fix of the receiver's own sensor
model (:func:`~illusion.receivers.estimation.ml_fix`); the statistic is its weighted residual

    r_k = sum_i ((z_i - g(r_i(x_hat))) / std_i)^2,

chi-square with ``n - 2`` degrees of freedom to first order (``n`` readings, 2 coordinates
fitted; exact for a measurement model linear in the position with Gaussian noise). The
threshold is ``chi2_(n-2)^-1(1 - alpha)``, a first-order value (``calibration`` says so), or,
with the own field ``calibrate = true``, the empirical ``1 - alpha`` quantile of the residuals
of seeded honest runs of the scenario (:mod:`illusion.detectors.calibration`). It needs at
least 3 towers (a fix of 2 readings has no residual) and a noise model (the weights).

It sees readings that are inconsistent with every position: a producer that makes the readings
of a point (the omniscient producers do, to first order) leaves it at its honest distribution.
A stage whose readings have no fix (a non-positive reading, no convergence) has nothing to
test (``None``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from pydantic import Field

from illusion.detectors.base import FIRST_ORDER, PENDING, OwnFields, chi2_threshold, rate_needed
from illusion.errors import InputError
from illusion.receivers.estimation import ml_fix
from illusion.receivers.kalman import LeastSquaresReceiver
from illusion.registry import register

__all__ = ["ResidualDetector", "ResidualFields", "quantile_threshold"]


@dataclass(frozen=True)
class ResidualDetector:
    """The ML fix's weighted residual against a threshold.

    Parameters
    ----------
    name : str
    sensor : CalibratedSensor
        The receiver's sensor model (law, calibration, noise model), ``n >= 3`` towers.
    false_alarm : float
    threshold : float, optional
        Default ``chi2_(n-2)^-1(1 - false_alarm)``; NaN with ``calibration = PENDING``.
    calibration : str
    reuse_fix : bool
        The I-state is this very fix (the ``least-squares`` receiver's): its ``residual`` is
        read instead of fitting the readings again.
    """

    name: str
    sensor: Any
    false_alarm: float
    threshold: float = field(default=math.nan)
    calibration: str = FIRST_ORDER
    reuse_fix: bool = False
    kind: ClassVar[str] = "residual"
    #: What the calibration pools from honest runs (:meth:`detector_input`).
    input_name: ClassVar[str] = "residual"
    #: The field that asks for the calibration by simulation (its cost's field).
    calibration_field: ClassVar[str] = "calibrate"
    #: The values ``r_k`` can take (a sum of squares): a threshold outside is no residual's.
    statistic_range: ClassVar[tuple[float, float]] = (0.0, math.inf)
    #: The quantile's work per tested stage, in evaluations of the sensor model: one
    #: vectorised pass (:mod:`illusion.detectors.calibration`), nothing beside the runs.
    threshold_evaluations: ClassVar[float] = 0.0

    def __post_init__(self) -> None:
        n = int(self.sensor.n_towers)
        if n < 3:
            raise InputError(
                "kind", f"the residual detector needs at least 3 towers (a fix of {n} has none)"
            )
        if self.sensor.noise.is_none:
            raise InputError(
                "kind",
                "the residual detector weighs the readings by the receiver's noise model: set "
                "[world] noise or [receiver] noise",
            )
        if math.isnan(self.threshold) and self.calibration != PENDING:
            object.__setattr__(self, "threshold", chi2_threshold(self.false_alarm, n - 2))

    def detector_input(self, record: Any) -> float | None:
        """The weighted residual of the ML fix of the stage's readings (``None``: no fix)."""
        if self.reuse_fix:
            istate = record.istate
            return None if istate.is_empty else float(istate.residual)
        fix = ml_fix(self.sensor, np.asarray(record.measurement, dtype=float))
        return None if fix.x is None else float(fix.residual)

    def statistic(self, record: Any) -> float | None:
        if self.calibration == PENDING:
            raise InputError(
                "threshold",
                f"the residual detector {self.name!r} is not calibrated: build it with "
                "illusion.config.build.build_detectors(scenario, receiver)",
            )
        return self.detector_input(record)

    def settings(self) -> dict[str, Any]:
        """What, beside the honest runs, determines the calibrated threshold."""
        return {"kind": self.kind, "false_alarm": self.false_alarm}

    def threshold_from(self, inputs: Sequence[np.ndarray]) -> float:
        """The empirical quantile of the honest residuals: :func:`quantile_threshold`."""
        return quantile_threshold(inputs, self.false_alarm)

    def largest(self, inputs: Sequence[np.ndarray]) -> float:
        """The largest pooled honest residual (0 when none): the quantile never exceeds it."""
        arrays = [np.asarray(x, dtype=float) for x in inputs if np.size(x)]
        return max((float(a.max()) for a in arrays), default=0.0)

    def calibrated(self, threshold: float, calibration: str) -> ResidualDetector:
        return ResidualDetector(
            self.name, self.sensor, self.false_alarm, threshold, calibration, self.reuse_fix
        )


def quantile_threshold(inputs: Sequence[np.ndarray], false_alarm: float) -> float:
    """The smallest pooled value ``h`` with ``#{x > h} <= false_alarm N`` (the inverted-cdf
    ``1 - false_alarm`` quantile of the ``N`` pooled values)."""
    pooled = np.concatenate([np.asarray(x, dtype=float) for x in inputs])
    if pooled.size == 0:
        raise InputError("false_alarm", "no honest stage to calibrate the residual on")
    return float(np.quantile(pooled, 1.0 - false_alarm, method="inverted_cdf"))


class ResidualFields(OwnFields):
    """The ``residual`` detector's own field."""

    calibrate: bool = Field(
        default=False, description="calibrate the threshold on honest runs (else first order)"
    )


def build_residual(section: Any, receiver: Any) -> ResidualDetector:
    alpha = rate_needed(section, "residual")
    reuse = isinstance(receiver, LeastSquaresReceiver)
    calibration = PENDING if section.options["calibrate"] else FIRST_ORDER
    return ResidualDetector(
        section.name, receiver.sensor, alpha, calibration=calibration, reuse_fix=reuse
    )


register(
    "detector",
    "residual",
    build_residual,
    schema=ResidualFields,
    requires={"false_alarm": "a per-stage false-alarm rate (it sets the threshold)"},
    summary="weighted residual of the ML fix > chi2_(n-2) quantile (first order; RAIM-like)",
)
