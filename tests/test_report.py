"""``illusion report``: one self-contained HTML file with figures, table and scenario."""

from __future__ import annotations

import base64
import copy
import html
import io
import re
import shutil
import tomllib

import pytest

from illusion import Run, scenario_from_dict, simulate
from illusion.cli import main
from illusion.io import write_json
from illusion.reproduce import summary
from illusion.viz.report import paper_rows, reproduce_report, run_report, scenario_toml

from .conftest import PAPER_LQR

PNG = b"\x89PNG\r\n\x1a\n"


def _run(**receiver) -> Run:
    data = copy.deepcopy(PAPER_LQR)
    data["receiver"].update(receiver)
    if receiver.get("model") == "advanced":
        data["name"] = "paper-lqr-vs-advanced"
    return simulate(scenario_from_dict(data))


@pytest.fixture(scope="module")
def runs() -> dict[str, Run]:
    caught = _run(model="advanced", disturbance=[[-1.0, 1.0], [-1.0, 1.0]])
    return {"paper-lqr": _run(), "paper-lqr-vs-advanced": caught}


def _images(text: str) -> list[bytes]:
    found = re.findall(r'<img src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    return [base64.b64decode(b) for b in found]


def _assert_offline(text: str) -> None:
    # Nothing fetched from anywhere: no URL, no linked style sheet, no external script.
    assert "http://" not in text and "https://" not in text
    assert "<link" not in text and "<script src" not in text and "@import" not in text
    assert not re.search(r'(src|href)="(?!data:|#)', text)


def _cells(text: str) -> list[list[str]]:
    body = text.split("<tbody>", 1)[1].split("</tbody>", 1)[0]
    return [re.findall(r"<td>(.*?)</td>", row) for row in body.split("</tr>") if "<td>" in row]


def test_scenario_toml_reads_back_as_the_scenario(runs):
    for run in runs.values():
        text = scenario_toml(run.scenario)
        parsed = tomllib.loads(text)
        expected = {
            s: {k: v for k, v in t.items() if v is not None} if isinstance(t, dict) else t
            for s, t in run.scenario.items()
        }
        assert parsed == expected
        assert scenario_from_dict(parsed, warn=False).to_dict() == run.scenario


def test_report_of_a_run_has_every_figure_the_table_and_the_scenario(tmp_path, runs, capsys):
    folder = tmp_path / "run"
    write_json(folder / "run.json", runs["paper-lqr"].to_json())  # as `illusion run` writes it
    assert main(["report", str(folder)]) == 0  # default: report.html beside the run.json
    assert sorted(p.name for p in folder.iterdir()) == ["report.html", "run.json"]  # atomic
    text = (folder / "report.html").read_text(encoding="utf-8")
    images = _images(text)
    assert len(images) == 4 and all(i.startswith(PNG) for i in images)
    assert re.findall(r'data-figure="([^"]+)"', text) == [
        "trajectory",
        "scene",
        "signals",
        "sensor-model",
    ]
    rows = dict(tuple(r) for r in _cells(text))
    assert rows["stages"] == "31" and rows["terminated (||e|| &lt; tolerance)"] == "True"
    assert rows["illusion"] == "True" and rows["all plausible"] == "True"
    assert rows["max |u^p| per axis"] == "[28.21, 24.91]"
    assert "[receiver]" in text and "goal = [40.0, 40.0]" in text
    _assert_offline(text)


def test_run_report_of_an_early_end_says_why(runs):
    run = runs["paper-lqr-vs-advanced"]
    blank = b"\x89PNG\r\n\x1a\n"  # figures given as PNG bytes are embedded as they are
    text = run_report(run, figures={"trajectory": blank})
    assert _images(text) == [blank]
    rows = dict(tuple(r) for r in _cells(text))
    assert rows["terminated (||e|| &lt; tolerance)"] == "False"
    assert rows["final I-state iota^r"] == "-" and "I-state became empty" in rows["reason"]


def _png(colour: str) -> bytes:
    """A small valid PNG: the report embeds figure files as they are (figures: test_plots)."""
    from PIL import Image

    buffer = io.BytesIO()
    Image.new("RGB", (8, 6), colour).save(buffer, format="PNG")
    return buffer.getvalue()


@pytest.fixture(scope="module")
def reproduce_folder(tmp_path_factory, runs):
    """What `illusion reproduce` writes, for two runs (figures as small stand-in PNGs)."""
    folder = tmp_path_factory.mktemp("paper")
    for name, run in runs.items():
        write_json(folder / f"{name}.run.json", run.to_json())
        (folder / f"{name}.png").write_bytes(_png("red"))
        (folder / f"{name}-scene.png").write_bytes(_png("blue"))
    (folder / "sensor-model.png").write_bytes(_png("green"))
    write_json(folder / "summary.json", summary(runs))
    return folder


def test_reproduce_report_puts_the_paper_beside_ours(tmp_path, runs, reproduce_folder):
    folder = reproduce_folder
    assert main(["report", str(folder), "--out", str(tmp_path / "out" / "r.html")]) == 0
    text = (tmp_path / "out" / "r.html").read_text(encoding="utf-8")
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["r.html"]  # atomic
    images = _images(text)
    # One image per figure: trajectory and scene per run, one sensor model.
    assert len(images) == 5 and all(i.startswith(PNG) for i in images)
    assert images[1] == (folder / "paper-lqr.png").read_bytes()
    cells = _cells(text)
    assert ["paper-lqr", "stages", "31", "31"] in cells
    assert [
        "",
        "K_p (2 dp)",
        "[[-0.54, 0, -0.87, 0], [0, -0.54, 0, -0.87]]",  # the paper's K_p, as it prints it
        "[[-0.54, 0, -0.87, 0], [0, -0.54, 0, -0.87]]",
    ] in cells
    assert ["paper-lqr-vs-advanced", "stages", "-", "1"] in cells
    assert ["", "all plausible", "False", "False"] in cells
    reason = runs["paper-lqr-vs-advanced"].reason
    assert ["", "reason", "-", reason.replace("'", "&#x27;")] in cells
    for name in runs:
        assert f'<section id="run-{name}">' in text
    _assert_offline(text)


def test_reproduce_report_rows_match_the_printed_table(runs):
    from illusion.reproduce import table

    printed = table(runs)
    doc = summary(runs)
    for name, ours in doc["runs"].items():
        for row in paper_rows(name, ours, doc["paper"][name]):
            if row[1] == "note":
                continue
            assert any(row[1] in ln and row[3] in ln for ln in printed.splitlines()), row


def test_reproduce_report_renders_missing_figures_from_run_json(tmp_path, reproduce_folder):
    folder = tmp_path / "copy"
    shutil.copytree(reproduce_folder, folder)
    (folder / "paper-lqr-vs-advanced.png").unlink()
    text = reproduce_report(folder)
    assert len(_images(text)) == 5
    assert 'data-figure="paper-lqr-vs-advanced/trajectory"' in text
    (folder / "paper-lqr-vs-advanced.run.json").unlink()  # neither: the figure that is there
    assert len(_images(reproduce_report(folder))) == 4


BAD_SOURCES = [
    ("missing", None, "missing: no such file or folder"),
    (
        "empty",
        "dir",
        "empty: not a run folder (no run.json) nor a reproduce folder (no summary.json)",
    ),
    (
        "run.json",
        "[1, 2]",
        "run.json: not a run.json: no 'trajectory' (write one with `illusion run`)",
    ),
    (
        "bad/summary.json",
        "{",
        "bad/summary.json: invalid JSON (Expecting property name enclosed in double quotes, "
        "line 1)",
    ),
    (
        "odd/summary.json",
        '{"runs": 3}',
        "odd/summary.json: runs: not a summary.json of `illusion reproduce`",
    ),
]


@pytest.mark.parametrize(("name", "content", "message"), BAD_SOURCES)
def test_report_of_bad_input_is_exit_2_with_one_line(name, content, message, tmp_path, capsys):
    path = tmp_path / name
    if content == "dir":
        path.mkdir()
    elif content is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(content)
    source = path.parent if name.endswith("summary.json") else path
    assert main(["report", str(source)]) == 2
    assert capsys.readouterr().err == f"error: {tmp_path}/{message}\n"
    assert not list(tmp_path.rglob("*.html"))


def test_the_report_shows_only_settings_that_applied(runs):
    """Before: an LQR run's report showed `horizon = 10` and `solver = "auto"` (MPC only)."""
    run = runs["paper-lqr"]
    assert "horizon" in run.scenario["producer"]  # the run records every field, defaults too
    text = run_report(run, figures={})
    pre = text.split('<section id="scenario">', 1)[1].split("<pre>", 1)[1].split("</pre>", 1)[0]
    shown = tomllib.loads(html.unescape(pre))
    assert "horizon" not in shown["producer"] and "solver" not in shown["producer"]
    assert "disturbance" not in shown["receiver"]  # a simple receiver has no gate
    for section in ("towers", "receiver", "producer"):  # what applied is all there
        for key, value in PAPER_LQR[section].items():
            assert shown[section][key] == value, (section, key)


def test_tables_use_one_style_of_symbols_and_agree_in_number(runs, reproduce_folder):
    """Before: the run table had Unicode (‖ω − x_G^p‖) beside ASCII (|u^p|, K_p), and the
    reproduce report said "1 stages"."""
    from illusion.reproduce import table

    report_cells = [c for row in _cells(run_report(runs["paper-lqr"], figures={})) for c in row]
    text = reproduce_report(reproduce_folder)
    for cell in [*report_cells, *(c for row in _cells(text) for c in row), table(runs)]:
        assert cell.isascii(), cell
    labels = [row[0] for row in _cells(run_report(runs["paper-lqr"], figures={}))]
    assert "||omega^r - x_G^p||" in labels and "max |u^p| per axis" in labels
    assert runs["paper-lqr-vs-advanced"].stages == 1
    assert "<p>1 stage, ended: " in text and "<p>31 stages, terminated.</p>" in text
