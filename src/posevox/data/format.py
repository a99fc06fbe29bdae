"""The ``posevox-dataset/1`` files: ``dataset.json`` and ``labels.csv``, parsed and written.

The layout is documented for users in ``docs/dataset-format.md``. Every fault found while parsing
raises :class:`~posevox.errors.DatasetError` whose message starts with ``FILE:LINE:`` (the line of
the offending key in dataset.json, or of the row in labels.csv) and says what was expected.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
from numpy.typing import NDArray

from posevox.errors import DatasetError, InputError
from posevox.frames import check_T
from posevox.sensing.camera import Intrinsics
from posevox.workspace import Workspace

__all__ = [
    "FORMAT",
    "INFO_FILE",
    "LABELS_FILE",
    "SPLITS",
    "DatasetInfo",
    "SampleRecord",
    "format_row",
    "parse_info",
    "parse_labels",
    "read_info",
    "read_labels",
]

FORMAT = "posevox-dataset/1"
INFO_FILE = "dataset.json"
LABELS_FILE = "labels.csv"
SPLITS = ("train", "val", "test")

_KNOWN_KEYS = ("format", "object", "T_c2b", "intrinsics", "depth_scale_m", "workspace", "sensor")
_REQUIRED_COLUMNS = ("x_m", "y_m", "yaw_deg")
_CLOUD_EXT = (".ply", ".pcd")
_NUM_LIST = re.compile(r"\[\s*((?:-?[0-9][0-9.eE+-]*\s*,\s*)*-?[0-9][0-9.eE+-]*)\s*\]")


@dataclass(eq=False)
class DatasetInfo:
    """The contents of ``dataset.json``.

    Attributes:
        object: the object's name (a lab object such as ``"mug"``, or any user name).
        T_c2b: (4, 4) float64 pose of the camera in the base frame (metres): ``p_b = T_c2b @ p_c``.
        intrinsics: the depth camera's intrinsics; required when samples are image pairs.
        depth_scale_m: metres per unit of the uint16 depth PNGs (default 1 mm).
        workspace: the box of the base frame to look at, where the dataset says.
        sensor: free-form description of the sensor (the lab writes its camera and noise config).
        extra: every other top-level key of dataset.json, preserved on read and write.
    """

    object: str
    T_c2b: NDArray[np.float64]
    intrinsics: Intrinsics | None = None
    depth_scale_m: float = 0.001
    workspace: Workspace | None = None
    sensor: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.object, str) or not self.object.strip():
            raise DatasetError(
                f"dataset info: object must be a non-empty string, got {self.object!r}"
            )
        try:
            self.T_c2b = check_T(self.T_c2b, "T_c2b")
        except InputError as err:
            raise DatasetError(f"dataset info: {err}") from err
        if isinstance(self.depth_scale_m, bool) or not (
            isinstance(self.depth_scale_m, (int, float))
            and math.isfinite(self.depth_scale_m)
            and self.depth_scale_m > 0
        ):
            raise DatasetError(
                f"dataset info: depth_scale_m must be a positive number, got {self.depth_scale_m!r}"
            )
        self.depth_scale_m = float(self.depth_scale_m)
        if not isinstance(self.sensor, dict) or not isinstance(self.extra, dict):
            raise DatasetError("dataset info: sensor and extra must be dicts")
        clash = set(self.extra) & set(_KNOWN_KEYS)
        if clash:
            raise DatasetError(
                f"dataset info: extra may not hold the format's own keys {sorted(clash)}"
            )

    def to_json(self) -> dict[str, Any]:
        """The dict written as dataset.json (``format`` first, extra keys last)."""
        out: dict[str, Any] = {
            "format": FORMAT,
            "object": self.object,
            "T_c2b": [[float(v) for v in row] for row in self.T_c2b],
        }
        if self.intrinsics is not None:
            out["intrinsics"] = self.intrinsics.to_json()
        out["depth_scale_m"] = self.depth_scale_m
        if self.workspace is not None:
            out["workspace"] = self.workspace.to_json()
        if self.sensor:
            out["sensor"] = self.sensor
        out.update(self.extra)
        return out

    def to_text(self) -> str:
        """dataset.json as text: indented JSON, each list of numbers (a T_c2b row) on one line."""
        text = json.dumps(self.to_json(), indent=2)
        return _NUM_LIST.sub(lambda m: "[" + ", ".join(
            v.strip() for v in m.group(1).split(",")) + "]", text) + "\n"

    def matches(self, other: DatasetInfo) -> list[str]:
        """The top-level dataset.json keys in which ``self`` and ``other`` differ (empty: same)."""
        a = json.loads(json.dumps(self.to_json()))
        b = json.loads(json.dumps(other.to_json()))
        return sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))


@dataclass(frozen=True)
class SampleRecord:
    """One row of ``labels.csv``.

    Attributes:
        index: 0-based row index (the sample's index in the dataset).
        x_m, y_m: the object's position in the base frame, metres; NaN where ``present`` is
            False.
        yaw_deg: the object's yaw about the base z axis, degrees in [0, 360); NaN where
            ``present`` is False.
        cloud: relative path of a PLY/PCD cloud (camera frame), or None for an image pair.
        rgb, depth: relative paths of the colour and depth PNGs, or None for a cloud.
        split: ``"train"``, ``"val"``, ``"test"`` or None (then the seeded random split applies).
        stamp_ns: capture time in nanoseconds, where known.
        line: 1-based line number in labels.csv, for error messages.
        present: whether the object is in the scene (labels.csv's optional ``present`` column,
            1 where the column is absent); a scene without it (a negative) has no label.
    """

    index: int
    x_m: float
    y_m: float
    yaw_deg: float
    cloud: str | None
    rgb: str | None
    depth: str | None
    split: str | None
    stamp_ns: int | None
    line: int
    present: bool = True

    @property
    def is_image_pair(self) -> bool:
        """True where the sample is an rgb + depth PNG pair rather than a cloud file."""
        return self.cloud is None


# ------------------------------------------------------------------------------- dataset.json


def _line_of(text: str, key: str) -> int:
    """The 1-based line of the first occurrence of ``"key"`` in a JSON text (1 if not found)."""
    pos = text.find(f'"{key}"')
    return text.count("\n", 0, pos) + 1 if pos >= 0 else 1


def parse_info(text: str, where: str = INFO_FILE) -> DatasetInfo:
    """Parse the text of a dataset.json; ``where`` names the file in error messages."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise DatasetError(f"{where}:{err.lineno}: not valid JSON ({err.msg})") from err
    if not isinstance(data, dict):
        raise DatasetError(f"{where}:1: expected a JSON object at the top level")

    def fail(key: str, msg: str) -> DatasetError:
        return DatasetError(f"{where}:{_line_of(text, key)}: {msg}")

    fmt = data.get("format")
    if fmt is None:
        raise DatasetError(f'{where}:1: no "format" key (expected "{FORMAT}")')
    if fmt != FORMAT:
        raise fail("format", f"unknown format {_short(fmt)} (this posevox reads {FORMAT!r})")
    obj = data.get("object")
    if not isinstance(obj, str) or not obj.strip():
        raise fail("object", f'"object" must be a non-empty string, got {_short(obj)}')
    if "T_c2b" not in data:
        raise DatasetError(f'{where}:1: no "T_c2b" key (the 4x4 camera pose in the base frame)')
    raw_T = data["T_c2b"]
    if not (isinstance(raw_T, list) and all(isinstance(r, list) for r in raw_T)) or any(
        isinstance(v, (bool, str)) or v is None for r in raw_T for v in r
    ):
        raise fail("T_c2b", "T_c2b must be a 4x4 nested list of numbers")
    try:
        T_c2b = check_T(raw_T, "T_c2b")
    except InputError as err:
        raise fail("T_c2b", f"{err} (expected a rigid 4x4 transform in metres)") from err
    intrinsics = None
    if data.get("intrinsics") is not None:
        try:
            intrinsics = Intrinsics.from_json(data["intrinsics"], "intrinsics")
        except InputError as err:
            raise fail("intrinsics", str(err)) from err
    scale = data.get("depth_scale_m", 0.001)
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not (
        math.isfinite(scale) and scale > 0
    ):
        raise fail("depth_scale_m", f"depth_scale_m must be a positive number, got {_short(scale)}")
    workspace = None
    if data.get("workspace") is not None:
        ws = data["workspace"]
        try:
            if not isinstance(ws, dict) or set(ws) != {"min_m", "max_m"}:
                raise InputError("workspace must be {\"min_m\": [x, y, z], \"max_m\": [x, y, z]}")
            lo, hi = ws["min_m"], ws["max_m"]
            if not all(isinstance(v, list) and len(v) == 3 for v in (lo, hi)) or any(
                isinstance(x, (bool, str)) or x is None for x in lo + hi
            ):
                raise InputError("workspace min_m and max_m must be lists of 3 numbers")
            workspace = Workspace(
                min_m=(float(lo[0]), float(lo[1]), float(lo[2])),
                max_m=(float(hi[0]), float(hi[1]), float(hi[2])),
            )
        except (InputError, TypeError, ValueError) as err:
            raise fail("workspace", str(err)) from err
    sensor = data.get("sensor") or {}
    if not isinstance(sensor, dict):
        raise fail("sensor", '"sensor" must be an object')
    extra = {k: v for k, v in data.items() if k not in _KNOWN_KEYS}
    return DatasetInfo(
        object=obj,
        T_c2b=T_c2b,
        intrinsics=intrinsics,
        depth_scale_m=float(scale),
        workspace=workspace,
        sensor=sensor,
        extra=extra,
    )


def read_info(root: str | Path) -> DatasetInfo:
    """Read and validate ``root/dataset.json``."""
    p = Path(root) / INFO_FILE
    try:
        text = p.read_text(encoding="utf-8-sig")
    except FileNotFoundError as err:
        raise DatasetError(f"{p}: missing (not a {FORMAT} folder?)") from err
    except (OSError, UnicodeDecodeError) as err:
        raise DatasetError(f"{p}: not readable as UTF-8 text ({err})") from err
    return parse_info(text, str(p))


# -------------------------------------------------------------------------------- labels.csv


def _short(value: Any, limit: int = 80) -> str:
    """``repr`` of a value from the file, cut short: one line however the file was damaged."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _number(value: str, column: str, where: str) -> float:
    try:
        x = float(value)
    except ValueError:
        raise DatasetError(f"{where}: {column} = {_short(value)} is not a number") from None
    if not math.isfinite(x):
        raise DatasetError(f"{where}: {column} = {_short(value)} is not a finite number")
    return x


def _rel_path(value: str, column: str, where: str) -> str:
    v = value.strip()
    if not v:
        raise DatasetError(f"{where}: {column} is empty (expected a file path)")
    pp = PurePosixPath(v.replace("\\", "/"))
    if pp.is_absolute() or ".." in pp.parts or (len(v) > 1 and v[1] == ":"):
        raise DatasetError(
            f"{where}: {column} = {_short(v)} must be a path relative to the dataset folder, "
            "inside it"
        )
    return pp.as_posix()


_PRESENT_VALUES = {"1": True, "0": False, "true": True, "false": False}


def _present(value: str, where: str) -> bool:
    """The ``present`` cell: 1 / 0 (or true / false, any case); empty means present."""
    if not value:
        return True
    v = _PRESENT_VALUES.get(value.lower())
    if v is None:
        raise DatasetError(f"{where}: present = {_short(value)} is not 1 or 0")
    return v


def _yaw_mod(yaw: float) -> float:
    y = yaw % 360.0
    # -1e-20 % 360 is 360.0 in floating point; the label must stay in [0, 360).
    return 0.0 if y >= 360.0 else y


def parse_labels(
    text: str,
    where: str = LABELS_FILE,
    *,
    root: Path | None = None,
    allow_empty: bool = False,
) -> tuple[list[str], list[SampleRecord]]:
    """Parse the text of a labels.csv.

    Args:
        text: the file's text.
        where: names the file in error messages.
        root: where given, every path a row names must exist as a file under ``root``.
        allow_empty: accept a header with no rows (the writer resuming a fresh dataset).

    Returns:
        The header's column names and the rows, in file order.
    """
    if not text.strip():
        raise DatasetError(f"{where}:1: empty file (expected a header with x_m, y_m, yaw_deg and "
                           "cloud or rgb, depth)")
    reader = csv.reader(io.StringIO(text, newline=""))
    header = _header(reader, where)
    records: list[SampleRecord] = []
    # Every file belongs to one row: a file named twice (two writers appending the same samples)
    # would put one capture into two samples, and across the split into train and test.
    named: dict[str, int] = {}
    try:
        for row in reader:
            if not row or (len(row) == 1 and not row[0].strip()):
                continue
            records.append(_record(row, header, len(records), reader.line_num, where, named))
    except csv.Error as err:
        raise DatasetError(f"{where}:{reader.line_num}: malformed CSV ({err})") from err
    if not records and not allow_empty:
        raise DatasetError(f"{where}:2: no samples after the header")
    with_split = [r for r in records if r.split is not None]
    if with_split and len(with_split) != len(records):
        first = next(r for r in records if r.split is None)
        raise DatasetError(
            f"{where}:{first.line}: split is empty; give every row a split or leave the column "
            "empty for posevox's seeded random split"
        )
    if root is not None:
        _check_files(records, root, where)
    return header, records


def _header(reader: Any, where: str) -> list[str]:
    """The header's column names: no column twice, the pose columns and a cloud or an image
    pair's columns."""
    try:
        header = [h.strip() for h in next(reader)]
    except csv.Error as err:
        raise DatasetError(f"{where}:1: malformed CSV header ({err})") from err
    dup = sorted({h for h in header if header.count(h) > 1 and h})
    if dup:
        raise DatasetError(f"{where}:1: column(s) {_short(dup)} appear more than once")
    missing = [c for c in _REQUIRED_COLUMNS if c not in header]
    if missing:
        raise DatasetError(
            f"{where}:1: missing column(s) {missing} (header: {_short(header, 160)})"
        )
    if ("rgb" in header) != ("depth" in header):
        raise DatasetError(f"{where}:1: an image pair needs both 'rgb' and 'depth' columns")
    if not ("cloud" in header or "rgb" in header):
        raise DatasetError(f"{where}:1: missing column 'cloud' (or 'rgb' and 'depth')")
    return header


def _record(row: list[str], header: list[str], index: int, line: int, where: str,
            named: dict[str, int]) -> SampleRecord:
    """Row ``index`` (on ``line``) of labels.csv; the files it names are added to ``named``
    (file -> line), and one named before is refused."""
    at = f"{where}:{line}"
    if len(row) != len(header):
        raise DatasetError(f"{at}: {len(row)} fields, the header has {len(header)}")
    col = {h: i for i, h in enumerate(header)}

    def get(name: str) -> str:
        return row[col[name]].strip() if name in col else ""

    cloud, rgb, depth = _files(get, header, at)
    row_files = [(c, v) for c, v in (("cloud", cloud), ("rgb", rgb), ("depth", depth))
                 if v is not None]
    for kind, name in row_files:
        if name in named:
            raise DatasetError(
                f"{at}: {kind} file {_short(name)} is already named on line "
                f"{named[name]}: each sample needs its own files (two writers at once, "
                "or a row copied?)"
            )
    named.update((name, line) for _, name in row_files)
    split = get("split") or None
    if split is not None and split not in SPLITS:
        raise DatasetError(f"{at}: split = {_short(split)} is not one of train, val, test")
    stamp_s = get("stamp_ns")
    stamp_ns = None
    if stamp_s:
        try:
            stamp_ns = int(stamp_s)
        except ValueError:
            raise DatasetError(f"{at}: stamp_ns = {_short(stamp_s)} is not an integer") from None
    present = _present(get("present"), at)
    if present:
        x_m = _number(get("x_m"), "x_m", at)
        y_m = _number(get("y_m"), "y_m", at)
        yaw_deg = _yaw_mod(_number(get("yaw_deg"), "yaw_deg", at))
    else:
        given = [c for c in _REQUIRED_COLUMNS if get(c)]
        if given:
            raise DatasetError(
                f"{at}: present = 0 (no object in the scene) but {', '.join(given)} "
                "given; leave x_m, y_m and yaw_deg empty on such a row"
            )
        x_m = y_m = yaw_deg = math.nan
    return SampleRecord(index=index, x_m=x_m, y_m=y_m, yaw_deg=yaw_deg, cloud=cloud, rgb=rgb,
                        depth=depth, split=split, stamp_ns=stamp_ns, line=line, present=present)


def _files(get: Any, header: list[str], at: str) -> tuple[str | None, str | None, str | None]:
    """A row's cloud, or its rgb and depth: relative paths inside the dataset folder."""
    has_cloud = "cloud" in header
    has_pair = "rgb" in header and "depth" in header
    cloud = get("cloud") or None
    rgb = get("rgb") or None
    depth = get("depth") or None
    if cloud and (rgb or depth):
        raise DatasetError(f"{at}: give either cloud or rgb and depth, not both")
    if cloud:
        cloud = _rel_path(cloud, "cloud", at)
    elif rgb or depth:
        rgb = _rel_path(rgb or "", "rgb", at)
        depth = _rel_path(depth or "", "depth", at)
    else:
        what = "cloud" if has_cloud and not has_pair else (
            "rgb and depth" if not has_cloud else "cloud or rgb and depth")
        raise DatasetError(f"{at}: no {what} path")
    return cloud, rgb, depth


def _check_files(records: list[SampleRecord], root: Path, where: str) -> None:
    """Every file a row names exists under ``root``; every cloud is a .ply or .pcd."""
    for r in records:
        for column, rel in (("cloud", r.cloud), ("rgb", r.rgb), ("depth", r.depth)):
            if rel is not None and not (root / rel).is_file():
                raise DatasetError(
                    f"{where}:{r.line}: {column} file {_short(rel)} does not exist"
                )
        if r.cloud is not None and PurePosixPath(r.cloud).suffix.lower() not in _CLOUD_EXT:
            raise DatasetError(
                f"{where}:{r.line}: cloud {_short(r.cloud)} is not a .ply or .pcd"
            )


def read_labels(
    root: str | Path, *, check_files: bool = True, allow_empty: bool = False
) -> tuple[list[str], list[SampleRecord]]:
    """Read and validate ``root/labels.csv`` (see :func:`parse_labels`)."""
    r = Path(root)
    p = r / LABELS_FILE
    try:
        text = p.read_text(encoding="utf-8-sig")
    except FileNotFoundError as err:
        raise DatasetError(f"{p}: missing") from err
    except (OSError, UnicodeDecodeError) as err:
        raise DatasetError(f"{p}: not readable as UTF-8 text ({err})") from err
    return parse_labels(text, str(p), root=r if check_files else None, allow_empty=allow_empty)


def format_row(header: list[str], values: dict[str, Any]) -> str:
    """One CSV line (with its newline) for ``header``; floats are written with ``repr`` (exact)."""
    cells = []
    for h in header:
        v = values.get(h)
        if v is None:
            cells.append("")
        elif isinstance(v, float):
            cells.append(repr(v))
        else:
            cells.append(str(v))
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(cells)
    return buf.getvalue()
