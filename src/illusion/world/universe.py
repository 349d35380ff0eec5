"""The universe: the extrinsic model ``(Omega, f-bar, U, h-bar^r, Y^r)`` of Sec. problem_desc."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from illusion.world.sensing import received_intensity


@dataclass
class Universe:
    """Universe state ``omega = (omega^r, omega^t)``: receiver position and source intensities.

    The towers are fixed in the world; only their intensities change.

    Attributes
    ----------
    towers : (n_towers, 2) array
        ``t^(i)``.
    position : (2,) array
        ``omega^r``.
    intensity : (n_towers,) array
        ``omega^t = (s^(1), .., s^(n))``.
    """

    towers: np.ndarray
    position: np.ndarray
    intensity: np.ndarray

    def sensor_map(self) -> np.ndarray:
        """Eq. (extr_sensor_map): ``h-bar^r(omega) = y``, what is measured at ``omega^r``.

        Returns
        -------
        y : (n_towers,) array
            ``r^(i) = s^(i) / (1 + ||t^(i) - omega^r||^2)`` with the *actual* ``s^(i)``.
        """
        return received_intensity(self.towers, self.intensity, self.position)

    def transition(self, u_r: np.ndarray, u_t: np.ndarray) -> None:
        """Eq. (UTF): ``omega^r += u^r``, ``omega^t += u^t``."""
        self.position = self.position + u_r
        self.intensity = self.intensity + u_t
