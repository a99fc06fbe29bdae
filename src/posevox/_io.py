"""Atomic writes (a file is either its old content or its complete new content, never half),
exclusive locks on the folders a job writes (:class:`FolderLock`), and the reading of small text
inputs (CSV, YAML) with one-line errors that name the file."""

from __future__ import annotations

import contextlib
import csv
import datetime
import errno
import io
import json
import os
import shlex
import socket
import sys
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import yaml

from posevox.errors import InputError, LockError

__all__ = [
    "LOCK_FILE",
    "FolderLock",
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_text",
    "check_writable",
    "os_error_message",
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


def parse_yaml(text: str, where: str) -> Any:
    """Parse YAML (or JSON) ``text``; a syntax error is an :class:`InputError` of one line,
    ``"{where}: line N: not valid YAML (problem)"``."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        line = f"line {mark.line + 1}: " if mark is not None else ""
        why = " ".join(str(getattr(err, "problem", None) or err).split())
        raise InputError(f"{where}: {line}not valid YAML ({why})") from err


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


def check_writable(path: str | os.PathLike[str], what: str, *, folder: bool = False) -> None:
    """Refuse at once an output that cannot be written, before any long work.

    Args:
        path: the output: a file (its folder is checked) or, with ``folder``, a folder.
        what: how the user named it, for the message (``"--out"``).

    Nothing is created: the nearest existing folder on the way must take a new file.

    Raises:
        InputError: ``{what} {path}: cannot be written (...)``.
    """
    p = Path(path)
    d = p if folder else p.parent
    d = d if str(d) else Path(".")
    while not d.exists() and d != d.parent:
        d = d.parent
    try:
        if folder and p.exists() and not p.is_dir():
            raise NotADirectoryError(errno.ENOTDIR, "exists and is not a folder", str(p))
        if not d.is_dir():
            raise NotADirectoryError(errno.ENOTDIR, f"{d} is not a folder", str(d))
        fd, probe = tempfile.mkstemp(prefix=".posevox-probe.", dir=d)
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise InputError(f"{what} {p}: cannot be written ({err.strerror or err})") from err


def os_error_message(err: OSError) -> str:
    """One line for an :class:`OSError`: the path(s) it names and what the system said, e.g.
    ``/proc/nope: No such file or directory``."""
    what = err.strerror or str(err)
    if err.filename is not None and err.filename2 is not None:
        return f"{err.filename} -> {err.filename2}: {what}"
    if err.filename is not None:
        return f"{err.filename}: {what}"
    return what


# ------------------------------------------------------------------------------------ locks

LOCK_FILE = ".posevox.lock"
"""The lock file a writer holds in the folder it writes (removed when it lets go)."""


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # it exists, owned by someone else
    return True


def _holder_text(info: dict[str, Any]) -> str:
    parts = [f"pid {info.get('pid', '?')} on {info.get('host', '?')}"]
    if info.get("command"):
        cmd = str(info["command"])
        parts.append(f"`{cmd if len(cmd) <= 120 else cmd[:117] + '...'}`")
    if info.get("since"):
        parts.append(f"since {info['since']}")
    return ", ".join(parts)


class FolderLock:
    """An exclusive lock on a folder that one job writes (a dataset, a run).

    The lock is ``FOLDER/.posevox.lock``, held with ``flock`` while the job runs and removed
    when it lets go; the file says who holds it (pid, host, command line, since when). The
    kernel drops the lock of a process that dies, so a file left by a killed job does not block
    the next one: it is recognised as stale and taken over (:attr:`stale`). Where the file
    system has no ``flock`` (some network mounts) the holder's pid is checked instead (on this
    host; a lock from another host must be removed by hand).

    Args:
        folder: the folder (created, with its parents, if missing).
        what: what the folder is, for the message (``"dataset"``, ``"run"``).

    Attributes:
        stale: the holder recorded in a stale lock file that was taken over, else None.

    Raises:
        LockError: another process holds the lock; the one-line message names it.
        OSError: the folder cannot be created or written.
    """

    def __init__(self, folder: str | os.PathLike[str], what: str = "folder") -> None:
        self.folder = Path(folder)
        self.path = self.folder / LOCK_FILE
        self.what = what
        self.stale: dict[str, Any] | None = None
        self._fd: int | None = None
        self.folder.mkdir(parents=True, exist_ok=True)
        self._acquire()

    @staticmethod
    def _read(fd: int) -> dict[str, Any]:
        try:
            os.lseek(fd, 0, os.SEEK_SET)
            data = json.loads(os.read(fd, 65536).decode("utf-8", "replace") or "{}")
        except (OSError, ValueError):
            return {}
        return data if isinstance(data, dict) else {}

    def _busy(self, holder: dict[str, Any]) -> LockError:
        return LockError(
            f"{self.folder}: this {self.what} is being written by another process "
            f"({_holder_text(holder)}); wait for it to finish, or stop it"
        )

    def _acquire(self) -> None:
        import fcntl

        for _ in range(100):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666 & ~_UMASK)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = self._read(fd)
                os.close(fd)
                raise self._busy(holder) from None
            except OSError as err:
                if err.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
                    os.close(fd)
                    raise
                holder = self._read(fd)  # no flock here: judge the holder by its pid
                if holder and not (
                    holder.get("host") == socket.gethostname()
                    and isinstance(holder.get("pid"), int)
                    and not _pid_alive(holder["pid"])
                ):
                    os.close(fd)
                    raise self._busy(holder) from None
            # A holder letting go unlinks the file while still holding it: if the path is no
            # longer the file locked here, open it again.
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if not same:
                os.close(fd)
                continue
            old = self._read(fd)
            if old:
                self.stale = old
            info = {
                "pid": os.getpid(),
                "host": socket.gethostname(),
                "command": shlex.join(sys.argv) if sys.argv and sys.argv[0] else "python",
                "since": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
            }
            os.ftruncate(fd, 0)
            os.lseek(fd, 0, os.SEEK_SET)
            os.write(fd, (json.dumps(info) + "\n").encode("utf-8"))
            os.fsync(fd)
            self._fd = fd
            return
        raise LockError(f"{self.path}: could not take the lock (the file keeps changing)")

    @property
    def held(self) -> bool:
        """Whether this object still holds the lock."""
        return self._fd is not None

    def release(self) -> None:
        """Let go of the lock (removing the file); safe to call more than once."""
        if self._fd is None:
            return
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> FolderLock:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.release()

    def __del__(self) -> None:
        # A lock object dropped without release() (an exception in a constructor) lets go.
        with contextlib.suppress(Exception):
            self.release()
