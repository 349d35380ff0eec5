"""Definitions (Correspondence), (Plausibility), (Reality), (Illusion) on hand-made pairs."""

from __future__ import annotations

import numpy as np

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
