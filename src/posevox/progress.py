"""Progress bars that a terminal shows live and a log file can bear.

On a terminal :class:`tqdm` is tqdm itself. Where the output is not a terminal (``make demo >
log``, CI, a job scheduler), tqdm would write a carriage-return update several times a second,
all on one endless line: a demo's log grew to megabytes. There each bar updates at most every
:data:`LOG_INTERVAL_S` seconds, one line per update, ending with a newline.
"""

from __future__ import annotations

import sys
from typing import IO, Any

from tqdm import tqdm as _tqdm

__all__ = ["LOG_INTERVAL_S", "tqdm"]

LOG_INTERVAL_S = 30.0
"""Seconds between two progress lines when the output is not a terminal."""


def _is_terminal(f: Any) -> bool:
    try:
        return bool(f.isatty())
    except (AttributeError, ValueError, OSError):
        return False


class _Lines:
    """A file that turns tqdm's carriage-return updates into whole lines (and drops the blank
    ones it writes to clear a bar)."""

    def __init__(self, f: IO[str]) -> None:
        self._f = f

    def write(self, s: str) -> int:
        for part in s.replace("\r", "\n").split("\n"):
            if part.strip():
                self._f.write(part.rstrip() + "\n")
        return len(s)

    def flush(self) -> None:
        self._f.flush()


class tqdm(_tqdm):  # noqa: N801 - a drop-in for tqdm.tqdm
    """:class:`tqdm.tqdm`, rarely and line by line where the output is not a terminal.

    There a new postfix or description (a running loss per batch) is shown with the next
    update, not written at once: tqdm's ``set_postfix`` would otherwise add a line per call."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        f = kwargs.get("file")
        f = sys.stderr if f is None else f
        self._to_log = not _is_terminal(f)
        if self._to_log and not isinstance(f, _Lines):
            kwargs["file"] = _Lines(f)
            kwargs.setdefault("mininterval", LOG_INTERVAL_S)
            kwargs.setdefault("maxinterval", 10 * LOG_INTERVAL_S)
            kwargs.setdefault("ncols", 100)
        super().__init__(*args, **kwargs)

    def set_postfix(self, ordered_dict: Any = None, refresh: bool | None = True,
                    **kwargs: Any) -> None:
        super().set_postfix(ordered_dict, refresh and not self._to_log, **kwargs)

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        super().set_postfix_str(s, refresh and not self._to_log)

    def set_description(self, desc: str | None = None, refresh: bool | None = True) -> None:
        super().set_description(desc, refresh and not self._to_log)
