"""The closed loop through the physics, against the paper and an independent linear model."""

from __future__ import annotations

import numpy as np
import pytest

from illusion import load_scenario, scenario_from_dict, simulate
from illusion.sensing import received_intensity

from .conftest import SCENARIOS


def linear_model_run(gain_kr, K_p, start, goal_r, goal_p, tolerance, max_stages=1000):
    """eq. affine_model by hand: omega += K_r (x_G^r - iota); iota += u, u = -K_p z."""
    omega, iota = np.array(start, float), np.array(start, float)
    positions, istates = [omega.copy()], [iota.copy()]
    while np.linalg.norm(goal_r - iota) >= tolerance and len(positions) <= max_stages:
        z = np.concatenate([omega - goal_p, goal_r - iota])
        u = -K_p @ z
        omega, iota = omega + gain_kr * (goal_r - iota), iota + u
        positions.append(omega.copy())
        istates.append(iota.copy())
    return np.array(positions), np.array(istates)


def test_paper_lqr_reproduces_the_paper():
    run = simulate(load_scenario(SCENARIOS / "paper-lqr.toml"))
    assert run.stages == 31
    assert run.terminated and run.reason is None
    assert run.producer_goal_error < 0.01
    assert run.belief_error < 0.005
    assert run.illusion and run.all_plausible
    np.testing.assert_array_equal(
        np.round(run.gain, 2) + 0.0, [[-0.54, 0, -0.87, 0], [0, -0.54, 0, -0.87]]
    )


@pytest.mark.parametrize("goal_p", [[0.0, 0.0], [10.0, -5.0], [-30.0, 45.0]])
def test_physics_matches_the_linear_model(paper_lqr, goal_p):
    paper_lqr["producer"]["goal"] = goal_p
    run = simulate(scenario_from_dict(paper_lqr))
    pos, ist = linear_model_run(
        0.3, run.gain, [20, 30], np.array([40.0, 40.0]), np.array(goal_p), 0.005
    )
    assert run.stages == pos.shape[0] - 1
    np.testing.assert_allclose(run.positions, pos, atol=1e-8)
    np.testing.assert_allclose(run.istates, ist, atol=1e-8)


def test_producer_goal_away_from_the_origin(paper_lqr):
    paper_lqr["producer"]["goal"] = [10.0, -5.0]
    paper_lqr["run"]["tolerance"] = 1e-4
    run = simulate(scenario_from_dict(paper_lqr))
    assert run.terminated
    assert np.linalg.norm(run.final_position - [10.0, -5.0]) < 1e-3
    assert run.belief_error < 1e-4
    assert run.illusion


def test_trajectory_is_self_consistent():
    """Each row's intensities, measured at its position by the receiver's own sensor model,
    trilaterate to its I-state; and they realise eq. Istate_to_intensity by hand."""
    scenario = load_scenario(SCENARIOS / "paper-lqr.toml")
    run = simulate(scenario)
    from illusion import build_receiver

    sensor = build_receiver(scenario).sensor
    towers = np.array(scenario.towers.positions)
    for position, istate, s in zip(run.positions, run.istates, run.intensities, strict=True):
        y = received_intensity(towers, s, position)
        np.testing.assert_allclose(sensor.preimage(y), istate, atol=1e-8)
        by_hand = (1 + np.sum((towers - position) ** 2, 1)) / (
            1 + np.sum((towers - istate) ** 2, 1)
        )
        np.testing.assert_allclose(s, by_hand, rtol=1e-9)


def test_four_towers_give_the_same_trajectory(paper_lqr):
    three = simulate(scenario_from_dict(paper_lqr))
    paper_lqr["towers"]["positions"] = [*paper_lqr["towers"]["positions"], [70.0, 70.0]]
    paper_lqr["towers"]["calibration"] = [1.0, 2.0, 0.5, 3.0]
    four = simulate(scenario_from_dict(paper_lqr))
    np.testing.assert_allclose(four.positions, three.positions, atol=1e-8)
    assert four.intensities.shape == (32, 4)


def test_stage_budget_ends_the_run(paper_lqr):
    paper_lqr["run"]["max_stages"] = 5
    run = simulate(scenario_from_dict(paper_lqr))
    assert run.stages == 5 and not run.terminated
    assert run.reason == "max_stages (5) reached before ||e|| < 0.005"


def test_run_json_shapes(paper_lqr):
    run = simulate(scenario_from_dict(paper_lqr))
    doc = run.to_json()
    assert doc["stages"] == 31
    assert len(doc["trajectory"]["position"]) == 32
    assert len(doc["trajectory"]["istate"]) == 32
    assert len(doc["trajectory"]["action"]) == 31
    assert len(doc["trajectory"]["intensity"]) == 32
    assert doc["scenario"]["towers"]["calibration"] == [1.0, 1.0, 1.0]
    np.testing.assert_allclose(doc["max_abs_action"], np.max(np.abs(run.actions), axis=0))
    assert set(run.summary()) == set(doc) - {"trajectory"}
