"""The HTML report in a real browser: headless Chromium renders it offline.

Chromium is Debian's ``chromium`` package, which ``make test`` installs through apt-get when it
is missing (``.ci/system-packages``), or stops before any test naming it. Run alone without it,
this test fails: the report must be checked in a browser, not only as text.
"""

from __future__ import annotations

import copy
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from illusion import scenario_from_dict, simulate
from illusion.cli import main
from illusion.io import write_json
from illusion.reproduce import summary
from illusion.viz.plots import figure_run, figure_scene, figure_sensor_model, save_figure

from .conftest import PAPER_LQR

CANDIDATES = ("/usr/bin/chromium", "chromium", "chromium-browser", "google-chrome")


def _chromium() -> str:
    for name in CANDIDATES:
        path = shutil.which(name)
        if path:
            return path
    pytest.fail(
        "headless Chromium is needed to check the HTML report: make test installs it "
        "(Debian package chromium)"
    )


def _dump_dom(browser: str, page: Path, profile: Path) -> str:
    cmd = [
        browser,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-extensions",
        f"--user-data-dir={profile}",
        "--virtual-time-budget=5000",
        "--dump-dom",
        page.resolve().as_uri(),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=90, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout


def test_report_renders_in_headless_chromium(tmp_path):
    browser = _chromium()
    data = copy.deepcopy(PAPER_LQR)
    data["name"] = "paper-lqr-vs-advanced"
    data["receiver"].update(model="advanced", disturbance=[[-1.0, 1.0], [-1.0, 1.0]])
    run = simulate(scenario_from_dict(data))
    folder = tmp_path / "paper"  # a reproduce folder of one run, figures at a low resolution
    write_json(folder / f"{run.name}.run.json", run.to_json())
    save_figure(figure_run(run), folder / f"{run.name}.png", dpi=50)
    save_figure(figure_scene(run), folder / f"{run.name}-scene.png", dpi=50)
    save_figure(figure_sensor_model(), folder / "sensor-model.png", dpi=50)
    write_json(folder / "summary.json", summary({run.name: run}))
    assert main(["report", str(folder)]) == 0

    dom = _dump_dom(browser, folder / "report.html", tmp_path / "profile")
    body = re.search(r"<body[^>]*>", dom).group(0)
    attrs = dict(re.findall(r'([\w-]+)="([^"]*)"', body))
    # The page's own script ran after load and counted what the browser rendered.
    assert attrs.get("data-ready") == "yes", body
    assert attrs["data-figures"] == "3" and attrs["data-figures-loaded"] == "3", body
    rows = re.findall(r"<tr[^>]*>(.*?)</tr>", dom.split("<tbody>", 1)[1], flags=re.S)
    assert int(attrs["data-table-rows"]) == len(rows) >= 8
    assert "<td>paper-lqr-vs-advanced</td><td>stages</td><td>-</td><td>1</td>" in dom
    assert dom.count("<img ") == 3 and "[receiver]" in dom
