"""Issue 19 follow-ups in the loop: a robot that its own motion noise takes beyond the
coordinate bound ends the run ``numerical`` in both engines, an omniscient producer plans
with the world's motion noise, not the receiver's model of it, and the Kalman kernel leaves to
the reference a run of more towers than its dense filter suits, or whose dense innovation
covariances would not fit its bound."""

from __future__ import annotations

import copy
import tomllib
import warnings

import numpy as np

from illusion import scenario_from_dict, simulate
from illusion.config.scenario import MAX_COORDINATE

from .conftest import SCENARIOS


def _stealth(**world) -> dict:
    with open(SCENARIOS / "noise-stealth.toml", "rb") as f:
        doc = tomllib.load(f)
    doc = copy.deepcopy(doc)
    doc["world"].update(world)
    return doc


def _scenario(doc: dict):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return scenario_from_dict(doc)


def test_a_robot_its_motion_noise_takes_out_of_the_scene_ends_numerical_in_both_engines():
    doc = _stealth(motion_noise=3e8)
    doc["producer"] = {"policy": "none", "goal": doc["producer"]["goal"]}
    scenario = _scenario(doc)
    runs = {engine: simulate(scenario, engine=engine) for engine in ("compiled", "reference")}
    for run in runs.values():
        assert run.outcome == "numerical"
        assert "beyond the coordinate bound" in run.reason
        far = np.abs(run.positions).max(axis=1)
        # Every position before the last is inside the bound; the last one (where the run
        # stopped, unsensed) is the first beyond it.
        assert far[-1] > MAX_COORDINATE
        assert (far[:-1] <= MAX_COORDINATE).all()
    compiled, reference = runs["compiled"], runs["reference"]
    assert compiled.engine == "handed-back"
    assert compiled.stages == reference.stages
    np.testing.assert_array_equal(compiled.positions, reference.positions)


def test_the_omniscient_stealth_producer_plans_with_the_worlds_motion_noise():
    # The receiver models w with process_noise 0.2; the world moves the robot by 1e9 per
    # axis. A producer that read only the receiver's model would steer and be caught on
    # every stage; one that reads the universe knows no reading keeps the budget.
    run = simulate(_scenario(_stealth(motion_noise=1e9)))
    assert run.outcome == "infeasible"
    assert run.stages == 0
    assert "rho" in run.reason
    assert all(d["alarms"] == 0 for d in run.summary()["detectors"].values())


def _many_towers(n: int, stages: int) -> dict:
    rng = np.random.default_rng(7)
    doc = _stealth()
    doc["towers"] = {"positions": rng.uniform(-50.0, 80.0, size=(n, 2)).tolist()}
    doc["producer"] = {"policy": "none", "goal": doc["producer"]["goal"]}
    doc["run"]["max_stages"] = stages
    doc["detectors"] = doc["detectors"][:1]
    return doc


def test_the_kalman_kernel_hands_more_towers_than_its_dense_filter_suits_to_the_reference():
    """Issue 19 review: the kernel's filter is the dense one (``S`` formed, a dense solve:
    ``O(n^3)`` a stage), so 1,000 towers over 9 stages took 0.42 s compiled against the
    reference's 0.04 s (``O(n)``). Up to ``MAX_DENSE_TOWERS`` the kernel runs; beyond, the
    reference."""
    from illusion import fastnoise

    n = fastnoise.MAX_DENSE_TOWERS
    at = simulate(_scenario(_many_towers(n, 30)), engine="auto")
    beyond = simulate(_scenario(_many_towers(n + 1, 30)), engine="auto")
    assert at.engine in ("compiled", "handed-back")
    assert beyond.engine == "reference"
    assert simulate(_scenario(_many_towers(1000, 9)), engine="auto").engine == "reference"


def test_the_kalman_kernel_hands_long_runs_to_the_reference_by_its_memory_bound():
    from illusion import fastnoise

    # (stages + 1) n^2 numbers of innovation covariance, at most MAX_COVARIANCE_VALUES.
    n = 40
    stages = fastnoise.MAX_COVARIANCE_VALUES // n**2 - 1
    assert (stages + 1) * n**2 <= fastnoise.MAX_COVARIANCE_VALUES < (stages + 2) * n**2
    inside = simulate(_scenario(_many_towers(n, stages)), engine="auto")
    outside = simulate(_scenario(_many_towers(n, stages + 1)), engine="auto")
    assert inside.engine in ("compiled", "handed-back")
    assert outside.engine == "reference"
