"""Output that is never half written.

* :func:`atomic_open` writes one file: a temporary file beside the target, renamed over it on
  success. An interrupted run never leaves a truncated ``run.json`` behind. Temporary files
  carry the writer's process id (``.NAME.PID.XXXX.tmp``); those of a process that no longer
  runs (a killed run) are removed by the next write of the same file.
* :class:`FileSet` writes a command's files as one set: every file is written into a staging
  folder beside the outputs (``.illusion-staging-PID-XXXX``), and only when all are written is
  the set committed: the marker (e.g. ``run.json``) of the old set is removed first, members of
  the old set the new one does not have (e.g. a ``trajectory.gif`` of an older ``--animate``
  run) are removed, the new files are renamed into place, the marker last. At any moment the
  folder holds either the old set with its marker, or the new set with its marker, or no
  marker (a set being replaced): never a marker beside files of another run.
* :func:`check_output_folder` and :func:`check_output_file` find an output path that cannot
  be written (a file where a folder is wanted, a folder that cannot be written into) before
  anything runs; they raise :class:`~illusion.errors.UsageError` (``--out PATH: what is wrong``).
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

from illusion.errors import UsageError

# Read once: os.umask can only be read by setting it.
_UMASK = os.umask(0o022)
os.umask(_UMASK)

#: Prefix of the staging folders of :class:`FileSet`.
STAGING_PREFIX = ".illusion-staging-"


def _pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` runs on this machine (a process we may not signal counts)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return pid > 0
    return True


def _stale(name: str, prefix: str) -> bool:
    """``name`` is ``PREFIX PID ...`` and process ``PID`` no longer runs."""
    if not name.startswith(prefix):
        return False
    pid = name[len(prefix) :].split(".", 1)[0].split("-", 1)[0]
    return pid.isdigit() and not _pid_alive(int(pid))


def clean_stale(folder: str | Path, name: str | None = None) -> list[Path]:
    """Remove the temporary files and staging folders of killed writers in ``folder``.

    With ``name``, only the temporary files of that target (``.NAME.PID.XXXX.tmp``) and the
    staging folders; without, every temporary file of :func:`atomic_open`. Returns what was
    removed.
    """
    folder = Path(folder)
    removed: list[Path] = []
    try:
        entries = list(folder.iterdir())
    except OSError:
        return removed
    for entry in entries:
        if entry.name.startswith(STAGING_PREFIX):
            if _stale(entry.name, STAGING_PREFIX):
                shutil.rmtree(entry, ignore_errors=True)
                removed.append(entry)
            continue
        if not entry.name.endswith(".tmp"):
            continue
        if name is not None:
            stale = _stale(entry.name, f".{name}.")
        else:
            parts = entry.name.split(".")  # "", NAME parts..., PID, XXXX, "tmp"
            stale = len(parts) >= 5 and parts[0] == "" and parts[-3].isdigit()
            stale = stale and not _pid_alive(int(parts[-3]))
        if stale:
            entry.unlink(missing_ok=True)
            removed.append(entry)
    return removed


@contextmanager
def naming(path: str | Path):
    """An ``OSError`` that names no file (a flush or a close on a full disk: ``No space left
    on device``) is raised again naming ``path``, so the command's one line says which file
    could not be written."""
    try:
        yield
    except OSError as exc:
        if exc.filename is not None:
            raise
        raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from exc


@contextmanager
def atomic_open(path: str | Path, mode: str = "w", **kwargs: Any):
    """Open a temporary file in ``path``'s folder; on success rename it to ``path``.

    Temporary files of killed writers of the same ``path`` are removed first.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_stale(path.parent, path.name)
    fd, tmp = tempfile.mkstemp(
        prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp", dir=path.parent
    )
    # mkstemp makes the file owner-only; outputs get the usual mode (0666 less the umask).
    os.chmod(tmp, 0o666 & ~_UMASK)
    try:
        with naming(path), os.fdopen(fd, mode, **kwargs) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json(path: str | Path, data: Any) -> None:
    """Write ``data`` as indented JSON, atomically."""
    with atomic_open(path, "w", encoding="utf-8") as handle:
        json.dump(data, handle, indent=2, allow_nan=False)
        handle.write("\n")


def write_csv(path: str | Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> None:
    """Write a CSV file with ``header`` and ``rows``, atomically."""
    with atomic_open(path, "w", encoding="utf-8", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        writer.writerows(rows)


def write_with(path: str | Path, writer: Callable[[IO[bytes]], None]) -> None:
    """Atomically write a binary file produced by ``writer(handle)`` (e.g. ``fig.savefig``)."""
    with atomic_open(path, "wb") as handle:
        writer(handle)


class FileSet:
    """A command's output files, committed together into ``folder``.

    Use as a context manager; write each file into ``stage`` (a folder beside the
    outputs) under its final name. On a clean exit the set is committed; on an exception the
    staging folder is removed and ``folder`` is left as it was.

    Parameters
    ----------
    folder : path
        Where the files go.
    members : sequence of str
        Every file name the command may write here (what it writes this time and what an
        earlier run of it may have left, e.g. ``trajectory.gif``): members not written this
        time are removed at commit.
    marker : str, optional
        The file that says the set is complete (``run.json``): removed first and renamed into
        place last.
    """

    def __init__(
        self, folder: str | Path, members: Sequence[str] = (), marker: str | None = None
    ) -> None:
        self.folder = Path(folder)
        self.members = tuple(members)
        self.marker = marker
        self.stage: Path = self.folder
        self.written: list[Path] = []

    def __enter__(self) -> FileSet:
        self.folder.mkdir(parents=True, exist_ok=True)
        clean_stale(self.folder)
        self.stage = Path(
            tempfile.mkdtemp(prefix=f"{STAGING_PREFIX}{os.getpid()}-", dir=self.folder)
        )
        return self

    def __exit__(self, kind, value, traceback) -> None:
        try:
            if kind is None:
                self.written = self._commit()
        finally:
            shutil.rmtree(self.stage, ignore_errors=True)

    def _commit(self) -> list[Path]:
        names = sorted(p.name for p in self.stage.iterdir() if not p.name.startswith("."))
        if self.marker in names:
            names.remove(self.marker)
            names.append(self.marker)
        if self.marker is not None:
            (self.folder / self.marker).unlink(missing_ok=True)
        for old in self.members:
            if old not in names:
                (self.folder / old).unlink(missing_ok=True)
        for name in names:
            os.replace(self.stage / name, self.folder / name)
        _fsync_folder(self.folder)
        return [self.folder / name for name in names]


def _fsync_folder(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


# ---------------------------------------------------------------------------------------------
# Output paths, checked before anything runs


def _usage(option: str, path: Path, message: str) -> UsageError:
    """``OPTION PATH: message``: the flag with the value it was given."""
    return UsageError(message, option=f"{option} {path}")


def refuse_empty(path: str | Path, option: str = "--out") -> None:
    """Refuse an empty folder option (``--out ""``): never read as the current folder.

    Raises
    ------
    UsageError
        ``--out: is empty; name a folder (--out . for the current one)``.
    """
    if isinstance(path, str) and not path.strip():
        raise UsageError(f"is empty; name a folder ({option} . for the current one)", option)


def _existing_ancestor(path: Path, option: str) -> Path:
    """The nearest of ``path`` and its parents that exists."""
    candidate = path.absolute()
    while True:
        try:
            if candidate.exists():
                return candidate
        except OSError as exc:
            raise _usage(option, path, f"cannot use this path ({exc.strerror})") from None
        if candidate.parent == candidate:
            return candidate
        candidate = candidate.parent


def _probe(folder: Path, option: str, path: Path) -> None:
    """Create and remove a file in ``folder``: the only sure test that it can be written."""
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        shown = folder if folder == path.absolute() else f"{folder} (its parent)"
        reason = exc.strerror or exc.__class__.__name__
        raise _usage(option, path, f"cannot write in {shown}: {reason}") from None


def check_output_folder(path: str | Path, option: str = "--out") -> Path:
    """Check that ``path`` is, or can be made, a folder this process can write into.

    Nothing is created. Raises :class:`~illusion.errors.UsageError` (``--out PATH: what is
    wrong``); an empty string is refused, never read as the current folder.
    """
    refuse_empty(path, option)
    path = Path(path)
    ancestor = _existing_ancestor(path, option)
    if not ancestor.is_dir():
        where = "" if ancestor == path.absolute() else f" ({ancestor} is a file)"
        raise _usage(option, path, f"is not a folder{where}")
    _probe(ancestor, option, path)
    return path


def check_output_file(path: str | Path, option: str = "--out") -> Path:
    """Check that ``path`` is a file that can be (over)written: not a folder, its folder writable.

    Nothing is created. Raises :class:`~illusion.errors.UsageError` (``--out PATH: what is
    wrong``); an empty string is refused.
    """
    refuse_empty(path, option)
    path = Path(path)
    if path.is_dir():
        raise _usage(option, path, "is a folder, not a file")
    if path.name in ("", ".", ".."):
        raise _usage(option, path, "is not a file name")
    parent = _existing_ancestor(path.parent, option)
    if not parent.is_dir():
        raise _usage(option, path, f"is not in a folder ({parent} is a file)")
    _probe(parent, option, path)
    return path
