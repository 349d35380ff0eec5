"""The sweep's folder: ``sweep.json`` pins the definition, ``results.csv`` grows row by row.

``results.csv`` is appended to in the order batches finish (so it is not sorted by case; sort
by ``case`` to compare two files). Each batch is written with one ``write``, flushed and
fsync'd, so a kill loses at most the batches still running and can leave at most one torn
last line (no newline). On opening an existing folder:

* the lock ``DIR/.lock`` is taken first (before anything in the folder is read or written);
* ``sweep.json``'s digest must equal the sweep's (the definition has not changed);
* the header must be the sweep's columns;
* a torn last line is cut off; every complete line must be a row of a distinct case in range,
  whose varied cells are exactly the case's values recomputed from the sweep definition and
  whose result cells are well formed;
* the finished case ids are returned, to be skipped.

A row that fails these checks (hand-edited, or damaged) is not re-run silently: opening the
folder raises :class:`~illusion.errors.DamagedOutputError` (an input error whose file is the
damaged file and whose path is ``line N``, or empty for the whole file), and the message says
how to recover (delete that line, and the next run re-runs its case). A folder this sweep cannot
use (a file, not writable, held by another sweep, started by another definition or command) is
a :class:`~illusion.errors.UsageError` of ``--out``.

While a sweep runs it holds an exclusive lock on ``DIR/.lock`` (POSIX advisory lock), so a
second command on the same folder is refused instead of writing the same cases twice.
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path
from typing import Any

try:
    import fcntl
except ImportError:  # Windows
    fcntl = None

from illusion import __version__
from illusion.errors import DamagedOutputError, UsageError
from illusion.io import naming, write_json
from illusion.sweeps.cases import FAILED, INVALID, cell
from illusion.sweeps.spec import Sweep, allow_long_cells, split_detector_column

RESULTS = "results.csv"
SWEEP_JSON = "sweep.json"
LOCK = ".lock"

__all__ = ["LOCK", "RESULTS", "SWEEP_JSON", "DamagedOutputError", "ResultsFile"]


def _csv_line(row: list[str]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(row)
    return buf.getvalue()


def _parse_line(line: str) -> list[str]:
    return next(csv.reader([line]))


class ResultsFile:
    """``DIR/results.csv`` of one sweep, opened for resuming and appending.

    Parameters
    ----------
    out : path
        The sweep's folder (created if missing).
    sweep : Sweep
    """

    def __init__(self, out: str | Path, sweep: Sweep) -> None:
        self.out = Path(out)
        self.sweep = sweep
        self.path = self.out / RESULTS
        #: The header, built once: every row read back on resuming is checked against it.
        self.columns = sweep.columns
        self._results = sweep.result_columns
        self._varied = self.columns[1 : len(self.columns) - len(self._results)]
        self.done = bytearray(len(sweep))
        self.n_done = 0
        self._handle: Any = None
        self._lock_handle: Any = None

    def open(self) -> ResultsFile:
        """Check the folder, read what is finished, and open the CSV for appending."""
        if self.out.exists() and not self.out.is_dir():
            raise UsageError("is a file, not a folder", f"--out {self.out}")
        try:
            self.out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            message = f"cannot create the folder: {exc.strerror}"
            raise UsageError(message, f"--out {self.out}") from None
        if not os.access(self.out, os.W_OK | os.X_OK):
            raise UsageError("the folder is not writable", f"--out {self.out}")
        self._lock()  # first: nothing in the folder is read or written without it
        try:
            self._check_definition()
            if self.path.exists():
                self._read_existing()
            else:
                with naming(self.path), open(self.path, "wb") as handle:
                    handle.write(_csv_line(self.columns).encode("utf-8"))
                    handle.flush()
                    os.fsync(handle.fileno())
            self._handle = open(self.path, "ab")  # held open for the whole sweep
        except BaseException:
            self.close()
            raise
        return self

    def append(self, rows: list[list[str]]) -> None:
        """Append finished rows in one write; flush and fsync before returning."""
        text = "".join(_csv_line(row) for row in rows)
        with naming(self.path):
            self._handle.write(text.encode("utf-8"))
            self._handle.flush()
            os.fsync(self._handle.fileno())
        for row in rows:
            self.done[int(row[0])] = 1
        self.n_done += len(rows)

    def close(self) -> None:
        if self._handle is not None:
            handle, self._handle = self._handle, None
            with naming(self.path):
                handle.close()  # may flush what a failed append left buffered
        if self._lock_handle is not None:
            self._lock_handle.close()  # releases the lock
            self._lock_handle = None

    def _lock(self) -> None:
        """Hold an exclusive lock on ``DIR/.lock`` while open: one writer per folder."""
        try:
            self._lock_handle = open(self.out / LOCK, "a")  # held while open
        except OSError as exc:
            message = f"cannot write {LOCK}: {exc.strerror}"
            raise UsageError(message, f"--out {self.out}") from None
        if fcntl is None:  # no advisory locks on this platform
            return
        try:
            fcntl.flock(self._lock_handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._lock_handle.close()
            self._lock_handle = None
            raise UsageError(
                "another illusion sweep is writing to this folder; wait for it or stop it",
                str(self.out),
            ) from None

    def __enter__(self) -> ResultsFile:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def pending(self):
        """The case ids not yet finished, in order (lazily)."""
        done = self.done
        return (i for i in range(len(done)) if not done[i])

    # -- checks ---------------------------------------------------------------------------

    def _check_definition(self) -> None:
        meta = self.out / SWEEP_JSON
        record = {
            "sweep": self.sweep.name,
            "sweep_file": self.sweep.file,
            "scenario_file": self.sweep.scenario_file,
            "digest": self.sweep.digest,
            "cases": len(self.sweep),
            "columns": self.columns,
            "illusion_version": __version__,
            "definition": self.sweep.definition(),
        }
        if not meta.exists():
            if self.path.exists():
                raise UsageError(
                    f"{RESULTS} exists without {SWEEP_JSON}, so it is not a sweep folder this "
                    "command started; use a new --out folder",
                    str(self.path),
                )
            write_json(meta, record)
            return
        try:
            old = json.loads(meta.read_text(encoding="utf-8"))
            old_digest, old_def = old["digest"], old["definition"]
        except (OSError, ValueError, KeyError, TypeError):
            message = "unreadable or not a sweep.json; delete the folder to start over"
            raise DamagedOutputError("", message, str(meta)) from None
        if old_digest == self.sweep.digest:
            return
        new_def = record["definition"]
        changed = [k for k in new_def if old_def.get(k) != new_def[k]] or ["definition"]
        raise UsageError(
            f"{changed[0]}: the sweep definition changed since {self.out} was started (differs "
            f"in {', '.join(changed)}); use a new --out folder, or delete it to start over",
            str(meta),
        )

    def _read_existing(self) -> None:
        allow_long_cells()  # once per file read: its cells may hold long statistics
        columns = self.columns
        file = str(self.path)
        with open(self.path, "r+b") as handle:
            header = handle.readline()
            if not header.endswith(b"\n"):  # torn header: the file is empty of rows
                handle.seek(0)
                handle.truncate()
                handle.write(_csv_line(columns).encode("utf-8"))
                handle.flush()
                os.fsync(handle.fileno())
                return
            if _parse_line(header.decode("utf-8", "replace")) != columns:
                raise DamagedOutputError(
                    "line 1",
                    "the header is not this sweep's columns (edited, or written by another "
                    "version); use a new --out folder",
                    file,
                )
            good_end = handle.tell()
            for lineno, line in enumerate(handle, start=2):
                if not line.endswith(b"\n"):
                    break  # the torn last line of a killed run
                case = self._check_row(line, lineno, file)
                self.done[case] = 1
                self.n_done += 1
                good_end += len(line)
            handle.seek(0, os.SEEK_END)
            if handle.tell() > good_end:
                handle.truncate(good_end)
                handle.flush()
                os.fsync(handle.fileno())

    def _check_row(self, line: bytes, lineno: int, file: str) -> int:
        """The case id of one complete line, after checking the whole row (see the module)."""
        where = f"line {lineno}"
        fix = f"delete line {lineno} to run its case again, or use a new --out folder"
        try:
            row = _parse_line(line.decode("utf-8"))
            case = int(row[0]) if row[0].isascii() and row[0].isdigit() else -1
            case = case if row[0] == str(case) else -1  # written as cell() writes it
        except (UnicodeDecodeError, ValueError, IndexError, StopIteration, csv.Error):
            row, case = [], -1
        if len(row) != len(self.columns) or not 0 <= case < len(self.done):
            raise DamagedOutputError(where, f"not a row of this sweep; {fix}", file)
        if self.done[case]:
            raise DamagedOutputError(where, f"case {case} appears twice; {fix}", file)
        varied = row[1 : 1 + len(self._varied)]
        expected = [cell(v) for v in self.sweep.cells(self.sweep.case(case))]
        for name, got, want in zip(self._varied, varied, expected, strict=True):
            if got != want:
                raise DamagedOutputError(
                    where,
                    f"case {case}: {name} is {got!r} but the sweep gives {want!r}; {fix}",
                    file,
                )
        results = row[len(varied) + 1 :]
        problem = _result_problem(dict(zip(self._results, results, strict=True)))
        if problem:
            raise DamagedOutputError(where, f"case {case}: {problem}; {fix}", file)
        return case


def _result_problem(cells: dict[str, str]) -> str | None:
    """What is wrong with a row's result cells (``None`` if they are well formed)."""
    failed = cells["stages"] == ""
    if failed != cells["reason"].startswith((INVALID, FAILED)):
        return "stages is empty exactly when the reason says the case failed"
    booleans = [k for k in ("terminated", "all_plausible", "producer_goal_reached") if k in cells]
    for key in booleans:
        if cells[key] not in (("",) if failed else ("true", "false")):
            return f"{key} is {cells[key]!r}"
    if "outcome" in cells:
        from illusion.run import OUTCOMES

        if cells["outcome"] not in (("",) if failed else OUTCOMES):
            return f"outcome is {cells['outcome']!r}"
    detector = _detector_problem(cells, failed)
    if detector:
        return detector
    if failed:
        empty = [k for k in ("producer_goal_error", "belief_error") if cells[k] != ""]
        return f"{empty[0]} is set for a case that did not run" if empty else None
    if not cells["stages"].isdigit():
        return f"stages is {cells['stages']!r}, not a count"
    for key in ("producer_goal_error", "belief_error"):
        text = cells[key]
        try:
            value = float(text) if text else 0.0
        except ValueError:
            return f"{key} is {text!r}, not a number"
        if not value >= 0.0 or (key == "producer_goal_error" and not text):
            return f"{key} is {text!r}"
    return None


def _detector_problem(cells: dict[str, str], failed: bool) -> str | None:
    """What is wrong with a row's detector cells (``detectors.NAME.KEY``), or ``None``.

    Empty for a case that did not run; else ``alarms`` (and ``tested``) a count,
    ``first_alarm`` a stage or empty, ``alarm_rate`` in [0, 1] or empty, ``statistics`` a
    JSON list.
    """
    for column, text in cells.items():
        split = split_detector_column(column)
        if split is None:
            continue
        key = split[1]
        if failed:
            if text != "":
                return f"{column} is set for a case that did not run"
            continue
        if not _detector_cell_ok(key, text):
            return f"{column} is {text[:40]!r}"
    return None


def _detector_cell_ok(key: str, text: str) -> bool:
    """Whether ``text`` is a well-formed cell of a detector's ``key``."""
    if key in ("alarms", "tested"):  # counts (``tested``: the stages with a statistic)
        return text.isascii() and text.isdigit()
    if key == "first_alarm":
        return text == "" or (text.isascii() and text.isdigit())
    if key == "alarm_rate":
        try:
            return text == "" or 0.0 <= float(text) <= 1.0
        except ValueError:
            return False
    try:
        return isinstance(json.loads(text), list)
    except ValueError:
        return False
