"""The signal laws at their edges: exact arithmetic, round-off bounds and lost precision.

Every map of the three laws (intensity, its inverse, eq. Istate_to_intensity) against the
same formula evaluated in 50-digit decimal arithmetic on the very floats the code used, over
exponents 1e-9..1e3, distances and reference distances 1e-9..1e9 and source intensities
1e-100..1e100 (the calibration range). The chain iota -> s -> r -> d^2 of a run against the
round-off bound the trilateration allows (``CalibratedSensor.distance_roundoff``), and the
fix of an exact chain against its stated bound: never an empty preimage, which would be
round-off reported as an illusion caught. Where float64 cannot resolve a law (an exponent
so small that the intensity all but ignores the distance, a reference distance whose square
underflows, a reading that underflows) the run ends ``numerical`` with a reason that names
the lost precision; the reproducers of issue 19.
"""

from __future__ import annotations

import dataclasses
import math
from decimal import Decimal, localcontext

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from illusion import CalibratedSensor, ScenarioError, load_scenario, received_intensity, simulate
from illusion.cli import main
from illusion.config.build import build_receiver, build_world
from illusion.world.laws import (
    CALIBRATED,
    FREE_SPACE,
    MIN_REFERENCE_DISTANCE,
    SMALLEST_NORMAL,
    LogDistanceLaw,
)
from illusion.world.sensing import (
    EPS,
    PRECISION_FRACTION,
    ROUNDOFF_STEPS,
    law_loses_precision,
)
from illusion.world.universe import Universe

TOWERS = np.array([[-5.0, -5.0], [50.0, 10.0], [20.0, 60.0]])

#: numpy's overflow and underflow warnings of the extreme laws (their results are tested).
pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")


def _exp10(lo: float, hi: float):
    return st.floats(min_value=lo, max_value=hi).map(lambda e: 10.0**e)


lengths = _exp10(-9, 9)
sources = _exp10(-100, 100)
exponents = _exp10(-9, 3)


@st.composite
def laws(draw):
    kind = draw(st.sampled_from(["calibrated", "free-space", "log-distance"]))
    if kind == "calibrated":
        return CALIBRATED
    if kind == "free-space":
        return FREE_SPACE
    return LogDistanceLaw(draw(exponents), draw(lengths))


def D(x: float) -> Decimal:
    return Decimal(float(x))


def exact_attenuation(law, d2: float) -> Decimal:
    """``r / s`` of the law at squared distance ``d2``, in decimal: ``1 / (1 + d^2)``,
    ``1 / d^2`` or ``(max(d^2, d0^2) / d0^2)^(-n/2)`` with the exact ``d0^2``."""
    if law is CALIBRATED:
        return 1 / (1 + D(d2))
    if law is FREE_SPACE:
        return 1 / D(d2)
    d02 = D(law.reference_distance) ** 2
    return (max(D(d2), d02) / d02) ** (-D(law.exponent) / 2)


def _normal(*values: float) -> bool:
    return all(math.isfinite(v) and v >= SMALLEST_NORMAL for v in values)


def _one(f, *args: float) -> float:
    return float(f(*(np.array([a]) for a in args))[0])


# --- each map against exact arithmetic ------------------------------------------------------


@settings(max_examples=300, deadline=None, derandomize=True)
@given(law=laws(), s=sources, d=lengths)
def test_intensity_is_the_exact_law_to_a_few_roundings(law, s, d):
    """``r = s a(d^2)``: the base ``max(d^2, d0^2) / d0^2`` is rounded twice (``d0^2`` and
    the quotient, ``eps`` relative), which the power ``-n/2`` turns into ``(n/2) eps``, plus
    the power's and the product's own roundings: within ``(n/2 + 3) eps``; the paper's law
    and free space round twice and once."""
    r = _one(law.intensity, s, d * d)
    assume(_normal(r))
    with localcontext() as ctx:
        ctx.prec = 50
        exact = D(s) * exact_attenuation(law, d * d)
        rel = abs((D(r) - exact) / exact)
    n = getattr(law, "exponent", 0.0)
    assert rel <= (n / 2 + 3) * EPS


@settings(max_examples=300, deadline=None, derandomize=True)
@given(law=laws(), s=sources, d=lengths, fraction=st.floats(0.0, 1.0))
# Found by this test (hypothesis 6.177.1): 2/n rounded once reached d^2 amplified by
# ln(d^2 / d0^2), 3.8 eps here and 17 eps at d = 1e8 d0, beyond the fix's 16 eps budget.
@example(law=LogDistanceLaw(10**0.5, 0.01), s=1.0, d=1.0, fraction=0.0)
@example(law=LogDistanceLaw(10**0.5, 1e-3), s=1.0, d=1e5, fraction=0.0)
def test_the_inverse_is_exact_to_the_laws_amplification(law, s, d, fraction):
    """``d^2`` of a reading ``r <= s``: ``s / r - 1``, ``s / r`` or ``d0^2 (s / r)^(2/n)``
    in decimal on the same ``r``. The quotient's rounding reaches ``d^2`` amplified by the
    law's ``r |d(d^2)/dr| / (offset + d^2)`` (``2/n`` for log-distance), and nothing grows
    with the distance: within ``3 eps a (offset + d^2)``."""
    r = _one(law.intensity, s, d * d) if fraction == 0.0 else s * fraction
    assume(_normal(r) and r <= s)
    d2 = _one(law.squared_distance, s, r)
    assume(math.isfinite(d2))
    with localcontext() as ctx:
        ctx.prec = 50
        q = D(s) / D(r)
        if law is CALIBRATED:
            exact = q - 1
        elif law is FREE_SPACE:
            exact = q
        else:
            exact = D(law.reference_distance) ** 2 * q ** (2 / D(law.exponent))
        error = abs(D(d2) - exact)
        allowed = 3 * D(EPS) * D(law.amplification) * (D(law.offset) + exact)
    assert error <= allowed


@settings(max_examples=300, deadline=None, derandomize=True)
@given(law=laws(), s=sources, d_true=lengths, d_believed=lengths)
def test_source_for_is_the_exact_ratio_of_attenuations(law, s, d_true, d_believed):
    """Eq. (Istate_to_intensity), ``s' = s a(d_believed^2) / a(d_true^2)``: two
    attenuations of ``(n/2 + 1) eps`` each and two roundings, within ``(n + 4) eps``."""
    s_new = _one(law.source_for, s, d_true**2, d_believed**2)
    assume(_normal(s_new))
    with localcontext() as ctx:
        ctx.prec = 50
        exact = D(s) * exact_attenuation(law, d_believed**2) / exact_attenuation(law, d_true**2)
        rel = abs((D(s_new) - exact) / exact)
    n = getattr(law, "exponent", 0.0)
    assert rel <= (n + 4) * EPS


@settings(max_examples=400, deadline=None, derandomize=True)
@given(law=laws(), s=sources, d_true=lengths, d_believed=lengths)
def test_a_runs_chain_is_within_the_round_off_the_trilateration_allows(law, s, d_true, d_believed):
    """iota -> s' (eq. Istate_to_intensity) -> r (eq. extr_sensor_map) -> d^2 in float64,
    wherever the run would go on (every value normal, the law resolved), against what the
    receiver should perceive: the believed squared distance (``d0^2`` within the flat disc
    of log-distance, the law's float ``d0^2``: its rounding is the law's parameter, the same
    at both ends). The error is below the bound the trilateration allows for that distance,
    ``ROUNDOFF_STEPS eps a (offset + d^2)``."""
    sensor = CalibratedSensor(TOWERS, np.full(3, s), law=law)
    assume(law_loses_precision(law) is None)
    dt2, db2 = d_true**2, d_believed**2
    s_new = _one(law.source_for, s, dt2, db2)
    r = _one(law.intensity, s_new, dt2)
    assume(_normal(s_new, r) and _normal(r / s_new, r / s))
    d2 = _one(law.squared_distance, s, r)
    assume(math.isfinite(d2))
    target = max(db2, law.reference_distance**2) if isinstance(law, LogDistanceLaw) else db2
    bound = float(sensor.distance_roundoff(np.array([d2]))[0])
    assert abs(d2 - target) <= bound


@st.composite
def scenes(draw):
    """The paper's towers scaled (1e-3..1e6) with a receiver within 10 scene sizes, and a
    law: log-distance with exponents 1e-9..10 and ``d0`` up to a tenth of the scene."""
    scale = 10.0 ** draw(st.floats(-3, 6))
    towers = TOWERS * scale
    unit = st.floats(-1.0, 1.0)
    far = 10.0 ** draw(st.floats(0, 1))
    iota = scale * far * 60 * np.array([draw(unit), draw(unit)])
    omega = scale * far * 60 * np.array([draw(unit), draw(unit)])
    kind = draw(st.sampled_from(["calibrated", "free-space", "log-distance"]))
    if kind == "calibrated":
        law = CALIBRATED
    elif kind == "free-space":
        law = FREE_SPACE
    else:
        law = LogDistanceLaw(10.0 ** draw(st.floats(-9, 1)), scale * 10.0 ** draw(st.floats(-9, 0)))
    calibration = np.array([10.0 ** draw(st.floats(-100, 100)) for _ in range(3)])
    return towers, calibration, iota, omega, law


@settings(max_examples=200, deadline=None, derandomize=True)
@given(scenes())
def test_an_exact_chain_is_never_read_as_caught(scene):
    """The producer's intensities for ``iota`` read at ``omega`` by the same law: the fix is
    ``iota`` to its stated bound, or float64 lost the precision (``Fix.lost``, a numerical
    end), never an empty preimage (an illusion caught that is round-off). A believed point
    within ``d0`` of a tower is left out: the flat law cannot produce it (documented)."""
    towers, calibration, iota, omega, law = scene
    sensor = CalibratedSensor(towers, calibration, law=law)
    d0 = getattr(law, "reference_distance", 0.0)
    assume(np.min(np.linalg.norm(towers - iota, axis=1)) > d0 * (1 + 1e-6))
    with np.errstate(all="ignore"):
        s = sensor.intensity_for_istate(iota, omega)
        y = received_intensity(towers, s, omega, law)
    world = Universe(towers=towers, position=omega, intensity=s, law=law)
    try:
        world.sensor_map()
    except Exception as exc:  # the world's reading underflowed: the loop ends numerical
        assert "underflows float64" in str(exc)
        return
    assume(np.all(np.isfinite(s)) and np.all(np.isfinite(y)))
    fix = sensor.trilaterate(y)
    if fix.lost is not None:
        assert fix.point is None and fix.why == fix.lost
        return
    assert fix.point is not None, fix.why
    assert np.linalg.norm(fix.point - iota) <= fix.error_bound


def test_the_law_is_lost_exactly_where_its_round_off_leaves_the_first_order():
    """``ROUNDOFF_STEPS eps 2/n > PRECISION_FRACTION`` for ``n`` below ``7.1e-12``, and a
    reference distance whose square is not a normal number: both named."""
    edge = 2 * ROUNDOFF_STEPS * EPS / PRECISION_FRACTION
    assert law_loses_precision(LogDistanceLaw(edge * 1.01, 1.0)) is None
    why = law_loses_precision(LogDistanceLaw(edge * 0.99, 1.0))
    assert why is not None and "exponent n = 7.03437e-12" in why and "every distance is lost" in why
    assert law_loses_precision(LogDistanceLaw(2.0, MIN_REFERENCE_DISTANCE * 1.01)) is None
    why = law_loses_precision(LogDistanceLaw(2.0, MIN_REFERENCE_DISTANCE * 0.99))
    assert why is not None and "is not a normal float64" in why
    assert MIN_REFERENCE_DISTANCE == pytest.approx(math.sqrt(2.2250738585072014e-308))
    for law in (CALIBRATED, FREE_SPACE, LogDistanceLaw(1e-6, 1e-100), LogDistanceLaw(10, 1e9)):
        assert law_loses_precision(law) is None


def test_a_reading_that_underflowed_is_lost_and_one_above_calibration_is_caught():
    sensor = CalibratedSensor(TOWERS, np.ones(3), law=LogDistanceLaw(2.0, 1.0))
    y = sensor.h(np.array([20.0, 30.0]))
    for tiny in (0.0, 1e-310):
        z = y.copy()
        z[1] = tiny
        fix = sensor.trilaterate(z)
        assert fix.point is None and fix.lost is not None
        assert f"r^(2) = {tiny!r} underflows float64" in fix.lost
    z = y.copy()
    z[0], z[1] = 0.0, 2.0  # tower 2 reads above its calibration: caught whatever tower 1 says
    fix = sensor.trilaterate(z)
    assert fix.lost is None and "exceeds its calibration" in fix.why
    # An attenuation r / s_c that is subnormal although r is not.
    big = CalibratedSensor(TOWERS, np.full(3, 1e100), law=FREE_SPACE)
    fix = big.trilaterate(np.array([1e-250, 1e-250, 1e-250]))
    assert fix.lost is not None and "attenuation r^(1) / s_c^(1)" in fix.lost


# --- issue 19's reproducers ------------------------------------------------------------


def _both(scenario):
    """The reference run and the compiled one: the same outcome, stages and reason."""
    ref = simulate(scenario, engine="reference")
    ours = simulate(scenario, engine="compiled")
    assert (ours.outcome, ours.stages, ours.reason) == (ref.outcome, ref.stages, ref.reason)
    return ref, ours


@pytest.mark.parametrize(
    "name", ["paper-lqr", "paper-mpc", "paper-mpc-motion-aware", "paper-lqr-vs-advanced"]
)
def test_free_space_with_the_robot_on_a_tower_is_numerical_in_both_engines(name):
    """Was ``ZeroDivisionError`` in the compiled kernel: the reading there is ``s / 0``."""
    scenario = load_scenario(name)
    tower = list(scenario.towers.positions[0])
    scenario = scenario.with_changes(
        {"world.law": "free-space", "receiver.start": tower}, warn=False
    )
    ref, ours = _both(scenario)
    assert ref.outcome.value == "numerical" and "y[0] = inf" in ref.reason
    assert ours.engine == "handed-back" and ref.engine == "reference"


def _with_law(name: str, law):
    """The shipped scenario under log-distance, its receiver and its world given ``law``
    through the Python API (which constructs laws the scenario file refuses)."""
    scenario = load_scenario(name).with_changes({"world.law": "log-distance"}, warn=False)
    rx = build_receiver(scenario)
    rx = dataclasses.replace(rx, sensor=dataclasses.replace(rx.sensor, law=law))
    return scenario, rx, dataclasses.replace(build_world(scenario, rx), law=law)


def _refused(name: str, field: str, value: float) -> str:
    with pytest.raises(ScenarioError) as info:
        load_scenario(name).with_changes(
            {"world.law": "log-distance", f"world.{field}": value}, warn=False
        )
    assert info.value.path == f"world.{field}"
    return info.value.message


def test_a_reference_distance_whose_square_underflows_is_refused_and_numerical_in_the_api():
    """Was ``ZeroDivisionError`` (compiled) and ``implausible`` (reference): ``d0 = 1e-300``
    squares to 0, every reading underflows to 0. A scenario file is refused at load; a law
    built through the API ends the run ``numerical`` in both engines."""
    assert "d0^2 = 0 is not a normal float64" in _refused("paper-mpc", "reference_distance", 1e-300)
    scenario, rx, world = _with_law("paper-lqr", LogDistanceLaw(reference_distance=1e-300))
    ref = simulate(scenario, receiver=rx, world=world, engine="reference")
    auto = simulate(scenario, receiver=rx, world=world)
    assert (auto.outcome, auto.stages, auto.reason) == (ref.outcome, ref.stages, ref.reason)
    assert ref.outcome.value == "numerical"
    assert ref.reason.startswith("precision lost at stage 1: the world's reading of tower 1")
    assert "r^(1) = 0.0, below 2.23e-308" in ref.reason and "d0 = 1e-300" in ref.reason
    assert auto.engine == "handed-back"


def test_an_exponent_that_flattens_the_law_is_refused_and_numerical_not_caught_in_the_api():
    """Was ``implausible`` at stage 1 with the towers honest (the circles "do not meet"):
    ``n = 1e-300`` makes every reading ``s`` to the last digit. Refused at load below the
    smallest exponent float64 keeps a digit with, ``2 x 16 eps / 1e-3 = 7.1e-12``."""
    smallest = 2 * 16 * np.finfo(float).eps / 1e-3
    assert "2/n = 2e+300-fold" in _refused("paper-mpc", "exponent", 1e-300)
    _refused("paper-mpc", "exponent", smallest * 0.99)
    load_scenario("paper-mpc").with_changes(
        {"world.law": "log-distance", "world.exponent": smallest * 1.01}, warn=False
    )
    for name in ("paper-lqr", "noise-naive"):  # the trilateration and the ML fix
        scenario, rx, world = _with_law(name, LogDistanceLaw(exponent=1e-300))
        ref = simulate(scenario, receiver=rx, world=world, engine="reference")
        auto = simulate(scenario, receiver=rx, world=world)
        assert (auto.outcome, auto.reason) == (ref.outcome, ref.reason)
        assert ref.outcome.value == "numerical" and ref.stages == 0
        assert "exponent n = 1e-300 amplifies the readings' round-off 2/n = 2e+300-fold" in (
            ref.reason
        )


def test_a_small_exponent_names_the_law_when_the_bound_exceeds_the_tolerance():
    """``n = 1e-9``: the law keeps digits (``16 eps 2e9 = 7e-6`` relative) but the fix's
    bound (6.1e-4 at the paper's start) exceeds ``1e-3 x 0.005``: numerical, naming the
    law beside the layout."""
    scenario = load_scenario("paper-lqr").with_changes(
        {"world.law": "log-distance", "world.exponent": 1e-9}, warn=False
    )
    ref, _ = _both(scenario)
    assert ref.outcome.value == "numerical" and "precision lost at stage 1" in ref.reason
    assert "exponent n = 1e-09 amplifies the readings' round-off 2/n = 2e+09-fold" in ref.reason


def test_a_kalman_scene_whose_readings_underflow_is_refused_in_one_line(tmp_path, capsys):
    """Was ``implausible`` (exit 0) with ``r^(1) = np.float64(0.0)`` in its message: refused
    at load now, ``check`` as ``run``, one line; through the API ``numerical``."""
    scenario, rx, world = _with_law("noise-naive", LogDistanceLaw(reference_distance=1e-300))
    ref = simulate(scenario, receiver=rx, world=world, engine="reference")
    assert ref.outcome.value == "numerical" and "np.float64" not in ref.reason
    assert "the world's reading of tower 1 underflows float64: r^(1) = 0.0" in ref.reason
    toml = tmp_path / "naive.toml"
    toml.write_text(_toml_of("noise-naive", {"law": "log-distance", "reference_distance": 1e-300}))
    for command in (["check", str(toml)], ["run", str(toml), "--out", str(tmp_path / "out")]):
        assert main(command) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"error: {toml}: world.reference_distance: ")
        assert "np.float64" not in err[0]
    assert not (tmp_path / "out").exists()


def _toml_of(name: str, world: dict) -> str:
    """A shipped scenario's TOML with keys added to its ``[world]`` table."""
    from tests.conftest import SCENARIOS

    lines = (SCENARIOS / f"{name}.toml").read_text().splitlines()
    out = []
    for line in lines:
        if line.startswith("name = "):
            line = 'name = "naive"'
        out.append(line)
        if line.strip() == "[world]":
            out += [f"{k} = {v!r}" if not isinstance(v, str) else f'{k} = "{v}"'
                    for k, v in world.items()]  # fmt: skip
    return "\n".join(out) + "\n"


@pytest.mark.parametrize("start", [[-5.0, -5.0], [-4.7, -5.0], [-5.0, -4.0]])
def test_a_start_within_d0_is_located_by_the_flat_disc(start):
    """Was ``implausible`` at stage 1 with the robot on tower 1 or 0.3 from it: a reading of
    ``s`` itself was read as the circle of radius ``d0``. It says "within d0": tower 1's
    disc, which with the circles of towers 2 and 3 leaves the one point. The run is the
    paper's law's from that start (the same stages and I-states), the compiled kernel
    handing the flat reading back. At ``d0`` exactly (the disc's edge, read as ``s``) the
    circle was right, and the disc still is."""
    changes = {"receiver.start": start}
    base = simulate(load_scenario("paper-lqr").with_changes(changes, warn=False))
    changes["world.law"] = "log-distance"
    ref, ours = _both(load_scenario("paper-lqr").with_changes(changes, warn=False))
    assert (ref.outcome.value, ref.stages) == ("terminated", base.stages) == ("terminated", 29)
    np.testing.assert_allclose(ref.istates, base.istates, rtol=1e-9, atol=1e-9)
    assert ours.engine == "handed-back"
    law = LogDistanceLaw(2.0, 1.0)
    assert law.flat(np.ones(3), np.array([1.0, 1.0 - 1e-13, 0.5])).tolist() == [True, True, False]
    assert not CALIBRATED.flat(np.ones(2), np.ones(2)).any()


def test_a_law_parameter_of_another_law_is_refused_for_that_not_for_its_value():
    """Found in review: ``exponent = 1e-300`` under the paper's law was refused for its
    precision, ``exponent = 3`` for belonging to log-distance only: one reason, the first."""
    for value in (1e-300, 3.0):
        message = _refused_under("calibrated", value)
        assert (
            message
            == "only the 'log-distance' law has 'exponent' (this section's law is 'calibrated')"
        )


def _refused_under(law: str, exponent: float) -> str:
    with pytest.raises(ScenarioError) as info:
        load_scenario("paper-lqr").with_changes(
            {"world.law": law, "world.exponent": exponent}, warn=False
        )
    assert info.value.path == "world.exponent"
    return info.value.message
