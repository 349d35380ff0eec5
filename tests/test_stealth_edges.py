"""The stealth producer at the edges (issue 19): nearly noise-free worlds, extreme noise
levels and sight, gate detectors.

Checked another way: the alarm counts against the budget by an exact binomial tail
(scipy.stats), the producer's predicted alarm probability against the receiver's NIS
recomputed here by hand (finite-difference Jacobian, dense ``S``) over Monte Carlo draws of
the world's next step.
"""

from __future__ import annotations

import math
import re
from unittest import mock

import numpy as np
import pytest
from scipy.optimize import minimize_scalar
from scipy.stats import binom, chi2, ncx2

from illusion import load_scenario, loop, scenario_from_dict, simulate
from illusion.config.build import build_producer, build_receiver

ALPHA = 1e-3
BUDGET = 2.0


def stealth_at(sigma_db: float, seed: int = 0, **changes) -> dict:
    """noise-stealth (chi-square and window tests at 1e-3, budget 2) at ``sigma_db``."""
    d = load_scenario("noise-stealth").applied_dict()
    d["world"]["noise"] = {"kind": "log-normal", "sigma_db": sigma_db}
    d["run"]["seed"] = seed
    for key, value in changes.items():
        section, field = key.split(".")
        d[section][field] = value
    return d


def _within_budget(alarms: int, stages: int) -> bool:
    """The count is consistent with a per-stage rate of at most BUDGET x ALPHA: its upper
    binomial tail at that rate is at least 1 % (the one-sided 99 % Clopper-Pearson lower
    bound of the rate is at most the budget)."""
    return alarms == 0 or binom.sf(alarms - 1, stages, BUDGET * ALPHA) >= 0.01


def _reason_numbers(reason: str) -> tuple[float, float, float]:
    """``(rho, lambda_max, honest non-centrality)`` from an ``infeasible`` budget reason."""
    rho = float(re.search(r"spreads rho = ([0-9.e+-]+) times", reason).group(1))
    honest = re.search(
        r"the honest reading would have non-centrality ([0-9.e+-]+) against "
        r"lambda_max ([0-9.e+-]+)",
        reason,
    )
    return rho, float(honest.group(2)), float(honest.group(1))


@pytest.mark.parametrize(("sigma_db", "stages"), [(0.001, range(1, 2)), (0.01, range(9, 14))])
def test_a_nearly_noise_free_world_ends_infeasible_saying_what_was_shown(sigma_db, stages):
    """Issue 19: at 0.001 dB the chi-square test alarmed on 374 of 750 stages and the window
    test on 579 (0.01 dB: 6 and 19 of 746), and nothing said so. Now every one of 8 seeds
    steers at least one stage (0.001 dB: exactly one; 0.01 dB: 9 to 13) and then ends
    ``infeasible`` at the window test (15 degrees of freedom over 5 stages), without an
    alarm. The reason's claims are checked here by scipy: ``lambda_max = 0`` because the
    bound at non-centrality 0, ``P(chi2_15 > h / rho)``, already exceeds 2 alpha at the rho
    it states, and the honest reading's non-centrality, which it states, is above it (the
    honest towers would not keep the budget either: the belief has left the robot)."""
    h = chi2.isf(ALPHA, 15)
    for seed in range(8):
        run = simulate(scenario_from_dict(stealth_at(sigma_db, seed), warn=False))
        assert run.outcome.value == "infeasible", run.reason
        assert run.stages in stages, (seed, run.stages)
        assert all(run.detectors[name]["alarms"] == 0 for name in ("chi-square", "window"))
        assert (
            "no shift the producer can bound keeps the 'window' detector within 2 x its "
            "false-alarm rate" in run.reason
        )
        rho, lam_max, honest = _reason_numbers(run.reason)
        assert lam_max == 0.0 and chi2.sf(h / rho, 15) >= BUDGET * ALPHA
        assert honest > lam_max


def test_where_the_producer_steers_for_hundreds_of_stages_the_pooled_alarms_keep_the_budget():
    """0.05 dB over 16 seeds: the producer steers every stage of runs of 45 to 106 stages
    (1,023 in all; most end ``infeasible`` as the receiver's belief leaves the robot), and
    each detector's pooled alarm count is consistent with a per-stage rate of at most 2 alpha
    (the binomial tail, scipy.stats: it fails from 7 alarms, which a rate of 4x the budget
    reaches with probability 0.71, 5x with 0.88). An end-to-end check of the budget; the
    sharp one is the per-stage bound against Monte Carlo (below)."""
    counts = {"chi-square": 0, "window": 0}
    stages = steered = 0
    for seed in range(16):
        run = simulate(scenario_from_dict(stealth_at(0.05, seed), warn=False))
        assert run.outcome.value in ("infeasible", "terminated"), run.reason
        stages += int(np.isfinite(run.statistics["chi-square"]).sum())
        steered += int(np.sum(np.any(run.intensities[1:] != 1.0, axis=1)))
        for name in counts:
            counts[name] += run.detectors[name]["alarms"]
    assert stages >= 900 and steered >= 0.95 * stages
    for name, alarms in counts.items():
        assert _within_budget(alarms, stages), (name, alarms, stages)


def _nis_by_hand(receiver, mean, cov, u_r, readings) -> np.ndarray:
    """The receiver's NIS for each row of ``readings`` (intensities), from the EKF's dense
    formulas with a central-difference Jacobian (not the package's)."""
    sensor = receiver.sensor
    x = mean + u_r
    P = cov + receiver.process_noise**2 * np.eye(2)

    def z_of(p):
        d2 = ((sensor.towers - p) ** 2).sum(axis=1)
        return 10 * np.log10(sensor.law.intensity(sensor.calibration, d2))

    h = 1e-6 * (1 + np.abs(x).max())
    H = np.column_stack([(z_of(x + h * e) - z_of(x - h * e)) / (2 * h) for e in np.eye(2)])
    sigma = sensor.noise.sigma_db
    S = H @ P @ H.T + sigma**2 * np.eye(len(sensor.towers))
    nu = 10 * np.log10(readings) - z_of(x)
    return np.einsum("ij,ij->i", nu @ np.linalg.inv(S), nu)


def _bound_checks(sigma_db: float, motion_noise: float | None = None) -> tuple[int, int]:
    """At every 4th stage the producer steers (up to 8), the world's next step drawn 20,000
    times from the intensities the producer sent (the robot's motion noise, 0.2, and the
    readings' noise): how often the receiver's NIS, computed here, exceeds the thresholds t
    at which the producer's bound P(rho chi2_3(lambda) > t) is 50, 10, 2 and 0.5 %; returns
    ``(stages checked, thresholds exceeded beyond 4 Monte Carlo standard deviations)``.
    ``motion_noise`` replaces the producer's model of the motion noise."""
    scenario = scenario_from_dict(stealth_at(sigma_db, 0), warn=False)
    receiver = build_receiver(scenario)
    producer = build_producer(scenario, receiver)
    rng = np.random.default_rng(3)
    checked = broken = 0
    draws = 20_000

    def observe(record):
        nonlocal checked, broken
        if record.stage % 4 or checked >= 8 or not producer.started or record.action is None:
            return
        belief, u_r, sent = record.istate, record.action, record.intensity_next
        where = record.position + u_r + 0.2 * rng.standard_normal((draws, 2))
        d2 = ((receiver.sensor.towers[None] - where[:, None]) ** 2).sum(axis=2)
        r = receiver.sensor.law.intensity(sent[None], d2)
        y = r * 10 ** (0.1 * sigma_db * rng.standard_normal(r.shape))
        nis = _nis_by_hand(receiver, belief.mean, belief.cov, u_r, y)
        lam = producer._innovation.noncentrality(record.producer_action - u_r)
        rho = producer._inflation[0]
        for p in (0.5, 0.1, 0.02, 0.005):
            seen = float(np.mean(nis > rho * ncx2.isf(p, 3, lam)))
            broken += seen > p + 4 * math.sqrt(p / draws)
        checked += 1

    prepare = loop.prepare

    def blind(producer, detectors, world):  # after the loop told it the world's motion noise
        prepare(producer, detectors, world)
        producer.motion_noise = motion_noise

    with mock.patch.object(loop, "prepare", prepare if motion_noise is None else blind):
        simulate(scenario, receiver=receiver, producer=producer, observers=[observe])
    return checked, broken


@pytest.mark.parametrize("sigma_db", [0.01, 0.05])
def test_the_predicted_alarm_probability_bounds_the_receivers_nis(sigma_db):
    """The producer's per-stage bound on the receiver's NIS holds against the NIS of the
    world's next step drawn 20,000 times (:func:`_bound_checks`), at every threshold."""
    checked, broken = _bound_checks(sigma_db)
    assert checked >= 3 and broken == 0


def test_a_producer_blind_to_the_motion_noise_breaks_that_bound():
    """The mechanism of issue 19: the same check on a producer that models no motion noise
    (the innovation as the filter's own ``S`` would have it, plus ``N delta``) at 0.001 dB:
    the robot's motion noise read at its true position, away from the belief, makes the
    receiver's NIS exceed what it claims."""
    checked, broken = _bound_checks(0.001, motion_noise=0.0)
    assert checked >= 3 and broken >= 3


@pytest.mark.parametrize(
    ("changes", "outcomes"),
    [
        ({"producer.observation": {"kind": "noisy", "sigma": 1e9}}, {"numerical"}),
        ({"producer.observation": {"kind": "noisy", "sigma": 1e5}}, {"terminated", "budget"}),
        (
            {"producer.observation": {"kind": "noisy", "sigma": 1.0, "motion_noise": 1e9}},
            {"terminated", "budget"},
        ),
        # The omniscient producer reads the world's motion noise (loop.prepare): no reading
        # keeps the budget against a robot that moves by 1e9 per stage.
        ({"world.motion_noise": 1e9}, {"infeasible"}),
        (
            {
                "receiver.process_noise": 1e6,
                "world.noise": {"kind": "log-normal", "sigma_db": 1e-6},
            },
            {"terminated", "budget", "infeasible"},
        ),
        (  # found by the red-team pass: the tracker's sighting update, LinAlgError
            {
                "receiver.process_noise": 10467.87,
                "world.noise": {"kind": "gaussian", "sigma": 0.0249},
                "world.motion_noise": 9.5e-6,
                "producer.observation": {"kind": "noisy", "sigma": 8.5e8},
                "run.seed": 813,
            },
            {"terminated", "budget", "numerical"},
        ),
    ],
)
def test_extreme_sight_and_noise_end_with_an_outcome_not_linalgerror(changes, outcomes):
    """Issue 19's ``LinAlgError: Singular matrix`` in ``kalman.shift_metric`` (sight of
    1e9 and 1e5, motion noise 1e9, process noise 1e6 against 1e-6 dB): each run ends with
    an outcome; a numerical one says what the mathematics could not do."""
    d = stealth_at(0.5, **{"run.max_stages": 40})
    for key, value in changes.items():
        section, field = key.split(".")
        d[section][field] = value
    run = simulate(scenario_from_dict(d, warn=False))
    assert run.outcome.value in outcomes, run.reason
    if run.outcome.value == "numerical":
        assert "LinAlgError" not in run.reason and "Singular matrix" not in run.reason
        words = ("singular", "not finite", "not positive definite")
        assert any(w in run.reason for w in words), run.reason


# --- gate detectors against the stealth producer (issue 19: daqp "violates by 1") ---------


def _gated(sigma_sight: float | None, box: float, **extra) -> dict:
    d = stealth_at(0.5, **{"run.max_stages": 60})
    d["detectors"] = [
        {"kind": "gate", "disturbance": [[-box, box], [-box, box]]},
        *extra.get("more", []),
    ]
    if sigma_sight is not None:
        d["producer"]["observation"] = {"kind": "noisy", "sigma": sigma_sight}
    return d


def test_a_gate_narrower_than_the_noise_is_infeasible_and_said():
    """Omniscient, a gate of +-0.5 m (motion 0) against a posterior mean the noise alone
    scatters by more than 0.5 / 3 at stage 1: no plan keeps it; the run ends infeasible with
    the reason, not a numerical failure of the QP."""
    run = simulate(scenario_from_dict(_gated(None, 0.5), warn=False))
    assert run.outcome.value == "infeasible", run.reason
    assert "no plan keeps the gate detector's box" in run.reason


def test_a_producer_that_sees_through_noise_waits_while_the_gate_cannot_be_kept():
    """Issue 19's reproducer: noisy sight (0.5 m) and that gate: the producer's own scatter
    never fits the box, so it keeps the towers honest (their calibration) for the whole run."""
    run = simulate(scenario_from_dict(_gated(0.5, 0.5), warn=False))
    assert run.outcome.value in ("terminated", "budget"), run.reason
    assert np.all(run.intensities == 1.0)


def test_a_wide_gate_and_a_chi_square_test_are_kept_by_noisy_sight():
    """Noisy sight with a gate of +-5 m and a chi-square test: the run steers (not all
    honest), no numerical failure, and the gate never alarms."""
    run = simulate(
        scenario_from_dict(
            _gated(0.5, 5.0, more=[{"kind": "chi-square", "false_alarm": ALPHA}]), warn=False
        )
    )
    assert run.outcome.value in ("terminated", "budget"), run.reason
    assert not np.all(run.intensities == 1.0)
    assert run.detectors["gate"]["alarms"] == 0


@pytest.mark.parametrize("bound", [1e300, 2e9])
def test_a_gate_box_beyond_the_coordinate_bound_is_refused_at_its_field(bound):
    from illusion.errors import ScenarioError

    d = _gated(None, 0.5)
    d["detectors"][0]["disturbance"] = [[-bound, bound], [-1.0, 1.0]]
    with pytest.raises(ScenarioError, match=r"detectors\.0\.disturbance: axis 0: must be within"):
        scenario_from_dict(d, warn=False)


def test_the_qp_certificate_accepts_round_off_of_an_equality_at_zero():
    """``x = 0`` pinned by equality rows at 0 while the unconstrained minimiser is far: the
    back-end's ``1e-16`` is round-off of ``H^-1 f``, not a violation by 1 relative. The
    answer (KKT by hand: the minimiser on the null space of the pinned rows) to 1e-9."""
    from illusion.solvers.qp import make_qp_solver

    rng = np.random.default_rng(4)
    A = rng.standard_normal((6, 6))
    H = A @ A.T + np.eye(6)
    C = np.vstack([np.eye(6)[:2], rng.standard_normal((3, 6))])
    lo = np.array([0.0, 0.0, -np.inf, -np.inf, -np.inf])
    hi = np.array([0.0, 0.0, 1e4, 1e4, 1e4])
    f = rng.standard_normal(6) * 1e3
    x = make_qp_solver("daqp", H, C).solve(f, lo, hi)
    # by hand: x_0 = x_1 = 0, the rest minimise the reduced problem (if the other rows hold)
    free = np.zeros(6)
    free[2:] = np.linalg.solve(H[2:, 2:], -f[2:])
    assert np.all(C[2:] @ free <= 1e4)  # the case where they do
    np.testing.assert_allclose(x, free, atol=1e-9 * np.abs(free).max())


def test_a_huge_bound_on_one_row_does_not_loosen_the_others():
    """A 16-gon of radius 0.3 about the origin (the stealth polygon's form) with two rows
    bounded by +-1e300 (a gate of 1e300): DAQP's absolute tolerance was 1e-12 of the largest
    bound, 1e288, and its answer broke the polygon. Now the answer is the minimiser on the
    polygon, found by hand: the unconstrained minimiser is far out along one vertex's
    direction, so the answer is on the polygon's boundary nearest to it (checked against
    an SLSQP solve)."""
    from scipy.optimize import minimize

    from illusion.solvers.qp import make_qp_solver

    angles = 2 * np.pi * (np.arange(16) + 0.5) / 16
    polygon = np.column_stack([np.cos(angles), np.sin(angles)])
    C = np.vstack([polygon, np.eye(2)])
    lo = np.concatenate([np.full(16, -np.inf), [-1e300, -1e300]])
    hi = np.concatenate([np.full(16, 0.3), [1e300, 1e300]])
    H = np.diag([1.0, 3.0])
    f = -H @ np.array([40.0, 25.0])  # unconstrained minimiser (40, 25)
    x = make_qp_solver("daqp", H, C).solve(f, lo, hi)
    assert np.all(polygon @ x <= 0.3 * (1 + 1e-9))
    ref = minimize(
        lambda v: 0.5 * v @ H @ v + f @ v,
        np.zeros(2),
        jac=lambda v: H @ v + f,
        constraints=[{"type": "ineq", "fun": lambda v: 0.3 - polygon @ v}],
        method="SLSQP",
        options={"ftol": 1e-15, "maxiter": 500},
    )
    np.testing.assert_allclose(x, ref.x, atol=1e-7)


# --- a stage without room, the honest reading and the residual detector's readings ----------


def _producer_at(d: dict, stage: int):
    """Run the scene ``d`` for ``stage`` stages: ``(producer, observation, estimate)`` of its
    last act (the producer's plan is that stage's)."""
    from illusion.producers.stealth import StealthProducer

    d = {**d, "run": {**d["run"], "max_stages": stage}}
    scenario = scenario_from_dict(d, warn=False)
    receiver = build_receiver(scenario)
    producer = build_producer(scenario, receiver)
    seen = {}
    estimate = StealthProducer.estimate

    def spy(self, observation):
        est = estimate(self, observation)
        seen.update(observation=observation, est=est)
        return est

    with mock.patch.object(StealthProducer, "estimate", spy):
        run = simulate(scenario, receiver=receiver, producer=producer)
    assert run.stages == stage and seen["observation"].stage == stage, run.reason
    return producer, seen["observation"], seen["est"]


def _z_of(sensor, p):
    """The noise-free reading of the point ``p`` in dB, by the paper's law written here."""
    d2 = ((sensor.towers - p) ** 2).sum(axis=1)
    return 10 * np.log10(sensor.calibration / (1.0 + d2))


def _dense_noncentrality(T, v) -> float:
    T = np.asarray(T)
    return float(v @ np.linalg.solve(T, v))


def test_with_no_room_for_a_shift_the_honest_reading_is_sent_if_the_model_bounds_it():
    """noise-stealth at stage 3, its model changed so that no shift has room (lambda_max
    half the floor) while the honest reading's non-centrality is 0 (the bias its innovation
    carries cancelled): the producer sends the honest towers (their calibration) and plans
    the mean the EKF's dense formulas give for that reading (by hand, a finite-difference
    Jacobian); with lambda_max = 0 and its own model it ends infeasible instead, stating the
    honest reading's non-centrality (computed here with the dense T)."""
    from illusion.errors import InfeasibleError
    from illusion.producers.stealth import PlannedInnovation, StageBudget, StealthProducer

    producer, observation, est = _producer_at(stealth_at(0.5), 3)
    receiver = producer.receiver
    sensor, pred, inn = receiver.sensor, producer._prediction, producer._innovation
    where = est.position + est.action
    nu_h = _z_of(sensor, where) - pred.z
    cancelled = PlannedInnovation.of(pred, inn.T, -nu_h)
    assert cancelled.floor > 0.0
    plan_for = StealthProducer.plan_for

    def without_room(self, e, innovation, lam):
        plan_for(self, e)
        self._innovation = innovation
        self.budgets = (StageBudget("chi-square", lam, "a test's"),)

    with mock.patch.object(
        StealthProducer, "plan_for", lambda s, e: without_room(s, e, cancelled, cancelled.floor / 2)
    ):
        u_p, intensity = producer.act(observation, 3)
    np.testing.assert_array_equal(intensity, [1.0, 1.0, 1.0])
    x = est.istate + est.action  # the filter's prediction, by hand
    P = est.belief.cov + receiver.process_noise**2 * np.eye(2)
    h = 1e-6 * (1 + np.abs(x).max())
    H = np.column_stack(
        [(_z_of(sensor, x + h * e) - _z_of(sensor, x - h * e)) / (2 * h) for e in np.eye(2)]
    )
    S = H @ P @ H.T + sensor.noise.sigma_db**2 * np.eye(3)
    K = P @ H.T @ np.linalg.inv(S)
    np.testing.assert_allclose(u_p, est.action + K @ nu_h, rtol=1e-6)

    with (
        mock.patch.object(StealthProducer, "plan_for", lambda s, e: without_room(s, e, inn, 0.0)),
        pytest.raises(InfeasibleError) as caught,
    ):
        producer.act(observation, 3)
    stated = re.search(r"honest reading would have non-centrality ([0-9.e+-]+)", str(caught.value))
    honest = _dense_noncentrality(inn.T, nu_h + inn.bias)
    assert float(stated.group(1)) == pytest.approx(honest, rel=5e-3)


def test_against_a_residual_test_the_reading_is_a_point_between_the_centre_and_the_plan():
    """The readings of a point against a ``residual`` detector, where the budget's ellipse is
    centred away from 0 (its innovation's bias moved by 4 of its radii): the prediction's
    own reading is outside it, which was refused ("even the prediction's own reading has
    non-centrality ..."), although the centre's point is inside. For a shift 1.5 radii out of
    it the reading is now a real point's (found here on the segment from the centre's point
    to the shift's, by the paper's law written here) with its non-centrality (dense T)
    within lambda_max."""
    d = stealth_at(0.5)
    d["detectors"] = [
        {"kind": "residual", "false_alarm": ALPHA},
        {"kind": "chi-square", "false_alarm": ALPHA},
    ]
    producer, _, est = _producer_at(d, 3)
    from illusion.producers.stealth import PlannedInnovation

    sensor, pred, inn = producer.receiver.sensor, producer._prediction, producer._innovation
    lam = producer._lambda_max()
    room = lam - inn.floor
    R_inv = np.linalg.inv(inn.factor)
    offset = 4.0 * math.sqrt(room) * (R_inv @ np.array([0.6, 0.8]))
    moved = PlannedInnovation.of(pred, inn.T, inn.bias - pred.shift_map() @ offset)
    np.testing.assert_allclose(moved.centre, inn.centre + offset, rtol=1e-9, atol=1e-12)
    producer._innovation = moved
    assert _dense_noncentrality(inn.T, moved.bias) > lam  # the prediction's own reading
    delta = moved.centre + 1.5 * math.sqrt(room) * (R_inv @ np.array([0.0, 1.0]))
    producer._shift = delta
    intensity = producer.intensities(pred.mean + delta, est)
    where = est.position + est.action
    d2 = ((sensor.towers - where) ** 2).sum(axis=1)
    reading = 10 * np.log10(intensity / (1.0 + d2))
    assert _dense_noncentrality(inn.T, reading - pred.z + moved.bias) <= lam * (1 + 1e-9)
    M = pred.shift_metric()
    a, b = (pred.mean + pred.cov @ M @ v for v in (moved.centre, delta))
    fit = minimize_scalar(
        lambda t: float(np.sum((_z_of(sensor, a + t * (b - a)) - reading) ** 2)),
        bounds=(0.0, 1.0),
        method="bounded",
        options={"xatol": 1e-13},
    )
    miss = np.abs(_z_of(sensor, a + fit.x * (b - a)) - reading).max()
    assert miss < 1e-9 * np.abs(reading).max() and 0.0 < fit.x < 1.0
