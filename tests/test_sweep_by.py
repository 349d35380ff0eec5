"""The per-condition table of a real sweep, recounted: ``scenarios/sweeps/sight.toml``.

The sweep (noise-sight over the producer's sight sigma, 6 values x 20 seeds, 120 runs) is run
once with ``illusion sweep --workers 2``; its results.csv is then recounted here with the csv
module, numpy's percentiles and scipy's exact binomial interval, and compared with by.csv,
``summary.json["by"]``, the printed table, ``illusion summary`` and rates.png.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import shutil

import numpy as np
import pytest
from scipy.stats import binomtest

from illusion.cli.app import main
from tests.conftest import SCENARIOS

SIGHT = SCENARIOS / "sweeps" / "sight.toml"
SIGMA = "producer.observation.sigma"
DETECTOR = "chi-square"
BINDING = [
    "field",
    "value",
    "cases",
    "terminated",
    "success",
    "success_lo",
    "success_hi",
    "producer_goal_error_median",
    "producer_goal_error_q1",
    "producer_goal_error_q3",
    *(
        f"detectors.{DETECTOR}.{k}"
        for k in ("alarm_rate", "alarm_rate_lo", "alarm_rate_hi", "runs_alarmed")
    ),
]


@pytest.fixture(scope="module")
def sight(tmp_path_factory):
    """The sight sweep's folder and what ``illusion sweep`` printed: run once for the
    session's workers (pytest-xdist's shared temporary root, under a lock), the others
    reading what it wrote."""
    import fcntl

    root = tmp_path_factory.getbasetemp().parent
    out, log = root / "sight-sweep", root / "sight-sweep.out"
    with open(root / "sight-sweep.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not log.exists():
            printed = io.StringIO()
            with contextlib.redirect_stdout(printed):
                argv = ["sweep", str(SIGHT), "--out", str(out), "--workers", "2", "--quiet"]
                assert main(argv) == 0
            log.write_text(printed.getvalue(), encoding="utf-8")
    return out, log.read_text(encoding="utf-8")


def read_csv(path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def expected_row(rows: list[dict[str, str]]) -> dict[str, float]:
    """The table's numbers of ``rows`` of results.csv, recounted (every case of sight ran)."""
    n = len(rows)
    won = [
        r
        for r in rows
        if r["terminated"] == r["all_plausible"] == "true" and r["producer_goal_reached"] == "true"
    ]
    quiet = [r for r in won if r[f"detectors.{DETECTOR}.alarms"] == "0"]
    errors = np.array([float(r["producer_goal_error"]) for r in rows])
    alarms = sum(int(r[f"detectors.{DETECTOR}.alarms"]) for r in rows)
    stages = sum(int(r["stages"]) for r in rows)  # every stage tested (test below)
    out = {
        "cases": n,
        "terminated": sum(r["terminated"] == "true" for r in rows),
        "success": len(won) / n,
        "producer_goal_error_median": float(np.percentile(errors, 50)),
        "producer_goal_error_q1": float(np.percentile(errors, 25)),
        "producer_goal_error_q3": float(np.percentile(errors, 75)),
        f"detectors.{DETECTOR}.alarm_rate": alarms / stages,
        f"detectors.{DETECTOR}.runs_alarmed": sum(
            r[f"detectors.{DETECTOR}.alarms"] != "0" for r in rows
        )
        / n,
        "success_unalarmed": len(quiet) / n,
    }
    for key, k, total in (
        ("success", len(won), n),
        ("success_unalarmed", len(quiet), n),
        (f"detectors.{DETECTOR}.alarm_rate", alarms, stages),
    ):
        ci = binomtest(k, total).proportion_ci(0.95, method="exact")
        out[key + "_lo"], out[key + "_hi"] = ci.low, ci.high
    return out


def groups(results: list[dict[str, str]]) -> dict[tuple[str, float | None], list[dict[str, str]]]:
    """``{(field, sigma or None): rows}``: every case, and the cases of each sigma."""
    out: dict = {("all", None): results}
    for r in results:
        out.setdefault((SIGMA, float(r[SIGMA])), []).append(r)
    return out


def test_the_sight_table_recounts_from_results_csv(sight):
    """by.csv and summary.json["by"]: one row of every case and one per sigma (run.seed
    pooled, never a row), the binding columns first, each number as recounted here."""
    out, _ = sight
    results = read_csv(out / "results.csv")
    assert len(results) == 120
    by = read_csv(out / "by.csv")
    with open(out / "by.csv", encoding="utf-8") as handle:
        header = next(csv.reader(handle))
    assert header[: len(BINDING)] == BINDING
    assert {"success_unalarmed", "success_unalarmed_lo", "success_unalarmed_hi"} <= set(header)
    summary = json.loads((out / "summary.json").read_text())
    assert [r["field"] for r in by] == ["all"] + [SIGMA] * 6
    assert [r["field"] for r in summary["by"]] == ["all"] + [SIGMA] * 6
    want = groups(results)
    assert len(want) == 7
    for line, doc in zip(by, summary["by"], strict=True):
        key = (line["field"], None if line["field"] == "all" else float(line["value"]))
        expected = expected_row(want[key])
        assert expected["cases"] == 20 or key[0] == "all"
        for name, value in expected.items():
            # scipy's interval is a root found to 2e-12 (brentq's xtol); ours is closed form
            tol = 1e-11 if name.endswith(("_lo", "_hi")) else 1e-15
            assert float(line[name]) == pytest.approx(value, rel=1e-12, abs=tol), name
            assert doc[name] == pytest.approx(value, rel=1e-12, abs=tol), name
            assert float(line[name]) == doc[name]  # the same numbers, exactly


def test_a_runs_stages_tested_are_its_stages(sight):
    """The pooled rate's denominator: recomputed by running some of the cases again
    (every alarmed one of the first sigma, and two without an alarm), the chi-square test
    has a statistic at each of a run's stages, and its alarms are the row's."""
    from illusion import scenario_from_dict
    from illusion.loop import simulate
    from illusion.sweeps.command import load_sweep

    out, _ = sight
    sweep = load_sweep(SIGHT)
    results = read_csv(out / "results.csv")
    first = [r for r in results if float(r[SIGMA]) == 0.1]
    alarmed = [r for r in first if r[f"detectors.{DETECTOR}.alarms"] != "0"]
    quiet = [r for r in first if r[f"detectors.{DETECTOR}.alarms"] == "0"][:2]
    assert alarmed and quiet
    for row in alarmed + quiet:
        run = simulate(scenario_from_dict(sweep.scenario_dict(int(row["case"]))))
        statistics = np.asarray(run.statistics[DETECTOR])
        assert int(np.isfinite(statistics).sum()) == int(row["stages"]) == run.stages
        assert run.detectors[DETECTOR]["alarms"] == int(row[f"detectors.{DETECTOR}.alarms"])


def table_lines(text: str) -> list[str]:
    """The table as printed: from its heading to the first empty line after its last block."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("per condition"))
    end = next(i for i, line in enumerate(lines) if line.startswith("map.png not drawn"))
    return [line for line in lines[start:end] if line.strip()]


def test_the_table_is_printed_at_the_end_and_summary_reprints_it(sight, capsys):
    """``illusion sweep`` prints the table (each sigma's success as recounted, to 2
    decimals); ``illusion summary DIR`` prints the same lines; ``--by`` one field's rows;
    an unknown field or folder is exit 2 with one line naming what there is."""
    out, printed = sight
    lines = table_lines(printed)
    results = read_csv(out / "results.csv")
    for (field, sigma), rows in groups(results).items():
        if field == "all":
            continue
        row = expected_row(rows)
        text = f"{sigma:g}"
        (line,) = [x for x in lines[:9] if x.split()[:2] == [SIGMA, text]]
        assert f"{row['success']:.2f} [{row['success_lo']:.2f}, {row['success_hi']:.2f}]" in line
    assert "map.png not drawn: receiver.start does not vary" in printed
    assert main(["summary", str(out)]) == 0
    again = capsys.readouterr().out
    assert again.splitlines()[0] == "sight: 120 of 120 cases in results.csv (complete; 0 failed)"
    assert [x for x in again.splitlines()[1:] if x.strip()] == lines
    assert main(["summary", str(out), "--by", SIGMA]) == 0
    only = capsys.readouterr().out.splitlines()
    blocks = sum(x.startswith("field ") for x in only)  # as wide as the terminal allows
    assert blocks >= 1 and sum(x.startswith(SIGMA) for x in only) == 6 * blocks
    assert not any(x.startswith("all ") for x in only)
    assert main(["summary", str(out), "--by", "run.seed"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f'error: --by: no field "run.seed" in this folder\'s table; its fields: "all", "{SIGMA}"'
    ]
    assert main(["summary", str(out / "nothing")]) == 2
    assert capsys.readouterr().err.strip().endswith("nothing: no such folder")


def test_summary_of_a_partial_folder_counts_the_rows_there(sight, tmp_path, capsys):
    """A folder whose sweep is still appending (50 complete rows and a torn 51st): the
    table of those 50, recounted."""
    out, _ = sight
    part = tmp_path / "part"
    part.mkdir()
    shutil.copy(out / "sweep.json", part / "sweep.json")
    text = (out / "results.csv").read_text(encoding="utf-8").splitlines(keepends=True)
    torn = text[51][: len(text[51]) // 2]
    (part / "results.csv").write_text("".join(text[:51]) + torn, encoding="utf-8")
    assert main(["summary", str(part), "--by", "all"]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert (
        printed[0]
        == "sight: 50 of 120 cases in results.csv (partial: still running, or stopped; 0 failed)"
    )
    kept = read_csv(out / "results.csv")[:50]
    row = expected_row(kept)
    line = next(x for x in printed if x.startswith("all "))  # the first block's
    assert line.split()[2] == "50"
    assert f"{row['success']:.2f} [{row['success_lo']:.2f}, {row['success_hi']:.2f}]" in line


def test_rates_draws_the_pooled_alarm_rate_and_fields_leaves_out_the_seed(sight):
    """rates.png's alarm panel: per sigma the pooled rate (alarms / stages, recounted), its
    axis saying so; fields.png has one panel, sigma, and none for run.seed."""
    from illusion.sweeps.command import load_sweep
    from illusion.sweeps.plots import figure_fields, figure_rates, numeric_columns
    from illusion.sweeps.summary import load_results

    out, _ = sight
    sweep = load_sweep(SIGHT)
    results = load_results(out / "results.csv", numeric_columns(sweep))
    rates = figure_rates(results, sweep)
    alarm_axes = rates.axes[1]
    assert "pooled" in alarm_axes.get_ylabel() and "Clopper-Pearson" in alarm_axes.get_ylabel()
    drawn = alarm_axes.lines[0].get_ydata()
    rows = groups(read_csv(out / "results.csv"))
    sigmas = [0.1, 0.3, 1.0, 3.0, 10.0, 30.0]
    want = [expected_row(rows[(SIGMA, s)])[f"detectors.{DETECTOR}.alarm_rate"] for s in sigmas]
    assert np.allclose(drawn, want, rtol=1e-12, atol=0)
    fields = figure_fields(results, sweep)
    labels = [ax.get_xlabel() for ax in fields.axes if ax.get_visible()]
    assert labels == [SIGMA]


def test_the_command_lines_default_bins_is_the_tables():
    """``illusion summary --bins`` defaults to the table's own default (named twice so that
    building the parser imports no numpy)."""
    from illusion.cli import summary
    from illusion.sweeps.conditions import DEFAULT_BINS

    assert summary.DEFAULT_BINS == DEFAULT_BINS


def test_random_fields_are_binned_at_their_quantiles():
    """Quantile bins recounted with numpy: 100 draws in 4 bins of 25, edges the quartiles,
    a constant draw in one bin, NaN in none."""
    from illusion.sweeps.conditions import quantile_bins

    values = np.random.default_rng(5).uniform(-3.0, 7.0, 100)
    values[[3, 9]] = [math.nan, math.inf]
    bins = quantile_bins(values, 4)
    finite = values[np.isfinite(values)]
    edges = np.quantile(finite, [0, 0.25, 0.5, 0.75, 1])
    assert [label for label, _ in bins] == [
        f"[{edges[j]:.6g}, {edges[j + 1]:.6g}{']' if j == 3 else ')'}" for j in range(4)
    ]
    counts = [int(mask.sum()) for _, mask in bins]
    assert sum(counts) == 98
    for j in range(len(bins)):
        inside = (finite >= edges[j]) & (
            (finite < edges[j + 1]) if j < 3 else (finite <= edges[j + 1])
        )
        assert counts[j] == int(inside.sum())
    assert not any(mask[[3, 9]].any() for _, mask in bins)
    ((label, mask),) = quantile_bins(np.full(7, 2.5), 4)
    assert label == "= 2.5" and mask.all()


def test_grid_points_and_random_bins_are_rows(tmp_path, capsys):
    """Two grid fields and a random start (the paper's LQR example, 2 x 2 points x 5 draws):
    a row per value of each grid field, per point (``field = "grid"``), per quantile bin of
    each start coordinate (``--bins 2``: halves at the median), each recounted from results.csv;
    the console names a point's fields by their last path part."""
    from tests.test_sweep import write_sweep

    spec = {
        "seed": 1,
        "grid": {"receiver.gain": [0.3, 0.5], "run.max_stages": [20, 1000]},
        "random": {"n": 5, "receiver.start": {"low": [0.0, 0.0], "high": [40.0, 40.0]}},
    }
    path = write_sweep(tmp_path / "spec", spec)
    out = tmp_path / "out"
    argv = ["sweep", str(path), "--out", str(out), "--workers", "1", "--quiet", "--bins", "2"]
    assert main(argv) == 0
    assert "gain=0.3|max_stages=20 " in capsys.readouterr().out
    results = read_csv(out / "results.csv")
    by = read_csv(out / "by.csv")
    points = [r for r in by if r["field"] == "grid"]
    assert [r["value"] for r in points] == [
        f"receiver.gain={g}|run.max_stages={m}" for g in ("0.3", "0.5") for m in ("20", "1000")
    ]
    for row in points:
        gain, stages = (part.split("=")[1] for part in row["value"].split("|"))
        mine = [
            r
            for r in results
            if float(r["receiver.gain"]) == float(gain) and int(r["run.max_stages"]) == int(stages)
        ]
        won = sum(
            r["terminated"] == r["all_plausible"] == r["producer_goal_reached"] == "true"
            for r in mine
        )
        assert (int(row["cases"]), float(row["success"])) == (5, won / 5)
    for column in ("receiver.start.0", "receiver.start.1"):
        values = np.array([float(r[column]) for r in results])
        low, median, high = np.quantile(values, [0, 0.5, 1])
        halves = [r for r in by if r["field"] == column]
        assert [r["value"] for r in halves] == [
            f"[{low:.6g}, {median:.6g})",
            f"[{median:.6g}, {high:.6g}]",
        ]
        assert [int(r["cases"]) for r in halves] == [
            int((values < median).sum()),
            int((values >= median).sum()),
        ]
    assert {r["field"] for r in by} == {
        "all",
        "receiver.gain",
        "run.max_stages",
        "grid",
        "receiver.start.0",
        "receiver.start.1",
    }
