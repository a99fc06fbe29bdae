"""What the networks learn to find (``TrainConfig.position``): the object frame's origin, or
the vertical axis of a body of revolution.

A can's yaw cannot be seen, so where its frame's origin lies off its axis (the YCB soup can's
scan: 8.5 cm) the origin moves with a yaw nobody sees, and a network asked for it can only
guess. Its axis does not move. Training fuses the object from its labelled views
(:func:`posevox.training.reference.try_reference`), judges it with
:func:`posevox.geometry.symmetry.revolution_axis`, and where ``position`` resolves to
``"axis"`` moves every label from the origin to the axis (``xy + R(yaw) a_o``) before stage 1
sees it; the runtime turns the answer back into the origin with the answered yaw
(:meth:`posevox.runtime.Estimator.predict`).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from posevox.errors import InputError
from posevox.geometry.reference import Reference
from posevox.geometry.symmetry import revolution_axis
from posevox.runs import TrainConfig
from posevox.training.samples import PointSet

__all__ = ["axis_labels", "resolve_position"]


def axis_labels(xy_m: NDArray[np.float64], yaw_deg: NDArray[np.float64],
                axis_o_m: tuple[float, float]) -> NDArray[np.float64]:
    """(n, 2) where the axis at ``axis_o_m`` (object frame) stands for labels ``xy_m`` (the
    origin, base frame, metres) and ``yaw_deg``; NaN rows stay NaN."""
    a = np.radians(np.asarray(yaw_deg, np.float64))
    ax, ay = axis_o_m
    return np.asarray(xy_m, np.float64) + np.stack(
        [np.cos(a) * ax - np.sin(a) * ay, np.sin(a) * ax + np.cos(a) * ay], axis=1)


def to_axis(ps: PointSet, axis_o_m: tuple[float, float]) -> PointSet:
    """The same samples labelled at the axis instead of the origin."""
    return replace(ps, xy_m=axis_labels(ps.xy_m, ps.yaw_deg, axis_o_m))


def resolve_position(cfg: TrainConfig, reference: Reference | None, parent: Any = None
                     ) -> tuple[TrainConfig, dict[str, Any]]:
    """``cfg`` with ``position`` resolved to ``"origin"`` or ``"axis"`` (and ``axis_o_m``
    found), and what goes into ``stats.json`` (``position``).

    A fine-tuned run finds what its parent found. ``"axis"`` without a given ``axis_o_m``
    takes the fitted axis (of any shape: the user asked for it); ``"auto"`` takes it only for a
    body of revolution.

    Raises:
        InputError: ``"axis"`` without ``axis_o_m`` where no reference could be fused.
    """
    if parent is not None:
        pc = parent.config
        pos = pc.position if pc.position == "axis" else "origin"
        return replace(cfg, position=pos, axis_o_m=pc.axis_o_m if pos == "axis" else None), {
            "position": pos, "from": "parent run"}
    if cfg.position == "origin" or (cfg.position == "axis" and cfg.axis_o_m is not None):
        return cfg, {"position": cfg.position, "from": "config"}
    if reference is None or len(reference) == 0:
        if cfg.position == "axis":
            raise InputError("train: position 'axis' needs axis_o_m, or training views to "
                             "fuse the object from and find its axis")
        return replace(cfg, position="origin"), {
            "position": "origin", "from": "no reference fused: the origin"}
    try:
        fit = revolution_axis(reference.points_o)
    except InputError as err:
        if cfg.position == "axis":
            raise
        return replace(cfg, position="origin"), {"position": "origin", "from": str(err)}
    info = {"fit": fit.to_json(), "text": fit.describe()}
    if cfg.position == "axis" or fit.symmetric:
        axis = (round(fit.axis_xy_o[0], 6), round(fit.axis_xy_o[1], 6))
        return replace(cfg, position="axis", axis_o_m=axis), {
            "position": "axis", "from": "fitted", **info}
    return replace(cfg, position="origin"), {"position": "origin", "from": "fitted", **info}
