"""The Gaussian estimators under noise: the ML fix, its Jacobian, the Cramer-Rao bound, the
extended Kalman filter (against its information form), its chi-square consistency on honest
runs, the producer's minimal-chi-square reading, the paper's receivers under noise, and the
edge cases (each answer right, or an explicit reason).

Every expected value is computed here another way: scipy's least_squares on the same weighted
residuals, central finite differences, the Fisher information written out by hand from the
law and the noise, the information-form update, a Lagrange closed form and scipy's SLSQP.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from scipy import optimize, stats

from illusion import load_scenario
from illusion.config.scenario import scenario_from_dict
from illusion.errors import InputError
from illusion.istate import Empty
from illusion.loop import simulate
from illusion.receivers.estimation import linearise, ml_fix, ml_fix_batch
from illusion.receivers.kalman import KalmanBelief, KalmanReceiver, LeastSquaresReceiver
from illusion.world.laws import CALIBRATED, FREE_SPACE, LogDistanceLaw
from illusion.world.noise import NO_NOISE, AdditiveGaussian, BoundedRelative, LogNormal
from illusion.world.sensing import CalibratedSensor

LN10 = math.log(10.0)
PAPER_TOWERS = np.array([[-5.0, -5.0], [50.0, 10.0], [20.0, 60.0]])
FIVE_TOWERS = np.array([[-5.0, -5.0], [50.0, 10.0], [20.0, 60.0], [60.0, 60.0], [-10.0, 40.0]])


# --- independent formulas (by hand, from the law and the noise) ---------------------------


def law_by_hand(law, s, d2):
    """``r`` of the law, written out."""
    if law.name == "calibrated":
        return s / (1.0 + d2)
    if law.name == "free-space":
        return s / d2
    n, d0 = law.exponent, law.reference_distance
    r_db = 10 * np.log10(s) - 10 * n * np.log10(np.maximum(np.sqrt(d2), d0) / d0)
    return 10.0 ** (r_db / 10.0)


def gradient_by_hand(law, noise, s, towers, x):
    """``dz_i/dx`` (``(n, 2)``) written out: ``z = 10 log10 r`` for log-normal noise, ``r``
    otherwise."""
    diff = x - towers
    d2 = (diff**2).sum(axis=1)
    if noise.kind == "log-normal":  # d(10 log10 r)/dx = (10 / ln 10) d(ln r)/dx
        if law.name == "calibrated":
            g = -(10.0 / LN10) * 2.0 / (1.0 + d2)
        elif law.name == "free-space":
            g = -(10.0 / LN10) * 2.0 / d2
        else:
            g = np.where(d2 > law.reference_distance**2, -(10.0 / LN10) * law.exponent / d2, 0)
        return g[:, None] * diff
    r = law_by_hand(law, s, d2)
    if law.name == "calibrated":
        g = -2.0 * r / (1.0 + d2)
    elif law.name == "free-space":
        g = -2.0 * r / d2
    else:
        g = np.where(d2 > law.reference_distance**2, -law.exponent * r / d2, 0.0)
    return g[:, None] * diff


def fisher_by_hand(law, noise, s, towers, x):
    """``J = sum_i grad z_i grad z_i^T / sigma_i^2`` for Gaussian noise in the measurement
    space (log-normal: ``sigma_db``; additive: ``sigma``)."""
    G = gradient_by_hand(law, noise, s, towers, x)
    sigma = noise.sigma_db if noise.kind == "log-normal" else noise.sigma
    return G.T @ G / sigma**2


def weighted_residuals(sensor, y):
    """``e(x) = (g(y) - g(r(x))) / std(r(x))`` written from the law and noise (for scipy)."""
    noise, law = sensor.noise, sensor.law
    to_z = (lambda r: 10 * np.log10(r)) if noise.kind == "log-normal" else (lambda r: r)
    z = to_z(y)

    def e(x):
        d2 = ((sensor.towers - x) ** 2).sum(axis=1)
        r = law_by_hand(law, sensor.calibration, d2)
        sigma = noise.sigma_db if noise.kind == "log-normal" else noise.sigma
        return (z - to_z(r)) / sigma

    return e


def scipy_best(sensor, y, starts):
    """The lowest weighted sum of squares scipy's least_squares reaches from ``starts``."""
    e = weighted_residuals(sensor, y)
    best = None
    for x0 in starts:
        with np.errstate(all="ignore"):
            sol = optimize.least_squares(e, x0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
        cost = float(sol.fun @ sol.fun)
        if np.isfinite(cost) and (best is None or cost < best[0]):
            best = (cost, sol.x, sol.jac)
    return best


# --- random scenes ------------------------------------------------------------------------


def random_scene(rng, trial):
    """Towers in general position (3..8, pairwise apart), a scale 1e-3..1e3, one of the three
    laws, a point near or far, log-normal or additive Gaussian noise."""
    n = int(rng.integers(3, 9))
    scale = 10.0 ** rng.uniform(-3, 3)
    while True:
        towers = rng.uniform(-1, 1, (n, 2)) * scale
        gaps = np.linalg.norm(towers[:, None] - towers[None], axis=2) + np.eye(n) * scale
        if gaps.min() > 0.3 * scale:
            break
    cal = 10.0 ** rng.uniform(-2, 2, n)
    law = (CALIBRATED, FREE_SPACE, LogDistanceLaw(rng.uniform(1.5, 4), 0.05 * scale))[trial % 3]
    x = rng.uniform(-1, 1, 2) * scale * rng.choice([0.5, 1.0, 3.0])
    r = law.intensity(cal, ((towers - x) ** 2).sum(axis=1))
    if trial % 2:
        noise = LogNormal(float(rng.uniform(0.1, 3.0)))
    else:
        noise = AdditiveGaussian(float(0.03 * r.min()))
    return CalibratedSensor(towers, cal, law=law, noise=noise), x, r


def test_ml_fix_against_scipy_least_squares_on_random_scenes():
    """The fix's cost is the least scipy reaches from the truth, the fix and the centroid (to
    1e-7 relative); where both find the same minimum the points agree to 1e-4 of the fix's
    standard deviation and the covariances to 1e-4 of the inverse Fisher information there
    (by hand)."""
    rng = np.random.default_rng(11)
    cases = same_minimum = 0
    for trial in range(120):
        sensor, x_true, r = random_scene(rng, trial)
        y = sensor.noise.sample(r, rng)
        fix = ml_fix(sensor, y)
        assert fix.x is not None, (trial, fix.why)
        best = scipy_best(sensor, y, [x_true, fix.x, sensor.towers.mean(axis=0)])
        assert fix.residual <= best[0] * (1 + 1e-7) + 1e-12, (trial, fix.residual, best[0])
        assert fix.residual == pytest.approx(
            float(weighted_residuals(sensor, y)(fix.x) @ weighted_residuals(sensor, y)(fix.x)),
            rel=1e-9,
            abs=1e-15,
        )
        delta = fix.x - best[1]
        if delta @ np.linalg.solve(fix.cov, delta) < 1e-6:
            same_minimum += 1
            info = fisher_by_hand(
                sensor.law, sensor.noise, sensor.calibration, sensor.towers, best[1]
            )
            cov = np.linalg.inv(info)
            np.testing.assert_allclose(fix.cov, cov, rtol=1e-4, atol=1e-9 * abs(cov).max())
        cases += 1
    assert cases == 120 and same_minimum >= 110


def test_ml_fix_under_bounded_noise_minimises_the_intensity_weighted_residuals():
    """Bounded relative noise weighs by ``std = b r(x) / sqrt(3)``, which moves with ``x``:
    the fix minimises ``sum ((y - r(x)) / std(r(x)))^2`` itself (scipy from the truth and
    from the fix finds nothing lower), not a reweighting's fixed point."""
    rng = np.random.default_rng(3)
    for trial in range(40):
        scene, x, r = random_scene(rng, trial)
        sensor = CalibratedSensor(
            scene.towers, scene.calibration, law=scene.law, noise=BoundedRelative(0.1)
        )
        y = sensor.noise.sample(r, rng)
        fix = ml_fix(sensor, y)
        assert fix.x is not None, fix.why

        def e(q, sensor=sensor, y=y):
            rq = law_by_hand(sensor.law, sensor.calibration, ((sensor.towers - q) ** 2).sum(1))
            return (y - rq) / (0.1 * rq / math.sqrt(3.0))

        sols = [
            optimize.least_squares(e, x0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
            for x0 in (x, fix.x)
        ]
        lowest = min(float(sol.fun @ sol.fun) for sol in sols)
        assert fix.residual <= lowest * (1 + 1e-7) + 1e-12
        assert fix.residual == pytest.approx(float(e(fix.x) @ e(fix.x)), rel=1e-9)


@pytest.mark.parametrize("law", [CALIBRATED, FREE_SPACE, LogDistanceLaw(3.0, 0.7)])
@pytest.mark.parametrize(
    "noise", [LogNormal(2.0), AdditiveGaussian(1e-4), BoundedRelative(0.05)], ids=str
)
def test_linearise_jacobian_is_the_finite_difference_of_the_prediction(law, noise):
    rng = np.random.default_rng(3)
    for _ in range(20):
        scale = 10.0 ** rng.uniform(-3, 3)
        towers = PAPER_TOWERS * scale / 60.0
        sensor = CalibratedSensor(towers, 10 ** rng.uniform(-1, 1, 3), law=law, noise=noise)
        x = rng.uniform(-1, 1, 2) * scale * 2
        lin = linearise(sensor, x)
        h = 1e-6 * np.linalg.norm(x - towers, axis=1).min()
        fd = np.column_stack(
            [
                (linearise(sensor, x + h * e).z - linearise(sensor, x - h * e).z) / (2 * h)
                for e in np.eye(2)
            ]
        )
        # Central differences: truncation O(h^2) plus round-off ~ eps |z| / h.
        roundoff = 10 * np.finfo(float).eps * np.abs(lin.z).max() / h
        np.testing.assert_allclose(lin.H, fd, rtol=1e-6, atol=1e-9 * abs(fd).max() + roundoff)
        np.testing.assert_allclose(
            lin.r, law_by_hand(law, sensor.calibration, ((x - towers) ** 2).sum(1)), rtol=1e-12
        )
        if noise.kind != "bounded":
            np.testing.assert_allclose(
                lin.H, gradient_by_hand(law, noise, sensor.calibration, towers, x), rtol=1e-9
            )


DRAWS = 3000
CRB_POINTS = [np.array([20.0, 30.0]), np.array([10.0, 10.0]), np.array([35.0, 25.0])]


@pytest.mark.parametrize(
    ("law", "noise"),
    [
        (CALIBRATED, LogNormal(1.0)),
        (FREE_SPACE, LogNormal(1.0)),
        (LogDistanceLaw(3.0, 1.0), LogNormal(1.0)),
        (CALIBRATED, AdditiveGaussian(2e-5)),
        (LogDistanceLaw(2.5, 1.0), AdditiveGaussian(3e-6)),
    ],
    ids=lambda v: getattr(v, "name", None) or str(v),
)
def test_least_squares_rmse_reaches_the_cramer_rao_bound(law, noise, capsys):
    """3,000 seeded draws per point (five towers, where the bound is meaningful): the fixes'
    RMSE within 15 % of sqrt(trace(J^-1)), J written out by hand from the law and the noise.
    The batch fixes are ml_fix's own (checked on 25 draws a point)."""
    sensor = CalibratedSensor(FIVE_TOWERS, np.ones(5), law=law, noise=noise)
    rng = np.random.default_rng(2024)
    ratios = []
    for x in CRB_POINTS:
        r = law_by_hand(law, np.ones(5), ((FIVE_TOWERS - x) ** 2).sum(axis=1))
        Y = noise.sample(np.tile(r, (DRAWS, 1)), rng)
        X, cost, ok = ml_fix_batch(sensor, Y, x)
        assert ok.all()
        for k in range(
            0, DRAWS, DRAWS // 25
        ):  # the batch is ml_fix's iteration: same fix, same cost
            fix = ml_fix(sensor, Y[k])
            assert fix.residual <= cost[k] * (1 + 1e-9) + 1e-12
            if fix.residual >= cost[k] * (1 - 1e-9) - 1e-12:
                np.testing.assert_allclose(fix.x, X[k], atol=1e-4 * math.sqrt(np.trace(fix.cov)))
        rmse = math.sqrt(np.mean(((X - x) ** 2).sum(axis=1)))
        crb = math.sqrt(
            np.trace(np.linalg.inv(fisher_by_hand(law, noise, np.ones(5), FIVE_TOWERS, x)))
        )
        ratios.append(rmse / crb)
    with capsys.disabled():
        print(
            f"\nRMSE / CRB {law.name} {noise.describe()}: " + ", ".join(f"{q:.3f}" for q in ratios)
        )
    assert all(0.85 <= q <= 1.15 for q in ratios), ratios


def test_ml_fix_itself_reaches_the_cramer_rao_bound():
    """The receiver's own fix (its global search included), 800 draws at one point: RMSE
    within 15 % of the bound written out by hand."""
    noise = LogNormal(1.0)
    sensor = CalibratedSensor(FIVE_TOWERS, np.ones(5), noise=noise)
    x = CRB_POINTS[0]
    rng = np.random.default_rng(99)
    r = law_by_hand(CALIBRATED, np.ones(5), ((FIVE_TOWERS - x) ** 2).sum(axis=1))
    fixes = [ml_fix(sensor, noise.sample(r, rng)) for _ in range(800)]
    assert all(f.x is not None for f in fixes)
    rmse = math.sqrt(np.mean([((f.x - x) ** 2).sum() for f in fixes]))
    info = fisher_by_hand(CALIBRATED, noise, np.ones(5), FIVE_TOWERS, x)
    assert 0.85 <= rmse / math.sqrt(np.trace(np.linalg.inv(info))) <= 1.15


# --- the Kalman filter ---------------------------------------------------------------------


def random_filter_case(rng, trial):
    n = int(rng.integers(3, 9))
    scale = 10.0 ** rng.uniform(-2, 3)
    while True:
        towers = rng.uniform(-1, 1, (n, 2)) * scale
        gaps = np.linalg.norm(towers[:, None] - towers[None], axis=2) + np.eye(n) * scale
        if gaps.min() > 0.3 * scale:
            break
    law = (CALIBRATED, FREE_SPACE, LogDistanceLaw(rng.uniform(1.5, 4), 0.01 * scale))[trial % 3]
    cal = 10.0 ** rng.uniform(-1, 1, n)
    noise = LogNormal(float(rng.uniform(0.2, 4))) if trial % 2 else AdditiveGaussian(1.0)
    mean = rng.uniform(-1, 1, 2) * scale
    r_mean = law.intensity(cal, ((towers - mean) ** 2).sum(axis=1))
    if noise.kind == "gaussian":
        noise = AdditiveGaussian(float(0.05 * r_mean.min()))
    sensor = CalibratedSensor(towers, cal, law=law, noise=noise)
    A = rng.normal(size=(2, 2)) * scale * 0.05
    cov = A @ A.T + 1e-4 * scale**2 * np.eye(2)
    q = float(0.01 * scale * rng.uniform(0.1, 1))
    rx = KalmanReceiver(sensor, 0.3, np.zeros(2), process_noise=q)
    action = rng.normal(size=2) * 0.02 * scale
    return rx, KalmanBelief(mean, cov, 0.01), action


def test_ekf_update_equals_the_information_form():
    """``P+^-1 = P-^-1 + H^T R^-1 H``, ``x+ = x- + P+ H^T R^-1 nu`` (H by hand), and the
    innovation and its covariance ``H P- H^T + R``, on 200 random cases."""
    rng = np.random.default_rng(5)
    for trial in range(200):
        rx, belief, u = random_filter_case(rng, trial)
        sensor = rx.sensor
        truth = belief.mean + u + rng.normal(size=2) * np.sqrt(np.diag(belief.cov))
        y = sensor.noise.sample(sensor.h(truth), rng)
        if sensor.noise.kind == "log-normal":
            z = 10 * np.log10(y)
        else:
            z = y
        post = rx.itf(belief, u, y)
        assert isinstance(post, KalmanBelief), getattr(post, "why", post)
        x_minus = belief.mean + u
        P_minus = belief.cov + rx.process_noise**2 * np.eye(2)
        H = gradient_by_hand(sensor.law, sensor.noise, sensor.calibration, sensor.towers, x_minus)
        d2 = ((sensor.towers - x_minus) ** 2).sum(axis=1)
        r = law_by_hand(sensor.law, sensor.calibration, d2)
        h = 10 * np.log10(r) if sensor.noise.kind == "log-normal" else r
        R_inv = np.diag(1.0 / sensor.noise.std(r) ** 2)
        info = np.linalg.inv(P_minus) + H.T @ R_inv @ H
        P_plus = np.linalg.inv(info)
        nu = z - h
        x_plus = x_minus + P_plus @ H.T @ R_inv @ nu
        np.testing.assert_allclose(post.cov, P_plus, rtol=1e-7, atol=1e-10 * abs(P_plus).max())
        spread = math.sqrt(np.trace(P_plus))
        np.testing.assert_allclose(post.mean, x_plus, rtol=1e-12, atol=1e-7 * spread)
        np.testing.assert_allclose(post.innovation, nu, rtol=1e-9, atol=1e-12 * abs(nu).max())
        S = H @ P_minus @ H.T + np.linalg.inv(R_inv)
        np.testing.assert_allclose(post.innovation_cov, S, rtol=1e-9)
        assert post.nis == pytest.approx(nu @ np.linalg.solve(S, nu), rel=1e-8)


def test_joseph_form_keeps_the_covariance_spd_over_a_long_stiff_run():
    """A vague prior (1e8) met by readings 1e-3 dB precise, 2,000 updates: the covariance
    stays symmetric positive definite, and every update equals the information form's
    (``P+ = (P-^-1 + H^T R^-1 H)^-1``, H by hand) to 1e-6."""
    sensor = CalibratedSensor(PAPER_TOWERS, np.ones(3), noise=LogNormal(1e-3))
    q = 1e-6
    rx = KalmanReceiver(sensor, 0.3, np.zeros(2), process_noise=q)
    rng = np.random.default_rng(9)
    x = np.array([20.0, 30.0])
    belief = KalmanBelief(x + 1.0, 1e8 * np.eye(2), 0.01)
    for _ in range(2000):
        y = sensor.noise.sample(sensor.h(x), rng)
        prev = belief
        belief = rx.itf(belief, np.zeros(2), y)
        assert np.array_equal(belief.cov, belief.cov.T)
        assert np.linalg.eigvalsh(belief.cov).min() > 0
        H = gradient_by_hand(CALIBRATED, sensor.noise, np.ones(3), PAPER_TOWERS, prev.mean)
        info = np.linalg.inv(prev.cov + q**2 * np.eye(2)) + H.T @ H / 1e-6
        np.testing.assert_allclose(belief.cov, np.linalg.inv(info), rtol=1e-6)


def honest_matched(stages: int, seed: int = 0) -> dict:
    """The paper's towers, a Kalman receiver and honest towers; the world's motion noise is
    the filter's process noise (matched), log-normal 1 dB. A tolerance of 1e-9 is never met
    (the estimate jitters by ~0.1 about the goal), so every run uses its whole budget."""
    d = load_scenario("paper-lqr").applied_dict()
    d["world"]["noise"] = {"kind": "log-normal", "sigma_db": 1.0}
    d["world"]["motion_noise"] = 0.1
    d["receiver"].update(model="kalman", process_noise=0.1)
    d["producer"] = {"policy": "none", "goal": [0.0, 0.0]}
    d["run"].update(tolerance=1e-9, max_stages=stages, seed=seed)
    return d


def test_matched_kalman_chi_square_alarm_rate_is_alpha_over_20000_stages(capsys):
    """NIS computed here from each stage's innovation and S against chi2.ppf(0.99, 3): the
    per-stage alarm rate is within the 99.9 % binomial interval of alpha = 0.01 over
    20,000 stages of one honest, matched run, and the run takes seconds."""
    scenario = scenario_from_dict(honest_matched(20_000))
    t0 = time.perf_counter()
    run = simulate(scenario)
    elapsed = time.perf_counter() - t0
    assert run.stages == 20_000 and run.outcome == "budget"
    beliefs = [v for v in run.istate_values if v.innovation is not None]
    assert len(beliefs) == 20_000
    nis = np.array(
        [b.innovation @ np.linalg.solve(b.innovation_cov, b.innovation) for b in beliefs]
    )
    threshold = stats.chi2.ppf(0.99, 3)
    alarms = int((nis > threshold).sum())
    low, high = stats.binom.interval(0.999, len(nis), 0.01)
    with capsys.disabled():
        print(
            f"\nmatched Kalman: {alarms} alarms in {len(nis)} stages "
            f"(rate {alarms / len(nis):.4f}, "
            f"99.9% binomial interval [{low:.0f}, {high:.0f}]); mean NIS {nis.mean():.3f} (3 "
            f"expected); {elapsed:.2f} s, {1e6 * elapsed / run.stages:.0f} us per stage"
        )
    assert low <= alarms <= high
    assert abs(nis.mean() - 3.0) < 4 * math.sqrt(6.0 / len(nis))  # chi2_3: var 6
    assert elapsed < 60.0


def test_intensity_for_lands_the_posterior_mean_on_the_target_with_the_least_nis():
    """Noise-free world, a Kalman receiver modelling 1 dB: after the producer's reading the
    posterior mean is the target (to round-off) and its NIS is ``delta^T M delta``, the least
    ``nu^T S^-1 nu`` with ``K nu = delta`` (Lagrange by hand, and scipy's SLSQP)."""
    rng = np.random.default_rng(17)
    for trial in range(60):
        rx, belief, u = random_filter_case(rng, trial)
        if rx.sensor.noise.kind != "log-normal":
            continue
        sensor = rx.sensor
        position = belief.mean + u + rng.normal(size=2) * np.sqrt(np.diag(belief.cov))
        pred = rx.prediction(belief.mean, belief.cov, u)
        target = pred.mean + rng.normal(size=2) * 0.3 * np.sqrt(np.diag(pred.cov))
        s = rx.intensity_for(target, position, belief, u)
        y = sensor.law.intensity(s, ((sensor.towers - position) ** 2).sum(axis=1))
        post = rx.itf(belief, u, y)
        spread = math.sqrt(np.trace(pred.cov))
        np.testing.assert_allclose(
            post.mean, target, rtol=0, atol=1e-8 * spread + 1e-12 * abs(target).max()
        )
        delta = target - pred.mean
        K, S = pred.K, pred.S
        lagrange = delta @ np.linalg.solve(K @ S @ K.T, delta)
        assert post.nis == pytest.approx(lagrange, rel=1e-6)
        assert post.nis == pytest.approx(delta @ pred.shift_metric() @ delta, rel=1e-6)
        if trial < 12:  # and by a general-purpose constrained minimiser
            L = np.linalg.cholesky(S)
            res = optimize.minimize(
                lambda v: v @ v,
                np.linalg.lstsq(K @ L, delta, rcond=None)[0],
                constraints=[
                    {"type": "eq", "fun": lambda v, A=K @ L, b=delta, c=spread: (A @ v - b) / c}
                ],
                method="SLSQP",
                options={"ftol": 1e-14, "maxiter": 500},
            )
            assert res.success
            assert lagrange == pytest.approx(res.fun, rel=1e-4)


def test_a_kalman_scenario_under_an_omniscient_producer_is_led_exactly():
    """Through the loop: noise-free world, Kalman receiver modelling noise, the paper's LQR
    producer: every posterior mean is the producer's planned I-state (the calibrated run's
    own plan iota_{k+1} = iota_k + u^p_k)."""
    d = load_scenario("paper-lqr").applied_dict()
    d["receiver"].update(
        model="kalman", noise={"kind": "log-normal", "sigma_db": 1.0}, process_noise=0.1
    )
    d["run"]["max_stages"] = 40
    run = simulate(scenario_from_dict(d))
    means = run.istates
    planned = means[:-1] + run.actions[: len(means) - 1]
    np.testing.assert_allclose(means[1:], planned, rtol=1e-9, atol=1e-9)


# --- the paper's receivers under noise -----------------------------------------------------


@pytest.mark.parametrize("model", ["simple", "advanced", "motion-aware"])
@pytest.mark.parametrize(
    "noise",
    [
        {"kind": "log-normal", "sigma_db": 1.0},
        {"kind": "gaussian", "sigma": 1e-5},
        {"kind": "bounded", "bound": 0.01},
    ],
    ids=lambda n: n["kind"],
)
def test_the_papers_receivers_under_noise_say_their_circles_do_not_meet(model, noise):
    d = load_scenario("paper-mpc-motion-aware").applied_dict()
    d["receiver"]["model"] = model
    if model == "simple":
        d["receiver"].pop("disturbance", None)
    d["world"]["noise"] = noise
    run = simulate(scenario_from_dict(d))
    assert run.outcome == "implausible"
    assert run.stages == 0
    assert "do not meet" in run.reason or "exceeds its calibration" in run.reason, run.reason


# --- edge cases ----------------------------------------------------------------------------


def test_ml_fix_uses_non_positive_readings_under_additive_noise():
    """A linear-space reading at or below zero is a valid Gaussian reading: the fix uses it
    (its cost the least scipy finds); under log-normal noise it is refused with the reason."""
    rng = np.random.default_rng(21)
    sensor = CalibratedSensor(PAPER_TOWERS, np.ones(3), noise=AdditiveGaussian(2e-4))
    x = np.array([20.0, 30.0])
    used = 0
    for _ in range(40):
        y = sensor.noise.sample(sensor.h(x), rng)
        y[int(rng.integers(3))] = -abs(rng.normal()) * 3e-4
        fix = ml_fix(sensor, y)
        assert fix.x is not None, fix.why
        best = scipy_best(sensor, y, [x, fix.x])
        assert fix.residual <= best[0] * (1 + 1e-7) + 1e-12
        used += 1
    assert used == 40
    lognormal = CalibratedSensor(PAPER_TOWERS, np.ones(3), noise=LogNormal(1.0))
    fix = ml_fix(lognormal, np.array([1e-3, -1e-4, 1e-3]))
    assert fix.x is None and "r^(2)" in fix.why and "not positive" in fix.why
    rx = KalmanReceiver(lognormal, 0.3, np.zeros(2), process_noise=0.1)
    out = rx.itf(KalmanBelief(x, np.eye(2), 0.01), np.zeros(2), np.array([1e-3, 0.0, 1e-3]))
    assert isinstance(out, Empty) and "r^(2)" in out.why and "not positive" in out.why


@pytest.mark.parametrize("law", [CALIBRATED, FREE_SPACE, LogDistanceLaw(2.0, 1.0)])
def test_ml_fix_at_a_tower(law):
    """At a tower: free space reads an infinite intensity (refused, said so); the calibrated
    law locates it (scipy agrees); log-distance is flat within d0 of it, the fix is anywhere
    the others allow within d0 (cost as low as scipy's) or an explicit reason."""
    sensor = CalibratedSensor(PAPER_TOWERS, np.ones(3), law=law, noise=LogNormal(0.5))
    rng = np.random.default_rng(4)
    with np.errstate(divide="ignore"):
        r = law.intensity(np.ones(3), ((PAPER_TOWERS - PAPER_TOWERS[0]) ** 2).sum(axis=1))
    y = LogNormal(0.5).sample(r, rng)
    fix = ml_fix(sensor, y)
    if law is FREE_SPACE:
        assert fix.x is None and "not finite" in fix.why
        return
    assert fix.x is not None, fix.why
    best = scipy_best(sensor, y, [PAPER_TOWERS[0] + 0.01, fix.x])
    assert fix.residual <= best[0] * (1 + 1e-7) + 1e-12
    if law is CALIBRATED:
        assert np.linalg.norm(fix.x - PAPER_TOWERS[0]) < 5 * math.sqrt(np.trace(fix.cov))


def test_far_scenes_translate_and_far_points_answer_or_say_why():
    """A scene moved 1e6 away gives the same fix moved (translation invariance, to 1e-6 of
    its spread); a point 1e6 from towers 50 apart either has a fix at least as good as
    scipy's or says why (the information is singular there)."""
    rng = np.random.default_rng(8)
    offset = np.array([1e6, -1e6])
    for law in (CALIBRATED, FREE_SPACE, LogDistanceLaw(3.0, 1.0)):
        near = CalibratedSensor(PAPER_TOWERS, np.ones(3), law=law, noise=LogNormal(0.5))
        moved = CalibratedSensor(PAPER_TOWERS + offset, np.ones(3), law=law, noise=LogNormal(0.5))
        x = np.array([20.0, 30.0])
        y = near.noise.sample(near.h(x), rng)
        a, b = ml_fix(near, y), ml_fix(moved, y)
        assert a.x is not None and b.x is not None
        np.testing.assert_allclose(b.x - offset, a.x, atol=1e-6 * math.sqrt(np.trace(a.cov)) + 1e-9)
        far_x = np.array([1e6, 0.0])
        y = near.noise.sample(near.h(far_x), rng)
        fix = ml_fix(near, y)
        if fix.x is None:
            assert "not determined" in fix.why or "did not converge" in fix.why
        else:
            best = scipy_best(near, y, [far_x, fix.x])
            assert fix.residual <= best[0] * (1 + 1e-6) + 1e-9
            assert np.all(np.isfinite(fix.cov)) and np.linalg.eigvalsh(fix.cov).min() > 0


@pytest.mark.parametrize("sigma_db", [1e-6, 1e-2, 30.0, 100.0])
def test_tiny_and_huge_sigma(sigma_db):
    """Tiny sigma: the fix is the truth to its own spread (CRB-sized); huge sigma: an answer
    as good as scipy's or an explicit reason."""
    rng = np.random.default_rng(12)
    sensor = CalibratedSensor(FIVE_TOWERS, np.ones(5), noise=LogNormal(sigma_db))
    x = np.array([20.0, 30.0])
    for _ in range(5):
        y = sensor.noise.sample(sensor.h(x), rng)
        fix = ml_fix(sensor, y)
        if fix.x is None:
            assert sigma_db > 10 and fix.why
            continue
        best = scipy_best(sensor, y, [x, fix.x])
        assert fix.residual <= best[0] * (1 + 1e-7) + 1e-12
        if sigma_db < 1:
            crb = math.sqrt(
                np.trace(
                    np.linalg.inv(
                        fisher_by_hand(CALIBRATED, sensor.noise, np.ones(5), FIVE_TOWERS, x)
                    )
                )
            )
            assert np.linalg.norm(fix.x - x) < 6 * crb
            assert math.sqrt(np.trace(fix.cov)) == pytest.approx(crb, rel=1e-3 + 5 * sigma_db / 10)


def test_ml_fix_says_why_it_cannot_fix():
    x = np.array([20.0, 30.0])
    exact = CalibratedSensor(PAPER_TOWERS, np.ones(3))
    assert "no noise" in ml_fix(exact, exact.h(x)).why
    noisy = CalibratedSensor(PAPER_TOWERS, np.ones(3), noise=LogNormal(1.0))
    assert "expected 3" in ml_fix(noisy, np.ones(4)).why
    assert "not finite" in ml_fix(noisy, np.array([1.0, np.nan, 1.0])).why
    assert "start" in ml_fix(noisy, noisy.h(x), start=np.array([np.inf, 0.0])).why
    assert "start" in ml_fix(noisy, noisy.h(x), start=np.zeros(3)).why
    # Every tower flat: a log-distance law whose d0 holds the whole scene locates nothing.
    flat = CalibratedSensor(
        PAPER_TOWERS, np.ones(3), law=LogDistanceLaw(2.0, 1e3), noise=LogNormal(1.0)
    )
    fix = ml_fix(flat, np.ones(3))
    assert fix.x is None and "not determined" in fix.why
    with pytest.raises(InputError, match="noise model"):
        LeastSquaresReceiver(exact, 0.3, np.zeros(2))
    with pytest.raises(InputError, match="noise model"):
        KalmanReceiver(
            CalibratedSensor(PAPER_TOWERS, np.ones(3), noise=NO_NOISE),
            0.3,
            np.zeros(2),
            process_noise=0.1,
        )


# --- the readings' change over the robot's motion noise (estimation.reading_change) --------


def _psi_derivatives_by_hand(law, noise, s, d2):
    """``psi'(q)`` and ``psi''(q)`` of ``psi(q) = g(s phi(q))`` in closed form, for the
    calibrated law (``phi = 1 / (1 + q)``) and the log-distance law beyond ``d0`` (``phi =
    (q / d0^2)^(-n/2)``), in dB (log-normal) or linear (Gaussian)."""
    if law.name == "calibrated":
        if noise.kind == "log-normal":  # psi = 10 log10 s - 10 log10(1 + q)
            return -10.0 / LN10 / (1.0 + d2), 10.0 / LN10 / (1.0 + d2) ** 2
        return -s / (1.0 + d2) ** 2, 2.0 * s / (1.0 + d2) ** 3
    n = law.exponent  # log-normal only: psi = 10 log10 s - 5 n log10(q / d0^2)
    return -5.0 * n / LN10 / d2, 5.0 * n / LN10 / d2**2


def _change_by_hand(law, noise, towers, x, W):
    """``(J, bias, Cov)`` of ``m(x + w) - m(x)`` to second order, from the closed-form
    derivatives: ``J_i = 2 psi' delta``, ``A_i = 4 psi'' delta delta^T + 2 psi' I``,
    ``bias_i = tr(A_i W) / 2``, ``Cov_ij = tr(A_i W A_j W) / 2``."""
    diff = x - towers
    d2 = (diff**2).sum(axis=1)
    s = np.ones(len(towers))
    p1, p2 = _psi_derivatives_by_hand(law, noise, s, d2)
    A = [4 * p2[i] * np.outer(diff[i], diff[i]) + 2 * p1[i] * np.eye(2) for i in range(len(d2))]
    bias = np.array([0.5 * np.trace(a @ W) for a in A])
    cov = np.array([[0.5 * np.trace(a @ W @ b @ W) for b in A] for a in A])
    return (2 * p1)[:, None] * diff, bias, cov


@pytest.mark.parametrize("noise", [LogNormal(0.5), AdditiveGaussian(1e-3)])
@pytest.mark.parametrize("away", [0.0, 1e-9, 1e-5, 3e-3, 1.0])
def test_the_reading_change_on_and_next_to_a_tower_is_the_closed_form(noise, away):
    """Issue 19 review: with the robot on a tower the central difference's step ``1e-4 d^2``
    was 0 (NaN, and the stealth producer's "robot at a tower?"), though the paper's law is
    smooth there. Its second derivative now comes from a step relative to the law's own
    scale ``1 + d^2`` (one-sided below ``d^2 = h``): the moments equal the closed form to
    1e-6 on the tower, next to it (1e-9 to 3e-3 m: one-sided) and a metre away (central)."""
    from illusion.receivers.estimation import reading_change

    x = PAPER_TOWERS[1] + away * np.array([0.6, 0.8])
    W = np.array([[0.04, 0.01], [0.01, 0.09]])
    d2 = ((PAPER_TOWERS - x) ** 2).sum(axis=1)
    r = 1.0 / (1.0 + d2)
    change = reading_change(CALIBRATED, noise, PAPER_TOWERS, x, r, W)
    J, bias, cov = _change_by_hand(CALIBRATED, noise, PAPER_TOWERS, x, W)
    np.testing.assert_allclose(change.J, J, rtol=1e-9, atol=1e-12 * abs(J).max())
    np.testing.assert_allclose(change.bias, bias, rtol=1e-6)
    Q = change.curvature
    np.testing.assert_allclose(Q @ Q.T, cov, rtol=1e-6, atol=1e-9 * abs(cov).max())


def test_the_reading_change_on_a_tower_of_the_other_laws():
    """On a tower of the log-distance law (flat within ``d0``) the reading does not change
    to second order (all moments 0, finite); on a free-space tower the reading itself is
    infinite and the moments are not finite (the caller says so); a metre away from a
    log-distance tower (beyond ``d0 = 0.5``) they are the closed form."""
    from illusion.receivers.estimation import reading_change

    W = 0.01 * np.eye(2)
    noise = LogNormal(1.0)
    law = LogDistanceLaw(2.5, 0.5)
    x = PAPER_TOWERS[0].copy()
    d2 = ((PAPER_TOWERS - x) ** 2).sum(axis=1)
    change = reading_change(law, noise, PAPER_TOWERS, x, law.intensity(np.ones(3), d2), W)
    assert change.J[0].tolist() == [0.0, 0.0]
    assert change.bias[0] == 0.0 and np.all(change.curvature[0] == 0.0)
    assert np.all(np.isfinite(change.curvature)) and np.all(np.isfinite(change.bias))
    far = reading_change(FREE_SPACE, noise, PAPER_TOWERS, x, np.ones(3), W)
    assert not np.all(np.isfinite(far.curvature[0]))
    x = PAPER_TOWERS[0] + np.array([0.6, 0.8])
    d2 = ((PAPER_TOWERS - x) ** 2).sum(axis=1)
    change = reading_change(law, noise, PAPER_TOWERS, x, law.intensity(np.ones(3), d2), W)
    J, bias, cov = _change_by_hand(law, noise, PAPER_TOWERS, x, W)
    np.testing.assert_allclose(change.J, J, rtol=1e-9)
    # tr(A_i) = 0 for a log law (harmonic): an isotropic W's bias is 0 up to the terms' size
    terms = np.abs(_psi_derivatives_by_hand(law, noise, 1.0, d2)[0]) * np.trace(W)
    assert np.all(np.abs(change.bias - bias) <= 1e-6 * terms)
    Q = change.curvature
    np.testing.assert_allclose(Q @ Q.T, cov, rtol=1e-6, atol=1e-9 * abs(cov).max())
