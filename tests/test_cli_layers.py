"""The command line's layers: what its modules import, what ``illusion check`` loads, and the
usage errors of its flags.

* every module of ``illusion.cli`` imports, at module level, the standard library, other
  modules of ``illusion.cli``, :mod:`illusion.errors` and the package's ``__version__`` only:
  what a command runs it imports when it runs (read from the source with ``ast``);
* ``illusion.viz`` (figures and reports) never imports ``illusion.cli``, lazily or not;
* ``illusion check`` loads no matplotlib, no tqdm and no sweep machinery (read from
  ``sys.modules`` in a fresh interpreter), while ``illusion --help`` still lists ``sweep``;
* a flag, an output path and another command's file are :class:`illusion.errors.UsageError`
  (exit 2, one line), not a scenario error.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

from illusion.cli import main
from illusion.cli.console import Parser
from illusion.cli.outputs import refuse_foreign
from illusion.cli.report import parse_formats
from illusion.errors import ScenarioError, UsageError
from illusion.io import check_output_file, check_output_folder

from .conftest import ROOT

SRC = ROOT / "src" / "illusion"
#: What a module of the CLI may import at module level besides the standard library (and the
#: package itself, for ``__version__``).
CLI_MAY_IMPORT = ("illusion.cli", "illusion.errors")


def _module_level_imports(path: Path) -> list[tuple[int, str]]:
    """``(line, module)`` of each import at module level, outside ``if TYPE_CHECKING:``."""
    found = []
    for node in ast.parse(path.read_text(encoding="utf-8")).body:
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
    return found


def _all_imports(path: Path) -> list[tuple[int, str]]:
    """``(line, module)`` of every import anywhere in the file (functions included)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.append((node.lineno, node.module))
    return found


def _allowed(module: str) -> bool:
    top = module.split(".")[0]
    if top == "__future__" or top in sys.stdlib_module_names:
        return True
    return module == "illusion" or any(
        module == m or module.startswith(m + ".") for m in CLI_MAY_IMPORT
    )


def test_the_cli_imports_the_standard_library_only_at_module_level():
    files = sorted((SRC / "cli").glob("*.py"))
    assert {f.stem for f in files} >= {"__init__", "app", "run", "check", "reproduce", "report"}
    offences = [
        f"{path.relative_to(SRC)}:{line}: {module}"
        for path in files
        for line, module in _module_level_imports(path)
        if not _allowed(module)
    ]
    assert not offences, "module-level imports beyond the standard library:\n" + "\n".join(offences)


def test_the_rule_sees_a_heavy_import(tmp_path):
    """The reader above does see a module-level matplotlib import (and not a lazy one)."""
    sample = tmp_path / "sample.py"
    sample.write_text(
        "import argparse\nfrom matplotlib.figure import Figure\n"
        "def f():\n    import tqdm\n"
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import numpy\n"
    )
    seen = _module_level_imports(sample)
    assert seen == [(1, "argparse"), (2, "matplotlib.figure"), (5, "typing")]
    assert [m for _, m in seen if not _allowed(m)] == ["matplotlib.figure"]


def test_viz_never_imports_the_cli():
    files = sorted((SRC / "viz").glob("*.py"))
    assert {f.stem for f in files} >= {"plots", "animate", "report"}
    offences = [
        f"{path.relative_to(SRC)}:{line}: {module}"
        for path in files
        for line, module in _all_imports(path)
        if module == "illusion.cli" or module.startswith("illusion.cli.")
    ]
    assert not offences, "viz imports the CLI:\n" + "\n".join(offences)


def _loaded_after(argv: list[str], watched: tuple[str, ...]) -> tuple[int, dict[str, bool]]:
    code = (
        "import json, sys\nfrom illusion.cli import main\n"
        f"code = main({argv!r})\n"
        f"print(json.dumps([code, {{m: m in sys.modules for m in {list(watched)!r}}}]))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False
    )
    code, loaded = json.loads(done.stdout.splitlines()[-1])
    return code, loaded


def test_illusion_check_loads_no_figures_progress_bars_nor_sweeps():
    watched = ("matplotlib", "tqdm", "illusion.sweeps.command", "illusion.viz.plots")
    code, loaded = _loaded_after(["check", str(ROOT / "scenarios" / "paper-lqr.toml")], watched)
    assert code == 0
    assert loaded == dict.fromkeys(watched, False)


def test_the_bare_help_still_lists_the_plugin_commands(capsys):
    assert main([]) == 0
    commands = capsys.readouterr().out.split("commands:")[1].split("examples:")[0]
    # A command's line is indented 4 spaces; a wrapped help line more.
    listed = [line.split()[0] for line in commands.splitlines() if line[:5].count(" ") == 4]
    assert listed == [
        "run",
        "check",
        "reproduce",
        "plot",
        "report",
        "roc",
        "reach",
        "scenarios",
        "summary",
        "sweep",
    ]


@pytest.mark.parametrize(
    ("call", "option", "message"),
    [
        (lambda: check_output_folder("afile"), "--out afile", "is not a folder"),
        (
            lambda: check_output_folder(""),
            "--out",
            "is empty; name a folder (--out . for the current one)",
        ),
        (lambda: check_output_file("."), "--out .", "is a folder, not a file"),
        (lambda: parse_formats("gif"), "--formats", 'expected some of png, svg, pdf, got "gif"'),
    ],
    ids=["folder is a file", "folder empty", "file is a folder", "formats"],
)
def test_flag_errors_are_usage_errors(tmp_path, monkeypatch, call, option, message):
    monkeypatch.chdir(tmp_path)
    Path("afile").write_text("")
    with pytest.raises(UsageError) as caught:
        call()
    assert not isinstance(caught.value, ScenarioError)
    assert (caught.value.option, caught.value.message) == (option, message)
    assert caught.value.line() == f"{option}: {message}"


def test_another_commands_file_is_a_usage_error(tmp_path):
    (tmp_path / "summary.json").write_text("{}")  # a reproduce folder
    (tmp_path / "sensor-model.png").write_bytes(b"")
    with pytest.raises(UsageError) as caught:
        refuse_foreign(tmp_path, ["sensor-model.png"], ("plot",))
    assert caught.value.line() == (
        f"{tmp_path}: would overwrite sensor-model.png, written by `illusion reproduce`; "
        "choose another --out, or add --force"
    )
    refuse_foreign(tmp_path, ["sensor-model.png"], ("reproduce",))  # its own: no error


def test_an_argument_argparse_refuses_is_a_usage_error():
    with pytest.raises(UsageError) as caught:
        Parser(prog="illusion demo").parse_args(["--bogus"])
    assert str(caught.value) == (
        "illusion demo: unrecognized arguments: --bogus (see `illusion demo --help`)"
    )


def test_the_boundary_maps_a_usage_error_to_exit_2_and_one_line(tmp_path, monkeypatch, capsys):
    import illusion.cli.check as check

    def refused(args) -> int:
        raise UsageError("cannot be used with --quiet", option="--animate")

    monkeypatch.setattr(check, "cmd_check", refused)
    assert main(["check", "paper-lqr"]) == 2
    assert capsys.readouterr().err == "error: --animate: cannot be used with --quiet\n"
