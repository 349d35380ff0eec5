"""The Kalman receiver's covariance algebra at the edges of float64, and its cost in towers.

Every piece the filter and the producers factor or invert (``S``, ``K``, the posterior
covariance, the NIS, the shift metric ``M = (K S K^T)^-1``, the least-NIS innovation ``N
delta``, the structured covariances ``diag(var) + F F^T``) is checked against the textbook
dense formulas evaluated EXACTLY in rational arithmetic (:class:`fractions.Fraction`) from
the same float inputs, over scales 1e-9 to 1e9 of the prior, the readings' noise and the
geometry, and anisotropy to 1e-6. Where float64 cannot answer, the answer is a
``NumericalError`` with a reason, never ``LinAlgError`` or a wrong number.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest

from illusion.errors import NumericalError
from illusion.receivers.estimation import Linearisation
from illusion.receivers.kalman import DiagPlusLowRank, KalmanBelief, Prediction

# --- exact reference ------------------------------------------------------------------------


def _q(a) -> list:
    """A float array as nested lists of exact fractions."""
    a = np.asarray(a, dtype=float)
    if a.ndim == 1:
        return [Fraction(float(x)) for x in a]
    return [[Fraction(float(x)) for x in row] for row in a]


def _mul(A: list, B: list) -> list:
    return [
        [sum(a * b for a, b in zip(row, col, strict=True)) for col in zip(*B, strict=True)]
        for row in A
    ]


def _T(A: list) -> list:
    return [list(r) for r in zip(*A, strict=True)]


def _inv(A: list) -> list:
    """Gauss-Jordan on exact fractions."""
    n = len(A)
    M = [list(row) + [Fraction(int(i == j)) for j in range(n)] for i, row in enumerate(A)]
    for c in range(n):
        p = next(r for r in range(c, n) if M[r][c] != 0)
        M[c], M[p] = M[p], M[c]
        piv = M[c][c]
        M[c] = [x / piv for x in M[c]]
        for r in range(n):
            if r != c and M[r][c] != 0:
                f = M[r][c]
                M[r] = [x - f * y for x, y in zip(M[r], M[c], strict=True)]
    return [row[n:] for row in M]


def _vec(A: list, v: list) -> list:
    return [sum(a * b for a, b in zip(row, v, strict=True)) for row in A]


def _f(A) -> np.ndarray:
    return (
        np.array([[float(x) for x in row] for row in A])
        if isinstance(A[0], list)
        else (np.array([float(x) for x in A]))
    )


def exact_update(H, P, var, nu, delta) -> dict:
    """The dense EKF formulas, exactly: S, K, P+, NIS, K S K^T, M, N delta."""
    Hq, Pq = _q(H), _q(P)
    n = len(Hq)
    S = _mul(_mul(Hq, Pq), _T(Hq))
    for i, v in enumerate(_q(var)):
        S[i][i] += v
    Si = _inv(S)
    K = _mul(_mul(Pq, _T(Hq)), Si)
    KSK = _mul(_mul(K, S), _T(K))
    Pp = [[Pq[i][j] - KSK[i][j] for j in range(2)] for i in range(2)]
    nuq = _q(nu)
    nis = sum(a * b for a, b in zip(nuq, _vec(Si, nuq), strict=True))
    M = _inv(KSK)
    N = _mul(_mul(Hq, Pq), M)
    return {
        "S": S,
        "K": K,
        "P+": Pp,
        "nis": nis,
        "KSK": KSK,
        "M": M,
        "N delta": _vec(N, _q(delta)),
        "mean shift": _vec(K, nuq),
        "n": n,
    }


def _whitened_error(approx: np.ndarray, exact: list) -> float:
    """``|| E^-1/2 (A - E) E^-1/2 ||_2`` for an exact (2, 2) SPD ``E``: the error in units of
    the matrix itself along each of its directions (entrywise errors would hide a lost small
    eigenvalue). Computed exactly (``E = L D L^T``, ``L`` unit lower triangular) up to the
    final rounding of the whitened entries."""
    e11, e21, e22 = exact[0][0], exact[1][0], exact[1][1]
    l = e21 / e11
    d1, d2 = e11, e22 - l * e21
    A = _q(approx)
    X = [[A[i][j] - exact[i][j] for j in range(2)] for i in range(2)]
    # L^-1 X L^-T with L^-1 = [[1, 0], [-l, 1]]
    Y = [[X[0][0], X[0][1] - l * X[0][0]], [X[1][0] - l * X[0][0], None]]
    Y[1][1] = X[1][1] - l * X[0][1] - l * X[1][0] + l * l * X[0][0]
    d = (d1, d2)
    W = np.array(
        [
            [
                math.copysign(math.sqrt(float(Y[i][j] ** 2 / (d[i] * d[j]))), float(Y[i][j]))
                for j in range(2)
            ]
            for i in range(2)
        ]
    )
    return float(np.linalg.norm(0.5 * (W + W.T), 2))


def _condition(E: list) -> float:
    """``lambda_max / lambda_min`` of an exact SPD (2, 2) matrix."""
    tr, det = E[0][0] + E[1][1], E[0][0] * E[1][1] - E[0][1] * E[1][0]
    return float(tr * tr / det)


def _exact_quad(v, A: list) -> float:
    """``v^T A^-1 v`` exactly for a float ``v`` and an exact SPD ``A``."""
    vq = _q(v)
    return float(sum(x * y for x, y in zip(vq, _vec(_inv(A), vq), strict=True)))


def _case(rng: np.random.Generator):
    """A random linearised filter: towers around the origin (2 to 4 of them), a prior of
    scale 1e-9..1e9 and anisotropy to 1e-6, readings' noise 1e-9..1e9 (relative to the
    Jacobian's scale), the innovation of that prior and noise."""
    n = int(rng.integers(2, 5))
    geometry = 10 ** rng.uniform(-3, 3)
    H = rng.standard_normal((n, 2)) * geometry
    p = 10 ** rng.uniform(-9, 9)
    c = 10 ** rng.uniform(-6, 0)
    th = rng.uniform(0, math.pi)
    Rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    P = p * p * Rot @ np.diag([1.0, c]) @ Rot.T
    P = 0.5 * (P + P.T)
    std = 10 ** rng.uniform(-9, 9, n) * geometry
    var = std * std
    nu = rng.standard_normal(n) * (np.abs(H) @ np.sqrt(np.diag(P)) + std)
    delta = rng.standard_normal(2) * np.sqrt(np.diag(P)) * 0.3
    return H, P, var, nu, delta


def _prediction(H, P, var) -> Prediction:
    lin = Linearisation(np.zeros(len(var)), H, np.sqrt(var), np.ones(len(var)))
    return Prediction.of(np.zeros(2), P, lin)


def _conditioning(H, P, var) -> tuple[float, float]:
    """``(sigma_1 / sigma_2, sigma_1)`` of the whitened ``R^-1/2 H L`` (numpy's SVD): how much
    more the readings inform one direction than the other, and than the prior. The pieces
    along the weaker direction are determined by the float inputs only to about ``eps``
    times the first (for any backward-stable algorithm); the least-NIS innovation, whose
    part outside the range of ``H`` the NIS counts in full, to ``eps`` times the second."""
    s = np.linalg.svd(H @ np.linalg.cholesky(P) / np.sqrt(var)[:, None], compute_uv=False)
    return (float(s[0] / s[1]) if s[1] > 0 else math.inf), float(s[0])


def test_the_update_equals_the_exact_dense_formulas_from_1e_minus_9_to_1e9():
    """150 random filters whose prior, noise and geometry span 1e-9..1e9 (information ratios
    to 1e36): the innovation covariance, the NIS, the posterior covariance (in its own units
    along each direction) and the mean's update agree with the exact rational evaluation to
    1e-8 plus what the rounding of the float inputs moves them by (1e-13 times the
    conditioning of the weaker direction and of the prior's factor; for the NIS, that of the
    innovation); so do ``K S K^T``, ``M`` (through its factor, on both its directions) and
    ``N delta``; or the shift metric says it cannot be computed (one direction informed
    below 1e-12 of the other)."""
    rng = np.random.default_rng(2024)
    refused = 0
    for _ in range(150):
        H, P, var, nu, delta = _case(rng)
        ex = exact_update(H, P, var, nu, delta)
        pred = _prediction(H, P, var)
        cond, info = _conditioning(H, P, var)
        w = np.linalg.eigvalsh(P)
        tol = 1e-8 + 1e-13 * cond * math.sqrt(w[1] / w[0])  # and the prior's own conditioning
        nis = float(KalmanBelief(np.zeros(2), np.eye(2), 0.01, nu, pred.S).nis)
        # the NIS of float readings is determined to eps times |R^-1/2 nu|^2 / NIS (the
        # rounding of nu itself, which the prior's uncertainty explains, moves it that much)
        kappa = float(np.sum(nu * nu / var)) / float(ex["nis"])
        assert nis == pytest.approx(float(ex["nis"]), rel=1e-9 + 1e-14 * kappa)
        np.testing.assert_allclose(np.asarray(pred.S), _f(ex["S"]), rtol=1e-12, atol=0)
        # a dense (2, 2) matrix carries its small eigenvalue only to eps times its condition
        assert _whitened_error(pred.posterior_cov(), ex["P+"]) < tol + 8e-16 * _condition(ex["P+"])
        # the mean's update K nu, in units of the posterior's spread
        shift = pred.K @ nu - _f(ex["mean shift"])
        assert math.sqrt(_exact_quad(shift, ex["P+"])) < (1e-8 + 1e-14 * kappa) * (
            1 + math.sqrt(nis)
        )
        assert _whitened_error(pred.update_cov(), ex["KSK"]) < tol + 8e-16 * _condition(ex["KSK"])
        try:
            B, N = pred.shift_factor(), pred.shift_map()
        except NumericalError as exc:
            assert "cannot be moved" in str(exc)
            assert cond > 0.9e12
            refused += 1
            continue
        assert cond < 1.1e12
        for d in (delta, *np.linalg.eigh(_f(ex["KSK"]))[1].T):  # and M's two directions
            lam = _exact_quad(d, ex["KSK"])  # delta^T M delta, M = (K S K^T)^-1
            assert float(np.sum((B.T @ d) ** 2)) == pytest.approx(lam, rel=tol)
            # N delta: the least-NIS innovation, in the metric it is paid in (S^-1)
            err = N @ d - _f(_vec(_mul(_mul(_q(H), _q(P)), ex["M"]), _q(d)))
            assert math.sqrt(_exact_quad(err, ex["S"])) <= (10 * tol + 1e-14 * info) * math.sqrt(
                lam
            )
    assert refused < 30  # most cases are well posed


def test_diag_plus_low_rank_equals_the_exact_inverse():
    """``v^T C^-1 v`` and ``C^-1 v`` for ``C = diag(var) + F F^T`` with var and F spanning
    1e-9..1e9, against exact rational arithmetic: to 1e-9 (1e-8 for ``C^-1 v``, in the
    metric ``C``) plus what the rounding of ``v`` itself moves them by."""
    rng = np.random.default_rng(7)
    for _ in range(80):
        n, r = int(rng.integers(2, 6)), int(rng.integers(0, 4))
        var = 10 ** rng.uniform(-18, 18, n)
        F = rng.standard_normal((n, r)) * 10 ** rng.uniform(-9, 9, (1, r))
        v = rng.standard_normal(n) * np.sqrt(var + (F * F).sum(axis=1))
        C = DiagPlusLowRank(var, F)
        Cq = _mul(_q(F), _T(_q(F))) if r else [[Fraction(0)] * n for _ in range(n)]
        for i, x in enumerate(_q(var)):
            Cq[i][i] += x
        Ci = _inv(Cq)
        vq = _q(v)
        exact = _vec(Ci, vq)
        quad = sum(a * b for a, b in zip(vq, exact, strict=True))
        kappa = float(np.sum(v * v / var) / quad)  # the rounding of v moves it that much
        assert C.quad(v) == pytest.approx(float(quad), rel=1e-9 + 1e-14 * kappa)
        err = C.solve(v) - _f(exact)
        # the error in the metric C (the one the answer is used in): sqrt(e^T C e)
        e = _q(err)
        size = math.sqrt(float(sum(a * b for a, b in zip(e, _vec(Cq, e), strict=True))))
        # and by the rounding of F, which the metric C weighs by the factor's scale s_1
        s1 = float(np.linalg.norm(F / np.sqrt(var)[:, None], 2)) if r else 0.0
        assert size <= (1e-8 + 1e-14 * (kappa + s1)) * math.sqrt(float(quad))
        np.testing.assert_allclose(np.asarray(C), _f(Cq), rtol=1e-12, atol=0)


def test_a_covariance_that_is_not_positive_definite_is_a_numerical_error():
    H = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    with pytest.raises(NumericalError, match="not positive definite"):
        _prediction(H, np.array([[1.0, 2.0], [2.0, 1.0]]), np.ones(3))
    with pytest.raises(NumericalError, match=r"variance of reading 2 is 0: "):
        DiagPlusLowRank(np.array([1.0, 0.0, 1.0]), H)
    with pytest.raises(NumericalError, match="not finite"):
        _prediction(1e200 * H, 1e200 * np.eye(2), np.array([1.0, 1e-200, 1.0]))


# --- cost in towers (issue 19: 5,000 towers past 24 GB, 2,000 at 4.7 GB) -----------------


def _many_towers(n: int, seed: int = 0):
    from illusion.world.noise import LogNormal
    from illusion.world.sensing import CalibratedSensor

    rng = np.random.default_rng(seed)
    towers = rng.uniform(-10.0, 70.0, (n, 2))  # a box around the scene, general position
    return CalibratedSensor(towers, np.ones(n), noise=LogNormal(0.5))


def _peak_bytes(n: int) -> tuple[int, np.ndarray, np.ndarray]:
    """Peak traced memory of the stage-1 fix and three EKF stages with ``n`` towers."""
    import tracemalloc

    from illusion.receivers.kalman import KalmanReceiver

    sensor = _many_towers(n)
    rx = KalmanReceiver(sensor, 0.1, np.array([30.0, 30.0]), process_noise=0.2)
    rng = np.random.default_rng(1)
    truth = np.array([20.0, 30.0])
    y = sensor.noise.sample(sensor.h(truth), rng)
    tracemalloc.start()
    try:
        belief = rx.itf(None, None, y)
        for _ in range(3):
            belief = rx.itf(belief, np.zeros(2), sensor.noise.sample(sensor.h(truth), rng))
            assert math.isfinite(belief.nis)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    return peak, belief.mean, y


def test_memory_of_a_kalman_receiver_is_linear_in_the_towers():
    """The stage-1 maximum-likelihood fix searched every tower's perceived circle against
    every tower (``O(n^2)``, 4.7 GB at 2,000 towers) and the filter formed ``S`` densely:
    from 300 to 1,200 towers the peak memory of the fix and three EKF stages now grows about
    4 times (quadratic: 16), and stays below 24 MB."""
    small, _, _ = _peak_bytes(300)
    large, mean, _ = _peak_bytes(1200)
    assert large < 6 * small, (small, large)
    assert large < 24e6
    assert np.linalg.norm(mean - [20.0, 30.0]) < 0.5


def test_the_fix_among_many_towers_is_the_least_squares_minimum():
    """With 1,200 towers (only the 8 read nearest give circle starts) the fix is the
    minimiser scipy's least_squares finds from the truth."""
    from scipy.optimize import least_squares

    from illusion.receivers.estimation import ml_fix

    sensor = _many_towers(1200, seed=5)
    truth = np.array([20.0, 30.0])
    y = sensor.noise.sample(sensor.h(truth), np.random.default_rng(2))
    fix = ml_fix(sensor, y)

    def residuals(x):
        d2 = ((sensor.towers - x) ** 2).sum(axis=1)
        return (10 * np.log10(y) - 10 * np.log10(1.0 / (1.0 + d2))) / 0.5

    ref = least_squares(residuals, truth, xtol=1e-14, ftol=1e-14, gtol=1e-14)
    np.testing.assert_allclose(fix.x, ref.x, atol=1e-7)


# --- the stealth producer's covariance pieces -------------------------------------------------


def _psd_exact(A: list) -> bool:
    """Whether an exact symmetric matrix is positive semi-definite (LDL^T on fractions,
    with a zero pivot's column required to be zero)."""
    n = len(A)
    M = [list(row) for row in A]
    for k in range(n):
        p = M[k][k]
        if p < 0:
            return False
        if p == 0:
            if any(M[i][k] != 0 for i in range(k + 1, n)):
                return False
            continue
        for i in range(k + 1, n):
            f = M[i][k] / p
            for j in range(k + 1, n):
                M[i][j] -= f * M[k][j]
    return True


def test_the_inflation_and_the_noncentrality_equal_their_exact_values():
    """``rho = lambda_max(S^-1 T)`` and ``tr(S^-1 T)`` from the factors (never forming
    ``S`` or ``T``) and the producer's non-centrality ``(N delta + b)^T T^-1 (N delta + b)``
    from its QR factor, against exact rational arithmetic: ``rho (1 + 1e-7) S - T`` is
    positive semi-definite and ``rho (1 - 1e-7) S - T`` is not, over 60 random filters
    whose scales span 1e-9..1e9."""
    from illusion.producers.stealth import PlannedInnovation, innovation_inflation

    rng = np.random.default_rng(31)
    for _ in range(60):
        H, P, var, nu, delta = _case(rng)
        n = len(var)
        pred = _prediction(H, P, var)
        if _conditioning(H, P, var)[0] > 1e10:
            continue  # the shift map refuses those (tested above)
        F = rng.standard_normal((n, int(rng.integers(1, 5)))) * np.sqrt(var)[:, None]
        F *= 10 ** rng.uniform(-3, 3)
        T = DiagPlusLowRank(var, F)
        rho, trace = innovation_inflation(pred.S, T)
        ex = exact_update(H, P, var, nu, delta)
        Tq = _mul(_q(F), _T(_q(F)))
        for i, v in enumerate(_q(var)):
            Tq[i][i] += v
        for factor, psd in ((1 + 1e-7, True), (1 - 1e-7, False)):
            r = Fraction(rho * factor)
            D = [[r * ex["S"][i][j] - Tq[i][j] for j in range(n)] for i in range(n)]
            assert _psd_exact(D) is psd, (rho, factor)
        exact_trace = sum(_mul(_inv(ex["S"]), Tq)[i][i] for i in range(n))
        assert trace == pytest.approx(float(exact_trace), rel=1e-8)
        b = rng.standard_normal(n) * np.sqrt(var) * 0.3
        planned = PlannedInnovation.of(pred, T, b)
        Nd = _vec(_mul(_mul(_q(H), _q(P)), ex["M"]), _q(delta))
        m = [x + y for x, y in zip(Nd, _q(b), strict=True)]
        exact = float(sum(x * y for x, y in zip(m, _vec(_inv(Tq), m), strict=True)))
        assert planned.noncentrality(delta) == pytest.approx(exact, rel=1e-6, abs=1e-12)


# --- what a run keeps of each stage's S (issue 19 review: 878 MB for 1,000 towers) ----------


def _many_tower_run(n: int, stages: int, engine: str = "reference"):
    from illusion import scenario_from_dict, simulate

    rng = np.random.default_rng(3)
    doc = {
        "name": "many-towers",
        "towers": {"positions": rng.uniform(-10.0, 70.0, (n, 2)).tolist()},
        "world": {"noise": {"kind": "log-normal", "sigma_db": 0.5}, "motion_noise": 0.05},
        "receiver": {
            "model": "kalman",
            "gain": 0.3,
            "goal": [40.0, 40.0],
            "start": [20.0, 30.0],
            "process_noise": 0.05,
        },
        "producer": {"policy": "none"},
        "detectors": [{"kind": "chi-square", "false_alarm": 0.01}],
        "run": {"tolerance": 1e-9, "seed": 0, "max_stages": stages},
    }
    scenario = scenario_from_dict(doc, warn=False)
    return scenario, lambda: simulate(scenario, engine=engine)


def test_a_kalman_run_keeps_of_each_stage_its_innovation_not_the_factors_of_s():
    """Each belief kept the factors of its ``S`` (var, std, F, U: 7 numbers per tower, 9 a
    stage and tower with the intensities and the innovation; 878 MB for 1,000 towers over
    9,900 stages): a run now holds under 4 numbers per stage and tower (the intensities, the
    innovation and a few numbers a stage), counted by tracemalloc over 60 stages of 300
    towers."""
    import tracemalloc

    n, stages = 300, 60
    _, run_it = _many_tower_run(n, stages)
    run_it()  # the memos (scenario, receiver) are made once, outside the count
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        run = run_it()
        kept = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert run.stages == stages and run.engine == "reference"
    assert kept / (stages * n * 8) < 4.0, kept / (stages * n * 8)


def test_the_s_a_belief_keeps_is_the_stages_own_and_its_nis_is_that_of_s():
    """The filter's belief keeps ``S`` as the point it was formed at: formed again it is the
    stage's ``S`` to the last bit (``np.asarray`` against the prediction's dense formula, and
    the factors against the prediction's), and the NIS the belief carries (made once by the
    update, read by every detector) is ``nu^T S^-1 nu`` of that ``S`` to 1e-12 (a solve of
    the dense matrix) and bit for bit its ``quad``."""
    from illusion.errors import InputError
    from illusion.receivers.kalman import KalmanReceiver
    from illusion.world.noise import LogNormal
    from illusion.world.sensing import CalibratedSensor

    towers = np.array([[-5.0, -5.0], [50.0, 10.0], [20.0, 60.0], [60.0, 55.0]])
    sensor = CalibratedSensor(towers, np.ones(4), noise=LogNormal(0.5))
    rx = KalmanReceiver(sensor, 0.1, np.array([30.0, 30.0]), process_noise=0.2)
    rng = np.random.default_rng(4)
    truth = np.array([20.0, 30.0])
    belief = rx.itf(None, None, sensor.noise.sample(sensor.h(truth), rng))
    for _ in range(5):
        action = rx.policy(belief.mean)
        pred = rx.prediction(belief.mean, belief.cov, action)
        truth = truth + action
        post = rx.itf(belief, action, sensor.noise.sample(sensor.h(truth), rng))
        S = post.innovation_cov
        assert isinstance(S, DiagPlusLowRank) and S.shape == (4, 4)
        dense = pred.H @ pred.cov @ pred.H.T
        dense = 0.5 * (dense + dense.T) + np.diag(pred.var)
        np.testing.assert_allclose(np.asarray(S), dense, rtol=1e-13)
        for name in ("var", "std", "F", "U", "s", "Vt"):
            assert np.array_equal(getattr(S, name), getattr(pred.S, name)), name
        nu = post.innovation
        assert post.nis == S.quad(nu) == post.nis  # read twice: the same number
        assert post.nis == pytest.approx(float(nu @ np.linalg.solve(S, nu)), rel=1e-12)
        with pytest.raises(InputError, match="copy"):
            np.asarray(S, copy=False)
        belief = post


def test_diag_plus_low_rank_refuses_bad_shapes_as_input_errors():
    from illusion.errors import InputError

    with pytest.raises(InputError, match=r"^F: must be a \(3, r\) array, got shape \(2, 2\)"):
        DiagPlusLowRank(np.ones(3), np.ones((2, 2)))
    with pytest.raises(InputError, match=r"^var: must be a \(n,\) array"):
        DiagPlusLowRank(np.ones((3, 1)), np.ones((3, 2)))
    with pytest.raises(NumericalError, match="not finite"):
        DiagPlusLowRank(np.ones(3), np.array([[1.0, np.inf], [0.0, 1.0], [1.0, 1.0]]))
    with pytest.raises(NumericalError, match=r"variance of reading 3 is inf"):
        DiagPlusLowRank(np.array([1.0, 1.0, np.inf]), np.ones((3, 2)))


# --- the one 2x2 Cholesky factor (the filter's, the producer's tracker's) --------------------


def test_cholesky_2x2_against_exact_arithmetic_and_its_three_refusals():
    """``L L^T = P`` to 1e-15 relative (exactly evaluated) over scales 1e-150..1e150 and
    condition numbers to 1e12; an entry that is not finite, a matrix that is not positive
    definite, and (with ``rtol``) eigenvalues closer than ``rtol`` are refused with the
    matrix named; the producer's tracker gets the same words (its sighting update and its
    first covariance go through the same factor)."""
    from illusion.producers.tracker import _spd_inverse
    from illusion.receivers.kalman import cholesky_2x2

    rng = np.random.default_rng(11)
    for _ in range(200):
        scale = 10 ** rng.uniform(-150, 150)
        c = 10 ** rng.uniform(-12, 0)
        th = rng.uniform(0, math.pi)
        R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
        P = scale * R @ np.diag([1.0, c]) @ R.T
        P = 0.5 * (P + P.T)
        L = cholesky_2x2(P, "P")
        assert L[0, 1] == 0.0 and L[0, 0] > 0 and L[1, 1] > 0
        exact = _mul(_q(L), _T(_q(L)))
        for i in range(2):
            for j in range(2):
                err = abs(float(exact[i][j] - Fraction(float(P[i][j]))))
                assert err <= 4e-16 * math.sqrt(P[i][i] * P[j][j])
    bad = {
        "not finite": np.array([[1.0, np.nan], [np.nan, 1.0]]),
        "not positive definite": np.array([[1.0, 2.0], [2.0, 1.0]]),
    }
    for words, P in bad.items():
        with pytest.raises(NumericalError, match=f"^the thing is {words}"):
            cholesky_2x2(P, "the thing")
        with pytest.raises(NumericalError, match=f"^the Fisher information is {words}"):
            _spd_inverse(P, "the Fisher information")
    near = np.array([[1.0, 0.0], [0.0, 1e-15]])
    cholesky_2x2(near, "P")  # positive definite
    with pytest.raises(NumericalError, match=r"^P is singular \(lambda_min / lambda_max = 1e-15"):
        cholesky_2x2(near, "P", rtol=1e-14)
    with pytest.raises(NumericalError, match=r"singular.*first covariance"):
        _spd_inverse(near, "the Fisher information")


# --- the producer's tracker: one reading change a stage (issue 19 review) -------------------


def test_the_tracker_makes_its_reading_change_once_a_stage(monkeypatch):
    """A producer that sees through noise (``noise-sight``) made the readings' change over
    the robot's displacement three times a stage (for ``J``, again for the plan, again in its
    own prediction, where the honest wait made it only to discard it): once now, on each of
    the stages it acts (counted over the whole run), and twice the receiver's prediction
    (its own and the receiver's filter)."""
    from illusion import load_scenario, simulate
    from illusion.receivers import estimation
    from illusion.receivers.kalman import KalmanReceiver

    calls = {"change": 0, "prediction": 0}
    change, prediction = estimation.reading_change, KalmanReceiver.prediction

    def counted_change(*args, **kwargs):
        calls["change"] += 1
        return change(*args, **kwargs)

    def counted_prediction(self, *args, **kwargs):
        calls["prediction"] += 1
        return prediction(self, *args, **kwargs)

    monkeypatch.setattr(estimation, "reading_change", counted_change)
    monkeypatch.setattr(KalmanReceiver, "prediction", counted_prediction)
    run = simulate(load_scenario("noise-sight"))
    assert run.stages > 10 and run.outcome.value in ("terminated", "budget")
    assert calls["change"] <= run.stages, calls
    assert calls["prediction"] <= 2 * run.stages, calls
