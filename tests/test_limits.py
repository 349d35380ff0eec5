"""Transmitter limits: no recorded intensity ever leaves them, the producer keeps them by
sequential convexification checked through the physics, and ends ``infeasible`` with the
reason when it cannot.

Every check of a recorded intensity here is this file's own arithmetic (:func:`broken`), not
the package's check function; the stage QP is checked against SciPy's SLSQP with the exact
(nonlinear) limits.
"""

from __future__ import annotations

import copy
import warnings

import numpy as np
import pytest

from illusion import load_scenario, simulate
from illusion.cli import main
from illusion.config.build import build_producer, build_receiver, build_world
from illusion.config.scenario import scenario_from_dict
from illusion.errors import InfeasibleError, InputError, ScenarioError
from illusion.loop import prepare
from illusion.producers.limits import IntensityModel, LimitedMPC, TransmitterLimits
from illusion.producers.observation import Observation
from illusion.world.laws import CALIBRATED, FREE_SPACE, LogDistanceLaw

from .conftest import SCENARIOS


def scene(name: str = "paper-mpc", limits: dict | None = None, **run) -> dict:
    d = load_scenario(name).to_dict()
    if limits is not None:
        d["producer"]["limits"] = limits
    d["run"].update(run)
    return d


def simulate_dict(d: dict):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return simulate(scenario_from_dict(d, warn=False))


def broken(intensities: np.ndarray, limits: dict, calibration) -> list[str]:
    """Every limit a recorded intensity breaks, by plain arithmetic on the record."""
    s = np.asarray(intensities, dtype=float) / np.asarray(calibration, dtype=float)
    out = []
    if np.any(s < limits.get("min", 0.0)):
        out.append("min")
    if limits.get("max") is not None and np.any(s > limits["max"]):
        out.append("max")
    if limits.get("rate") is not None and np.any(np.abs(np.diff(s, axis=0)) > limits["rate"]):
        out.append("rate")
    return out


# --- the model and its gradient -------------------------------------------------------------

TOWERS = np.array([[-5.0, -5.0], [50.0, 10.0], [20.0, 60.0]])


@pytest.mark.parametrize(
    ("receiver_law", "world_law"),
    [
        (CALIBRATED, CALIBRATED),
        (FREE_SPACE, FREE_SPACE),
        (CALIBRATED, FREE_SPACE),
        (LogDistanceLaw(3.0, 0.5), CALIBRATED),
        (CALIBRATED, LogDistanceLaw(2.5, 1.0)),
    ],
)
def test_the_gradient_is_the_finite_differences(receiver_law, world_law):
    rng = np.random.default_rng(1)
    model = IntensityModel(
        TOWERS,
        np.array([1.0, 2.0, 0.5]),
        receiver_law,
        world_law,
        np.array([3.0, -2.0]),
        np.array([40.0, 40.0]),
    )
    Z = rng.uniform(-30.0, 30.0, size=(20, 4))
    S, J = model.gradient(Z)
    # The intensity itself, written out: s = r_b / W(1, d_t^2), r_b the receiver's reading.
    omega = Z[:, :2] + model.producer_goal
    iota = model.receiver_goal - Z[:, 2:]
    for m in range(len(Z)):
        d2t = np.sum((TOWERS - omega[m]) ** 2, axis=1)
        d2b = np.sum((TOWERS - iota[m]) ** 2, axis=1)
        r = receiver_law.intensity(model.calibration, d2b)
        np.testing.assert_allclose(S[m], r / world_law.intensity(np.ones(3), d2t), rtol=1e-13)
    h = 1e-6
    for k in range(4):
        step = np.zeros(4)
        step[k] = h
        central = (model.intensity(Z + step) - model.intensity(Z - step)) / (2 * h)
        np.testing.assert_allclose(J[:, :, k], central, rtol=1e-6, atol=1e-9 * np.abs(S).max())


def test_the_one_check():
    lim = TransmitterLimits(0.5, 2.0, 0.1, np.array([1.0, 2.0, 4.0]))
    lo, hi = lim.bounds(np.array([1.0, 2.0, 7.9]))
    np.testing.assert_allclose(lo, [0.9, 1.8, 7.5])
    np.testing.assert_allclose(hi, [1.1, 2.2, 8.0])
    assert lim.violation(None, np.array([0.5, 4.0, 2.0])) == 0.0
    assert lim.violation(np.array([1.0, 2.0, 4.0]), np.array([1.15, 2.0, 4.0])) == pytest.approx(
        0.05
    )
    assert lim.violation(None, np.array([1.0, np.nan, 4.0])) == np.inf
    assert "tower 2" in lim.why(None, np.array([1.0, 4.2, 4.0])) and "max 2" in lim.why(
        None, np.array([1.0, 4.2, 4.0])
    )
    assert lim.respected(np.array([[1.0, 2.0, 4.0], [1.1, 1.8, 4.4]]))
    assert not lim.respected(np.array([[1.0, 2.0, 4.0], [1.1, 1.8, 4.41]]))


# --- runs ------------------------------------------------------------------------------------


def test_limits_that_do_not_bind_give_the_plain_run():
    plain = simulate(load_scenario("paper-mpc"))
    assert plain.limits_respected is None and plain.to_json()["limits_respected"] is None
    peak = float(plain.intensities.max())
    run = simulate_dict(scene(limits={"max": 2 * peak}))
    assert (run.stages, run.outcome) == (plain.stages, plain.outcome) == (84, "terminated")
    np.testing.assert_allclose(run.istates, plain.istates, rtol=0, atol=1e-9)
    np.testing.assert_allclose(run.positions, plain.positions, rtol=0, atol=1e-9)
    assert run.producer.limited_stages == [] and run.limits_respected is True


@pytest.mark.parametrize(
    ("name", "limits"),
    [
        ("paper-mpc", {"max": 5.0, "rate": 0.5}),
        ("paper-mpc", {"min": 0.2}),
        ("paper-mpc-motion-aware", {"min": 0.5, "max": 2.0, "rate": 0.05}),
        ("paper-mpc-motion-aware", {"min": 0.9, "max": 1.1, "rate": 0.01}),
    ],
)
def test_binding_limits_are_kept(name, limits):
    plain = simulate(load_scenario(name))
    run = simulate_dict(scene(name, limits))
    calibration = run.scenario["towers"]["calibration"]
    assert broken(plain.intensities, limits, calibration)  # the limits bind
    assert broken(run.intensities, limits, calibration) == []
    assert run.outcome == "terminated" and run.all_plausible and run.limits_respected is True
    assert run.to_json()["limits_respected"] is True
    assert run.producer.limited_stages  # the limits changed the plan


def test_the_true_calibration_scales_the_limits():
    """Limits are in units of the towers' calibration: per tower, ``[world] calibration``."""
    d = scene("paper-mpc-motion-aware", {"min": 0.5, "max": 2.0, "rate": 0.05})
    d["towers"]["calibration"] = d["world"]["calibration"] = [2.0, 1.0, 0.5]
    run = simulate_dict(d)
    assert np.array_equal(run.intensities[0], [2.0, 1.0, 0.5])
    assert broken(run.intensities, d["producer"]["limits"], [2.0, 1.0, 0.5]) == []
    assert run.limits_respected is True and run.all_plausible and run.outcome == "terminated"
    # The same record judged in units of 1 breaks them (tower 1 is above 2 x 1).
    assert broken(run.intensities, d["producer"]["limits"], [1.0, 1.0, 1.0])
    # run.json reads the world's calibration when it is given.
    doc = run.to_json()
    doc["scenario"]["world"]["calibration"] = [1.0, 1.0, 1.0]
    from illusion.run import Run

    assert Run(**{**_fields(run), "scenario": doc["scenario"]}).limits_respected is False


def _fields(run) -> dict:
    from dataclasses import fields

    return {f.name: getattr(run, f.name) for f in fields(run)}


def test_tracking_within_limits():
    from .test_tracking import circle

    d = scene("paper-mpc-motion-aware")
    d["producer"] = {
        "policy": "mpc",
        "reference": circle().tolist(),
        "limits": {"min": 0.7, "max": 1.6, "rate": 0.05},
    }
    d["run"]["max_stages"] = 200
    run = simulate_dict(d)
    assert broken(run.intensities, d["producer"]["limits"], [1.0] * 3) == []
    assert run.all_plausible and run.limits_respected is not False
    assert run.outcome in ("terminated", "infeasible", "budget")
    if run.outcome == "infeasible":
        assert "transmitter limits" in run.reason


def test_a_sweep_of_random_limits_never_records_a_violation():
    rng = np.random.default_rng(12)
    outcomes: dict[str, int] = {}
    names = ("paper-mpc", "paper-mpc-motion-aware")
    for case in range(16):
        limits = {
            "min": float(rng.uniform(0.0, 1.0)),
            "max": float(rng.uniform(1.0, 3.0)),
            "rate": float(rng.uniform(0.005, 0.5)),
        }
        for key in ("min", "max", "rate"):
            if rng.random() < 0.3 and len(limits) > 1:
                limits.pop(key)
        d = scene(names[case % 2], limits, max_stages=120)
        run = simulate_dict(d)
        assert broken(run.intensities, limits, [1.0] * 3) == [], (case, limits)
        assert run.limits_respected is True and run.all_plausible, (case, limits)
        assert run.outcome in ("terminated", "infeasible", "budget"), (case, run.reason)
        if run.outcome == "infeasible":
            assert "transmitter limits" in run.reason and "tower " in run.reason
        outcomes[run.outcome] = outcomes.get(run.outcome, 0) + 1
    assert len(outcomes) >= 2  # the sweep meets both kinds of end


def test_an_impossible_illusion_ends_infeasible_with_the_reason():
    """At stage 1 the advanced receiver's robot moves 6.7 m while its belief may move 1.4 m:
    no intensity within 1.2 s_c of the calibration makes that (tower 1 must exceed it)."""
    run = simulate_dict(scene("paper-mpc", {"min": 0.8, "max": 1.2}))
    assert run.outcome == "infeasible" and run.stages == 0
    assert "stage 1" in run.reason and "tower 1" in run.reason and "max limit" in run.reason
    assert broken(run.intensities, {"min": 0.8, "max": 1.2}, [1.0] * 3) == []
    # Far producer goal, the towers barely allowed to move: less reached, nothing broken.
    d = scene("paper-mpc-motion-aware", {"max": 1.0, "rate": 0.001})
    d["producer"]["goal"] = [-200.0, 300.0]
    run = simulate_dict(d)
    assert run.outcome == "infeasible" and "transmitter limits" in run.reason
    assert broken(run.intensities, {"max": 1.0, "rate": 0.001}, [1.0] * 3) == []
    assert run.producer_goal_error > 100


def test_the_intensity_sent_is_never_outside_the_limits_even_if_the_linearisation_lies():
    """A model that is wrong (another law than the physics uses) misleads the convexified QP;
    the check through the physics still never lets a broken intensity out."""
    d = scene("paper-mpc-motion-aware", {"min": 0.5, "max": 2.0, "rate": 0.05}, max_stages=30)
    scenario = scenario_from_dict(d, warn=False)
    receiver = build_receiver(scenario)
    producer = build_producer(scenario, receiver)
    producer.model = lambda: IntensityModel(
        receiver.sensor.towers,
        1.3 * receiver.sensor.calibration,
        FREE_SPACE,
        FREE_SPACE,
        producer.goal,
        receiver.goal,
    )
    run = simulate(scenario, receiver=receiver, producer=producer)
    assert broken(run.intensities, d["producer"]["limits"], [1.0] * 3) == []
    assert run.outcome in ("terminated", "infeasible", "budget")


# --- refusals ---------------------------------------------------------------------------------


def test_lqr_with_limits_is_refused_by_check(tmp_path, capsys):
    text = (SCENARIOS / "paper-lqr.toml").read_text(encoding="utf-8")
    file = tmp_path / "lqr-limits.toml"
    file.write_text(text.replace("[producer]\n", "[producer]\nlimits = {max = 2.0}\n"))
    assert "limits = {max = 2.0}" in file.read_text()
    assert main(["check", str(file)]) == 2
    err = capsys.readouterr().err
    assert "producer.limits" in err and "lqr" in err.lower()


def test_riccati_with_limits_is_refused():
    d = scene(limits={"max": 5.0})
    d["producer"]["solver"] = "riccati"
    with pytest.raises(ScenarioError, match=r"producer\.solver"):
        simulate_dict(d)


def test_a_filter_receiver_with_limits_is_refused():
    d = load_scenario("noise-naive").to_dict()
    d["producer"]["limits"] = {"max": 5.0}
    with pytest.raises(ScenarioError, match=r"producer\.limits"):
        build_producer(scenario_from_dict(d, warn=False), build_receiver(scenario_from_dict(d)))


def test_limits_scored_from_a_run_json(tmp_path):
    run = simulate_dict(scene("paper-mpc-motion-aware", {"max": 2.0, "rate": 0.05}))
    from illusion.run import Run

    doc = run.to_json()
    assert Run.from_json(doc).limits_respected is True
    tampered = copy.deepcopy(doc)
    tampered["trajectory"]["intensity"][5][0] += 0.06
    assert Run.from_json(tampered).limits_respected is False


# --- one stage against an independent solver -------------------------------------------------


def _stage(d: dict, stage: int):
    """The producer and its inputs at ``stage`` of the limited run (the loop up to there)."""
    scenario = scenario_from_dict(d, warn=False)
    captured = {}
    original = LimitedMPC.plan

    def spy(self, z, k, est, s_now):
        if k == stage:
            captured.update(z=z.copy(), est=est, s_now=s_now.copy(), previous=self._previous)
            raise _Stop
        return original(self, z, k, est, s_now)

    LimitedMPC.plan = spy
    try:
        simulate(scenario)
    except _Stop:
        pass
    finally:
        LimitedMPC.plan = original
    return scenario, captured


class _Stop(Exception):
    """Ends the spied run at the stage wanted."""


@pytest.mark.parametrize("stage", [2, 12])
def test_one_stage_against_slsqp(stage):
    from scipy.optimize import minimize

    limits = {"min": 0.5, "max": 2.0, "rate": 0.05}
    d = scene("paper-mpc-motion-aware", limits)
    scenario, c = _stage(d, stage)
    receiver = build_receiver(scenario)
    producer = build_producer(scenario, receiver)
    prepare(producer, (), build_world(scenario, receiver))
    producer.know_calibration(np.ones(3))
    producer._previous = c["previous"]
    z, est, s_now = c["z"], c["est"], c["s_now"]
    U = producer.plan(z, stage, est, s_now)

    # The same C-OPT(k, N), written out: the cost, the gate, and the limits exactly.
    from illusion.producers.model import producer_model

    A, B = producer_model(receiver.gain)
    N1 = U.shape[0]
    theta = np.array(d["receiver"]["disturbance"], dtype=float)

    def states(x):
        u = x.reshape(N1, 2)
        zs = [z]
        for i in range(N1):
            zs.append(A @ zs[-1] + B @ u[i])
        return np.array(zs), u

    def cost(x):
        zs, u = states(x)
        return 0.5 * (np.sum(zs[1:] ** 2) + np.sum(u**2))

    def intensities(x):
        zs, _ = states(x)
        out = []
        for j in range(1, N1 + 1):
            omega = zs[j, :2] + producer.goal
            iota = receiver.goal - zs[j, 2:]
            d2t = np.sum((TOWERS - omega) ** 2, axis=1)
            d2b = np.sum((TOWERS - iota) ** 2, axis=1)
            out.append((1 + d2t) / (1 + d2b))
        return np.array(out)

    def gate(x):  # motion-aware: u_i - K_r e_i in Theta
        zs, u = states(x)
        v = u - receiver.gain * zs[:-1, 2:]
        return np.concatenate([(v - theta[:, 0]).ravel(), (theta[:, 1] - v).ravel()])

    def limit_rows(x):
        s = intensities(x)
        prev = np.vstack([s_now, s[:-1]])
        step = s - prev
        return np.concatenate(
            [(s - 0.5).ravel(), (2.0 - s).ravel(), (0.05 - step).ravel(), (0.05 + step).ravel()]
        )

    scale = cost(U.ravel())
    # From the plain plan (outside the limits), not from ours.
    plain = producer._plain(z, producer._linear_term(z, stage))
    res = minimize(
        lambda x: cost(x) / scale,
        plain.ravel(),
        method="SLSQP",
        constraints=[{"type": "ineq", "fun": gate}, {"type": "ineq", "fun": limit_rows}],
        options={"ftol": 1e-12, "maxiter": 300},
    )
    assert res.success, res.message
    res.fun *= scale
    ours = U.ravel()
    assert np.min(gate(ours)) >= -1e-12 * np.abs(theta).max()
    sent = producer.intensities(est.istate + U[0], est)
    assert broken(np.vstack([s_now, sent]), limits, [1.0] * 3) == []
    first = res.x[:2]
    agree = np.linalg.norm(U[0] - first) <= 1e-4 * max(np.linalg.norm(first), 1e-300)
    both_ok = np.min(limit_rows(res.x)) >= -1e-9 and abs(cost(ours) - res.fun) <= 1e-3 * abs(
        res.fun
    )
    assert agree or both_ok, (U[0], first, cost(ours), res.fun)
    assert producer.limited_stages == [stage]  # the plain plan broke the limits here
    rel = np.linalg.norm(U[0] - first) / np.linalg.norm(first)
    print(f"stage {stage}: first actions {rel:.2e} apart, costs {cost(ours) / res.fun - 1:.2e}")


# --- scale --------------------------------------------------------------------------------


def test_a_scaled_scene_gives_the_scaled_run():
    """Under the free-space law the intensities depend only on ratios of distances, so the
    limits bind the same way at every scale of the scene."""

    def run(lam: float):
        d = scene("paper-mpc-motion-aware", {"min": 0.5, "max": 2.0, "rate": 0.05})
        d["world"]["law"] = "free-space"
        d["towers"]["positions"] = (lam * np.array(d["towers"]["positions"])).tolist()
        for key in ("goal", "start"):
            d["receiver"][key] = [lam * v for v in d["receiver"][key]]
        d["receiver"]["disturbance"] = (lam * np.array(d["receiver"]["disturbance"])).tolist()
        d["producer"]["goal"] = [lam * v for v in d["producer"]["goal"]]
        d["run"]["tolerance"] *= lam
        d["run"]["goal_radius"] *= lam
        return simulate_dict(d)

    unit = run(1.0)
    assert unit.producer.limited_stages and unit.outcome == "terminated"
    for lam in (1e-3, 1e3, 1e6):
        r = run(lam)
        assert (r.stages, r.outcome) == (unit.stages, unit.outcome)
        np.testing.assert_allclose(r.positions / lam, unit.positions, rtol=0, atol=1e-7 * 100)
        np.testing.assert_allclose(r.intensities, unit.intensities, rtol=1e-6)
        assert r.limits_respected is True


def test_observation_at_a_later_stage_uses_the_receivers_calibration():
    """A producer asked first at a later stage (not through the loop) scales the limits by
    the calibration it knows, the receiver's, and still never sends outside them."""
    d = scene("paper-mpc-motion-aware", {"max": 5.0})
    scenario = scenario_from_dict(d, warn=False)
    receiver = build_receiver(scenario)
    producer = build_producer(scenario, receiver)
    istate = np.array(receiver.start if hasattr(receiver, "start") else [20.0, 30.0])
    obs = Observation(5, istate, np.ones(3), None, receiver.policy(istate))
    try:
        _, s = producer.act(obs, 5)
    except InfeasibleError:
        return
    assert np.all(s <= 5.0 + 0 * s)
    np.testing.assert_array_equal(producer.limits.calibration, receiver.sensor.calibration)


def test_input_error_names_limits_for_duck_receivers():
    from illusion.producers.limits import check_receiver

    class Filterish:
        model = "mine"

        def intensity_for(self, *args):
            return None

    with pytest.raises(InputError, match="limits"):
        check_receiver(Filterish())


def test_the_shipped_scenario_does_what_its_comment_says():
    plain = simulate(load_scenario("paper-mpc"))
    run = simulate(load_scenario("limits-mpc"))
    limits = {"max": 5.0, "rate": 0.5}
    assert broken(plain.intensities, limits, [1.0] * 3) == ["max", "rate"]
    assert float(plain.intensities.max()) == pytest.approx(9.38, abs=0.01)
    assert float(np.abs(np.diff(plain.intensities, axis=0)).max()) == pytest.approx(0.77, abs=0.01)
    assert broken(run.intensities, limits, [1.0] * 3) == []
    assert (run.stages, run.outcome, plain.stages) == (112, "terminated", 84)
    assert run.producer_goal_reached and run.all_plausible and run.illusion
    assert run.to_json()["limits_respected"] is True


def test_the_last_resort_finds_an_action_within_the_gate_and_the_limits():
    limits = {"min": 0.5, "max": 2.0, "rate": 0.05}
    scenario, c = _stage(scene("paper-mpc-motion-aware", limits), 12)
    receiver = build_receiver(scenario)
    producer = build_producer(scenario, receiver)
    prepare(producer, (), build_world(scenario, receiver))
    producer.know_calibration(np.ones(3))
    z, est, s_now = c["z"], c["est"], c["s_now"]
    plain = producer._plain(z, producer._linear_term(z, 12))
    U = producer._restored(z, est, s_now, plain)
    sent = producer.intensities(est.istate + U[0], est)
    assert broken(np.vstack([s_now, sent]), limits, [1.0] * 3) == []
    v = U[0] - receiver.gain * z[2:]  # the motion-aware gate: u - K_r e in [-1, 1]^2
    assert np.all(np.abs(v) <= 1.0)
    # It is the feasible grid point nearest the plain action: no farther from it than the
    # convexified plan's action (feasible too) plus the grid's spacing (2 / 400 per axis).
    best = producer.plan(z, 12, est, s_now)[0]
    gap = np.linalg.norm(U[0] - plain[0]) - np.linalg.norm(best - plain[0])
    assert gap <= np.sqrt(2) * 2.0 / 400


def test_limits_that_no_producer_can_keep_are_refused_by_check(tmp_path, capsys):
    """`illusion check` (which builds no producer) refuses them as `run` does: with the
    riccati solver, and against a Kalman receiver (its readings are not planned here)."""
    from illusion import load_scenario
    from illusion.cli.app import main
    from tests.tomlwrite import dumps

    for name, change, field in (
        ("limits-mpc", {"solver": "riccati"}, "producer.solver"),
        ("noise-naive", {"limits": {"max": 3.0}}, "producer.limits"),
    ):
        data = load_scenario(name).applied_dict()
        data["producer"].update(change)
        path = tmp_path / f"{name}.toml"
        path.write_text(dumps(_no_none(data)))
        assert main(["check", str(path)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"{field}:" in err, err


def _no_none(data):
    """A scenario dictionary without its unset (``None``) fields, which TOML cannot hold."""
    if isinstance(data, dict):
        return {k: _no_none(v) for k, v in data.items() if v is not None}
    return data
