"""The benchmark harness (``benchmarks/`` at the root): it runs, answers correctly, writes a
well-formed bench.json, refuses bad options in one line, and stays out of the package.

Functional tests only: no assertion here is about how fast anything is.
"""

from __future__ import annotations

import ast
import importlib.util
import json
import subprocess
import sys
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import setuptools

from benchmarks import obvious, suites
from benchmarks.command import main
from benchmarks.peers import ORDER, make_peer
from benchmarks.problem import Problem, kkt_polish, record_reference, with_producer
from benchmarks.suites import QUICK, _runner, run_command
from benchmarks.timing import fit_exponent, interleave, stats
from illusion.config.scenario import load_scenario, scenario_from_dict
from illusion.loop import build_producer, build_receiver, simulate
from illusion.producers.mpc import MPCPolicy

ROOT = Path(__file__).resolve().parents[1]


def _small(name: str, horizon: int = 4, max_stages: int = 12):
    data = with_producer(load_scenario(name), horizon=horizon).to_dict()
    data["run"]["max_stages"] = max_stages
    return scenario_from_dict(data)


def _rollout(policy: MPCPolicy, z: np.ndarray, U: np.ndarray):
    """C-OPT's cost and stage-constraint values of ``U : (N + 1, m)`` from ``z``, by stepping
    ``z_{i+1} = A z_i + B u_i`` (no condensing)."""
    c = policy.constraint
    cost, rows = 0.0, []
    for u in U:
        rows.append(c.F @ z + c.G @ u)
        z = policy.A @ z + policy.B @ u
        cost += 0.5 * (z @ policy.Q @ z + u @ policy.R @ u)
    return cost, np.concatenate(rows)


@pytest.mark.parametrize("name", ["paper-mpc", "paper-mpc-motion-aware"])
def test_condensed_qp_is_c_opt(name):
    """The peers' QP (the package's condensing) is C-OPT(k, N) stepped through the dynamics:
    ``1/2 U'HU + (F z)'U`` is the cost less its value at ``U = 0``, ``C U + E z`` the rows."""
    scenario = with_producer(_small(name), solver="daqp")
    problem = Problem.of_policy(build_producer(scenario, build_receiver(scenario)).policy)
    qp, policy = problem.qp, problem.policy
    rng = np.random.default_rng(7)
    for _ in range(5):
        z = rng.normal(size=4) * 10
        U = rng.normal(size=(qp.steps, qp.m))
        cost, rows = _rollout(policy, z, U)
        cost0, _ = _rollout(policy, z, np.zeros_like(U))
        x = U.ravel()
        assert 0.5 * x @ qp.H @ x + (qp.F @ z) @ x == pytest.approx(cost - cost0, rel=1e-10)
        np.testing.assert_allclose(qp.C @ x + qp.E @ z, rows, atol=1e-10)
    np.testing.assert_array_equal(qp.lower, np.tile(policy.constraint.lower, qp.steps))
    assert qp.box == (name == "paper-mpc")


@pytest.mark.parametrize("name", ["paper-mpc", "paper-mpc-motion-aware"])
def test_reference_answers_are_certified_optima(name):
    """Every reference answer passes the KKT test and is DAQP's optimum."""
    ref = record_reference(_small(name))
    assert ref.states.shape == (ref.stages, 4)
    assert ref.sequences.shape == (ref.stages, 5, 2)
    assert ref.certified.all()
    p = ref.problem.policy
    daqp = MPCPolicy(p.A, p.B, p.Q, p.R, p.horizon, p.constraint, "daqp")
    for z, U in zip(ref.states, ref.sequences, strict=True):
        np.testing.assert_allclose(U, daqp.solve(z), atol=1e-8)


def test_kkt_polish_rejects_a_wrong_point():
    """A point far from the optimum gives a wrong active set, which the KKT test refuses."""
    ref = record_reference(_small("paper-mpc"))
    z = ref.states[0]
    assert kkt_polish(ref.problem.qp, z, ref.sequences[0].ravel()) is not None
    assert kkt_polish(ref.problem.qp, z, -ref.sequences[0].ravel()) is None


@pytest.mark.parametrize("name", ORDER)
def test_every_solver_answers_the_reference_problem(name):
    """Each solver, set up once and called stage after stage, gives the reference optimum.

    The answers are kept and compared at the end, so a solver whose returned array is a
    view that the next solve overwrites would fail here.
    """
    ref = record_reference(_small("paper-mpc-motion-aware"))
    # `make test` installs the bench extra: a peer that is missing is a failure, not a skip.
    peer = make_peer(name, ref.problem)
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


def test_closed_loop_of_ours_is_the_riccati_producer_on_the_reference_path():
    """The closed loop the benchmark times for "ours" is ``producer.solver = 'riccati'`` and
    takes the DAQP loop's path."""
    scenario = _small("paper-mpc-motion-aware", max_stages=20)
    run, how = _runner(scenario, "ours")
    ours = run()
    ref = simulate(with_producer(scenario, solver="daqp"))
    assert how == "simulate(scenario) with producer.solver = 'riccati'"
    assert ours.stages == ref.stages
    np.testing.assert_allclose(ours.actions, ref.actions, atol=1e-8)


def _benchmark(*args: str) -> subprocess.CompletedProcess:
    """``python -m benchmarks ARGS`` from the repository's root, as ``make bench`` runs it."""
    return subprocess.run(
        [sys.executable, "-m", "benchmarks", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )


def test_command_writes_bench_json(tmp_path):
    """``python -m benchmarks`` on a tiny configuration: exit 0, bench.json with every part."""
    out = tmp_path / "bench"
    argv = ["--quick", "--out", str(out), "--rounds", "1", "--repeats", "1"]
    argv += ["--horizons", "3,20,30", "--runs", "6", "--solvers", "daqp,cvxopt"]
    argv += ["--skip", "sweep"]  # a part of its own below (three sweep commands)
    done = _benchmark(*argv)
    assert done.returncode == 0, done.stderr
    assert "Per solve: paper-mpc" in done.stdout and "Throughput" in done.stdout
    assert "outcomes {'terminated': " in done.stdout  # the outcome's value, not its repr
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
        "obvious_loop",
        "throughput",
        "noisy_loop",
        "machine",
        "threads",
        "ratios",
        "targets",
        "load_average",
    ):
        assert key in result, key
    assert result["command"].startswith("python -m benchmarks --quick")
    assert result["ours"]["implementation"] == "illusion.solvers.fastmpc.RiccatiMPC"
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
        assert loop["ours"]["solver"] == "riccati"
        assert loop["ours"]["stages"] == loop["cvxopt"]["stages"]
        assert "median_ms" in loop["ours"] and "ratio" in loop["daqp"]

        obv = result["obvious_loop"][scenario]["loops"]
        assert {"ours", "obvious-daqp", "obvious-cvxopt"} <= set(obv)
        for name, entry in obv.items():
            assert entry["stages"] == loop["ours"]["stages"], name
            assert entry["same_run"] is True, (name, entry)
            assert entry["ratio"] > 0 and entry["samples"] == 1
        assert obv["obvious-daqp"]["diff"] <= 1e-6
        assert obv["obvious-cvxopt"]["diff"] <= 1e-3
        assert set(result["ratios"]["obvious_loop"][scenario]) == set(obv) - {"ours"}
        target = result["targets"]["obvious_loop"][scenario]
        assert isinstance(target["at_least_3x_obvious_daqp"], bool)
        assert isinstance(target["at_least_50x_obvious_cvxopt"], bool)
    assert "Closed loop against the obvious loops: paper-mpc" in done.stdout
    assert "sweep" not in result

    hs = result["horizon_scaling"]
    assert hs["horizons"] == [3, 20, 30]
    assert len(hs["solvers"]["ours"]["median_us"]) == 3
    assert hs["fit_range"] == [20, 30]
    assert isinstance(hs["ours_exponent"], float)

    tp = result["throughput"]
    assert tp["runs"] == 6 and tp["same_results"] is True
    assert sum(tp["outcomes"].values()) == 6 and tp["terminated"] == tp["outcomes"]["terminated"]
    assert tp["one_core"]["cases_per_s"] > 0 and tp["two_cores"]["cases_per_s"] > 0
    assert tp["two_cores"]["workers"] == 2


# -- the obvious loops and the sweep ---------------------------------------------------------


@pytest.mark.parametrize("name", ["paper-mpc", "paper-mpc-motion-aware"])
def test_obvious_condensing_is_the_packages(name):
    """The obvious loop's own condensed QP (written from A, B, Q, R and the gate) is the
    package's (``MPCPolicy``'s matrices): the same C-OPT(k, N), built independently."""
    scenario = with_producer(load_scenario(name), solver="daqp")
    ref = Problem.of_policy(build_producer(scenario, build_receiver(scenario)).policy).qp
    qp = obvious.condensed_qp(obvious.Scene.of(scenario))
    for key, theirs in (("H", ref.H), ("Fz", ref.F), ("C", ref.C), ("E", ref.E)):
        np.testing.assert_allclose(qp[key], theirs, atol=1e-9, err_msg=key)
    np.testing.assert_array_equal(qp["lower"], ref.lower)
    np.testing.assert_array_equal(qp["upper"], ref.upper)


@pytest.mark.parametrize("name", ["paper-mpc", "paper-mpc-motion-aware"])
def test_obvious_loops_reproduce_the_package(name):
    """The obvious DAQP and cvxopt loops give simulate()'s run: the same stage count (84 and
    62) and outcome, the actions to 1e-6 (DAQP) and 1e-3 (cvxopt at its defaults)."""
    scenario = load_scenario(name)
    ours = simulate(scenario)
    scene = obvious.Scene.of(scenario)
    for solver, tol in (("daqp", 1e-6), ("cvxopt", 1e-3)):
        run = obvious.run(scene, solver)
        assert (run.stages, run.outcome) == (ours.stages, str(ours.outcome)), solver
        np.testing.assert_allclose(run.actions, ours.actions, atol=tol, err_msg=solver)


def test_obvious_loop_budget_and_random_starts():
    """A budget of 5 ends both loops at 5 stages; from random starts the obvious DAQP loop
    takes the package's stage counts (what the sweep benchmark compares)."""
    data = load_scenario("paper-mpc").to_dict()
    data["run"]["max_stages"] = 5
    short = scenario_from_dict(data)
    run = obvious.run(obvious.Scene.of(short))
    assert (run.stages, run.outcome) == (5, "budget") == (simulate(short).stages, "budget")
    starts = np.random.default_rng(3).uniform(0.0, 40.0, (3, 2))
    scene = obvious.Scene.of(load_scenario("paper-mpc"))
    expected = []
    for x, y in starts:
        data = load_scenario("paper-mpc").to_dict()
        data["receiver"]["start"] = [float(x), float(y)]
        r = simulate(scenario_from_dict(data))
        expected.append((r.stages, str(r.outcome)))
    assert obvious.run_starts(scene, starts) == expected


def test_obvious_scene_refuses_other_families():
    """The obvious loop is the paper's MPC family only: LQR, noise, detectors are refused."""
    for name in ("paper-lqr", "noise-lqr-vs-kalman", "noise-stealth"):
        with pytest.raises(ValueError):
            obvious.Scene.of(load_scenario(name))


def test_run_command_exit_code_memory_and_timeout(tmp_path):
    """A whole command's exit code, wall time and peak memory; one past its time is killed."""
    code = "import sys; b = bytearray(64 * 2**20); print('ok'); sys.exit(3)"
    done = run_command([sys.executable, "-c", code], tmp_path, 60)
    assert done.returncode == 3 and done.stdout == "ok\n" and not done.timed_out
    assert done.peak_rss_mib >= 64 and done.seconds > 0
    slow = run_command([sys.executable, "-c", "import time; time.sleep(30)"], tmp_path, 0.5)
    assert slow.timed_out and slow.seconds < 10


def test_sweep_part_at_a_tiny_size():
    """The sweep part: three whole ``illusion sweep`` commands (figures, none, the smaller
    memory run), the obvious loop over the same starts with no mismatch, bench.json's keys."""
    cfg = replace(QUICK, sweep_cases=6, sweep_small_cases=3)
    sw = suites.sweep(cfg)
    assert set(sw["commands"]) == {"with_figures", "no_plots", "small_no_plots"}
    for key, entry in sw["commands"].items():
        assert entry["returncode"] == 0, (key, entry)
        assert entry["seconds"] > 0 and entry["peak_rss_mib"] > 0
        assert " sweep TMP/" in entry["command"] and "--workers 2 --quiet" in entry["command"]
        assert ("--no-plots" in entry["command"]) is (not entry["figures"])
    assert sw["commands"]["small_no_plots"]["cases"] == 3
    assert sw["obvious_serial"]["cases"] == 6 and sw["mismatches"] == 0
    assert sw["same_rows_with_and_without_figures"] is True and sw["figures"]
    assert set(sw["ratio"]) == {"with_figures", "no_plots"}
    assert set(sw["memory"]["peak_rss_mib"]) == {"3", "6"}
    assert sum(sw["outcomes"].values()) == 6


BAD_OPTIONS = [
    (["--solvers", "gurobi"], "error: --solvers: unknown solver 'gurobi'; expected ("),
    (["--skip", "everything"], "error: --skip: unknown part 'everything'; expected ("),
    (["--runs", "1000000000"], "error: --runs: must be at most 1,000,000, got 1,000,000,000"),
    (["--rounds", "1001"], "error: --rounds: must be at most 1,000, got 1,001"),
    (
        ["--sweep-cases", "2000000"],
        "error: --sweep-cases: must be at most 1,000,000, got 2,000,000",
    ),
    (["--repeats", "1000000"], "error: --repeats: must be at most 1,000, got 1,000,000"),
    (
        ["--horizons", "5,201"],
        "error: --horizons: each N must be at most 200 (the condensed peers' and the cvxopt "
        "reference's bound; ours alone goes to 1000), got 201",
    ),
    (["--horizons", "0,5"], "error: --horizons: each N must be at least 1, got 0"),
    (["--horizons", ",".join(["5"] * 21)], "error: --horizons: at most 20 values, got 21"),
    (
        ["--rounds", "0"],
        "error: python -m benchmarks: argument --rounds: expected an integer >= 1: '0' "
        "(see `python -m benchmarks --help`)",
    ),
    (["--out", ""], "error: --out: is empty; name a folder (--out . for the current one)"),
    (["--out", "afile"], "error: --out afile: is not a folder"),
]


@pytest.mark.parametrize(("argv", "line"), BAD_OPTIONS, ids=[" ".join(a) for a, _ in BAD_OPTIONS])
def test_bad_options_exit_2_with_one_line(argv, line, tmp_path, monkeypatch, capsys):
    """Refused before anything runs: exit 2, one line on stderr, nothing written."""
    monkeypatch.chdir(tmp_path)
    Path("afile").write_text("not a folder\n")
    assert main(argv if "--out" in argv else ["--out", "b", *argv]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.startswith(line) and captured.err.count("\n") == 1, captured.err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_bad_option_from_the_command_line():
    """The same through ``python -m benchmarks``: its exit code and its one line."""
    done = _benchmark("--out", "never-written", "--solvers", "gurobi")
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.startswith("error: --solvers: unknown solver 'gurobi'")
    assert done.stderr.count("\n") == 1
    assert not (ROOT / "never-written").exists()


def _imported_modules(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def test_the_package_holds_no_benchmark():
    """No ``illusion.bench`` / ``illusion.benchmarks`` module; nothing in ``src/illusion``
    imports the harness; the wheel's packages (setuptools' find, as pyproject.toml sets it)
    are ``illusion`` and its subpackages only."""
    assert importlib.util.find_spec("illusion.bench") is None
    assert importlib.util.find_spec("illusion.benchmarks") is None
    sources = sorted((ROOT / "src" / "illusion").rglob("*.py"))
    assert len(sources) > 10
    for path in sources:
        harness = {
            m
            for m in _imported_modules(path)
            if m.split(".")[0] == "benchmarks" or m in ("illusion.bench", "illusion.benchmarks")
        }
        assert not harness, (path, harness)
    find = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    packages = setuptools.find_packages(
        where=str(ROOT / find["find"]["where"][0]), include=find["find"]["include"]
    )
    assert "illusion" in packages and "benchmarks" in setuptools.find_packages(where=str(ROOT))
    assert not [p for p in packages if not p.startswith("illusion")], packages
