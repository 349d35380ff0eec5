"""The figure of ``illusion reach``: the set of true positions a producer can force.

:func:`figure_reach` draws the polygon :func:`illusion.studies.reach.reachable_set` found (the
true positions ``omega^r_{K+1}`` after ``K`` actions with every I-state plausible to the
receiver's gate) in the scene, with the towers, the start and both goals drawn as in every
map of the package (:func:`illusion.viz.plots.draw_marks`), labelled axes, and a window framed
as the run's (:func:`illusion.viz.plots.frames_action`). An empty set is said in the figure,
with its reason, rather than left as blank axes.
"""

from __future__ import annotations

import textwrap
from typing import Any, Protocol

import numpy as np
from matplotlib.figure import Figure

from illusion.viz.plots import (
    COLOURS,
    _map_axes,
    _outside_handle,
    _plain,
    draw_marks,
    draw_towers_outside,
    frames_action,
    literal,
    window_of,
)


class Reach(Protocol):
    """What is drawn of a reachable set (:class:`illusion.studies.reach.Reach`; named
    structurally, so that this module does not import the study)."""

    stages: int
    vertices: np.ndarray
    believed_arrived: bool


#: The reachable set's colour: the I-state's (the producer forces the true position by
#: keeping the I-state plausible), filled light.
REACH_COLOUR = COLOURS["istate"]

#: An empty set's reason is wrapped at this many characters a line.
WRAP = 52


def empty_reason(reach: Reach) -> str:
    """Why a set is empty, when the caller gave no reason: what an empty set means."""
    if reach.believed_arrived:
        return (
            "no admissible action sequence: within the gate the belief cannot reach the "
            f"receiver's goal in {reach.stages} stages"
        )
    return f"no admissible action sequence keeps the gate for {reach.stages} stages"


def empty_text(reach: Reach, reason: str | None = None) -> str:
    """``empty set: REASON``, wrapped to lines of at most :data:`WRAP` characters."""
    said = reason if reason else empty_reason(reach)
    return "\n".join(textwrap.wrap(f"empty set: {said}", WRAP))


def _draw_set(ax, vertices: np.ndarray) -> None:
    """The polygon (filled, outlined), a segment or a point, gid ``reachable``."""
    label = r"reachable true positions $\omega^r_{K+1}$"
    if len(vertices) >= 3:
        ring = np.vstack([vertices, vertices[:1]])
        ax.fill(*ring.T, color=REACH_COLOUR, alpha=0.25, lw=0, gid="reachable-fill")
        ax.plot(*ring.T, color=REACH_COLOUR, lw=1.5, label=label, gid="reachable")
    else:
        ax.plot(*vertices.T, "o-", color=REACH_COLOUR, ms=5, label=label, gid="reachable")


@_plain
def figure_reach(
    reach: Reach,
    receiver: Any,
    start: np.ndarray,
    producer_goal: Any,
    *,
    title: str,
    reason: str | None = None,
) -> Figure:
    """The reachable set in the scene.

    Parameters
    ----------
    reach : Reach
        Its ``vertices`` ``(n, 2)``: a polygon (``n >= 3``), a segment, a point, or none (an
        empty set, said in the figure: ``empty set: REASON``).
    receiver : Receiver
        Its ``sensor.towers`` ``(m, 2)`` and ``goal`` ``x_G^r`` ``(2,)``.
    start : (2,) array
        ``omega^r_1``.
    producer_goal : (2,) array-like
        ``x_G^p``.
    title : str
        The scenario's name (drawn verbatim: :func:`~illusion.viz.plots.literal`).
    reason : str, optional
        Why the set is empty (the :class:`~illusion.errors.InfeasibleError`'s message); by
        default what an empty set means (:func:`empty_reason`).
    """
    fig = Figure(figsize=(6.4, 6.0), layout="constrained")
    ax = fig.add_subplot()
    towers = np.asarray(receiver.sensor.towers, dtype=float)
    goal, x_gp = np.asarray(receiver.goal, float), np.asarray(producer_goal, float)
    start = np.asarray(start, dtype=float)
    vertices = np.asarray(reach.vertices, dtype=float).reshape(-1, 2)
    draw_marks(ax, towers, goal, x_gp)
    if len(vertices):
        _draw_set(ax, vertices)
    ax.plot(*start, "o", color="black", ms=5, zorder=6, label=r"start $\omega^r_1$", gid="start")
    action = [vertices, start[None], goal[None], x_gp[None]]
    window = window_of(action if frames_action(action, towers) else [towers, *action])
    _map_axes(ax, adjustable="box")
    (x0, x1), (y0, y1) = window
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    handles, _ = ax.get_legend_handles_labels()
    outside = draw_towers_outside(ax, towers, window)
    if outside:
        handles.append(_outside_handle(outside, len(towers)))
    what = "believing it arrived" if reach.believed_arrived else "every I-state plausible"
    fig.suptitle(
        f"{literal(title)}: true positions after {reach.stages} actions ({what})",
        fontsize=10,
        wrap=True,
    )
    if not len(vertices):  # said above the map, where it hides nothing of the scene
        said = ax.set_title(literal(empty_text(reach, reason)), fontsize=9)
        said.set_color(COLOURS["producer_goal"])
        said.set_gid("empty-set")
    fig.legend(handles=handles, loc="outside lower center", ncols=3, fontsize=8, frameon=False)
    return fig
