"""A simple two-finger parallel gripper that posevox writes onto an arm's flange, at run time.

An arm URDF without a hand (pybullet_data's KUKA iiwa, the xArm6's arm alone) gets one from its
robot file's ``gripper: generate:`` block: a palm box on the mount link and two box fingers on
prismatic joints that close along the palm's y axis, the right finger a ``<mimic>`` of the left
(the cell couples them, as a rack couples a real parallel gripper's). Nothing is copied: the arm's
URDF is read, its mesh paths made absolute, the gripper's links and joints appended, and the text
handed to PyBullet through a temporary file (:func:`attached_urdf`).

The gripper frame ``g`` of posevox (:data:`TCP_LINK`) follows the Franka hand's
``panda_grasptarget``: origin between the fingers 7 mm inside their tips, z out of the hand along
the approach, y along the fingers' closing direction.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from posevox._io import read_text
from posevox.errors import InputError

__all__ = ["FINGER_JOINTS", "FINGER_LINKS", "TCP_LINK", "ParallelGripper", "attach_gripper",
           "attached_urdf"]

PALM_LINK = "posevox_palm"
FINGER_LINKS = ("posevox_finger_left", "posevox_finger_right")
FINGER_JOINTS = ("posevox_finger_left_joint", "posevox_finger_right_joint")
TCP_LINK = "posevox_tcp"
TIP_INSET_M = 0.007  # the TCP this far inside the fingertips, as the Franka hand's


@dataclass(frozen=True)
class ParallelGripper:
    """A generated parallel gripper (metres, degrees, kilograms).

    Attributes:
        mount_link: the arm's link it is fixed to (its flange).
        mount_xyz_m, mount_rpy_deg: the gripper's base (the palm's top face, z along the
            approach, y along the closing) in the mount link's frame.
        opening_m: the distance between the fingers fully open.
        finger_length_m: how far the fingers reach beyond the palm.
        finger_width_m: the fingers' size across the closing direction (x).
        finger_thickness_m: the fingers' size along the closing direction (y).
        palm_height_m, palm_depth_m: the palm box's size along z and x.
        palm_mass_kg, finger_mass_kg: their masses.
        effort_n: each finger joint's force limit.
    """

    mount_link: str
    mount_xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mount_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    opening_m: float = 0.085
    finger_length_m: float = 0.05
    finger_width_m: float = 0.02
    finger_thickness_m: float = 0.012
    palm_height_m: float = 0.04
    palm_depth_m: float = 0.05
    palm_mass_kg: float = 0.5
    finger_mass_kg: float = 0.05
    effort_n: float = 100.0

    def __post_init__(self) -> None:
        checks = (("opening_m", self.opening_m, 0.01, 0.3),
                  ("finger_length_m", self.finger_length_m, 0.01, 0.3),
                  ("finger_width_m", self.finger_width_m, 0.002, 0.1),
                  ("finger_thickness_m", self.finger_thickness_m, 0.002, 0.05),
                  ("palm_height_m", self.palm_height_m, 0.005, 0.3),
                  ("palm_depth_m", self.palm_depth_m, 0.005, 0.3),
                  ("palm_mass_kg", self.palm_mass_kg, 0.01, 10.0),
                  ("finger_mass_kg", self.finger_mass_kg, 0.001, 2.0),
                  ("effort_n", self.effort_n, 1.0, 1000.0))
        for name, v, lo, hi in checks:
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise InputError(f"gripper generate: {name} must be in [{lo:g}, {hi:g}], got {v!r}")
        if not self.mount_link:
            raise InputError("gripper generate: mount_link names no link")

    @property
    def travel_m(self) -> float:
        """Each finger's travel: half the opening."""
        return self.opening_m / 2.0

    @property
    def tcp_z_m(self) -> float:
        """The TCP's distance from the gripper's base along the approach."""
        return self.palm_height_m + self.finger_length_m - TIP_INSET_M


def _xyz(v: tuple[float, ...] | list[float]) -> str:
    return " ".join(f"{float(a):.9g}" for a in v)


def _box_link(name: str, size: tuple[float, float, float], xyz: tuple[float, float, float],
              mass: float, rgba: str) -> ET.Element:
    sx, sy, sz = size
    link = ET.Element("link", name=name)
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "origin", xyz=_xyz(xyz), rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=f"{mass:.9g}")
    ET.SubElement(inertial, "inertia", ixx=f"{mass * (sy * sy + sz * sz) / 12:.9g}", ixy="0",
                  ixz="0", iyy=f"{mass * (sx * sx + sz * sz) / 12:.9g}", iyz="0",
                  izz=f"{mass * (sx * sx + sy * sy) / 12:.9g}")
    for tag in ("visual", "collision"):
        el = ET.SubElement(link, tag)
        ET.SubElement(el, "origin", xyz=_xyz(xyz), rpy="0 0 0")
        ET.SubElement(ET.SubElement(el, "geometry"), "box", size=_xyz(size))
        if tag == "visual":
            ET.SubElement(ET.SubElement(el, "material", name=f"{name}_colour"), "color",
                          rgba=rgba)
    return link


def _joint(name: str, jtype: str, parent: str, child: str, xyz: tuple[float, ...],
           rpy_rad: tuple[float, ...] = (0.0, 0.0, 0.0)) -> ET.Element:
    j = ET.Element("joint", name=name, type=jtype)
    ET.SubElement(j, "parent", link=parent)
    ET.SubElement(j, "child", link=child)
    ET.SubElement(j, "origin", xyz=_xyz(xyz), rpy=_xyz(rpy_rad))
    return j


def gripper_elements(g: ParallelGripper) -> list[ET.Element]:
    """The generated gripper's ``<link>`` and ``<joint>`` elements (see the module docstring)."""
    t, L, h = g.finger_thickness_m, g.finger_length_m, g.palm_height_m
    palm_w = g.opening_m + 2 * t + 0.01
    out = [_box_link(PALM_LINK, (g.palm_depth_m, palm_w, h), (0.0, 0.0, h / 2), g.palm_mass_kg,
                     "0.25 0.25 0.28 1"),
           _joint("posevox_gripper_mount", "fixed", g.mount_link, PALM_LINK, g.mount_xyz_m,
                  tuple(math.radians(a) for a in g.mount_rpy_deg))]
    # a finger's inner face is at its link's y = 0: at joint position q it is q from the middle
    for side, sign in ((0, 1.0), (1, -1.0)):
        out.append(_box_link(FINGER_LINKS[side], (g.finger_width_m, t, L),
                             (0.0, sign * t / 2, L / 2), g.finger_mass_kg, "0.6 0.6 0.62 1"))
        j = _joint(FINGER_JOINTS[side], "prismatic", PALM_LINK, FINGER_LINKS[side], (0, 0, h))
        ET.SubElement(j, "axis", xyz=_xyz((0.0, sign, 0.0)))
        ET.SubElement(j, "limit", lower="0", upper=f"{g.travel_m:.9g}",
                      effort=f"{g.effort_n:.9g}", velocity="0.2")
        if side == 1:
            ET.SubElement(j, "mimic", joint=FINGER_JOINTS[0], multiplier="1", offset="0")
        out.append(j)
    out.append(ET.Element("link", name=TCP_LINK))
    out.append(_joint("posevox_tcp_joint", "fixed", PALM_LINK, TCP_LINK, (0.0, 0.0, g.tcp_z_m)))
    return out


def _absolute_meshes(root: ET.Element, folder: Path) -> None:
    """Mesh paths relative to the URDF (or ``package://`` ones, which PyBullet resolves the
    same way) made absolute, so that the text loads from any folder."""
    for el in root.iter():
        name = el.get("filename")
        if not name or name.startswith("/"):
            continue
        rel = name[len("package://"):] if name.startswith("package://") else name
        path = folder / rel
        if path.exists():
            el.set("filename", str(path.resolve()))


def attach_gripper(arm_urdf: str | os.PathLike[str], gripper: ParallelGripper) -> str:
    """The text of ``arm_urdf`` with ``gripper`` fixed to its mount link, meshes by absolute path.

    Raises:
        InputError: the URDF is unreadable or not XML, has no such mount link, or has links or
            joints of the generated gripper's names already.
    """
    p = Path(arm_urdf)
    try:
        root = ET.fromstring(read_text(p, "URDF"))
    except ET.ParseError as err:
        raise InputError(f"{p}: not valid XML ({err})") from err
    links = {str(el.get("name")) for el in root.findall("link")}
    if gripper.mount_link not in links:
        raise InputError(f"{p}: no link {gripper.mount_link!r} to mount the gripper on "
                         f"(gripper generate: mount_link)")
    ours = {PALM_LINK, TCP_LINK, *FINGER_LINKS}
    if links & ours:
        raise InputError(f"{p}: has a gripper of posevox's already ({sorted(links & ours)})")
    _absolute_meshes(root, p.parent)
    root.extend(gripper_elements(gripper))
    return ET.tostring(root, encoding="unicode")


@contextlib.contextmanager
def attached_urdf(arm_urdf: str | os.PathLike[str], gripper: ParallelGripper) -> Iterator[Path]:
    """A temporary URDF file of :func:`attach_gripper` (removed on leaving the block: PyBullet
    reads a URDF and its meshes once, when it loads it)."""
    with tempfile.TemporaryDirectory(prefix="posevox_robot_") as tmp:
        path = Path(tmp) / f"{Path(arm_urdf).stem}_posevox_gripper.urdf"
        path.write_text(attach_gripper(arm_urdf, gripper), encoding="utf-8")
        yield path
