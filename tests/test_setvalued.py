"""The set-valued receiver (bounded noise): every claim checked another way.

* the truth lies in the I-state at every stage of honest noisy runs (bounded world noise of
  the receiver's bound, no motion noise, ``0 in Theta``), and the gate does cut;
* the polygon is sandwiched point by point, on Monte Carlo samples whose membership is
  decided from the law's intensities directly (not from its inverse) and, for the gate, from
  a box test against the previous polygon (not from the Minkowski sum):
  ``exact cap gate  subset  polygon  subset  (annuli grown by excess) cap gate``; its area lies
  between the Monte Carlo areas of the two;
* the Minkowski sum against the box test and, for convex pieces, the mixed-area formula;
* emptiness (inconsistent readings, a spoofed jump beyond ``Theta``) and its reasons; the
  paper's LQR caught, the paper's MPC (planning against the receiver's box gate) not;
* scale: a free-space scene at scales 1e-3 .. 1e6 gives the same I-states in proportion; the
  paper's law contains the truth at every scale;
* bad input.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from illusion.config.scenario import load_scenario, scenario_from_dict
from illusion.errors import InputError, ScenarioError
from illusion.istate import Empty
from illusion.loop import simulate
from illusion.receivers.setvalued import (
    BoundedSet,
    SetValuedReceiver,
    annulus_radii,
    minkowski_box,
    pocket_depth,
    simplify_outer,
)
from illusion.world.laws import CALIBRATED, LogDistanceLaw
from illusion.world.noise import NO_NOISE, BoundedRelative, LogNormal
from illusion.world.sensing import CalibratedSensor

TOWERS = np.array([[-5.0, -5.0], [50.0, 10.0], [20.0, 60.0]])


def scenario(
    policy: str = "none",
    bound: float = 0.01,
    theta: float | None = 1.0,
    stages: int = 40,
    seed: int = 0,
    tolerance: float = 1e-6,
    scale: float = 1.0,
    law: str = "calibrated",
):
    """The paper's motion-aware MPC scene with bounded noise and the set-valued receiver."""
    d = load_scenario("paper-mpc-motion-aware").to_dict()
    d["world"]["noise"] = {"kind": "bounded", "bound": bound}
    d["world"]["law"] = law
    d["receiver"]["model"] = "set-valued"
    d["receiver"]["disturbance"] = None if theta is None else [[-theta * scale, theta * scale]] * 2
    for key in ("goal", "start"):
        d["receiver"][key] = [v * scale for v in d["receiver"][key]]
    d["towers"]["positions"] = [[v * scale for v in t] for t in d["towers"]["positions"]]
    d["producer"]["goal"] = [v * scale for v in d["producer"]["goal"]]
    d["producer"]["policy"] = policy
    if policy != "mpc":
        d["producer"].pop("horizon", None)
        d["producer"].pop("solver", None)
    d["run"].update(tolerance=tolerance * scale, max_stages=stages, seed=seed)
    return scenario_from_dict(d)


def records(s):
    out = []
    run = simulate(s, observers=[out.append])
    return run, out


def sensor(bound: float = 0.05, law=CALIBRATED, towers=TOWERS) -> CalibratedSensor:
    return CalibratedSensor(
        towers, np.ones(len(towers)), law=law, noise=BoundedRelative(bound=bound)
    )


def receiver(bound: float = 0.05, theta: float | None = 0.5, **kw) -> SetValuedReceiver:
    disturbance = None if theta is None else np.array([[-theta, theta], [-theta, theta]])
    return SetValuedReceiver(
        sensor(bound, **kw), 0.3, np.array([40.0, 40.0]), disturbance=disturbance
    )


def exact_member(sens: CalibratedSensor, y: np.ndarray, pts: np.ndarray, grow=0.0):
    """Exact membership of (SV)'s annuli from the law's intensity at each point (the forward
    map, not the inverse the receiver uses); ``grow`` widens each annulus by that distance."""
    b = sens.noise.bound
    d = np.sqrt(((pts[:, None, :] - sens.towers[None]) ** 2).sum(axis=2))
    ok = np.ones(len(pts), dtype=bool)
    for i in range(sens.n_towers):
        s = sens.calibration[i]
        near = sens.law.intensity(s, np.maximum(d[:, i] - grow, 0.0) ** 2)
        far = sens.law.intensity(s, (d[:, i] + grow) ** 2)
        # some distance within grow of d_i reads an exact intensity in [y/(1+b), y/(1-b)]
        ok &= (near >= y[i] / (1 + b)) & (far <= y[i] / (1 - b))
    return ok


def in_gate(prev: BoundedSet, u: np.ndarray, theta: np.ndarray, pts: np.ndarray, grow=0.0):
    """``x in prev (+) Theta + u`` iff the box ``x - u - Theta`` meets ``prev`` (a box test,
    independent of the Minkowski construction); ``grow`` widens the box by that."""
    lo = pts - u - theta[:, 1] - grow
    hi = pts - u - theta[:, 0] + grow
    boxes = shapely.box(lo[:, 0], lo[:, 1], hi[:, 0], hi[:, 1])
    return shapely.intersects(boxes, prev.shape)


def noisy(sens, x, rng):
    d2 = ((sens.towers - x) ** 2).sum(axis=1)
    exact = sens.law.intensity(sens.calibration, d2)
    return sens.noise.sample(exact, rng)


def sandwich(sens, y, istate, rng, prev=None, u=None, theta=None, n=40_000):
    """Monte Carlo check of exact cap gate subset polygon subset grown cap gate, in a box
    around the polygon (grown by 50 %); returns (polygon area, exact area, grown area, se)."""
    x0, y0, x1, y1 = istate.shape.bounds
    w, h = x1 - x0, y1 - y0
    lo = np.array([x0 - 0.25 * w, y0 - 0.25 * h])
    span = np.array([1.5 * w, 1.5 * h])
    pts = lo + span * rng.random((n, 2))
    exact = exact_member(sens, y, pts)
    grown = exact_member(sens, y, pts, grow=istate.excess * (1 + 1e-9))
    if prev is not None:  # the gate may be the previous set's hull's, within resolution x D
        exact &= in_gate(prev, u, theta, pts)
        x0, y0, x1, y1 = prev.shape.bounds
        grown &= in_gate(prev, u, theta, pts, grow=2.5e-4 * math.hypot(x1 - x0, y1 - y0))
    inside = shapely.contains_xy(istate.shape, pts[:, 0], pts[:, 1])
    assert not np.any(exact & ~inside), "a point of the exact set is outside the polygon"
    assert not np.any(inside & ~grown), "a point of the polygon is beyond the stated excess"
    box_area = float(span.prod())
    p_exact, p_grown = exact.mean(), grown.mean()
    se = box_area * math.sqrt(max(p_grown * (1 - p_grown), 1.0 / n) / n)
    return istate.area, box_area * p_exact, box_area * p_grown, se


# -- the truth is in the I-state ------------------------------------------------------------


@pytest.mark.parametrize(("bound", "theta", "seed"), [(0.01, 1.0, 1), (0.05, 0.05, 2)])
def test_truth_in_every_istate_of_honest_runs(bound, theta, seed):
    run, recs = records(scenario(bound=bound, theta=theta, stages=40, seed=seed))
    assert run.outcome.value == "budget"
    assert len(recs) == 41
    for r in recs:
        assert isinstance(r.istate, BoundedSet)
        assert r.istate.contains(r.position, 0.0), r.stage
        assert r.istate.contains(r.istate.estimate, 0.0)
    # the gate cut: some stage's set is smaller than its readings' annuli alone; with the
    # wide Theta it never does, the two polygons differing by their excesses only
    rx = run.receiver
    alone = [rx.itf(None, None, r.measurement) for r in recs[1:]]
    ratios = [r.istate.area / a.area for r, a in zip(recs[1:], alone, strict=True)]
    if theta < 0.1:
        assert min(ratios) < 0.8
    else:
        for ratio, a, r in zip(ratios, alone, recs[1:], strict=True):
            slack = a.shape.length * (a.excess + r.istate.excess) / a.area
            assert 1 - slack <= ratio <= 1 + slack, (ratio, slack)


def test_truth_inside_over_many_seeded_draws_with_gate():
    """Stage by stage, outside the loop: 300 stages of a robot moving honestly, Theta tight."""
    rx = receiver(bound=0.08, theta=0.02)
    rng = np.random.default_rng(5)
    x = np.array([20.0, 30.0])
    prev, u = None, None
    for _ in range(300):
        istate = rx.itf(prev, u, noisy(rx.sensor, x, rng))
        assert isinstance(istate, BoundedSet)
        assert istate.contains(x, 0.0)
        u = 0.3 * (np.array([40.0, 40.0]) - istate.estimate)
        u = np.clip(u, -0.5, 0.5)
        x = x + u
        prev = istate


# -- the polygon against the exact set -------------------------------------------------------


@pytest.mark.parametrize(
    ("bound", "towers", "x"),
    [
        (0.01, TOWERS, [20.0, 30.0]),  # the paper's scene: a small curved quadrilateral
        (0.2, TOWERS, [20.0, 30.0]),  # wide annuli: a large non-convex set
        (0.05, np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.3]]), [8.0, 3.0]),  # two pieces
        (0.1, np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]]), [1.0, 1.0]),  # inside the towers
    ],
)
def test_polygon_sandwich_and_area_first_stage(bound, towers, x):
    rng = np.random.default_rng(11)
    rx = SetValuedReceiver(sensor(bound, towers=towers), 0.3, np.zeros(2))
    y = noisy(rx.sensor, np.array(x), rng)
    istate = rx.itf(None, None, y)
    area, exact, grown, se = sandwich(rx.sensor, y, istate, rng)
    assert exact - 4 * se <= area <= grown + 4 * se
    assert abs(area - exact) <= 0.01 * exact + 4 * se  # the stated accuracy, in area
    # the Chebyshev centre: inside, its radius the distance to the boundary, and no sampled
    # point of the polygon deeper than that (to the centre's tolerance, 1 % of the diagonal)
    c = shapely.Point(*istate.estimate)
    assert istate.shape.contains(c)
    assert math.isclose(istate.inradius, shapely.distance(c, istate.shape.boundary), rel_tol=1e-9)
    pts = shapely.points(rng.uniform(istate.shape.bounds[:2], istate.shape.bounds[2:], (4000, 2)))
    pts = pts[shapely.contains(istate.shape, pts)]
    deepest = shapely.distance(pts, istate.shape.boundary).max()
    x0, y0, x1, y1 = istate.shape.bounds
    assert deepest <= istate.inradius + 0.01 * math.hypot(x1 - x0, y1 - y0)
    if towers is not TOWERS and towers[2, 1] == 0.3:
        assert len(istate.outlines()) == 2  # the mirror images about the towers' line
        for ring in istate.outlines():
            assert ring.shape[1] == 2 and np.array_equal(ring[0], ring[-1])


def test_polygon_sandwich_with_gate_and_area():
    """Stage 2 with a tight Theta, the gate cutting: the gate from a box test of the previous
    polygon, independent of the Minkowski sum."""
    rng = np.random.default_rng(3)
    rx = receiver(bound=0.05, theta=0.05)
    x = np.array([20.0, 30.0])
    first = rx.itf(None, None, noisy(rx.sensor, x, rng))
    u = np.array([0.4, -0.2])
    y = noisy(rx.sensor, x + u, rng)
    second = rx.itf(first, u, y)
    alone = rx.itf(None, None, y)
    assert second.area < 0.9 * alone.area  # the gate cuts
    area, exact, grown, se = sandwich(rx.sensor, y, second, rng, first, u, rx.disturbance)
    assert exact - 4 * se <= area <= grown + 4 * se
    assert abs(area - exact) <= 0.01 * exact + 4 * se


def test_annulus_radii_against_the_laws_formulas():
    b = 0.1
    y = np.array([0.02, 0.5, 0.95])
    inner, outer = annulus_radii(sensor(b), y)
    np.testing.assert_allclose(outer, 1.0 / (y / (1 + b)) - 1, rtol=1e-14)
    # 0.95 / 0.9 > s = 1: the tower itself reads less, the annulus is a disc
    np.testing.assert_allclose(inner, [1 / (0.02 / 0.9) - 1, 1 / (0.5 / 0.9) - 1, 0.0])
    # 1.2 / 1.1 > s = 1: no point reads it, the annulus is empty
    why = annulus_radii(sensor(b), np.array([0.02, 0.5, 1.2]))
    assert isinstance(why, str) and why.startswith("annulus 3 is empty")
    # log-distance (n = 3, d0 = 2): flat inside d0, so a reading near s is the disc
    law = LogDistanceLaw(3.0, 2.0)
    inner, outer = annulus_radii(sensor(b, law=law), np.array([1.0, 0.1, 0.01]))
    assert inner[0] == 0.0
    np.testing.assert_allclose(outer[0], 4.0 * (1.1) ** (2 / 3), rtol=1e-14)
    np.testing.assert_allclose(inner[1:], 4.0 * (np.array([0.1, 0.01]) / 0.9) ** (-2 / 3))
    np.testing.assert_allclose(outer[1:], 4.0 * (np.array([0.1, 0.01]) / 1.1) ** (-2 / 3))
    for bad in (0.0, -1.0, float("nan")):
        why = annulus_radii(sensor(b), np.array([0.1, bad, 0.1]))
        assert isinstance(why, str) and "r^(2)" in why


# -- the Minkowski sum and the simplification -------------------------------------------------


def test_minkowski_box_against_box_test_and_mixed_area():
    rng = np.random.default_rng(7)
    low, high = np.array([-0.3, -0.1]), np.array([0.2, 0.4])
    w, h = high - low
    # non-convex, with a hole, and in two pieces
    star = shapely.Polygon(
        [
            (math.cos(a) * (1 + 0.6 * (j % 2)), math.sin(a) * (1 + 0.6 * (j % 2)))
            for j, a in enumerate(np.linspace(0, 2 * math.pi, 14, endpoint=False))
        ]
    )
    ring = shapely.Point(5, 0).buffer(1.0).difference(shapely.Point(5, 0).buffer(0.6))
    shape = shapely.union_all([star, ring])
    total = minkowski_box(shape, low, high)
    pts = rng.uniform([-3, -3], [8, 3], (30_000, 2))
    boxes = shapely.box(*(pts - high).T, *(pts - low).T)
    expected = shapely.intersects(boxes, shape)
    got = shapely.contains_xy(total, pts[:, 0], pts[:, 1])
    edge = shapely.distance(shapely.points(pts), total.boundary) < 1e-9
    assert np.array_equal(expected[~edge], got[~edge])
    assert (expected != got).sum() == 0
    # convex: area(P (+) B) = A + w ext_y + h ext_x + w h
    hexagon = shapely.Polygon([(0, 0), (2, -1), (4, 0), (4, 2), (2, 3), (0, 2)])
    x0, y0, x1, y1 = hexagon.bounds
    area = hexagon.area + w * (y1 - y0) + h * (x1 - x0) + w * h
    assert math.isclose(minkowski_box(hexagon, low, high).area, area, rel_tol=1e-12)


def test_pocket_depth_and_the_hull_shortcut():
    rng = np.random.default_rng(8)
    # a square with a V notch 0.3 deep: the hull reaches 0.3 beyond it
    notch = shapely.Polygon([(0, 0), (1, 0), (1, 1), (0.5, 0.7), (0, 1)])
    assert math.isclose(pocket_depth(notch, notch.convex_hull), 0.3, rel_tol=1e-12)
    square = shapely.box(0, 0, 1, 1)
    assert pocket_depth(square, square.convex_hull) == 0.0
    # a thin annular arc: the hull's excess, measured on its densified boundary
    arc = shapely.Point(0, 0).buffer(30.0, 256).difference(shapely.Point(0, 0).buffer(29.7, 256))
    arc = arc.intersection(shapely.box(20.0, 20.0, 21.0, 22.0))
    hull = arc.convex_hull
    depth = pocket_depth(arc, hull)
    edge = shapely.segmentize(hull.exterior, 1e-3)
    far = shapely.distance(shapely.points(np.asarray(edge.coords)), arc).max()
    assert far <= depth * (1 + 1e-9) and far >= 0.5 * depth
    low, high = np.array([-0.5, -0.5]), np.array([0.5, 0.5])
    exact = minkowski_box(arc, low, high)
    quick = minkowski_box(arc, low, high, tol=depth)
    assert quick.covers(exact)
    assert shapely.hausdorff_distance(quick, exact, densify=0.01) <= depth * (1 + 1e-6)
    assert quick.area - exact.area <= quick.length * depth
    pts = rng.uniform([19, 19], [22, 23], (5000, 2))
    assert not np.any(shapely.contains_xy(exact, *pts.T) & ~shapely.contains_xy(quick, *pts.T))


def test_simplify_outer_keeps_every_point():
    rng = np.random.default_rng(2)
    angles = np.sort(rng.uniform(0, 2 * math.pi, 600))
    radii = 1 + 0.002 * rng.standard_normal(600)  # detail below the tolerance
    shape = shapely.Polygon(np.column_stack([radii * np.cos(angles), radii * np.sin(angles)]))
    shape = shape.buffer(0).difference(shapely.box(0.5, -0.2, 2.0, 0.2))  # non-convex
    simpler = simplify_outer(shape, 0.01)
    assert shapely.get_num_coordinates(simpler) < shapely.get_num_coordinates(shape) / 3
    assert simpler.covers(shape)
    pts = rng.uniform(-1.3, 1.3, (20_000, 2))
    inside = shapely.contains_xy(shape, pts[:, 0], pts[:, 1])
    assert shapely.contains_xy(simpler, pts[inside, 0], pts[inside, 1]).all()
    # grown by 0.01, simplified by 0.01: within 0.02 (+ a mitre) of the set
    assert shapely.hausdorff_distance(simpler, shape, densify=0.05) <= 0.03


# -- emptiness: inconsistent readings, spoofed jumps; the paper's producers -----------------


def test_inconsistent_readings_empty_naming_the_annulus():
    rx = receiver(bound=0.01)
    d2 = ((TOWERS - np.array([20.0, 30.0])) ** 2).sum(axis=1)
    y = 1.0 / (1.0 + d2)
    y[2] *= 1.5  # tower 3 reads 50 % high: no position within 1 %
    out = rx.itf(None, None, y)
    assert isinstance(out, Empty)
    assert out.why.startswith("annulus 3 (tower 3") and "does not meet annuli 1, 2" in out.why


@pytest.mark.parametrize("theta", [0.5, 0.05])
def test_spoofed_jump_beyond_theta_is_caught_within_is_not(theta):
    rng = np.random.default_rng(0)
    rx = receiver(bound=0.01, theta=theta)
    x = np.array([20.0, 30.0])
    first = rx.itf(None, None, noisy(rx.sensor, x, rng))
    u = np.array([1.0, 1.0])
    # a fake position the producer makes the robot read, beyond the gate by 3 set widths
    x0, y0, x1, y1 = first.shape.bounds
    jump = theta + 3.0 * max(x1 - x0, y1 - y0)
    caught = rx.itf(first, u, noisy(rx.sensor, x + u + np.array([jump, 0.0]), rng))
    assert isinstance(caught, Empty)
    assert "motion gate" in caught.why
    kept = rx.itf(first, u, noisy(rx.sensor, x + u + np.array([0.8 * theta, 0.0]), rng))
    assert isinstance(kept, BoundedSet)


def test_paper_lqr_is_caught_and_paper_mpc_is_not():
    run, recs = records(scenario("lqr", bound=0.01, theta=0.2, stages=50, tolerance=0.5))
    assert run.outcome.value == "implausible"
    assert len(recs) == 2 and "motion gate" in run.reason
    # the MPC plans against the receiver's box gate around its estimate, a subset of the
    # set's gate (the estimate is in the set): it is never caught, and the illusion holds
    run, recs = records(scenario("mpc", bound=0.01, theta=1.0, stages=120, tolerance=0.5))
    assert run.outcome.value == "terminated"
    assert all(isinstance(r.istate, BoundedSet) for r in recs)
    assert np.linalg.norm(run.positions[-1] - run.producer_goal) < 1.0
    assert np.linalg.norm(run.istates[-1] - run.receiver_goal) < 0.5


# -- scale -----------------------------------------------------------------------------------


def test_free_space_scene_scales_exactly():
    """r = s / d^2 and relative noise: the same draws at any scale give the same I-states in
    proportion (the polygons' accuracy is relative to the set's own size)."""
    base = None
    for scale in (1e-3, 1.0, 1e6):
        run, recs = records(
            scenario(bound=0.02, theta=0.3, stages=15, law="free-space", scale=scale)
        )
        assert run.outcome.value == "budget"
        got = np.array([[*r.istate.estimate / scale, r.istate.area / scale**2] for r in recs])
        for r in recs:
            assert r.istate.contains(r.position, 0.0)
        if base is None:
            base = got
        else:
            np.testing.assert_allclose(got, base, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("scale", [1e-3, 1e3, 1e6])
def test_paper_law_contains_truth_at_every_scale(scale):
    run, recs = records(scenario(bound=0.02, theta=0.3, stages=10, scale=scale))
    assert run.outcome.value == "budget"
    for r in recs:
        assert r.istate.contains(r.position, 0.0), (scale, r.stage)


# -- bad input -------------------------------------------------------------------------------


@pytest.mark.parametrize("noise", [NO_NOISE, LogNormal(1.0)])
def test_refuses_noise_that_is_not_bounded(noise):
    sens = CalibratedSensor(TOWERS, np.ones(3), noise=noise)
    with pytest.raises(InputError) as err:
        SetValuedReceiver(sens, 0.3, np.zeros(2))
    assert err.value.path == "noise" and "bounded" in err.value.message


@pytest.mark.filterwarnings("ignore::illusion.errors.ScenarioWarning")
def test_scenario_errors_at_the_fields():
    d = scenario().to_dict()
    d["world"]["noise"] = {"kind": "none"}
    with pytest.raises(ScenarioError) as err:
        simulate(scenario_from_dict(d))
    assert err.value.path == "receiver.noise"
    d["world"]["noise"] = {"kind": "log-normal", "sigma_db": 1.0}
    with pytest.raises(ScenarioError):
        simulate(scenario_from_dict(d))
    d["world"]["noise"] = {"kind": "bounded", "bound": 1.5}
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(d)
    assert "bound" in err.value.path
    d["world"]["noise"] = {"kind": "bounded", "bound": 0.01}
    d["receiver"]["resolution"] = 0.0
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(d)
    assert err.value.path == "receiver.resolution"
    for bad in (0.0, 0.5, True, float("nan")):
        with pytest.raises(InputError) as err:
            SetValuedReceiver(sensor(), 0.3, np.zeros(2), resolution=bad)
        assert err.value.path == "resolution"
    with pytest.raises(InputError) as err:
        SetValuedReceiver(sensor(), 0.3, np.zeros(2), disturbance=np.array([[1.0, -1.0]] * 2))
    assert err.value.path == "disturbance"
    with pytest.raises(InputError) as err:
        receiver().itf(np.array([1.0, 2.0]), np.zeros(2), np.full(3, 1e-3))
    assert err.value.path == "istate_prev"


def test_no_disturbance_means_no_gate():
    rng = np.random.default_rng(4)
    rx = receiver(bound=0.01, theta=None)
    first = rx.itf(None, None, noisy(rx.sensor, np.array([20.0, 30.0]), rng))
    y = noisy(rx.sensor, np.array([35.0, 10.0]), rng)  # anywhere: no gate
    second = rx.itf(first, np.zeros(2), y)
    assert isinstance(second, BoundedSet)
    assert math.isclose(second.area, rx.itf(None, None, y).area, rel_tol=1e-12)
    assert rx.gate.box(first.estimate, np.zeros(2)) is None
