"""Sensor model and trilateration: eq. intensity_calibrated, Prop. circles, Istate_to_intensity."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from illusion import CalibratedSensor, InputError, ScenarioError, received_intensity
from illusion.world.sensing import check_general_position

PAPER_TOWERS = np.array([[-5.0, -5.0], [50.0, 10.0], [20.0, 60.0]])


def test_intensity_by_hand():
    # t = (-5, -5), x = (20, 30): d^2 = 25^2 + 35^2 = 1850, r = 2 / 1851.
    r = received_intensity(PAPER_TOWERS, np.array([2.0, 1.0, 1.0]), np.array([20.0, 30.0]))
    assert r[0] == pytest.approx(2.0 / 1851.0, rel=1e-15)
    # t = (50, 10): d^2 = 900 + 400; t = (20, 60): d^2 = 900.
    assert r[1] == pytest.approx(1.0 / 1301.0, rel=1e-15)
    assert r[2] == pytest.approx(1.0 / 901.0, rel=1e-15)


def test_preimage_of_exact_observation_is_the_point():
    sensor = CalibratedSensor(PAPER_TOWERS, np.ones(3))
    x = np.array([20.0, 30.0])
    np.testing.assert_allclose(sensor.preimage(sensor.h(x)), x, atol=1e-9)


def test_observation_above_calibration_is_empty():
    # r > s_c would need a negative squared distance (Prop. circles).
    sensor = CalibratedSensor(PAPER_TOWERS, np.ones(3))
    y = sensor.h(np.array([20.0, 30.0]))
    y[1] = 1.5
    assert sensor.preimage(y) is None


def test_inconsistent_circles_are_empty():
    # Each circle alone is fine, but the three do not meet: scale one radius by 1 %.
    sensor = CalibratedSensor(PAPER_TOWERS, np.ones(3))
    x = np.array([20.0, 30.0])
    d = np.linalg.norm(PAPER_TOWERS - x, axis=1)
    d[2] *= 1.01
    y = 1.0 / (1.0 + d**2)
    assert sensor.preimage(y) is None


def test_tolerance_is_relative_to_the_scene():
    # A misfit far below 1e-6 of the scale is accepted, one far above is not.
    sensor = CalibratedSensor(PAPER_TOWERS, np.ones(3))
    x = np.array([20.0, 30.0])
    d = np.linalg.norm(PAPER_TOWERS - x, axis=1)
    for bump, ok in ((1e-9, True), (1e-3, False)):
        dd = d.copy()
        dd[0] += bump
        assert (sensor.preimage(1.0 / (1.0 + dd**2)) is not None) is ok


@pytest.mark.parametrize(
    ("towers", "message"),
    [
        ([[0, 0], [1, 1]], "at least 3 towers are needed for trilateration, got 2"),
        ([[0, 0], [1, 1], [2, 2]], "towers are collinear"),
        ([[0, 0], [5, 0], [0, 0]], "towers 0 and 2 coincide at [0.0, 0.0]"),
    ],
)
def test_bad_layouts_are_refused(towers, message):
    with pytest.raises(InputError, match=message.replace("[", r"\[").replace("]", r"\]")):
        check_general_position(np.array(towers, dtype=float))


coords = st.floats(-100, 100, allow_nan=False, allow_infinity=False)
point = st.tuples(coords, coords)


@st.composite
def geometries(draw):
    n = draw(st.integers(3, 8))
    towers = np.array(draw(st.lists(point, min_size=n, max_size=n)))
    try:
        check_general_position(towers)
    except InputError:
        assume(False)
    # Well-conditioned layouts only: the area spanned must not be a sliver.
    sv = np.linalg.svd(towers[1:] - towers[0], compute_uv=False)
    assume(sv[-1] > 1e-2 * sv[0] and sv[0] > 1.0)
    calibration = np.array(draw(st.lists(st.floats(0.1, 10.0), min_size=n, max_size=n)))
    return towers, calibration


@settings(max_examples=200, deadline=None)
@given(geometries(), point, point)
def test_istate_intensity_measurement_round_trip(geometry, position, istate):
    """I-state -> intensities (eq. Istate_to_intensity) -> measurement (eq. extr_sensor_map)
    -> trilateration (Prop. circles) returns the I-state, to 1e-6 of the scene's scale."""
    towers, calibration = geometry
    sensor = CalibratedSensor(towers, calibration)
    omega, iota = np.array(position), np.array(istate)
    s = sensor.intensity_for_istate(iota, omega)
    assert np.all(s > 0)
    y = received_intensity(towers, s, omega)
    # The measurement equals what the receiver would see at iota with calibrated towers.
    np.testing.assert_allclose(y, sensor.h(iota), rtol=1e-12)
    back = sensor.preimage(y)
    assert back is not None
    scale = 1.0 + np.max(np.linalg.norm(towers - iota, axis=1))
    assert np.linalg.norm(back - iota) <= 1e-6 * scale


@settings(max_examples=100, deadline=None)
@given(geometries(), point)
def test_calibrated_intensities_do_not_move_the_istate(geometry, position):
    towers, calibration = geometry
    sensor = CalibratedSensor(towers, calibration)
    omega = np.array(position)
    np.testing.assert_allclose(sensor.intensity_for_istate(omega, omega), calibration, rtol=1e-14)


# --- issue 9: conditioning of the layout, size of the check ---------------------------------


@pytest.mark.parametrize(
    ("offset", "refused"),
    [(1e-1, False), (1e-3, False), (1e-5, True), (1e-6, True), (1e-9, True)],
)
def test_nearly_collinear_towers_are_refused(offset, refused):
    """Towers ``offset`` (relative) off a line: ``sigma_min / sigma_max`` of the centred
    positions is about ``offset / sqrt(6)`` here (the third tower off the line through the
    first two at 100 units), against the documented threshold 1e-4. Before: 1e-6 off a line
    passed and the round trip lost 1.4e-7 (1e-9 of the scene)."""
    towers = np.array([[0.0, 0.0], [50.0, 0.0], [100.0, 100.0 * offset]])
    # By hand: centred y = offset*100*(-1/3, -1/3, 2/3); the residual of y after its
    # regression on x is offset*100*(1/6, -1/3, 1/6), norm offset*100/sqrt(6); sigma_max ~ 70.7.
    ratio = (100.0 * offset / np.sqrt(6.0)) / np.sqrt(5000.0)
    assert bool(ratio < 1e-4) is refused
    if refused:
        with pytest.raises(InputError, match="nearly collinear") as info:
            check_general_position(towers)
        assert info.value.path == "towers"
    else:
        check_general_position(towers)


def test_nearly_collinear_is_refused_as_a_scenario_field(paper_lqr):
    from illusion import scenario_from_dict

    paper_lqr["towers"]["positions"] = [[0.0, 0.0], [50.0, 0.0], [100.0, 1e-4]]
    with pytest.raises(ScenarioError, match="nearly collinear") as info:
        scenario_from_dict(paper_lqr)
    assert info.value.path == "towers.positions"


def test_the_criterion_is_scale_and_translation_free():
    base = np.array([[0.0, 0.0], [50.0, 0.0], [100.0, 1e-3]])  # ratio ~ 5.8e-6: refused
    fat = np.array([[0.0, 0.0], [50.0, 0.0], [100.0, 1.0]])  # ratio ~ 5.8e-3: accepted
    for lam, shift in ((1e-6, 0.0), (1.0, 1e6), (1e6, -3e5)):
        with pytest.raises(InputError, match="nearly collinear"):
            check_general_position(lam * base + shift)
        check_general_position(lam * fat + shift)


def test_coincident_towers_among_many_are_found():
    rng = np.random.default_rng(3)
    towers = rng.uniform(0.0, 100.0, (500, 2))
    towers[417] = towers[23] + 1e-12
    with pytest.raises(InputError, match="towers 23 and 417 coincide"):
        check_general_position(towers)


def test_three_thousand_towers_check_in_linear_time():
    """Before: 13 s for 3,000 towers (a double loop). Now an SVD of the (n, 2) centred matrix
    and a k-d tree: 3,000 and 30,000 towers both well under a second."""
    import time

    check_general_position(PAPER_TOWERS)  # imports scipy.spatial once
    rng = np.random.default_rng(0)
    for n in (3_000, 30_000):
        towers = rng.uniform(0.0, 1000.0, (n, 2))
        start = time.perf_counter()
        check_general_position(towers)
        assert time.perf_counter() - start < 1.0, n


def test_far_receiver_fix_carries_its_round_off():
    """``error_bound`` grows like ``eps D^2 / spread``: at D = 1e5 it is ~1e-6, at 1e7 ~1e-2,
    and the actual error stays below it."""
    sensor = CalibratedSensor(PAPER_TOWERS, np.ones(3))
    eps = np.finfo(float).eps
    for far in (1e3, 1e5, 1e7):
        x = np.array([far, far])
        fix = sensor.trilaterate(sensor.h(x))
        assert fix.point is not None
        assert np.linalg.norm(fix.point - x) <= fix.error_bound
        D2 = 2 * far**2
        assert eps * D2 / 100 <= fix.error_bound <= 1e3 * eps * D2 / 10


def test_empty_preimage_names_the_reading():
    sensor = CalibratedSensor(PAPER_TOWERS, np.array([1.0, 2.0, 1.0]))
    y = sensor.h(np.array([20.0, 30.0]))
    y[1] = 2.5
    assert sensor.trilaterate(y).why == (
        "some measured intensity exceeds its calibration (r > s_c): r^(2) = 2.5 > s_c^(2) = 2.0: "
        "no preimage"
    )
    y[1] = -1.0
    assert "r^(2) = -1.0 is not positive" in sensor.trilaterate(y).why
    y[1] = np.inf
    assert "r^(2) = inf is not finite" in sensor.trilaterate(y).why


def test_thirty_thousand_identical_towers_are_refused_at_once():
    """Identical points defeat a k-d tree (no split): duplicates are found by sorting."""
    import time

    check_general_position(PAPER_TOWERS)
    towers = np.tile([[1.0, 2.0]], (30_000, 1))
    start = time.perf_counter()
    with pytest.raises(InputError, match=r"towers 0 and 1 coincide at \[1.0, 2.0\]"):
        check_general_position(towers)
    assert time.perf_counter() - start < 1.0
    # Two exact duplicates deep in a large random layout: the pair with the smallest index.
    rng = np.random.default_rng(1)
    towers = rng.uniform(0.0, 100.0, (30_000, 2))
    towers[29_000], towers[5_000] = towers[7], towers[10]
    with pytest.raises(InputError, match="towers 7 and 29000 coincide"):
        check_general_position(towers)


def test_exactly_collinear_in_floats_is_collinear():
    towers = 0.1 * np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]) + 1e5
    with pytest.raises(InputError, match="towers are collinear; trilateration needs"):
        check_general_position(towers)


def test_nearly_coincident_towers_in_a_small_layout():
    # 1e-12 apart in a layout 60 wide: below COINCIDENCE_RTOL (1e-9) of its extent.
    towers = np.array([[-5.0, -5.0], [50.0, 10.0], [20.0, 60.0], [0.0, 90.0], [50.0, 10.0 + 1e-12]])
    with pytest.raises(InputError, match="towers 1 and 4 coincide"):
        check_general_position(towers)
    towers[4, 1] = 10.0 + 1e-3  # 1e-3 apart: distinct towers
    check_general_position(towers)
