"""LQR producer: eq. lin_model_AB, the controllability test, the DARE and K_p."""

from __future__ import annotations

import numpy as np
import pytest

from illusion import (
    InputError,
    LQRPolicy,
    NumericalError,
    check_controllable,
    producer_model,
)
from illusion.producers.lqr import dare_residual, solve_dare
from illusion.producers.model import controllability_matrix

PAPER_KP = np.array([[-0.54, 0, -0.87, 0], [0, -0.54, 0, -0.87]])


def riccati_value_iteration(A, B, Q, R, iterations=20000, tol=1e-14):
    """Independent K_p: iterate the Riccati difference equation from P = Q to its fixed point.

    A different algorithm from scipy's generalised-Schur DARE solver used by the package.
    """
    P = Q.copy()
    for _ in range(iterations):
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P_next = Q + A.T @ P @ (A - B @ K)
        if np.max(np.abs(P_next - P)) < tol * np.max(np.abs(P)):
            P = P_next
            break
        P = P_next
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A), P


def test_model_matches_the_paper_by_hand():
    A, B = producer_model(0.3)
    expected_A = np.array([[1, 0, 0.3, 0], [0, 1, 0, 0.3], [0, 0, 1, 0], [0, 0, 0, 1]])
    expected_B = np.array([[0, 0], [0, 0], [-1, 0], [0, -1]])
    np.testing.assert_array_equal(A, expected_A)
    np.testing.assert_array_equal(B, expected_B)


def test_controllability_rank():
    A, B = producer_model(0.3)
    assert np.linalg.matrix_rank(controllability_matrix(A, B)) == 4
    A0, B0 = producer_model(0.0)
    assert np.linalg.matrix_rank(controllability_matrix(A0, B0)) == 2
    with pytest.raises(InputError, match="uncontrollable") as info:
        check_controllable(0.0)
    assert info.value.path == "gain"


def test_paper_gain_to_two_decimals():
    A, B = producer_model(0.3)
    policy = LQRPolicy(A, B, np.ones(4), np.ones(2))
    np.testing.assert_array_equal(np.round(policy.gain, 2) + 0.0, PAPER_KP)


@pytest.mark.parametrize(
    ("gain", "Q", "R"),
    [
        (0.3, np.eye(4), np.eye(2)),
        (0.7, np.diag([2.0, 0.5, 3.0, 1.0]), np.diag([0.1, 4.0])),
        (
            -0.2,
            np.array([[2, 0.5, 0, 0], [0.5, 1, 0, 0.1], [0, 0, 1, 0], [0, 0.1, 0, 3]]),
            np.array([[1.0, 0.3], [0.3, 2.0]]),
        ),
    ],
)
def test_gain_against_value_iteration(gain, Q, R):
    A, B = producer_model(gain)
    policy = LQRPolicy(A, B, Q, R)
    K_vi, P_vi = riccati_value_iteration(A, B, Q, R)
    np.testing.assert_allclose(policy.gain, K_vi, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(policy.P, P_vi, rtol=1e-8)
    # The DARE residual vanishes and the closed loop is Schur stable.
    assert np.linalg.norm(dare_residual(A, B, Q, R, policy.P)) < 1e-9 * np.linalg.norm(policy.P)
    assert np.max(np.abs(np.linalg.eigvals(A - B @ policy.gain))) < 1.0


@pytest.mark.parametrize(
    ("Q", "R", "path", "message"),
    [
        ([1, 1, 1, -1], [1, 1], "Q", "must be positive definite"),
        (
            [[1, 2, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
            [1, 1],
            "Q",
            "must be symmetric",
        ),
        ([1, 1, 1, 1], [1, 0], "R", "must be positive definite"),
        ([1, 1, 1], [1, 1], "Q", "expected 4 numbers"),
    ],
)
def test_bad_weights(Q, R, path, message):
    A, B = producer_model(0.3)
    with pytest.raises(InputError, match=message) as info:
        LQRPolicy(A, B, Q, R)
    assert info.value.path == path


def test_dare_without_stabilising_solution_is_a_numerical_error():
    # K_r = 0 leaves omega^r uncontrollable with an eigenvalue on the unit circle.
    A, B = producer_model(0.0)
    with pytest.raises(NumericalError):
        solve_dare(A, B, np.eye(4), np.eye(2))


def test_one_symmetry_rule_for_the_weights():
    """Asymmetry within round-off (1e-13) is accepted and removed exactly, by the weight
    check and by the DARE alike (before, scipy's DARE rejected what the check passed); a
    real asymmetry (1e-6) is rejected by both."""
    from illusion.producers.model import weight_matrix

    A, B = producer_model(0.3)
    Q = np.eye(4)
    Q[0, 1] = 1e-13
    W = weight_matrix(Q, 4, "producer.Q")
    np.testing.assert_array_equal(W, W.T)
    assert W[0, 1] == 0.5e-13
    K_vi, _ = riccati_value_iteration(A, B, W, np.eye(2))
    np.testing.assert_allclose(LQRPolicy(A, B, Q, np.eye(2)).gain, K_vi, rtol=1e-8, atol=1e-10)
    solve_dare(A, B, Q, np.eye(2))  # no error
    Q[0, 1] = 1e-6
    with pytest.raises(InputError, match="symmetric"):
        weight_matrix(Q, 4, "producer.Q")
    with pytest.raises(InputError, match="symmetric"):
        solve_dare(A, B, Q, np.eye(2))
