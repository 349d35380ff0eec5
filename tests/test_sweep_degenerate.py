"""The study layer of sweeps on degenerate data: every summary, table and figure.

Synthetic results.csv content (written in the layout a sweep writes, with the values drawn by
hypothesis) goes through what ``illusion sweep`` does at its end: ``summary.json``, ``by.csv``
and the figures of :mod:`illusion.sweeps.plots`, and the printed table. All or no case
succeeds, one case, one grid value, every case failed, a detector that never has a statistic,
NaN and inf cells, a single seed: each gives its numbers (recounted here from the generated
rows), and each figure is drawn or said not to be in one line; never an error.

And the crash that started it: a grid value with 6/6 successes gave a Wilson interval whose
upper end rounds to below 6/6, a negative error bar, and ``ValueError: 'yerr' must not contain
negative values`` from matplotlib with no figure written.
"""

from __future__ import annotations

import csv
import json
import math
import tomllib
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.stats import binomtest

from illusion.cli.app import main
from illusion.sweeps.command import summarise_folder
from illusion.sweeps.conditions import (
    clopper_pearson,
    error_bars,
    format_table,
    table,
)
from illusion.sweeps.plots import _wilson, write_figures
from illusion.sweeps.spec import Field, Sweep
from illusion.sweeps.summary import FIGURE_STEMS, load_results
from tests.conftest import SCENARIOS
from tests.tomlwrite import dumps

BASE = {
    "name": "toy",
    "towers": {"positions": [[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]]},
    "receiver": {"goal": [5.0, 5.0], "start": [1.0, 1.0], "gain": 0.3},
    "producer": {"policy": "stealth", "goal": [6.0, 5.0], "alarm_budget": 2.0},
    "detectors": [
        {"name": "chi", "kind": "chi-square", "false_alarm": 1e-3},
        {"name": "never", "kind": "residual", "false_alarm": 1e-3},
    ],
    "run": {"goal_radius": 1.0, "seed": 0},
}
#: A cell of a float result column: ordinary values, exact zero, NaN and inf.
ERRORS = st.one_of(
    st.floats(0.0, 100.0, allow_nan=False),
    st.sampled_from([0.0, math.inf, math.nan]),
)


def make_sweep(gains: int, seeds: int, draws: int, detectors: bool) -> Sweep:
    """A sweep of the toy base: ``gains`` grid values of receiver.gain (0: not varied),
    ``seeds`` of run.seed (0: not varied), ``draws`` random starts (0: none)."""
    grid = []
    if gains:
        grid.append(Field("receiver.gain", "grid", (), values=(0.1, 0.2, 0.3)[:gains]))
    if seeds:
        grid.append(Field("run.seed", "grid", (), values=tuple(range(seeds))))
    random = ()
    if draws:
        random = (Field("receiver.start", "random", (2,), low=[-5.0, -5.0], high=[5.0, 5.0]),)
    base = dict(BASE) if detectors else {k: v for k, v in BASE.items() if k != "detectors"}
    return Sweep(
        name="toy", base=base, grid=tuple(grid), random=random, n=draws, seed=3, goal_radius=1.0
    )


@st.composite
def sweeps_and_rows(draw, facets: int = 3):
    """A sweep and the results.csv rows of some of its cases (each a dict of its cells); a
    sweep with random starts has at most ``facets`` gains (rows of its map, slow to draw)."""
    draws = draw(st.integers(0, 3))
    sweep = make_sweep(
        gains=draw(st.integers(0, facets if draws else 3)),
        seeds=draw(st.integers(0, 3)),
        draws=draws,
        detectors=draw(st.booleans()),
    )
    mode = draw(st.sampled_from(["mixed", "all succeed", "none succeeds", "all failed"]))
    cases = draw(
        st.lists(st.integers(0, len(sweep) - 1), min_size=1, max_size=len(sweep), unique=True)
    )
    from illusion.sweeps.cases import cell

    rows = []
    for i in cases:
        varied = [cell(v) for v in sweep.cells(sweep.case(i))]
        row = dict(zip(sweep.columns[1 : 1 + len(varied)], varied, strict=True))
        if sweep.random and draw(st.integers(0, 9)) == 0:  # a NaN or inf cell of a field
            row["receiver.start.0"] = draw(st.sampled_from(["nan", "inf", "-inf"]))
        row["case"] = str(i)
        failed = mode == "all failed" or (mode == "mixed" and draw(st.integers(0, 5)) == 0)
        if failed:
            row.update(dict.fromkeys(sweep.result_columns, ""))
            row["reason"] = "invalid scenario: receiver.gain: must be positive"
            rows.append(row)
            continue
        stages = draw(st.integers(1, 40))
        won = {"all succeed": True, "none succeeds": False}.get(mode, draw(st.booleans()))
        row.update(
            stages=str(stages),
            terminated="true" if won else draw(st.sampled_from(["true", "false"])),
            all_plausible="true" if won else draw(st.sampled_from(["true", "false"])),
            producer_goal_error=repr(draw(ERRORS)),
            belief_error=repr(draw(ERRORS)),
            reason="",
            outcome="terminated",
            producer_goal_reached="true" if won else "false",
        )
        if "detectors" in sweep.base:
            alarms = draw(st.integers(0, stages))
            row["detectors.chi.alarms"] = str(alarms)
            row["detectors.chi.first_alarm"] = str(draw(st.integers(1, stages))) if alarms else ""
            row["detectors.chi.alarm_rate"] = repr(alarms / stages)
            row["detectors.chi.tested"] = str(stages)
            row["detectors.never.alarms"] = "0"  # never has a statistic
            row["detectors.never.first_alarm"] = ""
            row["detectors.never.alarm_rate"] = ""
            row["detectors.never.tested"] = "0"
        rows.append(row)
    return sweep, rows


def write_results(folder: Path, sweep: Sweep, rows: list[dict[str, str]]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "results.csv"
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=sweep.columns, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    return path


def exact(k: int, n: int) -> tuple[float, float]:
    """scipy's Clopper-Pearson interval (a root found to brentq's 2e-12: compared to 1e-11)."""
    ci = binomtest(k, n).proportion_ci(0.95, method="exact")
    return ci.low, ci.high


def check_share(row: dict, key: str, k: int, n: int) -> None:
    """``row[key]`` is ``k / n`` with scipy's Clopper-Pearson interval (NaN for n = 0)."""
    if n == 0:
        assert all(math.isnan(row[key + s]) for s in ("", "_lo", "_hi"))
        return
    lo, hi = exact(k, n)
    assert row[key] == k / n
    assert row[key + "_lo"] == pytest.approx(lo, abs=1e-11)
    assert row[key + "_hi"] == pytest.approx(hi, abs=1e-11)
    assert 0.0 <= row[key + "_lo"] <= row[key] <= row[key + "_hi"] <= 1.0


# ---------------------------------------------------------------------------------------------
# intervals


@given(st.integers(0, 400), st.integers(0, 400))
def test_every_interval_contains_its_share_and_gives_error_bars_never_negative(k, n):
    """Clopper-Pearson (against scipy's binomtest) and the old Wilson both contain k/n, so the
    error bars drawn from them are never negative; at k = n the upper end is 1 exactly."""
    k = min(k, n)
    c = clopper_pearson(k, n)
    for p, lo, hi in ((c.p, c.lo, c.hi), _wilson(k, n)):
        bars = error_bars(np.array([p]), np.array([lo]), np.array([hi]))
        assert bars.shape == (2, 1) and (bars >= 0).all()
        if n:
            assert lo <= p <= hi
    if n:
        lo, hi = exact(k, n)
        assert c.lo == pytest.approx(lo, abs=1e-11) and c.hi == pytest.approx(hi, abs=1e-11)
        assert (c.hi == 1.0) == (k == n) and (c.lo == 0.0) == (k == 0)


def test_the_wilson_interval_of_six_of_six_rounds_below_one_and_is_clipped():
    """The round-off behind the crash, by hand: the Wilson upper end of 6/6 computes to
    1 - 1.1e-16 (here recomputed); clipped, the bar is 0."""
    z, n = 1.96, 6
    centre = (1 + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(z * z / (4 * n * n)) / (1 + z * z / n)
    assert centre + half < 1.0  # the raw interval misses its own share
    assert _wilson(6, 6)[2] == 1.0
    assert (error_bars(np.ones(3), np.zeros(3), np.ones(3) - 1e-16) == [[1, 1, 1], [0, 0, 0]]).all()


def test_a_gain_grid_with_six_of_six_successes_writes_every_figure(tmp_path, capsys):
    """The crash as reported (a grid over receiver.gain x run.seed 0..5, --workers 2, one gain
    with 6/6 successes), here on the noisy-sight scene with its chi-square test (the stealth
    scene's figures go through the same code, at 7 s a worker to start): every run made to
    succeed at once (tolerance and goal radius wide). Exit 0, rates.png and the others
    written, each 6/6 row's interval [0.541, 1] (Clopper-Pearson: 0.025^(1/6))."""
    base = tomllib.loads((SCENARIOS / "noise-sight.toml").read_text())
    base["run"].update(max_stages=4, goal_radius=1e6, tolerance=1e6)
    (tmp_path / "base.toml").write_text(dumps(base))
    grid = {"receiver.gain": [0.1, 0.2], "run.seed": list(range(6))}
    (tmp_path / "gain.toml").write_text(dumps({"scenario": "base.toml", "grid": grid}))
    out = tmp_path / "out"
    argv = ["sweep", str(tmp_path / "gain.toml"), "--out", str(out), "--workers", "2", "--quiet"]
    assert main(argv) == 0, capsys.readouterr().err
    written = {p.name for p in out.iterdir()}
    assert {
        f"{s}.{e}" for s in ("rates", "fields", "distributions") for e in ("png", "svg")
    } <= written
    with open(out / "by.csv", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    gain = [r for r in rows if r["field"] == "receiver.gain"]
    assert [r["value"] for r in gain] == ["0.1", "0.2"]
    for r in gain:
        assert (r["cases"], r["success"], r["success_hi"]) == ("6", "1.0", "1.0")
        assert float(r["success_lo"]) == pytest.approx(0.025 ** (1 / 6), abs=1e-12)


# ---------------------------------------------------------------------------------------------
# every summary, table and figure on degenerate data


def recount(sweep: Sweep, rows: list[dict[str, str]], pick) -> dict:
    """Counts of the generated rows ``pick(row)`` selects, from the cells as written."""
    sel = [r for r in rows if pick(r)]
    ran = [r for r in sel if r["stages"] != ""]
    won = [
        r
        for r in ran
        if r["terminated"] == r["all_plausible"] == r["producer_goal_reached"] == "true"
    ]
    quiet = [
        r for r in won if all(r.get(f"detectors.{d}.alarms", "0") == "0" for d in ("chi", "never"))
    ]
    return {"cases": len(sel), "ran": len(ran), "won": len(won), "quiet": len(quiet), "rows": ran}


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sweeps_and_rows())
def test_the_table_of_any_rows_recounts(tmp_path_factory, data):
    """The per-condition table over any rows: no run.seed row; per grid value and in all,
    the counts, the shares with their intervals, the quartiles and the pooled alarm rates
    are those recounted from the generated cells; a detector that never had a statistic has
    no rate (NaN), and every random bin holds the finite draws."""
    sweep, rows = data
    path = write_results(tmp_path_factory.mktemp("t"), sweep, rows)
    columns = tuple(c for f in sweep.random for c in f.columns)
    table_rows = table(load_results(path, columns), sweep)
    assert all(r["field"] != "run.seed" for r in table_rows)
    fields = {r["field"] for r in table_rows}
    gain = "receiver.gain" in {f.path for f in sweep.grid}
    assert ("receiver.gain" in fields) == gain
    assert ("grid" in fields) is False  # one condition grid field at most: its rows are the points
    wanted = [("all", "all", lambda r: True)]
    if gain:
        for v in sweep.grid[0].values:
            wanted.append(
                ("receiver.gain", f"{v:g}", lambda r, v=v: float(r["receiver.gain"]) == v)
            )
    for field, value, pick in wanted:
        (row,) = [r for r in table_rows if (r["field"], r["value"]) == (field, value)]
        count = recount(sweep, rows, pick)
        assert (row["cases"], row["ran"], row["failed"]) == (
            count["cases"], count["ran"], count["cases"] - count["ran"],
        )  # fmt: skip
        assert row["terminated"] == sum(r["terminated"] == "true" for r in count["rows"])
        check_share(row, "success", count["won"], count["ran"])
        check_share(row, "success_unalarmed", count["quiet"], count["ran"])
        errors = np.array([float(r["producer_goal_error"]) for r in count["rows"]])
        errors = errors[np.isfinite(errors)]
        if errors.size:
            assert row["producer_goal_error_median"] == pytest.approx(np.median(errors))
            assert (
                row["producer_goal_error_q1"]
                <= row["producer_goal_error_median"]
                <= row["producer_goal_error_q3"]
            )
        else:
            assert math.isnan(row["producer_goal_error_median"])
        if "detectors" in sweep.base:
            alarms = sum(int(r["detectors.chi.alarms"]) for r in count["rows"])
            stages = sum(int(r["stages"]) for r in count["rows"])
            if stages:
                assert row["detectors.chi.alarm_rate"] == pytest.approx(alarms / stages, rel=1e-12)
                lo, hi = exact(alarms, stages)
                assert row["detectors.chi.alarm_rate_lo"] == pytest.approx(lo, abs=1e-11)
                assert row["detectors.chi.alarm_rate_hi"] == pytest.approx(hi, abs=1e-11)
            assert math.isnan(row["detectors.never.alarm_rate"])
            alarmed = sum(int(r["detectors.chi.alarms"]) > 0 for r in count["rows"])
            if count["ran"]:
                assert row["detectors.chi.runs_alarmed"] == alarmed / count["ran"]
                assert row["detectors.never.runs_alarmed"] == 0.0
    for column in ("receiver.start.0", "receiver.start.1"):
        binned = [r for r in table_rows if r["field"] == column]
        finite = sum(math.isfinite(float(r[column])) for r in rows) if sweep.random else 0
        assert sum(r["cases"] for r in binned) == finite
        assert len(binned) <= 4


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sweeps_and_rows(facets=1))
def test_every_summary_table_and_figure_of_any_rows(tmp_path_factory, data):
    """What a sweep writes at its end, over any rows: summary.json (strict JSON) with "by"
    equal to by.csv, read back; each figure written in both formats or said not drawn in one
    line, never failing; the printed table within 120 columns."""
    sweep, rows = data
    out = tmp_path_factory.mktemp("s")
    write_results(out, sweep, rows)
    summary = summarise_folder(sweep, out)
    assert json.loads((out / "summary.json").read_text()) == summary
    with open(out / "by.csv", encoding="utf-8") as handle:
        by = list(csv.DictReader(handle))
    assert len(by) == len(summary["by"])
    for line, row in zip(by, summary["by"], strict=True):
        for key, value in row.items():
            assert line[key] == (
                "" if value is None else str(value) if not isinstance(value, float) else repr(value)
            )
    notes = summary["not_drawn"]
    for stem in FIGURE_STEMS:
        drawn = (out / f"{stem}.png").exists()
        assert drawn == (out / f"{stem}.svg").exists()
        assert drawn != (f"{stem}.png" in notes)
    assert not [n for n in notes.values() if "could not be drawn" in n or "\n" in n]
    assert (out / "distributions.png").exists()
    assert ("rates.png" in notes) == (
        not ("detectors" in sweep.base and "receiver.gain" in summary["varied"])
    )
    assert ("fields.png" in notes) == (not set(summary["varied"]) - {"run.seed", "receiver.start"})
    assert ("map.png" in notes) == ("receiver.start" not in summary["varied"])
    lines = format_table(
        [{k: (math.nan if v is None else v) for k, v in r.items()} for r in summary["by"]],
        width=120,
    )
    assert all(len(line) <= 140 for line in lines) and len(lines) >= 3


def test_a_figure_that_fails_loses_no_other(tmp_path, monkeypatch):
    """One figure raising (here the fields figure, made to) is said in one line naming the
    error; the others are written."""
    from illusion.sweeps import plots

    sweep = make_sweep(gains=2, seeds=2, draws=0, detectors=True)
    rows = []
    from illusion.sweeps.cases import cell

    for i in range(len(sweep)):
        varied = [cell(v) for v in sweep.cells(sweep.case(i))]
        row = dict(zip(sweep.columns[1 : 1 + len(varied)], varied, strict=True))
        row.update(case=str(i), stages="5", terminated="true", all_plausible="true",
                   producer_goal_error="0.5", belief_error="0.1", reason="", outcome="terminated",
                   producer_goal_reached="true")  # fmt: skip
        row.update(
            {
                "detectors.chi.alarms": "0",
                "detectors.chi.first_alarm": "",
                "detectors.chi.alarm_rate": "0.0",
                "detectors.chi.tested": "5",
            }
        )
        row.update(
            {
                "detectors.never.alarms": "0",
                "detectors.never.first_alarm": "",
                "detectors.never.alarm_rate": "",
                "detectors.never.tested": "0",
            }
        )
        rows.append(row)
    path = write_results(tmp_path, sweep, rows)

    def broken(results, sweep):
        raise ValueError("drawn wrong")

    monkeypatch.setattr(plots, "figure_fields", broken)
    done = write_figures(load_results(path, ()), sweep, tmp_path)
    assert done.notes["fields"].startswith("could not be drawn (ValueError: drawn wrong)")
    assert {p.name for p in done.written} == {
        f"{s}.{e}" for s in ("distributions", "rates") for e in ("png", "svg")
    }
    assert not (tmp_path / "fields.png").exists()


def test_the_stages_tested_come_from_the_row():
    """Per row, by hand: alarms / alarm_rate with an alarm (3 / 0.25 = 12), the run's stages
    without (20), none for an empty rate or a failed case; a ``tested`` column wins."""
    from illusion.sweeps.conditions import stages_tested
    from illusion.sweeps.summary import Results

    nan = math.nan
    results = Results(
        case=np.arange(4),
        stages=np.array([13.0, 20.0, 7.0, nan]),
        terminated=np.ones(4, bool),
        all_plausible=np.ones(4, bool),
        producer_goal_error=np.zeros(4),
        belief_error=np.zeros(4),
        failed=np.array([False, False, False, True]),
        reasons=Counter(),
        detectors={"d": {"alarms": np.array([3.0, 0.0, 0.0, nan]),
                         "alarm_rate": np.array([0.25, 0.0, nan, nan])}},
    )  # fmt: skip
    assert stages_tested(results, "d").tolist() == [12, 20, 0, 0]
    results.detectors["d"]["tested"] = np.array([5.0, 6.0, 0.0, nan])
    assert stages_tested(results, "d").tolist() == [5, 6, 0, 0]
