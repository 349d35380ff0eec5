"""Fuzz: I-state -> intensities -> measurement -> trilateration, against exact arithmetic.

The independent formulation is the textbook one (subtract the first circle from the others,
normal equations, Cramer's rule), evaluated in 60-digit decimal arithmetic on the very floats
the code measured, over scene scales 1e-3..1e6, translations up to 1e6, receivers far from
their towers and nearly collinear layouts. Every answer is either right to its stated bound
(:attr:`illusion.world.sensing.Fix.error_bound`, which the simulator compares with what the run
needs) or the layout is refused by :func:`check_general_position`.
"""

from __future__ import annotations

from decimal import Decimal, localcontext

import numpy as np
from hypothesis import assume, event, example, given, settings
from hypothesis import strategies as st

from illusion import CalibratedSensor, InputError, received_intensity
from illusion.world.sensing import GENERAL_POSITION_RTOL, check_general_position


def exact_preimage(towers: np.ndarray, calibration: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Prop. (circles) in 60-digit arithmetic: rows ``2 (t_i - t_0)^T x = |t_i|^2 - |t_0|^2
    - d_i^2 + d_0^2`` (``d_i^2 = s_c / r - 1``), least squares by the normal equations."""
    with localcontext() as ctx:
        ctx.prec = 60
        t = [[Decimal(float(v)) for v in row] for row in towers]
        d2 = [
            Decimal(float(s)) / Decimal(float(r)) - 1 for s, r in zip(calibration, y, strict=True)
        ]
        rows, rhs = [], []
        for i in range(1, len(t)):
            rows.append([2 * (t[i][0] - t[0][0]), 2 * (t[i][1] - t[0][1])])
            rhs.append(t[i][0] ** 2 + t[i][1] ** 2 - t[0][0] ** 2 - t[0][1] ** 2 - d2[i] + d2[0])
        a = sum(r[0] * r[0] for r in rows)
        b = sum(r[0] * r[1] for r in rows)
        c = sum(r[1] * r[1] for r in rows)
        p = sum(r[0] * v for r, v in zip(rows, rhs, strict=True))
        q = sum(r[1] * v for r, v in zip(rows, rhs, strict=True))
        det = a * c - b * b
        return np.array([float((c * p - b * q) / det), float((a * q - b * p) / det)])


def sigma_ratio(towers: np.ndarray) -> float:
    """``sigma_min / sigma_max`` of the centred towers from the 2x2 scatter matrix's
    eigenvalues in closed form (in decimal arithmetic), independent of numpy's SVD."""
    with localcontext() as ctx:
        ctx.prec = 60
        t = [[Decimal(float(v)) for v in row] for row in towers]
        n = len(t)
        mx = sum(r[0] for r in t) / n
        my = sum(r[1] for r in t) / n
        sxx = sum((r[0] - mx) ** 2 for r in t)
        syy = sum((r[1] - my) ** 2 for r in t)
        sxy = sum((r[0] - mx) * (r[1] - my) for r in t)
        mean, diff = (sxx + syy) / 2, ((sxx - syy) / 2) ** 2 + sxy**2
        root = diff.sqrt()
        lo, hi = mean - root, mean + root
        return 0.0 if hi == 0 else float((max(lo, Decimal(0)) / hi).sqrt())


unit = st.floats(-1.0, 1.0, allow_nan=False)


@st.composite
def scenes(draw):
    n = draw(st.integers(3, 6))
    scale = 10.0 ** draw(st.floats(-3, 6))
    shift = np.array([draw(st.floats(-1e6, 1e6)), draw(st.floats(-1e6, 1e6))])
    flat = 10.0 ** draw(st.floats(-7, 0))  # 1: a fat layout; 1e-7: nearly collinear
    angle = draw(st.floats(0, np.pi))
    base = np.array([[draw(unit), flat * draw(unit)] for _ in range(n)])
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    towers = shift + scale * base @ rot.T
    calibration = np.array([draw(st.floats(0.1, 10.0)) for _ in range(n)])
    far = 10.0 ** draw(st.floats(0, 3))  # the receiver up to 1000 scene sizes away
    iota = shift + scale * far * np.array([draw(unit), draw(unit)])
    omega = shift + scale * far * np.array([draw(unit), draw(unit)])
    return towers, calibration, iota, omega, scale * far


@settings(max_examples=400, deadline=None)
@given(scenes())
def test_round_trip_is_right_to_its_bound_or_the_layout_is_refused(scene):
    towers, calibration, iota, omega, _ = scene
    ratio = sigma_ratio(towers)
    # Keep away from the threshold itself, where decimal and float SVDs may round apart.
    assume(abs(ratio / GENERAL_POSITION_RTOL - 1) > 1e-6)
    try:
        check_general_position(towers)
    except InputError as exc:
        assert exc.path == "towers"
        # Refused only for a reason: coincident (nearly) or ill-conditioned.
        assert ratio < GENERAL_POSITION_RTOL or "coincide" in exc.message
        event("layout refused")
        return
    assert ratio >= GENERAL_POSITION_RTOL
    sensor = CalibratedSensor(towers, calibration)
    s = sensor.intensity_for_istate(iota, omega)
    assume(np.all(np.isfinite(s)) and np.all(s > 0))
    y = received_intensity(towers, s, omega)
    fix = sensor.trilaterate(y)
    # An exact round trip is never read as inconsistent circles (no false "implausible").
    assert fix.point is not None, fix.why
    exact = exact_preimage(towers, calibration, y)
    event(f"fix checked, bound/scene ~ 1e{int(np.floor(np.log10(fix.error_bound / fix.scale)))}")
    # Right to the stated bound, against the exact preimage of what was measured and against
    # the I-state the producer meant.
    assert np.linalg.norm(fix.point - exact) <= fix.error_bound
    assert np.linalg.norm(fix.point - iota) <= fix.error_bound
    # The bound is not vacuous for a well-placed receiver: within the towers' extent it is
    # round-off (<= 1e-9 of the scene) whatever the layout the check lets through. (Below a
    # unit extent the 1 of the law 1 / (1 + d^2) dominates, and digits are really lost.)
    extent = float(np.max(np.linalg.norm(towers - towers.mean(axis=0), axis=1)))
    if np.max(np.linalg.norm(towers - iota, axis=1)) <= 2 * extent and 1.0 <= extent <= 1e3:
        assert fix.error_bound <= 1e-9 * (extent + np.max(np.abs(towers)))


@settings(max_examples=200, deadline=None)
@given(scenes(), st.floats(1e-4, 1e-1), st.integers(0, 5))
# Found by this test: a receiver on a tower of a 5e-4-wide scene; the reading there cannot
# tell its distance below ~sqrt(eps), so a 5e-8 misfit to that circle is round-off.
@example(
    (
        np.array([[0.0005, 0.0], [0.0, 0.0], [0.0, 0.0001]]),
        np.ones(3),
        np.zeros(2),
        np.zeros(2),
        0.001,
    ),
    1e-4,
    0,
)
def test_inconsistent_observations_are_empty(scene, bump, which):
    """A reading whose circles miss each other by far more than round-off is refused."""
    towers, calibration, iota, _, _ = scene
    try:
        sensor = CalibratedSensor(towers, calibration)
    except InputError:
        event("layout refused")
        return
    which %= sensor.n_towers
    d = np.linalg.norm(towers - iota, axis=1)
    extent = float(np.max(np.linalg.norm(towers - towers.mean(axis=0), axis=1)))
    scale = max(extent, float(np.max(d)))
    dd = d.copy()
    dd[which] += bump * scale
    y = calibration / (1.0 + dd**2)
    fix = sensor.trilaterate(y)
    if fix.point is not None:
        # Accepted only if the point returned lies on every circle to the relative tolerance
        # (plus round-off), distances in 60-digit arithmetic.
        with localcontext() as ctx:
            ctx.prec = 60
            x = [Decimal(float(v)) for v in fix.point]
            dist = [
                ((x[0] - Decimal(float(a))) ** 2 + (x[1] - Decimal(float(b))) ** 2).sqrt()
                for a, b in towers
            ]
            d_read = [
                (Decimal(float(c)) / Decimal(float(r)) - 1).sqrt()
                for c, r in zip(calibration, y, strict=True)
            ]
            # What a reading can say of its distance: r rounded in a few (16) steps leaves
            # d^2 = s_c / r - 1 known to 16 eps (1 + d^2), so d only to the width of
            # [d, sqrt(d^2 + 16 eps (1 + d^2))]: ~ sqrt(16 eps) next to a tower, whatever the
            # scene's scale (the law's 1 sets a length unit).
            k = Decimal(16) * Decimal(np.finfo(float).eps)
            resolution = [(v * v + k * (1 + v * v)).sqrt() - v for v in d_read]
            excess = max(
                float(abs(u - v) - w) for u, v, w in zip(dist, d_read, resolution, strict=True)
            )
        assert excess <= 1e-6 * fix.scale + 2 * fix.error_bound + 1e-9 * fix.scale
        event("accepted")
    else:
        event("refused")
        assert "do not meet" in fix.why


def test_thousands_of_seeded_round_trips_are_right_to_their_bound():
    """3,000 seeded scenes (scales 1e-3..1e6, translations 1e6, receivers up to 1e3 scene
    sizes away, layouts from fat to 1e-7 flat): the fix of every exact round trip is within
    its bound of the I-state meant; every refused layout is refused for its conditioning."""
    rng = np.random.default_rng(20261213)
    checked = refused = 0
    for _ in range(3000):
        n = int(rng.integers(3, 7))
        scale = 10.0 ** rng.uniform(-3, 6)
        shift = rng.uniform(-1e6, 1e6, 2)
        flat = 10.0 ** rng.uniform(-7, 0)
        angle = rng.uniform(0, np.pi)
        rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        base = rng.uniform(-1, 1, (n, 2)) * [1.0, flat]
        towers = shift + scale * base @ rot.T
        calibration = rng.uniform(0.1, 10.0, n)
        far = 10.0 ** rng.uniform(0, 3)
        iota = shift + scale * far * rng.uniform(-1, 1, 2)
        omega = shift + scale * far * rng.uniform(-1, 1, 2)
        try:
            sensor = CalibratedSensor(towers, calibration)
        except InputError as exc:
            assert "collinear" in exc.message or "coincide" in exc.message
            refused += 1
            continue
        s = sensor.intensity_for_istate(iota, omega)
        fix = sensor.trilaterate(received_intensity(towers, s, omega))
        assert fix.point is not None, fix.why
        assert np.linalg.norm(fix.point - iota) <= fix.error_bound
        checked += 1
    assert checked > 1000 and refused > 500  # both branches are exercised
