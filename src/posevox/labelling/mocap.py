"""MoCap streams of one rigid body: OptiTrack Motive CSV exports and a plain CSV.

Both readers return a :class:`MocapTrack`: the rigid body's pose in the base frame (the paper sets
the OptiTrack frame as the base frame by placing the ground plane on the workbench), z up, metres,
one row per MoCap frame, with NaN where the body was not tracked.

Formats:
    * Motive (``Format Version`` first line): a multi-line header (take metadata, then rows of
      type, name, ID, property and axis per column), then ``Frame, Time (Seconds), ...``; rotation
      must be exported as quaternions (X, Y, Z, W); ``Length Units`` is honoured. Motive's global
      frame is y up by default: with ``up_axis="y"`` positions and orientations are turned to z
      up as ``(x, y, z)_base = (X, -Z, Y)`` (the mapping of the ROS ``mocap_optitrack`` driver),
      applied to both the global frame and the body's own axes, so the body's orientation when
      it was defined (aligned with the global axes) stays the identity: yaw 0, as in the paper.
      Empty cells mean the body was not tracked in that frame.
    * Plain: a header naming ``stamp_ns,x,y,z,qx,qy,qz,qw`` (any order, extra columns ignored);
      base frame, metres, z up; empty or ``nan`` cells mean not tracked.

Stamps are on the MoCap's own clock (Motive: take time); the labeller maps a cloud stamp to it with
a clock offset (:mod:`posevox.labelling.clock`).
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from posevox._io import atomic_write_text, read_csv_columns, read_text
from posevox.errors import InputError

__all__ = [
    "PLAIN_COLUMNS",
    "MocapTrack",
    "read_mocap",
    "read_motive_csv",
    "read_plain_csv",
    "up_to_z",
    "write_motive_csv",
    "write_plain_csv",
]

PLAIN_COLUMNS = ("stamp_ns", "x", "y", "z", "qx", "qy", "qz", "qw")
_LENGTH_UNITS = {"meters": 1.0, "centimeters": 0.01, "millimeters": 0.001}
# (x, y, z)_base = C @ (X, Y, Z)_motive for a y-up Motive frame (mocap_optitrack's convention).
_Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


@dataclass
class MocapTrack:
    """The rigid body's poses over time.

    Attributes:
        stamp_ns: (N,) int64, strictly increasing, the MoCap clock in nanoseconds.
        position_m: (N, 3) float64, the body's origin in the base frame (z up), NaN if not tracked.
        quat_xyzw: (N, 4) float64 unit quaternions, body-to-base rotation, NaN if not tracked.
        lines: (N,) int64, the 1-based line of each row in the source file (for messages).
        source: the file the track came from.
    """

    stamp_ns: NDArray[np.int64]
    position_m: NDArray[np.float64]
    quat_xyzw: NDArray[np.float64]
    lines: NDArray[np.int64]
    source: str = "mocap"

    @property
    def tracked(self) -> NDArray[np.bool_]:
        """(N,) True where the body was tracked."""
        return np.asarray(
            np.isfinite(self.position_m).all(axis=1) & np.isfinite(self.quat_xyzw).all(axis=1)
        )

    def __len__(self) -> int:
        return int(self.stamp_ns.shape[0])

    def T_o2b(self, i: int) -> NDArray[np.float64]:
        """The 4x4 pose of row ``i`` (object = rigid body frame, in the base frame)."""
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(self.quat_xyzw[i]).as_matrix()
        T[:3, 3] = self.position_m[i]
        return T


def up_to_z(
    position: NDArray[np.float64], quat_xyzw: NDArray[np.float64], up_axis: str
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Turn (N, 3) positions and (N, 4) quaternions from a ``"y"`` or ``"z"`` up frame to z up."""
    if up_axis == "z":
        return position, quat_xyzw
    if up_axis != "y":
        raise InputError(f"up axis {up_axis!r}: expected 'y' or 'z'")
    C = _Y_UP_TO_Z_UP
    pos = position @ C.T
    quat = np.full_like(quat_xyzw, np.nan)
    ok = np.isfinite(quat_xyzw).all(axis=1)
    if ok.any():
        rc = Rotation.from_matrix(C)
        quat[ok] = (rc * Rotation.from_quat(quat_xyzw[ok]) * rc.inv()).as_quat()
    return pos, quat


def _finish(
    path: Path,
    stamps: list[int],
    pos: list[list[float]],
    quat: list[list[float]],
    lines: list[int],
) -> MocapTrack:
    if len(stamps) < 2:
        raise InputError(f"{path}: expected at least 2 MoCap rows, got {len(stamps)}")
    s = np.asarray(stamps, dtype=np.int64)
    ln = np.asarray(lines, dtype=np.int64)
    bad = np.nonzero(np.diff(s) <= 0)[0]
    if bad.size:
        i = int(bad[0]) + 1
        raise InputError(
            f"{path}: line {ln[i]}: time {s[i] / 1e9:.9f} s is not after the previous row's "
            f"{s[i - 1] / 1e9:.9f} s; expected strictly increasing time"
        )
    P = np.asarray(pos, dtype=np.float64).reshape(-1, 3)
    Q = np.asarray(quat, dtype=np.float64).reshape(-1, 4)
    lost = ~(np.isfinite(P).all(axis=1) & np.isfinite(Q).all(axis=1))
    P[lost] = np.nan
    Q[lost] = np.nan
    norm = np.linalg.norm(Q, axis=1)
    bad_q = np.nonzero(~lost & ((norm < 0.5) | (norm > 1.5)))[0]
    if bad_q.size:
        i = int(bad_q[0])
        raise InputError(
            f"{path}: line {ln[i]}: quaternion norm {norm[i]:.3g}; expected a unit quaternion"
        )
    Q[~lost] /= norm[~lost, None]
    return MocapTrack(stamp_ns=s, position_m=P, quat_xyzw=Q, lines=ln, source=str(path))


def _float(cell: str, path: Path, line: int, what: str) -> float:
    text = cell.strip()
    if text == "" or text.lower() == "nan":
        return math.nan
    try:
        value = float(text)
    except ValueError as err:
        raise InputError(f"{path}: line {line}: {what} {text!r} is not a number") from err
    if not math.isfinite(value):
        raise InputError(f"{path}: line {line}: {what} {text!r} is not finite")
    return value


def read_plain_csv(path: str | os.PathLike[str]) -> MocapTrack:
    """Read a plain CSV with header ``stamp_ns,x,y,z,qx,qy,qz,qw`` (base frame, metres, z up).

    Rows with an empty or ``nan`` pose cell are kept as not tracked. Raises :class:`InputError`
    naming the file and line for missing columns, bad numbers and non-increasing stamps.
    """
    p = Path(path)
    col, rows = read_csv_columns(
        p, PLAIN_COLUMNS, what="MoCap file", expected=",".join(PLAIN_COLUMNS)
    )
    stamps: list[int] = []
    pos: list[list[float]] = []
    quat: list[list[float]] = []
    lines: list[int] = []
    for k, row in rows:
        text = row[col["stamp_ns"]].strip()
        try:
            stamp = int(text)
        except ValueError as err:
            raise InputError(f"{p}: line {k}: stamp_ns {text!r} is not an integer") from err
        stamps.append(stamp)
        pos.append([_float(row[col[c]], p, k, c) for c in ("x", "y", "z")])
        quat.append([_float(row[col[c]], p, k, c) for c in ("qx", "qy", "qz", "qw")])
        lines.append(k)
    return _finish(p, stamps, pos, quat, lines)


def _motive_meta(first: Sequence[str]) -> dict[str, str]:
    cells = [c.strip() for c in first]
    return {cells[i]: cells[i + 1] for i in range(0, len(cells) - 1, 2) if cells[i]}


def read_motive_csv(
    path: str | os.PathLike[str], *, rigid_body: str | None = None, up_axis: str = "y"
) -> MocapTrack:
    """Read one rigid body from an OptiTrack Motive CSV export.

    Args:
        path: the CSV file (``Format Version`` on its first line).
        rigid_body: the rigid body's name; may be omitted when the file holds exactly one.
        up_axis: ``"y"`` (Motive's default) or ``"z"`` (exports made with the z-up option).

    Returns:
        The track on the take's clock (``Time (Seconds)`` as nanoseconds), base frame, z up.

    Raises:
        InputError: naming the file and line: not a quaternion export, no such rigid body, missing
            rotation/position columns, bad numbers, non-increasing time.
    """
    p = Path(path)
    if up_axis not in ("y", "z"):
        raise InputError(f"up axis {up_axis!r}: expected 'y' or 'z'")
    rows = list(csv.reader(io.StringIO(read_text(p, "MoCap file"))))
    if not rows or not rows[0] or rows[0][0].strip() != "Format Version":
        raise InputError(f"{p}: line 1: expected a Motive export starting with 'Format Version'")
    meta = _motive_meta(rows[0])
    rotation_type = meta.get("Rotation Type", "Quaternion")
    if rotation_type.lower() != "quaternion":
        raise InputError(
            f"{p}: line 1: rotation type {rotation_type!r}; expected a Quaternion export"
        )
    units = meta.get("Length Units", "Meters")
    scale = _LENGTH_UNITS.get(units.lower())
    if scale is None:
        raise InputError(
            f"{p}: line 1: length units {units!r}; expected one of Meters, Centimeters, Millimeters"
        )
    head = next(
        (
            i
            for i, r in enumerate(rows)
            if len(r) >= 2 and r[0].strip() == "Frame" and r[1].strip().startswith("Time")
        ),
        None,
    )
    if head is None or head < 2:
        raise InputError(
            f"{p}: no 'Frame,Time (Seconds),...' header row; expected Motive's multi-line header"
        )
    time_unit = rows[head][1].strip()
    time_scale = 1e-3 if "millisecond" in time_unit.lower() else 1.0

    def cells(r: int) -> list[str]:
        return [c.strip() for c in rows[r]]

    type_row = next(
        (
            r
            for r in range(1, head)
            if any(c in ("Rigid Body", "Marker", "Rigid Body Marker") for c in cells(r))
        ),
        None,
    )
    if type_row is None or type_row + 1 >= head:
        raise InputError(f"{p}: no row of column types ('Rigid Body') above line {head + 1}")
    types_, names, props, axes = cells(type_row), cells(type_row + 1), cells(head - 1), cells(head)
    ncol = len(axes)

    def at(row: list[str], j: int) -> str:
        return row[j] if j < len(row) else ""

    bodies = sorted({at(names, j) for j in range(ncol) if at(types_, j) == "Rigid Body"})
    if not bodies:
        raise InputError(f"{p}: line {type_row + 1}: no Rigid Body columns")
    if rigid_body is None:
        if len(bodies) > 1:
            raise InputError(f"{p}: several rigid bodies ({', '.join(bodies)}); choose one")
        rigid_body = bodies[0]
    if rigid_body not in bodies:
        raise InputError(f"{p}: no rigid body {rigid_body!r} (rigid bodies: {', '.join(bodies)})")
    want = {("Rotation", a): None for a in "XYZW"} | {("Position", a): None for a in "XYZ"}
    cols: dict[tuple[str, str], int] = {}
    for j in range(2, ncol):
        key = (at(props, j), at(axes, j))
        if at(types_, j) == "Rigid Body" and at(names, j) == rigid_body and key in want:
            cols.setdefault(key, j)
    missing = [f"{k[0]} {k[1]}" for k in want if k not in cols]
    if missing:
        raise InputError(
            f"{p}: line {head + 1}: rigid body {rigid_body!r} lacks column(s) "
            f"{', '.join(missing)}; "
            "expected Rotation X,Y,Z,W and Position X,Y,Z"
        )
    width = max(cols.values()) + 1
    stamps: list[int] = []
    pos: list[list[float]] = []
    quat: list[list[float]] = []
    lines: list[int] = []
    for r in range(head + 1, len(rows)):
        row = rows[r]
        k = r + 1
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) < 2:
            raise InputError(f"{p}: line {k}: {len(row)} cells; expected Frame, Time and the pose")
        t_s = _float(row[1], p, k, "time")
        if math.isnan(t_s):
            raise InputError(f"{p}: line {k}: empty time cell")
        stamps.append(round(t_s * time_scale * 1e9))
        if len(row) < width:
            # Motive keeps every comma; a short row is a cut file, not a lost body.
            raise InputError(f"{p}: line {k}: {len(row)} cells, expected at least {width}")
        pos.append(
            [_float(row[cols[("Position", a)]], p, k, f"Position {a}") * scale for a in "XYZ"]
        )
        quat.append([_float(row[cols[("Rotation", a)]], p, k, f"Rotation {a}") for a in "XYZW"])
        lines.append(k)
    track = _finish(p, stamps, pos, quat, lines)
    track.position_m, track.quat_xyzw = up_to_z(track.position_m, track.quat_xyzw, up_axis)
    return track


def read_mocap(
    path: str | os.PathLike[str],
    *,
    fmt: str = "auto",
    rigid_body: str | None = None,
    up_axis: str = "y",
) -> MocapTrack:
    """Read a MoCap CSV: ``fmt`` ``"motive"``, ``"plain"`` or ``"auto"`` (by the first line).

    ``rigid_body`` and ``up_axis`` apply to Motive exports only (plain CSVs are z up).
    """
    p = Path(path)
    if fmt == "auto":
        try:
            with open(p, encoding="utf-8-sig", errors="replace") as f:
                first = f.readline()
        except FileNotFoundError as err:
            raise InputError(f"{p}: no such MoCap file") from err
        except OSError as err:
            raise InputError(f"{p}: not readable ({err})") from err
        fmt = "motive" if first.startswith("Format Version") else "plain"
    if fmt == "motive":
        return read_motive_csv(p, rigid_body=rigid_body, up_axis=up_axis)
    if fmt == "plain":
        return read_plain_csv(p)
    raise InputError(f"MoCap format {fmt!r}: expected 'auto', 'motive' or 'plain'")


def _cell(v: float, digits: int = 6) -> str:
    return "" if not math.isfinite(v) else f"{v:.{digits}f}"


def write_plain_csv(path: str | os.PathLike[str], track: MocapTrack) -> None:
    """Write ``track`` as a plain CSV ``stamp_ns,x,y,z,qx,qy,qz,qw`` (empty cells: not tracked)."""
    out = [",".join(PLAIN_COLUMNS)]
    for s, P, Q in zip(track.stamp_ns, track.position_m, track.quat_xyzw):
        out.append(",".join([str(int(s)), *(_cell(v, 7) for v in P), *(_cell(v, 8) for v in Q)]))
    atomic_write_text(path, "\n".join(out) + "\n")


def write_motive_csv(
    path: str | os.PathLike[str],
    track: MocapTrack,
    *,
    rigid_body: str,
    frame_rate_hz: float,
    up_axis: str = "y",
    take_name: str = "Take posevox",
) -> None:
    """Write ``track`` as Motive 2.x writes a CSV export (quaternions, metres, one rigid body).

    Stamps become ``Time (Seconds)`` and ``Frame`` is ``round(time * frame_rate_hz)``; with
    ``up_axis="y"`` the z-up track is turned back into Motive's y-up frame.
    """
    C = _Y_UP_TO_Z_UP
    pos, quat = track.position_m, track.quat_xyzw
    if up_axis == "y":
        pos = pos @ C  # the inverse of C is its transpose
        quat = np.full_like(track.quat_xyzw, np.nan)
        ok = np.isfinite(track.quat_xyzw).all(axis=1)
        rc = Rotation.from_matrix(C)
        if ok.any():
            quat[ok] = (rc.inv() * Rotation.from_quat(track.quat_xyzw[ok]) * rc).as_quat()
    elif up_axis != "z":
        raise InputError(f"up axis {up_axis!r}: expected 'y' or 'z'")
    n = len(track)
    meta = [
        "Format Version",
        "1.23",
        "Take Name",
        take_name,
        "Capture Frame Rate",
        f"{frame_rate_hz:.6f}",
        "Export Frame Rate",
        f"{frame_rate_hz:.6f}",
        "Capture Start Time",
        "2024-01-01 10.00.00.000 AM",
        "Total Frames in Take",
        str(n),
        "Total Exported Frames",
        str(n),
        "Rotation Type",
        "Quaternion",
        "Length Units",
        "Meters",
        "Coordinate Space",
        "Global",
    ]
    k = 8  # rotation X, Y, Z, W, position X, Y, Z, mean marker error
    lines = [
        ",".join(meta),
        "",
        ",Type," + ",".join(["Rigid Body"] * k),
        ",Name," + ",".join([rigid_body] * k),
        ",ID," + ",".join(["1"] * k),
        ",," + ",".join(["Rotation"] * 4 + ["Position"] * 3 + ["Mean Marker Error"]),
        "Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,",
    ]
    for s, P, Q in zip(track.stamp_ns, pos, quat):
        t_s = int(s) / 1e9
        err = "0.000150" if np.isfinite(P).all() else ""
        cells = [
            str(round(t_s * frame_rate_hz)),
            f"{t_s:.6f}",
            *(_cell(v, 8) for v in Q),
            *(_cell(v, 7) for v in P),
            err,
        ]
        lines.append(",".join(cells))
    atomic_write_text(path, "\n".join(lines) + "\n")
