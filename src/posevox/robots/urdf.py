"""What posevox reads of a URDF: its links, its joints' kinematics, limits and mimic tags.

Only what a robot description needs (:mod:`posevox.robots.model`): the kinematic tree, to find
the chain of movable joints from the base link to the tool link and the fixed pose of the base
link in the URDF's root; the joint limits; the ``<mimic>`` tags of a gripper's coupled fingers.
Geometry stays in the file: PyBullet loads it. Rotations are URDF's fixed-axis roll, pitch,
yaw (``R = Rz(yaw) Ry(pitch) Rx(roll)``), lengths in metres, angles in radians.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from posevox._io import read_text
from posevox.errors import InputError
from posevox.frames import T_from_Rt

__all__ = ["MOVABLE", "Urdf", "UrdfJoint", "parse_urdf", "read_urdf", "urdf_origin", "urdf_tree"]

MOVABLE = ("revolute", "continuous", "prismatic")
"""URDF joint types that move (PyBullet gives each one degree of freedom)."""


@dataclass(frozen=True)
class UrdfJoint:
    """One ``<joint>`` of a URDF.

    Attributes:
        name, type: as written (``revolute``, ``continuous``, ``prismatic``, ``fixed``, ...).
        parent, child: the link names.
        xyz_m, rpy_rad: the joint frame in the parent link's frame at zero position.
        axis: the joint axis in the joint frame (unit vector).
        lower, upper: the limits (rad or m); a continuous joint has (-inf, inf).
        effort: the limit's effort (N m or N), 0 where none is given.
        mimic: (the joint it follows, multiplier, offset) or None.
    """

    name: str
    type: str
    parent: str
    child: str
    xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    lower: float = 0.0
    upper: float = 0.0
    effort: float = 0.0
    mimic: tuple[str, float, float] | None = None

    @property
    def movable(self) -> bool:
        """A joint PyBullet gives a degree of freedom."""
        return self.type in MOVABLE

    @property
    def T_origin(self) -> NDArray[np.float64]:
        """(4, 4) the joint frame (= the child link's frame at zero) in the parent's frame."""
        return urdf_origin(self.xyz_m, self.rpy_rad)


def urdf_origin(xyz: tuple[float, float, float] | list[float],
                rpy_rad: tuple[float, float, float] | list[float]) -> NDArray[np.float64]:
    """(4, 4) a URDF ``<origin xyz rpy>``: metres and fixed-axis roll, pitch, yaw in radians."""
    return T_from_Rt(Rotation.from_euler("xyz", rpy_rad).as_matrix(), xyz)


@dataclass(frozen=True)
class Urdf:
    """A URDF's kinematic tree.

    Attributes:
        path: the file.
        name: the ``<robot name>``.
        links: every link name, in file order.
        joints: every joint, in file order.
        root: the one link that is no joint's child.
    """

    path: Path
    name: str
    links: tuple[str, ...]
    joints: tuple[UrdfJoint, ...]
    root: str
    _by_child: dict[str, UrdfJoint] = field(default_factory=dict, repr=False, compare=False)

    def joint(self, name: str) -> UrdfJoint | None:
        """The joint of that name, or None."""
        return next((j for j in self.joints if j.name == name), None)

    def path_to(self, link: str) -> list[UrdfJoint]:
        """The joints from the root to ``link``, root first (empty for the root)."""
        by_child = self._by_child or {j.child: j for j in self.joints}
        out: list[UrdfJoint] = []
        while link != self.root:
            j = by_child[link]
            out.append(j)
            link = j.parent
        return out[::-1]

    def chain(self, base: str, tip: str) -> list[UrdfJoint] | None:
        """The joints from ``base`` down to ``tip`` (base first), or None where ``tip`` does not
        hang below ``base``."""
        to_tip = self.path_to(tip)
        if base == self.root:
            return to_tip
        for k, j in enumerate(to_tip):
            if j.child == base:
                return to_tip[k + 1:]
        return None

    def T_link2root(self, link: str) -> NDArray[np.float64]:
        """(4, 4) the pose of ``link`` in the root link's frame with every joint at zero."""
        T = np.eye(4)
        for j in self.path_to(link):
            T = T @ j.T_origin
        return T

    def descendants(self, link: str) -> list[str]:
        """Every link below ``link`` (not itself), in file order."""
        below = {link}
        changed = True
        while changed:
            changed = False
            for j in self.joints:
                if j.parent in below and j.child not in below:
                    below.add(j.child)
                    changed = True
        return [name for name in self.links if name in below and name != link]


def _floats(text: str | None, n: int, where: str, default: tuple[float, ...]) -> tuple[float, ...]:
    if text is None:
        return default
    try:
        v = tuple(float(s) for s in text.split())
    except ValueError:
        v = ()
    if len(v) != n or not all(map(math.isfinite, v)):
        raise InputError(f"{where}: expected {n} numbers, got {text!r}")
    return v


def _joint(el: ET.Element, where: str) -> UrdfJoint:
    name = el.get("name")
    jtype = el.get("type")
    parent, child = el.find("parent"), el.find("child")
    if not name or not jtype or parent is None or child is None:
        raise InputError(f"{where}: a <joint> needs a name, a type, a <parent> and a <child>")
    here = f"{where}: joint {name!r}"
    origin = el.find("origin")
    xyz = _floats(origin.get("xyz") if origin is not None else None, 3, f"{here}: origin xyz",
                  (0.0, 0.0, 0.0))
    rpy = _floats(origin.get("rpy") if origin is not None else None, 3, f"{here}: origin rpy",
                  (0.0, 0.0, 0.0))
    ax_el = el.find("axis")
    axis = np.asarray(_floats(ax_el.get("xyz") if ax_el is not None else None, 3,
                              f"{here}: axis", (1.0, 0.0, 0.0)))
    if jtype in MOVABLE:
        norm = float(np.linalg.norm(axis))
        if norm < 1e-9:
            raise InputError(f"{here}: the axis is zero")
        axis = axis / norm
    lim = el.find("limit")
    lower, upper, effort = -math.inf, math.inf, 0.0
    if lim is not None:
        lower = float(_floats(lim.get("lower"), 1, f"{here}: limit lower", (0.0,))[0])
        upper = float(_floats(lim.get("upper"), 1, f"{here}: limit upper", (0.0,))[0])
        effort = float(_floats(lim.get("effort"), 1, f"{here}: limit effort", (0.0,))[0])
    if jtype == "continuous":
        lower, upper = -math.inf, math.inf
    elif jtype in MOVABLE and (lim is None or not lower <= upper):
        raise InputError(f"{here}: a {jtype} joint needs <limit lower upper> with lower <= upper")
    mim = el.find("mimic")
    mimic = None
    if mim is not None:
        if not mim.get("joint"):
            raise InputError(f"{here}: <mimic> names no joint")
        mimic = (str(mim.get("joint")),
                 float(_floats(mim.get("multiplier"), 1, f"{here}: mimic multiplier", (1.0,))[0]),
                 float(_floats(mim.get("offset"), 1, f"{here}: mimic offset", (0.0,))[0]))
    return UrdfJoint(name, jtype, str(parent.get("link")), str(child.get("link")),
                     (xyz[0], xyz[1], xyz[2]), (rpy[0], rpy[1], rpy[2]),
                     (float(axis[0]), float(axis[1]), float(axis[2])), lower, upper, effort, mimic)


def urdf_tree(path: Path, name: str, links: list[str], joints: list[UrdfJoint]) -> Urdf:
    """A :class:`Urdf` from its parts, checked: unique names, one parent per link, one root.

    Raises:
        InputError: naming ``path`` and the problem.
    """
    if len(set(links)) != len(links):
        raise InputError(f"{path}: a link name is used twice")
    names = [j.name for j in joints]
    if len(set(names)) != len(names):
        raise InputError(f"{path}: a joint name is used twice")
    by_child: dict[str, UrdfJoint] = {}
    for j in joints:
        for end in (j.parent, j.child):
            if end not in links:
                raise InputError(f"{path}: joint {j.name!r} names the link {end!r}, which the "
                                 f"file does not have")
        if j.child in by_child:
            raise InputError(f"{path}: link {j.child!r} is the child of two joints")
        by_child[j.child] = j
    roots = [k for k in links if k not in by_child]
    if len(roots) != 1:
        raise InputError(f"{path}: expected one root link, found {len(roots)} ({roots[:4]})")
    urdf = Urdf(path, name, tuple(links), tuple(joints), roots[0], by_child)
    for k in links:  # a loop would never reach the root
        seen: set[str] = set()
        link = k
        while link != urdf.root:
            if link in seen:
                raise InputError(f"{path}: the joints make a loop through {link!r}")
            seen.add(link)
            link = by_child[link].parent
    return urdf


def read_urdf(path: str | os.PathLike[str]) -> Urdf:
    """Read a URDF's links and joints.

    Raises:
        InputError: unreadable, not XML, not a ``<robot>``, or a joint or link that does not
            parse (the message names the file and the joint).
    """
    p = Path(path)
    return parse_urdf(read_text(p, "URDF"), p)


def parse_urdf(text: str, p: Path) -> Urdf:
    """:func:`read_urdf` of the text of a URDF; ``p`` names it in messages (and in
    :attr:`Urdf.path`)."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as err:
        raise InputError(f"{p}: not valid XML ({err})") from err
    if root.tag != "robot":
        raise InputError(f"{p}: not a URDF (the top element is <{root.tag}>, not <robot>)")
    links = [str(el.get("name")) for el in root.findall("link")]
    if not links or any(not k or k == "None" for k in links):
        raise InputError(f"{p}: every <link> needs a name, and a URDF at least one link")
    joints = [_joint(el, str(p)) for el in root.findall("joint")]
    return urdf_tree(p, str(root.get("name") or p.stem), links, joints)
