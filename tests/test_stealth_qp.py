"""The stealth producer's per-stage QP where its budget is thin, far away or a needle.

Issue 19's red-team pass: 7 of 245 random stealth scenarios ended ``numerical`` with "daqp
reported the QP infeasible, but an LP finds a feasible point" on feasible QPs. Three causes,
each tested here: DAQP, a dual method, works with ``C_A H^-1 C_A'`` (the active rows'
conditioning squared: the polygon of a needle-thin ellipse, a horizon over which the
receiver's error grows) and calls such a QP infeasible; the polygon's bounds were written as
``upper - E z``, a difference of the plan's values that kept no digit of a 1e-12 budget at
3.6e7 m; and the shift was realised as ``target - x^-``, which keeps only the precision of
two positions.

Values are computed another way: the stealth QPs against CVXOPT (an interior-point method) and
its phase-1 LP, the dense KKT conditions of ``tests/test_solver_fuzz.py`` (written there from
scratch), the non-centrality of the applied shift in exact rational arithmetic, and the
receiver's own NIS in a world without noise (a chi-square statistic written here).
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from scipy.stats import chi2

from illusion import simulate
from illusion.config.scenario import scenario_from_dict
from illusion.errors import InfeasibleError, NumericalError
from illusion.producers.model import producer_model
from illusion.producers.stealth import (
    SHIFT_RTOL,
    PlannedInnovation,
    StealthProducer,
    noncentrality_budget,
)
from tests.test_solver_fuzz import cost, cost_size, kkt_residual

ALPHA = 1e-3
TOWERS = [[-5.0, -5.0], [50.0, 10.0], [20.0, 60.0]]


def scene(**changes) -> dict:
    """The scene of ``noise-stealth`` (chi-square and window detectors), with ``changes``:
    ``{"receiver": {...}}`` updates that table, ``detectors`` replaces the list."""
    d = {
        "name": "stealth-qp",
        "towers": {"positions": TOWERS, "calibration": [1.0, 1.0, 1.0]},
        "world": {"noise": {"kind": "log-normal", "sigma_db": 0.5}, "motion_noise": 0.2},
        "receiver": {
            "model": "kalman",
            "gain": 0.1,
            "goal": [30.0, 30.0],
            "start": [20.0, 30.0],
            "process_noise": 0.2,
        },
        "detectors": [
            {"kind": "chi-square", "false_alarm": ALPHA},
            {"kind": "window", "window": 5, "false_alarm": ALPHA},
        ],
        "producer": {
            "policy": "stealth",
            "goal": [36.0, 30.0],
            "Q": [1, 1, 0.001, 0.001],
            "R": [1, 1],
            "horizon": 20,
            "alarm_budget": 2.0,
        },
        "run": {"tolerance": 0.1, "max_stages": 60, "goal_radius": 1.0, "seed": 0},
    }
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(d.get(key), dict):
            d[key].update(value)
        else:
            d[key] = value
    return d


CHI2_ONLY = [{"kind": "chi-square", "false_alarm": ALPHA}]
SIGHT = {"observation": {"kind": "noisy", "sigma": 1.0}}
FAR = [-3e8, 2e8]

#: The red team's scenario files, as changes to ``noise-stealth``; the stage they ended
#: ``numerical`` at before the fix, and the stages they are run for here (a few past it).
REPRODUCERS = {
    "case-1-249": (dict(receiver={"gain": -0.5}), 13, 16),
    "case-1-134": (
        dict(receiver={"gain": -0.5}, detectors=CHI2_ONLY, producer=SIGHT, run={"seed": 1}),
        14,
        16,
    ),
    "case-1-223": (
        dict(receiver={"goal": FAR}, detectors=CHI2_ONLY, producer={"goal": FAR, **SIGHT}),
        1,
        3,
    ),
    # its first stage was certified, and the chi-square test alarmed at stage 2
    "case-1-97": (
        dict(
            receiver={"gain": 0.05, "goal": FAR},
            detectors=CHI2_ONLY,
            producer={"observation": {"kind": "noisy", "sigma": 0.001}},
        ),
        2,
        4,
    ),
    # case-2-9 is the same scenario
    "case-1-186": (
        dict(
            world={"noise": {"kind": "gaussian", "sigma": 10.0}},
            detectors=CHI2_ONLY,
            producer=SIGHT,
        ),
        4,
        6,
    ),
    # towers 1e-6 of the scene's size, a receiver that models 8 dB against the world's 0.5
    "case-2-41": (
        dict(
            towers={"positions": (np.array(TOWERS) * 1e-6).tolist()},
            receiver={"noise": {"kind": "log-normal", "sigma_db": 8.0}},
        ),
        3,
        5,
    ),
}


@pytest.mark.parametrize("name", list(REPRODUCERS))
def test_the_red_teams_scenarios_run_past_the_stage_they_failed_at(name):
    """Each ended ``numerical`` ("an LP finds a feasible point") at its stage; now its QPs are
    answered and the run goes on, with no alarm (the receiver's detectors are the judge)."""
    changes, failed_at, stages = REPRODUCERS[name]
    d = scene(**changes)
    d["run"]["max_stages"] = stages
    run = simulate(scenario_from_dict(d, warn=False))
    assert stages > failed_at
    assert run.outcome.value == "budget", run.reason
    assert run.stages == stages
    assert all(record["alarms"] == 0 for record in run.detectors.values()), run.detectors


class ChiSquare:
    """The NIS ``nu^T S^-1 nu`` of the receiver's innovation, written here."""

    kind = "chi-square"

    def __init__(self, n: int, name: str = "nis") -> None:
        self.name, self.false_alarm = name, ALPHA
        self.threshold = float(chi2.ppf(1 - ALPHA, n))

    def statistic(self, record):
        nu, S = record.istate.innovation, record.istate.innovation_cov
        if nu is None:
            return None
        return float(nu @ np.linalg.solve(S, nu))


@pytest.mark.parametrize(
    "receiver_goal, producer_goal, gain",
    [(FAR, FAR, 0.1), (FAR, [36.0, 30.0], 0.05)],
    ids=["both-goals-far", "receiver-goal-far"],
)
def test_a_budget_of_a_picometre_at_three_hundred_million_metres_is_kept_exactly(
    receiver_goal, producer_goal, gain
):
    """With no noise drawn the receiver's NIS is the producer's chosen non-centrality alone.
    3.6e8 m from the goal, the ellipse the budget allows is about 1e-12 m across while an
    ulp of the robot's position is 7e-9 m: the plan's shift, planned and realised as a shift
    (never as the difference of two positions), puts every stage's NIS at lambda_max to
    1e-6 (before the fix: ``numerical`` at stage 1)."""
    d = scene(
        world={"noise": {"kind": "none"}, "motion_noise": 0.0},
        receiver={
            "gain": gain,
            "goal": receiver_goal,
            "noise": {"kind": "log-normal", "sigma_db": 0.5},
        },
        detectors=[],
        producer={"goal": producer_goal},
    )
    d["run"]["max_stages"] = 4
    run = simulate(scenario_from_dict(d, warn=False), detectors=[ChiSquare(3)])
    assert run.outcome.value == "budget", run.reason
    nis = run.statistics["nis"][1:]
    lam = noncentrality_budget(3, ALPHA, 2.0)
    assert len(nis) == 4
    np.testing.assert_allclose(nis, lam, rtol=1e-6)


# --- the stage QPs ----------------------------------------------------------------------

GAINS = (-0.5, -0.3, 0.05, 0.1, 0.5, 1.0, 1.5, 2.5)


def stealth_stage(rng, max_growth: float, log_aspect: tuple[float, float], gain=None, horizon=None):
    """A stealth producer at one stage, as the run builds it (``(producer, z)``): a random
    receiver gain and horizon (``|1 - K_r|^N <= max_growth``; or those given), weights, an
    ellipse ``|R (delta - c)|^2 + floor <= lambda`` of aspect ratio ``10^u``, ``u`` uniform in
    ``log_aspect``, any orientation and size, and a state ``z`` up to 1e8 from the goals."""
    if gain is None:
        gain = float(rng.choice(GAINS))
        horizon = int(rng.integers(1, 31))
        growth = abs(1.0 - gain)
        if growth > 1.0:
            horizon = min(horizon, int(math.log(max_growth) / math.log(growth)))
    aspect = 10.0 ** rng.uniform(*log_aspect)
    size = 10.0 ** rng.uniform(-1.0, 5.0)
    theta = rng.uniform(0.0, math.pi)
    turn = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    factor = np.linalg.qr(np.diag([size * aspect, size]) @ turn.T)[1]  # R^T R = M
    lam = float(rng.choice([0.18, 0.327, 1.5]))
    floor = float(rng.uniform(0.0, 0.3)) * lam
    centre = rng.standard_normal(2) * 0.2 * math.sqrt(lam - floor) / (size * aspect)
    producer = StealthProducer.__new__(StealthProducer)
    producer.receiver = type("Receiver", (), {"gain": gain})()
    producer.A, producer.B = producer_model(gain)
    producer.Q = np.diag(10.0 ** rng.uniform(-3.0, 1.0, 4))
    producer.R = np.diag(10.0 ** rng.uniform(-1.0, 1.0, 2))
    producer.horizon = horizon
    producer.gates, producer._condensed = (), None
    producer._innovation = PlannedInnovation(None, np.zeros(3), factor, centre, floor)
    producer.solver = "daqp"

    class Budget:
        noncentrality = lam

    producer.budgets = (Budget(),)
    return producer, rng.standard_normal(4) * 10.0 ** rng.uniform(-1.0, 8.0)


def planned(producer, z, monkeypatch):
    """The producer's stage: ``(u_0, delta_0, QPs)``, every QP ``(H, C, f, lo, hi, x)`` it
    handed to the QP layer and the answer it got."""
    import illusion.solvers.qp as qp

    seen = []
    make = qp.make_qp_solver

    def spy(name, H, C):
        solver = make(name, H, C)
        for method in ("solve", "solve_from"):
            inner = getattr(solver, method)

            def record(f, lo, hi, *args, inner=inner):
                x = inner(f, lo, hi, *args)
                seen.append((np.array(H), np.array(C), *map(np.array, (f, lo, hi)), x))
                return x

            setattr(solver, method, record)
        return solver

    monkeypatch.setattr(qp, "make_qp_solver", spy)
    u = producer._solve(z)
    monkeypatch.undo()
    return u, producer._shift, seen


def exact_noncentrality(inn: PlannedInnovation, delta: np.ndarray) -> Fraction:
    """``|R (delta - c)|^2 + floor`` in rational arithmetic (no round-off)."""
    R = [[Fraction(float(v)) for v in row] for row in inn.factor]
    d = [Fraction(float(a)) - Fraction(float(b)) for a, b in zip(delta, inn.centre, strict=True)]
    e = [R[i][0] * d[0] + R[i][1] * d[1] for i in range(2)]
    return e[0] ** 2 + e[1] ** 2 + Fraction(inn.floor)


def keeps_budget(producer) -> bool:
    """The applied shift's exact non-centrality within :data:`SHIFT_RTOL` of the room."""
    inn, lam = producer._innovation, producer.budgets[0].noncentrality
    room = Fraction(lam) - Fraction(inn.floor)
    return exact_noncentrality(inn, producer._shift) - Fraction(lam) <= Fraction(SHIFT_RTOL) * room


def cvxopt_qp(H, f, C, hi):
    """CVXOPT's minimiser of ``1/2 x'Hx + f'x`` s.t. ``C x <= hi`` at tight tolerances, or None."""
    import cvxopt
    import cvxopt.solvers

    sol = cvxopt.solvers.qp(
        cvxopt.matrix(H),
        cvxopt.matrix(f),
        cvxopt.matrix(C),
        cvxopt.matrix(hi),
        options=dict(show_progress=False, abstol=1e-14, reltol=1e-14, feastol=1e-12),
    )
    return np.array(sol["x"]).ravel() if sol["status"] == "optimal" else None


def phase_one(C, hi) -> float:
    """CVXOPT's ``min s`` s.t. ``C x - s |C_i| <= hi``, ``s >= -1``: ``s* > 0`` is an empty
    set (by ``s*`` of the rows' norm), ``s* <= 0`` a point with margin ``-s*``."""
    import cvxopt
    import cvxopt.solvers

    norms = np.linalg.norm(C, axis=1)
    n = C.shape[1]
    G = np.vstack([np.hstack([C, -norms[:, None]]), -np.eye(1, n + 1, n)])
    h = np.concatenate([hi, [1.0]])
    c = np.zeros(n + 1)
    c[-1] = 1.0
    sol = cvxopt.solvers.lp(
        cvxopt.matrix(c),
        cvxopt.matrix(G),
        cvxopt.matrix(h),
        options=dict(show_progress=False, abstol=1e-12, reltol=1e-12, feastol=1e-12),
    )
    return float(np.array(sol["x"])[-1, 0])


def judge(H, C, f, hi, x) -> bool:
    """``x`` passes the dense KKT check, and has CVXOPT's cost to 1e-6 of the cost's terms
    where CVXOPT reaches its tolerances. Returns whether CVXOPT did."""
    lo = np.full(hi.shape, -np.inf)
    zero = np.zeros(hi.shape)
    assert kkt_residual(H, f, C, zero, lo, hi, x) <= 1.0
    x_ref = cvxopt_qp(H, f, C, hi)
    if x_ref is None or kkt_residual(H, f, C, zero, lo, hi, x_ref) > 1.0:
        return False
    assert abs(cost(H, f, x) - cost(H, f, x_ref)) <= 1e-6 * cost_size(H, f, x_ref)
    return True


def test_stage_qps_against_cvxopt_and_exact_budgets(monkeypatch):
    """Forty stage QPs of the representable range (``|1 - K_r|^N <= 1e3``, aspect ratio 1e2 to
    1e5, states up to 1e8): every one answered (before the fix 6 of these 40 ended
    ``NumericalError`` and 2 a false ``InfeasibleError``), KKT-certified by the dense check,
    of CVXOPT's cost where CVXOPT converges, and the shift applied inside the ellipse in
    exact arithmetic."""
    rng = np.random.default_rng(20260119)
    compared = 0
    for _ in range(40):
        producer, z = stealth_stage(rng, 1e3, (2.0, 5.0))
        _, delta, seen = planned(producer, z, monkeypatch)
        assert keeps_budget(producer)
        H, C, f, lo, hi, x = seen[-1]
        assert np.all(np.isneginf(lo))
        np.testing.assert_array_equal(delta, x[:2])  # the shift applied is the QP's own
        compared += judge(H, C, f, hi, x)
    assert compared >= 15  # CVXOPT reaches its tolerances on this many


def test_scaled_and_translated_stage_qps_against_cvxopt(monkeypatch):
    """Copies of stage QPs, cost scaled by ``c`` and the unknown moved by ``t`` (``c``,
    ``|t|`` from 1e-6 to 1e6: a translation by 1e6 leaves the polygon's bounds a difference
    of large numbers, as the rows were before the fix): the same feasibility verdict as
    CVXOPT's phase-1 LP, and CVXOPT's cost to 1e-6 of the terms where it converges; each
    answer KKT-certified by the dense check."""
    from illusion.solvers.qp import make_qp_solver

    rng = np.random.default_rng(7)
    verdicts = compared = 0
    for _ in range(12):
        producer, z = stealth_stage(rng, 1e3, (0.0, 4.0))
        H, C, f, _, hi, _ = planned(producer, z, monkeypatch)[2][-1]
        c = 10.0 ** rng.uniform(-6.0, 6.0)
        t = rng.standard_normal(H.shape[0])
        t *= 10.0 ** rng.uniform(-6.0, 6.0) / np.linalg.norm(t)
        H2, f2, hi2 = c * H, c * (f + H @ t), hi - C @ t
        margin = phase_one(C, hi2)
        try:
            y = make_qp_solver("daqp", H2, C).solve(f2, np.full(hi.shape, -np.inf), hi2)
        except InfeasibleError:
            assert margin > -1e-9 * np.max(np.abs(hi2))  # no point with a margin
            verdicts += 1
            continue
        assert margin <= 1e-9 * np.max(np.abs(hi2)), margin  # a point: not empty
        verdicts += 1
        compared += judge(H2, C, f2, hi2, y)
    assert verdicts == 12 and compared >= 5


def test_an_empty_polygon_is_infeasible_as_the_phase_one_lp_says(monkeypatch):
    """Stage QPs whose first polygon is made empty (one side moved past its opposite by half
    the polygon's width): ``InfeasibleError``, and CVXOPT's phase 1 finds no point."""
    from illusion.solvers.qp import make_qp_solver

    rng = np.random.default_rng(11)
    for _ in range(6):
        producer, z = stealth_stage(rng, 1e3, (0.0, 4.0))
        H, C, f, lo, hi, _ = planned(producer, z, monkeypatch)[2][-1]
        width = hi[0] + hi[8]  # rows 0 and 8 are the polygon's opposite sides (angle + pi)
        hi = hi.copy()
        hi[0] = -hi[8] - 0.5 * width
        assert phase_one(C, hi) > 0.0
        with pytest.raises(InfeasibleError):
            make_qp_solver("daqp", H, C).solve(f, lo, hi)


def test_beyond_float64_a_stage_is_numerical_naming_its_conditioning_never_a_wrong_plan(
    monkeypatch,
):
    """Past the representable range (a needle of aspect 1e5 to 3e13, beyond 1e12 no longer a
    polygon in float64, times a receiver whose error grows 7e3-fold over the horizon: K_r =
    2.5, N = 22, where CVXOPT fails too), every stage is either a plan whose applied shift
    keeps the budget in exact arithmetic or a NumericalError that names the conditioning;
    never a plan outside the ellipse, never a claim of infeasibility (before the fix 6 of
    these 10 were a false ``InfeasibleError`` and 4 a ``NumericalError`` that named nothing;
    now 7 are answered, 3 refused)."""
    rng = np.random.default_rng(3)
    answered = refused = 0
    for _ in range(10):
        producer, z = stealth_stage(rng, 1e4, (5.0, 13.5), gain=2.5, horizon=22)
        try:
            planned(producer, z, monkeypatch)
        except NumericalError as exc:
            monkeypatch.undo()
            assert not isinstance(exc, InfeasibleError)
            assert "condition number" in str(exc) or "aspect ratio" in str(exc), exc
            refused += 1
            continue
        assert keeps_budget(producer)
        answered += 1
    assert answered + refused == 10 and answered >= 5 and refused >= 2


def test_a_shift_just_outside_the_ellipse_is_scaled_onto_it_and_one_further_out_is_refused():
    """A vertex of the polygon lies on the ellipse, so the QP's answer there is outside by its
    round-off: a shift outside by 1e-4 of the room is scaled towards the centre onto it (to
    SHIFT_RTOL of the room in exact arithmetic, where it was 1e-4 out) and moved by under
    0.05 %; one outside by 1e-2 of the room is a NumericalError naming the ellipse's aspect
    ratio."""
    rng = np.random.default_rng(5)
    producer, _ = stealth_stage(rng, 1e3, (3.0, 3.0))
    inn, lam = producer._innovation, producer.budgets[0].noncentrality
    room = lam - inn.floor
    direction = np.linalg.solve(inn.factor, np.array([0.6, 0.8]))  # |R direction| = 1
    for excess, kept in ((1e-4, True), (1e-2, False)):
        delta = inn.centre + direction * math.sqrt(room * (1.0 + excess))
        if kept:
            producer._shift = producer._onto_budget(delta)
            assert keeps_budget(producer)
            assert exact_noncentrality(inn, producer._shift) - Fraction(lam) <= Fraction(
                1e-12
            ) * Fraction(room)
            moved = np.linalg.norm(producer._shift - delta) / np.linalg.norm(delta - inn.centre)
            assert 0.0 < moved < 5e-4
        else:
            with pytest.raises(NumericalError, match="aspect ratio 1e\\+03"):
                producer._onto_budget(delta)
