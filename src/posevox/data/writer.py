"""Writing a ``posevox-dataset/1`` folder one sample at a time, safe against a killed job.

Each sample's files are written atomically first, then its labels.csv row is appended, flushed
and fsynced: a job killed at any moment leaves a valid dataset holding every finished sample, and
loses at most the sample in flight (whose stray files the next resume overwrites). A writer holds
an exclusive lock on the folder (:class:`posevox._io.FolderLock`) from its construction to
:meth:`DatasetWriter.close`, so that a second writer (two ``generate --resume`` at once) is refused
with the name of the first instead of appending the same samples twice.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
from collections.abc import Mapping
from pathlib import Path, PurePosixPath
from types import TracebackType
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from posevox._io import LOCK_FILE, FolderLock, atomic_write_text
from posevox.data.format import (
    FORMAT,
    INFO_FILE,
    LABELS_FILE,
    SPLITS,
    DatasetInfo,
    format_row,
    parse_info,
    parse_labels,
)
from posevox.errors import CloudError, DatasetError, InputError
from posevox.sensing.cloud import check_xyzrgb
from posevox.sensing.files import write_pcd, write_ply
from posevox.sensing.images import write_depth_png, write_rgb_png

__all__ = ["MODES", "DatasetWriter", "remove_dataset_files"]

MODES = ("new", "resume", "overwrite")
_PAIR_HEADER = ["rgb", "depth", "x_m", "y_m", "yaw_deg", "split", "stamp_ns"]
_CLOUD_HEADER = ["cloud", "x_m", "y_m", "yaw_deg", "split", "stamp_ns"]
_WRITER_DIRS = ("clouds", "rgb", "depth")
# Files the writer itself makes: NNNNNN.png/.ply/.pcd, and posevox._io's ".NAME.XXXX.tmp".
_OWN_FILE = re.compile(r"^(\d{6}\.(png|ply|pcd)|\..+\.tmp)$")


class DatasetWriter:
    """Writes samples into a dataset folder; a context manager (``close()`` is idempotent).

    Args:
        root: the dataset folder (created if missing).
        info: what dataset.json holds.
        mode: ``"new"`` refuses a non-empty folder; ``"resume"`` requires a dataset whose
            dataset.json matches ``info`` and continues after its last complete row (the caller
            continues from sample :attr:`n_done`); ``"overwrite"`` removes the old dataset's own
            files (dataset.json, labels.csv, the files its rows name and the writer's stray files
            beside them) and starts anew, but refuses a folder holding anything else.

    Attributes:
        n_done: the number of samples in labels.csv (the index the next sample gets).

    Raises:
        LockError: another writer holds the folder (the message names its pid, host, command
            and start time).
        DatasetError: see ``mode``.
    """

    def __init__(self, root: str | os.PathLike[str], info: DatasetInfo, *, mode: str = "new"):
        self.root = Path(root)
        self.info = info
        self.n_done = 0
        self._fh: IO[str] | None = None
        self._header: list[str] | None = None
        self._with_split: bool | None = None
        self._closed = False
        self._lock: FolderLock | None = None
        if mode not in MODES:
            raise DatasetError(f"{self.root}: writer mode must be one of {MODES}, got {mode!r}")
        if not isinstance(info, DatasetInfo):
            raise DatasetError(
                f"{self.root}: info must be a DatasetInfo, got {type(info).__name__}"
            )
        if self.root.exists() and not self.root.is_dir():
            raise DatasetError(f"{self.root}: exists and is not a folder")
        if mode == "resume" and not (self.root / INFO_FILE).is_file():
            raise DatasetError(f"{self.root / INFO_FILE}: missing; no dataset to resume in "
                               f"{self.root}")
        self._lock = FolderLock(self.root, "dataset")
        try:
            self._start(mode, info)
        except BaseException:
            self.close()
            raise

    def _start(self, mode: str, info: DatasetInfo) -> None:
        if mode == "resume":
            self._resume()
            return
        if mode == "overwrite":
            remove_dataset_files(self.root)
        elif any(p.name != LOCK_FILE for p in self.root.iterdir()):
            raise DatasetError(f"{self.root}: not empty; use --resume or --overwrite")
        atomic_write_text(self.root / INFO_FILE, info.to_text())

    # ----------------------------------------------------------------------------- resume

    def _resume(self) -> None:
        info_path = self.root / INFO_FILE
        try:
            text = info_path.read_text(encoding="utf-8-sig")
        except (OSError, UnicodeDecodeError) as err:
            raise DatasetError(f"{info_path}: not readable ({err})") from err
        old = parse_info(text, str(info_path))
        differ = old.matches(self.info)
        if differ:
            raise DatasetError(
                f"{info_path}: does not match the dataset being resumed (differs in "
                f"{', '.join(differ)}); use --overwrite to start again"
            )
        labels = self.root / LABELS_FILE
        if not labels.exists():
            return
        try:
            raw = labels.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as err:
            raise DatasetError(f"{labels}: not readable ({err})") from err
        if raw and not raw.endswith("\n"):
            # The job was killed while appending a row: drop the partial row (its sample is redone).
            raw = raw[: raw.rfind("\n") + 1]
            atomic_write_text(labels, raw)
        if not raw.strip():
            labels.unlink()
            return
        header, records = parse_labels(raw, str(labels), root=self.root, allow_empty=True)
        self._header = header
        self.n_done = len(records)
        if records:
            self._with_split = records[0].split is not None
        self._open_append()

    # ------------------------------------------------------------------------------ rows

    def _open_append(self) -> None:
        # Held open for the writer's life and closed by close(); rows are appended one by one.
        self._fh = open(self.root / LABELS_FILE, "a", encoding="utf-8", newline="")  # noqa: SIM115

    def _start_labels(self, header: list[str]) -> None:
        atomic_write_text(self.root / LABELS_FILE, format_row(header, {h: h for h in header}))
        self._header = header
        self._open_append()

    def _check_open(self) -> None:
        if self._closed:
            raise DatasetError(f"{self.root}: the dataset writer is closed")

    def _check_label(
        self,
        label: tuple[float | None, float | None, float | None],
        present: bool,
        split: str | None,
        stamp_ns: int | None,
    ) -> float | None:
        """Check a sample's label and metadata; returns yaw modulo 360 (None for a negative)."""
        if not isinstance(present, (bool, np.bool_)):
            raise DatasetError(f"{self.root}: sample {self.n_done}: present must be True or "
                               f"False, got {present!r}")
        names = ("x_m", "y_m", "yaw_deg")
        if not present:
            given = [n for n, v in zip(names, label) if v is not None]
            if given:
                raise DatasetError(
                    f"{self.root}: sample {self.n_done}: present=False (no object in the scene) "
                    f"takes no label, got {', '.join(given)}"
                )
        else:
            for name, v in zip(names, label):
                if v is None:
                    raise DatasetError(f"{self.root}: sample {self.n_done}: {name} is missing "
                                       "(give the label, or present=False for a scene without "
                                       "the object)")
                if isinstance(v, bool) or not isinstance(
                    v, (int, float, np.floating, np.integer)
                ) or not math.isfinite(float(v)):
                    raise DatasetError(f"{self.root}: sample {self.n_done}: {name} = {v!r} is not "
                                       "a finite number")
        if split is not None and split not in SPLITS:
            raise DatasetError(f"{self.root}: sample {self.n_done}: split {split!r} is not one of "
                               f"{SPLITS}")
        if self._with_split is not None and self._with_split != (split is not None):
            raise DatasetError(
                f"{self.root}: sample {self.n_done}: give a split for every sample or for none"
            )
        if stamp_ns is not None and (
            isinstance(stamp_ns, bool) or not isinstance(stamp_ns, (int, np.integer))
        ):
            raise DatasetError(f"{self.root}: sample {self.n_done}: stamp_ns must be an integer")
        if not present:
            return None
        assert label[2] is not None
        y = float(label[2]) % 360.0
        return 0.0 if y >= 360.0 else y

    @staticmethod
    def _label_values(
        label: tuple[float | None, float | None, float | None], yaw: float | None, present: bool
    ) -> dict[str, Any]:
        """The row's x_m, y_m, yaw_deg and present cells (empty label cells for a negative)."""
        if not present:
            return {"x_m": None, "y_m": None, "yaw_deg": None, "present": 0}
        assert label[0] is not None and label[1] is not None
        return {"x_m": float(label[0]), "y_m": float(label[1]), "yaw_deg": yaw, "present": 1}

    def _need_header(self, header: list[str], kind: str) -> None:
        if self._header is None:
            return
        needed = {"cloud"} if kind == "cloud" else {"rgb", "depth"}
        if not needed <= set(self._header):
            raise DatasetError(
                f"{self.root / LABELS_FILE}: its columns ({','.join(self._header)}) have no "
                f"{' and '.join(sorted(needed))}; cannot add a {kind} sample to it"
            )

    def _check_notes(self, notes: Mapping[str, Any] | None) -> dict[str, Any]:
        if not notes:
            return {}
        out = {}
        for k, v in notes.items():
            if not isinstance(k, str) or not k.strip() or k in _PAIR_HEADER + _CLOUD_HEADER \
                    or k == "present" or any(c in k for c in ',"\n\r'):
                raise DatasetError(f"{self.root}: sample {self.n_done}: note column {k!r} is not "
                                   "a plain name of its own")
            if isinstance(v, bool) or not isinstance(v, (int, float, str, np.integer,
                                                         np.floating)):
                raise DatasetError(f"{self.root}: sample {self.n_done}: note {k} = {v!r} is not "
                                   "a number or a string")
            out[k] = v.item() if isinstance(v, np.generic) else v
        if self._header is not None:
            unknown = [k for k in out if k not in self._header]
            if unknown:
                raise DatasetError(
                    f"{self.root / LABELS_FILE}: has no column(s) {unknown} for this sample's "
                    "notes (note columns are fixed by the first sample)"
                )
        return out

    def _append(self, header: list[str], values: dict[str, Any], split: str | None) -> None:
        if self._header is None:
            # A dataset that starts with a negative carries the present column from its header;
            # note columns follow the format's own.
            notes = [k for k in values if k not in header and k != "present"]
            self._start_labels(header + (["present"] if values["present"] == 0 else []) + notes)
        elif values["present"] == 0 and "present" not in self._header:
            self._add_present_column()
        assert self._fh is not None and self._header is not None
        self._fh.write(format_row(self._header, values))
        self._fh.flush()
        os.fsync(self._fh.fileno())
        if self._with_split is None:
            self._with_split = split is not None
        self.n_done += 1

    def _add_present_column(self) -> None:
        """Rewrite labels.csv (atomically) with a ``present`` column of 1s: the first negative
        of a dataset whose rows so far all had the object. Datasets without negatives keep the
        columns they always had."""
        assert self._fh is not None and self._header is not None
        self._fh.close()
        self._fh = None
        path = self.root / LABELS_FILE
        rows = list(csv.reader(io.StringIO(path.read_text(encoding="utf-8"), newline="")))
        buf = io.StringIO()
        out = csv.writer(buf, lineterminator="\n")
        out.writerow([*rows[0], "present"])
        for row in rows[1:]:
            if row:
                out.writerow([*row, "1"])
        atomic_write_text(path, buf.getvalue())
        self._header = [*self._header, "present"]
        self._open_append()

    def add_image_pair(
        self,
        rgb: NDArray[np.uint8],
        depth_m: NDArray[np.floating],
        x_m: float | None = None,
        y_m: float | None = None,
        yaw_deg: float | None = None,
        *,
        present: bool = True,
        split: str | None = None,
        stamp_ns: int | None = None,
        notes: Mapping[str, Any] | None = None,
    ) -> None:
        """Add an RGB-D sample: ``rgb/NNNNNN.png`` and ``depth/NNNNNN.png``, then its row.

        Args:
            rgb: (H, W, 3) uint8 colour registered to the depth (H, W of the intrinsics).
            depth_m: (H, W) depth in metres along the optical axis; NaN or 0 = no return.
                Written as uint16 in units of ``info.depth_scale_m`` (rounded to the nearest).
            x_m, y_m, yaw_deg: the label (base frame, metres, degrees; yaw taken modulo 360);
                required where ``present``, refused where not.
            present: False for a scene without the object (a negative): no label, and the row
                gets ``present = 0`` (labels.csv gains the column at the first negative).
            split: ``"train"``, ``"val"``, ``"test"`` or None (for every sample, or for none).
            stamp_ns: capture time in nanoseconds, if known.
            notes: extra labels.csv columns of this sample (numbers or strings; readers ignore
                them): the columns are fixed by the first sample.
        """
        self._check_open()
        intr = self.info.intrinsics
        if intr is None:
            raise DatasetError(f"{self.root}: dataset info has no intrinsics; image pairs need it")
        c = np.asarray(rgb)
        d = np.asarray(depth_m)
        if c.shape != (intr.height, intr.width, 3) or c.dtype != np.uint8:
            raise DatasetError(f"{self.root}: sample {self.n_done}: rgb must be ({intr.height}, "
                               f"{intr.width}, 3) uint8, got {c.dtype} {c.shape}")
        if d.shape != (intr.height, intr.width) or d.dtype.kind != "f":
            raise DatasetError(f"{self.root}: sample {self.n_done}: depth_m must be float "
                               f"({intr.height}, {intr.width}), got {d.dtype} {d.shape}")
        label = (x_m, y_m, yaw_deg)
        yaw = self._check_label(label, present, split, stamp_ns)
        extra = self._check_notes(notes)
        self._need_header(_PAIR_HEADER, "image pair")
        name = f"{self.n_done:06d}.png"
        try:
            write_rgb_png(self.root / "rgb" / name, c)
            write_depth_png(self.root / "depth" / name, d, self.info.depth_scale_m)
        except InputError as err:
            raise DatasetError(f"{self.root}: sample {self.n_done}: {err}") from err
        self._append(
            _PAIR_HEADER,
            {"rgb": f"rgb/{name}", "depth": f"depth/{name}",
             **self._label_values(label, yaw, present), "split": split,
             "stamp_ns": None if stamp_ns is None else int(stamp_ns), **extra},
            split,
        )

    def add_cloud(
        self,
        points_xyzrgb_c: NDArray[np.floating],
        x_m: float | None = None,
        y_m: float | None = None,
        yaw_deg: float | None = None,
        *,
        present: bool = True,
        split: str | None = None,
        stamp_ns: int | None = None,
        notes: Mapping[str, Any] | None = None,
        fmt: str = "ply",
        shape: tuple[int, int] | None = None,
    ) -> None:
        """Add a cloud sample: ``clouds/NNNNNN.ply`` (or ``.pcd``, binary), then its row.

        Args:
            points_xyzrgb_c: (N, 3) or (N, 6) float, camera frame, metres (NaN kept), rgb [0, 1].
            x_m, y_m, yaw_deg, present: the label, or ``present=False`` and none (as for
                :meth:`add_image_pair`).
            split, stamp_ns, notes: as for :meth:`add_image_pair`.
            fmt: ``"ply"`` or ``"pcd"``.
            shape: (H, W) of an organised cloud, kept in the file.
        """
        self._check_open()
        if fmt not in ("ply", "pcd"):
            raise DatasetError(f"{self.root}: cloud format must be 'ply' or 'pcd', got {fmt!r}")
        try:
            P = check_xyzrgb(points_xyzrgb_c, where=f"{self.root}: sample {self.n_done}")
        except CloudError as err:
            raise DatasetError(str(err)) from err
        label = (x_m, y_m, yaw_deg)
        yaw = self._check_label(label, present, split, stamp_ns)
        extra = self._check_notes(notes)
        self._need_header(_CLOUD_HEADER, "cloud")
        rel = f"clouds/{self.n_done:06d}.{fmt}"
        try:
            if fmt == "ply":
                write_ply(self.root / rel, P, shape=shape)
            else:
                write_pcd(self.root / rel, P, shape=shape)
        except CloudError as err:
            raise DatasetError(f"{self.root}: sample {self.n_done}: {err}") from err
        self._append(
            _CLOUD_HEADER,
            {"cloud": rel, **self._label_values(label, yaw, present), "split": split,
             "stamp_ns": None if stamp_ns is None else int(stamp_ns), **extra},
            split,
        )

    # ---------------------------------------------------------------------------- closing

    def close(self) -> None:
        """Close labels.csv and let go of the folder's lock; safe to call more than once."""
        self._closed = True
        try:
            if self._fh is not None:
                self._fh.close()
                self._fh = None
        finally:
            if self._lock is not None:
                self._lock.release()

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


# ------------------------------------------------------------------------------ overwrite


def _listed_paths(root: Path) -> set[Path]:
    """Every safe relative path labels.csv names, read leniently (a damaged file still counts)."""
    labels = root / LABELS_FILE
    out: set[Path] = set()
    if not labels.is_file():
        return out
    try:
        text = labels.read_text(encoding="utf-8-sig", errors="replace")
        rows = list(csv.reader(io.StringIO(text, newline="")))
    except (OSError, csv.Error):
        return out
    if not rows:
        return out
    header = [h.strip() for h in rows[0]]
    cols = [i for i, h in enumerate(header) if h in ("cloud", "rgb", "depth")]
    for row in rows[1:]:
        for i in cols:
            if i < len(row) and row[i].strip():
                pp = PurePosixPath(row[i].strip().replace("\\", "/"))
                if not pp.is_absolute() and ".." not in pp.parts:
                    out.add(root.joinpath(*pp.parts))
    return out


def remove_dataset_files(root: str | os.PathLike[str]) -> None:
    """Remove a dataset's own files from ``root``, refusing if it holds anything else.

    The dataset's own files: dataset.json, labels.csv, every file its rows name, the writer's
    ``NNNNNN.png/.ply/.pcd`` and temporary files in the folders those rows name (or ``clouds``,
    ``rgb``, ``depth``), and temporary files of atomic writes in ``root``. Folders left empty are
    removed; dataset.json goes last, so an interrupted removal can be repeated.

    Raises:
        DatasetError: ``root`` holds no posevox dataset, or holds files that are not part of it
            (nothing is removed then).
    """
    r = Path(root)
    if not r.exists():
        return
    if not r.is_dir():
        raise DatasetError(f"{r}: exists and is not a folder")
    if not any(p.name != LOCK_FILE for p in r.iterdir()):
        return
    info = r / INFO_FILE
    try:
        data = json.loads(info.read_text(encoding="utf-8-sig"))
        ok = isinstance(data, dict) and data.get("format") == FORMAT
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        ok = False
    if not ok:
        raise DatasetError(
            f"{r}: not empty and holds no {FORMAT} dataset.json; refusing to overwrite it"
        )
    listed = _listed_paths(r)
    own_dirs = {p.parent for p in listed} | {r / d for d in _WRITER_DIRS}
    ours: list[Path] = []
    foreign: list[Path] = []
    for dirpath, _dirnames, filenames in os.walk(r):
        here = Path(dirpath)
        for fn in filenames:
            f = here / fn
            if (
                f in listed
                or (here == r and (fn in (INFO_FILE, LABELS_FILE)
                                   or (fn.endswith(".tmp") and _OWN_FILE.match(fn) is not None)))
                or (here == r and fn == LOCK_FILE)
                or (here in own_dirs and _OWN_FILE.match(fn) is not None)
            ):
                ours.append(f)
            else:
                foreign.append(f)
    if foreign:
        names = ", ".join(str(f.relative_to(r)) for f in sorted(foreign)[:3])
        more = f" and {len(foreign) - 3} more" if len(foreign) > 3 else ""
        raise DatasetError(
            f"{r}: holds files that are not part of the dataset ({names}{more}); refusing to "
            "overwrite: move them away or choose another folder"
        )
    for f in ours:
        if f.parent != r or f.name not in (INFO_FILE, LOCK_FILE):
            f.unlink()
    for d in sorted(own_dirs, key=lambda p: len(p.parts), reverse=True):
        while d != r and d.is_dir() and r in d.parents and not any(d.iterdir()):
            d.rmdir()
            d = d.parent
    (r / INFO_FILE).unlink()
