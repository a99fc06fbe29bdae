"""A picture of dataset samples: each cloud seen from above in the base frame, with its label."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from posevox.data import Dataset
from posevox.errors import InputError
from posevox.frames import apply_T
from posevox.viz.common import check_figure_path, over_no_data, save_figure
from posevox.workspace import BENCH_SIZE_M

__all__ = ["pick_samples", "show_dataset"]

# Top view raster: about the Kinect's footprint of one pixel at 1 m, so the bench reads solid.
_CELL_M = 0.003
_MARGIN_M = 0.08
_ARROW_M = 0.09
_CHECK_CELLS = 4  # no-data checks of 4 raster cells (1.2 cm)


def _top_view(
    xyz_b: NDArray[np.floating],
    rgb: NDArray[np.floating],
    xlim: tuple[float, float],
    ylim: tuple[float, float],
) -> NDArray[np.float32]:
    """An RGBA image of points seen from above: each cell takes the colour of its highest point.

    Cells without points are transparent (alpha 0: drawn as "no data", the camera's shadows),
    except small gaps in a surface, filled from their neighbours.
    """
    nx = max(1, round((xlim[1] - xlim[0]) / _CELL_M))
    ny = max(1, round((ylim[1] - ylim[0]) / _CELL_M))
    image = np.zeros((ny, nx, 4), np.float32)
    if len(xyz_b) == 0:
        return image
    ix = np.clip(((xyz_b[:, 0] - xlim[0]) / _CELL_M).astype(np.int64), 0, nx - 1)
    iy = np.clip(((xyz_b[:, 1] - ylim[0]) / _CELL_M).astype(np.int64), 0, ny - 1)
    cell = iy * nx + ix
    order = np.lexsort((xyz_b[:, 2], cell))
    cell_sorted = cell[order]
    last = np.r_[cell_sorted[1:] != cell_sorted[:-1], True]
    top = order[last]
    flat = image.reshape(-1, 4)
    flat[cell[top], :3] = np.clip(rgb[top], 0.0, 1.0)
    flat[cell[top], 3] = 1.0
    # Far from the camera the bench is sampled more sparsely than one cell: fill a gap cell from
    # its neighbours where at least two of its four neighbours hold points, so surfaces read
    # solid while isolated stray points do not grow and the shadows stay empty.
    shifts = ((1, 0), (-1, 0), (0, 1), (0, -1))
    for _ in range(2):
        filled = image[..., 3] > 0
        n_near = sum(np.roll(filled, sh, axis=(0, 1)).astype(np.int8) for sh in shifts)
        todo = ~filled & (n_near >= 2)
        for sh in shifts:
            shifted = np.roll(image, sh, axis=(0, 1))
            take = todo & (shifted[..., 3] > 0)
            image[take] = shifted[take]
            todo &= ~take
    return image


def pick_samples(n: int, samples: int, seed: int = 0) -> NDArray[np.int64]:
    """Which ``samples`` of ``n`` samples :func:`show_dataset` shows: a seeded choice without
    replacement, in index order (all of them where there are fewer)."""
    if samples >= n:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, size=samples, replace=False))


def show_dataset(
    root: str | os.PathLike[str],
    samples: int = 6,
    out: str | os.PathLike[str] = "samples.png",
    seed: int = 0,
) -> Path:
    """Draw ``samples`` samples of a dataset to a PNG, seen from above in the base frame.

    Each panel shows the sample's points moved to the base frame with ``T_c2b`` (coloured with
    their RGB, the highest point of each 3 mm cell on top), cropped to the bench and the
    workspace plus a margin, the bench outline (solid) and the workspace (dashed), the labelled
    position (a marker) and yaw (an arrow along the object's +x axis), and a title with the
    index, x, y and yaw.

    Args:
        root: a ``posevox-dataset/1`` folder.
        samples: how many samples (all of them if the dataset has fewer).
        out: the picture to write (atomically; parent folders are created), PNG, JPEG, PDF or
            SVG by its suffix (:data:`posevox.viz.common.FIGURE_FORMATS`).
        seed: picks which samples (a seeded choice without replacement, shown in index order).

    Returns:
        The path of the PNG.

    Raises:
        DatasetError, CloudError: the dataset or a sample's file is malformed (named).
        InputError: ``samples`` < 1, an unknown picture suffix, or ``root`` is a file.
    """
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise InputError(f"show: samples must be a positive integer, got {samples!r}")
    check_figure_path(out)
    r = Path(root)
    if r.is_file():
        raise InputError(
            f"{r}: a file, not a dataset folder; show draws a posevox-dataset/1 folder (to see "
            f"one cloud and a run's answer on it: posevox predict RUN {r} --calib CALIB "
            "--draw PICTURE.png)"
        )
    ds = Dataset.open(r)
    n = len(ds)
    picked = pick_samples(n, samples, seed)

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    lo = [0.0, 0.0, -0.03]
    hi = [BENCH_SIZE_M[0], BENCH_SIZE_M[1], 0.6]
    ws = ds.info.workspace
    if ws is not None:
        lo = [min(lo[0], ws.min_m[0]), min(lo[1], ws.min_m[1]), lo[2]]
        hi = [max(hi[0], ws.max_m[0]), max(hi[1], ws.max_m[1]), max(hi[2], ws.max_m[2])]
    xlim = (lo[0] - _MARGIN_M, hi[0] + _MARGIN_M)
    ylim = (lo[1] - _MARGIN_M, hi[1] + _MARGIN_M)

    ncols = 1 if len(picked) == 1 else 2
    nrows = math.ceil(len(picked) / ncols)
    aspect = (ylim[1] - ylim[0]) / (xlim[1] - xlim[0])
    panel_w = 6.4
    fig = Figure(figsize=(panel_w * ncols, (panel_w * aspect + 0.8) * nrows + 0.6), dpi=100)
    FigureCanvasAgg(fig)
    fig.suptitle(
        f"{Path(root).name}: object {ds.info.object!r}, {n} samples "
        f"(showing {len(picked)}; base frame from above, x right, y up)",
        fontsize=11,
    )
    for k, i in enumerate(picked.tolist()):
        s = ds.samples[i]
        cloud = ds.load_cloud(i)
        P = cloud.points[np.isfinite(cloud.points[:, :3]).all(axis=1)]
        xyz_b = apply_T(ds.info.T_c2b, P[:, :3])
        keep = (
            (xyz_b[:, 0] >= xlim[0]) & (xyz_b[:, 0] <= xlim[1])
            & (xyz_b[:, 1] >= ylim[0]) & (xyz_b[:, 1] <= ylim[1])
            & (xyz_b[:, 2] >= lo[2]) & (xyz_b[:, 2] <= hi[2])
        )
        image = over_no_data(_top_view(xyz_b[keep], P[keep, 3:6], xlim, ylim), _CHECK_CELLS)
        ax = fig.add_subplot(nrows, ncols, k + 1)
        ax.imshow(image, origin="lower", extent=(*xlim, *ylim), interpolation="nearest")
        ax.add_patch(Rectangle((0.0, 0.0), BENCH_SIZE_M[0], BENCH_SIZE_M[1], fill=False,
                               edgecolor="#ff9f1c", linewidth=1.2))
        if ws is not None:
            ax.add_patch(Rectangle((ws.min_m[0], ws.min_m[1]), ws.size_m[0], ws.size_m[1],
                                   fill=False, edgecolor="#9ad1ff", linewidth=0.8,
                                   linestyle="--"))
        split = f"  [{s.split}]" if s.split else ""
        if s.present:
            yaw = math.radians(s.yaw_deg)
            ax.annotate(
                "", xy=(s.x_m + _ARROW_M * math.cos(yaw), s.y_m + _ARROW_M * math.sin(yaw)),
                xytext=(s.x_m, s.y_m),
                arrowprops={"arrowstyle": "-|>", "color": "#ff2d55", "lw": 2.0,
                            "mutation_scale": 14},
            )
            ax.plot([s.x_m], [s.y_m], marker="o", markersize=7, markerfacecolor="none",
                    markeredgecolor="#ff2d55", markeredgewidth=2.0)
            title = f"#{i}  x = {s.x_m:.3f} m  y = {s.y_m:.3f} m  yaw = {s.yaw_deg:.1f}°{split}"
        else:
            title = f"#{i}  no object in the scene (present = 0){split}"
        ax.set_title(title, fontsize=10)
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=7)
        ax.set_xlabel("x (m)", fontsize=8)
        ax.set_ylabel("y (m)", fontsize=8)
    fig.tight_layout()
    return save_figure(fig, out, dpi=100)
