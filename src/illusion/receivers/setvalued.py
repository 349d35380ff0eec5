"""The set-valued receiver: the set of positions consistent with bounded noise.

Under bounded relative noise (:class:`~illusion.world.noise.BoundedRelative`,
``r~ = r (1 + b U)``, ``|U| <= 1``) a measured intensity ``y_i`` says only that the exact one
lies in ``[y_i / (1 + b), y_i / (1 - b)]``; by the receiver's law (decreasing in ``d^2``) its
preimage is the annulus around tower ``t^(i)``

    A_i = {x | d_lo,i^2 <= ||x - t^(i)||^2 <= d_hi,i^2},
    d_lo,i^2 = squared_distance(s_c, y_i / (1 - b)),
    d_hi,i^2 = squared_distance(s_c, y_i / (1 + b))

(a disc where the law cannot read ``y_i / (1 - b)`` anywhere: the tower itself reads less, or a
log-distance law is flat there). The I-state is where every annulus and the motion gate meet,

    iota_k = (cap_i A_i) cap (iota_{k-1} + u^r_{k-1} + Theta)                     (SV)

(``Theta`` is ``[receiver] disturbance``; without it, or at stage 1, the gate is the whole
plane). It is a set, possibly non-convex or in pieces; plausibility is ``iota_k != {}`` and the
receiver acts on its Chebyshev centre (eq. receiver_policy on :attr:`BoundedSet.estimate`).
Under bounded world noise of the same bound, no motion noise and ``0 in Theta`` the true
position is in ``iota_k`` at every stage, by induction on (SV).

Polygons (shapely). Each ``A_i`` is kept as a polygon that CONTAINS it: its outer circle by
a circumscribed polygon (vertices at ``R / cos(Delta / 2)``), its inner circle by an inscribed
one (vertices on it), over the whole circle or over the angular sector that covers a window
known to hold the set. With angular step ``Delta`` the polygon exceeds the annulus by at most

    delta_i = R_i (sec(Delta / 2) - 1)   (outer; the inner excess r_i (1 - cos(Delta / 2)) is less)

(SV) is computed in passes (``_meet``), each over the bounding box of the last: the first
over the box the annuli's bounding squares and the gate allow, at :data:`COARSE_RESOLUTION` of
its diagonal; each next one with ``Delta`` such that ``delta_i <= resolution x D``, ``D`` the
largest bounding-box diagonal of the last pass's pieces, until ``delta <= 2 resolution D`` of
its own result (two or three passes). So the polygon ``P_k`` of a stage satisfies

    (cap_i A_i) cap G_k  subset  P_k  subset  (cap_i A_i^(+delta)) cap G_k,
    delta <= 2 resolution D_k

with ``A^(+delta) = {r - delta <= ||x - t|| <= R + delta}``, ``D_k`` the largest diagonal of
``P_k``'s pieces, ``G_k = P_{k-1} (+) Theta + u^r_{k-1}`` the gate built from the previous
polygon (:func:`minkowski_box`: exactly, or within ``resolution D_(k-1)`` of it by a piece's
convex hull where its pockets are no deeper; read ``G_k`` on the right grown by that) and
``delta`` recorded as :attr:`BoundedSet.excess`. With the default ``resolution
= 2.5e-4``: ``delta <= 5e-4 D_k``, an area excess of about ``perimeter x delta`` (0.2 % to
0.6 % in the tests, against a Monte Carlo estimate of the exact set). The bound is relative to
the I-state's own size, not the towers' distance: the same scene at any scale gives the same
polygons in proportion. Past :data:`MAX_SEGMENTS` segments per arc (fewer with many towers,
:func:`segment_cap`: :data:`MAX_PASS_VERTICES` a pass) the cap bites and ``delta`` is the
larger value reached (recorded, not hidden); a resolution that would need more at every stage
(:func:`segments_needed`, from the annuli's width under the noise bound) is refused at build
(:func:`check_cost`), so a stage's cost is bounded by the inputs. A set of more than
:data:`MAX_VERTICES` vertices is simplified conservatively (:func:`simplify_outer`, an outer
approximation within ``3 tol`` of it, ``tol`` the last pass's: ``delta`` grows by that, and
``P_k`` may then exceed ``G_k`` by as much), so no true point is ever removed.

The receiver's ``gate`` object (what an omniscient producer plans against, what the figures
draw) is the motion-aware box around its estimate, ``iota^_{k-1} + u^r_{k-1} + Theta``: a
subset of (SV)'s gate, since the estimate lies in ``iota_{k-1}``. So the paper's MPC producer,
planning against it, is never caught by the gate; the LQR, which ignores it, is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from illusion.errors import InputError
from illusion.istate import Empty, IState
from illusion.receivers.gates import BoxGate, NoGate
from illusion.receivers.paper import Receiver
from illusion.registry import register
from illusion.world.noise import BoundedRelative
from illusion.world.sensing import CalibratedSensor

__all__ = [
    "MAX_PASS_VERTICES",
    "SPAN_PER_WIDTH",
    "BoundedSet",
    "SetValuedReceiver",
    "annulus_polygon",
    "annulus_radii",
    "annulus_width",
    "check_cost",
    "minkowski_box",
    "pass_vertices",
    "pocket_depth",
    "segment_cap",
    "segments_needed",
    "simplify_outer",
]

#: The default relative accuracy of the polygons: ``delta <= 2 resolution D`` (module docstring).
DEFAULT_RESOLUTION = 2.5e-4
#: The coarsest resolution (``[receiver] resolution`` at most this).
MAX_RESOLUTION = 0.1
#: The first pass's relative accuracy (it only finds the window of the second).
COARSE_RESOLUTION = 2e-2
#: The most passes of (SV) (each over the bounding box of the last; two or three suffice).
MAX_PASSES = 5
#: The most segments of an annulus's arc, over the full circle or over a sector (the cap
#: of ``Delta >= 2 pi / MAX_SEGMENTS``, and of a sector's steps): a polygon of an annulus has
#: at most ``2 (MAX_SEGMENTS + 1)`` vertices, whatever the resolution.
MAX_SEGMENTS = 8192
#: The fewest segments of a full circle.
MIN_SEGMENTS = 16
#: A set with more vertices than this is simplified conservatively.
MAX_VERTICES = 200
#: How wide a set of (SV) is, seen from a tower, per unit of its annuli's relative width
#: ``w = (d_hi - d_lo) / d`` (:func:`annulus_width`): about ``SPAN_PER_WIDTH w`` radians (its
#: size ``D`` over the annulus's radius ``R``; 3.4 w measured on the paper's towers), and at
#: most 2 (the set lies within that circle).
SPAN_PER_WIDTH = 4.0
#: The distances from a tower, in units of the towers' extent, at which :func:`annulus_width`
#: reads the law (the widest annulus counts: near a tower the paper's law widens them).
WIDTH_PROBES = (0.1, 1.0, 10.0)
#: The most vertices the annulus polygons of one pass of (SV) may have together
#: (:func:`pass_vertices`, from the towers, the resolution and the annuli's width). A stage (two
#: or three passes, then the set's simplification, centre and next gate) costs about 12-30 us
#: per vertex cut (shapely/GEOS on one core): at this budget's edges (the paper's three towers
#: at the finest resolutions allowed, 4.9e-10 under b = 0.01 and 2.3e-8 under b = 0.5 or 0.9;
#: 1,600 towers at the default; 3,000 at 0.1 under b = 0.9) 0.3-0.6 s a stage and at most
#: 265 MB (three-stage runs of the motion-aware MPC scene, measured with /usr/bin/time -v).
MAX_PASS_VERTICES = 20_000
#: The Chebyshev centre's tolerance as a fraction of the set's bounding-box diagonal (far
#: below the set's own extent, the receiver's uncertainty).
CENTRE_RTOL = 1e-2


@dataclass(frozen=True, eq=False)
class BoundedSet(IState):
    """The set-valued receiver's I-state: a polygon (shapely) containing the exact set (SV).

    Parameters
    ----------
    shape : shapely Polygon or MultiPolygon
        Non-empty; possibly non-convex, with holes, in pieces.
    centre : (2,) array
        The Chebyshev centre of ``shape`` (the centre of its largest inscribed circle, by
        shapely's ``maximum_inscribed_circle``, to :data:`CENTRE_RTOL` of its diagonal).
    inradius : float
        That circle's radius.
    excess : float
        ``delta``, kept as the attribute ``excess`` (below).

    Attributes
    ----------
    excess : float
        ``delta``: the polygon lies within the exact annuli grown by ``delta`` (module
        docstring), in the scene's length unit.
    """

    shape: Any
    centre: np.ndarray
    inradius: float
    excess: float

    @property
    def is_empty(self) -> bool:
        return False

    @property
    def estimate(self) -> np.ndarray:
        """The Chebyshev centre, the point the receiver acts on."""
        return self.centre

    @property
    def area(self) -> float:
        """The polygon's area (an upper bound of the exact set's)."""
        return float(self.shape.area)

    def contains(self, x: np.ndarray, atol: float) -> bool:
        """``x`` is within ``atol`` of the polygon (so ``False`` proves ``x`` not in (SV))."""
        import shapely

        x0, x1 = np.asarray(x, dtype=float).tolist()
        if shapely.contains_xy(self.shape, x0, x1):
            return True
        return bool(shapely.distance(self.shape, shapely.Point(x0, x1)) <= atol)

    def pieces(self) -> list[Any]:
        """The polygon's connected pieces (shapely Polygons)."""
        import shapely

        return list(shapely.get_parts(self.shape))

    def outlines(self) -> list[np.ndarray]:
        """Each piece's exterior ring, ``(m, 2)`` arrays, closed (first point repeated)."""
        return [np.asarray(p.exterior.coords) for p in self.pieces()]

    def holes(self) -> list[np.ndarray]:
        """The pieces' interior rings, ``(m, 2)`` arrays (usually none)."""
        return [np.asarray(r.coords) for p in self.pieces() for r in p.interiors]


def annulus_radii(sensor: CalibratedSensor, y: np.ndarray) -> tuple[np.ndarray, np.ndarray] | str:
    """The squared radii ``(d_lo^2, d_hi^2)`` of the annuli of (SV), ``(n_towers,)`` arrays each,
    or why a reading has no preimage (naming the tower, 1-based).

    ``d_hi^2 = squared_distance(s_c, y / (1 + b))``; ``d_lo^2 = squared_distance(s_c, y /
    (1 - b))``, or 0 where the law reads at most ``y / (1 - b)`` at the tower itself.
    """
    b = float(sensor.noise.bound)
    y = np.asarray(y, dtype=float)
    if y.shape != (sensor.n_towers,):
        return f"expected {sensor.n_towers} measured intensities, got shape {y.shape}"
    law, s = sensor.law, sensor.calibration
    for i, r in enumerate(y.tolist()):
        if not (math.isfinite(r) and r > 0):
            return f"the measured intensity r^({i + 1}) = {r!r} is not a positive number"
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        peak = law.intensity(s, np.zeros_like(s))  # what each tower reads at itself (inf: s/d^2)
        low, high = y / (1.0 + b), y / (1.0 - b)
        outer = law.squared_distance(s, low)
        inner = np.where(high >= peak, 0.0, law.squared_distance(s, high))
    for i in range(sensor.n_towers):
        if low[i] > peak[i] or not outer[i] >= 0:
            return (
                f"annulus {i + 1} is empty: r^({i + 1}) / (1 + b) = {low[i]:.6g} exceeds what "
                f"tower {i + 1} gives even at the tower ({peak[i]:.6g})"
            )
        if not math.isfinite(outer[i]):
            return f"annulus {i + 1}: r^({i + 1}) = {y[i]!r} gives no finite distance"
    return np.maximum(inner, 0.0), outer


def annulus_width(sensor: CalibratedSensor) -> float:
    """The relative width ``w = (d_hi - d_lo) / d`` of the widest annulus of (SV) the receiver's
    law gives under its noise bound ``b``, read at :data:`WIDTH_PROBES` times the towers'
    extent (their largest distance from their centroid) from a tower: ``d_hi^2 =
    squared_distance(1, r / (1 + b))``, ``d_lo^2 = squared_distance(1, r / (1 - b))`` with ``r
    = intensity(1, d^2)`` (0 where the tower itself reads less); about ``b`` for the paper's
    law far from the towers, ``2 b / n`` for a log-distance exponent ``n``. At most 2."""
    b = float(sensor.noise.bound)
    towers = sensor.towers
    extent = float(np.max(np.hypot(*(towers - towers.mean(axis=0)).T)))
    d = extent * np.array(WIDTH_PROBES)
    ones = np.ones_like(d)
    law = sensor.law
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        r = law.intensity(ones, d * d)
        peak = law.intensity(ones, np.zeros_like(d))
        outer = np.sqrt(law.squared_distance(ones, r / (1.0 + b)))
        high = r / (1.0 - b)
        inner = np.where(high >= peak, 0.0, np.sqrt(law.squared_distance(ones, high)))
        w = (outer - inner) / d
    w = w[np.isfinite(w)]
    return float(min(2.0, w.max())) if w.size else 2.0


def segments_needed(resolution: float, width: float) -> float:
    """About how many segments an annulus's polygon needs per arc at ``resolution`` when the
    annuli's relative width is ``width`` (:func:`annulus_width`): ``sqrt(x / (8
    resolution))``, ``x = min(2, SPAN_PER_WIDTH width)``.

    The sector seen from the tower spans about ``x = D / R`` radians (:data:`SPAN_PER_WIDTH`),
    and the step of ``_step_for`` at ``tol = resolution D`` is about ``2 sqrt(2 resolution
    x)``: ``x / (2 sqrt(2 resolution x)) = sqrt(x / (8 resolution))``.
    """
    x = min(2.0, SPAN_PER_WIDTH * width)
    return math.sqrt(x / (8.0 * resolution))


def pass_vertices(n_towers: int, resolution: float, width: float) -> int:
    """About how many vertices the annulus polygons of one pass of (SV) have: ``n_towers``
    polygons of two arcs of :func:`segments_needed` segments (at most :data:`MAX_SEGMENTS`)."""
    m = min(MAX_SEGMENTS, math.ceil(segments_needed(resolution, width)))
    return n_towers * 2 * (m + 1)


def segment_cap(n_towers: int) -> int:
    """The most segments per arc of an annulus's polygon for ``n_towers`` towers: at most
    :data:`MAX_SEGMENTS`, and :data:`MAX_PASS_VERTICES` vertices a pass together (at least 3:
    a coarser polygon still contains its annulus, with a larger excess, recorded). So a
    stage's cost is bounded by the inputs whatever the sets."""
    return min(MAX_SEGMENTS, max(3, MAX_PASS_VERTICES // (2 * n_towers) - 1))


def _step_for(radius: float, tol: float) -> float:
    """The largest angular step ``Delta`` with ``radius (sec(Delta / 2) - 1) <= tol``."""
    t = tol / radius
    return 2.0 * math.atan(math.sqrt(t * (2.0 + t)))


@lru_cache(maxsize=64)
def _unit_circle(m: int) -> np.ndarray:
    """``(m, 2)``: the unit circle's points at angles ``2 pi j / m``, read-only (cached)."""
    angles = np.arange(m) * (2.0 * math.pi / m)
    out = np.column_stack([np.cos(angles), np.sin(angles)])
    out.setflags(write=False)
    return out


def _sector(
    centre: np.ndarray, window: tuple[float, float, float, float] | None
) -> tuple[float, float] | None:
    """The angles ``(phi_0, phi_1)`` of the smallest sector from ``centre`` that covers the box
    ``window = (x0, y0, x1, y1)``; ``None`` for the whole circle (no window, or ``centre`` in
    it, or a sector wider than a half turn)."""
    if window is None:
        return None
    x0, y0, x1, y1 = window
    c0, c1 = centre.tolist()
    if x0 <= c0 <= x1 and y0 <= c1 <= y1:
        return None
    mid = math.atan2(0.5 * (y0 + y1) - c1, 0.5 * (x0 + x1) - c0)
    rel = []
    for cx, cy in ((x0, y0), (x1, y0), (x1, y1), (x0, y1)):
        a = math.atan2(cy - c1, cx - c0) - mid
        rel.append(math.remainder(a, 2.0 * math.pi))
    lo, hi = min(rel), max(rel)
    if hi - lo >= math.pi:
        return None
    return mid + lo, mid + hi


def annulus_polygon(
    centre: np.ndarray,
    inner: float,
    outer: float,
    tol: float,
    window: tuple[float, float, float, float] | None = None,
    max_segments: int = MAX_SEGMENTS,
) -> tuple[Any, float]:
    """A polygon containing ``{inner <= ||x - centre|| <= outer}`` (within the sector that
    covers ``window``, when given) and its excess ``delta`` (module docstring).

    The outer circle is circumscribed (vertices at ``outer / cos(Delta / 2)``: every edge is
    tangent to it or outside it), the inner one inscribed (vertices on it), with the angular
    step ``Delta`` of ``_step_for`` (``delta <= tol``) unless ``max_segments`` (at most
    :data:`MAX_SEGMENTS`) caps its arcs, over the full circle or over a sector.

    Returns
    -------
    polygon : shapely Polygon
    delta : float
        ``outer (sec(Delta / 2) - 1)``, what it exceeds the annulus by at most.
    """
    import shapely

    floor = 1e-12 * outer
    step = _step_for(outer, max(tol, floor)) if outer > 0 else 2.0 * math.pi
    sector = _sector(centre, window)
    full = max(MIN_SEGMENTS, math.ceil(2.0 * math.pi / step))
    if sector is not None:
        span = sector[1] - sector[0]
        m = max(1, math.ceil(span / step))
        if m < full:  # capped as a full circle is (the excess returned is what it reaches)
            return _sector_polygon(centre, inner, outer, sector, min(m, max_segments))
    m = max(3, min(max_segments, full))
    half = math.pi / m
    unit = _unit_circle(m)
    shell = centre + (outer / math.cos(half)) * unit
    holes = [centre + inner * unit[::-1]] if inner > 0 else None
    return shapely.Polygon(shell, holes), outer * (1.0 / math.cos(half) - 1.0)


def _sector_polygon(
    centre: np.ndarray, inner: float, outer: float, sector: tuple[float, float], m: int
) -> tuple[Any, float]:
    """The annular sector's polygon over ``sector`` in ``m`` steps (see :func:`annulus_polygon`).

    A few points: plain floats (numpy's per-call overhead exceeds the arithmetic here).
    """
    import shapely

    c0, c1 = centre.tolist()
    step = (sector[1] - sector[0]) / m
    unit = [(math.cos(a), math.sin(a)) for a in (sector[0] + j * step for j in range(m + 1))]
    big = outer / math.cos(0.5 * step)
    ring = [(c0 + big * u0, c1 + big * u1) for u0, u1 in unit]
    if inner > 0:
        ring += [(c0 + inner * u0, c1 + inner * u1) for u0, u1 in reversed(unit)]
    else:
        ring.append((c0, c1))
    return shapely.Polygon(ring), big - outer


def _diagonal(bounds: tuple[float, float, float, float]) -> float:
    return math.hypot(bounds[2] - bounds[0], bounds[3] - bounds[1])


def _size(shape: Any) -> float:
    """The largest bounding-box diagonal of ``shape``'s pieces (the scale of its accuracy)."""
    import shapely

    bounds = shapely.bounds(shapely.get_parts(shape))
    return float(np.hypot(bounds[:, 2] - bounds[:, 0], bounds[:, 3] - bounds[:, 1]).max())


def _cut(
    start: Any, towers, inner, outer, tol: float, segments: int = MAX_SEGMENTS
) -> tuple[Any, float, int | None]:
    """``start cap A_1 cap .. cap A_n`` with the polygons of :func:`annulus_polygon` over the
    window ``start.bounds``: ``(set, delta, None)``, or ``(empty, delta, i)`` when ``A_i``
    (0-based) emptied it."""
    shape, delta = start, 0.0
    window = start.bounds
    for i in range(len(towers)):
        polygon, d = annulus_polygon(towers[i], inner[i], outer[i], tol, window, segments)
        delta = max(delta, d)
        shape = shape.intersection(polygon)
        if shape.is_empty:
            return shape, delta, i
    return shape, delta, None


def _polygonal(shape: Any) -> Any:
    """The polygonal part of an intersection (dropping its lines and points, of no area)."""
    import shapely

    if shape.geom_type in ("Polygon", "MultiPolygon"):
        return shape
    parts = [p for p in shapely.get_parts(shape) if p.geom_type in ("Polygon", "MultiPolygon")]
    return shapely.union_all(parts) if parts else shapely.Polygon()


def _squares_window(towers: np.ndarray, outer: np.ndarray) -> tuple[Any, int | None]:
    """The intersection of the outer circles' bounding squares (a box that holds cap A_i), or
    the (0-based) tower whose square emptied it."""
    import shapely

    low, high = towers[0] - outer[0], towers[0] + outer[0]
    for i in range(1, len(towers)):
        low = np.maximum(low, towers[i] - outer[i])
        high = np.minimum(high, towers[i] + outer[i])
        if np.any(low > high):
            return shapely.Polygon(), i
    return shapely.box(low[0], low[1], high[0], high[1]), None


def minkowski_box(shape: Any, low: np.ndarray, high: np.ndarray, tol: float = 0.0) -> Any:
    """``shape (+) [low, high]``: the Minkowski sum of a polygon and the box ``Theta``.

    Exact: ``P (+) B = (P + b_0) cup U_edges (e (+) B)`` for any ``b_0`` in the convex ``B`` (a
    point ``p + b`` either lies in ``P + b_0`` or, moving ``b`` to ``b_0`` inside ``B``, its
    ``x - b'`` crosses the boundary of ``P``); each ``e (+) B`` is the hull of the edge's ends
    plus the box's corners. A piece without holes whose convex hull's pockets are at most
    ``tol`` deep (:func:`pocket_depth`) is summed as its hull instead, ``hull(vertices +
    corners)``: a superset within ``tol`` of the exact sum (the sum with a convex set does not
    increase Hausdorff distances), one hull instead of a union of ``n`` hexagons.
    """
    import shapely

    corners = np.array([[low[0], low[1]], [high[0], low[1]], [high[0], high[1]], [low[0], high[1]]])
    out = []
    for piece in shapely.get_parts(shape):
        hull = piece.convex_hull
        if not piece.interiors and pocket_depth(piece, hull) <= tol:
            pts = np.asarray(hull.exterior.coords)[:-1]
            out.append(shapely.MultiPoint((pts[:, None, :] + corners).reshape(-1, 2)).convex_hull)
            continue
        rings = [np.asarray(r.coords) for r in (piece.exterior, *piece.interiors)]
        edges = np.concatenate([np.stack([r[:-1], r[1:]], axis=1) for r in rings])  # (n, 2, 2)
        swept = (edges[:, :, None, :] + corners).reshape(len(edges), 8, 2)  # ends + corners
        out.extend(shapely.convex_hull(shapely.multipoints(swept)))
        out.append(shapely.transform(piece, lambda xy: xy + low))
    return _polygonal(shapely.union_all(out)) if len(out) > 1 else out[0]


def pocket_depth(piece: Any, hull: Any) -> float:
    """How far the convex hull of a polygon (no holes) reaches beyond it: at most the largest
    distance of a vertex of the exterior ring from the hull edge that bridges its pocket.

    Every point of a bridge edge is within that of the pocket's chain (the chain joins the
    bridge's ends, so its projection on the bridge covers it), so the hull lies within this
    depth of the polygon. 0 for a convex polygon; ``inf`` when the hull is degenerate.
    """
    ring = np.asarray(piece.exterior.coords)[:-1]
    corners = np.asarray(hull.exterior.coords)[:-1] if hull.geom_type == "Polygon" else ()
    if len(corners) < 3:
        return math.inf
    on_hull = np.flatnonzero((ring[:, None, :] == corners[None, :, :]).all(axis=2).any(axis=1))
    if len(on_hull) < 3:
        return math.inf
    bridge = np.searchsorted(on_hull, np.arange(len(ring)), side="right") - 1  # -1: the last
    p = ring[on_hull[bridge]]
    q = ring[on_hull[(bridge + 1) % len(on_hull)]]
    pq, pr = q - p, ring - p
    cross = np.abs(pq[:, 0] * pr[:, 1] - pq[:, 1] * pr[:, 0])
    return float((cross / np.hypot(pq[:, 0], pq[:, 1])).max())


def simplify_outer(shape: Any, tol: float) -> Any:
    """A polygon with fewer vertices that still covers ``shape`` and lies within ``3 tol`` of it.

    ``shape`` grown by ``2 tol`` (round joins of 2 segments per quarter: every point of the
    grown polygon within ``2 tol`` of ``shape``, its boundary at least ``2 tol cos(pi / 8)``
    from it), then Douglas-Peucker with ``tol`` (its boundary within ``tol`` of the grown
    one): a margin of ``0.8 tol`` is left around ``shape``. Kept only if shapely confirms that
    it covers ``shape``; else each piece's convex hull (which does, but may exceed ``3 tol``).
    """
    import shapely

    grown = shape.buffer(2.0 * tol, quad_segs=2)
    simpler = _polygonal(grown.simplify(tol, preserve_topology=True))
    if not simpler.is_empty and simpler.covers(shape):
        return simpler
    return shapely.union_all([p.convex_hull for p in shapely.get_parts(shape)])


def _meet(
    towers, inner_r, outer_r, gate, resolution: float, segments: int = MAX_SEGMENTS
) -> tuple[Any, float, float]:
    """``(cap_i A_i) cap gate`` in passes, each over the bounding box of the last: the first
    at :data:`COARSE_RESOLUTION` of the window the annuli's bounding squares and the gate
    allow, the next at ``resolution`` of the last one's size, until its excess ``delta`` is
    within ``2 resolution`` of the set's size (two or three passes).

    Returns ``(shape, delta, tol)``: the polygon (empty when the set is), its excess and the
    last pass's tolerance. Each polygon has at most ``segments`` segments per arc (where that
    cap bites, the excess is what it reaches, recorded).
    """
    window, i = _squares_window(towers, outer_r)
    if i is None and gate is not None:
        window = _polygonal(window.intersection(gate))
    if window.is_empty:
        return window, 0.0, 0.0
    shape, delta, tol = window, 0.0, COARSE_RESOLUTION * _diagonal(window.bounds)
    for _ in range(MAX_PASSES):
        shape, delta, i = _cut(shape, towers, inner_r, outer_r, tol, segments)
        shape = _polygonal(shape)
        if i is not None or shape.is_empty:
            return shape, 0.0, tol
        size = _size(shape)
        if delta <= 2.0 * resolution * size:
            break
        tol = resolution * size
    return shape, delta, tol


def _vertices(shape: Any) -> int:
    import shapely

    return int(shapely.get_num_coordinates(shape))


def check_cost(n_towers: int, resolution: float, width: float, bound: float) -> None:
    """Refuse, before any stage, a resolution whose polygons the receiver could not afford,
    as :func:`segments_needed` estimates them from the annuli's relative width ``width``
    (:func:`annulus_width`, under the noise bound ``bound``): more than :data:`MAX_SEGMENTS`
    segments per arc, or more than :data:`MAX_PASS_VERTICES` vertices a pass with
    ``n_towers`` towers (:func:`pass_vertices`).

    Raises
    ------
    InputError
        At ``resolution``, with the numbers and the finest resolution allowed (or the most
        towers, when no resolution fits).
    """
    need = segments_needed(resolution, width)
    cut = pass_vertices(n_towers, resolution, width)
    if need <= MAX_SEGMENTS and cut <= MAX_PASS_VERTICES:
        return
    x = min(2.0, SPAN_PER_WIDTH * width)
    widths = (
        f"x = min(2, {SPAN_PER_WIDTH:g} w) = {x:.3g}, the set's width seen from its towers, "
        f"w = {width:.3g} its annuli's relative width under the noise bound b = {bound:g}"
    )
    cap = min(MAX_SEGMENTS, MAX_PASS_VERTICES // (2 * n_towers) - 1)
    # segments_needed(finest, width) <= cap: both bounds hold (two digits, rounded up)
    finest = _round_up(x / (8.0 * cap**2)) if cap >= 1 else math.inf
    if finest <= MAX_RESOLUTION:
        instead = f"at least {finest:g} (the default is {DEFAULT_RESOLUTION:g})"
    else:
        coarsest = 2 * (math.ceil(segments_needed(MAX_RESOLUTION, width)) + 1)
        instead = (
            f"at most {MAX_PASS_VERTICES // coarsest:,} towers (at the coarsest resolution, "
            f"{MAX_RESOLUTION:g})"
        )
    if need > MAX_SEGMENTS:
        what = f"beyond MAX_SEGMENTS = {MAX_SEGMENTS}"
    else:
        what = (
            f"{cut:,} vertices a pass with {n_towers} towers, beyond MAX_PASS_VERTICES = "
            f"{MAX_PASS_VERTICES:,} (0.3-0.6 s a stage at that size)"
        )
    raise InputError(
        "resolution",
        f"{resolution:g} would need about sqrt(x / (8 resolution)) = {need:.3g} segments per "
        f"arc of each annulus's polygon ({widths}): {what}; use {instead}",
    )


def _round_up(value: float) -> float:
    """``value`` rounded up to two significant digits (a bound to print and to meet)."""
    e = math.floor(math.log10(value)) - 1
    return math.ceil(value / 10.0**e) * 10.0**e


@dataclass(frozen=True)
class SetValuedReceiver(Receiver):
    """The receiver of (SV): the set where the annuli of bounded noise and the gate meet.

    Parameters
    ----------
    disturbance : (2, 2) array, optional
        ``Theta = [[min_1, max_1], [min_2, max_2]]``, the motion gate; ``None``: no gate.
    resolution : float
        The polygons' relative accuracy, ``0 < resolution <= 0.1`` (module docstring).

    The receiver's ``gate`` object is the motion-aware box gate around its estimate
    (``BoxGate(Theta, motion=1)``): what an omniscient producer plans against and the figures
    draw. It is a SUFFICIENT condition of (SV)'s gate (the estimate lies in ``iota_{k-1}``);
    the ITF applies the whole set's gate ``iota_{k-1} (+) Theta + u^r_{k-1}`` itself.

    Raises
    ------
    InputError
        At ``noise`` (the receiver's noise model is not bounded), ``disturbance``,
        ``resolution`` or ``gate``.
    """

    disturbance: np.ndarray | None = None
    resolution: float = DEFAULT_RESOLUTION
    model: ClassVar[str] = "set-valued"

    def __post_init__(self) -> None:
        super().__post_init__()
        noise = self.sensor.noise
        if not isinstance(noise, BoundedRelative):
            raise InputError(
                "noise",
                "the 'set-valued' receiver needs bounded noise, {kind = \"bounded\", bound = b}, "
                f"in [world] noise or [receiver] noise; got {noise.describe()}",
            )
        r = self.resolution
        if isinstance(r, bool) or not (isinstance(r, (int, float)) and 0 < r <= MAX_RESOLUTION):
            raise InputError(
                "resolution", f"must be a number in (0, {MAX_RESOLUTION:g}], got {r!r}"
            )
        check_cost(self.sensor.n_towers, float(r), annulus_width(self.sensor), noise.bound)
        object.__setattr__(self, "_segments", segment_cap(self.sensor.n_towers))
        if not isinstance(self.gate, NoGate):
            raise InputError(
                "gate", "the 'set-valued' receiver's gate is made from its disturbance Theta"
            )
        if self.disturbance is not None:
            gate = BoxGate(self.disturbance, 1.0)
            object.__setattr__(self, "disturbance", gate.disturbance)
            object.__setattr__(self, "gate", gate)

    def itf(self, istate_prev: IState | None, action_prev: Any, y: np.ndarray) -> IState:
        """``iota_k`` of (SV) from ``iota_{k-1}``, ``u^r_{k-1}`` and the readings ``y_k``.

        Returns
        -------
        BoundedSet, or Empty naming the annulus or the gate that emptied the set.
        """
        radii = annulus_radii(self.sensor, y)
        if isinstance(radii, str):
            return Empty(radii)
        gate = self._gate_set(istate_prev, action_prev)
        shape, delta, why = self._intersect(radii, gate)
        if why is not None:
            return Empty(why)
        return _bounded_set(shape, delta)

    def _gate_set(self, istate_prev: IState | None, action_prev: Any) -> Any | None:
        """``iota_{k-1} (+) Theta + u^r_{k-1}`` as a polygon, ``None`` for the whole plane."""
        if istate_prev is None or self.disturbance is None:
            return None
        if not isinstance(istate_prev, BoundedSet):
            raise InputError(
                "istate_prev", "the set-valued receiver's I-state is a BoundedSet (or None)"
            )
        u = np.zeros(2) if action_prev is None else np.asarray(action_prev, dtype=float)
        theta, shape = self.disturbance, istate_prev.shape
        tol = self.resolution * _size(shape)
        return minkowski_box(shape, theta[:, 0] + u, theta[:, 1] + u, tol)

    def _intersect(self, radii, gate) -> tuple[Any, float, str | None]:
        """(SV) as a polygon: ``(shape, delta, None)``, or ``(empty, 0, why)``."""
        inner_r, outer_r = np.sqrt(radii[0]), np.sqrt(radii[1])
        shape, delta, tol = _meet(
            self.sensor.towers, inner_r, outer_r, gate, self.resolution, self._segments
        )
        if shape.is_empty:
            return shape, 0.0, self._why_empty(inner_r, outer_r, gate)
        if _vertices(shape) > MAX_VERTICES:
            shape = simplify_outer(shape, tol)
            delta += 3.0 * tol
        return shape, delta, None

    def _why_empty(self, inner_r, outer_r, gate) -> str:
        """Which annulus emptied the set (the first, in tower order, that meets none of the
        earlier ones' intersection), else the gate. Found by bisection over the towers'
        prefixes (the more annuli, the smaller their intersection): ``O(log n)`` meets of
        (SV), not ``n``."""
        towers = self.sensor.towers

        def empty(n: int) -> bool:  # do the first n annuli meet in no area?
            shape, _, _ = _meet(
                towers[:n], inner_r[:n], outer_r[:n], None, self.resolution, self._segments
            )
            return shape.is_empty

        n_all = len(towers)
        if empty(n_all):
            lo, hi = 1, n_all  # the first annulus alone is never empty; all of them are
            while hi - lo > 1:
                mid = (lo + hi) // 2
                lo, hi = (lo, mid) if empty(mid) else (mid, hi)
            return self._why_annuli(hi - 1, inner_r, outer_r)
        if gate is None:  # only at the polygons' resolution (a set of no area, or round-off)
            return "the annuli of the readings meet in no area: no position reads them"
        return self._why_gate(gate)

    def _why_annuli(self, i: int, inner_r, outer_r) -> str:
        before = ", ".join(str(j + 1) for j in range(i))
        return (
            f"annulus {i + 1} (tower {i + 1}, {inner_r[i]:.6g} <= d <= {outer_r[i]:.6g}) does "
            f"not meet annuli {before}: no position reads these intensities within the noise "
            f"bound b = {self.sensor.noise.bound:g}"
        )

    def _why_gate(self, gate: Any) -> str:
        x0, y0, x1, y1 = gate.bounds
        return (
            "the annuli of the readings do not meet the motion gate iota_(k-1) + u^r_(k-1) + "
            f"Theta (within [{x0:.6g}, {x1:.6g}] x [{y0:.6g}, {y1:.6g}])"
        )


def _bounded_set(shape: Any, delta: float) -> BoundedSet:
    """The I-state of a non-empty polygon: its Chebyshev centre and excess."""
    import shapely

    tol = CENTRE_RTOL * _diagonal(shape.bounds)
    line = shapely.maximum_inscribed_circle(shape, tol)
    (c0, c1), (e0, e1) = np.asarray(line.coords)[[0, -1]].tolist()
    centre = np.array([c0, c1])
    centre.setflags(write=False)
    return BoundedSet(shape, centre, math.hypot(e0 - c0, e1 - c1), delta)


class SetValuedFields(BaseModel):
    """The set-valued receiver's own field."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    resolution: float = Field(
        default=DEFAULT_RESOLUTION,
        gt=0,
        le=MAX_RESOLUTION,
        description="the polygons' accuracy, a fraction of the I-state's size",
    )


def _build(section: Any, sensor: CalibratedSensor) -> SetValuedReceiver:
    theta = None if section.disturbance is None else np.array(section.disturbance)
    return SetValuedReceiver(
        sensor,
        section.gain,
        np.array(section.goal),
        disturbance=theta,
        resolution=section.options["resolution"],
    )


register(
    "receiver",
    "set-valued",
    _build,
    uses=("noise", "disturbance"),
    schema=SetValuedFields,
    summary="the set where the annuli of bounded noise and the gate iota + u^r + Theta meet",
)
