"""The scenarios and sweeps shipped with the package: list them, read one, copy one to edit.

The package's ``scenarios/`` folder holds the shipped scenario files (``paper-lqr.toml``) and
its ``scenarios/sweeps/`` folder the shipped sweep files (``sweeps/sight.toml``); both are the
package data of the wheel. They are read afresh on every call, so a file added to either
folder is listed without a change of code::

    from illusion.config.shipped import copy_shipped, find_shipped, shipped_files

    for item in shipped_files():
        print(item.name, item.kind, item.description)
    find_shipped("paper-lqr").path.read_text()         # the file as shipped
    copy_shipped("sight", "my-study/")                  # my-study/sight.toml, to edit

A shipped file's name is its stem (``paper-lqr``, ``sight``); a sweep whose stem is also a
scenario's is named ``sweeps/STEM``. :func:`find_shipped` also takes ``NAME.toml`` and
``sweeps/NAME``. Its description is the first sentence of the file's leading comment
(:func:`describe`).

A sweep names its base scenario relative to its own file (``scenario = "../noise-sight.toml"``)
or by a shipped scenario's name. A copy of a shipped sweep (:func:`copy_text`) names it
``scenario = "noise-sight.toml"`` instead: the sweep loader
(:func:`illusion.sweeps.spec.load_sweep`) takes a file of that name beside the copy when there
is one (a copy of the scenario made beside it, to edit too) and the shipped scenario otherwise,
so the copy runs from any folder.
"""

from __future__ import annotations

import difflib
import re
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Literal

from illusion.errors import InputError, UsageError, quote

#: The kinds of shipped file: a scenario (``illusion run``) or a sweep (``illusion sweep``).
Kind = Literal["scenario", "sweep"]
#: The sweeps' folder, inside the shipped scenarios' folder.
SWEEPS = "sweeps"
#: Words before a full stop that do not end a sentence (``Sec. Numerical Results``).
_ABBREVIATIONS = frozenset({"e.g", "i.e", "cf", "eq", "eqs", "sec", "fig", "figs", "vs", "no"})
#: The top-level ``scenario = "..."`` line of a sweep file: key, string, the rest of the line.
_BASE_LINE = re.compile(
    r"""^(?P<key>[ \t]*scenario[ \t]*=[ \t]*)"""
    r"""(?P<value>"(?:[^"\\\n]|\\.)*"|'[^'\n]*')(?P<rest>[^\n]*)$""",
    re.MULTILINE,
)
#: The first table header of a TOML file: where its top-level keys end.
_TABLE = re.compile(r"^[ \t]*\[", re.MULTILINE)


@dataclass(frozen=True)
class ShippedFile:
    """One shipped scenario or sweep file.

    Attributes
    ----------
    name : str
        What ``illusion scenarios show NAME`` takes: the file's stem (``paper-lqr``), or
        ``sweeps/STEM`` for a sweep whose stem a scenario has too.
    kind : {"scenario", "sweep"}
        ``"sweep"`` for the files of the ``sweeps/`` folder.
    path : pathlib.Path
        The file as installed.
    description : str
        One line: the first sentence of the file's leading comment (:func:`describe`).
    """

    name: str
    kind: Kind
    path: Path
    description: str

    @property
    def file_name(self) -> str:
        """The file's name (``paper-lqr.toml``): what a copy is called by default."""
        return self.path.name

    def read_bytes(self) -> bytes:
        """The file's bytes, as shipped."""
        return self.path.read_bytes()


def shipped_folder() -> Path:
    """The folder of the shipped scenarios (the sweeps are in its ``sweeps/``)."""
    return Path(str(resources.files("illusion") / "scenarios"))


def _toml_files(folder: Path) -> list[Path]:
    """The ``*.toml`` files of ``folder``, by stem (hidden ones, an editor's, left out)."""
    if not folder.is_dir():
        return []
    return sorted(
        (p for p in folder.iterdir() if p.suffix == ".toml" and not p.name.startswith(".")),
        key=lambda p: p.stem,
    )


def shipped_files(kind: Kind | None = None) -> tuple[ShippedFile, ...]:
    """The shipped files (of ``kind``, or all): the scenarios by name, then the sweeps by name.

    Read from the folders on every call (:func:`shipped_folder`), never from a list kept in
    the code.

    Raises
    ------
    InputError
        At ``kind``: neither ``"scenario"``, ``"sweep"`` nor None.
    """
    if kind not in (None, "scenario", "sweep"):
        raise InputError("kind", f'expected "scenario", "sweep" or None, got {kind!r}')
    folder = shipped_folder()
    scenarios = _toml_files(folder)
    stems = {p.stem for p in scenarios}
    found = [ShippedFile(p.stem, "scenario", p, describe(_text(p))) for p in scenarios]
    for p in _toml_files(folder / SWEEPS):
        name = f"{SWEEPS}/{p.stem}" if p.stem in stems else p.stem
        found.append(ShippedFile(name, "sweep", p, describe(_text(p), kind="sweep")))
    return tuple(item for item in found if kind is None or item.kind == kind)


def _text(path: Path) -> str:
    return path.read_bytes().decode("utf-8", errors="replace")


def _aliases(item: ShippedFile) -> Iterator[str]:
    """The names :func:`find_shipped` takes for ``item``."""
    yield item.name
    yield item.file_name if item.kind == "scenario" else f"{SWEEPS}/{item.file_name}"
    if item.kind == "sweep":
        yield f"{SWEEPS}/{item.path.stem}"
        if item.name == item.path.stem:
            yield item.file_name


def find_shipped(name: str) -> ShippedFile:
    """The shipped file ``name`` names: ``paper-lqr``, ``paper-lqr.toml``, ``sight``,
    ``sweeps/sight`` or ``sweeps/sight.toml``.

    Raises
    ------
    InputError
        At ``name``: no shipped file has that name; the message names the closest names, or
        every name when none is close.
    """
    if not isinstance(name, str):
        raise InputError("name", f"expected a shipped file's name (a string), got {name!r}")
    items = shipped_files()
    for item in items:
        if name in _aliases(item):
            return item
    close = closest_names(name, items)
    if close:
        hint = "did you mean " + " or ".join(close) + "?"
    else:
        hint = "shipped: " + ", ".join(item.name for item in items)
    raise InputError("name", f"no shipped scenario or sweep {quote(name)}; {hint}")


def closest_names(name: str, items: tuple[ShippedFile, ...] | None = None) -> list[str]:
    """The (at most 3) shipped names closest to ``name`` (:func:`difflib.get_close_matches`,
    ratio at least 0.6, ``sweeps/`` and ``.toml`` left out), closest first; empty when none
    is that close."""
    names = {}
    for item in shipped_files() if items is None else items:
        names.setdefault(_bare(item.name), item.name)
    close = difflib.get_close_matches(_bare(name), list(names), n=3, cutoff=0.6)
    return [names[c] for c in close]


def _bare(name: str) -> str:
    """``name`` without ``sweeps/`` and ``.toml``: what :func:`closest_names` compares."""
    return name.removeprefix(f"{SWEEPS}/").removesuffix(".toml")


# ---------------------------------------------------------------------------------------------
# Descriptions


def leading_comment(text: str) -> str:
    """The first paragraph of the comment that opens ``text``, its lines joined by spaces.

    The comment is the file's first lines that start with ``#``; its first paragraph ends at
    a line that is ``#`` alone, or where the comment ends. Empty when the file does not open
    with a comment.
    """
    words: list[str] = []
    for line in text.splitlines():
        stripped = line.strip()
        if not stripped.startswith("#"):
            break
        body = stripped.lstrip("#").strip()
        if not body:
            if words:
                break
            continue
        words.append(body)
    return " ".join(" ".join(words).split())


def first_sentence(paragraph: str) -> str:
    """``paragraph`` up to its first full stop, question or exclamation mark that ends a
    sentence: followed by a space or the end, outside brackets, and not after an abbreviation
    (``Sec.``, ``e.g.``)."""
    depth = 0
    for i, ch in enumerate(paragraph):
        if ch in "([{":
            depth += 1
        elif ch in ")]}":
            depth = max(depth - 1, 0)
        elif ch in ".?!" and depth == 0 and (i + 1 == len(paragraph) or paragraph[i + 1] == " "):
            word = paragraph[:i].rsplit(" ", 1)[-1].lstrip("([{\"'").lower()
            if ch == "." and word in _ABBREVIATIONS:
                continue
            return paragraph[: i + 1]
    return paragraph


def describe(text: str, kind: Kind = "scenario") -> str:
    """One line that says what a shipped file is: the first sentence of its leading comment
    (:func:`leading_comment`, :func:`first_sentence`).

    A file without one is described from its tables: ``receiver MODEL, producer POLICY`` (as
    far as the file sets them) for a scenario, ``varies FIELDS of BASE`` for a sweep; a file
    that is not valid TOML says so.
    """
    sentence = first_sentence(leading_comment(text))
    if sentence:
        return sentence
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        return f"(no description; not valid TOML: {exc})"
    if kind == "sweep":
        fields = [
            str(key)
            for table in ("grid", "random")
            if isinstance(data.get(table), dict)
            for key in data[table]
            if key != "n"
        ]
        return f"varies {', '.join(fields) or 'nothing'} of {data.get('scenario', '?')}"
    said = [
        f"{section} {data[section][key]}"
        for section, key in (("receiver", "model"), ("producer", "policy"))
        if isinstance(data.get(section), dict) and key in data[section]
    ]
    return ", ".join(said) or "(no opening comment)"


# ---------------------------------------------------------------------------------------------
# Copies


def sweep_base(item: ShippedFile) -> ShippedFile | None:
    """The shipped scenario the shipped sweep ``item`` is a sweep of, or None (a scenario, or
    a base the package does not ship).

    Its ``scenario = "..."`` is a file relative to the sweep's folder (``../noise-sight.toml``)
    or a shipped scenario's name (``noise-sight``, ``noise-sight.toml``), as the sweep loader
    reads it.
    """
    if item.kind != "sweep":
        return None
    try:
        value = tomllib.loads(_text(item.path)).get("scenario")
    except tomllib.TOMLDecodeError:
        return None
    if not isinstance(value, str):
        return None
    scenarios = {s.path.resolve(): s for s in shipped_files("scenario")}
    beside = item.path.parent / value
    if beside.is_file():
        return scenarios.get(beside.resolve())
    if len(Path(value).parts) == 1:
        stem = value.removesuffix(".toml")
        return next((s for s in scenarios.values() if s.name == stem), None)
    return None


def copy_text(item: ShippedFile) -> bytes:
    """What a copy of ``item`` holds: the file as shipped, except that a sweep's
    ``scenario = "..."`` names its shipped base as ``"BASE.toml"``.

    The sweep loader then takes a ``BASE.toml`` beside the copy when there is one, else the
    shipped scenario (module docstring). A comment on that line is kept; a line without one
    gains one that says so.

    Raises
    ------
    InputError
        At ``scenario``: a shipped sweep whose base the package does not ship, or whose
        ``scenario`` line cannot be rewritten (a bug of the shipped file, said rather than
        written).
    """
    data = item.read_bytes()
    if item.kind != "sweep":
        return data
    base = sweep_base(item)
    if base is None:
        raise InputError("scenario", "its base scenario is not a shipped one", str(item.path))
    text = data.decode("utf-8")
    top = _TABLE.search(text)
    match = _BASE_LINE.search(text, 0, top.start() if top else len(text))
    if match is None:
        raise InputError("scenario", "no top-level scenario = line to rewrite", str(item.path))
    rest = match["rest"]
    if not rest.strip():
        rest = f"  # a {base.file_name} beside this file, else the shipped {base.name}"
    copied = text[: match.start()] + match["key"] + quote(base.file_name) + rest
    copied += text[match.end() :]
    expected = tomllib.loads(text) | {"scenario": base.file_name}
    if tomllib.loads(copied) != expected:
        raise InputError("scenario", "the scenario line could not be rewritten", str(item.path))
    return copied.encode("utf-8")


def copy_target(item: ShippedFile, dest: str | Path | None) -> Path:
    """Where a copy of ``item`` goes for ``dest``.

    ``None`` is the current folder; an existing folder, a path ending in ``/`` and a new path
    whose name does not end in ``.toml`` are folders (made when missing) that receive
    ``item.file_name``; anything else is the file itself.

    Raises
    ------
    UsageError
        ``DEST: is empty``.
    """
    if dest is None:
        return Path(item.file_name)
    if isinstance(dest, str) and not dest.strip():
        raise UsageError("is empty; name a file or a folder (. for the current one)", "DEST")
    text = str(dest)
    path = Path(dest)
    if path.is_dir() or text.endswith(("/", "\\")):
        return path / item.file_name
    if path.exists() or path.suffix == ".toml":
        return path
    return path / item.file_name


def copy_shipped(
    name: str, dest: str | Path | None = None, *, force: bool = False, with_base: bool = False
) -> tuple[Path, ...]:
    """Write an editable copy of the shipped file ``name`` to ``dest`` (:func:`copy_target`);
    returns the files written.

    A sweep's copy names its base scenario so that it is found from any folder
    (:func:`copy_text`); with ``with_base`` the base scenario is copied beside it too, to be
    edited with it. Every file is checked before any is written; each is written whole or
    not at all (:func:`illusion.io.atomic_open`).

    Raises
    ------
    InputError
        At ``name``: no shipped file has that name (:func:`find_shipped`).
    UsageError
        ``PATH: exists`` without ``force``, a target that is a folder or cannot be written.
    """
    from illusion.io import atomic_open, check_output_file

    item = find_shipped(name)
    target = copy_target(item, dest)
    copies = [(target, copy_text(item))]
    if with_base:
        base = sweep_base(item)
        if base is None:
            raise UsageError(f"{item.name} is a scenario; it has no base", "--with-base")
        beside = target.parent / base.file_name
        if beside.absolute() == target.absolute():
            raise UsageError(
                f"{target}: is the base scenario's file name; name the sweep's copy otherwise"
            )
        copies.append((beside, base.read_bytes()))
    for path, _ in copies:
        check_output_file(path, "DEST")
        if path.exists() and not force:
            raise UsageError(f"{path}: exists; pass --force to overwrite it")
    for path, content in copies:
        with atomic_open(path, "wb") as handle:
            handle.write(content)
    return tuple(path for path, _ in copies)
