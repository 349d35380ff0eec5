"""Signal laws: how the intensity a receiver measures falls with distance from a tower.

A law is ``r = intensity(s, d^2)``, increasing in the source intensity ``s`` and decreasing in
the squared distance ``d^2``, with its inverse in ``d^2``. The world transmits by its law (the
truth); each agent's sensor model has its own law (its belief), which may be another one. The
trilateration (Prop. circles) and the producer's map of eq. (Istate_to_intensity) use only
the three methods below, so a new law is one new class registered under its name.

The paper's law is eq. (intensity_calibrated), ``r = s / (1 + d^2)`` (:data:`CALIBRATED`).
Beyond the paper: free space ``r = s / d^2`` (:class:`FreeSpaceLaw`) and log-distance path loss
``r_dB = s_dB - 10 n log10(max(d, d0) / d0)`` (:class:`LogDistanceLaw`), the standard RSS
model. Every law also gives ``d r / d(d^2)`` (:meth:`SignalLaw.slope`), what the estimators'
Jacobians and the Fisher information need.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from illusion.errors import InputError
from illusion.registry import register

__all__ = ["CALIBRATED", "CalibratedLaw", "FreeSpaceLaw", "LogDistanceLaw", "SignalLaw"]


class SignalLaw:
    """A signal law. Subclasses are frozen dataclasses and define the three maps.

    Attributes
    ----------
    name : str
        The registered name (``[world] law``).
    offset : float
        The constant ``c`` of the round-off model ``|delta d^2| <~ eps (c + d^2)`` of the
        perceived squared distances (1 for the paper's law, whose ``1 + d^2`` carries an
        absolute ``eps``; 0 for a law with ``d^2`` relative precision).
    """

    name: str = ""
    offset: float = 0.0

    @property
    def amplification(self) -> float:
        """``a >= 1``: the law's factor in the round-off model of the perceived squared
        distances, ``|delta d^2| <~ eps a (offset + d^2)`` per rounding.

        The chain iota -> s (eq. Istate_to_intensity) -> r (eq. extr_sensor_map) -> d^2 (the
        inverse, :meth:`squared_distance`) rounds each quantity to a relative ``eps``. A
        relative change ``rho`` of a reading moves the squared distance it says by
        ``r |d(d^2)/dr| rho``, and the squared distances' own rounding moves it by
        ``(offset + d^2) rho``; ``a`` is the larger of the two over ``(offset + d^2) rho``:
        1 for the paper's law (``r |d(d^2)/dr| = 1 + d^2``) and free space (``d^2``).
        """
        return 1.0

    def conditioning(self) -> str | None:
        """Why :attr:`amplification` exceeds 1, in the law's own terms (``None`` if it
        does not), for the messages of a run whose precision the law loses."""
        return None

    def unresolved(self) -> str | None:
        """Why float64 cannot evaluate this law at all (a parameter whose square underflows,
        say), or ``None``."""
        return None

    def flat(self, source: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Which readings ``r`` of ``source`` say no distance, only a region (a law flat
        there), ``(n_towers,) bool array``; none for a strictly decreasing law.

        A flat reading's preimage is the disc of radius ``sqrt(squared_distance(source, r))``
        about its tower (every distance up to the flat region's edge reads the same), not
        that circle: the trilateration intersects such discs with the other readings'
        circles (:meth:`illusion.world.sensing.CalibratedSensor.trilaterate`)."""
        return np.zeros(np.shape(r), dtype=bool)

    def intensity(self, source: np.ndarray, d2: np.ndarray) -> np.ndarray:
        """``r^(i)`` from the source intensities ``s^(i)`` and squared distances ``d_i^2``.

        ``source, d2 : (n_towers,) arrays`` -> ``(n_towers,) array``.
        """
        raise NotImplementedError

    def squared_distance(self, source: np.ndarray, r: np.ndarray) -> np.ndarray:
        """The inverse in ``d^2``: the squared distances at which ``source`` reads ``r``.

        May be negative or not finite for readings no distance gives (the caller refuses them).
        """
        raise NotImplementedError

    def source_for(self, source: np.ndarray, d2_true: np.ndarray, d2_believed: np.ndarray):
        """Eq. (Istate_to_intensity) under this law: the intensities ``s'`` with
        ``intensity(s', d2_true) = intensity(source, d2_believed)``, ``(n_towers,) array``."""
        raise NotImplementedError

    def slope(self, source: np.ndarray, d2: np.ndarray) -> np.ndarray:
        """``d r / d(d^2)`` at ``(source, d2)``, ``(n_towers,) array`` (negative)."""
        raise NotImplementedError

    def source_for_reading(self, r: np.ndarray, d2: np.ndarray) -> np.ndarray:
        """The source intensities read as ``r`` at squared distances ``d2``: ``r / intensity(1,
        d2)`` (every law here is linear in the source intensity), ``(n_towers,) array``."""
        return r / self.intensity(np.ones_like(d2), d2)


@dataclass(frozen=True)
class CalibratedLaw(SignalLaw):
    """Eq. (intensity_calibrated): ``r = s / (1 + d^2)``."""

    name: str = "calibrated"
    offset: float = 1.0

    def intensity(self, source, d2):
        return source / (1.0 + d2)

    def squared_distance(self, source, r):
        return source / r - 1.0

    def source_for(self, source, d2_true, d2_believed):
        """``s_c (1 + ||t - omega^r||^2) / (1 + ||t - iota^r||^2)``."""
        return source * (1.0 + d2_true) / (1.0 + d2_believed)

    def slope(self, source, d2):
        return -source / (1.0 + d2) ** 2


@dataclass(frozen=True)
class FreeSpaceLaw(SignalLaw):
    """Free-space (Friis) spreading: ``r = s / d^2``, singular at the tower itself.

    ``d^2`` comes back with relative precision (``offset = 0``).
    """

    name: str = "free-space"
    offset: float = 0.0

    def intensity(self, source, d2):
        return source / d2

    def squared_distance(self, source, r):
        return source / r

    def source_for(self, source, d2_true, d2_believed):
        """``s_c ||t - omega^r||^2 / ||t - iota^r||^2``."""
        return source * d2_true / d2_believed

    def slope(self, source, d2):
        return -source / d2**2


@dataclass(frozen=True)
class LogDistanceLaw(SignalLaw):
    """Log-distance path loss: ``r_dB = s_dB - 10 n log10(max(d, d0) / d0)``.

    In linear units ``r = s (max(d^2, d0^2) / d0^2)^(-n/2)``: the source intensity ``s`` is
    what is read at the reference distance ``d0`` and anywhere closer (the law is flat inside
    ``d0``, so a reading there says only "within ``d0``": :meth:`flat`; :meth:`squared_distance`
    then gives ``d0^2``, the edge, and a reading above ``s`` is refused). What this means in a
    scene: a robot *truly* within ``d0`` of a tower changes nothing for an omniscient producer
    (:meth:`source_for` divides by the flat attenuation, 1, and the reading is still the one
    of the believed point); a *believed* point within ``d0`` reads as ``s``, whose preimage
    is the disc: the paper's receivers locate the believed point where the other towers'
    circles meet in it once (a run ends ``numerical`` where they leave two points or an arc
    in it: no point I-state; :meth:`illusion.world.sensing.CalibratedSensor.trilaterate`),
    and the estimators see no gradient from that tower (:meth:`slope` is 0 there). ``n = 2``,
    ``d0 = 1`` differs from the paper's ``s / (1 + d^2)`` only near the towers. ``d^2``
    comes back with relative precision (``offset = 0``).

    Parameters
    ----------
    exponent : float
        The path-loss exponent ``n > 0`` (2 in free space, 2..4 indoors and in cities).
    reference_distance : float
        ``d0 > 0``, in the scene's length unit.
    """

    exponent: float = 2.0
    reference_distance: float = 1.0
    name: str = "log-distance"
    offset: float = 0.0

    def __post_init__(self) -> None:
        for field_name in ("exponent", "reference_distance"):
            value = getattr(self, field_name)
            if isinstance(value, bool) or not (
                isinstance(value, (int, float)) and np.isfinite(value) and value > 0
            ):
                raise InputError(field_name, f"must be a finite number > 0, got {value!r}")

    @functools.cached_property
    def inverse_exponent(self) -> tuple[float, float]:
        """``2 / n`` as ``(hi, lo)``: ``hi = fl(2 / n)`` and ``lo`` the rest, ``2 / n - hi``,
        rounded once (computed exactly in rationals): :meth:`squared_distance` raises to
        ``hi`` and corrects by ``lo``, so that ``d^2``'s round-off does not grow with
        ``ln(d^2 / d0^2)`` (the condition number of ``m^p`` in ``p``)."""
        hi = 2.0 / self.exponent
        return hi, float(Fraction(2) / Fraction(self.exponent) - Fraction(hi))

    @property
    def amplification(self) -> float:
        """``max(1, 2 / n)``: ``d^2 = d0^2 (s / r)^(2/n)`` has ``r |d(d^2)/dr| = (2/n) d^2``,
        so an exponent below 2 makes the inverse amplify the readings' round-off ``2/n``-fold
        (near 0 the intensity all but ignores the distance)."""
        return max(1.0, 2.0 / self.exponent)

    def conditioning(self) -> str | None:
        if self.exponent >= 2.0:
            return None
        return (
            f"the log-distance law with exponent n = {self.exponent:g} amplifies the readings' "
            f"round-off 2/n = {2.0 / self.exponent:.3g}-fold (d^2 = d0^2 (s / r)^(2/n))"
        )

    def unresolved(self) -> str | None:
        """``d0^2`` must be a normal float64 (``d0 >=`` :data:`MIN_REFERENCE_DISTANCE`):
        below, it is rounded to a few digits or to 0, and the law's every reading with it."""
        if self.reference_distance**2 >= SMALLEST_NORMAL:
            return None
        return (
            f"the log-distance law's reference distance d0 = {self.reference_distance:g} is "
            f"below {MIN_REFERENCE_DISTANCE:.3g}: d0^2 = {self.reference_distance**2:.3g} is "
            "not a normal float64, and its readings lose their precision"
        )

    def _attenuation(self, d2):
        """``(max(d^2, d0^2) / d0^2)^(-n/2)``."""
        d02 = self.reference_distance**2
        return (np.maximum(d2, d02) / d02) ** (-0.5 * self.exponent)

    def intensity(self, source, d2):
        return source * self._attenuation(d2)

    def squared_distance(self, source, r):
        """``d0^2 (s / r)^(2 / n)`` for ``r <= s``. A reading above the source intensity
        (beyond :data:`ABOVE_SOURCE_RTOL`, round-off) is one no distance gives (the law is
        flat at ``s`` within ``d0``): it comes back as ``s / r - 1 < 0``, refused by the
        trilateration as above calibration, like the paper's law does. A reading of ``s``
        itself says only "within ``d0``"; it comes back as ``d0^2``, the disc's edge."""
        ratio = source / r
        m = np.maximum(ratio, 1.0)
        hi, lo = self.inverse_exponent
        # m^(2/n) = m^hi m^lo with m^lo = 1 + lo ln m to within (lo ln m)^2: the rounding of
        # 2/n alone would reach d^2 amplified by ln(d^2 / d0^2) (4.6 eps at d = 100 d0).
        d2 = self.reference_distance**2 * (m**hi * (1.0 + lo * np.log(m)))
        return np.where(ratio >= 1.0 - ABOVE_SOURCE_RTOL, d2, ratio - 1.0)

    def flat(self, source, r):
        """A reading of ``s`` itself (to :data:`ABOVE_SOURCE_RTOL`): within ``d0``."""
        ratio = np.asarray(source, dtype=float) / np.asarray(r, dtype=float)
        return np.abs(ratio - 1.0) <= ABOVE_SOURCE_RTOL

    def source_for(self, source, d2_true, d2_believed):
        """``s_c (max(d_true, d0) / max(d_believed, d0))^n``."""
        return source * self._attenuation(d2_believed) / self._attenuation(d2_true)

    def slope(self, source, d2):
        d02 = self.reference_distance**2
        inside = d2 < d02
        slope = -0.5 * self.exponent * source * self._attenuation(d2) / np.maximum(d2, d02)
        return np.where(inside, 0.0, slope)


#: The smallest normal float64 (2.2e-308). A reading or a source intensity below it is
#: subnormal or zero: it has lost relative precision (a reading of 0 is one that underflowed:
#: positive sources at finite distances never read 0), so a run that meets one has lost its
#: precision; it has not met an illusion it can catch.
SMALLEST_NORMAL = float(np.finfo(float).tiny)

#: The smallest log-distance reference distance float64 evaluates: ``d0^2`` is then a normal
#: number (``sqrt(2.2e-308) = 1.5e-154``).
MIN_REFERENCE_DISTANCE = math.sqrt(SMALLEST_NORMAL)

#: A log-distance reading within this relative amount above the source intensity is
#: round-off of a reading at ``d0`` or closer (as ``CALIBRATION_RTOL`` of the trilateration).
ABOVE_SOURCE_RTOL = 1e-12

#: The paper's law.
CALIBRATED = CalibratedLaw()

#: The free-space law (it holds no parameter).
FREE_SPACE = FreeSpaceLaw()


def _log_distance(section) -> LogDistanceLaw:
    """The law from a section's ``exponent`` and ``reference_distance`` (defaults 2 and 1)."""
    exponent = getattr(section, "exponent", None)
    d0 = getattr(section, "reference_distance", None)
    return LogDistanceLaw(2.0 if exponent is None else exponent, 1.0 if d0 is None else d0)


register("law", "calibrated", lambda section: CALIBRATED, summary="r = s / (1 + d^2) (the paper)")
register("law", "free-space", lambda section: FREE_SPACE, summary="r = s / d^2")
register(
    "law",
    "log-distance",
    _log_distance,
    summary="r_dB = s_dB - 10 n log10(max(d, d0) / d0)",
)
