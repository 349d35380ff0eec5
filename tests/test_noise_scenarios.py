"""The shipped scenarios beyond the paper: what their comments claim, and reproducibility."""

from __future__ import annotations

import json

import numpy as np
from scipy.stats import chi2

from illusion import load_scenario, simulate
from illusion.config.scenario import scenario_from_dict


def test_the_papers_lqr_is_caught_at_stage_2_by_the_chi_square_test():
    run = simulate(load_scenario("noise-lqr-vs-kalman"))
    det = run.detectors["chi-square"]
    assert det["first_alarm"] == 2
    assert det["threshold"] == chi2.ppf(1 - 1e-3, 3)
    # the stage-2 statistic, from the recorded innovation by hand
    belief = run.istate_values[1]
    nis = belief.innovation @ np.linalg.solve(belief.innovation_cov, belief.innovation)
    assert run.statistics["chi-square"][1] == nis > 10 * det["threshold"]


def test_naive_is_caught_and_stealth_is_not_on_the_same_seeds():
    for seed in range(3):
        naive, stealth = (
            simulate(
                scenario_from_dict(
                    {
                        **load_scenario(n).to_dict(),
                        "run": {**load_scenario(n).to_dict()["run"], "seed": seed},
                    },
                    warn=False,
                )
            )
            for n in ("noise-naive", "noise-stealth")
        )
        assert naive.detectors["chi-square"]["first_alarm"] == 2
        # the same world draws: the first stage (before any producer action) is the same
        np.testing.assert_array_equal(naive.positions[0], stealth.positions[0])
        np.testing.assert_array_equal(naive.istates[0], stealth.istates[0])
        tested = np.isfinite(stealth.statistics["chi-square"]).sum()
        assert stealth.detectors["chi-square"]["alarms"] <= max(1, 2e-3 * tested)
    assert simulate(load_scenario("noise-stealth")).producer_goal_reached


def test_same_seed_same_run_bit_for_bit():
    a = json.dumps(simulate(load_scenario("noise-stealth")).to_json(), sort_keys=True)
    b = json.dumps(simulate(load_scenario("noise-stealth")).to_json(), sort_keys=True)
    assert a == b


def test_check_builds_the_receiver(tmp_path, capsys):
    """`illusion check` refuses what `illusion run` would (a Kalman receiver that models no
    noise), exit 2 and one line naming the file and the field."""
    from illusion.cli import main

    path = tmp_path / "k.toml"
    path.write_text(
        "[towers]\npositions = [[-5.0, -5.0], [50.0, 10.0], [20.0, 60.0]]\n"
        '[receiver]\nmodel = "kalman"\ngain = 0.3\ngoal = [40.0, 40.0]\nstart = [20.0, 30.0]\n'
        "process_noise = 0.1\n"
    )
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err == (
        f"error: {path}: receiver.noise: the 'kalman' receiver needs a noise model: set "
        "[world] noise or [receiver] noise\n"
    )
