"""Sensor models: the calibrated intensity law, the universe's sensor map and trilateration.

Symbols as in the paper: tower positions ``t^(i)``, calibration intensities ``s_c^(i)``,
actual source intensities ``s^(i)`` (part of the universe state ``omega^t``), measured
intensities ``r^(i)`` (the observation ``y``).

Numerics. The trilateration is solved in coordinates centred on the towers' centroid (an SVD
of the centred tower matrix, whose conditioning is the layout's wherever the scene lies), and
each fix carries a first-order bound on its round-off (:class:`Fix`), about
``eps D^2 / spread`` for a receiver ``D`` from towers of a given spread: the perceived squared
distances ``s_c / r - 1`` keep only ``eps (1 + D^2)`` of absolute precision whatever the
algorithm. Every tolerance is relative to the data (the scene's scale, the fix's bound); the
simulator compares the bound with what the run needs and ends with outcome ``"numerical"``
when it is too big. Scaling the centred coordinates by a power of two would change no digit,
so none is applied.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from illusion.errors import InputError, NumericalError
from illusion.world.laws import CALIBRATED, SMALLEST_NORMAL, SignalLaw
from illusion.world.noise import NO_NOISE, NoiseModel

#: Largest magnitude of a coordinate (tower positions, receiver start and goal, producer
#: goal) and of a bound of ``Theta``. Then every distance is below ``3e9``, ``1 + d^2`` below
#: ``1e19`` and ``s_c (1 + d^2)`` below ``1e119`` (see
#: :data:`~illusion.config.scenario.CALIBRATION_RANGE`), all finite
#: in float64, and a position keeps an absolute precision of ``eps * 1e9 = 2e-7``.
MAX_COORDINATE = 1e9

#: Relative tolerance of the circle test of Prop. (circles): an intersection point ``x`` is
#: accepted when every ``| ||x - t^(i)|| - d_i |`` is at most ``CIRCLE_RTOL * S`` plus the
#: round-off bound of the fix, ``S`` the scene's scale (the largest of the perceived distances
#: and of the towers' distances to their centroid; no absolute floor). Spoofed observations
#: that are off by more than a millionth of the scene's size are inconsistent.
CIRCLE_RTOL = 1e-6

#: ``r^(i) > s_c^(i) (1 + CALIBRATION_RTOL)`` is "above calibration"; closer is round-off.
CALIBRATION_RTOL = 1e-12

#: Tower layouts whose centred positions have ``sigma_min / sigma_max`` below this are refused
#: as (nearly) collinear. Round-off in the perceived squared distances reaches the fix
#: amplified by ``sigma_max / sigma_min`` (see :attr:`Fix.error_bound`); at 1e-4 a point
#: within the towers' extent comes back to ~1e-11 of that extent, five orders of magnitude
#: below the circle test's :data:`CIRCLE_RTOL`, so the simulator's gate and termination tests
#: see round-off, never geometry. Towers 1e-6 (relative) off a line lose ~1e-9 of the scene
#: and are refused.
GENERAL_POSITION_RTOL = 1e-4

#: Two towers closer than this fraction of the towers' extent coincide.
COINCIDENCE_RTOL = 1e-9

#: Machine epsilon of float64.
EPS = float(np.finfo(float).eps)

#: Rounding steps counted in the round-off bound of a fix: each perceived squared distance
#: ``d_i^2 = s_c / r - 1`` carries ``<= ROUNDOFF_STEPS * eps * a (c + d_i^2)`` from the chain
#: iota -> s (eq. Istate_to_intensity) -> r (eq. extr_sensor_map) -> d_i^2 (about 8 roundings),
#: with a factor 2 of margin; ``c`` and ``a`` are the law's
#: :attr:`~illusion.world.laws.SignalLaw.offset` and
#: :attr:`~illusion.world.laws.SignalLaw.amplification` (1 and 1 for the paper's law).
ROUNDOFF_STEPS = 16.0

#: The spacing of float64 near 0 (2^-1074): the absolute precision of any squared distance,
#: added to each one's round-off (a perceived distance 0 would give ``0 / 0`` otherwise).
SUBNORMAL_SPACING = float(np.nextafter(0.0, 1.0))


#: The trilateration's round-off bound (:attr:`Fix.error_bound`) may be at most this fraction
#: of the smallest length a run must resolve: the termination tolerance and the gate's width.
#: Beyond it the run ends with outcome ``"numerical"`` (its tests would read round-off, not
#: the receiver's geometry); a tolerance below :meth:`CalibratedSensor.error_floor` over this
#: fraction is refused when the scenario is validated. A law whose round-off per perceived
#: squared distance, ``ROUNDOFF_STEPS * eps * a`` relative, exceeds this fraction has no
#: first-order bound (the log-distance law with an exponent below ``2 * 16 eps / 1e-3 =
#: 7.1e-12``): every fix it gives has lost its precision.
PRECISION_FRACTION = 1e-3


def law_loses_precision(law: SignalLaw) -> str | None:
    """Why no fix under ``law`` keeps a digit of precision, or ``None``: float64 cannot
    evaluate it (:meth:`~illusion.world.laws.SignalLaw.unresolved`), or its round-off per
    perceived squared distance, ``ROUNDOFF_STEPS * eps * a`` relative
    (:attr:`~illusion.world.laws.SignalLaw.amplification`), exceeds
    :data:`PRECISION_FRACTION`, beyond which no first-order bound holds."""
    unresolved = law.unresolved()
    if unresolved is not None:
        return unresolved
    relative = ROUNDOFF_STEPS * EPS * law.amplification
    if not relative <= PRECISION_FRACTION:
        return (
            f"{law.conditioning() or 'the signal law amplifies its round-off'}: a perceived "
            f"squared distance may be off by {relative:.3g} of itself ({ROUNDOFF_STEPS:g} "
            f"roundings of eps = {EPS:.3g}), beyond {PRECISION_FRACTION:g}: every distance is "
            "lost"
        )
    return None


def received_intensity(
    towers: np.ndarray, source: np.ndarray, position: np.ndarray, law: SignalLaw = CALIBRATED
) -> np.ndarray:
    """Intensity measured at ``position`` from sources of intensity ``source``.

    ``r^(i) = s^(i) / (1 + ||t^(i) - x||^2)`` under the paper's law: eq. (intensity_calibrated)
    when ``source`` is the calibration ``s_c`` (the receiver's model ``h^r``), eq.
    (extr_sensor_map) when it is the actual intensity ``omega^t`` (the universe's ``h-bar^r``).

    Parameters
    ----------
    towers : (n_towers, 2) array
    source : (n_towers,) array
    position : (2,) array
    law : SignalLaw, optional
        The paper's :data:`~illusion.world.laws.CALIBRATED` by default.

    Returns
    -------
    r : (n_towers,) array
    """
    d2 = ((towers - position) ** 2).sum(axis=1)
    return law.intensity(source, d2)


def centred_towers(towers: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The centroid ``c = c_hi + c_lo`` and the centred towers ``T_c = T - 1 c^T``, two-pass.

    The second pass removes the rounding of the first mean (``eps |c|``, as large as the
    layout's own offsets for a small layout far from the origin), so ``T_c`` sums to zero to
    the offsets' own precision and its singular values are the layout's.

    Parameters
    ----------
    towers : (n_towers, 2) array

    Returns
    -------
    c_hi, c_lo : (2,) arrays
    Tc : (n_towers, 2) array
    """
    c_hi = towers.mean(axis=0)
    first = towers - c_hi
    c_lo = first.mean(axis=0)
    return c_hi, c_lo, first - c_lo


def _coincident_pair(towers: np.ndarray, tol: float) -> tuple[int, int] | None:
    """The first pair ``(i, j)``, ``i < j``, of towers within ``tol``, or ``None``.

    Exact duplicates first, by sorting (``O(n log n)``; a k-d tree cannot split identical
    points). Then, up to 256 towers, all pairs at once; beyond, a k-d tree's nearest
    neighbour of every tower (``O(n log n)``): the smallest
    ``i`` with a neighbour within ``tol``, then its smallest such neighbour ``j`` (``j > i``,
    or ``j`` would have been found first).
    """
    order = np.lexsort((towers[:, 1], towers[:, 0]))  # stable: equal rows by index
    ordered = towers[order]
    equal = np.all(ordered[1:] == ordered[:-1], axis=1)
    if equal.any():
        # The first row of each run of equal rows and the next are its two smallest indices.
        starts = np.flatnonzero(equal & ~np.r_[False, equal[:-1]])
        first = starts[np.argmin(order[starts])]
        return int(order[first]), int(order[first + 1])
    if towers.shape[0] <= 256:  # small layouts: all pairs at once, no k-d tree to import
        gap = np.sqrt(np.sum((towers[:, None, :] - towers[None, :, :]) ** 2, axis=2))
        gap[np.tril_indices(towers.shape[0])] = np.inf
        close = np.argwhere(gap <= tol)
        return None if close.size == 0 else (int(close[0, 0]), int(close[0, 1]))
    from scipy.spatial import cKDTree

    tree = cKDTree(towers)
    dist, _ = tree.query(towers, k=2)
    close = np.flatnonzero(dist[:, 1] <= tol)
    if close.size == 0:
        return None
    i = int(close[0])
    j = min(k for k in tree.query_ball_point(towers[i], tol) if k != i)
    return i, int(j)


def check_general_position(towers: np.ndarray, path: str = "towers") -> None:
    """Refuse tower layouts for which Prop. (circles) does not give a well-conditioned point.

    Raises :class:`~illusion.errors.InputError` when fewer than 3 towers are given, when two towers
    coincide (closer than :data:`COINCIDENCE_RTOL` of the towers' extent), or when the towers
    are collinear or so nearly collinear that round-off is amplified beyond what the
    simulator tolerates: ``sigma_min / sigma_max < GENERAL_POSITION_RTOL`` for the singular
    values of the centred tower matrix (a relative, scale- and translation-free criterion).
    Exactly collinear towers leave two mirror points sharing every distance.

    ``O(n log n)`` in the number of towers (an SVD of the ``(n, 2)`` centred matrix and a k-d
    tree for coincidences).

    Parameters
    ----------
    towers : (n_towers, 2) array
    path : str
        The field path for the error.
    """
    towers = np.asarray(towers, dtype=float)
    if towers.ndim != 2 or towers.shape[1] != 2:
        raise InputError(path, f"expected an (n_towers, 2) array, got shape {towers.shape}")
    n = towers.shape[0]
    if n < 3:
        raise InputError(path, f"at least 3 towers are needed for trilateration, got {n}")
    if not np.all(np.isfinite(towers)):
        raise InputError(path, "tower positions must be finite numbers")
    _, _, Tc = centred_towers(towers)
    sv = np.linalg.svd(Tc, compute_uv=False)
    if not np.all(np.isfinite(sv)):
        raise InputError(path, "tower positions are too large: their spread overflows")
    extent = float(np.max(np.linalg.norm(Tc, axis=1)))
    pair = _coincident_pair(towers, COINCIDENCE_RTOL * extent)
    if pair is not None:
        i, j = pair
        raise InputError(path, f"towers {i} and {j} coincide at {towers[i].tolist()}")
    if sv[1] <= 64 * EPS * sv[0]:  # zero up to the round-off of the SVD itself
        raise InputError(
            path, "towers are collinear; trilateration needs towers in general position"
        )
    if sv[1] < GENERAL_POSITION_RTOL * sv[0]:
        raise InputError(
            path,
            f"towers are nearly collinear (sigma_min / sigma_max = {sv[1] / sv[0]:.3g} of the "
            f"centred positions, below {GENERAL_POSITION_RTOL:g}): trilateration would amplify "
            f"round-off {sv[0] / sv[1]:.3g}-fold; spread the towers out",
        )


@dataclass(frozen=True)
class Fix:
    """The result of one trilateration (Prop. circles) with its round-off bound.

    Attributes
    ----------
    point : (2,) array or None
        The preimage ``(h^r)^{-1}(y)``; ``None`` for the empty set.
    error_bound : float
        First-order bound on ``||point - x_exact||`` from floating-point round-off, in the
        scene's length unit: ``ROUNDOFF_STEPS * eps * (sqrt(n) max_i (a (c + d_i^2) + rho_i) /
        sigma_min + ||c|| + ||x - c||)``, ``c`` the towers' centroid, ``rho_i = ||t^(i) - c||^2``
        and ``sigma_min`` the smallest singular value of the centred tower matrix (about
        ``eps D^2 / spread`` for a receiver ``D`` away from towers of a given spread), ``a``
        and ``c`` the law's amplification and offset (:data:`ROUNDOFF_STEPS`). ``inf``
        when the observation is not finite or there is no point.
    scale : float
        The scene's scale ``S`` the circle test is relative to.
    why : str or None
        Why the preimage is empty.
    lost : str or None
        Why float64 does not resolve this preimage (a reading that underflowed, a perceived
        squared distance that overflows, a law that loses every digit), or why the readings
        do not determine one point (:attr:`undetermined`); ``None`` when neither. Such a fix
        has no point, and it is no empty preimage, no illusion caught: the simulator ends the
        run ``numerical`` with this reason.
    undetermined : str or None
        Why the preimage is not one point although it is not empty (two points, an arc, a
        region: a reading of a law's flat region, :meth:`CalibratedSensor.trilaterate`),
        ``None`` otherwise; :attr:`lost` then holds the same reason. A receiver whose I-state
        is one point cannot hold such a preimage (the set-valued receiver holds a set).
    """

    point: np.ndarray | None
    error_bound: float
    scale: float
    why: str | None = None
    lost: str | None = None
    undetermined: str | None = None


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
    law : SignalLaw
        The agent's model of the signal law; the paper's by default.
    noise : NoiseModel
        The agent's model of the measurement noise; none by default (the paper). The
        trilateration ignores it (the paper's receivers assume exact readings); the
        noise-tolerant receivers weigh by it.
    """

    towers: np.ndarray
    calibration: np.ndarray
    rtol: float = CIRCLE_RTOL
    law: SignalLaw = CALIBRATED
    noise: NoiseModel = NO_NOISE
    # The trilateration in centred coordinates: centroid c, pseudo-inverse of T_c (from its
    # SVD), rho_i = ||t^(i) - c||^2 and the singular values of T_c.
    _centroid: np.ndarray = field(init=False, repr=False, compare=False)
    _centroid_lo: np.ndarray = field(init=False, repr=False, compare=False)
    _Tc_pinv: np.ndarray = field(init=False, repr=False, compare=False)
    _rho: np.ndarray = field(init=False, repr=False, compare=False)
    _sv: np.ndarray = field(init=False, repr=False, compare=False)
    _rho_centred: np.ndarray = field(init=False, repr=False, compare=False)
    _extent: float = field(init=False, repr=False, compare=False)
    _sqrt_n: float = field(init=False, repr=False, compare=False)
    _sigma_min: float = field(init=False, repr=False, compare=False)
    _centroid_norm: float = field(init=False, repr=False, compare=False)
    _y_safe: float = field(init=False, repr=False, compare=False)
    _amplification: float = field(init=False, repr=False, compare=False)
    _law_lost: str | None = field(init=False, repr=False, compare=False)
    _may_be_flat: bool = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        towers = np.array(self.towers, dtype=float)
        calibration = np.array(self.calibration, dtype=float)
        check_general_position(towers)
        if calibration.shape != (towers.shape[0],):
            raise InputError(
                "calibration",
                f"expected {towers.shape[0]} numbers (one per tower), got shape "
                f"{calibration.shape}",
            )
        if not np.all(np.isfinite(calibration)) or np.any(calibration <= 0):
            raise InputError("calibration", "calibration intensities must be > 0")
        towers.setflags(write=False)
        calibration.setflags(write=False)
        object.__setattr__(self, "towers", towers)
        object.__setattr__(self, "calibration", calibration)
        centroid, centroid_lo, Tc = centred_towers(towers)
        U, sv, Vt = np.linalg.svd(Tc, full_matrices=False)
        object.__setattr__(self, "_centroid", centroid)
        object.__setattr__(self, "_centroid_lo", centroid_lo)
        object.__setattr__(self, "_Tc_pinv", (Vt.T / sv) @ U.T)
        object.__setattr__(self, "_rho", np.sum(Tc**2, axis=1))
        object.__setattr__(self, "_sv", sv)
        rho = np.sum(Tc**2, axis=1)
        object.__setattr__(self, "_rho_centred", rho - rho.mean())
        object.__setattr__(self, "_extent", float(np.sqrt(rho.max())))
        object.__setattr__(self, "_sqrt_n", math.sqrt(towers.shape[0]))
        object.__setattr__(self, "_sigma_min", float(sv[1]))
        object.__setattr__(self, "_centroid_norm", float(np.linalg.norm(centroid)))
        # Readings above this are normal and give s_c / r <= 1e300: finite, no warning
        # (radii's fast path; a law's inverse may still overflow, which it tests).
        y_safe = max(float(np.max(self.calibration)) / 1e300, SMALLEST_NORMAL)
        object.__setattr__(self, "_y_safe", y_safe)
        object.__setattr__(self, "_amplification", float(self.law.amplification))
        object.__setattr__(self, "_law_lost", law_loses_precision(self.law))
        # A law that keeps SignalLaw's "never flat" needs no test per fix (the paper's path
        # stays as it was, bit for bit); a wrapper's bound method is the wrapped law's.
        flat = getattr(getattr(self.law, "flat", None), "__func__", None)
        object.__setattr__(self, "_may_be_flat", flat is not SignalLaw.flat)

    @property
    def n_towers(self) -> int:
        return int(self.towers.shape[0])

    def h(self, x: np.ndarray) -> np.ndarray:
        """Eq. (intensity_calibrated): ``r^(i) = s_c^(i) / (1 + ||t^(i) - x||^2)``.

        ``x : (2,) array`` -> ``r : (n_towers,) array``.
        """
        return received_intensity(
            self.towers, self.calibration, np.asarray(x, dtype=float), self.law
        )

    @property
    def conditioning(self) -> float:
        """``sigma_max / sigma_min`` of the centred tower matrix (the layout's amplification)."""
        return float(self._sv[0] / self._sv[1])

    def error_floor(self) -> float:
        """The smallest round-off bound any fix of this layout can have (:attr:`Fix.error_bound`
        with every ``d_i = 0`` and ``x = c``): ``ROUNDOFF_STEPS * eps * (sqrt(n) (a c +
        max_i rho_i) / sigma_min + ||c||)``, in the scene's length unit (``a c = 1`` for the
        paper's law)."""
        return (
            ROUNDOFF_STEPS
            * EPS
            * (
                self._sqrt_n
                * (self._amplification * self.law.offset + float(self._rho.max()))
                / self._sigma_min
                + self._centroid_norm
            )
        )

    def radii(self, y: np.ndarray) -> np.ndarray | None:
        """Perceived distances ``d_i = sqrt(s_c^(i) / r^(i) - 1)`` of Prop. (circles).

        Returns ``None`` when some ``r^(i) > s_c^(i)`` (or is not positive and finite): no
        point of the plane has a negative squared distance, the preimage is empty. Also
        ``None`` when a reading is below :data:`~illusion.world.laws.SMALLEST_NORMAL` or the squared
        distance it says overflows (:meth:`why_no_radii` and :meth:`lost_precision` tell which). A
        reading at a tower itself comes back as ``s_c (1 + 1e-16)``; ratios within
        :data:`CALIBRATION_RTOL` of ``s_c`` count as distance 0.
        """
        y = np.asarray(y, dtype=float)
        if y.shape != (self.n_towers,):
            return None
        if y.min() > self._y_safe and y.max() < np.inf:
            # No division by zero or NaN can occur: no errstate needed (it costs more than
            # the arithmetic for a few towers). A law's power may overflow (tested below).
            d2 = self.law.squared_distance(self.calibration, y)
            if not (d2.min() >= -CALIBRATION_RTOL and d2.max() < np.inf):
                return None
            return np.sqrt(np.maximum(d2, 0.0))
        with np.errstate(all="ignore"):
            d2 = self.law.squared_distance(self.calibration, y)
            attenuation = y / self.calibration
        # y and y / s_c normal, y finite, d^2 finite and >= -rtol (NaN compares False).
        if not (
            y.min() >= SMALLEST_NORMAL
            and attenuation.min() >= SMALLEST_NORMAL
            and d2.min() >= -CALIBRATION_RTOL
            and d2.max() < np.inf
        ):
            return None
        return np.sqrt(np.maximum(d2, 0.0))

    def why_no_radii(self, y: np.ndarray) -> str | None:
        """Which reading makes :meth:`radii` empty, naming the tower (1-based), or ``None``.

        A reading no point gives (not finite, negative, above its calibration,
        :meth:`impossible_reading`) first; then one float64 does not resolve
        (:meth:`lost_precision`)."""
        return self.impossible_reading(y) or self.lost_precision(y)

    def impossible_reading(self, y: np.ndarray) -> str | None:
        """Which reading no point of the plane gives, naming the tower (1-based), or ``None``:
        one that is not finite, negative, or above its calibration (``r > s_c``, by more than
        :data:`CALIBRATION_RTOL`). Decided on the reading itself: round-off, however the law
        amplifies it in the distance, cannot make one."""
        y = np.asarray(y, dtype=float)
        if y.shape != (self.n_towers,):
            return f"expected {self.n_towers} measured intensities, got shape {y.shape}"
        for i, r in enumerate(y.tolist()):
            if not math.isfinite(r):
                return f"the measured intensity r^({i + 1}) = {r} is not finite: no preimage"
            if r < 0:
                return f"the measured intensity r^({i + 1}) = {r!r} is not positive: no preimage"
        with np.errstate(all="ignore"):
            d2 = self.law.squared_distance(self.calibration, y)
        for i, v in enumerate(d2.tolist()):
            r, s_c = float(y[i]), float(self.calibration[i])
            if r > 0 and v < -CALIBRATION_RTOL:
                return (
                    "some measured intensity exceeds its calibration (r > s_c): "
                    f"r^({i + 1}) = {r!r} > s_c^({i + 1}) = {s_c!r}: no preimage"
                )
        return None

    def lost_precision(self, y: np.ndarray) -> str | None:
        """Why float64 does not resolve the preimage of the readings ``y`` (``(n_towers,)
        array``), or ``None``: the law loses every digit (:func:`law_loses_precision`), a
        reading or the attenuation ``r / s_c`` it says is below
        :data:`~illusion.world.laws.SMALLEST_NORMAL` (it underflowed: an exact reading is positive,
        and the law's attenuation at that distance is not a normal number), or the squared distance
        a reading says overflows. Naming the tower (1-based)."""
        if self._law_lost is not None:
            return self._law_lost
        y = np.asarray(y, dtype=float)
        with np.errstate(all="ignore"):
            d2 = self.law.squared_distance(self.calibration, y)
            attenuation = y / self.calibration
        rows = zip(y.tolist(), d2.tolist(), attenuation.tolist(), strict=True)
        for i, (r, v, a) in enumerate(rows):
            if 0 <= r < SMALLEST_NORMAL:
                return (
                    f"the measured intensity r^({i + 1}) = {r!r} underflows float64 (below "
                    f"{SMALLEST_NORMAL:.3g}, the smallest normal number): its distance is lost"
                )
            if 0 <= a < SMALLEST_NORMAL:
                return (
                    f"the attenuation r^({i + 1}) / s_c^({i + 1}) = {a!r} that the measured "
                    f"intensity says underflows float64 (below {SMALLEST_NORMAL:.3g}, the "
                    "smallest normal number): its distance is lost"
                )
            if r > 0 and not math.isfinite(v):
                return (
                    f"the squared distance that r^({i + 1}) = {r!r} says, by the "
                    f"{self.law.name} law from s_c^({i + 1}) = {float(self.calibration[i])!r}, "
                    "overflows float64"
                )
        return None

    def trilaterate(self, y: np.ndarray) -> Fix:
        """``(h^r)^{-1}(y)`` by Prop. (circles), in centred coordinates, with its round-off bound.

        With ``c`` the towers' centroid and ``w = x - c``, the circles
        ``||w - (t^(i) - c)||^2 = d_i^2`` minus their mean (``sum_i (t^(i) - c) = 0``) give the
        linear system ``(t^(i) - c)^T w = (rho_i - mean rho - d_i^2 + mean d^2) / 2``, solved in
        least squares through the SVD of the centred tower matrix (its conditioning is the
        layout's, independent of where the scene lies). The solution is the preimage only if it
        lies on every circle to ``rtol * S`` plus its round-off (see :class:`Fix`); otherwise
        the circles do not meet at one point.

        **A law with a flat region** (log-distance within ``d0``: ``r = s`` for every
        ``d <= d0``, :meth:`~illusion.world.laws.SignalLaw.flat`). Prop. (circles) reads
        reading ``i`` as the circle ``{x : ||x - t^(i)|| = d_i}``, because the law is strictly
        decreasing in ``d``, so ``h_i(x) = r_i`` has the one solution ``d_i``. Where the law is
        flat its solutions are every ``d <= d_i`` (``d_i`` the edge of the flat region, what
        :meth:`~illusion.world.laws.SignalLaw.squared_distance` gives), so reading ``i``'s
        preimage is the disc ``{x : ||x - t^(i)|| <= d_i}``. The preimage of ``y`` is the
        intersection of the readings' preimages (``_flat_preimage``):

            (h^r)^{-1}(y) = (cap_{i not flat} circle_i) cap (cap_{j flat} disc_j),

        with the same round-off allowance for a disc as for a circle (inside when
        ``||x - t^(j)|| - d_j`` is at most the allowance a circle's misfit has). Then: with 3
        or more non-flat towers in general position, the least-squares point of their circles
        (as above), kept if it lies on them and in every disc; with 2 (or non-flat towers
        that are collinear), the two points where two of their circles meet, kept if on every
        other circle and in every disc; with fewer, an arc or a region unless empty. The
        preimage is then empty (:attr:`Fix.why`: the receiver has caught an inconsistency),
        one point, or more than one point (:attr:`Fix.undetermined`: plausible, since it is
        not empty, but no point I-state: the run ends ``numerical`` with this reason).

        Parameters
        ----------
        y : (n_towers,) array
            Measured intensities ``r^(i)``.
        """
        d = self.radii(y)
        extent = self._extent
        if d is None:
            why = self.impossible_reading(y)
            if why is not None:
                return Fix(None, float("inf"), extent, why)
            lost = self.lost_precision(y)
            return Fix(None, float("inf"), extent, lost, lost)
        if self._law_lost is not None:
            return Fix(None, float("inf"), extent, self._law_lost, self._law_lost)
        if self._may_be_flat:
            flat = np.asarray(self.law.flat(self.calibration, np.asarray(y, dtype=float)))
            if flat.any():
                return self._flat_preimage(d, flat)
        d2 = d * d
        n = self.n_towers
        rhs = 0.5 * (self._rho_centred - d2 + d2.sum() / n)
        w = self._Tc_pinv @ rhs
        x = self._centroid + (self._centroid_lo + w)
        w0, w1 = w.tolist()
        scale = max(extent, float(d.max()))
        a = self._amplification  # 1.0 for the paper's law: a * v is v, bit for bit
        delta_d2 = self.distance_roundoff(d2)
        error_bound = (
            ROUNDOFF_STEPS
            * EPS
            * (
                self._sqrt_n
                * (a * self.law.offset + float((a * d2 + self._rho).max()))
                / self._sigma_min
                + self._centroid_norm
                + math.hypot(w0, w1)
            )
        )
        x0, x1 = x.tolist()
        if not (math.isfinite(x0) and math.isfinite(x1)):
            lost = "the trilateration overflows float64"
            return Fix(None, float("inf"), scale, lost, lost)
        # | ||x - t|| - d | from round-off: the fix's own error plus d's, |delta d| <=
        # delta(d^2) / (d + sqrt(delta(d^2))) (both below sqrt and below delta(d^2) / d).
        delta_d = delta_d2 / (d + np.sqrt(delta_d2))
        misfit = np.abs(np.sqrt(((self.towers - x) ** 2).sum(axis=1)) - d)
        allowed = (self.rtol * scale + error_bound) + delta_d
        if not (misfit <= allowed).all():  # NaN fails too
            i = int(np.argmax(misfit - allowed))
            return Fix(
                None,
                error_bound,
                scale,
                "the circles of the trilateration do not meet at one point "
                f"(the least-squares point is {misfit[i]:.6g} off circle {i + 1}, allowed "
                f"{allowed[i]:.3g}): no preimage",
            )
        return Fix(x, error_bound, scale)

    def _flat_preimage(self, d: np.ndarray, flat: np.ndarray) -> Fix:
        """The preimage when some readings are of the law's flat region (``flat``, ``(n_towers,)
        bool array``; ``d`` the perceived distances, ``(n_towers,) array``): on every other
        tower's circle and inside every flat tower's disc of radius ``d_j``
        (:meth:`trilaterate`, "A law with a flat region").

        Every test allows what the circle test allows: ``rtol * S`` plus the point's round-off
        bound plus the rounding of the distance (``delta d``)."""
        d2 = d * d
        delta_d2 = self.distance_roundoff(d2)
        delta_d = delta_d2 / (d + np.sqrt(delta_d2))
        scale = max(self._extent, float(d.max()))
        discs = np.flatnonzero(flat)
        circles = np.flatnonzero(~flat)
        where = _flat_towers(discs, d, self.law.name)
        if circles.size >= 2 or (circles.size == 1 and d[circles[0]] == 0):
            candidates, how = self._meeting_points(circles, d2, delta_d2)
            if not all(math.isfinite(v) for x, _ in candidates for v in x.tolist()):
                lost = "the trilateration overflows float64"
                return Fix(None, float("inf"), scale, lost, lost)
            kept, why = [], []
            for x, bound in candidates:
                problem = self._off_circle_or_disc(x, bound, d, delta_d, scale, circles, discs)
                if problem is None:
                    kept.append((x, bound))
                else:
                    why.append(f"{_point(x)} {problem}")
            if not kept:
                bound = min((b for _, b in candidates), default=float("inf"))
                return Fix(
                    None,
                    bound,
                    scale,
                    f"no point where {how} lies on every circle and inside every flat "
                    f"tower's disc ({'; '.join(why)}; {where}): no preimage",
                )
            if len(kept) == 1:
                return Fix(kept[0][0], kept[0][1], scale)
            (x1, b1), (x2, b2) = kept
            half = 0.5 * float(np.linalg.norm(x1 - x2))
            if 2.0 * half <= self.rtol * scale + max(b1, b2):  # one point to the circle test
                return Fix(0.5 * (x1 + x2), max(b1, b2) + half, scale)
            what = f"the two points {_point(x1)} and {_point(x2)} (where {how}, both inside"
            return self._undetermined(f"{what} every flat tower's disc; {where})", scale)
        allowance = (self.rtol + ROUNDOFF_STEPS * EPS) * scale + delta_d
        if circles.size == 1:
            i = int(circles[0])
            problem = _arc_in_discs(self.towers, d, allowance, i, discs)
            if problem is not None:
                return Fix(None, float("inf"), scale, f"{problem} ({where}): no preimage")
            what = f"an arc of the circle of tower {i + 1} (radius {float(d[i]):.6g}"
            return self._undetermined(
                f"{what}, the part inside the flat towers' discs; {where})", scale
            )
        # Every tower flat: the discs meet iff the smallest circle holding their centres has a
        # radius within the largest disc's (with the allowance): a superset test, so a region
        # that is there is never called empty.
        radius = _enclosing_radius(self.towers[discs])
        reach = float(np.max(d[discs] + allowance[discs]))
        if not radius <= reach:
            return Fix(
                None,
                float("inf"),
                scale,
                f"the flat towers' discs have no common point (the smallest circle holding the "
                f"towers has radius {radius:.6g}, beyond the discs' {reach:.6g}; {where}): "
                "no preimage",
            )
        return self._undetermined(f"the region common to every tower's disc ({where})", scale)

    def _undetermined(self, what: str, scale: float) -> Fix:
        """A preimage of more than one point: :attr:`Fix.undetermined` (and :attr:`Fix.lost`)."""
        why = (
            f"the readings do not determine one point: their preimage is {what}; a receiver "
            "whose I-state is one point cannot hold it (the set-valued receiver holds a set)"
        )
        return Fix(None, float("inf"), scale, why, why, why)

    def _meeting_points(
        self, circles: np.ndarray, d2: np.ndarray, delta_d2: np.ndarray
    ) -> tuple[list[tuple[np.ndarray, float]], str]:
        """The candidate points of the circles of towers ``circles`` (at least 2; ``d2`` and
        ``delta_d2`` every tower's squared distance and its rounding): ``([(x, bound), ...],
        how they were found)``. In general position (3 or more towers, ``sigma_min /
        sigma_max`` of their centred positions at least :data:`GENERAL_POSITION_RTOL`), the
        least-squares point of Prop. (circles) with its round-off bound (:class:`Fix`);
        otherwise the one or two points where the circles of the two towers farthest apart
        along the towers' line meet (:func:`_circle_meeting`): every point of all the
        circles is one of them."""
        towers = self.towers[circles]
        if circles.size == 1:  # a reading of the tower itself: its circle is its centre
            t = towers[0].copy()
            bound = ROUNDOFF_STEPS * EPS * float(np.linalg.norm(t))
            return [(t, bound)], f"tower {int(circles[0]) + 1}'s circle (of radius 0)"
        if circles.size >= 3:
            c_hi, c_lo, Tc = centred_towers(towers)
            U, sv, Vt = np.linalg.svd(Tc, full_matrices=False)
            if sv[1] >= GENERAL_POSITION_RTOL * sv[0]:
                rho = np.sum(Tc**2, axis=1)
                sub = d2[circles]
                w = Vt.T @ ((U.T @ (0.5 * (rho - rho.mean() - sub + sub.mean()))) / sv)
                x = c_hi + (c_lo + w)
                a = self._amplification
                top = a * self.law.offset + float((a * sub + rho).max())
                bound = (
                    ROUNDOFF_STEPS
                    * EPS
                    * (
                        math.sqrt(circles.size) * top / float(sv[1])
                        + float(np.linalg.norm(c_hi))
                        + float(np.linalg.norm(w))
                    )
                )
                how = f"the circles of {_towers_text(circles)} meet (least squares)"
                return [(x, bound)], how
            along = Tc @ Vt[0]
            p, q = int(circles[int(np.argmin(along))]), int(circles[int(np.argmax(along))])
        else:
            p, q = int(circles[0]), int(circles[1])
        points = _circle_meeting(
            self.towers[p], self.towers[q], float(d2[p]), float(d2[q]), delta_d2[p], delta_d2[q]
        )
        return points, f"the circles of towers {p + 1} and {q + 1} meet"

    def _off_circle_or_disc(
        self,
        x: np.ndarray,
        bound: float,
        d: np.ndarray,
        delta_d: np.ndarray,
        scale: float,
        circles: np.ndarray,
        discs: np.ndarray,
    ) -> str | None:
        """Why ``x`` (with round-off ``bound``) is off a circle of ``circles`` or outside a disc
        of ``discs``, or ``None``: the circle test's allowance ``rtol * S + bound + delta d``
        for both."""
        gap = np.sqrt(((self.towers - x) ** 2).sum(axis=1)) - d
        allowed = (self.rtol * scale + bound) + delta_d
        off = np.abs(gap[circles]) - allowed[circles]
        if off.size and not (off <= 0).all():
            i = int(circles[int(np.argmax(off))])
            return f"is {abs(gap[i]):.6g} off circle {i + 1}, allowed {allowed[i]:.3g}"
        out = gap[discs] - allowed[discs]
        if not (out <= 0).all():
            j = int(discs[int(np.argmax(out))])
            return (
                f"is {float(gap[j] + d[j]):.6g} from tower {j + 1}, outside its disc of radius "
                f"{float(d[j]):.6g} (allowed {allowed[j]:.3g})"
            )
        return None

    def distance_roundoff(self, d2: np.ndarray) -> np.ndarray:
        """The round-off bound of perceived squared distances ``d2`` (``(n_towers,) array``)
        that the trilateration allows: ``ROUNDOFF_STEPS * eps * a (c + d^2)`` plus
        :data:`SUBNORMAL_SPACING` (:data:`ROUNDOFF_STEPS`)."""
        a = self._amplification
        d2 = np.asarray(d2, dtype=float)
        return ROUNDOFF_STEPS * EPS * (a * (self.law.offset + d2)) + SUBNORMAL_SPACING

    def linear_fix(self, d2: np.ndarray) -> np.ndarray:
        """The least-squares point of the linearised circles of Prop. (circles) for perceived
        squared distances ``d2`` (``(n_towers,) array``), consistent or not: the start of the
        noise-tolerant estimators (``illusion.receivers.estimation``). ``(2,) array``."""
        d2 = np.asarray(d2, dtype=float)
        rhs = 0.5 * (self._rho_centred - d2 + d2.sum() / self.n_towers)
        return self._centroid + (self._centroid_lo + self._Tc_pinv @ rhs)

    def preimage(self, y: np.ndarray) -> np.ndarray | None:
        """``(h^r)^{-1}(y)``, eq. (ITF_simple_rec) by Prop. (circles): one point or empty.

        See :meth:`trilaterate` (which also gives the round-off bound).

        Parameters
        ----------
        y : (n_towers,) array
            Measured intensities ``r^(i)``.

        Returns
        -------
        x : (2,) array, or None for the empty set.

        Raises
        ------
        NumericalError
            float64 does not resolve the readings, or they do not determine one point
            (:attr:`Fix.lost`): the preimage is then not known to be empty.
        """
        fix = self.trilaterate(y)
        if fix.lost is not None:
            raise NumericalError(fix.lost)
        return fix.point

    def intensity_for_istate(self, istate: np.ndarray, position: np.ndarray) -> np.ndarray:
        """Eq. (Istate_to_intensity): source intensities that make ``position`` read as ``istate``.

        ``s^(i) = s_c^(i) (1 + ||t^(i) - omega^r||^2) / (1 + ||t^(i) - iota^r||^2)``
        (the paper prints ``(s^(1), s^(1), s^(1))``; it is ``(s^(1), .., s^(n))``,
        docs/paper-notes.md item 5).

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
        d2_true = ((self.towers - position) ** 2).sum(axis=1)
        d2_believed = ((self.towers - istate) ** 2).sum(axis=1)
        return self.law.source_for(self.calibration, d2_true, d2_believed)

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
        return self.preimage(received_intensity(self.towers, intensity, position, self.law))


# -- the preimage of a law's flat region (CalibratedSensor._flat_preimage) ---------------------

#: The most towers a reason names one by one (then "and N more"): a scene may have thousands.
NAMED_TOWERS = 5


def _towers_text(indices: np.ndarray) -> str:
    """``"tower 2"``, ``"towers 1, 3"`` or ``"towers 1, 2, 3, 4, 5 and 7 more"`` (1-based)."""
    names = [str(int(i) + 1) for i in indices[:NAMED_TOWERS]]
    more = int(indices.size) - len(names)
    if indices.size == 1:
        return f"tower {names[0]}"
    return f"towers {', '.join(names)}" + (f" and {more} more" if more > 0 else "")


def _flat_towers(discs: np.ndarray, d: np.ndarray, law: str) -> str:
    """What the flat readings say, for a reason."""
    if discs.size == 1:
        j = int(discs[0]) + 1
        return (
            f"r^({j}) = s_c^({j}) says only that the receiver is within {float(d[j - 1]):.6g} "
            f"of tower {j}, where the {law} law is flat"
        )
    return (
        f"r = s_c at {_towers_text(discs)} says only that the receiver is within "
        f"{float(np.max(d[discs])):.6g} of each, where the {law} law is flat"
    )


def _point(x: np.ndarray) -> str:
    return f"[{float(x[0]):.6g}, {float(x[1]):.6g}]"


def _circle_meeting(
    p: np.ndarray, q: np.ndarray, dp2: float, dq2: float, delta_p2: float, delta_q2: float
) -> list[tuple[np.ndarray, float]]:
    """The points where the circles ``||x - p|| = d_p`` and ``||x - q|| = d_q`` meet, each with
    a first-order bound on its round-off: ``[(x, bound)]``, one or two.

    With ``L = ||q - p||``, ``e = (q - p) / L`` and ``e_perp`` it turned by 90 degrees:
    ``x = p + a e +- h e_perp``, ``a = (d_p^2 - d_q^2 + L^2) / (2 L)``, ``h^2 = d_p^2 - a^2 =
    (d_p - a)(d_p + a)``. When ``h^2 <= 0`` (the circles touch, or do not meet) the one point
    ``p + a e``; the caller's circle test says whether it is on both. The bound, with ``T =
    ROUNDOFF_STEPS eps`` and ``delta_p2``, ``delta_q2`` the squared distances' rounding:
    ``delta L <= T (||p|| + ||q||)``, ``delta a <= (delta_p2 + delta_q2 + T (d_p^2 + d_q^2 +
    L^2)) / (2 L) + (1 + |a| / L) delta L``, ``delta(h^2) <= delta_p2 + 2 |a| delta a + T
    (d_p^2 + a^2)``, ``delta h <= delta(h^2) / (h + sqrt(delta(h^2)))`` and ``bound = delta a
    + delta h + (|a| + h) delta L / L + T (||p|| + |a| + h)`` (the direction's error, then the
    sum's rounding). Near tangency ``delta h`` grows as ``sqrt(delta(h^2))``: the
    simulator's precision test then ends the run ``numerical``.
    """
    T = ROUNDOFF_STEPS * EPS
    v0, v1 = float(q[0] - p[0]), float(q[1] - p[1])
    L = math.hypot(v0, v1)
    e = np.array([v0 / L, v1 / L])
    e_perp = np.array([-e[1], e[0]])
    a = (dp2 - dq2 + L * L) / (2.0 * L)
    dp = math.sqrt(dp2)
    h2 = (dp - a) * (dp + a)
    h = math.sqrt(h2) if h2 > 0 else 0.0
    p_norm = math.hypot(float(p[0]), float(p[1]))
    dL = T * (p_norm + math.hypot(float(q[0]), float(q[1])))
    da = (delta_p2 + delta_q2 + T * (dp2 + dq2 + L * L)) / (2.0 * L) + (1.0 + abs(a) / L) * dL
    dh2 = delta_p2 + 2.0 * abs(a) * da + T * (dp2 + a * a)
    dh = dh2 / (h + math.sqrt(dh2))
    bound = da + dh + (abs(a) + h) * dL / L + T * (p_norm + abs(a) + h)
    base = p + a * e
    if h == 0.0:
        return [(base, bound)]
    return [(base + h * e_perp, bound), (base - h * e_perp, bound)]


def _arc_in_discs(
    towers: np.ndarray, d: np.ndarray, allowance: np.ndarray, i: int, discs: np.ndarray
) -> str | None:
    """Why no point of tower ``i``'s circle (radius ``d_i > 0``) lies in every disc of
    ``discs`` (radius ``d_j`` plus ``allowance_j``), or ``None`` when an arc of it does.

    Disc ``j``, its centre ``g`` from ``t^(i)`` in the direction ``psi``, holds the arc of
    angles ``psi +- phi`` with ``cos phi = (d_i^2 + g^2 - rho^2) / (2 d_i g)`` (the law of
    cosines, ``rho`` its radius): the whole circle when ``g + d_i <= rho``, none when ``|g -
    d_i| > rho``. The arcs' intersection is kept as angle intervals; each arc is shorter than
    a turn, so an interval meets at most two of its copies ``+- 2 pi``. ``O(k)`` in the
    discs for the few pieces an intersection of arcs has."""
    R = float(d[i])
    t = towers[i]
    pieces: list[tuple[float, float]] | None = None
    turn = 2.0 * math.pi
    for j in discs.tolist():
        rho = float(d[j] + allowance[j])
        g0, g1 = float(towers[j, 0] - t[0]), float(towers[j, 1] - t[1])
        g = math.hypot(g0, g1)
        if g + R <= rho:
            continue
        if abs(g - R) > rho:
            return (
                f"the circle of tower {i + 1} (radius {R:.6g}) does not reach the disc of "
                f"tower {j + 1} (radius {float(d[j]):.6g}, its centre {g:.6g} away)"
            )
        phi = math.acos(min(1.0, max(-1.0, (R * R + g * g - rho * rho) / (2.0 * R * g))))
        psi = math.atan2(g1, g0)
        lo_j, hi_j = psi - phi, psi + phi
        if pieces is None:
            pieces = [(lo_j, hi_j)]
            continue
        pieces = [
            (max(lo, lo_j + k), min(hi, hi_j + k))
            for lo, hi in pieces
            for k in (-turn, 0.0, turn)
            if max(lo, lo_j + k) <= min(hi, hi_j + k)
        ]
        if not pieces:
            return (
                f"no point of the circle of tower {i + 1} (radius {R:.6g}) lies inside every "
                "flat tower's disc"
            )
    return None


def _enclosing_radius(points: np.ndarray) -> float:
    """The radius of the smallest circle holding ``points`` (``(k, 2)`` array, ``k >= 1``):
    Welzl's algorithm, iterative, over a fixed shuffle (expected ``O(k)``; the shuffle's
    generator is seeded, so the answer does not depend on any global state). Equal discs of
    radius ``rho`` about the points meet iff this radius is at most ``rho``."""
    order = np.random.default_rng(0).permutation(points.shape[0])
    P = [(float(x), float(y)) for x, y in points[order].tolist()]

    def outside(k: int, c: tuple[float, float], r: float) -> bool:
        return math.hypot(P[k][0] - c[0], P[k][1] - c[1]) > r

    c, r = P[0], 0.0
    for i in range(1, len(P)):
        if not outside(i, c, r):
            continue
        c, r = P[i], 0.0
        for j in range(i):
            if not outside(j, c, r):
                continue
            c = (0.5 * (P[i][0] + P[j][0]), 0.5 * (P[i][1] + P[j][1]))
            r = 0.5 * math.hypot(P[i][0] - P[j][0], P[i][1] - P[j][1])
            for k in range(j):
                if outside(k, c, r):
                    c, r = _circumcircle(P[i], P[j], P[k])
    return r


def _circumcircle(
    a: tuple[float, float], b: tuple[float, float], c: tuple[float, float]
) -> tuple[tuple[float, float], float]:
    """The circle through three points; for (nearly) collinear ones, whose circumcircle is
    not finite, the circle on the farthest pair as diameter (the smallest holding them)."""
    bx, by = b[0] - a[0], b[1] - a[1]
    cx, cy = c[0] - a[0], c[1] - a[1]
    det = 2.0 * (bx * cy - by * cx)
    b2, c2 = bx * bx + by * by, cx * cx + cy * cy
    if det != 0.0:
        ux, uy = (cy * b2 - by * c2) / det, (bx * c2 - cx * b2) / det
        r = math.hypot(ux, uy)
        if math.isfinite(r) and r <= 2.0 * math.sqrt(max(b2, c2, (bx - cx) ** 2 + (by - cy) ** 2)):
            return (a[0] + ux, a[1] + uy), r
    pairs = [(a, b), (a, c), (b, c)]
    p, q = max(pairs, key=lambda s: math.hypot(s[0][0] - s[1][0], s[0][1] - s[1][1]))
    return ((p[0] + q[0]) / 2, (p[1] + q[1]) / 2), 0.5 * math.hypot(p[0] - q[0], p[1] - q[1])
