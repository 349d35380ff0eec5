"""Reachable illusions: the true positions a producer can force in K stages, plausibly.

In the paper's model (eq. lin_model, an omniscient producer, exact sensing) the producer
chooses ``u^p_1 .. u^p_K`` and the receiver follows its policy ``u^r_k = K_r e_k``:

    e_(k+1) = e_k - u^p_k,        omega_(k+1) = omega_k + K_r e_k,

from ``omega_1 = iota_1 = receiver.start`` and ``e_1 = x_G^r - omega_1``. Every I-state
``iota_(k+1)``, ``k = 1 .. K``, must pass the receiver's gate (G) ``lower <= S u^p_k + M
K_r e_k <= upper`` (:meth:`~illusion.receivers.gates.Gate.linear_form`). Both the end point
``omega_(K+1)`` and the constraints are affine in ``U = (u^p_1, .., u^p_K)``, so the set of
end points is the image of a polytope under a linear map: a convex polygon. It is computed
exactly (to the LP solver's tolerance, relative to the size of the gate's bounds and of
``e_1``: the LPs are solved in those units, around the set's centre of the model) by the
support-function method: the polygon's
vertices in a few directions, then, for each edge of the polygon found so far, an LP in its
outward normal; a vertex beyond the edge is added, and the method stops when no edge moves
(at most one LP per edge of the final polygon, plus one per vertex). Each vertex comes with
the action sequence that reaches it (a certificate: it can be replayed through the loop).

With ``believed_arrived`` the receiver must also believe it reached its goal after the K-th
action: ``e_(K+1) = 0`` exactly (an equality constraint).

The receiver's own termination test (``||e_k|| < tolerance``) is not applied: these are the
positions the producer can force if the receiver keeps going for K stages.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from illusion.errors import InfeasibleError, InputError, NumericalError

__all__ = ["Reach", "end_map", "reachable_set"]

#: Relative tolerance of "an LP's support exceeds an edge's": below it the edge is final.
EDGE_RTOL = 1e-9

#: At most this many LPs (a polygon of K stages of a box gate has at most 4 vertices; of an
#: intersection of gates, a few per gate row).
MAX_LPS = 2000

#: At most this many stages (the LPs have 2 K variables and 2 K m rows).
MAX_STAGES = 2000


@dataclass(frozen=True)
class Reach:
    """The reachable set at stage ``K + 1``.

    Attributes
    ----------
    stages : int
        ``K``.
    vertices : (n, 2) array
        Counter-clockwise vertices of the polygon (``n = 1`` or ``2`` when it degenerates to
        a point or a segment).
    sequences : (n, K, 2) array
        For each vertex, an admissible ``u^p_1 .. u^p_K`` that ends there.
    exact : bool
        Whether the polygon is the exact set (always, for a gate with a linear form).
    believed_arrived : bool
    """

    stages: int
    vertices: np.ndarray
    sequences: np.ndarray
    exact: bool
    believed_arrived: bool

    @property
    def area(self) -> float:
        """The polygon's area (shoelace formula); 0 for a point or a segment."""
        v = self.vertices
        if len(v) < 3:
            return 0.0
        x, y = v[:, 0], v[:, 1]
        return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))

    def to_json(self) -> dict:
        """``reach.json``: ``{"stages", "vertices", "area", "exact", "believed_arrived"}``."""
        return {
            "stages": self.stages,
            "vertices": self.vertices.tolist(),
            "area": self.area,
            "exact": self.exact,
            "believed_arrived": self.believed_arrived,
        }


def end_map(gain: float, stages: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The linear maps of the model from ``U`` (``(2 K,)``, ``u^p_k`` in rows ``2k-2, 2k-1``).

    Returns
    -------
    L : (2, 2 K) array
        ``omega_(K+1) = omega_1 + K K_r e_1 + L U``: ``L`` block ``j`` is
        ``-K_r (K - j) I`` (``u^p_j`` lowers every later ``e_k``, ``k > j``).
    E : (2 K, 2 K) array
        ``e_k = e_1 + (E U)_k``: block ``(k, j)`` is ``-I`` for ``j < k``.
    F : (2, 2 K) array
        ``e_(K+1) = e_1 + F U``: every block ``-I``.
    """
    K, eye = stages, np.eye(2)
    L = np.hstack([-gain * (K - j) * eye for j in range(1, K + 1)])
    E = np.zeros((2 * K, 2 * K))
    for k in range(K):
        for j in range(k):
            E[2 * k : 2 * k + 2, 2 * j : 2 * j + 2] = -eye
    F = np.hstack([-eye] * K)
    return L, E, F


def _constraints(receiver, start, stages: int, believed_arrived: bool):
    """``A_ub U <= b_ub`` (the gate at every stage) and ``A_eq U = b_eq`` (believed arrived)."""
    form = receiver.gate.linear_form()
    if form is None:
        raise InputError(
            "receiver.model",
            f"the {receiver.model!r} receiver has no gate: nothing bounds what the producer can "
            "make it believe, so every position is reachable (use a gated receiver)",
        )
    S = np.asarray(form.step_map, dtype=float)
    M = np.asarray(form.action_map, dtype=float)
    lower, upper = np.asarray(form.lower, float), np.asarray(form.upper, float)
    K, gain = stages, float(receiver.gain)
    e1 = np.asarray(receiver.goal, float) - np.asarray(start, float)
    _, E, F = end_map(gain, K)
    rows, rhs = [], []
    for k in range(K):
        # v_k = S u_k + M K_r e_k = S u_k + M K_r (e_1 + E_k U)
        V = gain * M @ E[2 * k : 2 * k + 2]
        V[:, 2 * k : 2 * k + 2] += S
        c = gain * M @ e1
        for i in range(S.shape[0]):
            if np.isfinite(upper[i]):
                rows.append(V[i]), rhs.append(upper[i] - c[i])
            if np.isfinite(lower[i]):
                rows.append(-V[i]), rhs.append(c[i] - lower[i])
    A_ub, b_ub = np.array(rows), np.array(rhs)
    if believed_arrived:
        return A_ub, b_ub, F, -e1
    return A_ub, b_ub, None, None


def _support(direction, L, A_ub, b_ub, A_eq, b_eq) -> np.ndarray:
    """The ``U`` maximising ``direction . (L U)`` over the polytope (HiGHS)."""
    from scipy.optimize import linprog

    c = -(np.asarray(direction) @ L)
    res = linprog(
        c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=(None, None), method="highs"
    )
    if res.status == 2:
        raise InfeasibleError(
            "no admissible action sequence: within the gate the belief cannot reach the "
            "receiver's goal in this many stages"
            if A_eq is not None
            else "no admissible action sequence: the gate cannot be kept for this many stages"
        )
    if res.status != 0:
        raise NumericalError(f"the support LP failed: {res.message}")
    return np.asarray(res.x, dtype=float)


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
    """
    if isinstance(stages, bool) or not isinstance(stages, (int, np.integer)) or stages < 1:
        raise InputError("stages", f"must be an integer >= 1, got {stages!r}")
    if stages > MAX_STAGES:
        raise InputError("stages", f"at most {MAX_STAGES}, got {stages}")
    A_ub, b_ub, A_eq, b_eq = _constraints(receiver, start, int(stages), believed_arrived)
    K, gain = int(stages), float(receiver.gain)
    L, _, _ = end_map(gain, K)
    e1 = np.asarray(receiver.goal, float) - np.asarray(start, float)
    base = np.asarray(start, float) + K * gain * e1
    # The LP's tolerances are absolute: solve in units of the data's own size (the bounds
    # scale with Theta and e_1), relative to ``base``, so a scene of any size and anywhere
    # gets the same digits. U = sigma U', omega_(K+1) = base + sigma L U'.
    sigma = max(float(np.max(np.abs(b_ub), initial=0.0)), _largest(b_eq))
    sigma = sigma if sigma > 0 else 1.0
    b_ub = b_ub / sigma
    b_eq = None if b_eq is None else b_eq / sigma

    def vertex(direction):
        U = _support(direction, L, A_ub, b_ub, A_eq, b_eq)
        return L @ U, U

    found = [vertex(d) for d in ((1, 0), (0, 1), (-1, 0), (0, -1))]
    points, seqs = _hull(found)
    lps = 4
    scale = 1.0 + float(np.max(np.abs(np.array([p for p, _ in found]))))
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
            p, U = vertex(normal)
            lps += 1
            if float(normal @ (p - a)) > EDGE_RTOL * scale:
                found.append((p, U))
                changed = True
            if lps > MAX_LPS:
                raise NumericalError(f"the reachable polygon did not close within {MAX_LPS} LPs")
        points, seqs = _hull(found)
    vertices = base + sigma * points
    return Reach(K, vertices, sigma * seqs.reshape(len(points), K, 2), True, believed_arrived)


def _largest(values: np.ndarray | None) -> float:
    return 0.0 if values is None else float(np.max(np.abs(values), initial=0.0))


def _hull(found: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Counter-clockwise convex hull of the points found (monotone chain), with their U."""
    pts = np.array([p for p, _ in found])
    seqs = np.array([U for _, U in found])
    scale = 1.0 + float(np.max(np.abs(pts)))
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


def figure_reach(reach: Reach, receiver, start: np.ndarray, producer_goal, *, title: str):
    """The reachable polygon in the scene: towers, start, both goals, the vertices' paths."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 5.6), layout="constrained")
    ax = fig.add_subplot()
    towers = receiver.sensor.towers
    ax.plot(towers[:, 0], towers[:, 1], "^", color="0.3", label="towers")
    v = reach.vertices
    if len(v) >= 3:
        ring = np.vstack([v, v[:1]])
        ax.fill(ring[:, 0], ring[:, 1], color="tab:orange", alpha=0.25, lw=0)
        ax.plot(ring[:, 0], ring[:, 1], color="tab:orange", lw=1.5, label="reachable")
    elif len(v):
        ax.plot(v[:, 0], v[:, 1], "o-", color="tab:orange", label="reachable")
    ax.plot(*start, "o", color="k", label="start")
    ax.plot(*receiver.goal, "*", color="tab:blue", ms=12, label="receiver goal $x_G^r$")
    ax.plot(*producer_goal, "*", color="tab:red", ms=12, label="producer goal $x_G^p$")
    what = "believing it arrived" if reach.believed_arrived else "every I-state plausible"
    ax.set_title(f"{title}: true positions after {reach.stages} actions ({what})", fontsize=10)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    return fig
