"""``illusion roc`` and noise-aware sweeps.

* The ROC curve's area is the Mann-Whitney probability (scipy's U statistic and a count over
  all pairs), fuzzed over ties, scales and signs; each point is a hand count.
* The study's runs are the scenario's runs: the pooled statistics of ``illusion roc`` are
  those of runs simulated here one by one (honest: producer ``none``; run ``i`` of each arm
  with the same seed), so roc.json's AUC is scipy's on them.
* It resumes like a sweep, refuses a scenario without detectors (exit 2, one line).
* Sweeps vary ``run.seed``, ``world.noise`` (tables) and ``world.noise.sigma_db`` and report
  each detector's alarms, first alarm and alarm rate, equal to the runs' own.

Detectors are a toy registered here (the jump of the receiver's estimate), run in this
process (a spawned worker would not have it).
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from pydantic import BaseModel
from scipy.stats import mannwhitneyu

from illusion import load_scenario, register, registry, scenario_from_dict, simulate
from illusion.cli import main
from illusion.studies.roc import read_statistics, roc_curve, roc_study
from illusion.sweeps.command import run_sweep
from illusion.sweeps.spec import case_seed, sweep_from_dict

from .tomlwrite import dumps

# --- the toy detector ------------------------------------------------------------------------


@dataclass(frozen=True)
class JumpDetector:
    """The jump of the receiver's estimate in one stage (none at stage 1); alarm above 5."""

    name: str
    threshold: float = 5.0
    kind: str = "toy-jump"
    false_alarm: float | None = None

    def statistic(self, record) -> float | None:
        if record.istate_prev is None:
            return None
        return float(np.linalg.norm(record.istate.estimate - record.istate_prev.estimate))


class NoFields(BaseModel):
    pass


@pytest.fixture
def toy():
    register(
        "detector",
        "toy-jump",
        lambda section, receiver: JumpDetector(section.name),
        schema=NoFields,
    )
    yield
    registry.unregister("detector", "toy-jump")


def noisy_lqr(detectors=None, **run) -> dict:
    """The paper's LQR against a Kalman receiver in a log-normal world (short runs)."""
    d = load_scenario("paper-lqr").to_dict()
    d["world"]["noise"] = {"kind": "log-normal", "sigma_db": 1.0}
    d["world"]["motion_noise"] = 0.05
    d["receiver"]["model"] = "kalman"
    d["receiver"]["process_noise"] = 0.05
    d["run"].update({"tolerance": 0.5, "max_stages": 60, "seed": 11, **run})
    d["producer"].pop("horizon"), d["producer"].pop("solver")
    d["detectors"] = [{"kind": "toy-jump", "name": "jump"}] if detectors is None else detectors
    return d


def _no_none(value):
    if isinstance(value, dict):
        return {k: _no_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_no_none(v) for v in value]
    return value


def write_scenario(folder: Path, data: dict) -> Path:
    path = folder / "scenario.toml"
    path.write_text(dumps(_no_none(data)), encoding="utf-8")
    return path


# --- the curve -------------------------------------------------------------------------------


def _pairs_auc(neg: np.ndarray, pos: np.ndarray) -> float:
    """P(p > n) + P(p = n) / 2 over all pairs, counted."""
    greater = (pos[:, None] > neg[None, :]).sum()
    ties = (pos[:, None] == neg[None, :]).sum()
    return (greater + ties / 2) / (pos.size * neg.size)


@pytest.mark.parametrize("trial", range(12))
def test_the_area_is_the_mann_whitney_probability(trial):
    rng = np.random.default_rng(trial)
    scale = 10.0 ** rng.uniform(-6, 6)
    n, m = rng.integers(1, 60, size=2)
    if trial % 3 == 0:  # many ties: small integers
        neg = rng.integers(-3, 4, size=n).astype(float) * scale
        pos = rng.integers(-2, 5, size=m).astype(float) * scale
    else:
        neg = rng.normal(0.0, 1.0, size=n) * scale - scale * (trial % 2)
        pos = rng.normal(rng.uniform(-1, 2), 1.0, size=m) * scale
    neg_nan = np.concatenate([neg, [np.nan, np.nan]])  # no statistic: dropped
    curve = roc_curve(neg_nan, pos, every_threshold=True)
    assert curve.threshold.size == 1 + np.unique(np.concatenate([neg, pos])).size
    u = mannwhitneyu(pos, neg, alternative="two-sided").statistic
    assert curve.auc == pytest.approx(u / (n * m), rel=1e-12, abs=1e-12)
    assert curve.auc == pytest.approx(_pairs_auc(neg, pos), rel=1e-12, abs=1e-12)
    assert (curve.false_alarm[0], curve.detection[0]) == (0.0, 0.0)
    assert (curve.false_alarm[-1], curve.detection[-1]) == (1.0, 1.0)
    assert np.all(np.diff(curve.threshold) < 0)
    for t, fa, det in zip(curve.threshold, curve.false_alarm, curve.detection, strict=True):
        assert fa == np.mean(neg >= t) and det == np.mean(pos >= t)  # by hand
    assert curve.negatives == n and curve.positives == m
    _check_corners(curve, roc_curve(neg_nan, pos))


def _check_corners(full, corners) -> None:
    """The corners are points of the full curve, its ends among them, the same area, and
    every point left out lies on an axis-parallel run between two corners kept."""
    assert corners.auc == full.auc
    kept = np.flatnonzero(np.isin(full.threshold, corners.threshold))
    assert kept.size == corners.threshold.size and kept[0] == 0
    assert kept[-1] == full.threshold.size - 1
    np.testing.assert_array_equal(full.false_alarm[kept], corners.false_alarm)
    np.testing.assert_array_equal(full.detection[kept], corners.detection)
    for a, b in itertools.pairwise(kept):
        run_fa, run_det = full.false_alarm[a : b + 1], full.detection[a : b + 1]
        if b > a + 1:
            assert np.all(run_fa == run_fa[0]) or np.all(run_det == run_det[0])


def test_perfectly_separated_and_identical_arms():
    assert roc_curve(np.array([0.0, 1.0]), np.array([2.0, 3.0])).auc == 1.0
    assert roc_curve(np.array([2.0, 3.0]), np.array([0.0, 1.0])).auc == 0.0
    apart = roc_curve(np.arange(100.0), np.arange(100.0) + 1000.0)  # 201 thresholds
    assert list(zip(apart.false_alarm, apart.detection, strict=True)) == [(0, 0), (0, 1), (1, 1)]
    assert list(apart.threshold) == [np.nextafter(1099.0, np.inf), 1000.0, 0.0]
    same = np.array([1.0, 2.0, 2.0, 5.0])
    assert roc_curve(same, same).auc == pytest.approx(0.5, abs=1e-15)
    empty = roc_curve(np.array([np.nan]), np.array([1.0]))
    assert empty.auc is None and empty.threshold.size == 0 and empty.negatives == 0


# --- the study -------------------------------------------------------------------------------


def _direct_statistics(data: dict, runs: int) -> tuple[np.ndarray, np.ndarray]:
    """The pooled toy statistics of the two arms, simulated here one by one."""
    seed = data["run"]["seed"]
    arms = []
    for producer in ({"policy": "none", "goal": data["producer"]["goal"]}, data["producer"]):
        values = []
        for i in range(runs):
            d = json.loads(json.dumps(data))
            d["producer"] = producer
            d["run"]["seed"] = case_seed(seed, i)
            values.append(simulate(scenario_from_dict(d, warn=False)).statistics["jump"])
        pooled = np.concatenate(values)
        arms.append(pooled[~np.isnan(pooled)])
    return arms[0], arms[1]


def test_roc_command_pools_the_runs_of_both_arms(toy, tmp_path, capsys):
    data = noisy_lqr()
    file = write_scenario(tmp_path, data)
    out = tmp_path / "roc"
    argv = ["roc", str(file), "--runs", "3", "--out", str(out), "--workers", "1", "--quiet"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    doc = json.loads((out / "roc.json").read_text())
    assert set(doc) == {"jump"} and set(doc["jump"]) == {
        "threshold",
        "false_alarm",
        "detection",
        "auc",
        "per_run",
    }
    per_run = doc["jump"].pop("per_run")  # tests/test_roc_per_run.py recounts it
    assert per_run["stages"] == 3
    neg, pos = _direct_statistics(data, 3)
    u = mannwhitneyu(pos, neg).statistic
    assert doc["jump"]["auc"] == pytest.approx(u / (neg.size * pos.size), rel=1e-12)
    assert doc["jump"]["auc"] > 0.5  # the attack jumps more than honest noise
    full = roc_curve(neg, pos, every_threshold=True)
    assert set(doc["jump"]["threshold"]) <= set(full.threshold)  # the curve's corners
    _check_corners(full, roc_curve(neg, pos))
    assert doc["jump"] == roc_curve(neg, pos).to_dict()
    assert f"\n  per stage: AUC {doc['jump']['auc']:.4f}; at its own threshold" in printed
    assert (out / "roc.png").stat().st_size > 0 and (out / "roc.svg").stat().st_size > 0
    # run i of each arm has the same seed; the honest arm's producer is off
    with open(out / "results.csv", newline="") as handle:
        rows = sorted(csv.DictReader(handle), key=lambda r: int(r["case"]))
    assert [r["arm"] for r in rows] == ["honest"] * 3 + ["attacked"] * 3
    seeds = [int(r["run.seed"]) for r in rows]
    assert seeds[:3] == seeds[3:] == [case_seed(11, i) for i in range(3)]
    # the detector's own alarms (threshold 5) are counted as the runs count them
    honest_alarms = sum(int(r["detectors.jump.alarms"]) for r in rows[:3])
    assert f"alarms on {honest_alarms}/{neg.size} = " in printed
    assert honest_alarms == int(np.sum(neg > 5.0))


def test_roc_resumes_and_refuses_a_changed_study(toy, tmp_path, capsys):
    file = write_scenario(tmp_path, noisy_lqr())
    out = tmp_path / "roc"
    argv = ["roc", str(file), "--runs", "2", "--out", str(out), "--workers", "1", "--quiet"]
    assert main(argv) == 0
    first = (out / "roc.json").read_bytes()
    lines = (out / "results.csv").read_text().splitlines(keepends=True)
    (out / "results.csv").write_text("".join(lines[:-1]))  # one run lost
    capsys.readouterr()
    assert main(argv) == 0
    assert "ran 1 runs" in capsys.readouterr().out
    assert (out / "roc.json").read_bytes() == first
    assert main(argv) == 0 and "were already in" in capsys.readouterr().out
    assert main([*argv[:3], "3", *argv[4:]]) == 2  # another --runs: another study
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "definition changed" in err


@pytest.mark.parametrize(
    ("change", "where"),
    [
        ({"detectors": []}, "detectors: no [[detectors]]"),
        ({"producer": {"policy": "none", "goal": [0.0, 0.0]}}, "producer.policy: is 'none'"),
        (  # refused before any run, as `illusion run` refuses it
            {"world": {**noisy_lqr()["world"], "noise": None}},
            "receiver.noise: the 'kalman' receiver needs a noise model",
        ),
    ],
)
def test_roc_refuses_a_scenario_it_cannot_study(toy, tmp_path, capsys, change, where):
    data = {**noisy_lqr(), **change}
    file = write_scenario(tmp_path, data)
    out = tmp_path / "roc"
    assert main(["roc", str(file), "--runs", "2", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err == f"error: {file}: {where}" + err.split(where, 1)[1] and err.count("\n") == 1
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [(["--runs", "0"], "--runs: must be 1.."), (["--runs", "2", "--out", ""], "--out: is empty")],
)
def test_roc_refuses_bad_options(toy, tmp_path, capsys, args, message):
    file = write_scenario(tmp_path, noisy_lqr())
    argv = ["roc", str(file), "--out", str(tmp_path / "o"), *args]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_the_study_reads_the_statistics_it_wrote(toy, tmp_path):
    stopping = roc_study(scenario_from_dict(noisy_lqr(stop_on_alarm=True), warn=False), 2)
    assert stopping.scenario_dict(3)["run"]["stop_on_alarm"] is False  # every stage tested
    study = roc_study(scenario_from_dict(noisy_lqr(), warn=False), 2)
    assert len(study) == 4 and [study.arm(c) for c in range(4)] == [
        "honest",
        "honest",
        "attacked",
        "attacked",
    ]
    assert study.scenario_dict(1)["producer"] == {"policy": "none", "goal": [0.0, 0.0]}
    assert study.scenario_dict(3)["producer"]["policy"] == "lqr"
    assert study.scenario_dict(1)["run"]["seed"] == study.scenario_dict(3)["run"]["seed"]
    run_sweep(study, tmp_path, workers=1, plots=False)
    read = read_statistics(study, tmp_path / "results.csv")
    neg, pos = _direct_statistics(noisy_lqr(), 2)
    np.testing.assert_array_equal(read.detectors["jump"].honest, neg)
    np.testing.assert_array_equal(read.detectors["jump"].attacked, pos)
    assert read.failed == {"honest": 0, "attacked": 0}


# --- noise-aware sweeps ----------------------------------------------------------------------


def _rows(folder: Path) -> list[dict[str, str]]:
    with open(folder / "results.csv", newline="") as handle:
        return sorted(csv.DictReader(handle), key=lambda r: int(r["case"]))


def _check_detector_cells(row: dict[str, str], scenario: dict) -> None:
    """A row's detector cells against the run simulated here."""
    run = simulate(scenario_from_dict(scenario, warn=False))
    stats = run.statistics["jump"]
    tested = int(np.sum(~np.isnan(stats)))
    alarms = int(np.sum(stats[~np.isnan(stats)] > 5.0))
    first = 1 + int(np.argmax(stats > 5.0)) if alarms else None
    assert int(row["detectors.jump.alarms"]) == alarms == run.detectors["jump"]["alarms"]
    assert row["detectors.jump.first_alarm"] == ("" if first is None else str(first))
    rate = row["detectors.jump.alarm_rate"]
    assert (float(rate) == alarms / tested) if tested else rate == ""
    assert int(row["stages"]) == run.stages


def test_a_sweep_varies_the_seed_and_the_noise_tables(toy, tmp_path):
    base = noisy_lqr()
    noises = [{"kind": "log-normal", "sigma_db": 0.5}, {"kind": "log-normal", "sigma_db": 2.0}]
    sweep = sweep_from_dict({"grid": {"world.noise": noises, "run.seed": [3, 4]}}, base=base)
    done = run_sweep(sweep, tmp_path, workers=1, plots=True)
    rows = _rows(tmp_path)
    assert [r["run.seed"] for r in rows] == ["3", "4", "3", "4"]
    assert json.loads(rows[2]["world.noise"]) == noises[1]
    for row in rows:
        scenario = json.loads(json.dumps(base))
        scenario["world"]["noise"] = json.loads(row["world.noise"])
        scenario["run"]["seed"] = int(row["run.seed"])
        _check_detector_cells(row, scenario)
    jump = done.summary["detectors"]["jump"]
    assert jump["alarms"] == sum(int(r["detectors.jump.alarms"]) for r in rows)
    rates = [float(r["detectors.jump.alarm_rate"]) for r in rows]
    assert jump["alarm_rate"]["mean"] == pytest.approx(np.mean(rates), rel=1e-12)
    assert (tmp_path / "fields.png").exists()


def test_a_sweep_draws_a_noise_field_by_its_dotted_path(toy, tmp_path):
    base = noisy_lqr()
    sweep = sweep_from_dict(
        {"seed": 5, "random": {"n": 2, "world.noise.sigma_db": {"low": 0.2, "high": 2.0}}},
        base=base,
    )
    run_sweep(sweep, tmp_path, workers=1, plots=False)
    for i, row in enumerate(_rows(tmp_path)):
        sigma = float(row["world.noise.sigma_db"])
        assert 0.2 <= sigma < 2.0
        scenario = json.loads(json.dumps(base))
        scenario["world"]["noise"]["sigma_db"] = sigma
        scenario["run"]["seed"] = case_seed(5, i)  # each case's own seed
        _check_detector_cells(row, scenario)


def test_a_sweep_without_detectors_keeps_its_columns(tmp_path):
    sweep = sweep_from_dict(
        {"grid": {"run.seed": [1]}}, base=load_scenario("paper-lqr").applied_dict()
    )
    assert sweep.columns == [
        "case",
        "run.seed",
        "stages",
        "terminated",
        "all_plausible",
        "producer_goal_error",
        "belief_error",
        "reason",
        "outcome",
        "producer_goal_reached",
    ]
    done = run_sweep(sweep, tmp_path, workers=1, plots=False)
    assert "detectors" not in done.summary and _rows(tmp_path)[0]["stages"] == "31"


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"grid": {"detectors.0.name": ["a", "b"]}}, "the detectors' names and kinds"),
        ({"grid": {"world": [{"noise": {"kind": "none"}}]}}, "'world' is a table"),
        (
            {"seed": 1, "random": {"n": 2, "world.noise": {"low": 0.0, "high": 1.0}}},
            "'world.noise' is a table, not a field",
        ),
    ],
)
def test_a_sweep_refuses_what_it_cannot_vary(toy, table, message):
    from illusion.errors import ScenarioError

    with pytest.raises(ScenarioError, match=message):
        sweep_from_dict(table, base=noisy_lqr())


def test_nan_is_never_a_threshold():
    curve = roc_curve(np.array([1.0, np.nan, 2.0]), np.array([np.nan, 3.0]))
    assert all(math.isfinite(t) for t in curve.threshold) and curve.auc == 1.0


def test_the_sweep_command_reads_noise_tables_and_prints_the_alarms(toy, tmp_path, capsys):
    write_scenario(tmp_path, noisy_lqr())
    noises = [{"kind": "log-normal", "sigma_db": 0.5}, {"kind": "log-normal", "sigma_db": 1.5}]
    sweep = tmp_path / "noise.toml"
    sweep.write_text(
        dumps({"scenario": "scenario.toml", "grid": {"world.noise": noises, "run.seed": [1, 2]}})
    )
    out = tmp_path / "out"
    argv = ["sweep", str(sweep), "--out", str(out), "--workers", "1", "--quiet", "--no-plots"]
    assert main(argv) == 0
    rows = _rows(out)
    assert [json.loads(r["world.noise"]) for r in rows] == [noises[0]] * 2 + [noises[1]] * 2
    alarms = sum(int(r["detectors.jump.alarms"]) for r in rows)
    alarmed = sum(int(r["detectors.jump.alarms"]) > 0 for r in rows)
    # pooled: alarms / stages tested, each row's stages tested = its alarms / its rate
    assert alarmed == 4
    tested = sum(
        int(r["detectors.jump.alarms"]) / float(r["detectors.jump.alarm_rate"]) for r in rows
    )
    rate = alarms / tested
    line = f"jump: {alarms} alarms, in {alarmed} of 4 cases run, pooled alarm rate {rate:.4g} per"
    assert line in capsys.readouterr().out
    assert main(argv) == 0  # resumed: every row read back and checked
    text = (out / "results.csv").read_text().splitlines(keepends=True)
    cells = next(csv.reader([text[1]]))
    column = next(csv.reader([text[0]])).index("detectors.jump.alarm_rate")
    cells[column] = "1.5"  # not a rate
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerow(cells)
    text[1] = buffer.getvalue()
    (out / "results.csv").write_text("".join(text))
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "line 2: case" in err and "detectors.jump.alarm_rate is '1.5'" in err


def test_a_sweep_varies_every_noise_field(toy):
    grid = {
        "world.motion_noise": [0.0, 0.1],
        "receiver.process_noise": [0.05, 0.2],
        "receiver.noise": [{"kind": "log-normal", "sigma_db": 2.0}],
        "detectors.0.false_alarm": [0.01],
    }
    sweep = sweep_from_dict({"grid": grid}, base=noisy_lqr())
    assert len(sweep) == 4
    d = sweep.scenario_dict(3)
    assert (d["world"]["motion_noise"], d["receiver"]["process_noise"]) == (0.1, 0.2)
    assert d["receiver"]["noise"] == {"kind": "log-normal", "sigma_db": 2.0}
    assert d["detectors"][0]["false_alarm"] == 0.01
    assert d["run"]["seed"] == case_seed(None, 3)  # each case its own seed
    scenario = scenario_from_dict(d, warn=False)  # a valid scenario
    assert scenario.to_dict()["receiver"]["noise"]["sigma_db"] == 2.0


# --- the calibration cache's warning passes through the study's checks -------------------


def _cusum_study_scene(**run) -> dict:
    """noisy_lqr with a CUSUM detector (calibrated by simulation, cached on disk) and an
    LQR producer carrying a ``horizon`` it ignores (a field warning at every validation)."""
    data = noisy_lqr([{"kind": "cusum", "false_alarm": 0.1}], max_stages=10, **run)
    data["producer"]["horizon"] = 5
    return data


def _poison_the_cache(tmp_path: Path) -> Path:
    """Build the study once (its CUSUM threshold computed and written to the disk cache),
    then set the entry's threshold to -1 and forget the process's copy (a new process)."""
    from illusion.detectors import calibration

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        roc_study(_cusum_study_scene(), 1)
    (path,) = (tmp_path / "cache" / "detectors").glob("*.json")
    entry = json.loads(path.read_text())
    entry["threshold"] = -1.0
    path.write_text(json.dumps(entry))
    calibration._THRESHOLDS.clear()
    return path


@pytest.fixture
def own_cache(tmp_path, monkeypatch):
    from illusion.detectors import calibration

    monkeypatch.setenv("ILLUSION_CACHE", str(tmp_path / "cache"))
    calibration.clear_cache()
    yield
    calibration.clear_cache()


def test_the_study_passes_the_calibration_caches_warning_on_once(own_cache, tmp_path):
    """Was: ``_check_arms`` ignored every ScenarioWarning while building the arms' parts, so
    a damaged cache entry was replaced without the one warning the cache promises (its
    CalibrationCacheWarning is a ScenarioWarning). Now that one is passed on, once for both
    arms; the field warnings of validating the arms again are still not repeated."""
    from illusion.detectors.calibration import CalibrationCacheWarning
    from illusion.errors import ScenarioWarning

    path = _poison_the_cache(tmp_path)
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        study = roc_study(_cusum_study_scene(), 1)
    cache = [str(w.message) for w in record if issubclass(w.category, CalibrationCacheWarning)]
    assert cache == [
        f"{path}: calibration cache entry of the 'cusum' detector 'cusum' not used: threshold "
        "-1.0 is below 0, the least value of the statistic; recomputed and replaced"
    ]
    fields = [
        str(w.message)
        for w in record
        if issubclass(w.category, ScenarioWarning)
        and not issubclass(w.category, CalibrationCacheWarning)
    ]
    assert len(fields) == 1 and "producer.horizon" in fields[0]  # the load's, not the arms'
    assert json.loads(path.read_text())["threshold"] > 0  # replaced
    assert study.runs == 1


def test_illusion_roc_prints_the_calibration_caches_warning_once(own_cache, tmp_path, capsys):
    path = _poison_the_cache(tmp_path)
    file = write_scenario(tmp_path, _cusum_study_scene())
    argv = ["roc", str(file), "--runs", "1", "--out", str(tmp_path / "roc"), "--workers", "1"]
    assert main([*argv, "--quiet"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert [line for line in err if "calibration cache entry" in line] == [
        f"warning: {path}: calibration cache entry of the 'cusum' detector 'cusum' not used: "
        "threshold -1.0 is below 0, the least value of the statistic; recomputed and replaced"
    ]
