"""Figures, animation and the notebook side of ``Run``: what is drawn is the run's data."""

from __future__ import annotations

import copy
import json
import shutil
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from illusion import Run, scenario_from_dict, simulate
from illusion.cli import main
from illusion.io import write_json
from illusion.viz.animate import frame_rows, save_animation, write_animations
from illusion.viz.plots import (
    COLOURS,
    SensorExample,
    figure_run,
    figure_scene,
    figure_sensor_model,
    figure_signals,
    figures,
    save_all,
    sensor_example,
)

from .conftest import PAPER_LQR, SCENARIOS

TOWERS = np.array(PAPER_LQR["towers"]["positions"])


def _scenario(**receiver):
    data = copy.deepcopy(PAPER_LQR)
    data["receiver"].update(receiver)
    return scenario_from_dict(data)


@pytest.fixture(scope="module")
def lqr() -> Run:
    """The paper's first example: 31 stages, terminated."""
    return simulate(_scenario())


@pytest.fixture(scope="module")
def caught() -> Run:
    """LQR against the advanced receiver: 1 stage, the last I-state empty (a NaN row)."""
    return simulate(_scenario(model="advanced", disturbance=[[-1.0, 1.0], [-1.0, 1.0]]))


@pytest.fixture(scope="module")
def at_goal() -> Run:
    """A receiver that starts at its goal: 0 stages."""
    return simulate(_scenario(start=[40.0, 40.0]))


def _by_gid(ax, gid):
    found = [a for a in [*ax.lines, *ax.patches, *ax.collections] if a.get_gid() == gid]
    assert len(found) == 1, f"expected one artist {gid!r}, found {len(found)}"
    return found[0]


def _gids(ax, prefix, kind=object):
    return [
        a
        for a in [*ax.lines, *ax.patches]
        if isinstance(a, kind) and (a.get_gid() or "").startswith(prefix)
    ]


# --- the run figure ---------------------------------------------------------------------------


def test_run_figure_draws_the_runs_arrays(lqr):
    fig = figure_run(lqr)
    ax_path, ax_u, ax_s = fig.axes
    np.testing.assert_array_equal(_by_gid(ax_path, "position").get_xydata(), lqr.positions)
    np.testing.assert_array_equal(_by_gid(ax_path, "istate").get_xydata(), lqr.istates)
    assert _by_gid(ax_path, "position").get_color() == COLOURS["position"]
    assert _by_gid(ax_path, "istate").get_color() == COLOURS["istate"]
    for axis in (0, 1):
        line = _by_gid(ax_u, f"action-{axis + 1}")
        # Steps: u^p_k holds from stage k to k + 1, so the last action is drawn to stage 32.
        np.testing.assert_array_equal(line.get_xdata(), np.arange(1, 33))
        np.testing.assert_array_equal(line.get_ydata()[:-1], lqr.actions[:, axis])
    for i in range(3):
        line = _by_gid(ax_s, f"intensity-{i + 1}")
        np.testing.assert_array_equal(line.get_ydata(), lqr.intensities[:, i])
    assert ax_path.get_xlabel() == "$x_1$" and ax_path.get_ylabel() == "$x_2$"
    assert ax_s.get_xlabel() == "stage $k$" and ax_s.get_yscale() == "log"
    assert ax_path.get_aspect() == 1.0
    assert "31 stages, terminated" in fig.get_suptitle()


def test_run_figure_marks_an_empty_last_istate(caught, tmp_path):
    assert caught.stages == 1 and np.all(np.isnan(caught.istates[-1]))
    fig = figure_run(caught)
    ax_path = fig.axes[0]
    empty = _by_gid(ax_path, "istate-empty")
    np.testing.assert_array_equal(empty.get_xydata(), caught.positions[-1:])
    assert "stage 2" in empty.get_label()
    assert "1 stage," in fig.get_suptitle() and "empty" in fig.get_suptitle()
    save_all(fig, tmp_path / "caught", ("png",), dpi=20)  # draws without error
    assert (tmp_path / "caught.png").stat().st_size > 0


def test_run_figure_of_a_run_without_actions(at_goal):
    assert at_goal.stages == 0 and at_goal.terminated
    fig = figure_run(at_goal)
    ax_u = fig.axes[1]
    assert not _gids(ax_u, "action-")
    assert any("no producer action" in t.get_text() for t in ax_u.texts)
    # Every figure of this run (0 stages) is drawn by test_figures_edges.py ("0 stages").


# --- the scene (Fig. 1a) ----------------------------------------------------------------------


def test_scene_circles_pass_through_the_istate_and_the_position(lqr):
    fig = figure_scene(lqr)
    axes = [ax for ax in fig.axes if ax.get_title()]
    assert [ax.get_title().split(",")[0] for ax in axes] == [
        "stage $k = 1$",
        "stage $k = 16$",
        "stage $k = 32$",
    ]
    for ax, k in zip(axes, (1, 16, 32), strict=True):
        perceived = _gids(ax, f"perceived-{k}-", Circle)
        actual = _gids(ax, f"actual-{k}-", Circle)
        assert len(perceived) == len(actual) == 3
        iota, omega = lqr.istates[k - 1], lqr.positions[k - 1]
        for i, (p, a) in enumerate(zip(perceived, actual, strict=True)):
            np.testing.assert_allclose(p.center, TOWERS[i])
            # Computed here from the I-state alone: the circles of what the receiver measured
            # meet where it believes it is; the true distances meet where it is.
            np.testing.assert_allclose(p.radius, np.hypot(*(TOWERS[i] - iota)), rtol=1e-9)
            np.testing.assert_allclose(a.radius, np.hypot(*(TOWERS[i] - omega)), rtol=1e-12)
        np.testing.assert_allclose(_by_gid(ax, f"istate-{k}").get_xydata()[0], iota)
        np.testing.assert_allclose(_by_gid(ax, f"position-{k}").get_xydata()[0], omega)
        assert ax.get_aspect() == 1.0
    # Stage 1 is calibrated: what is seen is what is true.
    assert axes[0].get_title().endswith("= 0$")


def test_scene_of_a_caught_producer_shows_gate_and_rejected_point(caught):
    fig = figure_scene(caught)
    axes = [ax for ax in fig.axes if ax.get_title()]
    assert len(axes) == 2
    assert axes[1].get_title() == "stage $k = 2$: I-state empty"
    gate = _gids(axes[1], "gate-2", Rectangle)[0]
    iota_1 = caught.istates[0]
    np.testing.assert_allclose(gate.get_xy(), iota_1 - 1.0)
    np.testing.assert_allclose([gate.get_width(), gate.get_height()], [2.0, 2.0])
    rejected = _by_gid(axes[1], "rejected-2").get_xydata()[0]
    # The circles still meet, at the point the gate rejected (far outside iota_1 + Theta).
    assert np.max(np.abs(rejected - iota_1)) > 1.0
    for i, circle in enumerate(_gids(axes[1], "perceived-2-", Circle)):
        np.testing.assert_allclose(circle.radius, np.hypot(*(TOWERS[i] - rejected)), rtol=1e-6)
    assert not _gids(axes[0], "gate-")  # no gate at the first stage


def test_scene_rejects_a_stage_outside_the_run(lqr):
    with pytest.raises(ValueError, match=r"stage 33 is outside 1\.\.32"):
        figure_scene(lqr, stages=[33])


# --- the sensor model (Fig. 1b) ---------------------------------------------------------------


def test_sensor_model_marks_actual_and_perceived_distance():
    ex = SensorExample(calibration=2.0, source=0.5, actual_distance=3.0)
    ax = figure_sensor_model(ex).axes[0]
    r = 0.5 / (1 + 3.0**2)
    perceived = np.sqrt(2.0 / r - 1)
    np.testing.assert_allclose(_by_gid(ax, "actual-distance").get_xydata()[0], [3.0, r])
    np.testing.assert_allclose(_by_gid(ax, "perceived-distance").get_xydata()[0], [perceived, r])
    np.testing.assert_allclose(_by_gid(ax, "measured").get_ydata(), [r, r])
    model = _by_gid(ax, "model")
    d = model.get_xdata()
    np.testing.assert_allclose(model.get_ydata(), 2.0 / (1 + d**2))
    np.testing.assert_allclose(_by_gid(ax, "actual").get_ydata(), 0.5 / (1 + d**2))
    assert len(_gids(ax, "factor-")) == 4
    assert ax.get_xlabel() == "distance to the tower $d$" and ax.get_yscale() == "log"


def test_sensor_example_of_a_run_is_its_most_shifted_reading(lqr):
    ex = sensor_example(lqr)
    k, i = ex.stage - 1, ex.tower - 1
    np.testing.assert_allclose(ex.actual_distance, np.hypot(*(TOWERS[i] - lqr.positions[k])))
    # For the simple receiver the perceived distance is the distance to its I-state.
    np.testing.assert_allclose(
        ex.perceived_distance, np.hypot(*(TOWERS[i] - lqr.istates[k])), rtol=1e-9
    )
    shifts = np.abs(
        np.linalg.norm(TOWERS[None] - lqr.istates[:, None], axis=2)
        - np.linalg.norm(TOWERS[None] - lqr.positions[:, None], axis=2)
    )
    np.testing.assert_allclose(
        abs(ex.perceived_distance - ex.actual_distance), shifts.max(), rtol=1e-9
    )


# --- files ------------------------------------------------------------------------------------


def test_vector_files_are_valid_reproducible_and_atomic(caught, tmp_path):
    paths = save_all(figure_signals(caught), tmp_path / "signals")
    assert [p.name for p in paths] == ["signals.png", "signals.svg", "signals.pdf"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in paths)
    png, svg, pdf = (p.read_bytes() for p in paths)
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    root = ET.fromstring(svg)
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    assert root.findall(".//{http://www.w3.org/2000/svg}path")
    assert pdf.startswith(b"%PDF-") and pdf.rstrip().endswith(b"%%EOF")
    # No date in the vector files: the same figure gives the same bytes.
    again = save_all(figure_signals(caught), tmp_path / "again", ("svg", "pdf"))
    assert again[0].read_bytes() == svg and again[1].read_bytes() == pdf


# --- from a saved run.json --------------------------------------------------------------------


@pytest.mark.parametrize("name", ["lqr", "caught"])
def test_run_json_round_trip(name, request, tmp_path):
    run = request.getfixturevalue(name)
    write_json(tmp_path / "run.json", run.to_json())
    loaded = Run.load(tmp_path / "run.json")
    for field in (
        "positions",
        "istates",
        "actions",
        "intensities",
        "receiver_goal",
        "producer_goal",
    ):
        np.testing.assert_array_equal(getattr(loaded, field), getattr(run, field))
    assert loaded.to_json() == json.loads((tmp_path / "run.json").read_text())
    assert loaded.summary() == run.summary()
    assert repr(loaded) == repr(run)


def test_illusion_plot_rerenders_from_run_json(lqr, tmp_path, capsys):
    out = tmp_path / "run"
    write_json(out / "run.json", lqr.to_json())  # as `illusion run` writes it
    figs = tmp_path / "figs"
    assert main(["plot", str(out / "run.json"), "--out", str(figs), "--formats", "png"]) == 0
    stems = ["trajectory", "scene", "signals", "sensor-model"]
    assert sorted(p.name for p in figs.iterdir()) == sorted(f"{s}.png" for s in stems)
    # The figures of the loaded run draw exactly the simulated run's data.
    loaded = Run.load(out / "run.json")
    fig = figure_run(loaded)
    np.testing.assert_array_equal(_by_gid(fig.axes[0], "position").get_xydata(), lqr.positions)
    np.testing.assert_array_equal(_by_gid(fig.axes[0], "istate").get_xydata(), lqr.istates)
    np.testing.assert_array_equal(
        _by_gid(fig.axes[2], "intensity-2").get_ydata(), lqr.intensities[:, 1]
    )


def _write(path, text):
    path.write_text(text)
    return path


BAD_RUN_JSON = [
    ("missing.json", None, "no such file"),
    ("scenario.toml", 'name = "x"\n', "not a run.json: invalid JSON (Expecting value, line 1)"),
    (
        "summary.json",
        '{"runs": {}}',
        "not a run.json: no 'trajectory' (write one with `illusion run`)",
    ),
    ("short.json", '{"scenario": {}, "trajectory": {}}', "terminated: missing required key"),
    (
        "shape.json",
        '{"scenario": {}, "terminated": true, "trajectory": {"position": [[1, 2, 3]]}}',
        "trajectory.position: expected rows of shape (n, 2), got shape (1, 3)",
    ),
]


@pytest.mark.parametrize(("name", "text", "message"), BAD_RUN_JSON)
def test_plot_of_a_bad_run_json_is_exit_2_with_one_line(name, text, message, tmp_path, capsys):
    path = tmp_path / name if text is None else _write(tmp_path / name, text)
    assert main(["plot", str(path)]) == 2
    err = capsys.readouterr().err
    assert err == f"error: {path}: {message}\n"


def test_istates_of_wrong_length_are_refused(lqr, tmp_path):
    doc = lqr.to_json()
    doc["trajectory"]["istate"] = doc["trajectory"]["istate"][:-1]
    with pytest.raises(Exception, match=r"trajectory.istate: expected 32 rows, got 31"):
        Run.from_json(doc)


# --- animation --------------------------------------------------------------------------------


def test_frame_rows_are_bounded_and_keep_first_and_last():
    rows = frame_rows(1001, 120)
    assert len(rows) <= 120 and rows[0] == 0 and rows[-1] == 1000
    assert np.all(np.diff(rows) > 0)
    np.testing.assert_array_equal(frame_rows(5, 120), np.arange(5))


def test_animation_gif_and_mp4(lqr, tmp_path):
    from PIL import Image

    paths = write_animations(lqr, tmp_path, max_frames=6)
    gif = tmp_path / "trajectory.gif"
    assert paths[0] == gif and gif.read_bytes()[:6] == b"GIF89a"
    with Image.open(gif) as im:
        assert 2 <= im.n_frames <= 6
        assert im.size[0] % 2 == 0 and im.size[1] % 2 == 0
    if shutil.which("ffmpeg"):
        assert paths[1] == tmp_path / "trajectory.mp4"
        assert paths[1].read_bytes()[4:8] == b"ftyp"
    else:
        assert len(paths) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in paths)
    with pytest.raises(ValueError, match=r"a \.gif or an \.mp4"):
        save_animation(lqr, tmp_path / "x.avi")


def test_run_animate_writes_the_gif(tmp_path, capsys):
    out = tmp_path / "out"
    scenario = tmp_path / "short.toml"
    text = (SCENARIOS / "paper-lqr.toml").read_text().replace("max_stages = 1000", "max_stages = 4")
    scenario.write_text(text)
    assert main(["run", str(scenario), "--out", str(out), "--animate"]) == 0
    assert (out / "trajectory.gif").read_bytes()[:6] == b"GIF89a"
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


# --- the notebook side of Run -----------------------------------------------------------------


def test_to_dataframe(lqr):
    import pandas as pd  # the dev extra has it; the error without it is tested below

    df = lqr.to_dataframe()
    assert isinstance(df, pd.DataFrame) and df.index.name == "stage"
    assert list(df.index) == list(range(1, 33))
    assert list(df.columns) == [
        "position_1",
        "position_2",
        "istate_1",
        "istate_2",
        "action_1",
        "action_2",
        "intensity_1",
        "intensity_2",
        "intensity_3",
        "plausible",
        "illusion",
    ]
    np.testing.assert_array_equal(df[["position_1", "position_2"]].to_numpy(), lqr.positions)
    np.testing.assert_array_equal(df[["action_1", "action_2"]].to_numpy()[:-1], lqr.actions)
    assert df[["action_1", "action_2"]].iloc[-1].isna().all()
    assert df["plausible"].all() and df["illusion"].iloc[-1]


def test_to_dataframe_without_pandas_names_the_extra(lqr, monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(ImportError, match=r"pip install 'illusion\[pandas\]'"):
        lqr.to_dataframe()


def test_figures_returns_the_figures_by_name(caught):
    """``figures(run)``, the one entry to a run's figures (the run draws nothing itself)."""
    figs = figures(caught)
    assert list(figs) == ["trajectory", "scene", "signals", "sensor-model"]
    assert all(isinstance(f, Figure) for f in figs.values())
    assert "paper-lqr" in caught._repr_html_() and "<table>" in caught._repr_html_()


@pytest.mark.parametrize("policy", ["mpc", "none"])
def test_run_figure_title_says_a_detectors_alarm_as_the_summary_line_does(policy):
    """The title of a run that went on past an alarm says it was caught (or, honest, that the
    alarm was false), as the summary line leads with it: the figure once said only
    "56 stages, terminated" of a naive producer caught at stage 2. The stage is the loop's
    own record (``detectors[NAME]["first_alarm"]``), found here independently."""
    from illusion import load_scenario

    d = load_scenario("noise-naive").applied_dict()
    d["run"]["max_stages"] = 6
    if policy == "none":
        d["producer"] = {"policy": "none", "goal": d["producer"]["goal"]}
        d["detectors"] = [{"kind": "chi-square", "false_alarm": 0.5}]  # alarms often
    run = simulate(scenario_from_dict(d))
    firsts = {n: r["first_alarm"] for n, r in run.detectors.items() if r["first_alarm"]}
    assert firsts, "the scene must alarm for this test to mean anything"
    stage = min(firsts.values())
    names = " and ".join(n for n, k in firsts.items() if k == stage)
    title = figure_run(run).get_suptitle()
    seen = "with a false alarm" if policy == "none" else "but caught"
    assert title.endswith(f", {seen} at stage {stage} by {names}"), title
