"""The measurements of the benchmark, each returning its part of bench.json.

* :func:`per_solve` -- one C-OPT solve at every stage of the paper's MPC closed loops;
* :func:`closed_loop` -- the whole closed loop (``simulate``) with each project back-end;
* :func:`horizon_scaling` -- one solve's median over the closed-loop stages against ``N``;
* :func:`obvious_loop` -- ``simulate`` against the same closed loop written the obvious way
  around DAQP and around cvxopt (:mod:`benchmarks.obvious`);
* :func:`throughput` -- many closed loops from random starts on 1 core and on 2 processes;
* :func:`sweep` -- the whole ``illusion sweep`` command over random starts, in a subprocess,
  against the obvious DAQP loop run serially over the same starts; peak memory at two sizes;
* :func:`noisy_loop` -- a long run of a Kalman receiver in a noisy world against the same
  loop written the obvious way (:mod:`benchmarks.noisy`).
"""

from __future__ import annotations

import concurrent.futures
import csv
import importlib.util
import inspect
import multiprocessing
import os
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.peers import ORDER, OURS, PeerUnavailable, make_peer
from benchmarks.problem import PAPER_SCENARIOS, Reference, record_reference, with_producer
from benchmarks.timing import (
    SOLVER_ERRORS,
    fit_exponent,
    interleave,
    no_gc,
    quiet_stdout,
    single_threaded_blas,
    stats,
    warm_up,
)
from illusion.config.scenario import Scenario, load_scenario, scenario_from_dict
from illusion.errors import IllusionError
from illusion.loop import simulate
from illusion.run import Run

#: Actions within this of the reference count as the same answer (the issue's 1e-6).
ACCURACY_TOL = 1e-6

#: The project's own back-ends that the closed-loop benchmark runs ("ours" is the riccati one).
CLOSED_LOOP_BACKENDS = ("ours", "daqp", "osqp", "cvxopt")

#: What a closed loop or a case may raise and the benchmark records (a missing back-end is
#: an :class:`~illusion.errors.IllusionError`; a peer library's own error types besides).
RUN_ERRORS = (IllusionError, *SOLVER_ERRORS)

Log = Callable[[str], None]


@dataclass(frozen=True)
class Config:
    """How much of everything to measure (``FULL`` and ``QUICK`` below).

    Attributes
    ----------
    rounds : int
        Timed rounds over all stages, per solver, in the per-solve benchmark.
    closed_loop_repeats : int
        Timed runs per back-end of the whole closed loop.
    horizons : tuple of int
        ``N`` of the horizon scaling (paper-mpc otherwise).
    scaling_rounds : int
        At most this many timed rounds per solver and ``N``...
    scaling_budget_s : float
        ...fewer for slow solvers: about this many seconds of solving each (at least one
        round over all stages).
    fit_from : int
        The exponent is fitted over the horizons ``>= fit_from``.
    runs : int
        Closed loops of the throughput benchmark.
    seed : int
        Of ``numpy.random.default_rng`` for the throughput starts.
    start_box : ((lo, hi), (lo, hi))
        ``receiver.start`` is uniform in this box.
    workers : int
        Processes of the parallel throughput measurement.
    chunks_per_worker : int
        Batches per worker process and segment.
    segments : int
        The throughput starts are split into this many segments, each timed on 1 core and
        on the pool in turn.
    solvers : tuple of str
        Which solvers to time (``ours`` is always timed, the reference always computed).
    noisy_stages, noisy_repeats : int
        Stages of the noisy loop and its timed runs.
    obvious_repeats : int
        Timed runs of each closed loop in :func:`obvious_loop`.
    sweep_cases : int
        Random starts of the sweep benchmark (the issue's 4,096).
    sweep_small_cases : int
        Starts of the second, smaller sweep whose peak memory is compared (1,024).
    sweep_seed : int
        The sweep file's ``seed`` (the starts are the sweep's own draws).
    sweep_timeout_s : float
        A sweep command running longer is killed (and the part records it).
    """

    rounds: int = 20
    closed_loop_repeats: int = 7
    horizons: tuple[int, ...] = (5, 10, 20, 50, 100, 200)
    scaling_rounds: int = 10
    scaling_budget_s: float = 3.0
    fit_from: int = 20
    runs: int = 10_000
    seed: int = 0
    start_box: tuple[tuple[float, float], tuple[float, float]] = ((0.0, 40.0), (0.0, 40.0))
    workers: int = 2
    chunks_per_worker: int = 4
    segments: int = 4
    solvers: tuple[str, ...] = ORDER
    noisy_stages: int = 20_000
    noisy_repeats: int = 3
    obvious_repeats: int = 7
    sweep_cases: int = 4096
    sweep_small_cases: int = 1024
    sweep_seed: int = 2024
    sweep_timeout_s: float = 3600.0
    quick: bool = False

    def to_json(self) -> dict[str, Any]:
        return {
            "quick": self.quick,
            "rounds": self.rounds,
            "closed_loop_repeats": self.closed_loop_repeats,
            "horizons": list(self.horizons),
            "scaling_rounds": self.scaling_rounds,
            "scaling_budget_s": self.scaling_budget_s,
            "fit_from": self.fit_from,
            "runs": self.runs,
            "seed": self.seed,
            "start_box": [list(b) for b in self.start_box],
            "workers": self.workers,
            "chunks_per_worker": self.chunks_per_worker,
            "segments": self.segments,
            "solvers": list(self.solvers),
            "noisy_stages": self.noisy_stages,
            "noisy_repeats": self.noisy_repeats,
            "obvious_repeats": self.obvious_repeats,
            "sweep_cases": self.sweep_cases,
            "sweep_small_cases": self.sweep_small_cases,
            "sweep_seed": self.sweep_seed,
        }


FULL = Config()
QUICK = replace(
    FULL,
    rounds=3,
    closed_loop_repeats=2,
    horizons=(5, 10, 20, 50),
    scaling_rounds=2,
    scaling_budget_s=0.2,
    runs=200,
    chunks_per_worker=2,
    segments=2,
    noisy_stages=500,
    noisy_repeats=1,
    obvious_repeats=2,
    sweep_cases=64,
    sweep_small_cases=16,
    quick=True,
)


def _nolog(_: str) -> None:
    pass


# -- timing solvers on recorded states -------------------------------------------------------


@dataclass
class SolverTimes:
    """One problem's per-solve results: entries per solver, exclusions, settings used."""

    entries: dict[str, dict[str, Any]] = field(default_factory=dict)
    excluded: dict[str, str] = field(default_factory=dict)
    settings: dict[str, dict[str, Any]] = field(default_factory=dict)


def _set_up(names: Sequence[str], ref: Reference, result: SolverTimes) -> dict[str, Any]:
    """Every solver of ``names`` set up for ``ref``'s problem (the failures in ``result``)."""
    solvers = {}
    for name in names:
        try:
            peer = make_peer(name, ref.problem)
        except PeerUnavailable as exc:
            result.excluded[name] = f"unavailable: {exc}"
            continue
        except SOLVER_ERRORS as exc:
            result.excluded[name] = f"set-up failed: {exc}"
            continue
        solvers[name] = peer.solve
        result.settings[name] = peer.settings
    return solvers


def _time_on_states(
    names: Sequence[str],
    ref: Reference,
    plan: Callable[[float], int],
    warmup_budget_s: float = float("inf"),
) -> SolverTimes:
    """Set every solver up, warm it, time it interleaved on ``ref.states``, check answers.

    A solver's times count only with its answers: those of its last round are compared
    with the reference (``max_abs_diff``, ``correct``); one that raises is excluded.
    """
    result = SolverTimes()
    solvers = _set_up(names, ref, result)
    with quiet_stdout():
        per_call, failures = warm_up(solvers, ref.states, warmup_budget_s)
    for name, why in failures.items():
        result.excluded[name] = why
        del solvers[name]
    rounds = {name: plan(per_call[name] * len(ref.states)) for name in solvers}
    with quiet_stdout():
        timed = interleave(solvers, ref.states, rounds)
    for name, why in timed.failures.items():
        result.excluded[name] = why
    for name in solvers:
        if name not in timed.failures:
            result.entries[name] = _entry(timed.times[name], timed.outputs[name], ref)
    _add_ratios(result.entries, "median_us")
    return result


def _entry(times: np.ndarray, outputs: list[np.ndarray], ref: Reference) -> dict[str, Any]:
    """One solver's per-solve entry: statistics of ``times : (rounds, K)`` ns and its answers'
    distance from the reference."""
    U = np.array(outputs, dtype=float).reshape(ref.sequences.shape)
    diff = np.abs(U - ref.sequences)
    entry = stats(times, "us")
    entry["rounds"] = int(times.shape[0])
    entry["max_abs_diff"] = float(diff.max(initial=0.0))
    entry["max_abs_diff_first_action"] = float(diff[:, 0, :].max(initial=0.0))
    entry["correct"] = entry["max_abs_diff"] <= ACCURACY_TOL
    entry["per_stage_median_us"] = [round(float(v) / 1e3, 3) for v in np.median(times, axis=0)]
    return entry


def _add_ratios(entries: dict[str, dict[str, Any]], key: str) -> None:
    """``ratio = peer / ours`` of ``key`` on every entry (> 1: ours is faster)."""
    ours = entries.get("ours", {}).get(key)
    for entry in entries.values():
        entry["ratio"] = None if not ours else round(entry[key] / ours, 3)


def _names(cfg: Config, exclude: Sequence[str] = ()) -> list[str]:
    names = ["ours", *[n for n in cfg.solvers if n != "ours"]]
    return [n for n in ORDER if n in names and n not in exclude]


# -- per solve -------------------------------------------------------------------------------


def per_solve(cfg: Config, log: Log = _nolog) -> dict[str, Any]:
    """One C-OPT solve at every stage of each paper scenario's reference closed loop.

    Every solver is timed ``cfg.rounds`` times at each recorded state (all rounds
    interleaved); its answers in the last round are compared with the reference.
    """
    out: dict[str, Any] = {}
    for name in PAPER_SCENARIOS:
        log(f"per-solve: {name}: reference closed loop (cvxopt) ...")
        ref = record_reference(load_scenario(name))
        qp = ref.problem.qp
        log(f"per-solve: {name}: {len(ref.states)} stages x {cfg.rounds} rounds ...")
        res = _time_on_states(_names(cfg), ref, lambda _: cfg.rounds)
        out[name] = {
            "horizon": ref.problem.horizon,
            "stages": len(ref.states),
            "decision_variables": qp.n_variables,
            "constraints": qp.n_constraints,
            "box_constraints": qp.box,
            "reference": ref.to_json(),
            "solvers": res.entries,
            "excluded": res.excluded,
            "settings": res.settings,
        }
    return out


# -- whole closed loop -----------------------------------------------------------------------


def _runner(scenario: Scenario, backend: str) -> tuple[Callable[[], Run], str]:
    """A no-argument closed-loop run of ``scenario`` with ``backend``, and how it is made."""
    solver = OURS["closed_loop_solver"] if backend == "ours" else backend
    sc = with_producer(scenario, solver=solver)
    return (lambda: simulate(sc)), f"simulate(scenario) with producer.solver = {solver!r}"


def _action_diff(run: Run, ref: Run) -> float | None:
    if run.stages != ref.stages:
        return None
    return float(np.max(np.abs(run.actions - ref.actions), initial=0.0))


def closed_loop(cfg: Config, log: Log = _nolog) -> dict[str, Any]:
    """The whole closed loop (``simulate``: every stage through the physics) per back-end.

    Timed: building the receiver and the producer (condensing, solver set-up) and running
    every stage to termination. One untimed run each first, then ``cfg.closed_loop_repeats``
    timed runs per back-end, interleaved.
    """
    backends = [b for b in CLOSED_LOOP_BACKENDS if b == "ours" or b in cfg.solvers]
    out: dict[str, Any] = {}
    for name in PAPER_SCENARIOS:
        log(f"closed loop: {name}: {len(backends)} back-ends x {cfg.closed_loop_repeats} ...")
        runners, how, first, excluded = _first_runs(load_scenario(name), backends)
        times = _time_runs(runners, cfg.closed_loop_repeats)
        ref = first.get("cvxopt")
        entries = {}
        for b in runners:
            run = first[b]
            entry = stats(np.array(times[b]), "ms")
            entry.update(
                solver=OURS["closed_loop_solver"] if b == "ours" else b,
                via=how[b],
                runs_ms=[round(t / 1e6, 3) for t in times[b]],
                stages=run.stages,
                terminated=run.terminated,
                reason=run.reason,
                max_abs_action_diff=None if ref is None else _action_diff(run, ref),
            )
            entries[b] = entry
        _add_ratios(entries, "median_ms")
        out[name] = {"solvers": entries, "excluded": excluded, "compared_with": "cvxopt"}
    return out


def _first_runs(
    scenario: Scenario, backends: Sequence[str]
) -> tuple[dict[str, Callable[[], Run]], dict[str, str], dict[str, Run], dict[str, str]]:
    """``(runners, how, first, excluded)``: each back-end's closed loop, made and run once
    untimed (its run kept to compare), or excluded with why."""
    runners, how, first, excluded = {}, {}, {}, {}
    for b in backends:
        try:
            runners[b], how[b] = _runner(scenario, b)
            with quiet_stdout():
                first[b] = runners[b]()
        except RUN_ERRORS as exc:
            excluded[b] = f"failed: {exc}"
            runners.pop(b, None)
    return runners, how, first, excluded


def _time_runs(runners: dict[str, Callable[[], Any]], repeats: int) -> dict[str, list[int]]:
    """Nanoseconds of ``repeats`` runs of each runner, interleaved in a rotated order."""
    times: dict[str, list[int]] = {b: [] for b in runners}
    names = list(runners)
    clock = time.perf_counter_ns
    with quiet_stdout(), no_gc():
        for r in range(repeats):
            shift = r % max(len(names), 1)
            for b in names[shift:] + names[:shift]:
                t0 = clock()
                runners[b]()
                times[b].append(clock() - t0)
    return times


# -- the closed loop against the obvious loops -----------------------------------------------

#: How close the obvious loops' actions must come to ours to count as the same run: DAQP is
#: exact (its diff is round-off), cvxopt at its default tolerances stops about 1e-4 short.
OBVIOUS_TOL = {"obvious-daqp": 1e-6, "obvious-cvxopt": 1e-3, "reference": 1e-9}


def has_engine() -> bool:
    """Whether :func:`illusion.simulate` takes ``engine`` (``"reference"``: the Python loop)."""
    return "engine" in inspect.signature(simulate).parameters


def compiled_loop_available() -> bool:
    """Whether the package has its compiled closed loop (:mod:`illusion.fastloop`)."""
    try:
        return importlib.util.find_spec("illusion.fastloop") is not None
    except (ImportError, ValueError):
        return False


def _obvious_runners(scenario: Scenario) -> dict[str, tuple[Callable[[], Any], str]]:
    """The closed loops :func:`obvious_loop` times, each with how it is made."""
    from benchmarks import obvious

    scene = obvious.Scene.of(scenario)
    runners: dict[str, tuple[Callable[[], Any], str]] = {
        "ours": (lambda: simulate(scenario), "simulate(scenario)"),
    }
    if has_engine():
        runners["reference"] = (
            lambda: simulate(scenario, engine="reference"),
            'simulate(scenario, engine="reference")',
        )
    runners["obvious-daqp"] = (
        lambda: obvious.run(scene, "daqp"),
        "benchmarks.obvious.run(scene, 'daqp'): daqp.solve(H, f, A, bupper, blower, sense) "
        "per stage",
    )
    runners["obvious-cvxopt"] = (
        lambda: obvious.run(scene, "cvxopt"),
        "benchmarks.obvious.run(scene, 'cvxopt'): cvxopt.solvers.qp(P, q, G, h) per stage, "
        "default tolerances",
    )
    return runners


def obvious_loop(cfg: Config, log: Log = _nolog) -> dict[str, Any]:
    """The whole closed loop of each paper MPC scenario: ours against the obvious loops.

    Timed, interleaved round by round (an order rotated from round to round, one untimed run
    of each first), ``cfg.obvious_repeats`` runs each: ``simulate(scenario)`` (the package's
    dispatch: its compiled loop where the run is in its family), ``simulate(scenario,
    engine="reference")`` when ``simulate`` has ``engine`` (the readable Python loop), and
    the loop written the obvious way (:mod:`benchmarks.obvious`) around DAQP and around
    cvxopt. Each timer covers one whole run from the scenario to its last stage: ours its
    validation, the receiver's and producer's set-up and every stage; the obvious loops the
    condensed matrices and every stage. ``ratio`` = entry time / ours; ``diff`` = the largest
    ``|u^p_k - ours|`` over the run (``None`` when the stage counts differ).
    """
    out: dict[str, Any] = {}
    for name in PAPER_SCENARIOS:
        scenario = load_scenario(name)
        made = _obvious_runners(scenario)
        log(f"obvious loop: {name}: {len(made)} loops x {cfg.obvious_repeats} ...")
        runners, first, excluded = {}, {}, {}
        for b, (runner, _) in made.items():
            try:
                with quiet_stdout():
                    first[b] = runner()
                runners[b] = runner
            except RUN_ERRORS as exc:
                excluded[b] = f"failed: {exc}"
        times = _time_runs(runners, cfg.obvious_repeats)
        ours = first.get("ours")
        entries = {}
        for b in runners:
            run = first[b]
            entry = stats(np.array(times[b]), "ms")
            diff = None
            if ours is not None and run.stages == ours.stages:
                diff = float(np.max(np.abs(run.actions - ours.actions), initial=0.0))
            tol = OBVIOUS_TOL.get(b, 0.0)
            entry.update(
                via=made[b][1],
                runs_ms=[round(t / 1e6, 3) for t in times[b]],
                stages=run.stages,
                outcome=str(run.outcome),
                us_per_stage=round(entry["median_ms"] * 1e3 / max(run.stages, 1), 2),
                diff=diff,
                diff_tol=tol if b != "ours" else None,
                same_run=None
                if ours is None
                else (
                    run.stages == ours.stages
                    and str(run.outcome) == str(ours.outcome)
                    and diff is not None
                    and (b == "ours" or diff <= tol)
                ),
            )
            entries[b] = entry
        _add_ratios(entries, "median_ms")
        out[name] = {
            "loops": entries,
            "excluded": excluded,
            "compiled_loop_available": compiled_loop_available(),
            "engine_parameter": has_engine(),
            "ratio": "loop time / ours (> 1: ours is faster)",
        }
    return out


# -- horizon scaling -------------------------------------------------------------------------


def horizon_scaling(cfg: Config, log: Log = _nolog) -> dict[str, Any]:
    """One solve's median over the closed-loop stages of paper-mpc for each horizon ``N``.

    For each ``N`` the reference closed loop is run with that horizon and the solvers are
    timed on its states, like :func:`per_solve`, with up to ``cfg.scaling_rounds`` rounds
    (fewer for a solver whose round takes longer than the budget; never fewer than one).
    The exponent is the least-squares slope of ``log median`` against ``log N`` over the
    horizons ``>= cfg.fit_from``.
    """
    names = _names(cfg, exclude=("cvxopt-tight",))
    base = load_scenario("paper-mpc")
    solvers: dict[str, dict[str, Any]] = {n: {key: [] for key in _SCALING_KEYS} for n in names}
    per_horizon = []
    budget = cfg.scaling_budget_s

    def plan(round_s: float) -> int:
        return int(max(1, min(cfg.scaling_rounds, budget // max(round_s, 1e-9))))

    for N in cfg.horizons:
        log(f"horizon scaling: N = {N}: reference closed loop ...")
        ref = record_reference(with_producer(base, horizon=N))
        qp = ref.problem.qp
        log(f"horizon scaling: N = {N}: {len(ref.states)} stages, {qp.n_variables} variables")
        res = _time_on_states(names, ref, plan, warmup_budget_s=budget / 2)
        for n in names:
            e = res.entries.get(n)
            for key in _SCALING_KEYS:
                solvers[n][key].append(None if e is None else e[key])
        per_horizon.append(
            {
                "N": N,
                "stages": len(ref.states),
                "decision_variables": qp.n_variables,
                "reference": ref.to_json(),
                "excluded": res.excluded,
            }
        )
    fitted = [N for N in cfg.horizons if N >= cfg.fit_from]
    _add_exponents_and_ratios(solvers, list(cfg.horizons), fitted)
    return {
        "scenario": "paper-mpc",
        "horizons": list(cfg.horizons),
        "fit_range": [min(fitted, default=None), max(fitted, default=None)],
        "ours_exponent": solvers["ours"]["exponent"],
        "solvers": solvers,
        "per_horizon": per_horizon,
    }


#: What the horizon scaling records per solver and ``N`` (from its per-solve entry).
_SCALING_KEYS = ("median_us", "p10_us", "p90_us", "rounds", "max_abs_diff", "correct")


def _add_exponents_and_ratios(
    solvers: dict[str, dict[str, Any]], horizons: list[int], fitted: list[int]
) -> None:
    """Each solver's ``exponent`` (the slope of log median against log N over ``fitted``)
    and its ``ratio`` to ours at every ``N``."""
    for s in solvers.values():
        medians = [m for N, m in zip(horizons, s["median_us"], strict=True) if N in fitted]
        s["exponent"] = fit_exponent(fitted, medians)
    ours_med = solvers["ours"]["median_us"]
    for s in solvers.values():
        s["ratio"] = [
            None if o is None or p is None else round(p / o, 3)
            for p, o in zip(s["median_us"], ours_med, strict=True)
        ]


# -- throughput ------------------------------------------------------------------------------


#: One closed loop's result in the throughput benchmark: ``(stages, outcome, reason)``.
Case = tuple[int, str, str | None]


def run_cases(base: dict[str, Any], starts: np.ndarray) -> list[Case]:
    """Closed loops of ``base`` from each ``receiver.start`` in ``starts : (K, 2)``, in turn.

    Each case validates its scenario (``scenario_from_dict``) and runs ``simulate``, as a
    sweep does. Returns ``(stages, outcome, reason)`` per case; a case whose run raised is
    ``(-1, "error", "error: ...")``.
    """
    results: list[Case] = []
    for x, y in np.asarray(starts, dtype=float).reshape(-1, 2):
        data = {**base, "receiver": {**base["receiver"], "start": [float(x), float(y)]}}
        try:
            run = simulate(scenario_from_dict(data))
        except RUN_ERRORS as exc:
            results.append((-1, "error", f"error: {exc}"))
            continue
        results.append((run.stages, str(run.outcome), run.reason))  # the value, plain
    return results


def _worker_init(base: dict[str, Any]) -> None:
    """In each worker: one BLAS thread, then one untimed case (imports, JIT compilation)."""
    single_threaded_blas()
    run_cases(base, np.array([base["receiver"]["start"]]))


def _ping(delay: float) -> int:
    time.sleep(delay)
    return os.getpid()


def _starts(cfg: Config) -> np.ndarray:
    """``(cfg.runs, 2)`` starts, uniform in ``cfg.start_box`` (``default_rng(cfg.seed)``)."""
    rng = np.random.default_rng(cfg.seed)
    (x0, x1), (y0, y1) = cfg.start_box
    return np.column_stack([rng.uniform(x0, x1, cfg.runs), rng.uniform(y0, y1, cfg.runs)])


@dataclass
class _Throughput:
    """The two ways of running the cases, their results and their nanoseconds."""

    base: dict[str, Any]
    pool: concurrent.futures.ProcessPoolExecutor
    chunks: int
    serial: list[Case] = field(default_factory=list)
    parallel: list[Case] = field(default_factory=list)
    one_ns: int = 0
    par_ns: int = 0

    def one_core(self, seg: np.ndarray) -> None:
        with quiet_stdout(), no_gc():
            t0 = time.perf_counter_ns()
            self.serial.extend(run_cases(self.base, seg))
            self.one_ns += time.perf_counter_ns() - t0

    def two_cores(self, seg: np.ndarray) -> None:
        t0 = time.perf_counter_ns()
        futures = [
            self.pool.submit(run_cases, self.base, chunk)
            for chunk in np.array_split(seg, self.chunks)
            if len(chunk)
        ]
        self.parallel.extend(r for f in futures for r in f.result())
        self.par_ns += time.perf_counter_ns() - t0


def _wait_for_workers(pool: concurrent.futures.ProcessPoolExecutor, workers: int) -> int:
    """Ping the pool until every worker has started (and so is warm); how many answered."""
    pids: set[int] = set()
    for _ in range(50):
        pids.update(f.result() for f in [pool.submit(_ping, 0.1) for _ in range(workers)])
        if len(pids) >= workers:
            break
    return len(pids)


def throughput(cfg: Config, log: Log = _nolog) -> dict[str, Any]:
    """``cfg.runs`` closed loops of paper-mpc from random starts: cases per second.

    Starts: ``numpy.random.default_rng(cfg.seed).uniform`` in ``cfg.start_box``. One core:
    an in-process loop. Two cores: ``ProcessPoolExecutor(cfg.workers)`` (spawned workers
    that inherit the one-thread BLAS settings and are warmed before the clock starts) fed
    ``cfg.workers * cfg.chunks_per_worker`` batches per segment. The starts are split into
    ``cfg.segments`` segments, each run both ways in alternating order, so that drift hits
    both alike. Both include each case's scenario validation, producer set-up and run; both
    must give the same results.
    """
    solver = OURS["closed_loop_solver"]
    base = with_producer(load_scenario("paper-mpc"), solver=solver).to_dict()
    starts = _starts(cfg)
    segments = [seg for seg in np.array_split(starts, cfg.segments) if len(seg)]
    log(f"throughput: starting {cfg.workers} worker processes (they warm up untimed) ...")
    run_cases(base, starts[:2])  # warm this process too
    with concurrent.futures.ProcessPoolExecutor(
        cfg.workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_worker_init,
        initargs=(base,),
    ) as pool:
        t = _Throughput(base, pool, cfg.workers * cfg.chunks_per_worker)
        seen = _wait_for_workers(pool, cfg.workers)
        for i, seg in enumerate(segments):
            log(
                f"throughput: segment {i + 1}/{len(segments)}: {len(seg)} closed loops on 1 "
                f"core and on {cfg.workers} processes ..."
            )
            first, second = (t.one_core, t.two_cores) if i % 2 == 0 else (t.two_cores, t.one_core)
            first(seg)
            second(seg)
    return _throughput_json(cfg, solver, len(segments), t, seen)


def _throughput_json(
    cfg: Config, solver: str, segments: int, t: _Throughput, seen: int
) -> dict[str, Any]:
    """bench.json's ``throughput`` part."""
    one_s, par_s = t.one_ns / 1e9, t.par_ns / 1e9
    stages = np.array([s for s, _, _ in t.serial if s >= 0])
    return {
        "scenario": "paper-mpc",
        "solver": solver,
        "via": "simulate(scenario)",
        "runs": cfg.runs,
        "seed": cfg.seed,
        "start_box": [list(b) for b in cfg.start_box],
        "timer_includes": "per case: scenario_from_dict (validation), simulate (receiver and "
        "producer set-up, every stage to termination)",
        "segments": segments,
        "interleaving": "the starts in segments; each segment on 1 core then on the pool "
        "(reversed every other segment), so drift hits both alike",
        "one_core": {"seconds": round(one_s, 3), "cases_per_s": round(cfg.runs / one_s, 1)},
        "two_cores": {
            "workers": cfg.workers,
            "chunks_per_segment": t.chunks,
            "worker_processes_seen": seen,
            "seconds": round(par_s, 3),
            "cases_per_s": round(cfg.runs / par_s, 1),
        },
        "speedup": round(one_s / par_s, 3),
        "same_results": t.serial == t.parallel,
        "terminated": sum(1 for _, outcome, _ in t.serial if outcome == "terminated"),
        "outcomes": dict(sorted(Counter(outcome for _, outcome, _ in t.serial).items())),
        "stages": {
            "median": float(np.median(stages)) if stages.size else None,
            "min": int(stages.min()) if stages.size else None,
            "max": int(stages.max()) if stages.size else None,
        },
    }


# -- the sweep command -----------------------------------------------------------------------


def shipped_scenario_path(name: str) -> Path:
    """The file of a shipped scenario: ``paper-mpc`` is ``illusion/scenarios/paper-mpc.toml``."""
    return Path(str(resources.files("illusion") / "scenarios" / f"{name}.toml"))


def write_sweep_file(
    path: Path, scenario: Path, n: int, seed: int, box: tuple[tuple[float, float], ...]
) -> Path:
    """A sweep file of ``n`` random ``receiver.start`` in ``box`` around ``scenario``."""
    (x0, x1), (y0, y1) = box
    path.write_text(
        f"scenario = {str(scenario)!r}\n"
        f"seed = {int(seed)}\n\n"
        "[random]\n"
        f"n = {int(n)}\n"
        f'"receiver.start" = {{low = [{float(x0)!r}, {float(y0)!r}], '
        f"high = [{float(x1)!r}, {float(y1)!r}]}}\n"
    )
    return path


def illusion_command() -> list[str]:
    """How the CLI is started: the ``illusion`` entry point beside this Python (pyproject's
    ``[project.scripts]``), else ``python -m illusion.cli``."""
    entry = Path(sys.executable).with_name("illusion")
    if entry.exists() and os.access(entry, os.X_OK):
        return [str(entry)]
    return [sys.executable, "-m", "illusion.cli"]


@dataclass
class Command:
    """One whole command, run in a subprocess: wall time, peak memory, exit code, output."""

    argv: list[str]
    seconds: float
    peak_rss_mib: float | None
    returncode: int
    stdout: str
    stderr: str
    timed_out: bool = False


def run_command(argv: list[str], cwd: Path, timeout_s: float) -> Command:
    """Run ``argv`` in ``cwd``; its wall time from start to exit and its peak resident memory.

    The memory is ``ru_maxrss`` of :func:`os.wait4` on the child: the largest resident set of
    any one process of its tree (the command or a worker it waited for), in MiB. Output goes
    to files (no pipe to fill). A command past ``timeout_s`` is killed (``timed_out``).
    """
    out_path, err_path = cwd / "stdout.txt", cwd / "stderr.txt"
    timed_out = False
    with out_path.open("wb") as out, err_path.open("wb") as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen(argv, cwd=cwd, stdout=out, stderr=err, stdin=subprocess.DEVNULL)
        status, usage = _wait(proc, timeout_s)
        seconds = time.perf_counter() - t0
        if status is None:
            timed_out = True
            proc.kill()
            _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
    rss = None if usage is None else round(usage.ru_maxrss / 1024.0, 1)  # KiB on Linux
    return Command(
        argv=argv,
        seconds=seconds,
        peak_rss_mib=rss,
        returncode=proc.returncode,
        stdout=out_path.read_text(errors="replace"),
        stderr=err_path.read_text(errors="replace"),
        timed_out=timed_out,
    )


def _wait(proc: subprocess.Popen, timeout_s: float) -> tuple[int | None, Any]:
    """``(status, rusage)`` of the child once it exits, ``(None, None)`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid == proc.pid:
            return status, usage
        if time.monotonic() > deadline:
            return None, None
        time.sleep(0.005)


def read_results(path: Path) -> dict[int, tuple[np.ndarray, int, str]]:
    """results.csv of a start sweep: ``{case: (start (2,), stages, outcome)}``; a case with
    no run has ``stages = -1`` and ``outcome = "error"``."""
    rows: dict[int, tuple[np.ndarray, int, str]] = {}
    with path.open(newline="") as fh:
        for row in csv.DictReader(fh):
            start = np.array([float(row["receiver.start.0"]), float(row["receiver.start.1"])])
            stages = int(row["stages"]) if row["stages"] else -1
            rows[int(row["case"])] = (start, stages, row.get("outcome") or "error")
    return rows


def _sweep_entry(cmd: Command, cases: int, plots: bool, placeholder: dict[str, str]) -> dict:
    """bench.json's record of one sweep command."""

    def shown(arg: str) -> str:
        for real, name in placeholder.items():
            arg = arg.replace(real, name)
        return arg

    report = next((ln for ln in cmd.stdout.splitlines() if ln.startswith("ran ")), None)
    return {
        "command": " ".join(shown(a) for a in cmd.argv),
        "cases": cases,
        "figures": plots,
        "seconds": round(cmd.seconds, 3),
        "cases_per_s": round(cases / cmd.seconds, 1) if cmd.seconds > 0 else None,
        "peak_rss_mib": cmd.peak_rss_mib,
        "returncode": cmd.returncode,
        "timed_out": cmd.timed_out,
        "reported": report,
        "stderr_tail": cmd.stderr.strip().splitlines()[-3:] if cmd.returncode else [],
    }


def sweep(cfg: Config, log: Log = _nolog) -> dict[str, Any]:
    """``illusion sweep`` of ``cfg.sweep_cases`` random starts of paper-mpc as a whole command,
    against the obvious DAQP loop run serially in this process over the same starts.

    The sweep file (in a temporary folder) names the shipped ``paper-mpc.toml`` and draws
    ``receiver.start`` uniformly in ``cfg.start_box`` with seed ``cfg.sweep_seed``. Each
    command, ``illusion sweep FILE --out DIR --workers cfg.workers --quiet`` with and without
    ``--no-plots`` (a fresh ``DIR`` each: no resuming), is one subprocess timed by the wall
    clock from its start to its exit (interpreter start-up, imports, the pool, every case,
    results.csv, summary and figures included), with its peak resident memory
    (:func:`run_command`). The obvious loop (:func:`benchmarks.obvious.run_starts`) runs over
    the starts read from the sweep's results.csv, warmed by one untimed case, the garbage
    collector off; its stage counts and outcomes are compared with the sweep's row by row.
    ``ratio`` = obvious serial seconds / sweep command seconds. Memory: a second sweep of
    ``cfg.sweep_small_cases`` starts without figures; its peak against the large one's.
    """
    from benchmarks import obvious

    base = shipped_scenario_path("paper-mpc")
    scene = obvious.Scene.of(load_scenario(base))
    cli = illusion_command()
    with tempfile.TemporaryDirectory(prefix="illusion-bench-sweep-") as tmp:
        root = Path(tmp)
        placeholder = {str(root): "TMP", str(base): "paper-mpc.toml", sys.executable: "python"}
        big = write_sweep_file(
            root / "big.toml", base, cfg.sweep_cases, cfg.sweep_seed, cfg.start_box
        )
        small = write_sweep_file(
            root / "small.toml", base, cfg.sweep_small_cases, cfg.sweep_seed, cfg.start_box
        )
        commands: dict[str, dict[str, Any]] = {}
        outs: dict[str, Path] = {}
        for key, file, cases, plots in (
            ("with_figures", big, cfg.sweep_cases, True),
            ("no_plots", big, cfg.sweep_cases, False),
            ("small_no_plots", small, cfg.sweep_small_cases, False),
        ):
            folder = root / key
            folder.mkdir()
            outs[key] = folder / "out"
            argv = [*cli, "sweep", str(file), "--out", str(outs[key])]
            argv += ["--workers", str(cfg.workers), "--quiet"]
            argv += [] if plots else ["--no-plots"]
            log(f"sweep: {cases} starts of paper-mpc, {'with' if plots else 'no'} figures ...")
            cmd = run_command(argv, folder, cfg.sweep_timeout_s)
            commands[key] = _sweep_entry(cmd, cases, plots, placeholder)
        csv_path = outs["no_plots"] / "results.csv"
        if not csv_path.exists():
            return {"commands": commands, "error": "the sweep wrote no results.csv"}
        rows = read_results(csv_path)
        figures_csv = outs["with_figures"] / "results.csv"
        same_rows = figures_csv.exists() and _csv_rows(figures_csv) == _csv_rows(csv_path)
        figures = sorted(p.name for p in outs["with_figures"].glob("*.png"))
    cases = sorted(rows)
    starts = np.array([rows[c][0] for c in cases]).reshape(-1, 2)
    log(f"sweep: the obvious DAQP loop over the same {len(cases)} starts, serially ...")
    with quiet_stdout():
        obvious.run_starts(scene, starts[:1])  # warm: imports, daqp's first call
    with quiet_stdout(), no_gc():
        t0 = time.perf_counter()
        plain = obvious.run_starts(scene, starts)
        serial_s = time.perf_counter() - t0
    return _sweep_json(cfg, commands, rows, cases, plain, serial_s, same_rows, figures)


def _csv_rows(path: Path) -> list[str]:
    """results.csv's lines, sorted (rows are written in the order cases finish)."""
    return sorted(path.read_text().splitlines())


def _sweep_json(
    cfg: Config,
    commands: dict[str, dict[str, Any]],
    rows: dict[int, tuple[np.ndarray, int, str]],
    cases: list[int],
    plain: list[tuple[int, str]],
    serial_s: float,
    same_rows: bool,
    figures: list[str],
) -> dict[str, Any]:
    """bench.json's ``sweep`` part."""
    mismatches = [
        {
            "case": c,
            "start": rows[c][0].tolist(),
            "sweep": [rows[c][1], rows[c][2]],
            "obvious": list(p),
        }
        for c, p in zip(cases, plain, strict=True)
        if (rows[c][1], rows[c][2]) != p
    ]
    n = len(cases)
    ratios = {
        key: None if not e["seconds"] or e["returncode"] else round(serial_s / e["seconds"], 3)
        for key, e in commands.items()
        if key != "small_no_plots"
    }
    big, small = commands["no_plots"]["peak_rss_mib"], commands["small_no_plots"]["peak_rss_mib"]
    stages = np.array([s for s, _ in plain if s >= 0])
    return {
        "scenario": "paper-mpc",
        "cases": cfg.sweep_cases,
        "seed": cfg.sweep_seed,
        "start_box": [list(b) for b in cfg.start_box],
        "workers": cfg.workers,
        "commands": commands,
        "same_rows_with_and_without_figures": same_rows,
        "figures": figures,
        "obvious_serial": {
            "via": "benchmarks.obvious.run_starts(scene, starts, 'daqp'): one process, one "
            "case after another, daqp.solve per stage",
            "cases": n,
            "seconds": round(serial_s, 3),
            "cases_per_s": round(n / serial_s, 1) if serial_s > 0 else None,
            "stages_median": float(np.median(stages)) if stages.size else None,
        },
        "ratio": ratios,
        "ratio_means": "obvious serial seconds / sweep command seconds (> 1: the sweep is faster)",
        "mismatches": len(mismatches),
        "mismatch_examples": mismatches[:10],
        "outcomes": dict(sorted(Counter(o for _, _, o in rows.values()).items())),
        "memory": {
            "peak_rss_mib": {str(cfg.sweep_small_cases): small, str(cfg.sweep_cases): big},
            "ratio_large_to_small": None if not big or not small else round(big / small, 3),
            "measured": "ru_maxrss of os.wait4 on the command: the largest resident set of any "
            "one process of its tree (main process or a worker), without figures",
        },
    }


# -- the noisy loop --------------------------------------------------------------------------


def noisy_loop(cfg: Config, log: Log = _nolog) -> dict[str, Any]:
    """``cfg.noisy_stages`` stages of an honest Kalman run with a chi-square detector, ours
    (``simulate``) against the obvious numpy loop, ``cfg.noisy_repeats`` interleaved runs."""
    from benchmarks import noisy

    log(f"noisy loop: {cfg.noisy_stages} stages x {cfg.noisy_repeats} ...")
    with quiet_stdout(), no_gc():
        return noisy.noisy_loop(cfg.noisy_stages, cfg.noisy_repeats)
