"""Which command writes which file, so that no command overwrites another's files silently.

* ``illusion run --out DIR`` owns ``run.json`` and ``trajectory.{csv,png,gif,mp4}``.
* ``illusion plot RUN`` and ``illusion report RUN`` write names derived from the run file:
  for ``DIR/run.json`` the plain names (``scene.png``, ``report.html``, ...), for any other run
  file its stem as a prefix (``paper-lqr.run.json`` -> ``paper-lqr.scene.png``,
  ``paper-lqr.report.html``), so a run inside a reproduce folder never hits reproduce's
  ``sensor-model.png`` or ``report.html``.
* ``illusion reproduce --out DIR`` owns ``summary.json``, ``report.html``, ``sensor-model.*``
  and, per example NAME, ``NAME.run.json``, ``NAME.*`` and ``NAME-scene.*``.
* ``illusion reach --out DIR`` owns ``reach.{json,png,svg}``; ``illusion roc --out DIR``
  ``roc.{json,png,svg}`` (beside the sweep's own files). Each command's files are one set
  (:class:`illusion.io.FileSet`), its ``.json`` the marker.

Where a command would still replace a file another command wrote in the same folder (e.g.
``plot DIR/run.json`` in a reproduce folder, whose ``sensor-model.png`` is reproduce's), it
stops with exit 2 before writing anything, unless ``--force`` is given.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from illusion.errors import UsageError

FIGURE_FORMATS = ("png", "svg", "pdf")
#: The files of ``illusion run``; ``run.json`` marks a complete set.
RUN_FILES = ("run.json", "trajectory.csv", "trajectory.png", "trajectory.gif", "trajectory.mp4")
#: The files of ``illusion reach``; ``reach.json`` marks a complete set.
REACH_FILES = ("reach.json", "reach.png", "reach.svg")
#: The figures of ``illusion plot``, by file stem.
PLOT_STEMS = ("trajectory", "scene", "signals", "sensor-model")
ANIMATION_FILES = ("trajectory.gif", "trajectory.mp4")


def run_prefix(run_file: str | Path) -> str:
    """The prefix of the files derived from a run file: ``""`` for ``run.json``, else its stem.

    ``paper-lqr.run.json`` -> ``"paper-lqr."``, ``lqr.json`` -> ``"lqr."``.
    """
    name = Path(run_file).name
    if name == "run.json":
        return ""
    for suffix in (".run.json", ".json"):
        if name.endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)] + "."
    return name + "."


def plot_files(prefix: str, formats: Iterable[str] = FIGURE_FORMATS) -> list[str]:
    """The figure files ``illusion plot`` writes for a run of ``prefix``."""
    return [f"{prefix}{stem}.{fmt}" for stem in PLOT_STEMS for fmt in formats]


def animation_files(prefix: str) -> list[str]:
    return [f"{prefix}{name}" for name in ANIMATION_FILES]


def report_file(prefix: str) -> str:
    return f"{prefix}report.html"


def reproduce_files(names: Iterable[str]) -> list[str]:
    """Every file ``illusion reproduce`` writes for the examples ``names``."""
    files = ["summary.json", "report.html"]
    files += [f"sensor-model.{fmt}" for fmt in FIGURE_FORMATS]
    for name in names:
        files.append(f"{name}.run.json")
        files += [f"{name}.{fmt}" for fmt in FIGURE_FORMATS]
        files += [f"{name}-scene.{fmt}" for fmt in FIGURE_FORMATS]
    return files


def owners(folder: str | Path) -> dict[str, str]:
    """``{file name: command}`` for the files of ``folder`` that a command's set claims.

    A folder holding ``summary.json`` is a reproduce folder; one holding ``run.json`` a run
    folder, whose ``plot`` and ``report`` files have the plain names.
    """
    from illusion.reproduce import PAPER

    folder = Path(folder)
    claimed: dict[str, str] = {}
    if (folder / "run.json").is_file():
        claimed.update(dict.fromkeys(RUN_FILES, "run"))
        claimed.update(dict.fromkeys(plot_files(""), "plot"))
        claimed["report.html"] = "report"
    if (folder / "summary.json").is_file():
        claimed.update(dict.fromkeys(reproduce_files(PAPER), "reproduce"))
    return claimed


def refuse_foreign(
    folder: str | Path, names: Iterable[str], allowed: Iterable[str], *, force: bool = False
) -> None:
    """Stop (exit 2) if writing ``names`` into ``folder`` would replace another command's files.

    ``allowed`` are the commands whose files these may replace (e.g. ``plot`` re-renders
    ``run``'s ``trajectory.png``). With ``force``, nothing is checked.

    Raises
    ------
    UsageError
        ``FOLDER: would overwrite NAME, written by `illusion COMMAND`; ...``: the first such
        file, its command, and ``--force``.
    """
    if force:
        return
    folder = Path(folder)
    claimed = owners(folder)
    allowed = set(allowed)
    for name in names:
        owner = claimed.get(name)
        if owner is not None and owner not in allowed and (folder / name).exists():
            raise UsageError(
                f"{folder}: would overwrite {name}, written by `illusion {owner}`; "
                "choose another --out, or add --force"
            )
