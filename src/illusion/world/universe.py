"""The universe (the truth): the extrinsic model ``(Omega, f-bar, U, h-bar^r, Y^r)`` of Sec.
problem_desc.

The world is separate from every agent's model of it: it holds the towers, their TRUE
calibration, the signal law the towers really follow, and the robot's true position and the
intensities the towers transmit. Each receiver and producer carries its own sensor model
(:class:`~illusion.world.sensing.CalibratedSensor`), which may differ from the world (another
law, a miscalibration). Any randomness of the world (measurement noise, motion noise) is
drawn here, each source from its own ``numpy.random.Generator`` (the streams of
:func:`illusion.config.build.seed_streams`); a source that is off draws nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from illusion.errors import InputError, NumericalError
from illusion.world.laws import CALIBRATED, SMALLEST_NORMAL, SignalLaw
from illusion.world.noise import NO_NOISE, NoiseModel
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
        The measurement noise's stream (the paper's world draws none).
    noise : NoiseModel, optional
        The noise on every measured intensity; none by default (the paper).
    motion_noise : float, optional
        Standard deviation per axis of the robot's true motion: ``omega^r += u^r + w``,
        ``w ~ N(0, motion_noise^2 I)``; 0 by default (the paper).
    motion_rng : numpy.random.Generator, optional
        The motion noise's stream (needed when ``motion_noise > 0``).
    """

    towers: np.ndarray
    position: np.ndarray
    intensity: np.ndarray
    calibration: np.ndarray | None = None
    law: SignalLaw = CALIBRATED
    rng: np.random.Generator | None = field(default=None, repr=False)
    noise: NoiseModel = NO_NOISE
    motion_noise: float = 0.0
    motion_rng: np.random.Generator | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.calibration is None:
            self.calibration = np.array(self.intensity, dtype=float)
        if not (np.isfinite(self.motion_noise) and self.motion_noise >= 0):
            raise InputError(
                "motion_noise", f"must be a finite number >= 0, got {self.motion_noise!r}"
            )
        if not self.noise.is_none and self.rng is None:
            raise InputError("rng", "a noisy world needs its generator (rng)")
        if self.motion_noise > 0 and self.motion_rng is None:
            raise InputError("motion_rng", "motion noise needs its generator (motion_rng)")

    def sensor_map(self) -> np.ndarray:
        """Eq. (extr_sensor_map): ``h-bar^r(omega) = y``, what is measured at ``omega^r``.

        Returns
        -------
        y : (n_towers,) array
            ``r^(i)`` by the world's law from the *actual* ``s^(i)`` at the true position,
            perturbed by the world's noise (one draw per tower from :attr:`rng`).

        Raises
        ------
        NumericalError
            An intensity ``s^(i)``, an exact reading ``r^(i)`` or the attenuation ``r^(i) /
            s^(i)`` in ``[0, 2.2e-308)`` (:data:`~illusion.world.laws.SMALLEST_NORMAL`):
            float64 underflowed, and what is measured has lost its precision (an exact
            reading of a positive source is positive).
        """
        r = received_intensity(self.towers, self.intensity, self.position, self.law)
        s = np.asarray(self.intensity, dtype=float)
        # min r >= tiny max s bounds every attenuation r_i / s_i below by tiny: one test for
        # the common case, the exact one (naming the tower) only when it fails.
        r_min = r.min()
        if not (
            s.min() >= SMALLEST_NORMAL
            and r_min >= SMALLEST_NORMAL
            and r_min >= SMALLEST_NORMAL * s.max()
        ):
            why = self._underflow(s, r)  # NaN and negative values are the caller's to refuse
            if why is not None:
                raise NumericalError(why)
        if self.noise.is_none:
            return r
        return self.noise.sample(r, self.rng)

    def _underflow(self, s: np.ndarray, r: np.ndarray) -> str | None:
        """Which intensity ``s``, exact reading ``r`` or attenuation ``r / s`` underflows
        float64, naming the tower (1-based); ``None`` if none does."""
        with np.errstate(all="ignore"):
            attenuation = r / s
        for what, symbol, values in (
            ("intensity", "s^({i})", s),
            ("reading", "r^({i})", r),
            ("attenuation", "r^({i}) / s^({i})", attenuation),
        ):
            small = np.flatnonzero((values >= 0) & (values < SMALLEST_NORMAL))
            if small.size == 0:
                continue
            i = int(small[0])
            d = float(np.hypot(*(self.towers[i] - self.position)))
            cause = self.law.unresolved()
            return (
                f"the world's {what} of tower {i + 1} underflows float64: "
                f"{symbol.format(i=i + 1)} = "
                f"{float(values[i])!r}, below {SMALLEST_NORMAL:.3g} (the smallest normal "
                f"number), from s^({i + 1}) = {float(s[i])!r} at distance {d:.6g} by the "
                f"{self.law.name} law" + (f" ({cause})" if cause else "")
            )
        return None

    def transition(self, u_r: np.ndarray, intensity_next: np.ndarray) -> None:
        """Eq. (UTF): ``omega^r += u^r (+ w)``; the towers transmit ``omega^t_{k+1}`` next."""
        if self.motion_noise > 0:
            u_r = u_r + self.motion_noise * self.motion_rng.standard_normal(2)
        self.position = self.position + u_r
        self.intensity = intensity_next
