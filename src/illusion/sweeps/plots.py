"""Figures of a sweep, written beside results.csv.

* ``map.png`` / ``map.svg`` (when ``receiver.start`` varies): one point per case at its
  starting position ``omega^r_1``, in three panels: the outcome (success, goal missed, caught
  implausible, ended otherwise, failed), the stages, and the producer goal error (log
  colour), with the base scenario's towers and both goals drawn. Cases that differ in other
  varied fields are drawn over one another.
* ``distributions.png`` / ``.svg``: histograms of stages, producer goal error and belief error.

The scatter layers are rasterised in the SVGs, so those stay small for big sweeps. Figures are
plain :class:`matplotlib.figure.Figure` objects (no pyplot, no backend chosen), as in
:mod:`illusion.plots`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from illusion.io import write_with
from illusion.plots import COLOURS
from illusion.sweeps.spec import Sweep
from illusion.sweeps.summary import Results

START = ("receiver.start.0", "receiver.start.1")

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


def _scene(ax, sweep: Sweep) -> None:
    towers = np.array(sweep.base["towers"]["positions"], dtype=float)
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
    ax.plot(
        *sweep.base["receiver"]["goal"],
        "*",
        ms=15,
        color=COLOURS["receiver_goal"],
        mec="white",
        zorder=5,
        label=r"receiver goal $x_G^r$",
    )
    ax.plot(
        *sweep.base["producer"]["goal"],
        "X",
        ms=11,
        color=COLOURS["producer_goal"],
        mec="white",
        zorder=5,
        label=r"producer goal $x_G^p$",
    )
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(r"start $\omega^r_{1,1}$")
    ax.set_ylabel(r"start $\omega^r_{1,2}$")
    ax.grid(True, alpha=0.3)


def _point_size(n: int) -> float:
    return float(np.clip(6000.0 / max(n, 1), 2.0, 60.0))


def figure_map(results: Results, sweep: Sweep):
    """The three maps over the starting position."""
    from matplotlib.colors import LogNorm

    x, y = results.fields[START[0]], results.fields[START[1]]
    s = _point_size(len(results))
    radius = sweep.goal_radius
    fig = Figure(figsize=(17, 5.6), layout="constrained")
    axes = fig.subplots(1, 3)

    ax = axes[0]
    kind = outcome(results, radius)
    for k in reversed(range(len(OUTCOMES))):  # successes first, the rarer outcomes on top
        label, colour = OUTCOMES[k]
        sel = kind == k
        if sel.any():
            ax.scatter(
                x[sel],
                y[sel],
                s=s if k == 4 else 3 * s,
                c=colour,
                marker="x" if k == 0 else "o",
                linewidths=0.8 if k == 0 else 0,
                rasterized=True,
                label=f"{label} ({int(sel.sum())})",
            )
    _scene(ax, sweep)
    ax.set_title(
        f"outcome (success: terminated, plausible, producer goal < {radius:g})", fontsize=9
    )
    ax.legend(loc="best", fontsize=7, framealpha=0.9)

    ran = ~results.failed
    ax = axes[1]
    sc = ax.scatter(
        x[ran], y[ran], s=s, c=results.stages[ran], cmap="viridis", linewidths=0, rasterized=True
    )
    fig.colorbar(sc, ax=ax, label="stages", shrink=0.85)
    _scene(ax, sweep)
    ax.set_title("stages until the run ended", fontsize=9)

    ax = axes[2]
    err = results.producer_goal_error[ran]
    positive = err[np.isfinite(err) & (err > 0)]
    norm, colour = None, err
    if positive.size:  # log colour; exact zeros drawn as the smallest positive error
        norm, colour = LogNorm(positive.min(), positive.max()), np.maximum(err, positive.min())
    top = np.argsort(np.nan_to_num(colour, nan=np.inf), kind="stable")  # large errors on top
    sc = ax.scatter(
        x[ran][top],
        y[ran][top],
        s=s,
        c=colour[top],
        cmap="magma_r",
        norm=norm,
        linewidths=0,
        rasterized=True,
    )
    fig.colorbar(sc, ax=ax, label=r"$\|\omega^r - x_G^p\|$ at the end", shrink=0.85)
    _scene(ax, sweep)
    ax.set_title("producer goal error", fontsize=9)
    fig.suptitle(
        f"sweep {sweep.name}: {len(results)} cases of {sweep.base.get('name')}", fontsize=11
    )
    return fig


def _log_bins(values: np.ndarray, n: int = 40):
    positive = values[np.isfinite(values) & (values > 0)]
    if positive.size == 0 or positive.min() == positive.max():
        return n, False
    return np.geomspace(positive.min(), positive.max(), n), True


def figure_distributions(results: Results, sweep: Sweep):
    """Histograms of stages, producer goal error and belief error over the cases that ran."""
    ran = ~results.failed
    fig = Figure(figsize=(15, 4.2), layout="constrained")
    axes = fig.subplots(1, 3)
    stages = results.stages[ran]
    if stages.size:
        lo, hi = int(stages.min()), int(stages.max())
        step = max(1, (hi - lo + 1) // 60)
        axes[0].hist(stages, bins=np.arange(lo, hi + step + 1, step) - 0.5, color="#1f77b4")
    axes[0].set_xlabel("stages")
    for ax, values, label in (
        (axes[1], results.producer_goal_error[ran], r"producer goal error $\|\omega^r - x_G^p\|$"),
        (axes[2], results.belief_error[ran], r"belief error $\|x_G^r - \iota^r\|$"),
    ):
        finite = values[np.isfinite(values)]
        if finite.size:
            bins, log = _log_bins(finite)
            ax.hist(finite[finite > 0] if log else finite, bins=bins, color="#7f7f7f")
            if log:
                ax.set_xscale("log")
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
        ax.grid(True, alpha=0.3)
    fig.suptitle(
        f"sweep {sweep.name}: {int(ran.sum())} runs ({int((~ran).sum())} failed)", fontsize=11
    )
    return fig


def write_plots(results: Results, sweep: Sweep, out: str | Path) -> list[Path]:
    """Write the sweep's figures into ``out``; return the files written."""
    out = Path(out)
    written = []
    if len(results) == 0:
        return written
    figures = []
    if map_columns(sweep):
        figures.append(("map", figure_map))
    figures.append(("distributions", figure_distributions))
    for stem, make in figures:
        fig = make(results, sweep)
        for fmt in ("png", "svg"):
            path = out / f"{stem}.{fmt}"
            write_with(path, lambda handle, f=fig, fmt=fmt: f.savefig(handle, format=fmt, dpi=150))
            written.append(path)
    return written
