"""The producer's linear model, eq. (lin_model_AB), and stage constraints on its actions.

The producer's state is ``w' = (omega^r, e)`` with ``e = x_G^r - iota^r`` (eq. lin_model).
With the producer goal ``x_G^p`` anywhere (docs/paper-notes.md, item 7) we use the shifted state
``z = (omega^r - x_G^p, e)``: the dynamics are unchanged because ``A`` acts on ``omega^r``
only through a translation, so ``z = 0`` is the equilibrium the producer regulates to.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from illusion.errors import InputError

N_STATE = 4  # (omega^r, e) in R^2 x R^2
N_ACTION = 2  # u^p in R^2

#: The back-ends of C-OPT(k, N) (``[producer] solver``): ``auto`` picks ours where it applies.
MPC_SOLVERS = ("auto", "riccati", "daqp", "osqp", "cvxopt")


def producer_model(gain: float) -> tuple[np.ndarray, np.ndarray]:
    """``A, B`` of eq. (lin_model_AB): ``w'_{k+1} = A w'_k + B u^p_k``
    (docs/paper-notes.md, item 6).

    Parameters
    ----------
    gain : float
        The receiver's proportional gain ``K_r`` of eq. (receiver_policy).

    Returns
    -------
    A : (4, 4) array
        ``[[I, K_r I], [0, I]]``.
    B : (4, 2) array
        ``[[0], [-I]]``.
    """
    eye, zero = np.eye(2), np.zeros((2, 2))
    A = np.block([[eye, gain * eye], [zero, eye]])
    B = np.vstack([zero, -eye])
    return A, B


def controllability_matrix(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``Co = (B | AB | A^2 B | A^3 B)``, the paper's controllability matrix, ``(4, 8)`` array."""
    blocks = [B]
    for _ in range(A.shape[0] - 1):
        blocks.append(A @ blocks[-1])
    return np.hstack(blocks)


def check_controllable(gain: float) -> None:
    """Raise :class:`~illusion.errors.InputError` on ``gain`` unless ``(A, B)`` is controllable.

    ``Co`` has full rank iff ``K_r != 0``; the rank is computed, not assumed.
    """
    A, B = producer_model(gain)
    rank = np.linalg.matrix_rank(controllability_matrix(A, B))
    if rank < N_STATE:
        raise InputError(
            "gain",
            f"K_r = {gain:g} makes (A, B) uncontrollable (rank Co = {rank} < 4); "
            "the gain must be non-zero",
        )


@dataclass(frozen=True)
class StageConstraint:
    """Linear plausibility constraint on one stage: ``lower <= F z_i + G u_i <= upper``.

    :func:`stage_constraint` derives it from the receiver's gate (the producer is omniscient
    and knows it): the advanced receiver's gate ``iota_{i+1} - iota_i = u_i in Theta`` is
    ``F = 0, G = I``; the motion-aware gate ``u_i - K_r e_i in Theta`` is ``F = [0, -K_r I],
    G = I``.

    Attributes
    ----------
    F : (m, 4) array
        Coefficients on the producer state ``z_i = (omega^r_i - x_G^p, e_i)``.
    G : (m, 2) array
        Coefficients on the action ``u^p_i``.
    lower, upper : (m,) arrays
        Bounds, ``lower <= upper``.
    """

    F: np.ndarray
    G: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    def residual(self, z: np.ndarray, u: np.ndarray) -> float:
        """Largest violation ``max(lower - v, v - upper, 0)`` with ``v = F z + G u``."""
        v = self.F @ z + self.G @ u
        return float(max(np.max(self.lower - v), np.max(v - self.upper), 0.0))


def stage_constraint(form: Any, gain: float) -> StageConstraint | None:
    """The receiver's gate (G) in the producer's coordinates, from the gate's one definition.

    A gate states (G): ``lower <= S (iota_{i+1} - iota_i) + M u^r_i <= upper``
    (:class:`illusion.receivers.gates.GateForm`, ``S = step_map``, ``M = action_map``). In the
    model of eq. (affine_model_wur) ``iota_{i+1} - iota_i = u^p_i`` and, by the receiver's
    policy (eq. receiver_policy), ``u^r_i = K_r e_i = K_r [0, I] z_i``, so
    ``F = M [0, K_r I]`` and ``G = S``.

    Parameters
    ----------
    form : GateForm or None
        ``receiver.gate.linear_form()``; ``None`` (no gate) gives ``None``.
    gain : float
        ``K_r``.
    """
    if form is None:
        return None
    policy_map = np.hstack([np.zeros((2, 2)), gain * np.eye(2)])  # u^r_i = K_r [0, I] z_i
    return StageConstraint(
        F=np.asarray(form.action_map, dtype=float) @ policy_map,
        G=np.asarray(form.step_map, dtype=float).copy(),
        lower=np.asarray(form.lower, dtype=float).copy(),
        upper=np.asarray(form.upper, dtype=float).copy(),
    )


def check_horizon(horizon) -> int:
    """``N`` of C-OPT(k, N) as an ``int >= 0``; an :class:`~illusion.errors.InputError` on
    ``horizon``
    otherwise."""
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)):
        raise InputError("horizon", f"must be an integer, got {horizon!r}")
    if horizon < 0:
        raise InputError("horizon", f"must be >= 0, got {horizon}")
    return int(horizon)


#: Symmetry rule of every weight (one rule throughout: the scenario check, the DARE, MPC): a
#: matrix is symmetric when ``||W - W'||_F <= SYMMETRY_RTOL ||W||_F`` (round-off of a few
#: hundred operations); it is then replaced by ``(W + W') / 2`` once, here, and every consumer
#: uses that exactly symmetric matrix. Anything more asymmetric is rejected.
SYMMETRY_RTOL = 1e3 * np.finfo(float).eps

#: Largest condition number ``lambda_max / lambda_min`` of a weight, and of ``diag(Q, R)``
#: (:func:`weight_pair`). The solvers certify their answers to tolerances relative to the
#: weights (the DARE's residual, the C-OPT's KKT residual); ``Q = diag(1e-16, 1, 1, 1)`` is
#: still certified by every solver on the paper's scenes, ``1e-320`` fails, and weights that
#: differ by more than ``1e12`` weigh a term below the others' round-off anyway.
MAX_WEIGHT_CONDITION = 1e12

#: Smallest normal float64: a weight entry below it (but not 0) is subnormal and underflows.
TINY = float(np.finfo(float).tiny)


def weight_matrix(value, n: int, path: str) -> np.ndarray:
    """A symmetric positive definite ``(n, n)`` weight from a diagonal or a full matrix.

    The one symmetry rule of the project (:data:`SYMMETRY_RTOL`): asymmetry within round-off
    of ``||W||`` is removed by returning ``(W + W') / 2`` (exactly symmetric); more is an
    error. Every solver (the DARE, both C-OPT solvers) takes its weights through here.

    Parameters
    ----------
    value : (n,) or (n, n) array_like
        The diagonal of the weight, or the weight itself (``Q`` of eq. cost_func has
        ``n = 4``, ``R`` has ``n = 2``).
    path : str
        The scenario field it came from, named in the error (``"Q"``).

    Returns
    -------
    W : (n, n) array
        Exactly symmetric, positive definite.

    Raises
    ------
    InputError
        Wrong shape, non-finite or subnormal entries, not symmetric, not positive definite,
        or a condition number above :data:`MAX_WEIGHT_CONDITION`.
    """
    W = np.array(value, dtype=float)
    if W.shape == (n,):
        W = np.diag(W)
    if W.shape != (n, n):
        raise InputError(
            path, f"expected {n} numbers (the diagonal) or a {n}x{n} matrix, got shape {W.shape}"
        )
    if not np.all(np.isfinite(W)):
        raise InputError(path, "entries must be finite numbers")
    asymmetry = float(np.linalg.norm(W - W.T))
    if asymmetry > SYMMETRY_RTOL * float(np.linalg.norm(W)):
        raise InputError(
            path, f"must be symmetric (||W - W'|| = {asymmetry:.3g} relative to ||W||)"
        )
    tiny = np.abs(W)[W != 0]
    if tiny.size and float(tiny.min()) < TINY:
        raise InputError(
            path,
            f"entry {float(tiny.min()):.3g} is subnormal (below {TINY:.3g}): it underflows in "
            "float64 arithmetic; set it to 0 or scale the weights",
        )
    W = 0.5 * (W + W.T)
    eig = np.linalg.eigvalsh(W)
    eig_min, eig_max = float(eig[0]), float(eig[-1])
    if eig_min <= 0:
        raise InputError(path, f"must be positive definite (smallest eigenvalue {eig_min:.3g})")
    if eig_max > MAX_WEIGHT_CONDITION * eig_min:
        raise InputError(path, _condition_message(eig_max / eig_min, "its condition number"))
    return W


def _condition_message(condition: float, what: str) -> str:
    return (
        f"{what} {condition:.3g} exceeds {MAX_WEIGHT_CONDITION:g}: the solvers' answers are "
        "certified to a tolerance relative to the weights, which float64 cannot meet beyond "
        "it; bring the weights' magnitudes closer together"
    )


def weight_pair(Q, R, n: int = N_STATE, m: int = N_ACTION) -> tuple[np.ndarray, np.ndarray]:
    """``Q`` and ``R`` of eq. (cost_func) through :func:`weight_matrix`, and their joint range.

    The cost weighs states by ``Q`` and actions by ``R`` together: the condition number of
    ``diag(Q, R)`` (largest eigenvalue of either over the smallest of either) must not exceed
    :data:`MAX_WEIGHT_CONDITION` either (``R = 1e-300 I`` next to ``Q = I`` is refused here,
    not by a solver's failed certificate at run time).

    Returns
    -------
    Q : (n, n) array
    R : (m, m) array

    Raises
    ------
    InputError
        As :func:`weight_matrix`, on ``producer.Q`` or ``producer.R``; for the joint range on
        the weight holding the smallest eigenvalue.
    """
    Q = weight_matrix(Q, n, "Q")
    R = weight_matrix(R, m, "R")
    eq, er = np.linalg.eigvalsh(Q), np.linalg.eigvalsh(R)
    low, high = min(eq[0], er[0]), max(eq[-1], er[-1])
    if high > MAX_WEIGHT_CONDITION * low:
        path = "Q" if eq[0] <= er[0] else "R"
        raise InputError(
            path, _condition_message(float(high / low), "the condition number of diag(Q, R)")
        )
    return Q, R
