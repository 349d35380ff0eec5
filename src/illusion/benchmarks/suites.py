"""The four measurements of ``illusion bench``, each returning its part of bench.json.

* :func:`per_solve` -- one C-OPT solve at every stage of the paper's MPC closed loops;
* :func:`closed_loop` -- the whole closed loop (``simulate``) with each project back-end;
* :func:`horizon_scaling` -- one solve's median over the closed-loop stages against ``N``;
* :func:`throughput` -- many closed loops from random starts on 1 core and on 2 processes.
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

from illusion.benchmarks.peers import (
    ORDER,
    OursInfo,
    PeerUnavailable,
    make_peer,
    ours_info,
)
from illusion.benchmarks.problem import (
    PAPER_SCENARIOS,
    CondensedQP,
    MPCData,
    Reference,
    load_named,
    record_reference,
    with_producer,
)
from illusion.benchmarks.timing import (
    fit_exponent,
    interleave,
    no_gc,
    quiet_stdout,
    single_threaded_blas,
    stats,
    warm_up,
)
from illusion.config.scenario import Scenario, scenario_from_dict
from illusion.errors import ScenarioError
from illusion.loop import build_producer, build_receiver, simulate
from illusion.producers.producer import Producer
from illusion.run import Run

#: Actions within this of the reference count as the same answer (the issue's 1e-6).
ACCURACY_TOL = 1e-6

#: The project's own back-ends that the closed-loop benchmark runs ("ours" is the riccati one).
CLOSED_LOOP_BACKENDS = ("ours", "daqp", "osqp", "cvxopt")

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


def _time_on_states(
    names: Sequence[str],
    data: MPCData,
    qp: CondensedQP,
    ref: Reference,
    ours: OursInfo,
    plan: Callable[[float], int],
    warmup_budget_s: float = float("inf"),
) -> SolverTimes:
    """Set every solver up, warm it, time it interleaved on ``ref.states``, check answers."""
    result = SolverTimes()
    solvers = {}
    for name in names:
        try:
            peer = make_peer(name, data, qp, ours)
        except PeerUnavailable as exc:
            result.excluded[name] = f"unavailable: {exc}"
            continue
        except Exception as exc:
            result.excluded[name] = f"set-up failed: {exc}"
            continue
        solvers[name] = peer.solve
        result.settings[name] = peer.settings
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
        if name in timed.failures:
            continue
        U = np.array(timed.outputs[name], dtype=float).reshape(ref.sequences.shape)
        diff = np.abs(U - ref.sequences)
        entry = stats(timed.times[name], "us")
        entry["rounds"] = int(timed.times[name].shape[0])
        entry["max_abs_diff"] = float(diff.max(initial=0.0))
        entry["max_abs_diff_first_action"] = float(diff[:, 0, :].max(initial=0.0))
        entry["correct"] = entry["max_abs_diff"] <= ACCURACY_TOL
        entry["per_stage_median_us"] = [
            round(float(v) / 1e3, 3) for v in np.median(timed.times[name], axis=0)
        ]
        result.entries[name] = entry
    _add_ratios(result.entries, "median_us")
    return result


def _add_ratios(entries: dict[str, dict[str, Any]], key: str) -> None:
    """``ratio = peer / ours`` of ``key`` on every entry (> 1: ours is faster)."""
    ours = entries.get("ours", {}).get(key)
    for entry in entries.values():
        entry["ratio"] = None if not ours else round(entry[key] / ours, 3)


def _names(cfg: Config, exclude: Sequence[str] = ()) -> list[str]:
    names = ["ours", *[n for n in cfg.solvers if n != "ours"]]
    return [n for n in ORDER if n in names and n not in exclude]


# -- per solve -------------------------------------------------------------------------------


def per_solve(cfg: Config, ours: OursInfo, log: Log = _nolog) -> dict[str, Any]:
    """One C-OPT solve at every stage of each paper scenario's reference closed loop.

    Every solver is timed ``cfg.rounds`` times at each recorded state (all rounds
    interleaved); its answers in the last round are compared with the reference.
    """
    out: dict[str, Any] = {}
    for name in PAPER_SCENARIOS:
        log(f"per-solve: {name}: reference closed loop (cvxopt) ...")
        ref = record_reference(load_named(name))
        data = MPCData.from_scenario(ref.scenario)
        qp = CondensedQP.build(data)
        log(f"per-solve: {name}: {len(ref.states)} stages x {cfg.rounds} rounds ...")
        res = _time_on_states(_names(cfg), data, qp, ref, ours, lambda _: cfg.rounds)
        out[name] = {
            "horizon": data.horizon,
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


def riccati_in_scenarios(scenario: Scenario) -> bool:
    """Whether ``producer.solver = "riccati"`` builds a producer (the solver is wired in)."""
    try:
        sc = with_producer(scenario, solver="riccati")
        build_producer(sc, build_receiver(sc))
    except ScenarioError:
        return False
    return True


def simulate_ours(scenario: Scenario, ours: OursInfo) -> Run:
    """``simulate`` with the producer's policy made by ``ours`` (no scenario name needed)."""
    receiver = build_receiver(scenario)
    data = MPCData.from_scenario(scenario)
    producer = Producer(receiver, ours.make(data), np.array(scenario.producer.goal))
    return simulate(scenario, receiver=receiver, producer=producer)


def _runner(scenario: Scenario, backend: str, ours: OursInfo) -> tuple[Callable[[], Run], str]:
    """A no-argument closed-loop run of ``scenario`` with ``backend``, and how it is made."""
    solver = ours.closed_loop_solver if backend == "ours" else backend
    if backend == "ours" and solver == "riccati" and not riccati_in_scenarios(scenario):
        return (
            lambda: simulate_ours(scenario, ours),
            "simulate(scenario, producer=Producer(receiver, RiccatiMPC(...))): "
            "producer.solver = 'riccati' is not wired into build_producer yet",
        )
    sc = with_producer(scenario, solver=solver)
    return (lambda: simulate(sc)), f"simulate(scenario) with producer.solver = {solver!r}"


def _action_diff(run: Run, ref: Run) -> float | None:
    if run.stages != ref.stages:
        return None
    return float(np.max(np.abs(run.actions - ref.actions), initial=0.0))


def closed_loop(cfg: Config, ours: OursInfo, log: Log = _nolog) -> dict[str, Any]:
    """The whole closed loop (``simulate``: every stage through the physics) per back-end.

    Timed: building the receiver and the producer (condensing, solver set-up) and running
    every stage to termination. One untimed run each first, then ``cfg.closed_loop_repeats``
    timed runs per back-end, interleaved.
    """
    backends = [b for b in CLOSED_LOOP_BACKENDS if b == "ours" or b in cfg.solvers]
    out: dict[str, Any] = {}
    for name in PAPER_SCENARIOS:
        log(f"closed loop: {name}: {len(backends)} back-ends x {cfg.closed_loop_repeats} ...")
        scenario = load_named(name)
        runners, how, first, excluded = {}, {}, {}, {}
        for b in backends:
            try:
                runners[b], how[b] = _runner(scenario, b, ours)
                with quiet_stdout():
                    first[b] = runners[b]()
            except Exception as exc:
                excluded[b] = f"failed: {exc}"
                runners.pop(b, None)
        times = {b: [] for b in runners}
        names = list(runners)
        clock = time.perf_counter_ns
        with quiet_stdout(), no_gc():
            for r in range(cfg.closed_loop_repeats):
                shift = r % max(len(names), 1)
                for b in names[shift:] + names[:shift]:
                    t0 = clock()
                    runners[b]()
                    times[b].append(clock() - t0)
        ref = first.get("cvxopt")
        entries = {}
        for b in names:
            run = first[b]
            entry = stats(np.array(times[b]), "ms")
            entry.update(
                solver=ours.closed_loop_solver if b == "ours" else b,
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


# -- horizon scaling -------------------------------------------------------------------------


def horizon_scaling(cfg: Config, ours: OursInfo, log: Log = _nolog) -> dict[str, Any]:
    """One solve's median over the closed-loop stages of paper-mpc for each horizon ``N``.

    For each ``N`` the reference closed loop is run with that horizon and the solvers are
    timed on its states, like :func:`per_solve`, with up to ``cfg.scaling_rounds`` rounds
    (fewer for a solver whose round takes longer than the budget; never fewer than one).
    The exponent is the least-squares slope of ``log median`` against ``log N`` over the
    horizons ``>= cfg.fit_from``.
    """
    names = _names(cfg, exclude=("cvxopt-tight",))
    base = load_named("paper-mpc")
    solvers: dict[str, dict[str, list[Any]]] = {
        n: {
            "median_us": [],
            "p10_us": [],
            "p90_us": [],
            "rounds": [],
            "max_abs_diff": [],
            "correct": [],
        }
        for n in names
    }
    per_horizon = []
    budget = cfg.scaling_budget_s

    def plan(round_s: float) -> int:
        return int(max(1, min(cfg.scaling_rounds, budget // max(round_s, 1e-9))))

    for N in cfg.horizons:
        log(f"horizon scaling: N = {N}: reference closed loop ...")
        ref = record_reference(with_producer(base, horizon=N))
        data = MPCData.from_scenario(ref.scenario)
        qp = CondensedQP.build(data)
        log(f"horizon scaling: N = {N}: {len(ref.states)} stages, {qp.n_variables} variables")
        res = _time_on_states(names, data, qp, ref, ours, plan, warmup_budget_s=budget / 2)
        for n in names:
            e = res.entries.get(n)
            for key in ("median_us", "p10_us", "p90_us", "rounds", "max_abs_diff", "correct"):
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
    fit = [i for i, N in enumerate(cfg.horizons) if N >= cfg.fit_from]
    for n in names:
        medians = [solvers[n]["median_us"][i] for i in fit]
        solvers[n]["exponent"] = fit_exponent([cfg.horizons[i] for i in fit], medians)
    ours_med = solvers["ours"]["median_us"]
    for n in names:
        solvers[n]["ratio"] = [
            None if o is None or p is None else round(p / o, 3)
            for p, o in zip(solvers[n]["median_us"], ours_med, strict=True)
        ]
    return {
        "scenario": "paper-mpc",
        "horizons": list(cfg.horizons),
        "fit_range": [
            min((cfg.horizons[i] for i in fit), default=None),
            max((cfg.horizons[i] for i in fit), default=None),
        ],
        "ours_exponent": solvers["ours"]["exponent"],
        "solvers": solvers,
        "per_horizon": per_horizon,
    }


# -- throughput ------------------------------------------------------------------------------


def _reason_kind(reason: str | None) -> str:
    if reason is None:
        return "terminated"
    for word, kind in (
        ("infeasible", "infeasible"),
        ("empty", "implausible I-state"),
        ("max_stages", "max_stages"),
        ("error", "error"),
    ):
        if word in reason:
            return kind
    return "other"


def run_cases(
    base: dict[str, Any], starts: np.ndarray, via_scenario: bool = True
) -> list[tuple[int, bool, str | None]]:
    """Closed loops of ``base`` from each ``receiver.start`` in ``starts``, one after another.

    Each case validates its scenario (``scenario_from_dict``) and runs ``simulate``, as a
    sweep does. Returns ``(stages, terminated, reason)`` per case; a case whose run raised
    is ``(-1, False, "error: ...")``.
    """
    ours = None if via_scenario else ours_info()
    results: list[tuple[int, bool, str | None]] = []
    for x, y in np.asarray(starts, dtype=float).reshape(-1, 2):
        data = {**base, "receiver": {**base["receiver"], "start": [float(x), float(y)]}}
        try:
            scenario = scenario_from_dict(data)
            run = simulate(scenario) if via_scenario else simulate_ours(scenario, ours)
        except Exception as exc:
            results.append((-1, False, f"error: {exc}"))
            continue
        results.append((run.stages, run.terminated, run.reason))
    return results


def _worker_init(base: dict[str, Any], via_scenario: bool) -> None:
    """In each worker: one BLAS thread, then one untimed case (imports, JIT compilation)."""
    single_threaded_blas()
    run_cases(base, np.array([base["receiver"]["start"]]), via_scenario)


def _ping(delay: float) -> int:
    time.sleep(delay)
    return os.getpid()


def throughput(cfg: Config, ours: OursInfo, log: Log = _nolog) -> dict[str, Any]:
    """``cfg.runs`` closed loops of paper-mpc from random starts: cases per second.

    Starts: ``numpy.random.default_rng(cfg.seed).uniform`` in ``cfg.start_box``. One core:
    an in-process loop. Two cores: ``ProcessPoolExecutor(cfg.workers)`` (spawned workers
    that inherit the one-thread BLAS settings and are warmed before the clock starts) fed
    ``cfg.workers * cfg.chunks_per_worker`` batches per segment. The starts are split into
    ``cfg.segments`` segments, each run both ways in alternating order, so that drift hits
    both alike. Both include each case's scenario validation, producer set-up and run; both
    must give the same results.
    """
    scenario = load_named("paper-mpc")
    solver = ours.closed_loop_solver
    via_scenario = not (solver == "riccati" and not riccati_in_scenarios(scenario))
    base = with_producer(scenario, solver=solver if via_scenario else "auto").to_dict()
    rng = np.random.default_rng(cfg.seed)
    (x0, x1), (y0, y1) = cfg.start_box
    starts = np.column_stack([rng.uniform(x0, x1, cfg.runs), rng.uniform(y0, y1, cfg.runs)])

    segments = [seg for seg in np.array_split(starts, cfg.segments) if len(seg)]
    n_chunks = cfg.workers * cfg.chunks_per_worker
    context = multiprocessing.get_context("spawn")
    log(f"throughput: starting {cfg.workers} worker processes (they warm up untimed) ...")
    run_cases(base, starts[:2], via_scenario)  # warm this process too
    serial: list[tuple[int, bool, str | None]] = []
    parallel: list[tuple[int, bool, str | None]] = []
    one_ns = par_ns = 0
    with concurrent.futures.ProcessPoolExecutor(
        cfg.workers,
        mp_context=context,
        initializer=_worker_init,
        initargs=(base, via_scenario),
    ) as pool:
        pids: set[int] = set()
        for _ in range(50):  # until every worker has started (and so is warm)
            pids.update(f.result() for f in [pool.submit(_ping, 0.1) for _ in range(cfg.workers)])
            if len(pids) >= cfg.workers:
                break

        def one_core(seg: np.ndarray) -> int:
            with quiet_stdout(), no_gc():
                t0 = time.perf_counter_ns()
                serial.extend(run_cases(base, seg, via_scenario))
                return time.perf_counter_ns() - t0

        def two_cores(seg: np.ndarray) -> int:
            t0 = time.perf_counter_ns()
            futures = [
                pool.submit(run_cases, base, chunk, via_scenario)
                for chunk in np.array_split(seg, n_chunks)
                if len(chunk)
            ]
            parallel.extend(r for f in futures for r in f.result())
            return time.perf_counter_ns() - t0

        for i, seg in enumerate(segments):
            log(
                f"throughput: segment {i + 1}/{len(segments)}: {len(seg)} closed loops on 1 "
                f"core and on {cfg.workers} processes ..."
            )
            if i % 2 == 0:
                one_ns += one_core(seg)
                par_ns += two_cores(seg)
            else:
                par_ns += two_cores(seg)
                one_ns += one_core(seg)
    one_s, par_s = one_ns / 1e9, par_ns / 1e9

    stages = np.array([s for s, _, _ in serial if s >= 0])
    kinds = Counter(_reason_kind(None if t else (r or "other")) for _, t, r in serial)
    return {
        "scenario": "paper-mpc",
        "solver": solver,
        "via": "simulate(scenario)" if via_scenario else "simulate(scenario, producer=RiccatiMPC)",
        "runs": cfg.runs,
        "seed": cfg.seed,
        "start_box": [list(b) for b in cfg.start_box],
        "timer_includes": "per case: scenario_from_dict (validation), simulate (receiver and "
        "producer set-up, every stage to termination)",
        "segments": len(segments),
        "interleaving": "the starts in segments; each segment on 1 core then on the pool "
        "(reversed every other segment), so drift hits both alike",
        "one_core": {"seconds": round(one_s, 3), "cases_per_s": round(cfg.runs / one_s, 1)},
        "two_cores": {
            "workers": cfg.workers,
            "chunks_per_segment": n_chunks,
            "worker_processes_seen": len(pids),
            "seconds": round(par_s, 3),
            "cases_per_s": round(cfg.runs / par_s, 1),
        },
        "speedup": round(one_s / par_s, 3),
        "same_results": serial == parallel,
        "terminated": int(sum(1 for _, t, _ in serial if t)),
        "outcomes": dict(sorted(kinds.items())),
        "stages": {
            "median": float(np.median(stages)) if stages.size else None,
            "min": int(stages.min()) if stages.size else None,
            "max": int(stages.max()) if stages.size else None,
        },
    }
