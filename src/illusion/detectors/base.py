"""What the detectors share: their own-field schemas' base, the chi-square quantile, the NIS.

A detector (the protocol :class:`illusion.loop.Detector`) is a statistic of each stage's
record and a threshold; an alarm is ``statistic > threshold``. Its ``calibration`` says where
the threshold came from (:data:`CLOSED_FORM`, :data:`FIRST_ORDER`, :data:`DETERMINISTIC`, or
``"simulation (K runs, S stages)"``, :mod:`illusion.detectors.calibration`; :data:`PENDING`
until then).

SciPy is imported inside the functions that need it (``illusion check`` loads this package
and must not load SciPy).
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict

from illusion.errors import InputError

__all__ = [
    "CLOSED_FORM",
    "DETERMINISTIC",
    "FIRST_ORDER",
    "PENDING",
    "OwnFields",
    "chi2_threshold",
    "innovations_needed",
    "nis_of",
    "rate_needed",
]

#: The threshold is an exact quantile of the statistic's distribution under no attack.
CLOSED_FORM = "closed form"
#: The threshold is the quantile of the statistic's first-order distribution.
FIRST_ORDER = "closed form (first order)"
#: No probability: the test is a set membership (``false_alarm`` is ``None``).
DETERMINISTIC = "deterministic (no false-alarm rate)"
#: Not yet calibrated (``build_detectors`` calibrates it by simulation).
PENDING = "pending"


class OwnFields(BaseModel):
    """Base of a detector kind's own fields (``[[detectors]]`` keys beyond the shared ones)."""

    model_config = ConfigDict(extra="forbid", frozen=True)


def chi2_threshold(false_alarm: float, dof: int) -> float:
    """``h = chi2.ppf(1 - false_alarm, dof)``, computed as the inverse survival function
    ``chi2.isf(false_alarm, dof)`` (the same quantile, without rounding ``1 - alpha``):
    ``P(chi2_dof > h) = false_alarm``.

    Raises
    ------
    InputError
        At ``false_alarm`` outside (0, 1).
    """
    from scipy.stats import chi2

    if isinstance(false_alarm, bool) or not (
        isinstance(false_alarm, (int, float)) and 0.0 < false_alarm < 1.0
    ):
        raise InputError("false_alarm", f"must be a number in (0, 1), got {false_alarm!r}")

    return float(chi2.isf(false_alarm, dof))


def rate_needed(section: Any, kind: str) -> float:
    """The section's ``false_alarm``; a test with a threshold from a rate needs one."""
    alpha = section.false_alarm
    if alpha is None:
        raise InputError(
            "false_alarm",
            f"the {kind!r} detector sets its threshold from a per-stage false-alarm rate: "
            "give false_alarm (e.g. 1e-3)",
        )
    return float(alpha)


def innovations_needed(receiver: Any, kind: str) -> int:
    """The number of towers ``n`` of a receiver whose I-state carries a Kalman innovation
    (``nu_k``, ``S_k``: :class:`~illusion.receivers.kalman.KalmanBelief`); else an error at
    ``kind``."""
    if not hasattr(receiver, "prediction"):
        model = getattr(receiver, "model", type(receiver).__name__)
        raise InputError(
            "kind",
            f"the {kind!r} detector tests a Kalman filter's innovation; the {model!r} receiver "
            "has none (use [receiver] model = 'kalman', or the 'residual' or 'gate' detector)",
        )
    return int(receiver.sensor.n_towers)


def nis_of(record: Any) -> float | None:
    """``nu_k^T S_k^-1 nu_k`` of the stage's I-state (``None``: no innovation, at stage 1 or
    for an empty I-state). A NaN is passed on (the loop ends the run ``numerical``)."""
    nis = getattr(record.istate, "nis", None)
    return None if nis is None else float(nis)
