"""Signal laws: how the intensity a receiver measures falls with distance from a tower.

A law is ``r = intensity(s, d^2)``, increasing in the source intensity ``s`` and decreasing in
the squared distance ``d^2``, with its inverse in ``d^2``. The world transmits by its law (the
truth); each agent's sensor model has its own law (its belief), which may be another one. The
trilateration (Prop. circles) and the producer's map of eq. (Istate_to_intensity) use only
the three methods below, so a new law is one new class registered under its name.

The paper's law is eq. (intensity_calibrated), ``r = s / (1 + d^2)`` (:data:`CALIBRATED`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from illusion.registry import register

__all__ = ["CALIBRATED", "CalibratedLaw", "SignalLaw"]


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


#: The paper's law.
CALIBRATED = CalibratedLaw()

register("law", "calibrated", lambda section: CALIBRATED, summary="r = s / (1 + d^2) (the paper)")
