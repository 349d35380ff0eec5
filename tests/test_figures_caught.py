"""The caught-producer figures: the preimage the gate rejected, and the gate, drawn and labelled.

The values asserted here are computed another way: the preimage by a nonlinear least-squares
fit of the circles (not the linear trilateration of the sensing module), the gates by hand
from the scenario's numbers.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from matplotlib.patches import Rectangle
from scipy.optimize import least_squares

import illusion.viz.plots as plots
from illusion import scenario_from_dict, simulate
from illusion.viz.animate import frames
from illusion.viz.plots import figure_run, figure_scene, gate_of, rejection

from .conftest import PAPER_LQR

TOWERS = np.array(PAPER_LQR["towers"]["positions"])
THETA = [[-1.0, 1.0], [-1.0, 1.0]]
#: The preimage of the issue (the run's reason prints it to 6 decimals).
ISSUE_PREIMAGE = np.array([48.209373, 54.910935])


def _caught(model: str):
    data = copy.deepcopy(PAPER_LQR)
    data["name"] = f"lqr-vs-{model}"
    data["receiver"].update(model=model, disturbance=THETA)
    return simulate(scenario_from_dict(data))


@pytest.fixture(scope="module")
def advanced():
    return _caught("advanced")


@pytest.fixture(scope="module")
def motion_aware():
    return _caught("motion-aware")


def _one(ax, gid):
    found = [a for a in [*ax.lines, *ax.patches, *ax.texts] if a.get_gid() == gid]
    assert len(found) == 1, f"expected one artist {gid!r}, found {len(found)}"
    return found[0]


def _trilaterate_independently(run, stage: int) -> np.ndarray:
    """The circles' meeting point by Gauss-Newton on ``||x - t_i|| = d_i`` (scipy)."""
    j = stage - 1
    omega, s = run.positions[j], run.intensities[j]
    r = s / (1.0 + np.sum((TOWERS - omega) ** 2, axis=1))  # eq. (extr_sensor_map)
    d = np.sqrt(1.0 / r - 1.0)  # s_c = 1: d_i = sqrt(s_c / r_i - 1)
    fit = least_squares(
        lambda x: np.linalg.norm(TOWERS - x, axis=1) - d,
        TOWERS.mean(axis=0),
        xtol=1e-15,
        ftol=1e-15,
        gtol=1e-15,
    )
    assert fit.cost < 1e-20  # the three circles do meet at one point
    return fit.x


def _rectangle_corners(rect: Rectangle) -> tuple[np.ndarray, np.ndarray]:
    low = np.array(rect.get_xy())
    return low, low + np.array([rect.get_width(), rect.get_height()])


@pytest.mark.parametrize(
    ("model", "low", "high", "gate_text"),
    [
        # iota_1 + Theta with iota_1 = start = (20, 30).
        ("advanced", [19.0, 29.0], [21.0, 31.0], r"$\iota^r_{1} + \Theta$"),
        # iota_1 + u^r_1 + Theta, u^r_1 = 0.3 ((40, 40) - (20, 30)) = (6, 3): centre (26, 33).
        ("motion-aware", [25.0, 32.0], [27.0, 34.0], r"$\iota^r_{1} + u^r_{1} + \Theta$"),
    ],
)
def test_caught_figures_draw_the_rejected_preimage_and_the_gate(
    model, low, high, gate_text, request
):
    run = request.getfixturevalue(model.replace("-", "_"))
    assert run.stages == 1 and np.all(np.isnan(run.istates[1]))
    # Stage 1 is calibrated: iota_1 is the start, to the trilateration's round-off.
    np.testing.assert_allclose(run.istates[0], [20.0, 30.0], rtol=1e-13)
    expected = _trilaterate_independently(run, 2)
    np.testing.assert_allclose(expected, ISSUE_PREIMAGE, atol=1e-6)

    fig_run = figure_run(run)
    fig_scene = figure_scene(run)
    caught_panel = [ax for ax in fig_scene.axes if ax.get_title().startswith("stage $k = 2$")]
    for ax in (fig_run.axes[0], *caught_panel):
        drawn = _one(ax, "rejected-2").get_xydata()[0]
        np.testing.assert_allclose(drawn, expected, rtol=1e-10)
        corners = _rectangle_corners(_one(ax, "gate-2"))
        np.testing.assert_allclose(corners[0], low, rtol=1e-13)
        np.testing.assert_allclose(corners[1], high, rtol=1e-13)
        # The dotted jump from iota_1 to the rejected point, and both labels with coordinates.
        np.testing.assert_allclose(
            _one(ax, "rejected-jump-2").get_xydata(), [run.istates[0], expected], rtol=1e-10
        )
        assert _one(ax, "rejected-label-2").get_text() == "rejected preimage\n(48.2, 54.9)"
        box = f"[{low[0]:g}, {high[0]:g}] x [{low[1]:g}, {high[1]:g}]"
        assert _one(ax, "gate-label-2").get_text() == f"gate {gate_text}\n{box}"
        # Both lie in the drawn window.
        (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
        for point in (expected, np.array(low), np.array(high)):
            assert x0 < point[0] < x1 and y0 < point[1] < y1
    # The map's legend, below it (its subfigure's).
    labels = [t.get_text() for legend in fig_run.subfigs[0].legends for t in legend.get_texts()]
    assert f"gate {gate_text} (stage 2)" in labels
    # The caught frame of the animation shows them too.
    assert len(list(frames(run))) == 2


def test_rejection_names_the_stage_point_and_box(advanced):
    caught = rejection(advanced)
    assert caught.stage == 2
    np.testing.assert_allclose(caught.preimage, _trilaterate_independently(advanced, 2))
    assert caught.box_text == "[19, 21] x [29, 31]"
    assert caught.point_text == "(48.2, 54.9)"
    # The preimage is outside the box: that is why the I-state is empty.
    assert np.any(caught.preimage > caught.high) or np.any(caught.preimage < caught.low)


def test_a_run_the_gate_did_not_catch_has_no_rejection():
    data = copy.deepcopy(PAPER_LQR)
    data["run"]["max_stages"] = 3
    simple = simulate(scenario_from_dict(data))
    assert rejection(simple) is None
    assert not [a for a in figure_run(simple).axes[0].patches if a.get_gid()]


def test_gates_of_passed_stages_are_drawn_where_the_istate_passed():
    """Motion-aware MPC: at every stage k >= 2 the gate iota_{k-1} + u^r_{k-1} + Theta."""
    data = copy.deepcopy(PAPER_LQR)
    data["receiver"].update(model="motion-aware", disturbance=THETA)
    data["producer"].update(policy="mpc", horizon=4)
    data["run"]["max_stages"] = 3
    run = simulate(scenario_from_dict(data))
    assert run.stages == 3 and run.all_plausible
    goal = np.array([40.0, 40.0])
    fig = figure_scene(run, stages=[1, 2, 3, 4])
    assert not [p for p in fig.axes[0].patches if isinstance(p, Rectangle)]  # none at stage 1
    for ax, k in zip(fig.axes[1:4], (2, 3, 4), strict=True):
        prev = run.istates[k - 2]
        centre = prev + 0.3 * (goal - prev)  # iota_{k-1} + K_r (x_G - iota_{k-1})
        low, high = _rectangle_corners(_one(ax, f"gate-{k}"))
        np.testing.assert_allclose(low, centre - 1.0, rtol=1e-12)
        np.testing.assert_allclose(high, centre + 1.0, rtol=1e-12)
        iota = run.istates[k - 1]
        assert np.all(iota >= low - 1e-9) and np.all(iota <= high + 1e-9)
        box = gate_of(run, k)
        np.testing.assert_allclose(box[0], low, rtol=1e-15)
        np.testing.assert_allclose(box[1], high, rtol=1e-15)


def test_every_gate_comes_from_one_reconstruction(advanced, monkeypatch):
    """With ``receiver_of`` unable to rebuild the receiver, no figure draws a gate."""
    calls = []

    def no_receiver(run):
        calls.append(run.name)

    monkeypatch.setattr(plots, "receiver_of", no_receiver)
    assert rejection(advanced) is None and gate_of(advanced, 2) is None
    for fig in (figure_run(advanced), figure_scene(advanced)):
        for ax in fig.axes:
            assert not [a for a in [*ax.patches, *ax.lines] if "gate" in (a.get_gid() or "")]
    list(frames(advanced))
    assert calls  # the figures asked it, and drew without gates when it had none
