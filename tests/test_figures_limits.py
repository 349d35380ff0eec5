"""Figures at the limits of the input: thousands of towers, text the font cannot draw, huge
values. Each figure's cost is bounded (counted in artists and legend entries, not timed), and
no library warning leaks out."""

from __future__ import annotations

import copy
import dataclasses
import logging
import warnings

import numpy as np
import pytest
from matplotlib.legend import Legend
from matplotlib.patches import Circle
from matplotlib.text import Text

from illusion import Run, scenario_from_dict, simulate
from illusion.cli import main
from illusion.viz.animate import _scene, frames
from illusion.viz.plots import (
    MAX_DRAWN_TOWERS,
    MISSING_GLYPH,
    SensorExample,
    band,
    drawable,
    figures,
    save_all,
    sensor_example,
)

from .conftest import PAPER_LQR


def _towers_run(n: int, seed: int = 3) -> Run:
    """The paper's LQR run for 3 stages among ``n`` random towers in [-100, 100]^2."""
    data = copy.deepcopy(PAPER_LQR)
    rng = np.random.default_rng(seed)
    data["towers"] = {"positions": rng.uniform(-100, 100, (n, 2)).tolist()}
    data["run"]["max_stages"] = 3
    return simulate(scenario_from_dict(data))


def _draw_all(run: Run, tmp_path) -> tuple[dict, list]:
    """Every figure saved as a low-resolution PNG, and the warnings raised on the way."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        figs = figures(run)
        for stem, fig in figs.items():
            (path,) = save_all(fig, tmp_path / stem, ("png",), dpi=20)
            assert path.read_bytes()[:4] == b"\x89PNG"
        images = list(frames(run, max_frames=2))
    assert len(images) == 2
    return figs, [str(w.message) for w in caught]


def _census(figs: dict) -> dict[str, tuple[int, int]]:
    """Per figure: how many artists its axes hold (lines, patches, collections, texts; ticks
    aside, whose number follows the limits) and how many legend entries it shows."""
    out = {}
    for stem, fig in figs.items():
        entries = sum(len(legend.get_texts()) for legend in fig.findobj(Legend))
        drawn = sum(
            len(ax.lines) + len(ax.patches) + len(ax.collections) + len(ax.texts) for ax in fig.axes
        )
        out[stem] = (drawn, entries)
    return out


@pytest.fixture(scope="module")
def many(tmp_path_factory):
    """2000 towers (20 to compare with): the figures drawn, with their warnings."""
    runs = {n: _towers_run(n) for n in (20, 2000)}
    # Only 2000 towers are drawn (for the layout warning); what 20 hold is known when built.
    drawn = {20: (figures(runs[20]), []), 2000: _draw_all(runs[2000], tmp_path_factory.mktemp("t"))}
    return runs, drawn


def test_figures_of_2000_towers_cost_what_those_of_20_do(many):
    runs, drawn = many
    (figs20, warned20), (figs, warned) = drawn[20], drawn[2000]
    # No layout warning ("axes sizes collapsed to zero"), no other warning.
    assert warned == [] and warned20 == []  # (20 towers: not drawn, nothing to warn)
    # The same artists and legend entries for 2000 towers as for 20: bounded, whatever n.
    assert _census(figs) == _census(figs20)
    for stem, (_, entries) in _census(figs).items():
        assert entries <= MAX_DRAWN_TOWERS + 12, stem
    # Yet every tower is drawn, as one scatter of 2000 points.
    towers = np.array(runs[2000].scenario["towers"]["positions"])
    for ax in (figs["trajectory"].axes[0], *figs["scene"].axes):
        (scatter,) = [c for c in ax.collections if c.get_gid() == "towers"]
        np.testing.assert_array_equal(scatter.get_offsets(), towers)
        texts = [t.get_text() for t in ax.texts]
        labels = [t for t in texts if t.startswith("$t^{(") and " at (" not in t]
        assert labels == [f"$t^{{({i})}}$" for i in range(1, MAX_DRAWN_TOWERS + 1)]
        # The first towers outside the frame are marked on its edge, and only those.
        (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
        first = towers[:MAX_DRAWN_TOWERS]
        out = ~(
            (x0 <= first[:, 0]) & (first[:, 0] <= x1) & (y0 <= first[:, 1]) & (first[:, 1] <= y1)
        )
        marked = [t for t in texts if " at (" in t]
        assert marked == [
            f"$t^{{({i + 1})}}$ at ({first[i, 0]:.3g}, {first[i, 1]:.3g})"
            for i in np.flatnonzero(out)
        ]


def test_scene_circles_of_the_first_towers_only(many):
    runs, drawn = many
    run, scene = runs[2000], drawn[2000][0]["scene"]
    towers = np.array(run.scenario["towers"]["positions"])
    for ax in scene.axes:
        k = int(ax.get_title().split("$k = ")[1].split("$")[0])
        position = run.positions[k - 1]
        actual = [p for p in ax.patches if (p.get_gid() or "").startswith(f"actual-{k}-")]
        assert len(actual) == MAX_DRAWN_TOWERS
        for i, circle in enumerate(actual):
            assert isinstance(circle, Circle)
            np.testing.assert_allclose(circle.center, towers[i])
            distance = np.hypot(*(towers[i] - position))
            np.testing.assert_allclose(circle.radius, distance, rtol=1e-12)
    legend = [t.get_text() for t in scene.legends[0].get_texts()]
    assert any(f"towers 1..{MAX_DRAWN_TOWERS} of 2000" in t for t in legend)
    # The animation moves as many artists for 2000 towers as for 20.
    assert len(_scene(runs[2000])[1]) == len(_scene(runs[20])[1])


def test_intensities_beyond_the_first_towers_are_one_band(many):
    runs, drawn = many
    run, ax = runs[2000], drawn[2000][0]["signals"].axes[1]
    lines = [a for a in ax.lines if (a.get_gid() or "").startswith("intensity-")]
    assert [a.get_gid() for a in lines] == [
        "intensity-median",
        *(f"intensity-{i}" for i in range(1, MAX_DRAWN_TOWERS + 1)),
    ]
    rest = run.intensities[:, MAX_DRAWN_TOWERS:]
    median = lines[0].get_ydata()
    np.testing.assert_allclose(median, [np.median(row) for row in rest], rtol=1e-15)
    (fill,) = [c for c in ax.collections if c.get_gid() == "intensity-band"]
    vertices = np.vstack([p.vertices for p in fill.get_paths()])
    assert np.isclose(vertices[:, 1].min(), rest.min(), rtol=1e-12)
    assert np.isclose(vertices[:, 1].max(), rest.max(), rtol=1e-12)


def test_band_by_hand():
    values = np.array([[3.0, np.nan, 1.0, 2.0], [np.inf, 5.0, 4.0, np.nan], [np.nan] * 4])
    low, median, high = band(values)
    np.testing.assert_array_equal(low[:2], [1.0, 4.0])
    np.testing.assert_array_equal(median[:2], [2.0, 4.5])  # of (1, 2, 3) and (4, 5)
    np.testing.assert_array_equal(high[:2], [3.0, 5.0])
    assert np.all(np.isnan([low[2], median[2], high[2]]))


def _sensor_example_by_loop(run: Run) -> SensorExample:
    """The most shifted reading, one reading at a time (what the vectorised search replaces)."""
    towers = np.array(run.scenario["towers"]["positions"], dtype=float)
    calibration = run.scenario["towers"].get("calibration") or [1.0] * len(towers)
    best, best_shift = None, -1.0
    for j, position in enumerate(run.positions):
        for i, t in enumerate(towers):
            distance = float(np.hypot(*(t - position)))
            ex = SensorExample(
                float(calibration[i]),
                float(run.intensities[j, i]),
                distance,
                i + 1,
                j + 1,
                run.name,
            )
            shift = abs(ex.perceived_distance - distance)
            if np.isfinite(shift) and shift > best_shift:
                best, best_shift = ex, shift
    return best


@pytest.mark.parametrize("n", [3, 20])
def test_sensor_example_is_the_loops_most_shifted_reading(n):
    run = _towers_run(n, seed=n)
    fast, slow = sensor_example(run), _sensor_example_by_loop(run)
    assert (fast.tower, fast.stage) == (slow.tower, slow.stage)
    np.testing.assert_allclose(fast.actual_distance, slow.actual_distance, rtol=1e-12)
    assert fast.source == slow.source and fast.calibration == slow.calibration


# --- text the font cannot draw ----------------------------------------------------------------

NAME = "ünï😀 日本"


def test_drawable_replaces_only_what_the_font_lacks():
    # DejaVu Sans (matplotlib's default) has Latin-1 letters and this emoji, not CJK.
    assert drawable(NAME) == f"ünï😀 {MISSING_GLYPH * 2}"
    assert drawable("plain\ntwo lines") == "plain\ntwo lines"


def test_run_and_plot_of_a_name_the_font_cannot_draw_print_no_warning(tmp_path, capsys, caplog):
    scenario = tmp_path / "uni.toml"
    scenario.write_text(
        f'name = "{NAME}"\n[towers]\npositions = [[-5.0, -5.0], [50.0, 10.0], [20.0, 60.0]]\n'
        '[receiver]\nmodel = "simple"\ngain = 0.3\ngoal = [40.0, 40.0]\nstart = [20.0, 30.0]\n'
        '[producer]\npolicy = "lqr"\ngoal = [0.0, 0.0]\nQ = [1, 1, 1, 1]\nR = [1, 1]\n'
        "[run]\ntolerance = 0.005\nmax_stages = 2\n",
        encoding="utf-8",
    )
    out = tmp_path / "out"
    assert main(["run", str(scenario), "--out", str(out), "--quiet"]) == 0
    assert "warning" not in capsys.readouterr().err
    assert Run.load(out / "run.json").name == NAME
    figs = tmp_path / "figs"
    assert main(["plot", str(out / "run.json"), "--out", str(figs), "--formats", "png"]) == 0
    err = capsys.readouterr().err
    assert "warning" not in err and "lyph" not in err, err
    # The figures draw "??" for the two CJK characters; the animation warns no more.
    run = Run.load(out / "run.json")
    texts = [t.get_text() for fig in figures(run).values() for t in fig.findobj(Text)]
    assert any(t.startswith(f"ünï😀 {MISSING_GLYPH * 2}: ") for t in texts)
    with caplog.at_level(logging.WARNING), warnings.catch_warnings():
        warnings.simplefilter("error")
        assert len(list(frames(run, max_frames=2))) == 2
    assert not [r for r in caplog.records if "glyph" in r.getMessage()]


# --- huge values ------------------------------------------------------------------------------


def test_huge_positions_and_intensities_draw_without_overflow_warnings(tmp_path):
    """A run (made through the Python API) holding 1e308: no overflow warning, finite limits
    that still hold the towers."""
    data = copy.deepcopy(PAPER_LQR)
    data["run"]["max_stages"] = 4
    run = simulate(scenario_from_dict(data))
    positions, intensities = run.positions.copy(), run.intensities.copy()
    positions[2] = [1e308, positions[2, 1]]
    positions[3] = [-1e308, 1e308]
    intensities[1, 0] = -1e308
    huge = dataclasses.replace(run, positions=positions, intensities=intensities)
    figs, warned = _draw_all(huge, tmp_path)
    assert warned == [], warned
    towers = np.array(PAPER_LQR["towers"]["positions"])
    for ax in (figs["trajectory"].axes[0], *figs["scene"].axes):
        (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
        assert np.all(np.isfinite([x0, x1, y0, y1])) and np.isfinite(x1 - x0)
        assert np.isfinite(y1 - y0)
        assert x0 <= towers[:, 0].min() and towers[:, 0].max() <= x1
        assert y0 <= towers[:, 1].min() and towers[:, 1].max() <= y1
