"""A sweep's outputs: byte-identical between identical runs; maps that show every varied field
(one row of facets per grid point, per-case producer goals); integer ticks for counts; the
run's goal radius and its producer_goal_reached."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from illusion.sweeps.command import load_sweep, run_sweep
from illusion.sweeps.plots import (
    figure_distributions,
    figure_fields,
    figure_map,
    numeric_columns,
)
from illusion.sweeps.summary import load_results

from .test_sweep import rows_by_case, write_sweep

#: 2 gains x 10 draws of the start and of the producer's goal = 20 cases.
FACETED = {
    "seed": 3,
    "grid": {"receiver.gain": [0.3, 0.5]},
    "random": {
        "n": 10,
        "receiver.start": {"low": [-20.0, -20.0], "high": [60.0, 60.0]},
        "producer.goal": {"low": [-10.0, -10.0], "high": [10.0, 10.0]},
    },
}


@pytest.fixture(scope="module")
def faceted(tmp_path_factory):
    """The FACETED sweep, run once in this process: (sweep, its folder)."""
    folder = tmp_path_factory.mktemp("faceted")
    sweep = load_sweep(write_sweep(folder, FACETED))
    run_sweep(sweep, folder / "out", workers=1, plots=False)
    return sweep, folder / "out"


def _csv(path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def test_two_identical_sweeps_write_identical_bytes(tmp_path):
    file = write_sweep(tmp_path, FACETED)
    sweep = load_sweep(file)
    for name in ("a", "b"):
        run_sweep(sweep, tmp_path / name, workers=1)
    files = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert {"map.svg", "fields.svg", "distributions.svg", "map.png", "summary.json"} <= set(files)
    assert files == sorted(p.name for p in (tmp_path / "b").iterdir())
    for name in files:
        a, b = (tmp_path / "a" / name).read_bytes(), (tmp_path / "b" / name).read_bytes()
        assert a == b, name
    assert b"<dc:date>" not in (tmp_path / "a" / "map.svg").read_bytes()
    # A pool writes the rows in completion order; the rows, the summary and the figures
    # (computed from the rows sorted by case) are the same.
    run_sweep(sweep, tmp_path / "pool", workers=2, batch_size=3)
    assert rows_by_case(tmp_path / "pool" / "results.csv") == rows_by_case(
        tmp_path / "a" / "results.csv"
    )
    for name in ("summary.json", "map.svg", "fields.svg", "distributions.svg", "map.png"):
        assert (tmp_path / "pool" / name).read_bytes() == (tmp_path / "a" / name).read_bytes()


def _points(ax, label_start: str) -> np.ndarray:
    for c in ax.collections:
        if str(c.get_label()).startswith(label_start):
            return np.asarray(c.get_offsets())
    return np.empty((0, 2))


def test_map_has_one_row_per_grid_point_and_each_case_s_producer_goal(faceted):
    sweep, out = faceted
    rows = _csv(out / "results.csv")
    results = load_results(out / "results.csv", numeric_columns(sweep))
    fig = figure_map(results, sweep)
    axes = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]
    assert len(axes) == 2 * 3  # two grid points, three panels each
    for r, gain in enumerate(("0.3", "0.5")):
        mine = [row for row in rows if row["receiver.gain"] == gain]
        assert len(mine) == 10
        ax = axes[3 * r]
        assert ax.get_title().startswith(f"receiver.gain = {gain}: outcome")
        starts = sorted((float(m["receiver.start.0"]), float(m["receiver.start.1"])) for m in mine)
        drawn = np.concatenate(
            [np.asarray(c.get_offsets()) for c in ax.collections if "(" in str(c.get_label())
             and "per case" not in str(c.get_label())]
        )  # fmt: skip
        assert sorted(map(tuple, drawn.tolist())) == starts  # this facet's cases, no others
        goals = sorted((float(m["producer.goal.0"]), float(m["producer.goal.1"])) for m in mine)
        per_case = _points(ax, "producer goal")
        assert sorted(map(tuple, per_case.tolist())) == goals


def _integer_ticks(values) -> bool:
    values = np.asarray(values, dtype=float)
    return values.size > 0 and bool(np.all(values == np.round(values)))


def test_counts_have_integer_ticks(faceted):
    sweep, out = faceted
    results = load_results(out / "results.csv", numeric_columns(sweep))
    fig = figure_distributions(results, sweep)
    fig.draw_without_rendering()
    for ax in fig.axes:
        assert _integer_ticks(ax.get_yticks()), ax.get_xlabel()  # cases
    assert _integer_ticks(fig.axes[0].get_xticks())  # stages
    fig = figure_map(results, sweep)
    fig.draw_without_rendering()
    bars = [ax for ax in fig.axes if ax.get_label() == "<colorbar>" and ax.get_ylabel() == "stages"]
    assert len(bars) == 2
    for bar in bars:
        assert _integer_ticks(bar.get_yticks())


def test_fields_figure_has_a_panel_per_varied_field(faceted):
    sweep, out = faceted
    results = load_results(out / "results.csv", numeric_columns(sweep))
    fig = figure_fields(results, sweep)
    labels = [ax.get_xlabel() for ax in fig.axes if ax.get_visible()]
    assert labels == ["receiver.gain", "producer.goal.0", "producer.goal.1"]
    rows = _csv(out / "results.csv")
    xs = np.concatenate([np.asarray(c.get_offsets())[:, 0] for c in fig.axes[1].collections])
    assert sorted(xs) == sorted(float(r["producer.goal.0"]) for r in rows)


def test_goal_radius_sets_the_cases_run_goal_radius(tmp_path):
    radius = 0.0042
    file = write_sweep(tmp_path, {**FACETED, "goal_radius": radius})
    sweep = load_sweep(file)
    for i in (0, 7, 19):
        assert sweep.scenario_dict(i)["run"]["goal_radius"] == radius
    out = tmp_path / "out"
    run_sweep(sweep, out, workers=1, plots=False)
    rows = _csv(out / "results.csv")
    summary = json.loads((out / "summary.json").read_text())
    reached = [r for r in rows if r["stages"] and float(r["producer_goal_error"]) < radius]
    assert 0 < len(reached) < len(rows)  # the radius splits the cases
    assert summary["producer_goal_reached"] == len(reached)
    assert summary["goal_radius"] == radius
    if "producer_goal_reached" in rows[0]:  # the run's own column, when run.py provides it
        assert [r["producer_goal_reached"] == "true" for r in rows] == [r in reached for r in rows]
    # Without a top-level goal_radius, the base scenario's run.goal_radius is the sweep's.
    plain = load_sweep(write_sweep(tmp_path, FACETED, name="plain"))
    assert plain.goal_radius == plain.base["run"]["goal_radius"] == 0.01
