"""Baseline: centroid and principal axis of the object's points.

Position: the centroid of the largest cluster above the bench, corrected by the mean
centroid-to-origin offset seen in training (a fixed camera sees the near side of the object, so
its visible centroid sits towards the camera by about the same vector every time). Yaw: the
principal axis of the points projected on the bench, pointed to its heavier side (the side of
the centroid holding more points) and turned by the mean axis-to-yaw offset seen in training.
The heavier-side rule is the weak link: it decides the 180 degree ambiguity, and where an
object's two ends weigh about the same it decides it by noise.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from posevox.baselines.views import TrainingViews, empty_prediction, segment_cloud
from posevox.errors import InputError
from posevox.geometry.bench import SegmentConfig
from posevox.runtime import Prediction
from posevox.workspace import Workspace

__all__ = ["CentroidPCA", "principal_axis"]


def principal_axis(points_b: NDArray[np.floating]) -> tuple[float, float, NDArray[np.float64]]:
    """The principal axis of (N, 2+) points' x, y, pointed to the heavier side.

    Returns:
        (angle_deg, elongation, centroid_xy): the axis direction in degrees from base x,
        ``1 - lambda_2 / lambda_1`` of the 2 x 2 covariance (0 round, 1 a line), and the
        centroid (2,).
    """
    Q = np.asarray(points_b, np.float64)[:, :2]
    c = Q.mean(axis=0)
    D = Q - c
    lam, V = np.linalg.eigh(D.T @ D / max(len(Q) - 1, 1))
    u = V[:, 1]
    proj = D @ u
    if (proj > 0).sum() < (proj < 0).sum():
        u = -u
    elong = 1.0 - float(lam[0] / lam[1]) if lam[1] > 0 else 0.0
    return math.degrees(math.atan2(u[1], u[0])), elong, c


@dataclass
class CentroidPCA:
    """Centroid + PCA pose estimator (see the module docstring); make it with :meth:`fit`.

    Attributes:
        offset_xy_m: (2,) mean label-minus-centroid offset of the training views (base frame).
        axis_offset_deg: circular mean of (axis angle - label yaw) over the training views.
        side_agreement: share of training views whose axis-to-yaw offset lies within 90
            degrees of that mean: how often the heavier-side rule picks the same end.
        workspace, segment: as the training views were segmented.
    """

    offset_xy_m: NDArray[np.float64]
    axis_offset_deg: float
    side_agreement: float
    workspace: Workspace
    segment: SegmentConfig

    @classmethod
    def fit(cls, views: TrainingViews) -> CentroidPCA:
        """The offsets from labelled views (:func:`posevox.baselines.training_views`).

        Raises:
            InputError: no view.
        """
        if len(views) == 0:
            raise InputError("CentroidPCA.fit: no training view")
        offs, delta = [], []
        for P, xy, yaw in zip(views.points_b, views.xy_m, views.yaw_deg):
            ang, _, c = principal_axis(P)
            offs.append(np.asarray(xy) - c)
            delta.append(math.radians(ang - yaw))
        d = np.asarray(delta)
        mean = math.atan2(np.sin(d).mean(), np.cos(d).mean())
        agree = float((np.cos(d - mean) > 0).mean())
        return cls(np.mean(offs, axis=0), math.degrees(mean), agree, views.workspace,
                   views.segment)

    def predict(self, points_xyzrgb_c: ArrayLike, T_c2b: ArrayLike) -> Prediction:
        """The pose from a camera-frame (N, 3|6) cloud and its (4, 4) ``T_c2b``.

        ``confidence`` is the elongation of the points (1 - lambda_2 / lambda_1): near 0 the
        axis means nothing. ``ms`` holds ``segment``, ``pca`` and ``total``.
        """
        t0 = time.perf_counter()
        seg = segment_cloud(points_xyzrgb_c, T_c2b, self.workspace, self.segment)
        t1 = time.perf_counter()
        if len(seg.points_b) < 10:
            return empty_prediction("nothing stands above the bench", len(seg.points_b), t0)
        ang, elong, c = principal_axis(seg.points_b)
        xy = c + self.offset_xy_m
        yaw = (ang - self.axis_offset_deg) % 360.0
        t2 = time.perf_counter()
        ms = {"segment": (t1 - t0) * 1e3, "pca": (t2 - t1) * 1e3, "total": (t2 - t0) * 1e3}
        return Prediction(float(xy[0]), float(xy[1]), float(yaw), elong, "",
                          len(seg.points_b), ms=ms)
