"""Figures of noisy runs: the credible ellipse of a Gaussian I-state, the outlines of a set
I-state (scene, trajectory, animation) and the detector panels.

Every geometry is checked against a formula computed here: the 2 x 2 eigen-decomposition in
closed form, the chi-square quantile from SciPy, the Mahalanobis distance of points of the
drawn patch, the loop's alarm rule written out.
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from dataclasses import dataclass

import numpy as np
import pytest
from matplotlib.patches import Ellipse, Polygon
from scipy.stats import chi2

from illusion.config.scenario import load_scenario, scenario_from_dict
from illusion.istate import Empty, Gaussian, IState
from illusion.loop import simulate
from illusion.run import Run
from illusion.viz import animate, plots


class Toy:
    """A detector of the loop's protocol: a function of each stage's record."""

    def __init__(self, name: str, threshold: float, statistic, false_alarm: float | None = 0.01):
        self.name, self.kind, self.threshold, self.false_alarm = name, "toy", threshold, false_alarm
        self._statistic = statistic

    def statistic(self, record):
        return self._statistic(record)


def _nis(record):
    return record.istate.nis  # None at stage 1: nothing to test


def _kalman_scenario():
    d = load_scenario("paper-lqr").to_dict()
    d["world"]["noise"] = {"kind": "log-normal", "sigma_db": 1.0}
    d["world"]["motion_noise"] = 0.05
    d["receiver"]["model"] = "kalman"
    d["receiver"]["process_noise"] = 0.05
    d["run"]["tolerance"] = 0.5
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the LQR ignores the MPC's fields
        return scenario_from_dict(d)


DETECTORS = (
    ("nis", 9.21, _nis),  # spans decades: log scale
    ("flat", 2.0, lambda r: 1.0 + (r.stage % 3)),  # 1, 2, 3: at the threshold is no alarm
    ("quiet", 100.0, lambda r: 3.0),  # never alarms
)


@pytest.fixture(scope="module")
def kalman_run() -> Run:
    detectors = [Toy(n, t, f) for n, t, f in DETECTORS]
    run = simulate(_kalman_scenario(), detectors=detectors)
    assert run.stages >= 10 and all(isinstance(v, Gaussian) for v in run.istate_values)
    return run


@pytest.fixture(scope="module")
def paper_run() -> Run:
    return simulate(load_scenario("paper-lqr"))


# --- the ellipse's geometry ------------------------------------------------------------------


def _expected_axes(cov: np.ndarray, alpha: float) -> tuple[float, float, float]:
    """Semi-major, semi-minor axes and the major axis' angle (radians), by the closed form of
    a symmetric 2 x 2 matrix's eigen-decomposition, scaled by ``chi2_2(1 - alpha)``."""
    a, b, c = cov[0, 0], cov[0, 1], cov[1, 1]
    mid, rad = (a + c) / 2, math.hypot((a - c) / 2, b)
    r2 = chi2.ppf(1 - alpha, 2)
    return math.sqrt(r2 * (mid + rad)), math.sqrt(r2 * (mid - rad)), 0.5 * math.atan2(2 * b, a - c)


def _check_ellipse(patch: Ellipse, belief: Gaussian) -> None:
    major, minor, angle = _expected_axes(np.asarray(belief.cov), belief.alpha)
    assert patch.width / 2 == pytest.approx(major, rel=1e-9)
    assert patch.height / 2 == pytest.approx(minor, rel=1e-9)
    turn = (math.radians(patch.angle) - angle) % math.pi  # an axis, not a direction
    assert min(turn, math.pi - turn) == pytest.approx(0.0, abs=1e-9)
    assert np.allclose(patch.center, belief.mean, rtol=0, atol=1e-12)
    # Points of the drawn ellipse (the unit circle through the patch's own transform) are at
    # Mahalanobis distance^2 chi2_2(1 - alpha) from the mean.
    t = np.linspace(0, 2 * np.pi, 37)
    xy = patch.get_patch_transform().transform(np.column_stack([np.cos(t), np.sin(t)]))
    d = xy - np.asarray(belief.mean)
    m2 = np.einsum("ij,ij->i", d, np.linalg.solve(belief.cov, d.T).T)
    assert np.allclose(m2, chi2.ppf(1 - belief.alpha, 2), rtol=1e-9)


def _patches(fig, kind=object) -> dict[str, object]:
    return {
        p.get_gid(): p
        for ax in fig.axes
        for p in ax.patches
        if isinstance(p, kind) and (p.get_gid() or "").startswith("belief")
    }


def test_scene_draws_each_panels_ellipse_and_the_faint_ones(kalman_run):
    run = kalman_run
    rows = len(run.istates)
    stages = [1, rows // 2, rows]
    fig = plots.figure_scene(run, stages)
    drawn = _patches(fig, Ellipse)
    # Faint: every ceil(rows / 8)-th stage from the first, and the last.
    stride = -(-rows // plots.MAX_FAINT_BELIEFS)
    faint = sorted({*range(1, rows + 1, stride), rows})
    for k in stages:
        _check_ellipse(drawn[f"belief-{k}"], run.istate_values[k - 1])
        for j in faint:
            key = f"belief-faint-{k}-{j}"
            assert (key in drawn) == (j != k), key  # the panel's own stage is drawn strong
            if j != k:
                _check_ellipse(drawn[key], run.istate_values[j - 1])
    assert len(drawn) == len(stages) * (1 + len(faint)) - sum(k in faint for k in stages)
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert any("credible ellipse" in t and "0.01" in t for t in labels)


def test_trajectory_draws_the_faint_ellipses(kalman_run):
    fig = plots.figure_run(kalman_run)
    drawn = _patches(fig, Ellipse)
    rows = len(kalman_run.istates)
    stride = -(-rows // plots.MAX_FAINT_BELIEFS)
    faint = sorted({*range(1, rows + 1, stride), rows})
    assert sorted(drawn) == sorted(f"belief-faint-{j}" for j in faint)
    for j in faint:
        _check_ellipse(drawn[f"belief-faint-{j}"], kalman_run.istate_values[j - 1])


@pytest.mark.parametrize("seed", range(6))
def test_credible_ellipse_over_scales_and_conditioning(seed):
    rng = np.random.default_rng(seed)
    for _ in range(40):
        scale = 10.0 ** rng.uniform(-6, 6)
        cond = 10.0 ** rng.uniform(0, 8)
        theta = rng.uniform(-np.pi, np.pi)
        q = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
        cov = q @ np.diag([scale, scale / cond]) @ q.T
        cov = (cov + cov.T) / 2
        mean = rng.normal(size=2) * 10.0 ** rng.uniform(-3, 3)
        alpha = 10.0 ** rng.uniform(-6, -0.5)
        belief = Gaussian(mean, cov, alpha)
        shape = plots.credible_ellipse(belief)
        r2 = chi2.ppf(1 - alpha, 2)
        assert shape.width / 2 == pytest.approx(math.sqrt(r2 * scale), rel=1e-7)
        assert shape.height / 2 == pytest.approx(math.sqrt(r2 * scale / cond), rel=1e-6)
        turn = (math.radians(shape.angle) - theta) % math.pi
        assert min(turn, math.pi - turn) < 1e-6
        # The bounding box: the support function along each axis, sqrt(r2 cov_ii).
        assert np.allclose(shape.half_extent, np.sqrt(r2 * np.diag(cov)), rtol=1e-6)


@pytest.mark.parametrize(
    "cov",
    [
        [[1.0, 0.0], [0.0, -1.0]],  # indefinite
        [[-1.0, 0.0], [0.0, -2.0]],
        [[np.nan, 0.0], [0.0, 1.0]],
        [[np.inf, 0.0], [0.0, 1.0]],
        [[0.0, 0.0], [0.0, 0.0]],
    ],
)
def test_no_ellipse_of_a_covariance_that_is_not_one(cov):
    assert plots.credible_ellipse(Gaussian(np.zeros(2), np.array(cov), 0.05)) is None


def test_a_degenerate_covariance_is_a_segment():
    shape = plots.credible_ellipse(Gaussian(np.zeros(2), np.diag([4.0, 0.0]), 0.05))
    assert shape.height == 0.0 and shape.width == pytest.approx(
        2 * math.sqrt(chi2.ppf(0.95, 2) * 4)
    )


# --- set I-states ------------------------------------------------------------------------------


@dataclass(frozen=True)
class FakeSet(IState):
    """An I-state with ``outlines()``, as the set-valued receiver's."""

    rings: tuple
    inner: tuple = ()

    @property
    def is_empty(self) -> bool:
        return False

    @property
    def estimate(self) -> np.ndarray:
        return np.asarray(self.rings[0], dtype=float).mean(axis=0)

    def contains(self, x, atol):
        return False

    def outlines(self) -> list[np.ndarray]:
        return [np.asarray(r, dtype=float) for r in self.rings]

    def holes(self) -> list[np.ndarray]:
        return [np.asarray(r, dtype=float) for r in self.inner]


TRIANGLE = ((20.0, 30.0), (26.5, 31.25), (21.0, 36.125))
L_SHAPE = ((0.0, 0.0), (4.0, 0.0), (4.0, 1.0), (1.0, 1.0), (1.0, 3.0), (0.0, 3.0))
CLOSED = ((40.0, 40.0), (43.0, 40.0), (41.5, 42.0), (40.0, 40.0))  # first vertex repeated
SQUARE = ((10.0, 10.0), (30.0, 10.0), (30.0, 30.0), (10.0, 30.0))
HOLE = ((15.0, 15.0), (15.0, 20.0), (20.0, 20.0), (20.0, 15.0))


def _with_sets(run: Run) -> tuple[Run, dict[int, tuple]]:
    """``run`` with set I-states at a few stages (Points elsewhere, an Empty at one)."""
    values = list(run.istate_values)
    sets = {1: (TRIANGLE,), 3: (L_SHAPE, CLOSED), 5: (SQUARE,), len(values): (CLOSED,)}
    for k, rings in sets.items():
        values[k - 1] = FakeSet(rings, (HOLE,) if k == 5 else ())
    values[1] = Empty("a test")
    return dataclasses.replace(run, istate_values=tuple(values)), sets


def _closed(ring) -> np.ndarray:
    ring = np.asarray(ring, dtype=float)
    return ring if np.array_equal(ring[0], ring[-1]) else np.vstack([ring, ring[:1]])


def test_scene_draws_the_sets_vertices_exactly(paper_run):
    run, sets = _with_sets(paper_run)
    stages = sorted(sets)
    fig = plots.figure_scene(run, stages)
    drawn = _patches(fig, Polygon)
    for k, rings in sets.items():
        for i, ring in enumerate(rings, 1):
            assert np.array_equal(drawn[f"belief-{k}-{i}"].get_xy(), _closed(ring))
        assert f"belief-{k}-{len(rings) + 1}" not in drawn
    hole = drawn["belief-5-hole-1"]
    assert np.array_equal(hole.get_xy(), _closed(HOLE)) and not hole.get_fill()
    assert [key for key in drawn if "hole" in key and not key.startswith("belief-faint")] == [
        "belief-5-hole-1"
    ]
    # Faint: the stages with a set (3 of them, all within MAX_FAINT_BELIEFS), not the panel's.
    faint = {key for key in drawn if key.startswith("belief-faint-") and "hole" not in key}
    expected = {
        f"belief-faint-{k}-{j}-{i}"
        for k in stages
        for j, rings in sets.items()
        if j != k
        for i in range(1, len(rings) + 1)
    }
    assert faint == expected
    assert not _patches(fig, Ellipse)


def test_animation_draws_the_current_set(paper_run):
    run, sets = _with_sets(paper_run)
    _, moving, update = animate._scene(run)
    (patch,) = [a for a in moving if a.get_gid() == "belief-set"]
    assert not [a for a in moving if a.get_gid() == "belief-ellipse"]
    for j in range(len(run.istates)):
        update(j)
        rings = sets.get(j + 1)
        assert patch.get_visible() == (rings is not None)
        if rings is not None:
            rings = (*rings, HOLE) if j + 1 == 5 else rings
            vertices = np.vstack([np.vstack([np.asarray(r), np.asarray(r)[:1]]) for r in rings])
            assert np.array_equal(patch.get_path().vertices, vertices)


def test_animation_draws_the_current_ellipse(kalman_run):
    _, moving, update = animate._scene(kalman_run)
    (patch,) = [a for a in moving if a.get_gid() == "belief-ellipse"]
    for j in range(len(kalman_run.istates)):
        update(j)
        assert patch.get_visible()
        _check_ellipse(patch, kalman_run.istate_values[j])
    images = list(animate.frames(kalman_run, max_frames=3))
    assert len(images) == 3 and images[0].shape[2] == 3


def test_points_and_runs_read_back_draw_no_beliefs(paper_run, kalman_run):
    for fig in (plots.figure_scene(paper_run), plots.figure_run(paper_run)):
        assert not _patches(fig)
    back = Run.from_json(json.loads(json.dumps(kalman_run.to_json())))
    assert back.istate_values is None
    assert plots.belief_rows(back) == [] and plots.belief_of(back, 0) is None
    for fig in (plots.figure_scene(back), plots.figure_run(back)):
        assert not _patches(fig)
    _, moving, _ = animate._scene(back)
    assert not [a for a in moving if (a.get_gid() or "").startswith("belief")]
    # The paper's receivers: every figure as before, no detector panel.
    assert len(plots.figure_signals(paper_run).axes) == 2


# --- the detector panels ---------------------------------------------------------------------


def _alarms_by_hand(values, threshold) -> list[int]:
    return [k for k, v in enumerate(values, 1) if math.isfinite(v) and v > threshold]


def _check_detector_axes(ax, run: Run, name: str, threshold: float) -> None:
    lines = {line.get_gid(): line for line in ax.get_lines()}
    i = list(run.statistics).index(name) + 1
    level = lines[f"threshold-{i}"]
    assert np.all(np.asarray(level.get_ydata(), dtype=float) == threshold)
    expected = _alarms_by_hand(run.statistics[name], threshold)
    assert run.detectors[name]["alarms"] == len(expected)  # the loop counted the same
    if expected:
        marks = lines[f"alarms-{i}"]
        assert list(marks.get_xdata()) == expected
        assert np.array_equal(marks.get_ydata(), run.statistics[name][np.array(expected) - 1])
        assert run.detectors[name]["first_alarm"] == expected[0]
    else:
        assert f"alarms-{i}" not in lines
    statistic = lines[f"statistic-{i}"]
    assert np.array_equal(statistic.get_ydata(), run.statistics[name], equal_nan=True)


def test_signals_figure_has_a_panel_per_detector(kalman_run):
    fig = plots.figure_signals(kalman_run)
    panels = fig.axes[2:]
    assert len(fig.axes) == 2 + len(DETECTORS)
    for ax, (name, threshold, _) in zip(panels, DETECTORS, strict=True):
        _check_detector_axes(ax, kalman_run, name, threshold)
    values = kalman_run.statistics["nis"]
    assert np.isnan(values[0])  # stage 1: nothing to test, no marker (checked above)
    spans = np.nanmax(values) > 100 * np.nanmin(values)
    assert panels[0].get_yscale() == ("log" if spans else "linear") and spans
    assert panels[1].get_yscale() == "linear" and panels[2].get_yscale() == "linear"
    assert _alarms_by_hand(kalman_run.statistics["flat"], 2.0) == [
        k for k in range(1, len(kalman_run.istates) + 1) if k % 3 == 2
    ]


def test_detector_figure_of_a_run_read_back(kalman_run):
    back = Run.from_json(json.loads(json.dumps(kalman_run.to_json())))
    fig = plots.figure_detectors(back)
    assert len(fig.axes) == len(DETECTORS)
    for ax, (name, threshold, _) in zip(fig.axes, DETECTORS, strict=True):
        _check_detector_axes(ax, back, name, threshold)
    with pytest.raises(ValueError, match="no detectors"):
        plots.figure_detectors(simulate(load_scenario("paper-lqr"), detectors=[]))


def test_a_belief_that_cannot_be_drawn_is_left_out(kalman_run):
    values = list(kalman_run.istate_values)
    last = len(values)
    bad = values[-1]
    values[-1] = Gaussian(bad.mean, np.full((2, 2), np.nan), bad.alpha)
    run = dataclasses.replace(kalman_run, istate_values=tuple(values))
    rows = plots.belief_rows(run)
    assert last - 1 not in rows and rows == [
        j for j in plots.belief_rows(kalman_run) if j != last - 1
    ]
    drawn = _patches(plots.figure_scene(run, [last]), Ellipse)
    assert f"belief-{last}" not in drawn
    assert sorted(drawn) == sorted(f"belief-faint-{last}-{j + 1}" for j in rows)
    _, moving, update = animate._scene(run)
    (patch,) = [a for a in moving if a.get_gid() == "belief-ellipse"]
    update(last - 1)
    assert not patch.get_visible()
    update(0)
    assert patch.get_visible()
