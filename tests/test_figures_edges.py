"""Every figure of runs at the edges draws, with finite and sensible limits.

A table of runs: 0 stages, caught after one action (a run of 1 stage), a run that lost its
precision (a non-finite reading and an infinite position), every I-state empty after stage 1,
a scene 1e5 from its towers, scenes scaled by 1e6 and 1e-6. Each gives every figure as a
low-resolution PNG (one draw per figure) and the animation's frames. Names with newlines are
drawn in every figure by test_figures_text.py.
"""

from __future__ import annotations

import copy
import dataclasses
import warnings

import numpy as np
import pytest

from illusion import scenario_from_dict, simulate
from illusion.viz.animate import frames
from illusion.viz.plots import figures, save_all

from .conftest import PAPER_LQR


def _scenario(max_stages: int = 3, **receiver) -> dict:
    data = copy.deepcopy(PAPER_LQR)
    data["receiver"].update(receiver)
    data["run"]["max_stages"] = max_stages
    return data


def _scaled(
    scale: float, shift: float = 0.0, *, move_towers: bool = True, tolerance: float | None = None
) -> dict:
    """The paper's scene times ``scale`` plus ``shift`` (the towers kept, if not moved).

    The tolerance scales too, unless given (the scenario check refuses one below what float64
    resolves in the scene)."""
    data = _scenario()
    towers = np.array(data["towers"]["positions"])
    data["towers"]["positions"] = (towers * scale + (shift if move_towers else 0.0)).tolist()
    for section in ("receiver", "producer"):
        data[section]["goal"] = [v * scale + shift for v in data[section]["goal"]]
    data["receiver"]["start"] = [v * scale + shift for v in data["receiver"]["start"]]
    data["run"]["tolerance"] = data["run"]["tolerance"] * scale if tolerance is None else tolerance
    return data


def _simulated(data: dict):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # e.g. "disturbance is ignored by a simple receiver"
        return simulate(scenario_from_dict(data))


def _lost_precision(run):
    """The last reading not finite (and zero), the last I-state empty, the position before it
    infinite: a 'numerical' end."""
    intensities = run.intensities.copy()
    intensities[-1] = [np.nan, np.inf, 0.0]
    istates = run.istates.copy()
    istates[-1] = np.nan
    positions = run.positions.copy()
    positions[-2] = [np.inf, -np.inf]
    return dataclasses.replace(
        run,
        positions=positions,
        intensities=intensities,
        istates=istates,
        terminated=False,
        reason="numerical: the trilateration lost its precision at stage 4",
        extra={**run.extra, "outcome": "numerical"},
    )


def _empty_after_first(run):
    istates = run.istates.copy()
    istates[1:] = np.nan
    return dataclasses.replace(run, istates=istates, terminated=False, reason="empty")


CASES = {
    "0 stages": lambda: _simulated(_scenario(start=[40.0, 40.0])),
    "caught after 1 action": lambda: _simulated(
        _scenario(model="advanced", disturbance=[[-1.0, 1.0], [-1.0, 1.0]])
    ),
    "lost precision": lambda: _lost_precision(_simulated(_scenario())),
    "all I-states empty after stage 1": lambda: _empty_after_first(_simulated(_scenario())),
    "1e5 from the towers": lambda: _simulated(_scaled(1.0, 1e5, move_towers=False)),
    "translated by 1e5": lambda: _simulated(_scaled(1.0, 1e5)),
    "scaled by 1e6": lambda: _simulated(_scaled(1e6)),
    "scaled by 1e-6": lambda: _simulated(_scaled(1e-6, tolerance=1e-6)),
}


def _finite_points(run) -> np.ndarray:
    points = np.vstack(
        [
            np.array(run.scenario["towers"]["positions"], dtype=float),
            run.positions,
            run.istates,
            run.receiver_goal[None],
            run.producer_goal[None],
        ]
    )
    return points[np.all(np.isfinite(points), axis=1)]


@pytest.mark.parametrize("case", list(CASES))
def test_every_figure_of_an_edge_run_draws_with_sensible_limits(case, tmp_path):
    run = CASES[case]()
    towers = np.array(run.scenario["towers"]["positions"], dtype=float)
    points = _finite_points(run)
    extent = float(np.max(np.ptp(points, axis=0)))
    figs = figures(run)
    for stem, fig in figs.items():
        (path,) = save_all(fig, tmp_path / stem, ("png",), dpi=20)
        assert path.read_bytes()[:4] == b"\x89PNG"
        for ax in fig.axes:
            for lo, hi in (ax.get_xlim(), ax.get_ylim()):
                assert np.isfinite(lo) and np.isfinite(hi) and lo < hi, (stem, lo, hi)
            labels = [t.get_text() for t in ax.get_yticklabels() if t.get_text()]
            lo, hi = ax.get_ylim()
            shown = [
                t.get_text()
                for t, v in zip(ax.get_yticklabels(), ax.get_yticks(), strict=False)
                if lo <= v <= hi and t.get_text()
            ]
            assert len(set(shown)) == len(shown), (stem, labels)  # no repeated tick label
    # The map panels hold every tower or mark it on their edge (an arrow to it), and are not
    # much wider than the scene; framed on the action (far from the towers), not much wider
    # than the action.
    action = _finite_points(run)[len(towers) :]
    action_extent = float(np.max(np.ptp(action, axis=0)))
    maps = [figs["trajectory"].axes[0], *figs["scene"].axes]
    for ax in maps:
        (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
        inside = (x0 <= towers[:, 0]) & (towers[:, 0] <= x1)
        inside &= (y0 <= towers[:, 1]) & (towers[:, 1] <= y1)
        marked = {t.get_gid() for t in ax.texts if (t.get_gid() or "").startswith("tower-out")}
        expected = {f"tower-outside-{i + 1}" for i in np.flatnonzero(~inside)}
        assert marked == expected | {
            f"tower-outside-label-{i + 1}" for i in np.flatnonzero(~inside)
        }
        assert max(x1 - x0, y1 - y0) <= 3.0 * extent, (x1 - x0, y1 - y0, extent)
        if not inside.all():
            assert max(x1 - x0, y1 - y0) <= 3.0 * action_extent, (x1 - x0, action_extent)
    assert case != "1e5 from the towers" or marked  # that one is framed on its action
    images = list(frames(run, max_frames=2))
    assert 1 <= len(images) <= 2 and all(im.ndim == 3 for im in images)
