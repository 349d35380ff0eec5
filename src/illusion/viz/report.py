"""Self-contained HTML reports of saved results (what ``illusion report`` writes).

One HTML file: figures inline (base64 PNG), the summary table, the scenario as TOML. No
external URL, style sheet or script is referenced, so it opens offline.

* :func:`run_report` -- one run (a ``run.json``, rebuilt by :meth:`illusion.run.Run.load`);
* :func:`reproduce_report` -- a folder written by ``illusion reproduce`` (it holds
  ``summary.json``): the paper's numbers beside ours, and each example's figures;
* :func:`report` -- either, from what :func:`report_source` finds at a path.

Bad input is :class:`~illusion.errors.InputError` (a path that is neither); a ``summary.json``
that is not what ``illusion reproduce`` writes is :class:`~illusion.errors.DamagedOutputError`
(its key named). The command line around these is :mod:`illusion.cli.report`.
"""

from __future__ import annotations

import base64
import html
import json
import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from illusion.errors import DamagedOutputError, InputError
from illusion.reproduce import LABELS, fmt_cell, paper_rows, plural
from illusion.run import Run

#: Figures of a run in a report, by file stem, with their captions.
CAPTIONS = {
    "trajectory": "Left: the true path \u03c9\u02b3\u2096 (blue) and the I-state path "
    "\u03b9\u02b3\u2096 (orange), the towers and both goals. Right: the producer action "
    "u\u1d56\u2096 per axis and each tower's source intensity against the stage k.",
    "scene": "What the receiver measures and believes (as the paper's Fig. 1a): the dashed "
    "circles of the trilateration, of radius d\u1d62 = \u221a(s_c\u207d\u2071\u207e / "
    "r\u207d\u2071\u207e \u2212 1) from the measured intensities, meet at the I-state; the "
    "dotted circles of the true distances meet at the true position. A Gaussian I-state "
    "(least-squares, Kalman) is drawn as its 1 \u2212 \u03b1 credible ellipse and a set I-state "
    "as its outline, shaded at the panel's stage and faint at others (for a run just "
    "simulated: run.json keeps only their points).",
    "signals": "Producer actions and tower source intensities against the stage; for a run "
    "with detectors, each one's statistic, its threshold (dashed) and its alarms (dots).",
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
    if isinstance(value, Mapping):  # an inline table (an entry of [[detectors]]); None left out
        items = [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items() if v is not None]
        return "{" + ", ".join(items) + "}"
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
    from illusion.viz.plots import png_bytes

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
    keys = [
        "stages",
        "outcome",
        "terminated",
        "producer_goal_reached",
        "reason",
        "final_position",
        "final_istate",
        "producer_goal_error",
        "belief_error",
        "illusion",
        "all_plausible",
        "gain",
        "max_abs_action",
    ]
    optional = ("outcome", "producer_goal_reached")  # written by newer runs only
    return [
        [LABELS[key], fmt_cell(summary.get(key))]
        for key in keys
        if key not in optional or key in summary
    ]


def applied(scenario: Mapping[str, Any]) -> Mapping[str, Any]:
    """The settings of ``scenario`` that applied to its run (none the model ignores).

    Uses :meth:`illusion.config.scenario.Scenario.applied_dict` where the scenario validates; a
    scenario that does not (a hand-edited run.json) is shown as it is.
    """
    import warnings

    from illusion.config.scenario import scenario_from_dict

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            loaded = scenario_from_dict(dict(scenario))
    except (InputError, TypeError, ValueError, RecursionError):
        return scenario
    to_dict = getattr(loaded, "applied_dict", None)
    return to_dict() if to_dict is not None else scenario


def _scenario_html(scenario: Mapping[str, Any]) -> str:
    try:
        text = scenario_toml(applied(scenario))
    except (TypeError, ValueError, RecursionError):
        text = "(the scenario cannot be shown as TOML)"
    return (
        "<details open><summary>Scenario (TOML, the settings that applied, defaults filled "
        f"in)</summary><pre>{html.escape(text)}</pre></details>"
    )


def run_report(run: Run, figures: Mapping[str, Figure | bytes] | None = None) -> str:
    """The HTML report of one run: summary table, every figure, the scenario.

    Parameters
    ----------
    run : Run
    figures : mapping, optional
        ``{name: Figure or PNG bytes}``; :func:`illusion.viz.plots.figures` of the run by default.
    """
    if figures is None:
        from illusion.viz.plots import figures as all_figures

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
        raise InputError("", "no such file", str(path)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DamagedOutputError(
            "", f"cannot read the file ({exc.__class__.__name__})", str(path)
        ) from None
    except json.JSONDecodeError as exc:
        raise DamagedOutputError(
            "", f"invalid JSON ({exc.msg}, line {exc.lineno})", str(path)
        ) from None
    except RecursionError:
        raise DamagedOutputError("", "invalid JSON (nested too deeply)", str(path)) from None


def load_run(path: Path) -> Run:
    """:meth:`~illusion.run.Run.load`, with input nested too deeply for Python read as bad input
    too."""
    try:
        return Run.load(path)
    except RecursionError:
        raise DamagedOutputError("", "not a run.json (nested too deeply)", str(path)) from None


#: A run name of a summary.json: a file name stem, never a path (no separator, no "..").
_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+-]*")


def _check_name(name: Any, file: str) -> str:
    """A run name read back from ``summary.json``: a plain file stem, or DamagedOutputError."""
    if not isinstance(name, str) or not _NAME.fullmatch(name) or ".." in name:
        shown = json.dumps(name, ensure_ascii=True) if isinstance(name, str) else repr(name)
        raise DamagedOutputError(
            "runs",
            f"run name {shown[:80]} is not a plain file name (letters, digits, _ . + -)",
            file,
        )
    return name


#: The types of a run's summary read back from summary.json (``None``: may be null).
_SUMMARY_TYPES: dict[str, tuple[str, bool]] = {
    "name": ("string", False),
    "stages": ("count", False),
    "terminated": ("boolean", False),
    "reason": ("string", True),
    "outcome": ("string", False),
    "producer_goal_reached": ("boolean", False),
    "final_position": ("numbers", False),
    "final_istate": ("numbers", True),
    "producer_goal_error": ("number", False),
    "belief_error": ("number", True),
    "illusion": ("boolean", False),
    "all_plausible": ("boolean", False),
    "gain": ("numbers", True),
    "max_abs_action": ("numbers", False),
}


def _kind_ok(kind: str, value: Any) -> bool:
    number = isinstance(value, int | float) and not isinstance(value, bool)
    if kind == "string":
        return isinstance(value, str)
    if kind == "boolean":
        return isinstance(value, bool)
    if kind == "count":
        return isinstance(value, int) and not isinstance(value, bool) and value >= 0
    if kind == "number":
        return number and math.isfinite(value)
    if kind == "numbers":  # a list (of lists) of finite numbers
        if isinstance(value, list):
            return all(
                _kind_ok("numbers", v) if isinstance(v, list) else _kind_ok("number", v)
                for v in value
            )
        return False
    return False


_KIND_NAMES = {
    "string": "a string",
    "boolean": "true or false",
    "count": "a whole number >= 0",
    "number": "a finite number",
    "numbers": "a list of finite numbers",
}


def _check_summary(name: str, ours: Mapping[str, Any], file: str) -> None:
    """A run's summary from summary.json: the keys ``illusion reproduce`` writes, typed."""
    for key, (kind, nullable) in _SUMMARY_TYPES.items():
        if key not in ours or (nullable and ours[key] is None):
            continue
        value = ours[key]
        if not _kind_ok(kind, value):
            shown = json.dumps(value, ensure_ascii=True)
            shown = shown if len(shown) <= 40 else shown[:37] + "..."
            raise DamagedOutputError(
                f"runs.{name}.{key}",
                f"expected {_KIND_NAMES[kind]}{' or null' if nullable else ''}, got {shown}",
                file,
            )


def _inside(folder: Path, name: str) -> Path | None:
    """``folder / name`` if it is a file inside ``folder`` (no symlink out of it), else None."""
    path = folder / name
    try:
        if not path.is_file():
            return None
        root = folder.resolve(strict=True)
        real = path.resolve(strict=True)
    except (OSError, RuntimeError):
        return None
    return path if real.parent == root else None


def _reproduce_figures(folder: Path, name: str) -> dict[str, Figure | bytes]:
    """A scenario's figures in a reproduce folder: its PNGs, or rendered from its run.json.

    Only files inside ``folder`` are read (``name`` is checked by :func:`_check_name`).
    """
    wanted = {"trajectory": f"{name}.png", "scene": f"{name}-scene.png"}
    found = {k: _inside(folder, f) for k, f in wanted.items()}
    if all(found.values()):
        return {f"{name}/{k}": p.read_bytes() for k, p in found.items() if p is not None}
    run_json = _inside(folder, f"{name}.run.json")
    if run_json is None:
        return {f"{name}/{k}": p.read_bytes() for k, p in found.items() if p is not None}
    from illusion.viz.plots import figure_run, figure_scene

    run = load_run(run_json)
    return {f"{name}/trajectory": figure_run(run), f"{name}/scene": figure_scene(run)}


def _read_summary(folder: Path) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
    """``(runs, paper)`` of ``folder/summary.json``, checked: our summary per run name (each
    name a plain file stem with a file of its own in ``folder``) and the paper's numbers.

    Raises
    ------
    InputError
        ``summary.json`` is missing.
    DamagedOutputError
        ``summary.json`` is not the summary of ``illusion reproduce``.
    """
    file = str(folder / "summary.json")
    doc = _read_json(folder / "summary.json")
    if not isinstance(doc, dict) or not isinstance(doc.get("runs"), dict):
        raise DamagedOutputError("runs", "not a summary.json of `illusion reproduce`", file)
    paper = doc.get("paper") if doc.get("paper") is not None else {}
    if not isinstance(paper, dict):
        raise DamagedOutputError("paper", "expected a table of the paper's numbers per run", file)
    if not doc["runs"]:
        raise DamagedOutputError(
            "runs", "is empty: a summary of `illusion reproduce` lists runs", file
        )
    runs: dict[str, dict[str, Any]] = {}
    for name, ours in doc["runs"].items():
        _check_name(name, file)
        if not isinstance(ours, dict):
            raise DamagedOutputError(f"runs.{name}", "expected a table (a run's summary)", file)
        _check_summary(name, ours, file)
        files = (f"{name}.run.json", f"{name}.png", f"{name}-scene.png")
        if all(_inside(folder, f) is None for f in files):  # a figure alone is still shown
            raise DamagedOutputError(
                f"runs.{name}", f"has none of its files in the folder ({', '.join(files)})", file
            )
        if not isinstance(paper.get(name) or {}, dict):
            raise DamagedOutputError(
                f"paper.{name}", "expected a table (the paper's numbers)", file
            )
        runs[name] = ours
    return runs, paper


def _example_html(folder: Path, name: str, ours: Mapping[str, Any]) -> list[str]:
    """The section of one example: its stages and ending, its figures, its scenario."""
    body = [f'<section id="{html.escape(_anchor(name))}"><h2>{html.escape(name)}</h2>']
    status = "terminated" if ours.get("terminated") else f"ended: {fmt_cell(ours.get('reason'))}"
    stages = ours.get("stages")
    count = plural(stages, "stage") if isinstance(stages, int) else f"{fmt_cell(stages)} stages"
    body.append(f"<p>{html.escape(count)}, {html.escape(status)}.</p>")
    for fig_name, fig in _reproduce_figures(folder, name).items():
        body.append(_figure_html(fig_name, fig, name))
    if isinstance(ours.get("scenario"), dict):
        body.append(_scenario_html(ours["scenario"]))
    body.append("</section>")
    return body


def reproduce_report(folder: str | Path) -> str:
    """The HTML report of a folder written by ``illusion reproduce``.

    Reads ``summary.json`` (our numbers and the paper's), each scenario's ``NAME.png`` and
    ``NAME-scene.png`` (or renders them from ``NAME.run.json`` when missing) and
    ``sensor-model.png``. Run names are validated as plain file names and only files inside
    ``folder`` are read.

    Raises
    ------
    InputError
        ``summary.json`` is missing.
    DamagedOutputError
        ``summary.json`` is not the summary of ``illusion reproduce``.
    """
    folder = Path(folder)
    runs, paper = _read_summary(folder)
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
    sensor = _inside(folder, "sensor-model.png")
    if sensor is not None:
        body += [
            '<section id="sensor-model"><h2>Sensor model</h2>',
            _figure_html("sensor-model", sensor.read_bytes(), "reproduce"),
            "</section>",
        ]
    for name, ours in runs.items():
        body += _example_html(folder, name, ours)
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


def report_source(source: Path) -> tuple[str, Path]:
    """What ``source`` is: ``("reproduce", folder)`` or ``("run", run.json)``.

    Raises
    ------
    InputError
        ``source`` is missing or none of these.
    """
    if source.is_dir():
        if (source / "summary.json").exists():
            return "reproduce", source
        if (source / "run.json").exists():
            return "run", source / "run.json"
        raise InputError(
            "",
            "not a run folder (no run.json) nor a reproduce folder (no summary.json)",
            str(source),
        )
    if not source.exists():
        raise InputError("", "no such file or folder", str(source))
    return "run", source


def report(source: str | Path) -> str:
    """The HTML report of ``source``: a run.json, a folder with one, or a reproduce folder.

    Raises
    ------
    InputError
        ``source`` is missing or none of these.
    """
    kind, path = report_source(Path(source))
    if kind == "reproduce":
        return reproduce_report(path)
    return run_report(load_run(path))
