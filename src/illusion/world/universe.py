"""The universe (the truth): the extrinsic model ``(Omega, f-bar, U, h-bar^r, Y^r)`` of Sec.
problem_desc.

The world is separate from every agent's model of it: it holds the towers, their TRUE
calibration, the signal law the towers really follow, and the robot's true position and the
intensities the towers transmit. Each receiver and producer carries its own sensor model
(:class:`~illusion.world.sensing.CalibratedSensor`), which may differ from the world (another
law, a miscalibration). Any randomness of a run (measurement or motion noise, in later
worlds) is drawn here, from the one ``numpy.random.Generator`` the world is given.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from illusion.world.laws import CALIBRATED, SignalLaw
from illusion.world.sensing import received_intensity

__all__ = ["Universe"]


@dataclass
class Universe:
    """Universe state ``omega = (omega^r, omega^t)`` with the world's physics.

    The towers are fixed in the world; only their intensities change.

    Attributes
    ----------
    towers : (n_towers, 2) array
        ``t^(i)``.
    position : (2,) array
        ``omega^r``.
    intensity : (n_towers,) array
        ``omega^t = (s^(1), .., s^(n))``.
    calibration : (n_towers,) array, optional
        The towers' true ``s_c^(i)`` (what they transmit when nobody interferes); defaults to
        the initial ``intensity``.
    law : SignalLaw
        The true signal law; the paper's by default.
    rng : numpy.random.Generator, optional
        The world's only source of randomness (the paper's world draws none).
    """

    towers: np.ndarray
    position: np.ndarray
    intensity: np.ndarray
    calibration: np.ndarray | None = None
    law: SignalLaw = CALIBRATED
    rng: np.random.Generator | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.calibration is None:
            self.calibration = np.array(self.intensity, dtype=float)

    def sensor_map(self) -> np.ndarray:
        """Eq. (extr_sensor_map): ``h-bar^r(omega) = y``, what is measured at ``omega^r``.

        Returns
        -------
        y : (n_towers,) array
            ``r^(i)`` by the world's law from the *actual* ``s^(i)`` at the true position.
        """
        return received_intensity(self.towers, self.intensity, self.position, self.law)

    def transition(self, u_r: np.ndarray, intensity_next: np.ndarray) -> None:
        """Eq. (UTF): ``omega^r += u^r``; the towers transmit ``omega^t_{k+1}`` next."""
        self.position = self.position + u_r
        self.intensity = intensity_next
