"""Reachable illusions: the true positions a producer can force in K stages, plausibly.

In the paper's model (eq. lin_model, an omniscient producer, exact sensing) the producer
chooses ``u^p_1 .. u^p_K`` and the receiver follows its policy ``u^r_k = K_r e_k`` (eq.
receiver_policy):

    e_(k+1) = e_k - u^p_k,        omega_(k+1) = omega_k + K_r e_k,

from ``omega_1 = iota_1 = receiver.start`` and ``e_1 = x_G^r - omega_1`` (the I-state is
``iota_k = x_G^r - e_k``). Every I-state ``iota_(k+1)``, ``k = 1 .. K``, must pass the
receiver's gate (G) ``lower <= v_k = S u^p_k + K_r M e_k <= upper``
(:meth:`~illusion.receivers.gates.Gate.linear_form`; eq. ITF_advanced and its motion-aware
reading, ``docs/paper-notes.md`` item 2). The end point ``omega_(K+1)`` and the constraints are
affine in the actions, so the set of end points is a convex polygon.

Two ways to compute it, neither of which lets a coefficient grow with the stages:

* **One gate with an invertible step map** (the advanced and motion-aware receivers): the gate
  quantities ``v_k`` range over a box independently, ``e_(k+1) = A e_k - S^-1 v_k`` with
  ``A = I + K_r S^-1 M``, and the set is a zonotope, ``omega_(K+1) = c + sum_k W_k v_k``:
  its vertices come in closed form (the generators sorted by angle), each certified by a
  sequence with every ``v_k`` at a corner of the box. Exact, no LP.
* **Otherwise** (an intersection of gates, ``believed_arrived``): support-function LPs (HiGHS)
  whose variables are the belief errors ``e_2 .. e_(K+1)`` themselves, so each gate row
  involves two consecutive stages with the gate's own coefficients (a banded, sparse LP),
  solved in units of the gate's narrowest half-width around an outer bound of the admissible
  beliefs. The
  polygon's vertices in a few directions, then an LP per edge in its outward normal until no
  edge moves. Feasibility is decided first by the largest margin any sequence keeps to the
  gate (an LP): "empty" only when that margin is negative by more than the LP's precision.
  Each LP vertex is pulled into the admissible set (toward the point of largest margin) and
  the vertex reported is the end point of that admissible sequence.

**The coordinate bound.** The model answers only while positions and I-states stay within
:data:`~illusion.world.sensing.MAX_COORDINATE` (beyond it squared distances leave float64 and
the simulator refuses the action). When any admissible sequence visits a position or I-state
beyond it at some stage ``k <= K + 1`` (computed exactly for one gate: the zonotope's extent
at every stage; for the LP an outer bound), the question is outside the model and the answer
is a :class:`~illusion.errors.NumericalError`, never a set: under the motion-aware gate with
``|1 - K_r| > 1`` the belief error grows as ``|1 - K_r|^k`` whatever the producer does.

With ``believed_arrived`` the receiver must also believe it reached its goal after the K-th
action: ``e_(K+1) = 0`` exactly. The receiver's own termination test (``||e_k|| <
tolerance``) is not applied: these are the positions the producer can force if the receiver
keeps going for K stages.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from illusion.errors import InfeasibleError, InputError, NumericalError
from illusion.receivers.gates import GATE_RTOL
from illusion.world.sensing import EPS, MAX_COORDINATE, ROUNDOFF_STEPS

__all__ = ["MAX_STAGES", "Reach", "reachable_set"]

#: Relative tolerance of "an LP's support exceeds an edge's": below it the edge is final.
EDGE_RTOL = 1e-9

#: At most this many LPs (a polygon of K stages of an intersection of box gates has a few
#: vertices per gate row).
MAX_LPS = 2000

#: At most this many stages (the LP has 2 K variables and about 4 K m rows, all sparse).
MAX_STAGES = 2000

#: A certificate's gate quantity may lie outside the gate by this fraction of the gate's
#: largest width (plus the rounding of its terms): a tenth of the receiver's own allowance
#: (:data:`~illusion.receivers.gates.GATE_RTOL`), so a certificate replayed through the
#: simulator passes the receiver's test with room for the simulator's round-off.
CERTIFICATE_RTOL = GATE_RTOL / 10

#: The LP's data resolve the gate only while its terms (the actions, the receiver's actions
#: and the beliefs' range), measured in the gate's narrowest half-width, stay below this: a
#: row's activity then carries a round-off of at most ``eps x 1e7 = 2.2e-9`` of that
#: half-width, 45 times below HiGHS's primal feasibility tolerance (1e-7). Beyond it the
#: LP's "infeasible" or its vertices cannot be trusted.
LP_RANGE = 1e7

#: The largest margin to the gate (in half-widths) below which the admissible set is empty:
#: ten times HiGHS's feasibility tolerance, so that "empty" is a margin the LP's error cannot
#: explain. Between ``-PHASE1_RTOL`` and 0 the set is thin (a face, as when the belief can
#: just reach its goal), not empty.
PHASE1_RTOL = 1e-6

#: A vertex the pull into the admissible set moved by more than this fraction of the set's
#: size is no longer the LP's vertex to its tolerance: the set is then not reported as exact.
POLISH_RTOL = 1e-7

#: At most this many vertices x stages in the certificates (8 bytes x 2 each, 64 MB): a gate
#: whose step map rotates the box has up to 4 K vertices (the paper's two have 4).
MAX_CERTIFICATE_SIZE = 4_000_000

#: The step map ``S`` of a gate counts as invertible when its reciprocal condition number is
#: above this (``S^-1`` then loses at most 8 of float64's 16 digits).
INVERTIBLE_RCOND = 1e-8


@dataclass(frozen=True)
class Reach:
    """The reachable set at stage ``K + 1``.

    Attributes
    ----------
    stages : int
        ``K``.
    vertices : (n, 2) array
        Counter-clockwise vertices of the polygon (``n = 1`` or ``2`` when it degenerates to
        a point or a segment); each is the end point of its certificate.
    sequences : (n, K, 2) array
        For each vertex, an admissible ``u^p_1 .. u^p_K`` that ends there.
    exact : bool
        Whether the polygon is the set: for one gate the closed form (to rounding); for the
        LP to its tolerance, every vertex attained by an admissible sequence. ``False`` when a
        vertex could only be reached from inside (see ``note``).
    believed_arrived : bool
    note : str or None
        Why the set is not exact.
    """

    stages: int
    vertices: np.ndarray
    sequences: np.ndarray
    exact: bool
    believed_arrived: bool
    note: str | None = None

    @property
    def area(self) -> float:
        """The polygon's area (shoelace formula); 0 for a point or a segment."""
        v = self.vertices
        if len(v) < 3:
            return 0.0
        x, y = v[:, 0], v[:, 1]
        return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))

    def to_json(self) -> dict:
        """``reach.json``: ``{"stages", "vertices", "area", "exact", "believed_arrived"}``
        (and ``"note"`` when the set is not exact)."""
        doc = {
            "stages": self.stages,
            "vertices": self.vertices.tolist(),
            "area": self.area,
            "exact": self.exact,
            "believed_arrived": self.believed_arrived,
        }
        if self.note is not None:
            doc["note"] = self.note
        return doc


# ---------------------------------------------------------------------------------------------
# The model


@dataclass(frozen=True)
class _Model:
    """The affine model of one question: the gate's rows and the start.

    ``S``, ``M`` ``(m, 2)``, ``lower``, ``upper`` ``(m,)`` (rows infinite on both sides
    dropped); ``e1``, ``omega1``, ``goal`` ``(2,)``. Row ``i`` at stage ``k`` reads
    ``lower_i <= C_i e_k - S_i e_(k+1) <= upper_i`` with ``C = S + K_r M`` (as ``u^p_k = e_k
    - e_(k+1)``).
    """

    gain: float
    stages: int
    S: np.ndarray
    M: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    e1: np.ndarray
    omega1: np.ndarray
    goal: np.ndarray

    @property
    def C(self) -> np.ndarray:
        return self.S + self.gain * self.M

    @property
    def width(self) -> float:
        """The gate's largest finite width (the receiver's tolerance is relative to it)."""
        w = (self.upper - self.lower)[np.isfinite(self.upper - self.lower)]
        return float(np.max(w, initial=0.0))

    def replay(self, U: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The model run on actions ``U`` ``(n, K, 2)``: ``e`` ``(n, K + 1, 2)``, the gate
        quantities ``v`` ``(n, K, m)`` and the end points ``omega_(K+1)`` ``(n, 2)``."""
        n, K = U.shape[0], self.stages
        e = np.empty((n, K + 1, 2))
        e[:, 0] = self.e1
        omega = np.broadcast_to(self.omega1, (n, 2)).copy()
        for k in range(K):
            omega += self.gain * e[:, k]
            e[:, k + 1] = e[:, k] - U[:, k]
        v = U @ self.S.T + self.gain * (e[:, :K] @ self.M.T)
        return e, v, omega

    def violation(self, U: np.ndarray) -> np.ndarray:
        """Per sequence, the largest excess of ``v_k`` over the gate beyond its round-off,
        as a fraction of the gate's largest width (``<= CERTIFICATE_RTOL``: admissible)."""
        e, v, _ = self.replay(U)
        # the terms of v_k, and the I-states the receiver compares (its box's corners)
        iota = np.abs(self.goal - e).max(axis=2)
        corners = np.maximum(iota[:, :-1], iota[:, 1:])[:, :, None] * np.abs(self.S).sum(axis=1)
        terms = (
            np.abs(U) @ np.abs(self.S.T)
            + abs(self.gain) * (np.abs(e[:, :-1]) @ np.abs(self.M.T))
            + corners
        )
        rounding = (
            ROUNDOFF_STEPS
            * EPS
            * (
                terms
                + np.abs(np.nan_to_num(self.lower, posinf=0, neginf=0))
                + np.abs(np.nan_to_num(self.upper, posinf=0, neginf=0))
            )
        )
        excess = np.maximum(v - self.upper, self.lower - v) - rounding
        scale = self.width if self.width > 0 else 1.0
        return np.max(excess, axis=(1, 2), initial=-np.inf) / scale


def _model(receiver, start, stages: int) -> _Model:
    form = receiver.gate.linear_form()
    if form is None:
        raise InputError(
            "receiver.model",
            f"the {receiver.model!r} receiver has no gate: nothing bounds what the producer can "
            "make it believe, so every position is reachable (use a gated receiver)",
        )
    S = np.atleast_2d(np.asarray(form.step_map, dtype=float))
    M = np.atleast_2d(np.asarray(form.action_map, dtype=float))
    lower, upper = np.asarray(form.lower, float), np.asarray(form.upper, float)
    if np.any(lower > upper):
        raise InfeasibleError("no admissible action sequence: the gate is empty (lower > upper)")
    keep = np.isfinite(lower) | np.isfinite(upper)
    start = np.asarray(start, dtype=float)
    goal = np.asarray(receiver.goal, dtype=float)
    for name, x in (("start", start), ("receiver.goal", goal)):
        if x.shape != (2,) or not np.all(np.isfinite(x)) or np.max(np.abs(x)) > MAX_COORDINATE:
            raise InputError(
                name, f"must be 2 finite coordinates within +-{MAX_COORDINATE:g}, got {x.tolist()}"
            )
    return _Model(
        float(receiver.gain),
        int(stages),
        S[keep],
        M[keep],
        lower[keep],
        upper[keep],
        goal - start,
        start,
        goal,
    )


# ---------------------------------------------------------------------------------------------
# Extents: where admissible sequences can take the positions and I-states, stage by stage


@dataclass(frozen=True)
class _Boxes:
    """Per stage ``k = 1 .. K + 1`` (rows), a box holding every admissible ``e_k`` and
    ``omega_k``: ``(K + 1, 2)`` arrays ``e_lo``, ``e_hi``, ``w_lo``, ``w_hi``."""

    e_lo: np.ndarray
    e_hi: np.ndarray
    w_lo: np.ndarray
    w_hi: np.ndarray

    @staticmethod
    def around(centre_e, radius_e, centre_w, radius_w) -> _Boxes:
        """From centres and radii; an overflowed (NaN) bound is no bound."""

        def side(x, missing):
            return np.where(np.isnan(x), missing, x)

        with np.errstate(invalid="ignore"):
            return _Boxes(
                side(centre_e - radius_e, -np.inf),
                side(centre_e + radius_e, np.inf),
                side(centre_w - radius_w, -np.inf),
                side(centre_w + radius_w, np.inf),
            )

    def intersect(self, other: _Boxes) -> _Boxes:
        return _Boxes(
            np.maximum(self.e_lo, other.e_lo),
            np.minimum(self.e_hi, other.e_hi),
            np.maximum(self.w_lo, other.w_lo),
            np.minimum(self.w_hi, other.w_hi),
        )


def _square(model: _Model, rows: list[int]) -> tuple[np.ndarray, np.ndarray] | None:
    """``(A, B)`` of ``e_(k+1) = A e_k + B v_k`` for two gate rows with an invertible step
    map and finite bounds (``B = -S^-1``, ``A = I + K_r S^-1 M``), else ``None``."""
    S, M = model.S[rows], model.M[rows]
    if not (np.all(np.isfinite(model.lower[rows])) and np.all(np.isfinite(model.upper[rows]))):
        return None
    if S.shape != (2, 2) or 1.0 / np.linalg.cond(S) < INVERTIBLE_RCOND:
        return None
    Sinv = np.linalg.inv(S)
    return np.eye(2) + model.gain * Sinv @ M, -Sinv


def _forward_boxes(model: _Model, rows: list[int], A, B) -> _Boxes:
    """The exact extent of ``e_k`` and ``omega_k`` over ``v_k`` in the box of ``rows``.

    ``e_(k+1) = A^k e_1 + sum_(j<=k) A^(k-j) B v_j`` and ``omega_(k+1) = omega_1 + K_r
    sum_(i<=k) e_i``: with ``P_n = A^n B`` and ``Q_n = P_0 + .. + P_n`` the box's half-widths
    ``h`` give the radii ``sum_(n<k) |P_n| h`` of ``e_(k+1)`` and ``|K_r| sum_(n<k-1) |Q_n|
    h`` of ``omega_(k+1)`` around the centre path (every ``v_k`` at the box's centre); the
    largest coordinate of a zonotope is its centre's plus its radius, attained.
    """
    K, gain = model.stages, model.gain
    lo, hi = model.lower[rows], model.upper[rows]
    vbar, h = 0.5 * (lo + hi), 0.5 * (hi - lo)
    ce = np.empty((K + 1, 2))
    cw = np.empty((K + 1, 2))
    re = np.zeros((K + 1, 2))
    rw = np.zeros((K + 1, 2))
    ce[0], cw[0] = model.e1, model.omega1
    P, Q = B.copy(), np.zeros((2, 2))
    Bv = B @ vbar
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(K):
            ce[k + 1] = A @ ce[k] + Bv
            cw[k + 1] = cw[k] + gain * ce[k]
            re[k + 1] = re[k] + np.abs(P) @ h
            rw[k + 1] = rw[k] + (abs(gain) * (np.abs(Q) @ h) if k >= 1 else 0.0)
            Q = Q + P
            P = A @ P
    return _Boxes.around(ce, re, cw, rw)


def _backward_boxes(model: _Model, rows: list[int], A, B) -> _Boxes | None:
    """With ``e_(K+1) = 0``: ``e_k = -sum_(j>=k) A^-(j-k+1) B v_j``, the extent of ``e_k``
    over the box of ``rows`` (the positions unbounded); ``None`` when ``A`` is singular."""
    if 1.0 / np.linalg.cond(A) < INVERTIBLE_RCOND:
        return None
    K = model.stages
    lo, hi = model.lower[rows], model.upper[rows]
    vbar, h = 0.5 * (lo + hi), 0.5 * (hi - lo)
    Ai = np.linalg.inv(A)
    ce = np.zeros((K + 1, 2))
    re = np.zeros((K + 1, 2))
    P = Ai @ B
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(K - 1, -1, -1):  # e_(k+1), k = K-1 .. 0, from e_(K+1) = 0
            ce[k] = ce[k + 1] - P @ vbar
            re[k] = re[k + 1] + np.abs(P) @ h
            P = Ai @ P
    ce[0], re[0] = model.e1, 0.0
    unbounded = np.full((K + 1, 2), np.inf)
    return _Boxes.around(ce, re, np.zeros((K + 1, 2)), unbounded)


def _outside(model: _Model, boxes: _Boxes, exact: bool) -> None:
    """Raise :class:`NumericalError` at the first stage whose positions or I-states can lie
    beyond the coordinate bound."""
    iota = np.maximum(np.abs(model.goal - boxes.e_lo), np.abs(model.goal - boxes.e_hi))
    omega = np.maximum(np.abs(boxes.w_lo), np.abs(boxes.w_hi))
    far = np.maximum(iota.max(axis=1), omega.max(axis=1))
    far = np.where(np.isnan(far), np.inf, far)
    beyond = np.flatnonzero(far > MAX_COORDINATE)
    if beyond.size == 0:
        return
    k = int(beyond[0])  # row k is stage k + 1
    what = "an I-state" if iota[k].max() >= omega[k].max() else "a position"
    largest = f"{far[k]:.3g}" if np.isfinite(far[k]) else "beyond float64"
    bound = (
        f"beyond the coordinate bound {MAX_COORDINATE:g} (where squared distances leave float64)"
    )
    if exact:
        A, _ = _square(model, [0, 1])
        rho = float(np.max(np.abs(np.linalg.eigvals(A))))
        growth = (
            f"the belief error grows by a factor {rho:.4g} per stage under this gate"
            if rho > 1.0
            else f"the gate's bounds {_pairs(model)} let the beliefs move that far"
        )
        why = (
            f"admissible sequences put {what} at coordinates up to {largest}, {bound}: "
            f"{growth} (K_r = {model.gain:g}); at most {k - 1} stages can be answered"
        )
    else:
        why = (
            f"admissible sequences may put {what} at coordinates up to {largest} (a bound "
            f"from the gate's rows), {bound}"
        )
    raise NumericalError(f"the question is outside the model: after {k} actions {why}")


def _pairs(model: _Model) -> str:
    """The gate's rows' bounds as ``[[lower, upper], ...]`` (``Theta`` for a box gate)."""
    rows = ", ".join(f"[{lo:g}, {hi:g}]" for lo, hi in zip(model.lower, model.upper, strict=True))
    return f"[{rows}]"


def _boxes(model: _Model, believed_arrived: bool) -> tuple[_Boxes, bool]:
    """Boxes holding every admissible ``e_k``, ``omega_k`` (the intersection of the exact
    extents of every pair of gate rows that is a gate of its own, and with
    ``believed_arrived`` of their backward extents from ``e_(K+1) = 0``), and whether they
    are the exact extent (one gate, no ``believed_arrived``)."""
    m, K = len(model.S), model.stages
    boxes, pairs = None, 0
    for i in range(m):
        for j in range(i + 1, m):
            ab = _square(model, [i, j])
            if ab is None:
                continue
            pairs += 1
            b = _forward_boxes(model, [i, j], *ab)
            if believed_arrived:
                back = _backward_boxes(model, [i, j], *ab)
                b = b if back is None else b.intersect(back)
            boxes = b if boxes is None else boxes.intersect(b)
    if boxes is None:
        raise NumericalError(
            "the question is outside the model: no two rows of the gate bound the action (an "
            "invertible step map with finite bounds), so nothing keeps the admissible "
            f"sequences within the coordinate bound {MAX_COORDINATE:g}"
        )
    if believed_arrived or pairs > 1:  # omega_k within omega_1 + K_r sum_(i<k) [e_i]
        lo = np.vstack([np.zeros((1, 2)), np.cumsum(boxes.e_lo[:-1], axis=0)])
        hi = np.vstack([np.zeros((1, 2)), np.cumsum(boxes.e_hi[:-1], axis=0)])
        g = model.gain
        w_lo = model.omega1 + np.minimum(g * lo, g * hi)
        w_hi = model.omega1 + np.maximum(g * lo, g * hi)
        boxes = boxes.intersect(_Boxes(boxes.e_lo, boxes.e_hi, w_lo, w_hi))
    if believed_arrived:
        boxes.e_lo[K] = np.maximum(boxes.e_lo[K], 0.0)
        boxes.e_hi[K] = np.minimum(boxes.e_hi[K], 0.0)
    # Each box holds every admissible e_k: one empty by more than its rounding proves that
    # there is none (e.g. a belief error that must grow forward but shrink to 0 backward).
    with np.errstate(invalid="ignore"):
        rounding = EDGE_RTOL * (np.abs(boxes.e_lo) + np.abs(boxes.e_hi) + model.width)
        if np.any(boxes.e_lo - boxes.e_hi > rounding):
            raise _infeasible(believed_arrived)
    return boxes, (m == 2 and pairs == 1 and not believed_arrived)


# ---------------------------------------------------------------------------------------------
# One gate: the zonotope in closed form


def _zonotope(model: _Model) -> Reach:
    """The set for one gate with an invertible step map: ``omega_(K+1) = c + sum_j W_j v_j``
    with ``v_j`` in the box ``[lower, upper]`` independently, a zonotope.

    ``W_j = K_r Q_(K-1-j)`` (:func:`_forward_boxes`); its generators ``W_j[:, i] h_i``
    (``(2 K, 2)``), oriented into the upper half-plane and sorted by angle, give the vertices
    counter-clockwise from the lowest: all generators at ``-1``, then each group of parallel
    ones switched to ``+1`` in turn, then back to ``-1``. Each vertex is the end point of its
    certificate, every ``v_k`` at a corner of the box, run through the model.
    """
    K, gain = model.stages, model.gain
    A, B = _square(model, [0, 1])
    vbar, h = 0.5 * (model.lower + model.upper), 0.5 * (model.upper - model.lower)
    # W_j for j = 1 .. K: K_r Q_(K-1-j), Q_n = sum_(i<=n) A^i B; W_K = 0.
    Q = np.zeros((K, 2, 2))
    P, acc = B.copy(), np.zeros((2, 2))
    for n in range(K - 1):
        acc = acc + P
        Q[n] = acc
        P = A @ P
    W = np.zeros((K, 2, 2))
    for j in range(K - 1):
        W[j] = gain * Q[K - 2 - j]
    gens = (W * h[None, None, :]).transpose(0, 2, 1).reshape(2 * K, 2)  # row (j, i)
    size = float(np.max(np.abs(gens), initial=0.0))
    live = np.flatnonzero(np.max(np.abs(gens), axis=1) > EPS * size) if size > 0 else []
    flip = np.ones(2 * K)
    g = gens.copy()
    down = (g[:, 1] < 0) | ((g[:, 1] == 0) & (g[:, 0] < 0))
    g[down] *= -1
    flip[down] = -1
    angle = np.arctan2(g[:, 1], g[:, 0])
    order = [int(i) for i in np.asarray(live)[np.argsort(angle[live], kind="stable")]]
    groups: list[list[int]] = []
    for i in order:
        if groups:
            a = g[groups[-1][0]]
            cross = a[0] * g[i][1] - a[1] * g[i][0]
            if abs(cross) <= EDGE_RTOL * np.linalg.norm(a) * np.linalg.norm(g[i]):
                groups[-1].append(i)
                continue
        groups.append([i])
    r = len(groups)
    if 2 * r * K > MAX_CERTIFICATE_SIZE:
        raise InputError(
            "stages",
            f"{K} stages of this gate give a polygon of {2 * r} vertices, whose certificates "
            f"exceed {MAX_CERTIFICATE_SIZE:g} actions; ask for fewer stages",
        )
    # Sign patterns (canonical orientation) of the 2 r vertices, or the one point.
    patterns = []
    if r == 0:
        patterns.append(np.zeros(2 * K))
    else:
        for t in range(2 * r if r > 1 else 2):
            xi = np.zeros(2 * K)
            for q, group in enumerate(groups):
                on = q < t if t <= r else q >= t - r
                xi[group] = 1.0 if on else -1.0
            patterns.append(xi)
    xi = np.array(patterns) * flip[None, :]  # (n, 2 K): the actual signs of v_(j, i)
    V = vbar[None, None, :] + xi.reshape(len(xi), K, 2) * h[None, None, :]
    # The certificate: u^p_k = S^-1 (v_k - K_r M e_k) along the model.
    Sinv = -B
    n = len(V)
    U = np.empty((n, K, 2))
    e = np.broadcast_to(model.e1, (n, 2)).copy()
    for k in range(K):
        U[:, k] = (V[:, k] - gain * e @ model.M.T) @ Sinv.T
        e = e - U[:, k]
    _, _, ends = model.replay(U)
    bad = model.violation(U) > CERTIFICATE_RTOL
    note = None
    if np.any(bad):  # never expected: the corners are admissible by construction
        note = f"{int(bad.sum())} vertices' certificates break the gate by round-off; left out"
        ends, U = ends[~bad], U[~bad]
    return Reach(K, ends, U, note is None, False, note)


# ---------------------------------------------------------------------------------------------
# The LP: belief errors as variables


@dataclass
class _LP:
    """The polytope of admissible ``x = (e_2 .. e_(K+1) - mid) / sigma`` (``(2 K,)``):
    ``A x`` within ``[lo, hi]`` (sparse, rows normalised), ``x`` within ``[x_lo, x_hi]``."""

    A: object
    lo: np.ndarray
    hi: np.ndarray
    x_lo: np.ndarray
    x_hi: np.ndarray
    mid: np.ndarray  # (K + 1, 2): e_k = mid_k + sigma x_k (x_1 = 0)
    sigma: float


def _build_lp(model: _Model, boxes: _Boxes, believed_arrived: bool) -> _LP:
    """Rows ``lower_i <= C_i e_k - S_i e_(k+1) <= upper_i`` in ``x``: each divided by its
    largest coefficient, the beliefs measured from the middle ``mid_k`` of their box in units
    of ``sigma``, the gate's narrowest half-width (so that HiGHS's tolerance resolves every
    row). The constant of row ``i`` at stage ``k`` is ``S_i (mid_k - mid_(k+1)) + K_r M_i
    mid_k``: the beliefs' size enters only through the receiver's action ``K_r e_k``, the
    differences of consecutive beliefs being the actions."""
    from scipy import sparse

    K, m = model.stages, len(model.S)
    C, S, KM = model.C, model.S, model.gain * model.M
    norm = np.maximum(np.abs(C).max(axis=1), np.abs(S).max(axis=1))
    norm = np.where(norm > 0, norm, 1.0)
    half = 0.5 * (model.upper - model.lower) / norm
    half = half[np.isfinite(half) & (half > 0)]
    if half.size:
        sigma = float(np.min(half))
    else:  # a gate of zero width: its rows are equalities; any unit will do
        sigma = max(float(np.max(np.abs(model.e1))), 1.0)
    mid = 0.5 * (boxes.e_lo + boxes.e_hi)
    mid[0] = model.e1
    if believed_arrived:
        mid[K] = 0.0
    radius = 0.5 * (boxes.e_hi - boxes.e_lo)
    step = mid[:-1] - mid[1:]  # (K, 2): the actions of the middle path
    terms = (
        np.abs(step) @ np.abs(S.T)
        + np.abs(mid[:-1]) @ np.abs(KM.T)
        + np.max(radius) * (np.abs(C) + np.abs(S)).sum(axis=1)
    )  # (K, m)
    span = float(np.max(terms / norm)) / sigma
    if not np.isfinite(span) or span > LP_RANGE:
        raise NumericalError(
            f"the reach LP cannot resolve the gate: its data span {span:.3g} of the gate's "
            f"narrowest half-width {sigma:.3g}, beyond {LP_RANGE:g} (the LP's round-off would "
            "reach its feasibility tolerance)"
        )
    rows, cols, vals, lo, hi = [], [], [], [], []
    for k in range(K):  # stage k + 1: C e_(k+1) - S e_(k+2); variables x_(k+1) (k >= 1), x_(k+2)
        r = S @ step[k] + KM @ mid[k]
        for i in range(m):
            row = k * m + i
            if k >= 1:
                for a in range(2):
                    rows.append(row), cols.append(2 * (k - 1) + a), vals.append(C[i, a] / norm[i])
            for a in range(2):
                rows.append(row), cols.append(2 * k + a), vals.append(-S[i, a] / norm[i])
            lo.append((model.lower[i] - r[i]) / (sigma * norm[i]))
            hi.append((model.upper[i] - r[i]) / (sigma * norm[i]))
    A = sparse.csr_matrix((vals, (rows, cols)), shape=(K * m, 2 * K))
    slack = 1e-6  # the boxes are implied bounds: widened past their rounding (eps x span)
    x_lo = ((boxes.e_lo[1:] - mid[1:]) / sigma - slack).reshape(-1)
    x_hi = ((boxes.e_hi[1:] - mid[1:]) / sigma + slack).reshape(-1)
    if believed_arrived:
        x_lo[-2:], x_hi[-2:] = 0.0, 0.0
    return _LP(A, np.array(lo), np.array(hi), x_lo, x_hi, mid, sigma)


def _infeasible(believed_arrived: bool) -> InfeasibleError:
    return InfeasibleError(
        "no admissible action sequence: within the gate the belief cannot reach the "
        "receiver's goal in this many stages"
        if believed_arrived
        else "no admissible action sequence: the gate cannot be kept for this many stages"
    )


#: HiGHS's ways of solving an LP, tried in turn when one ends without an answer: its simplex
#: can stop on the degenerate margin LP with model status "unknown" (anti-cycling, HiGHS issue
#: 2108) or after a presolve that misjudges it (issue 2511); without presolve, or by the
#: interior-point method, the same LP is solved.
HIGHS_ATTEMPTS = (("highs", {}), ("highs", {"presolve": False}), ("highs-ipm", {}))


def _linprog(c, A_ub, b_ub, A_eq, b_eq, bounds, what: str):
    """``min c x`` by HiGHS: the first optimal answer of :data:`HIGHS_ATTEMPTS`; ``None`` when
    every attempt says infeasible. Any other end of every attempt is a
    :class:`NumericalError` naming the statuses."""
    from scipy.optimize import linprog

    ends = []
    for method, options in HIGHS_ATTEMPTS:
        res = linprog(
            c,
            A_ub=A_ub,
            b_ub=b_ub,
            A_eq=A_eq,
            b_eq=b_eq,
            bounds=bounds,
            method=method,
            options=options,
        )
        if res.status == 0 and res.x is not None:
            return np.asarray(res.x, dtype=float)
        ends.append((res.status, res.message))
    if all(status == 2 for status, _ in ends):
        return None
    said = "; ".join(
        f"{method}{' without presolve' if options else ''}: {message}"
        for (method, options), (_, message) in zip(HIGHS_ATTEMPTS, ends, strict=True)
    )
    raise NumericalError(
        f"the reach LP ({what}) has no answer from HiGHS in {len(ends)} attempts ({said}); "
        "the admissible set is too thin or its data too wide for the LP's precision"
    )


def _solve(c, A_ub, b_ub, A_eq, b_eq, bounds, what: str) -> np.ndarray:
    """A support LP: the set is not empty (decided by the margin), so "infeasible" here is a
    :class:`NumericalError` too."""
    x = _linprog(c, A_ub, b_ub, A_eq, b_eq, bounds, what)
    if x is None:
        raise NumericalError(
            f"the reach LP ({what}) says infeasible although a sequence keeps the gate: the "
            "admissible set is too thin for the LP's precision"
        )
    return x


def _ub_rows(lp: _LP):
    """``A x <= hi`` and ``-A x <= -lo`` for the finite sides; equalities where
    ``lo == hi``."""
    from scipy import sparse

    eq = lp.lo == lp.hi
    up = np.isfinite(lp.hi) & ~eq
    dn = np.isfinite(lp.lo) & ~eq
    A_ub = sparse.vstack([lp.A[up], -lp.A[dn]]).tocsr()
    b_ub = np.concatenate([lp.hi[up], -lp.lo[dn]])
    A_eq = lp.A[eq] if np.any(eq) else None
    b_eq = lp.hi[eq] if np.any(eq) else None
    return A_ub, b_ub, A_eq, b_eq


def _margin(lp: _LP, believed_arrived: bool) -> tuple[float, np.ndarray]:
    """The largest margin ``t`` (in half-widths) by which a sequence keeps inside every
    inequality row, ``A x + t <= hi``, ``A x - t >= lo`` (``t <= 1``), and its point.

    Raises :class:`InfeasibleError` when ``t < -PHASE1_RTOL``: every sequence breaks some row
    by more than the LP's error.
    """
    from scipy import sparse

    A_ub, b_ub, A_eq, b_eq = _ub_rows(lp)
    n = A_ub.shape[1]
    A_t = sparse.hstack([A_ub, np.ones((A_ub.shape[0], 1))]).tocsr()
    A_e = None if A_eq is None else sparse.hstack([A_eq, np.zeros((A_eq.shape[0], 1))]).tocsr()
    c = np.zeros(n + 1)
    c[-1] = -1.0
    bounds = [*zip(lp.x_lo, lp.x_hi, strict=True), (None, 1.0)]
    x = _linprog(c, A_t, b_ub, A_e, b_eq, bounds, "the gate's margin")
    if x is None:  # only the equalities (or the implied bounds) can make this empty
        raise _infeasible(believed_arrived)
    t = float(x[-1])
    if t < -PHASE1_RTOL:
        raise _infeasible(believed_arrived)
    return t, x[:-1]


def _lp_set(model: _Model, boxes: _Boxes, believed_arrived: bool) -> Reach:
    """The polygon by support functions over the LP in belief errors (module docstring)."""
    K, gain = model.stages, model.gain
    lp = _build_lp(model, boxes, believed_arrived)
    t, centre = _margin(lp, believed_arrived)
    A_ub, b_ub, A_eq, b_eq = _ub_rows(lp)
    bounds = list(zip(lp.x_lo, lp.x_hi, strict=True))
    # omega_(K+1) = omega_1 + K_r (e_1 + sum_(k=2..K) e_k): in x, K_r sigma sum_(k=2..K) x_k.
    pick = np.zeros((2, 2 * K))
    for k in range(K - 1):
        pick[:, 2 * k : 2 * k + 2] = np.eye(2)
    sign = 1.0 if gain > 0 else -1.0

    def vertex(direction):
        x = _solve(
            -sign * (np.asarray(direction, float) @ pick), A_ub, b_ub, A_eq, b_eq, bounds, "support"
        )
        return sign * (pick @ x), x

    found = [vertex(d) for d in ((1, 0), (0, 1), (-1, 0), (0, -1))]
    points, xs = _hull(found)
    lps = 4
    scale = _size(np.array([p for p, _ in found])) or 1.0  # 1: a gate's half-width
    changed = True
    while changed and len(points) >= 2:
        changed = False
        n = len(points)
        for i in range(n):
            a, b = points[i], points[(i + 1) % n]
            edge = b - a
            normal = np.array([edge[1], -edge[0]])  # outward for counter-clockwise order
            norm = float(np.linalg.norm(normal))
            if norm <= EDGE_RTOL * scale:
                continue
            normal /= norm
            p, x = vertex(normal)
            lps += 1
            if float(normal @ (p - a)) > EDGE_RTOL * scale:
                found.append((p, x))
                changed = True
            if lps > MAX_LPS:
                raise NumericalError(f"the reachable polygon did not close within {MAX_LPS} LPs")
        points, xs = _hull(found)
    return _certified(model, lp, xs, centre, t, believed_arrived)


def _certified(
    model: _Model, lp: _LP, xs: np.ndarray, centre: np.ndarray, t: float, believed: bool
) -> Reach:
    """Each LP vertex as an admissible sequence: pulled toward the point of largest margin
    ``centre`` just far enough that every row holds, ``x + lam (centre - x)`` (the set is
    convex); the vertex reported is that sequence's end point in the model."""
    K = model.stages

    step = lp.mid[:-1] - lp.mid[1:]

    def actions(x):  # u_k = e_k - e_(k+1), from the middle path's actions and the offsets
        offset = np.vstack([np.zeros((1, 2)), x.reshape(K, 2)])
        return step + lp.sigma * (offset[:-1] - offset[1:])

    def excess(x):
        ax = lp.A @ x
        return np.maximum(ax - lp.hi, lp.lo - ax)

    seqs, moved = [], []
    slack_c = -excess(centre)
    proper = lp.lo < lp.hi  # an equality row cannot be kept with a margin
    for x in xs:
        over = excess(x)
        lam = 0.0
        if t > 0:
            need = (over > 0) & proper
            if np.any(need):
                lam = float(np.max(over[need] / (over[need] + slack_c[need])))
        seqs.append(actions(x + lam * (centre - x)))
        moved.append(lam)
    U = np.array(seqs)
    _, _, ends = model.replay(U)
    raw = model.replay(np.array([actions(x) for x in xs]))[2]
    ok = model.violation(U) <= CERTIFICATE_RTOL
    if not np.any(ok):
        raise NumericalError(
            "the reach LP's vertices could not be made admissible to the gate's tolerance "
            f"({CERTIFICATE_RTOL:g} of its width): the admissible set is too thin"
        )
    size = max(float(np.max(np.ptp(raw, axis=0))), abs(model.gain) * lp.sigma)
    shift = float(np.max(np.linalg.norm(ends - raw, axis=1)))
    notes = []
    if not np.all(ok):
        notes.append(f"{int((~ok).sum())} vertices' sequences break the gate; left out")
    if shift > POLISH_RTOL * size:
        notes.append(
            f"vertices moved by up to {shift:.3g} ({shift / size:.2g} of the set's size) to be "
            "reached admissibly: the polygon lies inside the set by that much"
        )
    points, seqs_ok = _hull(list(zip(ends[ok], U[ok], strict=True)))
    note = "; ".join(notes) or None
    return Reach(K, points, seqs_ok, note is None, believed, note)


# ---------------------------------------------------------------------------------------------


def reachable_set(
    receiver, start: np.ndarray, stages: int, *, believed_arrived: bool = False
) -> Reach:
    """The true positions reachable at stage ``K + 1`` with every I-state plausible.

    Parameters
    ----------
    receiver : Receiver
        With a gate that has a linear form.
    start : (2,) array
        ``omega_1 = iota_1`` (``receiver.start`` of a scenario).
    stages : int
        ``K >= 1``.
    believed_arrived : bool
        Also ``e_(K+1) = 0``.

    Raises
    ------
    InputError
        ``K`` out of range, or a receiver without a gate.
    InfeasibleError
        No admissible sequence (``believed_arrived`` beyond the gate's reach in K stages).
    NumericalError
        Admissible sequences leave the coordinate bound within K stages (the question is
        outside the model), or the LP cannot resolve the gate.
    """
    if isinstance(stages, bool) or not isinstance(stages, (int, np.integer)) or stages < 1:
        raise InputError("stages", f"must be an integer >= 1, got {stages!r}")
    if stages > MAX_STAGES:
        raise InputError("stages", f"at most {MAX_STAGES}, got {stages}")
    model = _model(receiver, start, int(stages))
    boxes, exact_extent = _boxes(model, believed_arrived)
    _outside(model, boxes, exact_extent)
    if exact_extent:
        return _zonotope(model)
    return _lp_set(model, boxes, believed_arrived)


def _size(points: np.ndarray) -> float:
    """The extent of ``points`` ``(n, 2)``: the larger side of their bounding box."""
    return float(np.max(np.ptp(points, axis=0))) if len(points) else 0.0


def _hull(found: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Counter-clockwise convex hull of the points found (monotone chain), with their data.

    Points closer than ``EDGE_RTOL`` of the points' own extent are one, and three whose cross
    product is below ``EDGE_RTOL`` of the extent squared are collinear: relative to the set,
    not to its coordinates, so a small set far from the origin keeps its shape.
    """
    pts = np.array([p for p, _ in found])
    seqs = np.array([U for _, U in found])
    scale = _size(pts)
    if scale == 0:
        return pts[:1], seqs[:1]
    order = np.lexsort((pts[:, 1], pts[:, 0]))
    unique: list[int] = []
    for i in order:
        if not unique or np.max(np.abs(pts[i] - pts[unique[-1]])) > EDGE_RTOL * scale:
            unique.append(int(i))
    if len(unique) <= 2:
        return pts[unique], seqs[unique]

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    def chain(indices):
        out: list[int] = []
        for i in indices:
            while len(out) >= 2 and cross(pts[out[-2]], pts[out[-1]], pts[i]) <= (
                EDGE_RTOL * scale * scale
            ):
                out.pop()
            out.append(i)
        return out

    lower = chain(unique)
    upper = chain(list(reversed(unique)))
    hull = lower[:-1] + upper[:-1]
    return pts[hull], seqs[hull]


def figure_reach(
    reach: Reach, receiver, start: np.ndarray, producer_goal, *, title: str, reason=None
):
    """The reachable polygon in the scene (:func:`illusion.viz.reach.figure_reach`)."""
    from illusion.viz.reach import figure_reach as draw

    return draw(reach, receiver, start, producer_goal, title=title, reason=reason)
