"""Signal laws and the world's noise.

Laws: every map of free space and log-distance, fuzzed over exponents, reference distances
and scales 1e-6..1e6, against the dB form written out, finite differences and the maps'
compositions; a known law gives exactly the paper's runs (stages, outcome, I-states), and
what the flat region within ``d0`` does to a scene. Noise: the draws' distributions, seeded
reproducibility bit for bit, and the independence of the world's and the motion's streams.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy import stats

from illusion import load_scenario
from illusion.config.build import seed_streams
from illusion.config.scenario import scenario_from_dict
from illusion.errors import InputError
from illusion.loop import simulate
from illusion.world.laws import CALIBRATED, FREE_SPACE, LogDistanceLaw
from illusion.world.noise import (
    NO_NOISE,
    AdditiveGaussian,
    BoundedRelative,
    LogNormal,
    noise_model,
)
from illusion.world.universe import Universe

scales = st.floats(min_value=-6, max_value=6).map(lambda e: 10.0**e)
exponents = st.floats(min_value=0.5, max_value=6.0)


def log_distance_db(s, d, n, d0):
    """``r_dB = s_dB - 10 n log10(max(d, d0) / d0)``, the textbook form."""
    return 10 * math.log10(s) - 10 * n * math.log10(max(d, d0) / d0)


# --- laws -------------------------------------------------------------------------------


@settings(max_examples=300, deadline=None, derandomize=True)
@given(s=scales, d=scales, n=exponents, d0=scales)
def test_log_distance_intensity_is_the_db_form(s, d, n, d0):
    law = LogDistanceLaw(n, d0)
    r = float(law.intensity(np.array([s]), np.array([d * d]))[0])
    assert 10 * math.log10(r) == pytest.approx(log_distance_db(s, d, n, d0), rel=1e-11, abs=1e-9)
    # The inverse: the squared distance of the reading is max(d, d0)^2.
    d2 = float(law.squared_distance(np.array([s]), np.array([r]))[0])
    assert d2 == pytest.approx(max(d, d0) ** 2, rel=1e-9 * max(1.0, 2 / n))


@settings(max_examples=300, deadline=None, derandomize=True)
@given(s=scales, d=scales)
def test_free_space_and_calibrated_intensities_and_inverses(s, d):
    src, d2 = np.array([s]), np.array([d * d])
    r = float(FREE_SPACE.intensity(src, d2)[0])
    assert 10 * math.log10(r) == pytest.approx(10 * math.log10(s) - 20 * math.log10(d), abs=1e-9)
    assert float(FREE_SPACE.squared_distance(src, np.array([r]))[0]) == pytest.approx(
        d * d, rel=1e-12
    )
    rc = float(CALIBRATED.intensity(src, d2)[0])
    assert rc == pytest.approx(s / (1 + d * d), rel=1e-14)
    if d > 1e-3:  # below, 1 + d^2 keeps d^2 only to eps / d^2 (the paper's law's offset)
        back = float(CALIBRATED.squared_distance(src, np.array([rc]))[0])
        assert back == pytest.approx(d * d, rel=1e-9)


def _laws():
    return st.one_of(
        st.just(CALIBRATED),
        st.just(FREE_SPACE),
        st.builds(LogDistanceLaw, exponents, scales),
    )


@settings(
    max_examples=300,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(law=_laws(), s=scales, d=scales)
def test_slope_is_the_finite_difference_of_the_intensity(law, s, d):
    """``dr/d(d^2)`` against a central difference in ``d^2`` (away from the kink at ``d0``,
    where it is 0 inside, as the flat law is)."""
    d2 = d * d
    d02 = getattr(law, "reference_distance", 0.0) ** 2
    assume(abs(d2 - d02) > 1e-3 * max(d2, d02))
    h = 1e-5 * (d2 + law.offset)
    if d02 > 0:
        h = min(h, 0.5 * abs(d2 - d02))
    src = np.array([s])
    slope = float(law.slope(src, np.array([d2]))[0])
    fd = float(
        (law.intensity(src, np.array([d2 + h])) - law.intensity(src, np.array([d2 - h])))[0]
    ) / (2 * h)
    r = float(law.intensity(src, np.array([d2]))[0])
    roundoff = 10 * np.finfo(float).eps * r / h
    if d2 < d02:
        assert slope == 0.0 and fd == 0.0
    else:
        assert slope < 0
        assert slope == pytest.approx(fd, rel=1e-5, abs=roundoff)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(law=_laws(), s=scales, d_true=scales, d_believed=scales)
def test_source_for_makes_the_true_point_read_as_the_believed_one(law, s, d_true, d_believed):
    """Eq. (Istate_to_intensity): the reading of ``source_for`` at the true distance is the
    reading of the calibration at the believed one; ``source_for_reading`` inverts the
    reading."""
    src = np.array([s])
    dt2, db2 = np.array([d_true**2]), np.array([d_believed**2])
    s_new = law.source_for(src, dt2, db2)
    np.testing.assert_allclose(law.intensity(s_new, dt2), law.intensity(src, db2), rtol=1e-12)
    r = law.intensity(src, db2)
    np.testing.assert_allclose(law.source_for_reading(r, dt2), s_new, rtol=1e-12)
    np.testing.assert_allclose(law.intensity(law.source_for_reading(r, dt2), dt2), r, rtol=1e-12)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(s=scales, n=exponents, d0=scales, above=st.floats(min_value=1e-9, max_value=1e6))
def test_log_distance_refuses_a_reading_above_its_source(s, n, d0, above):
    """No distance reads more than ``s`` (the law is flat at ``s`` within ``d0``): such a
    reading comes back negative (the trilateration's "above calibration"), a reading of
    exactly ``s`` as ``d0^2``."""
    law = LogDistanceLaw(n, d0)
    src = np.array([s])
    assert float(law.squared_distance(src, src * (1 + above))[0]) < -1e-12 * min(1.0, above)
    assert float(law.squared_distance(src, src)[0]) == pytest.approx(d0 * d0, rel=1e-15)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.inf, math.nan, True, "2"])
def test_log_distance_parameters_are_checked(bad):
    with pytest.raises(InputError):
        LogDistanceLaw(bad, 1.0)
    with pytest.raises(InputError):
        LogDistanceLaw(2.0, bad)


# --- a known law gives exactly the paper's runs --------------------------------------------

PAPER = {
    "paper-lqr": (31, "terminated"),
    "paper-mpc": (84, "terminated"),
    "paper-mpc-motion-aware": (62, "terminated"),
    "paper-lqr-vs-advanced": (1, "implausible"),
}
LAWS = [
    {"law": "free-space"},
    {"law": "log-distance"},
    {"law": "log-distance", "exponent": 3.5, "reference_distance": 0.5},
]


def _with_world(name: str, **world) -> dict:
    d = load_scenario(name).applied_dict()
    d["world"].update(world)
    return d


_CALIBRATED_RUNS: dict = {}


def _calibrated(name: str):
    if name not in _CALIBRATED_RUNS:
        _CALIBRATED_RUNS[name] = simulate(load_scenario(name))
    return _CALIBRATED_RUNS[name]


def _towers(name: str) -> np.ndarray:
    return np.array(load_scenario(name).towers.positions)


@pytest.mark.parametrize("world", LAWS, ids=lambda w: "-".join(str(v) for v in w.values()))
@pytest.mark.parametrize("name", list(PAPER))
def test_a_known_law_gives_exactly_the_papers_runs(name, world):
    """[world] law (the receiver's model defaults to it): the same stages, outcome and
    I-states as the calibrated run (I-states to 1e-9 relative: they are the producer's plan,
    whatever the law). The robot and the I-states stay beyond d0 of every tower."""
    stages, outcome = PAPER[name]
    base = _calibrated(name)
    assert (base.stages, base.outcome) == (stages, outcome)
    run = simulate(scenario_from_dict(_with_world(name, **world)))
    assert (run.stages, run.outcome) == (stages, outcome)
    assert run.istates.shape == base.istates.shape
    np.testing.assert_allclose(run.istates, base.istates, rtol=1e-9, atol=0)
    np.testing.assert_allclose(run.positions, base.positions, rtol=1e-9, atol=1e-9)
    if run.reason is not None or base.reason is not None:
        assert run.reason == base.reason
    d0 = world.get("reference_distance", 1.0) if world["law"] == "log-distance" else 0.0
    towers = _towers(name)
    for points in (run.positions, run.istates[np.isfinite(run.istates).all(axis=1)]):
        nearest = np.linalg.norm(points[:, None, :] - towers[None], axis=2).min()
        assert nearest > max(d0, 4.9)  # paper-mpc's robot passes 4.985 from a tower


def test_a_robot_truly_within_d0_changes_nothing():
    """paper-mpc with d0 = 6: the robot passes within 6 of a tower (4.985), where the law is
    flat, yet the run is the paper's: the omniscient producer divides by the flat attenuation
    (1) and the reading is still the believed point's."""
    base = _calibrated("paper-mpc")
    nearest = np.linalg.norm(base.positions[:, None] - _towers("paper-mpc")[None], axis=2)
    assert nearest.min() < 6.0
    run = simulate(
        scenario_from_dict(_with_world("paper-mpc", law="log-distance", reference_distance=6.0))
    )
    assert (run.stages, run.outcome) == (84, "terminated")
    np.testing.assert_allclose(run.istates, base.istates, rtol=1e-9)


def test_a_belief_within_d0_is_produced_while_its_preimage_is_one_point():
    """paper-lqr's I-states pass 28.2 from tower 3: with d0 = 29 the producer's plan within
    d0 of it (from stage 2) reads as s, the disc of radius d0, which with the other two
    circles leaves the plan alone: the paper's run. With d0 = 35 the plan is within d0 of
    towers 2 and 3 from stage 10 on (computed here): the preimage is an arc of tower 1's
    circle, no point, and the run ends numerical there, saying so (not implausible: the
    preimage is not empty)."""
    base = _calibrated("paper-lqr")
    within = np.linalg.norm(base.istates[:, None] - _towers("paper-lqr")[None], axis=2)
    assert (within < 29.0).any()
    run = simulate(
        scenario_from_dict(_with_world("paper-lqr", law="log-distance", reference_distance=29.0))
    )
    assert (run.stages, run.outcome) == (31, "terminated")
    np.testing.assert_allclose(run.istates, base.istates, rtol=1e-9)
    stage = int(np.argmax((within < 35.0).sum(axis=1) >= 2)) + 1
    assert stage == 10
    run = simulate(
        scenario_from_dict(_with_world("paper-lqr", law="log-distance", reference_distance=35.0))
    )
    assert run.outcome == "numerical"
    assert f"at stage {stage}: the readings do not determine one point" in run.reason
    assert "an arc of the circle of tower 1" in run.reason
    assert run.istates.shape == (stage, 2) and np.isnan(run.istates[-1]).all()
    np.testing.assert_allclose(run.istates[:-1], base.istates[: stage - 1], rtol=1e-9)


# --- noise ----------------------------------------------------------------------------------

R = np.geomspace(1e-9, 1e9, 8)  # the exact intensities: every scale
DRAWS = 20_000


def _draws(model, seed=0):
    rng = np.random.default_rng(seed)
    return model.sample(np.tile(R, (DRAWS, 1)), rng)


@pytest.mark.parametrize("sigma_db", [1e-3, 1.0, 8.0])
def test_log_normal_is_gaussian_in_db(sigma_db):
    """``10 log10(r~ / r) ~ N(0, sigma_db^2)`` at every scale (Kolmogorov-Smirnov, mean and
    std within their sampling spread), and the model's std / dB map / derivative."""
    model = LogNormal(sigma_db)
    x = 10 * np.log10(_draws(model) / R)  # (DRAWS, 8)
    for column in x.T:
        assert stats.kstest(column, "norm", args=(0, sigma_db)).pvalue > 1e-3
    assert abs(x.mean()) < 4 * sigma_db / math.sqrt(x.size)
    assert x.std() == pytest.approx(sigma_db, rel=4 / math.sqrt(2 * x.size))
    np.testing.assert_allclose(model.std(R), sigma_db)
    np.testing.assert_allclose(model.to_measurement(R), 10 * np.log10(R), rtol=1e-14, atol=1e-13)
    h = 1e-6 * R
    fd = (model.to_measurement(R + h) - model.to_measurement(R - h)) / (2 * h)
    np.testing.assert_allclose(model.derivative(R), fd, rtol=1e-7)


@pytest.mark.parametrize("sigma", [1e-12, 1e-3, 10.0])
def test_additive_gaussian_is_gaussian_on_the_intensity(sigma):
    model = AdditiveGaussian(sigma)
    x = (_draws(model) - R) / sigma
    exact = R * np.finfo(float).eps < 1e-4 * sigma  # r + sigma X keeps X to 1e-4 there
    assert exact.sum() >= 3
    for column in x.T[exact]:
        assert stats.kstest(column, "norm").pvalue > 1e-3
    np.testing.assert_allclose(model.std(R), sigma)
    np.testing.assert_array_equal(model.to_measurement(R), R)
    np.testing.assert_array_equal(model.derivative(R), np.ones_like(R))


@pytest.mark.parametrize("bound", [1e-9, 0.01, 0.5])
def test_bounded_relative_is_uniform_within_its_bound(bound):
    model = BoundedRelative(bound)
    y = _draws(model)
    u = (y / R - 1) / bound
    assert np.all(y >= R * (1 - bound)) and np.all(y <= R * (1 + bound))
    assert np.all(y / (1 + bound) <= R) and np.all(R <= y / (1 - bound))
    assert np.all(np.abs(u) <= 1 + 1e-6)
    for column in u.T:
        assert stats.kstest(column, "uniform", args=(-1, 2)).pvalue > 1e-3
    # Its second moment: std of r~ is b r / sqrt(3).
    np.testing.assert_allclose(y.std(axis=0), model.std(R), rtol=4 / math.sqrt(DRAWS))


def test_draws_are_reproducible_bit_for_bit_and_the_noise_free_model_draws_nothing():
    for model in (LogNormal(2.0), AdditiveGaussian(1e-3), BoundedRelative(0.1)):
        assert np.array_equal(_draws(model, seed=5), _draws(model, seed=5))
        assert not np.array_equal(_draws(model, seed=5), _draws(model, seed=6))
    rng = np.random.default_rng(1)
    state = rng.bit_generator.state
    assert NO_NOISE.sample(R, rng) is R
    assert rng.bit_generator.state == state


def test_noise_tables_round_trip_and_refuse_bad_fields():
    for model in (NO_NOISE, LogNormal(2.0), AdditiveGaussian(1e-3), BoundedRelative(0.1)):
        assert noise_model(model.describe()) == model
    for bad, path in (
        ({"kind": "laplace"}, "kind"),
        ({"kind": "log-normal", "sigma": 1.0}, "sigma"),
        ({"kind": "log-normal", "sigma_db": -1.0}, "sigma_db"),
        ({"kind": "bounded", "bound": 1.0}, "bound"),
        ({"kind": "gaussian", "sigma": True}, "sigma"),
    ):
        with pytest.raises(InputError) as info:
            noise_model(bad)
        assert info.value.path == path


def test_a_noisy_universe_needs_its_generators():
    towers = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    with pytest.raises(InputError, match="rng"):
        Universe(towers, np.zeros(2), np.ones(3), noise=LogNormal(1.0))
    with pytest.raises(InputError, match="motion_rng"):
        Universe(towers, np.zeros(2), np.ones(3), motion_noise=0.1)
    with pytest.raises(InputError, match="motion_noise"):
        Universe(towers, np.zeros(2), np.ones(3), motion_noise=-0.1)


def _honest(seed: int, motion_noise: float, stages: int = 60) -> dict:
    """Honest towers, a Kalman receiver, log-normal 2 dB, the given motion noise."""
    d = load_scenario("paper-lqr").applied_dict()
    d["world"].update(noise={"kind": "log-normal", "sigma_db": 2.0}, motion_noise=motion_noise)
    d["receiver"].update(model="kalman", process_noise=max(motion_noise, 0.05))
    d["producer"] = {"policy": "none", "goal": [0.0, 0.0]}
    d["run"].update(tolerance=1e-9, max_stages=stages, seed=seed)
    return d


def _recorded(scenario: dict):
    """The run and every stage's (position, intensity, measurement)."""
    rows = []

    def observe(record):
        rows.append((record.position, record.intensity, record.measurement))

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        run = simulate(scenario_from_dict(scenario), observers=[observe])
    return run, rows


def _world_draws(rows, towers, law=CALIBRATED):
    """``X_k = 10 log10(y_k / r_k) / sigma``: the standard normals the world drew."""
    out = []
    for position, intensity, y in rows:
        r = law.intensity(intensity, ((towers - position) ** 2).sum(axis=1))
        out.append(10 * np.log10(y / r) / 2.0)
    return np.array(out)


def test_the_world_and_motion_streams_are_independent_and_seeded():
    """The world's measurement draws are the world stream's standard normals whether motion
    noise is on or off; the motion's draws are the motion stream's; the same seed gives the
    same run bit for bit, another seed another run."""
    towers = np.array(load_scenario("paper-lqr").towers.positions)
    still, rows_still = _recorded(_honest(seed=3, motion_noise=0.0))
    moving, rows_moving = _recorded(_honest(seed=3, motion_noise=0.3))
    assert still.stages == moving.stages == 60
    expected = seed_streams(3)["world"].standard_normal((61, 3))
    np.testing.assert_allclose(_world_draws(rows_still, towers), expected, atol=1e-9)
    np.testing.assert_allclose(_world_draws(rows_moving, towers), expected, atol=1e-9)
    assert not np.allclose(still.positions, moving.positions)
    # The motion: omega_{k+1} - omega_k - u^r_k = 0.3 w_k, w_k the motion stream's draws.
    w = (np.diff(moving.positions, axis=0) - moving.actions) / 0.3
    np.testing.assert_allclose(w, seed_streams(3)["motion"].standard_normal((60, 2)), atol=1e-9)
    np.testing.assert_allclose(np.diff(still.positions, axis=0), still.actions, atol=1e-12)
    again, rows_again = _recorded(_honest(seed=3, motion_noise=0.3))
    assert np.array_equal(again.positions, moving.positions)
    assert np.array_equal(again.istates, moving.istates)
    assert all(np.array_equal(a[2], b[2]) for a, b in zip(rows_again, rows_moving, strict=True))
    other, _ = _recorded(_honest(seed=4, motion_noise=0.3))
    assert not np.array_equal(other.istates, moving.istates)
