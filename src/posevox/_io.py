"""Atomic writes (a file is either its old content or its complete new content, never half), and
the reading of small text inputs (CSV, YAML) with one-line errors that name the file."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from posevox.errors import InputError

__all__ = [
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_text",
    "read_csv_columns",
    "read_text",
]

# Read once: the umask can only be read by setting it, which is racy if done per write.
_UMASK = os.umask(0)
os.umask(_UMASK)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` atomically.

    On an exception the temporary file is removed and ``path`` is left as it was.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        # mkstemp creates 0600; a finished file gets the permissions of an ordinary open().
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (fsynced before the rename)."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike[str], obj: Any) -> None:
    """Write ``obj`` as indented JSON to ``path`` atomically."""
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")


def read_text(
    path: str | os.PathLike[str], what: str, *, error: type[InputError] = InputError
) -> str:
    """The UTF-8 text of a small input file (a byte-order mark is dropped).

    Args:
        path: the file.
        what: what it is, for the message: ``"{path}: no such {what}"``.
        error: the :class:`InputError` subclass to raise.

    Raises:
        InputError (or ``error``): the file is missing, unreadable or not UTF-8 text.
    """
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8-sig")
    except FileNotFoundError as err:
        raise error(f"{p}: no such {what}") from err
    except (OSError, UnicodeDecodeError) as err:
        raise error(f"{p}: not a readable text file ({err})") from err


def read_csv_columns(
    path: str | os.PathLike[str],
    columns: Sequence[str],
    *,
    what: str,
    expected: str,
) -> tuple[dict[str, int], list[tuple[int, list[str]]]]:
    """Read a CSV whose header names at least ``columns`` (any order, extra columns ignored).

    Args:
        path: the file.
        columns: the column names that must be in the header.
        what: what the file is, for "no such ..." (see :func:`read_text`).
        expected: the header a user should write, for the missing-column message.

    Returns:
        ``(col, rows)``: ``col[name]`` is the column index of each name; ``rows`` are
        ``(line, cells)`` of every non-blank row after the header, ``line`` 1-based, each row
        holding at least ``max(col) + 1`` cells.

    Raises:
        InputError: unreadable or empty file, a missing column (``line 1``) or a short row
            (its line).
    """
    p = Path(path)
    rows = list(csv.reader(io.StringIO(read_text(p, what))))
    if not any(any(c.strip() for c in row) for row in rows):
        raise InputError(f"{p}: empty file; expected a header {expected}")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in columns if c not in header]
    if missing:
        raise InputError(
            f"{p}: line 1: missing column(s) {', '.join(missing)}; expected {expected}"
        )
    col = {c: header.index(c) for c in columns}
    width = max(col.values()) + 1
    out: list[tuple[int, list[str]]] = []
    for line, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) < width:
            raise InputError(f"{p}: line {line}: {len(row)} cells, expected at least {width}")
        out.append((line, row))
    return col, out
