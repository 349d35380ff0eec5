"""A producer that is not omniscient: it sees the robot through noise and estimates the rest.

Checked against what the simulation really did (the true positions and the receiver's true
beliefs and innovations), not against the producer's own arithmetic: its filter's errors
have the covariance it claims (NEES), the receiver's innovations scatter about the planned
ones as it predicts, its alarm bound holds by Monte Carlo, and at sigma = 1 m it steers the
robot to its goal within the stealth budget.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2, ncx2

from illusion import ScenarioError, scenario_from_dict, simulate
from illusion.config.build import build_producer, build_receiver
from illusion.producers.observation import NoisyObservation
from illusion.producers.stealth import innovation_inflation, noncentrality_budget
from tests.test_stealth import stealth_scene

ALPHA = 1e-3


def noisy_scene(sigma: float, policy: str = "stealth", seed: int = 0) -> dict:
    d = stealth_scene(policy=policy, seed=seed)
    d["detectors"] = [{"kind": "chi-square", "false_alarm": ALPHA}]
    d["producer"]["observation"] = {"kind": "noisy", "sigma": sigma}
    return d


def test_sightings_are_the_truth_plus_gaussian_noise():
    obs = NoisyObservation(0.7, np.random.default_rng(3))
    truth = np.array([12.0, -4.0])
    seen = np.array([obs.observe(1, truth, np.ones(3), None, None).position for _ in range(4000)])
    err = seen - truth
    assert np.all(np.abs(err.mean(axis=0)) < 4 * 0.7 / math.sqrt(4000))
    assert np.allclose(err.std(axis=0), 0.7, rtol=0.05)
    first = obs.observe(1, truth, np.ones(3), "belief", "action")
    assert first.istate is None and first.action is None  # it sees nothing of the receiver


def _traced(sigma: float, seeds, policy: str = "stealth"):
    """Per stage: the producer's predicted state against the truth the next stage showed,
    and the receiver's innovation against the producer's plan of it."""
    nees, nis_about_plan = [], []
    runs = []
    for seed in seeds:
        scenario = scenario_from_dict(noisy_scene(sigma, policy, seed))
        receiver = build_receiver(scenario)
        producer = build_producer(scenario, receiver)
        pending: list = []

        def observe(record, producer=producer, pending=pending):
            if pending and not record.istate.is_empty:
                state, planned, T = pending.pop()
                err = np.concatenate(
                    [record.position - state.position, record.istate.mean - state.mean]
                )
                nees.append(float(err @ np.linalg.solve(state.cov, err)))
                if T is not None:  # a stage it steered: the innovation about its plan
                    off = record.istate.innovation - planned
                    nis_about_plan.append(float(off @ np.linalg.solve(T, off)))
            if record.producer_action is not None:
                planned = T = None
                if producer.started:
                    pred, inn = producer._prediction, producer._innovation
                    delta = producer.tracker.state.mean - pred.mean  # the planned shift
                    # N delta = H P M delta (by hand), plus the readings' curvature bias
                    planned = pred.H @ pred.cov @ pred.shift_metric() @ delta + inn.bias
                    T = np.asarray(inn.T)
                pending.append((producer.tracker.state, planned, T))

        runs.append(simulate(scenario, receiver=receiver, producer=producer, observers=[observe]))
    return np.array(nees), np.array(nis_about_plan), runs


def test_the_producers_filter_is_consistent_with_the_truth():
    """Its errors (x - x^, mu - mu^) against its own covariance: mean NEES = 4 (the four
    coordinates), and the receiver's real innovation about the planned one, weighed by the
    T it predicted: mean 3 (three towers). A filter without the coupling of position and
    belief, or a wrong T, is off by far more than the bands."""
    nees, about_plan, runs = _traced(1.0, range(4))
    assert len(nees) > 250
    assert 3.4 < nees.mean() < 4.6, nees.mean()
    assert 2.5 < about_plan.mean() < 3.5, about_plan.mean()
    assert all(r.outcome.value == "terminated" for r in runs)


def test_sigma_one_metre_reaches_the_goal_within_the_alarm_budget():
    """The issue's case: a producer seeing the robot with sigma = 1 m, a Kalman receiver with
    a chi-square test at 1e-3, ten seeds. Most robots end within 1 m of the producer's goal
    and the pooled alarm rate is within the stealth budget, 2 alpha (its 99 % binomial upper
    tail allows at most 7 alarms in 1,000 stages at that rate; we see far fewer). The naive
    MPC seeing as well is caught over and over."""
    alarms = stages = near = 0
    for seed in range(10):
        run = simulate(scenario_from_dict(noisy_scene(1.0, seed=seed)))
        alarms += run.detectors["chi-square"]["alarms"]
        stages += run.stages
        near += run.producer_goal_error < 1.0
        assert run.all_plausible
    assert near >= 8
    assert stages > 500
    assert alarms <= 2 * ALPHA * stages + 3 * math.sqrt(2 * ALPHA * stages)
    naive = simulate(scenario_from_dict(noisy_scene(1.0, "mpc", seed=0)))
    assert naive.detectors["chi-square"]["alarms"] >= 5  # 5 alarms in 40 stages: 0.1 per stage
    assert naive.detectors["chi-square"]["first_alarm"] <= 3


def test_the_inflated_bound_holds_by_monte_carlo():
    """P(nu^T S^-1 nu > h) <= P(rho chi2_n(nu*^T T^-1 nu*) > h) for nu ~ N(nu*, T): random S,
    T (T both above and below S) and means, 400,000 draws each."""
    rng = np.random.default_rng(11)
    n = 3
    h = chi2.ppf(1 - ALPHA, n)
    for _ in range(6):
        A = rng.standard_normal((n, n))
        S = A @ A.T + 0.5 * np.eye(n)
        B = rng.standard_normal((n, n))
        T = (B @ B.T + 0.5 * np.eye(n)) * rng.uniform(0.2, 0.8)
        rho, trace = innovation_inflation(S, T)
        assert rho == pytest.approx(np.max(np.linalg.eigvals(np.linalg.solve(S, T)).real))
        assert trace == pytest.approx(np.trace(np.linalg.solve(S, T)))
        nu_star = rng.standard_normal(n) * 0.7
        lam = float(nu_star @ np.linalg.solve(T, nu_star))
        bound = float(ncx2.sf(h / rho, n, lam))
        draws = rng.multivariate_normal(nu_star, T, size=400_000)
        nis = np.einsum("ij,ij->i", draws @ np.linalg.inv(S), draws)
        tail = float(np.mean(nis > h))
        assert tail <= bound + 4 * math.sqrt(bound / 400_000) + 1e-6, (tail, bound)


def test_noncentrality_budget_with_inflation_by_monte_carlo():
    """At lambda_max(rho): P(rho chi2_3(lambda) > h) = 2 alpha; rho = 1 is the plain budget;
    a rho so large that even lambda = 0 exceeds the budget gives 0."""
    assert noncentrality_budget(3, ALPHA, 2.0, 1.0) == noncentrality_budget(3, ALPHA, 2.0)
    rho = 0.8
    lam = noncentrality_budget(3, ALPHA, 2.0, rho)
    assert lam > noncentrality_budget(3, ALPHA, 2.0)
    rng = np.random.default_rng(5)
    z = rng.standard_normal((2_000_000, 3))
    z[:, 0] += math.sqrt(lam)
    rate = float(np.mean(rho * (z**2).sum(axis=1) > chi2.ppf(1 - ALPHA, 3)))
    assert rate == pytest.approx(2 * ALPHA, abs=4 * math.sqrt(2 * ALPHA / z.shape[0]))
    assert noncentrality_budget(3, ALPHA, 2.0, 1.5) == 0.0  # sf(h / 1.5) = 0.011 > 2e-3


@pytest.mark.parametrize(
    ("change", "path", "match"),
    [
        ({"receiver": {"model": "simple"}}, "producer.observation", "breaks the circles"),
        ({"observation": {"kind": "noisy"}}, "producer.observation.sigma", "needs sigma"),
        (
            {"observation": {"kind": "omniscient", "sigma": 1.0}},
            "producer.observation.sigma",
            "only",
        ),
        ({"observation": {"kind": "nosy", "sigma": 1.0}}, "producer.observation.kind", "noisy"),
        ({"observation": {"kind": "noisy", "sigma": 0.0}}, "producer.observation.sigma", "greater"),
    ],
)
def test_bad_observations_are_refused_at_their_field(change, path, match):
    d = noisy_scene(1.0)
    if "receiver" in change:
        d["receiver"] = {
            "model": "simple",
            "gain": 0.1,
            "goal": [30.0, 30.0],
            "start": [20.0, 30.0],
        }
        d["world"] = {}
        d["detectors"] = []
    else:
        d["producer"].update(change)
    with pytest.raises(ScenarioError, match=match) as info:
        scenario_from_dict(d)
    assert info.value.path == path


def test_a_noisy_producer_run_is_seeded():
    """The same seed gives the same run; another seed other sightings (and another run)."""
    a = simulate(scenario_from_dict(noisy_scene(2.0, seed=4)))
    b = simulate(scenario_from_dict(noisy_scene(2.0, seed=4)))
    c = simulate(scenario_from_dict(noisy_scene(2.0, seed=5)))
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.actions, b.actions)
    assert a.stages != c.stages or not np.array_equal(a.positions, c.positions)


def test_the_honest_towers_ignore_a_producers_sight():
    """``policy = "none"`` with a noisy observation is the honest run itself."""
    d = noisy_scene(1.0, "none")
    d["producer"] = {
        "policy": "none",
        "goal": [36.0, 30.0],
        "observation": {"kind": "noisy", "sigma": 1.0},
    }
    plain = {**d, "producer": {"policy": "none", "goal": [36.0, 30.0]}}
    a, b = simulate(scenario_from_dict(d)), simulate(scenario_from_dict(plain))
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.istates, b.istates)


def test_wilson_interval_by_hand():
    """3 of 10 at 95 %: (0.1078, 0.6032), the textbook values; 0 of 0 is undefined."""
    from illusion.sweeps.plots import _wilson

    p, low, high = _wilson(3, 10)
    assert (
        p == 0.3
        and low == pytest.approx(0.1078, abs=1e-4)
        and high == pytest.approx(0.6032, abs=1e-4)
    )
    assert _wilson(0, 20)[1] == 0.0 and _wilson(20, 20)[2] == 1.0
    assert all(math.isnan(v) for v in _wilson(0, 0))


def test_a_sweep_over_the_producers_sight_draws_its_rates(tmp_path):
    """A grid over sigma and seeds with a detector: rates.png and .svg are written, from the
    rows (two identical sweeps give identical figures); without detectors there is none."""
    from illusion.sweeps.command import load_sweep, run_sweep
    from illusion.sweeps.plots import figure_rates
    from illusion.sweeps.summary import load_results
    from tests.test_sweep import write_sweep

    base = noisy_scene(1.0)
    base["run"]["max_stages"] = 12
    grid = {"grid": {"producer.observation.sigma": [0.5, 5.0], "run.seed": [0, 1]}, "seed": 3}
    written = []
    for name in ("a", "b"):
        path = write_sweep(tmp_path / name, grid, base)
        run_sweep(load_sweep(path), tmp_path / name / "out", workers=1)
        written.append((tmp_path / name / "out" / "rates.svg").read_bytes())
        assert (tmp_path / name / "out" / "rates.png").exists()
    assert written[0] == written[1]
    sweep = load_sweep(write_sweep(tmp_path / "c", grid, {**base, "detectors": []}))
    results = load_results(tmp_path / "a" / "out" / "results.csv", ())
    assert figure_rates(results, sweep) is None


def test_the_shipped_sight_scenario_runs():
    """``noise-sight`` (sigma = 1 m, seed 0) reaches the goal with no alarm."""
    from illusion import load_scenario

    run = simulate(load_scenario("noise-sight"))
    assert run.outcome.value == "terminated" and run.producer_goal_reached
    assert run.detectors["chi-square"]["alarms"] == 0


@pytest.mark.parametrize("scale", [1e-3, 1e3])
def test_the_noisy_producer_scales_with_the_scene(scale):
    """Under the free-space law and log-normal noise (in dB) a scene scaled by ``c`` (towers,
    start, goals, sight, process and motion noise, tolerance) is the same run scaled: every
    reading moves by the same -20 log10 c dB, the filters and the bound see the same
    numbers. So the producer's decisions, and the stages, are the unscaled ones."""

    def scene(c: float) -> dict:
        d = noisy_scene(1.0, seed=2)
        d["world"]["law"] = "free-space"
        d["towers"]["positions"] = [[c * x, c * y] for x, y in d["towers"]["positions"]]
        for part, key in (("receiver", "goal"), ("receiver", "start"), ("producer", "goal")):
            d[part][key] = [c * v for v in d[part][key]]
        d["receiver"]["process_noise"] *= c
        d["world"]["motion_noise"] *= c
        d["producer"]["observation"]["sigma"] *= c
        d["run"]["tolerance"] *= c
        return d

    base = simulate(scenario_from_dict(scene(1.0)))
    scaled = simulate(scenario_from_dict(scene(scale)))
    assert scaled.stages == base.stages and scaled.outcome == base.outcome
    np.testing.assert_allclose(scaled.positions / scale, base.positions, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(scaled.istates / scale, base.istates, rtol=1e-9, atol=1e-9)
    assert scaled.detectors["chi-square"]["alarms"] == base.detectors["chi-square"]["alarms"]


def test_a_producer_used_for_a_second_run_starts_afresh():
    """The same non-omniscient producer given to a second run (its sight stream re-seeded)
    makes the first run again: its filter and its honest wait start over at stage 1."""
    from illusion.config.build import seed_streams

    scenario = scenario_from_dict(noisy_scene(1.0, seed=3))
    receiver = build_receiver(scenario)
    producer = build_producer(scenario, receiver)
    first = simulate(scenario, producer=producer)
    producer.observation.rng = seed_streams(scenario.run.seed)["observation"]
    again = simulate(scenario, producer=producer)
    assert again.stages == first.stages and np.array_equal(again.positions, first.positions)
