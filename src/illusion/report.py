"""``illusion plot`` and ``illusion report``: figures and HTML reports from saved results.

* ``illusion plot RUN.json [--out DIR] [--animate]`` re-renders every figure of a saved run
  (``trajectory``, ``scene``, ``signals``, ``sensor-model``, each as PNG, SVG and PDF) without
  re-simulating: the run is rebuilt from ``run.json`` by :meth:`illusion.run.Run.load`.
* ``illusion report SOURCE [--out FILE.html]`` writes one self-contained HTML file: figures
  inline (base64 PNG), the summary table, the scenario as TOML. No external URL, style sheet or
  script is referenced, so it opens offline. ``SOURCE`` is a ``run.json`` (or a folder holding
  one, as ``illusion run`` writes) or a folder written by ``illusion reproduce`` (it holds
  ``summary.json``); the reproduce report puts the paper's numbers beside ours.

Both commands register themselves with the CLI through :func:`register`.
"""

from __future__ import annotations

import argparse
import base64
import html
import json
import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from illusion.errors import ScenarioError
from illusion.reproduce import fmt_cell, paper_rows
from illusion.run import Run

#: Figures of a run in a report, by file stem, with their captions.
CAPTIONS = {
    "trajectory": "Left: the true path \u03c9\u02b3\u2096 (blue) and the I-state path "
    "\u03b9\u02b3\u2096 (orange), the towers and both goals. Right: the producer action "
    "u\u1d56\u2096 per axis and each tower's source intensity against the stage k.",
    "scene": "What the receiver measures and believes (as the paper's Fig. 1a): the dashed "
    "circles of the trilateration, of radius d\u1d62 = \u221a(s_c\u207d\u2071\u207e / "
    "r\u207d\u2071\u207e \u2212 1) from the measured intensities, meet at the I-state; the "
    "dotted circles of the true distances meet at the true position.",
    "signals": "Producer actions and tower source intensities against the stage.",
    "sensor-model": "The sensor model (as the paper's Fig. 1b): the receiver's calibrated "
    "intensity law against distance (orange) and the law of a changed source intensity "
    "(blue). The measured intensity (black) meets the actual law at the actual distance and "
    "the receiver's model at the perceived one.",
}

#: PNG resolution of inline figures.
REPORT_DPI = 110


# ---------------------------------------------------------------------------------------------
# Small pieces: values, TOML, images


def _toml_key(key: str) -> str:
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else json.dumps(key)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML form for {type(value).__name__}")


def scenario_toml(scenario: Mapping[str, Any]) -> str:
    """A scenario dictionary as a TOML scenario file (``None`` values become comments).

    ``tomllib.loads(scenario_toml(d))`` gives ``d`` back, without its ``None`` values.
    """
    lines: list[str] = []

    def table(data: Mapping[str, Any], prefix: str) -> None:
        plain = {k: v for k, v in data.items() if not isinstance(v, Mapping)}
        nested = {k: v for k, v in data.items() if isinstance(v, Mapping)}
        if prefix:
            lines.extend(["", f"[{prefix}]"])
        for key, value in plain.items():
            if value is None:
                lines.append(f"# {_toml_key(key)}: not set")
            else:
                lines.append(f"{_toml_key(key)} = {_toml_value(value)}")
        for key, value in nested.items():
            table(value, f"{prefix}.{_toml_key(key)}" if prefix else _toml_key(key))

    table(scenario, "")
    return "\n".join(lines).lstrip("\n") + "\n"


def _png(figure: Figure | bytes) -> bytes:
    if isinstance(figure, bytes):
        return figure
    from illusion.plots import png_bytes

    return png_bytes(figure, dpi=REPORT_DPI)


def _figure_html(name: str, figure: Figure | bytes, title: str) -> str:
    data = base64.b64encode(_png(figure)).decode("ascii")
    caption = CAPTIONS.get(name.rsplit("/", 1)[-1], "")
    alt = html.escape(f"{title}: {name} figure")
    return (
        f'<figure class="figure" data-figure="{html.escape(name)}">'
        f'<img src="data:image/png;base64,{data}" alt="{alt}">'
        f"<figcaption><strong>{html.escape(name)}.</strong> {html.escape(caption)}</figcaption>"
        "</figure>"
    )


def _table(header: list[str], rows: list[list[str]], *, group_col: bool = False) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = []
    for row in rows:
        cls = ' class="group"' if group_col and row[0] else ""
        cells = "".join(f"<td>{html.escape(c)}</td>" for c in row)
        body.append(f"<tr{cls}>{cells}</tr>")
    return (
        f'<table class="summary"><thead><tr>{head}</tr></thead>'
        f"<tbody>{''.join(body)}</tbody></table>"
    )


_STYLE = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 2rem auto;
       max-width: 72rem; padding: 0 1rem; color: #222; line-height: 1.45; }
h1 { font-size: 1.6rem; margin-bottom: 0.2rem; } h2 { margin-top: 2.2rem; border-bottom:
     1px solid #ddd; padding-bottom: 0.2rem; } h3 { margin-top: 1.6rem; }
p.meta { color: #666; margin-top: 0; }
nav a { margin-right: 1rem; }
table.summary { border-collapse: collapse; margin: 1rem 0; font-size: 0.92rem; }
table.summary th, table.summary td { border: 1px solid #ccc; padding: 0.25rem 0.6rem;
     text-align: left; vertical-align: top; }
table.summary thead th { background: #f2f2f2; }
table.summary td:nth-child(-n+2) { white-space: nowrap; }
table.summary tr.group td { border-top: 2px solid #888; }
figure.figure { margin: 1.2rem 0; } figure.figure img { max-width: 100%; height: auto;
     border: 1px solid #eee; }
figcaption { font-size: 0.88rem; color: #444; max-width: 60rem; }
pre { background: #f7f7f7; border: 1px solid #e3e3e3; padding: 0.8rem; overflow-x: auto;
      font-size: 0.85rem; }
.ok { color: #1a7f37; } .bad { color: #b42318; }
"""

# Marks the rendered page for the browser test (and anyone curious): how many figures there
# are, how many images decoded, how many rows the summary tables have.
_SCRIPT = """
window.addEventListener("load", function () {
  var imgs = document.querySelectorAll("figure.figure img"), ok = 0;
  imgs.forEach(function (img) { if (img.complete && img.naturalWidth > 0) { ok += 1; } });
  var body = document.body;
  body.setAttribute("data-figures", String(imgs.length));
  body.setAttribute("data-figures-loaded", String(ok));
  body.setAttribute("data-table-rows",
                    String(document.querySelectorAll("table.summary tbody tr").length));
  body.setAttribute("data-ready", "yes");
});
"""


def _page(title: str, body: str) -> str:
    from illusion import __version__

    return (
        "<!DOCTYPE html>\n"
        '<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{html.escape(title)}</title><style>{_STYLE}</style></head>\n"
        f'<body data-report="illusion"><h1>{html.escape(title)}</h1>'
        f'<p class="meta">written by illusion {html.escape(__version__)}; reproduces '
        "\u201csensor-induced illusions\u201d (Medici, LaValle, Sakcak)</p>\n"
        f"{body}\n<script>{_SCRIPT}</script></body></html>\n"
    )


# ---------------------------------------------------------------------------------------------
# The two reports


def _run_rows(summary: Mapping[str, Any]) -> list[list[str]]:
    rows = [
        ["stages", fmt_cell(summary.get("stages"))],
        ["terminated (\u2016e\u2016 < tolerance)", fmt_cell(summary.get("terminated"))],
        ["reason", fmt_cell(summary.get("reason"))],
        ["final position \u03c9\u02b3", fmt_cell(summary.get("final_position"))],
        ["final I-state \u03b9\u02b3", fmt_cell(summary.get("final_istate"))],
        ["\u2016\u03c9\u02b3 \u2212 x_G^p\u2016", fmt_cell(summary.get("producer_goal_error"))],
        ["\u2016x_G^r \u2212 \u03b9\u02b3\u2016", fmt_cell(summary.get("belief_error"))],
        ["illusion", fmt_cell(summary.get("illusion"))],
        ["all plausible", fmt_cell(summary.get("all_plausible"))],
        ["K_p", fmt_cell(summary.get("gain"))],
        ["max |u^p| per axis", fmt_cell(summary.get("max_abs_action"))],
    ]
    return rows


def _scenario_html(scenario: Mapping[str, Any]) -> str:
    return (
        "<details open><summary>Scenario (TOML, defaults filled in)</summary>"
        f"<pre>{html.escape(scenario_toml(scenario))}</pre></details>"
    )


def run_report(run: Run, figures: Mapping[str, Figure | bytes] | None = None) -> str:
    """The HTML report of one run: summary table, every figure, the scenario.

    Parameters
    ----------
    run : Run
    figures : mapping, optional
        ``{name: Figure or PNG bytes}``; :func:`illusion.plots.figures` of the run by default.
    """
    if figures is None:
        from illusion.plots import figures as all_figures

        figures = all_figures(run)
    summary = run.summary()
    body = [
        '<nav><a href="#summary">Summary</a><a href="#figures">Figures</a>'
        '<a href="#scenario">Scenario</a></nav>',
        '<section id="summary"><h2>Summary</h2>',
        _table(["quantity", "value"], _run_rows(summary)),
        "</section>",
        '<section id="figures"><h2>Figures</h2>',
        *(_figure_html(name, fig, run.name) for name, fig in figures.items()),
        "</section>",
        f'<section id="scenario"><h2>Scenario</h2>{_scenario_html(run.scenario)}</section>',
    ]
    return _page(f"illusion report: {run.name}", "\n".join(body))


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ScenarioError("", "no such file", str(path)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(
            "", f"cannot read the file ({exc.__class__.__name__})", str(path)
        ) from None
    except json.JSONDecodeError as exc:
        raise ScenarioError("", f"invalid JSON ({exc.msg}, line {exc.lineno})", str(path)) from None


def _reproduce_figures(folder: Path, name: str) -> dict[str, Figure | bytes]:
    """A scenario's figures in a reproduce folder: its PNGs, or rendered from its run.json."""
    wanted = {"trajectory": folder / f"{name}.png", "scene": folder / f"{name}-scene.png"}
    if all(p.exists() for p in wanted.values()):
        return {f"{name}/{k}": p.read_bytes() for k, p in wanted.items()}
    run_json = folder / f"{name}.run.json"
    if not run_json.exists():
        return {f"{name}/{k}": p.read_bytes() for k, p in wanted.items() if p.exists()}
    from illusion.plots import figure_run, figure_scene

    run = Run.load(run_json)
    return {f"{name}/trajectory": figure_run(run), f"{name}/scene": figure_scene(run)}


def reproduce_report(folder: str | Path) -> str:
    """The HTML report of a folder written by ``illusion reproduce``.

    Reads ``summary.json`` (our numbers and the paper's), each scenario's ``NAME.png`` and
    ``NAME-scene.png`` (or renders them from ``NAME.run.json`` when missing) and
    ``sensor-model.png``.

    Raises
    ------
    ScenarioError
        ``summary.json`` is missing or is not the summary of ``illusion reproduce``.
    """
    folder = Path(folder)
    summary_path = folder / "summary.json"
    doc = _read_json(summary_path)
    if not isinstance(doc, dict) or not isinstance(doc.get("runs"), dict):
        raise ScenarioError("runs", "not a summary.json of `illusion reproduce`", str(summary_path))
    runs: dict[str, Any] = doc["runs"]
    paper: dict[str, Any] = doc.get("paper") or {}
    rows: list[list[str]] = []
    for name, ours in runs.items():
        rows += paper_rows(name, ours, paper.get(name) or {})
    nav = "".join(f'<a href="#{html.escape(_anchor(n))}">{html.escape(n)}</a>' for n in runs)
    body = [
        f'<nav><a href="#summary">Summary</a>{nav}</nav>',
        '<section id="summary"><h2>The paper beside ours</h2>',
        _table(["scenario", "quantity", "paper", "ours"], rows, group_col=True),
        "</section>",
    ]
    sensor = folder / "sensor-model.png"
    if sensor.exists():
        body += [
            '<section id="sensor-model"><h2>Sensor model</h2>',
            _figure_html("sensor-model", sensor.read_bytes(), "reproduce"),
            "</section>",
        ]
    for name, ours in runs.items():
        body.append(f'<section id="{html.escape(_anchor(name))}"><h2>{html.escape(name)}</h2>')
        status = "terminated" if ours.get("terminated") else f"ended: {ours.get('reason')}"
        body.append(
            f"<p>{html.escape(fmt_cell(ours.get('stages')))} stages, {html.escape(status)}.</p>"
        )
        for fig_name, fig in _reproduce_figures(folder, name).items():
            body.append(_figure_html(fig_name, fig, name))
        if isinstance(ours.get("scenario"), dict):
            body.append(_scenario_html(ours["scenario"]))
        body.append("</section>")
    return _page("illusion report: the paper's examples", "\n".join(body))


def _anchor(name: str) -> str:
    return "run-" + re.sub(r"[^A-Za-z0-9_-]", "-", name)


def write_report(path: str | Path, text: str) -> Path:
    """Write an HTML report atomically."""
    from illusion.io import atomic_open

    path = Path(path)
    with atomic_open(path, "w", encoding="utf-8") as handle:
        handle.write(text)
    return path


def report(source: str | Path) -> str:
    """The HTML report of ``source``: a run.json, a folder with one, or a reproduce folder.

    Raises
    ------
    ScenarioError
        ``source`` is missing or none of these.
    """
    source = Path(source)
    if source.is_dir():
        if (source / "summary.json").exists():
            return reproduce_report(source)
        if (source / "run.json").exists():
            return run_report(Run.load(source / "run.json"))
        raise ScenarioError(
            "",
            "not a run folder (no run.json) nor a reproduce folder (no summary.json)",
            str(source),
        )
    if not source.exists():
        raise ScenarioError("", "no such file or folder", str(source))
    return run_report(Run.load(source))


# ---------------------------------------------------------------------------------------------
# The commands


def cmd_plot(args: argparse.Namespace) -> int:
    """``illusion plot RUN.json [--out DIR] [--animate]``."""
    from illusion.plots import figures, save_all

    source = Path(args.run)
    run = Run.load(source / "run.json" if source.is_dir() else source)
    out = Path(args.out) if args.out else (source if source.is_dir() else source.parent)
    formats = tuple(f.strip().lower() for f in args.formats.split(",") if f.strip())
    bad = [f for f in formats if f not in ("png", "svg", "pdf")]
    if bad or not formats:
        raise ScenarioError("--formats", f"expected some of png, svg, pdf, got {args.formats!r}")
    written = []
    for name, fig in figures(run).items():
        written += save_all(fig, out / name, formats)
    if args.animate:
        from illusion.animate import write_animations

        written += write_animations(run, out)
    print(f"wrote {len(written)} files in {out}/: " + ", ".join(p.name for p in written))
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    """``illusion report SOURCE [--out FILE.html]``."""
    source = Path(args.source)
    text = report(source)
    if args.out:
        out = Path(args.out)
        if out.is_dir():
            out = out / "report.html"
    else:
        out = (source if source.is_dir() else source.parent) / "report.html"
    write_report(out, text)
    print(f"wrote {out}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``plot`` and ``report`` to the ``illusion`` command line."""
    p = subparsers.add_parser(
        "plot", help="re-render every figure of a saved run.json (no re-simulation)"
    )
    p.add_argument("run", help="a run.json written by `illusion run`, or its folder")
    p.add_argument("--out", help="folder for the figures (default: the run.json's folder)")
    p.add_argument(
        "--formats",
        default="png,svg,pdf",
        help="comma-separated formats to write (default: png,svg,pdf)",
    )
    p.add_argument(
        "--animate",
        action="store_true",
        help="also write trajectory.gif (and .mp4 when ffmpeg is on the PATH)",
    )
    p.set_defaults(func=cmd_plot)
    r = subparsers.add_parser(
        "report", help="a self-contained HTML report of a run.json or a reproduce folder"
    )
    r.add_argument(
        "source", help="a run.json, a folder holding one, or an `illusion reproduce` folder"
    )
    r.add_argument("--out", help="the HTML file to write (default: SOURCE's folder/report.html)")
    r.set_defaults(func=cmd_report)
