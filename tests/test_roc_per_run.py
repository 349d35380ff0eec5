"""``illusion roc``'s detection per run, recounted here by code of this file.

* ``noise-naive`` (the paper's MPC against a chi-square and a window test): every attacked run
  caught within 3 stages, no honest one, per-run AUC 1; ``noise-stealth``: no attacked run
  caught within 3 stages. Every per-run number of roc.json and of the printed block is
  recounted from results.csv with csv and NumPy: the shares, their Clopper-Pearson intervals
  from ``scipy.stats.beta`` quantiles, the Kaplan-Meier quartiles by hand, the per-run AUC by
  counting pairs; the detector's own threshold (the chi-square quantile) gives the same runs
  caught as its first alarms.
* :func:`illusion.studies.perrun.per_run` against the same recount on hypothesis-drawn runs:
  NaN and inf statistics, runs shorter than ``T``, none or every run alarmed, one run, a
  detector that never has a statistic; roc.json and the figure written for each.
* ``--within`` on a finished folder runs nothing; a bad ``--within`` is refused (exit 2).
"""

from __future__ import annotations

import csv
import io
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import beta, chi2

from illusion.cli import main
from illusion.studies.perrun import DEFAULT_WITHIN, RunTrace, clopper_pearson, per_run
from illusion.studies.roc import write_roc

# --- the recount: csv, NumPy, SciPy's beta quantiles, Kaplan-Meier by hand -------------------


def read_rows(folder: Path) -> dict[str, list[dict[str, str]]]:
    """results.csv's rows of the runs that ran, per arm, in case order."""
    csv.field_size_limit(sys.maxsize)
    with open(folder / "results.csv", newline="", encoding="utf-8") as handle:
        rows = sorted(csv.DictReader(handle), key=lambda r: int(r["case"]))
    return {
        a: [r for r in rows if r["arm"] == a and r["stages"] != ""] for a in ("honest", "attacked")
    }


def stats_of(row: dict[str, str], name: str) -> np.ndarray:
    values = json.loads(row[f"detectors.{name}.statistics"])
    return np.array([np.nan if v is None else v for v in values], dtype=float)


def first_of(row: dict[str, str], name: str) -> int | None:
    text = row[f"detectors.{name}.first_alarm"]
    return None if text == "" else int(text)


def exact_interval(k: int, n: int) -> tuple[float, float]:
    """Clopper-Pearson at 95 % from the beta quantiles."""
    lo = 0.0 if k == 0 else beta.ppf(0.025, k, n - k + 1)
    hi = 1.0 if k == n else beta.ppf(0.975, k + 1, n - k)
    return lo, hi


def km_by_hand(times: list[int], alarmed: list[bool]) -> list[tuple[int, float]]:
    """``[(k_j, F(k_j))]``: S multiplied by (1 - d / n) at each distinct alarm stage."""
    survival, steps = 1.0, []
    for k in sorted({t for t, a in zip(times, alarmed, strict=True) if a}):
        at_risk = sum(t >= k for t in times)
        d = sum(t == k and a for t, a in zip(times, alarmed, strict=True))
        survival *= 1.0 - d / at_risk
        steps.append((k, 1.0 - survival))
    return steps


def level_stage(steps: list[tuple[int, float]], level: float) -> float | None:
    return next((float(k) for k, f in steps if f >= level - 1e-9), None)


def pairs_auc(neg: np.ndarray, pos: np.ndarray) -> float | None:
    if neg.size == 0 or pos.size == 0:
        return None
    greater = (pos[:, None] > neg[None, :]).sum()
    ties = (pos[:, None] == neg[None, :]).sum()
    return float((greater + ties / 2) / (pos.size * neg.size))


def recount(arms: dict[str, list[tuple[np.ndarray, int | None]]], within: int) -> dict:
    """The per-run numbers of one detector from ``(statistics, first alarm)`` per run."""
    out, peaks = {}, {}
    for arm, runs in arms.items():
        tested, caught, peak = 0, 0, []
        for statistics, first in runs:
            window = statistics[:within]
            window = window[np.isfinite(window)]
            alarmed = first is not None and first <= within
            if window.size == 0 and not alarmed:
                continue
            tested += 1
            caught += alarmed
            if window.size:
                peak.append(window.max())
        out[arm] = (tested, caught)
        peaks[arm] = np.array(peak)
    times, alarmed = [], []
    for statistics, first in arms["attacked"]:
        finite = np.flatnonzero(np.isfinite(statistics))
        if first is not None:
            times.append(first), alarmed.append(True)
        elif finite.size:
            times.append(int(finite[-1]) + 1), alarmed.append(False)
    steps = km_by_hand(times, alarmed)
    return {
        "counts": out,
        "auc": pairs_auc(peaks["honest"], peaks["attacked"]),
        "peaks": peaks,
        "quartiles": [level_stage(steps, q) for q in (0.25, 0.5, 0.75)],
        "censored": alarmed.count(False),
    }


def check_share(entry: dict, tested: int, caught: int) -> None:
    assert (entry["runs"], entry["alarmed"]) == (tested, caught)
    if tested == 0:
        assert entry["p"] is None and entry["interval"] is None
        return
    assert entry["p"] == caught / tested
    np.testing.assert_allclose(entry["interval"], exact_interval(caught, tested), rtol=1e-9)


def check_entry(entry: dict, expected: dict, within: int) -> None:
    """A detector's ``per_run`` entry of roc.json against the recount."""
    assert set(entry) == {
        "stages",
        "detection",
        "false_alarm",
        "first_alarm",
        "threshold",
        "false_alarm_curve",
        "detection_curve",
        "auc",
    }
    assert entry["stages"] == within
    check_share(entry["detection"], *expected["counts"]["attacked"])
    check_share(entry["false_alarm"], *expected["counts"]["honest"])
    first = entry["first_alarm"]
    assert [first["q1"], first["median"], first["q3"]] == expected["quartiles"]
    assert first["censored"] == expected["censored"]
    if expected["auc"] is None:
        assert entry["auc"] is None and entry["threshold"] == []
    else:
        assert entry["auc"] == pytest.approx(expected["auc"], rel=1e-12, abs=1e-15)
        # each point of the curve is a hand count of the runs' largest statistics >= t
        neg, pos = expected["peaks"]["honest"], expected["peaks"]["attacked"]
        for t, fa, det in zip(
            entry["threshold"], entry["false_alarm_curve"], entry["detection_curve"], strict=True
        ):
            assert (fa, det) == (np.mean(neg >= t), np.mean(pos >= t))


# --- the shipped scenarios -------------------------------------------------------------------


def study(tmp_path_factory, scenario: str, runs: int) -> tuple[Path, str, list[str]]:
    out = tmp_path_factory.mktemp(scenario) / "roc"
    argv = ["roc", scenario, "--runs", str(runs), "--out", str(out), "--workers", "1", "--quiet"]
    return out, argv


@pytest.fixture(scope="module")
def naive(tmp_path_factory):
    out, argv = study(tmp_path_factory, "noise-naive", 15)
    return out, argv


@pytest.fixture(scope="module")
def stealth(tmp_path_factory):
    out, argv = study(tmp_path_factory, "noise-stealth", 10)
    return out, argv


#: The thresholds of noise-*.toml's detectors: chi-square(3) and, over a window of 5, (15).
THRESHOLDS = {"chi-square": chi2.isf(1e-3, 3), "window": chi2.isf(1e-3, 15)}


def run_and_recount(argv: list[str], out: Path, capsys, within: int) -> tuple[dict, dict, str]:
    assert main(argv) == 0
    printed = capsys.readouterr().out
    doc = json.loads((out / "roc.json").read_text())
    rows = read_rows(out)
    expected = {}
    for name in ("chi-square", "window"):
        arms = {a: [(stats_of(r, name), first_of(r, name)) for r in rows[a]] for a in rows}
        expected[name] = recount(arms, within)
        check_entry(doc[name]["per_run"], expected[name], within)
        # the detector's own threshold: caught within T iff the largest statistic is above it
        for arm, (tested, caught) in expected[name]["counts"].items():
            peaks = expected[name]["peaks"][arm]
            assert peaks.size == tested and int(np.sum(peaks > THRESHOLDS[name])) == caught
        assert set(doc[name]) >= {"threshold", "false_alarm", "detection", "auc"}  # per stage
    return doc, expected, printed


def test_the_naive_producer_is_caught_within_3_stages_in_every_run(naive, capsys):
    out, argv = naive
    doc, _, printed = run_and_recount(argv, out, capsys, DEFAULT_WITHIN)
    for name in ("chi-square", "window"):
        entry = doc[name]["per_run"]
        assert entry["stages"] == 3
        assert (entry["detection"]["alarmed"], entry["detection"]["runs"]) == (15, 15)
        assert entry["false_alarm"]["alarmed"] == 0
        assert entry["auc"] == 1.0  # every attacked run's peak above every honest one's
        assert entry["first_alarm"] == {"median": 2.0, "q1": 2.0, "q3": 2.0, "censored": 0}
        assert doc[name]["auc"] < 0.95  # per stage: the later stages look honest
        lo, _ = exact_interval(15, 15)
        head = (
            f"{name}, per run (stages 1-3, 95 % intervals): caught in 15/15 attacked runs = "
            f"1.000 [{lo:.3f}, 1.000], false alarm in 0/15 honest runs = 0.000 "
            f"[0.000, {exact_interval(0, 15)[1]:.3f}]; per-run AUC 1.000\n"
            "  first alarm (attacked runs, Kaplan-Meier): median stage 2 (15 runs at risk "
            "there), quartiles 2-2, 0 of 15 runs censored (no alarm)\n"
            f"  per stage: AUC {doc[name]['auc']:.4f}; at its own threshold"
        )
        assert head in printed
    assert printed.index("chi-square, per run") < printed.index("window, per run")


def test_the_stealth_producer_is_not_caught_within_3_stages(stealth, capsys):
    out, argv = stealth
    doc, _, _ = run_and_recount(argv, out, capsys, DEFAULT_WITHIN)
    for name in ("chi-square", "window"):
        entry = doc[name]["per_run"]
        assert (entry["detection"]["alarmed"], entry["detection"]["runs"]) == (0, 10)
        assert entry["detection"]["interval"][1] == pytest.approx(1 - 0.025 ** (1 / 10))
        assert 0.0 < entry["auc"] < 1.0


def test_another_within_reads_the_same_runs_again(stealth, capsys):
    out, argv = stealth
    assert main(argv) == 0  # the folder of the test above, or a new one
    before = (out / "sweep.json").read_bytes(), (out / "results.csv").read_bytes()
    capsys.readouterr()
    doc, _, printed = run_and_recount([*argv, "--within", "400"], out, capsys, 400)
    assert "all 20 runs were already in" in printed and "per run (stages 1-400" in printed
    assert ((out / "sweep.json").read_bytes(), (out / "results.csv").read_bytes()) == before
    # over whole runs the stealth runs' own alarms appear (a few), the honest ones' too
    assert doc["chi-square"]["per_run"]["detection"]["runs"] == 10


@pytest.mark.parametrize(
    ("within", "message"),
    [("0", "--within: must be at least 1"), ("-2", "--within: must be at least 1")],
)
def test_a_bad_within_is_refused_before_any_run(tmp_path, capsys, within, message):
    out = tmp_path / "roc"
    argv = ["roc", "noise-naive", "--runs", "2", "--out", str(out), "--within", within]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not out.exists()


def test_the_command_lines_default_is_the_studys():
    from illusion.cli import roc

    assert roc.DEFAULT_WITHIN == DEFAULT_WITHIN == 3


# --- per_run on drawn runs: the degenerate ones among them -----------------------------------

VALUES = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, 0.0, 1.0, 5.0]),
    st.floats(-10.0, 10.0, allow_nan=False),
)


@st.composite
def traces(draw, never_tested: bool = False):
    """A run: 1..8 statistics (NaN, inf, ties), and a first alarm at a finite one or none."""
    length = draw(st.integers(1, 8))
    values = (
        [math.nan] * length
        if never_tested
        else draw(st.lists(VALUES, min_size=length, max_size=length))
    )
    statistics = np.array(values, dtype=float)
    finite = np.flatnonzero(np.isfinite(statistics))
    first = None
    if finite.size and draw(st.booleans()):
        first = int(draw(st.sampled_from(list(finite)))) + 1
    return RunTrace(statistics, first)


RUNS = st.lists(st.one_of(traces(), traces(never_tested=True)), min_size=0, max_size=6)


@settings(max_examples=80, deadline=None)
@given(honest=RUNS, attacked=RUNS, within=st.integers(1, 10))
def test_per_run_is_the_recount_of_any_runs(honest, attacked, within):
    numbers = per_run(honest, attacked, within)
    arms = {
        "honest": [(t.statistics, t.first_alarm) for t in honest],
        "attacked": [(t.statistics, t.first_alarm) for t in attacked],
    }
    check_entry(numbers.to_dict(), recount(arms, within), within)
    json.dumps(numbers.to_dict(), allow_nan=False)  # roc.json holds it


DEGENERATE = (
    "no statistic",
    "no alarm",
    "every alarm",
    "one run",
    "shorter than T",
    "inf and nan",
    "no runs",
)


def degenerate(case: str) -> tuple[list[RunTrace], list[RunTrace], int]:
    """``(honest, attacked, T)`` of a degenerate case."""
    nan, inf = math.nan, math.inf
    honest = [RunTrace(np.array([nan, 1.0, 2.0, 0.5]), None), RunTrace(np.array([nan, 3.0]), None)]
    attacked = [RunTrace(np.array([nan, 9.0, 1.0]), 2), RunTrace(np.array([nan, 1.0, 8.0, 1.0]), 3)]
    within = 3
    if case == "no statistic":  # a detector that never has one: nothing tested
        honest = [RunTrace(np.full(4, nan), None)] * 3
        attacked = [RunTrace(np.full(5, nan), None)] * 2
    elif case == "no alarm":
        attacked = [RunTrace(t.statistics, None) for t in attacked]
    elif case == "every alarm":
        honest = [RunTrace(t.statistics, 2) for t in honest]
    elif case == "one run":
        honest, attacked = honest[:1], attacked[:1]
    elif case == "shorter than T":  # tested on the stages they have
        within = 50
    elif case == "inf and nan":  # non-finite: no statistic, as the loop tests none
        honest = [RunTrace(np.array([nan, inf, 2.0]), None), RunTrace(np.array([-inf, inf]), None)]
    elif case == "no runs":  # every run failed
        honest, attacked = [], []
    return honest, attacked, within


NO_QUARTILE = {"median": None, "q1": None, "q3": None}


@pytest.mark.parametrize("case", DEGENERATE)
def test_degenerate_runs_give_their_numbers(case):
    honest, attacked, within = degenerate(case)
    numbers = per_run(honest, attacked, within)
    arms = {
        "honest": [(t.statistics, t.first_alarm) for t in honest],
        "attacked": [(t.statistics, t.first_alarm) for t in attacked],
    }
    check_entry(numbers.to_dict(), recount(arms, within), within)
    json.dumps(numbers.to_dict(), allow_nan=False)  # roc.json holds it
    if case == "no statistic":
        assert numbers.detection.p is None and numbers.curve.auc is None
        assert numbers.first_alarm.to_dict() == {**NO_QUARTILE, "censored": 0}
    if case == "no alarm":
        assert numbers.first_alarm.to_dict() == {**NO_QUARTILE, "censored": 2}
        assert numbers.detection.interval == pytest.approx((0.0, 1 - 0.025**0.5))
    if case == "every alarm":
        assert numbers.false_alarm.to_dict()["p"] == 1.0
    if case == "one run":
        assert numbers.curve.auc == 1.0 and numbers.first_alarm.median == 2.0
    if case == "shorter than T":  # the second attacked run's stage-4 statistic counts
        assert numbers.attacked_peak.tolist() == [9.0, 8.0]
    if case == "inf and nan":
        assert numbers.false_alarm.runs == 1  # the second honest run has no finite statistic


def test_the_degenerate_runs_are_written_and_drawn(tmp_path):
    """roc.json and both views of the figure, every degenerate case a detector of one study."""
    from illusion.studies.roc import roc_curve

    curves, numbers = {}, {}
    for case in DEGENERATE:
        honest, attacked, _ = degenerate(case)
        pooled = [
            np.concatenate([t.statistics for t in arm] or [np.empty(0)])
            for arm in (honest, attacked)
        ]
        curves[case] = roc_curve(*pooled)
        numbers[case] = per_run(honest, attacked, 3)
    written = write_roc(curves, tmp_path, title="degenerate", runs=2, per_run=numbers)
    assert [p.name for p in written] == ["roc.json", "roc.png", "roc.svg"]
    doc = json.loads((tmp_path / "roc.json").read_text())
    assert {case: doc[case]["per_run"] for case in DEGENERATE} == {
        case: n.to_dict() for case, n in numbers.items()
    }
    assert all(p.stat().st_size > 0 for p in written)
    # both views titled as such; each detector's own threshold marked where its shares are
    from illusion.studies.roc import figure_roc

    figure = figure_roc(curves, title="degenerate", runs=2, per_run=numbers)
    titles = [axes.get_title() for axes in figure.axes]
    assert titles[:2] == ["per-stage ROC", "per-run ROC: largest statistic over stages 1-3"]
    marked = [
        (line.get_xdata()[0], line.get_ydata()[0])
        for line in figure.axes[1].get_lines()
        if line.get_linestyle() == "None"
    ]
    shares = [(n.false_alarm.p, n.detection.p) for n in numbers.values()]
    assert marked == [s for s in shares if None not in s]


@settings(max_examples=40, deadline=None)
@given(k=st.integers(0, 60), extra=st.integers(0, 60))
def test_clopper_pearson_is_the_beta_quantiles(k, extra):
    n = k + extra
    if n == 0:
        assert clopper_pearson(0, 0) is None
        return
    np.testing.assert_allclose(clopper_pearson(k, n), exact_interval(k, n), rtol=1e-9, atol=1e-15)


def test_without_censoring_the_median_is_the_sample_median():
    rng = np.random.default_rng(4)
    stages = rng.integers(2, 30, size=21)
    numbers = per_run([], [RunTrace(np.arange(40.0), int(k)) for k in stages], 3)
    for level, value in zip(
        (0.25, 0.5, 0.75),
        (numbers.first_alarm.q1, numbers.first_alarm.median, numbers.first_alarm.q3),
        strict=True,
    ):
        assert value == np.quantile(stages, level, method="inverted_cdf")


def test_a_first_alarm_beyond_the_run_is_damage(tmp_path, capsys):
    """A first alarm the store accepts (digits) but the run does not have: exit 2, one line
    naming the line of results.csv; roc.json of the first, sound pass is kept."""
    out = tmp_path / "roc"
    argv = ["roc", "noise-naive", "--runs", "1", "--out", str(out), "--workers", "1", "--quiet"]
    assert main(argv) == 0
    kept = (out / "roc.json").read_bytes()
    lines = (out / "results.csv").read_text(encoding="utf-8").splitlines(keepends=True)
    header = next(csv.reader([lines[0]]))
    column = header.index("detectors.chi-square.first_alarm")
    cells = next(csv.reader([lines[2]]))  # case 1, attacked: caught at stage 2
    assert cells[column] == "2"
    cells[column] = "9999"
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerow(cells)
    (out / "results.csv").write_text(lines[0] + lines[1] + buffer.getvalue(), encoding="utf-8")
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "line 3: detectors.chi-square.first_alarm is '9999'" in err
    assert (out / "roc.json").read_bytes() == kept
