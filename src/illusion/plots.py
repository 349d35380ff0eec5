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
* :func:`figures` -- all of them for one run, by name (what ``illusion plot`` writes).

Figures are plain :class:`matplotlib.figure.Figure` objects, not pyplot ones: nothing here
selects a backend, so they save headless and show inline in a notebook alike. Stage ``k`` is
row ``k - 1`` of the run's arrays, as in ``run.json``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib as mpl
import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Rectangle
from matplotlib.ticker import LogFormatter, MaxNLocator

from illusion.io import write_with
from illusion.run import Run
from illusion.sensing import CalibratedSensor, received_intensity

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
#: Tower intensity lines: colours not used for the paths above.
TOWER_CYCLE = ["#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f"]

#: Vector and raster formats written beside each other by :func:`save_all`.
FORMATS = ("png", "svg", "pdf")

#: Resolution of PNG output.
DPI = 150


def tower_colour(i: int) -> str:
    """The colour of tower ``i`` (0-based) in intensity plots."""
    return TOWER_CYCLE[i % len(TOWER_CYCLE)]


# ---------------------------------------------------------------------------------------------
# Pieces shared by the figures


def _towers(run: Run) -> np.ndarray:
    return np.array(run.scenario["towers"]["positions"], dtype=float)


def sensor_of(run: Run) -> CalibratedSensor:
    """The receiver's sensor model ``h^r`` of the run's scenario (1.0 calibration by default)."""
    towers = _towers(run)
    calibration = run.scenario["towers"].get("calibration") or [1.0] * len(towers)
    return CalibratedSensor(towers, np.array(calibration, dtype=float))


def perceived_radii(run: Run, stage: int) -> np.ndarray | None:
    """The circles' radii ``d_i = sqrt(s_c^(i) / r^(i) - 1)`` the receiver sees at ``stage``.

    ``r^(i)`` is what it measures at its true position ``omega^r_k`` from the actual source
    intensities ``s^(i)_k`` (eq. extr_sensor_map). ``None`` when some ``r^(i) > s_c^(i)``.

    Parameters
    ----------
    run : Run
    stage : int
        ``k``, 1-based (row ``k - 1``).

    Returns
    -------
    d : (n_towers,) array, or None
    """
    row = _row(run, stage)
    sensor = sensor_of(run)
    y = received_intensity(sensor.towers, run.intensities[row], run.positions[row])
    return sensor.radii(y)


def _row(run: Run, stage: int) -> int:
    rows = run.positions.shape[0]
    if not 1 <= stage <= rows:
        raise ValueError(f"stage {stage} is outside 1..{rows} of run {run.name!r}")
    return stage - 1


def default_stages(run: Run) -> list[int]:
    """The first, a middle and the last stage (fewer when the run is that short)."""
    rows = run.positions.shape[0]
    return sorted({1, (rows + 1) // 2, rows})


def _limits(run: Run, margin: float = 0.13) -> tuple[tuple[float, float], tuple[float, float]]:
    """A square-ish window holding the towers, both goals and both paths."""
    pts = [_towers(run), run.positions, run.receiver_goal[None], run.producer_goal[None]]
    finite = run.istates[np.all(np.isfinite(run.istates), axis=1)]
    pts.append(finite)
    allp = np.vstack([p for p in pts if p.size])
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    span = max(float(np.max(hi - lo)), 1e-9)
    centre = (lo + hi) / 2
    half = np.maximum((hi - lo) / 2, 0.0) + margin * span
    return (
        (float(centre[0] - half[0]), float(centre[0] + half[0])),
        (float(centre[1] - half[1]), float(centre[1] + half[1])),
    )


def _draw_towers_and_goals(ax, run: Run, *, labels: bool = True) -> None:
    towers = _towers(run)
    ax.scatter(
        *towers.T,
        marker="^",
        s=70,
        color=COLOURS["tower"],
        zorder=5,
        label=r"towers $t^{(i)}$" if labels else None,
        gid="towers",
    )
    centre = np.mean(towers, axis=0)
    for i, t in enumerate(towers):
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
    ax.plot(
        *run.receiver_goal,
        "*",
        ms=15,
        color=COLOURS["receiver_goal"],
        mec="white",
        mew=0.6,
        zorder=6,
        label=r"receiver goal $x_G^r$" if labels else None,
        gid="receiver-goal",
    )
    ax.plot(
        *run.producer_goal,
        "X",
        ms=11,
        color=COLOURS["producer_goal"],
        mec="white",
        mew=0.6,
        zorder=6,
        label=r"producer goal $x_G^p$" if labels else None,
        gid="producer-goal",
    )


def _map_axes(ax, adjustable: str = "datalim") -> None:
    ax.set_aspect("equal", adjustable=adjustable)
    ax.set_xlabel("$x_1$")
    ax.set_ylabel("$x_2$")
    ax.grid(True, alpha=0.3)


def _status(run: Run) -> str:
    if run.terminated:
        return "terminated"
    return f"ended early: {run.reason}" if run.reason else "ended early"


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
        ax.set_xlim(0.5, 2.5)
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


def _plot_intensities(ax, run: Run) -> None:
    """Each tower's source intensity ``s^(i)_k``, log scale when all are positive."""
    rows = np.arange(1, run.intensities.shape[0] + 1)
    sensor_cal = run.scenario["towers"].get("calibration")
    for i in range(run.intensities.shape[1]):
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
    values = run.intensities[np.isfinite(run.intensities)]
    if values.size and np.all(values > 0):
        ax.set_yscale("log")
        # Plain tick labels (0.01, 0.1, 1): as readable as 10^-2, and no mathtext to lay out.
        ax.yaxis.set_major_formatter(LogFormatter())
        ax.yaxis.set_minor_formatter(LogFormatter(labelOnlyBase=False, minor_thresholds=(1, 0.4)))
    ax.set_xlabel("stage $k$")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel("source intensity $s^{(i)}_k$")
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
    if rows.size == 1:
        ax.set_xlim(0.5, 2.5)


# ---------------------------------------------------------------------------------------------
# The figures


def figure_run(run: Run) -> Figure:
    """The run's figure: paths (left), ``u^p`` per axis and tower intensities (right).

    Handles runs of 0 or 1 stages and runs whose last I-state is empty (a NaN row): the
    I-state path stops at the last plausible I-state and a cross marks where the receiver
    stood when its I-state became empty.
    """
    fig = Figure(figsize=(11, 5.6), layout="constrained")
    grid = fig.add_gridspec(2, 2, width_ratios=[1.15, 1])
    ax_path = fig.add_subplot(grid[:, 0])
    ax_u = fig.add_subplot(grid[0, 1])
    ax_s = fig.add_subplot(grid[1, 1], sharex=ax_u)

    ax_path.plot(
        *run.positions.T,
        "-",
        color=COLOURS["position"],
        lw=1.8,
        marker=".",
        ms=3,
        label=r"position $\omega^r_k$",
        gid="position",
    )
    ax_path.plot(
        *run.istates.T,
        "-",
        color=COLOURS["istate"],
        lw=1.8,
        marker=".",
        ms=3,
        label=r"I-state $\iota^r_k$",
        gid="istate",
    )
    ax_path.plot(
        *run.positions[0],
        "o",
        color="black",
        ms=5,
        label=r"start $\omega^r_1$",
        zorder=6,
        gid="start",
    )
    _draw_towers_and_goals(ax_path, run)
    empty = _empty_rows(run)
    if empty.size:
        ax_path.plot(
            *run.positions[empty].T,
            "x",
            color=COLOURS["istate"],
            ms=10,
            mew=2.2,
            zorder=7,
            label=f"I-state empty (stage {empty[0] + 1})",
            gid="istate-empty",
        )
    _map_axes(ax_path)
    ax_path.update_datalim(np.array(_limits(run)).T)
    ax_path.legend(
        loc="upper center", bbox_to_anchor=(0.5, -0.1), ncols=3, fontsize=8, frameon=False
    )
    plural = "" if run.stages == 1 else "s"
    fig.suptitle(f"{run.name}: {run.stages} stage{plural}, {_status(run)}", fontsize=10, wrap=True)

    _plot_actions(ax_u, run)
    ax_u.tick_params(labelbottom=False)
    _plot_intensities(ax_s, run)
    return fig


def figure_signals(run: Run) -> Figure:
    """Producer actions ``u^p_k`` (top) and source intensities ``s^(i)_k`` (bottom)."""
    fig = Figure(figsize=(7, 5.2), layout="constrained")
    ax_u, ax_s = fig.subplots(2, 1, sharex=True)
    _plot_actions(ax_u, run)
    ax_u.tick_params(labelbottom=False)
    _plot_intensities(ax_s, run)
    fig.suptitle(f"{run.name}: actions and intensities", fontsize=10)
    return fig


def _gate(run: Run, row: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The box ``(low, high)`` the receiver's ITF cut row ``row``'s preimage with, if any."""
    if row == 0 or run.scenario.get("receiver", {}).get("model", "simple") == "simple":
        return None
    prev = run.istates[row - 1]
    if not np.all(np.isfinite(prev)):
        return None
    from illusion.errors import ScenarioError
    from illusion.scenario import scenario_from_dict
    from illusion.simulate import build_receiver

    try:
        receiver = build_receiver(scenario_from_dict(run.scenario))
    except ScenarioError:
        return None
    return receiver.gate(prev, receiver.policy(prev))


def figure_scene(run: Run, stages: list[int] | None = None) -> Figure:
    """The scene of Fig. 1a at chosen stages: what the receiver measures and what it believes.

    One panel per stage. Each shows the towers, both goals, both whole paths (faint), the true
    position ``omega^r_k`` with the circles of its true distances (dotted, blue), and the
    circles of the trilateration the receiver computes from what it measured, of radius
    ``d_i = sqrt(s_c^(i) / r^(i) - 1)`` (dashed, orange), which meet at its I-state
    ``iota^r_k``. For an advanced receiver the gate ``iota_{k-1} + Theta`` is drawn too; when
    the I-state is empty, the point the circles meet at (rejected by the gate) is marked.

    Parameters
    ----------
    run : Run
    stages : list of int, optional
        1-based stages; by default the first, a middle and the last.
    """
    stages = default_stages(run) if stages is None else [int(k) for k in stages]
    if not stages:
        raise ValueError("figure_scene needs at least one stage")
    rows = [_row(run, k) for k in stages]
    n = len(stages)
    fig = Figure(figsize=(3.9 * n + 0.4, 4.9), layout="constrained")
    axes = fig.subplots(1, n, sharex=True, sharey=True, squeeze=False)[0]
    sensor = sensor_of(run)
    towers = sensor.towers
    (x0, x1), (y0, y1) = _limits(run)
    handles: dict[str, object] = {}

    for ax, k, j in zip(axes, stages, rows, strict=True):
        ax.plot(
            *run.positions.T, "-", color=COLOURS["position"], lw=1, alpha=0.35, gid="position-path"
        )
        ax.plot(*run.istates.T, "-", color=COLOURS["istate"], lw=1, alpha=0.35, gid="istate-path")
        _draw_towers_and_goals(ax, run)
        position = run.positions[j]
        for i, t in enumerate(towers):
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
        y = received_intensity(towers, run.intensities[j], position)
        radii = sensor.radii(y)
        if radii is not None:
            for i, (t, d) in enumerate(zip(towers, radii, strict=True)):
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
        box = _gate(run, j)
        if box is not None:
            low, high = box
            ax.add_patch(
                Rectangle(
                    low, *(high - low), fill=False, lw=1.2, color=COLOURS["gate"], gid=f"gate-{k}"
                )
            )
            motion = run.scenario["receiver"].get("model") == "motion-aware"
            gate = r"\iota^r_{k-1} + u^r_{k-1} + \Theta" if motion else r"\iota^r_{k-1} + \Theta"
            handles["gate"] = Line2D([], [], color=COLOURS["gate"], lw=1.2, label=f"gate ${gate}$")
        ax.plot(
            *position,
            "o",
            color=COLOURS["position"],
            ms=8,
            mec="white",
            zorder=7,
            gid=f"position-{k}",
        )
        istate = run.istates[j]
        if np.all(np.isfinite(istate)):
            ax.plot(
                *istate,
                "o",
                color=COLOURS["istate"],
                ms=8,
                mec="white",
                zorder=7,
                gid=f"istate-{k}",
            )
            gap = float(np.linalg.norm(istate - position))
            gap_text = (
                "0" if gap <= 1e-9 * (1.0 + float(np.max(np.abs(position)))) else f"{gap:.3g}"
            )
            title = rf"stage $k = {k}$, $\|\iota^r_k - \omega^r_k\| = {gap_text}$"
        else:
            point = sensor.preimage(y)
            if point is not None:
                ax.plot(
                    *point,
                    "X",
                    color=COLOURS["istate"],
                    ms=9,
                    mec="black",
                    mew=0.6,
                    zorder=7,
                    gid=f"rejected-{k}",
                )
                handles["rejected"] = Line2D(
                    [],
                    [],
                    ls="none",
                    marker="X",
                    ms=9,
                    color=COLOURS["istate"],
                    mec="black",
                    mew=0.6,
                    label="trilateration, outside the gate",
                )
            title = f"stage $k = {k}$: I-state empty"
        ax.set_title(title, fontsize=9)
        _map_axes(ax, adjustable="box")
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        if ax is not axes[0]:
            ax.set_ylabel("")

    legend = [
        Line2D(
            [],
            [],
            ls="none",
            marker="o",
            ms=8,
            mec="white",
            color=COLOURS["position"],
            label=r"position $\omega^r_k$",
        ),
        Line2D(
            [],
            [],
            ls=":",
            color=COLOURS["position"],
            label=r"true distances $\|t^{(i)} - \omega^r_k\|$",
        ),
        Line2D(
            [],
            [],
            ls="none",
            marker="o",
            ms=8,
            mec="white",
            color=COLOURS["istate"],
            label=r"I-state $\iota^r_k$",
        ),
        Line2D(
            [],
            [],
            ls="--",
            color=COLOURS["istate"],
            label=r"perceived $d_i = \sqrt{s_c^{(i)} / r^{(i)} - 1}$",
        ),
        Line2D([], [], color=COLOURS["position"], alpha=0.35, label="true path"),
        Line2D([], [], color=COLOURS["istate"], alpha=0.35, label="I-state path"),
        Line2D([], [], ls="none", marker="^", ms=8, color=COLOURS["tower"], label="towers"),
        Line2D(
            [],
            [],
            ls="none",
            marker="*",
            ms=12,
            color=COLOURS["receiver_goal"],
            label=r"receiver goal $x_G^r$",
        ),
        Line2D(
            [],
            [],
            ls="none",
            marker="X",
            ms=9,
            color=COLOURS["producer_goal"],
            label=r"producer goal $x_G^p$",
        ),
        *handles.values(),
    ]
    fig.legend(
        handles=legend, loc="outside lower center", ncols=min(4, 2 + n), fontsize=8, frameon=False
    )
    fig.suptitle(f"{run.name}: what the receiver measures and believes", fontsize=10)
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
        """``d = sqrt(s_c / r - 1)``, Prop. (circles); NaN when ``r > s_c``."""
        d2 = self.calibration / self.measured - 1.0
        return float(np.sqrt(d2)) if d2 >= 0 else float("nan")


_LABEL_BOX = {"boxstyle": "round,pad=0.2", "fc": "white", "ec": "none", "alpha": 0.85}

#: The example of :func:`figure_sensor_model` without a run: a tower turned down to a fifth.
DEFAULT_EXAMPLE = SensorExample(calibration=1.0, source=0.2, actual_distance=2.0)


def sensor_example(run: Run) -> SensorExample:
    """The tower and stage of ``run`` whose perceived distance is shifted the most."""
    sensor = sensor_of(run)
    best, best_shift = None, -1.0
    for j in range(run.positions.shape[0]):
        actual = np.linalg.norm(sensor.towers - run.positions[j], axis=1)
        for i in range(sensor.n_towers):
            ex = SensorExample(
                float(sensor.calibration[i]),
                float(run.intensities[j, i]),
                float(actual[i]),
                tower=i + 1,
                stage=j + 1,
                run=run.name,
            )
            shift = abs(ex.perceived_distance - ex.actual_distance)
            if np.isfinite(shift) and shift > best_shift:
                best, best_shift = ex, shift
    if best is None or best_shift <= 1e-9 * (1.0 + best.actual_distance):
        return DEFAULT_EXAMPLE
    return best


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
    sc, s, da = ex.calibration, ex.source, ex.actual_distance
    r, dp = ex.measured, ex.perceived_distance
    far = max(da, dp if np.isfinite(dp) else da, 1.0)
    d = np.linspace(0.0, 1.25 * far, 600)

    fig = Figure(figsize=(6.4, 4.6), layout="constrained")
    ax = fig.add_subplot()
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
    ax.plot(
        d,
        sc / (1 + d**2),
        color=COLOURS["istate"],
        lw=2.2,
        label=rf"receiver model $r = s_c/(1+d^2)$, $s_c = {sc:.3g}$",
        gid="model",
    )
    ax.plot(
        d,
        s / (1 + d**2),
        color=COLOURS["position"],
        lw=2.2,
        label=rf"actual $r = s/(1+d^2)$, $s = {s:.3g}$",
        gid="actual",
    )
    ax.plot(
        [0, max(da, dp if np.isfinite(dp) else da)],
        [r, r],
        color=COLOURS["measured"],
        lw=1.2,
        label=f"measured $r = {r:.3g}$",
        gid="measured",
    )
    ax.plot(
        [da],
        [r],
        "o",
        color=COLOURS["position"],
        ms=8,
        mec="black",
        zorder=5,
        gid="actual-distance",
    )
    ax.axvline(da, color=COLOURS["position"], ls=":", lw=1)
    ax.annotate(
        f"actual\n$\\|t - \\omega^r\\| = {da:.3g}$",
        (da, r),
        xytext=(0, -34),
        textcoords="offset points",
        ha="center",
        va="top",
        fontsize=8,
        color=COLOURS["position"],
        bbox=_LABEL_BOX,
    )
    if np.isfinite(dp):
        ax.plot(
            [dp],
            [r],
            "o",
            color=COLOURS["istate"],
            ms=8,
            mec="black",
            zorder=5,
            gid="perceived-distance",
        )
        ax.axvline(dp, color=COLOURS["istate"], ls=":", lw=1)
        ax.annotate(
            f"perceived\n$d = {dp:.3g}$",
            (dp, r),
            xytext=(0, 12),
            textcoords="offset points",
            ha="center",
            va="bottom",
            fontsize=8,
            color=COLOURS["istate"],
            bbox=_LABEL_BOX,
        )
    ax.set_yscale("log")
    ax.set_xlim(0, d[-1])
    lowest = min(min(factors, default=1.0) * sc, s, sc) / (1 + d[-1] ** 2)
    highest = max(max(factors, default=1.0) * sc, s, sc)
    ax.set_ylim(lowest / 2, highest * 2)
    ax.set_xlabel("distance to the tower $d$")
    ax.set_ylabel("received intensity $r$")
    ax.grid(True, alpha=0.3, which="major")
    ax.legend(fontsize=8, loc="upper right")
    where = [ex.run] if ex.run else []
    if ex.tower is not None:
        where.append(f"tower $t^{{({ex.tower})}}$")
    if ex.stage is not None:
        where.append(f"stage {ex.stage}")
    title = "sensor model and a changed source intensity"
    ax.set_title(title + (f"\n({', '.join(where)})" if where else ""), fontsize=10)
    return fig


def figures(run: Run) -> dict[str, Figure]:
    """Every figure of a run, by the file stem ``illusion plot`` saves it under."""
    return {
        "trajectory": figure_run(run),
        "scene": figure_scene(run),
        "signals": figure_signals(run),
        "sensor-model": figure_sensor_model(sensor_example(run)),
    }


# ---------------------------------------------------------------------------------------------
# Output


def save_figure(fig: Figure, path: str | Path, *, dpi: int = DPI) -> None:
    """Save atomically, in the format of ``path``'s suffix (png, svg, pdf).

    SVG and PDF carry no date and fixed element ids, so the same figure gives the same file.
    """
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower() or "png"
    metadata = {"svg": {"Date": None}, "pdf": {"CreationDate": None}}.get(fmt)
    with mpl.rc_context({"svg.hashsalt": "illusion"}):
        write_with(path, lambda handle: fig.savefig(handle, format=fmt, dpi=dpi, metadata=metadata))


def save_all(
    fig: Figure, stem: str | Path, formats: tuple[str, ...] = FORMATS, *, dpi: int = DPI
) -> list[Path]:
    """Save ``fig`` as ``stem.png``, ``stem.svg`` and ``stem.pdf`` (or ``formats``)."""
    stem = Path(stem)
    paths = [stem.parent / f"{stem.name}.{fmt}" for fmt in formats]
    engine = fig.get_layout_engine()
    # Lay the figure out once and keep that layout for every format: the same picture in
    # each whatever the formats asked for, and constrained layout is half of a save's time.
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
    fig.savefig(buffer, format="png", dpi=dpi)
    return buffer.getvalue()
