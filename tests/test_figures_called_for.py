"""The figures a scenario calls for: ``illusion run`` draws the detector panels of a run with
detectors, a tracking run's reference above its paths and the transmitters' limits on the
intensities; no text of any shipped scenario's figures leaves its figure; a small action among
far towers is framed on the action; ``reach.png`` has labelled axes, the goal markers of every
other map, and says an empty set."""

from __future__ import annotations

import copy
import dataclasses
import json
import struct
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.text import Annotation, Text

from illusion import load_scenario, scenario_from_dict, simulate
from illusion.cli import main
from illusion.viz import plots
from illusion.viz.animate import _scene as animation_scene
from illusion.viz.plots import figure_run, figure_scene, figures, plain_text
from illusion.viz.reach import figure_reach

from .conftest import SCENARIOS

SHIPPED = sorted(p.stem for p in SCENARIOS.glob("*.toml"))


# --- what is drawn where ----------------------------------------------------------------------


def drawn_texts(fig: Figure) -> list[tuple[Text, object]]:
    """Every text the figure draws (visible, not empty, an annotation only when its point is
    in view), with its window extent in pixels, recorded while the figure is laid out and
    drawn: tick labels of ticks outside the view exist but are never drawn, so they are not
    counted."""
    seen = []
    original = Text.draw

    def record(self, renderer):
        original(self, renderer)
        if not self.get_visible() or not self.get_text().strip():
            return
        if isinstance(self, Annotation) and not self._check_xy(renderer):
            return
        seen.append((self, self.get_window_extent(renderer)))

    Text.draw = record
    try:
        with plain_text():
            fig.draw_without_rendering()
    finally:
        Text.draw = original
    return seen


def outside_figure(fig: Figure) -> list[tuple[str, tuple[int, ...]]]:
    """The drawn texts whose extent is not inside the figure's canvas (half a pixel spare)."""
    width, height = fig.bbox.width, fig.bbox.height
    return [
        (text.get_text()[:60], tuple(round(v) for v in (e.x0, e.y0, e.x1, e.y1)))
        for text, e in drawn_texts(fig)
        if e.x0 < -0.5 or e.y0 < -0.5 or e.x1 > width + 0.5 or e.y1 > height + 0.5
    ]


def _artists(fig: Figure, gid: str) -> list:
    return [
        a
        for ax in fig.axes
        for a in (*ax.lines, *ax.patches, *ax.collections, *ax.texts)
        if a.get_gid() == gid
    ]


def _one(fig: Figure, gid: str):
    found = _artists(fig, gid)
    assert len(found) == 1, (gid, len(found))
    return found[0]


def test_the_checker_finds_a_clipped_label():
    """Axes reaching the canvas's bottom left corner have their tick and axis labels
    outside it; their title, above them, is inside."""
    fig = Figure(figsize=(4, 3))
    ax = fig.add_axes((0.0, 0.0, 1.0, 0.8))  # placed by hand: no layout engine
    ax.set_xlabel("outside below")
    ax.set_ylabel("outside left")
    ax.set_title("inside")
    clipped = [text for text, _ in outside_figure(fig)]
    assert "outside below" in clipped and "outside left" in clipped
    assert "inside" not in clipped
    laid_out = Figure(figsize=(4, 3), layout="constrained")
    laid_out.add_subplot().set(xlabel="below", ylabel="left", title="above")
    assert outside_figure(laid_out) == []


@pytest.mark.parametrize("name", SHIPPED)
def test_no_text_of_a_shipped_scenarios_figures_leaves_the_figure(name):
    """Every figure of each shipped scenario's run and its animation's last frame (before:
    noise-sight's trajectory drew its x_2 label 6 pixels left of the canvas)."""
    run = simulate(load_scenario(name))
    animation, _, update = animation_scene(run)
    update(len(run.positions) - 1)  # the last frame: the longest title
    for stem, fig in {**figures(run), "animation": animation}.items():
        assert len(drawn_texts(fig)) > 10, stem
        assert outside_figure(fig) == [], stem


# --- illusion run: the detector panels --------------------------------------------------------


def _short_copy(name: str, stages: int, folder: Path) -> Path:
    """The shipped scenario NAME with ``max_stages = stages``, written into ``folder``."""
    text = (SCENARIOS / f"{name}.toml").read_text()
    assert "max_stages = 1000" in text
    path = folder / f"{name}.toml"
    path.write_text(text.replace("max_stages = 1000", f"max_stages = {stages}"))
    return path


def _png_size(path: Path) -> tuple[int, int]:
    """Width and height from the PNG's IHDR chunk."""
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR"
    return struct.unpack(">II", head[16:24])


@pytest.fixture
def saved(monkeypatch) -> dict[str, Figure]:
    """The figures the commands save, by file name (the package's one saver, spied on)."""
    figs: dict[str, Figure] = {}
    real = plots.save_figure

    def spy(fig, path, **kwargs):
        figs[Path(path).name] = fig
        real(fig, path, **kwargs)

    monkeypatch.setattr(plots, "save_figure", spy)
    return figs


def test_run_draws_the_detector_panels_of_a_scenario_with_detectors(tmp_path, saved):
    scenario = _short_copy("noise-naive", 8, tmp_path)
    out = tmp_path / "run"
    assert main(["run", str(scenario), "--out", str(out), "--quiet"]) == 0
    doc = json.loads((out / "run.json").read_text())
    fig = saved["trajectory.png"]
    names = list(doc["detectors"])
    assert names == ["chi-square", "window"]
    for i, name in enumerate(names, 1):
        values = np.array([np.nan if v is None else v for v in doc["trajectory"]["detector"][name]])
        np.testing.assert_array_equal(_one(fig, f"statistic-{i}").get_ydata(), values)
        threshold = doc["detectors"][name]["threshold"]
        assert list(_one(fig, f"threshold-{i}").get_ydata()) == [threshold, threshold]
        alarms = [k for k, v in enumerate(values, 1) if np.isfinite(v) and v > threshold]
        assert len(alarms) == doc["detectors"][name]["alarms"] > 0  # the run's own count
        np.testing.assert_array_equal(_one(fig, f"alarms-{i}").get_xdata(), alarms)
    # The file written holds them: 5.6 in of map and signals, 2 in a panel, 0.4 of title.
    assert _png_size(out / "trajectory.png") == (11 * 150, round((5.6 + 2 * 2.0 + 0.4) * 150))
    assert outside_figure(fig) == []


def test_a_run_without_detectors_draws_no_detector_panel(tmp_path, saved):
    out = tmp_path / "run"
    assert main(["run", str(_short_copy("paper-lqr", 5, tmp_path)), "--out", str(out)]) == 0
    assert not json.loads((out / "run.json").read_text())["detectors"]
    assert len(saved["trajectory.png"].axes) == 3
    assert _png_size(out / "trajectory.png") == (11 * 150, round(5.6 * 150))


# --- a tracking run's reference ---------------------------------------------------------------


@pytest.fixture(scope="module")
def tracking():
    """paper-mpc-motion-aware following a bent line from its start, 12 stages."""
    data = load_scenario("paper-mpc-motion-aware").to_dict()
    start = np.array(data["receiver"]["start"])
    bend = [start + np.array([k, 0.0]) for k in range(6)]
    bend += [start + np.array([5.0, k]) for k in range(1, 8)]
    data["producer"]["reference"] = np.array(bend).tolist()
    del data["producer"]["goal"]  # a reference's producer goal is its last point
    data["run"]["max_stages"] = 12
    return simulate(scenario_from_dict(data, warn=False)), np.array(bend)


def test_the_reference_is_drawn_above_the_paths_and_within_the_view(tracking):
    run, bend = tracking
    fig = figure_run(run)
    reference = _one(fig, "reference")
    np.testing.assert_array_equal(reference.get_xydata(), bend)
    assert reference.get_visible() and reference.get_alpha() in (None, 1.0)
    assert reference.get_linewidth() > 0 and reference.get_linestyle() == "--"
    ax = reference.axes
    below = [_one(fig, "position"), _one(fig, "istate"), *ax.patches]
    assert all(reference.get_zorder() > a.get_zorder() for a in below)
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    assert np.all((x0 < bend[:, 0]) & (bend[:, 0] < x1) & (y0 < bend[:, 1]) & (bend[:, 1] < y1))
    # In each panel of the scene, above the faint paths, and in the animation.
    scene = figure_scene(run)
    for k in plots.default_stages(run):
        line = _one(scene, f"reference-{k}")
        paths = [a for a in line.axes.lines if a.get_gid() in ("position-path", "istate-path")]
        assert len(paths) == 2 and all(line.get_zorder() > p.get_zorder() for p in paths)
    animation, _, _ = animation_scene(run)
    line = _one(animation, "reference")
    paths = [p for p in line.axes.lines if p.get_label().startswith(("position", "I-state"))]
    assert len(paths) == 2 and all(line.get_zorder() > p.get_zorder() for p in paths)


# --- the transmitters' limits -----------------------------------------------------------------


@pytest.fixture(scope="module")
def limited():
    data = load_scenario("limits-mpc").to_dict()
    data["run"]["max_stages"] = 15
    return simulate(scenario_from_dict(data, warn=False))


def _legend_texts(ax) -> list[str]:
    return [t.get_text() for t in ax.get_legend().get_texts()]


def test_the_intensity_plot_draws_the_transmitter_limits(limited):
    # limits-mpc.toml: limits = {max = 5.0, rate = 0.5}, calibration 1 for every tower.
    fig = figure_run(limited)
    line = _one(fig, "limit-max")
    assert list(line.get_ydata()) == [5.0, 5.0]
    assert not _artists(fig, "limit-min")  # min 0: no lower limit
    texts = _legend_texts(line.axes)
    assert any("max 5 $s_c$" in t and "respected" in t for t in texts)
    assert any("<= 0.5 $s_c$ per stage" in t for t in texts)
    assert limited.limits_respected is True
    # Every intensity drawn is within them: the line is where the intensities stop.
    assert np.max(limited.intensities) <= 5.0 * (1 + 1e-9)
    assert outside_figure(fig) == []


def test_limits_of_towers_of_different_calibrations_are_one_line_per_tower(limited):
    scenario = copy.deepcopy(limited.scenario)
    scenario["world"] = {**scenario.get("world", {}), "calibration": [1.0, 2.0, 0.5]}
    scenario["producer"]["limits"] = {"min": 0.5, "max": 4.0}
    fig = figure_run(dataclasses.replace(limited, scenario=scenario))
    for i, sc in enumerate([1.0, 2.0, 0.5], 1):
        assert list(_one(fig, f"limit-max-{i}").get_ydata()) == [4.0 * sc] * 2
        assert list(_one(fig, f"limit-min-{i}").get_ydata()) == [0.5 * sc] * 2
        assert _one(fig, f"limit-max-{i}").get_color() == plots.tower_colour(i - 1)
    assert not _artists(fig, "limit-rate")


def test_a_run_without_limits_draws_none():
    data = load_scenario("paper-mpc").to_dict()
    data["run"]["max_stages"] = 3
    fig = figure_run(simulate(scenario_from_dict(data, warn=False)))
    assert not [a for ax in fig.axes for a in ax.lines if (a.get_gid() or "").startswith("limit")]


# --- framing: the stealth scene ---------------------------------------------------------------


def _action(run) -> np.ndarray:
    points = np.vstack([run.positions, run.istates, run.receiver_goal, run.producer_goal])
    return points[np.all(np.isfinite(points), axis=1)]


def test_the_stealth_scene_is_framed_on_the_action_and_points_at_its_towers():
    run = simulate(load_scenario("noise-stealth"))
    towers = np.array(run.scenario["towers"]["positions"])
    action = _action(run)
    field = float(np.max(np.ptp(np.vstack([action, towers]), axis=0)))  # 65 m
    moved = float(np.max(np.ptp(action, axis=0)))  # about 20 m
    assert moved < 0.5 * field
    for fig in (figure_run(run), figure_scene(run)):
        for ax in [a for a in fig.axes if a.get_xlabel() == "$x_1$"]:
            (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
            side = max(x1 - x0, y1 - y0)
            assert side < 0.6 * field and moved > 0.5 * side  # the action fills the frame
            assert np.all((x0 < action[:, 0]) & (action[:, 0] < x1))
            assert np.all((y0 < action[:, 1]) & (action[:, 1] < y1))
            for i, tower in enumerate(towers, 1):
                assert not (x0 <= tower[0] <= x1 and y0 <= tower[1] <= y1)
                (arrow,) = [t for t in ax.texts if t.get_gid() == f"tower-outside-{i}"]
                tip, tail = np.array(arrow.xy), np.array(arrow.xyann)
                assert x0 < tip[0] < x1 and y0 < tip[1] < y1  # on the frame's edge, inside
                step, to_tower = tip - tail, tower - tail
                # It points at the tower: parallel to, and in the direction of, tail -> tower.
                cross = step[0] * to_tower[1] - step[1] * to_tower[0]
                assert abs(cross) <= 1e-9 * np.linalg.norm(step) * np.linalg.norm(to_tower)
                assert step @ to_tower > 0
                (label,) = [t for t in ax.texts if t.get_gid() == f"tower-outside-label-{i}"]
                assert label.get_text() == f"$t^{{({i})}}$ at ({tower[0]:g}, {tower[1]:g})"
        assert outside_figure(fig) == []


def test_a_scene_whose_action_spans_the_towers_shows_every_tower():
    data = load_scenario("paper-lqr").to_dict()
    data["run"]["max_stages"] = 10
    run = simulate(scenario_from_dict(data, warn=False))
    towers = np.array(run.scenario["towers"]["positions"])
    ax = figure_run(run).axes[0]
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    assert np.all((x0 < towers[:, 0]) & (towers[:, 0] < x1))
    assert np.all((y0 < towers[:, 1]) & (towers[:, 1] < y1))
    assert not [t for t in ax.texts if (t.get_gid() or "").startswith("tower-outside")]


# --- reach.png --------------------------------------------------------------------------------


def _goal_style(line) -> tuple:
    return (line.get_marker(), line.get_color(), line.get_markersize(), line.get_mec())


def test_reach_png_has_axis_labels_and_the_goal_markers_of_every_map(tmp_path, saved):
    out = tmp_path / "reach"
    assert main(["reach", "paper-mpc-motion-aware", "--stages", "3", "--out", str(out)]) == 0
    fig = saved["reach.png"]
    (ax,) = fig.axes
    assert ax.get_xlabel() == "$x_1$" and ax.get_ylabel() == "$x_2$"
    doc = json.loads((out / "reach.json").read_text())
    ring = np.array(doc["vertices"] + doc["vertices"][:1])
    np.testing.assert_array_equal(_one(fig, "reachable").get_xydata(), ring)
    data = load_scenario("paper-mpc-motion-aware").to_dict()
    data["run"]["max_stages"] = 2
    run_map = figure_run(simulate(scenario_from_dict(data, warn=False)))
    for gid in ("receiver-goal", "producer-goal", "start"):
        assert _goal_style(_one(fig, gid)) == _goal_style(_one(run_map, gid)), gid
    np.testing.assert_array_equal(_one(fig, "receiver-goal").get_xydata(), [[40.0, 40.0]])
    np.testing.assert_array_equal(_one(fig, "producer-goal").get_xydata(), [[0.0, 0.0]])
    ours, theirs = _one(fig, "towers"), _one(run_map, "towers")
    np.testing.assert_array_equal(ours.get_sizes(), theirs.get_sizes())
    np.testing.assert_array_equal(ours.get_facecolor(), theirs.get_facecolor())
    assert not _artists(fig, "empty-set")
    assert outside_figure(fig) == []


def test_an_empty_reach_set_is_said_in_the_figure(tmp_path, saved):
    out = tmp_path / "reach"
    argv = ["reach", "paper-lqr-vs-advanced", "--stages", "3", "--believed-arrived"]
    assert main([*argv, "--out", str(out)]) == 0
    assert json.loads((out / "reach.json").read_text())["vertices"] == []
    fig = saved["reach.png"]
    (ax,) = fig.axes
    said = ax.title
    assert said.get_gid() == "empty-set"
    text = said.get_text().replace("\n", " ")
    assert text.startswith("empty set: ") and "3 stages" in text
    assert not _artists(fig, "reachable")
    assert ax.get_xlabel() == "$x_1$" and ax.get_ylabel() == "$x_2$"
    assert outside_figure(fig) == []


def test_an_empty_reach_set_shows_the_reason_given():
    from illusion.config.build import build_receiver
    from illusion.studies.reach import Reach

    scenario = load_scenario("paper-lqr-vs-advanced")
    receiver = build_receiver(scenario)
    empty = Reach(4, np.zeros((0, 2)), np.zeros((0, 4, 2)), True, False)
    fig = figure_reach(empty, receiver, np.array([20.0, 30.0]), [0, 0], title="t", reason="why")
    assert fig.axes[0].title.get_text() == "empty set: why"
    default = figure_reach(empty, receiver, np.array([20.0, 30.0]), [0, 0], title="t")
    assert "for 4 stages" in default.axes[0].title.get_text().replace("\n", " ")
