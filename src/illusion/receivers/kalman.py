"""Receivers under noise with Gaussian beliefs: ``least-squares`` and ``kalman``.

Both read the noisy intensities through their own sensor model (law, calibration and noise
model, :mod:`illusion.receivers.estimation`) and hold a :class:`~illusion.istate.Gaussian`
I-state, read on its ``1 - alpha`` credible ellipse (docs/paper-notes.md, "I-states beyond
points"); they act on its mean by the paper's policy (eq. receiver_policy).

* ``least-squares`` (:class:`LeastSquaresReceiver`): no memory; each stage's I-state is the
  maximum-likelihood fix of that stage's readings with its covariance ``(H^T W H)^-1``.
* ``kalman`` (:class:`KalmanReceiver`): an extended Kalman filter on the position with the
  motion model ``x_{k+1} = x_k + u^r_k + w_k``, ``w_k ~ N(0, q^2 I)`` (``process_noise = q``)
  and the readings in the noise model's measurement space as measurements. Its innovation
  ``nu_k`` and innovation covariance ``S_k`` (:class:`KalmanBelief`) are what the chi-square
  detectors test. At stage 1 it has no prior: it starts from the maximum-likelihood fix of
  the first reading (and has no innovation yet).

The producer's side (omniscient: it reads the filter's mean and covariance) is
:meth:`KalmanReceiver.prediction` and :meth:`KalmanReceiver.intensity_for`: the reading that
moves the filter's mean exactly to a chosen point with the smallest chi-square statistic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from illusion.errors import InfeasibleError, InputError, NumericalError
from illusion.istate import Empty, Gaussian, IState
from illusion.receivers.estimation import linearise, ml_fix, unresolved_reading
from illusion.receivers.paper import Receiver
from illusion.registry import register
from illusion.world.sensing import CalibratedSensor

__all__ = [
    "DiagPlusLowRank",
    "KalmanBelief",
    "KalmanReceiver",
    "LeastSquaresReceiver",
    "Prediction",
    "cholesky_2x2",
]

#: The credible level of the Gaussian I-states unless a scenario says otherwise.
DEFAULT_ALPHA = 0.01

_EYE2 = np.eye(2)
_EYE2.setflags(write=False)


#: The shift metric ``M`` (:meth:`Prediction.shift_metric`) needs information in both
#: directions: the whitened readings' singular values ``sigma_2 / sigma_1`` below this mean
#: the filter's mean cannot be moved along one direction (its cost would be round-off).
SHIFT_RTOL = 1e-12


class DiagPlusLowRank:
    """A covariance ``C = diag(var) + F F^T``, ``(n, n)``, never formed densely.

    Everything is computed in the whitened form ``C = D (I + G G^T) D`` (``D = diag(std)``,
    ``G = D^-1 F = U diag(s) V^T`` its thin SVD), where
    ``(I + G G^T)^-1 = I - U diag(s^2 / (1 + s^2)) U^T`` has eigenvalues in ``(0, 1]``: the
    quadratic form ``v^T C^-1 v`` is ``|w - U U^T w|^2 + sum_k (U^T w)_k^2 / (1 + s_k^2)``
    (``w = D^-1 v``), each term a sum of squares, so it keeps its relative precision however
    far apart ``var`` and ``F F^T`` are (``1e-12`` dB^2 readings against a ``1e12`` m^2
    prior). ``O(n r)`` memory and time for ``r`` columns; ``np.asarray(C)`` forms the dense
    matrix on demand (small ``n``, tests). It has no ``@``: use :meth:`solve`, :meth:`quad`,
    :meth:`whiten`, or ``np.asarray(C)``.

    Parameters
    ----------
    var : (n,) array
        ``> 0`` and finite.
    F : (n, r) array
        Finite.

    Attributes
    ----------
    var, std : (n,) arrays
        ``var`` and ``sqrt(var)``.
    F : (n, r) array
    U, s, Vt : (n, r), (r,), (r, r) arrays
        The thin SVD of ``G = D^-1 F`` (``s`` descending).

    Raises
    ------
    InputError
        ``var`` not one-dimensional (at ``var``), or ``F`` not ``(n, r)`` (at ``F``).
    NumericalError
        A variance that is not positive and finite, or a factor that is not finite.
    """

    def __init__(self, var: np.ndarray, F: np.ndarray) -> None:
        var = np.asarray(var, dtype=float)
        F = np.asarray(F, dtype=float)
        if var.ndim != 1:
            raise InputError("var", f"must be a (n,) array of variances, got shape {var.shape}")
        if F.ndim != 2 or F.shape[0] != var.shape[0]:
            raise InputError("F", f"must be a ({var.shape[0]}, r) array, got shape {F.shape}")
        with np.errstate(all="ignore"):  # what is not finite or positive is said below
            # Two reductions on the hot path: a NaN fails ``> 0``, an inf makes the sum inf.
            positive = var.min(initial=math.inf) > 0 and math.isfinite(var.sum())
            std = np.sqrt(var)
            G = F / std[:, None]
        if not positive:
            bad = int(np.flatnonzero(~(np.isfinite(var) & (var > 0)))[0])
            raise NumericalError(
                f"the variance of reading {bad + 1} is {float(var[bad]):g}: a covariance needs "
                "finite positive variances"
            )
        self.var, self.std, self.F = var, std, F
        if G.shape[1] == 0:
            self.U, self.s, self.Vt = np.zeros((len(var), 0)), np.zeros(0), np.zeros((0, 0))
            return
        try:
            self.U, self.s, self.Vt = np.linalg.svd(G, full_matrices=False)
        except np.linalg.LinAlgError:  # NaN in G
            self.s = np.full(1, np.nan)
        # G is finite iff its singular values are (inf gives NaN, NaN the LinAlgError):
        # r numbers to check, not n r.
        if not math.isfinite(sum(self.s.tolist())):
            if not np.all(np.isfinite(G)):
                raise NumericalError("a covariance factor is not finite (overflow)")
            raise NumericalError("the SVD of a covariance factor did not converge")

    @property
    def shape(self) -> tuple[int, int]:
        """``(n, n)``, the shape of the dense matrix ``np.asarray(C)`` would form."""
        n = self.var.shape[0]
        return (n, n)

    def __array__(self, dtype: Any = None, copy: bool | None = None) -> np.ndarray:
        """The dense ``(n, n)`` matrix ``diag(var) + F F^T`` (symmetrised), a new array each
        time (so ``copy=True`` is met); ``copy=False`` is refused with an
        :class:`~illusion.errors.InputError` (a ``ValueError``, as NumPy's protocol asks),
        since the matrix is never stored to be viewed."""
        if copy is False:
            raise InputError(
                "copy", "a DiagPlusLowRank covariance is formed on demand: it has no array to view"
            )
        C = self.F @ self.F.T
        C = 0.5 * (C + C.T) + np.diag(self.var)
        return C if dtype is None else C.astype(dtype, copy=False)

    def _split(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(U^T w, w - U U^T w)``, the residual projected out twice (so its part along
        ``U``, which ``(I + G G^T)^(1/2)`` would amplify by ``s``, is round-off of itself,
        not of ``w``)."""
        U = self.U
        Ut = U.T
        c = Ut.dot(w)  # .dot: a third of @'s overhead on the filter's small arrays
        rest = w - U.dot(c)
        again = Ut.dot(rest)
        return c + again, rest - U.dot(again)

    def quad(self, v: np.ndarray) -> float:
        """``v^T C^-1 v`` for ``v : (n,)`` (class formula; ``nan`` where ``v`` is not finite)."""
        c, rest = self._split(np.asarray(v, dtype=float) / self.std)
        s = self.s
        return float(rest.dot(rest) + (c * c).dot(1.0 / (1.0 + s * s)))

    def whiten(self, v: np.ndarray) -> np.ndarray:
        """``Z v`` with ``Z^T Z = C^-1``, ``Z = (I + G G^T)^(-1/2) D^-1``, for ``v : (n,)``
        or ``(n, m)``: ``|Z v|^2 = v^T C^-1 v``, ``(Z a)^T (Z b) = a^T C^-1 b``."""
        v = np.asarray(v, dtype=float)
        std = self.std if v.ndim == 1 else self.std[:, None]
        c, rest = self._split(v / std)
        root = 1.0 / np.sqrt(1.0 + self.s * self.s)
        return rest + self.U @ (c * (root if v.ndim == 1 else root[:, None]))

    def solve(self, v: np.ndarray) -> np.ndarray:
        """``C^-1 v`` for ``v : (n,)`` or ``(n, m)``."""
        v = np.asarray(v, dtype=float)
        std = self.std if v.ndim == 1 else self.std[:, None]
        c, rest = self._split(v / std)
        damp = 1.0 / (1.0 + self.s * self.s)
        return (rest + self.U @ (c * (damp if v.ndim == 1 else damp[:, None]))) / std


class _StageCovariance(DiagPlusLowRank):
    """A Kalman stage's innovation covariance ``S_k``, a :class:`DiagPlusLowRank` kept as the
    point it was formed at (the sensor model, ``x^-`` and ``L``, ``P^- = L L^T``) and formed
    again on each use by the stage's own code (:func:`_innovation_cov`), so to the same
    numbers.

    A run keeps every stage's belief (``Run.istate_values``); the factors of ``S`` (``var``,
    ``std``, ``F``, ``U``: about ``7 n`` numbers for ``n`` towers) kept with each made a run
    of 1,000 towers and 9,900 stages hold about 900 MB, ten times the trajectory it is
    bounded by (``illusion.config.scenario.MAX_TRAJECTORY_VALUES``), for what nothing reads
    after the stage (the detectors read the stage's NIS, which the belief keeps). This keeps
    six numbers a stage; reading ``S`` later costs one linearisation and one thin SVD,
    ``O(n)``.
    """

    def __init__(self, sensor: CalibratedSensor, x: np.ndarray, L: np.ndarray) -> None:
        # No DiagPlusLowRank.__init__: the factors are formed on use (formed()).
        self._at = (sensor, x, L)

    def formed(self) -> DiagPlusLowRank:
        """``S`` with its factors, as the stage formed it."""
        sensor, x, L = self._at
        return _innovation_cov(_linearised(sensor, x), L, x)

    var = property(lambda self: self.formed().var, doc="``(n,)``: the readings' variances.")
    std = property(lambda self: self.formed().std, doc="``(n,)``: ``sqrt(var)``.")
    F = property(lambda self: self.formed().F, doc="``(n, 2)``: ``H L``.")
    U = property(lambda self: self.formed().U, doc="``(n, 2)``: ``G``'s left singular vectors.")
    s = property(lambda self: self.formed().s, doc="``(2,)``: ``G``'s singular values.")
    Vt = property(lambda self: self.formed().Vt, doc="``(2, 2)``: ``G``'s ``V^T``.")

    @property
    def shape(self) -> tuple[int, int]:
        """``(n, n)``."""
        n = self._at[0].towers.shape[0]
        return (n, n)

    def __array__(self, dtype: Any = None, copy: bool | None = None) -> np.ndarray:
        """:meth:`DiagPlusLowRank.__array__` of :meth:`formed`."""
        return self.formed().__array__(dtype, copy)

    def quad(self, v: np.ndarray) -> float:
        """:meth:`DiagPlusLowRank.quad` of :meth:`formed`."""
        return self.formed().quad(v)

    def whiten(self, v: np.ndarray) -> np.ndarray:
        """:meth:`DiagPlusLowRank.whiten` of :meth:`formed`."""
        return self.formed().whiten(v)

    def solve(self, v: np.ndarray) -> np.ndarray:
        """:meth:`DiagPlusLowRank.solve` of :meth:`formed`."""
        return self.formed().solve(v)


def _all_finite(*arrays: np.ndarray) -> bool:
    """Whether every entry of the arrays is finite: one sum per array (a sum is finite only
    if every term is), the entries themselves only when finite terms overflowed the sum."""
    total = 0.0
    for a in arrays:
        total += float(a.sum())  # Python floats: an overflow is inf, silently
    return math.isfinite(total) or all(bool(np.isfinite(a).all()) for a in arrays)


def _linearised(sensor: CalibratedSensor, x: np.ndarray) -> Any:
    """:func:`~illusion.receivers.estimation.linearise` at the filter's prediction ``x^-``,
    or :class:`NumericalError` when its reading is not finite (overflow; a Jacobian that is
    not is said by :func:`_innovation_cov`)."""
    with np.errstate(all="ignore"):  # a reading that overflows: the check says so
        lin = linearise(sensor, x)
        if not _all_finite(lin.z):
            raise NumericalError(_not_finite_at(x))
    return lin


def _not_finite_at(x: np.ndarray) -> str:
    return f"the filter's predicted reading at x^- = {x.tolist()} is not finite"


def _innovation_cov(lin: Any, L: np.ndarray, x: np.ndarray) -> DiagPlusLowRank:
    """``S = H P^- H^T + R = diag(std^2) + (H L)(H L)^T`` from the linearisation at ``x^-``
    and ``L`` (``P^- = L L^T``), factored.

    Raises
    ------
    NumericalError
        As :class:`DiagPlusLowRank`; a Jacobian ``H`` that is not finite as a reading that
        is not (found there: ``H L`` is finite iff its singular values are).
    """
    with np.errstate(all="ignore"):
        F = lin.H.dot(L)
    try:
        return DiagPlusLowRank(lin.std * lin.std, F)
    except NumericalError:
        if not np.all(np.isfinite(lin.H)):
            raise NumericalError(_not_finite_at(x)) from None
        raise


def cholesky_2x2(P: np.ndarray, what: str, rtol: float = 0.0) -> np.ndarray:
    """The lower Cholesky factor ``L`` (``P = L L^T``, ``(2, 2)``) of a symmetric positive
    definite ``(2, 2)`` matrix ``P`` (its two off-diagonal entries averaged) whose
    eigenvalues are within ``rtol`` of each other: ``lambda_min / lambda_max > rtol`` (the
    ML fix's rule is :data:`~illusion.receivers.estimation.INFO_RTOL`; 0 asks only for
    positive definiteness).

    Raises
    ------
    NumericalError
        Naming ``what``: an entry that is not finite (overflow), ``P`` not positive
        definite, or the eigenvalues' ratio at most ``rtol`` (singular in float64).
    """
    a, b, c = float(P[0, 0]), 0.5 * (float(P[0, 1]) + float(P[1, 0])), float(P[1, 1])
    if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(c)):
        raise NumericalError(f"{what} is not finite (overflow): {np.asarray(P).tolist()}")
    l11 = math.sqrt(a) if a > 0 else 0.0
    l21 = b / l11 if a > 0 else 0.0
    rest = c - l21 * l21 if a > 0 else -1.0
    if not rest > 0:
        raise NumericalError(f"{what} is not positive definite: {np.asarray(P).tolist()}")
    l22 = math.sqrt(rest)
    if rtol > 0:
        # lambda_min / lambda_max = det / lambda_max^2 with det = (l11 l22)^2 (no
        # cancellation of tr^2 - 4 det) and lambda_max a sum of positive terms.
        top = 0.5 * a + 0.5 * c + math.hypot(0.5 * (a - c), b)
        ratio = (l11 / top * l22) ** 2
        if not ratio > rtol:
            raise NumericalError(
                f"{what} is singular (lambda_min / lambda_max = {ratio:.3g}, below {rtol:g})"
            )
    return np.array([[l11, 0.0], [l21, l22]])


@dataclass(frozen=True)
class KalmanBelief(Gaussian):
    """A Kalman receiver's I-state: the posterior ``N(mean, cov)`` and how it was reached.

    Attributes
    ----------
    innovation : (n_towers,) array or None
        ``nu_k = z_k - h(x_k^-)``; ``None`` at stage 1 (no prior).
    innovation_cov : DiagPlusLowRank or (n_towers, n_towers) array or None
        ``S_k = H P^- H^T + R``. The filter's (:meth:`KalmanReceiver.itf`) is a
        :class:`DiagPlusLowRank`, kept as the point the stage formed it at and formed again
        on use (a belief holds ``O(1)`` numbers for it, not ``O(n)``): it has no ``@``; use
        ``S.solve(v)``, ``S.quad(v)``, or ``np.asarray(S)`` for the dense ``(n, n)`` matrix
        (which ``np.linalg.solve(S, v)`` also forms). The compiled loop's is the dense
        array. ``None`` at stage 1.
    residual : float
        For the ML fix (stage 1 and the least-squares receiver): its weighted residual
        ``sum ((z - h(x)) / std)^2``, else the posterior's (``nan`` when not computed).
    """

    innovation: np.ndarray | None = None
    innovation_cov: np.ndarray | DiagPlusLowRank | None = None
    residual: float = float("nan")
    #: ``nis``, computed once (the filter passes the one its update made; the chi-square,
    #: window and CUSUM tests of a stage all read it).
    _nis: float | None = field(default=None, repr=False, compare=False, kw_only=True)

    @property
    def nis(self) -> float | None:
        """``nu^T S^-1 nu``, the normalised innovation squared (``None`` at stage 1; ``nan``
        when ``S`` is singular in float64, which the loop ends ``numerical``)."""
        if self.innovation is None:
            return None
        if self._nis is None:
            object.__setattr__(self, "_nis", self._quad())
        return self._nis

    def _quad(self) -> float:
        S = self.innovation_cov
        if isinstance(S, DiagPlusLowRank):
            return S.quad(self.innovation)
        try:
            return float(self.innovation @ np.linalg.solve(S, self.innovation))
        except np.linalg.LinAlgError:
            return float("nan")


@dataclass(frozen=True)
class Prediction:
    """The filter's prediction step from ``(mean, cov)`` and the action ``u^r``, and its
    update's pieces in square-root form.

    With ``P^- = L L^T`` (Cholesky) and the whitened measurement matrix ``G = R^-1/2 H L =
    U diag(sigma) V^T`` (thin SVD, ``S.U``, ``S.s``, ``S.Vt``; ``sigma_k^2`` is the readings'
    information along ``V_k`` relative to the prior's), every piece of the EKF update is a
    product of factors with no difference of large numbers::

        S = H P^- H^T + R = R^1/2 (I + G G^T) R^1/2          (never formed densely)
        K = P^- H^T S^-1 = L V diag(sigma / (1 + sigma^2)) U^T R^-1/2
        K S K^T = L V diag(sigma^2 / (1 + sigma^2)) V^T L^T  (the mean's honest update)
        P^+ = P^- - K S K^T = L V diag(1 / (1 + sigma^2)) V^T L^T

    (the Joseph form's value for the optimal gain, symmetric positive definite by
    construction), so the update keeps its relative precision from readings of ``1e-6`` dB
    against a prior of ``1e12`` m^2 and back; ``O(n)`` in the towers.

    Attributes
    ----------
    mean, cov : (2,), (2, 2) arrays
        ``x^- = mean + u^r``, ``P^- = cov + q^2 I``.
    z : (n_towers,) array
        ``h(x^-)`` in the measurement space.
    H : (n_towers, 2) array
    var : (n_towers,) array
        The readings' variances ``std^2`` at ``x^-`` (``R = diag(var)``).
    S : DiagPlusLowRank
        ``H P^- H^T + R`` (``np.asarray(S)`` forms it).
    chol : (2, 2) array
        ``L``, ``P^- = L L^T``.
    K : (2, n_towers) array
        ``P^- H^T S^-1`` (formed on first use: the filter's own update needs only ``K nu``,
        :meth:`update`).
    """

    mean: np.ndarray
    cov: np.ndarray
    z: np.ndarray
    H: np.ndarray
    var: np.ndarray
    S: DiagPlusLowRank
    chol: np.ndarray

    @classmethod
    def of(cls, mean: np.ndarray, cov: np.ndarray, lin: Any) -> Prediction:
        """The prediction at ``x^- = mean`` with ``P^- = cov`` and the linearisation ``lin``
        (:func:`~illusion.receivers.estimation.linearise` at ``x^-``).

        Raises
        ------
        NumericalError
            ``P^-`` not positive definite, a reading's variance not positive, or a
            factor that overflows.
        """
        L = cholesky_2x2(cov, "the filter's predicted covariance P^-")
        S = _innovation_cov(lin, L, mean)
        return cls(mean, cov, lin.z, lin.H, S.var, S, L)

    @cached_property
    def K(self) -> np.ndarray:
        """``K = P^- H^T S^-1 = L V diag(sigma / (1 + sigma^2)) U^T R^-1/2``, ``(2, n)``.

        Raises
        ------
        NumericalError
            ``K`` not finite (overflow).
        """
        S, s = self.S, self.S.s
        K = (self.chol @ (S.Vt.T * (s / (1.0 + s * s)))) @ (S.U.T / S.std)
        if not _all_finite(K):
            raise NumericalError("the Kalman gain is not finite (overflow)")
        return K

    @cached_property
    def _damp(self) -> np.ndarray:
        """``1 / (1 + sigma^2)``, ``(2,)``."""
        s = self.S.s
        return 1.0 / (1.0 + s * s)

    def update(self, nu: np.ndarray) -> tuple[np.ndarray, float]:
        """``(K nu, nu^T S^-1 nu)`` for an innovation ``nu : (n,)``, from one projection of the
        whitened ``w = R^-1/2 nu`` on ``U`` (``c = U^T w``, :meth:`DiagPlusLowRank.quad`):
        ``K nu = L V diag(sigma / (1 + sigma^2)) c`` and the NIS ``|w - U c|^2 + sum_k
        c_k^2 / (1 + sigma_k^2)``.

        Raises
        ------
        NumericalError
            ``K nu`` not finite (overflow; the gain's message).
        """
        S = self.S
        c, rest = S._split(nu / S.std)
        damp = self._damp
        shift = self.chol.dot(S.Vt.T.dot(S.s * damp * c))
        if not math.isfinite(sum(shift.tolist())):  # two numbers: no reduction needed
            raise NumericalError("the Kalman gain is not finite (overflow)")
        return shift, float(rest.dot(rest) + (c * c).dot(damp))

    @property
    def R(self) -> np.ndarray:
        """``diag(var)``, the readings' covariance."""
        return np.diag(self.var)

    def _along(self, weights: np.ndarray) -> np.ndarray:
        """``L V diag(weights) V^T L^T = B B^T``, ``(2, 2)``, exactly symmetric (its two
        off-diagonal entries are one product)."""
        (b00, b01), (b10, b11) = (self.chol.dot(self.S.Vt.T) * np.sqrt(weights)).tolist()
        off = b00 * b10 + b01 * b11
        return np.array([[b00 * b00 + b01 * b01, off], [off, b10 * b10 + b11 * b11]])

    def posterior_cov(self) -> np.ndarray:
        """``P^+ = (I - K H) P^- (I - K H)^T + K R K^T`` for the optimal ``K``, as
        ``L V diag(1 / (1 + sigma^2)) V^T L^T`` (class docstring), ``(2, 2)``."""
        return self._along(self._damp)

    def update_cov(self) -> np.ndarray:
        """``K S K^T``, ``(2, 2)``: the covariance of the honest update ``K nu`` of the mean."""
        s2 = self.S.s * self.S.s
        return self._along(s2 / (1.0 + s2))

    def _sigma_checked(self) -> np.ndarray:
        s = self.S.s
        if not (s.shape == (2,) and s[1] > SHIFT_RTOL * s[0]):
            ratio = float(s[1] / s[0]) if s.shape == (2,) and s[0] > 0 else 0.0
            raise NumericalError(
                "the filter's mean cannot be moved in every direction: the readings at x^- = "
                f"{self.mean.tolist()} inform one direction {ratio:.3g} times as much as the "
                f"other relative to its covariance (below {SHIFT_RTOL:g}), so K has rank 1 "
                "in float64"
            )
        return s

    def shift_factor(self) -> np.ndarray:
        """``B = L^-T V diag(sqrt((1 + sigma^2) / sigma^2))``, ``(2, 2)``, with ``M = B B^T``
        (:meth:`shift_metric`): ``|B^T delta|^2 = delta^T M delta`` keeps its relative
        precision along both directions even where ``M``'s condition number is beyond what
        its entries can carry (``1e16``).

        Raises
        ------
        NumericalError
            The readings inform one direction by less than :data:`SHIFT_RTOL` of the other
            (``M`` would be infinite, or round-off, there).
        """
        s = self._sigma_checked()
        return _lower_inverse(self.chol).T @ self.S.Vt.T * np.sqrt(1.0 + 1.0 / (s * s))

    def shift_metric(self) -> np.ndarray:
        """``M = (K S K^T)^-1 = L^-T V diag((1 + sigma^2) / sigma^2) V^T L^-1``, ``(2, 2)``:
        moving the posterior mean by ``delta`` from ``x^-`` takes an innovation of at least
        ``delta^T M delta`` in ``nu^T S^-1 nu`` (the minimum is reached by
        :meth:`KalmanReceiver.intensity_for`). Formed from :meth:`shift_factor` (raises as
        it does)."""
        B = self.shift_factor()
        return B @ B.T

    def shift_map(self) -> np.ndarray:
        """``N = H P^- M = R^1/2 U diag((1 + sigma^2) / sigma) V^T L^-1``, ``(n_towers, 2)``:
        the least-NIS innovation that moves the mean by ``delta`` is ``N delta``
        (:meth:`KalmanReceiver.reading_from`). Raises as :meth:`shift_metric`."""
        s = self._sigma_checked()
        right = (self.S.Vt * ((1.0 + s * s) / s)[:, None]) @ _lower_inverse(self.chol)
        return (self.S.U * self.S.std[:, None]) @ right


def _lower_inverse(L: np.ndarray) -> np.ndarray:
    """The inverse of a lower triangular ``(2, 2)`` matrix with a positive diagonal."""
    a, b, c = float(L[0, 0]), float(L[1, 0]), float(L[1, 1])
    return np.array([[1.0 / a, 0.0], [-b / (a * c), 1.0 / c]])


def _noise_needed(sensor: CalibratedSensor, model: str) -> None:
    if sensor.noise.is_none:
        raise InputError(
            "noise",
            f"the {model!r} receiver needs a noise model: set [world] noise or [receiver] noise",
        )


@dataclass(frozen=True)
class LeastSquaresReceiver(Receiver):
    """The maximum-likelihood fix of each stage's readings, with no memory.

    Parameters
    ----------
    alpha : float
        The credible level of the I-state's ellipse, ``0 < alpha < 1``.
    """

    alpha: float = DEFAULT_ALPHA
    model: ClassVar[str] = "least-squares"

    def __post_init__(self) -> None:
        super().__post_init__()
        _noise_needed(self.sensor, self.model)
        _check_alpha(self.alpha)

    def itf(self, istate_prev: IState | None, action_prev: Any, y: np.ndarray) -> IState:
        """The ML fix of ``y`` (:func:`~illusion.receivers.estimation.ml_fix`) as a Gaussian."""
        return _fix_belief(self.sensor, y, self.alpha)


@dataclass(frozen=True)
class KalmanReceiver(Receiver):
    """An extended Kalman filter on ``omega^r`` with motion model ``x + u^r + w``.

    Parameters
    ----------
    process_noise : float
        ``q > 0``, the standard deviation per axis of ``w`` in its motion model.
    alpha : float
        The credible level of the I-state's ellipse.
    """

    process_noise: float = field(kw_only=True)  # required: a noise level is never a default
    alpha: float = DEFAULT_ALPHA
    model: ClassVar[str] = "kalman"

    def __post_init__(self) -> None:
        super().__post_init__()
        _noise_needed(self.sensor, self.model)
        _check_alpha(self.alpha)
        q = self.process_noise
        if isinstance(q, bool) or not (isinstance(q, (int, float)) and np.isfinite(q) and q > 0):
            raise InputError("process_noise", f"must be a finite number > 0, got {q!r}")

    def prediction(self, mean: np.ndarray, cov: np.ndarray, action: np.ndarray) -> Prediction:
        """The prediction step ``x^- = mean + u^r``, ``P^- = cov + q^2 I`` and the linearised
        measurement model at ``x^-`` (:func:`~illusion.receivers.estimation.linearise`):
        ``S = H P^- H^T + R``, ``K = P^- H^T S^-1``."""
        x = np.asarray(mean, dtype=float) + np.asarray(action, dtype=float)
        P = np.asarray(cov, dtype=float) + self._q2I
        return Prediction.of(x, P, _linearised(self.sensor, x))

    @cached_property
    def _q2I(self) -> np.ndarray:
        """``q^2 I``, ``(2, 2)``."""
        return self.process_noise**2 * _EYE2

    def itf(self, istate_prev: IState | None, action_prev: Any, y: np.ndarray) -> IState:
        """``iota_k``: the EKF update of ``iota_{k-1}`` by ``u^r_{k-1}`` and ``y_k`` (the Joseph
        form ``(I - K H) P^- (I - K H)^T + K R K^T`` in square-root form,
        :meth:`Prediction.posterior_cov`, so the covariance stays symmetric positive
        definite); the ML fix at stage 1.

        Its innovation ``nu_k = z_k - h(x^-)`` and ``S_k`` are kept in the
        :class:`KalmanBelief`. A reading that is not finite, or not positive under
        log-normal noise, gives the empty I-state with the reason."""
        y = np.asarray(y, dtype=float)
        if istate_prev is None:
            return _fix_belief(self.sensor, y, self.alpha)
        if not isinstance(istate_prev, Gaussian):
            raise InputError("istate_prev", "the Kalman receiver's I-state is a Gaussian belief")
        with np.errstate(all="ignore"):
            z = self.sensor.noise.to_measurement(y)
            usable = math.isfinite(z.sum())
        if not usable:
            bad = int(np.flatnonzero(~np.isfinite(z))[0])
            return Empty(
                f"the measured intensity r^({bad + 1}) = {float(y[bad])!r} is not "
                + ("finite" if not np.isfinite(y[bad]) else "positive")
                + f" (a {self.sensor.noise.kind} reading): the filter cannot use it"
            )
        pred = self.prediction(istate_prev.mean, istate_prev.cov, action_prev)
        S = pred.S
        lost = unresolved_reading(z, S.std, pred.z)
        if lost is not None:  # the innovation would be rounding: no update has a precision
            raise NumericalError(lost)
        nu = z - pred.z
        shift, nis = pred.update(nu)
        return KalmanBelief(
            pred.mean + shift,
            pred.posterior_cov(),
            self.alpha,
            nu,
            _StageCovariance(self.sensor, pred.mean, pred.chol),  # S, six numbers kept
            _nis=nis,
        )

    def reading_for(self, target: np.ndarray, istate: IState, action: np.ndarray) -> np.ndarray:
        """The reading (``(n_towers,)`` intensities) that moves the filter's next mean exactly
        to ``target`` from ``istate`` after the action ``action``.

        With ``delta = target - x^-``, the innovation ``nu = S K^T (K S K^T)^-1 delta =
        H P^- M delta`` (``M`` of :meth:`Prediction.shift_metric`) is the one of least
        ``nu^T S^-1 nu`` with ``K nu = delta``. It lies in the range of ``H``: for a small
        shift it is, to first order, the reading of the point ``x^- + P^- M delta``; for a
        large one it is no point's reading, and a trilateration residual sees it.

        Raises
        ------
        InfeasibleError
            When that reading is not a positive intensity (additive noise, a large shift).
        """
        return self.reading_from(self.prediction(istate.mean, istate.cov, action), target)

    def reading_from(self, pred: Prediction, target: np.ndarray) -> np.ndarray:
        """:meth:`reading_for` from the filter's :meth:`prediction` already made."""
        return self.reading_from_shift(pred, np.asarray(target, dtype=float) - pred.mean)

    def reading_from_shift(self, pred: Prediction, delta: np.ndarray) -> np.ndarray:
        """The least-NIS reading ``h(x^-) + N delta`` (``N``: :meth:`Prediction.shift_map`)
        that moves the filter's mean by ``delta (2,)`` from its prediction ``x^-``, ``(n,)``
        intensities: :meth:`reading_from` given the shift itself (a shift keeps its own
        precision; ``target - x^-`` keeps only that of the two positions).

        Raises
        ------
        InfeasibleError
            That reading is not a positive intensity (additive noise, a large shift).
        """
        delta = np.asarray(delta, dtype=float)
        nu = pred.shift_map() @ delta
        with np.errstate(over="ignore"):
            reading = self.sensor.noise.from_measurement(pred.z + nu)
        if not (np.all(np.isfinite(reading)) and reading.min() > 0):
            raise InfeasibleError(
                f"no positive intensity gives the reading that moves the filter by {delta.tolist()}"
            )
        return reading

    def intensity_for(
        self, target: np.ndarray, position: np.ndarray, istate: IState, action: np.ndarray
    ) -> np.ndarray:
        """The source intensities, by this receiver's own law, that make the robot at its true
        next ``position`` read :meth:`reading_for` (the producer realises it by the world's
        law when it knows the world, :meth:`illusion.producers.producer.Producer.intensities`).
        """
        reading = self.reading_for(target, istate, action)
        d2 = ((self.sensor.towers - np.asarray(position, dtype=float)) ** 2).sum(axis=1)
        return self.sensor.law.source_for_reading(reading, d2)


def _fix_belief(sensor: CalibratedSensor, y: np.ndarray, alpha: float) -> IState:
    """The ML fix of ``y`` as a Gaussian I-state (the least-squares receiver's every stage,
    the Kalman receiver's first)."""
    fix = ml_fix(sensor, y)
    if fix.x is None:
        return _no_fix(fix)
    return KalmanBelief(fix.x, fix.cov, alpha, residual=fix.residual)


def _no_fix(fix: Any) -> IState:
    """The empty I-state of readings no fix can use; a numerical failure is an error."""
    if fix.numerical:
        raise NumericalError(fix.why)
    return Empty(fix.why)


def _check_alpha(alpha: float) -> None:
    if isinstance(alpha, bool) or not (isinstance(alpha, (int, float)) and 0 < alpha < 1):
        raise InputError("alpha", f"must be a number in (0, 1), got {alpha!r}")


class GaussianFields(BaseModel):
    """The least-squares receiver's own field."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    alpha: float = Field(
        default=DEFAULT_ALPHA, gt=0, lt=1, description="the credible ellipse's level 1 - alpha"
    )


class KalmanFields(GaussianFields):
    """The Kalman receiver's own fields."""

    process_noise: float = Field(
        gt=0, le=1e6, description="q, std per axis of w in its motion model (required)"
    )


def _build_least_squares(section: Any, sensor: CalibratedSensor) -> LeastSquaresReceiver:
    return LeastSquaresReceiver(
        sensor, section.gain, np.array(section.goal), alpha=section.options["alpha"]
    )


def _build_kalman(section: Any, sensor: CalibratedSensor) -> KalmanReceiver:
    options = section.options
    return KalmanReceiver(
        sensor,
        section.gain,
        np.array(section.goal),
        process_noise=options["process_noise"],
        alpha=options["alpha"],
    )


register(
    "receiver",
    "least-squares",
    _build_least_squares,
    uses=("noise",),
    schema=GaussianFields,
    summary="the maximum-likelihood fix of each stage's noisy readings (no memory)",
)
register(
    "receiver",
    "kalman",
    _build_kalman,
    uses=("noise",),
    schema=KalmanFields,
    summary="an extended Kalman filter with motion model x + u^r + w",
)
