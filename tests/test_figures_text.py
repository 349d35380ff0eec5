"""Figure text: user text drawn verbatim (never TeX), the same bytes for the same figure,
integer ticks for counts, agreement of number, one style of symbols."""

from __future__ import annotations

import copy
import dataclasses
import functools
import os
import subprocess
import sys
import xml.etree.ElementTree as ET

import matplotlib as mpl
import numpy as np
import pytest
from matplotlib.text import Text

from illusion import scenario_from_dict, simulate
from illusion.viz.animate import frames
from illusion.viz.plots import (
    count,
    figure_run,
    figure_scene,
    figure_signals,
    figures,
    literal,
    save_all,
)

from .conftest import PAPER_LQR, ROOT

SVG_TEXT = "{http://www.w3.org/2000/svg}text"


def _run(**receiver):
    data = copy.deepcopy(PAPER_LQR)
    data["receiver"].update(receiver)
    return simulate(scenario_from_dict(data))


@pytest.fixture(scope="module")
def caught():
    """1 stage, caught by the advanced receiver's gate: every label of the figures is drawn."""
    return _run(model="advanced", disturbance=[[-1.0, 1.0], [-1.0, 1.0]])


def _svg_lines(path) -> list[str]:
    """The text lines of an SVG written with ``svg.fonttype = "none"`` (text kept as text)."""
    lines = []
    for element in ET.parse(path).getroot().iter(SVG_TEXT):
        # Mathtext writes one glyph per tspan, spaces as no-break spaces.
        chunks = (c.strip("\n\t ") for c in element.itertext())
        lines.append("".join(chunks).replace("\xa0", " "))
    return lines


# --- user text is not TeX ---------------------------------------------------------------------

NAMES = [
    "cost $5 and $x^2$",  # the name: 3 `$`, which unbalance the formulas beside it
    r"a $\frac$ b {x} % # & _ ^ ~ <tag>",  # mathtext fails on \frac: ValueError when drawn
    "pre-escaped \\$ and $\ntwo lines $x",  # each line on its own, neither parsed
]


@pytest.mark.parametrize("name", NAMES)
def test_user_text_is_drawn_verbatim_in_every_figure(caught, name, tmp_path):
    run = dataclasses.replace(caught, name=name, reason=f"{caught.reason} ({name})")
    for stem, fig in figures(run).items():
        # The package's saver, with the caller's choice of SVG text as text (not outlines).
        # One format, one draw: mathtext parses the same text for every backend (the PNGs of
        # every figure are drawn by test_figures_edges.py and test_figures_limits.py).
        with mpl.rc_context({"svg.fonttype": "none"}):
            (svg,) = save_all(fig, tmp_path / stem, ("svg",), dpi=20)
        lines = _svg_lines(svg)
        parts = name.split("\n")
        for part in parts:
            assert any(part in line for line in lines), (stem, part)
        # The figure's own formulas are still typeset, not shown as their source: an odd
        # number of `$` in a name would turn "tower $t^{(2)}$" beside it into plain text.
        ours = [
            functools.reduce(lambda t, part: t.replace(part, ""), parts, line) for line in lines
        ]
        assert not [t for t in ours if "^{" in t or "\\" in t], stem
    assert len(list(frames(run, max_frames=2))) == 2


def test_literal_escapes_every_dollar():
    assert literal("cost $5 and $x^2$") == r"cost \$5 and \$x^2\$"
    assert literal(r"a \$ b") == r"a \\$ b"  # drawn as the user wrote it: a \$ b
    assert literal("no dollars") == "no dollars"


def test_figures_do_not_need_tex_even_when_the_caller_asks_for_it(caught, tmp_path):
    """A notebook with ``text.usetex = True`` (and no LaTeX here): the figures still draw."""
    salt = "callers-salt"
    with mpl.rc_context({"text.usetex": True, "svg.hashsalt": salt}):
        for stem, fig in figures(caught).items():
            save_all(fig, tmp_path / stem, ("png",), dpi=20)
        list(frames(caught, max_frames=1))
        # The caller's settings hold again after each figure and save.
        assert mpl.rcParams["text.usetex"] is True
        assert mpl.rcParams["svg.hashsalt"] == salt


# --- the same bytes for the same figure -------------------------------------------------------


def test_vector_files_are_byte_identical_between_identical_runs(caught, tmp_path):
    """The scene (many SVG ids) twice in this process; the run's figure is compared with one
    from another process below."""
    first, second = tmp_path / "first", tmp_path / "second"
    for folder in (first, second):
        save_all(figure_scene(caught), folder / "scene", ("svg", "pdf"))
    names = sorted(p.name for p in first.iterdir())
    assert len(names) == 2 and names == sorted(p.name for p in second.iterdir())
    for name in names:
        data = (first / name).read_bytes()
        assert data == (second / name).read_bytes(), name
        for stamp in (b"<dc:date>", b"/CreationDate", b"/ModDate"):
            assert stamp not in data, (name, stamp)
    assert mpl.rcParams["svg.hashsalt"] is None  # the fixed salt held only while saving


def test_vector_files_are_the_same_from_another_process(caught, tmp_path):
    """A fresh interpreter (another hash seed) simulates and writes the same SVG and PDF."""
    script = (
        "import sys\n"
        "from illusion import load_scenario, simulate\n"
        "from illusion.viz.plots import figure_run, save_all\n"
        "run = simulate(load_scenario(sys.argv[1]))\n"
        "save_all(figure_run(run), sys.argv[2], ('svg', 'pdf'))\n"
    )
    scenario = str(ROOT / "scenarios" / "paper-lqr-vs-advanced.toml")
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    subprocess.run(
        [sys.executable, "-c", script, scenario, str(tmp_path / "there")], check=True, env=env
    )
    here = dataclasses.replace(caught, name="paper-lqr-vs-advanced")
    here = dataclasses.replace(here, scenario={**here.scenario, "name": here.name})
    save_all(figure_run(here), tmp_path / "here", ("svg", "pdf"))
    for fmt in ("svg", "pdf"):
        data = (tmp_path / f"here.{fmt}").read_bytes()
        assert data == (tmp_path / f"there.{fmt}").read_bytes(), fmt
        for stamp in (b"<dc:date>", b"/CreationDate", b"/ModDate"):
            assert stamp not in data, (fmt, stamp)


# --- counts, agreement, symbols ---------------------------------------------------------------


@pytest.fixture(scope="module")
def short_runs():
    """Runs of 0, 1 and 2 stages."""
    runs = {0: _run(start=[40.0, 40.0])}
    for n in (1, 2):
        data = copy.deepcopy(PAPER_LQR)
        data["run"]["max_stages"] = n
        runs[n] = simulate(scenario_from_dict(data))
    assert [r.stages for r in runs.values()] == [0, 1, 2]
    return runs


@pytest.mark.parametrize("stages", [0, 1, 2])
def test_stage_axes_tick_whole_stages_only(short_runs, stages):
    run = short_runs[stages]
    for fig in (figure_run(run), figure_signals(run)):
        fig.draw_without_rendering()
        for ax in fig.axes[-2:]:  # the actions and the intensities against the stage
            lo, hi = ax.get_xlim()
            ticks = [t for t in ax.get_xticks() if lo <= t <= hi]
            # Stages 1 .. stages + 1 are in the run; the ticks are whole numbers among them.
            assert ticks and np.all(np.asarray(ticks) == np.round(ticks)), ticks
            assert set(ticks) <= set(range(1, stages + 2)), ticks


@pytest.mark.parametrize(("n", "text"), [(0, "0 stages"), (1, "1 stage"), (2, "2 stages")])
def test_number_and_noun_agree(short_runs, n, text):
    assert count(n, "stage") == text
    assert figure_run(short_runs[n]).get_suptitle().startswith(f"paper-lqr: {text}, ")


UNICODE_SYMBOLS = "≥≤×≠≈·→∞"


def test_figure_text_writes_symbols_in_ascii(caught):
    """One style: the run's reasons write ``x`` and ``||e|| <`` in ASCII, and so do labels."""
    seen = []
    for fig in figures(caught).values():  # every label and title is made when it is built
        seen += [t.get_text() for t in fig.findobj(Text) if t.get_text()]
    assert "gate $\\iota^r_{1} + \\Theta$\n[19, 21] x [29, 31]" in seen
    assert any("[19, 21] x [29, 31]" in t and "preimage" in t for t in seen)  # the reason
    assert not [t for t in seen if set(t) & set(UNICODE_SYMBOLS)]
