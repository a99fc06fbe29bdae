"""A picture of one prediction: the cloud from above in the base frame and the camera's view, the
estimated position, yaw arrow and confidence drawn on both (and the label where it is known)."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from posevox.frames import apply_T, invert
from posevox.viz.common import check_figure_path, no_data_background, over_no_data, save_figure
from posevox.viz.show import _top_view
from posevox.workspace import BENCH_SIZE_M, Workspace

__all__ = ["Drawn", "camera_view", "draw_prediction", "fit_pinhole"]

_ARROW_M = 0.09
_MARGIN_M = 0.08
_OK = "#1db954"
_DOUBT = "#ff9f1c"
_LABEL = "#ff2d55"


@dataclass(frozen=True)
class Drawn:
    """What is drawn for one pose (base frame): position (m), yaw (deg) and its caption."""

    x_m: float
    y_m: float
    yaw_deg: float


def fit_pinhole(
    xyz_c: NDArray[np.floating], shape: tuple[int, int]
) -> tuple[float, float, float, float] | None:
    """The pinhole ``(fx, fy, cx, cy)`` of an organised camera-frame cloud, fitted by least
    squares to ``u = fx x / z + cx``, ``v = fy y / z + cy`` over the valid pixels (exact for a
    back-projected depth image); None with fewer than 10 valid pixels or a degenerate fit."""
    h, w = shape
    P = np.asarray(xyz_c, np.float64).reshape(h, w, 3)
    v, u = np.mgrid[0:h, 0:w]
    ok = np.isfinite(P).all(axis=2) & (P[..., 2] > 1e-6)
    if ok.sum() < 10:
        return None
    a = P[..., 0][ok] / P[..., 2][ok]
    b = P[..., 1][ok] / P[..., 2][ok]
    out = []
    for r, t in ((a, u[ok]), (b, v[ok])):
        A = np.stack([r, np.ones_like(r)], axis=1)
        (f, c), *_ = np.linalg.lstsq(A, t.astype(np.float64), rcond=None)
        if not (np.isfinite(f) and f > 1e-3):
            return None
        out += [float(f), float(c)]
    fx, cx, fy, cy = out
    return fx, fy, cx, cy


def camera_view(
    points_c: NDArray[np.floating], shape: tuple[int, int] | None, width_px: int = 640
) -> tuple[NDArray[np.float32], tuple[float, float, float, float]]:
    """The camera's view of a cloud and the pinhole that maps camera-frame points onto it.

    An organised cloud (``shape`` = (H, W)) is its own image (each pixel its point's colour,
    no return drawn as no data) with the pinhole fitted to it (:func:`fit_pinhole`); an
    unorganised one is projected through a virtual pinhole at the camera's origin that frames
    every point in front of it, ``width_px`` wide, nearest point on top.

    Returns:
        (H, W, 3) float image in [0, 1] and ``(fx, fy, cx, cy)``.
    """
    P = np.asarray(points_c, np.float32).reshape(-1, 6)
    if shape is not None and shape[0] * shape[1] == len(P) and shape[0] > 1:
        pin = fit_pinhole(P[:, :3], shape)
        if pin is not None:
            h, w = shape
            rgba = np.zeros((h, w, 4), np.float32)
            ok = np.isfinite(P[:, :3]).all(axis=1).reshape(h, w)
            rgba[..., :3] = np.clip(np.nan_to_num(P[:, 3:6].reshape(h, w, 3)), 0, 1)
            rgba[..., 3] = ok
            return over_no_data(rgba, max(4, w // 80)), pin
    good = np.isfinite(P[:, :3]).all(axis=1) & (P[:, 2] > 1e-3)
    Q = P[good]
    if len(Q) == 0:
        h = int(width_px * 0.75)
        return no_data_background((h, width_px)), (1.0, 1.0, width_px / 2, h / 2)
    a = Q[:, 0] / Q[:, 2]
    b = Q[:, 1] / Q[:, 2]
    a_lo, a_hi = np.percentile(a, [0.5, 99.5])
    b_lo, b_hi = np.percentile(b, [0.5, 99.5])
    span_a = max(float(a_hi - a_lo), 1e-3)
    span_b = max(float(b_hi - b_lo), 1e-3)
    f = (width_px - 1) / (1.1 * span_a)
    h = int(np.clip(round(f * 1.1 * span_b), 120, 2 * width_px))
    cx = (width_px - 1) / 2 - f * float(a_lo + a_hi) / 2
    cy = (h - 1) / 2 - f * float(b_lo + b_hi) / 2
    u = np.round(f * a + cx).astype(np.int64)
    v = np.round(f * b + cy).astype(np.int64)
    inside = (u >= 0) & (u < width_px) & (v >= 0) & (v < h)
    u, v, z, rgb = u[inside], v[inside], Q[inside, 2], Q[inside, 3:6]
    order = np.argsort(-z)  # far first: the nearest point is written last
    rgba = np.zeros((h, width_px, 4), np.float32)
    rgba[v[order], u[order], :3] = np.clip(rgb[order], 0, 1)
    rgba[v[order], u[order], 3] = 1.0
    return over_no_data(rgba, 8), (f, f, cx, cy)


def _project(
    T_b2c: NDArray[np.float64], pin: tuple[float, float, float, float], xyz_b: NDArray[np.float64]
) -> NDArray[np.float64] | None:
    """(N, 2) pixels of base-frame points, or None where any is behind the camera."""
    c = apply_T(T_b2c, np.asarray(xyz_b, np.float64).reshape(-1, 3))
    if (c[:, 2] <= 1e-6).any():
        return None
    fx, fy, cx, cy = pin
    return np.stack([fx * c[:, 0] / c[:, 2] + cx, fy * c[:, 1] / c[:, 2] + cy], axis=1)


def draw_prediction(
    out: str | os.PathLike[str],
    points_c: NDArray[np.floating],
    T_c2b: NDArray[np.floating],
    *,
    shape: tuple[int, int] | None = None,
    estimate: Drawn | None = None,
    confidence: float | None = None,
    threshold: float | None = None,
    ok: bool | None = None,
    reason: str = "",
    label: Drawn | None = None,
    absent: bool = False,
    workspace: Workspace | None = None,
    title: str = "",
) -> Path:
    """Draw one prediction to a picture (PNG, JPEG, PDF or SVG by the suffix of ``out``).

    Left, the cloud from above in the base frame (``T_c2b``), the bench and the workspace; right,
    the camera's view (:func:`camera_view`). On both: the estimate (a ring at its position, an
    arrow along its yaw, green when trusted, orange when below the threshold) and the label
    (red, where known). The caption gives the numbers, "no confident pose" first where the
    answer is not trusted, and the reason.

    Args:
        out: the picture file (written atomically, parent folders created).
        points_c: (N, 6) camera-frame XYZRGB (metres, colour in [0, 1]; NaN = no return).
        T_c2b: (4, 4) camera pose in the base frame.
        shape: (H, W) of an organised cloud (its own camera image), else None.
        estimate: the estimated pose, or None where nothing was found.
        confidence, threshold, ok, reason: the prediction's.
        label: the true pose where known (a dataset sample); ``absent``: the scene is known
            to hold no object.
        workspace: the run's workspace (drawn dashed).
        title: what the picture shows (the input's name).

    Raises:
        InputError: an unknown picture suffix.
    """
    check_figure_path(out)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    T = np.asarray(T_c2b, np.float64)
    P = np.asarray(points_c, np.float32).reshape(-1, 6)
    xyz_b, top, xlim, ylim = _from_above(P, T, workspace)
    image, pin = camera_view(P, shape)
    fig = Figure(figsize=(13.0, 5.6), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    ax_top, ax_cam = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.25, 1.0]})
    ax_top.imshow(top, origin="lower", extent=(*xlim, *ylim), interpolation="nearest")
    ax_top.add_patch(Rectangle((0.0, 0.0), BENCH_SIZE_M[0], BENCH_SIZE_M[1], fill=False,
                               edgecolor="#8a5a00", linewidth=1.2))
    if workspace is not None:
        ax_top.add_patch(Rectangle(
            (workspace.min_m[0], workspace.min_m[1]), workspace.size_m[0], workspace.size_m[1],
            fill=False, edgecolor="#3d7ab8", linewidth=0.8, linestyle="--"))
    views = (ax_top, ax_cam, xyz_b, invert(T), pin)
    if label is not None:
        _draw_pose(views, label, _LABEL, "--", "label")
    if estimate is not None:
        _draw_pose(views, estimate, _OK if ok else _DOUBT, "-", "estimate")
    ax_cam.imshow(image, interpolation="nearest")
    ax_cam.set_xlim(-0.5, image.shape[1] - 0.5)
    ax_cam.set_ylim(image.shape[0] - 0.5, -0.5)
    ax_cam.set_title("camera view" + ("" if shape else " (points projected)"), fontsize=9)
    ax_cam.set_xticks([])
    ax_cam.set_yticks([])
    ax_top.set_xlim(*xlim)
    ax_top.set_ylim(*ylim)
    ax_top.set_aspect("equal")
    ax_top.set_xlabel("x (m, base frame)", fontsize=8)
    ax_top.set_ylabel("y (m)", fontsize=8)
    ax_top.tick_params(labelsize=7)
    ax_top.set_title("from above (base frame, x right, y up)", fontsize=9)
    if label is not None or estimate is not None:
        ax_top.legend(fontsize=7, loc="upper right")
    caption = _caption(title, estimate, confidence, threshold, ok, reason, label, absent)
    fig.suptitle(caption, fontsize=9.5, color="black")
    return save_figure(fig, out, dpi=100)


def _from_above(P: NDArray[np.float32], T_c2b: NDArray[np.float64], workspace: Workspace | None
                ) -> tuple[NDArray[np.float64], NDArray[np.float32], tuple[float, float],
                           tuple[float, float]]:
    """The valid points in the base frame, the picture of those over the bench and the
    workspace (with a margin) seen from above, and its x and y limits (metres)."""
    good = np.isfinite(P[:, :3]).all(axis=1)
    xyz_b = apply_T(T_c2b, P[good, :3])
    lo = [0.0, 0.0]
    hi = list(BENCH_SIZE_M)
    if workspace is not None:
        lo = [min(lo[0], workspace.min_m[0]), min(lo[1], workspace.min_m[1])]
        hi = [max(hi[0], workspace.max_m[0]), max(hi[1], workspace.max_m[1])]
    xlim = (lo[0] - _MARGIN_M, hi[0] + _MARGIN_M)
    ylim = (lo[1] - _MARGIN_M, hi[1] + _MARGIN_M)
    keep = (
        (xyz_b[:, 0] >= xlim[0]) & (xyz_b[:, 0] <= xlim[1])
        & (xyz_b[:, 1] >= ylim[0]) & (xyz_b[:, 1] <= ylim[1])
        & (xyz_b[:, 2] >= -0.03) & (xyz_b[:, 2] <= 0.6)
    )
    top = over_no_data(_top_view(xyz_b[keep], P[good][keep, 3:6], xlim, ylim), 4)
    return xyz_b, top, xlim, ylim


def _draw_pose(views: tuple[Any, Any, NDArray[np.float64], NDArray[np.float64],
                            tuple[float, float, float, float]],
               d: Drawn, c: str, style: str, name: str) -> None:
    """One pose on both pictures (``views``: the top and camera axes, the base-frame points,
    ``T_b2c`` and the camera's pinhole): a ring and a yaw arrow from above; on the camera
    image the ring on the bench under the object, a stem up to the object's top (its highest
    point within 5 cm) and the arrow on the bench."""
    ax_top, ax_cam, xyz_b, T_b2c, pin = views
    yaw = math.radians(d.yaw_deg)
    tip = (d.x_m + _ARROW_M * math.cos(yaw), d.y_m + _ARROW_M * math.sin(yaw))
    ax_top.annotate("", xy=tip, xytext=(d.x_m, d.y_m), arrowprops={
        "arrowstyle": "-|>", "color": c, "lw": 2.2, "linestyle": style,
        "mutation_scale": 15})
    ax_top.plot([d.x_m], [d.y_m], marker="o", ms=9, mfc="none", mec=c, mew=2.2, label=name)
    near = np.hypot(xyz_b[:, 0] - d.x_m, xyz_b[:, 1] - d.y_m) < 0.05
    z_top = float(np.percentile(xyz_b[near, 2], 98)) if near.sum() > 5 else 0.1
    px = _project(T_b2c, pin, np.array([
        [d.x_m, d.y_m, 0.0], [d.x_m, d.y_m, max(z_top, 0.02)], [tip[0], tip[1], 0.0]]))
    if px is None:
        return
    ax_cam.plot(px[:2, 0], px[:2, 1], color=c, lw=1.6, linestyle=style)
    ax_cam.annotate("", xy=tuple(px[2]), xytext=tuple(px[0]), arrowprops={
        "arrowstyle": "-|>", "color": c, "lw": 2.0, "linestyle": style,
        "mutation_scale": 14})
    ax_cam.plot([px[0, 0]], [px[0, 1]], marker="o", ms=8, mfc="none", mec=c, mew=2.0)


def _caption(title: str, estimate: Drawn | None, confidence: float | None,
             threshold: float | None, ok: bool | None, reason: str, label: Drawn | None,
             absent: bool) -> str:
    """The picture's caption: the input, the pose ("no confident pose" first where it is not
    trusted) with its confidence, the reason, and the label with the error where known."""
    lines = [title] if title else []
    conf = "" if confidence is None else f"confidence {confidence:.2f}"
    if threshold is not None and confidence is not None:
        conf += f" ({'>=' if ok else '<'} threshold {threshold:.2f})"
    if estimate is None:
        lines.append(f"no confident pose: nothing found{': ' + reason if reason else ''}")
    else:
        pose_txt = (f"x {estimate.x_m:.4f} m  y {estimate.y_m:.4f} m  "
                    f"yaw {estimate.yaw_deg:.1f} deg  {conf}")
        lines.append(pose_txt if ok else f"no confident pose; best guess {pose_txt}")
        if reason:
            lines.append(reason if len(reason) <= 150 else reason[:147] + "...")
    if label is not None:
        txt = f"label x {label.x_m:.4f} m  y {label.y_m:.4f} m  yaw {label.yaw_deg:.1f} deg"
        if estimate is not None:
            e = 100 * math.hypot(estimate.x_m - label.x_m, estimate.y_m - label.y_m)
            dyaw = abs((estimate.yaw_deg - label.yaw_deg + 180.0) % 360.0 - 180.0)
            txt += f": off by {e:.2f} cm, {dyaw:.1f} deg"
        lines.append(txt)
    elif absent:
        lines.append("label: no object in this scene")
    return "\n".join(lines)
