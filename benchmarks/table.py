"""The readable summary of a bench.json dictionary (printed after the benchmark ran)."""

from __future__ import annotations

from typing import Any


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
    lines = _header(result)
    for sc, block in result.get("per_solve", {}).items():
        lines += _per_solve(sc, block, result["config"]["rounds"])
    for sc, block in result.get("closed_loop", {}).items():
        lines += _closed_loop(sc, block, result["config"]["closed_loop_repeats"])
    for sc, block in result.get("obvious_loop", {}).items():
        lines += _obvious_loop(sc, block, result["config"].get("obvious_repeats"))
    if result.get("horizon_scaling"):
        lines += _horizon_scaling(result["horizon_scaling"])
    if result.get("throughput"):
        load = result.get("load_average", {}).get("throughput", {})
        lines += _throughput(result["throughput"], load)
    if result.get("sweep"):
        lines += _sweep(result["sweep"])
    if result.get("noisy_loop"):
        n = result["noisy_loop"]
        lines += [
            f"\nNoisy loop (Kalman receiver, chi-square detector): {n['stages']} stages in "
            f"{n['ours_s']} s ({n['ours_us_per_stage']} us per stage); the obvious numpy loop "
            f"{n['obvious_loop_s']} s; ratio {n['ratio']}"
        ]
    if result.get("targets"):
        lines += _targets(result["targets"], list(result.get("per_solve", {})))
    lines.append(f"\nelapsed {result['elapsed_s']} s")
    return "\n".join(lines)


def _header(result: dict[str, Any]) -> list[str]:
    m = result.get("machine", {})
    t = result.get("threads", {})
    ours = result["ours"]
    coretype = t.get("left_as_found", {}).get("OPENBLAS_CORETYPE")
    return [
        f"benchmarks ({'quick' if result['config']['quick'] else 'full'}) on {m.get('cpu')}, "
        f"{m.get('usable_cores')} cores, Python {m.get('python')}, numpy {m.get('numpy')}; "
        f"BLAS threads 1 (OPENBLAS_CORETYPE={coretype})",
        f"ours = {ours['implementation']}",
        "ratio = peer time / ours time (> 1: ours faster); diff = max |U - U_ref| over all "
        "stages (reference: KKT-certified cvxopt optimum)",
    ]


def _excluded(block: dict[str, Any]) -> list[str]:
    return [f"  excluded {name}: {why}" for name, why in block["excluded"].items()]


def _per_solve(sc: str, block: dict[str, Any], rounds: int) -> list[str]:
    header = ["solver", "median", "min", "p10", "p90", "max", "ratio", "diff", "<=1e-6"]
    rows = [
        [
            name,
            *(_f(e[k]) for k in ("median_us", "min_us", "p10_us", "p90_us", "max_us")),
            _f(e["ratio"], 2),
            f"{e['max_abs_diff']:.1e}",
            _f(e["correct"]),
        ]
        for name, e in block["solvers"].items()
    ]
    title = (
        f"Per solve: {sc} (N = {block['horizon']}, {block['decision_variables']} "
        f"variables, {block['constraints']} constraints, {block['stages']} stages x "
        f"{rounds} rounds), microseconds"
    )
    return ["", title, _rows(header, rows), *_excluded(block)]


def _closed_loop(sc: str, block: dict[str, Any], repeats: int) -> list[str]:
    header = ["entry", "solver", "median", "min", "max", "ratio", "stages", "term.", "action diff"]
    rows = [
        [
            name,
            e["solver"],
            *(_f(e[k], 2) for k in ("median_ms", "min_ms", "max_ms", "ratio")),
            str(e["stages"]),
            _f(e["terminated"]),
            _f(e["max_abs_action_diff"]),
        ]
        for name, e in block["solvers"].items()
    ]
    title = f"Closed loop: {sc} (whole simulate(), {repeats} runs each), milliseconds"
    return ["", title, _rows(header, rows), *_excluded(block)]


def _obvious_loop(sc: str, block: dict[str, Any], repeats: int | None) -> list[str]:
    header = ["loop", "median", "min", "max", "us/stage", "ratio", "stages", "outcome", "diff"]
    rows = [
        [
            name,
            *(_f(e[k], 2) for k in ("median_ms", "min_ms", "max_ms", "us_per_stage", "ratio")),
            str(e["stages"]),
            e["outcome"],
            _f(e["diff"]),
        ]
        for name, e in block["loops"].items()
    ]
    title = (
        f"Closed loop against the obvious loops: {sc} ({repeats} runs each, interleaved; "
        "ratio = loop / ours; diff = max |u^p - ours|), milliseconds"
    )
    return ["", title, _rows(header, rows), *_excluded(block)]


def _sweep(sw: dict[str, Any]) -> list[str]:
    if "error" in sw:
        return ["", f"Sweep: {sw['error']}"]
    header = ["run", "cases", "seconds", "cases/s", "peak MiB", "ratio", "exit"]
    rows = [
        [
            key,
            str(e["cases"]),
            _f(e["seconds"], 2),
            _f(e["cases_per_s"]),
            _f(e["peak_rss_mib"]),
            _f(sw["ratio"].get(key), 2),
            str(e["returncode"]),
        ]
        for key, e in sw["commands"].items()
    ]
    ob = sw["obvious_serial"]
    rows.append(
        [
            "obvious DAQP, serial",
            str(ob["cases"]),
            _f(ob["seconds"], 2),
            _f(ob["cases_per_s"]),
            "-",
            "1.00",
            "-",
        ]
    )
    mem = sw["memory"]
    return [
        "",
        f"Sweep: `illusion sweep` of {sw['cases']} random starts of {sw['scenario']} in "
        f"{sw['start_box']} (seed {sw['seed']}) on {sw['workers']} workers, whole command; "
        "ratio = obvious serial seconds / command seconds",
        _rows(header, rows),
        f"stage counts and outcomes against the obvious loop: {sw['mismatches']} mismatches; "
        f"same rows with and without figures: {_f(sw['same_rows_with_and_without_figures'])}; "
        f"outcomes {sw['outcomes']}; peak memory large / small "
        f"{_f(mem['ratio_large_to_small'], 2)}",
    ]


def _horizon_scaling(hs: dict[str, Any]) -> list[str]:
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
    title = (
        f"Horizon scaling: {hs['scenario']}, median of one solve over the "
        "closed-loop stages, microseconds (* = diff > 1e-6, ! = failed)"
    )
    return ["", title, _rows(header, rows)]


def _throughput(tp: dict[str, Any], load: dict[str, Any]) -> list[str]:
    one, two = tp["one_core"], tp["two_cores"]
    rows = [
        ["1", _f(one["seconds"], 2), _f(one["cases_per_s"])],
        [str(two["workers"]), _f(two["seconds"], 2), _f(two["cases_per_s"])],
    ]
    return [
        "",
        f"Throughput: {tp['runs']} closed loops of {tp['scenario']} from random starts in "
        f"{tp['start_box']} (seed {tp['seed']}), solver {tp['solver']}",
        _rows(["cores", "seconds", "cases/s"], rows),
        f"speed-up {tp['speedup']:.2f}, same results on both: {_f(tp['same_results'])}, "
        f"outcomes {tp['outcomes']}",
        f"load average (1, 5, 15 min) before / after: {_f(load.get('before'))} / "
        f"{_f(load.get('after'))} (other work on the machine skews these numbers)",
    ]


def _targets(tg: dict[str, Any], scenarios: list[str]) -> list[str]:
    lines = ["", "Issue targets (recorded, not asserted):"]
    for sc in scenarios:
        g = tg[sc]
        lines.append(
            f"  {sc}: vs cvxopt {_f(g['ratio_vs_cvxopt'])}x (>= 40: "
            f"{_f(g['at_least_40x_cvxopt'])}), vs daqp {_f(g['ratio_vs_daqp'], 2)}x "
            f"(>= 1: {_f(g['no_slower_than_daqp'])}), ours diff "
            f"{_f(g['ours_max_abs_diff'])} (<= 1e-6: {_f(g['ours_within_1e-6'])})"
        )
    for sc, g in tg.get("obvious_loop", {}).items():
        lines.append(
            f"  closed loop {sc}: vs the obvious DAQP loop {_f(g['ratio_vs_obvious_daqp'], 2)}x "
            f"(>= 3: {_f(g['at_least_3x_obvious_daqp'])}), vs the obvious cvxopt loop "
            f"{_f(g['ratio_vs_obvious_cvxopt'])}x (>= 50: {_f(g['at_least_50x_obvious_cvxopt'])})"
            f", same runs: {_f(g['same_runs'])}"
        )
    if "sweep" in tg:
        g = tg["sweep"]
        lines.append(
            "  sweep command vs the obvious DAQP loop serially: "
            f"{_f(g['ratio_vs_obvious_serial'], 2)}x"
            f" (>= 10: {_f(g['at_least_10x'])}; without figures "
            f"{_f(g['ratio_vs_obvious_serial_no_plots'], 2)}x), peak memory large / small "
            f"{_f(g['peak_rss_ratio_large_to_small'], 2)} (flat: {_f(g['memory_flat'])}), "
            f"{g['mismatches']} stage-count mismatches"
        )
    if "horizon_scaling" in tg:
        g = tg["horizon_scaling"]
        lines.append(
            f"  per-solve exponent of ours over N = {g['fit_range'][0]}.."
            f"{g['fit_range'][1]}: {_f(g['ours_exponent'], 2)} (<= 1: "
            f"{_f(g['at_most_linear'])})"
        )
    return lines
