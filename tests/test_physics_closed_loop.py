"""Fuzz: the whole closed loop far from, and around, its towers (issue 9).

A simple receiver (no gate) facing the LQR producer can only end "terminated" (or "budget"):
nothing in the paper makes its I-state empty. Moved anywhere in the plane, at any scale,
every run either follows the paper's linear model (eq. affine_model, iterated here by hand)
to a small fraction of its tolerance, or says "numerical" because the trilateration's
round-off, estimated here independently as ``eps (1 + D^2) / sigma_min``, is really too big.
Before this issue 6 of 50 such random scenes silently spent their 200-stage budget (the
round-off of the far fixes kept ``||e||`` above the tolerance); gated receivers ended
"implausible" (round-off read as an illusion caught, see test_physics_invariance).
"""

from __future__ import annotations

import copy
import warnings

import numpy as np
from hypothesis import assume, event, given, settings
from hypothesis import strategies as st

from illusion import scenario_from_dict, simulate
from illusion.loop import PRECISION_FRACTION

from .conftest import PAPER_LQR

EPS = float(np.finfo(float).eps)


def linear_model(K_r, K_p, start, goal_r, goal_p, tolerance, max_stages):
    """eq. affine_model: omega += K_r (x_G^r - iota); iota += u, u = -K_p z."""
    omega, iota = np.array(start, float), np.array(start, float)
    positions = [omega.copy()]
    while np.linalg.norm(goal_r - iota) >= tolerance and len(positions) <= max_stages:
        z = np.concatenate([omega - goal_p, goal_r - iota])
        u = -K_p @ z
        omega, iota = omega + K_r * (goal_r - iota), iota + u
        positions.append(omega.copy())
    return np.array(positions)


def sigma_min(towers: np.ndarray) -> float:
    """Smallest singular value of the centred towers from the 2x2 scatter matrix in closed
    form (not numpy's SVD)."""
    c = towers - towers.mean(axis=0)
    sxx, syy, sxy = np.sum(c[:, 0] ** 2), np.sum(c[:, 1] ** 2), np.sum(c[:, 0] * c[:, 1])
    return float(np.sqrt((sxx + syy) / 2 - np.hypot((sxx - syy) / 2, sxy)))


@settings(max_examples=60, deadline=None)
@given(
    lam=st.floats(1e-2, 1e3),
    shift=st.tuples(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6)),
    away=st.floats(0.0, 7.0),
    angle=st.floats(0.0, 2 * np.pi),
)
def test_far_or_near_the_run_follows_the_paper_or_says_numerical(lam, shift, away, angle):
    doc = copy.deepcopy(PAPER_LQR)
    towers = lam * np.array(doc["towers"]["positions"]) + shift
    # The receiver's scene (start, both goals) 10^away scene sizes from the towers.
    offset = lam * 10.0**away * 60.0 * np.array([np.cos(angle), np.sin(angle)])
    start = lam * np.array([20.0, 30.0]) + shift + offset
    goal_r = lam * np.array([40.0, 40.0]) + shift + offset
    goal_p = shift + offset
    # Scenarios keep coordinates within 1e9 (beyond, 1 + d^2 overflows in derived quantities).
    assume(max(np.max(np.abs(p)) for p in (start, goal_r, goal_p)) < 5e8)
    tolerance = 0.005 * lam
    doc["towers"]["positions"] = towers.tolist()
    doc["receiver"].update(goal=goal_r.tolist(), start=start.tolist())
    doc["producer"]["goal"] = goal_p.tolist()
    doc["run"] = {"tolerance": tolerance, "max_stages": 200}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run = simulate(scenario_from_dict(doc))
    # The independent estimate of the round-off of one fix, at the farthest the run goes.
    D = max(np.max(np.linalg.norm(towers - p, axis=1)) for p in (start, goal_r, goal_p))
    estimate = EPS * (1.0 + D**2) / sigma_min(towers)
    need = PRECISION_FRACTION * tolerance
    assert run.outcome in ("terminated", "numerical"), run.reason
    event(run.outcome)
    if run.outcome == "numerical":
        assert run.reason.startswith("precision lost at stage"), run.reason
        # Never declared for a negligible round-off (the bound is first order, <= 100x).
        assert estimate > need / 100, (estimate, need)
        return
    # Never ignored when round-off is really as big as what the run needs.
    assert estimate < 10 * need, (estimate, need)
    expected = linear_model(0.3, run.gain, start, goal_r, goal_p, tolerance, 200)
    assert abs(run.stages - (expected.shape[0] - 1)) <= 1
    rows = min(run.positions.shape[0], expected.shape[0])
    size = np.max(np.abs(expected)) + lam * 100
    np.testing.assert_allclose(
        run.positions[:rows], expected[:rows], rtol=0, atol=0.05 * tolerance + 1e-12 * size
    )


def test_illusion_run_of_a_scene_too_far_from_its_towers_exits_1(tmp_path, capsys):
    """`illusion run` on the paper's example moved 1e6 away from its towers: one `error:`
    line naming the lost precision, exit 1, and run.json says outcome "numerical"."""
    import json

    from illusion.cli import main

    from .tomlwrite import dumps

    doc = copy.deepcopy(PAPER_LQR)
    doc["receiver"]["start"] = [1e6 + 20.0, 1e6 + 30.0]
    doc["receiver"]["goal"] = [1e6 + 40.0, 1e6 + 40.0]
    doc["producer"]["goal"] = [1e6, 1e6]
    path = tmp_path / "far.toml"
    path.write_text(dumps(doc))
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err.splitlines()
    errors = [line for line in err if line.startswith("error: ")]
    assert len(errors) == 1 and "precision lost at stage 1" in errors[0]
    written = json.loads((tmp_path / "out" / "run.json").read_text())
    assert (written["outcome"], written["terminated"]) == ("numerical", False)
    assert written["reason"].startswith("precision lost at stage 1: the trilateration's")
