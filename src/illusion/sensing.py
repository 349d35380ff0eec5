"""Sensor models: the calibrated intensity law, the universe's sensor map and trilateration.

Symbols as in the paper: tower positions ``t^(i)``, calibration intensities ``s_c^(i)``,
actual source intensities ``s^(i)`` (part of the universe state ``omega^t``), measured
intensities ``r^(i)`` (the observation ``y``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from illusion.errors import ScenarioError

#: Relative tolerance of the circle test of Prop. (circles): an intersection point ``x`` is
#: accepted when every ``| ||x - t^(i)|| - d_i |`` is at most ``CIRCLE_RTOL * (1 + max_i d_i)``.
#: Round-off in the exact round trip is ~1e-13 of the scale; spoofed observations that are
#: off by more than a millionth of the scene's size are inconsistent.
CIRCLE_RTOL = 1e-6

#: ``r^(i) > s_c^(i) (1 + CALIBRATION_RTOL)`` is "above calibration"; closer is round-off.
CALIBRATION_RTOL = 1e-12

#: Towers whose layout has a singular value below this fraction of its largest are collinear.
GENERAL_POSITION_RTOL = 1e-9


def received_intensity(towers: np.ndarray, source: np.ndarray, position: np.ndarray) -> np.ndarray:
    """Intensity measured at ``position`` from sources of intensity ``source``.

    ``r^(i) = s^(i) / (1 + ||t^(i) - x||^2)``: eq. (intensity_calibrated) when ``source`` is
    the calibration ``s_c`` (the receiver's model ``h^r``), eq. (extr_sensor_map) when it is
    the actual intensity ``omega^t`` (the universe's ``h-bar^r``).

    Parameters
    ----------
    towers : (n_towers, 2) array
    source : (n_towers,) array
    position : (2,) array

    Returns
    -------
    r : (n_towers,) array
    """
    d2 = np.sum((towers - position) ** 2, axis=1)
    return source / (1.0 + d2)


def check_general_position(towers: np.ndarray, path: str = "towers.positions") -> None:
    """Refuse tower layouts for which Prop. (circles) does not give a unique point.

    Raises :class:`ScenarioError` when fewer than 3 towers are given, when two towers
    coincide, or when all towers lie on one line (then two mirror points share every
    distance, and trilateration is ambiguous).

    Parameters
    ----------
    towers : (n_towers, 2) array
    """
    towers = np.asarray(towers, dtype=float)
    if towers.ndim != 2 or towers.shape[1] != 2:
        raise ScenarioError(path, f"expected an (n_towers, 2) array, got shape {towers.shape}")
    n = towers.shape[0]
    if n < 3:
        raise ScenarioError(path, f"at least 3 towers are needed for trilateration, got {n}")
    if not np.all(np.isfinite(towers)):
        raise ScenarioError(path, "tower positions must be finite numbers")
    scale = float(np.max(np.ptp(towers, axis=0)))
    for i in range(n):
        for j in range(i + 1, n):
            if np.linalg.norm(towers[i] - towers[j]) <= GENERAL_POSITION_RTOL * max(scale, 1.0):
                raise ScenarioError(path, f"towers {i} and {j} coincide at {towers[i].tolist()}")
    sv = np.linalg.svd(towers[1:] - towers[0], compute_uv=False)
    if sv[-1] <= GENERAL_POSITION_RTOL * sv[0]:
        raise ScenarioError(
            path, "towers are collinear; trilateration needs towers in general position"
        )


@dataclass(frozen=True)
class CalibratedSensor:
    """The receiver's sensor model ``h^r`` of eq. (intensity_calibrated) and its preimage.

    Parameters
    ----------
    towers : (n_towers, 2) array
        Tower positions ``t^(i)``, at least 3, in general position.
    calibration : (n_towers,) array
        Calibration intensities ``s_c^(i) > 0``.
    rtol : float
        Relative tolerance of the circle test (see :data:`CIRCLE_RTOL`).
    """

    towers: np.ndarray
    calibration: np.ndarray
    rtol: float = CIRCLE_RTOL
    # Precomputed trilateration system (rows i >= 1 minus row 0) and its pseudo-inverse.
    _M_pinv: np.ndarray = field(init=False, repr=False, compare=False)
    _t2: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        towers = np.array(self.towers, dtype=float)
        calibration = np.array(self.calibration, dtype=float)
        check_general_position(towers)
        if calibration.shape != (towers.shape[0],):
            raise ScenarioError(
                "towers.calibration",
                f"expected {towers.shape[0]} numbers (one per tower), got shape "
                f"{calibration.shape}",
            )
        if not np.all(np.isfinite(calibration)) or np.any(calibration <= 0):
            raise ScenarioError("towers.calibration", "calibration intensities must be > 0")
        towers.setflags(write=False)
        calibration.setflags(write=False)
        object.__setattr__(self, "towers", towers)
        object.__setattr__(self, "calibration", calibration)
        M = 2.0 * (towers[1:] - towers[0])
        object.__setattr__(self, "_M_pinv", np.linalg.pinv(M))
        object.__setattr__(self, "_t2", np.sum(towers**2, axis=1))

    @property
    def n_towers(self) -> int:
        return int(self.towers.shape[0])

    def h(self, x: np.ndarray) -> np.ndarray:
        """Eq. (intensity_calibrated): ``r^(i) = s_c^(i) / (1 + ||t^(i) - x||^2)``.

        ``x : (2,) array`` -> ``r : (n_towers,) array``.
        """
        return received_intensity(self.towers, self.calibration, np.asarray(x, dtype=float))

    def radii(self, y: np.ndarray) -> np.ndarray | None:
        """Perceived distances ``d_i = sqrt(s_c^(i) / r^(i) - 1)`` of Prop. (circles).

        Returns ``None`` when some ``r^(i) > s_c^(i)`` (or is not positive and finite): no
        point of the plane has a negative squared distance, the preimage is empty. A reading at
        a tower itself comes back as ``s_c (1 + 1e-16)``; ratios within
        :data:`CALIBRATION_RTOL` of ``s_c`` count as distance 0.
        """
        y = np.asarray(y, dtype=float)
        if y.shape != (self.n_towers,) or not np.all(np.isfinite(y)) or np.any(y <= 0):
            return None
        d2 = self.calibration / y - 1.0
        if np.any(d2 < -CALIBRATION_RTOL):
            return None
        return np.sqrt(np.maximum(d2, 0.0))

    def preimage(self, y: np.ndarray) -> np.ndarray | None:
        """``(h^r)^{-1}(y)``, eq. (ITF_simple_rec) by Prop. (circles): one point or empty.

        Subtracting the first circle's equation from the others gives the linear system
        ``2 (t^(i) - t^(1))^T x = ||t^(i)||^2 - ||t^(1)||^2 - d_i^2 + d_1^2``, of full column
        rank for towers in general position; its least-squares solution is the only candidate.
        It is the preimage only if it lies on every circle to the relative tolerance
        ``rtol * (1 + max_i d_i)``; otherwise the circles do not meet at one point.

        Parameters
        ----------
        y : (n_towers,) array
            Measured intensities ``r^(i)``.

        Returns
        -------
        x : (2,) array, or None for the empty set.
        """
        d = self.radii(y)
        if d is None:
            return None
        d2 = d**2
        rhs = self._t2[1:] - self._t2[0] - d2[1:] + d2[0]
        x = self._M_pinv @ rhs
        misfit = np.abs(np.linalg.norm(self.towers - x, axis=1) - d)
        if np.max(misfit) > self.rtol * (1.0 + np.max(d)):
            return None
        return x

    def intensity_for_istate(self, istate: np.ndarray, position: np.ndarray) -> np.ndarray:
        """Eq. (Istate_to_intensity): source intensities that make ``position`` read as ``istate``.

        ``s^(i) = s_c^(i) (1 + ||t^(i) - omega^r||^2) / (1 + ||t^(i) - iota^r||^2)``
        (the paper prints ``(s^(1), s^(1), s^(1))``; it is ``(s^(1), .., s^(n))``, PAPER-NOTES
        item 5).

        Parameters
        ----------
        istate : (2,) array
            Desired I-state ``iota^r``.
        position : (2,) array
            True receiver position ``omega^r``.

        Returns
        -------
        s : (n_towers,) array
        """
        d2_true = np.sum((self.towers - position) ** 2, axis=1)
        d2_believed = np.sum((self.towers - istate) ** 2, axis=1)
        return self.calibration * (1.0 + d2_true) / (1.0 + d2_believed)

    def istate_for_intensity(
        self, intensity: np.ndarray, position: np.ndarray
    ) -> np.ndarray | None:
        """Inverse of :meth:`intensity_for_istate`: what a receiver at ``position`` believes.

        The universe's sensor map (eq. extr_sensor_map) followed by the preimage.

        Parameters
        ----------
        intensity : (n_towers,) array
        position : (2,) array

        Returns
        -------
        iota : (2,) array, or None when the preimage is empty.
        """
        return self.preimage(received_intensity(self.towers, intensity, position))
