"""Definitions (Correspondence), (Plausibility), (Reality), (Illusion) on hand-made pairs."""

from __future__ import annotations

import numpy as np
import pytest

from illusion import corresponds, in_reality, is_illusion, is_plausible


def test_empty_istate_is_implausible_and_no_illusion():
    assert not is_plausible(None)
    assert not in_reality(None, np.zeros(2))
    assert not is_illusion(None, np.zeros(2))


def test_true_belief_is_reality_not_illusion():
    x = np.array([3.0, 4.0])
    assert is_plausible(x) and corresponds(x, x) and in_reality(x, x)
    assert not is_illusion(x, x + 1e-9)


def test_false_belief_is_an_illusion():
    # The paper's final pair: the receiver believes x_G^r = (40, 40), it is at x_G^p = (0, 0).
    assert is_illusion(np.array([40.0, 40.0]), np.array([0.0, 0.0]))
    assert is_illusion(np.array([0.0, 1e-3]), np.zeros(2))


def test_correspondence_is_relative_to_the_run_tolerance():
    """The paper's final pair at 1e-8 of its unit: 5.7e-7 apart, below the default 1e-6 but
    1e4 times the run's own resolution (tolerance 5e-11): still an illusion for the run."""
    from illusion.plausibility import correspondence_atol
    from illusion.run import Run

    lam = 1e-8
    believed, true = lam * np.array([40.0, 40.0]), np.zeros(2)
    assert not is_illusion(believed, true)  # the default absolute tolerance cannot see it
    atol = correspondence_atol(0.005 * lam)
    assert atol == 0.005 * lam * 2e-3
    assert is_illusion(believed, true, atol)
    run = Run(
        name="tiny",
        scenario={"run": {"tolerance": 0.005 * lam}},
        positions=np.array([lam * np.array([20.0, 30.0]), true]),
        istates=np.array([lam * np.array([20.0, 30.0]), believed]),
        actions=np.zeros((1, 2)),
        intensities=np.ones((2, 3)),
        terminated=True,
        reason=None,
        receiver_goal=believed,
        producer_goal=true,
    )
    assert run.illusion and list(run.illusions) == [False, True]
    assert run.outcome == "terminated"
    # Twice the precision the simulator guarantees for a fix (1e-3 of the tolerance).
    from illusion.loop import PRECISION_FRACTION

    assert correspondence_atol(0.005) == pytest.approx(2 * PRECISION_FRACTION * 0.005, rel=1e-15)
