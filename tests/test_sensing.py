"""Sensor model and trilateration: eq. intensity_calibrated, Prop. circles, Istate_to_intensity."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from illusion import CalibratedSensor, ScenarioError, received_intensity
from illusion.sensing import check_general_position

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
    with pytest.raises(ScenarioError, match=message.replace("[", r"\[").replace("]", r"\]")):
        check_general_position(np.array(towers, dtype=float))


coords = st.floats(-100, 100, allow_nan=False, allow_infinity=False)
point = st.tuples(coords, coords)


@st.composite
def geometries(draw):
    n = draw(st.integers(3, 8))
    towers = np.array(draw(st.lists(point, min_size=n, max_size=n)))
    try:
        check_general_position(towers)
    except ScenarioError:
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
