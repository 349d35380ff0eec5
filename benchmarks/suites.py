"""The measurements of the benchmark, each returning its part of bench.json.

* :func:`per_solve` -- one C-OPT solve at every stage of the paper's MPC closed loops;
* :func:`closed_loop` -- the whole closed loop (``simulate``) with each project back-end;
* :func:`horizon_scaling` -- one solve's median over the closed-loop stages against ``N``;
* :func:`throughput` -- many closed loops from random starts on 1 core and on 2 processes;
* :func:`noisy_loop` -- a long run of a Kalman receiver in a noisy world against the same
  loop written the obvious way (:mod:`benchmarks.noisy`).
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import os
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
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


def _time_runs(runners: dict[str, Callable[[], Run]], repeats: int) -> dict[str, list[int]]:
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


# -- the noisy loop --------------------------------------------------------------------------


def noisy_loop(cfg: Config, log: Log = _nolog) -> dict[str, Any]:
    """``cfg.noisy_stages`` stages of an honest Kalman run with a chi-square detector, ours
    (``simulate``) against the obvious numpy loop, ``cfg.noisy_repeats`` interleaved runs."""
    from benchmarks import noisy

    log(f"noisy loop: {cfg.noisy_stages} stages x {cfg.noisy_repeats} ...")
    with quiet_stdout(), no_gc():
        return noisy.noisy_loop(cfg.noisy_stages, cfg.noisy_repeats)
