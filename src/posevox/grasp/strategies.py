"""Grasp strategies: taught gripper-to-object transforms, stored per object in a YAML file.

A strategy is the paper's ``T_g2o`` (the gripper pose in the object frame at the grasp) and the
intermediate pose ``T_pre2o`` the gripper passes through before it (the approach starts there).
An object may have several (a mug: its handle and its rim); planning tries them all.

The file format ``grasp-strategies/1`` (YAML; JSON is YAML too)::

    format: grasp-strategies/1
    object: detergent            # the object it was taught for: a built-in name or a mesh
                                 # file's stem (025_mug for .../025_mug.ply)
    gripper: franka_panda_tcp    # whose tool frame the transforms are in (a robot file's
                                 # gripper name: posevox.robots)
    robot: franka_panda          # optional: the robot it was taught with
    strategies:
    - name: handle_top           # unique within the file
      T_g2o:                     # 4x4 rows, metres: the gripper (tool centre point) pose
      - [1.0, 0.0, 0.0, 0.045]   #   in the object frame at the grasp
      - [0.0, -1.0, 0.0, 0.0]
      - [0.0, 0.0, -1.0, 0.215]
      - [0.0, 0.0, 0.0, 1.0]
      T_pre2o: ...               # the intermediate (pre-grasp) pose, same form
      note: top-down on the loop # optional free text
      yaw:                       # optional: how the grasp depends on the object's yaw
        symmetry: 1              #   1 (the default: it needs the object's yaw), n >= 2 (it also
                                 #   holds with the object turned k * 360/n degrees about the
                                 #   axis), or any (a rim or body grasp of a round part: every yaw)
        axis_xy_m: [0.0, 0.0]    #   that vertical axis in the object frame (default: its origin)
        tolerance_deg: 20        #   the grasp still holds with the yaw this far off (default 0)

Instead of a 4x4 list, a pose may be written by hand as ``{xyz_m: [x, y, z], rpy_deg: [roll,
pitch, yaw]}`` (``R = Rz(yaw) Ry(pitch) Rx(roll)``, fixed axes), e.g. a top-down grasp is
``rpy_deg: [180, 0, 0]``. Files are written with 4x4 lists. The gripper frame is the robot's
tool centre point (z out of the hand along the approach, y along the fingers' closing direction,
see :mod:`posevox.robots.model`), so a strategy belongs to the gripper it was taught with:
planning for a robot whose gripper is another is refused (:func:`check_gripper`). A file without
``gripper`` was taught with the Franka Panda's hand, as every file before robots had names.

A strategy without ``yaw`` needs the object's yaw as taught (order 1, no tolerance declared):
files written before the field existed read as they did. See :class:`YawDependence`.

Built-in objects carry their strategies as package data (``posevox/grasp/data/NAME.yaml``); a
run folder may carry its object's file as ``grasp_strategies.yaml``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from posevox._io import atomic_write_text, read_text
from posevox.calibration.io import parse_yaml
from posevox.errors import InputError
from posevox.frames import T_from_Rt, check_T

__all__ = [
    "ANY",
    "DEFAULT_GRIPPER",
    "RUN_STRATEGIES",
    "STRATEGIES_FORMAT",
    "GraspStrategy",
    "StrategySet",
    "YawDependence",
    "builtin_strategies_path",
    "check_gripper",
    "find_strategies",
    "load_strategies",
    "object_key",
    "parse_yaw",
    "pose_from_yaml",
    "save_strategies",
]

STRATEGIES_FORMAT = "grasp-strategies/1"
RUN_STRATEGIES = "grasp_strategies.yaml"
DEFAULT_GRIPPER = "franka_panda_tcp"
"""The gripper of a file that names none: the default robot's (``posevox.robots.load_robot()
.tool_name``, the Franka Panda's hand; written out here so that reading a strategy file needs no
PyBullet, and checked against the robot file by the tests)."""


ANY = 0
"""``YawDependence.symmetry`` of a grasp that holds at every yaw about its axis (``any``)."""


@dataclass(frozen=True)
class YawDependence:
    """How a grasp depends on the object's yaw (rotation about the base z axis).

    Attributes:
        symmetry: 1: the grasp needs the yaw it was taught at; n >= 2: it also holds with the
            object turned by k * 360 / n degrees about ``axis_xy_m`` (a handle-less bottle
            grasped across its body: 2); :data:`ANY` (0, written ``any``): it holds at every
            turn about the axis (a rim grasp of a round cup, about the rim's axis).
        axis_xy_m: (x, y) of that vertical axis in the object frame, metres. An object frame's
            origin is seldom on its axis (a scanned mug's is 2.7 cm off): a rim grasp turned
            about the origin would miss the rim.
        tolerance_deg: the grasp still holds with the yaw this far off (measured, e.g. with
            ``bench/grasp_budget.py``); 0: not declared.
    """

    symmetry: int = 1
    axis_xy_m: tuple[float, float] = (0.0, 0.0)
    tolerance_deg: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.symmetry, int) or self.symmetry < 0:
            raise InputError(f"yaw symmetry must be a whole number >= 1 or any, got "
                             f"{self.symmetry!r}")
        if len(self.axis_xy_m) != 2 or not all(math.isfinite(v) and abs(v) < 1.0
                                               for v in self.axis_xy_m):
            raise InputError(f"yaw axis_xy_m must be two finite numbers under 1 m, got "
                             f"{self.axis_xy_m!r}")
        if not (math.isfinite(self.tolerance_deg) and 0.0 <= self.tolerance_deg < 180.0):
            raise InputError(f"yaw tolerance_deg must be in [0, 180), got {self.tolerance_deg!r}")

    @property
    def free(self) -> bool:
        """The grasp holds at every yaw about its axis (``symmetry: any``)."""
        return self.symmetry == ANY

    @property
    def declared(self) -> bool:
        """Anything beyond the default (order 1, no tolerance)."""
        return self != YawDependence()

    def period_deg(self) -> float:
        """The turn after which the grasp repeats: 360 / order (0 for ``any``)."""
        return 0.0 if self.free else 360.0 / self.symmetry

    def turns_deg(self, free_step_deg: float) -> list[float]:
        """The turns about the axis under which the grasp is the same grasp: 0, 360/n, ...; for
        ``any`` every ``free_step_deg``."""
        step = free_step_deg if self.free else self.period_deg()
        return [float(a) for a in np.arange(0.0, 360.0 - 1e-9, step)]

    def turn(self, turn_deg: float) -> NDArray[np.float64]:
        """(4, 4) the object-frame transform turning a grasp ``turn_deg`` about the axis."""
        ax = np.array([self.axis_xy_m[0], self.axis_xy_m[1], 0.0])
        R = Rotation.from_euler("z", turn_deg, degrees=True).as_matrix()
        return T_from_Rt(R, ax - R @ ax)

    def describe(self) -> str:
        """One phrase: ``any yaw``, ``order 2 (+-20 deg)``, ``needs the yaw``."""
        if self.free:
            return "any yaw"
        core = "needs the yaw" if self.symmetry == 1 else f"order {self.symmetry}"
        return core + (f" (+-{self.tolerance_deg:g} deg)" if self.tolerance_deg else "")

    def to_yaml(self) -> dict[str, Any]:
        """The mapping written for it (``symmetry``, ``axis_xy_m``, ``tolerance_deg``)."""
        return {"symmetry": "any" if self.free else self.symmetry,
                "axis_xy_m": [round(float(v), 6) for v in self.axis_xy_m],
                "tolerance_deg": round(float(self.tolerance_deg), 3)}


def parse_yaw(value: Any, where: str) -> YawDependence:
    """A :class:`YawDependence` from a strategy's ``yaw`` mapping (see the module docstring).

    Raises:
        InputError: not a mapping, an unknown key, or a field that does not parse (the message
            starts with ``where``).
    """
    if value is None:
        return YawDependence()
    if not isinstance(value, dict):
        raise InputError(f"{where}: expected a mapping with symmetry, axis_xy_m, tolerance_deg")
    unknown = set(value) - {"symmetry", "axis_xy_m", "tolerance_deg"}
    if unknown:
        raise InputError(f"{where}: unknown field {', '.join(sorted(map(str, unknown)))} "
                         f"(has symmetry, axis_xy_m, tolerance_deg)")
    sym = value.get("symmetry", 1)
    if isinstance(sym, str) and sym.strip().lower() == "any":
        order = ANY
    elif isinstance(sym, int) and not isinstance(sym, bool) and sym >= 1:
        order = sym
    else:
        raise InputError(f"{where}: symmetry {sym!r}: expected a whole number >= 1 or any")
    axis = value.get("axis_xy_m", [0.0, 0.0])
    try:
        ax = tuple(float(v) for v in axis)
    except (TypeError, ValueError) as err:
        raise InputError(f"{where}: axis_xy_m {axis!r}: expected [x, y] in metres") from err
    tol = value.get("tolerance_deg", 0.0)
    if isinstance(tol, bool) or not isinstance(tol, (int, float)):
        raise InputError(f"{where}: tolerance_deg {tol!r}: expected degrees")
    try:
        return YawDependence(order, ax, float(tol))  # type: ignore[arg-type]
    except InputError as err:
        raise InputError(f"{where}: {err}") from err


@dataclass(frozen=True)
class GraspStrategy:
    """One taught grasp.

    Attributes:
        name: unique within its file.
        T_g2o: (4, 4) the gripper (tool) pose in the object frame at the grasp, metres.
        T_pre2o: (4, 4) the intermediate (pre-grasp) gripper pose in the object frame.
        note: free text.
        yaw: how the grasp depends on the object's yaw (default: it needs it).
    """

    name: str
    T_g2o: NDArray[np.float64]
    T_pre2o: NDArray[np.float64]
    note: str = ""
    yaw: YawDependence = field(default_factory=YawDependence)

    def to_yaml(self) -> dict[str, Any]:
        """The mapping written for this strategy."""
        out: dict[str, Any] = {
            "name": self.name,
            "T_g2o": [[round(float(v), 9) for v in row] for row in self.T_g2o],
            "T_pre2o": [[round(float(v), 9) for v in row] for row in self.T_pre2o],
        }
        if self.note:
            out["note"] = self.note
        if self.yaw.declared:
            out["yaw"] = self.yaw.to_yaml()
        return out

    def turned(self, turn_deg: float) -> GraspStrategy:
        """The same strategy with the grasp turned ``turn_deg`` about its yaw axis."""
        if turn_deg == 0.0:
            return self
        D = self.yaw.turn(turn_deg)
        return replace(self, T_g2o=D @ self.T_g2o, T_pre2o=D @ self.T_pre2o)


@dataclass(frozen=True)
class StrategySet:
    """The strategies of one object, as in one file.

    Attributes:
        object: the object they were taught for (a built-in name or a mesh file's stem).
        strategies: at least one, names unique.
        gripper: whose tool frame the transforms are in (a robot file's gripper name,
            :attr:`posevox.robots.RobotModel.tool_name`).
        source: the file they were read from ("" when made in memory).
        extra: the file's other top-level fields, kept as they are.
        robot: the robot they were taught with ("" where the file does not say).
    """

    object: str
    strategies: tuple[GraspStrategy, ...]
    gripper: str = DEFAULT_GRIPPER
    source: str = ""
    extra: dict[str, Any] = field(default_factory=dict)
    robot: str = ""

    def names(self) -> list[str]:
        """The strategies' names in file order."""
        return [s.name for s in self.strategies]

    def select(self, names: list[str] | None) -> StrategySet:
        """Only the named strategies (None: all); an unknown name raises :class:`InputError`."""
        if not names:
            return self
        unknown = [n for n in names if n not in self.names()]
        if unknown:
            raise InputError(
                f"{self.source or self.object}: no strategy {', '.join(unknown)} "
                f"(has {', '.join(self.names())})")
        keep = tuple(s for s in self.strategies if s.name in names)
        return replace(self, strategies=keep)


def object_key(obj: str) -> str:
    """The name a strategy file records for an object: a built-in name as it is, a mesh
    file's stem (``.../025_mug.ply`` -> ``025_mug``)."""
    p = Path(obj)
    return p.stem if p.suffix else obj


def pose_from_yaml(value: Any, where: str) -> NDArray[np.float64]:
    """(4, 4) a pose as strategy files write it: a 4x4 nested list (checked rigid) or
    ``{xyz_m: [x, y, z], rpy_deg: [roll, pitch, yaw]}`` (``R = Rz Ry Rx``, fixed axes).

    Raises:
        InputError: naming ``where`` and the problem.
    """
    if isinstance(value, dict):
        if set(value) - {"xyz_m", "rpy_deg"} or "xyz_m" not in value:
            raise InputError(f"{where}: expected a 4x4 list or {{xyz_m: [3], rpy_deg: [3]}}")
        try:
            xyz = np.asarray(value["xyz_m"], dtype=np.float64).reshape(3)
            rpy = np.asarray(value.get("rpy_deg", [0, 0, 0]), dtype=np.float64).reshape(3)
        except (TypeError, ValueError) as err:
            raise InputError(f"{where}: xyz_m and rpy_deg need 3 numbers each") from err
        if not (np.isfinite(xyz).all() and np.isfinite(rpy).all()):
            raise InputError(f"{where}: NaN or infinity")
        return T_from_Rt(Rotation.from_euler("xyz", rpy, degrees=True).as_matrix(), xyz)
    try:
        M = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InputError(f"{where}: expected a 4x4 nested list of numbers ({err})") from err
    try:
        return check_T(M, where)
    except InputError as err:
        raise InputError(f"{err} (not a rigid transform)") from err


def load_strategies(path: str | os.PathLike[str]) -> StrategySet:
    """Read a ``grasp-strategies/1`` file (see the module docstring).

    Raises:
        InputError: unreadable, not YAML, another format, no strategy, a duplicate name, or a
            transform that is not a rigid 4x4 (the message names the file and the strategy).
    """
    p = Path(path)
    data = parse_yaml(read_text(p, "grasp strategy file"), str(p))
    if not isinstance(data, dict):
        raise InputError(f"{p}: expected a mapping with format, object and strategies")
    fmt = data.get("format")
    if fmt != STRATEGIES_FORMAT:
        raise InputError(f"{p}: format {fmt!r}; expected {STRATEGIES_FORMAT}")
    obj = data.get("object")
    if not isinstance(obj, str) or not obj:
        raise InputError(f"{p}: 'object' must name the object the strategies are for")
    items = data.get("strategies")
    if not isinstance(items, list) or not items:
        raise InputError(f"{p}: 'strategies' must be a non-empty list")
    out: list[GraspStrategy] = []
    for i, item in enumerate(items):
        if not isinstance(item, dict):
            raise InputError(f"{p}: strategies[{i}]: expected a mapping")
        name = item.get("name")
        if not isinstance(name, str) or not name:
            raise InputError(f"{p}: strategies[{i}]: needs a name")
        if name in [s.name for s in out]:
            raise InputError(f"{p}: strategies[{i}]: the name {name!r} is used twice")
        for key in ("T_g2o", "T_pre2o"):
            if key not in item:
                raise InputError(f"{p}: strategy {name!r}: missing {key}")
        out.append(GraspStrategy(
            name=name,
            T_g2o=pose_from_yaml(item["T_g2o"], f"{p}: strategy {name!r}: T_g2o"),
            T_pre2o=pose_from_yaml(item["T_pre2o"], f"{p}: strategy {name!r}: T_pre2o"),
            note=str(item.get("note") or ""),
            yaw=parse_yaw(item.get("yaw"), f"{p}: strategy {name!r}: yaw"),
        ))
    extra = {k: v for k, v in data.items() if k not in ("format", "object", "gripper", "robot",
                                                          "strategies")}
    return StrategySet(obj, tuple(out), str(data.get("gripper") or DEFAULT_GRIPPER), str(p),
                       extra, str(data.get("robot") or ""))


def save_strategies(path: str | os.PathLike[str], strategies: StrategySet) -> None:
    """Write ``strategies`` as a ``grasp-strategies/1`` file, atomically."""
    doc: dict[str, Any] = {
        "format": STRATEGIES_FORMAT,
        "object": strategies.object,
        "gripper": strategies.gripper,
        **({"robot": strategies.robot} if strategies.robot else {}),
        **strategies.extra,
        "strategies": [s.to_yaml() for s in strategies.strategies],
    }
    text = "# posevox grasp strategies: T_a2b is the pose of frame a in frame b, metres\n"
    text += yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=100)
    atomic_write_text(path, text)


def builtin_strategies_path(obj: str) -> Path | None:
    """The packaged strategy file of a built-in object, or None."""
    ref = resources.files("posevox.grasp") / "data" / f"{obj}.yaml"
    return Path(str(ref)) if ref.is_file() else None


def check_gripper(strategies: StrategySet, robot: Any) -> StrategySet:
    """``strategies`` where they were taught with ``robot``'s gripper; refused otherwise.

    A strategy's ``T_g2o`` is a pose of the gripper's tool frame: the same numbers on another
    gripper put other fingers (longer, wider, opening less) elsewhere on the object, so they
    are not re-expressed but taught again for that gripper. The arm may differ: a strategy
    holds for any arm that carries the same gripper, and reaching it is the planner's job.

    Args:
        strategies: the object's strategies.
        robot: a :class:`posevox.robots.RobotModel`.

    Raises:
        InputError: naming the file, the gripper it was taught with and the robot's.
    """
    if strategies.gripper == robot.tool_name:
        return strategies
    taught = f"{strategies.gripper!r}" + (f" on {strategies.robot}" if strategies.robot else "")
    raise InputError(
        f"{strategies.source or strategies.object}: taught with the gripper {taught}, not "
        f"{robot.name}'s {robot.tool_name!r}: T_g2o is a pose of the gripper's tool frame and "
        f"does not carry over to other fingers; teach the object with this robot (posevox "
        f"teach --robot {robot.name})")


def find_strategies(
    obj: str,
    path: str | os.PathLike[str] | None = None,
    run_dir: str | os.PathLike[str] | None = None,
    robot: Any = None,
) -> StrategySet:
    """The strategies for ``obj``: the given file, else the run's ``grasp_strategies.yaml``,
    else the built-in object's packaged file (taught with the Franka Panda's hand).

    Args:
        robot: a :class:`posevox.robots.RobotModel`: the strategies must be its gripper's
            (:func:`check_gripper`); None: not checked.

    Raises:
        InputError: none found, the file was taught for another object, or with another
            gripper than ``robot``'s (named).
    """
    candidates: list[Path] = []
    if path is not None:
        candidates.append(Path(path))
    else:
        if run_dir is not None and (Path(run_dir) / RUN_STRATEGIES).is_file():
            candidates.append(Path(run_dir) / RUN_STRATEGIES)
        builtin = builtin_strategies_path(obj)
        if builtin is not None:
            candidates.append(builtin)
    if not candidates:
        raise InputError(
            f"no grasp strategies for {obj!r}: teach some with `posevox teach` and pass "
            f"--strategies FILE")
    s = load_strategies(candidates[0])
    if object_key(s.object) != object_key(obj):
        raise InputError(
            f"{candidates[0]}: strategies taught for {s.object!r}, not for {object_key(obj)!r}")
    return s if robot is None else check_gripper(s, robot)
