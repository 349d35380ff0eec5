"""Speed benchmark of the MPC producer against its peers; writes bench.json into --out.

Run from the repository's root: ``python -m benchmarks --out out/bench`` (``make bench``).
Measures, in one process and interleaved (see :mod:`benchmarks`): one C-OPT solve at every
stage of ``paper-mpc`` and ``paper-mpc-motion-aware``; the whole closed loop, per back-end
and against the same loop written the obvious way around DAQP and cvxopt; one solve against
the horizon ``N``; the throughput of many closed loops on 1 and 2 cores; the whole
``illusion sweep`` command over random starts against the obvious loop run serially. Writes
``DIR/bench.json`` atomically and prints a table. It is a benchmark, not a test: it asserts
nothing about the numbers, it records them (and the issue's targets beside them).

Bad options exit 2 with one line (:class:`~illusion.errors.UsageError`, or the
:class:`~illusion.errors.InputError` of an output folder that cannot be written).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, NoReturn

from benchmarks import suites
from benchmarks.peers import ORDER, OURS, PEER_TIMER, PEER_TOL, describe
from benchmarks.suites import FULL, QUICK, Config, Log
from benchmarks.table import table
from benchmarks.timing import blas_libraries, load_average, machine_info, single_threaded_blas
from illusion.config.scenario import MAX_HORIZON, MAX_HORIZON_CONDENSED
from illusion.errors import IllusionError, InputError, UsageError, one_line
from illusion.io import check_output_folder, refuse_empty, write_json

#: How the command is started (in its messages and in bench.json's ``command``).
PROG = "python -m benchmarks"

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

#: The parts of the benchmark, in the order they run (``--skip`` leaves some out).
PARTS = (
    "per_solve",
    "closed_loop",
    "obvious_loop",
    "horizon_scaling",
    "throughput",
    "sweep",
    "noisy_loop",
)

#: Upper bounds of the sizes, refused up front (exit 2): each is far above the full run's
#: counts, and keeps the benchmark's memory and time bounded on a small machine.
MAX_ROUNDS = 1000
MAX_REPEATS = 1000
MAX_RUNS = 1_000_000
MAX_HORIZONS = 20  # values of --horizons
MAX_SWEEP_CASES = 1_000_000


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


def _names(text: str) -> tuple[str, ...]:
    return tuple(v.strip() for v in text.split(",") if v.strip())


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose refusals are a :class:`UsageError` (exit 2, one line)."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: {message} (see `{self.prog} --help`)")


def _both(field: str) -> str:
    """``default FULL; QUICK with --quick`` of a :class:`Config` field, for the help."""
    full, quick = getattr(FULL, field), getattr(QUICK, field)
    if isinstance(full, tuple):
        full, quick = ",".join(map(str, full)), ",".join(map(str, quick))
    else:
        full, quick = f"{full:,}", f"{quick:,}"
    return f"default {full}; {quick} with --quick"


def parser() -> argparse.ArgumentParser:
    """The command's options (those of the former ``illusion bench``)."""
    p = _Parser(prog=PROG, description=__doc__.splitlines()[0])
    p.add_argument("--out", default="out/bench", help="folder for bench.json (out/bench)")
    p.add_argument(
        "--quick",
        action="store_true",
        help="small counts (3 rounds, N up to 50, 200 runs) for tests and CI",
    )
    p.add_argument(
        "--rounds",
        type=_positive,
        help=f"per-solve rounds over all stages, at most {MAX_ROUNDS:,} ({_both('rounds')})",
    )
    p.add_argument(
        "--repeats",
        type=_positive,
        help=f"timed runs per back-end of a closed loop (closed_loop and obvious_loop), at "
        f"most {MAX_REPEATS:,} "
        f"({_both('closed_loop_repeats')})",
    )
    p.add_argument(
        "--horizons",
        type=_int_list,
        help=f"N of the horizon scaling, each 1..200, at most {MAX_HORIZONS} values "
        f"({_both('horizons')})",
    )
    p.add_argument(
        "--runs",
        type=_positive,
        help=f"closed loops of the throughput benchmark, at most {MAX_RUNS:,} ({_both('runs')})",
    )
    p.add_argument(
        "--sweep-cases",
        type=_positive,
        help=f"random starts of the sweep benchmark, at most {MAX_SWEEP_CASES:,} "
        f"({_both('sweep_cases')}); its memory check runs a quarter of them",
    )
    p.add_argument("--seed", type=int, help="seed of the throughput starts (0)")
    p.add_argument(
        "--solvers", type=_names, help=f"solvers to time (ours always): {','.join(ORDER)}"
    )
    p.add_argument("--skip", type=_names, default=(), help=f"parts to leave out: {','.join(PARTS)}")
    return p


def _check_sizes(cfg: Config) -> None:
    """Refuse sizes the machine cannot do (:class:`UsageError`), before anything runs.

    ``--horizons``: every ``N`` at most the scenario's ``MAX_HORIZON_CONDENSED`` (200): the
    horizon scaling times the peers and the cvxopt reference on the condensed QP, whose
    bound that is (ours alone would go to ``MAX_HORIZON``).
    """
    for option, value, bound in (
        ("--rounds", cfg.rounds, MAX_ROUNDS),
        ("--repeats", cfg.closed_loop_repeats, MAX_REPEATS),
        ("--runs", cfg.runs, MAX_RUNS),
        ("--sweep-cases", cfg.sweep_cases, MAX_SWEEP_CASES),
    ):
        if value > bound:
            raise UsageError(f"must be at most {bound:,}, got {value:,}", option)
    if len(cfg.horizons) > MAX_HORIZONS:
        raise UsageError(f"at most {MAX_HORIZONS} values, got {len(cfg.horizons):,}", "--horizons")
    for N in cfg.horizons:
        if N < 1:
            raise UsageError(f"each N must be at least 1, got {N}", "--horizons")
        if N > MAX_HORIZON_CONDENSED:
            raise UsageError(
                f"each N must be at most {MAX_HORIZON_CONDENSED} (the condensed peers' and the "
                f"cvxopt reference's bound; ours alone goes to {MAX_HORIZON}), got {N:,}",
                "--horizons",
            )


def config(args: argparse.Namespace) -> Config:
    """The :class:`Config` the options ask for, checked (:class:`UsageError` otherwise)."""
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
    if getattr(args, "repeats", None) is not None:  # both closed-loop parts
        changes["obvious_repeats"] = args.repeats
    if getattr(args, "sweep_cases", None) is not None:
        changes["sweep_cases"] = args.sweep_cases
        changes["sweep_small_cases"] = max(1, args.sweep_cases // 4)
    unknown = [s for s in changes.get("solvers", ()) if s not in ORDER]
    if unknown:
        raise UsageError(f"unknown solver {unknown[0]!r}; expected {ORDER}", "--solvers")
    bad = [s for s in args.skip if s not in PARTS]
    if bad:
        raise UsageError(f"unknown part {bad[0]!r}; expected {PARTS}", "--skip")
    cfg = replace(cfg, **changes)
    _check_sizes(cfg)
    return cfg


def _log(message: str) -> None:
    print(f"[bench {time.strftime('%H:%M:%S')}] {message}", file=sys.stderr, flush=True)


def run_bench(cfg: Config, skip: tuple[str, ...] = (), log: Log = _log) -> dict[str, Any]:
    """All the measurements of ``cfg`` (less ``skip``), as bench.json's dictionary."""
    started = time.perf_counter()
    load_before = load_average()
    threads = single_threaded_blas()
    result = _preamble(cfg)
    loads: dict[str, Any] = {}
    try:
        for part in PARTS:
            if part in skip:
                continue
            before = load_average()
            result[part] = getattr(suites, part)(cfg, log)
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


def _preamble(cfg: Config) -> dict[str, Any]:
    """bench.json's description of the run: format, command, configuration, method, solvers."""
    return {
        "schema": SCHEMA,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "command": " ".join([PROG, *sys.argv[1:]]) if sys.argv else None,
        "config": cfg.to_json(),
        "ours": dict(OURS),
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
            name: describe(name) for name in ORDER if name in cfg.solvers or name == "ours"
        },
    }


def ratios(result: dict[str, Any]) -> dict[str, Any]:
    """``{"per_solve": {scenario: {peer: ratio}}, "closed_loop": {...}, "obvious_loop":
    {...}, "sweep": {command: ratio}}`` (peer / ours; the sweep: obvious serial / command)."""
    out: dict[str, Any] = {}
    for part, key in (
        ("per_solve", "solvers"),
        ("closed_loop", "solvers"),
        ("obvious_loop", "loops"),
    ):
        if part in result:
            out[part] = {
                sc: {name: e["ratio"] for name, e in block[key].items() if name != "ours"}
                for sc, block in result[part].items()
            }
    if "sweep" in result and "ratio" in result["sweep"]:
        out["sweep"] = dict(result["sweep"]["ratio"])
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
    for sc, block in result.get("obvious_loop", {}).items():
        loops = block["loops"]
        daqp = loops.get("obvious-daqp", {})
        cvx = loops.get("obvious-cvxopt", {})
        out.setdefault("obvious_loop", {})[sc] = {
            "ratio_vs_obvious_daqp": daqp.get("ratio"),
            "at_least_3x_obvious_daqp": None if daqp.get("ratio") is None else daqp["ratio"] >= 3,
            "ratio_vs_obvious_cvxopt": cvx.get("ratio"),
            "at_least_50x_obvious_cvxopt": None if cvx.get("ratio") is None else cvx["ratio"] >= 50,
            "same_runs": all(e.get("same_run") for e in loops.values()),
        }
    if "sweep" in result and "ratio" in result["sweep"]:
        sw = result["sweep"]
        r = sw["ratio"].get("with_figures")
        mem = sw["memory"]["ratio_large_to_small"]
        out["sweep"] = {
            "ratio_vs_obvious_serial": r,
            "ratio_vs_obvious_serial_no_plots": sw["ratio"].get("no_plots"),
            "at_least_10x": None if r is None else r >= 10,
            "peak_rss_ratio_large_to_small": mem,
            "memory_flat": None if mem is None else mem <= 1.2,
            "mismatches": sw["mismatches"],
        }
    if "horizon_scaling" in result:
        hs = result["horizon_scaling"]
        e = hs["ours_exponent"]
        out["horizon_scaling"] = {
            "ours_exponent": e,
            "fit_range": hs["fit_range"],
            "at_most_linear": None if e is None else e <= 1.0,
            "below_1.2": None if e is None else e < 1.2,
        }
    return out


def run(args: argparse.Namespace) -> int:
    """Check the options and the output folder, run the benchmark, write ``OUT/bench.json``,
    print the table."""
    refuse_empty(args.out)
    cfg = config(args)
    check_output_folder(args.out)  # before the benchmark runs
    result = run_bench(cfg, tuple(args.skip))
    out = Path(args.out) / "bench.json"
    write_json(out, result)
    print(table(result))
    print(f"\nwrote {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m benchmarks [options]``; returns the exit code.

    Bad options and an output folder that cannot be written: exit 2 and one line
    ``error: ...`` on stderr; a failure while running (a full disk, a numerical failure the
    benchmark does not record): exit 1 and one line; Ctrl-C: exit 130.
    """
    try:
        return run(parser().parse_args(argv))
    except (UsageError, InputError) as exc:
        print(f"error: {exc.line()}", file=sys.stderr)
        return 2
    except (IllusionError, OSError) as exc:
        print(f"error: {one_line(str(exc))}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
