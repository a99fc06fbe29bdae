"""Teaching a grasp strategy, as in the paper: the object's pose from the MoCap, the gripper
guided to the grasp by hand and its pose read from the robot controller.

``T_g2o = T_b2o T_r2b T_g2r`` (:func:`posevox.frames.grasp_from_teaching`), and the same for the
intermediate pose. Planning at the same object pose gives back exactly the taught gripper pose,
and at another pose moves the gripper rigidly with the object.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

from numpy.typing import ArrayLike

from posevox.errors import InputError
from posevox.frames import check_T, grasp_from_teaching
from posevox.grasp.strategies import (
    GraspStrategy,
    StrategySet,
    YawDependence,
    check_gripper,
    load_strategies,
    object_key,
    save_strategies,
)

__all__ = ["add_strategy", "teach_strategy"]


def teach_strategy(
    name: str,
    T_o2b: ArrayLike,
    T_b2r: ArrayLike,
    T_g2r: ArrayLike,
    T_pre_g2r: ArrayLike,
    note: str = "",
    yaw: YawDependence | None = None,
) -> GraspStrategy:
    """A strategy from one teaching.

    Args:
        name: the strategy's name.
        T_o2b: (4, 4) the object pose in the base frame when taught (the MoCap's), metres.
        T_b2r: (4, 4) the base-to-robot calibration.
        T_g2r: (4, 4) the gripper (tool) pose at the grasp, robot frame (the controller's).
        T_pre_g2r: (4, 4) the gripper pose at the intermediate pose, robot frame.
        note: free text kept with the strategy.
        yaw: how the grasp depends on the object's yaw, as the person teaching it knows it
            (default: it needs the yaw).

    Raises:
        InputError: a transform is not a rigid 4x4 (named).
    """
    if not name:
        raise InputError("teach: the strategy needs a name")
    To, Tb, Tg, Tp = (check_T(T, n) for T, n in ((T_o2b, "T_o2b"), (T_b2r, "T_b2r"),
                                                  (T_g2r, "T_g2r"), (T_pre_g2r, "T_pre_g2r")))
    return GraspStrategy(name, grasp_from_teaching(Tg, Tb, To), grasp_from_teaching(Tp, Tb, To),
                         note, yaw or YawDependence())


def add_strategy(
    path: str | os.PathLike[str],
    obj: str,
    strategy: GraspStrategy,
    *,
    replace: bool = False,
    robot: Any = None,
) -> StrategySet:
    """Add ``strategy`` to the strategy file at ``path`` (created where absent) and write it.

    Args:
        robot: the :class:`posevox.robots.RobotModel` it was taught with (None: the Franka
            Panda): a new file records its gripper and name, an existing one must be of the
            same gripper.

    Raises:
        InputError: the file is for another object or was taught with another gripper, or has
            a strategy of that name and ``replace`` is False.
    """
    from posevox.robots import load_robot

    model = robot if robot is not None else load_robot()
    p = Path(path)
    if p.exists():
        current = load_strategies(p)
        if object_key(current.object) != object_key(obj):
            raise InputError(f"{p}: holds strategies for {current.object!r}, not {obj!r}")
        check_gripper(current, model)
        if strategy.name in current.names() and not replace:
            raise InputError(f"{p}: already has a strategy {strategy.name!r} (use --replace)")
        kept = tuple(s for s in current.strategies if s.name != strategy.name)
        out = dataclasses.replace(current, strategies=(*kept, strategy), source=str(p))
    else:
        out = StrategySet(object_key(obj), (strategy,), model.tool_name, str(p),
                          robot=model.name)
    save_strategies(p, out)
    return out
