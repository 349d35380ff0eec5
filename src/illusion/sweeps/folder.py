"""A sweep's (or study's) folder read back: its definition from ``sweep.json`` and the rows of
``results.csv`` present, for ``illusion summary`` (:mod:`illusion.cli.summary`).

The folder may be finished, or partial: a sweep still appending to results.csv, or one that
was stopped. Only what is there is read (a torn last line is left out,
:func:`illusion.sweeps.summary.load_results`); nothing is written and no lock is taken, so a
running sweep is never disturbed. The sweep is rebuilt from ``sweep.json`` as it was pinned
(its base scenario as loaded then), not from the sweep file, which may have moved or changed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from illusion.errors import DamagedOutputError, UsageError
from illusion.sweeps.conditions import DEFAULT_BINS, table
from illusion.sweeps.spec import DEFAULT_GOAL_RADIUS, Field, Sweep
from illusion.sweeps.store import RESULTS, SWEEP_JSON
from illusion.sweeps.summary import Results, load_results


@dataclass(frozen=True)
class Folder:
    """A sweep folder read back: the sweep pinned in ``sweep.json``, the rows present."""

    path: Path
    sweep: Sweep
    results: Results

    @property
    def complete(self) -> bool:
        """Whether every case of the sweep has its row."""
        return len(self.results) == len(self.sweep)

    def table(self, bins: int = DEFAULT_BINS) -> list[dict[str, Any]]:
        """The per-condition table of the rows present
        (:func:`~illusion.sweeps.conditions.table`)."""
        return table(self.results, self.sweep, bins)


def _shape(value: Any) -> tuple[int, ...]:
    return tuple(np.shape(value)) if isinstance(value, list) else ()


def sweep_of_record(record: dict[str, Any], file: str) -> Sweep:
    """The :class:`~illusion.sweeps.spec.Sweep` pinned in a ``sweep.json`` document.

    Raises
    ------
    DamagedOutputError
        The document is not a sweep.json (missing keys, fields that do not give its columns).
    """
    try:
        definition = record["definition"]
        base = definition["scenario"]
        grid = tuple(
            Field(g["path"], "grid", _shape(g["values"][0]), values=tuple(g["values"]))
            for g in definition["grid"]
        )
        random = definition.get("random") or {"n": 0, "fields": []}
        draws = tuple(
            Field(r["path"], "random", _shape(r["low"]), low=r["low"], high=r["high"])
            for r in random["fields"]
        )
        radius = (base.get("run") or {}).get("goal_radius", DEFAULT_GOAL_RADIUS)
        sweep = Sweep(
            name=str(record.get("sweep") or base.get("name") or "sweep"),
            base=base,
            grid=grid,
            random=draws,
            n=int(random["n"]),
            seed=definition.get("seed"),
            goal_radius=float(radius),
            file=record.get("sweep_file"),
            scenario_file=record.get("scenario_file"),
        )
        varied = [c for f in sweep.fields for c in f.columns]
        columns = list(record.get("columns") or ["case", *varied])
    except (KeyError, TypeError, ValueError, IndexError, AttributeError):
        raise DamagedOutputError("", "not a sweep.json (edited or damaged)", file) from None
    if columns[1 : 1 + len(varied)] != varied:
        raise DamagedOutputError("", "its fields do not give its columns (edited)", file)
    return sweep


def read_folder(path: str | Path) -> Folder:
    """Read a sweep folder: ``sweep.json`` and the complete rows of ``results.csv``.

    Raises
    ------
    UsageError
        ``path`` is not a folder, or has no ``results.csv`` or no ``sweep.json``.
    DamagedOutputError
        ``sweep.json`` or a row of ``results.csv`` is damaged (the file and line named).
    """
    path = Path(path)
    if not path.is_dir():
        what = "is a file, not a sweep folder" if path.exists() else "no such folder"
        raise UsageError(what, str(path))
    if not (path / RESULTS).is_file():
        raise UsageError(
            f"no {RESULTS}: not a sweep or study folder (or nothing ran yet)", str(path)
        )
    meta = path / SWEEP_JSON
    if not meta.is_file():
        raise UsageError(f"{RESULTS} without {SWEEP_JSON}: not a folder a sweep wrote", str(path))
    try:
        record = json.loads(meta.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        raise DamagedOutputError("", "unreadable or not JSON", str(meta)) from None
    if not isinstance(record, dict):
        raise DamagedOutputError("", "not a sweep.json (edited or damaged)", str(meta))
    sweep = sweep_of_record(record, str(meta))
    varied = tuple(c for f in sweep.random for c in f.columns)
    results = load_results(path / RESULTS, varied)
    outside = results.case[(results.case < 0) | (results.case >= len(sweep))]
    if outside.size:
        message = f"case {int(outside[0])} is not a case of this sweep (edited); delete its line"
        raise DamagedOutputError("", message, str(path / RESULTS))
    return Folder(path, sweep, results)
