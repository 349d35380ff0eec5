"""Figures of a run, in the style of the paper's Fig. 2 and Fig. 3, improved.

Left: the true path ``omega^r_k`` and the I-state path ``iota^r_k``, the towers and both
goals. Right, top: the producer action ``u^p_k`` per axis against the stage. Right, bottom:
each tower's source intensity ``s^(i)_k`` against the stage.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; no display is needed or assumed
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from illusion.io import write_with  # noqa: E402
from illusion.run import Run  # noqa: E402

#: One colour per role, the same in every figure.
COLOURS = {
    "position": "#1f77b4",  # the paper's blue: true receiver position
    "istate": "#ff7f0e",  # the paper's orange: the receiver's I-state
    "tower": "#444444",
    "receiver_goal": "#2ca02c",
    "producer_goal": "#d62728",
}
#: Tower intensity lines: colours not used for the paths above.
TOWER_CYCLE = ["#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f"]


def figure_run(run: Run) -> Figure:
    """The run's figure: paths (left), ``u^p`` per axis and tower intensities (right)."""
    fig = plt.figure(figsize=(11, 5.2), layout="constrained")
    grid = fig.add_gridspec(2, 2, width_ratios=[1.15, 1])
    ax_path = fig.add_subplot(grid[:, 0])
    ax_u = fig.add_subplot(grid[0, 1])
    ax_s = fig.add_subplot(grid[1, 1], sharex=ax_u)

    towers = np.array(run.scenario["towers"]["positions"])
    ax_path.plot(*run.positions.T, "-", color=COLOURS["position"], lw=1.8,
                 marker=".", ms=3, label=r"position $\omega^r_k$")
    ax_path.plot(*run.istates.T, "-", color=COLOURS["istate"], lw=1.8,
                 marker=".", ms=3, label=r"I-state $\iota^r_k$")
    ax_path.plot(*run.positions[0], "o", color="black", ms=5, label="start")
    ax_path.scatter(*towers.T, marker="^", s=70, color=COLOURS["tower"], label=r"towers $t^{(i)}$",
                    zorder=3)
    for i, t in enumerate(towers):
        ax_path.annotate(f"$t^{{({i + 1})}}$", t, textcoords="offset points", xytext=(6, 4))
    ax_path.plot(*run.receiver_goal, "*", ms=15, color=COLOURS["receiver_goal"],
                 label=r"receiver goal $x_G^r$", zorder=4)
    ax_path.plot(*run.producer_goal, "X", ms=11, color=COLOURS["producer_goal"],
                 label=r"producer goal $x_G^p$", zorder=4)
    ax_path.set_aspect("equal", adjustable="datalim")
    ax_path.set_xlabel("$x_1$")
    ax_path.set_ylabel("$x_2$")
    ax_path.grid(True, alpha=0.3)
    ax_path.legend(loc="best", fontsize=8, framealpha=0.9)
    status = "terminated" if run.terminated else f"ended early: {run.reason}"
    ax_path.set_title(f"{run.name}: {run.stages} stages, {status}", fontsize=9, wrap=True)

    stages = np.arange(1, run.stages + 1)
    for axis, style in ((0, "-"), (1, "--")):
        ax_u.step(stages, run.actions[:, axis], style, where="post", color="black",
                  alpha=1.0 if axis == 0 else 0.6, label=f"$u^p_{{k,{axis + 1}}}$")
    ax_u.set_ylabel("producer action $u^p_k$")
    ax_u.grid(True, alpha=0.3)
    ax_u.legend(fontsize=8)
    ax_u.tick_params(labelbottom=False)

    rows = np.arange(1, run.intensities.shape[0] + 1)
    for i in range(run.intensities.shape[1]):
        ax_s.plot(rows, run.intensities[:, i], marker=".", ms=3, color=TOWER_CYCLE[i % len(TOWER_CYCLE)],
                  label=f"$s^{{({i + 1})}}_k$")
    ax_s.set_yscale("log")
    ax_s.set_xlabel("stage $k$")
    ax_s.set_ylabel("source intensity")
    ax_s.grid(True, alpha=0.3, which="both")
    ax_s.legend(fontsize=8, ncols=min(4, run.intensities.shape[1]))
    return fig


def save_figure(fig: Figure, path: str | Path) -> None:
    """Save atomically, in the format of ``path``'s suffix (png, svg, pdf)."""
    path = Path(path)
    fmt = path.suffix.lstrip(".") or "png"
    write_with(path, lambda handle: fig.savefig(handle, format=fmt, dpi=150))
    plt.close(fig)
