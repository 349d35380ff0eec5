"""What the package says before a long wait: compiling a kernel, calibrating a threshold.

Two waits of the package are long and happen once: the first run of a compiled family
compiles its numba kernel (:mod:`illusion.fastloop`, :mod:`illusion.fastnoise`: about a
minute, then cached on disk), and a threshold calibrated by simulation runs its honest runs
(:mod:`illusion.detectors.calibration`: up to a minute, then cached on disk). Each is
announced *before* it starts, as a :class:`Notice`, and a calibration reports its progress.

The library never prints. A notice goes

* to the listeners installed with :func:`listening` (a callable taking each
  :class:`Event`: ``"begin"``, then ``"advance"`` per step of a notice with a ``total``, then
  ``"end"``), and
* to the :mod:`logging` logger ``"illusion"`` at level ``INFO`` (silent unless the
  application configures logging: ``logging.basicConfig(level=logging.INFO)`` shows them).

The command line installs :func:`illusion.cli.notices.console`: the notice as one line on
stderr, and a progress bar (tqdm) for one with a total; nothing with ``--quiet``.

A cache folder that cannot be written is said once per folder and process, as a
:class:`CacheWarning` (a :class:`~illusion.errors.ScenarioWarning`: the command line prints it
as one line ``warning: ...``), and the work goes on without it or in a fallback folder.

Whether a kernel will compile (:func:`will_compile`) is a heuristic: no compiled version in
this process, and none for the call's argument types in numba's on-disk index (the ``.nbi``
file of the kernel, read as numba reads it: same numba version, same source file contents,
same argument types, same CPU). It errs on the side of a notice: when the index cannot be
read, it says a compilation comes. It can miss a compilation in two rare cases: an index that
names a data file since deleted (numba then compiles), and a second set of argument types in
a process that already compiled the kernel once.
"""

from __future__ import annotations

import logging
import os
import tempfile
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Literal

from illusion.errors import ScenarioWarning

__all__ = [
    "CacheWarning",
    "Event",
    "Notice",
    "cache_unwritable",
    "compiling",
    "kernel_cache_folder",
    "listeners",
    "listening",
    "numba_cache_fallback",
    "task",
    "will_compile",
]

#: The logger the notices go to (level ``INFO``).
logger = logging.getLogger("illusion")


class CacheWarning(ScenarioWarning):
    """A cache folder that cannot be written (numba's compiled kernels, the calibrated
    thresholds): said once per folder and process; the work goes on without it, or with the
    fallback the message names."""


@dataclass(frozen=True)
class Notice:
    """A long piece of work, announced before it starts.

    Attributes
    ----------
    kind : {"compile", "calibrate"}
        What the work is.
    message : str
        One line for the user, e.g. ``compiling the closed loop ...``.
    total : int or None
        The steps it will take (the honest runs of a calibration), ``None`` when it has no
        progress to report (a compilation).
    unit : str
        What a step is (``"runs"``), for a progress bar.
    """

    kind: str
    message: str
    total: int | None = None
    unit: str = "steps"


@dataclass(frozen=True)
class Event:
    """What a listener receives: a notice's beginning, a step of it, its end.

    Attributes
    ----------
    phase : {"begin", "advance", "end"}
    notice : Notice
    done : int
        The steps done so far (0 at ``"begin"``).
    seconds : float
        Since the beginning.
    """

    phase: Literal["begin", "advance", "end"]
    notice: Notice
    done: int = 0
    seconds: float = 0.0


Listener = Callable[[Event], None]

_LISTENERS: list[Listener] = []
_LOCK = threading.Lock()
#: The kernels already announced in this process (by ``id`` of the dispatcher).
_ANNOUNCED: set[int] = set()
#: The cache folders already warned about in this process.
_WARNED: set[str] = set()


@contextmanager
def listening(listener: Listener) -> Iterator[Listener]:
    """Send every :class:`Event` to ``listener`` while the block runs (any thread)."""
    with _LOCK:
        _LISTENERS.append(listener)
    try:
        yield listener
    finally:
        with _LOCK:
            _LISTENERS.remove(listener)


def listeners() -> tuple[Listener, ...]:
    """The listeners installed now (:func:`listening`), in order."""
    with _LOCK:
        return tuple(_LISTENERS)


def _emit(event: Event) -> None:
    with _LOCK:
        listeners = list(_LISTENERS)
    for listener in listeners:
        listener(event)


@contextmanager
def task(
    kind: str, message: str, total: int | None = None, unit: str = "steps"
) -> Iterator[Callable[[int], None]]:
    """Announce a piece of work before it starts; yields ``advance(steps=1)`` for its
    progress. The ``"end"`` event comes when the block leaves, also on an error."""
    notice = Notice(kind, message, total, unit)
    logger.info(message)
    start = time.perf_counter()
    done = [0]
    _emit(Event("begin", notice))

    def advance(steps: int = 1) -> None:
        done[0] += steps
        _emit(Event("advance", notice, done[0], time.perf_counter() - start))

    try:
        yield advance
    finally:
        seconds = time.perf_counter() - start
        logger.debug("%s: done in %.1f s", message, seconds)
        _emit(Event("end", notice, done[0], seconds))


# --- numba's kernels ---------------------------------------------------------------------------


def will_compile(dispatcher: Any, args: tuple) -> bool:
    """Whether ``dispatcher(*args)`` (a numba ``njit`` function) will compile rather than load
    a compiled version (module docstring: a heuristic that errs towards ``True``).

    ``False`` as soon as the dispatcher holds a compiled version in this process (one check
    per process, whatever the argument types); else whether numba's on-disk index of the
    kernel lacks the key it would look up for these arguments' types.
    """
    if getattr(dispatcher, "overloads", None):
        return False
    try:
        signature = tuple(dispatcher.typeof_pyval(a) for a in args)
        cache = dispatcher._cache
        index = cache._cache_file._load_index()
        key = cache._index_key(signature, dispatcher.targetctx.codegen())
        return key not in index
    except Exception:  # numba's internals moved, an index unreadable: say it compiles
        return True


def kernel_cache_folder(dispatcher: Any) -> str | None:
    """The folder numba caches ``dispatcher``'s compiled versions in (``None``: no disk
    cache)."""
    return getattr(getattr(dispatcher, "_cache", None), "cache_path", None)


@contextmanager
def compiling(dispatcher: Any, args: tuple, what: str) -> Iterator[None]:
    """Announce the compilation of ``dispatcher`` for ``args`` before the block calls it,
    when :func:`will_compile` says it comes (once per kernel and process); otherwise nothing.

    ``what`` names the kernel for the user (``"the closed loop"``)."""
    key = id(dispatcher)
    if key in _ANNOUNCED or not will_compile(dispatcher, args):
        yield
        return
    with _LOCK:
        first = key not in _ANNOUNCED
        _ANNOUNCED.add(key)
    if not first:
        yield
        return
    folder = kernel_cache_folder(dispatcher)
    where = f"cached in {folder}" if folder else "not cached: no folder can be written"
    message = f"compiling {what} with numba, once per machine (up to a minute or two; {where})"
    with task("compile", message):
        yield


def cache_unwritable(folder: str | os.PathLike, message: str) -> bool:
    """Warn (:class:`CacheWarning`) that ``folder`` cannot be written, once per folder and
    process; returns whether this call warned."""
    name = os.path.abspath(os.fspath(folder))
    with _LOCK:
        if name in _WARNED:
            return False
        _WARNED.add(name)
    warnings.warn(CacheWarning("", message), stacklevel=3)
    return True


def _writable(folder: str) -> str | None:
    """``None`` when ``folder`` can be made and written (numba's own test: make it, then
    create a temporary file in it), else why not."""
    try:
        os.makedirs(folder, exist_ok=True)
        tempfile.TemporaryFile(dir=folder).close()
    except OSError as exc:
        return exc.strerror or type(exc).__name__
    return None


def numba_cache_fallback(source: str) -> str | None:
    """Check, before ``source``'s kernels are decorated, that numba can cache them; fall back
    with one :class:`CacheWarning` when the folder it would use cannot be written. Returns
    the folder numba will use (``None`` when it is numba's own choice, untouched).

    numba looks for a cache folder in this order: ``NUMBA_CACHE_DIR`` when set, the
    ``__pycache__`` folder beside the source, the user's cache folder
    (``~/.cache/numba``); a folder it cannot write is skipped silently, and with none left it
    refuses to decorate (``RuntimeError: cannot cache function``), so the module cannot be
    imported. Here:

    * ``NUMBA_CACHE_DIR`` set but not writable: one warning naming the folder numba falls
      back to;
    * no folder writable: numba is pointed at ``illusion-numba-UID`` in the system's
      temporary folder (cached until that is cleared), with one warning; when even that
      cannot be written, at a private temporary folder (compiled again in every process).

    The package's ``__pycache__`` read-only alone (an installed package) is no warning:
    numba's fallback, the user's cache folder, keeps the kernels once per machine.
    """
    import numba
    from numba.core.caching import _CacheLocator
    from numba.misc.appdirs import AppDirs

    configured = numba.config.CACHE_DIR
    subpath = _CacheLocator.get_suitable_cache_subpath(source)
    in_tree = os.path.join(os.path.dirname(os.path.abspath(source)), "__pycache__")
    user_wide = os.path.join(AppDirs(appname="numba", appauthor=False).user_cache_dir, subpath)
    if configured:
        why = _writable(os.path.join(configured, subpath))
        if why is None:
            return None
        fallback = next((f for f in (in_tree, user_wide) if _writable(f) is None), None)
        if fallback is not None:
            # Said once for every module with kernels (each has its own folder): where, in
            # words that hold for all of them.
            where = (
                "the __pycache__ folders beside the package's sources"
                if fallback == in_tree
                else AppDirs(appname="numba", appauthor=False).user_cache_dir
            )
            cache_unwritable(
                configured,
                f"NUMBA_CACHE_DIR {configured} cannot be written ({why}): numba caches the "
                f"compiled kernels in {where} instead",
            )
            return fallback
    elif _writable(in_tree) is None or _writable(user_wide) is None:
        return None
    shared = os.path.join(tempfile.gettempdir(), f"illusion-numba-{_uid()}")
    if _writable(os.path.join(shared, subpath)) is None:
        folder, lasts = shared, "until the temporary folder is cleared"
    else:
        folder, lasts = tempfile.mkdtemp(prefix="illusion-numba-"), "for this process only"
    tried = [configured] if configured else []
    tried += [in_tree, os.path.dirname(user_wide)]
    cache_unwritable(
        tried[0],
        f"no folder for numba's compiled kernels can be written ({', '.join(tried)}): they "
        f"are cached in {folder}, {lasts}; set NUMBA_CACHE_DIR to a writable folder",
    )
    numba.config.CACHE_DIR = folder
    return os.path.join(folder, subpath)


def _uid() -> str:
    getuid = getattr(os, "getuid", None)
    return str(getuid()) if getuid is not None else os.environ.get("USERNAME", "user")


def forget() -> None:
    """Forget which kernels were announced and which folders warned about."""
    with _LOCK:
        _ANNOUNCED.clear()
        _WARNED.clear()
