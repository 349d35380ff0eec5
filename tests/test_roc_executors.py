"""``illusion roc`` end to end with a built-in detector: the paper's LQR against a Kalman
receiver and a chi-square test, on every executor of the sweeps.

* In this process, on a local pool of 2 and on a Dask LocalCluster: the same results.csv rows
  and byte-identical roc.json.
* roc.json's AUC is scipy's Mann-Whitney U over the chi-square statistics of the runs
  simulated here one by one; the honest statistics are the innovation's NIS under a matched
  filter, whose per-stage alarm rate at the detector's own threshold is checked against
  the binomial spread of its false-alarm rate.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import binom, chi2, mannwhitneyu

from illusion import load_scenario, scenario_from_dict, simulate
from illusion.cli import main
from illusion.sweeps.spec import case_seed

from .test_roc import write_scenario
from .test_sweep import rows_by_case

RUNS = 6
ALPHA = 1e-3


def kalman_lqr() -> dict:
    """The paper's LQR against a Kalman receiver in a log-normal world, chi-square alpha 1e-3."""
    d = load_scenario("paper-lqr").applied_dict()
    d["world"]["noise"] = {"kind": "log-normal", "sigma_db": 1.0}
    d["world"]["motion_noise"] = 0.05
    d["receiver"]["model"] = "kalman"
    d["receiver"]["process_noise"] = 0.05
    d["run"]["tolerance"] = 0.5
    d["detectors"] = [{"kind": "chi-square", "false_alarm": ALPHA}]
    return d


def _direct(data: dict, runs: int) -> tuple[np.ndarray, np.ndarray, list]:
    """The pooled chi-square statistics of both arms, simulated here; the attacked runs."""
    arms, attacked = [], []
    for producer in ({"policy": "none", "goal": data["producer"]["goal"]}, data["producer"]):
        values = []
        for i in range(runs):
            d = json.loads(json.dumps(data))
            d["producer"] = producer
            d["run"]["seed"] = case_seed(data["run"]["seed"], i)
            run = simulate(scenario_from_dict(d, warn=False))
            values.append(run.statistics["chi-square"])
            if producer is data["producer"]:
                attacked.append(run)
        pooled = np.concatenate(values)
        arms.append(pooled[~np.isnan(pooled)])
    return arms[0], arms[1], attacked


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    folder = tmp_path_factory.mktemp("roc")
    file = write_scenario(folder, kalman_lqr())
    out = folder / "serial"
    argv = ["roc", str(file), "--runs", str(RUNS), "--out", str(out), "--workers", "1"]
    assert main([*argv, "--quiet"]) == 0
    return file, out


def test_the_paper_lqr_is_caught_by_chi_square(serial):
    _, out = serial
    doc = json.loads((out / "roc.json").read_text())["chi-square"]
    neg, pos, attacked = _direct(kalman_lqr(), RUNS)
    u = mannwhitneyu(pos, neg).statistic
    assert doc["auc"] == pytest.approx(u / (pos.size * neg.size), rel=1e-12)
    assert doc["auc"] > 0.5
    # Every attacked run is caught, at its second stage (the first with an innovation).
    assert all(run.detectors["chi-square"]["first_alarm"] == 2 for run in attacked)
    # Honest stages: the NIS of a matched filter is chi-square(3); alarms above its
    # 1 - alpha quantile within the binomial spread of alpha.
    threshold = chi2.ppf(1 - ALPHA, df=3)
    assert attacked[0].detectors["chi-square"]["threshold"] == pytest.approx(threshold, rel=1e-9)
    alarms = int(np.sum(neg > threshold))
    assert alarms <= binom.ppf(1 - 1e-6, neg.size, ALPHA)


@pytest.mark.parametrize(
    "executor", [["--workers", "2"], ["--scheduler", "local", "--workers", "2"]]
)
def test_every_executor_gives_the_same_roc(serial, tmp_path, executor):
    file, reference = serial
    out = tmp_path / "roc"
    argv = ["roc", str(file), "--runs", str(RUNS), "--out", str(out), *executor, "--quiet"]
    assert main(argv) == 0
    assert (out / "roc.json").read_bytes() == (reference / "roc.json").read_bytes()
    assert rows_by_case(out / "results.csv") == rows_by_case(reference / "results.csv")
