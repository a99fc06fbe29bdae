"""A tiny synthetic dataset for tests: an asymmetric object (a box with a handle on +x) seen by a
camera 1 m away; written with posevox.data.DatasetWriter as camera-frame clouds."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from posevox.data import DatasetInfo, DatasetWriter
from posevox.frames import T_from_Rt, invert
from posevox.sensing.camera import Intrinsics, points_from_depth
from posevox.workspace import DEFAULT_WORKSPACE


def camera_T_c2b() -> np.ndarray:
    """A camera at (0.5, -0.6, 0.8) looking at the bench centre, optical z forward, y down."""
    eye = np.array([0.5, -0.6, 0.8])
    target = np.array([0.5, 0.25, 0.0])
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return T_from_Rt(np.stack([x, y, z], axis=1), eye)


def object_points_o(rng: np.random.Generator, n: int = 1500) -> np.ndarray:
    """(n, 6) surface-ish points of a 6 x 4 x 12 cm box (red) with a 4 cm handle (blue) on +x."""
    body = rng.uniform([-0.03, -0.02, 0.0], [0.03, 0.02, 0.12], (n, 3))
    handle = rng.uniform([0.03, -0.01, 0.06], [0.07, 0.01, 0.10], (n // 4, 3))
    rgb_b = np.tile([0.8, 0.1, 0.1], (n, 1))
    rgb_h = np.tile([0.1, 0.1, 0.8], (n // 4, 1))
    return np.concatenate([np.hstack([body, rgb_b]), np.hstack([handle, rgb_h])])


def distractor_points_b(rng: np.random.Generator, x: float, y: float) -> np.ndarray:
    """(n, 6) points of a green 5 x 5 x 8 cm box standing at (x, y), base frame: not the object."""
    P = rng.uniform([x - 0.025, y - 0.025, 0.0], [x + 0.025, y + 0.025, 0.08], (800, 3))
    return np.hstack([P, np.tile([0.1, 0.7, 0.2], (800, 1))])


def scene_points_c(
    rng: np.random.Generator,
    x: float | None,
    y: float | None,
    yaw_deg: float | None,
    T_c2b: np.ndarray,
    *,
    distractor_xy: tuple[float, float] | None = None,
) -> np.ndarray:
    """(N, 6) camera-frame cloud: the object at (x, y, yaw) (None: no object), a bench plane at
    z = 0, optionally a distractor, a few NaNs."""
    parts = []
    if x is not None and y is not None and yaw_deg is not None:
        P = object_points_o(rng)
        a = np.radians(yaw_deg)
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        P[:, :2] = P[:, :2] @ R.T + [x, y]
        parts.append(P)
    if distractor_xy is not None:
        parts.append(distractor_points_b(rng, *distractor_xy))
    bench = np.hstack([rng.uniform([0, 0, 0], [1.0, 0.5, 0.0], (800, 3)), np.full((800, 3), 0.9)])
    Pb = np.vstack([*parts, bench]).astype(np.float32)
    Pc = Pb.copy()
    T_b2c = invert(T_c2b)
    Pc[:, :3] = Pb[:, :3] @ T_b2c[:3, :3].T + T_b2c[:3, 3]
    Pc[:20, :3] = np.nan
    return Pc


def organised_scene_c(T_c2b: np.ndarray, K: Intrinsics, seed: int = 0) -> np.ndarray:
    """(H * W, 6) organised camera-frame cloud (metres, row-major, NaN = no return) of a camera
    of intrinsics ``K`` at ``T_c2b``: a wide bench at z = 0 (base) with a 10 x 10 x 12 cm box
    on it at (0.5, 0.25), each pixel's point on its own ray, a few pixels without return."""
    rng = np.random.default_rng(seed)
    u, v = np.meshgrid(np.arange(K.width), np.arange(K.height))
    d_c = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones(u.shape)], -1)
    d_b = d_c @ T_c2b[:3, :3].T
    o = T_c2b[:3, 3]
    with np.errstate(divide="ignore"):
        t_bench = np.where(d_b[..., 2] < 0, -o[2] / d_b[..., 2], np.inf)
        t_box = np.where(d_b[..., 2] < 0, (0.12 - o[2]) / d_b[..., 2], np.inf)
    top = o + t_box[..., None] * d_b
    on_box = (np.abs(top[..., 0] - 0.5) < 0.05) & (np.abs(top[..., 1] - 0.25) < 0.05)
    t = np.where(on_box, t_box, t_bench)  # depth along the optical axis: d_c's z is 1
    depth = t * (1.0 + 0.002 * rng.standard_normal(t.shape))  # noise along the ray
    depth[rng.random(t.shape) < 0.02] = np.nan
    depth[~np.isfinite(depth) | (depth > 4.0)] = np.nan
    rgb = rng.integers(0, 256, (K.height, K.width, 3), dtype=np.uint8)
    return points_from_depth(depth, K, rgb)


def write_dataset(
    root: Path,
    n: int,
    seed: int = 0,
    splits: tuple[float, float] = (0.6, 0.8),
    T_c2b: np.ndarray | None = None,
    *,
    negatives: int = 0,
    distractors: bool = False,
) -> Path:
    """Write ``n`` samples (train / val / test by position in the file) to ``root``, seen from
    ``T_c2b`` (default :func:`camera_T_c2b`); ``negatives`` more scenes without the object (the
    bench and, with ``distractors``, the green box: every sample then has one), split alike."""
    rng = np.random.default_rng(seed)
    T = camera_T_c2b() if T_c2b is None else T_c2b
    info = DatasetInfo(object="synthetic", T_c2b=T, workspace=DEFAULT_WORKSPACE)

    def split_of(i: int, k: int) -> str:
        return "train" if i < splits[0] * k else ("val" if i < splits[1] * k else "test")

    with DatasetWriter(root, info) as w:
        for i in range(n):
            x, y = rng.uniform([0.2, 0.15], [0.8, 0.35])
            yaw = float(rng.uniform(0, 360))
            d = (float(x + (0.25 if x < 0.5 else -0.25)), 0.25) if distractors else None
            w.add_cloud(scene_points_c(rng, x, y, yaw, T, distractor_xy=d), float(x), float(y),
                        yaw, split=split_of(i, n))
        for i in range(negatives):
            d = tuple(rng.uniform([0.2, 0.15], [0.8, 0.35])) if distractors else None
            w.add_cloud(scene_points_c(rng, None, None, None, T, distractor_xy=d),
                        present=False, split=split_of(i, negatives))
    return root
