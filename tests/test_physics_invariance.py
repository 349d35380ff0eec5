"""A change of origin or of unit of the whole scene gives the same run (issue 9).

The loop is equivariant under ``x -> lam x + T`` applied to towers, goals and start, with the
lengths (tolerance, Theta, goal radius) scaled by ``lam``: the producer's model (eq.
lin_model) is linear and its weights do not see the unit, and the trilateration returns the
I-state whatever the sensor law's unit. So every stage count and outcome must be the paper's,
and every position ``lam x + T`` of the reference run to relative round-off (of the
coordinates' size ``|T| + lam * scene``). Before the sensing was conditioned, 6 of these 32
runs ended "implausible" at stage 1 or 2 (round-off read as an illusion caught).
"""

from __future__ import annotations

import copy
import warnings

import numpy as np
import pytest

from illusion import load_scenario, scenario_from_dict, simulate

from .conftest import SCENARIOS

EXPECTED = {
    "paper-lqr": (31, "terminated"),
    "paper-mpc": (84, "terminated"),
    "paper-mpc-motion-aware": (62, "terminated"),
    "paper-lqr-vs-advanced": (1, "implausible"),
}

#: The scene's own size (the towers span ~65 units).
SCENE = 100.0


def transformed(doc: dict, lam: float, shift: tuple[float, float]) -> dict:
    """The scenario with every point mapped by ``x -> lam x + shift``, lengths by ``lam``."""
    doc = copy.deepcopy(doc)

    def f(p):
        return [lam * p[0] + shift[0], lam * p[1] + shift[1]]

    doc["towers"]["positions"] = [f(p) for p in doc["towers"]["positions"]]
    doc["receiver"]["goal"] = f(doc["receiver"]["goal"])
    doc["receiver"]["start"] = f(doc["receiver"]["start"])
    doc["producer"]["goal"] = f(doc["producer"]["goal"])
    if doc["receiver"].get("disturbance") is not None:
        doc["receiver"]["disturbance"] = [
            [lam * a, lam * b] for a, b in doc["receiver"]["disturbance"]
        ]
    doc["run"]["tolerance"] *= lam
    doc["run"]["goal_radius"] *= lam
    return doc


def _simulate(doc):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return simulate(scenario_from_dict(doc))


@pytest.fixture(scope="module")
def references():
    return {
        name: (
            load_scenario(SCENARIOS / f"{name}.toml").to_dict(),
            simulate(load_scenario(SCENARIOS / f"{name}.toml")),
        )
        for name in EXPECTED
    }


@pytest.mark.parametrize("name", list(EXPECTED))
@pytest.mark.parametrize(
    ("lam", "shift"),
    [
        (1.0, (1e5, 1e5)),
        (1.0, (-1e5, 3e4)),
        (1e-3, (0.0, 0.0)),
        (1e-3, (1e5, -3e4)),
        (1e-2, (1e5, -3e4)),
        (1e2, (0.0, 0.0)),
        (1e3, (1e5, -3e4)),
        (1.0, (1e3, -1e4)),
    ],
)
def test_the_same_run_in_any_frame(references, name, lam, shift):
    doc, ref = references[name]
    stages, outcome = EXPECTED[name]
    assert (ref.stages, ref.outcome) == (stages, outcome)  # the paper's numbers
    run = _simulate(transformed(doc, lam, shift))
    assert (run.stages, run.outcome, run.terminated) == (stages, outcome, ref.terminated)
    size = float(np.max(np.abs(shift))) + lam * SCENE
    expected = lam * ref.positions + np.array(shift)
    # Round-off of coordinates of this size, through a closed loop of <= 85 stages.
    np.testing.assert_allclose(run.positions, expected, rtol=0, atol=1e-11 * size)
    finite = np.isfinite(ref.istates[:, 0])
    np.testing.assert_allclose(
        run.istates[finite], lam * ref.istates[finite] + np.array(shift), rtol=0, atol=1e-11 * size
    )
    assert run.producer_goal_reached == ref.producer_goal_reached
    assert run.illusion == ref.illusion and run.all_plausible == ref.all_plausible


def test_the_caught_reason_keeps_its_text():
    run = simulate(load_scenario(SCENARIOS / "paper-lqr-vs-advanced.toml"))
    assert run.reason == (
        "the receiver's I-state became empty (implausible) at stage 2: the preimage "
        "[48.209373, 54.910935] lies outside the gate [19, 21] x [29, 31]"
    )


def test_a_small_scene_keeps_the_digits_of_its_reason(references):
    # At 1e-4 of the paper's unit a 6-decimal reason would print the gate as [0.0019, 0.0021]
    # and the preimage to 2 digits; the decimals follow the gate's width.
    doc, _ = references["paper-lqr-vs-advanced"]
    run = _simulate(transformed(doc, 1e-4, (0.0, 0.0)))
    assert run.outcome == "implausible" and run.stages == 1
    assert "lies outside the gate [0.0019, 0.0021] x [0.0029, 0.0031]" in run.reason
    assert "the preimage [0.0048209373" in run.reason


def test_a_far_scene_keeps_the_digits_of_its_gate(references):
    # Before: 6 significant digits printed this gate as [1e+06, 1e+06] x [1e+06, 1e+06].
    doc, _ = references["paper-lqr-vs-advanced"]
    run = _simulate(transformed(doc, 1.0, (1e6, 1e6)))
    assert run.outcome == "implausible" and run.stages == 1
    assert "lies outside the gate [1000019, 1000021] x [1000029, 1000031]" in run.reason
    assert "the preimage [1000048.209373, 1000054.910935]" in run.reason
