"""The calibration file (YAML): what every ``--calib`` option reads.

Layout (``posevox-calibration/1``)::

    format: posevox-calibration/1
    date: '2025-01-31T10:20:00+00:00'      # when it was computed (ISO 8601)
    T_c2b:                                 # camera pose in the base frame, 4x4 rows, metres
    - [0.999, 0.0, 0.01, 0.5]
    - ...
    intrinsics: {width: 512, height: 424, fx: 365.5, fy: 365.5, cx: 254.9, cy: 205.4}
    T_b2r: [...]                           # base pose in the robot frame (robot calibration)
    residuals:                             # per pair / per point, as computed
      camera_px: [0.12, 0.08, ...]
      robot_m: [0.0002, ...]

Only ``T_c2b`` is needed: a file written by hand with just that key loads (as does a JSON file
with the same keys, JSON being YAML). Unknown keys are kept in ``extra`` and written back.
"""

from __future__ import annotations

import datetime as _dt
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from posevox._io import atomic_write_text, parse_yaml, read_text
from posevox.errors import InputError
from posevox.frames import check_T
from posevox.sensing.camera import Intrinsics

__all__ = [
    "CALIBRATION_FORMAT",
    "Calibration",
    "load_T_c2b",
    "load_calibration",
    "save_calibration",
]

CALIBRATION_FORMAT = "posevox-calibration/1"
_KEYS = ("format", "date", "T_c2b", "intrinsics", "T_b2r", "residuals")


@dataclass
class Calibration:
    """The contents of a calibration file.

    Attributes:
        T_c2b: (4, 4) float64 camera pose in the base frame (``p_b = T_c2b @ p_c``), metres.
        intrinsics: the camera intrinsics the calibration used, where known.
        T_b2r: (4, 4) float64 base pose in the robot frame (``p_r = T_b2r @ p_b``), metres.
        residuals: per-pair / per-point residuals (``camera_px``, ``robot_m``) and summaries.
        date: ISO 8601 time of the calibration.
        extra: any other top-level keys, preserved.
    """

    T_c2b: NDArray[np.float64] | None = None
    intrinsics: Intrinsics | None = None
    T_b2r: NDArray[np.float64] | None = None
    residuals: dict[str, Any] = field(default_factory=dict)
    date: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_yaml_dict(self) -> dict[str, Any]:
        """The mapping written to the YAML file (keys in the documented order)."""
        out: dict[str, Any] = {"format": CALIBRATION_FORMAT, "date": self.date or now_iso()}
        if self.T_c2b is not None:
            out["T_c2b"] = [[float(v) for v in row] for row in self.T_c2b]
        if self.intrinsics is not None:
            out["intrinsics"] = self.intrinsics.to_json()
        if self.T_b2r is not None:
            out["T_b2r"] = [[float(v) for v in row] for row in self.T_b2r]
        if self.residuals:
            out["residuals"] = _plain(self.residuals)
        out.update(self.extra)
        return out


def now_iso() -> str:
    """The current time, ISO 8601 with time zone, to the second."""
    return _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value


def _matrix(data: dict[str, Any], key: str, where: str) -> NDArray[np.float64] | None:
    if key not in data or data[key] is None:
        return None
    try:
        M = np.asarray(data[key], dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InputError(f"{where}: {key}: expected a 4x4 nested list of numbers ({err})") from err
    try:
        return check_T(M, key)
    except InputError as err:
        raise InputError(f"{where}: {err}") from err


def load_calibration(path: str | os.PathLike[str], *, need_T_c2b: bool = True) -> Calibration:
    """Read a calibration file (YAML or JSON); see the module docstring for the layout.

    Args:
        path: the file.
        need_T_c2b: refuse a file without ``T_c2b`` (what ``--calib`` of predict and label need).

    Returns:
        A :class:`Calibration`. ``T_c2b`` and ``T_b2r`` are checked rigid transforms.

    Raises:
        InputError: unreadable file, bad YAML, a key of the wrong shape, or ``T_c2b`` missing;
            the message names the file and the key.
    """
    p = Path(path)
    data = parse_yaml(read_text(p, "calibration file"), str(p))
    if not isinstance(data, dict):
        raise InputError(f"{p}: expected a mapping with at least T_c2b (4x4 rows, metres)")
    fmt = data.get("format", CALIBRATION_FORMAT)
    if fmt != CALIBRATION_FORMAT:
        raise InputError(f"{p}: format {fmt!r}; expected {CALIBRATION_FORMAT}")
    T_c2b = _matrix(data, "T_c2b", str(p))
    if T_c2b is None and need_T_c2b:
        raise InputError(f"{p}: no T_c2b; expected the camera pose as a 4x4 nested list (metres)")
    intr = None
    if data.get("intrinsics") is not None:
        intr = Intrinsics.from_json(data["intrinsics"], where=f"{p}: intrinsics")
    residuals = data.get("residuals") or {}
    if not isinstance(residuals, dict):
        raise InputError(f"{p}: residuals: expected a mapping")
    date = data.get("date")
    return Calibration(
        T_c2b=T_c2b,
        intrinsics=intr,
        T_b2r=_matrix(data, "T_b2r", str(p)),
        residuals=residuals,
        date=None if date is None else str(date),
        extra={k: v for k, v in data.items() if k not in _KEYS},
    )


def load_T_c2b(path: str | os.PathLike[str]) -> NDArray[np.float64]:
    """Just the (4, 4) camera-to-base transform of a calibration file (metres)."""
    T = load_calibration(path).T_c2b
    assert T is not None  # load_calibration refuses a file without it
    return T


def save_calibration(path: str | os.PathLike[str], calib: Calibration) -> None:
    """Write ``calib`` as YAML, atomically (each matrix row on one line)."""
    text = "# posevox calibration: T_a2b is the pose of frame a in frame b, metres\n"
    text += yaml.safe_dump(
        calib.to_yaml_dict(), sort_keys=False, default_flow_style=None, width=120
    )
    atomic_write_text(path, text)


def update_calibration(
    path: str | os.PathLike[str],
    kind: str,
    residuals: dict[str, Any],
    *,
    keep_other: bool = True,
    T_c2b: NDArray[np.float64] | None = None,
    intrinsics: Intrinsics | None = None,
    T_b2r: NDArray[np.float64] | None = None,
) -> Calibration:
    """Write a new camera, plane or robot calibration into the file at ``path`` and return it.

    With ``keep_other`` the file's other entries (the other calibration, its residuals, extra
    keys) are kept; the residual entries of this ``kind`` (keys starting with ``"camera"``,
    ``"plane"`` or ``"robot"``) are replaced by ``residuals``, the given matrices replace theirs,
    and the date is now. Without ``keep_other`` (or where the file does not exist) the file is
    written afresh.

    Raises:
        InputError: ``kind`` is not one of "camera", "plane", "robot", or the existing file is
            malformed.
    """
    if kind not in ("camera", "plane", "robot"):
        raise InputError(f"update_calibration: kind must be 'camera', 'plane' or 'robot', got "
                         f"{kind!r}")
    out = Path(path)
    calib = (
        load_calibration(out, need_T_c2b=False) if keep_other and out.exists() else Calibration()
    )
    if T_c2b is not None:
        calib.T_c2b = T_c2b
    if intrinsics is not None:
        calib.intrinsics = intrinsics
    if T_b2r is not None:
        calib.T_b2r = T_b2r
    calib.residuals = {k: v for k, v in calib.residuals.items() if not k.startswith(kind)}
    calib.residuals.update(residuals)
    calib.date = now_iso()
    save_calibration(out, calib)
    return calib
