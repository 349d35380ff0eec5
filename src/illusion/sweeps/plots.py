"""Figures of a sweep, written beside results.csv; every varied field is shown, none overplotted.

* ``map.png`` / ``map.svg`` (when ``receiver.start`` varies): one point per case at its
  starting position ``omega^r_1``, in three panels: the outcome (success, goal missed, caught
  implausible, ended otherwise, failed), the stages, and the producer goal error (log
  colour), with the towers and both goals drawn. With a ``[grid]`` over other fields there is
  one row of panels per grid point (facets, labelled with the point's values), so cases that
  differ in a grid field are never drawn over one another; the facet's own goals and towers
  are drawn when they are grid fields, and each case's goal (a small cross) when they are
  random fields.
* ``fields.png`` / ``.svg`` (when a field other than the start and ``run.seed`` varies): one
  panel per varied field (each component of a random vector), the field's value against the
  producer goal error, coloured by outcome; a grid field's values are spread apart (a fixed
  jitter per case). ``run.seed`` is a replicate, not a studied field: it has no panel.
* ``distributions.png`` / ``.svg``: histograms of stages, producer goal error and belief error.
* ``rates.png`` / ``.svg`` (when the base scenario has detectors and a ``[grid]`` field other
  than ``run.seed`` varies): per value of each such field, over the cases that share it (the
  seeds, say), the fraction that reached the producer's goal and each detector's pooled alarm
  rate (its alarms over the stages it tested, summed over those cases), each with its 95 %
  Clopper-Pearson interval (:func:`illusion.sweeps.conditions.clopper_pearson`; error bars
  never negative, :func:`~illusion.sweeps.conditions.error_bars`), with the detector's
  ``false_alarm`` and, for a stealth producer, ``alarm_budget`` x it drawn.

A figure that does not apply to the sweep is not drawn, and :func:`write_figures` says why in
one line (:func:`not_drawn`); a figure that fails to draw is said so too, never losing the
others.

Counts (stages, cases) have integer ticks. The scatter layers are rasterised in the SVGs, so
those stay small for big sweeps, and :func:`illusion.viz.plots.save_figure` saves every figure, so
two identical sweeps give byte-identical files. User text (names, grid values) is drawn
verbatim (:func:`illusion.viz.plots.literal`). Figures are plain
:class:`matplotlib.figure.Figure` objects (no pyplot, no backend chosen).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from illusion.sweeps.conditions import (
    alarms_of,
    clopper_pearson,
    error_bars,
    grid_index,
    is_start,
    stages_tested,
)
from illusion.sweeps.spec import SEED_PATH, Field, Sweep
from illusion.sweeps.summary import FIGURE_STEMS, Results
from illusion.viz.plots import COLOURS, literal, plain_text, save_all

START = ("receiver.start.0", "receiver.start.1")
#: Most rows of facets in the map; a bigger grid is drawn in its first ``MAX_FACETS`` points,
#: and the title says so.
MAX_FACETS = 12

#: Outcome classes of the success map, in drawing order, with their colours.
OUTCOMES = (
    ("failed", "#000000"),
    ("ended otherwise", "#9e9e9e"),
    ("caught implausible", "#d62728"),
    ("producer goal missed", "#ff7f0e"),
    ("success", "#2ca02c"),
)


def outcome(results: Results, radius: float) -> np.ndarray:
    """An index into :data:`OUTCOMES` per row."""
    out = np.ones(len(results), dtype=int)  # ended otherwise (budget, infeasible)
    out[~results.all_plausible] = 2
    out[results.terminated & results.all_plausible] = 3
    out[results.success(radius)] = 4
    out[results.failed] = 0
    return out


def map_columns(sweep: Sweep) -> bool:
    """Whether the sweep varies both coordinates of ``receiver.start``."""
    columns = {c for f in sweep.fields for c in f.columns}
    return all(c in columns for c in START)


def numeric_columns(sweep: Sweep) -> tuple[str, ...]:
    """Every varied column (text values read as NaN)."""
    return tuple(c for f in sweep.fields for c in f.columns)


def facet_fields(sweep: Sweep) -> tuple[Field, ...]:
    """The grid fields that make facets of the map: all but the start's own."""
    return tuple(f for f in sweep.grid if not is_start(f))


def _facets(sweep: Sweep, results: Results) -> list[tuple[str, dict[str, Any], np.ndarray]]:
    """``(label, {path: value}, row mask)`` per facet of the map, in grid order."""
    fields = facet_fields(sweep)
    if not fields:
        return [("", {}, np.ones(len(results), dtype=bool))]
    index = grid_index(sweep, results.case)
    keep = [k for k, f in enumerate(sweep.grid) if not is_start(f)]
    sub = index[keep]
    out = []
    for point in np.ndindex(*(len(f.values) for f in fields)):
        mask = np.all(sub == np.array(point)[:, None], axis=0)
        values = {f.path: f.values[k] for f, k in zip(fields, point, strict=True)}
        label = ", ".join(f"{path} = {_text(v)}" for path, v in values.items())
        out.append((label, values, mask))
    return out


def _text(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, list):
        return "[" + ", ".join(_text(v) for v in value) + "]"
    return str(value)


def _value(sweep: Sweep, facet: dict[str, Any], path: str) -> Any:
    """The base scenario's value at ``path``, or the facet's when it is a grid field."""
    if path in facet:
        return facet[path]
    node: Any = sweep.base
    for part in path.split("."):
        node = node[int(part)] if isinstance(node, list) else node[part]
    return node


def _scene(ax, sweep: Sweep, facet: dict[str, Any], results: Results, sel: np.ndarray) -> None:
    towers = np.array(_value(sweep, facet, "towers.positions"), dtype=float)
    ax.scatter(
        *towers.T,
        marker="^",
        s=70,
        color=COLOURS["tower"],
        zorder=4,
        edgecolors="white",
        linewidths=0.6,
        label="towers",
    )
    for who, marker, size, label in (
        ("receiver", "*", 15, r"receiver goal $x_G^r$"),
        ("producer", "X", 11, r"producer goal $x_G^p$"),
    ):
        path = f"{who}.goal"
        colour = COLOURS[f"{who}_goal"]
        columns = (f"{path}.0", f"{path}.1")
        if all(c in results.fields for c in columns) and path not in facet:  # random: per case
            gx, gy = results.fields[columns[0]][sel], results.fields[columns[1]][sel]
            ax.scatter(
                gx, gy, marker="x", s=12, color=colour, alpha=0.6, linewidths=0.8, zorder=5,
                rasterized=True, label=f"{label} (per case)",
            )  # fmt: skip
            continue
        goal = np.asarray(_value(sweep, facet, path), dtype=float)
        ax.plot(*goal, marker, ms=size, color=colour, mec="white", zorder=5, label=label)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(r"start $\omega^r_{1,1}$")
    ax.set_ylabel(r"start $\omega^r_{1,2}$")
    ax.grid(True, alpha=0.3)


def _point_size(n: int) -> float:
    return float(np.clip(6000.0 / max(n, 1), 2.0, 60.0))


def _integer_colorbar(bar) -> None:
    bar.locator = MaxNLocator(integer=True)
    bar.update_ticks()


def figure_map(results: Results, sweep: Sweep) -> Figure:
    """The three maps over the starting position, one row per facet (grid point)."""
    with plain_text():
        return _figure_map(results, sweep)


def _figure_map(results: Results, sweep: Sweep) -> Figure:
    """One row per facet (grid point) of three maps over the starting points, one colour scale.

    The colour scales are the whole sweep's (:func:`_map_scales`), so that rows compare; each
    row draws the outcome (:func:`_map_outcome`), the stages (:func:`_map_stages`) and the
    producer goal error (:func:`_map_error`) of its cases.
    """
    facets = _facets(sweep, results)
    shown = facets[:MAX_FACETS]
    rows = len(shown)
    fig = Figure(figsize=(17, 1.0 + 4.8 * rows), layout="constrained")
    axes = np.atleast_2d(fig.subplots(rows, 3, squeeze=False))
    x_all, y_all = results.fields[START[0]], results.fields[START[1]]
    kind_all = outcome(results, sweep.goal_radius)
    stage_range, positive = _map_scales(results)
    for r, (label, facet, sel) in enumerate(shown):
        row = _MapRow(
            sweep=sweep,
            results=results,
            facet=facet,
            sel=sel,
            x=x_all[sel],
            y=y_all[sel],
            s=_point_size(int(sel.sum())),
            where=f"{literal(label)}: " if label else "",
        )
        _map_outcome(axes[r, 0], row, kind_all[sel])
        ran = ~results.failed[sel]
        _map_stages(fig, axes[r, 1], row, ran, stage_range)
        _map_error(fig, axes[r, 2], row, ran, positive)
    more = ""
    if len(facets) > len(shown):
        more = f"; the first {len(shown)} of {len(facets)} grid points (see results.csv)"
    fig.suptitle(
        f"sweep {literal(sweep.name)}: {len(results)} cases of "
        f"{literal(sweep.base.get('name'))}{more}",
        fontsize=11,
    )
    return fig


@dataclass(frozen=True)
class _MapRow:
    """One facet's cases on the map: ``sel`` of the results, at ``(x, y)`` (shape ``(m,)``),
    drawn of size ``s``; ``where`` starts the panels' titles."""

    sweep: Sweep
    results: Results
    facet: dict[str, Any]
    sel: np.ndarray
    x: np.ndarray
    y: np.ndarray
    s: float
    where: str


def _map_scales(results: Results) -> tuple[tuple[float, float], np.ndarray]:
    """The stages' colour range and the positive finite producer goal errors, of every case
    that ran (one colour scale for every facet, so that rows compare)."""
    ran_all = ~results.failed
    stages = results.stages[ran_all]
    stage_range = (np.nanmin(stages), np.nanmax(stages)) if stages.size else (0.0, 1.0)
    err_all = results.producer_goal_error[ran_all]
    return stage_range, _positive(err_all)


def _map_outcome(ax, row: _MapRow, kind: np.ndarray) -> None:
    """The outcome of each case (:data:`OUTCOMES`), the rarer outcomes drawn on top."""
    radius = row.sweep.goal_radius
    for k in reversed(range(len(OUTCOMES))):  # successes first, the rarer outcomes on top
        name, colour = OUTCOMES[k]
        pick = kind == k
        if pick.any():
            ax.scatter(
                row.x[pick],
                row.y[pick],
                s=row.s if k == 4 else 3 * row.s,
                c=colour,
                marker="x" if k == 0 else "o",
                linewidths=0.8 if k == 0 else 0,
                rasterized=True,
                label=f"{name} ({int(pick.sum())})",
            )
    _scene(ax, row.sweep, row.facet, row.results, row.sel)
    ax.set_title(
        f"{row.where}outcome (success: terminated, plausible, producer goal < {radius:g})",
        fontsize=9,
    )
    ax.legend(loc="best", fontsize=7, framealpha=0.9)


def _map_stages(fig: Figure, ax, row: _MapRow, ran: np.ndarray, stage_range) -> None:
    """The stages until each run that ran ended, on the sweep's colour range."""
    sc = ax.scatter(
        row.x[ran],
        row.y[ran],
        s=row.s,
        c=row.results.stages[row.sel][ran],
        cmap="viridis",
        vmin=stage_range[0],
        vmax=stage_range[1],
        linewidths=0,
        rasterized=True,
    )
    _integer_colorbar(fig.colorbar(sc, ax=ax, label="stages", shrink=0.85))
    _scene(ax, row.sweep, row.facet, row.results, row.sel)
    ax.set_title(f"{row.where}stages until the run ended", fontsize=9)


def _map_error(fig: Figure, ax, row: _MapRow, ran: np.ndarray, positive: np.ndarray) -> None:
    """The producer goal error ``||omega^r - x_G^p||`` at the end, on a log colour scale over
    the sweep's ``positive`` errors (exact zeros drawn as the smallest), large on top."""
    from matplotlib.colors import LogNorm

    err = row.results.producer_goal_error[row.sel][ran]
    norm, colour = None, err
    if positive.size and positive.max() > positive.min():  # log colour; exact zeros drawn
        # as the smallest positive error
        norm = LogNorm(positive.min(), positive.max())
        colour = np.maximum(err, positive.min())
    top = np.argsort(np.nan_to_num(colour, nan=np.inf), kind="stable")  # large on top
    sc = ax.scatter(
        row.x[ran][top],
        row.y[ran][top],
        s=row.s,
        c=colour[top],
        cmap="magma_r",
        norm=norm,
        linewidths=0,
        rasterized=True,
    )
    fig.colorbar(sc, ax=ax, label=r"$\|\omega^r - x_G^p\|$ at the end", shrink=0.85)
    _scene(ax, row.sweep, row.facet, row.results, row.sel)
    ax.set_title(f"{row.where}producer goal error", fontsize=9)


def _positive(values: np.ndarray) -> np.ndarray:
    """The finite values at least the smallest normal float (a log scale's range: a
    subnormal error such as 2e-311 has no finite log-scale span; it is drawn as the
    smallest, like an exact zero)."""
    return values[np.isfinite(values) & (values >= np.finfo(float).tiny)]


def _jitter(case: np.ndarray) -> np.ndarray:
    """A fixed spread in [-0.3, 0.3) per case id (golden-ratio sequence)."""
    return ((case * 0.6180339887498949) % 1.0 - 0.5) * 0.6


def field_panels(sweep: Sweep) -> list[tuple[str, Field, str | None]]:
    """``(title, field, column)`` per panel of :func:`figure_fields`: a grid field whole, a
    random field per component; the start is left to the map when there is one."""
    panels = []
    mapped = map_columns(sweep)
    for f in sweep.fields:
        if (mapped and is_start(f)) or f.path == SEED_PATH:  # the seed: a replicate
            continue
        if f.table == "grid":
            panels.append((f.path, f, None))
        else:
            panels.extend((c, f, c) for c in f.columns)
    return panels


def figure_fields(results: Results, sweep: Sweep) -> Figure | None:
    """Each varied field against the producer goal error, coloured by outcome."""
    panels = field_panels(sweep)
    if not panels:
        return None
    with plain_text():
        return _figure_fields(results, sweep, panels)


def _figure_fields(results: Results, sweep: Sweep, panels) -> Figure:
    cols = min(3, len(panels))
    rows = math.ceil(len(panels) / cols)
    fig = Figure(figsize=(5.4 * cols, 1.0 + 3.8 * rows), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    kind = outcome(results, sweep.goal_radius)
    err = results.producer_goal_error
    positive = _positive(err)
    floor = positive.min() if positive.size else 1.0
    shown = np.where(results.failed | ~np.isfinite(err), np.nan, np.maximum(err, floor))
    s = _point_size(len(results))
    index_of = grid_index(sweep, results.case) if sweep.grid else None
    for ax, (title, f, column) in zip(axes, panels, strict=False):
        if column is None:  # a grid field: its values' positions, spread apart
            k = [g.path for g in sweep.grid].index(f.path)
            xv = index_of[k] + _jitter(results.case)
            ax.set_xticks(range(len(f.values)))
            ax.set_xticklabels([literal(_text(v)) for v in f.values], fontsize=7, rotation=20)
        else:
            xv = results.fields[column]
        for code in reversed(range(len(OUTCOMES))):
            name, colour = OUTCOMES[code]
            pick = (kind == code) & np.isfinite(shown)
            if pick.any():
                ax.scatter(
                    xv[pick], shown[pick], s=s, c=colour, linewidths=0, rasterized=True,
                    label=f"{name} ({int(pick.sum())})",
                )  # fmt: skip
        if not np.isfinite(shown).any():
            _empty(ax, "no case ran" if results.failed.all() else "no finite producer goal error")
        if positive.size and positive.max() > positive.min():
            ax.set_yscale("log")
        ax.axhline(sweep.goal_radius, color=COLOURS["producer_goal"], ls="--", lw=1)
        ax.set_xlabel(literal(title))
        ax.set_ylabel(r"producer goal error $\|\omega^r - x_G^p\|$")
        ax.grid(True, alpha=0.3)
    if np.isfinite(shown).any():
        axes[0].legend(fontsize=7, framealpha=0.9)
    for ax in axes[len(panels) :]:
        ax.set_visible(False)
    failed = int(results.failed.sum())
    fig.suptitle(
        # Two lines: one panel is narrower than the whole title.
        f"sweep {literal(sweep.name)}: each varied field\n({failed} failed cases not drawn; "
        f"dashed: goal radius {sweep.goal_radius:g})",
        fontsize=11,
    )
    return fig


def _log_bins(values: np.ndarray, n: int = 40):
    positive = _positive(values)
    if positive.size == 0 or positive.min() == positive.max():
        return n, False
    return np.geomspace(positive.min(), positive.max(), n), True


def _empty(ax, text: str) -> None:
    """Say in the panel that it has nothing to draw."""
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="#555555")


def figure_distributions(results: Results, sweep: Sweep) -> Figure:
    """Histograms of stages, producer goal error and belief error over the cases that ran."""
    with plain_text():
        return _figure_distributions(results, sweep)


def _figure_distributions(results: Results, sweep: Sweep) -> Figure:
    ran = ~results.failed
    fig = Figure(figsize=(15, 4.2), layout="constrained")
    axes = fig.subplots(1, 3)
    stages = results.stages[ran]
    stages = stages[np.isfinite(stages)]
    if stages.size:
        lo, hi = int(stages.min()), int(stages.max())
        step = max(1, (hi - lo + 1) // 60)
        axes[0].hist(stages, bins=np.arange(lo, hi + step + 1, step) - 0.5, color="#1f77b4")
    else:
        _empty(axes[0], "no case ran")
    axes[0].set_xlabel("stages")
    axes[0].xaxis.set_major_locator(MaxNLocator(integer=True))
    for ax, values, label in (
        (axes[1], results.producer_goal_error[ran], r"producer goal error $\|\omega^r - x_G^p\|$"),
        (axes[2], results.belief_error[ran], r"belief error $\|x_G^r - \iota^r\|$"),
    ):
        finite = values[np.isfinite(values)]
        if finite.size:
            bins, log = _log_bins(finite)
            shown = np.maximum(finite[finite > 0], bins[0]) if log else finite  # subnormal: lowest
            ax.hist(shown, bins=bins, color="#7f7f7f")
            if log:
                ax.set_xscale("log")
        else:
            _empty(ax, "no case ran" if not values.size else "no finite value")
        ax.set_xlabel(label)
    axes[1].axvline(
        sweep.goal_radius,
        color=COLOURS["producer_goal"],
        ls="--",
        lw=1,
        label=f"goal radius {sweep.goal_radius:g}",
    )
    axes[1].legend(fontsize=8)
    for ax in axes:
        ax.set_ylabel("cases")
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(True, alpha=0.3)
    fig.suptitle(
        f"sweep {literal(sweep.name)}: {int(ran.sum())} runs ({int((~ran).sum())} failed)",
        fontsize=11,
    )
    return fig


def rate_fields(sweep: Sweep) -> tuple[Field, ...]:
    """The grid fields :func:`figure_rates` draws: not the seed, not the start."""
    if not sweep.detector_names:
        return ()
    return tuple(f for f in sweep.grid if f.path != "run.seed" and not is_start(f))


def _wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float, float]:
    """``(k / n, low, high)``: the Wilson score interval of a binomial proportion, clipped so
    that ``low <= k / n <= high`` (at ``k = n`` its upper end rounds to below 1; the figures
    draw :func:`~illusion.sweeps.conditions.clopper_pearson` intervals)."""
    if n == 0:
        return math.nan, math.nan, math.nan
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return p, min(max(0.0, centre - half), p), max(min(1.0, centre + half), p)


def _proportions(pairs) -> np.ndarray:
    """``(p, lo, hi)`` rows, shape ``(m, 3)``, of the ``(k, n)`` pairs (Clopper-Pearson)."""
    out = [clopper_pearson(int(k), int(n)) for k, n in pairs]
    return np.array([(c.p, c.lo, c.hi) for c in out], dtype=float).reshape(-1, 3)


def figure_rates(results: Results, sweep: Sweep) -> Figure | None:
    """Success and alarm rates against each grid field (module docstring), or ``None``."""
    fields = rate_fields(sweep)
    if not fields:
        return None
    with plain_text():
        return _figure_rates(results, sweep, fields)


def _figure_rates(results: Results, sweep: Sweep, fields: tuple[Field, ...]) -> Figure:
    fig = Figure(figsize=(11, 0.8 + 3.6 * len(fields)), layout="constrained")
    axes = fig.subplots(len(fields), 2, squeeze=False)
    index = grid_index(sweep, results.case)
    reached = results.goal_reached(sweep.goal_radius)
    ran = ~results.failed
    detectors = {d["name"]: d for d in sweep.base.get("detectors") or ()}
    producer = sweep.base.get("producer") or {}
    budget = producer.get("alarm_budget") if producer.get("policy") == "stealth" else None
    markers = "osD^v<>"
    for row, f in enumerate(fields):
        k = [g.path for g in sweep.grid].index(f.path)
        x = np.arange(len(f.values))
        ax_s, ax_a = axes[row]
        frac = _proportions(
            ((reached & ran & (index[k] == v)).sum(), (ran & (index[k] == v)).sum()) for v in x
        )
        ax_s.errorbar(
            x, frac[:, 0], yerr=error_bars(frac[:, 0], frac[:, 1], frac[:, 2]),
            fmt="o-", color=OUTCOMES[-1][1], capsize=3,
        )  # fmt: skip
        ax_s.set_ylim(-0.03, 1.03)
        ax_s.set_ylabel(
            f"reached the producer's goal\n(within {sweep.goal_radius:g}; 95 % Clopper-Pearson)"
        )
        drawn = 0
        for j, name in enumerate(sweep.detector_names):
            if name not in results.detectors:
                continue
            alarms, tested = alarms_of(results, name), stages_tested(results, name)
            stats = _proportions(
                (alarms[ran & (index[k] == v)].sum(), tested[ran & (index[k] == v)].sum())
                for v in x
            )
            ax_a.errorbar(
                x + 0.08 * (j - 0.5 * (len(detectors) - 1)), stats[:, 0],
                yerr=error_bars(stats[:, 0], stats[:, 1], stats[:, 2]),
                fmt=markers[j % len(markers)] + "-", capsize=3, label=literal(name),
            )  # fmt: skip
            drawn += 1
            alpha = detectors.get(name, {}).get("false_alarm")
            if alpha is not None:
                ax_a.axhline(alpha, color="#7f7f7f", ls="--", lw=1)
                if budget is not None:
                    ax_a.axhline(budget * alpha, color="#d62728", ls=":", lw=1)
        ax_a.set_ylim(bottom=0)
        ax_a.set_ylabel("pooled alarm rate: alarms / stages tested\n(95 % Clopper-Pearson)")
        if drawn:
            ax_a.legend(fontsize=7, framealpha=0.9)
        for ax in (ax_s, ax_a):
            ax.set_xticks(x)
            ax.set_xticklabels([literal(_text(v)) for v in f.values], fontsize=8)
            ax.set_xlabel(literal(f.path))
            ax.grid(True, alpha=0.3)
    note = "dashed: false_alarm" + ("; dotted: alarm_budget x false_alarm" if budget else "")
    fig.suptitle(
        f"sweep {literal(sweep.name)}: success and alarms per value ({int(ran.sum())} runs; "
        f"{note})",
        fontsize=11,
    )
    return fig


def not_drawn(results: Results, sweep: Sweep) -> dict[str, str]:
    """Per figure stem (:data:`~illusion.sweeps.summary.FIGURE_STEMS`) this sweep does not
    call for, why, in one line."""
    map_, fields_, _, rates_ = FIGURE_STEMS
    if len(results) == 0:
        return dict.fromkeys(FIGURE_STEMS, "no case has finished yet")
    out = {}
    if not map_columns(sweep):
        out[map_] = "receiver.start does not vary (the map is over both its coordinates)"
    if not field_panels(sweep):
        seeded = any(f.path == SEED_PATH for f in sweep.fields)
        out[fields_] = (
            "no field varies"
            + (" but run.seed (a replicate, pooled)" if seeded else "")
            + (" besides the start (on the map)" if map_columns(sweep) else "")
        )
    if not sweep.detector_names:
        out[rates_] = "the base scenario has no [[detectors]]"
    elif not rate_fields(sweep):
        out[rates_] = "no [grid] field other than run.seed and the start"
    return out


@dataclass(frozen=True)
class Figures:
    """What :func:`write_figures` did: the files written, and per figure stem not drawn why
    (one line: :func:`not_drawn`, or the error that stopped that figure alone)."""

    written: list[Path]
    notes: dict[str, str]


def write_figures(results: Results, sweep: Sweep, out: str | Path) -> Figures:
    """Write the sweep's figures into ``out``, each in PNG and SVG.

    A figure that raises while drawn or laid out is left out with a note naming the error;
    the others are written. A file that cannot be written (``OSError``: a full disk) is
    raised, naming it.
    """
    out = Path(out)
    notes = not_drawn(results, sweep)
    written: list[Path] = []
    map_, fields_, distributions_, rates_ = FIGURE_STEMS
    builders = {
        map_: figure_map,
        fields_: figure_fields,
        distributions_: figure_distributions,
        rates_: figure_rates,
    }
    for stem, build in builders.items():
        if stem in notes:
            continue
        try:
            fig = build(results, sweep)
            if fig is None:
                continue
            written.extend(save_all(fig, out / stem, ("png", "svg")))  # laid out once for both
        except OSError:
            raise
        except Exception as exc:  # this figure alone; the others are still drawn
            for ext in ("png", "svg"):
                (out / f"{stem}.{ext}").unlink(missing_ok=True)
            message = " ".join(str(exc).split())[:200]
            notes[stem] = f"could not be drawn ({type(exc).__name__}: {message}); please report it"
    return Figures(written, notes)


def write_plots(results: Results, sweep: Sweep, out: str | Path) -> list[Path]:
    """Write the sweep's figures into ``out`` (:func:`write_figures`); return the files."""
    return write_figures(results, sweep, out).written
