"""``illusion scenarios``: the list is the files on disk, ``show`` is byte for byte, ``copy``
writes files that ``illusion check`` and ``illusion sweep`` accept from another folder, and
every refusal is exit 2 with one line.

The expected names, kinds, bytes and base scenarios are recomputed here from the folders with
:mod:`pathlib` and :mod:`tomllib`, not read from :mod:`illusion.config.shipped`.
"""

from __future__ import annotations

import csv
import dataclasses
import fnmatch
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from illusion.cli import main
from illusion.config import shipped
from illusion.config.shipped import (
    ShippedFile,
    copy_shipped,
    copy_target,
    describe,
    find_shipped,
    first_sentence,
    leading_comment,
    shipped_files,
)
from illusion.errors import InputError, UsageError

from .conftest import ROOT, SCENARIOS

SWEEPS = SCENARIOS / "sweeps"


def _on_disk() -> list[tuple[str, str, Path]]:
    """``(name, kind, path)`` of every shipped file, counted here: scenarios then sweeps, by
    stem; a sweep whose stem a scenario has is ``sweeps/STEM``."""
    scenarios = sorted(SCENARIOS.glob("*.toml"), key=lambda p: p.stem)
    sweeps = sorted(SWEEPS.glob("*.toml"), key=lambda p: p.stem)
    stems = {p.stem for p in scenarios}
    return [(p.stem, "scenario", p) for p in scenarios] + [
        (f"sweeps/{p.stem}" if p.stem in stems else p.stem, "sweep", p) for p in sweeps
    ]


def _base_of(sweep: Path) -> Path:
    """The shipped scenario file a shipped sweep names (relative to its folder, or a name)."""
    value = tomllib.loads(sweep.read_text(encoding="utf-8"))["scenario"]
    beside = sweep.parent / value
    if beside.is_file():
        return beside.resolve()
    return (SCENARIOS / f"{value.removesuffix('.toml')}.toml").resolve()


def _one_error_line(capsys) -> str:
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("error: ")
    return lines[0]


# ---------------------------------------------------------------------------------------------
# The list


def test_the_list_is_the_files_on_disk(capsys):
    expected = _on_disk()
    assert len(expected) >= 12  # 9 scenarios and 3 sweeps at the time of writing, or more
    assert main(["scenarios"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(expected)
    assert [tuple(line.split()[:2]) for line in lines] == [(n, k) for n, k, _ in expected]
    # NAME and KIND in aligned columns, the description from the same column on every line.
    column = max(len(n) for n, _, _ in expected) + 2 + len("scenario") + 2
    for line, (name, kind, _) in zip(lines, expected, strict=True):
        assert line[:column] == f"{name:<{column - 12}}  {kind:<8}  "
        assert line[column] != " "
    assert main(["scenarios", "list"]) == 0
    assert capsys.readouterr().out.splitlines() == lines


def test_the_api_lists_the_same_files():
    items = shipped_files()
    assert [(i.name, i.kind, i.path.resolve()) for i in items] == [
        (n, k, p.resolve()) for n, k, p in _on_disk()
    ]
    assert [i.name for i in shipped_files("sweep")] == [n for n, k, _ in _on_disk() if k == "sweep"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        items[0].name = "other"  # type: ignore[misc]
    with pytest.raises(InputError, match="kind"):
        shipped_files("scenarios")  # type: ignore[arg-type]


def test_each_description_is_the_first_sentence_of_the_leading_comment():
    for item in shipped_files():
        lines = item.path.read_text(encoding="utf-8").splitlines()
        comment = []
        for line in lines:
            if not line.startswith("#") or line.strip() == "#":
                break
            comment.append(line[1:].strip())
        joined = " ".join(" ".join(comment).split())
        assert "\n" not in item.description
        if not joined:  # no opening comment: said from its tables
            assert item.description.startswith(("varies ", "receiver ", "producer ", "(no "))
            continue
        assert joined.startswith(item.description), item.name
        assert item.description == joined or item.description[-1] in ".?!", item.name


def test_descriptions_by_hand():
    text = (
        '# The paper\'s first example (Sec. Numerical Results, "A simple receiver"; Fig. 2):\n'
        "# simple receiver, LQR producer. The paper reports 31 stages.\n"
        'name = "x"\n'
    )
    assert describe(text) == (
        'The paper\'s first example (Sec. Numerical Results, "A simple receiver"; Fig. 2): '
        "simple receiver, LQR producer."
    )
    assert describe("# How well does it do? Over sigma.\n") == "How well does it do?"
    assert describe("# Gate of eq. (3), e.g. a box. Then more.\n") == "Gate of eq. (3), e.g. a box."
    assert describe("# 0.5 dB of noise, the rest\n#\n# usage: illusion run\n") == (
        "0.5 dB of noise, the rest"
    )
    # A comment after a key is not the file's leading comment.
    assert describe('name = "x"\n# late\n[receiver]\nmodel = "advanced"\n') == ("receiver advanced")
    assert describe('[producer]\npolicy = "lqr"\n') == "producer lqr"
    assert describe('[receiver]\nmodel = "kalman"\n[producer]\npolicy = "stealth"\n') == (
        "receiver kalman, producer stealth"
    )
    assert describe('name = "x"\n') == "(no opening comment)"
    assert describe(
        'scenario = "a.toml"\n[grid]\n"receiver.gain" = [1]\n[random]\nn = 2\n"x.y" = {}\n',
        kind="sweep",
    ) == ("varies receiver.gain, x.y of a.toml")
    assert describe("[unclosed\n").startswith("(no description; not valid TOML: ")


#: Plain words: no sentence mark, no bracket, and no letters that spell an abbreviation
#: (``cf``, ``eq``, ``no``, ``vs``) before a full stop.
plain_sentence = st.text(alphabet="abdhjkmtu ,:;-", min_size=1, max_size=40).filter(str.strip)


@given(st.lists(plain_sentence, min_size=1, max_size=4), st.integers(10, 60))
def test_the_first_sentence_of_any_comment(sentences, width):
    """Sentences of plain words wrapped at any width: the description is the first one."""
    import textwrap

    paragraph = " ".join(f"{s.strip()}." for s in sentences)
    lines = textwrap.wrap(paragraph, width, break_long_words=False, break_on_hyphens=False)
    text = "".join(f"# {line}\n" for line in lines) + "#\n# more\nname = 1\n"
    got = describe(text)
    assert got == " ".join(sentences[0].split()) + "."
    assert leading_comment(text) == " ".join(paragraph.split())
    assert first_sentence(got) == got


# ---------------------------------------------------------------------------------------------
# Show


def test_show_prints_every_file_byte_for_byte(capsysbinary):
    for name, _, path in _on_disk():
        assert main(["scenarios", "show", name]) == 0
        captured = capsysbinary.readouterr()
        assert captured.out == path.read_bytes(), name
        assert captured.err == b""


def test_show_through_a_real_process_is_byte_for_byte(tmp_path):
    path = SWEEPS / "sight.toml"
    done = subprocess.run(
        [sys.executable, "-m", "illusion.cli", "scenarios", "show", "sweeps/sight.toml"],
        capture_output=True,
        cwd=tmp_path,
        timeout=60,
        check=False,
    )
    assert (done.returncode, done.stderr) == (0, b"")
    assert done.stdout == path.read_bytes()


def test_every_alias_names_the_same_file():
    assert find_shipped("paper-lqr") == find_shipped("paper-lqr.toml")
    sight = find_shipped("sight")
    assert sight.kind == "sweep"
    assert sight == find_shipped("sweeps/sight") == find_shipped("sweeps/sight.toml")
    assert sight == find_shipped("sight.toml")
    assert sight.path.resolve() == (SWEEPS / "sight.toml").resolve()


# ---------------------------------------------------------------------------------------------
# Copy


def test_a_scenario_copy_is_the_file_and_check_accepts_it_from_another_folder(
    tmp_path, monkeypatch, capsys
):
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path)
    for name, kind, path in _on_disk():
        if kind != "scenario":
            continue
        assert main(["scenarios", "copy", name, "copies"]) == 0
        out = capsys.readouterr().out.splitlines()
        assert out == [
            f"wrote copies/{path.name} (scenario {name})",
            f"edit it, then: illusion run copies/{path.name} --out out/{name}",
        ]
        assert (tmp_path / "copies" / path.name).read_bytes() == path.read_bytes()
    monkeypatch.chdir(tmp_path / "elsewhere")
    for _, kind, path in _on_disk():
        if kind == "scenario":
            assert main(["check", f"../copies/{path.name}"]) == 0
            assert capsys.readouterr().out.startswith(f"../copies/{path.name}: ok (")


def test_a_sweep_copy_names_its_base_so_that_it_loads_from_any_folder(tmp_path, monkeypatch):
    from illusion.sweeps.spec import load_sweep

    (tmp_path / "elsewhere").mkdir()
    for name, kind, path in _on_disk():
        if kind != "sweep":
            continue
        base = _base_of(path)
        assert base.parent == SCENARIOS.resolve()  # every shipped sweep's base is shipped
        (copy,) = copy_shipped(name, tmp_path / "copies")
        shipped_lines = path.read_text(encoding="utf-8").splitlines()
        copied_lines = copy.read_text(encoding="utf-8").splitlines()
        changed = [(a, b) for a, b in zip(shipped_lines, copied_lines, strict=True) if a != b]
        assert len(changed) == 1 and changed[0][0].startswith("scenario")
        shipped_data = tomllib.loads(path.read_text(encoding="utf-8"))
        copied_data = tomllib.loads(copy.read_text(encoding="utf-8"))
        assert copied_data == shipped_data | {"scenario": base.name}
        monkeypatch.chdir(tmp_path / "elsewhere")
        original, copied = load_sweep(path), load_sweep(Path("..") / "copies" / copy.name)
        assert len(copied) == len(original)
        for case in {0, len(original) - 1}:
            assert copied.scenario_dict(case) == original.scenario_dict(case)


def _fewer_cases(path: Path) -> None:
    """The start-map sweep with 2 random draws instead of 10,000: an edit a user makes."""
    text = path.read_text(encoding="utf-8")
    assert "\nn = 10000\n" in text
    path.write_text(text.replace("\nn = 10000\n", "\nn = 2\n"), encoding="utf-8")


def _rows(folder: Path) -> list[dict[str, str]]:
    with open(folder / "results.csv", newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def test_illusion_sweep_runs_a_copy_from_another_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["scenarios", "copy", "start-map", "study/"]) == 0
    assert capsys.readouterr().out.splitlines()[0] == (
        "wrote study/start-map.toml (sweep start-map; its base scenario: paper-lqr.toml "
        "beside it if there is one, else the shipped paper-lqr)"
    )
    _fewer_cases(tmp_path / "study" / "start-map.toml")
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    argv = ["sweep", "../study/start-map.toml", "--out", "o", "--no-plots", "--quiet"]
    assert main([*argv, "--workers", "1"]) == 0
    rows = _rows(Path("o"))
    assert [r["case"] for r in rows] == ["0", "1"]
    assert json.loads(Path("o/sweep.json").read_text())["scenario_file"] == "paper-lqr"


def test_with_base_the_copied_scenario_beside_it_is_the_one_swept(tmp_path, monkeypatch, capsys):
    from illusion.sweeps.spec import load_sweep

    monkeypatch.chdir(tmp_path)
    assert main(["scenarios", "copy", "start-map", "study", "--with-base"]) == 0
    assert capsys.readouterr().out.splitlines()[:2] == [
        "wrote study/start-map.toml (sweep start-map; its base scenario: paper-lqr.toml beside it)",
        "wrote study/paper-lqr.toml (scenario paper-lqr)",
    ]
    base = tmp_path / "study" / "paper-lqr.toml"
    assert base.read_bytes() == (SCENARIOS / "paper-lqr.toml").read_bytes()
    text = base.read_text(encoding="utf-8")
    assert "\ngain = 0.3\n" in text
    base.write_text(text.replace("\ngain = 0.3\n", "\ngain = 0.25\n"), encoding="utf-8")
    _fewer_cases(tmp_path / "study" / "start-map.toml")
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    sweep = load_sweep("../study/start-map.toml")
    assert sweep.scenario_dict(0)["receiver"]["gain"] == 0.25
    argv = ["sweep", "../study/start-map.toml", "--out", "o", "--no-plots", "--quiet"]
    assert main([*argv, "--workers", "1"]) == 0
    assert len(_rows(Path("o"))) == 2
    recorded = json.loads(Path("o/sweep.json").read_text())["scenario_file"]
    assert Path(recorded).resolve() == base.resolve()


def test_force_overwrites_and_only_force(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    mine = Path("paper-lqr.toml")
    mine.write_text("# my edits\n", encoding="utf-8")
    assert main(["scenarios", "copy", "paper-lqr"]) == 2
    assert _one_error_line(capsys) == (
        "error: paper-lqr.toml: exists; pass --force to overwrite it"
    )
    assert mine.read_text(encoding="utf-8") == "# my edits\n"
    assert main(["scenarios", "copy", "paper-lqr", "--force"]) == 0
    assert mine.read_bytes() == (SCENARIOS / "paper-lqr.toml").read_bytes()


def test_nothing_is_written_when_one_of_the_files_exists(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    Path("noise-sight.toml").write_text("# mine\n", encoding="utf-8")
    assert main(["scenarios", "copy", "sight", ".", "--with-base"]) == 2
    assert _one_error_line(capsys) == (
        "error: noise-sight.toml: exists; pass --force to overwrite it"
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["noise-sight.toml"]


def test_where_a_copy_goes(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    item = find_shipped("paper-lqr")
    Path("folder").mkdir()
    Path("plain").write_text("x", encoding="utf-8")
    cases = {
        None: "paper-lqr.toml",
        "folder": "folder/paper-lqr.toml",
        "new": "new/paper-lqr.toml",
        "new/": "new/paper-lqr.toml",
        "mine.toml": "mine.toml",
        "deep/mine.toml": "deep/mine.toml",
        "plain": "plain",
    }
    for dest, expected in cases.items():
        assert copy_target(item, dest) == Path(expected), dest
    (written,) = copy_shipped("paper-lqr", "deep/er/mine.toml")
    assert written == Path("deep/er/mine.toml")
    assert written.read_bytes() == (SCENARIOS / "paper-lqr.toml").read_bytes()


# ---------------------------------------------------------------------------------------------
# Refusals: exit 2, one line


def _all_names() -> str:
    return ", ".join(n for n, _, _ in _on_disk())


REFUSALS = [
    (
        ["scenarios", "show", "zzz"],
        None,
        lambda: f'error: no shipped scenario or sweep "zzz"; shipped: {_all_names()}',
    ),
    (["scenarios", "copy", "qqq-www"], None, None),  # far from every name: all listed
    (
        ["scenarios", "copy", "paper-lqr", ""],
        None,
        lambda: "error: DEST: is empty; name a file or a folder (. for the current one)",
    ),
    (
        ["scenarios", "copy", "paper-lqr", "afile/x.toml"],
        "afile",
        lambda: f"error: DEST afile/x.toml: is not in a folder ({Path.cwd()}/afile is a file)",
    ),
    (
        ["scenarios", "copy", "paper-lqr", "--with-base"],
        None,
        lambda: "error: --with-base: paper-lqr is a scenario; it has no base",
    ),
    (
        ["scenarios", "copy", "sight", "noise-sight.toml", "--with-base"],
        None,
        lambda: (
            "error: noise-sight.toml: is the base scenario's file name; name the sweep's "
            "copy otherwise"
        ),
    ),
    (
        ["scenarios", "show"],
        None,
        lambda: (
            "error: illusion scenarios show: the following arguments are required: NAME "
            "(see `illusion scenarios show --help`)"
        ),
    ),
    (["scenarios", "paper-lqr"], None, None),  # not an action: argparse's one line
]


@pytest.mark.parametrize(("argv", "a_file", "line"), REFUSALS)
def test_refusals_are_one_line_and_exit_2(argv, a_file, line, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    if a_file:
        Path(a_file).write_text("not a folder\n", encoding="utf-8")
    assert main(argv) == 2
    got = _one_error_line(capsys)
    if line is not None:
        assert got == line()
    if argv[1:3] == ["copy", "qqq-www"]:
        assert got.endswith(f"shipped: {_all_names()}")
    assert sorted(p.name for p in tmp_path.iterdir()) == ([a_file] if a_file else [])


def test_a_close_name_is_proposed(capsys):
    assert main(["scenarios", "show", "paper-lqq"]) == 2
    line = _one_error_line(capsys)
    assert line.startswith(
        'error: no shipped scenario or sweep "paper-lqq"; did you mean paper-lqr'
    )
    assert line.endswith("? (`illusion scenarios` lists them all)")
    assert main(["scenarios", "copy", "sweeps/sigth"]) == 2
    assert "did you mean sight" in _one_error_line(capsys)
    with pytest.raises(InputError, match=r"^name: no shipped scenario or sweep \"nope\""):
        find_shipped("nope")
    with pytest.raises(UsageError, match="exists"):
        copy_shipped("paper-lqr", str(SCENARIOS / "paper-lqr.toml"))


# ---------------------------------------------------------------------------------------------
# New files are listed without a change of code; the wheel ships them


def test_a_file_added_to_the_folders_is_listed(tmp_path, monkeypatch, capsys):
    folder = tmp_path / "scenarios"
    (folder / "sweeps").mkdir(parents=True)
    (folder / "tracking.toml").write_text('[producer]\npolicy = "mpc"\n', encoding="utf-8")
    (folder / "sweeps" / "tracking.toml").write_text(
        '# Tracking over gains.\nscenario = "../tracking.toml"\n', encoding="utf-8"
    )
    (folder / ".tracking.toml.swp.toml").write_text("", encoding="utf-8")
    (folder / "notes.txt").write_text("", encoding="utf-8")
    monkeypatch.setattr(shipped, "shipped_folder", lambda: folder)
    assert [(i.name, i.kind, i.description) for i in shipped_files()] == [
        ("tracking", "scenario", "producer mpc"),
        ("sweeps/tracking", "sweep", "Tracking over gains."),
    ]
    (folder / "another.toml").write_text("# Another one.\n", encoding="utf-8")
    assert main(["scenarios"]) == 0
    assert [line.split()[0] for line in capsys.readouterr().out.splitlines()] == [
        "another",
        "tracking",
        "sweeps/tracking",
    ]
    assert find_shipped("tracking").kind == "scenario"
    assert find_shipped("sweeps/tracking").kind == "sweep"
    (copy,) = copy_shipped("sweeps/tracking", tmp_path / "out")
    assert tomllib.loads(copy.read_text(encoding="utf-8"))["scenario"] == "tracking.toml"


def test_the_wheel_ships_every_file_listed():
    """pyproject's package-data globs (relative to src/illusion) match every shipped file."""
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    globs = pyproject["tool"]["setuptools"]["package-data"]["illusion"]
    package = ROOT / "src" / "illusion"
    for item in shipped_files():
        relative = item.path.relative_to(package).as_posix()
        assert any(fnmatch.fnmatch(relative, g) for g in globs), relative


def test_listing_loads_neither_numpy_nor_the_schema():
    """The command's own work (the other commands' registration aside) is the standard
    library's: the list comes from the folders, not from loading each scenario."""
    code = (
        "import argparse, sys\nfrom illusion.cli.scenarios import cmd_scenarios\n"
        "code = cmd_scenarios(argparse.Namespace(action=None))\n"
        "print(code, [m for m in ('numpy', 'pydantic', 'illusion.config.scenario') "
        "if m in sys.modules])\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False
    )
    assert done.stdout.splitlines()[-1] == "0 []"


def test_the_shipped_file_record_is_a_frozen_dataclass():
    item = ShippedFile("x", "scenario", Path("x.toml"), "X.")
    assert dataclasses.is_dataclass(item) and item.file_name == "x.toml"
