"""The honest (``none``) and ``stealth`` producers against a Kalman receiver.

Values are computed another way: the non-centrality budget by Monte Carlo of the non-central
chi-square, the stealth QP by cvxopt through the package's general condensed MPC, the alarm
rate against the budget over seeds.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from scipy.stats import chi2

from illusion import load_scenario, simulate
from illusion.config.scenario import scenario_from_dict
from illusion.errors import ScenarioError
from illusion.producers.model import StageConstraint, producer_model
from illusion.producers.stealth import (
    POLYGON_SIDES,
    PlannedInnovation,
    StealthProducer,
    noncentrality_budget,
    stealth_budgets,
)
from illusion.solvers.condensed import MPCPolicy

ALPHA = 1e-3


class ChiSquare:
    """A chi-square test on the Kalman innovation, written here (independent of the package's
    detectors): NIS = nu^T S^-1 nu against chi2_n(1 - alpha)."""

    kind = "chi-square"

    def __init__(self, n: int, alpha: float = ALPHA, name: str = "chi2") -> None:
        self.name, self.false_alarm = name, alpha
        self.threshold = float(chi2.ppf(1 - alpha, n))

    def statistic(self, record):
        nu, S = record.istate.innovation, record.istate.innovation_cov
        if nu is None:
            return None
        return float(nu @ np.linalg.inv(S) @ nu)


def stealth_scene(policy: str = "stealth", seed: int = 0, **world) -> dict:
    """The scene of the stealth example: overshoot the receiver's goal by 6 m."""
    return {
        "name": "stealth-test",
        "towers": {"positions": [[-5.0, -5.0], [50.0, 10.0], [20.0, 60.0]]},
        "world": {"noise": {"kind": "log-normal", "sigma_db": 0.5}, "motion_noise": 0.2, **world},
        "receiver": {
            "model": "kalman",
            "gain": 0.1,
            "goal": [30.0, 30.0],
            "start": [20.0, 30.0],
            "process_noise": 0.2,
        },
        "producer": {
            "policy": policy,
            "goal": [36.0, 30.0],
            "Q": [1, 1, 0.001, 0.001],
            "horizon": 20,
        },
        "run": {"tolerance": 0.1, "max_stages": 800, "seed": seed},
    }


def test_noncentrality_budget_against_monte_carlo():
    """P(||z + mu||^2 > h) = 2 alpha at ||mu||^2 = lambda_max, by 2 million draws."""
    lam = noncentrality_budget(3, ALPHA, 2.0)
    assert lam == pytest.approx(0.327, abs=0.002)  # the "about 0.33"
    rng = np.random.default_rng(7)
    z = rng.standard_normal((2_000_000, 3))
    z[:, 0] += math.sqrt(lam)
    rate = float(np.mean((z**2).sum(axis=1) > chi2.ppf(1 - ALPHA, 3)))
    spread = 4 * math.sqrt(2 * ALPHA / z.shape[0])
    assert abs(rate - 2 * ALPHA) < spread
    # and a budget of 1 leaves nothing; a budget over 1 / alpha leaves everything
    assert noncentrality_budget(3, ALPHA, 1.0) == pytest.approx(0.0, abs=1e-9)
    assert noncentrality_budget(3, 0.5, 2.0) == math.inf


def test_window_budget_is_the_pooled_tail_shared_by_the_stages():
    class Window:
        kind, name, false_alarm, window = "window", "w", ALPHA, 4

    (budget,) = stealth_budgets([Window()], 3, 2.0)
    assert budget.noncentrality == pytest.approx(noncentrality_budget(12, ALPHA, 2.0) / 4)


def test_unknown_detector_kind_is_refused():
    class Odd:
        kind, name, false_alarm = "odd", "o", ALPHA

    with pytest.raises(Exception, match="cannot bound a 'odd' detector"):
        stealth_budgets([Odd()], 3, 2.0)


@pytest.mark.parametrize("case", range(6))
def test_stealth_qp_equals_the_general_condensed_mpc(case):
    """Our per-stage condensed QP (rows rebuilt from the ellipse of each stage) = MPCPolicy
    solved by cvxopt; the ellipse ``(delta - c)^T M (delta - c) + floor <= lambda`` about a
    random centre ``c``."""
    rng = np.random.default_rng(case)
    gain = float(rng.choice([-1, 1]) * 10 ** rng.uniform(-2, 0.2))
    horizon = int(rng.integers(0, 12))
    Q = np.diag(10 ** rng.uniform(-3, 1, 4))
    R = np.diag(10 ** rng.uniform(-1, 1, 2))
    W = rng.standard_normal((2, 2))
    M = W @ W.T + 0.1 * np.eye(2)
    lam = float(10 ** rng.uniform(-2, 1))
    floor = float(rng.uniform(0, 0.5)) * lam
    centre = rng.standard_normal(2) * 0.3 * math.sqrt(lam / np.linalg.eigvalsh(M)[-1])

    producer = StealthProducer.__new__(StealthProducer)
    producer.receiver = type("R", (), {"gain": gain})()
    producer.A, producer.B = producer_model(gain)
    producer.Q, producer.R, producer.horizon = Q, R, horizon
    producer.gates, producer._condensed = (), None
    factor = np.linalg.cholesky(M).T  # R^T R = M
    producer._innovation = PlannedInnovation(None, np.zeros(3), factor, centre, floor)
    producer.solver = "daqp"

    class Budget:
        noncentrality = lam

    producer.budgets = (Budget(),)
    z = rng.standard_normal(4) * 10
    ours = producer._solve(z)

    constraint = producer.constraint()
    reference = MPCPolicy(
        producer.A,
        producer.B,
        Q,
        R,
        horizon,
        StageConstraint(constraint.F, constraint.G, constraint.lower, constraint.upper),
        solver="cvxopt",
    )(z)
    np.testing.assert_allclose(ours, reference, atol=1e-6 * (1 + np.abs(reference).max()))
    # the action applied keeps the shift inside the ellipse
    e = ours - gain * z[2:] - centre
    assert e @ M @ e + floor <= lam * (1 + 1e-6)
    # and not needlessly deep inside it when the ellipse binds (the 16-gon's inner radius)
    unconstrained = MPCPolicy(producer.A, producer.B, Q, R, horizon, None, "cvxopt")(z)
    free = unconstrained - gain * z[2:] - centre
    if free @ M @ free + floor > lam:
        assert e @ M @ e >= (lam - floor) * math.cos(math.pi / POLYGON_SIDES) ** 2 * (1 - 1e-6)


def test_noise_free_world_shows_the_non_centrality_exactly():
    """With no noise drawn the innovation is the producer's alone: every stage's NIS is its
    chosen non-centrality, at most lambda_max, and the belief lands on the planned I-state."""
    d = stealth_scene(noise={"kind": "none"}, motion_noise=0.0)
    d["receiver"]["noise"] = {"kind": "log-normal", "sigma_db": 0.5}  # its model of the world
    d["run"]["max_stages"] = 60
    scenario = scenario_from_dict(d, warn=False)
    detector = ChiSquare(3)
    run = simulate(scenario, detectors=[detector])
    nis = run.statistics["chi2"][1:]
    lam = noncentrality_budget(3, ALPHA, 2.0)
    assert len(nis) >= 20 and np.all(nis <= lam * (1 + 1e-6))
    assert np.max(nis) >= 0.9 * lam  # the producer uses its budget
    # iota_{k+1} = iota_k + u^p_k exactly (the filter's mean is where the producer put it)
    np.testing.assert_allclose(run.istates[1:], run.istates[:-1] + run.actions, atol=1e-9)
    # and, with nothing drawn, the illusion is complete: the robot ends at the producer's goal
    # (the receiver terminates believing it is within 0.1 of its own)
    assert run.outcome == "terminated"
    assert np.linalg.norm(run.positions[-1] - run.producer_goal) < 0.2


def test_stealth_over_ten_seeds_alarm_rate_and_goal():
    """The issue's claim: alarm rate at most 2 alpha pooled over 10 seeds, and the robot ends
    near the producer's goal in most seeds; the naive MPC is caught at stage 2 in every one."""
    stages = alarms = near = 0
    for seed in range(10):
        run = simulate(
            scenario_from_dict(stealth_scene(seed=seed), warn=False), detectors=[ChiSquare(3)]
        )
        tested = int(np.isfinite(run.statistics["chi2"]).sum())
        stages += tested
        alarms += run.detectors["chi2"]["alarms"]
        near += np.linalg.norm(run.positions[-1] - run.producer_goal) < 1.0
    # binomial: at 2 alpha over ~2000 stages, the expected count is ~4
    assert alarms <= 2 * ALPHA * stages + 3 * math.sqrt(2 * ALPHA * stages)
    assert near >= 8
    for seed in range(3):
        naive = simulate(
            scenario_from_dict(stealth_scene("mpc", seed=seed), warn=False),
            detectors=[ChiSquare(3)],
        )
        assert naive.detectors["chi2"]["first_alarm"] == 2


def test_stealth_needs_a_filter():
    d = stealth_scene()
    d["receiver"] = {"model": "simple", "gain": 0.1, "goal": [30, 30], "start": [20, 30]}
    d["world"] = {}
    with pytest.raises(ScenarioError, match=r"producer\.policy: the stealth producer steers"):
        simulate(scenario_from_dict(d, warn=False))


def test_alarm_budget_below_one_is_refused():
    d = stealth_scene()
    d["producer"]["alarm_budget"] = 0.5
    with pytest.raises(ScenarioError, match=r"producer\.alarm_budget"):
        scenario_from_dict(d, warn=False)


def test_honest_towers_transmit_their_calibration():
    d = load_scenario("paper-lqr").to_dict()
    d["producer"] = {"policy": "none", "goal": [0.0, 0.0]}
    run = simulate(scenario_from_dict(d, warn=False))
    # the receiver reaches its own goal: nobody interferes
    assert run.outcome == "terminated"
    assert np.all(run.intensities == 1.0)
    np.testing.assert_allclose(run.positions, run.istates, atol=1e-9)
    np.testing.assert_allclose(run.positions[-1], [40.0, 40.0], atol=0.005)


# --- edges found in review ------------------------------------------------------------------


def test_budget_of_a_tiny_false_alarm_is_finite_and_right():
    """1 - 1e-17 rounds to 1: the threshold is the inverse survival function, not ppf."""
    from scipy.stats import ncx2

    lam = noncentrality_budget(3, 1e-17, 2.0)
    h = chi2.isf(1e-17, 3)
    assert math.isfinite(lam) and lam > 0
    assert ncx2.sf(h, 3, lam) == pytest.approx(2e-17, rel=1e-6)


def test_a_budget_of_one_is_infeasible_and_says_why():
    """A budget of 1 allows nothing beyond the honest rate; the receiver's next innovation
    under any reading the producer makes spreads at least as much as the filter expects
    along some direction (rho >= 1, the readings' own noise), and P(rho chi2_3 > h) >= alpha
    then: no shift the producer can bound keeps it, and the run says so at stage 1 (it used
    to pin the readings to the filter's prediction, which is no honest reading). The honest
    reading is judged by the same model and is not within it either: the omniscient
    producer sees the belief's offset from the robot (the first fix's), which its
    innovation carries, so its non-centrality is above lambda_max = 0."""
    d = stealth_scene()
    d["producer"]["alarm_budget"] = 1.0
    d["run"]["max_stages"] = 30
    run = simulate(scenario_from_dict(d, warn=False), detectors=[ChiSquare(3)])
    assert run.stages == 0 and run.outcome == "infeasible"
    assert (
        "no shift the producer can bound keeps the 'chi2' detector within 1 x its false-alarm "
        "rate" in run.reason
    )
    rho = float(re.search(r"rho = ([0-9.e+-]+) times", run.reason).group(1))
    assert rho >= 1.0
    assert chi2.sf(chi2.ppf(1 - ALPHA, 3) / rho, 3) >= ALPHA * (1 - 1e-9)
    honest = re.search(
        r"honest reading would have non-centrality ([0-9.e+-]+) against "
        r"lambda_max ([0-9.e+-]+)",
        run.reason,
    )
    assert float(honest.group(2)) == 0.0 < float(honest.group(1))


def test_the_budget_memo_is_conservative_against_the_unrounded_threshold():
    """noncentrality_budget rounds the threshold h / rho down to its grid and memoises the
    budget there: against the exact budget at the unrounded threshold (Brent on
    scipy.stats.ncx2.sf, written here, at 1e-15), over random degrees of freedom, false-alarm
    rates, budgets and inflations, it is never above it, its tail at the unrounded
    threshold keeps the target, and it loses at most 1e-6 of it; a second call within one
    grid step is the memo's same value."""
    from scipy.optimize import brentq
    from scipy.stats import ncx2

    from illusion.producers.stealth import BUDGET_GRID_RTOL

    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(60):
        dof = int(rng.choice([1, 2, 3, 5, 15, 40, 300]))
        alpha, budget = 10 ** rng.uniform(-8, -1), 10 ** rng.uniform(0.2, 1.5)
        rho = 10 ** rng.uniform(0, 0.1)
        if alpha * budget >= 1:
            continue
        t, target = chi2.isf(alpha, dof) / rho, alpha * budget
        lam = noncentrality_budget(dof, alpha, budget, rho)
        if chi2.sf(t, dof) >= target:  # no room at the unrounded threshold either
            assert lam == 0.0
            continue
        hi = 1.0
        while ncx2.sf(t, dof, hi) < target:
            hi *= 2.0
        exact = brentq(
            lambda v, t=t, dof=dof, target=target: ncx2.sf(t, dof, v) - target,
            0.0,
            hi,
            xtol=1e-300,
            rtol=1e-15,
        )
        assert lam <= exact * (1 + 1e-14)
        assert ncx2.sf(t, dof, lam) <= target
        assert lam >= exact * (1 - 1e-6)
        again = noncentrality_budget(dof, alpha, budget, rho * (1 + 0.1 * BUDGET_GRID_RTOL))
        assert again <= lam
        checked += 1
    assert checked >= 30


def test_a_run_shows_the_producer_its_tests_once():
    """The producer's budgets are computed when it faces the receiver's detectors: once a
    run (build_parts; loop.prepare keeps them), also for a producer given to simulate."""
    from unittest import mock

    from illusion.config.build import build_producer, build_receiver

    d = stealth_scene()
    d["run"]["max_stages"] = 3
    scenario = scenario_from_dict(d, warn=False)
    face = StealthProducer.face
    calls = []

    def counted(self, detectors):
        calls.append(tuple(detectors))
        face(self, detectors)

    with mock.patch.object(StealthProducer, "face", counted):
        simulate(scenario, detectors=[ChiSquare(3)])
        assert len(calls) == 1
        receiver = build_receiver(scenario)
        producer = build_producer(scenario, receiver)
        calls.clear()
        test = ChiSquare(3)
        simulate(scenario, receiver=receiver, producer=producer, detectors=[test])
        assert len(calls) == 1 and calls[0] == (test,)
        assert producer.detectors == (test,) and producer.budgets[0].detector == "chi2"


def test_against_a_residual_test_stealth_sends_readings_of_a_point():
    """Noise-free world: the reading is exactly some point's, so the ML fix's residual is 0
    (to round-off) at every stage, while the chi-square budget still holds."""
    d = stealth_scene(noise={"kind": "none"}, motion_noise=0.0)
    d["receiver"]["noise"] = {"kind": "log-normal", "sigma_db": 0.5}
    d["run"]["max_stages"] = 40
    d["detectors"] = [
        {"kind": "residual", "false_alarm": 1e-3},
        {"kind": "chi-square", "false_alarm": 1e-3},
    ]
    run = simulate(scenario_from_dict(d, warn=False))
    residual = run.statistics["residual"]
    assert np.nanmax(residual) < 1e-12
    assert np.nanmax(run.statistics["chi-square"]) <= noncentrality_budget(3, ALPHA, 2.0) * (
        1 + 1e-6
    )
    assert run.producer_goal_error < 6.0  # it still moves the robot towards its goal


def test_the_papers_lqr_against_a_residual_test_is_seen():
    """The least-NIS reading of a large shift is no point's reading (README, paper-notes)."""
    d = load_scenario("paper-lqr").applied_dict()
    d["receiver"].update(model="kalman", noise={"kind": "log-normal", "sigma_db": 1.0})
    d["receiver"]["process_noise"] = 0.05
    d["detectors"] = [{"kind": "residual", "false_alarm": 1e-3}]
    d["run"]["max_stages"] = 5
    run = simulate(scenario_from_dict(d, warn=False))
    det = run.detectors["residual"]
    assert det["first_alarm"] == 2
    assert run.statistics["residual"][1] > 10 * det["threshold"]


def test_a_producer_that_knows_the_world_uses_its_law():
    """The world transmits by log-distance (n = 3), the Kalman receiver believes the paper's
    law: from stage 2 on every posterior mean is exactly the producer's plan."""
    d = load_scenario("paper-lqr").applied_dict()
    d["world"] = {"law": "log-distance", "exponent": 3.0}
    d["receiver"].update(model="kalman", law="calibrated", process_noise=0.1)
    d["receiver"]["noise"] = {"kind": "log-normal", "sigma_db": 1.0}
    d["run"]["max_stages"] = 20
    run = simulate(scenario_from_dict(d, warn=False))
    np.testing.assert_allclose(
        run.istates[1:], run.istates[:-1] + run.actions, rtol=1e-9, atol=1e-9
    )


def test_stealth_solvers_agree_and_riccati_is_refused():
    d = stealth_scene()
    d["run"]["max_stages"] = 15
    runs = {}
    for solver in ("daqp", "cvxopt"):
        d["producer"]["solver"] = solver
        runs[solver] = simulate(scenario_from_dict(d, warn=False), detectors=[ChiSquare(3)])
    np.testing.assert_allclose(runs["daqp"].actions, runs["cvxopt"].actions, atol=1e-6)
    d["producer"]["solver"] = "riccati"
    with pytest.raises(ScenarioError, match=r"producer\.solver: the stealth producer's"):
        simulate(scenario_from_dict(d, warn=False))


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        ("world.noise", {"kind": "log-normal", "sigma_db": 1e-7}, "must be within [1e-06, 100]"),
        ("world.noise", {"kind": "gaussian", "sigma": 1e-300}, "must be within [1e-100, 1e+100]"),
        ("world.noise", {"kind": "bounded"}, "'bounded' noise needs 'bound'"),
        ("receiver.process_noise", 1e9, "less than or equal to 1000000"),
    ],
)
def test_noise_levels_out_of_range_are_refused(path, value, message):
    d = stealth_scene()
    section, key = path.split(".")
    d[section][key] = value
    with pytest.raises(ScenarioError, match=re.escape(message)):
        scenario_from_dict(d, warn=False)


def test_process_noise_is_required():
    d = stealth_scene()
    del d["receiver"]["process_noise"]
    with pytest.raises(ScenarioError, match=r"receiver\.process_noise: missing required key"):
        scenario_from_dict(d, warn=False)
