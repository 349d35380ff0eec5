"""The documentation site (docs/, built by Sphinx): it builds strictly, its generated pages
hold what the code has, the README is a front page, and every snippet runs.

The snippets of docs/tutorial.md are run by tests/test_tutorial.py, those of
docs/architecture.md ("How to add a ...") by tests/test_extending.py and that of docs/gym.md
by tests/test_gym.py; every other page's Python blocks are run here.
"""

from __future__ import annotations

import contextlib
import html
import io
import pkgutil
import re
import subprocess
import sys
import typing

import pytest
from pydantic import BaseModel

import illusion

from .conftest import ROOT

DOCS = ROOT / "docs"

#: Pages whose first Python blocks another test runs (with the files and checks they need):
#: page -> (the test, how many of the page's blocks, from the first, it runs). The page's
#: other blocks are run here.
RUN_ELSEWHERE = {
    "tutorial.md": ("tests/test_tutorial.py", 2),
    "architecture.md": ("tests/test_extending.py", 4),
    "gym.md": ("tests/test_gym.py", 1),
}


def python_blocks(text: str) -> list[str]:
    """The fenced code blocks of a Markdown text whose info string is ``python``."""
    found, current, info = [], None, None
    for line in text.splitlines(keepends=True):
        if line.startswith("```"):
            if current is None:
                current, info = [], line[3:].strip()
            else:
                if info == "python":
                    found.append("".join(current))
                current = None
        elif current is not None:
            current.append(line)
    return found


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """The site built as ``make docs`` builds it: every warning an error, every reference
    checked (``-W -n``)."""
    out = tmp_path_factory.mktemp("site")
    done = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-n", "-q", "-b", "html",
         "-d", str(out / "doctrees"), str(DOCS), str(out / "html")],
        capture_output=True, text=True, cwd=ROOT,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    return out / "html"


def test_the_site_builds_strictly_with_every_page(site):
    index = (site / "index.html").read_text(encoding="utf-8")
    pages = sorted(p.stem for p in DOCS.glob("*.md") if p.name != "index.md")
    pages += ["api", "scenario-reference"]
    for page in pages:
        assert (site / f"{page}.html").exists(), page
        assert f'href="{page}.html' in index, f"the front page links no {page}"
    # The front page is the README, its figure included.
    assert "sensor-induced illusions" in index and "_images/paper-lqr-scene.png" in index


def _modules() -> list[str]:
    found = ["illusion"]
    for info in pkgutil.walk_packages(illusion.__path__, prefix="illusion."):
        if not info.name.endswith(".__main__"):
            found.append(info.name)
    return found


def test_the_api_reference_documents_every_module(site):
    index = (site / "api.html").read_text(encoding="utf-8")
    pages = sorted((site / "api").glob("*.html"))
    api = "".join(p.read_text(encoding="utf-8") for p in pages)
    missing = [m for m in _modules() if f'id="module-{m}"' not in api]
    assert not missing
    # One page per module beside the package and per subpackage, each linked from the index.
    beside = {m for m in _modules() if m.count(".") == 1} | {"illusion"}
    assert {p.stem for p in pages} == beside
    assert all(f'href="api/{p.name}"' in index for p in pages)
    # A documented function.
    assert 'id="illusion.loop.simulate"' in api


def _fields(model: type[BaseModel], prefix: str) -> list[str]:
    """Every dotted key of the scenario schema, walked here independently of the site's
    generator: a table's fields below its key."""
    out = []
    for name, info in model.model_fields.items():
        if info.exclude:
            continue
        key = f"{prefix}{name}"
        inner = [a for a in _leaves(info.annotation) if isinstance(a, type)]
        tables = [a for a in inner if issubclass(a, BaseModel)]
        if tables:
            out += _fields(tables[0], f"{key}.")
            if prefix:  # a table inside a section is also a key of its own
                out.append(key)
        else:
            out.append(key)
    return out


def _leaves(annotation) -> list:
    args = typing.get_args(annotation)
    return [annotation] if not args else [x for a in args for x in _leaves(a)]


def test_the_scenario_reference_has_every_field_and_part(site):
    from illusion import registry
    from illusion.config.scenario import Scenario

    page = (site / "scenario-reference.html").read_text(encoding="utf-8")
    text = html.unescape(re.sub(r"<[^>]+>", "", page))
    keys = _fields(Scenario, "")
    assert {"towers.positions", "receiver.gain", "run.seed", "producer.limits.rate"} <= set(keys)
    missing = [k for k in keys if k not in text]
    assert not missing
    for kind in registry.KINDS:
        for part in registry.components(kind):
            summary = part.summary.replace("`", "")
            assert part.name in text and summary.split("(")[0].strip()[:30] in text
            for own in part.own_fields:
                assert f"{registry.KINDS[kind].split('.')[0]}.{own}" in text, (part.name, own)


def test_the_readme_is_a_front_page():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(readme.splitlines()) <= 200
    for command in ("make demo", "make test"):
        assert f"\n{command} " in readme
    # Every relative link and image points at a file of the repository.
    targets = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", readme)
    local = [t for t in targets if "://" not in t]
    assert local and all((ROOT / t).exists() for t in local), local


def _run_blocks(name: str, text: str, tmp_path, monkeypatch) -> str:
    monkeypatch.chdir(tmp_path)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        for i, block in enumerate(python_blocks(text)):
            exec(compile(block, f"{name}, python block {i + 1}", "exec"), {})
    return out.getvalue()


def test_the_readme_example_prints_what_it_says(tmp_path, monkeypatch):
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(python_blocks(readme)) == 1
    printed = _run_blocks("README.md", readme, tmp_path, monkeypatch).splitlines()
    assert printed[0].startswith("<Run 'paper-lqr': 31 stages, terminated")
    for line in printed[1:]:
        assert f"`{line}`" in readme, line
    assert (tmp_path / "paper-lqr.png").stat().st_size > 0


def _pages_with_python() -> list[str]:
    return sorted(p.name for p in DOCS.glob("*.md") if python_blocks(p.read_text("utf-8")))


def test_every_page_snippet_is_run_somewhere():
    # The pages whose blocks another test runs still have them, and that test reads the page.
    for page, (test, n) in RUN_ELSEWHERE.items():
        assert len(python_blocks((DOCS / page).read_text("utf-8"))) >= n, (page, test)
        assert page in (ROOT / test).read_text("utf-8"), (page, test)


def _blocks_run_here(page: str) -> list[str]:
    blocks = python_blocks((DOCS / page).read_text(encoding="utf-8"))
    return blocks[RUN_ELSEWHERE.get(page, ("", 0))[1] :]


@pytest.mark.parametrize("page", [p for p in _pages_with_python() if _blocks_run_here(p)])
def test_the_page_snippets_run(page, tmp_path, monkeypatch):
    monkeypatch.setenv("MPLBACKEND", "Agg")
    text = "".join(f"```python\n{block}```\n" for block in _blocks_run_here(page))
    _run_blocks(page, text, tmp_path, monkeypatch)  # raises if a block does not run
