"""The closed loop of ``paper-mpc`` written the obvious way: numpy, one stage after another.

What a researcher would write to reproduce the paper's MPC illusion without this package: the
world's reading ``s / (1 + d^2)`` at the true position, trilateration by
:func:`numpy.linalg.lstsq` of the circles linearised against the first tower, the receiver's
gate (the box ``Theta`` around its previous I-state; motion-aware: plus its own last action),
the paper's termination test ``||x_G^r - iota|| < tolerance``, the receiver's policy
``u^r = K_r (x_G^r - iota)``, the producer's C-OPT(k, N) as a condensed QP (the matrices built
once per run from ``A, B, Q, R``, only the linear term and the bounds per stage) solved by

* DAQP as its documentation shows it, ``daqp.solve(H, f, A, bupper, blower, sense)`` per
  stage (the constraints as general rows ``A = C``; no warm start), or
* cvxopt as its documentation shows it, ``cvxopt.solvers.qp(P, q, G, h)`` per stage with
  ``G = [C; -C]``, ``h = [hi; -lo]``, default tolerances, ``show_progress`` off,

then the intensities of eq. (Istate_to_intensity) ``s_c (1 + d_true^2) / (1 + d_believed^2)``
at the robot's next position and the step ``omega += u^r``. No checks, no records beyond the
actions, no detectors: the loop the issue's targets are measured against.

It uses nothing of the package but the scenario's numbers (:meth:`Scene.of`), so it is an
independent reproduction: the benchmark and the tests compare its stage count, outcome and
actions with :func:`illusion.simulate`'s.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

#: The QP solvers the obvious loop can call.
SOLVERS = ("daqp", "cvxopt")

#: Relative slack of the obvious gate test, a fraction of the box's width: a producer's action
#: on the box's edge, to its solver's accuracy, must not read as outside. cvxopt at its default
#: tolerances (feastol 1e-7) leaves the box by up to about 6e-8 on the paper's scenes, which
#: the package's own slack (5e-9 of the width, its solvers being certified) would call
#: implausible at stage 2; 1e-6 is what a user of cvxopt would allow.
GATE_SLACK = 1e-6


class ObviousFailure(RuntimeError):
    """The QP solver of the obvious loop did not report an optimum."""


@dataclass(frozen=True)
class Scene:
    """The numbers of a paper MPC scenario, plain (what a script would write at its top).

    Attributes
    ----------
    towers : (n, 2) array
    calibration : (n,) array
        ``s_c``, also the intensities of stage 1.
    gain : float
        ``K_r``.
    receiver_goal, start : (2,) arrays
        ``x_G^r`` and ``omega^r_1``.
    theta : (2, 2) array
        ``Theta = [[min_1, max_1], [min_2, max_2]]``.
    motion_aware : bool
        The gate is centred on ``iota_(k-1) + u^r_(k-1)`` (else on ``iota_(k-1)``).
    producer_goal : (2,) array
    Q : (4, 4) array
    R : (2, 2) array
    horizon : int
        ``N``: the decision is ``u_k .. u_(k+N)``.
    tolerance : float
    max_stages : int
    """

    towers: np.ndarray
    calibration: np.ndarray
    gain: float
    receiver_goal: np.ndarray
    start: np.ndarray
    theta: np.ndarray
    motion_aware: bool
    producer_goal: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    horizon: int
    tolerance: float
    max_stages: int

    @classmethod
    def of(cls, scenario: Any) -> Scene:
        """The numbers of a validated scenario of the paper's MPC family (an ``advanced`` or
        ``motion-aware`` receiver, the ``mpc`` producer, the calibrated law, no noise).

        Raises
        ------
        ValueError
            The scenario is outside that family.
        """
        d = scenario.to_dict() if hasattr(scenario, "to_dict") else dict(scenario)
        rx, px, run = d["receiver"], d["producer"], d["run"]
        world = d.get("world") or {}
        model = rx.get("model")
        if model not in ("advanced", "motion-aware") or px.get("policy") != "mpc":
            raise ValueError(f"not a paper MPC scenario: receiver {model!r}, {px.get('policy')!r}")
        plain = (
            world.get("law") in (None, "calibrated")
            and rx.get("law") in (None, "calibrated")
            and not world.get("noise")
            and not rx.get("noise")
            and not world.get("calibration")
            and not world.get("motion_noise")
            and not px.get("observation")
        )
        if not plain:
            raise ValueError(
                "the obvious loop models the paper's world only (calibrated law, "
                "no noise, an omniscient producer)"
            )
        if d.get("detectors") or px.get("limits") or px.get("reference"):
            raise ValueError("the obvious loop has no detectors, limits or reference")
        towers = np.array(d["towers"]["positions"], dtype=float)
        cal = d["towers"].get("calibration")
        return cls(
            towers=towers,
            calibration=np.ones(len(towers)) if cal is None else np.array(cal, dtype=float),
            gain=float(rx["gain"]),
            receiver_goal=np.array(rx["goal"], dtype=float),
            start=np.array(rx["start"], dtype=float),
            theta=np.array(rx["disturbance"], dtype=float),
            motion_aware=model == "motion-aware",
            producer_goal=np.array(px["goal"], dtype=float),
            Q=_weight(px["Q"], 4),
            R=_weight(px["R"], 2),
            horizon=int(px["horizon"]),
            tolerance=float(run["tolerance"]),
            max_stages=int(run["max_stages"]),
        )

    def starting_at(self, start: np.ndarray) -> Scene:
        """The same scene with another ``omega^r_1``."""
        return replace(self, start=np.array(start, dtype=float))


def _weight(value: Any, n: int) -> np.ndarray:
    W = np.array(value, dtype=float)
    return np.diag(W) if W.shape == (n,) else W.reshape(n, n)


@dataclass
class ObviousRun:
    """What the obvious loop returns: enough to compare with the package's :class:`Run`.

    Attributes
    ----------
    stages : int
        Producer actions applied (the package's ``Run.stages``).
    outcome : str
        ``terminated``, ``implausible`` or ``budget``.
    actions : (stages, 2) array
        ``u^p_k``.
    """

    stages: int
    outcome: str
    actions: np.ndarray


def condensed_qp(scene: Scene) -> dict[str, np.ndarray]:
    """C-OPT(k, N) condensed, as a user builds it once per run.

    ``z = (omega^r - x_G^p, x_G^r - iota)``, ``z_(i+1) = A z_i + B u_i`` with
    ``A = [[I, K_r I], [0, I]]``, ``B = [[0], [-I]]``; cost ``sum_(i=0..N) z_(i+1)' Q z_(i+1)
    + u_i' R u_i``; the gate at every ``i = 0..N``: ``theta_min <= G u_i + F z_i <= theta_max``
    with ``G = I`` and ``F = 0`` (advanced) or ``F = [0, -K_r I]`` (motion-aware). Returns
    ``H, Fz, C, E, lower, upper``: minimise ``1/2 U'HU + (Fz z)'U`` subject to
    ``lower - E z <= C U <= upper - E z``.
    """
    n, m, N = 4, 2, scene.horizon
    steps = N + 1
    eye, zero = np.eye(2), np.zeros((2, 2))
    A = np.block([[eye, scene.gain * eye], [zero, eye]])
    B = np.vstack([zero, -eye])
    # Z = (z_1 .. z_(N+1)) = Phi z_0 + Gamma U; Z0 = (z_0 .. z_N) = Phi0 z_0 + Gamma0 U.
    powers = [np.linalg.matrix_power(A, j) for j in range(steps + 1)]
    Phi = np.vstack(powers[1:])
    Gamma = np.zeros((steps * n, steps * m))
    for j in range(steps):
        for i in range(j + 1):
            Gamma[j * n : (j + 1) * n, i * m : (i + 1) * m] = powers[j - i] @ B
    Phi0 = np.vstack(powers[:steps])
    Gamma0 = np.vstack([np.zeros((n, steps * m)), Gamma[: N * n]])
    Qbar = np.kron(np.eye(steps), scene.Q)
    Rbar = np.kron(np.eye(steps), scene.R)
    H = Gamma.T @ Qbar @ Gamma + Rbar
    H = 0.5 * (H + H.T)
    Fz = Gamma.T @ Qbar @ Phi
    Fc = np.zeros((2, n))
    if scene.motion_aware:
        Fc[:, 2:] = -scene.gain * eye
    Fbar = np.kron(np.eye(steps), Fc)
    C = Fbar @ Gamma0 + np.eye(steps * m)
    E = Fbar @ Phi0
    lower = np.tile(scene.theta[:, 0], steps)
    upper = np.tile(scene.theta[:, 1], steps)
    return {"H": H, "Fz": Fz, "C": C, "E": E, "lower": lower, "upper": upper}


def _daqp(qp: dict[str, np.ndarray]):
    import daqp

    H, C = qp["H"], qp["C"]
    sense = np.zeros(C.shape[0], dtype=np.intc)

    def solve(f: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        x, _, exitflag, _ = daqp.solve(H, f, C, hi, lo, sense)
        if exitflag != 1:
            raise ObviousFailure(f"daqp: exit flag {exitflag}")
        return x

    return solve


def _cvxopt(qp: dict[str, np.ndarray]):
    from cvxopt import matrix, solvers

    H, C = qp["H"], qp["C"]
    options = {"show_progress": False}

    def solve(f: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        G = np.vstack([C, -C])
        h = np.concatenate([hi, -lo])
        sol = solvers.qp(matrix(H), matrix(f), matrix(G), matrix(h), options=options)
        if sol["status"] != "optimal":
            raise ObviousFailure(f"cvxopt: status {sol['status']!r}")
        return np.array(sol["x"]).ravel()

    return solve


def run(scene: Scene, solver: str = "daqp") -> ObviousRun:
    """The closed loop of ``scene`` the obvious way, with ``solver`` (``daqp`` or ``cvxopt``).

    Everything a run needs is done here, timed with it by the benchmark: the condensed
    matrices (once), then every stage until the paper's termination test, an I-state outside
    the gate (``implausible``) or ``max_stages`` actions (``budget``).

    Raises
    ------
    ObviousFailure
        The QP solver did not report an optimum.
    """
    qp = condensed_qp(scene)
    solve = {"daqp": _daqp, "cvxopt": _cvxopt}[solver](qp)
    Fz, E, lower, upper = qp["Fz"], qp["E"], qp["lower"], qp["upper"]
    T, s_c = scene.towers, scene.calibration
    goal_r, goal_p, gain = scene.receiver_goal, scene.producer_goal, scene.gain
    theta_lo, theta_hi = scene.theta[:, 0], scene.theta[:, 1]
    slack = GATE_SLACK * float(np.max(theta_hi - theta_lo))
    # The circles |x - t_i|^2 = d_i^2 minus the first one: 2 (t_i - t_0)' x = b_i.
    M = 2.0 * (T[1:] - T[0])
    norms = (T**2).sum(axis=1)
    omega = scene.start.copy()
    s = s_c.copy()
    prev = u_r_prev = None
    actions: list[np.ndarray] = []
    outcome = "budget"
    while True:
        y = s / (1.0 + ((T - omega) ** 2).sum(axis=1))  # the world's reading
        d2 = s_c / y - 1.0  # the receiver's squared distances
        rhs = norms[1:] - norms[0] - d2[1:] + d2[0]
        iota = np.linalg.lstsq(M, rhs, rcond=None)[0]
        if prev is not None:
            centre = prev + u_r_prev if scene.motion_aware else prev
            if np.any(iota < centre + theta_lo - slack) or np.any(iota > centre + theta_hi + slack):
                outcome = "implausible"
                break
        if np.linalg.norm(goal_r - iota) < scene.tolerance:
            outcome = "terminated"
            break
        if len(actions) >= scene.max_stages:
            break
        u_r = gain * (goal_r - iota)
        z = np.concatenate([omega - goal_p, goal_r - iota])
        offset = E @ z
        U = solve(Fz @ z, lower - offset, upper - offset)
        u_p = U[:2]
        target = iota + u_p
        omega_next = omega + u_r
        d2_true = ((T - omega_next) ** 2).sum(axis=1)
        d2_believed = ((T - target) ** 2).sum(axis=1)
        s = s_c * (1.0 + d2_true) / (1.0 + d2_believed)
        actions.append(u_p)
        omega, prev, u_r_prev = omega_next, iota, u_r
    return ObviousRun(len(actions), outcome, np.array(actions).reshape(-1, 2))


def run_starts(scene: Scene, starts: np.ndarray, solver: str = "daqp") -> list[tuple[int, str]]:
    """``(stages, outcome)`` of the obvious loop from each start of ``starts : (K, 2)``, in
    turn in this process; a case whose solver failed is ``(-1, "error")``."""
    out: list[tuple[int, str]] = []
    for start in np.asarray(starts, dtype=float).reshape(-1, 2):
        try:
            r = run(scene.starting_at(start), solver)
        except (ObviousFailure, ValueError, ArithmeticError, np.linalg.LinAlgError):
            out.append((-1, "error"))
            continue
        out.append((r.stages, r.outcome))
    return out
