"""Baselines that register a reference cloud to the scene (Open3D): what a user with no network
would run.

* :class:`TemplateRegistration`: global registration with FPFH features (Rusu, Blodow and Beetz
  2009) and RANSAC on feature matches, refined by point-to-plane ICP.
* :class:`MultiStartICP`: "just run ICP": point-to-plane ICP from 12 yaws at the cluster's
  centroid (the reference's centroid put on the segment's), the best fitness kept; it shows
  how much ICP depends on its start.

Both register the object's segment of the scene (bench plane, largest cluster) to a reference
fused from labelled training views (:func:`reference_from_views`), so no CAD model is used. The
pose is that of the reference's frame in the base frame, from the full 6-DoF registration.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from posevox.baselines.views import TrainingViews, empty_prediction, segment_cloud
from posevox.errors import ConfigError
from posevox.frames import T_from_xyz_yaw, invert
from posevox.geometry.bench import SegmentConfig
from posevox.geometry.reference import Reference, fuse_views
from posevox.runtime import Prediction
from posevox.workspace import Workspace

__all__ = [
    "MultiStartICP",
    "RegistrationConfig",
    "TemplateRegistration",
    "reference_from_views",
]


def _o3d() -> Any:
    import open3d as o3d

    return o3d


@dataclass(frozen=True)
class RegistrationConfig:
    """Settings of the registration baselines (Open3D's global-registration recipe).

    Attributes:
        voxel_m: the scene's segment is downsampled on this voxel grid.
        normal_radius_m: radius of the scene's normals (at most 30 neighbours).
        fpfh_radius_m: radius of the FPFH features (at most 100 neighbours).
        ransac_distance_m: RANSAC inlier distance (and its correspondence check).
        ransac_iterations, ransac_confidence: RANSAC's stopping rule.
        icp_distance_m: ICP correspondence distance; icp_iterations: its iterations.
        start_distance_m: the multi-start ICP's first correspondence distance (a wide basin,
            then ``icp_distance_m`` from the best start).
        n_starts: the multi-start ICP's yaws, evenly spaced.
        seed: Open3D's random seed (the same input gives the same RANSAC answer).
    """

    voxel_m: float = 0.005
    normal_radius_m: float = 0.015
    fpfh_radius_m: float = 0.025
    ransac_distance_m: float = 0.0075
    ransac_iterations: int = 100000
    ransac_confidence: float = 0.999
    icp_distance_m: float = 0.01
    icp_iterations: int = 30
    start_distance_m: float = 0.02
    n_starts: int = 12
    seed: int = 0

    def __post_init__(self) -> None:
        sizes = (self.voxel_m, self.normal_radius_m, self.fpfh_radius_m, self.ransac_distance_m,
                 self.icp_distance_m, self.start_distance_m)
        if min(sizes) <= 0 or self.ransac_iterations < 1 or self.icp_iterations < 1:
            raise ConfigError(f"registration: sizes and iterations must be positive: {self}")
        if not 0 < self.ransac_confidence < 1 or self.n_starts < 1:
            raise ConfigError(f"registration: confidence in (0, 1), n_starts >= 1: {self}")


def reference_from_views(views: TrainingViews, voxel_m: float = 0.004) -> Reference:
    """The reference the registration baselines use: the training views' segments (points
    above the bench) fused in the object frame (:func:`posevox.geometry.fuse_views`)."""
    return fuse_views(views.points_b, views.xy_m, views.yaw_deg, camera_b=views.camera_b,
                      voxel_m=voxel_m)


def _cloud(points: NDArray[Any], normals: NDArray[Any] | None = None) -> Any:
    o3d = _o3d()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(np.asarray(normals, np.float64))
    return pc


def _pose(T_o2b: NDArray[np.float64]) -> tuple[float, float, float]:
    return (float(T_o2b[0, 3]), float(T_o2b[1, 3]),
            math.degrees(math.atan2(T_o2b[1, 0], T_o2b[0, 0])) % 360.0)


class _Registration:
    """The reference prepared once; the scene's segment prepared per cloud."""

    def __init__(self, reference: Reference, workspace: Workspace,
                 segment: SegmentConfig | None = None,
                 cfg: RegistrationConfig | None = None) -> None:
        self.cfg = cfg or RegistrationConfig()
        self.workspace = workspace
        self.segment = segment or SegmentConfig()
        self.reference = reference
        self.target = _cloud(reference.points_o, reference.normals_o)

    def _scene(self, points_xyzrgb_c: ArrayLike, T_c2b: ArrayLike) -> tuple[Any, int, float]:
        """The segment as a downsampled Open3D cloud with normals towards the camera."""
        o3d = _o3d()
        seg = segment_cloud(points_xyzrgb_c, T_c2b, self.workspace, self.segment)
        n = len(seg.points_b)
        pc = _cloud(seg.points_b[:, :3]).voxel_down_sample(self.cfg.voxel_m)
        if len(pc.points) >= 10:
            pc.estimate_normals(
                o3d.geometry.KDTreeSearchParamHybrid(radius=self.cfg.normal_radius_m, max_nn=30)
            )
            cam = np.asarray(T_c2b, np.float64)[:3, 3]
            pc.orient_normals_towards_camera_location(cam)
        return pc, n, time.perf_counter()

    def _icp(self, source: Any, init_b2o: NDArray[np.float64], dist_m: float) -> Any:
        reg = _o3d().pipelines.registration
        return reg.registration_icp(
            source, self.target, dist_m, init_b2o,
            reg.TransformationEstimationPointToPlane(),
            reg.ICPConvergenceCriteria(max_iteration=self.cfg.icp_iterations),
        )

    def _prediction(self, icp: Any, n: int, ms: dict[str, float]) -> Prediction:
        x, y, yaw = _pose(invert(np.asarray(icp.transformation)))
        return Prediction(x, y, yaw, float(icp.fitness), "", n, ms=ms)


class TemplateRegistration(_Registration):
    """FPFH + RANSAC global registration of the scene's segment to the reference, refined by
    point-to-plane ICP.

    Args:
        reference: the object's fused cloud (object frame), e.g. :func:`reference_from_views`.
        workspace: where to look (x, y and top).
        segment: the scene segmentation (as the reference's views were segmented).
        cfg: see :class:`RegistrationConfig`.
    """

    def __init__(self, reference: Reference, workspace: Workspace,
                 segment: SegmentConfig | None = None,
                 cfg: RegistrationConfig | None = None) -> None:
        super().__init__(reference, workspace, segment, cfg)
        self.target_fpfh = self._fpfh(self.target)

    def _fpfh(self, pc: Any) -> Any:
        o3d = _o3d()
        return o3d.pipelines.registration.compute_fpfh_feature(
            pc, o3d.geometry.KDTreeSearchParamHybrid(radius=self.cfg.fpfh_radius_m, max_nn=100)
        )

    def predict(self, points_xyzrgb_c: ArrayLike, T_c2b: ArrayLike) -> Prediction:
        """The pose from a camera-frame cloud: ``confidence`` is the ICP fitness (the share of
        the segment's points matched within ``icp_distance_m``); ``ms`` holds ``segment``,
        ``features``, ``ransac``, ``icp`` and ``total``."""
        t0 = time.perf_counter()
        o3d = _o3d()
        reg = o3d.pipelines.registration
        src, n, t1 = self._scene(points_xyzrgb_c, T_c2b)
        if len(src.points) < 10:
            return empty_prediction("nothing stands above the bench", n, t0)
        fpfh = self._fpfh(src)
        t2 = time.perf_counter()
        o3d.utility.random.seed(self.cfg.seed)
        d = self.cfg.ransac_distance_m
        ransac = reg.registration_ransac_based_on_feature_matching(
            src, self.target, fpfh, self.target_fpfh, True, d,
            reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
             reg.CorrespondenceCheckerBasedOnDistance(d)],
            reg.RANSACConvergenceCriteria(self.cfg.ransac_iterations, self.cfg.ransac_confidence),
        )
        t3 = time.perf_counter()
        icp = self._icp(src, np.asarray(ransac.transformation), self.cfg.icp_distance_m)
        t4 = time.perf_counter()
        ms = {"segment": (t1 - t0) * 1e3, "features": (t2 - t1) * 1e3,
              "ransac": (t3 - t2) * 1e3, "icp": (t4 - t3) * 1e3, "total": (t4 - t0) * 1e3}
        return self._prediction(icp, n, ms)


class MultiStartICP(_Registration):
    """Point-to-plane ICP of the scene's segment to the reference from ``cfg.n_starts`` yaws at
    the segment's centroid (the reference's centroid, turned by each yaw, put on the segment's;
    z = 0: the object stands on the bench); the start with the best
    fitness (then the lowest inlier RMSE) is refined at ``icp_distance_m``.

    Args: as :class:`TemplateRegistration`.
    """

    def predict(self, points_xyzrgb_c: ArrayLike, T_c2b: ArrayLike) -> Prediction:
        """The pose from a camera-frame cloud: ``confidence`` is the final ICP fitness; ``ms``
        holds ``segment``, ``icp`` and ``total``."""
        t0 = time.perf_counter()
        src, n, t1 = self._scene(points_xyzrgb_c, T_c2b)
        if len(src.points) < 10:
            return empty_prediction("nothing stands above the bench", n, t0)
        c = np.asarray(src.points).mean(axis=0)
        c_ref = self.reference.points_o.mean(axis=0)
        best = None
        for k in range(self.cfg.n_starts):
            yaw = 2.0 * math.pi * k / self.cfg.n_starts
            # the reference's centroid, turned by the start's yaw, on the segment's centroid
            ca, sa = math.cos(yaw), math.sin(yaw)
            x = c[0] - (ca * c_ref[0] - sa * c_ref[1])
            y = c[1] - (sa * c_ref[0] + ca * c_ref[1])
            init = invert(T_from_xyz_yaw(float(x), float(y), 0.0, yaw))
            r = self._icp(src, init, self.cfg.start_distance_m)
            if best is None or (r.fitness, -r.inlier_rmse) > (best.fitness, -best.inlier_rmse):
                best = r
        assert best is not None
        icp = self._icp(src, np.asarray(best.transformation), self.cfg.icp_distance_m)
        t2 = time.perf_counter()
        ms = {"segment": (t1 - t0) * 1e3, "icp": (t2 - t1) * 1e3, "total": (t2 - t0) * 1e3}
        return self._prediction(icp, n, ms)
