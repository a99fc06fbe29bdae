"""The nets' outputs read as answers, in NumPy: what every decode of :mod:`posevox.nets` runs.

The runtime calls these on ONNX Runtime's arrays directly (issue 18): the torch forms of the
same reads (:meth:`~posevox.nets.estimators.FastTranslationNet.decode_peaks`,
:func:`~posevox.nets.estimators.yaw_confidence`, ...) were 20-40 tensor ops of 5-10 us each on
a batch of one or three, about a millisecond a frame; the loops here (numba) take tens of
microseconds. The torch forms wrap these, so training, evaluation and the live chain read the
nets one way.

* :func:`heat_peaks`: stage 1's heatmap -> its highest local maxima as positions (metres) with
  their 3 x 3 softmax mass as confidence;
* :func:`yaw_terms`: stage 2's sector probabilities -> the yaw term of the confidence (peak
  window mass minus the best rival's);
* :func:`sector_yaw`: the most probable sector plus its offset, in degrees.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from posevox.frames import N_SECTORS, SECTOR_DEG

__all__ = ["RIVAL_MIN_SECTORS", "heat_peaks", "sector_yaw", "sigmoid", "softmax",
           "yaw_terms"]

# Rival windows are those centred at least this many sectors (30 degrees) from the peak: nearer
# ones overlap the peak's own spread (sigma 0.75 sector in training) and are not a second answer.
RIVAL_MIN_SECTORS = 6


def softmax(x: NDArray[np.floating], axis: int = -1) -> NDArray[np.floating]:
    """The softmax along ``axis`` in ``x``'s own dtype (max subtracted first)."""
    e = np.exp(x - x.max(axis=axis, keepdims=True))
    return e / e.sum(axis=axis, keepdims=True)


def sigmoid(x: NDArray[np.floating]) -> NDArray[np.floating]:
    """The logistic function in ``x``'s own dtype."""
    one = x.dtype.type(1.0)
    return one / (one + np.exp(-x))


@numba.njit(cache=True, nogil=True)
def _heat_peaks_nb(
    heat: NDArray[np.floating], k: int
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.bool_]]:
    # per map: the softmax (float64), its 3 x 3 local maxima (cells beyond the border do not
    # count) with the map's maximum first, then the k best by selection (ties: the lower
    # index, as a stable sort); each one's 3 x 3 mass (cells beyond the border count 0)
    b, h, w = heat.shape
    idx = np.zeros((b, k), np.int64)
    mass = np.zeros((b, k), np.float64)
    found = np.zeros((b, k), np.bool_)
    p = np.empty((h, w), np.float64)
    score = np.empty(h * w, np.float64)
    for n in range(b):
        top = -np.inf
        arg = 0
        for v in range(h):
            for u in range(w):
                x = np.float64(heat[n, v, u])
                if x > top:
                    top, arg = x, v * w + u
        total = 0.0
        for v in range(h):
            for u in range(w):
                p[v, u] = math.exp(np.float64(heat[n, v, u]) - top)
                total += p[v, u]
        for v in range(h):
            for u in range(w):
                p[v, u] /= total
        for v in range(h):
            for u in range(w):
                q = p[v, u]
                local = True
                for dv in range(-1, 2):
                    for du in range(-1, 2):
                        vv, uu = v + dv, u + du
                        if 0 <= vv < h and 0 <= uu < w and p[vv, uu] > q:
                            local = False
                score[v * w + u] = q if local else -1.0
        score[arg] = 2.0
        for j in range(k):
            best = 0
            for i in range(h * w):
                if score[i] > score[best]:
                    best = i
            found[n, j] = score[best] >= 0.0
            idx[n, j] = best
            v, u = best // w, best % w
            m = 0.0
            for dv in range(-1, 2):
                for du in range(-1, 2):
                    vv, uu = v + dv, u + du
                    if 0 <= vv < h and 0 <= uu < w:
                        m += p[vv, uu]
            mass[n, j] = m
            score[best] = -np.inf
    return idx, mass, found


def heat_peaks(
    heat: NDArray[np.floating],
    offset: NDArray[np.floating],
    k: int,
    min_xy_m: tuple[float, float],
    cell_m: tuple[float, float],
    null: NDArray[np.floating] | None = None,
) -> tuple[NDArray[np.floating], NDArray[np.floating]]:
    """The ``k`` highest local maxima (3 x 3 cells) of B heatmaps, best first.

    Args:
        heat: (B, H, W) logits; the softmax runs over each map's cells.
        offset: (B, 2, H, W) each cell's sub-cell offset (u, v) in cells.
        min_xy_m, cell_m: the map's corner and cell size (metres): cell (row v, column u) covers
            x from ``min_xy_m[0] + u * cell_m[0]``.
        null: (B,) the "not here" logit, or None.

    Returns:
        xy_m (B, k, 2): each peak's cell centre plus its offset; confidence (B, k): the softmax
        mass in its 3 x 3 cells (times 1 - sigmoid(null)), 0 where the map has fewer maxima.
        The first is the map's maximum. In ``heat``'s dtype.
    """
    b, h, w = heat.shape
    k = max(1, min(int(k), h * w))
    idx, mass, found = _heat_peaks_nb(np.ascontiguousarray(heat), k)
    iv, iu = idx // w, idx % w
    off = offset[np.arange(b)[:, None], :, iv, iu].astype(np.float64)  # (B, k, 2)
    uv = np.stack([iu + 0.5 + off[..., 0], iv + 0.5 + off[..., 1]], axis=-1)
    conf = np.where(found, np.clip(mass, 0.0, 1.0), 0.0)
    if null is not None:
        conf = conf * (1.0 - sigmoid(np.asarray(null, np.float64)))[:, None]
    xy = np.asarray(min_xy_m, np.float64) + uv * np.asarray(cell_m, np.float64)
    return xy.astype(heat.dtype), conf.astype(heat.dtype)


@numba.njit(cache=True, nogil=True)
def _yaw_terms_nb(p: NDArray[np.floating], min_sectors: int) -> NDArray[np.float64]:
    # per row: peak sector k, window masses w[j] = p[j - 1] + p[j] + p[j + 1] (circular), the
    # best window centred at least min_sectors from k (ties between overlapping windows go to
    # the one centred on the rival's own peak sector: + 1e-6 p), its offset in (-n/2, n/2]
    b, n = p.shape
    out = np.empty((b, 4), np.float64)
    wm = np.empty(n, np.float64)
    for r in range(b):
        k = 0
        for j in range(n):
            wm[j] = np.float64(p[r, (j - 1) % n]) + p[r, j] + p[r, (j + 1) % n]
            if p[r, j] > p[r, k]:
                k = j
        jr, best = 0, -np.inf
        for j in range(n):
            d = (j - k) % n
            if min(d, n - d) >= min_sectors:
                s = wm[j] + 1e-6 * p[r, j]
                if s > best:
                    jr, best = j, s
        peak, rival = min(max(wm[k], 0.0), 1.0), min(max(wm[jr], 0.0), 1.0)
        out[r, 0] = min(max(wm[k] - wm[jr], 0.0), 1.0)
        out[r, 1] = peak
        out[r, 2] = rival
        out[r, 3] = ((jr - k + n // 2 - 1) % n - (n // 2 - 1)) * 1.0
    return out


def yaw_terms(
    p: NDArray[np.floating], min_sectors: int = RIVAL_MIN_SECTORS
) -> dict[str, NDArray[np.floating]]:
    """The yaw term of the confidence from (B, 72) sector probabilities (rows summing to 1).

    ``peak_mass``: the mass of the most probable sector and its two neighbours (15 degrees).
    ``rival_mass``: the largest mass of any such three-sector window centred at least
    ``min_sectors`` sectors from the peak (a second answer: for a nearly symmetric object the
    back-to-front flip, +180 degrees). ``confidence = max(0, peak_mass - rival_mass)``: about the
    peak mass for one clear mode, near 0 for two equal modes (a symmetric view) and for a flat
    distribution (a hidden view). ``rival_offset_deg``: the rival window's centre minus the peak,
    degrees in (-180, 180].

    Returns a dict of (B,) arrays in ``p``'s dtype: confidence, peak_mass, rival_mass,
    rival_offset_deg.
    """
    t = _yaw_terms_nb(np.ascontiguousarray(p), int(min_sectors)).astype(p.dtype)
    return {"confidence": t[:, 0], "peak_mass": t[:, 1], "rival_mass": t[:, 2],
            "rival_offset_deg": t[:, 3] * p.dtype.type(SECTOR_DEG)}


def sector_yaw(
    p: NDArray[np.floating], offset: NDArray[np.floating] | None = None
) -> NDArray[np.floating]:
    """(B,) yaw in [0, 360) degrees: the most probable of the (B, 72) sectors ``p``, plus its
    (B, 72) ``offset`` in sectors clamped to [-1, 1] (None: the sector's centre)."""
    if p.shape[1] != N_SECTORS:
        raise ValueError(f"sector probabilities: expected (B, {N_SECTORS}), got {p.shape}")
    k = p.argmax(axis=1)
    s = k.astype(p.dtype)
    if offset is not None:
        s = s + np.clip(offset[np.arange(len(k)), k], -1.0, 1.0).astype(p.dtype)
    return np.remainder(s * p.dtype.type(SECTOR_DEG), p.dtype.type(360.0))
