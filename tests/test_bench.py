"""The benchmark harness: it runs, answers correctly, and writes a well-formed bench.json.

Functional tests only: no assertion here is about how fast anything is.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from illusion.benchmarks import peers
from illusion.benchmarks.peers import ORDER, OursInfo, make_peer, ours_info
from illusion.benchmarks.problem import (
    CondensedQP,
    MPCData,
    kkt_polish,
    load_named,
    record_reference,
    with_producer,
)
from illusion.benchmarks.suites import simulate_ours
from illusion.benchmarks.timing import fit_exponent, interleave, stats
from illusion.cli import main
from illusion.loop import simulate
from illusion.producers.mpc import MPCPolicy


def _small(name: str, horizon: int = 4, max_stages: int = 12):
    scenario = with_producer(load_named(name), horizon=horizon)
    data = scenario.to_dict()
    data["run"]["max_stages"] = max_stages
    from illusion.config.scenario import scenario_from_dict

    return scenario_from_dict(data)


@pytest.mark.parametrize("name", ["paper-mpc", "paper-mpc-motion-aware"])
def test_condensed_problem_is_the_producers(name):
    """The peers' problem, condensed independently, is the producer's H and C."""
    data = MPCData.from_scenario(_small(name))
    qp = CondensedQP.build(data)
    policy = MPCPolicy(data.A, data.B, data.Q, data.R, data.horizon, data.constraint)
    np.testing.assert_allclose(qp.H, policy.H, atol=1e-12)
    np.testing.assert_allclose(qp.C, policy.C, atol=1e-12)
    assert qp.box == (name == "paper-mpc")


@pytest.mark.parametrize("name", ["paper-mpc", "paper-mpc-motion-aware"])
def test_reference_answers_are_certified_optima(name):
    """Every reference answer passes the KKT test and is DAQP's optimum."""
    ref = record_reference(_small(name))
    assert ref.states.shape == (ref.stages, 4)
    assert ref.sequences.shape == (ref.stages, 5, 2)
    assert ref.certified.all()
    data = MPCData.from_scenario(ref.scenario)
    policy = MPCPolicy(data.A, data.B, data.Q, data.R, data.horizon, data.constraint, "daqp")
    for z, U in zip(ref.states, ref.sequences, strict=True):
        np.testing.assert_allclose(U, policy.solve(z), atol=1e-8)


def test_kkt_polish_rejects_a_wrong_point():
    """A point far from the optimum gives a wrong active set, which the KKT test refuses."""
    ref = record_reference(_small("paper-mpc"))
    qp = CondensedQP.build(MPCData.from_scenario(ref.scenario))
    z = ref.states[0]
    assert kkt_polish(qp, z, ref.sequences[0].ravel()) is not None
    assert kkt_polish(qp, z, -ref.sequences[0].ravel()) is None


@pytest.mark.parametrize("name", ORDER)
def test_every_solver_answers_the_reference_problem(name):
    """Each solver, set up once and called stage after stage, gives the reference optimum.

    The answers are kept and compared at the end, so a solver whose returned array is a
    view that the next solve overwrites would fail here.
    """
    ref = record_reference(_small("paper-mpc-motion-aware"))
    data = MPCData.from_scenario(ref.scenario)
    qp = CondensedQP.build(data)
    # `make test` installs the bench extra: a peer that is missing is a failure, not a skip.
    peer = make_peer(name, data, qp, ours_info())
    answers = [peer.solve(z) for z in ref.states]
    for U, U_ref in zip(answers, ref.sequences, strict=True):
        assert U.shape == U_ref.shape
        # Interior-point methods at default tolerances are not exact: 1e-3 is "the same
        # problem solved", the benchmark records the exact difference.
        np.testing.assert_allclose(U, U_ref, atol=1e-3)


def test_interleave_turns_rounds_and_failures():
    """By rounds: every solver at every state, per its round count; a failure is recorded."""
    calls: list[tuple[str, float]] = []

    def solver(tag, fail_at=None):
        def solve(z):
            if fail_at is not None and z[0] == fail_at:
                raise RuntimeError("boom")
            calls.append((tag, float(z[0])))
            return np.array([z[0]])

        return solve

    states = np.arange(4.0).reshape(4, 1)
    timed = interleave(
        {"a": solver("a"), "b": solver("b"), "c": solver("c", fail_at=2.0)},
        states,
        {"a": 3, "b": 1, "c": 2},
    )
    assert timed.times["a"].shape == (3, 4)
    assert timed.times["b"].shape == (1, 4)
    assert "c" in timed.failures and "stage 3" in timed.failures["c"]
    assert [float(o[0]) for o in timed.outputs["a"]] == [0.0, 1.0, 2.0, 3.0]
    # Round 0: "a" solves the four states in order, then "b", then "c" (which fails at the
    # third); round 1 starts with the second solver still running.
    assert calls[:4] == [("a", 0.0), ("a", 1.0), ("a", 2.0), ("a", 3.0)]
    assert [tag for tag, _ in calls[4:10]] == ["b"] * 4 + ["c"] * 2
    assert calls[10][0] == "a"  # round 1: only "a" is left (b ran 1 round, c failed)
    assert sum(1 for tag, _ in calls if tag == "a") == 12


def test_stats_and_exponent():
    s = stats(np.array([1000, 2000, 3000, 4000, 5000]), "us")
    assert s["median_us"] == 3.0 and s["min_us"] == 1.0 and s["max_us"] == 5.0
    assert s["samples"] == 5
    N = [20, 50, 100, 200]
    assert fit_exponent(N, [n**1.5 for n in N]) == pytest.approx(1.5)
    assert fit_exponent([20], [1.0]) is None


def test_closed_loop_with_ours_is_the_reference_loop():
    """The closed loop the benchmark runs for "ours" takes the reference loop's path."""
    scenario = _small("paper-mpc-motion-aware", max_stages=20)
    ours = simulate_ours(scenario, ours_info())
    ref = simulate(with_producer(scenario, solver="daqp"))
    assert ours.stages == ref.stages
    np.testing.assert_allclose(ours.actions, ref.actions, atol=1e-8)


def _stand_in():
    """ "ours" as the MPCPolicy/DAQP stand-in: the harness test then needs no JIT compilation."""
    info = ours_info()
    return OursInfo(
        make=lambda data: MPCPolicy(
            data.A, data.B, data.Q, data.R, data.horizon, data.constraint, "daqp"
        ),
        implementation="MPCPolicy(solver='daqp') (test stand-in)",
        closed_loop_solver="daqp",
        stand_in=True,
        note=f"test stand-in for {info.implementation}",
    )


def test_bench_command_writes_bench_json(tmp_path, capsys, monkeypatch):
    """``illusion bench`` on a tiny configuration: exit 0, bench.json with every part.

    "ours" is the DAQP stand-in here (the harness, not the solver, is under test; the solver
    is checked above): so the test's duration does not hang on compiling the real one.
    """
    monkeypatch.setattr(peers, "ours_info", _stand_in)
    out = tmp_path / "bench"
    argv = [
        "bench",
        "--quick",
        "--out",
        str(out),
        "--rounds",
        "1",
        "--repeats",
        "1",
        "--horizons",
        "3,20,30",
        "--runs",
        "6",
        "--solvers",
        "daqp,cvxopt",
    ]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "Per solve: paper-mpc" in printed and "Throughput" in printed
    result = json.loads((out / "bench.json").read_text())

    for key in (
        "schema",
        "config",
        "ours",
        "method",
        "solvers",
        "per_solve",
        "closed_loop",
        "horizon_scaling",
        "throughput",
        "machine",
        "threads",
        "ratios",
        "targets",
        "load_average",
    ):
        assert key in result, key
    assert result["ours"]["stand_in"] is True
    assert result["machine"]["cpu"]
    assert result["threads"]["variables_set"]["OPENBLAS_NUM_THREADS"] == "1"
    assert "OPENBLAS_CORETYPE" in result["threads"]["left_as_found"]

    for scenario in ("paper-mpc", "paper-mpc-motion-aware"):
        block = result["per_solve"][scenario]
        assert set(block["solvers"]) == {"ours", "daqp", "cvxopt"}
        assert block["reference"]["certified_stages"] == block["stages"]
        for entry in block["solvers"].values():
            for key in (
                "median_us",
                "min_us",
                "p10_us",
                "p90_us",
                "max_us",
                "ratio",
                "max_abs_diff",
                "max_abs_diff_first_action",
                "per_stage_median_us",
            ):
                assert key in entry, key
            assert len(entry["per_stage_median_us"]) == block["stages"]
        assert block["solvers"]["ours"]["max_abs_diff"] <= 1e-6
        assert block["solvers"]["ours"]["ratio"] == 1.0
        assert set(result["ratios"]["per_solve"][scenario]) == {"daqp", "cvxopt"}

        loop = result["closed_loop"][scenario]["solvers"]
        assert set(loop) == {"ours", "daqp", "cvxopt"}
        assert loop["ours"]["stages"] == loop["cvxopt"]["stages"]
        assert "median_ms" in loop["ours"] and "ratio" in loop["daqp"]

    hs = result["horizon_scaling"]
    assert hs["horizons"] == [3, 20, 30]
    assert len(hs["solvers"]["ours"]["median_us"]) == 3
    assert hs["fit_range"] == [20, 30]
    assert isinstance(hs["ours_exponent"], float)

    tp = result["throughput"]
    assert tp["runs"] == 6 and tp["same_results"] is True
    assert tp["one_core"]["cases_per_s"] > 0 and tp["two_cores"]["cases_per_s"] > 0
    assert tp["two_cores"]["workers"] == 2


def test_bench_rejects_unknown_solver(tmp_path, capsys):
    assert main(["bench", "--out", str(tmp_path), "--solvers", "gurobi"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --solvers: unknown solver 'gurobi'")
