"""The I-state family (istate.py) and the registry, against independent formulations."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.spatial
import scipy.stats
from hypothesis import given, settings
from hypothesis import strategies as st

from illusion import (
    EMPTY,
    Gaussian,
    InputError,
    Point,
    Region,
    in_reality,
    is_illusion,
    is_plausible,
    register,
    registry,
)
from illusion.istate import as_istate

finite = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(
    mean=st.tuples(finite, finite),
    x=st.tuples(finite, finite),
    sd=st.tuples(st.floats(1e-3, 1e3), st.floats(1e-3, 1e3)),
    rho=st.floats(-0.95, 0.95),
    alpha=st.floats(1e-4, 0.5),
)
def test_gaussian_credible_ellipse_against_the_chi2_cdf(mean, x, sd, rho, alpha):
    """``x in N(mean, cov)`` iff the chi-square(2) cdf of its Mahalanobis distance is at most
    ``1 - alpha`` (scipy.stats, not the closed form -2 ln alpha)."""
    cov = np.array([[sd[0] ** 2, rho * sd[0] * sd[1]], [rho * sd[0] * sd[1], sd[1] ** 2]])
    g = Gaussian(np.array(mean), cov, alpha)
    d = np.array(x) - np.array(mean)
    m2 = float(d @ np.linalg.inv(cov) @ d)
    level = scipy.stats.chi2.cdf(m2, df=2)
    if abs(level - (1 - alpha)) > 1e-9:  # away from the boundary (round-off decides there)
        assert g.contains(np.array(x), 0.0) is bool(level <= 1 - alpha)
    assert g.contains(np.array(mean), 0.0) and not g.is_empty
    np.testing.assert_array_equal(g.estimate, mean)


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 12))
def test_region_membership_against_a_delaunay_triangulation(seed, n):
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(n + 3, 2)) * rng.uniform(0.1, 100)
    hull = scipy.spatial.ConvexHull(points)
    vertices = points[hull.vertices]  # counter-clockwise in 2-D
    region = Region(vertices)
    tri = scipy.spatial.Delaunay(vertices)
    c = vertices.mean(axis=0)
    grown = scipy.spatial.Delaunay(c + 1.001 * (vertices - c))  # a relative margin both ways
    shrunk = scipy.spatial.Delaunay(c + 0.999 * (vertices - c))
    xs = rng.normal(size=(50, 2)) * np.ptp(points) + points.mean(axis=0)
    inside = tri.find_simplex(xs) >= 0
    clear = (grown.find_simplex(xs) >= 0) == (shrunk.find_simplex(xs) >= 0)
    for x, expected, away in zip(xs, inside, clear, strict=True):
        if away:  # away from the boundary, where round-off decides
            assert region.contains(x, 0.0) is bool(expected)
    np.testing.assert_allclose(region.estimate, vertices.mean(axis=0))
    assert region.contains(region.estimate, 0.0)


def test_points_empty_and_the_definitions():
    p = Point(np.array([1.0, 2.0]))
    assert p.contains(np.array([1.0, 2.0 + 1e-7]), 1e-6)
    assert not p.contains(np.array([1.0, 2.0 + 1e-5]), 1e-6)
    assert EMPTY.is_empty and EMPTY.estimate is None and np.isnan(EMPTY.row()).all()
    assert as_istate(None) is EMPTY and as_istate(np.array([np.nan, 0.0])).is_empty
    # Definitions on the family: the true position inside a belief is reality, outside an
    # illusion; the empty I-state is neither.
    g = Gaussian(np.zeros(2), np.eye(2), 0.05)  # radius sqrt(-2 ln 0.05) = 2.4477
    assert in_reality(g, np.array([2.4, 0.0])) and is_illusion(g, np.array([2.5, 0.0]))
    assert not is_plausible(EMPTY) and not is_illusion(None, np.zeros(2))


def test_the_registry_refuses_a_second_part_by_the_same_name():
    def build(section, sensor):
        return None

    try:
        register("receiver", "toy-twice", build)
        register("receiver", "toy-twice", build)  # the same builder: a no-op
        with pytest.raises(InputError, match="already registered"):
            register("receiver", "toy-twice", lambda section, sensor: None)
        with pytest.raises(InputError, match="unknown kind"):
            register("sensor", "x", build)
        with pytest.raises(InputError) as info:
            registry.component("receiver", "nobody")
        assert info.value.path == "receiver.model" and "simple, advanced" in info.value.message
    finally:
        registry.unregister("receiver", "toy-twice")
    assert "toy-twice" not in registry.names("receiver")


def test_every_module_declaring_parts_is_an_entry_point():
    """The registry finds built-in parts through the ``illusion.parts`` entry points: every
    module of the package that calls ``register(...)`` at module level must be one."""
    import ast
    import importlib.metadata
    from pathlib import Path

    src = Path(__file__).parent.parent / "src"
    declaring = set()
    for path in (src / "illusion").rglob("*.py"):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in tree.body:
            call = node.value if isinstance(node, ast.Expr) else None
            if isinstance(call, ast.Call) and getattr(call.func, "id", None) == "register":
                declaring.add(".".join(path.relative_to(src).with_suffix("").parts))
    points = {e.value for e in importlib.metadata.entry_points(group=registry.ENTRY_POINT_GROUP)}
    assert (
        declaring
        == points
        == {
            "illusion.receivers.paper",
            "illusion.receivers.kalman",
            "illusion.receivers.setvalued",
            "illusion.producers.paper",
            "illusion.producers.stealth",
            "illusion.world.laws",
            "illusion.detectors.innovation",
            "illusion.detectors.residual",
            "illusion.detectors.gate",
        }
    )


@settings(max_examples=300, deadline=None)
@given(
    gain=st.floats(-3, 3).filter(lambda g: abs(g) > 1e-3),
    lo=st.tuples(st.floats(-5, 0), st.floats(-5, 0)),
    width=st.tuples(st.floats(0, 5), st.floats(0, 5)),
    which=st.sampled_from(["advanced", "motion-aware", "both"]),
    seed=st.integers(0, 2**32 - 1),
)
def test_the_gates_linear_form_is_its_box(gain, lo, width, which, seed):
    """The producer's constraint ``lower <= F z + G u <= upper``, translated from the gate's
    one definition, holds iff ``iota + u^p`` is in the gate's box centred on what the
    receiver did (``u^r = K_r e``): the box computed by hand here, not by the gate."""
    from illusion import BoxGate, IntersectionGate
    from illusion.producers.model import stage_constraint

    theta = np.array([[lo[0], lo[0] + width[0]], [lo[1], lo[1] + width[1]]])
    gates = {
        "advanced": BoxGate(theta, 0.0),
        "motion-aware": BoxGate(theta, 1.0),
        "both": IntersectionGate((BoxGate(theta, 0.0), BoxGate(theta, 1.0))),
    }
    c = stage_constraint(gates[which].linear_form(), gain)
    rng = np.random.default_rng(seed)
    goal = rng.uniform(-50, 50, 2)
    for _ in range(20):
        omega, iota = rng.uniform(-50, 50, 2), rng.uniform(-50, 50, 2)
        u_r = gain * (goal - iota)
        u_p = rng.uniform(-8, 8, 2) + (u_r if which != "advanced" else 0.0)
        z = np.concatenate([omega, goal - iota])
        step = u_p  # iota_{k+1} - iota_k
        inside = {
            "advanced": np.all((theta[:, 0] <= step) & (step <= theta[:, 1])),
            "motion-aware": np.all((theta[:, 0] <= step - u_r) & (step - u_r <= theta[:, 1])),
        }
        expected = (
            inside["advanced"] and inside["motion-aware"] if which == "both" else inside[which]
        )
        v = c.F @ z + c.G @ u_p
        margin = np.min(np.abs(np.concatenate([v - c.lower, c.upper - v])))
        if margin > 1e-9 * (1 + np.max(np.abs(v))):  # away from the boundary
            assert (c.residual(z, u_p) == 0.0) == bool(expected)
            low, high = gates[which].box(iota, u_r)
            x = iota + u_p
            assert bool(np.all((low <= x) & (x <= high))) == bool(expected)


@settings(max_examples=200, deadline=None)
@given(
    exponent=st.integers(-9, 9),
    offset=st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)),
    direction=st.floats(0, 2 * np.pi),
    radius=st.floats(0, 3),
    sd=st.tuples(st.floats(1e-2, 1e2), st.floats(1e-2, 1e2)),
    rho=st.floats(-0.95, 0.95),
    alpha=st.floats(1e-4, 0.5),
)
def test_beliefs_are_judged_alike_at_every_scale(
    exponent, offset, direction, radius, sd, rho, alpha
):
    """A whole scene scaled by s = 10^-9 .. 10^9 (means, points, covariances, polygons):
    the same memberships as the chi-square cdf and the Delaunay triangulation give at s = 1."""
    s = 10.0**exponent
    cov = np.array([[sd[0] ** 2, rho * sd[0] * sd[1]], [rho * sd[0] * sd[1], sd[1] ** 2]])
    mean = np.array(offset)
    # A point at Mahalanobis radius `radius` from the mean, along `direction`.
    L = np.linalg.cholesky(cov)
    x = mean + radius * (L @ np.array([np.cos(direction), np.sin(direction)]))
    level = scipy.stats.chi2.cdf(radius**2, df=2)
    if abs(level - (1 - alpha)) > 1e-6:
        g = Gaussian(s * mean, s * s * cov, alpha)
        assert g.contains(s * x, 0.0) is bool(level <= 1 - alpha)
    square = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]) * sd[0] + mean
    p = mean + radius * sd[0] * np.array([np.cos(direction), np.sin(direction)])
    inside = scipy.spatial.Delaunay(square).find_simplex(p) >= 0
    edge = min(np.min(np.abs(p - square.min(axis=0))), np.min(np.abs(square.max(axis=0) - p)))
    if edge > 1e-9 * sd[0]:
        assert Region(s * square).contains(s * p, 0.0) is bool(inside)
