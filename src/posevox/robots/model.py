"""A robot as posevox plans for it: a small robot file beside a URDF.

The file format ``posevox-robot/1`` (YAML)::

    format: posevox-robot/1
    name: my_ur5e                 # the robot's name (strategies record it)
    urdf: ur5e.urdf               # relative to this file (or to urdf_root)
    urdf_root: pybullet_data      # optional: the URDF lies in pybullet_data's folder
    base_link: base_link          # the robot frame r: what T_b2r and the plans are in
    tool_link: tool0              # the link whose frame is (or carries) the gripper frame g
    tcp: {xyz_m: [0, 0, 0.15], rpy_deg: [0, 0, 0]}   # optional: g in tool_link's frame
    home_q_rad: [0, -1.57, 1.57, -1.57, -1.57, 0]     # one per arm joint, base to tool
    gripper:                      # optional (the simulated cell needs one)
      name: robotiq_2f85_tcp      # whose tool frame taught strategies are in
      joints: [finger_joint]      # the gripper's movable joints
      open: [0.0]                 # their positions open and closed (m or rad)
      closed: [0.8]
      finger_links: [left_pad, right_pad]   # contact with these holds the object
      force: 35                   # each joint's force (N) or torque (N m) when gripping
    cell: {xyz_b_m: [0.52, 0.70, -0.02], yaw_deg: -88}   # optional: where it stands in the
                                                         # simulated cell (base frame)

The arm joints are the URDF's movable joints on the chain from ``base_link`` to ``tool_link``,
in order; their limits come from the URDF. Instead of ``joints``/``open``/``closed``/
``finger_links``, ``gripper: generate: {mount_link: ..., opening_m: ...}`` attaches posevox's
parallel gripper (:mod:`posevox.robots.gripper`); ``tool_link`` is then its TCP.

The gripper frame ``g`` is the tool centre point as the Franka hand's ``panda_grasptarget``
defines it: origin between the fingertips, z out of the hand along the approach, y along the
fingers' closing direction. A strategy's ``T_g2o`` is a pose of that frame, so it belongs to the
gripper: the file's ``gripper.name`` is what strategy files record.

Robot files of the Franka Panda (the default), the KUKA iiwa and the xArm6 ship with posevox
(``posevox/robots/data/``, on ``pybullet_data``'s URDFs): :func:`load_robot` takes their names.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from posevox._io import read_text
from posevox.calibration.io import parse_yaml
from posevox.errors import InputError
from posevox.extras import require
from posevox.robots.gripper import (
    FINGER_JOINTS,
    FINGER_LINKS,
    TCP_LINK,
    ParallelGripper,
    attach_gripper,
    attached_urdf,
)
from posevox.robots.urdf import Urdf, parse_urdf, read_urdf, urdf_origin

__all__ = ["DEFAULT_ROBOT", "ROBOT_FORMAT", "GripperModel", "RobotModel", "load_robot",
           "robot_names"]

ROBOT_FORMAT = "posevox-robot/1"
DEFAULT_ROBOT = "franka_panda"
_FIELDS = {"format", "name", "urdf", "urdf_root", "base_link", "tool_link", "tcp",
           "home_q_rad", "gripper", "cell"}
_GRIPPER_FIELDS = {"name", "joints", "open", "closed", "finger_links", "force", "generate"}


@dataclass(frozen=True)
class GripperModel:
    """A robot's gripper as the simulated cell drives it.

    Attributes:
        name: whose tool frame strategies taught with it are in (``StrategySet.gripper``).
        joints: its movable joints (URDF names).
        open_pos, closed_pos: their positions open and closed (m or rad), one each.
        finger_links: the links whose contact with the object holds it.
        force: each joint's force (N) or torque (N m) when gripping.
        mimic: (joint, the joint it follows, multiplier, offset) of each coupled joint, from
            the URDF's ``<mimic>`` tags.
        generate: posevox's generated gripper, where the file asks for one.
    """

    name: str
    joints: tuple[str, ...]
    open_pos: tuple[float, ...]
    closed_pos: tuple[float, ...]
    finger_links: tuple[str, ...]
    force: float
    mimic: tuple[tuple[str, str, float, float], ...] = ()
    generate: ParallelGripper | None = None


@dataclass(frozen=True)
class RobotModel:
    """A robot: its URDF, frames, home configuration and gripper (see the module docstring).

    Attributes:
        name: the robot's name.
        source: the robot file it was read from.
        urdf: the URDF file (the arm's, before a generated gripper is attached).
        base_link: the robot frame ``r``.
        tool_link: the link carrying the gripper frame ``g``.
        tcp_xyz_m, tcp_rpy_deg: ``g`` in ``tool_link``'s frame (``R = Rz Ry Rx``, degrees).
        home_q_rad: the home configuration, one value per arm joint.
        arm_joints: the movable joints from ``base_link`` to ``tool_link``, in order.
        lower_rad, upper_rad: their limits (rad, or m for a prismatic joint).
        gripper: the gripper, or None.
        cell_xyz_b_m, cell_yaw_deg: where it stands in the simulated cell, or None.
        moving_links: the links below the first arm joint (what may touch the bench).
    """

    name: str
    source: str
    urdf: Path
    base_link: str
    tool_link: str
    tcp_xyz_m: tuple[float, float, float]
    tcp_rpy_deg: tuple[float, float, float]
    home_q_rad: tuple[float, ...]
    arm_joints: tuple[str, ...]
    lower_rad: tuple[float, ...]
    upper_rad: tuple[float, ...]
    gripper: GripperModel | None = None
    cell_xyz_b_m: tuple[float, float, float] | None = None
    cell_yaw_deg: float | None = None
    moving_links: tuple[str, ...] = ()
    tree: Urdf | None = field(default=None, repr=False, compare=False)

    @property
    def T_g2tool(self) -> NDArray[np.float64]:
        """(4, 4) the gripper frame in the tool link's frame."""
        return urdf_origin(self.tcp_xyz_m, [math.radians(a) for a in self.tcp_rpy_deg])

    @property
    def tool_name(self) -> str:
        """The name of the gripper frame strategies are taught in: the gripper's, else
        ``ROBOT:TOOL_LINK``."""
        return self.gripper.name if self.gripper is not None else f"{self.name}:{self.tool_link}"

    @property
    def T_base2root(self) -> NDArray[np.float64]:
        """(4, 4) the base link's pose in the URDF's root link (fixed joints only)."""
        assert self.tree is not None
        return self.tree.T_link2root(self.base_link)

    @contextlib.contextmanager
    def urdf_file(self) -> Iterator[Path]:
        """The URDF to load into PyBullet: :attr:`urdf`, or with a generated gripper a
        temporary file of the arm and the gripper (gone after the block)."""
        if self.gripper is None or self.gripper.generate is None:
            yield self.urdf
            return
        with attached_urdf(self.urdf, self.gripper.generate) as path:
            yield path

    def describe(self) -> str:
        """One line: the name, the joints, the tool frame and the file."""
        return (f"{self.name} ({len(self.arm_joints)} joints, tool {self.tool_name}, "
                f"{self.source})")


def robot_names() -> list[str]:
    """The robot files that ship with posevox, by name."""
    folder = resources.files("posevox.robots") / "data"
    return sorted(Path(str(p)).stem for p in folder.iterdir() if str(p).endswith(".yaml"))


def _packaged(name: str) -> Path | None:
    ref = resources.files("posevox.robots") / "data" / f"{name}.yaml"
    return Path(str(ref)) if ref.is_file() else None


def load_robot(spec: str | os.PathLike[str] | None = None) -> RobotModel:
    """A robot from its file, or a packaged robot by name (None: the Franka Panda).

    Raises:
        InputError: no such file or robot, or a field that does not parse (the one-line
            message names the file and the field).
        MissingExtraError: the file's URDF lies in ``pybullet_data`` and PyBullet is not
            installed (the ``grasp`` extra).
    """
    spec = DEFAULT_ROBOT if spec is None else spec
    path = _packaged(str(spec)) if not Path(spec).suffix else None
    if path is None:
        path = Path(spec)
        if not path.is_file():
            raise InputError(f"{spec}: no robot file there and no packaged robot of that name "
                             f"(packaged: {', '.join(robot_names())})")
    data = parse_yaml(read_text(path, "robot file"), str(path))
    return _robot(data, path)


def _need(data: dict[str, Any], key: str, where: str) -> Any:
    if key not in data or data[key] is None:
        raise InputError(f"{where}: {key}: missing")
    return data[key]


def _name(value: Any, where: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise InputError(f"{where}: expected a name, got {value!r}")
    return value.strip()


def _numbers(value: Any, where: str, n: int | None = None) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or isinstance(value, str):
        raise InputError(f"{where}: expected a list of numbers, got {value!r}")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise InputError(f"{where}: expected numbers, got {value!r}")
    out = tuple(float(v) for v in value)
    if not all(map(math.isfinite, out)):
        raise InputError(f"{where}: NaN or infinity in {value!r}")
    if n is not None and len(out) != n:
        raise InputError(f"{where}: expected {n} numbers, got {len(out)}")
    return out


def _names(value: Any, where: str) -> tuple[str, ...]:
    if not isinstance(value, (list, tuple)) or not value:
        raise InputError(f"{where}: expected a non-empty list of names, got {value!r}")
    return tuple(_name(v, where) for v in value)


def _pose(value: Any, where: str) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    if not isinstance(value, dict) or set(value) - {"xyz_m", "rpy_deg"}:
        raise InputError(f"{where}: expected {{xyz_m: [x, y, z], rpy_deg: [r, p, y]}}")
    xyz = _numbers(value.get("xyz_m", [0, 0, 0]), f"{where}: xyz_m", 3)
    rpy = _numbers(value.get("rpy_deg", [0, 0, 0]), f"{where}: rpy_deg", 3)
    return (xyz[0], xyz[1], xyz[2]), (rpy[0], rpy[1], rpy[2])


def _urdf_path(data: dict[str, Any], path: Path) -> Path:
    rel = _name(_need(data, "urdf", str(path)), f"{path}: urdf")
    root = data.get("urdf_root")
    if root is None:
        folder = path.parent
    elif root == "pybullet_data":
        folder = Path(require("pybullet_data").getDataPath())
    else:
        raise InputError(f"{path}: urdf_root: {root!r}: only pybullet_data (or leave it out: "
                         f"the URDF beside the robot file)")
    urdf = (folder / rel).resolve()
    if not urdf.is_file():
        raise InputError(f"{path}: urdf: {urdf} does not exist")
    return urdf


def _generated(value: Any, where: str) -> ParallelGripper:
    if not isinstance(value, dict):
        raise InputError(f"{where}: expected a mapping (mount_link, mount, opening_m, ...)")
    known = {"mount_link", "mount", "opening_m", "finger_length_m", "finger_width_m",
             "finger_thickness_m", "palm_height_m", "palm_depth_m", "palm_mass_kg",
             "finger_mass_kg", "effort_n"}
    unknown = set(value) - known
    if unknown:
        raise InputError(f"{where}: unknown field {', '.join(sorted(map(str, unknown)))}")
    kw: dict[str, Any] = {k: v for k, v in value.items() if k not in ("mount", "mount_link")}
    if "mount" in value:
        kw["mount_xyz_m"], kw["mount_rpy_deg"] = _pose(value["mount"], f"{where}: mount")
    try:
        return ParallelGripper(mount_link=_name(_need(value, "mount_link", where),
                                                f"{where}: mount_link"), **kw)
    except InputError as err:
        raise InputError(f"{where}: {err}") from err


def _gripper(value: Any, where: str) -> GripperModel:
    if not isinstance(value, dict):
        raise InputError(f"{where}: expected a mapping (name, joints, open, closed, ...)")
    unknown = set(value) - _GRIPPER_FIELDS
    if unknown:
        raise InputError(f"{where}: unknown field {', '.join(sorted(map(str, unknown)))}")
    name = _name(_need(value, "name", where), f"{where}: name")
    force = _numbers([_need(value, "force", where)], f"{where}: force", 1)[0]
    if not 0.0 < force <= 1000.0:
        raise InputError(f"{where}: force must be in (0, 1000] N or N m, got {force:g}")
    if "generate" in value:
        extra = {"joints", "open", "closed", "finger_links"} & set(value)
        if extra:
            raise InputError(f"{where}: {', '.join(sorted(extra))}: not with generate (the "
                             f"generated gripper has its own)")
        g = _generated(value["generate"], f"{where}: generate")
        return GripperModel(name, FINGER_JOINTS, (g.travel_m, g.travel_m), (0.0, 0.0),
                            FINGER_LINKS, force, generate=g)
    joints = _names(_need(value, "joints", where), f"{where}: joints")
    n = len(joints)
    return GripperModel(name, joints,
                        _numbers(_need(value, "open", where), f"{where}: open", n),
                        _numbers(_need(value, "closed", where), f"{where}: closed", n),
                        _names(_need(value, "finger_links", where), f"{where}: finger_links"),
                        force)


def _check_gripper(g: GripperModel, urdf: Urdf, where: str) -> GripperModel:
    """The gripper's joints and links checked against the URDF, its mimic tags read."""
    for k, j in enumerate(g.joints):
        joint = urdf.joint(j)
        if joint is None or not joint.movable:
            raise InputError(f"{where}: joints: {j!r} is not a movable joint of {urdf.path.name}")
        for label, pos in (("open", g.open_pos[k]), ("closed", g.closed_pos[k])):
            if not joint.lower - 1e-9 <= pos <= joint.upper + 1e-9:
                raise InputError(f"{where}: {label}: {pos:g} for {j} is beyond its limits "
                                 f"[{joint.lower:g}, {joint.upper:g}]")
    for link in g.finger_links:
        if link not in urdf.links:
            raise InputError(f"{where}: finger_links: {link!r} is not a link of "
                             f"{urdf.path.name}")
    mimic = []
    for j in g.joints:
        m = urdf.joint(j).mimic  # type: ignore[union-attr]
        if m is not None and m[0] in g.joints:
            mimic.append((j, m[0], m[1], m[2]))
    return GripperModel(g.name, g.joints, g.open_pos, g.closed_pos, g.finger_links, g.force,
                        tuple(mimic), g.generate)


def _arm(urdf: Urdf, base: str, tool: str, where: str) -> list[Any]:
    for key, link in (("base_link", base), ("tool_link", tool)):
        if link not in urdf.links:
            raise InputError(f"{where}: {key}: {link!r} is not a link of {urdf.path.name}")
    if any(j.movable for j in urdf.path_to(base)):
        raise InputError(f"{where}: base_link: {base!r} moves against the URDF's root "
                         f"{urdf.root!r} (a movable joint between them)")
    chain = urdf.chain(base, tool)
    joints = [j for j in chain or [] if j.movable]
    if chain is None or not joints:
        raise InputError(f"{where}: tool_link: {tool!r} does not hang below {base!r} on "
                         f"movable joints")
    return joints


def _robot(data: Any, path: Path) -> RobotModel:
    where = str(path)
    if not isinstance(data, dict):
        raise InputError(f"{where}: expected a mapping (format, name, urdf, base_link, ...)")
    if data.get("format") != ROBOT_FORMAT:
        raise InputError(f"{where}: format: {data.get('format')!r}; expected {ROBOT_FORMAT}")
    unknown = set(data) - _FIELDS
    if unknown:
        raise InputError(f"{where}: unknown field {', '.join(sorted(map(str, unknown)))} "
                         f"(has {', '.join(sorted(_FIELDS))})")
    name = _name(_need(data, "name", where), f"{where}: name")
    urdf_path = _urdf_path(data, path)
    gripper = _gripper(data["gripper"], f"{where}: gripper") \
        if data.get("gripper") is not None else None
    if gripper is not None and gripper.generate is not None:
        urdf = parse_urdf(attach_gripper(urdf_path, gripper.generate), urdf_path)
        tool = _name(data.get("tool_link", TCP_LINK), f"{where}: tool_link")
    else:
        urdf = read_urdf(urdf_path)
        tool = _name(_need(data, "tool_link", where), f"{where}: tool_link")
    base = _name(_need(data, "base_link", where), f"{where}: base_link")
    joints = _arm(urdf, base, tool, where)
    if gripper is not None:
        gripper = _check_gripper(gripper, urdf, f"{where}: gripper")
    tcp_xyz, tcp_rpy = _pose(data["tcp"], f"{where}: tcp") if "tcp" in data \
        else ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    home = _numbers(_need(data, "home_q_rad", where), f"{where}: home_q_rad", len(joints))
    for j, q in zip(joints, home):
        if not j.lower - 1e-9 <= q <= j.upper + 1e-9:
            raise InputError(f"{where}: home_q_rad: {q:g} for {j.name} is beyond its limits "
                             f"[{j.lower:g}, {j.upper:g}]")
    cell_xyz, cell_yaw = None, None
    if data.get("cell") is not None:
        cell = data["cell"]
        if not isinstance(cell, dict) or set(cell) - {"xyz_b_m", "yaw_deg"}:
            raise InputError(f"{where}: cell: expected {{xyz_b_m: [x, y, z], yaw_deg: a}}")
        c = _numbers(_need(cell, "xyz_b_m", f"{where}: cell"), f"{where}: cell: xyz_b_m", 3)
        cell_xyz = (c[0], c[1], c[2])
        cell_yaw = _numbers([_need(cell, "yaw_deg", f"{where}: cell")],
                            f"{where}: cell: yaw_deg", 1)[0]
    return RobotModel(
        name=name, source=where, urdf=urdf_path, base_link=base, tool_link=tool,
        tcp_xyz_m=tcp_xyz, tcp_rpy_deg=tcp_rpy, home_q_rad=home,
        arm_joints=tuple(j.name for j in joints),
        lower_rad=tuple(j.lower for j in joints), upper_rad=tuple(j.upper for j in joints),
        gripper=gripper, cell_xyz_b_m=cell_xyz, cell_yaw_deg=cell_yaw,
        moving_links=(joints[0].child, *urdf.descendants(joints[0].child)), tree=urdf)
