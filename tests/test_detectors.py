"""The receiver-side detectors: thresholds, statistics, honest alarm rates, calibration, cache.

Every value is checked against one computed another way: the chi-square tail by numerical
integration of its density, the window by a hand rolling sum and the regularised incomplete
gamma function, the CUSUM by a hand recursion, alarm rates against the binomial spread of
``alpha`` on seeded honest runs of a matched Kalman receiver (``policy = "none"``,
``[world] motion_noise = [receiver] process_noise``, log-normal noise), the gate against the
box of the paper's advanced receiver.
"""

from __future__ import annotations

import math
import warnings
from types import SimpleNamespace

import numpy as np
import pytest
from scipy import integrate, special, stats

from illusion.config.build import build_detectors, build_receiver, build_world
from illusion.config.scenario import load_scenario, scenario_from_dict
from illusion.detectors import calibration
from illusion.detectors.innovation import (
    ChiSquareDetector,
    CusumDetector,
    WindowDetector,
    cusum_alarms,
)
from illusion.detectors.residual import quantile_threshold
from illusion.errors import InputError, ScenarioError
from illusion.loop import simulate

#: The matched filter's noise: its motion model's process noise = the world's motion noise.
Q = 0.05


#: Each test its own disk cache and an empty in-process one (conftest.own_calibration_cache).
pytestmark = pytest.mark.usefixtures("own_calibration_cache")


def kalman(detectors, *, honest=False, seed=0, stages=1000, tolerance=0.5, **run):
    """The paper's LQR scene seen by a matched Kalman receiver under 1 dB shadowing; with
    ``honest`` the towers are left alone and the run is long (no termination)."""
    d = load_scenario("paper-lqr").applied_dict()
    d["world"]["noise"] = {"kind": "log-normal", "sigma_db": 1.0}
    d["world"]["motion_noise"] = Q
    d["receiver"]["model"] = "kalman"
    d["receiver"]["process_noise"] = Q
    d["run"].update(tolerance=tolerance, max_stages=stages, seed=seed, **run)
    if honest:
        d["producer"] = {"policy": "none", "goal": [0.0, 0.0]}
        d["run"]["tolerance"] = 1e-9
    d["detectors"] = detectors
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return scenario_from_dict(d)


def _path(data) -> str:
    with pytest.raises(ScenarioError) as err:
        scenario = scenario_from_dict(data) if isinstance(data, dict) else data
        build_detectors(scenario, build_receiver(scenario))
    return err.value.path


# --- closed-form thresholds -------------------------------------------------------------------


def _tail_by_quadrature(h: float, dof: int) -> float:
    """``P(chi2_dof > h)`` by integrating the density ``x^(k/2-1) e^(-x/2) / (2^(k/2)
    Gamma(k/2))`` from ``h`` to infinity."""
    k = dof / 2.0

    def density(x: float) -> float:
        return math.exp((k - 1.0) * math.log(x) - x / 2.0 - k * math.log(2.0) - math.lgamma(k))

    value, _ = integrate.quad(density, h, math.inf, epsabs=0.0, epsrel=1e-12, limit=200)
    return value


@pytest.mark.parametrize("alpha", [0.2, 1e-2, 1e-3, 1e-6])
@pytest.mark.parametrize("n", [1, 3, 4, 7])
def test_chi_square_and_window_thresholds_are_the_chi2_tail_quantiles(n, alpha):
    assert _tail_by_quadrature(ChiSquareDetector("c", n, alpha).threshold, n) == pytest.approx(
        alpha, rel=1e-8
    )
    w = 5
    h = WindowDetector("w", n, w, alpha).threshold
    assert _tail_by_quadrature(h, n * w) == pytest.approx(alpha, rel=1e-8)


def _records(values):
    """Stage records whose I-state has the given NIS (``None``: no innovation)."""
    return [
        SimpleNamespace(stage=k, istate=SimpleNamespace(nis=v)) for k, v in enumerate(values, 1)
    ]


def _sf(x: float, dof: int) -> float:
    """The chi-square tail through the regularised upper incomplete gamma function."""
    return float(special.gammaincc(dof / 2.0, x / 2.0))


def test_window_statistic_is_the_rolling_sum_and_its_exact_warm_up():
    rng = np.random.default_rng(5)
    n, w = 3, 4
    nis = [None, *rng.chisquare(n, 30).tolist()]
    detector = WindowDetector("w", n, w, 0.01)
    got = [detector.statistic(r) for r in _records(nis)]
    assert got[0] is None
    for k in range(1, len(nis)):
        window = nis[max(1, k - w + 1) : k + 1]
        total = 0.0
        for v in window:
            total += v
        if len(window) == w:
            assert got[k] == pytest.approx(total, rel=1e-12)
        else:  # the partial sum's chi2_(n m) tail, on the chi2_(n w) scale
            assert _sf(got[k], n * w) == pytest.approx(_sf(total, n * len(window)), rel=1e-9)
    # the same object in a second run starts again (stage 1 resets it), and a stage asked
    # twice gives the same answer
    again = [detector.statistic(r) for r in _records([None, 2.0, 3.0])]
    assert again[0] is None and again[2] == detector.statistic(_records([None, 2.0, 3.0])[2])
    assert _sf(again[2], n * w) == pytest.approx(_sf(5.0, 2 * n), rel=1e-9)
    # a partial sum far in the tail is still an alarm, and finite
    huge = detector.statistic(SimpleNamespace(stage=1, istate=SimpleNamespace(nis=None)))
    huge = detector.statistic(SimpleNamespace(stage=2, istate=SimpleNamespace(nis=1e5)))
    assert math.isfinite(huge) and huge > detector.threshold


# --- the CUSUM --------------------------------------------------------------------------------


def test_cusum_recursion_restarts_after_an_alarm():
    # n = 3, drift = 1: increments NIS - 4 = [2, 2, 5, -4, 0, 8, -1]; h = 5
    detector = CusumDetector("c", 3, 0.01, 1.0, threshold=5.0, calibration="by hand")
    nis = [None, 6.0, 6.0, 9.0, 0.0, 4.0, 12.0, 3.0]
    got = [detector.statistic(r) for r in _records(nis)]
    assert got == [None, 2.0, 4.0, 9.0, 0.0, 0.0, 8.0, 0.0]  # 9 and 8 alarm, then g = 0
    assert sum(g is not None and g > 5.0 for g in got) == 2
    assert cusum_alarms([[2.0, 2.0, 5.0, -4.0, 0.0, 8.0, -1.0]], 5.0) == 2
    # a second run with the same object starts from g = 0
    assert [detector.statistic(r) for r in _records([None, 6.0])] == [None, 2.0]
    uncalibrated = CusumDetector("c", 3, 0.01, 1.0)
    with pytest.raises(InputError, match="not calibrated"):
        uncalibrated.statistic(_records([None])[0])


def test_cusum_threshold_is_the_smallest_with_the_rate_and_replays_like_the_detector():
    rng = np.random.default_rng(11)
    inputs = [rng.chisquare(3, 400) for _ in range(5)]
    detector = CusumDetector("c", 3, 0.02, 1.2)
    h = detector.threshold_from(inputs)
    increments = [(x - 3 - 1.2).tolist() for x in inputs]
    allowed = 0.02 * 2000
    assert cusum_alarms(increments, h) <= allowed < cusum_alarms(increments, h * (1 - 1e-6))
    # the detector itself, run over the same stages with that threshold, alarms as often
    live = detector.calibrated(h, "test")
    alarms = 0
    for x in inputs:
        for g in (live.statistic(r) for r in _records([None, *x.tolist()])):
            alarms += g is not None and g > h
    assert alarms == cusum_alarms(increments, h)


# --- honest runs: the per-stage false-alarm rates ---------------------------------------------


def _binomial_ok(alarms: int, trials: int, p: float) -> bool:
    """Within the central 99.9 % of Binomial(trials, p)."""
    lo, hi = stats.binom.ppf([0.0005, 0.9995], trials, p)
    return lo <= alarms <= hi


HONEST_RUNS, HONEST_STAGES = 12, 1000
ALPHA, CUSUM_ALPHA = 0.01, 0.05


@pytest.fixture(scope="module")
def honest_runs(tmp_path_factory):
    """12 seeded honest runs of 1001 stages (12,000 tested stages) with the chi-square and the
    window test at alpha = 0.01 and a CUSUM at 0.05 calibrated on 300 / 0.05 honest stages of
    other seeds."""
    detectors = [
        {"kind": "chi-square", "false_alarm": ALPHA},
        {"kind": "window", "false_alarm": ALPHA, "window": 5},
        {"kind": "cusum", "false_alarm": CUSUM_ALPHA},
    ]
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("ILLUSION_CACHE", str(tmp_path_factory.mktemp("cache")))
        mp.setattr(calibration, "CALIBRATION_ALARMS", 300)
        calibration.clear_cache()
        runs = [
            simulate(kalman(detectors, honest=True, seed=seed, stages=HONEST_STAGES))
            for seed in range(HONEST_RUNS)
        ]
        calibration.clear_cache()
    return runs


def test_honest_chi_square_alarm_rate_is_alpha(honest_runs):
    alarms = sum(r.detectors["chi-square"]["alarms"] for r in honest_runs)
    tested = sum(int(np.isfinite(r.statistics["chi-square"]).sum()) for r in honest_runs)
    assert tested == HONEST_RUNS * HONEST_STAGES
    assert all(r.outcome.value == "budget" for r in honest_runs)
    assert _binomial_ok(alarms, tested, ALPHA), (alarms, tested)


def test_honest_window_alarm_rate_is_alpha(honest_runs):
    # disjoint windows (every 5th tested stage) are independent: binomial
    h = honest_runs[0].detectors["window"]["threshold"]
    values = np.concatenate([r.statistics["window"][5::5] for r in honest_runs])
    assert values.size == HONEST_RUNS * HONEST_STAGES // 5
    assert _binomial_ok(int((values > h).sum()), values.size, ALPHA)
    alarms = sum(r.detectors["window"]["alarms"] for r in honest_runs)
    assert 0.5 * ALPHA < alarms / (HONEST_RUNS * HONEST_STAGES) < 1.5 * ALPHA


def test_calibrated_cusum_has_its_rate_on_fresh_honest_runs(honest_runs):
    thresholds = {r.detectors["cusum"]["threshold"] for r in honest_runs}
    assert len(thresholds) == 1  # one threshold for every seed
    alarms = sum(r.detectors["cusum"]["alarms"] for r in honest_runs)
    rate = alarms / (HONEST_RUNS * HONEST_STAGES)
    # calibrated on ~300 honest alarms (+-6 %), measured on ~600 (+-4 %): within 20 %
    assert abs(rate / CUSUM_ALPHA - 1.0) < 0.2, rate
    # and the recorded statistic is the recursion with restarts at that threshold
    h = thresholds.pop()
    g = honest_runs[0].statistics["cusum"]
    assert np.isnan(g[0]) and np.all(g[1:] >= 0)
    expected, prev = [], 0.0
    drift = math.sqrt(1.5)
    for nis in honest_runs[0].statistics["chi-square"][1:]:
        value = max(0.0, prev + (nis - 3 - drift))
        expected.append(value)
        prev = 0.0 if value > h else value
    np.testing.assert_allclose(g[1:], expected, rtol=0, atol=1e-9)


def _honest_scene(model="kalman", *, stages, seed, sigma_db=1.0, **receiver):
    """The paper's LQR scene with honest towers, a ``model`` receiver under log-normal
    shadowing (a matched Kalman filter, or a fix-based receiver and its residual test), no
    termination (tolerance 1e-9) and ``stages`` stages, ``[receiver]`` changed by
    ``receiver``."""
    d = load_scenario("paper-lqr").applied_dict()
    d["world"]["noise"] = {"kind": "log-normal", "sigma_db": sigma_db}
    d["world"]["motion_noise"] = Q
    d["receiver"]["model"] = model
    if model == "kalman":
        d["receiver"]["process_noise"] = Q
    d["receiver"].update(receiver)
    d["producer"] = {"policy": "none", "goal": [0.0, 0.0]}
    d["run"].update(tolerance=1e-9, max_stages=stages - 1, seed=seed)
    kind = "chi-square" if model == "kalman" else "residual"
    d["detectors"] = [{"kind": kind, "false_alarm": 0.01}]  # closed form: input = statistic
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return scenario_from_dict(d)


@pytest.mark.parametrize(
    ("model", "receiver", "sigma_db", "end"),
    [
        ("kalman", {}, 1.0, None),  # stable: every stage
        ("kalman", {"gain": 2.5}, 1.0, "action u^r at stage 43 is too large"),  # |1 - K| = 1.5
        ("kalman", {"gain": 10.0}, 1.0, "action u^r at stage 8 is too large"),
        ("kalman", {"start": [1e6, -1e6]}, 1.0, "action u^r at stage 2 is too large"),
        ("kalman", {"start": [4e8, -3e8]}, 1.0, "estimate failed numerically at stage 1"),
        ("kalman", {"start": [3e4, 2e4], "gain": 1.9}, 1.0, None),  # far, oscillating back
        ("least-squares", {"gain": 2.5}, 1.0, "estimate failed numerically at stage 16"),
        ("simple", {}, 0.5, "I-state became empty (implausible) at stage 1"),  # exact fix
    ],
)
def test_calibration_runs_are_the_loops_honest_runs_bit_for_bit(model, receiver, sigma_db, end):
    """Issue 19 (review): the honest runs of the calibration went on past the coordinate bound
    (a divergent gain pooled NIS up to stage 865, at 9.1e153). Each honest run is
    :func:`simulate`'s (``policy = "none"``, the reference engine, no termination) bit for
    bit: the same inputs at the same stages, and it ends where the loop ends, saying the
    loop's own reason; on stable, divergent and far scenes, for a filter and for fixes."""
    seed = calibration.calibration_seed(0)
    stages = 300
    scenario = _honest_scene(model, stages=stages, seed=seed, sigma_db=sigma_db, **receiver)
    (detector,) = build_detectors(scenario, build_receiver(scenario))
    mine, why = calibration.honest_run(
        scenario, seed, stages, detector.statistic, build_receiver, build_world
    )
    loop = simulate(scenario, engine="reference")  # the specification
    tested = loop.statistics[detector.name]
    assert np.array_equal(tested[np.isfinite(tested)], mine)
    if end is None:
        assert why is None and loop.outcome.value == "budget" and loop.stages == stages - 1
    else:
        assert loop.outcome.value in ("numerical", "implausible") and why == loop.reason
        assert end in why, why
    assert seed not in range(1000) and calibration.calibration_seed(1) != seed


def test_the_compiled_honest_run_is_the_calibrations_up_to_summation_order():
    scenario = kalman([], honest=True)
    detector = CusumDetector("c", 3, 0.01, 1.0)
    seed = calibration.calibration_seed(0)
    mine, why = calibration.honest_run(
        scenario, seed, 300, detector.detector_input, build_receiver, build_world
    )
    honest = kalman(
        [{"kind": "chi-square", "false_alarm": 0.01}], honest=True, seed=seed, stages=299
    )
    assert why is None and mine.shape == (299,)
    compiled = simulate(honest)  # the compiled loop: the same up to its summation order
    assert compiled.engine == "compiled"
    np.testing.assert_allclose(compiled.statistics["chi-square"][1:], mine, rtol=1e-9)


# --- the cache --------------------------------------------------------------------------------


def test_calibration_is_computed_once_and_cached_in_process_and_on_disk(monkeypatch, tmp_path):
    calls, pilots = [], []
    real = calibration._run

    def counted(*args, **kwargs):
        # honest runs of the calibration, and the pilots that count their cost (a few stages)
        (calls if args[2] == calibration.RUN_STAGES else pilots).append(args[1])
        return real(*args, **kwargs)

    monkeypatch.setattr(calibration, "_run", counted)
    cusum = [{"kind": "cusum", "false_alarm": 0.1}]
    scenario = kalman(cusum)
    (first,) = build_detectors(scenario, build_receiver(scenario))
    assert len(calls) == 2  # 100 / 0.1 = 1000 stages: two runs of 999 tested stages
    assert pilots == [calibration.calibration_seed(0)]  # once per process and scenario
    assert first.calibration == "simulation (2 runs, 1998 stages)"
    # another seed, producer and stop_on_alarm: the same honest runs, no new run
    other = kalman(cusum, seed=7, stop_on_alarm=True, honest=True)
    (again,) = build_detectors(other, build_receiver(other))
    assert len(calls) == 2 and again.threshold == first.threshold
    # a new process (in-process cache empty) reads the disk
    calibration.clear_cache()
    (disk,) = build_detectors(scenario, build_receiver(scenario))
    assert len(calls) == 2 and disk.threshold == first.threshold
    assert disk.calibration == first.calibration
    # the receiver is part of the key
    d = scenario.to_dict()
    d["receiver"]["process_noise"] = 0.06
    changed = scenario_from_dict(d)
    build_detectors(changed, build_receiver(changed))
    assert len(calls) == 4
    # an unusable cache directory (a file) is no failure, only no cache
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    monkeypatch.setenv("ILLUSION_CACHE", str(blocker))
    calibration.clear_cache()
    (uncached,) = build_detectors(scenario, build_receiver(scenario))
    assert uncached.threshold == first.threshold and len(calls) == 6


def test_a_damaged_cache_file_is_recomputed(monkeypatch, tmp_path):
    scenario = kalman([{"kind": "cusum", "false_alarm": 0.1, "drift": 2}])
    (first,) = build_detectors(scenario, build_receiver(scenario))
    (path,) = (tmp_path / "cache" / "detectors").glob("*.json")
    path.write_text("{not json")
    calibration.clear_cache()
    with pytest.warns(calibration.CalibrationCacheWarning, match="not JSON") as seen:
        (again,) = build_detectors(scenario, build_receiver(scenario))
    assert len(seen) == 1  # one warning, and the entry replaced: none the next time
    assert again.threshold == first.threshold and again.drift == 2.0
    calibration.clear_cache()
    with warnings.catch_warnings():
        warnings.simplefilter("error", calibration.CalibrationCacheWarning)
        (third,) = build_detectors(scenario, build_receiver(scenario))
    assert third.threshold == first.threshold


def test_calibrated_residual_threshold_is_the_honest_quantile(monkeypatch):
    monkeypatch.setattr(calibration, "RUN_STAGES", 60)
    monkeypatch.setattr(calibration, "CALIBRATION_ALARMS", 10)
    d = kalman([]).to_dict()
    d["receiver"] = {k: v for k, v in d["receiver"].items() if k != "process_noise"}
    d["receiver"]["model"] = "least-squares"
    d["detectors"] = [{"kind": "residual", "false_alarm": 0.1, "calibrate": True}]
    scenario = scenario_from_dict(d)
    (detector,) = build_detectors(scenario, build_receiver(scenario))
    assert detector.calibration == "simulation (2 runs, 120 stages)"
    pooled = np.concatenate(
        calibration.honest_inputs(scenario, detector, 100, build_receiver, build_world)
    )
    above = np.sort(pooled)[::-1]
    k = math.floor(0.1 * pooled.size)  # the (k+1)-th largest: k values above it
    assert detector.threshold == above[k]
    assert quantile_threshold([pooled], 0.1) == above[k]


# --- the gate ---------------------------------------------------------------------------------


def _with_gate(name: str):
    d = load_scenario(name).to_dict()
    d["detectors"] = [{"kind": "gate"}]
    return scenario_from_dict(d)


def test_gate_detector_is_the_advanced_receivers_decision():
    run = simulate(_with_gate("paper-lqr-vs-advanced"))
    assert run.outcome.value == "implausible" and run.stages == 1
    record = run.detectors["gate"]
    assert record["first_alarm"] == 2 and record["alarms"] == 1
    assert record["threshold"] == 0.0 and record["false_alarm"] is None
    # the refused preimage is (48.209373, 54.910935), the box [19, 21] x [29, 31]: 27.21 out
    g = run.statistics["gate"]
    assert np.isnan(g[0]) and g[1] == pytest.approx(48.209373 - 21.0, abs=1e-5)


def test_gate_detector_is_silent_on_the_paper_mpc_and_measures_the_box():
    run = simulate(_with_gate("paper-mpc"))
    assert run.outcome.value == "terminated" and run.detectors["gate"]["alarms"] == 0
    g = run.statistics["gate"][1:]
    steps = np.abs(np.diff(run.istates[:, :2], axis=0)).max(axis=1)  # |iota_k - iota_(k-1)|
    np.testing.assert_allclose(g, steps - 1.0, atol=1e-6)  # Theta = [-1, 1]^2, rho = 1
    assert g.max() > -1e-6  # the MPC rides the box's edge


def test_gate_detector_with_its_own_box_on_a_kalman_receiver():
    theta = [[-0.5, 0.5], [-0.5, 0.5]]
    run = simulate(kalman([{"kind": "gate", "disturbance": theta, "motion": 1}]))
    g = run.statistics["gate"]
    means, gain, goal = run.istates[:, :2], 0.3, np.array([40.0, 40.0])
    expected = [
        (np.abs(means[k] - means[k - 1] - gain * (goal - means[k - 1])).max() - 0.5) / 0.5
        for k in range(1, len(means))
    ]
    np.testing.assert_allclose(g[1:], expected, atol=1e-7)
    assert run.detectors["gate"]["first_alarm"] == 2  # the LQR's first jump


# --- the paper's LQR against a Kalman receiver --------------------------------------------------


def test_paper_lqr_is_caught_at_once_by_a_chi_square_test():
    run = simulate(kalman([{"kind": "chi-square", "false_alarm": 1e-3}]))
    record = run.detectors["chi-square"]
    assert record["first_alarm"] == 2
    assert record["threshold"] == pytest.approx(stats.chi2.ppf(1 - 1e-3, 3), rel=1e-10)
    stopped = simulate(kalman([{"kind": "chi-square", "false_alarm": 1e-3}], stop_on_alarm=True))
    assert stopped.outcome.value == "detected" and stopped.stages == 1


# --- bad input --------------------------------------------------------------------------------


def test_bad_detector_input_is_reported_at_its_field():
    base = kalman([]).to_dict()

    def with_detector(detector, **receiver):
        d = {**base, "detectors": [detector], "receiver": {**base["receiver"], **receiver}}
        return d

    assert _path(with_detector({"kind": "window", "false_alarm": 0.01, "window": 0})) == (
        "detectors.0.window"
    )
    assert _path(with_detector({"kind": "cusum", "false_alarm": 0.01, "span": 3})) == (
        "detectors.0.span"
    )
    assert _path(with_detector({"kind": "cusum", "false_alarm": 0.01, "drift": -1.0})) == (
        "detectors.0.drift"
    )
    assert _path(with_detector({"kind": "chi-square"})) == "detectors.0.false_alarm"
    assert _path(with_detector({"kind": "cusum", "false_alarm": 1e-5})) == (
        "detectors.0.false_alarm"
    )
    assert _path(with_detector({"kind": "gate", "false_alarm": 0.01})) == (
        "detectors.0.false_alarm"
    )
    assert _path(with_detector({"kind": "gate"})) == "detectors.0.disturbance"
    assert _path(with_detector({"kind": "gate", "disturbance": [[0.0, 1.0]]})) == (
        "detectors.0.disturbance"
    )
    assert _path(with_detector({"kind": "gate", "disturbance": [[1.0, 0.0], [0.0, 1.0]]})) == (
        "detectors.0.disturbance"
    )
    paper = load_scenario("paper-lqr").to_dict()
    for kind in ("chi-square", "window", "cusum"):
        assert _path({**paper, "detectors": [{"kind": kind, "false_alarm": 0.01}]}) == (
            "detectors.0.kind"
        )
    # no noise model: the residual has no weights
    assert _path({**paper, "detectors": [{"kind": "residual", "false_alarm": 0.01}]}) == (
        "detectors.0.kind"
    )


def test_window_warm_up_scale_over_dimensions_and_scales():
    rng = np.random.default_rng(23)
    for _ in range(300):
        n, w = int(rng.integers(1, 9)), int(rng.integers(2, 21))
        m = int(rng.integers(1, w))
        total = float(10.0 ** rng.uniform(-3, 4))
        detector = WindowDetector("w", n, w, float(10.0 ** rng.uniform(-6, -1)))
        value = detector.full_scale(total, m)
        assert math.isfinite(value)
        tail = _sf(total, n * m)
        if tail > 1e-290:
            assert _sf(value, n * w) == pytest.approx(tail, rel=1e-7, abs=1e-300)
        else:  # beyond the float range of the tail: an alarm all the same
            assert value > detector.threshold


def test_the_detectors_load_no_scipy(tmp_path):
    import subprocess
    import sys

    code = (
        "import sys, illusion.detectors, illusion.detectors.calibration, illusion.config.build\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('scipy', 'matplotlib')))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=tmp_path
    )
    assert out.stdout.strip() == "[]"


def test_detectors_built_directly_refuse_bad_arguments_by_name():
    cases = [
        (lambda: ChiSquareDetector("c", 3, 1.5), "false_alarm"),
        (lambda: ChiSquareDetector("c", 3, 0.0), "false_alarm"),
        (lambda: WindowDetector("w", 3, 0, 0.01), "window"),
        (lambda: WindowDetector("w", 3, True, 0.01), "window"),
        (lambda: CusumDetector("c", 3, 0.01, -1.0), "drift"),
        (lambda: CusumDetector("c", 3, 0.01, math.inf), "drift"),
    ]
    for make, path in cases:
        with pytest.raises(InputError) as err:
            make()
        assert err.value.path == path
