"""The LQR producer: eq. (cost_func), the discrete algebraic Riccati equation, ``K_p``."""

from __future__ import annotations

import numpy as np
import scipy.linalg

from illusion.errors import InputError, NumericalError
from illusion.producers.model import N_ACTION, N_STATE, weight_pair

#: Relative residual of the DARE above which a returned ``P`` is not accepted.
DARE_RTOL = 1e-8


def _check_shape(M: np.ndarray, shape: tuple[int, int], name: str) -> None:
    if M.shape != shape:
        raise InputError(name, f"expected shape {shape}, got {M.shape}")


def dare_residual(A, B, Q, R, P) -> np.ndarray:
    """``Q + A^T (P - P B (R + B^T P B)^{-1} B^T P) A - P``: zero at the DARE's solution."""
    S = R + B.T @ P @ B
    return Q + A.T @ (P - P @ B @ np.linalg.solve(S, B.T @ P)) @ A - P


def solve_dare(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Stabilising solution ``P`` of ``P = Q + A^T (P - P B (R + B^T P B)^{-1} B^T P) A``.

    Parameters
    ----------
    A : (n, n) array
    B : (n, m) array
    Q : (n, n) array, symmetric positive definite
    R : (m, m) array, symmetric positive definite
        Both pass :func:`~illusion.producers.model.weight_matrix` (its symmetry rule).

    Returns
    -------
    P : (n, n) array

    Raises
    ------
    NumericalError
        When the solver fails or its answer does not satisfy the equation to
        :data:`DARE_RTOL` (relative to ``||Q|| + ||P||``).
    """
    # The project's one symmetry rule (round-off asymmetry is removed, more is an error):
    # scipy's DARE demands exact symmetry.
    Q, R = weight_pair(Q, R, A.shape[0], B.shape[1])
    try:
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise NumericalError(f"the DARE has no stabilising solution: {exc}") from exc
    residual = np.linalg.norm(dare_residual(A, B, Q, R, P))
    if not np.all(np.isfinite(P)) or residual > DARE_RTOL * (np.linalg.norm(Q) + np.linalg.norm(P)):
        raise NumericalError(f"the DARE solution does not check (residual {residual:.3g})")
    return P


class LQRPolicy:
    """The LQR producer policy ``pi^p(z) = -K_p z`` minimising eq. (cost_func).

    ``K_p = (B^T P B + R)^{-1} B^T P A`` with ``P`` from :func:`solve_dare`.

    Parameters
    ----------
    A : (4, 4) array
    B : (4, 2) array
    Q : (4,) or (4, 4) array_like
        State weight (diagonal or full), symmetric positive definite.
    R : (2,) or (2, 2) array_like
        Action weight (diagonal or full), symmetric positive definite.

    Attributes
    ----------
    gain : (2, 4) array
        ``K_p``.
    P : (4, 4) array
        The DARE's stabilising solution.
    """

    def __init__(self, A: np.ndarray, B: np.ndarray, Q, R) -> None:
        A = np.asarray(A, dtype=float)
        B = np.asarray(B, dtype=float)
        _check_shape(A, (N_STATE, N_STATE), "A")
        _check_shape(B, (N_STATE, N_ACTION), "B")
        self.A, self.B = A, B
        self.Q, self.R = weight_pair(Q, R, N_STATE, N_ACTION)
        self.P = solve_dare(A, B, self.Q, self.R)
        self.gain = np.linalg.solve(B.T @ self.P @ B + self.R, B.T @ self.P @ A)
        eig = np.abs(np.linalg.eigvals(A - B @ self.gain))
        if np.max(eig) >= 1.0:
            raise NumericalError(f"the LQR closed loop is not stable (|eig| up to {eig.max():.6g})")

    def __call__(self, z: np.ndarray) -> np.ndarray:
        """``u^p = -K_p z``, ``z : (4,) array`` -> ``(2,) array``."""
        return -self.gain @ z
