"""The compiled closed loop against the reference loop (the specification).

Every shipped scenario and 80 random ones (towers, receivers, gains of both signs and
beyond 2, gates, the three laws, LQR and MPC with random weights and horizons, far
scenes): the same stage count, outcome and reason, and the same numbers to 1e-9 of their
size. The runs the
kernel cannot finish (caught, numerical) are handed back and come out as the reference
makes them.
"""

from __future__ import annotations

import numpy as np
import pytest

from illusion import (
    InputError,
    ScenarioError,
    fastloop,
    load_scenario,
    scenario_from_dict,
    shipped_scenarios,
    simulate,
)
from illusion.config.build import build_producer, build_receiver, build_world
from illusion.loop import prepare


def _same(scenario) -> tuple[object, object]:
    ref = simulate(scenario, engine="reference")
    ours = simulate(scenario)
    assert (ours.stages, ours.outcome, ours.reason) == (ref.stages, ref.outcome, ref.reason)
    for name in ("positions", "istates", "actions", "intensities"):
        a, b = getattr(ours, name), getattr(ref, name)
        assert a.shape == b.shape, name
        finite = np.isfinite(b)
        assert np.array_equal(np.isfinite(a), finite), name
        scale = float(np.max(np.abs(b[finite]))) if finite.any() else 1.0
        assert np.all(np.abs(a[finite] - b[finite]) <= 1e-9 * scale), name
    assert ours.summary().keys() == ref.summary().keys()
    for key in ("terminated", "all_plausible", "illusion", "producer_goal_reached", "outcome"):
        assert ours.summary()[key] == ref.summary()[key], key
    return ours, ref


def _compiled_applies(scenario) -> bool:
    receiver = build_receiver(scenario)
    producer = build_producer(scenario, receiver)
    world = build_world(scenario, receiver)
    prepare(producer, (), world)
    return fastloop.family(scenario, receiver, producer, world) is not None


@pytest.mark.parametrize("name", shipped_scenarios())
def test_every_shipped_scenario_is_the_reference_run(name):
    _same(load_scenario(name))


def test_the_paper_family_is_compiled_and_the_rest_is_not():
    inside = {n for n in shipped_scenarios() if _compiled_applies(load_scenario(n))}
    assert {"paper-lqr", "paper-mpc", "paper-mpc-motion-aware", "paper-lqr-vs-advanced"} <= inside
    assert not any(n.startswith("noise-") for n in inside)  # noise, filters, detectors
    with pytest.raises(InputError, match="does not apply to this run: detectors"):
        simulate(load_scenario("noise-stealth"), engine="compiled")  # stealth: not compiled
    with pytest.raises(InputError, match="engine"):
        simulate(load_scenario("paper-lqr"), engine="fast")


def _random_scene(rng: np.random.Generator) -> dict:
    n = int(rng.integers(3, 6))
    spread = float(10 ** rng.uniform(0.5, 2.5))
    offset = rng.uniform(-1, 1, 2) * float(10 ** rng.uniform(0, 3))
    towers = (offset + spread * rng.uniform(-1, 1, (n, 2))).tolist()
    model = str(rng.choice(["simple", "advanced", "motion-aware"]))
    gain = float(rng.choice([rng.uniform(0.05, 1.0), rng.uniform(1.0, 1.99), -0.2, 2.5]))
    centre = offset + spread * rng.uniform(-0.5, 0.5, 2)
    point = lambda: (centre + spread * rng.uniform(-0.4, 0.4, 2)).tolist()  # noqa: E731
    receiver = {"model": model, "gain": gain, "goal": point(), "start": point()}
    if model != "simple":
        a, b = rng.uniform(0.05, 1.0, 2) * spread / 20
        receiver["disturbance"] = [[-float(a), float(b)], [-float(b), float(a)]]
    policy = str(rng.choice(["lqr", "mpc"]))
    producer = {
        "policy": policy,
        "goal": point(),
        "Q": (10 ** rng.uniform(-3, 1, 4)).tolist(),
        "R": (10 ** rng.uniform(-2, 1, 2)).tolist(),
    }
    if policy == "mpc":
        producer["horizon"] = int(rng.integers(0, 25))
    run = {"tolerance": float(spread * 10 ** rng.uniform(-4, -2)), "max_stages": 100}
    law = str(rng.choice(["calibrated", "free-space", "log-distance"]))
    world = {"law": law}
    if law == "log-distance":
        world.update(
            exponent=float(rng.uniform(1.5, 4.0)), reference_distance=float(rng.uniform(0.2, 2.0))
        )
    return {"name": "random", "towers": {"positions": towers}, "receiver": receiver,
            "producer": producer, "run": run, "world": world}  # fmt: skip


def test_random_scenarios_are_the_reference_runs():
    rng = np.random.default_rng(20261214)
    ran = outcomes = 0
    seen, laws = set(), set()
    for _ in range(200):
        try:
            scenario = scenario_from_dict(_random_scene(rng), warn=False)
        except ScenarioError:
            continue
        try:
            ours, _ = _same(scenario)
        except InputError:  # a part refuses (an unstable LQR, say): both engines alike
            with pytest.raises(InputError):
                simulate(scenario, engine="reference")
            continue
        ran += 1
        seen.add(ours.outcome.value)
        laws.add(scenario.world.law)
        outcomes += ours.outcome.value in ("terminated", "budget")
        if ran == 80:
            break
    assert ran == 80
    assert outcomes >= 20  # finished in the kernel
    assert {"terminated", "implausible"} <= seen  # and handed back
    assert laws == {"calibrated", "free-space", "log-distance"}


def test_a_fresh_riccati_solver_is_a_new_one():
    """The memo's copy solves exactly as a solver built from scratch, and a used copy does not
    warm-start another."""
    from illusion.producers.model import producer_model, stage_constraint
    from illusion.solvers.fastmpc import RiccatiMPC

    scenario = load_scenario("paper-mpc")
    receiver = build_receiver(scenario)
    A, B = producer_model(receiver.gain)
    c = stage_constraint(receiver.gate.linear_form(), receiver.gain)
    new = RiccatiMPC(A, B, scenario.producer.Q, scenario.producer.R, 10, c)
    copy = new.fresh()
    rng = np.random.default_rng(1)
    for _ in range(30):
        z = rng.normal(0, 20, 4)
        assert np.array_equal(
            copy.solve(z),
            RiccatiMPC(A, B, scenario.producer.Q, scenario.producer.R, 10, c).solve(z),
        )
    assert np.all(new._W == copy.fresh()._W)


def test_the_validation_memo_keeps_refusing_what_is_invalid():
    """A scenario built without validation is refused every time, memo or not; a valid one
    comes back equal."""
    scenario = load_scenario("paper-lqr")
    rx = scenario.receiver.model_construct(**{**scenario.receiver.model_dump(), "gain": 0.0})
    bad = scenario.model_construct(**{**dict(scenario), "receiver": rx})
    for _ in range(3):
        with pytest.raises(ScenarioError, match=r"receiver\.gain"):
            simulate(bad)
    from illusion.loop import revalidate

    assert revalidate(scenario).to_dict() == scenario.to_dict()


def test_a_batch_of_starts_gives_the_rows_of_one_case_at_a_time(tmp_path):
    """The batched engine of the sweeps (one validated scenario and one set of parts, the
    compiled loop per case) against the one-case path (each case validated, built and run
    alone): identical rows, including starts that validation refuses (an integer, beyond the
    coordinate bound), runs the kernel hands back (caught) and an LQR scene."""
    from illusion.sweeps.cases import _Starts, run_batch, run_case
    from illusion.sweeps.command import load_sweep
    from tests.test_sweep import write_sweep

    for base, starts in (
        ("paper-mpc", [[20.0, 30.0], [5, 5], [0.0, 1e9], [-30.0, 80.0], [40.0, 1.5]]),
        ("paper-lqr-vs-advanced", [[20.0, 30.0], [3.0, 4.0]]),
        ("paper-lqr", [[20.0, 30.0], [35.0, -10.0]]),
    ):
        scenario = _no_none(load_scenario(base).applied_dict())
        grid = {"grid": {"receiver.start": starts}, "seed": 5}
        sweep = load_sweep(write_sweep(tmp_path / base, grid, scenario))
        ids = list(range(len(sweep)))
        assert _Starts.of(sweep, 0) is not None  # the batch path is taken
        assert run_batch(sweep, ids) == [run_case(sweep, i) for i in ids]
    random = {
        "random": {"n": 40, "receiver.start": {"low": [-40.0, -40.0], "high": [100.0, 100.0]}},
        "seed": 9,
    }
    base = _no_none(load_scenario("paper-mpc").applied_dict())
    sweep = load_sweep(write_sweep(tmp_path / "random", random, base))
    ids = list(range(len(sweep)))
    assert run_batch(sweep, ids) == [run_case(sweep, i) for i in ids]


def test_a_batch_that_varies_more_than_the_start_is_one_case_at_a_time(tmp_path):
    from illusion.sweeps.cases import _Starts
    from illusion.sweeps.command import load_sweep
    from tests.test_sweep import write_sweep

    grid = {"grid": {"receiver.gain": [0.2, 0.3]}, "seed": 5}
    sweep = load_sweep(
        write_sweep(tmp_path / "g", grid, _no_none(load_scenario("paper-mpc").applied_dict()))
    )
    assert _Starts.of(sweep, 0) is None


def _no_none(data):
    """A scenario dictionary without its unset (``None``) fields, which TOML cannot hold."""
    if isinstance(data, dict):
        return {k: _no_none(v) for k, v in data.items() if v is not None}
    return data


def _honest(seed: int, **changes) -> dict:
    """An honest Kalman run under noise with innovation detectors (the noisy family)."""
    d = {
        "name": "honest",
        "towers": {"positions": [[-5.0, -5.0], [50.0, 10.0], [20.0, 60.0]]},
        "world": {"noise": {"kind": "log-normal", "sigma_db": 1.0}, "motion_noise": 0.05},
        "receiver": {
            "model": "kalman",
            "gain": 0.3,
            "goal": [40.0, 40.0],
            "start": [20.0, 30.0],
            "process_noise": 0.05,
        },
        "producer": {"policy": "none"},
        "detectors": [
            {"kind": "chi-square", "false_alarm": 0.01},
            {"kind": "window", "window": 4, "false_alarm": 0.01},
        ],
        "run": {"tolerance": 1e-9, "seed": seed, "max_stages": 300},
    }
    for path, value in changes.items():
        section, key = path.split(".", 1)
        d[section][key] = value
    return d


@pytest.mark.parametrize(
    "changes",
    [
        {},
        {"run.tolerance": 0.3},  # terminates
        {"world.noise": {"kind": "gaussian", "sigma": 2e-5}, "world.motion_noise": 0.0},
        {"world.law": "free-space"},
        {"world.law": "log-distance", "world.exponent": 3.0, "world.reference_distance": 2.0},
        {"receiver.noise": {"kind": "log-normal", "sigma_db": 2.0}},  # a mismatched model
        {"world.noise": {"kind": "gaussian", "sigma": 5e-3}},  # readings below 0: handed back
    ],
)
def test_honest_kalman_runs_are_the_reference_runs(changes):
    """The noisy family: the kernel's stages 2 on, its draws from the run's own streams, and
    the detectors replayed: the reference run's stages, outcome, numbers (1e-9) and every
    detector's statistics and alarms."""
    for seed in range(3):
        scenario = scenario_from_dict(_honest(seed, **changes), warn=False)
        ours, ref = _same(scenario)
        assert ours.detectors == ref.detectors
        for name, s in ref.statistics.items():
            np.testing.assert_allclose(ours.statistics[name], s, rtol=1e-9, equal_nan=True)


def test_the_noisy_family_is_compiled_and_a_run_that_stops_at_an_alarm_is_not():
    scenario = scenario_from_dict(_honest(0), warn=False)
    assert simulate(scenario, engine="compiled").stages == 300
    stopping = scenario_from_dict(_honest(0, **{"run.stop_on_alarm": True}), warn=False)
    with pytest.raises(InputError, match="stops at an alarm"):
        simulate(stopping, engine="compiled")
    _same(stopping)


# -- found in review: each was a run the kernel accepted and made otherwise -----------------


@pytest.mark.parametrize("policy", ["lqr", "mpc"])
def test_a_receivers_action_beyond_the_coordinate_bound_is_the_references_numerical(policy):
    """The receiver's own action can leave the scene (gain 1.2 at 9e8 from its goal): the
    reference ends ``numerical`` naming u^r; the kernel hands the run back, never finishes it."""
    d = load_scenario("paper-lqr").to_dict()
    d["towers"]["positions"] = [[-1e9, -1e9], [1e9, -1e9], [0.0, 1e9]]
    d["receiver"].update(gain=1.2, start=[0.0, 0.0], goal=[9e8, 0.0])
    d["producer"].update(goal=[9e8, 0.0], policy=policy)
    d["run"].update(tolerance=1000.0, max_stages=30)
    _, ref = _same(scenario_from_dict(d, warn=False))
    assert ref.outcome.value == "numerical" and "u^r" in ref.reason


def test_a_world_with_other_towers_runs_in_the_reference_loop():
    """A world whose towers differ from the receiver's model of them (by 1e-5) is outside
    the compiled family: the same run as the reference's."""
    from illusion.world.universe import Universe

    scenario = load_scenario("paper-mpc-motion-aware")
    receiver = build_receiver(scenario)
    w0 = build_world(scenario, receiver)

    def world():
        towers = np.array(w0.towers) + 1e-5
        return Universe(
            towers=towers,
            position=w0.position.copy(),
            intensity=w0.intensity.copy(),
            calibration=w0.calibration,
            law=w0.law,
        )

    a = simulate(scenario, world=world(), engine="reference")
    b = simulate(scenario, world=world())
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.istates, b.istates)
    with pytest.raises(InputError, match="towers differ"):
        simulate(scenario, world=world(), engine="compiled")


def test_the_validation_memo_tells_arrays_apart():
    """Scenarios given with numpy arrays that differ beyond their repr's 8 digits are two
    scenarios (arrays are validated, not memoised)."""
    from illusion.loop import revalidate

    d = load_scenario("paper-lqr").to_dict()
    a = revalidate({**d, "receiver": {**d["receiver"], "start": np.array([20.0, 30.0])}})
    b = revalidate({**d, "receiver": {**d["receiver"], "start": np.array([20.0, 30.0000000001])}})
    assert a.receiver.start == (20.0, 30.0) and b.receiver.start == (20.0, 30.0000000001)


def test_an_honest_producer_that_does_not_see_the_receiver_runs_in_the_reference_loop():
    """An honest producer with a noisy observation records the action it sees (none: zeros),
    not the receiver's: outside the noisy family, the reference's run."""
    from illusion.producers.observation import NoisyObservation
    from illusion.producers.stealth import HonestProducer

    scenario = scenario_from_dict(_honest(0, **{"run.max_stages": 20}), warn=False)
    receiver = build_receiver(scenario)

    def producer():
        p = HonestProducer(receiver, np.zeros(2))
        p.observation = NoisyObservation(0.5, np.random.default_rng(1))
        return p

    a = simulate(scenario, producer=producer(), engine="reference")
    b = simulate(scenario, producer=producer())
    assert np.array_equal(a.actions, b.actions) and not np.any(a.actions)


@pytest.mark.parametrize("name", ["noise-naive", "noise-lqr-vs-kalman"])
def test_attacks_on_a_kalman_receiver_are_the_reference_runs(name):
    """The omniscient LQR and riccati MPC against a Kalman receiver (the producer's
    least-NIS reading of the filter, realised at the robot's next position) in the kernel:
    the reference run, detectors included, over seeds."""
    for seed in range(3):
        scenario = load_scenario(name).with_changes({"run.seed": seed}, warn=False)
        ours, ref = _same(scenario)
        assert ours.detectors == ref.detectors
    simulate(load_scenario(name), engine="compiled")  # in the family: not refused


@pytest.mark.parametrize(
    "changes",
    [
        {"world.law": "log-distance", "world.exponent": 2.5},
        {"world.noise": {"kind": "gaussian", "sigma": 2e-5}, "world.motion_noise": 0.0},
        {"world.noise": {"kind": "gaussian", "sigma": 5e-3}},  # readings the kernel hands back
    ],
)
@pytest.mark.parametrize("policy", ["lqr", "mpc"])
def test_attacks_in_other_worlds_are_the_reference_runs(policy, changes):
    producer = {"policy": policy, "goal": [30.0, 25.0], "Q": [1, 1, 0.01, 0.01], "horizon": 8}
    for seed in range(2):
        d = _honest(seed, **{"run.max_stages": 80, **changes})
        d["producer"] = producer
        scenario = scenario_from_dict(d, warn=False)
        ours, ref = _same(scenario)
        assert ours.detectors == ref.detectors


@pytest.mark.parametrize("scale", [1e-3, 1e3, 1e7])
@pytest.mark.parametrize("policy", ["lqr", "mpc"])
def test_scaled_scenes_are_the_reference_runs(scale, policy):
    """The motion-aware scene under the free-space law, scaled (towers, points, Theta,
    tolerance): the compiled loop makes the reference's run at every scale the scenario
    accepts (beyond 1e7 its towers leave the coordinate bound; below 1e-3 its tolerance is
    under the trilateration's round-off floor, which validation computes with the paper's
    law)."""
    d = load_scenario("paper-mpc-motion-aware").to_dict()
    d["world"]["law"] = "free-space"
    d["towers"]["positions"] = [[scale * v for v in t] for t in d["towers"]["positions"]]
    for part, key in (("receiver", "goal"), ("receiver", "start"), ("producer", "goal")):
        d[part][key] = [scale * v for v in d[part][key]]
    d["receiver"]["disturbance"] = [[scale * v for v in r] for r in d["receiver"]["disturbance"]]
    d["producer"]["policy"] = policy
    d["run"]["tolerance"] *= scale
    scenario = scenario_from_dict(d, warn=False)
    ours, ref = _same(scenario)
    assert ours.outcome == ref.outcome
