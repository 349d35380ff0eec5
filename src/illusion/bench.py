"""Speed benchmark of the MPC producer against its peers; writes bench.json into --out.

Measures, in one process and interleaved (see :mod:`illusion.benchmarks`): one C-OPT solve
at every stage of ``paper-mpc`` and ``paper-mpc-motion-aware``; the whole closed loop; one
solve against the horizon ``N``; and the throughput of many closed loops on 1 and 2 cores.
Writes ``DIR/bench.json`` atomically and prints a table. It is a benchmark, not a test: it
asserts nothing about the numbers, it records them (and the issue's targets beside them).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

#: bench.json's format version.
SCHEMA = "illusion-bench/1"

#: Distributions whose versions bench.json records.
PACKAGES = (
    "illusion",
    "numpy",
    "scipy",
    "numba",
    "llvmlite",
    "threadpoolctl",
    "cvxopt",
    "osqp",
    "daqp",
    "proxsuite",
    "piqp",
    "clarabel",
    "qpalm",
    "quadprog",
    "qpsolvers",
)


def _int_list(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected integers separated by commas: {text!r}"
        ) from None
    if not values or any(v < 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected non-negative integers: {text!r}")
    return values


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1: {text!r}")
    return value


#: Upper bounds of the sizes, refused up front (exit 2): each is far above the full run's
#: counts, and keeps the benchmark's memory and time bounded on a small machine.
MAX_ROUNDS = 1000
MAX_REPEATS = 1000
MAX_RUNS = 1_000_000
MAX_HORIZONS = 20  # values of --horizons


def _check_sizes(cfg) -> None:
    """Refuse sizes the machine cannot do (ScenarioError, exit 2), before anything runs.

    ``--horizons``: every ``N`` at most the scenario's ``MAX_HORIZON_CONDENSED`` (200): the
    horizon scaling times the peers and the cvxopt reference on the condensed QP, whose
    bound that is (ours alone would go to ``MAX_HORIZON``).
    """
    from illusion.config.scenario import MAX_HORIZON, MAX_HORIZON_CONDENSED
    from illusion.errors import ScenarioError

    for option, value, bound in (
        ("--rounds", cfg.rounds, MAX_ROUNDS),
        ("--repeats", cfg.closed_loop_repeats, MAX_REPEATS),
        ("--runs", cfg.runs, MAX_RUNS),
    ):
        if value > bound:
            raise ScenarioError(option, f"must be at most {bound:,}, got {value:,}")
    if len(cfg.horizons) > MAX_HORIZONS:
        raise ScenarioError(
            "--horizons", f"at most {MAX_HORIZONS} values, got {len(cfg.horizons):,}"
        )
    for N in cfg.horizons:
        if N < 1:
            raise ScenarioError("--horizons", f"each N must be at least 1, got {N}")
        if N > MAX_HORIZON_CONDENSED:
            raise ScenarioError(
                "--horizons",
                f"each N must be at most {MAX_HORIZON_CONDENSED} (the condensed peers' and the "
                f"cvxopt reference's bound; ours alone goes to {MAX_HORIZON}), got {N:,}",
            )


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``bench`` subcommand."""
    from illusion.benchmarks.peers import ORDER
    from illusion.benchmarks.suites import FULL, QUICK

    def both(field: str) -> str:
        full, quick = getattr(FULL, field), getattr(QUICK, field)
        if isinstance(full, tuple):
            full, quick = ",".join(map(str, full)), ",".join(map(str, quick))
        else:
            full, quick = f"{full:,}", f"{quick:,}"
        return f"default {full}; {quick} with --quick"

    p = subparsers.add_parser(
        "bench",
        help="speed benchmark: the MPC producer against general-purpose QP solvers",
        description=__doc__.splitlines()[0],
    )
    p.add_argument("--out", default="out/bench", help="folder for bench.json (out/bench)")
    p.add_argument(
        "--quick",
        action="store_true",
        help="small counts (3 rounds, N up to 50, 200 runs) for tests and CI",
    )
    p.add_argument(
        "--rounds",
        type=_positive,
        help=f"per-solve rounds over all stages, at most {MAX_ROUNDS:,} ({both('rounds')})",
    )
    p.add_argument(
        "--repeats",
        type=_positive,
        help=f"timed runs per back-end of a closed loop, at most {MAX_REPEATS:,} "
        f"({both('closed_loop_repeats')})",
    )
    p.add_argument(
        "--horizons",
        type=_int_list,
        help=f"N of the horizon scaling, each 1..200, at most {MAX_HORIZONS} values "
        f"({both('horizons')})",
    )
    p.add_argument(
        "--runs",
        type=_positive,
        help=f"closed loops of the throughput benchmark, at most {MAX_RUNS:,} ({both('runs')})",
    )
    p.add_argument("--seed", type=int, help="seed of the throughput starts (0)")
    p.add_argument(
        "--solvers",
        type=lambda s: tuple(v.strip() for v in s.split(",") if v.strip()),
        help=f"solvers to time (ours always): {','.join(ORDER)}",
    )
    p.add_argument(
        "--skip",
        type=lambda s: tuple(v.strip() for v in s.split(",") if v.strip()),
        default=(),
        help="parts to leave out: per_solve,closed_loop,horizon_scaling,throughput",
    )
    p.set_defaults(func=handler)


PARTS = ("per_solve", "closed_loop", "horizon_scaling", "throughput")


def _config(args: argparse.Namespace):
    from illusion.benchmarks.peers import ORDER
    from illusion.benchmarks.suites import FULL, QUICK
    from illusion.errors import ScenarioError

    cfg = QUICK if args.quick else FULL
    changes: dict[str, Any] = {}
    for arg, key in (
        ("rounds", "rounds"),
        ("repeats", "closed_loop_repeats"),
        ("horizons", "horizons"),
        ("runs", "runs"),
        ("seed", "seed"),
        ("solvers", "solvers"),
    ):
        value = getattr(args, arg, None)
        if value is not None:
            changes[key] = value
    unknown = [s for s in changes.get("solvers", ()) if s not in ORDER]
    if unknown:
        raise ScenarioError("--solvers", f"unknown solver {unknown[0]!r}; expected {ORDER}")
    bad = [s for s in args.skip if s not in PARTS]
    if bad:
        raise ScenarioError("--skip", f"unknown part {bad[0]!r}; expected {PARTS}")
    cfg = replace(cfg, **changes)
    _check_sizes(cfg)
    return cfg


def _log(message: str) -> None:
    print(f"[bench {time.strftime('%H:%M:%S')}] {message}", file=sys.stderr, flush=True)


def run_bench(cfg, skip: tuple[str, ...] = (), log=_log) -> dict[str, Any]:
    """All the measurements of ``cfg`` (less ``skip``), as bench.json's dictionary."""
    from illusion.benchmarks import suites
    from illusion.benchmarks.peers import ORDER, PEER_TIMER, PEER_TOL, describe, ours_info
    from illusion.benchmarks.timing import (
        blas_libraries,
        load_average,
        machine_info,
        single_threaded_blas,
    )

    started = time.perf_counter()
    load_before = load_average()
    threads = single_threaded_blas()
    ours = ours_info()
    if ours.stand_in:
        log(f"ours is a STAND-IN ({ours.implementation}): {ours.note}")
    result: dict[str, Any] = {
        "schema": SCHEMA,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "command": " ".join(["illusion", *sys.argv[1:]]) if sys.argv else None,
        "config": cfg.to_json(),
        "ours": ours.to_json(),
        "method": {
            "clock": "time.perf_counter_ns around one call",
            "gc": "collected before, disabled during every timing loop",
            "interleaving": "by round: in each round every solver solves all the states in "
            "closed-loop order (its own warm start and caches, as online), solvers in an "
            "order rotated from round to round; one untimed warm-up pass first",
            "peer_timer_includes": PEER_TIMER,
            "peer_tolerance": PEER_TOL,
            "accuracy": "max |U - U_ref| over all stages and all N + 1 actions of the "
            "sequence (max_abs_diff) and over the first action u_k only; U_ref is the "
            "KKT-certified cvxopt optimum (see each part's reference)",
            "accuracy_tol": suites.ACCURACY_TOL,
            "ratio": "peer time / ours time (> 1: ours is faster)",
        },
        "solvers": {
            name: describe(name, ours) for name in ORDER if name in cfg.solvers or name == "ours"
        },
    }
    loads: dict[str, Any] = {}
    try:
        for part in PARTS:
            if part in skip:
                continue
            before = load_average()
            result[part] = getattr(suites, part)(cfg, ours, log)
            loads[part] = {"before": before, "after": load_average()}
        threads.libraries = blas_libraries()
    finally:
        threads.restore()
    result["machine"] = machine_info(PACKAGES)
    result["machine"]["load_average_before"] = load_before
    result["load_average"] = loads
    result["threads"] = threads.to_json()
    result["ratios"] = ratios(result)
    result["targets"] = targets(result)
    result["elapsed_s"] = round(time.perf_counter() - started, 1)
    return result


def ratios(result: dict[str, Any]) -> dict[str, Any]:
    """``{"per_solve": {scenario: {peer: ratio}}, "closed_loop": {...}}`` (peer / ours)."""
    out: dict[str, Any] = {}
    for part in ("per_solve", "closed_loop"):
        if part in result:
            out[part] = {
                sc: {name: e["ratio"] for name, e in block["solvers"].items() if name != "ours"}
                for sc, block in result[part].items()
            }
    return out


def targets(result: dict[str, Any]) -> dict[str, Any]:
    """The issue's targets beside the measured values (recorded, never asserted)."""
    out: dict[str, Any] = {}
    for sc, block in result.get("per_solve", {}).items():
        s = block["solvers"]
        ours = s.get("ours")
        cvx, daqp = s.get("cvxopt", {}).get("ratio"), s.get("daqp", {}).get("ratio")
        out[sc] = {
            "ratio_vs_cvxopt": cvx,
            "at_least_40x_cvxopt": None if cvx is None else cvx >= 40,
            "ratio_vs_daqp": daqp,
            "no_slower_than_daqp": None if daqp is None else daqp >= 1.0,
            "ours_max_abs_diff": None if ours is None else ours["max_abs_diff"],
            "ours_within_1e-6": None if ours is None else ours["correct"],
        }
    if "horizon_scaling" in result:
        hs = result["horizon_scaling"]
        e = hs["ours_exponent"]
        out["horizon_scaling"] = {
            "ours_exponent": e,
            "fit_range": hs["fit_range"],
            "at_most_linear": None if e is None else e <= 1.0,
        }
    return out


# -- the printed table -----------------------------------------------------------------------


def _f(value: Any, digits: int = 1) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "NO"
    if isinstance(value, float):
        if value != 0 and (abs(value) < 10**-digits or abs(value) >= 1e6):
            return f"{value:.1e}"
        return f"{value:.{digits}f}"
    return str(value)


def _rows(header: list[str], rows: list[list[str]]) -> str:
    widths = [
        max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(header)
    ]

    def fmt(cells: list[str]) -> str:
        pairs = enumerate(zip(cells, widths, strict=True))
        return "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in pairs)

    lines = [fmt(header), fmt(["-" * w for w in widths])]
    lines += [fmt(r) for r in rows]
    return "\n".join(lines)


def table(result: dict[str, Any]) -> str:
    """The readable summary of a bench.json dictionary."""
    m = result.get("machine", {})
    t = result.get("threads", {})
    ours = result["ours"]
    lines = [
        f"illusion bench ({'quick' if result['config']['quick'] else 'full'}) on {m.get('cpu')}, "
        f"{m.get('usable_cores')} cores, Python {m.get('python')}, numpy {m.get('numpy')}; "
        f"BLAS threads 1 (OPENBLAS_CORETYPE={t.get('left_as_found', {}).get('OPENBLAS_CORETYPE')})",
        f"ours = {ours['implementation']}"
        + (f"  [STAND-IN: {ours['note']}]" if ours["stand_in"] else ""),
        "ratio = peer time / ours time (> 1: ours faster); diff = max |U - U_ref| over all "
        "stages (reference: KKT-certified cvxopt optimum)",
    ]
    for sc, block in result.get("per_solve", {}).items():
        lines += [
            "",
            f"Per solve: {sc} (N = {block['horizon']}, {block['decision_variables']} "
            f"variables, {block['constraints']} constraints, {block['stages']} stages x "
            f"{result['config']['rounds']} rounds), microseconds",
        ]
        rows = [
            [
                name,
                _f(e["median_us"]),
                _f(e["min_us"]),
                _f(e["p10_us"]),
                _f(e["p90_us"]),
                _f(e["max_us"]),
                _f(e["ratio"], 2),
                f"{e['max_abs_diff']:.1e}",
                _f(e["correct"]),
            ]
            for name, e in block["solvers"].items()
        ]
        lines.append(
            _rows(["solver", "median", "min", "p10", "p90", "max", "ratio", "diff", "<=1e-6"], rows)
        )
        for name, why in block["excluded"].items():
            lines.append(f"  excluded {name}: {why}")
    for sc, block in result.get("closed_loop", {}).items():
        lines += [
            "",
            f"Closed loop: {sc} (whole simulate(), "
            f"{result['config']['closed_loop_repeats']} runs each), milliseconds",
        ]
        rows = [
            [
                name,
                e["solver"],
                _f(e["median_ms"], 2),
                _f(e["min_ms"], 2),
                _f(e["max_ms"], 2),
                _f(e["ratio"], 2),
                str(e["stages"]),
                _f(e["terminated"]),
                _f(e["max_abs_action_diff"]),
            ]
            for name, e in block["solvers"].items()
        ]
        lines.append(
            _rows(
                [
                    "entry",
                    "solver",
                    "median",
                    "min",
                    "max",
                    "ratio",
                    "stages",
                    "term.",
                    "action diff",
                ],
                rows,
            )
        )
        for name, why in block["excluded"].items():
            lines.append(f"  excluded {name}: {why}")
    hs = result.get("horizon_scaling")
    if hs:
        lines += [
            "",
            f"Horizon scaling: {hs['scenario']}, median of one solve over the "
            "closed-loop stages, microseconds (* = diff > 1e-6, ! = failed)",
        ]
        header = [
            "solver",
            *[f"N={n}" for n in hs["horizons"]],
            f"exp {hs['fit_range'][0]}-{hs['fit_range'][1]}",
        ]
        rows = []
        for name, s in hs["solvers"].items():
            cells = [name]
            for med, ok in zip(s["median_us"], s["correct"], strict=True):
                cells.append("!" if med is None else _f(med) + ("" if ok else "*"))
            cells.append(_f(s["exponent"], 2))
            rows.append(cells)
        lines.append(_rows(header, rows))
    tp = result.get("throughput")
    tp_load = result.get("load_average", {}).get("throughput", {})
    if tp:
        lines += [
            "",
            f"Throughput: {tp['runs']} closed loops of {tp['scenario']} from random starts in "
            f"{tp['start_box']} (seed {tp['seed']}), solver {tp['solver']}",
            _rows(
                ["cores", "seconds", "cases/s"],
                [
                    ["1", _f(tp["one_core"]["seconds"], 2), _f(tp["one_core"]["cases_per_s"])],
                    [
                        str(tp["two_cores"]["workers"]),
                        _f(tp["two_cores"]["seconds"], 2),
                        _f(tp["two_cores"]["cases_per_s"]),
                    ],
                ],
            ),
            f"speed-up {tp['speedup']:.2f}, same results on both: {_f(tp['same_results'])}, "
            f"outcomes {tp['outcomes']}",
            f"load average (1, 5, 15 min) before / after: {_f(tp_load.get('before'))} / "
            f"{_f(tp_load.get('after'))} (other work on the machine skews these numbers)",
        ]
    tg = result.get("targets", {})
    if tg:
        lines += ["", "Issue targets (recorded, not asserted):"]
        for sc in result.get("per_solve", {}):
            g = tg[sc]
            lines.append(
                f"  {sc}: vs cvxopt {_f(g['ratio_vs_cvxopt'])}x (>= 40: "
                f"{_f(g['at_least_40x_cvxopt'])}), vs daqp {_f(g['ratio_vs_daqp'], 2)}x "
                f"(>= 1: {_f(g['no_slower_than_daqp'])}), ours diff "
                f"{_f(g['ours_max_abs_diff'])} (<= 1e-6: {_f(g['ours_within_1e-6'])})"
            )
        if "horizon_scaling" in tg:
            g = tg["horizon_scaling"]
            lines.append(
                f"  per-solve exponent of ours over N = {g['fit_range'][0]}.."
                f"{g['fit_range'][1]}: {_f(g['ours_exponent'], 2)} (<= 1: "
                f"{_f(g['at_most_linear'])})"
            )
    lines.append(f"\nelapsed {result['elapsed_s']} s")
    return "\n".join(lines)


def handler(args: argparse.Namespace) -> int:
    """Run the benchmark, write ``OUT/bench.json``, print the table."""
    from illusion.io import write_json

    cfg = _config(args)
    result = run_bench(cfg, tuple(args.skip))
    out = Path(args.out) / "bench.json"
    write_json(out, result)
    print(table(result))
    print(f"\nwrote {out}")
    return 0
