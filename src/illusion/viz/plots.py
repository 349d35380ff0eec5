"""Figures of a run and of the sensor model, in the style of the paper's Fig. 1 to Fig. 3.

* :func:`figure_run` -- Fig. 2/3 improved. Left: the true path ``omega^r_k`` and the I-state
  path ``iota^r_k``, the towers and both goals. Right: the producer action ``u^p_k`` per axis
  and each tower's source intensity ``s^(i)_k`` against the stage.
* :func:`figure_scene` -- Fig. 1a for chosen stages of a run: the circles of the trilateration
  the receiver "sees" (radius ``d_i = sqrt(s_c^(i) / r^(i) - 1)`` from what it measured), which
  meet at its I-state, beside the circles of the true distances, which meet at its position.
* :func:`figure_sensor_model` -- Fig. 1b: the calibrated intensity ``r = s_c / (1 + d^2)``
  against the distance, and how a changed source intensity shifts the perceived distance.
* :func:`figure_signals` -- the actions and the intensities alone, against the stage.
* :func:`figures` -- all of them for one run, by name (what ``illusion plot`` writes); the one
  entry to a run's figures.

When a gate caught the producer (the I-state became empty because the preimage fell outside
``iota^r_{k-1} + Theta``), :func:`rejection` says where: the rejected preimage
(:func:`rejected_preimage`, the trilateration of what was measured at the recorded position)
and the gate (:func:`gate_of`: the box of the gate object of the receiver :func:`receiver_of`
rebuilds, the one place a receiver is rebuilt; :func:`gate_text` names it). The run's figure,
the scene and the animation draw and label both.

Figures are plain :class:`matplotlib.figure.Figure` objects, not pyplot ones: nothing here
selects a backend, so they save headless and show inline in a notebook alike. Stage ``k`` is
row ``k - 1`` of the run's arrays, as in ``run.json``.

What other modules use: :func:`save_figure` / :func:`save_all` to write any figure (the same
bytes for the same figure: no dates, fixed SVG ids), :func:`literal` for every piece of user
text (names, reasons) put into a title, label or legend, :func:`plain_text` around the code
that builds a figure, and :func:`count` for "1 stage" / "2 stages". Figure text writes symbols
in ASCII (``x``, ``>=``, ``||e||``), as the run's reasons do; formulas are mathtext.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ParamSpec, TypeVar

import matplotlib as mpl
import numpy as np
from matplotlib import font_manager
from matplotlib.axis import Axis
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Ellipse, Patch, Polygon, Rectangle
from matplotlib.ticker import LogFormatter, MaxNLocator

from illusion.errors import NumericalError
from illusion.io import write_with
from illusion.istate import Gaussian, Region
from illusion.reproduce import plural
from illusion.run import Run
from illusion.world.sensing import CalibratedSensor, received_intensity

if TYPE_CHECKING:
    from illusion.receivers import Receiver

#: One colour per role, the same in every figure.
COLOURS = {
    "position": "#1f77b4",  # the paper's blue: true receiver position
    "istate": "#ff7f0e",  # the paper's orange: the receiver's I-state
    "tower": "#444444",
    "receiver_goal": "#2ca02c",
    "producer_goal": "#d62728",
    "measured": "#000000",  # a measured intensity (Fig. 1b's black line)
    "gate": "#7f7f7f",  # the advanced receiver's gate iota_{k-1} + Theta
}
#: How each goal is marked on every map: the receiver's ``x_G^r`` a green star, the
#: producer's ``x_G^p`` a red cross (keyword arguments of ``Axes.plot``).
GOAL_STYLE: dict[str, dict[str, Any]] = {
    "receiver": {
        "marker": "*",
        "ls": "none",
        "ms": 15,
        "color": COLOURS["receiver_goal"],
        "mec": "white",
        "mew": 0.6,
    },
    "producer": {
        "marker": "X",
        "ls": "none",
        "ms": 11,
        "color": COLOURS["producer_goal"],
        "mec": "white",
        "mew": 0.6,
    },
}
#: Their legend labels.
GOAL_LABEL = {"receiver": r"receiver goal $x_G^r$", "producer": r"producer goal $x_G^p$"}
#: The white box behind labels drawn over the scene.
_LABEL_BOX = {"boxstyle": "round,pad=0.2", "fc": "white", "ec": "none", "alpha": 0.85}
#: Tower intensity lines: colours not used for the paths above.
TOWER_CYCLE = ["#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f"]

#: At most this many towers get a label, an intensity line and trilateration circles of their
#: own; the intensities of the others are drawn as one band (min to max, and the median), so a
#: figure's cost and its legend are bounded whatever the number of towers.
MAX_DRAWN_TOWERS = 10

#: How the rejected preimage of a caught stage is drawn (the figures and the animation).
REJECTED_STYLE: dict[str, Any] = {
    "marker": "X",
    "linestyle": "none",
    "color": COLOURS["istate"],
    "ms": 10,
    "mec": "black",
    "mew": 0.7,
    "zorder": 8,
}

#: Drawn in place of a character the figure's font has no glyph for (the name stays intact in
#: run.json and the report).
MISSING_GLYPH = "?"

#: Vector and raster formats written beside each other by :func:`save_all`.
FORMATS = ("png", "svg", "pdf")

#: Resolution of PNG output.
DPI = 150

#: Intensities are drawn on a log scale when the largest is more than this times the smallest.
LOG_SPAN = 2.0

#: rcParams of building and of saving every figure: user text is never handed to TeX, and
#: SVG element ids come from a fixed salt (so the same figure gives the same bytes).
FIGURE_RC = {"text.usetex": False, "svg.hashsalt": "illusion"}

#: Metadata that would differ between identical runs (dates), removed per format.
NO_DATES = {"svg": {"Date": None}, "pdf": {"CreationDate": None, "ModDate": None}}

_P = ParamSpec("_P")
_T = TypeVar("_T")


def literal(text: object) -> str:
    """``text`` as matplotlib draws it verbatim: every ``$`` escaped, so none starts mathtext.

    User text (a scenario's name, a run's reason) goes through this wherever it enters a
    title, label or legend; a name such as ``"a $\\frac$ b"`` would otherwise be parsed as
    TeX and fail when the figure is drawn. A ``\\$`` the user wrote stays two characters.
    A character the font in use cannot draw (CJK in DejaVu Sans) becomes
    :data:`MISSING_GLYPH` (:func:`drawable`), in the figure only, instead of a warning per
    character and draw.
    """
    return drawable(str(text)).replace("$", r"\$")


@functools.lru_cache(maxsize=16)
def _charmap(path: str) -> frozenset[int]:
    return frozenset(font_manager.get_font(path).get_charmap())


def drawable(text: str) -> str:
    """``text`` with each character the current font has no glyph for as :data:`MISSING_GLYPH`.

    The font is the one matplotlib picks for the current rcParams (``font.family``); line
    breaks are kept.
    """
    if text.isascii() and text.isprintable():
        return text
    glyphs = _charmap(font_manager.findfont(font_manager.FontProperties()))
    return "".join(c if c == "\n" or ord(c) in glyphs else MISSING_GLYPH for c in text)


#: ``"1 stage"``, ``"2 stages"``: the number and the noun in agreement (the tables' rule).
count = plural


def count_axis(axis: Axis) -> None:
    """Ticks of a count (stages, cases) at whole numbers only, even when one fits in the view.

    ``MaxNLocator(integer=True)`` alone falls back to 0.1 steps when fewer than two integers
    are in view (a run of 0 stages); ``min_n_ticks=1`` keeps it to integers.
    """
    axis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))


@contextmanager
def plain_text() -> Iterator[None]:
    """Within: :data:`FIGURE_RC` (no TeX, fixed SVG salt); the caller's rcParams after.

    Floating-point overflow and invalid operations are silent within (``np.errstate``): a run
    that lost its precision may hold values such as 1e308 whose squares overflow; the figures
    leave every non-finite result out (:func:`finite_rows`) and need no warning of it.
    """
    with mpl.rc_context(FIGURE_RC), np.errstate(over="ignore", invalid="ignore"):
        yield


def _plain(build: Callable[_P, _T]) -> Callable[_P, _T]:
    """Build a figure within :func:`plain_text`: its texts are made without TeX."""

    @functools.wraps(build)
    def wrapper(*args: _P.args, **kwargs: _P.kwargs) -> _T:
        with plain_text():
            return build(*args, **kwargs)

    return wrapper


def tower_colour(i: int) -> str:
    """The colour of tower ``i`` (0-based) in intensity plots."""
    return TOWER_CYCLE[i % len(TOWER_CYCLE)]


# ---------------------------------------------------------------------------------------------
# Pieces shared by the figures


def _towers(run: Run) -> np.ndarray:
    return np.array(run.scenario["towers"]["positions"], dtype=float)


def finite_rows(points: np.ndarray) -> np.ndarray:
    """A copy of ``(n, 2)`` ``points`` with rows that are not finite set to NaN.

    A line drawn through NaN breaks there silently; through an infinite point (a run that lost
    its precision) it would warn and spoil the axes' transforms.
    """
    points = np.array(points, dtype=float)
    points[~np.all(np.isfinite(points), axis=1)] = np.nan
    return points


def sensor_of(run: Run) -> CalibratedSensor:
    """The receiver's sensor model ``h^r`` of the run's scenario (1.0 calibration by default)."""
    towers = _towers(run)
    calibration = run.scenario["towers"].get("calibration") or [1.0] * len(towers)
    return CalibratedSensor(towers, np.array(calibration, dtype=float))


def _row(run: Run, stage: int) -> int:
    rows = run.positions.shape[0]
    if not 1 <= stage <= rows:
        raise ValueError(f"stage {stage} is outside 1..{rows} of run {run.name!r}")
    return stage - 1


def default_stages(run: Run) -> list[int]:
    """The first, a middle and the last stage (fewer when the run is that short)."""
    rows = run.positions.shape[0]
    return sorted({1, (rows + 1) // 2, rows})


#: The largest coordinate a window holds: a quarter of the largest float.
_HUGE = float(np.finfo(float).max) / 4


#: The map is framed on the action (both paths, the goals, the reference and what the caller
#: adds: beliefs, a rejected preimage) when the action spans less than this fraction of the
#: scene with its towers: the towers then lie outside the frame, each marked on its edge by
#: an arrow towards it (:func:`draw_towers_outside`). A stealthy producer's 6 m overshoot in a
#: 65 m tower field would otherwise be a few millimetres of the figure.
FRAME_FRACTION = 0.5


def _box(points: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray] | None:
    """The bounding box ``(lo, hi)`` of the finite rows of ``points`` (clipped to
    :data:`_HUGE`), or ``None`` when no row is finite."""
    allp = np.vstack([np.reshape(p, (-1, 2)) for p in points if np.size(p)])
    allp = allp[np.all(np.isfinite(allp), axis=1)]
    if not allp.size:
        return None
    # Within a quarter of the largest float, so no sum, difference or margin below overflows
    # (a run of 1e308 positions); halves before sums for the same reason.
    allp = np.clip(allp, -_HUGE, _HUGE)
    return allp.min(axis=0), allp.max(axis=0)


def action_points(run: Run, extra: tuple[np.ndarray, ...] = ()) -> list[np.ndarray]:
    """Where the action is: both paths, both goals, the reference (a tracking run) and
    ``extra``, each an ``(n, 2)`` array."""
    reference = reference_of(run)
    return [
        run.positions,
        run.istates,
        run.receiver_goal[None],
        run.producer_goal[None],
        *(() if reference is None else (reference,)),
        *(np.reshape(p, (-1, 2)) for p in extra),
    ]


def framed_on_action(run: Run, extra: tuple[np.ndarray, ...] = ()) -> bool:
    """Whether the run's map is framed on its action alone (:func:`frames_action`)."""
    return frames_action(action_points(run, extra), _towers(run))


def frames_action(action: list[np.ndarray], towers: np.ndarray) -> bool:
    """Whether a map of ``action`` points (``(n, 2)`` arrays) among ``towers`` is framed on
    the action alone (:data:`FRAME_FRACTION`): the longer side of the action's bounding box
    below that fraction of the one with the towers."""
    inner, outer = _box(action), _box([towers, *action])
    if inner is None or outer is None:
        return False
    return float(np.max(inner[1] - inner[0])) < FRAME_FRACTION * float(np.max(outer[1] - outer[0]))


def _limits(
    run: Run, margin: float = 0.13, extra: tuple[np.ndarray, ...] = ()
) -> tuple[tuple[float, float], tuple[float, float]]:
    """A square-ish window holding both paths, both goals, the reference, ``extra`` points
    and the towers, or all but the towers when the action is small beside them
    (:func:`framed_on_action`).

    Non-finite rows (an empty I-state, a run that lost its precision) are left out. The
    window is never thinner than ``1e-9`` of its distance from the origin, so a scene far
    from the origin or of any unit still gets finite, distinct limits.
    """
    points = action_points(run, extra)
    if not framed_on_action(run, extra):
        points.append(_towers(run))
    return window_of(points, margin)


def window_of(
    points: list[np.ndarray], margin: float = 0.13
) -> tuple[tuple[float, float], tuple[float, float]]:
    """``((x0, x1), (y0, y1))``: the bounding box of the finite rows of ``points`` (``(n, 2)``
    arrays, at least one finite row), each side at least :data:`MIN_WINDOW_ASPECT` of the
    longer, widened by ``margin`` of the longer on every side."""
    box = _box(points)
    if box is None:
        raise ValueError("a window needs at least one finite point")
    lo, hi = box
    centre = lo / 2 + hi / 2
    span = float(np.max(hi - lo))
    span = max(span, 1e-9 * float(np.max(np.abs(centre)))) or 1.0
    # Square-ish: no side below MIN_WINDOW_ASPECT of the other (a straight path is not a sliver).
    half = np.maximum((hi - lo) / 2, MIN_WINDOW_ASPECT * span / 2) + margin * span
    return (
        (float(centre[0] - half[0]), float(centre[0] + half[0])),
        (float(centre[1] - half[1]), float(centre[1] + half[1])),
    )


#: The shorter side of a map's window is at least this fraction of the longer.
MIN_WINDOW_ASPECT = 0.5


#: A tower outside the frame is marked this far inside the frame's edge (a fraction of the
#: frame's side), by an arrow to the edge pointing at it.
OUTSIDE_INSET = 0.09


def towers_outside(
    towers: np.ndarray, window: tuple[tuple[float, float], tuple[float, float]]
) -> np.ndarray:
    """The indices of the rows of ``(n, 2)`` ``towers`` outside ``window``."""
    (x0, x1), (y0, y1) = window
    inside = (x0 <= towers[:, 0]) & (towers[:, 0] <= x1) & (y0 <= towers[:, 1])
    return np.flatnonzero(~(inside & (towers[:, 1] <= y1)))


def _edge_point(
    target: np.ndarray, window: tuple[tuple[float, float], tuple[float, float]], inset: float
) -> tuple[np.ndarray, np.ndarray]:
    """Where the ray from the window's centre to ``target`` leaves the window shrunk by
    ``inset`` of each side, and the unit direction ``(sign x, sign y)`` of the side it
    leaves by (``(1, 0)``: the right side)."""
    (x0, x1), (y0, y1) = window
    centre = np.array([x0 + x1, y0 + y1]) / 2
    half = np.array([x1 - x0, y1 - y0]) / 2 * (1 - 2 * inset)
    d = np.asarray(target, dtype=float) - centre
    with np.errstate(divide="ignore"):
        t = np.min(np.where(d != 0, half / np.abs(d), np.inf))
    side = np.abs(d) * t >= half * (1 - 1e-12)
    which = np.where(side, np.sign(d), 0.0)
    if np.all(which != 0):  # a corner: the side of the larger step
        which[int(np.argmin(np.abs(d) / half))] = 0.0
    return centre + t * d, which


def draw_towers_outside(
    ax, towers: np.ndarray, window: tuple[tuple[float, float], tuple[float, float]]
) -> int:
    """Mark each tower outside ``window`` (of the first :data:`MAX_DRAWN_TOWERS`): an arrow
    from inside the frame to its edge, pointing at the tower, labelled ``t^(i)`` and its
    position (gid ``tower-outside-i``). Returns how many towers lie outside."""
    outside = towers_outside(towers, window)
    (x0, x1), (y0, y1) = window
    size = np.array([x1 - x0, y1 - y0])
    for i in outside[outside < MAX_DRAWN_TOWERS]:
        start, side = _edge_point(towers[i], window, OUTSIDE_INSET)
        tip, _ = _edge_point(towers[i], window, 0.01)
        text = f"$t^{{({i + 1})}}$ at ({_num(towers[i][0])}, {_num(towers[i][1])})"
        ax.annotate(
            "",
            xy=tip,
            xytext=start,
            arrowprops={"arrowstyle": "-|>", "color": COLOURS["tower"], "lw": 1.0},
            zorder=5,
            gid=f"tower-outside-{i + 1}",
        )
        # The label inside the frame, on the far side of the arrow's tail from the edge.
        offset = start - side * size * 0.01
        ax.annotate(
            text,
            offset,
            ha={1.0: "right", -1.0: "left"}.get(float(side[0]), "center"),
            va={1.0: "top", -1.0: "bottom"}.get(float(side[1]), "center"),
            fontsize=8,
            color=COLOURS["tower"],
            bbox=_LABEL_BOX,
            zorder=8,
            gid=f"tower-outside-label-{i + 1}",
        )
    return int(outside.size)


def draw_marks(
    ax,
    towers: np.ndarray,
    receiver_goal: np.ndarray,
    producer_goal: np.ndarray,
    *,
    labels: bool = True,
) -> None:
    """The towers (triangles, each of the first :data:`MAX_DRAWN_TOWERS` labelled
    ``t^(i)``) and both goals, as every map of the package draws them: the receiver's goal
    ``x_G^r`` a green star, the producer's ``x_G^p`` a red cross."""
    many = len(towers) > MAX_DRAWN_TOWERS
    label = r"towers $t^{(i)}$"
    if many:
        label += f" ({len(towers)})"
    ax.scatter(
        *towers.T,
        marker="^",
        s=8 if many else 70,
        color=COLOURS["tower"],
        alpha=0.45 if many else 1.0,  # many towers: small and faint, under the paths
        zorder=1.5 if many else 5,
        label=label if labels else None,
        gid="towers",
    )
    centre = np.mean(towers, axis=0)
    for i, t in enumerate(towers[:MAX_DRAWN_TOWERS]):
        # Label each tower on the side facing away from the others, clear of the scene.
        away = t - centre
        away = away / (np.linalg.norm(away) or 1.0)
        ax.annotate(
            f"$t^{{({i + 1})}}$",
            t,
            textcoords="offset points",
            xytext=tuple(11 * away),
            ha="left" if away[0] >= 0 else "right",
            va="bottom" if away[1] >= 0 else "top",
            fontsize=9,
        )
    for goal, who in ((receiver_goal, "receiver"), (producer_goal, "producer")):
        style = GOAL_STYLE[who]
        ax.plot(
            *goal,
            **style,
            zorder=6,
            label=GOAL_LABEL[who] if labels else None,
            gid=f"{who}-goal",
        )


def _draw_towers_and_goals(ax, run: Run, *, labels: bool = True) -> None:
    """:func:`draw_marks` of the run's towers and goals."""
    draw_marks(ax, _towers(run), run.receiver_goal, run.producer_goal, labels=labels)


def _map_axes(ax, adjustable: str = "datalim") -> None:
    ax.set_aspect("equal", adjustable=adjustable)
    ax.set_xlabel("$x_1$")
    ax.set_ylabel("$x_2$")
    ax.grid(True, alpha=0.3)


def _status(run: Run) -> str:
    """``terminated`` or ``ended early: REASON`` (the reason as text, never as TeX), then
    what a detector saw, as the summary line leads with it: ``, but caught at stage 2 by
    chi-square`` (``, with a false alarm at stage 37 by ...`` in an honest run)."""
    if run.terminated:
        status = "terminated"
    else:
        status = f"ended early: {literal(run.reason)}" if run.reason else "ended early"
    first = run.first_alarm
    if first is None or run.outcome == "detected":  # a detected run's reason says it
        return status
    stage, names = first
    seen = "with a false alarm" if run.honest else "but caught"
    return f"{status}, {seen} at stage {stage} by {literal(' and '.join(names))}"


def _empty_rows(run: Run) -> np.ndarray:
    return np.flatnonzero(~np.all(np.isfinite(run.istates), axis=1))


def _plot_actions(ax, run: Run) -> None:
    """``u^p_k`` per axis as steps: the action of stage ``k`` holds until stage ``k + 1``."""
    if run.stages == 0:
        ax.text(
            0.5,
            0.5,
            "no producer action was applied",
            transform=ax.transAxes,
            ha="center",
            va="center",
            fontsize=9,
            color="0.4",
        )
        ax.set_xlim(0.5, 1.5)  # stage 1 alone
    else:
        k = np.arange(1, run.stages + 2)
        for axis, style in ((0, "-"), (1, "--")):
            u = np.append(run.actions[:, axis], run.actions[-1, axis])
            ax.step(
                k,
                u,
                style,
                where="post",
                color="black",
                alpha=1.0 if axis == 0 else 0.6,
                label=f"$u^p_{{k,{axis + 1}}}$",
                gid=f"action-{axis + 1}",
            )
        ax.axhline(0.0, color="0.6", lw=0.8, zorder=0)
        ax.legend(fontsize=8, loc="best")
    ax.set_ylabel("producer action $u^p_k$")
    ax.grid(True, alpha=0.3)


def band(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row of ``(rows, n)`` ``values``: the min, the median and the max of its finite entries.

    NaN for a row without a finite entry (and no warning of it).

    Returns
    -------
    low, median, high : three (rows,) arrays
    """
    values = np.where(np.isfinite(values), values, np.nan)
    ordered = np.sort(values, axis=1)  # NaN last
    n = np.sum(np.isfinite(values), axis=1)
    rows = np.arange(values.shape[0])
    some = n > 0
    low, median, high = (np.full(values.shape[0], np.nan) for _ in range(3))
    r, m = rows[some], n[some]
    low[some] = ordered[r, 0]
    high[some] = ordered[r, m - 1]
    median[some] = (ordered[r, (m - 1) // 2] + ordered[r, m // 2]) / 2
    return low, median, high


def _plot_intensities(ax, run: Run) -> None:
    """Each tower's source intensity ``s^(i)_k``, log scale when all are positive and they
    span more than :data:`LOG_SPAN` (in a narrower range log ticks would repeat one label).

    The first :data:`MAX_DRAWN_TOWERS` towers get a line each; the others one band from their
    min to their max with their median (:func:`band`)."""
    rows = np.arange(1, run.intensities.shape[0] + 1)
    sensor_cal = run.scenario["towers"].get("calibration")
    n_towers = run.intensities.shape[1]
    if n_towers > MAX_DRAWN_TOWERS:
        low, median, high = band(run.intensities[:, MAX_DRAWN_TOWERS:])
        others = f"towers {MAX_DRAWN_TOWERS + 1}..{n_towers}"
        ax.fill_between(
            rows,
            low,
            high,
            color=TOWER_CYCLE[-1],
            alpha=0.3,
            lw=0,
            label=f"{others}: min to max",
            gid="intensity-band",
        )
        ax.plot(
            rows,
            median,
            color=TOWER_CYCLE[-1],
            lw=1.2,
            label=f"{others}: median",
            gid="intensity-median",
        )
    for i in range(min(n_towers, MAX_DRAWN_TOWERS)):
        ax.plot(
            rows,
            run.intensities[:, i],
            marker=".",
            ms=3,
            color=tower_colour(i),
            label=f"$s^{{({i + 1})}}_k$",
            gid=f"intensity-{i + 1}",
        )
    if sensor_cal is not None and len(set(sensor_cal)) == 1:
        ax.axhline(sensor_cal[0], color="0.5", lw=0.8, ls=":", zorder=0, label="calibration $s_c$")
    _draw_transmitter_limits(ax, run)
    values = run.intensities[np.isfinite(run.intensities)]
    if values.size and np.all(values > 0) and values.max() > LOG_SPAN * values.min():
        ax.set_yscale("log")
        # Plain tick labels (0.01, 0.1, 1): as readable as 10^-2, and no mathtext to lay out.
        ax.yaxis.set_major_formatter(LogFormatter())
        ax.yaxis.set_minor_formatter(LogFormatter(labelOnlyBase=False, minor_thresholds=(1, 0.4)))
    ax.set_xlabel("stage $k$")
    count_axis(ax.xaxis)
    ax.set_ylabel("source intensity $s^{(i)}_k$")
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
    if rows.size == 1:
        ax.set_xlim(0.5, 1.5)  # stage 1 alone


def transmitter_limits(run: Run) -> dict[str, float] | None:
    """The run's ``[producer] limits`` as ``{"min", "max", "rate"}`` (those given, finite;
    ``min`` only when above 0), or ``None`` when it has none."""
    section = run.scenario.get("producer") if isinstance(run.scenario, dict) else None
    table = section.get("limits") if isinstance(section, dict) else None
    if not isinstance(table, dict):
        return None
    limits = {}
    for key in ("min", "max", "rate"):
        value = table.get(key)
        if isinstance(value, int | float) and not isinstance(value, bool) and np.isfinite(value):
            limits[key] = float(value)
    if limits.get("min") == 0.0:
        del limits["min"]
    return limits or None


def true_calibration(run: Run) -> np.ndarray:
    """``(n,)``: the towers' true calibration ``s_c^(i)`` (``[world] calibration``, by default
    ``[towers] calibration``, by default 1), the unit of the transmitters' limits."""
    n = run.intensities.shape[1]
    for section in ("world", "towers"):
        table = run.scenario.get(section) if isinstance(run.scenario, dict) else None
        value = table.get("calibration") if isinstance(table, dict) else None
        if value is not None and len(value) == n:
            return np.asarray(value, dtype=float)
    return np.ones(n)


def _draw_transmitter_limits(ax, run: Run) -> None:
    """The transmitters' power range ``min s_c^(i) <= s^(i)_k <= max s_c^(i)`` as dash-dotted
    lines (one pair for towers of one calibration, else one per drawn tower, in its colour),
    and the slew rate ``|s^(i)_(k+1) - s^(i)_k| <= rate s_c^(i)`` named in the legend; the
    run's ``limits_respected`` said beside them. Nothing without ``[producer] limits``."""
    limits = transmitter_limits(run)
    if limits is None:
        return
    sc = true_calibration(run)
    respected = getattr(run, "limits_respected", None)
    said = {True: "respected", False: "NOT respected"}.get(respected, "")
    bounds = [(key, limits[key]) for key in ("min", "max") if key in limits]
    one = bool(sc.size) and np.all(sc == sc[0])
    for j, (key, factor) in enumerate(bounds):
        label = None
        if j == 0:
            label = "limits: " + ", ".join(f"{k} {v:g} $s_c$" for k, v in bounds)
            label += f"\n({said})" if said else ""
        if one:
            ax.axhline(
                factor * sc[0],
                color=COLOURS["producer_goal"],
                ls="-.",
                lw=1.1,
                label=label,
                gid=f"limit-{key}",
            )
            continue
        for i in range(min(sc.size, MAX_DRAWN_TOWERS)):
            ax.axhline(
                factor * sc[i],
                color=tower_colour(i),
                ls="-.",
                lw=1.0,
                label=label if i == 0 else None,
                gid=f"limit-{key}-{i + 1}",
            )
    if "rate" in limits:
        step = r"$|s^{(i)}_{k+1} - s^{(i)}_k|$"
        rate = f"limit: {step}\n<= {limits['rate']:g} $s_c$ per stage"
        rate += f" ({said})" if said and not bounds else ""
        ax.plot([], [], ls="none", label=rate, gid="limit-rate")


# ---------------------------------------------------------------------------------------------
# The figures


def _draw_paths(ax, run: Run) -> None:
    """The true path ``omega^r_k`` and the I-state path ``iota^r_k``, the start, the towers
    and goals, and a cross where the receiver stood when its I-state became empty."""
    for rows, role, label in (
        (run.positions, "position", r"position $\omega^r_k$"),
        (run.istates, "istate", r"I-state $\iota^r_k$"),
    ):
        ax.plot(
            *finite_rows(rows).T,
            "-",
            color=COLOURS[role],
            lw=1.8,
            marker=".",
            ms=3,
            label=label,
            gid=role,
        )
    ax.plot(
        *run.positions[0],
        "o",
        color="black",
        ms=5,
        label=r"start $\omega^r_1$",
        zorder=6,
        gid="start",
    )
    _draw_towers_and_goals(ax, run)
    reference = reference_of(run)
    if reference is not None:  # a tracking run: the path the true position should follow
        ax.plot(
            *reference.T,
            **REFERENCE_STYLE,
            label=r"reference $r_k$ (target of $\omega^r_k$)",
            gid="reference",
        )
    empty = _empty_rows(run)
    if empty.size:
        ax.plot(
            *finite_rows(run.positions[empty]).T,
            "x",
            color=COLOURS["istate"],
            ms=10,
            mew=2.2,
            zorder=7,
            label=f"I-state empty (stage {empty[0] + 1})",
            gid="istate-empty",
        )


#: How a tracking run's reference is drawn: dashed and above both paths (zorder 2) and the
#: beliefs (3.5), so where the robot follows it the reference stays visible, the position
#: line showing between its dashes; below the markers (5 to 8).
REFERENCE_STYLE: dict[str, Any] = {"ls": "--", "color": "black", "lw": 1.3, "zorder": 4.5}


def reference_of(run: Run) -> np.ndarray | None:
    """The run's ``producer.reference``, ``(n, 2)`` array, or ``None``."""
    section = run.scenario.get("producer") if isinstance(run.scenario, dict) else None
    reference = section.get("reference") if isinstance(section, dict) else None
    return None if not reference else np.asarray(reference, dtype=float)


def _path_panel(ax, run: Run) -> list:
    """The left panel of :func:`figure_run`: :func:`_draw_paths`, the gate's catch
    (:func:`_draw_rejection`), the window (:func:`belief_window`, framed on the action when
    the towers are far: :func:`draw_towers_outside`). Returns the legend's handles."""
    _draw_paths(ax, run)
    caught = rejection(run)
    extra = () if caught is None else (caught.preimage, caught.low, caught.high)
    faint = belief_rows(run)
    window = belief_window(run, faint, extra=extra)
    for j in faint:
        _draw_belief(ax, belief_of(run, j), f"belief-faint-{j + 1}", faint=True)
    handles, _ = ax.get_legend_handles_labels()
    if faint:
        handles.append(_belief_handles(run, faint, strong=False)["beliefs"])
    if caught is not None:
        handles += _draw_rejection(ax, run, caught, window)
    # The window is the view (limits set before the layout, so the tick labels the layout
    # makes room for are the ones drawn); it holds every finite point drawn, and keeps huge
    # coordinates (1e308) from overflowing autoscaled limits.
    _map_axes(ax, adjustable="box")
    (x0, x1), (y0, y1) = window
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    outside = draw_towers_outside(ax, _towers(run), window)
    if outside:
        handles.append(_outside_handle(outside, len(_towers(run))))
    return handles


def _outside_handle(outside: int, n_towers: int) -> Line2D:
    """The legend entry of the arrows to the towers outside the frame."""
    some = "" if outside == n_towers else f"{outside} of {n_towers} "
    marked = "" if outside <= MAX_DRAWN_TOWERS else f" (the first {MAX_DRAWN_TOWERS} marked)"
    return Line2D(
        [],
        [],
        ls="none",
        marker=r"$\rightarrow$",
        ms=12,
        color=COLOURS["tower"],
        label=f"{some}towers outside the frame{marked}",
    )


@_plain
def figure_run(run: Run) -> Figure:
    """The run's figure: paths (left), ``u^p`` per axis and tower intensities (right), and
    for a run with detectors each one's statistic, threshold and alarms below
    (:func:`figure_detectors`' panels, across the figure).

    Handles runs of 0 or 1 stages and runs whose last I-state is empty (a NaN row): the
    I-state path stops at the last plausible I-state and a cross marks where the receiver
    stood when its I-state became empty. When a gate caught the producer (:func:`rejection`),
    the gate ``iota^r_{k-1} + Theta`` (a box) and the preimage it rejected (a cross, reached
    by a dotted jump from ``iota^r_{k-1}``) are drawn and labelled with their coordinates.
    A tracking run's reference is drawn above the paths (:data:`REFERENCE_STYLE`), the
    transmitters' limits on the intensities (``_draw_transmitter_limits``).
    """
    names, note = _drawn_detectors(run)
    top_height = 5.6
    height = top_height + (DETECTOR_PANEL_HEIGHT * len(names) + 0.4 if names else 0.0)
    fig = Figure(figsize=(11, height), layout="constrained")
    if names:
        top, bottom = fig.subfigures(2, 1, height_ratios=[top_height, height - top_height])
    else:
        top, bottom = fig, None
    left, right = top.subfigures(1, 2, width_ratios=[1.15, 1])
    ax_path = left.add_subplot()
    ax_u, ax_s = right.subplots(2, 1, sharex=True)
    handles = _path_panel(ax_path, run)
    left.legend(handles=handles, loc="outside lower center", ncols=3, fontsize=8, frameon=False)
    title = f"{literal(run.name)}: {count(run.stages, 'stage')}, {_status(run)}"
    fig.suptitle(title, fontsize=10, wrap=True)

    _plot_actions(ax_u, run)
    ax_u.tick_params(labelbottom=False)
    _plot_intensities(ax_s, run)
    if bottom is not None:
        axes = bottom.subplots(len(names), 1, sharex=True, squeeze=False)[:, 0]
        _detector_panels(list(axes), run, names)
        bottom.suptitle(f"detectors{note}", fontsize=10)
    return fig


# ---------------------------------------------------------------------------------------------
# Detectors: each one's statistic per stage, its threshold and its alarms

#: At most this many detectors get a panel in a figure (the first ones, in the run's order).
MAX_DRAWN_DETECTORS = 6

#: Inches of figure per detector panel.
DETECTOR_PANEL_HEIGHT = 2.0

#: A statistic is drawn on a log scale when its values and threshold are all positive and the
#: largest is more than this times the smallest (they span decades).
DETECTOR_LOG_SPAN = 100.0


def alarm_stages(statistic: np.ndarray, threshold: float) -> np.ndarray:
    """The 1-based stages whose statistic is a finite number above ``threshold``: the loop's
    alarm rule (statistic ``> threshold``; NaN, a stage with nothing to test, never alarms).

    Parameters
    ----------
    statistic : (stages + 1,) array
        ``run.statistics[name]``, row ``k - 1`` for stage ``k``.
    threshold : float
    """
    values = np.asarray(statistic, dtype=float)
    with np.errstate(invalid="ignore"):
        hit = np.isfinite(values) & (values > threshold)
    return np.flatnonzero(hit) + 1


def _threshold_of(run: Run, name: str) -> float | None:
    """``run.detectors[name]["threshold"]`` as a finite number, else ``None``."""
    value = run.detectors.get(name, {}).get("threshold")
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if np.isfinite(value) else None


def _detector_title(run: Run, name: str) -> str:
    """``NAME (KIND): 5 alarms, first at stage 2`` (the name and kind as text)."""
    info = run.detectors.get(name, {})
    title = literal(name)
    if info.get("kind"):
        title += f" ({literal(info['kind'])})"
    alarms, first = info.get("alarms"), info.get("first_alarm")
    if isinstance(alarms, int) and not isinstance(alarms, bool):
        title += f": {count(alarms, 'alarm')}"
        if alarms and isinstance(first, int):
            title += f", first at stage {first}"
    return title


def _detector_scale(ax, values: np.ndarray, threshold: float | None) -> None:
    """Log y when the finite values and the threshold are positive and span decades."""
    drawn = values[np.isfinite(values)]
    if threshold is not None:
        drawn = np.append(drawn, threshold)
    if drawn.size and np.all(drawn > 0) and drawn.max() > DETECTOR_LOG_SPAN * drawn.min():
        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(LogFormatter())


def _plot_detector(ax, run: Run, name: str, i: int) -> None:
    """Detector ``name``'s statistic per stage (gaps where it had nothing to test), its
    threshold (dashed) and its alarms (the stages above the threshold, marked)."""
    values = np.asarray(run.statistics[name], dtype=float)
    stages = np.arange(1, values.size + 1)
    shown = np.where(np.isfinite(values), values, np.nan)
    ax.plot(
        stages,
        shown,
        "-",
        marker=".",
        ms=4,
        lw=1,
        color="black",
        label="statistic",
        gid=f"statistic-{i}",
    )
    threshold = _threshold_of(run, name)
    if threshold is not None:
        false_alarm = run.detectors.get(name, {}).get("false_alarm")
        label = f"threshold {threshold:.4g}"
        if isinstance(false_alarm, int | float) and not isinstance(false_alarm, bool):
            label += f" (false alarm {float(false_alarm):g} per stage)"
        ax.axhline(
            threshold,
            color=COLOURS["producer_goal"],
            ls="--",
            lw=1.2,
            label=label,
            gid=f"threshold-{i}",
        )
        alarms = alarm_stages(values, threshold)
        if alarms.size:
            ax.plot(
                alarms,
                values[alarms - 1],
                "o",
                ms=6,
                color=COLOURS["producer_goal"],
                mec="black",
                mew=0.6,
                zorder=5,
                label=f"alarm ({count(alarms.size, 'stage')})",
                gid=f"alarms-{i}",
            )
    if not np.any(np.isfinite(values)):
        ax.text(
            0.5,
            0.5,
            "no statistic at any stage",
            transform=ax.transAxes,
            ha="center",
            va="center",
            fontsize=9,
            color="0.4",
        )
    _detector_scale(ax, values, threshold)
    ax.set_title(_detector_title(run, name), fontsize=9, loc="left")
    ax.set_ylabel("statistic")
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
    if values.size == 1:
        ax.set_xlim(0.5, 1.5)  # stage 1 alone


def _drawn_detectors(run: Run) -> tuple[list[str], str]:
    """The detectors that get a panel and, when some are left out, the note saying so."""
    names = list(run.statistics)
    note = ""
    if len(names) > MAX_DRAWN_DETECTORS:
        note = f" (the first {MAX_DRAWN_DETECTORS} of {len(names)} detectors)"
    return names[:MAX_DRAWN_DETECTORS], note


def _detector_panels(axes, run: Run, names: list[str]) -> None:
    """One detector per axes; the stage axis labelled on the last."""
    for i, (ax, name) in enumerate(zip(axes, names, strict=True)):
        _plot_detector(ax, run, name, i + 1)
        if i < len(names) - 1:
            ax.tick_params(labelbottom=False)
    axes[-1].set_xlabel("stage $k$")
    count_axis(axes[-1].xaxis)


@_plain
def figure_detectors(run: Run) -> Figure:
    """Each detector's statistic against the stage, its threshold and its alarms.

    One panel per detector (the first :data:`MAX_DRAWN_DETECTORS`); the statistics are
    ``run.statistics`` (kept in run.json: a run read back draws the same), NaN where a
    detector had nothing to test.

    Raises
    ------
    ValueError
        The run has no detectors.
    """
    names, note = _drawn_detectors(run)
    if not names:
        raise ValueError(f"run {run.name!r} has no detectors")
    fig = Figure(figsize=(7, 0.8 + 2.0 * len(names)), layout="constrained")
    axes = fig.subplots(len(names), 1, sharex=True, squeeze=False)[:, 0]
    _detector_panels(list(axes), run, names)
    fig.suptitle(f"{literal(run.name)}: detectors{note}", fontsize=10)
    return fig


@_plain
def figure_signals(run: Run) -> Figure:
    """Producer actions ``u^p_k`` (top) and source intensities ``s^(i)_k`` (below), and for a
    run with detectors each one's statistic, threshold and alarms under them
    (:func:`figure_detectors`' panels)."""
    names, note = _drawn_detectors(run)
    if not names:
        fig = Figure(figsize=(7, 5.2), layout="constrained")
        ax_u, ax_s = fig.subplots(2, 1, sharex=True)
    else:
        fig = Figure(figsize=(7, 5.2 + 2.0 * len(names)), layout="constrained")
        ax_u, ax_s, *ax_d = fig.subplots(2 + len(names), 1, sharex=True)
    _plot_actions(ax_u, run)
    ax_u.tick_params(labelbottom=False)
    _plot_intensities(ax_s, run)
    title = "actions and intensities"
    if names:
        ax_s.tick_params(labelbottom=False)
        ax_s.set_xlabel("")
        _detector_panels(ax_d, run, names)
        title = f"actions, intensities and detectors{note}"
    fig.suptitle(f"{literal(run.name)}: {title}", fontsize=10)
    return fig


def receiver_of(run: Run) -> Receiver | None:
    """The receiver the run was made with, to redraw its gate; ``None`` if it cannot be had.

    A run just simulated carries its parts (``run.receiver``: a receiver passed to
    ``simulate`` is drawn with its own gate). A run read back from run.json records its
    scenario, not its parts: the receiver is rebuilt from it, the one place the figures
    build one. ``None`` when the recorded scenario no longer validates (a hand-edited
    run.json): the figures are then drawn without gates. Warnings of the scenario check (a
    field the model ignores) were shown when the run was made and are not repeated here.
    """
    if getattr(run, "receiver", None) is not None:
        return run.receiver
    from illusion.config.build import build_receiver
    from illusion.config.scenario import scenario_from_dict
    from illusion.errors import InputError

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return build_receiver(scenario_from_dict(run.scenario))
    except (InputError, KeyError, TypeError, ValueError):
        return None


def gate_of(
    run: Run, stage: int, receiver: Receiver | None = None
) -> tuple[np.ndarray, np.ndarray] | None:
    """The box ``(low, high)`` the receiver cut stage ``k``'s preimage with, if it has one.

    :meth:`illusion.receivers.gates.Gate.box` of the receiver's gate at ``iota^r_{k-1}`` and
    its action ``u^r_{k-1} = K_r (x_G^r - iota^r_{k-1})``: ``iota^r_{k-1} + Theta`` for the
    advanced receiver (eq. ITF_advanced), ``iota^r_{k-1} + u^r_{k-1} + Theta`` for the
    motion-aware one. ``None`` at stage 1, for a receiver without a gate, after an empty
    I-state, or when the receiver cannot be rebuilt.

    Parameters
    ----------
    run : Run
    stage : int
        ``k``, 1-based.
    receiver : Receiver, optional
        :func:`receiver_of` the run, when the caller already has it.

    Returns
    -------
    (low, high) : two (2,) arrays, or None
    """
    row = _row(run, stage)
    if row == 0:
        return None
    prev = run.istates[row - 1]
    if not np.all(np.isfinite(prev)):
        return None
    receiver = receiver_of(run) if receiver is None else receiver
    if receiver is None:
        return None
    box = receiver.gate.box(prev, receiver.policy(prev))
    if box is None:
        return None
    low, high = (np.asarray(b, dtype=float) for b in box)
    return (low, high) if np.all(np.isfinite(low)) and np.all(np.isfinite(high)) else None


def gate_text(receiver: Receiver | None, previous: str = "k-1") -> str:
    """How the figures name the receiver's gate at stage ``previous + 1``.

    A box gate (:class:`~illusion.receivers.gates.BoxGate`) as mathtext: ``iota^r_{k-1} +
    Theta``, or ``iota^r_{k-1} + u^r_{k-1} + Theta`` when its box moves with the receiver's own
    action (``motion``); any other gate by its own :attr:`~illusion.receivers.gates.Gate.label`,
    as text.
    """
    from illusion.receivers.gates import BoxGate

    gate = getattr(receiver, "gate", None)
    if gate is None or not isinstance(gate, BoxGate):
        return literal(getattr(gate, "label", "the gate"))
    motion = rf" + u^r_{{{previous}}}" if gate.motion else ""
    return rf"$\iota^r_{{{previous}}}{motion} + \Theta$"


def rejected_preimage(run: Run, stage: int) -> np.ndarray | None:
    """The point the measured circles meet at stage ``k`` when the I-state there is empty.

    ``(h^r)^{-1}(y_k)`` of Prop. (circles) with ``y_k`` what the receiver measured at its
    recorded position ``omega^r_k`` from the recorded source intensities ``s^(i)_k`` (eq.
    extr_sensor_map): the preimage its gate rejected. ``None`` when the I-state is not empty
    or the preimage itself is empty (then no gate was needed to reject it).

    Returns
    -------
    x : (2,) array, or None
    """
    row = _row(run, stage)
    if np.all(np.isfinite(run.istates[row])):
        return None
    position, source = run.positions[row], run.intensities[row]
    if not (np.all(np.isfinite(position)) and np.all(np.isfinite(source))):
        return None
    sensor = sensor_of(run)
    try:
        point = sensor.preimage(received_intensity(sensor.towers, source, position))
    except NumericalError:  # not resolved, or not one point: nothing to draw
        return None
    return None if point is None or not np.all(np.isfinite(point)) else np.asarray(point)


@dataclass(frozen=True)
class Rejection:
    """Why the receiver was not fooled at stage ``k``: its preimage fell outside its gate.

    Attributes
    ----------
    stage : int
        ``k``, the first stage whose I-state is empty.
    preimage : (2,) array
        :func:`rejected_preimage` at ``k``.
    low, high : (2,) arrays
        :func:`gate_of` at ``k``.
    gate : str
        The gate as figure text (:func:`gate_text` at ``k - 1``), e.g.
        ``$\\iota^r_{1} + \\Theta$``.
    """

    stage: int
    preimage: np.ndarray
    low: np.ndarray
    high: np.ndarray
    gate: str

    @property
    def box_text(self) -> str:
        """``[19, 21] x [29, 31]``, as the run's reason writes it."""
        (a, c), (b, d) = self.low, self.high
        return f"[{_num(a)}, {_num(b)}] x [{_num(c)}, {_num(d)}]"

    @property
    def point_text(self) -> str:
        return f"({_num(self.preimage[0])}, {_num(self.preimage[1])})"


def _num(v: float) -> str:
    return f"{float(v):.3g}"


def rejection(run: Run, receiver: Receiver | None = None) -> Rejection | None:
    """The :class:`Rejection` that ended ``run``, or ``None`` if no gate caught the producer.

    The first stage with an empty I-state whose circles still meet (at
    :func:`rejected_preimage`) and whose receiver had a gate (:func:`gate_of`). ``receiver``:
    the run's, when the caller has it already (:func:`receiver_of`).
    """
    empty = _empty_rows(run)
    if not empty.size:
        return None
    stage = int(empty[0]) + 1
    point = rejected_preimage(run, stage)
    if point is None:
        return None
    receiver = receiver_of(run) if receiver is None else receiver
    box = gate_of(run, stage, receiver)
    if box is None:
        return None
    return Rejection(stage, point, box[0], box[1], gate_text(receiver, f"{stage - 1}"))


def _draw_rejection(ax, run: Run, caught: Rejection, window) -> list[Line2D]:
    """The gate (a box), the rejected preimage (a cross) and the jump to it, labelled.

    Drawn by :func:`_draw_gate_and_jump`, labelled by :func:`_label_rejection`; returns the
    legend handles of what was drawn (:func:`_rejection_handles`).
    """
    _draw_gate_and_jump(ax, run, caught)
    _label_rejection(ax, caught, window)
    return _rejection_handles(caught)


def _draw_gate_and_jump(ax, run: Run, caught: Rejection) -> None:
    """The gate (a box from ``caught.low`` to ``caught.high``), the dotted jump from the
    I-state before the catch to the rejected preimage, and the preimage (a cross)."""
    k = caught.stage
    ax.add_patch(
        Rectangle(
            caught.low,
            *(caught.high - caught.low),
            fill=False,
            lw=1.6,
            color=COLOURS["gate"],
            zorder=7.5,  # over the position's dot, which may sit inside a small gate
            gid=f"gate-{k}",
        )
    )
    prev = run.istates[k - 2]
    ax.plot(
        [prev[0], caught.preimage[0]],
        [prev[1], caught.preimage[1]],
        ":",
        color=COLOURS["istate"],
        lw=1.2,
        zorder=4,
        gid=f"rejected-jump-{k}",
    )
    ax.plot(*caught.preimage, **REJECTED_STYLE, gid=f"rejected-{k}")


def _label_rejection(ax, caught: Rejection, window) -> None:
    """The labels of the rejected preimage and of the gate, each pointing away from the other
    and towards the middle of ``window`` ``((x0, x1), (y0, y1))``, inside the axes."""
    k = caught.stage
    (x0, x1), (y0, y1) = window
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    for anchor, text, gid in (
        (caught.preimage, f"rejected preimage\n{caught.point_text}", f"rejected-label-{k}"),
        (
            (caught.low + caught.high) / 2,
            f"gate {caught.gate}\n{caught.box_text}",
            f"gate-label-{k}",
        ),
    ):
        # Labels point away from the other one and towards the window's middle, in the axes.
        right = anchor[0] <= centre[0]
        up = anchor[1] <= centre[1]
        ax.annotate(
            text,
            anchor,
            xytext=(14 if right else -14, 12 if up else -12),
            textcoords="offset points",
            ha="left" if right else "right",
            va="bottom" if up else "top",
            fontsize=8,
            color="black",
            bbox=_LABEL_BOX,
            arrowprops={"arrowstyle": "-", "color": "0.35", "lw": 0.8},
            zorder=9,
            gid=gid,
        )


def _rejection_handles(caught: Rejection) -> list[Line2D]:
    """The legend handles of the gate and of the rejected preimage, naming the stage."""
    k = caught.stage
    return [
        Line2D([], [], color=COLOURS["gate"], lw=1.6, label=f"gate {caught.gate} (stage {k})"),
        Line2D(
            [],
            [],
            ls=":",
            marker="X",
            ms=9,
            color=COLOURS["istate"],
            mec="black",
            mew=0.6,
            label=f"preimage rejected by the gate (stage {k})",
        ),
    ]


# ---------------------------------------------------------------------------------------------
# Beliefs beyond points: the credible ellipse of a Gaussian I-state, the outline of a set


#: At most this many stages' beliefs are drawn faint along a path (every k-th and the last).
MAX_FAINT_BELIEFS = 8

#: How far past the scene's window (a fraction of its span) a belief may widen the window.
BELIEF_REACH = 0.5


@dataclass(frozen=True)
class CredibleEllipse:
    """The ``1 - alpha`` credible ellipse of ``N(mean, cov)``: ``{x | (x - mean)^T cov^-1
    (x - mean) <= chi2_2(1 - alpha)}``, ``chi2_2(1 - alpha) = -2 ln alpha``
    (:attr:`illusion.istate.Gaussian.radius2`).

    With ``cov = V diag(lambda) V^T`` (eigenvalues descending), the semi-axes are
    ``sqrt(radius2 * lambda_i)`` along the eigenvectors ``v_i``.

    Attributes
    ----------
    centre : (2,) array
        The mean.
    width, height : float
        The full axes, ``2 sqrt(radius2 * lambda_1)`` (the major) and
        ``2 sqrt(radius2 * lambda_2)``, as :class:`matplotlib.patches.Ellipse` takes them.
    angle : float
        Degrees from the ``x_1`` axis to the major axis ``v_1``.
    alpha : float
    """

    centre: np.ndarray
    width: float
    height: float
    angle: float
    alpha: float

    @property
    def half_extent(self) -> np.ndarray:
        """``(2,)``: half the sides of the ellipse's bounding box, ``sqrt(radius2 * diag cov)``."""
        t = np.radians(self.angle)
        a, b = self.width / 2, self.height / 2
        return np.hypot([a * np.cos(t), a * np.sin(t)], [b * np.sin(t), b * np.cos(t)])


def credible_ellipse(belief: Gaussian) -> CredibleEllipse | None:
    """:class:`CredibleEllipse` of a Gaussian I-state; ``None`` when its mean or covariance is
    not finite or the covariance is not positive semi-definite (nothing can be drawn)."""
    mean = np.asarray(belief.mean, dtype=float)
    cov = np.asarray(belief.cov, dtype=float)
    if mean.shape != (2,) or cov.shape != (2, 2):
        return None
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))):
        return None
    lam, vec = np.linalg.eigh((cov + cov.T) / 2)  # ascending
    if lam[0] < -1e-12 * max(abs(lam[1]), np.finfo(float).tiny) or lam[1] <= 0:
        return None
    r2 = belief.radius2
    major, minor = vec[:, 1], np.sqrt(r2 * np.clip(lam, 0.0, None))
    return CredibleEllipse(
        centre=mean,
        width=float(2 * minor[1]),
        height=float(2 * minor[0]),
        angle=float(np.degrees(np.arctan2(major[1], major[0]))),
        alpha=float(belief.alpha),
    )


@dataclass(frozen=True)
class SetOutline:
    """What is drawn of a set-valued I-state: its pieces' exterior rings and their holes.

    Attributes
    ----------
    rings : list of (m, 2) arrays
        Exterior rings, as the I-state's ``outlines()`` gives them (closed or not).
    holes : list of (m, 2) arrays
        Interior rings (its ``holes()``, when it has them).
    """

    rings: list[np.ndarray]
    holes: list[np.ndarray]


def _rings(rings: object) -> list[np.ndarray]:
    """The rings that can be drawn: finite ``(m, 2)`` arrays, ``m >= 3``."""
    kept = [np.asarray(ring, dtype=float) for ring in rings]
    return [
        r
        for r in kept
        if r.ndim == 2 and r.shape[1] == 2 and len(r) >= 3 and np.all(np.isfinite(r))
    ]


def belief_outlines(belief: object) -> SetOutline | None:
    """The outline of a set-valued I-state, or ``None`` (another kind, an empty set).

    From the I-state's own ``outlines()`` (the exterior rings of the set-valued receiver's
    pieces) and ``holes()`` when it has one, or the vertices of a
    :class:`~illusion.istate.Region`. A ring that is not a finite ``(m, 2)`` array is left out.
    """
    outlines = getattr(belief, "outlines", None)
    if callable(outlines):
        rings = _rings(outlines())
    elif isinstance(belief, Region) and not belief.is_empty:
        rings = _rings([belief.vertices])
    else:
        return None
    holes = getattr(belief, "holes", None)
    return SetOutline(rings, _rings(holes()) if callable(holes) else []) if rings else None


def belief_of(run: Run, row: int) -> CredibleEllipse | SetOutline | None:
    """What is drawn of row ``row``'s I-state beyond its point: its credible ellipse (a
    Gaussian I-state), its outlines (a set), or ``None`` (a point, the empty set, an I-state
    of another kind, or a run without its I-state values, such as one read from run.json)."""
    values = getattr(run, "istate_values", None)
    if values is None or len(values) != len(run.istates):
        return None
    belief = values[row]
    if isinstance(belief, Gaussian):
        return credible_ellipse(belief)
    return belief_outlines(belief)


def belief_kind(value: object) -> str | None:
    """``"ellipse"`` for a Gaussian I-state, ``"set"`` for a set-valued one (an ``outlines()``
    or a non-empty :class:`~illusion.istate.Region`), else ``None``: what :func:`belief_of`
    would draw, told from the type alone (cheap for every row of a long run)."""
    if isinstance(value, Gaussian):
        return "ellipse"
    if callable(getattr(value, "outlines", None)):
        return "set"
    return "set" if isinstance(value, Region) and not value.is_empty else None


def belief_kinds(run: Run) -> set[str]:
    """:func:`belief_kind` of every I-state value of the run (``set()`` without them)."""
    values = getattr(run, "istate_values", None)
    if values is None or len(values) != len(run.istates):
        return set()
    return {kind for kind in map(belief_kind, values) if kind is not None}


def belief_rows(run: Run, most: int = MAX_FAINT_BELIEFS) -> list[int]:
    """The rows whose beliefs are drawn faint: of the rows with a belief (:func:`belief_kind`),
    every ``k``-th from the first, ``k`` the smallest stride giving at most ``most``, and the
    last; of those, the ones that can be drawn (:func:`belief_of`)."""
    values = getattr(run, "istate_values", None)
    if values is None or len(values) != len(run.istates):
        return []
    rows = [j for j, value in enumerate(values) if belief_kind(value) is not None]
    if not rows:
        return []
    stride = -(-len(rows) // max(1, most))
    return [j for j in sorted({*rows[::stride], rows[-1]}) if belief_of(run, j) is not None]


def _belief_corners(shape: CredibleEllipse | SetOutline) -> np.ndarray:
    """``(m, 2)`` points whose bounding box is the belief's."""
    if isinstance(shape, CredibleEllipse):
        h = shape.half_extent
        return np.array([shape.centre - h, shape.centre + h])
    return np.vstack(shape.rings)


def belief_window(
    run: Run, rows: list[int], extra: tuple[np.ndarray, ...] = ()
) -> tuple[tuple[float, float], tuple[float, float]]:
    """``_limits`` of the run and ``extra``, widened to hold the beliefs of ``rows``, but by
    at most :data:`BELIEF_REACH` of the window's span on each side (a belief much larger than
    the scene would shrink the scene to nothing: it is drawn clipped). Without beliefs, exactly
    ``_limits``."""
    window = _limits(run, extra=extra)
    shapes = [s for s in (belief_of(run, j) for j in rows) if s is not None]
    if not shapes:
        return window
    (x0, x1), (y0, y1) = window
    reach = BELIEF_REACH * max(x1 - x0, y1 - y0)
    low, high = np.array([x0, y0]) - reach, np.array([x1, y1]) + reach
    corners = np.clip(np.vstack([_belief_corners(s) for s in shapes]), low, high)
    return _limits(run, extra=(*extra, corners))


def _draw_belief(ax, shape: CredibleEllipse | SetOutline, gid: str, *, faint: bool) -> None:
    """A credible ellipse or a set's outlines, faint (an edge) or strong (an edge and a light
    fill), in the I-state's colour; a set's holes as dashed edges (gids ``GID-hole-i``)."""
    style: dict[str, Any] = {"ec": COLOURS["istate"], "zorder": 3.5}
    if faint:
        style |= {"fill": False, "lw": 0.8, "alpha": 0.45}
    else:
        style |= {"fc": (*mpl.colors.to_rgb(COLOURS["istate"]), 0.12), "lw": 1.5}
    if isinstance(shape, CredibleEllipse):
        ax.add_patch(
            Ellipse(shape.centre, shape.width, shape.height, angle=shape.angle, gid=gid, **style)
        )
        return
    for i, ring in enumerate(shape.rings):
        ax.add_patch(Polygon(ring, closed=True, gid=f"{gid}-{i + 1}", **style))
    hole = style | {"fill": False, "ls": "--"}
    for i, ring in enumerate(shape.holes):
        ax.add_patch(Polygon(ring, closed=True, gid=f"{gid}-hole-{i + 1}", **hole))


def _belief_handles(run: Run, rows: list[int], strong: bool) -> dict[str, object]:
    """Legend entries of the beliefs drawn: the strong one's (a panel's own stage, when
    ``strong``) and the faint ones' at ``rows`` (0-based; named as 1-based stages)."""
    shapes = [belief_of(run, j) for j in rows]
    ellipse = next((s for s in shapes if isinstance(s, CredibleEllipse)), None)
    if ellipse is not None:
        what = rf"$1 - \alpha$ credible ellipse of $\iota^r_k$ ($\alpha = {ellipse.alpha:g}$)"
    else:
        what = r"set I-state $\iota^r_k$"
    handles: dict[str, object] = {}
    if strong:
        fc = (*mpl.colors.to_rgb(COLOURS["istate"]), 0.12)
        handles["belief"] = Patch(fc=fc, ec=COLOURS["istate"], lw=1.5, label=what)
    stages = ", ".join(str(j + 1) for j in rows)
    faint = f"the same, faint, at stages {stages}" if strong else f"{what},\nstages {stages}"
    handles["beliefs"] = Patch(fill=False, ec=COLOURS["istate"], lw=0.8, alpha=0.45, label=faint)
    return handles


# ---------------------------------------------------------------------------------------------
# The scene (Fig. 1a), one panel per stage


@dataclass(frozen=True)
class _Scene:
    """What every panel of :func:`figure_scene` shares: the run, its sensor model ``h^r``, its
    rebuilt receiver, the gate's catch, the window and the scene's size ``span``."""

    run: Run
    sensor: CalibratedSensor
    receiver: Receiver | None
    caught: Rejection | None
    window: tuple[tuple[float, float], tuple[float, float]]
    span: float
    faint: tuple[int, ...] = ()

    @classmethod
    def of(cls, run: Run, stages: list[int] = ()) -> _Scene:
        """The scene of ``run`` for panels of ``stages`` (1-based): the window holds their
        beliefs and the faint ones (:func:`belief_rows`, :func:`belief_window`)."""
        receiver = receiver_of(run)
        caught = rejection(run, receiver)
        extra = () if caught is None else (caught.preimage, caught.low, caught.high)
        faint = belief_rows(run)
        drawn = sorted({*faint, *(k - 1 for k in stages)})
        window = (x0, x1), (y0, y1) = belief_window(run, drawn, extra=extra)
        # The scene's size and place: a gap below 1e-9 of it is round-off, drawn as 0.
        span = max(x1 - x0, y1 - y0, float(np.max(np.abs(window))))
        return cls(run, sensor_of(run), receiver, caught, window, span, tuple(faint))


def _draw_faint_paths(ax, run: Run) -> None:
    """Both whole paths, ``omega^r`` and ``iota^r``, faint behind the stage drawn."""
    for rows, colour, gid in (
        (run.positions, COLOURS["position"], "position-path"),
        (run.istates, COLOURS["istate"], "istate-path"),
    ):
        ax.plot(*finite_rows(rows).T, "-", color=colour, lw=1, alpha=0.35, gid=gid)


def _draw_true_circles(ax, towers: np.ndarray, position: np.ndarray, k: int) -> None:
    """Dotted circles of the true distances ``||t^(i) - omega^r_k||``, which meet at
    ``omega^r_k`` (none for a position that is not finite)."""
    drawn = towers[:MAX_DRAWN_TOWERS] if np.all(np.isfinite(position)) else ()
    for i, t in enumerate(drawn):
        ax.add_patch(
            Circle(
                t,
                float(np.linalg.norm(t - position)),
                fill=False,
                ls=":",
                lw=1.0,
                color=COLOURS["position"],
                alpha=0.8,
                gid=f"actual-{k}-{i + 1}",
            )
        )


def _draw_perceived_circles(ax, scene: _Scene, row: int, k: int) -> None:
    """Dashed circles of radius ``d_i = sqrt(s_c^(i) / r^(i) - 1)`` from what the receiver
    measured at stage ``k`` (Prop. circles), which meet at its I-state."""
    run, sensor = scene.run, scene.sensor
    y = received_intensity(sensor.towers, run.intensities[row], run.positions[row])
    radii = sensor.radii(y)
    if radii is None:
        return
    for i, (t, d) in enumerate(zip(sensor.towers, radii, strict=True)):
        if i == MAX_DRAWN_TOWERS:
            break
        ax.add_patch(
            Circle(
                t,
                float(d),
                fill=False,
                ls="--",
                lw=1.4,
                color=COLOURS["istate"],
                gid=f"perceived-{k}-{i + 1}",
            )
        )


def _draw_gate(ax, scene: _Scene, k: int, handles: dict[str, object]) -> None:
    """The gate of stage ``k`` (a box), or at the stage it caught the producer the gate and
    the rejected preimage, labelled (:func:`_draw_rejection`); their legend entries go into
    ``handles``."""
    box = gate_of(scene.run, k, scene.receiver)
    if box is not None:
        label = f"gate {gate_text(scene.receiver)}"
        handles.setdefault("gate", Line2D([], [], color=COLOURS["gate"], lw=1.2, label=label))
    caught = scene.caught
    if caught is not None and caught.stage == k:
        _, handles["rejected"] = _draw_rejection(ax, scene.run, caught, scene.window)
    elif box is not None:
        low, high = box
        ax.add_patch(
            Rectangle(
                low, *(high - low), fill=False, lw=1.2, color=COLOURS["gate"], gid=f"gate-{k}"
            )
        )


def _draw_points(ax, scene: _Scene, row: int, k: int) -> str:
    """``omega^r_k`` and ``iota^r_k`` as dots; returns the panel's title (their distance)."""
    position, istate = scene.run.positions[row], scene.run.istates[row]
    dot = {"ms": 8, "mec": "white", "zorder": 7}
    ax.plot(*position, "o", color=COLOURS["position"], **dot, gid=f"position-{k}")
    if not np.all(np.isfinite(istate)):
        return f"stage $k = {k}$: I-state empty"
    ax.plot(*istate, "o", color=COLOURS["istate"], **dot, gid=f"istate-{k}")
    gap = float(np.linalg.norm(istate - position))
    gap_text = "0" if gap <= 1e-9 * scene.span else f"{gap:.3g}"
    return rf"stage $k = {k}$, $\|\iota^r_k - \omega^r_k\| = {gap_text}$"


def _draw_beliefs(ax, scene: _Scene, row: int, handles: dict[str, object]) -> None:
    """The beliefs beyond points: row ``row``'s strong, the faint ones of the scene's
    :func:`belief_rows` (but ``row``'s) light; their legend entries go into ``handles``.
    Nothing for a run without such beliefs."""
    shape = belief_of(scene.run, row)
    for j in scene.faint:
        if j != row:
            _draw_belief(ax, belief_of(scene.run, j), f"belief-faint-{row + 1}-{j + 1}", faint=True)
    if shape is not None:
        _draw_belief(ax, shape, f"belief-{row + 1}", faint=False)
    if shape is not None or scene.faint:
        for key, handle in _belief_handles(scene.run, list(scene.faint), shape is not None).items():
            handles.setdefault(key, handle)


def _scene_panel(ax, scene: _Scene, k: int, handles: dict[str, object], first: bool) -> None:
    """One panel of :func:`figure_scene`: stage ``k`` (1-based)."""
    run, row = scene.run, _row(scene.run, k)
    _draw_faint_paths(ax, run)
    reference = reference_of(run)
    if reference is not None:  # a tracking run: above the faint paths
        ax.plot(*reference.T, **REFERENCE_STYLE, gid=f"reference-{k}")
        label = r"reference $r_k$ (target of $\omega^r_k$)"
        handles.setdefault("reference", Line2D([], [], **REFERENCE_STYLE, label=label))
    _draw_towers_and_goals(ax, run)
    _draw_true_circles(ax, scene.sensor.towers, run.positions[row], k)
    _draw_perceived_circles(ax, scene, row, k)
    _draw_gate(ax, scene, k, handles)
    _draw_beliefs(ax, scene, row, handles)
    ax.set_title(_draw_points(ax, scene, row, k), fontsize=9)
    _map_axes(ax, adjustable="box")
    (x0, x1), (y0, y1) = scene.window
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    outside = draw_towers_outside(ax, scene.sensor.towers, scene.window)
    if outside:
        handles.setdefault("outside", _outside_handle(outside, len(scene.sensor.towers)))
    if not first:
        ax.set_ylabel("")


def _marker(colour: str, marker: str, ms: float, label: str, **style: Any) -> Line2D:
    """A legend entry of a marker alone."""
    return Line2D([], [], ls="none", marker=marker, ms=ms, color=colour, label=label, **style)


def _scene_legend(n_towers: int) -> list[Line2D]:
    """The legend entries :func:`figure_scene` always has (the gates' come after them)."""
    # Circles of the first MAX_DRAWN_TOWERS towers only: thousands of them would hide the scene.
    of = f" (towers 1..{MAX_DRAWN_TOWERS} of {n_towers})" if n_towers > MAX_DRAWN_TOWERS else ""
    true_distances = r"true distances $\|t^{(i)} - \omega^r_k\|$" + of
    perceived = r"perceived $d_i = \sqrt{s_c^{(i)} / r^{(i)} - 1}$" + of
    return [
        _marker(COLOURS["position"], "o", 8, r"position $\omega^r_k$", mec="white"),
        Line2D([], [], ls=":", color=COLOURS["position"], label=true_distances),
        _marker(COLOURS["istate"], "o", 8, r"I-state $\iota^r_k$", mec="white"),
        Line2D([], [], ls="--", color=COLOURS["istate"], label=perceived),
        Line2D([], [], color=COLOURS["position"], alpha=0.35, label="true path"),
        Line2D([], [], color=COLOURS["istate"], alpha=0.35, label="I-state path"),
        _marker(COLOURS["tower"], "^", 8, "towers" if not of else f"towers ({n_towers})"),
        _marker(COLOURS["receiver_goal"], "*", 12, r"receiver goal $x_G^r$"),
        _marker(COLOURS["producer_goal"], "X", 9, r"producer goal $x_G^p$"),
    ]


@_plain
def figure_scene(run: Run, stages: list[int] | None = None) -> Figure:
    """The scene of Fig. 1a at chosen stages: what the receiver measures and what it believes.

    One panel per stage. Each shows the towers, both goals, both whole paths (faint), the true
    position ``omega^r_k`` with the circles of its true distances (dotted, blue), and the
    circles of the trilateration the receiver computes from what it measured, of radius
    ``d_i = sqrt(s_c^(i) / r^(i) - 1)`` (dashed, orange), which meet at its I-state
    ``iota^r_k``. For a receiver with a gate the gate (e.g. ``iota_{k-1} + Theta``) is drawn
    too; at the stage a gate caught the producer (:func:`rejection`), the point the circles
    meet at (the preimage the gate rejected) and the gate are marked and labelled with their
    coordinates.

    Parameters
    ----------
    run : Run
    stages : list of int, optional
        1-based stages; by default the first, a middle and the last.
    """
    stages = default_stages(run) if stages is None else [int(k) for k in stages]
    if not stages:
        raise ValueError("figure_scene needs at least one stage")
    for k in stages:
        _row(run, k)  # every stage in range before anything is drawn
    n = len(stages)
    fig = Figure(figsize=(max(3.9 * n + 0.4, 7.0), 4.9), layout="constrained")
    axes = fig.subplots(1, n, sharex=True, sharey=True, squeeze=False)[0]
    scene = _Scene.of(run, stages)
    handles: dict[str, object] = {}
    for i, (ax, k) in enumerate(zip(axes, stages, strict=True)):
        _scene_panel(ax, scene, k, handles, first=i == 0)
    fig.legend(
        handles=[*_scene_legend(len(scene.sensor.towers)), *handles.values()],
        loc="outside lower center",
        ncols=min(4, 2 + n),
        fontsize=8,
        frameon=False,
    )
    fig.suptitle(f"{literal(run.name)}: what the receiver measures and believes", fontsize=10)
    return fig


@dataclass(frozen=True)
class SensorExample:
    """One tower's reading, to show how a changed source intensity shifts the distance.

    Parameters
    ----------
    calibration : float
        ``s_c``, what the receiver assumes the tower transmits.
    source : float
        ``s``, what the tower actually transmits.
    actual_distance : float
        ``||t - omega^r||``, the true distance.
    tower, stage : int, optional
        Where the example comes from (1-based), for the title.
    run : str, optional
        The name of the run it comes from, for the title.
    """

    calibration: float
    source: float
    actual_distance: float
    tower: int | None = None
    stage: int | None = None
    run: str | None = None

    @property
    def measured(self) -> float:
        """``r = s / (1 + ||t - omega||^2)``, eq. (extr_sensor_map)."""
        return self.source / (1.0 + self.actual_distance**2)

    @property
    def perceived_distance(self) -> float:
        """``d = sqrt(s_c / r - 1)``, Prop. (circles); NaN when ``r > s_c`` or ``r`` is not a
        positive finite number (a run that lost its precision may record such a reading)."""
        r = self.measured
        if not (np.isfinite(r) and r > 0 and np.isfinite(self.calibration)):
            return float("nan")
        d2 = self.calibration / r - 1.0
        return float(np.sqrt(d2)) if d2 >= 0 else float("nan")


#: The example of :func:`figure_sensor_model` without a run: a tower turned down to a fifth.
DEFAULT_EXAMPLE = SensorExample(calibration=1.0, source=0.2, actual_distance=2.0)


def sensor_example(run: Run) -> SensorExample:
    """The tower and stage of ``run`` whose perceived distance is shifted the most."""
    sensor = sensor_of(run)
    rows = run.positions.shape[0]
    # Blocks of stages, each (stages, n_towers) at once as SensorExample computes one reading:
    # a long run with thousands of towers is millions of readings, in bounded memory.
    block = max(1, _BLOCK // max(1, sensor.n_towers))
    best, best_shift = None, -np.inf
    for first in range(0, rows, block):
        shift, actual = _shifts(
            sensor, run.positions[first : first + block], run.intensities[first : first + block]
        )
        if shift.size == 0:
            continue
        j, i = np.unravel_index(int(np.argmax(shift)), shift.shape)
        if shift[j, i] > best_shift:  # strictly: the earliest reading of the largest shift
            best_shift = float(shift[j, i])
            best = SensorExample(
                float(sensor.calibration[i]),
                float(run.intensities[first + j, i]),
                float(actual[j, i]),
                tower=int(i) + 1,
                stage=first + int(j) + 1,
                run=run.name,
            )
    if best is None or best_shift <= 1e-9 * (1.0 + best.actual_distance):
        return DEFAULT_EXAMPLE
    return best


#: Readings per block of :func:`sensor_example`.
_BLOCK = 200_000


def _shifts(
    sensor: CalibratedSensor, positions: np.ndarray, source: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``|d - ||t^(i) - omega_k|||`` per stage and tower (``-inf`` where it is not finite), and
    the actual distances: :attr:`SensorExample.perceived_distance` for ``(m, n_towers)`` readings.
    """
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        actual = np.linalg.norm(sensor.towers[None] - positions[:, None], axis=2)
        r = source / (1.0 + actual**2)
        calibration = np.broadcast_to(sensor.calibration, r.shape)
        ok = np.isfinite(r) & (r > 0) & np.isfinite(calibration)
        d2 = np.where(ok, calibration / np.where(ok, r, 1.0) - 1.0, np.nan)
        shift = np.abs(np.sqrt(np.where(d2 >= 0, d2, np.nan)) - actual)
    shift[~(np.isfinite(actual) & np.isfinite(source) & np.isfinite(shift))] = -np.inf
    return shift, actual


def _draw_laws(ax, d: np.ndarray, sc: float, s: float, factors: tuple[float, ...]) -> None:
    """``r = f s_c / (1 + d^2)`` for each factor (faint, labelled at the right), the receiver's
    model ``r = s_c / (1 + d^2)`` and the actual law ``r = s / (1 + d^2)``, against ``d``."""
    for f in factors:
        ax.plot(d, f * sc / (1 + d**2), color="0.72", lw=1, gid=f"factor-{f:g}")
        ax.annotate(
            f"$s = {f:g}\\,s_c$",
            (d[-1], f * sc / (1 + d[-1] ** 2)),
            fontsize=7,
            color="0.45",
            xytext=(-2, 3),
            textcoords="offset points",
            ha="right",
        )
    for law, colour, label, gid in (
        (sc, COLOURS["istate"], rf"receiver model $r = s_c/(1+d^2)$, $s_c = {sc:.3g}$", "model"),
        (s, COLOURS["position"], rf"actual $r = s/(1+d^2)$, $s = {s:.3g}$", "actual"),
    ):
        ax.plot(d, law / (1 + d**2), color=colour, lw=2.2, label=label, gid=gid)


def _mark_distance(
    ax, distance: float, r: float, colour: str, text: str, below: bool, gid: str
) -> None:
    """A distance at which the measured intensity ``r`` meets a law: a dot, a dotted vertical
    line and a label (below or above the dot)."""
    ax.plot([distance], [r], "o", color=colour, ms=8, mec="black", zorder=5, gid=gid)
    ax.axvline(distance, color=colour, ls=":", lw=1)
    ax.annotate(
        text,
        (distance, r),
        xytext=(0, -34 if below else 12),
        textcoords="offset points",
        ha="center",
        va="top" if below else "bottom",
        fontsize=8,
        color=colour,
        bbox=_LABEL_BOX,
    )


def _draw_reading(ax, ex: SensorExample) -> None:
    """The measured ``r`` (black), met by the actual law at the actual distance and by the
    receiver's model at the perceived one (when ``r <= s_c``)."""
    r, da, dp = ex.measured, ex.actual_distance, ex.perceived_distance
    ax.plot(
        [0, max(da, dp if np.isfinite(dp) else da)],
        [r, r],
        color=COLOURS["measured"],
        lw=1.2,
        label=f"measured $r = {r:.3g}$",
        gid="measured",
    )
    actual = f"actual\n$\\|t - \\omega^r\\| = {da:.3g}$"
    _mark_distance(ax, da, r, COLOURS["position"], actual, True, "actual-distance")
    if np.isfinite(dp):
        perceived = f"perceived\n$d = {dp:.3g}$"
        _mark_distance(ax, dp, r, COLOURS["istate"], perceived, False, "perceived-distance")


def _sensor_title(ex: SensorExample) -> str:
    """The title, with the run, tower and stage the example comes from."""
    where = [literal(ex.run)] if ex.run else []
    if ex.tower is not None:
        where.append(f"tower $t^{{({ex.tower})}}$")
    if ex.stage is not None:
        where.append(f"stage {ex.stage}")
    title = "sensor model and a changed source intensity"
    return title + (f"\n({', '.join(where)})" if where else "")


@_plain
def figure_sensor_model(
    example: SensorExample | None = None, factors: tuple[float, ...] = (0.1, 0.5, 2.0, 10.0)
) -> Figure:
    """Fig. 1b: intensity against distance, and the shift of a changed source intensity.

    The receiver's model ``r = s_c / (1 + d^2)`` (orange: what it believes), the actual law
    ``r = s / (1 + d^2)`` of the example's changed source intensity ``s`` (blue: what is
    true), and faint curves for other source intensities ``s = f s_c``. The black line is
    the intensity measured at the actual distance; it meets the actual law at the actual
    distance and the receiver's model at the perceived distance.

    Parameters
    ----------
    example : SensorExample, optional
        The reading to mark; :data:`DEFAULT_EXAMPLE` by default, :func:`sensor_example` gives
        the most shifted reading of a run.
    factors : tuple of float
        Other source intensities to draw, as multiples of ``s_c``.
    """
    ex = DEFAULT_EXAMPLE if example is None else example
    sc, s, da, dp = ex.calibration, ex.source, ex.actual_distance, ex.perceived_distance
    far = max(da, dp if np.isfinite(dp) else da, 1.0)
    d = np.linspace(0.0, 1.25 * far, 600)

    fig = Figure(figsize=(6.4, 4.6), layout="constrained")
    ax = fig.add_subplot()
    _draw_laws(ax, d, sc, s, factors)
    _draw_reading(ax, ex)
    ax.set_yscale("log")
    ax.set_xlim(0, d[-1])
    lowest = min(min(factors, default=1.0) * sc, s, sc) / (1 + d[-1] ** 2)
    highest = max(max(factors, default=1.0) * sc, s, sc)
    ax.set_ylim(lowest / 2, highest * 2)
    ax.set_xlabel("distance to the tower $d$")
    ax.set_ylabel("received intensity $r$")
    ax.grid(True, alpha=0.3, which="major")
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(_sensor_title(ex), fontsize=10)
    return fig


def _sensor_model_of(run: Run) -> Figure:
    """:func:`figure_sensor_model` of the run's most shifted reading (:func:`sensor_example`)."""
    return figure_sensor_model(sensor_example(run))


def figure_makers() -> dict[str, Callable[[Run], Figure]]:
    """How each figure of a run is made, by the file stem ``illusion plot`` saves it under."""
    return {
        "trajectory": figure_run,
        "scene": figure_scene,
        "signals": figure_signals,
        "sensor-model": _sensor_model_of,
    }


def figures(run: Run) -> dict[str, Figure]:
    """Every figure of a run, by the file stem ``illusion plot`` saves it under.

    The one entry to all of a run's figures (the run itself draws nothing: the core imports
    no figures).
    """
    return {name: make(run) for name, make in figure_makers().items()}


# ---------------------------------------------------------------------------------------------
# Output


def save_figure(fig: Figure, path: str | Path, *, dpi: int = DPI) -> None:
    """Save atomically, in the format of ``path``'s suffix (png, svg, pdf).

    The one saver of every figure of the package (the sweep's too): the same figure gives the
    same bytes. SVG and PDF carry no date (:data:`NO_DATES`), SVG element ids come from the
    fixed ``svg.hashsalt`` of :data:`FIGURE_RC`, and no text goes to TeX. These rcParams hold
    only while saving (an ``rc_context``): the caller's settings are left as they were.
    """
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower() or "png"
    metadata = NO_DATES.get(fmt)
    with plain_text():
        write_with(path, lambda handle: fig.savefig(handle, format=fmt, dpi=dpi, metadata=metadata))


def save_all(
    fig: Figure, stem: str | Path, formats: tuple[str, ...] = FORMATS, *, dpi: int = DPI
) -> list[Path]:
    """Save ``fig`` as ``stem.png``, ``stem.svg`` and ``stem.pdf`` (or ``formats``)."""
    stem = Path(stem)
    paths = [stem.parent / f"{stem.name}.{fmt}" for fmt in formats]
    if len(paths) == 1:  # one format: its save lays the figure out, one draw instead of two
        save_figure(fig, paths[0], dpi=dpi)
        return paths
    engine = fig.get_layout_engine()
    # Lay the figure out once and keep that layout for every format: the same picture in
    # each whatever the formats asked for, and constrained layout is half of a save's time.
    with plain_text():
        fig.draw_without_rendering()
    fig.set_layout_engine("none")
    try:
        for path in paths:
            save_figure(fig, path, dpi=dpi)
    finally:
        fig.set_layout_engine(engine)
    return paths


def png_bytes(fig: Figure, *, dpi: int = 110) -> bytes:
    """The figure as PNG bytes (for inline images)."""
    import io

    buffer = io.BytesIO()
    with plain_text():
        fig.savefig(buffer, format="png", dpi=dpi)
    return buffer.getvalue()
