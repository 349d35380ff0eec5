"""Shared fixtures: the paper's example as a plain dictionary, to vary per test."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"

PAPER_TOWERS = [[-5.0, -5.0], [50.0, 10.0], [20.0, 60.0]]

PAPER_LQR = {
    "name": "paper-lqr",
    "towers": {"positions": PAPER_TOWERS, "calibration": [1.0, 1.0, 1.0]},
    "receiver": {"model": "simple", "gain": 0.3, "goal": [40.0, 40.0], "start": [20.0, 30.0]},
    "producer": {"policy": "lqr", "goal": [0.0, 0.0], "Q": [1, 1, 1, 1], "R": [1, 1]},
    "run": {"tolerance": 0.005, "max_stages": 1000},
}


@pytest.fixture
def own_calibration_cache(tmp_path, monkeypatch):
    """A disk cache of calibrated thresholds of the test's own (``$ILLUSION_CACHE``) and an
    empty in-process one, before and after."""
    from illusion.detectors import calibration

    monkeypatch.setenv("ILLUSION_CACHE", str(tmp_path / "cache"))
    calibration.clear_cache()
    yield
    calibration.clear_cache()


@pytest.fixture
def paper_lqr() -> dict:
    return copy.deepcopy(PAPER_LQR)


def paper_lqr_with(**sections) -> dict:
    """The paper's LQR example as loaded (the fields that apply), with some sections
    changed: a dict updates the section, anything else (a list of detectors) replaces it."""
    from illusion import load_scenario

    data = load_scenario("paper-lqr").applied_dict()
    for section, fields in sections.items():
        if isinstance(fields, dict):
            data[section].update(fields)
        else:
            data[section] = fields
    return data
