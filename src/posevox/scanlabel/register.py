"""Labels without MoCap: the object's scan registered onto each cloud of a recording, offline.

A user without a motion-capture system records the cell with the object standing in it, moved
by hand between takes, and gets a real training set from that recording and the object's scan
alone (``posevox label --register MESH``; then ``posevox train SIM REAL --finetune SIM_RUN``).
Per cloud, in the calibrated base frame:

1. **Where to look.** The bench plane is fitted and every connected cluster standing on it
   inside the workspace is a candidate (:func:`posevox.geometry.bench.clusters_above_bench`);
   a cluster wider than the object (the object among clutter it touches) gets starts on a grid
   over it.
2. **Multi-start, upright.** At each start, the scan stands on the bench at a yaw every
   ``yaw_step_deg``; the scan's side facing the camera is fitted to the cloud around the start
   by point-to-point ICP (coarse, then fine). A fit that leans more than ``max_tilt_deg`` is
   stood upright where it is: the object stands.
3. **Colour.** The best distinct fits are refined by coloured ICP (Open3D's, Park et al. 2017)
   and scored: the share of the scan's camera-facing points with a cloud point within
   ``inlier_m`` whose chromaticity agrees within ``colour_tol`` after one gain per channel
   (the real camera's white balance is not the scan's).
4. **Kept only where unambiguous.** The label is kept when the best fit explains enough of the
   scan (``min_fitness``) and every distinct fit (``distinct_m`` away or ``distinct_deg`` off
   in yaw, modulo ``symmetry_order``) scores at least ``min_margin`` (relative) lower. An
   object whose front and back the camera cannot tell apart is dropped as ``ambiguous``, not
   labelled at a guess.

What is kept is written as a ``posevox-dataset/1`` folder (atomically, as ``posevox label``
does), each sample's score, margin and fitness in its labels.csv notes and every cloud's
decision in dataset.json under ``labelling``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from posevox.config import config_to_dict
from posevox.errors import ConfigError, InputError, LabellingError
from posevox.frames import (
    T_from_xyz_yaw,
    angle_diff_deg,
    apply_T,
    check_T,
    rot_z,
    tilt_deg_from_T,
    yaw_deg_from_T,
)
from posevox.geometry.bench import SegmentConfig, clusters_above_bench
from posevox.sensing.camera import Intrinsics
from posevox.workspace import DEFAULT_WORKSPACE, Workspace

__all__ = [
    "DROP_REASONS",
    "RegisterConfig",
    "RegisterSummary",
    "Registration",
    "ScanModel",
    "register_cloud",
    "register_recording",
]

DROP_REASONS = ("unreadable", "nothing_on_bench", "poor_fit", "ambiguous")
_COARSE_THIN = 8  # the multi-start fits every 8th camera-facing scan point
_REFINED = 8  # the best distinct coarse fits (in shape and colour) refined and compared


@dataclass(frozen=True)
class RegisterConfig:
    """How the scan is registered onto a cloud (saved in dataset.json under ``labelling``).

    Attributes:
        yaw_step_deg: the multi-start's yaw step (degrees).
        inlier_m: a scan point is explained by a cloud point this near (metres).
        min_fitness: the kept fit explains at least this share of the scan's camera-facing
            points (in shape; points hidden behind nearer returns do not count).
        min_score: ... and at least this share in shape and colour together (a fit on another
            object of the same shape but not the same colours is refused).
        min_margin: every distinct fit scores at least this share below the best (relative:
            0.1 = 10 % lower); else the cloud is dropped as ambiguous.
        distinct_m, distinct_deg: fits this far apart in position (metres) or yaw (degrees,
            modulo ``symmetry_order``) are distinct answers.
        symmetry_order: the object's yaw symmetry the labels may not tell apart (2: a box
            turned 180 degrees is the same box); 1 = none.
        max_tilt_deg: a fit leaning more than this is stood upright where it is (the object
            stands).
        colour: score (and refine) with colour; False = shape alone.
        colour_tol: chromaticity distance counted as agreeing.
        max_starts: at most this many start positions a cloud.
        model_points: points sampled on the scan's surface.
        voxel_m: the cloud around a start is thinned to this voxel (metres).
        workspace: the base-frame box searched.
        cloud_format: ``"ply"`` or ``"pcd"`` for the stored clouds.
    """

    yaw_step_deg: float = 15.0
    inlier_m: float = 0.006
    min_fitness: float = 0.5
    min_score: float = 0.2
    min_margin: float = 0.15
    distinct_m: float = 0.02
    distinct_deg: float = 20.0
    symmetry_order: int = 1
    max_tilt_deg: float = 8.0
    colour: bool = True
    colour_tol: float = 0.08
    max_starts: int = 32
    model_points: int = 6000
    voxel_m: float = 0.003
    workspace: Workspace = DEFAULT_WORKSPACE
    cloud_format: str = "ply"

    def __post_init__(self) -> None:
        positive = (self.yaw_step_deg, self.inlier_m, self.distinct_m, self.distinct_deg,
                    self.colour_tol, self.voxel_m)
        if not all(math.isfinite(v) and v > 0 for v in positive):
            raise ConfigError(f"register: steps, distances and tolerances must be > 0: {self}")
        if not (0.0 < self.min_fitness <= 1.0 and 0.0 <= self.min_score <= 1.0
                and 0.0 <= self.min_margin < 1.0):
            raise ConfigError("register: min_fitness must be in (0, 1], min_score in [0, 1], "
                              "min_margin in [0, 1)")
        if self.symmetry_order < 1 or self.max_starts < 1 or self.model_points < 100:
            raise ConfigError("register: symmetry_order and max_starts >= 1, model_points >= 100")
        if self.cloud_format not in ("ply", "pcd"):
            raise ConfigError(
                f"register: cloud_format must be ply or pcd, not {self.cloud_format!r}")


class ScanModel:
    """The scan as registration uses it: surface points, normals and colours (object frame).

    Args:
        mesh: a coloured trimesh in the object's frame (metres), e.g.
            :func:`posevox.lab.objects.make_object`.
        n: points sampled on its surface (by area).
        seed: the sampling's seed.
    """

    def __init__(self, mesh: Any, n: int = 6000, seed: int = 0) -> None:
        from posevox.lab.objects import corner_colours

        rng = np.random.default_rng(seed)
        area = np.asarray(mesh.area_faces, np.float64)
        if not len(area) or area.sum() <= 0:
            raise InputError("register: the scan has no surface")
        f = rng.choice(len(area), size=n, p=area / area.sum())
        w = rng.dirichlet(np.ones(3), size=n)
        tri = np.asarray(mesh.triangles)[f]
        self.points_o = np.einsum("nk,nkd->nd", w, tri)
        self.normals_o = np.asarray(mesh.face_normals, np.float64)[f]
        self.rgb = np.einsum("nk,nkd->nd", w, corner_colours(mesh)[f].astype(np.float64))
        verts = np.asarray(mesh.vertices, np.float64)
        self.rest_z_m = -float(verts[:, 2].min())
        self.centre_xy_o = 0.5 * (verts[:, :2].min(axis=0) + verts[:, :2].max(axis=0))
        self.radius_m = float(np.linalg.norm(verts[:, :2] - self.centre_xy_o, axis=1).max())
        self.height_m = float(verts[:, 2].max() - verts[:, 2].min())

    def facing(self, T_o2b: NDArray[np.float64], camera_b: NDArray[np.float64]
               ) -> NDArray[np.bool_]:
        """(n,) the points whose surface faces the camera at ``T_o2b``."""
        cam_o = T_o2b[:3, :3].T @ (camera_b - T_o2b[:3, 3])
        return np.einsum("nd,nd->n", self.normals_o, cam_o - self.points_o) > 0


@dataclass(frozen=True)
class Registration:
    """One cloud's registration.

    Attributes:
        kept: the label can be trusted (else ``reason`` says why not).
        reason: ``""`` when kept, else one of :data:`DROP_REASONS`.
        T_o2b: (4, 4) the best fit (NaN where there was none).
        score: its share of camera-facing scan points explained in shape and colour.
        fitness: its share explained in shape alone.
        rmse_m: its inliers' RMS distance (metres).
        rival_score: the best distinct fit's score (0 where none).
        rival_T_o2b: (4, 4) that fit (NaN where none).
        n_starts: start positions tried.
    """

    kept: bool
    reason: str
    T_o2b: NDArray[np.float64]
    score: float = 0.0
    fitness: float = 0.0
    rmse_m: float = float("nan")
    rival_score: float = 0.0
    rival_T_o2b: NDArray[np.float64] = field(default_factory=lambda: np.full((4, 4), np.nan))
    n_starts: int = 0

    @property
    def margin(self) -> float:
        """How much lower the best distinct fit scores, relative (1 where none)."""
        return 1.0 - self.rival_score / self.score if self.score > 0 else 0.0

    def to_json(self) -> dict[str, Any]:
        ok = np.isfinite(self.T_o2b).all()
        out: dict[str, Any] = {"kept": self.kept, "reason": self.reason,
                               "score": round(self.score, 4), "fitness": round(self.fitness, 4),
                               "rival_score": round(self.rival_score, 4),
                               "margin": round(self.margin, 4), "n_starts": self.n_starts}
        if ok:
            out.update(x_m=round(float(self.T_o2b[0, 3]), 5),
                       y_m=round(float(self.T_o2b[1, 3]), 5),
                       yaw_deg=round(yaw_deg_from_T(self.T_o2b), 3),
                       rmse_m=round(self.rmse_m, 5))
        if np.isfinite(self.rival_T_o2b).all():
            out["rival"] = {"x_m": round(float(self.rival_T_o2b[0, 3]), 5),
                            "y_m": round(float(self.rival_T_o2b[1, 3]), 5),
                            "yaw_deg": round(yaw_deg_from_T(self.rival_T_o2b), 3)}
        return out


def _o3d() -> Any:
    try:
        import open3d as o3d
    except ImportError as err:  # pragma: no cover - open3d is a core dependency
        raise ConfigError("posevox label --register needs open3d (pip install open3d)") from err
    return o3d


def _pcd(points: NDArray[np.floating], rgb: NDArray[np.floating] | None = None) -> Any:
    o3d = _o3d()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    if rgb is not None:
        pc.colors = o3d.utility.Vector3dVector(np.clip(np.asarray(rgb, np.float64), 0, 1))
    return pc


def _chroma(rgb: NDArray[np.float64]) -> NDArray[np.float64]:
    s = rgb.sum(axis=1, keepdims=True)
    return rgb[:, :2] / np.maximum(s, 1e-6)


def _starts(clusters: list[NDArray[np.float32]], model: ScanModel, cfg: RegisterConfig
            ) -> list[NDArray[np.float64]]:
    """Start positions (x, y) over the clusters that could hold the object: one at each
    cluster no wider than the object (all of them first), then a grid over the wider ones (the
    object among clutter it touches), the most supported first, up to ``max_starts``."""
    r = model.radius_m
    single: list[tuple[int, NDArray[np.float64]]] = []
    grid: list[tuple[int, NDArray[np.float64]]] = []
    for c in clusters:
        if len(c) < 30:
            continue
        xy = c[:, :2].astype(np.float64)
        mid = np.median(xy, axis=0)
        if np.linalg.norm(xy - mid, axis=1).max() <= 1.5 * r:
            single.append((len(c), mid))
            continue
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        step = max(r, 0.02)
        gx = np.arange(lo[0], hi[0] + step / 2, step)
        gy = np.arange(lo[1], hi[1] + step / 2, step)
        for g in np.stack(np.meshgrid(gx, gy), -1).reshape(-1, 2):
            n = int((np.linalg.norm(xy - g, axis=1) < r).sum())
            if n >= 30:
                grid.append((n, g))
    single.sort(key=lambda s: -s[0])
    grid.sort(key=lambda s: -s[0])
    return [s for _, s in (single + grid)[: cfg.max_starts]]


class _Fitter:
    """The fits of one cloud: the scene around each start, ICP, the score."""

    def __init__(self, scene_b: NDArray[np.float32], camera_b: NDArray[np.float64],
                 model: ScanModel, cfg: RegisterConfig, view: _View | None = None) -> None:
        from scipy.spatial import cKDTree

        self.cfg, self.model, self.camera_b, self.view = cfg, model, camera_b, view
        pc = _pcd(scene_b[:, :3], scene_b[:, 3:6]).voxel_down_sample(cfg.voxel_m)
        self.xyz = np.asarray(pc.points)
        self.rgb = np.asarray(pc.colors)
        self.tree = cKDTree(self.xyz)
        o3d = _o3d()
        self._reg = o3d.pipelines.registration
        self._p2p = self._reg.TransformationEstimationPointToPoint()

    def target(self, xy: NDArray[np.float64]) -> Any:
        near = np.linalg.norm(self.xyz[:, :2] - xy, axis=1) < self.model.radius_m + 0.04
        return _pcd(self.xyz[near], self.rgb[near])

    def _source(self, T: NDArray[np.float64], colour: bool = False, thin: int = 1) -> Any:
        m = np.flatnonzero(self.model.facing(T, self.camera_b))[::thin]
        return _pcd(self.model.points_o[m] @ T[:3, :3].T + T[:3, 3],
                    self.model.rgb[m] if colour else None)

    def icp(self, T0: NDArray[np.float64], target: Any, dists_m: tuple[float, ...],
            thin: int = 1) -> NDArray[np.float64]:
        """Point-to-point ICP of the scan's camera-facing side (every ``thin``-th point) at
        each correspondence distance of ``dists_m`` in turn."""
        T = T0
        for dist in dists_m:
            crit = self._reg.ICPConvergenceCriteria(max_iteration=20 if thin > 1 else 30)
            r = self._reg.registration_icp(self._source(T, thin=thin), target, dist, np.eye(4),
                                           self._p2p, crit)
            T = np.asarray(r.transformation) @ T
        return T

    def colour_icp(self, T: NDArray[np.float64], target: Any) -> NDArray[np.float64]:
        """Coloured ICP from ``T`` (kept as it was where Open3D cannot fit)."""
        if not target.has_normals():  # a start's cloud serves several candidates
            target.estimate_normals(self._reg_search())
        src = self._source(T, colour=True)
        src.estimate_normals(self._reg_search())
        try:
            r = self._reg.registration_colored_icp(
                src, target, 1.5 * self.cfg.inlier_m, np.eye(4),
                self._reg.TransformationEstimationForColoredICP(),
                self._reg.ICPConvergenceCriteria(max_iteration=30))
        except RuntimeError:
            return T
        return np.asarray(r.transformation) @ T

    @staticmethod
    def _reg_search() -> Any:
        return _o3d().geometry.KDTreeSearchParamHybrid(radius=0.01, max_nn=30)

    def score(self, T: NDArray[np.float64], thin: int = 1) -> tuple[float, float, float]:
        """(score, fitness, rmse_m) of the fit ``T``: the camera-facing scan points (every
        ``thin``-th) explained in shape and colour, in shape alone, and the inliers' RMS
        distance."""
        m = np.flatnonzero(self.model.facing(T, self.camera_b))[::thin]
        if not len(m):
            return 0.0, 0.0, float("nan")
        P = self.model.points_o[m] @ T[:3, :3].T + T[:3, 3]
        d, j = self.tree.query(P, distance_upper_bound=self.cfg.inlier_m)
        ok = np.isfinite(d)
        if not ok.any():
            return 0.0, 0.0, float("nan")
        fitness = float(ok.mean())
        if self.view is not None:  # a scan point hidden behind a nearer return is no evidence
            hidden = ~ok & self.view.in_front(P, self.cfg.inlier_m)
            shown = 1.0 - float(hidden.mean())
            fitness = float(ok.sum()) / max(1, int((~hidden).sum())) * min(1.0, shown / 0.3)
        rmse = float(np.sqrt(np.mean(d[ok] ** 2)))
        if not self.cfg.colour:
            return fitness, fitness, rmse
        seen, scan = self.rgb[j[ok]], self.model.rgb[m][ok]
        gain = np.clip(np.median(seen, axis=0) / np.maximum(np.median(scan, axis=0), 1e-3),
                       0.5, 2.0)
        agree = np.linalg.norm(_chroma(seen) - _chroma(scan * gain), axis=1) < self.cfg.colour_tol
        return fitness * float(agree.mean()), fitness, rmse


class _View:
    """The camera's depth image of the cloud: what lies in front of a point."""

    def __init__(self, points_c: NDArray[np.float32], T_c2b: NDArray[np.float64],
                 intrinsics: Intrinsics) -> None:
        self.K, self.T_b2c = intrinsics, np.linalg.inv(T_c2b)
        u, v, ok = intrinsics.pixels(points_c)
        self.depth = np.full(intrinsics.height * intrinsics.width, np.inf)
        np.minimum.at(self.depth, v[ok] * intrinsics.width + u[ok], points_c[ok, 2])

    def in_front(self, P_b: NDArray[np.float64], tol_m: float) -> NDArray[np.bool_]:
        """(N,) whether the camera has a return nearer than each base-frame point (by more
        than ``tol_m``): the point may be there, hidden."""
        Pc = P_b @ self.T_b2c[:3, :3].T + self.T_b2c[:3, 3]
        u, v, ok = self.K.pixels(Pc)
        out = np.zeros(len(P_b), bool)
        out[ok] = self.depth[v[ok] * self.K.width + u[ok]] < Pc[ok, 2] - tol_m
        return out


def _turned(T: NDArray[np.float64], centre_xy_o: NDArray[np.float64], deg: float
            ) -> NDArray[np.float64]:
    """``T`` turned by ``deg`` about the object's vertical axis through its body centre."""
    c = np.r_[centre_xy_o, 0.0]
    Rz = rot_z(math.radians(deg))
    out = T.copy()
    out[:3, :3] = T[:3, :3] @ Rz
    out[:3, 3] = T[:3, 3] + T[:3, :3] @ c - out[:3, :3] @ c
    return out


def _distinct(a: NDArray[np.float64], b: NDArray[np.float64], cfg: RegisterConfig) -> bool:
    dyaw = abs(float(angle_diff_deg(yaw_deg_from_T(a), yaw_deg_from_T(b),
                                    period_deg=360.0 / cfg.symmetry_order)))
    return bool(np.hypot(*(a[:2, 3] - b[:2, 3])) >= cfg.distinct_m or dyaw >= cfg.distinct_deg)


def register_cloud(points_xyzrgb_c: NDArray[np.floating], T_c2b: NDArray[np.float64],
                   model: ScanModel, cfg: RegisterConfig | None = None,
                   intrinsics: Intrinsics | None = None) -> Registration:
    """Register the scan onto one cloud (camera frame, metres, rgb in [0, 1]).

    With the camera's ``intrinsics``, scan points hidden behind nearer returns (an occluder in
    front of the object) count neither for nor against a fit; without, every camera-facing
    scan point must be explained.

    Returns:
        A :class:`Registration`: the best fit, whether it is kept and why not.
    """
    cfg = cfg or RegisterConfig()
    T_c2b = check_T(T_c2b, "T_c2b")
    P = np.asarray(points_xyzrgb_c, np.float32)
    if P.ndim != 2 or P.shape[1] not in (3, 6):
        raise InputError(f"register: a cloud must be (N, 3) or (N, 6) x, y, z[, r, g, b], "
                         f"got shape {P.shape}")
    P = P[np.isfinite(P[:, :3]).all(axis=1)]
    if P.shape[1] < 6:
        P = np.hstack([P[:, :3], np.full((len(P), 3), 0.5, np.float32)])
    Pb = np.c_[apply_T(T_c2b, P[:, :3]), P[:, 3:6]]
    nan4 = np.full((4, 4), np.nan)
    clusters, plane, _ = clusters_above_bench(Pb, cfg.workspace, SegmentConfig(min_height_m=0.01))
    starts = _starts(clusters, model, cfg)
    if not starts:
        return Registration(False, "nothing_on_bench", nan4)
    lo, hi = np.asarray(cfg.workspace.min_m), np.asarray(cfg.workspace.max_m)
    h = plane.height_m(Pb)
    reach = model.radius_m + 0.02  # an object standing at the workspace's edge reaches beyond
    around = (h > -0.01) & (h < model.height_m + 0.03) & np.all(
        (Pb[:, :2] >= lo[:2] - reach) & (Pb[:, :2] < hi[:2] + reach), axis=1)
    view = None if intrinsics is None else _View(P, T_c2b, intrinsics)
    fitter = _Fitter(Pb[around], T_c2b[:3, 3], model, cfg, view)
    scored = _scored_fits(fitter, starts, plane, cfg)
    if not scored:
        return Registration(False, "poor_fit", nan4, n_starts=len(starts))
    s, fit, rmse, best = scored[0]
    rivals = [r for r in scored[1:] if _distinct(r[3], best, cfg)]
    rival = rivals[0] if rivals else (0.0, 0.0, float("nan"), nan4)
    reason = "poor_fit" if fit < cfg.min_fitness or s < cfg.min_score else ""
    reg = Registration(False, reason, best, s, fit, rmse, rival[0], rival[3], len(starts))
    if not reason and reg.margin < cfg.min_margin:
        reason = "ambiguous"
    return replace(reg, kept=not reason, reason=reason)


def _scored_fits(fitter: _Fitter, starts: list[NDArray[np.float64]], plane: Any,
                 cfg: RegisterConfig) -> list[tuple[float, float, float, NDArray[np.float64]]]:
    """The multi-start: upright ICP at every start and yaw; the best distinct fits (in shape
    and colour),
    and the best turned about its axis, refined (all points, then in colour where that scores
    better); (score, fitness, rmse_m, T_o2b) of each, best first. A fit that leans more than
    ``max_tilt_deg`` is stood upright where it is (the object stands)."""
    model, n = fitter.model, plane.normal

    def on_bench(x: float, y: float, yaw_rad: float) -> NDArray[np.float64]:
        z = -(plane.offset_m + n[0] * x + n[1] * y) / n[2] + model.rest_z_m
        return T_from_xyz_yaw(x, y, z, yaw_rad)

    def stand(T: NDArray[np.float64]) -> NDArray[np.float64]:
        if float(tilt_deg_from_T(T)) <= cfg.max_tilt_deg:
            return T
        return on_bench(float(T[0, 3]), float(T[1, 3]), math.radians(yaw_deg_from_T(T)))

    fits: list[tuple[float, NDArray[np.float64], Any]] = []
    for xy in starts:
        target = fitter.target(xy)
        if len(target.points) < 30:
            continue
        for yaw in np.arange(0.0, 360.0, cfg.yaw_step_deg):
            a = math.radians(yaw)
            x, y = xy - rot_z(a)[:2, :2] @ model.centre_xy_o
            T = stand(fitter.icp(on_bench(float(x), float(y), a), target, (0.02, 0.01),
                                 thin=_COARSE_THIN))
            fits.append((fitter.score(T, thin=_COARSE_THIN)[0], T, target))
    fits.sort(key=lambda f: -f[0])
    picked: list[tuple[NDArray[np.float64], Any]] = []
    for _, T, target in fits:
        if all(_distinct(T, Q, cfg) for Q, _ in picked):
            picked.append((T, target))
        if len(picked) == _REFINED:
            break
    if picked:  # the best turned about its body's axis: the confusions a camera may not settle
        T, target = picked[0]
        picked += [(_turned(T, model.centre_xy_o, a), target) for a in (90.0, 180.0, 270.0)]
    scored = []
    for T, target in picked:
        T = stand(fitter.icp(T, target, (2 * cfg.inlier_m, cfg.inlier_m)))
        best = (*fitter.score(T), T)
        if cfg.colour:
            Tc = stand(fitter.colour_icp(T, target))
            best = max(best, (*fitter.score(Tc), Tc), key=lambda f: f[0])
        scored.append(best)
    scored.sort(key=lambda f: -f[0])
    return scored


@dataclass
class RegisterSummary:
    """What a registration run did.

    Attributes:
        out: the dataset folder written.
        n_clouds: clouds in the recording.
        kept: samples written.
        dropped: clouds dropped per reason (every reason of :data:`DROP_REASONS`).
        registrations: every cloud's :class:`Registration` (None: unreadable).
    """

    out: Path
    n_clouds: int
    kept: int
    dropped: dict[str, int]
    registrations: list[Registration | None]

    def to_json(self) -> dict[str, Any]:
        return {"out": str(self.out), "n_clouds": self.n_clouds, "kept": self.kept,
                "dropped": dict(self.dropped)}


def register_recording(
    recording: str | os.PathLike[str],
    mesh_path: str | os.PathLike[str],
    T_c2b: NDArray[np.float64],
    object_name: str,
    out: str | os.PathLike[str],
    *,
    cfg: RegisterConfig | None = None,
    topic: str | None = None,
    intrinsics: Intrinsics | None = None,
    overwrite: bool = False,
    progress: Callable[[int, Registration | None], None] | None = None,
) -> RegisterSummary:
    """Label every cloud of a recording by registering the scan onto it; write a dataset.

    Args:
        recording: a ROS 1 bag, ROS 2 bag folder, MCAP file, or a folder of PLY / PCD clouds
            or RGB-D pairs (what ``posevox run --source`` reads).
        mesh_path: the object's coloured scan (PLY, OBJ, ...), in the object's frame, metres,
            or a built-in object's name (``detergent``, ...).
        T_c2b: (4, 4) the camera pose in the base frame (metres).
        object_name: the dataset's object name.
        out: the dataset folder to create (refused if it exists and is not empty, unless
            ``overwrite``; replaced only once the new one is complete).
        cfg: registration options.
        topic: the cloud topic of a recording (None: its only PointCloud2 topic).
        intrinsics: written to dataset.json where known.
        progress: called after each cloud with the count so far and its registration.

    Raises:
        InputError: an unreadable mesh or recording (named).
        LabellingError: no cloud could be labelled (the counts per reason).
    """
    from posevox._io import atomic_write_text
    from posevox.data import DatasetInfo, DatasetWriter
    from posevox.data.format import INFO_FILE
    from posevox.lab.objects import make_object
    from posevox.labelling.label import atomic_dataset
    from posevox.sensing.sources import open_source

    cfg = cfg or RegisterConfig()
    T_c2b = check_T(T_c2b, "T_c2b")
    dest = Path(out)
    if dest.exists() and (not dest.is_dir() or any(dest.iterdir())) and not overwrite:
        raise InputError(f"{dest}: exists and is not empty; use --overwrite to replace it")
    model = ScanModel(make_object(os.fspath(mesh_path)), cfg.model_points)
    regs: list[Registration | None] = []
    dropped = dict.fromkeys(DROP_REASONS, 0)
    source = open_source(os.fspath(recording), topic=topic)
    info = DatasetInfo(object=object_name, T_c2b=T_c2b, intrinsics=intrinsics,
                       workspace=cfg.workspace,
                       sensor={"source": "recording", "recording": os.fspath(recording)})
    why: list[str] = []
    try:
        with atomic_dataset(dest) as tmp:
            with DatasetWriter(tmp, info, mode="new") as writer:
                for k, frame in enumerate(source):
                    cloud, reg = frame.cloud, None
                    if cloud is None:
                        why.append(f"{frame.name}: {frame.error}")
                    else:
                        reg = register_cloud(cloud.points, T_c2b, model, cfg, intrinsics)
                    regs.append(reg)
                    if cloud is None or reg is None or not reg.kept:
                        dropped["unreadable" if reg is None else reg.reason] += 1
                    else:
                        T = reg.T_o2b
                        writer.add_cloud(cloud.points, float(T[0, 3]), float(T[1, 3]),
                                         yaw_deg_from_T(T), stamp_ns=frame.stamp_ns,
                                         notes={"register_score": round(reg.score, 4),
                                                "register_margin": round(reg.margin, 4),
                                                "register_fitness": round(reg.fitness, 4)},
                                         fmt=cfg.cloud_format, shape=cloud.shape)
                    if progress is not None:
                        progress(k + 1, reg)
            kept = len(regs) - sum(dropped.values())
            if not kept:
                counts = ", ".join(f"{r} {n}" for r, n in dropped.items() if n)
                raise LabellingError(f"{recording}: none of the {len(regs)} clouds could be "
                                     f"labelled by registration ({counts})")
            info.extra["labelling"] = {
                "method": "register", "mesh": os.fspath(mesh_path), "kept": kept,
                "n_clouds": len(regs), "dropped": dropped, "config": config_to_dict(cfg),
                "clouds": [None if r is None else r.to_json() for r in regs],
                "unreadable": why, "notes": list(source.notes)}
            atomic_write_text(tmp / INFO_FILE, info.to_text())
    finally:
        source.close()
    return RegisterSummary(dest, len(regs), kept, dropped, regs)
