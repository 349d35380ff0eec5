"""The sweep's folder: ``sweep.json`` pins the definition, ``results.csv`` grows row by row.

``results.csv`` is appended to in the order batches finish (so it is not sorted by case; sort
by ``case`` to compare two files). Each batch is written with one ``write``, flushed and
fsync'd, so a kill loses at most the batches still running and can leave at most one torn
last line (no newline). On opening an existing folder:

* ``sweep.json``'s digest must equal the sweep's (the definition has not changed);
* the header must be the sweep's columns;
* a torn last line is cut off; every complete line must be a row of a distinct case in range;
* the finished case ids are returned, to be skipped.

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
from illusion.errors import ScenarioError
from illusion.io import write_json
from illusion.sweeps.spec import Sweep

RESULTS = "results.csv"
SWEEP_JSON = "sweep.json"
LOCK = ".lock"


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
        self.done = bytearray(len(sweep))
        self.n_done = 0
        self._handle: Any = None
        self._lock_handle: Any = None

    def open(self) -> ResultsFile:
        """Check the folder, read what is finished, and open the CSV for appending."""
        self.out.mkdir(parents=True, exist_ok=True)
        self._check_definition()
        self._lock()
        try:
            if self.path.exists():
                self._read_existing()
            else:
                with open(self.path, "wb") as handle:
                    handle.write(_csv_line(self.sweep.columns).encode("utf-8"))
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
        self._handle.write(text.encode("utf-8"))
        self._handle.flush()
        os.fsync(self._handle.fileno())
        for row in rows:
            self.done[int(row[0])] = 1
        self.n_done += len(rows)

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None
        if self._lock_handle is not None:
            self._lock_handle.close()  # releases the lock
            self._lock_handle = None

    def _lock(self) -> None:
        """Hold an exclusive lock on ``DIR/.lock`` while open: one writer per folder."""
        self._lock_handle = open(self.out / LOCK, "a")  # held while open
        if fcntl is None:  # no advisory locks on this platform
            return
        try:
            fcntl.flock(self._lock_handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._lock_handle.close()
            self._lock_handle = None
            raise ScenarioError(
                "",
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
            "columns": self.sweep.columns,
            "illusion_version": __version__,
            "definition": self.sweep.definition(),
        }
        if not meta.exists():
            if self.path.exists():
                raise ScenarioError(
                    "",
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
            message = "unreadable; delete the folder to start over"
            raise ScenarioError("", message, str(meta)) from None
        if old_digest == self.sweep.digest:
            return
        new_def = record["definition"]
        changed = [k for k in new_def if old_def.get(k) != new_def[k]] or ["definition"]
        raise ScenarioError(
            changed[0],
            f"the sweep definition changed since {self.out} was started (differs in "
            f"{', '.join(changed)}); use a new --out folder, or delete it to start over",
            str(meta),
        )

    def _read_existing(self) -> None:
        columns = self.sweep.columns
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
                raise ScenarioError(
                    "", "the header is not this sweep's columns; use a new --out folder", file
                )
            good_end = handle.tell()
            for lineno, line in enumerate(handle, start=2):
                if not line.endswith(b"\n"):
                    break  # the torn last line of a killed run
                case = self._check_row(line, lineno, len(columns), file)
                self.done[case] = 1
                self.n_done += 1
                good_end += len(line)
            handle.seek(0, os.SEEK_END)
            if handle.tell() > good_end:
                handle.truncate(good_end)
                handle.flush()
                os.fsync(handle.fileno())

    def _check_row(self, line: bytes, lineno: int, width: int, file: str) -> int:
        try:
            row = _parse_line(line.decode("utf-8"))
            case = int(row[0])
        except (UnicodeDecodeError, ValueError, IndexError, StopIteration):
            row, case = [], -1
        if len(row) != width or not 0 <= case < len(self.done):
            raise ScenarioError(
                f"line {lineno}", "not a row of this sweep; the file was edited or damaged", file
            )
        if self.done[case]:
            raise ScenarioError(f"line {lineno}", f"case {case} appears twice", file)
        return case
