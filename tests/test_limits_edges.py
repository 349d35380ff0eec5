"""Transmitter limits with no freedom, and linearised QPs with (near-)zero-width rows (issue 19:
``limits = {min = 1.0, max = 1.0}`` or ``{rate = 1e-300}`` on paper-mpc ended ``numerical``,
exit 1, "daqp ... exit flag -6").

A range the producer cannot steer with is refused at load, at the limit's field; a row of a
linearised QP narrower than its back-end can resolve is solved as an equality. The verdicts
on the real rows of a stage are checked against SciPy's LP (HiGHS) on the same rows, and the
minimisers against SLSQP.
"""

from __future__ import annotations

import numpy as np
import pytest

from illusion import load_scenario, simulate
from illusion.cli import main
from illusion.config.build import build_parts
from illusion.config.scenario import scenario_from_dict
from illusion.errors import InfeasibleError, InputError
from illusion.producers.limits import LimitedMPC, TransmitterLimits, solve_rows

from .tomlwrite import dumps

ROOM = (
    "(at least 1e-06 x s_c: the producer keeps 1e-09 x s_c inside every limit, and its QP "
    "resolves a row to 1e-9 of its terms); towers that always send their calibration are "
    "policy = 'none'"
)


def _paper_mpc(limits: dict, name: str = "paper-mpc") -> dict:
    data = load_scenario(name).applied_dict()
    data["producer"]["limits"] = limits
    return {
        k: ({kk: vv for kk, vv in v.items() if vv is not None} if isinstance(v, dict) else v)
        for k, v in data.items()
        if v is not None
    }


@pytest.mark.parametrize(
    ("limits", "field", "message"),
    [
        (
            {"min": 1.0, "max": 1.0},
            "max",
            f"max - min = 0 leaves the towers no range to steer with {ROOM}",
        ),
        (
            {"rate": 1e-300},
            "rate",
            f"1e-300 x s_c per stage leaves the towers no change to steer with {ROOM}",
        ),
        (
            {"rate": 1e-12},
            "rate",
            f"1e-12 x s_c per stage leaves the towers no change to steer with {ROOM}",
        ),
        ({"max": 1.0, "rate": 5e-7}, "rate", "5e-07 x s_c per stage leaves the towers no change"),
        (
            {"min": 1.0 - 2e-7, "max": 1.0 + 2e-7},
            "max",
            f"max - min = {(1.0 + 2e-7) - (1.0 - 2e-7):g} leaves the towers no range",
        ),
    ],
)
def test_limits_without_freedom_are_refused_by_check_and_run(
    limits, field, message, tmp_path, capsys
):
    path = tmp_path / "s.toml"
    path.write_text(dumps(_paper_mpc(limits)))
    for argv in (["check", str(path)], ["run", str(path), "--out", str(tmp_path / "o")]):
        assert main(argv) == 2  # before: run ended `numerical`, exit 1 (daqp exit flag -6)
        err = capsys.readouterr().err
        assert err.startswith(f"error: {path}: producer.limits.{field}: {message}"), err
        assert err.count("\n") == 1
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("limits", "path", "steer"),
    [
        ({"min": 0.5, "max": 0.5}, "limits.max", False),  # below the start s_c
        ({"min": 2.0, "max": 2.0}, "limits.min", False),  # above the start s_c
        ({"rate": 0.0}, "limits.rate", False),
        ({"rate": float("nan")}, "limits.rate", False),
        ({"max": True}, "limits.max", False),
        ({}, "limits", False),
        ({"min": 1.0, "max": 1.0}, "limits.max", True),  # checkable, but no range to steer
        ({"rate": 1e-300}, "limits.rate", True),
    ],
)
def test_the_python_api_refuses_them_too(limits, path, steer):
    scenario = scenario_from_dict(_paper_mpc({"max": 2.0}), warn=False)
    parts = build_parts(scenario, calibrate=False)
    with pytest.raises(InputError) as info:  # at construction, not at the first stage
        LimitedMPC(
            parts.receiver,
            None,
            np.eye(4),
            np.ones((4, 2)),
            np.eye(4),
            np.eye(2),
            3,
            None,
            limits,
            np.zeros(2),
            "daqp",
        )
    assert info.value.path == path
    if steer:  # the exact check itself takes any limits (a run.json of honest towers)
        s_c = np.ones(3)
        check = TransmitterLimits.from_table(limits, s_c)
        assert check.respected(np.vstack([s_c, s_c]))
        assert not check.respected(np.vstack([s_c, s_c * (1 + 1e-12)]))
    else:
        with pytest.raises(InputError) as info:
            TransmitterLimits.from_table(limits, [1.0, 1.0, 1.0])
        assert info.value.path == path


def test_honest_towers_keep_limits_without_freedom_and_decimals_are_forgiven(tmp_path, capsys):
    # The 'none' producer plans nothing: limits without room are kept trivially.
    data = _paper_mpc({"min": 1.0, "max": 1.0})
    data["producer"] = {"policy": "none", "goal": [0.0, 0.0], "limits": {"min": 1.0, "max": 1.0}}
    data["run"]["max_stages"] = 5
    path = tmp_path / "none.toml"
    path.write_text(dumps(data))
    assert main(["check", str(path)]) == 0
    assert main(["run", str(path), "--out", str(tmp_path / "o"), "--quiet"]) == 0
    capsys.readouterr()
    import json

    from illusion.run import Run

    doc = json.loads((tmp_path / "o" / "run.json").read_text())
    assert doc["limits_respected"] is True
    assert Run.from_json(doc).limits_respected is True
    # 1.000001 - 1 is 9.9999999992e-07 in binary: the 1e-6 written is 1e-6 wide.
    assert 1.000001 - 1.0 < 1e-6
    path.write_text(dumps(_paper_mpc({"min": 1.0, "max": 1.000001})))
    assert main(["check", str(path)]) == 0, capsys.readouterr().err


def test_the_narrowest_range_allowed_runs_and_keeps_it():
    # 1.2e-6 s_c wide, around the calibration: against the motion-aware receiver the honest
    # intensities (exactly s_c) pass its gate, so the producer has that little room.
    limits = {"min": 1.0 - 6e-7, "max": 1.0 + 6e-7}
    data = _paper_mpc(limits, "paper-mpc-motion-aware")
    data["run"]["max_stages"] = 8
    run = simulate(scenario_from_dict(data, warn=False))
    assert run.outcome in ("budget", "terminated", "infeasible"), run.reason
    s = np.asarray(run.intensities)
    assert np.all(s >= limits["min"]) and np.all(s <= limits["max"])  # this file's arithmetic


# --- the stage's linearised rows, of widths from 0 through 1e-300 to normal ------------------


def _first_stage(limits: dict):
    """The limited producer of paper-mpc-motion-aware at stage 1, its state and plain plan."""
    from illusion.loop import prepare

    scenario = scenario_from_dict(_paper_mpc(limits, "paper-mpc-motion-aware"), warn=False)
    parts = build_parts(scenario, calibrate=False)
    producer = parts.producer
    prepare(producer, (), parts.world)
    producer.know_calibration(np.ones(3))
    start = np.array(scenario.receiver.start)
    z = np.concatenate([start - producer.goal, np.array(scenario.receiver.goal) - start])
    f = producer._linear_term(z, 1)
    return producer, z, f, producer._plain(z, f)


def _lp_feasible(C, lower, upper) -> bool:
    """HiGHS's verdict on ``lower <= C x <= upper`` (rows with lower == upper as equalities)."""
    from scipy.optimize import linprog

    eq = lower == upper
    ub_rows, ub = [], []
    for sign, bound in ((1.0, upper), (-1.0, -lower)):
        finite = np.isfinite(bound) & ~eq
        ub_rows.append(sign * C[finite])
        ub.append(bound[finite])
    res = linprog(
        np.zeros(C.shape[1]),
        A_ub=np.vstack(ub_rows),
        b_ub=np.concatenate(ub),
        A_eq=C[eq] if eq.any() else None,
        b_eq=lower[eq] if eq.any() else None,
        bounds=[(None, None)] * C.shape[1],
        method="highs",
    )
    assert res.status in (0, 2), res.message  # solved, or infeasible: nothing else
    return res.status == 0


def _cvxopt_qp(H, f, C, lower, upper):
    """The minimiser by CVXOPT's interior-point QP (an independent method), called directly."""
    from cvxopt import matrix, solvers

    lo, hi = np.isfinite(lower), np.isfinite(upper)
    G = np.vstack([C[hi], -C[lo]])
    h = np.concatenate([upper[hi], -lower[lo]])
    options = {"show_progress": False, "abstol": 1e-12, "reltol": 1e-12, "feastol": 1e-12}
    res = solvers.qp(matrix(H), matrix(f), matrix(G), matrix(h), options=options)
    assert res["status"] == "optimal", res["status"]
    return np.array(res["x"]).ravel()


def _reference(H, f, C, lower, upper, fixed: np.ndarray | None) -> np.ndarray:
    """The minimiser, by CVXOPT; with ``fixed``, ``u_k = x[:2]`` held there (three rows that
    leave no room fix it: the QP over the other variables, the fixed ones substituted)."""
    if fixed is None:
        return _cvxopt_qp(H, f, C, lower, upper)
    rest = _cvxopt_qp(
        H[2:, 2:],
        f[2:] + H[2:, :2] @ fixed,
        C[:, 2:],
        lower - C[:, :2] @ fixed,
        upper - C[:, :2] @ fixed,
    )
    return np.concatenate([fixed, rest])


#: Widths of the first stage's three limit rows, relative to their terms: from none at all
#: through widths far below round-off to normal ones.
WIDTHS = (0.0, 1e-300, 1e-100, 1e-20, 1e-14, 1e-10, 1e-7, 1e-3, 0.1)


@pytest.mark.parametrize("width", WIDTHS)
@pytest.mark.parametrize("consistent", [True, False])
def test_narrow_rows_against_an_lp_and_slsqp(width, consistent):
    producer, z, f, plain = _first_stage({"max": 2.0, "rate": 0.05})
    C, lower, upper = producer.linearised_rows(z, plain, np.ones(3), horizon_rows=False)
    H = producer.qp.H
    x_star = solve_rows("daqp", H, f, C, lower, upper, plain.ravel())  # a point in every row
    stage1 = np.arange(C.shape[0] - 3, C.shape[0])  # the three towers' rows come last
    Cs = C[stage1]
    assert np.allclose(Cs[:, 2:], 0.0)  # stage 1's intensities: u_k alone, 3 rows on 2
    terms = np.abs(Cs) @ np.abs(x_star) + np.abs(Cs @ x_star)
    centre = Cs @ x_star
    if not consistent:  # off the range of the three rows (their left null vector)
        nu = np.linalg.svd(Cs[:, :2])[0][:, 2]
        centre = centre + 1e-3 * terms * nu / np.max(np.abs(nu))
    lower, upper = lower.copy(), upper.copy()
    lower[stage1] = centre - 0.5 * width * terms
    upper[stage1] = centre + 0.5 * width * terms
    feasible = _lp_feasible(C, lower, upper)
    if consistent:
        assert feasible  # x_star is in every row
    elif width <= 1e-7:
        assert not feasible  # the box is far narrower than its distance to the rows' range
    if not feasible:
        with pytest.raises(InfeasibleError):
            solve_rows("daqp", H, f, C, lower, upper, plain.ravel())
        return
    x = solve_rows("daqp", H, f, C, lower, upper, plain.ravel())
    bounds = np.maximum(*(np.abs(np.where(np.isfinite(b), b, 0.0)) for b in (lower, upper)))
    size = np.abs(C) @ np.abs(x) + bounds
    at = C @ x
    assert np.all(at >= lower - 1e-8 * size) and np.all(at <= upper + 1e-8 * size)
    others = np.ones(C.shape[0], dtype=bool)
    others[stage1] = False
    if width <= 1e-8:  # u_k is the one point of the three rows (their least squares)
        fixed = np.linalg.lstsq(Cs[:, :2], centre, rcond=None)[0]
        ref = _reference(H, f, C[others], lower[others], upper[others], fixed)
    else:
        ref = _reference(H, f, C, lower, upper, None)
    cost = lambda v: 0.5 * v @ H @ v + f @ v  # noqa: E731
    assert cost(x) <= cost(ref) + 1e-8 * abs(cost(ref)), (cost(x), cost(ref))
    assert np.linalg.norm(x - ref) <= 1e-5 * max(np.linalg.norm(ref), 1.0)


def test_three_equalities_on_two_unknowns_meet_only_where_they_agree():
    # By hand: x + y = 2, x - y = 0, 2x = 2 meet at (1, 1); move the third and they do not.
    C = np.array([[1.0, 1.0], [1.0, -1.0], [2.0, 0.0], [1.0, 0.0]])
    H, f = np.eye(2), np.array([-3.0, 0.0])
    lower = np.array([2.0, 0.0, 2.0, -np.inf])
    upper = np.array([2.0, 0.0, 2.0, 5.0])
    x = solve_rows("daqp", H, f, C, lower, upper, np.zeros(2))
    assert np.allclose(x, [1.0, 1.0], rtol=0, atol=1e-14)
    with pytest.raises(InfeasibleError):  # (1, 1) breaks x <= 0.5
        solve_rows("daqp", H, f, C, lower, np.array([2.0, 0.0, 2.0, 0.5]), np.zeros(2))
    lower[2] = upper[2] = 2.5
    with pytest.raises(InfeasibleError):
        solve_rows("daqp", H, f, C, lower, upper, np.zeros(2))
    # One equality: the minimiser of the cost on the line x + y = 2 is (2.5, -0.5).
    x = solve_rows("daqp", H, f, C[:1], np.array([2.0]), np.array([2.0 + 1e-300]), np.zeros(2))
    assert np.allclose(x, [2.5, -0.5], rtol=0, atol=1e-12)


def test_a_planned_intensity_that_is_not_finite_is_numerical_never_an_empty_reason(monkeypatch):
    """Found in review: a NaN intensity broke no limit by a number, so the infeasible reason
    was empty ("... at stage 1: "). The limits name it, and the producer's plan of one is a
    numerical failure (a NaN is no infeasible problem)."""
    limits = TransmitterLimits.from_table({"max": 2.0}, np.ones(3))
    assert limits.why(None, np.array([1.0, np.nan, 1.0])) == (
        "tower 2 would transmit nan (not a finite intensity)"
    )
    scenario = load_scenario("limits-mpc").with_changes({"run.max_stages": 3}, warn=False)
    parts = build_parts(scenario)
    assert isinstance(parts.producer, LimitedMPC)
    real = LimitedMPC.__mro__[1].act

    def nan_plan(self, observation, stage):
        u_p, s_next = real(self, observation, stage)
        return u_p, np.full_like(np.asarray(s_next, dtype=float), np.nan)

    monkeypatch.setattr(LimitedMPC.__mro__[1], "act", nan_plan)
    run = simulate(scenario, producer=parts.producer, engine="reference")
    assert run.outcome == "numerical" and run.stages == 0
    assert run.reason == (
        "the producer's problem failed numerically at stage 1: the planned intensities are "
        "not finite: [nan, nan, nan]"
    )


def test_limits_given_as_numpy_numbers_are_numbers():
    """``check_limits`` takes NumPy integers and floats as the schema does, and says a
    non-finite value with a plain number."""
    from illusion.producers.limits import check_limits

    check_limits(np.float64(0.5), np.int64(2), np.float32(0.1))
    with pytest.raises(InputError, match=r"^rate: must be finite, got inf$"):
        check_limits(None, None, np.float64(np.inf))
