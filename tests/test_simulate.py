"""The closed loop through the physics, against the paper and an independent linear model."""

from __future__ import annotations

import numpy as np
import pytest

from illusion import ScenarioError, load_scenario, scenario_from_dict, simulate
from illusion.loop import build_producer, build_receiver
from illusion.world.sensing import received_intensity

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


# --- issue 9: outcomes, non-finite values, re-validation, the summary line ------------------


@pytest.fixture
def paper_mpc() -> dict:
    return load_scenario(SCENARIOS / "paper-mpc.toml").to_dict()


def test_outcomes_of_the_paper_runs():
    got = {
        name: simulate(load_scenario(SCENARIOS / f"{name}.toml"))
        for name in ("paper-lqr", "paper-lqr-vs-advanced")
    }
    lqr, caught = got["paper-lqr"], got["paper-lqr-vs-advanced"]
    assert (lqr.outcome, lqr.terminated, lqr.reason) == ("terminated", True, None)
    assert (caught.outcome, caught.terminated, caught.stages) == ("implausible", False, 1)
    summary = lqr.summary()
    assert summary["outcome"] == "terminated"
    # ||omega^r - x_G^p|| by hand from the final row, against goal_radius = 0.01.
    assert summary["producer_goal_reached"] is bool(np.hypot(*lqr.positions[-1]) < 0.01)
    assert summary["producer_goal_reached"] is True
    assert caught.summary()["producer_goal_reached"] is False


def test_budget_outcome(paper_lqr):
    paper_lqr["run"]["max_stages"] = 1
    run = simulate(scenario_from_dict(paper_lqr))
    assert (run.outcome, run.stages, run.terminated) == ("budget", 1, False)
    assert repr(run).startswith("<Run 'paper-lqr': 1 stage, budget: max_stages (1) reached")


def test_goal_radius_decides_producer_goal_reached(paper_lqr):
    # The run ends 0.0048 from x_G^p = 0 (by the final row); radius 0.001 is not reached.
    paper_lqr["run"]["goal_radius"] = 0.001
    run = simulate(scenario_from_dict(paper_lqr))
    assert run.outcome == "terminated" and not run.producer_goal_reached
    assert "(NOT reached: >= goal radius 0.001)" in repr(run)


def test_terminated_far_from_the_producer_goal_is_not_called_a_success(paper_lqr):
    """A receiver that believes it arrived while the producer's goal is far away: the line
    says so. With Q = diag(1e-3, 1e-3, 1, 1) the producer cares mostly that the receiver
    believes it arrived, little where it really is (0.158 from x_G^p when it terminates)."""
    paper_lqr["producer"]["Q"] = [1e-3, 1e-3, 1.0, 1.0]
    run = simulate(scenario_from_dict(paper_lqr))
    assert run.outcome == "terminated"
    far = float(np.linalg.norm(run.positions[-1]))
    assert far > 0.01
    assert run.summary()["producer_goal_reached"] is False
    assert f"producer goal error {far:.6g} (NOT reached: >= goal radius 0.01)" in repr(run)
    assert repr(run).startswith(f"<Run 'paper-lqr': {run.stages} stages, terminated")


@pytest.mark.parametrize("far", [1e6, 1e7, 1e8])
def test_precision_lost_far_from_the_towers_is_numerical(paper_lqr, far):
    """Before: gated receivers 1e5..1e8 away were "caught" by round-off ("implausible", exit
    0), and this LQR run "terminated" in 30 stages with fixes off by up to ~1e-2 at 1e7 (3 at
    1e8), silently. Now 1e5 runs; 1e6 and beyond say that precision is lost."""
    for key in ("goal", "start"):
        paper_lqr["receiver"][key] = [far + v for v in paper_lqr["receiver"][key]]
    paper_lqr["producer"]["goal"] = [far, far]
    run = simulate(scenario_from_dict(paper_lqr))
    assert (run.outcome, run.terminated, run.stages) == ("numerical", False, 0)
    assert run.reason.startswith("precision lost at stage 1: the trilateration's round-off bound")
    assert "exceeds 0.001 x the termination tolerance 0.005" in run.reason


def test_far_from_the_towers_but_precise_enough_runs(paper_mpc):
    off = 1e5
    paper_mpc["receiver"]["start"] = [off, off]
    paper_mpc["receiver"]["goal"] = [off + 20, off + 10]
    paper_mpc["producer"]["goal"] = [off - 20, off]
    run = simulate(scenario_from_dict(paper_mpc))
    # Before: "implausible" at stage 3, the preimage [100002.0, 100002.0] "outside" the gate
    # [100000, 100002]^2 by round-off. The same relative problem at the origin takes 84 stages.
    paper_mpc["receiver"]["start"] = [0.0, 0.0]
    paper_mpc["receiver"]["goal"] = [20.0, 10.0]
    paper_mpc["producer"]["goal"] = [-20.0, 0.0]
    near = simulate(scenario_from_dict(paper_mpc))
    assert (run.outcome, run.stages) == ("terminated", near.stages)
    # iota_1 = omega_1: round-off of the far fix is no illusion; the verdicts are the same.
    assert not run.illusions[0]
    assert list(run.illusions) == list(near.illusions)


def test_nan_start_built_with_model_construct_is_a_scenario_error():
    scenario = load_scenario(SCENARIOS / "paper-lqr.toml")
    rx = scenario.receiver.model_construct(
        **{**scenario.receiver.model_dump(), "start": [float("nan"), 30.0]}
    )
    bad = scenario.model_construct(**{**dict(scenario), "receiver": rx})
    with pytest.raises(ScenarioError, match="must be a finite number") as info:
        simulate(bad)
    assert info.value.path == "receiver.start.0"


def test_a_negative_gain_built_with_model_construct_is_refused():
    scenario = load_scenario(SCENARIOS / "paper-lqr.toml")
    rx = scenario.receiver.model_construct(**{**scenario.receiver.model_dump(), "gain": 0.0})
    with pytest.raises(ScenarioError) as info:
        simulate(scenario.model_construct(**{**dict(scenario), "receiver": rx}))
    assert info.value.path == "receiver.gain"


class _Wrapped:
    """A custom producer around the scenario's own, with a fault injected into its answer."""

    def __init__(self, scenario, fault):
        self.receiver = build_receiver(scenario)
        self.inner = build_producer(scenario, self.receiver)
        self.policy, self.goal, self.fault = self.inner.policy, self.inner.goal, fault
        self.observation = self.inner.observation

    def act(self, observation, stage):
        u, s = self.inner.act(observation, stage)
        return self.fault(np.array(u), np.array(s))


def _inf_intensity(u, s):
    s[2] = np.inf
    return u, s


def _nan_action(u, s):
    u[1] = np.nan
    return u, s


def _negative_intensity(u, s):
    s[1] = -0.5
    return u, s


@pytest.mark.parametrize(
    ("fault", "reason"),
    [
        (
            _inf_intensity,
            "the producer's intensities for stage 2 (omega^t_2): not finite, s[2] = inf",
        ),
        # Before: this run "terminated" in 31 stages with a NaN action recorded.
        (_nan_action, "the producer's action u^p at stage 1: not finite, u^p[1] = nan"),
        (
            _negative_intensity,
            "the producer's intensities for stage 2 are not positive: s[1] = -0.5",
        ),
    ],
)
def test_a_custom_producer_returning_bad_values_is_named(fault, reason):
    """Before: inf or negative intensities were reported as "r > s_c" (implausible)."""
    scenario = load_scenario(SCENARIOS / "paper-lqr.toml")
    producer = _Wrapped(scenario, fault)
    run = simulate(scenario, receiver=producer.receiver, producer=producer)
    assert (run.outcome, run.terminated, run.stages) == ("numerical", False, 0)
    assert run.reason.startswith(reason)
    assert run.to_json()["outcome"] == "numerical"


def test_a_solver_failure_is_a_numerical_outcome():
    from illusion import NumericalError

    scenario = load_scenario(SCENARIOS / "paper-lqr.toml")

    def fail(u, s):
        raise NumericalError("the QP solver stalled")

    producer = _Wrapped(scenario, fail)
    run = simulate(scenario, receiver=producer.receiver, producer=producer)
    assert run.outcome == "numerical"
    assert run.reason == (
        "the producer's problem failed numerically at stage 1: the QP solver stalled"
    )


def test_plural_agreement_in_the_summary_line(paper_lqr):
    paper_lqr["run"]["max_stages"] = 2
    assert "2 stages, budget" in repr(simulate(scenario_from_dict(paper_lqr)))
    caught = simulate(load_scenario(SCENARIOS / "paper-lqr-vs-advanced.toml"))
    assert repr(caught).startswith(
        "<Run 'paper-lqr-vs-advanced': caught at stage 2 by the receiver after 1 stage: its "
        "I-state became empty (implausible): the preimage "
    )
