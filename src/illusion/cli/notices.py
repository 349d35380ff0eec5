"""What the command line shows of the library's notices (:mod:`illusion.notices`).

Each notice as one line on stderr before its work starts (``compiling the closed loop ...``,
``calibrating the 'cusum' threshold ...``), and a tqdm progress bar for one with a total (a
calibration's honest runs); nothing with ``--quiet``.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from illusion.notices import Event

__all__ = ["console"]


class _Console:
    """Each notice as one line on ``file`` before its work, a tqdm bar for one with a total
    (shown after a second, as the command line's other bars)."""

    def __init__(self, file: Any) -> None:
        self.file = file
        self.bars: dict[int, Any] = {}

    def __call__(self, event: Event) -> None:
        from tqdm import tqdm

        from illusion.errors import one_line

        key = id(event.notice)
        if event.phase == "begin":
            line = one_line(event.notice.message)
            if _bars_shown(tqdm, self.file):
                tqdm.write(line, file=self.file)  # above the bars, which are drawn again
            else:  # tqdm.write would draw a bar still within its delay
                print(line, file=self.file)
            self.file.flush()
            if event.notice.total:
                self.bars[key] = tqdm(
                    total=event.notice.total,
                    desc=event.notice.kind.replace("calibrate", "calibrating"),
                    unit=f" {event.notice.unit}",
                    delay=1.0,
                    leave=False,
                    file=self.file,
                )
        elif event.phase == "advance" and key in self.bars:
            bar = self.bars[key]
            bar.update(event.done - bar.n)
        elif event.phase == "end" and key in self.bars:
            self.bars.pop(key).close()


def _bars_shown(tqdm: Any, file: Any) -> bool:
    """Whether a tqdm bar on ``file`` is on screen (drawn once its delay passed)."""
    for bar in list(getattr(tqdm, "_instances", ())):
        start = getattr(bar, "start_t", 0.0) + getattr(bar, "delay", 0.0)
        if getattr(bar, "fp", None) is file and getattr(bar, "last_print_t", 0.0) >= start:
            return True
    return False


@contextmanager
def console(quiet: bool = False, file: Any = None) -> Iterator[None]:
    """The command line's listener while the block runs: each notice as one line on stderr
    (``file``), a progress bar for a calibration's honest runs; nothing with ``quiet``.
    Within another :func:`console` block it adds nothing (each line is printed once)."""
    from illusion.notices import listeners, listening  # the CLI's modules: stdlib at the top

    shown = any(isinstance(listener, _Console) for listener in listeners())
    if quiet or shown:  # one console: a command inside another's block prints each line once
        yield
        return
    with listening(_Console(file if file is not None else sys.stderr)):
        yield
